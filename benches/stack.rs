//! Whole-stack speed (issue 10's targets): the default 2-hour mission in-process and through separate
//! processes, the ten-AUV mission (`config/ten-auvs.toml`) through separate processes, and a 100-seed
//! sweep of the default mission. Every figure is the median of repeated whole runs, with the in-process
//! run of the same machine and moment as the baseline the others are quoted against.
//!
//! With a deliberately slow subscriber on every key (issue 8), the default mission's multi-process run
//! must stay within 10 % of its time without one, measured in the same bench.
//!
//! `cargo bench --bench stack` (add `-- --quick` for fewer repeats). Multi-process runs are timed from
//! outside (whole `navstack` process, start-up, router and report included) and by their own report's
//! `wall_time_s`; the results are also written to `target/bench-stack.json`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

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
fn navstack<S: AsRef<std::ffi::OsStr> + std::fmt::Debug>(args: &[S]) -> (f64, Value) {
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

/// A subscriber on `navstack/default/**` through the router at `endpoint` that sleeps 5 ms in Zenoh's
/// callback for every sample (a busy logger or GUI), connecting as soon as the router is up.
fn slow_observer(
    runtime: &tokio::runtime::Runtime,
    endpoint: &str,
) -> (zenoh::Session, zenoh::pubsub::Subscriber<()>) {
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", r#""client""#.to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("connect/endpoints", format!(r#"["{endpoint}"]"#)),
        ("connect/timeout_ms", "-1".to_owned()),
        (
            "connect/retry",
            "{ period_init_ms: 10, period_max_ms: 20, period_increase_factor: 1 }".to_owned(),
        ),
    ] {
        config.insert_json5(k, &v).expect("observer config");
    }
    runtime.block_on(async {
        let session = tokio::time::timeout(Duration::from_secs(30), zenoh::open(config))
            .await
            .expect("the observer reaches the router")
            .expect("a session");
        let subscriber = session
            .declare_subscriber("navstack/default/**")
            .callback(|_| std::thread::sleep(Duration::from_millis(5)))
            .await
            .expect("a subscriber");
        (session, subscriber)
    })
}

/// One way of running a mission through separate processes.
struct Variant {
    name: &'static str,
    mission: Option<&'static str>,
    extra: &'static [&'static str],
    target_s: f64,
    /// A slow subscriber on every key, on this runtime.
    observed: bool,
}

/// Runs each variant `runs` times, interleaved (one of each in turn), so that their ratios compare runs
/// of the same moments of the machine's load; a figure per variant.
fn run_interleaved(
    variants: &[Variant],
    runs: usize,
    dir: &Path,
    runtime: &tokio::runtime::Runtime,
) -> Vec<Figure> {
    let mut whole = vec![Vec::new(); variants.len()];
    let mut reported = vec![Vec::new(); variants.len()];
    let mut sim_s = vec![0.0; variants.len()];
    let mut digests: Vec<Option<String>> = vec![None; variants.len()];
    for i in 0..runs {
        for (v, variant) in variants.iter().enumerate() {
            let (t, report) = run_once(
                variant,
                &dir.join(format!("{}-{i}", variant.name.replace(' ', "-"))),
                runtime,
            );
            whole[v].push(t);
            reported[v].push(report["wall_time_s"].as_f64().expect("wall_time_s"));
            sim_s[v] = report["sim_time_s"].as_f64().expect("sim_time_s");
            // Every repeat must give the same numbers, or the figure measures different runs.
            let d = report["digest"].as_str().expect("digest").to_owned();
            assert!(
                digests[v].get_or_insert(d.clone()) == &d,
                "{}: digest changed between runs",
                variant.name
            );
        }
    }
    variants
        .iter()
        .enumerate()
        .map(|(v, variant)| {
            let median_s = median(whole[v].clone());
            Figure {
                name: variant.name,
                runs,
                median_s,
                reported_s: Some(median(reported[v].clone())),
                real_time_factor: Some(sim_s[v] / median_s),
                target_s: variant.target_s,
            }
        })
        .collect()
}

fn run_once(variant: &Variant, out: &Path, runtime: &tokio::runtime::Runtime) -> (f64, Value) {
    let mut args = vec!["run".to_owned()];
    if let Some(m) = variant.mission {
        args.push(m.to_owned());
    }
    args.extend(["--out".to_owned(), out.display().to_string()]);
    args.extend(variant.extra.iter().map(|a| a.to_string()));
    if !variant.observed {
        return navstack(&args);
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    args.extend(["--listen".to_owned(), endpoint.clone()]);
    let run = std::thread::spawn(move || navstack(&args));
    let observer = slow_observer(runtime, &endpoint);
    let result = run.join().expect("the run's thread");
    drop(observer);
    result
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

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .expect("a runtime for the observer");
    // Issue 8's targets: recording `run.mcap` costs a run at most 10 %, and so does a subscriber
    // taking 5 ms a sample on every key; the three are interleaved.
    figures.extend(run_interleaved(
        &[
            Variant {
                name: "default mission, separate processes",
                mission: None,
                extra: &[],
                target_s: 2.0,
                observed: false,
            },
            Variant {
                name: "default mission, separate processes, --no-record",
                mission: None,
                extra: &["--no-record"],
                target_s: 2.0,
                observed: false,
            },
            Variant {
                name: "default mission, separate processes, a subscriber taking 5 ms a sample",
                mission: None,
                extra: &[],
                // Replaced below by 1.1 × the run without it.
                target_s: f64::INFINITY,
                observed: true,
            },
        ],
        repeats(7),
        &dir,
        &runtime,
    ));
    figures[3].target_s = 1.1 * figures[1].median_s;
    figures.extend(run_interleaved(
        &[Variant {
            name: "ten AUVs, separate processes",
            mission: Some("config/ten-auvs.toml"),
            extra: &[],
            target_s: 7.0,
            observed: false,
        }],
        repeats(3),
        &dir,
        &runtime,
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
            "| {} | {} | {:.3} s | {} | {} | {:.0}× | ≤ {:.2} s {} |",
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
    // Issue 8's ratios, against runs of the same bench: recording on against off, and a slow
    // subscriber against none.
    let cost = |a: usize, b: usize| 100.0 * (figures[a].median_s / figures[b].median_s - 1.0);
    println!(
        "recording run.mcap costs {:+.1} % (target ≤ +10 %); a subscriber taking 5 ms a sample, {:+.1} % (target ≤ +10 %)",
        cost(1, 2),
        cost(3, 1)
    );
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
