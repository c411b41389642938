//! End-effector tracking errors (paper: EE pos / EE vel / EE orient columns).
//!
//! Frame alignment is explicit: reference frame k is compared with executed frame k; both
//! series must have the same length.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::error::{check_finite, check_fps, check_len, MetricError, Result};

/// Tolerance on |q| − 1 for input quaternions.
pub const UNIT_TOL: f64 = 1e-6;

/// EE position error per frame (cm): `e_k = 100 ‖p_ref,k − p_exec,k‖₂`, positions in metres.
pub fn position_error_cm(
    reference: &[Vector3<f64>],
    executed: &[Vector3<f64>],
) -> Result<Vec<f64>> {
    check_len("ee position", reference.len(), executed.len())?;
    check_finite(
        "ee position reference",
        reference.iter().flat_map(|v| v.iter()),
        3,
    )?;
    check_finite(
        "ee position executed",
        executed.iter().flat_map(|v| v.iter()),
        3,
    )?;
    Ok(reference
        .iter()
        .zip(executed)
        .map(|(a, b)| 100.0 * (a - b).norm())
        .collect())
}

/// Backward-difference velocities (m/s): `v_k = (p_k − p_{k−1}) · fps` for k = 1..n−1.
pub fn backward_velocity(p: &[Vector3<f64>], fps: f64) -> Vec<Vector3<f64>> {
    p.windows(2).map(|w| (w[1] - w[0]) * fps).collect()
}

/// EE velocity error per frame (cm/s): `100 ‖v_ref,k − v_exec,k‖₂` with **backward**
/// differences, for frames k = 1..n−1 (n−1 values; frame 0 has no velocity).
pub fn velocity_error_cm_s(
    reference: &[Vector3<f64>],
    executed: &[Vector3<f64>],
    fps: f64,
) -> Result<Vec<f64>> {
    check_fps(fps)?;
    check_len("ee velocity", reference.len(), executed.len())?;
    if reference.len() < 2 {
        return Err(MetricError::Invalid {
            what: "ee velocity",
            message: "needs at least 2 frames".into(),
        });
    }
    position_error_cm(
        &backward_velocity(reference, fps),
        &backward_velocity(executed, fps),
    )
}

pub(crate) fn unit(what: &'static str, q: &[Quaternion<f64>]) -> Result<Vec<UnitQuaternion<f64>>> {
    q.iter()
        .enumerate()
        .map(|(i, q)| {
            let n = q.norm();
            if !n.is_finite() {
                return Err(MetricError::NonFinite { what, index: i });
            }
            if (n - 1.0).abs() > UNIT_TOL {
                return Err(MetricError::NonUnitQuaternion {
                    what,
                    index: i,
                    norm: n,
                });
            }
            Ok(UnitQuaternion::new_unchecked(*q))
        })
        .collect()
}

/// EE orientation error per frame (deg): the geodesic angle of the relative rotation,
/// `θ_k = 2 atan2(‖vec(r)‖, |w(r)|)` with `r = q_ref,k⁻¹ q_exec,k`, in [0, 180].
pub fn orientation_error_deg(
    reference: &[Quaternion<f64>],
    executed: &[Quaternion<f64>],
) -> Result<Vec<f64>> {
    check_len("ee orientation", reference.len(), executed.len())?;
    let a = unit("ee orientation reference", reference)?;
    let b = unit("ee orientation executed", executed)?;
    Ok(a.iter()
        .zip(&b)
        .map(|(a, b)| a.angle_to(b).to_degrees())
        .collect())
}

/// Per-hand errors and their two-hand mean, per frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TwoHand {
    /// Left hand, per frame.
    pub left: Vec<f64>,
    /// Right hand, per frame.
    pub right: Vec<f64>,
    /// `(left + right) / 2`, per frame.
    pub mean: Vec<f64>,
}

impl TwoHand {
    /// Combines two per-hand series of equal length.
    pub fn new(left: Vec<f64>, right: Vec<f64>) -> Result<Self> {
        check_len("two-hand", left.len(), right.len())?;
        let mean = left
            .iter()
            .zip(&right)
            .map(|(a, b)| 0.5 * (a + b))
            .collect();
        Ok(Self { left, right, mean })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_offset_gives_exactly_that_error() {
        let r: Vec<_> = (0..10)
            .map(|k| Vector3::new(k as f64 * 0.1, 0.2, 1.0))
            .collect();
        let e: Vec<_> = r
            .iter()
            .map(|p| p + Vector3::new(0.03, 0.0, -0.04))
            .collect();
        let err = position_error_cm(&r, &e).unwrap();
        assert!(err.iter().all(|v| (v - 5.0).abs() < 1e-12));
        // constant offset has no velocity error
        let v = velocity_error_cm_s(&r, &e, 30.0).unwrap();
        assert_eq!(v.len(), 9);
        assert!(v.iter().all(|x| x.abs() < 1e-9));
    }

    #[test]
    fn velocity_error_uses_backward_differences() {
        let r: Vec<_> = (0..5)
            .map(|k| Vector3::new(0.01 * k as f64, 0.0, 0.0))
            .collect();
        let mut e = r.clone();
        e[3].x += 0.002; // a 2 mm bump at frame 3 changes v_3 and v_4
        let v = velocity_error_cm_s(&r, &e, 30.0).unwrap();
        let expect = [0.0, 0.0, 6.0, 6.0];
        for (a, b) in v.iter().zip(expect) {
            assert!((a - b).abs() < 1e-9, "{v:?}");
        }
    }

    #[test]
    fn known_rotation_gives_its_angle() {
        let a = vec![*UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3).quaternion(); 3];
        let rel = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 30f64.to_radians());
        let b: Vec<_> = a
            .iter()
            .map(|q| *(UnitQuaternion::new_unchecked(*q) * rel).quaternion())
            .collect();
        let err = orientation_error_deg(&a, &b).unwrap();
        assert!(err.iter().all(|v| (v - 30.0).abs() < 1e-9), "{err:?}");
        // q and -q are the same rotation
        let neg: Vec<_> = a.iter().map(|q| -q).collect();
        assert!(orientation_error_deg(&a, &neg)
            .unwrap()
            .iter()
            .all(|v| v.abs() < 1e-6));
    }

    #[test]
    fn bad_input_is_an_error() {
        let p = vec![Vector3::zeros(); 3];
        assert!(matches!(
            position_error_cm(&p, &p[..2]),
            Err(MetricError::LengthMismatch { .. })
        ));
        assert!(matches!(
            position_error_cm(&[], &[]),
            Err(MetricError::Empty { .. })
        ));
        let mut bad = p.clone();
        bad[1].y = f64::NAN;
        assert_eq!(
            position_error_cm(&p, &bad),
            Err(MetricError::NonFinite {
                what: "ee position executed",
                index: 1
            })
        );
        let q = vec![
            Quaternion::new(1.0, 0.0, 0.0, 0.0),
            Quaternion::new(0.9, 0.0, 0.0, 0.0),
        ];
        assert!(matches!(
            orientation_error_deg(&q, &q),
            Err(MetricError::NonUnitQuaternion { index: 1, .. })
        ));
        assert!(velocity_error_cm_s(&p, &p, 0.0).is_err());
    }
}
