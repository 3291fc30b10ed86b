//! What recording costs (issue 8's target: `run.mcap` slows a lockstep run by at most 10 %): the
//! recording's own work, per sample, on the default mission's samples, taken apart: decoding to JSON,
//! the scene, and the whole writer (JSON and raw channels, zstd).
//!
//! `cargo bench --bench recording`. The samples come from a `navstack run` of the default mission; each
//! figure is the median of repeated passes over all of them.

use std::process::Command;
use std::time::Instant;

const NAVSTACK: &str = env!("CARGO_BIN_EXE_navstack");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

fn time(passes: usize, mut f: impl FnMut()) -> f64 {
    let mut times = Vec::new();
    for _ in 0..passes {
        let t0 = Instant::now();
        f();
        times.push(t0.elapsed().as_secs_f64());
    }
    median(times)
}

fn main() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let status = Command::new(NAVSTACK)
        .args(["run", "--out"])
        .arg(dir.path())
        .current_dir(ROOT)
        .output()
        .expect("navstack runs");
    assert!(status.status.success(), "navstack run failed");
    let bytes = std::fs::read(dir.path().join("run.mcap")).expect("run.mcap");
    let samples: Vec<_> = navstack::recording::raw_samples(&bytes)
        .expect("the recording reads")
        .into_iter()
        .map(|(_, s)| s)
        .collect();
    let n = samples.len() as f64;
    let passes = 11;

    let decode = time(passes, || {
        for s in &samples {
            std::hint::black_box(wire::json::decode_json(&s.key, &s.payload).ok());
        }
    });
    let decoded: Vec<_> = samples
        .iter()
        .map(|s| wire::json::decode_json(&s.key, &s.payload).ok())
        .collect();
    let to_text = time(passes, || {
        for d in decoded.iter().flatten() {
            std::hint::black_box(serde_json::to_vec(&d.json).expect("JSON"));
        }
    });
    let scene = time(passes, || {
        let mut scene = navstack::scene::Scene::default();
        for (s, d) in samples.iter().zip(&decoded) {
            let Some(d) = d else { continue };
            let Some(key) =
                wire::json::mission_of(&s.key).and_then(|m| wire::keys::parse(m, &s.key))
            else {
                continue;
            };
            if let Some((_, u)) = scene.on_message(&key, &d.json) {
                std::hint::black_box(serde_json::to_vec(&u).expect("JSON"));
            }
        }
    });
    let whole = time(passes, || {
        let mut w =
            navstack::recording::Writer::new(std::io::Cursor::new(Vec::new())).expect("a writer");
        for s in &samples {
            w.write(s).expect("written");
        }
        std::hint::black_box(w.finish().expect("finished"));
    });
    println!(
        "{} samples of the default mission; median of {passes} passes",
        samples.len()
    );
    println!("| part | per pass | per sample | share of the writer |");
    println!("|---|---|---|---|");
    for (name, t) in [
        ("decode to JSON values", decode),
        ("JSON values to text", to_text),
        ("scene updates (built and to text)", scene),
        ("whole writer (JSON, raw, scene, zstd)", whole),
    ] {
        println!(
            "| {name} | {:.1} ms | {:.2} µs | {:.0} % |",
            t * 1e3,
            t / n * 1e6,
            100.0 * t / whole
        );
    }
}
