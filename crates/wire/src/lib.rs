//! navstack's wire: every message that crosses a process boundary, the one codec gate they cross it
//! through, and every Zenoh key expression they travel on.
//!
//! - [`codec`]: [`encode`] / [`decode`], the only codec calls in the workspace: a [`WIRE_VERSION`] byte,
//!   then postcard 1.x. `decode` rejects another version, a malformed body and trailing bytes, naming the
//!   message type.
//! - [`acoustic`]: what a real modem carries: a [`acoustic::BeaconPing`] (≤ 32 bytes, one WHOI Micro-Modem
//!   rate-0 frame) and an [`acoustic::ErrorReport`] (≤ 64 bytes), with quantised fields; [`auth`]: their
//!   tags and freshness rule when a mission has a frame key.
//! - One module per direction on the bus: [`channel`] (nodes ↔ the acoustic channel), [`vehicle`]
//!   (world-sim ↔ the vehicles' sensors and actuators), [`nav`] (localizers and the planner → everyone),
//!   [`sim`] (the lockstep clock).
//! - [`json`]: every message as JSON (what `navstack echo` prints and recordings hold), its JSON Schema,
//!   and [`json::Tally`], a subscriber's count of what it missed.
//! - [`keys`]: the key expressions, each documented with who publishes and who subscribes, and their
//!   parser; [`table`]: the node table (nodes, modem addresses, member names, who publishes on which key).
//! - [`origin`]: the attachment naming the publisher and numbering its payloads; [`node`]: the contract
//!   between a process's sans-IO core and the driver in `bus`.
//!
//! Every bus message starts with a [`Header`] carrying the (simulated or real) time at which it was
//! produced, in nanoseconds, and a per-stream sequence number. Zenoh's own timestamps are not used: a
//! router may rewrite them.

pub mod acoustic;
pub mod auth;
pub mod channel;
pub mod codec;
pub mod json;
pub mod keys;
pub mod nav;
pub mod node;
pub mod origin;
pub mod sim;
pub mod table;
pub mod vehicle;

pub use codec::{decode, encode, DecodeError, Message, WIRE_VERSION};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The first field of every bus message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Header {
    /// When the message was produced: simulated time since the mission start in simulation, Unix time in
    /// the field (ns).
    pub t_ns: u64,
    /// Per-stream sequence number, from 0, so that a receiver can count gaps.
    pub seq: u64,
}

/// The header at the front of an encoded bus message, if the bytes start with one (every message of
/// [`channel`], [`vehicle`] and [`nav`] does), without decoding the rest.
pub fn peek_header(bytes: &[u8]) -> Option<Header> {
    let (&version, body) = bytes.split_first()?;
    if version != WIRE_VERSION {
        return None;
    }
    postcard::take_from_bytes::<Header>(body)
        .ok()
        .map(|(h, _)| h)
}

/// Nanoseconds in a second.
pub const NS_PER_S: f64 = 1e9;

/// Seconds to nanoseconds, rounded to the nearest nanosecond (negative times clamp to 0).
pub fn ns_from_s(t_s: f64) -> u64 {
    (t_s * NS_PER_S).round().max(0.0) as u64
}

/// Nanoseconds to seconds.
pub fn s_from_ns(t_ns: u64) -> f64 {
    t_ns as f64 / NS_PER_S
}
