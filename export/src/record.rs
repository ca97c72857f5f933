//! `calib record`: an input stream for the firmware, and what the host engine outputs on it.
//!
//! The stream is a run of the target's rows starting where the engine's sample index has the
//! float model's phase (so warm-up is included) and running into the test part, with faults
//! planted so that the fault paths are compared too: an isolated non-finite reading (bridged),
//! and a burst one longer than the engine bridges (refused, then the gap restarts the engine);
//! and reference points, so that re-anchoring is compared too: two that refit the output's
//! correction (before the burst; the correction outlives the restart) and one for a time no
//! reading had (refused). `expected.txt` holds one line per entry in the firmware's format
//! (`o i value_q16 delta_q16 confidence alarms` or `e i fault` for a reading, `r i gain_q16
//! offset_q16` or `f i error` for a reference); the firmware adds the SysTick count as a last
//! field, which the comparison ignores.

use std::fmt::Write as _;
use std::path::Path;

use firmware_core::recording;

use crate::ExportError;
use crate::loaded::LoadedRun;
use crate::replay;

/// The files [`record`] writes into its folder.
pub const FILES: [&str; 2] = ["input.bin", "expected.txt"];

/// Writes `out/input.bin` (the firmware's stream format) and `out/expected.txt` for `rows`
/// samples of the run's target; returns the number of samples.
pub fn record(run_dir: &Path, blob: &Path, rows: usize, out: &Path) -> Result<usize, ExportError> {
    let run = LoadedRun::open(run_dir)?;
    let bytes = crate::read_blob(blob)?;
    let mut engine = run.engine(&bytes, blob)?;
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
    let bridge = usize::from(engine.model_input().bridge_max);
    let burst = n * 3 / 4..n * 3 / 4 + bridge + 1;
    // Reference points after these readings: (reading, offset from its output in interval
    // half-widths, or in units where the blob ships no interval, time shift). The first
    // misses the interval by far (the offset moves; the engine shrinks an offset within one
    // point's noise to nothing), the second lies inside it.
    let references = [
        (n * 5 / 8, 3.0, 0),
        (n * 5 / 8 + 7, 0.5, 1),
        (n * 11 / 16, 0.6, 0),
    ];
    let entries = n + references.len();
    let stride = recording::sample_bytes(channels);
    let mut input = vec![0u8; recording::HEADER_BYTES + entries * stride];
    input[..recording::HEADER_BYTES].copy_from_slice(&recording::write_header(
        u32::try_from(entries).unwrap_or(u32::MAX),
        u16::try_from(channels).unwrap_or(u16::MAX),
    ));
    let mut expected = String::new();
    let mut entry = 0;
    for (k, row) in (from..to).enumerate() {
        let t = replay::time_ms(&run.target, row);
        let mut x = replay::readings(&run.target, row);
        if k == isolated || burst.contains(&k) {
            x[1] = f32::NAN;
        }
        let at = recording::HEADER_BYTES + entry * stride;
        recording::write_sample(&mut input[at..], t, &x);
        let r = engine.push(t, &x);
        let _ = writeln!(expected, "{}", recording::OutputLine(entry, &r));
        entry += 1;
        for &(_, offset, shift) in references.iter().filter(|r| r.0 == k) {
            let (value, half) = r.as_ref().map_or((0.0, 0.0), |o| {
                let half = (f64::from(o.upper_q16) - f64::from(o.lower_q16)) / 131_072.0;
                (o.value(), half as f32)
            });
            let value = value + offset * if half > 0.0 { half } else { 1.0 };
            let at = recording::HEADER_BYTES + entry * stride;
            recording::write_reference(&mut input[at..], t + shift, value, channels);
            let fitted = engine.reference(t + shift, value);
            let _ = writeln!(expected, "{}", recording::ReferenceLine(entry, &fitted));
            entry += 1;
        }
    }
    host_trainer::files::create_dir_all(out)?;
    for (name, data) in FILES.into_iter().zip([input, expected.into_bytes()]) {
        let p = out.join(name);
        host_trainer::files::write_atomic(&p, |w| std::io::Write::write_all(w, &data))
            .map_err(host_trainer::files::FileError::io(&p))?;
    }
    Ok(entries)
}
