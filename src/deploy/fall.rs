//! The one fall rule of every wbumi loop (rollouts, episodes, learned-policy runs, the
//! physics benchmark): the pelvis below a height or the base tilted past an angle. Against a
//! reference that itself goes low (a pick from the floor, a dance), the height threshold
//! drops with the reference pelvis and the tilt is measured from the reference pelvis.

use nalgebra::{Isometry3, Vector3};

/// The pelvis below this height (m) is a fall ...
pub const FALL_PELVIS_HEIGHT_M: f64 = 0.5;
/// ... and so is a base tilt above this angle (deg).
pub const FALL_TILT_DEG: f64 = 45.0;
/// Against a reference, the height threshold is at most the reference pelvis height minus
/// this margin (m). For an upright reference this is the plain criterion.
pub const FALL_MARGIN_BELOW_REFERENCE_M: f64 = 0.2;

/// A fall, as measured at the moment it is detected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fall {
    /// Pelvis height (m).
    pub pelvis_m: f64,
    /// Base tilt (deg), from the reference pelvis where one was given, else from vertical.
    pub tilt_deg: f64,
}

/// The base's tilt from vertical (deg).
pub fn tilt_deg(base: &Isometry3<f64>) -> f64 {
    let z = base.rotation * Vector3::z();
    z.z.clamp(-1.0, 1.0).acos().to_degrees()
}

/// The fall rule: `Some` when `base` has fallen, judged absolutely (`reference: None`) or
/// against the reference pelvis.
pub fn fall_of(base: &Isometry3<f64>, reference: Option<&Isometry3<f64>>) -> Option<Fall> {
    let pelvis_m = base.translation.vector.z;
    let (z_limit, tilt) = match reference {
        None => (FALL_PELVIS_HEIGHT_M, tilt_deg(base)),
        Some(r) => {
            let a = base.rotation * Vector3::z();
            let b = r.rotation * Vector3::z();
            (
                FALL_PELVIS_HEIGHT_M.min(r.translation.vector.z - FALL_MARGIN_BELOW_REFERENCE_M),
                a.dot(&b).clamp(-1.0, 1.0).acos().to_degrees(),
            )
        }
    };
    (pelvis_m < z_limit || tilt > FALL_TILT_DEG).then_some(Fall {
        pelvis_m,
        tilt_deg: tilt,
    })
}

/// Whether `base` has fallen against the reference pelvis (see [`fall_of`]).
pub fn has_fallen(base: &Isometry3<f64>, reference: &Isometry3<f64>) -> bool {
    fall_of(base, Some(reference)).is_some()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn base(z: f64, pitch_deg: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Vector3::new(0.0, 0.0, z).into(),
            UnitQuaternion::from_euler_angles(0.0, pitch_deg.to_radians(), 0.0),
        )
    }

    #[test]
    fn low_or_tilted_is_a_fall_upright_is_not() {
        assert!(fall_of(&base(0.75, 10.0), None).is_none());
        let low = fall_of(&base(0.45, 0.0), None).unwrap();
        assert!((low.pelvis_m - 0.45).abs() < 1e-12);
        let tilted = fall_of(&base(0.75, 50.0), None).unwrap();
        assert!((tilted.tilt_deg - 50.0).abs() < 1e-9);
    }

    #[test]
    fn a_low_reference_lowers_the_threshold_and_tilt_is_relative() {
        // crouching with a crouching reference: not a fall; the same pose alone: a fall
        let crouch = base(0.45, 40.0);
        let reference = base(0.55, 30.0);
        assert!(fall_of(&crouch, None).is_some());
        assert!(fall_of(&crouch, Some(&reference)).is_none());
        // 0.2 m below a low reference is a fall
        assert!(has_fallen(&base(0.30, 30.0), &reference));
        // a high reference never raises the threshold above the plain one
        assert!(!has_fallen(&base(0.55, 0.0), &base(2.0, 0.0)));
    }
}
