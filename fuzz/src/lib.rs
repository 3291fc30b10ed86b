//! navstack's fuzz targets' shared code: the properties each target asserts, in `../checks/`, which the
//! stable fallback tests (`crates/*/tests/fuzz_inputs.rs`) compile too, by `#[path]`.

#[path = "../checks/wire.rs"]
pub mod wire_checks;

#[path = "../checks/modem.rs"]
pub mod modem_checks;

#[path = "../checks/mission.rs"]
pub mod mission_checks;
