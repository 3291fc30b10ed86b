//! The stable-toolchain fallback of the modem drivers' fuzz targets (`fuzz/`, issue 9): the same
//! properties (`fuzz/checks/modem.rs`: the NMEA layer, and each driver's byte stream through
//! `ModemDriver::receive_bytes`), on arbitrary bytes and on mutations of the committed seed corpora
//! (`fuzz/corpus/{nmea,micromodem_driver,evologics_driver}/`: the notes' verified sentences and the
//! dialogues of the drivers' own tests), a few thousand cases each.

#[path = "../../../fuzz/checks/modem.rs"]
mod checks;
#[path = "../../../fuzz/checks/stable.rs"]
mod stable;

use proptest::prelude::*;

#[test]
fn every_seed_passes_its_checks() {
    for (name, bytes) in stable::seeds("nmea") {
        eprintln!("nmea/{name}");
        checks::check_nmea(&bytes);
    }
    for (name, bytes) in stable::seeds("micromodem_driver") {
        eprintln!("micromodem_driver/{name}");
        checks::check_micromodem(&bytes);
    }
    for (name, bytes) in stable::seeds("evologics_driver") {
        eprintln!("evologics_driver/{name}");
        checks::check_evologics(&bytes);
    }
}

/// The verified vectors of the notes are in the NMEA corpus, each a seed of its own.
#[test]
fn the_notes_vectors_are_seeds() {
    let seeds = stable::seeds("nmea");
    for v in [
        "$CAREV,181807,AUV,2.0.27087*12",
        "$CAMPR,2,1,0.0101*7C",
        "$CACST,6,0,20131008181917.655045,3,1539,25,0384,0150,141,01,01,01,01,1,000,001,0,5,1,0,150,49.2,26.4,-100,-23.4,-01,1.1,-6,900,0025*60",
    ] {
        assert!(seeds.iter().any(|(_, b)| b == v.as_bytes()), "{v}");
    }
}

proptest! {
    #![proptest_config(stable::config(5000))]

    #[test]
    fn nmea(data in stable::inputs("nmea", 160)) {
        checks::check_nmea(&data);
    }
}

proptest! {
    #![proptest_config(stable::config(4000))]

    #[test]
    fn micromodem_driver(data in stable::inputs("micromodem_driver", 256)) {
        checks::check_micromodem(&data);
    }

    #[test]
    fn evologics_driver(data in stable::inputs("evologics_driver", 256)) {
        checks::check_evologics(&data);
    }
}

/// The reproducers of what fuzzing found in the drivers (fuzz/artifacts-found/, fuzz/README.md: F1, an
/// EvoLogics message over 64 bytes delivered; F2, a Micro-Modem `$CAERR` without text giving an empty
/// reason), fixed: the checks hold on each.
#[test]
fn what_fuzzing_found_stays_fixed() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/artifacts-found");
    for (target, check) in [
        ("micromodem_driver", checks::check_micromodem as fn(&[u8])),
        ("evologics_driver", checks::check_evologics),
    ] {
        for entry in std::fs::read_dir(dir.join(target)).into_iter().flatten() {
            let path = entry.expect("an entry").path();
            eprintln!("{}", path.display());
            check(&std::fs::read(&path).expect("a reproducer"));
        }
    }
}
