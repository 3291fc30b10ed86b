//! `navstack evaluate`: scores a run whose processes were started by hand, on any hosts (DESIGN 5.5).
//! In lockstep it joins the clock as member `evaluator` (world-sim must be given `--member evaluator`);
//! on the wall clock it observes from the epoch to the mission's end. It writes the same report, tracks
//! and plots as `navstack run`; each process's refusals come from the statuses it publishes.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use bus::clock::Timing;
use bus::driver::{drive, ClockMode, DriverConfig, WallClock};
use bus::gate::{check_origin, Rejections};
use bus::process::{mission_end_ns, parse_epoch, Clock, Shutdown};
use wire::node::NodeStatus;

use crate::cli::EvaluateArgs;
use crate::missions;
use crate::run_cmd::{self, Launched, ProcessReport};
use navstack::evaluator::Evaluator;

pub fn run(args: &EvaluateArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let mut mission = missions::load(Some(&args.mission))?;
    if let Some(seed) = args.seed {
        mission.seed = seed;
    }
    let clock = match args.clock {
        Clock::Lockstep => {
            if args.epoch.is_some() || args.time_scale != 1.0 {
                return Err(missions::BadInput(
                    "--epoch and --time-scale are for the wall clock: add --clock wall".into(),
                )
                .into());
            }
            ClockMode::Lockstep(Timing {
                step_timeout: Duration::from_secs(30),
                grace: Duration::from_secs_f64(args.partition_grace_s),
            })
        }
        Clock::Wall => {
            let Some(epoch) = &args.epoch else {
                return Err(missions::BadInput(
                    "--epoch: the wall clock needs the run's epoch (the one its processes got)"
                        .into(),
                )
                .into());
            };
            if !(args.time_scale.is_finite() && args.time_scale > 0.0) {
                return Err(missions::BadInput(format!(
                    "--time-scale: expected a positive factor, got {}",
                    args.time_scale
                ))
                .into());
            }
            ClockMode::Wall(WallClock {
                epoch: parse_epoch(epoch).map_err(|e| missions::BadInput(e.to_string()))?,
                time_scale: args.time_scale,
            })
        }
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating `{}`", args.out.display()))?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let launched = runtime.block_on(async {
        let shutdown = Shutdown::on_signals();
        let session = bus::session::open_waiting(&args.bus()).await?;
        // The processes' statuses, for their refusal counts.
        let members =
            wire::table::NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))?.members();
        let statuses = Arc::new(Mutex::new(Statuses::new(&mission.name, members)));
        let sink = statuses.clone();
        let _status = session
            .declare_subscriber(wire::keys::status_any(&mission.name))
            .callback(move |sample| {
                let payload = sample.payload().to_bytes();
                let attachment = sample.attachment().map(|a| a.to_bytes().into_owned());
                if let Ok(mut all) = sink.lock() {
                    all.file(sample.key_expr().as_str(), attachment.as_deref(), &payload);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to the statuses: {e}"))?;
        let mut evaluator = Evaluator::new(&mission, |_| {})?;
        let rejections = Rejections::new();
        let driver = DriverConfig {
            mission: mission.name.clone(),
            end_ns: mission_end_ns(&mission),
            clock,
            status_file: None,
        };
        let finished = drive(
            &mut evaluator,
            &session,
            &driver,
            rejections.clone(),
            shutdown,
        )
        .await?;
        // Every process publishes a last status when it stops: wait a little for them.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
        while !statuses.lock().is_ok_and(|s| s.all_stopped())
            && tokio::time::Instant::now() < deadline
        {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let processes = statuses.lock().map(|s| s.processes()).unwrap_or_default();
        let completed =
            !finished.interrupted && finished.stop.as_ref().is_none_or(|stop| stop.completed);
        let _ = session.close().await;
        anyhow::Ok(Launched {
            obs: evaluator.observations(finished.stop),
            processes,
            evaluator_rejected: rejections.rejected_total(),
            completed,
        })
    })?;
    let report = run_cmd::write_outputs(
        &mission,
        launched,
        args.clock,
        args.time_scale,
        started.elapsed().as_secs_f64(),
        &args.out,
    )?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        run_cmd::print_summary(&report, &args.out);
    }
    if !report.completed {
        anyhow::bail!(
            "the run did not complete: the partial report is in `{}`",
            args.out.join("report.json").display()
        );
    }
    Ok(())
}

/// The processes' statuses as an observer sees them (`status/<member>`): the mission's members only,
/// per member and incarnation the latest (a restarted process is a new incarnation; their counts add
/// up).
pub(crate) struct Statuses {
    mission: String,
    members: Vec<String>,
    all: BTreeMap<(String, u64), NodeStatus>,
}

impl Statuses {
    /// No status yet of `members` of `mission`.
    pub(crate) fn new(mission: &str, members: Vec<String>) -> Self {
        Self {
            mission: mission.to_owned(),
            members,
            all: BTreeMap::new(),
        }
    }

    /// Files a status sample, unless its origin is not the member it speaks for.
    pub(crate) fn file(&mut self, key: &str, attachment: Option<&[u8]>, payload: &[u8]) {
        let Ok(origin) = check_origin(&self.mission, key, attachment, payload, u64::MAX) else {
            return;
        };
        let Some(status) = wire::decode::<NodeStatus>(payload).ok().filter(|s| {
            s.member == origin.sender
                && s.incarnation == origin.incarnation
                && self.members.contains(&s.member)
        }) else {
            return;
        };
        let id = (status.member.clone(), status.incarnation);
        if self
            .all
            .get(&id)
            .is_none_or(|s| s.header.seq < status.header.seq)
        {
            self.all.insert(id, status);
        }
    }

    /// Whether every member's latest incarnation has said it stopped.
    pub(crate) fn all_stopped(&self) -> bool {
        self.members.iter().all(|m| {
            self.all
                .iter()
                .filter(|((member, _), _)| member == m)
                .max_by_key(|(_, s)| s.header.t_ns)
                .is_some_and(|(_, s)| s.stopped)
        })
    }

    /// Each member seen, in the node table's order: restarts and refusals (no pid or exit code: those
    /// only the launcher knows).
    pub(crate) fn processes(&self) -> Vec<ProcessReport> {
        self.members
            .iter()
            .filter_map(|m| {
                let incarnations: Vec<&NodeStatus> = self
                    .all
                    .iter()
                    .filter(|((member, _), _)| member == m)
                    .map(|(_, s)| s)
                    .collect();
                let mut by_key: BTreeMap<String, u64> = BTreeMap::new();
                for s in &incarnations {
                    for (key, n) in &s.rejected {
                        *by_key.entry(key.clone()).or_insert(0) += n;
                    }
                }
                let restarts = u32::try_from(incarnations.len().checked_sub(1)?).ok()?;
                Some(ProcessReport {
                    name: m.clone(),
                    pid: None,
                    exit_code: None,
                    restarts,
                    rejected_inputs: by_key.values().sum(),
                    rejected_by_key: by_key,
                    // Not in a process's status message: only `navstack run` has them.
                    frames_rejected: BTreeMap::new(),
                    input_lateness_ms: None,
                })
            })
            .collect()
    }
}
