//! `proptest_config` honours `PROPTEST_CASES`. The variable is read once per process (proptest
//! caches its default), so each case runs this test binary again, as a child with its own
//! environment, and reads what the child's property test counted.

use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

use proptest::prelude::*;

static RUNS: AtomicU32 = AtomicU32::new(0);

proptest! {
    #![proptest_config(test_support::proptest_config(37))]
    /// Counts its cases; run on its own by [`cases_follow_the_environment`].
    #[test]
    fn counted(_x in any::<u8>()) {
        RUNS.fetch_add(1, Ordering::Relaxed);
    }
}

/// Prints how many cases `counted` ran, when it ran in this process.
#[test]
fn report() {
    counted();
    println!("counted ran {} cases", RUNS.load(Ordering::Relaxed));
}

/// Runs `report` in a child process, `PROPTEST_CASES` set to `cases` or unset.
fn cases_in_child(cases: Option<&str>) -> String {
    let mut child = Command::new(std::env::current_exe().expect("the test binary"));
    child.args(["report", "--exact", "--nocapture", "--test-threads", "1"]);
    child.env_remove(test_support::CASES_VAR);
    if let Some(cases) = cases {
        child.env(test_support::CASES_VAR, cases);
    }
    let out = child.output().expect("the test binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "child failed: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
        .lines()
        .find_map(|l| l.split_once("counted ran ").map(|(_, count)| count))
        .unwrap_or_else(|| panic!("no count in: {stdout}"))
        .to_owned()
}

#[test]
fn cases_follow_the_environment() {
    assert_eq!(
        cases_in_child(None),
        "37 cases",
        "the test's own count without the variable"
    );
    assert_eq!(cases_in_child(Some("5")), "5 cases", "the variable's count");
    // A value proptest cannot parse: its warning, and its default of 256.
    assert_eq!(cases_in_child(Some("many")), "256 cases");
}
