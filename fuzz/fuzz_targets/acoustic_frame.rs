//! Acoustic frames (`wire::decode::<AcousticFrame>`) on any bytes: the codec gate's properties, and a
//! decoded frame fits its modem frame and survives a Transmit and its JSON form. See `checks/wire.rs`,
//! `check_acoustic_frame`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    navstack_fuzz::wire_checks::check_acoustic_frame(data);
});
