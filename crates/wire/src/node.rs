//! The node contract: what every process's sans-IO core is to the driver in `bus` (DESIGN 1.2).
//!
//! A [`Node`] is given the time and the messages delivered for it, and returns what it publishes (into an
//! [`Outbox`]) and when it next wants to act. It never sees the bus: the driver subscribes, checks every
//! payload's [`crate::origin::Origin`] and sequence number, calls [`Node::decode`], counts and drops what
//! is refused, and publishes the outbox. The same node runs on the lockstep clock (simulation) and on the
//! wall clock (field, rehearsal) without knowing which; tests drive it in memory.

use crate::codec::{decode, DecodeError, Message};
use crate::Header;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Why a payload was refused before it reached a node.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// It is not a valid encoding of the message the key carries.
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// It decodes, but a value is impossible (not finite, a time outside the mission, an unknown node).
    #[error("{message}: {reason}")]
    Invalid {
        /// The message type.
        message: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// It carries no [`crate::origin::Origin`], or one that does not decode.
    #[error("no valid origin attachment ({0})")]
    NoOrigin(String),
    /// The origin names a sender that does not publish on this key.
    #[error("sender `{sender}` does not publish on this key")]
    WrongSender {
        /// Who the origin claims sent it.
        sender: String,
    },
    /// A sequence number already seen, or too old to be told from one already seen.
    #[error("sequence number {seq} from `{sender}` is a duplicate or stale")]
    Stale {
        /// The sender.
        sender: String,
        /// The sequence number.
        seq: u64,
    },
    /// Not for this node (a key it does not read, a frame for another receiver).
    #[error("{0}")]
    Unexpected(String),
    /// An acoustic frame whose tag or freshness is wrong ([`crate::auth`]).
    #[error(transparent)]
    Frame(#[from] crate::auth::FrameRejection),
}

impl Refusal {
    /// The frame counter it goes in ([`crate::auth::FrameRejection::kind`]), if it is a frame's.
    pub fn frame_kind(&self) -> Option<&'static str> {
        match self {
            Refusal::Frame(f) => Some(f.kind()),
            _ => None,
        }
    }
}

/// Decodes a `T` and checks its values ([`Message::check`]): what a node's [`Node::decode`] calls.
pub fn decode_checked<T: Message>(bytes: &[u8]) -> Result<T, Refusal> {
    let value: T = decode(bytes)?;
    value.check().map_err(|reason| Refusal::Invalid {
        message: T::NAME,
        reason,
    })?;
    Ok(value)
}

/// One message for the bus: the key and the encoded payload.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Publication {
    /// The key expression.
    pub key: String,
    /// The encoded message ([`crate::encode`]).
    pub payload: Vec<u8>,
}

/// An input the node itself refused after decoding (a command for another step, a frame from a node
/// that is not its key's): counted by the driver like the refusals it makes itself.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rejection {
    /// The key the input came on.
    pub key: String,
    /// Why.
    pub reason: String,
    /// The frame counter it goes in, if it is an acoustic frame refused for its tag or freshness
    /// ([`crate::auth::FrameRejection::kind`]).
    pub frame_kind: Option<&'static str>,
}

/// What a node produces in one step.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Outbox {
    /// To publish, in order.
    pub publications: Vec<Publication>,
    /// Inputs refused after decoding.
    pub rejections: Vec<Rejection>,
}

impl Outbox {
    /// Queues `message` for `key`.
    pub fn publish<T: Message>(&mut self, key: impl Into<String>, message: &T) {
        self.publications.push(Publication {
            key: key.into(),
            payload: crate::encode(message),
        });
    }

    /// Records that the input on `key` was refused, and why.
    pub fn reject(&mut self, key: impl Into<String>, reason: impl std::fmt::Display) {
        self.rejections.push(Rejection {
            key: key.into(),
            reason: reason.to_string(),
            frame_kind: None,
        });
    }

    /// Records that the acoustic frame on `key` was refused for its tag or freshness.
    pub fn reject_frame(&mut self, key: impl Into<String>, why: &crate::auth::FrameRejection) {
        self.rejections.push(Rejection {
            key: key.into(),
            reason: why.to_string(),
            frame_kind: Some(why.kind()),
        });
    }
}

/// A node failed in a way no input explains (a broken invariant): the process stops.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct NodeError(pub String);

/// A process's sans-IO core, as the driver runs it.
pub trait Node {
    /// A decoded input.
    type Input;

    /// The member name (liveliness, clock, origin of everything it publishes).
    fn name(&self) -> &str;

    /// Key expressions it reads (wildcards allowed).
    fn subscriptions(&self) -> Vec<String>;

    /// Keys it publishes on, declared before it starts.
    fn outputs(&self) -> Vec<String>;

    /// Decodes and checks a payload that arrived on `key` (its origin already checked).
    fn decode(&self, key: &str, payload: &[u8]) -> Result<Self::Input, Refusal>;

    /// Acts at `now_ns` (ns since the mission epoch) on `inputs`, in delivery order, publishing into `out`.
    /// On the lockstep clock a step's inputs come all at once, in key order then publication order; on
    /// the wall clock one at a time as they arrive, and with none at the node's own events.
    fn step(
        &mut self,
        now_ns: u64,
        inputs: Vec<Self::Input>,
        out: &mut Outbox,
    ) -> Result<(), NodeError>;

    /// When the node next wants to act on its own (ns), if ever.
    fn next_event_ns(&self) -> Option<u64>;

    /// A digest of its state, for the lockstep clock's reproducibility check.
    fn digest(&self) -> u64;

    /// Called once when the run stops (for a last log line).
    fn finish(&mut self) {}

    /// Whether the node is a sink: it publishes nothing, keeps no timers, and what it makes of its
    /// inputs does not depend on when or in what batches it gets them (an evaluator, a recorder). The
    /// lockstep clock then hands it its messages in batches (one a simulated second, and at the end) instead
    /// of in the step after each is published, and leaves it out of the run's digest.
    fn sink(&self) -> bool {
        false
    }

    /// Of its [`Node::subscriptions`], those whose messages need not wake it: the lockstep clock hands
    /// them to it with its next step (one it is granted for another message or its own event, or a
    /// last one at the end) instead of in the step after each is published. Only for inputs that the
    /// node merely takes note of: handling one publishes nothing and asks for no event, and what the
    /// node makes of it does not depend on the step it gets it in (it reads the message's own time,
    /// not the step's), so that only the run's digest, not its outputs, sees the difference. The
    /// beacon's planner takes the AUVs' reports so: it uses them at its next fix. Empty by default.
    fn passive(&self) -> Vec<String> {
        Vec::new()
    }
}

/// A stable hash (FNV-1a, 64 bits) of a node's state, for the digest it reports at every lockstep step:
/// equal states give equal digests on every run and machine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Digest(u64);

impl Default for Digest {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Digest {
    /// An empty digest.
    pub fn new() -> Self {
        Self::default()
    }

    /// Folds in `bytes`.
    pub fn bytes(&mut self, bytes: &[u8]) -> &mut Self {
        for b in bytes {
            self.0 = (self.0 ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
        self
    }

    /// Folds in `value`.
    pub fn u64(&mut self, value: u64) -> &mut Self {
        self.bytes(&value.to_le_bytes())
    }

    /// Folds in the bits of `value`.
    pub fn f64(&mut self, value: f64) -> &mut Self {
        self.u64(value.to_bits())
    }

    /// The digest so far.
    pub fn value(&self) -> u64 {
        self.0
    }
}

/// A process's account of itself, published by its driver (not counted by the clock) every second of
/// wall time and when it stops, on [`crate::keys::status`]: what it accepted and what it refused.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct NodeStatus {
    /// Mission time of the status, and the status's own sequence number.
    pub header: Header,
    /// The member name.
    pub member: String,
    /// The driver's incarnation (a new one at every start of the process).
    pub incarnation: u64,
    /// Payloads delivered to the node.
    pub accepted: u64,
    /// Payloads refused, per key, in key order.
    pub rejected: Vec<(String, u64)>,
    /// Whether the node has stopped (its last status).
    pub stopped: bool,
}

impl Message for NodeStatus {
    const NAME: &'static str = "NodeStatus";
}

impl NodeStatus {
    /// Payloads refused on every key.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().map(|(_, n)| n).sum()
    }
}
