//! The water between the simulated modems, through its public API: travel times, latency, losses,
//! collisions, half-duplex, preconditions, counters and reproducibility.

use modem_sim::water::{LinkStats, Water, WaterError};
use modem_sim::{Emission, EmissionKind, Loss, Outcome, BROADCAST};
use navcore::channel::arrival_time_s;
use navcore::mission::Mission;
use navcore::Vec2;
use proptest::prelude::*;
use wire::vehicle::Truth;
use wire::{ns_from_s, Header};

const S: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;

/// The beacon.
const BEACON: u8 = 1;
/// The mission's first and second AUVs.
const AUV1: u8 = 2;
const AUV2: u8 = 3;
const AUV3: u8 = 4;

/// A quiet channel: no noise, no loss, c = 1500 m/s, range 10 km.
const QUIET: &str = "range_noise_m = 0.0\ndropout_probability = 0.0\nmax_range_m = 10000.0\n";

fn mission(auvs: usize, channel: &str) -> Mission {
    let mut text = format!(
        "name = \"water\"\nseed = 7\n[beacon]\nstart_m = [0.0, 0.0]\n[channel]\n{channel}\n"
    );
    for j in 1..=auvs {
        text += &format!("[[auv]]\nid = \"auv{j}\"\nwaypoints_m = [[0.0, 0.0]]\n");
    }
    Mission::parse(&text, "water").expect("test mission parses")
}

fn truth_at(t_ns: u64, position_m: [f64; 2], velocity_mps: [f64; 2]) -> Truth {
    Truth {
        header: Header { t_ns, seq: 0 },
        position_m,
        velocity_mps,
    }
}

fn still(position_m: [f64; 2]) -> Truth {
    truth_at(0, position_m, [0.0, 0.0])
}

/// A water of `mission` whose modems 1, 2, … stand still at `positions`.
fn water_at(mission: &Mission, positions: &[[f64; 2]]) -> Water {
    let mut water = Water::new(mission).expect("water of the test mission");
    for (modem, &p) in (1..).zip(positions) {
        water.on_truth(modem, &still(p));
    }
    water
}

fn data(from: u8, dest: u8, start_ns: u64, duration_ns: u64) -> Emission {
    Emission {
        from,
        dest,
        start_ns,
        duration_ns,
        kind: EmissionKind::Data { ack: false },
        payload: vec![from, 0xab],
        frames: vec![2],
        rate: 1,
    }
}

/// (arrival, end) of a heard outcome.
fn heard(outcome: &Outcome) -> Option<(u64, u64)> {
    match outcome {
        Outcome::Heard {
            arrival_ns, end_ns, ..
        } => Some((*arrival_ns, *end_ns)),
        Outcome::Garbled { .. } => None,
    }
}

/// (sender, why) of every outcome at `receiver`.
fn fates(outcomes: &[(u8, Outcome)], receiver: u8) -> Vec<(u8, Option<Loss>)> {
    outcomes
        .iter()
        .filter(|(to, _)| *to == receiver)
        .map(|(_, o)| match o {
            Outcome::Heard { emission, .. } => (emission.from, None),
            Outcome::Garbled { emission, why, .. } => (emission.from, Some(*why)),
        })
        .collect()
}

fn stats(water: &Water, from: u8, to: u8) -> LinkStats {
    water
        .link_stats()
        .into_iter()
        .find(|s| s.from == from && s.to == to)
        .unwrap_or_else(|| panic!("link {from} → {to} has traffic"))
}

#[test]
fn modems_are_the_node_table_plus_one() {
    let water = Water::new(&mission(2, QUIET)).unwrap();
    assert_eq!(water.modems(), 1..=3);
    assert_eq!(water.node(BEACON), Some("beacon"));
    assert_eq!(water.node(AUV1), Some("auv1"));
    assert_eq!(water.node(AUV2), Some("auv2"));
    assert_eq!(water.node(0), None);
    assert_eq!(water.node(4), None);
    assert_eq!(water.now_ns(), 0);
    assert_eq!(water.next_due_ns(), None);
}

#[test]
fn a_mission_with_more_nodes_than_modem_addresses_is_refused() {
    let mut m = mission(1, QUIET);
    let auv = m.auvs[0].clone();
    m.auvs = (0..253)
        .map(|j| navcore::mission::AuvSpec {
            id: format!("a{j}"),
            ..auv.clone()
        })
        .collect();
    assert_eq!(Water::new(&m).unwrap().modems(), 1..=254);
    m.auvs.push(navcore::mission::AuvSpec {
        id: "one-too-many".into(),
        ..auv
    });
    assert_eq!(Water::new(&m).unwrap_err(), WaterError::TooManyModems(255));
}

#[test]
fn a_stationary_receiver_hears_after_range_over_c_to_the_ns() {
    let mut water = water_at(&mission(1, QUIET), &[[0.0, 0.0], [300.0, 400.0]]);
    let start_ns = 2 * S + 17;
    water.emit(data(BEACON, AUV1, start_ns, 40 * MS)).unwrap();
    // 500 m at 1500 m/s: 1/3 s, rounded to the ns.
    let arrival_ns = start_ns + 333_333_333;
    assert_eq!(water.next_due_ns(), Some(arrival_ns + 40 * MS));
    assert!(water.due(arrival_ns + 40 * MS - 1).is_empty());
    let out = water.due(arrival_ns + 40 * MS);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].0, AUV1);
    assert_eq!(heard(&out[0].1), Some((arrival_ns, arrival_ns + 40 * MS)));
    match &out[0].1 {
        Outcome::Heard { emission, .. } => assert_eq!(*emission, data(1, 2, start_ns, 40 * MS)),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_moving_receiver_hears_when_navcore_says() {
    let m = mission(1, QUIET);
    let mut water = Water::new(&m).unwrap();
    water.on_truth(BEACON, &still([10.0, -20.0]));
    // Truth at 1 s; the emission at 5 s extrapolates it by 4 s.
    water.on_truth(AUV1, &truth_at(S, [1000.0, 0.0], [3.0, 1.0]));
    let start_ns = 5 * S;
    water.emit(data(BEACON, BROADCAST, start_ns, 0)).unwrap();
    let travel_s = arrival_time_s(
        0.0,
        Vec2::new(10.0, -20.0),
        Vec2::new(1012.0, 4.0),
        Vec2::new(3.0, 1.0),
        1500.0,
    );
    let expected_ns = start_ns + ns_from_s(travel_s);
    let static_ns = start_ns + ns_from_s(Vec2::new(1002.0, 24.0).norm() / 1500.0);
    assert!(expected_ns > static_ns, "moving away lengthens the flight");
    let out = water.due(u64::MAX);
    assert_eq!(heard(&out[0].1), Some((expected_ns, expected_ns)));
}

#[test]
fn latency_delays_the_report_not_the_arrival() {
    let channel = format!("{QUIET}latency_s = 0.25\n");
    let mut water = water_at(&mission(1, &channel), &[[0.0, 0.0], [1500.0, 0.0]]);
    water.emit(data(BEACON, AUV1, 0, 100 * MS)).unwrap();
    assert_eq!(water.next_due_ns(), Some(S + 100 * MS + 250 * MS));
    assert!(
        water.due(S + 100 * MS).is_empty(),
        "heard, not yet reported"
    );
    let out = water.due(S + 350 * MS);
    assert_eq!(heard(&out[0].1), Some((S, S + 350 * MS)));
}

/// `n` pings from the beacon to one AUV 1 km away, every 10 s: the link's stats once all are due.
fn ping_train(channel: &str, n: u64) -> LinkStats {
    let mut water = water_at(&mission(1, channel), &[[0.0, 0.0], [1000.0, 0.0]]);
    for k in 0..n {
        water.emit(data(BEACON, AUV1, k * 10 * S, 10 * MS)).unwrap();
    }
    let out = water.due(u64::MAX);
    let s = stats(&water, BEACON, AUV1);
    assert_eq!(out.len() as u64, s.heard);
    assert!(s.adds_up(), "{s:?}");
    s
}

#[test]
fn dropout_one_loses_everything_and_zero_nothing() {
    let all = ping_train("range_noise_m = 0.0\ndropout_probability = 1.0\n", 200);
    assert_eq!((all.sent, all.heard, all.lost_dropout), (200, 0, 200));
    let none = ping_train("range_noise_m = 0.0\ndropout_probability = 0.0\n", 200);
    assert_eq!((none.sent, none.heard, none.lost_dropout), (200, 200, 0));
}

#[test]
fn dropout_of_thirty_percent_loses_a_seeded_thirty_percent() {
    let channel = "range_noise_m = 0.0\ndropout_probability = 0.3\n";
    let s = ping_train(channel, 2000);
    // σ = sqrt(2000 · 0.3 · 0.7) ≈ 20.5: within 3σ of 600.
    assert!((539..=661).contains(&s.lost_dropout), "{s:?}");
    assert_eq!(s.lost_dropout, DROPPED_OF_2000, "the seed fixes the count");
    assert_eq!(ping_train(channel, 2000), s, "run to run");
}

/// Mission seed 7, stream `modem-sim-water`, link 1 → 2, p = 0.3, 2000 signals.
const DROPPED_OF_2000: u64 = 583;

#[test]
fn beyond_the_maximum_range_nothing_is_heard() {
    let channel = "range_noise_m = 0.0\ndropout_probability = 0.0\nmax_range_m = 1000.0\n";
    let positions = [[0.0, 0.0], [1000.0, 0.0], [0.0, -1000.5]];
    let mut water = water_at(&mission(2, channel), &positions);
    water.emit(data(BEACON, BROADCAST, 0, 0)).unwrap();
    let out = water.due(u64::MAX);
    assert_eq!(fates(&out, AUV1), [(BEACON, None)], "at the maximum range");
    assert_eq!(fates(&out, AUV2), [], "beyond it");
    let beyond = stats(&water, BEACON, AUV2);
    assert_eq!((beyond.sent, beyond.lost_out_of_range), (1, 1));
    assert_eq!(beyond.lost(Loss::OutOfRange), 1);
}

#[test]
fn two_signals_overlapping_at_a_receiver_are_both_garbled_where_others_hear_both() {
    // AUV1 and AUV2 send at once, 1500 m either side of the beacon: both reach it at 1 s and overlap
    // there for 0.5 s. AUV3, 1500 m beyond AUV1, hears AUV1 at 1 s and AUV2 at 3 s: no overlap.
    let positions = [[0.0, 0.0], [1500.0, 0.0], [-1500.0, 0.0], [3000.0, 0.0]];
    let mut water = water_at(&mission(3, QUIET), &positions);
    // AUV2 addresses AUV3: it still collides at the beacon.
    water.emit(data(AUV1, BEACON, 0, 500 * MS)).unwrap();
    water.emit(data(AUV2, AUV3, 0, 500 * MS)).unwrap();
    let out = water.due(u64::MAX);
    let collision = Some(Loss::Collision);
    assert_eq!(fates(&out, BEACON), [(AUV1, collision), (AUV2, collision)]);
    assert_eq!(fates(&out, AUV3), [(AUV1, None), (AUV2, None)]);
    for (to, o) in &out {
        if let Outcome::Garbled {
            arrival_ns, end_ns, ..
        } = o
        {
            assert_eq!((*to, *arrival_ns, *end_ns), (BEACON, S, S + 500 * MS));
        }
    }
    assert_eq!(stats(&water, AUV1, BEACON).lost_collision, 1);
    assert_eq!(stats(&water, AUV2, AUV3).heard, 1);
}

#[test]
fn signals_touching_end_to_start_do_not_collide() {
    // Both 1500 m from the beacon; AUV2 starts when AUV1's signal ends.
    let positions = [[0.0, 0.0], [1500.0, 0.0], [-1500.0, 0.0]];
    let mut water = water_at(&mission(2, QUIET), &positions);
    water.emit(data(AUV1, BEACON, 0, 500 * MS)).unwrap();
    water.emit(data(AUV2, BEACON, 500 * MS, 500 * MS)).unwrap();
    let out = water.due(u64::MAX);
    assert_eq!(fates(&out, BEACON), [(AUV1, None), (AUV2, None)]);

    let mut water = water_at(&mission(2, QUIET), &positions);
    water.emit(data(AUV1, BEACON, 0, 500 * MS)).unwrap();
    water
        .emit(data(AUV2, BEACON, 500 * MS - 1, 500 * MS))
        .unwrap();
    let out = water.due(u64::MAX);
    let collision = Some(Loss::Collision);
    assert_eq!(fates(&out, BEACON), [(AUV1, collision), (AUV2, collision)]);
}

/// The beacon transmits for 2 s from 0; AUV1, 750 m away (0.5 s), sends a 100 ms packet at
/// `start_ns`: what the beacon makes of it, and the link's stats.
fn beacon_busy_then(start_ns: u64) -> (Vec<(u8, Option<Loss>)>, LinkStats) {
    let mut water = water_at(&mission(1, QUIET), &[[0.0, 0.0], [750.0, 0.0]]);
    water.emit(data(BEACON, BROADCAST, 0, 2 * S)).unwrap();
    water.emit(data(AUV1, BEACON, start_ns, 100 * MS)).unwrap();
    let out = water.due(u64::MAX);
    (fates(&out, BEACON), stats(&water, AUV1, BEACON))
}

#[test]
fn a_modem_transmitting_misses_what_arrives_meanwhile_without_being_told() {
    let (beacon, link) = beacon_busy_then(0);
    assert_eq!(beacon, [], "half-duplex losses produce no outcome");
    assert_eq!((link.sent, link.lost_half_duplex, link.heard), (1, 1, 0));
    assert_eq!(link.lost(Loss::HalfDuplex), 1);
    // Arriving 1 ns before the end of the beacon's transmission: still lost.
    let (beacon, _) = beacon_busy_then(1500 * MS - 1);
    assert_eq!(beacon, []);
}

#[test]
fn a_modem_hears_what_arrives_as_its_transmission_ends() {
    // Arrives at 2 s exactly, when the beacon's transmission ends: touching, heard.
    let (beacon, link) = beacon_busy_then(1500 * MS);
    assert_eq!(beacon, [(AUV1, None)]);
    assert_eq!((link.heard, link.lost_half_duplex), (1, 0));
}

#[test]
fn a_modem_hears_what_ends_as_its_transmission_starts() {
    let mut water = water_at(&mission(1, QUIET), &[[0.0, 0.0], [750.0, 0.0]]);
    // AUV1's packet occupies [0.5 s, 0.6 s) at the beacon, which starts sending at 0.6 s.
    water.emit(data(AUV1, BEACON, 0, 100 * MS)).unwrap();
    water.emit(data(BEACON, BROADCAST, 600 * MS, S)).unwrap();
    let out = water.due(u64::MAX);
    assert_eq!(fates(&out, BEACON), [(AUV1, None)]);
    // One ns earlier, and it is lost.
    let mut water = water_at(&mission(1, QUIET), &[[0.0, 0.0], [750.0, 0.0]]);
    water.emit(data(AUV1, BEACON, 0, 100 * MS)).unwrap();
    water
        .emit(data(BEACON, BROADCAST, 600 * MS - 1, S))
        .unwrap();
    assert_eq!(fates(&water.due(u64::MAX), BEACON), []);
}

#[test]
fn an_emission_decided_later_but_starting_earlier_still_deafens_and_collides() {
    let positions = [[0.0, 0.0], [750.0, 0.0], [-1500.0, 0.0]];
    // AUV1's packet is scheduled to reach the beacon at 1.5 s; then the beacon decides to send
    // from 0.2 s to 2.2 s: the packet is lost to half-duplex.
    let mut water = water_at(&mission(2, QUIET), &positions);
    water.emit(data(AUV1, BEACON, S, 100 * MS)).unwrap();
    water.advance(100 * MS);
    water
        .emit(data(BEACON, BROADCAST, 200 * MS, 2 * S))
        .unwrap();
    assert_eq!(fates(&water.due(u64::MAX), BEACON), []);

    // AUV1's packet reaches the beacon over [1.5 s, 1.6 s); AUV2's, emitted afterwards but starting
    // earlier (0.55 s, 1 s of flight), over [1.55 s, 1.65 s): both garbled.
    let mut water = water_at(&mission(2, QUIET), &positions);
    water.emit(data(AUV1, BEACON, S, 100 * MS)).unwrap();
    water.emit(data(AUV2, BEACON, 550 * MS, 100 * MS)).unwrap();
    let collision = Some(Loss::Collision);
    assert_eq!(
        fates(&water.due(u64::MAX), BEACON),
        [(AUV1, collision), (AUV2, collision)]
    );
}

#[test]
fn a_signal_lost_to_half_duplex_still_garbles_what_overlaps_it() {
    // AUV1 (750 m) reaches the beacon over [0.5 s, 1.5 s) while the beacon sends [0, 0.6 s): lost.
    // AUV2 (1500 m) reaches it over [1.2 s, 1.4 s), inside AUV1's signal: garbled.
    let positions = [[0.0, 0.0], [750.0, 0.0], [-1500.0, 0.0]];
    let mut water = water_at(&mission(2, QUIET), &positions);
    water.emit(data(BEACON, BROADCAST, 0, 600 * MS)).unwrap();
    water.emit(data(AUV1, BEACON, 0, S)).unwrap();
    water.emit(data(AUV2, BEACON, 200 * MS, 200 * MS)).unwrap();
    let out = water.due(u64::MAX);
    assert_eq!(fates(&out, BEACON), [(AUV2, Some(Loss::Collision))]);
    assert_eq!(stats(&water, AUV1, BEACON).lost_half_duplex, 1);
}

#[test]
fn an_emission_in_the_past_is_refused_and_changes_nothing() {
    let mut water = water_at(&mission(1, QUIET), &[[0.0, 0.0], [750.0, 0.0]]);
    water.emit(data(BEACON, AUV1, 0, MS)).unwrap();
    water.advance(10 * S);
    let (digest, links) = (water.digest(), water.link_stats());
    assert_eq!(
        water.emit(data(AUV1, BEACON, 5 * S, MS)),
        Err(WaterError::InThePast {
            from: AUV1,
            start_ns: 5 * S,
            now_ns: 10 * S
        })
    );
    assert_eq!((water.digest(), water.link_stats()), (digest, links));
    // Time does not go back.
    water.advance(S);
    assert_eq!(water.now_ns(), 10 * S);
    assert!(water.emit(data(AUV1, BEACON, 10 * S, MS)).is_ok());
}

#[test]
fn unknown_senders_and_missing_truths_are_refused_and_change_nothing() {
    let m = mission(2, QUIET);
    let mut water = Water::new(&m).unwrap();
    water.on_truth(BEACON, &still([0.0, 0.0]));
    water.on_truth(AUV1, &still([100.0, 0.0]));
    water.on_truth(9, &still([5.0, 5.0])); // no such modem: ignored
    let digest = water.digest();
    assert_eq!(
        water.emit(data(0, BEACON, 0, MS)),
        Err(WaterError::UnknownModem { modem: 0 })
    );
    assert_eq!(
        water.emit(data(9, BEACON, 0, MS)),
        Err(WaterError::UnknownModem { modem: 9 })
    );
    let no_truth = water.emit(data(BEACON, AUV1, 0, MS)).unwrap_err();
    assert!(
        matches!(
            no_truth,
            WaterError::NoTruth {
                modem: AUV2,
                from: BEACON,
                ..
            }
        ),
        "a receiver without truth: {no_truth}"
    );
    assert!(matches!(
        water.emit(data(AUV2, BEACON, 0, MS)),
        Err(WaterError::NoTruth { modem: AUV2, .. })
    ));
    water.on_truth(AUV2, &truth_at(0, [0.0, 0.0], [f64::INFINITY, 0.0]));
    let digest_with_bad_truth = water.digest();
    assert_ne!(digest, digest_with_bad_truth);
    assert!(matches!(
        water.emit(data(BEACON, AUV1, 0, MS)),
        Err(WaterError::BadTruth { modem: AUV2, .. })
    ));
    assert_eq!(water.digest(), digest_with_bad_truth);
    assert!(water.link_stats().is_empty());
    assert_eq!(water.next_due_ns(), None);
}

#[test]
fn outcomes_come_in_report_time_sender_receiver_order() {
    let positions = [[0.0, 0.0], [1500.0, 0.0], [0.0, 1500.0], [0.0, -3000.0]];
    let mut water = water_at(&mission(3, QUIET), &positions);
    // AUV3 at 3000 m sends first so that its signals end last at some receivers.
    water.emit(data(AUV3, BROADCAST, 0, 10 * MS)).unwrap();
    water.emit(data(BEACON, BROADCAST, 3 * S, 10 * MS)).unwrap();
    let out = water.due(u64::MAX);
    let keys: Vec<(u64, u8, u8)> = out
        .iter()
        .map(|(to, o)| match o {
            Outcome::Heard {
                emission, end_ns, ..
            }
            | Outcome::Garbled {
                emission, end_ns, ..
            } => (*end_ns, emission.from, *to),
        })
        .collect();
    let mut sorted = keys.clone();
    sorted.sort();
    assert_eq!(keys, sorted);
    assert_eq!(keys.len(), 6, "{keys:?}");
}

#[test]
fn counters_add_up_at_every_moment() {
    let channel = "range_noise_m = 2.0\noutlier_probability = 0.1\ndropout_probability = 0.2\n\
                   max_range_m = 2000.0\nlatency_s = 0.1\n";
    let positions = [[0.0, 0.0], [1000.0, 0.0], [0.0, 1800.0], [2500.0, 0.0]];
    let mut water = water_at(&mission(3, channel), &positions);
    let mut outcomes = 0;
    // A fixed irregular schedule (xorshift), so that every kind of loss happens.
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    for k in 0..200u64 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let from = (x % 4) as u8 + 1;
        let start_ns = k * 400 * MS + (x >> 8) % (200 * MS);
        water
            .emit(data(from, BROADCAST, start_ns, 300 * MS))
            .unwrap();
        outcomes += water.due(start_ns).len() as u64;
        let all = water.link_stats();
        assert!(all.iter().all(LinkStats::adds_up), "{all:?}");
    }
    outcomes += water.due(u64::MAX).len() as u64;
    let all = water.link_stats();
    let total = |f: fn(&LinkStats) -> u64| all.iter().map(f).sum::<u64>();
    assert_eq!(total(|s| s.sent), 200 * 3);
    assert_eq!(total(|s| s.in_flight), 0);
    assert_eq!(outcomes, total(|s| s.heard) + total(|s| s.lost_collision));
    for why in [
        Loss::Dropout,
        Loss::OutOfRange,
        Loss::Collision,
        Loss::HalfDuplex,
    ] {
        assert!(
            all.iter().any(|s| s.lost(why) > 0),
            "some {why:?}: {all:#?}"
        );
    }
    assert!(total(|s| s.heard) > 0);
}

/// A busy little exchange: the water's digest after it and what it handed out.
fn exchange(auv1_y_m: f64, beacon_first: bool) -> (u64, Vec<(u8, Outcome)>) {
    let channel = "range_noise_m = 1.0\noutlier_probability = 0.2\ndropout_probability = 0.2\n";
    let positions = [[0.0, 0.0], [900.0, auv1_y_m], [-400.0, 700.0]];
    let mut water = water_at(&mission(2, channel), &positions);
    let mut out = Vec::new();
    for k in 0..20 {
        let (a, b) = (
            data(BEACON, BROADCAST, k * 3 * S, 200 * MS),
            data(AUV2, BEACON, k * 3 * S, 200 * MS),
        );
        let (first, second) = if beacon_first { (a, b) } else { (b, a) };
        water.emit(first).unwrap();
        water.emit(second).unwrap();
        water
            .emit(data(AUV1, AUV2, k * 3 * S + S, 300 * MS))
            .unwrap();
        out.extend(water.due(k * 3 * S + 2 * S));
    }
    (water.digest(), out)
}

#[test]
fn equal_inputs_give_equal_digests_whatever_the_order_within_an_instant() {
    let (digest, out) = exchange(0.0, true);
    assert!(!out.is_empty());
    assert_eq!(exchange(0.0, true), (digest, out.clone()));
    assert_eq!(
        exchange(0.0, false),
        (digest, out),
        "emission order at one instant"
    );
    assert_ne!(exchange(0.5, true).0, digest, "a different truth");
}

proptest! {
    #![proptest_config(test_support::proptest_config(64))]

    /// Random emissions, some in the past, from any address, with random pauses: never a panic, and
    /// the counters always add up to what was emitted and handed out.
    #[test]
    fn random_emissions_never_panic_and_counters_stay_consistent(
        steps in proptest::collection::vec(
            (0u8..6, 0u64..3_000_000_000, 0u64..2_000_000_000, 0u64..2_000_000_000),
            0..60,
        ),
        positions in proptest::collection::vec((-3000.0f64..3000.0, -3000.0f64..3000.0), 4),
    ) {
        let channel = "range_noise_m = 5.0\noutlier_probability = 0.1\ndropout_probability = 0.2\n\
                       max_range_m = 4000.0\nlatency_s = 0.05\n";
        let positions: Vec<[f64; 2]> = positions.iter().map(|&(x, y)| [x, y]).collect();
        let mut water = water_at(&mission(3, channel), &positions);
        let (mut accepted, mut outcomes) = (0u64, 0u64);
        for (from, lead_ns, duration_ns, pause_ns) in steps {
            // Some starts fall before the water's time (pauses move it), some after.
            let start_ns = (water.now_ns() + lead_ns).saturating_sub(1_000_000_000);
            let e = data(from, BROADCAST, start_ns, duration_ns);
            match water.emit(e) {
                Ok(()) => accepted += 1,
                Err(WaterError::InThePast { .. }) => prop_assert!(start_ns < water.now_ns()),
                Err(WaterError::UnknownModem { modem }) => prop_assert!(!(1..=4).contains(&modem)),
                Err(other) => prop_assert!(false, "unexpected {other}"),
            }
            let now_ns = water.now_ns() + pause_ns;
            for (to, o) in water.due(now_ns) {
                let (Outcome::Heard { emission, end_ns, .. } | Outcome::Garbled { emission, end_ns, .. }) = o;
                prop_assert!(end_ns <= now_ns && emission.from != to);
                outcomes += 1;
            }
            let all = water.link_stats();
            prop_assert!(all.iter().all(LinkStats::adds_up), "{:?}", all);
            prop_assert_eq!(all.iter().map(|s| s.sent).sum::<u64>(), accepted * 3);
        }
        outcomes += water.due(u64::MAX).len() as u64;
        let all = water.link_stats();
        prop_assert!(all.iter().all(|s| s.in_flight == 0 && s.adds_up()));
        let handed: u64 = all.iter().map(|s| s.heard + s.lost_collision).sum();
        prop_assert_eq!(outcomes, handed);
        prop_assert_eq!(water.next_due_ns(), None);
    }
}
