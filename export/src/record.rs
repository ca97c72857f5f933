//! `calib record`: an input stream for the firmware, and what the host engine outputs on it.
//!
//! The stream is a run of the target's rows starting where the engine's sample index has the
//! float model's phase (so warm-up is included) and running into the test part, with faults
//! planted so that the fault paths are compared too: an isolated non-finite reading (bridged),
//! and a burst one longer than the engine bridges (refused, then the gap restarts the engine). `expected.txt` holds one line per sample in the firmware's format
//! (`o i value_q16 delta_q16 confidence alarms` or `e i fault`); the firmware adds the SysTick
//! count as a last field, which the comparison ignores.

use std::fmt::Write as _;
use std::path::Path;

use firmware_core::recording;

use crate::ExportError;
use crate::blob_file::LoadedRun;
use crate::replay::{self, AnyEngine};

/// Writes `out/input.bin` (the firmware's stream format) and `out/expected.txt` for `rows`
/// samples of the run's target; returns the number of samples.
pub fn record(run_dir: &Path, blob: &Path, rows: usize, out: &Path) -> Result<usize, ExportError> {
    let run = LoadedRun::open(run_dir)?;
    let bytes = crate::read_blob(blob)?;
    let mut engine = AnyEngine::open(&bytes, blob)?;
    let test = run.prep.split.test.clone();
    let from = replay::aligned_start(
        &run.target,
        &test,
        engine.receptive_field(),
        engine.period(),
    );
    let to = (from + rows).min(run.target.len());
    let channels = run.target.channels();
    let n = to - from;
    let isolated = n / 2;
    let burst = n * 3 / 4..n * 3 / 4 + firmware_core::engine::BRIDGE_MAX as usize + 1;
    let stride = recording::sample_bytes(channels);
    let mut input = vec![0u8; recording::HEADER_BYTES + n * stride];
    input[..recording::HEADER_BYTES].copy_from_slice(&recording::write_header(
        u32::try_from(n).unwrap_or(u32::MAX),
        u16::try_from(channels).unwrap_or(u16::MAX),
    ));
    let mut expected = String::new();
    for (i, row) in (from..to).enumerate() {
        let t = replay::time_ms(&run.target, row);
        let mut x = replay::readings(&run.target, row);
        if i == isolated || burst.contains(&i) {
            x[1] = f32::NAN;
        }
        let at = recording::HEADER_BYTES + i * stride;
        recording::write_sample(&mut input[at..], t, &x);
        let r = engine.push(t, &x);
        let _ = writeln!(expected, "{}", recording::OutputLine(i, &r));
    }
    host_trainer::files::create_dir_all(out)?;
    for (name, data) in [
        ("input.bin", input),
        ("expected.txt", expected.into_bytes()),
    ] {
        let p = out.join(name);
        host_trainer::files::write_atomic(&p, |w| std::io::Write::write_all(w, &data))
            .map_err(host_trainer::files::FileError::io(&p))?;
    }
    Ok(n)
}
