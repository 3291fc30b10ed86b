//! `wire::json::decode_json(key, payload)`: input `<key>\n<payload bytes>`. See `checks/wire.rs`,
//! `check_json_decode`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use navstack_fuzz::wire_checks::{check_json_decode, split_key};

fuzz_target!(|data: &[u8]| {
    if let Some((key, payload)) = split_key(data) {
        check_json_decode(key, payload);
    }
});
