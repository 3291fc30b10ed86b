//! The stable-toolchain fallback of wire's fuzz targets (`fuzz/`, issue 9): the same properties
//! (`fuzz/checks/wire.rs`), on arbitrary bytes and on mutations of the committed seed corpora
//! (`fuzz/corpus/`), a few thousand cases per decoder. Also checks the corpora themselves, and
//! regenerates the wire seeds from the golden vectors on demand:
//!
//! ```sh
//! cargo test --release -p wire --test fuzz_inputs -- --ignored regenerate_seeds
//! ```

#[path = "../../../fuzz/checks/wire.rs"]
mod checks;
#[path = "../../../fuzz/checks/stable.rs"]
mod stable;

use proptest::prelude::*;

use checks::{mission_keys, split_key, CODEC_TARGETS};
use wire::acoustic::{AcousticFrame, BeaconPing, ErrorReport};
use wire::channel::{LinkState, ModemCounters, ModemLink, Reception, Transmit};
use wire::nav::{Estimate, ModelEllipse, PlannedPath, PlannerState};
use wire::node::NodeStatus;
use wire::sim::{Grant, Ready, Stop};
use wire::vehicle::DeadReckoning;
use wire::{encode, Header, WIRE_VERSION};

const CASES: u32 = 5000;

// ----- the committed seeds -----

#[test]
fn every_seed_passes_its_checks() {
    for (target, _) in CODEC_TARGETS {
        for (name, bytes) in stable::seeds(target) {
            eprintln!("{target}/{name}");
            checks::check_codec_named(target, &bytes);
        }
    }
    for (name, bytes) in stable::seeds("json_decode") {
        let (key, payload) =
            split_key(&bytes).unwrap_or_else(|| panic!("json_decode/{name}: no key"));
        checks::check_json_decode(key, payload);
    }
    for (name, bytes) in stable::seeds("json_encode") {
        let (key, text) = split_key(&bytes).unwrap_or_else(|| panic!("json_encode/{name}: no key"));
        checks::check_json_encode(key, text);
    }
    for (_, bytes) in stable::seeds("keys") {
        checks::check_keys(&bytes);
    }
    for (_, bytes) in stable::seeds("acoustic_frame_auth") {
        checks::check_frame_auth(&bytes);
        checks::check_freshness(&bytes);
    }
}

/// The golden seeds are what the golden vectors say, in this build's version: a WIRE_VERSION bump
/// fails here until the seeds are regenerated (`regenerate_seeds`, above).
#[test]
fn the_golden_seeds_decode_in_this_version() {
    for (target, type_name) in CODEC_TARGETS {
        let golden: Vec<_> = stable::seeds(target)
            .into_iter()
            .filter(|(name, _)| name.starts_with("seed-golden-"))
            .collect();
        assert!(
            !golden.is_empty() || *target == "codec_modem_link",
            "{target}: no golden seed"
        );
        for (name, bytes) in golden {
            assert_eq!(
                bytes.first(),
                Some(&WIRE_VERSION),
                "{target}/{name}: regenerate the seeds"
            );
            assert!(
                decoded_ok(target, &bytes),
                "{target}/{name} no longer decodes as {type_name}: regenerate the seeds"
            );
        }
    }
}

fn decoded_ok(target: &str, bytes: &[u8]) -> bool {
    use wire::decode;
    match target {
        "codec_transmit" => decode::<Transmit>(bytes).is_ok(),
        "codec_reception" => decode::<Reception>(bytes).is_ok(),
        "codec_modem_link" => decode::<ModemLink>(bytes).is_ok(),
        "codec_dead_reckoning" => decode::<DeadReckoning>(bytes).is_ok(),
        "codec_nav_fix" => decode::<wire::vehicle::NavFix>(bytes).is_ok(),
        "codec_beacon_command" => decode::<wire::vehicle::BeaconCommand>(bytes).is_ok(),
        "codec_truth" => decode::<wire::vehicle::Truth>(bytes).is_ok(),
        "codec_estimate" => decode::<Estimate>(bytes).is_ok(),
        "codec_planner_state" => decode::<PlannerState>(bytes).is_ok(),
        "codec_planned_path" => decode::<PlannedPath>(bytes).is_ok(),
        "codec_grant" => decode::<Grant>(bytes).is_ok(),
        "codec_ready" => decode::<Ready>(bytes).is_ok(),
        "codec_stop" => decode::<Stop>(bytes).is_ok(),
        "codec_node_status" => decode::<NodeStatus>(bytes).is_ok(),
        "codec_origin" => decode::<wire::origin::Origin>(bytes).is_ok(),
        "acoustic_frame" => decode::<AcousticFrame>(bytes).is_ok(),
        other => panic!("{other}"),
    }
}

// ----- arbitrary and mutated inputs -----

macro_rules! codec_props {
    ($($test:ident => $target:literal),* $(,)?) => {
        proptest! {
            #![proptest_config(stable::config(CASES))]
            $(
                #[test]
                fn $test(data in stable::inputs($target, 96)) {
                    checks::check_codec_named($target, &data);
                }
            )*
        }
    };
}

codec_props! {
    codec_transmit => "codec_transmit",
    codec_reception => "codec_reception",
    codec_modem_link => "codec_modem_link",
    codec_dead_reckoning => "codec_dead_reckoning",
    codec_nav_fix => "codec_nav_fix",
    codec_beacon_command => "codec_beacon_command",
    codec_truth => "codec_truth",
    codec_estimate => "codec_estimate",
    codec_planner_state => "codec_planner_state",
    codec_planned_path => "codec_planned_path",
    codec_grant => "codec_grant",
    codec_ready => "codec_ready",
    codec_stop => "codec_stop",
    codec_node_status => "codec_node_status",
    codec_origin => "codec_origin",
    acoustic_frame => "acoustic_frame",
}

proptest! {
    #![proptest_config(stable::config(CASES))]

    #[test]
    fn acoustic_frame_auth(data in stable::inputs("acoustic_frame_auth", 96)) {
        checks::check_frame_auth(&data);
        checks::check_freshness(&data);
    }
}

proptest! {
    #![proptest_config(stable::config(CASES))]

    #[test]
    fn json_decode(data in stable::inputs("json_decode", 128)) {
        if let Some((key, payload)) = split_key(&data) {
            checks::check_json_decode(key, payload);
        }
    }

    /// The same payloads under every key of the mission: a payload of one type on another's key.
    #[test]
    fn json_decode_on_every_key(data in stable::inputs("json_decode", 128)) {
        let payload = split_key(&data).map_or(&data[..], |(_, p)| p);
        for key in mission_keys() {
            checks::check_json_decode(&key, payload);
        }
    }

    #[test]
    fn json_encode(data in stable::inputs("json_encode", 128)) {
        if let Some((key, text)) = split_key(&data) {
            checks::check_json_encode(key, text);
        }
    }

    #[test]
    fn keys(data in stable::inputs("keys", 64)) {
        checks::check_keys(&data);
    }
}

// ----- the seed generator -----

/// The golden vectors of `tests/golden.rs`, by name (`PING`, `TRANSMIT`, …), read from its text so that
/// the seeds follow the vectors when they change.
fn golden_vectors() -> Vec<(String, Vec<u8>)> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden.rs");
    let text = std::fs::read_to_string(&path).expect("tests/golden.rs");
    let mut out = Vec::new();
    let mut rest = text.as_str();
    while let Some(p) = rest.find("const GOLDEN_") {
        rest = &rest[p + "const GOLDEN_".len()..];
        let name = &rest[..rest.find(':').expect("a typed const")];
        let open = rest.find('"').expect("a string") + 1;
        let close = open + rest[open..].find('"').expect("a closed string");
        let bytes = wire::json::unhex(&rest[open..close]).expect("hex");
        out.push((name.to_owned(), bytes));
        rest = &rest[close..];
    }
    assert!(out.len() >= 19, "found {} golden vectors", out.len());
    out
}

fn golden_target(name: &str) -> &'static str {
    match name {
        "PING" | "RANGE_REQUEST" | "TWO_WAY_RANGE" | "REPORT" => "acoustic_frame",
        "TRANSMIT" => "codec_transmit",
        "RECEPTION" => "codec_reception",
        "DR" => "codec_dead_reckoning",
        "NAVFIX" => "codec_nav_fix",
        "COMMAND" => "codec_beacon_command",
        "TRUTH" => "codec_truth",
        "ESTIMATE" => "codec_estimate",
        "PLANNER_STATE" => "codec_planner_state",
        "PLANNED_PATH" => "codec_planned_path",
        "GRANT" | "GRANT_AHEAD" => "codec_grant",
        "READY" | "READY_JOINED" | "READY_PASSIVE" => "codec_ready",
        "STOP" => "codec_stop",
        "ORIGIN" => "codec_origin",
        "STATUS" => "codec_node_status",
        "SEALED_PING" | "SEALED_REPORT" => "acoustic_frame_auth",
        other => panic!("golden vector {other}: which target?"),
    }
}

/// Values beyond the golden ones: a modem link (no golden vector), boundary numbers, values `check`
/// refuses, frames inside transmissions.
fn extra_seeds() -> Vec<(&'static str, &'static str, Vec<u8>)> {
    let h = Header {
        t_ns: 7_200_000_000_000,
        seq: 719,
    };
    let ping = AcousticFrame::Ping(BeaconPing {
        beacon: 0,
        seq: u16::MAX,
        tx_time_us: u64::MAX,
        position_cm: [i32::MIN, i32::MAX],
        velocity_cm_s: [i16::MIN, i16::MAX],
    });
    let report = AcousticFrame::Report(ErrorReport {
        auv: 255,
        seq: 0,
        time_us: 3_000_000_000,
        position_cm: [-1, 1],
        minor_sigma_cm: u32::MAX,
        major_sigma_cm: u32::MAX,
        minor_axis_angle: u16::MAX,
    });
    let link = ModemLink {
        header: h,
        modem: "micromodem".into(),
        device: "tcp:127.0.0.1:62000".into(),
        state: LinkState::Ready,
        since_ns: 7_000_000_000_000,
        counters: ModemCounters {
            connects: 1,
            received: 300,
            sent: 299,
            garbage: 2,
            ..ModemCounters::default()
        },
    };
    vec![
        ("acoustic_frame", "gen-ping-extremes", encode(&ping)),
        ("acoustic_frame", "gen-report-extremes", encode(&report)),
        ("codec_modem_link", "gen-ready", encode(&link)),
        (
            "codec_modem_link",
            "gen-down-since-later",
            encode(&ModemLink {
                state: LinkState::Down,
                since_ns: u64::MAX,
                device: "serial:/dev/ttyUSB0:19200".into(),
                ..link.clone()
            }),
        ),
        (
            "codec_transmit",
            "gen-ping-inside",
            encode(&Transmit {
                header: h,
                from: 0,
                frame: encode(&ping),
            }),
        ),
        (
            "codec_transmit",
            "gen-too-long",
            encode(&Transmit {
                header: h,
                from: 0,
                frame: vec![0xaa; 65],
            }),
        ),
        (
            "codec_reception",
            "gen-report-inside",
            encode(&Reception {
                header: h,
                from: 2,
                arrival_ns: h.t_ns - 1,
                frame: encode(&report),
            }),
        ),
        (
            "codec_reception",
            "gen-arrival-after-delivery",
            encode(&Reception {
                header: h,
                from: 2,
                arrival_ns: h.t_ns + 1,
                frame: vec![],
            }),
        ),
        (
            "codec_dead_reckoning",
            "gen-zero-interval",
            encode(&DeadReckoning {
                header: h,
                interval_s: 0.0,
                velocity_mps: [f64::NAN, f64::INFINITY],
            }),
        ),
        (
            "codec_estimate",
            "gen-not-finite",
            encode(&Estimate {
                header: h,
                position_m: [f64::NAN, -0.0],
                covariance_m2: [f64::NEG_INFINITY, 5e-324, f64::MAX],
                ranges_accepted: u32::MAX,
                ranges_rejected: 0,
            }),
        ),
        (
            "codec_planner_state",
            "gen-three-auvs",
            encode(&PlannerState {
                header: h,
                step: u64::MAX,
                turn_rad: -0.7,
                feasible: false,
                model: ["auv1", "auv2", "ünïcode"]
                    .iter()
                    .map(|a| ModelEllipse {
                        auv: (*a).into(),
                        eps_m: 1.0,
                        epsbar_m: f64::NAN,
                        theta_rad: 0.5,
                    })
                    .collect(),
            }),
        ),
        (
            "codec_planned_path",
            "gen-empty",
            encode(&PlannedPath {
                header: h,
                tau_s: 10.0,
                positions_m: vec![],
                turns_rad: vec![],
            }),
        ),
        (
            "codec_grant",
            "gen-republish",
            encode(&Grant {
                step: 0,
                t_ns: 0,
                expect: vec![("a".into(), 0), ("b".into(), u64::MAX)],
                act: false,
                horizon_ns: Some(u64::MAX),
                wakers: vec!["navstack/m/**".into()],
            }),
        ),
        (
            "codec_stop",
            "gen-incomplete",
            encode(&Stop {
                completed: false,
                reason: "localizer-auv1 exited with status 101".into(),
                steps: 0,
                digest: u64::MAX,
            }),
        ),
        (
            "codec_node_status",
            "gen-many-keys",
            encode(&NodeStatus {
                header: h,
                member: "acoustic-channel-emulator".into(),
                incarnation: u64::MAX,
                accepted: 0,
                rejected: vec![
                    ("navstack/m/acoustic/tx/beacon".into(), 1),
                    ("navstack/m/truth/auv1".into(), u64::MAX),
                ],
                stopped: false,
            }),
        ),
    ]
}

fn write_seed(target: &str, name: &str, bytes: &[u8]) {
    let dir = stable::corpus_dir(target);
    std::fs::create_dir_all(&dir).expect("corpus dir");
    std::fs::write(dir.join(format!("seed-{name}")), bytes).expect("seed written");
}

/// Writes the wire seeds: the golden vectors (`seed-golden-*`), the extra values (`seed-gen-*`), an
/// old version of each golden one (`seed-gen-v<N-1>-*`), and the JSON targets' seeds built from them
/// (`<key>\n<payload>` and `<key>\n<JSON>`).
#[test]
#[ignore = "writes fuzz/corpus: run by hand after a golden vector changes"]
fn regenerate_seeds() {
    let mut by_type: Vec<(&'static str, String, Vec<u8>)> = Vec::new();
    for (name, bytes) in golden_vectors() {
        let target = golden_target(&name);
        if target == "acoustic_frame_auth" {
            // `<sender's modem address><sealed frame>`: the golden ping is the beacon's (0), the
            // report the second AUV's (2), as `sealed_frames` in tests/golden.rs seals them.
            let from = if name == "SEALED_PING" { 0 } else { 2 };
            let lower = name.to_ascii_lowercase().replace('_', "-");
            write_seed(
                target,
                &format!("golden-{lower}"),
                &[&[from][..], &bytes].concat(),
            );
            write_seed(
                target,
                &format!("gen-{lower}-wrong-sender"),
                &[&[from + 1][..], &bytes].concat(),
            );
            continue;
        }
        let lower = name.to_ascii_lowercase().replace('_', "-");
        write_seed(target, &format!("golden-{lower}"), &bytes);
        let mut old = bytes.clone();
        old[0] = WIRE_VERSION - 1;
        write_seed(target, &format!("gen-v{}-{lower}", WIRE_VERSION - 1), &old);
        by_type.push((target, lower, bytes));
    }
    // Unsealed frames for the authenticated target, and a freshness sequence (groups of five bytes).
    for (name, bytes) in golden_vectors() {
        if golden_target(&name) == "acoustic_frame" {
            let lower = name.to_ascii_lowercase().replace('_', "-");
            write_seed(
                "acoustic_frame_auth",
                &format!("gen-unsealed-{lower}"),
                &[&[0][..], &bytes].concat(),
            );
        }
    }
    write_seed(
        "acoustic_frame_auth",
        "gen-freshness",
        &[
            0, 1, 0, 20, 0, 0, 2, 0, 20, 4, 0, 2, 0, 20, 0, 1, 0, 0, 1, 200, 0, 255, 255, 10, 0, 0,
            3, 128, 40, 1,
        ],
    );
    for (target, name, bytes) in extra_seeds() {
        write_seed(target, name, &bytes);
        by_type.push((target, name.to_owned(), bytes));
    }
    // The JSON targets: every key with a payload of its own type (and one of another type).
    let key_target = |key: &str| -> Option<&'static str> {
        let t = wire::json::type_of_key(key)?;
        CODEC_TARGETS.iter().find(|(_, n)| *n == t).map(|(t, _)| *t)
    };
    for key in mission_keys() {
        let chunk = key.rsplit('/').take(2).collect::<Vec<_>>().join("-");
        match key_target(&key) {
            Some(target) => {
                for (i, (_, name, payload)) in
                    by_type.iter().filter(|(t, _, _)| *t == target).enumerate()
                {
                    let mut input = format!("{key}\n").into_bytes();
                    input.extend_from_slice(payload);
                    write_seed("json_decode", &format!("{chunk}-{name}"), &input);
                    if let Ok(d) = wire::json::decode_json(&key, payload) {
                        let text = serde_json::to_string_pretty(&d.json).unwrap();
                        write_seed(
                            "json_encode",
                            &format!("{chunk}-{name}"),
                            format!("{key}\n{text}").as_bytes(),
                        );
                    }
                    if i >= 1 {
                        break;
                    }
                }
            }
            None => {
                let mut input = format!("{key}\n").into_bytes();
                input.extend_from_slice(&by_type[0].2);
                write_seed("json_decode", &format!("{chunk}-untyped"), &input);
                write_seed(
                    "json_encode",
                    &format!("{chunk}-untyped"),
                    format!("{key}\n{{}}").as_bytes(),
                );
            }
        }
    }
    write_seed(
        "json_encode",
        "not-json",
        b"navstack/m/auv/auv1/estimate\n{\"header\": {\"t_ns\": 1e999, \"seq\": -1}, ",
    );
    write_seed(
        "json_encode",
        "rx-bad-hex",
        b"navstack/m/acoustic/rx/auv1\n{\"header\":{\"t_ns\":7,\"seq\":8},\"from\":0,\"arrival_ns\":6,\"frame_hex\":\"0g\",\"frame\":null,\"frame_error\":null}",
    );
}
