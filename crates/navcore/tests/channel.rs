//! Spec-driven tests of the acoustic channel's maths (DESIGN.md section 1, acoustic-channel-emulator):
//! arrival times, the three loss models and the range noise.
//!
//! The statistical tests use fixed seeds, so they are deterministic; their tolerances are several standard
//! deviations of the estimate, worked out beside them, so that a change of seed would not break them.

use navcore::channel::{arrival_time_s, range_error_m, DropoutModel, LinkState};
use navcore::rng::RandomStream;
use navcore::Vec2;

const C_MPS: f64 = 1500.0;

fn stream(name: &str) -> RandomStream {
    RandomStream::new(2010, name)
}

/// The fraction of `frames` frames lost on one link at `range_m`.
fn loss_frequency(model: &DropoutModel, s: &RandomStream, frames: u64, range_m: f64) -> f64 {
    let mut link = LinkState::default();
    let lost = (0..frames)
        .filter(|&f| model.is_lost(s, f, range_m, &mut link))
        .count();
    lost as f64 / frames as f64
}

#[test]
fn arrival_time_for_a_static_receiver_is_range_over_c() {
    let tx = Vec2::new(10.0, -20.0);
    for (rx, t0) in [
        (Vec2::new(310.0, 380.0), 0.0),
        (Vec2::new(-1234.5, 678.9), 3600.0),
        (tx, 12.5),
    ] {
        let t = arrival_time_s(t0, tx, rx, Vec2::zeros(), C_MPS);
        let expected = t0 + (rx - tx).norm() / C_MPS;
        assert!((t - expected).abs() < 1e-12, "{t} != {expected}");
    }
}

#[test]
fn arrival_time_for_a_moving_receiver_solves_the_equation() {
    let tx = Vec2::new(0.0, 0.0);
    let rx = Vec2::new(1000.0, 0.0);
    let t0 = 100.0;
    let static_t = arrival_time_s(t0, tx, rx, Vec2::zeros(), C_MPS);
    let away = Vec2::new(2.0, 0.0);
    let t_away = arrival_time_s(t0, tx, rx, away, C_MPS);
    assert!(t_away > static_t, "moving away must arrive later");
    // Exact for motion along the line of sight: 1000 + 2 Δt = 1500 Δt → Δt = 1000 / 1498.
    assert!((t_away - (t0 + 1000.0 / 1498.0)).abs() < 1e-12);
    let toward = Vec2::new(-2.0, 0.0);
    assert!(arrival_time_s(t0, tx, rx, toward, C_MPS) < static_t);

    for (rx, v) in [
        (rx, away),
        (Vec2::new(300.0, -400.0), Vec2::new(1.5, 1.0)),
        (Vec2::new(-2500.0, 10.0), Vec2::new(0.3, -2.0)),
        (Vec2::new(5.0, 0.0), Vec2::new(0.0, 3.0)),
    ] {
        let t = arrival_time_s(t0, tx, rx, v, C_MPS);
        let dt = t - t0;
        let residual_m = (rx + v * dt - tx).norm() - C_MPS * dt;
        assert!(residual_m.abs() < 1e-9 * C_MPS, "residual {residual_m} m");
        let residual_s = (rx + v * dt - tx).norm() / C_MPS - dt;
        assert!(residual_s.abs() < 1e-9, "residual {residual_s} s");
    }
}

#[test]
fn constant_loss_frequency_is_p() {
    // σ of the frequency over 100 000 frames: sqrt(p (1 − p) / n) ≤ 1.6e-3.
    for p in [0.0, 0.05, 0.2, 0.5, 1.0] {
        let model = DropoutModel::Constant { probability: p };
        assert_eq!(model.mean_loss(500.0), p);
        let f = loss_frequency(&model, &stream("constant"), 100_000, 500.0);
        assert!((f - p).abs() < 0.008, "p {p}: frequency {f}");
    }
}

#[test]
fn range_dependent_loss_at_zero_and_at_max_range() {
    let model = DropoutModel::RangeDependent {
        at_zero: 0.05,
        at_max_range: 0.6,
        exponent: 2.0,
        max_range_m: 2000.0,
    };
    assert!(model.check().is_ok());
    assert_eq!(model.mean_loss(0.0), 0.05);
    assert!((model.mean_loss(2000.0) - 0.6).abs() < 1e-15);
    assert!((model.mean_loss(1000.0) - (0.05 + 0.55 * 0.25)).abs() < 1e-15);
    assert_eq!(
        model.mean_loss(2000.1),
        1.0,
        "beyond max range nothing is heard"
    );
    let s = stream("range-dependent");
    for (r, p) in [(0.0, 0.05), (1000.0, 0.1875), (2000.0, 0.6), (2500.0, 1.0)] {
        let f = loss_frequency(&model, &s, 100_000, r);
        assert!(
            (f - p).abs() < 0.008,
            "range {r}: frequency {f}, expected {p}"
        );
    }
}

#[test]
fn burst_long_run_loss_is_mean_loss() {
    let model = DropoutModel::Burst {
        loss_good: 0.02,
        loss_bad: 0.7,
        mean_burst_frames: 8.0,
        bad_fraction: 0.15,
    };
    assert!(model.check().is_ok());
    let expected = 0.15 * 0.7 + 0.85 * 0.02;
    assert!((model.mean_loss(100.0) - expected).abs() < 1e-12);
    // Bursts make the frequency noisier than independent losses: the variance of the bad-state share over
    // n frames is ≈ π(1−π)(1+ρ)/((1−ρ) n) with ρ = 1 − g − r ≈ 0.85, so σ ≈ 2e-3 on 400 000 frames for
    // the bad share; times loss_bad − loss_good = 0.68, plus the per-frame draws: σ ≈ 1.5e-3.
    let f = loss_frequency(&model, &stream("burst"), 400_000, 100.0);
    assert!(
        (f - expected).abs() < 0.008,
        "frequency {f}, expected {expected}"
    );
}

#[test]
fn burst_mean_loss_run_is_mean_burst_frames() {
    for (mean_burst, bad_fraction) in [(5.0, 0.2), (20.0, 0.3), (1.0, 0.1)] {
        let model = DropoutModel::Burst {
            loss_good: 0.0,
            loss_bad: 1.0,
            mean_burst_frames: mean_burst,
            bad_fraction,
        };
        assert!(model.check().is_ok());
        assert!((model.mean_loss(0.0) - bad_fraction).abs() < 1e-12);
        let s = stream("burst-runs");
        let mut link = LinkState::default();
        let (mut runs, mut lost, mut previous) = (0u64, 0u64, false);
        let frames = 200_000;
        for f in 0..frames {
            let now = model.is_lost(&s, f, 0.0, &mut link);
            assert_eq!(
                now, link.in_burst,
                "with loss 0/1 a loss is exactly the bad state"
            );
            if now {
                lost += 1;
                if !previous {
                    runs += 1;
                }
            }
            previous = now;
        }
        let mean_run = lost as f64 / runs as f64;
        assert!(
            (mean_run - mean_burst).abs() < 0.15 * mean_burst,
            "mean run {mean_run}, expected {mean_burst}"
        );
        let share = lost as f64 / frames as f64;
        assert!(
            (share - bad_fraction).abs() < 0.2 * bad_fraction,
            "bad share {share}"
        );
    }
}

#[test]
fn loss_models_check_their_parameters() {
    assert!(DropoutModel::Constant { probability: 1.2 }.check().is_err());
    assert!(DropoutModel::Constant {
        probability: f64::NAN
    }
    .check()
    .is_err());
    let range = |exponent: f64, max_range_m: f64| DropoutModel::RangeDependent {
        at_zero: 0.0,
        at_max_range: 0.5,
        exponent,
        max_range_m,
    };
    assert!(range(0.0, 1000.0).check().is_err());
    assert!(range(1.0, 0.0).check().is_err());
    let burst = |mean_burst_frames: f64, bad_fraction: f64| DropoutModel::Burst {
        loss_good: 0.0,
        loss_bad: 1.0,
        mean_burst_frames,
        bad_fraction,
    };
    assert!(burst(0.5, 0.1).check().is_err());
    assert!(burst(4.0, 0.8).check().is_ok());
    let err = burst(4.0, 0.81).check().unwrap_err();
    assert_eq!(err.parameter, "bad_fraction");
    assert!(err.to_string().contains("0.81"), "{err}");
    assert!(burst(4.0, 1.0).check().is_err());
}

#[test]
fn range_error_without_outliers_is_gaussian_with_sigma() {
    let s = stream("range-noise");
    let n = 100_000;
    let sigma = 2.5;
    let errors: Vec<f64> = (0..n)
        .map(|f| range_error_m(&s, f, sigma, 0.0, 50.0))
        .collect();
    let mean = errors.iter().sum::<f64>() / n as f64;
    let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    // σ of the mean: 2.5 / sqrt(1e5) ≈ 8e-3; of the std: 2.5 / sqrt(2e5) ≈ 5.6e-3.
    assert!(mean.abs() < 0.04, "mean {mean}");
    assert!((std - sigma).abs() < 0.03, "std {std}");
    assert!(errors.iter().all(|e| e.abs() < 10.0 * sigma));
}

#[test]
fn range_error_outliers_have_frequency_p_and_are_uniform() {
    let s = stream("outliers");
    let n = 100_000;
    let (p, max_m, sigma) = (0.1, 60.0, 1.0);
    // With σ = 1 m, an error beyond 8 m is an outlier (a Gaussian one has probability ~1e-15); an outlier
    // falls within ±8 m with probability 8/60, so the frequency beyond 8 m is p (1 − 8/60).
    let errors: Vec<f64> = (0..n)
        .map(|f| range_error_m(&s, f, sigma, p, max_m))
        .collect();
    assert!(errors.iter().all(|e| e.abs() <= max_m));
    let big = errors.iter().filter(|e| e.abs() > 8.0).count() as f64 / n as f64;
    let expected = p * (1.0 - 8.0 / 60.0);
    assert!(
        (big - expected).abs() < 0.005,
        "frequency {big}, expected {expected}"
    );
    let outliers: Vec<f64> = errors.iter().copied().filter(|e| e.abs() > 8.0).collect();
    let positive = outliers.iter().filter(|&&e| e > 0.0).count() as f64 / outliers.len() as f64;
    assert!(
        (positive - 0.5).abs() < 0.03,
        "share of positive outliers {positive}"
    );
    let mean_abs = outliers.iter().map(|e| e.abs()).sum::<f64>() / outliers.len() as f64;
    assert!(
        (mean_abs - 34.0).abs() < 1.0,
        "mean |outlier| {mean_abs} (uniform on 8..60: 34)"
    );
    // Where no outlier is chosen the Gaussian draw is the one without outliers, so the frames that differ
    // from the outlier-free run are exactly the outliers: their frequency is p (σ ≈ 9.5e-4).
    let replaced = (0..n)
        .filter(|&f| range_error_m(&s, f, sigma, 0.0, max_m) != errors[f as usize])
        .count() as f64
        / n as f64;
    assert!((replaced - p).abs() < 0.005, "outlier frequency {replaced}");
    assert!((0..1000).all(|f| range_error_m(&s, f, sigma, 1.0, max_m).abs() <= max_m));
}

#[test]
fn draws_are_deterministic_and_independent_of_other_links() {
    let base = RandomStream::new(7, "channel");
    let model = DropoutModel::Burst {
        loss_good: 0.1,
        loss_bad: 0.9,
        mean_burst_frames: 4.0,
        bad_fraction: 0.3,
    };
    let run = |link_id: u64| -> Vec<(bool, f64)> {
        let s = base.child(link_id);
        let mut link = LinkState::default();
        (0..2000)
            .map(|f| {
                (
                    model.is_lost(&s, f, 300.0, &mut link),
                    range_error_m(&s, f, 1.0, 0.05, 30.0),
                )
            })
            .collect()
    };
    let a = run(1);
    // Interleaving another link's draws (or none) does not change link 1's results.
    let _ = run(2);
    assert_eq!(a, run(1));
    assert_ne!(a, run(2));
    // Same stream and frame: same answers, call after call.
    let s = base.child(3);
    let constant = DropoutModel::Constant { probability: 0.5 };
    for f in [0, 17, 1_000_000] {
        let mut l1 = LinkState::default();
        let mut l2 = LinkState::default();
        assert_eq!(
            constant.is_lost(&s, f, 10.0, &mut l1),
            constant.is_lost(&s, f, 10.0, &mut l2)
        );
        assert_eq!(
            range_error_m(&s, f, 1.0, 0.1, 20.0).to_bits(),
            range_error_m(&s, f, 1.0, 0.1, 20.0).to_bits()
        );
    }
}
