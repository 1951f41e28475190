//! The bounded pass of the fuzz targets (`tests/fuzz`, run for real with `cargo fuzz run TARGET
//! -s none`): every corpus file, then deterministic mutations of them (bit flips, byte
//! insertions and deletions, truncations, splices, interesting values), through the same entry
//! points. A panic anywhere is the failure; the entry points assert what must hold.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

use std::path::PathBuf;

fn corpus(target: &str) -> Vec<Vec<u8>> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let inputs: Vec<Vec<u8>> = files.iter().map(|p| std::fs::read(p).unwrap()).collect();
    assert!(!inputs.is_empty(), "no corpus in {}", dir.display());
    inputs
}

/// xorshift64*: the same mutations on every run.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn mutate(rng: &mut Rng, inputs: &[Vec<u8>]) -> Vec<u8> {
    let mut d = inputs[rng.below(inputs.len())].clone();
    for _ in 0..1 + rng.below(8) {
        let len = d.len();
        match rng.below(7) {
            0 if len > 0 => {
                let i = rng.below(len);
                d[i] ^= 1 << rng.below(8);
            }
            1 => {
                let i = rng.below(len + 1);
                d.insert(i, rng.next() as u8);
            }
            2 if len > 0 => {
                let i = rng.below(len);
                let n = rng.below(len - i).min(64) + 1;
                d.drain(i..(i + n).min(len));
            }
            3 if len > 0 => d.truncate(rng.below(len)),
            4 => {
                let other = &inputs[rng.below(inputs.len())];
                let at = rng.below(d.len() + 1);
                let from = rng.below(other.len() + 1);
                d.splice(at..at, other[from..].iter().take(256).copied());
            }
            5 if len > 0 => {
                let i = rng.below(len);
                let v: &[u8] = [
                    &b"nan"[..],
                    b"inf",
                    b"-1",
                    b"1e300",
                    b"18446744073709551615",
                    b"0",
                    b",",
                    b"\n",
                    b"\"",
                    b"\xff\xff\xff\xff",
                ][rng.below(10)];
                d.splice(i..(i + v.len()).min(len), v.iter().copied());
            }
            _ if len > 0 => {
                // Duplicate a stretch (repeated columns, lines, records).
                let i = rng.below(len);
                let n = rng.below(len - i).min(128) + 1;
                let stretch: Vec<u8> = d[i..i + n].to_vec();
                d.splice(i..i, stretch);
            }
            _ => {}
        }
    }
    d
}

/// Every corpus input must be accepted (so the pass reaches past the parsers); of the
/// mutations, some are and some are not.
fn pass(target: &str, mutations: usize, run: fn(&[u8]) -> bool) {
    let inputs = corpus(target);
    for (i, input) in inputs.iter().enumerate() {
        assert!(run(input), "{target}: corpus input {i} is not accepted");
    }
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ target.len() as u64);
    let mut accepted = 0;
    for _ in 0..mutations {
        let d = mutate(&mut rng, &inputs);
        accepted += usize::from(run(&d));
    }
    eprintln!(
        "{target}: {} corpus inputs + {mutations} mutations ({accepted} accepted), no panic",
        inputs.len()
    );
    assert!(
        accepted > 0 && accepted < mutations,
        "{target}: {accepted} of {mutations} accepted"
    );
}

#[test]
fn csv_reader_and_estimator() {
    pass("csv", 4000, onboard::fuzzing::csv);
}

#[test]
fn mcap_reader_and_annotate() {
    pass("mcap", 3000, ground::fuzzing::mcap);
}

#[test]
fn message_decoder() {
    pass("decode", 100_000, shared::fuzzing::decode);
}

#[test]
fn configuration_loader() {
    pass("config", 3000, onboard::fuzzing::config);
}
