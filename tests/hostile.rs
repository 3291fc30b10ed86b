//! System tests of the stack under a hostile bus: an outside Zenoh session, attached through the run's
//! `--listen` endpoint, sends every key some process reads payloads that must be refused (garbage,
//! empty, wrong version, trailing bytes, impossible values, no or bad attachments, senders that do not
//! own the key, replays of genuine samples). The run must not notice (lockstep: the same report, digest
//! included, as a clean run) and must count what it refused. A last test starts the processes by hand
//! on a router that already has an outside subscriber, in both start orders.
//!
//! Every wait is on a fact (a process's exit, a sample on the bus) under a deadline; every process the
//! tests start is killed if a test fails.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde_json::Value;
use wire::channel::{Reception, Transmit};
use wire::keys::{self, Key};
use wire::nav::{Estimate, PlannerState};
use wire::origin::Origin;
use wire::sim::{Grant, Ready, Stop};
use wire::table::{members, publisher_allowed};
use wire::vehicle::{BeaconCommand, DeadReckoning, NavFix, Truth};
use wire::{encode, Header, WIRE_VERSION};
use zenoh::qos::CongestionControl;
use zenoh::sample::Locality;
use zenoh::{Session, Wait};

mod common;
use common::{free_port, logs, navstack, TestDir};

/// Bad payloads per key: 18 keys in the attack, 10 800 payloads in all.
const PER_KEY: usize = 600;

/// Genuine samples kept per key, to replay and to borrow payloads and attachments from.
const POOL: usize = 32;

/// The default mission's name (its keys' prefix).
const MISSION: &str = "default";

// ---------------------------------------------------------------------------------------------------
// Processes

/// A process started by a test, its stderr in `log`.
struct Proc {
    name: String,
    child: Child,
    log: PathBuf,
    status: Option<ExitStatus>,
}

/// Every process a test started. Dropped (the test passed, or failed and is unwinding), it asks those
/// still running to stop (SIGTERM: `navstack run` then stops its own processes), and kills any left
/// after 10 s.
#[derive(Default)]
struct Guard(Vec<Proc>);

impl Guard {
    /// Starts `cmd` with stdin closed, stdout to `stdout` (or nowhere) and stderr to `log`.
    fn spawn(&mut self, name: &str, mut cmd: Command, log: &Path, stdout: Option<&Path>) {
        let err = std::fs::File::create(log).expect("creating a log file");
        let out = match stdout {
            Some(path) => Stdio::from(std::fs::File::create(path).expect("creating a stdout file")),
            None => Stdio::null(),
        };
        let child = cmd
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        self.0.push(Proc {
            name: name.to_owned(),
            child,
            log: log.to_owned(),
            status: None,
        });
    }

    /// Waits until every process has exited; past `deadline` panics with their logs (and the drop kills
    /// them).
    fn wait_all(&mut self, deadline: Instant) -> Vec<ExitStatus> {
        loop {
            for p in &mut self.0 {
                if p.status.is_none() {
                    p.status = p.child.try_wait().expect("polling a child");
                }
            }
            if self.0.iter().all(|p| p.status.is_some()) {
                return self.0.iter().map(|p| p.status.unwrap()).collect();
            }
            if Instant::now() > deadline {
                let running: Vec<&str> = self
                    .0
                    .iter()
                    .filter(|p| p.status.is_none())
                    .map(|p| p.name.as_str())
                    .collect();
                panic!(
                    "still running at the deadline: {running:?}\n{}",
                    self.logs()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Whether every process is still running.
    fn all_running(&mut self) -> bool {
        self.0
            .iter_mut()
            .all(|p| matches!(p.child.try_wait(), Ok(None)))
    }

    fn logs(&self) -> String {
        let mut all = String::new();
        for p in &self.0 {
            all += &format!(
                "--- {} ({})\n{}\n",
                p.name,
                p.log.display(),
                std::fs::read_to_string(&p.log).unwrap_or_default()
            );
        }
        all
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        let mut running: Vec<&mut Proc> = self
            .0
            .iter_mut()
            .filter_map(|p| matches!(p.child.try_wait(), Ok(None)).then_some(p))
            .collect();
        for p in &running {
            if let Ok(pid) = i32::try_from(p.child.id()) {
                // SAFETY: kill(2) on a child we started and have not reaped, with a valid signal.
                unsafe {
                    libc::kill(pid, libc::SIGTERM);
                }
            }
        }
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            running.retain_mut(|p| matches!(p.child.try_wait(), Ok(None)));
            if running.is_empty() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        for p in running {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
    }
}

/// `navstack run` started in `dir` (results in `dir/out`), its report to `dir/stdout.json`.
struct Run {
    guard: Guard,
    out: PathBuf,
    stdout: PathBuf,
}

impl Run {
    fn start(dir: &Path, extra: &[&str]) -> Self {
        let out = dir.join("out");
        let stdout = dir.join("stdout.json");
        let mut cmd = navstack(&[]);
        cmd.args(["run", "--out", out.to_str().unwrap(), "--json"])
            .args(extra);
        let mut guard = Guard::default();
        guard.spawn("navstack run", cmd, &dir.join("stderr.log"), Some(&stdout));
        Self { guard, out, stdout }
    }

    /// Waits for the run to end under `timeout`; it must succeed. Its report.
    fn report(mut self, timeout: Duration) -> Value {
        let status = self.guard.wait_all(Instant::now() + timeout)[0];
        assert!(
            status.success(),
            "navstack run failed ({status}):\n{}\n{}",
            self.guard.logs(),
            logs(&self.out)
        );
        let text = std::fs::read_to_string(&self.stdout).unwrap();
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("report JSON on stdout: {e}: {text}"))
    }
}

// ---------------------------------------------------------------------------------------------------
// The outside session

/// A Zenoh client of the router at `endpoint`, waiting up to 30 s for it to come up.
fn open_client(endpoint: &str) -> Session {
    let mut config = zenoh::Config::default();
    let endpoints = format!("[{endpoint:?}]");
    for (key, value) in [
        ("mode", r#""client""#),
        ("scouting/multicast/enabled", "false"),
        ("connect/endpoints", endpoints.as_str()),
        ("connect/timeout_ms", "30000"),
        ("connect/exit_on_failure", "true"),
    ] {
        config
            .insert_json5(key, value)
            .unwrap_or_else(|e| panic!("zenoh config {key}: {e}"));
    }
    zenoh::open(config)
        .wait()
        .unwrap_or_else(|e| panic!("connecting to {endpoint}: {e}"))
}

/// A genuine sample: its payload and attachment, exactly as received.
#[derive(Clone, Debug)]
struct Recorded {
    payload: Vec<u8>,
    attachment: Vec<u8>,
}

/// What the outside subscriber has seen of the members' own traffic.
#[derive(Default)]
struct Seen {
    /// The first [`POOL`] genuine samples per key.
    pool: BTreeMap<String, Vec<Recorded>>,
    /// Genuine samples per key.
    genuine: BTreeMap<String, u64>,
    /// Samples whose origin does not name the key's publisher (there should be none: the test's own
    /// publications are not delivered back to it).
    foreign: u64,
    /// The highest step granted.
    last_grant: Option<u64>,
    /// The latest estimate's time (ns).
    last_estimate_ns: Option<u64>,
    /// Every Stop, in order.
    stops: Vec<Stop>,
}

/// The outside subscriber's record, shared with its callback.
#[derive(Default)]
struct Recorder {
    seen: Mutex<Seen>,
    changed: Condvar,
}

impl Recorder {
    fn lock(&self) -> MutexGuard<'_, Seen> {
        self.seen.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn record(&self, mission: &str, key: &str, payload: Vec<u8>, attachment: Option<Vec<u8>>) {
        let mut seen = self.lock();
        let owner = attachment
            .as_deref()
            .and_then(|a| wire::decode::<Origin>(a).ok())
            .zip(keys::parse(mission, key))
            .is_some_and(|(origin, parsed)| publisher_allowed(&parsed, &origin.sender));
        if !owner {
            seen.foreign += 1;
            return;
        }
        match keys::parse(mission, key) {
            Some(Key::SimGrant(_)) => {
                if let Ok(grant) = wire::decode::<Grant>(&payload) {
                    seen.last_grant = Some(seen.last_grant.unwrap_or(0).max(grant.step));
                }
            }
            Some(Key::SimStop) => {
                if let Ok(stop) = wire::decode::<Stop>(&payload) {
                    seen.stops.push(stop);
                }
            }
            Some(Key::Estimate(_)) => {
                if let Ok(e) = wire::decode::<Estimate>(&payload) {
                    seen.last_estimate_ns = Some(e.header.t_ns);
                }
            }
            _ => {}
        }
        *seen.genuine.entry(key.to_owned()).or_insert(0) += 1;
        // A joining Ready may have been sent before world-sim subscribed: the master never saw it,
        // so a replay of it is new to the master, as a late original would be, and rightly taken
        // (then ignored: the member has joined). Only the Readies of granted steps are replayed.
        let joining = matches!(keys::parse(mission, key), Some(Key::SimReady(_)))
            && wire::decode::<Ready>(&payload).is_ok_and(|r| r.step == Ready::JOINED);
        let pool = seen.pool.entry(key.to_owned()).or_default();
        if pool.len() < POOL && !joining {
            pool.push(Recorded {
                payload,
                attachment: attachment.unwrap_or_default(),
            });
        }
        drop(seen);
        self.changed.notify_all();
    }

    /// Waits until `done` holds, for at most until `deadline` (then panics naming `what`). Panics at once
    /// if `failed` holds instead.
    fn wait_for(
        &self,
        what: &str,
        deadline: Instant,
        failed: impl Fn(&Seen) -> bool,
        done: impl Fn(&Seen) -> bool,
    ) -> MutexGuard<'_, Seen> {
        let mut seen = self.lock();
        loop {
            if done(&seen) {
                return seen;
            }
            let now = Instant::now();
            if failed(&seen) || now >= deadline {
                let keys: Vec<(&String, &u64)> = seen.genuine.iter().collect();
                let stops = seen.stops.len();
                panic!("never saw {what} (genuine samples per key {keys:?}, {stops} stops)");
            }
            seen = self
                .changed
                .wait_timeout(seen, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
}

/// Subscribes `recorder` to everything of `mission` that other sessions publish, the clock's keys
/// included.
fn record(
    session: &Session,
    mission: &str,
    recorder: &Arc<Recorder>,
) -> Vec<zenoh::pubsub::Subscriber<()>> {
    keys::everything(mission)
        .into_iter()
        .map(|key| {
            let (r, m) = (recorder.clone(), mission.to_owned());
            session
                .declare_subscriber(key)
                .allowed_origin(Locality::Remote)
                .callback(move |sample| {
                    r.record(
                        &m,
                        sample.key_expr().as_str(),
                        sample.payload().to_bytes().into_owned(),
                        sample.attachment().map(|a| a.to_bytes().into_owned()),
                    )
                })
                .wait()
                .expect("subscribing to the mission")
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------------
// The attack

/// The members of a default-mission run: the four processes and the launcher's evaluator.
fn run_members() -> Vec<String> {
    vec![
        members::WORLD_SIM.to_owned(),
        members::BEACON_PLANNER.to_owned(),
        members::CHANNEL.to_owned(),
        members::localizer("auv1"),
        members::EVALUATOR.to_owned(),
    ]
}

/// The data keys of the default mission that some process reads.
fn data_keys() -> Vec<String> {
    let m = MISSION;
    vec![
        keys::acoustic_tx(m, "beacon"),
        keys::acoustic_tx(m, "auv1"),
        keys::truth(m, "beacon"),
        keys::truth(m, "auv1"),
        keys::acoustic_rx(m, "beacon"),
        keys::acoustic_rx(m, "auv1"),
        keys::dead_reckoning(m, "auv1"),
        keys::beacon_nav(m),
        keys::beacon_command(m),
        keys::estimate(m, "auv1"),
        keys::planner_state(m),
    ]
}

/// The clock's keys of the default mission (read by members and the master in lockstep only).
fn sim_keys() -> Vec<String> {
    let m = MISSION;
    let mut all = vec![keys::sim_stop(m)];
    for member in run_members() {
        all.push(keys::sim_grant(m, &member));
        all.push(keys::sim_ready(m, &member));
    }
    all
}

/// Who reads `key` in a default-mission run (report names; `evaluator` is the launcher's).
fn readers(key: &str, lockstep: bool) -> Vec<&'static str> {
    let (world, planner, channel, localizer, evaluator) = (
        "world-sim",
        "beacon-planner",
        "acoustic-channel-emulator",
        "localizer-auv1",
        "evaluator",
    );
    match keys::parse(MISSION, key).expect("a mission key") {
        Key::AcousticTx(_) | Key::Truth(_) => vec![channel, evaluator],
        Key::AcousticRx("beacon") => vec![planner, evaluator],
        Key::AcousticRx(_) => vec![localizer, evaluator],
        Key::DeadReckoning(_) => vec![localizer],
        Key::BeaconNav => vec![planner],
        Key::BeaconCommand => vec![world],
        Key::Estimate(_) | Key::PlannerState => vec![evaluator],
        Key::SimStop if lockstep => vec![world, planner, channel, localizer, evaluator],
        Key::SimGrant(member) if lockstep => [world, planner, channel, localizer, evaluator]
            .into_iter()
            .filter(|m| *m == member)
            .collect(),
        Key::SimReady(_) if lockstep => vec![world],
        _ => vec![],
    }
}

/// A small deterministic generator for garbage.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn bytes(&mut self, max: usize) -> Vec<u8> {
        let n = 1 + (self.next() as usize) % max;
        (0..n).map(|_| self.next() as u8).collect()
    }
}

const T_NS: u64 = 10_000_000_000;

fn header() -> Header {
    Header { t_ns: T_NS, seq: 0 }
}

/// A well-formed message for `key` (used when no genuine sample was recorded on it).
fn valid_message(key: &Key<'_>) -> Vec<u8> {
    match *key {
        Key::AcousticTx(_) => encode(&Transmit {
            header: header(),
            from: 0,
            frame: vec![1, 2, 3],
        }),
        Key::AcousticRx(_) => encode(&Reception {
            header: header(),
            from: 0,
            arrival_ns: T_NS / 2,
            frame: vec![1, 2, 3],
        }),
        Key::DeadReckoning(_) => encode(&DeadReckoning {
            header: header(),
            interval_s: 10.0,
            velocity_mps: [1.5, 0.0],
        }),
        Key::BeaconNav => encode(&NavFix {
            header: header(),
            position_m: [100.0, 100.0],
            heading_rad: 0.0,
        }),
        Key::BeaconCommand => encode(&BeaconCommand {
            header: header(),
            step: 1,
            turn_rad: 0.0,
            speed_mps: 1.5,
        }),
        Key::Truth(_) => encode(&Truth {
            header: header(),
            position_m: [0.0, 0.0],
            velocity_mps: [1.5, 0.0],
        }),
        Key::Estimate(_) => encode(&Estimate {
            header: header(),
            position_m: [0.0, 0.0],
            covariance_m2: [1.0, 0.0, 1.0],
            ranges_accepted: 0,
            ranges_rejected: 0,
        }),
        Key::PlannerState => encode(&PlannerState {
            header: header(),
            step: 1,
            turn_rad: 0.0,
            feasible: true,
            model: vec![],
        }),
        Key::SimGrant(_) => encode(&Grant {
            step: 0,
            t_ns: 0,
            expect: vec![],
            act: true,
            horizon_ns: None,
            wakers: vec![],
        }),
        Key::SimReady(member) => encode(&Ready {
            member: member.to_owned(),
            step: Ready::JOINED,
            next_event_ns: None,
            published: vec![],
            digest: 0,
            subscriptions: vec![],
            sink: false,
            passive: vec![],
            t_ns: 0,
        }),
        Key::SimStop => encode(&Stop {
            completed: true,
            reason: "forged".into(),
            steps: 1,
            digest: 0,
        }),
        other => panic!("no message for {other:?}"),
    }
}

/// A message for `key` that encodes well but holds an impossible value (NaN, a time after the
/// mission's end, a reception before its transmission, a Ready naming another member).
fn impossible_message(key: &Key<'_>) -> Vec<u8> {
    match *key {
        Key::AcousticTx(_) => encode(&Transmit {
            header: Header {
                t_ns: u64::MAX,
                seq: 0,
            },
            from: 0,
            frame: vec![1, 2, 3],
        }),
        Key::AcousticRx(_) => encode(&Reception {
            header: header(),
            from: 0,
            arrival_ns: T_NS * 2,
            frame: vec![1, 2, 3],
        }),
        Key::DeadReckoning(_) => encode(&DeadReckoning {
            header: header(),
            interval_s: f64::NAN,
            velocity_mps: [f64::NAN, 0.0],
        }),
        Key::BeaconNav => encode(&NavFix {
            header: header(),
            position_m: [f64::NAN, 100.0],
            heading_rad: f64::INFINITY,
        }),
        Key::BeaconCommand => encode(&BeaconCommand {
            header: header(),
            step: 1,
            turn_rad: f64::NAN,
            speed_mps: 1.5,
        }),
        Key::Truth(_) => encode(&Truth {
            header: header(),
            position_m: [f64::NAN, f64::NAN],
            velocity_mps: [1.5, 0.0],
        }),
        Key::Estimate(_) => encode(&Estimate {
            header: header(),
            position_m: [0.0, 0.0],
            covariance_m2: [f64::NAN, 0.0, 1.0],
            ranges_accepted: 0,
            ranges_rejected: 0,
        }),
        Key::PlannerState => encode(&PlannerState {
            header: header(),
            step: 1,
            turn_rad: f64::NAN,
            feasible: true,
            model: vec![],
        }),
        Key::SimReady(_) => encode(&Ready {
            member: "intruder".into(),
            step: 1,
            next_event_ns: Some(u64::MAX),
            published: vec![],
            digest: 0,
            subscriptions: vec![],
            sink: false,
            passive: vec![],
            t_ns: u64::MAX,
        }),
        Key::SimGrant(_) | Key::SimStop => valid_message(key),
        other => panic!("no message for {other:?}"),
    }
}

/// The kinds of bad payload, in the order the attack cycles through them on every key.
const CLASSES: [&str; 10] = [
    "garbage",
    "empty",
    "wrong version",
    "trailing bytes",
    "impossible values",
    "no attachment",
    "non-owner sender",
    "replay",
    "undecodable attachment",
    "attachment with trailing bytes",
];

/// What the attack sent.
#[derive(Debug, Default)]
struct Attack {
    /// Payloads per key.
    sent: BTreeMap<String, u64>,
    /// Of which exact replays of genuine samples, per key.
    replays: BTreeMap<String, u64>,
    /// Payloads per kind.
    classes: BTreeMap<&'static str, u64>,
    elapsed: Duration,
}

impl Attack {
    fn total(&self) -> u64 {
        self.sent.values().sum()
    }
}

/// How long the attacker pauses after each round of one payload per key: about 20 000 payloads a
/// second. The router forwards outsiders' traffic best effort, so a burst faster than a process takes
/// it in (one thread takes in its bus and runs its node) is shed on the way, and what never arrives is
/// never counted: unpaced, 13 200 payloads in 30 ms lost 51 of world-sim's 600 on one key.
const ROUND_PAUSE: Duration = Duration::from_millis(1);

/// Publishes [`PER_KEY`] bad payloads on every key of `keys`, round-robin and paced by
/// [`ROUND_PAUSE`], from declared publishers that block rather than drop under congestion. Bodies and
/// attachments come from `pool` (genuine samples) where the kind needs them: a genuine attachment is
/// an already-seen sequence number, so its payload is a duplicate whatever its body. Exact replays
/// aside, no clock key gets a genuine attachment on a payload that decodes, and no key gets another
/// key's attachment.
fn attack(session: &Session, keys_: &[String], pool: &BTreeMap<String, Vec<Recorded>>) -> Attack {
    let started = Instant::now();
    let publishers: Vec<_> = keys_
        .iter()
        .map(|k| {
            session
                .declare_publisher(k.clone())
                .congestion_control(CongestionControl::Block)
                .allowed_destination(Locality::Remote)
                .wait()
                .expect("declaring a publisher")
        })
        .collect();
    let candidates = [
        "intruder",
        members::WORLD_SIM,
        members::BEACON_PLANNER,
        members::CHANNEL,
        members::EVALUATOR,
        "localizer-auv1",
        "localizer-auv2",
        "vehicle-auv2",
        "acoustic-modem-gateway-auv9",
    ];
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut log = Attack::default();
    let mut intruder_seq = 0u64;
    for i in 0..PER_KEY {
        for (key, publisher) in keys_.iter().zip(&publishers) {
            let parsed = keys::parse(MISSION, key).expect("a mission key");
            let sim = matches!(parsed, Key::SimGrant(_) | Key::SimStop | Key::SimReady(_));
            let genuine = pool.get(key).filter(|p| !p.is_empty());
            let sample = genuine.map(|p| &p[i % p.len()]);
            let valid = sample.map_or_else(|| valid_message(&parsed), |s| s.payload.clone());
            intruder_seq += 1;
            let intruder = encode(&Origin {
                sender: "intruder".into(),
                incarnation: 0xbad,
                seq: intruder_seq,
            });
            // Every other payload of the kinds below carries a genuine attachment, when there is one.
            let borrowed = match sample {
                Some(s) if (i / CLASSES.len()) % 2 == 1 => s.attachment.clone(),
                _ => intruder.clone(),
            };
            let mut class = CLASSES[i % CLASSES.len()];
            let (payload, attachment): (Vec<u8>, Option<Vec<u8>>) = match class {
                "garbage" => {
                    let mut junk = rng.bytes(48);
                    if i % 20 == 0 {
                        (junk, Some(intruder))
                    } else {
                        let mut att = rng.bytes(24);
                        att[0] = 0xff;
                        junk[0] = 0xff;
                        (junk, Some(att))
                    }
                }
                "empty" => (Vec::new(), Some(borrowed)),
                "wrong version" => {
                    let mut p = valid;
                    p[0] = WIRE_VERSION.wrapping_add(1);
                    (p, Some(borrowed))
                }
                "trailing bytes" => {
                    let mut p = valid;
                    p.push(0);
                    (p, Some(borrowed))
                }
                "impossible values" => (
                    impossible_message(&parsed),
                    Some(if sim { intruder } else { borrowed }),
                ),
                "no attachment" => (valid, None),
                "non-owner sender" => {
                    let senders: Vec<&str> = candidates
                        .iter()
                        .copied()
                        .filter(|s| !publisher_allowed(&parsed, s))
                        .collect();
                    let sender = senders[i % senders.len()];
                    assert!(!publisher_allowed(&parsed, sender));
                    let origin = Origin {
                        sender: sender.into(),
                        incarnation: 0xbad,
                        seq: intruder_seq,
                    };
                    (valid, Some(encode(&origin)))
                }
                "replay" => match sample {
                    Some(s) => {
                        *log.replays.entry(key.clone()).or_insert(0) += 1;
                        (s.payload.clone(), Some(s.attachment.clone()))
                    }
                    None => {
                        // Nothing genuine to replay on this key: an origin naming a non-owner instead.
                        class = "non-owner sender";
                        (valid, Some(intruder))
                    }
                },
                "undecodable attachment" => {
                    let mut att = borrowed;
                    att[0] = WIRE_VERSION.wrapping_add(1);
                    (valid, Some(att))
                }
                "attachment with trailing bytes" => {
                    let mut att = borrowed;
                    att.push(7);
                    (valid, Some(att))
                }
                other => unreachable!("{other}"),
            };
            let put = publisher.put(payload);
            let published = match attachment {
                Some(att) => put.attachment(att).wait(),
                None => put.wait(),
            };
            published.expect("publishing");
            *log.sent.entry(key.clone()).or_insert(0) += 1;
            *log.classes.entry(class).or_insert(0) += 1;
        }
        std::thread::sleep(ROUND_PAUSE);
    }
    log.elapsed = started.elapsed();
    log
}

// ---------------------------------------------------------------------------------------------------
// Reports

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The report without what depends on the wall clock, the OS or the traffic of other sessions.
fn deterministic_part(report: &Value) -> Value {
    let mut r = report.clone();
    let o = r.as_object_mut().unwrap();
    for key in [
        "wall_time_s",
        "real_time_factor",
        "evaluator_rejected_inputs",
    ] {
        o.remove(key);
    }
    for p in o["processes"].as_array_mut().unwrap() {
        let p = p.as_object_mut().unwrap();
        for key in ["pid", "rejected_inputs", "rejected_by_key"] {
            p.remove(key);
        }
    }
    r
}

/// Payloads refused per process (report names, `evaluator` included) and key.
fn refused(report: &Value) -> BTreeMap<String, BTreeMap<String, u64>> {
    let mut all = BTreeMap::new();
    for p in report["processes"].as_array().unwrap() {
        let by_key = p["rejected_by_key"]
            .as_object()
            .unwrap()
            .iter()
            .map(|(k, n)| (k.clone(), n.as_u64().unwrap()))
            .collect::<BTreeMap<_, _>>();
        assert_eq!(
            by_key.values().sum::<u64>(),
            p["rejected_inputs"].as_u64().unwrap(),
            "{p}"
        );
        all.insert(p["name"].as_str().unwrap().to_owned(), by_key);
    }
    all
}

fn total_refused(report: &Value) -> u64 {
    report["processes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["rejected_inputs"].as_u64().unwrap())
        .sum::<u64>()
        + report["evaluator_rejected_inputs"].as_u64().unwrap()
}

/// Payloads sent on keys somebody reads, and the sum over readers (what every reader counting every
/// payload it gets would total).
fn expected_refusals(attack: &Attack, lockstep: bool) -> (u64, u64) {
    let mut on_read = 0;
    let mut deliveries = 0;
    for (key, n) in &attack.sent {
        let r = readers(key, lockstep).len() as u64;
        if r > 0 {
            on_read += n;
        }
        deliveries += n * r;
    }
    (on_read, deliveries)
}

/// Checks every process's refusals, key by key, against what the attack sent: each bad payload is
/// refused once by every process that reads its key, and nothing is refused on a key a process does
/// not read. Exact replays may go uncounted where `replay_passes` says so (the lockstep clock's keys; on
/// the wall clock, a replay of a genuine payload the bus dropped is new to its reader). With `exact`,
/// nothing genuine is refused either (lockstep); on the wall clock the nodes refuse genuine inputs that
/// come too late (a beacon command for a step already past), so the counts may be higher. The
/// evaluator reports only its total.
fn check_counts(
    report: &Value,
    attack: &Attack,
    lockstep: bool,
    exact: bool,
    replay_passes: impl Fn(&str) -> bool,
) {
    let counts = refused(report);
    let most = |sent: u64| if exact { sent } else { u64::MAX };
    let mut evaluator = (0, 0);
    for (key, &sent) in &attack.sent {
        let least = if replay_passes(key) {
            sent - attack.replays.get(key).copied().unwrap_or(0)
        } else {
            sent
        };
        for reader in readers(key, lockstep) {
            if reader == "evaluator" {
                evaluator.0 += least;
                evaluator.1 += sent;
                continue;
            }
            let n = counts[reader].get(key).copied().unwrap_or(0);
            assert!(
                (least..=most(sent)).contains(&n),
                "{reader} refused {n} payloads on {key}; {least}..={sent} were bad"
            );
        }
    }
    for (process, by_key) in &counts {
        for key in by_key.keys() {
            assert!(
                readers(key, lockstep).contains(&process.as_str()),
                "{process} refused payloads on {key}, which it does not read: {by_key:?}"
            );
        }
    }
    let n = report["evaluator_rejected_inputs"].as_u64().unwrap();
    assert!(
        (evaluator.0..=most(evaluator.1)).contains(&n),
        "the evaluator refused {n}; {}..={} were bad",
        evaluator.0,
        evaluator.1
    );
}

// ---------------------------------------------------------------------------------------------------
// The tests

/// Starts the attack on a running `navstack run` once it is under way, and checks it ended well before
/// the run. Returns what was sent.
fn attack_run(session: &Session, recorder: &Recorder, lockstep: bool, clean_steps: u64) -> Attack {
    let mut wanted = data_keys();
    if lockstep {
        wanted.extend(run_members().iter().map(|m| keys::sim_grant(MISSION, m)));
        wanted.extend(run_members().iter().map(|m| keys::sim_ready(MISSION, m)));
    }
    let estimate = keys::estimate(MISSION, "auv1");
    let deadline = Instant::now() + Duration::from_secs(30);
    // Under way: an estimate, and a genuine sample on every key we borrow from.
    let pool = recorder
        .wait_for(
            "the run under way (a genuine sample on every key)",
            deadline,
            |s| !s.stops.is_empty(),
            |s| {
                s.genuine.contains_key(&estimate)
                    && wanted
                        .iter()
                        .all(|k| s.pool.get(k).is_some_and(|p| !p.is_empty()))
            },
        )
        .pool
        .clone();
    if lockstep {
        // Replayed grants must be older than any step a member could still republish for (the last two).
        let newest = run_members()
            .iter()
            .flat_map(|m| &pool[&keys::sim_grant(MISSION, m)])
            .filter_map(|r| wire::decode::<Grant>(&r.payload).ok())
            .map(|g| g.step)
            .max()
            .unwrap();
        drop(recorder.wait_for(
            "five more steps",
            deadline,
            |s| !s.stops.is_empty(),
            |s| s.last_grant.is_some_and(|g| g >= newest + 5),
        ));
    }
    let mut keys_ = data_keys();
    keys_.extend(sim_keys());
    let log = attack(session, &keys_, &pool);
    let seen = recorder.lock();
    assert!(seen.stops.is_empty(), "the run ended during the attack");
    assert_eq!(seen.foreign, 0, "the recorder saw only members");
    if lockstep {
        let step = seen.last_grant.unwrap();
        assert!(
            step * 4 < clean_steps * 3,
            "the attack must end well before the run: it ended at step {step} of {clean_steps}"
        );
        eprintln!("attack ended at step {step} of {clean_steps}");
    } else {
        let t = seen.last_estimate_ns.unwrap() as f64 / 1e9;
        assert!(t < 5400.0, "the attack ended at t = {t} s of 7200 s");
        eprintln!("attack ended at t = {t} s of mission time");
    }
    log
}

#[test]
fn a_hostile_session_changes_nothing_in_lockstep_and_every_bad_payload_is_counted() {
    let dir = TestDir::new("hostile-lockstep");
    // The default mission for four hours instead of two: the attack takes a fixed wall time, and
    // must end well before the run does, however fast the clock's steps go.
    let mission = dir.path().join("default-4h.toml");
    let text = include_str!("../config/default.toml");
    assert!(text.contains("\nsteps = 720 "));
    std::fs::write(&mission, text.replace("\nsteps = 720 ", "\nsteps = 1440 ")).unwrap();
    let mission = mission.to_str().unwrap();
    let t0 = Instant::now();
    let clean_dir = dir.path().join("clean");
    std::fs::create_dir_all(&clean_dir).unwrap();
    let clean = Run::start(&clean_dir, &[mission, "--seed", "5"]).report(Duration::from_secs(120));
    let clean_s = t0.elapsed().as_secs_f64();
    assert_eq!(total_refused(&clean), 0, "a clean run refuses nothing");
    let clean_steps = clean["steps"].as_u64().unwrap();

    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let hostile_dir = dir.path().join("hostile");
    std::fs::create_dir_all(&hostile_dir).unwrap();
    let t1 = Instant::now();
    let run = Run::start(
        &hostile_dir,
        &[mission, "--seed", "5", "--listen", &endpoint],
    );
    let session = open_client(&endpoint);
    let recorder = Arc::new(Recorder::default());
    let _subscriber = record(&session, MISSION, &recorder);
    let log = attack_run(&session, &recorder, true, clean_steps);
    let hostile = run.report(Duration::from_secs(120));
    let hostile_s = t1.elapsed().as_secs_f64();

    let (on_read, deliveries) = expected_refusals(&log, true);
    let counts = refused(&hostile);
    eprintln!(
        "lockstep: sent {} bad payloads ({:?}) in {:.2} s, {} replays; clean run {clean_s:.1} s, \
         hostile run {hostile_s:.1} s; refused {} (evaluator {}), {deliveries} deliveries to readers",
        log.total(),
        log.classes,
        log.elapsed.as_secs_f64(),
        log.replays.values().sum::<u64>(),
        total_refused(&hostile),
        hostile["evaluator_rejected_inputs"],
    );
    eprintln!("refused per process and key: {counts:#?}");
    assert!(log.total() >= 10_000);
    assert_eq!(
        deterministic_part(&hostile),
        deterministic_part(&clean),
        "the hostile session changed the run"
    );
    assert!(hostile["processes"]
        .as_array()
        .unwrap()
        .iter()
        .all(|p| p["exit_code"] == 0));
    assert!(
        total_refused(&hostile) >= on_read,
        "refused {} of {on_read} bad payloads on keys with readers",
        total_refused(&hostile)
    );
    // Keys exactly one process reads, all published while it was subscribed: every payload refused
    // exactly once (the replays too: their sequence numbers were taken).
    // Every reader of every key, exactly, replays of grants and Readies included: the master's own
    // repeats are new publications, so a replay is a duplicate and refused.
    check_counts(&hostile, &log, true, true, |_| false);
    for (process, key) in [
        ("localizer-auv1", keys::dead_reckoning(MISSION, "auv1")),
        ("beacon-planner", keys::beacon_nav(MISSION)),
        ("world-sim", keys::beacon_command(MISSION)),
    ] {
        assert_eq!(
            counts[process].get(&key).copied(),
            Some(log.sent[&key]),
            "{process} on {key}"
        );
    }
}

#[test]
fn a_hostile_session_on_the_wall_clock_is_refused_and_the_auv_stays_localised() {
    let dir = TestDir::new("hostile-wall");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let t0 = Instant::now();
    let run = Run::start(
        dir.path(),
        &[
            "--seed",
            "5",
            "--clock",
            "wall",
            "--time-scale",
            "200",
            "--listen",
            &endpoint,
        ],
    );
    let session = open_client(&endpoint);
    let recorder = Arc::new(Recorder::default());
    let _subscriber = record(&session, MISSION, &recorder);
    let log = attack_run(&session, &recorder, false, 0);
    let report = run.report(Duration::from_secs(90));
    let wall_s = t0.elapsed().as_secs_f64();
    let (on_read, deliveries) = expected_refusals(&log, false);
    let counts = refused(&report);
    eprintln!(
        "wall: sent {} bad payloads in {:.2} s; run {wall_s:.1} s; refused {} (evaluator {}), \
         {on_read} on keys with readers, {deliveries} deliveries to readers; rms {}",
        log.total(),
        log.elapsed.as_secs_f64(),
        total_refused(&report),
        report["evaluator_rejected_inputs"],
        report["auvs"][0]["true_error_m"]["rms"],
    );
    eprintln!("refused per process and key: {counts:#?}");
    assert_eq!(report["completed"], true);
    assert!(report["processes"]
        .as_array()
        .unwrap()
        .iter()
        .all(|p| p["exit_code"] == 0 && p["restarts"] == 0));
    let rms = f(&report["auvs"][0]["true_error_m"]["rms"]);
    assert!(rms < 6.0, "true error RMS {rms} m");
    assert!(
        total_refused(&report) >= on_read,
        "refused {} of {on_read} bad payloads on keys with readers",
        total_refused(&report)
    );
    // Every bad payload counted by every reader. Not exactly: genuine publishers drop rather than block
    // on the wall clock (a replay of a payload the bus dropped is new to its reader), and late genuine
    // inputs are refused too.
    check_counts(&report, &log, false, false, |_| true);
}

#[test]
fn joins_do_not_depend_on_who_else_subscribes() {
    let dir = TestDir::new("hostile-joins");
    let mission_name = "hostile-join";
    let default =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/default.toml"))
            .unwrap();
    let text = default
        .replacen(
            "name = \"default\"",
            &format!("name = \"{mission_name}\""),
            1,
        )
        .replacen("steps = 720 ", "steps = 60 ", 1);
    assert!(text.contains("steps = 60 ") && text.contains(mission_name));
    let mission = dir.path().join(format!("{mission_name}.toml"));
    std::fs::write(&mission, text).unwrap();
    let mission = mission.to_str().unwrap();

    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = Guard::default();
    let mut cmd = navstack(&[]);
    cmd.args(["router", "--listen", &endpoint]);
    router.spawn("navstack router", cmd, &dir.path().join("router.log"), None);
    // The outside subscriber is on the router before any process.
    let session = open_client(&endpoint);
    let recorder = Arc::new(Recorder::default());
    let _subscriber = record(&session, mission_name, &recorder);

    let processes: [(&str, &str, &[&str]); 4] = [
        ("world-sim", env!("CARGO_BIN_EXE_world-sim"), &[]),
        ("beacon-planner", env!("CARGO_BIN_EXE_beacon-planner"), &[]),
        (
            "acoustic-channel-emulator",
            env!("CARGO_BIN_EXE_acoustic-channel-emulator"),
            &[],
        ),
        (
            "localizer-auv1",
            env!("CARGO_BIN_EXE_survey-auv-localizer"),
            &["--auv", "auv1"],
        ),
    ];
    for iteration in 0..8 {
        let started = Instant::now();
        let mut order: Vec<usize> = vec![0, 1, 2, 3];
        if iteration % 2 == 0 {
            order.rotate_left(1); // world-sim last
        }
        let mut guard = Guard::default();
        for &i in &order {
            let (name, exe, extra) = processes[i];
            let mut cmd = Command::new(exe);
            cmd.args(extra)
                .args(["--mission", mission, "--connect", &endpoint]);
            let log = dir.path().join(format!("{iteration}-{name}.log"));
            guard.spawn(name, cmd, &log, None);
        }
        let statuses = guard.wait_all(started + Duration::from_secs(30));
        assert!(
            statuses.iter().all(ExitStatus::success),
            "iteration {iteration} (order {order:?}): {statuses:?}\n{}",
            guard.logs()
        );
        let seen = recorder.wait_for(
            "the run's Stop",
            started + Duration::from_secs(30),
            |_| false,
            |s| s.stops.len() > iteration,
        );
        let stop = &seen.stops[iteration];
        assert!(stop.completed, "{stop:?}");
        // The same mission and seed: the same run, whichever process started first.
        let first = &seen.stops[0];
        assert_eq!((stop.steps, stop.digest), (first.steps, first.digest));
        drop(seen);
        assert!(
            router.all_running(),
            "the router stopped:\n{}",
            router.logs()
        );
        eprintln!(
            "iteration {iteration}: world-sim {}, {:.2} s",
            if iteration % 2 == 0 { "last" } else { "first" },
            started.elapsed().as_secs_f64()
        );
    }
}
