//! `navstack plan`: the whole mission planned offline with the error model alone.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use navcore::mission::Mission;
use navcore::plan::{plan_mission, PlannedMission, SearchMethod};

use crate::cli::PlanArgs;
use crate::missions;
use crate::summary::PlanSummary;

pub fn run(args: &PlanArgs) -> anyhow::Result<()> {
    let mut mission = missions::load(args.mission.as_deref())?;
    missions::apply(&mut mission, &args.overrides);
    if let Some(model) = args.model {
        mission.planning.model = model;
    }
    if let Some(objective) = args.objective {
        mission.planning.objective = objective;
    }
    if let Some(k) = args.cost_to_go_steps {
        mission.planning.cost_to_go_steps = k as usize;
    }
    if let Some(policy) = args.cost_to_go_policy {
        mission.planning.cost_to_go_policy = policy;
    }
    let method = if args.exhaustive {
        SearchMethod::Exhaustive
    } else {
        SearchMethod::BranchAndBound
    };
    let (plan, plan_time_s) = plan(&mission, method);
    let summary = PlanSummary::new(&mission, &plan, plan_time_s);
    if let Some(out) = &args.out {
        write_csv(&mission, &plan, out)
            .with_context(|| format!("writing the plan to `{}`", out.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_table(&mission, &summary);
    }
    Ok(())
}

/// Plans `mission` and measures how long the planning took (s).
pub fn plan(mission: &Mission, method: SearchMethod) -> (PlannedMission, f64) {
    let scenario = mission.scenario();
    let start = Instant::now();
    let plan = plan_mission(
        &scenario,
        mission.planner.strategy,
        mission.beacon_start(),
        &mission.initial_ellipses(),
        method,
    );
    (plan, start.elapsed().as_secs_f64())
}

fn print_table(mission: &Mission, s: &PlanSummary) {
    println!(
        "mission {}: {}, A = {}, s_B = {} m/s, {} steps of {} s",
        s.mission, s.strategy, s.actions, s.beacon_speed_mps, s.steps, mission.model.tau_s
    );
    let o = &mission.planning;
    if *o != navcore::options::PlanningOptions::default() {
        println!(
            "model {}, objective {}, cost-to-go {} steps {}, {} geofences{}",
            o.model,
            o.objective,
            o.cost_to_go_steps,
            o.cost_to_go_policy,
            o.geofences.len(),
            if o.weights.is_empty() {
                String::new()
            } else {
                format!(", weights {:?}", o.weights)
            }
        );
    }
    println!(
        "{:<12} {:>14} {:>14}",
        "AUV", "RMS error (m)", "max error (m)"
    );
    for auv in &s.auvs {
        println!(
            "{:<12} {:>14.2} {:>14.2}",
            auv.id, auv.rms_error_m, auv.max_error_m
        );
    }
    println!(
        "beacon-to-AUV distance: min {:.1} m, mean {:.1} m, max {:.1} m",
        s.distance_m.min, s.distance_m.mean, s.distance_m.max
    );
    println!(
        "total cost {:.1} m², planned in {:.1} ms ({} nodes), {} fallback steps",
        s.total_cost_m2,
        s.plan_time_s * 1e3,
        s.nodes_expanded,
        s.fallback_steps
    );
}

/// The beacon's path per step, then every AUV's ellipse (DESIGN.md 5.2). Per-AUV columns are prefixed
/// with the AUV's id (`auv1_eps_m`), so that files with several AUVs stay unambiguous.
fn write_csv(mission: &Mission, plan: &PlannedMission, path: &Path) -> anyhow::Result<()> {
    let mut out = BufWriter::new(File::create(path)?);
    write!(out, "step,t_s,x_m,y_m,heading_rad")?;
    for auv in &mission.auvs {
        write!(out, ",{0}_eps_m,{0}_epsbar_m,{0}_theta_rad", auv.id)?;
    }
    writeln!(out)?;
    for (t, beacon) in plan.beacon.iter().enumerate() {
        write!(
            out,
            "{t},{},{},{},{}",
            t as f64 * mission.model.tau_s,
            beacon.position_m.x,
            beacon.position_m.y,
            beacon.heading_rad
        )?;
        for e in plan.ellipses_at(t) {
            write!(out, ",{},{},{}", e.eps_m(), e.epsbar_m(), e.theta_rad())?;
        }
        writeln!(out)?;
    }
    out.flush()?;
    Ok(())
}
