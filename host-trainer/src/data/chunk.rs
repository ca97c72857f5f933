//! Causal chunks (docs/design.md 3.3).
//!
//! The model is causal and its per-position outputs do not depend on where a chunk starts,
//! so one forward pass over `receptive_field - 1 + n` samples yields `n` predictions. A chunk
//! never reaches across a gap in the time column and never before the series start; where
//! less history exists than the receptive field needs (the start of a file or segment), the
//! outputs are computed from the history there is, as a streaming engine started at the
//! segment start computes them: sample indices count from the segment start, and nothing
//! exists before it (zeros for the convolutions, no keys for attention).

use std::ops::Range;

/// One forward pass worth of positions.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Chunk {
    /// First row of the input slice (context included).
    pub context_start: usize,
    /// Rows whose predictions this chunk yields; the input slice is `context_start..output.end`.
    pub output: Range<usize>,
    /// First row of the gap-free segment the chunk lies in: sample index 0 of the pattern.
    pub segment_start: usize,
}

impl Chunk {
    /// The input rows of this chunk.
    pub fn input(&self) -> Range<usize> {
        self.context_start..self.output.end
    }

    /// Sample index of the first input row, counted from the segment start.
    pub fn index_of_first(&self) -> i64 {
        (self.context_start - self.segment_start) as i64
    }
}

/// Cuts the output rows `outputs` into chunks of at most `max_outputs` predictions each.
///
/// `segments` are the gap-free runs of the series (see `Series::segments`); context is
/// taken from before `outputs.start` where it exists, since history is available at
/// deployment, but never across a segment boundary.
pub fn causal_chunks(
    outputs: Range<usize>,
    segments: &[Range<usize>],
    receptive_field: usize,
    max_outputs: usize,
) -> Vec<Chunk> {
    let history = receptive_field.saturating_sub(1);
    let step = max_outputs.max(1);
    let mut chunks = Vec::new();
    for seg in segments {
        let start = outputs.start.max(seg.start);
        let end = outputs.end.min(seg.end);
        let mut o = start;
        while o < end {
            let e = (o + step).min(end);
            let context_start = o.saturating_sub(history).max(seg.start);
            chunks.push(Chunk {
                context_start,
                output: o..e,
                segment_start: seg.start,
            });
            o = e;
        }
    }
    chunks
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_output_once_with_full_history_and_no_gap_crossing() {
        let segments = [0..50, 50..53, 53..200];
        let rf = 16;
        let chunks = causal_chunks(10..190, &segments, rf, 32);
        let mut seen = vec![0; 200];
        for c in &chunks {
            for i in c.output.clone() {
                seen[i] += 1;
            }
            assert!(c.output.len() <= 32);
            let seg = segments
                .iter()
                .find(|s| s.contains(&c.output.start))
                .unwrap();
            assert!(seg.start <= c.context_start && c.output.end <= seg.end);
            assert_eq!(c.segment_start, seg.start);
            // Full history where the segment has it, else all of the segment.
            assert_eq!(
                c.context_start,
                c.output.start.saturating_sub(rf - 1).max(seg.start)
            );
        }
        for (i, &s) in seen.iter().enumerate() {
            assert_eq!(s, usize::from((10..190).contains(&i)), "row {i}");
        }
        // Context before the requested outputs is used when it exists.
        assert_eq!(chunks[0].context_start, 0);
        assert_eq!(chunks[0].index_of_first(), 0);
    }

    #[test]
    fn series_shorter_than_the_receptive_field_still_chunks() {
        let chunks = causal_chunks(0..5, &[0..5], 256, 1000);
        assert_eq!(
            chunks,
            vec![Chunk {
                context_start: 0,
                output: 0..5,
                segment_start: 0
            }]
        );
    }
}
