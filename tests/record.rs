//! MCAP recordings: `navstack run`'s own `run.mcap`, and `navstack record` from outside on the same run.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Stdio;
use std::time::{Duration, Instant};

use navstack::recording::{raw_samples, Sample};
use serde_json::Value;

/// The child's output, or a panic (and the child killed) if it takes longer than `limit`: a stuck
/// process fails the test rather than hanging it.
fn output_within(
    mut child: std::process::Child,
    limit: Duration,
    what: &str,
) -> std::process::Output {
    let deadline = Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        if Instant::now() >= deadline {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "{what} still running after {limit:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn wait_for_port(port: u16) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "nothing listened on {port}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

mod common;
use common::{free_port, navstack, TestDir};

#[test]
fn a_run_records_every_message_of_its_mission_and_record_from_outside_gets_the_same_bytes() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let dir = TestDir::new("record");
    let out = dir.join("run");
    let mut run = navstack(&[
        "run",
        "--listen",
        &endpoint,
        "--out",
        out.to_str().unwrap(),
        "--json",
    ])
    .env("NAVSTACK_LOG", "warn,navstack=info")
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            run.try_wait().unwrap().is_none(),
            "the run ended before listening"
        );
        assert!(Instant::now() < deadline, "the run's router never listened");
        std::thread::sleep(Duration::from_millis(5));
    }
    let outside = dir.join("outside.mcap");
    let record = navstack(&[
        "record",
        "--connect",
        &endpoint,
        "--out",
        outside.to_str().unwrap(),
    ])
    .stdout(Stdio::null())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let run = output_within(run, Duration::from_secs(120), "the run");
    let run_stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{run_stderr}");
    // The launcher logs too, under the same filter as its processes.
    assert!(
        run_stderr.contains("INFO") && run_stderr.contains("run.mcap"),
        "the launcher's log line on its recording: {run_stderr}"
    );
    // `record` ends by itself once the mission's stop has come.
    let record = output_within(record, Duration::from_secs(30), "record");
    let record_stderr = String::from_utf8_lossy(&record.stderr);
    assert!(record.status.success(), "{record_stderr}");
    assert!(record_stderr.contains("sample(s) on"), "{record_stderr}");

    let bytes = std::fs::read(out.join("run.mcap")).expect("run.mcap");
    eprintln!("run.mcap: {} bytes", bytes.len());
    assert!(
        bytes.len() <= 5_000_000,
        "run.mcap is {} bytes, over 5 MB",
        bytes.len()
    );
    let raw = raw_samples(&bytes).unwrap();

    // Nothing lost: every stream (key, sender, incarnation) holds its origins' sequence numbers 0..n.
    let mut streams: BTreeMap<(String, String, u64), Vec<u64>> = BTreeMap::new();
    for (_, s) in &raw {
        let origin: wire::origin::Origin =
            wire::decode(s.attachment.as_deref().expect("an origin")).expect("an origin");
        streams
            .entry((s.key.clone(), origin.sender, origin.incarnation))
            .or_default()
            .push(origin.seq);
    }
    for (stream, mut seqs) in streams.clone() {
        seqs.sort_unstable();
        seqs.dedup();
        assert_eq!(
            seqs,
            (0..seqs.len() as u64).collect::<Vec<_>>(),
            "{stream:?}: a gap"
        );
    }
    let keys: BTreeSet<&str> = streams.keys().map(|(k, _, _)| k.as_str()).collect();
    for key in [
        "navstack/default/truth/auv1",
        "navstack/default/auv/auv1/estimate",
        "navstack/default/acoustic/tx/beacon",
        "navstack/default/acoustic/rx/auv1",
        "navstack/default/beacon/state",
        "navstack/default/vehicle/auv1/dr",
        "navstack/default/sim/stop",
    ] {
        assert!(keys.contains(key), "no {key} in run.mcap: {keys:?}");
    }
    // The localizer's estimates of the whole mission (one at each of its events: 1369 in the default).
    let estimates = raw
        .iter()
        .filter(|(_, s)| s.key == "navstack/default/auv/auv1/estimate")
        .count();
    let report: Value = serde_json::from_slice(&run.stdout).unwrap();
    assert!(estimates > 1000, "{estimates} estimates ({report})");

    // Each JSON channel holds the JSON of its raw twin's payload, with the schema of its type.
    let mut json_by_key: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.message_encoding == "json" {
            let schema = m
                .channel
                .schema
                .as_ref()
                .expect("a JSON channel has its schema");
            assert_eq!(schema.encoding, "jsonschema");
            let schema: Value = serde_json::from_slice(&schema.data).unwrap();
            assert!(schema["properties"].is_object(), "{schema}");
            json_by_key
                .entry(m.channel.topic.clone())
                .or_default()
                .push(m.data.to_vec());
        }
    }
    let mut raw_by_key: BTreeMap<&str, Vec<&Sample>> = BTreeMap::new();
    for (_, s) in &raw {
        raw_by_key.entry(&s.key).or_default().push(s);
    }
    for (key, samples) in &raw_by_key {
        let json = &json_by_key[*key];
        assert_eq!(json.len(), samples.len(), "{key}");
        for (j, s) in json.iter().zip(samples) {
            // Read back and encoded again, the JSON gives the payload to the byte: it loses nothing.
            let value: Value = serde_json::from_slice(j).unwrap();
            assert_eq!(
                wire::json::encode_json(key, &value).unwrap(),
                s.payload,
                "{key}: {}",
                String::from_utf8_lossy(j)
            );
        }
    }

    // The scene channel, in Foxglove's own schema: every vehicle's truth, every estimate, every ping.
    let mut drawn: BTreeMap<String, usize> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != "/scene" {
            continue;
        }
        let schema = m.channel.schema.as_ref().expect("the scene's schema");
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("foxglove.SceneUpdate", "jsonschema")
        );
        let update: Value = serde_json::from_slice(&m.data).unwrap();
        for e in update["entities"].as_array().unwrap() {
            let id = e["id"].as_str().unwrap();
            assert_eq!(e["frame_id"], "map");
            let kind = id.split('/').next().unwrap().to_owned();
            *drawn.entry(kind).or_default() += 1;
        }
    }
    let count = |key: &str| raw.iter().filter(|(_, s)| s.key == key).count();
    let pings = raw
        .iter()
        .filter(|(_, s)| s.key == "navstack/default/acoustic/tx/beacon")
        .count();
    assert_eq!(drawn["estimate"], estimates);
    assert_eq!(drawn["ping"], pings);
    // Each vehicle is drawn again once it has moved a metre: the AUV at every step, the beacon too
    // (not again at its ping, a moment after the step).
    let steps = count("navstack/default/truth/auv1");
    assert!(
        (2 * steps - 4..=2 * steps).contains(&drawn["vehicle"]),
        "{drawn:?}, {steps} steps"
    );
    assert!(drawn["beacon-path"] * 2 >= pings, "{drawn:?}");

    // The run's own report again, from run.mcap alone; and its tracks to the byte.
    let from_recording = dir.join("from-recording");
    let scored = navstack(&[
        "report",
        out.join("run.mcap").to_str().unwrap(),
        "--out",
        from_recording.to_str().unwrap(),
        "--json",
    ])
    .output()
    .unwrap();
    assert!(
        scored.status.success(),
        "{}",
        String::from_utf8_lossy(&scored.stderr)
    );
    let mut scored: Value = serde_json::from_slice(&scored.stdout).unwrap();
    let mut own = report.clone();
    for r in [&mut scored, &mut own] {
        let r = r.as_object_mut().unwrap();
        // What only the launcher knows, and the wall clock's.
        for field in ["wall_time_s", "real_time_factor"] {
            assert!(r.remove(field).is_some(), "{field}");
        }
        for p in r["processes"].as_array_mut().unwrap() {
            let p = p.as_object_mut().unwrap();
            for field in ["pid", "exit_code", "input_lateness_ms"] {
                p.remove(field);
            }
        }
    }
    assert_eq!(scored, own);
    assert_eq!(own["processes"].as_array().unwrap().len(), 4, "{own}");
    for file in ["track-auv1.csv", "track-beacon.csv"] {
        assert_eq!(
            std::fs::read_to_string(from_recording.join(file)).unwrap(),
            std::fs::read_to_string(out.join(file)).unwrap(),
            "{file}"
        );
    }

    // Replayed at 3600 times the recorded pace (the mission's 2 h in 2 s) into `navstack record`:
    // every sample again, byte for byte, in the same order, and no sooner than the pace allows.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap()
        .port();
    let replay_endpoint = format!("tcp/127.0.0.1:{port}");
    let replayed = dir.join("replayed.mcap");
    let replay_started = Instant::now();
    let replay = navstack(&[
        "replay",
        out.join("run.mcap").to_str().unwrap(),
        "--listen",
        &replay_endpoint,
        "--speed",
        "3600",
        "--wait",
    ])
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    wait_for_port(port);
    let record = navstack(&[
        "record",
        "--connect",
        &replay_endpoint,
        "--out",
        replayed.to_str().unwrap(),
    ])
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let record = output_within(record, Duration::from_secs(60), "record of the replay");
    assert!(
        record.status.success(),
        "{}",
        String::from_utf8_lossy(&record.stderr)
    );
    let replay = output_within(replay, Duration::from_secs(60), "the replay");
    let replay_s = replay_started.elapsed().as_secs_f64();
    assert!(
        replay.status.success(),
        "{}",
        String::from_utf8_lossy(&replay.stderr)
    );
    let span_s = (raw.last().unwrap().0 - raw[0].0) as f64 / 1e9;
    assert!(
        replay_s >= span_s / 3600.0,
        "replayed {span_s} s at 3600 times in {replay_s} s"
    );
    let again = raw_samples(&std::fs::read(&replayed).unwrap()).unwrap();
    let again: Vec<&Sample> = again.iter().map(|(_, s)| s).collect();
    let first: Vec<&Sample> = raw.iter().map(|(_, s)| s).collect();
    assert_eq!(
        again.len(),
        first.len(),
        "replayed {} of {}",
        again.len(),
        first.len()
    );
    assert!(again == first, "the replay differs from the recording");

    // As fast as possible, through a router: the same again.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap()
        .port();
    let router_endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = navstack(&["router", "--listen", &router_endpoint])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_port(port);
    let fast = dir.join("fast.mcap");
    let record = navstack(&[
        "record",
        "--connect",
        &router_endpoint,
        "--out",
        fast.to_str().unwrap(),
    ])
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let replay = navstack(&[
        "replay",
        out.join("run.mcap").to_str().unwrap(),
        "--connect",
        &router_endpoint,
        "--speed",
        "max",
        "--wait",
    ])
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let replay = output_within(replay, Duration::from_secs(60), "the fast replay");
    let record = output_within(record, Duration::from_secs(60), "record of the fast replay");
    let _ = router.kill();
    let _ = router.wait();
    assert!(
        replay.status.success() && record.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&replay.stderr),
        String::from_utf8_lossy(&record.stderr)
    );
    eprintln!("{}", String::from_utf8_lossy(&replay.stderr).trim());
    let fast = raw_samples(&std::fs::read(&fast).unwrap()).unwrap();
    let fast: Vec<&Sample> = fast.iter().map(|(_, s)| s).collect();
    assert!(
        fast == first,
        "the fast replay differs from the recording ({} of {} samples)",
        fast.len(),
        first.len()
    );

    // A recording scored with a mission it does not hold: refused, naming both.
    let other = dir.join("other.toml");
    std::fs::write(
        &other,
        std::fs::read_to_string(out.join("mission.toml"))
            .unwrap()
            .replacen("name = \"default\"", "name = \"elsewhere\"", 1),
    )
    .unwrap();
    let wrong = navstack(&[
        "report",
        out.join("run.mcap").to_str().unwrap(),
        "--mission",
        other.to_str().unwrap(),
        "--out",
        dir.join("wrong").to_str().unwrap(),
    ])
    .output()
    .unwrap();
    let stderr = String::from_utf8_lossy(&wrong.stderr);
    assert_eq!(wrong.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("`elsewhere`") && stderr.contains("default"),
        "{stderr}"
    );

    // A recording cut short (its recorder killed) is scored up to where it ends, with a warning.
    let whole = std::fs::read(out.join("run.mcap")).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &whole[..whole.len() * 3 / 4]).unwrap();
    let scored_cut = navstack(&["report", cut.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&scored_cut.stderr);
    eprintln!("{stderr}");
    assert!(scored_cut.status.success(), "{stderr}");
    assert!(
        stderr.contains("cut.mcap") && stderr.contains("ends early"),
        "{stderr}"
    );
    let partial: Value = serde_json::from_slice(&scored_cut.stdout).unwrap();
    assert_eq!(partial["completed"], false, "no stop in what is left");
    assert!(
        partial["sim_time_s"].as_f64().unwrap() > 1000.0,
        "{partial}"
    );

    // From outside: a subset of the same samples, byte for byte (it connects a moment after the run).
    let outside = raw_samples(&std::fs::read(&outside).unwrap()).unwrap();
    let inside: BTreeSet<&Sample> = raw.iter().map(|(_, s)| s).collect();
    assert!(
        outside.len() * 2 > raw.len(),
        "record got {} of {} samples",
        outside.len(),
        raw.len()
    );
    for (_, s) in &outside {
        assert!(
            inside.contains(s),
            "record has a sample the run did not: {s:?}"
        );
    }
}
