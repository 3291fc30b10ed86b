//! `navstack plan` with the planning options of DESIGN 5.10 (`--model`, `--objective`,
//! `--cost-to-go-steps`), and `navstack experiment beyond --json`, as users see them.

use std::process::{Command, Output};

use serde_json::Value;

fn navstack(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_navstack"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("navstack runs")
}

fn json_of(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "navstack failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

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
