//! Times one whole-mission plan and counts the nodes it expands, for profiling the planner:
//! `cargo run --release -p navcore --example plan_timing -- <1auv|2auv> <strategy> <A> <speed> [threads] [repeats]`.
//! Prints the wall time of each repeat, the nodes expanded and the plan's total cost (to compare runs).

use navcore::mission::Mission;
use navcore::plan::{plan_mission, SearchMethod};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let text = match args.first().map(String::as_str) {
        Some("1auv") => include_str!("../../../config/paper-1auv.toml"),
        _ => include_str!("../../../config/paper-2auv.toml"),
    };
    let mut m = Mission::parse(text, "timing").expect("a valid mission");
    m.planner.strategy = args
        .get(1)
        .map_or("la5", String::as_str)
        .parse()
        .expect("a strategy");
    m.planner.actions = args.get(2).map_or(5, |a| a.parse().expect("A"));
    m.beacon.speed_mps = args.get(3).map_or(2.0, |a| a.parse().expect("a speed"));
    let threads: usize = args.get(4).map_or(0, |a| a.parse().expect("threads"));
    let repeats: usize = args.get(5).map_or(1, |a| a.parse().expect("repeats"));
    let exhaustive = std::env::var_os("EXHAUSTIVE").is_some();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a pool");
    let scenario = m.scenario();
    for _ in 0..repeats {
        let start = Instant::now();
        let plan = pool.install(|| {
            plan_mission(
                &scenario,
                m.planner.strategy,
                m.beacon_start(),
                &m.initial_ellipses(),
                if exhaustive {
                    SearchMethod::Exhaustive
                } else {
                    SearchMethod::BranchAndBound
                },
            )
        });
        let turns: Vec<usize> = plan.decisions.iter().map(|d| d.turn_index).collect();
        let digest = turns
            .iter()
            .fold(0u64, |h, &i| h.wrapping_mul(31).wrapping_add(i as u64));
        println!(
            "{:.4} s, {} nodes, cost {:.6e}, decisions digest {digest:x}",
            start.elapsed().as_secs_f64(),
            plan.nodes_expanded,
            plan.total_cost_m2()
        );
    }
}
