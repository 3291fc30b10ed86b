//! System tests of `navstack rehearse` (DESIGN 1.1, 5.6): the field layout on one machine, a bus per
//! vehicle, real gateways speaking each modem's protocol to modem-sim over TCP, every process on the
//! wall clock at 10x (the S2C at 5x).
//!
//! - With each modem kind, the mission completes and the AUVs stay localised (their error within
//!   twice the lockstep run's of the same mission, plus a metre), with the pings delivered that the
//!   channel's loss allows.
//! - Nothing crosses between the vehicles' buses: an observer on each vehicle's router sees only that
//!   vehicle's keys (and sees them: the check is not vacuous).
//! - With `--netns` (as root; otherwise `SKIPPED`), each vehicle and the water are network namespaces:
//!   each vehicle's processes run in its namespace and the rest in the water's, a vehicle has a
//!   route to the water and none to another vehicle, each vehicle's bus carries only
//!   its own keys (its router's census), and the namespaces are gone when the rehearsal ends, also
//!   when it is stopped by a signal, with every process it started.
//! - With two-way travel time (Micro-Modem `$CCMPC`), the AUVs take turns to range and stay localised
//!   (the same bound, against the lockstep run of the two-way mission).
//! - The modems gone for 30 s mid-mission (modem-sim, started by the test for `--modem-endpoint`,
//!   killed and started again): every gateway is back within 5 s of the modems, and the mission
//!   completes.
//!
//! Slow (40 s to 2 min of wall time each): run with `--features slow-tests`, as `.ci/run` does. Every
//! wait is on a fact (a file, a message on a bus, a process's exit) under a deadline; processes are
//! killed when a test fails.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;
use wire::channel::{LinkState, ModemLink};

const NAVSTACK: &str = env!("CARGO_BIN_EXE_navstack");
const TWO_AUVS: &str = "tests/missions/rehearse-2auv.toml";
const OUTAGE: &str = "tests/missions/rehearse-outage.toml";
const TWTT: &str = "tests/missions/rehearse-twtt.toml";
const SCALE: &str = "10";
/// The S2C's clock is a counter read over the socket (`AT?CLOCK`): the host's latency in that reading,
/// times the time scale, is a range bias. At 5x it stays well inside the test's bound on a loaded
/// machine (README, "Rehearsal").
const SCALE_S2C: &str = "5";

fn mission(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// A child process killed when dropped (a failing test leaves nothing running).
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(args: &[&str], stdout: &Path, stderr: &Path) -> Running {
    let child = Command::new(NAVSTACK)
        .args(args)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(stdout).expect("stdout file"))
        .stderr(std::fs::File::create(stderr).expect("stderr file"))
        .spawn()
        .expect("navstack starts");
    Running(child)
}

/// Waits for `what` to be true, polling every 20 ms, up to `deadline`.
fn wait_for<T>(what: &str, deadline: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(start.elapsed() < deadline, "waited {deadline:?} for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn json_file(path: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// Waits for the rehearsal to exit successfully and returns its report.
fn report_of(mut run: Running, stdout: &Path, stderr: &Path, deadline: Duration) -> Value {
    let status = wait_for("the rehearsal to end", deadline, || {
        run.0.try_wait().expect("try_wait")
    });
    let err = std::fs::read_to_string(stderr).unwrap_or_default();
    assert!(status.success(), "rehearse exited with {status}: {err}");
    serde_json::from_str(&std::fs::read_to_string(stdout).expect("stdout")).expect("a JSON report")
}

/// The lockstep run's true RMS error per AUV, for the same mission.
fn lockstep_rms(mission: &Path, out: &Path) -> Vec<f64> {
    let output = Command::new(NAVSTACK)
        .args(["run", "--in-process", "--json", "--out"])
        .arg(out)
        .arg(mission)
        .output()
        .expect("navstack run");
    assert!(output.status.success());
    let report: Value = serde_json::from_slice(&output.stdout).expect("JSON");
    rms(&report)
}

fn rms(report: &Value) -> Vec<f64> {
    report["auvs"]
        .as_array()
        .expect("auvs")
        .iter()
        .map(|a| a["true_error_m"]["rms"].as_f64().expect("rms"))
        .collect()
}

/// Every key published on a bus, and what its gateway reported of its link (when seen, the state).
#[derive(Default)]
struct Seen {
    keys: BTreeSet<String>,
    links: Vec<(Instant, LinkState)>,
}

/// A Zenoh client on one vehicle's router, recording what goes by on it.
struct Observer {
    seen: Arc<Mutex<Seen>>,
    _session: zenoh::Session,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

async fn observe(endpoint: &str, mission: &str) -> Observer {
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", r#""client""#.to_owned()),
        ("connect/endpoints", format!(r#"["{endpoint}"]"#)),
        ("scouting/multicast/enabled", "false".into()),
    ] {
        config.insert_json5(key, &value).expect(key);
    }
    let session = tokio::time::timeout(Duration::from_secs(10), zenoh::open(config))
        .await
        .expect("opening an observer in time")
        .expect("an observer session");
    let seen = Arc::new(Mutex::new(Seen::default()));
    let sink = seen.clone();
    let subscriber = tokio::time::timeout(
        Duration::from_secs(10),
        session
            .declare_subscriber(format!("navstack/{mission}/**"))
            .callback(move |sample| {
                let key = sample.key_expr().to_string();
                let mut seen = sink.lock().unwrap();
                if key.ends_with("/link") {
                    if let Ok(link) = wire::decode::<ModemLink>(&sample.payload().to_bytes()) {
                        seen.links.push((Instant::now(), link.state));
                    }
                }
                seen.keys.insert(key);
            }),
    )
    .await
    .expect("subscribing in time")
    .expect("a subscription");
    Observer {
        seen,
        _session: session,
        _subscriber: subscriber,
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .expect("a runtime")
}

/// The keys a vehicle's bus may carry: its own sensors, frames, link, estimate or plan, and its
/// processes' statuses. Anything else (another vehicle's, the simulation's truth, the clock) crossed.
fn allowed_on(mission: &str, node: &str, key: &str) -> bool {
    let own = |rest: &str| key == format!("navstack/{mission}/{rest}");
    let common = own(&format!("acoustic/tx/{node}"))
        || own(&format!("acoustic/rx/{node}"))
        || own(&format!("modem/{node}/link"))
        || own(&format!("status/acoustic-modem-gateway-{node}"));
    if node == "beacon" {
        common
            || own("vehicle/beacon/nav")
            || own("vehicle/beacon/command")
            || own("beacon/state")
            || own("beacon/plan")
            || own("status/beacon-planner")
    } else {
        common
            || own(&format!("vehicle/{node}/dr"))
            || own(&format!("auv/{node}/estimate"))
            || own(&format!("status/localizer-{node}"))
    }
}

/// A rehearsal of `m` with `modem` at `scale` (and `extra` flags), started in `dir`: the process, its
/// out directory, stdout and stderr.
fn start_rehearsal(
    m: &Path,
    modem: &str,
    scale: &str,
    extra: &[&str],
    dir: &Path,
) -> (Running, PathBuf, PathBuf, PathBuf) {
    let out = dir.join("run");
    let (stdout, stderr) = (dir.join("stdout.json"), dir.join("stderr.log"));
    let mut args = vec![
        "rehearse",
        m.to_str().unwrap(),
        "--modem",
        modem,
        "--time-scale",
        scale,
        "--json",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(extra);
    let run = spawn(&args, &stdout, &stderr);
    (run, out, stdout, stderr)
}

/// Whether this test can make network namespaces (root); if not it says so, and passes.
fn can_make_namespaces(tag: &str) -> bool {
    // SAFETY: geteuid has no preconditions and cannot fail.
    let root = unsafe { libc::geteuid() } == 0;
    if !root {
        eprintln!("SKIPPED: {tag}: not root (network namespaces need root)");
    }
    root
}

/// `ip ARGS`: what it printed, or why it failed.
fn ip(args: &[&str]) -> Result<String, String> {
    let output = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if output.status.success() {
        Ok(String::from_utf8_lossy(&output.stdout).into_owned())
    } else {
        Err(String::from_utf8_lossy(&output.stderr).into_owned())
    }
}

/// The network namespaces of the rehearsal with process id `pid`.
fn namespaces_of(pid: u32) -> Vec<String> {
    let prefix = format!("navstack-{pid}-");
    ip(&["netns", "list"])
        .expect("ip netns list")
        .lines()
        .filter_map(|line| line.split_whitespace().next())
        .filter(|name| name.starts_with(&prefix))
        .map(str::to_owned)
        .collect()
}

const NODES: [&str; 3] = ["beacon", "auv1", "auv2"];

/// With --netns: each node's namespace is there, reaches the water, and has no route to another
/// vehicle (vehicle k's end of its link is 10.77.k.2, the water's 10.77.k.1).
fn check_namespaces(layout: &Value) {
    let names = &layout["netns"];
    for (k, node) in NODES.iter().enumerate() {
        let netns = names[node].as_str().expect("a namespace per node");
        let water = format!("10.77.{k}.1");
        ip(&["-n", netns, "route", "get", &water])
            .unwrap_or_else(|e| panic!("{node} cannot reach the water at {water}: {e}"));
        for j in (0..NODES.len()).filter(|&j| j != k) {
            let other = format!("10.77.{j}.2");
            let route = ip(&["-n", netns, "route", "get", &other]);
            assert!(
                route.is_err(),
                "{node} has a route to {}: {route:?}",
                NODES[j]
            );
        }
    }
    // Every process runs where it belongs: the vehicle's own in its namespace, the water's (the
    // rehearsal itself included) in the water's. They are started after buses.json is written.
    let water = names["water"].as_str().expect("the water's namespace");
    let expected = |node: &str| -> BTreeSet<String> {
        let own = if node == "beacon" {
            "beacon-planner".to_owned()
        } else {
            format!("survey-auv-localizer {node}")
        };
        [
            own,
            format!("acoustic-modem-gateway {node}"),
            format!("vehicle-bus {node}"),
        ]
        .into()
    };
    for node in NODES {
        let netns = names[node].as_str().unwrap();
        wait_for(
            &format!("{node}'s processes in {netns}"),
            Duration::from_secs(30),
            || (processes_in(netns) == expected(node)).then_some(()),
        );
    }
    let in_water: BTreeSet<String> = ["rehearse", "world-sim", "modem-sim"]
        .map(str::to_owned)
        .into();
    assert_eq!(processes_in(water), in_water);
}

/// The processes in network namespace `netns`, each as its subcommand and node (`ip netns pids`,
/// `/proc/<pid>/cmdline`).
fn processes_in(netns: &str) -> BTreeSet<String> {
    let pids = ip(&["netns", "pids", netns]).unwrap_or_default();
    pids.split_whitespace()
        .filter_map(|pid| std::fs::read(format!("/proc/{pid}/cmdline")).ok())
        .map(|cmdline| {
            let args: Vec<String> = cmdline
                .split(|&b| b == 0)
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect();
            let node = args
                .iter()
                .position(|a| a == "--node" || a == "--auv")
                .and_then(|i| args.get(i + 1));
            let subcommand = args.get(1).cloned().unwrap_or_default();
            match node {
                Some(node) => format!("{subcommand} {node}"),
                None => subcommand,
            }
        })
        .collect()
}

/// With `netns`, every vehicle and the water in a namespace of its own: the bus census of each
/// vehicle's router (its status file) then stands for the observers, which cannot reach inside.
/// With `netns`, also `--secure`: the vehicles' buses are processes of their namespaces, each with its
/// own users and access list, clients of the water's secure router.
fn checks_two_auvs(modem: &str, scale: &str, netns: bool) {
    let dir = tempfile_dir(&format!(
        "rehearse-{modem}{}",
        if netns { "-netns" } else { "" }
    ));
    let m = mission(TWO_AUVS);
    let extra: &[&str] = if netns { &["--netns", "--secure"] } else { &[] };
    let (run, out, stdout, stderr) = start_rehearsal(&m, modem, scale, extra, &dir);
    let pid = run.0.id();
    let layout = wait_for("buses.json", Duration::from_secs(30), || {
        json_file(&out.join("buses.json"))
    });
    let rt = runtime();
    let observers: Vec<(String, Observer)> = if netns {
        assert_eq!(namespaces_of(pid).len(), NODES.len() + 1, "{layout}");
        check_namespaces(&layout);
        Vec::new()
    } else {
        NODES
            .iter()
            .map(|node| {
                let endpoint = layout["buses"][node].as_str().expect("a bus per vehicle");
                (
                    node.to_string(),
                    rt.block_on(observe(endpoint, "rehearse-2auv")),
                )
            })
            .collect()
    };
    let report = report_of(run, &stdout, &stderr, Duration::from_secs(180));
    assert_eq!(report["completed"], true);
    assert_eq!(report["clock"], "wall");
    if netns {
        assert_eq!(namespaces_of(pid), Vec::<String>::new(), "left behind");
        assert_secure_buses(&out);
    }

    // The AUVs stay localised: within twice the lockstep run's error, plus a metre.
    let lockstep = lockstep_rms(&m, &dir.join("lockstep"));
    let rehearsed = rms(&report);
    eprintln!("rehearse {modem}: true RMS {rehearsed:?} m, lockstep {lockstep:?} m");
    for (r, l) in rehearsed.iter().zip(&lockstep) {
        assert!(*r < 2.0 * l + 1.0, "rehearsed {r} m against lockstep {l} m");
    }
    // Pings reach the AUVs as the channel's 10 % loss allows; each AUV replies to every other ping
    // (one reply per ping, in turn), and its replies reach the beacon as the loss allows.
    let auvs = rehearsed.len() as f64;
    for link in report["links"].as_array().expect("links") {
        let (sent, delivered) = (
            link["sent"].as_u64().unwrap() as f64,
            link["delivered"].as_u64().unwrap() as f64,
        );
        eprintln!("{link}");
        assert!(sent >= 30.0, "{link}");
        let share = if link["from"] == "beacon" {
            1.0
        } else {
            1.0 / auvs
        };
        assert!(delivered >= 0.7 * share * sent, "{link}");
    }

    // Nothing crossed between the vehicles' buses, and each saw its own traffic.
    let seen: Vec<(String, BTreeSet<String>)> = if netns {
        NODES
            .iter()
            .map(|node| {
                let census = out.join("status").join(format!("vehicle-bus-{node}.json"));
                let census = json_file(&census).expect("the vehicle bus's census");
                let keys = census["keys_seen"].as_object().expect("keys_seen");
                (node.to_string(), keys.keys().cloned().collect())
            })
            .collect()
    } else {
        observers
            .iter()
            .map(|(node, o)| (node.clone(), o.seen.lock().unwrap().keys.clone()))
            .collect()
    };
    for (node, keys) in &seen {
        let crossed: Vec<&String> = keys
            .iter()
            .filter(|k| !allowed_on("rehearse-2auv", node, k))
            .collect();
        assert!(crossed.is_empty(), "on {node}'s bus: {crossed:?}");
        for own in [
            format!("navstack/rehearse-2auv/acoustic/rx/{node}"),
            format!("navstack/rehearse-2auv/acoustic/tx/{node}"),
            format!("navstack/rehearse-2auv/modem/{node}/link"),
        ] {
            assert!(keys.contains(&own), "{node}'s bus lacks {own}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A secure rehearsal's users: the water's (world-sim, modem-sim, the observer, and with --netns each
/// vehicle's bus process) and each vehicle's own (its process, its gateway, its navigation, the
/// observer), each with its own password.
fn assert_secure_buses(out: &Path) {
    let users = |path: PathBuf| -> BTreeSet<String> {
        std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .lines()
            .map(|l| l.split(':').next().unwrap().to_owned())
            .collect()
    };
    let zenoh = out.join("zenoh");
    let water = users(zenoh.join("credentials.txt"));
    for user in ["world-sim", "modem-sim", "observer"] {
        assert!(water.contains(user), "{water:?}");
    }
    for node in NODES {
        let own = users(zenoh.join(node).join("credentials.txt"));
        assert!(
            own.contains(&format!("acoustic-modem-gateway-{node}")),
            "{own:?}"
        );
        assert!(own.contains("observer"), "{own:?}");
        let process = if node == "beacon" {
            "beacon-planner".to_owned()
        } else {
            format!("localizer-{node}")
        };
        assert!(own.contains(&process), "{own:?}");
    }
}

fn tempfile_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("navstack-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a scratch directory");
    dir
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: a 40 s rehearsal; run with --features slow-tests"
)]
fn a_micromodem_rehearsal_stays_localised_and_nothing_crosses_between_vehicles() {
    checks_two_auvs("micromodem", SCALE, false);
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: a 40 s rehearsal; run with --features slow-tests"
)]
fn a_two_way_rehearsal_ranges_in_turn_and_stays_localised() {
    let dir = tempfile_dir("rehearse-twtt");
    let m = mission(TWTT);
    let (run, _, stdout, stderr) = start_rehearsal(&m, "micromodem", SCALE, &[], &dir);
    let report = report_of(run, &stdout, &stderr, Duration::from_secs(180));
    assert_eq!(report["completed"], true);
    let lockstep = lockstep_rms(&m, &dir.join("lockstep"));
    let rehearsed = rms(&report);
    eprintln!("rehearse twtt: true RMS {rehearsed:?} m, lockstep {lockstep:?} m");
    for (r, l) in rehearsed.iter().zip(&lockstep) {
        assert!(*r < 2.0 * l + 1.0, "rehearsed {r} m against lockstep {l} m");
    }
    // Each AUV has 20 or 21 of the 41 pings; an exchange needs both legs through the 10 % loss, and
    // each range is answered with a report, which reaches the beacon as the loss allows.
    for link in report["links"].as_array().expect("links") {
        eprintln!("{link}");
        if link["to"] == "beacon" {
            let (sent, delivered) = (
                link["sent"].as_u64().unwrap(),
                link["delivered"].as_u64().unwrap(),
            );
            assert!((8..=21).contains(&sent), "reports after ranges: {link}");
            // The report fits the period: it does not run into the next ping at the beacon.
            assert!(delivered as f64 >= 0.7 * sent as f64, "{link}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: a 40 s rehearsal; run with --features slow-tests"
)]
fn with_netns_and_secure_buses_each_vehicle_is_a_namespace_that_reaches_only_the_water() {
    if can_make_namespaces("netns rehearsal") {
        checks_two_auvs("micromodem", SCALE, true);
    }
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: a rehearsal stopped after 10 s; run with --features slow-tests"
)]
fn a_netns_rehearsal_stopped_by_a_signal_leaves_no_namespace_or_process_behind() {
    if !can_make_namespaces("netns rehearsal stopped") {
        return;
    }
    let dir = tempfile_dir("rehearse-netns-stopped");
    let m = mission(TWO_AUVS);
    let (mut run, out, _, stderr) = start_rehearsal(&m, "micromodem", SCALE, &["--netns"], &dir);
    let pid = run.0.id();
    let layout = wait_for("buses.json", Duration::from_secs(30), || {
        json_file(&out.join("buses.json"))
    });
    // Stopped once the mission is under way: the beacon's gateway has sent a ping.
    wait_for("a ping on the way", Duration::from_secs(60), || {
        let census = json_file(&out.join("status").join("vehicle-bus-beacon.json"))?;
        census["keys_seen"]["navstack/rehearse-2auv/acoustic/tx/beacon"]
            .as_u64()
            .filter(|&n| n > 0)
    });
    assert_eq!(namespaces_of(pid).len(), NODES.len() + 1, "{layout}");
    // SAFETY: kill(2) on the child we started, with a valid signal number.
    unsafe {
        libc::kill(pid as i32, libc::SIGTERM);
    }
    let status = wait_for("the rehearsal to stop", Duration::from_secs(60), || {
        run.0.try_wait().expect("try_wait")
    });
    let err = std::fs::read_to_string(&stderr).unwrap_or_default();
    assert!(!status.success(), "an interrupted rehearsal fails: {err}");
    assert!(err.contains("interrupted"), "{err}");
    assert_eq!(namespaces_of(pid), Vec::<String>::new(), "left behind");
    // Every process of the rehearsal has exited (the partial report lists them).
    let report = json_file(&out.join("report.json")).expect("the partial report");
    assert_eq!(report["completed"], false);
    let processes = report["processes"].as_array().expect("processes");
    assert_eq!(processes.len(), 11, "{processes:?}");
    for p in processes {
        let child = p["pid"].as_u64().expect("a pid");
        assert!(
            !Path::new(&format!("/proc/{child}")).exists(),
            "{} (pid {child}) still runs",
            p["name"]
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: an 80 s rehearsal; run with --features slow-tests"
)]
fn an_evologics_rehearsal_stays_localised_and_nothing_crosses_between_vehicles() {
    checks_two_auvs("evologics", SCALE_S2C, false);
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: a 2 min rehearsal with a 30 s outage; run with --features slow-tests"
)]
fn the_gateways_are_back_within_5_s_of_modems_gone_for_30_s() {
    let dir = tempfile_dir("rehearse-outage");
    let m = mission(OUTAGE);
    // Four free ports in a row for the modems: BASE + 1 (beacon) and BASE + 2 (auv1).
    let base = wait_for("free modem ports", Duration::from_secs(5), || {
        let probe = std::net::TcpListener::bind("127.0.0.1:0").ok()?;
        let base = probe.local_addr().ok()?.port();
        drop(probe);
        (1..=2)
            .all(|a| std::net::TcpListener::bind(("127.0.0.1", base + a)).is_ok())
            .then_some(base)
    });
    let endpoint = format!("tcp:127.0.0.1:{base}");
    let (run, out, stdout, stderr) = start_rehearsal(
        &m,
        "micromodem",
        SCALE,
        &["--modem-endpoint", &endpoint],
        &dir,
    );
    let layout = wait_for("buses.json", Duration::from_secs(30), || {
        json_file(&out.join("buses.json"))
    });
    let epoch = layout["epoch"].as_str().expect("the epoch").to_owned();
    let water = layout["buses"]["water"]
        .as_str()
        .expect("the water's bus")
        .to_owned();
    let mission_file = out.join("mission.toml");
    let modem_sim = |n: u32| {
        let links = dir.join(format!("links-{n}.json"));
        let run = spawn(
            &[
                "modem-sim",
                "--mission",
                mission_file.to_str().unwrap(),
                "--listen",
                &endpoint,
                "--connect",
                &water,
                "--epoch",
                &epoch,
                "--time-scale",
                SCALE,
                "--links-file",
                links.to_str().unwrap(),
            ],
            &dir.join(format!("modem-sim-{n}.out")),
            &dir.join(format!("modem-sim-{n}.log")),
        );
        (run, links)
    };
    let heard = |links: &Path| {
        json_file(links).map_or(0, |j| {
            j["links"].as_array().map_or(0, |l| {
                l.iter().map(|x| x["heard"].as_u64().unwrap_or(0)).sum()
            })
        })
    };
    let rt = runtime();
    let beacon = rt.block_on(observe(
        layout["buses"]["beacon"].as_str().unwrap(),
        "rehearse-outage",
    ));
    let auv = rt.block_on(observe(
        layout["buses"]["auv1"].as_str().unwrap(),
        "rehearse-outage",
    ));

    let (first, links) = modem_sim(1);
    // Ten frames across (about 50 s of mission), then the modems go.
    wait_for("ten frames heard", Duration::from_secs(60), || {
        (heard(&links) >= 10).then_some(())
    });
    drop(first);
    let gone = Instant::now();
    for observer in [&beacon, &auv] {
        wait_for(
            "the gateway to report its link down",
            Duration::from_secs(10),
            || {
                let seen = observer.seen.lock().unwrap();
                seen.links
                    .iter()
                    .any(|(at, s)| *at >= gone && *s == LinkState::Down)
                    .then_some(())
            },
        );
    }
    // The outage itself: 30 s without modems.
    std::thread::sleep(Duration::from_secs(30).saturating_sub(gone.elapsed()));
    let (second, links) = modem_sim(2);
    let back = Instant::now();
    for (name, observer) in [("beacon", &beacon), ("auv1", &auv)] {
        let ready = wait_for("the gateway ready again", Duration::from_secs(10), || {
            let seen = observer.seen.lock().unwrap();
            seen.links
                .iter()
                .find(|(at, s)| *at >= back && *s == LinkState::Ready)
                .map(|(at, _)| *at)
        });
        let took = ready - back;
        eprintln!("outage: {name}'s gateway ready {took:?} after the modems came back");
        assert!(took <= Duration::from_secs(5), "{name}: {took:?}");
    }
    let report = report_of(run, &stdout, &stderr, Duration::from_secs(180));
    drop(second);
    assert_eq!(report["completed"], true);
    // Frames crossed the new modems: the mission went on after the outage.
    assert!(heard(&links) >= 10, "after the outage: {}", heard(&links));
    let rehearsed = rms(&report);
    let lockstep = lockstep_rms(&m, &dir.join("lockstep"));
    eprintln!("outage: true RMS {rehearsed:?} m, lockstep {lockstep:?} m");
    // 30 s of wall time is 300 s of dead reckoning at 10x: the error grows, and comes back down.
    assert!(rehearsed[0] < 2.0 * lockstep[0] + 3.0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: a 40 s rehearsal; run with --features slow-tests"
)]
fn sealed_frames_over_secure_buses_pass_through_the_modem_gateways_and_modem_sim() {
    let dir = tempfile_dir("rehearse-sealed");
    let key = dir.join("frame.key");
    let keygen = Command::new(NAVSTACK)
        .args(["keygen", "--out"])
        .arg(&key)
        .output()
        .expect("navstack keygen");
    assert!(keygen.status.success());
    let m = dir.join("sealed.toml");
    std::fs::write(
        &m,
        std::fs::read_to_string(mission(TWO_AUVS)).unwrap()
            + "\n[security]\nframe_key_file = \"frame.key\"\n",
    )
    .unwrap();
    // The modems: modem-sim on its own ports, each vehicle's gateway reaching it through an intruder
    // that listens to what auv1's modem hears and transmits its own frames into it.
    let free_base = |count: u16| {
        wait_for("free modem ports", Duration::from_secs(5), || {
            let probe = std::net::TcpListener::bind("127.0.0.1:0").ok()?;
            let base = probe.local_addr().ok()?.port();
            drop(probe);
            (1..=count)
                .all(|a| std::net::TcpListener::bind(("127.0.0.1", base + a)).is_ok())
                .then_some(base)
        })
    };
    let sim_base = free_base(3);
    let intruder = Intruder::start(free_base(3), sim_base, 2);
    let (run, out, stdout, stderr) = start_rehearsal(
        &m,
        "micromodem",
        SCALE,
        &[
            "--secure",
            "--modem-endpoint",
            &format!("tcp:127.0.0.1:{}", intruder.base),
        ],
        &dir,
    );
    let layout = wait_for("buses.json", Duration::from_secs(30), || {
        json_file(&out.join("buses.json"))
    });
    let sim_endpoint = format!("tcp:127.0.0.1:{sim_base}");
    let modem_config = out.join("zenoh").join("modem-sim.json5");
    let _modem_sim = spawn(
        &[
            "modem-sim",
            "--mission",
            out.join("mission.toml").to_str().unwrap(),
            "--listen",
            &sim_endpoint,
            "--connect",
            layout["buses"]["water"].as_str().unwrap(),
            "--zenoh-config",
            modem_config.to_str().unwrap(),
            "--epoch",
            layout["epoch"].as_str().unwrap(),
            "--time-scale",
            SCALE,
        ],
        &dir.join("modem-sim.out"),
        &dir.join("modem-sim.log"),
    );
    let report = report_of(run, &stdout, &stderr, Duration::from_secs(180));
    assert_eq!(report["completed"], true);
    assert_secure_buses(&out);
    let injected = intruder.injected();
    eprintln!("intruder: {injected:?}");
    assert!(
        injected.forged >= 1 && injected.altered >= 1 && injected.replayed >= 1,
        "{injected:?}"
    );
    // Every genuine ping and report was sealed by its sender, carried by the gateways and modem-sim
    // (a 26-byte ping in one 32-byte rate-0 frame), and its tag and freshness passed at the receiver.
    // auv1's localizer refused every frame the intruder made, each for what it is.
    for p in report["processes"].as_array().expect("processes") {
        if p["name"] == "localizer-auv1" {
            let refused = &p["frames_rejected"];
            let unauthenticated = refused["unauthenticated"].as_u64().unwrap_or(0);
            let stale = refused["replayed"].as_u64().unwrap_or(0)
                + refused["out_of_window"].as_u64().unwrap_or(0);
            assert_eq!(unauthenticated, injected.forged + injected.altered, "{p}");
            assert_eq!(stale, injected.replayed, "{p}");
        } else {
            assert!(p.get("frames_rejected").is_none(), "{p}");
        }
    }
    for link in report["links"].as_array().expect("links") {
        assert!(link["delivered"].as_u64().unwrap() > 10, "{link}");
    }
    let lockstep = lockstep_rms(&m, &dir.join("lockstep"));
    for (r, l) in rms(&report).iter().zip(&lockstep) {
        assert!(*r < 2.0 * l + 1.0, "rehearsed {r} m against lockstep {l} m");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// What the intruder transmitted.
#[derive(Clone, Copy, Debug, Default)]
struct Injected {
    /// Frames of its own making (random bytes).
    forged: u64,
    /// Genuine frames it heard, one byte changed.
    altered: u64,
    /// Genuine frames it heard, played again later.
    replayed: u64,
}

/// An attacker with a modem on the band, as the gateways' modems hear it: it passes every modem's
/// serial stream through (gateway `BASE + a` to modem-sim's `SIM_BASE + a`), and on the one of modem
/// address `victim` it listens to the Micro-Modem's receptions. After each reception it hears, it
/// transmits one frame of its own in turn: a forged one, an altered copy of the one just heard, or the
/// one heard three receptions before. Its frames reach the victim's gateway as a reception the victim's
/// modem made: the cycle's `$CACYC` and `$CACST` lines of the genuine reception (so a fresh time of
/// arrival) with the intruder's `$CARXD`.
struct Intruder {
    base: u16,
    injected: std::sync::Arc<std::sync::Mutex<Injected>>,
}

impl Intruder {
    fn start(base: u16, sim_base: u16, victim: u16) -> Self {
        let injected = std::sync::Arc::new(std::sync::Mutex::new(Injected::default()));
        for address in 1..=3u16 {
            let listener = std::net::TcpListener::bind(("127.0.0.1", base + address)).unwrap();
            let injected = injected.clone();
            std::thread::spawn(move || {
                // The gateway reconnects after a drop: serve every connection in turn.
                for gateway in listener.incoming().flatten() {
                    let Ok(modem) = std::net::TcpStream::connect(("127.0.0.1", sim_base + address))
                    else {
                        continue;
                    };
                    let (mut to_modem, mut from_gateway) =
                        (modem.try_clone().unwrap(), gateway.try_clone().unwrap());
                    std::thread::spawn(move || {
                        let _ = std::io::copy(&mut from_gateway, &mut to_modem);
                    });
                    if address == victim {
                        Self::listen(modem, gateway, &injected);
                    } else {
                        let (mut from_modem, mut to_gateway) = (modem, gateway);
                        let _ = std::io::copy(&mut from_modem, &mut to_gateway);
                    }
                }
            });
        }
        Intruder { base, injected }
    }

    fn injected(&self) -> Injected {
        *self.injected.lock().unwrap()
    }

    /// Passes the modem's lines to the gateway, and transmits after each ping heard, once the victim's
    /// own transmission that follows it (its report) is done (`$CATXD`, then `$CAXST`): an intruder's
    /// frame heard while the gateway commands a transmission is a different attack (it jams the
    /// report), and not what this test is about.
    fn listen(
        modem: std::net::TcpStream,
        mut gateway: std::net::TcpStream,
        injected: &std::sync::Mutex<Injected>,
    ) {
        use std::io::{BufRead, Write};
        let mut lines = std::io::BufReader::new(modem);
        let mut cycle: Vec<String> = Vec::new();
        let mut heard: Vec<String> = Vec::new();
        let mut turn = 0u64;
        // The frame to transmit, and whether the victim's own data has gone out since.
        let mut pending: Option<(&str, Vec<String>)> = None;
        let mut sent_data = false;
        let mut line = String::new();
        while lines.read_line(&mut line).map(|n| n > 0).unwrap_or(false) {
            if gateway.write_all(line.as_bytes()).is_err() {
                return;
            }
            let sentence = line.trim_end().to_owned();
            line.clear();
            if sentence.starts_with("$CATXD") {
                sent_data = true;
            }
            if sentence.starts_with("$CAXST") && sent_data {
                if let Some((kind, copy)) = pending.take() {
                    for l in &copy {
                        if gateway.write_all(format!("{l}\r\n").as_bytes()).is_err() {
                            return;
                        }
                    }
                    let mut counts = injected.lock().unwrap();
                    match kind {
                        "forged" => counts.forged += 1,
                        "altered" => counts.altered += 1,
                        _ => counts.replayed += 1,
                    }
                }
            }
            if sentence.starts_with("$CACYC") {
                cycle = vec![sentence];
                continue;
            }
            if cycle.is_empty() {
                continue;
            }
            cycle.push(sentence.clone());
            let has_data = cycle.iter().any(|l| l.starts_with("$CARXD"));
            if !(sentence.starts_with("$CACST") && has_data) {
                continue;
            }
            // A whole reception: CACYC, CACST, CARXD, CACST.
            let reception = std::mem::take(&mut cycle);
            let Some(rxd) = reception.iter().position(|l| l.starts_with("$CARXD")) else {
                continue;
            };
            // Only the beacon's pings (its modem's address is 1): what auv1's localizer judges.
            if reception[rxd].split(',').nth(1) != Some("1") {
                continue;
            }
            let data = hex_field(&reception[rxd]);
            heard.push(data.clone());
            let (kind, ours) = match turn % 3 {
                0 => (
                    "forged",
                    (0..data.len())
                        .map(|i| b"0123456789ABCDEF"[(i * 7 + turn as usize) % 16] as char)
                        .collect::<String>(),
                ),
                1 => {
                    // One byte of the body changed, the tag kept.
                    let mut altered = data.clone().into_bytes();
                    altered[4] = if altered[4] == b'0' { b'1' } else { b'0' };
                    ("altered", String::from_utf8(altered).unwrap())
                }
                _ if heard.len() > 3 => ("replayed", heard[heard.len() - 4].clone()),
                _ => {
                    turn += 1;
                    continue;
                }
            };
            turn += 1;
            // The genuine reception's cycle lines (a fresh time of arrival) with the intruder's data.
            let mut copy = reception.clone();
            copy[rxd] = with_hex_field(&reception[rxd], &ours);
            pending = Some((kind, copy));
            sent_data = false;
        }
    }
}

/// The data field (the last) of a `$CARXD` sentence.
fn hex_field(sentence: &str) -> String {
    let body = sentence.split('*').next().unwrap();
    body.rsplit(',').next().unwrap().to_owned()
}

/// The `$CARXD` sentence with its data field replaced and its checksum made again.
fn with_hex_field(sentence: &str, hex: &str) -> String {
    let body = sentence.split('*').next().unwrap();
    let head = &body[..body.rfind(',').unwrap()];
    let body = format!("{head},{hex}");
    let sum = body[1..].bytes().fold(0u8, |a, b| a ^ b);
    format!("{body}*{sum:02X}")
}
