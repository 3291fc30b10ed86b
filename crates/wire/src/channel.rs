//! Nodes ↔ the acoustic channel (the emulator in simulation, a modem gateway in the field).

use serde::{Deserialize, Serialize};

use crate::codec::Message;
use crate::Header;

/// A node hands a frame to its modem. `header.t_ns` is the transmit time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
