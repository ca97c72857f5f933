//! Running the integer engine over a line on the host: the engine type that fits a blob,
//! times and readings of a series row by row, restarts at gaps.

use std::ops::Range;

use firmware_core::blob::BlobError;
use firmware_core::{EdgeEngine, InputError, Output, PaperEngine};
use host_trainer::data::Series;

/// The smallest engine type whose capacities hold a blob.
#[derive(Clone)]
pub enum AnyEngine<'a> {
    /// Sized for the `edge` preset.
    Edge(Box<EdgeEngine<'a>>),
    /// Sized for the `paper` preset.
    Paper(Box<PaperEngine<'a>>),
}

impl<'a> AnyEngine<'a> {
    /// Loads `bytes` into the smallest engine that holds it.
    pub fn load(bytes: &'a [u8]) -> Result<AnyEngine<'a>, BlobError> {
        match EdgeEngine::load(bytes) {
            Ok(e) => Ok(AnyEngine::Edge(Box::new(e))),
            Err(BlobError::OverCapacity { .. }) => {
                PaperEngine::load(bytes).map(|e| AnyEngine::Paper(Box::new(e)))
            }
            Err(e) => Err(e),
        }
    }

    /// [`AnyEngine::load`] with a refusal reported against the blob's `path`.
    pub fn open(
        bytes: &'a [u8],
        path: &std::path::Path,
    ) -> Result<AnyEngine<'a>, crate::ExportError> {
        AnyEngine::load(bytes).map_err(|error| crate::ExportError::Blob {
            path: path.to_path_buf(),
            error,
        })
    }

    /// Streams the rows before `rows` from their aligned start (see [`aligned_start`]), so
    /// that the next row pushed is `rows.start` with the float model's history and phase.
    pub fn warm_up(&mut self, series: &Series, rows: &Range<usize>) {
        let from = aligned_start(series, rows, self.receptive_field(), self.period());
        replay(self, series, from..rows.start, |_, _| {}, |_, _| {});
    }

    /// Feeds one reading.
    pub fn push(&mut self, time_ms: u64, values: &[f32]) -> Result<Output, InputError> {
        match self {
            AnyEngine::Edge(e) => e.push(time_ms, values),
            AnyEngine::Paper(e) => e.push(time_ms, values),
        }
    }

    /// A reference measurement for the latest reading (see `Engine::reference`).
    pub fn reference(
        &mut self,
        time_ms: u64,
        value: f32,
    ) -> Result<firmware_core::Recalibration, firmware_core::ReferenceError> {
        match self {
            AnyEngine::Edge(e) => e.reference(time_ms, value),
            AnyEngine::Paper(e) => e.reference(time_ms, value),
        }
    }

    /// Clears the latched alarms (what an operator's acknowledgement does).
    pub fn acknowledge(&mut self) {
        match self {
            AnyEngine::Edge(e) => e.acknowledge(),
            AnyEngine::Paper(e) => e.acknowledge(),
        }
    }

    /// The reading as the engine quantizes it (int16 input units), or its fault.
    pub fn quantize(&self, values: &[f32]) -> Result<Vec<i16>, InputError> {
        match self {
            AnyEngine::Edge(e) => e.quantize(values).map(|x| x.to_vec()),
            AnyEngine::Paper(e) => e.quantize(values).map(|x| x.to_vec()),
        }
    }

    /// Receptive field of the loaded model.
    pub fn receptive_field(&self) -> usize {
        match self {
            AnyEngine::Edge(e) => e.receptive_field(),
            AnyEngine::Paper(e) => e.receptive_field(),
        }
    }

    /// The key pattern's period (samples).
    pub fn period(&self) -> usize {
        match self {
            AnyEngine::Edge(e) => e.period(),
            AnyEngine::Paper(e) => e.period(),
        }
    }

    /// The run the blob was exported from (`Model::run_id`; 0 unknown).
    pub fn run_id(&self) -> u64 {
        match self {
            AnyEngine::Edge(e) => e.model().run_id,
            AnyEngine::Paper(e) => e.model().run_id,
        }
    }

    /// The loaded model's input description (sampling, gap limit, bridging).
    pub fn model_input(&self) -> firmware_core::model::Input<'a> {
        match self {
            AnyEngine::Edge(e) => e.model().input,
            AnyEngine::Paper(e) => e.model().input,
        }
    }

    /// Name and `size_of` of the engine type in use (its whole RAM: rings, counters and the
    /// model's descriptors; the weights stay in the blob).
    pub fn kind(&self) -> (&'static str, usize) {
        match self {
            AnyEngine::Edge(_) => ("EdgeEngine", std::mem::size_of::<EdgeEngine<'_>>()),
            AnyEngine::Paper(_) => ("PaperEngine", std::mem::size_of::<PaperEngine<'_>>()),
        }
    }
}

/// Time of row `row` in milliseconds since the series' first row.
pub fn time_ms(series: &Series, row: usize) -> u64 {
    let t0 = series.time_s.first().copied().unwrap_or(0.0);
    ((series.time_s[row] - t0) * 1000.0).round().max(0.0) as u64
}

/// The raw readings of row `row`, in channel order.
pub fn readings(series: &Series, row: usize) -> Vec<f32> {
    series.inputs.iter().map(|ch| ch[row]).collect()
}

/// First row to stream from so that every row of `rows` has a full receptive field behind
/// it and the engine's sample index has the phase the float model gives it (counted from
/// the segment start): the segment start, moved forward by whole periods.
pub fn aligned_start(series: &Series, rows: &Range<usize>, rf: usize, period: usize) -> usize {
    let seg = series
        .segments
        .iter()
        .find(|s| s.contains(&rows.start))
        .map_or(0, |s| s.start);
    let want = rows.start.saturating_sub(rf);
    if want <= seg {
        return seg;
    }
    seg + (want - seg) / period.max(1) * period.max(1)
}

/// Replays rows `from..to` through `engine`, calling `each(row, output)` for every row of
/// `keep`. A gap or a clock going backwards restarts the engine and the row is pushed again,
/// as the engine's contract says. Readings the engine refuses for other reasons give `None`.
/// A latched alarm (step, decoupling) is acknowledged right after the output that raised it,
/// as an operator would, so that every later alarm is a new event (and counted as one).
pub fn replay(
    engine: &mut AnyEngine<'_>,
    series: &Series,
    rows: Range<usize>,
    mut each: impl FnMut(usize, Option<Output>),
    modify: impl Fn(usize, &mut [f32]),
) {
    for row in rows {
        let t = time_ms(series, row);
        let mut x = readings(series, row);
        modify(row, &mut x);
        let out = match engine.push(t, &x) {
            Err(InputError::Gap { .. } | InputError::ClockBackwards { .. }) => {
                engine.push(t, &x).ok()
            }
            r => r.ok(),
        };
        let latched = firmware_core::Alarms(
            firmware_core::Alarms::STEP.0 | firmware_core::Alarms::DECOUPLED.0,
        );
        if out.is_some_and(|o| o.alarms.0 & latched.0 != 0) {
            engine.acknowledge();
        }
        each(row, out);
    }
}
