//! The simulated world without a bus: beacon kinematics under commands, the turn-rate limit, dead
//! reckoning whose noise matches the planner's α, and the node as the driver runs it.

use navcore::mission::Mission;
use wire::node::{Node, Outbox};
use wire::vehicle::{BeaconCommand, NavFix};
use wire::{keys, Header};
use world_sim::{World, WorldError, WorldNode};

fn mission() -> Mission {
    Mission::parse(include_str!("../../../config/paper-1auv.toml"), "t").expect("valid mission")
}

fn command(step: u64, turn_rad: f64) -> BeaconCommand {
    BeaconCommand {
        header: Header { t_ns: 0, seq: step },
        step,
        turn_rad,
        speed_mps: 1.5,
    }
}

#[test]
fn the_beacon_turns_then_runs_one_period() {
    let mut world = World::new(&mission());
    let start = world.advance_to(0);
    assert_eq!(start.nav.position_m, [100.0, 100.0]);
    assert!(
        start.dead_reckoning.is_empty(),
        "no period has ended at t = 0"
    );
    world.on_command(&command(0, 0.5)).unwrap();
    let next = world.advance_to(1);
    // Turn by 0.5 rad, then 15 m along the new heading (τ s_B = 10 × 1.5).
    let expected = [100.0 + 15.0 * 0.5f64.cos(), 100.0 + 15.0 * 0.5f64.sin()];
    assert!((next.nav.position_m[0] - expected[0]).abs() < 1e-9);
    assert!((next.nav.position_m[1] - expected[1]).abs() < 1e-9);
    assert!((next.nav.heading_rad - 0.5).abs() < 1e-12);
    assert_eq!(next.nav.header.t_ns, 10_000_000_000);
    // Without a command the beacon holds its heading.
    let after = world.advance_to(2);
    assert!((after.nav.position_m[0] - expected[0] - 15.0 * 0.5f64.cos()).abs() < 1e-9);
}

#[test]
fn commands_are_clamped_to_the_turn_rate_and_checked() {
    let mut world = World::new(&mission());
    world.advance_to(0);
    world.on_command(&command(0, 2.0)).unwrap();
    assert_eq!(world.clamped_commands(), 1);
    let next = world.advance_to(1);
    assert!(
        (next.nav.heading_rad - 0.7).abs() < 1e-12,
        "φ̇max τ = 0.07 × 10"
    );
    assert_eq!(
        world.on_command(&command(5, 0.1)),
        Err(WorldError::WrongStep {
            expected: 1,
            got: 5
        })
    );
    assert!(matches!(
        world.on_command(&command(1, f64::NAN)),
        Err(WorldError::NonFinite(_))
    ));
}

#[test]
fn dead_reckoning_noise_grows_the_position_error_by_alpha_per_second() {
    let m = mission();
    let mut world = World::new(&m);
    world.advance_to(0);
    let path = &m.auvs[0].path;
    let mut errors = Vec::new();
    for k in 1..=m.model.steps as u64 {
        let out = world.advance_to(k);
        let (id, dr) = &out.dead_reckoning[0];
        assert_eq!(id, "auv1");
        assert_eq!(dr.interval_s, 10.0);
        let t = k as f64 * 10.0;
        let mean = (path.position_at(t) - path.position_at(t - 10.0)) / 10.0;
        errors.push((dr.velocity_mps[0] - mean.x, dr.velocity_mps[1] - mean.y));
        // The truth of the AUV is its planned path.
        let truth = &out.truths.iter().find(|(n, _)| n == "auv1").unwrap().1;
        assert!((truth.position_m[0] - path.position_at(t).x).abs() < 1e-9);
    }
    // Velocity noise of variance α/τ per axis: a position error of variance α per second.
    let n = errors.len() as f64;
    let var_x = errors.iter().map(|e| e.0 * e.0).sum::<f64>() / n;
    let var_y = errors.iter().map(|e| e.1 * e.1).sum::<f64>() / n;
    for var in [var_x, var_y] {
        assert!(
            (var - 0.01).abs() < 0.0015,
            "variance {var}, expected α/τ = 0.01"
        );
    }
    // The same seed gives the same noise.
    let mut again = World::new(&m);
    again.advance_to(0);
    let first = again.advance_to(1).dead_reckoning[0].1.velocity_mps;
    assert_eq!(
        first[0] - (path.position_at(10.0) - path.position_at(0.0)).x / 10.0,
        errors[0].0
    );
}

#[test]
fn the_node_publishes_each_step_at_its_time_and_refuses_bad_commands_without_stopping() {
    let m = mission();
    let mut node = WorldNode::new(&m);
    assert_eq!(node.next_event_ns(), Some(0));
    let mut out = Outbox::default();
    node.step(0, vec![], &mut out).unwrap();
    let keys_out: Vec<&str> = out.publications.iter().map(|p| p.key.as_str()).collect();
    assert_eq!(
        keys_out,
        [
            keys::truth("paper-1auv", "beacon"),
            keys::truth("paper-1auv", "auv1"),
            keys::beacon_nav("paper-1auv"),
        ]
    );
    assert_eq!(node.next_event_ns(), Some(10_000_000_000));
    // Woken early (the wall clock's rounding): nothing happens before the step's time.
    let mut early = Outbox::default();
    node.step(9_999_999_999, vec![], &mut early).unwrap();
    assert!(early.publications.is_empty());
    // A command for another step is refused and counted; a good one republishes the beacon's truth.
    let mut out = Outbox::default();
    node.step(
        1_000,
        vec![command(5, 0.1), command(0, f64::NAN), command(0, 0.3)],
        &mut out,
    )
    .unwrap();
    assert_eq!(out.rejections.len(), 2, "{:?}", out.rejections);
    assert!(
        out.rejections[0].reason.contains("step 5"),
        "{:?}",
        out.rejections
    );
    assert_eq!(out.publications.len(), 1);
    // The step after: the beacon turned by the (clamped) command.
    let mut out = Outbox::default();
    node.step(10_000_000_000, vec![], &mut out).unwrap();
    let nav = out
        .publications
        .iter()
        .find(|p| p.key == keys::beacon_nav("paper-1auv"))
        .unwrap();
    let nav: NavFix = wire::decode(&nav.payload).unwrap();
    assert!((nav.heading_rad - 0.3).abs() < 1e-12, "{}", nav.heading_rad);
    assert_eq!(
        out.publications.len(),
        4,
        "truths of both, the fix and the AUV's dead reckoning"
    );
    // A payload the node does not read is refused at decoding.
    assert!(node.decode(&keys::beacon_nav("paper-1auv"), &[]).is_err());
}
