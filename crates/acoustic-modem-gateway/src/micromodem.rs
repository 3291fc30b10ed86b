//! WHOI Micro-Modem 1 and 2 driver: NMEA 0183 sentences over a serial line, as a sans-IO state machine
//! ([`MicroModemDriver`], behind [`ModemDriver`]).
//!
//! # The dialogues
//!
//! Host → modem sentences start `$CC`, modem → host `$CA` (see [`nmea`] for the framing).
//!
//! **Configuration**, after every [`ModemDriver::connected`] and every modem reboot (`$CAREV,…,INIT`),
//! one command at a time, each waiting for its echo for `command_timeout_ns` and sent again up to
//! [`COMMAND_TRIES`] times before the driver gives up on it (a [`ModemEvent::ModemError`]) and goes on:
//!
//! ```text
//! $CCCFG,SRC,<modem address>   → $CACFG,SRC,<modem address>
//! $CCCFG,CST,1                 → $CACFG,CST,1     receive cycle statistics (time of arrival)
//! $CCCFG,XST,1                 → $CACFG,XST,1     transmit statistics (end of a transmission)
//! $CCCFG,REV,1                 → $CACFG,REV,1     revision messages (reboot detection)
//! $CCCFG,<sync key>,1          → $CACFG,…         transmit on the PPS edge (MM2 timing.syncnav, MM1 SNV)
//! $CCTMS,<next second>Z,0      → $CATMS,…         (MM2) or $CCCLK,Y,M,D,h,m,s → $CACLK,… (MM1)
//! ```
//!
//! The clock is set as goby3 and the WHOI synchronous-navigation note do: the sentence goes out 50–100 ms
//! after a UTC second boundary and names the next whole second, which the modem takes at its next PPS
//! edge. A `$CAERR,…,NMEA,…` (a command the firmware does not know) answers the command: it is reported
//! and the next one is sent. Then [`ModemEvent::Ready`].
//!
//! **Transmit** (one request at a time, first in first out):
//!
//! ```text
//! $CCCYC,0,<src>,<dest>,<rate>,<ack>,<nframes>   → $CACYC,… (echo)
//!                                                 ← $CADRQ,HHMMSS,<src>,<dest>,<ack>,<max bytes>,<frame #>
//! $CCTXD,<src>,<dest>,<ack>,<hex>                 → $CATXD,<src>,<dest>,<ack>,<nbytes>   (per frame)
//! ```
//!
//! After the last `$CATXD` the driver reports [`ModemEvent::Sent`], then waits for the modem's `$CAXST`
//! (two on a rate-0 cycle: the cycle-init packet and the data packet; one otherwise), or at most
//! `command_timeout_ns`, before it starts the next cycle, so that it never commands a modem that is
//! still transmitting. No `$CADRQ`/`$CATXD` within `command_timeout_ns`, or a `$CAERR` (such as
//! `DATA_TIMEOUT`) during the cycle: [`ModemEvent::Failed`]. A payload of up to 32 bytes goes at rate 0
//! in one frame; a longer one at [`DriverConfig::long_rate`] in as many frames as it needs
//! ([`rate_frames`]). With an acknowledgement requested, each frame's `$CAACK,<dest>,<us>,<frame #>,1`
//! is awaited (without holding up the queue) for twice `command_timeout_ns`; all of them give
//! [`ModemEvent::Delivered`], a timeout [`ModemEvent::Failed`].
//!
//! **Synchronous transmit** ([`TxTiming::At`]): the modem is configured to transmit on its PPS edge, the
//! first whole second after the cycle's data is ready. So the driver holds the request and issues the
//! `$CCCYC` [`SYNC_LEAD_NS`] (0.5 s) before the second it is for: late enough that the data cannot be
//! ready before the previous edge, early enough that the serial dialogue (tens of ms at 19200 baud) is
//! done by the edge. A request whose turn comes less than [`SYNC_LATEST_NS`] before its second has
//! missed it: it fails ("expired"). Its `Sent` carries `tx_ns: Some(t)` when the last `$CATXD` came
//! before t; otherwise (and always for [`TxTiming::Now`], which goes out on whichever PPS edge follows)
//! `tx_ns` is `None`: the driver does not know the edge for certain.
//!
//! **Receive**: a heard cycle shows as `$CACYC` (the sender's cycle init), then, at rate 0, a `$CACST`
//! for the cycle-init packet, then `$CARXD,<src>,<dest>,<ack>,<frame #>,<hex>` per good frame
//! (`$CAMSG,BAD_CRC` per bad one), then the data packet's `$CACST` (goby3's "CACST is last"; pyacomms
//! waits the same way). The driver reassembles the frames by number and reports one
//! [`ModemEvent::Received`] on that last `$CACST`, with `arrival_ns` the time of arrival of the cycle's
//! *first* `$CACST`, i.e. of the first packet of the transmission, the one the sender started on its PPS
//! edge. `$CACST` layouts: Micro-Modem 1 (mode first, time of arrival `HHmmss.ffff`, time of day only:
//! the date is the one nearest now, which handles midnight) and Micro-Modem 2 (version 6 first, time of
//! arrival `yyyyMMddHHmmss.uuuuuu`); the layout is told by the first field, not by the configuration. A
//! time of arrival more than [`TOA_MAX_AGE_NS`] before now or [`TOA_MAX_AHEAD_NS`] after it means a
//! wrong modem clock, and is not reported. No `$CACST` within [`CST_WAIT_NS`] of the last frame: the
//! packet is reported anyway, with the first `$CACST`'s time of arrival if there was one, else `None`.
//! A cycle whose `$CACST` says bad CRC (mode 1), timeout (mode 2) or bad frames, or that misses a frame,
//! is not delivered.
//!
//! **Two-way ranging**: `$CCMPC,<src>,<dest>` → `$CAMPC` (echo) → `$CAMPR,<dest>,<src>,<TT>` with TT the
//! one-way travel time (s), already halved by the modem: [`ModemEvent::Range`]. An empty TT or no
//! `$CAMPR` within `command_timeout_ns`: [`ModemEvent::Failed`].
//!
//! # Addresses
//!
//! The Micro-Modem's broadcast address is 0, and navstack's beacon is node 0 with broadcast 255
//! ([`BROADCAST`]). Using node numbers as modem addresses would make every frame for the beacon a
//! broadcast to every vehicle. So the driver maps, in both directions: node n ↔ modem address n + 1,
//! [`BROADCAST`] ↔ modem 0 ([`modem_address`], [`node_address`]); nodes up to 126 (modem 127) can be
//! addressed. Frames for neither this modem nor broadcast are ignored (not counted as errors).
//!
//! # Input
//!
//! Lines end at `\r` and/or `\n` in any chunking; a checksum is optional but must be right when present
//! (else `bad_checksums`); lines longer than [`nmea::MAX_LINE`], lines that are not NMEA, unknown
//! sentences and known sentences with malformed fields count as `garbage`. Noise before a `$` is
//! garbage and the sentence after it is read. Informational sentences the driver has no use for
//! (`$CAXST` outside a transmission, `$CATXF`, `$CATXP`, `$CARXP`, `$CAMPA`, `$CAMUA`, `$CAMSC`, `$CAREV`
//! other than INIT, `$CAMSG` other than BAD_CRC, `$CADQF`, `$CASNR`, `$CATMG`, `$SNTTA`, `$GPRMC`, …)
//! are not garbage. Bytes arriving while the link is down are ignored.

pub mod nmea;
mod utc;

use std::collections::{BTreeMap, VecDeque};

use crate::driver::{
    DriverConfig, DriverStats, ModemDriver, ModemEvent, ModemKind, Received, Refused, Transmission,
    TxTiming, BROADCAST,
};
use nmea::{Line, LineReader, ParseError, Sentence};
use utc::NS_PER_S;

/// The Micro-Modem's broadcast address.
pub const MODEM_BROADCAST: u8 = 0;

/// The highest modem address the driver uses (node 126).
pub const MAX_MODEM_ADDRESS: u8 = 127;

/// How many requests may wait behind the one in progress.
pub const QUEUE_LIMIT: usize = 16;

/// How many times a configuration command is sent before the driver gives up on it.
pub const COMMAND_TRIES: u32 = 3;

/// How long before its whole second a [`TxTiming::At`] request's `$CCCYC` is issued (ns).
pub const SYNC_LEAD_NS: u64 = 500_000_000;

/// A [`TxTiming::At`] request whose turn comes later than this before its second has missed it (ns).
pub const SYNC_LATEST_NS: u64 = 200_000_000;

/// The clock-set sentence goes out between these offsets after a UTC second boundary (ns).
pub const CLOCK_WINDOW_NS: (u64, u64) = (50_000_000, 100_000_000);

/// How long a reassembled packet waits for its cycle's closing `$CACST` (ns).
pub const CST_WAIT_NS: u64 = 1_000_000_000;

/// A time of arrival further in the past than this when reported is taken as a wrong modem clock (ns).
pub const TOA_MAX_AGE_NS: u64 = 30_000_000_000;

/// A time of arrival further in the future than this when reported is taken as a wrong modem clock (ns).
pub const TOA_MAX_AHEAD_NS: u64 = 1_000_000_000;

/// The Micro-Modem 2 configuration key for transmitting on the PPS edge.
pub const MM2_SYNC_KEY: &str = "timing.syncnav";

/// The Micro-Modem 1 configuration key for transmitting on the PPS edge.
pub const MM1_SYNC_KEY: &str = "SNV";

/// The modem address of a navstack node (n + 1), or of [`BROADCAST`] (0); `None` past node 126.
pub fn modem_address(node: u8) -> Option<u8> {
    if node == BROADCAST {
        Some(MODEM_BROADCAST)
    } else if node < MAX_MODEM_ADDRESS {
        Some(node + 1)
    } else {
        None
    }
}

/// The navstack node of a modem address (n − 1), [`BROADCAST`] for 0; `None` past 127.
pub fn node_address(modem: u8) -> Option<u8> {
    match modem {
        MODEM_BROADCAST => Some(BROADCAST),
        1..=MAX_MODEM_ADDRESS => Some(modem - 1),
        _ => None,
    }
}

/// Frames per packet and bytes per frame at a packet rate (the User's Guide's table 5); `None` for a
/// rate the Micro-Modem does not have. Rate 6 is Micro-Modem 2 only.
pub fn rate_frames(rate: u8) -> Option<(usize, usize)> {
    match rate {
        0 => Some((1, 32)),
        1 | 2 => Some((3, 64)),
        3 | 4 => Some((2, 256)),
        5 => Some((8, 256)),
        6 => Some((6, 32)),
        _ => None,
    }
}

/// The most a rate-0 packet carries: payloads up to this go at rate 0.
pub const RATE0_BYTES: usize = 32;

/// Sentences the driver reads but has no use for: not garbage.
const INFORMATIONAL: &[&str] = &[
    "CAREV", "CAXST", "CATXF", "CATXP", "CARXP", "CAMSC", "CAMSA", "CAMSR", "CAMPA", "CAMPC",
    "CAMPR", "CAMUA", "CAMUC", "CAMUR", "CATOA", "CATMG", "CATMQ", "CATMS", "CACLK", "CACLQ",
    "CACFG", "CACYC", "CAMSG", "CAACK", "CADQF", "CASHF", "CAMFD", "CASNR", "CADOP", "CADBG",
    "CARXA", "CATXA", "CABBD", "CARSP", "CAMEC", "CAMEA", "CAMER", "CAHIB", "CAHBR", "CATRC",
    "CAALQ", "CARDP", "CATDP", "CARBR", "CARBS", "CAPAS", "CAPST", "CAFDR", "CASWP", "CAMSQ",
    "SNTTA", "SNMFD", "SNCFR", "SNUTX", "SNPGT", "GPRMC", "GPGGA", "GPZDA",
];

/// One configuration step.
#[derive(Clone, Debug)]
enum Step {
    /// `$CCCFG,key,value`, echoed as `$CACFG,key,value`.
    Cfg { key: &'static str, value: String },
    /// `$CCTMS` (MM2) or `$CCCLK` (MM1), at the right moment in the second.
    Clock,
}

/// Where the configuration stands.
#[derive(Clone, Debug)]
struct Setup {
    steps: Vec<Step>,
    index: usize,
    tries: u32,
    /// The step's command went out; its echo is due by this time.
    deadline: Option<u64>,
    /// The clock step waits for this time (the next 50 ms after a second) to go out.
    clock_at: Option<u64>,
}

#[derive(Clone, Debug)]
enum Link {
    Down,
    Setup(Setup),
    Ready,
}

#[derive(Clone, Debug)]
enum Request {
    Tx(Transmission),
    Range(u8),
    /// `$CCCFQ,SRC`, answered `$CACFG,SRC,<address>`: is the modem still there?
    Probe,
}

/// A transmission in progress.
#[derive(Clone, Debug)]
struct TxCycle {
    dest: u8,
    modem_dest: u8,
    ack: bool,
    rate: u8,
    frames: Vec<Vec<u8>>,
    timing: TxTiming,
    confirmed: usize,
    xst_seen: u32,
    deadline: u64,
    /// What the driver waits for, for the failure reason.
    waiting_for: &'static str,
}

#[derive(Clone, Debug)]
enum Active {
    Tx(TxCycle),
    Range {
        dest: u8,
        modem_dest: u8,
        deadline: u64,
    },
    Probe {
        deadline: u64,
    },
}

/// After a transmission: hold the next cycle until the modem's transmit statistics (or a timeout).
#[derive(Clone, Copy, Debug)]
struct Settle {
    until: u64,
    xst_left: u32,
}

/// An acknowledgement being waited for.
#[derive(Clone, Debug)]
struct PendingAck {
    dest: u8,
    modem_dest: u8,
    frames_left: Vec<u8>,
    deadline: u64,
}

/// A heard cycle being reassembled.
#[derive(Clone, Debug)]
struct RxCycle {
    src: u8,
    dest: u8,
    expected: Option<usize>,
    frames: BTreeMap<u8, Vec<u8>>,
    heard_cst: bool,
    arrival: Option<u64>,
    bad: bool,
    deadline: u64,
}

/// The fields of a `$CACST` the driver uses.
#[derive(Clone, Debug)]
struct CycleStats {
    mode: u32,
    toa: String,
    nframes: Option<usize>,
    nbad: Option<u32>,
}

/// The WHOI Micro-Modem driver (see the module documentation for the dialogues it holds).
#[derive(Debug)]
pub struct MicroModemDriver {
    config: DriverConfig,
    own: Option<u8>,
    long_rate: u8,
    short_at_rate0: bool,
    link: Link,
    reader: LineReader,
    output: VecDeque<Vec<u8>>,
    events: VecDeque<ModemEvent>,
    stats: DriverStats,
    command_timeouts: u64,
    queue: VecDeque<Request>,
    active: Option<Active>,
    settle: Option<Settle>,
    acks: Vec<PendingAck>,
    rx: Option<RxCycle>,
}

impl MicroModemDriver {
    /// A driver for the modem described by `config`, waiting for [`ModemDriver::connected`].
    ///
    /// A `long_rate` the modem does not have (0, past 5 on a Micro-Modem 1, past 6 on a Micro-Modem 2)
    /// is taken as rate 1, the default.
    pub fn new(config: DriverConfig) -> Self {
        let max_rate = if config.micromodem2 { 6 } else { 5 };
        let long_rate = if (1..=max_rate).contains(&config.long_rate) {
            config.long_rate
        } else {
            1
        };
        MicroModemDriver {
            own: modem_address(config.address).filter(|&a| a != MODEM_BROADCAST),
            short_at_rate0: config.short_at_rate0,
            config,
            long_rate,
            link: Link::Down,
            reader: LineReader::new(),
            output: VecDeque::new(),
            events: VecDeque::new(),
            stats: DriverStats::default(),
            command_timeouts: 0,
            queue: VecDeque::new(),
            active: None,
            settle: None,
            acks: Vec::new(),
            rx: None,
        }
    }

    /// The packet rate used for payloads longer than [`RATE0_BYTES`].
    pub fn long_rate(&self) -> u8 {
        self.long_rate
    }

    /// Commands and cycles the modem did not answer in time (each try counts), since the driver was made.
    pub fn command_timeouts(&self) -> u64 {
        self.command_timeouts
    }

    /// Whether the modem is configured and takes requests.
    pub fn is_ready(&self) -> bool {
        matches!(self.link, Link::Ready)
    }

    // ----- plumbing -----

    fn send(&mut self, address: &str, fields: &[&str]) {
        self.output
            .push_back(nmea::format(address, fields).into_bytes());
    }

    fn event(&mut self, event: ModemEvent) {
        self.events.push_back(event);
    }

    fn unix_ns(&self, mission_ns: u64) -> i128 {
        i128::from(self.config.epoch_unix_ns) + i128::from(mission_ns)
    }

    fn mission_ns(&self, unix_ns: i128) -> Option<u64> {
        u64::try_from(unix_ns - i128::from(self.config.epoch_unix_ns)).ok()
    }

    fn timeout(&self) -> u64 {
        self.config.command_timeout_ns
    }

    fn own(&self) -> u8 {
        self.own.unwrap_or(MODEM_BROADCAST)
    }

    // ----- configuration -----

    fn setup_steps(&self) -> Vec<Step> {
        let sync_key = if self.config.micromodem2 {
            MM2_SYNC_KEY
        } else {
            MM1_SYNC_KEY
        };
        vec![
            Step::Cfg {
                key: "SRC",
                value: self.own().to_string(),
            },
            Step::Cfg {
                key: "CST",
                value: "1".into(),
            },
            Step::Cfg {
                key: "XST",
                value: "1".into(),
            },
            Step::Cfg {
                key: "REV",
                value: "1".into(),
            },
            Step::Cfg {
                key: sync_key,
                value: "1".into(),
            },
            Step::Clock,
        ]
    }

    fn setup_begin(&mut self, now: u64) {
        let steps = self.setup_steps();
        self.link = Link::Setup(Setup {
            steps,
            index: 0,
            tries: 0,
            deadline: None,
            clock_at: None,
        });
        self.setup_poll(now);
    }

    fn setup_step(&self) -> Option<(&Setup, &Step)> {
        match &self.link {
            Link::Setup(s) => s.steps.get(s.index).map(|step| (s, step)),
            _ => None,
        }
    }

    /// Send the current step's command when it is due, and time it out when its echo is late.
    fn setup_poll(&mut self, now: u64) {
        let Some((setup, step)) = self.setup_step() else {
            return;
        };
        let step = step.clone();
        if let Some(deadline) = setup.deadline {
            if now >= deadline {
                self.setup_timeout(now);
            }
            return;
        }
        match step {
            Step::Cfg { key, value } => {
                self.send("CCCFG", &[key, &value]);
                self.setup_sent(now);
            }
            Step::Clock => {
                let at = self.clock_window(now);
                if at <= now {
                    self.send_clock(now);
                    self.setup_sent(now);
                } else if let Link::Setup(s) = &mut self.link {
                    s.clock_at = Some(at);
                }
            }
        }
    }

    fn setup_sent(&mut self, now: u64) {
        let deadline = now.saturating_add(self.timeout());
        if let Link::Setup(s) = &mut self.link {
            s.deadline = Some(deadline);
            s.clock_at = None;
        }
    }

    fn setup_timeout(&mut self, now: u64) {
        self.command_timeouts += 1;
        let Link::Setup(s) = &mut self.link else {
            return;
        };
        s.tries += 1;
        s.deadline = None;
        if s.tries >= COMMAND_TRIES {
            let what = describe_step(&s.steps[s.index]);
            let tries = s.tries;
            self.stats.modem_errors += 1;
            self.event(ModemEvent::ModemError(format!(
                "no answer to {what} after {tries} tries"
            )));
            self.setup_advance(now);
        } else {
            self.setup_poll(now);
        }
    }

    fn setup_advance(&mut self, now: u64) {
        let Link::Setup(s) = &mut self.link else {
            return;
        };
        s.index += 1;
        s.tries = 0;
        s.deadline = None;
        s.clock_at = None;
        if s.index >= s.steps.len() {
            self.link = Link::Ready;
            self.event(ModemEvent::Ready);
            self.try_start(now);
        } else {
            self.setup_poll(now);
        }
    }

    /// The earliest time ≥ now that is within the clock-set window after a UTC second.
    fn clock_window(&self, now: u64) -> u64 {
        let unix = self.unix_ns(now);
        let frac = unix.rem_euclid(NS_PER_S);
        let (lo, hi) = (i128::from(CLOCK_WINDOW_NS.0), i128::from(CLOCK_WINDOW_NS.1));
        let wait = if frac < lo {
            lo - frac
        } else if frac <= hi {
            0
        } else {
            NS_PER_S - frac + lo
        };
        now.saturating_add(wait as u64)
    }

    fn send_clock(&mut self, now: u64) {
        let unix = self.unix_ns(now);
        let next_second = (unix.div_euclid(NS_PER_S) + 1) * NS_PER_S;
        let c = utc::civil_from_unix_ns(next_second);
        if self.config.micromodem2 {
            let iso = format!(
                "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}Z",
                c.year, c.month, c.day, c.hour, c.minute, c.second
            );
            self.send("CCTMS", &[&iso, "0"]);
        } else {
            let fields = [
                c.year.to_string(),
                c.month.to_string(),
                c.day.to_string(),
                c.hour.to_string(),
                c.minute.to_string(),
                c.second.to_string(),
            ];
            let refs: Vec<&str> = fields.iter().map(String::as_str).collect();
            self.send("CCCLK", &refs);
        }
    }

    /// An echo arrived: if it answers the step in progress, go on.
    fn setup_echo(&mut self, now: u64, s: &Sentence) {
        let Some((setup, step)) = self.setup_step() else {
            return;
        };
        if setup.deadline.is_none() {
            return;
        }
        let answers = match step {
            Step::Cfg { key, value } => {
                s.address == "CACFG"
                    && s.field(0)
                        .is_some_and(|k| k.trim().eq_ignore_ascii_case(key))
                    && s.field(1).is_some_and(|v| same_value(v, value))
            }
            Step::Clock => {
                s.address
                    == if self.config.micromodem2 {
                        "CATMS"
                    } else {
                        "CACLK"
                    }
            }
        };
        if answers {
            self.setup_advance(now);
        }
    }

    // ----- requests -----

    fn fail(&mut self, dest: u8, reason: impl Into<String>) {
        self.stats.send_failures += 1;
        self.event(ModemEvent::Failed {
            dest,
            reason: reason.into(),
        });
    }

    /// The addressee of a request; none for a probe.
    fn request_dest(request: &Request) -> Option<u8> {
        match request {
            Request::Tx(tx) => Some(tx.dest),
            Request::Range(dest) => Some(*dest),
            Request::Probe => None,
        }
    }

    /// Start the next request if nothing is in progress and its time has come.
    fn try_start(&mut self, now: u64) {
        while self.is_ready() && self.active.is_none() && self.settle.is_none() {
            let Some(head) = self.queue.front() else {
                return;
            };
            if let Request::Tx(Transmission {
                timing: TxTiming::At(t),
                dest,
                ..
            }) = head
            {
                let (t, dest) = (*t, *dest);
                if now < t.saturating_sub(SYNC_LEAD_NS) {
                    return;
                }
                if now.saturating_add(SYNC_LATEST_NS) > t {
                    self.queue.pop_front();
                    self.fail(
                        dest,
                        format!("expired: its turn came too late to transmit at {t} ns"),
                    );
                    continue;
                }
            }
            match self.queue.pop_front() {
                Some(Request::Tx(tx)) => self.start_tx(now, tx),
                Some(Request::Range(dest)) => self.start_range(now, dest),
                Some(Request::Probe) => {
                    self.send("CCCFQ", &["SRC"]);
                    self.active = Some(Active::Probe {
                        deadline: now.saturating_add(self.timeout()),
                    });
                }
                None => return,
            }
        }
    }

    fn start_tx(&mut self, now: u64, tx: Transmission) {
        let modem_dest = modem_address(tx.dest).unwrap_or(MODEM_BROADCAST);
        let (rate, frame_bytes) = if self.short_at_rate0 && tx.payload.len() <= RATE0_BYTES {
            (0, RATE0_BYTES)
        } else {
            (
                self.long_rate,
                rate_frames(self.long_rate).map_or(RATE0_BYTES, |(_, b)| b),
            )
        };
        let frames: Vec<Vec<u8>> = tx.payload.chunks(frame_bytes).map(<[u8]>::to_vec).collect();
        let ack = tx.ack && tx.dest != BROADCAST;
        let fields = [
            "0".to_string(),
            self.own().to_string(),
            modem_dest.to_string(),
            rate.to_string(),
            u8::from(ack).to_string(),
            frames.len().to_string(),
        ];
        let refs: Vec<&str> = fields.iter().map(String::as_str).collect();
        self.send("CCCYC", &refs);
        self.active = Some(Active::Tx(TxCycle {
            dest: tx.dest,
            modem_dest,
            ack,
            rate,
            frames,
            timing: tx.timing,
            confirmed: 0,
            xst_seen: 0,
            deadline: now.saturating_add(self.timeout()),
            waiting_for: "data request ($CADRQ)",
        }));
    }

    fn start_range(&mut self, now: u64, dest: u8) {
        let modem_dest = modem_address(dest).unwrap_or(MODEM_BROADCAST);
        let (src, to) = (self.own().to_string(), modem_dest.to_string());
        self.send("CCMPC", &[&src, &to]);
        self.active = Some(Active::Range {
            dest,
            modem_dest,
            deadline: now.saturating_add(self.timeout()),
        });
    }

    fn fail_active(&mut self, reason: &str) {
        match self.active.take() {
            Some(Active::Tx(c)) => self.fail(c.dest, reason),
            Some(Active::Range { dest, .. }) => self.fail(dest, reason),
            Some(Active::Probe { .. }) => self.event(ModemEvent::ModemError(reason.to_string())),
            None => {}
        }
    }

    fn complete_tx(&mut self, now: u64, cycle: TxCycle) {
        self.stats.sent += 1;
        let tx_ns = match cycle.timing {
            TxTiming::At(t) if now < t => Some(t),
            _ => None,
        };
        self.event(ModemEvent::Sent {
            dest: cycle.dest,
            tx_ns,
        });
        if cycle.ack {
            let frames_left = (1..=cycle.frames.len())
                .filter_map(|f| u8::try_from(f).ok())
                .collect();
            self.acks.push(PendingAck {
                dest: cycle.dest,
                modem_dest: cycle.modem_dest,
                frames_left,
                deadline: now.saturating_add(self.timeout().saturating_mul(2)),
            });
        }
        let expected_xst = if cycle.rate == 0 { 2 } else { 1 };
        let xst_left = expected_xst - cycle.xst_seen.min(expected_xst);
        if xst_left > 0 {
            self.settle = Some(Settle {
                until: now.saturating_add(self.timeout()),
                xst_left,
            });
        }
    }

    // ----- sentences -----

    fn handle_line(&mut self, now: u64, line: &[u8]) {
        let Some(start) = line.iter().rposition(|&b| b == b'$') else {
            if !line.trim_ascii().is_empty() {
                self.stats.garbage += 1;
            }
            return;
        };
        if !line[..start].trim_ascii().is_empty() {
            self.stats.garbage += 1;
        }
        match nmea::parse(&line[start..]) {
            Ok(s) => {
                if self.handle_sentence(now, &s).is_none() {
                    self.stats.garbage += 1;
                }
            }
            Err(ParseError::BadChecksum { .. }) => self.stats.bad_checksums += 1,
            Err(ParseError::NotNmea) => self.stats.garbage += 1,
        }
    }

    /// Act on a sentence; `None` if it is unknown or malformed (garbage).
    fn handle_sentence(&mut self, now: u64, s: &Sentence) -> Option<()> {
        match s.address.as_str() {
            "CACFG" | "CATMS" | "CACLK" => {
                if matches!(self.active, Some(Active::Probe { .. }))
                    && s.field(0)
                        .is_some_and(|k| k.trim().eq_ignore_ascii_case("SRC"))
                {
                    self.active = None;
                }
                self.setup_echo(now, s)
            }
            "CAREV" => {
                if s.field(1).is_some_and(|f| f.trim() == "INIT") {
                    self.on_reboot(now);
                }
            }
            "CAERR" => self.on_error(now, s),
            "CACYC" => self.on_cycle_init(now, s)?,
            "CADRQ" => self.on_data_request(now, s)?,
            "CATXD" => self.on_tx_confirmed(now, s)?,
            "CAXST" => self.on_tx_stats(),
            "CARXD" => self.on_frame(now, s)?,
            "CACST" => self.on_cycle_stats(now, s)?,
            "CAMSG" => {
                if s.field(0)
                    .is_some_and(|f| f.eq_ignore_ascii_case("BAD_CRC") || f == "Bad CRC")
                {
                    self.stats.bad_frames += 1;
                    if let Some(rx) = &mut self.rx {
                        rx.bad = true;
                    }
                }
            }
            "CAACK" => self.on_ack(s)?,
            "CAMPR" => self.on_range_reply(s)?,
            other if INFORMATIONAL.contains(&other) => {}
            _ => return None,
        }
        Some(())
    }

    fn on_reboot(&mut self, now: u64) {
        self.stats.reboots += 1;
        self.event(ModemEvent::Rebooted);
        self.fail_active("the modem rebooted during the request");
        self.settle = None;
        for ack in std::mem::take(&mut self.acks) {
            self.fail(ack.dest, "no acknowledgement: the modem rebooted");
        }
        self.finish_rx(now);
        if !matches!(self.link, Link::Down) {
            self.setup_begin(now);
        }
    }

    fn on_error(&mut self, now: u64, s: &Sentence) {
        self.stats.modem_errors += 1;
        let text = if s.fields.len() > 1 {
            s.fields[1..].join(",")
        } else {
            s.fields.join(",")
        };
        // `$CAERR,` alone (found by fuzz/'s `micromodem_driver`): a failure must still say something.
        let text = if text.trim().is_empty() {
            "the modem reported an error ($CAERR) without saying which".to_owned()
        } else {
            text
        };
        let answers_setup = self
            .setup_step()
            .is_some_and(|(setup, _)| setup.deadline.is_some())
            && s.field(1)
                .is_some_and(|m| m.trim().eq_ignore_ascii_case("NMEA"));
        if answers_setup {
            self.event(ModemEvent::ModemError(text));
            self.setup_advance(now);
        } else if self.active.is_some() {
            self.fail_active(&text);
        } else {
            self.event(ModemEvent::ModemError(text));
        }
    }

    fn on_cycle_init(&mut self, now: u64, s: &Sentence) -> Option<()> {
        let src = num::<u8>(s.field(1)?)?;
        let dest = num::<u8>(s.field(2)?)?;
        let nframes = num::<usize>(s.field(5)?)?;
        if src == self.own() {
            // Our own cycle's echo, or another node polling us (its $CADRQ follows).
            return Some(());
        }
        self.finish_rx(now);
        self.rx = Some(RxCycle {
            src,
            dest,
            expected: Some(nframes),
            frames: BTreeMap::new(),
            heard_cst: false,
            arrival: None,
            bad: false,
            deadline: now.saturating_add(self.data_wait()),
        });
        Some(())
    }

    /// How long a heard cycle init waits for its data (a rate-0 data packet takes seconds).
    fn data_wait(&self) -> u64 {
        self.timeout().saturating_mul(2).max(CST_WAIT_NS)
    }

    fn on_data_request(&mut self, now: u64, s: &Sentence) -> Option<()> {
        let (src_f, dest_f, ack_f) = (s.field(1)?, s.field(2)?, s.field(3)?);
        let src = num::<u8>(src_f)?;
        let dest = num::<u8>(dest_f)?;
        let max_bytes = num::<usize>(s.field(4)?)?;
        let frame = num::<usize>(s.field(5)?)?;
        let own = self.own();
        let timeout = self.timeout();
        if let Some(Active::Tx(c)) = &mut self.active {
            if src == own && dest == c.modem_dest && (1..=c.frames.len()).contains(&frame) {
                let data = &c.frames[frame - 1];
                if data.len() > max_bytes {
                    let reason = format!(
                        "the modem asked for {max_bytes} bytes of frame {frame}, which has {}",
                        data.len()
                    );
                    self.send("CCTXD", &[src_f, dest_f, ack_f, ""]);
                    self.fail_active(&reason);
                    return Some(());
                }
                let fields = [
                    own.to_string(),
                    c.modem_dest.to_string(),
                    u8::from(c.ack).to_string(),
                    nmea::hex_encode(data),
                ];
                c.deadline = now.saturating_add(timeout);
                c.waiting_for = "transmit confirmation ($CATXD)";
                let refs: Vec<&str> = fields.iter().map(String::as_str).collect();
                self.send("CCTXD", &refs);
                return Some(());
            }
        }
        // Not ours to fill (a poll from another node, or a frame we do not have): an empty frame
        // stops the modem asking.
        self.send("CCTXD", &[src_f, dest_f, ack_f, ""]);
        Some(())
    }

    fn on_tx_confirmed(&mut self, now: u64, s: &Sentence) -> Option<()> {
        let src = num::<u8>(s.field(0)?)?;
        let dest = num::<u8>(s.field(1)?)?;
        let own = self.own();
        let timeout = self.timeout();
        let Some(Active::Tx(c)) = &mut self.active else {
            return Some(());
        };
        if src != own || dest != c.modem_dest {
            return Some(());
        }
        c.confirmed += 1;
        c.deadline = now.saturating_add(timeout);
        c.waiting_for = "data request ($CADRQ)";
        if c.confirmed >= c.frames.len() {
            if let Some(Active::Tx(cycle)) = self.active.take() {
                self.complete_tx(now, cycle);
            }
        }
        Some(())
    }

    fn on_tx_stats(&mut self) {
        if let Some(Active::Tx(c)) = &mut self.active {
            c.xst_seen += 1;
        } else if let Some(settle) = &mut self.settle {
            settle.xst_left = settle.xst_left.saturating_sub(1);
            if settle.xst_left == 0 {
                self.settle = None;
            }
        }
    }

    fn on_frame(&mut self, now: u64, s: &Sentence) -> Option<()> {
        let src = num::<u8>(s.field(0)?)?;
        let dest = num::<u8>(s.field(1)?)?;
        let frame = num::<u8>(s.field(3)?)?;
        let data = nmea::hex_decode(s.field(4)?.trim())?;
        if frame == 0 {
            return None;
        }
        let same_cycle = self.rx.as_ref().is_some_and(|rx| {
            rx.src == src && rx.dest == dest && !rx.frames.contains_key(&frame) && !rx.bad
        });
        if !same_cycle {
            self.finish_rx(now);
        }
        let wait = now.saturating_add(CST_WAIT_NS);
        let rx = self.rx.get_or_insert_with(|| RxCycle {
            src,
            dest,
            expected: None,
            frames: BTreeMap::new(),
            heard_cst: false,
            arrival: None,
            bad: false,
            deadline: wait,
        });
        rx.frames.insert(frame, data);
        rx.deadline = wait;
        Some(())
    }

    fn on_cycle_stats(&mut self, now: u64, s: &Sentence) -> Option<()> {
        let cst = parse_cycle_stats(s)?;
        let arrival = if cst.mode == 0 {
            self.toa_to_mission(&cst.toa, now)
        } else {
            None
        };
        let data_wait = self.data_wait();
        // Statistics with no cycle in reassembly (a mini-packet, a ping) are not ours to pair.
        let Some(rx) = &mut self.rx else {
            return Some(());
        };
        if !rx.heard_cst {
            rx.heard_cst = true;
            rx.arrival = arrival;
        }
        if cst.mode != 0 || cst.nbad.is_some_and(|n| n > 0) {
            rx.bad = true;
        }
        if rx.expected.is_none() {
            rx.expected = cst.nframes;
        }
        if rx.frames.is_empty() && !rx.bad {
            // The cycle-init packet's statistics: the data packet is still to come.
            rx.deadline = now.saturating_add(data_wait);
        } else {
            self.finish_rx(now);
        }
        Some(())
    }

    /// A `$CACST` time of arrival on the mission clock, if it parses and is plausible.
    fn toa_to_mission(&self, toa: &str, now: u64) -> Option<u64> {
        let unix = utc::parse_toa(toa.trim(), self.unix_ns(now))?;
        let t = self.mission_ns(unix)?;
        let plausible =
            t <= now.saturating_add(TOA_MAX_AHEAD_NS) && t.saturating_add(TOA_MAX_AGE_NS) >= now;
        if !plausible {
            tracing::warn!(
                toa,
                now,
                "Micro-Modem time of arrival is far from now: is the modem clock set?"
            );
            return None;
        }
        Some(t)
    }

    /// Close the cycle in reassembly: deliver it if it is whole, good, and for us.
    fn finish_rx(&mut self, now: u64) {
        let Some(rx) = self.rx.take() else { return };
        if rx.bad || rx.frames.is_empty() {
            return;
        }
        let last = usize::from(*rx.frames.keys().next_back().unwrap_or(&0));
        let n = rx.expected.unwrap_or(last);
        let whole = rx.frames.len() == n
            && (1..=n).all(|f| u8::try_from(f).is_ok_and(|f| rx.frames.contains_key(&f)));
        if !whole {
            return;
        }
        let for_us = rx.dest == MODEM_BROADCAST || Some(rx.dest) == self.own;
        let src = node_address(rx.src).filter(|&n| n != BROADCAST);
        let (true, Some(src)) = (for_us, src) else {
            return;
        };
        let dest = if rx.dest == MODEM_BROADCAST {
            BROADCAST
        } else {
            self.config.address
        };
        let payload = rx.frames.into_values().flatten().collect();
        self.stats.received += 1;
        self.event(ModemEvent::Received(Received {
            src,
            dest,
            payload,
            arrival_ns: rx.arrival,
            reported_ns: now,
        }));
    }

    fn on_ack(&mut self, s: &Sentence) -> Option<()> {
        let src = num::<u8>(s.field(0)?)?;
        let dest = num::<u8>(s.field(1)?)?;
        let frame = num::<u8>(s.field(2)?)?;
        if dest != self.own() || s.field(3).is_some_and(|f| f.trim() == "0") {
            return Some(());
        }
        let Some(i) = self
            .acks
            .iter()
            .position(|a| a.modem_dest == src && a.frames_left.contains(&frame))
        else {
            return Some(());
        };
        let pending = &mut self.acks[i];
        pending.frames_left.retain(|&f| f != frame);
        if pending.frames_left.is_empty() {
            let done = self.acks.remove(i);
            self.event(ModemEvent::Delivered { dest: done.dest });
        }
        Some(())
    }

    fn on_range_reply(&mut self, s: &Sentence) -> Option<()> {
        let a = num::<u8>(s.field(0)?)?;
        let b = num::<u8>(s.field(1)?)?;
        let tt = s.field(2).unwrap_or("").trim().to_string();
        let own = self.own();
        let Some(Active::Range {
            dest, modem_dest, ..
        }) = self.active
        else {
            return Some(());
        };
        if !((a == modem_dest && b == own) || (a == own && b == modem_dest)) {
            return Some(());
        }
        self.active = None;
        match tt.parse::<f64>() {
            Ok(one_way_s) if one_way_s.is_finite() && one_way_s >= 0.0 => {
                self.event(ModemEvent::Range { dest, one_way_s });
            }
            _ if tt.is_empty() => {
                self.fail(dest, "no reply to the two-way ping (empty travel time)")
            }
            _ => self.fail(dest, format!("unreadable travel time {tt:?}")),
        }
        Some(())
    }

    // ----- time -----

    fn expire(&mut self, now: u64) {
        self.setup_poll(now);
        let expired = match &self.active {
            Some(Active::Tx(c)) if now >= c.deadline => {
                Some(format!("no {} from the modem in time", c.waiting_for))
            }
            Some(Active::Range { deadline, .. }) if now >= *deadline => {
                Some("no reply to the two-way ping in time".into())
            }
            Some(Active::Probe { deadline }) if now >= *deadline => {
                Some("no answer to $CCCFQ,SRC in time: the modem is silent".into())
            }
            _ => None,
        };
        if let Some(reason) = expired {
            self.command_timeouts += 1;
            self.fail_active(&reason);
        }
        if self.settle.is_some_and(|s| now >= s.until) {
            self.settle = None;
        }
        let (late, waiting): (Vec<PendingAck>, Vec<PendingAck>) = std::mem::take(&mut self.acks)
            .into_iter()
            .partition(|a| now >= a.deadline);
        self.acks = waiting;
        for ack in late {
            self.fail(ack.dest, "no acknowledgement");
        }
        if self.rx.as_ref().is_some_and(|rx| now >= rx.deadline) {
            self.finish_rx(now);
        }
    }

    fn drop_all(&mut self, now: u64, reason: &str) {
        self.finish_rx(now);
        let active_dest = match self.active.take() {
            Some(Active::Tx(c)) => Some(c.dest),
            Some(Active::Range { dest, .. }) => Some(dest),
            Some(Active::Probe { .. }) | None => None,
        };
        // A probe is no transmission: it goes without a failure.
        let queued: Vec<u8> = self
            .queue
            .drain(..)
            .filter_map(|r| Self::request_dest(&r))
            .collect();
        for dest in active_dest.into_iter().chain(queued) {
            self.stats.dropped_on_disconnect += 1;
            self.event(ModemEvent::Failed {
                dest,
                reason: reason.to_string(),
            });
        }
        for ack in std::mem::take(&mut self.acks) {
            self.fail(ack.dest, format!("no acknowledgement: {reason}"));
        }
        self.settle = None;
        self.output.clear();
        self.reader.clear();
        self.link = Link::Down;
    }

    fn check_request(&self, dest: u8) -> Result<u8, Refused> {
        if !self.is_ready() {
            return Err(Refused::NotReady);
        }
        let modem = modem_address(dest).ok_or_else(|| {
            Refused::Unsupported(format!(
                "node {dest} has no Micro-Modem address (nodes 0–126)"
            ))
        })?;
        if Some(modem) == self.own {
            return Err(Refused::Unsupported("a modem cannot send to itself".into()));
        }
        if self.queue.len() >= QUEUE_LIMIT {
            return Err(Refused::QueueFull(self.queue.len()));
        }
        Ok(modem)
    }
}

impl ModemDriver for MicroModemDriver {
    fn kind(&self) -> ModemKind {
        ModemKind::MicroModem
    }

    /// The largest packet at the long rate (rate 1 or 2: 3 × 64 = 192 bytes).
    fn max_payload(&self) -> usize {
        rate_frames(self.long_rate).map_or(RATE0_BYTES, |(frames, bytes)| frames * bytes)
    }

    fn connected(&mut self, now_ns: u64) {
        if !matches!(self.link, Link::Down) {
            self.drop_all(now_ns, "the link was reopened");
        }
        self.reader.clear();
        self.output.clear();
        if self.own.is_none() {
            self.stats.modem_errors += 1;
            let address = self.config.address;
            self.event(ModemEvent::ModemError(format!(
                "node {address} has no Micro-Modem address (nodes 0–126)"
            )));
            return;
        }
        self.setup_begin(now_ns);
    }

    fn disconnected(&mut self, now_ns: u64) {
        self.drop_all(now_ns, "the link to the modem was lost");
    }

    fn receive_bytes(&mut self, now_ns: u64, bytes: &[u8]) {
        if matches!(self.link, Link::Down) {
            return;
        }
        for line in self.reader.feed(bytes) {
            match line {
                Line::Text(text) => self.handle_line(now_ns, &text),
                Line::Overlong => self.stats.garbage += 1,
            }
        }
        self.try_start(now_ns);
    }

    fn transmit(&mut self, now_ns: u64, tx: Transmission) -> Result<(), Refused> {
        self.check_request(tx.dest)?;
        if tx.payload.is_empty() {
            return Err(Refused::Unsupported("an empty payload".into()));
        }
        let max = self.max_payload();
        if tx.payload.len() > max {
            return Err(Refused::TooLong {
                len: tx.payload.len(),
                max,
            });
        }
        if let TxTiming::At(t) = tx.timing {
            if self.unix_ns(t).rem_euclid(NS_PER_S) != 0 {
                return Err(Refused::Unsupported(format!(
                    "the Micro-Modem transmits on whole UTC seconds; mission time {t} ns is not one"
                )));
            }
        }
        self.queue.push_back(Request::Tx(tx));
        self.try_start(now_ns);
        Ok(())
    }

    fn range(&mut self, now_ns: u64, dest: u8) -> Result<(), Refused> {
        if dest == BROADCAST {
            return Err(Refused::Unsupported(
                "a two-way range needs one addressee".into(),
            ));
        }
        self.check_request(dest)?;
        self.queue.push_back(Request::Range(dest));
        self.try_start(now_ns);
        Ok(())
    }

    fn probe(&mut self, now_ns: u64) -> Result<(), Refused> {
        if !self.is_ready() {
            return Err(Refused::NotReady);
        }
        let waiting = matches!(self.active, Some(Active::Probe { .. }))
            || self.queue.iter().any(|r| matches!(r, Request::Probe));
        if !waiting {
            self.queue.push_back(Request::Probe);
            self.try_start(now_ns);
        }
        Ok(())
    }

    fn tick(&mut self, now_ns: u64) {
        if matches!(self.link, Link::Down) {
            return;
        }
        self.expire(now_ns);
        self.try_start(now_ns);
    }

    fn next_deadline_ns(&self) -> Option<u64> {
        if matches!(self.link, Link::Down) {
            return None;
        }
        let setup = self
            .setup_step()
            .and_then(|(s, _)| s.deadline.or(s.clock_at));
        let active = match &self.active {
            Some(Active::Tx(c)) => Some(c.deadline),
            Some(Active::Range { deadline, .. }) | Some(Active::Probe { deadline }) => {
                Some(*deadline)
            }
            None => None,
        };
        let head = match self.queue.front() {
            Some(Request::Tx(Transmission {
                timing: TxTiming::At(t),
                ..
            })) if self.is_ready() && self.active.is_none() && self.settle.is_none() => {
                Some(t.saturating_sub(SYNC_LEAD_NS))
            }
            _ => None,
        };
        let settle = self.settle.map(|s| s.until);
        let acks = self.acks.iter().map(|a| a.deadline).min();
        let rx = self.rx.as_ref().map(|rx| rx.deadline);
        [setup, active, head, settle, acks, rx]
            .into_iter()
            .flatten()
            .min()
    }

    fn poll_output(&mut self) -> Option<Vec<u8>> {
        self.output.pop_front()
    }

    fn poll_event(&mut self) -> Option<ModemEvent> {
        self.events.pop_front()
    }

    fn stats(&self) -> DriverStats {
        self.stats
    }
}

fn describe_step(step: &Step) -> String {
    match step {
        Step::Cfg { key, value } => format!("$CCCFG,{key},{value}"),
        Step::Clock => "the clock set".to_string(),
    }
}

/// Whether a configuration value echoed matches the one sent (numerically when both are numbers).
fn same_value(echoed: &str, sent: &str) -> bool {
    let echoed = echoed.trim();
    match (echoed.parse::<i64>(), sent.parse::<i64>()) {
        (Ok(a), Ok(b)) => a == b,
        _ => echoed.eq_ignore_ascii_case(sent),
    }
}

fn num<T: std::str::FromStr>(field: &str) -> Option<T> {
    field.trim().parse().ok()
}

/// The `$CACST` fields the driver uses, from either layout: Micro-Modem 1 (mode first) or a versioned
/// one (version ≥ 6 first, then the Micro-Modem 1 fields).
fn parse_cycle_stats(s: &Sentence) -> Option<CycleStats> {
    let first = num::<u32>(s.field(0)?)?;
    let offset = usize::from(first >= 6);
    let field = |i: usize| s.field(i + offset);
    Some(CycleStats {
        mode: num(field(0)?)?,
        toa: field(1)?.to_string(),
        nframes: field(17).and_then(num),
        nbad: field(18).and_then(num),
    })
}
