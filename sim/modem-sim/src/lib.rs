//! navstack's modem-sim: the field's modems and the water between them, for `navstack rehearse`
//! (DESIGN 1.1, 5.6).
//!
//! Real gateways talk to simulated modems exactly as they would to real ones, so the sans-IO core here
//! is in two parts that never see a socket or a clock:
//! - [`water`]: the water, from navcore's channel maths: each [`Emission`] reaches every other modem
//!   after its travel time (truth positions, receiver motion, range noise), or is lost (the mission's
//!   loss model, maximum range), and two signals overlapping at a receiver are both lost
//!   (**collisions**), as is anything arriving at a modem while it transmits (**half-duplex**).
//! - [`micromodem`] and [`evologics`]: one simulated modem each, implementing [`SimModem`]: what a real
//!   modem answers its host (sentences, replies, their timing), what it puts in the water, and what it
//!   tells its host of what it hears.
//!
//! Addresses here are **modem addresses**, as on the wire: node n of the node table is modem n + 1 on
//! both kinds ([`modem_address`]), and [`BROADCAST`] is the modem's broadcast (0 on the Micro-Modem,
//! 255 on the S2C; each [`SimModem`] translates its own). Times are mission nanoseconds; a modem's UTC
//! clock reads `epoch_unix_ns + t`.

pub mod evologics;
pub mod hub;
pub mod micromodem;
pub mod water;

/// The address the water uses for "every modem".
pub const BROADCAST: u8 = 255;

/// Node n of the node table (0 the beacon, j + 1 the j-th AUV) is modem n + 1 on both modem kinds.
pub fn modem_address(node: u8) -> Option<u8> {
    node.checked_add(1).filter(|&a| a != BROADCAST)
}

/// What a modem puts in the water.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum EmissionKind {
    /// A data packet (Micro-Modem frames of one cycle, or an S2C instant message), `ack` if the sender
    /// asked the addressee to acknowledge it.
    Data {
        /// Acknowledgement requested.
        ack: bool,
    },
    /// An acknowledgement of a data packet from the addressee (the Micro-Modem `$CAACK`, the S2C's
    /// `DELIVEREDIM`), `frame` numbering what it acknowledges (the Micro-Modem's frame number, 0 for
    /// an S2C instant message).
    Ack {
        /// The frame acknowledged.
        frame: u8,
    },
    /// A two-way ranging ping (Micro-Modem `$CCMPC`).
    Ping,
    /// The automatic reply of a pinged modem, sent its turnaround time after it heard the ping.
    PingReply,
}

/// A signal one modem puts in the water.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Emission {
    /// The sender's modem address.
    pub from: u8,
    /// The addressee's modem address, or [`BROADCAST`]. Every modem in range hears the signal whatever
    /// its addressee (and it collides with whatever else arrives); the receiving modem decides what to
    /// tell its host.
    pub dest: u8,
    /// When the sender starts transmitting (mission ns).
    pub start_ns: u64,
    /// How long the transmission lasts (ns): the modem's packet duration for this payload and rate.
    pub duration_ns: u64,
    /// What kind of signal it is.
    pub kind: EmissionKind,
    /// The bytes (per Micro-Modem frame, concatenated; the S2C's instant message).
    pub payload: Vec<u8>,
    /// Micro-Modem: the packet's rate and frame sizes, so the receiver can split `payload` into the
    /// frames it reports (`$CARXD` per frame). Empty on the S2C.
    pub frames: Vec<usize>,
    /// The sender's packet rate (Micro-Modem 0–6; 0 on the S2C).
    pub rate: u8,
}

/// What the water did with a signal at one receiver.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// The whole signal was received.
    Heard {
        /// The signal.
        emission: Emission,
        /// When its first arrival reached the receiver (mission ns, range noise included).
        arrival_ns: u64,
        /// When the modem can report it: its last bit's arrival plus the modem's processing latency
        /// (`arrival_ns + duration_ns + latency`, the mission's `[channel] latency_s`).
        end_ns: u64,
    },
    /// The signal reached the receiver but could not be decoded: the modem detected a packet but its
    /// CRC failed (the Micro-Modem reports it as `$CAMSG,BAD_CRC` / `$CACST` mode 1).
    Garbled {
        /// The signal.
        emission: Emission,
        /// When its first arrival reached the receiver.
        arrival_ns: u64,
        /// When the modem can report it (as for [`Outcome::Heard`]).
        end_ns: u64,
        /// Why it was lost.
        why: Loss,
    },
}

/// Why a signal did not reach a receiver intact.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Loss {
    /// The mission's loss model dropped it (the receiver hears nothing).
    Dropout,
    /// The receiver is beyond the maximum acoustic range (it hears nothing).
    OutOfRange,
    /// Another signal overlapped it at the receiver (both are garbled).
    Collision,
    /// The receiver was transmitting while it arrived (it hears nothing).
    HalfDuplex,
}

/// One simulated modem, as its host sees it through the serial line or socket.
///
/// The glue that runs modem-sim feeds it the host's bytes ([`SimModem::host_bytes`]), what the water
/// brings it ([`SimModem::outcome`]) and the passing of time ([`SimModem::tick`] at or after
/// [`SimModem::next_deadline_ns`]); it writes [`SimModem::poll_host`] to the host and puts
/// [`SimModem::poll_emission`] in the water.
pub trait SimModem: Send {
    /// This modem's address on the wire.
    fn address(&self) -> u8;

    /// The host connected: a modem that just powered up announces itself (Micro-Modem `$CAREV,…,INIT`).
    fn host_connected(&mut self, now_ns: u64);

    /// Bytes from the host, in any chunking.
    fn host_bytes(&mut self, now_ns: u64, bytes: &[u8]);

    /// What the water did with a signal at this modem (only whole signals, at their `end_ns`).
    fn outcome(&mut self, now_ns: u64, outcome: Outcome);

    /// Let time pass: replies fall due, packets start, timeouts fire.
    fn tick(&mut self, now_ns: u64);

    /// The next time [`SimModem::tick`] has something to do.
    fn next_deadline_ns(&self) -> Option<u64>;

    /// The next bytes for the host.
    fn poll_host(&mut self) -> Option<Vec<u8>>;

    /// The next signal this modem puts in the water (its `start_ns` is never before the `now_ns` of the
    /// call that produced it).
    fn poll_emission(&mut self) -> Option<Emission>;

    /// The modem reboots (power cycle): it forgets its configuration and queue and announces itself.
    fn reboot(&mut self, now_ns: u64);
}
