//! The Fréchet distance between two feature sets (the paper's motion FID, equation
//! `eq:motion-fid`):
//!
//! `FID = ‖μ_a − μ_b‖² + tr(Σ_a + Σ_b − 2 (Σ_a Σ_b)^{1/2})`
//!
//! with sample means and unbiased sample covariances (divisor n − 1, as `numpy.cov`). The
//! trace of the matrix square root is computed stably for symmetric PSD matrices:
//! `tr (Σ_a Σ_b)^{1/2} = tr (S Σ_b S)^{1/2} = Σ_i √λ_i` with `S = Σ_a^{1/2}` from an
//! eigendecomposition (negative round-off eigenvalues clamped to 0) and `λ_i` the
//! eigenvalues of the symmetric PSD matrix `S Σ_b S`. If the result is not finite, the
//! computation is retried with `ε I` added to both covariances, as MDM's implementation does.

use nalgebra::{DMatrix, DVector};

use crate::error::{MetricError, Result};

/// Offset added to the covariance diagonals on the retry.
pub const RETRY_EPS: f64 = 1e-6;

/// Mean and covariance of a feature set.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    /// Mean feature (d).
    pub mean: DVector<f64>,
    /// Unbiased covariance (d × d).
    pub cov: DMatrix<f64>,
    /// Number of samples.
    pub n: usize,
}

impl FeatureStats {
    /// Statistics of `features`, one sample per row (n × d, n ≥ 2).
    pub fn from_rows(what: &'static str, features: &DMatrix<f64>) -> Result<Self> {
        let (n, d) = features.shape();
        if n < 2 || d == 0 {
            return Err(MetricError::Invalid {
                what,
                message: format!("needs at least 2 samples of at least 1 feature, got {n} x {d}"),
            });
        }
        if let Some(i) = features.iter().position(|v| !v.is_finite()) {
            return Err(MetricError::NonFinite { what, index: i % n });
        }
        let mean = features.row_mean().transpose();
        let mut centered = features.clone();
        for mut row in centered.row_iter_mut() {
            row -= mean.transpose();
        }
        let cov = centered.transpose() * &centered / (n as f64 - 1.0);
        Ok(Self { mean, cov, n })
    }
}

fn sqrt_psd(m: &DMatrix<f64>) -> DMatrix<f64> {
    let sym = (m + m.transpose()) * 0.5;
    let eig = sym.symmetric_eigen();
    let s = eig.eigenvalues.map(|l| l.max(0.0).sqrt());
    &eig.eigenvectors * DMatrix::from_diagonal(&s) * eig.eigenvectors.transpose()
}

fn trace_sqrt_product(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    let s = sqrt_psd(a);
    let m = &s * b * &s;
    let sym = (&m + m.transpose()) * 0.5;
    sym.symmetric_eigen()
        .eigenvalues
        .iter()
        .map(|l| l.max(0.0).sqrt())
        .sum()
}

/// The Fréchet distance between two sets of statistics.
pub fn frechet_from_stats(a: &FeatureStats, b: &FeatureStats) -> Result<f64> {
    if a.mean.len() != b.mean.len() {
        return Err(MetricError::LengthMismatch {
            what: "feature dimension",
            left: a.mean.len(),
            right: b.mean.len(),
        });
    }
    let diff = (&a.mean - &b.mean).norm_squared();
    let mut tr = trace_sqrt_product(&a.cov, &b.cov);
    let mut ta = a.cov.trace();
    let mut tb = b.cov.trace();
    if !tr.is_finite() {
        let d = a.mean.len();
        let eye = DMatrix::<f64>::identity(d, d) * RETRY_EPS;
        tr = trace_sqrt_product(&(&a.cov + &eye), &(&b.cov + &eye));
        ta += RETRY_EPS * d as f64;
        tb += RETRY_EPS * d as f64;
    }
    let fid = diff + ta + tb - 2.0 * tr;
    if !fid.is_finite() {
        return Err(MetricError::Invalid {
            what: "frechet distance",
            message: "not finite even after the diagonal retry".into(),
        });
    }
    // round-off can make a zero distance slightly negative
    Ok(fid.max(0.0))
}

/// The Fréchet distance between two feature sets, one sample per row.
pub fn frechet_distance(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<f64> {
    frechet_from_stats(
        &FeatureStats::from_rows("features a", a)?,
        &FeatureStats::from_rows("features b", b)?,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaussian_like(n: usize, d: usize, seed: u64, shift: f64, scale: f64) -> DMatrix<f64> {
        let mut x = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        DMatrix::from_fn(n, d, |_, _| {
            // sum of 4 uniforms: roughly Gaussian
            let mut s = 0.0;
            for _ in 0..4 {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                s += (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            }
            shift + scale * s
        })
    }

    #[test]
    fn identical_sets_give_zero() {
        let a = gaussian_like(200, 8, 1, 0.0, 1.0);
        let f = frechet_distance(&a, &a).unwrap();
        assert!(f.abs() < 1e-9, "{f}");
    }

    #[test]
    fn one_dimensional_gaussians_match_the_closed_form() {
        // d = 1: FID = (m1 - m2)^2 + (s1 - s2)^2
        let a = gaussian_like(500, 1, 3, 0.0, 1.0);
        let b = gaussian_like(400, 1, 9, 2.0, 3.0);
        let sa = FeatureStats::from_rows("a", &a).unwrap();
        let sb = FeatureStats::from_rows("b", &b).unwrap();
        let expect = (sa.mean[0] - sb.mean[0]).powi(2)
            + (sa.cov[(0, 0)].sqrt() - sb.cov[(0, 0)].sqrt()).powi(2);
        let f = frechet_from_stats(&sa, &sb).unwrap();
        assert!(
            (f - expect).abs() < 1e-12 * expect.max(1.0),
            "{f} vs {expect}"
        );
    }

    #[test]
    fn a_mean_shift_adds_its_square() {
        let a = gaussian_like(300, 4, 5, 0.0, 1.0);
        let b = a.map(|v| v + 0.5);
        let f = frechet_distance(&a, &b).unwrap();
        assert!((f - 4.0 * 0.25).abs() < 1e-9, "{f}");
    }

    #[test]
    fn rank_deficient_covariances_stay_finite() {
        // fewer samples than dimensions: singular covariances
        let a = gaussian_like(5, 16, 11, 0.0, 1.0);
        let b = gaussian_like(6, 16, 12, 0.1, 1.0);
        let f = frechet_distance(&a, &b).unwrap();
        assert!(f.is_finite() && f > 0.0);
    }

    #[test]
    fn bad_input_is_an_error() {
        let a = gaussian_like(10, 3, 1, 0.0, 1.0);
        let b = gaussian_like(10, 4, 1, 0.0, 1.0);
        assert!(frechet_distance(&a, &b).is_err());
        let mut c = a.clone();
        c[(3, 1)] = f64::NAN;
        assert!(matches!(
            frechet_distance(&a, &c),
            Err(MetricError::NonFinite { .. })
        ));
        assert!(frechet_distance(&a.rows(0, 1).into_owned(), &a).is_err());
    }
}
