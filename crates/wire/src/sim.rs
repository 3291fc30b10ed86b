//! The lockstep simulation clock. The master (world-sim) grants steps; every member reports when it is
//! done with a step and when it next needs to act, and the clock jumps to the next event. No process
//! reads the wall clock in simulation.

use serde::{Deserialize, Serialize};

use crate::codec::Message;

/// Master → members: process everything up to and including `t_ns`, then report [`Ready`].
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Grant {
    /// Step number, from 0, consecutive.
    pub step: u64,
    /// The simulated time of the step (ns since mission start).
    pub t_ns: u64,
    /// How many messages each stream (a key expression) has carried so far, from the members' last
    /// [`Ready`]: a member acts on the grant only once it has received all of them on the streams it
    /// subscribes to.
    pub expect: Vec<(String, u64)>,
}

impl Message for Grant {
    const NAME: &'static str = "Grant";
}

/// Member → master: done with `step`; everything the member published for it has been put on the bus.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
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
}

impl Ready {
    /// The `step` of the Ready a member sends once it has joined, before any grant.
    pub const JOINED: u64 = u64::MAX;
}

impl Message for Ready {
    const NAME: &'static str = "Ready";
}

/// Master → members: the run is over (normally or not).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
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
