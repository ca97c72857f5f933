//! `predict --references` re-anchors with the device's own correction: the host's values go
//! through `firmware_core::Anchor` in Q16.16, so a reference point moves the host's
//! output, and widens or narrows its interval, exactly as `Engine::reference` moves the
//! device's.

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

    fn bounds(&self, value: f64, half: f64) -> (f64, f64) {
        let (lo, hi) = self.0.current().bounds(q16(value), q16(half));
        (
            f64::from(fixed::from_q16(lo)),
            f64::from(fixed::from_q16(hi)),
        )
    }

    fn add(&mut self, value: f64, reference: f64, (half, miss): (f64, f64)) {
        // The references file holds finite numbers only; a value out of Q16.16 saturates.
        let reference = reference.clamp(-32768.0, 32767.0) as f32;
        let c = self.0.current();
        let bounds = c.bounds(c.apply(q16(value)), q16(half));
        let _ = self
            .0
            .reference(q16(value), reference, q16(half), Some((bounds, q16(miss))));
    }

    fn current(&self) -> (f64, f64, f64) {
        let c = self.0.current();
        let q = |v: i32| f64::from(v) / 65536.0;
        (q(c.gain_q16), q(c.offset_q16), q(c.width_q16))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_within_its_noise_keeps_the_offset_and_two_spread_points_fit_the_gain() {
        let mut a = DeviceAnchor::new();
        assert_eq!(a.apply(1.25), 1.25);
        assert_eq!(a.bounds(1.25, 0.25), (1.0, 1.5));
        // Within the interval (half-width 1): the width narrows by 1/8 of the miss rate, and
        // 0.5 is within one point's noise (1 / 1.645): the offset stays.
        a.add(1.0, 1.5, (1.0, 0.1));
        assert_eq!(a.current().0, 1.0);
        assert_eq!(a.current().1, 0.0);
        assert!(
            (a.current().2 - (1.0 - 0.0125)).abs() < 1e-4,
            "{:?}",
            a.current()
        );
        assert_eq!(a.apply(2.0), 2.0);
        // Outside it: widened by 1/8 of the coverage, as the device does; the two points
        // spread over 16 half-widths of 0.1, so they fit the gain too.
        let before = a.current().2;
        a.add(3.0, 5.5, (0.1, 0.1));
        assert!(
            (a.current().2 - before * (1.0 + 0.1125)).abs() < 1e-3,
            "{:?}",
            a.current()
        );
        let (gain, offset, _) = a.current();
        assert!(
            (gain - 2.0).abs() < 1e-3 && (offset + 0.5).abs() < 1e-3,
            "{gain} {offset}"
        );
    }
}
