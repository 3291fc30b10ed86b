//! The codec gate's contract: round trips for every message type (property tests), and clear errors
//! for empty payloads, other versions, malformed bodies, truncation and trailing bytes; acoustic frames
//! within their modem's frame size whatever their values.

use proptest::prelude::*;
use wire::acoustic::{
    self, AcousticFrame, BeaconPing, ErrorReport, MAX_PING_BYTES, MAX_REPORT_BYTES,
};
use wire::channel::Reception;
use wire::nav::Estimate;
use wire::sim::{Grant, Ready};
use wire::vehicle::DeadReckoning;
use wire::{decode, encode, DecodeError, Header, WIRE_VERSION};

fn ping() -> impl Strategy<Value = BeaconPing> {
    (
        any::<u8>(),
        any::<u16>(),
        any::<u64>(),
        any::<[i32; 2]>(),
        any::<[i16; 2]>(),
    )
        .prop_map(
            |(beacon, seq, tx_time_us, position_cm, velocity_cm_s)| BeaconPing {
                beacon,
                seq,
                tx_time_us,
                position_cm,
                velocity_cm_s,
            },
        )
}

fn report() -> impl Strategy<Value = ErrorReport> {
    (
        any::<u8>(),
        any::<u16>(),
        any::<u64>(),
        any::<[i32; 2]>(),
        any::<u32>(),
        any::<u32>(),
        any::<u16>(),
    )
        .prop_map(
            |(auv, seq, time_us, position_cm, minor_sigma_cm, major_sigma_cm, minor_axis_angle)| {
                ErrorReport {
                    auv,
                    seq,
                    time_us,
                    position_cm,
                    minor_sigma_cm,
                    major_sigma_cm,
                    minor_axis_angle,
                }
            },
        )
}

fn header() -> impl Strategy<Value = Header> {
    (any::<u64>(), any::<u64>()).prop_map(|(t_ns, seq)| Header { t_ns, seq })
}

proptest! {
    #![proptest_config(test_support::proptest_config(512))]

    #[test]
    fn pings_round_trip_within_a_micro_modem_frame(p in ping()) {
        let frame = AcousticFrame::Ping(p);
        let bytes = encode(&frame);
        prop_assert!(bytes.len() <= MAX_PING_BYTES, "{} bytes", bytes.len());
        prop_assert_eq!(decode::<AcousticFrame>(&bytes).unwrap(), frame);
    }

    #[test]
    fn reports_round_trip_within_an_instant_message(r in report()) {
        let frame = AcousticFrame::Report(r);
        let bytes = encode(&frame);
        prop_assert!(bytes.len() <= MAX_REPORT_BYTES, "{} bytes", bytes.len());
        prop_assert_eq!(decode::<AcousticFrame>(&bytes).unwrap(), frame);
    }

    #[test]
    fn bus_messages_round_trip(h in header(), from in any::<u8>(), arrival in any::<u64>(),
                               frame in prop::collection::vec(any::<u8>(), 0..80),
                               v in any::<[f64; 2]>(), cov in any::<[f64; 3]>(), n in any::<(u32, u32)>()) {
        let rx = Reception { header: h, from, arrival_ns: arrival, frame };
        prop_assert_eq!(decode::<Reception>(&encode(&rx)).unwrap(), rx);
        // f64 fields keep their bits (NaN included), so compare encodings of the decoded value.
        let dr = DeadReckoning { header: h, interval_s: v[0], velocity_mps: v };
        let back = decode::<DeadReckoning>(&encode(&dr)).unwrap();
        prop_assert_eq!(encode(&back), encode(&dr));
        let est = Estimate { header: h, position_m: v, covariance_m2: cov, ranges_accepted: n.0, ranges_rejected: n.1 };
        let back = decode::<Estimate>(&encode(&est)).unwrap();
        prop_assert_eq!(encode(&back), encode(&est));
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic(r in report()) {
        let bytes = encode(&AcousticFrame::Report(r));
        for len in 0..bytes.len() {
            prop_assert!(decode::<AcousticFrame>(&bytes[..len]).is_err());
        }
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..100)) {
        let _ = decode::<AcousticFrame>(&bytes);
        let _ = decode::<Ready>(&bytes);
        let _ = decode::<Grant>(&bytes);
    }
}

#[test]
fn errors_name_the_message_and_what_was_expected() {
    let frame = AcousticFrame::Ping(BeaconPing {
        beacon: 0,
        seq: 1,
        tx_time_us: 10,
        position_cm: [1, 2],
        velocity_cm_s: [3, -4],
    });
    let mut bytes = encode(&frame);

    assert_eq!(
        decode::<AcousticFrame>(&[]),
        Err(DecodeError::Empty {
            message: "AcousticFrame"
        })
    );

    bytes[0] = WIRE_VERSION + 1;
    let err = decode::<AcousticFrame>(&bytes).unwrap_err();
    assert_eq!(
        err,
        DecodeError::Version {
            message: "AcousticFrame",
            found: WIRE_VERSION + 1,
            expected: WIRE_VERSION
        }
    );
    assert!(
        err.to_string()
            .contains(&format!("version {}", WIRE_VERSION + 1)),
        "{err}"
    );
    assert!(
        err.to_string().contains(&format!("version {WIRE_VERSION}")),
        "{err}"
    );
    bytes[0] = WIRE_VERSION;

    bytes.push(0);
    let err = decode::<AcousticFrame>(&bytes).unwrap_err();
    assert_eq!(
        err,
        DecodeError::Trailing {
            message: "AcousticFrame",
            extra: 1
        }
    );
    assert!(err.to_string().contains("1 trailing byte"), "{err}");

    // Enum discriminant 7 does not exist.
    let err = decode::<AcousticFrame>(&[WIRE_VERSION, 7, 0]).unwrap_err();
    assert!(
        matches!(
            err,
            DecodeError::Malformed {
                message: "AcousticFrame",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn the_largest_values_still_fit_the_modem_frames() {
    let ping = AcousticFrame::Ping(BeaconPing {
        beacon: u8::MAX,
        seq: u16::MAX,
        tx_time_us: u64::MAX,
        position_cm: [i32::MIN, i32::MIN],
        velocity_cm_s: [i16::MIN, i16::MIN],
    });
    assert!(
        encode(&ping).len() <= MAX_PING_BYTES,
        "{}",
        encode(&ping).len()
    );
    let report = AcousticFrame::Report(ErrorReport {
        auv: u8::MAX,
        seq: u16::MAX,
        time_us: u64::MAX,
        position_cm: [i32::MIN, i32::MIN],
        minor_sigma_cm: u32::MAX,
        major_sigma_cm: u32::MAX,
        minor_axis_angle: u16::MAX,
    });
    assert!(
        encode(&report).len() <= MAX_REPORT_BYTES,
        "{}",
        encode(&report).len()
    );
}

#[test]
fn quantisation_round_trips_within_half_a_unit() {
    for m in [-12_345.678, -0.004, 0.0, 0.006, 98_765.432_1] {
        assert!(
            (acoustic::m_from_cm(acoustic::cm_from_m(m)) - m).abs() <= 0.005 + 1e-12,
            "{m}"
        );
    }
    assert_eq!(
        acoustic::cm_from_m(1e12),
        i32::MAX,
        "saturates instead of wrapping"
    );
    for s in [0.0, 1.5, 7_199.999_999_4] {
        assert!(
            (acoustic::s_from_us(acoustic::us_from_s(s)) - s).abs() <= 0.5e-6 + 1e-12,
            "{s}"
        );
    }
    let step = std::f64::consts::TAU / 65536.0;
    for rad in [-3.0, -0.1, 0.0, 1.0, 3.0, 6.2] {
        let back = acoustic::rad_from_angle(acoustic::angle_from_rad(rad));
        let diff = (back - rad).rem_euclid(std::f64::consts::TAU);
        assert!(
            diff.min(std::f64::consts::TAU - diff) <= step / 2.0 + 1e-12,
            "{rad} -> {back}"
        );
    }
    assert!(
        acoustic::sigma_cm_from_m(1.001) == 101,
        "sigmas round up, never understating"
    );
}

/// The bound `wire::auth` states: within ±167 km of the origin (2^24 cm), under 81 m/s and 51 days
/// (2^42 µs), a sealed ping fits a Micro-Modem rate-0 frame, whatever the sequence number.
#[test]
fn a_sealed_ping_fits_a_micro_modem_frame_within_the_stated_bounds() {
    let key = wire::auth::FrameKey::new(&[9; wire::auth::KEY_BYTES]);
    let p = (1 << 24) - 1;
    let v = 8191;
    let ping = AcousticFrame::Ping(BeaconPing {
        beacon: u8::MAX,
        seq: u16::MAX,
        tx_time_us: (1 << 42) - 1,
        position_cm: [-p, -p],
        velocity_cm_s: [-v, -v],
    });
    let sealed = key.seal(u8::MAX, encode(&ping));
    assert!(sealed.len() <= MAX_PING_BYTES, "{} bytes", sealed.len());
}
