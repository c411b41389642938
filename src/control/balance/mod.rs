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
//! ([`super::tsid`]): the desired ZMP `p_ref + tsid.k_zmp (ξ − ξ_ref)` sets the CoM's
//! pendulum acceleration, and one QP over accelerations and friction-cone contact forces
//! gives the joint torques (experimental: it falls more than the IK realization).
//!
//! What it reads: measured joint positions and velocities, measured base pose and velocity
//! (joint encoders, IMU and a state estimator) and the normal force of each foot's ground
//! contact ([`super::FootContact`], as foot force sensors give it). Nothing else of the
//! simulation.

mod soles;
mod stance;
mod step;
#[cfg(test)]
mod tests;

pub use super::sole::{SOLE_HALF_LENGTH_M, SOLE_HALF_WIDTH_M};
pub use crate::control::gains::BalanceGains;
pub use soles::distribute_zmp;
use stance::{RefComFilter, StanceDetector};

use nalgebra::{Isometry3, Vector2, Vector3};

use super::preview::ComPlanner;
use super::tsid::WholeBodyQp;
use super::{JointCommand, MeasuredState, Reference, Tracker};
use crate::ik::{legs_serve_tasks, IkSolver, IkWeights};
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

impl crate::interface::Telemetry for BalanceTelemetry {
    fn topic(&self) -> &'static str {
        "/balance"
    }

    fn schema_name(&self) -> &'static str {
        "wbumi.Balance"
    }

    fn schema(&self) -> serde_json::Value {
        let num_array = serde_json::json!({"type": "array", "items": {"type": "number"}});
        let xy = serde_json::json!({"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2});
        let flags = serde_json::json!({"type": "array", "items": {"type": "boolean"}, "minItems": 2, "maxItems": 2});
        let pair_of_xy =
            serde_json::json!({"type": "array", "items": xy, "minItems": 2, "maxItems": 2});
        let xyz = serde_json::json!({"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3});
        let pair_of_xyz =
            serde_json::json!({"type": "array", "items": xyz, "minItems": 2, "maxItems": 2});
        serde_json::json!({
            "type": "object",
            "description": "the balancing tracker's figures in the world frame (m): per sole [left, right]",
            "properties": {
                "time_s": {"type": "number"},
                "time": {"type": "number", "description": "the tick the figures were computed at"},
                "stance": flags, "planted": flags,
                "com": xy, "dcm": xy, "com_ref": xy, "dcm_ref": xy,
                "zmp_ref": xy, "zmp_desired": xy,
                "share": num_array, "cop": pair_of_xy, "soles": pair_of_xy,
                "sole_targets": pair_of_xyz,
                "sole_solved": {"oneOf": [pair_of_xyz, {"type": "null"}],
                                "description": "null when the IK failed"},
                "pelvis_solved": {"oneOf": [pair_of_xyz, {"type": "null"}],
                                  "description": "the IK's pelvis: [x, y, z] (m), [roll, pitch, yaw] (rad); null when the IK failed"}
            },
            "required": ["time_s", "time", "stance", "planted", "com", "dcm", "com_ref", "dcm_ref",
                         "zmp_ref", "zmp_desired", "share", "cop", "soles", "sole_targets",
                         "sole_solved", "pelvis_solved"]
        })
    }

    fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("balance telemetry serializes")
    }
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

impl BalanceTracker {
    /// What the stabilizer computed at its last balancing tick (none before the first).
    pub fn balance_telemetry(&self) -> Option<&BalanceTelemetry> {
        self.telemetry.as_ref()
    }

    /// A balancing tracker with the actuator table's PD gains, for a control period `control_dt`.
    pub fn new(
        model: &RobotModel,
        table: &ActuatorTable,
        control_dt: f64,
    ) -> Result<Self, crate::ik::IkError> {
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
                model.chain_dofs(find(g1_frames::LEFT_SOLE)),
                model.chain_dofs(find(g1_frames::RIGHT_SOLE)),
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
    ) -> Result<Self, crate::ik::IkError> {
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

    fn telemetry(&self) -> Option<&dyn crate::interface::Telemetry> {
        self.telemetry
            .as_ref()
            .map(|t| t as &dyn crate::interface::Telemetry)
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
        self.step(reference, measured)
    }
}
