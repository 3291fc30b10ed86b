//! The EvoLogics S2C driver's byte stream (`ModemDriver::receive_bytes`: data-mode and command-mode
//! framing, record parsing, every notification and reply) on any bytes from the modem. See
//! `checks/modem.rs`, `check_evologics`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    navstack_fuzz::modem_checks::check_evologics(data);
});
