//! `wire::json::encode_json(key, json)` on arbitrary JSON text: input `<key>\n<JSON text>`. See
//! `checks/wire.rs`, `check_json_encode`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use navstack_fuzz::wire_checks::{check_json_encode, split_key};

fuzz_target!(|data: &[u8]| {
    if let Some((key, text)) = split_key(data) {
        check_json_encode(key, text);
    }
});
