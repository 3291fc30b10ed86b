//! Whole-stack speed (issue 10's targets): the default 2-hour mission in-process and through separate
//! processes, the ten-AUV mission (`config/ten-auvs.toml`) through separate processes, and a 100-seed
//! sweep of the default mission. Every figure is the median of repeated whole runs, with the in-process
//! run of the same machine and moment as the baseline the others are quoted against.
//!
//! `cargo bench --bench stack` (add `-- --quick` for fewer repeats). Multi-process runs are timed from
//! outside (whole `navstack` process, start-up, router and report included) and by their own report's
//! `wall_time_s`; the results are also written to `target/bench-stack.json`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use serde_json::{json, Value};

const NAVSTACK: &str = env!("CARGO_BIN_EXE_navstack");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    if n % 2 == 1 {
        xs[n / 2]
    } else {
        0.5 * (xs[n / 2 - 1] + xs[n / 2])
    }
}

/// Runs `navstack ARGS --json` and returns (whole-process seconds, its JSON).
fn navstack(args: &[&str]) -> (f64, Value) {
    let t0 = Instant::now();
    let out = Command::new(NAVSTACK)
        .args(args)
        .arg("--json")
        .current_dir(ROOT)
        .output()
        .expect("navstack runs");
    let elapsed = t0.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "navstack {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    (elapsed, value)
}

struct Figure {
    name: &'static str,
    runs: usize,
    /// Whole-process (or, in-process, whole-run) seconds, median.
    median_s: f64,
    /// The run's own `wall_time_s`, median (multi-process runs).
    reported_s: Option<f64>,
    /// Simulated seconds per wall second, at the median.
    real_time_factor: Option<f64>,
    target_s: f64,
}

fn run_processes(
    name: &'static str,
    mission: Option<&str>,
    runs: usize,
    dir: &Path,
    target_s: f64,
) -> Figure {
    let (mut whole, mut reported) = (Vec::new(), Vec::new());
    let mut sim_s = 0.0;
    let mut digest = None;
    for i in 0..runs {
        let out = dir.join(format!("{name}-{i}"));
        let mut args = vec!["run"];
        if let Some(m) = mission {
            args.push(m);
        }
        let out_s = out.display().to_string();
        args.extend(["--out", &out_s]);
        let (t, report) = navstack(&args);
        whole.push(t);
        reported.push(report["wall_time_s"].as_f64().expect("wall_time_s"));
        sim_s = report["sim_time_s"].as_f64().expect("sim_time_s");
        // Every repeat must give the same numbers, or the figure measures different runs.
        let d = report["digest"].as_str().expect("digest").to_owned();
        assert!(
            digest.get_or_insert(d.clone()) == &d,
            "{name}: digest changed between runs"
        );
    }
    let median_s = median(whole);
    Figure {
        name,
        runs,
        median_s,
        reported_s: Some(median(reported)),
        real_time_factor: Some(sim_s / median_s),
        target_s,
    }
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    // `cargo bench` passes `--bench`; anything else (a filter) is ignored: this harness runs it all.
    let repeats = |full: usize| if quick { full.div_ceil(3).max(1) } else { full };
    let dir = tempdir();

    let mission = navcore::mission::Mission::parse(
        &std::fs::read_to_string(Path::new(ROOT).join("config/default.toml"))
            .expect("default mission"),
        "default",
    )
    .expect("the default mission parses");
    let in_process_runs = repeats(21);
    let mut times = Vec::new();
    for _ in 0..in_process_runs {
        let t0 = Instant::now();
        let (summary, _) = navstack::in_process::run(&mission).expect("in-process run");
        times.push(t0.elapsed().as_secs_f64());
        std::hint::black_box(summary);
    }
    let median_s = median(times);
    let sim_s = mission.model.steps as f64 * mission.model.tau_s;
    let mut figures = vec![Figure {
        name: "default mission, in-process",
        runs: in_process_runs,
        median_s,
        reported_s: None,
        real_time_factor: Some(sim_s / median_s),
        target_s: 0.1,
    }];

    figures.push(run_processes(
        "default mission, separate processes",
        None,
        repeats(7),
        &dir,
        2.0,
    ));
    figures.push(run_processes(
        "ten AUVs, separate processes",
        Some("config/ten-auvs.toml"),
        repeats(3),
        &dir,
        7.0,
    ));

    let sweep_runs = repeats(3);
    let mut sweep = Vec::new();
    for i in 0..sweep_runs {
        let out = dir.join(format!("sweep-{i}")).display().to_string();
        let (t, report) = navstack(&["sweep", "--seeds", "100", "--out", &out]);
        assert_eq!(report["runs"], 100);
        sweep.push(t);
    }
    figures.push(Figure {
        name: "100-seed sweep of the default mission",
        runs: sweep_runs,
        median_s: median(sweep),
        reported_s: None,
        real_time_factor: None,
        target_s: 10.0,
    });

    let base = figures[0].median_s;
    println!("| benchmark | runs | median (whole process) | run's own wall_time_s | real-time factor | vs in-process | target |");
    println!("|---|---|---|---|---|---|---|");
    for f in &figures {
        println!(
            "| {} | {} | {:.3} s | {} | {} | {:.0}× | ≤ {} s {} |",
            f.name,
            f.runs,
            f.median_s,
            f.reported_s.map_or("—".into(), |s| format!("{s:.3} s")),
            f.real_time_factor.map_or("—".into(), |r| format!("{r:.0}")),
            f.median_s / base,
            f.target_s,
            if f.median_s <= f.target_s {
                "met"
            } else {
                "missed"
            }
        );
    }
    let json: Vec<Value> = figures
        .iter()
        .map(|f| {
            json!({
                "name": f.name,
                "runs": f.runs,
                "median_s": f.median_s,
                "reported_wall_time_s": f.reported_s,
                "real_time_factor": f.real_time_factor,
                "vs_in_process": f.median_s / base,
                "target_s": f.target_s,
            })
        })
        .collect();
    let path = Path::new(ROOT).join("target/bench-stack.json");
    if std::fs::write(
        &path,
        serde_json::to_string_pretty(&json).expect("JSON") + "\n",
    )
    .is_ok()
    {
        println!("written to {}", path.display());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn tempdir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("navstack-bench-stack-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a scratch directory");
    dir
}
