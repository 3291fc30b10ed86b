//! The Micro-Modem driver through its public API: NMEA framing against the verified vectors, and
//! scripted dialogues with exact bytes and exact events. No I/O: the test plays the modem.

use acoustic_modem_gateway::driver::{
    DriverConfig, ModemDriver, ModemEvent, ModemKind, Received, Refused, Transmission, TxTiming,
    BROADCAST,
};
use acoustic_modem_gateway::micromodem::nmea::{self, Line, LineReader, ParseError};
use acoustic_modem_gateway::micromodem::{self, MicroModemDriver};
use proptest::prelude::*;

const S: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;
/// 2013-10-08T18:00:00Z, the day of the verified `$CACST` vector.
const EPOCH_S: i64 = 1_381_255_200;
const EPOCH: i64 = EPOCH_S * 1_000_000_000;

/// The verified vectors of the notes (checksums recomputed there).
const VECTORS: &[&str] = &[
    "$CAREV,181807,AUV,2.0.27087*12",
    "$CACFG,SRC,1*33",
    "$CAERR,163553,NMEA,12,Unknown command*4B",
    "$CCTXD,2,1,1,*7A",
    "$CCTXD,2,1,1*56",
    "$CAMPA,1,2*5D",
    "$CAMPR,2,1,0.0101*7C",
    "$CAMUA,1,2,1fab*20",
    "$CARXD,4,6,1,1,4379636c6520546573742066726f6d20536563757265435254*3D",
    "$CACST,6,0,20131008181917.655045,3,1539,25,0384,0150,141,01,01,01,01,1,000,001,0,5,1,0,150,49.2,26.4,-100,-23.4,-01,1.1,-6,900,0025*60",
];
const VECTOR_RXD: &str = "$CARXD,4,6,1,1,4379636c6520546573742066726f6d20536563757265435254*3D";
const VECTOR_CST: &str = "$CACST,6,0,20131008181917.655045,3,1539,25,0384,0150,141,01,01,01,01,1,000,001,0,5,1,0,150,49.2,26.4,-100,-23.4,-01,1.1,-6,900,0025*60";

// ----- helpers (independent of the code under test) -----

/// `$body*HH\r\n`, checksum computed here, not by the driver.
fn nm(body: &str) -> String {
    let sum = body.bytes().fold(0u8, |a, b| a ^ b);
    format!("${body}*{sum:02X}\r\n")
}

fn config(address: u8) -> DriverConfig {
    DriverConfig::new(address, EPOCH)
}

/// Mission time `s` seconds + `ms` milliseconds.
fn at(s: u64, ms: u64) -> u64 {
    s * S + ms * MS
}

fn outputs(d: &mut MicroModemDriver) -> Vec<String> {
    std::iter::from_fn(|| d.poll_output())
        .map(|b| String::from_utf8(b).expect("ASCII output"))
        .collect()
}

fn events(d: &mut MicroModemDriver) -> Vec<ModemEvent> {
    std::iter::from_fn(|| d.poll_event()).collect()
}

fn feed(d: &mut MicroModemDriver, now: u64, body: &str) {
    d.receive_bytes(now, nm(body).as_bytes());
}

/// The configuration a Micro-Modem 2 driver for modem address `modem` sends, in order, with the clock
/// set for `clock` (the next whole second).
fn mm2_setup(modem: u8, clock: &str) -> Vec<String> {
    vec![
        nm(&format!("CCCFG,SRC,{modem}")),
        nm("CCCFG,CST,1"),
        nm("CCCFG,XST,1"),
        nm("CCCFG,REV,1"),
        nm("CCCFG,timing.syncnav,1"),
        nm(&format!("CCTMS,{clock},0")),
    ]
}

/// Play a cooperative modem through the configuration, starting at `now` (in the clock window).
/// Returns the lines the driver wrote.
fn answer_setup(d: &mut MicroModemDriver, now: u64) -> Vec<String> {
    let mut written = Vec::new();
    for _ in 0..20 {
        let out = outputs(d);
        if out.is_empty() {
            break;
        }
        for line in out {
            let body = line.trim_end().trim_start_matches('$');
            let body = body.split('*').next().unwrap();
            if let Some(rest) = body.strip_prefix("CCCFG,") {
                feed(d, now, &format!("CACFG,{rest}"));
            } else if let Some(rest) = body.strip_prefix("CCTMS,") {
                let time = rest.split(',').next().unwrap();
                feed(d, now, &format!("CATMS,0,{time}"));
            } else if let Some(rest) = body.strip_prefix("CCCLK,") {
                feed(d, now, &format!("CACLK,{rest}"));
            }
            written.push(line);
        }
    }
    written
}

/// A ready driver for `address`, configured at mission 1000.060 s (in the clock window).
fn ready(cfg: DriverConfig) -> MicroModemDriver {
    ready_at(cfg, at(1000, 60))
}

/// A ready driver configured at `now` (which must be in the clock window).
fn ready_at(cfg: DriverConfig, now: u64) -> MicroModemDriver {
    let mut d = MicroModemDriver::new(cfg);
    d.connected(now);
    answer_setup(&mut d, now);
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
    d
}

fn now_tx(dest: u8, payload: Vec<u8>) -> Transmission {
    Transmission {
        dest,
        payload,
        timing: TxTiming::Now,
        ack: false,
    }
}

fn received(
    src: u8,
    dest: u8,
    payload: &[u8],
    arrival_ns: Option<u64>,
    reported_ns: u64,
) -> ModemEvent {
    ModemEvent::Received(Received {
        src,
        dest,
        payload: payload.to_vec(),
        arrival_ns,
        reported_ns,
    })
}

/// A Micro-Modem 1 `$CACST` (29 fields) with the given mode, time of arrival, frames and bad frames.
fn mm1_cst(mode: u8, toa: &str, nframes: u8, nbad: u8) -> String {
    format!("CACST,{mode},{toa},1,1539,25,0384,0150,141,01,01,01,01,0,004,006,0,5,{nframes},{nbad},150,49.2,26.4,-100,-23.4,-01,1.1,-6,900,0025")
}

/// A Micro-Modem 2 `$CACST` (version 6) for `src` → `dest`.
fn mm2_cst(mode: u8, toa: &str, src: u8, dest: u8, nframes: u8, nbad: u8) -> String {
    format!("CACST,6,{mode},{toa},3,1539,25,0384,0150,141,01,01,01,01,1,{src:03},{dest:03},0,5,{nframes},{nbad},150,49.2,26.4,-100,-23.4,-01,1.1,-6,900,0025")
}

// ----- NMEA layer -----

#[test]
fn every_verified_vector_parses_with_a_matching_checksum() {
    for v in VECTORS {
        let s = nmea::parse(v.as_bytes()).unwrap_or_else(|e| panic!("{v}: {e}"));
        assert!(s.had_checksum, "{v}");
        let (body, sum) = v[1..].split_once('*').unwrap();
        assert_eq!(
            format!("{:02X}", nmea::checksum(body.as_bytes())),
            sum,
            "{v}"
        );
        assert_eq!(s.address, &body[..5]);
        assert_eq!(s.fields.len(), body.split(',').count() - 1);
    }
    let cst = nmea::parse(VECTOR_CST.as_bytes()).unwrap();
    assert_eq!(
        (cst.talker(), cst.id(), cst.field(2)),
        ("CA", "CST", Some("20131008181917.655045"))
    );
    assert_eq!(cst.fields.len(), 30);
    let txd = nmea::parse(b"$CCTXD,2,1,1,*7A").unwrap();
    assert_eq!(txd.fields, vec!["2", "1", "1", ""]);
}

#[test]
fn a_one_character_change_is_detected_in_every_vector() {
    for v in VECTORS {
        let star = v.find('*').unwrap();
        for i in 1..star {
            let mut bytes = v.as_bytes().to_vec();
            // A change that keeps the line printable and does not add a separator.
            bytes[i] = if bytes[i] == b'0' { b'1' } else { b'0' };
            match nmea::parse(&bytes) {
                Err(ParseError::BadChecksum { found, .. }) => {
                    assert_eq!(format!("{found:02X}"), &v[star + 1..])
                }
                other => panic!("{v} changed at {i}: {other:?}"),
            }
        }
        let mut bytes = v.as_bytes().to_vec();
        let last = bytes.len() - 1;
        bytes[last] = if bytes[last] == b'0' { b'1' } else { b'0' };
        assert!(
            matches!(nmea::parse(&bytes), Err(ParseError::BadChecksum { .. })),
            "{v}"
        );
    }
}

#[test]
fn formatting_reproduces_the_host_vectors_exactly() {
    assert_eq!(
        nmea::format("CCTXD", &["2", "1", "1", ""]),
        "$CCTXD,2,1,1,*7A\r\n"
    );
    assert_eq!(
        nmea::format("CCTXD", &["2", "1", "1"]),
        "$CCTXD,2,1,1*56\r\n"
    );
    assert_eq!(nmea::format("CACFG", &["SRC", "1"]), "$CACFG,SRC,1*33\r\n");
    assert_eq!(
        nmea::format("CAMPR", &["2", "1", "0.0101"]),
        "$CAMPR,2,1,0.0101*7C\r\n"
    );
}

#[test]
fn parsing_accepts_no_checksum_and_either_case_and_rejects_non_nmea() {
    let s = nmea::parse(b"$CAMPA,1,2").unwrap();
    assert!(!s.had_checksum);
    assert_eq!(s.fields, vec!["1", "2"]);
    assert!(nmea::parse(b"$CAMUA,1,2,1fab*20").is_ok());
    assert!(nmea::parse(b"$CCTXD,2,1,1,*7a").is_ok());
    assert!(nmea::parse(b"  $CAMPA,1,2*5D  ").is_ok());
    for bad in [
        &b"CAMPA,1,2*5D"[..],
        b"$",
        b"$*00",
        b"$CAMPA,1,2*5",
        b"$CAMPA,1,2*5DX",
        b"$ca,1",
        b"$CAMPA,\xff*00",
    ] {
        assert_eq!(
            nmea::parse(bad),
            Err(ParseError::NotNmea),
            "{:?}",
            String::from_utf8_lossy(bad)
        );
    }
}

#[test]
fn hex_is_written_lower_case_and_read_in_either_case() {
    assert_eq!(nmea::hex_encode(&[0x1f, 0xab, 0x00, 0xff]), "1fab00ff");
    assert_eq!(
        nmea::hex_decode("1FAB00ff"),
        Some(vec![0x1f, 0xab, 0x00, 0xff])
    );
    assert_eq!(nmea::hex_decode(""), Some(vec![]));
    assert_eq!(nmea::hex_decode("1fa"), None);
    assert_eq!(nmea::hex_decode("1g"), None);
}

#[test]
fn the_line_reader_splits_on_cr_and_lf_in_any_chunking_and_bounds_lines() {
    let mut r = LineReader::new();
    let mut lines = r.feed(b"$A\r\n$B\n\r\r$C");
    assert_eq!(
        lines,
        vec![Line::Text(b"$A".to_vec()), Line::Text(b"$B".to_vec())]
    );
    lines = r.feed(b"D\r");
    assert_eq!(lines, vec![Line::Text(b"$CD".to_vec())]);
    let mut long = vec![b'x'; nmea::MAX_LINE + 10];
    long.extend_from_slice(b"$CAMPA,1,2*5D\r\n");
    assert_eq!(
        r.feed(&long),
        vec![Line::Overlong, Line::Text(b"$CAMPA,1,2*5D".to_vec())]
    );
    let exactly = vec![b'y'; nmea::MAX_LINE];
    assert_eq!(r.feed(&exactly), vec![]);
    assert_eq!(r.feed(b"\n"), vec![Line::Text(exactly)]);
}

// ----- configuration -----

#[test]
fn connecting_configures_the_modem_then_reports_ready() {
    let mut d = MicroModemDriver::new(config(1));
    assert_eq!(d.kind(), ModemKind::MicroModem);
    assert_eq!(d.transmit(0, now_tx(0, vec![1])), Err(Refused::NotReady));
    let now = at(1000, 60);
    d.connected(now);
    let expected = mm2_setup(2, "2013-10-08T18:16:41Z");
    for (i, line) in expected.iter().enumerate() {
        assert_eq!(outputs(&mut d), vec![line.clone()], "step {i}");
        assert_eq!(events(&mut d), vec![]);
        assert!(!d.is_ready());
        let body = &line[3..line.find('*').unwrap()];
        let echo = if line.starts_with("$CCTMS") {
            "CATMS,0,2013-10-08T18:16:41Z".to_string()
        } else {
            format!("CA{body}")
        };
        feed(&mut d, now + 5 * MS, &echo);
    }
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
    assert!(d.is_ready());
    assert_eq!(d.stats().garbage, 0);
}

#[test]
fn a_micromodem_1_gets_ccclk_and_snv() {
    let mut cfg = config(0);
    cfg.micromodem2 = false;
    let mut d = MicroModemDriver::new(cfg);
    d.connected(at(1000, 60));
    let written = answer_setup(&mut d, at(1000, 60));
    assert_eq!(
        written,
        vec![
            nm("CCCFG,SRC,1"),
            nm("CCCFG,CST,1"),
            nm("CCCFG,XST,1"),
            nm("CCCFG,REV,1"),
            nm("CCCFG,SNV,1"),
            nm("CCCLK,2013,10,8,18,16,41"),
        ]
    );
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
}

#[test]
fn the_clock_is_set_50_to_100_ms_after_a_second_with_the_next_second() {
    let mut d = MicroModemDriver::new(config(1));
    let now = at(1000, 500);
    d.connected(now);
    for _ in 0..5 {
        let line = outputs(&mut d).pop().unwrap();
        let body = &line[3..line.find('*').unwrap()];
        feed(&mut d, now, &format!("CA{body}"));
    }
    assert_eq!(
        outputs(&mut d),
        Vec::<String>::new(),
        "not in the window yet"
    );
    assert_eq!(d.next_deadline_ns(), Some(at(1001, 50)));
    d.tick(at(1001, 20));
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    d.tick(at(1001, 50));
    assert_eq!(outputs(&mut d), vec![nm("CCTMS,2013-10-08T18:16:42Z,0")]);
    feed(&mut d, at(1001, 90), "CATMS,0,2013-10-08T18:16:42Z");
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
}

#[test]
fn the_clock_set_carries_across_a_year_end() {
    // Epoch 2023-12-31T23:59:59Z: mission 0.060 s; the next second is 2024-01-01T00:00:00Z.
    let mut d = MicroModemDriver::new(DriverConfig::new(1, 1_704_067_199 * 1_000_000_000));
    d.connected(60 * MS);
    let written = answer_setup(&mut d, 60 * MS);
    assert_eq!(written.last().unwrap(), &nm("CCTMS,2024-01-01T00:00:00Z,0"));
}

#[test]
fn an_unanswered_command_is_retried_then_given_up_without_wedging() {
    let mut d = MicroModemDriver::new(config(1));
    let t0 = at(1000, 60);
    d.connected(t0);
    assert_eq!(outputs(&mut d), vec![nm("CCCFG,SRC,2")]);
    assert_eq!(d.next_deadline_ns(), Some(t0 + 5 * S));
    d.tick(t0 + 5 * S - 1);
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    d.tick(t0 + 5 * S);
    assert_eq!(outputs(&mut d), vec![nm("CCCFG,SRC,2")]);
    d.tick(t0 + 10 * S);
    assert_eq!(outputs(&mut d), vec![nm("CCCFG,SRC,2")]);
    assert_eq!(events(&mut d), vec![]);
    d.tick(t0 + 15 * S);
    assert_eq!(outputs(&mut d), vec![nm("CCCFG,CST,1")]);
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::ModemError(
            "no answer to $CCCFG,SRC,2 after 3 tries".into()
        )]
    );
    assert_eq!(d.command_timeouts(), 3);
    assert_eq!(d.stats().modem_errors, 1);
    // A wrong value is not an echo.
    feed(&mut d, t0 + 15 * S, "CACFG,CST,0");
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    feed(&mut d, t0 + 15 * S, "CACFG,CST,1");
    assert_eq!(outputs(&mut d), vec![nm("CCCFG,XST,1")]);
}

#[test]
fn a_command_the_firmware_does_not_know_is_reported_and_skipped() {
    let mut d = MicroModemDriver::new(config(1));
    let now = at(1000, 60);
    d.connected(now);
    for _ in 0..4 {
        let line = outputs(&mut d).pop().unwrap();
        let body = &line[3..line.find('*').unwrap()];
        feed(&mut d, now, &format!("CA{body}"));
    }
    assert_eq!(outputs(&mut d), vec![nm("CCCFG,timing.syncnav,1")]);
    d.receive_bytes(now, b"$CAERR,163553,NMEA,12,Unknown command*4B\r\n");
    assert_eq!(outputs(&mut d), vec![nm("CCTMS,2013-10-08T18:16:41Z,0")]);
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::ModemError("NMEA,12,Unknown command".into())]
    );
    assert_eq!(d.stats().modem_errors, 1);
}

// ----- transmit -----

/// Run a transmit cycle as the modem would, returning what the driver wrote after its `$CCCYC`.
fn play_cycle(
    d: &mut MicroModemDriver,
    now: u64,
    src: u8,
    dest: u8,
    ack: u8,
    frames: &[usize],
) -> Vec<String> {
    let mut written = Vec::new();
    let n = frames.len();
    let rate = if frames.iter().all(|&b| b <= 32) && n == 1 {
        0
    } else {
        1
    };
    feed(d, now, &format!("CACYC,0,{src},{dest},{rate},{ack},{n}"));
    for (i, &max) in frames.iter().enumerate() {
        feed(
            d,
            now,
            &format!("CADRQ,181807,{src},{dest},{ack},{max},{}", i + 1),
        );
        written.extend(outputs(d));
        feed(d, now, &format!("CATXD,{src},{dest},{ack},{max}"));
    }
    written
}

#[test]
fn a_rate_0_ping_goes_through_the_whole_dialogue() {
    let mut d = ready(config(1));
    let payload: Vec<u8> = (0..32).collect();
    let now = at(1001, 0);
    d.transmit(now, now_tx(0, payload.clone())).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,0,0,1")]);
    feed(&mut d, now, "CACYC,0,2,1,0,0,1");
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    assert_eq!(events(&mut d), vec![]);
    feed(&mut d, now + 10 * MS, "CADRQ,181807,2,1,0,32,1");
    let hex: String = payload.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(outputs(&mut d), vec![nm(&format!("CCTXD,2,1,0,{hex}"))]);
    assert_eq!(events(&mut d), vec![]);
    feed(&mut d, now + 60 * MS, "CATXD,2,1,0,32");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 0,
            tx_ns: None
        }]
    );
    assert_eq!(d.stats().sent, 1);
    assert_eq!(d.stats().send_failures, 0);
}

#[test]
fn a_64_byte_report_goes_in_one_rate_1_frame_and_65_bytes_in_two() {
    let mut d = ready(config(2));
    let report: Vec<u8> = (0..64).map(|i| i as u8 ^ 0xa5).collect();
    d.transmit(at(1001, 0), now_tx(0, report.clone())).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,3,1,1,0,1")]);
    let written = play_cycle(&mut d, at(1001, 10), 3, 1, 0, &[64]);
    assert_eq!(
        written,
        vec![nm(&format!("CCTXD,3,1,0,{}", nmea::hex_encode(&report)))]
    );
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 0,
            tx_ns: None
        }]
    );
    // The transmit statistics free the modem for the next cycle.
    feed(
        &mut d,
        at(1003, 0),
        "CAXST,6,20131008,181803.000000,3,0,200,5000,25000,1,3,1,0,1,1,5,64",
    );

    let long: Vec<u8> = (0..65).collect();
    d.transmit(at(1004, 0), now_tx(0, long.clone())).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,3,1,1,0,2")]);
    let written = play_cycle(&mut d, at(1004, 10), 3, 1, 0, &[64, 64]);
    assert_eq!(
        written,
        vec![
            nm(&format!("CCTXD,3,1,0,{}", nmea::hex_encode(&long[..64]))),
            nm(&format!("CCTXD,3,1,0,{}", nmea::hex_encode(&long[64..]))),
        ]
    );
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 0,
            tx_ns: None
        }]
    );
    assert_eq!(d.stats().sent, 2);
}

#[test]
fn max_payload_follows_the_long_rate() {
    let sizes = [
        (1, true, 192),
        (2, true, 192),
        (3, true, 512),
        (4, true, 512),
        (5, true, 2048),
        (6, true, 192),
        (6, false, 192),
        (9, true, 192),
        (0, true, 192),
    ];
    for (rate, mm2, max) in sizes {
        let mut cfg = config(1);
        cfg.long_rate = rate;
        cfg.micromodem2 = mm2;
        assert_eq!(
            MicroModemDriver::new(cfg).max_payload(),
            max,
            "rate {rate} mm2 {mm2}"
        );
    }
    let mut d = ready(config(1));
    assert_eq!(
        d.transmit(0, now_tx(0, vec![0; 193])),
        Err(Refused::TooLong { len: 193, max: 192 })
    );
    assert!(matches!(
        d.transmit(0, now_tx(0, vec![])),
        Err(Refused::Unsupported(_))
    ));
    assert!(
        matches!(
            d.transmit(0, now_tx(1, vec![1])),
            Err(Refused::Unsupported(_))
        ),
        "to itself"
    );
    assert!(matches!(
        d.transmit(0, now_tx(200, vec![1])),
        Err(Refused::Unsupported(_))
    ));
}

#[test]
fn a_rate_5_packet_uses_256_byte_frames() {
    let mut cfg = config(1);
    cfg.long_rate = 5;
    let mut d = ready(cfg);
    d.transmit(at(1001, 0), now_tx(0, vec![7; 600])).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,5,0,3")]);
    feed(&mut d, at(1001, 10), "CADRQ,181807,2,1,0,256,3");
    assert_eq!(
        outputs(&mut d),
        vec![nm(&format!("CCTXD,2,1,0,{}", "07".repeat(88)))]
    );
}

#[test]
fn a_timed_transmission_is_issued_half_a_second_before_its_second() {
    let mut d = ready(config(0));
    let t = at(1010, 0);
    d.transmit(
        at(1001, 0),
        Transmission {
            dest: BROADCAST,
            payload: b"ping".to_vec(),
            timing: TxTiming::At(t),
            ack: true,
        },
    )
    .unwrap();
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    assert_eq!(d.next_deadline_ns(), Some(at(1009, 500)));
    d.tick(at(1009, 499));
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    d.tick(at(1009, 500));
    // Broadcast: modem address 0, and no acknowledgement asked.
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,1,0,0,0,1")]);
    let written = play_cycle(&mut d, at(1009, 560), 1, 0, 0, &[32]);
    assert_eq!(written, vec![nm("CCTXD,1,0,0,70696e67")]);
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: BROADCAST,
            tx_ns: Some(t)
        }]
    );

    // Confirmed only after its second: it leaves on a later edge, so its time is not claimed.
    feed(&mut d, at(1012, 0), "CAXST,1");
    feed(&mut d, at(1013, 0), "CAXST,2");
    let t = at(1020, 0);
    let tx = Transmission {
        dest: 1,
        payload: b"late".to_vec(),
        timing: TxTiming::At(t),
        ack: false,
    };
    d.transmit(at(1013, 0), tx).unwrap();
    d.tick(at(1019, 500));
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,1,2,0,0,1")]);
    feed(&mut d, at(1019, 600), "CADRQ,181807,1,2,0,32,1");
    assert_eq!(outputs(&mut d), vec![nm("CCTXD,1,2,0,6c617465")]);
    feed(&mut d, t, "CATXD,1,2,0,4");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 1,
            tx_ns: None
        }]
    );
}

#[test]
fn a_timed_transmission_whose_turn_comes_too_late_expires() {
    let mut d = ready(config(0));
    d.transmit(at(1001, 0), now_tx(1, vec![1; 10])).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,1,2,0,0,1")]);
    let t = at(1002, 0);
    d.transmit(
        at(1001, 0),
        Transmission {
            dest: 1,
            payload: vec![2],
            timing: TxTiming::At(t),
            ack: false,
        },
    )
    .unwrap();
    // The first cycle holds the modem past t − 200 ms.
    d.tick(at(1001, 500));
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    let written = play_cycle(&mut d, at(1001, 900), 1, 2, 0, &[32]);
    assert_eq!(written.len(), 1);
    feed(&mut d, at(1001, 950), "CAXST,ignored");
    feed(&mut d, at(1001, 990), "CAXST,ignored");
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Sent {
                dest: 1,
                tx_ns: None
            },
            ModemEvent::Failed {
                dest: 1,
                reason: format!("expired: its turn came too late to transmit at {t} ns")
            },
        ]
    );
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    assert_eq!(d.stats().send_failures, 1);
}

#[test]
fn a_timed_transmission_must_be_on_a_whole_utc_second() {
    let mut d = ready(config(0));
    let tx = Transmission {
        dest: 1,
        payload: vec![1],
        timing: TxTiming::At(at(1010, 1)),
        ack: false,
    };
    assert!(matches!(
        d.transmit(at(1001, 0), tx),
        Err(Refused::Unsupported(_))
    ));
    // With an epoch off the second, mission whole seconds are not UTC ones.
    // (Mission 1000.810 s is UTC 60 ms past a second.)
    let mut d = ready_at(DriverConfig::new(0, EPOCH + 250_000_000), at(1000, 810));
    let tx = Transmission {
        dest: 1,
        payload: vec![1],
        timing: TxTiming::At(at(1010, 750)),
        ack: false,
    };
    assert_eq!(d.transmit(at(1001, 0), tx), Ok(()));
    let tx = Transmission {
        dest: 1,
        payload: vec![1],
        timing: TxTiming::At(at(1010, 0)),
        ack: false,
    };
    assert!(matches!(
        d.transmit(at(1001, 0), tx),
        Err(Refused::Unsupported(_))
    ));
}

#[test]
fn the_next_cycle_waits_for_the_transmit_statistics() {
    let mut d = ready(config(1));
    d.transmit(at(1001, 0), now_tx(0, vec![1])).unwrap();
    d.transmit(at(1001, 0), now_tx(0, vec![2])).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,0,0,1")]);
    play_cycle(&mut d, at(1001, 10), 2, 1, 0, &[32]);
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 0,
            tx_ns: None
        }]
    );
    assert_eq!(outputs(&mut d), Vec::<String>::new(), "still transmitting");
    feed(
        &mut d,
        at(1002, 0),
        "CAXST,6,20131008,181802.000000,3,0,200,5000,25000,0,2,1,0,1,1,1,0",
    );
    assert_eq!(
        outputs(&mut d),
        Vec::<String>::new(),
        "rate 0: the data packet's statistics are still due"
    );
    feed(
        &mut d,
        at(1005, 0),
        "CAXST,6,20131008,181805.000000,3,0,200,5000,25000,0,2,1,0,1,1,5,1",
    );
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,0,0,1")]);
    // Without statistics, the command timeout frees the modem.
    play_cycle(&mut d, at(1005, 10), 2, 1, 0, &[32]);
    d.transmit(at(1005, 20), now_tx(0, vec![3])).unwrap();
    assert_eq!(d.next_deadline_ns(), Some(at(1010, 10)));
    d.tick(at(1010, 10));
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,0,0,1")]);
}

#[test]
fn an_acknowledged_transmission_is_delivered_or_fails() {
    let mut d = ready(config(1));
    d.transmit(
        at(1001, 0),
        Transmission {
            dest: 0,
            payload: vec![9; 4],
            timing: TxTiming::Now,
            ack: true,
        },
    )
    .unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,0,1,1")]);
    assert_eq!(
        play_cycle(&mut d, at(1001, 10), 2, 1, 1, &[32]),
        vec![nm("CCTXD,2,1,1,09090909")]
    );
    // An acknowledgement from another node, or for another modem, is not ours.
    feed(&mut d, at(1004, 0), "CAACK,3,2,1,1");
    feed(&mut d, at(1004, 0), "CAACK,1,3,1,1");
    feed(&mut d, at(1004, 0), "CAACK,1,2,1,1");
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Sent {
                dest: 0,
                tx_ns: None
            },
            ModemEvent::Delivered { dest: 0 }
        ]
    );

    d.tick(at(1020, 0));
    d.transmit(
        at(1020, 0),
        Transmission {
            dest: 0,
            payload: vec![9; 4],
            timing: TxTiming::Now,
            ack: true,
        },
    )
    .unwrap();
    outputs(&mut d);
    play_cycle(&mut d, at(1020, 10), 2, 1, 1, &[32]);
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 0,
            tx_ns: None
        }]
    );
    d.tick(at(1030, 9));
    assert_eq!(events(&mut d), vec![]);
    d.tick(at(1030, 10));
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Failed {
            dest: 0,
            reason: "no acknowledgement".into()
        }]
    );
    assert_eq!(d.stats().send_failures, 1);
}

#[test]
fn a_data_timeout_mid_cycle_fails_the_request_and_the_next_one_goes() {
    let mut d = ready(config(1));
    d.transmit(at(1001, 0), now_tx(0, vec![1])).unwrap();
    d.transmit(at(1001, 0), now_tx(3, vec![2])).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,0,0,1")]);
    feed(&mut d, at(1001, 10), "CACYC,0,2,1,0,0,1");
    feed(&mut d, at(1003, 10), "CAERR,181803,DATA_TIMEOUT,1");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Failed {
            dest: 0,
            reason: "DATA_TIMEOUT,1".into()
        }]
    );
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,4,0,0,1")]);
    let stats = d.stats();
    assert_eq!(
        (stats.send_failures, stats.modem_errors, stats.sent),
        (1, 1, 0)
    );
}

#[test]
fn no_data_request_within_the_timeout_fails_the_request() {
    let mut d = ready(config(1));
    d.transmit(at(1001, 0), now_tx(0, vec![1])).unwrap();
    d.transmit(at(1001, 0), now_tx(0, vec![2])).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,0,0,1")]);
    assert_eq!(d.next_deadline_ns(), Some(at(1006, 0)));
    d.tick(at(1005, 999));
    assert_eq!(events(&mut d), vec![]);
    d.tick(at(1006, 0));
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Failed {
            dest: 0,
            reason: "no data request ($CADRQ) from the modem in time".into()
        }]
    );
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,0,0,1")]);
    assert_eq!(d.stats().send_failures, 1);
    assert_eq!(d.command_timeouts(), 1);
}

#[test]
fn a_poll_from_another_node_gets_the_empty_frame_of_the_verified_vector() {
    let mut d = ready(config(1));
    feed(&mut d, at(1001, 0), "CACYC,0,2,1,0,1,1");
    d.receive_bytes(at(1001, 0), b"$CADRQ,181807,2,1,1,32,1\r\n");
    assert_eq!(outputs(&mut d), vec!["$CCTXD,2,1,1,*7A\r\n".to_string()]);
    assert_eq!(events(&mut d), vec![]);
    // A frame number we do not have, in our own cycle, gets the same.
    d.transmit(at(1002, 0), now_tx(0, vec![5])).unwrap();
    outputs(&mut d);
    feed(&mut d, at(1002, 10), "CADRQ,181807,2,1,0,32,2");
    assert_eq!(outputs(&mut d), vec!["$CCTXD,2,1,0,*7B\r\n".to_string()]);
    assert_eq!(d.stats().garbage, 0);
}

#[test]
fn the_queue_is_bounded() {
    let mut d = ready(config(1));
    for i in 0..=micromodem::QUEUE_LIMIT {
        d.transmit(at(1001, 0), now_tx(0, vec![i as u8])).unwrap();
    }
    let n = micromodem::QUEUE_LIMIT;
    assert_eq!(
        d.transmit(at(1001, 0), now_tx(0, vec![0])),
        Err(Refused::QueueFull(n))
    );
    assert_eq!(d.range(at(1001, 0), 0), Err(Refused::QueueFull(n)));
}

// ----- receive -----

#[test]
fn a_received_frame_with_mm2_statistics_has_the_exact_time_of_arrival() {
    // This driver is node 5 (modem 6); the vector's frame is from modem 4 (node 3).
    let mut d = ready(config(5));
    let now = at(1158, 0);
    d.receive_bytes(now, format!("{VECTOR_RXD}\r\n").as_bytes());
    assert_eq!(events(&mut d), vec![]);
    d.receive_bytes(now + 3 * MS, format!("{VECTOR_CST}\r\n").as_bytes());
    // 18:19:17.655045 is 19 min 17.655045 s after the 18:00:00 epoch.
    assert_eq!(
        events(&mut d),
        vec![received(
            3,
            5,
            b"Cycle Test from SecureCRT",
            Some(1_157_655_045_000),
            now + 3 * MS
        )]
    );
    assert_eq!(d.stats().received, 1);
    assert_eq!(d.stats().garbage, 0);
}

#[test]
fn a_rate_0_reception_takes_its_arrival_from_the_cycle_init_statistics() {
    let mut d = ready(config(0));
    let t = at(1200, 0);
    feed(&mut d, t, "CACYC,0,3,1,0,0,1");
    feed(&mut d, t, &mm2_cst(0, "20131008182000.412345", 3, 1, 1, 0));
    assert_eq!(events(&mut d), vec![]);
    feed(&mut d, t + 4 * S, "CARXD,3,1,0,1,DEADbeef");
    feed(
        &mut d,
        t + 4 * S,
        &mm2_cst(0, "20131008182001.700000", 3, 1, 1, 0),
    );
    assert_eq!(
        events(&mut d),
        vec![received(
            2,
            0,
            &[0xde, 0xad, 0xbe, 0xef],
            Some(at(1200, 412) + 345_000),
            t + 4 * S
        )]
    );
}

#[test]
fn a_multi_frame_packet_is_reassembled_by_frame_number() {
    let mut d = ready(config(0));
    let t = at(1200, 0);
    feed(&mut d, t, "CACYC,0,3,1,1,0,3");
    feed(&mut d, t, "CARXD,3,1,0,2,0202");
    feed(&mut d, t, "CARXD,3,1,0,1,0101");
    feed(&mut d, t, "CARXD,3,1,0,3,03");
    feed(&mut d, t, &mm2_cst(0, "20131008182000.000001", 3, 1, 3, 0));
    assert_eq!(
        events(&mut d),
        vec![received(
            2,
            0,
            &[1, 1, 2, 2, 3],
            Some(at(1200, 0) + 1_000),
            t
        )]
    );
}

#[test]
fn a_micromodem_1_time_of_arrival_takes_today_s_date() {
    let mut d = ready(config(5));
    let now = at(1158, 0);
    d.receive_bytes(now, format!("{VECTOR_RXD}\r\n").as_bytes());
    feed(&mut d, now, &mm1_cst(0, "181917.6550", 1, 0));
    assert_eq!(
        events(&mut d),
        vec![received(
            3,
            5,
            b"Cycle Test from SecureCRT",
            Some(1_157_655_000_000),
            now
        )]
    );
}

#[test]
fn a_time_of_arrival_just_before_midnight_reported_just_after_it_keeps_its_day() {
    // Epoch 2013-10-08T23:59:00Z; midnight is mission 60 s.
    let epoch = (EPOCH_S + 5 * 3600 + 59 * 60) * 1_000_000_000;
    let mut d = MicroModemDriver::new(DriverConfig::new(5, epoch));
    d.connected(at(10, 60));
    answer_setup(&mut d, at(10, 60));
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
    let now = at(60, 200);
    d.receive_bytes(now, format!("{VECTOR_RXD}\r\n").as_bytes());
    feed(&mut d, now, &mm1_cst(0, "235959.5", 1, 0));
    d.receive_bytes(now, format!("{VECTOR_RXD}\r\n").as_bytes());
    feed(&mut d, now, &mm1_cst(0, "000000.1000", 1, 0));
    // MM2 times of arrival carry their date.
    d.receive_bytes(now, format!("{VECTOR_RXD}\r\n").as_bytes());
    feed(
        &mut d,
        now,
        &mm2_cst(0, "20131008235959.999999", 4, 6, 1, 0),
    );
    let payload = b"Cycle Test from SecureCRT";
    assert_eq!(
        events(&mut d),
        vec![
            received(3, 5, payload, Some(at(59, 500)), now),
            received(3, 5, payload, Some(at(60, 100)), now),
            received(3, 5, payload, Some(at(59, 999) + 999_000), now),
        ]
    );
}

#[test]
fn without_statistics_a_packet_is_reported_after_a_second_without_arrival() {
    let mut d = ready(config(5));
    let now = at(1158, 0);
    d.receive_bytes(now, format!("{VECTOR_RXD}\r\n").as_bytes());
    assert_eq!(d.next_deadline_ns(), Some(now + S));
    d.tick(now + S - 1);
    assert_eq!(events(&mut d), vec![]);
    d.tick(now + S);
    assert_eq!(
        events(&mut d),
        vec![received(3, 5, b"Cycle Test from SecureCRT", None, now + S)]
    );
}

#[test]
fn an_implausible_time_of_arrival_is_not_reported() {
    let mut d = ready(config(5));
    // The modem clock says 2013-10-08T18:19:17 but it is mission 2000 s (18:33:20).
    let now = at(2000, 0);
    d.receive_bytes(now, format!("{VECTOR_RXD}\r\n{VECTOR_CST}\r\n").as_bytes());
    assert_eq!(
        events(&mut d),
        vec![received(3, 5, b"Cycle Test from SecureCRT", None, now)]
    );
}

#[test]
fn bad_frames_and_bad_cycles_are_not_delivered() {
    let mut d = ready(config(0));
    let t = at(1200, 0);
    // Mode 1: bad CRC.
    feed(&mut d, t, "CARXD,3,1,0,1,01");
    feed(&mut d, t, &mm2_cst(1, "20131008182000.000000", 3, 1, 1, 1));
    // Mode 2: timeout.
    feed(&mut d, t, "CACYC,0,3,1,1,0,1");
    feed(&mut d, t, &mm2_cst(2, "20131008182000.000000", 3, 1, 1, 0));
    // A bad frame among good ones.
    feed(&mut d, t, "CACYC,0,3,1,1,0,2");
    feed(&mut d, t, "CARXD,3,1,0,1,01");
    feed(&mut d, t, "CAMSG,BAD_CRC,2");
    feed(&mut d, t, &mm2_cst(0, "20131008182000.000000", 3, 1, 2, 1));
    // A missing frame.
    feed(&mut d, t, "CACYC,0,3,1,1,0,2");
    feed(&mut d, t, "CARXD,3,1,0,2,02");
    feed(&mut d, t, &mm2_cst(0, "20131008182000.000000", 3, 1, 2, 0));
    d.tick(t + 20 * S);
    assert_eq!(events(&mut d), vec![]);
    assert_eq!(d.stats().bad_frames, 1);
    assert_eq!(d.stats().received, 0);
    assert_eq!(d.stats().garbage, 0);
}

#[test]
fn frames_for_other_modems_are_ignored_and_broadcasts_taken() {
    let mut d = ready(config(1)); // modem 2
    let t = at(1200, 0);
    feed(&mut d, t, "CARXD,1,3,0,1,01");
    feed(&mut d, t, &mm2_cst(0, "20131008182000.000000", 1, 3, 1, 0));
    feed(&mut d, t, "CARXD,1,0,0,1,02");
    feed(&mut d, t, &mm2_cst(0, "20131008182000.000000", 1, 0, 1, 0));
    feed(&mut d, t, "CARXD,1,2,0,1,03");
    feed(&mut d, t, &mm2_cst(0, "20131008182000.000000", 1, 2, 1, 0));
    let arrival = Some(at(1200, 0));
    assert_eq!(
        events(&mut d),
        vec![
            received(0, BROADCAST, &[2], arrival, t),
            received(0, 1, &[3], arrival, t)
        ]
    );
    let stats = d.stats();
    assert_eq!(
        (
            stats.received,
            stats.garbage,
            stats.bad_frames,
            stats.modem_errors
        ),
        (2, 0, 0, 0)
    );
}

#[test]
fn a_new_cycle_flushes_a_packet_still_waiting_for_its_statistics() {
    let mut d = ready(config(0));
    let t = at(1200, 0);
    feed(&mut d, t, "CARXD,3,1,0,1,01");
    feed(&mut d, t + 200 * MS, "CACYC,0,4,1,1,0,1");
    assert_eq!(
        events(&mut d),
        vec![received(2, 0, &[1], None, t + 200 * MS)]
    );
}

// ----- input hygiene -----

#[test]
fn a_bad_checksum_is_counted_and_the_line_skipped() {
    let mut d = ready(config(5));
    let now = at(1158, 0);
    let corrupt = VECTOR_RXD.replace("4379", "4378");
    d.receive_bytes(now, format!("{corrupt}\r\n{VECTOR_CST}\r\n").as_bytes());
    assert_eq!(events(&mut d), vec![]);
    assert_eq!(d.stats().bad_checksums, 1);
    d.receive_bytes(now, format!("{VECTOR_RXD}\r\n{VECTOR_CST}\r\n").as_bytes());
    assert_eq!(events(&mut d).len(), 1);
    assert_eq!(d.stats().garbage, 0);
}

#[test]
fn a_dialogue_split_at_every_byte_gives_the_same_bytes_and_events() {
    let input =
        format!("{VECTOR_RXD}\r\n{VECTOR_CST}\n\r$CAMPA,1,2*5D\r$CADRQ,181807,6,1,1,32,1\r\n");
    let run = |chunks: &[&[u8]]| {
        let mut d = ready(config(5));
        for chunk in chunks {
            d.receive_bytes(at(1158, 0), chunk);
        }
        (outputs(&mut d), events(&mut d), d.stats())
    };
    let whole = run(&[input.as_bytes()]);
    assert_eq!(whole.0, vec![nm("CCTXD,6,1,1,")]);
    assert_eq!(whole.1.len(), 1);
    assert_eq!(whole.2.garbage, 0);
    for i in 0..=input.len() {
        let (a, b) = input.as_bytes().split_at(i);
        assert_eq!(run(&[a, b]), whole, "split at {i}");
    }
    let bytes: Vec<&[u8]> = input.as_bytes().chunks(1).collect();
    assert_eq!(run(&bytes), whole, "byte by byte");
}

#[test]
fn unknown_and_non_nmea_lines_are_garbage_informational_ones_are_not() {
    let mut d = ready(config(1));
    let now = at(1001, 0);
    let informational = [
        "$CAREV,181807,AUV,2.0.27087*12",
        "$CAMPA,1,2*5D",
        "$CAMUA,1,2,1fab*20",
        "$CATXF,0",
        "$CAMSG,PACKET_TIMEOUT,1",
        "$CAXST,6,20131008,181803.000000,3,0,200,5000,25000,1,3,1,0,1,1,5,64",
        "$SNTTA,1.0,2.0,3.0,4.0,181803.00",
        "$CAMPR,2,1,0.0101*7C",
        "$CACST,6,0,20131008181917.655045,3",
        "",
        "   ",
    ];
    for line in informational {
        d.receive_bytes(now, format!("{line}\r\n").as_bytes());
    }
    assert_eq!(d.stats().garbage, 0, "informational");
    let garbage = [
        "$CAXYZ,1,2",         // unknown sentence
        "$PFOO,1",            // unknown talker
        "hello modem",        // not NMEA
        "$CARXD,x,1,0,1,01",  // malformed field
        "$CARXD,3,2,0,1,0g",  // bad hex
        "$CADRQ,181807,2",    // too few fields
        "noise$CAMPA,1,2*5D", // noise before a sentence: the noise is garbage, the sentence is read
    ];
    for line in garbage {
        d.receive_bytes(now, format!("{line}\r\n").as_bytes());
    }
    assert_eq!(d.stats().garbage, 7);
    d.receive_bytes(now, &[b'z'; 3000]);
    d.receive_bytes(now, b"$CAMPA,1,2*5D\r\n");
    assert_eq!(
        d.stats().garbage,
        8,
        "an over-long line is one garbage line"
    );
    assert_eq!(d.stats().bad_checksums, 0);
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    assert_eq!(events(&mut d), vec![]);
}

#[test]
fn modem_errors_outside_a_cycle_are_reported() {
    let mut d = ready(config(1));
    d.receive_bytes(at(1001, 0), b"$CAERR,163553,NMEA,12,Unknown command*4B\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::ModemError("NMEA,12,Unknown command".into())]
    );
    assert_eq!(d.stats().modem_errors, 1);
}

// ----- reboot and link loss -----

#[test]
fn a_reboot_mid_transmit_fails_the_cycle_reconfigures_and_sends_the_queued_request() {
    let mut d = ready(config(1));
    d.transmit(at(1001, 0), now_tx(0, vec![1])).unwrap();
    d.transmit(at(1001, 0), now_tx(3, vec![2])).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,0,0,1")]);
    feed(&mut d, at(1001, 10), "CACYC,0,2,1,0,0,1");
    feed(&mut d, at(1002, 60), "CAREV,000013,INIT,2.0.27087");
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Rebooted,
            ModemEvent::Failed {
                dest: 0,
                reason: "the modem rebooted during the request".into()
            },
        ]
    );
    assert!(!d.is_ready());
    assert_eq!(
        d.transmit(at(1002, 60), now_tx(0, vec![3])),
        Err(Refused::NotReady)
    );
    let written = answer_setup(&mut d, at(1002, 60));
    assert_eq!(written[..6], mm2_setup(2, "2013-10-08T18:16:43Z")[..]);
    assert_eq!(written[6..], [nm("CCCYC,0,2,4,0,0,1")]);
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
    let stats = d.stats();
    assert_eq!((stats.reboots, stats.send_failures), (1, 1));
}

#[test]
fn disconnecting_fails_every_request_and_connecting_configures_again() {
    let mut d = ready(config(1));
    d.transmit(at(1001, 0), now_tx(0, vec![1])).unwrap();
    d.transmit(at(1001, 0), now_tx(3, vec![2])).unwrap();
    d.range(at(1001, 0), 2).unwrap();
    outputs(&mut d);
    // Half a line, then the link goes.
    d.receive_bytes(at(1001, 5), b"$CACYC,0,2,1,");
    d.disconnected(at(1001, 10));
    let reason = "the link to the modem was lost".to_string();
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Failed {
                dest: 0,
                reason: reason.clone()
            },
            ModemEvent::Failed {
                dest: 3,
                reason: reason.clone()
            },
            ModemEvent::Failed { dest: 2, reason },
        ]
    );
    assert_eq!(d.stats().dropped_on_disconnect, 3);
    assert_eq!(d.stats().send_failures, 0);
    assert_eq!(d.next_deadline_ns(), None);
    assert_eq!(
        d.transmit(at(1002, 0), now_tx(0, vec![1])),
        Err(Refused::NotReady)
    );
    d.connected(at(1003, 60));
    // The half line is forgotten: this completes nothing.
    d.receive_bytes(at(1003, 60), b"0,0,1*5A\r\n");
    assert_eq!(d.stats().garbage, 1);
    let written = answer_setup(&mut d, at(1003, 60));
    assert_eq!(written, mm2_setup(2, "2013-10-08T18:16:44Z"));
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
}

// ----- two-way ranging -----

#[test]
fn a_two_way_range_reports_the_modem_s_one_way_time_unchanged() {
    // The beacon (node 0, modem 1) ranges to node 1 (modem 2): the verified $CAMPR is its answer.
    let mut d = ready(config(0));
    d.range(at(1001, 0), 1).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCMPC,1,2")]);
    feed(&mut d, at(1001, 10), "CAMPC,1,2");
    assert_eq!(events(&mut d), vec![]);
    d.receive_bytes(at(1001, 100), b"$CAMPR,2,1,0.0101*7C\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Range {
            dest: 1,
            one_way_s: 0.0101
        }]
    );
    assert!(matches!(
        d.range(at(1002, 0), BROADCAST),
        Err(Refused::Unsupported(_))
    ));
}

#[test]
fn an_empty_or_missing_range_reply_fails() {
    let mut d = ready(config(0));
    d.range(at(1001, 0), 1).unwrap();
    d.range(at(1001, 0), 2).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCMPC,1,2")]);
    feed(&mut d, at(1001, 100), "CAMPR,2,1,");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Failed {
            dest: 1,
            reason: "no reply to the two-way ping (empty travel time)".into()
        }]
    );
    assert_eq!(outputs(&mut d), vec![nm("CCMPC,1,3")]);
    d.tick(at(1006, 100));
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Failed {
            dest: 2,
            reason: "no reply to the two-way ping in time".into()
        }]
    );
    assert_eq!(d.stats().send_failures, 2);
}

// ----- probing a silent modem -----

#[test]
fn a_probe_is_answered_by_the_address_echo_and_an_unanswered_one_is_a_modem_error() {
    let mut d = ready(config(1));
    d.probe(at(1001, 0)).unwrap();
    // One probe at a time: asking again while it waits adds nothing.
    d.probe(at(1001, 1)).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCFQ,SRC")]);
    feed(&mut d, at(1001, 10), "CACFG,SRC,2");
    d.tick(at(1010, 0));
    assert_eq!(events(&mut d), vec![], "answered: nothing to report");
    // A transmission queued behind a probe waits for its answer, then goes.
    d.probe(at(1020, 0)).unwrap();
    d.transmit(at(1020, 0), now_tx(0, vec![1, 2, 3])).unwrap();
    assert_eq!(outputs(&mut d), vec![nm("CCCFQ,SRC")]);
    d.tick(at(1026, 0));
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::ModemError(
            "no answer to $CCCFQ,SRC in time: the modem is silent".into()
        )]
    );
    assert!(
        outputs(&mut d)[0].starts_with("$CCCYC"),
        "the queue goes on"
    );
    assert_eq!(d.stats().send_failures, 0, "a probe is no transmission");
    // Not ready: refused; a probe waiting when the link drops goes without a failure.
    let mut down = MicroModemDriver::new(config(1));
    assert_eq!(down.probe(0), Err(Refused::NotReady));
    d.disconnected(at(1030, 0));
    let mut e = ready(config(1));
    e.probe(at(1001, 0)).unwrap();
    e.disconnected(at(1001, 5));
    assert_eq!(events(&mut e), vec![]);
    assert_eq!(e.stats().dropped_on_disconnect, 0);
}

#[test]
fn being_pinged_is_informational() {
    let mut d = ready(config(1));
    d.receive_bytes(at(1001, 0), b"$CAMPA,1,2*5D\r\n");
    assert_eq!(events(&mut d), vec![]);
    assert_eq!(outputs(&mut d), Vec::<String>::new());
    assert_eq!(d.stats(), Default::default());
}

#[test]
fn addresses_map_between_nodes_and_modems() {
    assert_eq!(micromodem::modem_address(0), Some(1));
    assert_eq!(micromodem::modem_address(BROADCAST), Some(0));
    assert_eq!(micromodem::modem_address(126), Some(127));
    assert_eq!(micromodem::modem_address(127), None);
    for node in 0..127 {
        assert_eq!(
            micromodem::node_address(micromodem::modem_address(node).unwrap()),
            Some(node)
        );
    }
    assert_eq!(micromodem::node_address(0), Some(BROADCAST));
    assert_eq!(micromodem::node_address(128), None);
}

// ----- robustness -----

fn near_nmea_line() -> impl Strategy<Value = Vec<u8>> {
    let templates = prop::sample::select(vec![
        "CARXD,3,2,0,1,0102",
        "CACST,6,0,20131008181917.655045,3,1,1,1,1,1,1,1,1,1,1,003,002,0,5,1,0",
        "CACST,0,181917.6550",
        "CACYC,0,3,2,1,0,3",
        "CADRQ,181807,2,1,0,32,1",
        "CATXD,2,1,0,32",
        "CAERR,1,DATA_TIMEOUT,1",
        "CAREV,1,INIT,2",
        "CAACK,1,2,1,1",
        "CAMPR,1,2,",
        "CAMPR,1,2,0.5",
        "CAMSG,BAD_CRC,1",
        "CACFG,SRC,2",
        "CATMS,0,x",
        "CAXST,1",
        "CARXD,3,2,0,9,zz",
        "CACST,9",
    ]);
    (
        templates,
        any::<bool>(),
        prop::collection::vec((any::<usize>(), any::<u8>()), 0..3),
    )
        .prop_map(|(t, checksum, edits)| {
            let mut line = if checksum {
                nm(t).into_bytes()
            } else {
                format!("${t}\r\n").into_bytes()
            };
            for (pos, byte) in edits {
                let i = pos % line.len();
                line[i] = byte;
            }
            line
        })
}

proptest! {
    #![proptest_config(test_support::proptest_config(256))]

    #[test]
    fn no_input_panics_and_the_driver_still_works(
        pieces in prop::collection::vec(
            prop_oneof![prop::collection::vec(any::<u8>(), 0..64), near_nmea_line()], 0..24),
        cuts in prop::collection::vec(1usize..40, 1..8),
        times in prop::collection::vec(0u64..3_000_000_000, 1..8),
    ) {
        let mut d = ready(config(1));
        let stream: Vec<u8> = pieces.concat();
        let mut now = at(1001, 0);
        let mut rest = &stream[..];
        let mut i = 0;
        while !rest.is_empty() {
            let n = cuts[i % cuts.len()].min(rest.len());
            now += times[i % times.len()];
            d.receive_bytes(now, &rest[..n]);
            d.tick(now);
            let _ = d.next_deadline_ns();
            rest = &rest[n..];
            i += 1;
        }
        // End any partial line, let every timer run out, and play the modem through any reconfiguration.
        d.receive_bytes(now, b"\r\n");
        let mut t = (now / S + 100) * S + 60 * MS;
        for _ in 0..40 {
            d.tick(t);
            answer_setup(&mut d, t);
            if d.is_ready() && d.next_deadline_ns().is_none_or(|dl| dl > t + 100 * S) {
                break;
            }
            t += 20 * S;
        }
        prop_assert!(d.is_ready());
        events(&mut d);
        outputs(&mut d);
        d.transmit(t, now_tx(0, vec![0x42; 5])).unwrap();
        prop_assert_eq!(outputs(&mut d), vec![nm("CCCYC,0,2,1,0,0,1")]);
        let written = play_cycle(&mut d, t, 2, 1, 0, &[32]);
        prop_assert_eq!(written, vec![nm("CCTXD,2,1,0,4242424242")]);
        prop_assert_eq!(events(&mut d), vec![ModemEvent::Sent { dest: 0, tx_ns: None }]);
    }

    #[test]
    fn parsing_random_bytes_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
        let _ = nmea::parse(&bytes);
        let mut r = LineReader::new();
        for line in r.feed(&bytes) {
            if let Line::Text(text) = line {
                prop_assert!(!text.is_empty() && text.len() <= nmea::MAX_LINE);
                prop_assert!(!text.contains(&b'\r') && !text.contains(&b'\n'));
            }
        }
    }

    #[test]
    fn formatted_sentences_parse_back(fields in prop::collection::vec("[ -#%-)+.-~-]{0,12}", 0..6)) {
        let refs: Vec<&str> = fields.iter().map(String::as_str).collect();
        let line = nmea::format("CCTXD", &refs);
        prop_assert!(line.ends_with("\r\n"));
        let s = nmea::parse(line.trim_end().as_bytes()).unwrap();
        prop_assert_eq!(s.address, "CCTXD");
        prop_assert_eq!(s.fields, fields);
    }
}
