//! Support schedules: which sole is planted when, where, and where the centre of mass goes.
//!
//! A schedule is the soles' initial poses plus a list of footsteps. Between a step's lift and
//! land times its foot swings (horizontal position and yaw on a minimum-jerk profile, height
//! on a `sin(π s)` arc); otherwise it is planted. The CoM target is over the stance foot
//! during a swing, and moves on a minimum-jerk profile between support centres while both
//! feet are down. Fixed double support (the paper's IK configuration) is a schedule with no
//! footsteps.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};

use crate::ik::SoleTarget;

/// A foot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Foot {
    /// The left foot (index 0).
    Left,
    /// The right foot (index 1).
    Right,
}

impl Foot {
    /// 0 for left, 1 for right.
    pub fn index(self) -> usize {
        match self {
            Foot::Left => 0,
            Foot::Right => 1,
        }
    }

    /// The other foot.
    pub fn other(self) -> Foot {
        match self {
            Foot::Left => Foot::Right,
            Foot::Right => Foot::Left,
        }
    }
}

/// One footstep: `foot` lifts at `lift_s`, lands at `land_s` on `target` (a sole pose).
#[derive(Debug, Clone, PartialEq)]
pub struct Footstep {
    /// Which foot.
    pub foot: Foot,
    /// Lift-off time (s).
    pub lift_s: f64,
    /// Touch-down time (s).
    pub land_s: f64,
    /// Sole pose at touch-down.
    pub target: Isometry3<f64>,
}

/// Errors in a support schedule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SupportError {
    /// A footstep is malformed or overlaps another.
    #[error("footstep {index}: {message}")]
    Footstep {
        /// Index in the list.
        index: usize,
        /// What is wrong.
        message: String,
    },
}

/// Soles' initial poses and the footsteps that follow.
#[derive(Debug, Clone, PartialEq)]
pub struct SupportSchedule {
    /// Left and right sole poses at t = 0.
    pub initial: [Isometry3<f64>; 2],
    /// Footsteps in time order, never two feet in the air at once.
    pub steps: Vec<Footstep>,
    /// Peak swing height (m).
    pub swing_height_m: f64,
}

/// Minimum-jerk blend `10s³ − 15s⁴ + 6s⁵` of `s` clamped to [0, 1].
pub fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

fn yaw_of(p: &Isometry3<f64>) -> f64 {
    p.rotation.euler_angles().2
}

fn planar(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
    )
}

fn blend_pose(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(a.translation.vector.lerp(&b.translation.vector, s)),
        a.rotation.slerp(&b.rotation, s),
    )
}

impl SupportSchedule {
    /// Both feet planted at `soles` for ever (the paper's fixed double support).
    pub fn double_support(soles: [Isometry3<f64>; 2]) -> Self {
        Self {
            initial: soles,
            steps: Vec::new(),
            swing_height_m: 0.08,
        }
    }

    /// Checks times and ordering.
    pub fn validate(&self) -> Result<(), SupportError> {
        let mut last_land = f64::NEG_INFINITY;
        for (i, s) in self.steps.iter().enumerate() {
            let err = |message: String| SupportError::Footstep { index: i, message };
            if !(s.lift_s.is_finite() && s.land_s.is_finite() && s.land_s > s.lift_s) {
                return Err(err(format!(
                    "land {} must come after lift {}",
                    s.land_s, s.lift_s
                )));
            }
            if s.lift_s < last_land {
                return Err(err("lifts before the previous step has landed".into()));
            }
            last_land = s.land_s;
        }
        Ok(())
    }

    /// The time the last step lands (0 without steps).
    pub fn end_s(&self) -> f64 {
        self.steps.last().map_or(0.0, |s| s.land_s)
    }

    /// Sole poses planted before time `t` (the last landing of each foot).
    fn planted_before(&self, t: f64) -> [Isometry3<f64>; 2] {
        let mut p = self.initial;
        for s in &self.steps {
            if s.land_s <= t {
                p[s.foot.index()] = s.target;
            }
        }
        p
    }

    /// What each sole does at time `t`.
    pub fn sole_targets(&self, t: f64) -> [SoleTarget; 2] {
        let planted = self.planted_before(t);
        let mut out = [
            SoleTarget::Stance(planted[0]),
            SoleTarget::Stance(planted[1]),
        ];
        if let Some(s) = self.steps.iter().find(|s| s.lift_s <= t && t < s.land_s) {
            let u = (t - s.lift_s) / (s.land_s - s.lift_s);
            let from = planted[s.foot.index()];
            let mut pose = blend_pose(&from, &s.target, min_jerk(u));
            let ground = from.translation.vector.z
                + (s.target.translation.vector.z - from.translation.vector.z) * min_jerk(u);
            pose.translation.vector.z =
                ground + self.swing_height_m * (std::f64::consts::PI * u).sin();
            out[s.foot.index()] = SoleTarget::Swing(pose);
        }
        out
    }

    /// The horizontal CoM target at time `t`: over the stance sole during a swing, blended
    /// (minimum jerk) between support centres while both feet are down, and back to the
    /// centre of both soles after the last step.
    pub fn com_target(&self, t: f64) -> Vector2<f64> {
        // support centres as (time from which the CoM must be there, point)
        let centre = |p: &[Isometry3<f64>; 2]| {
            let c: Vector3<f64> = (p[0].translation.vector + p[1].translation.vector) * 0.5;
            Vector2::new(c.x, c.y)
        };
        let mut keys: Vec<(f64, f64, Vector2<f64>)> = Vec::new(); // (from, to, point) held
        let mut planted = self.initial;
        keys.push((f64::NEG_INFINITY, 0.0, centre(&planted)));
        for s in &self.steps {
            let stance = planted[s.foot.other().index()].translation.vector;
            keys.push((s.lift_s, s.land_s, Vector2::new(stance.x, stance.y)));
            planted[s.foot.index()] = s.target;
        }
        keys.push((self.end_s() + 0.4, f64::INFINITY, centre(&planted)));
        // inside a hold: that point; between holds: blend from the previous to the next
        for w in keys.windows(2) {
            let (a_from, a_to, a) = w[0];
            let (b_from, _, b) = w[1];
            if t >= a_from && t < a_to {
                return a;
            }
            if t >= a_to && t < b_from {
                let s = (t - a_to) / (b_from - a_to);
                return a.lerp(&b, min_jerk(s));
            }
        }
        keys.last().expect("non-empty").2
    }

    /// A walk: from the current soles, at least `steps` (and at least 2) alternating steps
    /// (the leading foot first; more when needed to keep each step within 0.25 m forward,
    /// 0.1 m sideways and 0.3 rad of turn) covering `(dx, dy)` in the starting heading frame and
    /// turning by `dyaw` in total; each step `swing_s` long after `shift_s` of double
    /// support (time for the CoM to move over the stance foot). The last step brings the
    /// feet together.
    pub fn walk(
        soles: [Isometry3<f64>; 2],
        dx: f64,
        dy: f64,
        dyaw: f64,
        steps: usize,
        shift_s: f64,
        swing_s: f64,
    ) -> Self {
        let mut sched = Self::double_support(soles);
        if steps == 0 {
            return sched;
        }
        let mid = (soles[0].translation.vector + soles[1].translation.vector) * 0.5;
        let yaw0 = 0.5 * (yaw_of(&soles[0]) + yaw_of(&soles[1]));
        let half_width = 0.5
            * (soles[0].translation.vector - soles[1].translation.vector)
                .xy()
                .norm();
        // the leading foot moves first: left when stepping or turning left (or straight)
        let mut foot = if dy < -1e-9 || (dy.abs() <= 1e-9 && dyaw < -1e-9) {
            Foot::Right
        } else {
            Foot::Left
        };
        let mut t = 0.0;
        // each step moves a foot by about 2 / (n - 1) of the total: keep steps within
        // 0.25 m forward, 0.1 m sideways and 0.3 rad of turn
        let need = |total: f64, max_step: f64| (2.0 * total.abs() / max_step).ceil() as usize + 1;
        let n = steps
            .max(2)
            .max(need(dx, 0.25))
            .max(need(dy, 0.1))
            .max(need(dyaw, 0.3));
        for i in 0..n {
            // progress of this step (the last two bring the pair to the goal)
            let k = ((i + 1) as f64 / (n - 1) as f64).min(1.0);
            let yaw = yaw0 + dyaw * k;
            let (c, s) = (yaw0.cos(), yaw0.sin());
            let centre = Vector2::new(
                mid.x + c * dx * k - s * dy * k,
                mid.y + s * dx * k + c * dy * k,
            );
            let side = if foot == Foot::Left { 1.0 } else { -1.0 };
            let offset = Vector2::new(-yaw.sin(), yaw.cos()) * (side * half_width);
            let p = centre + offset;
            t += shift_s;
            sched.steps.push(Footstep {
                foot,
                lift_s: t,
                land_s: t + swing_s,
                target: planar(p.x, p.y, soles[foot.index()].translation.vector.z, yaw),
            });
            t += swing_s;
            foot = foot.other();
        }
        sched
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn soles() -> [Isometry3<f64>; 2] {
        [planar(0.0, 0.12, 0.0, 0.0), planar(0.0, -0.12, 0.0, 0.0)]
    }

    #[test]
    fn double_support_holds_both_feet() {
        let s = SupportSchedule::double_support(soles());
        for t in [0.0, 1.0, 100.0] {
            assert_eq!(
                s.sole_targets(t),
                [
                    SoleTarget::Stance(soles()[0]),
                    SoleTarget::Stance(soles()[1])
                ]
            );
            assert!((s.com_target(t) - Vector2::zeros()).norm() < 1e-12);
        }
    }

    #[test]
    fn a_walk_reaches_its_goal_one_foot_at_a_time() {
        let s = SupportSchedule::walk(soles(), 1.0, 0.0, 0.0, 4, 0.4, 0.5);
        s.validate().unwrap();
        let end = s.end_s();
        let last = s.sole_targets(end + 1.0);
        for (f, y) in [(0, 0.12), (1, -0.12)] {
            let SoleTarget::Stance(p) = last[f] else {
                panic!()
            };
            assert!((p.translation.vector - Vector3::new(1.0, y, 0.0)).norm() < 1e-9);
        }
        // never both feet swinging; the swing foot rises and lands
        let mut t = 0.0;
        let mut peak: f64 = 0.0;
        while t < end {
            let st = s.sole_targets(t);
            let swinging = st
                .iter()
                .filter(|x| matches!(x, SoleTarget::Swing(_)))
                .count();
            assert!(swinging <= 1);
            for x in st {
                if let SoleTarget::Swing(p) = x {
                    peak = peak.max(p.translation.vector.z);
                }
            }
            t += 1.0 / 30.0;
        }
        assert!((peak - s.swing_height_m).abs() < 0.01);
        // the CoM is over the stance foot during the first swing
        let first = &s.steps[0];
        let mid = 0.5 * (first.lift_s + first.land_s);
        let stance = soles()[first.foot.other().index()].translation.vector;
        assert!((s.com_target(mid) - stance.xy()).norm() < 1e-9);
    }

    #[test]
    fn turns_and_side_steps_end_on_target() {
        let s = SupportSchedule::walk(soles(), 0.0, 0.0, std::f64::consts::FRAC_PI_2, 4, 0.4, 0.5);
        let SoleTarget::Stance(l) = s.sole_targets(100.0)[0] else {
            panic!()
        };
        assert!((yaw_of(&l) - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let side = SupportSchedule::walk(soles(), 0.0, 0.3, 0.0, 2, 0.4, 0.5);
        assert_eq!(side.steps[0].foot, Foot::Left);
        let SoleTarget::Stance(r) = side.sole_targets(100.0)[1] else {
            panic!()
        };
        assert!((r.translation.vector.y - (0.3 - 0.12)).abs() < 1e-9);
    }

    #[test]
    fn overlapping_steps_are_rejected() {
        let mut s = SupportSchedule::walk(soles(), 0.5, 0.0, 0.0, 2, 0.4, 0.5);
        s.steps[1].lift_s = s.steps[0].lift_s;
        assert!(s.validate().is_err());
    }
}
