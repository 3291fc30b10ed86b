//! Spec-driven tests of the error model, the beacon kinematics, the decision set and the planners
//! (DESIGN.md section 3; Chitre 2010, sections II–IV).
//!
//! The numbers in the hand-computed tests are worked out in the comments beside them. The planner tests
//! compare the crate's decisions with `reference`, an independent and deliberately naive implementation
//! of the paper's model written from the specification (angles and trigonometry rather than the crate's
//! bearing vectors, a recursive value function with no pruning), so that a model error shared by the
//! crate's two searches still shows.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, FRAC_PI_6, PI};

use navcore::beacon::{BeaconState, Turn, TurnSet};
use navcore::ellipse::ErrorEllipse;
use navcore::mission::Mission;
use navcore::plan::{plan_mission, PlannedMission, SearchMethod};
use navcore::planner::{decide_exhaustive, Decision, Planner, Strategy, TIE_RELATIVE};
use navcore::scenario::{Scenario, ScenarioParams};
use navcore::survey::{Lawnmower, SurveyPath};
use navcore::Vec2;
use proptest::prelude::*;
use proptest::strategy::Strategy as _;

const PAPER_1AUV: &str = include_str!("../../../config/paper-1auv.toml");
const PAPER_2AUV: &str = include_str!("../../../config/paper-2auv.toml");

fn unit(angle_rad: f64) -> Vec2 {
    Vec2::new(angle_rad.cos(), angle_rad.sin())
}

/// |a − b| ≤ tol · max(|a|, |b|, 1).
fn assert_close(a: f64, b: f64, tol: f64, what: &str) {
    let scale = a.abs().max(b.abs()).max(1.0);
    assert!(
        (a - b).abs() <= tol * scale,
        "{what}: {a} != {b} (difference {:e})",
        (a - b).abs()
    );
}

/// The difference of two angles, wrapped into (−π, π].
fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(2.0 * PI);
    if d > PI {
        d - 2.0 * PI
    } else {
        d
    }
}

/// Table I of the paper, with s_B = 1.5 m/s and A = 3.
fn table_one(steps: usize) -> ScenarioParams {
    ScenarioParams {
        tau_s: 10.0,
        steps,
        range_sigma_m: 1.0,
        alpha_m2_per_s: 0.1,
        beacon_speed_mps: 1.5,
        max_turn_rate_rad_per_s: 0.07,
        actions: 3,
        min_range_m: 100.0,
        max_range_m: 1000.0,
    }
}

/// An AUV that stays at `at` for the whole mission.
fn stationary(params: ScenarioParams, at: Vec2) -> Scenario {
    Scenario::from_positions(params, 1, vec![at; params.steps + 1])
}

// ---------------------------------------------------------------------------------------------------
// The independent reference model.

mod reference {
    //! The paper's model, written from the specification alone.

    use navcore::beacon::BeaconState;
    use navcore::ellipse::ErrorEllipse;
    use navcore::scenario::Scenario;

    #[derive(Clone, Copy, Debug)]
    pub struct Ellipse {
        pub eps_sq: f64,
        pub epsbar_sq: f64,
        pub theta: f64,
    }

    impl Ellipse {
        pub fn of(e: &ErrorEllipse) -> Self {
            Self {
                eps_sq: e.eps_sq_m2,
                epsbar_sq: e.epsbar_sq_m2,
                theta: e.theta_rad(),
            }
        }

        /// Eqs. 2–4.
        pub fn after_range(&self, theta_new: f64, sigma: f64, alpha_tau: f64) -> Self {
            let gamma = theta_new - self.theta;
            let (eps, epsbar) = (self.eps_sq.sqrt(), self.epsbar_sq.sqrt());
            let num = (eps * epsbar).powi(2);
            let den = (eps * gamma.cos()).powi(2) + (epsbar * gamma.sin()).powi(2);
            Self {
                eps_sq: sigma * sigma,
                epsbar_sq: num / den + alpha_tau,
                theta: theta_new,
            }
        }
    }

    #[derive(Clone, Copy, Debug)]
    pub struct Beacon {
        pub x: f64,
        pub y: f64,
        pub phi: f64,
    }

    impl Beacon {
        pub fn of(b: &BeaconState) -> Self {
            Self {
                x: b.position_m.x,
                y: b.position_m.y,
                phi: b.heading_rad,
            }
        }

        /// Eqs. 6–7: turn first, then run along the new heading.
        pub fn after(&self, delta: f64, run_m: f64) -> Self {
            let phi = self.phi + delta;
            Self {
                x: self.x + run_m * phi.cos(),
                y: self.y + run_m * phi.sin(),
                phi,
            }
        }
    }

    /// The turn angles of section III: A values evenly spaced over [−φ̇max τ, φ̇max τ].
    pub fn turn_angles(s: &Scenario) -> Vec<f64> {
        let p = s.params();
        let a = p.actions;
        let m = p.max_turn_rate_rad_per_s * p.tau_s;
        if a == 1 {
            return vec![0.0];
        }
        (0..a)
            .map(|i| -m + 2.0 * m * (i as f64) / ((a - 1) as f64))
            .collect()
    }

    pub struct Child {
        pub index: usize,
        pub beacon: Beacon,
        pub ellipses: Vec<Ellipse>,
        pub cost: f64,
    }

    /// Ã(S_t): every turn's next state, filtered by eq. 8, or the single least-violating turn.
    pub fn decision_set(s: &Scenario, t: usize, b: &Beacon, es: &[Ellipse]) -> (Vec<Child>, bool) {
        let p = *s.params();
        let run_m = p.tau_s * p.beacon_speed_mps;
        let alpha_tau = p.alpha_m2_per_s * p.tau_s;
        let mut all = Vec::new();
        for (index, delta) in turn_angles(s).into_iter().enumerate() {
            let nb = b.after(delta, run_m);
            let mut ellipses = Vec::new();
            let mut cost = 0.0;
            let mut violation = 0.0;
            for (auv, e) in s.auv_positions_at(t + 1).iter().zip(es) {
                let (dx, dy) = (auv.x - nb.x, auv.y - nb.y);
                let d = dx.hypot(dy);
                violation += f64::max(0.0, p.min_range_m - d) + f64::max(0.0, d - p.max_range_m);
                let ne = e.after_range(dy.atan2(dx), p.range_sigma_m, alpha_tau);
                cost += ne.eps_sq + ne.epsbar_sq;
                ellipses.push(ne);
            }
            all.push((
                violation,
                Child {
                    index,
                    beacon: nb,
                    ellipses,
                    cost,
                },
            ));
        }
        if all.iter().any(|(v, _)| *v == 0.0) {
            let ok = all.into_iter().filter(|(v, _)| *v == 0.0).map(|c| c.1);
            (ok.collect(), true)
        } else {
            // The least violation; violations within 1e-9 relative of it are tied, like values, and the
            // lowest turn wins (the specification leaves ties of violations open).
            let least = all.iter().map(|c| c.0).fold(f64::INFINITY, f64::min);
            let chosen = all
                .into_iter()
                .find(|c| c.0 <= least * (1.0 + 1e-9))
                .expect("A >= 1");
            (vec![chosen.1], false)
        }
    }

    /// The least cost of the next `remaining` steps from step `t`.
    pub fn value(s: &Scenario, t: usize, remaining: usize, b: &Beacon, es: &[Ellipse]) -> f64 {
        if remaining == 0 {
            return 0.0;
        }
        let (children, _) = decision_set(s, t, b, es);
        children
            .iter()
            .map(|c| c.cost + value(s, t + 1, remaining - 1, &c.beacon, &c.ellipses))
            .fold(f64::INFINITY, f64::min)
    }

    /// The root decisions at step `t` for look-ahead L, each with its value (cost plus the best
    /// continuation, depth L + 1 cut off at the end of the mission), and whether they are feasible.
    pub fn root_values(
        s: &Scenario,
        look_ahead: usize,
        t: usize,
        b: &Beacon,
        es: &[Ellipse],
    ) -> (Vec<(usize, f64)>, bool) {
        let depth = (look_ahead + 1).min(s.steps() - t);
        let (children, feasible) = decision_set(s, t, b, es);
        let values = children
            .iter()
            .map(|c| {
                (
                    c.index,
                    c.cost + value(s, t + 1, depth - 1, &c.beacon, &c.ellipses),
                )
            })
            .collect();
        (values, feasible)
    }
}

/// Checks `d` against the reference's root values: same feasibility, the same value for the chosen turn,
/// and the tie rule (the lowest turn within 1e-9 relative of the best), allowing for the rounding by
/// which two implementations of the same formulas differ.
fn check_against_reference(d: &Decision, values: &[(usize, f64)], feasible: bool, what: &str) {
    assert_eq!(d.feasible, feasible, "{what}: feasibility");
    let best = values.iter().map(|v| v.1).fold(f64::INFINITY, f64::min);
    let chosen = values
        .iter()
        .find(|v| v.0 == d.turn_index)
        .unwrap_or_else(|| {
            panic!(
                "{what}: turn {} is not in the decision set {values:?}",
                d.turn_index
            )
        });
    assert_close(d.value_m2, chosen.1, 1e-10, what);
    let slack = 1e-11 * best;
    let limit = best + TIE_RELATIVE * best;
    assert!(
        chosen.1 <= limit + slack,
        "{what}: chose turn {} of value {} but the best is {best} ({values:?})",
        d.turn_index,
        chosen.1
    );
    for &(i, v) in values.iter().filter(|v| v.0 < d.turn_index) {
        assert!(
            v > limit - slack,
            "{what}: turn {i} of value {v} is tied with the best {best} and lower than the chosen {}",
            d.turn_index
        );
    }
}

/// Checks every step of `plan` against the reference: the decision from the recorded state, and the
/// recorded next state as the transition of the recorded state by the decision.
fn check_plan_against_reference(scenario: &Scenario, strategy: Strategy, plan: &PlannedMission) {
    let n = scenario.n_auvs();
    let angles = reference::turn_angles(scenario);
    let p = *scenario.params();
    assert_eq!(plan.steps(), scenario.steps());
    assert_eq!(plan.beacon.len(), scenario.steps() + 1);
    for t in 0..scenario.steps() {
        let b = reference::Beacon::of(&plan.beacon[t]);
        let es: Vec<_> = plan
            .ellipses_at(t)
            .iter()
            .map(reference::Ellipse::of)
            .collect();
        let (values, feasible) =
            reference::root_values(scenario, strategy.look_ahead() as usize, t, &b, &es);
        let d = &plan.decisions[t];
        check_against_reference(d, &values, feasible, &format!("{strategy} step {t}"));
        assert_eq!(d.turn_rad, angles[d.turn_index], "step {t}: turn angle");

        let nb = b.after(angles[d.turn_index], p.tau_s * p.beacon_speed_mps);
        let got = &plan.beacon[t + 1];
        assert_close(got.position_m.x, nb.x, 1e-9, "beacon x");
        assert_close(got.position_m.y, nb.y, 1e-9, "beacon y");
        assert_close(got.heading_rad, nb.phi, 1e-12, "beacon heading");
        for (j, (e, re)) in plan.ellipses_at(t + 1).iter().zip(&es).enumerate() {
            let auv = scenario.auv_positions_at(t + 1)[j];
            let (dx, dy) = (auv.x - nb.x, auv.y - nb.y);
            let want = re.after_range(dy.atan2(dx), p.range_sigma_m, p.alpha_m2_per_s * p.tau_s);
            assert_close(e.eps_sq_m2, want.eps_sq, 1e-9, "eps^2");
            assert_close(e.epsbar_sq_m2, want.epsbar_sq, 1e-9, "epsbar^2");
            assert!(
                angle_diff(e.theta_rad(), want.theta).abs() < 1e-9,
                "theta at {t}"
            );
            assert_close(plan.ranges_m[(t + 1) * n + j], dx.hypot(dy), 1e-9, "range");
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// Eqs. 2–4: one range.

#[test]
fn range_with_unchanged_bearing_only_adds_dead_reckoning_growth() {
    // ε = 2, ε̄ = 3, θ = 0.3; a range along the same bearing (γ = 0), σ = 1, ατ = 0.5:
    //   ε̄'² = (2·3)² / ((2·cos 0)² + (3·sin 0)²) + 0.5 = 36 / 4 + 0.5 = 9 + 0.5 = 9.5 = ε̄² + ατ,
    //   ε'² = σ² = 1.
    let e = ErrorEllipse::from_parts(2.0, 3.0, 0.3);
    let n = e.after_range(unit(0.3), 1.0, 0.5);
    assert_close(n.epsbar_sq_m2, 9.5, 1e-12, "epsbar^2");
    assert_close(n.eps_sq_m2, 1.0, 1e-15, "eps^2");
    assert_close(n.theta_rad(), 0.3, 1e-12, "theta");
    // The opposite bearing (γ = 180°) is the same line: again 9.5.
    let back = e.after_range(unit(0.3 + PI), 1.0, 0.5);
    assert_close(back.epsbar_sq_m2, 9.5, 1e-12, "epsbar^2 at 180°");
}

#[test]
fn range_across_the_old_bearing_keeps_the_old_along_error() {
    // ε = 2, ε̄ = 3, θ = 0.3; the new bearing is θ + 90° (γ = 90°), σ = 1, ατ = 0.5:
    //   ε̄'² = 36 / ((2·0)² + (3·1)²) + 0.5 = 36 / 9 + 0.5 = 4 + 0.5 = 4.5 = ε² + ατ.
    let e = ErrorEllipse::from_parts(2.0, 3.0, 0.3);
    let n = e.after_range(unit(0.3 + FRAC_PI_2), 1.0, 0.5);
    assert_close(n.epsbar_sq_m2, 4.5, 1e-12, "epsbar^2");
    assert_close(n.eps_sq_m2, 1.0, 1e-15, "eps^2");
    assert_close(n.theta_rad(), 0.3 + FRAC_PI_2, 1e-12, "theta");
    // Clockwise by 90° (γ = −90°) is the same: 4.5.
    let cw = e.after_range(unit(0.3 - FRAC_PI_2), 1.0, 0.5);
    assert_close(cw.epsbar_sq_m2, 4.5, 1e-12, "epsbar^2 at -90°");
}

#[test]
fn range_at_thirty_degrees() {
    // ε = 2, ε̄ = 4, θ = 1.0, γ = 30° (cos² = 3/4, sin² = 1/4), σ = 0.5, ατ = 1:
    //   ε̄'² = (2·4)² / (4·3/4 + 16·1/4) + 1 = 64 / (3 + 4) + 1 = 64/7 + 1 = 10.142857...
    //   ε'² = 0.25.
    let e = ErrorEllipse::from_parts(2.0, 4.0, 1.0);
    let n = e.after_range(unit(1.0 + FRAC_PI_6), 0.25, 1.0);
    assert_close(n.epsbar_sq_m2, 64.0 / 7.0 + 1.0, 1e-12, "epsbar^2");
    assert_close(n.eps_sq_m2, 0.25, 1e-15, "eps^2");
    assert_close(n.theta_rad(), 1.0 + FRAC_PI_6, 1e-12, "theta");
    assert_close(
        n.error_m(),
        (0.25 + 64.0 / 7.0 + 1.0f64).sqrt(),
        1e-12,
        "error",
    );
}

#[test]
fn range_at_forty_five_degrees_and_at_minus_sixty() {
    // ε = 1, ε̄ = 3, θ = −2.0, γ = 45° (cos² = sin² = 1/2), σ = 1, ατ = 0.2:
    //   ε̄'² = 9 / (1/2 + 9/2) + 0.2 = 9 / 5 + 0.2 = 1.8 + 0.2 = 2.0.
    let e = ErrorEllipse::from_parts(1.0, 3.0, -2.0);
    let n = e.after_range(unit(-2.0 + FRAC_PI_4), 1.0, 0.2);
    assert_close(n.epsbar_sq_m2, 2.0, 1e-12, "epsbar^2 at 45°");

    // ε = 3, ε̄ = 1 (the long axis along θ), θ = 0.5, γ = −60° (cos² = 1/4, sin² = 3/4), ατ = 1:
    //   ε̄'² = 9 / (9/4 + 3/4) + 1 = 9 / 3 + 1 = 4.
    let e = ErrorEllipse::from_parts(3.0, 1.0, 0.5);
    let n = e.after_range(unit(0.5 - PI / 3.0), 1.0, 1.0);
    assert_close(n.epsbar_sq_m2, 4.0, 1e-12, "epsbar^2 at -60°");
    assert_close(n.theta_rad(), 0.5 - PI / 3.0, 1e-12, "theta");
}

#[test]
fn a_circle_gains_its_radius_squared_plus_growth_whatever_the_bearing() {
    // ε = ε̄ = r: ε̄'² = r⁴ / (r² (cos² γ + sin² γ)) + ατ = r² + ατ for every γ.
    let e = ErrorEllipse::circle(1.5);
    assert_close(e.eps_m(), 1.5, 1e-15, "circle eps");
    assert_close(e.epsbar_m(), 1.5, 1e-15, "circle epsbar");
    for k in 0..16 {
        let theta = -PI + k as f64 * PI / 8.0 + 0.01;
        let n = e.after_range(unit(theta), 1.0, 1.0);
        assert_close(n.epsbar_sq_m2, 2.25 + 1.0, 1e-12, "circle epsbar^2");
        assert!(
            angle_diff(n.theta_rad(), theta).abs() < 1e-12,
            "theta {theta}"
        );
    }
}

#[test]
fn only_the_direction_of_the_beacon_to_auv_vector_matters() {
    // The range fixes the bearing; how far the AUV is does not enter eq. 4. ε = 2, ε̄ = 4, θ = 1.0 and
    // a beacon-to-AUV vector at 1.0 + 30° of length 1, 350 m or 0.01 m: 64/7 + 1 each time (as above).
    let e = ErrorEllipse::from_parts(2.0, 4.0, 1.0);
    for length_m in [1.0, 350.0, 0.01] {
        let n = e.after_range(unit(1.0 + FRAC_PI_6) * length_m, 0.25, 1.0);
        assert_close(n.epsbar_sq_m2, 64.0 / 7.0 + 1.0, 1e-12, "epsbar^2");
        assert_close(n.theta_rad(), 1.0 + FRAC_PI_6, 1e-12, "theta");
        // And the next update, from the stored direction: γ = −30° from there back to 1.0:
        //   (0.5 · sqrt(64/7 + 1))² ... = 0.25 · (71/7) / (0.25 · 3/4 + (71/7) · 1/4) + 1.
        let m = n.after_range(unit(1.0) * 20.0, 0.25, 1.0);
        let b2 = 71.0 / 7.0;
        assert_close(
            m.epsbar_sq_m2,
            0.25 * b2 / (0.25 * 0.75 + b2 * 0.25) + 1.0,
            1e-12,
            "second update",
        );
    }
}

#[test]
fn no_range_grows_both_axes_and_keeps_the_bearing() {
    // ε = 2, ε̄ = 3, θ = 0.7; ατ = 1.25: ε'² = 4 + 1.25 = 5.25, ε̄'² = 9 + 1.25 = 10.25, θ' = 0.7.
    let e = ErrorEllipse::from_parts(2.0, 3.0, 0.7);
    let n = e.after_no_range(1.25);
    assert_close(n.eps_sq_m2, 5.25, 1e-15, "eps^2");
    assert_close(n.epsbar_sq_m2, 10.25, 1e-15, "epsbar^2");
    assert_close(n.theta_rad(), 0.7, 1e-15, "theta");
    assert_close(n.error_m(), 15.5f64.sqrt(), 1e-15, "error");
}

#[test]
fn dead_reckoning_alone_reaches_27_m_per_axis_after_two_hours() {
    // Table I: ε0 = 1 m, α = 0.1 m²/s, τ = 10 s, T = 720. Each step adds ατ = 1 m² to each axis:
    //   ε² = ε̄² = 1 + 720 · 1 = 721 m², ε = sqrt(721) = 26.851 m (the paper's "about 27 m"),
    //   and the reported error sqrt(ε² + ε̄²) = sqrt(1442) = 37.974 m.
    let mut e = ErrorEllipse::circle(1.0);
    for _ in 0..720 {
        e = e.after_no_range(0.1 * 10.0);
    }
    assert_close(e.eps_m(), 721f64.sqrt(), 1e-12, "eps");
    assert_close(e.epsbar_m(), 721f64.sqrt(), 1e-12, "epsbar");
    assert!((e.eps_m() - 26.85).abs() < 0.01, "eps = {}", e.eps_m());
    assert_close(e.error_m(), 1442f64.sqrt(), 1e-12, "error");
}

proptest! {
    #![proptest_config(test_support::proptest_config(256))]

    /// Eq. 4 against its own trigonometric form, for any ellipse and any new bearing.
    #[test]
    fn after_range_is_eq_4(
        eps in 0.05f64..20.0,
        epsbar in 0.05f64..50.0,
        theta in -PI..PI,
        theta_new in -PI..PI,
        sigma in 0.05f64..5.0,
        alpha_tau in 0.0f64..5.0,
    ) {
        let n = ErrorEllipse::from_parts(eps, epsbar, theta).after_range(unit(theta_new), sigma * sigma, alpha_tau);
        let gamma = theta_new - theta;
        let want = (eps * epsbar).powi(2) / ((eps * gamma.cos()).powi(2) + (epsbar * gamma.sin()).powi(2)) + alpha_tau;
        prop_assert!((n.epsbar_sq_m2 - want).abs() <= 1e-9 * want, "{} != {}", n.epsbar_sq_m2, want);
        prop_assert!((n.eps_sq_m2 - sigma * sigma).abs() <= 1e-12 * sigma * sigma);
        prop_assert!(angle_diff(n.theta_rad(), theta_new).abs() < 1e-12);
        // The new ε̄² lies between the old ellipse's smaller and larger variance, plus ατ.
        let (lo, hi) = ((eps * eps).min(epsbar * epsbar), (eps * eps).max(epsbar * epsbar));
        prop_assert!(n.epsbar_sq_m2 >= (lo + alpha_tau) * (1.0 - 1e-12));
        prop_assert!(n.epsbar_sq_m2 <= (hi + alpha_tau) * (1.0 + 1e-12));
    }
}

// ---------------------------------------------------------------------------------------------------
// Eqs. 5–7 and the decision set.

#[test]
fn beacon_turns_then_runs_along_the_new_heading() {
    // From (10, −20) heading 0.4, run 15 m per step after turns of +0.7, −0.35, 0, −0.7:
    //   φ1 = 1.1,  x1 = (10 + 15 cos 1.1, −20 + 15 sin 1.1)
    //   φ2 = 0.75, x2 = x1 + 15 (cos 0.75, sin 0.75)
    //   φ3 = 0.75, x3 = x2 + 15 (cos 0.75, sin 0.75)
    //   φ4 = 0.05, x4 = x3 + 15 (cos 0.05, sin 0.05)
    // Step 1 by hand: cos 1.1 = 0.453596, sin 1.1 = 0.891207, so x1 = (16.8039, −6.6319).
    let turns = TurnSet::new(5, 0.7);
    let by_angle = |a: f64| -> Turn {
        *turns
            .turns()
            .iter()
            .find(|t| (t.angle_rad - a).abs() < 1e-12)
            .expect("turn in the set")
    };
    let mut b = BeaconState::new(Vec2::new(10.0, -20.0), 0.4);
    let (mut x, mut y, mut phi) = (10.0f64, -20.0f64, 0.4f64);
    for (k, delta) in [0.7, -0.35, 0.0, -0.7].into_iter().enumerate() {
        b = b.after(&by_angle(delta), 15.0);
        phi += delta;
        x += 15.0 * phi.cos();
        y += 15.0 * phi.sin();
        if k == 0 {
            assert!(
                (b.position_m - Vec2::new(16.8039, -6.6319)).norm() < 1e-4,
                "{b:?}"
            );
        }
        assert_close(b.heading_rad, phi, 1e-12, "heading");
        assert_close(b.position_m.x, x, 1e-12, "x");
        assert_close(b.position_m.y, y, 1e-12, "y");
        assert!((b.heading - unit(phi)).norm() < 1e-12, "heading vector");
    }
    assert_close(b.heading_rad, 0.05, 1e-12, "final heading");
    let r = b.renormalised();
    assert_eq!(r.position_m, b.position_m);
    assert!((r.heading - unit(0.05)).norm() < 1e-15);
}

#[test]
fn transition_moves_the_beacon_by_tau_times_speed_and_ranges_from_the_new_position() {
    // τ = 10 s, s_B = 1.5 m/s: a 15 m run. Beacon at (0, 0) heading 0, turn index 2 of A = 3 (+0.7 rad):
    //   new position 15 (cos 0.7, sin 0.7) = (11.4726, 9.6633).
    // The AUV is at (100, 0) at t = 0 and (100, 50) at t = 1; the range is measured at t + 1:
    //   beacon-to-AUV = (88.5274, 40.3367), range 97.2838 m, bearing atan2(40.3367, 88.5274) = 0.42754 rad.
    // From the circle ε0 = 1 with σ = 1, ατ = 1: ε'² = 1, ε̄'² = 1 + 1 = 2, cost 3.
    // 97.28 m < Dmin = 100 m: the violation is 2.7162 m.
    let params = table_one(1);
    let positions = vec![Vec2::new(100.0, 0.0), Vec2::new(100.0, 50.0)];
    let s = Scenario::from_positions(params, 1, positions);
    let beacon = BeaconState::new(Vec2::new(0.0, 0.0), 0.0);
    let turn = s.turns().turns()[2];
    let from = [ErrorEllipse::circle(1.0)];
    let mut ellipses = [ErrorEllipse::circle(0.0)];
    let mut range_sq = [0.0];
    let (next, cost, violation) =
        s.transition(0, &beacon, &turn, &from, &mut ellipses, &mut range_sq);
    let ranges = range_sq.map(f64::sqrt);
    let want_pos = Vec2::new(15.0 * 0.7f64.cos(), 15.0 * 0.7f64.sin());
    assert!((next.position_m - want_pos).norm() < 1e-12, "{next:?}");
    assert!((next.position_m - Vec2::new(11.4726, 9.6633)).norm() < 1e-4);
    assert_close(next.heading_rad, 0.7, 1e-15, "heading");
    let rel = Vec2::new(100.0, 50.0) - want_pos;
    assert_close(ranges[0], rel.norm(), 1e-12, "range");
    assert!((ranges[0] - 97.2838).abs() < 1e-4, "range {}", ranges[0]);
    assert_close(ellipses[0].theta_rad(), rel.y.atan2(rel.x), 1e-12, "theta");
    assert!((ellipses[0].theta_rad() - 0.42754).abs() < 1e-5);
    assert!((violation - 2.7162).abs() < 1e-4);
    assert_close(ellipses[0].eps_sq_m2, 1.0, 1e-15, "eps^2");
    assert_close(ellipses[0].epsbar_sq_m2, 2.0, 1e-12, "epsbar^2");
    assert_close(cost, 3.0, 1e-12, "cost");
    assert_close(violation, 100.0 - rel.norm(), 1e-12, "violation");
}

#[test]
fn taking_turns_only_the_auv_whose_turn_it_is_is_ranged() {
    // Two AUVs, two turns: step 1 is AUV 1's (1 mod 2), step 2 AUV 0's. From circles ε0 = 1 with σ = 1,
    // ατ = 1: the AUV ranged gets ε'² = 1, ε̄'² = 2; the other dead-reckons to 2 and 2.
    let mut params = table_one(2);
    params.actions = 1;
    let positions = vec![
        Vec2::new(100.0, 0.0),
        Vec2::new(0.0, 100.0),
        Vec2::new(100.0, 0.0),
        Vec2::new(0.0, 100.0),
        Vec2::new(100.0, 0.0),
        Vec2::new(0.0, 100.0),
    ];
    let s = Scenario::from_positions(params, 2, positions).with_range_turns(2);
    assert_eq!(s.range_turns(), 2);
    let beacon = BeaconState::new(Vec2::new(0.0, 0.0), 0.0);
    let turn = s.turns().turns()[0];
    let from = [ErrorEllipse::circle(1.0); 2];
    let mut ellipses = [ErrorEllipse::circle(0.0); 2];
    let mut range_sq = [0.0; 2];
    let (next, cost, _) = s.transition(0, &beacon, &turn, &from, &mut ellipses, &mut range_sq);
    assert_eq!(
        (ellipses[0].eps_sq_m2, ellipses[0].epsbar_sq_m2),
        (2.0, 2.0)
    );
    assert_close(ellipses[1].eps_sq_m2, 1.0, 1e-15, "AUV 1 ranged: eps^2");
    assert_close(
        ellipses[1].epsbar_sq_m2,
        2.0,
        1e-12,
        "AUV 1 ranged: epsbar^2",
    );
    assert_close(cost, 7.0, 1e-12, "cost");
    let from = ellipses;
    s.transition(1, &next, &turn, &from, &mut ellipses, &mut range_sq);
    assert_close(ellipses[0].eps_sq_m2, 1.0, 1e-15, "AUV 0 ranged at step 2");
    assert_eq!(
        (ellipses[1].eps_sq_m2, ellipses[1].epsbar_sq_m2),
        (from[1].eps_sq_m2 + 1.0, from[1].epsbar_sq_m2 + 1.0),
        "AUV 1 dead-reckons through step 2"
    );
    // One turn is the paper's model: every AUV ranged at every step.
    let every = Scenario::from_positions(params, 2, vec![Vec2::new(100.0, 0.0); 6]);
    assert!((0..3).all(|t| every.ranges_at(t, 0) && every.ranges_at(t, 1)));
}

#[test]
fn violation_sums_both_sides_over_every_auv() {
    // Dmin = 100, Dmax = 1000. One AUV at 60 m (40 short) and one at 1300 m (300 beyond): 340.
    // Beacon at the origin heading 0 with A = 1, so after one step it is at (15, 0).
    let mut params = table_one(1);
    params.actions = 1;
    let positions = vec![
        Vec2::new(0.0, 0.0),
        Vec2::new(0.0, 0.0),
        Vec2::new(75.0, 0.0),
        Vec2::new(15.0, 1300.0),
    ];
    let s = Scenario::from_positions(params, 2, positions);
    let from = [ErrorEllipse::circle(1.0); 2];
    let mut ellipses = [ErrorEllipse::circle(0.0); 2];
    let mut range_sq = [0.0; 2];
    let turn = s.turns().turns()[0];
    let b = BeaconState::new(Vec2::new(0.0, 0.0), 0.0);
    let (_, cost, violation) = s.transition(0, &b, &turn, &from, &mut ellipses, &mut range_sq);
    let ranges = range_sq.map(f64::sqrt);
    assert_close(ranges[0], 60.0, 1e-12, "range 0");
    assert_close(ranges[1], 1300.0, 1e-12, "range 1");
    assert_close(violation, 340.0, 1e-12, "violation");
    assert_close(cost, 6.0, 1e-12, "cost of two circles");
    assert_eq!(s.violation_m(100.0), 0.0);
    assert_eq!(s.violation_m(1000.0), 0.0);
    assert_close(s.violation_m(99.0), 1.0, 1e-12, "just inside Dmin");
}

#[test]
fn turn_sets_are_evenly_spaced_over_plus_minus_max_turn() {
    // φ̇max τ = 0.07 · 10 = 0.7 rad.
    //   A = 1: {0};  A = 3: {−0.7, 0, 0.7};  A = 5: {−0.7, −0.35, 0, 0.35, 0.7};
    //   A = 7: {−0.7, −0.4667, −0.2333, 0, 0.2333, 0.4667, 0.7} (spacing 1.4 / 6).
    let cases: [(usize, &[f64]); 4] = [
        (1, &[0.0]),
        (3, &[-0.7, 0.0, 0.7]),
        (5, &[-0.7, -0.35, 0.0, 0.35, 0.7]),
        (
            7,
            &[-0.7, -1.4 / 3.0, -0.7 / 3.0, 0.0, 0.7 / 3.0, 1.4 / 3.0, 0.7],
        ),
    ];
    for (a, want) in cases {
        let set = TurnSet::new(a, 0.7);
        assert_eq!(set.len(), a);
        assert!(!set.is_empty());
        let got: Vec<f64> = set.turns().iter().map(|t| t.angle_rad).collect();
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "A = {a}: {got:?} != {want:?}");
        }
        for t in set.turns() {
            assert!(
                (t.rotation - unit(t.angle_rad)).norm() < 1e-15,
                "rotation of {t:?}"
            );
        }
    }
    // The scenario builds its set from φ̇max τ.
    let mut params = table_one(1);
    params.actions = 5;
    params.max_turn_rate_rad_per_s = 0.02;
    params.tau_s = 5.0;
    let s = stationary(params, Vec2::new(0.0, 0.0));
    let got: Vec<f64> = s.turns().turns().iter().map(|t| t.angle_rad).collect();
    for (g, w) in got.iter().zip([-0.1, -0.05, 0.0, 0.05, 0.1]) {
        assert!((g - w).abs() < 1e-12, "{got:?}");
    }
}

// ---------------------------------------------------------------------------------------------------
// Decisions.

/// The two searches, and the reference, for one decision.
fn decide_all(
    s: &Scenario,
    strategy: Strategy,
    t: usize,
    b: &BeaconState,
    es: &[ErrorEllipse],
) -> Decision {
    let exhaustive = decide_exhaustive(s, strategy, t, b, es);
    let bnb = Planner::new(s, strategy).decide(s, t, b, es);
    assert_eq!(
        bnb.turn_index, exhaustive.turn_index,
        "branch and bound vs exhaustive"
    );
    assert_close(
        bnb.value_m2,
        exhaustive.value_m2,
        1e-12,
        "branch and bound vs exhaustive value",
    );
    assert_eq!(bnb.feasible, exhaustive.feasible);
    let rb = reference::Beacon::of(b);
    let res: Vec<_> = es.iter().map(reference::Ellipse::of).collect();
    let (values, feasible) =
        reference::root_values(s, strategy.look_ahead() as usize, t, &rb, &res);
    check_against_reference(
        &exhaustive,
        &values,
        feasible,
        &format!("{strategy} at {t}"),
    );
    exhaustive
}

#[test]
fn fallback_picks_the_turn_that_violates_dmin_least() {
    // The AUV sits at the origin and the beacon 50 m east of it, heading east (away), 15 m per step.
    // Every turn ends inside Dmin = 100 m:
    //   δ = −0.7: (50 + 15 cos 0.7, −15 sin 0.7) = (61.473, −9.663), range 62.23, violation 37.77
    //   δ =  0  : (65, 0),                                        range 65.00, violation 35.00
    //   δ = +0.7: (61.473, 9.663),                                range 62.23, violation 37.77
    // so Ã is the straight run alone (index 1), infeasible. The circle makes every turn's cost equal, so
    // the tie rule alone would pick index 0: the fallback must win over it. LA-2 too: the root decision set
    // is the single fallback, whatever lies below it.
    let s = stationary(table_one(10), Vec2::new(0.0, 0.0));
    let b = BeaconState::new(Vec2::new(50.0, 0.0), 0.0);
    let es = [ErrorEllipse::circle(1.0)];
    for strategy in [Strategy::Greedy, Strategy::LookAhead(2)] {
        let d = decide_all(&s, strategy, 0, &b, &es);
        assert_eq!(d.turn_index, 1, "{strategy}: {d:?}");
        assert_eq!(d.turn_rad, 0.0);
        assert!(!d.feasible, "{strategy}: {d:?}");
    }
}

#[test]
fn equal_violations_are_tied_like_values() {
    // The beacon 50 m east of the AUV heading towards it (π). The turns ±0.7 end at the mirror images
    // (50 − 15 cos 0.7, ±15 sin 0.7) = (38.527, ±9.663), range 39.72 m, violation 60.28 m each; straight
    // on ends at 35 m (violation 65). The two least violations are equal up to rounding: the tie goes to
    // the lowest turn, index 0, as for values. (The specification is silent on ties of violations.)
    let s = stationary(table_one(10), Vec2::new(0.0, 0.0));
    let b = BeaconState::new(Vec2::new(50.0, 0.0), PI);
    let es = [ErrorEllipse::from_parts(1.0, 3.0, 0.0)];
    for strategy in [Strategy::Greedy, Strategy::LookAhead(2)] {
        let d = decide_all(&s, strategy, 0, &b, &es);
        assert_eq!(d.turn_index, 0, "{strategy}: {d:?}");
        assert!(!d.feasible);
    }
}

#[test]
fn fallback_picks_the_turn_that_violates_dmax_least() {
    // The AUV sits 2000 m east; the beacon at the origin heads π + 0.2 (away, slightly south of west).
    // The turns give headings π − 0.5, π + 0.2, π + 0.9; the one closest to east is π + 0.9
    // (cos = −0.622 against −0.878 and −0.980), so index 2 ends nearest the AUV, still beyond Dmax:
    //   (15 cos(π + 0.9), 15 sin(π + 0.9)) = (−9.324, −11.750), range 2009.36, violation 1009.36.
    let s = stationary(table_one(10), Vec2::new(2000.0, 0.0));
    let b = BeaconState::new(Vec2::new(0.0, 0.0), PI + 0.2);
    let es = [ErrorEllipse::from_parts(1.0, 4.0, 0.3)];
    for strategy in [Strategy::Greedy, Strategy::LookAhead(2)] {
        let d = decide_all(&s, strategy, 0, &b, &es);
        assert_eq!(d.turn_index, 2, "{strategy}: {d:?}");
        assert!(!d.feasible, "{strategy}: {d:?}");
    }
    // The fallback sums the violations over AUVs: a second AUV 60 m from the beacon (inside Dmin) adds a
    // term that can change which turn is least bad. With AUV 2 at (0, 60), the sums for the headings are
    //   π − 0.5: beacon (−13.164,   7.191): AUV 1 2013.18 − 1000, AUV 2 100 − 54.42 → 1058.75
    //   π + 0.2: beacon (−14.701,  −2.980): AUV 1 2014.70 − 1000, AUV 2 100 − 64.67 → 1050.03
    //   π + 0.9: beacon ( −9.324, −11.750): AUV 1 2009.36 − 1000, AUV 2 100 − 72.35 → 1037.01
    // so index 2 still wins; move AUV 2 to (0, −60) (ranges 68.47, 58.88, 49.14) and index 0 is least
    // bad: 1044.71 against 1055.82 and 1060.22.
    let two = |auv2: Vec2| {
        let mut positions = Vec::new();
        for _ in 0..=10 {
            positions.push(Vec2::new(2000.0, 0.0));
            positions.push(auv2);
        }
        Scenario::from_positions(table_one(10), 2, positions)
    };
    let es2 = [es[0], ErrorEllipse::circle(2.0)];
    for (auv2, want) in [(Vec2::new(0.0, 60.0), 2), (Vec2::new(0.0, -60.0), 0)] {
        let s = two(auv2);
        for strategy in [Strategy::Greedy, Strategy::LookAhead(2)] {
            let d = decide_all(&s, strategy, 0, &b, &es2);
            assert_eq!(
                d.turn_index, want,
                "{strategy} with AUV 2 at {auv2:?}: {d:?}"
            );
            assert!(!d.feasible);
        }
    }
}

#[test]
fn an_infeasible_turn_is_never_chosen_even_when_it_is_cheapest() {
    // The AUV sits at the origin, ellipse ε = 1, ε̄ = 5 with θ = 90° (the bearing from the beacon at
    // (0, −101)). The beacon heads 0.3 rad; the three turns give headings −0.4, 0.3, 1.0 and, 15 m on:
    //   −0.4: (13.816, −106.841), range 107.73, bearing change atan(13.816 / 106.841) = 0.1286
    //    0.3: (14.330,  −96.567), range  97.62, bearing change atan(14.330 /  96.567) = 0.1473
    //    1.0: ( 8.105,  −88.378), range  88.75, bearing change atan( 8.105 /  88.378) = 0.0914
    // With ε̄ > ε the largest bearing change is cheapest, so greedy wants index 1. Dmin = 100 leaves only
    // index 0; Dmin = 90 allows 0 and 1 (index 1 wins); Dmin = 0 allows all (index 1 wins).
    let es = [ErrorEllipse::from_parts(1.0, 5.0, FRAC_PI_2)];
    let b = BeaconState::new(Vec2::new(0.0, -101.0), 0.3);
    for (dmin, want) in [(100.0, 0), (90.0, 1), (0.0, 1)] {
        let mut params = table_one(5);
        params.min_range_m = dmin;
        let s = stationary(params, Vec2::new(0.0, 0.0));
        let d = decide_all(&s, Strategy::Greedy, 0, &b, &es);
        assert_eq!(d.turn_index, want, "Dmin = {dmin}: {d:?}");
        assert!(d.feasible);
    }
}

#[test]
fn greedy_turns_across_the_line_of_sight() {
    // A stationary AUV at the origin, the beacon at (200, 0) heading north (π/2), A = 3, 10 m per step
    // (s_B = 1 m/s), σ = 1, ατ = 1.
    // Step 0: the circle makes all turns cost the same (1 + (1 + 1) = 3): a tie, so index 0 (δ = −0.7).
    //   The beacon heads 0.8708 and reaches (206.44, 7.65); the ellipse is ε² = 1, ε̄² = 2 along the
    //   bearing from the beacon, which points almost due west.
    // Step 1: headings 0.1708, 0.8708, 1.5708 move the beacon by (9.85, 1.70), (6.44, 7.65), (0, 10):
    //   the northward run crosses the line of sight most, turns the bearing most, and (ε̄ > ε) reduces
    //   ε̄'² most: index 2.
    let mut params = table_one(4);
    params.beacon_speed_mps = 1.0;
    let s = stationary(params, Vec2::new(0.0, 0.0));
    let plan = plan_mission(
        &s,
        Strategy::Greedy,
        BeaconState::new(Vec2::new(200.0, 0.0), FRAC_PI_2),
        &[ErrorEllipse::circle(1.0)],
        SearchMethod::BranchAndBound,
    );
    assert_eq!(plan.decisions[0].turn_index, 0);
    assert_close(plan.decisions[0].value_m2, 3.0, 1e-12, "first greedy value");
    assert!((plan.beacon[1].position_m - Vec2::new(206.44, 7.65)).norm() < 0.01);
    assert_eq!(plan.decisions[1].turn_index, 2, "{:?}", plan.decisions[1]);
    check_plan_against_reference(&s, Strategy::Greedy, &plan);
}

#[test]
fn the_first_greedy_step_is_a_tie_won_by_the_hardest_clockwise_turn() {
    // Every AUV starts as a circle, so every turn gives ε̄'² = ε0² + ατ: equal up to rounding. The lowest
    // turn (index 0) must win for every A, on the paper's missions (all turns feasible at step 0 of the
    // one-AUV mission: the beacon starts 141 m from the AUV and runs 15 m).
    let m = Mission::parse(PAPER_1AUV, "paper-1auv").expect("paper-1auv.toml parses");
    for actions in [2, 3, 5, 7] {
        let mut params = m.scenario_params();
        params.actions = actions;
        params.steps = 3;
        let paths: Vec<SurveyPath> = m.auvs.iter().map(|a| a.path.clone()).collect();
        let s = Scenario::new(params, &paths);
        let d = decide_all(
            &s,
            Strategy::Greedy,
            0,
            &m.beacon_start(),
            &m.initial_ellipses(),
        );
        assert_eq!(d.turn_index, 0, "A = {actions}: {d:?}");
        assert!(d.feasible);
        assert_close(d.turn_rad, -0.7, 1e-12, "hardest clockwise turn");
        // ε'² + ε̄'² = 1 + (1 + 1) = 3.
        assert_close(d.value_m2, 3.0, 1e-12, "value");
    }
}

#[test]
fn values_within_1e_9_relative_are_tied_and_the_lowest_turn_wins() {
    // The beacon at the origin heading 0 towards an AUV at (300, y0), ε = 1, ε̄ = 3 along the bearing,
    // σ = 1, ατ = 1, A = 3. For y0 = 0 the turns ±0.7 are mirror images: both end 15 m on at
    // (11.473, ∓9.663), turn the bearing by ±atan(9.663 / 288.527) = ±0.03348 rad, and cost
    //   1 + 9 / (cos² γ + 9 sin² γ) + 1 = 1 + 9 / 1.008952 + 1 = 10.920045,
    // against 1 + 9 + 1 = 11 for running straight on (γ = 0). Moving the AUV to y0 < 0 makes the clockwise
    // turn (index 0) slightly worse than the counter-clockwise one (index 2), by about 1.1e-4 · |y0|
    // relative: y0 = −3e-6 gives 3.3e-10 (a tie: index 0 wins), y0 = −3e-5 gives 3.3e-9 (no tie: index 2).
    let b = BeaconState::new(Vec2::new(0.0, 0.0), 0.0);
    let mut params = table_one(3);
    params.beacon_speed_mps = 1.5;
    for (y0, lo, hi, want) in [
        (-3e-6, 2e-10, 5e-10, 0),
        (-3e-5, 2e-9, 5e-9, 2),
        (0.0, -1e-14, 1e-14, 0),
    ] {
        let s = stationary(params, Vec2::new(300.0, y0));
        let es = [ErrorEllipse::from_parts(1.0, 3.0, y0.atan2(300.0))];
        let (values, _) = reference::root_values(
            &s,
            0,
            0,
            &reference::Beacon::of(&b),
            &[reference::Ellipse::of(&es[0])],
        );
        assert!((values[0].1 - 10.920045).abs() < 1e-6, "{values:?}");
        assert!((values[1].1 - 11.0).abs() < 1e-6, "{values:?}");
        let rel = (values[0].1 - values[2].1) / values[2].1;
        assert!(
            rel >= lo && rel <= hi,
            "y0 = {y0}: relative difference {rel:e}"
        );
        let d = decide_all(&s, Strategy::Greedy, 0, &b, &es);
        assert_eq!(d.turn_index, want, "y0 = {y0}: {d:?} from {values:?}");
        // The same tie at the root of a look-ahead decision, where the continuation adds to both values:
        // checked against the reference, whatever it decides.
        decide_all(&s, Strategy::LookAhead(2), 0, &b, &es);
    }
}

#[test]
fn look_ahead_is_cut_off_at_the_end_of_the_mission() {
    // With T = 6, an LA-4 decision at step 5 has one step left: it is the greedy decision; at step 4 it
    // is LA-1's; at step 1 (depth 5 fits) it is LA-4's own, and differs in value from LA-1's.
    let m = Mission::parse(PAPER_1AUV, "paper-1auv").expect("paper-1auv.toml parses");
    let mut params = m.scenario_params();
    params.steps = 6;
    let paths: Vec<SurveyPath> = m.auvs.iter().map(|a| a.path.clone()).collect();
    let s = Scenario::new(params, &paths);
    let b = BeaconState::new(Vec2::new(100.0, 60.0), 2.0);
    let es = [ErrorEllipse::from_parts(1.0, 3.0, -2.5)];
    let la4 = |t| decide_all(&s, Strategy::LookAhead(4), t, &b, &es);
    let greedy = decide_all(&s, Strategy::Greedy, 5, &b, &es);
    assert_eq!(la4(5).turn_index, greedy.turn_index);
    assert_close(la4(5).value_m2, greedy.value_m2, 1e-12, "LA-4 at T - 1");
    let la1 = decide_all(&s, Strategy::LookAhead(1), 4, &b, &es);
    assert_close(la4(4).value_m2, la1.value_m2, 1e-12, "LA-4 at T - 2");
    let la1_at_1 = decide_all(&s, Strategy::LookAhead(1), 1, &b, &es);
    assert!(la4(1).value_m2 > la1_at_1.value_m2 + 1.0);
}

#[test]
fn a_decision_is_the_first_step_of_the_best_path() {
    // LA-L's value is the least total cost of L + 1 steps. Executing the decision and then following the
    // best path of the remaining L steps must reproduce it: the value of the chosen decision equals its
    // cost plus the LA-(L − 1) value of the state it leads to.
    let m = Mission::parse(PAPER_2AUV, "paper-2auv").expect("paper-2auv.toml parses");
    let mut params = m.scenario_params();
    params.steps = 10;
    params.actions = 3;
    let paths: Vec<SurveyPath> = m.auvs.iter().map(|a| a.path.clone()).collect();
    let s = Scenario::new(params, &paths);
    let b = BeaconState::new(Vec2::new(0.0, -150.0), 0.5);
    let es = [
        ErrorEllipse::from_parts(1.0, 4.0, 2.0),
        ErrorEllipse::from_parts(2.0, 3.0, 1.0),
    ];
    let d3 = decide_all(&s, Strategy::LookAhead(3), 2, &b, &es);
    let mut next = [ErrorEllipse::circle(0.0); 2];
    let mut range_sq = [0.0; 2];
    let turn = s.turns().turns()[d3.turn_index];
    let (nb, cost, _) = s.transition(2, &b, &turn, &es, &mut next, &mut range_sq);
    let d2 = decide_all(&s, Strategy::LookAhead(2), 3, &nb, &next);
    assert_close(d3.value_m2, cost + d2.value_m2, 1e-12, "Bellman");
    // The same with the next state computed by the reference model.
    let p = *s.params();
    let rb = reference::Beacon::of(&b).after(d3.turn_rad, p.tau_s * p.beacon_speed_mps);
    let mut ref_cost = 0.0;
    let ref_next: Vec<ErrorEllipse> = es
        .iter()
        .zip(s.auv_positions_at(3))
        .map(|(e, auv)| {
            let theta = (auv.y - rb.y).atan2(auv.x - rb.x);
            let n = reference::Ellipse::of(e).after_range(
                theta,
                p.range_sigma_m,
                p.alpha_m2_per_s * p.tau_s,
            );
            ref_cost += n.eps_sq + n.epsbar_sq;
            ErrorEllipse::from_parts(n.eps_sq.sqrt(), n.epsbar_sq.sqrt(), theta)
        })
        .collect();
    let d2_ref = decide_all(
        &s,
        Strategy::LookAhead(2),
        3,
        &BeaconState::new(Vec2::new(rb.x, rb.y), rb.phi),
        &ref_next,
    );
    assert_close(
        d3.value_m2,
        ref_cost + d2_ref.value_m2,
        1e-10,
        "Bellman, reference transition",
    );
}

// ---------------------------------------------------------------------------------------------------
// Whole missions.

#[test]
fn plan_metrics_of_a_two_step_straight_run_by_hand() {
    // A stationary AUV at the origin; the beacon at (200, 0) heading north at 1 m/s, τ = 10 s, A = 1
    // (it can only hold its heading), σ = 1, α = 0.1 (ατ = 1), ε0 = 1, T = 2.
    //   t = 1: beacon (200, 10), range sqrt(40100) = 200.2498; circle → ε² = 1, ε̄² = 2; error sqrt 3.
    //          θ1 = atan2(−10, −200) = −π + atan(0.05).
    //   t = 2: beacon (200, 20), range sqrt(40400) = 200.9975; θ2 = −π + atan(0.1).
    //          γ = atan(0.1) − atan(0.05), tan γ = 0.05 / 1.005, sin² γ = 0.0025 / 1.012525.
    //          ε̄² = (1·2) / (cos² γ + 2 sin² γ) + 1 = 2 / (1 + sin² γ) + 1
    //             = 2 · 1.012525 / 1.015025 + 1 = 1.9950740 + 1 = 2.9950740; error sqrt(3.9950740).
    //   total cost = 3 + 3.9950740 = 6.9950740
    //   RMS error = sqrt((3 + 3.9950740) / 2) = sqrt(3.4975370) = 1.870170; max = 1.998768
    //   distances: min 200.2498, mean (200.2498 + 200.9975) / 2 = 200.6237, max 200.9975
    let mut params = table_one(2);
    params.actions = 1;
    params.beacon_speed_mps = 1.0;
    let s = stationary(params, Vec2::new(0.0, 0.0));
    let start = BeaconState::new(Vec2::new(200.0, 0.0), FRAC_PI_2);
    let plan = plan_mission(
        &s,
        Strategy::LookAhead(4),
        start,
        &[ErrorEllipse::circle(1.0)],
        SearchMethod::BranchAndBound,
    );
    assert_eq!(plan.steps(), 2);
    assert_eq!(plan.n_auvs(), 1);
    assert!((plan.beacon[1].position_m - Vec2::new(200.0, 10.0)).norm() < 1e-12);
    assert!((plan.beacon[2].position_m - Vec2::new(200.0, 20.0)).norm() < 1e-12);
    let epsbar2: f64 = 2.0 * 1.012525 / 1.015025 + 1.0;
    assert!((epsbar2 - 2.9950740).abs() < 1e-7);
    let e1 = plan.ellipses_at(1)[0];
    let e2 = plan.ellipses_at(2)[0];
    assert_close(e1.epsbar_sq_m2, 2.0, 1e-12, "epsbar^2 at 1");
    assert_close(e2.eps_sq_m2, 1.0, 1e-12, "eps^2 at 2");
    assert_close(e2.epsbar_sq_m2, epsbar2, 1e-12, "epsbar^2 at 2");
    assert_close(e2.theta_rad(), -PI + 0.1f64.atan(), 1e-12, "theta at 2");
    assert_close(
        plan.total_cost_m2(),
        3.0 + 1.0 + epsbar2,
        1e-12,
        "total cost",
    );
    assert!((plan.total_cost_m2() - 6.9950740).abs() < 1e-6);
    let err = plan.error_stats(0);
    assert_close(err.rms_m, ((4.0 + epsbar2) / 2.0).sqrt(), 1e-12, "rms");
    assert!((err.rms_m - 1.870170).abs() < 1e-6, "rms {}", err.rms_m);
    assert_close(err.max_m, (1.0 + epsbar2).sqrt(), 1e-12, "max");
    assert!((err.max_m - 1.998768).abs() < 1e-6, "max {}", err.max_m);
    let dist = plan.distance_stats();
    assert_close(dist.min_m, 40100f64.sqrt(), 1e-12, "min distance");
    assert_close(dist.max_m, 40400f64.sqrt(), 1e-12, "max distance");
    assert_close(
        dist.mean_m,
        (40100f64.sqrt() + 40400f64.sqrt()) / 2.0,
        1e-12,
        "mean distance",
    );
    assert!((dist.mean_m - 200.6237).abs() < 1e-4);
    // The first stored range is at t = 0 (200 m), and is not part of the distance statistics.
    assert_close(plan.ranges_m[0], 200.0, 1e-12, "range at 0");
    // Value of the (only) first decision for LA-4 with T = 2: both steps, 6.995074.
    assert_close(
        plan.decisions[0].value_m2,
        3.0 + 1.0 + epsbar2,
        1e-12,
        "value at 0",
    );
    assert_close(
        plan.decisions[1].value_m2,
        1.0 + epsbar2,
        1e-12,
        "value at 1",
    );
    assert!(plan
        .decisions
        .iter()
        .all(|d| d.feasible && d.turn_index == 0));
}

#[test]
fn survey_paths_follow_waypoints_then_retrace() {
    // The paper's lawn-mower: 13 legs of 500 m, 40 m apart, at 1.5 m/s; one pass is
    // 13·500 + 12·40 = 6980 m. At t = 340 s the AUV has run 510 m: 10 m up the first step, (500, 10).
    // At t = 7200 s it has run 10800 m: past the end (6980), 3820 m back, i.e. at 13960 − 10800 = 3160 m
    // along the path = 5 · 540 + 460: 460 m into leg 6 (which runs −x from (500, 200)): (40, 200).
    let m = Mission::parse(PAPER_1AUV, "paper-1auv").expect("paper-1auv.toml parses");
    let path = &m.auvs[0].path;
    assert_close(path.length_m(), 6980.0, 1e-9, "length");
    let at = |t_s: f64| path.position_at(t_s);
    assert!((at(0.0) - Vec2::new(0.0, 0.0)).norm() < 1e-9);
    assert!((at(100.0) - Vec2::new(150.0, 0.0)).norm() < 1e-9);
    assert!(
        (at(340.0) - Vec2::new(500.0, 10.0)).norm() < 1e-9,
        "{:?}",
        at(340.0)
    );
    assert!(
        (at(7200.0) - Vec2::new(40.0, 200.0)).norm() < 1e-9,
        "{:?}",
        at(7200.0)
    );
    // The end of the pass, (500, 480), is reached at 6980 / 1.5 s, then the path is retraced.
    let end = 6980.0 / 1.5;
    assert!((at(end) - Vec2::new(500.0, 480.0)).norm() < 1e-9);
    assert!((at(end + 20.0) - Vec2::new(470.0, 480.0)).norm() < 1e-9);
    assert!((at(2.0 * end) - Vec2::new(0.0, 0.0)).norm() < 1e-9);
    // The scenario samples the path at t·τ.
    let s = m.scenario();
    assert!((s.auv_positions_at(34)[0] - Vec2::new(500.0, 10.0)).norm() < 1e-9);
    assert!((s.auv_positions_at(720)[0] - Vec2::new(40.0, 200.0)).norm() < 1e-9);

    // A lawn-mower's waypoints match the mission's.
    let lm = Lawnmower {
        origin_m: Vec2::new(0.0, 0.0),
        leg_m: 500.0,
        spacing_m: 40.0,
        legs: 13,
        leg_heading_rad: 0.0,
        step_side: navcore::survey::StepSide::Left,
    };
    assert_eq!(lm.waypoints().len(), 26);
    for (a, b) in lm.waypoints().iter().zip(path.waypoints_m()) {
        assert!((a - b).norm() < 1e-9);
    }
    // A path with a repeated waypoint still runs at constant speed along its segments.
    let p = SurveyPath::new(
        vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(0.0, 0.0),
            Vec2::new(30.0, 40.0),
        ],
        5.0,
    );
    assert_close(p.length_m(), 50.0, 1e-12, "length");
    assert!((p.position_at(5.0) - Vec2::new(15.0, 20.0)).norm() < 1e-9);
    assert!((p.position_at(12.0) - Vec2::new(24.0, 32.0)).norm() < 1e-9);
}

#[test]
fn paper_one_auv_mission_with_la2_keeps_the_error_bounded() {
    // Table II, LA-2 with A = 3 at 1.5 m/s: RMS 3.6 m, max 4.9 m, distances 101.9 / 242.5 / 480.8 m.
    // Dead reckoning alone would reach 26.85 m per axis (37.97 m in sqrt(ε² + ε̄²)). The model's
    // prediction must stay bounded near the paper's, respect Dmin and Dmax, and every step must be the
    // spec's decision from its state.
    let m = Mission::parse(PAPER_1AUV, "paper-1auv").expect("paper-1auv.toml parses");
    let s = m.scenario();
    assert_eq!(s.steps(), 720);
    let strategy = Strategy::LookAhead(2);
    let plan = plan_mission(
        &s,
        strategy,
        m.beacon_start(),
        &m.initial_ellipses(),
        SearchMethod::BranchAndBound,
    );
    let err = plan.error_stats(0);
    let dist = plan.distance_stats();
    eprintln!("paper-1auv la2 A=3: error {err:?}, distance {dist:?}");
    assert!(err.max_m < 8.0, "max error {} m", err.max_m);
    assert!(
        err.rms_m > 2.0 && err.rms_m < 5.5,
        "RMS error {} m",
        err.rms_m
    );
    // No drift: the last hour is no worse than the bound.
    let late_max = (361..=720)
        .map(|t| plan.ellipses_at(t)[0].error_m())
        .fold(0.0, f64::max);
    assert!(late_max < 8.0, "max error in the second hour {late_max} m");
    assert!(
        plan.decisions.iter().all(|d| d.feasible),
        "every decision feasible"
    );
    assert!(
        dist.min_m >= 100.0 - 1e-9 && dist.max_m <= 1000.0 + 1e-9,
        "{dist:?}"
    );
    check_plan_against_reference(&s, strategy, &plan);
}

#[test]
fn feasible_decisions_keep_every_auv_within_range() {
    // Paper 2-AUV mission shortened to 150 steps, LA-1, A = 5: the beacon starts 50 m from both AUVs
    // (inside Dmin) so the first decisions are fallbacks; whenever a decision is feasible, every range at
    // t + 1 must lie in [Dmin, Dmax]; whenever it is not, some range must lie outside.
    let m = Mission::parse(PAPER_2AUV, "paper-2auv").expect("paper-2auv.toml parses");
    let mut params = m.scenario_params();
    params.steps = 150;
    let paths: Vec<SurveyPath> = m.auvs.iter().map(|a| a.path.clone()).collect();
    let s = Scenario::new(params, &paths);
    let strategy = Strategy::LookAhead(1);
    let plan = plan_mission(
        &s,
        strategy,
        m.beacon_start(),
        &m.initial_ellipses(),
        SearchMethod::BranchAndBound,
    );
    assert!(
        !plan.decisions[0].feasible,
        "the start is inside Dmin of both AUVs"
    );
    assert!(
        plan.decisions.iter().any(|d| d.feasible),
        "the beacon recovers"
    );
    for (t, d) in plan.decisions.iter().enumerate() {
        let r = &plan.ranges_m[(t + 1) * 2..(t + 2) * 2];
        let inside = r.iter().all(|&r| (100.0..=1000.0).contains(&r));
        assert_eq!(inside, d.feasible, "step {t}: ranges {r:?}, {d:?}");
    }
    check_plan_against_reference(&s, strategy, &plan);
}

#[test]
fn planned_missions_are_the_specs_decisions_step_by_step() {
    // A few short missions, one per strategy and A, each checked step by step against the reference.
    let m1 = Mission::parse(PAPER_1AUV, "paper-1auv").expect("paper-1auv.toml parses");
    let m2 = Mission::parse(PAPER_2AUV, "paper-2auv").expect("paper-2auv.toml parses");
    let cases = [
        (&m1, Strategy::Greedy, 5, 200),
        (&m1, Strategy::LookAhead(1), 7, 150),
        (&m1, Strategy::LookAhead(4), 3, 80),
        (&m2, Strategy::Greedy, 3, 200),
        (&m2, Strategy::LookAhead(3), 5, 40),
    ];
    for (m, strategy, actions, steps) in cases {
        let mut params = m.scenario_params();
        params.actions = actions;
        params.steps = steps;
        let paths: Vec<SurveyPath> = m.auvs.iter().map(|a| a.path.clone()).collect();
        let s = Scenario::new(params, &paths);
        for method in [SearchMethod::BranchAndBound, SearchMethod::Exhaustive] {
            let plan = plan_mission(
                &s,
                strategy,
                m.beacon_start(),
                &m.initial_ellipses(),
                method,
            );
            check_plan_against_reference(&s, strategy, &plan);
        }
    }
}

proptest! {
    #![proptest_config(test_support::proptest_config(256))]

    /// Single decisions on random small scenarios, against the reference.
    #[test]
    fn decisions_match_the_reference(
        n in 1usize..=3,
        auvs in prop::collection::vec(((-400.0f64..400.0, -400.0f64..400.0), (-300.0f64..300.0, -300.0f64..300.0), 0.0f64..2.5), 3),
        beacon in ((-500.0f64..500.0, -500.0f64..500.0), -PI..PI),
        ellipses in prop::collection::vec((0.2f64..6.0, 0.2f64..25.0, -PI..PI), 3),
        actions in 1usize..=5,
        look_ahead in 0u32..=3,
        ranges in prop_oneof![Just((100.0, 1000.0)), Just((0.0, 1e9)), (0.0f64..300.0, 1.0f64..500.0).prop_map(|(lo, w)| (lo, lo + w))],
        sigma in 0.2f64..4.0,
        alpha in 0.01f64..0.5,
        steps in 1usize..8,
        t_frac in 0.0f64..1.0,
    ) {
        let mut params = table_one(steps);
        params.actions = actions;
        params.range_sigma_m = sigma;
        params.alpha_m2_per_s = alpha;
        params.min_range_m = ranges.0;
        params.max_range_m = ranges.1;
        let paths: Vec<SurveyPath> = auvs[..n]
            .iter()
            .map(|&((x, y), (dx, dy), speed)| SurveyPath::new(vec![Vec2::new(x, y), Vec2::new(x + dx, y + dy)], speed))
            .collect();
        let s = Scenario::new(params, &paths);
        let t = ((t_frac * steps as f64) as usize).min(steps - 1);
        let b = BeaconState::new(Vec2::new(beacon.0 .0, beacon.0 .1), beacon.1);
        let es: Vec<ErrorEllipse> = ellipses[..n].iter().map(|&(e, eb, th)| ErrorEllipse::from_parts(e, eb, th)).collect();
        let strategy = if look_ahead == 0 { Strategy::Greedy } else { Strategy::LookAhead(look_ahead) };
        decide_all(&s, strategy, t, &b, &es);
    }
}
