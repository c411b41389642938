//! The balancing tracker: joint PD whose targets come from a whole-body IK stabilizer at the
//! control rate, plus quasi-static inverse-dynamics feed-forward for the stance contacts.
//!
//! Each tick:
//! 1. **Contacts** from the reference: a sole is in stance when its reference height is below
//!    [`BalanceGains::contact_height_m`].
//! 2. **Anchoring**: the reference is moved horizontally so that its stance soles sit on the
//!    measured ones (the robot never stands exactly where the clip's robot stood).
//! 3. **DCM feedback** (capture point): with `ξ = c + ċ/ω`, `ω = √(g / c_z)`, the commanded
//!    CoM is `c_ref − k_dcm (ξ − ξ_ref)` (horizontal, clamped): when the robot diverges
//!    forward the command pulls the CoM back, so the ankles and hips push the ZMP forward.
//! 4. **Attitude feedback**: the commanded pelvis orientation over-rotates the reference by
//!    `k_tilt` times the measured roll/pitch error.
//! 5. **IK**: joint targets that realize (3) and (4) with the stance soles where they are
//!    measured, swing soles where the reference puts them relative to the pelvis, and the
//!    upper body on the reference (a stiff posture task).
//! 6. **Feed-forward**: the quasi-static joint torques with the stance soles carrying the
//!    weight ([`quasi_static_torques`]) at the commanded configuration.
//!
//! What it reads: measured joint positions and velocities, measured base pose and velocity —
//! what a real G1 provides (joint encoders, IMU and a state estimator). Nothing else.

use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

use super::pd::quasi_static_torques;
use super::{JointCommand, MeasuredState, Reference, Tracker};
use crate::generator::ik::{IkSolver, IkTargets, IkWeights, SoleTarget};
use crate::robot::{g1_frames, ActuatorTable, Configuration, RobotModel};

/// Gains and thresholds of the balancing tracker.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BalanceGains {
    /// DCM feedback gain (dimensionless).
    pub k_dcm: f64,
    /// Largest CoM correction (m).
    pub max_com_shift_m: f64,
    /// Pelvis attitude feedback gain (dimensionless).
    pub k_tilt: f64,
    /// Largest attitude correction (rad).
    pub max_tilt_rad: f64,
    /// A reference sole below this height (m) is in stance.
    pub contact_height_m: f64,
    /// IK iterations per control tick.
    pub ik_iterations: usize,
}

impl Default for BalanceGains {
    fn default() -> Self {
        Self {
            k_dcm: 2.0,
            max_com_shift_m: 0.05,
            k_tilt: 0.5,
            max_tilt_rad: 0.2,
            contact_height_m: 0.03,
            ik_iterations: 2,
        }
    }
}

/// The balancing tracker.
pub struct BalanceTracker {
    model: RobotModel,
    ik: IkSolver,
    kp: Vec<f64>,
    kd: Vec<f64>,
    effort: Vec<f64>,
    soles: [usize; 2],
    pelvis: usize,
    /// Gains in use.
    pub gains: BalanceGains,
    control_dt: f64,
    gravity: f64,
    prev_ref_com: Option<Vector3<f64>>,
    prev_cmd: Option<Vec<f64>>,
    /// Where each stance sole was planted (flat, on the ground) when its contact began.
    planted: [Option<Isometry3<f64>>; 2],
}

impl BalanceTracker {
    /// A balancing tracker with the actuator table's PD gains, for a control period `control_dt`.
    pub fn new(
        model: &RobotModel,
        table: &ActuatorTable,
        control_dt: f64,
    ) -> Result<Self, crate::generator::ik::IkError> {
        let posture = table.stand_pose();
        let mut ik = IkSolver::new(
            model,
            posture,
            IkWeights {
                com: 10.0,
                ..IkWeights::default()
            },
        )?;
        // the upper body follows the reference (posture weight 1.0); the legs serve the tasks
        ik.posture_scale = model
            .dof_joints
            .iter()
            .map(|&j| {
                let n = &model.joints[j].name;
                if n.contains("hip") || n.contains("knee") || n.contains("ankle") {
                    1.0
                } else {
                    1e8
                }
            })
            .collect();
        let find = |f: &str| {
            model
                .link_index(f)
                .expect("G1 frames checked by IkSolver::new")
        };
        Ok(Self {
            ik,
            kp: table.joints.iter().map(|j| j.kp).collect(),
            kd: table.joints.iter().map(|j| j.kd).collect(),
            effort: model
                .dof_joints
                .iter()
                .map(|&j| model.joints[j].limits.effort)
                .collect(),
            soles: [find(g1_frames::LEFT_SOLE), find(g1_frames::RIGHT_SOLE)],
            pelvis: find(g1_frames::PELVIS),
            gains: BalanceGains::default(),
            control_dt,
            gravity: 9.81,
            prev_ref_com: None,
            prev_cmd: None,
            planted: [None, None],
            model: model.clone(),
        })
    }

    /// Plain PD on the reference (no stance, or the IK failed).
    fn fallback(&self, reference: &Reference) -> JointCommand {
        JointCommand {
            q: reference.config.q.clone(),
            qd: reference.qd.clone(),
            kp: self.kp.clone(),
            kd: self.kd.clone(),
            tau_ff: vec![0.0; self.kp.len()],
        }
    }
}

fn rollpitch(v: Vector3<f64>, yaw_axis: &Vector3<f64>) -> Vector3<f64> {
    v - yaw_axis * v.dot(yaw_axis)
}

impl Tracker for BalanceTracker {
    fn name(&self) -> &str {
        "balance"
    }

    fn effort(&self) -> &[f64] {
        &self.effort
    }

    fn command(&mut self, reference: &Reference, measured: &MeasuredState) -> JointCommand {
        let model = &self.model;
        let g = self.gains.clone();
        let fk_ref = model.forward_kinematics(&reference.config);
        let fk_meas = model.forward_kinematics(&measured.config);
        let stance: Vec<usize> = (0..2)
            .filter(|&s| fk_ref.poses[self.soles[s]].translation.vector.z < g.contact_height_m)
            .collect();
        let com_ref_raw = model.center_of_mass(&fk_ref);
        let com_ref_vel = self
            .prev_ref_com
            .map_or(Vector3::zeros(), |p| (com_ref_raw - p) / self.control_dt);
        self.prev_ref_com = Some(com_ref_raw);
        if stance.is_empty() {
            return self.fallback(reference);
        }
        // anchor the reference on the measured stance soles (horizontal offset)
        let mut offset = Vector2::zeros();
        for &s in &stance {
            offset += (fk_meas.poses[self.soles[s]].translation.vector
                - fk_ref.poses[self.soles[s]].translation.vector)
                .xy();
        }
        offset /= stance.len() as f64;
        // DCM feedback
        let jc = model.com_jacobian(&fk_meas);
        let mut v = Vec::with_capacity(model.nv());
        v.extend_from_slice(measured.base_lin_vel.as_slice());
        v.extend_from_slice(measured.base_ang_vel.as_slice());
        v.extend_from_slice(&measured.qd);
        let com = model.center_of_mass(&fk_meas);
        let com_vel = &jc * nalgebra::DVector::from_vec(v);
        let omega = (self.gravity / com.z.max(0.3)).sqrt();
        let xi = com.xy() + com_vel.fixed_rows::<2>(0) / omega;
        let com_ref = com_ref_raw.xy() + offset;
        let xi_ref = com_ref + com_ref_vel.xy() / omega;
        let mut shift = -(xi - xi_ref) * g.k_dcm;
        if shift.norm() > g.max_com_shift_m {
            shift *= g.max_com_shift_m / shift.norm();
        }
        let com_cmd = com_ref + shift;
        // attitude feedback (roll and pitch only)
        let r_ref = fk_ref.poses[self.pelvis].rotation;
        let r_meas = fk_meas.poses[self.pelvis].rotation;
        let mut e = rollpitch((r_ref * r_meas.inverse()).scaled_axis(), &Vector3::z()) * g.k_tilt;
        if e.norm() > g.max_tilt_rad {
            e *= g.max_tilt_rad / e.norm();
        }
        let r_cmd = UnitQuaternion::from_scaled_axis(e) * r_ref;
        // soles: stance where measured, swing where the reference puts them w.r.t. the pelvis
        let pelvis_map: Isometry3<f64> =
            fk_meas.poses[self.pelvis] * fk_ref.poses[self.pelvis].inverse();
        for s in 0..2 {
            if stance.contains(&s) {
                if self.planted[s].is_none() {
                    // where the sole touched down, flat on the ground: later commands hold
                    // it there (commanding the measured pose instead would follow any slip
                    // or tilt and remove the restoring torque)
                    let p = fk_meas.poses[self.soles[s]];
                    let t = p.translation.vector;
                    self.planted[s] = Some(Isometry3::from_parts(
                        nalgebra::Translation3::new(t.x, t.y, 0.0),
                        UnitQuaternion::from_euler_angles(0.0, 0.0, p.rotation.euler_angles().2),
                    ));
                }
            } else {
                self.planted[s] = None;
            }
        }
        let soles = [0, 1].map(|s| match self.planted[s] {
            Some(p) => SoleTarget::Stance(p),
            None => SoleTarget::Swing(pelvis_map * fk_ref.poses[self.soles[s]]),
        });
        let targets = IkTargets {
            hands: [None, None],
            soles,
            pelvis_rotation: Some(r_cmd),
            pelvis_height: Some(reference.config.base.translation.vector.z),
            pelvis_min_height: None,
            com_xy: Some(com_cmd),
            posture: Some(reference.config.q.clone()),
        };
        let start = Configuration {
            base: measured.config.base,
            q: self
                .prev_cmd
                .clone()
                .unwrap_or_else(|| measured.config.q.clone()),
        };
        let solved = self
            .ik
            .solve_frame(&start, self.control_dt, &targets, g.ik_iterations);
        let q_cmd = match solved {
            Ok(c) if c.q.iter().all(|x| x.is_finite()) => c.q,
            _ => return self.fallback(reference),
        };
        let contacts: Vec<usize> = stance.iter().map(|&s| self.soles[s]).collect();
        let cmd_cfg = Configuration {
            base: measured.config.base,
            q: q_cmd.clone(),
        };
        let tau_ff = quasi_static_torques(model, &cmd_cfg, &contacts, self.gravity)
            .unwrap_or_else(|| vec![0.0; q_cmd.len()]);
        self.prev_cmd = Some(q_cmd.clone());
        JointCommand {
            q: q_cmd,
            qd: reference.qd.clone(),
            kp: self.kp.clone(),
            kd: self.kd.clone(),
            tau_ff,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{load_g1, standing::standing_configuration};

    #[test]
    fn perfect_tracking_commands_the_reference() {
        // measured == reference, both at rest: the stabilizer has nothing to correct, so the
        // joint targets are the reference's (up to the IK's regularization)
        let (model, table) = load_g1().unwrap();
        let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
        let mut cfg = standing_configuration(&model, &table);
        let ls = model.dof_index("left_shoulder_pitch_joint").unwrap();
        cfg.q[ls] = -0.5;
        cfg.q[model.dof_index("right_elbow_joint").unwrap()] = 0.3;
        for k in 0..50 {
            let r = Reference {
                config: cfg.clone(),
                qd: vec![0.0; model.ndof()],
            };
            let m = MeasuredState {
                time: k as f64 * 0.02,
                config: cfg.clone(),
                base_lin_vel: Vector3::zeros(),
                base_ang_vel: Vector3::zeros(),
                qd: vec![0.0; model.ndof()],
            };
            let c = tr.command(&r, &m);
            for (a, b) in c.q.iter().zip(&cfg.q) {
                assert!(
                    (a - b).abs() < 0.01,
                    "tick {k}: command {a} vs reference {b}"
                );
            }
            assert!(c.tau_ff.iter().zip(tr.effort()).all(|(t, e)| t.abs() <= *e));
        }
    }
}
