//! A blob as a C header: the bytes as an aligned `const` array, with the model's channel order,
//! sampling interval, run id and format version as defines, for firmware that is built with a
//! C toolchain (`calib export --c-array model.h`; the C interface is `targets/c-abi`).

use std::fmt::Write;
use std::path::Path;

use firmware_core::blob::{self, FORMAT_VERSION};
use firmware_core::model::Model;
use host_trainer::pipeline::PipelineError;
use host_trainer::run::RunDir;

use crate::ExportError;

/// What the header says besides the bytes.
#[derive(Clone, Debug)]
pub struct CArrayInfo<'a> {
    /// The model's input channels, in the order `calib_push` takes them.
    pub channels: &'a [String],
    /// Sampling interval, ms.
    pub dt_ms: u32,
    /// The run id in the blob.
    pub run_id: u64,
    /// The engine type the blob needs: `EDGE` (also `tiny` blobs) or `PAPER`.
    pub preset: &'static str,
    /// Per channel, the lowest and highest reading the engine accepts (engineering units):
    /// outside them a reading is refused as out of range (and bridged).
    pub input_ranges: Vec<(f64, f64)>,
    /// The output's unit (the schema's `[quantity] unit`), when given.
    pub unit: Option<String>,
    /// The output's limits (engineering units), when the schema gives them.
    pub limits: (Option<f64>, Option<f64>),
}

/// A C identifier fragment of a column name: letters and digits kept (upper case), anything
/// else an underscore.
fn ident(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_uppercase()
            } else {
                '_'
            }
        })
        .collect()
}

/// A C string literal of `s` (quotes and backslashes escaped, non-ASCII as octal).
fn c_string(s: &str) -> String {
    let mut out = String::from("\"");
    for b in s.bytes() {
        match b {
            b'"' | b'\\' => {
                out.push('\\');
                out.push(b as char);
            }
            0x20..=0x7e => out.push(b as char),
            _ => {
                let _ = write!(out, "\\{b:03o}");
            }
        }
    }
    out.push('"');
    out
}

/// The header text for `blob`.
pub fn c_array(blob: &[u8], info: &CArrayInfo<'_>) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "/* A calibration blob written by `calib export --c-array`: pass calib_model_blob and\n   CALIB_MODEL_BLOB_BYTES to calib_init (targets/c-abi/include/calib.h); the array must stay\n   where it is while the engine runs (the engine reads its weights in place). */"
    );
    s.push_str("#ifndef CALIB_MODEL_H\n#define CALIB_MODEL_H\n\n#include <stdint.h>\n\n");
    let _ = writeln!(s, "#define CALIB_MODEL_FORMAT_VERSION {FORMAT_VERSION}");
    let _ = writeln!(s, "#define CALIB_MODEL_BLOB_BYTES {}", blob.len());
    let _ = writeln!(s, "#define CALIB_MODEL_RUN_ID 0x{:016x}ULL", info.run_id);
    let _ = writeln!(
        s,
        "/* Push one reading every CALIB_MODEL_DT_MS: each the same kind of value (an instantaneous\n   reading or an average over the interval) as the training file's rows; a step of more\n   than 1.5 intervals restarts the engine. */"
    );
    let _ = writeln!(s, "#define CALIB_MODEL_DT_MS {}", info.dt_ms);
    let _ = writeln!(
        s,
        "/* The engine this blob needs, and its state buffer's size (from calib.h: include it first). */"
    );
    let _ = writeln!(s, "#define CALIB_MODEL_PRESET CALIB_PRESET_{}", info.preset);
    let _ = writeln!(
        s,
        "#define CALIB_MODEL_STATE_BYTES CALIB_{}_STATE_BYTES",
        info.preset
    );
    let _ = writeln!(
        s,
        "/* Input channels in calib_push order, in the engineering units of the training file's\n   columns (the principal first, then the temperature, then the auxiliaries). */"
    );
    let _ = writeln!(s, "#define CALIB_MODEL_CHANNELS {}", info.channels.len());
    for (i, name) in info.channels.iter().enumerate() {
        let _ = writeln!(s, "#define CALIB_MODEL_CHANNEL_{} {i}", ident(name));
        let _ = writeln!(s, "#define CALIB_MODEL_CHANNEL_{i}_NAME {}", c_string(name));
        if let Some((lo, hi)) = info.input_ranges.get(i) {
            let _ = writeln!(s, "#define CALIB_MODEL_CHANNEL_{i}_MIN {lo:.6e}f");
            let _ = writeln!(s, "#define CALIB_MODEL_CHANNEL_{i}_MAX {hi:.6e}f");
        }
    }
    if let Some(unit) = &info.unit {
        let _ = writeln!(
            s,
            "/* The calibrated value's unit, and the limits the engine clamps it to. */"
        );
        let _ = writeln!(s, "#define CALIB_MODEL_UNIT {}", c_string(unit));
    }
    if let Some(lo) = info.limits.0 {
        let _ = writeln!(s, "#define CALIB_MODEL_VALUE_MIN {lo:.6e}f");
    }
    if let Some(hi) = info.limits.1 {
        let _ = writeln!(s, "#define CALIB_MODEL_VALUE_MAX {hi:.6e}f");
    }
    s.push_str(
        "\nstatic const uint8_t calib_model_blob[CALIB_MODEL_BLOB_BYTES] __attribute__((aligned(8))) = {\n",
    );
    for chunk in blob.chunks(16) {
        s.push_str("   ");
        for b in chunk {
            let _ = write!(s, " 0x{b:02x},");
        }
        s.push('\n');
    }
    s.push_str("};\n\n#endif /* CALIB_MODEL_H */\n");
    s
}

/// The header of `blob`, exported from the run in `run` (its channel names).
pub fn for_run(run: &Path, blob: &[u8]) -> Result<String, ExportError> {
    let dir = RunDir(run.to_path_buf());
    let norm = dir.load_norm().map_err(PipelineError::from)?;
    let quantity = dir
        .load_info()
        .map_err(PipelineError::from)?
        .target
        .schema
        .quantity;
    let err = |error| ExportError::Blob {
        path: run.to_path_buf(),
        error,
    };
    let info = crate::inspect::inspect_bytes(blob).map_err(err)?;
    let model: Model<'_> = blob::open(blob, &crate::inspect::UNLIMITED)
        .and_then(|b| b.decode())
        .map_err(err)?;
    let edge = firmware_core::EdgeEngine::CAPACITY.dims;
    let preset = if info.dims.exceeding(&edge).is_none() {
        "EDGE"
    } else {
        "PAPER"
    };
    Ok(c_array(
        blob,
        &CArrayInfo {
            channels: &norm.channels,
            dt_ms: info.dt_ms,
            run_id: info.run_id,
            preset,
            input_ranges: crate::inspect::input_ranges(&model),
            unit: quantity.unit,
            limits: (quantity.lower_limit, quantity.upper_limit),
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_holds_every_byte_and_the_channel_order() {
        let blob: Vec<u8> = (0..40u8).collect();
        let channels = vec![
            "raw".to_string(),
            "temp body".to_string(),
            "a\"b".to_string(),
        ];
        let h = c_array(
            &blob,
            &CArrayInfo {
                channels: &channels,
                dt_ms: 2000,
                run_id: 0xabc,
                preset: "EDGE",
                input_ranges: vec![(-1.5, 2.5); 3],
                unit: Some("mg/m3".into()),
                limits: (Some(0.0), None),
            },
        );
        assert!(h.contains("#define CALIB_MODEL_UNIT \"mg/m3\""), "{h}");
        assert!(
            h.contains("#define CALIB_MODEL_VALUE_MIN 0.000000e0f"),
            "{h}"
        );
        assert!(!h.contains("CALIB_MODEL_VALUE_MAX"), "{h}");
        assert!(h.contains("#define CALIB_MODEL_PRESET CALIB_PRESET_EDGE"));
        assert!(h.contains("#define CALIB_MODEL_STATE_BYTES CALIB_EDGE_STATE_BYTES"));
        assert!(
            h.contains("#define CALIB_MODEL_CHANNEL_1_MIN -1.500000e0f"),
            "{h}"
        );
        assert!(h.contains("#define CALIB_MODEL_CHANNEL_2_MAX 2.500000e0f"));
        assert!(h.contains("#define CALIB_MODEL_BLOB_BYTES 40"));
        assert!(h.contains("#define CALIB_MODEL_CHANNEL_TEMP_BODY 1"));
        assert!(h.contains("#define CALIB_MODEL_CHANNEL_2_NAME \"a\\\"b\""));
        assert!(h.contains("#define CALIB_MODEL_RUN_ID 0x0000000000000abcULL"));
        assert!(h.contains("__attribute__((aligned(8)))"));
        // Every byte, in order, once.
        let bytes: Vec<u8> = h
            .split("0x")
            .skip(2)
            .filter_map(|t| u8::from_str_radix(t.get(..2)?, 16).ok())
            .collect();
        assert_eq!(bytes, blob);
    }
}
