//! The simulated world without a bus: beacon kinematics under commands, the turn-rate limit, dead
//! reckoning whose noise matches the planner's α, and the clock's member set.

use navcore::mission::Mission;
use wire::vehicle::BeaconCommand;
use wire::Header;
use world_sim::{clock_members, World, WorldError};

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
fn the_clock_has_one_member_per_process() {
    let m = mission();
    assert_eq!(
        clock_members(&m, &["evaluator".to_owned()]),
        [
            "world-sim",
            "beacon-planner",
            "acoustic-channel-emulator",
            "localizer-auv1",
            "evaluator"
        ]
    );
}
