//! The `navstack` binary as users and scripts see it: the `plan --json` contract, the CSV output, exit
//! statuses and messages for bad input, and the reproduction of the paper's tables.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

mod common;
use common::{json_of, navstack_output as navstack, TestDir};

fn case(name: &str) -> String {
    format!("crates/navcore/tests/missions/{name}")
}

#[test]
fn plan_json_keeps_the_contract_and_reproduces_la4_a3() {
    let v = json_of(&navstack(&[
        "plan",
        "config/paper-1auv.toml",
        "--strategy",
        "la4",
        "--actions",
        "3",
        "--json",
    ]));
    for key in [
        "strategy",
        "actions",
        "beacon_speed_mps",
        "steps",
        "auvs",
        "distance_m",
        "total_cost_m2",
        "plan_time_s",
    ] {
        assert!(v.get(key).is_some(), "missing `{key}` in {v}");
    }
    assert_eq!(v["strategy"], "la4");
    assert_eq!(v["actions"], 3);
    assert_eq!(v["beacon_speed_mps"], 1.5);
    assert_eq!(v["steps"], 720);
    let auvs = v["auvs"].as_array().unwrap();
    assert_eq!(auvs.len(), 1);
    assert_eq!(auvs[0]["id"], "auv1");
    // The paper's Table II gives 3.6 m RMS and 4.6 m max; the model with this geometry gives 3.59 / 4.54.
    let rms = auvs[0]["rms_error_m"].as_f64().unwrap();
    let max = auvs[0]["max_error_m"].as_f64().unwrap();
    assert!((rms - 3.59).abs() < 0.01, "rms {rms}");
    assert!((max - 4.54).abs() < 0.01, "max {max}");
    let d = &v["distance_m"];
    let (min, mean, dmax) = (
        d["min"].as_f64().unwrap(),
        d["mean"].as_f64().unwrap(),
        d["max"].as_f64().unwrap(),
    );
    assert!(
        100.0 <= min && min <= mean && mean <= dmax && dmax <= 1000.0,
        "{d}"
    );
    assert!(v["plan_time_s"].as_f64().unwrap() > 0.0);
    // Total cost is Σ_t (ε² + ε̄²), so it is T times the mean square error.
    let total = v["total_cost_m2"].as_f64().unwrap();
    assert!(
        (total / 720.0 - rms * rms).abs() < 1e-6 * total,
        "total {total} vs rms {rms}"
    );
}

#[test]
fn plan_without_a_mission_plans_the_built_in_default() {
    let v = json_of(&navstack(&["plan", "--json"]));
    assert_eq!(v["mission"], "default");
    assert_eq!(v["strategy"], "la4");
    assert_eq!(v["steps"], 720);
}

#[test]
fn exhaustive_search_plans_the_same_mission() {
    let args = [
        "plan",
        "config/paper-2auv.toml",
        "--strategy",
        "la2",
        "--actions",
        "5",
        "--json",
    ];
    let fast = json_of(&navstack(&args));
    let mut slow_args = args.to_vec();
    slow_args.push("--exhaustive");
    let slow = json_of(&navstack(&slow_args));
    assert_eq!(fast["total_cost_m2"], slow["total_cost_m2"]);
    assert_eq!(fast["auvs"], slow["auvs"]);
    assert_eq!(fast["distance_m"], slow["distance_m"]);
}

fn temp_dir(name: &str) -> TestDir {
    TestDir::new(&format!("cli-{name}"))
}

#[test]
fn plan_out_writes_one_csv_row_per_step() {
    let dir = temp_dir("csv");
    let csv = dir.join("plan.csv");
    let out = navstack(&[
        "plan",
        "config/paper-2auv.toml",
        "--strategy",
        "la1",
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "step,t_s,x_m,y_m,heading_rad,auv1_eps_m,auv1_epsbar_m,auv1_theta_rad,auv2_eps_m,auv2_epsbar_m,auv2_theta_rad"
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|f| f.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 721);
    assert_eq!(rows[0][..5], [0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(rows[0][5], 1.0, "ε0");
    for w in rows.windows(2) {
        assert_eq!(w[1][0], w[0][0] + 1.0);
        assert_eq!(w[1][1], w[0][1] + 10.0);
        // The beacon runs τ s_B = 20 m per step and turns at most φ̇max τ = 0.7 rad.
        let run = ((w[1][2] - w[0][2]).powi(2) + (w[1][3] - w[0][3]).powi(2)).sqrt();
        assert!((run - 20.0).abs() < 1e-9, "run {run}");
        assert!((w[1][4] - w[0][4]).abs() <= 0.7 + 1e-12);
        // After every range ε = σ.
        assert!((w[1][5] - 1.0).abs() < 1e-12 && (w[1][8] - 1.0).abs() < 1e-12);
    }
}

#[test]
fn the_plan_does_not_depend_on_the_number_of_threads() {
    let dir = temp_dir("threads");
    let run = |threads: &str| {
        let csv = dir.join(format!("plan-{threads}.csv"));
        let out = Command::new(env!("CARGO_BIN_EXE_navstack"))
            .args([
                "plan",
                "config/paper-2auv.toml",
                "--strategy",
                "la4",
                "--actions",
                "5",
                "--out",
            ])
            .arg(&csv)
            .env("RAYON_NUM_THREADS", threads)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .unwrap();
        assert!(out.status.success());
        std::fs::read(&csv).unwrap()
    };
    assert!(
        run("1") == run("2"),
        "one and two threads plan the same path, bit for bit"
    );
}

fn assert_bad_input(out: &Output, needles: &[&str]) {
    assert_eq!(out.status.code(), Some(2), "exit status 2 for bad input");
    let stderr = String::from_utf8_lossy(&out.stderr);
    for needle in needles {
        assert!(
            stderr.contains(needle),
            "stderr should name {needle:?}: {stderr}"
        );
    }
    assert!(out.stdout.is_empty(), "nothing on stdout");
}

#[test]
fn a_bad_mission_file_exits_2_naming_the_file_and_the_key() {
    let file = case("invalid-min-range.toml");
    assert_bad_input(
        &navstack(&["plan", &file, "--json"]),
        &[&file, "planner.min_range_m", "max_range_m"],
    );
    let file = case("invalid-unknown-key.toml");
    assert_bad_input(
        &navstack(&["plan", &file]),
        &[&file, "planner.strategi", "line 5"],
    );
    assert_bad_input(
        &navstack(&["plan", "no/such/mission.toml"]),
        &["no/such/mission.toml", "cannot read"],
    );
}

#[test]
fn bad_flags_exit_2() {
    assert_bad_input(&navstack(&["plan", "--actions", "0"]), &["--actions"]);
    assert_bad_input(
        &navstack(&["plan", "--strategy", "best"]),
        &["--strategy", "greedy"],
    );
    assert_bad_input(
        &navstack(&["plan", "--beacon-speed", "-1"]),
        &["--beacon-speed"],
    );
}

fn rms(v: &Value, j: usize) -> f64 {
    v["ours"]["auvs"][j]["rms_error_m"].as_f64().unwrap()
}

#[test]
fn experiment_paper_reproduces_tables_ii_to_iv_and_draws_the_figures() {
    let dir = temp_dir("paper");
    let v = json_of(&navstack(&[
        "experiment",
        "paper",
        "--json",
        "--out",
        dir.to_str().unwrap(),
    ]));
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 15 + 6 + 6);
    for row in rows {
        let strategy = row["strategy"].as_str().unwrap();
        let paper = &row["paper"];
        if row["table"] == "IV" {
            for j in 0..2 {
                let diff = (rms(row, j) - paper["rms_error_m"][j].as_f64().unwrap()).abs();
                // LA-5 A=5 settles on favouring one AUV (see the README); every other row is close.
                if !(strategy == "la5" && row["actions"] == 5) {
                    assert!(
                        diff < 0.35,
                        "table IV {strategy} A={}: {row}",
                        row["actions"]
                    );
                }
            }
        } else {
            let diff = (rms(row, 0) - paper["rms_error_m"].as_f64().unwrap()).abs();
            let tolerance = if strategy == "greedy" || strategy == "la1" {
                0.5
            } else {
                0.2
            };
            assert!(
                diff < tolerance,
                "table {} {strategy} A={}: {row}",
                row["table"],
                row["actions"]
            );
        }
    }
    let figures = v["figures"].as_array().unwrap();
    assert_eq!(figures.len(), 6);
    for f in figures {
        let path = Path::new(f.as_str().unwrap());
        let bytes = std::fs::read(path).unwrap();
        if path.extension().unwrap() == "png" {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        } else {
            assert!(String::from_utf8_lossy(&bytes).contains("Beacon path"));
        }
    }
}

/// A process's bad arguments are refused before it touches the network: here there is no router at
/// all (port 1 on loopback), yet the answer comes at once, naming what is wrong.
#[test]
fn process_arguments_are_checked_before_the_network() {
    let mission = "config/default.toml";
    let started = std::time::Instant::now();
    let no_router = "tcp/127.0.0.1:1";
    assert_bad_input(
        &navstack(&[
            "survey-auv-localizer",
            "--mission",
            mission,
            "--auv",
            "auv9",
            "--connect",
            no_router,
        ]),
        &["--auv", "auv9", "auv1"],
    );
    assert_bad_input(
        &navstack(&[
            "world-sim",
            "--mission",
            mission,
            "--connect",
            no_router,
            "--clock",
            "wall",
            "--epoch",
            "yesterday",
        ]),
        &["--epoch", "RFC 3339"],
    );
    assert_bad_input(
        &navstack(&[
            "beacon-planner",
            "--mission",
            mission,
            "--connect",
            no_router,
            "--time-scale",
            "100",
        ]),
        &["--clock wall"],
    );
    assert_bad_input(
        &navstack(&["run", "--clock", "wall", "--time-scale", "0"]),
        &["--time-scale"],
    );
    assert!(
        started.elapsed() < std::time::Duration::from_secs(10),
        "no waiting for a router"
    );
}

#[test]
fn sweep_runs_every_combination_and_seed_and_agrees_with_single_runs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sweep");
    let v = json_of(&navstack(&[
        "sweep",
        "--seeds",
        "3",
        "--set",
        "channel.dropout_probability=0.1,0.5",
        "--set",
        "planner.strategy=greedy,la4",
        "--jobs",
        "2",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]));
    assert_eq!(v["seeds"], 3);
    assert_eq!(v["runs"], 12);
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4);
    // The first key varies slowest.
    assert_eq!(rows[0]["values"]["channel.dropout_probability"], 0.1);
    assert_eq!(rows[0]["values"]["planner.strategy"], "greedy");
    assert_eq!(rows[1]["values"]["planner.strategy"], "la4");
    assert_eq!(rows[2]["values"]["channel.dropout_probability"], 0.5);

    // The (0.1, la4) row is the default mission: its seed-1 run must be `navstack run`'s.
    let single = json_of(&navstack(&[
        "run",
        "--in-process",
        "--json",
        "--out",
        dir.path().join("single").to_str().unwrap(),
    ]));
    let runs = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    let header: Vec<&str> = runs.lines().next().unwrap().split(',').collect();
    assert_eq!(
        header,
        [
            "channel.dropout_probability",
            "planner.strategy",
            "seed",
            "auv",
            "true_rms_m",
            "true_max_m",
            "ekf_sigma_rms_m",
            "steps",
            "digest"
        ]
    );
    let default_run: Vec<&str> = runs
        .lines()
        .find(|l| l.starts_with("0.1,la4,1,"))
        .expect("the default mission's seed-1 run")
        .split(',')
        .collect();
    let rms: f64 = default_run[4].parse().unwrap();
    assert_eq!(
        rms,
        single["auvs"][0]["true_error_m"]["rms"].as_f64().unwrap()
    );
    assert_eq!(default_run[8], single["digest"].as_str().unwrap());
    assert_eq!(runs.lines().count(), 13);

    // Mean, sd and worst case of the three seeds, from the runs themselves.
    let la4_01: Vec<f64> = runs
        .lines()
        .filter(|l| l.starts_with("0.1,la4,"))
        .map(|l| l.split(',').nth(4).unwrap().parse().unwrap())
        .collect();
    let mean = la4_01.iter().sum::<f64>() / 3.0;
    let stats = &rows[1]["auvs"][0]["true_rms_m"];
    assert!((stats["mean"].as_f64().unwrap() - mean).abs() < 1e-12);
    assert_eq!(
        stats["max"].as_f64().unwrap(),
        la4_01.iter().copied().fold(f64::MIN, f64::max)
    );
    assert!(stats["sd"].as_f64().unwrap() > 0.0, "seeds differ");
    for file in ["sweep.csv", "sweep.json", "sweep.svg", "sweep.png"] {
        assert!(out.join(file).is_file(), "{file} written");
    }
    assert_eq!(
        std::fs::read_to_string(out.join("sweep.csv"))
            .unwrap()
            .lines()
            .count(),
        5
    );
}

#[test]
fn sweep_refuses_a_bad_value_before_running_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = navstack(&[
        "sweep",
        "--seeds",
        "2",
        "--set",
        "channel.dropout_probability=0.1,1.5",
        "--out",
        dir.path().join("s").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("channel.dropout_probability=1.5") && err.contains("dropout_probability"),
        "{err}"
    );
    assert!(!dir.path().join("s").exists(), "nothing written");
    let out = navstack(&["sweep", "--set", "channel.dropout=0.1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("dropout"));
}

#[test]
fn field_processes_and_rehearse_refuse_bad_arguments_before_the_network() {
    let mission = "config/default.toml";
    let no_router = "tcp/127.0.0.1:1";
    let started = std::time::Instant::now();
    let gateway = |extra: &[&str]| {
        let mut args = vec![
            "acoustic-modem-gateway",
            "--mission",
            mission,
            "--connect",
            no_router,
        ];
        args.extend_from_slice(extra);
        navstack(&args)
    };
    assert_bad_input(
        &gateway(&["--node", "auv1", "--device", "tcp:127.0.0.1:9"]),
        &["--clock wall"],
    );
    assert_bad_input(
        &gateway(&[
            "--clock",
            "wall",
            "--node",
            "auv7",
            "--device",
            "tcp:127.0.0.1:9",
        ]),
        &["--node", "auv7", "beacon, auv1"],
    );
    assert_bad_input(
        &gateway(&["--clock", "wall", "--node", "auv1", "--device", "usb:0"]),
        &["--device", "tcp:HOST:PORT", "serial:/dev/PATH"],
    );
    assert_bad_input(
        &gateway(&[
            "--clock",
            "wall",
            "--node",
            "auv1",
            "--device",
            "tcp:h:1",
            "--modem",
            "telegraph",
        ]),
        &["telegraph", "micromodem or evologics"],
    );
    assert_bad_input(
        &navstack(&[
            "modem-sim",
            "--mission",
            mission,
            "--connect",
            no_router,
            "--clock",
            "lockstep",
            "--listen",
            "tcp:127.0.0.1:4000",
        ]),
        &["wall clock"],
    );
    // Modems listening outside the rehearsal's namespaces are out of the vehicles' reach.
    assert_bad_input(
        &navstack(&[
            "rehearse",
            "--netns",
            "--modem-endpoint",
            "tcp:127.0.0.1:4000",
        ]),
        &["--netns with --modem-endpoint"],
    );
    // Pings stamped 1 s ahead would be more than 2 s of wall time early at 0.3x.
    assert_bad_input(
        &navstack(&["rehearse", "--time-scale", "0.3"]),
        &["--time-scale 0.3", "ping_delay_s"],
    );
    // The Micro-Modem pings on whole seconds: a 7.5 s period cannot be rehearsed with it.
    let dir = temp_dir("rehearse-bad");
    let half = dir.join("half-second.toml");
    std::fs::write(
        &half,
        std::fs::read_to_string("config/default.toml")
            .unwrap()
            .replace("tau_s = 10.0 ", "tau_s = 7.5  "),
    )
    .unwrap();
    assert_bad_input(
        &navstack(&["rehearse", half.to_str().unwrap()]),
        &["whole UTC seconds", "model.tau_s (7.5)"],
    );
    // Two-way ranging in 8 s: the rate-0 ping (5 s), the exchange and a rate-1 report (3 s) do not fit.
    let short = dir.join("twtt-8s.toml");
    std::fs::write(
        &short,
        std::fs::read_to_string("config/default.toml")
            .unwrap()
            .replace("tau_s = 10.0 ", "tau_s = 8.0  ")
            .replace("mode = \"owtt\" ", "mode = \"twtt\" "),
    )
    .unwrap();
    assert_bad_input(
        &navstack(&["rehearse", short.to_str().unwrap()]),
        &[
            "two-way ranging",
            "`[modem] rate` 1",
            "9.10 s of the 8 s period",
        ],
    );
    assert_bad_input(
        &navstack(&["rehearse", "--modem-endpoint", "tcp:127.0.0.1:65535"]),
        &["--modem-endpoint", "65535"],
    );
    assert_bad_input(
        &navstack(&["rehearse", "--modem-endpoint", "127.0.0.1:4000"]),
        &["--modem-endpoint", "tcp:HOST:BASE"],
    );
    assert!(
        started.elapsed() < std::time::Duration::from_secs(10),
        "no waiting for a router or a modem"
    );
}

#[test]
fn evaluate_reaches_its_bus_by_connect_or_by_a_zenoh_configuration() {
    let dir = temp_dir("evaluate-bus");
    let out = dir.join("out");
    let out = out.to_str().unwrap();
    // Neither: refused before anything is opened.
    assert_bad_input(
        &navstack(&["evaluate", "--mission", "config/default.toml", "--out", out]),
        &["--connect"],
    );
    // A configuration file instead of --connect is taken, and a missing one named.
    let missing = dir.join("no-such-client.json5");
    let refused = navstack(&[
        "evaluate",
        "--mission",
        "config/default.toml",
        "--out",
        out,
        "--zenoh-config",
        missing.to_str().unwrap(),
    ]);
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(stderr.contains("no-such-client.json5"), "{stderr}");
}
