//! The localizer's estimator, driven without a bus: dead reckoning, ranges fused at their arrival and
//! corrected when the interval's velocity arrives, error reports, bad input, and a whole mission's worth
//! of pings from a beacon circling the AUV.

use navcore::ekf::{RangeEkf, RangeOutcome};
use navcore::mission::Mission;
use navcore::rng::RandomStream;
use navcore::Vec2;
use survey_auv_localizer::{Heard, Input, Localizer, LocalizerError, Publication, GATE_NIS};
use wire::acoustic::{self, AcousticFrame, BeaconPing, ErrorReport, MAX_REPORT_BYTES};
use wire::channel::Reception;
use wire::nav::Estimate;
use wire::vehicle::DeadReckoning;
use wire::{ns_from_s, Header};

/// Two AUVs; the second, `auv2`, starts at (10, 20) m. α = 0.1 m²/s, ε0 = 1 m, σ = 1 m, c = 1500 m/s.
const MISSION: &str = r#"
name = "loc-test"
seed = 7
[model]
tau_s = 10.0
steps = 720
range_sigma_m = 1.0
alpha_m2_per_s = 0.1
initial_error_m = 1.0
[beacon]
start_m = [100.0, 100.0]
[channel]
sound_speed_mps = 1500.0
[[auv]]
id = "auv1"
lawnmower = { origin_m = [0.0, 0.0], leg_m = 500.0, spacing_m = 40.0, legs = 13 }
[[auv]]
id = "auv2"
waypoints_m = [[10.0, 20.0], [1000.0, 20.0]]
"#;

const TAU_S: f64 = 10.0;
const ALPHA: f64 = 0.1;
const C_MPS: f64 = 1500.0;
const START_M: Vec2 = Vec2::new(10.0, 20.0);

fn mission() -> Mission {
    Mission::parse(MISSION, "loc-test").expect("the test mission is valid")
}

fn auv2() -> Localizer {
    Localizer::new(&mission(), "auv2").expect("auv2 is in the mission")
}

fn dr(k: u64, velocity_mps: Vec2) -> DeadReckoning {
    DeadReckoning {
        header: Header {
            t_ns: ns_from_s(k as f64 * TAU_S),
            seq: k,
        },
        interval_s: TAU_S,
        velocity_mps: [velocity_mps.x, velocity_mps.y],
    }
}

/// A ping sent at `tx_s` from `beacon_m` (quantised to cm, as the frame carries it), arriving at
/// `arrival_s`, from a beacon that stands still.
fn ping(seq: u16, tx_s: f64, beacon_m: Vec2, arrival_s: f64) -> Reception {
    beacon_ping(seq, tx_s, beacon_m, [0, 0], arrival_s)
}

fn position(e: &Estimate) -> Vec2 {
    Vec2::new(e.position_m[0], e.position_m[1])
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// The EKF range update written out by hand for P = [[a, b], [b, c]]: returns the mean's shift K y and
/// the new covariance (a, b, c).
fn hand_update(
    p: (f64, f64, f64),
    x: Vec2,
    beacon: Vec2,
    z: f64,
    sigma: f64,
) -> (Vec2, (f64, f64, f64)) {
    let (a, b, c) = p;
    let d = x - beacon;
    let r = (d.x * d.x + d.y * d.y).sqrt();
    let (hx, hy) = (d.x / r, d.y / r);
    // P h and S = hᵀ P h + σ².
    let (phx, phy) = (a * hx + b * hy, b * hx + c * hy);
    let s = hx * phx + hy * phy + sigma * sigma;
    let (kx, ky) = (phx / s, phy / s);
    let y = z - r;
    // (I − K hᵀ) P, symmetric in exact arithmetic: P − (P h)(P h)ᵀ / S.
    let p_new = (a - phx * phx / s, b - phx * phy / s, c - phy * phy / s);
    (Vec2::new(kx * y, ky * y), p_new)
}

#[test]
fn unknown_auv_is_an_error_naming_it() {
    let err = Localizer::new(&mission(), "auv9").unwrap_err();
    assert!(matches!(&err, LocalizerError::UnknownAuv { auv, .. } if auv == "auv9"));
    let message = err.to_string();
    assert!(
        message.contains("auv9") && message.contains("auv1"),
        "{message}"
    );
    assert_eq!(Localizer::new(&mission(), "auv1").unwrap().address(), 1);
    assert_eq!(auv2().address(), 2);
}

#[test]
fn constant_velocity_follows_dead_reckoning_and_grows_alpha_per_second() {
    let mut loc = auv2();
    let v = Vec2::new(1.5, -0.25);
    for k in 1..=100u64 {
        let e = loc.on_dead_reckoning(&dr(k, v)).unwrap();
        let t_s = k as f64 * TAU_S;
        assert_eq!(
            e.header,
            Header {
                t_ns: ns_from_s(t_s),
                seq: k - 1
            }
        );
        let expected = START_M + v * t_s;
        assert!((position(&e) - expected).norm() < 1e-9, "k {k}: {e:?}");
        let variance = 1.0 + ALPHA * t_s;
        assert!(close(e.covariance_m2[0], variance, 1e-9), "k {k}: {e:?}");
        assert!(close(e.covariance_m2[2], variance, 1e-9), "k {k}: {e:?}");
        assert_eq!(e.covariance_m2[1], 0.0);
        assert_eq!((e.ranges_accepted, e.ranges_rejected), (0, 0));
    }
}

#[test]
fn ranges_are_fused_at_arrival_and_the_mean_ends_on_exact_dead_reckoning_plus_the_updates() {
    let sigma = 1.0;
    let v0 = Vec2::new(1.0, 0.0);
    let v1 = Vec2::new(0.5, 0.8);
    let mut loc = auv2();

    // Range A, in the first interval (no DR yet: the filter predicts with zero velocity). Sent at 4 s,
    // arriving at 4.2 s: 300 m, from a beacon 302 m east of the start.
    let beacon_a = START_M + Vec2::new(302.0, 0.0);
    let a = loc
        .on_reception(&ping(0, 4.0, beacon_a, 4.2))
        .unwrap()
        .unwrap()
        .fused()
        .unwrap();
    assert_eq!(
        a.estimate.header,
        Header {
            t_ns: 4_200_000_000,
            seq: 0
        }
    );
    assert!(close(a.fix.range_m, 300.0, 1e-9), "{:?}", a.fix);
    assert_eq!(a.fix.beacon_m, beacon_a);
    let p_a = 1.0 + ALPHA * 4.2;
    let (shift_a, p_after_a) = hand_update((p_a, 0.0, p_a), START_M, beacon_a, 300.0, sigma);
    assert!(matches!(a.fix.outcome, RangeOutcome::Accepted { .. }));
    assert!((position(&a.estimate) - (START_M + shift_a)).norm() < 1e-9);
    assert!((shift_a - Vec2::new(2.0 * p_a / (p_a + 1.0), 0.0)).norm() < 1e-12);

    // The first interval's DR: the 4.2 s already predicted at zero velocity are made up.
    let e1 = loc.on_dead_reckoning(&dr(1, v0)).unwrap();
    assert!((position(&e1) - (START_M + v0 * 10.0 + shift_a)).norm() < 1e-9);

    // Range B, in the second interval (predicted with v0), from a beacon off to the north-east.
    let x_b = START_M + v0 * 13.5 + shift_a;
    let beacon_b = Vec2::new(290.0, 290.25);
    let z_b = C_MPS * 0.25; // sent at 13.25 s, arriving at 13.5 s
    let b = loc
        .on_reception(&ping(1, 13.25, beacon_b, 13.5))
        .unwrap()
        .unwrap()
        .fused()
        .unwrap();
    assert_eq!(
        b.estimate.header,
        Header {
            t_ns: 13_500_000_000,
            seq: 2
        }
    );
    let grow = ALPHA * (13.5 - 4.2);
    let p_b = (p_after_a.0 + grow, p_after_a.1, p_after_a.2 + grow);
    let (shift_b, p_after_b) = hand_update(p_b, x_b, beacon_b, z_b, sigma);
    assert!(matches!(b.fix.outcome, RangeOutcome::Accepted { .. }));
    assert!(
        shift_b.norm() > 0.1,
        "the test should move the mean: {shift_b:?}"
    );
    assert!((position(&b.estimate) - (x_b + shift_b)).norm() < 1e-9);

    // The second interval's DR: exact dead reckoning plus both updates.
    let e2 = loc.on_dead_reckoning(&dr(2, v1)).unwrap();
    let exact = START_M + v0 * 10.0 + v1 * 10.0 + shift_a + shift_b;
    assert!((position(&e2) - exact).norm() < 1e-9, "{e2:?} vs {exact:?}");
    let grow = ALPHA * (20.0 - 13.5);
    let expected_p = [p_after_b.0 + grow, p_after_b.1, p_after_b.2 + grow];
    for (got, want) in e2.covariance_m2.iter().zip(expected_p) {
        assert!(close(*got, want, 1e-9), "{e2:?} vs {expected_p:?}");
    }
    assert_eq!((e2.ranges_accepted, e2.ranges_rejected), (2, 0));
    assert_eq!(
        e2.header,
        Header {
            t_ns: 20_000_000_000,
            seq: 3
        }
    );

    // The same with a second RangeEkf fed what the localizer's filter saw (velocities as used, then the
    // correction): the covariance, and the mean up to the corrections.
    let mut reference = RangeEkf::new(START_M, 1.0, 0.0, GATE_NIS);
    reference.predict(4.2, Vec2::zeros(), ALPHA).unwrap();
    reference.update_range(beacon_a, 300.0, sigma).unwrap();
    reference.predict(10.0, v0, ALPHA).unwrap();
    reference.predict(13.5, v0, ALPHA).unwrap();
    reference
        .update_range(beacon_b - v0 * 4.2, z_b, sigma)
        .unwrap();
    reference.predict(20.0, v1, ALPHA).unwrap();
    let corrections = v0 * 4.2 + (v1 - v0) * 3.5;
    assert!((reference.position_m() + corrections - position(&e2)).norm() < 1e-9);
    assert!((reference.covariance_m2() - loc.ekf().covariance_m2()).norm() < 1e-12);
}

#[test]
fn the_report_fits_the_modem_and_decodes_back_to_the_estimate() {
    let mut loc = auv2();
    loc.on_dead_reckoning(&dr(1, Vec2::new(1.5, 0.0))).unwrap();
    let rx = ping(1, 10.0, Vec2::new(205.0, 261.0), 10.2);
    let out = loc.on_reception(&rx).unwrap().unwrap().fused().unwrap();
    assert!(matches!(out.fix.outcome, RangeOutcome::Accepted { .. }));

    let frame = &out.transmit.frame;
    assert!(frame.len() <= MAX_REPORT_BYTES, "{} bytes", frame.len());
    assert_eq!(out.transmit.from, 2);
    assert_eq!(
        out.transmit.header,
        Header {
            t_ns: rx.header.t_ns,
            seq: 0
        }
    );
    let report = match wire::decode::<AcousticFrame>(frame).unwrap() {
        AcousticFrame::Report(r) => r,
        other => panic!("expected a report, got {other:?}"),
    };
    assert_eq!(report, out.report);
    assert_eq!((report.auv, report.seq, report.time_us), (2, 0, 10_200_000));

    // Position to the centimetre.
    let e = &out.estimate;
    for axis in 0..2 {
        let m = acoustic::m_from_cm(report.position_cm[axis]);
        assert!(
            close(m, e.position_m[axis], 0.005 + 1e-12),
            "{report:?} vs {e:?}"
        );
    }
    // The ellipse: σ rounded up by less than a centimetre, the direction to 1/65536 of a turn; and
    // the covariance it rebuilds is the estimate's to that precision.
    let (minor_m, major_m, dir_rad) = loc.ekf().ellipse();
    assert!(minor_m < major_m, "the range should flatten the ellipse");
    let minor = f64::from(report.minor_sigma_cm) / 100.0;
    let major = f64::from(report.major_sigma_cm) / 100.0;
    assert!(
        minor >= minor_m && minor < minor_m + 0.01,
        "{minor} vs {minor_m}"
    );
    assert!(
        major >= major_m && major < major_m + 0.01,
        "{major} vs {major_m}"
    );
    let angle = acoustic::rad_from_angle(report.minor_axis_angle);
    let turn_diff = ((angle - dir_rad) / std::f64::consts::TAU).rem_euclid(1.0);
    assert!(
        turn_diff.min(1.0 - turn_diff) <= 0.5 / 65536.0 + 1e-12,
        "{angle} vs {dir_rad}"
    );
    let (s, c) = angle.sin_cos();
    let rebuilt = [
        minor * minor * c * c + major * major * s * s,
        (minor * minor - major * major) * s * c,
        minor * minor * s * s + major * major * c * c,
    ];
    for (got, want) in rebuilt.iter().zip(e.covariance_m2) {
        assert!(
            close(*got, want, 0.1),
            "{rebuilt:?} vs {:?}",
            e.covariance_m2
        );
    }

    // The largest report there can be still fits.
    let worst = ErrorReport {
        auv: u8::MAX,
        seq: u16::MAX,
        time_us: u64::MAX,
        position_cm: [i32::MIN, i32::MIN],
        minor_sigma_cm: u32::MAX,
        major_sigma_cm: u32::MAX,
        minor_axis_angle: u16::MAX,
    };
    assert!(wire::encode(&AcousticFrame::Report(worst)).len() <= MAX_REPORT_BYTES);
}

#[test]
fn a_garbage_frame_is_an_error_naming_the_sender_and_reports_are_ignored() {
    let mut loc = auv2();
    let before = (loc.clone(), loc.digest());
    let mut rx = ping(0, 0.0, Vec2::new(200.0, 300.0), 0.2);
    rx.from = 7;
    rx.frame = vec![wire::WIRE_VERSION, 0xff, 0xff, 0xff];
    let err = loc.on_reception(&rx).unwrap_err();
    assert!(
        matches!(err, LocalizerError::Frame { from: 7, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("modem address 7"), "{err}");
    rx.frame.clear();
    assert!(matches!(
        loc.on_reception(&rx),
        Err(LocalizerError::Frame { from: 7, .. })
    ));

    // Another AUV's report is not for us.
    rx.from = 1;
    rx.frame = wire::encode(&AcousticFrame::Report(ErrorReport {
        auv: 1,
        seq: 0,
        time_us: 0,
        position_cm: [0, 0],
        minor_sigma_cm: 100,
        major_sigma_cm: 100,
        minor_axis_angle: 0,
    }));
    assert_eq!(loc.on_reception(&rx), Ok(None));
    assert_eq!((loc.clone(), loc.digest()), before);
}

#[test]
fn out_of_contract_dead_reckoning_is_an_error() {
    let mut loc = auv2();
    // An interval that starts before 0 (it overlaps what the filter already dead-reckoned).
    let mut first = dr(1, Vec2::new(1.0, 0.0));
    first.interval_s = 15.0;
    assert!(matches!(
        loc.on_dead_reckoning(&first),
        Err(LocalizerError::DeadReckoningInterval { .. })
    ));
    // A non-finite velocity: the filter's error, with the context.
    let err = loc
        .on_dead_reckoning(&dr(1, Vec2::new(f64::NAN, 0.0)))
        .unwrap_err();
    assert!(matches!(err, LocalizerError::Ekf { .. }), "{err:?}");
    assert!(
        err.to_string()
            .contains("dead reckoning ending at t = 10 s"),
        "{err}"
    );
    // The state is untouched: the proper first DR still works.
    loc.on_dead_reckoning(&dr(1, Vec2::new(1.0, 0.0))).unwrap();
    // The same interval again overlaps.
    assert!(loc.on_dead_reckoning(&dr(1, Vec2::new(1.0, 0.0))).is_err());
}

#[test]
fn a_gap_in_dead_reckoning_is_bridged_along_the_planned_path_with_more_uncertainty() {
    // On the wall clock DR messages can be lost (a partition): the next one starts later than the last
    // one ended. auv2 plans 1.5 m/s due east from (10, 20).
    let v = Vec2::new(1.0, 0.5);
    let mut gapped = auv2();
    gapped.on_dead_reckoning(&dr(1, v)).unwrap();
    let before = gapped.ekf().position_m();
    let sigma_before = gapped.ekf().sigma_m();
    // 10..30 s lost; the interval 30..40 s arrives.
    let after = gapped.on_dead_reckoning(&dr(4, v)).unwrap();
    let planned_gap = Vec2::new(1.5 * 20.0, 0.0);
    assert!(
        (position(&after) - (before + planned_gap + v * TAU_S)).norm() < 1e-6,
        "{:?}",
        position(&after)
    );
    // Each axis's variance grew by α per second and by (0.1 × 1.5 m/s × 20 s)² for the gap.
    let expected_var = sigma_before.powi(2) / 2.0 + ALPHA * 30.0 + (0.1 * 1.5 * 20.0f64).powi(2);
    assert!(
        (after.covariance_m2[0] - expected_var).abs() < 1e-6,
        "{} vs {expected_var}",
        after.covariance_m2[0]
    );
    // The late message, arriving after all, is refused: it would count its interval twice.
    assert!(matches!(
        gapped.on_dead_reckoning(&dr(2, v)),
        Err(LocalizerError::DeadReckoningInterval { .. })
    ));
}

#[test]
fn a_range_after_a_long_gap_is_weighed_against_the_planned_path_not_gated_out() {
    // The last DR said 0.5 m/s; then nothing for three periods (a partition) while the AUV went on at its
    // planned 1.5 m/s. The first range after the gap is 30 m from where dead reckoning alone would put
    // it: carried along the plan with the gap's uncertainty, it is used, not taken for an outlier.
    let mut loc = auv2();
    loc.on_dead_reckoning(&dr(1, Vec2::new(0.5, 0.0))).unwrap();
    let truth = Vec2::new(10.0 + 0.5 * 10.0 + 1.5 * 31.0, 20.0);
    let beacon = Vec2::new(300.0, 40.0);
    let arrival_s = 41.0;
    let tx_s = arrival_s - (truth - beacon).norm() / C_MPS;
    let out = loc
        .on_reception(&ping(3, tx_s, beacon, arrival_s))
        .unwrap()
        .unwrap()
        .fused()
        .unwrap();
    assert!(
        matches!(out.fix.outcome, RangeOutcome::Accepted { .. }),
        "{:?}",
        out.fix.outcome
    );
    assert!(
        (position(&out.estimate) - truth).norm() < 5.0,
        "{:?}",
        position(&out.estimate)
    );
    // The interval whose message comes next (40..50 s) began before the range: it is taken.
    loc.on_dead_reckoning(&dr(5, Vec2::new(1.5, 0.0))).unwrap();
}

#[test]
fn a_resumed_localizer_starts_from_the_estimate_and_takes_the_next_interval() {
    let m = mission();
    let mut first = auv2();
    first
        .on_dead_reckoning(&dr(1, Vec2::new(1.5, 0.0)))
        .unwrap();
    let out = first
        .on_reception(&ping(0, 14.9, Vec2::new(300.0, 40.0), 15.1))
        .unwrap()
        .unwrap()
        .fused()
        .unwrap();
    // The process dies; a new one resumes from the last published estimate (at 15.1 s).
    let mut resumed = Localizer::resume(&m, "auv2", &out.estimate).unwrap();
    assert_eq!(resumed.t_ns(), out.estimate.header.t_ns);
    assert!((resumed.ekf().position_m() - position(&out.estimate)).norm() < 1e-12);
    // The interval 10..20 s began before the estimate: taken from the estimate's time on.
    let next = resumed
        .on_dead_reckoning(&dr(2, Vec2::new(1.5, 0.0)))
        .unwrap();
    let expected = position(&out.estimate) + Vec2::new(1.5, 0.0) * 4.9;
    assert!(
        (position(&next) - expected).norm() < 1e-6,
        "{:?}",
        position(&next)
    );
    let reference = first
        .on_dead_reckoning(&dr(2, Vec2::new(1.5, 0.0)))
        .unwrap();
    assert!((position(&next) - position(&reference)).norm() < 1e-6);
}

#[test]
fn dead_reckoning_that_comes_after_a_later_range_is_folded_in_not_refused() {
    // On the wall clock under load, the DR ending at 20 s can come after a ping that arrived at 20.09 s.
    let (v0, v1) = (Vec2::new(1.0, 0.5), Vec2::new(1.01, 0.49));
    let beacon = Vec2::new(300.0, 40.0);
    let rx = ping(1, 19.9, beacon, 20.09);
    let mut in_order = auv2();
    in_order.on_dead_reckoning(&dr(1, v0)).unwrap();
    in_order.on_dead_reckoning(&dr(2, v1)).unwrap();
    in_order
        .on_reception(&rx)
        .unwrap()
        .unwrap()
        .fused()
        .unwrap();
    let mut late = auv2();
    late.on_dead_reckoning(&dr(1, v0)).unwrap();
    late.on_reception(&rx).unwrap().unwrap().fused().unwrap();
    let folded = late
        .on_dead_reckoning(&dr(2, v1))
        .expect("a late DR is used");
    let reference = in_order.ekf().position_m();
    assert!(
        (position(&folded) - reference).norm() < 0.05,
        "{:?} vs {reference:?}",
        position(&folded)
    );
    // And the next interval continues from there as usual.
    late.on_dead_reckoning(&dr(3, v1)).unwrap();
    in_order.on_dead_reckoning(&dr(3, v1)).unwrap();
    assert!((late.ekf().position_m() - in_order.ekf().position_m()).norm() < 0.05);
}

#[test]
fn step_sorts_its_inbox_by_time_dead_reckoning_first() {
    let v0 = Vec2::new(1.0, 0.5);
    let early = ping(0, 4.0, Vec2::new(310.5, 20.0), 4.2);
    let on_the_boundary = ping(1, 9.9, Vec2::new(20.0, 175.0), 10.0);
    let inbox = vec![
        Input::Reception(on_the_boundary.clone()),
        Input::DeadReckoning(dr(1, v0)),
        Input::Reception(early.clone()),
    ];
    let mut sorted = auv2();
    let publications = sorted.step(inbox).unwrap();

    let mut by_hand = auv2();
    let a = by_hand
        .on_reception(&early)
        .unwrap()
        .unwrap()
        .fused()
        .unwrap();
    let d = by_hand.on_dead_reckoning(&dr(1, v0)).unwrap();
    let b = by_hand
        .on_reception(&on_the_boundary)
        .unwrap()
        .unwrap()
        .fused()
        .unwrap();
    assert_eq!(
        publications,
        vec![
            Publication::Estimate(a.estimate),
            Publication::Transmit(a.transmit),
            Publication::Estimate(d),
            Publication::Estimate(b.estimate),
            Publication::Transmit(b.transmit),
        ]
    );
    assert_eq!(sorted, by_hand);
    assert_eq!(sorted.digest(), by_hand.digest());
    assert_ne!(sorted.digest(), auv2().digest());
}

#[test]
fn a_late_range_is_fused_from_where_the_auv_is_now() {
    // A range that arrived at 9 s but is handled after the DR ending at 10 s (a long modem latency) is
    // the same measurement as the beacon moved by the AUV's motion since then, seen now.
    let v0 = Vec2::new(1.2, -0.4);
    let beacon = Vec2::new(201.0, 257.0);
    let mut loc = auv2();
    loc.on_dead_reckoning(&dr(1, v0)).unwrap();
    let mut rx = ping(0, 8.8, beacon, 9.0);
    rx.header.t_ns = ns_from_s(10.0);
    let out = loc.on_reception(&rx).unwrap().unwrap().fused().unwrap();
    assert_eq!(out.estimate.header.t_ns, ns_from_s(10.0));
    assert_eq!(out.transmit.header.t_ns, ns_from_s(10.0));

    let mut reference = RangeEkf::new(START_M, 1.0, 0.0, GATE_NIS);
    reference.predict(10.0, v0, ALPHA).unwrap();
    reference
        .update_range(beacon + v0 * 1.0, C_MPS * 0.2, 1.0)
        .unwrap();
    assert!(matches!(out.fix.outcome, RangeOutcome::Accepted { .. }));
    assert!((reference.position_m() - position(&out.estimate)).norm() < 1e-9);
}

#[test]
fn ranges_from_a_circling_beacon_keep_the_error_bounded() {
    let mission = mission();
    let path = &mission.auvs[0].path;
    let steps = mission.model.steps as u64;
    let tau = mission.model.tau_s;
    let alpha = mission.model.alpha_m2_per_s;
    let c = mission.channel.sound_speed_mps;
    let sigma_range = mission.model.range_sigma_m;
    let sigma_velocity = (alpha / tau).sqrt();
    let dr_noise = RandomStream::new(mission.seed, "dr-noise");
    let range_noise = RandomStream::new(mission.seed, "range-noise");

    let mut ranged = Localizer::new(&mission, "auv1").unwrap();
    let mut dr_only = Localizer::new(&mission, "auv1").unwrap();
    let (mut sq_ranged, mut sq_dr_only, mut max_ranged, mut sq_sigma) = (0.0, 0.0, 0.0f64, 0.0);
    for k in 0..steps {
        let t0 = k as f64 * tau;
        let t1 = t0 + tau;
        let (p0, p1) = (path.position_at(t0), path.position_at(t1));
        let v_true = (p1 - p0) / tau;

        // The ping at t_k from 500 m away, the beacon going round the AUV once every 72 steps.
        let bearing = std::f64::consts::TAU * k as f64 / 72.0;
        let beacon = p0 + Vec2::new(bearing.cos(), bearing.sin()) * 500.0;
        let beacon_q = Vec2::new(
            acoustic::m_from_cm(acoustic::cm_from_m(beacon.x)),
            acoustic::m_from_cm(acoustic::cm_from_m(beacon.y)),
        );
        let arrival_s = navcore::channel::arrival_time_s(t0, beacon_q, p0, v_true, c)
            + sigma_range * range_noise.normal(k) / c;
        let rx = ping(k as u16, t0, beacon_q, arrival_s);
        let publications = ranged.step(vec![Input::Reception(rx)]).unwrap();
        assert_eq!(publications.len(), 2);

        // The DR of (t_k, t_k+1]: the true mean velocity plus noise of variance α/τ per axis, so that
        // the position error grows by α τ per axis per step.
        let noise =
            Vec2::new(dr_noise.child(0).normal(k), dr_noise.child(1).normal(k)) * sigma_velocity;
        let d = dr(k + 1, v_true + noise);
        let e = ranged.on_dead_reckoning(&d).unwrap();
        let e_dr = dr_only.on_dead_reckoning(&d).unwrap();
        let err = (position(&e) - p1).norm();
        sq_ranged += err * err;
        max_ranged = max_ranged.max(err);
        sq_dr_only += (position(&e_dr) - p1).norm_squared();
        sq_sigma += e.covariance_m2[0] + e.covariance_m2[2];
    }
    let n = steps as f64;
    let rms_ranged = (sq_ranged / n).sqrt();
    let rms_dr_only = (sq_dr_only / n).sqrt();
    let rms_sigma = (sq_sigma / n).sqrt();
    let ekf = ranged.ekf();
    println!(
        "{steps} steps: RMS error {rms_ranged:.2} m (max {max_ranged:.2} m), EKF 1-σ RMS {rms_sigma:.2} m, \
         dead reckoning only {rms_dr_only:.2} m (model sqrt(α T τ) = {:.2} m); ranges {} accepted, {} rejected",
        (alpha * n * tau).sqrt(),
        ekf.ranges_accepted(),
        ekf.ranges_rejected()
    );
    assert!(rms_ranged < 5.0, "RMS error {rms_ranged} m");
    assert!(rms_dr_only > 2.0 * rms_ranged, "DR only {rms_dr_only} m");
    assert!(
        ekf.ranges_rejected() <= steps as u32 / 50,
        "{} rejected",
        ekf.ranges_rejected()
    );
    // The filter's own 1-σ is of the order of its true error (consistency, loosely).
    assert!(rms_sigma > 0.5 * rms_ranged && rms_sigma < 3.0 * rms_ranged.max(1.0));
}

/// The test mission with two-way travel time: the AUVs take turns, auv2 (index 1) after odd pings.
fn twtt_mission() -> Mission {
    let text = MISSION.replace("[channel]", "[ranging]\nmode = \"twtt\"\n[channel]");
    Mission::parse(&text, "loc-test").expect("the test mission with twtt is valid")
}

/// [`ping`] from a beacon moving at `velocity_cm_s`.
fn beacon_ping(
    seq: u16,
    tx_s: f64,
    beacon_m: Vec2,
    velocity_cm_s: [i16; 2],
    arrival_s: f64,
) -> Reception {
    let frame = AcousticFrame::Ping(BeaconPing {
        beacon: 0,
        seq,
        tx_time_us: ns_from_s(tx_s) / 1000,
        position_cm: [
            acoustic::cm_from_m(beacon_m.x),
            acoustic::cm_from_m(beacon_m.y),
        ],
        velocity_cm_s,
    });
    let arrival_ns = ns_from_s(arrival_s);
    Reception {
        header: Header {
            t_ns: arrival_ns,
            seq: u64::from(seq),
        },
        from: 0,
        arrival_ns,
        frame: wire::encode(&frame),
    }
}

fn two_way(auv: u8, ping_seq: u16, travel_s: f64, arrival_s: f64) -> Reception {
    let frame = AcousticFrame::Range(wire::acoustic::TwoWayRange {
        auv,
        beacon: 0,
        ping_seq,
        travel_time_ns: ns_from_s(travel_s),
    });
    let arrival_ns = ns_from_s(arrival_s);
    Reception {
        header: Header {
            t_ns: arrival_ns + 100_000_000,
            seq: 9,
        },
        from: 0,
        arrival_ns,
        frame: wire::encode(&frame),
    }
}

#[test]
fn with_two_way_travel_time_the_auv_interrogates_on_its_turn_and_fuses_where_the_beacon_was() {
    let m = twtt_mission();
    let mut loc = Localizer::new(&m, "auv2").unwrap();
    // Ping 0 is auv1's turn: nothing, and no range from the ping itself (no shared clock).
    let beacon = Vec2::new(600.0, 20.0);
    assert_eq!(
        loc.on_reception(&beacon_ping(0, 0.0, beacon, [150, 0], 0.4)),
        Ok(None)
    );
    assert_eq!(loc.ekf().ranges_accepted(), 0);
    // Ping 1 is auv2's: it asks its modem for a two-way range, when the modem hands the ping over.
    let heard = loc
        .on_reception(&beacon_ping(1, 10.0, beacon, [150, 0], 10.4))
        .unwrap();
    let Some(Heard::Interrogate(tx)) = heard else {
        panic!("expected an interrogation, got {heard:?}")
    };
    assert_eq!(tx.from, 2);
    assert_eq!(tx.header.t_ns, ns_from_s(10.4));
    assert_eq!(
        wire::decode::<AcousticFrame>(&tx.frame).unwrap(),
        AcousticFrame::RangeRequest(wire::acoustic::RangeRequest {
            auv: 2,
            beacon: 0,
            ping_seq: 1
        })
    );
    // The reply arrives 1.2 s after the ping did, with a one-way travel time of 0.39 s: the beacon,
    // at 1.5 m/s east, had moved 1.8 m on from the ping's position when it answered, and the range
    // belongs to the reply's arrival less the travel time.
    let tt = 591.8 / C_MPS;
    let out = loc
        .on_reception(&two_way(2, 1, tt, 11.6))
        .unwrap()
        .unwrap()
        .fused()
        .unwrap();
    assert!(
        (out.fix.beacon_m - Vec2::new(601.8, 20.0)).norm() < 1e-9,
        "{:?}",
        out.fix
    );
    assert!(close(out.fix.range_m, 591.8, 1e-6), "{:?}", out.fix);
    assert_eq!(out.fix.arrival_ns, ns_from_s(11.6) - ns_from_s(tt));
    assert_eq!(loc.ekf().ranges_accepted(), 1);
    assert_eq!(out.transmit.from, 2);
    assert!(matches!(
        wire::decode::<AcousticFrame>(&out.transmit.frame).unwrap(),
        AcousticFrame::Report(ErrorReport { auv: 2, .. })
    ));
    // A second answer to the same interrogation, or an answer for another AUV, is refused by name.
    for (range, what) in [
        (two_way(2, 1, tt, 11.7), "after ping 1"),
        (two_way(1, 1, tt, 11.7), "address 1"),
    ] {
        let err = loc.on_reception(&range).unwrap_err();
        assert!(
            matches!(err, LocalizerError::UnexpectedRange { .. }),
            "{err}"
        );
        assert!(err.to_string().contains(what), "{err}");
    }
    assert_eq!(loc.ekf().ranges_accepted(), 1);
}

#[test]
fn with_two_way_travel_time_the_range_pulls_the_estimate_to_the_true_position() {
    // The AUV is really 2 m north of where it thinks it starts. On its turns a beacon around it at
    // 600 m, running east at 3 m/s, pings from one point and answers the interrogation from 3 m
    // east of it (0.2 s + two travel times later); the range is to where it answered, so taking the
    // ping's position would bias every range by up to 3 m. The AUV's clock is 3.7 s off the
    // mission's: only intervals between its own receptions may enter.
    let m = twtt_mission();
    let mut loc = Localizer::new(&m, "auv2").unwrap();
    let truth = START_M + Vec2::new(0.0, 2.0);
    let tt = 600.0 / C_MPS;
    let offset = 3.7;
    for k in 1..=40u64 {
        loc.on_dead_reckoning(&dr(k, Vec2::zeros())).unwrap();
        let t_s = k as f64 * TAU_S + 0.5;
        let angle = k as f64 * 0.4;
        let answered_at = truth + Vec2::new(angle.cos(), angle.sin()) * 600.0;
        let velocity = Vec2::new(3.0, 0.0);
        let pinged_at = answered_at - velocity * (0.2 + 2.0 * tt);
        let v_cm_s = [
            (velocity.x * 100.0).round() as i16,
            (velocity.y * 100.0).round() as i16,
        ];
        let ping_arrival_s = t_s + tt + offset;
        let heard = loc
            .on_reception(&beacon_ping(
                k as u16,
                t_s,
                pinged_at,
                v_cm_s,
                ping_arrival_s,
            ))
            .unwrap();
        if k % 2 == 0 {
            assert_eq!(heard, None, "ping {k} is auv1's");
            continue;
        }
        assert!(matches!(heard, Some(Heard::Interrogate(_))), "ping {k}");
        let reply_s = ping_arrival_s + 0.2 + 2.0 * tt;
        loc.on_reception(&two_way(2, k as u16, tt, reply_s))
            .unwrap()
            .unwrap()
            .fused()
            .unwrap();
    }
    let p = loc.ekf().position_m();
    assert!((p - truth).norm() < 0.2, "estimate {p:?}, truth {truth:?}");
}

/// The test mission with a frame key (`[security]`; the key's bytes as a loader would have read them).
fn sealed_mission(key: [u8; 32]) -> Mission {
    let text = format!("{MISSION}\n[security]\nframe_key_file = \"frame.key\"\n");
    let mut m = Mission::parse(&text, "loc-test").expect("the sealed test mission is valid");
    m.security.frame_key = Some(navcore::mission::FrameKeyBytes(key));
    m
}

fn sealed(key: &wire::auth::FrameKey, mut rx: Reception) -> Reception {
    rx.frame = key.seal(rx.from, rx.frame);
    rx
}

#[test]
fn with_a_frame_key_only_genuine_fresh_pings_are_fused_and_reports_go_out_sealed() {
    use wire::auth::{FrameKey, FrameRejection};
    let bytes = [3u8; 32];
    let key = FrameKey::new(&bytes);
    let mut loc = Localizer::new(&sealed_mission(bytes), "auv2").unwrap();
    loc.on_dead_reckoning(&dr(1, Vec2::new(1.5, 0.0))).unwrap();
    let beacon = Vec2::new(205.0, 261.0);
    let refused = |loc: &mut Localizer, rx: &Reception| match loc.on_reception(rx) {
        Err(LocalizerError::FrameRejected(why)) => why,
        other => panic!("expected a refused frame, got {other:?}"),
    };

    // Genuine: fused, and the report that answers it is sealed by auv2 (address 2).
    let genuine = sealed(&key, ping(1, 10.0, beacon, 10.2));
    let out = loc
        .on_reception(&genuine)
        .unwrap()
        .unwrap()
        .fused()
        .unwrap();
    let report = key.open(2, &out.transmit.frame).expect("a sealed report");
    assert!(matches!(
        wire::decode::<AcousticFrame>(report).unwrap(),
        AcousticFrame::Report(r) if r == out.report
    ));
    let estimates = loc.digest();

    // The same frame again (recorded and played back): replayed.
    assert!(matches!(
        refused(&mut loc, &genuine),
        FrameRejection::Replayed { seq: 1, .. }
    ));
    // No tag at all (a modem without the key), an altered position, another key, another sender's
    // address: unauthenticated.
    let next = ping(2, 20.0, beacon, 20.2);
    let mut altered = sealed(&key, next.clone());
    altered.frame[8] ^= 0x01;
    let mut readdressed = sealed(&key, next.clone());
    readdressed.from = 1;
    // Bytes that are no frame at all, of a sealed ping's length (what a modem with no key makes up).
    let mut garbage = next.clone();
    garbage.frame = (0..26u8).map(|b| b.wrapping_mul(37) ^ 0xA5).collect();
    assert!(acoustic::decode_frame(&garbage.frame).is_err());
    for forged in [
        next.clone(),
        altered,
        sealed(&FrameKey::new(&[4; 32]), next.clone()),
        readdressed,
        garbage,
    ] {
        assert_eq!(refused(&mut loc, &forged).kind(), "unauthenticated");
    }
    // Genuine but played 30 s late (τ = 10 s, the default window): out of the window.
    let late = sealed(&key, ping(2, 20.0, beacon, 50.2));
    let why = refused(&mut loc, &late);
    assert_eq!(why.kind(), "out_of_window");
    assert!(why.to_string().contains("freshness window"), "{why}");
    // None of them moved the filter, and the genuine ping 2 still passes.
    assert_eq!(loc.digest(), estimates);
    assert!(loc
        .on_reception(&sealed(&key, next))
        .unwrap()
        .unwrap()
        .fused()
        .is_some());

    // Without a key, a sealed ping is refused as a malformed frame (8 trailing bytes).
    assert!(matches!(
        auv2().on_reception(&genuine),
        Err(LocalizerError::Frame { .. })
    ));
}

#[test]
fn the_node_counts_refused_frames_by_kind() {
    use wire::node::{Node, Outbox};
    let bytes = [5u8; 32];
    let key = wire::auth::FrameKey::new(&bytes);
    let mut node =
        survey_auv_localizer::LocalizerNode::new(&sealed_mission(bytes), "auv2").unwrap();
    let genuine = sealed(&key, ping(1, 10.0, Vec2::new(205.0, 261.0), 10.2));
    let mut out = Outbox::default();
    node.step(
        ns_from_s(10.2),
        vec![
            Input::DeadReckoning(dr(1, Vec2::new(1.5, 0.0))),
            Input::Reception(genuine.clone()),
            Input::Reception(genuine),
            Input::Reception(ping(2, 10.0, Vec2::new(205.0, 261.0), 10.3)),
        ],
        &mut out,
    )
    .unwrap();
    let kinds: Vec<_> = out.rejections.iter().map(|r| r.frame_kind).collect();
    assert_eq!(kinds, vec![Some("replayed"), Some("unauthenticated")]);
    assert!(out
        .publications
        .iter()
        .any(|p| p.key.ends_with("acoustic/tx/auv2")));
}

/// A localizer restarted mid-mission (field mode) numbers its reports beyond every one it sent before:
/// a beacon with a frame key would refuse a lower number as a replay, for as many reports as it had
/// sent.
#[test]
fn a_resumed_localizer_numbers_its_reports_beyond_those_it_sent_before() {
    let m = mission();
    let mut first = auv2();
    let mut last = None;
    for k in 1..=30u64 {
        first
            .on_dead_reckoning(&dr(k, Vec2::new(1.5, 0.0)))
            .unwrap();
        let t = k as f64 * TAU_S;
        last = first
            .on_reception(&ping(k as u16, t, Vec2::new(300.0, 40.0), t + 0.1))
            .unwrap()
            .unwrap()
            .fused();
    }
    let last = last.unwrap();
    assert_eq!(last.report.seq, 29, "one report a ping, from 0");
    let mut resumed = Localizer::resume(&m, "auv2", &last.estimate).unwrap();
    resumed
        .on_dead_reckoning(&dr(31, Vec2::new(1.5, 0.0)))
        .unwrap();
    let next = resumed
        .on_reception(&ping(31, 310.0, Vec2::new(300.0, 40.0), 310.1))
        .unwrap()
        .unwrap()
        .fused()
        .unwrap();
    assert!(
        next.report.seq > last.report.seq,
        "{} after {}",
        next.report.seq,
        last.report.seq
    );
}
