//! Least squares by normal equations, the one place the workspace solves a linear system: the
//! classical corrections' ridge fits and the export's step-detector fits accumulate
//! [`NormalEquations`] row by row and [`solve`] them.
//!
//! The systems are small (a handful to a few dozen unknowns) and regularised on the diagonal,
//! so Gaussian elimination with partial pivoting is exact enough and keeps the arithmetic
//! (and so every fitted coefficient, and every blob byte) the same on every machine.

/// `A^T A` and `A^T b` of a least-squares problem, summed one row at a time.
#[derive(Clone, Debug, PartialEq)]
pub struct NormalEquations {
    ata: Vec<Vec<f64>>,
    atb: Vec<f64>,
    rows: usize,
}

impl NormalEquations {
    /// No rows yet, `width` unknowns.
    pub fn new(width: usize) -> Self {
        NormalEquations {
            ata: vec![vec![0.0; width]; width],
            atb: vec![0.0; width],
            rows: 0,
        }
    }

    /// Adds the row `x` (its first `width` values) with target `y`.
    pub fn add(&mut self, x: &[f64], y: f64) {
        let width = self.atb.len();
        for i in 0..width.min(x.len()) {
            self.atb[i] += x[i] * y;
            for j in 0..width.min(x.len()) {
                self.ata[i][j] += x[i] * x[j];
            }
        }
        self.rows += 1;
    }

    /// Rows added.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The solution with `diagonal(i)` added to the `i`-th diagonal element (the ridge
    /// penalty); `None` for a singular system.
    pub fn solve(mut self, diagonal: impl Fn(usize) -> f64) -> Option<Vec<f64>> {
        for (i, row) in self.ata.iter_mut().enumerate() {
            row[i] += diagonal(i);
        }
        solve(self.ata, self.atb)
    }
}

/// Gaussian elimination with partial pivoting; None for a singular system.
pub fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for col in 0..n {
        let pivot = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..n {
            let f = a[row][col] / a[col][col];
            for k in col..n {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for row in (0..n).rev() {
        let s: f64 = (row + 1..n).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_equations_recover_an_exact_relation_and_singular_systems_are_none() {
        // y = 2 - 3 x1 + 0.5 x2 on a few rows.
        let mut ne = NormalEquations::new(3);
        for i in 0..20 {
            let (x1, x2) = (i as f64, ((i * 7) % 5) as f64);
            ne.add(&[1.0, x1, x2], 2.0 - 3.0 * x1 + 0.5 * x2);
        }
        assert_eq!(ne.rows(), 20);
        let w = ne.solve(|_| 0.0).unwrap();
        for (got, want) in w.iter().zip([2.0, -3.0, 0.5]) {
            assert!((got - want).abs() < 1e-9, "{w:?}");
        }
        let mut flat = NormalEquations::new(2);
        flat.add(&[1.0, 1.0], 1.0);
        flat.add(&[2.0, 2.0], 2.0);
        assert!(flat.clone().solve(|_| 0.0).is_none());
        // A ridge on the diagonal makes it solvable.
        assert!(flat.solve(|_| 1e-3).is_some());
        let s = solve(vec![vec![2.0, 1.0], vec![1.0, 3.0]], vec![5.0, 10.0]).unwrap();
        assert!((s[0] - 1.0).abs() < 1e-12 && (s[1] - 3.0).abs() < 1e-12);
        assert!(solve(vec![vec![1.0, 2.0], vec![2.0, 4.0]], vec![1.0, 2.0]).is_none());
    }
}
