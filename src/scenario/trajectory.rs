//! The scripted EE trajectories: keyframes with minimum-jerk interpolation between them.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::spec::{Hand, Scenario};
use crate::generator::support::min_jerk;
use crate::generator::EeFrame;

/// One hand's keyframed trajectory: `(t, pose)` pairs from t = 0 (the initial pose) on.
#[derive(Debug, Clone, PartialEq)]
pub struct HandTrajectory {
    /// Keyframes in time order; the first is at t = 0.
    pub keys: Vec<(f64, Isometry3<f64>)>,
    /// Linear (dense samples of a trajectory file or clip) rather than min-jerk (keyframes)
    /// between keys.
    pub linear: bool,
}

impl HandTrajectory {
    /// The pose at `t`: min-jerk between the surrounding keyframes (position linear in the
    /// profile, orientation slerped), held after the last.
    pub fn sample(&self, t: f64) -> Isometry3<f64> {
        let keys = &self.keys;
        for w in keys.windows(2) {
            let ((t0, a), (t1, b)) = (w[0], w[1]);
            if t < t1 {
                let u = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
                let s = if self.linear { u } else { min_jerk(u) };
                let p = a.translation.vector.lerp(&b.translation.vector, s);
                let r = a.rotation.slerp(&b.rotation, s);
                return Isometry3::from_parts(Translation3::from(p), r);
            }
        }
        keys.last().expect("a trajectory has its initial key").1
    }
}

/// Both hands' scripted trajectories: what the task demonstration would have the EE do.
#[derive(Debug, Clone, PartialEq)]
pub struct EeScript {
    /// Left and right hand.
    pub hands: [HandTrajectory; 2],
}

fn rpy(v: [f64; 3]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(v[0].to_radians(), v[1].to_radians(), v[2].to_radians())
}

impl EeScript {
    /// A script from dense per-hand samples (linear between them).
    pub fn from_samples(samples: [Vec<(f64, Isometry3<f64>)>; 2]) -> Self {
        Self {
            hands: samples.map(|keys| HandTrajectory { keys, linear: true }),
        }
    }

    /// The script of `scenario` starting from the hands' initial poses: its EE trajectory
    /// file when it has one, else its keyframes (min-jerk from the initial poses).
    pub fn new(scenario: &Scenario, initial: [Isometry3<f64>; 2]) -> Self {
        if let Some(s) = &scenario.ee_samples {
            return Self::from_samples(s.clone());
        }
        let hands = [Hand::Left, Hand::Right].map(|hand| {
            let mut keys = vec![(0.0, initial[hand.index()])];
            for k in scenario.keyframes.iter().filter(|k| k.hand == hand) {
                let prev = keys.last().expect("initial").1;
                let p = k
                    .position
                    .map_or(prev.translation.vector, |p| Vector3::new(p[0], p[1], p[2]));
                let r = match (k.rpy_deg, k.rotate_deg) {
                    (Some(a), _) => rpy(a),
                    (None, Some(d)) => rpy(d) * prev.rotation,
                    (None, None) => prev.rotation,
                };
                keys.push((k.t, Isometry3::from_parts(Translation3::from(p), r)));
            }
            HandTrajectory {
                keys,
                linear: false,
            }
        });
        Self { hands }
    }

    /// Both hands' poses at `t`.
    pub fn sample(&self, t: f64) -> EeFrame {
        EeFrame {
            left: self.hands[0].sample(t),
            right: self.hands[1].sample(t),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn keyframes_are_reached_and_motion_is_smooth() {
        let text = r#"
name = "t"
duration_s = 3.0
[[keyframes]]
hand = "left"
t = 1.0
position = [0.4, 0.2, 0.9]
[[keyframes]]
hand = "left"
t = 2.0
rotate_deg = [0.0, 0.0, 90.0]
"#;
        let s = Scenario::from_toml_str(text, Path::new("t.toml")).unwrap();
        let init = Isometry3::translation(0.1, 0.2, 0.7);
        let script = EeScript::new(&s, [init, Isometry3::translation(0.1, -0.2, 0.7)]);
        let l = &script.hands[0];
        assert_eq!(l.keys.len(), 3);
        assert!((l.sample(0.0).translation.vector - init.translation.vector).norm() < 1e-12);
        let at1 = l.sample(1.0).translation.vector;
        assert!((at1 - Vector3::new(0.4, 0.2, 0.9)).norm() < 1e-12);
        // the second key keeps the position and turns 90 deg about z
        let end = l.sample(5.0);
        assert!((end.translation.vector - at1).norm() < 1e-12);
        assert!((end.rotation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        // min-jerk: zero velocity at the keys, peak 1.875x the mean in the middle
        let v = |t: f64| {
            (l.sample(t + 1e-4).translation.vector - l.sample(t - 1e-4).translation.vector).norm()
                / 2e-4
        };
        let mean = (Vector3::new(0.4, 0.2, 0.9) - init.translation.vector).norm();
        assert!(v(1e-3) < 1e-2 * mean);
        assert!((v(0.5) / mean - 1.875).abs() < 1e-3);
        // the right hand without keys holds its pose
        assert_eq!(
            script.hands[1].sample(2.0),
            Isometry3::translation(0.1, -0.2, 0.7)
        );
    }
}
