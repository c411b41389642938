//! A dense primal active-set solver for box-constrained convex QPs:
//! `min ½ xᵀHx + gᵀx  s.t.  l ≤ x ≤ u`, H symmetric positive definite.
//!
//! Why our own: the IK step has only bound constraints (stance feet and the other goals are
//! stiff tasks), 35 variables, and a 50 µs budget. The crates measured here are either far
//! slower (clarabel, an interior-point method: 417–501 µs per solve, no warm start) or GPL
//! (quadprog). For bounds alone an active set is short and exact: each iteration solves the
//! free block with a Cholesky factorization, and the previous frame's active set warm-starts
//! the next solve (usually 0–2 changes per frame).

use nalgebra::{DMatrix, DVector};

/// The state of a bound in the active set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bound {
    /// Not at a bound.
    Free,
    /// Held at its lower bound.
    Lower,
    /// Held at its upper bound.
    Upper,
}

/// Outcome of a solve.
#[derive(Debug, Clone)]
pub struct QpSolution {
    /// The minimizer.
    pub x: DVector<f64>,
    /// Which bounds are active at the solution (warm start for the next solve).
    pub active: Vec<Bound>,
    /// Active-set iterations used.
    pub iterations: usize,
}

/// Errors of the solver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QpError {
    /// The free block of H is not positive definite.
    #[error("the QP Hessian is not positive definite")]
    NotPositiveDefinite,
    /// A lower bound exceeds its upper bound.
    #[error("bound {index}: lower {lower} > upper {upper}")]
    InfeasibleBounds {
        /// Variable index.
        index: usize,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// The iteration limit was reached.
    #[error("no convergence in {0} active-set iterations")]
    NoConvergence(usize),
    /// An input is not finite.
    #[error("non-finite QP data")]
    NonFinite,
}

/// Solves the box QP starting from the active set `warm` (or all free).
pub fn solve_box_qp(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    lower: &DVector<f64>,
    upper: &DVector<f64>,
    warm: Option<&[Bound]>,
) -> Result<QpSolution, QpError> {
    let n = g.len();
    if h.iter().chain(g.iter()).any(|v| !v.is_finite()) {
        return Err(QpError::NonFinite);
    }
    for i in 0..n {
        if lower[i] > upper[i] {
            return Err(QpError::InfeasibleBounds {
                index: i,
                lower: lower[i],
                upper: upper[i],
            });
        }
    }
    let mut active: Vec<Bound> = match warm {
        Some(w) if w.len() == n => w.to_vec(),
        _ => vec![Bound::Free; n],
    };
    // a feasible start: active variables at their bounds, free ones at the clamp of 0
    let mut x = DVector::from_fn(n, |i, _| match active[i] {
        Bound::Lower => lower[i],
        Bound::Upper => upper[i],
        Bound::Free => 0.0f64.clamp(lower[i], upper[i]),
    });
    let max_iter = 4 * n + 10;
    for it in 1..=max_iter {
        let free: Vec<usize> = (0..n).filter(|&i| active[i] == Bound::Free).collect();
        // Newton point on the free set with the active variables held
        let mut target = x.clone();
        if !free.is_empty() {
            let nf = free.len();
            let mut hf = DMatrix::zeros(nf, nf);
            let mut rhs = DVector::zeros(nf);
            for (a, &i) in free.iter().enumerate() {
                let mut r = -g[i];
                for j in 0..n {
                    if active[j] != Bound::Free {
                        r -= h[(i, j)] * x[j];
                    }
                }
                rhs[a] = r;
                for (b, &j) in free.iter().enumerate() {
                    hf[(a, b)] = h[(i, j)];
                }
            }
            let chol = hf.cholesky().ok_or(QpError::NotPositiveDefinite)?;
            let xf = chol.solve(&rhs);
            for (a, &i) in free.iter().enumerate() {
                target[i] = xf[a];
            }
        }
        // step towards it until the first bound blocks
        let mut alpha = 1.0;
        let mut blocking: Option<(usize, Bound)> = None;
        for &i in &free {
            let d = target[i] - x[i];
            if d < 0.0 && target[i] < lower[i] {
                let a = (lower[i] - x[i]) / d;
                if a < alpha {
                    alpha = a.max(0.0);
                    blocking = Some((i, Bound::Lower));
                }
            } else if d > 0.0 && target[i] > upper[i] {
                let a = (upper[i] - x[i]) / d;
                if a < alpha {
                    alpha = a.max(0.0);
                    blocking = Some((i, Bound::Upper));
                }
            }
        }
        for &i in &free {
            x[i] += alpha * (target[i] - x[i]);
        }
        if let Some((i, b)) = blocking {
            active[i] = b;
            x[i] = if b == Bound::Lower {
                lower[i]
            } else {
                upper[i]
            };
            continue;
        }
        // at the free-set optimum: release the active bound with the most wrong-signed multiplier
        let grad = h * &x + g;
        let mut worst = 0.0;
        let mut release = None;
        for i in 0..n {
            let wrong = match active[i] {
                Bound::Lower => -grad[i], // at a lower bound the gradient must be >= 0
                Bound::Upper => grad[i],  // at an upper bound it must be <= 0
                Bound::Free => 0.0,
            };
            if wrong > worst + 1e-12 {
                worst = wrong;
                release = Some(i);
            }
        }
        match release {
            Some(i) => active[i] = Bound::Free,
            None => {
                return Ok(QpSolution {
                    x,
                    active,
                    iterations: it,
                })
            }
        }
    }
    Err(QpError::NoConvergence(max_iter))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unconstrained_optimum_when_inside_the_box() {
        let h = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        let g = DVector::from_vec(vec![-1.0, -1.0]);
        let big = DVector::from_element(2, 10.0);
        let s = solve_box_qp(&h, &g, &(-&big), &big, None).unwrap();
        let exact = h.clone().cholesky().unwrap().solve(&(-&g));
        assert!((s.x - exact).norm() < 1e-12);
        assert!(s.active.iter().all(|&b| b == Bound::Free));
    }

    #[test]
    fn matches_brute_force_on_random_problems() {
        // compare with projected gradient run to convergence
        let mut seed = 12345u64;
        let mut rnd = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for _ in 0..50 {
            let n = 8;
            let a = DMatrix::from_fn(n, n, |_, _| rnd());
            let h = &a * a.transpose() + DMatrix::identity(n, n) * 0.1;
            let g = DVector::from_fn(n, |_, _| rnd() * 4.0);
            let l = DVector::from_fn(n, |_, _| -0.2 - rnd().abs());
            let u = DVector::from_fn(n, |_, _| 0.2 + rnd().abs());
            let s = solve_box_qp(&h, &g, &l, &u, None).unwrap();
            let step = 1.0 / h.norm();
            let mut x = DVector::zeros(n);
            for _ in 0..200_000 {
                let grad = &h * &x + &g;
                x = (&x - grad * step).zip_zip_map(&l, &u, |v, lo, hi| v.clamp(lo, hi));
            }
            let f = |x: &DVector<f64>| 0.5 * x.dot(&(&h * x)) + g.dot(x);
            assert!(f(&s.x) <= f(&x) + 1e-9, "{} vs {}", f(&s.x), f(&x));
            assert!((0..n).all(|i| s.x[i] >= l[i] - 1e-12 && s.x[i] <= u[i] + 1e-12));
            // warm start from the solution converges immediately
            let w = solve_box_qp(&h, &g, &l, &u, Some(&s.active)).unwrap();
            assert_eq!(w.iterations, 1);
            assert!((w.x - &s.x).norm() < 1e-12);
        }
    }

    #[test]
    fn bad_problems_are_errors() {
        let h = DMatrix::from_row_slice(1, 1, &[-1.0]);
        let g = DVector::from_vec(vec![0.0]);
        let b = DVector::from_vec(vec![1.0]);
        assert_eq!(
            solve_box_qp(&h, &g, &(-&b), &b, None).unwrap_err(),
            QpError::NotPositiveDefinite
        );
        let h = DMatrix::identity(1, 1);
        assert!(matches!(
            solve_box_qp(&h, &g, &b, &(-&b), None),
            Err(QpError::InfeasibleBounds { .. })
        ));
        let gn = DVector::from_vec(vec![f64::NAN]);
        assert_eq!(
            solve_box_qp(&h, &gn, &(-&b), &b, None).unwrap_err(),
            QpError::NonFinite
        );
    }
}
