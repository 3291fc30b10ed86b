//! Navigation outputs: what the localizers and the planner publish for everyone (other teams, recorders,
//! viewers, the evaluator).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::Message;
use crate::Header;

/// A survey AUV's position estimate and its covariance.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Estimate {
    /// Estimate time.
    pub header: Header,
    /// Estimated position, east and north (m).
    pub position_m: [f64; 2],
    /// Covariance [σxx², σxy, σyy²] (m²).
    pub covariance_m2: [f64; 3],
    /// Ranges accepted since the start.
    pub ranges_accepted: u32,
    /// Ranges rejected by the innovation gate since the start.
    pub ranges_rejected: u32,
}

impl Message for Estimate {
    const NAME: &'static str = "Estimate";

    fn check(&self) -> Result<(), String> {
        crate::codec::finite("position_m", &self.position_m)?;
        crate::codec::finite("covariance_m2", &self.covariance_m2)
    }
}

/// The planner's model of one AUV's error (the paper's ellipse).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ModelEllipse {
    /// The AUV's id, as in the mission file.
    pub auv: String,
    /// ε (m).
    pub eps_m: f64,
    /// ε̄ (m).
    pub epsbar_m: f64,
    /// θ (rad).
    pub theta_rad: f64,
}

/// The planner's state after a decision: its model of every AUV's error, and the decision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlannerState {
    /// Decision time.
    pub header: Header,
    /// The step just decided.
    pub step: u64,
    /// The turn chosen (rad).
    pub turn_rad: f64,
    /// Whether the turn satisfies the range constraint.
    pub feasible: bool,
    /// The model after the step, per AUV in mission order.
    pub model: Vec<ModelEllipse>,
}

impl Message for PlannerState {
    const NAME: &'static str = "PlannerState";

    fn check(&self) -> Result<(), String> {
        crate::codec::finite("turn_rad", &[self.turn_rad])?;
        for m in &self.model {
            crate::codec::finite("model", &[m.eps_m, m.epsbar_m, m.theta_rad])?;
        }
        Ok(())
    }
}

/// An offline plan: the beacon's whole path, published once before the beacon starts to follow it, so
/// that other vehicles (or the AUVs, with limited acoustic bandwidth) can know where the beacon will be.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlannedPath {
    /// When the plan was published.
    pub header: Header,
    /// τ, the period between the plan's points (s).
    pub tau_s: f64,
    /// The beacon's planned position at every step t_k = kτ, k = 0..=T, east and north (m).
    pub positions_m: Vec<[f64; 2]>,
    /// The planned turn at every step k = 0..T (rad).
    pub turns_rad: Vec<f64>,
}

impl Message for PlannedPath {
    const NAME: &'static str = "PlannedPath";
}
