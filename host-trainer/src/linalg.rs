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

/// The weights `w >= 0`, `sum w = 1`, that minimise `|sum_j w_j columns[j] - y|^2` (a convex
/// combination of the columns fitted to `y`); None without columns or rows. Exact for the few
/// columns it is used on: the optimum is the equality-constrained least-squares solution of
/// some subset of the columns, so every subset's is solved (Lagrange's system, [`solve`]) and
/// the best one with no negative weight kept, the one with fewer columns on a tie.
pub fn simplex_least_squares(columns: &[Vec<f64>], y: &[f64]) -> Option<Vec<f64>> {
    let m = columns.len();
    if m == 0 || m > 16 || y.is_empty() {
        return None;
    }
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, z)| x * z).sum::<f64>();
    let residual = |w: &[f64]| {
        (0..y.len())
            .map(|i| (y[i] - (0..m).map(|j| w[j] * columns[j][i]).sum::<f64>()).powi(2))
            .sum::<f64>()
    };
    let mut best: Option<(f64, usize, Vec<f64>)> = None;
    for subset in 1u32..(1 << m) {
        let members: Vec<usize> = (0..m).filter(|&j| subset & (1 << j) != 0).collect();
        let k = members.len();
        // [2 XᵀX 1; 1ᵀ 0] [w; λ] = [2 Xᵀy; 1]
        let mut a = vec![vec![0.0; k + 1]; k + 1];
        let mut b = vec![0.0; k + 1];
        for (r, &jr) in members.iter().enumerate() {
            for (c, &jc) in members.iter().enumerate() {
                a[r][c] = 2.0 * dot(&columns[jr], &columns[jc]);
            }
            a[r][k] = 1.0;
            a[k][r] = 1.0;
            b[r] = 2.0 * dot(&columns[jr], y);
        }
        b[k] = 1.0;
        let Some(x) = solve(a, b) else { continue };
        if x[..k].iter().any(|&v| v < -1e-12 || !v.is_finite()) {
            continue;
        }
        let mut w = vec![0.0; m];
        for (&j, &v) in members.iter().zip(&x) {
            w[j] = v.max(0.0);
        }
        let r = residual(&w);
        let better = best
            .as_ref()
            .is_none_or(|(br, bk, _)| r < br - 1e-12 * br.abs().max(1.0) || (r <= *br && k < *bk));
        if better {
            best = Some((r, k, w));
        }
    }
    best.map(|(_, _, w)| w)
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

    #[test]
    fn simplex_least_squares_finds_the_best_convex_combination() {
        // y is 0.3 a + 0.7 b exactly; c is far off and gets no weight.
        let a: Vec<f64> = (0..12).map(|i| (i as f64).sin()).collect();
        let b: Vec<f64> = (0..12).map(|i| (i as f64 * 0.7).cos()).collect();
        let c: Vec<f64> = (0..12).map(|i| 5.0 + i as f64).collect();
        let y: Vec<f64> = (0..12).map(|i| 0.3 * a[i] + 0.7 * b[i]).collect();
        let w = simplex_least_squares(&[a.clone(), b.clone(), c.clone()], &y).unwrap();
        for (got, want) in w.iter().zip([0.3, 0.7, 0.0]) {
            assert!((got - want).abs() < 1e-9, "{w:?}");
        }
        // The unconstrained fit would put a negative weight on c (y beyond a, away from c):
        // the constrained one keeps the weights in [0, 1], summing to one.
        let y: Vec<f64> = (0..12).map(|i| 1.2 * a[i] - 0.2 * c[i]).collect();
        let w = simplex_least_squares(&[a.clone(), c.clone()], &y).unwrap();
        assert!(w.iter().all(|&v| v >= 0.0) && (w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!((w[0] - 1.0).abs() < 1e-9, "{w:?}");
        // Two identical columns: either alone is as good, the first is kept.
        assert_eq!(
            simplex_least_squares(&[a.clone(), a.clone()], &a).unwrap(),
            vec![1.0, 0.0]
        );
        assert!(simplex_least_squares(&[], &y).is_none());
        assert!(simplex_least_squares(&[a], &[]).is_none());
    }
}
