//! `navstack replay FILE.mcap`: republishes a recording on its keys (DESIGN 5.7), byte for byte the
//! payloads and attachments that were recorded (its raw channels), in the order they were recorded, at
//! the recorded pace × `--speed` or as fast as the bus takes them (`--speed max`).
//!
//! With `--connect` it publishes through a router (a `navstack router`, never a live mission's: its
//! processes would refuse the replayed origins, and count them); without, it is a router itself on
//! `--listen`, for `navstack echo`, `record` or a viewer to connect to. `--wait` holds the replay until
//! something subscribes to one of its keys.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::Context;
use zenoh::qos::CongestionControl;

use crate::cli::{ReplayArgs, Speed};
use crate::missions::BadInput;
use navstack::recording;

/// How long `--wait` waits for a subscriber.
const WAIT_AT_MOST: Duration = Duration::from_secs(60);

pub fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    let bytes = std::fs::read(&args.recording)
        .with_context(|| format!("reading `{}`", args.recording.display()))?;
    let shown = args.recording.display().to_string();
    let samples = recording::raw_samples(&bytes).with_context(|| format!("reading `{shown}`"))?;
    if samples.is_empty() {
        return Err(BadInput(format!("`{shown}` holds no raw channel to replay")).into());
    }
    let bus = bus::session::BusArgs {
        connect: args.connect.clone(),
        listen: if args.connect.is_empty() {
            args.listen.clone()
        } else {
            Vec::new()
        },
        mode: if args.connect.is_empty() {
            bus::session::Mode::Router
        } else {
            bus::session::Mode::Client
        },
        zenoh_config: args.zenoh_config.clone(),
        multicast_scouting: false,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let session = bus::session::open(&bus).await.with_context(|| {
            if args.connect.is_empty() {
                format!("listening on {:?}", args.listen)
            } else {
                format!("reaching the bus at {:?}", args.connect)
            }
        })?;
        let mut publishers = BTreeMap::new();
        for (_, s) in &samples {
            if !publishers.contains_key(&s.key) {
                let publisher = session
                    .declare_publisher(s.key.clone())
                    .congestion_control(CongestionControl::Block)
                    .await
                    .map_err(|e| anyhow::anyhow!("declaring a publisher on `{}`: {e}", s.key))?;
                publishers.insert(s.key.clone(), publisher);
            }
        }
        let mut shutdown = bus::process::Shutdown::on_signals();
        if args.wait {
            eprintln!(
                "navstack replay: waiting for a subscriber to one of {} key(s)",
                publishers.len()
            );
            let deadline = tokio::time::Instant::now() + WAIT_AT_MOST;
            'wait: loop {
                for p in publishers.values() {
                    if p.matching_status().await.is_ok_and(|m| m.matching()) {
                        break 'wait;
                    }
                }
                if tokio::time::Instant::now() >= deadline {
                    anyhow::bail!(
                        "--wait: nothing subscribed to the recording's keys within {} s",
                        WAIT_AT_MOST.as_secs()
                    );
                }
                tokio::select! {
                    () = tokio::time::sleep(Duration::from_millis(20)) => {}
                    () = shutdown.requested() => return Ok(()),
                }
            }
        }
        let started = Instant::now();
        // The pace runs from the first message with a time of its own: one before it (that did not
        // decode, say) is logged at 0, which in a field recording (Unix times) is decades earlier.
        let first_ns = samples
            .iter()
            .find(|(_, s)| wire::peek_header(&s.payload).is_some())
            .map_or(samples[0].0, |(t, _)| *t);
        let start = tokio::time::Instant::now();
        let mut sent = 0u64;
        for (log_ns, sample) in &samples {
            if let Speed::Times(speed) = args.speed {
                let after = log_ns.saturating_sub(first_ns) as f64 / 1e9 / speed;
                let due = Duration::try_from_secs_f64(after)
                    .ok()
                    .and_then(|d| start.checked_add(d))
                    .with_context(|| {
                        format!(
                            "`{}`: {after} s into the replay is beyond any clock",
                            sample.key
                        )
                    })?;
                tokio::select! {
                    () = tokio::time::sleep_until(due) => {}
                    () = shutdown.requested() => break,
                }
            }
            let publisher = &publishers[&sample.key];
            let mut put = publisher.put(sample.payload.clone());
            if let Some(a) = &sample.attachment {
                put = put.attachment(a.clone());
            }
            put.await
                .map_err(|e| anyhow::anyhow!("publishing on `{}`: {e}", sample.key))?;
            sent += 1;
        }
        eprintln!(
            "navstack replay: {sent} of {} sample(s) on {} key(s) of `{shown}` in {:.2} s",
            samples.len(),
            publishers.len(),
            started.elapsed().as_secs_f64()
        );
        drop(publishers);
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
        Ok(())
    })
}
