//! `navstack report FILE.mcap`: the report, tracks and plots of a run from its recording alone
//! (DESIGN 5.7): the way to score a field session or a run started by hand afterwards.
//!
//! The recording's raw channels are fed, in the order they were recorded, through the same gate as a
//! process's (origin, sequence number, time within the mission) into the same [`Evaluator`] that
//! `navstack run` embeds; the processes' statuses give their restarts and refusals, and the clock's
//! `sim/stop` the steps and digest. So the numbers are the run's own: only what the launcher alone knows
//! (pids, exit codes, input lateness) is missing, and the wall time is the recording's.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use bus::gate::{check_origin, Rejections};
use bus::process::{mission_end_ns, Clock};
use navcore::mission::Mission;
use wire::keys::{self, Key};
use wire::node::Node;
use wire::origin::SeqWindow;
use wire::sim::Stop;

use crate::cli::ReportArgs;
use crate::evaluate_cmd::Statuses;
use crate::missions::{self, BadInput};
use crate::run_cmd::{self, Launched};
use navstack::evaluator::Evaluator;
use navstack::recording::{self, Sample};

pub fn run(args: &ReportArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let bytes = std::fs::read(&args.recording)
        .with_context(|| format!("reading `{}`", args.recording.display()))?;
    let shown = args.recording.display().to_string();
    let (info, recorded_wall_s) =
        recording::metadata(&bytes).with_context(|| format!("reading `{shown}`"))?;
    let mut mission = match (&args.mission, &info) {
        (Some(path), _) => missions::load(Some(path))?,
        (None, Some(info)) => Mission::parse(&info.mission_toml, &info.name)
            .map_err(|e| BadInput(format!("the mission recorded in `{shown}`: {e}")))?,
        (None, None) => {
            return Err(BadInput(format!(
            "`{shown}` does not say what mission it holds (`navstack record` does not know it): \
                 give the mission file with --mission"
        ))
            .into())
        }
    };
    if let Some(seed) = args.seed.or(info.as_ref().map(|i| i.seed)) {
        mission.seed = seed;
    }
    let (samples, cut_short) = recording::raw_samples_lenient(&bytes);
    if let Some(e) = cut_short {
        if samples.is_empty() {
            return Err(e.context(format!("reading `{shown}`")));
        }
        eprintln!("navstack report: `{shown}`: {e:#}; scoring what comes before");
    }
    let scored = score(&mission, &samples)?;
    let clock = match info.as_ref().map(|i| i.clock.as_str()) {
        Some("wall") => Clock::Wall,
        Some(_) => Clock::Lockstep,
        // Only the lockstep clock sends a stop with steps.
        None if scored.obs.stop.as_ref().is_some_and(|s| s.steps > 0) => Clock::Lockstep,
        None => Clock::Wall,
    };
    let time_scale = info.as_ref().map_or(1.0, |i| i.time_scale);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| default_out(&args.recording));
    std::fs::create_dir_all(&out).with_context(|| format!("creating `{}`", out.display()))?;
    let launched = Launched {
        completed: match clock {
            Clock::Lockstep => scored.obs.stop.as_ref().is_some_and(|s| s.completed),
            // No stop on the wall clock: complete if the recording holds the mission's last step.
            Clock::Wall => scored
                .obs
                .beacon_m
                .last()
                .is_some_and(|p| p.iter().all(|x| x.is_finite())),
        },
        ..scored
    };
    let wall_time_s = recorded_wall_s.unwrap_or_else(|| started.elapsed().as_secs_f64());
    let report = run_cmd::write_outputs(&mission, launched, clock, time_scale, wall_time_s, &out)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        run_cmd::print_summary(&report, &out);
    }
    eprintln!(
        "navstack report: {} sample(s) of `{shown}` scored in {:.2} s",
        samples.len(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `DIR/STEM-report` for `DIR/STEM.mcap`: beside the recording, never over a run's own report.
fn default_out(recording: &Path) -> PathBuf {
    let stem = recording
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    recording
        .parent()
        .unwrap_or(Path::new("."))
        .join(format!("{stem}-report"))
}

/// Scores `mission` from its recorded `samples`: what the run's evaluator would have seen, through the
/// same gate.
pub(crate) fn score(mission: &Mission, samples: &[(u64, Sample)]) -> anyhow::Result<Launched> {
    let table = wire::table::NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))
        .map_err(|e| BadInput(format!("the mission's AUVs: {e}")))?;
    let mut evaluator = Evaluator::new(mission, |_| {})?;
    let mut statuses = Statuses::new(&mission.name, table.members());
    let rejections = Rejections::new();
    let end_ns = mission_end_ns(mission);
    let mut windows: BTreeMap<(String, String, u64), SeqWindow> = BTreeMap::new();
    let mut stop: Option<Stop> = None;
    let mut now_ns = 0u64;
    let mut of_mission = 0usize;
    for (_, sample) in samples {
        let Some(parsed) = keys::parse(&mission.name, &sample.key) else {
            continue;
        };
        of_mission += 1;
        let attachment = sample.attachment.as_deref();
        match parsed {
            Key::Truth(_)
            | Key::Estimate(_)
            | Key::PlannerState
            | Key::AcousticTx(_)
            | Key::AcousticRx(_) => {}
            Key::Status(_) => {
                statuses.file(&sample.key, attachment, &sample.payload);
                continue;
            }
            Key::SimStop => {
                let from_clock = check_origin(
                    &mission.name,
                    &sample.key,
                    attachment,
                    &sample.payload,
                    end_ns,
                )
                .is_ok();
                if let (true, Ok(s)) = (from_clock, wire::decode::<Stop>(&sample.payload)) {
                    stop = Some(s);
                }
                continue;
            }
            _ => continue,
        }
        let origin = match check_origin(
            &mission.name,
            &sample.key,
            attachment,
            &sample.payload,
            end_ns,
        ) {
            Ok(origin) => origin,
            Err(why) => {
                rejections.reject(&sample.key, &why);
                continue;
            }
        };
        let stream = (
            sample.key.clone(),
            origin.sender.clone(),
            origin.incarnation,
        );
        if !windows.entry(stream).or_default().accept(origin.seq) {
            rejections.reject(
                &sample.key,
                &wire::node::Refusal::Stale {
                    sender: origin.sender,
                    seq: origin.seq,
                },
            );
            continue;
        }
        match evaluator.decode(&sample.key, &sample.payload) {
            Ok(input) => {
                if let Some(header) = wire::peek_header(&sample.payload) {
                    now_ns = now_ns.max(header.t_ns);
                }
                evaluator
                    .step(now_ns, vec![input], &mut wire::node::Outbox::default())
                    .map_err(|e| anyhow::anyhow!("the evaluator: {e}"))?;
            }
            Err(why) => rejections.reject(&sample.key, &why),
        }
    }
    if of_mission == 0 && !samples.is_empty() {
        let recorded: std::collections::BTreeSet<&str> = samples
            .iter()
            .filter_map(|(_, s)| wire::json::mission_of(&s.key))
            .collect();
        return Err(BadInput(format!(
            "no message of mission `{}` in the recording (it holds {recorded:?}): is it the right \
             mission file?",
            mission.name
        ))
        .into());
    }
    Ok(Launched {
        obs: evaluator.observations(stop),
        processes: statuses.processes(),
        evaluator_rejected: rejections.rejected_total(),
        completed: false,
    })
}
