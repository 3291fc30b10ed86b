//! The modem-sim process (DESIGN 5.6): `modem-sim --mission FILE --modem micromodem|evologics
//! --listen tcp:HOST:BASE` plus the common process flags.
//!
//! It serves one simulated modem per node of the mission on TCP port BASE + modem address (the beacon
//! is modem 1 on BASE + 1, the j-th AUV modem j + 2), runs the water between them on the mission's
//! wall clock ([`Hub`]), and learns where the vehicles are from their truths on the bus
//! (`navstack/<mission>/truth/*`, world-sim's simulation-only link: no other message crosses between
//! vehicles in a rehearsal).
//!
//! - **Clock**: the wall clock only (`--clock wall`, the default here; `--time-scale`, `--epoch`). The
//!   modems answer real gateways in real time, so there is no lockstep mode: `--clock lockstep` is
//!   refused (exit status 2).
//! - **Hosts**: each port takes one host at a time. A new connection replaces the open one (the old
//!   socket is closed), so a gateway that reconnects after a dropped link is served at once; what a
//!   (re)connection means for the modem is in [`modem_sim::hub`]. A host disconnecting, sending garbage,
//!   not reading, or never connecting never stops modem-sim. Writes a host does not read are dropped
//!   past [`WRITE_QUEUE`] (a full serial buffer) and counted.
//! - **Truths**: payloads that do not decode as a valid `Truth`, or on a key that is no node's truth,
//!   are counted (the status file's refusals) and skipped.
//! - **Stopping**: at the mission's end, or on Ctrl-C or SIGTERM (exit status 0).
//! - **Files**: `--links-file FILE` gets the water's per-link counters, each modem's host link and
//!   traffic, and the truth counters as JSON, every second and at exit; `--status-file FILE` the
//!   process's accepted and refused payloads (as every process's). Both are written atomically (a
//!   temporary file renamed over the old one).
//!
//! The Zenoh `--listen` flag of the other processes is `--zenoh-listen` here, since `--listen` is the
//! modems' (DESIGN 5.6).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::str::FromStr;
use std::time::{Duration, SystemTime};

use bus::driver::{ClockMode, WallClock};
use bus::gate::Rejections;
use bus::process::{self, Clock, Context, ProcessArgs, ProcessError, Shutdown};
use bus::BusError;
use navcore::mission::Mission;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use wire::keys::{self, Key};
use wire::node::Refusal;
use wire::vehicle::Truth;

use modem_sim::hub::{ConnectEffect, Hub, ModemKind, TruthUse};

/// The most writes waiting for one host; later ones are dropped until it reads (counted).
pub const WRITE_QUEUE: usize = 1024;

/// How much earlier than a deadline the loop wakes, to make up for the timer's resolution (as the
/// bus's wall-clock driver does); the rest is yielded away.
const TIMER_SLACK: Duration = Duration::from_micros(1200);

/// How often the links and status files are written.
const FILES_EVERY: Duration = Duration::from_secs(1);

/// The largest read from a host at once.
const READ_CHUNK: usize = 4096;

/// Where the modems listen: `tcp:HOST:BASE`, modem n on port BASE + n.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Listen {
    /// The host to bind: an IP address or a name (`0.0.0.0`, `127.0.0.1`, `[::1]`, `localhost`).
    pub host: String,
    /// The base port: modem n listens on BASE + n.
    pub base: u16,
}

impl Listen {
    /// Modem `address`'s socket address text (`HOST:PORT`), or `None` past port 65535.
    pub fn endpoint(&self, address: u8) -> Option<String> {
        let port = self.base.checked_add(u16::from(address))?;
        // A bare IPv6 address needs its brackets before a port.
        if self.host.contains(':') && !self.host.starts_with('[') {
            Some(format!("[{}]:{port}", self.host))
        } else {
            Some(format!("{}:{port}", self.host))
        }
    }
}

impl FromStr for Listen {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let bad = |why: &str| {
            format!("expected tcp:HOST:BASE (e.g. tcp:127.0.0.1:4000), got {text:?}: {why}")
        };
        let rest = text
            .strip_prefix("tcp:")
            .ok_or_else(|| bad("it must start with `tcp:`"))?;
        let (host, base) = rest
            .rsplit_once(':')
            .ok_or_else(|| bad("no `:BASE` port"))?;
        if host.is_empty() {
            return Err(bad("no host"));
        }
        let base = base
            .parse::<u16>()
            .map_err(|e| bad(&format!("BASE is not a port number: {e}")))?;
        Ok(Listen {
            host: host.to_owned(),
            base,
        })
    }
}

/// modem-sim's command line.
#[derive(Clone, Debug, clap::Args)]
// `--listen` is the modems' here (DESIGN 5.6): the shared Zenoh listen flag becomes `--zenoh-listen`;
// and the wall clock, the only one modem-sim runs on, is the default.
#[command(
    mut_arg("listen", |a| a.long("zenoh-listen").short(None)),
    mut_arg("clock", |a| a.default_value("wall"))
)]
pub struct ModemSimArgs {
    /// The common process flags (the Zenoh listen endpoint is `--zenoh-listen` here).
    #[command(flatten)]
    pub process: ProcessArgs,
    /// The modems to simulate (default: the mission's `[modem] kind`).
    #[arg(long, value_name = "KIND")]
    pub modem: Option<ModemKind>,
    /// Where the modems listen: modem n (node n − 1: 1 the beacon, j + 2 the j-th AUV) on TCP port
    /// BASE + n.
    #[arg(long = "listen", id = "modem_listen", value_name = "tcp:HOST:BASE")]
    pub listen: Listen,
    /// Write the water's per-link counters (and each modem's host traffic) to FILE as JSON, every
    /// second and at exit.
    #[arg(long, value_name = "FILE")]
    pub links_file: Option<PathBuf>,
}

/// Runs modem-sim (see the module documentation); the exit status is 0 at the mission's end or on a
/// signal, 1 on a failure (a port that cannot be bound), 2 on bad input.
pub fn main(args: ModemSimArgs) -> ExitCode {
    let clock = args.process.clock;
    let listen = args.listen.clone();
    let modem = args.modem;
    let links_file = args.links_file.clone();
    let check_listen = listen.clone();
    process::main(
        "modem-sim",
        args.process,
        move |mission| check(mission, clock, &check_listen),
        move |ctx| async move {
            let kind = modem.unwrap_or(ctx.mission.modem.kind);
            run(ctx, kind, listen, links_file).await
        },
    )
}

/// What the command line must satisfy before any network: the wall clock, a mission the water takes,
/// every modem's port within 65535.
fn check(mission: &Mission, clock: Clock, listen: &Listen) -> Result<(), ProcessError> {
    if clock != Clock::Wall {
        return Err(ProcessError::BadInput(
            "modem-sim runs on the wall clock only (it answers real gateways in real time): use --clock wall".into(),
        ));
    }
    let water = modem_sim::water::Water::new(mission)
        .map_err(|e| ProcessError::BadInput(format!("mission `{}`: {e}", mission.name)))?;
    let last = *water.modems().end();
    if listen.endpoint(last).is_none() {
        return Err(ProcessError::BadInput(format!(
            "--listen tcp:{}:{}: modem {last} would need port {}, past 65535",
            listen.host,
            listen.base,
            u32::from(listen.base) + u32::from(last)
        )));
    }
    Ok(())
}

/// modem-sim's body, given the process's context: subscribes to every node's truth, binds the
/// modems' ports and [`serve`]s them until the mission's end or a signal.
pub async fn run(
    ctx: Context,
    kind: ModemKind,
    listen: Listen,
    links_file: Option<PathBuf>,
) -> Result<(), ProcessError> {
    let ClockMode::Wall(wall) = ctx.driver.clock else {
        return Err(ProcessError::BadInput(
            "modem-sim runs on the wall clock only: use --clock wall".into(),
        ));
    };
    let epoch_unix_ns = epoch_unix_ns(wall.epoch)?;
    let hub = Hub::new(&ctx.mission, kind, epoch_unix_ns, wall.now_ns())
        .map_err(|e| ProcessError::BadInput(format!("mission `{}`: {e}", ctx.mission.name)))?;
    let (tx, truths) = mpsc::unbounded_channel();
    let key = keys::truth(&ctx.mission.name, "*");
    let _subscriber = ctx
        .session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let _ = tx.send(RawTruth {
                key: sample.key_expr().as_str().to_owned(),
                payload: sample.payload().to_bytes().into_owned(),
            });
        })
        .await
        .map_err(|source| BusError::Zenoh {
            context: format!("subscribing to `{key}`"),
            source,
        })?;
    let nodes: Vec<(u8, String)> = hub
        .addresses()
        .map(|a| (a, hub.node(a).unwrap_or("?").to_owned()))
        .collect();
    let listeners = bind(&listen, &nodes).await?;
    tracing::info!(
        modem = %kind,
        host = %listen.host,
        base = listen.base,
        modems = nodes.len(),
        "modem-sim listening"
    );
    serve(Serve {
        hub,
        listeners,
        truths,
        mission: ctx.mission.name.clone(),
        wall,
        end_ns: ctx.driver.end_ns,
        shutdown: ctx.shutdown,
        links_file,
        status_file: ctx.driver.status_file.clone(),
        rejections: ctx.rejections,
    })
    .await
    .map(|_| ())
}

/// The epoch as Unix ns.
fn epoch_unix_ns(epoch: SystemTime) -> Result<i64, ProcessError> {
    epoch
        .duration_since(SystemTime::UNIX_EPOCH)
        .ok()
        .and_then(|d| i64::try_from(d.as_nanos()).ok())
        .ok_or_else(|| {
            ProcessError::BadInput(format!(
                "--epoch {}: the modems' clocks need an epoch between 1970 and 2262",
                process::format_epoch(epoch)
            ))
        })
}

/// Binds one listener per modem, `(address, node)`, on `listen`'s host and port BASE + address. A
/// port that cannot be bound is an error naming it.
pub async fn bind(
    listen: &Listen,
    modems: &[(u8, String)],
) -> Result<Vec<(u8, TcpListener)>, ProcessError> {
    let mut listeners = Vec::with_capacity(modems.len());
    for (address, node) in modems {
        let endpoint = listen.endpoint(*address).ok_or_else(|| {
            ProcessError::BadInput(format!(
                "--listen: modem {address} ({node}) would need a port past 65535"
            ))
        })?;
        let listener = TcpListener::bind(&endpoint).await.map_err(|e| {
            ProcessError::Failed(format!(
                "cannot listen for modem {address} ({node}) on {endpoint}: {e}"
            ))
        })?;
        listeners.push((*address, listener));
    }
    Ok(listeners)
}

/// A payload from the truth subscription, as the bus delivered it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RawTruth {
    /// Its key (`navstack/<mission>/truth/<node>`).
    pub key: String,
    /// The encoded [`Truth`].
    pub payload: Vec<u8>,
}

/// What [`serve`] runs.
pub struct Serve {
    /// The modems and the water.
    pub hub: Hub,
    /// One listener per modem: (modem address, listener).
    pub listeners: Vec<(u8, TcpListener)>,
    /// The truths from the bus (or a test); when every sender is gone the modems stay where they are.
    pub truths: mpsc::UnboundedReceiver<RawTruth>,
    /// The mission's name (its keys' prefix).
    pub mission: String,
    /// The mission's wall clock.
    pub wall: WallClock,
    /// The mission's end (ns): serving stops there.
    pub end_ns: u64,
    /// Stops serving when requested.
    pub shutdown: Shutdown,
    /// Where to write the links JSON, if anywhere.
    pub links_file: Option<PathBuf>,
    /// Where to write the status JSON, if anywhere.
    pub status_file: Option<PathBuf>,
    /// The counts of accepted and refused truth payloads.
    pub rejections: Rejections,
}

/// How [`serve`] ended.
#[derive(Debug)]
pub struct Served {
    /// The hub as it was at the end.
    pub hub: Hub,
    /// Whether a shutdown request (rather than the mission's end) stopped it.
    pub interrupted: bool,
    /// Truth payloads refused (undecodable, invalid, or on a key that is no node's truth).
    pub refused_truths: u64,
    /// Bytes dropped because a host did not read them.
    pub unread_bytes: u64,
}

/// What the connection tasks tell the loop.
enum Io {
    Accepted {
        address: u8,
        stream: TcpStream,
        peer: SocketAddr,
    },
    Bytes {
        address: u8,
        id: u64,
        bytes: Vec<u8>,
    },
    Closed {
        address: u8,
        id: u64,
        why: String,
    },
}

/// The open connection of one modem.
struct Conn {
    id: u64,
    peer: SocketAddr,
    writes: mpsc::Sender<Vec<u8>>,
    reader: JoinHandle<()>,
    writer: JoinHandle<()>,
}

impl Conn {
    /// Closes the socket: both halves are dropped with their tasks.
    fn close(self) {
        self.reader.abort();
        self.writer.abort();
    }
}

/// Serves the modems on their listeners until the mission's end or a shutdown request: accepts one
/// host per modem at a time (a new connection replaces the old), moves bytes between the hosts and the
/// hub, feeds it the truths, and runs its timers on the wall clock.
pub async fn serve(s: Serve) -> Result<Served, ProcessError> {
    let Serve {
        mut hub,
        listeners,
        mut truths,
        mission,
        wall,
        end_ns,
        mut shutdown,
        links_file,
        status_file,
        rejections,
    } = s;
    let (io_tx, mut io) = mpsc::unbounded_channel::<Io>();
    let acceptors: Vec<JoinHandle<()>> = listeners
        .into_iter()
        .map(|(address, listener)| tokio::spawn(accept(address, listener, io_tx.clone())))
        .collect();
    let mut conns: BTreeMap<u8, Conn> = BTreeMap::new();
    let mut next_id = 0u64;
    let mut truths_open = true;
    let mut refused_truths = 0u64;
    let mut unread_bytes = 0u64;
    let mut files = tokio::time::interval(FILES_EVERY);
    let mut last_ns = 0u64;
    let interrupted = loop {
        let now_ns = wall.now_ns().max(last_ns);
        if now_ns >= end_ns {
            break false;
        }
        let wake_ns = hub.next_deadline_ns().map_or(end_ns, |d| d.min(end_ns));
        let wake_at = wall
            .instant_of(wake_ns)
            .checked_sub(TIMER_SLACK)
            .unwrap_or_else(tokio::time::Instant::now);
        tokio::select! {
            event = io.recv() => {
                // The loop holds a sender: the channel never closes while it runs.
                let Some(event) = event else { break false };
                let now_ns = wall.now_ns().max(last_ns);
                last_ns = now_ns;
                match event {
                    Io::Accepted { address, stream, peer } => {
                        next_id += 1;
                        let id = next_id;
                        if let Some(old) = conns.remove(&address) {
                            tracing::info!(modem = address, old = %old.peer, new = %peer, "a new host replaces the connected one");
                            old.close();
                        }
                        let effect = hub.host_connected(address, now_ns);
                        let node = hub.node(address).unwrap_or("?").to_owned();
                        let what = match effect {
                            Some(ConnectEffect::PowerUp) => "the modem powers up",
                            Some(ConnectEffect::NewSession) => "a new session with the running modem",
                            Some(ConnectEffect::SameLine) => "the modem carries on",
                            None => "no such modem",
                        };
                        tracing::info!(modem = address, %node, %peer, t_s = wire::s_from_ns(now_ns), "host connected: {what}");
                        conns.insert(address, open(address, id, stream, peer, io_tx.clone()));
                    }
                    Io::Bytes { address, id, bytes } => {
                        if conns.get(&address).is_some_and(|c| c.id == id) {
                            hub.host_bytes(address, now_ns, &bytes);
                        }
                    }
                    Io::Closed { address, id, why } => {
                        if conns.get(&address).is_some_and(|c| c.id == id) {
                            if let Some(conn) = conns.remove(&address) {
                                tracing::info!(modem = address, peer = %conn.peer, t_s = wire::s_from_ns(now_ns), "host disconnected: {why}");
                                conn.close();
                            }
                            hub.host_disconnected(address, now_ns);
                        }
                    }
                }
            }
            raw = truths.recv(), if truths_open => {
                match raw {
                    None => {
                        truths_open = false;
                        tracing::warn!("the truth subscription ended: the modems stay where they last were");
                    }
                    Some(raw) => {
                        if !take_truth(&mut hub, &mission, &raw, &rejections) {
                            refused_truths += 1;
                        }
                    }
                }
            }
            () = tokio::time::sleep_until(wake_at) => {
                while wall.now_ns() < wake_ns && wall.instant_of(wake_ns) > tokio::time::Instant::now() {
                    tokio::task::yield_now().await;
                }
                let now_ns = wall.now_ns().max(last_ns).max(wake_ns);
                if now_ns >= end_ns {
                    break false;
                }
                last_ns = now_ns;
                hub.tick(now_ns);
            }
            _ = files.tick() => {
                write_files(&hub, last_ns, &links_file, &status_file, &rejections, refused_truths, unread_bytes, false);
            }
            () = shutdown.requested() => break true,
        }
        unread_bytes += flush(&mut hub, &conns);
    };
    for acceptor in acceptors {
        acceptor.abort();
    }
    for (address, conn) in std::mem::take(&mut conns) {
        conn.close();
        hub.host_disconnected(address, last_ns);
    }
    write_files(
        &hub,
        last_ns,
        &links_file,
        &status_file,
        &rejections,
        refused_truths,
        unread_bytes,
        true,
    );
    tracing::info!(
        interrupted,
        t_s = wire::s_from_ns(last_ns),
        "modem-sim stopped"
    );
    Ok(Served {
        hub,
        interrupted,
        refused_truths,
        unread_bytes,
    })
}

/// Hands each connected host what its modem wrote; returns the bytes dropped for hosts that do not
/// read.
fn flush(hub: &mut Hub, conns: &BTreeMap<u8, Conn>) -> u64 {
    let mut dropped = 0u64;
    for (&address, conn) in conns {
        while let Some(bytes) = hub.poll_host(address) {
            let len = bytes.len() as u64;
            match conn.writes.try_send(bytes) {
                Ok(()) => {}
                Err(mpsc::error::TrySendError::Full(_)) => {
                    if dropped == 0 {
                        tracing::warn!(
                            modem = address,
                            "the host does not read: what the modem writes is dropped"
                        );
                    }
                    dropped += len;
                }
                // The writer stopped (the socket failed): its reader reports the close.
                Err(mpsc::error::TrySendError::Closed(_)) => dropped += len,
            }
        }
    }
    dropped
}

/// Decodes a truth payload and gives it to the hub; refusals are counted in `rejections`. Returns
/// whether the payload was a valid truth of some node (a stale or unknown node's truth is valid).
fn take_truth(hub: &mut Hub, mission: &str, raw: &RawTruth, rejections: &Rejections) -> bool {
    let Some(Key::Truth(node)) = keys::parse(mission, &raw.key) else {
        rejections.reject(
            &raw.key,
            &Refusal::Invalid {
                message: "Truth",
                reason: format!("`{}` is not a node's truth key", raw.key),
            },
        );
        return false;
    };
    match wire::node::decode_checked::<Truth>(&raw.payload) {
        Ok(truth) => {
            rejections.accept();
            match hub.on_truth(node, &truth) {
                TruthUse::Accepted => {}
                TruthUse::Stale => {
                    tracing::debug!(%node, t_ns = truth.header.t_ns, "an older truth: ignored")
                }
                TruthUse::UnknownNode => {
                    tracing::debug!(%node, "a truth of a node the mission does not have: ignored")
                }
            }
            true
        }
        Err(why) => {
            tracing::debug!(key = %raw.key, "a truth payload refused: {why}");
            rejections.reject(&raw.key, &why);
            false
        }
    }
}

/// Accepts hosts on one modem's listener for ever (until aborted). An accept error (too many open
/// files, a connection reset before it was accepted) is logged, and accepting goes on after a pause.
async fn accept(address: u8, listener: TcpListener, io: mpsc::UnboundedSender<Io>) {
    loop {
        match listener.accept().await {
            Ok((stream, peer)) => {
                if io
                    .send(Io::Accepted {
                        address,
                        stream,
                        peer,
                    })
                    .is_err()
                {
                    return;
                }
            }
            Err(e) => {
                tracing::warn!(modem = address, "accepting a host failed: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// Starts the reader and writer of a host's connection.
fn open(
    address: u8,
    id: u64,
    stream: TcpStream,
    peer: SocketAddr,
    io: mpsc::UnboundedSender<Io>,
) -> Conn {
    // Sentences are short and their timing matters.
    let _ = stream.set_nodelay(true);
    let (mut read, mut write) = stream.into_split();
    let (writes, mut queue) = mpsc::channel::<Vec<u8>>(WRITE_QUEUE);
    let closed = io.clone();
    let reader = tokio::spawn(async move {
        let mut buf = vec![0u8; READ_CHUNK];
        let why = loop {
            match read.read(&mut buf).await {
                Ok(0) => break "the host closed the connection".to_owned(),
                Ok(n) => {
                    let bytes = buf[..n].to_vec();
                    if io.send(Io::Bytes { address, id, bytes }).is_err() {
                        return;
                    }
                }
                Err(e) => break format!("reading failed: {e}"),
            }
        };
        let _ = io.send(Io::Closed { address, id, why });
    });
    let writer = tokio::spawn(async move {
        while let Some(bytes) = queue.recv().await {
            if let Err(e) = write.write_all(&bytes).await {
                let why = format!("writing failed: {e}");
                let _ = closed.send(Io::Closed { address, id, why });
                return;
            }
        }
    });
    Conn {
        id,
        peer,
        writes,
        reader,
        writer,
    }
}

/// The links file's JSON: the water's per-link counters, each modem's host link and traffic, and the
/// truth counters.
pub fn links_json(
    hub: &Hub,
    t_ns: u64,
    refused_truths: u64,
    unread_bytes: u64,
    stopped: bool,
) -> serde_json::Value {
    let node = |a: u8| hub.node(a).unwrap_or("?").to_owned();
    let links: Vec<serde_json::Value> = hub
        .link_stats()
        .iter()
        .map(|l| {
            serde_json::json!({
                "from": l.from,
                "to": l.to,
                "from_node": node(l.from),
                "to_node": node(l.to),
                "sent": l.sent,
                "heard": l.heard,
                "lost_dropout": l.lost_dropout,
                "lost_out_of_range": l.lost_out_of_range,
                "lost_collision": l.lost_collision,
                "lost_half_duplex": l.lost_half_duplex,
                "in_flight": l.in_flight,
            })
        })
        .collect();
    let modems: Vec<serde_json::Value> = hub
        .modem_stats()
        .iter()
        .map(|m| {
            serde_json::json!({
                "address": m.address,
                "node": m.node,
                "connected": m.connected,
                "connections": m.connections,
                "replaced": m.replaced,
                "from_host_bytes": m.from_host_bytes,
                "to_host_bytes": m.to_host_bytes,
                "to_host_dropped_bytes": m.to_host_dropped_bytes,
                "emissions": m.emissions,
                "emission_errors": m.emission_errors,
                "truths": m.truths,
                "truth_t_s": m.truth_t_ns.map(wire::s_from_ns),
            })
        })
        .collect();
    let truths = hub.truth_stats();
    serde_json::json!({
        "modem": hub.kind().name(),
        "t_s": wire::s_from_ns(t_ns),
        "stopped": stopped,
        "links": links,
        "modems": modems,
        "truths": {
            "accepted": truths.accepted,
            "stale": truths.stale,
            "unknown_node": truths.unknown_node,
            "refused": refused_truths,
        },
        "unread_bytes": unread_bytes,
    })
}

/// Writes the links and status files, where asked for.
#[allow(clippy::too_many_arguments)]
fn write_files(
    hub: &Hub,
    t_ns: u64,
    links_file: &Option<PathBuf>,
    status_file: &Option<PathBuf>,
    rejections: &Rejections,
    refused_truths: u64,
    unread_bytes: u64,
    stopped: bool,
) {
    if let Some(path) = links_file {
        write_json(
            path,
            &links_json(hub, t_ns, refused_truths, unread_bytes, stopped),
        );
    }
    if let Some(path) = status_file {
        let rejected: BTreeMap<String, u64> = rejections.rejected().into_iter().collect();
        let status = serde_json::json!({
            "member": "modem-sim",
            "t_s": wire::s_from_ns(t_ns),
            "accepted": rejections.accepted(),
            "rejected_inputs": rejections.rejected_total(),
            "rejected_by_key": rejected,
            "stopped": stopped,
        });
        write_json(path, &status);
    }
}

/// Writes `json` to `path` atomically: a temporary file beside it, renamed over it, so that a reader
/// never sees half of it. A failure is logged: the files are for reports, and must not stop the
/// modems.
fn write_json(path: &Path, json: &serde_json::Value) {
    let tmp = path.with_extension("json.tmp");
    let result =
        std::fs::write(&tmp, json.to_string() + "\n").and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = result {
        tracing::warn!(path = %path.display(), "cannot write the file: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        args: ModemSimArgs,
    }

    #[test]
    fn the_command_line_has_the_modems_listen_and_the_zenoh_one_apart() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
        let cli = Cli::try_parse_from([
            "modem-sim",
            "--mission",
            "m.toml",
            "--modem",
            "evologics",
            "--listen",
            "tcp:127.0.0.1:4000",
            "--zenoh-listen",
            "tcp/127.0.0.1:7447",
            "--connect",
            "tcp/127.0.0.1:7448",
            "--time-scale",
            "2",
            "--links-file",
            "links.json",
        ])
        .expect("the command line parses");
        let a = cli.args;
        assert_eq!(
            a.listen,
            Listen {
                host: "127.0.0.1".into(),
                base: 4000
            }
        );
        assert_eq!(a.modem, Some(ModemKind::EvoLogics));
        assert_eq!(a.process.bus.listen, ["tcp/127.0.0.1:7447"]);
        assert_eq!(a.process.bus.connect, ["tcp/127.0.0.1:7448"]);
        assert_eq!(a.process.clock, Clock::Wall, "the wall clock by default");
        assert_eq!(a.process.time_scale, 2.0);
        assert_eq!(a.links_file, Some(PathBuf::from("links.json")));
        let lockstep = Cli::try_parse_from([
            "modem-sim",
            "--mission",
            "m.toml",
            "--listen",
            "tcp:0.0.0.0:4000",
            "--clock",
            "lockstep",
        ])
        .unwrap();
        assert_eq!(lockstep.args.process.clock, Clock::Lockstep);
        assert_eq!(lockstep.args.modem, None);
        assert!(Cli::try_parse_from(["modem-sim", "--mission", "m.toml"]).is_err());
    }

    #[test]
    fn listen_addresses() {
        let l: Listen = "tcp:localhost:4000".parse().unwrap();
        assert_eq!(l.endpoint(1).as_deref(), Some("localhost:4001"));
        let v6: Listen = "tcp:::1:4000".parse().unwrap();
        assert_eq!(v6.endpoint(2).as_deref(), Some("[::1]:4002"));
        let bracketed: Listen = "tcp:[::1]:4000".parse().unwrap();
        assert_eq!(bracketed.endpoint(2).as_deref(), Some("[::1]:4002"));
        let top: Listen = "tcp:h:65534".parse().unwrap();
        assert_eq!(top.endpoint(1).as_deref(), Some("h:65535"));
        assert_eq!(top.endpoint(2), None);
        for bad in [
            "127.0.0.1:4000",
            "tcp:4000",
            "tcp::4000",
            "tcp:h:70000",
            "udp:h:1",
        ] {
            let e = bad.parse::<Listen>().expect_err(bad);
            assert!(e.contains("tcp:HOST:BASE"), "{e}");
        }
    }

    #[test]
    fn check_refuses_the_lockstep_clock_and_ports_past_65535() {
        let mission =
            navcore::mission::Mission::parse(include_str!("../config/default.toml"), "default")
                .unwrap();
        let listen: Listen = "tcp:127.0.0.1:4000".parse().unwrap();
        assert!(check(&mission, Clock::Wall, &listen).is_ok());
        match check(&mission, Clock::Lockstep, &listen) {
            Err(ProcessError::BadInput(why)) => assert!(why.contains("wall clock"), "{why}"),
            other => panic!("{other:?}"),
        }
        let high: Listen = "tcp:127.0.0.1:65534".parse().unwrap();
        match check(&mission, Clock::Wall, &high) {
            Err(ProcessError::BadInput(why)) => assert!(why.contains("65536"), "{why}"),
            other => panic!("{other:?}"),
        }
    }
}
