//! System tests of `navstack run`: the real binaries as separate OS processes on the embedded Zenoh
//! router. Every wait is on a fact (a process's exit, a line in its log) under a deadline.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{deterministic_part, logs, navstack, report_of, TestDir};

fn out_dir(name: &str) -> TestDir {
    TestDir::new(&format!("run-{name}"))
}

fn run_mission(mission: Option<&str>, out: &Path, extra: &[&str]) -> Value {
    let mut args = vec!["run"];
    if let Some(m) = mission {
        args.push(m);
    }
    args.extend(["--out", out.to_str().unwrap(), "--json"]);
    args.extend(extra);
    let output = navstack(&args).output().expect("navstack runs");
    assert!(
        output.status.success(),
        "navstack run failed: {}\n{}",
        String::from_utf8_lossy(&output.stderr),
        logs(out)
    );
    let report: Value = serde_json::from_slice(&output.stdout).expect("report JSON on stdout");
    let on_disk: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report, on_disk, "stdout and report.json agree");
    report
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The report without the fields that depend on the wall clock or the OS.
#[test]
fn the_default_mission_runs_through_separate_processes() {
    let out = out_dir("default");
    let r = run_mission(None, &out, &[]);
    assert_eq!(r["mission"], "default");
    assert_eq!(r["mode"], "online");
    assert_eq!(f(&r["sim_time_s"]), 7200.0);
    assert!(
        f(&r["real_time_factor"]) > 100.0,
        "{}",
        r["real_time_factor"]
    );
    let auv = &r["auvs"][0];
    // Dead reckoning alone would reach about 27 m per axis (38 m radial); with the beacon a few metres.
    assert!(f(&auv["true_error_m"]["rms"]) < 6.0, "{auv}");
    assert!(f(&auv["true_error_m"]["max"]) < 15.0, "{auv}");
    assert!(f(&auv["ekf_sigma_m"]["rms"]) < 6.0, "{auv}");
    assert!(f(&auv["model_error_m"]["rms"]) < 6.0, "{auv}");
    // 10 % dropout per frame and receiver on both links.
    let links = r["links"].as_array().unwrap();
    let ping = links
        .iter()
        .find(|l| l["from"] == "beacon" && l["to"] == "auv1")
        .expect("beacon -> auv1");
    assert_eq!(ping["sent"], 721);
    let loss = f(&ping["dropped"]) / f(&ping["sent"]);
    assert!((0.05..0.15).contains(&loss), "loss {loss}");
    assert!(
        links
            .iter()
            .any(|l| l["from"] == "auv1" && l["to"] == "beacon"),
        "reports flow back"
    );
    let procs = r["processes"].as_array().unwrap();
    assert_eq!(procs.len(), 4);
    assert!(procs.iter().all(|p| p["exit_code"] == 0), "{procs:?}");
    for file in [
        "track-auv1.csv",
        "track-beacon.csv",
        "run.svg",
        "run.png",
        "mission.toml",
    ] {
        assert!(out.join(file).exists(), "{file}");
    }
    let track = std::fs::read_to_string(out.join("track-auv1.csv")).unwrap();
    assert_eq!(
        track.lines().count(),
        721,
        "a header and one row per step 1..=T"
    );
}

#[test]
fn two_auvs_are_both_kept_localised() {
    let out = out_dir("two");
    let r = run_mission(Some("config/paper-2auv.toml"), &out, &[]);
    let auvs = r["auvs"].as_array().unwrap();
    assert_eq!(auvs.len(), 2);
    for auv in auvs {
        assert!(f(&auv["true_error_m"]["rms"]) < 8.0, "{auv}");
        assert!(f(&auv["model_error_m"]["rms"]) < 8.0, "{auv}");
    }
    assert_eq!(r["processes"].as_array().unwrap().len(), 5);
}

#[test]
fn with_two_way_travel_time_the_auvs_take_turns_and_the_planner_models_it() {
    let out = out_dir("twtt");
    let r = run_mission(Some("tests/missions/twtt-2auv.toml"), &out, &[]);
    let links = r["links"].as_array().unwrap();
    for (j, auv) in r["auvs"].as_array().unwrap().iter().enumerate() {
        let id = format!("auv{}", j + 1);
        // The ideal channel loses nothing: every turn (pings 0..=720 alternate) gives one
        // interrogation, one range and one report.
        let reports = links
            .iter()
            .find(|l| l["from"] == id.as_str() && l["to"] == "beacon")
            .unwrap();
        assert_eq!(f(&reports["sent"]), [361.0, 360.0][j], "{reports}");
        let truth = f(&auv["true_error_m"]["rms"]);
        let model = f(&auv["model_error_m"]["rms"]);
        assert!(truth < 8.0, "{auv}");
        // A planner modelling a range for every AUV at every ping would predict ~25 % too little.
        assert!(
            (model / truth - 1.0).abs() < 0.15,
            "model {model} vs true {truth}: {auv}"
        );
    }
}

#[test]
fn with_30_percent_dropout_the_error_stays_bounded() {
    let out = out_dir("dropout");
    let r = run_mission(Some("tests/missions/dropout-30.toml"), &out, &[]);
    let auv = &r["auvs"][0];
    assert!(f(&auv["true_error_m"]["rms"]) < 10.0, "{auv}");
    assert!(f(&auv["true_error_m"]["max"]) < 25.0, "{auv}");
    let ping = r["links"]
        .as_array()
        .unwrap()
        .iter()
        .find(|l| l["from"] == "beacon")
        .unwrap()
        .clone();
    let loss = f(&ping["dropped"]) / f(&ping["sent"]);
    assert!((0.22..0.38).contains(&loss), "loss {loss}");
}

#[test]
fn the_ideal_channel_brings_the_true_error_to_the_models() {
    let out = out_dir("ideal");
    let r = run_mission(Some("tests/missions/ideal-channel.toml"), &out, &[]);
    let auv = &r["auvs"][0];
    let (true_rms, model_rms) = (
        f(&auv["true_error_m"]["rms"]),
        f(&auv["model_error_m"]["rms"]),
    );
    assert!(true_rms < 6.0 && model_rms < 6.0, "{auv}");
    assert!(
        (true_rms - model_rms).abs() < 2.0,
        "the EKF's error is of the order of the model's: {auv}"
    );
}

#[test]
fn the_same_mission_and_seed_give_the_same_report_whatever_the_start_order_and_load() {
    let first = run_mission(None, &out_dir("det-a"), &["--seed", "11"]);
    // Load both cores while the second run starts its processes in the opposite order.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let burners: Vec<_> = (0..2)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                }
                x
            })
        })
        .collect();
    let second = run_mission(
        None,
        &out_dir("det-b"),
        &["--seed", "11", "--reverse-start"],
    );
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for b in burners {
        b.join().unwrap();
    }
    assert_eq!(first["seed"], 11);
    assert_eq!(deterministic_part(&first), deterministic_part(&second));
    // And another seed gives other numbers.
    let other = run_mission(None, &out_dir("det-c"), &["--seed", "12"]);
    assert_ne!(
        deterministic_part(&first)["auvs"],
        deterministic_part(&other)["auvs"]
    );
}

/// The pid of the process whose command line holds all of `needles`.
fn find_process(needles: &[&str]) -> Option<u32> {
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        if needles.iter().all(|n| cmdline.contains(n)) {
            return Some(pid);
        }
    }
    None
}

/// Asserts that no process of the run writing to `out` is left.
fn assert_no_process_of(out: &Path) {
    for process in [
        "world-sim",
        "beacon-planner",
        "acoustic-channel-emulator",
        "survey-auv-localizer",
    ] {
        assert_eq!(
            find_process(&[process, out.to_str().unwrap()]),
            None,
            "{process} still runs"
        );
    }
}

/// Starts `navstack run` on the default mission and waits until its localizer has taken `steps` steps.
/// The caller owns the child and waits for it.
#[allow(clippy::zombie_processes)]
fn start_and_wait_for_steps(out: &Path, steps: usize) -> std::process::Child {
    let mut child = navstack(&["run", "--out", out.to_str().unwrap(), "--json"])
        .env("NAVSTACK_LOG", "bus=debug")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("navstack starts");
    let log = out.join("logs").join("localizer-auv1.log");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the localizer never got going:\n{}", logs(out));
        }
        let taken = std::fs::read_to_string(&log)
            .map(|t| t.matches("step granted").count())
            .unwrap_or(0);
        if taken > steps {
            return child;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn ctrl_c_stops_every_process() {
    let out = out_dir("interrupt");
    let child = start_and_wait_for_steps(&out, 300);
    let launcher = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-INT", &launcher])
        .status()
        .unwrap()
        .success());
    let output = child.wait_with_output().unwrap();
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert_no_process_of(&out);
}

#[test]
fn a_process_killed_mid_run_ends_the_run_with_an_error_naming_it() {
    let out = out_dir("kill");
    // A few hundred steps in, the run is under way.
    let child = start_and_wait_for_steps(&out, 300);
    let pid =
        find_process(&["survey-auv-localizer", out.to_str().unwrap()]).expect("the localizer runs");
    let killed = Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let output = child.wait_with_output().unwrap();
    assert_eq!(output.status.code(), Some(1), "the run fails");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("localizer-auv1"),
        "the error names the killed process: {stderr}"
    );
    assert!(output.stdout.is_empty(), "no report for a failed run");
    assert!(!out.join("report.json").exists());
    // Every other process is gone too.
    assert_eq!(find_process(&["world-sim", out.to_str().unwrap()]), None);
}

#[test]
fn a_bad_mission_file_is_refused_before_any_process_starts() {
    let dir = out_dir("bad");
    let out = dir.join("out");
    let output: Output = navstack(&[
        "run",
        "crates/navcore/tests/missions/invalid-min-range.toml",
        "--out",
        out.to_str().unwrap(),
    ])
    .output()
    .unwrap();
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("invalid-min-range.toml") && stderr.contains("planner.min_range_m"),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing written");
}

#[test]
fn offline_mode_follows_the_plan_the_model_predicts() {
    let out = out_dir("offline");
    let r = run_mission(Some("tests/missions/offline.toml"), &out, &[]);
    assert_eq!(r["mode"], "offline");
    let auv = &r["auvs"][0];
    // The planner's model is the offline plan's, exactly as `navstack plan` reports it (3.59 / 4.54 m).
    let planned = navstack(&["plan", "tests/missions/offline.toml", "--json"])
        .output()
        .unwrap();
    let planned: Value = serde_json::from_slice(&planned.stdout).unwrap();
    assert!(
        (f(&auv["model_error_m"]["rms"]) - f(&planned["auvs"][0]["rms_error_m"])).abs() < 1e-9,
        "{auv}"
    );
    assert!(
        (f(&auv["model_error_m"]["max"]) - f(&planned["auvs"][0]["max_error_m"])).abs() < 1e-9,
        "{auv}"
    );
    assert!(f(&auv["true_error_m"]["rms"]) < 6.0, "{auv}");
    // And the beacon went where the plan said: its track is the plan's path.
    let track = std::fs::read_to_string(out.join("track-beacon.csv")).unwrap();
    let last: Vec<f64> = track
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    let csv = out.join("plan.csv");
    assert!(navstack(&[
        "plan",
        "tests/missions/offline.toml",
        "--out",
        csv.to_str().unwrap()
    ])
    .status()
    .unwrap()
    .success());
    let plan = std::fs::read_to_string(&csv).unwrap();
    let plan_last: Vec<f64> = plan
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    assert!(
        (last[2] - plan_last[2]).abs() < 1e-6 && (last[3] - plan_last[3]).abs() < 1e-6,
        "{last:?} vs {plan_last:?}"
    );
}

#[test]
fn the_default_mission_runs_on_the_wall_clock_with_the_error_of_lockstep() {
    let out = out_dir("wall");
    let wall = run_mission(None, &out, &["--clock", "wall", "--time-scale", "300"]);
    assert_eq!(wall["clock"], "wall");
    assert_eq!(f(&wall["time_scale"]), 300.0);
    assert_eq!(wall["completed"], true);
    // 7200 s of mission time at 300 × is 24 s of wall time, plus the start.
    let wall_s = f(&wall["wall_time_s"]);
    assert!((24.0..40.0).contains(&wall_s), "{wall_s} s");
    let lockstep = run_mission(None, &out_dir("wall-ref"), &[]);
    let (w, l) = (
        f(&wall["auvs"][0]["true_error_m"]["rms"]),
        f(&lockstep["auvs"][0]["true_error_m"]["rms"]),
    );
    assert!(w < 6.0 && (w - l).abs() < 2.0, "wall {w} m, lockstep {l} m");
    let ping = wall["links"]
        .as_array()
        .unwrap()
        .iter()
        .find(|l| l["from"] == "beacon")
        .unwrap()
        .clone();
    assert_eq!(ping["sent"], 721, "a ping every step: {ping}");
    for p in wall["processes"].as_array().unwrap() {
        assert_eq!(p["exit_code"], 0, "{p}");
        assert_eq!(p["restarts"], 0, "{p}");
        // Nothing but the stack on the bus: a refusal can only be a genuine input that came too late
        // on a loaded machine (a command after its step, at 300 × a step is 33 ms): a few at most.
        assert!(f(&p["rejected_inputs"]) <= 10.0, "{p}");
    }
}

/// Waits until `path` holds `needle`, or panics after `timeout` showing the run's logs.
fn wait_for_line(path: &Path, needle: &str, out: &Path, child: &mut std::process::Child) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(path).is_ok_and(|t| t.contains(needle)) {
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("no `{needle}` in {}:\n{}", path.display(), logs(out));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn on_the_wall_clock_a_killed_localizer_is_restarted_and_the_mission_completes() {
    let out = out_dir("wall-kill");
    let mut child = navstack(&[
        "run",
        "--out",
        out.to_str().unwrap(),
        "--json",
        "--clock",
        "wall",
        "--time-scale",
        "300",
    ])
    .env("NAVSTACK_LOG", "warn,navstack=info")
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .expect("navstack starts");
    // Under way: the localizer's status file says it has taken in a few hundred payloads.
    let status = out.join("status").join("localizer-auv1.json");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let accepted = std::fs::read_to_string(&status)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .and_then(|v| v["accepted"].as_u64())
            .unwrap_or(0);
        if accepted > 300 {
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the localizer never got going:\n{}", logs(&out));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let pid =
        find_process(&["survey-auv-localizer", out.to_str().unwrap()]).expect("the localizer runs");
    assert!(Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap()
        .success());
    let log = out.join("logs").join("localizer-auv1.log");
    wait_for_line(
        &log,
        "resuming from the last published estimate",
        &out,
        &mut child,
    );
    let r = report_of(&child.wait_with_output().unwrap(), &out);
    let localizer = r["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "localizer-auv1")
        .unwrap()
        .clone();
    assert_eq!(localizer["restarts"], 1, "{localizer}");
    assert_eq!(localizer["exit_code"], 0, "{localizer}");
    // While the localizer is down (and whenever an estimate comes after its step on a loaded
    // machine) the evaluator scores the last estimate it has, which falls behind the AUV by its speed
    // times the gap: how many steps that is depends on the machine, not on the stack. So judge the
    // error over the steps that had a fresh estimate, and check that the report counts the others.
    let auv = &r["auvs"][0];
    let (fresh, stale) = fresh_and_stale_errors(&out.join("track-auv1.csv"));
    // (A first step without an estimate would hold the start, which no later row repeats, so the
    // track cannot show it: the count may be one more than the track's.)
    let counted = auv["steps_without_estimate"].as_u64().unwrap() as usize;
    assert!(
        (stale.len()..=stale.len() + 1).contains(&counted),
        "the report counts every step the track shows without a new estimate ({}): {auv}",
        stale.len()
    );
    assert!(
        stale.len() < 100,
        "the restarted localizer took {} steps to publish again: {auv}",
        stale.len()
    );
    let rms = (fresh.iter().map(|e| e * e).sum::<f64>() / fresh.len() as f64).sqrt();
    let max = fresh.iter().copied().fold(0.0, f64::max);
    assert!(rms < 8.0, "rms {rms} m over the fresh steps: {auv}");
    assert!(max < 25.0, "max {max} m over the fresh steps: {auv}");
}

/// The true error of each step in a track CSV, split by whether the step's estimate is new or the
/// same as the step before's (the localizer published nothing for it).
fn fresh_and_stale_errors(track: &Path) -> (Vec<f64>, Vec<f64>) {
    let text = std::fs::read_to_string(track).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (x, y, e) = (col("est_x_m"), col("est_y_m"), col("true_error_m"));
    let (mut fresh, mut stale) = (Vec::new(), Vec::new());
    let mut last = None;
    for line in lines {
        let v: Vec<&str> = line.split(',').collect();
        let est = (v[x], v[y]);
        let error: f64 = v[e].parse().unwrap();
        if last == Some(est) {
            stale.push(error);
        } else {
            fresh.push(error);
        }
        last = Some(est);
    }
    (fresh, stale)
}

#[test]
fn sigterm_stops_the_run_and_every_process_and_writes_what_it_has() {
    let out = out_dir("sigterm");
    let child = start_and_wait_for_steps(&out, 300);
    assert!(Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap()
        .success());
    let output = child.wait_with_output().unwrap();
    assert_eq!(
        output.status.code(),
        Some(1),
        "an interrupted run is not a success"
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("interrupted"), "{stderr}");
    let r: Value = serde_json::from_slice(&output.stdout).expect("the partial report");
    assert_eq!(r["completed"], false);
    assert!(
        f(&r["sim_time_s"]) > 0.0 && f(&r["sim_time_s"]) < 7200.0,
        "{}",
        r["sim_time_s"]
    );
    // Every process stopped cleanly on the signal, well before its 30 s step timeout.
    for p in r["processes"].as_array().unwrap() {
        assert_eq!(p["exit_code"], 0, "{p}");
    }
    assert_no_process_of(&out);
}

#[test]
fn a_process_stopped_by_sigterm_in_lockstep_ends_the_run_at_once_naming_it() {
    let out = out_dir("term-one");
    let child = start_and_wait_for_steps(&out, 300);
    let pid =
        find_process(&["survey-auv-localizer", out.to_str().unwrap()]).expect("the localizer runs");
    let stopped = Instant::now();
    assert!(Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()
        .unwrap()
        .success());
    let output = child.wait_with_output().unwrap();
    // Its last status said it stopped: no waiting out the 60 s grace for a member that left for good.
    assert!(
        stopped.elapsed() < Duration::from_secs(20),
        "{:?}",
        stopped.elapsed()
    );
    assert_eq!(output.status.code(), Some(1), "the run did not complete");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("localizer-auv1") && stderr.contains("stopped"),
        "{stderr}"
    );
}

/// `[security] frame_key_file`: every ping and report crosses the emulator sealed and is checked by its
/// receiver. Nothing is refused, and the run's errors and link counts are those of the same mission
/// without a key (the channel's draws do not depend on a frame's length); only the digest differs, as
/// the emulator's folds in the frames' bytes. A missing or malformed key file is refused up front,
/// naming it.
#[test]
fn with_a_frame_key_every_frame_is_sealed_checked_and_nothing_else_changes() {
    let dir = out_dir("sealed");
    std::fs::create_dir_all(&dir).unwrap();
    let key = dir.join("frame.key");
    let keygen = navstack(&["keygen", "--out", key.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(keygen.status.success(), "{keygen:?}");
    use std::os::unix::fs::PermissionsExt;
    assert_eq!(
        std::fs::metadata(&key).unwrap().permissions().mode() & 0o777,
        0o600
    );
    // keygen never writes over a key.
    assert!(!navstack(&["keygen", "--out", key.to_str().unwrap()])
        .output()
        .unwrap()
        .status
        .success());
    let text = std::fs::read_to_string("config/default.toml").unwrap()
        + "\n[security]\nframe_key_file = \"frame.key\"\n";
    let mission = dir.join("sealed.toml");
    std::fs::write(&mission, text).unwrap();
    let sealed = run_mission(Some(mission.to_str().unwrap()), &dir.join("run"), &[]);
    let plain_dir = out_dir("sealed-plain");
    let plain = run_mission(None, &plain_dir, &[]);
    assert_eq!(sealed["auvs"], plain["auvs"]);
    assert_eq!(sealed["links"], plain["links"]);
    assert_eq!(sealed["mission"], plain["mission"]);
    for p in sealed["processes"].as_array().unwrap() {
        assert_eq!(p["rejected_inputs"], 0, "{p}");
        assert!(p.get("frames_rejected").is_none(), "{p}");
    }
    // The frames on the bus were sealed: the recording's pings are 8 bytes longer than the plain run's.
    let ping_len = |run: &Path| {
        let bytes = std::fs::read(run.join("run.mcap")).unwrap();
        let samples = navstack::recording::raw_samples(&bytes).unwrap();
        let (_, tx) = samples
            .iter()
            .find(|(_, s)| s.key.ends_with("/acoustic/tx/beacon"))
            .expect("a ping");
        let tx: wire::channel::Transmit = wire::decode(&tx.payload).unwrap();
        tx.frame.len()
    };
    assert_eq!(
        ping_len(&dir.join("run")),
        ping_len(&plain_dir) + wire::auth::TAG_BYTES
    );

    // A key file that is missing, or not a key: exit 2, naming the file.
    std::fs::write(&key, "not a key\n").unwrap();
    for case in ["malformed", "missing"] {
        let output = navstack(&["run", mission.to_str().unwrap(), "--out"])
            .arg(dir.join(format!("run-{case}")))
            .output()
            .unwrap();
        assert_eq!(output.status.code(), Some(2), "{case}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            stderr.contains("frame_key_file") && stderr.contains("frame.key"),
            "{case}: {stderr}"
        );
        std::fs::remove_file(&key).unwrap_or_default();
    }
}

/// The socket directories (`navstack-<launcher pid>-*`) directly under `tmp`.
fn socket_dirs(tmp: &Path) -> Vec<std::path::PathBuf> {
    std::fs::read_dir(tmp)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect()
}

#[test]
fn a_lockstep_run_meshes_over_unix_sockets_removed_at_the_end_and_over_tcp_when_paths_are_too_long()
{
    let dir = out_dir("sockets");
    // The launcher and its processes find the socket directory through TMPDIR: one short enough,
    // and one whose socket paths would pass the 108 bytes of a socket address.
    let short = dir.path().join("t");
    let long = dir.path().join("x".repeat(100));
    let mut digests = Vec::new();
    for (tmp, unix) in [(&short, true), (&long, false)] {
        std::fs::create_dir_all(tmp).unwrap();
        let out = dir.path().join(if unix { "unix" } else { "tcp" });
        let mut child = navstack(&[
            "run",
            "--no-record",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ])
        .env("TMPDIR", tmp)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("navstack runs");
        // Under way: with Unix sockets, the router's and every process's socket in one directory.
        let deadline = Instant::now() + Duration::from_secs(60);
        let mut seen = Vec::new();
        while unix && child.try_wait().unwrap().is_none() && Instant::now() < deadline {
            if let [socket_dir] = socket_dirs(tmp).as_slice() {
                seen = std::fs::read_dir(socket_dir)
                    .map(|d| {
                        d.filter_map(|e| e.ok())
                            .map(|e| e.file_name().to_string_lossy().into_owned())
                            .filter(|n| n.ends_with(".sock"))
                            .collect()
                    })
                    .unwrap_or_default();
                if seen.len() == 5 {
                    break;
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let report = report_of(&child.wait_with_output().unwrap(), &out);
        if unix {
            seen.sort();
            assert_eq!(
                seen,
                [
                    "acoustic-channel-emulator.sock",
                    "beacon-planner.sock",
                    "localizer-auv1.sock",
                    "router.sock",
                    "world-sim.sock"
                ],
                "the sockets while the run was under way"
            );
        }
        assert_eq!(
            socket_dirs(tmp),
            Vec::<std::path::PathBuf>::new(),
            "left behind"
        );
        digests.push(deterministic_part(&report));
    }
    assert_eq!(
        digests[0], digests[1],
        "Unix sockets and TCP give the same run"
    );
}

/// A `TMPDIR` where the run's socket directory cannot be made: the processes mesh over loopback TCP
/// instead, and the launcher says so. And the socket directory that a launcher killed before its end
/// left behind (its pid has no process) is removed by the next run.
#[test]
fn a_lockstep_run_meshes_over_tcp_without_a_usable_tmpdir_and_sweeps_a_killed_runs_sockets() {
    let dir = out_dir("tmpdir");
    let tmp = dir.path().join("t");
    std::fs::create_dir_all(&tmp).unwrap();
    let dead = {
        let mut child = Command::new("true").spawn().expect("`true` runs");
        let pid = child.id();
        child.wait().expect("`true` ends");
        pid
    };
    let stale = tmp.join(format!("navstack-{dead}-0badf00d"));
    std::fs::create_dir_all(&stale).unwrap();
    std::fs::write(stale.join("router.sock"), b"").unwrap();
    // As short as `t`, so that its socket paths would fit.
    let missing = dir.path().join("m");
    let mut digests = Vec::new();
    for (tmpdir, name) in [(&tmp, "swept"), (&missing, "missing")] {
        let out = dir.path().join(name);
        let output = navstack(&[
            "run",
            "--no-record",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ])
        .env("TMPDIR", tmpdir)
        .output()
        .expect("navstack runs");
        let report = report_of(&output, &out);
        let stderr = String::from_utf8_lossy(&output.stderr);
        let warned = stderr.contains("use loopback TCP instead")
            && stderr.contains(missing.to_str().unwrap());
        assert_eq!(warned, name == "missing", "the warning, in:\n{stderr}");
        digests.push(deterministic_part(&report));
    }
    assert!(!stale.exists(), "the killed run's socket directory is left");
    assert_eq!(socket_dirs(&tmp), Vec::<std::path::PathBuf>::new());
    assert!(!missing.exists(), "TMPDIR was made");
    assert_eq!(digests[0], digests[1], "TCP gives the same run");
}
