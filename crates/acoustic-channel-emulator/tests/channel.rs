//! The channel's behaviour, sans IO: timing, losses, range limit, noise, receivers, order, errors.

use acoustic_channel_emulator::{Channel, ChannelError, LinkStats};
use navcore::channel::DropoutModel;
use navcore::mission::Mission;
use wire::acoustic::{AcousticFrame, BeaconPing, ErrorReport};
use wire::channel::{Reception, Transmit};
use wire::vehicle::Truth;
use wire::{encode, ns_from_s, Header};

const C_MPS: f64 = 1500.0;

/// A mission with `auvs` AUVs and an ideal channel (no noise, no loss, no latency); tests change what
/// they exercise.
fn mission(auvs: usize) -> Mission {
    let mut text = String::from("name = \"t\"\nseed = 7\n[beacon]\nstart_m = [0.0, 0.0]\n");
    for j in 1..=auvs {
        text.push_str(&format!(
            "[[auv]]\nid = \"auv{j}\"\nwaypoints_m = [[0.0, 0.0]]\n"
        ));
    }
    let mut m = Mission::parse(&text, "t").expect("test mission parses");
    m.channel.sound_speed_mps = C_MPS;
    m.channel.range_noise_m = 0.0;
    m.channel.outlier_probability = 0.0;
    m.channel.dropout = navcore::channel::DropoutModel::Constant { probability: 0.0 };
    m.channel.latency_s = 0.0;
    m.channel.max_range_m = 3000.0;
    m
}

fn truth(t_ns: u64, position_m: [f64; 2], velocity_mps: [f64; 2]) -> Truth {
    Truth {
        header: Header { t_ns, seq: 0 },
        position_m,
        velocity_mps,
    }
}

fn ping(t_ns: u64, k: u64) -> Transmit {
    Transmit {
        header: Header { t_ns, seq: k },
        from: 0,
        frame: encode(&AcousticFrame::Ping(BeaconPing {
            beacon: 0,
            seq: k as u16,
            tx_time_us: t_ns / 1000,
            position_cm: [0, 0],
            velocity_cm_s: [0, 0],
        })),
    }
}

fn report(t_ns: u64, auv: u8, k: u64) -> Transmit {
    Transmit {
        header: Header { t_ns, seq: k },
        from: auv,
        frame: encode(&AcousticFrame::Report(ErrorReport {
            auv,
            seq: k as u16,
            time_us: t_ns / 1000,
            position_cm: [0, 0],
            minor_sigma_cm: 100,
            major_sigma_cm: 200,
            minor_axis_angle: 0,
        })),
    }
}

/// A static beacon at the origin and static AUVs at the given positions, all with truth at t = 0.
fn static_channel(m: &Mission, auv_positions_m: &[[f64; 2]]) -> Channel {
    let mut ch = Channel::new(m).unwrap();
    ch.on_truth("beacon", &truth(0, [0.0, 0.0], [0.0, 0.0]));
    for (j, p) in auv_positions_m.iter().enumerate() {
        ch.on_truth(&format!("auv{}", j + 1), &truth(0, *p, [0.0, 0.0]));
    }
    ch
}

fn stats(ch: &Channel, from: &str, to: &str) -> LinkStats {
    ch.link_stats()
        .into_iter()
        .find(|s| s.from == from && s.to == to)
        .expect("link exists")
}

/// Sends `n` pings, one every 10 s from t = 10 s, delivering as it goes; returns every reception.
fn ping_many(ch: &mut Channel, n: u64) -> Vec<(String, Reception)> {
    let mut out = Vec::new();
    for k in 0..n {
        let t_ns = (k + 1) * 10_000_000_000;
        out.extend(ch.due(t_ns));
        ch.on_transmit("beacon", &ping(t_ns, k)).expect("ping");
    }
    out.extend(ch.due(u64::MAX));
    out
}

#[test]
fn a_static_pair_1500_m_apart_delivers_exactly_one_second_after_transmission() {
    let m = mission(1);
    let mut ch = static_channel(&m, &[[1500.0, 0.0]]);
    let tx = ping(10_000_000_000, 1);
    ch.on_transmit("beacon", &tx).unwrap();
    assert_eq!(ch.next_delivery_ns(), Some(11_000_000_000));
    assert!(ch.due(10_999_999_999).is_empty());
    let out = ch.due(11_000_000_000);
    assert_eq!(out.len(), 1);
    let (to, rx) = &out[0];
    assert_eq!(to, "auv1");
    assert_eq!(
        rx.header,
        Header {
            t_ns: 11_000_000_000,
            seq: 0
        }
    );
    assert_eq!(rx.arrival_ns, 11_000_000_000);
    assert_eq!(rx.from, 0);
    assert_eq!(rx.frame, tx.frame);
    assert_eq!(ch.next_delivery_ns(), None);
    let s = stats(&ch, "beacon", "auv1");
    assert_eq!((s.sent, s.delivered, s.in_flight), (1, 1, 0));
}

#[test]
fn latency_delays_delivery_but_not_arrival() {
    let mut m = mission(1);
    m.channel.latency_s = 0.25;
    let mut ch = static_channel(&m, &[[1500.0, 0.0]]);
    ch.on_transmit("beacon", &ping(0, 0)).unwrap();
    let out = ch.due(u64::MAX);
    assert_eq!(out[0].1.arrival_ns, 1_000_000_000);
    assert_eq!(out[0].1.header.t_ns, 1_250_000_000);
}

#[test]
fn positions_are_extrapolated_from_the_latest_truth_and_the_receiver_moves_during_flight() {
    let m = mission(1);
    let mut ch = Channel::new(&m).unwrap();
    // The beacon drifts east at 1 m/s from the origin; the AUV moves away east at 1.5 m/s from 1505 m.
    ch.on_truth("beacon", &truth(0, [0.0, 0.0], [1.0, 0.0]));
    ch.on_truth("auv1", &truth(0, [1505.0, 0.0], [1.5, 0.0]));
    // At 10 s: beacon at 10 m, AUV at 1520 m; the signal catches it after Δt = 1510 / (1500 − 1.5).
    ch.on_transmit("beacon", &ping(10_000_000_000, 0)).unwrap();
    let out = ch.due(u64::MAX);
    let expected_ns = 10_000_000_000 + ns_from_s(1510.0 / (C_MPS - 1.5));
    assert!(
        out[0].1.arrival_ns.abs_diff(expected_ns) <= 1,
        "{} vs {expected_ns}",
        out[0].1.arrival_ns
    );
}

fn lost_count(probability: f64, n: u64) -> (u64, u64, u64) {
    let mut m = mission(1);
    m.channel.dropout = navcore::channel::DropoutModel::Constant { probability };
    let mut ch = static_channel(&m, &[[1000.0, 0.0]]);
    let delivered = ping_many(&mut ch, n).len() as u64;
    let s = stats(&ch, "beacon", "auv1");
    assert_eq!(s.sent, n);
    assert_eq!(s.delivered, delivered);
    assert_eq!(s.lost_dropout + s.delivered, n);
    assert_eq!(s.lost_out_of_range, 0);
    (s.lost_dropout, delivered, ch.digest())
}

#[test]
fn dropout_one_loses_everything_and_zero_nothing() {
    assert_eq!(lost_count(1.0, 500).0, 500);
    assert_eq!(lost_count(0.0, 500).0, 0);
}

#[test]
fn dropout_0_3_loses_about_30_percent_and_the_same_frames_on_every_run() {
    let n = 2000;
    let (lost, _, digest) = lost_count(0.3, n);
    let fraction = lost as f64 / n as f64;
    // σ of the fraction: sqrt(0.3 · 0.7 / 2000) ≈ 0.010.
    assert!((fraction - 0.3).abs() < 0.04, "lost {fraction}");
    assert_eq!(lost_count(0.3, n), (lost, n - lost, digest));
}

#[test]
fn another_seed_loses_other_frames() {
    let mut m = mission(1);
    m.channel.dropout = navcore::channel::DropoutModel::Constant { probability: 0.5 };
    let run = |m: &Mission| {
        let mut ch = static_channel(m, &[[1000.0, 0.0]]);
        ping_many(&mut ch, 200)
            .into_iter()
            .map(|(_, r)| r.header.t_ns)
            .collect::<Vec<_>>()
    };
    let a = run(&m);
    m.seed += 1;
    assert_ne!(a, run(&m));
}

#[test]
fn beyond_max_range_nothing_is_delivered_and_it_counts_as_out_of_range() {
    let mut m = mission(2);
    m.channel.dropout = navcore::channel::DropoutModel::Constant { probability: 0.3 };
    let mut ch = static_channel(&m, &[[3000.5, 0.0], [2999.0, 0.0]]);
    let out = ping_many(&mut ch, 100);
    assert!(out.iter().all(|(to, _)| to == "auv2"));
    let far = stats(&ch, "beacon", "auv1");
    assert_eq!(
        (
            far.sent,
            far.delivered,
            far.lost_out_of_range,
            far.lost_dropout
        ),
        (100, 0, 100, 0)
    );
    let near = stats(&ch, "beacon", "auv2");
    assert_eq!(near.lost_out_of_range, 0);
    assert!(near.delivered > 0);
}

#[test]
fn range_noise_of_one_metre_gives_unbiased_ranges_with_one_metre_spread() {
    let mut m = mission(1);
    m.channel.range_noise_m = 1.0;
    let mut ch = static_channel(&m, &[[1200.0, 900.0]]); // 1500 m
    let n = 4000;
    let ranges_m: Vec<f64> = ping_many(&mut ch, n)
        .iter()
        .enumerate()
        .map(|(k, (_, r))| {
            let tx_ns = (k as u64 + 1) * 10_000_000_000;
            C_MPS * (r.arrival_ns - tx_ns) as f64 / 1e9
        })
        .collect();
    assert_eq!(ranges_m.len() as u64, n);
    let mean = ranges_m.iter().sum::<f64>() / n as f64;
    let var = ranges_m.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0);
    // σ of the mean: 1/√4000 ≈ 0.016 m; of the std: ≈ 1/√8000 ≈ 0.011 m.
    assert!((mean - 1500.0).abs() < 0.08, "mean {mean}");
    assert!((var.sqrt() - 1.0).abs() < 0.06, "std {}", var.sqrt());
}

#[test]
fn outliers_are_bounded_by_fifty_metres() {
    let mut m = mission(1);
    m.channel.range_noise_m = 0.0;
    m.channel.outlier_probability = 0.5;
    let mut ch = static_channel(&m, &[[1500.0, 0.0]]);
    let errors_m: Vec<f64> = ping_many(&mut ch, 400)
        .iter()
        .enumerate()
        .map(|(k, (_, r))| {
            let tx_ns = (k as u64 + 1) * 10_000_000_000;
            C_MPS * (r.arrival_ns - tx_ns) as f64 / 1e9 - 1500.0
        })
        .collect();
    let outliers = errors_m.iter().filter(|e| e.abs() > 1e-3).count();
    assert!((150..250).contains(&outliers), "{outliers} outliers");
    assert!(errors_m.iter().all(|e| e.abs() <= 50.0 + 1e-3));
}

#[test]
fn pings_go_to_every_auv_and_reports_to_the_beacon_only() {
    let m = mission(3);
    let mut ch = static_channel(&m, &[[100.0, 0.0], [0.0, 200.0], [-300.0, 0.0]]);
    ch.on_transmit("beacon", &ping(0, 0)).unwrap();
    let out = ch.due(u64::MAX);
    let receivers: Vec<&str> = out.iter().map(|(to, _)| to.as_str()).collect();
    assert_eq!(receivers, ["auv1", "auv2", "auv3"]);
    assert!(out.iter().all(|(_, r)| r.from == 0));

    let tx = report(1_000_000_000, 2, 0);
    ch.on_transmit("auv2", &tx).unwrap();
    let out = ch.due(u64::MAX);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].0, "beacon");
    assert_eq!(out[0].1.from, 2);
    assert_eq!(out[0].1.frame, tx.frame);
    for s in ch.link_stats() {
        let expected = match (s.from.as_str(), s.to.as_str()) {
            ("beacon", _) | ("auv2", "beacon") => 1,
            _ => 0,
        };
        assert_eq!(s.sent, expected, "{} → {}", s.from, s.to);
    }
}

#[test]
fn deliveries_come_out_in_time_order_with_per_receiver_sequence_numbers() {
    let mut m = mission(2);
    m.channel.range_noise_m = 1.0;
    // auv1 is 2.9 km out (≈ 1.93 s), auv2 0.3 km (0.2 s); pings every 1 s overlap in flight.
    let mut ch = static_channel(&m, &[[2900.0, 0.0], [300.0, 0.0]]);
    for k in 0..20u64 {
        ch.on_transmit("beacon", &ping(k * 1_000_000_000, k))
            .unwrap();
    }
    ch.on_transmit("auv2", &report(500_000_000, 2, 0)).unwrap();
    // The first out is auv2's first ping, about 0.2 s after t = 0 (1 m of noise is 0.67 ms; a normal
    // draw is within 8.6 σ).
    let first = ch.next_delivery_ns().unwrap();
    assert!(first.abs_diff(ns_from_s(0.2)) < 6_000_000, "{first}");
    let mut all = ch.due(5_000_000_000);
    assert_eq!(all[0].1.header.t_ns, first);
    assert!(all.iter().all(|(_, r)| r.header.t_ns <= 5_000_000_000));
    assert!(ch.next_delivery_ns().unwrap() > 5_000_000_000);
    all.extend(ch.due(u64::MAX));
    assert_eq!(all.len(), 41);
    assert!(all
        .windows(2)
        .all(|w| w[0].1.header.t_ns <= w[1].1.header.t_ns));
    for node in ["beacon", "auv1", "auv2"] {
        let seqs: Vec<u64> = all
            .iter()
            .filter(|(to, _)| to == node)
            .map(|(_, r)| r.header.seq)
            .collect();
        assert_eq!(seqs, (0..seqs.len() as u64).collect::<Vec<_>>(), "{node}");
    }
}

#[test]
fn a_transmission_before_any_truth_is_an_error_naming_the_node() {
    let m = mission(2);
    let mut ch = Channel::new(&m).unwrap();
    let err = ch.on_transmit("beacon", &ping(0, 0)).unwrap_err();
    assert!(matches!(&err, ChannelError::NoTruth { node, .. } if node == "beacon"));
    assert!(err.to_string().contains("`beacon`"), "{err}");

    ch.on_truth("beacon", &truth(0, [0.0, 0.0], [0.0, 0.0]));
    ch.on_truth("auv1", &truth(0, [10.0, 0.0], [0.0, 0.0]));
    let err = ch.on_transmit("beacon", &ping(0, 0)).unwrap_err();
    assert!(matches!(&err, ChannelError::NoTruth { node, .. } if node == "auv2"));
    // Nothing was counted or scheduled by the failed transmissions.
    assert!(ch.link_stats().iter().all(|s| s.sent == 0));
    assert_eq!(ch.next_delivery_ns(), None);

    let err = ch.on_transmit("auv2", &report(0, 2, 0)).unwrap_err();
    assert!(matches!(&err, ChannelError::NoTruth { node, .. } if node == "auv2"));
}

#[test]
fn a_sender_address_that_does_not_match_its_key_is_an_error() {
    let m = mission(2);
    let mut ch = static_channel(&m, &[[100.0, 0.0], [200.0, 0.0]]);
    assert!(matches!(
        ch.on_transmit("auv1", &report(0, 2, 0)),
        Err(ChannelError::SenderMismatch { .. })
    ));
    assert!(matches!(
        ch.on_transmit("auv9", &report(0, 9, 0)),
        Err(ChannelError::UnknownAddress { address: 9, .. })
    ));
}

#[test]
fn other_loss_models_plug_in() {
    let m = mission(1);
    let model = DropoutModel::RangeDependent {
        at_zero: 0.0,
        at_max_range: 1.0,
        exponent: 1.0,
        max_range_m: 2000.0,
    };
    let mut ch = Channel::with_dropout(&m, model).unwrap();
    ch.on_truth("beacon", &truth(0, [0.0, 0.0], [0.0, 0.0]));
    ch.on_truth("auv1", &truth(0, [1000.0, 0.0], [0.0, 0.0]));
    let n = 2000;
    ping_many(&mut ch, n);
    let s = stats(&ch, "beacon", "auv1");
    let fraction = s.lost_dropout as f64 / n as f64;
    assert!((fraction - 0.5).abs() < 0.05, "lost {fraction}");
}

#[test]
fn the_digest_follows_the_state() {
    let m = mission(1);
    let mut a = static_channel(&m, &[[1500.0, 0.0]]);
    let b = static_channel(&m, &[[1500.0, 0.0]]);
    assert_eq!(a.digest(), b.digest());
    a.on_transmit("beacon", &ping(0, 0)).unwrap();
    let in_flight = a.digest();
    assert_ne!(in_flight, b.digest());
    a.due(u64::MAX);
    assert_ne!(a.digest(), in_flight);
}

fn range_request(t_ns: u64, auv: u8, beacon: u8, ping_seq: u16) -> Transmit {
    Transmit {
        header: Header { t_ns, seq: 0 },
        from: auv,
        frame: encode(&AcousticFrame::RangeRequest(wire::acoustic::RangeRequest {
            auv,
            beacon,
            ping_seq,
        })),
    }
}

fn two_way_range(rx: &Reception) -> wire::acoustic::TwoWayRange {
    match wire::decode::<AcousticFrame>(&rx.frame).unwrap() {
        AcousticFrame::Range(range) => range,
        other => panic!("expected a two-way range, got {other:?}"),
    }
}

#[test]
fn a_range_request_comes_back_as_a_two_way_range_after_the_round_trip() {
    // 1500 m: one second each way, the beacon's modem answering TURNAROUND_S after the interrogation.
    let mut m = mission(1);
    m.channel.latency_s = 0.25;
    let mut ch = static_channel(&m, &[[1500.0, 0.0]]);
    ch.on_transmit("auv1", &range_request(10_000_000_000, 1, 0, 7))
        .unwrap();
    let turnaround_ns = ns_from_s(acoustic_channel_emulator::TURNAROUND_S);
    let arrival_ns = 12_000_000_000 + turnaround_ns;
    assert_eq!(ch.next_delivery_ns(), Some(arrival_ns + 250_000_000));
    let out = ch.due(u64::MAX);
    assert_eq!(out.len(), 1, "nothing goes to the beacon's node");
    let (to, rx) = &out[0];
    assert_eq!(to, "auv1");
    assert_eq!((rx.from, rx.arrival_ns), (0, arrival_ns));
    assert_eq!(rx.header.t_ns, arrival_ns + 250_000_000);
    let range = two_way_range(rx);
    assert_eq!((range.auv, range.beacon, range.ping_seq), (1, 0, 7));
    assert_eq!(range.travel_time_ns, 1_000_000_000);
    let out_leg = stats(&ch, "auv1", "beacon");
    assert_eq!(
        (out_leg.sent, out_leg.delivered, out_leg.in_flight),
        (1, 1, 0)
    );
    let back = stats(&ch, "beacon", "auv1");
    assert_eq!((back.sent, back.delivered, back.in_flight), (1, 1, 0));
}

#[test]
fn a_two_way_range_is_the_mean_of_both_legs_with_the_vehicles_moving() {
    // The beacon runs away along x at 10 m/s from 1500 m: the interrogation catches it later than the
    // static case, and the reply starts from farther still. The travel time is the mean of the legs.
    let m = mission(1);
    let mut ch = Channel::new(&m).unwrap();
    ch.on_truth("beacon", &truth(0, [1500.0, 0.0], [10.0, 0.0]));
    ch.on_truth("auv1", &truth(0, [0.0, 0.0], [0.0, 0.0]));
    ch.on_transmit("auv1", &range_request(0, 1, 0, 0)).unwrap();
    let (_, rx) = ch.due(u64::MAX).pop().unwrap();
    let out_s = 1500.0 / (C_MPS - 10.0);
    let reply_s = out_s + acoustic_channel_emulator::TURNAROUND_S;
    let back_s = (1500.0 + 10.0 * reply_s) / C_MPS;
    let travel_s = (rx.arrival_ns as f64 / 1e9 - acoustic_channel_emulator::TURNAROUND_S) / 2.0;
    let range = two_way_range(&rx);
    assert!((range.travel_time_ns as f64 / 1e9 - (out_s + back_s) / 2.0).abs() < 2e-9);
    assert!((travel_s - range.travel_time_ns as f64 / 1e9).abs() < 2e-9);
    assert!(range.travel_time_ns > 1_000_000_000, "longer than static");
}

#[test]
fn a_two_way_range_is_lost_with_either_leg_and_bad_requests_are_refused() {
    let mut m = mission(1);
    m.channel.max_range_m = 1000.0;
    let mut ch = static_channel(&m, &[[1500.0, 0.0]]);
    ch.on_transmit("auv1", &range_request(0, 1, 0, 0)).unwrap();
    assert!(ch.due(u64::MAX).is_empty());
    let s = stats(&ch, "auv1", "beacon");
    assert_eq!((s.sent, s.lost_out_of_range), (1, 1));
    assert_eq!(
        stats(&ch, "beacon", "auv1").sent,
        0,
        "no reply to what never arrived"
    );

    let mut m = mission(2);
    m.channel.dropout = DropoutModel::Constant { probability: 0.5 };
    let mut ch = static_channel(&m, &[[100.0, 0.0], [0.0, 100.0]]);
    for k in 0..200u64 {
        ch.on_transmit("auv1", &range_request(k * 10_000_000_000, 1, 0, k as u16))
            .unwrap();
    }
    let got = ch.due(u64::MAX).len() as f64;
    // Both legs must get through: about a quarter of the exchanges.
    assert!((30.0..70.0).contains(&got), "{got} of 200");
    let (out_leg, back) = (stats(&ch, "auv1", "beacon"), stats(&ch, "beacon", "auv1"));
    assert_eq!(out_leg.sent, 200);
    assert_eq!(back.sent, out_leg.delivered);
    assert_eq!(back.delivered as f64, got);

    for (node, request, what) in [
        (
            "auv1",
            Transmit {
                from: 1,
                ..range_request(0, 2, 0, 0)
            },
            "AUV address 2",
        ),
        ("auv1", range_request(0, 1, 2, 0), "to address 2"),
    ] {
        let before = ch.link_stats();
        let err = ch.on_transmit(node, &request).unwrap_err();
        assert!(matches!(err, ChannelError::BadRangeRequest { .. }));
        assert!(err.to_string().contains(what), "{err}");
        assert_eq!(ch.link_stats(), before, "nothing changes");
    }
}
