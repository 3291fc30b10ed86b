//! Authenticated acoustic frames (`wire::auth`, `wire::acoustic::decode_frame`): input `<sender's modem
//! address><received bytes>`, opened and sealed under the golden vectors' key; the same bytes also
//! drive the freshness rule against its model. See `checks/wire.rs`, `check_frame_auth` and
//! `check_freshness`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    navstack_fuzz::wire_checks::check_frame_auth(data);
    navstack_fuzz::wire_checks::check_freshness(data);
});
