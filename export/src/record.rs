//! `calib record`: an input stream for the firmware, and what the host engine outputs on it.
//!
//! The stream is a run of the target's rows starting where the engine's sample index has the
//! float model's phase (so warm-up is included) and running into the test part, with two
//! faults planted (a non-finite reading, and the gap its refusal leaves) so that the fault
//! paths are compared too. `expected.txt` holds one line per sample in the firmware's format
//! (`o i value_q16 delta_q16 confidence alarms` or `e i fault`); the firmware adds the SysTick
//! count as a last field, which the comparison ignores.

use std::fmt::Write as _;
use std::path::Path;

use firmware_core::{InputError, Output};

use crate::ExportError;
use crate::blobs::LoadedRun;
use crate::stream::{self, AnyEngine};

/// One output in the firmware's line format (without the tick count).
pub fn line(i: usize, r: &Result<Output, InputError>) -> String {
    match r {
        Ok(o) => format!(
            "o {i} {} {} {} {}",
            o.value_q16,
            o.delta_q16,
            o.confidence.code(),
            o.alarms.0
        ),
        Err(e) => format!("e {i} {}", e.code()),
    }
}

/// Writes `out/input.bin` (the firmware's stream format) and `out/expected.txt` for `rows`
/// samples of the run's target; returns the number of samples.
pub fn record(run_dir: &Path, blob: &Path, rows: usize, out: &Path) -> Result<usize, ExportError> {
    let run = LoadedRun::open(run_dir)?;
    let bytes = crate::read_blob(blob)?;
    let mut engine = AnyEngine::open(&bytes, blob)?;
    let test = run.prep.split.test.clone();
    let from = stream::aligned_start(
        &run.target,
        &test,
        engine.receptive_field(),
        engine.period(),
    );
    let to = (from + rows).min(run.target.len());
    let channels = run.target.channels();
    let n = to - from;
    let fault = n * 3 / 4;
    let mut input = Vec::with_capacity(10 + n * (8 + 4 * channels));
    input.extend_from_slice(b"PIIN");
    input.extend_from_slice(&(n as u32).to_le_bytes());
    input.extend_from_slice(&(channels as u16).to_le_bytes());
    let mut expected = String::new();
    for (i, row) in (from..to).enumerate() {
        let t = stream::time_ms(&run.target, row);
        let mut x = stream::readings(&run.target, row);
        if i == fault {
            x[1] = f32::NAN;
        }
        input.extend_from_slice(&t.to_le_bytes());
        for v in &x {
            input.extend_from_slice(&v.to_bits().to_le_bytes());
        }
        let r = engine.push(t, &x);
        let _ = writeln!(expected, "{}", line(i, &r));
    }
    std::fs::create_dir_all(out).map_err(|e| ExportError::Io {
        path: out.to_path_buf(),
        message: e.to_string(),
    })?;
    for (name, data) in [
        ("input.bin", input),
        ("expected.txt", expected.into_bytes()),
    ] {
        let p = out.join(name);
        std::fs::write(&p, data).map_err(|e| ExportError::Io {
            path: p.clone(),
            message: e.to_string(),
        })?;
    }
    Ok(n)
}
