//! `navstack record`: an MCAP recording of a mission's bus from outside (a run's `--listen` endpoint,
//! a router, a vehicle's router in the field), in the same form as `navstack run`'s `run.mcap`.

use std::time::Duration;

use anyhow::Context;

use crate::cli::RecordArgs;

/// After the mission's stop, how long stragglers may still arrive.
const AFTER_STOP: Duration = Duration::from_millis(500);

pub fn run(args: &RecordArgs) -> anyhow::Result<()> {
    let bus = args.observer.bus();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let session = bus::session::open(&bus)
            .await
            .with_context(|| format!("reaching the bus at {:?}", args.observer.connect))?;
        // One subscriber, which also sees the mission's stop: a replay waiting for a subscriber
        // (`replay --wait`) starts on it, and nothing it sends can come before the recording.
        let recording = navstack::recording::Recording::start(
            &session,
            &[wire::keys::all(&args.observer.mission)],
            &args.out,
            None,
        )
        .await?;
        eprintln!(
            "navstack record: recording `{}` into {} until the mission stops, or Ctrl-C",
            wire::keys::all(&args.observer.mission),
            args.out.display()
        );
        let mut shutdown = bus::process::Shutdown::on_signals();
        tokio::select! {
            () = recording.stopped() => tokio::time::sleep(AFTER_STOP).await,
            () = shutdown.requested() => {}
        }
        let summary = recording.finish()?;
        eprintln!(
            "navstack record: {} sample(s) on {} key(s) ({} that did not decode, kept raw) in {} ({} bytes)",
            summary.samples,
            summary.keys,
            summary.undecodable,
            summary.path.display(),
            summary.bytes
        );
        let _ = session.close().await;
        Ok(())
    })
}
