//! The stable-toolchain fallback of the mission file's fuzz target (`fuzz/`, issue 9): the same
//! properties (`fuzz/checks/mission.rs`), on arbitrary text and on mutations of the committed seed
//! corpus (`fuzz/corpus/mission/`: `config/*.toml` and `tests/missions/*.toml`), a few thousand cases.

#[path = "../../../fuzz/checks/mission.rs"]
mod checks;
#[path = "../../../fuzz/checks/stable.rs"]
mod stable;

use proptest::prelude::*;

#[test]
fn every_seed_passes_its_checks() {
    for (name, bytes) in stable::seeds("mission") {
        eprintln!("mission/{name}");
        checks::check_mission(&bytes);
    }
}

/// The mission files as they are now (the seeds are a snapshot of them): `config/*.toml` and
/// `tests/missions/*.toml` pass the same checks.
#[test]
fn the_mission_files_pass_the_checks() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut n = 0;
    for dir in [root.join("../../config"), root.join("tests/missions")] {
        for entry in std::fs::read_dir(&dir).expect("a mission directory") {
            let path = entry.expect("an entry").path();
            if path.extension().is_some_and(|e| e == "toml") {
                checks::check_mission(&std::fs::read(&path).expect("a mission file"));
                n += 1;
            }
        }
    }
    assert!(n >= 30, "{n} mission files");
}

/// Mutations of the seeds made UTF-8 again (a mission file is text: the target skips what is not), and
/// arbitrary text in TOML's alphabet.
fn text() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        3 => stable::inputs("mission", 200)
            .prop_map(|b| String::from_utf8_lossy(&b).into_owned().into_bytes()),
        1 => "[a-z_\\[\\]=.\" 0-9\n-]{0,200}".prop_map(String::into_bytes),
    ]
}

proptest! {
    #![proptest_config(stable::config(3000))]

    #[test]
    fn mission(data in text()) {
        checks::check_mission(&data);
    }
}

/// The reproducers of what fuzzing found in the mission parser (fuzz/artifacts-found/mission/,
/// fuzz/README.md: F3, unbounded lawn-mower legs; F4, paths of infinite length), fixed: each is now
/// refused with an error naming the key, quickly and without the memory it once took.
#[test]
fn what_fuzzing_found_stays_fixed() {
    let dir =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/artifacts-found/mission");
    for entry in std::fs::read_dir(dir).expect("fuzz/artifacts-found/mission") {
        let path = entry.expect("an entry").path();
        eprintln!("{}", path.display());
        checks::check_mission(&std::fs::read(&path).expect("a reproducer"));
    }
}
