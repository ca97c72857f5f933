//! The recorded input stream: a file of timestamped readings that the host writes and the
//! firmware replays through the engine, so that host and chip can be compared output by
//! output. Defined here, beside the blob, so that the writer (`calib record`) and every reader
//! (the Cortex-M4 firmware, this crate's golden test) agree on one layout.
//!
//! Layout, little endian: `"PIIN"`, the sample count (`u32`), the channel count (`u16`), then
//! per sample the time in milliseconds (`u64`) and one `f32` per channel. A time with
//! [`REFERENCE_FLAG`](crate::recording::REFERENCE_FLAG) set is not a reading but a reference point for the reading at that
//! time (its value in the first channel, the others zero), given to `Engine::reference`.
//! Reading is zero-copy and bounds-checked; writing fills caller-provided buffers (no
//! allocation).

use crate::anchor::{Recalibration, ReferenceError};
use crate::engine::Output;
use crate::input::InputError;

/// One result of [`crate::Engine::push`] as a line of the comparison format the host writes
/// (`calib record`'s `expected.txt`) and the firmware prints: `o <i> <value_q16> <delta_q16>
/// <confidence> <alarms> <lower_q16> <upper_q16>` for an output, `e <i> <fault code>` for a
/// refused reading.
pub struct OutputLine<'r>(pub usize, pub &'r Result<Output, InputError>);

impl core::fmt::Display for OutputLine<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let i = self.0;
        match self.1 {
            Ok(o) => write!(
                f,
                "o {i} {} {} {} {} {} {}",
                o.value_q16,
                o.delta_q16,
                o.confidence.code(),
                o.alarms.0,
                o.lower_q16,
                o.upper_q16
            ),
            Err(e) => write!(f, "e {i} {}", e.code()),
        }
    }
}

/// One result of [`crate::Engine::reference`] as a line of the comparison format: `r <i>
/// <gain_q16> <offset_q16> <width_q16>` for the fitted correction, `f <i> <error code>` for a
/// refused point.
pub struct ReferenceLine<'r>(pub usize, pub &'r Result<Recalibration, ReferenceError>);

impl core::fmt::Display for ReferenceLine<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let i = self.0;
        match self.1 {
            Ok(c) => write!(f, "r {i} {} {} {}", c.gain_q16, c.offset_q16, c.width_q16),
            Err(e) => write!(f, "f {i} {}", e.code()),
        }
    }
}

/// Set in an entry's time: the entry is a reference point, not a reading.
pub const REFERENCE_FLAG: u64 = 1 << 63;

/// One entry of a recording.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Entry {
    /// A reading taken at this time (the readings are in the caller's buffer).
    Reading {
        /// Milliseconds.
        time_ms: u64,
    },
    /// A reference measurement for the reading at this time.
    Reference {
        /// Milliseconds.
        time_ms: u64,
        /// The true value, engineering units.
        value: f32,
    },
}

/// First four bytes of a recording.
pub const MAGIC: [u8; 4] = *b"PIIN";
/// Bytes before the first sample.
pub const HEADER_BYTES: usize = 10;

/// Why bytes are not a recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum RecordingError {
    /// Shorter than the header, or does not start with [`MAGIC`].
    NotARecording,
    /// More channels than the reader's buffer holds.
    TooManyChannels {
        /// Channels in the recording.
        channels: u16,
        /// Channels the reader accepts.
        capacity: u16,
    },
    /// The length is not the header plus the stated samples.
    WrongLength {
        /// Bytes expected from the header.
        expected: usize,
        /// Bytes present.
        found: usize,
    },
}

impl core::fmt::Display for RecordingError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            RecordingError::NotARecording => {
                write!(
                    f,
                    "not a recording: it does not start with \"PIIN\" and a header"
                )
            }
            RecordingError::TooManyChannels { channels, capacity } => write!(
                f,
                "{channels} channels, above the reader's capacity {capacity}"
            ),
            RecordingError::WrongLength { expected, found } => write!(
                f,
                "{found} bytes where the header's sample count needs {expected}"
            ),
        }
    }
}

impl core::error::Error for RecordingError {}

/// A checked recording over borrowed bytes.
#[derive(Clone, Copy, Debug)]
pub struct Recording<'a> {
    bytes: &'a [u8],
    samples: usize,
    channels: usize,
}

/// Bytes of one sample with `channels` readings.
pub const fn sample_bytes(channels: usize) -> usize {
    8 + 4 * channels
}

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

impl<'a> Recording<'a> {
    /// Checks `bytes` as a recording of at most `max_channels` channels.
    pub fn parse(bytes: &'a [u8], max_channels: usize) -> Result<Self, RecordingError> {
        if bytes.len() < HEADER_BYTES || bytes[..4] != MAGIC {
            return Err(RecordingError::NotARecording);
        }
        let samples = le_u32(bytes, 4).ok_or(RecordingError::NotARecording)? as usize;
        let channels = u16::from_le_bytes([bytes[8], bytes[9]]);
        if usize::from(channels) > max_channels {
            return Err(RecordingError::TooManyChannels {
                channels,
                capacity: u16::try_from(max_channels).unwrap_or(u16::MAX),
            });
        }
        let channels = usize::from(channels);
        let expected = samples
            .checked_mul(sample_bytes(channels))
            .and_then(|n| n.checked_add(HEADER_BYTES))
            .ok_or(RecordingError::NotARecording)?;
        if bytes.len() != expected {
            return Err(RecordingError::WrongLength {
                expected,
                found: bytes.len(),
            });
        }
        Ok(Recording {
            bytes,
            samples,
            channels,
        })
    }

    /// Samples in the recording.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// Readings per sample.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Sample `i`: its time in milliseconds, with its readings written into `out[..channels]`
    /// (`None` past the end or when `out` is shorter than a sample).
    pub fn sample(&self, i: usize, out: &mut [f32]) -> Option<u64> {
        if i >= self.samples || out.len() < self.channels {
            return None;
        }
        let at = HEADER_BYTES + i * sample_bytes(self.channels);
        let time = u64::from_le_bytes(self.bytes.get(at..at + 8)?.try_into().ok()?);
        for (c, v) in out.iter_mut().take(self.channels).enumerate() {
            *v = f32::from_bits(le_u32(self.bytes, at + 8 + 4 * c)?);
        }
        Some(time)
    }
}

impl Recording<'_> {
    /// Entry `i`: a reading (written into `out[..channels]`) or a reference point (`None` as
    /// for [`Recording::sample`]).
    pub fn entry(&self, i: usize, out: &mut [f32]) -> Option<Entry> {
        let t = self.sample(i, out)?;
        Some(if t & REFERENCE_FLAG != 0 {
            Entry::Reference {
                time_ms: t & !REFERENCE_FLAG,
                value: out.first().copied().unwrap_or(f32::NAN),
            }
        } else {
            Entry::Reading { time_ms: t }
        })
    }
}

/// Writes a reference point for the reading at `time_ms` as an entry of `channels` values;
/// returns the bytes written, or None when `out` is too short or `channels` is 0.
pub fn write_reference(out: &mut [u8], time_ms: u64, value: f32, channels: usize) -> Option<usize> {
    let n = sample_bytes(channels);
    if channels == 0 || out.len() < n {
        return None;
    }
    out[..n].fill(0);
    out[..8].copy_from_slice(&(time_ms | REFERENCE_FLAG).to_le_bytes());
    out[8..12].copy_from_slice(&value.to_bits().to_le_bytes());
    Some(n)
}

/// Writes the header of a recording of `samples` samples of `channels` readings.
pub fn write_header(samples: u32, channels: u16) -> [u8; HEADER_BYTES] {
    let mut h = [0u8; HEADER_BYTES];
    h[..4].copy_from_slice(&MAGIC);
    h[4..8].copy_from_slice(&samples.to_le_bytes());
    h[8..].copy_from_slice(&channels.to_le_bytes());
    h
}

/// Writes one sample into `out` (at least [`sample_bytes`] long); returns the bytes written,
/// or None when `out` is too short.
pub fn write_sample(out: &mut [u8], time_ms: u64, readings: &[f32]) -> Option<usize> {
    let n = sample_bytes(readings.len());
    let out = out.get_mut(..n)?;
    out[..8].copy_from_slice(&time_ms.to_le_bytes());
    for (c, v) in readings.iter().enumerate() {
        out[8 + 4 * c..12 + 4 * c].copy_from_slice(&v.to_bits().to_le_bytes());
    }
    Some(n)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::string::ToString;

    #[test]
    fn a_written_recording_reads_back_and_bad_ones_are_refused() {
        let mut buf = [0u8; HEADER_BYTES + 2 * 16];
        buf[..HEADER_BYTES].copy_from_slice(&write_header(2, 2));
        let a = write_sample(&mut buf[HEADER_BYTES..], 1000, &[1.5, -2.0]).unwrap();
        write_sample(&mut buf[HEADER_BYTES + a..], 3000, &[f32::NAN, 4.0]).unwrap();
        let r = Recording::parse(&buf, 8).unwrap();
        assert_eq!((r.samples(), r.channels()), (2, 2));
        let mut x = [0.0f32; 8];
        assert_eq!(r.sample(0, &mut x), Some(1000));
        assert_eq!(&x[..2], &[1.5, -2.0]);
        assert_eq!(r.sample(1, &mut x), Some(3000));
        assert!(x[0].is_nan());
        assert_eq!(r.sample(2, &mut x), None);
        assert_eq!(r.sample(0, &mut x[..1]), None);
        assert_eq!(
            Recording::parse(&buf, 1).unwrap_err(),
            RecordingError::TooManyChannels {
                channels: 2,
                capacity: 1
            }
        );
        assert!(matches!(
            Recording::parse(&buf[..buf.len() - 1], 8),
            Err(RecordingError::WrongLength { .. })
        ));
        let mut other = buf;
        other[0] = b'X';
        assert_eq!(
            Recording::parse(&other, 8).unwrap_err(),
            RecordingError::NotARecording
        );
        assert_eq!(
            Recording::parse(&buf[..4], 8).unwrap_err(),
            RecordingError::NotARecording
        );
    }

    #[test]
    fn a_reference_entry_reads_back_as_one() {
        let mut buf = [0u8; HEADER_BYTES + 2 * 16];
        buf[..HEADER_BYTES].copy_from_slice(&write_header(2, 2));
        let a = write_sample(&mut buf[HEADER_BYTES..], 1000, &[1.5, -2.0]).unwrap();
        write_reference(&mut buf[HEADER_BYTES + a..], 1000, 3.25, 2).unwrap();
        let r = Recording::parse(&buf, 8).unwrap();
        let mut x = [0.0f32; 8];
        assert_eq!(r.entry(0, &mut x), Some(Entry::Reading { time_ms: 1000 }));
        assert_eq!(
            r.entry(1, &mut x),
            Some(Entry::Reference {
                time_ms: 1000,
                value: 3.25
            })
        );
        assert_eq!(write_reference(&mut [0u8; 8], 0, 1.0, 2), None);
        let fitted = Ok(Recalibration::IDENTITY);
        assert_eq!(ReferenceLine(7, &fitted).to_string(), "r 7 65536 0 65536");
        let refused = Err(ReferenceError::NoOutputAt { time_ms: 5 });
        assert_eq!(ReferenceLine(8, &refused).to_string(), "f 8 0");
    }
}
