//! The stable-toolchain fallback's inputs: proptest strategies that feed the same `checks` as the fuzz
//! targets with arbitrary bytes and with mutations of the committed seed corpora (`fuzz/corpus/<target>/`):
//! bytes flipped, set to boundary values, inserted, removed, duplicated, truncated, and seeds spliced
//! together. Compiled only into the `tests/fuzz_inputs.rs` of wire, acoustic-modem-gateway and navcore
//! (by `#[path]`: proptest is their dev-dependency, not the fuzz crate's).

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use proptest::prelude::*;
use proptest::sample::Index;

/// `fuzz/corpus/<target>/`, from the crate under test (`crates/<crate>`).
pub fn corpus_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(target)
}

/// Every file of a target's corpus (seeds, and whatever a fuzzer left there), in name order; at least
/// one.
pub fn seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = corpus_dir(target);
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("a readable entry").path())
        .filter(|p| p.is_file())
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            (p.file_name().unwrap().to_string_lossy().into_owned(), bytes)
        })
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{} has no seeds", dir.display());
    files
}

/// One change to an input.
#[derive(Clone, Debug)]
pub enum Mutation {
    /// XOR a byte with a non-zero mask.
    Flip(Index, u8),
    /// Set a byte to a boundary value (0, 1, 0x7f, 0x80, 0xff, `\n`, `,`, `$`, `+`, `:`).
    Boundary(Index, Index),
    /// Cut the input short.
    Truncate(Index),
    /// Insert bytes.
    Insert(Index, Vec<u8>),
    /// Insert a boundary varint (a postcard length or number at its limits).
    Varint(Index, Index),
    /// Remove a range.
    Remove(Index, Index),
    /// Repeat a range in place.
    Duplicate(Index, Index),
    /// Keep the input up to a point, then another seed from a point.
    Splice(Index, Index, Index),
    /// Append another seed whole.
    Concat(Index),
}

const BOUNDARY: &[u8] = &[0, 1, 0x7f, 0x80, 0xff, b'\n', b',', b'$', b'+', b':'];
const VARINTS: &[&[u8]] = &[
    &[0x80, 0x00],
    &[0xff, 0xff, 0xff, 0xff, 0x0f],
    &[0xff, 0xff, 0xff, 0xff, 0x1f],
    &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01],
    &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x02],
    &[0xff, 0xff, 0xff, 0x7f],
];

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<Index>(), 1u8..=255).prop_map(|(i, m)| Mutation::Flip(i, m)),
        (any::<Index>(), any::<Index>()).prop_map(|(i, v)| Mutation::Boundary(i, v)),
        any::<Index>().prop_map(Mutation::Truncate),
        (any::<Index>(), prop::collection::vec(any::<u8>(), 1..8))
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        (any::<Index>(), any::<Index>()).prop_map(|(i, v)| Mutation::Varint(i, v)),
        (any::<Index>(), any::<Index>()).prop_map(|(i, n)| Mutation::Remove(i, n)),
        (any::<Index>(), any::<Index>()).prop_map(|(i, n)| Mutation::Duplicate(i, n)),
        (any::<Index>(), any::<Index>(), any::<Index>())
            .prop_map(|(a, s, b)| Mutation::Splice(a, s, b)),
        any::<Index>().prop_map(Mutation::Concat),
    ]
}

/// A position in `0..=len`.
fn at(i: &Index, len: usize) -> usize {
    i.index(len + 1)
}

/// Apply `mutations` in order to the seed `pick` of `seeds`.
pub fn apply(seeds: &[Vec<u8>], pick: &Index, mutations: &[Mutation]) -> Vec<u8> {
    let mut data = seeds[pick.index(seeds.len())].clone();
    for m in mutations {
        let len = data.len();
        match m {
            Mutation::Flip(i, mask) if len > 0 => data[i.index(len)] ^= mask,
            Mutation::Boundary(i, v) if len > 0 => {
                data[i.index(len)] = BOUNDARY[v.index(BOUNDARY.len())]
            }
            Mutation::Truncate(i) => data.truncate(at(i, len)),
            Mutation::Insert(i, bytes) => {
                let p = at(i, len);
                data.splice(p..p, bytes.iter().copied());
            }
            Mutation::Varint(i, v) => {
                let p = at(i, len);
                data.splice(p..p, VARINTS[v.index(VARINTS.len())].iter().copied());
            }
            Mutation::Remove(i, n) if len > 0 => {
                let p = i.index(len);
                let end = p + n.index((len - p).min(16)) + 1;
                data.drain(p..end.min(len));
            }
            Mutation::Duplicate(i, n) if len > 0 => {
                let p = i.index(len);
                let end = (p + n.index((len - p).min(64)) + 1).min(len);
                let copy = data[p..end].to_vec();
                data.splice(end..end, copy);
            }
            Mutation::Splice(a, s, b) => {
                let other = &seeds[s.index(seeds.len())];
                data.truncate(at(a, len));
                data.extend_from_slice(&other[at(b, other.len())..]);
            }
            Mutation::Concat(s) => data.extend_from_slice(&seeds[s.index(seeds.len())]),
            _ => {}
        }
    }
    data
}

/// Inputs for a target: a fifth arbitrary bytes (up to `max_random` of them), the rest mutations
/// (up to five) of its seeds.
pub fn inputs(target: &str, max_random: usize) -> impl Strategy<Value = Vec<u8>> {
    let seeds: Arc<Vec<Vec<u8>>> = Arc::new(seeds(target).into_iter().map(|(_, b)| b).collect());
    prop_oneof![
        1 => prop::collection::vec(any::<u8>(), 0..max_random),
        4 => (any::<Index>(), prop::collection::vec(mutation(), 0..6))
            .prop_map(move |(pick, ms)| apply(&seeds, &pick, &ms)),
    ]
}

/// `cases` cases (unless `PROPTEST_CASES` says otherwise: `test_support::proptest_config`), and no
/// regression files written into the crate under test.
pub fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        failure_persistence: None,
        ..test_support::proptest_config(cases)
    }
}
