//! The stuck-reading alarm's length: a reading that keeps one quantized value longer than the
//! clean streams ever did is frozen (a transmitter that stopped updating, a held output). The
//! length is the longest such run on the clean streams (the target's parts and any `--history`),
//! times a margin, so a coarse or slow sensor gets a longer one and a noisy one a short one.

use std::path::Path;

use crate::ExportError;
use crate::history::CleanStreams;
use crate::replay::{self, AnyEngine};

/// The alarm's length is this many times the longest clean run.
pub const STUCK_MARGIN: usize = 2;
/// Shortest length: a few samples of one value happen on any sensor.
pub const STUCK_MIN: usize = 10;

/// The longest run of samples (after the first of a run) whose quantized principal input
/// equals the one before, on the clean `streams`, within each gap-free segment.
pub fn longest_clean_run(bytes: &[u8], streams: &CleanStreams<'_>) -> Result<usize, ExportError> {
    let engine = AnyEngine::open(bytes, Path::new("<built blob>"))?;
    let mut longest = 0usize;
    streams.visit(|series, rows, _| {
        let starts = series.segment_starts();
        let (mut run, mut last): (usize, Option<i16>) = (0, None);
        for row in rows {
            let x = engine
                .quantize(&replay::readings(series, row))
                .ok()
                .and_then(|q| q.first().copied());
            let fresh = row == 0 || starts.get(row) != starts.get(row - 1);
            run = match (x, last) {
                (Some(a), Some(b)) if a == b && !fresh => run + 1,
                _ => 0,
            };
            last = x;
            longest = longest.max(run);
        }
        Ok(())
    })?;
    Ok(longest)
}

/// `Monitors::stuck_after` for a longest clean run of `longest` samples: [`STUCK_MARGIN`]
/// times it, at least [`STUCK_MIN`]; 0 (off) when that does not fit the field.
pub fn stuck_after(longest: usize) -> u16 {
    u16::try_from((STUCK_MARGIN * longest).max(STUCK_MIN)).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_length_doubles_the_longest_clean_run_within_bounds() {
        assert_eq!(stuck_after(0), STUCK_MIN as u16);
        assert_eq!(stuck_after(4), STUCK_MIN as u16);
        assert_eq!(stuck_after(40), 80);
        assert_eq!(stuck_after(40_000), 0);
    }
}
