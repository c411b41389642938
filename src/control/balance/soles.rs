//! Sole geometry for the balancing tracker: the ZMP of a plan sample kept inside the
//! stance soles, and the desired ZMP split between them.

#[allow(unused_imports)]
use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

use crate::control::gains::BalanceGains;
use crate::control::pd::SoleLoad;
use crate::control::preview::support_zmp;
pub(super) use crate::control::sole::sole_corners;
#[allow(unused_imports)]
use crate::control::sole::{SOLE_HALF_LENGTH_M, SOLE_HALF_WIDTH_M};

/// The desired ZMP of one sample of the CoM plan: the reference CoM's ground projection
/// `com` kept inside the support of the stance soles, [`BalanceGains::plan_margin_m`] inside
/// a sole standing alone and [`BalanceGains::plan_margin_double_m`] inside two.
pub(super) fn plan_zmp(
    com: Vector2<f64>,
    stance: &[Isometry3<f64>],
    g: &BalanceGains,
) -> Vector2<f64> {
    let margin = if stance.len() >= 2 {
        g.plan_margin_double_m
    } else {
        g.plan_margin_m
    };
    support_zmp(com, stance, margin)
}

/// `p` moved into the sole's contact rectangle (shrunk by `margin`), world x/y.
pub(super) fn clamp_to_sole(sole: &Isometry3<f64>, p: Vector2<f64>, margin: f64) -> Vector2<f64> {
    let local =
        sole.inverse_transform_point(&nalgebra::Point3::new(p.x, p.y, sole.translation.vector.z));
    let hx = (SOLE_HALF_LENGTH_M - margin).max(0.0);
    let hy = (SOLE_HALF_WIDTH_M - margin).max(0.0);
    let w = sole.transform_point(&nalgebra::Point3::new(
        local.x.clamp(-hx, hx),
        local.y.clamp(-hy, hy),
        0.0,
    ));
    Vector2::new(w.x, w.y)
}

/// Where `p` projects on the segment from `c0` to `c1`: 0 at `c0`, 1 at `c1`, clamped to
/// the segment; 0.5 when the two points coincide.
pub(super) fn segment_fraction(c0: Vector2<f64>, c1: Vector2<f64>, p: Vector2<f64>) -> f64 {
    let d = c1 - c0;
    if d.norm_squared() > 1e-9 {
        ((p - c0).dot(&d) / d.norm_squared()).clamp(0.0, 1.0)
    } else {
        0.5
    }
}

/// Splits the weight between the stance soles for a desired ZMP `zmp`: two soles share it
/// by where `zmp` projects on the segment between them (each sole's centre of pressure
/// takes the rest of the offset, inside its rectangle); one sole carries all of it with
/// its centre of pressure at `zmp`, clamped to the sole.
pub fn distribute_zmp(
    soles: &[(usize, Isometry3<f64>)],
    zmp: Vector2<f64>,
    margin: f64,
) -> Vec<SoleLoad> {
    match soles {
        [(link, pose)] => vec![SoleLoad {
            link: *link,
            share: 1.0,
            cop: clamp_to_sole(pose, zmp, margin),
        }],
        [(l0, p0), (l1, p1)] => {
            let c0 = p0.translation.vector.xy();
            let c1 = p1.translation.vector.xy();
            let d = c1 - c0;
            let s = segment_fraction(c0, c1, zmp);
            let rest = zmp - (c0 + d * s);
            vec![
                SoleLoad {
                    link: *l0,
                    share: 1.0 - s,
                    cop: clamp_to_sole(p0, c0 + rest, margin),
                },
                SoleLoad {
                    link: *l1,
                    share: s,
                    cop: clamp_to_sole(p1, c1 + rest, margin),
                },
            ]
        }
        _ => Vec::new(),
    }
}

/// The height (m) of the lowest of a sole's contact-rectangle corners.
pub(super) fn lowest_corner_z(corners: &[nalgebra::Point3<f64>; 4]) -> f64 {
    corners.iter().map(|c| c.z).fold(f64::INFINITY, f64::min)
}
