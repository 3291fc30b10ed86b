//! The gateway as a node of the driver in `bus` (DESIGN 1.2, 5.6): a vehicle's bus on one side, its
//! modem's protocol driver on the other.
//!
//! - From the bus, `acoustic/tx/<node>` ([`Transmit`]): the beacon's pings go to every modem
//!   ([`BROADCAST`]) at their transmit time ([`TxTiming::At`]: synchronous one-way travel-time
//!   ranging, so the ping must reach the gateway before it, `[ranging] ping_delay_s`); an AUV's error
//!   reports go to the beacon as soon as the modem can.
//!   With several AUVs, one replies to each ping, in turn (ping k: the AUV with index k mod N), and
//!   the others' reports to that ping are not sent (counted): replies sent together collide at the
//!   beacon, and a rate-0 ping and one report fill a 10 s period. An AUV's
//!   [`wire::acoustic::RangeRequest`] (two-way travel time) is not sent as data: the modem ranges to
//!   the beacon's ([`ModemDriver::range`]: `$CCMPC`, or the S2C's acknowledged message and `AT?T`).
//! - To the bus, `acoustic/rx/<node>` ([`Reception`]): every frame the modem hears, stamped with its
//!   time of arrival where the modem measured one. A ping without one carries no range and is counted,
//!   not published (the localizer would take the report time for the arrival). A two-way range the
//!   modem measured is published as a [`wire::acoustic::TwoWayRange`] from the beacon, arriving when
//!   the modem reported it.
//! - `modem/<node>/link` ([`ModemLink`]): the link's state (down, configuring, ready) whenever it
//!   changes and every [`LINK_REPORT_EVERY_NS`], with the counters.
//!
//! The modem's bytes and its link coming and going are inputs like the bus's ([`DeviceEvent`], fed by
//! the process's device link through the bus driver's `drive_with_local`); what the driver writes
//! goes to the device through a [`ToDevice`] callback. So the node is tested without a socket, and nothing in it blocks: a modem
//! that hangs makes requests time out in the driver, a link that drops fails what was pending, and
//! neither stops the gateway.

use wire::acoustic::{AcousticFrame, RangeRequest, TwoWayRange};
use wire::channel::{LinkState, ModemCounters, ModemLink, Reception, Transmit};
use wire::node::{decode_checked, Digest, Node, NodeError, Outbox, Refusal};
use wire::table::{members, NodeTable, BEACON_ADDRESS};
use wire::{keys, Header};

use crate::driver::{DriverStats, ModemDriver, ModemEvent, Transmission, TxTiming, BROADCAST};

/// How often the link is reported when nothing changes (mission ns).
pub const LINK_REPORT_EVERY_NS: u64 = 5_000_000_000;

/// What the node asks of the device side.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DeviceCommand {
    /// Write these bytes to the modem.
    Write(Vec<u8>),
    /// Drop the link and open it again: the modem stopped answering.
    Reconnect(String),
}

/// Where the node's [`DeviceCommand`]s go: the process's device link (a channel to its task).
pub type ToDevice = Box<dyn FnMut(DeviceCommand) + Send>;

/// What the device side tells the node.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DeviceEvent {
    /// The link to the modem is open (first time, or again).
    Connected,
    /// Bytes from the modem, in whatever chunks the link gives.
    Bytes(Vec<u8>),
    /// The link is lost, and why.
    Disconnected(String),
}

/// An input of the gateway node.
#[derive(Clone, Debug, PartialEq)]
pub enum GatewayInput {
    /// A frame the node's process hands to its modem.
    Transmit(Transmit),
    /// Something from the device.
    Device(DeviceEvent),
}

/// A vehicle's modem gateway: see the module documentation.
pub struct GatewayNode {
    member: String,
    address: u8,
    tx_key: String,
    rx_key: String,
    link_key: String,
    device: String,
    driver: Box<dyn ModemDriver>,
    to_device: ToDevice,
    /// When the modem last sent anything (ns); a request failing after longer than `hang_ns` of
    /// silence means a hung modem or a dead link that still looks open.
    last_heard_ns: u64,
    hang_ns: u64,
    /// When the modem was last probed ([`ModemDriver::probe`]) for having said nothing for `hang_ns`.
    last_probe_ns: u64,
    state: LinkState,
    since_ns: u64,
    counters: ModemCounters,
    /// The driver's counters at the last report (they are folded into `counters` as they grow).
    driver_stats: DriverStats,
    receptions: u64,
    link_seq: u64,
    /// An AUV's turn to reply: (its index, the number of AUVs); None for the beacon.
    turn: Option<(u16, u16)>,
    /// The sequence number of the last ping heard.
    last_ping: Option<u16>,
    /// The two-way range the modem is measuring, if any.
    ranging: Option<RangeRequest>,
    /// When the link is next reported; 0: at the first step.
    next_report_ns: u64,
    report_now: bool,
}

impl GatewayNode {
    /// The gateway of `node` (`beacon` or an AUV's id in `table`) for `mission`, driving its modem with
    /// `driver` (configured with the node's address) and writing to the device through `to_device`.
    /// `device` names the device in reports. A request that fails after `hang_ns` without a byte from
    /// the modem makes the gateway reconnect.
    pub fn new(
        mission: &str,
        table: &NodeTable,
        node: &str,
        device: &str,
        driver: Box<dyn ModemDriver>,
        to_device: ToDevice,
        hang_ns: u64,
    ) -> Result<Self, String> {
        let address = table.address(node).ok_or_else(|| {
            format!(
                "node `{node}` is not one of the mission's (the beacon, or one of its AUVs: {})",
                table.auvs().join(", ")
            )
        })?;
        Ok(Self {
            member: members::gateway(node),
            address,
            tx_key: keys::acoustic_tx(mission, node),
            rx_key: keys::acoustic_rx(mission, node),
            link_key: keys::modem_link(mission, node),
            device: device.to_owned(),
            driver,
            to_device,
            last_heard_ns: 0,
            hang_ns,
            last_probe_ns: 0,
            state: LinkState::Down,
            since_ns: 0,
            counters: ModemCounters::default(),
            driver_stats: DriverStats::default(),
            receptions: 0,
            turn: table
                .auv_index(address)
                .map(|j| (j as u16, table.auvs().len() as u16)),
            last_ping: None,
            ranging: None,
            link_seq: 0,
            next_report_ns: 0,
            report_now: true,
        })
    }

    /// The link's state.
    pub fn state(&self) -> LinkState {
        self.state
    }

    /// The counters so far.
    pub fn counters(&self) -> ModemCounters {
        self.counters
    }

    fn set_state(&mut self, now_ns: u64, state: LinkState) {
        if self.state != state {
            tracing::info!(member = %self.member, from = self.state.name(), to = state.name(), "modem link");
            self.state = state;
            self.since_ns = now_ns;
            self.report_now = true;
        }
    }

    fn on_device(&mut self, now_ns: u64, event: DeviceEvent) {
        match event {
            DeviceEvent::Connected => {
                self.counters.connects += 1;
                self.last_heard_ns = now_ns;
                self.driver.connected(now_ns);
                self.set_state(now_ns, LinkState::Configuring);
            }
            DeviceEvent::Bytes(bytes) => {
                self.last_heard_ns = now_ns;
                self.driver.receive_bytes(now_ns, &bytes);
            }
            DeviceEvent::Disconnected(why) => {
                if self.state != LinkState::Down {
                    tracing::warn!(member = %self.member, device = %self.device, "modem link lost: {why}");
                    self.counters.disconnects += 1;
                }
                self.driver.disconnected(now_ns);
                self.set_state(now_ns, LinkState::Down);
            }
        }
    }

    /// The request for a frame from this node's process.
    fn transmission(&self, tx: &Transmit) -> Transmission {
        if self.address == BEACON_ADDRESS {
            // The ping leaves at its transmit time, so that its travel time is the arrival minus it.
            Transmission {
                dest: BROADCAST,
                payload: tx.frame.clone(),
                timing: TxTiming::At(tx.header.t_ns),
                ack: false,
            }
        } else {
            Transmission {
                dest: BEACON_ADDRESS,
                payload: tx.frame.clone(),
                timing: TxTiming::Now,
                ack: false,
            }
        }
    }

    fn on_transmit(&mut self, now_ns: u64, tx: &Transmit, out: &mut Outbox) {
        if tx.from != self.address {
            out.reject(
                self.tx_key.clone(),
                format!(
                    "sender address {} on the key of node address {}",
                    tx.from, self.address
                ),
            );
            return;
        }
        if let Ok(AcousticFrame::RangeRequest(request)) = wire::decode::<AcousticFrame>(&tx.frame) {
            self.on_range_request(now_ns, tx, request, out);
            return;
        }
        if let (Some((index, count)), Some(ping)) = (self.turn, self.last_ping) {
            if count > 1 && ping % count != index {
                self.counters.reports_not_our_turn += 1;
                return;
            }
        }
        let request = self.transmission(tx);
        let result = self.driver.transmit(now_ns, request);
        // Not a bad input: the frame was fine, the modem could not take it (counted in `unsent`).
        if let Err(why) = result {
            self.counters.unsent += 1;
            tracing::warn!(member = %self.member, t_s = wire::s_from_ns(tx.header.t_ns), "frame not sent: {why}");
        }
    }

    /// An AUV's request for a two-way range to the beacon: the modem measures it (one at a time; a
    /// request while one is measured replaces it, the earlier one's answer no longer wanted).
    fn on_range_request(
        &mut self,
        now_ns: u64,
        tx: &Transmit,
        request: RangeRequest,
        out: &mut Outbox,
    ) {
        if request.auv != self.address || self.turn.is_none() {
            out.reject(
                self.tx_key.clone(),
                format!(
                    "a range request for AUV address {} to address {} on the key of node address {}",
                    request.auv, request.beacon, self.address
                ),
            );
            return;
        }
        match self.driver.range(now_ns, request.beacon) {
            Ok(()) => self.ranging = Some(request),
            Err(why) => {
                self.counters.unsent += 1;
                tracing::warn!(member = %self.member, t_s = wire::s_from_ns(tx.header.t_ns), "two-way range not started: {why}");
            }
        }
    }

    /// The modem measured a two-way range: published for the localizer as a [`TwoWayRange`] from the
    /// address ranged to, if it answers the request waiting.
    fn on_range(&mut self, now_ns: u64, dest: u8, one_way_s: f64, out: &mut Outbox) {
        let Some(request) = self.ranging.take_if(|r| r.beacon == dest) else {
            tracing::warn!(member = %self.member, dest, "a two-way range nobody asked for: not published");
            return;
        };
        let range = TwoWayRange {
            auv: request.auv,
            beacon: request.beacon,
            ping_seq: request.ping_seq,
            travel_time_ns: wire::ns_from_s(one_way_s.max(0.0)),
        };
        let reception = Reception {
            header: Header {
                t_ns: now_ns,
                seq: self.receptions,
            },
            from: dest,
            arrival_ns: now_ns,
            frame: wire::encode(&AcousticFrame::Range(range)),
        };
        self.receptions += 1;
        self.counters.received += 1;
        out.publish(self.rx_key.clone(), &reception);
    }

    fn on_event(&mut self, now_ns: u64, event: ModemEvent, out: &mut Outbox) {
        match event {
            ModemEvent::Ready => self.set_state(now_ns, LinkState::Ready),
            ModemEvent::Rebooted => {
                tracing::warn!(member = %self.member, "the modem rebooted: configuring it again");
                self.set_state(now_ns, LinkState::Configuring);
            }
            ModemEvent::Received(r) => {
                // Sealed or not: the gateway carries frames, the localizer judges them.
                let ping = match wire::acoustic::decode_frame(&r.payload) {
                    Ok((AcousticFrame::Ping(p), _)) => Some(p.seq),
                    _ => None,
                };
                let is_ping = ping.is_some();
                if ping.is_some() {
                    self.last_ping = ping;
                }
                let arrival_ns = match r.arrival_ns {
                    Some(t) => t,
                    None if is_ping => {
                        self.counters.pings_without_arrival += 1;
                        tracing::warn!(member = %self.member, "a ping without a time of arrival: no range, not published");
                        return;
                    }
                    None => r.reported_ns,
                };
                let reception = Reception {
                    header: Header {
                        t_ns: r.reported_ns.max(arrival_ns),
                        seq: self.receptions,
                    },
                    from: r.src,
                    arrival_ns,
                    frame: r.payload,
                };
                self.receptions += 1;
                self.counters.received += 1;
                out.publish(self.rx_key.clone(), &reception);
            }
            ModemEvent::Range { dest, one_way_s } => self.on_range(now_ns, dest, one_way_s, out),
            ModemEvent::Sent { .. } | ModemEvent::Delivered { .. } => {}
            ModemEvent::Failed { dest, reason } => {
                if self.ranging.is_some_and(|r| r.beacon == dest) {
                    self.ranging = None;
                }
                tracing::warn!(member = %self.member, dest, "transmission failed: {reason}");
                self.check_hung(now_ns);
            }
            ModemEvent::ModemError(e) => {
                tracing::warn!(member = %self.member, "modem error: {e}");
                self.check_hung(now_ns);
            }
        }
    }

    /// A request failed: if the modem has said nothing for `hang_ns`, the link is dead or the modem
    /// hung, and only a new connection (or the modem's reboot) can tell.
    fn check_hung(&mut self, now_ns: u64) {
        let silent_ns = now_ns.saturating_sub(self.last_heard_ns);
        if self.state != LinkState::Down && silent_ns >= self.hang_ns {
            let why = format!(
                "the modem has said nothing for {:.1} s",
                wire::s_from_ns(silent_ns)
            );
            tracing::warn!(member = %self.member, "{why}: reconnecting");
            (self.to_device)(DeviceCommand::Reconnect(why));
            // Down until the device side connects again.
            self.on_device(now_ns, DeviceEvent::Disconnected("no answer".into()));
        }
    }

    /// When the probe of a silent modem is due: `hang_ns` after it last spoke or was probed.
    fn next_probe_ns(&self) -> Option<u64> {
        (self.state == LinkState::Ready).then(|| {
            self.last_heard_ns
                .max(self.last_probe_ns)
                .saturating_add(self.hang_ns)
        })
    }

    /// A ready modem that has said nothing for `hang_ns` is asked something cheap: a hung modem
    /// behind a link that stays open (an AUV's, between pings it no longer hears) would otherwise go
    /// unnoticed, since nothing is asked of it. No answer in time fails the probe, after `hang_ns` of
    /// silence, so the gateway reconnects ([`Self::check_hung`]).
    fn probe_if_silent(&mut self, now_ns: u64) {
        if self.next_probe_ns().is_some_and(|t| now_ns >= t) {
            self.last_probe_ns = now_ns;
            tracing::debug!(member = %self.member, "the modem has been silent: probing it");
            if let Err(why) = self.driver.probe(now_ns) {
                tracing::debug!(member = %self.member, "probe not sent: {why}");
            }
            while let Some(bytes) = self.driver.poll_output() {
                (self.to_device)(DeviceCommand::Write(bytes));
            }
        }
    }

    /// Folds the driver's counters into the gateway's.
    fn fold_stats(&mut self) {
        let now = self.driver.stats();
        let before = self.driver_stats;
        let c = &mut self.counters;
        c.sent += now.sent - before.sent;
        c.unsent += (now.send_failures - before.send_failures)
            + (now.dropped_on_disconnect - before.dropped_on_disconnect);
        c.garbage += (now.garbage - before.garbage) + (now.bad_checksums - before.bad_checksums);
        c.bad_frames += now.bad_frames - before.bad_frames;
        c.modem_errors += now.modem_errors - before.modem_errors;
        c.reboots += now.reboots - before.reboots;
        self.driver_stats = now;
    }

    fn report(&mut self, now_ns: u64, out: &mut Outbox) {
        let link = ModemLink {
            header: Header {
                t_ns: now_ns,
                seq: self.link_seq,
            },
            modem: self.driver.kind().name().to_owned(),
            device: self.device.clone(),
            state: self.state,
            since_ns: self.since_ns.min(now_ns),
            counters: self.counters,
        };
        self.link_seq += 1;
        out.publish(self.link_key.clone(), &link);
        self.report_now = false;
        self.next_report_ns = now_ns + LINK_REPORT_EVERY_NS;
    }
}

impl Node for GatewayNode {
    type Input = GatewayInput;

    fn name(&self) -> &str {
        &self.member
    }

    fn subscriptions(&self) -> Vec<String> {
        vec![self.tx_key.clone()]
    }

    fn outputs(&self) -> Vec<String> {
        vec![self.rx_key.clone(), self.link_key.clone()]
    }

    fn decode(&self, key: &str, payload: &[u8]) -> Result<GatewayInput, Refusal> {
        if key != self.tx_key {
            return Err(Refusal::Unexpected(format!(
                "the gateway reads `{}` only",
                self.tx_key
            )));
        }
        decode_checked::<Transmit>(payload).map(GatewayInput::Transmit)
    }

    fn step(
        &mut self,
        now_ns: u64,
        inputs: Vec<GatewayInput>,
        out: &mut Outbox,
    ) -> Result<(), NodeError> {
        for input in inputs {
            match input {
                GatewayInput::Device(event) => self.on_device(now_ns, event),
                GatewayInput::Transmit(tx) => self.on_transmit(now_ns, &tx, out),
            }
        }
        self.driver.tick(now_ns);
        while let Some(bytes) = self.driver.poll_output() {
            (self.to_device)(DeviceCommand::Write(bytes));
        }
        while let Some(event) = self.driver.poll_event() {
            self.on_event(now_ns, event, out);
        }
        self.probe_if_silent(now_ns);
        self.fold_stats();
        if self.report_now || now_ns >= self.next_report_ns {
            self.report(now_ns, out);
        }
        Ok(())
    }

    fn next_event_ns(&self) -> Option<u64> {
        let report = if self.report_now {
            0
        } else {
            self.next_report_ns
        };
        Some(
            [self.driver.next_deadline_ns(), self.next_probe_ns()]
                .into_iter()
                .flatten()
                .fold(report, u64::min),
        )
    }

    fn digest(&self) -> u64 {
        Digest::new()
            .u64(self.receptions)
            .u64(self.counters.sent)
            .u64(self.counters.unsent)
            .value()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::{ModemKind, Received, Refused};
    use std::sync::{Arc, Mutex};
    use wire::acoustic::{BeaconPing, ErrorReport};

    /// What the scripted driver was asked, and what it is to report.
    #[derive(Default)]
    struct Script {
        requests: Vec<Transmission>,
        connected: u32,
        disconnected: u32,
        bytes: Vec<u8>,
        events: Vec<ModemEvent>,
        output: Vec<Vec<u8>>,
        refuse: Option<Refused>,
        stats: DriverStats,
        /// The addresses ranged to.
        ranges: Vec<u8>,
        /// When the gateway probed the modem.
        probes: Vec<u64>,
    }

    struct Scripted(Arc<Mutex<Script>>);

    impl ModemDriver for Scripted {
        fn kind(&self) -> ModemKind {
            ModemKind::MicroModem
        }
        fn max_payload(&self) -> usize {
            64
        }
        fn connected(&mut self, _: u64) {
            self.0.lock().unwrap().connected += 1;
        }
        fn disconnected(&mut self, _: u64) {
            self.0.lock().unwrap().disconnected += 1;
        }
        fn receive_bytes(&mut self, _: u64, bytes: &[u8]) {
            self.0.lock().unwrap().bytes.extend_from_slice(bytes);
        }
        fn transmit(&mut self, _: u64, tx: Transmission) -> Result<(), Refused> {
            let mut s = self.0.lock().unwrap();
            if let Some(r) = s.refuse.clone() {
                return Err(r);
            }
            s.requests.push(tx);
            Ok(())
        }
        fn range(&mut self, _: u64, dest: u8) -> Result<(), Refused> {
            let mut s = self.0.lock().unwrap();
            if let Some(r) = s.refuse.clone() {
                return Err(r);
            }
            s.ranges.push(dest);
            Ok(())
        }
        fn probe(&mut self, now: u64) -> Result<(), Refused> {
            self.0.lock().unwrap().probes.push(now);
            Ok(())
        }
        fn tick(&mut self, _: u64) {}
        fn next_deadline_ns(&self) -> Option<u64> {
            None
        }
        fn poll_output(&mut self) -> Option<Vec<u8>> {
            let mut s = self.0.lock().unwrap();
            (!s.output.is_empty()).then(|| s.output.remove(0))
        }
        fn poll_event(&mut self) -> Option<ModemEvent> {
            let mut s = self.0.lock().unwrap();
            (!s.events.is_empty()).then(|| s.events.remove(0))
        }
        fn stats(&self) -> DriverStats {
            self.0.lock().unwrap().stats
        }
    }

    /// What the node sent to the device.
    #[derive(Clone, Default)]
    struct Device(Arc<Mutex<Vec<DeviceCommand>>>);

    impl Device {
        fn try_recv(&self) -> Result<DeviceCommand, ()> {
            let mut sent = self.0.lock().unwrap();
            if sent.is_empty() {
                Err(())
            } else {
                Ok(sent.remove(0))
            }
        }
    }

    struct Rig {
        node: GatewayNode,
        script: Arc<Mutex<Script>>,
        device: Device,
    }

    fn rig(node: &str) -> Rig {
        let table = NodeTable::new(["auv1", "auv2"]).unwrap();
        let script = Arc::new(Mutex::new(Script::default()));
        let device = Device::default();
        let sink = device.clone();
        let node = GatewayNode::new(
            "m",
            &table,
            node,
            "tcp:127.0.0.1:9",
            Box::new(Scripted(script.clone())),
            Box::new(move |c| sink.0.lock().unwrap().push(c)),
            10_000_000_000,
        )
        .unwrap();
        Rig {
            node,
            script,
            device,
        }
    }

    fn step(rig: &mut Rig, now_ns: u64, inputs: Vec<GatewayInput>) -> Outbox {
        let mut out = Outbox::default();
        rig.node.step(now_ns, inputs, &mut out).unwrap();
        out
    }

    fn ping_frame(t_us: u64) -> Vec<u8> {
        wire::encode(&AcousticFrame::Ping(BeaconPing {
            beacon: 0,
            seq: 3,
            tx_time_us: t_us,
            position_cm: [100, 200],
            velocity_cm_s: [0, 150],
        }))
    }

    fn links(out: &Outbox) -> Vec<ModemLink> {
        out.publications
            .iter()
            .filter(|p| p.key.ends_with("/link"))
            .map(|p| wire::decode::<ModemLink>(&p.payload).unwrap())
            .collect()
    }

    #[test]
    fn pings_go_to_everyone_at_their_time_and_reports_to_the_beacon_at_once() {
        let mut beacon = rig("beacon");
        let tx = Transmit {
            header: Header {
                t_ns: 31_000_000_000,
                seq: 3,
            },
            from: 0,
            frame: ping_frame(31_000_000),
        };
        step(
            &mut beacon,
            30_002_000_000,
            vec![GatewayInput::Transmit(tx.clone())],
        );
        let requests = beacon.script.lock().unwrap().requests.clone();
        assert_eq!(
            requests,
            [Transmission {
                dest: BROADCAST,
                payload: tx.frame.clone(),
                timing: TxTiming::At(31_000_000_000),
                ack: false,
            }]
        );

        let mut auv = rig("auv2");
        let report = wire::encode(&AcousticFrame::Report(ErrorReport {
            auv: 2,
            seq: 0,
            time_us: 1,
            position_cm: [0, 0],
            minor_sigma_cm: 1,
            major_sigma_cm: 2,
            minor_axis_angle: 0,
        }));
        let tx = Transmit {
            header: Header { t_ns: 5, seq: 0 },
            from: 2,
            frame: report.clone(),
        };
        step(&mut auv, 10, vec![GatewayInput::Transmit(tx.clone())]);
        // A frame claiming another sender is refused (a bad input), and not sent.
        let out = step(
            &mut auv,
            11,
            vec![GatewayInput::Transmit(Transmit {
                from: 1,
                ..tx.clone()
            })],
        );
        let requests = auv.script.lock().unwrap().requests.clone();
        assert_eq!(requests.len(), 1);
        assert_eq!(requests[0].dest, BEACON_ADDRESS);
        assert_eq!(requests[0].timing, TxTiming::Now);
        assert_eq!(out.rejections.len(), 1);
        assert_eq!(auv.node.counters().unsent, 0);
        // A frame the modem cannot take is counted as unsent, not as a bad input.
        auv.script.lock().unwrap().refuse = Some(Refused::NotReady);
        let out = step(&mut auv, 12, vec![GatewayInput::Transmit(tx)]);
        assert!(out.rejections.is_empty());
        assert_eq!(auv.node.counters().unsent, 1);
    }

    #[test]
    fn a_range_request_makes_the_modem_range_and_its_answer_is_published_as_a_two_way_range() {
        let mut auv = rig("auv2");
        let request = |auv, beacon| Transmit {
            header: Header { t_ns: 5, seq: 0 },
            from: 2,
            frame: wire::encode(&AcousticFrame::RangeRequest(RangeRequest {
                auv,
                beacon,
                ping_seq: 3,
            })),
        };
        step(&mut auv, 10, vec![GatewayInput::Transmit(request(2, 0))]);
        assert_eq!(auv.script.lock().unwrap().ranges, [0]);
        assert!(
            auv.script.lock().unwrap().requests.is_empty(),
            "not sent as data"
        );
        // A range nobody asked for is not published; the one asked for is, from the beacon.
        auv.script.lock().unwrap().events = vec![
            ModemEvent::Range {
                dest: 1,
                one_way_s: 0.5,
            },
            ModemEvent::Range {
                dest: 0,
                one_way_s: 0.4123,
            },
        ];
        let out = step(&mut auv, 2_000_000_000, vec![]);
        let receptions: Vec<Reception> = out
            .publications
            .iter()
            .filter(|p| p.key == "navstack/m/acoustic/rx/auv2")
            .map(|p| wire::decode(&p.payload).unwrap())
            .collect();
        assert_eq!(receptions.len(), 1);
        assert_eq!(
            (receptions[0].from, receptions[0].arrival_ns),
            (0, 2_000_000_000)
        );
        assert_eq!(
            wire::decode::<AcousticFrame>(&receptions[0].frame).unwrap(),
            AcousticFrame::Range(TwoWayRange {
                auv: 2,
                beacon: 0,
                ping_seq: 3,
                travel_time_ns: 412_300_000,
            })
        );
        // Only once: a second answer finds no request waiting.
        auv.script.lock().unwrap().events = vec![ModemEvent::Range {
            dest: 0,
            one_way_s: 0.4123,
        }];
        assert!(step(&mut auv, 2_100_000_000, vec![])
            .publications
            .iter()
            .all(|p| p.key.ends_with("/link")));
        // Another AUV's request is a bad input; one the modem cannot start is counted as unsent.
        let out = step(
            &mut auv,
            3_000_000_000,
            vec![GatewayInput::Transmit(request(1, 0))],
        );
        assert_eq!(out.rejections.len(), 1);
        auv.script.lock().unwrap().refuse = Some(Refused::NotReady);
        let out = step(
            &mut auv,
            3_100_000_000,
            vec![GatewayInput::Transmit(request(2, 0))],
        );
        assert!(out.rejections.is_empty());
        assert_eq!(auv.node.counters().unsent, 1);
        assert_eq!(auv.script.lock().unwrap().ranges, [0]);
    }

    #[test]
    fn heard_frames_are_published_with_their_arrival_and_pings_without_one_are_counted() {
        let mut auv = rig("auv1");
        let heard = |arrival_ns, payload: Vec<u8>| {
            ModemEvent::Received(Received {
                src: 0,
                dest: BROADCAST,
                payload,
                arrival_ns,
                reported_ns: 31_500_000_000,
            })
        };
        auv.script.lock().unwrap().events = vec![
            heard(Some(31_200_000_000), ping_frame(31_000_000)),
            heard(None, ping_frame(41_000_000)),
        ];
        let out = step(&mut auv, 31_500_000_000, vec![]);
        let receptions: Vec<Reception> = out
            .publications
            .iter()
            .filter(|p| p.key == "navstack/m/acoustic/rx/auv1")
            .map(|p| wire::decode(&p.payload).unwrap())
            .collect();
        assert_eq!(receptions.len(), 1);
        assert_eq!(receptions[0].arrival_ns, 31_200_000_000);
        assert_eq!(receptions[0].header.t_ns, 31_500_000_000);
        assert_eq!(receptions[0].from, 0);
        assert_eq!(receptions[0].frame, ping_frame(31_000_000));
        assert_eq!(auv.node.counters().received, 1);
        assert_eq!(auv.node.counters().pings_without_arrival, 1);
    }

    #[test]
    fn the_link_is_reported_as_it_changes_and_bytes_flow_both_ways() {
        let mut b = rig("beacon");
        let out = step(&mut b, 0, vec![]);
        assert_eq!(links(&out)[0].state, LinkState::Down);
        b.script.lock().unwrap().output = vec![b"$CCCFG,SRC,1\r\n".to_vec()];
        let out = step(
            &mut b,
            1_000,
            vec![GatewayInput::Device(DeviceEvent::Connected)],
        );
        assert_eq!(links(&out)[0].state, LinkState::Configuring);
        assert_eq!(
            b.device.try_recv().unwrap(),
            DeviceCommand::Write(b"$CCCFG,SRC,1\r\n".to_vec())
        );
        b.script.lock().unwrap().events = vec![ModemEvent::Ready];
        let out = step(
            &mut b,
            2_000,
            vec![GatewayInput::Device(DeviceEvent::Bytes(b"$CACFG".to_vec()))],
        );
        let link = &links(&out)[0];
        assert_eq!((link.state, link.since_ns), (LinkState::Ready, 2_000));
        assert_eq!(b.script.lock().unwrap().bytes, b"$CACFG");
        // Nothing changes: the next report comes LINK_REPORT_EVERY_NS later.
        assert!(links(&step(&mut b, 3_000, vec![])).is_empty());
        assert_eq!(b.node.next_event_ns(), Some(2_000 + LINK_REPORT_EVERY_NS));
        let out = step(
            &mut b,
            4_000,
            vec![GatewayInput::Device(DeviceEvent::Disconnected(
                "reset".into(),
            ))],
        );
        let link = &links(&out)[0];
        assert_eq!(link.state, LinkState::Down);
        assert_eq!((link.counters.connects, link.counters.disconnects), (1, 1));
        assert_eq!(b.script.lock().unwrap().disconnected, 1);
    }

    #[test]
    fn a_request_failing_after_a_long_silence_makes_the_gateway_reconnect() {
        let mut b = rig("beacon");
        step(
            &mut b,
            0,
            vec![GatewayInput::Device(DeviceEvent::Connected)],
        );
        let failed = || ModemEvent::Failed {
            dest: BROADCAST,
            reason: "no $CADRQ".into(),
        };
        // A failure soon after the modem spoke: the link is kept.
        b.script.lock().unwrap().events = vec![failed()];
        step(&mut b, 5_000_000_000, vec![]);
        assert!(b.device.try_recv().is_err());
        assert_ne!(b.node.state(), LinkState::Down);
        // 10 s of silence, then a failure: reconnect.
        b.script.lock().unwrap().events = vec![failed()];
        step(&mut b, 10_000_000_000, vec![]);
        assert!(matches!(
            b.device.try_recv(),
            Ok(DeviceCommand::Reconnect(_))
        ));
        assert_eq!(b.node.state(), LinkState::Down);
    }

    #[test]
    fn a_ready_modem_silent_for_the_hang_time_is_probed_and_reconnected_if_it_stays_silent() {
        let mut auv = rig("auv1");
        step(
            &mut auv,
            0,
            vec![GatewayInput::Device(DeviceEvent::Connected)],
        );
        auv.script.lock().unwrap().events = vec![ModemEvent::Ready];
        step(&mut auv, 1_000_000_000, vec![]);
        assert_eq!(auv.node.state(), LinkState::Ready);
        // The modem spoke at 0 (the connection) and at 3 s: the probe is due at 13 s, not before.
        step(
            &mut auv,
            3_000_000_000,
            vec![GatewayInput::Device(DeviceEvent::Bytes(
                b"$CAXST\r\n".to_vec(),
            ))],
        );
        step(&mut auv, 12_999_999_999, vec![]);
        assert!(auv.script.lock().unwrap().probes.is_empty());
        assert_eq!(auv.node.next_event_ns(), Some(13_000_000_000));
        step(&mut auv, 13_000_000_000, vec![]);
        assert_eq!(auv.script.lock().unwrap().probes, [13_000_000_000]);
        // Once per hang time, however often the gateway steps.
        step(&mut auv, 14_000_000_000, vec![]);
        assert_eq!(auv.script.lock().unwrap().probes.len(), 1);
        // The probe goes unanswered (the driver's timeout): 15 s of silence, so reconnect.
        auv.script.lock().unwrap().events = vec![ModemEvent::ModemError(
            "no answer to $CCCFQ,SRC in time".into(),
        )];
        step(&mut auv, 18_000_000_000, vec![]);
        assert!(matches!(
            auv.device.try_recv(),
            Ok(DeviceCommand::Reconnect(_))
        ));
        assert_eq!(auv.node.state(), LinkState::Down);
        // Down: nothing to probe.
        step(&mut auv, 40_000_000_000, vec![]);
        assert_eq!(auv.script.lock().unwrap().probes.len(), 1);
    }

    #[test]
    fn driver_counters_fold_into_the_gateways() {
        let mut b = rig("beacon");
        b.script.lock().unwrap().stats = DriverStats {
            garbage: 2,
            bad_checksums: 1,
            send_failures: 1,
            dropped_on_disconnect: 2,
            sent: 4,
            reboots: 1,
            ..DriverStats::default()
        };
        step(&mut b, 0, vec![]);
        b.script.lock().unwrap().stats.sent = 6;
        step(&mut b, 1, vec![]);
        let c = b.node.counters();
        assert_eq!((c.garbage, c.unsent, c.sent, c.reboots), (3, 3, 6, 1));
    }

    #[test]
    fn with_several_auvs_one_replies_to_each_ping_in_turn() {
        let mut auv2 = rig("auv2");
        let heard = |seq: u16| {
            let mut frame = ping_frame(1);
            if let Ok(AcousticFrame::Ping(mut p)) = wire::decode::<AcousticFrame>(&frame) {
                p.seq = seq;
                frame = wire::encode(&AcousticFrame::Ping(p));
            }
            ModemEvent::Received(Received {
                src: 0,
                dest: BROADCAST,
                payload: frame,
                arrival_ns: Some(1),
                reported_ns: 2,
            })
        };
        let report = Transmit {
            header: Header { t_ns: 5, seq: 0 },
            from: 2,
            frame: vec![1, 2, 3],
        };
        // auv2 is the second of two AUVs: it answers odd pings.
        for (seq, sends) in [(3, true), (4, false), (5, true)] {
            auv2.script.lock().unwrap().events = vec![heard(seq)];
            step(&mut auv2, 10, vec![]);
            let before = auv2.script.lock().unwrap().requests.len();
            let out = step(&mut auv2, 11, vec![GatewayInput::Transmit(report.clone())]);
            let after = auv2.script.lock().unwrap().requests.len();
            assert_eq!(after - before, usize::from(sends), "ping {seq}");
            assert!(out.rejections.is_empty());
        }
        assert_eq!(auv2.node.counters().reports_not_our_turn, 1);
    }
}
