//! A whole mission planned offline with the error model alone: the beacon's path and every AUV's
//! predicted error at every step.

use crate::beacon::BeaconState;
use crate::ellipse::ErrorEllipse;
use crate::metrics::{DistanceStats, ErrorStats};
use crate::planner::{decide_exhaustive, Decision, Planner, Strategy};
use crate::scenario::Scenario;

/// Which search makes the decisions; both choose the same ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SearchMethod {
    /// [`Planner`]: exact branch and bound.
    BranchAndBound,
    /// [`decide_exhaustive`]: every path, the reference.
    Exhaustive,
}

/// The outcome of planning a mission: states at steps 0..=T and the T decisions between them.
#[derive(Clone, Debug)]
pub struct PlannedMission {
    n_auvs: usize,
    /// The beacon at each step t = 0..=T.
    pub beacon: Vec<BeaconState>,
    /// AUV j's ellipse at step t is `ellipses[t * N + j]`.
    pub ellipses: Vec<ErrorEllipse>,
    /// The beacon-to-AUV range of AUV j at step t is `ranges_m[t * N + j]`.
    pub ranges_m: Vec<f64>,
    /// The decision taken at each step t = 0..T.
    pub decisions: Vec<Decision>,
    /// Nodes the search expanded over the mission.
    pub nodes_expanded: u64,
}

impl PlannedMission {
    /// N, the number of AUVs.
    pub fn n_auvs(&self) -> usize {
        self.n_auvs
    }

    /// T, the number of steps.
    pub fn steps(&self) -> usize {
        self.decisions.len()
    }

    /// The AUVs' ellipses at step `t`.
    pub fn ellipses_at(&self, t: usize) -> &[ErrorEllipse] {
        &self.ellipses[t * self.n_auvs..(t + 1) * self.n_auvs]
    }

    /// RMS and maximum of AUV `j`'s error sqrt(ε² + ε̄²) over steps 1..=T.
    pub fn error_stats(&self, j: usize) -> ErrorStats {
        ErrorStats::from_errors((1..=self.steps()).map(|t| self.ellipses_at(t)[j].error_m()))
    }

    /// Beacon-to-AUV distances over all AUVs and steps 1..=T.
    pub fn distance_stats(&self) -> DistanceStats {
        DistanceStats::from_distances(self.ranges_m[self.n_auvs..].iter().copied())
    }

    /// Σ over steps 1..=T and AUVs of ε² + ε̄², the paper's objective (eq. 11) (m²).
    pub fn total_cost_m2(&self) -> f64 {
        self.ellipses[self.n_auvs..]
            .iter()
            .map(ErrorEllipse::cost_m2)
            .sum()
    }
}

impl PlannedMission {
    /// The same path with every AUV's model recomputed along it by `scenario`'s error model (from the
    /// same initial models): e.g. a plan made with the paper's ellipse scored by the covariance model,
    /// so that plans made with different options are compared on the same errors (sqrt(trace P)).
    /// Ranges and decisions are the path's own.
    pub fn rescored(&self, scenario: &Scenario) -> PlannedMission {
        let n = self.n_auvs;
        assert_eq!(scenario.n_auvs(), n, "the same AUVs");
        let mut out = self.clone();
        for t in 0..self.steps() {
            let at = self.beacon[t + 1].position_m;
            let auvs = scenario.auv_positions_at(t + 1);
            for (j, auv) in auvs.iter().enumerate() {
                let old = out.ellipses[t * n + j];
                out.ellipses[(t + 1) * n + j] = scenario.after_ping(t + 1, j, &old, auv - at);
            }
        }
        out
    }
}

/// Plans the whole of `scenario` from the beacon's `start` and the AUVs' `initial` ellipses, assuming
/// every AUV receives every ping (the paper's model).
pub fn plan_mission(
    scenario: &Scenario,
    strategy: Strategy,
    start: BeaconState,
    initial: &[ErrorEllipse],
    method: SearchMethod,
) -> PlannedMission {
    plan_mission_observed(scenario, strategy, start, initial, method, |_, decide| {
        decide()
    })
}

/// [`plan_mission`], with every decision made inside `around(t, decide)`: the caller must call
/// `decide()` once (e.g. between two readings of its clock, to time each decision; this crate reads
/// none).
pub fn plan_mission_observed(
    scenario: &Scenario,
    strategy: Strategy,
    start: BeaconState,
    initial: &[ErrorEllipse],
    method: SearchMethod,
    mut around: impl FnMut(usize, &mut dyn FnMut()),
) -> PlannedMission {
    let n = scenario.n_auvs();
    assert_eq!(initial.len(), n, "one initial ellipse per AUV");
    let steps = scenario.steps();
    let mut planner = Planner::new(scenario, strategy);
    let mut beacon = start;
    let mut plan = PlannedMission {
        n_auvs: n,
        beacon: Vec::with_capacity(steps + 1),
        ellipses: Vec::with_capacity((steps + 1) * n),
        ranges_m: Vec::with_capacity((steps + 1) * n),
        decisions: Vec::with_capacity(steps),
        nodes_expanded: 0,
    };
    plan.beacon.push(beacon);
    plan.ellipses.extend_from_slice(initial);
    plan.ranges_m.extend(
        scenario
            .auv_positions_at(0)
            .iter()
            .map(|auv| (auv - beacon.position_m).norm()),
    );
    let mut ellipses = initial.to_vec();
    let mut next_ellipses = initial.to_vec();
    let mut range_sq_m2 = vec![0.0; n];
    for t in 0..steps {
        let mut decided = None;
        around(t, &mut || {
            decided = Some(match method {
                SearchMethod::BranchAndBound => planner.decide(scenario, t, &beacon, &ellipses),
                SearchMethod::Exhaustive => {
                    decide_exhaustive(scenario, strategy, t, &beacon, &ellipses)
                }
            })
        });
        let decision = decided.expect("`around` calls `decide`");
        let turn = scenario.turns().turns()[decision.turn_index];
        let (next, _, _) = scenario.transition(
            t,
            &beacon,
            &turn,
            &ellipses,
            &mut next_ellipses,
            &mut range_sq_m2,
        );
        std::mem::swap(&mut ellipses, &mut next_ellipses);
        beacon = next.renormalised();
        plan.beacon.push(beacon);
        plan.ellipses.extend_from_slice(&ellipses);
        plan.ranges_m.extend(range_sq_m2.iter().map(|r| r.sqrt()));
        plan.decisions.push(decision);
    }
    plan.nodes_expanded = planner.nodes_expanded();
    plan
}
