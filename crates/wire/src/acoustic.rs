//! Acoustic frames: the payloads a modem carries between the beacon and the survey AUVs. They are tiny
//! (a WHOI Micro-Modem rate-0 frame holds 32 bytes, an EvoLogics instant message 64), so fields are
//! quantised integers: positions in centimetres, times in microseconds since the mission epoch, angles in
//! 1/65536 of a turn, and vehicles by their one-byte modem address. Frames cross the same codec gate as
//! bus messages ([`crate::encode`] / [`crate::decode`]); [`AcousticFrame`] is what the channel carries.

use serde::{Deserialize, Serialize};

use crate::codec::Message;

/// A Micro-Modem rate-0 frame: the most a [`BeaconPing`] may take, version byte included.
pub const MAX_PING_BYTES: usize = 32;
/// An EvoLogics instant message: the most an [`ErrorReport`] may take, version byte included.
pub const MAX_REPORT_BYTES: usize = 64;

/// The beacon's ping: who sent it, when (for one-way travel-time ranging with synchronised clocks) and
/// where the beacon was at that moment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BeaconPing {
    /// The beacon's modem address.
    pub beacon: u8,
    /// Ping sequence number (wraps).
    pub seq: u16,
    /// Transmit time, µs since the mission epoch.
    pub tx_time_us: u64,
    /// The beacon's position at transmission, cm east and north.
    pub position_cm: [i32; 2],
}

/// A survey AUV's report of its own estimate and error ellipse, sent back to the beacon so that an online
/// planner can replace its model of that AUV's error.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorReport {
    /// The AUV's modem address.
    pub auv: u8,
    /// Report sequence number (wraps).
    pub seq: u16,
    /// The estimate's time, µs since the mission epoch.
    pub time_us: u64,
    /// The estimated position, cm east and north.
    pub position_cm: [i32; 2],
    /// Standard deviation along the minor axis of the error ellipse (cm).
    pub minor_sigma_cm: u32,
    /// Standard deviation along the major axis (cm).
    pub major_sigma_cm: u32,
    /// Direction of the minor axis, 1/65536 of a turn from east, counter-clockwise.
    pub minor_axis_angle: u16,
}

/// Everything the acoustic channel carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum AcousticFrame {
    /// Beacon → every AUV.
    Ping(BeaconPing),
    /// AUV → beacon.
    Report(ErrorReport),
}

impl Message for AcousticFrame {
    const NAME: &'static str = "AcousticFrame";
}

impl AcousticFrame {
    /// The most bytes this kind of frame may take on the modem.
    pub fn max_bytes(&self) -> usize {
        match self {
            AcousticFrame::Ping(_) => MAX_PING_BYTES,
            AcousticFrame::Report(_) => MAX_REPORT_BYTES,
        }
    }
}

/// Metres to centimetres, rounded and saturated to the i32 range (±21 000 km).
pub fn cm_from_m(m: f64) -> i32 {
    (m * 100.0).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

/// Centimetres to metres.
pub fn m_from_cm(cm: i32) -> f64 {
    f64::from(cm) / 100.0
}

/// A standard deviation in metres to unsigned centimetres, rounded up so that it never understates.
pub fn sigma_cm_from_m(m: f64) -> u32 {
    (m * 100.0).ceil().clamp(0.0, u32::MAX as f64) as u32
}

/// Seconds to microseconds, rounded (negative clamps to 0).
pub fn us_from_s(s: f64) -> u64 {
    (s * 1e6).round().max(0.0) as u64
}

/// Microseconds to seconds.
pub fn s_from_us(us: u64) -> f64 {
    us as f64 / 1e6
}

/// An angle in radians to 1/65536 of a turn.
pub fn angle_from_rad(rad: f64) -> u16 {
    let turns = (rad / std::f64::consts::TAU).rem_euclid(1.0);
    ((turns * 65536.0).round() as u32 % 65536) as u16
}

/// 1/65536 of a turn to radians in [0, 2π).
pub fn rad_from_angle(angle: u16) -> f64 {
    f64::from(angle) / 65536.0 * std::f64::consts::TAU
}
