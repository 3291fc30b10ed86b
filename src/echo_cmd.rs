//! `navstack echo`: a mission's messages as they pass, decoded, one JSON object a line (DESIGN 5.7).
//!
//! Zenoh hands each sample to a callback on its own thread; the callback only queues it (bounded, so a
//! stalled stdout cannot eat the memory), and the main task decodes and prints. Nothing the echo does
//! slows the mission: the router forwards to it best-effort (`bus::session::OBSERVERS_BEST_EFFORT`).
//! What it did not get, it says: each line's `missed_before` (a gap in its stream's origin sequence
//! numbers), and a summary on stderr at the end, with what its own queue had to drop.

use std::io::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::Context;
use zenoh::sample::Sample;

use crate::cli::EchoArgs;
use crate::missions::BadInput;

/// Samples queued between Zenoh's callback and the printer; past it, the echo drops and counts.
const QUEUE: usize = 65_536;

/// The key expression to subscribe to: `key` as given if it is absolute (`navstack/…`), under the
/// mission's root if it is relative, everything of the mission if there is none.
pub fn key_expr(key: Option<&str>, mission: &str) -> Result<String, BadInput> {
    let key = match key {
        None => wire::keys::all(mission),
        Some(k) if k.starts_with("navstack/") => k.to_owned(),
        Some(k) => format!(
            "{}/{}",
            wire::keys::root(mission),
            k.trim_start_matches('/')
        ),
    };
    zenoh::key_expr::KeyExpr::try_from(key.clone())
        .map_err(|e| BadInput(format!("`{key}` is not a Zenoh key expression: {e}")))?;
    Ok(key)
}

pub fn run(args: &EchoArgs) -> anyhow::Result<()> {
    let key = key_expr(args.key.as_deref(), &args.observer.mission)?;
    if args.count == Some(0) {
        return Ok(());
    }
    let bus = args.observer.bus();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let session = bus::session::open(&bus)
            .await
            .with_context(|| format!("reaching the bus at {:?}", args.observer.connect))?;
        let (tx, mut rx) = tokio::sync::mpsc::channel::<Sample>(QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let overflow = dropped.clone();
        let _subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                if tx.try_send(sample).is_err() {
                    overflow.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to `{key}`: {e}"))?;
        let mut shutdown = bus::process::Shutdown::on_signals();
        let mut tally = wire::json::Tally::default();
        let mut out = std::io::BufWriter::new(std::io::stdout().lock());
        let mut printed = 0u64;
        let mut pipe_closed = false;
        'outer: loop {
            let sample = tokio::select! {
                s = rx.recv() => s,
                () = shutdown.requested() => None,
            };
            let Some(mut sample) = sample else { break };
            // Print what is queued, then flush: one write per burst, and nothing held back when quiet.
            loop {
                let line = line_of(&sample, &mut tally);
                if let Err(e) = serde_json::to_writer(&mut out, &line)
                    .map_err(std::io::Error::from)
                    .and_then(|()| out.write_all(b"\n"))
                {
                    pipe_closed = e.kind() == std::io::ErrorKind::BrokenPipe;
                    if pipe_closed {
                        break 'outer;
                    }
                    return Err(e).context("writing to stdout");
                }
                printed += 1;
                if args.count.is_some_and(|n| printed >= n) {
                    break 'outer;
                }
                match rx.try_recv() {
                    Ok(next) => sample = next,
                    Err(_) => break,
                }
            }
            if let Err(e) = out.flush() {
                pipe_closed = e.kind() == std::io::ErrorKind::BrokenPipe;
                if pipe_closed {
                    break;
                }
                return Err(e).context("writing to stdout");
            }
        }
        if !pipe_closed {
            let _ = out.flush();
        }
        summarise(&tally, dropped.load(Ordering::Relaxed), &key);
        drop(_subscriber);
        let _ = session.close().await;
        Ok(())
    })
}

fn line_of(sample: &Sample, tally: &mut wire::json::Tally) -> wire::json::Line {
    let payload = sample.payload().to_bytes();
    let attachment = sample.attachment().map(|a| a.to_bytes());
    wire::json::Line::of(
        sample.key_expr().as_str(),
        &payload,
        attachment.as_deref(),
        tally,
    )
}

/// What the echo saw and what it missed, on stderr.
fn summarise(tally: &wire::json::Tally, dropped: u64, key: &str) {
    let mut text = format!(
        "navstack echo: {} message(s) on `{key}` from {} stream(s)",
        tally.received,
        tally.streams()
    );
    let missed = tally.missed();
    if missed > 0 {
        text += &format!(
            "; {missed} missed (gaps in the origins' sequence numbers; the bus drops what a slow \
             subscriber cannot take rather than slow the mission)"
        );
        for (key, sender, n) in tally.gaps().iter().take(8) {
            text += &format!("\n  {n} missed on {key} from {sender}");
        }
    }
    if tally.duplicates > 0 {
        text += &format!("; {} sent again", tally.duplicates);
    }
    if dropped > 0 {
        text += &format!("; {dropped} dropped by the echo itself (stdout could not keep up)");
    }
    eprintln!("{text}");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_relative_key_is_under_the_mission_and_an_absolute_one_is_kept() {
        assert_eq!(key_expr(None, "m").unwrap(), "navstack/m/**");
        assert_eq!(
            key_expr(Some("auv/*/estimate"), "m").unwrap(),
            "navstack/m/auv/*/estimate"
        );
        assert_eq!(
            key_expr(Some("navstack/other/truth/*"), "m").unwrap(),
            "navstack/other/truth/*"
        );
        let e = key_expr(Some("auv//estimate"), "m").unwrap_err();
        assert!(e.0.contains("navstack/m/auv//estimate"), "{e}");
    }
}
