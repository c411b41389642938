//! Aggregation exactly as the paper: average each metric over the frames of a rollout (or
//! clip), then the mean and standard deviation across rollouts. Success rates carry a 95 %
//! Wilson score interval.

use crate::error::{check_finite, MetricError, Result};

/// Mean over the frames of one rollout.
pub fn mean_over_frames(what: &'static str, per_frame: &[f64]) -> Result<f64> {
    if per_frame.is_empty() {
        return Err(MetricError::Empty { what });
    }
    check_finite(what, per_frame, 1)?;
    Ok(per_frame.iter().sum::<f64>() / per_frame.len() as f64)
}

/// Mean ± std across rollouts of per-rollout values.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    /// Mean across rollouts.
    pub mean: f64,
    /// Sample standard deviation (divisor n − 1; 0 for one rollout). The tables report this.
    pub std_sample: f64,
    /// Population standard deviation (divisor n).
    pub std_population: f64,
    /// Number of rollouts.
    pub n: usize,
}

impl Summary {
    /// Summarizes per-rollout values.
    pub fn of(what: &'static str, values: &[f64]) -> Result<Self> {
        let mean = mean_over_frames(what, values)?;
        let n = values.len();
        let ss: f64 = values.iter().map(|v| (v - mean).powi(2)).sum();
        Ok(Self {
            mean,
            std_sample: if n > 1 {
                (ss / (n - 1) as f64).sqrt()
            } else {
                0.0
            },
            std_population: (ss / n as f64).sqrt(),
            n,
        })
    }
}

/// A success rate with its 95 % Wilson score interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SuccessRate {
    /// Successful rollouts.
    pub successes: usize,
    /// All rollouts.
    pub n: usize,
    /// successes / n.
    pub rate: f64,
    /// Lower bound of the 95 % Wilson interval.
    pub ci95_low: f64,
    /// Upper bound.
    pub ci95_high: f64,
}

/// The z value of a two-sided 95 % interval.
pub const Z95: f64 = 1.959963984540054;

/// Wilson score interval for `successes` of `n` at normal quantile `z`:
/// `(p̂ + z²/2n ± z √(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n)`.
pub fn wilson_interval(successes: usize, n: usize, z: f64) -> Result<(f64, f64)> {
    if n == 0 {
        return Err(MetricError::Empty {
            what: "success rate",
        });
    }
    if successes > n {
        return Err(MetricError::Invalid {
            what: "success rate",
            message: format!("{successes} successes of {n}"),
        });
    }
    let nf = n as f64;
    let p = successes as f64 / nf;
    let z2 = z * z;
    let centre = p + z2 / (2.0 * nf);
    let half = z * (p * (1.0 - p) / nf + z2 / (4.0 * nf * nf)).sqrt();
    let denom = 1.0 + z2 / nf;
    // the bounds are exactly 0 and 1 at the extremes (round-off would leave ~1e-18)
    let lo = if successes == 0 {
        0.0
    } else {
        ((centre - half) / denom).max(0.0)
    };
    let hi = if successes == n {
        1.0
    } else {
        ((centre + half) / denom).min(1.0)
    };
    Ok((lo, hi))
}

impl SuccessRate {
    /// The rate of `successes` in `n` with its 95 % Wilson interval.
    pub fn new(successes: usize, n: usize) -> Result<Self> {
        let (lo, hi) = wilson_interval(successes, n, Z95)?;
        Ok(Self {
            successes,
            n,
            rate: successes as f64 / n as f64,
            ci95_low: lo,
            ci95_high: hi,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_matches_hand_computation() {
        let s = Summary::of("x", &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(s.mean, 2.5);
        assert!((s.std_sample - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert!((s.std_population - 1.25f64.sqrt()).abs() < 1e-15);
        assert_eq!(Summary::of("x", &[7.0]).unwrap().std_sample, 0.0);
        assert!(Summary::of("x", &[]).is_err());
        assert!(Summary::of("x", &[1.0, f64::NAN]).is_err());
    }

    #[test]
    fn wilson_matches_known_values() {
        // 8 of 10 at 95 %: (0.4902, 0.9433) (standard tables)
        let (lo, hi) = wilson_interval(8, 10, Z95).unwrap();
        assert!(
            (lo - 0.4902).abs() < 1e-4 && (hi - 0.9433).abs() < 1e-4,
            "{lo} {hi}"
        );
        // 0 of 100: lower bound 0, upper 0.0370
        let r = SuccessRate::new(0, 100).unwrap();
        assert_eq!(r.ci95_low, 0.0);
        assert!((r.ci95_high - 0.0370).abs() < 1e-4);
        let r = SuccessRate::new(100, 100).unwrap();
        assert!((r.ci95_low - 0.9630).abs() < 1e-4 && r.ci95_high == 1.0);
        assert!(SuccessRate::new(3, 2).is_err());
        assert!(SuccessRate::new(0, 0).is_err());
    }
}
