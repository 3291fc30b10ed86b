//! The acoustic-channel-emulator: in simulation, the water between the vehicles (DESIGN.md section 1).
//!
//! Every frame a node hands to its modem (`acoustic/tx/<node>`) reaches each of its receivers
//! (`acoustic/rx/<node>`) after its travel time plus the modem's latency, computed from the true positions
//! at transmit time and the receiver's motion during the flight; or it is lost, by the mission's loss model
//! or because the receiver is beyond the maximum acoustic range. The arrival time carries the range noise,
//! so that one-way travel-time ranging measures the true range plus a seeded error.
//!
//! An AUV's [`wire::acoustic::RangeRequest`] (two-way travel time) is not carried as data: it is the
//! exchange a modem makes by itself. The interrogation leaves the AUV at its transmit time and reaches
//! the beacon (the AUV → beacon link: lost, or counted delivered at once, since nothing is handed to the
//! beacon's node); the beacon's modem answers [`TURNAROUND_S`] later, and the reply comes back (the
//! beacon → AUV link). The AUV receives a [`wire::acoustic::TwoWayRange`] from the beacon at the reply's
//! arrival: the mean of the two legs' travel times plus the link's range error over c, the one-way
//! travel time a modem reports.
//!
//! The work is split in two so that the channel can be tested without a bus and cannot depend on how
//! messages arrive:
//! - [`Channel`], sans-IO: truths and transmissions in, receptions out, every random draw made at the
//!   link's frame number (never in arrival order).
//! - [`ChannelNode`], the node the driver in `bus` runs on either clock: it feeds each step's inputs to
//!   the [`Channel`] (truths first, then transmissions), publishes what is due by the step's time, and
//!   asks to be woken at the next delivery.

use std::collections::BTreeMap;

use navcore::channel::{arrival_time_s, range_error_m, DropoutModel, LinkState};
use navcore::mission::{ChannelParams, Mission};
use navcore::rng::RandomStream;
use navcore::Vec2;
use wire::acoustic::{AcousticFrame, RangeRequest, TwoWayRange};
use wire::channel::{Reception, Transmit};
use wire::node::{decode_checked, Digest, Node, NodeError, Outbox, Refusal};
use wire::table::{members, NodeTable, TableError};
use wire::vehicle::Truth;
use wire::{keys, ns_from_s, s_from_ns, Header};

pub use wire::table::{BEACON as BEACON_NODE, BEACON_ADDRESS};

/// The name of the channel's random stream: every link draws from a child of it, so that the channel's
/// randomness is independent of every other process's.
pub const STREAM_NAME: &str = "acoustic-channel";

/// The largest range outlier (m): outliers are uniform in ±this. The mission file does not configure it;
/// 50 m is far outside any Gaussian error the missions use, so an innovation gate must catch it.
pub const OUTLIER_MAX_M: f64 = 50.0;

/// How long the beacon's modem takes to answer an interrogation (s): the Micro-Modem's default
/// turnaround (`TAT`, 50 ms). The modem measuring the range takes it out of the travel time.
pub const TURNAROUND_S: f64 = 0.05;

/// Why the channel cannot handle a transmission.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ChannelError {
    /// A node involved in a transmission has no truth yet, so where it is is unknown.
    #[error("transmission from `{sender}` at t = {t_s} s: no truth of node `{node}` yet, so its position is unknown")]
    NoTruth {
        /// The node without a truth (the sender or a receiver).
        node: String,
        /// The sending node.
        sender: String,
        /// The transmit time (s).
        t_s: f64,
    },
    /// The sender address is no node of the mission.
    #[error("transmission on `{node}`'s key: sender address {address} is no node of the mission")]
    UnknownAddress {
        /// The node whose key carried it.
        node: String,
        /// The address in the transmission.
        address: u8,
    },
    /// A two-way range request that is not its sender's, or not to the beacon.
    #[error(
        "range request on `{node}`'s key for AUV address {auv} to address {beacon}: expected the \
         sender's own address, to the beacon (address 0)"
    )]
    BadRangeRequest {
        /// The node whose key carried it.
        node: String,
        /// The request's AUV address.
        auv: u8,
        /// The address it interrogates.
        beacon: u8,
    },
    /// The sender address belongs to another node than the one whose key carried it.
    #[error("transmission on `{node}`'s key: sender address {address} is node `{expected}`")]
    SenderMismatch {
        /// The node whose key carried it.
        node: String,
        /// The address in the transmission.
        address: u8,
        /// The node that address belongs to.
        expected: String,
    },
}

/// The traffic of one link (sender → receiver) so far: what the report's `links` table counts.
///
/// `sent` = `delivered` + `lost_dropout` + `lost_out_of_range` + `in_flight`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LinkStats {
    /// The sending node.
    pub from: String,
    /// The receiving node.
    pub to: String,
    /// Frames transmitted on the link.
    pub sent: u64,
    /// Frames handed to the receiver.
    pub delivered: u64,
    /// Frames lost by the loss model.
    pub lost_dropout: u64,
    /// Frames lost because the receiver was beyond the maximum acoustic range.
    pub lost_out_of_range: u64,
    /// Frames on their way: scheduled, not yet delivered.
    pub in_flight: u64,
}

/// One link's random stream, loss-model state and counters.
#[derive(Clone, Debug)]
struct Link {
    stream: RandomStream,
    state: LinkState,
    sent: u64,
    delivered: u64,
    lost_dropout: u64,
    lost_out_of_range: u64,
    in_flight: u64,
}

impl Link {
    fn new(seed: u64, from: u8, to: u8) -> Self {
        Self {
            stream: RandomStream::new(seed, STREAM_NAME)
                .child(u64::from(from) * 256 + u64::from(to)),
            state: LinkState::default(),
            sent: 0,
            delivered: 0,
            lost_dropout: 0,
            lost_out_of_range: 0,
            in_flight: 0,
        }
    }

    /// The range error of `frame` on this link (the channel's noise and outliers, from the link's
    /// own stream: the same whatever else the channel carries).
    fn range_error_m(&self, frame: u64, params: &ChannelParams) -> f64 {
        range_error_m(
            &self.stream,
            frame,
            params.range_noise_m,
            params.outlier_probability,
            OUTLIER_MAX_M,
        )
    }
}

/// A frame on its way to one receiver.
#[derive(Clone, Debug)]
struct InFlight {
    arrival_ns: u64,
    frame: Vec<u8>,
}

/// Where deliveries wait, ordered as they come out: (delivery time (ns), sender address, receiver
/// address, the link's frame number). Unique, since a link's frame numbers are.
type QueueKey = (u64, u8, u8, u64);

/// The acoustic channel, sans IO: a pure function of the mission and of the truths and transmissions fed
/// to it, whatever the order in which the bus delivered them within a step.
#[derive(Clone, Debug)]
pub struct Channel {
    seed: u64,
    params: ChannelParams,
    dropout: DropoutModel,
    /// The nodes and their modem addresses.
    table: NodeTable,
    /// The latest truth of each node, by address.
    truths: Vec<Option<Truth>>,
    links: BTreeMap<(u8, u8), Link>,
    /// Receptions handed out so far, by receiver address (the next reception's `header.seq`).
    receptions: Vec<u64>,
    queue: BTreeMap<QueueKey, InFlight>,
}

impl Channel {
    /// The channel of `mission`, with the loss model its `[channel]` table configures.
    pub fn new(mission: &Mission) -> Result<Self, TableError> {
        Self::with_dropout(mission, mission.channel.dropout)
    }

    /// The channel of `mission` with another loss model than the mission's (range-dependent, bursts),
    /// for the mission files of the future and for tests.
    ///
    /// Nodes: the node table's, the beacon at address 0, then the AUVs in mission order; a mission the
    /// table refuses (more than 255 AUVs, an AUV named `beacon`) is an error.
    pub fn with_dropout(mission: &Mission, dropout: DropoutModel) -> Result<Self, TableError> {
        let table = NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))?;
        let nodes = table.nodes();
        let mut links = BTreeMap::new();
        for auv in 1..=u8::MAX {
            if usize::from(auv) >= nodes.len() {
                break;
            }
            for link in [(BEACON_ADDRESS, auv), (auv, BEACON_ADDRESS)] {
                links.insert(link, Link::new(mission.seed, link.0, link.1));
            }
        }
        Ok(Self {
            seed: mission.seed,
            params: mission.channel,
            dropout,
            truths: vec![None; nodes.len()],
            receptions: vec![0; nodes.len()],
            table,
            links,
            queue: BTreeMap::new(),
        })
    }

    /// The node names by modem address: the beacon, then the AUVs in mission order. Every one of them
    /// receives, so the process declares an `acoustic_rx` output for each.
    pub fn nodes(&self) -> &[String] {
        self.table.nodes()
    }

    /// Records `node`'s latest true position and velocity, from which positions at later (or earlier)
    /// transmit times are extrapolated. A node that is not part of the mission is ignored: nothing is
    /// sent to it or expected from it.
    pub fn on_truth(&mut self, node: &str, truth: &Truth) {
        if let Some(address) = self.table.address(node) {
            self.truths[usize::from(address)] = Some(*truth);
        }
    }

    /// A transmission at `tx.header.t_ns` from node `from_node` (the last chunk of its key): schedules
    /// one delivery per receiver, or counts it lost. A ping from the beacon goes to every AUV; a frame
    /// from an AUV goes to the beacon only.
    ///
    /// Nothing changes on an error: the sender's address must be `from_node`'s, and the sender and every
    /// receiver must have a truth.
    pub fn on_transmit(&mut self, from_node: &str, tx: &Transmit) -> Result<(), ChannelError> {
        let t_ns = tx.header.t_ns;
        let from = tx.from;
        let expected = self
            .table
            .node(from)
            .ok_or_else(|| ChannelError::UnknownAddress {
                node: from_node.to_owned(),
                address: from,
            })?;
        if expected != from_node {
            return Err(ChannelError::SenderMismatch {
                node: from_node.to_owned(),
                address: from,
                expected: expected.to_owned(),
            });
        }
        if let Ok(AcousticFrame::RangeRequest(request)) = wire::decode::<AcousticFrame>(&tx.frame) {
            return self.on_range_request(from_node, tx, &request);
        }
        let receivers: Vec<u8> = if from == BEACON_ADDRESS {
            (1..=u8::MAX).take(self.table.auvs().len()).collect()
        } else {
            vec![BEACON_ADDRESS]
        };
        // Every position first, so that a missing truth leaves the channel untouched.
        let (tx_m, _) = self.position_at(from, from_node, t_ns)?;
        let geometry = receivers
            .iter()
            .map(|&to| {
                self.position_at(to, from_node, t_ns)
                    .map(|(rx_m, rx_velocity_mps)| (to, rx_m, rx_velocity_mps))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let params = self.params;
        let c_mps = params.sound_speed_mps;
        let latency_ns = ns_from_s(params.latency_s);
        for (to, rx_m, rx_velocity_mps) in geometry {
            let Some((frame, link)) = self.send_on(from, to, (rx_m - tx_m).norm()) else {
                continue;
            };
            // Travel time from 0 rather than from the transmit time: the offset is exact in ns.
            let travel_s = arrival_time_s(0.0, tx_m, rx_m, rx_velocity_mps, c_mps);
            let error_m = link.range_error_m(frame, &params);
            // A negative error larger than the range would put the arrival before the transmission:
            // ns_from_s clamps the flight to 0.
            let arrival_ns = t_ns.saturating_add(ns_from_s(travel_s + error_m / c_mps));
            let delivery_ns = arrival_ns.saturating_add(latency_ns);
            link.in_flight += 1;
            self.queue.insert(
                (delivery_ns, from, to, frame),
                InFlight {
                    arrival_ns,
                    frame: tx.frame.clone(),
                },
            );
        }
        Ok(())
    }

    /// One frame on the link `from → to` over `range_m`: numbered, drawn for loss, and counted if lost.
    /// Returns its number on the link and the link if it gets through.
    fn send_on(&mut self, from: u8, to: u8, range_m: f64) -> Option<(u64, &mut Link)> {
        let link = self
            .links
            .entry((from, to))
            .or_insert_with(|| Link::new(self.seed, from, to));
        let frame = link.sent;
        link.sent += 1;
        // The loss model draws for every frame, heard or not, so that a bursty link's chain makes
        // exactly one transition per frame.
        let dropped = self
            .dropout
            .is_lost(&link.stream, frame, range_m, &mut link.state);
        if range_m > self.params.max_range_m {
            link.lost_out_of_range += 1;
            return None;
        }
        if dropped {
            link.lost_dropout += 1;
            return None;
        }
        Some((frame, link))
    }

    /// An AUV's interrogation of the beacon (module docs): one draw on each leg's link for loss and
    /// range, a [`TwoWayRange`] scheduled for the AUV. Nothing changes on an error.
    fn on_range_request(
        &mut self,
        from_node: &str,
        tx: &Transmit,
        request: &RangeRequest,
    ) -> Result<(), ChannelError> {
        let (auv, beacon) = (tx.from, request.beacon);
        if request.auv != auv || beacon != BEACON_ADDRESS {
            return Err(ChannelError::BadRangeRequest {
                node: from_node.to_owned(),
                auv: request.auv,
                beacon,
            });
        }
        let t_ns = tx.header.t_ns;
        let c_mps = self.params.sound_speed_mps;
        let (auv_m, auv_velocity_mps) = self.position_at(auv, from_node, t_ns)?;
        let (beacon_m, beacon_velocity_mps) = self.position_at(beacon, from_node, t_ns)?;
        // The interrogation, AUV → beacon: nothing is handed to the beacon's node.
        let Some((_, out_link)) = self.send_on(auv, beacon, (beacon_m - auv_m).norm()) else {
            return Ok(());
        };
        out_link.delivered += 1;
        let out_s = arrival_time_s(0.0, auv_m, beacon_m, beacon_velocity_mps, c_mps);
        // The reply, beacon → AUV, from where the beacon is when it answers.
        let reply_s = out_s + TURNAROUND_S;
        let beacon_then_m = beacon_m + beacon_velocity_mps * reply_s;
        let auv_then_m = auv_m + auv_velocity_mps * reply_s;
        let params = self.params;
        let Some((frame, back_link)) =
            self.send_on(beacon, auv, (auv_then_m - beacon_then_m).norm())
        else {
            return Ok(());
        };
        let back_s = arrival_time_s(0.0, beacon_then_m, auv_then_m, auv_velocity_mps, c_mps);
        let error_m = back_link.range_error_m(frame, &params);
        // What the AUV's modem measures: half the round trip less the turnaround (a negative error
        // larger than the range clamps the travel time to 0).
        let travel_ns = ns_from_s(0.5 * (out_s + back_s) + error_m / c_mps);
        let arrival_ns = t_ns
            .saturating_add(ns_from_s(TURNAROUND_S))
            .saturating_add(2 * travel_ns);
        let delivery_ns = arrival_ns.saturating_add(ns_from_s(params.latency_s));
        back_link.in_flight += 1;
        self.queue.insert(
            (delivery_ns, beacon, auv, frame),
            InFlight {
                arrival_ns,
                frame: wire::encode(&AcousticFrame::Range(TwoWayRange {
                    auv,
                    beacon,
                    ping_seq: request.ping_seq,
                    travel_time_ns: travel_ns,
                })),
            },
        );
        Ok(())
    }

    /// Deliveries due at or before `t_ns`, in (delivery time, sender, receiver, frame) order, removed
    /// from the queue; each with its receiver's node name. `header.seq` counts the receiver's receptions.
    pub fn due(&mut self, t_ns: u64) -> Vec<(String, Reception)> {
        let mut out = Vec::new();
        while let Some(entry) = self.queue.first_entry() {
            if entry.key().0 > t_ns {
                break;
            }
            let ((delivery_ns, from, to, _frame), in_flight) = entry.remove_entry();
            if let Some(link) = self.links.get_mut(&(from, to)) {
                link.in_flight -= 1;
                link.delivered += 1;
            }
            let receiver = usize::from(to);
            let seq = self.receptions[receiver];
            self.receptions[receiver] += 1;
            out.push((
                self.table.nodes()[receiver].clone(),
                Reception {
                    header: Header {
                        t_ns: delivery_ns,
                        seq,
                    },
                    from,
                    arrival_ns: in_flight.arrival_ns,
                    frame: in_flight.frame,
                },
            ));
        }
        out
    }

    /// When the next delivery is due (ns), if any: the channel's next own event for the clock.
    pub fn next_delivery_ns(&self) -> Option<u64> {
        self.queue.first_key_value().map(|(key, _)| key.0)
    }

    /// Per link (sender → receiver, ordered by addresses), the traffic so far, for the log and the report.
    pub fn link_stats(&self) -> Vec<LinkStats> {
        self.links
            .iter()
            .map(|(&(from, to), link)| LinkStats {
                from: self.table.nodes()[usize::from(from)].clone(),
                to: self.table.nodes()[usize::from(to)].clone(),
                sent: link.sent,
                delivered: link.delivered,
                lost_dropout: link.lost_dropout,
                lost_out_of_range: link.lost_out_of_range,
                in_flight: link.in_flight,
            })
            .collect()
    }

    /// A hash of the whole state (truths, link counters and states, the queue, reception counts), for
    /// the clock's reproducibility check: equal inputs give equal digests on every run and machine.
    pub fn digest(&self) -> u64 {
        let mut hash = Digest::new();
        for truth in &self.truths {
            match truth {
                None => {
                    hash.u64(0);
                }
                Some(t) => {
                    hash.u64(1);
                    hash.u64(t.header.t_ns);
                    hash.u64(t.header.seq);
                    for x in t.position_m.iter().chain(&t.velocity_mps) {
                        hash.u64(x.to_bits());
                    }
                }
            }
        }
        for (&(from, to), link) in &self.links {
            hash.u64(u64::from(from) * 256 + u64::from(to));
            for n in [
                link.sent,
                link.delivered,
                link.lost_dropout,
                link.lost_out_of_range,
                link.in_flight,
                u64::from(link.state.in_burst),
            ] {
                hash.u64(n);
            }
        }
        for &n in &self.receptions {
            hash.u64(n);
        }
        for (&(delivery_ns, from, to, frame), in_flight) in &self.queue {
            for n in [
                delivery_ns,
                u64::from(from),
                u64::from(to),
                frame,
                in_flight.arrival_ns,
                in_flight.frame.len() as u64,
            ] {
                hash.u64(n);
            }
            hash.bytes(&in_flight.frame);
        }
        hash.value()
    }

    /// Where node `address` is at `t_ns` and how fast it moves: its latest truth extrapolated with its
    /// velocity (truths come every τ, transmissions in between).
    fn position_at(
        &self,
        address: u8,
        sender: &str,
        t_ns: u64,
    ) -> Result<(Vec2, Vec2), ChannelError> {
        let index = usize::from(address);
        let truth = self.truths.get(index).copied().flatten().ok_or_else(|| {
            let node = self.table.nodes().get(index).cloned().unwrap_or_default();
            ChannelError::NoTruth {
                node,
                sender: sender.to_owned(),
                t_s: s_from_ns(t_ns),
            }
        })?;
        let dt_s = if t_ns >= truth.header.t_ns {
            s_from_ns(t_ns - truth.header.t_ns)
        } else {
            -s_from_ns(truth.header.t_ns - t_ns)
        };
        let position_m = Vec2::new(truth.position_m[0], truth.position_m[1]);
        let velocity_mps = Vec2::new(truth.velocity_mps[0], truth.velocity_mps[1]);
        Ok((position_m + velocity_mps * dt_s, velocity_mps))
    }
}

/// One input of the channel: a node's truth or a node's transmission (the node named by the key).
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// `truth/<node>`.
    Truth(String, Truth),
    /// `acoustic/tx/<node>`.
    Transmit(String, Transmit),
}

/// How long (mission time) a transmission may wait for the first truth of a node it involves: on the
/// wall clock the first ping can arrive before the first truths.
const HOLD_NS: u64 = 60_000_000_000;

/// The emulator as a node of the driver: member `acoustic-channel-emulator`, reading every node's truth
/// and transmissions, publishing receptions on `acoustic/rx/<receiver>`, and asking to be woken at the
/// next delivery.
#[derive(Clone, Debug)]
pub struct ChannelNode {
    channel: Channel,
    mission: String,
    /// Transmissions that came before a truth they need, retried when truths come.
    held: Vec<(String, Transmit)>,
}

impl ChannelNode {
    /// The emulator of `mission`; a mission the node table refuses is an error naming why.
    pub fn new(mission: &Mission) -> Result<Self, TableError> {
        Ok(Self {
            channel: Channel::new(mission)?,
            mission: mission.name.clone(),
            held: Vec::new(),
        })
    }

    /// The channel.
    pub fn channel(&self) -> &Channel {
        &self.channel
    }

    fn transmit(&mut self, now_ns: u64, node: String, tx: Transmit, out: &mut Outbox) {
        match self.channel.on_transmit(&node, &tx) {
            Ok(()) => {}
            Err(ChannelError::NoTruth { .. }) if now_ns <= tx.header.t_ns + HOLD_NS => {
                self.held.push((node, tx));
            }
            Err(e) => out.reject(keys::acoustic_tx(&self.mission, &node), e),
        }
    }
}

impl Node for ChannelNode {
    type Input = Input;

    fn name(&self) -> &str {
        members::CHANNEL
    }

    fn subscriptions(&self) -> Vec<String> {
        vec![
            keys::acoustic_tx_any(&self.mission),
            keys::truth(&self.mission, "*"),
        ]
    }

    fn outputs(&self) -> Vec<String> {
        self.channel
            .nodes()
            .iter()
            .map(|n| keys::acoustic_rx(&self.mission, n))
            .collect()
    }

    fn decode(&self, key: &str, payload: &[u8]) -> Result<Input, Refusal> {
        match keys::parse(&self.mission, key) {
            Some(keys::Key::Truth(node)) => {
                decode_checked(payload).map(|t| Input::Truth(node.to_owned(), t))
            }
            Some(keys::Key::AcousticTx(node)) => {
                decode_checked(payload).map(|t| Input::Transmit(node.to_owned(), t))
            }
            _ => Err(Refusal::Unexpected(format!(
                "`{key}` is neither a truth nor a transmission"
            ))),
        }
    }

    /// Every truth first (so that transmissions of the step see the step's positions), then the
    /// transmissions held for a truth, then the new ones, each group in delivery order; then every
    /// delivery due by `now_ns`.
    fn step(&mut self, now_ns: u64, inputs: Vec<Input>, out: &mut Outbox) -> Result<(), NodeError> {
        let mut transmissions = Vec::new();
        let mut new_truth = false;
        for input in inputs {
            match input {
                Input::Truth(node, truth) => {
                    self.channel.on_truth(&node, &truth);
                    new_truth = true;
                }
                Input::Transmit(node, tx) => transmissions.push((node, tx)),
            }
        }
        if new_truth {
            for (node, tx) in std::mem::take(&mut self.held) {
                self.transmit(now_ns, node, tx, out);
            }
        }
        for (node, tx) in transmissions {
            self.transmit(now_ns, node, tx, out);
        }
        for (node, reception) in self.channel.due(now_ns) {
            out.publish(keys::acoustic_rx(&self.mission, &node), &reception);
        }
        Ok(())
    }

    fn next_event_ns(&self) -> Option<u64> {
        self.channel.next_delivery_ns()
    }

    /// The vehicles' truths need not wake the channel: it only records the latest of each, and uses
    /// them when a transmission comes, in a step that takes every truth published before it first.
    /// So the lockstep clock spares the step after each of world-sim's publications of a truth. (A
    /// truth releases a transmission held for it, which then schedules a delivery; in lockstep none is
    /// ever held, because world-sim's first truths come in step 0, before any transmission.)
    fn passive(&self) -> Vec<String> {
        vec![keys::truth(&self.mission, "*")]
    }

    fn digest(&self) -> u64 {
        self.channel.digest()
    }

    /// Logs every link's traffic, so that a run's losses can be read from its log.
    fn finish(&mut self) {
        for s in self.channel.link_stats() {
            tracing::info!(
                from = %s.from,
                to = %s.to,
                sent = s.sent,
                delivered = s.delivered,
                lost_dropout = s.lost_dropout,
                lost_out_of_range = s.lost_out_of_range,
                in_flight = s.in_flight,
                "acoustic link"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mission() -> Mission {
        let text = "name = \"t\"\n[beacon]\nstart_m = [0.0, 0.0]\n\
                    [[auv]]\nid = \"auv1\"\nwaypoints_m = [[0.0, 0.0]]\n";
        let mut m = Mission::parse(text, "t").expect("test mission parses");
        m.channel.range_noise_m = 0.0;
        m.channel.dropout = navcore::channel::DropoutModel::Constant { probability: 0.0 };
        m
    }

    fn truth(position_m: [f64; 2]) -> Truth {
        Truth {
            header: Header { t_ns: 0, seq: 0 },
            position_m,
            velocity_mps: [0.0, 0.0],
        }
    }

    fn ping() -> Transmit {
        Transmit {
            header: Header { t_ns: 0, seq: 0 },
            from: BEACON_ADDRESS,
            frame: vec![1, 2, 3],
        }
    }

    #[test]
    fn truths_of_a_step_are_handled_before_its_transmissions() {
        let mut node = ChannelNode::new(&mission()).unwrap();
        // Key order puts `acoustic/tx/…` before `truth/…`: the ping comes first in the inbox.
        let inputs = vec![
            Input::Transmit("beacon".into(), ping()),
            Input::Truth("auv1".into(), truth([1500.0, 0.0])),
            Input::Truth("beacon".into(), truth([0.0, 0.0])),
        ];
        let mut out = Outbox::default();
        node.step(0, inputs, &mut out).unwrap();
        assert_eq!(out, Outbox::default());
        assert_eq!(node.next_event_ns(), Some(1_000_000_000));
    }

    /// The contract of its passive truths: a step with truths alone publishes nothing and asks for
    /// no new event, and a transmission is scheduled the same whether the truths before it came one
    /// step each or all in its own step.
    #[test]
    fn truths_are_taken_the_same_in_whatever_step_they_come() {
        let moving = |position_m: [f64; 2], t_s: u64| Truth {
            header: Header {
                t_ns: t_s * 1_000_000_000,
                seq: t_s,
            },
            position_m,
            velocity_mps: [1.0, 0.5],
        };
        let truths = [
            Input::Truth("auv1".into(), truth([1500.0, 0.0])),
            Input::Truth("beacon".into(), truth([0.0, 0.0])),
            Input::Truth("auv1".into(), moving([1510.0, 5.0], 10)),
            Input::Truth("beacon".into(), moving([10.0, 5.0], 10)),
        ];
        let ping_at_12 = Input::Transmit(
            "beacon".into(),
            Transmit {
                header: Header {
                    t_ns: 12_000_000_000,
                    seq: 0,
                },
                ..ping()
            },
        );
        let mut apart = ChannelNode::new(&mission()).unwrap();
        for (i, input) in truths.iter().enumerate() {
            let mut out = Outbox::default();
            apart
                .step(i as u64 * 1_000_000_000, vec![input.clone()], &mut out)
                .unwrap();
            assert_eq!(out, Outbox::default(), "truths alone publish nothing");
            assert_eq!(apart.next_event_ns(), None, "and ask for no event");
        }
        let mut out = Outbox::default();
        apart
            .step(12_000_000_000, vec![ping_at_12.clone()], &mut out)
            .unwrap();
        let mut together = ChannelNode::new(&mission()).unwrap();
        let mut inputs = vec![ping_at_12];
        inputs.extend(truths.iter().cloned());
        together.step(12_000_000_000, inputs, &mut out).unwrap();
        assert!(apart.next_event_ns().is_some());
        assert_eq!(together.next_event_ns(), apart.next_event_ns());
        assert_eq!(together.digest(), apart.digest());
        let (a, b) = (apart.channel.due(u64::MAX), together.channel.due(u64::MAX));
        assert_eq!(a, b);
        assert!(!a.is_empty());
    }

    #[test]
    fn a_payload_that_does_not_decode_is_refused_naming_the_message() {
        let node = ChannelNode::new(&mission()).unwrap();
        let err = node
            .decode(&keys::truth("t", "beacon"), &[wire::WIRE_VERSION, 0xff])
            .unwrap_err();
        assert!(err.to_string().contains("Truth"), "{err}");
        let nan = wire::encode(&truth([f64::NAN, 0.0]));
        assert!(matches!(
            node.decode(&keys::truth("t", "beacon"), &nan),
            Err(Refusal::Invalid { .. })
        ));
        assert!(matches!(
            node.decode("navstack/t/vehicle/auv1/dr", &nan),
            Err(Refusal::Unexpected(_))
        ));
    }

    #[test]
    fn a_transmission_without_truth_waits_for_it_then_is_refused_naming_the_node() {
        let mut node = ChannelNode::new(&mission()).unwrap();
        let mut out = Outbox::default();
        node.step(0, vec![Input::Transmit("beacon".into(), ping())], &mut out)
            .unwrap();
        assert_eq!(out, Outbox::default(), "held for a truth");
        node.step(
            0,
            vec![
                Input::Truth("auv1".into(), truth([1500.0, 0.0])),
                Input::Truth("beacon".into(), truth([0.0, 0.0])),
            ],
            &mut out,
        )
        .unwrap();
        assert_eq!(
            node.next_event_ns(),
            Some(1_000_000_000),
            "delivered once truths came"
        );

        let mut late = ChannelNode::new(&mission()).unwrap();
        late.step(
            HOLD_NS + 1,
            vec![Input::Transmit("beacon".into(), ping())],
            &mut out,
        )
        .unwrap();
        let r = &out.rejections[0];
        assert!(
            r.key.ends_with("acoustic/tx/beacon") && r.reason.contains("`beacon`"),
            "{r:?}"
        );
    }

    #[test]
    fn missions_whose_nodes_cannot_be_addressed_are_refused() {
        let mut m = mission();
        assert!(ChannelNode::new(&m).is_ok());
        m.auvs[0].id = BEACON_NODE.to_owned();
        assert!(matches!(
            ChannelNode::new(&m),
            Err(TableError::BeaconName(_))
        ));
        let auv = m.auvs[0].clone();
        m.auvs = (0..256)
            .map(|j| navcore::mission::AuvSpec {
                id: format!("auv{j}"),
                ..auv.clone()
            })
            .collect();
        assert!(matches!(
            ChannelNode::new(&m),
            Err(TableError::TooMany(256))
        ));
    }
}
