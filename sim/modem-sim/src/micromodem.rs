//! A simulated WHOI Micro-Modem 1 or 2 ([`SimMicroModem`]): the NMEA 0183 dialogue a real one holds
//! with its host, and what it puts in and takes from the water, as a sans-IO state machine.
//!
//! # What the host sees
//!
//! Host → modem sentences start `$CC`, modem → host `$CA`; every sentence the modem writes carries an
//! upper-case checksum and ends `\r\n`. Times in sentences are the modem's UTC clock, which reads the
//! mission's UTC (`epoch_unix_ns + t`) plus an offset: [`MicroModemConfig::boot_clock_offset_ns`] after
//! power-up, and whatever the host set it to after a clock set (zero when the host set it right).
//!
//! - **Power-up** ([`SimModem::host_connected`], [`SimModem::reboot`]): the modem ignores its serial
//!   input for [`MicroModemConfig::boot_ns`], then prints `$CAREV,HHMMSS,INIT,<firmware>` and
//!   `$CAREV,HHMMSS,AUV,<firmware>`. Its configuration returns to its defaults (SRC is the configured
//!   address, as if stored in NVRAM), its clock to the boot offset.
//! - **Configuration**: `$CCCFG,<key>,<value>` → `$CACFG,<key>,<value>`; `$CCCFQ,<key>|ALL` →
//!   `$CACFG` line(s). Keys are three upper-case characters on both generations, or dotted lower-case
//!   names (`timing.syncnav`) on the Micro-Modem 2 only; others get `$CAERR,…,NMEA,…`. SRC, TAT (ms),
//!   DTO (s), CST, XST, RXD, REV and the PPS-synchronous transmit switch (`SNV` on the Micro-Modem 1,
//!   `timing.syncnav` on the 2) change what the modem does.
//! - **Clock**: `$CCTMS,YYYY-MM-DDTHH:MM:SSZ,<mode>` (Micro-Modem 2) or `$CCCLK,Y,M,D,h,m,s` (both) names
//!   the time of the next PPS edge (the next whole UTC second; the modem's PPS comes from GPS). At that
//!   edge the clock takes the time and the modem answers `$CATMS,0,<time>Z` or `$CACLK,Y,M,D,h,m,s`.
//!   `$CCCLQ` → `$CACLK` with the time now.
//! - **Transmit cycle**: `$CCCYC,<cmd>,<adr1>,<adr2>,<rate>,<ack>,<nframes>` with ADR1 this modem →
//!   `$CACYC` echo; then per frame, [`MicroModemConfig::drq_ns`] later, `$CADRQ,HHMMSS,<src>,<dest>,
//!   <ack>,<max bytes>,<frame #>`, which the host answers with `$CCTXD,<src>,<dest>,<ack>,<hex>` →
//!   `$CATXD,<src>,<dest>,<ack>,<nbytes>`. No `$CCTXD` within DTO: `$CAERR,HHMMSS,CYC,03,DATA_TIMEOUT`
//!   and the cycle is dropped. An empty `$CCTXD` ends the data (frames so far are sent; none: nothing
//!   is). With the data complete the packet starts at once or, with PPS-synchronous transmit on, on
//!   the next PPS edge at or after that moment (and never while the modem is still transmitting). A
//!   `$CAXST` is printed at the end of each packet: at rate 0 the cycle-init packet and the data
//!   packet (two), at PSK rates one. A `$CCCYC` with ADR1 another modem (a poll) is echoed and
//!   otherwise ignored: the contract has no signal for a lone cycle-init packet.
//! - **Receive** (a data packet heard): `$CACYC,0,<src>,<dest>,<rate>,<ack>,<nframes>`, at rate 0 the
//!   cycle-init packet's `$CACST`, then, only if the packet is for this modem or the broadcast address
//!   0, `$CARXD,<src>,<dest>,<ack>,<frame #>,<hex>` per frame, then the data packet's `$CACST`. A
//!   modem hears every packet in range, so packets for others show as `$CACYC` and `$CACST` only (a
//!   real Micro-Modem prints cycle statistics for every packet it detects and passes data up only when
//!   it is addressed). `$CACST` is the Micro-Modem 1 layout (29 fields, time of arrival `HHmmss.ffff`)
//!   or the Micro-Modem 2 one (version 6 first, time of arrival `yyyyMMddHHmmss.uuuuuu`); the time of
//!   arrival is the first arrival of the packet on the modem's clock. An acknowledgement requested by
//!   a unicast packet for this modem is sent by the modem itself, one [`EmissionKind::Ack`] per frame,
//!   the first TAT after the packet ended; the sender prints `$CAACK,<acker>,<sender>,<frame #>,1`.
//! - **Garbled** packet: `$CAMSG,BAD_CRC,<packet type>` (data packets) and a `$CACST` with mode 1.
//! - **Two-way ping**: `$CCMPC,<src>,<dest>` → `$CAMPC` echo and a [`EmissionKind::Ping`]; the addressee
//!   prints `$CAMPA,<src>,<dest>` and replies by itself TAT after the ping ended; the originator prints
//!   `$CAMPR,<dest>,<src>,<TT>`, TT = (reply arrival − ping start − ping duration − TAT) / 2, the
//!   one-way travel time in seconds with 4 decimals, or `$CAMPR,<dest>,<src>,` (empty TT) after
//!   [`MicroModemConfig::ping_timeout_ns`]. Both print a `$CACST` for the mini-packet they heard.
//! - **Errors**: a `$CC` sentence the firmware does not know: `$CAERR,HHMMSS,NMEA,12,Unknown command`;
//!   a wrong checksum: `$CAERR,HHMMSS,NMEA,02,Bad checksum`; a malformed sentence or arguments:
//!   `$CAERR,HHMMSS,NMEA,01,Bad NMEA sentence` / `…,NMEA,10,Bad arguments`; a `$CCTXD` no `$CADRQ`
//!   asked for: `$CAERR,HHMMSS,TXD,01,No data requested` (a real modem would buffer it for the next
//!   cycle), one longer than the frame: `…,TXD,02,Too much data for the frame`. Lines without `$` (line
//!   noise) and sentences from other talkers (`$GP…`) are ignored; a line longer than
//!   [`MAX_LINE`] bytes is dropped with `$CAERR,HHMMSS,NMEA,03,Line too long`.
//!
//! Serial-line time (19200 baud) is not modelled: replies come [`MicroModemConfig::reply_ns`] after
//! the command.
//!
//! # Addresses
//!
//! The modem's broadcast is 0; in the water it is [`BROADCAST`]. Emissions carry this modem's SRC.
//!
//! # Packet durations
//!
//! [`PacketDurations`]: a packet lasts a fixed part (detection preamble, probe, headers) plus its frames
//! at the rate's bit rate, counted as full frames (the modem sends the frame size of the rate). The
//! bit rates of [`PacketDurations::realistic`] are the nominal ones of the rates as WHOI names them
//! (rate 0: 80 bit/s FH-FSK; 1: 250, 2: 500, 3: 1200 bit/s spread PSK; 4: 1300, 5: 5300 bit/s
//! rate-block-coded PSK; 6, Micro-Modem 2 only, 2400 bit/s: an assumption), so a rate-0 packet of
//! one 32-byte frame is 3.2 s of data plus its preamble.

use std::collections::{BTreeMap, VecDeque};

use crate::{Emission, EmissionKind, Outcome, SimModem, BROADCAST};

/// The Micro-Modem's broadcast address on the wire.
pub const MODEM_BROADCAST: u8 = 0;

/// The longest host line accepted (bytes, without its end). A `$CCTXD` with a 256-byte frame is about
/// 530 bytes.
pub const MAX_LINE: usize = 1024;

/// The most writes to the host kept while the host does not read them; later ones are dropped (a full
/// serial buffer).
pub const MAX_HOST_BACKLOG: usize = 4096;

/// The most scheduled actions kept; later replies are dropped.
const MAX_TIMERS: usize = 4096;

const NS_PER_S: i128 = 1_000_000_000;

/// Which Micro-Modem.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Generation {
    /// Micro-Modem 1: `$CCCLK`, `$CACST` version 0, the `SNV` key.
    Mm1,
    /// Micro-Modem 2: `$CCTMS` (and `$CCCLK`), `$CACST` version 6, `timing.syncnav`.
    Mm2,
}

/// How long one packet of a rate lasts: `fixed_ns` + the bits of its full frames at `bits_per_s`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RateTiming {
    /// The part that does not depend on the data: detection preamble, probe, headers, CRCs (ns).
    pub fixed_ns: u64,
    /// The data bit rate (bit/s); 0 is taken as 1.
    pub bits_per_s: u32,
}

/// The durations of the modem's packets (see the module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct PacketDurations {
    /// Rate 0 only: the FSK cycle-initialisation packet sent before the data packet (ns).
    pub cycle_init_ns: u64,
    /// Rate 0 only: the gap between the cycle-init packet and the data packet (ns).
    pub cycle_gap_ns: u64,
    /// A mini-packet: ping, ping reply, acknowledgement (ns).
    pub mini_ns: u64,
    /// The data packet of each rate, 0 to 6.
    pub rates: [RateTiming; 7],
}

impl PacketDurations {
    /// Durations at the rates' nominal bit rates: a rate-0 cycle of one frame is 1.0 s cycle init,
    /// 0.3 s gap, 0.5 s + 3.2 s data packet (5.0 s); PSK packets have a 1.0 s fixed part; mini-packets
    /// last 0.5 s.
    pub fn realistic() -> Self {
        let psk = |bits_per_s| RateTiming {
            fixed_ns: 1_000_000_000,
            bits_per_s,
        };
        PacketDurations {
            cycle_init_ns: 1_000_000_000,
            cycle_gap_ns: 300_000_000,
            mini_ns: 500_000_000,
            rates: [
                RateTiming {
                    fixed_ns: 500_000_000,
                    bits_per_s: 80,
                },
                psk(250),
                psk(500),
                psk(1200),
                psk(1300),
                psk(5300),
                psk(2400),
            ],
        }
    }

    /// The data packet of `nframes` frames at `rate` (ns); a rate past 6 is taken as 6.
    pub fn data_packet_ns(&self, rate: u8, nframes: usize) -> u64 {
        let timing = self.rates[usize::from(rate.min(6))];
        let (_, frame_bytes) = rate_frames(rate).unwrap_or((1, 32));
        let bits = (nframes as u128) * (frame_bytes as u128) * 8;
        let data_ns = bits * 1_000_000_000 / u128::from(timing.bits_per_s.max(1));
        timing
            .fixed_ns
            .saturating_add(u64::try_from(data_ns).unwrap_or(u64::MAX))
    }

    /// A whole transmit cycle: at rate 0 cycle init + gap + data packet, else the data packet (ns).
    pub fn cycle_ns(&self, rate: u8, nframes: usize) -> u64 {
        let data = self.data_packet_ns(rate, nframes);
        if rate == 0 {
            self.cycle_prefix_ns().saturating_add(data)
        } else {
            data
        }
    }

    /// Rate 0: how long after the cycle's start its data packet starts (ns).
    fn cycle_prefix_ns(&self) -> u64 {
        self.cycle_init_ns.saturating_add(self.cycle_gap_ns)
    }
}

impl Default for PacketDurations {
    fn default() -> Self {
        Self::realistic()
    }
}

/// Frames per packet and bytes per frame at a rate (the User's Guide's table); `None` past rate 6.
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

/// How a [`SimMicroModem`] is built.
#[derive(Clone, Debug, PartialEq)]
pub struct MicroModemConfig {
    /// The modem's address (SRC) at power-up: node n is modem n + 1.
    pub address: u8,
    /// Unix time of the mission epoch (ns).
    pub epoch_unix_ns: i64,
    /// Micro-Modem 1 or 2.
    pub generation: Generation,
    /// The firmware version printed in `$CAREV`.
    pub firmware: String,
    /// Turnaround time at power-up (TAT, ns): from the end of a packet heard to the acknowledgement or
    /// ping reply.
    pub tat_ns: u64,
    /// Data timeout at power-up (DTO, ns): how long a `$CADRQ` waits for its `$CCTXD`.
    pub dto_ns: u64,
    /// Packet durations.
    pub durations: PacketDurations,
    /// How long the modem is deaf and mute after power-up (ns).
    pub boot_ns: u64,
    /// How long after a command its reply comes (ns).
    pub reply_ns: u64,
    /// How long after the `$CACYC` (or the previous `$CATXD`) a `$CADRQ` comes (ns).
    pub drq_ns: u64,
    /// How long a two-way ping waits for its reply (ns).
    pub ping_timeout_ns: u64,
    /// The modem clock's error (ns) at power-up, until the host sets it.
    pub boot_clock_offset_ns: i64,
}

impl MicroModemConfig {
    /// A modem with the guide's defaults: TAT 50 ms, DTO 2 s, realistic durations, 1 s boot, replies
    /// after 5 ms, data requests after 20 ms, a 4 s ping timeout (≈ 3 km), a correct clock at boot.
    /// Firmware "2.0.27087" (Micro-Modem 2) or "0.94.0.52" (Micro-Modem 1).
    pub fn new(address: u8, epoch_unix_ns: i64, generation: Generation) -> Self {
        MicroModemConfig {
            address,
            epoch_unix_ns,
            generation,
            firmware: match generation {
                Generation::Mm1 => "0.94.0.52".to_string(),
                Generation::Mm2 => "2.0.27087".to_string(),
            },
            tat_ns: 50_000_000,
            dto_ns: 2_000_000_000,
            durations: PacketDurations::realistic(),
            boot_ns: 1_000_000_000,
            reply_ns: 5_000_000,
            drq_ns: 20_000_000,
            ping_timeout_ns: 4_000_000_000,
            boot_clock_offset_ns: 0,
        }
    }

    /// How long one period of two-way ranging keeps the water busy with the AUVs `range_m` from the
    /// beacon (ns): the beacon's rate-0 ping cycle of one frame, the AUV's interrogation and the
    /// beacon's reply (two mini-packets, TAT between), the AUV's report of `report_bytes` at `rate`,
    /// and the four travel times between them. If it is longer than the period, the report runs into
    /// the next ping at the beacon, which cannot hear while it transmits.
    pub fn two_way_period_ns(
        &self,
        rate: u8,
        report_bytes: usize,
        range_m: f64,
        c_mps: f64,
    ) -> u64 {
        let d = &self.durations;
        let frame_bytes = rate_frames(rate).map_or(32, |(_, bytes)| bytes);
        let report_frames = report_bytes.div_ceil(frame_bytes).max(1);
        let travel_ns = (range_m.max(0.0) / c_mps * 1e9).round() as u64;
        d.cycle_ns(0, 1)
            .saturating_add(2 * d.mini_ns)
            .saturating_add(self.tat_ns)
            .saturating_add(d.cycle_ns(rate, report_frames))
            .saturating_add(4 * travel_ns)
    }
}

/// Something the modem will do at a time.
#[derive(Clone, Debug)]
enum Action {
    /// Write these bytes to the host.
    Say(Vec<u8>),
    /// Power-up is over.
    Booted,
    /// Ask for a frame of cycle `cycle`.
    DataRequest { cycle: u64, frame: usize },
    /// The frame asked for has not come.
    DataTimeout { cycle: u64, frame: usize },
    /// Start a transmission (its start is the action's time, or now if later).
    Transmit(Box<Planned>),
    /// Print transmit statistics for a packet that just ended.
    Xst(Box<Xst>),
    /// A ping got no reply.
    PingTimeout { id: u64 },
    /// The PPS edge after a clock set: the clock takes `unix_ns`.
    ClockEdge { unix_ns: i128, tms: bool },
}

/// A transmission waiting for its start.
#[derive(Clone, Debug)]
struct Planned {
    emission: Emission,
    /// Transmit statistics per packet: (offset from the start of the packet's own start, its duration,
    /// the statistics).
    xst: Vec<(u64, u64, Xst)>,
    /// For a ping: its id.
    ping: Option<u64>,
}

/// The fields of one `$CAXST`.
#[derive(Clone, Debug)]
struct Xst {
    tot_unix_ns: i128,
    rate: u8,
    src: u8,
    dest: u8,
    ack: bool,
    nframes: usize,
    packet_type: u8,
    nbytes: usize,
}

/// The cycle being filled with data.
#[derive(Clone, Debug)]
struct TxCycle {
    id: u64,
    dest: u8,
    rate: u8,
    ack: bool,
    nframes: usize,
    frame_bytes: usize,
    frames: Vec<Vec<u8>>,
    frame_acks: Vec<bool>,
    /// The frame whose `$CADRQ` is out.
    awaiting: Option<usize>,
}

/// A ping waiting for its reply.
#[derive(Clone, Copy, Debug)]
struct PendingPing {
    id: u64,
    target: u8,
    start_ns: u64,
    duration_ns: u64,
}

/// A simulated WHOI Micro-Modem (see the module documentation).
#[derive(Debug)]
pub struct SimMicroModem {
    cfg: MicroModemConfig,
    booted: bool,
    settings: BTreeMap<String, String>,
    src: u8,
    tat_ns: u64,
    dto_ns: u64,
    clock_offset_ns: i128,
    clock_set: bool,
    line: Vec<u8>,
    discarding: bool,
    host: VecDeque<Vec<u8>>,
    emissions: VecDeque<Emission>,
    timers: Vec<(u64, u64, Action)>,
    seq: u64,
    cycle: Option<TxCycle>,
    next_id: u64,
    tx_busy_until: u64,
    ping: Option<PendingPing>,
}

impl SimMicroModem {
    /// A modem, powered off until [`SimModem::host_connected`] or [`SimModem::reboot`].
    pub fn new(cfg: MicroModemConfig) -> Self {
        let mut modem = SimMicroModem {
            booted: false,
            settings: BTreeMap::new(),
            src: cfg.address,
            tat_ns: cfg.tat_ns,
            dto_ns: cfg.dto_ns,
            clock_offset_ns: i128::from(cfg.boot_clock_offset_ns),
            clock_set: false,
            line: Vec::new(),
            discarding: false,
            host: VecDeque::new(),
            emissions: VecDeque::new(),
            timers: Vec::new(),
            seq: 0,
            cycle: None,
            next_id: 0,
            tx_busy_until: 0,
            ping: None,
            cfg,
        };
        modem.reset_settings();
        modem
    }

    /// The configuration the modem was built with.
    pub fn config(&self) -> &MicroModemConfig {
        &self.cfg
    }

    /// The modem clock's error now (ns): its UTC minus the mission's.
    pub fn clock_offset_ns(&self) -> i128 {
        self.clock_offset_ns
    }

    /// Whether the host has set the clock since power-up.
    pub fn clock_set(&self) -> bool {
        self.clock_set
    }

    /// Whether PPS-synchronous transmit is on.
    pub fn sync_transmit(&self) -> bool {
        self.setting_on(self.sync_key())
    }

    /// A configuration value, by key as the host names it (`SRC`, `timing.syncnav`).
    pub fn setting(&self, key: &str) -> Option<&str> {
        self.settings.get(&canonical_key(key)).map(String::as_str)
    }

    // ----- plumbing -----

    fn reset_settings(&mut self) {
        self.settings.clear();
        let tat_ms = (self.cfg.tat_ns / 1_000_000).to_string();
        let dto_s = (self.cfg.dto_ns / 1_000_000_000).to_string();
        for (key, value) in [
            ("SRC", self.cfg.address.to_string()),
            ("CST", "1".into()),
            ("CTO", "10".into()),
            ("DTO", dto_s),
            ("REV", "1".into()),
            ("RXD", "1".into()),
            ("SNV", "0".into()),
            ("TAT", tat_ms),
            ("XST", "1".into()),
        ] {
            self.settings.insert(key.to_string(), value);
        }
        if self.cfg.generation == Generation::Mm2 {
            self.settings
                .insert("timing.syncnav".to_string(), "0".to_string());
        }
        self.src = self.cfg.address;
        self.tat_ns = self.cfg.tat_ns;
        self.dto_ns = self.cfg.dto_ns;
    }

    fn sync_key(&self) -> &'static str {
        match self.cfg.generation {
            Generation::Mm1 => "SNV",
            Generation::Mm2 => "timing.syncnav",
        }
    }

    fn setting_on(&self, key: &str) -> bool {
        self.settings
            .get(key)
            .is_some_and(|v| v.trim().parse::<i64>().is_ok_and(|n| n != 0))
    }

    fn at(&mut self, t: u64, action: Action) {
        if self.timers.len() >= MAX_TIMERS {
            tracing::warn!("simulated Micro-Modem: too many scheduled actions, one dropped");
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

    /// Write a sentence to the host at `t` (now if `t` ≤ now).
    fn say_at(&mut self, now: u64, t: u64, address: &str, fields: &[&str]) {
        let bytes = sentence(address, fields).into_bytes();
        if t <= now {
            self.push_host(bytes);
        } else {
            self.at(t, Action::Say(bytes));
        }
    }

    fn say(&mut self, now: u64, address: &str, fields: &[&str]) {
        self.say_at(now, now, address, fields);
    }

    fn reply(&mut self, now: u64, address: &str, fields: &[&str]) {
        let t = now.saturating_add(self.cfg.reply_ns);
        self.say_at(now, t, address, fields);
    }

    fn error(&mut self, now: u64, module: &str, number: &str, text: &str) {
        let t = now.saturating_add(self.cfg.reply_ns);
        let hms = self.hhmmss(t);
        self.say_at(now, t, "CAERR", &[&hms, module, number, text]);
    }

    fn fresh_id(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }

    /// The modem clock (Unix ns) at mission time `t`.
    fn modem_unix_ns(&self, t: u64) -> i128 {
        i128::from(self.cfg.epoch_unix_ns) + i128::from(t) + self.clock_offset_ns
    }

    fn hhmmss(&self, t: u64) -> String {
        let c = Civil::of(self.modem_unix_ns(t));
        format!("{:02}{:02}{:02}", c.hour, c.minute, c.second)
    }

    /// The first PPS edge (whole second of true UTC) at or after mission time `t`.
    fn pps_edge_at_or_after(&self, t: u64) -> u64 {
        let unix = i128::from(self.cfg.epoch_unix_ns) + i128::from(t);
        let rem = unix.rem_euclid(NS_PER_S);
        if rem == 0 {
            t
        } else {
            t.saturating_add(u64::try_from(NS_PER_S - rem).unwrap_or(0))
        }
    }

    /// The time-of-arrival mode field: 3 (PPS and a set clock) or 2 (PPS, clock not set).
    fn clock_mode(&self) -> &'static str {
        if self.clock_set {
            "3"
        } else {
            "2"
        }
    }

    fn to_wire(water: u8) -> u8 {
        if water == BROADCAST {
            MODEM_BROADCAST
        } else {
            water
        }
    }

    fn to_water(wire: u8) -> u8 {
        if wire == MODEM_BROADCAST {
            BROADCAST
        } else {
            wire
        }
    }

    fn power_up(&mut self, now: u64) {
        self.booted = false;
        self.reset_settings();
        self.clock_offset_ns = i128::from(self.cfg.boot_clock_offset_ns);
        self.clock_set = false;
        self.line.clear();
        self.discarding = false;
        self.host.clear();
        self.emissions.clear();
        self.timers.clear();
        self.cycle = None;
        self.ping = None;
        self.tx_busy_until = now;
        self.at(now.saturating_add(self.cfg.boot_ns), Action::Booted);
        if self.cfg.boot_ns == 0 {
            self.tick(now);
        }
    }

    // ----- host input -----

    fn on_line(&mut self, now: u64, line: &[u8]) {
        let Some(start) = line.iter().rposition(|&b| b == b'$') else {
            return;
        };
        match parse_sentence(&line[start..]) {
            Err(SentenceError::Checksum) => self.error(now, "NMEA", "02", "Bad checksum"),
            Err(SentenceError::Malformed) => self.error(now, "NMEA", "01", "Bad NMEA sentence"),
            Ok((address, fields)) => {
                if !address.starts_with("CC") {
                    return;
                }
                let fields: Vec<&str> = fields.iter().map(|f| f.trim()).collect();
                let handled = match &address[2..] {
                    "CFG" => self.on_cfg(now, &fields),
                    "CFQ" => self.on_cfq(now, &fields),
                    "TMS" if self.cfg.generation == Generation::Mm2 => self.on_tms(now, &fields),
                    "CLK" => self.on_clk(now, &fields),
                    "CLQ" => {
                        self.say_clock(now, now.saturating_add(self.cfg.reply_ns), false);
                        Some(())
                    }
                    "CYC" => self.on_cyc(now, &fields),
                    "TXD" => self.on_txd(now, &fields),
                    "MPC" => self.on_mpc(now, &fields),
                    _ => {
                        self.error(now, "NMEA", "12", "Unknown command");
                        return;
                    }
                };
                if handled.is_none() {
                    self.error(now, "NMEA", "10", "Bad arguments");
                }
            }
        }
    }

    fn on_cfg(&mut self, now: u64, fields: &[&str]) -> Option<()> {
        let (key, value) = (*fields.first()?, *fields.get(1)?);
        let key = canonical_key(key);
        if !self.key_known(&key) || value.is_empty() || value.len() > 32 {
            return None;
        }
        let number = value.parse::<i64>().ok();
        match key.as_str() {
            "SRC" => {
                self.src = number
                    .and_then(|n| u8::try_from(n).ok())
                    .filter(|&a| a <= 127)?
            }
            "TAT" => self.tat_ns = u64::try_from(number?).ok()?.checked_mul(1_000_000)?,
            "DTO" => self.dto_ns = u64::try_from(number?).ok()?.checked_mul(1_000_000_000)?,
            "CST" | "XST" | "RXD" | "REV" | "SNV" | "CTO" => {
                number?;
            }
            "timing.syncnav" => {
                number?;
            }
            _ => {}
        }
        let value = match number {
            Some(n) => n.to_string(),
            None => value.to_string(),
        };
        self.settings.insert(key.clone(), value.clone());
        self.reply(now, "CACFG", &[&key, &value]);
        Some(())
    }

    fn on_cfq(&mut self, now: u64, fields: &[&str]) -> Option<()> {
        let key = canonical_key(fields.first()?);
        let t = now.saturating_add(self.cfg.reply_ns);
        if key == "ALL" {
            let all: Vec<(String, String)> = self
                .settings
                .iter()
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            for (k, v) in all {
                self.say_at(now, t, "CACFG", &[&k, &v]);
            }
            return Some(());
        }
        let value = self.settings.get(&key)?.clone();
        self.say_at(now, t, "CACFG", &[&key, &value]);
        Some(())
    }

    fn key_known(&self, key: &str) -> bool {
        let legacy = key.len() == 3
            && key
                .bytes()
                .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit());
        let dotted = self.cfg.generation == Generation::Mm2
            && key.contains('.')
            && key.len() <= 40
            && key
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'.' || b == b'_');
        legacy || dotted
    }

    fn on_tms(&mut self, now: u64, fields: &[&str]) -> Option<()> {
        let unix_ns = parse_iso(fields.first()?)?;
        self.schedule_clock_set(now, unix_ns, true);
        Some(())
    }

    fn on_clk(&mut self, now: u64, fields: &[&str]) -> Option<()> {
        if fields.len() < 6 {
            return None;
        }
        let n = |i: usize| fields[i].parse::<i64>().ok();
        let civil = Civil {
            year: n(0)?,
            month: u32::try_from(n(1)?).ok()?,
            day: u32::try_from(n(2)?).ok()?,
            hour: u32::try_from(n(3)?).ok()?,
            minute: u32::try_from(n(4)?).ok()?,
            second: u32::try_from(n(5)?).ok()?,
        };
        let unix_ns = civil.unix_ns()?;
        self.schedule_clock_set(now, unix_ns, false);
        Some(())
    }

    fn schedule_clock_set(&mut self, now: u64, unix_ns: i128, tms: bool) {
        // The PPS edge after now: the time named is that edge's.
        let edge = self.pps_edge_at_or_after(now.saturating_add(1));
        self.at(edge, Action::ClockEdge { unix_ns, tms });
    }

    fn say_clock(&mut self, now: u64, t: u64, tms: bool) {
        let c = Civil::of(self.modem_unix_ns(t));
        if tms {
            let iso = format!(
                "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}Z",
                c.year, c.month, c.day, c.hour, c.minute, c.second
            );
            self.say_at(now, t, "CATMS", &["0", &iso]);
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
            self.say_at(now, t, "CACLK", &refs);
        }
    }

    fn on_cyc(&mut self, now: u64, fields: &[&str]) -> Option<()> {
        if fields.len() < 6 {
            return None;
        }
        let n = |i: usize| fields[i].parse::<u8>().ok();
        let (cmd, adr1, adr2, rate, ack, nframes) = (n(0)?, n(1)?, n(2)?, n(3)?, n(4)?, n(5)?);
        let max_rate = match self.cfg.generation {
            Generation::Mm1 => 5,
            Generation::Mm2 => 6,
        };
        if rate > max_rate || adr1 > 127 || adr2 > 127 {
            return None;
        }
        let (max_frames, frame_bytes) = rate_frames(rate)?;
        if nframes == 0 || usize::from(nframes) > max_frames {
            return None;
        }
        let echo = [cmd, adr1, adr2, rate, ack, nframes].map(|v| v.to_string());
        let refs: Vec<&str> = echo.iter().map(String::as_str).collect();
        self.reply(now, "CACYC", &refs);
        if adr1 != self.src {
            // A poll: the contract has no signal for a lone cycle-init packet.
            return Some(());
        }
        let id = self.fresh_id();
        self.cycle = Some(TxCycle {
            id,
            dest: adr2,
            rate,
            ack: ack != 0,
            nframes: usize::from(nframes),
            frame_bytes,
            frames: Vec::new(),
            frame_acks: Vec::new(),
            awaiting: None,
        });
        let t = now
            .saturating_add(self.cfg.reply_ns)
            .saturating_add(self.cfg.drq_ns);
        self.at(
            t,
            Action::DataRequest {
                cycle: id,
                frame: 1,
            },
        );
        Some(())
    }

    fn on_txd(&mut self, now: u64, fields: &[&str]) -> Option<()> {
        if fields.len() < 3 {
            return None;
        }
        let ack_field = fields[2].parse::<u8>().ok()?;
        let hex = fields.get(3).copied().unwrap_or("");
        let data = hex_decode(hex)?;
        let awaiting = self.cycle.as_ref().and_then(|c| c.awaiting);
        let Some(frame) = awaiting else {
            self.error(now, "TXD", "01", "No data requested");
            return Some(());
        };
        let (frame_bytes, src, dest) = match &self.cycle {
            Some(c) => (c.frame_bytes, self.src, c.dest),
            None => return Some(()),
        };
        if data.len() > frame_bytes {
            self.error(now, "TXD", "02", "Too much data for the frame");
            return Some(());
        }
        let nbytes = data.len();
        let cycle = self.cycle.as_mut()?;
        cycle.awaiting = None;
        let empty = data.is_empty();
        if !empty {
            cycle.frames.push(data);
            cycle.frame_acks.push(ack_field != 0);
        }
        let more = !empty && frame < cycle.nframes;
        let id = cycle.id;
        let confirm = [
            src.to_string(),
            dest.to_string(),
            ack_field.to_string(),
            nbytes.to_string(),
        ];
        let refs: Vec<&str> = confirm.iter().map(String::as_str).collect();
        self.reply(now, "CATXD", &refs);
        let after = now.saturating_add(self.cfg.reply_ns);
        if more {
            self.at(
                after.saturating_add(self.cfg.drq_ns),
                Action::DataRequest {
                    cycle: id,
                    frame: frame + 1,
                },
            );
        } else if let Some(cycle) = self.cycle.take() {
            self.plan_cycle(after, cycle);
        }
        Some(())
    }

    /// The cycle's data is complete at `ready`: plan its transmission.
    fn plan_cycle(&mut self, ready: u64, cycle: TxCycle) {
        if cycle.frames.is_empty() {
            return;
        }
        let nframes = cycle.frames.len();
        let durations = &self.cfg.durations;
        let duration = durations.cycle_ns(cycle.rate, nframes);
        let wants_ack = cycle.dest != MODEM_BROADCAST && cycle.frame_acks.iter().any(|&a| a);
        let frames: Vec<usize> = cycle.frames.iter().map(Vec::len).collect();
        let payload: Vec<u8> = cycle.frames.concat();
        let packet_type = if cycle.rate == 0 { 1 } else { 3 };
        let xst = |nframes: usize, nbytes: usize| Xst {
            tot_unix_ns: 0,
            rate: cycle.rate,
            src: self.src,
            dest: cycle.dest,
            ack: cycle.ack,
            nframes,
            packet_type,
            nbytes,
        };
        let data_ns = durations.data_packet_ns(cycle.rate, nframes);
        let xsts = if cycle.rate == 0 {
            vec![
                (0, durations.cycle_init_ns, xst(0, 0)),
                (
                    durations.cycle_prefix_ns(),
                    data_ns,
                    xst(nframes, payload.len()),
                ),
            ]
        } else {
            vec![(0, data_ns, xst(nframes, payload.len()))]
        };
        let emission = Emission {
            from: self.src,
            dest: Self::to_water(cycle.dest),
            start_ns: 0,
            duration_ns: duration,
            kind: EmissionKind::Data { ack: wants_ack },
            payload,
            frames,
            rate: cycle.rate,
        };
        let sync = self.sync_transmit();
        self.plan_transmission(ready, sync, emission, xsts, None);
    }

    /// Put a transmission on the schedule: at `earliest`, or when the transmitter is free, or on the
    /// next PPS edge after that when `sync`.
    fn plan_transmission(
        &mut self,
        earliest: u64,
        sync: bool,
        emission: Emission,
        xst: Vec<(u64, u64, Xst)>,
        ping: Option<u64>,
    ) {
        let mut start = earliest.max(self.tx_busy_until);
        if sync {
            start = self.pps_edge_at_or_after(start);
        }
        self.tx_busy_until = start.saturating_add(emission.duration_ns);
        self.at(
            start,
            Action::Transmit(Box::new(Planned {
                emission,
                xst,
                ping,
            })),
        );
    }

    fn on_mpc(&mut self, now: u64, fields: &[&str]) -> Option<()> {
        if fields.len() < 2 {
            return None;
        }
        let src = fields[0].parse::<u8>().ok()?;
        let dest = fields[1].parse::<u8>().ok()?;
        if dest > 127 || src > 127 {
            return None;
        }
        let echo = [src.to_string(), dest.to_string()];
        self.reply(now, "CAMPC", &[&echo[0], &echo[1]]);
        let id = self.fresh_id();
        let duration = self.cfg.durations.mini_ns;
        let emission = Emission {
            from: self.src,
            dest: Self::to_water(dest),
            start_ns: 0,
            duration_ns: duration,
            kind: EmissionKind::Ping,
            payload: Vec::new(),
            frames: Vec::new(),
            rate: 0,
        };
        let xst = Xst {
            tot_unix_ns: 0,
            rate: 0,
            src: self.src,
            dest,
            ack: false,
            nframes: 0,
            packet_type: 2,
            nbytes: 0,
        };
        self.ping = Some(PendingPing {
            id,
            target: dest,
            start_ns: u64::MAX,
            duration_ns: duration,
        });
        let t = now.saturating_add(self.cfg.reply_ns);
        self.plan_transmission(t, false, emission, vec![(0, duration, xst)], Some(id));
        Some(())
    }

    // ----- actions -----

    fn act(&mut self, now: u64, due: u64, action: Action) {
        match action {
            Action::Say(bytes) => self.push_host(bytes),
            Action::Booted => {
                self.booted = true;
                let fw = self.cfg.firmware.clone();
                let hms = self.hhmmss(now);
                self.say(now, "CAREV", &[&hms, "INIT", &fw]);
                self.say(now, "CAREV", &[&hms, "AUV", &fw]);
            }
            Action::DataRequest { cycle, frame } => {
                let Some(c) = self.cycle.as_mut().filter(|c| c.id == cycle) else {
                    return;
                };
                c.awaiting = Some(frame);
                let fields = [
                    self.src.to_string(),
                    c.dest.to_string(),
                    u8::from(c.ack).to_string(),
                    c.frame_bytes.to_string(),
                    frame.to_string(),
                ];
                let hms = self.hhmmss(now);
                let mut refs: Vec<&str> = vec![&hms];
                refs.extend(fields.iter().map(String::as_str));
                self.say(now, "CADRQ", &refs);
                let t = now.saturating_add(self.dto_ns);
                self.at(t, Action::DataTimeout { cycle, frame });
            }
            Action::DataTimeout { cycle, frame } => {
                let late = self
                    .cycle
                    .as_ref()
                    .is_some_and(|c| c.id == cycle && c.awaiting == Some(frame));
                if late {
                    self.cycle = None;
                    let hms = self.hhmmss(now);
                    self.say(now, "CAERR", &[&hms, "CYC", "03", "DATA_TIMEOUT"]);
                }
            }
            Action::Transmit(planned) => self.transmit(now, due, *planned),
            Action::Xst(xst) => self.say_xst(now, &xst),
            Action::PingTimeout { id } => {
                if let Some(p) = self.ping.filter(|p| p.id == id) {
                    self.ping = None;
                    let (target, own) = (p.target.to_string(), self.src.to_string());
                    self.say(now, "CAMPR", &[&target, &own, ""]);
                }
            }
            Action::ClockEdge { unix_ns, tms } => {
                self.clock_offset_ns =
                    unix_ns - i128::from(self.cfg.epoch_unix_ns) - i128::from(due);
                self.clock_set = true;
                self.say_clock(now, now, tms);
            }
        }
    }

    fn transmit(&mut self, now: u64, due: u64, planned: Planned) {
        let start = due.max(now);
        let Planned {
            mut emission,
            xst,
            ping,
        } = planned;
        emission.start_ns = start;
        emission.from = self.src;
        let end = start.saturating_add(emission.duration_ns);
        self.tx_busy_until = self.tx_busy_until.max(end);
        if self.setting_on("XST") {
            for (offset, duration, mut stats) in xst {
                let packet_start = start.saturating_add(offset);
                stats.tot_unix_ns = self.modem_unix_ns(packet_start);
                self.at(
                    packet_start.saturating_add(duration),
                    Action::Xst(Box::new(stats)),
                );
            }
        }
        if let Some(id) = ping {
            if let Some(p) = self.ping.as_mut().filter(|p| p.id == id) {
                p.start_ns = start;
                let t = start.saturating_add(self.cfg.ping_timeout_ns);
                self.at(t, Action::PingTimeout { id });
            }
        }
        self.emissions.push_back(emission);
    }

    fn say_xst(&mut self, now: u64, x: &Xst) {
        let c = Civil::of(x.tot_unix_ns);
        let date = format!("{:04}{:02}{:02}", c.year, c.month, c.day);
        let frac = x.tot_unix_ns.rem_euclid(NS_PER_S);
        let time = match self.cfg.generation {
            Generation::Mm1 => format!(
                "{:02}{:02}{:02}.{:04}",
                c.hour,
                c.minute,
                c.second,
                frac / 100_000
            ),
            Generation::Mm2 => format!(
                "{:02}{:02}{:02}.{:06}",
                c.hour,
                c.minute,
                c.second,
                frac / 1_000
            ),
        };
        let mut fields: Vec<String> = Vec::new();
        if self.cfg.generation == Generation::Mm2 {
            fields.push("6".into());
        }
        fields.extend([
            date,
            time,
            self.clock_mode().to_string(),
            "0".into(),     // transmit mode: successful
            "200".into(),   // probe length
            "5000".into(),  // bandwidth (Hz)
            "25000".into(), // carrier (Hz)
            x.rate.to_string(),
            x.src.to_string(),
            x.dest.to_string(),
            u8::from(x.ack).to_string(),
            x.nframes.to_string(),
            x.nframes.to_string(),
            x.packet_type.to_string(),
            x.nbytes.to_string(),
        ]);
        let refs: Vec<&str> = fields.iter().map(String::as_str).collect();
        self.say(now, "CAXST", &refs);
    }

    // ----- what the water brings -----

    fn heard(&mut self, now: u64, e: Emission, arrival_ns: u64, end_ns: u64) {
        let from = Self::to_wire(e.from);
        let dest = Self::to_wire(e.dest);
        match e.kind {
            EmissionKind::Data { ack } => self.heard_data(now, &e, ack, arrival_ns, end_ns),
            EmissionKind::Ack { frame } => {
                if dest == self.src && dest != MODEM_BROADCAST {
                    let f = [from.to_string(), dest.to_string(), frame.to_string()];
                    self.say(now, "CAACK", &[&f[0], &f[1], &f[2], "1"]);
                }
            }
            EmissionKind::Ping => {
                if dest == self.src && dest != MODEM_BROADCAST {
                    let f = [from.to_string(), dest.to_string()];
                    self.say(now, "CAMPA", &[&f[0], &f[1]]);
                    self.say_cst(now, &Cst::mini(arrival_ns, from, dest));
                    let reply = Emission {
                        from: self.src,
                        dest: Self::to_water(from),
                        start_ns: 0,
                        duration_ns: self.cfg.durations.mini_ns,
                        kind: EmissionKind::PingReply,
                        payload: Vec::new(),
                        frames: Vec::new(),
                        rate: 0,
                    };
                    let t = end_ns.max(now).saturating_add(self.tat_ns);
                    self.plan_transmission(t, false, reply, Vec::new(), None);
                }
            }
            EmissionKind::PingReply => {
                let Some(p) = self.ping.filter(|p| p.target == from && dest == self.src) else {
                    return;
                };
                self.ping = None;
                let round_ns = i128::from(arrival_ns)
                    - i128::from(p.start_ns)
                    - i128::from(p.duration_ns)
                    - i128::from(self.tat_ns);
                let one_way_s = (round_ns.max(0) as f64) / 2e9;
                let tt = format!("{one_way_s:.4}");
                let f = [from.to_string(), dest.to_string()];
                self.say(now, "CAMPR", &[&f[0], &f[1], &tt]);
                self.say_cst(now, &Cst::mini(arrival_ns, from, dest));
            }
        }
    }

    fn heard_data(&mut self, now: u64, e: &Emission, ack: bool, arrival_ns: u64, end_ns: u64) {
        let from = Self::to_wire(e.from);
        let dest = Self::to_wire(e.dest);
        let rate = e.rate.min(6);
        let frames = split_frames(&e.payload, &e.frames);
        let nframes = frames.len();
        let ack_flag = u8::from(ack).to_string();
        let cyc = [
            "0".to_string(),
            from.to_string(),
            dest.to_string(),
            rate.to_string(),
            ack_flag.clone(),
            nframes.to_string(),
        ];
        let refs: Vec<&str> = cyc.iter().map(String::as_str).collect();
        self.say(now, "CACYC", &refs);
        let mut data_arrival = arrival_ns;
        let packet_type = if rate == 0 { 1 } else { 3 };
        if rate == 0 {
            self.say_cst(
                now,
                &Cst {
                    mode: 0,
                    toa_ns: arrival_ns,
                    rate,
                    src: from,
                    dest,
                    packet_type,
                    nframes: 0,
                    nbad: 0,
                },
            );
            data_arrival = arrival_ns.saturating_add(self.cfg.durations.cycle_prefix_ns());
        }
        let for_us = dest == MODEM_BROADCAST || dest == self.src;
        if for_us && self.setting_on("RXD") {
            let (f, d) = (from.to_string(), dest.to_string());
            for (i, frame) in frames.iter().enumerate() {
                let number = (i + 1).to_string();
                let hex = hex_encode(frame);
                self.say(now, "CARXD", &[&f, &d, &ack_flag, &number, &hex]);
            }
        }
        self.say_cst(
            now,
            &Cst {
                mode: 0,
                toa_ns: data_arrival,
                rate,
                src: from,
                dest,
                packet_type,
                nframes,
                nbad: 0,
            },
        );
        if for_us && ack && dest != MODEM_BROADCAST {
            let first = end_ns.max(now).saturating_add(self.tat_ns);
            for i in 0..nframes {
                let ack = Emission {
                    from: self.src,
                    dest: Self::to_water(from),
                    start_ns: 0,
                    duration_ns: self.cfg.durations.mini_ns,
                    kind: EmissionKind::Ack {
                        frame: u8::try_from(i + 1).unwrap_or(u8::MAX),
                    },
                    payload: Vec::new(),
                    frames: Vec::new(),
                    rate: 0,
                };
                self.plan_transmission(first, false, ack, Vec::new(), None);
            }
        }
    }

    fn garbled(&mut self, now: u64, e: &Emission, arrival_ns: u64) {
        let (from, dest) = (Self::to_wire(e.from), Self::to_wire(e.dest));
        let (packet_type, nframes) = match e.kind {
            EmissionKind::Data { .. } => {
                let packet_type = if e.rate == 0 { 1 } else { 3 };
                self.say(now, "CAMSG", &["BAD_CRC", &packet_type.to_string()]);
                (packet_type, split_frames(&e.payload, &e.frames).len())
            }
            _ => (2, 0),
        };
        self.say_cst(
            now,
            &Cst {
                mode: 1,
                toa_ns: arrival_ns,
                rate: e.rate.min(6),
                src: from,
                dest,
                packet_type,
                nframes,
                nbad: nframes,
            },
        );
    }

    fn say_cst(&mut self, now: u64, cst: &Cst) {
        if !self.setting_on("CST") {
            return;
        }
        let unix = self.modem_unix_ns(cst.toa_ns);
        let c = Civil::of(unix);
        let frac = unix.rem_euclid(NS_PER_S);
        let toa = match self.cfg.generation {
            Generation::Mm1 => format!(
                "{:02}{:02}{:02}.{:04}",
                c.hour,
                c.minute,
                c.second,
                frac / 100_000
            ),
            Generation::Mm2 => format!(
                "{:04}{:02}{:02}{:02}{:02}{:02}.{:06}",
                c.year,
                c.month,
                c.day,
                c.hour,
                c.minute,
                c.second,
                frac / 1_000
            ),
        };
        let mut fields: Vec<String> = Vec::with_capacity(30);
        if self.cfg.generation == Generation::Mm2 {
            fields.push("6".into());
        }
        fields.push(cst.mode.to_string());
        fields.push(toa);
        fields.push(self.clock_mode().to_string());
        // MFD peak, power, ratio, SPL, AGN, four shifts: plausible constants.
        for v in ["1539", "25", "0384", "0150", "141", "01", "01", "01", "01"] {
            fields.push(v.into());
        }
        fields.push(cst.rate.to_string());
        fields.push(format!("{:03}", cst.src));
        fields.push(format!("{:03}", cst.dest));
        fields.push(if cst.mode == 0 { "0" } else { "3" }.into()); // PSK error code
        fields.push(cst.packet_type.to_string());
        fields.push(cst.nframes.to_string());
        fields.push(cst.nbad.to_string());
        // SNR RSS, in, out, symbols, MSE, DQF, Doppler, noise, carrier, bandwidth.
        for v in [
            "150", "49.2", "26.4", "-100", "-23.4", "-01", "0.0", "-6", "25000", "5000",
        ] {
            fields.push(v.into());
        }
        let refs: Vec<&str> = fields.iter().map(String::as_str).collect();
        self.say(now, "CACST", &refs);
    }
}

/// The fields of one `$CACST` that vary.
struct Cst {
    mode: u8,
    toa_ns: u64,
    rate: u8,
    src: u8,
    dest: u8,
    packet_type: u8,
    nframes: usize,
    nbad: usize,
}

impl Cst {
    fn mini(toa_ns: u64, src: u8, dest: u8) -> Self {
        Cst {
            mode: 0,
            toa_ns,
            rate: 0,
            src,
            dest,
            packet_type: 2,
            nframes: 0,
            nbad: 0,
        }
    }
}

impl SimModem for SimMicroModem {
    fn address(&self) -> u8 {
        self.src
    }

    fn host_connected(&mut self, now_ns: u64) {
        self.power_up(now_ns);
    }

    fn host_bytes(&mut self, now_ns: u64, bytes: &[u8]) {
        for &b in bytes {
            match b {
                b'\r' | b'\n' => {
                    let was_discarding = std::mem::replace(&mut self.discarding, false);
                    let line = std::mem::take(&mut self.line);
                    if self.booted && !was_discarding && !line.is_empty() {
                        self.on_line(now_ns, &line);
                    }
                }
                _ if self.discarding => {}
                _ if self.line.len() >= MAX_LINE => {
                    self.line.clear();
                    self.discarding = true;
                    if self.booted {
                        self.error(now_ns, "NMEA", "03", "Line too long");
                    }
                }
                _ => self.line.push(b),
            }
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
                if emission.from != self.src {
                    self.heard(now_ns, emission, arrival_ns, end_ns);
                }
            }
            Outcome::Garbled {
                emission,
                arrival_ns,
                ..
            } => self.garbled(now_ns, &emission, arrival_ns),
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
        self.power_up(now_ns);
    }
}

/// The frames of a heard packet: by `sizes` when they add up to the payload, else one frame.
fn split_frames(payload: &[u8], sizes: &[usize]) -> Vec<Vec<u8>> {
    if sizes.is_empty() || sizes.iter().sum::<usize>() != payload.len() {
        return vec![payload.to_vec()];
    }
    let mut rest = payload;
    sizes
        .iter()
        .map(|&n| {
            let (frame, tail) = rest.split_at(n);
            rest = tail;
            frame.to_vec()
        })
        .collect()
}

/// A key as the modem stores it: three-letter keys upper case, dotted ones as given.
fn canonical_key(key: &str) -> String {
    let key = key.trim();
    if key.contains('.') {
        key.to_string()
    } else {
        key.to_ascii_uppercase()
    }
}

// ----- NMEA -----

/// XOR of the bytes between `$` and `*`.
fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |acc, b| acc ^ b)
}

/// `$<address>,<fields…>*HH\r\n`.
fn sentence(address: &str, fields: &[&str]) -> String {
    let mut body = String::from(address);
    for f in fields {
        body.push(',');
        body.push_str(f);
    }
    format!("${body}*{:02X}\r\n", checksum(body.as_bytes()))
}

enum SentenceError {
    Checksum,
    Malformed,
}

/// Parse `$ADDR,f,…[*hh]` (a missing checksum is accepted, a wrong one is not).
fn parse_sentence(line: &[u8]) -> Result<(String, Vec<String>), SentenceError> {
    let line = line.trim_ascii();
    let rest = line.strip_prefix(b"$").ok_or(SentenceError::Malformed)?;
    let body = match rest.iter().position(|&b| b == b'*') {
        Some(star) => {
            let digits = &rest[star + 1..];
            let found = match digits {
                [hi, lo] => hex_value(*hi).zip(hex_value(*lo)).map(|(h, l)| h << 4 | l),
                _ => None,
            }
            .ok_or(SentenceError::Malformed)?;
            let body = &rest[..star];
            if checksum(body) != found {
                return Err(SentenceError::Checksum);
            }
            body
        }
        None => rest,
    };
    if !body.iter().all(|&b| (0x20..=0x7e).contains(&b)) {
        return Err(SentenceError::Malformed);
    }
    let text = std::str::from_utf8(body).map_err(|_| SentenceError::Malformed)?;
    let mut parts = text.split(',');
    let address = parts.next().unwrap_or("");
    let ok = (5..=8).contains(&address.len())
        && address
            .bytes()
            .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit());
    if !ok {
        return Err(SentenceError::Malformed);
    }
    Ok((address.to_string(), parts.map(str::to_string).collect()))
}

fn hex_value(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'a'..=b'f' => Some(b - b'a' + 10),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

fn hex_encode(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for &b in bytes {
        s.push(char::from(DIGITS[usize::from(b >> 4)]));
        s.push(char::from(DIGITS[usize::from(b & 0x0f)]));
    }
    s
}

fn hex_decode(text: &str) -> Option<Vec<u8>> {
    let bytes = text.as_bytes();
    if bytes.len() % 2 != 0 {
        return None;
    }
    bytes
        .chunks_exact(2)
        .map(|p| Some(hex_value(p[0])? << 4 | hex_value(p[1])?))
        .collect()
}

// ----- UTC civil time -----

/// A UTC date and time of day, to the second (proleptic Gregorian, no leap seconds).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Civil {
    year: i64,
    month: u32,
    day: u32,
    hour: u32,
    minute: u32,
    second: u32,
}

impl Civil {
    /// The civil time of a Unix time (ns), at or before it.
    fn of(unix_ns: i128) -> Self {
        let secs = unix_ns.div_euclid(NS_PER_S);
        let days = secs.div_euclid(86_400);
        let of_day = secs.rem_euclid(86_400) as u32;
        let z = i64::try_from(days).unwrap_or(0) + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z.rem_euclid(146_097);
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
        let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
        let year = yoe + era * 400 + i64::from(month <= 2);
        Civil {
            year,
            month,
            day,
            hour: of_day / 3600,
            minute: of_day / 60 % 60,
            second: of_day % 60,
        }
    }

    /// The Unix time (ns) of a valid civil time.
    fn unix_ns(self) -> Option<i128> {
        let leap = (self.year % 4 == 0 && self.year % 100 != 0) || self.year % 400 == 0;
        let month_days = match self.month {
            1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
            4 | 6 | 9 | 11 => 30,
            2 if leap => 29,
            2 => 28,
            _ => return None,
        };
        let valid = (1..=month_days).contains(&self.day)
            && self.hour < 24
            && self.minute < 60
            && self.second < 61
            && (0..=9999).contains(&self.year);
        if !valid {
            return None;
        }
        let y = if self.month <= 2 {
            self.year - 1
        } else {
            self.year
        };
        let era = y.div_euclid(400);
        let yoe = y.rem_euclid(400);
        let m = i64::from(self.month);
        let mp = if m > 2 { m - 3 } else { m + 9 };
        let doy = (153 * mp + 2) / 5 + i64::from(self.day) - 1;
        let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
        let days = i128::from(era * 146_097 + doe - 719_468);
        let secs = days * 86_400 + i128::from(self.hour * 3600 + self.minute * 60 + self.second);
        Some(secs * NS_PER_S)
    }
}

/// `YYYY-MM-DDTHH:MM:SS[.f…][Z]` to Unix ns (the fraction is ignored: the time names a PPS edge).
fn parse_iso(text: &str) -> Option<i128> {
    let text = text.trim().trim_end_matches('Z');
    let text = text.split('.').next()?;
    let b = text.as_bytes();
    if b.len() != 19
        || b[4] != b'-'
        || b[7] != b'-'
        || b[10] != b'T'
        || b[13] != b':'
        || b[16] != b':'
    {
        return None;
    }
    let n = |r: std::ops::Range<usize>| -> Option<u32> {
        let s = text.get(r)?;
        if s.bytes().all(|c| c.is_ascii_digit()) {
            s.parse().ok()
        } else {
            None
        }
    };
    Civil {
        year: i64::from(n(0..4)?),
        month: n(5..7)?,
        day: n(8..10)?,
        hour: n(11..13)?,
        minute: n(14..16)?,
        second: n(17..19)?,
    }
    .unix_ns()
}
