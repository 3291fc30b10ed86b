//! Planning beyond the paper (DESIGN 5.10): the error model the planner predicts with, the objective
//! it minimises, a terminal cost-to-go, and geofences for the beacon. [`PlanningOptions::default`] is
//! the paper: the ellipse model, the sum over AUVs of unit weights, no cost-to-go, no geofence.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::geometry::Vec2;

/// How the planner predicts an AUV's error after a range.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ErrorModel {
    /// The paper's error ellipse (eqs. 2–4, [`crate::ellipse::ErrorEllipse::after_range`]).
    #[default]
    Ellipse,
    /// Each AUV's 2×2 filter covariance, as its EKF computes it: predict P += ατ I, then the range
    /// update along the beacon-to-AUV bearing with R = σ²
    /// ([`crate::ellipse::ErrorEllipse::after_range_covariance`]).
    Covariance,
}

/// What the planner minimises over the AUVs at each step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Objective {
    /// Σ_j w_j (ε² + ε̄²)_j, the paper's eq. 11 with weights (all 1 by default).
    #[default]
    Sum,
    /// max_j w_j (ε² + ε̄²)_j: the worst-off AUV at each step, summed over the steps.
    Max,
}

/// How the cost-to-go's rollout steers the beacon from a leaf.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RolloutPolicy {
    /// Straight on at the leaf's heading (the study).
    #[default]
    Straight,
    /// At each rollout step, the one of the A turns whose step costs least (model cost plus the
    /// constraint cost, so a turn that keeps the constraints wins over one that breaks them; the
    /// lowest turn on a tie, costs within [`GREEDY_TIE_RELATIVE`] of each other counting as one):
    /// A times the work of `straight`.
    Greedy,
}

impl RolloutPolicy {
    /// The name in mission files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            RolloutPolicy::Straight => "straight",
            RolloutPolicy::Greedy => "greedy",
        }
    }
}

impl fmt::Display for RolloutPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for RolloutPolicy {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "straight" => Ok(RolloutPolicy::Straight),
            "greedy" => Ok(RolloutPolicy::Greedy),
            other => Err(format!(
                "unknown cost-to-go policy `{other}`: expected \"straight\" or \"greedy\""
            )),
        }
    }
}

impl ErrorModel {
    /// The name in mission files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ErrorModel::Ellipse => "ellipse",
            ErrorModel::Covariance => "covariance",
        }
    }
}

impl Objective {
    /// The name in mission files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Objective::Sum => "sum",
            Objective::Max => "max",
        }
    }
}

impl fmt::Display for ErrorModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl fmt::Display for Objective {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ErrorModel {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ellipse" => Ok(ErrorModel::Ellipse),
            "covariance" => Ok(ErrorModel::Covariance),
            other => Err(format!(
                "unknown model `{other}`: expected \"ellipse\" or \"covariance\""
            )),
        }
    }
}

impl FromStr for Objective {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "sum" => Ok(Objective::Sum),
            "max" => Ok(Objective::Max),
            other => Err(format!(
                "unknown objective `{other}`: expected \"sum\" or \"max\""
            )),
        }
    }
}

/// The longest cost-to-go rollout accepted (steps): the study found 16 best, 24 and 32 worse.
pub const MAX_COST_TO_GO_STEPS: usize = 256;

/// In the greedy rollout, a turn replaces the cheapest one found so far only if its step costs less
/// by more than this fraction. Costs that are equal in exact arithmetic (a step whose cost does not
/// depend on the turn: AUVs taking turns, a step that ranges none) differ in their last bits, and
/// rounding must not choose the rollout's path: the lowest such turn wins.
pub const GREEDY_TIE_RELATIVE: f64 = 1e-9;

/// The cost of violating a constraint, per metre outside [Dmin, Dmax] or a geofence, in each step of
/// the cost-to-go rollout and (with a cost-to-go) of the tree (m² per m): the study.
pub const CONSTRAINT_COST_M2_PER_M: f64 = 10.0;

/// Whether a geofence keeps the beacon inside or outside its polygon.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GeofenceKind {
    /// The beacon must stay inside.
    KeepIn,
    /// The beacon must stay outside.
    KeepOut,
}

/// A polygon the beacon must stay in or out of (its vertices in order, either way round; closed
/// implicitly; at least three).
#[derive(Clone, Debug, PartialEq)]
pub struct Geofence {
    /// Keep in or keep out.
    pub kind: GeofenceKind,
    /// The vertices (m).
    pub polygon_m: Vec<Vec2>,
}

impl Geofence {
    /// Whether `p` lies inside the polygon (even-odd rule; the boundary counts as either).
    pub fn contains(&self, p: Vec2) -> bool {
        let v = &self.polygon_m;
        let mut inside = false;
        let mut j = v.len() - 1;
        for i in 0..v.len() {
            let (a, b) = (v[i], v[j]);
            if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
                inside = !inside;
            }
            j = i;
        }
        inside
    }

    /// The distance from `p` to the polygon's boundary (m).
    pub fn distance_to_boundary_m(&self, p: Vec2) -> f64 {
        let v = &self.polygon_m;
        let mut best_sq = f64::INFINITY;
        let mut j = v.len() - 1;
        for i in 0..v.len() {
            let (a, b) = (v[j], v[i]);
            let ab = b - a;
            let len_sq = ab.norm_squared();
            let s = if len_sq > 0.0 {
                ((p - a).dot(&ab) / len_sq).clamp(0.0, 1.0)
            } else {
                0.0
            };
            best_sq = best_sq.min((p - (a + ab * s)).norm_squared());
            j = i;
        }
        best_sq.sqrt()
    }

    /// How far the beacon at `p` is on the wrong side of this fence (0 on the right side).
    pub fn violation_m(&self, p: Vec2) -> f64 {
        let inside = self.contains(p);
        match (self.kind, inside) {
            (GeofenceKind::KeepIn, false) | (GeofenceKind::KeepOut, true) => {
                self.distance_to_boundary_m(p)
            }
            _ => 0.0,
        }
    }
}

/// The planner's options beyond the paper; the default is the paper.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlanningOptions {
    /// The error model.
    pub model: ErrorModel,
    /// The objective.
    pub objective: Objective,
    /// K: from every leaf of the tree the beacon runs on for K more steps (cut off at the end of the
    /// mission) as `cost_to_go_policy` steers it, and the leaf's value adds those steps' costs, with
    /// [`CONSTRAINT_COST_M2_PER_M`] per metre of violation; with K > 0 the tree's own steps pay that
    /// cost too. 0 is the paper.
    pub cost_to_go_steps: usize,
    /// How the cost-to-go's rollout steers the beacon.
    pub cost_to_go_policy: RolloutPolicy,
    /// One weight per AUV (empty: all 1).
    pub weights: Vec<f64>,
    /// Polygons the beacon must stay in or out of.
    pub geofences: Vec<Geofence>,
}
