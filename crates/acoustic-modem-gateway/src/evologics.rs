//! EvoLogics S2C driver: the AT command set of the S2C guide (firmware 1.7), as a sans-IO state machine.
//!
//! # Modes and framing
//!
//! [`EvoMode::Command`]: the driver writes `AT...` lines and reads `\r\n` lines. [`EvoMode::Data`]: it
//! writes each command as a Time Independent Escape Sequence, `+++AT...`, and reads Back Escape
//! Sequences, `+++<command>:<len>:<body>\r\n` for replies and `+++AT:<len>:<body>\r\n` for notifications,
//! taking exactly `<len>` body bytes; any other byte is burst data (the driver sends none), skipped and
//! counted once per run in [`DriverStats::garbage`]. Received messages carry binary data as their last
//! field, so a command-mode `RECVIM`/`RECVIMS`/`RECVPBM` line is cut by its length field, not at the first
//! newline. Both readers accept `\r\n` or `\n` and any chunking; input is bounded (a received message claiming
//! more than 64 data bytes, or any record more than 2048, is garbage) and resynchronised at the next line (command mode) or `+++AT` (data mode).
//!
//! What the driver writes ends with `\n`, the S2C's default for its TCP interface; serial interfaces
//! default to `\r`: choose with [`EvoLogicsDriver::with_line_ending`].
//!
//! # Addresses
//!
//! An S2C's address is 1..=Highest Address (`AT!AL` refuses 0, and destination 0 is reserved), while the
//! node table gives the beacon 0. So the driver adds an offset (default
//! [`DEFAULT_ADDRESS_OFFSET`] = 1) on the wire: node `n` is S2C address `n + 1`, broadcast stays 255.
//! All events use node addresses. [`EvoLogicsDriver::with_address_offset`]`(0)` makes the mapping the
//! identity. Every modem of a network must have the same Highest Address (`AT!AM`, default 14), at least
//! the largest S2C address used; [`EvoLogicsDriver::with_highest_address`] has the driver set it.
//!
//! # Configuration, on every [`ModemDriver::connected`]
//!
//! One command at a time, each awaiting `OK` (or `[*]OK`: accepted, applied once the acoustic link is
//! idle, which it is between instant messages) for [`DriverConfig::command_timeout_ns`], re-sent up to
//! [`CONFIG_ATTEMPTS`] times:
//!
//! 1. `AT@ZX1`: extended notifications. Needed: only they report `SENDEND` (the transmit time of a
//!    synchronous message, and the end of an unacknowledged one) and `PHYON`.
//! 2. `AT!AM<n>`, only if [`EvoLogicsDriver::with_highest_address`] was given.
//! 3. `AT!AL<address + offset>`: the local address.
//! 4. `AT!CA<m/s>`: the sound speed, rounded (the modem takes 1300..=1700). Not needed by this driver
//!    (it reports times, not distances), so an `ERROR` is reported as a [`ModemEvent::ModemError`] and
//!    configuration goes on.
//! 5. `AT?CLOCK`: the System Clock, a 32-bit µs counter (guide 5.9.16). Its value is taken to be the
//!    counter at the midpoint of the mission times the query was written and answered; that fixes the
//!    offset between the two clocks (see below). It is read [`DEFAULT_CLOCK_READINGS`] times in a row,
//!    and the reading with the shortest round trip is kept: the host's latency (a busy machine, a
//!    scheduler's delay) only lengthens a round trip, and shifts its midpoint by half its asymmetry. If it fails, the driver is still [`ModemEvent::Ready`]
//!    but refuses [`TxTiming::At`] and reports `arrival_ns: None`.
//!
//! Then [`ModemEvent::Ready`]. An `ERROR`/`BUSY` to a needed step, or no answer after the attempts,
//! emits a [`ModemEvent::ModemError`] and the whole dialogue starts again after `command_timeout_ns`.
//! Settings are not stored (`AT&W`) and the device is not reset (`ATZ0` restarts it and closes TCP).
//! In command mode the modem must already be in command mode (the driver does not send escapes).
//!
//! # Transmissions
//!
//! The S2C does not queue instant messages: a new one cancels the one awaiting its acknowledgement or
//! its scheduled time. So the driver keeps the FIFO ([`QUEUE_LIMIT`] waiting) and hands the modem the
//! next request only when the previous one is over:
//!
//! - [`TxTiming::Now`], no ack: `AT*SENDIM,<len>,<dst>,noack,<data>` → `OK` → `SENDEND,<dst>,im,<ts>,<µs>`
//!   → [`ModemEvent::Sent`]. (With [`EvoLogicsDriver::with_ims_for_noack`]:
//!   `AT*SENDIMS,<len>,<dst>,,<data>`, so that receivers get a `RECVIMS` with a timestamp.)
//! - [`TxTiming::Now`] with ack (unicast; a broadcast is always sent `noack`, the modem refuses `ack`):
//!   `AT*SENDIM,...,ack,...` → `OK` → `SENDEND` ([`ModemEvent::Sent`]) → `DELIVEREDIM,<dst>`
//!   ([`ModemEvent::Delivered`]) or `FAILEDIM,<dst>` ([`ModemEvent::Failed`]).
//! - [`TxTiming::At`]`(t)`: `AT*SENDIMS,<len>,<dst>,<counter at t>,<data>` → `OK` → `SENDEND,<dst>,ims,<ts>,
//!   <µs>` ([`ModemEvent::Sent`] with `tx_ns` = `ts` on the mission clock) or `EXPIREDIMS,<dst>`
//!   ([`ModemEvent::Failed`]). A request more than [`SCHEDULE_HORIZON_NS`] ahead waits in the queue until
//!   it is that close; one whose time has passed fails without being sent.
//!
//! `ERROR ...`, `BUSY ...`, `EXPIREDIMS`, `CANCELEDIM(S)`, `FAILEDIM`, `ERROR EFAULT|OVERLOAD` during a
//! transmission, or no answer/report within `command_timeout_ns` (restarted at each `SENDEND`, as the
//! modem retries unacknowledged messages), give one [`ModemEvent::Failed`] with the modem's words,
//! counted in [`DriverStats::send_failures`].
//!
//! # Two-way ranging
//!
//! [`ModemDriver::range`] sends [`RANGE_PING`] acknowledged (`AT*SENDIM,4,<dst>,ack,...`); on
//! `DELIVEREDIM` it asks `AT?T`, whose answer is the one-way propagation time in µs (the guide's text says
//! ms, its examples and every driver use µs), giving [`ModemEvent::Range`] (no `Sent`/`Delivered`).
//! A receiving driver drops an acknowledged [`RANGE_PING`]: its modem answers by itself.
//!
//! # Times
//!
//! `SENDEND`'s timestamp is the System Clock at the start of transmission (for a scheduled message it
//! equals the requested one, guide 5.5.2). `RECVIMS`'s is the counter at the start of reception (guide
//! 5.5.7), which is the first arrival [`Received::arrival_ns`] wants, so no duration is subtracted
//! (EVINS computes its ranges the same way: `RECVIMS` timestamp − `SENDEND` timestamp). A `RECVIM` has
//! no timestamp: `arrival_ns` is `None`. The counter is placed on the mission clock with the offset from
//! `AT?CLOCK`, at its occurrence nearest the time the driver learns of it (so the 71.6-min wrap is
//! handled); the offset is read again (the same round of readings) every [`DEFAULT_CLOCK_RESYNC_NS`] while idle (modem crystals drift
//! by tens of ppm), see [`EvoLogicsDriver::with_clock_resync`].
//!
//! # Other notifications
//!
//! `RECVIM`/`RECVIMS`/`RECVPBM` (firmware 1.7 field order, and 1.6's `RECVIM`/`RECVPBM` order, told
//! apart by the length field) addressed to this node or broadcast become [`ModemEvent::Received`]; those
//! for others (promiscuous mode) are ignored. `RECVFAILED` counts [`DriverStats::bad_frames`]. `PHYON`
//! means the physical layer restarted, which resets the System Clock and, after a device reset, the
//! settings: the driver reports [`ModemEvent::Rebooted`], fails the message in progress and configures
//! again. `SENDSTART`, `RECVSTART`, `RECVEND`, `PHYOFF`, `USBL*`, `BITRATE`, `SRCLEVEL`, `RECV` (burst
//! data) and the like are ignored. Anything else unexpected counts [`DriverStats::garbage`]; every `ERROR`
//! counts [`DriverStats::modem_errors`].

mod clock;
mod framing;
mod records;

use std::collections::VecDeque;

use crate::driver::{
    DriverConfig, DriverStats, ModemDriver, ModemEvent, ModemKind, Received, Refused, Transmission,
    TxTiming, BROADCAST,
};
use clock::ClockAnchor;
use framing::{Frame, Framer};
use records::{Notice, RecvFrame, Reply};

/// The most bytes one instant message carries (`AT*SENDIM`, `AT*SENDIMS`).
pub const MAX_PAYLOAD: usize = 64;
/// How many requests may wait behind the one in progress.
pub const QUEUE_LIMIT: usize = 16;
/// How many times a configuration command is sent before configuration fails.
pub const CONFIG_ATTEMPTS: u32 = 3;
/// Node address + this = S2C address, unless changed with [`EvoLogicsDriver::with_address_offset`].
pub const DEFAULT_ADDRESS_OFFSET: u8 = 1;
/// How often (ns) the System Clock is read again while idle, by default.
pub const DEFAULT_CLOCK_RESYNC_NS: u64 = 60_000_000_000;

/// How many `AT?CLOCK` readings are taken in a row, each time the clock is read: the one answered
/// soonest fixes the offset (the least host latency, which would otherwise shift every timestamp by
/// half its asymmetry; see [`EvoLogicsDriver::with_clock_readings`]).
pub const DEFAULT_CLOCK_READINGS: usize = 4;
/// A [`TxTiming::At`] request is handed to the modem at most this long (ns) before its time.
pub const SCHEDULE_HORIZON_NS: u64 = 30_000_000_000;
/// The payload of a two-way ranging message.
pub const RANGE_PING: &[u8] = b"\0RNG";

/// How the driver talks to the modem.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EvoMode {
    /// Plain `AT...` commands and reply lines: the modem is in command mode.
    Command,
    /// `+++AT...` commands and `+++...:<len>:...` replies and notifications, between burst data: the
    /// modem is in data mode (the S2C's default, and what it restarts in).
    Data,
}

/// What ends each command the driver writes (replies always end `\r\n`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum LineEnding {
    /// `\n`: the S2C's Ethernet (TCP) default.
    Lf,
    /// `\r`: the S2C's RS-232 default.
    Cr,
}

impl LineEnding {
    fn bytes(self) -> &'static [u8] {
        match self {
            LineEnding::Lf => b"\n",
            LineEnding::Cr => b"\r",
        }
    }
}

/// Whether the link is up and the modem configured.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Link {
    Down,
    Configuring,
    Ready,
}

/// One step of the configuration dialogue.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Step {
    ExtendedNotifications,
    HighestAddress(u8),
    LocalAddress(u8),
    SoundSpeed(u32),
    Clock,
}

impl Step {
    fn command(self) -> String {
        match self {
            Step::ExtendedNotifications => "AT@ZX1".to_string(),
            Step::HighestAddress(n) => format!("AT!AM{n}"),
            Step::LocalAddress(n) => format!("AT!AL{n}"),
            Step::SoundSpeed(c) => format!("AT!CA{c}"),
            Step::Clock => "AT?CLOCK".to_string(),
        }
    }

    /// Configuration fails without it.
    fn needed(self) -> bool {
        !matches!(self, Step::SoundSpeed(_) | Step::Clock)
    }
}

/// What a request asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum JobKind {
    Transmit,
    Range,
}

/// A queued request.
#[derive(Clone, Debug)]
struct Job {
    kind: JobKind,
    /// Node address.
    dest: u8,
    /// S2C address.
    wire_dest: u8,
    payload: Vec<u8>,
    timing: TxTiming,
    /// Acknowledged (unicast only).
    ack: bool,
}

/// What the command awaiting an answer is for.
#[derive(Debug)]
enum Purpose {
    Configure { step: usize },
    ClockSync,
    Send(Job),
    RangeTime { dest: u8 },
}

/// The command awaiting the modem's answer.
#[derive(Debug)]
struct Pending {
    /// The command without its data, for matching reply heads and for messages.
    text: String,
    /// The bytes written (to send again).
    bytes: Vec<u8>,
    purpose: Purpose,
    sent_ns: u64,
    deadline_ns: u64,
    attempts: u32,
}

/// A reply that answers the pending command.
#[derive(Debug)]
enum Answer {
    /// `OK` / `[*]OK`.
    Ok,
    /// A requested number.
    Number(u64),
    /// `ERROR ...` / `BUSY ...`, the modem's words.
    Refused(String),
}

/// How far an accepted transmission has got.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    AwaitSendEnd,
    AwaitAck,
}

/// A transmission the modem accepted, awaiting its reports.
#[derive(Debug)]
struct Active {
    job: Job,
    phase: Phase,
    sent_reported: bool,
    deadline_ns: u64,
}

/// The EvoLogics S2C protocol driver (see the module documentation for the dialogue).
#[derive(Debug)]
pub struct EvoLogicsDriver {
    config: DriverConfig,
    mode: EvoMode,
    line_ending: LineEnding,
    address_offset: u8,
    highest_address: Option<u8>,
    ims_for_noack: bool,
    clock_resync_ns: Option<u64>,
    clock_readings: usize,

    link: Link,
    framer: Framer,
    steps: Vec<Step>,
    pending: Option<Pending>,
    active: Option<Active>,
    queue: VecDeque<Job>,
    clock: Option<ClockAnchor>,
    /// The readings of the clock taken so far in this round: (round trip, anchor at its midpoint).
    readings: Vec<(u64, ClockAnchor)>,
    next_clock_sync_ns: Option<u64>,
    reconfigure_at_ns: Option<u64>,
    outputs: VecDeque<Vec<u8>>,
    events: VecDeque<ModemEvent>,
    stats: DriverStats,
}

impl EvoLogicsDriver {
    /// A driver for a modem in `mode`, writing `\n` line ends, node address + 1 on the wire, reading the
    /// clock every minute; it waits for [`ModemDriver::connected`].
    pub fn new(config: DriverConfig, mode: EvoMode) -> Self {
        EvoLogicsDriver {
            config,
            mode,
            line_ending: LineEnding::Lf,
            address_offset: DEFAULT_ADDRESS_OFFSET,
            highest_address: None,
            ims_for_noack: false,
            clock_resync_ns: Some(DEFAULT_CLOCK_RESYNC_NS),
            clock_readings: DEFAULT_CLOCK_READINGS,
            link: Link::Down,
            framer: Framer::new(mode == EvoMode::Data),
            steps: Vec::new(),
            pending: None,
            active: None,
            queue: VecDeque::new(),
            clock: None,
            readings: Vec::new(),
            next_clock_sync_ns: None,
            reconfigure_at_ns: None,
            outputs: VecDeque::new(),
            events: VecDeque::new(),
            stats: DriverStats::default(),
        }
    }

    /// End written commands with `ending` (`\r` for the S2C's serial interface).
    pub fn with_line_ending(mut self, ending: LineEnding) -> Self {
        self.line_ending = ending;
        self
    }

    /// Node address `n` is S2C address `n + offset` (broadcast stays 255). 0 makes them the same.
    pub fn with_address_offset(mut self, offset: u8) -> Self {
        self.address_offset = offset;
        self
    }

    /// Set the modem's Highest Address (`AT!AM`: 2, 6, 14, 30, 62, 126 or 254) when configuring.
    pub fn with_highest_address(mut self, highest: u8) -> Self {
        self.highest_address = Some(highest);
        self
    }

    /// Send unacknowledged [`TxTiming::Now`] messages as synchronous ones with no time
    /// (`AT*SENDIMS,<len>,<dst>,,<data>`), so that receivers learn their time of arrival.
    pub fn with_ims_for_noack(mut self, ims: bool) -> Self {
        self.ims_for_noack = ims;
        self
    }

    /// Read the System Clock again this often (ns) while idle, or never after configuration (`None`).
    pub fn with_clock_resync(mut self, every_ns: Option<u64>) -> Self {
        self.clock_resync_ns = every_ns;
        self
    }

    /// Reads the clock `n` times in a row (at least once; default [`DEFAULT_CLOCK_READINGS`]) each
    /// time it reads it, and takes the offset from the reading with the shortest round trip (the
    /// least delayed by the host, as NTP does).
    pub fn with_clock_readings(mut self, n: usize) -> Self {
        self.clock_readings = n.max(1);
        self
    }

    /// The mode the driver speaks.
    pub fn mode(&self) -> EvoMode {
        self.mode
    }

    /// The S2C address of node `node` on the wire (255 for [`BROADCAST`]), if it has one.
    pub fn modem_address(&self, node: u8) -> Option<u8> {
        if node == BROADCAST {
            return Some(BROADCAST);
        }
        node.checked_add(self.address_offset)
            .filter(|&a| a != 0 && a < BROADCAST)
    }

    /// The node of S2C address `wire`, if any.
    fn node_address(&self, wire: u8) -> Option<u8> {
        if wire == BROADCAST {
            return Some(BROADCAST);
        }
        wire.checked_sub(self.address_offset)
    }

    /// This modem's own S2C address.
    fn own_wire_address(&self) -> Option<u8> {
        if self.config.address == BROADCAST {
            return None;
        }
        self.modem_address(self.config.address)
    }

    // ----- output -----

    /// `command` (and binary `data`) as the modem wants it in this mode.
    fn encode(&self, command: &str, data: &[u8]) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(command.len() + data.len() + 4);
        if self.mode == EvoMode::Data {
            bytes.extend_from_slice(b"+++");
        }
        bytes.extend_from_slice(command.as_bytes());
        bytes.extend_from_slice(data);
        bytes.extend_from_slice(self.line_ending.bytes());
        bytes
    }

    /// Write a command and await its answer.
    fn send_command(&mut self, now_ns: u64, text: String, data: &[u8], purpose: Purpose) {
        let bytes = self.encode(&text, data);
        self.outputs.push_back(bytes.clone());
        self.pending = Some(Pending {
            text: text.trim_end_matches(',').to_string(),
            bytes,
            purpose,
            sent_ns: now_ns,
            deadline_ns: now_ns.saturating_add(self.config.command_timeout_ns),
            attempts: 1,
        });
    }

    fn event(&mut self, event: ModemEvent) {
        self.events.push_back(event);
    }

    fn timeout_text(&self) -> String {
        format!("{} ms", self.config.command_timeout_ns / 1_000_000)
    }

    // ----- configuration -----

    fn start_configuration(&mut self, now_ns: u64) {
        self.link = Link::Configuring;
        self.reconfigure_at_ns = None;
        self.next_clock_sync_ns = None;
        self.clock = None;
        self.readings.clear();
        self.pending = None;
        let Some(own) = self.own_wire_address() else {
            // Permanent: no point in trying again.
            self.event(ModemEvent::ModemError(format!(
                "configuration failed: node address {} has no S2C address with offset {}",
                self.config.address, self.address_offset
            )));
            return;
        };
        let mut steps = vec![Step::ExtendedNotifications];
        steps.extend(self.highest_address.map(Step::HighestAddress));
        steps.push(Step::LocalAddress(own));
        let speed = self.config.sound_speed_mps.round();
        if speed.is_finite() && speed >= 1.0 && speed <= f64::from(u32::MAX) {
            steps.push(Step::SoundSpeed(speed as u32));
        }
        steps.push(Step::Clock);
        self.steps = steps;
        self.send_step(now_ns, 0);
    }

    fn send_step(&mut self, now_ns: u64, step: usize) {
        match self.steps.get(step) {
            Some(s) => {
                let text = s.command();
                self.send_command(now_ns, text, &[], Purpose::Configure { step });
            }
            None => {
                self.link = Link::Ready;
                self.event(ModemEvent::Ready);
                self.pump(now_ns);
            }
        }
    }

    fn configuration_failed(&mut self, now_ns: u64, message: String) {
        self.event(ModemEvent::ModemError(message));
        self.pending = None;
        self.link = Link::Configuring;
        self.reconfigure_at_ns = Some(now_ns.saturating_add(self.config.command_timeout_ns));
    }

    fn on_config_answer(&mut self, now_ns: u64, step: usize, pending: &Pending, answer: Answer) {
        let Some(&s) = self.steps.get(step) else {
            return;
        };
        match answer {
            Answer::Refused(e) => {
                let message = format!("{}: {e}", pending.text);
                self.step_failed(now_ns, s, step, message);
            }
            Answer::Number(n) => match u32::try_from(n) {
                Ok(counter) => {
                    let next = if self.clock_reading(pending.sent_ns, now_ns, counter) {
                        step + 1
                    } else {
                        step
                    };
                    self.send_step(now_ns, next);
                }
                Err(_) => {
                    let message = format!("{}: {n} is not a 32-bit counter", pending.text);
                    self.step_failed(now_ns, s, step, message);
                }
            },
            Answer::Ok => self.send_step(now_ns, step + 1),
        }
    }

    /// A configuration step got an error or no answer.
    fn step_failed(&mut self, now_ns: u64, s: Step, step: usize, message: String) {
        if s.needed() {
            self.configuration_failed(now_ns, format!("configuration failed: {message}"));
        } else {
            self.event(ModemEvent::ModemError(message));
            if s == Step::Clock {
                self.readings.clear();
                self.next_clock_sync_ns = self.resync_time(now_ns);
            }
            self.send_step(now_ns, step + 1);
        }
    }

    // ----- clock -----

    /// The query written at `sent_ns` was answered at `now_ns` with `counter`. True once the round's
    /// readings are all in: the offset is then set from the one with the shortest round trip.
    fn clock_reading(&mut self, sent_ns: u64, now_ns: u64, counter: u32) -> bool {
        let round_trip_ns = now_ns.saturating_sub(sent_ns);
        let midpoint = sent_ns + round_trip_ns / 2;
        self.readings
            .push((round_trip_ns, ClockAnchor::new(midpoint, counter)));
        if self.readings.len() < self.clock_readings {
            return false;
        }
        // The first of the shortest: readings come in time order.
        self.clock = self
            .readings
            .iter()
            .min_by_key(|(round_trip_ns, _)| *round_trip_ns)
            .map(|&(_, anchor)| anchor);
        self.readings.clear();
        self.next_clock_sync_ns = self.resync_time(now_ns);
        true
    }

    fn resync_time(&self, now_ns: u64) -> Option<u64> {
        self.clock_resync_ns
            .map(|every| now_ns.saturating_add(every))
    }

    fn mission_time(&self, counter: u32, now_ns: u64) -> Option<u64> {
        self.clock.and_then(|c| c.mission_time_of(counter, now_ns))
    }

    // ----- requests -----

    /// Refusals common to transmissions and ranges.
    fn check_ready(&self) -> Result<(), Refused> {
        if self.link != Link::Ready {
            return Err(Refused::NotReady);
        }
        Ok(())
    }

    fn check_queue(&self) -> Result<(), Refused> {
        if self.queue.len() >= QUEUE_LIMIT {
            return Err(Refused::QueueFull(self.queue.len()));
        }
        Ok(())
    }

    fn wire_dest(&self, dest: u8) -> Result<u8, Refused> {
        self.modem_address(dest).ok_or_else(|| {
            Refused::Unsupported(format!(
                "node {dest} has no S2C address (1..=254) with offset {}",
                self.address_offset
            ))
        })
    }

    /// Hand the modem the next request, if it is free.
    fn pump(&mut self, now_ns: u64) {
        while self.link == Link::Ready && self.pending.is_none() && self.active.is_none() {
            if self.next_clock_sync_ns.is_some_and(|t| now_ns >= t) {
                self.next_clock_sync_ns = None;
                self.send_command(now_ns, "AT?CLOCK".to_string(), &[], Purpose::ClockSync);
                return;
            }
            let Some(job) = self.queue.front() else {
                return;
            };
            if let TxTiming::At(t) = job.timing {
                if t > now_ns.saturating_add(SCHEDULE_HORIZON_NS) {
                    return;
                }
            }
            let Some(job) = self.queue.pop_front() else {
                return;
            };
            self.dispatch(now_ns, job);
        }
    }

    /// Write the command for `job`, or fail it if it cannot go.
    fn dispatch(&mut self, now_ns: u64, job: Job) {
        let len = job.payload.len();
        let dst = job.wire_dest;
        let text = match (job.kind, job.timing) {
            (JobKind::Range, _) => format!("AT*SENDIM,{len},{dst},ack,"),
            (JobKind::Transmit, TxTiming::At(t)) => {
                if t < now_ns {
                    self.fail(job, "the transmit time has passed".to_string());
                    return;
                }
                let Some(clock) = self.clock else {
                    self.fail(job, "the modem clock offset is unknown".to_string());
                    return;
                };
                format!("AT*SENDIMS,{len},{dst},{},", clock.counter_at(t))
            }
            (JobKind::Transmit, TxTiming::Now) if job.ack => {
                format!("AT*SENDIM,{len},{dst},ack,")
            }
            (JobKind::Transmit, TxTiming::Now) if self.ims_for_noack => {
                format!("AT*SENDIMS,{len},{dst},,")
            }
            (JobKind::Transmit, TxTiming::Now) => format!("AT*SENDIM,{len},{dst},noack,"),
        };
        let payload = job.payload.clone();
        self.send_command(now_ns, text, &payload, Purpose::Send(job));
    }

    /// `job` is over without success.
    fn fail(&mut self, job: Job, reason: String) {
        self.stats.send_failures += 1;
        self.event(ModemEvent::Failed {
            dest: job.dest,
            reason,
        });
    }

    fn on_send_answer(&mut self, now_ns: u64, job: Job, answer: Answer) {
        if let Answer::Refused(e) = answer {
            self.fail(job, e);
            self.pump(now_ns);
            return;
        }
        let start = match job.timing {
            TxTiming::At(t) if job.kind == JobKind::Transmit => t.max(now_ns),
            _ => now_ns,
        };
        self.active = Some(Active {
            job,
            phase: Phase::AwaitSendEnd,
            sent_reported: false,
            deadline_ns: start.saturating_add(self.config.command_timeout_ns),
        });
    }

    fn on_range_answer(&mut self, now_ns: u64, dest: u8, pending: &Pending, answer: Answer) {
        match answer {
            Answer::Number(us) if us > 0 => self.event(ModemEvent::Range {
                dest,
                one_way_s: us as f64 / 1e6,
            }),
            Answer::Refused(e) => self.range_failed(dest, format!("{}: {e}", pending.text)),
            _ => self.range_failed(dest, format!("{}: no propagation time", pending.text)),
        }
        self.pump(now_ns);
    }

    fn range_failed(&mut self, dest: u8, reason: String) {
        self.stats.send_failures += 1;
        self.event(ModemEvent::Failed { dest, reason });
    }

    fn on_clock_answer(&mut self, now_ns: u64, pending: &Pending, answer: Answer) {
        match answer {
            Answer::Number(n) if n <= u64::from(u32::MAX) => {
                if !self.clock_reading(pending.sent_ns, now_ns, n as u32) {
                    // The next reading of the round, before anything else.
                    self.send_command(now_ns, "AT?CLOCK".to_string(), &[], Purpose::ClockSync);
                    return;
                }
            }
            Answer::Refused(e) => {
                // The round is over: the offset in use stays until the next.
                self.readings.clear();
                self.event(ModemEvent::ModemError(format!("{}: {e}", pending.text)));
                self.next_clock_sync_ns = self.resync_time(now_ns);
            }
            _ => {
                self.readings.clear();
                self.event(ModemEvent::ModemError(format!(
                    "{}: not a counter",
                    pending.text
                )));
                self.next_clock_sync_ns = self.resync_time(now_ns);
            }
        }
        self.pump(now_ns);
    }

    // ----- input -----

    fn on_frame(&mut self, now_ns: u64, frame: Frame) {
        match frame {
            Frame::Garbage => self.stats.garbage += 1,
            Frame::Line(body) => self.on_record(now_ns, None, &body),
            Frame::Bes { head, body } => {
                let head = String::from_utf8_lossy(&head).into_owned();
                self.on_record(now_ns, Some(&head), &body);
            }
        }
    }

    fn on_record(&mut self, now_ns: u64, head: Option<&str>, body: &[u8]) {
        let Some(notice) = records::parse(body) else {
            self.stats.garbage += 1;
            return;
        };
        match notice {
            Notice::Recv(frame) => self.on_recv(now_ns, frame),
            Notice::DeliveredIm(dst) => self.on_delivered(now_ns, dst),
            Notice::Undelivered(dst, text) => self.on_undelivered(now_ns, dst, text),
            Notice::SendEnd { dst, timestamp_us } => self.on_sendend(now_ns, dst, timestamp_us),
            Notice::RecvFailed => self.stats.bad_frames += 1,
            Notice::PhyOn => self.on_phy_on(now_ns),
            Notice::TxError(text) => self.on_tx_error(now_ns, text),
            Notice::Ignored => {}
            Notice::Reply(reply) => self.on_reply(now_ns, head, reply),
        }
    }

    /// Whether `reply` answers `pending`: the head (data mode) names its command, and a query gets a
    /// number, a setting or a send `OK`; `ERROR`/`BUSY` answer anything.
    fn answers(&self, pending: &Pending, head: Option<&str>, reply: &Reply) -> bool {
        if head.is_some_and(|h| h != "AT" && !pending.text.starts_with(h)) {
            return false;
        }
        let wants_number = match pending.purpose {
            Purpose::Configure { step } => self.steps.get(step) == Some(&Step::Clock),
            Purpose::ClockSync | Purpose::RangeTime { .. } => true,
            Purpose::Send(_) => false,
        };
        match reply {
            Reply::Ok => !wants_number,
            Reply::Value(v) => wants_number && v.trim().parse::<u64>().is_ok(),
            Reply::Error(_) | Reply::Busy(_) => true,
        }
    }

    fn on_reply(&mut self, now_ns: u64, head: Option<&str>, reply: Reply) {
        if matches!(reply, Reply::Error(_)) {
            self.stats.modem_errors += 1;
        }
        let answers = self
            .pending
            .as_ref()
            .is_some_and(|p| self.answers(p, head, &reply));
        let pending = match self.pending.take() {
            Some(pending) if answers => pending,
            other => {
                // Unsolicited, or a late answer to a command already given up on.
                self.pending = other;
                match reply {
                    Reply::Error(e) => self.event(ModemEvent::ModemError(e)),
                    _ => self.stats.garbage += 1,
                }
                return;
            }
        };
        let answer = match reply {
            Reply::Ok => Answer::Ok,
            Reply::Value(v) => Answer::Number(v.trim().parse().unwrap_or(0)),
            Reply::Error(e) | Reply::Busy(e) => Answer::Refused(e),
        };
        match pending.purpose {
            Purpose::Configure { step } => self.on_config_answer(now_ns, step, &pending, answer),
            Purpose::ClockSync => self.on_clock_answer(now_ns, &pending, answer),
            Purpose::RangeTime { dest } => self.on_range_answer(now_ns, dest, &pending, answer),
            Purpose::Send(job) => self.on_send_answer(now_ns, job, answer),
        }
    }

    fn on_recv(&mut self, now_ns: u64, frame: RecvFrame) {
        let own = self.own_wire_address();
        let dest = if frame.dst == BROADCAST {
            BROADCAST
        } else if Some(frame.dst) == own {
            self.config.address
        } else {
            return;
        };
        if frame.ack_requested && frame.payload == RANGE_PING {
            return;
        }
        let Some(src) = self.node_address(frame.src).filter(|&s| s != BROADCAST) else {
            self.stats.garbage += 1;
            return;
        };
        let arrival_ns = frame
            .timestamp_us
            .and_then(|ts| self.mission_time(ts, now_ns));
        self.stats.received += 1;
        self.event(ModemEvent::Received(Received {
            src,
            dest,
            payload: frame.payload,
            arrival_ns,
            reported_ns: now_ns,
        }));
    }

    /// The accepted transmission, if it is to S2C address `dst`.
    fn active_to(&mut self, dst: u8) -> Option<Active> {
        self.active.take_if(|a| a.job.wire_dest == dst)
    }

    fn on_sendend(&mut self, now_ns: u64, dst: u8, timestamp_us: u32) {
        let Some(mut active) = self.active_to(dst) else {
            return;
        };
        if active.job.kind == JobKind::Transmit && !active.sent_reported {
            let tx_ns = self.mission_time(timestamp_us, now_ns);
            self.report_sent(&mut active, tx_ns);
        }
        let awaits_ack = active.job.kind == JobKind::Range || active.job.ack;
        if awaits_ack {
            active.phase = Phase::AwaitAck;
            active.deadline_ns = now_ns.saturating_add(self.config.command_timeout_ns);
            self.active = Some(active);
        } else {
            self.pump(now_ns);
        }
    }

    fn report_sent(&mut self, active: &mut Active, tx_ns: Option<u64>) {
        active.sent_reported = true;
        self.stats.sent += 1;
        self.event(ModemEvent::Sent {
            dest: active.job.dest,
            tx_ns,
        });
    }

    fn on_delivered(&mut self, now_ns: u64, dst: u8) {
        let Some(mut active) = self.active_to(dst) else {
            return;
        };
        match active.job.kind {
            JobKind::Transmit if active.job.ack => {
                if !active.sent_reported {
                    self.report_sent(&mut active, None);
                }
                self.event(ModemEvent::Delivered {
                    dest: active.job.dest,
                });
                self.pump(now_ns);
            }
            JobKind::Transmit => self.active = Some(active),
            JobKind::Range => {
                let dest = active.job.dest;
                self.send_command(now_ns, "AT?T".to_string(), &[], Purpose::RangeTime { dest });
            }
        }
    }

    fn on_undelivered(&mut self, now_ns: u64, dst: u8, text: String) {
        if let Some(active) = self.active_to(dst) {
            self.fail(active.job, text);
            self.pump(now_ns);
        }
    }

    /// `ERROR EFAULT|OVERLOAD`: the transmission in progress failed, if there is one.
    fn on_tx_error(&mut self, now_ns: u64, text: String) {
        self.stats.modem_errors += 1;
        let job = match self.active.take() {
            Some(active) => Some(active.job),
            None => match self
                .pending
                .take_if(|p| matches!(p.purpose, Purpose::Send(_)))
            {
                Some(Pending {
                    purpose: Purpose::Send(job),
                    ..
                }) => Some(job),
                _ => None,
            },
        };
        match job {
            Some(job) => {
                self.fail(job, text);
                self.pump(now_ns);
            }
            None => self.event(ModemEvent::ModemError(text)),
        }
    }

    fn on_phy_on(&mut self, now_ns: u64) {
        self.stats.reboots += 1;
        self.event(ModemEvent::Rebooted);
        self.fail_in_progress("the modem restarted (PHYON)", false);
        self.start_configuration(now_ns);
    }

    /// Fail the request the modem has (awaiting an answer or its reports).
    fn fail_in_progress(&mut self, reason: &str, dropped: bool) {
        let mut failed = Vec::new();
        if let Some(pending) = self.pending.take() {
            match pending.purpose {
                Purpose::Send(job) => failed.push(job.dest),
                Purpose::RangeTime { dest } => failed.push(dest),
                Purpose::Configure { .. } | Purpose::ClockSync => {}
            }
        }
        if let Some(active) = self.active.take() {
            failed.push(active.job.dest);
        }
        for dest in failed {
            self.count_failure(dropped);
            self.event(ModemEvent::Failed {
                dest,
                reason: reason.to_string(),
            });
        }
    }

    fn count_failure(&mut self, dropped: bool) {
        if dropped {
            self.stats.dropped_on_disconnect += 1;
        } else {
            self.stats.send_failures += 1;
        }
    }

    // ----- time -----

    fn on_pending_timeout(&mut self, now_ns: u64, mut pending: Pending) {
        if let Purpose::Configure { .. } = pending.purpose {
            if pending.attempts < CONFIG_ATTEMPTS {
                self.outputs.push_back(pending.bytes.clone());
                pending.attempts += 1;
                pending.sent_ns = now_ns;
                pending.deadline_ns = now_ns.saturating_add(self.config.command_timeout_ns);
                self.pending = Some(pending);
                return;
            }
        }
        let reason = format!(
            "no reply to {} within {}",
            pending.text,
            self.timeout_text()
        );
        match pending.purpose {
            Purpose::Configure { step } => {
                if let Some(&s) = self.steps.get(step) {
                    self.step_failed(now_ns, s, step, reason);
                }
            }
            Purpose::ClockSync => {
                self.readings.clear();
                self.event(ModemEvent::ModemError(reason));
                self.next_clock_sync_ns = self.resync_time(now_ns);
            }
            Purpose::Send(job) => self.fail(job, reason),
            Purpose::RangeTime { dest } => self.range_failed(dest, reason),
        }
    }

    fn on_active_timeout(&mut self, active: Active) {
        let what = match active.phase {
            Phase::AwaitSendEnd => "no SENDEND",
            Phase::AwaitAck => "no DELIVEREDIM or FAILEDIM",
        };
        let reason = format!("{what} within {}", self.timeout_text());
        self.fail(active.job, reason);
    }
}

impl ModemDriver for EvoLogicsDriver {
    fn kind(&self) -> ModemKind {
        ModemKind::EvoLogics
    }

    fn max_payload(&self) -> usize {
        MAX_PAYLOAD
    }

    fn connected(&mut self, now_ns: u64) {
        if self.link != Link::Down {
            self.disconnected(now_ns);
        }
        self.framer.clear();
        self.outputs.clear();
        self.start_configuration(now_ns);
    }

    fn disconnected(&mut self, _now_ns: u64) {
        const REASON: &str = "the link to the modem was lost";
        self.fail_in_progress(REASON, true);
        for job in std::mem::take(&mut self.queue) {
            self.count_failure(true);
            self.event(ModemEvent::Failed {
                dest: job.dest,
                reason: REASON.to_string(),
            });
        }
        self.link = Link::Down;
        self.framer.clear();
        self.outputs.clear();
        self.clock = None;
        self.readings.clear();
        self.next_clock_sync_ns = None;
        self.reconfigure_at_ns = None;
    }

    fn receive_bytes(&mut self, now_ns: u64, bytes: &[u8]) {
        if self.link == Link::Down {
            return;
        }
        // Small pieces keep the framer's buffer bounded whatever the chunk.
        for piece in bytes.chunks(512) {
            self.framer.push(piece);
            while let Some(frame) = self.framer.next_frame() {
                self.on_frame(now_ns, frame);
            }
        }
    }

    fn transmit(&mut self, now_ns: u64, tx: Transmission) -> Result<(), Refused> {
        self.check_ready()?;
        if tx.payload.len() > MAX_PAYLOAD {
            return Err(Refused::TooLong {
                len: tx.payload.len(),
                max: MAX_PAYLOAD,
            });
        }
        let wire_dest = self.wire_dest(tx.dest)?;
        let ack = tx.ack && tx.dest != BROADCAST;
        if ack && tx.payload == RANGE_PING {
            return Err(Refused::Unsupported(
                "that payload is reserved for two-way ranging".to_string(),
            ));
        }
        if matches!(tx.timing, TxTiming::At(_)) && self.clock.is_none() {
            return Err(Refused::Unsupported(
                "the modem clock offset is unknown (AT?CLOCK failed)".to_string(),
            ));
        }
        self.check_queue()?;
        self.queue.push_back(Job {
            kind: JobKind::Transmit,
            dest: tx.dest,
            wire_dest,
            payload: tx.payload,
            timing: tx.timing,
            ack,
        });
        self.pump(now_ns);
        Ok(())
    }

    fn range(&mut self, now_ns: u64, dest: u8) -> Result<(), Refused> {
        self.check_ready()?;
        if dest == BROADCAST {
            return Err(Refused::Unsupported(
                "a two-way range needs one addressee, not broadcast".to_string(),
            ));
        }
        let wire_dest = self.wire_dest(dest)?;
        self.check_queue()?;
        self.queue.push_back(Job {
            kind: JobKind::Range,
            dest,
            wire_dest,
            payload: RANGE_PING.to_vec(),
            timing: TxTiming::Now,
            ack: true,
        });
        self.pump(now_ns);
        Ok(())
    }

    /// The S2C's probe is the clock reading it makes every minute anyway (`AT?CLOCK`), made now.
    fn probe(&mut self, now_ns: u64) -> Result<(), Refused> {
        self.check_ready()?;
        let reading = self
            .pending
            .as_ref()
            .is_some_and(|p| matches!(p.purpose, Purpose::ClockSync));
        if !reading {
            self.next_clock_sync_ns =
                Some(self.next_clock_sync_ns.map_or(now_ns, |t| t.min(now_ns)));
            self.pump(now_ns);
        }
        Ok(())
    }

    fn tick(&mut self, now_ns: u64) {
        if let Some(pending) = self.pending.take_if(|p| now_ns >= p.deadline_ns) {
            self.on_pending_timeout(now_ns, pending);
        }
        if let Some(active) = self.active.take_if(|a| now_ns >= a.deadline_ns) {
            self.on_active_timeout(active);
        }
        if self.reconfigure_at_ns.is_some_and(|t| now_ns >= t) {
            self.start_configuration(now_ns);
        }
        self.pump(now_ns);
    }

    fn next_deadline_ns(&self) -> Option<u64> {
        let mut deadlines = vec![
            self.pending.as_ref().map(|p| p.deadline_ns),
            self.active.as_ref().map(|a| a.deadline_ns),
            self.reconfigure_at_ns,
        ];
        let idle = self.link == Link::Ready && self.pending.is_none() && self.active.is_none();
        if idle {
            deadlines.push(self.next_clock_sync_ns);
            deadlines.push(self.queue.front().and_then(|job| match job.timing {
                TxTiming::At(t) => Some(t.saturating_sub(SCHEDULE_HORIZON_NS)),
                TxTiming::Now => None,
            }));
        }
        deadlines.into_iter().flatten().min()
    }

    fn poll_output(&mut self) -> Option<Vec<u8>> {
        self.outputs.pop_front()
    }

    fn poll_event(&mut self) -> Option<ModemEvent> {
        self.events.pop_front()
    }

    fn stats(&self) -> DriverStats {
        self.stats
    }
}
