//! Smoothness: normalized (dimensionless) jerk per window, an extra the paper lacks.
//!
//! For a window of duration `T` and path length `L` of a point trajectory `p(t)`:
//! `NJ = sqrt( ½ ∫ ‖d³p/dt³‖² dt · T⁵ / L² )` (Hogan and Flash's dimensionless jerk), with
//! third differences `j_k = (p_{k+3} − 3p_{k+2} + 3p_{k+1} − p_k) fps³`. Lower is smoother; a
//! minimum-jerk point-to-point move scores √360 ≈ 18.97.

use nalgebra::Vector3;

use crate::error::{check_finite, check_fps, MetricError, Result};

/// Normalized jerk of one trajectory (≥ 4 frames, non-zero path length).
pub fn normalized_jerk(p: &[Vector3<f64>], fps: f64) -> Result<f64> {
    check_fps(fps)?;
    if p.len() < 4 {
        return Err(MetricError::Invalid {
            what: "normalized jerk",
            message: format!("needs at least 4 frames, got {}", p.len()),
        });
    }
    check_finite("trajectory", p.iter().flat_map(|v| v.iter()), 3)?;
    let dt = 1.0 / fps;
    let length: f64 = p.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    if !(length > 1e-12) {
        return Err(MetricError::Invalid {
            what: "normalized jerk",
            message: "the trajectory does not move (zero path length)".into(),
        });
    }
    let jerk_sq: f64 = p
        .windows(4)
        .map(|w| ((w[3] - 3.0 * w[2] + 3.0 * w[1] - w[0]) * fps.powi(3)).norm_squared() * dt)
        .sum();
    let duration = (p.len() - 1) as f64 * dt;
    Ok((0.5 * jerk_sq * duration.powi(5) / (length * length)).sqrt())
}

/// Normalized jerk of consecutive, non-overlapping windows of `window` frames; windows that
/// do not move are skipped.
pub fn windowed_normalized_jerk(p: &[Vector3<f64>], fps: f64, window: usize) -> Result<Vec<f64>> {
    if window < 4 {
        return Err(MetricError::Invalid {
            what: "window",
            message: format!("must be at least 4 frames, got {window}"),
        });
    }
    let mut out = Vec::new();
    for w in p.chunks_exact(window) {
        match normalized_jerk(w, fps) {
            Ok(v) => out.push(v),
            Err(MetricError::Invalid {
                what: "normalized jerk",
                ..
            }) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimum_jerk_move_scores_sqrt_360() {
        let n = 2001;
        let p: Vec<_> = (0..n)
            .map(|k| {
                let s = k as f64 / (n - 1) as f64;
                Vector3::new(
                    0.3 * (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5)),
                    0.0,
                    0.0,
                )
            })
            .collect();
        let nj = normalized_jerk(&p, 1000.0).unwrap();
        assert!((nj - 360f64.sqrt()).abs() < 0.05, "{nj}");
        // jitter makes it worse
        let noisy: Vec<_> = p
            .iter()
            .enumerate()
            .map(|(k, v)| v + Vector3::new(if k % 2 == 0 { 1e-4 } else { -1e-4 }, 0.0, 0.0))
            .collect();
        assert!(normalized_jerk(&noisy, 1000.0).unwrap() > 10.0 * nj);
    }

    #[test]
    fn still_or_short_windows_are_handled() {
        let still = vec![Vector3::zeros(); 10];
        assert!(normalized_jerk(&still, 30.0).is_err());
        assert!(windowed_normalized_jerk(&still, 30.0, 5)
            .unwrap()
            .is_empty());
        assert!(normalized_jerk(&still[..3], 30.0).is_err());
        assert!(windowed_normalized_jerk(&still, 30.0, 3).is_err());
    }
}
