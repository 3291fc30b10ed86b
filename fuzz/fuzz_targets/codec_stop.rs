//! The codec gate (`wire::decode`, `wire::node::decode_checked`) on any bytes, as this target's message
//! type: see `checks/wire.rs`, `check_codec`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    navstack_fuzz::wire_checks::check_codec_named("codec_stop", data);
});
