//! The fuzz targets as ordinary tests (the CI fuzz smoke): every seed in `fuzz/seeds/<target>/`
//! and thousands of seeded mutations of each (plus, as they are, the inputs of a local
//! `fuzz/corpus/<target>/` if a long run left one) go through the same harness the cargo-fuzz binaries run
//! (`fuzz/src/lib.rs`). A panic anywhere fails the test. Long runs: docs/safety.md.

#[path = "../../../fuzz/src/lib.rs"]
#[allow(dead_code)]
mod harness;

use std::path::{Path, PathBuf};

/// Seeded mutations per seed file.
const MUTANTS: usize = 1500;

/// The committed seeds of `target`.
fn seeds(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    files("seeds", target)
}

/// Every file in `fuzz/<dir>/<target>/`, sorted (none if the folder does not exist).
fn files(dir: &str, target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let fuzz = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz");
    let Ok(entries) = std::fs::read_dir(fuzz.join(dir).join(target)) else {
        return Vec::new();
    };
    let mut out: Vec<(PathBuf, Vec<u8>)> = entries
        .flatten()
        .filter_map(|e| Some((e.path(), std::fs::read(e.path()).ok()?)))
        .collect();
    out.sort();
    out
}

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const TOKENS: &[&[u8]] = &[
    b"nan",
    b"inf",
    b"-inf",
    b"1e39",
    b"-1",
    b"0",
    b"18446744073709551616",
    b"\"\"",
    b"[",
    b"]",
    b"{",
    b"}",
    b"=",
    b"\n",
    b"[[",
    b"]]",
    b".",
    b"\"FL_hip\"",
    b"[schedule.pd]\n",
    b"[safety]\n",
    b"\xff\xff\xff\x7f",
    b"\x00\x00\xc0\x7f",
    b"\x00\x00\x80\x7f",
];

fn mutate(rng: &mut Rng, seed: &[u8]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        match rng.below(6) {
            0 if !v.is_empty() => {
                let i = rng.below(v.len());
                v[i] ^= 1 << rng.below(8);
            }
            1 if !v.is_empty() => {
                let i = rng.below(v.len());
                v[i] = [0u8, 0xff, 0x7f, 0x80, b'"', b'\n'][rng.below(6)];
            }
            2 => {
                let cut = rng.below(v.len() + 1);
                v.truncate(cut);
            }
            3 if !v.is_empty() => {
                let (a, b) = (rng.below(v.len()), rng.below(v.len()));
                let (a, b) = (a.min(b), a.max(b));
                let chunk = v[a..b].to_vec();
                let at = rng.below(v.len());
                v.splice(at..at, chunk);
            }
            4 => {
                let t = TOKENS[rng.below(TOKENS.len())];
                let at = rng.below(v.len() + 1);
                v.splice(at..at, t.iter().copied());
            }
            _ if v.len() >= 4 => {
                // Overwrite a 4-byte word with a nasty float.
                let i = rng.below(v.len() - 3);
                let f = [f32::NAN, f32::INFINITY, -0.0, 1e30, f32::MIN_POSITIVE][rng.below(5)];
                v[i..i + 4].copy_from_slice(&f.to_le_bytes());
            }
            _ => {}
        }
    }
    v
}

fn replay(target: &str, run: fn(&[u8])) {
    // A corpus a long local run left behind is replayed as it is (no mutants: it holds
    // thousands of inputs and is not part of a clean checkout).
    let corpus = files("corpus", target);
    for (path, input) in &corpus {
        let r = std::panic::catch_unwind(|| run(input));
        assert!(
            r.is_ok(),
            "{target}: corpus input {} panicked",
            path.display()
        );
    }
    let inputs = seeds(target);
    assert!(!inputs.is_empty(), "no seeds for {target}");
    let mut rng = Rng(0x00F0_22ED ^ target.len() as u64);
    let mut n = 0;
    for (path, seed) in &inputs {
        run(seed);
        for _ in 0..MUTANTS {
            let m = mutate(&mut rng, seed);
            let r = std::panic::catch_unwind(|| run(&m));
            assert!(
                r.is_ok(),
                "{target}: a mutant of {} panicked; input (hex): {}",
                path.display(),
                m.iter().map(|b| format!("{b:02x}")).collect::<String>()
            );
            n += 1;
        }
    }
    println!(
        "{target}: {} corpus inputs, {} seeds + {n} mutants, no panic",
        corpus.len(),
        inputs.len()
    );
}

#[test]
fn config_parser_never_panics() {
    replay("config", harness::config);
}

#[test]
fn policy_spec_parser_never_panics() {
    replay("policy_spec", harness::policy_spec);
}

#[test]
fn low_state_decoding_and_the_supervisor_never_panic() {
    replay("low_state", harness::low_state);
}

#[test]
fn camera_header_validation_never_panics() {
    replay("camera_header", harness::camera_header);
}

#[test]
fn go2_images_and_the_deploy_layer_never_panic() {
    replay("go2_wire", |data| {
        harness::go2_wire(data);
    });
}

#[test]
fn the_go2_seed_walks_every_powered_phase_so_mutants_start_deep() {
    let seed = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../fuzz/seeds/go2_wire/stand_policy_estop.bin"),
    )
    .unwrap();
    assert_eq!(
        harness::go2_wire(&seed),
        ["hold", "hold", "policy", "policy", "damping"],
        "Start (then 2.54 s of ramp), A, Select"
    );
}

#[test]
fn the_seeds_are_accepted_so_mutants_start_from_valid_inputs() {
    for (path, bytes) in seeds("config") {
        let text = std::str::from_utf8(&bytes).unwrap();
        doggy_app::config::RuntimeConfig::parse(text, "seed")
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }
    for (path, bytes) in seeds("policy_spec") {
        let text = std::str::from_utf8(&bytes).unwrap();
        doggy_policy::PolicySpec::parse(text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }
    let state = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/seeds/low_state/standing.bin"),
    )
    .unwrap();
    doggy_safety::wire::decode_low_state(&state).unwrap();
    for name in ["vga.bin", "qvga.bin"] {
        let h = std::fs::read(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../fuzz/seeds/camera_header")
                .join(name),
        )
        .unwrap();
        doggy_safety::wire::decode_camera_header(&h).unwrap();
    }
}
