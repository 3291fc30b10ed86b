//! `navstack view` in a real browser: a lockstep run of the default mission, the view attached to its
//! router, and headless Chromium (Debian's `chromium`) loading the page. The DOM must show the AUV's
//! error as the run's own tracks have it, and the screenshot the vehicles, estimates and the beacon's
//! path in their colours. Skipped (loudly) where there is no Chromium; `.ci/run` installs it.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{free_port, navstack, TestDir};

/// Kills the child when dropped, so that a failed assertion leaves nothing running.
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn chromium() -> Option<PathBuf> {
    ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .find_map(|name| {
            std::env::var_os("PATH").and_then(|paths| {
                std::env::split_paths(&paths)
                    .map(|p| p.join(name))
                    .find(|p| p.is_file())
            })
        })
}

/// Headless Chromium on `url`: `--dump-dom` (the DOM after `wait`) or a screenshot into `png`.
fn browse(
    chromium: &Path,
    url: &str,
    profile: &Path,
    png: Option<&Path>,
    wait: Duration,
) -> String {
    let mut c = Command::new(chromium);
    c.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--no-first-run",
        "--hide-scrollbars",
        "--window-size=1400,900",
    ])
    .arg(format!("--user-data-dir={}", profile.display()))
    .arg(format!("--virtual-time-budget={}", wait.as_millis()));
    match png {
        Some(png) => c.arg(format!("--screenshot={}", png.display())),
        None => c.arg("--dump-dom"),
    };
    let out = c.arg(url).stderr(Stdio::piped()).output().unwrap();
    assert!(
        out.status.success(),
        "chromium: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The text of the element with `id` in `dom` (a dumped page, our own markup).
fn text_of(dom: &str, id: &str) -> String {
    let start = dom
        .find(&format!("id=\"{id}\""))
        .unwrap_or_else(|| panic!("no #{id} in {dom}"));
    let open = start + dom[start..].find('>').unwrap() + 1;
    let close = open + dom[open..].find('<').unwrap();
    dom[open..close].to_owned()
}

/// The value of attribute `name` of the first element that has it.
fn attribute(dom: &str, name: &str) -> String {
    let at = dom
        .find(&format!("{name}=\""))
        .unwrap_or_else(|| panic!("no {name} in {dom}"))
        + name.len()
        + 2;
    dom[at..at + dom[at..].find('"').unwrap()].to_owned()
}

/// What a pixel of the map shows, by its hue (lines are drawn translucent, so blended with the
/// background: no exact colours).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Hue {
    /// The beacon and its path.
    Orange,
    /// The AUVs and their true tracks.
    Blue,
    /// The estimates, their ellipses and tracks.
    Green,
}

fn hue(p: &[u8]) -> Option<Hue> {
    let (r, g, b) = (i32::from(p[0]), i32::from(p[1]), i32::from(p[2]));
    if r > 150 && r > g + 40 && g > b + 40 {
        Some(Hue::Orange)
    } else if b > r + 80 && b > g + 30 {
        Some(Hue::Blue)
    } else if g > r + 80 && g > b + 60 {
        Some(Hue::Green)
    } else {
        None
    }
}

/// How many pixels of `png` within `rect` ("x,y,w,h": CSS pixels, the screenshot's at scale 1) are
/// orange, blue and green.
fn colours(png: &Path, rect: &str) -> [usize; 3] {
    let r: Vec<usize> = rect.split(',').map(|v| v.parse().unwrap()).collect();
    let decoder = png::Decoder::new(std::fs::File::open(png).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        other => panic!("{}: colour type {other:?}", png.display()),
    };
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    let (width, height) = (info.width as usize, info.height as usize);
    let mut counts = [0; 3];
    for y in r[1]..(r[1] + r[3]).min(height) {
        for x in r[0]..(r[0] + r[2]).min(width) {
            let at = (y * width + x) * channels;
            match hue(&buf[at..at + 3]) {
                Some(Hue::Orange) => counts[0] += 1,
                Some(Hue::Blue) => counts[1] += 1,
                Some(Hue::Green) => counts[2] += 1,
                None => {}
            }
        }
    }
    counts
}

#[test]
fn the_live_view_shows_the_mission_in_a_real_browser() {
    let Some(chromium) = chromium() else {
        assert!(
            std::env::var_os("NAVSTACK_REQUIRE_CHROMIUM").is_none(),
            "NAVSTACK_REQUIRE_CHROMIUM is set, and no chromium is on PATH"
        );
        eprintln!("SKIPPED: no chromium on PATH (apt-get install chromium)");
        return;
    };
    let dir = TestDir::new("view");
    let profile = dir.join("chromium");
    let bus_port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{bus_port}");

    // The view first, waiting for the run's router; it prints the page's address once it listens.
    let mut view = Running(
        navstack(&["view", "--connect", &endpoint, "--http", "127.0.0.1:0"])
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut lines = BufReader::new(view.0.stderr.take().unwrap()).lines();
    let url = loop {
        let line = lines
            .next()
            .expect("the view ended before it listened")
            .unwrap();
        if let Some(at) = line.find("http://") {
            break line[at..].split_whitespace().next().unwrap().to_owned();
        }
    };
    std::thread::spawn(move || lines.for_each(drop));

    // The default mission on the wall clock at 200 times real time: 36 s, live.
    let out = dir.join("run");
    let run = Running(
        navstack(&[
            "run",
            "--clock",
            "wall",
            "--time-scale",
            "200",
            "--listen",
            &endpoint,
            "--out",
            out.to_str().unwrap(),
            "--no-record",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap(),
    );
    // During the run: wait until the page shows some minutes of the mission, then look at it.
    let deadline = Instant::now() + Duration::from_secs(30);
    let during = loop {
        let dom = browse(&chromium, &url, &profile, None, Duration::from_secs(2));
        let t: f64 = attribute(&dom, "data-t").parse().unwrap();
        if t >= 600.0 {
            break dom;
        }
        assert!(
            Instant::now() < deadline,
            "the page is at {t} s after 30 s: {dom}"
        );
    };
    let t_during: f64 = attribute(&during, "data-t").parse().unwrap();
    eprintln!("during the run, the page is at {t_during} s of mission time");
    assert!(
        t_during < 7000.0,
        "the run was over before the page saw it: {t_during} s"
    );
    assert_eq!(text_of(&during, "status"), "live", "{during}");
    let estimates_during: u64 = {
        let row = &during[during.find("data-auv=\"auv1\"").expect("auv1's row")..];
        let cells: Vec<&str> = row.split("<td>").skip(1).take(4).collect();
        cells[3][..cells[3].find('<').unwrap()].parse().unwrap()
    };
    assert!(estimates_during > 0, "no estimate yet at {t_during} s");
    assert_eq!(text_of(&during, "mission"), "default");
    // Loaded until what the view has so far is drawn (at most 10 loads; see below).
    let shot = dir.join("during.png");
    let mut loads = 0;
    let [orange, blue, green] = loop {
        loads += 1;
        browse(
            &chromium,
            &url,
            &profile,
            Some(&shot),
            Duration::from_secs(2),
        );
        let counts = colours(&shot, &attribute(&during, "data-rect"));
        if counts.iter().all(|&n| n > 100) || loads == 10 {
            break counts;
        }
    };
    eprintln!("during: {orange} orange, {blue} blue, {green} green pixels on the map");
    assert!(orange > 100, "the beacon and its path: {orange} pixels");
    assert!(blue > 50, "the AUV: {blue} pixels");
    assert!(green > 20, "the estimate and its ellipse: {green} pixels");

    let mut run = run;
    let status = run.0.wait().unwrap();
    assert!(status.success(), "the run failed: see {}", out.display());

    // After the run: the whole mission, and auv1's latest error is the run's own at that step. A
    // page loaded now gets the mission's history in batches, which take real time that Chromium's
    // virtual time does not wait for: load it until it has the mission's end.
    let deadline = Instant::now() + Duration::from_secs(60);
    let after = loop {
        let dom = browse(&chromium, &url, &profile, None, Duration::from_secs(3));
        let t: f64 = attribute(&dom, "data-t").parse().unwrap();
        if t >= 7190.0 {
            break dom;
        }
        assert!(
            Instant::now() < deadline,
            "the page is at {t} s, 60 s after the run"
        );
    };
    // Every ping of the run (the view attached before the run started).
    let pings: u64 = text_of(&after, "pings").parse().unwrap();
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let sent = report["links"]
        .as_array()
        .unwrap()
        .iter()
        .find(|l| l["from"] == "beacon" && l["to"] == "auv1")
        .unwrap()["sent"]
        .as_u64()
        .unwrap();
    assert_eq!(pings, sent, "the page's pings, the run's");
    assert!(after.contains("data-vehicles=\"2\""), "{after}");
    assert!(after.contains("data-estimates=\"1\""), "{after}");
    assert!(after.contains("class=\"uplot"), "no chart drawn");
    let row = &after[after.find("data-auv=\"auv1\"").expect("auv1's row")..];
    let t_row: f64 = attribute(row, "data-t").parse().unwrap();
    let cells: Vec<String> = row
        .split("<td>")
        .skip(1)
        .take(3)
        .map(|c| c[..c.find('<').unwrap()].to_owned())
        .collect();
    let track = std::fs::read_to_string(out.join("track-auv1.csv")).unwrap();
    let line: Vec<&str> = track
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .find(|l| (l[1].parse::<f64>().unwrap() - t_row).abs() < 1e-6)
        .unwrap_or_else(|| panic!("no step at {t_row} s in the track"));
    let expect = |i: usize| format!("{:.2}", line[i].parse::<f64>().unwrap());
    eprintln!(
        "auv1 at {t_row} s: the page {cells:?}, the run {} / {}",
        expect(6),
        expect(7)
    );
    assert_eq!(
        cells,
        vec!["auv1".to_owned(), expect(6), expect(7)],
        "{row:.300}"
    );
    // The screenshot, likewise, until the whole beacon path is drawn (at most 10 loads).
    let shot = dir.join("view.png");
    let mut loads = 0;
    let [orange_after, blue_after, green_after] = loop {
        loads += 1;
        browse(
            &chromium,
            &url,
            &profile,
            Some(&shot),
            Duration::from_secs(3),
        );
        let counts = colours(&shot, &attribute(&after, "data-rect"));
        if counts[0] > 3000 || loads == 10 {
            break counts;
        }
    };
    eprintln!("the whole mission drawn after {loads} load(s)");
    eprintln!(
        "after: {orange_after} orange, {blue_after} blue, {green_after} green pixels on the map; {}",
        shot.display()
    );
    // The whole mission's paths (measured: 10 600, 4 100 and 560; the map is scaled to what it shows,
    // so these are not comparable with the counts during the run).
    assert!(orange_after > 3000, "the beacon's whole path");
    assert!(blue_after > 1000, "the AUV's whole track");
    assert!(green_after > 150, "the estimates");
    // For the README: the page at the end of the run, as the browser drew it.
    let _ = std::fs::copy(&shot, concat!(env!("CARGO_TARGET_TMPDIR"), "/view.png"));
    drop(view);
    let _ = std::fs::remove_dir_all(&profile);
}
