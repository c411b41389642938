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

use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

use super::pd::{loaded_stance_torques, SoleLoad};
use super::preview::{support_zmp, ComPlanner};
use super::tsid::{SwingGoal, TsidGoals, WholeBodyQp};
use super::{JointCommand, MeasuredState, Reference, Tracker};
use crate::generator::ik::{legs_serve_tasks, IkSolver, IkTargets, IkWeights, SoleTarget};
use crate::robot::{g1_frames, ActuatorTable, Configuration, RobotModel};

/// Gains and thresholds of the balancing tracker (a TOML table of them may leave any out:
/// the missing ones take their defaults; unknown names are refused).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BalanceGains {
    /// DCM feedback gain on the IK's CoM target (dimensionless). A trade-off, measured
    /// (accurate physics): walks synthesized with an upright pelvis fall 31 of 81 at 0.5, 25
    /// at 0.8, 21 at 1.0 (held out, seeds 7 and 8: 23, 16, 14 of 59), but the `ci-balance`
    /// suite's closed loop (12 rollouts per cell) stays upright in 160 rollouts at 0.5 and
    /// 138 at both 0.8 and 1.0 (successes 80, 72, 73).
    pub k_dcm: f64,
    /// Largest CoM correction (m).
    pub max_com_shift_m: f64,
    /// Pelvis attitude feedback gain (dimensionless).
    pub k_tilt: f64,
    /// Largest attitude correction (rad).
    pub max_tilt_rad: f64,
    /// A reference sole below this height (m) and slower than `contact_speed_m_s` comes into
    /// stance (the paper's contact rule, on the sole; the height is generous because
    /// retargeted clips often stand on a tilted foot); above it, it leaves stance.
    pub contact_height_m: f64,
    /// See `contact_height_m` (m/s). Only for coming into stance: a stance sole leaves by
    /// `contact_lift_m` or `contact_slide_m`, not by its speed, because the generator's
    /// references jitter a standing foot by up to 1.7 cm (0.86 m/s) from one tick to the
    /// next.
    pub contact_speed_m_s: f64,
    /// A reference sole in stance leaves it once its lowest corner rises this far (m) above
    /// where it was when its stance began, however slowly: a shuffling step that lifts a few
    /// centimetres below `contact_speed_m_s` (the synthesized turns do) is a step; a foot
    /// that tips onto its toe or heel is not.
    pub contact_lift_m: f64,
    /// A reference sole in stance leaves it once every corner of its contact rectangle has
    /// moved this far (m, in the plane) from where it was when its stance began, while it
    /// carries little weight (`contact_slide_share`): the foot slides or spins in the
    /// reference with no point of it fixed on the ground. A foot that
    /// tips or pivots about a corner keeps that corner and stays; jitter that does not add up
    /// stays.
    pub contact_slide_m: f64,
    /// A sole that slides (`contact_slide_m`) leaves stance only while it carries less than
    /// this share of the reference's weight (by where the reference CoM projects on the
    /// segment between the soles; a sole standing alone carries all of it): a walk's
    /// shuffling step slides an unloaded foot, a dancer twists on a loaded one. Measured
    /// (accurate physics, against 1.0, every slide): g1_moves clips played 12 s fall 48 of 59
    /// against 53 (seconds played 346 against 288); 81 upright and 81 rolling synthesized
    /// walks, 39 quasi-static clips unchanged (21, 0, 0 falls; every value from 0.15 to 0.4
    /// alike); the `ci-balance` suite at 12 rollouts per cell upright 190 -> 202 of 240,
    /// successes 82 -> 91, but `loco_pnp`'s `wbumi` cells upright 29 -> 22 of 36.
    pub contact_slide_share: f64,
    /// A measured stance sole below this height (m) and pressing on the ground with more
    /// than `touchdown_force_n` has touched down and carries weight.
    pub touchdown_height_m: f64,
    /// See `touchdown_height_m` (N; about 6 % of the G1's weight). A sole that skims the
    /// ground at the end of its swing is not yet a foothold: planted there, it would be held
    /// where it passed (81 synthesized walks: 21 fall without this rule, 19 with it; in the
    /// fast physics 29 and 22). A robot without foot force readings (zero on both feet) goes
    /// by the height alone.
    pub touchdown_force_n: f64,
    /// A planted sole that is still down and loaded (see `touchdown_height_m`) but has
    /// slipped more than this (m, in the plane) from where it was planted is planted again
    /// where it now is. Holding the old pose cannot move a loaded sole back (friction holds
    /// it), so the IK, whose floating base must satisfy both soles' targets, twists the
    /// whole body: the other leg's joint targets then put that foot elsewhere (a stance foot
    /// that spun 0.09 rad in yaw at the other foot's touchdown sent the unloaded foot 13 cm
    /// off). 81 synthesized walks: 19 fall holding the old pose, 1 with 5 mm and 0.01 rad
    /// (fast physics 22 and 0).
    pub replant_m: f64,
    /// See `replant_m` (rad, yaw).
    pub replant_yaw_rad: f64,
    /// IK iterations per control tick.
    pub ik_iterations: usize,
    /// Largest change (rad) of a leg joint in one IK iteration (the IK's own limit, 0.3,
    /// stays on the other joints: a throw needs the arm's speed, and with the same limit on
    /// every joint the `ci-balance` ball toss succeeded 0 of 12 times with `ik`, not 10):
    /// at 0.3, two iterations could straighten a stance knee by 0.63 rad in one tick, to
    /// reach a swing target far ahead (the holosoma box carry's second stride), launching
    /// the robot off its stance sole. Measured (`bench-trackers`, balance; 0.05 against
    /// 0.3): upright synthesized walks 14 of 81 fall against 18 (forward 12 and 12 of 29,
    /// turns 0 of 29 against 1, side steps 2 of 23 against 5; fast physics 13 against 15;
    /// held out 11 of 59 against 10); g1_moves 42 of 59 within 12 s against 43 (402 s
    /// played against 388 s; MPJPE 4.90 against 4.92 cm; in full 56 and 56, 497 s against
    /// 491 s); the 11 slow clips 8 and 8 (355 s and 354 s); holosoma 10.3 s against 9.9 s;
    /// rolling walks and quasi-static clips 0 and 0 in both physics; the `ci-balance` suite
    /// at 12 rollouts per cell upright 215 against 213 of 240 (successes 91 against 90).
    /// The legs lag a fast reference more (`ci-balance` joint error up by a tenth in some
    /// cells).
    pub ik_max_leg_step_rad: f64,
    /// ZMP feedback gain: the desired ZMP is the planned one plus `k_zmp (ξ − ξ_ref)`; above 1
    /// the ZMP alone pushes the DCM back to the plan; below 1 the CoM command's DCM feedback
    /// (`k_dcm`) does the rest (with the look-ahead plan, 0.8: 9 of 31 held-out synthesized
    /// walks fall, 1.3: 22). Measured again with the planted-sole anchor, the double-support
    /// plan margin and the leg step limit (`bench-trackers`, balance; 0.5 against 0.8):
    /// upright synthesized walks 9 of 81 fall against 14 (0.3: 13, 0.4: 9, 0.6: 12, 1.2: 18;
    /// fast physics 15 against 13), held out (seeds 7, 8) 9 of 59 against 11 (fast physics 9
    /// against 13); rolling walks and quasi-static clips 0 and 0 in both physics; but
    /// g1_moves, first 12 s, 43 of 59 against 42 (clip time played 396 s against 402 s), the
    /// 11 clips that fall at a quarter speed 9 against 8 (309 s against 355 s), holosoma
    /// 10.0 s against 10.3 s. The walks' gain comes from double support (0.8 in single
    /// support and 0.5 in double: walks 12; the reverse: 14).
    pub k_zmp: f64,
    /// The desired ZMP and every sole's centre of pressure stay this far (m) inside the
    /// sole's contact rectangle ([`SOLE_HALF_LENGTH_M`] x [`SOLE_HALF_WIDTH_M`]).
    pub cop_margin_m: f64,
    /// Time constant (s) of the filter on the reference CoM velocity and acceleration.
    pub ref_filter_s: f64,
    /// Foot force difference control gain (m per N·s).
    pub k_force: f64,
    /// Time constant (s) with which the sole height offset decays.
    pub force_decay_s: f64,
    /// Largest sole height offset (m).
    pub max_force_dz_m: f64,
    /// Proportional gains of a swing leg, as a fraction of the actuator table's.
    pub swing_gain_scale: f64,
    /// Derivative gains of a swing leg, as a fraction of the actuator table's (full damping
    /// with half stiffness: a swing foot at half damping overshot its landing spot by up to
    /// 10 cm).
    pub swing_damping_scale: f64,
    /// How far ahead (s) the CoM planner looks along the reference when the caller shows
    /// it ([`Tracker::look_ahead`]); 0 turns the planner off.
    pub look_ahead_s: f64,
    /// Spacing (s) of the look-ahead samples.
    pub look_ahead_spacing_s: f64,
    /// The planned ZMP stays this far (m) inside the contact rectangle of a sole standing
    /// alone.
    pub plan_margin_m: f64,
    /// The planned ZMP stays this far (m) inside the support of two stance soles (the hull
    /// of their contact rectangles, each shrunk by this; from [`SOLE_HALF_WIDTH_M`] on, a
    /// sole's rectangle is its centre line). Retargeted poses lean the CoM to within a
    /// centimetre or two of the toes, and a plan that follows them there leaves the ZMP
    /// feedback no room (B_LongKarate at a quarter speed tipped forward over both toes in
    /// double support, its commanded centres of pressure at the toe edge, the CoM 1 cm from
    /// the plan). Measured (`bench-trackers`, balance; 0.045 against 0.015, the single-sole
    /// margin): g1_moves, first 12 s, 44 of 59 fall against 47 (clip time played 364 s
    /// against 345 s); upright synthesized walks 18 of 81 against 20 (fast physics 16
    /// against 24; held out, seeds 7 and 8, 10 of 59 against 22); rolling walks and
    /// quasi-static clips 0 and 0 in both; the 3 holosoma clips, which all still fall, stand
    /// 10.3 s together against 7.8 s; the `ci-balance` suite at 12 rollouts per cell upright
    /// 205 against 202 of 240 (successes 91 and 91; `loco_pnp`'s `wbumi` cell 9 against 7
    /// of 12). The same margin on a single sole as well (its rectangle then its centre line)
    /// does about as well on g1_moves (43 of 59) but worse on walks (25 of 81); on a single
    /// sole alone it does nothing (48 of 59).
    pub plan_margin_double_m: f64,
    /// A sole the reference lifts while it still carries more than this share of the
    /// weight (at its last planted tick) is let go over `lift_blend_s` instead of at once.
    /// A walk's step lifts an unloaded foot and is left alone.
    pub lift_load_share: f64,
    /// Time constant (s) of a loaded sole's lift-off (see `lift_load_share`; 0 lets every
    /// sole go at once): its last contribution to the anchor is kept with a weight that
    /// decays from its load share, and its swing target starts where it was held, the
    /// offset to where the anchored reference puts it decaying. Without it, the lift tick
    /// moved the anchor by up to 8 cm and the swing target by up to 15 cm (M_Move19 at a
    /// quarter speed: the lifting sole carried 0.47 of the weight; the IK rolled its floating
    /// base 0.14-0.24 rad to reach the new target and the stance leg's command left its sole
    /// 4-8 cm above the floor). Measured (`bench-trackers`, balance; 0.2 against 0): g1_moves
    /// 43 of 59 fall within 12 s against 44 (clip time played 388 s against 364 s; in full
    /// 56 and 56, 491 s against 447 s); the 11 that fall at a quarter speed on a feasible
    /// reference 8 against 9 (M_Move19 28.4 s against 8.9 s); upright synthesized walks 18
    /// and 18 of 81 (fast physics 15 against 16; held out 10 and 10 of 59), rolling walks
    /// and quasi-static clips 0 and 0 in both physics; holosoma 9.9 s against 10.3 s; the
    /// `ci-balance` suite at 12 rollouts per cell upright 213 against 205 of 240 (successes
    /// 90 against 91). For every lift, loaded or not, it made walks fall more.
    pub lift_blend_s: f64,
    /// TSID only ([`super::tsid`]): friction coefficient of the contact forces' linearized
    /// cones (the simulated ground's is 1.0).
    pub tsid_friction: f64,
    /// TSID: damping (1/s) of a planted sole corner's velocity in its contact task.
    pub tsid_contact_damping: f64,
    /// TSID: the contact forces act at the corners of the sole's contact rectangle scaled
    /// by this about its centre (below 1: the centre of pressure kept off the edges, which
    /// the soles' collision spheres cannot press on without tipping).
    pub tsid_sole_scale: f64,
    /// TSID: weight of the root's rows of the equations of motion.
    pub tsid_dynamics_weight: f64,
    /// TSID: weight of the planted soles' no-acceleration task.
    pub tsid_contact_weight: f64,
    /// TSID: weight of the horizontal CoM acceleration task.
    pub tsid_com_weight: f64,
    /// TSID: weight of the vertical CoM damping task.
    pub tsid_com_z_weight: f64,
    /// TSID: damping (1/s) of the CoM's vertical velocity.
    pub tsid_com_z_damping: f64,
    /// TSID: the most (m/s²) a swing sole's PD law may ask (its rotation: this over the
    /// sole's half length, rad/s²).
    pub tsid_swing_max_acc: f64,
    /// TSID: DCM feedback gain of the desired ZMP, `p = p_ref + k (ξ − ξ_ref)` (above 1
    /// the DCM error decays).
    pub tsid_k_zmp: f64,
    /// TSID: stiffness (1/s²) of the pelvis height and orientation tasks (critically
    /// damped, as every TSID PD law).
    pub tsid_pelvis_kp: f64,
    /// TSID: weight of the pelvis orientation task.
    pub tsid_pelvis_weight: f64,
    /// TSID: weight of the pelvis height task (low: a retargeted reference's pelvis often
    /// sits higher than the legs reach with both soles flat).
    pub tsid_height_weight: f64,
    /// TSID: stiffness (1/s²) of the swing soles' pose tasks.
    pub tsid_swing_kp: f64,
    /// TSID: weight of the swing soles' pose tasks.
    pub tsid_swing_weight: f64,
    /// TSID: stiffness (1/s²) of the joint posture task.
    pub tsid_posture_kp: f64,
    /// TSID: weight of the upper body's posture task.
    pub tsid_posture_weight: f64,
    /// TSID: weight of the legs' posture task.
    pub tsid_leg_posture_weight: f64,
    /// TSID: scale of the inner PD gains around the solved motion.
    pub tsid_pd_scale: f64,
    /// TSID: how far ahead (in control ticks) the inner PD's targets sit on the solved
    /// motion.
    pub tsid_lead: f64,
}

/// Half length (m) of the G1 sole's contact rectangle about the sole frame (x, forward).
pub const SOLE_HALF_LENGTH_M: f64 = 0.085;
/// Half width (m) of the G1 sole's contact rectangle about the sole frame (y).
pub const SOLE_HALF_WIDTH_M: f64 = 0.025;

impl Default for BalanceGains {
    fn default() -> Self {
        Self {
            k_dcm: 0.5,
            max_com_shift_m: 0.05,
            k_tilt: 0.5,
            max_tilt_rad: 0.2,
            contact_height_m: 0.05,
            contact_speed_m_s: 0.2,
            contact_lift_m: 0.015,
            contact_slide_m: 0.005,
            contact_slide_share: 0.25,
            touchdown_height_m: 0.01,
            touchdown_force_n: 20.0,
            replant_m: 0.005,
            replant_yaw_rad: 0.01,
            ik_iterations: 2,
            ik_max_leg_step_rad: 0.05,
            k_zmp: 0.5,
            cop_margin_m: 0.005,
            ref_filter_s: 0.05,
            k_force: 1e-3,
            force_decay_s: 0.5,
            max_force_dz_m: 0.03,
            swing_gain_scale: 0.5,
            swing_damping_scale: 1.0,
            look_ahead_s: 1.6,
            look_ahead_spacing_s: 0.05,
            plan_margin_m: 0.015,
            plan_margin_double_m: 0.045,
            lift_load_share: 0.1,
            lift_blend_s: 0.2,
            tsid_friction: 0.6,
            tsid_contact_damping: 10.0,
            tsid_sole_scale: 0.75,
            tsid_dynamics_weight: 1e4,
            tsid_contact_weight: 1e4,
            tsid_com_weight: 10.0,
            tsid_com_z_weight: 10.0,
            tsid_com_z_damping: 10.0,
            tsid_swing_max_acc: 20.0,
            tsid_k_zmp: 2.0,
            tsid_pelvis_kp: 100.0,
            tsid_pelvis_weight: 10.0,
            tsid_height_weight: 1.0,
            tsid_swing_kp: 400.0,
            tsid_swing_weight: 10.0,
            tsid_posture_kp: 100.0,
            tsid_posture_weight: 1.0,
            tsid_leg_posture_weight: 1e-3,
            tsid_pd_scale: 1.0,
            tsid_lead: 0.5,
        }
    }
}

impl BalanceGains {
    /// Checks that every gain is a finite, non-negative number and that the offset decay
    /// time `force_decay_s` and the IK step `ik_max_leg_step_rad` are positive; the error
    /// is (field, what is wrong).
    pub fn check(&self) -> Result<(), (String, String)> {
        let fields = match serde_json::to_value(self) {
            Ok(serde_json::Value::Object(m)) => m,
            _ => return Err(("*".into(), "gains do not serialize".into())),
        };
        for (name, value) in fields {
            // a non-finite float serializes as null
            let v = value.as_f64().unwrap_or(f64::NAN);
            if !(v.is_finite() && v >= 0.0) {
                let got = if value.is_null() {
                    "a non-finite number".to_string()
                } else {
                    value.to_string()
                };
                return Err((name, format!("must be finite and non-negative, got {got}")));
            }
        }
        for (name, value) in [
            ("force_decay_s", self.force_decay_s),
            ("ik_max_leg_step_rad", self.ik_max_leg_step_rad),
        ] {
            if value <= 0.0 {
                return Err((name.into(), format!("must be positive, got {value}")));
            }
        }
        Ok(())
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

/// The desired ZMP of one sample of the CoM plan: the reference CoM's ground projection
/// `com` kept inside the support of the stance soles, [`BalanceGains::plan_margin_m`] inside
/// a sole standing alone and [`BalanceGains::plan_margin_double_m`] inside two.
fn plan_zmp(com: Vector2<f64>, stance: &[Isometry3<f64>], g: &BalanceGains) -> Vector2<f64> {
    let margin = if stance.len() >= 2 {
        g.plan_margin_double_m
    } else {
        g.plan_margin_m
    };
    support_zmp(com, stance, margin)
}

/// `p` moved into the sole's contact rectangle (shrunk by `margin`), world x/y.
fn clamp_to_sole(sole: &Isometry3<f64>, p: Vector2<f64>, margin: f64) -> Vector2<f64> {
    let local =
        sole.inverse_transform_point(&nalgebra::Point3::new(p.x, p.y, sole.translation.vector.z));
    let hx = (SOLE_HALF_LENGTH_M - margin).max(0.0);
    let hy = (SOLE_HALF_WIDTH_M - margin).max(0.0);
    let w = sole.transform_point(&nalgebra::Point3::new(
        local.x.clamp(-hx, hx),
        local.y.clamp(-hy, hy),
        0.0,
    ));
    Vector2::new(w.x, w.y)
}

/// Where `p` projects on the segment from `c0` to `c1`: 0 at `c0`, 1 at `c1`, clamped to
/// the segment; 0.5 when the two points coincide.
fn segment_fraction(c0: Vector2<f64>, c1: Vector2<f64>, p: Vector2<f64>) -> f64 {
    let d = c1 - c0;
    if d.norm_squared() > 1e-9 {
        ((p - c0).dot(&d) / d.norm_squared()).clamp(0.0, 1.0)
    } else {
        0.5
    }
}

/// Splits the weight between the stance soles for a desired ZMP `zmp`: two soles share it
/// by where `zmp` projects on the segment between them (each sole's centre of pressure
/// takes the rest of the offset, inside its rectangle); one sole carries all of it with
/// its centre of pressure at `zmp`, clamped to the sole.
pub fn distribute_zmp(
    soles: &[(usize, Isometry3<f64>)],
    zmp: Vector2<f64>,
    margin: f64,
) -> Vec<SoleLoad> {
    match soles {
        [(link, pose)] => vec![SoleLoad {
            link: *link,
            share: 1.0,
            cop: clamp_to_sole(pose, zmp, margin),
        }],
        [(l0, p0), (l1, p1)] => {
            let c0 = p0.translation.vector.xy();
            let c1 = p1.translation.vector.xy();
            let d = c1 - c0;
            let s = segment_fraction(c0, c1, zmp);
            let rest = zmp - (c0 + d * s);
            vec![
                SoleLoad {
                    link: *l0,
                    share: 1.0 - s,
                    cop: clamp_to_sole(p0, c0 + rest, margin),
                },
                SoleLoad {
                    link: *l1,
                    share: s,
                    cop: clamp_to_sole(p1, c1 + rest, margin),
                },
            ]
        }
        _ => Vec::new(),
    }
}

/// The corners of a sole's contact rectangle ([`SOLE_HALF_LENGTH_M`] x
/// [`SOLE_HALF_WIDTH_M`], each half shrunk by `margin`), in the frame of `sole`'s parent.
pub(crate) fn sole_corners(sole: &Isometry3<f64>, margin: f64) -> [nalgebra::Point3<f64>; 4] {
    let hx = (SOLE_HALF_LENGTH_M - margin).max(0.0);
    let hy = (SOLE_HALF_WIDTH_M - margin).max(0.0);
    [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)]
        .map(|(x, y)| sole.transform_point(&nalgebra::Point3::new(x, y, 0.0)))
}

/// The height (m) of the lowest of a sole's contact-rectangle corners.
fn lowest_corner_z(corners: &[nalgebra::Point3<f64>; 4]) -> f64 {
    corners.iter().map(|c| c.z).fold(f64::INFINITY, f64::min)
}

/// Which reference soles are in stance: a sole comes into stance when it is below
/// [`BalanceGains::contact_height_m`] and slower than [`BalanceGains::contact_speed_m_s`],
/// and leaves it when it rises above that height, once it has risen
/// [`BalanceGains::contact_lift_m`] above the height at which its stance began (its lowest
/// corner's), or once every corner has slid [`BalanceGains::contact_slide_m`] from where it
/// was then while it carries less than [`BalanceGains::contact_slide_share`] of the
/// reference's weight; a sole that left stance comes back only below that band. The last
/// stance sole stays in stance while it is low: a standing foot that wobbles or slides a
/// few millimetres in the clip (the synthesized walks' do) is not a flight phase, and a
/// tick without a stance sole plays the bare reference with plain PD (a kick to the swing
/// leg) and forgets where the soles were planted.
#[derive(Debug, Clone, Default)]
struct StanceDetector {
    /// The height (m) of each sole's lowest corner in the reference when its stance began;
    /// none in swing.
    began: [Option<f64>; 2],
    /// Where each stance sole's corners were (x, y) when its stance began.
    began_corners: [[Vector2<f64>; 4]; 2],
    /// The same height of each swinging sole's last stance.
    floor: [Option<f64>; 2],
}

impl StanceDetector {
    /// Takes the reference soles' poses and speeds of this tick; which are in stance.
    fn update(
        &mut self,
        soles: &[Isometry3<f64>; 2],
        speed: [f64; 2],
        com: Vector2<f64>,
        g: &BalanceGains,
    ) -> [bool; 2] {
        let was = self.began;
        // the reference's weight share of each sole: by where its CoM projects between the
        // two stance soles; a sole standing alone carries all of it
        let share = |s: usize| -> f64 {
            if was[1 - s].is_none() {
                return 1.0;
            }
            1.0 - segment_fraction(
                soles[s].translation.vector.xy(),
                soles[1 - s].translation.vector.xy(),
                com,
            )
        };
        let z = soles.map(|p| p.translation.vector.z);
        // the lift is the lowest corner's: a foot that tips onto its toe or heel (the
        // retargeted box carry's squat raises a sole frame 2 cm so) still stands
        let corners = soles.map(|p| sole_corners(&p, 0.0));
        let low = corners.map(|c| lowest_corner_z(&c));
        for s in 0..2 {
            let low_enough = z[s] < g.contact_height_m;
            let below_band = |z0: f64| low[s] < z0 + g.contact_lift_m;
            let corners = corners[s].map(|c| c.coords.xy());
            // the least any corner has moved since the stance began: a sole that tips or
            // pivots about a corner has not slid
            let slid = || {
                share(s) < g.contact_slide_share
                    && (0..4)
                        .map(|k| (corners[k] - self.began_corners[s][k]).norm())
                        .fold(f64::INFINITY, f64::min)
                        >= g.contact_slide_m
            };
            self.began[s] = match was[s] {
                Some(z0) if low_enough && below_band(z0) && !slid() => Some(z0),
                Some(_) => None,
                None if low_enough
                    && speed[s] < g.contact_speed_m_s
                    && self.floor[s].map_or(true, below_band) =>
                {
                    self.began_corners[s] = corners;
                    Some(low[s])
                }
                None => None,
            };
        }
        if self.began == [None, None] {
            for s in 0..2 {
                if z[s] < g.contact_height_m {
                    self.began[s] = was[s];
                }
            }
        }
        for s in 0..2 {
            if let (Some(z0), None) = (was[s], self.began[s]) {
                self.floor[s] = Some(z0);
            }
        }
        self.began.map(|b| b.is_some())
    }
}

/// Filtered velocity and acceleration of the reference CoM. Differences of a reference
/// sampled at the control rate from 30 Hz frames are steps: both are low-passed.
#[derive(Debug, Clone, Default)]
struct RefComFilter {
    prev: Option<Vector3<f64>>,
    vel: Vector3<f64>,
    acc: Vector3<f64>,
}

impl RefComFilter {
    /// Takes the CoM of this tick (period `dt`, filter time constant `tau`).
    fn update(&mut self, com: &Vector3<f64>, dt: f64, tau: f64) {
        let raw_vel = self.prev.map_or(Vector3::zeros(), |p| (com - p) / dt);
        self.prev = Some(*com);
        let alpha = dt / (tau + dt);
        let prev_vel = self.vel;
        self.vel += (raw_vel - self.vel) * alpha;
        let raw_acc = (self.vel - prev_vel) / dt;
        self.acc += (raw_acc - self.acc) * alpha;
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
                feet: Default::default(),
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

    #[test]
    fn look_ahead_samples_are_reused_only_while_the_reference_is_unchanged() {
        // one tracker keeps its look-ahead samples from tick to tick, the other recomputes
        // them every tick: over a reference that moves (and is replaced halfway, as a
        // closed-loop merge does) both command the same, bit for bit
        let (model, table) = load_g1().unwrap();
        let stand = standing_configuration(&model, &table);
        let ls = model.dof_index("left_shoulder_pitch_joint").unwrap();
        let lh = model.dof_index("left_hip_roll_joint").unwrap();
        let reference_at = |t: f64, replaced: bool| {
            let mut c = stand.clone();
            c.q[ls] = -0.6 * (0.7 * t).sin();
            c.base.translation.vector.y += 0.03 * (1.3 * t).sin();
            if replaced {
                c.q[lh] += 0.05 * t;
            }
            Reference {
                config: c,
                qd: vec![0.0; model.ndof()],
            }
        };
        let mut cached = BalanceTracker::new(&model, &table, 0.02).unwrap();
        let mut fresh = BalanceTracker::new(&model, &table, 0.02).unwrap();
        let mut reused = 0;
        for k in 0..60 {
            let t = k as f64 * 0.02;
            let replaced = k >= 30;
            let m = MeasuredState {
                time: t,
                config: stand.clone(),
                base_lin_vel: Vector3::zeros(),
                base_ang_vel: Vector3::zeros(),
                qd: vec![0.0; model.ndof()],
                feet: Default::default(),
            };
            let before: Vec<f64> = cached.ahead.iter().map(|s| s.time).collect();
            cached.look_ahead(t, &|s| reference_at(s, replaced));
            reused += cached
                .ahead
                .iter()
                .filter(|s| before.contains(&s.time))
                .count();
            fresh.ahead.clear();
            fresh.look_ahead(t, &|s| reference_at(s, replaced));
            let r = reference_at(t, replaced);
            assert_eq!(cached.command(&r, &m), fresh.command(&r, &m), "tick {k}");
        }
        assert!(reused > 0, "the cache was never used");
    }

    /// The robot at rest in `config` at control tick `k` (50 Hz), its feet reading `forces`
    /// (N).
    fn at_rest(k: usize, config: Configuration, forces: [f64; 2]) -> MeasuredState {
        MeasuredState {
            time: k as f64 * 0.02,
            qd: vec![0.0; config.q.len()],
            config,
            base_lin_vel: Vector3::zeros(),
            base_ang_vel: Vector3::zeros(),
            feet: forces.map(|f| crate::control::FootContact {
                normal_force_n: f,
                cop: Vector3::zeros(),
            }),
        }
    }

    #[test]
    fn a_sole_that_skims_the_ground_is_not_planted_until_it_presses_on_it() {
        // both reference soles in stance and both measured soles at ground height; the left
        // foot reads the weight, the right none: only the left is a foothold, until the right
        // presses too. Without force readings at all, the height decides.
        let (model, table) = load_g1().unwrap();
        let cfg = standing_configuration(&model, &table);
        let r = Reference {
            config: cfg.clone(),
            qd: vec![0.0; model.ndof()],
        };
        let measured = |k: usize, forces: [f64; 2]| at_rest(k, cfg.clone(), forces);
        let planted = |tr: &BalanceTracker| tr.telemetry().map(|t| t.planted);
        let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
        tr.command(&r, &measured(0, [320.0, 0.0]));
        assert_eq!(planted(&tr), Some([true, false]));
        tr.command(&r, &measured(1, [320.0, 5.0]));
        assert_eq!(planted(&tr), Some([true, false]), "5 N is a skim");
        tr.command(&r, &measured(2, [200.0, 120.0]));
        assert_eq!(planted(&tr), Some([true, true]));
        let mut blind = BalanceTracker::new(&model, &table, 0.02).unwrap();
        blind.command(&r, &measured(0, [0.0, 0.0]));
        assert_eq!(planted(&blind), Some([true, true]));
    }

    #[test]
    fn a_stance_sole_that_slipped_is_held_where_it_now_stands() {
        // both soles planted; then the left foot turns 0.05 rad on the ground (its hip yaw
        // joint reads 0.05 more, the pelvis has not moved). Held at its old pose, the IK
        // would turn the foot back against the other, which friction does not allow;
        // planted again, the command keeps the feet's relative yaw (the pelvis turns with
        // the anchor, which averages the feet). A foot that turns while it reads no force
        // is lifting or tipping, not slipping: it is held
        let (model, table) = load_g1().unwrap();
        let stand = standing_configuration(&model, &table);
        let r = Reference {
            config: stand.clone(),
            qd: vec![0.0; model.ndof()],
        };
        let yaw = model.dof_index("left_hip_yaw_joint").unwrap();
        let other = model.dof_index("right_hip_yaw_joint").unwrap();
        let measured = |k: usize, turn: f64, forces: [f64; 2]| {
            let mut config = stand.clone();
            config.q[yaw] += turn;
            at_rest(k, config, forces)
        };
        let commanded_turn = |gains: BalanceGains, forces: [f64; 2]| {
            let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
            tr.gains = gains;
            for k in 0..5 {
                tr.command(&r, &measured(k, 0.0, [160.0, 160.0]));
            }
            let c = tr.command(&r, &measured(5, 0.05, forces));
            // the commanded yaw of the left foot relative to the right
            (c.q[yaw] - stand.q[yaw]) - (c.q[other] - stand.q[other])
        };
        let replanted = commanded_turn(BalanceGains::default(), [160.0, 160.0]);
        let held = commanded_turn(
            BalanceGains {
                replant_m: f64::INFINITY,
                replant_yaw_rad: f64::INFINITY,
                ..BalanceGains::default()
            },
            [160.0, 160.0],
        );
        let unloaded = commanded_turn(BalanceGains::default(), [0.0, 320.0]);
        assert!((replanted - 0.05).abs() < 0.01, "replanted: {replanted}");
        assert!(held.abs() < 0.02, "held at the old pose: {held}");
        assert!(
            unloaded.abs() < 0.02,
            "a foot off the ground is held: {unloaded}"
        );
    }

    /// `stand` with the right foot lifted 11 cm (hip pitch −0.5 rad, knee +1 rad).
    fn right_foot_lifted(model: &RobotModel, stand: &Configuration) -> Configuration {
        let mut lifted = stand.clone();
        for (joint, delta) in [("right_hip_pitch_joint", -0.5), ("right_knee_joint", 1.0)] {
            lifted.q[model.dof_index(joint).unwrap()] += delta;
        }
        lifted
    }

    #[test]
    fn the_telemetry_shows_where_each_sole_was_sent_and_where_the_ik_put_it() {
        // standing on both feet, the reference lifts the right foot: the left is planted and
        // held where it stands, the right is sent where the reference puts it (the anchor is
        // the identity: the reference's left sole is the measured one), and the IK reaches
        // both
        let (model, table) = load_g1().unwrap();
        let stand = standing_configuration(&model, &table);
        let lifted = right_foot_lifted(&model, &stand);
        let fk_ref = model.forward_kinematics(&lifted);
        let fk_stand = model.forward_kinematics(&stand);
        let sole = |fk: &crate::robot::LinkPoses, name: &str| {
            fk.poses[model.link_index(name).unwrap()].translation.vector
        };
        let right_ref = sole(&fk_ref, g1_frames::RIGHT_SOLE);
        // planted flat on the ground (z = 0) under the measured sole
        let left_stand = sole(&fk_stand, g1_frames::LEFT_SOLE).xy().push(0.0);
        assert!(
            right_ref.z > 0.06,
            "the reference lifts the foot: {right_ref}"
        );
        let r = Reference {
            config: lifted,
            qd: vec![0.0; model.ndof()],
        };
        let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
        // (the reference's 11 cm lift, all at once, takes the IK a number of ticks: it moves
        // a leg joint at most ik_max_leg_step_rad per iteration, and at most two iterations
        // more than ik_iterations a tick)
        let most = (tr.gains.ik_iterations + 2) as f64 * tr.gains.ik_max_leg_step_rad;
        let mut prev: Option<Vec<f64>> = None;
        for k in 0..30 {
            let c = tr.command(&r, &at_rest(k, stand.clone(), [320.0, 0.0]));
            if let Some(p) = prev {
                for &d in tr.leg_dofs.iter().flatten() {
                    let (a, b) = (c.q[d], p[d]);
                    assert!(
                        (a - b).abs() <= most + 1e-9,
                        "tick {k}, joint {d}: {b} -> {a}"
                    );
                }
            }
            prev = Some(c.q);
        }
        let t = tr.telemetry().unwrap();
        assert_eq!(t.planted, [true, false]);
        let dist = |a: [f64; 3], b: &Vector3<f64>| (Vector3::from(a) - b).norm();
        assert!(
            dist(t.sole_targets[0], &left_stand) < 1e-9,
            "{:?}",
            t.sole_targets[0]
        );
        assert!(
            dist(t.sole_targets[1], &right_ref) < 1e-9,
            "{:?}",
            t.sole_targets[1]
        );
        let solved = t.sole_solved.expect("the IK solved");
        // the solved soles are where the joint targets put them on the solved pelvis
        let [p, rpy] = t.pelvis_solved.expect("the IK solved");
        let on_solved = model.forward_kinematics(&Configuration {
            base: Isometry3::from_parts(
                Vector3::from(p).into(),
                UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
            ),
            q: prev.expect("commanded"),
        });
        for (s, name) in [g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE]
            .iter()
            .enumerate()
        {
            assert!(
                dist(solved[s], &sole(&on_solved, name)) < 1e-9,
                "{name}: {:?}",
                solved[s]
            );
        }
        assert!(dist(solved[0], &left_stand) < 1e-4, "{:?}", solved[0]);
        assert!(
            dist(solved[1], &right_ref) < 1e-4,
            "{:?} vs {right_ref}",
            solved[1]
        );
    }

    /// A sole pose at height `z` (m), pitched `pitch` (rad) about its toe edge's line.
    fn sole_at(z: f64, pitch: f64) -> Isometry3<f64> {
        let toe = Vector3::new(SOLE_HALF_LENGTH_M, 0.0, 0.0);
        let r = UnitQuaternion::from_euler_angles(0.0, pitch, 0.0);
        // the toe edge stays at height z: the origin is where the turned toe vector ends
        let origin = Vector3::new(0.0, 0.0, z) + toe - r * toe;
        Isometry3::from_parts(origin.into(), r)
    }

    #[test]
    fn a_sole_leaves_stance_when_it_lifts_however_slowly_but_not_when_it_tips() {
        let g = BalanceGains::default();
        // the left sole rises flat at 0.05 m/s (below the 0.2 m/s speed rule) and comes down
        // again; the right stands
        let mut d = StanceDetector::default();
        let mut left = Vec::new();
        for k in 0..60 {
            let z = 0.001 * (if k < 30 { k } else { 60 - k }) as f64;
            left.push((
                z,
                d.update(
                    &[sole_at(z, 0.0), sole_at(0.0, 0.0)],
                    [0.05, 0.0],
                    Vector2::zeros(),
                    &g,
                ),
            ));
        }
        let off = left
            .iter()
            .position(|(_, s)| !s[0])
            .expect("the lift leaves stance");
        let back = off
            + left[off..]
                .iter()
                .position(|(_, s)| s[0])
                .expect("and comes back");
        assert!(
            (left[off].0 - g.contact_lift_m).abs() < 1.5e-3 && left[off].0 < g.contact_height_m,
            "left stance at {} m",
            left[off].0
        );
        assert!(
            left[back].0 < g.contact_lift_m,
            "came back at {} m",
            left[back].0
        );
        assert!(left.iter().all(|(_, s)| s[1]), "the right stood throughout");
        // the left sole tips onto its toe (heel up to 0.3 rad: its frame 2.5 cm up), slowly:
        // it stands
        let mut d = StanceDetector::default();
        for k in 0..30 {
            let tipped = sole_at(0.0, 0.01 * k as f64);
            let s = d.update(
                &[tipped, sole_at(0.0, 0.0)],
                [0.04, 0.0],
                Vector2::zeros(),
                &g,
            );
            assert!(
                s[0],
                "tipped {} rad: frame at {} m",
                0.01 * k as f64,
                tipped.translation.z
            );
        }
        assert!(sole_at(0.0, 0.29).translation.z > g.contact_lift_m);
    }

    #[test]
    fn the_last_standing_sole_stays_in_stance_through_a_wobble_but_not_in_flight() {
        let g = BalanceGains::default();
        let (up, down) = (sole_at(0.1, 0.0), sole_at(0.0, 0.0));
        let slid = sole_pose(0.006, 0.0, 0.0);
        // single support: the standing sole slides 6 mm in the reference for a tick (as a
        // synthesized walk's standing foot does) and comes back
        let c = Vector2::zeros();
        let mut d = StanceDetector::default();
        assert_eq!(d.update(&[down, up], [0.0, 0.5], c, &g), [true, false]);
        assert_eq!(d.update(&[slid, up], [0.3, 0.5], c, &g), [true, false]);
        assert_eq!(d.update(&[down, up], [0.3, 0.5], c, &g), [true, false]);
        // with the other sole standing and carrying the weight, the sliding one leaves
        // stance (and is back once slow)
        let right = sole_pose(0.0, -0.2, 0.0);
        let on_right = Vector2::new(0.0, -0.2);
        let mut d = StanceDetector::default();
        d.update(&[down, right], [0.0, 0.0], on_right, &g);
        assert_eq!(
            d.update(&[slid, right], [0.3, 0.0], on_right, &g),
            [false, true]
        );
        assert_eq!(
            d.update(&[slid, right], [0.0, 0.0], on_right, &g),
            [true, true]
        );
        // both soles off the ground: a flight phase, no stance
        let mut d = StanceDetector::default();
        d.update(&[down, up], [0.0, 0.5], c, &g);
        assert_eq!(d.update(&[up, up], [0.5, 0.5], c, &g), [false, false]);
    }

    #[test]
    fn a_stance_sole_leaves_when_it_slides_or_spins_not_when_it_jitters_or_pivots() {
        let g = BalanceGains::default();
        let still = sole_pose(0.0, -0.2, 0.0);
        // the weight on the still sole: the moving one carries none of it
        let on_still = Vector2::new(0.0, -0.2);
        let run_with = |path: &dyn Fn(usize) -> Isometry3<f64>, speed: f64, com: Vector2<f64>| {
            let mut d = StanceDetector::default();
            d.update(&[path(0), still], [0.0, 0.0], com, &g);
            (1..50).find(|&k| !d.update(&[path(k), still], [speed, 0.0], com, &g)[0])
        };
        let run =
            |path: &dyn Fn(usize) -> Isometry3<f64>, speed: f64| run_with(path, speed, on_still);
        // the generator's jitter: ±4 mm from tick to tick (0.4 m/s, twice the speed that
        // brings a sole into stance), not adding up: it stands
        let jitter = |k: usize| sole_pose(if k % 2 == 1 { 0.004 } else { 0.0 }, 0.0, 0.0);
        assert_eq!(run(&jitter, 0.4), None);
        // a slow slide (1 mm a tick, 0.05 m/s) leaves once it has gone 5 mm
        let slide = |k: usize| sole_pose(0.001 * k as f64, 0.0, 0.0);
        let off = run(&slide, 0.05).expect("the slide leaves stance");
        assert!(
            (0.001 * off as f64 - g.contact_slide_m).abs() < 1.5e-3,
            "{off}"
        );
        // a spin about the sole's centre moves every corner: it leaves
        let spin = |k: usize| sole_pose(0.0, 0.0, 0.01 * k as f64);
        assert!(run(&spin, 0.05).is_some());
        // a sole that carries weight in the reference (here 3/4 of it: the CoM a quarter of
        // the way to the still sole) slides or spins in place: it stands (a dancer's twist)
        let loaded = Vector2::new(0.0, -0.05);
        assert_eq!(run_with(&slide, 0.05, loaded), None);
        assert_eq!(run_with(&spin, 0.05, loaded), None);
        // ... and leaves once the weight has passed to the other sole
        let light = Vector2::new(0.0, -0.16);
        assert!(run_with(&slide, 0.05, light).is_some());
        // a pivot about the heel's outer corner keeps that corner: it stands
        let heel = Vector3::new(-SOLE_HALF_LENGTH_M, -SOLE_HALF_WIDTH_M, 0.0);
        let pivot = |k: usize| {
            let r = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01 * k as f64);
            Isometry3::from_parts((heel - r * heel).into(), r)
        };
        assert_eq!(run(&pivot, 0.05), None);
    }

    #[test]
    fn a_wobble_of_the_standing_foot_is_balanced_not_played_with_plain_pd() {
        // the reference stands on its left foot, the right lifted; for one tick its standing
        // sole moves 6 mm (0.3 m/s). That tick is a balancing tick (its telemetry is written)
        // with the left foot still planted, not the plain-PD fallback of a tick without a
        // stance sole, which commands the bare reference
        let (model, table) = load_g1().unwrap();
        let stand = standing_configuration(&model, &table);
        let lifted = right_foot_lifted(&model, &stand);
        let reference = |dx: f64| {
            let mut config = lifted.clone();
            config.base.translation.vector.x += dx;
            Reference {
                config,
                qd: vec![0.0; model.ndof()],
            }
        };
        let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
        for k in 0..3 {
            tr.command(&reference(0.0), &at_rest(k, stand.clone(), [320.0, 0.0]));
        }
        let wobble = reference(0.006);
        let c = tr.command(&wobble, &at_rest(3, stand.clone(), [320.0, 0.0]));
        let t = tr.telemetry().unwrap();
        assert!(
            (t.time - 0.06).abs() < 1e-9,
            "telemetry of tick {}",
            t.time / 0.02
        );
        assert_eq!((t.stance, t.planted), ([true, false], [true, false]));
        assert_ne!(c.q, wobble.config.q, "the bare reference");
        // the reference in the air (both soles 10 cm up): no stance, plain PD on it
        let mut flying = lifted.clone();
        flying.base.translation.vector.z += 0.1;
        let flying = Reference {
            config: flying,
            qd: vec![0.0; model.ndof()],
        };
        let c = tr.command(&flying, &at_rest(4, stand.clone(), [320.0, 0.0]));
        assert_eq!(c.q, flying.config.q);
        assert!((tr.telemetry().unwrap().time - 0.06).abs() < 1e-9);
    }

    #[test]
    fn a_loaded_sole_is_let_go_smoothly_and_an_unloaded_one_at_once() {
        // the reference stands on both feet, the measured right foot turned 0.1 rad on the
        // ground, so the two soles' parts in the anchor differ by that turn; after half a
        // second, the weight shared about evenly, the reference lifts its right foot 11 cm in
        // one tick. Let go at once, the anchor jumps to the left sole's and the right sole's
        // target to the reference's, 11 cm up; let go over lift_blend_s (0.2 s), both move
        // about a tenth of the way at the lift tick and all of it within a second. A sole
        // that carried less than lift_load_share is let go at once
        let (model, table) = load_g1().unwrap();
        let stand = standing_configuration(&model, &table);
        let lifted = right_foot_lifted(&model, &stand);
        let mut turned = stand.clone();
        turned.q[model.dof_index("right_hip_yaw_joint").unwrap()] += 0.1;
        let reference = |config: &Configuration| Reference {
            config: config.clone(),
            qd: vec![0.0; model.ndof()],
        };
        let anchor_yaw = |tr: &BalanceTracker| tr.anchor.rotation.euler_angles().2;
        let right_target =
            |tr: &BalanceTracker| Vector3::from(tr.telemetry().unwrap().sole_targets[1]);
        // (anchor yaw, right sole target) before the lift, at the lift tick, a second later
        let run = |gains: BalanceGains| {
            let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
            tr.gains = gains;
            for k in 0..25 {
                tr.command(
                    &reference(&stand),
                    &at_rest(k, turned.clone(), [160.0, 160.0]),
                );
            }
            let mut seen = vec![(anchor_yaw(&tr), right_target(&tr))];
            for k in 25..76 {
                tr.command(
                    &reference(&lifted),
                    &at_rest(k, turned.clone(), [320.0, 0.0]),
                );
                if k == 25 || k == 75 {
                    seen.push((anchor_yaw(&tr), right_target(&tr)));
                }
            }
            seen
        };
        let smooth = run(BalanceGains::default());
        let at_once = run(BalanceGains {
            lift_blend_s: 0.0,
            ..BalanceGains::default()
        });
        let unloaded = run(BalanceGains {
            lift_load_share: 0.6,
            ..BalanceGains::default()
        });
        let (yaw_before, held) = smooth[0];
        assert!(
            (0.03..0.07).contains(&yaw_before),
            "anchor yaw {yaw_before}"
        );
        assert_eq!(at_once[0], smooth[0]);
        // let go at once: the left sole's anchor (the reference's left sole is the measured
        // one) and the reference's lifted sole
        let (yaw, target) = at_once[1];
        assert!(yaw.abs() < 1e-3, "anchor yaw at once {yaw}");
        assert!(target.z > 0.1 && held.z.abs() < 0.01, "{target} {held}");
        // let go smoothly
        let (yaw, target) = smooth[1];
        assert!(
            (yaw - yaw_before).abs() < 0.15 * yaw_before,
            "anchor yaw at the lift {yaw}"
        );
        assert!(
            (target - held).norm() < 0.02,
            "swing target at the lift {target} from {held}"
        );
        let (yaw, target) = smooth[2];
        assert!(yaw.abs() < 2e-3, "anchor yaw a second on {yaw}");
        assert!(
            (target - at_once[2].1).norm() < 2e-3,
            "swing target a second on {target}"
        );
        assert_eq!(unloaded, at_once);
    }

    #[test]
    fn a_gains_file_may_leave_gains_out_but_not_misspell_them() {
        let g: BalanceGains = toml::from_str("k_zmp = 1.1\nlook_ahead_s = 0.0\n").unwrap();
        let want = BalanceGains {
            k_zmp: 1.1,
            look_ahead_s: 0.0,
            ..BalanceGains::default()
        };
        assert_eq!(g, want);
        let e = toml::from_str::<BalanceGains>("k_zmpp = 1.1\n").unwrap_err();
        assert!(e.to_string().contains("k_zmpp"), "{e}");
        let e = toml::from_str::<BalanceGains>("k_zmp = \"high\"\n").unwrap_err();
        assert!(e.to_string().contains("k_zmp"), "{e}");
    }

    #[test]
    fn the_plan_keeps_its_zmp_further_inside_two_soles_than_inside_one() {
        // a CoM 10 cm ahead of the toes and 10 cm to the left of the left of two soles side
        // by side, with both soles down and with the left alone
        let (l, r) = (sole_pose(0.0, 0.1, 0.0), sole_pose(0.0, -0.1, 0.0));
        let com = Vector2::new(SOLE_HALF_LENGTH_M + 0.1, 0.2);
        let g = BalanceGains::default();
        assert!(g.plan_margin_double_m > g.plan_margin_m);
        let two = plan_zmp(com, &[l, r], &g);
        let one = plan_zmp(com, &[l], &g);
        assert!((two.x - (SOLE_HALF_LENGTH_M - g.plan_margin_double_m)).abs() < 1e-12);
        assert!((one.x - (SOLE_HALF_LENGTH_M - g.plan_margin_m)).abs() < 1e-12);
        // from the sole's half width on, a sole's rectangle is its centre line
        assert!((two.y - 0.1).abs() < 1e-12, "{two:?}");
        assert!((one.y - (0.1 + SOLE_HALF_WIDTH_M - g.plan_margin_m)).abs() < 1e-12);
    }

    fn sole_pose(x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
    }

    #[test]
    fn the_zmp_is_split_by_where_it_lies_between_the_soles() {
        let soles = [
            (1, sole_pose(0.0, 0.1, 0.0)),
            (2, sole_pose(0.0, -0.1, 0.0)),
        ];
        // a quarter of the way from the left sole: 3/4 of the weight on it
        let loads = distribute_zmp(&soles, Vector2::new(0.01, 0.05), 0.005);
        assert_eq!(loads.len(), 2);
        assert!((loads[0].share - 0.75).abs() < 1e-12 && (loads[1].share - 0.25).abs() < 1e-12);
        // the part of the ZMP off the segment goes into both centres of pressure
        assert!((loads[0].cop - Vector2::new(0.01, 0.1)).norm() < 1e-12);
        assert!((loads[1].cop - Vector2::new(0.01, -0.1)).norm() < 1e-12);
        // beyond a sole: all of the weight on it, its centre of pressure clamped to the sole
        let loads = distribute_zmp(&soles, Vector2::new(0.3, 0.2), 0.005);
        assert_eq!(loads[0].share, 1.0);
        assert!((loads[0].cop.x - (SOLE_HALF_LENGTH_M - 0.005)).abs() < 1e-12);
        assert!((loads[0].cop.y - (0.1 + SOLE_HALF_WIDTH_M - 0.005)).abs() < 1e-12);
        // one sole, turned 90 degrees: the clamp follows the sole's axes
        let one = [(1, sole_pose(0.5, 0.0, std::f64::consts::FRAC_PI_2))];
        let loads = distribute_zmp(&one, Vector2::new(0.6, 0.2), 0.0);
        assert_eq!(loads[0].share, 1.0);
        assert!((loads[0].cop - Vector2::new(0.5 + SOLE_HALF_WIDTH_M, 0.085)).norm() < 1e-9);
        assert!(distribute_zmp(&[], Vector2::zeros(), 0.0).is_empty());
    }

    #[test]
    fn prescribed_sole_loads_put_the_weight_on_the_loaded_leg() {
        use crate::control::pd::{loaded_stance_torques, quasi_static_torques, SoleLoad};
        let (model, table) = load_g1().unwrap();
        let cfg = standing_configuration(&model, &table);
        let fk = model.forward_kinematics(&cfg);
        let com = model.center_of_mass(&fk).xy();
        let [l, r] =
            [g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE].map(|n| model.link_index(n).unwrap());
        let knee = |side: &str| model.dof_index(&format!("{side}_knee_joint")).unwrap();
        // everything on the left sole, at the CoM's ground projection
        let jc = model.com_jacobian(&fk);
        let tau = loaded_stance_torques(
            &model,
            &fk,
            &jc,
            &[SoleLoad {
                link: l,
                share: 1.0,
                cop: com,
            }],
            9.81,
        );
        let t_left = tau[knee("left")].abs();
        let t_right = tau[knee("right")].abs();
        assert!(
            t_left > 10.0 && t_right < 2.0,
            "loaded knee {t_left} N m, unloaded knee {t_right} N m"
        );
        // split evenly with the centres of pressure under the soles' line through the CoM:
        // the two legs carry mirror torques, as the minimum-norm split of the stance
        // feed-forward gives for this symmetric pose
        let half = |link: usize| {
            let p = fk.poses[link].translation.vector.xy();
            SoleLoad {
                link,
                share: 0.5,
                cop: Vector2::new(com.x, p.y),
            }
        };
        let even = loaded_stance_torques(&model, &fk, &jc, &[half(l), half(r)], 9.81);
        let qs = quasi_static_torques(&model, &cfg, &[l, r], 9.81).unwrap();
        for side in ["left", "right"] {
            let k = knee(side);
            assert!(
                (even[k] - qs[k]).abs() < 0.05 * qs[k].abs() + 0.2,
                "{side} knee: loaded {} vs minimum-norm {}",
                even[k],
                qs[k]
            );
        }
    }
}
