//! The mission file (`navcore::mission::Mission::parse(text, "fuzz")`) on any UTF-8 text. See
//! `checks/mission.rs`, `check_mission`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    navstack_fuzz::mission_checks::check_mission(data);
});
