//! Mission files: loaded from disk with errors that name the file, or taken from the ones built in.

use std::path::Path;

use navcore::mission::Mission;

use crate::cli::PlannerOverrides;

/// The built-in default mission, `config/default.toml`.
pub const DEFAULT_MISSION: &str = include_str!("../config/default.toml");
/// The paper's one-AUV scenario, `config/paper-1auv.toml`.
pub const PAPER_1AUV: &str = include_str!("../config/paper-1auv.toml");
/// The paper's two-AUV scenario, `config/paper-2auv.toml`.
pub const PAPER_2AUV: &str = include_str!("../config/paper-2auv.toml");

/// Input the user must fix: the process exits with status 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// Loads and validates the mission at `path`, or the built-in default without one.
pub fn load(path: Option<&Path>) -> Result<Mission, BadInput> {
    match path {
        None => parse_builtin(DEFAULT_MISSION, "config/default.toml"),
        Some(path) => bus::process::load_mission(path).map_err(|e| BadInput(e.to_string())),
    }
}

/// Parses a built-in mission; `origin` names it in errors.
pub fn parse_builtin(text: &str, origin: &str) -> Result<Mission, BadInput> {
    Mission::parse(text, "builtin")
        .map_err(|e| BadInput(format!("built-in mission `{origin}`: {e}")))
}

/// Applies the command line's overrides to `mission`.
pub fn apply(mission: &mut Mission, overrides: &PlannerOverrides) {
    if let Some(strategy) = overrides.strategy {
        mission.planner.strategy = strategy;
    }
    if let Some(actions) = overrides.actions {
        mission.planner.actions = actions as usize;
    }
    if let Some(speed) = overrides.beacon_speed {
        mission.beacon.speed_mps = speed;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_missions_parse() {
        for (text, origin) in [
            (DEFAULT_MISSION, "default"),
            (PAPER_1AUV, "paper-1auv"),
            (PAPER_2AUV, "paper-2auv"),
        ] {
            let mission = parse_builtin(text, origin).expect("built-in missions are valid");
            assert_eq!(mission.name, origin);
        }
    }

    #[test]
    fn the_default_mission_is_the_paper_mission_online_with_a_realistic_channel() {
        let default = parse_builtin(DEFAULT_MISSION, "default").unwrap();
        let paper = parse_builtin(PAPER_1AUV, "paper-1auv").unwrap();
        assert_eq!(default.model, paper.model);
        assert_eq!(default.beacon, paper.beacon);
        assert_eq!(default.auvs, paper.auvs);
        assert_eq!(default.planner.mode, navcore::mission::Mode::Online);
        assert_eq!(
            default.channel.dropout,
            navcore::channel::DropoutModel::Constant { probability: 0.1 }
        );
        assert_eq!(default.channel.range_noise_m, 1.0);
        assert_eq!(default.channel.sound_speed_mps, 1500.0);
    }
}
