//! The properties of the modem drivers' input side, asserted on any bytes from a modem: what the fuzz
//! targets (`fuzz/fuzz_targets/{nmea,micromodem_driver,evologics_driver}.rs`) and the stable fallback
//! (`crates/acoustic-modem-gateway/tests/fuzz_inputs.rs`) both run. Each `check_*` panics, saying
//! which property failed, when one does not hold.
//!
//! The drivers are fed through their byte-stream entry point, [`ModemDriver::receive_bytes`], so the
//! line splitting and record framing (the EvoLogics `framing` and `records` modules are private) are
//! fuzzed with the parsers behind them. Public API only: the same file is compiled into the fuzz crate
//! and, by `#[path]`, into the gateway's test.

#![allow(dead_code)]

use acoustic_modem_gateway::driver::{
    DriverConfig, DriverStats, ModemDriver, ModemEvent, Transmission, TxTiming, BROADCAST,
};
use acoustic_modem_gateway::evologics::{EvoLogicsDriver, EvoMode, MAX_PAYLOAD};
use acoustic_modem_gateway::micromodem::nmea::{self, Line, LineReader, ParseError};
use acoustic_modem_gateway::micromodem::MicroModemDriver;

const S: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;

// ----- NMEA framing -----

/// `nmea::parse`, the hex codec and the [`LineReader`] on any bytes:
///
/// - a parsed sentence is printed back by `nmea::format` into a line that parses to the same sentence
///   (with a checksum), and whose checksum is the XOR of its body; a sentence that carried a checksum
///   had the right one;
/// - a checksum refusal reports two different sums; the sum found is the one written in the line;
/// - `hex_decode` accepts exactly the even-length hex strings, and `hex_encode` gives them back in lower
///   case; `hex_decode(hex_encode(x)) == x`;
/// - the line reader cuts the same lines whatever the chunking (whole, byte by byte, in two at any
///   point), every line non-empty, without `\r` or `\n`, at most `MAX_LINE` bytes.
pub fn check_nmea(data: &[u8]) {
    match nmea::parse(data) {
        Ok(s) => {
            let fields: Vec<&str> = s.fields.iter().map(String::as_str).collect();
            let line = nmea::format(&s.address, &fields);
            assert!(line.ends_with("\r\n"), "{line:?}");
            let (body, sum) = line[1..line.len() - 2]
                .rsplit_once('*')
                .expect("format writes a checksum");
            assert_eq!(
                sum,
                format!("{:02X}", nmea::checksum(body.as_bytes())),
                "{line:?}"
            );
            let again = nmea::parse(line.as_bytes()).unwrap_or_else(|e| {
                panic!("{line:?} (from {:?}) does not parse: {e}", lossy(data))
            });
            assert!(again.had_checksum);
            assert_eq!(again.address, s.address, "{line:?}");
            assert_eq!(again.fields, s.fields, "{line:?}");
            assert_eq!(again.id(), s.id());
            assert_eq!(again.talker(), s.talker());
            assert!(
                (3..=8).contains(&s.address.len()),
                "address {:?} from {:?}",
                s.address,
                lossy(data)
            );
        }
        Err(ParseError::BadChecksum { computed, found }) => {
            assert_ne!(computed, found, "{:?}", lossy(data));
            let text = lossy(data);
            let written = text.trim_ascii_end();
            assert!(
                written
                    .to_ascii_uppercase()
                    .ends_with(&format!("*{found:02X}")),
                "{text:?}: checksum {found:02X} is not the one written"
            );
            assert!(!ParseError::BadChecksum { computed, found }
                .to_string()
                .is_empty());
        }
        Err(ParseError::NotNmea) => {}
    }

    if let Ok(text) = std::str::from_utf8(data) {
        let is_hex = text.len() % 2 == 0 && text.bytes().all(|b| b.is_ascii_hexdigit());
        match nmea::hex_decode(text) {
            Some(bytes) => {
                assert!(is_hex, "hex_decode accepted {text:?}");
                assert_eq!(nmea::hex_encode(&bytes), text.to_ascii_lowercase());
            }
            None => assert!(!is_hex, "hex_decode refused {text:?}"),
        }
    }
    let encoded = nmea::hex_encode(data);
    assert_eq!(nmea::hex_decode(&encoded).as_deref(), Some(data));

    let whole = LineReader::new().feed(data);
    let mut bytewise = LineReader::new();
    let by_byte: Vec<Line> = data.iter().flat_map(|b| bytewise.feed(&[*b])).collect();
    assert_eq!(by_byte, whole, "byte by byte vs whole: {:?}", lossy(data));
    let cut = usize::from(data.first().copied().unwrap_or(0)) * data.len() / 256;
    let mut two = LineReader::new();
    let mut halves = two.feed(&data[..cut]);
    halves.extend(two.feed(&data[cut..]));
    assert_eq!(halves, whole, "cut at {cut} vs whole: {:?}", lossy(data));
    for line in &whole {
        if let Line::Text(t) = line {
            assert!(
                !t.is_empty() && t.len() <= nmea::MAX_LINE,
                "a line of {}",
                t.len()
            );
            assert!(!t.contains(&b'\r') && !t.contains(&b'\n'), "{line:?}");
        }
    }
}

fn lossy(data: &[u8]) -> String {
    String::from_utf8_lossy(data).into_owned()
}

// ----- what every driver's events must satisfy -----

/// What a driver's events must stay within (see `check_events`).
#[derive(Clone, Copy, Debug)]
struct Limits {
    /// The most bytes a frame heard may have.
    max_rx: usize,
    /// How long (ns) before and after its report a frame's time of arrival may be.
    toa_window: (u64, u64),
    /// Whether a range must be > 0 (else ≥ 0).
    positive_range: bool,
}

/// What was asked of a driver in a scenario.
#[derive(Clone, Debug, Default)]
struct Asked {
    /// Node addresses transmitted to (accepted requests).
    tx: Vec<u8>,
    /// Node addresses ranged to (accepted requests).
    range: Vec<u8>,
}

impl Asked {
    fn dests(&self) -> impl Iterator<Item = &u8> {
        self.tx.iter().chain(self.range.iter())
    }
}

/// Everything a driver gave in one run.
#[derive(Clone, Debug, Default, PartialEq)]
struct Seen {
    outputs: Vec<Vec<u8>>,
    events: Vec<ModemEvent>,
}

fn drain(d: &mut dyn ModemDriver, seen: &mut Seen) {
    while let Some(o) = d.poll_output() {
        seen.outputs.push(o);
    }
    while let Some(e) = d.poll_event() {
        seen.events.push(e);
    }
}

/// The events of a run against what was asked and counted:
///
/// - a frame heard comes from a node (not broadcast), is for this node or broadcast, carries at most
///   `max_rx` bytes, and its time of arrival is at most `toa_window.0` before and `toa_window.1` after
///   when it was reported;
/// - a range is a finite, non-negative travel time (positive if `positive_range`), to a node ranged
///   to;
/// - every Sent, Delivered and Failed names a node a request was made to; no more Sent than
///   transmissions, no more Delivered, Failed and Range together than requests (with `restarts`
///   allowed: a reboot fails the request in progress, a reconnect all of them);
/// - reasons and error texts are not empty;
/// - the driver's counters agree with the events: `sent` Sent, `received` Received, and
///   `send_failures + dropped_on_disconnect` Failed.
fn check_events(
    who: &str,
    own: u8,
    asked: &Asked,
    events: &[ModemEvent],
    stats: DriverStats,
    limits: Limits,
) {
    let Limits {
        max_rx,
        toa_window,
        positive_range,
    } = limits;
    let (mut sent, mut received, mut failed, mut ended) = (0u64, 0u64, 0u64, 0usize);
    for e in events {
        match e {
            ModemEvent::Received(r) => {
                received += 1;
                assert_ne!(r.src, BROADCAST, "{who}: a frame from broadcast: {r:?}");
                assert!(
                    r.dest == own || r.dest == BROADCAST,
                    "{who}: not for us: {r:?}"
                );
                assert!(
                    r.payload.len() <= max_rx,
                    "{who}: {} bytes heard, more than {max_rx}",
                    r.payload.len()
                );
                if let Some(a) = r.arrival_ns {
                    let (behind, ahead) = toa_window;
                    assert!(
                        a <= r.reported_ns.saturating_add(ahead)
                            && a.saturating_add(behind) >= r.reported_ns,
                        "{who}: arrival {a} ns reported at {} ns",
                        r.reported_ns
                    );
                }
            }
            ModemEvent::Range { dest, one_way_s } => {
                ended += 1;
                assert!(
                    one_way_s.is_finite()
                        && *one_way_s >= 0.0
                        && (!positive_range || *one_way_s > 0.0),
                    "{who}: a range of {one_way_s} s"
                );
                assert!(
                    asked.range.contains(dest),
                    "{who}: a range to {dest}, never asked"
                );
            }
            ModemEvent::Sent { dest, .. } => {
                sent += 1;
                assert!(
                    asked.tx.contains(dest),
                    "{who}: Sent to {dest}, never asked"
                );
            }
            ModemEvent::Delivered { dest } => {
                ended += 1;
                assert!(
                    asked.tx.contains(dest),
                    "{who}: Delivered to {dest}, never asked"
                );
            }
            ModemEvent::Failed { dest, reason } => {
                ended += 1;
                failed += 1;
                assert!(
                    asked.dests().any(|d| d == dest),
                    "{who}: Failed to {dest}, never asked: {reason}"
                );
                assert!(
                    !reason.trim().is_empty(),
                    "{who}: a failure without a reason"
                );
            }
            ModemEvent::ModemError(text) => {
                assert!(!text.trim().is_empty(), "{who}: an empty modem error")
            }
            ModemEvent::Ready | ModemEvent::Rebooted => {}
        }
    }
    let requests = asked.tx.len() + asked.range.len();
    assert!(
        sent as usize <= asked.tx.len(),
        "{who}: {sent} Sent for {} transmissions",
        asked.tx.len()
    );
    assert!(
        ended <= requests,
        "{who}: {ended} outcomes for {requests} requests: {events:?}"
    );
    assert_eq!(stats.sent, sent, "{who}: stats.sent");
    assert_eq!(stats.received, received, "{who}: stats.received");
    assert_eq!(
        stats.send_failures + stats.dropped_on_disconnect,
        failed,
        "{who}: failures counted vs Failed events"
    );
}

/// Let time pass from `from` to `until`, ticking at every deadline on the way (never back in time).
fn tick_until(d: &mut dyn ModemDriver, seen: &mut Seen, mut from: u64, until: u64) {
    for _ in 0..64 {
        match d.next_deadline_ns() {
            Some(t) if t <= until => {
                from = from.max(t);
                d.tick(from);
                drain(d, seen);
            }
            _ => break,
        }
    }
    d.tick(until.max(from));
    drain(d, seen);
}

/// Feed `data` line by line (pieces ending at `\n`) with time advancing `step_ns` per piece, ticking at
/// every deadline on the way; then let a minute pass. Returns the time reached.
fn feed_over_time(
    d: &mut dyn ModemDriver,
    seen: &mut Seen,
    start: u64,
    data: &[u8],
    step_ns: u64,
) -> u64 {
    let mut now = start;
    for piece in data.split_inclusive(|&b| b == b'\n') {
        tick_until(d, seen, now, now + step_ns);
        now += step_ns;
        d.receive_bytes(now, piece);
        drain(d, seen);
    }
    for _ in 0..4 {
        tick_until(d, seen, now, now + 15 * S);
        now += 15 * S;
    }
    now
}

// ----- the Micro-Modem driver -----

/// The mission epoch of the Micro-Modem runs: 2013-10-08T18:00:00Z, the day of the notes' `$CACST`
/// vector, so that its time of arrival (18:19:17.655) is 1157.655 s into the mission.
pub const MM_EPOCH_NS: i64 = 1_381_255_200 * 1_000_000_000;
/// When the Micro-Modem harness configures its driver (60 ms after a UTC second: in the clock window).
pub const MM_T_READY: u64 = 1150 * S + 60 * MS;
/// When the fuzzed bytes start to arrive: just after the vector's time of arrival.
pub const MM_T_STREAM: u64 = 1157 * S + 700 * MS;

/// Answer the driver's configuration as a cooperative modem would, all at `now`.
fn answer_mm_setup(d: &mut MicroModemDriver, now: u64) {
    for _ in 0..32 {
        let mut out = Vec::new();
        while let Some(o) = d.poll_output() {
            out.push(o);
        }
        if out.is_empty() {
            return;
        }
        for line in out {
            let Ok(s) = nmea::parse(line.trim_ascii()) else {
                continue;
            };
            let fields: Vec<&str> = s.fields.iter().map(String::as_str).collect();
            let answer = match s.address.as_str() {
                "CCCFG" => nmea::format("CACFG", &fields),
                "CCTMS" => nmea::format("CATMS", &["0", fields.first().copied().unwrap_or("")]),
                "CCCLK" => nmea::format("CACLK", &fields),
                _ => continue,
            };
            d.receive_bytes(now, answer.as_bytes());
        }
    }
}

/// A Micro-Modem scenario, from the input's length: MM1 or MM2, this node 0 or 1, and one request to
/// the other node (a short acknowledged transmission, a three-frame one, or a two-way range). One
/// request only: with more, when the next one starts depends on where `receive_bytes` calls end (it
/// starts requests at the end of each call), which is not a chunking bug.
#[derive(Clone, Copy, Debug)]
pub struct MmScenario {
    pub micromodem2: bool,
    pub node: u8,
    pub request: u8,
}

impl MmScenario {
    pub fn of(data: &[u8]) -> Self {
        let s = data.len() % 12;
        MmScenario {
            micromodem2: s & 1 == 0,
            node: ((s >> 1) & 1) as u8,
            request: (s / 4) as u8,
        }
    }
}

fn mm_driver(sc: MmScenario, now: u64) -> (MicroModemDriver, Asked) {
    let mut cfg = DriverConfig::new(sc.node, MM_EPOCH_NS);
    cfg.micromodem2 = sc.micromodem2;
    let mut d = MicroModemDriver::new(cfg);
    d.connected(MM_T_READY);
    answer_mm_setup(&mut d, MM_T_READY);
    let ready: Vec<ModemEvent> = std::iter::from_fn(|| d.poll_event()).collect();
    assert_eq!(
        ready,
        vec![ModemEvent::Ready],
        "the harness's configuration"
    );
    let other = 1 - sc.node;
    let mut asked = Asked::default();
    let payload: Vec<u8> = (0u8..100).map(|i| i.wrapping_mul(37)).collect();
    let result = match sc.request {
        0 => d
            .transmit(
                now,
                Transmission {
                    dest: other,
                    payload: payload[..20].to_vec(),
                    timing: TxTiming::Now,
                    ack: true,
                },
            )
            .map(|()| asked.tx.push(other)),
        1 => d
            .transmit(
                now,
                Transmission {
                    dest: other,
                    payload,
                    timing: TxTiming::Now,
                    ack: false,
                },
            )
            .map(|()| asked.tx.push(other)),
        _ => d.range(now, other).map(|()| asked.range.push(other)),
    };
    result.expect("a ready driver takes the request");
    (d, asked)
}

/// The Micro-Modem driver, ready with one request in progress, fed `data` as the modem's output:
///
/// - whole at one instant, and byte by byte at the same instant, it writes the same bytes, gives the
///   same events, counts the same and wants the same next deadline (line splitting is chunking-proof);
/// - line by line over time, ticking at its deadlines, it never panics and its events satisfy
///   `check_events` (a frame heard is at most 255 frames of `MAX_LINE / 2` bytes; its time of arrival
///   at most 30 s before and 1 s after the `$CACST` that gave it, so at once within that of its report,
///   and over time at most 300 s before: frames may keep a cycle open);
/// - whatever it was fed, a reconnection configures it again: it becomes ready.
pub fn check_micromodem(data: &[u8]) {
    let sc = MmScenario::of(data);
    let who = format!("Micro-Modem {sc:?}");
    let now = MM_T_STREAM;

    let (mut whole, asked) = mm_driver(sc, now);
    let mut seen_whole = Seen::default();
    drain(&mut whole, &mut seen_whole);
    whole.receive_bytes(now, data);
    drain(&mut whole, &mut seen_whole);

    let (mut bytewise, _) = mm_driver(sc, now);
    let mut seen_bytewise = Seen::default();
    drain(&mut bytewise, &mut seen_bytewise);
    for b in data {
        bytewise.receive_bytes(now, std::slice::from_ref(b));
        drain(&mut bytewise, &mut seen_bytewise);
    }
    assert_eq!(seen_bytewise, seen_whole, "{who}: byte by byte vs whole");
    assert_eq!(
        bytewise.stats(),
        whole.stats(),
        "{who}: stats, byte by byte vs whole"
    );
    assert_eq!(
        bytewise.next_deadline_ns(),
        whole.next_deadline_ns(),
        "{who}: deadline"
    );
    check_events(
        &who,
        sc.node,
        &asked,
        &seen_whole.events,
        whole.stats(),
        Limits {
            max_rx: 255 * nmea::MAX_LINE / 2,
            toa_window: (30 * S, S),
            positive_range: false,
        },
    );

    let (mut timed, asked) = mm_driver(sc, now);
    let mut seen = Seen::default();
    drain(&mut timed, &mut seen);
    let end = feed_over_time(&mut timed, &mut seen, now - 250 * MS, data, 250 * MS);
    check_events(
        &who,
        sc.node,
        &asked,
        &seen.events,
        timed.stats(),
        Limits {
            max_rx: 255 * nmea::MAX_LINE / 2,
            toa_window: (300 * S, S),
            positive_range: false,
        },
    );

    // Reconnect at the next whole second + 60 ms (the clock window) and configure again.
    let t = (end / S + 2) * S + 60 * MS;
    timed.disconnected(t);
    timed.connected(t);
    drain_events(&mut timed);
    answer_mm_setup(&mut timed, t);
    let after: Vec<ModemEvent> = std::iter::from_fn(|| timed.poll_event()).collect();
    assert!(
        after.contains(&ModemEvent::Ready),
        "{who}: not ready again after a reconnection: {after:?}"
    );
    assert!(timed.is_ready(), "{who}");
}

fn drain_events(d: &mut dyn ModemDriver) {
    while d.poll_event().is_some() {}
}

// ----- the EvoLogics driver -----

/// When the EvoLogics harness configures its driver.
pub const EVO_T_READY: u64 = 10 * S;
/// The System Clock the harness's modem answers at configuration (µs): the mission's 10 s is the
/// counter's 419.888076 s.
pub const EVO_COUNTER: u32 = 419_888_076;
/// Unix time of the EvoLogics runs' mission epoch.
pub const EVO_EPOCH_NS: i64 = 1_750_000_000_000_000_000;

/// Answer the configuration dialogue as the tests' cooperative modem does: `OK` to every setting, the
/// counter to `AT?CLOCK`, all at `now`.
fn answer_evo_setup(d: &mut EvoLogicsDriver, now: u64) {
    let mode = d.mode();
    for _ in 0..16 {
        let Some(cmd) = d.poll_output() else { return };
        let cmd = String::from_utf8_lossy(&cmd).into_owned();
        let cmd = cmd.trim_start_matches("+++").trim_end();
        let (head, body) = if cmd == "AT?CLOCK" {
            ("AT?CLOCK", EVO_COUNTER.to_string())
        } else {
            (cmd.get(..5).unwrap_or(cmd), "OK".to_string())
        };
        let mut answer = Vec::new();
        if mode == EvoMode::Data {
            answer.extend_from_slice(format!("+++{head}:{}:", body.len()).as_bytes());
        }
        answer.extend_from_slice(body.as_bytes());
        answer.extend_from_slice(b"\r\n");
        d.receive_bytes(now, &answer);
    }
}

/// An EvoLogics scenario, from the input's length: command or data mode, this node 0 or 1, and what is
/// queued: an acknowledged transmission to the other node and a synchronous broadcast 2 s later, or a
/// two-way range and an unacknowledged transmission.
#[derive(Clone, Copy, Debug)]
pub struct EvoScenario {
    pub mode: EvoMode,
    pub node: u8,
    pub requests: u8,
}

impl EvoScenario {
    pub fn of(data: &[u8]) -> Self {
        let s = data.len() % 8;
        EvoScenario {
            mode: if s & 1 == 0 {
                EvoMode::Data
            } else {
                EvoMode::Command
            },
            node: ((s >> 1) & 1) as u8,
            requests: (s >> 2) as u8,
        }
    }
}

fn evo_driver(sc: EvoScenario, now: u64) -> (EvoLogicsDriver, Asked) {
    let mut d = EvoLogicsDriver::new(DriverConfig::new(sc.node, EVO_EPOCH_NS), sc.mode);
    d.connected(EVO_T_READY);
    answer_evo_setup(&mut d, EVO_T_READY);
    let ready: Vec<ModemEvent> = std::iter::from_fn(|| d.poll_event()).collect();
    assert_eq!(
        ready,
        vec![ModemEvent::Ready],
        "the harness's configuration"
    );
    let other = 1 - sc.node;
    let mut asked = Asked::default();
    let tx = |dest, ack, timing| Transmission {
        dest,
        payload: b"fuzz-frame".to_vec(),
        timing,
        ack,
    };
    if sc.requests == 0 {
        d.transmit(now, tx(other, true, TxTiming::Now))
            .expect("queued");
        asked.tx.push(other);
        d.transmit(now, tx(BROADCAST, false, TxTiming::At(now + 2 * S)))
            .expect("queued");
        asked.tx.push(BROADCAST);
    } else {
        d.range(now, other).expect("queued");
        asked.range.push(other);
        d.transmit(now, tx(other, false, TxTiming::Now))
            .expect("queued");
        asked.tx.push(other);
    }
    (d, asked)
}

/// The EvoLogics driver, ready with two requests queued, fed `data` as the modem's output: the same
/// properties as [`check_micromodem`]'s (chunking-proof framing, sane events and counters over time, a
/// reconnection configures it again), with a frame heard at most 64 bytes and its time of arrival
/// within half the System Clock's 71.6-minute wrap of when it was reported.
pub fn check_evologics(data: &[u8]) {
    let sc = EvoScenario::of(data);
    let who = format!("EvoLogics {sc:?}");
    let now = EVO_T_READY + 100 * MS;
    let half_wrap_ns = (1u64 << 31) * 1000;

    let (mut whole, asked) = evo_driver(sc, now);
    let mut seen_whole = Seen::default();
    drain(&mut whole, &mut seen_whole);
    whole.receive_bytes(now, data);
    drain(&mut whole, &mut seen_whole);

    let (mut bytewise, _) = evo_driver(sc, now);
    let mut seen_bytewise = Seen::default();
    drain(&mut bytewise, &mut seen_bytewise);
    for b in data {
        bytewise.receive_bytes(now, std::slice::from_ref(b));
        drain(&mut bytewise, &mut seen_bytewise);
    }
    assert_eq!(seen_bytewise, seen_whole, "{who}: byte by byte vs whole");
    assert_eq!(
        bytewise.stats(),
        whole.stats(),
        "{who}: stats, byte by byte vs whole"
    );
    assert_eq!(
        bytewise.next_deadline_ns(),
        whole.next_deadline_ns(),
        "{who}: deadline"
    );
    check_events(
        &who,
        sc.node,
        &asked,
        &seen_whole.events,
        whole.stats(),
        Limits {
            max_rx: MAX_PAYLOAD,
            toa_window: (half_wrap_ns, half_wrap_ns),
            positive_range: true,
        },
    );

    let (mut timed, asked) = evo_driver(sc, now);
    let mut seen = Seen::default();
    drain(&mut timed, &mut seen);
    let end = feed_over_time(&mut timed, &mut seen, now - 250 * MS, data, 250 * MS);
    check_events(
        &who,
        sc.node,
        &asked,
        &seen.events,
        timed.stats(),
        Limits {
            max_rx: MAX_PAYLOAD,
            toa_window: (half_wrap_ns, half_wrap_ns),
            positive_range: true,
        },
    );

    let t = end + S;
    timed.disconnected(t);
    timed.connected(t);
    drain_events(&mut timed);
    answer_evo_setup(&mut timed, t);
    let after: Vec<ModemEvent> = std::iter::from_fn(|| timed.poll_event()).collect();
    assert!(
        after.contains(&ModemEvent::Ready),
        "{who}: not ready again after a reconnection: {after:?}"
    );
}
