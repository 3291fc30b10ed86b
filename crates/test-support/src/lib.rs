//! What the workspace's tests share.

use proptest::test_runner::Config;

/// The environment variable proptest reads for its number of cases.
pub const CASES_VAR: &str = "PROPTEST_CASES";

/// A property test's configuration: `cases` cases, chosen for the test's cost, unless
/// `PROPTEST_CASES` is set. Then proptest's own default decides, which reads that variable (and
/// warns of a value it cannot parse, keeping 256), so that `PROPTEST_CASES=10000 cargo test` runs
/// every property test of the workspace 10 000 times, and `PROPTEST_CASES=16` runs a quick pass.
/// Everything but the number of cases is proptest's default, itself read from `PROPTEST_*`.
pub fn proptest_config(cases: u32) -> Config {
    if std::env::var_os(CASES_VAR).is_some() {
        Config::default()
    } else {
        Config {
            cases,
            ..Config::default()
        }
    }
}
