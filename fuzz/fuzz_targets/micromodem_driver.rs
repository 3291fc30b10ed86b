//! The Micro-Modem driver's byte stream (`ModemDriver::receive_bytes`: line splitting, NMEA parsing,
//! every sentence handler) on any bytes from the modem. See `checks/modem.rs`, `check_micromodem`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    navstack_fuzz::modem_checks::check_micromodem(data);
});
