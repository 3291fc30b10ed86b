//! What the planner's property tests share: a random planning problem and state ([`Case`], [`case`]),
//! its generators, and the check that two decisions are the same ([`assert_same`]).
#![allow(dead_code)] // each test file uses some of it

use std::f64::consts::PI;

use navcore::beacon::BeaconState;
use navcore::ellipse::ErrorEllipse;
use navcore::planner::{Decision, Strategy};
use navcore::scenario::ScenarioParams;
use navcore::survey::SurveyPath;
use navcore::Vec2;
use proptest::prelude::*;
use proptest::strategy::Strategy as _;

/// A planning problem and a state to decide from.
#[derive(Clone, Debug)]
pub struct Case {
    pub params: ScenarioParams,
    pub paths: Vec<SurveyPath>,
    pub beacon: BeaconState,
    pub ellipses: Vec<ErrorEllipse>,
    pub look_ahead: u32,
}

impl Case {
    pub fn strategy(&self) -> Strategy {
        strategy_of(self.look_ahead)
    }
}

pub fn strategy_of(look_ahead: u32) -> Strategy {
    if look_ahead == 0 {
        Strategy::Greedy
    } else {
        Strategy::LookAhead(look_ahead)
    }
}

pub fn point(half_width_m: f64) -> impl proptest::strategy::Strategy<Value = Vec2> {
    (-half_width_m..half_width_m, -half_width_m..half_width_m).prop_map(|(x, y)| Vec2::new(x, y))
}

/// A survey path starting near `centre`: stationary, straight, or through up to five waypoints; speed up
/// to 3 m/s.
pub fn path(centre: Vec2) -> impl proptest::strategy::Strategy<Value = SurveyPath> {
    let stationary = point(250.0).prop_map(move |p| SurveyPath::new(vec![centre + p], 1.5));
    let straight = (point(250.0), point(400.0), 0.0f64..3.0)
        .prop_map(move |(p, d, speed)| SurveyPath::new(vec![centre + p, centre + p + d], speed));
    let waypoints = (
        point(250.0),
        prop::collection::vec(point(300.0), 2..=4),
        0.1f64..3.0,
    )
        .prop_map(move |(p, steps, speed)| {
            let mut points = vec![centre + p];
            for d in steps {
                let last = *points.last().expect("non-empty");
                points.push(last + d);
            }
            SurveyPath::new(points, speed)
        });
    prop_oneof![1 => stationary, 3 => straight, 3 => waypoints]
}

/// An ellipse: a circle (as at the start of a mission) or any (ε, ε̄, θ).
pub fn ellipse() -> impl proptest::strategy::Strategy<Value = ErrorEllipse> {
    prop_oneof![
        1 => (0.1f64..5.0).prop_map(ErrorEllipse::circle),
        4 => (0.1f64..8.0, 0.1f64..40.0, -PI..PI)
            .prop_map(|(e, eb, th)| ErrorEllipse::from_parts(e, eb, th)),
    ]
}

/// (Dmin, Dmax): the paper's, none, random, a narrow band, or out of reach (every decision a fallback).
pub fn range_limits() -> impl proptest::strategy::Strategy<Value = (f64, f64)> {
    prop_oneof![
        3 => Just((100.0, 1000.0)),
        1 => Just((0.0, 1e9)),
        3 => (0.0f64..150.0, 300.0f64..1500.0).prop_map(|(lo, w)| (lo, lo + w)),
        1 => (50.0f64..400.0, 1.0f64..60.0).prop_map(|(lo, w)| (lo, lo + w)),
        1 => (1500.0f64..3000.0, 10.0f64..100.0).prop_map(|(lo, w)| (lo, lo + w)),
    ]
}

/// Parameters for a mission of `steps` with A = `actions`.
pub fn params(
    steps: usize,
    actions: usize,
) -> impl proptest::strategy::Strategy<Value = ScenarioParams> {
    (
        2.0f64..20.0,
        0.1f64..5.0,
        0.005f64..1.0,
        0.3f64..3.0,
        0.002f64..0.15,
        range_limits(),
    )
        .prop_map(
            move |(tau_s, sigma, alpha, speed, turn_rate, (dmin, dmax))| ScenarioParams {
                tau_s,
                steps,
                range_sigma_m: sigma,
                alpha_m2_per_s: alpha,
                beacon_speed_mps: speed,
                max_turn_rate_rad_per_s: turn_rate,
                actions,
                min_range_m: dmin,
                max_range_m: dmax,
            },
        )
}

/// A case of N in 1..=3 AUVs starting within a few hundred metres of each other, the beacon 50–700 m
/// from their centre, a mission of `steps`, A and L from `actions_and_look_ahead`.
pub fn case(
    steps: impl proptest::strategy::Strategy<Value = usize>,
    actions_and_look_ahead: impl proptest::strategy::Strategy<Value = (usize, u32)>,
) -> impl proptest::strategy::Strategy<Value = Case> {
    (1usize..=3, steps, actions_and_look_ahead, point(300.0)).prop_flat_map(
        |(n, steps, (actions, look_ahead), centre)| {
            (
                params(steps, actions),
                prop::collection::vec(path(centre), n),
                (50.0f64..700.0, -PI..PI),
                -PI..PI,
                prop::collection::vec(ellipse(), n),
            )
                .prop_map(move |(params, paths, (r, bearing), heading, ellipses)| {
                    Case {
                        params,
                        paths,
                        beacon: BeaconState::new(
                            centre + Vec2::new(r * bearing.cos(), r * bearing.sin()),
                            heading,
                        ),
                        ellipses,
                        look_ahead,
                    }
                })
        },
    )
}

/// (A, L) with A^(L+1) at most `max_leaves`, so that the exhaustive search stays cheap.
pub fn actions_and_look_ahead(
    max_leaves: u64,
) -> impl proptest::strategy::Strategy<Value = (usize, u32)> {
    (0u32..=4).prop_flat_map(move |l| {
        let max_a = (1..=7u64)
            .filter(|a| a.pow(l + 1) <= max_leaves)
            .max()
            .unwrap_or(1) as usize;
        (1..=max_a).prop_map(move |a| (a, l))
    })
}

pub fn assert_same(bnb: &Decision, exhaustive: &Decision, what: &str) -> Result<(), TestCaseError> {
    prop_assert_eq!(
        bnb.turn_index,
        exhaustive.turn_index,
        "{}: branch and bound {:?} vs exhaustive {:?}",
        what,
        bnb,
        exhaustive
    );
    prop_assert_eq!(
        bnb.turn_rad.to_bits(),
        exhaustive.turn_rad.to_bits(),
        "{}",
        what
    );
    prop_assert_eq!(bnb.feasible, exhaustive.feasible, "{}", what);
    let scale = bnb.value_m2.abs().max(exhaustive.value_m2.abs());
    prop_assert!(
        (bnb.value_m2 - exhaustive.value_m2).abs() <= 1e-12 * scale,
        "{}: value {} vs {} ({:?} vs {:?})",
        what,
        bnb.value_m2,
        exhaustive.value_m2,
        bnb,
        exhaustive
    );
    Ok(())
}
