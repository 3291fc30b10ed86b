//! `wire::keys::parse` on any text: what it parses, its builder writes back. See `checks/wire.rs`,
//! `check_keys`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    navstack_fuzz::wire_checks::check_keys(data);
});
