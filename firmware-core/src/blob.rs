//! The weight blob container: a fixed little-endian header, then a postcard payload.
//!
//! ```text
//! offset size field
//!  0     4    magic "PICB"
//!  4     2    format version (u16)
//!  6    16    model dimensions: 8 x u16 (see `Dims`)
//! 22     4    payload length in bytes (u32)
//! 26     4    CRC-32 of the payload (u32)
//! 30     4    CRC-32 of bytes 0..30 (u32)
//! 34     ...  payload (postcard)
//! ```
//!
//! The header is plain bytes so that a loader can refuse a blob, for its version or for
//! dimensions above the engine's compile-time capacities, before decoding anything. Both CRCs
//! are CRC-32/ISO-HDLC, which detects every single-bit error: a flip anywhere in a blob is
//! refused. Decoding borrows from the input, so a blob in flash (`&'static [u8]`) is not
//! copied. Nothing here allocates or panics on any input.

use serde::{Deserialize, Serialize};

/// First four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"PICB";
/// Version of the layout this crate reads and writes (the history is in docs/firmware.md:
/// 2 added the shipped correction, 3 the step detector, 4 the staged probe, 5 the step noise
/// model, 6 the gap limit and bridge length, 7 the run's identity, 8 the prediction interval,
/// 9 the activation tables in the engine instead of the blob, 10 the step predictor's six lags
/// and weights that follow the noise ratio).
pub const FORMAT_VERSION: u16 = 11;
/// Bytes before the payload.
pub const HEADER_LEN: usize = 34;

/// Where each header field lies (the table above), for the loader, the writer and the tools
/// that read a header's bytes (`calib inspect`).
pub mod field {
    use core::ops::Range;
    /// [`super::MAGIC`].
    pub const MAGIC: Range<usize> = 0..4;
    /// [`super::FORMAT_VERSION`], u16.
    pub const VERSION: Range<usize> = 4..6;
    /// [`super::Dims`], 8 x u16.
    pub const DIMS: Range<usize> = 6..22;
    /// Payload length, u32.
    pub const PAYLOAD_LEN: Range<usize> = 22..26;
    /// CRC-32 of the payload, u32.
    pub const PAYLOAD_CRC: Range<usize> = 26..30;
    /// CRC-32 of the header before it, u32.
    pub const HEADER_CRC: Range<usize> = 30..34;
}

const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Model dimensions, checked against the engine's capacities at load time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Dims {
    /// Input channels.
    pub channels: u16,
    /// Width of each CNN stream.
    pub cnn_width: u16,
    /// Largest CNN kernel.
    pub kernel_max: u16,
    /// Hidden width `d`.
    pub d_model: u16,
    /// Attention heads.
    pub heads: u16,
    /// Attention blocks.
    pub blocks: u16,
    /// Most key slots of any block (self included).
    pub max_slots: u16,
    /// Receptive field, samples.
    pub window: u16,
}

impl Dims {
    fn to_bytes(self) -> [u8; 16] {
        let f = [
            self.channels,
            self.cnn_width,
            self.kernel_max,
            self.d_model,
            self.heads,
            self.blocks,
            self.max_slots,
            self.window,
        ];
        let mut out = [0u8; 16];
        for (chunk, v) in out.chunks_exact_mut(2).zip(f) {
            chunk.copy_from_slice(&v.to_le_bytes());
        }
        out
    }

    fn from_bytes(b: &[u8; 16]) -> Dims {
        let mut f = [0u16; 8];
        for (v, chunk) in f.iter_mut().zip(b.chunks_exact(2)) {
            *v = u16::from_le_bytes([chunk[0], chunk[1]]);
        }
        Dims {
            channels: f[0],
            cnn_width: f[1],
            kernel_max: f[2],
            d_model: f[3],
            heads: f[4],
            blocks: f[5],
            max_slots: f[6],
            window: f[7],
        }
    }

    /// The first dimension that exceeds `capacity`, as `(name, found, max)`.
    pub fn exceeding(&self, capacity: &Dims) -> Option<(&'static str, u16, u16)> {
        let pairs = [
            ("channels", self.channels, capacity.channels),
            ("cnn_width", self.cnn_width, capacity.cnn_width),
            ("kernel_max", self.kernel_max, capacity.kernel_max),
            ("d_model", self.d_model, capacity.d_model),
            ("heads", self.heads, capacity.heads),
            ("blocks", self.blocks, capacity.blocks),
            ("max_slots", self.max_slots, capacity.max_slots),
            ("window", self.window, capacity.window),
        ];
        pairs.into_iter().find(|(_, found, max)| found > max)
    }
}

/// Why a blob was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum BlobError {
    /// Fewer bytes than the header, or than the header says the payload has.
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        found: usize,
    },
    /// More bytes than header plus payload.
    TrailingBytes {
        /// Bytes expected.
        expected: usize,
        /// Bytes given.
        found: usize,
    },
    /// Not a blob: the first four bytes are not [`MAGIC`].
    BadMagic,
    /// A blob of another format version.
    UnsupportedVersion {
        /// Version found.
        found: u16,
        /// Version this crate reads.
        supported: u16,
    },
    /// The header's CRC does not match: the header is corrupted.
    HeaderCorrupted,
    /// The payload's CRC does not match: the payload is corrupted.
    PayloadCorrupted,
    /// A model dimension exceeds the engine's compile-time capacity.
    OverCapacity {
        /// Which dimension.
        dimension: &'static str,
        /// Its value in the blob.
        found: u16,
        /// The engine's capacity.
        capacity: u16,
    },
    /// The payload decodes, but a shape or count in it disagrees with the header or with
    /// another part of the payload.
    Inconsistent {
        /// Which part of the payload (`blocks.qkv`, `monitors.step_noise`, ...).
        field: &'static str,
    },
    /// The payload decodes and its shapes agree, but a number lies outside what an export
    /// writes (a requantization multiplier not normalised or its shift out of range, a
    /// threshold at or below zero): the blob was edited or made by another tool.
    Implausible {
        /// Which field.
        field: &'static str,
    },
    /// The output buffer is too small to write the blob into.
    BufferTooSmall,
    /// The payload's CRC matches but it does not decode as this format version's model (made
    /// by another tool, or a bug in the exporter).
    Undecodable,
}

impl BlobError {
    /// The error as a number (0 truncated, 1 trailing bytes, 2 bad magic, 3 unsupported
    /// version, 4 header corrupted, 5 payload corrupted, 6 over capacity, 7 inconsistent,
    /// 8 implausible, 9 buffer too small, 10 undecodable), for compact logs and the C
    /// interface. The codes are stable: a new variant takes the next number.
    pub const fn code(self) -> u8 {
        match self {
            BlobError::Truncated { .. } => 0,
            BlobError::TrailingBytes { .. } => 1,
            BlobError::BadMagic => 2,
            BlobError::UnsupportedVersion { .. } => 3,
            BlobError::HeaderCorrupted => 4,
            BlobError::PayloadCorrupted => 5,
            BlobError::OverCapacity { .. } => 6,
            BlobError::Inconsistent { .. } => 7,
            BlobError::Implausible { .. } => 8,
            BlobError::BufferTooSmall => 9,
            BlobError::Undecodable => 10,
        }
    }
}

impl core::fmt::Display for BlobError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            BlobError::Truncated { needed, found } => write!(
                f,
                "truncated: {found} bytes where the header needs {needed} (an incomplete copy or flash write?)"
            ),
            BlobError::TrailingBytes { expected, found } => write!(
                f,
                "{found} bytes where the header says {expected}: extra bytes after the payload"
            ),
            BlobError::BadMagic => write!(f, "not a blob: it does not start with \"PICB\""),
            BlobError::UnsupportedVersion { found, supported } => write!(
                f,
                "blob format version {found}, this build reads version {supported}: re-export it with this version"
            ),
            BlobError::HeaderCorrupted => write!(f, "header corrupted (header CRC-32 mismatch)"),
            BlobError::PayloadCorrupted => {
                write!(f, "payload corrupted (payload CRC-32 mismatch)")
            }
            BlobError::OverCapacity {
                dimension,
                found,
                capacity,
            } => write!(
                f,
                "model dimension {dimension} is {found}, above this engine's capacity {capacity}: use a larger engine type"
            ),
            BlobError::Inconsistent { field } => write!(
                f,
                "payload field {field} disagrees with the header or the rest of the payload: re-export the blob"
            ),
            BlobError::Implausible { field } => write!(
                f,
                "payload field {field} holds a value no export writes (edited, or made by another tool): re-export the blob"
            ),
            BlobError::BufferTooSmall => write!(f, "output buffer too small for the blob"),
            BlobError::Undecodable => write!(
                f,
                "payload does not decode as a format-version-{FORMAT_VERSION} model (made by another tool?): re-export the blob"
            ),
        }
    }
}

impl core::error::Error for BlobError {}

/// A checked blob: its header fields and the payload bytes (borrowed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Blob<'a> {
    /// Model dimensions.
    pub dims: Dims,
    /// The postcard payload.
    pub payload: &'a [u8],
}

fn u32_at(bytes: &[u8], at: usize) -> u32 {
    let mut b = [0u8; 4];
    if let Some(s) = bytes.get(at..at + 4) {
        b.copy_from_slice(s);
    }
    u32::from_le_bytes(b)
}

/// Checks a blob's header and CRCs and that its dimensions fit `capacity`.
pub fn open<'a>(bytes: &'a [u8], capacity: &Dims) -> Result<Blob<'a>, BlobError> {
    let header = bytes.get(..HEADER_LEN).ok_or(BlobError::Truncated {
        needed: HEADER_LEN,
        found: bytes.len(),
    })?;
    if header[field::MAGIC] != MAGIC {
        return Err(BlobError::BadMagic);
    }
    // The CRC first: a flipped bit in the version field is corruption, not an old blob.
    if CRC.checksum(&header[..field::HEADER_CRC.start]) != u32_at(header, field::HEADER_CRC.start) {
        return Err(BlobError::HeaderCorrupted);
    }
    let version = u16::from_le_bytes([
        header[field::VERSION.start],
        header[field::VERSION.start + 1],
    ]);
    if version != FORMAT_VERSION {
        return Err(BlobError::UnsupportedVersion {
            found: version,
            supported: FORMAT_VERSION,
        });
    }
    let mut dims_bytes = [0u8; 16];
    dims_bytes.copy_from_slice(&header[field::DIMS]);
    let dims = Dims::from_bytes(&dims_bytes);
    let payload_len = u32_at(header, field::PAYLOAD_LEN.start) as usize;
    let total = HEADER_LEN.saturating_add(payload_len);
    if bytes.len() < total {
        return Err(BlobError::Truncated {
            needed: total,
            found: bytes.len(),
        });
    }
    if bytes.len() > total {
        return Err(BlobError::TrailingBytes {
            expected: total,
            found: bytes.len(),
        });
    }
    let payload = &bytes[HEADER_LEN..];
    if CRC.checksum(payload) != u32_at(header, field::PAYLOAD_CRC.start) {
        return Err(BlobError::PayloadCorrupted);
    }
    if let Some((dimension, found, cap)) = dims.exceeding(capacity) {
        return Err(BlobError::OverCapacity {
            dimension,
            found,
            capacity: cap,
        });
    }
    Ok(Blob { dims, payload })
}

/// The payload CRC a blob's header records (what `calib inspect` prints to identify it), or
/// `None` for fewer bytes than the header.
pub fn payload_crc(bytes: &[u8]) -> Option<u32> {
    let b = bytes.get(field::PAYLOAD_CRC)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

impl<'a> Blob<'a> {
    /// Decodes the payload, borrowing byte slices from the blob (no copy of the weights).
    pub fn decode<T: Deserialize<'a>>(&self) -> Result<T, BlobError> {
        postcard::from_bytes(self.payload).map_err(|_| BlobError::Undecodable)
    }
}

/// Writes a blob of `dims` and `payload` into `buf`, returning its length.
pub fn write<T: Serialize + ?Sized>(
    dims: &Dims,
    payload: &T,
    buf: &mut [u8],
) -> Result<usize, BlobError> {
    let body = buf.get_mut(HEADER_LEN..).ok_or(BlobError::BufferTooSmall)?;
    let payload_len = postcard::to_slice(payload, body)
        .map_err(|_| BlobError::BufferTooSmall)?
        .len();
    finish(dims, payload_len, buf)
}

/// Wraps an already serialized `payload` into a blob in `buf` (header and both CRCs): what a
/// tool that edits a payload's bytes (a fuzzer, a patcher) needs to reach the decoder.
pub fn wrap(dims: &Dims, payload: &[u8], buf: &mut [u8]) -> Result<usize, BlobError> {
    buf.get_mut(HEADER_LEN..HEADER_LEN + payload.len())
        .ok_or(BlobError::BufferTooSmall)?
        .copy_from_slice(payload);
    finish(dims, payload.len(), buf)
}

/// Writes the header for the `payload_len` payload bytes that follow it in `buf`.
fn finish(dims: &Dims, payload_len: usize, buf: &mut [u8]) -> Result<usize, BlobError> {
    let (head, body) = if buf.len() >= HEADER_LEN + payload_len {
        buf.split_at_mut(HEADER_LEN)
    } else {
        return Err(BlobError::BufferTooSmall);
    };
    let payload_crc = CRC.checksum(&body[..payload_len]);
    head[field::MAGIC].copy_from_slice(&MAGIC);
    head[field::VERSION].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    head[field::DIMS].copy_from_slice(&dims.to_bytes());
    head[field::PAYLOAD_LEN].copy_from_slice(&(payload_len as u32).to_le_bytes());
    head[field::PAYLOAD_CRC].copy_from_slice(&payload_crc.to_le_bytes());
    let header_crc = CRC.checksum(&head[..field::HEADER_CRC.start]);
    head[field::HEADER_CRC].copy_from_slice(&header_crc.to_le_bytes());
    Ok(HEADER_LEN + payload_len)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use proptest::prelude::*;
    use std::vec::Vec;

    /// A payload shaped like the model's: scales, a weight matrix borrowed from the blob.
    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Layer<'a> {
        rows: u16,
        cols: u16,
        shift: i8,
        multiplier: i32,
        #[serde(borrow)]
        weights: &'a [u8],
    }

    const CAP: Dims = Dims {
        channels: 8,
        cnn_width: 32,
        kernel_max: 15,
        d_model: 64,
        heads: 4,
        blocks: 4,
        max_slots: 32,
        window: 256,
    };

    fn dims() -> Dims {
        Dims {
            channels: 6,
            cnn_width: 16,
            kernel_max: 15,
            d_model: 32,
            heads: 2,
            blocks: 3,
            max_slots: 17,
            window: 239,
        }
    }

    fn sample_blob() -> Vec<u8> {
        let weights: Vec<u8> = (0..600u32).map(|i| (i * 37 % 251) as u8).collect();
        let layer = Layer {
            rows: 20,
            cols: 30,
            shift: -7,
            multiplier: 1_518_500_250,
            weights: &weights,
        };
        let mut buf = std::vec![0u8; 4096];
        let n = write(&dims(), &layer, &mut buf).unwrap();
        buf.truncate(n);
        buf
    }

    #[test]
    fn round_trip_borrows_the_weights() {
        let bytes = sample_blob();
        let blob = open(&bytes, &CAP).unwrap();
        assert_eq!(blob.dims, dims());
        let layer: Layer<'_> = blob.decode().unwrap();
        assert_eq!((layer.rows, layer.cols, layer.shift), (20, 30, -7));
        assert_eq!(layer.weights.len(), 600);
        // The weights point into the blob itself: nothing was copied.
        let range = bytes.as_ptr_range();
        assert!(range.contains(&layer.weights.as_ptr()));
    }

    #[test]
    fn every_single_bit_flip_is_refused() {
        let bytes = sample_blob();
        for i in 0..bytes.len() {
            for bit in 0..8 {
                let mut b = bytes.clone();
                b[i] ^= 1 << bit;
                assert!(
                    open(&b, &CAP).is_err(),
                    "flip of bit {bit} in byte {i} accepted"
                );
            }
        }
    }

    #[test]
    fn every_truncation_and_extension_is_refused() {
        let bytes = sample_blob();
        for n in 0..bytes.len() {
            assert!(
                matches!(
                    open(&bytes[..n], &CAP),
                    Err(BlobError::Truncated { .. } | BlobError::BadMagic)
                ),
                "truncation to {n} bytes"
            );
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(matches!(
            open(&longer, &CAP),
            Err(BlobError::TrailingBytes { .. })
        ));
    }

    #[test]
    fn other_versions_and_oversized_models_are_refused_by_kind() {
        // Version 1 (before the shipped correction), 2 (before the step detector), 3 (a probe
        // every fourth sample in one piece), 4 (the step detector's noise per stratum), 5 (no
        // gap limit and bridge length in the blob), 6 (no run identity), 7 (no interval), 8
        // (the activation tables in the blob), 9 (three lags, fixed weights), 10 (no
        // decoupling detector) and a future one are refused.
        for v in [1u8, 2, 3, 4, 5, 6, 7, 8, 9, 10, 12] {
            let mut b = sample_blob();
            b[4] = v;
            // The same version bit flipped without its CRC is corruption.
            assert_eq!(open(&b, &CAP), Err(BlobError::HeaderCorrupted));
            let crc = CRC.checksum(&b[..30]).to_le_bytes();
            b[30..34].copy_from_slice(&crc);
            assert_eq!(
                open(&b, &CAP),
                Err(BlobError::UnsupportedVersion {
                    found: u16::from(v),
                    supported: FORMAT_VERSION
                })
            );
        }
        let small = Dims { d_model: 16, ..CAP };
        assert_eq!(
            open(&sample_blob(), &small),
            Err(BlobError::OverCapacity {
                dimension: "d_model",
                found: 32,
                capacity: 16
            })
        );
        let mut tiny = [0u8; 40];
        assert_eq!(
            write(&dims(), &[0u8; 100][..], &mut tiny),
            Err(BlobError::BufferTooSmall)
        );
    }

    proptest! {
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            if let Ok(blob) = open(&bytes, &CAP) {
                let _ = blob.decode::<Layer<'_>>();
            }
        }

        #[test]
        fn random_bytes_behind_a_valid_header_never_panic(tail in proptest::collection::vec(any::<u8>(), 0..512)) {
            // A correct header and CRC around an arbitrary payload: decoding must fail cleanly.
            let mut buf = std::vec![0u8; HEADER_LEN + tail.len() + 8];
            let n = write(&dims(), &RawBytes(&tail), &mut buf).unwrap();
            let blob = open(&buf[..n], &CAP).unwrap();
            let _ = blob.decode::<Layer<'_>>();
        }
    }

    /// Serializes raw bytes without a length prefix (an arbitrary payload).
    struct RawBytes<'a>(&'a [u8]);

    impl Serialize for RawBytes<'_> {
        fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            use serde::ser::SerializeTuple;
            let mut t = s.serialize_tuple(self.0.len())?;
            for b in self.0 {
                t.serialize_element(b)?;
            }
            t.end()
        }
    }
}
