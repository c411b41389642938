//! EE guidance of the sampler (spatial guidance in the manner of OmniControl, Xie et al.
//! 2023): at each Euler step the clean estimate's arms are moved toward the EE targets of
//! their frames by one damped least-squares step on the arm joints, and the velocity field
//! takes it from there: the 7 joints of each arm move (shoulder, elbow, wrist), the root,
//! legs and waist stay the network's. With [`GuidanceBody::WholeBody`] the step is one
//! whole-body IK iteration ([`crate::ik`]) instead: a reach below or beyond the arm's needs
//! the crouch and lean the network may not give it. The targets are the frame-aligned EE
//! condition the network is given (optionally smoothed); the look-ahead is not used.

use nalgebra::{DMatrix, DVector, Isometry3, Translation3, Vector2, Vector3};

use super::repr::{
    decode_body, encode_body, Anchor, BODY_DIM, CONTACT_AT, JOINTS_AT, JOINT_INC_AT,
};
use crate::ik::{IkError, IkSolver, IkTargets, SoleTarget};
use crate::robot::{g1_frames, Configuration, RobotModel};

#[cfg(doc)]
use super::sampling::GuidanceBody;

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
        for (h, dofs) in arms.dofs.iter().enumerate() {
            let Some(dq) = damped_step(model, &fk, arms.hands[h], dofs, &target[h]) else {
                continue;
            };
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

/// One whole-body guidance step on raw body rows (the F future frames): per frame, one IK
/// iteration from the decoded configuration toward the hand `targets`. A sole in contact
/// since the history's end is held where `last_history` has it (the robot's foot), a later
/// contact where the estimate puts it; the centre of mass over the soles on both feet, else
/// where the estimate has it; the pelvis orientation and posture softly at the estimate's.
/// The configuration moves `gain` of the way; the rows are re-encoded from the new
/// configurations (increments from `last_history`), the contact features kept.
pub fn guide_rows_whole_body(
    model: &RobotModel,
    solver: &mut IkSolver,
    rows: &mut [[f64; BODY_DIM]],
    anchor: &Anchor,
    targets: &[[Isometry3<f64>; 2]],
    last_history: &Configuration,
    gain: f64,
) -> Result<(), IkError> {
    let decoded = decode_body(rows, anchor);
    let soles = solver.sole_links();
    let last_fk = model.forward_kinematics(last_history);
    // a sole in contact from the first frame stays where the history left it until the
    // estimate first lifts it (the robot's foot does not slide); later contacts are held
    // where the estimate puts them
    let mut planted: [Option<Isometry3<f64>>; 2] = [0, 1].map(|s| Some(last_fk.poses[soles[s]]));
    let mut frames = Vec::with_capacity(decoded.len());
    for (i, (cfg, contact)) in decoded.iter().enumerate() {
        let Some(target) = targets.get(i) else {
            frames.push(cfg.clone());
            continue;
        };
        for (s, p) in planted.iter_mut().enumerate() {
            if contact[s] <= 0.5 {
                *p = None;
            }
        }
        let both_down = contact[0] > 0.5 && contact[1] > 0.5;
        // the estimate's own poses are needed only for a later contact or a free CoM (the
        // IK iteration does its own forward kinematics)
        let needs_fk = !both_down || (0..2).any(|s| planted[s].is_none() && contact[s] > 0.5);
        let fk = needs_fk.then(|| model.forward_kinematics(cfg));
        let sole = |s: usize| match (planted[s], &fk) {
            (Some(p), _) => SoleTarget::Stance(p),
            (None, Some(fk)) if contact[s] > 0.5 => SoleTarget::Stance(fk.poses[soles[s]]),
            _ => SoleTarget::Free,
        };
        let goal = IkTargets {
            hands: [Some(target[0]), Some(target[1])],
            soles: [sole(0), sole(1)],
            pelvis_rotation: Some(cfg.base.rotation),
            pelvis_height: None,
            pelvis_min_height: None,
            // on both feet, over their centre (where a stance tracker balances it); else
            // where the estimate has it
            com_xy: fk.as_ref().filter(|_| !both_down).map(|fk| {
                let com = model.center_of_mass(fk);
                Vector2::new(com.x, com.y)
            }),
            posture: Some(cfg.q.clone()),
        };
        let (stepped, _) = solver.iterate(cfg, cfg, 1.0 / crate::generator::FPS, &goal)?;
        frames.push(part_way(cfg, &stepped, gain));
    }
    let contacts: Vec<[bool; 2]> = decoded
        .iter()
        .map(|(_, c)| [c[0] > 0.5, c[1] > 0.5])
        .collect();
    let encoded = encode_body(&frames, &contacts, Some(last_history), anchor);
    for (r, e) in rows.iter_mut().zip(encoded) {
        r[..CONTACT_AT].copy_from_slice(&e[..CONTACT_AT]);
    }
    Ok(())
}

/// `gain` of the way from `a` to `b` (joints and root position linearly, the root rotation
/// by slerp).
fn part_way(a: &Configuration, b: &Configuration, gain: f64) -> Configuration {
    let p = a
        .base
        .translation
        .vector
        .lerp(&b.base.translation.vector, gain);
    let r = a.base.rotation.slerp(&b.base.rotation, gain);
    Configuration {
        base: Isometry3::from_parts(Translation3::from(p), r),
        q: a.q
            .iter()
            .zip(&b.q)
            .map(|(x, y)| x + gain * (y - x))
            .collect(),
    }
}

/// The damped least-squares step of `dofs` that moves `link` toward `target` (position and
/// weighted orientation); None where the system is singular.
fn damped_step(
    model: &RobotModel,
    fk: &crate::robot::LinkPoses,
    link: usize,
    dofs: &[usize],
    target: &Isometry3<f64>,
) -> Option<DVector<f64>> {
    let pose = fk.poses[link];
    let dp: Vector3<f64> = target.translation.vector - pose.translation.vector;
    let dr = (target.rotation * pose.rotation.inverse()).scaled_axis();
    let jac = model.frame_jacobian(fk, link);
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
    let chol = jjt.cholesky()?;
    Some(j.transpose() * chol.solve(&e))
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

    #[test]
    fn whole_body_guidance_crouches_for_a_low_reach_the_arm_cannot_make_and_keeps_the_feet() {
        let (model, table) = load_g1().unwrap();
        let arms = ArmChains::g1(&model).unwrap();
        let stand = standing_configuration(&model, &table);
        let anchor = Anchor::of(&stand.base);
        let n = 6;
        let frames = vec![stand.clone(); n];
        let contacts = vec![[true, true]; n];
        let fk = model.forward_kinematics(&stand);
        // the right hand 30 cm forward and 40 cm down: beyond the arm of an upright body
        let mut target = [fk.poses[arms.hands[0]], fk.poses[arms.hands[1]]];
        target[1].translation.vector += Vector3::new(0.30, 0.0, -0.40);
        let targets = vec![target; n];
        let hand_error = |rows: &[[f64; BODY_DIM]]| -> f64 {
            let cfg = &decode_body(&rows[n - 1..], &anchor)[0].0;
            let p = model.forward_kinematics(cfg).poses[arms.hands[1]];
            (p.translation.vector - target[1].translation.vector).norm()
        };
        let mut arm_rows = encode_body(&frames, &contacts, None, &anchor);
        for _ in 0..20 {
            guide_rows(
                &model,
                &arms,
                &mut arm_rows,
                &anchor,
                &targets,
                &stand.q,
                1.0,
            );
        }
        let mut solver = IkSolver::new(&model, stand.q.clone(), Default::default()).unwrap();
        let mut rows = encode_body(&frames, &contacts, None, &anchor);
        for _ in 0..20 {
            guide_rows_whole_body(
                &model,
                &mut solver,
                &mut rows,
                &anchor,
                &targets,
                &stand,
                1.0,
            )
            .unwrap();
        }
        let (arm_only, whole) = (hand_error(&arm_rows), hand_error(&rows));
        assert!(arm_only > 0.05, "the arm alone reaches it: {arm_only} m");
        assert!(whole < 0.01, "whole-body guidance leaves {whole} m");
        let soles = solver.sole_links();
        let cfg = &decode_body(&rows[n - 1..], &anchor)[0].0;
        let after = model.forward_kinematics(cfg);
        for s in soles {
            let slid = (after.poses[s].translation.vector - fk.poses[s].translation.vector).norm();
            assert!(slid < 2e-3, "a planted sole moved {slid} m");
        }
        assert!(
            cfg.base.translation.vector.z < stand.base.translation.vector.z - 0.02,
            "the pelvis did not go down"
        );
        // the contact features are the estimate's, the increments follow the positions
        let enc = encode_body(&frames, &contacts, None, &anchor);
        assert_eq!(rows[2][CONTACT_AT..], enc[2][CONTACT_AT..]);
        let d = 3; // a knee
        assert!(
            (rows[1][JOINT_INC_AT + d] - (rows[1][JOINTS_AT + d] - rows[0][JOINTS_AT + d])).abs()
                < 1e-9
        );
    }
}
