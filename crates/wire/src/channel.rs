//! Nodes ↔ the acoustic channel (the emulator in simulation, a modem gateway in the field).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::Message;
use crate::Header;

/// A node hands a frame to its modem. `header.t_ns` is the transmit time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Transmit {
    /// Transmit time and the sender's transmit sequence number.
    pub header: Header,
    /// The sender's modem address.
    pub from: u8,
    /// The encoded [`crate::acoustic::AcousticFrame`], as the modem would carry it.
    pub frame: Vec<u8>,
}

impl Message for Transmit {
    const NAME: &'static str = "Transmit";

    fn check(&self) -> Result<(), String> {
        if self.frame.len() > crate::acoustic::MAX_REPORT_BYTES {
            return Err(format!(
                "a {}-byte frame, more than any modem frame ({} bytes)",
                self.frame.len(),
                crate::acoustic::MAX_REPORT_BYTES
            ));
        }
        Ok(())
    }
}

/// A modem delivers a received frame. `header.t_ns` is when the frame is handed to the node (arrival
/// plus the modem's latency); `arrival_ns` is when the signal arrived, the time one-way travel-time
/// ranging uses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Reception {
    /// Delivery time and the receiver's reception sequence number.
    pub header: Header,
    /// The sender's modem address.
    pub from: u8,
    /// When the signal's first arrival was detected (ns, same clock as `header.t_ns`).
    pub arrival_ns: u64,
    /// The frame's bytes, as transmitted.
    pub frame: Vec<u8>,
}

impl Message for Reception {
    const NAME: &'static str = "Reception";

    fn check(&self) -> Result<(), String> {
        if self.arrival_ns > self.header.t_ns {
            return Err(format!(
                "arrival at {} ns after its delivery at {} ns",
                self.arrival_ns, self.header.t_ns
            ));
        }
        if self.frame.len() > crate::acoustic::MAX_REPORT_BYTES {
            return Err(format!("a {}-byte frame", self.frame.len()));
        }
        Ok(())
    }
}

/// The state of a gateway's link to its modem.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum LinkState {
    /// No connection to the modem (never made, or lost): the gateway is retrying.
    Down,
    /// Connected; the driver is configuring the modem.
    Configuring,
    /// Configured: the modem takes transmissions.
    Ready,
}

impl LinkState {
    /// Its name in logs and JSON: `down`, `configuring`, `ready`.
    pub fn name(self) -> &'static str {
        match self {
            LinkState::Down => "down",
            LinkState::Configuring => "configuring",
            LinkState::Ready => "ready",
        }
    }
}

/// What a gateway has counted since it started (never reset).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ModemCounters {
    /// Connections to the modem made.
    pub connects: u64,
    /// Connections lost.
    pub disconnects: u64,
    /// Frames received from the modem and published.
    pub received: u64,
    /// Transmissions the modem confirmed.
    pub sent: u64,
    /// Transmissions the gateway could not send: refused before sending (link down, modem not ready,
    /// queue full, too long), failed by the modem, or dropped when the link went down.
    pub unsent: u64,
    /// Lines or records from the modem that were not its protocol's (garbage, bad checksums).
    pub garbage: u64,
    /// Frames the modem heard but could not decode.
    pub bad_frames: u64,
    /// Errors the modem reported.
    pub modem_errors: u64,
    /// Modem reboots seen.
    pub reboots: u64,
    /// Pings heard without a time of arrival (no range can be taken from them): not published.
    pub pings_without_arrival: u64,
    /// An AUV's reports not sent because the ping they answer was another AUV's turn to reply (one
    /// reply per ping, round robin: replies would collide at the beacon).
    pub reports_not_our_turn: u64,
}

/// A gateway's report on its modem link, on [`crate::keys::modem_link`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ModemLink {
    /// Report time and sequence number.
    pub header: Header,
    /// The modem kind (`micromodem`, `evologics`).
    pub modem: String,
    /// The device, as given to the gateway (`tcp:HOST:PORT`, `serial:/dev/PATH:BAUD`).
    pub device: String,
    /// The link's state now.
    pub state: LinkState,
    /// When it entered that state (ns, mission time).
    pub since_ns: u64,
    /// Counters since the gateway started.
    pub counters: ModemCounters,
}

impl Message for ModemLink {
    const NAME: &'static str = "ModemLink";

    fn check(&self) -> Result<(), String> {
        if self.since_ns > self.header.t_ns {
            return Err(format!(
                "state since {} ns, after the report at {} ns",
                self.since_ns, self.header.t_ns
            ));
        }
        Ok(())
    }
}
