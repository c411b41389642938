//! Whole-body pose errors: MPJPE variants, joint rotation error, FK joint-position error.
//!
//! Body positions are given per frame as a slice of bodies (`frames × bodies × 3`, metres);
//! body `root` is the pelvis. Reference frame k is compared with executed frame k.

use nalgebra::{Rotation3, Vector3};

use crate::error::{check_finite, check_len, MetricError, Result};

fn check_bodies(
    reference: &[Vec<Vector3<f64>>],
    executed: &[Vec<Vector3<f64>>],
    root: usize,
) -> Result<usize> {
    check_len("body positions (frames)", reference.len(), executed.len())?;
    let nb = reference[0].len();
    if nb == 0 {
        return Err(MetricError::Empty {
            what: "body positions (bodies)",
        });
    }
    if root >= nb {
        return Err(MetricError::Invalid {
            what: "root",
            message: format!("index {root} out of {nb} bodies"),
        });
    }
    for (a, b) in reference.iter().zip(executed) {
        if a.len() != nb || b.len() != nb {
            let right = if a.len() != nb { a.len() } else { b.len() };
            return Err(MetricError::LengthMismatch {
                what: "body positions (bodies per frame)",
                left: nb,
                right,
            });
        }
    }
    check_finite(
        "body positions reference",
        reference.iter().flatten().flat_map(|v| v.iter()),
        3 * nb,
    )?;
    check_finite(
        "body positions executed",
        executed.iter().flatten().flat_map(|v| v.iter()),
        3 * nb,
    )?;
    Ok(nb)
}

fn mpjpe_with(
    reference: &[Vec<Vector3<f64>>],
    executed: &[Vec<Vector3<f64>>],
    root: usize,
    map_ref: impl Fn(usize, &Vector3<f64>) -> Vector3<f64>,
    map_exec: impl Fn(usize, &Vector3<f64>) -> Vector3<f64>,
) -> Result<Vec<f64>> {
    let nb = check_bodies(reference, executed, root)?;
    Ok(reference
        .iter()
        .zip(executed)
        .enumerate()
        .map(|(k, (a, b))| {
            a.iter()
                .zip(b)
                .map(|(pa, pb)| (map_ref(k, pa) - map_exec(k, pb)).norm())
                .sum::<f64>()
                * 100.0
                / nb as f64
        })
        .collect())
}

/// Global MPJPE per frame (cm): `100/B Σ_b ‖x_ref,b − x_exec,b‖` in world coordinates.
pub fn mpjpe_global_cm(
    reference: &[Vec<Vector3<f64>>],
    executed: &[Vec<Vector3<f64>>],
) -> Result<Vec<f64>> {
    mpjpe_with(reference, executed, 0, |_, p| *p, |_, p| *p)
}

/// Root-relative MPJPE per frame (cm), the paper's closed-loop "MPJPE": each motion's root
/// position is subtracted from its own bodies before the mean Euclidean error. Invariant to
/// a translation of either motion; not to a rotation.
pub fn mpjpe_root_relative_cm(
    reference: &[Vec<Vector3<f64>>],
    executed: &[Vec<Vector3<f64>>],
    root: usize,
) -> Result<Vec<f64>> {
    mpjpe_with(
        reference,
        executed,
        root,
        |k, p| p - reference[k][root],
        |k, p| p - executed[k][root],
    )
}

/// Root- and heading-aligned MPJPE per frame (cm): root-relative, and each motion rotated by
/// the inverse of its own root yaw (`yaw_ref[k]`, `yaw_exec[k]`, rad, about world +Z).
/// Invariant to a translation and a yaw rotation of either motion.
pub fn mpjpe_heading_aligned_cm(
    reference: &[Vec<Vector3<f64>>],
    executed: &[Vec<Vector3<f64>>],
    root: usize,
    yaw_ref: &[f64],
    yaw_exec: &[f64],
) -> Result<Vec<f64>> {
    check_len("heading yaw", yaw_ref.len(), reference.len())?;
    check_len("heading yaw", yaw_exec.len(), executed.len())?;
    check_finite("heading yaw", yaw_ref.iter().chain(yaw_exec), 1)?;
    let unyaw = |yaw: f64| Rotation3::from_axis_angle(&Vector3::z_axis(), -yaw);
    mpjpe_with(
        reference,
        executed,
        root,
        |k, p| unyaw(yaw_ref[k]) * (p - reference[k][root]),
        |k, p| unyaw(yaw_exec[k]) * (p - executed[k][root]),
    )
}

/// FK joint-position error per frame (m), the offline table's "joint pos": global mean
/// Euclidean error of FK body positions, in metres.
pub fn fk_joint_position_error_m(
    reference: &[Vec<Vector3<f64>>],
    executed: &[Vec<Vector3<f64>>],
) -> Result<Vec<f64>> {
    Ok(mpjpe_global_cm(reference, executed)?
        .into_iter()
        .map(|v| v / 100.0)
        .collect())
}

/// Joint rotation error per frame (deg): `1/J Σ_j |wrap(q_ref,j − q_exec,j)|` over the
/// actuated joints (29 for the G1), with the difference wrapped to [−π, π].
pub fn joint_rotation_error_deg(reference: &[Vec<f64>], executed: &[Vec<f64>]) -> Result<Vec<f64>> {
    check_len("joint positions (frames)", reference.len(), executed.len())?;
    let nj = reference[0].len();
    if nj == 0 {
        return Err(MetricError::Empty {
            what: "joint positions (joints)",
        });
    }
    let mut out = Vec::with_capacity(reference.len());
    for (k, (a, b)) in reference.iter().zip(executed).enumerate() {
        if a.len() != nj || b.len() != nj {
            return Err(MetricError::LengthMismatch {
                what: "joint positions (joints per frame)",
                left: nj,
                right: if a.len() != nj { a.len() } else { b.len() },
            });
        }
        let mut s = 0.0;
        for (x, y) in a.iter().zip(b) {
            if !(x.is_finite() && y.is_finite()) {
                return Err(MetricError::NonFinite {
                    what: "joint positions",
                    index: k,
                });
            }
            let d = (x - y + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
                - std::f64::consts::PI;
            s += d.abs();
        }
        out.push((s / nj as f64).to_degrees());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn bodies(seed: f64, frames: usize) -> Vec<Vec<Vector3<f64>>> {
        (0..frames)
            .map(|k| {
                (0..5)
                    .map(|b| {
                        Vector3::new(
                            (seed + b as f64 + k as f64 * 0.1).sin(),
                            (seed * 2.0 + b as f64).cos(),
                            0.2 * b as f64 + 0.7,
                        )
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn constant_offset_of_one_body_gives_its_share() {
        let a = bodies(0.3, 4);
        let mut b = a.clone();
        for f in &mut b {
            f[2] += Vector3::new(0.0, 0.05, 0.0); // 5 cm on one of 5 bodies
        }
        for v in mpjpe_global_cm(&a, &b).unwrap() {
            assert!((v - 1.0).abs() < 1e-12);
        }
        for v in mpjpe_root_relative_cm(&a, &b, 0).unwrap() {
            assert!((v - 1.0).abs() < 1e-12);
        }
        for v in fk_joint_position_error_m(&a, &b).unwrap() {
            assert!((v - 0.01).abs() < 1e-14);
        }
    }

    #[test]
    fn joint_rotation_error_wraps() {
        let a = vec![vec![0.0, 3.1, -1.0]];
        let b = vec![vec![0.1, -3.1, -1.0]];
        let e = joint_rotation_error_deg(&a, &b).unwrap()[0];
        let expect = (0.1 + (2.0 * std::f64::consts::PI - 6.2)).to_degrees() / 3.0;
        assert!((e - expect).abs() < 1e-9, "{e} {expect}");
        assert!(joint_rotation_error_deg(&a, &[vec![0.0, f64::NAN, 0.0]]).is_err());
        assert!(joint_rotation_error_deg(&a, &[vec![0.0]]).is_err());
    }

    proptest! {
        #[test]
        fn root_relative_is_invariant_to_translation(dx in -5.0..5.0f64, dy in -5.0..5.0f64, dz in -1.0..1.0f64, seed in 0.0..10.0f64) {
            let a = bodies(seed, 6);
            let b = bodies(seed + 0.2, 6);
            let t = Vector3::new(dx, dy, dz);
            let moved: Vec<Vec<_>> = b.iter().map(|f| f.iter().map(|p| p + t).collect()).collect();
            let e0 = mpjpe_root_relative_cm(&a, &b, 0).unwrap();
            let e1 = mpjpe_root_relative_cm(&a, &moved, 0).unwrap();
            for (x, y) in e0.iter().zip(&e1) { prop_assert!((x - y).abs() < 1e-9); }
        }

        #[test]
        fn heading_aligned_is_invariant_to_yaw(yaw in -3.1..3.1f64, dx in -3.0..3.0f64, seed in 0.0..10.0f64) {
            let a = bodies(seed, 6);
            let b = bodies(seed + 0.4, 6);
            let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
            let turned: Vec<Vec<_>> = b.iter().map(|f| f.iter().map(|p| r * p + Vector3::new(dx, 0.0, 0.0)).collect()).collect();
            let y0 = vec![0.3; 6];
            let y1: Vec<f64> = y0.iter().map(|y| y + yaw).collect();
            let e0 = mpjpe_heading_aligned_cm(&a, &b, 0, &y0, &y0).unwrap();
            let e1 = mpjpe_heading_aligned_cm(&a, &turned, 0, &y0, &y1).unwrap();
            for (x, y) in e0.iter().zip(&e1) { prop_assert!((x - y).abs() < 1e-9); }
        }
    }
}
