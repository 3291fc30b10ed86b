//! `navstack sweep`: a mission for every seed and every combination of swept mission values, each run
//! in-process ([`navstack::in_process`]), in parallel, then a table of mean, standard deviation and worst
//! case per combination, `sweep.csv`, `runs.csv`, `sweep.json` and a plot (DESIGN.md 5.9).
//!
//! A swept value is a dotted mission key and a list of values, `--set channel.dropout_probability=0,0.1`.
//! Keys index arrays of tables by number (`auv.0.speed_mps`). Values are TOML (`0.1`, `"la4"`, `[1, 2]`);
//! a bare word that is not TOML is taken as a string, so `--set planner.strategy=greedy,la2` works.
//! Every combination's mission is built and validated before the first run, so a bad value fails at
//! once, named.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use navcore::mission::Mission;
use rayon::prelude::*;
use serde::Serialize;

use crate::cli::SweepArgs;
use crate::missions::{self, BadInput};
use crate::plot;
use navstack::evaluator::AuvSample;

/// One swept key and the values it takes.
#[derive(Clone, Debug, PartialEq)]
pub struct Sweep {
    /// Dotted mission key.
    pub key: String,
    /// Its values, in the order given.
    pub values: Vec<toml::Value>,
}

/// Parses `KEY=V1,V2,...` (commas inside brackets or quotes do not split).
pub fn parse_set(arg: &str) -> Result<Sweep, String> {
    let (key, values) = arg
        .split_once('=')
        .ok_or_else(|| format!("`{arg}`: expected KEY=V1,V2,..."))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(format!("`{arg}`: expected a dotted mission key before `=`"));
    }
    let values: Vec<toml::Value> = split_top_level(values)
        .into_iter()
        .map(|v| parse_value(v.trim()))
        .collect::<Result<_, _>>()
        .map_err(|e| format!("`{arg}`: {e}"))?;
    if values.is_empty() {
        return Err(format!("`{arg}`: no values after `=`"));
    }
    Ok(Sweep {
        key: key.to_owned(),
        values,
    })
}

/// Splits on commas that are not inside `[...]`, `{...}` or quotes.
fn split_top_level(s: &str) -> Vec<&str> {
    let (mut parts, mut depth, mut quote, mut start) = (Vec::new(), 0i32, None, 0);
    for (i, c) in s.char_indices() {
        match (c, quote) {
            ('"' | '\'', None) => quote = Some(c),
            (q, Some(open)) if q == open => quote = None,
            (_, Some(_)) => {}
            ('[' | '{', None) => depth += 1,
            (']' | '}', None) => depth -= 1,
            (',', None) if depth == 0 => {
                parts.push(&s[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&s[start..]);
    parts.into_iter().filter(|p| !p.trim().is_empty()).collect()
}

/// A TOML value, or a bare word as a string.
fn parse_value(text: &str) -> Result<toml::Value, String> {
    if let Ok(mut table) = format!("v = {text}").parse::<toml::Table>() {
        if let Some(value) = table.remove("v") {
            return Ok(value);
        }
    }
    let bare = !text.is_empty()
        && text
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
    if bare {
        Ok(toml::Value::String(text.to_owned()))
    } else {
        Err(format!("`{text}` is neither a TOML value nor a bare word"))
    }
}

/// Sets `key` (dotted; numbers index arrays) in `root` to `value`, creating tables on the way.
fn set_dotted(root: &mut toml::Value, key: &str, value: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    let mut here = root;
    for (i, part) in parts.iter().enumerate() {
        let so_far = parts[..=i].join(".");
        let last = i + 1 == parts.len();
        here = match here {
            toml::Value::Table(t) if last => {
                t.insert(part.to_string(), value);
                return Ok(());
            }
            toml::Value::Table(t) => t
                .entry(part.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new())),
            toml::Value::Array(a) => {
                let index: usize = part
                    .parse()
                    .map_err(|_| format!("`{so_far}`: `{part}` is not an index of an array"))?;
                let len = a.len();
                let entry = a.get_mut(index).ok_or_else(|| {
                    format!("`{so_far}`: the array has {len} entries, no index {index}")
                })?;
                if last {
                    *entry = value;
                    return Ok(());
                }
                entry
            }
            _ => {
                return Err(format!(
                    "`{}` is a value, not a table",
                    parts[..i].join(".")
                ))
            }
        };
    }
    unreachable!("the loop returns at the last part")
}

/// The mission text with `values` set, parsed and validated.
pub fn mission_with(
    text: &str,
    name: &str,
    values: &[(String, toml::Value)],
) -> Result<Mission, String> {
    let table: toml::Table = text.parse().map_err(|e| format!("the mission: {e}"))?;
    let mut root = toml::Value::Table(table);
    for (key, value) in values {
        set_dotted(&mut root, key, value.clone())?;
    }
    let text = toml::to_string(&root).map_err(|e| format!("the mission: {e}"))?;
    Mission::parse(&text, name).map_err(|e| e.to_string())
}

/// Every combination of the sweeps' values (the first key varies slowest); one empty combination when
/// nothing is swept.
pub fn combinations(sweeps: &[Sweep]) -> Vec<Vec<(String, toml::Value)>> {
    let mut combos = vec![Vec::new()];
    for sweep in sweeps {
        combos = combos
            .into_iter()
            .flat_map(|combo| {
                sweep.values.iter().map(move |v| {
                    let mut c = combo.clone();
                    c.push((sweep.key.clone(), v.clone()));
                    c
                })
            })
            .collect();
    }
    combos
}

/// Mean, sample standard deviation and maximum.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    pub mean: f64,
    pub sd: f64,
    pub max: f64,
}

impl Spread {
    /// Of `values` (sd 0 for one value; NaN for none).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let sd = if values.len() > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Spread { mean, sd, max }
    }
}

/// One run of the sweep.
#[derive(Clone, Debug)]
struct RunResult {
    combo: usize,
    seed: u64,
    /// Per AUV: true error RMS and max, EKF 1-σ RMS (m).
    auvs: Vec<(f64, f64, f64)>,
    steps: u64,
    digest: u64,
}

#[derive(Serialize)]
struct AuvRow {
    id: String,
    true_rms_m: Spread,
    true_max_m: Spread,
    ekf_sigma_rms_m: Spread,
}

#[derive(Serialize)]
struct Row {
    values: serde_json::Map<String, serde_json::Value>,
    auvs: Vec<AuvRow>,
}

#[derive(Serialize)]
struct SweepReport {
    mission: String,
    seeds: u64,
    /// The seeds run: `first_seed` .. `first_seed + seeds`.
    first_seed: u64,
    runs: usize,
    jobs: usize,
    wall_time_s: f64,
    /// Median wall time of one run (s).
    run_time_median_s: f64,
    rows: Vec<Row>,
}

fn json_of(value: &toml::Value) -> serde_json::Value {
    serde_json::to_value(value).unwrap_or(serde_json::Value::Null)
}

fn display(value: &toml::Value) -> String {
    match value {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

pub fn run(args: &SweepArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let (text, name) = match &args.mission {
        None => (missions::DEFAULT_MISSION.to_owned(), "default".to_owned()),
        Some(path) => (
            std::fs::read_to_string(path).map_err(|e| {
                BadInput(format!(
                    "mission file `{}`: cannot read it: {e}",
                    path.display()
                ))
            })?,
            path.file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("mission")
                .to_owned(),
        ),
    };
    let origin = args
        .mission
        .as_deref()
        .map_or("the built-in default mission".to_owned(), |p| {
            format!("mission file `{}`", p.display())
        });
    let base = mission_with(&text, &name, &[]).map_err(|e| BadInput(format!("{origin}: {e}")))?;
    if args.seeds == 0 {
        return Err(BadInput("--seeds: expected at least 1".into()).into());
    }
    let first_seed = args.seed.unwrap_or(base.seed);
    let combos = combinations(&args.set);
    // Every combination's mission, validated before anything runs.
    let missions: Vec<Mission> = combos
        .iter()
        .map(|combo| {
            mission_with(&text, &name, combo).map_err(|e| {
                let set: Vec<String> = combo
                    .iter()
                    .map(|(k, v)| format!("{k}={}", display(v)))
                    .collect();
                BadInput(format!("{origin} with {}: {e}", set.join(" ")))
            })
        })
        .collect::<Result<_, _>>()?;
    let jobs = args.jobs.map(usize::from).unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .context("starting the sweep's threads")?;
    let work: Vec<(usize, u64)> = (0..missions.len())
        .flat_map(|c| (0..args.seeds).map(move |i| (c, first_seed.wrapping_add(i))))
        .collect();
    let progress = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::with_draw_target(Some(work.len() as u64), ProgressDrawTarget::stderr())
    };
    progress.set_style(
        ProgressStyle::with_template("sweep [{bar:30}] {pos}/{len} runs {elapsed} (eta {eta})")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    let mut timed: Vec<(RunResult, f64)> = pool.install(|| {
        work.par_iter()
            .map(|&(combo, seed)| {
                let t0 = Instant::now();
                let mut mission = missions[combo].clone();
                mission.seed = seed;
                let (summary, obs) = navstack::in_process::run(&mission)
                    .with_context(|| format!("run of combination {combo}, seed {seed}"))?;
                let auvs = obs
                    .auvs
                    .iter()
                    .map(|samples| {
                        let truth = navcore::metrics::ErrorStats::from_errors(
                            samples.iter().map(AuvSample::true_error_m),
                        );
                        let ekf = navcore::metrics::ErrorStats::from_errors(
                            samples.iter().map(|s| s.ekf_sigma_m),
                        );
                        (truth.rms_m, truth.max_m, ekf.rms_m)
                    })
                    .collect();
                progress.inc(1);
                Ok((
                    RunResult {
                        combo,
                        seed,
                        auvs,
                        steps: summary.steps,
                        digest: summary.digest,
                    },
                    t0.elapsed().as_secs_f64(),
                ))
            })
            .collect::<anyhow::Result<_>>()
    })?;
    progress.finish_and_clear();
    timed.sort_by_key(|(r, _)| (r.combo, r.seed));
    let mut times: Vec<f64> = timed.iter().map(|(_, t)| *t).collect();
    times.sort_by(f64::total_cmp);
    let results: Vec<RunResult> = timed.into_iter().map(|(r, _)| r).collect();

    let rows: Vec<Row> = combos
        .iter()
        .enumerate()
        .map(|(c, combo)| {
            let runs: Vec<&RunResult> = results.iter().filter(|r| r.combo == c).collect();
            let auvs = base
                .auvs
                .iter()
                .enumerate()
                .map(|(j, auv)| {
                    let column = |f: fn(&(f64, f64, f64)) -> f64| {
                        Spread::of(&runs.iter().map(|r| f(&r.auvs[j])).collect::<Vec<_>>())
                    };
                    AuvRow {
                        id: auv.id.clone(),
                        true_rms_m: column(|a| a.0),
                        true_max_m: column(|a| a.1),
                        ekf_sigma_rms_m: column(|a| a.2),
                    }
                })
                .collect();
            Row {
                values: combo.iter().map(|(k, v)| (k.clone(), json_of(v))).collect(),
                auvs,
            }
        })
        .collect();
    let report = SweepReport {
        mission: base.name.clone(),
        seeds: args.seeds,
        first_seed,
        runs: results.len(),
        jobs,
        wall_time_s: started.elapsed().as_secs_f64(),
        run_time_median_s: times[times.len() / 2],
        rows,
    };

    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => PathBuf::from("runs").join(format!(
            "sweep-{}-{}",
            base.name,
            crate::run_cmd::timestamp()
        )),
    };
    write_outputs(&out, &args.set, &combos, &base, &results, &report)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", table(&args.set, &report));
        println!(
            "{} runs ({} combinations × {} seeds from {}) in {:.2} s on {} threads (median run {:.3} s); results in {}",
            report.runs,
            combos.len(),
            args.seeds,
            first_seed,
            report.wall_time_s,
            jobs,
            report.run_time_median_s,
            out.display()
        );
    }
    Ok(())
}

/// The summary table: one line per combination and AUV.
fn table(sweeps: &[Sweep], report: &SweepReport) -> String {
    let mut s = String::new();
    let keys: Vec<&str> = sweeps.iter().map(|w| w.key.as_str()).collect();
    let mut header: Vec<String> = keys.iter().map(|k| k.to_string()).collect();
    header.extend(
        [
            "auv",
            "true RMS mean (m)",
            "sd (m)",
            "worst RMS (m)",
            "worst error (m)",
        ]
        .map(String::from),
    );
    let widths: Vec<usize> = header.iter().map(|h| h.len().max(8)).collect();
    let line = |cells: &[String]| {
        cells
            .iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c:>w$}"))
            .collect::<Vec<_>>()
            .join("  ")
    };
    let _ = writeln!(s, "{}", line(&header));
    for row in &report.rows {
        for auv in &row.auvs {
            let mut cells: Vec<String> = keys
                .iter()
                .map(|k| row.values.get(*k).map_or(String::new(), |v| v.to_string()))
                .collect();
            cells.push(auv.id.clone());
            cells.push(format!("{:.3}", auv.true_rms_m.mean));
            cells.push(format!("{:.3}", auv.true_rms_m.sd));
            cells.push(format!("{:.3}", auv.true_rms_m.max));
            cells.push(format!("{:.3}", auv.true_max_m.max));
            let _ = writeln!(s, "{}", line(&cells));
        }
    }
    s
}

fn write_outputs(
    out: &Path,
    sweeps: &[Sweep],
    combos: &[Vec<(String, toml::Value)>],
    base: &Mission,
    results: &[RunResult],
    report: &SweepReport,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating `{}`", out.display()))?;
    let keys: Vec<&str> = sweeps.iter().map(|w| w.key.as_str()).collect();
    let cell = |v: &toml::Value| csv_cell(&display(v));

    let mut runs = String::new();
    let _ = writeln!(
        runs,
        "{}seed,auv,true_rms_m,true_max_m,ekf_sigma_rms_m,steps,digest",
        keys.iter().map(|k| format!("{k},")).collect::<String>()
    );
    for r in results {
        for (j, auv) in base.auvs.iter().enumerate() {
            let (rms, max, ekf) = r.auvs[j];
            let values: String = combos[r.combo]
                .iter()
                .map(|(_, v)| format!("{},", cell(v)))
                .collect();
            let _ = writeln!(
                runs,
                "{values}{},{},{rms},{max},{ekf},{},{:016x}",
                r.seed, auv.id, r.steps, r.digest
            );
        }
    }
    write(&out.join("runs.csv"), &runs)?;

    let mut summary = String::new();
    let _ = writeln!(
        summary,
        "{}auv,runs,true_rms_mean_m,true_rms_sd_m,true_rms_max_m,true_max_max_m,ekf_sigma_rms_mean_m",
        keys.iter().map(|k| format!("{k},")).collect::<String>()
    );
    for (c, row) in report.rows.iter().enumerate() {
        for auv in &row.auvs {
            let values: String = combos[c]
                .iter()
                .map(|(_, v)| format!("{},", cell(v)))
                .collect();
            let _ = writeln!(
                summary,
                "{values}{},{},{},{},{},{},{}",
                auv.id,
                report.seeds,
                auv.true_rms_m.mean,
                auv.true_rms_m.sd,
                auv.true_rms_m.max,
                auv.true_max_m.max,
                auv.ekf_sigma_rms_m.mean
            );
        }
    }
    write(&out.join("sweep.csv"), &summary)?;
    write(
        &out.join("sweep.json"),
        &(serde_json::to_string_pretty(report)? + "\n"),
    )?;
    plot::write_sweep_figure(&sweep_figure(sweeps, combos, report), &out.join("sweep"))?;
    Ok(())
}

/// The plot: true RMS against the first swept value (mean, ± 1 sd band, worst case), one curve per AUV
/// and per combination of the other swept values. Non-numeric values are placed at 0, 1, 2, …
fn sweep_figure(
    sweeps: &[Sweep],
    combos: &[Vec<(String, toml::Value)>],
    report: &SweepReport,
) -> plot::SweepFigure {
    let x_of = |c: usize| -> f64 {
        match combos[c].first().map(|(_, v)| v) {
            Some(toml::Value::Float(f)) => *f,
            Some(toml::Value::Integer(i)) => *i as f64,
            Some(v) => sweeps[0].values.iter().position(|w| w == v).unwrap_or(0) as f64,
            None => 0.0,
        }
    };
    let mut curves: Vec<plot::BandSeries> = Vec::new();
    for (c, row) in report.rows.iter().enumerate() {
        let rest: Vec<String> = combos[c]
            .iter()
            .skip(1)
            .map(|(k, v)| format!("{k}={}", display(v)))
            .collect();
        for auv in &row.auvs {
            let label = if rest.is_empty() {
                auv.id.clone()
            } else {
                format!("{} ({})", auv.id, rest.join(", "))
            };
            let point = (
                x_of(c),
                auv.true_rms_m.mean,
                auv.true_rms_m.sd,
                auv.true_rms_m.max,
            );
            match curves.iter_mut().find(|s| s.label == label) {
                Some(s) => s.points.push(point),
                None => curves.push(plot::BandSeries {
                    label,
                    points: vec![point],
                }),
            }
        }
    }
    plot::SweepFigure {
        title: format!(
            "navstack sweep: {} ({} seeds per point)",
            report.mission, report.seeds
        ),
        x_label: sweeps
            .first()
            .map_or("combination".to_owned(), |s| s.key.clone()),
        y_label: "True error RMS / m (mean, ±1 sd, worst)".to_owned(),
        series: curves,
    }
}

fn csv_cell(text: &str) -> String {
    if text.contains([',', '"', '\n']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_owned()
    }
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing `{}`", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_parse_with_toml_values_and_bare_words() {
        let s = parse_set("channel.dropout_probability=0, 0.25,1").unwrap();
        assert_eq!(s.key, "channel.dropout_probability");
        assert_eq!(
            s.values,
            vec![
                toml::Value::Integer(0),
                toml::Value::Float(0.25),
                toml::Value::Integer(1)
            ]
        );
        let s = parse_set("planner.strategy=greedy,\"la2\"").unwrap();
        assert_eq!(
            s.values,
            vec![
                toml::Value::String("greedy".into()),
                toml::Value::String("la2".into())
            ]
        );
        let s = parse_set("beacon.start_m=[0, 0],[100.5, 0]").unwrap();
        assert_eq!(s.values.len(), 2);
        assert!(matches!(&s.values[1], toml::Value::Array(a) if a.len() == 2));
        for bad in ["nokey", "=1", "a..b=1", "a=", "a=1 2"] {
            assert!(parse_set(bad).is_err(), "{bad} should not parse");
        }
    }

    #[test]
    fn values_land_in_the_mission_and_bad_ones_are_named() {
        let text = missions::DEFAULT_MISSION;
        let set = |k: &str, v: toml::Value| vec![(k.to_owned(), v)];
        let m = mission_with(
            text,
            "default",
            &set("channel.dropout_probability", toml::Value::Float(0.3)),
        )
        .unwrap();
        assert_eq!(
            m.channel.dropout,
            navcore::channel::DropoutModel::Constant { probability: 0.3 }
        );
        // Integers are taken where floats are expected.
        let m = mission_with(
            text,
            "default",
            &set("beacon.speed_mps", toml::Value::Integer(2)),
        )
        .unwrap();
        assert_eq!(m.beacon.speed_mps, 2.0);
        let m = mission_with(
            text,
            "default",
            &set("auv.0.speed_mps", toml::Value::Float(1.0)),
        )
        .unwrap();
        assert_eq!(m.auvs[0].path.speed_mps(), 1.0);
        assert_eq!(m.name, "default");
        let err = mission_with(
            text,
            "default",
            &set("channel.dropout", toml::Value::Float(0.3)),
        )
        .unwrap_err();
        assert!(err.contains("dropout"), "{err}");
        let err = mission_with(
            text,
            "default",
            &set("auv.3.speed_mps", toml::Value::Float(1.0)),
        )
        .unwrap_err();
        assert!(err.contains("no index 3"), "{err}");
        let err =
            mission_with(text, "default", &set("seed.x", toml::Value::Float(1.0))).unwrap_err();
        assert!(err.contains("`seed` is a value"), "{err}");
        let err = mission_with(
            text,
            "default",
            &set("channel.dropout_probability", toml::Value::Float(1.5)),
        )
        .unwrap_err();
        assert!(err.contains("dropout_probability"), "{err}");
    }

    #[test]
    fn combinations_cover_the_product_first_key_slowest() {
        let a = parse_set("a=1,2").unwrap();
        let b = parse_set("b=x,y,z").unwrap();
        let c = combinations(&[a, b]);
        assert_eq!(c.len(), 6);
        assert_eq!(c[0][0].1, toml::Value::Integer(1));
        assert_eq!(c[2][1].1, toml::Value::String("z".into()));
        assert_eq!(c[3][0].1, toml::Value::Integer(2));
        assert_eq!(combinations(&[]), vec![Vec::new()]);
    }

    #[test]
    fn spread_is_mean_sample_sd_and_max() {
        let s = Spread::of(&[1.0, 2.0, 3.0, 6.0]);
        assert_eq!(s.mean, 3.0);
        assert!((s.sd - (14.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(s.max, 6.0);
        assert_eq!(Spread::of(&[2.0]).sd, 0.0);
    }
}
