//! The lockstep clock in memory: every node in one process, no Zenoh, the same steps as [`crate::clock`]
//! (the same inboxes in the same order, the same microsteps, the same digest). It is the test driver the
//! process cores are checked with end to end, and what an in-process run builds on.

use std::collections::BTreeMap;

use wire::node::{Digest, Node, NodeError, Outbox, Publication};
use zenoh::key_expr::KeyExpr;

use crate::clock::{advance, fold};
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
}

/// One member of the in-memory clock.
struct Slot<'a> {
    node: &'a mut dyn AnyNode,
    subscriptions: Vec<KeyExpr<'static>>,
    rejections: Rejections,
}

/// How an in-memory run ended: the same summary the clock's master gives.
pub use crate::clock::RunSummary;

/// Runs `nodes` on the lockstep clock from 0 to `end_ns`, as world-sim's master would: each step hands
/// each node what was published on its keys before the step (in key order, then publication order),
/// and steps only the nodes with such messages or a due event (every node in step 0); sinks are left
/// out of the digest (they are stepped here with every message at once: by their contract, the batches
/// the multi-process clock hands them instead change nothing);
/// a step in which anything was published is followed by a microstep at the same time, else time jumps
/// to the earliest next event. Returns the summary, with the digest folded as the master folds it.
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
        slots.push(Slot {
            node,
            subscriptions,
            rejections: Rejections::new(),
        });
    }
    // The master folds readies in member-name order.
    slots.sort_by(|a, b| a.node.name().cmp(b.node.name()));
    // Published and not yet handed to each member: per member, per key, in publication order.
    let mut pending: Vec<BTreeMap<String, Vec<Publication>>> = vec![BTreeMap::new(); slots.len()];
    let mut digest = Digest::new();
    let (mut step, mut t_ns, mut microsteps) = (0u64, 0u64, 0u32);
    loop {
        let mut published = Vec::new();
        let mut next: Option<u64> = None;
        for (i, slot) in slots.iter_mut().enumerate() {
            // As the master grants: after step 0, only nodes with messages or a due event step; the
            // others' digests are folded unchanged.
            let idle = step > 0
                && pending[i].is_empty()
                && slot.node.next_event_ns().is_none_or(|e| e > t_ns);
            if !idle {
                let inbox: Vec<Publication> = std::mem::take(&mut pending[i])
                    .into_values()
                    .flatten()
                    .collect();
                let mut out = Outbox::default();
                slot.node
                    .step_raw(t_ns, &inbox, &slot.rejections, &mut out)
                    .map_err(|e| BusError::Protocol(format!("{}: {e}", slot.node.name())))?;
                for r in &out.rejections {
                    slot.rejections.reject(
                        &r.key,
                        &wire::node::Refusal::Invalid {
                            message: "input",
                            reason: r.reason.clone(),
                        },
                    );
                }
                if slot.node.sink()
                    && (!out.publications.is_empty() || slot.node.next_event_ns().is_some())
                {
                    return Err(BusError::Protocol(format!(
                        "{} is a sink and published or asked for an event: a sink does neither",
                        slot.node.name()
                    )));
                }
                published.extend(out.publications);
            }
            if !slot.node.sink() {
                fold(&mut digest, slot.node.name(), slot.node.digest());
            }
            if let Some(t) = slot.node.next_event_ns() {
                next = Some(next.map_or(t, |n| n.min(t)));
            }
        }
        step += 1;
        let any = !published.is_empty();
        for p in published {
            let key = KeyExpr::new(p.key.clone())
                .map_err(|e| BusError::Protocol(format!("published on `{}`: {e}", p.key)))?;
            for (i, slot) in slots.iter().enumerate() {
                if slot.subscriptions.iter().any(|s| s.includes(&key)) {
                    pending[i].entry(p.key.clone()).or_default().push(p.clone());
                }
            }
        }
        match advance(t_ns, any, next, end_ns, &mut microsteps)? {
            Some(t) => t_ns = t,
            None => {
                return Ok(RunSummary {
                    steps: step,
                    final_t_ns: t_ns,
                    digest: digest.value(),
                })
            }
        }
    }
}
