//! The planner's hot loop, measured against the exhaustive search in the same run.
//!
//! `CARGO_TARGET_DIR=... cargo bench -p navcore --bench planner`; `python3 scripts/bench_summary.py
//! <target>/criterion` then prints each median and its ratio to the group's `exhaustive` baseline.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use navcore::mission::Mission;
use navcore::plan::{plan_mission, SearchMethod};
use navcore::planner::{decide_exhaustive, Planner};
use std::hint::black_box;

fn mission(text: &str, strategy: &str, actions: usize, speed: f64) -> Mission {
    let mut m = Mission::parse(text, "bench").expect("a valid mission");
    m.planner.strategy = strategy.parse().expect("a valid strategy");
    m.planner.actions = actions;
    m.beacon.speed_mps = speed;
    m
}

fn one_thread() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a thread pool")
}

fn full_missions(c: &mut Criterion) {
    // (group, mission, whether to run the exhaustive baseline: LA-8 A = 5 would take minutes).
    let cases = [
        (
            "mission_la4_a3_1auv",
            mission(
                include_str!("../../../config/paper-1auv.toml"),
                "la4",
                3,
                1.5,
            ),
            true,
        ),
        (
            "mission_la5_a5_2auv",
            mission(
                include_str!("../../../config/paper-2auv.toml"),
                "la5",
                5,
                2.0,
            ),
            true,
        ),
        (
            "mission_la8_a5_2auv",
            mission(
                include_str!("../../../config/paper-2auv.toml"),
                "la8",
                5,
                2.0,
            ),
            false,
        ),
    ];
    for (name, m, exhaustive) in cases {
        let scenario = m.scenario();
        let mut group = c.benchmark_group(name);
        group.sample_size(10);
        let run = |method| {
            plan_mission(
                &scenario,
                m.planner.strategy,
                m.beacon_start(),
                &m.initial_ellipses(),
                method,
            )
        };
        group.bench_function("branch_and_bound", |b| {
            b.iter(|| black_box(run(SearchMethod::BranchAndBound)))
        });
        let pool = one_thread();
        group.bench_function("branch_and_bound_1_thread", |b| {
            b.iter(|| pool.install(|| black_box(run(SearchMethod::BranchAndBound))))
        });
        if exhaustive {
            group.bench_function("exhaustive", |b| {
                b.iter(|| black_box(run(SearchMethod::Exhaustive)))
            });
        }
        group.finish();
    }
}

/// One online decision at LA-5, A = 5, two AUVs, mid-mission, from the state and principal variation
/// the planner had there.
fn single_decision(c: &mut Criterion) {
    let m = mission(
        include_str!("../../../config/paper-2auv.toml"),
        "la5",
        5,
        2.0,
    );
    let scenario = m.scenario();
    let t = 360;
    let plan = plan_mission(
        &scenario,
        m.planner.strategy,
        m.beacon_start(),
        &m.initial_ellipses(),
        SearchMethod::BranchAndBound,
    );
    let mut warmed = Planner::new(&scenario, m.planner.strategy);
    for s in 0..t {
        warmed.decide(&scenario, s, &plan.beacon[s], plan.ellipses_at(s));
    }
    let (beacon, ellipses) = (plan.beacon[t], plan.ellipses_at(t).to_vec());
    let mut group = c.benchmark_group("decision_la5_a5_2auv");
    group.bench_function("branch_and_bound", |b| {
        b.iter_batched_ref(
            || warmed.clone(),
            |p| black_box(p.decide(&scenario, t, &beacon, &ellipses)),
            BatchSize::SmallInput,
        )
    });
    let pool = one_thread();
    let warmed_1 = pool.install(|| {
        let mut p = Planner::new(&scenario, m.planner.strategy);
        for s in 0..t {
            p.decide(&scenario, s, &plan.beacon[s], plan.ellipses_at(s));
        }
        p
    });
    group.bench_function("branch_and_bound_1_thread", |b| {
        b.iter_batched_ref(
            || warmed_1.clone(),
            |p| black_box(p.decide(&scenario, t, &beacon, &ellipses)),
            BatchSize::SmallInput,
        )
    });
    group.bench_function("exhaustive", |b| {
        b.iter(|| {
            black_box(decide_exhaustive(
                &scenario,
                m.planner.strategy,
                t,
                &beacon,
                &ellipses,
            ))
        })
    });
    group.finish();
}

criterion_group!(benches, full_missions, single_decision);
criterion_main!(benches);
