//! Every `tests/missions/*.toml` case: `valid-*` files parse, `invalid-*` files fail with an error that
//! names the key (or line) given in their first line, `# expect: KEY`.

use std::path::Path;

use navcore::mission::Mission;

fn cases() -> Vec<(String, String, String)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/missions");
    let mut cases: Vec<_> = std::fs::read_dir(&dir)
        .expect("the case directory exists")
        .map(|e| e.expect("a readable entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .map(|p| {
            let text = std::fs::read_to_string(&p).expect("a readable case");
            let expect = text
                .lines()
                .next()
                .and_then(|l| l.strip_prefix("# expect: "))
                .unwrap_or_else(|| panic!("{} lacks its `# expect:` line", p.display()))
                .to_owned();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                expect,
                text,
            )
        })
        .collect();
    cases.sort();
    assert!(cases.len() >= 20, "the cases are all there");
    cases
}

#[test]
fn valid_cases_parse() {
    for (file, expect, text) in cases().into_iter().filter(|c| c.0.starts_with("valid-")) {
        assert_eq!(expect, "ok", "{file}");
        if let Err(e) = Mission::parse(&text, "case") {
            panic!("{file}: {e}");
        }
    }
}

#[test]
fn invalid_cases_name_the_key() {
    for (file, expect, text) in cases().into_iter().filter(|c| c.0.starts_with("invalid-")) {
        let err = Mission::parse(&text, "case").expect_err(&file);
        let shown = err.to_string();
        if let Some(line) = expect.strip_prefix("line ") {
            assert!(
                shown.starts_with(&format!("line {line}")),
                "{file}: {shown}"
            );
        } else {
            assert_eq!(err.key(), Some(expect.as_str()), "{file}: {shown}");
            assert!(
                shown.contains(&format!("`{expect}`")),
                "{file}: the message names the key: {shown}"
            );
        }
    }
}

#[test]
fn shipped_mission_files_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
    for name in ["default.toml", "paper-1auv.toml", "paper-2auv.toml"] {
        let text = std::fs::read_to_string(dir.join(name)).expect("shipped mission");
        let m = Mission::parse(&text, "x").unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(m.model.steps, 720);
    }
}

#[test]
fn the_paper_geometry_is_what_the_files_say() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
    let one = Mission::parse(
        &std::fs::read_to_string(dir.join("paper-1auv.toml")).unwrap(),
        "x",
    )
    .unwrap();
    let wp = one.auvs[0].path.waypoints_m();
    assert_eq!(wp.len(), 26);
    let (min_y, max_y) = wp
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.y), b.max(p.y)));
    let (min_x, max_x) = wp
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.x), b.max(p.x)));
    assert!(
        (min_x, max_x, min_y).0.abs() < 1e-9 && (max_x - 500.0).abs() < 1e-9 && min_y.abs() < 1e-9
    );
    assert!((max_y - 480.0).abs() < 1e-9);
    let two = Mission::parse(
        &std::fs::read_to_string(dir.join("paper-2auv.toml")).unwrap(),
        "x",
    )
    .unwrap();
    let a1 = two.auvs[0].path.waypoints_m();
    let a2 = two.auvs[1].path.waypoints_m();
    assert!(
        (a1[1].x + 350.0).abs() < 1e-9 && (a1[2].y - 30.0).abs() < 1e-9,
        "AUV 1 goes −x, steps +y"
    );
    assert!(
        (a2[1].x - 350.0).abs() < 1e-9 && (a2[2].y - 30.0).abs() < 1e-9,
        "AUV 2 goes +x, steps +y"
    );
}

#[test]
fn the_channel_table_builds_the_loss_model() {
    use navcore::channel::DropoutModel;
    let base = "[beacon]\nstart_m = [0.0, 0.0]\n[[auv]]\nid = \"a\"\nwaypoints_m = [[0.0, 0.0]]\n";
    let with = |channel: &str| {
        Mission::parse(&format!("{base}[channel]\n{channel}\n"), "x")
            .unwrap()
            .channel
            .dropout
    };
    assert_eq!(
        with("dropout_probability = 0.2"),
        DropoutModel::Constant { probability: 0.2 }
    );
    assert_eq!(
        with("dropout_probability = 0.1\ndropout_model = \"range\"\nmax_range_m = 2000.0\ndropout_at_max_range = 0.9"),
        DropoutModel::RangeDependent { at_zero: 0.1, at_max_range: 0.9, exponent: 2.0, max_range_m: 2000.0 }
    );
    assert_eq!(
        with("dropout_model = \"burst\"\nburst_mean_frames = 4.0\nburst_fraction = 0.25"),
        DropoutModel::Burst {
            loss_good: 0.0,
            loss_bad: 1.0,
            mean_burst_frames: 4.0,
            bad_fraction: 0.25
        }
    );
}

/// The planning options of DESIGN 5.10 reach the mission: model, objective, cost-to-go, weights (kept
/// only when not all 1) and geofences; the defaults are the paper's.
#[test]
fn planning_options_are_read() {
    use navcore::options::{ErrorModel, GeofenceKind, Objective, PlanningOptions};
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/missions");
    let text = std::fs::read_to_string(dir.join("valid-planning-options.toml")).unwrap();
    let m = Mission::parse(&text, "case").unwrap();
    assert_eq!(m.planning.model, ErrorModel::Covariance);
    assert_eq!(m.planning.objective, Objective::Max);
    assert_eq!(m.planning.cost_to_go_steps, 16);
    assert_eq!(m.planning.weights, vec![2.0, 1.0]);
    assert_eq!(m.planning.geofences.len(), 2);
    assert_eq!(m.planning.geofences[1].kind, GeofenceKind::KeepOut);
    assert_eq!(m.scenario().options(), &m.planning);
    let text = std::fs::read_to_string(dir.join("valid-minimal.toml")).unwrap();
    let m = Mission::parse(&text, "case").unwrap();
    assert_eq!(m.planning, PlanningOptions::default());
}
