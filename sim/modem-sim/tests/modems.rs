//! The simulated modems against navstack's real gateway drivers, through a tiny test medium: fixed
//! positions on a line, arrival = start + d / 1500 m/s, end = arrival + duration, every other modem
//! hears every signal (or a garbled copy, when a test asks for one).

use acoustic_modem_gateway::driver::{
    DriverConfig, ModemDriver, ModemEvent, Received, Transmission, TxTiming,
    BROADCAST as NODE_BROADCAST,
};
use acoustic_modem_gateway::evologics::{
    EvoLogicsDriver, EvoMode as DriverEvoMode, LineEnding as DriverLineEnding,
};
use acoustic_modem_gateway::micromodem::{nmea, MicroModemDriver};
use modem_sim::evologics::{EvoConfig, EvoMode, LineEnding, SimEvoModem, RATE_IMS};
use modem_sim::micromodem::{
    Generation, MicroModemConfig, PacketDurations, RateTiming, SimMicroModem,
};
use modem_sim::{Emission, EmissionKind, Loss, Outcome, SimModem, BROADCAST};
use proptest::prelude::*;

const C: f64 = 1500.0;
const S: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;
/// 2023-11-14T22:13:20Z.
const EPOCH: i64 = 1_700_000_000 * 1_000_000_000;

// ----- the test medium -----

struct Party<D, M> {
    driver: D,
    modem: M,
    x_m: f64,
    events: Vec<(u64, ModemEvent)>,
    from_modem: Vec<u8>,
}

struct Flight {
    to: usize,
    at: u64,
    outcome: Outcome,
}

struct Sea<D, M> {
    parties: Vec<Party<D, M>>,
    now: u64,
    flights: Vec<Flight>,
    /// (sender modem address, receiving party): the next signal between them is garbled.
    garble: Vec<(u8, usize)>,
    emissions: Vec<Emission>,
}

impl<D: ModemDriver, M: SimModem> Sea<D, M> {
    fn new(parties: Vec<(D, M, f64)>) -> Self {
        Sea {
            parties: parties
                .into_iter()
                .map(|(driver, modem, x_m)| Party {
                    driver,
                    modem,
                    x_m,
                    events: Vec::new(),
                    from_modem: Vec::new(),
                })
                .collect(),
            now: 0,
            flights: Vec::new(),
            garble: Vec::new(),
            emissions: Vec::new(),
        }
    }

    fn travel_ns(&self, a: usize, b: usize) -> u64 {
        ((self.parties[a].x_m - self.parties[b].x_m).abs() / C * 1e9).round() as u64
    }

    fn start(&mut self) {
        let now = self.now;
        for p in &mut self.parties {
            p.modem.host_connected(now);
            p.driver.connected(now);
        }
        self.settle();
    }

    fn launch(&mut self, from: usize, e: Emission) {
        assert!(e.start_ns >= self.now, "an emission starts in the past");
        self.emissions.push(e.clone());
        for to in 0..self.parties.len() {
            if to == from {
                continue;
            }
            let arrival_ns = e.start_ns + self.travel_ns(from, to);
            let end_ns = arrival_ns + e.duration_ns;
            let garbled = self
                .garble
                .iter()
                .position(|&(f, t)| f == e.from && t == to);
            let outcome = match garbled {
                Some(i) => {
                    self.garble.remove(i);
                    Outcome::Garbled {
                        emission: e.clone(),
                        arrival_ns,
                        end_ns,
                        why: Loss::Collision,
                    }
                }
                None => Outcome::Heard {
                    emission: e.clone(),
                    arrival_ns,
                    end_ns,
                },
            };
            self.flights.push(Flight {
                to,
                at: end_ns,
                outcome,
            });
        }
    }

    fn settle(&mut self) {
        loop {
            let mut moved = false;
            let now = self.now;
            for i in 0..self.parties.len() {
                let mut emitted = Vec::new();
                let p = &mut self.parties[i];
                while let Some(bytes) = p.driver.poll_output() {
                    p.modem.host_bytes(now, &bytes);
                    moved = true;
                }
                while let Some(bytes) = p.modem.poll_host() {
                    p.from_modem.extend_from_slice(&bytes);
                    p.driver.receive_bytes(now, &bytes);
                    moved = true;
                }
                while let Some(e) = p.modem.poll_emission() {
                    emitted.push(e);
                    moved = true;
                }
                while let Some(ev) = p.driver.poll_event() {
                    p.events.push((now, ev));
                    moved = true;
                }
                for e in emitted {
                    self.launch(i, e);
                }
            }
            let mut k = 0;
            while k < self.flights.len() {
                if self.flights[k].at <= now {
                    let f = self.flights.remove(k);
                    self.parties[f.to].modem.outcome(now, f.outcome);
                    moved = true;
                } else {
                    k += 1;
                }
            }
            if !moved {
                return;
            }
        }
    }

    fn next_deadline(&self) -> Option<u64> {
        let parties = self.parties.iter().flat_map(|p| {
            [p.driver.next_deadline_ns(), p.modem.next_deadline_ns()]
                .into_iter()
                .flatten()
        });
        parties.chain(self.flights.iter().map(|f| f.at)).min()
    }

    fn tick_all(&mut self) {
        let now = self.now;
        for p in &mut self.parties {
            p.modem.tick(now);
            p.driver.tick(now);
        }
        self.settle();
    }

    /// Let time pass up to `t`, stopping at every deadline of every party.
    fn run_until(&mut self, t: u64) {
        self.settle();
        let mut stuck = 0;
        loop {
            match self.next_deadline() {
                Some(d) if d <= t => {
                    if d <= self.now {
                        stuck += 1;
                        assert!(stuck < 10_000, "a party keeps a deadline in the past");
                        if stuck % 100 == 0 {
                            self.now += 1;
                        }
                    } else {
                        self.now = d;
                        stuck = 0;
                    }
                    self.tick_all();
                }
                _ => {
                    self.now = self.now.max(t);
                    self.tick_all();
                    return;
                }
            }
        }
    }

    fn run_for(&mut self, dt: u64) {
        let t = self.now + dt;
        self.run_until(t);
    }

    fn events(&self, party: usize) -> impl Iterator<Item = &ModemEvent> {
        self.parties[party].events.iter().map(|(_, e)| e)
    }

    fn received(&self, party: usize) -> Vec<Received> {
        self.events(party)
            .filter_map(|e| match e {
                ModemEvent::Received(r) => Some(r.clone()),
                _ => None,
            })
            .collect()
    }

    fn count(&self, party: usize, pred: impl Fn(&ModemEvent) -> bool) -> usize {
        self.events(party).filter(|e| pred(e)).count()
    }

    fn all_ready(&self) -> bool {
        (0..self.parties.len()).all(|i| self.count(i, |e| matches!(e, ModemEvent::Ready)) > 0)
    }

    fn transmit(&mut self, party: usize, tx: Transmission) {
        let now = self.now;
        self.parties[party]
            .driver
            .transmit(now, tx)
            .expect("the driver takes the request");
        self.settle();
    }

    fn range(&mut self, party: usize, dest: u8) {
        let now = self.now;
        self.parties[party]
            .driver
            .range(now, dest)
            .expect("the driver takes the request");
        self.settle();
    }

    fn host_text(&self, party: usize) -> String {
        String::from_utf8_lossy(&self.parties[party].from_modem).into_owned()
    }

    /// The next whole UTC second at least `lead` after now, as mission time.
    fn whole_second_after(&self, lead: u64) -> u64 {
        (self.now + lead).div_ceil(S) * S
    }
}

/// Drain a modem's host output as text.
fn drain_host(m: &mut impl SimModem) -> String {
    let mut out = Vec::new();
    while let Some(b) = m.poll_host() {
        out.extend_from_slice(&b);
    }
    String::from_utf8_lossy(&out).into_owned()
}

fn drain_emissions(m: &mut impl SimModem) -> Vec<Emission> {
    std::iter::from_fn(|| m.poll_emission()).collect()
}

/// Tick a lone modem through its deadlines up to `t`.
fn run_modem(m: &mut impl SimModem, t: u64) {
    while let Some(d) = m.next_deadline_ns().filter(|&d| d <= t) {
        m.tick(d);
    }
    m.tick(t);
}

// ----- Micro-Modem -----

/// Short packets, so that tests run through many cycles quickly.
fn quick_durations() -> PacketDurations {
    let rate = |fixed_ms: u64, bits_per_s| RateTiming {
        fixed_ns: fixed_ms * MS,
        bits_per_s,
    };
    PacketDurations {
        cycle_init_ns: 100 * MS,
        cycle_gap_ns: 50 * MS,
        mini_ns: 40 * MS,
        rates: [
            rate(50, 2560),
            rate(50, 5120),
            rate(50, 10240),
            rate(50, 20480),
            rate(50, 20480),
            rate(50, 40960),
            rate(50, 20480),
        ],
    }
}

type MmSea = Sea<MicroModemDriver, SimMicroModem>;

/// Beacon (node 0) at 0 m, AUV 1 (node 1) at 1200 m, AUV 2 (node 2) at 450 m.
const XS: [f64; 3] = [0.0, 1200.0, 450.0];

fn mm_sea(generation: Generation, durations: PacketDurations) -> MmSea {
    let parties = XS
        .iter()
        .enumerate()
        .map(|(node, &x)| {
            let mut dc = DriverConfig::new(node as u8, EPOCH);
            dc.micromodem2 = generation == Generation::Mm2;
            let mut mc = MicroModemConfig::new(node as u8 + 1, EPOCH, generation);
            mc.durations = durations.clone();
            (MicroModemDriver::new(dc), SimMicroModem::new(mc), x)
        })
        .collect();
    let mut sea = Sea::new(parties);
    sea.start();
    sea
}

fn mm_ready(generation: Generation, durations: PacketDurations) -> MmSea {
    let mut sea = mm_sea(generation, durations);
    sea.run_for(15 * S);
    assert!(sea.all_ready(), "not all drivers are ready");
    sea
}

#[test]
fn micromodem_configures_to_ready_with_its_clock_set() {
    for generation in [Generation::Mm1, Generation::Mm2] {
        let sea = mm_ready(generation, quick_durations());
        for i in 0..3 {
            let p = &sea.parties[i];
            let stats = p.driver.stats();
            assert_eq!(stats.garbage, 0, "{generation:?} party {i}");
            assert_eq!(stats.bad_checksums, 0);
            assert_eq!(stats.modem_errors, 0, "{}", sea.host_text(i));
            assert_eq!(p.modem.address(), i as u8 + 1);
            assert!(p.modem.clock_set());
            assert_eq!(p.modem.clock_offset_ns(), 0, "{generation:?}");
            assert!(p.modem.sync_transmit());
            assert_eq!(p.modem.setting("XST"), Some("1"));
            // The modem boots after the driver connected: the driver reconfigures on its INIT.
            assert_eq!(sea.count(i, |e| matches!(e, ModemEvent::Rebooted)), 1);
        }
        let text = sea.host_text(0);
        assert!(text.contains("$CACFG,SRC,1*33\r\n"), "{text}");
        assert!(text.contains(",INIT,"));
        let tms = if generation == Generation::Mm2 {
            "$CATMS,0,"
        } else {
            "$CACLK,"
        };
        assert!(text.contains(tms), "{text}");
    }
}

#[test]
fn micromodem_ping_on_the_pps_edge_reaches_every_auv_at_start_plus_travel_time() {
    for generation in [Generation::Mm1, Generation::Mm2] {
        let mut sea = mm_ready(generation, PacketDurations::realistic());
        let t = sea.whole_second_after(2 * S);
        let ping: Vec<u8> = (0..32).collect();
        sea.transmit(
            0,
            Transmission {
                dest: NODE_BROADCAST,
                payload: ping.clone(),
                timing: TxTiming::At(t),
                ack: false,
            },
        );
        sea.run_for(20 * S);
        let e = sea
            .emissions
            .last()
            .expect("the beacon transmitted")
            .clone();
        assert_eq!((e.from, e.dest, e.rate), (1, BROADCAST, 0));
        assert_eq!(e.start_ns, t, "the packet starts on the PPS edge");
        assert_eq!(e.duration_ns, PacketDurations::realistic().cycle_ns(0, 1));
        assert_eq!(e.kind, EmissionKind::Data { ack: false });
        for auv in 1..3 {
            let got = sea.received(auv);
            assert_eq!(got.len(), 1, "{generation:?} {}", sea.host_text(auv));
            let r = &got[0];
            assert_eq!((r.src, r.dest), (0, NODE_BROADCAST));
            assert_eq!(r.payload, ping);
            assert_eq!(
                r.arrival_ns,
                Some(t + sea.travel_ns(0, auv)),
                "{generation:?}"
            );
        }
        let sent: Vec<_> = sea
            .events(0)
            .filter(|e| matches!(e, ModemEvent::Sent { .. }))
            .collect();
        assert_eq!(
            sent,
            [&ModemEvent::Sent {
                dest: NODE_BROADCAST,
                tx_ns: Some(t)
            }]
        );
        // Two transmit statistics at rate 0 (cycle init and data), the first with the real start.
        let text = sea.host_text(0);
        assert_eq!(text.matches("$CAXST,").count(), 2, "{text}");
        let second_of_day = (EPOCH as u64 / S + t / S) % 86_400;
        let hhmmss = format!(
            "{:02}{:02}{:02}",
            second_of_day / 3600,
            second_of_day / 60 % 60,
            second_of_day % 60
        );
        let xst = text.lines().find(|l| l.starts_with("$CAXST,")).unwrap();
        let tot = match generation {
            Generation::Mm2 => format!("$CAXST,6,20231114,{hhmmss}.000000,3,0,"),
            Generation::Mm1 => format!("$CAXST,20231114,{hhmmss}.0000,3,0,"),
        };
        assert!(xst.starts_with(&tot), "{xst} vs {tot}");
        for i in 0..3 {
            assert_eq!(
                sea.parties[i].driver.stats().garbage,
                0,
                "{}",
                sea.host_text(i)
            );
        }
    }
}

#[test]
fn micromodem_report_of_64_bytes_at_the_long_rate() {
    let mut sea = mm_ready(Generation::Mm2, PacketDurations::realistic());
    let report: Vec<u8> = (0..64).map(|i| (i * 7) as u8).collect();
    sea.transmit(
        1,
        Transmission {
            dest: 0,
            payload: report.clone(),
            timing: TxTiming::Now,
            ack: false,
        },
    );
    sea.run_for(20 * S);
    let e = sea.emissions.last().unwrap().clone();
    assert_eq!((e.from, e.dest, e.rate), (2, 1, 1));
    assert_eq!(e.frames, vec![64]);
    // Rate 1: 1 s fixed + 512 bits at 250 bit/s.
    assert_eq!(e.duration_ns, 1_000_000_000 + 2_048_000_000);
    let got = sea.received(0);
    assert_eq!(got.len(), 1);
    assert_eq!((got[0].src, got[0].dest), (1, 0));
    assert_eq!(got[0].payload, report);
    assert_eq!(got[0].arrival_ns, Some(e.start_ns + sea.travel_ns(1, 0)));
    // AUV 2 heard it too, and was told nothing but the cycle and its statistics.
    assert!(sea.received(2).is_empty());
    let text = sea.host_text(2);
    assert!(text.contains("$CACYC,0,2,1,1,0,1*"), "{text}");
    assert!(!text.contains("$CARXD"));
    assert_eq!(sea.parties[2].driver.stats().garbage, 0);
}

#[test]
fn micromodem_two_way_range() {
    let mut sea = mm_ready(Generation::Mm2, PacketDurations::realistic());
    sea.range(0, 1);
    sea.range(0, 2);
    sea.run_for(20 * S);
    let ranges: Vec<(u8, f64)> = sea
        .events(0)
        .filter_map(|e| match e {
            ModemEvent::Range { dest, one_way_s } => Some((*dest, *one_way_s)),
            _ => None,
        })
        .collect();
    assert_eq!(ranges.len(), 2, "{}", sea.host_text(0));
    for (dest, one_way_s) in ranges {
        let truth = (XS[usize::from(dest)] - XS[0]).abs() / C;
        assert!(
            (one_way_s - truth).abs() < 1e-4,
            "{dest}: {one_way_s} vs {truth}"
        );
    }
    assert!(sea.host_text(1).contains("$CAMPA,1,2*"));
}

#[test]
fn micromodem_ping_to_nobody_times_out_with_an_empty_travel_time() {
    let mut sea = mm_ready(Generation::Mm2, quick_durations());
    // Node 5 (modem 6) is not in the water.
    sea.range(0, 5);
    sea.run_for(10 * S);
    assert!(
        sea.host_text(0).contains("$CAMPR,6,1,*"),
        "{}",
        sea.host_text(0)
    );
    assert_eq!(
        sea.count(0, |e| matches!(e, ModemEvent::Failed { dest: 5, .. })),
        1
    );
}

#[test]
fn micromodem_reboot_mid_mission() {
    let mut sea = mm_ready(Generation::Mm2, quick_durations());
    let now = sea.now;
    sea.parties[2].modem.reboot(now);
    assert_eq!(sea.parties[2].modem.clock_offset_ns(), 0);
    sea.run_for(15 * S);
    let events: Vec<&ModemEvent> = sea.events(2).collect();
    let reboot = events
        .iter()
        .rposition(|e| matches!(e, ModemEvent::Rebooted))
        .unwrap();
    assert!(events[reboot..]
        .iter()
        .any(|e| matches!(e, ModemEvent::Ready)));
    assert_eq!(sea.count(2, |e| matches!(e, ModemEvent::Rebooted)), 2);
    // And it works again.
    sea.transmit(
        2,
        Transmission {
            dest: 0,
            payload: b"back".to_vec(),
            timing: TxTiming::Now,
            ack: false,
        },
    );
    sea.run_for(5 * S);
    assert_eq!(sea.received(0).last().unwrap().payload, b"back");
}

#[test]
fn micromodem_acknowledged_send_is_delivered() {
    let mut sea = mm_ready(Generation::Mm2, quick_durations());
    let payload: Vec<u8> = (0..100).collect();
    sea.transmit(
        1,
        Transmission {
            dest: 0,
            payload: payload.clone(),
            timing: TxTiming::Now,
            ack: true,
        },
    );
    sea.run_for(10 * S);
    assert_eq!(
        sea.count(1, |e| matches!(e, ModemEvent::Delivered { dest: 0 })),
        1,
        "{}",
        sea.host_text(1)
    );
    assert_eq!(sea.received(0)[0].payload, payload);
    let text = sea.host_text(1);
    assert!(text.contains("$CAACK,1,2,1,1*"));
    assert!(text.contains("$CAACK,1,2,2,1*"));
    let acks = sea
        .emissions
        .iter()
        .filter(|e| matches!(e.kind, EmissionKind::Ack { .. }))
        .count();
    assert_eq!(acks, 2);
}

#[test]
fn micromodem_garbled_packet_counts_a_bad_frame() {
    let mut sea = mm_ready(Generation::Mm2, quick_durations());
    sea.garble.push((2, 0));
    sea.transmit(
        1,
        Transmission {
            dest: 0,
            payload: b"lost".to_vec(),
            timing: TxTiming::Now,
            ack: false,
        },
    );
    sea.run_for(5 * S);
    assert!(sea.received(0).is_empty());
    assert_eq!(sea.parties[0].driver.stats().bad_frames, 1);
    let text = sea.host_text(0);
    assert!(text.contains("$CAMSG,BAD_CRC,1*"), "{text}");
    assert!(text.contains("$CACST,6,1,"));
    // AUV 2 heard it intact (addressed to the beacon: statistics only).
    assert!(sea.host_text(2).contains("$CACYC,0,2,1,0,0,1*"));
}

#[test]
fn micromodem_host_garbage_gets_errors_and_breaks_nothing() {
    let mut sea = mm_ready(Generation::Mm2, quick_durations());
    let now = sea.now;
    let before = sea.parties[0].driver.stats().modem_errors;
    sea.parties[0].modem.host_bytes(
        now,
        b"\x00\xffnoise\r\n$CCFOO,1\r\n$CCCFG,SRC,1*00\r\n$CC\r\n$CCCYC,0,1\r\n",
    );
    sea.settle();
    sea.run_for(S);
    let text = sea.host_text(0);
    assert!(text.contains(",NMEA,12,Unknown command*"));
    assert!(text.contains(",NMEA,02,Bad checksum*"));
    assert!(text.contains(",NMEA,01,Bad NMEA sentence*"));
    assert!(text.contains(",NMEA,10,Bad arguments*"));
    assert_eq!(sea.parties[0].driver.stats().modem_errors, before + 4);
    assert_eq!(sea.parties[0].driver.stats().bad_checksums, 0);
    sea.transmit(
        0,
        Transmission {
            dest: 1,
            payload: b"still fine".to_vec(),
            timing: TxTiming::Now,
            ack: false,
        },
    );
    sea.run_for(5 * S);
    assert_eq!(sea.received(1).last().unwrap().payload, b"still fine");
}

#[test]
fn micromodem_data_timeout() {
    let mut m = booted_mm(2, EPOCH, Generation::Mm2);
    drain_host(&mut m);
    m.host_bytes(0, b"$CCCYC,0,2,1,0,0,1\r\n");
    run_modem(&mut m, 3 * S);
    let text = drain_host(&mut m);
    assert!(text.starts_with("$CACYC,0,2,1,0,0,1*"), "{text}");
    assert!(text.contains("$CADRQ,221320,2,1,0,32,1*"), "{text}");
    assert!(
        text.contains("$CAERR,221322,CYC,03,DATA_TIMEOUT*"),
        "{text}"
    );
    assert!(drain_emissions(&mut m).is_empty());
}

// ----- Micro-Modem: the notes' verified vectors -----

/// 2013-10-08T18:18:07Z.
const EPOCH_2013: i64 = 1_381_256_287 * 1_000_000_000;

fn booted_mm(address: u8, epoch: i64, generation: Generation) -> SimMicroModem {
    let mut c = MicroModemConfig::new(address, epoch, generation);
    c.boot_ns = 0;
    c.reply_ns = 0;
    let mut m = SimMicroModem::new(c);
    m.host_connected(0);
    m
}

fn verified(line: &str) {
    let body = &line[1..line.find('*').unwrap()];
    let hh = &line[line.find('*').unwrap() + 1..].trim_end();
    assert_eq!(format!("{:02X}", nmea::checksum(body.as_bytes())), *hh);
}

#[test]
fn micromodem_boot_and_config_vectors() {
    let mut m = booted_mm(1, EPOCH_2013, Generation::Mm2);
    assert_eq!(
        drain_host(&mut m),
        "$CAREV,181807,INIT,2.0.27087*4A\r\n$CAREV,181807,AUV,2.0.27087*12\r\n"
    );
    verified("$CAREV,181807,INIT,2.0.27087*4A");
    m.host_bytes(0, b"$CCCFG,SRC,1\r\n");
    assert_eq!(drain_host(&mut m), "$CACFG,SRC,1*33\r\n");
    m.host_bytes(0, b"$CCCFG,SRC,1*31\r\n$CCCFQ,TAT\r\n");
    assert_eq!(
        drain_host(&mut m),
        "$CACFG,SRC,1*33\r\n$CACFG,TAT,50*04\r\n"
    );
    verified("$CACFG,TAT,50*04");
}

#[test]
fn micromodem_error_vector() {
    // 16:35:53 on the same day.
    let epoch = EPOCH_2013 - 6134 * 1_000_000_000;
    let mut m = booted_mm(1, epoch, Generation::Mm1);
    drain_host(&mut m);
    m.host_bytes(0, b"$CCXYZ,1,2\r\n");
    assert_eq!(
        drain_host(&mut m),
        "$CAERR,163553,NMEA,12,Unknown command*4B\r\n"
    );
    // No $CCTMS on a Micro-Modem 1.
    m.host_bytes(0, b"$CCTMS,2013-10-08T16:35:54Z,0\r\n");
    assert!(drain_host(&mut m).contains("Unknown command"));
}

#[test]
fn micromodem_receive_vectors() {
    let mut m = booted_mm(6, EPOCH_2013, Generation::Mm2);
    // Set the clock so that statistics say so (mode 3).
    m.host_bytes(0, b"$CCTMS,2013-10-08T18:18:08Z,0\r\n");
    run_modem(&mut m, S);
    drain_host(&mut m);
    assert_eq!(m.clock_offset_ns(), 0);
    let payload = b"Cycle Test from SecureCRT".to_vec();
    let arrival = 70 * S + 655_045_000;
    let e = Emission {
        from: 4,
        dest: 6,
        start_ns: arrival - 10 * MS,
        duration_ns: 500 * MS,
        kind: EmissionKind::Data { ack: true },
        payload: payload.clone(),
        frames: vec![payload.len()],
        rate: 1,
    };
    m.outcome(
        arrival + 500 * MS,
        Outcome::Heard {
            emission: e,
            arrival_ns: arrival,
            end_ns: arrival + 500 * MS,
        },
    );
    let text = drain_host(&mut m);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "$CACYC,0,4,6,1,1,1*58");
    verified(lines[0]);
    assert_eq!(
        lines[1],
        "$CARXD,4,6,1,1,4379636c6520546573742066726f6d20536563757265435254*3D"
    );
    assert!(
        lines[2].starts_with(
            "$CACST,6,0,20131008181917.655045,3,1539,25,0384,0150,141,01,01,01,01,1,004,006,0,3,1,0,"
        ),
        "{}",
        lines[2]
    );
    assert_eq!(lines[2].split(',').count(), 31);
    verified(lines[2]);
    // The notes' Micro-Modem 2 statistics vector: the checksum this code writes.
    verified("$CACST,6,0,20131008181917.655045,3,1539,25,0384,0150,141,01,01,01,01,1,000,001,0,5,1,0,150,49.2,26.4,-100,-23.4,-01,1.1,-6,900,0025*60");
    // It acknowledges the frame TAT after the packet's end.
    run_modem(&mut m, arrival + 500 * MS + 50 * MS);
    let acks = drain_emissions(&mut m);
    assert_eq!(acks.len(), 1);
    assert_eq!(
        (acks[0].from, acks[0].dest, acks[0].kind, acks[0].start_ns),
        (6, 4, EmissionKind::Ack { frame: 1 }, arrival + 550 * MS)
    );
}

#[test]
fn micromodem_ping_vectors() {
    let mut a = booted_mm(1, EPOCH_2013, Generation::Mm2);
    let mut b = booted_mm(2, EPOCH_2013, Generation::Mm2);
    drain_host(&mut a);
    drain_host(&mut b);
    // 15.15 m apart: 10.1 ms.
    let travel = 10_100_000;
    a.host_bytes(0, b"$CCMPC,1,2\r\n");
    run_modem(&mut a, 0);
    assert_eq!(drain_host(&mut a), "$CAMPC,1,2*5F\r\n");
    let ping = drain_emissions(&mut a).pop().unwrap();
    assert_eq!(ping.kind, EmissionKind::Ping);
    let (arr, end) = (
        ping.start_ns + travel,
        ping.start_ns + travel + ping.duration_ns,
    );
    b.outcome(
        end,
        Outcome::Heard {
            emission: ping,
            arrival_ns: arr,
            end_ns: end,
        },
    );
    let text = drain_host(&mut b);
    assert!(text.starts_with("$CAMPA,1,2*5D\r\n$CACST,6,0,"), "{text}");
    run_modem(&mut b, end + 50 * MS);
    let reply = drain_emissions(&mut b).pop().unwrap();
    assert_eq!(
        (reply.kind, reply.start_ns),
        (EmissionKind::PingReply, end + 50 * MS)
    );
    let arr = reply.start_ns + travel;
    let end = arr + reply.duration_ns;
    a.outcome(
        end,
        Outcome::Heard {
            emission: reply,
            arrival_ns: arr,
            end_ns: end,
        },
    );
    run_modem(&mut a, end);
    let text = drain_host(&mut a);
    assert!(text.starts_with("$CAMPR,2,1,0.0101*7C\r\n"), "{text}");
}

#[test]
fn micromodem_cycle_dialogue_and_transmit_statistics() {
    let mut m = booted_mm(1, EPOCH_2013, Generation::Mm1);
    drain_host(&mut m);
    m.host_bytes(0, b"$CCCYC,0,1,2,0,0,1\r\n");
    run_modem(&mut m, 100 * MS);
    let text = drain_host(&mut m);
    assert_eq!(
        text,
        "$CACYC,0,1,2,0,0,1*59\r\n$CADRQ,181807,1,2,0,32,1*41\r\n",
    );
    verified("$CADRQ,181807,1,2,0,32,1*41");
    // The driver's empty-frame answer ($CCTXD,2,1,1,*7A in the notes) is taken as "no data".
    m.host_bytes(100 * MS, b"$CCTXD,1,2,0,0102\r\n");
    run_modem(&mut m, 20 * S);
    let text = drain_host(&mut m);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "$CATXD,1,2,0,2*4B");
    verified(lines[0]);
    // Synchronous transmit is off: the packet starts at once; two statistics at rate 0, MM1 layout.
    assert_eq!(lines.len(), 3, "{text}");
    assert!(
        lines[1].starts_with("$CAXST,20131008,181807.1000,2,0,"),
        "{}",
        lines[1]
    );
    assert!(
        lines[2].starts_with("$CAXST,20131008,181808.4000,2,0,"),
        "{}",
        lines[2]
    );
    let e = drain_emissions(&mut m).pop().unwrap();
    assert_eq!(
        (e.start_ns, e.payload.as_slice()),
        (100 * MS, &[1u8, 2][..])
    );
}

// ----- EvoLogics S2C -----

type EvoSea = Sea<EvoLogicsDriver, SimEvoModem>;

fn evo_config(node: u8, mode: EvoMode, ending: LineEnding) -> EvoConfig {
    let mut c = EvoConfig::new(node + 1);
    c.mode = mode;
    c.line_ending = ending;
    // Different counters: one wraps 20 s into the mission.
    c.clock_offset_us = [123_456_789, u32::MAX - 20_000_000, 7][usize::from(node) % 3];
    c
}

fn evo_sea(mode: EvoMode, ending: LineEnding) -> EvoSea {
    let parties = XS
        .iter()
        .enumerate()
        .map(|(node, &x)| {
            let node = node as u8;
            let dmode = match mode {
                EvoMode::Command => DriverEvoMode::Command,
                EvoMode::Data => DriverEvoMode::Data,
            };
            let dending = match ending {
                LineEnding::Lf => DriverLineEnding::Lf,
                LineEnding::Cr => DriverLineEnding::Cr,
            };
            let driver = EvoLogicsDriver::new(DriverConfig::new(node, EPOCH), dmode)
                .with_line_ending(dending);
            (driver, SimEvoModem::new(evo_config(node, mode, ending)), x)
        })
        .collect();
    let mut sea = Sea::new(parties);
    sea.start();
    sea.run_for(5 * S);
    assert!(sea.all_ready(), "not all drivers are ready");
    sea
}

#[test]
fn evologics_configures_to_ready_in_both_modes() {
    for (mode, ending) in [
        (EvoMode::Data, LineEnding::Lf),
        (EvoMode::Command, LineEnding::Cr),
        (EvoMode::Command, LineEnding::Lf),
    ] {
        let sea = evo_sea(mode, ending);
        for i in 0..3 {
            let stats = sea.parties[i].driver.stats();
            assert_eq!(
                (stats.garbage, stats.modem_errors),
                (0, 0),
                "{mode:?} {}",
                sea.host_text(i)
            );
            assert_eq!(sea.parties[i].modem.address(), i as u8 + 1);
            assert!(sea.parties[i].modem.extended_notifications());
        }
        let text = sea.host_text(1);
        match mode {
            EvoMode::Data => assert!(
                text.starts_with("+++AT@ZX:2:OK\r\n+++AT!AL:5:[*]OK\r\n"),
                "{text}"
            ),
            EvoMode::Command => assert!(text.starts_with("OK\r\n[*]OK\r\nOK\r\n"), "{text}"),
        }
    }
}

#[test]
fn evologics_synchronous_ping_reaches_every_auv_at_start_plus_travel_time() {
    for (mode, ending) in [
        (EvoMode::Data, LineEnding::Lf),
        (EvoMode::Command, LineEnding::Cr),
    ] {
        let mut sea = evo_sea(mode, ending);
        // Past AUV 1's counter wrap (20 s into the mission).
        sea.run_until(25 * S);
        let t = sea.whole_second_after(2 * S);
        let ping = b"ping\r\n,with binary\n\x00".to_vec();
        sea.transmit(
            0,
            Transmission {
                dest: NODE_BROADCAST,
                payload: ping.clone(),
                timing: TxTiming::At(t),
                ack: false,
            },
        );
        sea.run_for(10 * S);
        let e = sea.emissions.last().unwrap().clone();
        assert_eq!((e.from, e.dest, e.rate), (1, BROADCAST, RATE_IMS));
        assert!(e.start_ns.abs_diff(t) <= 1_000, "{} vs {t}", e.start_ns);
        assert_eq!(e.duration_ns, (149_504 + 8_192 * ping.len() as u64) * 1000);
        for auv in 1..3 {
            let got = sea.received(auv);
            assert_eq!(got.len(), 1, "{mode:?} {}", sea.host_text(auv));
            assert_eq!((got[0].src, got[0].dest), (0, NODE_BROADCAST));
            assert_eq!(got[0].payload, ping);
            let truth = e.start_ns + sea.travel_ns(0, auv);
            let arrival = got[0].arrival_ns.unwrap();
            assert!(
                arrival.abs_diff(truth) <= 2_000,
                "{mode:?}: {arrival} vs {truth}"
            );
        }
        let tx_ns = sea.events(0).find_map(|e| match e {
            ModemEvent::Sent { tx_ns, .. } => Some(tx_ns.unwrap()),
            _ => None,
        });
        assert!(tx_ns.unwrap().abs_diff(t) <= 1_000);
    }
}

#[test]
fn evologics_report_two_way_range_and_acknowledged_send() {
    let mut sea = evo_sea(EvoMode::Data, LineEnding::Lf);
    let report: Vec<u8> = (0..64).collect();
    sea.transmit(
        1,
        Transmission {
            dest: 0,
            payload: report.clone(),
            timing: TxTiming::Now,
            ack: true,
        },
    );
    sea.run_for(5 * S);
    assert_eq!(sea.received(0)[0].payload, report);
    assert_eq!(
        sea.received(0)[0].arrival_ns,
        None,
        "RECVIM has no timestamp"
    );
    assert_eq!(
        sea.count(1, |e| matches!(e, ModemEvent::Delivered { dest: 0 })),
        1,
        "{}",
        sea.host_text(1)
    );
    assert!(sea.host_text(1).contains("+++AT:13:DELIVEREDIM,1\r\n"));
    sea.range(0, 1);
    sea.range(0, 2);
    sea.run_for(10 * S);
    let ranges: Vec<(u8, f64)> = sea
        .events(0)
        .filter_map(|e| match e {
            ModemEvent::Range { dest, one_way_s } => Some((*dest, *one_way_s)),
            _ => None,
        })
        .collect();
    assert_eq!(ranges.len(), 2, "{}", sea.host_text(0));
    for (dest, one_way_s) in ranges {
        let truth = (XS[usize::from(dest)] - XS[0]).abs() / C;
        assert!(
            (one_way_s - truth).abs() < 1e-4,
            "{dest}: {one_way_s} vs {truth}"
        );
    }
    // The ranging pings were not handed up by the pinged drivers.
    assert_eq!(sea.received(1).len(), 0);
}

#[test]
fn evologics_reboot_mid_mission() {
    let mut sea = evo_sea(EvoMode::Data, LineEnding::Lf);
    let now = sea.now;
    sea.parties[2].modem.reboot(now);
    assert_eq!(sea.parties[2].modem.counter_at(now), 0);
    sea.run_for(5 * S);
    let events: Vec<&ModemEvent> = sea.events(2).collect();
    let reboot = events
        .iter()
        .position(|e| matches!(e, ModemEvent::Rebooted))
        .expect("the driver saw the restart");
    assert!(events[reboot..]
        .iter()
        .any(|e| matches!(e, ModemEvent::Ready)));
    // Its new clock is read again: a synchronous message still lands at its time.
    let t = sea.whole_second_after(2 * S);
    sea.transmit(
        2,
        Transmission {
            dest: 0,
            payload: b"back".to_vec(),
            timing: TxTiming::At(t),
            ack: false,
        },
    );
    sea.run_for(5 * S);
    let got = sea.received(0);
    let arrival = got.last().unwrap().arrival_ns.unwrap();
    assert!(arrival.abs_diff(t + sea.travel_ns(2, 0)) <= 2_000);
}

#[test]
fn evologics_garbled_message_counts_a_bad_frame() {
    let mut sea = evo_sea(EvoMode::Command, LineEnding::Lf);
    sea.garble.push((2, 0));
    sea.transmit(
        1,
        Transmission {
            dest: 0,
            payload: b"lost".to_vec(),
            timing: TxTiming::Now,
            ack: false,
        },
    );
    sea.run_for(3 * S);
    assert!(sea.received(0).is_empty());
    assert_eq!(sea.parties[0].driver.stats().bad_frames, 1);
    assert!(sea.host_text(0).contains("RECVFAILED,0.0000,-40,40\r\n"));
    // Node 2's modem is not addressed: it says only that it heard something.
    assert!(sea.received(2).is_empty());
    assert!(sea.host_text(2).contains("RECVEND,"));
}

#[test]
fn evologics_host_garbage_gets_errors_and_breaks_nothing() {
    for mode in [EvoMode::Data, EvoMode::Command] {
        let mut sea = evo_sea(mode, LineEnding::Lf);
        let now = sea.now;
        let before = sea.parties[0].driver.stats().modem_errors;
        let garbage: &[u8] = match mode {
            EvoMode::Data => b"burst bytes+++ATFOO\n+++AT!AL0\n+++AT*SENDIM,99,2,ack,x\n",
            EvoMode::Command => b"hello\nATFOO\nAT!AL0\nAT*SENDIM,99,2,ack,x\n",
        };
        sea.parties[0].modem.host_bytes(now, garbage);
        sea.run_for(10 * MS);
        let text = sea.host_text(0);
        assert_eq!(
            text.matches("ERROR WRONG FORMAT\r\n").count(),
            if mode == EvoMode::Data { 3 } else { 4 },
            "{text}"
        );
        assert!(sea.parties[0].driver.stats().modem_errors > before);
        sea.transmit(
            0,
            Transmission {
                dest: 1,
                payload: b"still fine".to_vec(),
                timing: TxTiming::Now,
                ack: true,
            },
        );
        sea.run_for(5 * S);
        assert_eq!(sea.received(1).last().unwrap().payload, b"still fine");
        assert_eq!(
            sea.count(0, |e| matches!(e, ModemEvent::Delivered { dest: 1 })),
            1
        );
    }
}

// ----- EvoLogics: the guide's vectors -----

fn lone_evo(address: u8, mode: EvoMode, offset_us: u32) -> SimEvoModem {
    let mut c = EvoConfig::new(address);
    c.mode = mode;
    c.reply_ns = 0;
    c.tx_latency_ns = 0;
    c.clock_offset_us = offset_us;
    SimEvoModem::new(c)
}

#[test]
fn evologics_data_mode_vectors() {
    let mut m = lone_evo(1, EvoMode::Data, 3_011_750_843);
    m.host_bytes(0, b"+++AT*SENDIMS,4,2,,test\n");
    run_modem(&mut m, S);
    assert_eq!(
        drain_host(&mut m),
        "+++AT*SENDIMS:2:OK\r\n+++AT:24:SENDSTART,2,ims,182272,0\r\n\
         +++AT:31:SENDEND,2,ims,3011750843,182272\r\n"
    );
    let e = drain_emissions(&mut m).pop().unwrap();
    // Reception of that message, as the guide shows it.
    let mut c = EvoConfig::new(2);
    c.velocity_mps = 0.1;
    c.clock_offset_us = 3_349_740_860 - 100_000;
    let mut r = SimEvoModem::new(c);
    let arrival = 100 * MS;
    r.outcome(
        arrival + e.duration_ns,
        Outcome::Heard {
            emission: e.clone(),
            arrival_ns: arrival,
            end_ns: arrival + e.duration_ns,
        },
    );
    let text = drain_host(&mut r);
    assert!(
        text.ends_with("+++AT:51:RECVIMS,4,1,2,3349740860,182272,-40,120,0.1000,test\r\n"),
        "{text}"
    );
    // A second message while the first is in hand.
    m.host_bytes(S, b"+++AT?CLOCK\n");
    assert_eq!(drain_host(&mut m), "+++AT?CLOCK:10:3012750843\r\n");
}

#[test]
fn evologics_command_mode_acknowledged_im_and_propagation_time() {
    let mut a = lone_evo(1, EvoMode::Command, 0);
    let mut b = lone_evo(10, EvoMode::Command, 0);
    a.host_bytes(0, b"AT*SENDIM,4,10,ack,test\n");
    run_modem(&mut a, 0);
    assert_eq!(drain_host(&mut a), "OK\r\nSENDSTART,10,im,182272,0\r\n");
    a.host_bytes(0, b"AT*SENDIM,4,10,ack,more\n");
    assert_eq!(drain_host(&mut a), "BUSY DELIVERING\r\n");
    let im = drain_emissions(&mut a).pop().unwrap();
    let travel = 333_333_000;
    let (arr, end) = (travel, travel + im.duration_ns);
    b.outcome(
        end,
        Outcome::Heard {
            emission: im,
            arrival_ns: arr,
            end_ns: end,
        },
    );
    assert_eq!(
        drain_host(&mut b),
        format!(
            "RECVSTART\r\nRECVEND,{},182272,-40,120\r\nRECVIM,4,1,10,ack,182272,-40,120,0.0000,test\r\n",
            travel / 1000
        )
    );
    run_modem(&mut b, end + 50 * MS);
    let ack = drain_emissions(&mut b).pop().unwrap();
    assert_eq!(
        (ack.kind, ack.start_ns),
        (EmissionKind::Ack { frame: 0 }, end + 50 * MS)
    );
    let (arr, end) = (
        ack.start_ns + travel,
        ack.start_ns + travel + ack.duration_ns,
    );
    run_modem(&mut a, end);
    a.outcome(
        end,
        Outcome::Heard {
            emission: ack,
            arrival_ns: arr,
            end_ns: end,
        },
    );
    let text = drain_host(&mut a);
    assert!(text.starts_with("SENDEND,10,im,0,182272\r\n"), "{text}");
    assert!(text.ends_with("DELIVEREDIM,10\r\n"), "{text}");
    a.host_bytes(end, b"AT?T\n");
    assert_eq!(drain_host(&mut a), "333333\r\n");
    // Not acknowledged in time: FAILEDIM.
    a.host_bytes(end, b"AT*SENDIM,2,10,ack,hi\n");
    run_modem(&mut a, end + 10 * S);
    assert!(drain_host(&mut a).ends_with("FAILEDIM,10\r\n"));
}

#[test]
fn evologics_scheduled_ims_expired_and_across_the_wrap() {
    // The counter wraps 1 s into the mission.
    let mut m = lone_evo(1, EvoMode::Command, u32::MAX - 999_999);
    m.host_bytes(0, b"AT*SENDIMS,2,2,500,hi\n");
    assert_eq!(drain_host(&mut m), "OK\r\n");
    run_modem(&mut m, 2 * S);
    let e = drain_emissions(&mut m).pop().unwrap();
    assert_eq!(e.start_ns, 1_000_500_000);
    assert!(drain_host(&mut m).ends_with(&format!("SENDEND,2,ims,500,{}\r\n", 149_504 + 2 * 8_192)));
    // A time behind the counter.
    m.host_bytes(3 * S, b"AT*SENDIMS,2,2,1000,hi\n");
    assert_eq!(drain_host(&mut m), "OK\r\nEXPIREDIMS,2\r\n");
    assert!(drain_emissions(&mut m).is_empty());
}

#[test]
fn evologics_settings_and_queries() {
    let mut m = lone_evo(3, EvoMode::Command, 0);
    m.host_bytes(
        0,
        b"AT\nAT!AL5\nAT?AL\nAT!AL15\nAT!AM30\nAT!AL15\nAT!CA1490\nAT?CA\nAT@ZX0\nAT?X\n",
    );
    assert_eq!(
        drain_host(&mut m),
        "OK\r\n[*]OK\r\n5\r\nERROR WRONG FORMAT\r\n[*]OK\r\n[*]OK\r\nOK\r\n1490\r\nOK\r\nERROR WRONG FORMAT\r\n"
    );
    assert_eq!(m.address(), 15);
    // Data mode and back.
    m.host_bytes(0, b"ATO\n+++AT?AL\nburst+++ATC\nAT?AM\n");
    assert_eq!(
        drain_host(&mut m),
        "OK\r\n+++AT?AL:2:15\r\n+++ATC:2:OK\r\n30\r\n"
    );
    // The reboot restores the stored settings and prints PHYON.
    m.reboot(S);
    run_modem(&mut m, 3 * S);
    assert_eq!(drain_host(&mut m), "PHYON\r\n");
    assert_eq!(m.address(), 3);
    assert_eq!(m.mode(), EvoMode::Command);
}

// ----- never panic -----

fn chunks(bytes: &[u8], cuts: &[usize]) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let mut rest = bytes;
    for &c in cuts {
        if rest.is_empty() {
            break;
        }
        let (a, b) = rest.split_at(c.min(rest.len()));
        out.push(a.to_vec());
        rest = b;
    }
    out.push(rest.to_vec());
    out
}

proptest! {
    #![proptest_config(test_support::proptest_config(128))]

    #[test]
    fn micromodem_survives_any_host_input(
        bytes in proptest::collection::vec(any::<u8>(), 0..3000),
        cuts in proptest::collection::vec(1usize..400, 0..20),
        text in proptest::collection::vec(prop::sample::select(vec![
            "$CCCYC,0,1,2,0,1,1\r\n", "$CCTXD,1,2,1,00ff\r\n", "$CCMPC,1,2\r\n", "$CCCFG,SRC,300\r\n",
            "$CCTMS,2023-13-14T22:13:21Z,0\r\n", "$CCCLK,2023,2,30,1,1,1\r\n", "$CCCFQ,ALL\r\n", "$",
            "*", ",", "$CCTXD,1,2,1,0\r\n", "$CCCYC,0,1,2,9,1,1\r\n", "$CCCFG,timing.syncnav,1\r\n",
        ]), 0..30),
    ) {
        let mut m = booted_mm(1, EPOCH, Generation::Mm2);
        let mut input = bytes.clone();
        for t in &text { input.extend_from_slice(t.as_bytes()); }
        let mut now = 0;
        for chunk in chunks(&input, &cuts) {
            m.host_bytes(now, &chunk);
            now += 7 * MS;
            run_modem(&mut m, now);
        }
        run_modem(&mut m, now + 10 * S);
        let mut writes = 0;
        while m.poll_host().is_some() { writes += 1; }
        prop_assert!(writes <= modem_sim::micromodem::MAX_HOST_BACKLOG);
        drain_emissions(&mut m);
        m.host_bytes(now, b"\r\n$CCCFQ,TAT\r\n");
        prop_assert!(drain_host(&mut m).contains("$CACFG,TAT,"));
    }

    #[test]
    fn evologics_survives_any_host_input(
        bytes in proptest::collection::vec(any::<u8>(), 0..3000),
        cuts in proptest::collection::vec(1usize..400, 0..20),
        data_mode in any::<bool>(),
        text in proptest::collection::vec(prop::sample::select(vec![
            "AT*SENDIM,4,2,ack,te\nt\n", "AT*SENDIMS,3,2,4294967295,abc\n", "+++AT?CLOCK\n", "AT!AL9\n",
            "+++AT*SENDIMS,99999,2,,x\n", "AT*SENDIM,", "+++", "\r", "\n", "ATO\n", "+++ATC\n",
            "AT*SENDIMS,1,255,,\n\n", "AT?T\n",
        ]), 0..30),
    ) {
        let mode = if data_mode { EvoMode::Data } else { EvoMode::Command };
        let mut m = lone_evo(1, mode, 5);
        let mut input = bytes.clone();
        for t in &text { input.extend_from_slice(t.as_bytes()); }
        let mut now = 0;
        for chunk in chunks(&input, &cuts) {
            m.host_bytes(now, &chunk);
            now += 7 * MS;
            run_modem(&mut m, now);
        }
        run_modem(&mut m, now + 10 * S);
        let mut writes = 0;
        while m.poll_host().is_some() { writes += 1; }
        prop_assert!(writes <= modem_sim::evologics::MAX_HOST_BACKLOG);
        drain_emissions(&mut m);
        // Whatever state the input was left in, a line end and an escaped command are answered.
        m.host_bytes(now, b"\n\n+++AT?AL\n");
        m.host_bytes(now, b"AT?AL\n");
        let out = drain_host(&mut m);
        prop_assert!(!out.is_empty());
    }
}

#[test]
fn a_two_way_ranging_period_adds_up_the_ping_the_exchange_the_report_and_four_flights() {
    let cfg = MicroModemConfig::new(1, 0, Generation::Mm2);
    // Rate-0 ping cycle 5.0 s, two 0.5 s mini-packets, TAT 0.05 s; a 30-byte report is one rate-1
    // frame of 64 bytes: 1.0 s + 512 bits at 250 bit/s = 3.048 s; 750 m is 0.5 s each way.
    assert_eq!(
        cfg.two_way_period_ns(1, 30, 750.0, 1500.0),
        5_000_000_000 + 1_000_000_000 + 50_000_000 + 3_048_000_000 + 2_000_000_000
    );
    // At rate 6 (32-byte frames) a 64-byte report takes two frames; at range 0 no flight time.
    let rate6 = cfg.durations.cycle_ns(6, 2);
    assert_eq!(
        cfg.two_way_period_ns(6, 64, 0.0, 1500.0),
        5_000_000_000 + 1_050_000_000 + rate6
    );
}
