//! A simulated EvoLogics S2C modem ([`SimEvoModem`]): the AT command dialogue of the S2C guide
//! (firmware 1.7) in command or data mode, and what the modem puts in and takes from the water, as a
//! sans-IO state machine.
//!
//! # Framing
//!
//! [`EvoMode::Command`]: the host writes `AT…` commands ended by the configured [`LineEnding`] (`\n`
//! on TCP, `\r` on the serial port; a `\r` before a `\n` is dropped); the modem writes `<body>\r\n`.
//! [`EvoMode::Data`]: every host byte is burst data (discarded: the simulator carries instant messages
//! only) except commands written as `+++AT…<end>`; replies are `+++AT<name>:<len>:<body>\r\n`
//! (`<name>` the command's name without its arguments: `+++AT*SENDIMS:2:OK`, `+++AT?CLOCK:…`) and
//! notifications `+++AT:<len>:<body>\r\n`, `<len>` the body's bytes. `AT*SENDIM` and `AT*SENDIMS`
//! carry binary data counted by their length field: the command ends after exactly that many bytes
//! and a line end. `ATO` switches to data mode, `+++ATC` to command mode (after the reply). Input is
//! bounded: a command longer than [`MAX_COMMAND`] bytes is dropped with `ERROR WRONG FORMAT`.
//!
//! # Commands
//!
//! - `AT` → `OK`; `AT@ZX1`/`AT@ZX0` (extended notifications) → `OK`; `AT!AL<n>` (1..=highest address)
//!   and `AT!AM<n>` (2, 6, 14, 30, 62, 126, 254) → `[*]OK` (network settings, applied when the
//!   acoustic link is idle: it always is when they are accepted here); `AT!CA<m/s>` (1300..=1700) →
//!   `OK`; `AT&W` → `OK`; `AT?AL`, `AT?AM`, `AT?CA` → the value; `AT?CLOCK` → the System Clock, a µs
//!   counter `(t / 1000 + offset) mod 2³²` ([`EvoConfig::clock_offset_us`]), read halfway through
//!   the reply delay (a symmetric link); `AT?T` → the one-way
//!   propagation time (µs) measured by the last acknowledged instant message, 0 before any.
//!   Anything else, or a bad argument: `ERROR WRONG FORMAT`.
//! - `AT*SENDIM,<len>,<dst>,ack|noack,<data>` (≤ 64 bytes; `ack` needs a unicast `dst`) → `OK`; the
//!   message goes [`EvoConfig::tx_latency_ns`] later. `AT*SENDIMS,<len>,<dst>,<µs|empty>,<data>` →
//!   `OK`; it goes when the counter reads the timestamp (the nearest occurrence ahead, across the
//!   wrap; a time up to 2³¹ µs behind the counter is in the past: `EXPIREDIMS,<dst>`), or at once
//!   without one. A new instant message while one is scheduled, on air or awaiting its acknowledgement:
//!   `BUSY DELIVERING` (the S2C holds one instant message at a time).
//! - With extended notifications: `SENDSTART,<dst>,im|ims,<duration µs>,0` when it starts and
//!   `SENDEND,<dst>,im|ims,<counter at start>,<duration µs>` when it ends; `RECVSTART` and
//!   `RECVEND,<counter at arrival>,<duration>,<rssi>,<integrity>` for every signal heard; `PHYON` after
//!   a restart.
//! - An acknowledged message: its addressee acknowledges it by itself ([`EvoConfig::turnaround_ns`]
//!   after the message ended); the sender prints `DELIVEREDIM,<dst>` when it hears the
//!   acknowledgement, and keeps the propagation time `(ack arrival − message start − message duration
//!   − turnaround) / 2` for `AT?T`; no acknowledgement within [`EvoConfig::ack_timeout_ns`] of the
//!   end: `FAILEDIM,<dst>` (no retries).
//!
//! # Receiving
//!
//! A message for this modem or broadcast 255 (or for anyone, with [`EvoConfig::promiscuous`]):
//! `RECVIM,<len>,<src>,<dst>,ack|noack,<duration µs>,<rssi>,<integrity>,<velocity>,<data>`, or for a
//! synchronous one `RECVIMS,<len>,<src>,<dst>,<counter at arrival>,<duration µs>,<rssi>,<integrity>,
//! <velocity>,<data>`. A garbled signal: `RECVFAILED,<velocity>,<rssi>,<integrity>`.
//!
//! The contract's [`EmissionKind::Data`] does not say whether an instant message was synchronous, so
//! this modem marks its emissions' `rate`: [`RATE_IM`] for `AT*SENDIM`, [`RATE_IMS`] for
//! `AT*SENDIMS` (the water passes it through).
//!
//! # Durations
//!
//! An instant message of n bytes lasts `preamble_us + n · per_byte_us` ([`ImTiming`]). The default,
//! 149 504 µs + n · 8 192 µs, is fitted to the guide's verbatim exchange (a 4-byte `AT*SENDIMS`:
//! 182 272 µs = 178 · 1024 µs) and to the 976 bit/s instant-message bit rate firmware 1.6 reports
//! in its `RECVIM` (8 bits in 8 · 1024 µs): a 64-byte message lasts 673 792 µs. An acknowledgement
//! lasts as long as an empty message.
//!
//! # Power
//!
//! A new modem is running; [`SimModem::host_connected`] is a new TCP session (its half-read input is
//! forgotten). [`SimModem::reboot`] restarts it: settings return to [`EvoConfig`]'s (as if stored
//! with `AT&W`, extended notifications included), the System Clock restarts from 0, and after
//! [`EvoConfig::boot_ns`] it prints `PHYON`.

use std::collections::VecDeque;

use crate::{Emission, EmissionKind, Outcome, SimModem, BROADCAST};

/// The longest command accepted (bytes, without its end): the S2C takes up to 1054 characters.
pub const MAX_COMMAND: usize = 1100;

/// The most data bytes an instant message carries.
pub const MAX_IM: usize = 64;

/// The most writes to the host kept while the host does not read them; later ones are dropped.
pub const MAX_HOST_BACKLOG: usize = 4096;

/// The `rate` of an `AT*SENDIM` emission.
pub const RATE_IM: u8 = 0;

/// The `rate` of an `AT*SENDIMS` emission: receivers report it as `RECVIMS`.
pub const RATE_IMS: u8 = 1;

const MAX_TIMERS: usize = 4096;
const COUNTER_PERIOD: u64 = 1 << 32;

/// How the host talks to the modem.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EvoMode {
    /// Plain `AT…` commands and reply lines.
    Command,
    /// Burst data with `+++AT…` commands and `+++…:<len>:…` replies (the S2C's default).
    Data,
}

/// What ends the host's commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum LineEnding {
    /// `\n` (the Ethernet default).
    Lf,
    /// `\r` (the RS-232 default).
    Cr,
}

/// How long an instant message lasts: `preamble_us + len · per_byte_us`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImTiming {
    /// The part that does not depend on the data (µs).
    pub preamble_us: u64,
    /// Each data byte (µs).
    pub per_byte_us: u64,
}

impl ImTiming {
    /// The guide's timing (see the module documentation): 149 504 µs + 8 192 µs per byte.
    pub const S2C: ImTiming = ImTiming {
        preamble_us: 149_504,
        per_byte_us: 8_192,
    };

    /// A message of `len` bytes (µs).
    pub fn duration_us(&self, len: usize) -> u64 {
        self.preamble_us
            .saturating_add(self.per_byte_us.saturating_mul(len as u64))
    }
}

impl Default for ImTiming {
    fn default() -> Self {
        ImTiming::S2C
    }
}

/// How a [`SimEvoModem`] is built.
#[derive(Clone, Debug, PartialEq)]
pub struct EvoConfig {
    /// The modem's address (`AT!AL`), 1..=254: node n is modem n + 1.
    pub address: u8,
    /// The network's highest address (`AT!AM`).
    pub highest_address: u8,
    /// The System Clock reads `(mission_ns / 1000 + clock_offset_us) mod 2³²` until a reboot.
    pub clock_offset_us: u32,
    /// The mode at power-up.
    pub mode: EvoMode,
    /// What ends the host's commands.
    pub line_ending: LineEnding,
    /// Instant-message durations.
    pub timing: ImTiming,
    /// From the end of a message heard to the start of its acknowledgement (ns).
    pub turnaround_ns: u64,
    /// How long after its end an acknowledged message waits for its acknowledgement (ns).
    pub ack_timeout_ns: u64,
    /// How long after a command its reply comes (ns).
    pub reply_ns: u64,
    /// How long after its `OK` an `AT*SENDIM` (or untimed `AT*SENDIMS`) starts (ns).
    pub tx_latency_ns: u64,
    /// How long a restart takes before `PHYON` (ns).
    pub boot_ns: u64,
    /// Sound speed (`AT!CA`, m/s).
    pub sound_speed_mps: u32,
    /// Extended notifications in the stored profile (`AT@ZX`).
    pub extended_notifications: bool,
    /// Report messages addressed to other modems too.
    pub promiscuous: bool,
    /// The `<rssi>` reported for signals heard (dB re 1 V).
    pub rssi_db: i32,
    /// The `<integrity>` reported for signals heard (> 100: a good link).
    pub integrity: u32,
    /// The relative `<velocity>` reported for signals heard (m/s; the contract carries no Doppler).
    pub velocity_mps: f64,
}

impl EvoConfig {
    /// A modem with the factory defaults: highest address 14, the clock at 0 at mission start, data
    /// mode, `\n` line ends (TCP), the guide's message timing, 50 ms turnaround, 4 s acknowledgement
    /// timeout, replies after 1 ms, messages 10 ms after their `OK`, a 1 s restart, 1500 m/s,
    /// extended notifications stored on, not promiscuous, rssi −40, integrity 120, velocity 0.
    pub fn new(address: u8) -> Self {
        EvoConfig {
            address,
            highest_address: 14,
            clock_offset_us: 0,
            mode: EvoMode::Data,
            line_ending: LineEnding::Lf,
            timing: ImTiming::S2C,
            turnaround_ns: 50_000_000,
            ack_timeout_ns: 4_000_000_000,
            reply_ns: 1_000_000,
            tx_latency_ns: 10_000_000,
            boot_ns: 1_000_000_000,
            sound_speed_mps: 1500,
            extended_notifications: true,
            promiscuous: false,
            rssi_db: -40,
            integrity: 120,
            velocity_mps: 0.0,
        }
    }
}

/// Where the instant message in hand is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Scheduled,
    OnAir,
    AwaitAck,
}

/// The instant message in hand.
#[derive(Clone, Debug)]
struct Im {
    id: u64,
    dst: u8,
    synchronous: bool,
    ack: bool,
    payload: Vec<u8>,
    phase: Phase,
    start_ns: u64,
    duration_ns: u64,
}

#[derive(Clone, Debug)]
enum Action {
    Say(Vec<u8>),
    /// Notify (formatted in the mode of the moment).
    Notify(Vec<u8>),
    Booted,
    Start {
        id: u64,
    },
    End {
        id: u64,
    },
    AckTimeout {
        id: u64,
    },
    SendAck(Box<Emission>),
}

/// What one command from the host is.
enum Command {
    /// A command line (without its end).
    Line(Vec<u8>),
    /// `AT*SENDIM`/`AT*SENDIMS` with its header fields and data.
    Send {
        synchronous: bool,
        fields: [String; 3],
        data: Vec<u8>,
    },
    /// Unusable input (an overlong command, data not followed by a line end).
    Bad,
}

/// What scanning the input buffer found.
enum Scan {
    Complete(Command, usize),
    Incomplete,
}

/// A simulated EvoLogics S2C (see the module documentation).
#[derive(Debug)]
pub struct SimEvoModem {
    cfg: EvoConfig,
    address: u8,
    highest: u8,
    sound_speed: u32,
    extended: bool,
    mode: EvoMode,
    booted: bool,
    counter_offset: u64,
    input: Vec<u8>,
    host: VecDeque<Vec<u8>>,
    emissions: VecDeque<Emission>,
    timers: Vec<(u64, u64, Action)>,
    seq: u64,
    next_id: u64,
    im: Option<Im>,
    tx_busy_until: u64,
    last_propagation_us: u64,
}

impl SimEvoModem {
    /// A running modem.
    pub fn new(cfg: EvoConfig) -> Self {
        SimEvoModem {
            address: cfg.address,
            highest: cfg.highest_address,
            sound_speed: cfg.sound_speed_mps,
            extended: cfg.extended_notifications,
            mode: cfg.mode,
            booted: true,
            counter_offset: u64::from(cfg.clock_offset_us),
            input: Vec::new(),
            host: VecDeque::new(),
            emissions: VecDeque::new(),
            timers: Vec::new(),
            seq: 0,
            next_id: 0,
            im: None,
            tx_busy_until: 0,
            last_propagation_us: 0,
            cfg,
        }
    }

    /// The configuration the modem was built with.
    pub fn config(&self) -> &EvoConfig {
        &self.cfg
    }

    /// The System Clock (µs counter) at mission time `t_ns`.
    pub fn counter_at(&self, t_ns: u64) -> u32 {
        ((t_ns / 1000 + self.counter_offset) % COUNTER_PERIOD) as u32
    }

    /// The mode the modem is in.
    pub fn mode(&self) -> EvoMode {
        self.mode
    }

    /// Whether extended notifications are on.
    pub fn extended_notifications(&self) -> bool {
        self.extended
    }

    /// The propagation time `AT?T` would report (µs).
    pub fn last_propagation_us(&self) -> u64 {
        self.last_propagation_us
    }

    // ----- plumbing -----

    fn at(&mut self, t: u64, action: Action) {
        if self.timers.len() >= MAX_TIMERS {
            tracing::warn!("simulated S2C: too many scheduled actions, one dropped");
            return;
        }
        self.seq += 1;
        self.timers.push((t, self.seq, action));
    }

    fn push_host(&mut self, bytes: Vec<u8>) {
        if self.host.len() < MAX_HOST_BACKLOG {
            self.host.push_back(bytes);
        }
    }

    /// A reply to command `head` (`AT*SENDIM`, `AT?CLOCK`…), framed for the current mode.
    fn framed_reply(&self, head: &str, body: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(body.len() + head.len() + 12);
        if self.mode == EvoMode::Data {
            out.extend_from_slice(b"+++");
            out.extend_from_slice(head.as_bytes());
            out.extend_from_slice(format!(":{}:", body.len()).as_bytes());
        }
        out.extend_from_slice(body);
        out.extend_from_slice(b"\r\n");
        out
    }

    fn reply(&mut self, now: u64, head: &str, body: &[u8]) {
        let bytes = self.framed_reply(head, body);
        let t = now.saturating_add(self.cfg.reply_ns);
        if t <= now {
            self.push_host(bytes);
        } else {
            self.at(t, Action::Say(bytes));
        }
    }

    /// A notification, framed when it is written.
    fn notify_at(&mut self, now: u64, t: u64, body: Vec<u8>) {
        if t <= now {
            let bytes = self.framed_reply("AT", &body);
            self.push_host(bytes);
        } else {
            self.at(t, Action::Notify(body));
        }
    }

    fn notify(&mut self, now: u64, body: impl Into<Vec<u8>>) {
        self.notify_at(now, now, body.into());
    }

    fn fresh_id(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }

    /// The velocity field, 4 decimals as in the guide's example.
    fn velocity(&self) -> String {
        let v = self.cfg.velocity_mps;
        format!(
            "{:.4}",
            if v.is_finite() {
                v.clamp(-99.0, 99.0)
            } else {
                0.0
            }
        )
    }

    fn im_kind(synchronous: bool) -> &'static str {
        if synchronous {
            "ims"
        } else {
            "im"
        }
    }

    // ----- input -----

    fn eol(&self) -> u8 {
        match self.cfg.line_ending {
            LineEnding::Lf => b'\n',
            LineEnding::Cr => b'\r',
        }
    }

    /// Take whole commands out of the input buffer and act on them.
    fn drain_input(&mut self, now: u64) {
        loop {
            if self.mode == EvoMode::Data {
                // Burst data up to the next `+++AT` (or a partial one at the end) is dropped.
                match find_escape(&self.input) {
                    Some(p) => {
                        self.input.drain(..p);
                    }
                    None => {
                        let keep = partial_escape_suffix(&self.input);
                        let cut = self.input.len() - keep;
                        self.input.drain(..cut);
                        return;
                    }
                }
                if self.input.len() < 5 {
                    return;
                }
                match scan_command(&self.input[3..], self.eol()) {
                    Scan::Incomplete => {
                        if self.input.len() > MAX_COMMAND + 3 {
                            self.input.drain(..3);
                            self.reply(now, "AT", b"ERROR WRONG FORMAT");
                        }
                        return;
                    }
                    Scan::Complete(command, used) => {
                        self.input.drain(..3 + used);
                        self.on_command(now, command);
                    }
                }
            } else {
                while matches!(self.input.first(), Some(b'\r' | b'\n')) {
                    self.input.remove(0);
                }
                if self.input.is_empty() {
                    return;
                }
                match scan_command(&self.input, self.eol()) {
                    Scan::Incomplete => {
                        if self.input.len() > MAX_COMMAND {
                            // Drop it up to its end, if it has one yet.
                            let eol = self.eol();
                            match self.input.iter().position(|&b| b == eol) {
                                Some(p) => {
                                    self.input.drain(..=p);
                                }
                                None => self.input.clear(),
                            }
                            self.reply(now, "AT", b"ERROR WRONG FORMAT");
                        }
                        return;
                    }
                    Scan::Complete(command, used) => {
                        self.input.drain(..used);
                        self.on_command(now, command);
                    }
                }
            }
        }
    }

    fn on_command(&mut self, now: u64, command: Command) {
        match command {
            Command::Bad => self.reply(now, "AT", b"ERROR WRONG FORMAT"),
            Command::Send {
                synchronous,
                fields,
                data,
            } => self.on_send(now, synchronous, &fields, data),
            Command::Line(line) => self.on_line(now, &line),
        }
    }

    fn on_line(&mut self, now: u64, line: &[u8]) {
        let Some(rest) = line.strip_prefix(b"AT") else {
            self.reply(now, "AT", b"ERROR WRONG FORMAT");
            return;
        };
        let Ok(rest) = std::str::from_utf8(rest) else {
            self.reply(now, "AT", b"ERROR WRONG FORMAT");
            return;
        };
        let name_len = rest
            .char_indices()
            .find(|&(i, c)| c.is_ascii_digit() || c == ',' || (i > 0 && c == '*'))
            .map_or(rest.len(), |(i, _)| i);
        let (name, arg) = rest.split_at(name_len);
        let head: String = std::iter::once("AT")
            .chain(std::iter::once(name))
            .collect::<String>()
            .chars()
            .filter(|c| c.is_ascii_graphic() && *c != ':')
            .take(32)
            .collect();
        let number = arg.parse::<u32>().ok();
        let ok: Option<&[u8]> = match name {
            "" if arg.is_empty() => Some(b"OK"),
            "@ZX" => match arg {
                "1" => {
                    self.extended = true;
                    Some(b"OK")
                }
                "0" => {
                    self.extended = false;
                    Some(b"OK")
                }
                _ => None,
            },
            "!AL" => match number {
                Some(n) if n >= 1 && n <= u32::from(self.highest) => {
                    self.address = n as u8;
                    Some(b"[*]OK")
                }
                _ => None,
            },
            "!AM" => match number {
                Some(n @ (2 | 6 | 14 | 30 | 62 | 126 | 254)) => {
                    self.highest = n as u8;
                    Some(b"[*]OK")
                }
                _ => None,
            },
            "!CA" => match number {
                Some(n @ 1300..=1700) => {
                    self.sound_speed = n;
                    Some(b"OK")
                }
                _ => None,
            },
            "&W" if arg.is_empty() => Some(b"OK"),
            "O" if arg.is_empty() => {
                self.reply(now, &head, b"OK");
                self.mode = EvoMode::Data;
                return;
            }
            "C" if arg.is_empty() => {
                self.reply(now, &head, b"OK");
                self.mode = EvoMode::Command;
                return;
            }
            "?CLOCK" | "?T" | "?AL" | "?AM" | "?CA" if arg.is_empty() => {
                // The counter is read halfway through the reply delay: the host's midpoint
                // estimate (command written, answer read) is then right.
                let t = now.saturating_add(self.cfg.reply_ns / 2);
                let value = match name {
                    "?CLOCK" => u64::from(self.counter_at(t)),
                    "?T" => self.last_propagation_us,
                    "?AL" => u64::from(self.address),
                    "?AM" => u64::from(self.highest),
                    _ => u64::from(self.sound_speed),
                };
                self.reply(now, &head, value.to_string().as_bytes());
                return;
            }
            _ => None,
        };
        match ok {
            Some(body) => self.reply(now, &head, body),
            None => self.reply(now, &head, b"ERROR WRONG FORMAT"),
        }
    }

    fn on_send(&mut self, now: u64, synchronous: bool, fields: &[String; 3], data: Vec<u8>) {
        let head = if synchronous {
            "AT*SENDIMS"
        } else {
            "AT*SENDIM"
        };
        let dst = fields[1]
            .parse::<u8>()
            .ok()
            .filter(|&d| d != 0 && (d == BROADCAST || d <= self.highest) && d != self.address);
        let Some(dst) = dst.filter(|_| data.len() <= MAX_IM && !data.is_empty()) else {
            self.reply(now, head, b"ERROR WRONG FORMAT");
            return;
        };
        let (ack, timestamp) = if synchronous {
            let ts = fields[2].as_str();
            if ts.is_empty() {
                (false, None)
            } else {
                match ts.parse::<u32>() {
                    Ok(ts_us) if ts.bytes().all(|b| b.is_ascii_digit()) => (false, Some(ts_us)),
                    _ => {
                        self.reply(now, head, b"ERROR WRONG FORMAT");
                        return;
                    }
                }
            }
        } else {
            match fields[2].as_str() {
                "ack" if dst != BROADCAST => (true, None),
                "noack" | "force" => (false, None),
                _ => {
                    self.reply(now, head, b"ERROR WRONG FORMAT");
                    return;
                }
            }
        };
        if self.im.is_some() {
            self.reply(now, head, b"BUSY DELIVERING");
            return;
        }
        self.reply(now, head, b"OK");
        let after_ok = now.saturating_add(self.cfg.reply_ns);
        let start = match timestamp {
            None => after_ok.saturating_add(self.cfg.tx_latency_ns),
            Some(ts) => {
                let counter_now = u64::from(self.counter_at(now));
                let ahead_us = (u64::from(ts) + COUNTER_PERIOD - counter_now) % COUNTER_PERIOD;
                let us_start = now - now % 1000;
                let start = us_start.saturating_add(ahead_us.saturating_mul(1000));
                if ahead_us >= COUNTER_PERIOD / 2 || start < now {
                    let body = format!("EXPIREDIMS,{dst}").into_bytes();
                    self.notify_at(now, after_ok, body);
                    return;
                }
                start
            }
        };
        let id = self.fresh_id();
        let duration_ns = self.cfg.timing.duration_us(data.len()).saturating_mul(1000);
        self.im = Some(Im {
            id,
            dst,
            synchronous,
            ack,
            payload: data,
            phase: Phase::Scheduled,
            start_ns: start,
            duration_ns,
        });
        self.at(start, Action::Start { id });
    }

    // ----- actions -----

    fn act(&mut self, now: u64, due: u64, action: Action) {
        match action {
            Action::Say(bytes) => self.push_host(bytes),
            Action::Notify(body) => {
                let bytes = self.framed_reply("AT", &body);
                self.push_host(bytes);
            }
            Action::Booted => {
                self.booted = true;
                if self.extended {
                    self.notify(now, "PHYON");
                }
            }
            Action::Start { id } => self.start_im(now, due, id),
            Action::End { id } => {
                let Some(im) = self.im.as_mut().filter(|im| im.id == id) else {
                    return;
                };
                let (dst, kind, ts, dur_us) = (
                    im.dst,
                    Self::im_kind(im.synchronous),
                    im.start_ns,
                    im.duration_ns / 1000,
                );
                let acked = im.ack;
                if acked {
                    im.phase = Phase::AwaitAck;
                } else {
                    self.im = None;
                }
                if self.extended {
                    let ts = self.counter_at(ts);
                    self.notify(now, format!("SENDEND,{dst},{kind},{ts},{dur_us}"));
                }
                if acked {
                    let t = now.saturating_add(self.cfg.ack_timeout_ns);
                    self.at(t, Action::AckTimeout { id });
                }
            }
            Action::AckTimeout { id } => {
                if let Some(im) = self
                    .im
                    .take_if(|im| im.id == id && im.phase == Phase::AwaitAck)
                {
                    self.notify(now, format!("FAILEDIM,{}", im.dst));
                }
            }
            Action::SendAck(emission) => {
                let mut emission = *emission;
                let start = due.max(now).max(self.tx_busy_until);
                if start > now {
                    self.at(start, Action::SendAck(Box::new(emission)));
                    return;
                }
                emission.start_ns = start;
                emission.from = self.address;
                self.tx_busy_until = start.saturating_add(emission.duration_ns);
                self.emissions.push_back(emission);
            }
        }
    }

    fn start_im(&mut self, now: u64, due: u64, id: u64) {
        let busy_until = self.tx_busy_until;
        let Some(im) = self
            .im
            .as_mut()
            .filter(|im| im.id == id && im.phase == Phase::Scheduled)
        else {
            return;
        };
        let start = due.max(now);
        if busy_until > start {
            // Still sending an acknowledgement: go when it is over.
            self.at(busy_until, Action::Start { id });
            return;
        }
        im.phase = Phase::OnAir;
        im.start_ns = start;
        let emission = Emission {
            from: self.address,
            dest: im.dst,
            start_ns: start,
            duration_ns: im.duration_ns,
            kind: EmissionKind::Data { ack: im.ack },
            payload: im.payload.clone(),
            frames: Vec::new(),
            rate: if im.synchronous { RATE_IMS } else { RATE_IM },
        };
        let (dst, kind, dur_us) = (im.dst, Self::im_kind(im.synchronous), im.duration_ns / 1000);
        let end = start.saturating_add(im.duration_ns);
        self.tx_busy_until = end;
        self.emissions.push_back(emission);
        if self.extended {
            self.notify(now, format!("SENDSTART,{dst},{kind},{dur_us},0"));
        }
        self.at(end, Action::End { id });
    }

    // ----- the water -----

    fn heard(&mut self, now: u64, e: Emission, arrival_ns: u64, end_ns: u64) {
        match e.kind {
            EmissionKind::Data { ack } => {
                let dur_us = e.duration_ns / 1000;
                let ts = self.counter_at(arrival_ns);
                let (rssi, integrity) = (self.cfg.rssi_db, self.cfg.integrity);
                let velocity = self.velocity();
                if self.extended {
                    self.notify(now, "RECVSTART");
                    self.notify(now, format!("RECVEND,{ts},{dur_us},{rssi},{integrity}"));
                }
                let for_us = e.dest == self.address || e.dest == BROADCAST;
                if for_us || self.cfg.promiscuous {
                    let len = e.payload.len();
                    let (src, dst) = (e.from, e.dest);
                    let header = if e.rate == RATE_IMS {
                        format!(
                            "RECVIMS,{len},{src},{dst},{ts},{dur_us},{rssi},{integrity},{velocity},"
                        )
                    } else {
                        let flag = if ack { "ack" } else { "noack" };
                        format!(
                            "RECVIM,{len},{src},{dst},{flag},{dur_us},{rssi},{integrity},{velocity},"
                        )
                    };
                    let mut body = header.into_bytes();
                    body.extend_from_slice(&e.payload);
                    self.notify(now, body);
                }
                if ack && e.dest == self.address {
                    let reply = Emission {
                        from: self.address,
                        dest: e.from,
                        start_ns: 0,
                        duration_ns: self.cfg.timing.duration_us(0).saturating_mul(1000),
                        kind: EmissionKind::Ack { frame: 0 },
                        payload: Vec::new(),
                        frames: Vec::new(),
                        rate: 0,
                    };
                    let t = end_ns.max(now).saturating_add(self.cfg.turnaround_ns);
                    self.at(t, Action::SendAck(Box::new(reply)));
                }
            }
            EmissionKind::Ack { .. } => {
                if e.dest != self.address {
                    return;
                }
                let turnaround = self.cfg.turnaround_ns;
                let Some(im) = self
                    .im
                    .take_if(|im| im.phase == Phase::AwaitAck && im.dst == e.from)
                else {
                    return;
                };
                let round = i128::from(arrival_ns)
                    - i128::from(im.start_ns)
                    - i128::from(im.duration_ns)
                    - i128::from(turnaround);
                // Half the round trip, to the nearest µs.
                self.last_propagation_us = u64::try_from((round.max(0) + 1000) / 2000).unwrap_or(0);
                self.notify(now, format!("DELIVEREDIM,{}", im.dst));
            }
            EmissionKind::Ping | EmissionKind::PingReply => {}
        }
    }
}

/// Where `+++AT` starts in `buf`.
fn find_escape(buf: &[u8]) -> Option<usize> {
    buf.windows(5).position(|w| w == b"+++AT")
}

/// How many bytes at the end of `buf` could begin a `+++AT` still to come.
fn partial_escape_suffix(buf: &[u8]) -> usize {
    (1..=4)
        .rev()
        .find(|&n| buf.len() >= n && b"+++AT".starts_with(&buf[buf.len() - n..]))
        .unwrap_or(0)
}

/// One command at the start of `buf` (which starts at its `AT`), ended by `eol` (a `\r` before an
/// `\n` end is dropped).
fn scan_command(buf: &[u8], eol: u8) -> Scan {
    for (prefix, synchronous) in [(&b"AT*SENDIMS,"[..], true), (&b"AT*SENDIM,"[..], false)] {
        let n = buf.len().min(prefix.len());
        if buf[..n] != prefix[..n] {
            continue;
        }
        if buf.len() < prefix.len() {
            return Scan::Incomplete;
        }
        return scan_send(buf, prefix.len(), synchronous, eol);
    }
    match buf.iter().position(|&b| b == eol) {
        Some(p) => {
            let mut line = &buf[..p];
            if eol == b'\n' {
                line = line.strip_suffix(b"\r").unwrap_or(line);
            }
            if line.len() > MAX_COMMAND {
                return Scan::Complete(Command::Bad, p + 1);
            }
            Scan::Complete(Command::Line(line.to_vec()), p + 1)
        }
        None => Scan::Incomplete,
    }
}

/// `AT*SENDIM[S],<len>,<dst>,<flag|ts>,<len bytes><eol>` from `at` (after the first comma).
fn scan_send(buf: &[u8], at: usize, synchronous: bool, eol: u8) -> Scan {
    let mut fields: [String; 3] = Default::default();
    let mut i = at;
    for field in fields.iter_mut() {
        let Some(rel) = buf[i..].iter().position(|&b| b == b',' || b == eol) else {
            if buf.len() - i > 24 {
                return bad_to_eol(buf, i, eol);
            }
            return Scan::Incomplete;
        };
        if buf[i + rel] == eol || rel > 24 {
            return bad_to_eol(buf, i, eol);
        }
        *field = String::from_utf8_lossy(&buf[i..i + rel]).into_owned();
        i += rel + 1;
    }
    let Some(len) = fields[0]
        .parse::<usize>()
        .ok()
        .filter(|&l| l <= MAX_IM && fields[0].bytes().all(|b| b.is_ascii_digit()))
    else {
        return bad_to_eol(buf, i, eol);
    };
    let end = i + len;
    let crlf = eol == b'\n' && buf.get(end) == Some(&b'\r');
    let term = if crlf { end + 1 } else { end };
    match buf.get(term) {
        None => Scan::Incomplete,
        Some(&b) if b == eol => Scan::Complete(
            Command::Send {
                synchronous,
                fields,
                data: buf[i..end].to_vec(),
            },
            term + 1,
        ),
        Some(_) => bad_to_eol(buf, end, eol),
    }
}

/// Unusable input: drop it up to the next line end (waiting for one if it has not come).
fn bad_to_eol(buf: &[u8], from: usize, eol: u8) -> Scan {
    match buf[from.min(buf.len())..].iter().position(|&b| b == eol) {
        Some(p) => Scan::Complete(Command::Bad, from + p + 1),
        None if buf.len() > MAX_COMMAND => Scan::Complete(Command::Bad, buf.len()),
        None => Scan::Incomplete,
    }
}

impl SimModem for SimEvoModem {
    fn address(&self) -> u8 {
        self.address
    }

    fn host_connected(&mut self, _now_ns: u64) {
        self.input.clear();
    }

    fn host_bytes(&mut self, now_ns: u64, bytes: &[u8]) {
        if !self.booted {
            return;
        }
        for piece in bytes.chunks(256) {
            self.input.extend_from_slice(piece);
            self.drain_input(now_ns);
        }
    }

    fn outcome(&mut self, now_ns: u64, outcome: Outcome) {
        if !self.booted {
            return;
        }
        match outcome {
            Outcome::Heard {
                emission,
                arrival_ns,
                end_ns,
            } => {
                if emission.from != self.address {
                    self.heard(now_ns, emission, arrival_ns, end_ns);
                }
            }
            Outcome::Garbled { arrival_ns, .. } => {
                let _ = arrival_ns;
                if self.extended {
                    self.notify(now_ns, "RECVSTART");
                }
                let body = format!(
                    "RECVFAILED,{},{},{}",
                    self.velocity(),
                    self.cfg.rssi_db,
                    self.cfg.integrity.min(40)
                );
                self.notify(now_ns, body);
            }
        }
    }

    fn tick(&mut self, now_ns: u64) {
        loop {
            let next = self
                .timers
                .iter()
                .enumerate()
                .filter(|(_, (t, _, _))| *t <= now_ns)
                .min_by_key(|(_, (t, seq, _))| (*t, *seq))
                .map(|(i, _)| i);
            let Some(i) = next else { break };
            let (due, _, action) = self.timers.swap_remove(i);
            self.act(now_ns, due, action);
        }
    }

    fn next_deadline_ns(&self) -> Option<u64> {
        self.timers.iter().map(|(t, _, _)| *t).min()
    }

    fn poll_host(&mut self) -> Option<Vec<u8>> {
        self.host.pop_front()
    }

    fn poll_emission(&mut self) -> Option<Emission> {
        self.emissions.pop_front()
    }

    fn reboot(&mut self, now_ns: u64) {
        self.address = self.cfg.address;
        self.highest = self.cfg.highest_address;
        self.sound_speed = self.cfg.sound_speed_mps;
        self.extended = self.cfg.extended_notifications;
        self.mode = self.cfg.mode;
        self.booted = false;
        self.input.clear();
        self.host.clear();
        self.emissions.clear();
        self.timers.clear();
        self.im = None;
        self.tx_busy_until = now_ns;
        self.last_propagation_us = 0;
        // The System Clock restarts from 0.
        self.counter_offset = (COUNTER_PERIOD - (now_ns / 1000) % COUNTER_PERIOD) % COUNTER_PERIOD;
        self.at(now_ns.saturating_add(self.cfg.boot_ns), Action::Booted);
        if self.cfg.boot_ns == 0 {
            self.tick(now_ns);
        }
    }
}
