//! The lockstep clock in memory: every node in one process, no Zenoh, the same steps as [`crate::clock`]
//! (the same inboxes in the same order, the same microsteps, the same digest). It is the test driver the
//! process cores are checked with end to end, and what an in-process run builds on.

use std::collections::BTreeMap;

use wire::node::{Digest, Node, NodeError, Outbox, Publication};
use zenoh::key_expr::KeyExpr;

use crate::clock::{advance, batch_due, fold, horizon_of, published_in_last_step, RunAhead};
use crate::gate::Rejections;
use crate::BusError;

/// A node with its input type hidden, so that nodes of every kind share one bus.
pub trait AnyNode {
    /// [`Node::name`].
    fn name(&self) -> &str;
    /// [`Node::subscriptions`].
    fn subscriptions(&self) -> Vec<String>;
    /// Decodes each payload (refusals counted in `rejections`) and steps.
    fn step_raw(
        &mut self,
        now_ns: u64,
        inbox: &[Publication],
        rejections: &Rejections,
        out: &mut Outbox,
    ) -> Result<(), NodeError>;
    /// [`Node::next_event_ns`].
    fn next_event_ns(&self) -> Option<u64>;
    /// [`Node::digest`].
    fn digest(&self) -> u64;
    /// [`Node::sink`].
    fn sink(&self) -> bool;
    /// [`Node::passive`].
    fn passive(&self) -> Vec<String>;
}

impl<N: Node> AnyNode for N {
    fn name(&self) -> &str {
        Node::name(self)
    }

    fn subscriptions(&self) -> Vec<String> {
        Node::subscriptions(self)
    }

    fn step_raw(
        &mut self,
        now_ns: u64,
        inbox: &[Publication],
        rejections: &Rejections,
        out: &mut Outbox,
    ) -> Result<(), NodeError> {
        let mut inputs = Vec::with_capacity(inbox.len());
        for p in inbox {
            match self.decode(&p.key, &p.payload) {
                Ok(input) => {
                    rejections.accept();
                    inputs.push(input);
                }
                Err(why) => rejections.reject(&p.key, &why),
            }
        }
        self.step(now_ns, inputs, out)
    }

    fn next_event_ns(&self) -> Option<u64> {
        Node::next_event_ns(self)
    }

    fn digest(&self) -> u64 {
        Node::digest(self)
    }

    fn sink(&self) -> bool {
        Node::sink(self)
    }

    fn passive(&self) -> Vec<String> {
        Node::passive(self)
    }
}

/// One member of the in-memory clock.
struct Slot<'a> {
    node: &'a mut dyn AnyNode,
    subscriptions: Vec<KeyExpr<'static>>,
    /// Those of its subscriptions whose messages wake it: all but the passive ones, none of a sink's.
    wakers: Vec<KeyExpr<'static>>,
    rejections: Rejections,
    /// Published and not yet handed to it: per key, in publication order.
    pending: BTreeMap<String, Vec<Publication>>,
    /// Whether a message in `pending` wakes it.
    woken: bool,
}

impl Slot<'_> {
    /// Hands the node its pending messages and steps it at `t_ns`; returns what it published.
    fn step(&mut self, t_ns: u64) -> Result<Vec<Publication>, BusError> {
        let inbox: Vec<Publication> = std::mem::take(&mut self.pending)
            .into_values()
            .flatten()
            .collect();
        self.woken = false;
        self.step_on(t_ns, &inbox)
    }

    /// As [`Slot::step`], then, within `horizon` ([`wire::sim::Grant::horizon_ns`]), at its next
    /// events with no new messages as a member runs ahead, by the member's rule (`ahead`,
    /// [`crate::clock::Member::run_ahead`]). Returns what it published and when it last acted.
    fn step_ahead(
        &mut self,
        t_ns: u64,
        horizon: Option<u64>,
        ahead: &mut RunAhead,
    ) -> Result<(Vec<Publication>, u64), BusError> {
        ahead.begin_at(t_ns, horizon);
        let mut published = self.step(t_ns)?;
        let mut noted = 0;
        loop {
            for p in &published[noted..] {
                ahead.published(&p.key);
            }
            noted = published.len();
            let Some(t) = ahead.next(self.node.next_event_ns()) else {
                return Ok((published, ahead.acted_ns()));
            };
            published.extend(self.step_on(t, &[])?);
        }
    }

    /// Steps the node at `t_ns` on `inbox`; returns what it published.
    fn step_on(&mut self, t_ns: u64, inbox: &[Publication]) -> Result<Vec<Publication>, BusError> {
        let mut out = Outbox::default();
        self.node
            .step_raw(t_ns, inbox, &self.rejections, &mut out)
            .map_err(|e| BusError::Protocol(format!("{}: {e}", self.node.name())))?;
        for r in &out.rejections {
            self.rejections.reject(
                &r.key,
                &wire::node::Refusal::Invalid {
                    message: "input",
                    reason: r.reason.clone(),
                },
            );
        }
        if self.node.sink() && (!out.publications.is_empty() || self.node.next_event_ns().is_some())
        {
            return Err(BusError::Protocol(format!(
                "{} is a sink and published or asked for an event: a sink does neither",
                self.node.name()
            )));
        }
        Ok(out.publications)
    }
}

/// How an in-memory run ended: the same summary the clock's master gives.
pub use crate::clock::RunSummary;

/// Runs `nodes` on the lockstep clock from 0 to `end_ns`, as world-sim's master would: each step hands
/// each node what was published on its keys before the step (in key order, then publication order),
/// and steps only the nodes with such messages or a due event (every node in step 0). Messages that do
/// not wake their reader (a sink's, and those on a node's passive keys) wait for a step it is granted
/// anyway, or for the first step of the next batch period (a simulated second), or for a last step at
/// the end (not folded);
/// sinks are left out of the digest. A step that published what wakes a node is followed by a
/// microstep at the same time, else time jumps to the earliest next event. Returns the summary, with
/// the digest folded as the master folds it.
pub fn run(nodes: Vec<&mut dyn AnyNode>, end_ns: u64) -> Result<RunSummary, BusError> {
    let mut slots = Vec::new();
    for node in nodes {
        let subscriptions = node
            .subscriptions()
            .into_iter()
            .map(|k| {
                KeyExpr::new(k.clone()).map_err(|e| BusError::Config(format!("key `{k}`: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let wakers = if node.sink() {
            Vec::new()
        } else {
            let passive = node.passive();
            subscriptions
                .iter()
                .filter(|k| !passive.iter().any(|p| p == k.as_str()))
                .cloned()
                .collect()
        };
        slots.push(Slot {
            node,
            subscriptions,
            wakers,
            rejections: Rejections::new(),
            pending: BTreeMap::new(),
            woken: false,
        });
    }
    // The master folds readies in member-name order.
    slots.sort_by(|a, b| a.node.name().cmp(b.node.name()));
    let mut ahead = RunAhead::with_wakers(slots.iter().flat_map(|s| s.wakers.clone()).collect());
    let mut digest = Digest::new();
    let (mut step, mut t_ns, mut microsteps) = (0u64, 0u64, 0u32);
    let mut last_t_ns: Option<u64> = None;
    loop {
        let batch = batch_due(last_t_ns, t_ns);
        // As the master grants: after step 0, only nodes woken by a message or with a due event
        // step, and, when a batch is due, those with messages that did not wake them; the others'
        // digests are folded unchanged.
        let granted: Vec<bool> = slots
            .iter()
            .map(|slot| {
                let batch_due = batch && !slot.pending.is_empty();
                let event_due = slot.node.next_event_ns().is_some_and(|e| e <= t_ns);
                step == 0 || slot.woken || batch_due || event_due
            })
            .collect();
        // As the master's horizon: a step of one node (not a sink), up to every other's next event.
        let stepping: Vec<usize> = (0..slots.len()).filter(|&i| granted[i]).collect();
        let horizon = match stepping.as_slice() {
            [only] => {
                let others = (slots.iter().enumerate())
                    .filter(|(i, _)| i != only)
                    .filter_map(|(_, s)| s.node.next_event_ns());
                horizon_of(step, slots[*only].node.sink(), others, end_ns)
            }
            _ => None,
        };
        let mut published = Vec::new();
        let mut next: Option<u64> = None;
        let mut acted_ns = t_ns;
        for (slot, granted) in slots.iter_mut().zip(granted) {
            if granted {
                let (p, acted) = slot.step_ahead(t_ns, horizon, &mut ahead)?;
                published.extend(p);
                acted_ns = acted_ns.max(acted);
            }
            if !slot.node.sink() {
                fold(&mut digest, slot.node.name(), slot.node.digest());
            }
            if let Some(t) = slot.node.next_event_ns() {
                next = Some(next.map_or(t, |n| n.min(t)));
            }
        }
        step += 1;
        last_t_ns = Some(t_ns);
        for p in published {
            let key = KeyExpr::new(p.key.clone())
                .map_err(|e| BusError::Protocol(format!("published on `{}`: {e}", p.key)))?;
            for slot in slots.iter_mut() {
                if slot.subscriptions.iter().any(|s| s.includes(&key)) {
                    slot.woken |= slot.wakers.iter().any(|s| s.includes(&key));
                    slot.pending
                        .entry(p.key.clone())
                        .or_default()
                        .push(p.clone());
                }
            }
        }
        let wakes = slots.iter().any(|s| s.woken);
        match advance(acted_ns, wakes, next, end_ns, &mut microsteps)? {
            Some(t) => t_ns = t,
            None => {
                t_ns = acted_ns;
                // As the master's last step: the messages still waiting, not folded.
                for slot in slots.iter_mut().filter(|s| !s.pending.is_empty()) {
                    if let Some(p) = slot.step(t_ns)?.first() {
                        return Err(published_in_last_step(slot.node.name(), &p.key));
                    }
                }
                return Ok(RunSummary {
                    steps: step,
                    final_t_ns: t_ns,
                    digest: digest.value(),
                });
            }
        }
    }
}
