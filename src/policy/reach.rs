//! World-frame hands for a stance tracker: the reference's arm joints re-solved so that the
//! hands reach, from where the robot's pelvis and waist actually are, the world poses the
//! reference puts them at.
//!
//! A stance tracker that follows the reference's upper-body joints (as `balance` does)
//! carries every offset of the robot's body into its hands: a walk that ends a few
//! centimetres off the reference's footsteps ends with the hands as far off the object.
//! [`WorldHands::retarget`] closes that gap with the arm joints only (damped least squares
//! over each arm's chain), so the legs, the centre of mass and the stance tracker's plan are
//! left as the reference has them.

use nalgebra::{DMatrix, DVector, Isometry3, Vector3};

use crate::interface::{MeasuredState, Reference};
use crate::robot::{g1_frames, Configuration, RobotModel};

/// How hard the arms reach.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReachGains {
    /// Gauss-Newton iterations per tick.
    pub iterations: usize,
    /// Damping of the least squares (m, rad).
    pub damping: f64,
    /// Weight of the hand orientation rows against the position rows (1/m).
    pub orientation_weight: f64,
    /// Largest change of an arm joint from the reference's (rad).
    pub max_correction_rad: f64,
    /// A hand offset beyond this is not corrected at all (m): the body is too far off for
    /// the arms to make up for it.
    pub max_offset_m: f64,
    /// Below `max_offset_m` the correction fades in over this much offset (m), so that it
    /// never jumps.
    pub fade_m: f64,
}

impl Default for ReachGains {
    fn default() -> Self {
        Self {
            iterations: 3,
            damping: 0.05,
            orientation_weight: 0.2,
            max_correction_rad: 0.6,
            max_offset_m: 0.45,
            fade_m: 0.15,
        }
    }
}

/// See the module doc.
pub struct WorldHands {
    model: RobotModel,
    gains: ReachGains,
    hands: [usize; 2],
    /// Arm dofs (shoulder, elbow, wrist) on each hand's chain.
    arm_dofs: [Vec<usize>; 2],
    jac: DMatrix<f64>,
}

impl WorldHands {
    /// For `model`, which must have wbumi's G1 hand frames (`None` otherwise).
    pub fn new(model: &RobotModel, gains: ReachGains) -> Option<Self> {
        let hands = [
            model.link_index(g1_frames::LEFT_HAND)?,
            model.link_index(g1_frames::RIGHT_HAND)?,
        ];
        let arm_dofs = hands.map(|h| {
            model
                .chain_dofs(h)
                .into_iter()
                .filter(|&d| {
                    let n = &model.joints[model.dof_joints[d]].name;
                    n.contains("shoulder") || n.contains("elbow") || n.contains("wrist")
                })
                .collect::<Vec<_>>()
        });
        if arm_dofs.iter().any(Vec::is_empty) {
            return None;
        }
        Some(Self {
            model: model.clone(),
            gains,
            hands,
            arm_dofs,
            jac: DMatrix::zeros(6, model.nv()),
        })
    }

    /// `reference` with its arm joints re-solved for the measured pelvis and the measured
    /// joints of everything but the arms, moved `weight` (0..1) of the way from the
    /// reference's.
    pub fn retarget(
        &mut self,
        reference: &Reference,
        measured: &MeasuredState,
        weight: f64,
    ) -> Reference {
        let g = self.gains.clone();
        let fk_ref = self.model.forward_kinematics(&reference.config);
        let targets = self.hands.map(|h| fk_ref.poses[h]);
        let mut cfg = Configuration {
            base: measured.config.base,
            q: measured.config.q.clone(),
        };
        for dofs in &self.arm_dofs {
            for &d in dofs {
                cfg.q[d] = reference.config.q[d];
            }
        }
        let start = self.model.forward_kinematics(&cfg);
        // how much of the correction each arm gets: 1 up to max_offset - fade, 0 beyond
        let share = [0, 1].map(|s| {
            let off = (targets[s].translation.vector
                - start.poses[self.hands[s]].translation.vector)
                .norm();
            ((g.max_offset_m - off) / g.fade_m.max(1e-9)).clamp(0.0, 1.0) * weight.clamp(0.0, 1.0)
        });
        for _ in 0..g.iterations.max(1) {
            let fk = self.model.forward_kinematics(&cfg);
            for side in 0..2 {
                if share[side] == 0.0 {
                    continue;
                }
                let (ep, er) = error(&fk.poses[self.hands[side]], &targets[side]);
                self.model.point_jacobian_into(
                    &fk,
                    self.hands[side],
                    &Vector3::zeros(),
                    &mut self.jac,
                );
                let dofs = &self.arm_dofs[side];
                let mut j = DMatrix::zeros(6, dofs.len());
                for (c, &d) in dofs.iter().enumerate() {
                    for r in 0..6 {
                        let w = if r < 3 { 1.0 } else { g.orientation_weight };
                        j[(r, c)] = w * self.jac[(r, 6 + d)];
                    }
                }
                let e = DVector::from_iterator(
                    6,
                    ep.iter()
                        .copied()
                        .chain(er.iter().map(|x| x * g.orientation_weight)),
                );
                let jjt = &j * j.transpose() + DMatrix::identity(6, 6) * g.damping.powi(2);
                let Some(inv) = jjt.try_inverse() else {
                    continue;
                };
                let dq = j.transpose() * inv * e;
                for (c, &d) in dofs.iter().enumerate() {
                    let lim = &self.model.joints[self.model.dof_joints[d]].limits;
                    let r = reference.config.q[d];
                    let v = (cfg.q[d] + dq[c])
                        .clamp(r - g.max_correction_rad, r + g.max_correction_rad)
                        .clamp(lim.lower, lim.upper);
                    if v.is_finite() {
                        cfg.q[d] = v;
                    }
                }
            }
        }
        let mut out = reference.clone();
        for (side, dofs) in self.arm_dofs.iter().enumerate() {
            for &d in dofs {
                let r = reference.config.q[d];
                out.config.q[d] = r + share[side] * (cfg.q[d] - r);
            }
        }
        out
    }
}

fn error(current: &Isometry3<f64>, target: &Isometry3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (
        target.translation.vector - current.translation.vector,
        (target.rotation * current.rotation.inverse()).scaled_axis(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    fn setup() -> (RobotModel, Reference) {
        let (model, table) = crate::robot::load_g1().unwrap();
        let mut config = Configuration::zero(&model);
        config.q = table.stand_pose();
        config.base.translation.vector.z = 0.78;
        // the right arm reaching forward a little, as in a grasp
        let d = model.dof_index("right_elbow_joint").unwrap();
        config.q[d] = 0.6;
        let qd = vec![0.0; model.ndof()];
        (model, Reference { config, qd })
    }

    fn measured_at(
        model: &RobotModel,
        reference: &Reference,
        offset: Vector3<f64>,
    ) -> MeasuredState {
        let mut config = reference.config.clone();
        config.base = Translation3::from(offset) * config.base;
        // legs a little off the reference too: the retarget must keep the measured ones
        let d = model.dof_index("left_knee_joint").unwrap();
        config.q[d] += 0.05;
        MeasuredState {
            time: 0.0,
            config,
            base_lin_vel: Vector3::zeros(),
            base_ang_vel: Vector3::zeros(),
            qd: vec![0.0; model.ndof()],
            feet: Default::default(),
        }
    }

    #[test]
    fn the_arms_make_up_an_offset_of_the_body() {
        let (model, reference) = setup();
        let mut reach = WorldHands::new(&model, ReachGains::default()).unwrap();
        let measured = measured_at(&model, &reference, Vector3::new(0.06, -0.04, 0.0));
        let out = reach.retarget(&reference, &measured, 1.0);
        let hand = |c: &Configuration, s: usize| {
            model.forward_kinematics(c).poses[reach.hands[s]]
                .translation
                .vector
        };
        let mut body = measured.config.clone();
        for dofs in &reach.arm_dofs {
            for &d in dofs {
                body.q[d] = out.config.q[d];
            }
        }
        for s in 0..2 {
            let before = {
                let mut c = measured.config.clone();
                c.q = reference.config.q.clone();
                (hand(&c, s) - hand(&reference.config, s)).norm()
            };
            let after = (hand(&body, s) - hand(&reference.config, s)).norm();
            assert!(before > 0.05, "the offset should move the hand: {before}");
            assert!(after < 0.01, "hand {s} still {after} m off (was {before})");
        }
        // only arm joints change
        for d in 0..model.ndof() {
            if !reach.arm_dofs.iter().any(|a| a.contains(&d)) {
                assert_eq!(out.config.q[d], reference.config.q[d], "dof {d}");
            }
        }
    }

    #[test]
    fn a_body_too_far_off_leaves_the_arms_on_the_reference() {
        let (model, reference) = setup();
        let mut reach = WorldHands::new(&model, ReachGains::default()).unwrap();
        let measured = measured_at(&model, &reference, Vector3::new(0.6, 0.0, 0.0));
        let out = reach.retarget(&reference, &measured, 1.0);
        assert_eq!(out.config.q, reference.config.q);
    }
}
