//! Foot contact labels and foot slip (paper: the contact label of the representation, the
//! "foot velocity in contact" column of the offline table, and closed-loop foot slip).

use nalgebra::Vector3;

use crate::error::{check_finite, check_fps, MetricError, Result};

/// The paper's contact thresholds: ankle height below 0.08 m ...
pub const CONTACT_HEIGHT_M: f64 = 0.08;
/// ... and ankle speed below 0.1 m/s.
pub const CONTACT_SPEED_M_S: f64 = 0.1;
/// Measured stance: the sole carries a normal force above this share of the robot's weight
/// (what a foot's force sensor gives).
pub const STANCE_FORCE_SHARE: f64 = 0.05;

/// Ankle speed per frame (m/s): backward differences, frame 0 takes frame 1's value.
pub fn ankle_speed(p: &[Vector3<f64>], fps: f64) -> Vec<f64> {
    let mut v: Vec<f64> = p.windows(2).map(|w| (w[1] - w[0]).norm() * fps).collect();
    if let Some(&first) = v.first() {
        v.insert(0, first);
    } else if !p.is_empty() {
        v.push(0.0);
    }
    v
}

/// Contact labels per frame: `z_k < 0.08 m` and `‖v_k‖ < 0.1 m/s` (the paper's rule), from
/// ankle positions of whichever motion the caller chooses: the recorded (executed) motion
/// or the generated reference. The label depends only on the positions it is given.
pub fn contact_labels(ankle: &[Vector3<f64>], fps: f64) -> Result<Vec<bool>> {
    check_fps(fps)?;
    if ankle.is_empty() {
        return Err(MetricError::Empty {
            what: "ankle positions",
        });
    }
    check_finite("ankle positions", ankle.iter().flat_map(|v| v.iter()), 3)?;
    let s = ankle_speed(ankle, fps);
    Ok(ankle
        .iter()
        .zip(&s)
        .map(|(p, &v)| p.z < CONTACT_HEIGHT_M && v < CONTACT_SPEED_M_S)
        .collect())
}

/// Stance labels per frame from the sole's measured normal force (N): the force is above
/// [`STANCE_FORCE_SHARE`] of `weight_n`. Unlike [`contact_labels`] the label does not depend
/// on the foot's speed, so a loaded foot that slides fast stays in stance and counts.
pub fn contact_labels_from_force(normal_force_n: &[f64], weight_n: f64) -> Result<Vec<bool>> {
    if normal_force_n.is_empty() {
        return Err(MetricError::Empty {
            what: "sole normal forces",
        });
    }
    check_finite("sole normal forces", normal_force_n.iter(), 1)?;
    if !(weight_n.is_finite() && weight_n > 0.0) {
        return Err(MetricError::Invalid {
            what: "robot weight",
            message: format!("{weight_n} N; must be positive"),
        });
    }
    Ok(normal_force_n
        .iter()
        .map(|&f| f > STANCE_FORCE_SHARE * weight_n)
        .collect())
}

/// Foot slip of one foot.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FootSlip {
    /// Mean horizontal ankle speed over stance frames (cm/s).
    pub slip_cm_s: f64,
    /// Mean 3-D ankle speed over stance frames (m/s): the offline table's "foot velocity
    /// in contact".
    pub contact_speed_m_s: f64,
    /// Number of stance frames (at least 1).
    pub stance_frames: usize,
}

/// Foot slip of the executed ankle track `ankle` given stance labels `stance` (from
/// [`contact_labels`] of either motion, or [`contact_labels_from_force`]). Speeds are
/// backward differences; frame 0 is excluded (it has no velocity). `None` when no frame
/// after the first is in stance: such a foot has no slip to measure (never a 0).
pub fn foot_slip(ankle: &[Vector3<f64>], stance: &[bool], fps: f64) -> Result<Option<FootSlip>> {
    check_fps(fps)?;
    crate::error::check_len("foot slip", ankle.len(), stance.len())?;
    check_finite("ankle positions", ankle.iter().flat_map(|v| v.iter()), 3)?;
    let (mut h, mut s, mut n) = (0.0, 0.0, 0usize);
    for k in 1..ankle.len() {
        if stance[k] {
            let d = (ankle[k] - ankle[k - 1]) * fps;
            h += d.xy().norm();
            s += d.norm();
            n += 1;
        }
    }
    Ok((n > 0).then(|| FootSlip {
        slip_cm_s: 100.0 * h / n as f64,
        contact_speed_m_s: s / n as f64,
        stance_frames: n,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_foot_sliding_at_known_speed_in_stance_gives_that_slip() {
        // 2 cm/s along x at 3 cm height: in stance (speed 0.02 < 0.1, height < 0.08)
        let fps = 30.0;
        let p: Vec<_> = (0..60)
            .map(|k| Vector3::new(0.02 * k as f64 / fps, 0.0, 0.03))
            .collect();
        let labels = contact_labels(&p, fps).unwrap();
        assert!(labels.iter().all(|&l| l));
        let s = foot_slip(&p, &labels, fps).unwrap().unwrap();
        assert!((s.slip_cm_s - 2.0).abs() < 1e-9, "{s:?}");
        assert!((s.contact_speed_m_s - 0.02).abs() < 1e-12);
        assert_eq!(s.stance_frames, 59);
    }

    #[test]
    fn a_lifted_or_fast_foot_is_not_in_stance() {
        let fps = 30.0;
        let lifted: Vec<_> = (0..30)
            .map(|k| Vector3::new(0.02 * k as f64 / fps, 0.0, 0.12))
            .collect();
        let l = contact_labels(&lifted, fps).unwrap();
        assert!(l.iter().all(|&x| !x));
        // no stance frame: no slip figure at all, not a perfect 0
        assert_eq!(foot_slip(&lifted, &l, fps).unwrap(), None);
        let fast: Vec<_> = (0..30)
            .map(|k| Vector3::new(0.5 * k as f64 / fps, 0.0, 0.03))
            .collect();
        assert!(contact_labels(&fast, fps).unwrap().iter().all(|&x| !x));
    }

    #[test]
    fn labels_can_come_from_the_other_motion() {
        let fps = 30.0;
        let planted = vec![Vector3::new(0.0, 0.0, 0.03); 10];
        let sliding: Vec<_> = (0..10)
            .map(|k| Vector3::new(0.05 * k as f64 / fps, 0.0, 0.03))
            .collect();
        let labels = contact_labels(&planted, fps).unwrap();
        let s = foot_slip(&sliding, &labels, fps).unwrap().unwrap();
        assert!((s.slip_cm_s - 5.0).abs() < 1e-9);
        assert!(foot_slip(&sliding, &labels[..5], fps).is_err());
    }

    #[test]
    fn a_loaded_foot_sliding_fast_is_measured_by_force_but_not_by_the_papers_rule() {
        // a loaded sole dragged at 30 cm/s, 3 cm up: the paper's rule (speed < 0.1 m/s) sees
        // no stance, the force rule sees 30 cm/s of slip
        let fps = 50.0;
        let p: Vec<_> = (0..50)
            .map(|k| Vector3::new(0.3 * k as f64 / fps, 0.0, 0.03))
            .collect();
        let weight = 35.0 * 9.81;
        let force = vec![0.5 * weight; p.len()];
        let inferred = contact_labels(&p, fps).unwrap();
        assert_eq!(foot_slip(&p, &inferred, fps).unwrap(), None);
        let loaded = contact_labels_from_force(&force, weight).unwrap();
        let s = foot_slip(&p, &loaded, fps).unwrap().unwrap();
        assert!((s.slip_cm_s - 30.0).abs() < 1e-9, "{s:?}");
        assert!(s.slip_cm_s > 100.0 * CONTACT_SPEED_M_S);
        // an unloaded (swing) foot is out of stance whatever its speed
        let light = vec![0.04 * weight; p.len()];
        assert!(contact_labels_from_force(&light, weight)
            .unwrap()
            .iter()
            .all(|&l| !l));
        assert!(contact_labels_from_force(&[f64::NAN], weight).is_err());
        assert!(contact_labels_from_force(&force, 0.0).is_err());
    }
}
