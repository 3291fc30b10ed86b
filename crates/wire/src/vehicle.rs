//! world-sim ↔ the vehicles: sensors and actuators. In the field these come from the vehicles' own
//! navigation and autopilot.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::Message;
use crate::Header;

/// A survey AUV's dead-reckoning sensors over one interval: the velocity over ground its DVL and compass
/// measured, east and north (m/s), valid from the previous sample to `header.t_ns`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DeadReckoning {
    /// Time at the end of the interval.
    pub header: Header,
    /// Length of the interval (s).
    pub interval_s: f64,
    /// Measured mean velocity over the interval, east and north (m/s).
    pub velocity_mps: [f64; 2],
}

impl Message for DeadReckoning {
    const NAME: &'static str = "DeadReckoning";

    fn check(&self) -> Result<(), String> {
        crate::codec::finite("interval_s", &[self.interval_s])?;
        crate::codec::finite("velocity_mps", &self.velocity_mps)?;
        if self.interval_s <= 0.0 {
            return Err(format!(
                "`interval_s` is {}, expected a positive length",
                self.interval_s
            ));
        }
        Ok(())
    }
}

/// The beacon's own navigation (GPS on a surface craft): where it is now.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NavFix {
    /// Fix time.
    pub header: Header,
    /// Position, east and north (m).
    pub position_m: [f64; 2],
    /// Heading, radians from east, counter-clockwise.
    pub heading_rad: f64,
}

impl Message for NavFix {
    const NAME: &'static str = "NavFix";

    fn check(&self) -> Result<(), String> {
        crate::codec::finite("position_m", &self.position_m)?;
        crate::codec::finite("heading_rad", &[self.heading_rad])
    }
}

/// The planner's command to the beacon vehicle: turn by `turn_rad` now and hold speed for one period.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BeaconCommand {
    /// Command time.
    pub header: Header,
    /// The planning step this command executes (0-based).
    pub step: u64,
    /// Turn δ (rad, counter-clockwise positive).
    pub turn_rad: f64,
    /// Speed to hold (m/s).
    pub speed_mps: f64,
}

impl Message for BeaconCommand {
    const NAME: &'static str = "BeaconCommand";

    fn check(&self) -> Result<(), String> {
        crate::codec::finite("turn_rad", &[self.turn_rad])?;
        crate::codec::finite("speed_mps", &[self.speed_mps])
    }
}

/// Ground truth of one vehicle (simulation only: read by the channel emulator and the evaluator).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Truth {
    /// Time of the pose.
    pub header: Header,
    /// True position, east and north (m).
    pub position_m: [f64; 2],
    /// True velocity, east and north (m/s).
    pub velocity_mps: [f64; 2],
}

impl Message for Truth {
    const NAME: &'static str = "Truth";

    fn check(&self) -> Result<(), String> {
        crate::codec::finite("position_m", &self.position_m)?;
        crate::codec::finite("velocity_mps", &self.velocity_mps)
    }
}
