//! The water between the simulated modems, sans IO: emissions and truths in, what each modem hears out.
//!
//! Each [`Emission`] reaches **every other modem** of the mission (receivers decide what concerns
//! them), computed with navcore's channel maths exactly as the acoustic-channel-emulator does: the
//! travel time from the true positions at the start of the transmission with the receiver's motion
//! during the flight ([`arrival_time_s`]), the range noise and outliers ([`range_error_m`]), the
//! mission's loss model ([`DropoutModel`](navcore::channel::DropoutModel)) and its maximum range, every random draw made from a
//! per-link stream at the link's frame number (never in arrival order).
//!
//! # Times
//!
//! At receiver r, a signal occupies its **reception interval** `[arrival_ns, arrival_ns +
//! duration_ns)`, where `arrival_ns` (the time of arrival, TOA) is the start plus the travel time plus
//! the range error over c. The mission's `latency_s` is the modem's processing delay before it tells
//! its host: it is **not** part of the TOA, but of the report time `end_ns = arrival_ns + duration_ns +
//! latency`, when [`Water::due`] hands the [`Outcome`] out. (The emulator adds its latency to the
//! delivery, not to the arrival, in the same way.)
//!
//! # Interference
//!
//! Intervals are half-open: two intervals **touching** end to start do **not** overlap.
//! - **Collision**: two signals whose reception intervals overlap at a receiver are both
//!   [`Outcome::Garbled`] with [`Loss::Collision`], whoever they are addressed to: a real modem
//!   detects a packet and fails its CRC, and tells its host so.
//! - **Half-duplex**: a signal whose reception interval overlaps any of the receiver's own
//!   transmissions `[start_ns, start_ns + duration_ns)` is lost with [`Loss::HalfDuplex`]; the modem
//!   was deaf, so **no [`Outcome`] is produced**, the loss is only counted ([`LinkStats`]). Half-duplex
//!   wins over collision.
//! - Signals lost to the loss model or out of range are not in the water at that receiver: they neither
//!   are heard nor interfere. A signal lost to half-duplex is in the water, and garbles what overlaps
//!   it.
//!
//! # Time and its preconditions
//!
//! The water keeps a current time, [`Water::now_ns`], moved forward (never back) by [`Water::advance`]
//! and [`Water::due`]. **Nobody emits in the past**: an emission starting before the current time is an
//! error. Since every future signal then starts (and arrives) at or after the current time, a signal at
//! a receiver is **final** once the current time reaches the end of its reception interval; its report
//! time is never earlier, so whatever [`Water::due`] hands out is final. Emissions may otherwise come in
//! any order of start time (a modem's transmission decided later may start earlier than signals already
//! scheduled), and outcomes do not depend on how calls are interleaved within one instant, except
//! that the emissions of one sender are numbered on each link in the order they are emitted.
//!
//! Nothing here reads a clock, draws from a global generator or iterates a hash map.

use std::collections::BTreeMap;
use std::ops::RangeInclusive;

use navcore::channel::{arrival_time_s, range_error_m, LinkState};
use navcore::mission::{ChannelParams, Mission};
use navcore::rng::RandomStream;
use navcore::Vec2;
use wire::node::Digest;
use wire::table::{NodeTable, TableError};
use wire::vehicle::Truth;
use wire::{ns_from_s, s_from_ns};

use crate::{modem_address, Emission, EmissionKind, Loss, Outcome};

/// The name of the water's random stream, distinct from the emulator's (`acoustic-channel`) so that a
/// rehearsal's randomness is independent of a simulated run's: every link draws from a child of it.
pub const STREAM_NAME: &str = "modem-sim-water";

/// The largest range outlier (m): outliers are uniform in ±this. The acoustic-channel-emulator's value
/// (its `OUTLIER_MAX_M`), repeated here since the mission file does not configure it.
pub const OUTLIER_MAX_M: f64 = 50.0;

/// Why the water cannot be built or cannot take an emission. Nothing changes on an error.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WaterError {
    /// The node table refuses the mission's AUVs.
    #[error(transparent)]
    Table(#[from] TableError),
    /// More nodes than modem addresses (1 to 254).
    #[error("the mission has {0} nodes, but modems address at most 254 (1 to 254)")]
    TooManyModems(usize),
    /// The sender is no modem of the mission.
    #[error("emission from modem {modem}: no such modem in the mission")]
    UnknownModem {
        /// The sender's address.
        modem: u8,
    },
    /// A modem involved in an emission (the sender or a receiver) has no truth yet.
    #[error("emission from modem {from} at t = {t_s} s: no truth of modem {modem} yet, so its position is unknown")]
    NoTruth {
        /// The modem without a truth.
        modem: u8,
        /// The sender.
        from: u8,
        /// The start of the emission (s).
        t_s: f64,
    },
    /// A modem's latest truth, extrapolated to the emission's start, is not a finite position.
    #[error("emission from modem {from} at t = {t_s} s: modem {modem}'s truth gives no finite position then")]
    BadTruth {
        /// The modem whose truth is at fault.
        modem: u8,
        /// The sender.
        from: u8,
        /// The start of the emission (s).
        t_s: f64,
    },
    /// The emission starts before the water's current time.
    #[error("emission from modem {from} starts at {start_ns} ns, before the water's time {now_ns} ns: nothing can be emitted in the past")]
    InThePast {
        /// The sender.
        from: u8,
        /// The emission's start (ns).
        start_ns: u64,
        /// The water's current time (ns).
        now_ns: u64,
    },
}

/// The traffic of one link (sender → receiver, modem addresses) so far.
///
/// `sent` = `heard` + `lost_dropout` + `lost_out_of_range` + `lost_collision` + `lost_half_duplex` +
/// `in_flight`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LinkStats {
    /// The sending modem.
    pub from: u8,
    /// The receiving modem.
    pub to: u8,
    /// Signals emitted on the link.
    pub sent: u64,
    /// Signals received whole ([`Outcome::Heard`]).
    pub heard: u64,
    /// Signals lost by the loss model (no outcome).
    pub lost_dropout: u64,
    /// Signals lost beyond the maximum range (no outcome).
    pub lost_out_of_range: u64,
    /// Signals garbled by another signal ([`Outcome::Garbled`]).
    pub lost_collision: u64,
    /// Signals lost because the receiver was transmitting (no outcome).
    pub lost_half_duplex: u64,
    /// Signals scheduled, not yet handed out (nor resolved).
    pub in_flight: u64,
}

impl LinkStats {
    fn new(from: u8, to: u8) -> Self {
        Self {
            from,
            to,
            sent: 0,
            heard: 0,
            lost_dropout: 0,
            lost_out_of_range: 0,
            lost_collision: 0,
            lost_half_duplex: 0,
            in_flight: 0,
        }
    }

    /// The signals lost for `why`.
    pub fn lost(&self, why: Loss) -> u64 {
        match why {
            Loss::Dropout => self.lost_dropout,
            Loss::OutOfRange => self.lost_out_of_range,
            Loss::Collision => self.lost_collision,
            Loss::HalfDuplex => self.lost_half_duplex,
        }
    }

    /// Whether the counters add up: `sent` is heard + every loss + in flight.
    pub fn adds_up(&self) -> bool {
        let accounted = [
            self.heard,
            self.lost_dropout,
            self.lost_out_of_range,
            self.lost_collision,
            self.lost_half_duplex,
            self.in_flight,
        ]
        .iter()
        .try_fold(0u64, |sum, &n| sum.checked_add(n));
        accounted == Some(self.sent)
    }

    fn lose(&mut self, why: Loss) {
        match why {
            Loss::Dropout => self.lost_dropout += 1,
            Loss::OutOfRange => self.lost_out_of_range += 1,
            Loss::Collision => self.lost_collision += 1,
            Loss::HalfDuplex => self.lost_half_duplex += 1,
        }
    }
}

/// One link's random stream, loss-model state and counters.
#[derive(Clone, Debug)]
struct Link {
    stream: RandomStream,
    state: LinkState,
    stats: LinkStats,
}

impl Link {
    fn new(seed: u64, from: u8, to: u8) -> Self {
        Self {
            stream: RandomStream::new(seed, STREAM_NAME)
                .child(u64::from(from) * 256 + u64::from(to)),
            state: LinkState::default(),
            stats: LinkStats::new(from, to),
        }
    }
}

/// A signal at a receiver, by (arrival ns, sender, the link's frame number): unique, since a link's
/// frame numbers are.
type SignalKey = (u64, u8, u64);

/// A signal's reception interval at a receiver, and whether it is still to be resolved.
#[derive(Clone, Copy, Debug)]
struct Span {
    end_ns: u64,
    pending: bool,
}

/// A modem's own transmission, by (start ns, the modem's emission number).
type TransmissionKey = (u64, u64);

/// What the water knows of one modem: where it is, what it sends, what reaches it.
#[derive(Clone, Debug, Default)]
struct ModemState {
    truth: Option<Truth>,
    /// Emissions made so far (numbers its transmissions).
    emitted: u64,
    /// Its transmissions that may still overlap a signal: key → end (ns).
    transmissions: BTreeMap<TransmissionKey, u64>,
    /// The signals reaching it that may still be resolved or overlap one that will.
    signals: BTreeMap<SignalKey, Span>,
}

impl ModemState {
    /// Whether the modem transmits at any time in `[from_ns, to_ns)`.
    fn transmits_during(&self, from_ns: u64, to_ns: u64) -> bool {
        self.transmissions
            .range(..(to_ns, 0))
            .any(|(&(start_ns, _), &end_ns)| overlap(start_ns, end_ns, from_ns, to_ns))
    }

    /// Whether another signal than `key` reaches the modem at any time in `[key.0, to_ns)`.
    fn other_signal_during(&self, key: SignalKey, to_ns: u64) -> bool {
        self.signals
            .range(..(to_ns, 0, 0))
            .any(|(&k, span)| k != key && overlap(k.0, span.end_ns, key.0, to_ns))
    }

    /// Forgets the intervals that can overlap nothing still to be resolved: those ending by `now_ns`
    /// and by the arrival of its earliest unresolved signal (every later signal arrives, and every
    /// later transmission starts, at or after `now_ns`).
    fn prune(&mut self, now_ns: u64) {
        let horizon_ns = self
            .signals
            .iter()
            .find(|(_, span)| span.pending)
            .map_or(now_ns, |(k, _)| k.0.min(now_ns));
        self.signals
            .retain(|_, span| span.pending || span.end_ns > horizon_ns);
        self.transmissions
            .retain(|_, &mut end_ns| end_ns > horizon_ns);
    }
}

/// Whether the half-open intervals `[a0, a1)` and `[b0, b1)` overlap (touching ones do not).
fn overlap(a0: u64, a1: u64, b0: u64, b1: u64) -> bool {
    a0 < b1 && b0 < a1
}

/// Where signals wait to be handed out, ordered as they come out: (report time ns, sender, receiver,
/// the link's frame number).
type DueKey = (u64, u8, u8, u64);

/// A signal on its way to one receiver.
#[derive(Clone, Debug)]
struct Pending {
    emission: Emission,
    arrival_ns: u64,
    /// The end of its reception interval (the report time less the latency).
    rx_end_ns: u64,
}

/// Where a receiver is when a signal starts, and how it moves.
#[derive(Clone, Copy, Debug)]
struct Geometry {
    to: u8,
    rx_m: Vec2,
    rx_velocity_mps: Vec2,
}

/// The acoustic medium between the mission's modems (modem n + 1 is node n: 1 the beacon, j + 2 the
/// j-th AUV), sans IO: a pure function of the mission, the truths and the emissions fed to it.
#[derive(Clone, Debug)]
pub struct Water {
    seed: u64,
    params: ChannelParams,
    table: NodeTable,
    /// The highest modem address (the last AUV's).
    last_modem: u8,
    /// By node index (modem address − 1).
    modems: Vec<ModemState>,
    links: BTreeMap<(u8, u8), Link>,
    pending: BTreeMap<DueKey, Pending>,
    now_ns: u64,
}

impl Water {
    /// The water of `mission`: its node table's modems, its `[channel]` table (sound speed, latency,
    /// range noise and outliers, loss model, maximum range) and its seed, at time 0.
    ///
    /// A mission the node table refuses, or with more than 254 nodes, is an error.
    pub fn new(mission: &Mission) -> Result<Self, WaterError> {
        let table = NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))?;
        let count = table.nodes().len();
        // The last node's address; `modem_address` refuses the broadcast address and beyond.
        let last_modem = count
            .checked_sub(1)
            .and_then(|node| u8::try_from(node).ok())
            .and_then(modem_address)
            .ok_or(WaterError::TooManyModems(count))?;
        Ok(Self {
            seed: mission.seed,
            last_modem,
            params: mission.channel,
            modems: vec![ModemState::default(); count],
            table,
            links: BTreeMap::new(),
            pending: BTreeMap::new(),
            now_ns: 0,
        })
    }

    /// The mission's modem addresses: 1 (the beacon) to the last AUV's.
    pub fn modems(&self) -> RangeInclusive<u8> {
        1..=self.last_modem
    }

    /// The node name of a modem (`beacon`, or an AUV's id), if it is one of the mission's.
    pub fn node(&self, modem: u8) -> Option<&str> {
        self.table.node(modem.checked_sub(1)?)
    }

    /// The water's current time (ns): no emission may start before it.
    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    /// Records `modem`'s latest true position and velocity, from which its positions at the starts of
    /// later (or earlier) emissions are extrapolated. A modem that is not the mission's is ignored.
    pub fn on_truth(&mut self, modem: u8, truth: &Truth) {
        if let Some(index) = self.index(modem) {
            self.modems[index].truth = Some(*truth);
        }
    }

    /// Puts `emission` in the water: schedules it at every other modem, or counts it lost there by the
    /// loss model (drawn for every signal, heard or not) or beyond the maximum range.
    ///
    /// Errors, which change nothing: an unknown sender, a start before [`Water::now_ns`], or a sender
    /// or receiver without a (finite) truth.
    pub fn emit(&mut self, emission: Emission) -> Result<(), WaterError> {
        let from = emission.from;
        let sender = self
            .index(from)
            .ok_or(WaterError::UnknownModem { modem: from })?;
        if emission.start_ns < self.now_ns {
            return Err(WaterError::InThePast {
                from,
                start_ns: emission.start_ns,
                now_ns: self.now_ns,
            });
        }
        // Every position first, so that an error leaves the water untouched.
        let (tx_m, _) = self.position_at(from, &emission)?;
        let geometry = self
            .modems()
            .filter(|&to| to != from)
            .map(|to| {
                self.position_at(to, &emission)
                    .map(|(rx_m, rx_velocity_mps)| Geometry {
                        to,
                        rx_m,
                        rx_velocity_mps,
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        self.record_transmission(sender, &emission);
        for g in geometry {
            self.propagate(&emission, tx_m, g);
        }
        Ok(())
    }

    /// Moves the water's time to `now_ns`; an earlier time than the current one is ignored (time never
    /// goes back). Nothing is handed out: what falls due waits for the next [`Water::due`].
    pub fn advance(&mut self, now_ns: u64) {
        self.now_ns = self.now_ns.max(now_ns);
    }

    /// [`Water::advance`]s to `now_ns`, then hands out every outcome whose report time is at or before
    /// the water's time, as (receiver modem, outcome), in (report time, sender, receiver, the link's
    /// frame number) order. Signals lost to half-duplex are resolved and counted then, but produce no
    /// outcome.
    pub fn due(&mut self, now_ns: u64) -> Vec<(u8, Outcome)> {
        self.advance(now_ns);
        let mut out = Vec::new();
        while let Some(entry) = self.pending.first_entry() {
            if entry.key().0 > self.now_ns {
                break;
            }
            let (key, pending) = entry.remove_entry();
            if let Some(outcome) = self.resolve(key, pending) {
                out.push((key.2, outcome));
            }
        }
        let now_ns = self.now_ns;
        for modem in &mut self.modems {
            modem.prune(now_ns);
        }
        out
    }

    /// When the next signal falls due (its report time, ns), if any: the water's next event for the
    /// clock. It may turn out a half-duplex loss, for which [`Water::due`] hands nothing out.
    pub fn next_due_ns(&self) -> Option<u64> {
        self.pending.first_key_value().map(|(key, _)| key.0)
    }

    /// Per link that has carried a signal (ordered by sender, then receiver), the traffic so far.
    pub fn link_stats(&self) -> Vec<LinkStats> {
        self.links.values().map(|l| l.stats.clone()).collect()
    }

    /// A hash of the whole state (time, truths, transmissions, signals, link counters and loss-model
    /// states, what is in flight), for reproducibility checks: equal inputs give equal digests on every
    /// run and machine.
    pub fn digest(&self) -> u64 {
        let mut hash = Digest::new();
        hash.u64(self.now_ns);
        for modem in &self.modems {
            digest_modem(&mut hash, modem);
        }
        for link in self.links.values() {
            digest_link(&mut hash, link);
        }
        for (&(end_ns, from, to, frame), p) in &self.pending {
            for n in [end_ns, u64::from(from), u64::from(to), frame] {
                hash.u64(n);
            }
            hash.u64(p.arrival_ns).u64(p.rx_end_ns);
            digest_emission(&mut hash, &p.emission);
        }
        hash.value()
    }

    /// The node index of a modem of the mission.
    fn index(&self, modem: u8) -> Option<usize> {
        usize::from(modem)
            .checked_sub(1)
            .filter(|&i| i < self.modems.len())
    }

    /// Where `modem` is at the start of `emission` and how fast it moves: its latest truth extrapolated
    /// with its velocity.
    fn position_at(&self, modem: u8, emission: &Emission) -> Result<(Vec2, Vec2), WaterError> {
        let t_s = s_from_ns(emission.start_ns);
        let from = emission.from;
        let truth = self
            .index(modem)
            .and_then(|i| self.modems[i].truth)
            .ok_or(WaterError::NoTruth { modem, from, t_s })?;
        let dt_s = if emission.start_ns >= truth.header.t_ns {
            s_from_ns(emission.start_ns - truth.header.t_ns)
        } else {
            -s_from_ns(truth.header.t_ns - emission.start_ns)
        };
        let velocity_mps = Vec2::new(truth.velocity_mps[0], truth.velocity_mps[1]);
        let position_m = Vec2::new(truth.position_m[0], truth.position_m[1]) + velocity_mps * dt_s;
        let finite = [position_m.x, position_m.y, velocity_mps.x, velocity_mps.y]
            .iter()
            .all(|v| v.is_finite());
        if finite {
            Ok((position_m, velocity_mps))
        } else {
            Err(WaterError::BadTruth { modem, from, t_s })
        }
    }

    /// Notes the sender's own transmission, which deafens it while it lasts.
    fn record_transmission(&mut self, sender: usize, emission: &Emission) {
        let modem = &mut self.modems[sender];
        let end_ns = emission.start_ns.saturating_add(emission.duration_ns);
        modem
            .transmissions
            .insert((emission.start_ns, modem.emitted), end_ns);
        modem.emitted += 1;
    }

    /// The signal `emission` on its link to one receiver: lost by the loss model or beyond range, or
    /// scheduled with its noisy arrival.
    fn propagate(&mut self, emission: &Emission, tx_m: Vec2, g: Geometry) {
        let (from, to) = (emission.from, g.to);
        let params = self.params;
        let link = self
            .links
            .entry((from, to))
            .or_insert_with(|| Link::new(self.seed, from, to));
        let frame = link.stats.sent;
        link.stats.sent += 1;
        let range_m = (g.rx_m - tx_m).norm();
        // The loss model draws for every signal, heard or not, so that a bursty link's chain makes
        // exactly one transition per signal.
        let dropped = params
            .dropout
            .is_lost(&link.stream, frame, range_m, &mut link.state);
        // A NaN range (impossible with finite positions) counts as out of range.
        if range_m.is_nan() || range_m > params.max_range_m {
            link.stats.lose(Loss::OutOfRange);
            return;
        }
        if dropped {
            link.stats.lose(Loss::Dropout);
            return;
        }
        let c_mps = params.sound_speed_mps;
        // Travel time from 0 rather than from the start: the offset is exact in ns.
        let travel_s = arrival_time_s(0.0, tx_m, g.rx_m, g.rx_velocity_mps, c_mps);
        let error_m = range_error_m(
            &link.stream,
            frame,
            params.range_noise_m,
            params.outlier_probability,
            OUTLIER_MAX_M,
        );
        // A negative error larger than the range would put the arrival before the start: ns_from_s
        // clamps the flight to 0.
        let arrival_ns = emission
            .start_ns
            .saturating_add(ns_from_s(travel_s + error_m / c_mps));
        let rx_end_ns = arrival_ns.saturating_add(emission.duration_ns);
        let end_ns = rx_end_ns.saturating_add(ns_from_s(params.latency_s));
        link.stats.in_flight += 1;
        if let Some(index) = self.index(to) {
            self.modems[index].signals.insert(
                (arrival_ns, from, frame),
                Span {
                    end_ns: rx_end_ns,
                    pending: true,
                },
            );
        }
        self.pending.insert(
            (end_ns, from, to, frame),
            Pending {
                emission: emission.clone(),
                arrival_ns,
                rx_end_ns,
            },
        );
    }

    /// The final fate of a signal falling due (its reception interval is over, so nothing emitted from
    /// now on can overlap it): counted on its link, and the outcome its receiver is told, if any.
    fn resolve(&mut self, key: DueKey, pending: Pending) -> Option<Outcome> {
        let (end_ns, from, to, frame) = key;
        let signal: SignalKey = (pending.arrival_ns, from, frame);
        let loss = self.index(to).and_then(|index| {
            let modem = &mut self.modems[index];
            if let Some(span) = modem.signals.get_mut(&signal) {
                span.pending = false;
            }
            if modem.transmits_during(pending.arrival_ns, pending.rx_end_ns) {
                Some(Loss::HalfDuplex)
            } else if modem.other_signal_during(signal, pending.rx_end_ns) {
                Some(Loss::Collision)
            } else {
                None
            }
        });
        if let Some(link) = self.links.get_mut(&(from, to)) {
            link.stats.in_flight = link.stats.in_flight.saturating_sub(1);
            match loss {
                None => link.stats.heard += 1,
                Some(why) => link.stats.lose(why),
            }
        }
        let Pending {
            emission,
            arrival_ns,
            ..
        } = pending;
        match loss {
            None => Some(Outcome::Heard {
                emission,
                arrival_ns,
                end_ns,
            }),
            Some(Loss::HalfDuplex) => None,
            Some(why) => Some(Outcome::Garbled {
                emission,
                arrival_ns,
                end_ns,
                why,
            }),
        }
    }
}

fn digest_modem(hash: &mut Digest, modem: &ModemState) {
    match &modem.truth {
        None => {
            hash.u64(0);
        }
        Some(t) => {
            hash.u64(1).u64(t.header.t_ns).u64(t.header.seq);
            for &x in t.position_m.iter().chain(&t.velocity_mps) {
                hash.f64(x);
            }
        }
    }
    hash.u64(modem.emitted);
    hash.u64(modem.transmissions.len() as u64);
    for (&(start_ns, number), &end_ns) in &modem.transmissions {
        hash.u64(start_ns).u64(number).u64(end_ns);
    }
    hash.u64(modem.signals.len() as u64);
    for (&(arrival_ns, from, frame), span) in &modem.signals {
        hash.u64(arrival_ns).u64(u64::from(from)).u64(frame);
        hash.u64(span.end_ns).u64(u64::from(span.pending));
    }
}

fn digest_link(hash: &mut Digest, link: &Link) {
    let s = &link.stats;
    hash.u64(u64::from(s.from) * 256 + u64::from(s.to));
    for n in [
        s.sent,
        s.heard,
        s.lost_dropout,
        s.lost_out_of_range,
        s.lost_collision,
        s.lost_half_duplex,
        s.in_flight,
        u64::from(link.state.in_burst),
    ] {
        hash.u64(n);
    }
}

fn digest_emission(hash: &mut Digest, e: &Emission) {
    hash.u64(u64::from(e.from)).u64(u64::from(e.dest));
    hash.u64(e.start_ns).u64(e.duration_ns);
    let (kind, detail) = match e.kind {
        EmissionKind::Data { ack } => (0, u64::from(ack)),
        EmissionKind::Ack { frame } => (1, u64::from(frame)),
        EmissionKind::Ping => (2, 0),
        EmissionKind::PingReply => (3, 0),
    };
    hash.u64(kind).u64(detail).u64(u64::from(e.rate));
    hash.u64(e.payload.len() as u64).bytes(&e.payload);
    hash.u64(e.frames.len() as u64);
    for &f in &e.frames {
        hash.u64(f as u64);
    }
}
