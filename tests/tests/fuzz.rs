//! A seeded fuzz campaign on stable Rust: the blob loader, the engine and the CSV reader on
//! mutated inputs must refuse or run, never panic. `cargo xtask fuzz [--execs N] [--seed S]`
//! runs it at length (`FUZZ_EXECS`, `FUZZ_SEED`); the test command runs a short campaign.
//!
//! Four kinds of input, in turn: random byte edits of a real blob (flips, overwrites, inserts,
//! deletions, truncations: mostly stopped by the CRCs), structure-aware edits of its payload
//! re-wrapped with valid CRCs (they reach the decoder and the shape checks; whatever loads also
//! streams a recorded input), header dimensions changed under a valid CRC, and byte edits of a
//! real CSV read with its schema. A panic is caught, its input written to the target folder,
//! and the test fails naming it.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use firmware_core::EdgeEngine;
use firmware_core::blob::{self, HEADER_LEN};
use firmware_core::recording::{Entry, Recording};
use host_trainer::data::{Schema, read_series};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const BLOB: &[u8] = include_bytes!("../../firmware-core/tests/golden/model.blob");
const INPUT: &[u8] = include_bytes!("../../firmware-core/tests/golden/input.bin");

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Random byte edits of `bytes`.
fn mutate(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for _ in 0..rng.random_range(1..5) {
        let len = b.len().max(1);
        match rng.random_range(0..6) {
            0 => {
                let i = rng.random_range(0..len).min(b.len().saturating_sub(1));
                if let Some(x) = b.get_mut(i) {
                    *x ^= 1 << rng.random_range(0..8);
                }
            }
            1 => {
                let i = rng.random_range(0..len).min(b.len().saturating_sub(1));
                if let Some(x) = b.get_mut(i) {
                    *x = rng.random();
                }
            }
            2 => {
                let i = rng.random_range(0..=b.len());
                b.insert(i, rng.random());
            }
            3 if !b.is_empty() => {
                let i = rng.random_range(0..b.len());
                b.remove(i);
            }
            4 => b.truncate(rng.random_range(0..=b.len())),
            _ => {
                let i = rng.random_range(0..len).min(b.len().saturating_sub(1));
                let v: u8 = [0, 0xFF, 0x7F, 0x80][rng.random_range(0..4)];
                if let Some(x) = b.get_mut(i) {
                    *x = v;
                }
            }
        }
    }
    b
}

/// Loads `bytes`; if they load, streams the recording's first readings through the engine.
fn load_and_run(bytes: &[u8], pushes: usize) -> bool {
    let Ok(mut e) = EdgeEngine::load(bytes) else {
        return false;
    };
    let rec = Recording::parse(INPUT, 8).expect("the golden recording parses");
    let mut x = [0.0f32; 8];
    for i in 0..rec.samples().min(pushes) {
        match rec.entry(i, &mut x) {
            Some(Entry::Reading { time_ms }) => {
                let _ = e.push(time_ms, &x[..rec.channels()]);
            }
            Some(Entry::Reference { time_ms, value }) => {
                let _ = e.reference(time_ms, value);
            }
            None => {}
        }
    }
    true
}

/// The first lines of the UCI record, the CSV the reader is fuzzed with.
fn csv_seed() -> (String, Schema) {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/air-quality-uci");
    let text = std::fs::read_to_string(d.join("target.csv")).unwrap();
    let head: Vec<&str> = text.lines().take(120).collect();
    (
        head.join("\n") + "\n",
        Schema::from_file(&d.join("co.toml")).unwrap(),
    )
}

#[test]
fn blobs_engines_and_csvs_survive_random_mutations() {
    let execs = env_or("FUZZ_EXECS", 20_000) as usize;
    let seed = env_or("FUZZ_SEED", 1);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let opened = blob::open(BLOB, &EdgeEngine::CAPACITY.dims).unwrap();
    let (dims, payload) = (opened.dims, opened.payload.to_vec());
    let (csv, schema) = csv_seed();
    let dir = tempfile::tempdir().unwrap();
    let csv_path = dir.path().join("fuzz.csv");
    let mut counts = [0usize; 4];
    let mut loaded = 0usize;
    let mut panics: Vec<PathBuf> = Vec::new();
    let started = std::time::Instant::now();
    for n in 0..execs {
        // Raw edits are cheap and most; structure-aware ones run the engine; CSVs touch disk.
        let kind = match n % 20 {
            0..=14 => 0,
            15..=17 => 1,
            18 => 2,
            _ => 3,
        };
        counts[kind] += 1;
        let input: Vec<u8> = match kind {
            0 => mutate(&mut rng, BLOB),
            1 => {
                let p = mutate(&mut rng, &payload);
                let mut buf = vec![0u8; HEADER_LEN + p.len()];
                let n = blob::wrap(&dims, &p, &mut buf).unwrap();
                buf.truncate(n);
                buf
            }
            2 => {
                let mut d = dims;
                let v: u16 = [0, 1, 2, rng.random(), u16::MAX][rng.random_range(0..5)];
                match rng.random_range(0..8) {
                    0 => d.channels = v,
                    1 => d.cnn_width = v,
                    2 => d.kernel_max = v,
                    3 => d.d_model = v,
                    4 => d.heads = v,
                    5 => d.blocks = v,
                    6 => d.max_slots = v,
                    _ => d.window = v,
                }
                let mut buf = vec![0u8; HEADER_LEN + payload.len()];
                let n = blob::wrap(&d, &payload, &mut buf).unwrap();
                buf.truncate(n);
                buf
            }
            _ => mutate(&mut rng, csv.as_bytes()),
        };
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            if kind == 3 {
                std::fs::write(&csv_path, &input).unwrap();
                let _ = read_series(&csv_path, &schema);
                false
            } else {
                load_and_run(&input, if kind == 0 { 20 } else { 60 })
            }
        }));
        match outcome {
            Ok(l) => loaded += usize::from(l),
            Err(_) => {
                let target = std::env::var_os("CARGO_TARGET_DIR")
                    .map_or_else(|| PathBuf::from("target"), PathBuf::from);
                std::fs::create_dir_all(&target).unwrap();
                let p = target.join(format!("fuzz-panic-{seed}-{n}.bin"));
                std::fs::write(&p, &input).unwrap();
                panics.push(p);
            }
        }
    }
    eprintln!(
        "fuzz: {execs} executions (seed {seed}) in {:.1} s: raw blob edits {}, payload edits with valid CRCs {}, header dimensions {}, CSV edits {}; {loaded} mutated blobs loaded and ran; {} panics",
        started.elapsed().as_secs_f64(),
        counts[0],
        counts[1],
        counts[2],
        counts[3],
        panics.len()
    );
    assert!(panics.is_empty(), "inputs that panicked: {panics:?}");
    // The campaign reached the engine: some structure-aware edits load.
    assert!(loaded > 0 || execs < 100, "no mutated blob loaded");
}
