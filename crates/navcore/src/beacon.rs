//! The beacon vehicle's kinematics (paper, eqs. 5–7) and its discretised decision space (section III).

use crate::geometry::{self, Vec2};

/// Where the beacon is and where it points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeaconState {
    /// Position in the local frame (m).
    pub position_m: Vec2,
    /// Heading φ, radians from east, counter-clockwise; accumulated, not wrapped.
    pub heading_rad: f64,
    /// (cos φ, sin φ), kept beside φ so that a step needs no trigonometry.
    pub heading: Vec2,
}

impl BeaconState {
    /// A beacon at `position_m` heading `heading_rad`.
    pub fn new(position_m: Vec2, heading_rad: f64) -> Self {
        Self {
            position_m,
            heading_rad,
            heading: geometry::unit(heading_rad),
        }
    }

    /// The state one period later after turning by `turn` and running `step_m` = τ s_B along the new
    /// heading (eqs. 6–7).
    #[inline]
    pub fn after(&self, turn: &Turn, step_m: f64) -> Self {
        let heading = geometry::rotate(self.heading, turn.rotation);
        Self {
            position_m: self.position_m + heading * step_m,
            heading_rad: self.heading_rad + turn.angle_rad,
            heading,
        }
    }

    /// The same state with the heading vector recomputed from φ, so that rounding does not accumulate
    /// over a mission's worth of rotations.
    pub fn renormalised(&self) -> Self {
        Self {
            heading: geometry::unit(self.heading_rad),
            ..*self
        }
    }
}

/// One turn angle δ of the decision set, with its rotation precomputed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Turn {
    /// δ, radians; negative turns clockwise.
    pub angle_rad: f64,
    /// (cos δ, sin δ).
    pub rotation: Vec2,
}

/// The A turn angles evenly spaced over [−φ̇max τ, +φ̇max τ], in ascending order (so index 0 is the
/// hardest clockwise turn, which wins ties). With A = 1 the only decision is to hold the heading.
#[derive(Clone, Debug, PartialEq)]
pub struct TurnSet {
    turns: Vec<Turn>,
}

impl TurnSet {
    /// `actions` ≥ 1 turn angles within ±`max_turn_rad`.
    pub fn new(actions: usize, max_turn_rad: f64) -> Self {
        assert!(actions >= 1, "a decision set needs at least one turn");
        let turns = (0..actions)
            .map(|i| {
                let angle_rad = if actions == 1 {
                    0.0
                } else {
                    -max_turn_rad + 2.0 * max_turn_rad * i as f64 / (actions - 1) as f64
                };
                let (s, c) = angle_rad.sin_cos();
                Turn {
                    angle_rad,
                    rotation: Vec2::new(c, s),
                }
            })
            .collect();
        Self { turns }
    }

    /// The turns, in ascending order of angle.
    pub fn turns(&self) -> &[Turn] {
        &self.turns
    }

    /// A, the number of turns.
    pub fn len(&self) -> usize {
        self.turns.len()
    }

    /// Never true: a set has at least one turn.
    pub fn is_empty(&self) -> bool {
        self.turns.is_empty()
    }
}
