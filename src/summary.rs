//! The `plan --json` summary (DESIGN.md 5.2), shared by `plan` and `experiment paper`.

use navcore::mission::Mission;
use navcore::plan::PlannedMission;
use serde::Serialize;

/// One AUV's predicted errors.
#[derive(Clone, Debug, Serialize)]
pub struct AuvSummary {
    pub id: String,
    pub rms_error_m: f64,
    pub max_error_m: f64,
}

/// Beacon-to-AUV distances over all AUVs and steps 1..=T.
#[derive(Clone, Debug, Serialize)]
pub struct DistanceSummary {
    pub min: f64,
    pub mean: f64,
    pub max: f64,
}

/// The contract of `plan --json`; fields after `plan_time_s` are additions.
#[derive(Clone, Debug, Serialize)]
pub struct PlanSummary {
    pub strategy: String,
    pub actions: usize,
    pub beacon_speed_mps: f64,
    pub steps: usize,
    pub auvs: Vec<AuvSummary>,
    pub distance_m: DistanceSummary,
    pub total_cost_m2: f64,
    pub plan_time_s: f64,
    /// The mission's name.
    pub mission: String,
    /// Steps at which no turn satisfied the range constraint and the least violation was taken.
    pub fallback_steps: usize,
    /// Search nodes expanded.
    pub nodes_expanded: u64,
}

impl PlanSummary {
    pub fn new(mission: &Mission, plan: &PlannedMission, plan_time_s: f64) -> Self {
        let d = plan.distance_stats();
        Self {
            strategy: mission.planner.strategy.to_string(),
            actions: mission.planner.actions,
            beacon_speed_mps: mission.beacon.speed_mps,
            steps: plan.steps(),
            auvs: mission
                .auvs
                .iter()
                .enumerate()
                .map(|(j, auv)| {
                    let e = plan.error_stats(j);
                    AuvSummary {
                        id: auv.id.clone(),
                        rms_error_m: e.rms_m,
                        max_error_m: e.max_m,
                    }
                })
                .collect(),
            distance_m: DistanceSummary {
                min: d.min_m,
                mean: d.mean_m,
                max: d.max_m,
            },
            total_cost_m2: plan.total_cost_m2(),
            plan_time_s,
            mission: mission.name.clone(),
            fallback_steps: plan.decisions.iter().filter(|d| !d.feasible).count(),
            nodes_expanded: plan.nodes_expanded,
        }
    }
}
