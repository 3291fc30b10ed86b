//! Observers never hold the simulation back (issue 8): a subscriber outside the mission that is slow
//! on every sample gets fewer samples, told how many it missed, while the members' lockstep run keeps
//! its pace and its numbers. The subscriber here is a real Zenoh session of the test process whose
//! callback sleeps 5 ms per sample, blocking Zenoh's own receiving thread: the worst a third-party tool
//! can do.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{free_port, navstack, TestDir};

fn out_dir(name: &str) -> TestDir {
    TestDir::new(&format!("observers-{name}"))
}

/// Per (key, sender, incarnation): first and last origin sequence number seen, and how many samples.
#[derive(Default)]
struct Seen {
    streams: BTreeMap<(String, String, u64), (u64, u64, u64)>,
}

impl Seen {
    fn total(&self) -> u64 {
        self.streams.values().map(|s| s.2).sum()
    }
    /// Samples between the first and last seen of each stream that never arrived.
    fn missed(&self) -> u64 {
        self.streams
            .values()
            .map(|(first, last, n)| (last - first + 1).saturating_sub(*n))
            .sum()
    }
}

fn run(out: &Path, listen: Option<&str>) -> (Value, f64) {
    let mut c = navstack(&["run", "--out", out.to_str().unwrap(), "--json"]);
    c.stdout(Stdio::piped()).stderr(Stdio::piped());
    if let Some(l) = listen {
        c.args(["--listen", l]);
    }
    let t0 = Instant::now();
    let output = c.output().expect("navstack runs");
    let wall = t0.elapsed().as_secs_f64();
    assert!(
        output.status.success(),
        "navstack run failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    (
        serde_json::from_slice(&output.stdout).expect("report JSON"),
        wall,
    )
}

/// Opens a client of the router at `endpoint` (retrying until the run's router is up) and counts what
/// it gets on the mission's keys, sleeping `delay` in Zenoh's callback for every sample.
async fn observer(
    endpoint: &str,
    delay: Duration,
) -> (
    zenoh::Session,
    zenoh::pubsub::Subscriber<()>,
    Arc<Mutex<Seen>>,
) {
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", r#""client""#.to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("connect/endpoints", format!(r#"["{endpoint}"]"#)),
        ("connect/timeout_ms", "-1".to_owned()),
        (
            "connect/retry",
            "{ period_init_ms: 10, period_max_ms: 20, period_increase_factor: 1 }".to_owned(),
        ),
    ] {
        config.insert_json5(k, &v).unwrap();
    }
    let session = tokio::time::timeout(Duration::from_secs(30), zenoh::open(config))
        .await
        .expect("the observer reaches the run's router in time")
        .expect("a session");
    let seen = Arc::new(Mutex::new(Seen::default()));
    let sink = seen.clone();
    let subscriber = session
        .declare_subscriber("navstack/default/**")
        .callback(move |sample| {
            if !delay.is_zero() {
                std::thread::sleep(delay);
            }
            let Some(origin) = sample
                .attachment()
                .and_then(|a| wire::decode::<wire::origin::Origin>(&a.to_bytes()).ok())
            else {
                return;
            };
            let mut seen = sink.lock().unwrap();
            let s = seen
                .streams
                .entry((
                    sample.key_expr().to_string(),
                    origin.sender,
                    origin.incarnation,
                ))
                .or_insert((origin.seq, origin.seq, 0));
            s.0 = s.0.min(origin.seq);
            s.1 = s.1.max(origin.seq);
            s.2 += 1;
        })
        .await
        .expect("a subscriber");
    (session, subscriber, seen)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_subscriber_slow_on_every_sample_gets_less_but_the_run_keeps_its_pace_and_numbers() {
    let (plain, plain_wall) = run(&out_dir("plain"), None);

    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let out = out_dir("observed");
    let navstack = {
        let out = out.to_path_buf();
        let endpoint = endpoint.clone();
        tokio::task::spawn_blocking(move || run(&out, Some(&endpoint)))
    };
    // Both before the run's processes start (they take a few hundred ms to): the fast one sees
    // everything, and the slow one would too if the run waited for it.
    let fast = observer(&endpoint, Duration::ZERO).await;
    let slow = observer(&endpoint, Duration::from_millis(5)).await;
    let (observed, observed_wall) = tokio::time::timeout(Duration::from_secs(120), navstack)
        .await
        .expect("the observed run ends in time")
        .unwrap();
    let count = |seen: &Arc<Mutex<Seen>>| {
        let seen = seen.lock().unwrap();
        (seen.total(), seen.missed())
    };
    let ((fast_total, fast_missed), (slow_total, slow_missed)) = (count(&fast.2), count(&slow.2));
    let fast_saw_the_end = fast
        .2
        .lock()
        .unwrap()
        .streams
        .keys()
        .any(|(key, _, _)| key == "navstack/default/sim/stop");
    eprintln!(
        "run alone {plain_wall:.2} s, observed {observed_wall:.2} s; fast observer {fast_total} \
         samples ({fast_missed} missed), slow {slow_total} ({slow_missed} missed)"
    );
    assert_eq!(
        observed["digest"], plain["digest"],
        "observers change nothing of the run"
    );
    assert!(
        fast_saw_the_end && fast_total > 500,
        "the fast observer saw the run to its end: {fast_total} samples"
    );
    // 5 ms a sample is 200 samples a second, and the run has thousands in a few seconds: if it had
    // waited for the slow observer, that one would have got as many as the fast one.
    assert!(
        slow_total < fast_total * 3 / 4,
        "the slow observer got {slow_total} samples of {fast_total}: the run waited for it"
    );
}
