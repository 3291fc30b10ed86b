//! Golden byte vectors: one fixed value of every message type and its exact encoding. A failure here is a
//! protocol change: bump `WIRE_VERSION` and update the vectors deliberately, never just regenerate them.

use wire::acoustic::{AcousticFrame, BeaconPing, ErrorReport, RangeRequest, TwoWayRange};
use wire::channel::{Reception, Transmit};
use wire::nav::{Estimate, ModelEllipse, PlannedPath, PlannerState};
use wire::node::NodeStatus;
use wire::origin::Origin;
use wire::sim::{Grant, Ready, Stop};
use wire::vehicle::{BeaconCommand, DeadReckoning, NavFix, Truth};
use wire::{decode, encode, Header, Message};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn check<T: Message + PartialEq + std::fmt::Debug>(value: T, golden: &str) {
    let bytes = encode(&value);
    assert_eq!(hex(&bytes), golden, "{} changed its encoding", T::NAME);
    assert_eq!(decode::<T>(&bytes).expect("golden bytes decode"), value);
}

const HEADER: Header = Header {
    t_ns: 7_200_000_000_000,
    seq: 719,
};

#[test]
fn beacon_ping() {
    check(
        AcousticFrame::Ping(BeaconPing {
            beacon: 0,
            seq: 719,
            tx_time_us: 7_190_000_000,
            position_cm: [12_345, -6_789],
            velocity_cm_s: [150, -2],
        }),
        GOLDEN_PING,
    );
}

#[test]
fn two_way_ranging() {
    check(
        AcousticFrame::RangeRequest(RangeRequest {
            auv: 2,
            beacon: 0,
            ping_seq: 719,
        }),
        GOLDEN_RANGE_REQUEST,
    );
    check(
        AcousticFrame::Range(TwoWayRange {
            auv: 2,
            beacon: 0,
            ping_seq: 719,
            travel_time_ns: 412_345_678,
        }),
        GOLDEN_TWO_WAY_RANGE,
    );
}

#[test]
fn error_report() {
    check(
        AcousticFrame::Report(ErrorReport {
            auv: 2,
            seq: 300,
            time_us: 3_000_000_000,
            position_cm: [-50_000, 96_000],
            minor_sigma_cm: 100,
            major_sigma_cm: 412,
            minor_axis_angle: 16_384,
        }),
        GOLDEN_REPORT,
    );
}

#[test]
fn transmit_and_reception() {
    check(
        Transmit {
            header: HEADER,
            from: 1,
            frame: vec![1, 0, 2],
        },
        GOLDEN_TRANSMIT,
    );
    check(
        Reception {
            header: HEADER,
            from: 0,
            arrival_ns: 7_199_900_000_000,
            frame: vec![1, 0, 2],
        },
        GOLDEN_RECEPTION,
    );
}

#[test]
fn vehicle_messages() {
    check(
        DeadReckoning {
            header: HEADER,
            interval_s: 10.0,
            velocity_mps: [1.5, -0.25],
        },
        GOLDEN_DR,
    );
    check(
        NavFix {
            header: HEADER,
            position_m: [100.0, -2.5],
            heading_rad: 0.5,
        },
        GOLDEN_NAVFIX,
    );
    check(
        BeaconCommand {
            header: HEADER,
            step: 719,
            turn_rad: -0.7,
            speed_mps: 1.5,
        },
        GOLDEN_COMMAND,
    );
    check(
        Truth {
            header: HEADER,
            position_m: [1.0, 2.0],
            velocity_mps: [0.0, -1.5],
        },
        GOLDEN_TRUTH,
    );
}

#[test]
fn nav_messages() {
    check(
        Estimate {
            header: HEADER,
            position_m: [10.0, 20.0],
            covariance_m2: [1.0, 0.5, 4.0],
            ranges_accepted: 700,
            ranges_rejected: 3,
        },
        GOLDEN_ESTIMATE,
    );
    check(
        PlannerState {
            header: HEADER,
            step: 719,
            turn_rad: 0.0,
            feasible: true,
            model: vec![ModelEllipse {
                auv: "auv1".into(),
                eps_m: 1.0,
                epsbar_m: 3.5,
                theta_rad: -1.0,
            }],
        },
        GOLDEN_PLANNER_STATE,
    );
    check(
        PlannedPath {
            header: HEADER,
            tau_s: 10.0,
            positions_m: vec![[100.0, 100.0], [115.0, 100.0]],
            turns_rad: vec![-0.7],
        },
        GOLDEN_PLANNED_PATH,
    );
}

#[test]
fn origin_and_status() {
    check(
        Origin {
            sender: "localizer-auv1".into(),
            incarnation: 0x0123_4567_89ab_cdef,
            seq: 300,
        },
        GOLDEN_ORIGIN,
    );
    check(
        NodeStatus {
            header: HEADER,
            member: "a".into(),
            incarnation: 7,
            accepted: 1000,
            rejected: vec![("k".into(), 3)],
            stopped: true,
        },
        GOLDEN_STATUS,
    );
}

#[test]
fn sim_messages() {
    check(
        Grant {
            step: 3,
            t_ns: 30_000_000_000,
            expect: vec![("acoustic/tx/beacon".into(), 3)],
            act: true,
            horizon_ns: None,
            wakers: vec![],
        },
        GOLDEN_GRANT,
    );
    check(
        Grant {
            step: 0,
            t_ns: 0,
            expect: vec![],
            act: true,
            horizon_ns: Some(45_000_000_000),
            wakers: vec!["navstack/m/acoustic/rx/auv1".into()],
        },
        GOLDEN_GRANT_AHEAD,
    );
    check(
        Ready {
            member: "world-sim".into(),
            step: 3,
            next_event_ns: Some(40_000_000_000),
            published: vec![],
            digest: 0xfeed,
            subscriptions: vec![],
            sink: false,
            passive: vec![],
            t_ns: 30_000_000_000,
        },
        GOLDEN_READY,
    );
    check(
        Ready {
            member: "a".into(),
            step: Ready::JOINED,
            next_event_ns: None,
            published: vec![],
            digest: 0,
            subscriptions: vec!["navstack/m/acoustic/rx/auv1".into()],
            sink: true,
            passive: vec![],
            t_ns: 0,
        },
        GOLDEN_READY_JOINED,
    );
    check(
        Ready {
            member: "p".into(),
            step: Ready::JOINED,
            next_event_ns: None,
            published: vec![],
            digest: 0,
            subscriptions: vec!["a/rx".into(), "a/nav".into()],
            sink: false,
            passive: vec!["a/rx".into()],
            t_ns: 0,
        },
        GOLDEN_READY_PASSIVE,
    );
    check(
        Stop {
            completed: true,
            reason: "done".into(),
            steps: 5760,
            digest: 0xfeed,
        },
        GOLDEN_STOP,
    );
}

// Read against postcard's wire format: the version byte 06 (`WIRE_VERSION`; 05 before a grant could
// let a member run ahead and a Ready said when it last acted, 04 before a joining Ready listed its
// passive keys), then e.g. for the ping: 00 (variant Ping),
// 00 (beacon 0), cf05 (seq 719, varint), 80e3bae41a (7 190 000 000 µs, varint), f2c001 (12 345 cm,
// zigzag varint), 896a (−6 789 cm): 15 bytes of the 32 a Micro-Modem frame holds.
const GOLDEN_PING: &str = "060000cf0580e3bae41af2c001896aac0203";
const GOLDEN_RANGE_REQUEST: &str = "06020200cf05";
const GOLDEN_TWO_WAY_RANGE: &str = "06030200cf05cecacfc401";
const GOLDEN_REPORT: &str = "060102ac0280bcc1960b9f8d0680dc0b649c03808001";
const GOLDEN_TRANSMIT: &str = "068080c58bc6d101cf050103010002";
const GOLDEN_RECEPTION: &str = "068080c58bc6d101cf050080beeddbc5d10103010002";
const GOLDEN_DR: &str = "068080c58bc6d101cf050000000000002440000000000000f83f000000000000d0bf";
const GOLDEN_NAVFIX: &str = "068080c58bc6d101cf05000000000000594000000000000004c0000000000000e03f";
const GOLDEN_COMMAND: &str = "068080c58bc6d101cf05cf05666666666666e6bf000000000000f83f";
const GOLDEN_TRUTH: &str =
    "068080c58bc6d101cf05000000000000f03f00000000000000400000000000000000000000000000f8bf";
const GOLDEN_ESTIMATE: &str = "068080c58bc6d101cf0500000000000024400000000000003440000000000000f03f000000000000e03f0000000000001040bc0503";
const GOLDEN_PLANNER_STATE: &str = "068080c58bc6d101cf05cf05000000000000000001010461757631000000000000f03f0000000000000c40000000000000f0bf";
const GOLDEN_PLANNED_PATH: &str =
    "068080c58bc6d101cf05000000000000244002000000000000594000000000000059400000000000c05c40000000000000594001666666666666e6bf";
const GOLDEN_GRANT: &str = "060380d88ee16f011261636f75737469632f74782f626561636f6e03010000";
// A grant letting its member run ahead: step 00, t 00, expect 00 (empty), act 01, horizon 01 (Some)
// 8084d6d1a701 (45 000 000 000 ns, varint), wakers 01 (one: 1b, 27 bytes of the key).
const GOLDEN_GRANT_AHEAD: &str =
    "0600000001018084d6d1a701011b6e6176737461636b2f6d2f61636f75737469632f72782f61757631";
const GOLDEN_READY: &str = "0609776f726c642d73696d030180a0be81950100edfd0300000080d88ee16f";
const GOLDEN_READY_JOINED: &str =
    "060161ffffffffffffffffff01000000011b6e6176737461636b2f6d2f61636f75737469632f72782f61757631010000";
// A joining Ready with a passive key: subscriptions 02 ("a/rx", "a/nav"), sink 00, passive 01 ("a/rx").
const GOLDEN_READY_PASSIVE: &str =
    "060170ffffffffffffffffff010000000204612f727805612f6e6176000104612f727800";
const GOLDEN_STOP: &str = "060104646f6e65802dedfd03";
// Origin: 0e and the 14 bytes of "localizer-auv1", the incarnation as a 9-byte varint, 300 as ac02.
const GOLDEN_ORIGIN: &str = "060e6c6f63616c697a65722d61757631ef9bafcdf8acd19101ac02";
const GOLDEN_STATUS: &str = "068080c58bc6d101cf05016107e80701016b0301";

/// The authenticated format (`wire::auth`): the golden ping and report sealed under the key 00 01 …
/// 1f, from addresses 0 and 2. The tags were computed independently, with Python's `hmac` and
/// `hashlib`: HMAC-SHA-256(key, b"navstack acoustic frame v1" + address + frame)[:8].
#[test]
fn sealed_frames() {
    use wire::auth::FrameKey;
    let key = FrameKey::new(&std::array::from_fn(|i| i as u8));
    for (from, frame, sealed) in [
        (0, GOLDEN_PING, GOLDEN_SEALED_PING),
        (2, GOLDEN_REPORT, GOLDEN_SEALED_REPORT),
    ] {
        let bytes: Vec<u8> = (0..frame.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&frame[i..i + 2], 16).unwrap())
            .collect();
        let out = key.seal(from, bytes.clone());
        assert_eq!(hex(&out), sealed, "the sealed format changed");
        assert_eq!(key.open(from, &out).unwrap(), &bytes[..]);
        let (decoded, tagged) = wire::acoustic::decode_frame(&out).unwrap();
        assert!(tagged);
        assert_eq!(decoded, decode::<AcousticFrame>(&bytes).unwrap());
    }
    assert!(GOLDEN_SEALED_PING.len() / 2 <= wire::acoustic::MAX_PING_BYTES);
}

const GOLDEN_SEALED_PING: &str = "060000cf0580e3bae41af2c001896aac02031a8a541dedf08fef";
const GOLDEN_SEALED_REPORT: &str = "060102ac0280bcc1960b9f8d0680dc0b649c03808001d889293479d16227";
