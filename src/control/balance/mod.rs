//! The balancing tracker: joint PD whose targets come from a whole-body IK stabilizer at the
//! control rate, with a torque feed-forward that puts the weight where a ZMP controller wants
//! it, and foot force control from the measured contact forces.
//!
//! Each tick:
//! 1. **Contacts** from the reference: a sole comes into stance when its reference height is
//!    below [`BalanceGains::contact_height_m`] and it is slower than
//!    [`BalanceGains::contact_speed_m_s`], and leaves it once it rises above that height, has
//!    lifted [`BalanceGains::contact_lift_m`] (its lowest corner) or has slid
//!    [`BalanceGains::contact_slide_m`] (every corner) while it carries little of the
//!    reference's weight ([`BalanceGains::contact_slide_share`]); the last stance sole
//!    stays while it is low. A stance sole is *planted* (held where it touched down, flat)
//!    once the measured sole is below [`BalanceGains::touchdown_height_m`] and its force
//!    sensor reads more than [`BalanceGains::touchdown_force_n`]. A planted sole that
//!    slips (still down and loaded, but more than [`BalanceGains::replant_m`] or
//!    [`BalanceGains::replant_yaw_rad`] off in the plane) is planted again where it is.
//! 2. **Anchoring**: the reference is moved (x, y, yaw) so that its stance soles sit on the
//!    planted ones, each weighted by the load it carried at the last tick, so the anchor
//!    passes from one foot to the other with the weight.
//! 3. **CoM plan**: when the caller shows the reference ahead ([`Tracker::look_ahead`]: replay
//!    and the closed loop do), the CoM to follow is planned so that its pendulum ZMP stays
//!    inside the support polygon of the reference's soles over the next
//!    [`BalanceGains::look_ahead_s`] ([`super::preview`]): `c_ref`, `ξ_ref` and `p_ref` are the
//!    plan's CoM, DCM and ZMP. Without a look-ahead they are the reference's CoM (twice) and
//!    its pendulum ZMP `c_ref − c̈_ref/ω²`.
//! 4. **DCM feedback on the CoM command**: with `ξ = c + ċ/ω`, `ω = √(g / c_z)`, the IK's CoM
//!    target is `c_ref − k_dcm (ξ − ξ_ref)` (horizontal, clamped).
//! 5. **Desired ZMP**: `p_ref + k_zmp (ξ − ξ_ref)`, split between the planted soles
//!    ([`distribute_zmp`]).
//! 6. **Foot force difference control** (double support): the planted soles' height targets
//!    are offset (one pressed, the other lifted) until the measured normal forces split the
//!    weight as planned in (4).
//! 7. **Attitude feedback**: the commanded pelvis orientation over-rotates the reference by
//!    `k_tilt` times the measured roll/pitch error.
//! 8. **IK**: joint targets that realize (4), (6) and (7), swing soles where the anchored
//!    reference puts them, and the upper body on the reference (a stiff posture task).
//! 9. **Feed-forward**: the joint torques that make each planted sole carry its share of the
//!    weight at its centre of pressure ([`loaded_stance_torques`]), at the measured
//!    configuration.
//!
//! [`BalanceTracker::new_tsid`] realizes steps 4–9 by task-space inverse dynamics instead
//! ([`super::tsid`]): the desired ZMP `p_ref + tsid_k_zmp (ξ − ξ_ref)` sets the CoM's
//! pendulum acceleration, and one QP over accelerations and friction-cone contact forces
//! gives the joint torques (experimental: it falls more than the IK realization).
//!
//! What it reads: measured joint positions and velocities, measured base pose and velocity
//! (joint encoders, IMU and a state estimator) and the normal force of each foot's ground
//! contact ([`super::FootContact`], as foot force sensors give it). Nothing else of the
//! simulation.

mod gains;
mod soles;
mod stance;
#[cfg(test)]
mod tests;

pub use gains::{BalanceGains, SOLE_HALF_LENGTH_M, SOLE_HALF_WIDTH_M};
pub use soles::distribute_zmp;
use soles::plan_zmp;
pub(crate) use soles::sole_corners;
use stance::{RefComFilter, StanceDetector};

use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

use super::pd::loaded_stance_torques;
use super::preview::ComPlanner;
use super::tsid::{SwingGoal, TsidGoals, WholeBodyQp};
use super::{JointCommand, MeasuredState, Reference, Tracker};
use crate::generator::ik::{legs_serve_tasks, IkSolver, IkTargets, IkWeights, SoleTarget};
use crate::robot::{g1_frames, ActuatorTable, Configuration, RobotModel};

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
    prev_cmd: Option<Vec<f64>>,
    /// Where each stance sole was planted (flat, on the ground) when its contact began.
    planted: [Option<Isometry3<f64>>; 2],
    /// Height offset (m) between the soles from the force difference control (left lower
    /// when positive).
    force_dz: f64,
    /// The dofs of each leg (pelvis to sole).
    leg_dofs: [Vec<usize>; 2],
    /// Reference sole positions at the last tick.
    prev_sole_ref: Option<[Vector3<f64>; 2]>,
    /// Which reference soles are in stance.
    stance: StanceDetector,
    /// The reference CoM's filtered velocity and acceleration (reference frame).
    ref_com: RefComFilter,
    /// The load share of each sole at the last tick.
    prev_share: [f64; 2],
    /// Planar map from the reference's world to the measured one (x, y, yaw).
    anchor: Isometry3<f64>,
    /// Each planted sole's part in the last tick's anchor: its planar map and weight.
    last_anchor: [Option<(Isometry3<f64>, f64)>; 2],
    /// Each planted sole's stance target at the last tick.
    last_stance_target: [Option<Isometry3<f64>>; 2],
    /// Each sole being let go after a loaded lift ([`BalanceGains::lift_blend_s`]).
    lift_off: [Option<LiftOff>; 2],
    /// The look-ahead CoM plan (reference frame).
    planner: ComPlanner,
    /// The reference ahead, as last shown ([`Tracker::look_ahead`]); taken by `command`.
    ahead: Vec<AheadSample>,
    /// Whether `ahead` was shown for this tick.
    ahead_fresh: bool,
    /// What the last balancing tick computed (none before the first).
    telemetry: Option<BalanceTelemetry>,
    /// The torque-level realization ([`super::tsid`]) in place of the IK, when chosen.
    tsid: Option<TsidState>,
}

/// The TSID realization's state.
struct TsidState {
    qp: WholeBodyQp,
    /// Each swing sole's target at the last tick (for its target velocity).
    prev_swing: [Option<Isometry3<f64>>; 2],
}

/// A sole the reference lifted while it was loaded, being let go
/// ([`BalanceGains::lift_blend_s`]).
#[derive(Debug, Clone, Copy)]
struct LiftOff {
    /// Its last part in the anchor (planar map)...
    anchor: Isometry3<f64>,
    /// ... and that part's weight, decaying from its load share.
    weight: f64,
    /// Its swing target's offset from where the anchored reference puts it: at the lift
    /// tick, the one that keeps the target where the sole was held; decaying to the
    /// identity. None until the lift tick's targets are set.
    swing_offset: Option<Isometry3<f64>>,
}

/// What the balancing tracker computed at its last balancing tick (a tick without a stance
/// sole plays the reference with plain PD and keeps the one before), in the measured world
/// frame: for diagnostics and logs. Horizontal vectors are `[x, y]` (m).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct BalanceTelemetry {
    /// Measured time of the tick (s).
    pub time: f64,
    /// Whether each sole (left, right) is in stance in the reference.
    pub stance: [bool; 2],
    /// Whether each sole is planted (held where it touched down, or where it last slipped
    /// to; carries weight).
    pub planted: [bool; 2],
    /// Measured CoM.
    pub com: [f64; 2],
    /// Measured divergent component of motion `ξ = c + ċ/ω`.
    pub dcm: [f64; 2],
    /// The CoM to follow (the look-ahead plan's, or the reference's).
    pub com_ref: [f64; 2],
    /// The DCM to follow.
    pub dcm_ref: [f64; 2],
    /// The planned ZMP (before feedback).
    pub zmp_ref: [f64; 2],
    /// The desired ZMP: the planned one plus `k_zmp (ξ − ξ_ref)`, before the soles bound it.
    pub zmp_desired: [f64; 2],
    /// The load share of each sole.
    pub share: [f64; 2],
    /// Each planted sole's commanded centre of pressure (zero when not planted).
    pub cop: [[f64; 2]; 2],
    /// Each measured sole frame's origin.
    pub soles: [[f64; 2]; 2],
    /// Where the IK was told to put each sole frame's origin (x, y, z): a planted sole where
    /// it was planted (offset in height by the force control), any other where the anchored
    /// reference puts it.
    pub sole_targets: [[f64; 3]; 2],
    /// Where the IK's solution (the joint targets, on the IK's floating base) puts each sole
    /// frame's origin; none when the IK failed and the tick fell back to plain PD. A swing
    /// sole far from its target here is one the legs cannot reach; one close here but far in
    /// `soles` is one the joint PD does not follow.
    pub sole_solved: Option<[[f64; 3]; 2]>,
    /// Where the IK's solution puts the pelvis (its floating base): `[x, y, z]` (m) and
    /// `[roll, pitch, yaw]` (rad, about the fixed x, y, z axes); none when the IK failed. The
    /// joint targets are solved for this pelvis: far from the measured one, they put the legs
    /// where the robot's body is not (traced on an upright synthesized walk: 7 cm behind the
    /// measured pelvis as it lunged forward after a lift, the stance knee's command
    /// straightening 0.40 to 0.15 rad in 0.08 s).
    pub pelvis_solved: Option<[[f64; 3]; 2]>,
}

/// One look-ahead sample of the reference (its world frame).
#[derive(Debug, Clone)]
struct AheadSample {
    /// Absolute time (s).
    time: f64,
    /// The reference configuration it was computed from (to reuse it while unchanged).
    config: Configuration,
    /// Horizontal CoM.
    com: Vector2<f64>,
    /// Sole poses (left, right).
    soles: [Isometry3<f64>; 2],
}

/// The dofs on the chain from the root to `link`, root first.
pub(crate) fn chain_dofs(model: &RobotModel, link: usize) -> Vec<usize> {
    let mut dofs = Vec::new();
    let mut l = link;
    while let Some(j) = model.links[l].parent_joint {
        if let Some(d) = model.joints[j].dof {
            dofs.push(d);
        }
        l = model.joints[j].parent_link;
    }
    dofs.reverse();
    dofs
}

/// The planar part (x, y translation, yaw) of a pose: where a sole stands flat on the
/// ground.
pub(crate) fn planar(p: &Isometry3<f64>) -> Isometry3<f64> {
    let t = p.translation.vector;
    Isometry3::from_parts(
        nalgebra::Translation3::new(t.x, t.y, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, p.rotation.euler_angles().2),
    )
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
        ik.posture_scale = legs_serve_tasks(model, 1e8);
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
            prev_cmd: None,
            planted: [None, None],
            prev_share: [0.5, 0.5],
            force_dz: 0.0,
            ref_com: RefComFilter::default(),
            prev_sole_ref: None,
            stance: StanceDetector::default(),
            leg_dofs: [
                chain_dofs(model, find(g1_frames::LEFT_SOLE)),
                chain_dofs(model, find(g1_frames::RIGHT_SOLE)),
            ],
            anchor: Isometry3::identity(),
            last_anchor: [None, None],
            last_stance_target: [None, None],
            lift_off: [None, None],
            planner: ComPlanner::default(),
            ahead: Vec::new(),
            ahead_fresh: false,
            telemetry: None,
            tsid: None,
            model: model.clone(),
        })
    }

    /// The same stabilizer realized by task-space inverse dynamics ([`super::tsid`]) instead
    /// of the IK: joint torques from a QP over accelerations and friction-cone contact
    /// forces, the inner PD held on the solved motion (the IK remains the fallback of a
    /// tick whose QP fails).
    pub fn new_tsid(
        model: &RobotModel,
        table: &ActuatorTable,
        control_dt: f64,
    ) -> Result<Self, crate::generator::ik::IkError> {
        let mut t = Self::new(model, table, control_dt)?;
        t.tsid = Some(TsidState {
            qp: WholeBodyQp::new(model, table, t.soles, &t.leg_dofs, t.gravity),
            prev_swing: [None, None],
        });
        Ok(t)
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
        if self.tsid.is_some() {
            "tsid"
        } else {
            "balance"
        }
    }

    fn effort(&self) -> &[f64] {
        &self.effort
    }

    fn telemetry(&self) -> Option<&BalanceTelemetry> {
        self.telemetry.as_ref()
    }

    fn look_ahead(&mut self, now: f64, reference_at: &dyn Fn(f64) -> Reference) {
        let h = self.gains.look_ahead_spacing_s;
        if self.gains.look_ahead_s <= 0.0 || h <= 0.0 {
            return;
        }
        let n = (self.gains.look_ahead_s / h).ceil() as usize;
        // samples on a fixed time grid, so that a sample computed at an earlier tick is
        // reused while the reference at its time is unchanged
        let first = (now / h).floor() as i64 + 1;
        // the old samples are in time order too: walk them alongside, moving the kept ones
        let mut old = std::mem::take(&mut self.ahead).into_iter().peekable();
        for k in 0..n as i64 {
            let time = (first + k) as f64 * h;
            let r = reference_at(time);
            while old.next_if(|s| s.time < time - 1e-9).is_some() {}
            if let Some(s) = old.next_if(|s| (s.time - time).abs() < 1e-9 && s.config == r.config) {
                self.ahead.push(s);
                continue;
            }
            let fk = self.model.forward_kinematics(&r.config);
            let com = self.model.center_of_mass(&fk).xy();
            self.ahead.push(AheadSample {
                time,
                com,
                soles: self.soles.map(|l| fk.poses[l]),
                config: r.config,
            });
        }
        self.ahead_fresh = true;
    }

    fn command(&mut self, reference: &Reference, measured: &MeasuredState) -> JointCommand {
        let look_ahead = std::mem::take(&mut self.ahead_fresh);
        let model = &self.model;
        let g = self.gains.clone();
        let fk_ref = model.forward_kinematics(&reference.config);
        let fk_meas = model.forward_kinematics(&measured.config);
        // stance in the reference; a stance sole carries weight once it touches the ground
        let sole_ref = [0, 1].map(|s| fk_ref.poses[self.soles[s]].translation.vector);
        let sole_speed = [0, 1].map(|s| {
            self.prev_sole_ref
                .map_or(0.0, |p| (sole_ref[s] - p[s]).norm() / self.control_dt)
        });
        self.prev_sole_ref = Some(sole_ref);
        let com_ref_raw = model.center_of_mass(&fk_ref);
        let in_stance = self.stance.update(
            &[0, 1].map(|s| fk_ref.poses[self.soles[s]]),
            sole_speed,
            com_ref_raw.xy(),
            &g,
        );
        let stance: Vec<usize> = (0..2).filter(|&s| in_stance[s]).collect();
        self.ref_com
            .update(&com_ref_raw, self.control_dt, g.ref_filter_s);
        if stance.is_empty() {
            self.planted = [None, None];
            self.last_anchor = [None, None];
            self.last_stance_target = [None, None];
            self.lift_off = [None, None];
            self.planner.reset();
            if let Some(ts) = self.tsid.as_mut() {
                ts.prev_swing = [None, None];
                ts.qp.reset();
            }
            return self.fallback(reference);
        }
        // a sole touches down when it is down and pressing on the ground (a robot without
        // foot force readings, which reads zero on both feet, goes by the height alone)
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
        // the reference is anchored on the planted soles (planar: x, y, yaw), each weighted
        // by the load it carried at the last tick, so the anchor moves as the weight does;
        // a sole lifted while loaded keeps its last part, with a decaying weight
        let mut wsum = 0.0;
        let (mut t, mut sy, mut cy) = (Vector2::zeros(), 0.0, 0.0);
        let lift_decay = (-self.control_dt / g.lift_blend_s).exp();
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
        let anchor = self.anchor;
        // divergent component of motion of the measured state
        let jc = model.com_jacobian(&fk_meas);
        let mut v = Vec::with_capacity(model.nv());
        v.extend_from_slice(measured.base_lin_vel.as_slice());
        v.extend_from_slice(measured.base_ang_vel.as_slice());
        v.extend_from_slice(&measured.qd);
        let com = model.center_of_mass(&fk_meas);
        let v = nalgebra::DVector::from_vec(v);
        let com_vel = &jc * &v;
        let omega = (self.gravity / com.z.max(0.3)).sqrt();
        let xi = com.xy() + com_vel.fixed_rows::<2>(0) / omega;
        let to_measured =
            |p: Vector2<f64>| (anchor * nalgebra::Point3::new(p.x, p.y, 0.0)).coords.xy();
        // the CoM path to follow and the ZMP that moves the CoM along it: with a look-ahead,
        // the planned CoM whose pendulum ZMP stays inside the support region (see
        // `preview`); without, the reference's CoM and its pendulum ZMP
        let (com_ref, xi_ref, zmp_ref) = if look_ahead {
            let now = measured.time;
            let mut samples = Vec::with_capacity(self.ahead.len() + 1);
            // a sole planted now stands where it was planted (not where the reference put
            // it) until the look-ahead lifts it: the plan uses the actual foothold, in the
            // reference's frame
            let to_reference = anchor.inverse();
            let planted_ref = self.planted.map(|p| p.map(|p| to_reference * p));
            let mut held = [0, 1].map(|s| planted_ref[s].is_some() && stance.contains(&s));
            let support =
                |s: usize, ref_pose: &Isometry3<f64>, held: &[bool; 2]| match planted_ref[s] {
                    Some(p) if held[s] => p,
                    _ => *ref_pose,
                };
            let stance_soles: Vec<Isometry3<f64>> = stance
                .iter()
                .map(|&s| support(s, &fk_ref.poses[self.soles[s]], &held))
                .collect();
            samples.push((0.0, plan_zmp(com_ref_raw.xy(), &stance_soles, &g)));
            let mut prev: ([Isometry3<f64>; 2], f64) =
                ([0, 1].map(|s| fk_ref.poses[self.soles[s]]), now);
            // the stance ahead, by the same rule as now, from where it stands now
            let mut stance_ahead = self.stance.clone();
            for a in &self.ahead {
                let dt = (a.time - prev.1).max(1e-6);
                let p = a.soles.map(|p| p.translation.vector);
                let speed = [0, 1].map(|s| (p[s] - prev.0[s].translation.vector).norm() / dt);
                let down = stance_ahead.update(&a.soles, speed, a.com, &g);
                for s in 0..2 {
                    held[s] &= down[s];
                }
                let soles: Vec<Isometry3<f64>> = (0..2)
                    .filter(|&s| down[s])
                    .map(|s| support(s, &a.soles[s], &held))
                    .collect();
                samples.push((a.time - now, plan_zmp(a.com, &soles, &g)));
                prev = (a.soles, a.time);
            }
            let plan = self.planner.step(&samples, omega, self.control_dt);
            (
                to_measured(plan.com),
                to_measured(plan.dcm),
                to_measured(plan.zmp),
            )
        } else {
            self.planner.reset();
            let com_ref = to_measured(com_ref_raw.xy());
            (
                com_ref,
                // the reference DCM is the reference CoM: its velocity term would make the
                // command lead the reference, which the unloaded sole of a weight transfer
                // pays for
                com_ref,
                com_ref - (anchor.rotation * self.ref_com.acc).xy() / (omega * omega),
            )
        };
        // (1) kinematic CoM command: the reference CoM pulled against the divergence
        let mut shift = -(xi - xi_ref) * g.k_dcm;
        if shift.norm() > g.max_com_shift_m {
            shift *= g.max_com_shift_m / shift.norm();
        }
        let com_cmd = com_ref + shift;
        // (2) desired ZMP: the planned one (or the reference's pendulum ZMP), plus the DCM
        // feedback p += k_zmp (xi - xi_ref)
        let zmp = zmp_ref + (xi - xi_ref) * g.k_zmp;
        let loaded: Vec<usize> = (0..2).filter(|&s| self.planted[s].is_some()).collect();
        let stance_poses: Vec<(usize, Isometry3<f64>)> = loaded
            .iter()
            .map(|&s| (self.soles[s], fk_meas.poses[self.soles[s]]))
            .collect();
        let loads = distribute_zmp(&stance_poses, zmp, g.cop_margin_m);
        // (3) foot force difference control: in double support the soles' heights are offset
        // (one pressed down, the other lifted) until the measured normal forces split the
        // weight as planned; the offset decays away otherwise
        // (only with force readings: a robot without them, or a tick without contact,
        // gets none)
        let weight = model.total_mass() * self.gravity;
        let felt = measured.feet[0].normal_force_n + measured.feet[1].normal_force_n;
        if loaded.len() == 2 && felt > 0.2 * weight {
            let df_planned = (loads[0].share - loads[1].share) * weight;
            let df = measured.feet[0].normal_force_n - measured.feet[1].normal_force_n;
            self.force_dz += self.control_dt * g.k_force * (df_planned - df);
        }
        self.force_dz -= self.control_dt * self.force_dz / g.force_decay_s;
        self.force_dz = self.force_dz.clamp(-g.max_force_dz_m, g.max_force_dz_m);
        let dz = [-0.5 * self.force_dz, 0.5 * self.force_dz];
        self.prev_share = [0.0; 2];
        let mut cop = [[0.0; 2]; 2];
        for (k, &s) in loaded.iter().enumerate() {
            self.prev_share[s] = loads[k].share;
            cop[s] = [loads[k].cop.x, loads[k].cop.y];
        }
        let xy = |v: Vector2<f64>| [v.x, v.y];
        self.telemetry = Some(BalanceTelemetry {
            time: measured.time,
            stance: [stance.contains(&0), stance.contains(&1)],
            planted: self.planted.map(|p| p.is_some()),
            com: xy(com.xy()),
            dcm: xy(xi),
            com_ref: xy(com_ref),
            dcm_ref: xy(xi_ref),
            zmp_ref: xy(zmp_ref),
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
        // (4) attitude feedback (roll and pitch only)
        let r_ref = anchor.rotation * fk_ref.poses[self.pelvis].rotation;
        let r_meas = fk_meas.poses[self.pelvis].rotation;
        let mut e = rollpitch((r_ref * r_meas.inverse()).scaled_axis(), &Vector3::z()) * g.k_tilt;
        if e.norm() > g.max_tilt_rad {
            e *= g.max_tilt_rad / e.norm();
        }
        let r_cmd = UnitQuaternion::from_scaled_axis(e) * r_ref;
        // (5) IK: planted soles held (offset by the force control), the others where the
        // anchored reference puts them
        // (a sole let go after a loaded lift starts its swing where it was held)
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
        let xyz = |v: &Vector3<f64>| [v.x, v.y, v.z];
        if let Some(t) = self.telemetry.as_mut() {
            t.sole_targets = soles.map(|s| match s {
                SoleTarget::Stance(p) | SoleTarget::Swing(p) => xyz(&p.translation.vector),
                SoleTarget::Free => [f64::NAN; 3],
            });
        }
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
        // with the CoM's acceleration set by the desired ZMP, go to the whole-body QP
        if let Some(ts) = self.tsid.as_mut() {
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
            let p_des = zmp_ref + (xi - xi_ref) * g.tsid_k_zmp;
            let goals = TsidGoals {
                contact: self.planted.map(|p| p.is_some()),
                swing,
                com_acc_xy: (com.xy() - p_des) * (omega * omega),
                pelvis_rotation: r_cmd,
                pelvis_height: reference.config.base.translation.vector.z,
                posture: &reference.config.q,
                posture_qd: &reference.qd,
            };
            if let Ok(sol) =
                ts.qp
                    .solve(model, &measured.config, &fk_meas, v.as_slice(), &goals, &g)
            {
                if let Some(t) = self.telemetry.as_mut() {
                    // what the QP asks of the ground, in place of the IK path's ZMP split
                    t.zmp_desired = [p_des.x, p_des.y];
                    let fz = sol.sole_force.map(|f| f.z.max(0.0));
                    let total = (fz[0] + fz[1]).max(1e-9);
                    t.share = fz.map(|f| f / total);
                    t.cop = sol.sole_cop.map(|c| [c.x, c.y]);
                }
                let lead = g.tsid_lead * dt;
                let ndof = measured.qd.len();
                let acc = |d: usize| sol.acc[6 + d];
                let q = (0..ndof)
                    .map(|d| {
                        measured.config.q[d] + measured.qd[d] * lead + 0.5 * acc(d) * lead * lead
                    })
                    .collect();
                let qd = (0..ndof).map(|d| measured.qd[d] + acc(d) * lead).collect();
                self.prev_cmd = None;
                return JointCommand {
                    q,
                    qd,
                    kp: self.kp.iter().map(|k| k * g.tsid_pd_scale).collect(),
                    kd: self.kd.iter().map(|k| k * g.tsid_pd_scale).collect(),
                    tau_ff: sol
                        .tau
                        .iter()
                        .zip(&self.effort)
                        .map(|(t, e)| t.clamp(-e, *e))
                        .collect(),
                };
            }
            // the QP failed: this tick goes by the IK
        }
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
            .solve_frame(&start, self.control_dt, &targets, g.ik_iterations)
        {
            Ok(c) if c.q.iter().all(|x| x.is_finite()) => {
                let fk_solved = model.forward_kinematics(&c);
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
        // (6) feed-forward: the joint torques that make the soles carry their loads at
        // their centres of pressure, at the measured configuration
        let tau_ff: Vec<f64> = loaded_stance_torques(model, &fk_meas, &jc, &loads, self.gravity)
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
