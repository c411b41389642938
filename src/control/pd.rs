//! The plain joint-PD tracker: per-joint gains from the actuator table, effort limits from
//! the URDF, optional gravity-compensation feed-forward for the joints it is valid for.

use super::{JointCommand, MeasuredState, Reference, Tracker};
use crate::interface::pd_law_torque;
use crate::robot::{ActuatorTable, RobotModel};

/// Which joints receive a gravity-compensation feed-forward torque.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum GravityFeedForward {
    /// None.
    Off,
    /// Joints whose subtree hangs from them (waist, arms): the torque that holds that subtree
    /// against gravity with the pelvis supported. Leg joints, which carry the body from below
    /// through the ground, get none.
    UpperBody,
    /// Quasi-static inverse dynamics in double support: the joint torques that hold the
    /// measured configuration still with both soles carrying the weight (minimum-norm sole
    /// wrenches that balance the floating base), for every joint.
    Stance,
}

/// Joint PD with optional gravity feed-forward.
#[derive(Debug, Clone)]
pub struct PdTracker {
    model: RobotModel,
    kp: Vec<f64>,
    kd: Vec<f64>,
    effort: Vec<f64>,
    gravity_ff: GravityFeedForward,
    ff_mask: Vec<bool>,
    sole_links: Vec<usize>,
    gravity: f64,
}

impl PdTracker {
    /// A PD tracker with the actuator table's gains.
    pub fn new(model: &RobotModel, table: &ActuatorTable, gravity_ff: GravityFeedForward) -> Self {
        let ff_mask = model
            .dof_joints
            .iter()
            .map(|&j| {
                let n = &model.joints[j].name;
                !(n.contains("hip") || n.contains("knee") || n.contains("ankle"))
            })
            .collect();
        Self {
            model: model.clone(),
            kp: table.joints.iter().map(|j| j.kp).collect(),
            kd: table.joints.iter().map(|j| j.kd).collect(),
            effort: model
                .dof_joints
                .iter()
                .map(|&j| model.joints[j].limits.effort)
                .collect(),
            gravity_ff,
            ff_mask,
            sole_links: [
                crate::robot::g1_frames::LEFT_SOLE,
                crate::robot::g1_frames::RIGHT_SOLE,
            ]
            .iter()
            .filter_map(|n| model.link_index(n))
            .collect(),
            gravity: 9.81,
        }
    }

    /// The gains in use (kp, kd).
    pub fn gains(&self) -> (&[f64], &[f64]) {
        (&self.kp, &self.kd)
    }

    /// Feed-forward torques for the measured configuration.
    pub fn feed_forward(&self, measured: &MeasuredState) -> Vec<f64> {
        let n = self.model.ndof();
        match self.gravity_ff {
            GravityFeedForward::Off => vec![0.0; n],
            GravityFeedForward::Stance => self
                .stance_torques(measured)
                .unwrap_or_else(|| vec![0.0; n]),
            GravityFeedForward::UpperBody => {
                let fk = self.model.forward_kinematics(&measured.config);
                let jc = self.model.com_jacobian(&fk);
                let m = self.model.total_mass();
                // generalized gravity force g(q) = -sum m_i J_i^T g_vec = M g J_com[z]^T
                (0..n)
                    .map(|d| {
                        if self.ff_mask[d] {
                            m * self.gravity * jc[(2, 6 + d)]
                        } else {
                            0.0
                        }
                    })
                    .collect()
            }
        }
    }

    fn stance_torques(&self, measured: &MeasuredState) -> Option<Vec<f64>> {
        quasi_static_torques(
            &self.model,
            &measured.config,
            &self.sole_links,
            self.gravity,
        )
    }

    /// The torque the inner PD law applies at the measured state (see [`pd_law_torque`]).
    pub fn pd_torque(&self, cmd: &JointCommand, measured: &MeasuredState) -> Vec<f64> {
        pd_law_torque(cmd, measured, &self.effort)
    }

    /// Effort limits per dof (N·m).
    pub fn effort(&self) -> &[f64] {
        &self.effort
    }
}

impl Tracker for PdTracker {
    fn name(&self) -> &str {
        "pd"
    }

    fn effort(&self) -> &[f64] {
        &self.effort
    }

    fn command(&mut self, reference: &Reference, measured: &MeasuredState) -> JointCommand {
        JointCommand {
            q: reference.config.q.clone(),
            qd: reference.qd.clone(),
            kp: self.kp.clone(),
            kd: self.kd.clone(),
            tau_ff: self.feed_forward(measured),
        }
    }
}

/// Quasi-static inverse dynamics with the given contact frames carrying the weight:
/// `tau = g_j - J_cj^T f`, `f` the minimum-norm contact wrenches solving the floating-base
/// rows `J_cb^T f = g_b` of `g(q) = S^T tau + J_c^T f` (`g(q)` the generalized gravity force,
/// `M g J_com,z^T`). `None` without contacts or when the base rows cannot be solved.
pub fn quasi_static_torques(
    model: &RobotModel,
    config: &crate::robot::Configuration,
    contacts: &[usize],
    gravity: f64,
) -> Option<Vec<f64>> {
    if contacts.is_empty() {
        return None;
    }
    let fk = model.forward_kinematics(config);
    let jc = model.com_jacobian(&fk);
    let m = model.total_mass();
    let nv = model.nv();
    let g = nalgebra::DVector::from_fn(nv, |i, _| m * gravity * jc[(2, i)]);
    let mut jt = nalgebra::DMatrix::zeros(nv, 6 * contacts.len());
    for (k, &s) in contacts.iter().enumerate() {
        let j = model.frame_jacobian(&fk, s);
        jt.view_mut((0, 6 * k), (nv, 6)).copy_from(&j.transpose());
    }
    let jb = jt.rows(0, 6).into_owned();
    let f = jb
        .svd(true, true)
        .solve(&g.rows(0, 6).into_owned(), 1e-9)
        .ok()?;
    let tau = g.rows(6, nv - 6) - jt.rows(6, nv - 6) * f;
    Some(tau.iter().copied().collect())
}

/// One stance sole's part of the body weight, for [`loaded_stance_torques`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoleLoad {
    /// The sole frame (link index).
    pub link: usize,
    /// Fraction of the body weight this sole carries (0..=1).
    pub share: f64,
    /// Where its centre of pressure is, world x/y (m).
    pub cop: nalgebra::Vector2<f64>,
}

/// Quasi-static inverse dynamics with *prescribed* sole loads: each stance sole pushes up
/// with `share · m g` at its centre of pressure (no horizontal force, no yaw moment), and
/// the joint torques are `tau = g_j - J_cj^T f`. Unlike [`quasi_static_torques`], whose
/// minimum-norm wrenches split the weight evenly whatever the CoM does, this puts the weight
/// where the balance controller wants the ZMP: a leg about to lift carries nothing, and the
/// ankle torques place each sole's centre of pressure.
///
/// `fk` and `com_jacobian` are the configuration's link poses and CoM Jacobian
/// ([`RobotModel::com_jacobian`]), which the caller has already computed.
pub fn loaded_stance_torques(
    model: &RobotModel,
    fk: &crate::robot::LinkPoses,
    com_jacobian: &nalgebra::Matrix3xX<f64>,
    loads: &[SoleLoad],
    gravity: f64,
) -> Vec<f64> {
    let jc = com_jacobian;
    let m = model.total_mass();
    let nv = model.nv();
    let mut tau: Vec<f64> = (6..nv).map(|i| m * gravity * jc[(2, i)]).collect();
    for load in loads {
        let j = model.frame_jacobian(fk, load.link);
        let p = fk.poses[load.link].translation.vector;
        let force = nalgebra::Vector3::new(0.0, 0.0, load.share * m * gravity);
        let arm = nalgebra::Vector3::new(load.cop.x - p.x, load.cop.y - p.y, 0.0);
        let moment = arm.cross(&force);
        for (k, t) in tau.iter_mut().enumerate() {
            let col = 6 + k;
            let mut gen = 0.0;
            for r in 0..3 {
                gen += j[(r, col)] * force[r] + j[(3 + r, col)] * moment[r];
            }
            *t -= gen;
        }
    }
    tau
}
