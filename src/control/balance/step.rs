//! One tick of the balancing tracker, stage by stage: the reference's stance, the planted
//! soles and the anchor, the measured DCM, the CoM plan, the ZMP split and force control, the
//! sole targets, then the command from the TSID QP or the IK.

use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

use super::soles::{distribute_zmp, plan_zmp};
use super::{rollpitch, BalanceTelemetry, BalanceTracker, LiftOff};
use crate::control::gains::BalanceGains;
use crate::control::pd::{loaded_stance_torques, SoleLoad};
use crate::control::tsid::{SwingGoal, TsidGoals};
use crate::ik::{planar, IkTargets, SoleTarget};
use crate::interface::{JointCommand, MeasuredState, Reference};
use crate::robot::{Configuration, LinkPoses};

/// The divergent component of motion of the measured state, with what it was computed from.
struct MeasuredDcm {
    /// The CoM Jacobian at the measured configuration.
    jc: nalgebra::Matrix3xX<f64>,
    /// The measured generalized velocity (base linear, base angular, joints).
    v: nalgebra::DVector<f64>,
    /// The measured CoM (world frame).
    com: Vector3<f64>,
    /// The pendulum's natural frequency `sqrt(g / z_com)` (1/s).
    omega: f64,
    /// The DCM, horizontal (m).
    xi: Vector2<f64>,
}

/// The CoM path to follow and the ZMP that moves the CoM along it, in the measured frame.
struct ComPlan {
    com_ref: Vector2<f64>,
    xi_ref: Vector2<f64>,
    zmp_ref: Vector2<f64>,
}

impl BalanceTracker {
    /// The command for one tick ([`crate::interface::Tracker::command`]).
    pub(super) fn step(&mut self, reference: &Reference, measured: &MeasuredState) -> JointCommand {
        let look_ahead = std::mem::take(&mut self.ahead_fresh);
        let g = self.gains.clone();
        let fk_ref = self.model.forward_kinematics(&reference.config);
        let fk_meas = self.model.forward_kinematics(&measured.config);
        let com_ref_raw = self.model.center_of_mass(&fk_ref);
        let stance = self.reference_stance(&fk_ref, &com_ref_raw, &g);
        self.ref_com
            .update(&com_ref_raw, self.control_dt, g.ref_filter_s);
        if stance.is_empty() {
            self.reset_support();
            return self.fallback(reference);
        }
        self.update_planted(&stance, &fk_meas, measured, &g);
        let lift_decay = (-self.control_dt / g.lift_blend_s).exp();
        self.update_anchor(&fk_ref, lift_decay, &g);
        let anchor = self.anchor;
        let dcm = self.measured_dcm(&fk_meas, measured);
        let plan = self.com_plan(
            look_ahead,
            &stance,
            &fk_ref,
            &com_ref_raw,
            dcm.omega,
            measured.time,
            &g,
        );
        let (xi, xi_ref) = (dcm.xi, plan.xi_ref);
        // (1) kinematic CoM command: the reference CoM pulled against the divergence
        let mut shift = -(xi - xi_ref) * g.k_dcm;
        if shift.norm() > g.max_com_shift_m {
            shift *= g.max_com_shift_m / shift.norm();
        }
        let com_cmd = plan.com_ref + shift;
        // (2) desired ZMP: the planned one (or the reference's pendulum ZMP), plus the DCM
        // feedback p += k_zmp (xi - xi_ref)
        let zmp = plan.zmp_ref + (xi - xi_ref) * g.k_zmp;
        let loaded: Vec<usize> = (0..2).filter(|&s| self.planted[s].is_some()).collect();
        let stance_poses: Vec<(usize, Isometry3<f64>)> = loaded
            .iter()
            .map(|&s| (self.soles[s], fk_meas.poses[self.soles[s]]))
            .collect();
        let loads = distribute_zmp(&stance_poses, zmp, g.cop_margin_m);
        let dz = self.force_difference(&loaded, &loads, measured, &g);
        self.record(
            &stance,
            &loaded,
            &loads,
            &fk_meas,
            &dcm,
            &plan,
            zmp,
            measured.time,
        );
        // (4) attitude feedback (roll and pitch only)
        let r_ref = anchor.rotation * fk_ref.poses[self.pelvis].rotation;
        let r_meas = fk_meas.poses[self.pelvis].rotation;
        let mut e = rollpitch((r_ref * r_meas.inverse()).scaled_axis(), &Vector3::z()) * g.k_tilt;
        if e.norm() > g.max_tilt_rad {
            e *= g.max_tilt_rad / e.norm();
        }
        let r_cmd = UnitQuaternion::from_scaled_axis(e) * r_ref;
        let soles = self.sole_targets(&fk_ref, dz, lift_decay);
        let targets = IkTargets {
            hands: [None, None],
            soles,
            pelvis_rotation: Some(r_cmd),
            pelvis_height: Some(reference.config.base.translation.vector.z),
            pelvis_min_height: None,
            com_xy: Some(com_cmd),
            posture: Some(reference.config.q.clone()),
        };
        // (5') the torque-level realization ([`BalanceTracker::new_tsid`]): the same goals,
        // with the CoM's acceleration set by the desired ZMP, go to the whole-body QP (when
        // the QP fails, this tick goes by the IK)
        if let Some(cmd) =
            self.tsid_command(reference, measured, &fk_meas, &dcm, &plan, &targets, &g)
        {
            return cmd;
        }
        self.ik_command(reference, measured, &fk_meas, &dcm, &loads, &targets, &g)
    }

    /// Which reference soles are in stance this tick (their speeds from the last tick's).
    fn reference_stance(
        &mut self,
        fk_ref: &LinkPoses,
        com_ref_raw: &Vector3<f64>,
        g: &BalanceGains,
    ) -> Vec<usize> {
        let sole_ref = [0, 1].map(|s| fk_ref.poses[self.soles[s]].translation.vector);
        let sole_speed = [0, 1].map(|s| {
            self.prev_sole_ref
                .map_or(0.0, |p| (sole_ref[s] - p[s]).norm() / self.control_dt)
        });
        self.prev_sole_ref = Some(sole_ref);
        let in_stance = self.stance.update(
            &[0, 1].map(|s| fk_ref.poses[self.soles[s]]),
            sole_speed,
            com_ref_raw.xy(),
            g,
        );
        (0..2).filter(|&s| in_stance[s]).collect()
    }

    /// A flight phase of the reference: nothing is planted, planned or held.
    fn reset_support(&mut self) {
        self.planted = [None, None];
        self.last_anchor = [None, None];
        self.last_stance_target = [None, None];
        self.lift_off = [None, None];
        self.planner.reset();
        if let Some(ts) = self.tsid.as_mut() {
            ts.prev_swing = [None, None];
            ts.qp.reset();
        }
    }

    /// A sole touches down when it is down and pressing on the ground (a robot without foot
    /// force readings, which reads zero on both feet, goes by the height alone); it stays
    /// planted where it touched down until it slips.
    fn update_planted(
        &mut self,
        stance: &[usize],
        fk_meas: &LinkPoses,
        measured: &MeasuredState,
        g: &BalanceGains,
    ) {
        let sensed = measured.feet.iter().any(|f| f.normal_force_n > 0.0);
        for s in 0..2 {
            let touching = fk_meas.poses[self.soles[s]].translation.vector.z < g.touchdown_height_m
                && (!sensed || measured.feet[s].normal_force_n > g.touchdown_force_n);
            if !stance.contains(&s) {
                self.planted[s] = None;
            } else if touching && self.planted[s].is_none() {
                // where the sole touched down, flat on the ground: later commands hold it
                // there (commanding the measured pose each tick would follow every small
                // tilt and motion and remove the restoring torque)
                self.planted[s] = Some(planar(&fk_meas.poses[self.soles[s]]));
            } else if let (Some(p), true) = (self.planted[s], touching) {
                // ... until it slips (moves while on the ground and loaded): then it stands
                // where it is now. A sole that lifts or tips off the ground is not slipping
                // and is held
                let now = planar(&fk_meas.poses[self.soles[s]]);
                let slip = p.inverse() * now;
                if slip.translation.vector.xy().norm() > g.replant_m
                    || slip.rotation.euler_angles().2.abs() > g.replant_yaw_rad
                {
                    self.planted[s] = Some(now);
                }
            }
        }
    }

    /// The reference is anchored on the planted soles (planar: x, y, yaw), each weighted by
    /// the load it carried at the last tick, so the anchor moves as the weight does; a sole
    /// lifted while loaded keeps its last part, with a decaying weight.
    fn update_anchor(&mut self, fk_ref: &LinkPoses, lift_decay: f64, g: &BalanceGains) {
        let mut wsum = 0.0;
        let (mut t, mut sy, mut cy) = (Vector2::zeros(), 0.0, 0.0);
        for s in 0..2 {
            let part = if let Some(p) = self.planted[s] {
                let a = planar(&(p * fk_ref.poses[self.soles[s]].inverse()));
                let w = self.prev_share[s].max(1e-3);
                self.last_anchor[s] = Some((a, w));
                self.lift_off[s] = None;
                Some((a, w))
            } else {
                if let Some((a, w)) = self.last_anchor[s].take() {
                    // the lift tick
                    if g.lift_blend_s > 0.0 && w > g.lift_load_share {
                        self.lift_off[s] = Some(LiftOff {
                            anchor: a,
                            weight: w,
                            swing_offset: None,
                        });
                    }
                }
                self.lift_off[s].as_mut().and_then(|l| {
                    l.weight *= lift_decay;
                    (l.weight > 1e-3).then_some((l.anchor, l.weight))
                })
            };
            if let Some((a, w)) = part {
                t += a.translation.vector.xy() * w;
                let yaw = a.rotation.euler_angles().2;
                sy += yaw.sin() * w;
                cy += yaw.cos() * w;
                wsum += w;
            }
        }
        if wsum > 0.0 {
            t /= wsum;
            self.anchor = Isometry3::from_parts(
                nalgebra::Translation3::new(t.x, t.y, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, sy.atan2(cy)),
            );
        }
    }

    fn measured_dcm(&self, fk_meas: &LinkPoses, measured: &MeasuredState) -> MeasuredDcm {
        let model = &self.model;
        let jc = model.com_jacobian(fk_meas);
        let mut v = Vec::with_capacity(model.nv());
        v.extend_from_slice(measured.base_lin_vel.as_slice());
        v.extend_from_slice(measured.base_ang_vel.as_slice());
        v.extend_from_slice(&measured.qd);
        let com = model.center_of_mass(fk_meas);
        let v = nalgebra::DVector::from_vec(v);
        let com_vel = &jc * &v;
        let omega = (self.gravity / com.z.max(0.3)).sqrt();
        let xi = com.xy() + com_vel.fixed_rows::<2>(0) / omega;
        MeasuredDcm {
            jc,
            v,
            com,
            omega,
            xi,
        }
    }

    /// With a look-ahead, the planned CoM whose pendulum ZMP stays inside the support region
    /// (see `preview`); without, the reference's CoM and its pendulum ZMP.
    #[allow(clippy::too_many_arguments)]
    fn com_plan(
        &mut self,
        look_ahead: bool,
        stance: &[usize],
        fk_ref: &LinkPoses,
        com_ref_raw: &Vector3<f64>,
        omega: f64,
        now: f64,
        g: &BalanceGains,
    ) -> ComPlan {
        let anchor = self.anchor;
        let to_measured =
            |p: Vector2<f64>| (anchor * nalgebra::Point3::new(p.x, p.y, 0.0)).coords.xy();
        if !look_ahead {
            self.planner.reset();
            let com_ref = to_measured(com_ref_raw.xy());
            return ComPlan {
                com_ref,
                // the reference DCM is the reference CoM: its velocity term would make the
                // command lead the reference, which the unloaded sole of a weight transfer
                // pays for
                xi_ref: com_ref,
                zmp_ref: com_ref - (anchor.rotation * self.ref_com.acc).xy() / (omega * omega),
            };
        }
        let mut samples = Vec::with_capacity(self.ahead.len() + 1);
        // a sole planted now stands where it was planted (not where the reference put it)
        // until the look-ahead lifts it: the plan uses the actual foothold, in the
        // reference's frame
        let to_reference = anchor.inverse();
        let planted_ref = self.planted.map(|p| p.map(|p| to_reference * p));
        let mut held = [0, 1].map(|s| planted_ref[s].is_some() && stance.contains(&s));
        let support = |s: usize, ref_pose: &Isometry3<f64>, held: &[bool; 2]| match planted_ref[s] {
            Some(p) if held[s] => p,
            _ => *ref_pose,
        };
        let stance_soles: Vec<Isometry3<f64>> = stance
            .iter()
            .map(|&s| support(s, &fk_ref.poses[self.soles[s]], &held))
            .collect();
        samples.push((0.0, plan_zmp(com_ref_raw.xy(), &stance_soles, g)));
        let mut prev: ([Isometry3<f64>; 2], f64) =
            ([0, 1].map(|s| fk_ref.poses[self.soles[s]]), now);
        // the stance ahead, by the same rule as now, from where it stands now
        let mut stance_ahead = self.stance.clone();
        for a in &self.ahead {
            let dt = (a.time - prev.1).max(1e-6);
            let p = a.soles.map(|p| p.translation.vector);
            let speed = [0, 1].map(|s| (p[s] - prev.0[s].translation.vector).norm() / dt);
            let down = stance_ahead.update(&a.soles, speed, a.com, g);
            for s in 0..2 {
                held[s] &= down[s];
            }
            let soles: Vec<Isometry3<f64>> = (0..2)
                .filter(|&s| down[s])
                .map(|s| support(s, &a.soles[s], &held))
                .collect();
            samples.push((a.time - now, plan_zmp(a.com, &soles, g)));
            prev = (a.soles, a.time);
        }
        let plan = self.planner.step(&samples, omega, self.control_dt);
        ComPlan {
            com_ref: to_measured(plan.com),
            xi_ref: to_measured(plan.dcm),
            zmp_ref: to_measured(plan.zmp),
        }
    }

    /// (3) foot force difference control: in double support the soles' heights are offset
    /// (one pressed down, the other lifted) until the measured normal forces split the weight
    /// as planned; the offset decays away otherwise (only with force readings: a robot
    /// without them, or a tick without contact, gets none). The soles' height offsets.
    fn force_difference(
        &mut self,
        loaded: &[usize],
        loads: &[SoleLoad],
        measured: &MeasuredState,
        g: &BalanceGains,
    ) -> [f64; 2] {
        let weight = self.model.total_mass() * self.gravity;
        let felt = measured.feet[0].normal_force_n + measured.feet[1].normal_force_n;
        if loaded.len() == 2 && felt > 0.2 * weight {
            let df_planned = (loads[0].share - loads[1].share) * weight;
            let df = measured.feet[0].normal_force_n - measured.feet[1].normal_force_n;
            self.force_dz += self.control_dt * g.k_force * (df_planned - df);
        }
        self.force_dz -= self.control_dt * self.force_dz / g.force_decay_s;
        self.force_dz = self.force_dz.clamp(-g.max_force_dz_m, g.max_force_dz_m);
        [-0.5 * self.force_dz, 0.5 * self.force_dz]
    }

    /// Keeps the load shares for the next tick's anchor and records the tick's figures.
    #[allow(clippy::too_many_arguments)]
    fn record(
        &mut self,
        stance: &[usize],
        loaded: &[usize],
        loads: &[SoleLoad],
        fk_meas: &LinkPoses,
        dcm: &MeasuredDcm,
        plan: &ComPlan,
        zmp: Vector2<f64>,
        time: f64,
    ) {
        self.prev_share = [0.0; 2];
        let mut cop = [[0.0; 2]; 2];
        for (k, &s) in loaded.iter().enumerate() {
            self.prev_share[s] = loads[k].share;
            cop[s] = [loads[k].cop.x, loads[k].cop.y];
        }
        let xy = |v: Vector2<f64>| [v.x, v.y];
        self.telemetry = Some(BalanceTelemetry {
            time,
            stance: [stance.contains(&0), stance.contains(&1)],
            planted: self.planted.map(|p| p.is_some()),
            com: xy(dcm.com.xy()),
            dcm: xy(dcm.xi),
            com_ref: xy(plan.com_ref),
            dcm_ref: xy(plan.xi_ref),
            zmp_ref: xy(plan.zmp_ref),
            zmp_desired: xy(zmp),
            share: self.prev_share,
            cop,
            soles: self
                .soles
                .map(|l| xy(fk_meas.poses[l].translation.vector.xy())),
            sole_targets: [[0.0; 3]; 2],
            sole_solved: None,
            pelvis_solved: None,
        });
    }

    /// (5) planted soles held (offset by the force control), the others where the anchored
    /// reference puts them (a sole let go after a loaded lift starts its swing where it was
    /// held).
    fn sole_targets(
        &mut self,
        fk_ref: &LinkPoses,
        dz: [f64; 2],
        lift_decay: f64,
    ) -> [SoleTarget; 2] {
        let anchor = self.anchor;
        let soles = [0, 1].map(|s| match self.planted[s] {
            Some(p) => {
                let target = nalgebra::Translation3::new(0.0, 0.0, dz[s]) * p;
                self.last_stance_target[s] = Some(target);
                SoleTarget::Stance(target)
            }
            None => {
                let swing = anchor * fk_ref.poses[self.soles[s]];
                let held = self.last_stance_target[s].take();
                match self.lift_off[s].as_mut() {
                    Some(l) => {
                        let offset = l
                            .swing_offset
                            .or(held.map(|h| h * swing.inverse()))
                            .unwrap_or_else(Isometry3::identity);
                        let offset = Isometry3::from_parts(
                            (offset.translation.vector * lift_decay).into(),
                            UnitQuaternion::from_scaled_axis(
                                offset.rotation.scaled_axis() * lift_decay,
                            ),
                        );
                        l.swing_offset = Some(offset);
                        SoleTarget::Swing(offset * swing)
                    }
                    None => SoleTarget::Swing(swing),
                }
            }
        });
        if let Some(t) = self.telemetry.as_mut() {
            t.sole_targets = soles.map(|s| match s {
                SoleTarget::Stance(p) | SoleTarget::Swing(p) => xyz(&p.translation.vector),
                SoleTarget::Free => [f64::NAN; 3],
            });
        }
        soles
    }

    /// The TSID realization's command: the QP's accelerations integrated over the lead,
    /// its torques as feed-forward. None without TSID or when the QP fails.
    #[allow(clippy::too_many_arguments)]
    fn tsid_command(
        &mut self,
        reference: &Reference,
        measured: &MeasuredState,
        fk_meas: &LinkPoses,
        dcm: &MeasuredDcm,
        plan: &ComPlan,
        targets: &IkTargets,
        g: &BalanceGains,
    ) -> Option<JointCommand> {
        let ts = self.tsid.as_mut()?;
        let dt = self.control_dt;
        let swing = [0, 1].map(|s| match targets.soles[s] {
            SoleTarget::Swing(pose) => {
                let (lin_vel, ang_vel) = match ts.prev_swing[s] {
                    Some(p) => (
                        (pose.translation.vector - p.translation.vector) / dt,
                        (pose.rotation * p.rotation.inverse()).scaled_axis() / dt,
                    ),
                    None => (Vector3::zeros(), Vector3::zeros()),
                };
                ts.prev_swing[s] = Some(pose);
                Some(SwingGoal {
                    pose,
                    lin_vel,
                    ang_vel,
                })
            }
            _ => {
                ts.prev_swing[s] = None;
                None
            }
        });
        let p_des = plan.zmp_ref + (dcm.xi - plan.xi_ref) * g.tsid.k_zmp;
        let goals = TsidGoals {
            contact: self.planted.map(|p| p.is_some()),
            swing,
            com_acc_xy: (dcm.com.xy() - p_des) * (dcm.omega * dcm.omega),
            pelvis_rotation: targets
                .pelvis_rotation
                .unwrap_or_else(UnitQuaternion::identity),
            pelvis_height: reference.config.base.translation.vector.z,
            posture: &reference.config.q,
            posture_qd: &reference.qd,
        };
        let sol = ts
            .qp
            .solve(
                &self.model,
                &measured.config,
                fk_meas,
                dcm.v.as_slice(),
                &goals,
                g,
            )
            .ok()?;
        if let Some(t) = self.telemetry.as_mut() {
            // what the QP asks of the ground, in place of the IK path's ZMP split
            t.zmp_desired = [p_des.x, p_des.y];
            let fz = sol.sole_force.map(|f| f.z.max(0.0));
            let total = (fz[0] + fz[1]).max(1e-9);
            t.share = fz.map(|f| f / total);
            t.cop = sol.sole_cop.map(|c| [c.x, c.y]);
        }
        let lead = g.tsid.lead * dt;
        let ndof = measured.qd.len();
        let acc = |d: usize| sol.acc[6 + d];
        let q = (0..ndof)
            .map(|d| measured.config.q[d] + measured.qd[d] * lead + 0.5 * acc(d) * lead * lead)
            .collect();
        let qd = (0..ndof).map(|d| measured.qd[d] + acc(d) * lead).collect();
        self.prev_cmd = None;
        Some(JointCommand {
            q,
            qd,
            kp: self.kp.iter().map(|k| k * g.tsid.pd_scale).collect(),
            kd: self.kd.iter().map(|k| k * g.tsid.pd_scale).collect(),
            tau_ff: sol
                .tau
                .iter()
                .zip(&self.effort)
                .map(|(t, e)| t.clamp(-e, *e))
                .collect(),
        })
    }

    /// The IK realization's command: the IK's joints from the last command, the sole loads'
    /// torques as feed-forward, swing legs compliant. Plain PD when the IK fails.
    #[allow(clippy::too_many_arguments)]
    fn ik_command(
        &mut self,
        reference: &Reference,
        measured: &MeasuredState,
        fk_meas: &LinkPoses,
        dcm: &MeasuredDcm,
        loads: &[SoleLoad],
        targets: &IkTargets,
        g: &BalanceGains,
    ) -> JointCommand {
        let start = Configuration {
            base: measured.config.base,
            q: self
                .prev_cmd
                .clone()
                .unwrap_or_else(|| measured.config.q.clone()),
        };
        for dofs in &self.leg_dofs {
            for &d in dofs {
                self.ik.joint_step_scale[d] = g.ik_max_leg_step_rad / self.ik.max_joint_step;
            }
        }
        let q_cmd = match self
            .ik
            .solve_frame(&start, self.control_dt, targets, g.ik_iterations)
        {
            Ok(c) if c.q.iter().all(|x| x.is_finite()) => {
                let fk_solved = self.model.forward_kinematics(&c);
                if let Some(t) = self.telemetry.as_mut() {
                    t.sole_solved = Some(
                        self.soles
                            .map(|l| xyz(&fk_solved.poses[l].translation.vector)),
                    );
                    let (roll, pitch, yaw) = c.base.rotation.euler_angles();
                    t.pelvis_solved = Some([xyz(&c.base.translation.vector), [roll, pitch, yaw]]);
                }
                c.q
            }
            _ => return self.fallback(reference),
        };
        // (6) feed-forward: the joint torques that make the soles carry their loads at their
        // centres of pressure, at the measured configuration
        let tau_ff: Vec<f64> =
            loaded_stance_torques(&self.model, fk_meas, &dcm.jc, loads, self.gravity)
                .iter()
                .zip(&self.effort)
                .map(|(t, e)| t.clamp(-e, *e))
                .collect();
        self.prev_cmd = Some(q_cmd.clone());
        // a swing leg is made compliant (damping kept): its joint targets come from the IK's
        // pelvis, which the robot has not reached yet, and a stiff leg lands hard and off
        // target
        let mut kp = self.kp.clone();
        let mut kd = self.kd.clone();
        for s in 0..2 {
            if self.planted[s].is_none() {
                for &d in &self.leg_dofs[s] {
                    kp[d] *= g.swing_gain_scale;
                    kd[d] *= g.swing_damping_scale;
                }
            }
        }
        JointCommand {
            q: q_cmd,
            qd: reference.qd.clone(),
            kp,
            kd,
            tau_ff,
        }
    }
}

fn xyz(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}
