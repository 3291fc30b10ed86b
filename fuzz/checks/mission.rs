//! The properties of the mission file's parser, asserted on any text: what the `mission` fuzz target and
//! the stable fallback (`crates/navcore/tests/fuzz_inputs.rs`) both run. Public API of navcore only; the
//! same file is compiled into the fuzz crate and, by `#[path]`, into navcore's test.

#![allow(dead_code)]

use navcore::mission::{Mission, MissionError};

/// `Mission::parse(text, "fuzz")` on any UTF-8 text (other bytes are skipped: a mission file is text):
///
/// - it returns (no panic, no abort: an allocation it cannot make is an abort), and gives the same
///   answer twice;
/// - a refusal names what is wrong: `key `…`` for the key at fault (the key the error reports, as the
///   file spells it) or `line N` for a syntax error, with N a line of the file, and a non-empty reason;
/// - a mission it accepts has a usable name, at least one AUV with unique usable ids, each with at
///   least one finite waypoint, finite and positive model numbers, and planner ranges in order.
pub fn check_mission(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let parsed = Mission::parse(text, "fuzz");
    match &parsed {
        Err(e) => check_error(text, e),
        Ok(m) => check_mission_values(m),
    }
    assert_eq!(
        Mission::parse(text, "fuzz"),
        parsed,
        "parsing is not deterministic"
    );
}

fn check_error(text: &str, e: &MissionError) {
    let shown = e.to_string();
    match e {
        MissionError::Syntax { key, line, message } => {
            assert!(
                !message.trim().is_empty(),
                "a syntax error without a reason: {shown}"
            );
            if let Some(k) = key {
                assert!(shown.contains(&format!("key `{k}`")), "{shown}");
            }
            if let Some(l) = line {
                let lines = text.matches('\n').count() + 1;
                assert!(
                    (1..=lines).contains(l),
                    "line {l} of a {lines}-line file: {shown}"
                );
                assert!(shown.starts_with(&format!("line {l}")), "{shown}");
            }
        }
        MissionError::Invalid { key, problem } => {
            assert!(!key.is_empty() && !problem.trim().is_empty(), "{shown}");
            assert!(shown.starts_with(&format!("key `{key}`")), "{shown}");
        }
    }
    assert_eq!(
        e.key(),
        match e {
            MissionError::Syntax { key, .. } => key.as_deref(),
            MissionError::Invalid { key, .. } => Some(key.as_str()),
        }
    );
}

fn usable_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

fn check_mission_values(m: &Mission) {
    assert!(usable_name(&m.name), "name {:?}", m.name);
    assert!(!m.auvs.is_empty(), "a mission without AUVs");
    for (i, a) in m.auvs.iter().enumerate() {
        assert!(usable_name(&a.id), "auv id {:?}", a.id);
        assert!(
            m.auvs[..i].iter().all(|b| b.id != a.id),
            "auv id {:?} twice",
            a.id
        );
        let w = a.path.waypoints_m();
        assert!(!w.is_empty(), "auv {:?} without waypoints", a.id);
        let finite =
            w.iter().all(|p| p.x.is_finite() && p.y.is_finite()) && a.path.length_m().is_finite();
        assert!(
            finite,
            "auv {:?}: a waypoint that is not finite, or a path of infinite length ({} m)",
            a.id,
            a.path.length_m()
        );
        assert!(
            a.path.speed_mps() >= 0.0 && a.path.speed_mps().is_finite(),
            "auv {:?} speed {}",
            a.id,
            a.path.speed_mps()
        );
    }
    let p = m.scenario_params();
    for (what, v) in [
        ("tau_s", p.tau_s),
        ("range_sigma_m", p.range_sigma_m),
        ("beacon_speed_mps", p.beacon_speed_mps),
        ("max_range_m", p.max_range_m),
    ] {
        assert!(v.is_finite() && v > 0.0, "{what} = {v}");
    }
    assert!(
        p.steps >= 1 && p.actions >= 1,
        "steps {} actions {}",
        p.steps,
        p.actions
    );
    assert!(
        p.min_range_m >= 0.0 && p.min_range_m < p.max_range_m,
        "ranges {} .. {}",
        p.min_range_m,
        p.max_range_m
    );
    assert!(p.alpha_m2_per_s >= 0.0 && p.alpha_m2_per_s.is_finite());
    assert_eq!(m.initial_ellipses().len(), m.auvs.len());
}
