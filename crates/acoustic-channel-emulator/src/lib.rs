//! The acoustic-channel-emulator: in simulation, the water between the vehicles (DESIGN.md section 1).
//!
//! Every frame a node hands to its modem (`acoustic/tx/<node>`) reaches each of its receivers
//! (`acoustic/rx/<node>`) after its travel time plus the modem's latency, computed from the true positions
//! at transmit time and the receiver's motion during the flight; or it is lost, by the mission's loss model
//! or because the receiver is beyond the maximum acoustic range. The arrival time carries the range noise,
//! so that one-way travel-time ranging measures the true range plus a seeded error.
//!
//! The work is split in two so that the channel can be tested without a bus and cannot depend on how
//! messages arrive:
//! - [`Channel`], sans-IO: truths and transmissions in, receptions out, every random draw made at the
//!   link's frame number (never in arrival order).
//! - [`run`], the process: it takes lockstep steps, feeds the step's inbox to the [`Channel`] (truths
//!   first, then transmissions), publishes what is due by the step's time, and asks the clock to wake it
//!   at the next delivery.

use std::collections::BTreeMap;
use std::time::Duration;

use bus::clock::{Digest, Member, Step};
use bus::process::{members, ProcessError, Shutdown};
use navcore::channel::{arrival_time_s, range_error_m, DropoutModel, LinkState};
use navcore::mission::{ChannelParams, Mission};
use navcore::rng::RandomStream;
use navcore::Vec2;
use wire::channel::{Reception, Transmit};
use wire::vehicle::Truth;
use wire::{keys, ns_from_s, s_from_ns, Header};

/// The beacon's node name, as in its key expressions.
pub const BEACON_NODE: &str = "beacon";

/// The beacon's modem address; AUV number j (0-based, in mission order) has address j + 1.
pub const BEACON_ADDRESS: u8 = 0;

/// The name of the channel's random stream: every link draws from a child of it, so that the channel's
/// randomness is independent of every other process's.
pub const STREAM_NAME: &str = "acoustic-channel";

/// The largest range outlier (m): outliers are uniform in ±this. The mission file does not configure it;
/// 50 m is far outside any Gaussian error the missions use, so an innovation gate must catch it.
pub const OUTLIER_MAX_M: f64 = 50.0;

/// What the process needs besides the bus.
pub struct Config {
    /// The validated mission: its nodes, seed and channel parameters.
    pub mission: Mission,
    /// How long a simulation step may take (wall clock) before the run is declared stalled.
    pub step_timeout: Duration,
}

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
    /// Node names by modem address.
    nodes: Vec<String>,
    /// Modem addresses by node name.
    addresses: BTreeMap<String, u8>,
    /// The latest truth of each node, by address.
    truths: Vec<Option<Truth>>,
    links: BTreeMap<(u8, u8), Link>,
    /// Receptions handed out so far, by receiver address (the next reception's `header.seq`).
    receptions: Vec<u64>,
    queue: BTreeMap<QueueKey, InFlight>,
}

impl Channel {
    /// The channel of `mission`, with the loss model its `[channel]` table configures.
    pub fn new(mission: &Mission) -> Self {
        Self::with_dropout(mission, mission.channel.dropout)
    }

    /// The channel of `mission` with another loss model than the mission's (range-dependent, bursts),
    /// for the mission files of the future and for tests.
    ///
    /// Nodes: the beacon at address 0, then the AUVs in mission order. A modem address is one byte, so
    /// AUVs past the 255th get none and are not part of the channel ([`run`] refuses such a mission).
    pub fn with_dropout(mission: &Mission, dropout: DropoutModel) -> Self {
        let nodes: Vec<String> = std::iter::once(BEACON_NODE.to_owned())
            .chain(mission.auvs.iter().map(|a| a.id.clone()))
            .take(usize::from(u8::MAX) + 1)
            .collect();
        let addresses = nodes
            .iter()
            .zip(0u8..=u8::MAX)
            .map(|(name, address)| (name.clone(), address))
            .collect();
        let mut links = BTreeMap::new();
        for auv in 1..=u8::MAX {
            if usize::from(auv) >= nodes.len() {
                break;
            }
            for link in [(BEACON_ADDRESS, auv), (auv, BEACON_ADDRESS)] {
                links.insert(link, Link::new(mission.seed, link.0, link.1));
            }
        }
        Self {
            seed: mission.seed,
            params: mission.channel,
            dropout,
            truths: vec![None; nodes.len()],
            receptions: vec![0; nodes.len()],
            nodes,
            addresses,
            links,
            queue: BTreeMap::new(),
        }
    }

    /// The node names by modem address: the beacon, then the AUVs in mission order. Every one of them
    /// receives, so the process declares an `acoustic_rx` output for each.
    pub fn nodes(&self) -> &[String] {
        &self.nodes
    }

    /// Records `node`'s latest true position and velocity, from which positions at later (or earlier)
    /// transmit times are extrapolated. A node that is not part of the mission is ignored: nothing is
    /// sent to it or expected from it.
    pub fn on_truth(&mut self, node: &str, truth: &Truth) {
        if let Some(&address) = self.addresses.get(node) {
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
        let expected =
            self.nodes
                .get(usize::from(from))
                .ok_or_else(|| ChannelError::UnknownAddress {
                    node: from_node.to_owned(),
                    address: from,
                })?;
        if expected != from_node {
            return Err(ChannelError::SenderMismatch {
                node: from_node.to_owned(),
                address: from,
                expected: expected.clone(),
            });
        }
        let receivers: Vec<u8> = if from == BEACON_ADDRESS {
            (1..=u8::MAX)
                .take(self.nodes.len().saturating_sub(1))
                .collect()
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
        let c_mps = self.params.sound_speed_mps;
        let latency_ns = ns_from_s(self.params.latency_s);
        for (to, rx_m, rx_velocity_mps) in geometry {
            let link = self
                .links
                .entry((from, to))
                .or_insert_with(|| Link::new(self.seed, from, to));
            let frame = link.sent;
            link.sent += 1;
            let range_m = (rx_m - tx_m).norm();
            // The loss model draws for every frame, heard or not, so that a bursty link's chain makes
            // exactly one transition per frame.
            let dropped = self
                .dropout
                .is_lost(&link.stream, frame, range_m, &mut link.state);
            if range_m > self.params.max_range_m {
                link.lost_out_of_range += 1;
                continue;
            }
            if dropped {
                link.lost_dropout += 1;
                continue;
            }
            // Travel time from 0 rather than from the transmit time: the offset is exact in ns.
            let travel_s = arrival_time_s(0.0, tx_m, rx_m, rx_velocity_mps, c_mps);
            let error_m = range_error_m(
                &link.stream,
                frame,
                self.params.range_noise_m,
                self.params.outlier_probability,
                OUTLIER_MAX_M,
            );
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
                self.nodes[receiver].clone(),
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
                from: self.nodes[usize::from(from)].clone(),
                to: self.nodes[usize::from(to)].clone(),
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
            let node = self.nodes.get(index).cloned().unwrap_or_default();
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

/// Refuses a mission whose nodes the channel cannot address: more AUVs than one-byte modem addresses,
/// or an AUV named like the beacon (their keys would be the same).
fn check_nodes(mission: &Mission) -> Result<(), ProcessError> {
    if mission.auvs.len() > usize::from(u8::MAX) {
        return Err(ProcessError::BadInput(format!(
            "the acoustic channel addresses at most {} AUVs (one-byte modem addresses), the mission has {}",
            u8::MAX,
            mission.auvs.len()
        )));
    }
    if let Some(auv) = mission.auvs.iter().find(|a| a.id == BEACON_NODE) {
        return Err(ProcessError::BadInput(format!(
            "AUV id `{}` is the beacon's node name: rename the AUV",
            auv.id
        )));
    }
    Ok(())
}

/// Feeds one step's inbox to the channel: every truth first (so that transmissions of the step see the
/// step's positions), then every transmission, each group in inbox (key, then publication) order.
fn handle_inbox(
    channel: &mut Channel,
    mission: &str,
    inbox: &[bus::clock::Delivery],
) -> Result<(), ProcessError> {
    let is_truth = |key: &str| key == keys::truth(mission, keys::last_chunk(key));
    let is_transmit = |key: &str| key == keys::acoustic_tx(mission, keys::last_chunk(key));
    for delivery in inbox {
        let key = delivery.key.as_str();
        if is_truth(key) {
            let truth: Truth = decode(key, &delivery.payload)?;
            channel.on_truth(keys::last_chunk(key), &truth);
        } else if !is_transmit(key) {
            return Err(ProcessError::Failed(format!(
                "a message on `{key}`, which is neither a truth nor a transmission"
            )));
        }
    }
    for delivery in inbox.iter().filter(|d| is_transmit(&d.key)) {
        let key = delivery.key.as_str();
        let tx: Transmit = decode(key, &delivery.payload)?;
        channel
            .on_transmit(keys::last_chunk(key), &tx)
            .map_err(|e| ProcessError::Failed(format!("on `{key}`: {e}")))?;
    }
    Ok(())
}

fn decode<T: wire::Message>(key: &str, payload: &[u8]) -> Result<T, ProcessError> {
    wire::decode(payload).map_err(|source| ProcessError::Decode {
        key: key.to_owned(),
        source,
    })
}

/// Logs every link's traffic at the end of the run, so that a run's losses can be read from its log.
fn log_link_stats(channel: &Channel) {
    for s in channel.link_stats() {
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

/// Runs the emulator as the lockstep member [`members::CHANNEL`] until the clock stops the run (Ok) or
/// shutdown is requested (Ok). Each step: truths, then transmissions of the inbox into the [`Channel`];
/// every delivery due by the step's time published on `acoustic_rx/<receiver>`; then Ready with the next
/// delivery as the next own event.
pub async fn run(
    config: Config,
    session: bus::Session,
    mut shutdown: Shutdown,
) -> Result<(), ProcessError> {
    let Config {
        mission,
        step_timeout,
    } = config;
    check_nodes(&mission)?;
    let name = mission.name.as_str();
    let mut channel = Channel::new(&mission);
    let mut member = Member::new(session, name, members::CHANNEL, step_timeout).await?;
    member.subscribe(&keys::acoustic_tx_any(name)).await?;
    member.subscribe(&keys::truth(name, "*")).await?;
    for node in channel.nodes() {
        member
            .declare_output(&keys::acoustic_rx(name, node))
            .await?;
    }
    tokio::select! {
        joined = member.join(step_timeout) => joined?,
        () = shutdown.requested() => return Ok(()),
    }
    loop {
        let step = tokio::select! {
            step = member.next_step() => step?,
            () = shutdown.requested() => return Ok(()),
        };
        match step {
            Step::Stop(stop) => {
                tracing::info!(completed = stop.completed, reason = %stop.reason, "run stopped");
                log_link_stats(&channel);
                return Ok(());
            }
            Step::Run { grant, inbox } => {
                handle_inbox(&mut channel, name, &inbox)?;
                for (node, reception) in channel.due(grant.t_ns) {
                    member
                        .publish(&keys::acoustic_rx(name, &node), wire::encode(&reception))
                        .await?;
                }
                member
                    .done(channel.next_delivery_ns(), channel.digest())
                    .await?;
            }
        }
    }
}

/// acoustic-channel-emulator's command line (also `navstack acoustic-channel-emulator`).
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub process: bus::process::ProcessArgs,
}

/// The process: run until the clock stops, report.
pub fn main(args: Args) -> std::process::ExitCode {
    bus::process::main(
        "acoustic-channel-emulator",
        args.process,
        |ctx| async move {
            let config = Config {
                mission: ctx.mission,
                step_timeout: ctx.step_timeout,
            };
            run(config, ctx.session, ctx.shutdown).await
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::clock::Delivery;

    fn mission() -> Mission {
        let text = "name = \"t\"\n[beacon]\nstart_m = [0.0, 0.0]\n\
                    [[auv]]\nid = \"auv1\"\nwaypoints_m = [[0.0, 0.0]]\n";
        let mut m = Mission::parse(text, "t").expect("test mission parses");
        m.channel.range_noise_m = 0.0;
        m.channel.dropout = navcore::channel::DropoutModel::Constant { probability: 0.0 };
        m
    }

    fn truth(position_m: [f64; 2]) -> Vec<u8> {
        wire::encode(&Truth {
            header: Header { t_ns: 0, seq: 0 },
            position_m,
            velocity_mps: [0.0, 0.0],
        })
    }

    fn ping() -> Vec<u8> {
        wire::encode(&Transmit {
            header: Header { t_ns: 0, seq: 0 },
            from: BEACON_ADDRESS,
            frame: vec![1, 2, 3],
        })
    }

    fn delivery(key: String, payload: Vec<u8>) -> Delivery {
        Delivery { key, payload }
    }

    #[test]
    fn truths_of_a_step_are_handled_before_its_transmissions() {
        let m = mission();
        let mut ch = Channel::new(&m);
        // Key order puts `acoustic/tx/…` before `truth/…`: the ping comes first in the inbox.
        let inbox = vec![
            delivery(keys::acoustic_tx("t", "beacon"), ping()),
            delivery(keys::truth("t", "auv1"), truth([1500.0, 0.0])),
            delivery(keys::truth("t", "beacon"), truth([0.0, 0.0])),
        ];
        handle_inbox(&mut ch, "t", &inbox).expect("inbox handled");
        assert_eq!(ch.next_delivery_ns(), Some(1_000_000_000));
    }

    #[test]
    fn a_payload_that_does_not_decode_is_a_decode_error_naming_the_key() {
        let m = mission();
        let mut ch = Channel::new(&m);
        let key = keys::truth("t", "beacon");
        let inbox = vec![delivery(key.clone(), vec![wire::WIRE_VERSION, 0xff])];
        match handle_inbox(&mut ch, "t", &inbox) {
            Err(ProcessError::Decode { key: k, .. }) => assert_eq!(k, key),
            other => panic!("expected a decode error, got {other:?}"),
        }
    }

    #[test]
    fn a_transmission_without_truth_fails_the_step_naming_key_and_node() {
        let m = mission();
        let mut ch = Channel::new(&m);
        let inbox = vec![delivery(keys::acoustic_tx("t", "beacon"), ping())];
        let err = handle_inbox(&mut ch, "t", &inbox).unwrap_err().to_string();
        assert!(
            err.contains("acoustic/tx/beacon") && err.contains("`beacon`"),
            "{err}"
        );
    }

    #[test]
    fn missions_whose_nodes_cannot_be_addressed_are_refused() {
        let mut m = mission();
        assert!(check_nodes(&m).is_ok());
        m.auvs[0].id = BEACON_NODE.to_owned();
        assert!(matches!(check_nodes(&m), Err(ProcessError::BadInput(_))));
        let auv = m.auvs[0].clone();
        m.auvs = (0..256)
            .map(|j| navcore::mission::AuvSpec {
                id: format!("auv{j}"),
                ..auv.clone()
            })
            .collect();
        assert!(matches!(check_nodes(&m), Err(ProcessError::BadInput(_))));
    }
}
