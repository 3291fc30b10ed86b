//! The EvoLogics S2C driver against the guide's dialogues, byte for byte, through the public API only.

use acoustic_modem_gateway::driver::{
    DriverConfig, DriverStats, ModemDriver, ModemEvent, ModemKind, Received, Refused, Transmission,
    TxTiming, BROADCAST,
};
use acoustic_modem_gateway::evologics::{
    EvoLogicsDriver, EvoMode, LineEnding, CONFIG_ATTEMPTS, MAX_PAYLOAD, QUEUE_LIMIT, RANGE_PING,
    SCHEDULE_HORIZON_NS,
};
use proptest::prelude::*;

const S: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;
/// When the tests configure: 10 s into the mission.
const T_CONF: u64 = 10 * S;
/// The command timeout of [`DriverConfig::new`].
const TIMEOUT: u64 = 5 * S;

fn config(address: u8) -> DriverConfig {
    DriverConfig::new(address, 1_750_000_000_000_000_000)
}

fn outputs(d: &mut EvoLogicsDriver) -> Vec<Vec<u8>> {
    std::iter::from_fn(|| d.poll_output()).collect()
}

fn events(d: &mut EvoLogicsDriver) -> Vec<ModemEvent> {
    std::iter::from_fn(|| d.poll_event()).collect()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn assert_out(d: &mut EvoLogicsDriver, expected: &[&[u8]]) {
    let got = outputs(d);
    let want: Vec<Vec<u8>> = expected.iter().map(|e| e.to_vec()).collect();
    assert_eq!(
        got.iter().map(|b| text(b)).collect::<Vec<_>>(),
        want.iter().map(|b| text(b)).collect::<Vec<_>>()
    );
    assert_eq!(got, want);
}

/// A notification as the modem prints it in `mode`.
fn note(mode: EvoMode, body: &[u8]) -> Vec<u8> {
    reply(mode, "AT", body)
}

/// A command's reply as the modem prints it in `mode` (`head`: the command's name).
fn reply(mode: EvoMode, head: &str, body: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    if mode == EvoMode::Data {
        out.extend_from_slice(format!("+++{head}:{}:", body.len()).as_bytes());
    }
    out.extend_from_slice(body);
    out.extend_from_slice(b"\r\n");
    out
}

/// Answer the configuration dialogue (every command `OK`, the clock `counter`), all at `now`.
fn configure_at(d: &mut EvoLogicsDriver, now: u64, counter: u32) {
    d.connected(now);
    let mode = d.mode();
    for _ in 0..16 {
        let Some(cmd) = d.poll_output() else { break };
        let cmd = text(&cmd);
        let cmd = cmd.trim_start_matches("+++").trim_end();
        let answer = if cmd == "AT?CLOCK" {
            reply(mode, "AT?CLOCK", counter.to_string().as_bytes())
        } else {
            reply(mode, &cmd[..5], b"OK")
        };
        d.receive_bytes(now, &answer);
    }
    assert_eq!(events(d), vec![ModemEvent::Ready]);
    assert_eq!(d.poll_output(), None);
}

/// A ready driver for node `address`, configured at [`T_CONF`] with the clock reading `counter`.
/// (The periodic clock reading is off: see `the_clock_is_read_again_while_idle`.)
fn ready(address: u8, mode: EvoMode, counter: u32) -> EvoLogicsDriver {
    let mut d = EvoLogicsDriver::new(config(address), mode).with_clock_resync(None);
    configure_at(&mut d, T_CONF, counter);
    d
}

fn now_tx(dest: u8, payload: &[u8], ack: bool) -> Transmission {
    Transmission {
        dest,
        payload: payload.to_vec(),
        timing: TxTiming::Now,
        ack,
    }
}

fn at_tx(dest: u8, payload: &[u8], t: u64) -> Transmission {
    Transmission {
        dest,
        payload: payload.to_vec(),
        timing: TxTiming::At(t),
        ack: false,
    }
}

fn failed(dest: u8, reason: &str) -> ModemEvent {
    ModemEvent::Failed {
        dest,
        reason: reason.to_string(),
    }
}

// ----- configuration -----

#[test]
fn command_mode_configuration_dialogue() {
    let mut d = EvoLogicsDriver::new(config(0), EvoMode::Command);
    assert_eq!(d.kind(), ModemKind::EvoLogics);
    assert_eq!(d.max_payload(), 64);
    assert_eq!(
        d.transmit(0, now_tx(1, b"x", false)),
        Err(Refused::NotReady)
    );
    d.connected(T_CONF);
    assert_out(&mut d, &[b"AT@ZX1\n"]);
    d.receive_bytes(T_CONF, b"OK\r\n");
    assert_out(&mut d, &[b"AT!AL1\n"]);
    // A deferred confirmation is a confirmation.
    d.receive_bytes(T_CONF, b"[*]OK\r\n");
    assert_out(&mut d, &[b"AT!CA1500\n"]);
    assert_eq!(
        d.transmit(T_CONF, now_tx(1, b"x", false)),
        Err(Refused::NotReady)
    );
    d.receive_bytes(T_CONF, b"OK\r\n");
    // The clock, read four times in a row (the quickest answer is kept: see below).
    for reading in 0..acoustic_modem_gateway::evologics::DEFAULT_CLOCK_READINGS {
        assert_out(&mut d, &[b"AT?CLOCK\n"]);
        assert_eq!(events(&mut d), vec![], "reading {reading}");
        d.receive_bytes(T_CONF, b"419888076\r\n");
    }
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
    assert_out(&mut d, &[]);
    assert_eq!(d.stats(), DriverStats::default());
}

/// Of a round of clock readings, the one with the shortest round trip fixes the offset: the others
/// were delayed by the host (the first answered 10 ms after it was written, the third 40 ms, against
/// 2 ms for the second), and their midpoints are off by half the delay's asymmetry (4 and 15 ms).
#[test]
fn the_clock_reading_with_the_shortest_round_trip_is_kept() {
    let mut d = EvoLogicsDriver::new(config(0), EvoMode::Command)
        .with_clock_readings(3)
        .with_clock_resync(None);
    d.connected(T_CONF);
    d.receive_bytes(T_CONF, b"OK\r\nOK\r\nOK\r\n");
    assert_eq!(outputs(&mut d).last().unwrap(), b"AT?CLOCK\n");
    // The modem's counter runs 5 000 000 µs ahead of mission time − T_CONF (in µs): each answer is
    // the counter when the modem read it. Written at T, read by the modem at T + up, answered at
    // T + up + down.
    let mut t = T_CONF;
    let counter_at = |ns: u64| 5_000_000 + (ns - T_CONF) / 1000;
    for (k, (up, down)) in [(MS, 9 * MS), (MS, MS), (35 * MS, 5 * MS)]
        .into_iter()
        .enumerate()
    {
        let counter = counter_at(t + up);
        t += up + down;
        d.receive_bytes(t, format!("{counter}\r\n").as_bytes());
        if k < 2 {
            assert_eq!(events(&mut d), vec![]);
            assert_out(&mut d, &[b"AT?CLOCK\n"]);
        }
    }
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
    // The second reading (written at T + 10 ms, read at T + 11, answered at T + 12): exact.
    d.transmit(T_CONF, at_tx(1, b"x", T_CONF + S)).unwrap();
    assert_out(&mut d, &[b"AT*SENDIMS,1,2,6000000,x\n"]);
}

#[test]
fn data_mode_configuration_dialogue_with_highest_address_and_cr() {
    let mut cfg = config(3);
    cfg.sound_speed_mps = 1487.6;
    let mut d = EvoLogicsDriver::new(cfg, EvoMode::Data)
        .with_highest_address(14)
        .with_line_ending(LineEnding::Cr)
        .with_clock_readings(1);
    d.connected(T_CONF);
    assert_out(&mut d, &[b"+++AT@ZX1\r"]);
    d.receive_bytes(T_CONF, b"+++AT@ZX:2:OK\r\n");
    assert_out(&mut d, &[b"+++AT!AM14\r"]);
    d.receive_bytes(T_CONF, b"+++AT!AM:2:OK\r\n");
    assert_out(&mut d, &[b"+++AT!AL4\r"]);
    d.receive_bytes(T_CONF, b"+++AT!AL:5:[*]OK\r\n");
    assert_out(&mut d, &[b"+++AT!CA1488\r"]);
    d.receive_bytes(T_CONF, b"+++AT!CA:2:OK\r\n");
    assert_out(&mut d, &[b"+++AT?CLOCK\r"]);
    d.receive_bytes(T_CONF, b"+++AT?CLOCK:9:419888076\r\n");
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
    assert_eq!(d.stats(), DriverStats::default());
}

#[test]
fn configuration_retries_then_fails_and_starts_again() {
    let mut d = EvoLogicsDriver::new(config(0), EvoMode::Command);
    d.connected(T_CONF);
    assert_out(&mut d, &[b"AT@ZX1\n"]);
    assert_eq!(d.next_deadline_ns(), Some(T_CONF + TIMEOUT));
    d.tick(T_CONF + TIMEOUT - 1);
    assert_out(&mut d, &[]);
    let mut t = T_CONF;
    for _ in 1..CONFIG_ATTEMPTS {
        t += TIMEOUT;
        d.tick(t);
        assert_out(&mut d, &[b"AT@ZX1\n"]);
        assert_eq!(events(&mut d), vec![]);
    }
    t += TIMEOUT;
    d.tick(t);
    assert_out(&mut d, &[]);
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::ModemError(
            "configuration failed: no reply to AT@ZX1 within 5000 ms".to_string()
        )]
    );
    // The dialogue starts again after a pause.
    assert_eq!(d.next_deadline_ns(), Some(t + TIMEOUT));
    d.tick(t + TIMEOUT);
    assert_out(&mut d, &[b"AT@ZX1\n"]);
}

#[test]
fn configuration_error_on_a_needed_setting_fails_it() {
    let mut d = EvoLogicsDriver::new(config(20), EvoMode::Command);
    d.connected(T_CONF);
    d.receive_bytes(T_CONF, b"OK\r\n");
    assert_out(&mut d, &[b"AT@ZX1\n", b"AT!AL21\n"]);
    d.receive_bytes(T_CONF, b"ERROR OUT OF RANGE\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::ModemError(
            "configuration failed: AT!AL21: ERROR OUT OF RANGE".to_string()
        )]
    );
    assert_eq!(d.stats().modem_errors, 1);
    assert_eq!(
        d.transmit(T_CONF, now_tx(1, b"x", false)),
        Err(Refused::NotReady)
    );
}

#[test]
fn sound_speed_error_is_reported_and_configuration_goes_on() {
    let mut cfg = config(0);
    cfg.sound_speed_mps = 1250.0;
    let mut d = EvoLogicsDriver::new(cfg, EvoMode::Command).with_clock_readings(1);
    d.connected(T_CONF);
    d.receive_bytes(T_CONF, b"OK\r\nOK\r\n");
    assert_out(&mut d, &[b"AT@ZX1\n", b"AT!AL1\n", b"AT!CA1250\n"]);
    d.receive_bytes(T_CONF, b"ERROR OUT OF RANGE\r\n");
    assert_out(&mut d, &[b"AT?CLOCK\n"]);
    d.receive_bytes(T_CONF, b"5\r\n");
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::ModemError("AT!CA1250: ERROR OUT OF RANGE".to_string()),
            ModemEvent::Ready
        ]
    );
}

#[test]
fn without_the_clock_arrivals_are_unknown_and_timed_sends_refused() {
    let mut d = EvoLogicsDriver::new(config(1), EvoMode::Command).with_clock_resync(None);
    d.connected(T_CONF);
    d.receive_bytes(T_CONF, b"OK\r\nOK\r\nOK\r\n");
    assert_out(
        &mut d,
        &[b"AT@ZX1\n", b"AT!AL2\n", b"AT!CA1500\n", b"AT?CLOCK\n"],
    );
    d.receive_bytes(T_CONF, b"ERROR UNKNOWN COMMAND\r\n");
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::ModemError("AT?CLOCK: ERROR UNKNOWN COMMAND".to_string()),
            ModemEvent::Ready
        ]
    );
    assert_eq!(
        d.transmit(T_CONF, at_tx(0, b"ping", 12 * S)),
        Err(Refused::Unsupported(
            "the modem clock offset is unknown (AT?CLOCK failed)".to_string()
        ))
    );
    d.receive_bytes(
        11 * S,
        b"RECVIMS,4,1,2,3349740860,182272,-40,120,0.1000,test\r\n",
    );
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Received(Received {
            src: 0,
            dest: 1,
            payload: b"test".to_vec(),
            arrival_ns: None,
            reported_ns: 11 * S,
        })]
    );
}

// ----- the guide's exchanges -----

#[test]
fn guide_command_mode_sendim_with_ack() {
    let mut d = ready(0, EvoMode::Command, 1_000);
    d.transmit(11 * S, now_tx(9, b"test", true)).unwrap();
    assert_out(&mut d, &[b"AT*SENDIM,4,10,ack,test\n"]);
    d.receive_bytes(11 * S, b"OK\r\n");
    assert_eq!(events(&mut d), vec![]);
    d.receive_bytes(12 * S, b"DELIVEREDIM,10\r\n");
    // Without extended notifications there is no SENDEND: the transmit time is unknown.
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Sent {
                dest: 9,
                tx_ns: None
            },
            ModemEvent::Delivered { dest: 9 }
        ]
    );
    let stats = d.stats();
    assert_eq!((stats.sent, stats.send_failures, stats.garbage), (1, 0, 0));
}

#[test]
fn guide_command_mode_sendim_noack_and_errors() {
    let mut d = ready(0, EvoMode::Command, 0);
    d.transmit(11 * S, now_tx(9, b"test", false)).unwrap();
    d.transmit(11 * S, now_tx(10, b"test", false)).unwrap();
    d.transmit(11 * S, now_tx(11, b"test", true)).unwrap();
    // One at a time.
    assert_out(&mut d, &[b"AT*SENDIM,4,10,noack,test\n"]);
    d.receive_bytes(11 * S, b"OK\r\n");
    assert_out(&mut d, &[]);
    d.receive_bytes(
        11 * S + 300 * MS,
        b"SENDSTART,10,im,182272,0\r\nSENDEND,10,im,11200000,182272\r\n",
    );
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 9,
            tx_ns: Some(T_CONF + 11_200_000_000)
        }]
    );
    assert_out(&mut d, &[b"AT*SENDIM,4,11,noack,test\n"]);
    d.receive_bytes(11 * S, b"ERROR WRONG DESTINATION ADDRESS\r\n");
    assert_eq!(
        events(&mut d),
        vec![failed(10, "ERROR WRONG DESTINATION ADDRESS")]
    );
    assert_out(&mut d, &[b"AT*SENDIM,4,12,ack,test\n"]);
    d.receive_bytes(11 * S, b"BUSY BACKOFF STATE\r\n");
    assert_eq!(events(&mut d), vec![failed(11, "BUSY BACKOFF STATE")]);
    let stats = d.stats();
    assert_eq!(
        (stats.sent, stats.send_failures, stats.modem_errors),
        (1, 2, 1)
    );
}

#[test]
fn guide_data_mode_sendims_as_soon_as_possible() {
    // The beacon (node 0, S2C 1) sends to node 1 (S2C 2); the clock read 3 000 000 000 at 10 s.
    let mut d = EvoLogicsDriver::new(config(0), EvoMode::Data).with_ims_for_noack(true);
    configure_at(&mut d, T_CONF, 3_000_000_000);
    d.transmit(21 * S, now_tx(1, b"test", false)).unwrap();
    assert_out(&mut d, &[b"+++AT*SENDIMS,4,2,,test\n"]);
    d.receive_bytes(21 * S, b"+++AT*SENDIMS:2:OK\r\n");
    d.receive_bytes(21 * S, b"+++AT:24:SENDSTART,2,ims,182272,0\r\n");
    assert_eq!(events(&mut d), vec![]);
    d.receive_bytes(22 * S, b"+++AT:31:SENDEND,2,ims,3011750843,182272\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 1,
            tx_ns: Some(T_CONF + 11_750_843_000)
        }]
    );
    assert_eq!(d.stats().garbage, 0);
}

#[test]
fn guide_data_mode_sendims_at_a_time() {
    // The guide schedules at counter 3 090 000 000: with the clock at 3 000 000 000 at 10 s, that is
    // mission time 100 s.
    let mut d = ready(0, EvoMode::Data, 3_000_000_000);
    let t = T_CONF + 90 * S;
    d.transmit(t - 2 * S, at_tx(1, b"test", t)).unwrap();
    assert_out(&mut d, &[b"+++AT*SENDIMS,4,2,3090000000,test\n"]);
    d.receive_bytes(t - 2 * S, b"+++AT*SENDIMS:2:OK\r\n");
    d.receive_bytes(t - 2 * S, b"+++AT:31:SENDSTART,2,ims,182272,72428143\r\n");
    d.receive_bytes(
        t + 200 * MS,
        b"+++AT:31:SENDEND,2,ims,3090000000,182272\r\n",
    );
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 1,
            tx_ns: Some(t)
        }]
    );
}

#[test]
fn guide_data_mode_recvims_arrival_on_the_mission_clock() {
    // The AUV (node 1, S2C 2) hears the beacon (S2C 1); the clock read 3 300 000 000 at 10 s.
    let mut d = ready(1, EvoMode::Data, 3_300_000_000);
    d.receive_bytes(
        60 * S,
        b"+++AT:9:RECVSTART\r\n+++AT:33:RECVEND,3349740860,182272,-40,120\r\n\
          +++AT:51:RECVIMS,4,1,2,3349740860,182272,-40,120,0.1000,test\r\n",
    );
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Received(Received {
            src: 0,
            dest: 1,
            payload: b"test".to_vec(),
            arrival_ns: Some(T_CONF + 49_740_860_000),
            reported_ns: 60 * S,
        })]
    );
    let stats = d.stats();
    assert_eq!((stats.received, stats.garbage), (1, 0));
}

// ----- clocks -----

#[test]
fn sendims_timestamp_is_the_counter_at_the_mission_time() {
    let mut d = ready(0, EvoMode::Command, 3_000_000_000);
    d.transmit(11 * S, at_tx(1, b"ping", 12_345_678_000))
        .unwrap();
    assert_out(&mut d, &[b"AT*SENDIMS,4,2,3002345678,ping\n"]);
    d.receive_bytes(11 * S, b"OK\r\n");
    assert_eq!(d.next_deadline_ns(), Some(12_345_678_000 + TIMEOUT));
    d.receive_bytes(12_600 * MS, b"SENDEND,2,ims,3002345678,182272\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 1,
            tx_ns: Some(12_345_678_000)
        }]
    );
    // Nanoseconds round to the nearest microsecond.
    d.transmit(13 * S, at_tx(1, b"ping", 14_000_000_500))
        .unwrap();
    assert_out(&mut d, &[b"AT*SENDIMS,4,2,3004000001,ping\n"]);
}

#[test]
fn clock_offset_is_taken_at_the_midpoint_of_the_query() {
    let mut d = EvoLogicsDriver::new(config(0), EvoMode::Command).with_clock_readings(1);
    d.connected(T_CONF);
    d.receive_bytes(T_CONF, b"OK\r\nOK\r\n");
    // AT?CLOCK written at 10.000 s ...
    d.receive_bytes(T_CONF, b"OK\r\n");
    assert_eq!(outputs(&mut d).last().unwrap(), b"AT?CLOCK\n");
    // ... answered at 10.004 s: the counter read 1 000 000 at 10.002 s.
    d.receive_bytes(T_CONF + 4 * MS, b"1000000\r\n");
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
    d.transmit(11 * S, at_tx(1, b"x", 12 * S)).unwrap();
    assert_out(&mut d, &[b"AT*SENDIMS,1,2,2998000,x\n"]);
}

#[test]
fn the_microsecond_counter_wraps() {
    // 967 296 µs before the counter wraps.
    let counter = 4_294_000_000;
    let mut d = ready(1, EvoMode::Command, counter);
    let t = T_CONF + 2 * S;
    d.transmit(T_CONF, at_tx(0, b"w", t)).unwrap();
    assert_out(&mut d, &[b"AT*SENDIMS,1,1,1032704,w\n"]);
    d.receive_bytes(T_CONF, b"OK\r\n");
    d.receive_bytes(t + 100 * MS, b"SENDEND,1,ims,1032704,182272\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 0,
            tx_ns: Some(t)
        }]
    );
    // A reception that started before the wrap, reported after it.
    d.receive_bytes(
        T_CONF + S,
        b"RECVIMS,2,1,2,4294967000,182272,-40,120,0.1,ab\r\n",
    );
    // One that started after it.
    d.receive_bytes(
        T_CONF + 3 * S,
        b"RECVIMS,2,1,2,2000000,182272,-40,120,0.1,cd\r\n",
    );
    let arrivals: Vec<_> = events(&mut d)
        .into_iter()
        .map(|e| match e {
            ModemEvent::Received(r) => r.arrival_ns,
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(
        arrivals,
        vec![Some(T_CONF + 967_000_000), Some(T_CONF + 2_967_296_000)]
    );
}

#[test]
fn the_clock_is_read_again_while_idle() {
    let mut d = EvoLogicsDriver::new(config(0), EvoMode::Command)
        .with_clock_resync(Some(30 * S))
        .with_clock_readings(1);
    configure_at(&mut d, T_CONF, 1_000_000);
    assert_eq!(d.next_deadline_ns(), Some(T_CONF + 30 * S));
    d.tick(T_CONF + 30 * S);
    assert_out(&mut d, &[b"AT?CLOCK\n"]);
    // A request waits for the answer.
    d.transmit(T_CONF + 30 * S, now_tx(1, b"x", false)).unwrap();
    assert_out(&mut d, &[]);
    // The modem's crystal ran 1 ms fast over the 30 s.
    d.receive_bytes(T_CONF + 30 * S, b"31001000\r\n");
    assert_out(&mut d, &[b"AT*SENDIM,1,2,noack,x\n"]);
    d.receive_bytes(T_CONF + 30 * S, b"OK\r\n");
    d.receive_bytes(T_CONF + 31 * S, b"SENDEND,2,im,31101000,100\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 1,
            tx_ns: Some(T_CONF + 30_100 * MS)
        }]
    );
    assert_eq!(d.next_deadline_ns(), Some(T_CONF + 60 * S));
}

#[test]
fn a_probe_reads_the_clock_now_and_no_answer_is_a_modem_error() {
    let mut d = ready(0, EvoMode::Command, 1_000_000);
    d.probe(T_CONF + 5 * S).unwrap();
    assert_out(&mut d, &[b"AT?CLOCK\n"]);
    // One reading at a time.
    d.probe(T_CONF + 5 * S).unwrap();
    assert_out(&mut d, &[]);
    d.receive_bytes(T_CONF + 5 * S, b"6000000\r\n");
    assert_eq!(events(&mut d), vec![]);
    d.probe(T_CONF + 20 * S).unwrap();
    assert_out(&mut d, &[b"AT?CLOCK\n"]);
    let deadline = d.next_deadline_ns().expect("the reading's deadline");
    d.tick(deadline);
    let got = events(&mut d);
    assert!(
        matches!(got.as_slice(), [ModemEvent::ModemError(e)] if e.contains("AT?CLOCK")),
        "{got:?}"
    );
    assert_eq!(
        EvoLogicsDriver::new(config(0), EvoMode::Command).probe(0),
        Err(Refused::NotReady)
    );
}

// ----- transmissions -----

#[test]
fn binary_payloads_with_crlf_and_commas() {
    let payload: &[u8] = b"a,\r\nb\n,\x00\xff+++AT:1:";
    let mut d = ready(0, EvoMode::Data, 0);
    d.transmit(11 * S, now_tx(1, payload, false)).unwrap();
    let mut expected = b"+++AT*SENDIM,17,2,noack,".to_vec();
    expected.extend_from_slice(payload);
    expected.push(b'\n');
    assert_eq!(outputs(&mut d), vec![expected]);

    let mut body = b"RECVIM,17,2,1,noack,182272,-40,120,0.1000,".to_vec();
    body.extend_from_slice(payload);
    let want = vec![ModemEvent::Received(Received {
        src: 1,
        dest: 0,
        payload: payload.to_vec(),
        arrival_ns: None,
        reported_ns: 12 * S,
    })];
    d.receive_bytes(12 * S, &note(EvoMode::Data, &body));
    assert_eq!(events(&mut d), want);

    let mut c = ready(0, EvoMode::Command, 0);
    c.receive_bytes(12 * S, &note(EvoMode::Command, &body));
    c.receive_bytes(12 * S, b"RECVSTART\r\n");
    assert_eq!(events(&mut c), want);
    assert_eq!((c.stats().garbage, d.stats().garbage), (0, 0));
}

#[test]
fn received_frames_filtered_by_address() {
    let mut d = ready(2, EvoMode::Command, 0);
    d.receive_bytes(
        12 * S,
        b"RECVIM,2,1,5,noack,100,-40,120,0.1,xx\r\n\
          RECVIM,2,1,255,noack,100,-40,120,0.1,bc\r\n\
          RECVIM,2,2,3,ack,100,-40,120,0.1,me\r\n",
    );
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Received(Received {
                src: 0,
                dest: BROADCAST,
                payload: b"bc".to_vec(),
                arrival_ns: None,
                reported_ns: 12 * S,
            }),
            ModemEvent::Received(Received {
                src: 1,
                dest: 2,
                payload: b"me".to_vec(),
                arrival_ns: None,
                reported_ns: 12 * S,
            }),
        ]
    );
    let stats = d.stats();
    assert_eq!((stats.received, stats.garbage), (2, 0));
}

#[test]
fn firmware_16_recvim_field_order() {
    let mut d = ready(1, EvoMode::Command, 0);
    // len,src,dst,flag,bitrate,rssi,integrity,propagation time,velocity,data
    d.receive_bytes(12 * S, b"RECVIM,3,1,2,ack,976,-45,110,6670,0.0,a,b\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Received(Received {
            src: 0,
            dest: 1,
            payload: b"a,b".to_vec(),
            arrival_ns: None,
            reported_ns: 12 * S,
        })]
    );
}

#[test]
fn transmissions_are_serialised_until_the_last_report() {
    let mut d = ready(0, EvoMode::Command, 0);
    d.transmit(11 * S, now_tx(1, b"one", true)).unwrap();
    d.transmit(11 * S, now_tx(2, b"two", false)).unwrap();
    assert_out(&mut d, &[b"AT*SENDIM,3,2,ack,one\n"]);
    d.receive_bytes(11 * S, b"OK\r\nSENDEND,2,im,11000000,500\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: 1,
            tx_ns: Some(T_CONF + 11 * S)
        }]
    );
    // Still awaiting the acknowledgement; a report for someone else changes nothing.
    d.receive_bytes(12 * S, b"DELIVEREDIM,7\r\nFAILEDIM,7\r\n");
    assert_out(&mut d, &[]);
    // A retransmission restarts the wait.
    d.receive_bytes(13 * S, b"SENDEND,2,im,13000000,500\r\n");
    assert_eq!(d.next_deadline_ns(), Some(13 * S + TIMEOUT));
    d.receive_bytes(14 * S, b"DELIVEREDIM,2\r\n");
    assert_eq!(events(&mut d), vec![ModemEvent::Delivered { dest: 1 }]);
    assert_out(&mut d, &[b"AT*SENDIM,3,3,noack,two\n"]);
    assert_eq!(d.stats().sent, 1);
}

#[test]
fn broadcasts_go_without_ack() {
    let mut d = ready(0, EvoMode::Command, 0);
    d.transmit(11 * S, now_tx(BROADCAST, b"all", true)).unwrap();
    assert_out(&mut d, &[b"AT*SENDIM,3,255,noack,all\n"]);
    d.receive_bytes(11 * S, b"OK\r\nSENDEND,255,im,1000,500\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Sent {
            dest: BROADCAST,
            tx_ns: Some(T_CONF + MS)
        }]
    );
}

#[test]
fn failedim_fails_an_acknowledged_message() {
    let mut d = ready(0, EvoMode::Data, 0);
    d.transmit(11 * S, now_tx(9, b"test", true)).unwrap();
    assert_out(&mut d, &[b"+++AT*SENDIM,4,10,ack,test\n"]);
    d.receive_bytes(
        11 * S,
        b"+++AT*SENDIM:2:OK\r\n+++AT:28:SENDEND,10,im,1000000,182272\r\n",
    );
    d.receive_bytes(16 * S, b"+++AT:11:FAILEDIM,10\r\n");
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Sent {
                dest: 9,
                tx_ns: Some(T_CONF + S)
            },
            failed(9, "FAILEDIM,10")
        ]
    );
    assert_eq!(d.stats().send_failures, 1);
}

#[test]
fn delivery_report_under_a_command_head() {
    // Guide 5.5.5: `+++AT*SENDIM:14:DELIVEREDIM,12`.
    let mut d = ready(0, EvoMode::Data, 0);
    d.transmit(11 * S, now_tx(11, b"test", true)).unwrap();
    assert_out(&mut d, &[b"+++AT*SENDIM,4,12,ack,test\n"]);
    d.receive_bytes(
        11 * S,
        b"+++AT*SENDIM:2:OK\r\n+++AT*SENDIM:14:DELIVEREDIM,12\r\n",
    );
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Sent {
                dest: 11,
                tx_ns: None
            },
            ModemEvent::Delivered { dest: 11 }
        ]
    );
}

#[test]
fn expiredims_fails() {
    let mut d = ready(0, EvoMode::Command, 0);
    d.transmit(11 * S, at_tx(1, b"late", 11 * S + 10 * MS))
        .unwrap();
    assert_out(&mut d, &[b"AT*SENDIMS,4,2,1010000,late\n"]);
    d.receive_bytes(11 * S, b"OK\r\n");
    d.receive_bytes(11 * S + 20 * MS, b"EXPIREDIMS,2\r\n");
    assert_eq!(events(&mut d), vec![failed(1, "EXPIREDIMS,2")]);
    assert_eq!(d.stats().send_failures, 1);
}

#[test]
fn no_reply_and_no_report_time_out() {
    let mut d = ready(0, EvoMode::Command, 0);
    d.transmit(11 * S, now_tx(9, b"a", false)).unwrap();
    d.transmit(11 * S, now_tx(9, b"b", true)).unwrap();
    assert_out(&mut d, &[b"AT*SENDIM,1,10,noack,a\n"]);
    assert_eq!(d.next_deadline_ns(), Some(11 * S + TIMEOUT));
    d.tick(11 * S + TIMEOUT - 1);
    assert_eq!(events(&mut d), vec![]);
    d.tick(11 * S + TIMEOUT);
    assert_eq!(
        events(&mut d),
        vec![failed(9, "no reply to AT*SENDIM,1,10,noack within 5000 ms")]
    );
    assert_out(&mut d, &[b"AT*SENDIM,1,10,ack,b\n"]);
    let t = 16 * S;
    d.receive_bytes(t, b"OK\r\n");
    d.tick(t + TIMEOUT);
    assert_eq!(events(&mut d), vec![failed(9, "no SENDEND within 5000 ms")]);
    d.transmit(t + TIMEOUT, now_tx(9, b"c", true)).unwrap();
    d.receive_bytes(t + TIMEOUT, b"OK\r\nSENDEND,10,im,0,100\r\n");
    events(&mut d);
    d.tick(t + 2 * TIMEOUT);
    assert_eq!(
        events(&mut d),
        vec![failed(9, "no DELIVEREDIM or FAILEDIM within 5000 ms")]
    );
    assert_eq!(d.stats().send_failures, 3);
    // A late reply to a forgotten command is not taken for anything.
    d.receive_bytes(t + 2 * TIMEOUT, b"OK\r\n");
    assert_eq!(d.stats().garbage, 1);
}

#[test]
fn transmission_errors_during_a_send() {
    let mut d = ready(0, EvoMode::Data, 0);
    d.transmit(11 * S, now_tx(1, b"x", false)).unwrap();
    d.receive_bytes(11 * S, b"+++AT*SENDIM:2:OK\r\n+++AT:14:ERROR OVERLOAD\r\n");
    assert_eq!(events(&mut d), vec![failed(1, "ERROR OVERLOAD")]);
    // Not tied to a request: a modem error.
    d.receive_bytes(12 * S, b"+++AT:12:ERROR EFAULT\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::ModemError("ERROR EFAULT".to_string())]
    );
    assert_eq!(d.stats().modem_errors, 2);
}

#[test]
fn timed_sends_wait_for_their_horizon_and_past_ones_fail() {
    let mut d = ready(0, EvoMode::Command, 0);
    let t = 100 * S;
    d.transmit(11 * S, at_tx(1, b"far", t)).unwrap();
    assert_out(&mut d, &[]);
    assert_eq!(d.next_deadline_ns(), Some(t - SCHEDULE_HORIZON_NS));
    d.tick(t - SCHEDULE_HORIZON_NS);
    assert_out(&mut d, &[b"AT*SENDIMS,3,2,90000000,far\n"]);
    d.receive_bytes(t - SCHEDULE_HORIZON_NS, b"OK\r\n");
    // Nothing else goes before its time: the modem holds one message.
    d.transmit(t - SCHEDULE_HORIZON_NS, at_tx(1, b"past", 80 * S))
        .unwrap();
    assert_out(&mut d, &[]);
    d.receive_bytes(t + 200 * MS, b"SENDEND,2,ims,90000000,182272\r\n");
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Sent {
                dest: 1,
                tx_ns: Some(t)
            },
            failed(1, "the transmit time has passed")
        ]
    );
    assert_out(&mut d, &[]);
}

#[test]
fn refusals() {
    let mut d = ready(0, EvoMode::Command, 0);
    assert_eq!(
        d.transmit(11 * S, now_tx(1, &[0; MAX_PAYLOAD + 1], false)),
        Err(Refused::TooLong { len: 65, max: 64 })
    );
    assert!(matches!(
        d.transmit(11 * S, now_tx(254, b"x", false)),
        Err(Refused::Unsupported(_))
    ));
    assert!(matches!(
        d.range(11 * S, BROADCAST),
        Err(Refused::Unsupported(_))
    ));
    assert!(matches!(
        d.transmit(11 * S, now_tx(1, RANGE_PING, true)),
        Err(Refused::Unsupported(_))
    ));
    d.transmit(11 * S, now_tx(1, &[7; MAX_PAYLOAD], false))
        .unwrap();
    for _ in 0..QUEUE_LIMIT {
        d.transmit(11 * S, now_tx(1, b"q", false)).unwrap();
    }
    assert_eq!(
        d.transmit(11 * S, now_tx(1, b"q", false)),
        Err(Refused::QueueFull(QUEUE_LIMIT))
    );
    assert_eq!(d.range(11 * S, 1), Err(Refused::QueueFull(QUEUE_LIMIT)));
}

#[test]
fn identity_addresses() {
    let mut d = EvoLogicsDriver::new(config(10), EvoMode::Command).with_address_offset(0);
    assert_eq!(d.modem_address(10), Some(10));
    assert_eq!(d.modem_address(BROADCAST), Some(BROADCAST));
    d.connected(T_CONF);
    d.receive_bytes(T_CONF, b"OK\r\n");
    assert_out(&mut d, &[b"AT@ZX1\n", b"AT!AL10\n"]);
    let d = EvoLogicsDriver::new(config(10), EvoMode::Command);
    assert_eq!(
        (
            d.modem_address(0),
            d.modem_address(253),
            d.modem_address(254)
        ),
        (Some(1), Some(254), None)
    );
}

#[test]
fn a_node_without_an_s2c_address_never_gets_ready() {
    let mut d = EvoLogicsDriver::new(config(254), EvoMode::Command);
    d.connected(T_CONF);
    assert_out(&mut d, &[]);
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::ModemError(
            "configuration failed: node address 254 has no S2C address with offset 1".to_string()
        )]
    );
    assert_eq!(d.next_deadline_ns(), None);
}

#[test]
fn a_cancelled_message_fails() {
    let mut d = ready(0, EvoMode::Command, 0);
    d.transmit(11 * S, at_tx(1, b"x", 12 * S)).unwrap();
    d.receive_bytes(11 * S, b"OK\r\nCANCELLEDIMS,2\r\n");
    assert_eq!(events(&mut d), vec![failed(1, "CANCELLEDIMS,2")]);
}

// ----- two-way ranging -----

#[test]
fn two_way_range() {
    let mut d = ready(0, EvoMode::Command, 0);
    d.range(11 * S, 9).unwrap();
    assert_out(&mut d, &[b"AT*SENDIM,4,10,ack,\0RNG\n"]);
    d.receive_bytes(
        11 * S,
        b"OK\r\nSENDSTART,10,im,50000,0\r\nSENDEND,10,im,1000000,50000\r\n",
    );
    assert_eq!(events(&mut d), vec![]);
    d.receive_bytes(12 * S, b"DELIVEREDIM,10\r\n");
    assert_out(&mut d, &[b"AT?T\n"]);
    d.receive_bytes(12 * S, b"1334\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Range {
            dest: 9,
            one_way_s: 0.001334
        }]
    );
    let stats = d.stats();
    assert_eq!((stats.sent, stats.send_failures, stats.garbage), (0, 0, 0));
}

#[test]
fn two_way_range_in_data_mode_and_failures() {
    let mut d = ready(0, EvoMode::Data, 0);
    d.range(11 * S, 2).unwrap();
    d.range(11 * S, 3).unwrap();
    d.range(11 * S, 4).unwrap();
    assert_out(&mut d, &[b"+++AT*SENDIM,4,3,ack,\0RNG\n"]);
    d.receive_bytes(11 * S, b"+++AT*SENDIM:2:OK\r\n+++AT:10:FAILEDIM,3\r\n");
    assert_eq!(events(&mut d), vec![failed(2, "FAILEDIM,3")]);
    assert_out(&mut d, &[b"+++AT*SENDIM,4,4,ack,\0RNG\n"]);
    d.receive_bytes(11 * S, b"+++AT*SENDIM:2:OK\r\n+++AT:13:DELIVEREDIM,4\r\n");
    assert_out(&mut d, &[b"+++AT?T\n"]);
    d.receive_bytes(11 * S, b"+++AT?T:1:0\r\n");
    assert_eq!(events(&mut d), vec![failed(3, "AT?T: no propagation time")]);
    assert_out(&mut d, &[b"+++AT*SENDIM,4,5,ack,\0RNG\n"]);
    d.receive_bytes(11 * S, b"+++AT*SENDIM:2:OK\r\n+++AT:13:DELIVEREDIM,5\r\n");
    assert_out(&mut d, &[b"+++AT?T\n"]);
    d.receive_bytes(11 * S, b"+++AT?T:5:12000\r\n");
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Range {
            dest: 4,
            one_way_s: 0.012
        }]
    );
    assert_eq!(d.stats().send_failures, 2);
}

#[test]
fn a_ranging_ping_heard_is_not_a_frame() {
    let mut d = ready(1, EvoMode::Command, 0);
    d.receive_bytes(12 * S, b"RECVIM,4,1,2,ack,50000,-40,120,0.0,\0RNG\r\n");
    assert_eq!(events(&mut d), vec![]);
    let stats = d.stats();
    assert_eq!((stats.received, stats.garbage), (0, 0));
}

// ----- link and modem state -----

#[test]
fn disconnect_fails_everything_waiting_and_reconnect_configures_again() {
    let mut d = ready(0, EvoMode::Command, 0);
    d.transmit(11 * S, now_tx(1, b"a", false)).unwrap();
    d.range(11 * S, 2).unwrap();
    d.transmit(11 * S, now_tx(3, b"c", true)).unwrap();
    assert_out(&mut d, &[b"AT*SENDIM,1,2,noack,a\n"]);
    d.receive_bytes(11 * S, b"OK\r\nRECVIM,4,2,1,noack,100,-40,120,0.1,te");
    d.disconnected(12 * S);
    let lost = "the link to the modem was lost";
    assert_eq!(
        events(&mut d),
        vec![failed(1, lost), failed(2, lost), failed(3, lost)]
    );
    let stats = d.stats();
    assert_eq!((stats.dropped_on_disconnect, stats.send_failures), (3, 0));
    assert_eq!(
        d.transmit(12 * S, now_tx(1, b"a", false)),
        Err(Refused::NotReady)
    );
    assert_eq!(d.next_deadline_ns(), None);
    // The half-read message is forgotten.
    d.connected(13 * S);
    assert_out(&mut d, &[b"AT@ZX1\n"]);
    d.receive_bytes(13 * S, b"st\r\nOK\r\nOK\r\nOK\r\n5\r\n5\r\n5\r\n5\r\n");
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
    assert_eq!(d.stats().received, 0);
}

#[test]
fn phyon_means_a_restart_and_reconfigures() {
    let mut d = ready(0, EvoMode::Data, 0);
    d.transmit(11 * S, now_tx(1, b"a", true)).unwrap();
    d.transmit(11 * S, now_tx(2, b"b", false)).unwrap();
    outputs(&mut d);
    d.receive_bytes(
        11 * S,
        b"+++AT*SENDIM:2:OK\r\n+++AT:6:PHYOFF\r\n+++AT:5:PHYON\r\n",
    );
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Rebooted,
            failed(1, "the modem restarted (PHYON)")
        ]
    );
    assert_out(&mut d, &[b"+++AT@ZX1\n"]);
    assert_eq!(
        d.transmit(11 * S, now_tx(1, b"x", false)),
        Err(Refused::NotReady)
    );
    d.receive_bytes(
        11 * S,
        b"+++AT@ZX:2:OK\r\n+++AT!AL:2:OK\r\n+++AT!CA:2:OK\r\n+++AT?CLOCK:1:7\r\n+++AT?CLOCK:1:7\r\n+++AT?CLOCK:1:7\r\n+++AT?CLOCK:1:7\r\n",
    );
    assert_eq!(events(&mut d), vec![ModemEvent::Ready]);
    // The queued request survives.
    assert_eq!(
        outputs(&mut d).last().unwrap(),
        b"+++AT*SENDIM,1,3,noack,b\n"
    );
    let stats = d.stats();
    assert_eq!((stats.reboots, stats.send_failures), (1, 1));
}

#[test]
fn known_notifications_are_not_garbage_and_recvfailed_counts() {
    let mut d = ready(0, EvoMode::Command, 0);
    d.receive_bytes(
        12 * S,
        b"RECVSTART\r\nRECVEND,3349740860,182272,-40,120\r\nRECVFAILED,-0.0,-50,20\r\n\
          BITRATE,local,976\r\nSRCLEVEL,3\r\nPHYOFF\r\n\
          USBLLONG,1.0,2.0,2,1.0,2.0,3.0,1.0,2.0,3.0,0.1,0.2,0.3,1234,-40,120,0.5\r\n\
          USBLANGLES,1.0,2.0,2,0.1,0.2,0.3,0.4,0.1,0.2,0.3,-40,120,0.5\r\n\
          RECV,3,2,1,976,-40,120,1234,0.1,a\nb\r\nCANCELEDIM,4\r\n",
    );
    assert_eq!(events(&mut d), vec![]);
    let stats = d.stats();
    assert_eq!((stats.bad_frames, stats.garbage, stats.received), (1, 0, 0));
}

#[test]
fn garbage_is_counted_and_skipped_in_command_mode() {
    let mut d = ready(0, EvoMode::Command, 0);
    d.transmit(11 * S, now_tx(9, b"test", true)).unwrap();
    outputs(&mut d);
    d.receive_bytes(
        11 * S,
        b"\x00\xff\x13zz\r\nnot a reply\r\nRECVIM,65,1,2,ack,1,1,1,1,short\r\nOK\r\n",
    );
    d.receive_bytes(11 * S, b"DELIVEREDIM,zz\r\n\r\n\nDELIVEREDIM,10\r\n");
    assert_eq!(
        events(&mut d),
        vec![
            ModemEvent::Sent {
                dest: 9,
                tx_ns: None
            },
            ModemEvent::Delivered { dest: 9 }
        ]
    );
    assert_eq!(d.stats().garbage, 4);
    // An endless line is dropped, and the next one read.
    let mut long = vec![b'x'; 10_000];
    long.extend_from_slice(b"\r\nRECVIM,1,2,1,noack,1,1,1,1,z\r\n");
    d.receive_bytes(12 * S, &long);
    assert_eq!(events(&mut d).len(), 1);
}

#[test]
fn garbage_is_counted_and_skipped_in_data_mode() {
    let mut d = ready(0, EvoMode::Data, 0);
    d.receive_bytes(
        12 * S,
        b"burst data\r\n++ + +++ATX+++AT:99999:x\r\n+++AT:6:RECVIM\r\n",
    );
    d.receive_bytes(
        12 * S,
        b"+++AT:39:RECVIM,4,2,1,noack,100,-40,120,0.1,a\r\nb\r\n",
    );
    assert_eq!(
        events(&mut d),
        vec![ModemEvent::Received(Received {
            src: 1,
            dest: 0,
            payload: b"a\r\nb".to_vec(),
            arrival_ns: None,
            reported_ns: 12 * S,
        })]
    );
    // One run of burst bytes, and the malformed RECVIM.
    assert_eq!(d.stats().garbage, 2);
}

// ----- chunking -----

/// After configuration: a stream touching every record shape (binary data with CR LF inside).
fn stream(mode: EvoMode) -> Vec<u8> {
    let mut s = Vec::new();
    s.extend(reply(mode, "AT*SENDIM", b"OK"));
    s.extend(note(mode, b"SENDSTART,2,im,182272,0"));
    s.extend(note(
        mode,
        b"RECVIMS,6,2,1,3100000000,182272,-40,120,0.1000,\r\n,\n\r,",
    ));
    s.extend(note(mode, b"SENDEND,2,im,3000500000,182272"));
    s.extend(note(mode, b"RECVIM,3,3,255,noack,1000,-40,120,0.1,\n\r\n"));
    s.extend(note(mode, b"DELIVEREDIM,2"));
    s.extend(reply(mode, "AT*SENDIM", b"OK"));
    s.extend(note(mode, b"RECVFAILED,0.0,-50,20"));
    s
}

fn run_chunks(mode: EvoMode, chunks: &[&[u8]]) -> (Vec<ModemEvent>, Vec<Vec<u8>>, DriverStats) {
    let mut d = ready(0, mode, 3_000_000_000);
    d.transmit(11 * S, now_tx(1, b"one", true)).unwrap();
    d.transmit(11 * S, now_tx(2, b"two", false)).unwrap();
    outputs(&mut d);
    for c in chunks {
        d.receive_bytes(12 * S, c);
    }
    (events(&mut d), outputs(&mut d), d.stats())
}

#[test]
fn chunk_splits_at_every_byte_position() {
    for mode in [EvoMode::Command, EvoMode::Data] {
        let s = stream(mode);
        let whole = run_chunks(mode, &[&s]);
        assert_eq!(
            whole.0,
            vec![
                ModemEvent::Received(Received {
                    src: 1,
                    dest: 0,
                    payload: b"\r\n,\n\r,".to_vec(),
                    arrival_ns: Some(T_CONF + 100 * S),
                    reported_ns: 12 * S,
                }),
                ModemEvent::Sent {
                    dest: 1,
                    tx_ns: Some(T_CONF + 500 * MS)
                },
                ModemEvent::Received(Received {
                    src: 2,
                    dest: BROADCAST,
                    payload: b"\n\r\n".to_vec(),
                    arrival_ns: None,
                    reported_ns: 12 * S,
                }),
                ModemEvent::Delivered { dest: 1 },
            ],
            "{mode:?}"
        );
        let prefix = if mode == EvoMode::Data { "+++" } else { "" };
        assert_eq!(
            whole.1,
            vec![format!("{prefix}AT*SENDIM,3,3,noack,two\n").into_bytes()]
        );
        assert_eq!((whole.2.garbage, whole.2.bad_frames), (0, 1));
        for i in 0..=s.len() {
            assert_eq!(
                run_chunks(mode, &[&s[..i], &s[i..]]),
                whole,
                "{mode:?} split at {i}"
            );
        }
        let bytes: Vec<&[u8]> = s.chunks(1).collect();
        assert_eq!(run_chunks(mode, &bytes), whole, "{mode:?} byte by byte");
    }
}

fn mode_strategy() -> impl Strategy<Value = EvoMode> {
    prop_oneof![Just(EvoMode::Command), Just(EvoMode::Data)]
}

proptest! {
    #[test]
    fn random_chunking_gives_the_same_events(
        mode in mode_strategy(),
        cuts in proptest::collection::vec(0usize..400, 0..12),
    ) {
        let s = stream(mode);
        let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c % (s.len() + 1)).collect();
        cuts.sort_unstable();
        let mut chunks = Vec::new();
        let mut at = 0;
        for c in cuts {
            chunks.push(&s[at..c]);
            at = c;
        }
        chunks.push(&s[at..]);
        prop_assert_eq!(run_chunks(mode, &chunks), run_chunks(mode, &[&s]));
    }

    #[test]
    fn random_bytes_never_panic_and_the_driver_recovers(
        mode in mode_strategy(),
        noise in proptest::collection::vec(
            proptest::collection::vec(any::<u8>(), 0..300), 0..8),
        salt in proptest::collection::vec(
            prop_oneof![Just(&b"+++AT:"[..]), Just(&b"RECVIM,"[..]), Just(&b"\r\n"[..]),
                        Just(&b"RECVIMS,4,1,"[..]), Just(&b":9:"[..]), Just(&b"OK"[..])], 0..6),
    ) {
        let mut d = ready(0, mode, 0);
        d.transmit(11 * S, now_tx(1, b"x", true)).unwrap();
        outputs(&mut d);
        let mut t = 11 * S;
        for (i, chunk) in noise.iter().enumerate() {
            d.receive_bytes(t, chunk);
            if let Some(s) = salt.get(i) {
                d.receive_bytes(t, s);
            }
            t += 100 * MS;
            d.tick(t);
        }
        let _ = d.next_deadline_ns();
        // Newlines end any record the noise began; then the driver works as before.
        d.receive_bytes(t, &[b'\n'; 5000]);
        d.tick(t + 2 * TIMEOUT);
        events(&mut d);
        outputs(&mut d);
        let t = t + 2 * TIMEOUT;
        d.transmit(t, now_tx(9, b"test", true)).unwrap();
        let prefix = if mode == EvoMode::Data { "+++" } else { "" };
        prop_assert_eq!(outputs(&mut d), vec![format!("{prefix}AT*SENDIM,4,10,ack,test\n").into_bytes()]);
        d.receive_bytes(t, &reply(mode, "AT*SENDIM", b"OK"));
        d.receive_bytes(t, &note(mode, b"DELIVEREDIM,10"));
        prop_assert_eq!(
            events(&mut d),
            vec![ModemEvent::Sent { dest: 9, tx_ns: None }, ModemEvent::Delivered { dest: 9 }]
        );
    }
}
