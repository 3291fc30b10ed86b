//! System tests across hosts: every process of a run on a host of its own (a Linux network namespace),
//! the hosts joined by veth pairs to one bridge (in a namespace of its own), as on a ship's network. They
//! show that a run started by hand on several hosts and scored by `navstack evaluate` gives what
//! `navstack run` gives on one host, and that it survives what networks do: a host cut off for 20 s
//! (lockstep and wall clock), the router killed and restarted, a process started before its router.
//!
//! They need root (network namespaces); without it, or where `ip netns add` fails, each test prints
//! `SKIPPED: <reason>` and passes. Namespaces are named `nvs-<pid>-<n>-<host>`, with addresses in
//! 10.231.<n>.0/24 that exist only inside them, so no traffic leaves them. Every process and namespace a
//! test creates goes when the test ends, also when it fails ([`Lab`]'s Drop); namespaces left behind by
//! a test process that was killed are removed by the next run. Every wait is on a fact (a process's
//! exit, a status file, a log line) under a deadline.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Mutex, Once};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde_json::Value;

const NAVSTACK: &str = env!("CARGO_BIN_EXE_navstack");
const WORLD_SIM: &str = env!("CARGO_BIN_EXE_world-sim");
const PLANNER: &str = env!("CARGO_BIN_EXE_beacon-planner");
const CHANNEL: &str = env!("CARGO_BIN_EXE_acoustic-channel-emulator");
const LOCALIZER: &str = env!("CARGO_BIN_EXE_survey-auv-localizer");

/// 120 steps: the by-hand run, and the process started before its router.
const SHORT: &str = "tests/missions/netns-short.toml";
/// 720 steps (about 5 s in lockstep): long enough to hit with a fault while it runs.
const LONG: &str = "tests/missions/netns-long.toml";
/// 140 steps: 70 s of wall time at 20×.
const WALL: &str = "tests/missions/netns-wall.toml";

/// The hosts (one namespace each, plus the bridge's) and their addresses' last byte.
const HOSTS: [(&str, u8); 6] = [
    ("router", 1),
    ("world", 2),
    ("planner", 3),
    ("channel", 4),
    ("localizer", 5),
    ("evaluator", 6),
];

/// The processes of a run (besides the router), in start order: name, host.
const NODES: [(&str, &str); 5] = [
    ("world-sim", "world"),
    ("beacon-planner", "planner"),
    ("acoustic-channel-emulator", "channel"),
    ("survey-auv-localizer", "localizer"),
    ("evaluate", "evaluator"),
];

/// How long a link is down in the partition tests.
const PARTITION: Duration = Duration::from_secs(20);

/// Prints past the test harness's capture, so that skips and measurements show in a normal run.
fn note(text: &str) {
    let _ = writeln!(std::io::stderr(), "netns: {text}");
}

fn mission(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("running `ip {}`: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Removes namespaces `nvs-<pid>-…` of test processes that no longer exist (killed before their Drop).
fn sweep_stale() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else {
            return;
        };
        for line in String::from_utf8_lossy(&out.stdout).lines() {
            let Some(name) = line.split_whitespace().next() else {
                continue;
            };
            let Some(pid) = name
                .strip_prefix("nvs-")
                .and_then(|rest| rest.split('-').next())
                .and_then(|pid| pid.parse::<u32>().ok())
            else {
                continue;
            };
            if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
                note(&format!(
                    "removing namespace {name} left by test process {pid}"
                ));
                let _ = ip(&["netns", "del", name]);
            }
        }
    });
}

// ---------------------------------------------------------------------------------------------------
// The lab: namespaces, links, processes

struct Proc {
    name: String,
    child: Child,
    log: PathBuf,
    stdout: PathBuf,
    status: Option<ExitStatus>,
}

/// One test's hosts and processes. Dropped (the test passed, or failed and is unwinding), it kills
/// the processes still running, then deletes its namespaces (and with them their links).
struct Lab {
    /// `nvs-<pid>-<n>`: the prefix of its namespaces.
    id: String,
    /// The third byte of its addresses.
    net: u8,
    namespaces: Vec<String>,
    /// `/etc/netns/<namespace>/` directories it made (files `ip netns exec` mounts over `/etc`).
    etc: Vec<PathBuf>,
    /// Logs, status files, reports. Removed if the test passes.
    out: PathBuf,
    procs: Vec<Proc>,
}

impl Lab {
    /// The namespaces of a test, or None (and a `SKIPPED` line) where they cannot be made.
    fn new(tag: &str) -> Option<Lab> {
        // SAFETY: geteuid has no preconditions and cannot fail.
        if unsafe { libc::geteuid() } != 0 {
            note(&format!(
                "SKIPPED: {tag}: not root (network namespaces need root)"
            ));
            return None;
        }
        sweep_stale();
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let id = format!("nvs-{}-{n}", std::process::id());
        let out = std::env::temp_dir().join(format!("navstack-netns-{tag}-{id}"));
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).expect("creating the test's directory");
        let mut lab = Lab {
            id,
            net: (n % 250 + 1) as u8,
            namespaces: Vec::new(),
            etc: Vec::new(),
            out,
            procs: Vec::new(),
        };
        let bridge = lab.ns("bridge");
        if let Err(e) = ip(&["netns", "add", &bridge]) {
            note(&format!(
                "SKIPPED: {tag}: cannot create a network namespace: {e}"
            ));
            return None;
        }
        lab.namespaces.push(bridge.clone());
        if let Err(e) = lab.build(&bridge) {
            panic!("setting up the namespaces of {}: {e}", lab.id);
        }
        Some(lab)
    }

    /// The bridge, and one host per entry of [`HOSTS`] on it.
    fn build(&mut self, bridge: &str) -> Result<(), String> {
        ip(&["-n", bridge, "link", "set", "lo", "up"])?;
        ip(&["-n", bridge, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", bridge, "link", "set", "br0", "up"])?;
        for (host, last) in HOSTS {
            let ns = self.ns(host);
            ip(&["netns", "add", &ns])?;
            self.namespaces.push(ns.clone());
            let port = format!("p-{host}");
            ip(&[
                "-n", bridge, "link", "add", &port, "type", "veth", "peer", "name", "eth0",
                "netns", &ns,
            ])?;
            ip(&["-n", bridge, "link", "set", &port, "master", "br0"])?;
            ip(&["-n", bridge, "link", "set", &port, "up"])?;
            let addr = format!("10.231.{}.{last}/24", self.net);
            ip(&["-n", &ns, "addr", "add", &addr, "dev", "eth0"])?;
            ip(&["-n", &ns, "link", "set", "eth0", "up"])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
        }
        Ok(())
    }

    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.id)
    }

    /// The address of `host` (one of [`HOSTS`]).
    fn addr(&self, host: &str) -> String {
        let last = HOSTS
            .iter()
            .find(|(h, _)| *h == host)
            .map(|(_, last)| *last)
            .unwrap_or_else(|| panic!("no host {host}"));
        format!("10.231.{}.{last}", self.net)
    }

    /// Gives `host` its own `/etc/hosts` (what `ip netns exec` mounts from `/etc/netns/<ns>/hosts`),
    /// removed with the lab.
    fn hosts_file(&mut self, host: &str, text: &str) {
        let dir = Path::new("/etc/netns").join(self.ns(host));
        std::fs::create_dir_all(&dir).expect("creating /etc/netns/<ns>");
        self.etc.push(dir.clone());
        std::fs::write(dir.join("hosts"), text).expect("writing the namespace's hosts file");
    }

    /// The router's endpoint.
    fn endpoint(&self) -> String {
        format!("tcp/10.231.{}.1:7447", self.net)
    }

    /// Takes `host`'s only link down or up (from inside the host: its eth0).
    fn link(&self, host: &str, up: bool) {
        let ns = self.ns(host);
        ip(&[
            "-n",
            &ns,
            "link",
            "set",
            "eth0",
            if up { "up" } else { "down" },
        ])
        .unwrap_or_else(|e| panic!("{e}"));
    }

    /// Starts `exe args…` on `host` as process `name`, stderr to `<name>.log`, stdout to `<name>.out`.
    fn spawn(&mut self, name: &str, host: &str, exe: &str, args: &[String], env: &[(&str, &str)]) {
        self.spawn_in(
            name,
            host,
            exe,
            args,
            env,
            Path::new(env!("CARGO_MANIFEST_DIR")),
        );
    }

    /// [`Lab::spawn`], in the working directory `cwd`.
    fn spawn_in(
        &mut self,
        name: &str,
        host: &str,
        exe: &str,
        args: &[String],
        env: &[(&str, &str)],
        cwd: &Path,
    ) {
        let log = self.out.join(format!("{name}.log"));
        let stdout = self.out.join(format!("{name}.out"));
        let child = Command::new("ip")
            .args(["netns", "exec", &self.ns(host), exe])
            .args(args)
            .current_dir(cwd)
            // Plain logs (tracing colours them even into a file).
            .env("NO_COLOR", "1")
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&stdout).expect("creating a stdout file"))
            .stderr(std::fs::File::create(&log).expect("creating a log file"))
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        self.procs.push(Proc {
            name: name.to_owned(),
            child,
            log,
            stdout,
            status: None,
        });
    }

    fn proc(&self, name: &str) -> &Proc {
        self.procs
            .iter()
            .rev()
            .find(|p| p.name == name)
            .unwrap_or_else(|| panic!("no process {name}"))
    }

    fn proc_mut(&mut self, name: &str) -> &mut Proc {
        self.procs
            .iter_mut()
            .rev()
            .find(|p| p.name == name)
            .unwrap_or_else(|| panic!("no process {name}"))
    }

    /// Polls every process; true if `name` is still running.
    fn running(&mut self, name: &str) -> bool {
        self.poll();
        self.proc(name).status.is_none()
    }

    fn poll(&mut self) {
        for p in &mut self.procs {
            if p.status.is_none() {
                if let Ok(Some(status)) = p.child.try_wait() {
                    p.status = Some(status);
                }
            }
        }
    }

    /// Starts the router (`name`) on the router's host and waits until it listens.
    fn start_router(&mut self, name: &str) {
        let args = vec!["router".into(), "--listen".into(), self.endpoint()];
        self.spawn(name, "router", NAVSTACK, &args, &[]);
        let deadline = Instant::now() + Duration::from_secs(15);
        loop {
            if self.log(name).contains("listening on") {
                return;
            }
            if !self.running(name) || Instant::now() > deadline {
                panic!("the router did not come up\n{}", self.logs());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Starts node `name` (one of [`NODES`]) of `mission` on its host. `clock`: extra flags (the wall
    /// clock's); lockstep without.
    fn start_node(&mut self, name: &str, mission: &Path, clock: &[String], env: &[(&str, &str)]) {
        let host = NODES
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, h)| *h)
            .unwrap_or_else(|| panic!("no node {name}"));
        let lockstep = clock.is_empty();
        let mut args: Vec<String> = Vec::new();
        let exe = match name {
            "world-sim" => {
                if lockstep {
                    args.extend(["--member".into(), "evaluator".into()]);
                }
                WORLD_SIM
            }
            "beacon-planner" => PLANNER,
            "acoustic-channel-emulator" => CHANNEL,
            "survey-auv-localizer" => {
                args.extend(["--auv".into(), "auv1".into()]);
                LOCALIZER
            }
            _ => {
                args.extend([
                    "evaluate".into(),
                    "--out".into(),
                    self.out.join("evaluation").display().to_string(),
                    "--json".into(),
                ]);
                NAVSTACK
            }
        };
        args.extend([
            "--mission".into(),
            mission.display().to_string(),
            "--connect".into(),
            self.endpoint(),
        ]);
        if name != "evaluate" {
            args.extend([
                "--status-file".into(),
                self.status_file(name).display().to_string(),
            ]);
        }
        args.extend(clock.iter().cloned());
        self.spawn(name, host, exe, &args, env);
    }

    /// Every node of [`NODES`], in order.
    fn start_nodes(&mut self, mission: &Path, clock: &[String]) {
        for (name, _) in NODES {
            self.start_node(name, mission, clock, &[]);
        }
    }

    fn status_file(&self, name: &str) -> PathBuf {
        self.out.join(format!("status-{name}.json"))
    }

    /// A node's status file, once it has written one.
    fn status(&self, name: &str) -> Option<Value> {
        let text = std::fs::read_to_string(self.status_file(name)).ok()?;
        serde_json::from_str(&text).ok()
    }

    fn log(&self, name: &str) -> String {
        std::fs::read_to_string(&self.proc(name).log).unwrap_or_default()
    }

    /// The end of every process's log, for failure messages.
    fn logs(&self) -> String {
        let mut all = format!("(everything in {})\n", self.out.display());
        for p in &self.procs {
            let text = std::fs::read_to_string(&p.log).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            let tail = &lines[lines.len().saturating_sub(40)..];
            all += &format!(
                "--- {} ({}):\n{}\n",
                p.name,
                p.status.map_or("running".into(), |s| s.to_string()),
                tail.join("\n")
            );
        }
        all
    }

    /// Waits until `fact` holds, calling it every 20 ms; panics with the logs after `within`, or if a
    /// process fails meanwhile.
    fn wait_for(&mut self, what: &str, within: Duration, mut fact: impl FnMut(&Lab) -> bool) {
        let deadline = Instant::now() + within;
        loop {
            if fact(self) {
                return;
            }
            self.poll();
            if let Some(p) = self
                .procs
                .iter()
                .find(|p| p.status.is_some_and(|s| !s.success()))
            {
                panic!("waiting for {what}: {} failed\n{}", p.name, self.logs());
            }
            if Instant::now() > deadline {
                panic!("waiting for {what}: not within {within:?}\n{}", self.logs());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Sleeps for `d`, calling `tick` every 20 ms.
    fn hold(&mut self, d: Duration, mut tick: impl FnMut(&Lab)) {
        let until = Instant::now() + d;
        while Instant::now() < until {
            tick(self);
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until every node has exited, calling `tick` every 20 ms; panics with the logs after
    /// `within`. Returns when the last one exited.
    fn wait_nodes(&mut self, within: Duration, mut tick: impl FnMut(&Lab)) -> Instant {
        let deadline = Instant::now() + within;
        loop {
            self.poll();
            if NODES.iter().all(|(n, _)| self.proc(n).status.is_some()) {
                return Instant::now();
            }
            if Instant::now() > deadline {
                panic!("the run did not end within {within:?}\n{}", self.logs());
            }
            tick(self);
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Asserts that every node exited 0.
    fn assert_nodes_succeeded(&self) {
        for (name, _) in NODES {
            let status = self.proc(name).status.expect("exited");
            assert!(
                status.success(),
                "{name} exited with {status}\n{}",
                self.logs()
            );
        }
    }

    /// Stops the router with SIGTERM and asserts that it exits 0.
    fn stop_router(&mut self, name: &str) {
        let pid = self.proc(name).child.id() as i32;
        // SAFETY: kill(2) on a child we started and have not reaped, with a valid signal.
        unsafe {
            libc::kill(pid, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(10);
        while self.running(name) {
            assert!(
                Instant::now() < deadline,
                "the router did not stop on SIGTERM\n{}",
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let status = self.proc(name).status.expect("exited");
        assert!(
            status.success(),
            "router exited with {status}\n{}",
            self.logs()
        );
    }

    /// Kills `name` with SIGKILL and reaps it.
    fn kill(&mut self, name: &str) {
        let p = self.proc_mut(name);
        p.child.kill().expect("kill -9");
        p.status = Some(p.child.wait().expect("reaping"));
    }

    /// `navstack evaluate`'s report (its stdout), checked against the report.json it wrote.
    fn report(&self) -> Value {
        let text = std::fs::read_to_string(&self.proc("evaluate").stdout).unwrap_or_default();
        let report: Value = serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("evaluate's report: {e}: {text:?}\n{}", self.logs()));
        let file = self.out.join("evaluation").join("report.json");
        let on_disk: Value =
            serde_json::from_str(&std::fs::read_to_string(file).expect("report.json")).unwrap();
        assert_eq!(report, on_disk, "evaluate's stdout and report.json agree");
        report
    }

    /// The localizer has handled inputs and is still running: the run is under way.
    fn run_under_way(&self) -> bool {
        self.status("survey-auv-localizer").is_some_and(|s| {
            s["accepted"].as_u64().unwrap_or(0) > 0 && s["stopped"] == Value::Bool(false)
        })
    }

    /// Whether every node is still running.
    fn all_nodes_running(&mut self) -> bool {
        self.poll();
        NODES.iter().all(|(n, _)| self.proc(n).status.is_none())
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        for p in &mut self.procs {
            if p.status.is_none() {
                let _ = p.child.kill();
                let _ = p.child.wait();
            }
        }
        for ns in self.namespaces.iter().rev() {
            if let Err(e) = ip(&["netns", "del", ns]) {
                note(&format!("cleaning up: {e}"));
            }
        }
        for dir in &self.etc {
            if let Err(e) = std::fs::remove_dir_all(dir) {
                note(&format!("cleaning up {}: {e}", dir.display()));
            }
        }
        if std::thread::panicking() {
            note(&format!("logs kept in {}", self.out.display()));
        } else {
            let _ = std::fs::remove_dir_all(&self.out);
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// Observations

/// A node's mission time, as its status file shows it, and when it changed.
struct Progress {
    node: &'static str,
    last: Option<f64>,
    changes: Vec<(Instant, f64)>,
}

impl Progress {
    fn new(node: &'static str) -> Self {
        Self {
            node,
            last: None,
            changes: Vec::new(),
        }
    }

    fn poll(&mut self, lab: &Lab) {
        let t = lab.status(self.node).and_then(|s| s["t_s"].as_f64());
        if t.is_some() && t != self.last {
            self.last = t;
            self.changes.push((Instant::now(), t.unwrap_or_default()));
        }
    }

    /// The first change seen after `at`.
    fn first_after(&self, at: Instant) -> Option<(Instant, f64)> {
        self.changes.iter().copied().find(|(when, _)| *when > at)
    }
}

/// When a line containing `needle` first appeared in a log.
struct LogWatch {
    node: &'static str,
    needle: &'static str,
    seen: Option<Instant>,
}

impl LogWatch {
    fn new(node: &'static str, needle: &'static str) -> Self {
        Self {
            node,
            needle,
            seen: None,
        }
    }

    fn poll(&mut self, lab: &Lab) {
        if self.seen.is_none() && lab.log(self.node).contains(self.needle) {
            self.seen = Some(Instant::now());
        }
    }
}

fn secs(from: Instant, to: Option<Instant>) -> String {
    to.map_or("never".into(), |t| {
        format!("{:.1} s", t.saturating_duration_since(from).as_secs_f64())
    })
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The inputs every process refused, per process, from a report.
fn refusals(report: &Value) -> String {
    let all: Vec<String> = report["processes"]
        .as_array()
        .map(|ps| {
            ps.iter()
                .map(|p| {
                    format!(
                        "{} {}",
                        p["name"].as_str().unwrap_or("?"),
                        p["rejected_inputs"]
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    all.join(", ")
}

fn rms(values: &[f64]) -> f64 {
    (values.iter().map(|v| v * v).sum::<f64>() / values.len().max(1) as f64).sqrt()
}

/// `navstack run --json` of `mission` on this host (the embedded loopback router), once per mission.
fn single_host(rel: &str) -> Value {
    static RUNS: Mutex<BTreeMap<String, Value>> = Mutex::new(BTreeMap::new());
    let mut runs = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(report) = runs.get(rel) {
        return report.clone();
    }
    let out = std::env::temp_dir().join(format!(
        "navstack-netns-single-{}-{}",
        rel.replace('/', "_"),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&out);
    let output = Command::new(NAVSTACK)
        .args([
            "run",
            &mission(rel).display().to_string(),
            "--json",
            "--out",
        ])
        .arg(&out)
        .stdin(Stdio::null())
        .output()
        .expect("navstack run");
    assert!(
        output.status.success(),
        "navstack run {rel} failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: Value = serde_json::from_slice(&output.stdout).expect("report JSON");
    assert_eq!(report["completed"], Value::Bool(true), "{report}");
    note(&format!(
        "navstack run {rel} (one host): {:.2} s, {} steps, digest {}",
        f(&report["wall_time_s"]),
        report["steps"],
        report["digest"]
    ));
    let _ = std::fs::remove_dir_all(&out);
    runs.insert(rel.to_owned(), report.clone());
    report
}

/// The results a lockstep run must reproduce: the clock's digest and steps, every AUV's errors, every
/// link's counts.
fn assert_same_results(report: &Value, reference: &Value, what: &str) {
    assert_eq!(report["completed"], Value::Bool(true), "{what}: {report}");
    for key in ["digest", "steps", "auvs", "links"] {
        assert_eq!(
            report[key], reference[key],
            "{what}: `{key}` differs from the single-host run's\nthis run: {report}\nsingle host: {reference}"
        );
    }
}

// ---------------------------------------------------------------------------------------------------
// The tests

/// One host per process (router, world-sim, planner, channel, localizer, evaluator), lockstep, scored
/// by `navstack evaluate`: everything exits 0, the mission completes with a plausible error, and the
/// results are those of `navstack run` on one host, bit for bit.
#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: network namespaces and 20 s partitions; run with --features slow-tests"
)]
fn a_lockstep_run_across_hosts_scores_as_on_one_host() {
    let Some(mut lab) = Lab::new("hosts") else {
        return;
    };
    let started = Instant::now();
    lab.start_router("router");
    lab.start_nodes(&mission(SHORT), &[]);
    let ended = lab.wait_nodes(Duration::from_secs(90), |_| {});
    lab.assert_nodes_succeeded();
    lab.stop_router("router");
    let report = lab.report();
    assert_eq!(report["completed"], Value::Bool(true), "{report}");
    assert_eq!(report["clock"], "lockstep", "{report}");
    let rms = f(&report["auvs"][0]["true_error_m"]["rms"]);
    assert!(rms > 0.0 && rms < 6.0, "true error {rms} m RMS\n{report}");
    note(&format!(
        "across 6 hosts: {SHORT} in {:.2} s (evaluate's wall time {:.2} s), {} steps, true error {rms:.2} m RMS, digest {}",
        ended.duration_since(started).as_secs_f64(),
        f(&report["wall_time_s"]),
        report["steps"],
        report["digest"]
    ));
    assert_same_results(&report, &single_host(SHORT), "six hosts");
}

/// Lockstep, the localizer's host cut off for 20 s mid-run (its link down: the router notices after
/// Zenoh's 10 s lease). The clock waits for it (within the 60 s grace) and the run resumes where it
/// stopped: it completes, everything exits 0, and the results are those of an unpartitioned run.
#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: network namespaces and 20 s partitions; run with --features slow-tests"
)]
fn a_lockstep_run_survives_a_20_s_partition_with_the_same_results() {
    let Some(mut lab) = Lab::new("partition") else {
        return;
    };
    let reference = single_host(LONG);
    let started = Instant::now();
    lab.start_router("router");
    lab.start_nodes(&mission(LONG), &[]);
    lab.wait_for("the run to be under way", Duration::from_secs(60), |lab| {
        lab.run_under_way()
    });
    assert!(
        lab.all_nodes_running(),
        "the run ended before the partition\n{}",
        lab.logs()
    );
    let at_cut = lab.status("survey-auv-localizer").expect("status");
    lab.link("localizer", false);
    let down = Instant::now();
    let mut progress = Progress::new("world-sim");
    let mut left = LogWatch::new("world-sim", "member left the bus");
    let mut back = LogWatch::new("world-sim", "member is back on the bus");
    let mut watch = |lab: &Lab| {
        progress.poll(lab);
        left.poll(lab);
        back.poll(lab);
    };
    lab.hold(PARTITION, &mut watch);
    lab.link("localizer", true);
    let up = Instant::now();
    let ended = lab.wait_nodes(Duration::from_secs(120), &mut watch);
    lab.assert_nodes_succeeded();
    lab.stop_router("router");
    let report = lab.report();
    let resumed = progress.first_after(up).map(|(t, _)| t);
    note(&format!(
        "lockstep partition of the localizer for {PARTITION:?} (cut at its mission time {} s, {} inputs taken): \
         loss noticed by the clock after {}, member back {}, run resumed {} after the cut ({} after the link came up); \
         run {:.1} s in all (one host, unpartitioned: {:.1} s); digest {}; inputs refused (republished \
         duplicates) {}",
        at_cut["t_s"],
        at_cut["accepted"],
        secs(down, left.seen),
        secs(down, back.seen),
        secs(down, resumed),
        secs(up, resumed),
        ended.duration_since(started).as_secs_f64(),
        f(&reference["wall_time_s"]),
        report["digest"],
        refusals(&report)
    ));
    assert_same_results(&report, &reference, "after a 20 s partition");
    let resumed =
        resumed.unwrap_or_else(|| panic!("no progress seen after the partition\n{}", lab.logs()));
    assert!(
        resumed.duration_since(down) >= PARTITION - Duration::from_secs(1),
        "the run went on while the localizer was cut off\n{}",
        lab.logs()
    );
    assert!(
        left.seen.is_some() && back.seen.is_some(),
        "world-sim's clock did not log the localizer leaving and coming back\n{}",
        lab.logs()
    );
}

/// The wall clock at 20×, the localizer's host cut off for 20 s (400 s of mission time) mid-run. The
/// run must complete, everything exit 0, the localizer publish again soon after the link comes back,
/// and its estimate be good again once it has had time to re-converge on the beacon's ranges.
///
/// `report.json`'s RMS cannot be held to a few metres: for the steps of the partition the evaluator has
/// no estimate and scores the last one before, while the AUV moves on at 1.5 m/s. So the bound is on
/// the steps from 15 s of wall time (300 s of mission time) after the link came back; the whole run's
/// numbers are printed.
#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: network namespaces and 20 s partitions; run with --features slow-tests"
)]
fn a_wall_clock_run_recovers_from_a_20_s_partition() {
    const SCALE: f64 = 20.0;
    const TAU_S: f64 = 10.0;
    let Some(mut lab) = Lab::new("wall") else {
        return;
    };
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs();
    let epoch = UNIX_EPOCH + Duration::from_secs(now + 4);
    let clock: Vec<String> = [
        "--clock",
        "wall",
        "--time-scale",
        &SCALE.to_string(),
        "--epoch",
        &bus::process::format_epoch(epoch),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mission_t =
        |at: SystemTime| at.duration_since(epoch).map_or(0.0, |d| d.as_secs_f64()) * SCALE;
    lab.start_router("router");
    for (name, _) in NODES {
        // The localizer says when it resumes after a gap and which ranges it gates out.
        let env: &[(&str, &str)] = if name == "survey-auv-localizer" {
            &[("NAVSTACK_LOG", "warn,survey_auv_localizer=debug")]
        } else {
            &[]
        };
        lab.start_node(name, &mission(WALL), &clock, env);
    }
    // Cut at 150 s of mission time (step 15), once the filter has converged.
    lab.wait_for("mission time 150 s", Duration::from_secs(60), |lab| {
        lab.status("survey-auv-localizer")
            .and_then(|s| s["t_s"].as_f64())
            .is_some_and(|t| t >= 150.0)
    });
    assert!(lab.all_nodes_running(), "{}", lab.logs());
    lab.link("localizer", false);
    let down = SystemTime::now();
    lab.hold(PARTITION, |_| {});
    lab.link("localizer", true);
    let up = SystemTime::now();
    lab.wait_nodes(Duration::from_secs(120), |_| {});
    lab.assert_nodes_succeeded();
    lab.stop_router("router");
    let report = lab.report();
    assert_eq!(report["completed"], Value::Bool(true), "{report}");
    assert_eq!(report["clock"], "wall", "{report}");

    let (t_down, t_up) = (mission_t(down), mission_t(up));
    let csv = std::fs::read_to_string(lab.out.join("evaluation").join("track-auv1.csv"))
        .expect("track-auv1.csv");
    // Per step: t_s, true error, EKF 1-σ, and whether the estimate is new (a step without one holds
    // the estimate before, to the bit).
    let mut rows: Vec<(f64, f64, f64, bool)> = Vec::new();
    let mut last_estimate = [f64::NAN; 2];
    for line in csv.lines().skip(1) {
        let cols: Vec<f64> = line.split(',').map(|c| c.parse().unwrap()).collect();
        let estimate = [cols[4], cols[5]];
        rows.push((cols[1], cols[6], cols[7], estimate != last_estimate));
        last_estimate = estimate;
    }
    let settle_t = t_up + 15.0 * SCALE;
    let window = |from: f64| -> Vec<(f64, f64, f64, bool)> {
        rows.iter().copied().filter(|r| r.0 >= from).collect()
    };
    let errors = |rows: &[(f64, f64, f64, bool)]| rows.iter().map(|r| r.1).collect::<Vec<_>>();
    let before: Vec<_> = rows.iter().copied().filter(|r| r.0 < t_down).collect();
    let settled = window(settle_t);
    let first_new = window(t_up).into_iter().find(|r| r.3).unwrap_or_default();
    let settled_sigma = settled.iter().map(|r| r.2).collect::<Vec<_>>();
    let missing = report["auvs"][0]["steps_without_estimate"]
        .as_u64()
        .unwrap_or(u64::MAX);
    let localizer_log = lab.log("survey-auv-localizer");
    let gated = localizer_log.matches("range gated out").count();
    note(&format!(
        "wall clock ×{SCALE}: localizer cut off from mission time {t_down:.0} s to {t_up:.0} s; \
         {missing} steps without an estimate; true error RMS / max over the run {:.1} / {:.1} m \
         (EKF 1-σ {:.1} m RMS); before the cut {:.2} m RMS; first estimate after it (t = {:.0} s) {:.1} m \
         off (EKF 1-σ {:.1} m); \
         from {settle_t:.0} s on {:.1} m RMS over {} steps (EKF 1-σ {:.1} m RMS); {gated} ranges gated out",
        f(&report["auvs"][0]["true_error_m"]["rms"]),
        f(&report["auvs"][0]["true_error_m"]["max"]),
        f(&report["auvs"][0]["ekf_sigma_m"]["rms"]),
        rms(&errors(&before)),
        first_new.0,
        first_new.1,
        first_new.2,
        rms(&errors(&settled)),
        settled.len(),
        rms(&settled_sigma),
    ));
    let gap_lines: Vec<&str> = localizer_log
        .lines()
        .filter(|l| l.contains("after a gap") || l.contains("gated out"))
        .take(4)
        .collect();
    // The localizer publishes again within 5 s of wall time of the link coming back.
    let bound = ((PARTITION.as_secs_f64() + 5.0) * SCALE / TAU_S).ceil() as u64;
    assert!(
        missing <= bound,
        "{missing} steps without an estimate (at most {bound} expected)\n{}",
        lab.logs()
    );
    assert!(
        settled.len() >= 20,
        "only {} steps after {settle_t} s",
        settled.len()
    );
    assert!(
        rms(&errors(&settled)) < 15.0,
        "the localizer did not recover from the partition: true error {:.1} m RMS from {settle_t:.0} s \
         on (EKF 1-σ {:.1} m RMS), {gated} ranges gated out; its log:\n{}\n(everything in {})",
        rms(&errors(&settled)),
        rms(&settled_sigma),
        gap_lines.join("\n"),
        lab.out.display()
    );
}

/// Lockstep, the router killed (SIGKILL) mid-run and started again on the same endpoint 3 s later:
/// every process reconnects by itself, the clock waits for the members it lost, and the run completes
/// with the results of an undisturbed run.
#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: network namespaces and 20 s partitions; run with --features slow-tests"
)]
fn a_lockstep_run_survives_its_router_restarting() {
    let Some(mut lab) = Lab::new("router") else {
        return;
    };
    let reference = single_host(LONG);
    let started = Instant::now();
    lab.start_router("router");
    lab.start_nodes(&mission(LONG), &[]);
    lab.wait_for("the run to be under way", Duration::from_secs(60), |lab| {
        lab.run_under_way()
    });
    assert!(
        lab.all_nodes_running(),
        "the run ended too soon\n{}",
        lab.logs()
    );
    lab.kill("router");
    let killed = Instant::now();
    let mut progress = Progress::new("world-sim");
    lab.hold(Duration::from_secs(3), |lab| progress.poll(lab));
    assert!(
        lab.all_nodes_running(),
        "a process gave up while the router was down\n{}",
        lab.logs()
    );
    lab.start_router("router-2");
    let restarted = Instant::now();
    let ended = lab.wait_nodes(Duration::from_secs(120), |lab| progress.poll(lab));
    lab.assert_nodes_succeeded();
    lab.stop_router("router-2");
    let report = lab.report();
    let resumed = progress.first_after(restarted).map(|(t, _)| t);
    note(&format!(
        "router killed and restarted after 3 s: run resumed {} after the kill ({} after the restart); \
         run {:.1} s in all (one host: {:.1} s); digest {}; inputs refused {}",
        secs(killed, resumed),
        secs(restarted, resumed),
        ended.duration_since(started).as_secs_f64(),
        f(&reference["wall_time_s"]),
        report["digest"],
        refusals(&report)
    ));
    assert_same_results(&report, &reference, "after the router restarted");
}

/// The localizer started 3 s before its router (then the rest): it waits for the router, and the run
/// completes with the usual results.
#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: network namespaces and 20 s partitions; run with --features slow-tests"
)]
fn a_process_started_before_its_router_waits_for_it() {
    let Some(mut lab) = Lab::new("early") else {
        return;
    };
    let started = Instant::now();
    lab.start_node("survey-auv-localizer", &mission(SHORT), &[], &[]);
    lab.hold(Duration::from_secs(3), |_| {});
    assert!(
        lab.running("survey-auv-localizer"),
        "the localizer did not wait for its router\n{}",
        lab.logs()
    );
    lab.start_router("router");
    for (name, _) in NODES {
        if name != "survey-auv-localizer" {
            lab.start_node(name, &mission(SHORT), &[], &[]);
        }
    }
    let ended = lab.wait_nodes(Duration::from_secs(90), |_| {});
    lab.assert_nodes_succeeded();
    lab.stop_router("router");
    let report = lab.report();
    note(&format!(
        "localizer started 3 s before its router: run completed {:.1} s after it started",
        ended.duration_since(started).as_secs_f64()
    ));
    assert_same_results(&report, &single_host(SHORT), "localizer before its router");
}

/// The field's secure bus across two hosts, with `config/zenoh/`'s files as they are and certificates
/// issued now by `navstack field-certs`: the beacon's router and its navigation adapter (world-sim) on
/// the vehicle's host, a topside `navstack echo` as the observer on another host, reaching the router by
/// the name `beacon.local` over mutual TLS. The observer sees the beacon's navigation and nothing else
/// the adapter tried to publish (its truth and dead reckoning, which the list denies it); a client
/// without the CA, or with a certificate of another CA, is refused.
#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: network namespaces; run with --features slow-tests"
)]
fn the_field_bus_is_mutual_tls_between_hosts_with_the_access_list() {
    let Some(mut lab) = Lab::new("tls") else {
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let zenoh = root.join("config/zenoh/beacon");
    let work = lab.out.join("field");
    let other = lab.out.join("other");
    for dir in [&work, &other] {
        let issued = Command::new(NAVSTACK)
            .args(["field-certs", "--out"])
            .arg(dir)
            .output()
            .unwrap();
        assert!(issued.status.success(), "{issued:?}");
    }
    let router_addr = lab.addr("router");
    lab.hosts_file(
        "evaluator",
        &format!("127.0.0.1 localhost\n{router_addr} beacon.local\n"),
    );
    let config = |file: &str| zenoh.join(file).display().to_string();
    lab.spawn_in(
        "router",
        "router",
        NAVSTACK,
        &[
            "router".into(),
            "--zenoh-config".into(),
            config("router.json5"),
        ],
        &[],
        &work,
    );
    let deadline = Instant::now() + Duration::from_secs(15);
    while !lab.log("router").contains("listening") {
        assert!(
            lab.running("router") && Instant::now() < deadline,
            "the router did not come up\n{}",
            lab.logs()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // The beacon's navigation, with world-sim standing for the vehicle's GPS (it also publishes truth
    // and dead reckoning, which `vehicle-beacon` may not).
    let epoch = bus::process::format_epoch(SystemTime::now() + Duration::from_secs(1));
    let world_args: Vec<String> = [
        "--mission",
        &root.join("config/default.toml").display().to_string(),
        "--clock",
        "wall",
        "--time-scale",
        "50",
        "--epoch",
        &epoch,
        "--zenoh-config",
        &config("vehicle-beacon.json5"),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    lab.spawn_in("world-sim", "router", WORLD_SIM, &world_args, &[], &work);
    let echo = |lab: &mut Lab, name: &str, config: &str| -> ExitStatus {
        let args: Vec<String> = [
            "echo",
            "--mission",
            "default",
            "--zenoh-config",
            config,
            "--count",
            "8",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        lab.spawn_in(name, "evaluator", NAVSTACK, &args, &[], &work);
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            lab.poll();
            if let Some(status) = lab.proc(name).status {
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "{name} did not end\n{}",
                lab.logs()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    let status = echo(&mut lab, "topside", &config("observer.json5"));
    assert!(status.success(), "the observer failed\n{}", lab.logs());
    let lines = std::fs::read_to_string(&lab.proc("topside").stdout).unwrap();
    let keys: Vec<String> = lines
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).unwrap()["key"]
                .as_str()
                .unwrap()
                .to_owned()
        })
        .collect();
    assert_eq!(keys.len(), 8, "{lines}");
    assert!(
        keys.iter()
            .all(|k| k == "navstack/default/vehicle/beacon/nav"),
        "the observer saw what vehicle-beacon may not publish: {keys:?}"
    );

    // Without the CA the client cannot verify the router; with another CA's certificate the router
    // refuses it.
    let mut observer: Value = {
        let text = std::fs::read_to_string(zenoh.join("observer.json5")).unwrap();
        let json = text
            .lines()
            .filter(|l| !l.starts_with("//"))
            .collect::<Vec<_>>()
            .join("\n");
        serde_json::from_str(&json).unwrap()
    };
    fn tls(v: &mut Value) -> &mut serde_json::Map<String, Value> {
        v["transport"]["link"]["tls"].as_object_mut().unwrap()
    }
    tls(&mut observer).remove("root_ca_certificate");
    let no_ca = lab.out.join("no-ca.json5");
    std::fs::write(&no_ca, observer.to_string()).unwrap();
    let mut foreign = observer.clone();
    tls(&mut foreign).insert(
        "root_ca_certificate".into(),
        Value::from(work.join("certs/ca.pem").display().to_string()),
    );
    for (key, file) in [
        ("connect_certificate", "observer.pem"),
        ("connect_private_key", "observer-key.pem"),
    ] {
        tls(&mut foreign).insert(
            key.into(),
            Value::from(other.join("certs").join(file).display().to_string()),
        );
    }
    let foreign_file = lab.out.join("foreign.json5");
    std::fs::write(&foreign_file, foreign.to_string()).unwrap();
    for (name, file) in [("no-ca", &no_ca), ("foreign", &foreign_file)] {
        let status = echo(&mut lab, name, &file.display().to_string());
        assert!(!status.success(), "{name} was let in\n{}", lab.logs());
        let out = std::fs::read_to_string(&lab.proc(name).stdout).unwrap();
        assert!(out.is_empty(), "{name} received {out}");
        assert!(
            lab.log(name).contains("reaching the bus"),
            "{name}: {}",
            lab.log(name)
        );
    }
    assert!(lab.running("router"), "{}", lab.logs());
    note("mutual TLS across hosts: the observer saw 8 navigation fixes and nothing else; no CA and a foreign certificate were refused");
}
