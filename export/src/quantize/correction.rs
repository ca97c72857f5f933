//! The shipped correction (the classical correction, the network, or their blend) as the
//! engine computes it over its int16 inputs, before it is borrowed into a payload.

use firmware_core::layers::I32s;
use firmware_core::model::Correction;
use host_trainer::select::Shipped;

use super::Q16;
use super::layers::{le32, round_i32};

/// [`firmware_core::model::Correction`] before it is borrowed into a payload.
#[derive(Clone, Debug, PartialEq)]
pub struct QCorrection {
    linear_q15: i32,
    network_q15: i32,
    offset_q16: i32,
    shift: u8,
    weights: Vec<u8>,
    lags: Vec<u8>,
}

impl Default for QCorrection {
    fn default() -> Self {
        QCorrection::network()
    }
}

impl QCorrection {
    /// The network alone (also the default).
    pub fn network() -> QCorrection {
        QCorrection {
            linear_q15: 0,
            network_q15: 1 << 15,
            offset_q16: 0,
            shift: 0,
            weights: Vec::new(),
            lags: Vec::new(),
        }
    }

    /// The correction of what a run ships, for int16 inputs `x_c` standing for the
    /// engineering value `center_c + x_c * unit_c`.
    pub fn of(shipped: &Shipped, center: &[f64], unit: &[f64]) -> QCorrection {
        let (lin, network) = match shipped {
            Shipped::Neural => return QCorrection::network(),
            Shipped::Classical { correction } => (correction, 0.0),
            Shipped::Residual { base, weight } => (base, *weight),
        };
        // y = a + sum w_c (center_c + x_c u_c) + sum l_k (center_0 + x_0(t-k) u_0).
        let offset = lin.intercept
            + lin
                .weights
                .iter()
                .zip(center)
                .map(|(w, m)| w * m)
                .sum::<f64>()
            + center[0] * lin.lags.iter().sum::<f64>();
        let coef: Vec<f64> = lin
            .weights
            .iter()
            .zip(unit)
            .map(|(w, u)| w * u * Q16)
            .collect();
        let lag_coef: Vec<f64> = lin.lags.iter().map(|l| l * unit[0] * Q16).collect();
        let largest = coef
            .iter()
            .chain(&lag_coef)
            .fold(0.0f64, |m, c| m.max(c.abs()));
        // The most fractional bits that keep every weight within 2^30.
        let mut shift = 0u8;
        while shift < 40 && largest * 2f64.powi(i32::from(shift) + 1) <= f64::from(1u32 << 30) {
            shift += 1;
        }
        let q = |v: &[f64]| -> Vec<i32> {
            v.iter()
                .map(|c| round_i32(c * 2f64.powi(i32::from(shift))))
                .collect()
        };
        QCorrection {
            linear_q15: 1 << 15,
            network_q15: round_i32(network * f64::from(1u32 << 15)),
            offset_q16: round_i32(offset * Q16),
            shift,
            weights: le32(&q(&coef)),
            lags: le32(&q(&lag_coef)),
        }
    }

    pub(super) fn view(&self) -> Correction<'_> {
        Correction {
            linear_q15: self.linear_q15,
            network_q15: self.network_q15,
            offset_q16: self.offset_q16,
            shift: self.shift,
            weights: I32s(&self.weights),
            lags: I32s(&self.lags),
        }
    }
}
