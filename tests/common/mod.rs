//! What the system tests share: the `navstack` binary, free loopback ports, and scratch directories that
//! are removed when a test passes.
#![allow(dead_code)] // each test file uses some of it

use std::ops::Deref;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

/// The `navstack` binary with `args`, run from the repository's root (where `config/` is).
pub fn navstack(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_navstack"));
    c.args(args).current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// `navstack` with `args`, run to its end.
pub fn navstack_output(args: &[&str]) -> Output {
    navstack(args).output().expect("navstack runs")
}

/// The JSON a successful `navstack` printed (the test fails with its stderr if it did not succeed).
pub fn json_of(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "navstack failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

/// The JSON a successful `navstack run` printed; if it did not succeed, the test fails with its stderr
/// and the logs of its processes (under `dir`, its `--out`).
pub fn report_of(out: &Output, dir: &Path) -> Value {
    assert!(
        out.status.success(),
        "navstack failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        logs(dir)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

/// A loopback TCP port free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free loopback port")
        .port()
}

/// Every process log of a `navstack run` out directory, each behind a line naming its file.
pub fn logs(out: &Path) -> String {
    let mut all = String::new();
    if let Ok(entries) = std::fs::read_dir(out.join("logs")) {
        for e in entries.flatten() {
            all += &format!(
                "--- {}\n{}",
                e.path().display(),
                std::fs::read_to_string(e.path()).unwrap_or_default()
            );
        }
    }
    all
}

/// A run's report without what differs from run to run of the same mission (wall time, pids).
pub fn deterministic_part(report: &Value) -> Value {
    let mut r = report.clone();
    let o = r.as_object_mut().unwrap();
    for key in ["wall_time_s", "real_time_factor"] {
        o.remove(key);
    }
    for p in o["processes"].as_array_mut().unwrap() {
        p.as_object_mut().unwrap().remove("pid");
    }
    r
}

/// A directory for one test's files (`navstack-<name>-<pid>` in the system's temporary directory,
/// empty when made), removed when the test passes and kept, its path printed, when it fails.
pub struct TestDir(PathBuf);

impl TestDir {
    pub fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("navstack-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("creating the test directory");
        Self(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Deref for TestDir {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TestDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("the test's files are kept in {}", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}
