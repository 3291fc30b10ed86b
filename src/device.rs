//! The gateway's link to its modem: a TCP socket (an S2C's Ethernet port, a serial-to-Ethernet server,
//! modem-sim) or a serial port, kept open as long as the gateway runs.
//!
//! [`run`] connects, hands what the modem sends to the node as [`DeviceEvent`]s and writes what the node
//! asks ([`DeviceCommand`]). When the link fails to open, closes, errors, or a write does not complete
//! within [`WRITE_TIMEOUT`], it tells the node ([`DeviceEvent::Disconnected`], once per outage) and
//! tries again after a backoff that doubles from [`BACKOFF_MIN`] to [`BACKOFF_MAX`], so a modem that comes
//! back is in use again within [`BACKOFF_MAX`] plus the time to connect. Bytes the node writes while the
//! link is down are dropped: the driver was told, and fails or repeats what they were for.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::mpsc;

use acoustic_modem_gateway::node::{DeviceCommand, DeviceEvent, GatewayInput};

/// The first wait before connecting again.
pub const BACKOFF_MIN: Duration = Duration::from_millis(100);
/// The longest wait before connecting again.
pub const BACKOFF_MAX: Duration = Duration::from_secs(2);
/// How long opening a TCP link may take.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);
/// How long one write may take before the link is taken for dead.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(2);
/// The Micro-Modem's default serial speed.
pub const DEFAULT_BAUD: u32 = 19_200;

/// Where the modem is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Device {
    /// `tcp:HOST:PORT`.
    Tcp {
        /// Host name or address.
        host: String,
        /// TCP port.
        port: u16,
    },
    /// `serial:/dev/PATH[:BAUD]` (8N1, raw, no flow control).
    Serial {
        /// The device file.
        path: PathBuf,
        /// Bits per second.
        baud: u32,
    },
}

impl FromStr for Device {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let expected = "expected tcp:HOST:PORT or serial:/dev/PATH[:BAUD]";
        if let Some(rest) = text.strip_prefix("tcp:") {
            let (host, port) = rest
                .rsplit_once(':')
                .ok_or_else(|| format!("`{text}`: no port; {expected}"))?;
            let port: u16 = port
                .parse()
                .map_err(|_| format!("`{text}`: port `{port}` is not a number from 1 to 65535"))?;
            if host.is_empty() || port == 0 {
                return Err(format!("`{text}`: {expected}"));
            }
            let host = host.trim_start_matches('[').trim_end_matches(']');
            return Ok(Device::Tcp {
                host: host.to_owned(),
                port,
            });
        }
        if let Some(rest) = text.strip_prefix("serial:") {
            let (path, baud) = match rest.rsplit_once(':') {
                Some((path, baud)) if !baud.contains('/') => {
                    let baud: u32 = baud
                        .parse()
                        .map_err(|_| format!("`{text}`: baud rate `{baud}` is not a number"))?;
                    (path, baud)
                }
                _ => (rest, DEFAULT_BAUD),
            };
            if !path.starts_with('/') {
                return Err(format!(
                    "`{text}`: the device must be an absolute path; {expected}"
                ));
            }
            return Ok(Device::Serial {
                path: PathBuf::from(path),
                baud,
            });
        }
        Err(format!("`{text}`: {expected}"))
    }
}

impl fmt::Display for Device {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Device::Tcp { host, port } if host.contains(':') => write!(f, "tcp:[{host}]:{port}"),
            Device::Tcp { host, port } => write!(f, "tcp:{host}:{port}"),
            Device::Serial { path, baud } => write!(f, "serial:{}:{baud}", path.display()),
        }
    }
}

type Reader = Box<dyn AsyncRead + Send + Unpin>;
type Writer = Box<dyn AsyncWrite + Send + Unpin>;

async fn open(device: &Device) -> Result<(Reader, Writer), String> {
    match device {
        Device::Tcp { host, port } => {
            let stream = tokio::time::timeout(
                CONNECT_TIMEOUT,
                tokio::net::TcpStream::connect((host.as_str(), *port)),
            )
            .await
            .map_err(|_| format!("connecting took longer than {CONNECT_TIMEOUT:?}"))?
            .map_err(|e| format!("cannot connect: {e}"))?;
            // Lines are short and their timing matters (a ping's command before the PPS edge).
            let _ = stream.set_nodelay(true);
            let (r, w) = stream.into_split();
            Ok((Box::new(r), Box::new(w)))
        }
        Device::Serial { path, baud } => {
            let (r, w) = serial::open(path, *baud)?;
            Ok((Box::new(r), Box::new(w)))
        }
    }
}

/// Keeps the link to `device` open until `events` closes (the node is gone) or `commands` does,
/// passing bytes both ways (see the module documentation).
pub async fn run(
    device: Device,
    events: mpsc::UnboundedSender<GatewayInput>,
    mut commands: mpsc::UnboundedReceiver<DeviceCommand>,
) {
    let send = |event: DeviceEvent| events.send(GatewayInput::Device(event)).is_ok();
    let mut backoff = BACKOFF_MIN;
    // Whether the node was told the link is down since it was last up.
    let mut told_down = false;
    loop {
        match open(&device).await {
            Ok((mut reader, mut writer)) => {
                tracing::info!(%device, "modem link open");
                backoff = BACKOFF_MIN;
                if !send(DeviceEvent::Connected) {
                    return;
                }
                let mut buf = vec![0u8; 4096];
                let why = loop {
                    tokio::select! {
                        read = reader.read(&mut buf) => match read {
                            Ok(0) => break Some("the modem closed the link".to_owned()),
                            Ok(n) => if !send(DeviceEvent::Bytes(buf[..n].to_vec())) { return },
                            Err(e) => break Some(format!("read: {e}")),
                        },
                        command = commands.recv() => match command {
                            None => return,
                            Some(DeviceCommand::Write(bytes)) => {
                                match tokio::time::timeout(WRITE_TIMEOUT, writer.write_all(&bytes)).await {
                                    Ok(Ok(())) => {}
                                    Ok(Err(e)) => break Some(format!("write: {e}")),
                                    Err(_) => break Some(format!("a write took longer than {WRITE_TIMEOUT:?}")),
                                }
                            }
                            // The node already counts the link down.
                            Some(DeviceCommand::Reconnect(why)) => {
                                tracing::warn!(%device, "reconnecting: {why}");
                                break None;
                            }
                        },
                    }
                };
                if let Some(why) = why {
                    tracing::warn!(%device, "modem link lost: {why}");
                    if !send(DeviceEvent::Disconnected(why)) {
                        return;
                    }
                }
                // Told now, or (a reconnection the node asked for) already knew.
                told_down = true;
            }
            Err(why) => {
                if !told_down {
                    tracing::warn!(%device, "modem link down: {why}");
                    if !send(DeviceEvent::Disconnected(why)) {
                        return;
                    }
                    told_down = true;
                }
            }
        }
        // What the node wrote for the lost link is of no use to the next one.
        let wait = tokio::time::sleep(backoff);
        tokio::pin!(wait);
        loop {
            tokio::select! {
                () = &mut wait => break,
                command = commands.recv() => if command.is_none() { return },
            }
        }
        backoff = (backoff * 2).min(BACKOFF_MAX);
    }
}

mod serial {
    //! A serial port in raw mode (8N1, no flow control, no echo), non-blocking and driven by tokio's
    //! reactor: a read waits for the port to be readable and is dropped with the link (nothing is left
    //! reading the old port when it is opened again), and a write that cannot complete is bounded by
    //! [`super::WRITE_TIMEOUT`].

    use std::io::{Read, Write};
    use std::os::unix::fs::OpenOptionsExt;
    use std::path::Path;
    use std::pin::Pin;
    use std::task::{ready, Context, Poll};

    use rustix::termios::{self, ControlModes, OptionalActions, SpecialCodeIndex};
    use tokio::io::unix::AsyncFd;
    use tokio::io::{AsyncRead, AsyncWrite, ReadBuf, ReadHalf, WriteHalf};

    /// An open port.
    pub(super) struct Port(AsyncFd<std::fs::File>);

    impl AsyncRead for Port {
        fn poll_read(
            self: Pin<&mut Self>,
            cx: &mut Context<'_>,
            buf: &mut ReadBuf<'_>,
        ) -> Poll<std::io::Result<()>> {
            loop {
                let mut guard = ready!(self.0.poll_read_ready(cx))?;
                let unfilled = buf.initialize_unfilled();
                match guard.try_io(|fd| fd.get_ref().read(unfilled)) {
                    Ok(Ok(n)) => {
                        buf.advance(n);
                        return Poll::Ready(Ok(()));
                    }
                    Ok(Err(e)) => return Poll::Ready(Err(e)),
                    Err(_would_block) => continue,
                }
            }
        }
    }

    impl AsyncWrite for Port {
        fn poll_write(
            self: Pin<&mut Self>,
            cx: &mut Context<'_>,
            buf: &[u8],
        ) -> Poll<std::io::Result<usize>> {
            loop {
                let mut guard = ready!(self.0.poll_write_ready(cx))?;
                match guard.try_io(|fd| fd.get_ref().write(buf)) {
                    Ok(result) => return Poll::Ready(result),
                    Err(_would_block) => continue,
                }
            }
        }

        fn poll_flush(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<std::io::Result<()>> {
            Poll::Ready(Ok(()))
        }

        fn poll_shutdown(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<std::io::Result<()>> {
            Poll::Ready(Ok(()))
        }
    }

    pub(super) fn open(
        path: &Path,
        baud: u32,
    ) -> Result<(ReadHalf<Port>, WriteHalf<Port>), String> {
        let name = path.display();
        // Non-blocking from the start: opening does not wait for a carrier.
        let flags = rustix::fs::OFlags::NOCTTY | rustix::fs::OFlags::NONBLOCK;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(flags.bits() as i32)
            .open(path)
            .map_err(|e| format!("cannot open {name}: {e}"))?;
        let mut t =
            termios::tcgetattr(&file).map_err(|e| format!("{name} is not a serial port: {e}"))?;
        t.make_raw();
        t.control_modes |= ControlModes::CLOCAL | ControlModes::CREAD;
        t.control_modes &= !(ControlModes::CSTOPB | ControlModes::PARENB);
        t.special_codes[SpecialCodeIndex::VMIN] = 1;
        t.special_codes[SpecialCodeIndex::VTIME] = 0;
        t.set_speed(baud)
            .map_err(|e| format!("{name}: {baud} baud is not a speed it supports: {e}"))?;
        termios::tcsetattr(&file, OptionalActions::Now, &t)
            .map_err(|e| format!("{name}: cannot set {baud} baud, raw: {e}"))?;
        // SAFETY: `file` owns its descriptor, which the AsyncFd owns with it and which stays open
        // and the same until the AsyncFd (and so the File) is dropped; `File::as_raw_fd` always
        // returns it.
        let port = unsafe { AsyncFd::register(file) }
            .map_err(|e| format!("{name}: cannot poll it: {e}"))?;
        Ok(tokio::io::split(Port(port)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse_and_print_back_and_bad_ones_name_the_format() {
        for text in [
            "tcp:127.0.0.1:4001",
            "tcp:[::1]:9200",
            "serial:/dev/ttyUSB0:19200",
        ] {
            assert_eq!(text.parse::<Device>().unwrap().to_string(), text);
        }
        assert_eq!(
            "serial:/dev/ttyS1".parse::<Device>().unwrap(),
            Device::Serial {
                path: "/dev/ttyS1".into(),
                baud: DEFAULT_BAUD
            }
        );
        for bad in [
            "tcp:host",
            "tcp::80",
            "tcp:h:0",
            "tcp:h:99999",
            "serial:ttyS1",
            "serial:/dev/x:fast",
            "udp:h:1",
        ] {
            let e = bad.parse::<Device>().unwrap_err();
            assert!(e.contains(bad), "{e}");
        }
    }

    async fn next(rx: &mut mpsc::UnboundedReceiver<GatewayInput>) -> DeviceEvent {
        match tokio::time::timeout(Duration::from_secs(10), rx.recv()).await {
            Ok(Some(GatewayInput::Device(e))) => e,
            other => panic!("no device event: {other:?}"),
        }
    }

    #[tokio::test]
    async fn the_link_comes_back_when_the_modem_does_and_bytes_flow_both_ways() {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = listener.local_addr().unwrap().port();
        let (events, mut rx) = mpsc::unbounded_channel();
        let (commands, commands_rx) = mpsc::unbounded_channel();
        let device = Device::Tcp {
            host: "127.0.0.1".into(),
            port,
        };
        let task = tokio::spawn(run(device, events, commands_rx));

        let (mut modem, _) = listener.accept().await.unwrap();
        assert_eq!(next(&mut rx).await, DeviceEvent::Connected);
        modem.write_all(b"$CAREV").await.unwrap();
        assert_eq!(next(&mut rx).await, DeviceEvent::Bytes(b"$CAREV".to_vec()));
        commands
            .send(DeviceCommand::Write(b"$CCCFG".to_vec()))
            .unwrap();
        let mut buf = [0u8; 6];
        modem.read_exact(&mut buf).await.unwrap();
        assert_eq!(&buf, b"$CCCFG");

        // The modem goes away, and its port with it: the node is told once, however many retries.
        drop(modem);
        drop(listener);
        assert!(matches!(next(&mut rx).await, DeviceEvent::Disconnected(_)));
        tokio::time::sleep(BACKOFF_MAX * 2).await;
        assert!(rx.try_recv().is_err(), "one Disconnected per outage");
        // Back on the same port: connected again within the longest backoff (and a connect).
        let listener = tokio::net::TcpListener::bind(("127.0.0.1", port))
            .await
            .unwrap();
        let back = std::time::Instant::now();
        let (_modem, _) = listener.accept().await.unwrap();
        assert_eq!(next(&mut rx).await, DeviceEvent::Connected);
        assert!(back.elapsed() <= BACKOFF_MAX + Duration::from_secs(1));

        // Asked to reconnect (a hung modem): it drops the link and connects again, unprompted.
        commands
            .send(DeviceCommand::Reconnect("silent".into()))
            .unwrap();
        let (_again, _) = listener.accept().await.unwrap();
        assert_eq!(next(&mut rx).await, DeviceEvent::Connected);

        drop(commands);
        tokio::time::timeout(Duration::from_secs(10), task)
            .await
            .expect("the link task ends with the node")
            .unwrap();
    }

    #[tokio::test]
    async fn a_serial_port_is_opened_raw_and_bytes_flow_both_ways() {
        use rustix::pty::{grantpt, openpt, ptsname, unlockpt, OpenptFlags};
        // A pseudo-terminal stands in for the modem's serial line: the gateway opens its far end.
        let master = openpt(OpenptFlags::RDWR | OpenptFlags::NOCTTY).expect("a pty");
        grantpt(&master).expect("grantpt");
        unlockpt(&master).expect("unlockpt");
        let path = ptsname(&master, Vec::new()).expect("ptsname");
        let path = PathBuf::from(path.to_str().expect("a UTF-8 path"));
        let mut modem = tokio::fs::File::from_std(std::fs::File::from(master));
        let (events, mut rx) = mpsc::unbounded_channel();
        let (commands, commands_rx) = mpsc::unbounded_channel();
        let device = Device::Serial {
            path: path.clone(),
            baud: 19_200,
        };
        let task = tokio::spawn(run(device, events, commands_rx));
        assert_eq!(next(&mut rx).await, DeviceEvent::Connected);
        // Raw mode: a line ending is not translated and nothing is echoed back to the modem.
        modem.write_all(b"$CAREV,INIT\r\n").await.unwrap();
        modem.flush().await.unwrap();
        let mut got = Vec::new();
        while got.len() < 13 {
            match next(&mut rx).await {
                DeviceEvent::Bytes(b) => got.extend(b),
                other => panic!("{other:?}"),
            }
        }
        assert_eq!(got, b"$CAREV,INIT\r\n");
        commands
            .send(DeviceCommand::Write(b"$CCCFG,SRC,2\r\n".to_vec()))
            .unwrap();
        let mut buf = [0u8; 14];
        tokio::time::timeout(Duration::from_secs(10), modem.read_exact(&mut buf))
            .await
            .expect("the write reaches the modem")
            .unwrap();
        assert_eq!(&buf, b"$CCCFG,SRC,2\r\n");
        drop(commands);
        tokio::time::timeout(Duration::from_secs(10), task)
            .await
            .expect("the link task ends with the node")
            .unwrap();
        // Not a serial port at all: the error names the device.
        let file = std::env::temp_dir().join(format!("navstack-not-a-tty-{}", std::process::id()));
        std::fs::write(&file, b"").unwrap();
        let e = open(&Device::Serial {
            path: file.clone(),
            baud: 9600,
        })
        .await
        .err()
        .expect("an error");
        assert!(e.contains("not a serial port"), "{e}");
        let _ = std::fs::remove_file(&file);
    }
}
