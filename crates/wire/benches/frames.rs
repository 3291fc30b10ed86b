//! What authenticated frames cost (issue 9's target: checking a frame's tag under 1 µs): sealing and
//! opening a ping and a report, against decoding the same frame unsealed, measured in the same run.
//!
//! `cargo bench -p wire --bench frames`; `python3 scripts/bench_summary.py target/criterion` prints
//! the medians.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use wire::acoustic::{decode_frame, AcousticFrame, BeaconPing, ErrorReport};
use wire::auth::{FrameKey, Freshness};

fn frames(c: &mut Criterion) {
    let key = FrameKey::new(&[0x5a; wire::auth::KEY_BYTES]);
    let ping = wire::encode(&AcousticFrame::Ping(BeaconPing {
        beacon: 0,
        seq: 719,
        tx_time_us: 7_190_000_000,
        position_cm: [12_345, -6_789],
        velocity_cm_s: [150, -2],
    }));
    let report = wire::encode(&AcousticFrame::Report(ErrorReport {
        auv: 2,
        seq: 300,
        time_us: 3_000_000_000,
        position_cm: [-50_000, 96_000],
        minor_sigma_cm: 100,
        major_sigma_cm: 412,
        minor_axis_angle: 16_384,
    }));
    for (name, from, frame) in [("ping", 0u8, ping), ("report", 2u8, report)] {
        let sealed = key.seal(from, frame.clone());
        let mut group = c.benchmark_group(format!("frame_{name}"));
        group.bench_function("decode_unsealed", |b| {
            b.iter(|| wire::decode::<AcousticFrame>(black_box(&frame)).unwrap())
        });
        group.bench_function("seal", |b| {
            b.iter(|| key.seal(black_box(from), black_box(frame.clone())))
        });
        group.bench_function("check_tag", |b| {
            b.iter(|| key.open(black_box(from), black_box(&sealed)).unwrap().len())
        });
        group.bench_function("check_tag_decode_and_freshness", |b| {
            let mut freshness = Freshness::new(10_000_000_000);
            let mut seq = 0u16;
            b.iter(|| {
                let (frame, _) =
                    decode_frame(key.open(black_box(from), black_box(&sealed)).unwrap()).unwrap();
                seq = seq.wrapping_add(1);
                freshness.accept(from, seq, 0, 0).unwrap();
                frame
            })
        });
        group.finish();
    }
}

criterion_group!(benches, frames);
criterion_main!(benches);
