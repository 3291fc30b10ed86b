//! The planning options beyond the paper (DESIGN 5.10: the covariance model, the max objective and
//! weights, the cost-to-go, geofences) against brute force: an independent enumeration of every path
//! of the tree, with its own covariance update (nalgebra's 2×2 Kalman update), objective, straight
//! rollout and decision sets; and the branch and bound against [`decide_exhaustive`], decision for
//! decision, as for the paper's objective.

use std::f64::consts::PI;

use navcore::beacon::{BeaconState, Turn};
use navcore::ellipse::ErrorEllipse;
use navcore::options::{
    ErrorModel, Geofence, GeofenceKind, Objective, PlanningOptions, RolloutPolicy,
    CONSTRAINT_COST_M2_PER_M, GREEDY_TIE_RELATIVE,
};
use navcore::plan::{plan_mission, SearchMethod};
use navcore::planner::{decide_exhaustive, Planner, Strategy};
use navcore::scenario::{Scenario, ScenarioParams};
use navcore::survey::SurveyPath;
use navcore::{Matrix2, Vec2};
use proptest::prelude::*;
use proptest::strategy::Strategy as _;

mod common;

use common::*;

impl Case {
    fn scenario_with(&self, options: PlanningOptions) -> Scenario {
        Scenario::new(self.params, &self.paths).with_options(options)
    }
}

/// Options: either model, either objective, weights or none, a cost-to-go of 0–6 steps, and up to
/// two geofences around or beside the AUVs' area.
fn options(n: usize) -> impl proptest::strategy::Strategy<Value = PlanningOptions> {
    let fence = (
        prop::bool::ANY,
        point(400.0),
        20.0f64..900.0,
        20.0f64..900.0,
    )
        .prop_map(|(keep_in, c, w, h)| Geofence {
            kind: if keep_in {
                GeofenceKind::KeepIn
            } else {
                GeofenceKind::KeepOut
            },
            polygon_m: vec![
                c + Vec2::new(-w, -h),
                c + Vec2::new(w, -h),
                c + Vec2::new(0.3 * w, 0.0),
                c + Vec2::new(w, h),
                c + Vec2::new(-w, h),
            ],
        });
    (
        prop::bool::ANY,
        prop::bool::ANY,
        prop_oneof![
            Just(None),
            prop::collection::vec(0.0f64..3.0, n).prop_map(Some)
        ],
        prop_oneof![Just(0usize), 1usize..=6],
        prop::collection::vec(fence, 0..=2),
        prop::bool::ANY,
    )
        .prop_map(
            move |(cov, max, weights, k, geofences, greedy)| PlanningOptions {
                model: if cov {
                    ErrorModel::Covariance
                } else {
                    ErrorModel::Ellipse
                },
                objective: if max { Objective::Max } else { Objective::Sum },
                cost_to_go_steps: k,
                cost_to_go_policy: if greedy {
                    RolloutPolicy::Greedy
                } else {
                    RolloutPolicy::Straight
                },
                weights: weights.unwrap_or_default(),
                geofences,
            },
        )
}

/// The brute force's own model of one AUV: the ellipse's (the paper's eqs. 2–4, tested elsewhere) or
/// a 2×2 covariance updated by nalgebra's Kalman update.
#[derive(Clone, Copy, Debug)]
enum State {
    Ellipse(ErrorEllipse),
    Covariance(Matrix2<f64>),
}

impl State {
    fn of(e: &ErrorEllipse, model: ErrorModel) -> Self {
        match model {
            ErrorModel::Ellipse => State::Ellipse(*e),
            ErrorModel::Covariance => {
                let a = e.axis / e.axis.norm();
                let b = Vec2::new(-a.y, a.x);
                State::Covariance(
                    a * a.transpose() * e.eps_sq_m2 + b * b.transpose() * e.epsbar_sq_m2,
                )
            }
        }
    }

    fn after(&self, ranged: bool, v: Vec2, sigma_sq: f64, q: f64) -> Self {
        match self {
            State::Ellipse(e) if ranged => State::Ellipse(e.after_range(v, sigma_sq, q)),
            State::Ellipse(e) => State::Ellipse(e.after_no_range(q)),
            State::Covariance(p) => {
                let p = p + Matrix2::identity() * q;
                if !ranged || v.norm() == 0.0 {
                    return State::Covariance(p);
                }
                let h = (v / v.norm()).transpose();
                let s = (h * p * h.transpose())[(0, 0)] + sigma_sq;
                let k = p * h.transpose() / s;
                State::Covariance((Matrix2::identity() - k * h) * p)
            }
        }
    }

    fn cost(&self) -> f64 {
        match self {
            State::Ellipse(e) => e.eps_sq_m2 + e.epsbar_sq_m2,
            State::Covariance(p) => p.trace(),
        }
    }
}

/// The brute force's view of a scenario and its options.
struct Brute<'a> {
    s: &'a Scenario,
    o: &'a PlanningOptions,
}

impl Brute<'_> {
    fn violation(&self, t: usize, at: Vec2) -> f64 {
        let p = self.s.params();
        let mut v = 0.0;
        for auv in self.s.auv_positions_at(t) {
            let r = (auv - at).norm();
            v += (p.min_range_m - r).max(0.0) + (r - p.max_range_m).max(0.0);
        }
        for g in &self.o.geofences {
            v += fence_violation(g, at);
        }
        v
    }

    fn objective(&self, states: &[State]) -> f64 {
        let w = |j: usize| self.o.weights.get(j).copied().unwrap_or(1.0);
        let costs = states.iter().enumerate().map(|(j, st)| w(j) * st.cost());
        match self.o.objective {
            Objective::Sum => costs.sum(),
            Objective::Max => costs.fold(0.0, f64::max),
        }
    }

    fn step(&self, t: usize, at: Vec2, states: &[State]) -> Vec<State> {
        let auvs = self.s.auv_positions_at(t + 1);
        states
            .iter()
            .enumerate()
            .map(|(j, st)| {
                st.after(
                    self.s.ranges_at(t + 1, j),
                    auvs[j] - at,
                    self.s.sigma_sq_m2(),
                    self.s.alpha_tau_m2(),
                )
            })
            .collect()
    }

    fn rollout(&self, t: usize, beacon: &BeaconState, states: &[State]) -> f64 {
        let k = self.o.cost_to_go_steps.min(self.s.steps() - t);
        let step_m = self.s.params().tau_s * self.s.params().beacon_speed_mps;
        let mut states = states.to_vec();
        let mut beacon = *beacon;
        let mut total = 0.0;
        for i in 1..=k {
            // Straight on, or each turn tried and the cheapest step taken (the first on a tie, costs
            // within GREEDY_TIE_RELATIVE of the cheapest so far counting as ties).
            let turns: Vec<_> = match self.o.cost_to_go_policy {
                RolloutPolicy::Straight => vec![beacon.after(&STRAIGHT_ON, step_m)],
                RolloutPolicy::Greedy => self
                    .s
                    .turns()
                    .turns()
                    .iter()
                    .map(|turn| beacon.after(turn, step_m))
                    .collect(),
            };
            let (cost, next, next_states) = turns
                .into_iter()
                .map(|next| {
                    let at = next.position_m;
                    let after = self.step(t + i - 1, at, &states);
                    let cost = self.objective(&after)
                        + CONSTRAINT_COST_M2_PER_M * self.violation(t + i, at);
                    (cost, next, after)
                })
                .fold(
                    None,
                    |best: Option<(f64, BeaconState, Vec<State>)>, c| match best {
                        Some(b) if c.0 >= b.0 - GREEDY_TIE_RELATIVE * b.0.abs() => Some(b),
                        _ => Some(c),
                    },
                )
                .expect("at least one turn");
            total += cost;
            beacon = next;
            states = next_states;
        }
        total
    }

    /// The children of a node: (turn index, beacon, states, cost), restricted to the decision set.
    fn children(
        &self,
        t: usize,
        beacon: &BeaconState,
        states: &[State],
    ) -> Vec<(usize, BeaconState, Vec<State>, f64)> {
        let step_m = self.s.params().tau_s * self.s.params().beacon_speed_mps;
        let penalty = if self.o.cost_to_go_steps > 0 {
            CONSTRAINT_COST_M2_PER_M
        } else {
            0.0
        };
        let all: Vec<_> = self
            .s
            .turns()
            .turns()
            .iter()
            .enumerate()
            .map(|(i, turn)| {
                let next = beacon.after(turn, step_m);
                let states = self.step(t, next.position_m, states);
                let v = self.violation(t + 1, next.position_m);
                (
                    i,
                    next,
                    states.clone(),
                    self.objective(&states) + penalty * v,
                    v,
                )
            })
            .collect();
        let feasible: Vec<_> = all.iter().filter(|c| c.4 == 0.0).cloned().collect();
        let chosen = if feasible.is_empty() {
            let least = all.iter().map(|c| c.4).fold(f64::INFINITY, f64::min);
            vec![all
                .iter()
                .find(|c| c.4 <= least * (1.0 + 1e-9))
                .unwrap()
                .clone()]
        } else {
            feasible
        };
        chosen
            .into_iter()
            .map(|(i, b, s, c, _)| (i, b, s, c))
            .collect()
    }

    fn value(&self, t: usize, remaining: usize, beacon: &BeaconState, states: &[State]) -> f64 {
        if remaining == 0 {
            return self.rollout(t, beacon, states);
        }
        self.children(t, beacon, states)
            .into_iter()
            .map(|(_, b, s, c)| c + self.value(t + 1, remaining - 1, &b, &s))
            .fold(f64::INFINITY, f64::min)
    }

    /// Each root decision's value.
    fn root_values(
        &self,
        strategy: Strategy,
        t: usize,
        beacon: &BeaconState,
        ellipses: &[ErrorEllipse],
    ) -> Vec<(usize, f64)> {
        let depth = strategy.depth().min(self.s.steps() - t);
        let states: Vec<State> = ellipses
            .iter()
            .map(|e| State::of(e, self.o.model))
            .collect();
        self.children(t, beacon, &states)
            .into_iter()
            .map(|(i, b, s, c)| (i, c + self.value(t + 1, depth - 1, &b, &s)))
            .collect()
    }
}

/// No turn: the straight rollout's step. (navcore's straight rollout runs `i` steps of the leaf's heading
/// from the leaf's position instead: the same up to rounding.)
const STRAIGHT_ON: Turn = Turn {
    angle_rad: 0.0,
    rotation: Vec2::new(1.0, 0.0),
};

/// The brute force's own geofence: inside by the winding number, the distance to every edge.
fn fence_violation(g: &Geofence, p: Vec2) -> f64 {
    let v = &g.polygon_m;
    let mut winding = 0i32;
    let mut dist = f64::INFINITY;
    for i in 0..v.len() {
        let (a, b) = (v[i], v[(i + 1) % v.len()]);
        let cross = (b - a).perp(&(p - a));
        if a.y <= p.y && b.y > p.y && cross > 0.0 {
            winding += 1;
        } else if a.y > p.y && b.y <= p.y && cross < 0.0 {
            winding -= 1;
        }
        let ab = b - a;
        let s = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
        dist = dist.min((p - (a + ab * s)).norm());
    }
    let inside = winding != 0;
    match (g.kind, inside) {
        (GeofenceKind::KeepIn, false) | (GeofenceKind::KeepOut, true) => dist,
        _ => 0.0,
    }
}

proptest! {
    #![proptest_config(test_support::proptest_config(768))]

    /// One decision with any options: the brute force's least root value is the planner's value, its
    /// chosen turn is one of the brute force's best, and the branch and bound chooses exactly what the
    /// exhaustive search chooses (on 1, 2 and 4 threads).
    #[test]
    fn options_agree_with_brute_force(
        c in case(1usize..=8, actions_and_look_ahead(2401)),
        o in (1usize..=3).prop_flat_map(options),
        turns in prop_oneof![3 => Just(1usize), 1 => 2usize..=3],
        t_frac in 0.0f64..1.0,
    ) {
        let mut o = o;
        let n = c.paths.len();
        o.weights.truncate(n);
        if o.weights.len() != n {
            o.weights.clear();
        }
        if !o.weights.is_empty() && o.weights.iter().all(|&w| w == 0.0) {
            o.weights[0] = 1.0;
        }
        let s = c.scenario_with(o.clone()).with_range_turns(turns);
        let t = ((t_frac * s.steps() as f64) as usize).min(s.steps() - 1);
        let brute = Brute { s: &s, o: &o }.root_values(c.strategy(), t, &c.beacon, &c.ellipses);
        let best = brute.iter().map(|v| v.1).fold(f64::INFINITY, f64::min);
        let exhaustive = decide_exhaustive(&s, c.strategy(), t, &c.beacon, &c.ellipses);
        let tol = 1e-7 * best.abs().max(1.0);
        prop_assert!((exhaustive.value_m2 - best).abs() <= tol, "exhaustive {} vs brute force {} ({:?})", exhaustive.value_m2, best, brute);
        let chosen = brute.iter().find(|v| v.0 == exhaustive.turn_index).expect("a turn of the decision set");
        prop_assert!((chosen.1 - best).abs() <= tol, "chose {:?}, brute force's best {}", chosen, best);
        for threads in [1, 2, 4] {
            let bnb = Planner::with_threads(&s, c.strategy(), threads).decide(&s, t, &c.beacon, &c.ellipses);
            assert_same(&bnb, &exhaustive, &format!("{} A={} {:?} at t={t}, {threads} threads", c.strategy(), c.params.actions, o))?;
        }
    }
}

proptest! {
    #![proptest_config(test_support::proptest_config(64))]

    /// Whole missions with any options: the branch and bound and the exhaustive search plan the same.
    #[test]
    fn planned_missions_with_options_agree(
        c in case(15usize..=40, actions_and_look_ahead(625)),
        o in (1usize..=3).prop_flat_map(options),
    ) {
        let mut o = o;
        let n = c.paths.len();
        if o.weights.len() != n || o.weights.iter().all(|&w| w == 0.0) {
            o.weights.clear();
        }
        let s = c.scenario_with(o);
        let bnb = plan_mission(&s, c.strategy(), c.beacon, &c.ellipses, SearchMethod::BranchAndBound);
        let exhaustive = plan_mission(&s, c.strategy(), c.beacon, &c.ellipses, SearchMethod::Exhaustive);
        for (t, (b, e)) in bnb.decisions.iter().zip(&exhaustive.decisions).enumerate() {
            assert_same(b, e, &format!("{} A={} step {t}", c.strategy(), c.params.actions))?;
        }
        prop_assert_eq!(&bnb.ellipses, &exhaustive.ellipses);
    }

    /// The covariance model's update is the Kalman update of a 2×2 covariance: the trace, and the
    /// covariance rebuilt from the ellipse, match nalgebra's to 1e-9 relative, over many pings.
    #[test]
    fn the_covariance_update_is_the_kalman_update(
        e in ellipse(),
        pings in prop::collection::vec((point(800.0), prop::bool::ANY), 1..=40),
        sigma in 0.1f64..5.0,
        q in 0.0f64..3.0,
    ) {
        let mut ours = e;
        let mut theirs = State::of(&e, ErrorModel::Covariance);
        for (v, ranged) in pings {
            ours = if ranged { ours.after_range_covariance(v, sigma * sigma, q) } else { ours.after_no_range(q) };
            theirs = theirs.after(ranged, v, sigma * sigma, q);
            let State::Covariance(p) = theirs else { unreachable!() };
            let (xx, xy, yy) = ours.covariance();
            let scale = p.trace().max(1e-9);
            prop_assert!((ours.cost_m2() - p.trace()).abs() <= 1e-9 * scale, "trace {} vs {}", ours.cost_m2(), p.trace());
            prop_assert!((xx - p[(0, 0)]).abs() <= 1e-9 * scale);
            prop_assert!((xy - p[(0, 1)]).abs() <= 1e-9 * scale);
            prop_assert!((yy - p[(1, 1)]).abs() <= 1e-9 * scale);
            if ranged {
                prop_assert!(ours.eps_sq_m2 <= ours.epsbar_sq_m2 && ours.eps_sq_m2 >= 0.0);
            }
        }
    }
}

/// The paper's options are the default: a scenario with `PlanningOptions::default()` plans exactly what
/// one without options plans.
#[test]
fn default_options_are_the_paper() {
    let path = SurveyPath::new(
        navcore::survey::Lawnmower {
            origin_m: Vec2::new(0.0, 0.0),
            leg_m: 500.0,
            spacing_m: 40.0,
            legs: 13,
            leg_heading_rad: 0.0,
            step_side: navcore::survey::StepSide::Left,
        }
        .waypoints(),
        1.5,
    );
    let params = paper_params(120, 3);
    let plain = Scenario::new(params, std::slice::from_ref(&path));
    let with = plain.clone().with_options(PlanningOptions::default());
    let start = BeaconState::new(Vec2::new(100.0, 100.0), 0.0);
    let initial = [ErrorEllipse::circle(1.0)];
    let a = plan_mission(
        &plain,
        Strategy::LookAhead(4),
        start,
        &initial,
        SearchMethod::BranchAndBound,
    );
    let b = plan_mission(
        &with,
        Strategy::LookAhead(4),
        start,
        &initial,
        SearchMethod::BranchAndBound,
    );
    assert_eq!(a.beacon, b.beacon);
    assert_eq!(a.ellipses, b.ellipses);
}

fn paper_params(steps: usize, actions: usize) -> ScenarioParams {
    ScenarioParams {
        tau_s: 10.0,
        steps,
        range_sigma_m: 1.0,
        alpha_m2_per_s: 0.1,
        beacon_speed_mps: 1.5,
        max_turn_rate_rad_per_s: 0.07,
        actions,
        min_range_m: 100.0,
        max_range_m: 1000.0,
    }
}

/// A stationary AUV at the origin and a beacon that starts at (300, 100) m, heading north; `fence` and the
/// planner decide 80 steps.
fn fenced_run(fence: Geofence, cost_to_go: usize) -> Vec<Vec2> {
    let params = ScenarioParams {
        min_range_m: 50.0,
        max_range_m: 2000.0,
        ..paper_params(80, 5)
    };
    let path = SurveyPath::new(vec![Vec2::new(0.0, 0.0)], 0.0);
    let options = PlanningOptions {
        geofences: vec![fence],
        cost_to_go_steps: cost_to_go,
        ..Default::default()
    };
    let s = Scenario::new(params, std::slice::from_ref(&path)).with_options(options);
    let start = BeaconState::new(Vec2::new(300.0, 100.0), PI / 2.0);
    let plan = plan_mission(
        &s,
        Strategy::LookAhead(3),
        start,
        &[ErrorEllipse::circle(1.0)],
        SearchMethod::BranchAndBound,
    );
    plan.beacon.iter().map(|b| b.position_m).collect()
}

fn square(centre: Vec2, half_m: f64) -> Vec<Vec2> {
    vec![
        centre + Vec2::new(-half_m, -half_m),
        centre + Vec2::new(half_m, -half_m),
        centre + Vec2::new(half_m, half_m),
        centre + Vec2::new(-half_m, half_m),
    ]
}

/// Without a fence the beacon circles the AUV through every quadrant; a keep-in square of the
/// first quadrant (that it starts inside, near the edge) keeps it there.
#[test]
fn a_keep_in_fence_keeps_the_beacon_in() {
    let free = fenced_run(
        Geofence {
            kind: GeofenceKind::KeepOut,
            polygon_m: square(Vec2::new(5000.0, 5000.0), 10.0),
        },
        0,
    );
    assert!(
        free.iter().any(|p| p.y < -50.0 || p.x < -50.0),
        "the unfenced beacon stays in one quadrant: the test could not fail"
    );
    let fence = Geofence {
        kind: GeofenceKind::KeepIn,
        polygon_m: square(Vec2::new(450.0, 450.0), 400.0),
    };
    // The paper's scheme (K = 0) only sees the next step's constraint: cornered, it takes the least
    // violation, and may leave by less than a step (15 m). With a cost-to-go the tree pays for
    // violations and sees them coming: it stays in.
    for (k, slack_m) in [(0, 15.0), (8, 0.0)] {
        let path = fenced_run(fence.clone(), k);
        for (t, p) in path.iter().enumerate() {
            let outside_m = if fence.contains(*p) {
                0.0
            } else {
                fence.distance_to_boundary_m(*p)
            };
            assert!(
                outside_m <= slack_m,
                "K={k}: step {t} at {p:?} is {outside_m} m outside the keep-in fence"
            );
        }
    }
}

/// A keep-out square over the quadrant south of the AUV: the beacon never enters it.
#[test]
fn a_keep_out_fence_keeps_the_beacon_out() {
    let fence = Geofence {
        kind: GeofenceKind::KeepOut,
        polygon_m: square(Vec2::new(0.0, -400.0), 300.0),
    };
    let free = fenced_run(
        Geofence {
            kind: GeofenceKind::KeepOut,
            polygon_m: square(Vec2::new(5000.0, 5000.0), 10.0),
        },
        0,
    );
    assert!(
        free.iter().any(|p| fence.contains(*p)),
        "the unfenced beacon never enters the square: the test could not fail"
    );
    for k in [0, 8] {
        let path = fenced_run(fence.clone(), k);
        for (t, p) in path.iter().enumerate() {
            assert!(
                !fence.contains(*p),
                "K={k}: step {t} at {p:?} is inside the keep-out fence"
            );
        }
    }
}

/// With the max objective and two AUVs, one of them weighted 0 under the sum: the weighted-out AUV's
/// error grows beside the other's, and the max objective's worst AUV is no worse than the sum's.
#[test]
fn weights_and_the_max_objective_change_the_plan() {
    let params = paper_params(150, 3);
    let paths = [
        SurveyPath::new(vec![Vec2::new(0.0, 0.0), Vec2::new(600.0, 0.0)], 1.5),
        SurveyPath::new(vec![Vec2::new(0.0, 700.0), Vec2::new(-600.0, 700.0)], 1.5),
    ];
    let start = BeaconState::new(Vec2::new(0.0, 350.0), 0.0);
    let initial = [ErrorEllipse::circle(1.0); 2];
    let run = |o: PlanningOptions| {
        let s = Scenario::new(params, &paths).with_options(o);
        let plan = plan_mission(
            &s,
            Strategy::LookAhead(3),
            start,
            &initial,
            SearchMethod::BranchAndBound,
        );
        [plan.error_stats(0).rms_m, plan.error_stats(1).rms_m]
    };
    let sum = run(PlanningOptions::default());
    let favour_first = run(PlanningOptions {
        weights: vec![1.0, 0.0],
        ..Default::default()
    });
    let worst = run(PlanningOptions {
        objective: Objective::Max,
        ..Default::default()
    });
    assert!(
        favour_first[0] < sum[0] && favour_first[1] > sum[1],
        "sum {sum:?}, weights 1/0 {favour_first:?}"
    );
    let max_of = |e: [f64; 2]| e[0].max(e[1]);
    assert!(
        max_of(worst) <= max_of(sum) + 1e-9,
        "max objective {worst:?} vs sum {sum:?}"
    );
}

/// A plan rescored by its own model gives back its own models; by the covariance model, the Kalman
/// update along its path.
#[test]
fn rescoring_a_plan_recomputes_its_models_along_its_path() {
    let params = paper_params(60, 3);
    let path = SurveyPath::new(vec![Vec2::new(0.0, 0.0), Vec2::new(600.0, 0.0)], 1.5);
    let ellipse = Scenario::new(params, std::slice::from_ref(&path));
    let covariance = ellipse.clone().with_options(PlanningOptions {
        model: ErrorModel::Covariance,
        ..Default::default()
    });
    let start = BeaconState::new(Vec2::new(0.0, 300.0), 0.0);
    let initial = [ErrorEllipse::circle(1.0)];
    let plan = plan_mission(
        &ellipse,
        Strategy::LookAhead(2),
        start,
        &initial,
        SearchMethod::BranchAndBound,
    );
    assert_eq!(plan.rescored(&ellipse).ellipses, plan.ellipses);
    let rescored = plan.rescored(&covariance);
    let brute = Brute {
        s: &covariance,
        o: covariance.options(),
    };
    let mut states = vec![State::of(&initial[0], ErrorModel::Covariance)];
    for t in 0..plan.steps() {
        states = brute.step(t, plan.beacon[t + 1].position_m, &states);
        let ours = rescored.ellipses_at(t + 1)[0].cost_m2();
        assert!((ours - states[0].cost()).abs() < 1e-9 * ours, "step {t}");
    }
    assert_ne!(rescored.ellipses, plan.ellipses);
}
