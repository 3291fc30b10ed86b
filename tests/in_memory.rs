//! The fast tier: every process's node driven in one process by the in-memory lockstep driver
//! (`bus::memory`), as mini-redis tests its handler without a socket. The same nodes, the same steps and
//! the same digest as the multi-process run, in milliseconds.

use bus::memory;
use navcore::mission::Mission;

fn mission(text: &str) -> Mission {
    Mission::parse(text, "builtin").expect("a valid mission")
}

/// Runs `mission` in memory with the run's evaluator; returns the summary and what the evaluator saw.
fn run(mission: &Mission) -> (memory::RunSummary, navstack::evaluator::Observations) {
    navstack::in_process::run(mission).expect("the mission runs in memory")
}

/// `navstack run --json` with `args`, which must succeed: its report.
fn navstack_run(args: &[&str]) -> serde_json::Value {
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_navstack"))
        .args(["run", "--json"])
        .args(args)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = values.collect();
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

#[test]
fn the_default_mission_in_memory_keeps_the_auv_localised_and_is_deterministic() {
    let m = mission(include_str!("../config/default.toml"));
    let (summary, obs) = run(&m);
    let true_rms = rms(obs.auvs[0].iter().map(|s| s.true_error_m()));
    assert!(true_rms < 6.0, "{true_rms}");
    assert!(
        obs.auvs[0].iter().all(|s| s.fresh),
        "an estimate at every step"
    );
    let pings = obs.links.iter().find(|l| l.from == "beacon").unwrap();
    assert_eq!(pings.sent, 721);
    let (again, obs_again) = run(&m);
    assert_eq!(summary, again);
    assert_eq!(
        obs.auvs[0]
            .iter()
            .map(|s| s.true_error_m())
            .collect::<Vec<_>>(),
        obs_again.auvs[0]
            .iter()
            .map(|s| s.true_error_m())
            .collect::<Vec<_>>()
    );
    let mut other = m.clone();
    other.seed += 1;
    assert_ne!(run(&other).0.digest, summary.digest);
}

#[test]
fn in_memory_and_separate_processes_give_the_same_digest_and_errors() {
    let m = mission(include_str!("../config/default.toml"));
    let (summary, obs) = run(&m);
    let out = std::env::temp_dir().join(format!("navstack-in-memory-{}", std::process::id()));
    let report = navstack_run(&["--out", out.to_str().unwrap()]);
    assert_eq!(report["digest"], format!("{:016x}", summary.digest));
    assert_eq!(report["steps"], summary.steps);
    let true_rms = rms(obs.auvs[0].iter().map(|s| s.true_error_m()));
    assert_eq!(
        report["auvs"][0]["true_error_m"]["rms"].as_f64().unwrap(),
        true_rms
    );
    // `navstack run --in-process` writes that same report, but for the wall-clock fields and processes.
    let in_process = navstack_run(&["--in-process", "--out", out.to_str().unwrap()]);
    let comparable = |r: &serde_json::Value| {
        let mut r = r.clone();
        for key in ["wall_time_s", "real_time_factor", "processes"] {
            r.as_object_mut().unwrap().remove(key);
        }
        r
    };
    assert_eq!(comparable(&in_process), comparable(&report));
    assert_eq!(in_process["processes"], serde_json::json!([]));
    let _ = std::fs::remove_dir_all(&out);
}
