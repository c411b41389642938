//! The IK reference generator (the paper's "IK (ref.)" row): each future frame solves the
//! whole-body IK for that frame's EE targets from the previous frame's solution, with the
//! soles from the support schedule (fixed double support by default, as in the paper), the
//! CoM over the support and the pelvis upright facing the feet's mean heading.

use std::time::Instant;

use nalgebra::UnitQuaternion;

use super::{
    Generator, GeneratorError, GeneratorInput, GeneratorOutput, FPS, HISTORY, PRIMITIVE,
    PRIMITIVES_PER_REPLAN,
};
use crate::ik::{IkSolver, IkTargets, IkWeights, SoleTarget};
use crate::robot::RobotModel;

/// The IK reference generator.
pub struct IkGenerator {
    solver: IkSolver,
    /// IK iterations per 30 Hz frame.
    pub iterations: usize,
}

impl IkGenerator {
    /// An IK generator for `model`, regularized towards `posture`.
    pub fn new(model: &RobotModel, posture: Vec<f64>) -> Result<Self, GeneratorError> {
        Ok(Self {
            solver: IkSolver::new(model, posture, IkWeights::default())?,
            iterations: 2,
        })
    }

    /// The solver (for its figures and settings).
    pub fn solver_mut(&mut self) -> &mut IkSolver {
        &mut self.solver
    }
}

/// The upright orientation facing the mean heading of the two sole targets.
pub fn pelvis_facing(soles: &[SoleTarget; 2], fallback_yaw: f64) -> UnitQuaternion<f64> {
    let yaws: Vec<f64> = soles
        .iter()
        .filter_map(|s| match s {
            SoleTarget::Stance(p) | SoleTarget::Swing(p) => Some(p.rotation.euler_angles().2),
            SoleTarget::Free => None,
        })
        .collect();
    let yaw = if yaws.is_empty() {
        fallback_yaw
    } else {
        // circular mean
        let (s, c) = yaws
            .iter()
            .fold((0.0, 0.0), |(s, c), y| (s + y.sin(), c + y.cos()));
        s.atan2(c)
    };
    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
}

impl Generator for IkGenerator {
    fn name(&self) -> &str {
        "ik"
    }

    fn generate(&mut self, input: &GeneratorInput<'_>) -> Result<GeneratorOutput, GeneratorError> {
        input.validate()?;
        let clock = Instant::now();
        let current = &input.history[HISTORY - 1];
        let model = self.solver.model();
        let fk = model.forward_kinematics(current);
        let [ls, rs] = self.solver.sole_links();
        let held = [
            SoleTarget::Stance(fk.poses[ls]),
            SoleTarget::Stance(fk.poses[rs]),
        ];
        let yaw0 = current.base.rotation.euler_angles().2;
        let mut c = current.clone();
        let mut primitives = Vec::with_capacity(PRIMITIVES_PER_REPLAN);
        for p in 0..PRIMITIVES_PER_REPLAN {
            let mut prim = Vec::with_capacity(PRIMITIVE);
            for k in 0..PRIMITIVE {
                let frame = 1 + p * PRIMITIVE + k;
                let t = input.time_s + frame as f64 / FPS;
                let ee = &input.ee_targets[HISTORY - 1 + frame];
                let soles = input.support.map_or(held, |s| s.sole_targets(t));
                let targets = IkTargets {
                    hands: [Some(ee.left), Some(ee.right)],
                    soles,
                    pelvis_rotation: Some(pelvis_facing(&soles, yaw0)),
                    pelvis_height: None,
                    pelvis_min_height: None,
                    com_xy: input.support.map(|s| s.com_target(t)),
                    posture: None,
                };
                c = self
                    .solver
                    .solve_frame(&c, 1.0 / FPS, &targets, self.iterations)?;
                if !c
                    .q
                    .iter()
                    .chain(c.base.translation.vector.iter())
                    .all(|v| v.is_finite())
                {
                    return Err(GeneratorError::NonFinite {
                        name: "ik".into(),
                        frame,
                    });
                }
                prim.push(c.clone());
            }
            primitives.push(prim);
        }
        Ok(GeneratorOutput {
            primitives,
            wall_s: clock.elapsed().as_secs_f64(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::{EeFrame, LOOK_AHEAD};
    use crate::robot::{g1_frames, load_g1, standing::standing_configuration};
    use nalgebra::{Translation3, Vector3};

    #[test]
    fn follows_a_moving_hand_target_with_planted_feet() {
        let (model, table) = load_g1().unwrap();
        let stand = standing_configuration(&model, &table);
        let mut generator = IkGenerator::new(&model, stand.q.clone()).unwrap();
        let fk = model.forward_kinematics(&stand);
        let lh = model.link_index(g1_frames::LEFT_HAND).unwrap();
        let rh = model.link_index(g1_frames::RIGHT_HAND).unwrap();
        let history = vec![stand.clone(); HISTORY];
        // left hand moves 15 cm forward and 10 cm up over the window, right hand holds
        let n = HISTORY + PRIMITIVE + LOOK_AHEAD;
        let targets: Vec<EeFrame> = (0..n)
            .map(|i| {
                let s = (i as f64 / (n - 1) as f64).min(1.0);
                let mut l = fk.poses[lh];
                l.translation =
                    Translation3::from(l.translation.vector + Vector3::new(0.15, 0.0, 0.1) * s);
                EeFrame {
                    left: l,
                    right: fk.poses[rh],
                }
            })
            .collect();
        let input = GeneratorInput {
            history: &history,
            ee_targets: &targets,
            support: None,
            time_s: 0.0,
            seed: 0,
        };
        let out = generator.generate(&input).unwrap();
        assert_eq!(out.primitives.len(), 2);
        assert!(out.primitives.iter().all(|p| p.len() == PRIMITIVE));
        let ls = model.link_index(g1_frames::LEFT_SOLE).unwrap();
        for (p, prim) in out.primitives.iter().enumerate() {
            for (k, c) in prim.iter().enumerate() {
                let frame = 1 + p * PRIMITIVE + k;
                let f = model.forward_kinematics(c);
                let target = &targets[HISTORY - 1 + frame];
                let e = (f.poses[lh].translation.vector - target.left.translation.vector).norm();
                assert!(e < 0.005, "frame {frame}: hand {e} m off");
                let d = (f.poses[ls].translation.vector - fk.poses[ls].translation.vector).norm();
                assert!(d < 0.002, "frame {frame}: sole drifted {d} m");
            }
        }
        // wrong lengths are errors
        let short = GeneratorInput {
            ee_targets: &targets[..10],
            ..input
        };
        assert!(generator.generate(&short).is_err());
    }
}
