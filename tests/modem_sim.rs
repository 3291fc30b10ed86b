//! modem-sim's I/O: real gateway drivers over TCP against [`serve`] on the wall clock, with truths fed
//! from a channel (and, in one test, from a Zenoh router through [`run`]).

use std::time::{Duration, SystemTime};

use acoustic_modem_gateway::driver::{
    DriverConfig, ModemDriver, ModemEvent, Transmission, TxTiming, BROADCAST as NODE_BROADCAST,
};
use acoustic_modem_gateway::micromodem::MicroModemDriver;
use bus::driver::{ClockMode, DriverConfig as BusDriverConfig, WallClock};
use bus::gate::Rejections;
use bus::process::{Context, ProcessError, Shutdown};
use modem_sim::hub::{Hub, ModemKind};
use modem_sim::micromodem::{
    Generation, MicroModemConfig, PacketDurations, RateTiming, SimMicroModem,
};
use modem_sim::SimModem;
use navcore::mission::Mission;
use navstack::modem_sim::{bind, run, serve, Listen, RawTruth, Serve, Served};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use wire::vehicle::Truth;
use wire::Header;

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;
/// Every wait on a fact gives up after this.
const PATIENCE: Duration = Duration::from_secs(30);
const DEFAULT: &str = include_str!("../config/default.toml");
/// The AUV 1500 m from the beacon: 1 s of travel at 1500 m/s.
const AUV_M: [f64; 2] = [900.0, 1200.0];

fn mission() -> Mission {
    let text = DEFAULT
        .replace("range_noise_m = 1.0", "range_noise_m = 0.0")
        .replace("dropout_probability = 0.1", "dropout_probability = 0.0");
    Mission::parse(&text, "default").expect("the test mission parses")
}

/// A wall clock whose mission time is already 10 s old, and the epoch's Unix ns.
fn wall() -> (WallClock, i64) {
    let now = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap();
    let epoch_s = now.as_secs() - 10;
    let epoch = SystemTime::UNIX_EPOCH + Duration::from_secs(epoch_s);
    (
        WallClock {
            epoch,
            time_scale: 1.0,
        },
        epoch_s as i64 * S as i64,
    )
}

/// Micro-Modem 2s with short packets and a short boot, so that a test takes a few seconds.
fn quick_hub(mission: &Mission, epoch_unix_ns: i64, now_ns: u64) -> Hub {
    let rate = |bits_per_s| RateTiming {
        fixed_ns: 50 * MS,
        bits_per_s,
    };
    let modems: Vec<Box<dyn SimModem>> = (1..=2u8)
        .map(|address| {
            let mut c = MicroModemConfig::new(address, epoch_unix_ns, Generation::Mm2);
            c.boot_ns = 100 * MS;
            c.durations = PacketDurations {
                cycle_init_ns: 100 * MS,
                cycle_gap_ns: 50 * MS,
                mini_ns: 40 * MS,
                rates: [
                    rate(2560),
                    rate(5120),
                    rate(10240),
                    rate(20480),
                    rate(20480),
                    rate(40960),
                    rate(20480),
                ],
            };
            Box::new(SimMicroModem::new(c)) as Box<dyn SimModem>
        })
        .collect();
    Hub::with_modems(mission, ModemKind::MicroModem, modems, now_ns).expect("the hub")
}

fn truth_payload(mission: &str, node: &str, t_ns: u64, position_m: [f64; 2]) -> RawTruth {
    RawTruth {
        key: wire::keys::truth(mission, node),
        payload: wire::encode(&Truth {
            header: Header { t_ns, seq: 1 },
            position_m,
            velocity_mps: [0.0, 0.0],
        }),
    }
}

async fn within<T>(what: &str, f: impl std::future::Future<Output = T>) -> T {
    tokio::time::timeout(PATIENCE, f)
        .await
        .unwrap_or_else(|_| panic!("timed out: {what}"))
}

/// modem-sim's loop in a task, on two loopback listeners of port 0.
struct Sim {
    ports: [u16; 2],
    truths: mpsc::UnboundedSender<RawTruth>,
    stop: watch::Sender<bool>,
    task: JoinHandle<Result<Served, ProcessError>>,
    wall: WallClock,
    epoch_unix_ns: i64,
    mission: Mission,
}

impl Sim {
    async fn start(links_file: Option<std::path::PathBuf>, end_after: Duration) -> Self {
        let mission = mission();
        let (wall, epoch_unix_ns) = wall();
        let now = wall.now_ns();
        let hub = quick_hub(&mission, epoch_unix_ns, now);
        let mut listeners = Vec::new();
        let mut ports = [0u16; 2];
        for address in 1..=2u8 {
            let l = TcpListener::bind("127.0.0.1:0").await.unwrap();
            ports[usize::from(address) - 1] = l.local_addr().unwrap().port();
            listeners.push((address, l));
        }
        let (truths, rx) = mpsc::unbounded_channel();
        for (node, at) in [("beacon", [0.0, 0.0]), ("auv1", AUV_M)] {
            truths
                .send(truth_payload(&mission.name, node, now, at))
                .unwrap();
        }
        let (stop, shutdown) = Shutdown::manual();
        let task = tokio::spawn(serve(Serve {
            hub,
            listeners,
            truths: rx,
            mission: mission.name.clone(),
            wall,
            end_ns: now + end_after.as_nanos() as u64,
            shutdown,
            links_file,
            status_file: None,
            rejections: Rejections::new(),
        }));
        Sim {
            ports,
            truths,
            stop,
            task,
            wall,
            epoch_unix_ns,
            mission,
        }
    }

    async fn gateway(&self, node: u8) -> Gateway {
        let mut c = DriverConfig::new(node, self.epoch_unix_ns);
        c.micromodem2 = true;
        Gateway::connect(
            self.ports[usize::from(node)],
            Box::new(MicroModemDriver::new(c)),
            self.wall,
        )
        .await
    }

    async fn stop(self) -> Served {
        self.stop.send(true).unwrap();
        within("modem-sim stops", self.task)
            .await
            .unwrap()
            .expect("modem-sim stops cleanly")
    }
}

/// What a test gateway saw.
#[derive(Debug)]
enum Seen {
    Event(u64, ModemEvent),
    Closed,
}

/// A gateway: a real driver on a TCP connection, on the wall clock.
struct Gateway {
    seen: mpsc::UnboundedReceiver<Seen>,
    requests: mpsc::UnboundedSender<Transmission>,
    log: Vec<(u64, ModemEvent)>,
    task: JoinHandle<()>,
}

impl Gateway {
    async fn connect(port: u16, mut driver: Box<dyn ModemDriver>, wall: WallClock) -> Self {
        let mut stream = within("connecting", TcpStream::connect(("127.0.0.1", port)))
            .await
            .expect("modem-sim accepts");
        let (seen_tx, seen) = mpsc::unbounded_channel();
        let (requests, mut req_rx) = mpsc::unbounded_channel::<Transmission>();
        let task = tokio::spawn(async move {
            driver.connected(wall.now_ns());
            let mut buf = vec![0u8; 4096];
            loop {
                while let Some(bytes) = driver.poll_output() {
                    if stream.write_all(&bytes).await.is_err() {
                        let _ = seen_tx.send(Seen::Closed);
                        return;
                    }
                }
                while let Some(event) = driver.poll_event() {
                    let _ = seen_tx.send(Seen::Event(wall.now_ns(), event));
                }
                let deadline = driver.next_deadline_ns();
                let wake = deadline.map(|d| wall.instant_of(d));
                tokio::select! {
                    n = stream.read(&mut buf) => match n {
                        Ok(0) | Err(_) => {
                            let _ = seen_tx.send(Seen::Closed);
                            return;
                        }
                        Ok(n) => driver.receive_bytes(wall.now_ns(), &buf[..n]),
                    },
                    tx = req_rx.recv() => match tx {
                        Some(tx) => {
                            driver.transmit(wall.now_ns(), tx).expect("the driver takes the request");
                        }
                        None => return,
                    },
                    () = async {
                        match wake {
                            Some(at) => tokio::time::sleep_until(at).await,
                            None => std::future::pending().await,
                        }
                    } => driver.tick(wall.now_ns().max(deadline.unwrap_or(0))),
                }
            }
        });
        Gateway {
            seen,
            requests,
            log: Vec::new(),
            task,
        }
    }

    /// Waits for an event matching `pred` (or fails the test), keeping every event seen.
    async fn wait_for(
        &mut self,
        what: &str,
        pred: impl Fn(&ModemEvent) -> bool,
    ) -> (u64, ModemEvent) {
        if let Some(found) = self.log.iter().find(|(_, e)| pred(e)) {
            return found.clone();
        }
        within(what, async {
            loop {
                match self.seen.recv().await {
                    Some(Seen::Event(t, e)) => {
                        self.log.push((t, e.clone()));
                        if pred(&e) {
                            return (t, e);
                        }
                    }
                    Some(Seen::Closed) | None => panic!("{what}: the connection closed"),
                }
            }
        })
        .await
    }

    async fn ready(&mut self) {
        self.wait_for("the driver is ready", |e| matches!(e, ModemEvent::Ready))
            .await;
    }

    fn send(&self, payload: &[u8]) {
        self.send_timed(payload, TxTiming::Now);
    }

    fn send_timed(&self, payload: &[u8], timing: TxTiming) {
        self.requests
            .send(Transmission {
                dest: NODE_BROADCAST,
                payload: payload.to_vec(),
                timing,
                ack: false,
            })
            .unwrap();
    }

    async fn receives(&mut self, payload: &[u8]) -> Option<u64> {
        let (_, e) = self
            .wait_for(
                "the frame arrives",
                |e| matches!(e, ModemEvent::Received(r) if r.payload == payload),
            )
            .await;
        match e {
            ModemEvent::Received(r) => r.arrival_ns,
            _ => unreachable!(),
        }
    }
}

impl Drop for Gateway {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Reads a raw connection until modem-sim closes it.
async fn closed_by_peer(stream: &mut TcpStream) {
    let mut buf = [0u8; 1024];
    within("modem-sim closes the old connection", async {
        loop {
            match stream.read(&mut buf).await {
                Ok(0) | Err(_) => return,
                Ok(_) => {}
            }
        }
    })
    .await;
}

#[tokio::test]
async fn a_frame_gets_across_between_two_gateways() {
    let links = std::env::temp_dir().join(format!("modem-sim-links-{}.json", std::process::id()));
    let sim = Sim::start(Some(links.clone()), Duration::from_secs(3600)).await;
    let mut beacon = sim.gateway(0).await;
    let mut auv = sim.gateway(1).await;
    beacon.ready().await;
    auv.ready().await;
    // A synchronous ping on a whole second of mission time, as the beacon sends them.
    let t = (sim.wall.now_ns() + 2 * S).div_ceil(S) * S;
    beacon.send_timed(b"hello", TxTiming::At(t));
    let arrival = auv.receives(b"hello").await.expect("$CACST times it");
    let (_, sent) = beacon
        .wait_for("the beacon's modem says it sent", |e| {
            matches!(e, ModemEvent::Sent { .. })
        })
        .await;
    assert_eq!(
        sent,
        ModemEvent::Sent {
            dest: NODE_BROADCAST,
            tx_ns: Some(t)
        },
        "on the PPS edge"
    );
    // 1500 m at 1500 m/s, on the modems' own clocks: exact to the µs of $CACST, however late the
    // wall clock woke modem-sim.
    assert!(
        arrival.abs_diff(t + S) <= 1_000,
        "arrival {arrival} vs sent {t} + 1 s"
    );
    // A payload that is no truth is refused, and modem-sim goes on.
    sim.truths
        .send(RawTruth {
            key: wire::keys::truth(&sim.mission.name, "auv1"),
            payload: vec![0xff, 1, 2],
        })
        .unwrap();
    auv.send(b"back");
    beacon.receives(b"back").await;
    let served = sim.stop().await;
    assert!(served.interrupted);
    assert_eq!(served.refused_truths, 1);
    let stats = served.hub.modem_stats();
    assert_eq!((stats[0].emissions, stats[0].emission_errors), (1, 0));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&links).expect("the links file")).unwrap();
    let _ = std::fs::remove_file(&links);
    assert_eq!(json["stopped"], true, "{json}");
    assert_eq!(json["modem"], "micromodem");
    let link = json["links"]
        .as_array()
        .unwrap()
        .iter()
        .find(|l| l["from_node"] == "beacon" && l["to_node"] == "auv1")
        .expect("the beacon → auv1 link")
        .clone();
    assert_eq!(
        (link["sent"].clone(), link["heard"].clone()),
        (1.into(), 1.into())
    );
    assert_eq!(json["truths"]["refused"], 1);
}

#[tokio::test]
async fn a_second_connection_replaces_the_first() {
    let sim = Sim::start(None, Duration::from_secs(3600)).await;
    let mut beacon = sim.gateway(0).await;
    let mut old = within(
        "connecting",
        TcpStream::connect(("127.0.0.1", sim.ports[1])),
    )
    .await
    .unwrap();
    // The old host is the one connected: the modem powers up and announces itself to it.
    let mut buf = [0u8; 256];
    let n = within("the power-up banner", old.read(&mut buf))
        .await
        .unwrap();
    assert!(
        String::from_utf8_lossy(&buf[..n]).contains("$CAREV"),
        "{:?}",
        &buf[..n]
    );
    let mut auv = sim.gateway(1).await;
    closed_by_peer(&mut old).await;
    beacon.ready().await;
    auv.ready().await;
    beacon.send(b"to the new host");
    auv.receives(b"to the new host").await;
    let served = sim.stop().await;
    let modem = &served.hub.modem_stats()[1];
    assert_eq!((modem.connections, modem.replaced), (2, 1));
}

#[tokio::test]
async fn garbage_and_vanishing_hosts_do_not_stop_it() {
    let sim = Sim::start(None, Duration::from_secs(3600)).await;
    // A host that connects and leaves at once.
    drop(
        within(
            "connecting",
            TcpStream::connect(("127.0.0.1", sim.ports[1])),
        )
        .await
        .unwrap(),
    );
    // A host that sends garbage: binary, an endless line, broken sentences; then leaves.
    let mut noisy = within(
        "connecting",
        TcpStream::connect(("127.0.0.1", sim.ports[1])),
    )
    .await
    .unwrap();
    let mut garbage: Vec<u8> = (0..=255u8).cycle().take(20_000).collect();
    garbage.extend_from_slice(b"\r\n$CCCYC,,,,*ZZ\r\n$CCTXD,2,1,0,zz\r\n$\r\n");
    noisy.write_all(&garbage).await.unwrap();
    // The modem read all of it and still answers: ask until it does (it may still be booting).
    let mut heard = Vec::new();
    within("the modem answers after the garbage", async {
        let mut buf = [0u8; 4096];
        let mut ask = tokio::time::interval(Duration::from_millis(200));
        while !String::from_utf8_lossy(&heard).contains("$CACFG,SRC,2*") {
            tokio::select! {
                _ = ask.tick() => noisy.write_all(b"$CCCFQ,SRC\r\n").await.unwrap(),
                n = noisy.read(&mut buf) => heard.extend_from_slice(&buf[..n.unwrap()]),
            }
        }
    })
    .await;
    drop(noisy);
    let mut beacon = sim.gateway(0).await;
    let mut auv = sim.gateway(1).await;
    beacon.ready().await;
    auv.ready().await;
    beacon.send(b"still here");
    auv.receives(b"still here").await;
    let served = sim.stop().await;
    let modem = &served.hub.modem_stats()[1];
    assert_eq!(modem.connections, 3);
    assert!(modem.from_host_bytes >= garbage.len() as u64);
}

#[tokio::test]
async fn it_stops_at_the_mission_end() {
    let sim = Sim::start(None, Duration::from_millis(300)).await;
    let served = within("the mission ends", sim.task).await.unwrap().unwrap();
    assert!(!served.interrupted);
}

/// A port p with p and p + 1 both free: BASE = p − 1 for two modems.
fn free_base() -> u16 {
    for _ in 0..100 {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let p = l.local_addr().unwrap().port();
        if p < 1025 || p == u16::MAX {
            continue;
        }
        if std::net::TcpListener::bind(("127.0.0.1", p + 1)).is_ok() {
            return p - 1;
        }
    }
    panic!("no two free consecutive ports");
}

#[tokio::test]
async fn bind_listens_on_base_plus_address_and_names_a_busy_port() {
    let base = free_base();
    let listen: Listen = format!("tcp:127.0.0.1:{base}").parse().unwrap();
    let modems = [(1u8, "beacon".to_owned()), (2u8, "auv1".to_owned())];
    let listeners = bind(&listen, &modems).await.expect("both ports bind");
    let ports: Vec<(u8, u16)> = listeners
        .iter()
        .map(|(a, l)| (*a, l.local_addr().unwrap().port()))
        .collect();
    assert_eq!(ports, [(1, base + 1), (2, base + 2)]);
    // While they are held, binding again fails, naming the port and the modem.
    match bind(&listen, &modems).await {
        Err(ProcessError::Failed(why)) => {
            assert!(why.contains(&format!("127.0.0.1:{}", base + 1)), "{why}");
            assert!(why.contains("modem 1 (beacon)"), "{why}");
        }
        other => panic!("{other:?}"),
    }
}

// Zenoh needs the multi-thread scheduler.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn run_takes_truths_from_the_bus() {
    let (router, endpoint) = within(
        "opening the router",
        bus::session::open_loopback_router(&[], false, None),
    )
    .await
    .expect("router");
    let client = || async {
        within(
            "opening a client",
            bus::session::open(&bus::session::BusArgs::client(&endpoint)),
        )
        .await
        .expect("client")
    };
    let sim_session = client().await;
    let world = client().await;
    let mission = mission();
    let (wall, epoch_unix_ns) = wall();
    let base = free_base();
    let (stop, shutdown) = Shutdown::manual();
    let ctx = Context {
        mission: mission.clone(),
        session: sim_session.clone(),
        shutdown,
        driver: BusDriverConfig {
            mission: mission.name.clone(),
            end_ns: wall.now_ns() + 3600 * S,
            clock: ClockMode::Wall(wall),
            status_file: None,
        },
        rejections: Rejections::new(),
    };
    let listen: Listen = format!("tcp:127.0.0.1:{base}").parse().unwrap();
    let task = tokio::spawn(run(ctx, ModemKind::MicroModem, listen, None));
    // world-sim's part: the truths, again and again as world-sim publishes them.
    let name = mission.name.clone();
    let publisher = tokio::spawn(async move {
        let mut every = tokio::time::interval(Duration::from_millis(200));
        loop {
            every.tick().await;
            let t = wall.now_ns();
            for (node, at) in [("beacon", [0.0, 0.0]), ("auv1", AUV_M)] {
                let raw = truth_payload(&name, node, t, at);
                let _ = world.put(raw.key, raw.payload).await;
            }
        }
    });
    // The listeners come up once run has subscribed; connect when they do.
    let connect = |node: u8| async move {
        let port = base + u16::from(node) + 1;
        let stream = within("modem-sim listens", async {
            loop {
                if let Ok(s) = TcpStream::connect(("127.0.0.1", port)).await {
                    return s;
                }
                // Polling for the listener to exist.
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
        .await;
        drop(stream);
        let mut c = DriverConfig::new(node, epoch_unix_ns);
        c.micromodem2 = mission.modem.micromodem2;
        Gateway::connect(port, Box::new(MicroModemDriver::new(c)), wall).await
    };
    let mut beacon = connect(0).await;
    let mut auv = connect(1).await;
    beacon.ready().await;
    auv.ready().await;
    beacon.send(b"over zenoh");
    let arrival = auv.receives(b"over zenoh").await;
    assert!(arrival.is_some());
    stop.send(true).unwrap();
    within("run stops", task)
        .await
        .unwrap()
        .expect("run stops cleanly");
    publisher.abort();
    let _ = router.close().await;
}
