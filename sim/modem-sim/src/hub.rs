//! The simulated modems of a mission and the water between them, together, sans IO: what the
//! modem-sim process runs (DESIGN 5.6).
//!
//! A [`Hub`] owns one [`Water`] and one [`SimModem`] per node of the mission (modem address = node
//! index + 1: the beacon is modem 1, the j-th AUV modem j + 2), all of one [`ModemKind`]. The process
//! around it feeds it what happens to each modem's host link ([`Hub::host_connected`],
//! [`Hub::host_disconnected`], [`Hub::host_bytes`]), the vehicles' truths ([`Hub::on_truth`]) and the
//! passing of time ([`Hub::tick`] at or after [`Hub::next_deadline_ns`]), and writes
//! [`Hub::poll_host`] to each modem's host. Every call settles the hub at its time: each modem's
//! emissions go into the water, what the water hands out goes to the receiving modems, and the modems
//! are ticked, until nothing moves. Timers that fell due before a call's time are run at their own
//! times, in order, so a late wake-up changes when the host hears of something, never what the water
//! computes.
//!
//! # What a host connection means
//!
//! A real modem does not reboot when its host's TCP connection comes and goes, and the two kinds are
//! reached differently, so a (re)connection means ([`ConnectEffect`]):
//! - **The first connection** to a modem after the hub is made is its **power-up** on the
//!   Micro-Modem ([`ConnectEffect::PowerUp`]): a [`SimMicroModem`] is powered off until then, and boots
//!   (`$CAREV,…,INIT` after its boot time). The S2C is already running, powered up with the hub (its
//!   System Clock reads 0 then): its first connection is a new session
//!   ([`ConnectEffect::NewSession`]).
//! - **A later connection** to a Micro-Modem changes nothing in the modem
//!   ([`ConnectEffect::SameLine`]): the modem's serial line sits behind the TCP port (a serial-to-TCP
//!   bridge, as in the field) and never sees TCP; its settings, its clock, a cycle in progress and what
//!   it is sending stay as they were. A half-read line the old host left in the modem's buffer is
//!   harmless: the modem reads a line from its last `$`, so the new host's first sentence is read whole.
//!   The S2C speaks TCP itself: a later connection is a new session
//!   ([`ConnectEffect::NewSession`]), which forgets half-read input and keeps everything else.
//! - A connection while one is open **replaces** it (the old host's link is gone; a gateway that
//!   reconnects after a dropped link is served at once).
//! - While no host is connected a modem goes on hearing and transmitting, and what it writes for its
//!   host is lost, as on a serial line with nobody listening (counted in
//!   [`ModemStats::to_host_dropped_bytes`]). Bytes queued for a host that disconnects or is replaced
//!   are lost with it.
//!
//! # Bad input
//!
//! Nothing a host sends or the bus delivers makes the hub panic. A modem's emission the water refuses
//! (no truth yet for the sender or a receiver, a truth that gives no finite position) is logged and
//! counted ([`ModemStats::emission_errors`]): the modem believes it transmitted, nobody hears it.
//! Truths for nodes that are not the mission's, or older than the one the hub has, are counted
//! ([`TruthStats`]) and otherwise ignored.

use std::collections::VecDeque;
use std::fmt;

use navcore::mission::Mission;
use wire::vehicle::Truth;

use crate::evologics::{EvoConfig, SimEvoModem};
use crate::micromodem::{Generation, MicroModemConfig, SimMicroModem};
use crate::water::{LinkStats, Water, WaterError};
use crate::SimModem;

/// The most writes kept for one host between two [`Hub::poll_host`] calls; later ones are dropped
/// (counted as [`ModemStats::to_host_dropped_bytes`]).
pub const MAX_HOST_QUEUE: usize = 4096;

/// How many rounds one instant may take (emissions → water → outcomes → modems) before the hub gives
/// up on settling it: a guard against a modem that keeps rescheduling itself at the same time.
const MAX_ROUNDS: usize = 100_000;

/// The S2C's valid highest addresses (`AT!AM`).
const EVO_HIGHEST: [u8; 7] = [2, 6, 14, 30, 62, 126, 254];

/// Which modems the hub simulates: the mission file's `[modem] kind`.
pub use navcore::mission::ModemKind;

/// Why a hub cannot be built.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum HubError {
    /// The water refuses the mission.
    #[error(transparent)]
    Water(#[from] WaterError),
    /// [`Hub::with_modems`] was given modems whose addresses are not the mission's, in order.
    #[error("modems with addresses {found:?} given, but the mission's modems are {expected:?}")]
    Addresses {
        /// The mission's modem addresses.
        expected: Vec<u8>,
        /// The addresses of the modems given.
        found: Vec<u8>,
    },
}

/// What a host's connection did to its modem (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ConnectEffect {
    /// The modem powers up now (a Micro-Modem's first connection).
    PowerUp,
    /// A new session with the running modem: half-read input is forgotten (the S2C).
    NewSession,
    /// Nothing: the modem's serial line continues with a new host (a Micro-Modem's later connection).
    SameLine,
}

/// What the hub did with a truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TruthUse {
    /// It is the node's latest truth: the water uses it.
    Accepted,
    /// It is older than the node's truth the water has: ignored.
    Stale,
    /// The node is not the mission's: ignored.
    UnknownNode,
}

/// The truths the hub was given.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TruthStats {
    /// Truths the water uses.
    pub accepted: u64,
    /// Truths older than the one the water had for their node.
    pub stale: u64,
    /// Truths for nodes that are not the mission's.
    pub unknown_node: u64,
}

/// One modem's host link and traffic so far.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModemStats {
    /// The modem's address.
    pub address: u8,
    /// Its node (`beacon` or an AUV's id).
    pub node: String,
    /// Whether a host is connected now.
    pub connected: bool,
    /// Host connections so far.
    pub connections: u64,
    /// Connections that replaced an open one.
    pub replaced: u64,
    /// Bytes the hosts sent the modem.
    pub from_host_bytes: u64,
    /// Bytes the modem wrote that [`Hub::poll_host`] handed out.
    pub to_host_bytes: u64,
    /// Bytes the modem wrote that no host got: none connected, the host went away before reading
    /// them, or too many writes waiting.
    pub to_host_dropped_bytes: u64,
    /// Signals the modem put in the water.
    pub emissions: u64,
    /// Signals the water refused (no truth yet, a truth without a finite position): nobody heard them.
    pub emission_errors: u64,
    /// Truths of the node the water uses.
    pub truths: u64,
    /// The time of the node's latest truth (mission ns), if any.
    pub truth_t_ns: Option<u64>,
}

/// One modem and its host's side.
struct Slot {
    modem: Box<dyn SimModem>,
    connected: bool,
    /// What the modem wrote for the connected host, not yet polled.
    outbox: VecDeque<Vec<u8>>,
    stats: ModemStats,
}

impl Slot {
    fn drop_outbox(&mut self) {
        let lost: usize = self.outbox.drain(..).map(|b| b.len()).sum();
        self.stats.to_host_dropped_bytes += lost as u64;
    }
}

/// The simulated modems of a mission and the water between them (see the module documentation).
pub struct Hub {
    kind: ModemKind,
    water: Water,
    /// By modem address − 1.
    slots: Vec<Slot>,
    now_ns: u64,
    truths: TruthStats,
}

impl fmt::Debug for Hub {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Hub")
            .field("kind", &self.kind)
            .field("now_ns", &self.now_ns)
            .field("modems", &self.modem_stats())
            .field("truths", &self.truths)
            .finish_non_exhaustive()
    }
}

impl Hub {
    /// The hub of `mission` with `kind` modems at their defaults, made at mission time `now_ns`.
    ///
    /// Micro-Modems: [`MicroModemConfig::new`] for the mission's generation (`[modem] micromodem2`),
    /// their UTC clock `epoch_unix_ns + t`, powered off until their first connection. S2Cs:
    /// [`EvoConfig::new`] with the smallest highest address (`AT!AM`) that holds every modem of the
    /// mission, running, their System Clocks reading 0 at `now_ns`.
    pub fn new(
        mission: &Mission,
        kind: ModemKind,
        epoch_unix_ns: i64,
        now_ns: u64,
    ) -> Result<Self, HubError> {
        let water = Water::new(mission)?;
        let last = *water.modems().end();
        let generation = if mission.modem.micromodem2 {
            Generation::Mm2
        } else {
            Generation::Mm1
        };
        let highest = EVO_HIGHEST
            .iter()
            .copied()
            .find(|&h| h >= last)
            .unwrap_or(254);
        // The S2C's counter is (t / 1000 + offset) mod 2³²: zero at the hub's making.
        let period = 1u64 << 32;
        let offset_us = u32::try_from((period - (now_ns / 1000) % period) % period).unwrap_or(0);
        let modems: Vec<Box<dyn SimModem>> =
            water
                .modems()
                .map(|address| -> Box<dyn SimModem> {
                    match kind {
                        ModemKind::MicroModem => Box::new(SimMicroModem::new(
                            MicroModemConfig::new(address, epoch_unix_ns, generation),
                        )),
                        ModemKind::EvoLogics => {
                            let mut cfg = EvoConfig::new(address);
                            cfg.highest_address = highest;
                            cfg.clock_offset_us = offset_us;
                            Box::new(SimEvoModem::new(cfg))
                        }
                    }
                })
                .collect();
        Self::build(kind, water, modems, now_ns)
    }

    /// The hub of `mission` with these modems (of `kind`, which sets what a reconnection means), one
    /// per modem address of the mission in order (1, 2, …), at mission time `now_ns`.
    pub fn with_modems(
        mission: &Mission,
        kind: ModemKind,
        modems: Vec<Box<dyn SimModem>>,
        now_ns: u64,
    ) -> Result<Self, HubError> {
        let water = Water::new(mission)?;
        let expected: Vec<u8> = water.modems().collect();
        let found: Vec<u8> = modems.iter().map(|m| m.address()).collect();
        if expected != found {
            return Err(HubError::Addresses { expected, found });
        }
        Self::build(kind, water, modems, now_ns)
    }

    fn build(
        kind: ModemKind,
        mut water: Water,
        modems: Vec<Box<dyn SimModem>>,
        now_ns: u64,
    ) -> Result<Self, HubError> {
        water.advance(now_ns);
        let slots = modems
            .into_iter()
            .map(|modem| {
                let address = modem.address();
                Slot {
                    stats: ModemStats {
                        address,
                        node: water.node(address).unwrap_or("?").to_owned(),
                        connected: false,
                        connections: 0,
                        replaced: 0,
                        from_host_bytes: 0,
                        to_host_bytes: 0,
                        to_host_dropped_bytes: 0,
                        emissions: 0,
                        emission_errors: 0,
                        truths: 0,
                        truth_t_ns: None,
                    },
                    modem,
                    connected: false,
                    outbox: VecDeque::new(),
                }
            })
            .collect();
        Ok(Hub {
            kind,
            water,
            slots,
            now_ns,
            truths: TruthStats::default(),
        })
    }

    /// The kind of modems simulated.
    pub fn kind(&self) -> ModemKind {
        self.kind
    }

    /// The modem addresses: 1 (the beacon) to the last AUV's.
    pub fn addresses(&self) -> impl Iterator<Item = u8> + '_ {
        self.slots.iter().map(|s| s.stats.address)
    }

    /// The node of a modem (`beacon` or an AUV's id), if it is one of the mission's.
    pub fn node(&self, address: u8) -> Option<&str> {
        self.water.node(address)
    }

    /// The modem address of a node, if it is one of the mission's.
    pub fn address_of(&self, node: &str) -> Option<u8> {
        self.slots
            .iter()
            .find(|s| s.stats.node == node)
            .map(|s| s.stats.address)
    }

    /// The hub's time (mission ns): the latest time it was given.
    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    /// The water.
    pub fn water(&self) -> &Water {
        &self.water
    }

    /// A host connected to modem `address` at `now_ns`, replacing any host connected before: what that
    /// does to the modem is in the module documentation. `None` if `address` is not a modem of the
    /// mission.
    pub fn host_connected(&mut self, address: u8, now_ns: u64) -> Option<ConnectEffect> {
        let index = self.index(address)?;
        self.tick(now_ns);
        let now = self.now_ns;
        let kind = self.kind;
        let slot = &mut self.slots[index];
        if slot.connected {
            slot.stats.replaced += 1;
        }
        slot.drop_outbox();
        let first = slot.stats.connections == 0;
        slot.connected = true;
        slot.stats.connected = true;
        slot.stats.connections += 1;
        let effect = match (kind, first) {
            (ModemKind::MicroModem, true) => ConnectEffect::PowerUp,
            (ModemKind::MicroModem, false) => ConnectEffect::SameLine,
            (ModemKind::EvoLogics, _) => ConnectEffect::NewSession,
        };
        if effect != ConnectEffect::SameLine {
            slot.modem.host_connected(now);
        }
        self.settle(now);
        Some(effect)
    }

    /// Modem `address`'s host went away at `now_ns`. The modem carries on; what it writes from now on,
    /// and what was waiting for the host, is lost. Ignored for an address that is not the mission's.
    pub fn host_disconnected(&mut self, address: u8, now_ns: u64) {
        let Some(index) = self.index(address) else {
            return;
        };
        self.tick(now_ns);
        let slot = &mut self.slots[index];
        slot.connected = false;
        slot.stats.connected = false;
        slot.drop_outbox();
    }

    /// Bytes from modem `address`'s host at `now_ns`, in any chunking. Ignored for an address that is
    /// not the mission's.
    pub fn host_bytes(&mut self, address: u8, now_ns: u64, bytes: &[u8]) {
        let Some(index) = self.index(address) else {
            tracing::debug!(
                address,
                "bytes for a modem the mission does not have: dropped"
            );
            return;
        };
        self.tick(now_ns);
        let now = self.now_ns;
        let slot = &mut self.slots[index];
        slot.stats.from_host_bytes += bytes.len() as u64;
        slot.modem.host_bytes(now, bytes);
        self.settle(now);
    }

    /// A truth of `node` (`beacon` or an AUV's id): where its modem is from now on, unless the hub has
    /// a later one.
    pub fn on_truth(&mut self, node: &str, truth: &Truth) -> TruthUse {
        let Some(index) = self.slots.iter().position(|s| s.stats.node == node) else {
            self.truths.unknown_node += 1;
            return TruthUse::UnknownNode;
        };
        let slot = &mut self.slots[index];
        if slot.stats.truth_t_ns.is_some_and(|t| truth.header.t_ns < t) {
            self.truths.stale += 1;
            return TruthUse::Stale;
        }
        slot.stats.truth_t_ns = Some(truth.header.t_ns);
        slot.stats.truths += 1;
        self.truths.accepted += 1;
        self.water.on_truth(slot.stats.address, truth);
        TruthUse::Accepted
    }

    /// Lets time pass to `now_ns` (an earlier time than the hub's is taken as the hub's): every modem
    /// timer and every signal falling due up to then, at its own time and in order, then everything at
    /// `now_ns`.
    pub fn tick(&mut self, now_ns: u64) {
        let now = now_ns.max(self.now_ns);
        let mut last: Option<u64> = None;
        while let Some(due) = self.next_deadline_ns().filter(|&d| d < now) {
            let at = due.max(self.now_ns);
            if last.is_some_and(|l| at <= l) {
                tracing::error!(
                    t_ns = at,
                    "modem-sim: a deadline stays due after its time was run; going on to the present"
                );
                break;
            }
            last = Some(at);
            self.settle(at);
        }
        self.settle(now);
    }

    /// The next time [`Hub::tick`] has something to do: a modem's timer or a signal's report time.
    pub fn next_deadline_ns(&self) -> Option<u64> {
        self.slots
            .iter()
            .filter_map(|s| s.modem.next_deadline_ns())
            .chain(self.water.next_due_ns())
            .min()
    }

    /// The next bytes for modem `address`'s host, if any.
    pub fn poll_host(&mut self, address: u8) -> Option<Vec<u8>> {
        let index = self.index(address)?;
        let slot = &mut self.slots[index];
        let bytes = slot.outbox.pop_front()?;
        slot.stats.to_host_bytes += bytes.len() as u64;
        Some(bytes)
    }

    /// Per link that has carried a signal (by sender, then receiver), the water's traffic so far.
    pub fn link_stats(&self) -> Vec<LinkStats> {
        self.water.link_stats()
    }

    /// Per modem (by address), its host link and traffic so far.
    pub fn modem_stats(&self) -> Vec<ModemStats> {
        self.slots.iter().map(|s| s.stats.clone()).collect()
    }

    /// The truths given so far.
    pub fn truth_stats(&self) -> TruthStats {
        self.truths
    }

    fn index(&self, address: u8) -> Option<usize> {
        usize::from(address)
            .checked_sub(1)
            .filter(|&i| i < self.slots.len())
    }

    /// Runs the instant `at` until nothing moves: due timers, emissions into the water, the water's
    /// outcomes into the modems, the modems' writes to their hosts.
    fn settle(&mut self, at: u64) {
        self.now_ns = self.now_ns.max(at);
        let at = self.now_ns;
        for _ in 0..MAX_ROUNDS {
            let mut moved = false;
            for slot in &mut self.slots {
                if slot.modem.next_deadline_ns().is_some_and(|d| d <= at) {
                    slot.modem.tick(at);
                    moved = true;
                }
                while let Some(emission) = slot.modem.poll_emission() {
                    moved = true;
                    slot.stats.emissions += 1;
                    let (from, start_ns) = (emission.from, emission.start_ns);
                    if let Err(e) = self.water.emit(emission) {
                        slot.stats.emission_errors += 1;
                        tracing::warn!(
                            modem = from,
                            node = %slot.stats.node,
                            start_s = wire::s_from_ns(start_ns),
                            "modem-sim: a transmission nobody hears: {e}"
                        );
                    }
                }
                while let Some(bytes) = slot.modem.poll_host() {
                    if slot.connected && slot.outbox.len() < MAX_HOST_QUEUE {
                        slot.outbox.push_back(bytes);
                    } else {
                        slot.stats.to_host_dropped_bytes += bytes.len() as u64;
                    }
                }
            }
            for (to, outcome) in self.water.due(at) {
                if let Some(index) = self.index(to) {
                    self.slots[index].modem.outcome(at, outcome);
                    moved = true;
                }
            }
            if !moved {
                return;
            }
        }
        tracing::error!(
            t_ns = at,
            "modem-sim: the modems did not settle within {MAX_ROUNDS} rounds; going on"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use acoustic_modem_gateway::driver::{
        DriverConfig, ModemDriver, ModemEvent, Received, Transmission, TxTiming,
        BROADCAST as NODE_BROADCAST,
    };
    use acoustic_modem_gateway::evologics::{EvoLogicsDriver, EvoMode as DriverEvoMode};
    use acoustic_modem_gateway::micromodem::MicroModemDriver;
    use wire::Header;

    const S: u64 = 1_000_000_000;
    /// 2023-11-14T22:13:20Z.
    const EPOCH: i64 = 1_700_000_000 * 1_000_000_000;
    const DEFAULT: &str = include_str!("../../../config/default.toml");
    /// Beacon at the origin, the AUV at (1000, 500) m: 1118.034 m, 745.356 ms at 1500 m/s.
    const AUV_M: [f64; 2] = [1000.0, 500.0];

    /// The default mission (one AUV) with an exact channel: no range noise, no loss.
    fn mission(kind: &str, micromodem2: bool) -> Mission {
        let text = DEFAULT
            .replace("range_noise_m = 1.0", "range_noise_m = 0.0")
            .replace("dropout_probability = 0.1", "dropout_probability = 0.0")
            .replace("kind = \"micromodem\"", &format!("kind = \"{kind}\""))
            .replace(
                "micromodem2 = true",
                &format!("micromodem2 = {micromodem2}"),
            );
        let m = Mission::parse(&text, "default").expect("the test mission parses");
        assert_eq!((m.channel.range_noise_m, m.auvs.len()), (0.0, 1));
        m
    }

    fn truth(t_ns: u64, position_m: [f64; 2]) -> Truth {
        Truth {
            header: Header { t_ns, seq: 0 },
            position_m,
            velocity_mps: [0.0, 0.0],
        }
    }

    fn travel_ns() -> u64 {
        wire::ns_from_s((AUV_M[0].hypot(AUV_M[1])) / 1500.0)
    }

    /// Real gateway drivers, one per modem (index = address − 1), talking to the hub.
    struct Bench {
        hub: Hub,
        drivers: Vec<Box<dyn ModemDriver>>,
        connected: Vec<bool>,
        events: Vec<Vec<(u64, ModemEvent)>>,
        now: u64,
    }

    impl Bench {
        fn new(hub: Hub, drivers: Vec<Box<dyn ModemDriver>>) -> Self {
            let n = drivers.len();
            Bench {
                hub,
                drivers,
                connected: vec![false; n],
                events: vec![Vec::new(); n],
                now: 0,
            }
        }

        fn micromodem(micromodem2: bool) -> Self {
            let m = mission("micromodem", micromodem2);
            let hub = Hub::new(&m, m.modem.kind, EPOCH, 0).unwrap();
            let drivers = (0..2u8)
                .map(|node| {
                    let mut c = DriverConfig::new(node, EPOCH);
                    c.micromodem2 = micromodem2;
                    Box::new(MicroModemDriver::new(c)) as Box<dyn ModemDriver>
                })
                .collect();
            Bench::new(hub, drivers)
        }

        fn evologics() -> Self {
            let m = mission("evologics", true);
            let hub = Hub::new(&m, m.modem.kind, EPOCH, 0).unwrap();
            let drivers = (0..2u8)
                .map(|node| {
                    Box::new(EvoLogicsDriver::new(
                        DriverConfig::new(node, EPOCH),
                        DriverEvoMode::Data,
                    )) as Box<dyn ModemDriver>
                })
                .collect();
            Bench::new(hub, drivers)
        }

        fn truths(&mut self) {
            let t = self.now;
            assert_eq!(
                self.hub.on_truth("beacon", &truth(t, [0.0, 0.0])),
                TruthUse::Accepted
            );
            assert_eq!(
                self.hub.on_truth("auv1", &truth(t, AUV_M)),
                TruthUse::Accepted
            );
        }

        fn connect(&mut self, i: usize) -> ConnectEffect {
            let now = self.now;
            let effect = self.hub.host_connected(i as u8 + 1, now).unwrap();
            self.drivers[i].connected(now);
            self.connected[i] = true;
            self.settle();
            effect
        }

        fn disconnect(&mut self, i: usize) {
            let now = self.now;
            self.hub.host_disconnected(i as u8 + 1, now);
            self.drivers[i].disconnected(now);
            self.connected[i] = false;
            self.settle();
        }

        fn settle(&mut self) {
            let now = self.now;
            loop {
                let mut moved = false;
                for i in 0..self.drivers.len() {
                    let address = i as u8 + 1;
                    while let Some(bytes) = self.drivers[i].poll_output() {
                        if self.connected[i] {
                            self.hub.host_bytes(address, now, &bytes);
                        }
                        moved = true;
                    }
                    while let Some(bytes) = self.hub.poll_host(address) {
                        assert!(self.connected[i], "bytes for a host that is not connected");
                        self.drivers[i].receive_bytes(now, &bytes);
                        moved = true;
                    }
                    while let Some(event) = self.drivers[i].poll_event() {
                        self.events[i].push((now, event));
                        moved = true;
                    }
                }
                if !moved {
                    return;
                }
            }
        }

        fn next_deadline(&self) -> Option<u64> {
            self.drivers
                .iter()
                .filter_map(|d| d.next_deadline_ns())
                .chain(self.hub.next_deadline_ns())
                .min()
        }

        fn tick_all(&mut self) {
            let now = self.now;
            self.hub.tick(now);
            for d in &mut self.drivers {
                d.tick(now);
            }
            self.settle();
        }

        fn run_until(&mut self, t: u64) {
            self.settle();
            let mut stuck = 0;
            loop {
                match self.next_deadline() {
                    Some(d) if d <= t => {
                        if d <= self.now {
                            stuck += 1;
                            assert!(stuck < 10_000, "a deadline stays in the past");
                            if stuck % 100 == 0 {
                                self.now += 1;
                            }
                        } else {
                            self.now = d;
                            stuck = 0;
                        }
                        self.tick_all();
                    }
                    _ => {
                        self.now = self.now.max(t);
                        self.tick_all();
                        return;
                    }
                }
            }
        }

        fn run_for(&mut self, dt: u64) {
            let t = self.now + dt;
            self.run_until(t);
        }

        fn count(&self, i: usize, pred: impl Fn(&ModemEvent) -> bool) -> usize {
            self.events[i].iter().filter(|(_, e)| pred(e)).count()
        }

        fn ready(&self, i: usize) -> usize {
            self.count(i, |e| matches!(e, ModemEvent::Ready))
        }

        fn received(&self, i: usize) -> Vec<Received> {
            self.events[i]
                .iter()
                .filter_map(|(_, e)| match e {
                    ModemEvent::Received(r) => Some(r.clone()),
                    _ => None,
                })
                .collect()
        }

        /// The beacon's driver pings every modem at the next whole second at least 2 s ahead; returns
        /// that time.
        fn ping(&mut self, payload: &[u8]) -> u64 {
            let t = (self.now + 2 * S).div_ceil(S) * S;
            let now = self.now;
            self.drivers[0]
                .transmit(
                    now,
                    Transmission {
                        dest: NODE_BROADCAST,
                        payload: payload.to_vec(),
                        timing: TxTiming::At(t),
                        ack: false,
                    },
                )
                .expect("the beacon's driver takes the ping");
            self.settle();
            t
        }

        fn link(&self, from: u8, to: u8) -> Option<LinkStats> {
            self.hub
                .link_stats()
                .into_iter()
                .find(|l| (l.from, l.to) == (from, to))
        }
    }

    /// Both drivers connected and ready, with truths.
    fn ready(mut bench: Bench) -> Bench {
        bench.truths();
        for i in 0..2 {
            bench.connect(i);
        }
        bench.run_for(15 * S);
        for i in 0..2 {
            assert!(bench.ready(i) > 0, "driver {i} is not ready");
            let stats = bench.drivers[i].stats();
            assert_eq!((stats.garbage, stats.modem_errors), (0, 0), "driver {i}");
        }
        bench
    }

    #[test]
    fn micromodem_ping_on_a_whole_second_arrives_after_range_over_c() {
        for micromodem2 in [true, false] {
            let mut bench = ready(Bench::micromodem(micromodem2));
            // Each modem powered up on its first connection, and its driver configured it again.
            for i in 0..2 {
                assert_eq!(
                    bench.count(i, |e| matches!(e, ModemEvent::Rebooted)),
                    1,
                    "MM2 {micromodem2}, driver {i}"
                );
            }
            let ping: Vec<u8> = (0..32).collect();
            let t = bench.ping(&ping);
            bench.run_for(15 * S);
            let got = bench.received(1);
            assert_eq!(got.len(), 1, "MM2 {micromodem2}: {got:?}");
            let r = &got[0];
            assert_eq!((r.src, r.dest, &r.payload), (0, NODE_BROADCAST, &ping));
            let arrival = r.arrival_ns.expect("the Micro-Modem reports the arrival");
            // $CACST's time of arrival: µs (MM2) or 0.1 ms (MM1), truncated.
            let resolution = if micromodem2 { 1_000 } else { 100_000 };
            let truth = t + travel_ns();
            assert!(
                arrival.abs_diff(truth) <= resolution,
                "MM2 {micromodem2}: arrival {arrival} vs {truth}"
            );
            // Reported once the whole rate-0 cycle has arrived (5.0 s), not before.
            assert!(r.reported_ns >= truth + 5 * S, "{}", r.reported_ns);
            assert!(bench.received(0).is_empty(), "the beacon hears itself");
            let link = bench
                .link(1, 2)
                .expect("the beacon's link carried the ping");
            assert_eq!((link.sent, link.heard, link.in_flight), (1, 1, 0));
            let stats = bench.hub.modem_stats();
            assert_eq!((stats[0].emissions, stats[0].emission_errors), (1, 0));
            assert!(stats.iter().all(|s| s.to_host_dropped_bytes == 0));
        }
    }

    #[test]
    fn evologics_synchronous_ping_arrives_after_range_over_c() {
        let mut bench = ready(Bench::evologics());
        // The S2C was running: connecting does not restart it.
        for i in 0..2 {
            assert_eq!(bench.count(i, |e| matches!(e, ModemEvent::Rebooted)), 0);
        }
        let ping = b"ping\r\n,with binary\n\x00".to_vec();
        let t = bench.ping(&ping);
        bench.run_for(10 * S);
        let got = bench.received(1);
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!((got[0].src, got[0].dest), (0, NODE_BROADCAST));
        assert_eq!(got[0].payload, ping);
        let arrival = got[0].arrival_ns.expect("RECVIMS carries the arrival");
        let truth = t + travel_ns();
        assert!(arrival.abs_diff(truth) <= 2_000, "{arrival} vs {truth}");
        assert!(bench.received(0).is_empty());
        assert_eq!(bench.link(1, 2).map(|l| l.heard), Some(1));
    }

    #[test]
    fn a_transmission_before_any_truth_is_counted_and_heard_by_nobody() {
        let mut bench = Bench::micromodem(true);
        for i in 0..2 {
            bench.connect(i);
        }
        bench.run_for(15 * S);
        assert!(bench.ready(0) > 0 && bench.ready(1) > 0);
        bench.ping(b"lost");
        bench.run_for(15 * S);
        assert!(bench.received(1).is_empty());
        let stats = bench.hub.modem_stats();
        assert_eq!((stats[0].emissions, stats[0].emission_errors), (1, 1));
        assert!(
            bench.hub.link_stats().is_empty(),
            "nothing went in the water"
        );
        // With truths the next one gets across.
        bench.truths();
        bench.ping(b"heard");
        bench.run_for(15 * S);
        let got = bench.received(1);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].payload, b"heard");
    }

    #[test]
    fn micromodem_reconnection_keeps_the_modem_running() {
        let mut bench = ready(Bench::micromodem(true));
        // The beacon's host goes away mid-sentence; the AUV's modem keeps talking to nobody.
        let now = bench.now;
        bench.hub.host_bytes(1, now, b"$CCCFG,SR");
        bench.disconnect(0);
        bench.report_from_auv();
        bench.run_for(15 * S);
        let dropped = bench.hub.modem_stats()[0].to_host_dropped_bytes;
        assert!(dropped > 0, "the beacon's modem heard the AUV for nobody");
        assert_eq!(bench.link(2, 1).map(|l| l.heard), Some(1));
        // The new host finds the same modem: no reboot, the driver's setup is answered at once.
        let before = bench.ready(0);
        assert_eq!(bench.connect(0), ConnectEffect::SameLine);
        bench.run_for(10 * S);
        assert_eq!(bench.ready(0), before + 1);
        assert_eq!(
            bench.count(0, |e| matches!(e, ModemEvent::Rebooted)),
            1,
            "only the power-up"
        );
        let stats = bench.drivers[0].stats();
        assert_eq!(
            (stats.modem_errors, stats.garbage),
            (0, 0),
            "the half sentence the old host left spoils nothing"
        );
        let ping = b"after".to_vec();
        bench.ping(&ping);
        bench.run_for(15 * S);
        assert_eq!(
            bench.received(1).last().map(|r| r.payload.clone()),
            Some(ping)
        );
        let modem = &bench.hub.modem_stats()[0];
        assert_eq!((modem.connections, modem.replaced), (2, 0));
    }

    #[test]
    fn a_new_connection_replaces_the_open_one() {
        let mut bench = ready(Bench::evologics());
        let now = bench.now;
        // A query whose answer will be waiting for the old host, then half a command.
        bench.hub.host_bytes(2, now, b"+++AT?AL\n");
        bench.hub.host_bytes(2, now, b"+++AT*SENDIM,4,1,noack,ab");
        bench.now += 10_000_000;
        bench.hub.tick(bench.now);
        let dropped = bench.hub.modem_stats()[1].to_host_dropped_bytes;
        let before = bench.ready(1);
        assert_eq!(bench.connect(1), ConnectEffect::NewSession);
        let modem = &bench.hub.modem_stats()[1];
        assert_eq!((modem.connections, modem.replaced), (2, 1));
        assert!(
            modem.to_host_dropped_bytes > dropped,
            "the old host's answer is not the new one's"
        );
        bench.run_for(5 * S);
        assert_eq!(bench.ready(1), before + 1);
        let stats = bench.drivers[1].stats();
        assert_eq!((stats.modem_errors, stats.garbage), (0, 0));
        let ping = b"again".to_vec();
        bench.ping(&ping);
        bench.run_for(10 * S);
        assert_eq!(
            bench.received(1).last().map(|r| r.payload.clone()),
            Some(ping)
        );
    }

    #[test]
    fn truths_of_strangers_and_old_truths_are_ignored() {
        let m = mission("micromodem", true);
        let mut hub = Hub::new(&m, ModemKind::MicroModem, EPOCH, 0).unwrap();
        assert_eq!(hub.address_of("auv1"), Some(2));
        assert_eq!(
            hub.on_truth("auv9", &truth(5, [0.0, 0.0])),
            TruthUse::UnknownNode
        );
        assert_eq!(hub.on_truth("auv1", &truth(10, AUV_M)), TruthUse::Accepted);
        assert_eq!(hub.on_truth("auv1", &truth(9, [0.0, 0.0])), TruthUse::Stale);
        assert_eq!(
            hub.truth_stats(),
            TruthStats {
                accepted: 1,
                stale: 1,
                unknown_node: 1
            }
        );
        assert_eq!(hub.modem_stats()[1].truth_t_ns, Some(10));
        // Addresses that are not the mission's do nothing.
        assert_eq!(hub.host_connected(0, 0), None);
        assert_eq!(hub.host_connected(3, 0), None);
        hub.host_bytes(3, 0, b"$CCCFQ,ALL\r\n");
        assert_eq!(hub.poll_host(3), None);
    }

    #[test]
    fn with_modems_checks_the_addresses() {
        let m = mission("micromodem", true);
        let one: Vec<Box<dyn SimModem>> = vec![Box::new(SimMicroModem::new(
            MicroModemConfig::new(1, EPOCH, Generation::Mm2),
        ))];
        assert_eq!(
            Hub::with_modems(&m, ModemKind::MicroModem, one, 0).err(),
            Some(HubError::Addresses {
                expected: vec![1, 2],
                found: vec![1]
            })
        );
    }

    impl Bench {
        /// The AUV's driver sends a report to the beacon now.
        fn report_from_auv(&mut self) {
            let now = self.now;
            self.drivers[1]
                .transmit(
                    now,
                    Transmission {
                        dest: 0,
                        payload: b"report".to_vec(),
                        timing: TxTiming::Now,
                        ack: false,
                    },
                )
                .expect("the AUV's driver takes the report");
            self.settle();
        }
    }
}
