//! `navstack echo` against a running mission and against a router started by hand: real processes,
//! real Zenoh sessions, every wait under a deadline.

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{free_port, navstack, TestDir};

fn free_endpoint() -> String {
    format!("tcp/127.0.0.1:{}", free_port())
}

/// Waits until something accepts TCP connections at `endpoint` (a router is up).
fn wait_for_listener(endpoint: &str, child: &mut Child) {
    let addr = endpoint.trim_start_matches("tcp/");
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(addr).is_err() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the process exited before listening on {endpoint}"
        );
        assert!(Instant::now() < deadline, "nothing listens on {endpoint}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

struct Echoed {
    lines: Vec<Value>,
    first_line_after: Duration,
    stderr: String,
}

/// Runs `navstack echo ARGS`, reading its lines as they come; it must end by itself within 60 s.
fn echo(args: &[&str]) -> Echoed {
    let started = Instant::now();
    let mut child = navstack(&[&["echo"], args].concat())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("navstack echo starts");
    let stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut first = None;
        let mut lines = Vec::new();
        for line in BufReader::new(stdout).lines() {
            let line = line.expect("a line");
            first.get_or_insert_with(|| started.elapsed());
            lines.push(
                serde_json::from_str::<Value>(&line)
                    .unwrap_or_else(|e| panic!("not JSON ({e}): {line}")),
            );
        }
        (lines, first)
    });
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("navstack echo {args:?} did not end within 60 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(
        status.success(),
        "navstack echo {args:?}: {status}\n{stderr}"
    );
    let (lines, first) = reader.join().unwrap();
    Echoed {
        lines,
        first_line_after: first.unwrap_or_default(),
        stderr,
    }
}

fn types(lines: &[Value]) -> BTreeSet<String> {
    lines
        .iter()
        .filter_map(|l| l["type"].as_str().map(str::to_owned))
        .collect()
}

#[test]
fn echo_prints_a_running_missions_messages_decoded_with_their_frames() {
    let endpoint = free_endpoint();
    let dir = TestDir::new("echo-run");
    let out = dir.join("out");
    let mut run = navstack(&["run", "--listen", &endpoint, "--out", out.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("navstack run starts");
    wait_for_listener(&endpoint, &mut run);
    // Two echoes at once: everything, and the clock's grants, which only a subscriber naming them gets.
    let clock = {
        let endpoint = endpoint.clone();
        std::thread::spawn(move || echo(&["sim/@grant/*", "--connect", &endpoint, "--count", "5"]))
    };
    let all = echo(&["--connect", &endpoint, "--count", "600"]);
    let clock = clock.join().unwrap();
    let status = run.wait().unwrap();
    assert!(status.success(), "the run: {status}");

    assert_eq!(all.lines.len(), 600, "--count 600 prints 600 lines");
    eprintln!("first line {:?} after echo started", all.first_line_after);
    let seen = types(&all.lines);
    for t in [
        "Truth",
        "NavFix",
        "BeaconCommand",
        "PlannerState",
        "DeadReckoning",
        "Transmit",
        "Reception",
        "Estimate",
    ] {
        assert!(seen.contains(t), "no {t} among {seen:?}");
    }
    assert!(
        !seen.contains("Grant") && !seen.contains("Ready"),
        "`**` does not take the clock's messages: {seen:?}"
    );
    for l in &all.lines {
        assert!(
            l["error"].is_null(),
            "a member's message that does not decode: {l}"
        );
        let key = l["key"].as_str().unwrap();
        assert!(key.starts_with("navstack/default/"), "{key}");
        assert!(l["origin"]["sender"].is_string(), "no origin: {l}");
        assert_eq!(l["t_ns"], l["msg"]["header"]["t_ns"], "{l}");
    }
    // The beacon's pings go out on its acoustic/tx with the frame decoded inside, and the channel
    // hands the same frame to the AUV: what the AUV receives is what the beacon sent.
    let pings: Vec<&Value> = all
        .lines
        .iter()
        .filter(|l| l["key"] == "navstack/default/acoustic/tx/beacon")
        .collect();
    assert!(!pings.is_empty());
    for p in &pings {
        let ping = &p["msg"]["frame"]["Ping"];
        assert!(ping["position_cm"][0].is_i64(), "a decoded ping: {p}");
        assert!(p["msg"]["frame_hex"].as_str().unwrap().len() <= 2 * 32);
    }
    let sent: BTreeSet<&str> = pings
        .iter()
        .map(|p| p["msg"]["frame_hex"].as_str().unwrap())
        .collect();
    let received: Vec<&Value> = all
        .lines
        .iter()
        .filter(|l| l["key"] == "navstack/default/acoustic/rx/auv1" && l["msg"]["from"] == 0)
        .collect();
    assert!(!received.is_empty());
    for r in received {
        assert!(
            sent.contains(r["msg"]["frame_hex"].as_str().unwrap()),
            "a reception the beacon did not send: {r}"
        );
    }

    assert_eq!(clock.lines.len(), 5);
    assert_eq!(types(&clock.lines), BTreeSet::from(["Grant".to_owned()]));
    assert!(clock.stderr.contains("5 message(s)"), "{}", clock.stderr);
}

#[test]
fn echo_on_a_router_started_by_hand_shows_what_does_not_decode_and_loses_nothing() {
    let endpoint = free_endpoint();
    let mut router = navstack(&["router", "--listen", &endpoint])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("navstack router starts");
    wait_for_listener(&endpoint, &mut router);
    let echoing = {
        let endpoint = endpoint.clone();
        std::thread::spawn(move || {
            echo(&[
                "auv/auv1/estimate",
                "--mission",
                "m",
                "--connect",
                &endpoint,
                "--count",
                "2",
            ])
        })
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let session = tokio::time::timeout(
            Duration::from_secs(10),
            bus::session::open(&bus::session::BusArgs::client(&endpoint)),
        )
        .await
        .expect("reaching the router in time")
        .expect("a session");
        let publisher = session
            .declare_publisher("navstack/m/auv/auv1/estimate")
            .await
            .unwrap();
        // Publish once the echo's subscription has reached the router.
        let deadline = Instant::now() + Duration::from_secs(20);
        while !publisher.matching_status().await.unwrap().matching() {
            assert!(Instant::now() < deadline, "the echo never subscribed");
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        publisher
            .put(vec![wire::WIRE_VERSION, 0xff, 0xff])
            .await
            .unwrap();
        let estimate = wire::nav::Estimate {
            header: wire::Header { t_ns: 7, seq: 3 },
            position_m: [1.25, -2.5],
            covariance_m2: [1.0, 0.0, 2.0],
            ranges_accepted: 9,
            ranges_rejected: 1,
        };
        let origin = wire::origin::Origin {
            sender: "localizer-auv1".into(),
            incarnation: 1,
            seq: 0,
        };
        publisher
            .put(wire::encode(&estimate))
            .attachment(wire::encode(&origin))
            .await
            .unwrap();
        session.close().await.unwrap();
    });
    let echoed = echoing.join().unwrap();
    let _ = router.kill();
    let _ = router.wait();

    let [bad, good] = echoed.lines.as_slice() else {
        panic!("two lines: {:?}", echoed.lines)
    };
    assert_eq!(bad["type"], "Estimate");
    assert!(bad["msg"].is_null());
    assert!(
        bad["error"]
            .as_str()
            .unwrap()
            .contains("Estimate: malformed body"),
        "{bad}"
    );
    assert_eq!(
        bad["payload_hex"],
        format!("{:02x}ffff", wire::WIRE_VERSION),
        "the bytes that did not decode"
    );
    assert!(bad["origin"].is_null());
    assert_eq!(good["type"], "Estimate");
    assert_eq!(good["t_ns"], 7);
    assert_eq!(good["seq"], 3);
    assert_eq!(good["msg"]["position_m"], serde_json::json!([1.25, -2.5]));
    assert_eq!(good["msg"]["ranges_accepted"], 9);
    assert_eq!(good["origin"]["sender"], "localizer-auv1");
    assert!(good["error"].is_null() && good["payload_hex"].is_null());
}
