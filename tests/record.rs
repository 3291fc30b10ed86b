//! MCAP recordings: `navstack run`'s own `run.mcap`, and `navstack record` from outside on the same run.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use navstack::recording::{raw_samples, Sample};
use serde_json::Value;

fn navstack(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_navstack"));
    c.args(args).current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

#[test]
fn a_run_records_every_message_of_its_mission_and_record_from_outside_gets_the_same_bytes() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let dir: PathBuf = std::env::temp_dir().join(format!("navstack-record-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("run");
    let mut run = navstack(&[
        "run",
        "--listen",
        &endpoint,
        "--out",
        out.to_str().unwrap(),
        "--json",
    ])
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
    let run = run.wait_with_output().unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // `record` ends by itself once the mission's stop has come.
    let record = record.wait_with_output().unwrap();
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
            // Compared as text: a JSON reader may round the last digit of a float.
            let expected = wire::json::decode_json(key, &s.payload).unwrap().json;
            assert_eq!(
                String::from_utf8_lossy(j),
                serde_json::to_string(&expected).unwrap(),
                "{key}"
            );
        }
    }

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
