//! `navstack experiment paper`: every row of Tables II–IV of Chitre (OCEANS 2010) planned again, with
//! the paper's numbers beside ours, and the paper's Figs. 1–3 drawn from our plans; and `navstack
//! experiment beyond`: the paper's rows beside the planning options of DESIGN 5.10 on both paper
//! scenarios, every plan scored the same way (sqrt(trace P) of the covariance model along its path).

use std::path::PathBuf;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use navcore::mission::Mission;
use navcore::options::{ErrorModel, Objective, PlanningOptions};
use navcore::plan::{plan_mission_observed, PlannedMission, SearchMethod};
use rayon::prelude::*;
use serde::Serialize;

use crate::cli::{BeyondArgs, PaperArgs, PlannerOverrides};
use crate::missions::{self, PAPER_1AUV, PAPER_2AUV};
use crate::plan_cmd;
use crate::plot::{self, Figure, Series};
use crate::summary::PlanSummary;

/// What the paper reports for one row.
#[derive(Clone, Copy, Debug, Serialize)]
#[serde(untagged)]
pub enum PaperNumbers {
    /// Tables II and III: one AUV's errors and the beacon-to-AUV distances.
    OneAuv {
        rms_error_m: f64,
        max_error_m: f64,
        distance_m: [f64; 3],
    },
    /// Table IV: two AUVs' errors.
    TwoAuvs {
        rms_error_m: [f64; 2],
        max_error_m: [f64; 2],
    },
}

/// One row of the paper's tables.
#[derive(Clone, Copy, Debug)]
struct PaperRow {
    table: &'static str,
    strategy: &'static str,
    actions: u32,
    beacon_speed_mps: f64,
    paper: PaperNumbers,
}

macro_rules! rows {
    ($table:literal, $speed:literal: $( $s:literal $a:literal => [$rms:literal, $max:literal], [$dmin:literal, $dmean:literal, $dmax:literal] ;)*) => {
        [ $( PaperRow { table: $table, strategy: $s, actions: $a, beacon_speed_mps: $speed,
                        paper: PaperNumbers::OneAuv { rms_error_m: $rms, max_error_m: $max,
                                                          distance_m: [$dmin, $dmean, $dmax] } } ),* ]
    };
}

/// Table II: one AUV, s_B = 1.5 m/s.
const TABLE_II: [PaperRow; 15] = rows!("II", 1.5:
    "greedy" 3 => [4.8, 5.9], [107.8, 551.5, 899.1];
    "la1" 3 => [4.4, 5.3], [109.3, 449.8, 655.4];
    "la2" 3 => [3.6, 4.9], [101.9, 242.5, 480.8];
    "la3" 3 => [3.6, 5.0], [105.0, 235.7, 502.9];
    "la4" 3 => [3.6, 4.6], [100.0, 234.3, 417.9];
    "la5" 3 => [3.5, 4.5], [100.1, 184.4, 287.2];
    "greedy" 5 => [4.2, 5.7], [98.8, 352.9, 615.0];
    "la1" 5 => [3.9, 5.2], [100.2, 309.8, 596.7];
    "la2" 5 => [3.5, 4.7], [100.2, 207.8, 417.9];
    "la3" 5 => [3.6, 4.6], [100.6, 237.8, 417.1];
    "la4" 5 => [3.5, 4.6], [100.1, 210.5, 415.3];
    "greedy" 7 => [4.1, 5.7], [101.4, 347.6, 594.9];
    "la1" 7 => [3.9, 5.2], [100.2, 290.6, 599.4];
    "la2" 7 => [3.5, 4.7], [100.0, 206.6, 416.1];
    "la3" 7 => [3.6, 4.6], [100.4, 236.8, 421.7];
);

/// Table III: one AUV, s_B = 2 m/s.
const TABLE_III: [PaperRow; 6] = rows!("III", 2.0:
    "la3" 3 => [3.3, 4.6], [100.9, 193.2, 500.7];
    "la4" 3 => [3.2, 4.2], [100.1, 172.6, 301.9];
    "la5" 3 => [3.1, 3.9], [100.3, 144.5, 228.9];
    "la2" 5 => [3.5, 4.8], [100.0, 251.8, 548.1];
    "la3" 5 => [3.2, 4.6], [100.1, 182.9, 444.5];
    "la4" 5 => [3.1, 4.1], [100.1, 147.0, 273.2];
);

const fn two(
    strategy: &'static str,
    actions: u32,
    speed: f64,
    rms: [f64; 2],
    max: [f64; 2],
) -> PaperRow {
    PaperRow {
        table: "IV",
        strategy,
        actions,
        beacon_speed_mps: speed,
        paper: PaperNumbers::TwoAuvs {
            rms_error_m: rms,
            max_error_m: max,
        },
    }
}

/// Table IV: two AUVs.
const TABLE_IV: [PaperRow; 6] = [
    two("la4", 3, 1.5, [5.3, 4.9], [6.1, 5.9]),
    two("la4", 3, 2.0, [4.1, 4.0], [5.0, 4.7]),
    two("la4", 5, 2.0, [4.1, 3.9], [5.1, 4.8]),
    two("la4", 7, 2.0, [4.1, 3.9], [5.0, 4.8]),
    two("la5", 3, 2.0, [3.9, 4.0], [5.1, 5.0]),
    two("la5", 5, 2.0, [4.0, 3.8], [4.9, 4.7]),
];

/// The rows drawn as the paper's figures: (file stem, table, strategy, A, caption).
const FIGURES: [(&str, &str, &str, u32, &str); 3] = [
    (
        "fig1",
        "II",
        "greedy",
        5,
        "Fig. 1: 1 AUV, greedy, A = 5, s_B = 1.5 m/s",
    ),
    (
        "fig2",
        "III",
        "la4",
        3,
        "Fig. 2: 1 AUV, LA-4, A = 3, s_B = 2 m/s",
    ),
    (
        "fig3",
        "IV",
        "la5",
        5,
        "Fig. 3: 2 AUVs, LA-5, A = 5, s_B = 2 m/s",
    ),
];

/// One row, planned.
#[derive(Debug, Serialize)]
struct RowResult {
    table: &'static str,
    strategy: &'static str,
    actions: u32,
    beacon_speed_mps: f64,
    paper: PaperNumbers,
    ours: PlanSummary,
}

#[derive(Debug, Serialize)]
struct ExperimentOutput {
    rows: Vec<RowResult>,
    figures: Vec<PathBuf>,
    /// Sum of the rows' planning times (s); rows run in parallel, so the wall time is shorter.
    plan_time_s: f64,
    wall_time_s: f64,
}

fn mission_for(row: &PaperRow) -> Result<Mission, missions::BadInput> {
    let (text, origin) = match row.paper {
        PaperNumbers::OneAuv { .. } => (PAPER_1AUV, "config/paper-1auv.toml"),
        PaperNumbers::TwoAuvs { .. } => (PAPER_2AUV, "config/paper-2auv.toml"),
    };
    let mut mission = missions::parse_builtin(text, origin)?;
    let strategy = row
        .strategy
        .parse()
        .map_err(|e| missions::BadInput(format!("{e}")))?;
    missions::apply(
        &mut mission,
        &PlannerOverrides {
            strategy: Some(strategy),
            actions: Some(row.actions),
            beacon_speed: Some(row.beacon_speed_mps),
        },
    );
    Ok(mission)
}

pub fn run_paper(args: &PaperArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let rows: Vec<PaperRow> = TABLE_II
        .iter()
        .chain(&TABLE_III)
        .chain(&TABLE_IV)
        .copied()
        .collect();
    let progress = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::with_draw_target(Some(rows.len() as u64), ProgressDrawTarget::stderr())
    };
    progress.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} rows {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    progress.set_prefix("planning");
    // The longest rows first, so that the last one does not run alone.
    let mut order: Vec<usize> = (0..rows.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(work(&rows[i])));
    let mut planned: Vec<(usize, Mission, PlannedMission, f64)> = order
        .par_iter()
        .map(|&i| {
            let row = &rows[i];
            let mission = mission_for(row)?;
            let (plan, time_s) = plan_cmd::plan(&mission, SearchMethod::BranchAndBound);
            progress.inc(1);
            progress.set_message(format!(
                "(last: table {} {} A={})",
                row.table, row.strategy, row.actions
            ));
            Ok((i, mission, plan, time_s))
        })
        .collect::<Result<_, missions::BadInput>>()?;
    progress.finish_and_clear();
    planned.sort_by_key(|p| p.0);

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the figure directory `{}`", args.out.display()))?;
    let mut figures = Vec::new();
    for (stem, table, strategy, actions, caption) in FIGURES {
        let (_, mission, plan, _) = planned
            .iter()
            .find(|(i, ..)| {
                rows[*i].table == table
                    && rows[*i].strategy == strategy
                    && rows[*i].actions == actions
            })
            .expect("every figure is a row of the tables");
        figures.extend(plot::write_figure(
            &figure(caption, mission, plan),
            &args.out.join(stem),
        )?);
    }

    let results: Vec<RowResult> = planned
        .iter()
        .map(|(i, mission, plan, time_s)| {
            let row = &rows[*i];
            RowResult {
                table: row.table,
                strategy: row.strategy,
                actions: row.actions,
                beacon_speed_mps: row.beacon_speed_mps,
                paper: row.paper,
                ours: PlanSummary::new(mission, plan, *time_s),
            }
        })
        .collect();
    let output = ExperimentOutput {
        plan_time_s: results.iter().map(|r| r.ours.plan_time_s).sum(),
        rows: results,
        figures,
        wall_time_s: started.elapsed().as_secs_f64(),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&output)?);
    } else {
        print!("{}", markdown(&output));
    }
    Ok(())
}

/// A rough size of a row's search, A^(L+1) × N, to schedule the big ones first.
fn work(row: &PaperRow) -> u64 {
    let l: u32 = row
        .strategy
        .strip_prefix("la")
        .and_then(|l| l.parse().ok())
        .unwrap_or(0);
    let n = match row.paper {
        PaperNumbers::OneAuv { .. } => 1,
        PaperNumbers::TwoAuvs { .. } => 2,
    };
    u64::from(row.actions).pow(l + 1) * n
}

fn figure(caption: &str, mission: &Mission, plan: &PlannedMission) -> Figure {
    let scenario = mission.scenario();
    let tau_s = mission.model.tau_s;
    let mut paths: Vec<Series> = mission
        .auvs
        .iter()
        .enumerate()
        .map(|(j, auv)| Series {
            label: format!("Survey path ({})", auv.id),
            points: (0..=plan.steps())
                .map(|t| {
                    let p = scenario.auv_positions_at(t)[j];
                    (p.x, p.y)
                })
                .collect(),
        })
        .collect();
    paths.push(Series {
        label: "Beacon path".into(),
        points: plan
            .beacon
            .iter()
            .map(|b| (b.position_m.x, b.position_m.y))
            .collect(),
    });
    let errors = mission
        .auvs
        .iter()
        .enumerate()
        .map(|(j, auv)| Series {
            label: format!("Error ({})", auv.id),
            points: (0..=plan.steps())
                .map(|t| (t as f64 * tau_s, plan.ellipses_at(t)[j].error_m()))
                .collect(),
        })
        .collect();
    let b0 = plan.beacon[0].position_m;
    Figure {
        title: caption.to_owned(),
        paths,
        markers: vec![("Beacon start".into(), (b0.x, b0.y))],
        regions: plot::geofence_regions(mission),
        errors,
    }
}

fn markdown(output: &ExperimentOutput) -> String {
    use std::fmt::Write;
    let mut md = String::new();
    let titles = [
        ("II", "Table II: 1 AUV, s_B = 1.5 m/s"),
        ("III", "Table III: 1 AUV, s_B = 2 m/s"),
        ("IV", "Table IV: 2 AUVs"),
    ];
    let pair = |paper: f64, ours: f64, digits: usize| format!("{paper:.digits$} / {ours:.digits$}");
    for (table, title) in titles {
        let _ = writeln!(md, "\n## {title} (paper / ours)\n");
        let rows = output.rows.iter().filter(|r| r.table == table);
        if table == "IV" {
            md.push_str("| Strategy | A | s_B (m/s) | RMS AUV1 (m) | RMS AUV2 (m) | Max AUV1 (m) | Max AUV2 (m) |\n");
            md.push_str("|---|---|---|---|---|---|---|\n");
        } else {
            md.push_str("| Strategy | A | RMS error (m) | Max error (m) | Min dist (m) | Mean dist (m) | Max dist (m) |\n");
            md.push_str("|---|---|---|---|---|---|---|\n");
        }
        for r in rows {
            let ours = &r.ours;
            match r.paper {
                PaperNumbers::OneAuv {
                    rms_error_m,
                    max_error_m,
                    distance_m,
                } => {
                    let _ = writeln!(
                        md,
                        "| {} | {} | {} | {} | {} | {} | {} |",
                        r.strategy,
                        r.actions,
                        pair(rms_error_m, ours.auvs[0].rms_error_m, 2),
                        pair(max_error_m, ours.auvs[0].max_error_m, 2),
                        pair(distance_m[0], ours.distance_m.min, 1),
                        pair(distance_m[1], ours.distance_m.mean, 1),
                        pair(distance_m[2], ours.distance_m.max, 1),
                    );
                }
                PaperNumbers::TwoAuvs {
                    rms_error_m,
                    max_error_m,
                } => {
                    let _ = writeln!(
                        md,
                        "| {} | {} | {} | {} | {} | {} | {} |",
                        r.strategy,
                        r.actions,
                        r.beacon_speed_mps,
                        pair(rms_error_m[0], ours.auvs[0].rms_error_m, 2),
                        pair(rms_error_m[1], ours.auvs[1].rms_error_m, 2),
                        pair(max_error_m[0], ours.auvs[0].max_error_m, 2),
                        pair(max_error_m[1], ours.auvs[1].max_error_m, 2),
                    );
                }
            }
        }
    }
    let _ = writeln!(
        md,
        "\n{} rows planned in {:.2} s of planning ({:.2} s wall). Figures: {}",
        output.rows.len(),
        output.plan_time_s,
        output.wall_time_s,
        output
            .figures
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    md
}

/// One configuration of `experiment beyond`: a paper scenario and the planner's options.
#[derive(Clone, Copy, Debug)]
struct BeyondConfig {
    /// "1auv" or "2auv".
    scenario: &'static str,
    beacon_speed_mps: f64,
    strategy: &'static str,
    actions: u32,
    model: ErrorModel,
    objective: Objective,
    cost_to_go_steps: usize,
    cost_to_go_policy: RolloutPolicy,
}

const fn cfg(
    scenario: &'static str,
    beacon_speed_mps: f64,
    strategy: &'static str,
    actions: u32,
    model: ErrorModel,
    objective: Objective,
    cost_to_go_steps: usize,
) -> BeyondConfig {
    BeyondConfig {
        scenario,
        beacon_speed_mps,
        strategy,
        actions,
        model,
        objective,
        cost_to_go_steps,
        cost_to_go_policy: RolloutPolicy::Straight,
    }
}

/// `c` with the greedy rollout for its cost-to-go.
const fn greedy(c: BeyondConfig) -> BeyondConfig {
    BeyondConfig {
        cost_to_go_policy: RolloutPolicy::Greedy,
        ..c
    }
}

use navcore::options::{ErrorModel as M, Objective as O, RolloutPolicy};

/// The paper's rows (ellipse, sum, K = 0) and beside each the new configurations, on both paper
/// scenarios.
const BEYOND: [BeyondConfig; 26] = [
    cfg("1auv", 1.5, "la4", 3, M::Ellipse, O::Sum, 0),
    cfg("1auv", 1.5, "la8", 3, M::Ellipse, O::Sum, 0),
    cfg("1auv", 1.5, "la4", 3, M::Covariance, O::Sum, 0),
    cfg("1auv", 1.5, "la4", 3, M::Ellipse, O::Sum, 16),
    cfg("1auv", 1.5, "la4", 3, M::Covariance, O::Sum, 16),
    cfg("1auv", 1.5, "la8", 3, M::Ellipse, O::Sum, 16),
    cfg("1auv", 1.5, "la8", 3, M::Covariance, O::Sum, 16),
    greedy(cfg("1auv", 1.5, "la4", 3, M::Covariance, O::Sum, 16)),
    greedy(cfg("1auv", 1.5, "la6", 3, M::Covariance, O::Sum, 16)),
    cfg("2auv", 1.5, "la4", 3, M::Ellipse, O::Sum, 0),
    cfg("2auv", 1.5, "la5", 5, M::Ellipse, O::Sum, 0),
    cfg("2auv", 1.5, "la5", 5, M::Covariance, O::Sum, 0),
    cfg("2auv", 1.5, "la4", 3, M::Ellipse, O::Sum, 16),
    cfg("2auv", 1.5, "la4", 3, M::Covariance, O::Sum, 16),
    cfg("2auv", 1.5, "la4", 3, M::Covariance, O::Max, 16),
    cfg("2auv", 1.5, "la5", 3, M::Covariance, O::Sum, 16),
    cfg("2auv", 1.5, "la4", 5, M::Covariance, O::Sum, 16),
    greedy(cfg("2auv", 1.5, "la3", 3, M::Covariance, O::Sum, 16)),
    greedy(cfg("2auv", 1.5, "la3", 5, M::Covariance, O::Sum, 16)),
    cfg("2auv", 2.0, "la5", 3, M::Ellipse, O::Sum, 0),
    cfg("2auv", 2.0, "la5", 3, M::Ellipse, O::Sum, 16),
    cfg("2auv", 2.0, "la5", 3, M::Covariance, O::Sum, 16),
    cfg("2auv", 2.0, "la5", 3, M::Covariance, O::Max, 16),
    cfg("2auv", 2.0, "la4", 3, M::Covariance, O::Sum, 16),
    greedy(cfg("2auv", 2.0, "la3", 3, M::Covariance, O::Sum, 16)),
    greedy(cfg("2auv", 2.0, "la3", 5, M::Covariance, O::Sum, 16)),
];

/// One configuration's result.
#[derive(Debug, Serialize)]
struct BeyondResult {
    scenario: &'static str,
    beacon_speed_mps: f64,
    strategy: &'static str,
    actions: u32,
    model: ErrorModel,
    objective: Objective,
    cost_to_go_steps: usize,
    cost_to_go_policy: RolloutPolicy,
    /// Each AUV's RMS of sqrt(trace P) along the path, P the covariance model's (the same evaluation
    /// for every configuration).
    trace_rms_m: Vec<f64>,
    /// Each AUV's maximum of sqrt(trace P) along the path.
    trace_max_m: Vec<f64>,
    /// Beacon-to-AUV distances over the mission (m).
    distance_m: [f64; 3],
    /// Steps that took the least-violation fallback.
    fallback_steps: usize,
    /// The whole mission's planning time (s).
    plan_time_s: f64,
    /// The slowest single decision (s): the online planner's worst step.
    worst_decision_s: f64,
    /// Each AUV's RMS true error in an in-process `navstack run` of the mission online with these
    /// options (the scenario's own channel, seed 1), when asked for.
    true_rms_m: Option<Vec<f64>>,
}

#[derive(Debug, Serialize)]
struct BeyondOutput {
    rows: Vec<BeyondResult>,
    wall_time_s: f64,
}

fn beyond_mission(c: &BeyondConfig) -> Result<Mission, missions::BadInput> {
    let (text, origin) = match c.scenario {
        "1auv" => (PAPER_1AUV, "config/paper-1auv.toml"),
        _ => (PAPER_2AUV, "config/paper-2auv.toml"),
    };
    let mut mission = missions::parse_builtin(text, origin)?;
    let strategy = c
        .strategy
        .parse()
        .map_err(|e| missions::BadInput(format!("{e}")))?;
    missions::apply(
        &mut mission,
        &PlannerOverrides {
            strategy: Some(strategy),
            actions: Some(c.actions),
            beacon_speed: Some(c.beacon_speed_mps),
        },
    );
    mission.planning.model = c.model;
    mission.planning.objective = c.objective;
    mission.planning.cost_to_go_steps = c.cost_to_go_steps;
    mission.planning.cost_to_go_policy = c.cost_to_go_policy;
    Ok(mission)
}

fn beyond_row(c: &BeyondConfig, runs: bool) -> anyhow::Result<BeyondResult> {
    let mission = beyond_mission(c)?;
    let scenario = mission.scenario();
    let mut worst = 0.0f64;
    let started = std::time::Instant::now();
    let plan = plan_mission_observed(
        &scenario,
        mission.planner.strategy,
        mission.beacon_start(),
        &mission.initial_ellipses(),
        SearchMethod::BranchAndBound,
        |_, decide| {
            let t0 = std::time::Instant::now();
            decide();
            worst = worst.max(t0.elapsed().as_secs_f64());
        },
    );
    let plan_time_s = started.elapsed().as_secs_f64();
    let mut covariance = mission.clone();
    covariance.planning = PlanningOptions {
        model: ErrorModel::Covariance,
        ..PlanningOptions::default()
    };
    let scored = plan.rescored(&covariance.scenario());
    let stats: Vec<_> = (0..mission.auvs.len())
        .map(|j| scored.error_stats(j))
        .collect();
    let d = plan.distance_stats();
    let true_rms_m = if runs {
        let mut online = mission.clone();
        online.planner.mode = navcore::mission::Mode::Online;
        let (_, obs) = navstack::in_process::run(&online)?;
        Some(
            obs.auvs
                .iter()
                .map(|samples| {
                    navcore::metrics::ErrorStats::from_errors(
                        samples
                            .iter()
                            .map(navstack::evaluator::AuvSample::true_error_m),
                    )
                    .rms_m
                })
                .collect(),
        )
    } else {
        None
    };
    Ok(BeyondResult {
        scenario: c.scenario,
        beacon_speed_mps: c.beacon_speed_mps,
        strategy: c.strategy,
        actions: c.actions,
        model: c.model,
        objective: c.objective,
        cost_to_go_steps: c.cost_to_go_steps,
        cost_to_go_policy: c.cost_to_go_policy,
        trace_rms_m: stats.iter().map(|s| s.rms_m).collect(),
        trace_max_m: stats.iter().map(|s| s.max_m).collect(),
        distance_m: [d.min_m, d.mean_m, d.max_m],
        fallback_steps: plan.decisions.iter().filter(|d| !d.feasible).count(),
        plan_time_s,
        worst_decision_s: worst,
        true_rms_m,
    })
}

/// `navstack experiment beyond`: every configuration of [`BEYOND`], planned one after the other (so
/// that the times are each one's own), scored by sqrt(trace P) of the covariance model along its path,
/// and (with `--runs`) run in-process online for the true error.
pub fn run_beyond(args: &BeyondArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let mut rows = Vec::with_capacity(BEYOND.len());
    for (k, c) in BEYOND.iter().enumerate() {
        if !args.json {
            eprintln!(
                "[{}/{}] {} s_B = {} {} A={} {} {} K={} {}",
                k + 1,
                BEYOND.len(),
                c.scenario,
                c.beacon_speed_mps,
                c.strategy,
                c.actions,
                c.model,
                c.objective,
                c.cost_to_go_steps,
                c.cost_to_go_policy
            );
        }
        rows.push(beyond_row(c, args.runs)?);
    }
    let output = BeyondOutput {
        rows,
        wall_time_s: started.elapsed().as_secs_f64(),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&output)?);
    } else {
        print!("{}", beyond_markdown(&output));
    }
    Ok(())
}

fn beyond_markdown(output: &BeyondOutput) -> String {
    use std::fmt::Write;
    let mut md = String::new();
    md.push_str(
        "| AUVs | s_B (m/s) | Strategy | A | Model | Objective | K | sqrt(tr P) RMS (m) | sqrt(tr P) max (m) | True RMS (m) | Min / mean dist (m) | Fallbacks | Plan (s) | Worst step (ms) |\n",
    );
    md.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    let list = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.2}"))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    for r in &output.rows {
        let paper = r.model == ErrorModel::Ellipse
            && r.objective == Objective::Sum
            && r.cost_to_go_steps == 0;
        let _ = writeln!(
            md,
            "| {} | {} | {}{} | {} | {} | {} | {} | {} | {} | {} | {:.0} / {:.0} | {} | {:.2} | {:.1} |",
            &r.scenario[..1],
            r.beacon_speed_mps,
            r.strategy,
            if paper { " (paper)" } else { "" },
            r.actions,
            r.model,
            r.objective,
            match (r.cost_to_go_steps, r.cost_to_go_policy) {
                (k, RolloutPolicy::Greedy) if k > 0 => format!("{k} greedy"),
                (k, _) => k.to_string(),
            },
            list(&r.trace_rms_m),
            list(&r.trace_max_m),
            r.true_rms_m.as_deref().map_or("-".into(), list),
            r.distance_m[0],
            r.distance_m[1],
            r.fallback_steps,
            r.plan_time_s,
            r.worst_decision_s * 1e3,
        );
    }
    let _ = writeln!(
        md,
        "\n{} configurations in {:.1} s.",
        output.rows.len(),
        output.wall_time_s
    );
    md
}
