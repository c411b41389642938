//! Whole-body differential IK, in the spirit of mink: small tasks (hand frames, stance soles,
//! pelvis orientation and height, centre of mass, posture) composed into one QP over the
//! configuration step `dq` (6 base + 29 joints, our Jacobian convention), with joint position
//! and velocity limits as bounds and damping for regularity:
//!
//! `min Σ_t w_t ‖J_t dq − e_t‖² + λ‖dq‖²  s.t.  max(q_min − q, −v_max Δt) ≤ dq_j ≤ min(q_max − q, v_max Δt)`
//!
//! Stance soles are stiff tasks (weight 10⁴× the hands), which keeps the QP box-constrained
//! and solvable by [`qp::solve_box_qp`] with a warm-started active set.

pub mod qp;

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3xX, Vector2, Vector3};

use crate::robot::{g1_frames, Configuration, LinkPoses, RobotModel};
use qp::{solve_box_qp, Bound, QpError};

/// Errors of the IK.
#[derive(Debug, thiserror::Error)]
pub enum IkError {
    /// A frame the IK needs is missing from the model.
    #[error("{model}: IK needs the frame \"{frame}\"")]
    MissingFrame {
        /// The model's source.
        model: String,
        /// The frame.
        frame: String,
    },
    /// A target is not finite.
    #[error("IK target {what} is not finite")]
    NonFiniteTarget {
        /// Which target.
        what: &'static str,
    },
    /// The QP failed.
    #[error("IK QP: {0}")]
    Qp(#[from] QpError),
    /// The posture has the wrong length.
    #[error("posture has {got} joints, the model {expected}")]
    Posture {
        /// Given.
        got: usize,
        /// Expected.
        expected: usize,
    },
}

/// Task weights (dimensionless; position rows in m, rotation rows in rad).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IkWeights {
    /// Hand position.
    pub hand_position: f64,
    /// Hand orientation.
    pub hand_orientation: f64,
    /// Stance sole pose (stiff).
    pub stance: f64,
    /// Swing sole pose (tracking a swing trajectory).
    pub swing: f64,
    /// Pelvis orientation.
    pub pelvis_orientation: f64,
    /// Pelvis height.
    pub pelvis_height: f64,
    /// Centre of mass, horizontal.
    pub com: f64,
    /// Posture regularization (per joint).
    pub posture: f64,
    /// Damping on every component of `dq`.
    pub damping: f64,
    /// Smoothness: pulls each frame's joint step towards the previous frame's (a penalty on
    /// joint acceleration); 0 disables it.
    pub smoothness: f64,
}

impl Default for IkWeights {
    fn default() -> Self {
        Self {
            hand_position: 1.0,
            hand_orientation: 1.0,
            stance: 1e4,
            swing: 100.0,
            pelvis_orientation: 0.1,
            pelvis_height: 0.1,
            com: 10.0,
            posture: 1e-5,
            damping: 1e-3,
            smoothness: 0.0,
        }
    }
}

/// A posture scale ([`IkSolver::posture_scale`]) under which the legs (hip, knee and ankle
/// joints, factor 1) serve the tasks while every other joint keeps to the posture (factor
/// `upper_body`): how the balancing tracker and a replay's start hold the upper body on the
/// reference.
pub fn legs_serve_tasks(model: &RobotModel, upper_body: f64) -> Vec<f64> {
    model
        .dof_joints
        .iter()
        .map(|&j| {
            let n = &model.joints[j].name;
            if n.contains("hip") || n.contains("knee") || n.contains("ankle") {
                1.0
            } else {
                upper_body
            }
        })
        .collect()
}

/// The planar part (x, y translation, yaw) of a pose: where a sole stands flat on the
/// ground.
pub fn planar(p: &Isometry3<f64>) -> Isometry3<f64> {
    let t = p.translation.vector;
    Isometry3::from_parts(
        nalgebra::Translation3::new(t.x, t.y, 0.0),
        nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, p.rotation.euler_angles().2),
    )
}

/// What a sole does this frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SoleTarget {
    /// Planted: held at this pose (stiff).
    Stance(Isometry3<f64>),
    /// Swinging: following this pose.
    Swing(Isometry3<f64>),
    /// Free (no task).
    Free,
}

/// The goals of one IK frame. `None` leaves a task out.
#[derive(Debug, Clone, PartialEq)]
pub struct IkTargets {
    /// Left and right hand EE frame poses.
    pub hands: [Option<Isometry3<f64>>; 2],
    /// Left and right sole frames.
    pub soles: [SoleTarget; 2],
    /// Pelvis orientation.
    pub pelvis_rotation: Option<nalgebra::UnitQuaternion<f64>>,
    /// Pelvis height (m).
    pub pelvis_height: Option<f64>,
    /// Lowest pelvis height (m): a one-sided task, active only below it (how deep a reach
    /// may squat).
    pub pelvis_min_height: Option<f64>,
    /// Horizontal CoM target (m); by default the IK puts it at the stance soles' centre.
    pub com_xy: Option<Vector2<f64>>,
    /// Posture to regularize towards (defaults to the solver's).
    pub posture: Option<Vec<f64>>,
}

/// Figures of one IK iteration.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct IkIterationInfo {
    /// Active-set iterations of the QP.
    pub qp_iterations: usize,
    /// Joints at a bound.
    pub active_bounds: usize,
}

/// The IK solver with its workspace (reused between calls: no allocation in steady state
/// apart from the QP's free-block factorization).
pub struct IkSolver {
    model: RobotModel,
    /// Weights in use.
    pub weights: IkWeights,
    hands: [usize; 2],
    soles: [usize; 2],
    pelvis: usize,
    posture: Vec<f64>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    vmax: Vec<f64>,
    /// Safety margin kept inside the position limits (rad).
    pub limit_margin: f64,
    /// Further per-joint margin inside the position limits (rad), e.g. to keep the ankles
    /// away from their stops in motion meant for physics.
    pub extra_margin: Vec<f64>,
    /// Largest position error a frame task pulls with per iteration (m).
    pub max_position_step: f64,
    /// Largest rotation error a frame task pulls with per iteration (rad).
    pub max_rotation_step: f64,
    /// Largest base translation (m) and rotation (rad) per iteration.
    pub max_base_step: (f64, f64),
    /// Per-joint factor on the posture weight (default 1): a tracker raises it for joints
    /// that should follow the posture (the reference) rather than serve other tasks.
    pub posture_scale: Vec<f64>,
    /// Stance sole error (m) above which [`Self::solve_frame`] adds feet-only iterations.
    pub stance_tolerance: f64,
    /// Largest joint step per iteration (rad): keeps the second-order error of a step (which
    /// the stance soles see as drift) below a millimetre.
    pub max_joint_step: f64,
    /// Per-joint factor on `max_joint_step` (default 1): a tracker lowers it for the legs.
    pub joint_step_scale: Vec<f64>,
    h: DMatrix<f64>,
    g: DVector<f64>,
    jac: DMatrix<f64>,
    warm: Option<Vec<Bound>>,
    /// Joint step of the last solved frame (for the smoothness task).
    last_frame_step: Option<Vec<f64>>,
}

/// The frame and its position and orientation errors (world), `target − current`.
fn pose_error(current: &Isometry3<f64>, target: &Isometry3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let ep = target.translation.vector - current.translation.vector;
    let er = (target.rotation * current.rotation.inverse()).scaled_axis();
    (ep, er)
}

impl IkSolver {
    /// A solver for `model` (which must have wbumi's G1 hand and sole frames), regularizing
    /// towards `posture`.
    pub fn new(model: &RobotModel, posture: Vec<f64>, weights: IkWeights) -> Result<Self, IkError> {
        let find = |f: &str| {
            model.link_index(f).ok_or_else(|| IkError::MissingFrame {
                model: model.source.display().to_string(),
                frame: f.to_string(),
            })
        };
        if posture.len() != model.ndof() {
            return Err(IkError::Posture {
                got: posture.len(),
                expected: model.ndof(),
            });
        }
        let nv = model.nv();
        let lim = |f: fn(&crate::robot::JointLimits) -> f64| -> Vec<f64> {
            model
                .dof_joints
                .iter()
                .map(|&j| f(&model.joints[j].limits))
                .collect()
        };
        Ok(Self {
            hands: [find(g1_frames::LEFT_HAND)?, find(g1_frames::RIGHT_HAND)?],
            soles: [find(g1_frames::LEFT_SOLE)?, find(g1_frames::RIGHT_SOLE)?],
            pelvis: find(g1_frames::PELVIS)?,
            lower: lim(|l| l.lower),
            upper: lim(|l| l.upper),
            vmax: lim(|l| l.velocity),
            limit_margin: 1e-3,
            extra_margin: vec![0.0; model.ndof()],
            max_position_step: 0.05,
            max_rotation_step: 0.3,
            max_base_step: (0.1, 0.2),
            max_joint_step: 0.3,
            joint_step_scale: vec![1.0; model.ndof()],
            stance_tolerance: 5e-4,
            posture_scale: vec![1.0; model.ndof()],
            posture,
            weights,
            h: DMatrix::zeros(nv, nv),
            g: DVector::zeros(nv),
            jac: DMatrix::zeros(6, nv),
            warm: None,
            last_frame_step: None,
            model: model.clone(),
        })
    }

    /// The model.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// Forgets the warm-start active set and the last frame's step.
    pub fn reset_warm_start(&mut self) {
        self.warm = None;
        self.last_frame_step = None;
    }

    fn add_rows(&mut self, rows: std::ops::Range<usize>, e: &[f64], w: f64) {
        // H += w J_r^T J_r, g -= w J_r^T e over the selected rows of self.jac
        let nv = self.h.nrows();
        for (k, r) in rows.enumerate() {
            for a in 0..nv {
                let ja = self.jac[(r, a)];
                if ja == 0.0 {
                    continue;
                }
                self.g[a] -= w * ja * e[k];
                for b in a..nv {
                    self.h[(a, b)] += w * ja * self.jac[(r, b)];
                }
            }
        }
    }

    fn add_frame_task(
        &mut self,
        fk: &LinkPoses,
        link: usize,
        target: &Isometry3<f64>,
        wp: f64,
        wr: f64,
        clamp: bool,
    ) {
        let (mut ep, mut er) = pose_error(&fk.poses[link], target);
        // trust region: a far hand target pulls by at most this much per iteration, so that
        // the linearization stays valid (Gauss-Newton on a 3 m error would throw the body
        // around and drag the stance feet through second-order error)
        let (np, nr) = (ep.norm(), er.norm());
        if clamp && np > self.max_position_step {
            ep *= self.max_position_step / np;
        }
        if clamp && nr > self.max_rotation_step {
            er *= self.max_rotation_step / nr;
        }
        self.model
            .point_jacobian_into(fk, link, &Vector3::zeros(), &mut self.jac);
        self.add_rows(0..3, ep.as_slice(), wp);
        self.add_rows(3..6, er.as_slice(), wr);
    }

    /// The pelvis tasks of `targets` (orientation, height, minimum height), if any.
    fn add_pelvis_tasks(
        &mut self,
        fk: &LinkPoses,
        targets: &IkTargets,
        w: &IkWeights,
    ) -> Result<(), IkError> {
        if targets.pelvis_rotation.is_some()
            || targets.pelvis_height.is_some()
            || targets.pelvis_min_height.is_some()
        {
            self.model
                .point_jacobian_into(fk, self.pelvis, &Vector3::zeros(), &mut self.jac);
            let pose = fk.poses[self.pelvis];
            if let Some(r) = targets.pelvis_rotation {
                if r.coords.iter().any(|v| !v.is_finite()) {
                    return Err(IkError::NonFiniteTarget {
                        what: "pelvis rotation",
                    });
                }
                let er = (r * pose.rotation.inverse()).scaled_axis();
                self.add_rows(3..6, er.as_slice(), w.pelvis_orientation);
            }
            if let Some(z) = targets.pelvis_height {
                if !z.is_finite() {
                    return Err(IkError::NonFiniteTarget {
                        what: "pelvis height",
                    });
                }
                self.add_rows(2..3, &[z - pose.translation.vector.z], w.pelvis_height);
            }
            if let Some(z) = targets.pelvis_min_height {
                if !z.is_finite() {
                    return Err(IkError::NonFiniteTarget {
                        what: "pelvis min height",
                    });
                }
                let below = z - pose.translation.vector.z;
                if below > 0.0 {
                    self.add_rows(2..3, &[below], w.com);
                }
            }
        }
        Ok(())
    }

    /// The QP's box: the base step limits, and per joint its position limits (less the
    /// margin), its velocity limit over `dt` from `frame_start`, and the step limit.
    fn step_bounds(
        &self,
        cfg: &Configuration,
        frame_start: &Configuration,
        dt: f64,
    ) -> (DVector<f64>, DVector<f64>) {
        let (nv, nd) = (self.model.nv(), self.model.ndof());
        let mut lo = DVector::zeros(nv);
        let mut hi = DVector::zeros(nv);
        for i in 0..6 {
            let b = if i < 3 {
                self.max_base_step.0
            } else {
                self.max_base_step.1
            };
            lo[i] = -b;
            hi[i] = b;
        }
        for d in 0..nd {
            let m = (self.limit_margin + self.extra_margin[d])
                .min(0.5 * (self.upper[d] - self.lower[d]));
            let pos_lo = (self.lower[d] + m) - cfg.q[d];
            let pos_hi = (self.upper[d] - m) - cfg.q[d];
            let vel_lo = frame_start.q[d] - self.vmax[d] * dt - cfg.q[d];
            let vel_hi = frame_start.q[d] + self.vmax[d] * dt - cfg.q[d];
            let step = self.max_joint_step * self.joint_step_scale[d];
            let (mut l, mut u) = (pos_lo.max(vel_lo).max(-step), pos_hi.min(vel_hi).min(step));
            if l > u {
                // outside the limits already: move towards the range as fast as allowed
                let mid = 0.5 * (pos_lo + pos_hi);
                l = mid.clamp(vel_lo.max(-step), vel_hi.min(step));
                u = l;
            }
            lo[6 + d] = l;
            hi[6 + d] = u;
        }
        (lo, hi)
    }

    /// One IK iteration from `cfg`: builds and solves the QP, returns the stepped
    /// configuration. `frame_start` is the configuration at the start of the 30 Hz frame,
    /// from which the velocity limits over `dt` are measured (pass `cfg` and the frame period
    /// for a single iteration).
    pub fn iterate(
        &mut self,
        cfg: &Configuration,
        frame_start: &Configuration,
        dt: f64,
        targets: &IkTargets,
    ) -> Result<(Configuration, IkIterationInfo), IkError> {
        let nv = self.model.nv();
        let nd = self.model.ndof();
        let fk = self.model.forward_kinematics(cfg);
        self.h.fill(0.0);
        self.g.fill(0.0);
        let w = self.weights.clone();
        for side in 0..2 {
            if let Some(t) = &targets.hands[side] {
                check_pose("hand", t)?;
                self.add_frame_task(
                    &fk,
                    self.hands[side],
                    t,
                    w.hand_position,
                    w.hand_orientation,
                    true,
                );
            }
            match targets.soles[side] {
                SoleTarget::Stance(t) => {
                    check_pose("stance sole", &t)?;
                    self.add_frame_task(&fk, self.soles[side], &t, w.stance, w.stance, false);
                }
                SoleTarget::Swing(t) => {
                    check_pose("swing sole", &t)?;
                    self.add_frame_task(&fk, self.soles[side], &t, w.swing, w.swing, true);
                }
                SoleTarget::Free => {}
            }
        }
        self.add_pelvis_tasks(&fk, targets, &w)?;
        // centre of mass over the stance soles (or the given point)
        let stance: Vec<Vector3<f64>> = (0..2)
            .filter_map(|s| match targets.soles[s] {
                SoleTarget::Stance(t) => Some(t.translation.vector),
                _ => None,
            })
            .collect();
        let com_target = targets.com_xy.or_else(|| {
            (!stance.is_empty()).then(|| {
                let c = stance.iter().sum::<Vector3<f64>>() / stance.len() as f64;
                Vector2::new(c.x, c.y)
            })
        });
        if let Some(c) = com_target {
            if !(c.x.is_finite() && c.y.is_finite()) {
                return Err(IkError::NonFiniteTarget { what: "com" });
            }
            let jc: Matrix3xX<f64> = self.model.com_jacobian(&fk);
            let com = self.model.center_of_mass(&fk);
            self.jac.fill(0.0);
            self.jac.rows_mut(0, 2).copy_from(&jc.rows(0, 2));
            self.add_rows(0..2, &[c.x - com.x, c.y - com.y], w.com);
        }
        // posture and damping
        let posture = targets.posture.as_ref().unwrap_or(&self.posture);
        if posture.len() != nd {
            return Err(IkError::Posture {
                got: posture.len(),
                expected: nd,
            });
        }
        for d in 0..nd {
            let wp = w.posture * self.posture_scale[d];
            self.h[(6 + d, 6 + d)] += wp;
            self.g[6 + d] -= wp * (posture[d] - cfg.q[d]);
        }
        if w.smoothness > 0.0 {
            if let Some(step) = &self.last_frame_step {
                for d in 0..nd {
                    let want = frame_start.q[d] + step[d] - cfg.q[d];
                    self.h[(6 + d, 6 + d)] += w.smoothness;
                    self.g[6 + d] -= w.smoothness * want;
                }
            }
        }
        for a in 0..nv {
            self.h[(a, a)] += w.damping;
            for b in 0..a {
                self.h[(a, b)] = self.h[(b, a)];
            }
        }
        let (lo, hi) = self.step_bounds(cfg, frame_start, dt);
        let sol = solve_box_qp(&self.h, &self.g, &lo, &hi, self.warm.as_deref())?;
        let info = IkIterationInfo {
            qp_iterations: sol.iterations,
            active_bounds: sol.active.iter().filter(|&&b| b != Bound::Free).count(),
        };
        self.warm = Some(sol.active);
        Ok((cfg.integrate(sol.x.as_slice(), 1.0), info))
    }

    /// Runs `iterations` IK iterations for one frame of duration `dt`, from `cfg`. If a
    /// stance sole is then off its target by more than [`Self::stance_tolerance`] (a far,
    /// unreachable hand target can drag it through second-order error), up to two extra
    /// iterations with the hands held where they are put it back.
    pub fn solve_frame(
        &mut self,
        cfg: &Configuration,
        dt: f64,
        targets: &IkTargets,
        iterations: usize,
    ) -> Result<Configuration, IkError> {
        let mut c = cfg.clone();
        for _ in 0..iterations.max(1) {
            c = self.iterate(&c, cfg, dt, targets)?.0;
        }
        for _ in 0..2 {
            if self.stance_error(&c, targets) <= self.stance_tolerance {
                break;
            }
            // hold the hands where they are (rather than dropping their tasks, which would
            // let them swing freely) while the feet are put back
            let fk = self.model.forward_kinematics(&c);
            let hold = IkTargets {
                hands: [
                    targets.hands[0].map(|_| fk.poses[self.hands[0]]),
                    targets.hands[1].map(|_| fk.poses[self.hands[1]]),
                ],
                ..targets.clone()
            };
            c = self.iterate(&c, cfg, dt, &hold)?.0;
        }
        self.last_frame_step = Some(c.q.iter().zip(&cfg.q).map(|(a, b)| a - b).collect());
        Ok(c)
    }

    /// The largest position error of the stance soles of `targets` at `cfg` (m).
    pub fn stance_error(&self, cfg: &Configuration, targets: &IkTargets) -> f64 {
        let fk = self.model.forward_kinematics(cfg);
        (0..2)
            .filter_map(|s| match targets.soles[s] {
                SoleTarget::Stance(t) => {
                    Some((fk.poses[self.soles[s]].translation.vector - t.translation.vector).norm())
                }
                _ => None,
            })
            .fold(0.0, f64::max)
    }

    /// Position (m) and orientation (rad) error of a frame against a target.
    pub fn frame_error(
        &self,
        cfg: &Configuration,
        link: usize,
        target: &Isometry3<f64>,
    ) -> (f64, f64) {
        let fk = self.model.forward_kinematics(cfg);
        let (ep, er) = pose_error(&fk.poses[link], target);
        (ep.norm(), er.norm())
    }

    /// Link indices of the hand EE frames (left, right).
    pub fn hand_links(&self) -> [usize; 2] {
        self.hands
    }

    /// Link indices of the sole frames (left, right).
    pub fn sole_links(&self) -> [usize; 2] {
        self.soles
    }

    /// Whether `q` is within the joint limits (with `tol`).
    pub fn within_limits(&self, q: &[f64], tol: f64) -> bool {
        q.iter()
            .enumerate()
            .all(|(d, v)| *v >= self.lower[d] - tol && *v <= self.upper[d] + tol)
    }
}

fn check_pose(what: &'static str, p: &Isometry3<f64>) -> Result<(), IkError> {
    if p.translation
        .vector
        .iter()
        .chain(p.rotation.coords.iter())
        .all(|v| v.is_finite())
    {
        Ok(())
    } else {
        Err(IkError::NonFiniteTarget { what })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::load_g1;
    use crate::robot::standing::standing_configuration;
    use nalgebra::{Translation3, UnitQuaternion};

    fn setup() -> (IkSolver, Configuration) {
        let (model, table) = load_g1().unwrap();
        let stand = standing_configuration(&model, &table);
        let ik = IkSolver::new(&model, stand.q.clone(), IkWeights::default()).unwrap();
        (ik, stand)
    }

    #[test]
    fn reaches_a_reachable_hand_target_with_planted_feet() {
        let (mut ik, stand) = setup();
        let model = ik.model().clone();
        let fk = model.forward_kinematics(&stand);
        let [lh, rh] = ik.hand_links();
        let [ls, rs] = ik.sole_links();
        // a target reached by a known configuration: reachable by construction
        let mut goal = stand.clone();
        goal.q[model.dof_index("left_shoulder_pitch_joint").unwrap()] = -0.6;
        goal.q[model.dof_index("left_elbow_joint").unwrap()] = 0.4;
        goal.q[model.dof_index("waist_yaw_joint").unwrap()] = 0.2;
        let gfk = model.forward_kinematics(&goal);
        let targets = IkTargets {
            hands: [Some(gfk.poses[lh]), Some(gfk.poses[rh])],
            soles: [
                SoleTarget::Stance(fk.poses[ls]),
                SoleTarget::Stance(fk.poses[rs]),
            ],
            pelvis_rotation: Some(stand.base.rotation),
            pelvis_height: None,
            pelvis_min_height: None,
            com_xy: None,
            posture: None,
        };
        let mut c = stand.clone();
        for _ in 0..40 {
            c = ik.solve_frame(&c, 1.0 / 30.0, &targets, 2).unwrap();
        }
        for (link, t) in [(lh, gfk.poses[lh]), (rh, gfk.poses[rh])] {
            let (dp, dr) = ik.frame_error(&c, link, &t);
            assert!(
                dp < 0.005 && dr < 1f64.to_radians(),
                "hand off by {dp} m, {dr} rad"
            );
        }
        for (link, t) in [(ls, fk.poses[ls]), (rs, fk.poses[rs])] {
            let (dp, _) = ik.frame_error(&c, link, &t);
            assert!(dp < 0.002, "stance sole drifted {dp} m");
        }
        assert!(ik.within_limits(&c.q, 1e-9));
    }

    #[test]
    fn unreachable_targets_stay_within_limits() {
        let (mut ik, stand) = setup();
        let model = ik.model().clone();
        let fk = model.forward_kinematics(&stand);
        let [ls, rs] = ik.sole_links();
        let far =
            Isometry3::from_parts(Translation3::new(2.0, 1.5, 2.5), UnitQuaternion::identity());
        let targets = IkTargets {
            hands: [Some(far), None],
            soles: [
                SoleTarget::Stance(fk.poses[ls]),
                SoleTarget::Stance(fk.poses[rs]),
            ],
            pelvis_rotation: None,
            pelvis_height: None,
            pelvis_min_height: None,
            com_xy: None,
            posture: None,
        };
        let mut c = stand.clone();
        for _ in 0..60 {
            let next = ik.solve_frame(&c, 1.0 / 30.0, &targets, 2).unwrap();
            for d in 0..model.ndof() {
                let v = (next.q[d] - c.q[d]).abs() * 30.0;
                let vmax = model.joints[model.dof_joints[d]].limits.velocity;
                assert!(v <= vmax * (1.0 + 1e-9), "joint {d} at {v} rad/s");
            }
            c = next;
            let (dp, _) = ik.frame_error(&c, ls, &fk.poses[ls]);
            assert!(
                dp < 0.002,
                "stance sole drifted {dp} m under an unreachable pull"
            );
        }
        assert!(ik.within_limits(&c.q, 1e-9));
        let (dp, _) = ik.frame_error(&c, ls, &fk.poses[ls]);
        assert!(
            dp < 0.002,
            "stance sole drifted {dp} m under an unreachable pull"
        );
    }

    #[test]
    fn nan_targets_are_errors() {
        let (mut ik, stand) = setup();
        let mut bad = Isometry3::identity();
        bad.translation.vector.x = f64::NAN;
        let targets = IkTargets {
            hands: [Some(bad), None],
            soles: [SoleTarget::Free, SoleTarget::Free],
            pelvis_rotation: None,
            pelvis_height: None,
            pelvis_min_height: None,
            com_xy: None,
            posture: None,
        };
        assert!(matches!(
            ik.solve_frame(&stand, 1.0 / 30.0, &targets, 1),
            Err(IkError::NonFiniteTarget { what: "hand" })
        ));
    }
}
