//! The lockstep simulation clock. The master (world-sim) grants steps; every member reports when it is
//! done with a step and when it next needs to act, and the clock jumps to the next event. No process
//! reads the wall clock in simulation.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::Message;

/// Master → one member, on that member's own key ([`crate::keys::sim_grant`]): with `act`, process
/// everything up to and including `t_ns`, then report [`Ready`]. Only the members that have something
/// to do in a step are granted it (messages on their keys, or an event due): the others are not woken,
/// and the master folds their last digest. A grant without `act` is the master asking a member that
/// has nothing to do in the step to publish again what it published in its last step before (a step
/// has made no progress: somebody lacks a message).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Grant {
    /// Step number, from 0, consecutive over the run (a member sees the steps it is granted, so its
    /// numbers have gaps).
    pub step: u64,
    /// The simulated time of the step (ns since mission start).
    pub t_ns: u64,
    /// How many messages each stream (a key expression) has carried so far, from the members' last
    /// [`Ready`]: a member acts on the grant only once it has received all of them on the streams it
    /// subscribes to.
    pub expect: Vec<(String, u64)>,
    /// Whether the member acts in this step (else: republish only; see above).
    pub act: bool,
    /// If given, the member may also act in this step at its own next events before this time (ns),
    /// with no new messages, one after the other, until it publishes on a key that wakes a member
    /// (one of `wakers`): no other member acts before then, so each is the step it would have been
    /// granted alone. Given only when the member is the step's one member; it may ignore it.
    pub horizon_ns: Option<u64>,
    /// In step 0's grants: the key expressions whose messages wake a member (every member's
    /// subscriptions but the passive ones and the sinks'), for `horizon_ns`. Empty after.
    pub wakers: Vec<String>,
}

impl Message for Grant {
    const NAME: &'static str = "Grant";
}

/// Member → master: done with `step`; everything the member published for it has been put on the bus.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Ready {
    /// The member's name (as in its liveliness token).
    pub member: String,
    /// The step completed; [`Ready::JOINED`] before the first grant.
    pub step: u64,
    /// The next time the member must act on its own (a timer, a pending delivery), if any (ns).
    pub next_event_ns: Option<u64>,
    /// Messages the member published, per stream, since the run started: receivers wait until they
    /// have seen them all before acting on the next grant, so a lost message stalls loudly instead of
    /// silently changing the result.
    pub published: Vec<(String, u64)>,
    /// A digest of the member's state after the step, for reproducibility checks.
    pub digest: u64,
    /// The key expressions the member subscribes to, in its joining Ready ([`Ready::JOINED`]; empty
    /// after): the master grants it the steps in which something was published on them.
    pub subscriptions: Vec<String>,
    /// In its joining Ready: the member is a sink (`wire::node::Node::sink`), granted its messages in
    /// batches and left out of the digest.
    pub sink: bool,
    /// In its joining Ready: those of `subscriptions` whose messages do not wake the member
    /// (`wire::node::Node::passive`): the master hands them to it with its next step instead.
    pub passive: Vec<String>,
    /// When the member last acted in `step` (ns): the grant's time, or later if it acted at its own
    /// events before the grant's `horizon_ns`. What it published then is handled from this time on.
    pub t_ns: u64,
}

impl Ready {
    /// The `step` of the Ready a member sends once it has joined, before any grant.
    pub const JOINED: u64 = u64::MAX;
}

impl Message for Ready {
    const NAME: &'static str = "Ready";
}

/// Master → members: the run is over (normally or not).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Stop {
    /// Whether the mission completed.
    pub completed: bool,
    /// Why the run stopped.
    pub reason: String,
    /// Steps granted, microsteps included.
    pub steps: u64,
    /// The clock's fold of every member's digest at every step: equal runs have equal digests.
    pub digest: u64,
}

impl Message for Stop {
    const NAME: &'static str = "Stop";
}
