//! The Micro-Modem's NMEA layer (`micromodem::nmea::{parse, format, hex_*, LineReader}`) on any bytes.
//! See `checks/modem.rs`, `check_nmea`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    navstack_fuzz::modem_checks::check_nmea(data);
});
