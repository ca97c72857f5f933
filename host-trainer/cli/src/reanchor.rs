//! `predict --references` re-anchors with the device's own correction: the host's values go
//! through `firmware_core::Anchor` in Q16.16, so a reference point moves the host's
//! output exactly as `Engine::reference` moves the device's.

use firmware_core::Anchor;
use firmware_core::fixed;
use host_trainer::predict::Reanchor;

/// The device's re-anchoring, on float values.
#[derive(Default)]
pub struct DeviceAnchor(Anchor);

impl DeviceAnchor {
    /// No correction yet.
    pub fn new() -> Self {
        DeviceAnchor(Anchor::new())
    }
}

/// A value in Q16.16, saturated at its range (the device's outputs are Q16.16).
fn q16(v: f64) -> i32 {
    fixed::to_q16(v.clamp(-32768.0, 32767.0) as f32).unwrap_or(0)
}

impl Reanchor for DeviceAnchor {
    fn apply(&self, value: f64) -> f64 {
        f64::from(fixed::from_q16(self.0.current().apply(q16(value))))
    }

    fn add(&mut self, value: f64, reference: f64) {
        // The references file holds finite numbers only; a value out of Q16.16 saturates.
        let _ = self
            .0
            .add(q16(value), reference.clamp(-32768.0, 32767.0) as f32);
    }

    fn current(&self) -> (f64, f64) {
        let c = self.0.current();
        (
            f64::from(c.gain_q16) / 65536.0,
            f64::from(c.offset_q16) / 65536.0,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_point_moves_the_offset_and_two_spread_points_the_gain_too() {
        let mut a = DeviceAnchor::new();
        assert_eq!(a.apply(1.25), 1.25);
        a.add(1.0, 1.5);
        assert_eq!(a.current(), (1.0, 0.5));
        assert_eq!(a.apply(2.0), 2.5);
        a.add(3.0, 5.5);
        let (gain, offset) = a.current();
        assert!(
            (gain - 2.0).abs() < 1e-3 && (offset + 0.5).abs() < 1e-3,
            "{gain} {offset}"
        );
    }
}
