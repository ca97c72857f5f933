//! Fixed-point number conventions.
//!
//! Values that cross the host/firmware boundary (normalised inputs, calibrated outputs) are
//! Q-format integers: a real value `v` is stored as `round(v * 2^FRAC_BITS)`. Keeping the
//! convention in one place means the host-side pipeline and the firmware round identically.

/// Fractional bits of the Q16.16 format used for engineering values at the interface.
pub const Q16_FRAC_BITS: u32 = 16;

/// Converts a real value to Q16.16 with round-half-away-from-zero, saturating at the
/// `i32` range. Non-finite inputs map to `None` so that callers must treat them as faults.
pub fn to_q16(value: f32) -> Option<i32> {
    if !value.is_finite() {
        return None;
    }
    let scaled = value * (1u32 << Q16_FRAC_BITS) as f32;
    let rounded = if scaled >= 0.0 {
        scaled + 0.5
    } else {
        scaled - 0.5
    };
    // `as` saturates on overflow for float-to-int casts, which is the behaviour we want.
    Some(rounded as i32)
}

/// Converts a Q16.16 integer back to a real value.
pub fn from_q16(value: i32) -> f32 {
    value as f32 / (1u32 << Q16_FRAC_BITS) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_within_half_an_lsb() {
        for &v in &[0.0f32, 1.0, -1.0, 2.5, -7.5, 123.456] {
            let q = to_q16(v).unwrap();
            assert!((from_q16(q) - v).abs() <= 0.5 / 65536.0 + v.abs() * 1e-7);
        }
    }

    #[test]
    fn rounding_and_saturation() {
        assert_eq!(to_q16(1.5 / 65536.0), Some(2));
        assert_eq!(to_q16(-1.5 / 65536.0), Some(-2));
        assert_eq!(to_q16(1.0e9), Some(i32::MAX));
        assert_eq!(to_q16(-1.0e9), Some(i32::MIN));
        assert_eq!(to_q16(f32::NAN), None);
        assert_eq!(to_q16(f32::INFINITY), None);
    }
}
