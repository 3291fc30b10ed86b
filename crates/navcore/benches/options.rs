//! What the planning options of DESIGN 5.10 cost: whole missions of both paper scenarios planned with
//! the paper's settings (the baseline, `paper`) and with each new option, in the same run.
//!
//! `CARGO_TARGET_DIR=... cargo bench -p navcore --bench options`; medians in
//! `<target>/criterion/<group>/<bench>/new/estimates.json`, each to be read against its group's `paper`.

use criterion::{criterion_group, criterion_main, Criterion};
use navcore::mission::Mission;
use navcore::options::{ErrorModel, Objective, PlanningOptions};
use navcore::plan::{plan_mission, SearchMethod};
use std::hint::black_box;
use std::time::Duration;

fn mission(text: &str, strategy: &str, actions: usize, speed: f64) -> Mission {
    let mut m = Mission::parse(text, "bench").expect("a valid mission");
    m.planner.strategy = strategy.parse().expect("a valid strategy");
    m.planner.actions = actions;
    m.beacon.speed_mps = speed;
    m
}

fn options(c: &mut Criterion) {
    let cases = [
        (
            "options_la4_a3_1auv",
            mission(
                include_str!("../../../config/paper-1auv.toml"),
                "la4",
                3,
                1.5,
            ),
        ),
        (
            "options_la4_a3_2auv",
            mission(
                include_str!("../../../config/paper-2auv.toml"),
                "la4",
                3,
                1.5,
            ),
        ),
    ];
    let configs = [
        ("paper", PlanningOptions::default()),
        (
            "covariance",
            PlanningOptions {
                model: ErrorModel::Covariance,
                ..Default::default()
            },
        ),
        (
            "ellipse_k16",
            PlanningOptions {
                cost_to_go_steps: 16,
                ..Default::default()
            },
        ),
        (
            "covariance_k16",
            PlanningOptions {
                model: ErrorModel::Covariance,
                cost_to_go_steps: 16,
                ..Default::default()
            },
        ),
        (
            "covariance_max_k16",
            PlanningOptions {
                model: ErrorModel::Covariance,
                objective: Objective::Max,
                cost_to_go_steps: 16,
                ..Default::default()
            },
        ),
    ];
    for (name, m) in cases {
        let mut group = c.benchmark_group(name);
        group
            .sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3));
        for (label, o) in &configs {
            let scenario = m.scenario().with_options(o.clone());
            group.bench_function(*label, |b| {
                b.iter(|| {
                    black_box(plan_mission(
                        &scenario,
                        m.planner.strategy,
                        m.beacon_start(),
                        &m.initial_ellipses(),
                        SearchMethod::BranchAndBound,
                    ))
                })
            });
        }
        group.finish();
    }
}

criterion_group!(benches, options);
criterion_main!(benches);
