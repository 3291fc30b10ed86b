use navcore::mission::Mission;
use navcore::plan::{plan_mission, SearchMethod};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let text = std::fs::read_to_string(&args[1]).unwrap();
    let mut m = Mission::parse(&text, "x").unwrap();
    m.planner.strategy = args[2].parse().unwrap();
    m.planner.actions = args[3].parse().unwrap();
    m.beacon.speed_mps = args[4].parse().unwrap();
    if let Ok(h) = std::env::var("HEADING") {
        m.beacon.heading_rad = h.parse().unwrap();
    }
    if let Ok(h) = std::env::var("STARTX") {
        m.beacon.start_m.x = h.parse().unwrap();
    }
    let method = if args.get(5).map(|s| s == "ex").unwrap_or(false) {
        SearchMethod::Exhaustive
    } else {
        SearchMethod::BranchAndBound
    };
    let scn = m.scenario();
    let t0 = std::time::Instant::now();
    let p = plan_mission(
        &scn,
        m.planner.strategy,
        m.beacon_start(),
        &m.initial_ellipses(),
        method,
    );
    let dt = t0.elapsed();
    for j in 0..m.auvs.len() {
        let s = p.error_stats(j);
        print!("rms {:.2} max {:.2}  ", s.rms_m, s.max_m);
    }
    if std::env::var("DUMP").is_ok() {
        for t in (0..=scn.steps()).step_by(30) {
            let b = p.beacon[t];
            let a = scn.auv_positions_at(t);
            print!("t{t} B({:.0},{:.0}) ", b.position_m.x, b.position_m.y);
            for (j, e) in p.ellipses_at(t).iter().enumerate() {
                print!(
                    "A({:.0},{:.0}) r{:.0} e{:.2} ",
                    a[j].x,
                    a[j].y,
                    p.ranges_m[t * scn.n_auvs() + j],
                    e.error_m()
                );
            }
            println!();
        }
    }
    let d = p.distance_stats();
    println!(
        "d {:.1} {:.1} {:.1} cost {:.3} nodes {} time {:?}",
        d.min_m,
        d.mean_m,
        d.max_m,
        p.total_cost_m2(),
        p.nodes_expanded,
        dt
    );
}
#[allow(dead_code)]
fn dump() {}
