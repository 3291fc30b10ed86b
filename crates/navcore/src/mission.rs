//! The mission file (DESIGN.md 5.3): TOML parsed with unknown keys rejected, then validated into typed
//! values. Errors name the key, the bad value and what was expected; the caller adds the file name.

use serde::Deserialize;

use crate::beacon::BeaconState;
use crate::channel::DropoutModel;
use crate::ellipse::ErrorEllipse;
use crate::geometry::Vec2;
use crate::options::{
    ErrorModel, Geofence, GeofenceKind, Objective, PlanningOptions, RolloutPolicy,
    MAX_COST_TO_GO_STEPS,
};
use crate::planner::Strategy;
use crate::scenario::{Scenario, ScenarioParams};
use crate::survey::{Lawnmower, StepSide, SurveyPath};

/// What is wrong with a mission file.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MissionError {
    /// The text is not TOML, or does not have the mission's shape (an unknown key, a wrong type, a missing
    /// required key).
    #[error("{}{}: {message}", line.map(|l| format!("line {l}, ")).unwrap_or_default(), key.as_deref().map(|k| format!("key `{k}`")).unwrap_or_else(|| "syntax".into()))]
    Syntax {
        /// The dotted path of the key at fault, where known.
        key: Option<String>,
        /// The 1-based line of the fault, where known.
        line: Option<usize>,
        /// What the parser expected.
        message: String,
    },
    /// A key holds a value outside what the mission can use.
    #[error("key `{key}`: {problem}")]
    Invalid {
        /// The dotted path of the key at fault.
        key: String,
        /// The bad value and what was expected.
        problem: String,
    },
}

impl MissionError {
    /// The dotted path of the key at fault, where known.
    pub fn key(&self) -> Option<&str> {
        match self {
            MissionError::Syntax { key, .. } => key.as_deref(),
            MissionError::Invalid { key, .. } => Some(key),
        }
    }
}

/// How the beacon planner runs in `navstack run`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Decide step by step, correcting the model with the AUVs' error reports.
    Online,
    /// Plan the whole path before the mission, then follow it.
    Offline,
}

/// The planner's error model (the paper's Table I).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModelParams {
    /// τ, the ping and decision period (s).
    pub tau_s: f64,
    /// T, the mission length in steps.
    pub steps: usize,
    /// σ, the standard deviation of a range (m).
    pub range_sigma_m: f64,
    /// α, the growth of dead-reckoning variance (m²/s).
    pub alpha_m2_per_s: f64,
    /// ε0, the initial error in both axes (m).
    pub initial_error_m: f64,
}

/// The beacon vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeaconParams {
    /// Where it starts (m).
    pub start_m: Vec2,
    /// Its initial heading, radians from east.
    pub heading_rad: f64,
    /// s_B (m/s).
    pub speed_mps: f64,
    /// φ̇max (rad/s).
    pub max_turn_rate_rad_per_s: f64,
}

/// The beacon's path planner.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannerParams {
    /// Greedy or LA-L.
    pub strategy: Strategy,
    /// A, the number of turn angles.
    pub actions: usize,
    /// Dmin (m).
    pub min_range_m: f64,
    /// Dmax (m).
    pub max_range_m: f64,
    /// Online or offline.
    pub mode: Mode,
}

/// The acoustic channel the emulator reproduces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChannelParams {
    /// c (m/s).
    pub sound_speed_mps: f64,
    /// Fixed latency added to every frame (s).
    pub latency_s: f64,
    /// Gaussian σ of a measured range (m).
    pub range_noise_m: f64,
    /// Probability that a range is an outlier.
    pub outlier_probability: f64,
    /// Beyond this range nothing is heard (m).
    pub max_range_m: f64,
    /// How frames are lost, per frame and receiver, built from the `dropout_*` and `burst_*` keys
    /// (`dropout_probability` is the constant model's p, the range model's p at range 0, and the burst
    /// model's loss between bursts).
    pub dropout: DropoutModel,
}

/// How an AUV measures its range to the beacon.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RangingMode {
    /// One-way travel time with synchronised clocks: range = c × (arrival − the ping's transmit time).
    Owtt,
    /// Two-way travel time: the AUV interrogates the beacon's modem, which replies; no clock
    /// synchronisation needed.
    Twtt,
}

/// The `[ranging]` table: how ranges are measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangingParams {
    /// One-way or two-way travel time.
    pub mode: RangingMode,
    /// How long after its decision at t_k the beacon's ping leaves (s): the ping carries that
    /// transmit time and the beacon's position then. 0 in simulation; a modem that transmits
    /// synchronously on its PPS edge needs the command ahead of the edge (the Micro-Modem: at least
    /// half a second), so the field and rehearsal use 1 s.
    pub ping_delay_s: f64,
}

/// The longest `[ranging] ping_delay_s` (s): the ping is stamped with its transmit time, and the
/// wall-clock driver refuses messages stamped more than 2 s of wall time ahead of its own clock.
pub const MAX_PING_DELAY_S: f64 = 1.0;

/// The most legs a lawn-mower may have (a survey of 10 000 legs is beyond any AUV's battery; more is a
/// typo, and would take memory without bound: found by fuzz/'s `mission`).
pub const MAX_LEGS: usize = 10_000;

/// Which acoustic modem a vehicle's gateway drives (and modem-sim simulates).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize, serde::Serialize)]
pub enum ModemKind {
    /// WHOI Micro-Modem 1 or 2 (NMEA 0183 sentences).
    #[serde(rename = "micromodem")]
    MicroModem,
    /// EvoLogics S2C (AT commands).
    #[serde(rename = "evologics")]
    EvoLogics,
}

impl ModemKind {
    /// The name used on the command line and in the mission file.
    pub fn name(self) -> &'static str {
        match self {
            ModemKind::MicroModem => "micromodem",
            ModemKind::EvoLogics => "evologics",
        }
    }
}

impl std::fmt::Display for ModemKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ModemKind {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "micromodem" => Ok(ModemKind::MicroModem),
            "evologics" => Ok(ModemKind::EvoLogics),
            other => Err(format!(
                "unknown modem `{other}`: expected micromodem or evologics"
            )),
        }
    }
}

/// The `[modem]` table: what the gateways need to know about the modems.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModemParams {
    /// The modem kind (the gateway's `--modem` overrides it).
    pub kind: ModemKind,
    /// Micro-Modem packet rate for frames longer than one rate-0 frame (1 to 6).
    pub rate: u8,
    /// Micro-Modem 2 rather than Micro-Modem 1 (how the clock is set).
    pub micromodem2: bool,
    /// How long a modem may take to answer a command (s).
    pub command_timeout_s: f64,
}

/// A mission's frame key (256 bits), once read from its file. Its `Debug` does not show it.
#[derive(Clone, PartialEq, Eq)]
pub struct FrameKeyBytes(pub [u8; 32]);

impl std::fmt::Debug for FrameKeyBytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FrameKeyBytes(..)")
    }
}

/// The `[security]` table: authenticated acoustic frames (DESIGN 5.8).
#[derive(Clone, Debug, PartialEq)]
pub struct SecurityParams {
    /// The frame key's file, as the mission file gives it (relative to the mission file's directory):
    /// with one, pings and reports are sealed and checked (`wire::auth`).
    pub frame_key_file: Option<String>,
    /// How far (s) a frame's own time may be from its receiver's clock (default: τ).
    pub freshness_window_s: f64,
    /// The key itself: read by whoever reads the mission file from disk (parsing text reads no file).
    pub frame_key: Option<FrameKeyBytes>,
}

/// One survey AUV.
#[derive(Clone, Debug, PartialEq)]
pub struct AuvSpec {
    /// Unique name, used in key expressions.
    pub id: String,
    /// Its planned path.
    pub path: SurveyPath,
}

/// A validated mission.
#[derive(Clone, Debug, PartialEq)]
pub struct Mission {
    /// Used in key expressions and run directory names.
    pub name: String,
    /// Every random stream derives from it.
    pub seed: u64,
    /// The planner's error model.
    pub model: ModelParams,
    /// The beacon vehicle.
    pub beacon: BeaconParams,
    /// The beacon's planner.
    pub planner: PlannerParams,
    /// The acoustic channel.
    pub channel: ChannelParams,
    /// How ranges are measured.
    pub ranging: RangingParams,
    /// The modems of the field and of rehearsals.
    pub modem: ModemParams,
    /// Authenticated acoustic frames.
    pub security: SecurityParams,
    /// The survey AUVs, at least one.
    pub auvs: Vec<AuvSpec>,
    /// The planner's options beyond the paper (DESIGN 5.10): `[planner] model`, `objective`,
    /// `cost_to_go_steps`, `cost_to_go_policy`, `[[auv]] weight` and `[[geofence]]`; the defaults are
    /// the paper.
    pub planning: PlanningOptions,
}

impl Mission {
    /// Parses and validates a mission file's text. `default_name` names the mission when the file has
    /// no `name` key (callers pass the file's stem).
    pub fn parse(text: &str, default_name: &str) -> Result<Self, MissionError> {
        let raw: RawMission = parse_raw(text)?;
        raw.validate(default_name)
    }

    /// The planning problem of this mission.
    pub fn scenario(&self) -> Scenario {
        let paths: Vec<SurveyPath> = self.auvs.iter().map(|a| a.path.clone()).collect();
        Scenario::new(self.scenario_params(), &paths)
            .with_range_turns(self.range_turns())
            .with_options(self.planning.clone())
    }

    /// How many pings an AUV waits between its ranges: 1 with one-way travel time (every AUV hears
    /// every ping), the number of AUVs with two-way travel time (one AUV interrogates the beacon per
    /// ping, in turn: the AUV with index k mod N after ping k).
    pub fn range_turns(&self) -> usize {
        match self.ranging.mode {
            RangingMode::Owtt => 1,
            RangingMode::Twtt => self.auvs.len().max(1),
        }
    }

    /// The numbers of [`Self::scenario`].
    pub fn scenario_params(&self) -> ScenarioParams {
        ScenarioParams {
            tau_s: self.model.tau_s,
            steps: self.model.steps,
            range_sigma_m: self.model.range_sigma_m,
            alpha_m2_per_s: self.model.alpha_m2_per_s,
            beacon_speed_mps: self.beacon.speed_mps,
            max_turn_rate_rad_per_s: self.beacon.max_turn_rate_rad_per_s,
            actions: self.planner.actions,
            min_range_m: self.planner.min_range_m,
            max_range_m: self.planner.max_range_m,
        }
    }

    /// The beacon at step 0.
    pub fn beacon_start(&self) -> BeaconState {
        BeaconState::new(self.beacon.start_m, self.beacon.heading_rad)
    }

    /// Every AUV's ellipse at step 0: a circle of radius ε0.
    pub fn initial_ellipses(&self) -> Vec<ErrorEllipse> {
        vec![ErrorEllipse::circle(self.model.initial_error_m); self.auvs.len()]
    }
}

fn parse_raw(text: &str) -> Result<RawMission, MissionError> {
    let line_of = |span: Option<std::ops::Range<usize>>| {
        span.map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
    };
    let de = toml::Deserializer::parse(text).map_err(|e| MissionError::Syntax {
        key: None,
        line: line_of(e.span()),
        message: e.message().to_owned(),
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        MissionError::Syntax {
            key: (path != ".").then_some(path),
            line: line_of(inner.span()),
            message: inner.message().to_owned(),
        }
    })
}

// The file's shape. Defaults are the paper's Table I where it gives one.

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMission {
    name: Option<String>,
    #[serde(default = "defaults::seed")]
    seed: u64,
    #[serde(default)]
    model: RawModel,
    beacon: RawBeacon,
    #[serde(default)]
    planner: RawPlanner,
    #[serde(default)]
    channel: RawChannel,
    #[serde(default)]
    ranging: RawRanging,
    #[serde(default)]
    modem: RawModem,
    #[serde(default)]
    security: RawSecurity,
    #[serde(default)]
    auv: Vec<RawAuv>,
    #[serde(default)]
    geofence: Vec<RawGeofence>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGeofence {
    kind: GeofenceKind,
    polygon_m: Vec<[f64; 2]>,
}

/// The most vertices a geofence may have (each costs the planner time at every node).
pub const MAX_GEOFENCE_VERTICES: usize = 1000;

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawSecurity {
    frame_key_file: Option<String>,
    freshness_window_s: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawRanging {
    mode: RangingMode,
    ping_delay_s: f64,
}

impl Default for RawRanging {
    fn default() -> Self {
        Self {
            mode: RangingMode::Owtt,
            ping_delay_s: 0.0,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawModem {
    kind: ModemKind,
    rate: i64,
    micromodem2: bool,
    command_timeout_s: f64,
}

impl Default for RawModem {
    fn default() -> Self {
        Self {
            kind: ModemKind::MicroModem,
            rate: 1,
            micromodem2: true,
            command_timeout_s: 5.0,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawModel {
    tau_s: f64,
    steps: i64,
    range_sigma_m: f64,
    alpha_m2_per_s: f64,
    initial_error_m: f64,
}

impl Default for RawModel {
    fn default() -> Self {
        Self {
            tau_s: 10.0,
            steps: 720,
            range_sigma_m: 1.0,
            alpha_m2_per_s: 0.1,
            initial_error_m: 1.0,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBeacon {
    start_m: [f64; 2],
    #[serde(default)]
    heading_rad: f64,
    #[serde(default = "defaults::speed_mps")]
    speed_mps: f64,
    #[serde(default = "defaults::max_turn_rate")]
    max_turn_rate_rad_per_s: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawPlanner {
    strategy: String,
    actions: i64,
    min_range_m: f64,
    max_range_m: f64,
    mode: Mode,
    model: ErrorModel,
    objective: Objective,
    cost_to_go_steps: i64,
    cost_to_go_policy: RolloutPolicy,
}

impl Default for RawPlanner {
    fn default() -> Self {
        Self {
            strategy: "la4".into(),
            actions: 3,
            min_range_m: 100.0,
            max_range_m: 1000.0,
            mode: Mode::Online,
            model: ErrorModel::Ellipse,
            objective: Objective::Sum,
            cost_to_go_steps: 0,
            cost_to_go_policy: RolloutPolicy::Straight,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawChannel {
    sound_speed_mps: f64,
    latency_s: f64,
    range_noise_m: f64,
    outlier_probability: f64,
    dropout_probability: f64,
    max_range_m: f64,
    dropout_model: String,
    dropout_at_max_range: f64,
    dropout_range_exponent: f64,
    burst_mean_frames: f64,
    burst_fraction: f64,
}

impl Default for RawChannel {
    fn default() -> Self {
        Self {
            sound_speed_mps: 1500.0,
            latency_s: 0.0,
            range_noise_m: 1.0,
            outlier_probability: 0.0,
            dropout_probability: 0.0,
            max_range_m: 3000.0,
            dropout_model: "constant".into(),
            dropout_at_max_range: 1.0,
            dropout_range_exponent: 2.0,
            burst_mean_frames: 5.0,
            burst_fraction: 0.1,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAuv {
    id: String,
    #[serde(default = "defaults::speed_mps")]
    speed_mps: f64,
    waypoints_m: Option<Vec<[f64; 2]>>,
    lawnmower: Option<RawLawnmower>,
    #[serde(default = "defaults::weight")]
    weight: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLawnmower {
    origin_m: [f64; 2],
    leg_m: f64,
    spacing_m: f64,
    legs: i64,
    #[serde(default)]
    leg_heading_rad: f64,
    #[serde(default = "defaults::step_side")]
    step_side: String,
}

mod defaults {
    pub fn seed() -> u64 {
        1
    }
    pub fn speed_mps() -> f64 {
        1.5
    }
    pub fn max_turn_rate() -> f64 {
        0.07
    }
    pub fn weight() -> f64 {
        1.0
    }
    pub fn step_side() -> String {
        "left".into()
    }
}

fn invalid(key: impl Into<String>, problem: impl Into<String>) -> MissionError {
    MissionError::Invalid {
        key: key.into(),
        problem: problem.into(),
    }
}

fn positive(key: &str, value: f64, unit: &str) -> Result<f64, MissionError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(invalid(
            key,
            format!("expected a positive number ({unit}), got {value}"),
        ))
    }
}

fn non_negative(key: &str, value: f64, unit: &str) -> Result<f64, MissionError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(invalid(
            key,
            format!("expected a number ≥ 0 ({unit}), got {value}"),
        ))
    }
}

fn finite(key: &str, value: f64, unit: &str) -> Result<f64, MissionError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(invalid(
            key,
            format!("expected a finite number ({unit}), got {value}"),
        ))
    }
}

fn probability(key: &str, value: f64) -> Result<f64, MissionError> {
    if (0.0..=1.0).contains(&value) {
        Ok(value)
    } else {
        Err(invalid(
            key,
            format!("expected a probability in [0, 1], got {value}"),
        ))
    }
}

fn count(key: &str, value: i64, what: &str) -> Result<usize, MissionError> {
    match usize::try_from(value) {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(invalid(
            key,
            format!("expected a whole number ≥ 1 ({what}), got {value}"),
        )),
    }
}

fn point(key: &str, p: [f64; 2]) -> Result<Vec2, MissionError> {
    if p.iter().all(|c| c.is_finite()) {
        Ok(Vec2::new(p[0], p[1]))
    } else {
        Err(invalid(
            key,
            format!("expected a finite [x, y] in metres, got {p:?}"),
        ))
    }
}

/// Names appear in Zenoh key expressions and directory names: keep them to a safe alphabet.
fn safe_name(key: &str, value: &str) -> Result<String, MissionError> {
    let ok = !value.is_empty()
        && value.len() <= 64
        && value
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(value.to_owned())
    } else {
        Err(invalid(
            key,
            format!("expected 1 to 64 ASCII letters, digits, '-' or '_', got {value:?}"),
        ))
    }
}

impl RawMission {
    fn validate(self, default_name: &str) -> Result<Mission, MissionError> {
        let name = match &self.name {
            Some(n) => safe_name("name", n)?,
            None => safe_name("name", default_name).map_err(|_| {
                invalid(
                    "name",
                    format!("missing, and the file name {default_name:?} is not a usable name"),
                )
            })?,
        };
        let m = &self.model;
        let model = ModelParams {
            tau_s: positive("model.tau_s", m.tau_s, "seconds")?,
            steps: count("model.steps", m.steps, "steps")?,
            range_sigma_m: positive("model.range_sigma_m", m.range_sigma_m, "metres")?,
            alpha_m2_per_s: non_negative("model.alpha_m2_per_s", m.alpha_m2_per_s, "m²/s")?,
            initial_error_m: positive("model.initial_error_m", m.initial_error_m, "metres")?,
        };
        let b = &self.beacon;
        let beacon = BeaconParams {
            start_m: point("beacon.start_m", b.start_m)?,
            heading_rad: finite("beacon.heading_rad", b.heading_rad, "radians")?,
            speed_mps: positive("beacon.speed_mps", b.speed_mps, "m/s")?,
            max_turn_rate_rad_per_s: non_negative(
                "beacon.max_turn_rate_rad_per_s",
                b.max_turn_rate_rad_per_s,
                "rad/s",
            )?,
        };
        let p = &self.planner;
        let strategy: Strategy =
            p.strategy
                .parse()
                .map_err(|e: crate::planner::StrategyParseError| {
                    invalid("planner.strategy", e.to_string())
                })?;
        let min_range_m = non_negative("planner.min_range_m", p.min_range_m, "metres")?;
        let max_range_m = positive("planner.max_range_m", p.max_range_m, "metres")?;
        if min_range_m >= max_range_m {
            return Err(invalid(
                "planner.min_range_m",
                format!(
                    "expected less than planner.max_range_m ({max_range_m}), got {min_range_m}"
                ),
            ));
        }
        let planner = PlannerParams {
            strategy,
            actions: count("planner.actions", p.actions, "turn angles")?,
            min_range_m,
            max_range_m,
            mode: p.mode,
        };
        let c = &self.channel;
        let dropout_probability =
            probability("channel.dropout_probability", c.dropout_probability)?;
        let max_range_m = positive("channel.max_range_m", c.max_range_m, "metres")?;
        let dropout = match c.dropout_model.as_str() {
            "constant" => DropoutModel::Constant {
                probability: dropout_probability,
            },
            "range" => DropoutModel::RangeDependent {
                at_zero: dropout_probability,
                at_max_range: probability("channel.dropout_at_max_range", c.dropout_at_max_range)?,
                exponent: positive(
                    "channel.dropout_range_exponent",
                    c.dropout_range_exponent,
                    "exponent",
                )?,
                max_range_m,
            },
            "burst" => DropoutModel::Burst {
                loss_good: dropout_probability,
                loss_bad: 1.0,
                mean_burst_frames: positive(
                    "channel.burst_mean_frames",
                    c.burst_mean_frames,
                    "frames",
                )?,
                bad_fraction: probability("channel.burst_fraction", c.burst_fraction)?,
            },
            other => {
                return Err(invalid(
                    "channel.dropout_model",
                    format!("expected \"constant\", \"range\" or \"burst\", got {other:?}"),
                ))
            }
        };
        if let Err(e) = dropout.check() {
            let key = match e.parameter {
                "mean_burst_frames" => "channel.burst_mean_frames",
                "bad_fraction" => "channel.burst_fraction",
                _ => "channel.dropout_model",
            };
            return Err(invalid(key, e.to_string()));
        }
        let channel = ChannelParams {
            sound_speed_mps: positive("channel.sound_speed_mps", c.sound_speed_mps, "m/s")?,
            latency_s: non_negative("channel.latency_s", c.latency_s, "seconds")?,
            range_noise_m: non_negative("channel.range_noise_m", c.range_noise_m, "metres")?,
            outlier_probability: probability("channel.outlier_probability", c.outlier_probability)?,
            max_range_m,
            dropout,
        };
        let ping_delay_s =
            non_negative("ranging.ping_delay_s", self.ranging.ping_delay_s, "seconds")?;
        if ping_delay_s > MAX_PING_DELAY_S {
            return Err(invalid(
                "ranging.ping_delay_s",
                format!(
                    "expected at most {MAX_PING_DELAY_S} s (a message stamped more than 2 s of wall time ahead of its receiver's clock is refused), got {ping_delay_s}"
                ),
            ));
        }
        if ping_delay_s >= model.tau_s {
            return Err(invalid(
                "ranging.ping_delay_s",
                format!(
                    "expected less than model.tau_s ({} s), got {ping_delay_s}",
                    model.tau_s
                ),
            ));
        }
        let ranging = RangingParams {
            mode: self.ranging.mode,
            ping_delay_s,
        };
        let rate = self.modem.rate;
        if !(1..=6).contains(&rate) {
            return Err(invalid(
                "modem.rate",
                format!("expected a Micro-Modem packet rate from 1 to 6, got {rate}"),
            ));
        }
        let modem = ModemParams {
            kind: self.modem.kind,
            rate: rate as u8,
            micromodem2: self.modem.micromodem2,
            command_timeout_s: positive(
                "modem.command_timeout_s",
                self.modem.command_timeout_s,
                "seconds",
            )?,
        };
        let security = SecurityParams {
            frame_key_file: match &self.security.frame_key_file {
                Some(f) if f.trim().is_empty() => {
                    return Err(invalid("security.frame_key_file", "expected a file's path"))
                }
                f => f.clone(),
            },
            freshness_window_s: match self.security.freshness_window_s {
                None => model.tau_s,
                Some(w) => positive("security.freshness_window_s", w, "seconds")?,
            },
            frame_key: None,
        };
        // A genuine frame from the edge of the channel's range must be fresh where it arrives.
        let slowest_s = channel.max_range_m / channel.sound_speed_mps + channel.latency_s;
        if security.frame_key_file.is_some() && security.freshness_window_s < slowest_s {
            return Err(invalid(
                "security.freshness_window_s",
                format!(
                    "expected at least {slowest_s} s, the longest a frame takes to arrive \
                     (channel.max_range_m / channel.sound_speed_mps + channel.latency_s), got {}",
                    security.freshness_window_s
                ),
            ));
        }
        if self.auv.is_empty() {
            return Err(invalid("auv", "expected at least one [[auv]] table"));
        }
        let mut auvs: Vec<AuvSpec> = Vec::with_capacity(self.auv.len());
        let mut weights: Vec<f64> = Vec::with_capacity(self.auv.len());
        for (k, a) in self.auv.iter().enumerate() {
            let key = |field: &str| format!("auv[{k}].{field}");
            let id = safe_name(&key("id"), &a.id)?;
            if auvs.iter().any(|other| other.id == id) {
                return Err(invalid(
                    key("id"),
                    format!("expected a unique id, but {id:?} is used twice"),
                ));
            }
            let speed_mps = non_negative(&key("speed_mps"), a.speed_mps, "m/s")?;
            let waypoints = match (&a.waypoints_m, &a.lawnmower) {
                (Some(_), Some(_)) | (None, None) => {
                    return Err(invalid(
                        key("waypoints_m"),
                        "expected exactly one of `waypoints_m` and `lawnmower`",
                    ))
                }
                (Some(points), None) => {
                    if points.is_empty() {
                        return Err(invalid(
                            key("waypoints_m"),
                            "expected at least one [x, y] waypoint",
                        ));
                    }
                    points
                        .iter()
                        .enumerate()
                        .map(|(i, p)| point(&format!("auv[{k}].waypoints_m[{i}]"), *p))
                        .collect::<Result<Vec<_>, _>>()?
                }
                (None, Some(l)) => {
                    let key = |field: &str| format!("auv[{k}].lawnmower.{field}");
                    let step_side = match l.step_side.as_str() {
                        "left" => StepSide::Left,
                        "right" => StepSide::Right,
                        other => {
                            return Err(invalid(
                                key("step_side"),
                                format!("expected \"left\" or \"right\", got {other:?}"),
                            ))
                        }
                    };
                    Lawnmower {
                        origin_m: point(&key("origin_m"), l.origin_m)?,
                        leg_m: positive(&key("leg_m"), l.leg_m, "metres")?,
                        spacing_m: non_negative(&key("spacing_m"), l.spacing_m, "metres")?,
                        legs: match count(&key("legs"), l.legs, "legs")? {
                            legs if legs > MAX_LEGS => {
                                return Err(invalid(
                                    key("legs"),
                                    format!("expected at most {MAX_LEGS} legs, got {legs}"),
                                ))
                            }
                            legs => legs,
                        },
                        leg_heading_rad: finite(
                            &key("leg_heading_rad"),
                            l.leg_heading_rad,
                            "radians",
                        )?,
                        step_side,
                    }
                    .waypoints()
                }
            };
            // Finite numbers can still add up to infinity (a leg of 1e308 m from 1e308).
            let path = SurveyPath::new(waypoints, speed_mps);
            let finite = path
                .waypoints_m()
                .iter()
                .all(|p| p.x.is_finite() && p.y.is_finite());
            if !finite || !path.length_m().is_finite() {
                let field = if a.lawnmower.is_some() {
                    "lawnmower"
                } else {
                    "waypoints_m"
                };
                return Err(invalid(
                    key(field),
                    "expected a path of finite length: its waypoints add up to infinity",
                ));
            }
            weights.push(non_negative(&key("weight"), a.weight, "a weight")?);
            auvs.push(AuvSpec { id, path });
        }
        if weights.iter().all(|&w| w == 0.0) {
            return Err(invalid(
                "auv[0].weight",
                "expected at least one AUV with a weight above 0",
            ));
        }
        let cost_to_go_steps = match usize::try_from(p.cost_to_go_steps) {
            Ok(k) if k <= MAX_COST_TO_GO_STEPS => k,
            _ => {
                return Err(invalid(
                    "planner.cost_to_go_steps",
                    format!(
                        "expected a whole number of steps from 0 to {MAX_COST_TO_GO_STEPS}, got {}",
                        p.cost_to_go_steps
                    ),
                ))
            }
        };
        let mut geofences = Vec::with_capacity(self.geofence.len());
        for (k, g) in self.geofence.iter().enumerate() {
            let key = format!("geofence[{k}].polygon_m");
            if g.polygon_m.len() < 3 || g.polygon_m.len() > MAX_GEOFENCE_VERTICES {
                return Err(invalid(
                    &key,
                    format!(
                        "expected 3 to {MAX_GEOFENCE_VERTICES} [x, y] vertices, got {}",
                        g.polygon_m.len()
                    ),
                ));
            }
            let polygon_m = g
                .polygon_m
                .iter()
                .enumerate()
                .map(|(i, p)| point(&format!("{key}[{i}]"), *p))
                .collect::<Result<Vec<_>, _>>()?;
            let twice_area: f64 = (0..polygon_m.len())
                .map(|i| polygon_m[i].perp(&polygon_m[(i + 1) % polygon_m.len()]))
                .sum();
            if !twice_area.is_finite() || twice_area == 0.0 {
                return Err(invalid(
                    &key,
                    format!(
                        "expected a polygon of finite, non-zero area, got an area of {} m²",
                        0.5 * twice_area
                    ),
                ));
            }
            geofences.push(Geofence {
                kind: g.kind,
                polygon_m,
            });
        }
        let planning = PlanningOptions {
            model: p.model,
            objective: p.objective,
            cost_to_go_steps,
            cost_to_go_policy: p.cost_to_go_policy,
            weights: if weights.iter().all(|&w| w == 1.0) {
                Vec::new()
            } else {
                weights
            },
            geofences,
        };
        Ok(Mission {
            planning,
            name,
            seed: self.seed,
            model,
            beacon,
            planner,
            channel,
            ranging,
            modem,
            security,
            auvs,
        })
    }
}
