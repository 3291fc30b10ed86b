//! Spec-driven tests of the survey AUV's range-only EKF (DESIGN.md sections 1 and 3): hand-computed steps,
//! error handling, gating, invariants over random input sequences, and a seeded Monte Carlo check that the
//! filter is consistent (its covariance matches its actual errors).

use nalgebra::Matrix2;
use navcore::ekf::{EkfError, RangeEkf, RangeOutcome};
use navcore::rng::RandomStream;
use navcore::Vec2;
use proptest::prelude::*;

fn assert_close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} != {b}");
}

#[test]
fn predict_by_hand() {
    let mut f = RangeEkf::new(Vec2::new(10.0, 20.0), 2.0, 100.0, f64::INFINITY);
    assert_eq!(f.covariance_m2(), Matrix2::identity() * 4.0);
    // Δt = 10 s at (1, −0.5) m/s: moves (10, −5) m; α Δt = 0.1 × 10 = 1 m² per axis.
    f.predict(110.0, Vec2::new(1.0, -0.5), 0.1).unwrap();
    assert_eq!(f.position_m(), Vec2::new(20.0, 15.0));
    assert_eq!(f.t_s(), 110.0);
    let p = f.covariance_m2();
    assert_close(p[(0, 0)], 5.0, 1e-12, "P_xx");
    assert_close(p[(1, 1)], 5.0, 1e-12, "P_yy");
    assert_eq!((p[(0, 1)], p[(1, 0)]), (0.0, 0.0));
    assert_close(f.sigma_m(), 10f64.sqrt(), 1e-12, "sigma");
    // Predicting to the same time is a no-op, whatever the velocity.
    let before = f.clone();
    f.predict(110.0, Vec2::new(100.0, 100.0), 5.0).unwrap();
    assert_eq!(f, before);
    // Zero α moves without growing the covariance.
    f.predict(112.0, Vec2::new(0.0, 1.0), 0.0).unwrap();
    assert_eq!(f.position_m(), Vec2::new(20.0, 17.0));
    assert_eq!(f.covariance_m2(), before.covariance_m2());
}

#[test]
fn update_by_hand_with_the_beacon_due_east() {
    // x̂ = (0, 0), P = P₀ I, σ = 1 m, beacon at (100, 0), measured 98 m:
    // H = (x̂ − b)ᵀ/|x̂ − b| = (−1, 0); y = 98 − 100 = −2; S = P₀ + 1; NIS = 4 / S;
    // K = P Hᵀ / S = (−P₀/S, 0); x̂' = K y = (2 P₀/S, 0) (closer to the beacon than thought: east);
    // P'_xx = σ² P₀ / (P₀ + σ²), P'_yy = P₀ untouched, P'_xy = 0.
    // First P₀ = 9 m² (4 m² initial plus 5 m² of dead reckoning), then P₀ = 4 m².
    let mut f = RangeEkf::new(Vec2::zeros(), 2.0, 0.0, f64::INFINITY);
    f.predict(50.0, Vec2::zeros(), 0.1).unwrap();
    let mut f2 = RangeEkf::new(Vec2::zeros(), 2.0, 0.0, f64::INFINITY);
    let out = f.update_range(Vec2::new(100.0, 0.0), 98.0, 1.0).unwrap();
    assert_eq!(
        out,
        RangeOutcome::Accepted {
            innovation_m: -2.0,
            nis: 0.4
        }
    );
    let p = f.covariance_m2();
    assert_close(p[(0, 0)], 9.0 / 10.0, 1e-12, "P_xx");
    assert_eq!(p[(1, 1)], 9.0, "P_yy untouched");
    assert_eq!((p[(0, 1)], p[(1, 0)]), (0.0, 0.0));
    assert_close(f.position_m().x, 2.0 * 9.0 / 10.0, 1e-12, "x");
    assert_eq!(f.position_m().y, 0.0);

    let out = f2.update_range(Vec2::new(100.0, 0.0), 98.0, 1.0).unwrap();
    assert_eq!(
        out,
        RangeOutcome::Accepted {
            innovation_m: -2.0,
            nis: 0.8
        }
    );
    let p = f2.covariance_m2();
    assert_close(p[(0, 0)], 0.8, 1e-12, "P_xx");
    assert_eq!(p[(1, 1)], 4.0, "P_yy untouched");
    assert_close(f2.position_m().x, 1.6, 1e-12, "x");
    assert_eq!(f2.position_m().y, 0.0);
    assert_eq!((f2.ranges_accepted(), f2.ranges_rejected()), (1, 0));
    // The ellipse: minor σ sqrt(0.8) along east (the bearing), major σ 2.
    let (minor, major, dir) = f2.ellipse();
    assert_close(minor, 0.8f64.sqrt(), 1e-12, "minor");
    assert_close(major, 2.0, 1e-12, "major");
    assert_close(dir, 0.0, 1e-12, "direction");
    assert_close(f2.sigma_m(), 4.8f64.sqrt(), 1e-12, "sigma");
}

#[test]
fn a_second_bearing_shrinks_the_other_axis() {
    // After ranges from the east and from the north (σ = 1, P = 4 I), both variances are 0.8 and the
    // off-diagonal stays 0 (the bearings are orthogonal).
    let mut f = RangeEkf::new(Vec2::zeros(), 2.0, 0.0, f64::INFINITY);
    f.update_range(Vec2::new(100.0, 0.0), 100.0, 1.0).unwrap();
    f.update_range(Vec2::new(0.0, 100.0), 100.0, 1.0).unwrap();
    let p = f.covariance_m2();
    assert_close(p[(0, 0)], 0.8, 1e-12, "P_xx");
    assert_close(p[(1, 1)], 0.8, 1e-12, "P_yy");
    assert_close(p[(0, 1)], 0.0, 1e-15, "P_xy");
    assert_eq!(f.position_m(), Vec2::zeros());
}

#[test]
fn gating_rejects_a_50_m_outlier_and_accepts_normal_ranges() {
    let mut f = RangeEkf::new(Vec2::new(0.0, 0.0), 1.0, 0.0, 9.0);
    let beacon = Vec2::new(200.0, 0.0);
    let before = f.clone();
    // S = 1 + 1 = 2 m²: a 50 m innovation has NIS 1250 ≫ 9.
    match f.update_range(beacon, 250.0, 1.0).unwrap() {
        RangeOutcome::Rejected { innovation_m, nis } => {
            assert_close(innovation_m, 50.0, 1e-12, "innovation");
            assert_close(nis, 1250.0, 1e-9, "nis");
        }
        other => panic!("a 50 m outlier was {other:?}"),
    }
    assert_eq!(f.position_m(), before.position_m());
    assert_eq!(f.covariance_m2(), before.covariance_m2());
    assert_eq!((f.ranges_accepted(), f.ranges_rejected()), (0, 1));
    // Within 3 σ of S: accepted (NIS 2²/2 = 2, and 4²/2 = 8 just inside the gate).
    for z in [200.5, 198.0, 204.0] {
        assert!(
            matches!(
                f.update_range(beacon, z, 1.0).unwrap(),
                RangeOutcome::Accepted { .. }
            ),
            "range {z} was rejected"
        );
        f = before.clone();
    }
    // A disabled gate accepts anything finite.
    let mut open = RangeEkf::new(Vec2::zeros(), 1.0, 0.0, f64::INFINITY);
    assert!(matches!(
        open.update_range(beacon, 1.0e6, 1.0).unwrap(),
        RangeOutcome::Accepted { .. }
    ));
}

#[test]
fn predict_backwards_in_time_is_an_error() {
    let mut f = RangeEkf::new(Vec2::new(1.0, 2.0), 1.0, 100.0, 9.0);
    let before = f.clone();
    let err = f.predict(99.5, Vec2::new(1.0, 0.0), 0.1).unwrap_err();
    assert_eq!(
        err,
        EkfError::TimeWentBackwards {
            from_s: 100.0,
            to_s: 99.5
        }
    );
    let message = err.to_string();
    assert!(
        message.contains("100") && message.contains("99.5"),
        "{message}"
    );
    assert_eq!(f, before);
    // Non-finite or negative inputs are errors too, and leave the state unchanged.
    assert_eq!(
        f.predict(f64::NAN, Vec2::zeros(), 0.1),
        Err(EkfError::NonFinite { what: "t_s" })
    );
    assert_eq!(
        f.predict(101.0, Vec2::new(f64::INFINITY, 0.0), 0.1),
        Err(EkfError::NonFinite {
            what: "velocity_mps"
        })
    );
    assert!(matches!(
        f.predict(101.0, Vec2::zeros(), -0.1),
        Err(EkfError::OutOfDomain {
            what: "alpha_m2_per_s",
            ..
        })
    ));
    assert_eq!(f, before);
}

#[test]
fn bad_updates_are_errors_and_leave_the_state_unchanged() {
    let mut f = RangeEkf::new(Vec2::new(5.0, -3.0), 2.0, 0.0, 9.0);
    f.update_range(Vec2::new(100.0, 0.0), 95.0, 1.0).unwrap();
    let before = f.clone();
    let beacon = Vec2::new(0.0, 300.0);
    assert_eq!(
        f.update_range(beacon, f64::NAN, 1.0),
        Err(EkfError::NonFinite { what: "range_m" })
    );
    assert_eq!(
        f.update_range(Vec2::new(f64::NAN, 0.0), 300.0, 1.0),
        Err(EkfError::NonFinite { what: "beacon_m" })
    );
    assert_eq!(
        f.update_range(beacon, 300.0, f64::INFINITY),
        Err(EkfError::NonFinite { what: "sigma_m" })
    );
    assert!(matches!(
        f.update_range(beacon, 300.0, 0.0),
        Err(EkfError::OutOfDomain {
            what: "sigma_m",
            ..
        })
    ));
    let at_estimate = f.position_m();
    let err = f.update_range(at_estimate, 1.0, 1.0).unwrap_err();
    assert_eq!(
        err,
        EkfError::NoBearing {
            beacon_m: at_estimate
        }
    );
    assert!(err.to_string().contains("no bearing"), "{err}");
    assert_eq!(f, before, "a refused input must not change the filter");
    assert_eq!((f.ranges_accepted(), f.ranges_rejected()), (1, 0));
    // A beacon a hair away from the estimate still has a bearing, and gives a finite state.
    // (|d|² underflows to 0 here, so the distance must not be computed as sqrt(|d|²).)
    let mut g = RangeEkf::new(Vec2::zeros(), 1.0, 0.0, f64::INFINITY);
    g.update_range(Vec2::new(1e-300, 1e-300), 0.5, 1.0).unwrap();
    assert!(g.position_m().iter().all(|c| c.is_finite()));
    assert!(g.covariance_m2().iter().all(|c| c.is_finite()));
}

/// One step of a random input sequence.
#[derive(Clone, Debug)]
enum Op {
    Predict {
        dt_s: f64,
        velocity_mps: Vec2,
        alpha_m2_per_s: f64,
    },
    Range {
        bearing_rad: f64,
        distance_m: f64,
        error_m: f64,
        sigma_m: f64,
    },
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        (0.0..100.0f64, -3.0..3.0f64, -3.0..3.0f64, 0.0..1.0f64).prop_map(|(dt, vx, vy, a)| {
            Op::Predict {
                dt_s: dt,
                velocity_mps: Vec2::new(vx, vy),
                alpha_m2_per_s: a,
            }
        }),
        (-3.2..3.2f64, 1.0..3000.0f64, -20.0..20.0f64, 0.05..10.0f64).prop_map(|(b, d, e, s)| {
            Op::Range {
                bearing_rad: b,
                distance_m: d,
                error_m: e,
                sigma_m: s,
            }
        }),
    ]
}

proptest! {
    /// Over any sequence of predictions and ranges, the covariance stays finite, exactly symmetric and
    /// positive definite; a prediction never shrinks it and a fused range never grows it in any direction.
    #[test]
    fn covariance_stays_symmetric_positive_definite(
        sigma0 in 0.1..50.0f64,
        ops in prop::collection::vec(op(), 1..60),
    ) {
        let mut f = RangeEkf::new(Vec2::new(10.0, -40.0), sigma0, 0.0, 25.0);
        for op in ops {
            let before = f.covariance_m2();
            match op {
                Op::Predict { dt_s, velocity_mps, alpha_m2_per_s } => {
                    f.predict(f.t_s() + dt_s, velocity_mps, alpha_m2_per_s).unwrap();
                    let grown = f.covariance_m2() - before;
                    prop_assert!(grown[(0, 0)] >= 0.0 && grown[(1, 1)] >= 0.0);
                    prop_assert_eq!(grown[(0, 1)], 0.0);
                }
                Op::Range { bearing_rad, distance_m, error_m, sigma_m } => {
                    let beacon = f.position_m()
                        - distance_m * Vec2::new(bearing_rad.cos(), bearing_rad.sin());
                    let outcome = f.update_range(beacon, distance_m + error_m, sigma_m).unwrap();
                    if let RangeOutcome::Accepted { .. } = outcome {
                        // before − after must be positive semi-definite (up to rounding).
                        let shrink = before - f.covariance_m2();
                        let scale = before.trace();
                        let tr = shrink.trace();
                        let det = shrink.determinant();
                        prop_assert!(tr >= -1e-9 * scale, "trace of shrink {}", tr);
                        prop_assert!(det >= -1e-9 * scale * scale, "det of shrink {}", det);
                    } else {
                        prop_assert_eq!(f.covariance_m2(), before);
                    }
                }
            }
            let p = f.covariance_m2();
            prop_assert!(p.iter().all(|c| c.is_finite()));
            prop_assert_eq!(p[(0, 1)], p[(1, 0)]);
            let (minor, major, dir) = f.ellipse();
            prop_assert!(minor > 0.0 && major >= minor, "ellipse {} {}", minor, major);
            prop_assert!(dir > -std::f64::consts::FRAC_PI_2 && dir <= std::f64::consts::FRAC_PI_2);
            prop_assert!((f.sigma_m().powi(2) - (minor * minor + major * major)).abs()
                <= 1e-9 * f.sigma_m().powi(2));
        }
    }
}

/// The figures of a seeded Monte Carlo run of the filter (see [`monte_carlo`]).
struct MonteCarlo {
    /// Mean NEES of the EKF over every run and step (2 for a consistent 2-D filter).
    ekf_mean_nees: f64,
    /// Mean NIS of the ranges (1 for a consistent filter).
    mean_nis: f64,
    /// Mean NEES of dead reckoning alone.
    dr_mean_nees: f64,
    /// Radial RMS error of the EKF over every run and step (m).
    ekf_rms_m: f64,
    /// Per-axis RMS error of the EKF at the last step (m).
    ekf_final_rms_per_axis_m: f64,
    /// Mean 1-σ radial error the EKF reports, sqrt(trace P), at the last step (m).
    ekf_final_sigma_m: f64,
    /// Per-axis RMS error of dead reckoning alone at the last step (m).
    dr_final_rms_per_axis_m: f64,
}

fn nees(error_m: Vec2, covariance_m2: Matrix2<f64>) -> f64 {
    let inverse = covariance_m2
        .try_inverse()
        .expect("covariance is invertible");
    error_m.dot(&(inverse * error_m))
}

/// `runs` AUVs dead-reckon for `steps` steps of τ = 10 s with velocity noise of variance α/τ per axis per
/// step (α = 0.1 m²/s, so position error variance grows α per second), starting from an error of σ0 = 1 m,
/// and get a range of σ = 1 m every step from a beacon circling them at 200 m and 1.5 m/s.
fn monte_carlo(runs: u64, steps: u64) -> MonteCarlo {
    const TAU_S: f64 = 10.0;
    const ALPHA_M2_PER_S: f64 = 0.1;
    const SIGMA0_M: f64 = 1.0;
    const RANGE_SIGMA_M: f64 = 1.0;
    const CIRCLE_M: f64 = 200.0;
    const BEACON_SPEED_MPS: f64 = 1.5;
    let omega_rad_per_s = BEACON_SPEED_MPS / CIRCLE_M;
    let velocity_sigma_mps = (ALPHA_M2_PER_S / TAU_S).sqrt();
    let mission = RandomStream::new(2010, "ekf-consistency");

    let (mut ekf_nees, mut nis, mut dr_nees, mut sq_err, mut samples) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut final_sq_err, mut final_var, mut dr_final_sq_err) = (0.0, 0.0, 0.0);
    for run in 0..runs {
        let streams = mission.child(run);
        let (init, dr_noise, range_noise) = (streams.child(0), streams.child(1), streams.child(2));
        let heading_rad = 0.7 * run as f64;
        let true_velocity_mps = 1.5 * Vec2::new(heading_rad.cos(), heading_rad.sin());
        let mut truth_m = Vec2::new(100.0, -50.0);
        let start_m = truth_m + SIGMA0_M * Vec2::new(init.normal(0), init.normal(1));
        let mut ekf = RangeEkf::new(start_m, SIGMA0_M, 0.0, f64::INFINITY);
        let mut dr = ekf.clone();
        let phase_rad = init.uniform(2) * std::f64::consts::TAU;
        for k in 1..=steps {
            let t_s = k as f64 * TAU_S;
            truth_m += true_velocity_mps * TAU_S;
            let measured_mps = true_velocity_mps
                + velocity_sigma_mps
                    * Vec2::new(dr_noise.normal(2 * k), dr_noise.normal(2 * k + 1));
            ekf.predict(t_s, measured_mps, ALPHA_M2_PER_S).unwrap();
            dr.predict(t_s, measured_mps, ALPHA_M2_PER_S).unwrap();

            let angle_rad = phase_rad + omega_rad_per_s * t_s;
            let beacon_m = truth_m + CIRCLE_M * Vec2::new(angle_rad.cos(), angle_rad.sin());
            let range_m = (truth_m - beacon_m).norm() + RANGE_SIGMA_M * range_noise.normal(k);
            match ekf.update_range(beacon_m, range_m, RANGE_SIGMA_M).unwrap() {
                RangeOutcome::Accepted { nis: n, .. } => nis += n,
                RangeOutcome::Rejected { .. } => panic!("the gate is disabled"),
            }

            let e = truth_m - ekf.position_m();
            ekf_nees += nees(e, ekf.covariance_m2());
            dr_nees += nees(truth_m - dr.position_m(), dr.covariance_m2());
            sq_err += e.norm_squared();
            samples += 1.0;
            if k == steps {
                final_sq_err += e.norm_squared();
                final_var += ekf.covariance_m2().trace();
                dr_final_sq_err += (truth_m - dr.position_m()).norm_squared();
            }
        }
        assert_eq!(ekf.ranges_accepted() as u64, steps);
    }
    let n = runs as f64;
    MonteCarlo {
        ekf_mean_nees: ekf_nees / samples,
        mean_nis: nis / samples,
        dr_mean_nees: dr_nees / samples,
        ekf_rms_m: (sq_err / samples).sqrt(),
        ekf_final_rms_per_axis_m: (final_sq_err / (2.0 * n)).sqrt(),
        ekf_final_sigma_m: (final_var / n).sqrt(),
        dr_final_rms_per_axis_m: (dr_final_sq_err / (2.0 * n)).sqrt(),
    }
}

#[test]
fn filter_is_consistent_in_a_seeded_monte_carlo() {
    let mc = monte_carlo(200, 720);
    println!(
        "mean NEES {:.3} (DR only {:.3}), mean NIS {:.3}; RMS radial error {:.3} m, final per axis \
         {:.3} m (reported σ {:.3} m); DR-only final per axis {:.2} m",
        mc.ekf_mean_nees,
        mc.dr_mean_nees,
        mc.mean_nis,
        mc.ekf_rms_m,
        mc.ekf_final_rms_per_axis_m,
        mc.ekf_final_sigma_m,
        mc.dr_final_rms_per_axis_m
    );
    assert!(
        (1.5..=2.5).contains(&mc.ekf_mean_nees),
        "mean NEES {}",
        mc.ekf_mean_nees
    );
    assert!(
        (0.8..=1.2).contains(&mc.mean_nis),
        "mean NIS {}",
        mc.mean_nis
    );
    // The simulation's dead reckoning matches the model: NEES ≈ 2, and ≈ sqrt(1 + 0.1 × 7200) ≈ 26.9 m
    // per axis after 2 h (σ of the RMS estimate over 400 axis samples ≈ 3.5 %).
    assert!(
        (1.5..=2.5).contains(&mc.dr_mean_nees),
        "DR mean NEES {}",
        mc.dr_mean_nees
    );
    let dr_model_m = (1.0f64 + 0.1 * 7200.0).sqrt();
    assert!(
        (mc.dr_final_rms_per_axis_m - dr_model_m).abs() < 0.15 * dr_model_m,
        "DR-only final error {} m per axis, model {dr_model_m} m",
        mc.dr_final_rms_per_axis_m
    );
    assert!(mc.ekf_rms_m < 5.0, "EKF RMS error {} m", mc.ekf_rms_m);
    assert!(
        mc.ekf_final_rms_per_axis_m < dr_model_m / 5.0,
        "EKF final error {} m per axis",
        mc.ekf_final_rms_per_axis_m
    );
}

#[test]
fn monte_carlo_is_reproducible() {
    let a = monte_carlo(3, 50);
    let b = monte_carlo(3, 50);
    assert_eq!(a.ekf_mean_nees.to_bits(), b.ekf_mean_nees.to_bits());
    assert_eq!(a.ekf_rms_m.to_bits(), b.ekf_rms_m.to_bits());
}
