//! `navstack run`: the whole stack as separate OS processes on a Zenoh router embedded here on loopback,
//! then the report (DESIGN.md 5.1, 5.4).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use bus::process::members;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use navcore::mission::{Mission, Mode};
use serde::Serialize;
use tokio::process::{Child, Command};

use crate::cli::RunArgs;
use crate::evaluator::{self, AuvSample, LinkCount, Observations};
use crate::missions;
use crate::plot::{self, Figure, Series};
use navcore::metrics::ErrorStats;

/// How long a step may take before the run is declared stalled (wall-clock).
const STEP_TIMEOUT: Duration = Duration::from_secs(30);

/// One started process.
struct Process {
    name: String,
    child: Child,
    log: PathBuf,
}

#[derive(Serialize)]
struct Stats {
    rms: f64,
    max: f64,
}

#[derive(Serialize)]
struct AuvReport {
    id: String,
    true_error_m: Stats,
    ekf_sigma_m: Stats,
    model_error_m: Stats,
}

#[derive(Serialize)]
struct ProcessReport {
    name: String,
    pid: u32,
    exit_code: Option<i32>,
}

#[derive(Serialize)]
struct Report {
    mission: String,
    seed: u64,
    mode: Mode,
    sim_time_s: f64,
    wall_time_s: f64,
    real_time_factor: f64,
    auvs: Vec<AuvReport>,
    links: Vec<LinkCount>,
    processes: Vec<ProcessReport>,
    /// Clock steps, microsteps included.
    steps: u64,
    /// The clock's fold of every member's per-step digest: equal runs have equal digests.
    digest: String,
}

pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let mut mission = missions::load(args.mission.as_deref())?;
    if let Some(seed) = args.seed {
        mission.seed = seed;
    }
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => PathBuf::from("runs").join(format!("{}-{}", mission.name, timestamp())),
    };
    std::fs::create_dir_all(out.join("logs"))
        .with_context(|| format!("creating `{}`", out.display()))?;
    // Every process reads the same file, kept with the results.
    let mission_file = out.join("mission.toml");
    match &args.mission {
        Some(path) => std::fs::copy(path, &mission_file).map(|_| ()),
        None => std::fs::write(&mission_file, missions::DEFAULT_MISSION),
    }
    .with_context(|| format!("writing `{}`", mission_file.display()))?;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let (obs, processes) = runtime.block_on(launch(&mission, &mission_file, &out, args))?;
    let wall_time_s = started.elapsed().as_secs_f64();
    let report = write_outputs(&mission, &obs, processes, wall_time_s, &out)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_summary(&report, &out);
    }
    Ok(())
}

/// `navstack router`: a Zenoh router until Ctrl-C.
pub fn router(args: &crate::cli::RouterArgs) -> anyhow::Result<()> {
    let bus_args = bus::session::BusArgs {
        connect: args.connect.clone(),
        listen: args.listen.clone(),
        mode: bus::session::Mode::Router,
        zenoh_config: args.zenoh_config.clone(),
        multicast_scouting: false,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let session = bus::session::open(&bus_args).await?;
        eprintln!(
            "navstack router listening on {:?}; Ctrl-C to stop",
            args.listen
        );
        tokio::signal::ctrl_c().await?;
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing the router: {e}"))?;
        Ok(())
    })
}

async fn launch(
    mission: &Mission,
    mission_file: &Path,
    out: &Path,
    args: &RunArgs,
) -> anyhow::Result<(Observations, Vec<ProcessReport>)> {
    let (router, endpoint) = bus::session::open_loopback_router().await?;
    let mut specs: Vec<(String, &str, Vec<String>)> = vec![
        (
            members::WORLD_SIM.into(),
            "world-sim",
            vec!["--member".into(), members::EVALUATOR.into()],
        ),
        (members::BEACON_PLANNER.into(), "beacon-planner", vec![]),
        (members::CHANNEL.into(), "acoustic-channel-emulator", vec![]),
    ];
    for auv in &mission.auvs {
        specs.push((
            members::localizer(&auv.id),
            "survey-auv-localizer",
            vec!["--auv".into(), auv.id.clone()],
        ));
    }
    if args.reverse_start {
        specs.reverse();
    }
    // Each process is this same executable running one of its process subcommands, so that the stack
    // needs nothing but `navstack` (the standalone binaries are the same code, for the field).
    let exe = std::env::current_exe().context("locating the navstack executable")?;
    let mut processes = Vec::new();
    for (name, subcommand, extra) in specs {
        let log = out.join("logs").join(format!("{name}.log"));
        let mut command = Command::new(&exe);
        command
            .arg(subcommand)
            .arg("--mission")
            .arg(mission_file)
            .args(["--connect", &endpoint, "--seed", &mission.seed.to_string()])
            .args(&extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(File::create(&log).with_context(|| format!("creating `{}`", log.display()))?)
            .kill_on_drop(true);
        let child = command
            .spawn()
            .with_context(|| format!("starting `{name}`"))?;
        processes.push(Process { name, child, log });
    }

    let total_s = mission.model.steps as f64 * mission.model.tau_s;
    let progress = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::with_draw_target(Some(total_s as u64), ProgressDrawTarget::stderr())
    };
    progress.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} s simulated {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    progress.set_prefix(mission.name.clone());
    let evaluation = evaluator::evaluate(mission, router.clone(), STEP_TIMEOUT, |t_s| {
        progress.set_position(t_s.min(total_s) as u64)
    });
    tokio::pin!(evaluation);

    // Run until the evaluator has seen the end, a process fails, or Ctrl-C.
    let outcome: anyhow::Result<Observations> = tokio::select! {
        result = &mut evaluation => result.map_err(anyhow::Error::from),
        (name, status, log) = first_failure(&mut processes) => {
            Err(anyhow::anyhow!("process `{name}` exited with {status}: {}", last_line(&log)))
        }
        _ = tokio::signal::ctrl_c() => Err(anyhow::anyhow!("interrupted")),
    };
    progress.finish_and_clear();
    let mut reports = finish(&mut processes, outcome.is_ok()).await;
    if args.reverse_start {
        // The report lists the processes in the same order whatever order they started in.
        reports.reverse();
    }
    let obs = outcome.map_err(|e| {
        let logs = out.join("logs");
        e.context(format!(
            "the run stopped (process logs in `{}`)",
            logs.display()
        ))
    })?;
    match &obs.stop {
        Some(stop) if stop.completed => {}
        Some(stop) => bail!(
            "the run stopped: {} (process logs in `{}`)",
            stop.reason,
            out.join("logs").display()
        ),
        None => bail!("the run ended without a stop message"),
    }
    if let Some(failed) = reports.iter().find(|p| p.exit_code != Some(0)) {
        bail!(
            "process `{}` exited with {:?} after the run",
            failed.name,
            failed.exit_code
        );
    }
    drop(router);
    Ok((obs, reports))
}

/// Waits until some process exits unsuccessfully (never resolves while all run or exit cleanly).
async fn first_failure(processes: &mut [Process]) -> (String, String, PathBuf) {
    loop {
        for p in processes.iter_mut() {
            if let Ok(Some(status)) = p.child.try_wait() {
                if !status.success() {
                    return (p.name.clone(), status.to_string(), p.log.clone());
                }
            }
        }
        // Polling a handful of children; a child's exit is not on the simulation's critical path.
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Waits for every process to exit (after a normal stop they do so by themselves), killing the rest.
async fn finish(processes: &mut [Process], wait: bool) -> Vec<ProcessReport> {
    let mut reports = Vec::new();
    for p in processes.iter_mut() {
        let pid = p.child.id().unwrap_or(0);
        let status = if wait {
            match tokio::time::timeout(Duration::from_secs(10), p.child.wait()).await {
                Ok(Ok(status)) => Some(status),
                _ => None,
            }
        } else {
            None
        };
        let status = match status {
            Some(s) => Some(s),
            None => {
                let _ = p.child.start_kill();
                p.child.wait().await.ok()
            }
        };
        reports.push(ProcessReport {
            name: p.name.clone(),
            pid,
            exit_code: status.and_then(|s| s.code()),
        });
    }
    reports
}

fn last_line(log: &Path) -> String {
    std::fs::read_to_string(log)
        .ok()
        .and_then(|text| {
            text.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .map(str::to_owned)
        })
        .unwrap_or_else(|| format!("no output (see `{}`)", log.display()))
}

fn write_outputs(
    mission: &Mission,
    obs: &Observations,
    processes: Vec<ProcessReport>,
    wall_time_s: f64,
    out: &Path,
) -> anyhow::Result<Report> {
    let tau_s = mission.model.tau_s;
    let stop = obs.stop.as_ref().expect("checked by launch");
    let mut auvs = Vec::new();
    for (j, auv) in mission.auvs.iter().enumerate() {
        let samples = &obs.auvs[j];
        let stats = |values: Vec<f64>| {
            let st = ErrorStats::from_errors(values);
            Stats {
                rms: st.rms_m,
                max: st.max_m,
            }
        };
        auvs.push(AuvReport {
            id: auv.id.clone(),
            true_error_m: stats(samples.iter().map(AuvSample::true_error_m).collect()),
            ekf_sigma_m: stats(samples.iter().map(|s| s.ekf_sigma_m).collect()),
            model_error_m: stats(samples.iter().map(|s| s.model_error_m).collect()),
        });
        let path = out.join(format!("track-{}.csv", auv.id));
        let mut csv = BufWriter::new(
            File::create(&path).with_context(|| format!("creating `{}`", path.display()))?,
        );
        writeln!(
            csv,
            "step,t_s,true_x_m,true_y_m,est_x_m,est_y_m,true_error_m,ekf_sigma_m,model_error_m"
        )?;
        for (i, s) in samples.iter().enumerate() {
            let k = i + 1;
            writeln!(
                csv,
                "{k},{},{},{},{},{},{},{},{}",
                k as f64 * tau_s,
                s.truth_m[0],
                s.truth_m[1],
                s.estimate_m[0],
                s.estimate_m[1],
                s.true_error_m(),
                s.ekf_sigma_m,
                s.model_error_m
            )?;
        }
        csv.flush()?;
    }
    let path = out.join("track-beacon.csv");
    let mut csv = BufWriter::new(
        File::create(&path).with_context(|| format!("creating `{}`", path.display()))?,
    );
    writeln!(csv, "step,t_s,x_m,y_m")?;
    for (k, p) in obs.beacon_m.iter().enumerate() {
        writeln!(csv, "{k},{},{},{}", k as f64 * tau_s, p[0], p[1])?;
    }
    csv.flush()?;

    plot::write_figure(&figure(mission, obs), &out.join("run"))?;
    let report = Report {
        mission: mission.name.clone(),
        seed: mission.seed,
        mode: mission.planner.mode,
        sim_time_s: mission.model.steps as f64 * tau_s,
        wall_time_s,
        real_time_factor: mission.model.steps as f64 * tau_s / wall_time_s,
        auvs,
        links: obs.links.clone(),
        processes,
        steps: stop.steps,
        digest: format!("{:016x}", stop.digest),
    };
    let path = out.join("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing `{}`", path.display()))?;
    Ok(report)
}

fn figure(mission: &Mission, obs: &Observations) -> Figure {
    let tau_s = mission.model.tau_s;
    let mut paths = Vec::new();
    let mut errors = Vec::new();
    for (j, auv) in mission.auvs.iter().enumerate() {
        let s = &obs.auvs[j];
        paths.push(Series {
            label: format!("True path ({})", auv.id),
            points: s.iter().map(|x| (x.truth_m[0], x.truth_m[1])).collect(),
        });
        paths.push(Series {
            label: format!("Estimated path ({})", auv.id),
            points: s
                .iter()
                .map(|x| (x.estimate_m[0], x.estimate_m[1]))
                .collect(),
        });
        let t = |i: usize| (i + 1) as f64 * tau_s;
        errors.push(Series {
            label: format!("True error ({})", auv.id),
            points: s
                .iter()
                .enumerate()
                .map(|(i, x)| (t(i), x.true_error_m()))
                .collect(),
        });
        errors.push(Series {
            label: format!("EKF 1-sigma ({})", auv.id),
            points: s
                .iter()
                .enumerate()
                .map(|(i, x)| (t(i), x.ekf_sigma_m))
                .collect(),
        });
        errors.push(Series {
            label: format!("Model error ({})", auv.id),
            points: s
                .iter()
                .enumerate()
                .map(|(i, x)| (t(i), x.model_error_m))
                .collect(),
        });
    }
    paths.push(Series {
        label: "Beacon path".into(),
        points: obs.beacon_m.iter().map(|p| (p[0], p[1])).collect(),
    });
    Figure {
        title: format!("navstack run: {}", mission.name),
        paths,
        markers: vec![],
        errors,
    }
}

fn print_summary(report: &Report, out: &Path) {
    println!(
        "mission {} ({:?}, seed {}): {:.0} s simulated in {:.2} s of wall time (real-time factor {:.0}), {} clock steps",
        report.mission, report.mode, report.seed, report.sim_time_s, report.wall_time_s, report.real_time_factor, report.steps
    );
    println!(
        "{:<10} {:>18} {:>18} {:>18}",
        "AUV", "true error (m)", "EKF 1-sigma (m)", "model error (m)"
    );
    println!(
        "{:<10} {:>18} {:>18} {:>18}",
        "", "RMS / max", "RMS / max", "RMS / max"
    );
    for a in &report.auvs {
        println!(
            "{:<10} {:>18} {:>18} {:>18}",
            a.id,
            format!("{:.2} / {:.2}", a.true_error_m.rms, a.true_error_m.max),
            format!("{:.2} / {:.2}", a.ekf_sigma_m.rms, a.ekf_sigma_m.max),
            format!("{:.2} / {:.2}", a.model_error_m.rms, a.model_error_m.max)
        );
    }
    for l in &report.links {
        println!(
            "link {} -> {}: {} sent, {} delivered, {} dropped",
            l.from, l.to, l.sent, l.delivered, l.dropped
        );
    }
    println!("results in {}", out.display());
}

/// UTC `YYYYmmdd-HHMMSS` for run directory names (the wall clock is used for naming only).
fn timestamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}
