//! Acoustic frames: the payloads a modem carries between the beacon and the survey AUVs. They are tiny
//! (a WHOI Micro-Modem rate-0 frame holds 32 bytes, an EvoLogics instant message 64), so fields are
//! quantised integers: positions in centimetres, times in microseconds since the mission epoch, angles in
//! 1/65536 of a turn, and vehicles by their one-byte modem address. Frames cross the same codec gate as
//! bus messages ([`crate::encode`] / [`crate::decode`]); [`AcousticFrame`] is what the channel carries.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::Message;

/// A Micro-Modem rate-0 frame: the most a [`BeaconPing`] may take, version byte included.
pub const MAX_PING_BYTES: usize = 32;
/// An EvoLogics instant message: the most an [`ErrorReport`] may take, version byte included.
pub const MAX_REPORT_BYTES: usize = 64;

/// The beacon's ping: who sent it, when (for one-way travel-time ranging with synchronised clocks),
/// where the beacon was at that moment and how it is moving (so that a two-way range taken seconds
/// later can be placed where the beacon was then).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct BeaconPing {
    /// The beacon's modem address.
    pub beacon: u8,
    /// Ping sequence number (wraps).
    pub seq: u16,
    /// Transmit time, µs since the mission epoch.
    pub tx_time_us: u64,
    /// The beacon's position at transmission, cm east and north.
    pub position_cm: [i32; 2],
    /// The beacon's velocity over ground for the period the ping starts, cm/s east and north.
    pub velocity_cm_s: [i16; 2],
}

/// A survey AUV's report of its own estimate and error ellipse, sent back to the beacon so that an online
/// planner can replace its model of that AUV's error.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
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

/// A survey AUV asks its modem for a two-way travel-time range to the beacon's (`[ranging] mode =
/// "twtt"`). The channel does not carry it as data: the AUV's modem interrogates the beacon's
/// (Micro-Modem `$CCMPC`, S2C an acknowledged instant message), which answers by itself, and the
/// channel hands the AUV a [`TwoWayRange`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RangeRequest {
    /// The AUV's modem address.
    pub auv: u8,
    /// The beacon's modem address (the modem interrogated).
    pub beacon: u8,
    /// The ping this range goes with: its position and velocity place the beacon at the reply.
    pub ping_seq: u16,
}

/// The answer to a [`RangeRequest`]: the one-way travel time the AUV's modem measured, half the round
/// trip less the beacon modem's turnaround. It is delivered in a [`crate::channel::Reception`] from
/// the beacon whose `arrival_ns` is when the reply arrived; it never travels as a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct TwoWayRange {
    /// The AUV's modem address.
    pub auv: u8,
    /// The beacon's modem address.
    pub beacon: u8,
    /// The request's ping.
    pub ping_seq: u16,
    /// One-way travel time (ns).
    pub travel_time_ns: u64,
}

/// Everything the acoustic channel carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum AcousticFrame {
    /// Beacon → every AUV.
    Ping(BeaconPing),
    /// AUV → beacon.
    Report(ErrorReport),
    /// AUV → its modem: interrogate the beacon's (two-way travel time).
    RangeRequest(RangeRequest),
    /// The AUV's modem → the AUV: the two-way range measured.
    Range(TwoWayRange),
}

impl Message for AcousticFrame {
    const NAME: &'static str = "AcousticFrame";
}

impl AcousticFrame {
    /// The most bytes this kind of frame may take on the modem.
    pub fn max_bytes(&self) -> usize {
        match self {
            AcousticFrame::Ping(_) => MAX_PING_BYTES,
            AcousticFrame::Report(_) | AcousticFrame::RangeRequest(_) | AcousticFrame::Range(_) => {
                MAX_REPORT_BYTES
            }
        }
    }
}

/// Decodes a frame that may carry a tag ([`crate::auth`]): the frame, and whether a tag's
/// [`crate::auth::TAG_BYTES`] follow it. For what carries or shows frames without believing them (the
/// channel, a modem gateway, `navstack echo`); a receiver that acts on a frame opens it with the
/// mission's key first ([`crate::auth::FrameKey::open`]).
pub fn decode_frame(bytes: &[u8]) -> Result<(AcousticFrame, bool), crate::DecodeError> {
    match crate::decode::<AcousticFrame>(bytes) {
        Ok(frame) => Ok((frame, false)),
        Err(crate::DecodeError::Trailing { extra, .. }) if extra == crate::auth::TAG_BYTES => {
            crate::decode(&bytes[..bytes.len() - extra]).map(|frame| (frame, true))
        }
        Err(e) => Err(e),
    }
}

/// Metres to centimetres, rounded and saturated to the i32 range (±21 000 km).
pub fn cm_from_m(m: f64) -> i32 {
    (m * 100.0).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

/// Metres per second to centimetres per second, rounded and saturated to the i16 range (±327 m/s).
pub fn cm_s_from_m_s(m_s: f64) -> i16 {
    (m_s * 100.0)
        .round()
        .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

/// Centimetres per second to metres per second.
pub fn m_s_from_cm_s(cm_s: i16) -> f64 {
    f64::from(cm_s) / 100.0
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
