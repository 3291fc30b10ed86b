//! `navstack plan` with the planning options of DESIGN 5.10 (`--model`, `--objective`,
//! `--cost-to-go-steps`), and `navstack experiment beyond --json`, as users see them.

use serde_json::Value;

mod common;
use common::{json_of, navstack_output as navstack};

fn rms(v: &Value) -> f64 {
    v["auvs"][0]["rms_error_m"].as_f64().expect("an RMS error")
}

/// The paper's LA-4 A=3 with the ellipse (3.59 m, its own model's error) against the covariance model
/// with a 16-step cost-to-go (sqrt(trace P), about 3.26 m); and the flags override the mission file.
#[test]
fn plan_flags_change_the_model_and_the_cost_to_go() {
    let paper = json_of(&navstack(&["plan", "config/paper-1auv.toml", "--json"]));
    let beyond = json_of(&navstack(&[
        "plan",
        "config/paper-1auv.toml",
        "--json",
        "--model",
        "covariance",
        "--cost-to-go-steps",
        "16",
    ]));
    assert!((rms(&paper) - 3.59).abs() < 0.01, "{}", rms(&paper));
    assert!(rms(&beyond) < 3.3, "{}", rms(&beyond));
    assert!(beyond["distance_m"]["min"].as_f64().unwrap() >= 100.0 - 1e-6);
    let max = json_of(&navstack(&[
        "plan",
        "config/paper-2auv.toml",
        "--json",
        "--objective",
        "max",
        "--strategy",
        "la2",
    ]));
    assert_eq!(max["auvs"].as_array().unwrap().len(), 2);
}

/// A bad value is refused, naming what was expected.
#[test]
fn bad_option_values_are_refused_with_the_expected_values() {
    let out = navstack(&["plan", "--model", "gaussian"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("gaussian") && err.contains("covariance"),
        "{err}"
    );
    let out = navstack(&["plan", "--objective", "min"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("\"max\""));
    let out = navstack(&[
        "plan",
        "crates/navcore/tests/missions/invalid-planner-model.toml",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("planner.model"));
}

/// The beacon's `(x, y)` at every step of a run's `track-beacon.csv`.
fn beacon_track(dir: &std::path::Path) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(dir.join("track-beacon.csv")).expect("the beacon's track");
    text.lines()
        .skip(1)
        .map(|line| {
            let cols: Vec<f64> = line
                .split(',')
                .map(|c| c.parse().expect("a number"))
                .collect();
            (cols[2], cols[3])
        })
        .collect()
}

/// `config/geofenced.toml` run end to end: the beacon, which crosses the square over the survey's
/// middle 88 times in the default mission, stays out of it but for three least-violation fallbacks
/// within 2 m of its edge (where keeping out would take it within Dmin of the AUV), never leaves the
/// keep-in box, and both fences are drawn on run.svg and run.png.
#[test]
fn a_geofenced_run_keeps_the_beacon_out_and_draws_the_fences() {
    let root = tempfile::tempdir().expect("a scratch directory");
    let inside_square = |track: &[(f64, f64)], margin: f64| {
        let lo = 175.0 + margin;
        let hi = 325.0 - margin;
        track
            .iter()
            .filter(|(x, y)| (lo..=hi).contains(x) && (lo..=hi).contains(y))
            .count()
    };
    let mut tracks = Vec::new();
    for mission in ["config/default.toml", "config/geofenced.toml"] {
        let out = root.path().join(mission.replace('/', "-"));
        let run = navstack(&[
            "run",
            mission,
            "--in-process",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ]);
        json_of(&run);
        tracks.push((out.clone(), beacon_track(&out)));
    }
    let (plain_dir, plain) = &tracks[0];
    let (fenced_dir, fenced) = &tracks[1];
    assert_eq!(fenced.len(), 721);
    assert!(
        inside_square(plain, 0.0) > 50,
        "{}",
        inside_square(plain, 0.0)
    );
    assert!(
        inside_square(fenced, 0.0) <= 3,
        "{}",
        inside_square(fenced, 0.0)
    );
    assert_eq!(
        inside_square(fenced, 2.0),
        0,
        "deeper than 2 m into the keep-out square"
    );
    assert!(
        fenced
            .iter()
            .all(|(x, y)| (-150.0..=650.0).contains(x) && (-150.0..=650.0).contains(y)),
        "out of the keep-in box"
    );
    let svg = std::fs::read_to_string(fenced_dir.join("run.svg")).expect("run.svg");
    assert!(svg.contains("Geofence 0 (keep in)") && svg.contains("Geofence 1 (keep out)"));
    let plain_svg = std::fs::read_to_string(plain_dir.join("run.svg")).expect("run.svg");
    assert!(!plain_svg.contains("Geofence"));
    assert!(fenced_dir.join("run.png").is_file());
}

/// Issue 11's targets, met by the greedy rollout (straight on is worse in the same settings):
/// one AUV at 1.5 m/s ≤ 3.15 m, two AUVs at 2 m/s ≤ 3.55 m each, in sqrt(trace P).
#[test]
fn the_greedy_rollout_meets_the_planning_targets() {
    let plan = |mission: &str, extra: &[&str], policy: &str| {
        let mut args = vec![
            "plan",
            mission,
            "--json",
            "--model",
            "covariance",
            "--cost-to-go-steps",
            "16",
            "--cost-to-go-policy",
            policy,
        ];
        args.extend_from_slice(extra);
        let v = json_of(&navstack(&args));
        v["auvs"]
            .as_array()
            .expect("AUVs")
            .iter()
            .map(|a| a["rms_error_m"].as_f64().expect("an RMS error"))
            .collect::<Vec<_>>()
    };
    let one = ["--strategy", "la6", "--actions", "3"];
    let greedy = plan("config/paper-1auv.toml", &one, "greedy");
    let straight = plan("config/paper-1auv.toml", &one, "straight");
    assert!(greedy[0] <= 3.15, "{greedy:?}");
    assert!(straight[0] > greedy[0] + 0.02, "{straight:?} vs {greedy:?}");

    let two = [
        "--strategy",
        "la3",
        "--actions",
        "5",
        "--beacon-speed",
        "2.0",
    ];
    let greedy = plan("config/paper-2auv.toml", &two, "greedy");
    assert!(greedy.iter().all(|&e| e <= 3.55), "{greedy:?}");
    let bad = navstack(&["plan", "--cost-to-go-policy", "sideways"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected \"straight\" or \"greedy\""));
}
