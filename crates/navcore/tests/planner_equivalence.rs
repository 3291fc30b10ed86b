//! The branch-and-bound planner ([`Planner::decide`]) must choose exactly what the exhaustive search
//! ([`decide_exhaustive`]) chooses: the same turn, the same feasibility, the same value (to 1e-12
//! relative), on any scenario — including ties, fallbacks at the root or deep in the tree, the cut-off at
//! the end of the mission, and a planner reused across decisions (its principal variation carried over).

use std::f64::consts::PI;

use navcore::beacon::BeaconState;
use navcore::ellipse::ErrorEllipse;
use navcore::plan::{plan_mission, SearchMethod};
use navcore::planner::{decide_exhaustive, Planner};
use navcore::scenario::{Scenario, ScenarioParams};
use navcore::survey::SurveyPath;
use navcore::Vec2;
use proptest::prelude::*;

mod common;

use common::*;

impl Case {
    fn scenario(&self) -> Scenario {
        Scenario::new(self.params, &self.paths)
    }
}

proptest! {
    #![proptest_config(test_support::proptest_config(1024))]

    /// One decision from a fresh planner, at any step of a short mission (so the look-ahead is often cut
    /// off), A in 1..=7 and L in 0..=4.
    #[test]
    fn single_decisions_agree(c in case(1usize..=8, actions_and_look_ahead(16807)), t_frac in 0.0f64..1.0) {
        let s = c.scenario();
        let t = ((t_frac * s.steps() as f64) as usize).min(s.steps() - 1);
        let exhaustive = decide_exhaustive(&s, c.strategy(), t, &c.beacon, &c.ellipses);
        for threads in [1, 2, 4] {
            let bnb = Planner::with_threads(&s, c.strategy(), threads).decide(&s, t, &c.beacon, &c.ellipses);
            assert_same(&bnb, &exhaustive, &format!("{} A={} at t={t}, {threads} threads", c.strategy(), c.params.actions))?;
        }
        let bnb = Planner::new(&s, c.strategy()).decide(&s, t, &c.beacon, &c.ellipses);
        assert_same(&bnb, &exhaustive, &format!("{} A={} at t={t}, default threads", c.strategy(), c.params.actions))?;
    }
}

proptest! {
    #![proptest_config(test_support::proptest_config(512))]

    /// The AUVs taking turns to range (two-way travel time): an AUV dead-reckons through the others'
    /// turns, its ellipse's axis left behind by the bearing, and the pruning bound must allow for it.
    #[test]
    fn decisions_agree_when_the_auvs_take_turns(
        c in case(1usize..=8, actions_and_look_ahead(16807)),
        turns in 2usize..=3,
        t_frac in 0.0f64..1.0,
    ) {
        let s = c.scenario().with_range_turns(turns);
        let t = ((t_frac * s.steps() as f64) as usize).min(s.steps() - 1);
        let exhaustive = decide_exhaustive(&s, c.strategy(), t, &c.beacon, &c.ellipses);
        for threads in [1, 2] {
            let bnb = Planner::with_threads(&s, c.strategy(), threads).decide(&s, t, &c.beacon, &c.ellipses);
            assert_same(&bnb, &exhaustive, &format!("{} A={} at t={t}, {turns} turns, {threads} threads", c.strategy(), c.params.actions))?;
        }
    }
}

proptest! {
    #![proptest_config(test_support::proptest_config(256))]

    /// One planner reused for several unrelated decisions of the same scenario: whatever it carries over
    /// from one decision (its principal variation) must not change the next.
    #[test]
    fn a_reused_planner_agrees(
        c in case(4usize..=10, actions_and_look_ahead(3125)),
        threads in 1usize..=4,
        states in prop::collection::vec((0.0f64..1.0, point(600.0), -PI..PI, prop::collection::vec(ellipse(), 3)), 1..=6),
    ) {
        let s = c.scenario();
        let n = s.n_auvs();
        let mut planner = Planner::with_threads(&s, c.strategy(), threads);
        for (k, (t_frac, at, heading, ellipses)) in states.into_iter().enumerate() {
            let t = ((t_frac * s.steps() as f64) as usize).min(s.steps() - 1);
            let beacon = BeaconState::new(at, heading);
            let exhaustive = decide_exhaustive(&s, c.strategy(), t, &beacon, &ellipses[..n]);
            let bnb = planner.decide(&s, t, &beacon, &ellipses[..n]);
            assert_same(&bnb, &exhaustive, &format!("decision {k}, {} at t={t}, {threads} threads", c.strategy()))?;
        }
    }

    /// Mirror-symmetric problems: stationary AUVs on the beacon's line of travel with their ellipses
    /// aligned to it, so that turns ±δ give the same values up to rounding and the tie rule decides.
    #[test]
    fn symmetric_ties_agree(
        xs in prop::collection::vec(-900.0f64..900.0, 1..=3),
        eps in prop::collection::vec((0.2f64..4.0, 0.2f64..20.0, prop::bool::ANY), 3),
        (actions, look_ahead) in actions_and_look_ahead(3125),
        p in params(6, 1),
        steps in 1usize..=6,
        t_frac in 0.0f64..1.0,
    ) {
        let n = xs.len();
        let params = ScenarioParams { actions, steps, ..p };
        let positions: Vec<Vec2> = (0..=steps).flat_map(|_| xs.iter().map(|&x| Vec2::new(x, 0.0))).collect();
        let s = Scenario::from_positions(params, n, positions);
        let ellipses: Vec<ErrorEllipse> = eps[..n]
            .iter()
            .map(|&(e, eb, flip)| ErrorEllipse::from_parts(e, eb, if flip { PI } else { 0.0 }))
            .collect();
        let beacon = BeaconState::new(Vec2::new(0.0, 0.0), 0.0);
        let t = ((t_frac * steps as f64) as usize).min(steps - 1);
        let strategy = strategy_of(look_ahead);
        let exhaustive = decide_exhaustive(&s, strategy, t, &beacon, &ellipses);
        for threads in [1, 4] {
            let bnb = Planner::with_threads(&s, strategy, threads).decide(&s, t, &beacon, &ellipses);
            assert_same(&bnb, &exhaustive, &format!("{strategy} A={actions} at t={t}, {threads} threads"))?;
        }
    }
}

proptest! {
    #![proptest_config(test_support::proptest_config(48))]

    /// Trees of over 10^4 leaves, which the planner splits across threads: the same decisions whatever
    /// the number of threads and however they interleave. The range constraint is relaxed in half the
    /// cases so that most root turns are allowed and the split has work to share.
    #[test]
    fn split_trees_agree(
        c in case(
            Just(6usize),
            prop_oneof![Just((7usize, 4u32)), Just((5, 5)), Just((4, 6)), Just((3, 8))],
        ),
        relax in prop::bool::ANY,
    ) {
        let mut c = c;
        if relax {
            c.params.min_range_m = 0.0;
            c.params.max_range_m = 1e9;
        }
        let s = c.scenario();
        let exhaustive = decide_exhaustive(&s, c.strategy(), 0, &c.beacon, &c.ellipses);
        for threads in [2, 3, 7] {
            let mut planner = Planner::with_threads(&s, c.strategy(), threads);
            let bnb = planner.decide(&s, 0, &c.beacon, &c.ellipses);
            assert_same(&bnb, &exhaustive, &format!("{} A={}, {threads} threads", c.strategy(), c.params.actions))?;
            // And a second decision from the same planner, one step on from the first.
            let turn = s.turns().turns()[bnb.turn_index];
            let mut next = c.ellipses.clone();
            let mut range_sq = vec![0.0; s.n_auvs()];
            let (beacon, _, _) = s.transition(0, &c.beacon, &turn, &c.ellipses, &mut next, &mut range_sq);
            let exhaustive = decide_exhaustive(&s, c.strategy(), 1, &beacon, &next);
            let bnb = planner.decide(&s, 1, &beacon, &next);
            assert_same(&bnb, &exhaustive, &format!("second decision, {threads} threads"))?;
        }
    }
}

proptest! {
    #![proptest_config(test_support::proptest_config(128))]

    /// Whole missions of 20–60 steps: every decision, and therefore every state, is the same.
    #[test]
    fn planned_missions_agree(c in case(20usize..=60, actions_and_look_ahead(3125))) {
        let s = c.scenario();
        let bnb = plan_mission(&s, c.strategy(), c.beacon, &c.ellipses, SearchMethod::BranchAndBound);
        let exhaustive = plan_mission(&s, c.strategy(), c.beacon, &c.ellipses, SearchMethod::Exhaustive);
        prop_assert_eq!(bnb.steps(), s.steps());
        prop_assert_eq!(exhaustive.steps(), s.steps());
        for (t, (b, e)) in bnb.decisions.iter().zip(&exhaustive.decisions).enumerate() {
            assert_same(b, e, &format!("{} A={} step {t}", c.strategy(), c.params.actions))?;
        }
        prop_assert_eq!(&bnb.beacon, &exhaustive.beacon);
        prop_assert_eq!(&bnb.ellipses, &exhaustive.ellipses);
        prop_assert_eq!(&bnb.ranges_m, &exhaustive.ranges_m);
        prop_assert_eq!(bnb.total_cost_m2().to_bits(), exhaustive.total_cost_m2().to_bits());
    }
}

/// The same on the paper's own mission shape (the first 60 steps of the one-AUV lawn-mower from its
/// start), for every strategy the exhaustive search can afford.
#[test]
fn paper_mission_prefix_agrees() {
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
    // (A, L, T): the last two are large enough (over 10^4 leaves) for the planner to split the tree
    // across threads.
    for (actions, look_ahead, steps) in [
        (3, 0, 60),
        (3, 4, 60),
        (5, 2, 60),
        (5, 3, 60),
        (7, 1, 60),
        (7, 3, 60),
        (7, 4, 12),
        (3, 8, 12),
    ] {
        let params = ScenarioParams {
            tau_s: 10.0,
            steps,
            range_sigma_m: 1.0,
            alpha_m2_per_s: 0.1,
            beacon_speed_mps: 1.5,
            max_turn_rate_rad_per_s: 0.07,
            actions,
            min_range_m: 100.0,
            max_range_m: 1000.0,
        };
        let s = Scenario::new(params, std::slice::from_ref(&path));
        let start = BeaconState::new(Vec2::new(100.0, 100.0), 0.0);
        let initial = [ErrorEllipse::circle(1.0)];
        let strategy = strategy_of(look_ahead);
        let bnb = plan_mission(&s, strategy, start, &initial, SearchMethod::BranchAndBound);
        let exhaustive = plan_mission(&s, strategy, start, &initial, SearchMethod::Exhaustive);
        for (t, (b, e)) in bnb.decisions.iter().zip(&exhaustive.decisions).enumerate() {
            assert_eq!(
                b.turn_index, e.turn_index,
                "{strategy} A={actions} step {t}"
            );
            assert_eq!(b.feasible, e.feasible);
            assert!((b.value_m2 - e.value_m2).abs() <= 1e-12 * e.value_m2);
        }
        assert_eq!(bnb.ellipses, exhaustive.ellipses, "{strategy} A={actions}");
    }
}
