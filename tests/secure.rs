//! System tests of the secure bus (`navstack run --secure`, DESIGN 5.8): the real processes on the
//! launcher's router with per-run credentials and an access list, and outside sessions (opened here,
//! with real Zenoh) trying what they must not.

use std::collections::BTreeMap;
use std::future::IntoFuture;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{deterministic_part, free_port, logs, navstack, report_of, TestDir};

fn out_dir(name: &str) -> TestDir {
    TestDir::new(&format!("secure-{name}"))
}

fn run_json(args: &[&str], out: &Path) -> Value {
    let output = navstack(args)
        .args(["--out", out.to_str().unwrap(), "--json"])
        .output()
        .expect("navstack runs");
    assert!(
        output.status.success(),
        "navstack {args:?} failed: {}\n{}",
        String::from_utf8_lossy(&output.stderr),
        logs(out)
    );
    serde_json::from_slice(&output.stdout).expect("report JSON on stdout")
}

/// The report without what depends on the wall clock or the OS.
fn credentials(out: &Path) -> BTreeMap<String, String> {
    std::fs::read_to_string(out.join("zenoh").join("credentials.txt"))
        .unwrap()
        .lines()
        .map(|l| {
            let (user, password) = l.split_once(':').expect("user:password");
            (user.to_owned(), password.to_owned())
        })
        .collect()
}

#[test]
fn a_secure_run_gives_the_plain_runs_report_digest_included() {
    let secure_dir = out_dir("lockstep");
    let plain_dir = out_dir("lockstep-plain");
    let secure = run_json(&["run", "--secure"], &secure_dir);
    let plain = run_json(&["run"], &plain_dir);
    assert!(secure["digest"].is_string(), "{secure}");
    assert_eq!(deterministic_part(&secure), deterministic_part(&plain));
    for p in secure["processes"].as_array().unwrap() {
        assert_eq!(p["rejected_inputs"], 0, "{p}");
    }
    // Every process and the observer have their own password; only the owner may read them.
    let users = credentials(&secure_dir);
    let names: Vec<&str> = users.keys().map(String::as_str).collect();
    assert_eq!(
        names,
        [
            "acoustic-channel-emulator",
            "beacon-planner",
            "localizer-auv1",
            "observer",
            "world-sim"
        ]
    );
    let passwords: std::collections::BTreeSet<&String> = users.values().collect();
    assert_eq!(passwords.len(), users.len(), "passwords differ");
    use std::os::unix::fs::PermissionsExt;
    let zenoh = secure_dir.join("zenoh");
    for file in ["credentials.txt", "observer.json5", "localizer-auv1.json5"] {
        let mode = std::fs::metadata(zenoh.join(file))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o077, 0, "{file} is private");
    }
    assert!(!plain_dir.join("zenoh").exists());
}

/// A mission of two AUVs short enough for the wall clock at 30× (300 s of mission in 10 s).
fn short_two_auv_mission(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/paper-2auv.toml"),
    )
    .unwrap()
    .replace("steps = 720 ", "steps = 30 ");
    assert!(text.contains("steps = 30 "));
    let path = dir.join("short-2auv.toml");
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(&path, text).unwrap();
    path
}

/// A client configuration for the router at `endpoint`, as `user` with `password` (or with none), that
/// gives up on the router after 3 s rather than waiting for it.
fn client(endpoint: &str, login: Option<(&str, &str)>) -> zenoh::Config {
    let mut config = zenoh::Config::default();
    let mut set = |key: &str, value: String| config.insert_json5(key, &value).unwrap();
    set("mode", r#""client""#.into());
    set("connect/endpoints", format!(r#"["{endpoint}"]"#));
    set("scouting/multicast/enabled", "false".into());
    set("connect/timeout_ms", "3000".into());
    set("connect/exit_on_failure", "true".into());
    if let Some((user, password)) = login {
        set("transport/auth/usrpwd/user", format!("{user:?}"));
        set("transport/auth/usrpwd/password", format!("{password:?}"));
    }
    config
}

async fn counting_subscriber(
    session: &zenoh::Session,
    key: &str,
) -> (zenoh::pubsub::Subscriber<()>, Arc<AtomicU64>) {
    let count = Arc::new(AtomicU64::new(0));
    let c = count.clone();
    let subscriber = tokio::time::timeout(
        Duration::from_secs(10),
        session
            .declare_subscriber(key.to_owned())
            .callback(move |_| {
                c.fetch_add(1, Ordering::Relaxed);
            })
            .into_future(),
    )
    .await
    .expect("declared in time")
    .unwrap();
    (subscriber, count)
}

#[test]
fn the_secure_bus_refuses_strangers_and_keeps_each_process_to_its_own_keys() {
    let dir = out_dir("acl");
    let mission = short_two_auv_mission(&dir);
    let out = dir.join("run");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut run = navstack(&[
        "run",
        mission.to_str().unwrap(),
        "--secure",
        "--clock",
        "wall",
        "--time-scale",
        "30",
        "--no-record",
        "--listen",
        &endpoint,
        "--json",
        "--out",
        out.to_str().unwrap(),
    ])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    // The credentials are written before the router opens; the router listens before the processes
    // start.
    let deadline = Instant::now() + Duration::from_secs(30);
    while !out.join("zenoh").join("router.json5").exists() {
        assert!(Instant::now() < deadline, "no router.json5");
        assert!(run.try_wait().unwrap().is_none(), "the run ended early");
        std::thread::sleep(Duration::from_millis(20));
    }
    let users = credentials(&out);
    let m = "paper-2auv";
    let dr = format!("navstack/{m}/vehicle/auv2/dr");
    let rx = format!("navstack/{m}/acoustic/rx/auv2");
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (forged_by_intruder, forged_by_channel, observed, peeked) = rt.block_on(async {
        // No credentials, or a wrong password: no session.
        let stranger = tokio::time::timeout(
            Duration::from_secs(15),
            zenoh::open(client(&endpoint, None)).into_future(),
        )
        .await
        .expect("refused in time");
        assert!(
            stranger.is_err(),
            "a session without credentials was let in"
        );
        let wrong = tokio::time::timeout(
            Duration::from_secs(15),
            zenoh::open(client(
                &endpoint,
                Some(("localizer-auv1", "not-the-password")),
            ))
            .into_future(),
        )
        .await
        .expect("refused in time");
        assert!(wrong.is_err(), "a wrong password was let in");

        let login = |user: &str| client(&endpoint, Some((user, users[user].as_str())));
        let observer = zenoh::open(login("observer")).await.unwrap();
        let intruder = zenoh::open(login("localizer-auv1")).await.unwrap();
        // The channel's own credentials, stolen: the list lets them publish receptions, and the
        // receiving localizer's own checks are what stop those.
        let channel = zenoh::open(login("acoustic-channel-emulator"))
            .await
            .unwrap();
        let (_obs, observed) =
            counting_subscriber(&observer, &format!("navstack/{m}/truth/*")).await;
        // localizer-auv1 may not read the truth, nor everything (from a session of its own: a
        // session's subscribers also get what it publishes itself, without the router).
        let peeker = zenoh::open(login("localizer-auv1")).await.unwrap();
        let (_peek1, peeked_truth) =
            counting_subscriber(&peeker, &format!("navstack/{m}/truth/auv1")).await;
        let (_peek2, peeked_all) = counting_subscriber(&peeker, &format!("navstack/{m}/**")).await;
        // The observer may publish nothing.
        let mut forged_by_intruder = 0u64;
        let mut forged_by_channel = 0u64;
        let grant = format!("navstack/{m}/sim/@grant/localizer-auv2");
        let stop = format!("navstack/{m}/sim/stop");
        // Until the run ends: forge auv2's dead reckoning as localizer-auv1 (world-sim's key) and as the
        // observer, and its receptions as the channel.
        let ended = loop {
            let status = run.try_wait().unwrap();
            if status.is_some() {
                break status;
            }
            for key in [&dr, &grant, &stop] {
                intruder
                    .put(key, vec![wire::WIRE_VERSION, 1, 2, 3])
                    .await
                    .unwrap();
                observer
                    .put(key, vec![wire::WIRE_VERSION, 1, 2, 3])
                    .await
                    .unwrap();
                forged_by_intruder += 2;
            }
            channel
                .put(&rx, vec![wire::WIRE_VERSION, 1, 2, 3])
                .await
                .unwrap();
            forged_by_channel += 1;
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        assert!(ended.is_some());
        let peeked = peeked_truth.load(Ordering::Relaxed) + peeked_all.load(Ordering::Relaxed);
        (
            forged_by_intruder,
            forged_by_channel,
            observed.load(Ordering::Relaxed),
            peeked,
        )
    });
    let report = report_of(&run.wait_with_output().unwrap(), &out);
    let process = |name: &str| {
        report["processes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("no {name} in {report}"))
            .clone()
    };
    let auv2 = process("localizer-auv2");
    assert!(forged_by_intruder > 50 && forged_by_channel > 25);
    // What the list refused never reached the localizer: nothing on its dead reckoning was refused
    // (and none of it was taken: its error is the mission's usual).
    assert_eq!(auv2["rejected_by_key"].get(&dr), None, "{auv2}");
    // What it let through (the channel's stolen credentials) did reach it, and its own check refused
    // every one: the test can see a forgery arrive.
    let refused_rx = auv2["rejected_by_key"][&rx].as_u64().unwrap_or(0);
    assert!(
        refused_rx > 0 && refused_rx <= forged_by_channel,
        "{refused_rx} of {forged_by_channel}: {auv2}"
    );
    for p in report["processes"].as_array().unwrap() {
        if p["name"] != "localizer-auv2" {
            assert_eq!(p["rejected_inputs"], 0, "{p}");
        }
    }
    // The observer saw the truth; localizer-auv1's subscriptions to it and to everything saw nothing.
    assert!(observed > 10, "the observer saw {observed} truths");
    assert_eq!(peeked, 0, "localizer-auv1 read what it must not");
    for auv in report["auvs"].as_array().unwrap() {
        let rms = auv["true_error_m"]["rms"].as_f64().unwrap();
        assert!(rms < 10.0, "{auv}");
    }
}

/// `config/zenoh/` is what `navstack field-config` writes for the default mission, every file a Zenoh
/// configuration as it is; and a mission's field set-up gives each vehicle its own users only.
#[test]
fn config_zenoh_holds_what_field_config_writes_for_the_default_mission() {
    let dir = out_dir("field-config");
    let output = navstack(&["field-config", "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(output.status.success(), "{output:?}");
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/zenoh");
    let mut files = Vec::new();
    for vehicle in std::fs::read_dir(&dir).unwrap() {
        for file in std::fs::read_dir(vehicle.unwrap().path()).unwrap() {
            files.push(file.unwrap().path());
        }
    }
    files.sort();
    assert_eq!(files.len(), 10, "{files:?}");
    for file in &files {
        let relative = file.strip_prefix(&dir).unwrap();
        let ours = std::fs::read_to_string(file).unwrap();
        let theirs = std::fs::read_to_string(committed.join(relative)).unwrap_or_default();
        assert!(
            ours == theirs,
            "config/zenoh/{} is not what `navstack field-config` writes: run `navstack field-config --out config/zenoh`",
            relative.display()
        );
        zenoh::Config::from_file(file).unwrap_or_else(|e| panic!("{}: {e}", relative.display()));
    }
    let router = std::fs::read_to_string(committed.join("auv1/router.json5")).unwrap();
    assert!(router.contains("\"localizer-auv1\""));
    assert!(
        !router.contains("\"beacon-planner\""),
        "the beacon's planner is no user of auv1's bus"
    );
    // A mission that is not valid is refused, named.
    let bad = dir.join("bad.toml");
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/default.toml"))
            .unwrap()
            .replace("tau_s = 10.0", "tau_s = -1.0");
    std::fs::write(&bad, text).unwrap();
    let output = navstack(&["field-config", bad.to_str().unwrap(), "--out"])
        .arg(dir.join("bad"))
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    assert!(String::from_utf8_lossy(&output.stderr).contains("tau_s"));
}
