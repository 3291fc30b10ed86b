//! The contract between the gateway and a modem protocol driver.
//!
//! A driver is a sans-IO state machine. The gateway feeds it what the device gives
//! ([`ModemDriver::receive_bytes`], in whatever chunks the serial port or socket delivers), the link's
//! state ([`ModemDriver::connected`], [`ModemDriver::disconnected`]), requests ([`ModemDriver::transmit`],
//! [`ModemDriver::range`]) and the passing of time ([`ModemDriver::tick`] at or after
//! [`ModemDriver::next_deadline_ns`]). It writes [`ModemDriver::poll_output`] to the device in order and
//! acts on [`ModemDriver::poll_event`].
//!
//! Time is always the mission clock: nanoseconds since the mission epoch, whose Unix time the driver is
//! given in [`DriverConfig::epoch_unix_ns`]. A modem's own clock (UTC on the Micro-Modem, a microsecond
//! counter on the EvoLogics) is converted at the driver's edge, so events carry mission times only.

/// Which protocol a driver speaks: the mission file's `[modem] kind`.
pub use navcore::mission::ModemKind;

/// The broadcast address: every modem that hears the frame takes it.
pub const BROADCAST: u8 = 255;

/// What a driver needs to know before it talks to its modem.
#[derive(Clone, Debug, PartialEq)]
pub struct DriverConfig {
    /// This node's address in the node table (0 the beacon, j + 1 the j-th AUV). Events and requests
    /// use node addresses; each driver maps them to its modem's own on the wire (both real modems
    /// reserve 0, so both put node n at modem address n + 1 and [`BROADCAST`] at the modem's
    /// broadcast).
    pub address: u8,
    /// Unix time of the mission epoch, ns. Mission time t is the modem's UTC `epoch_unix_ns + t`.
    pub epoch_unix_ns: i64,
    /// Speed of sound (m/s), for modems that are told it (EvoLogics `AT!CA`).
    pub sound_speed_mps: f64,
    /// Micro-Modem packet rate for payloads longer than one rate-0 frame (1 or 2: 3 × 64 bytes, or
    /// 3/4: 2 × 256). Ignored by other modems.
    pub long_rate: u8,
    /// Micro-Modem: a payload that fits one rate-0 frame goes at rate 0 (FSK: the most robust, and
    /// the slowest: a 5 s cycle). Off, every payload goes at `long_rate`: an AUV's error reports, so
    /// that a rate-0 ping and a report fit one ping period (1 + 5 s for the ping and its PPS edge, 1 +
    /// 3 s for a report at rate 1, within 10 s). Ignored by other modems.
    pub short_at_rate0: bool,
    /// Micro-Modem 2 (`$CCTMS` clock set, CACST version 6) rather than Micro-Modem 1 (`$CCCLK`).
    pub micromodem2: bool,
    /// How long to wait for the modem to answer a command or finish a cycle before giving up on it (ns).
    pub command_timeout_ns: u64,
}

impl DriverConfig {
    /// A configuration with the defaults of the protocols' guides: sound speed 1500 m/s, rate 0 for
    /// what fits a rate-0 frame and rate 1 for longer payloads, Micro-Modem 2, a 5 s command timeout.
    pub fn new(address: u8, epoch_unix_ns: i64) -> Self {
        DriverConfig {
            address,
            epoch_unix_ns,
            sound_speed_mps: 1500.0,
            long_rate: 1,
            short_at_rate0: true,
            micromodem2: true,
            command_timeout_ns: 5_000_000_000,
        }
    }
}

/// When a transmission should leave the modem.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TxTiming {
    /// As soon as the modem can.
    Now,
    /// At this mission time (ns), for synchronous one-way travel-time ranging. The Micro-Modem
    /// transmits on a whole second (its PPS edge), so it is given whole seconds; the EvoLogics takes
    /// any microsecond (`AT*SENDIMS` with a timestamp).
    At(u64),
}

/// A request to send a payload.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Transmission {
    /// The addressee, or [`BROADCAST`].
    pub dest: u8,
    /// The bytes, at most [`ModemDriver::max_payload`].
    pub payload: Vec<u8>,
    /// When it should leave.
    pub timing: TxTiming,
    /// Ask the addressee for an acknowledgement (not for broadcasts).
    pub ack: bool,
}

/// A frame the modem heard.
#[derive(Clone, Debug, PartialEq)]
pub struct Received {
    /// The sender's address.
    pub src: u8,
    /// The address it was sent to ([`BROADCAST`] or this modem's).
    pub dest: u8,
    /// The payload, as sent.
    pub payload: Vec<u8>,
    /// When the signal's first arrival was detected, mission ns, where the modem reports it
    /// (Micro-Modem `$CACST` time of arrival, EvoLogics `RECVIMS` timestamp).
    pub arrival_ns: Option<u64>,
    /// When the driver learnt of the frame, mission ns (the `now_ns` of the call that completed it).
    pub reported_ns: u64,
}

/// What a driver tells the gateway.
#[derive(Clone, Debug, PartialEq)]
pub enum ModemEvent {
    /// The modem is configured and takes requests (after every connect and every modem reboot).
    Ready,
    /// The modem reports that it rebooted (Micro-Modem `$CAREV,…,INIT`); the driver configures it again.
    Rebooted,
    /// A frame was heard.
    Received(Received),
    /// A transmission left the modem, at `tx_ns` (mission ns) where the modem says when.
    Sent {
        /// The addressee.
        dest: u8,
        /// When it was transmitted, where known.
        tx_ns: Option<u64>,
    },
    /// The addressee acknowledged a transmission.
    Delivered {
        /// The addressee.
        dest: u8,
    },
    /// A transmission was not sent, or not acknowledged; the reason names which.
    Failed {
        /// The addressee.
        dest: u8,
        /// What went wrong, in the modem's words where it gave any.
        reason: String,
    },
    /// A two-way range: the one-way travel time to `dest` (s), as the modem measured it.
    Range {
        /// The modem ranged to.
        dest: u8,
        /// One-way travel time (s).
        one_way_s: f64,
    },
    /// The modem reported an error that is not tied to one request.
    ModemError(String),
}

/// Why a request was refused before anything was sent.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    /// The link is down or the modem is not configured yet.
    #[error("the modem is not ready")]
    NotReady,
    /// The payload does not fit one transmission.
    #[error("payload of {len} bytes exceeds the modem's {max}")]
    TooLong {
        /// The payload's length.
        len: usize,
        /// The most one transmission carries.
        max: usize,
    },
    /// Too many requests are waiting.
    #[error("{0} requests are already waiting")]
    QueueFull(usize),
    /// The request is impossible for this modem (a reason is given).
    #[error("{0}")]
    Unsupported(String),
}

/// What a driver has counted since it was made. Never reset, so a gateway can report totals.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DriverStats {
    /// Lines (or data-mode records) that could not be parsed, or were not the protocol's.
    pub garbage: u64,
    /// Lines whose checksum was wrong.
    pub bad_checksums: u64,
    /// Frames the modem received but could not decode (Micro-Modem `BAD_CRC`).
    pub bad_frames: u64,
    /// Errors the modem reported.
    pub modem_errors: u64,
    /// Transmissions that failed (timeout, error, no acknowledgement, expired).
    pub send_failures: u64,
    /// Requests dropped when the link went down before they were sent.
    pub dropped_on_disconnect: u64,
    /// Modem reboots seen.
    pub reboots: u64,
    /// Frames received.
    pub received: u64,
    /// Transmissions the modem confirmed.
    pub sent: u64,
}

/// A sans-IO modem protocol driver (see the module documentation for how the gateway drives it).
pub trait ModemDriver: Send {
    /// The protocol this driver speaks.
    fn kind(&self) -> ModemKind;

    /// The most payload bytes one [`Transmission`] may carry.
    fn max_payload(&self) -> usize;

    /// The link to the modem is (re)opened: forget any half-read input and configure the modem.
    fn connected(&mut self, now_ns: u64);

    /// The link is lost: pending requests fail (counted in `dropped_on_disconnect`, each with a
    /// [`ModemEvent::Failed`]) and the driver waits for [`ModemDriver::connected`].
    fn disconnected(&mut self, now_ns: u64);

    /// Bytes read from the modem, in any chunking: a line may be split across calls, several lines may
    /// come in one.
    fn receive_bytes(&mut self, now_ns: u64, bytes: &[u8]);

    /// Queue a transmission. Requests are sent one at a time, in order.
    fn transmit(&mut self, now_ns: u64, tx: Transmission) -> Result<(), Refused>;

    /// Queue a two-way range to `dest` (Micro-Modem `$CCMPC`, EvoLogics an acknowledged instant message
    /// then `AT?T`); the answer is a [`ModemEvent::Range`] or a [`ModemEvent::Failed`].
    fn range(&mut self, now_ns: u64, dest: u8) -> Result<(), Refused>;

    /// Ask the modem something cheap, to learn whether it still answers (the gateway does when the
    /// modem has been silent for a while: a hung modem behind a link that stays open says nothing,
    /// and a gateway with nothing to send would never notice). No answer in time is a
    /// [`ModemEvent::ModemError`]. A probe already waiting is not repeated; a modem not ready is
    /// refused.
    fn probe(&mut self, now_ns: u64) -> Result<(), Refused>;

    /// Let time pass: timeouts fire, timed sends go out.
    fn tick(&mut self, now_ns: u64);

    /// The next mission time at which [`ModemDriver::tick`] has something to do, if any.
    fn next_deadline_ns(&self) -> Option<u64>;

    /// The next bytes to write to the modem, if any.
    fn poll_output(&mut self) -> Option<Vec<u8>>;

    /// The next event, if any.
    fn poll_event(&mut self) -> Option<ModemEvent>;

    /// Counters since the driver was made.
    fn stats(&self) -> DriverStats;
}

/// The driver of a `kind` modem with `config`: the Micro-Modem's, or the S2C's in data mode (the mode
/// the S2C starts in).
pub fn driver(kind: ModemKind, config: DriverConfig) -> Box<dyn ModemDriver> {
    match kind {
        ModemKind::MicroModem => Box::new(crate::micromodem::MicroModemDriver::new(config)),
        ModemKind::EvoLogics => Box::new(crate::evologics::EvoLogicsDriver::new(
            config,
            crate::evologics::EvoMode::Data,
        )),
    }
}
