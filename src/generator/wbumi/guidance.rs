//! EE guidance of the sampler (spatial guidance in the manner of OmniControl, Xie et al.
//! 2023): at each Euler step the clean estimate's arms are moved toward the EE targets of
//! their frames by one damped least-squares step on the arm joints, and the velocity field
//! takes it from there. Only the 7 joints of each arm move (shoulder, elbow, wrist); the
//! root, legs and waist stay the network's. The targets are the frame-aligned EE condition
//! the network is given; the look-ahead is not used.

use nalgebra::{DMatrix, DVector, Isometry3, Vector3};

use super::repr::{decode_body, Anchor, BODY_DIM, JOINTS_AT, JOINT_INC_AT};
use crate::robot::{g1_frames, Configuration, RobotModel};

/// Damping of the least-squares step (m).
const DAMPING: f64 = 0.05;
/// Weight of the orientation error (rad) against the position error (m).
const ORIENTATION_WEIGHT: f64 = 0.2;

/// The arms' chains: per hand, its link and the dofs of its arm.
#[derive(Debug, Clone)]
pub struct ArmChains {
    hands: [usize; 2],
    dofs: [Vec<usize>; 2],
}

impl ArmChains {
    /// The G1's arms in `model` (the shoulder, elbow and wrist joints of each side).
    pub fn g1(model: &RobotModel) -> Option<Self> {
        let hands = [
            model.link_index(g1_frames::LEFT_HAND)?,
            model.link_index(g1_frames::RIGHT_HAND)?,
        ];
        let dofs = ["left", "right"].map(|side| {
            (0..model.ndof())
                .filter(|&d| {
                    let n = &model.joints[model.dof_joints[d]].name;
                    ["shoulder", "elbow", "wrist"]
                        .iter()
                        .any(|part| n.starts_with(&format!("{side}_{part}")))
                })
                .collect::<Vec<_>>()
        });
        (dofs[0].len() == 7 && dofs[1].len() == 7).then_some(Self { hands, dofs })
    }
}

/// One guidance step on raw body rows (the F future frames): each frame's arm joints move by
/// `gain` times the damped least-squares step toward `targets` (world hand poses of the same
/// frames); the joint increments of the arms are recomputed from the new positions, the
/// first from `last_history_q`. Joints stay within their limits.
pub fn guide_rows(
    model: &RobotModel,
    arms: &ArmChains,
    rows: &mut [[f64; BODY_DIM]],
    anchor: &Anchor,
    targets: &[[Isometry3<f64>; 2]],
    last_history_q: &[f64],
    gain: f64,
) {
    let frames: Vec<Configuration> = decode_body(rows, anchor)
        .into_iter()
        .map(|(c, _)| c)
        .collect();
    for (i, cfg) in frames.iter().enumerate() {
        let Some(target) = targets.get(i) else { break };
        let fk = model.forward_kinematics(cfg);
        for h in 0..2 {
            let link = arms.hands[h];
            let pose = fk.poses[link];
            let dp: Vector3<f64> = target[h].translation.vector - pose.translation.vector;
            let dr = (target[h].rotation * pose.rotation.inverse()).scaled_axis();
            let jac = model.frame_jacobian(&fk, link);
            let dofs = &arms.dofs[h];
            let mut j = DMatrix::zeros(6, dofs.len());
            for (c, &d) in dofs.iter().enumerate() {
                for r in 0..6 {
                    let w = if r < 3 { 1.0 } else { ORIENTATION_WEIGHT };
                    j[(r, c)] = w * jac[(r, 6 + d)];
                }
            }
            let mut e = DVector::zeros(6);
            for r in 0..3 {
                e[r] = dp[r];
                e[3 + r] = ORIENTATION_WEIGHT * dr[r];
            }
            let jjt = &j * j.transpose() + DMatrix::identity(6, 6) * (DAMPING * DAMPING);
            let Some(chol) = jjt.cholesky() else { continue };
            let dq = j.transpose() * chol.solve(&e);
            for (c, &d) in dofs.iter().enumerate() {
                let lim = model.joints[model.dof_joints[d]].limits;
                let q = rows[i][JOINTS_AT + d] + gain * dq[c];
                rows[i][JOINTS_AT + d] = if lim.upper > lim.lower {
                    q.clamp(lim.lower, lim.upper)
                } else {
                    q
                };
            }
        }
    }
    for d in arms.dofs.iter().flatten() {
        let mut prev = last_history_q[*d];
        for r in rows.iter_mut() {
            r[JOINT_INC_AT + d] = r[JOINTS_AT + d] - prev;
            prev = r[JOINTS_AT + d];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::wbumi::repr::encode_body;
    use crate::robot::{load_g1, standing::standing_configuration};

    #[test]
    fn a_guidance_step_moves_the_hands_toward_their_targets_with_the_arms_only() {
        let (model, table) = load_g1().unwrap();
        let arms = ArmChains::g1(&model).expect("the G1 has two 7-dof arms");
        let stand = standing_configuration(&model, &table);
        let anchor = Anchor::of(&stand.base);
        let frames = vec![stand.clone(); 4];
        let contacts = vec![[true, true]; 4];
        let mut rows = encode_body(&frames, &contacts, None, &anchor);
        let before = rows.clone();
        let fk = model.forward_kinematics(&stand);
        let mut target = [fk.poses[arms.hands[0]], fk.poses[arms.hands[1]]];
        target[0].translation.vector += Vector3::new(0.08, 0.0, 0.05);
        target[1].translation.vector += Vector3::new(0.05, -0.03, -0.04);
        let targets = vec![target; 4];
        let dist = |rows: &[[f64; BODY_DIM]]| -> f64 {
            let cfg = &decode_body(&rows[..1], &anchor)[0].0;
            let fk = model.forward_kinematics(cfg);
            (0..2)
                .map(|h| {
                    (fk.poses[arms.hands[h]].translation.vector - target[h].translation.vector)
                        .norm()
                })
                .sum()
        };
        let d0 = dist(&rows);
        for _ in 0..4 {
            guide_rows(&model, &arms, &mut rows, &anchor, &targets, &stand.q, 0.5);
        }
        let d1 = dist(&rows);
        assert!(
            d1 < 0.4 * d0,
            "hands {d0} m from their targets before, {d1} after"
        );
        // only arm joints moved; the root features are untouched
        let arm: Vec<usize> = arms.dofs.iter().flatten().copied().collect();
        for d in 0..model.ndof() {
            if !arm.contains(&d) {
                assert_eq!(rows[0][JOINTS_AT + d], before[0][JOINTS_AT + d], "dof {d}");
            }
        }
        assert_eq!(rows[0][..JOINTS_AT], before[0][..JOINTS_AT]);
        // increments follow the positions
        let d = arm[0];
        assert!(
            (rows[1][JOINT_INC_AT + d] - (rows[1][JOINTS_AT + d] - rows[0][JOINTS_AT + d])).abs()
                < 1e-12
        );
    }
}
