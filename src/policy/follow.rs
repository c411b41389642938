//! The locomotion policy following a whole-body reference (`--tracker loco-policy`): legs and
//! waist from the policy under a velocity command taken from the reference stream, arms
//! from the reference by PD.
//!
//! The command is the reference pelvis's planar velocity and yaw rate over the next
//! [`FollowGains::horizon_s`] of the stream (feed-forward), plus a gain times the reference
//! pelvis's planar position and yaw minus the measured ones (so drift does not accumulate),
//! expressed in the measured heading frame, clamped to the file's command ranges and set to
//! zero (the policy's standing mode) below a threshold. The position compared is the
//! reference pelvis averaged over the horizon and brought back to now by the feed-forward,
//! so the sideways sway of a walking reference (±0.15 m once per step for the IK's) is not
//! fed back. At the end of a walk (within [`FollowGains::arrive_window_s`] of the reference
//! last walking), while the robot is farther than [`FollowGains::arrive_m`] or
//! [`FollowGains::arrive_yaw_rad`] from it, a command below the threshold is raised to it,
//! so the policy steps the last centimetres instead of standing short; a reference that
//! never walks (a standing task) is never stepped to. The policy's own arm actions are
//! replaced by the reference's arm joints; its `actions` observation keeps the raw output, as
//! holosoma's code does.

use nalgebra::{Isometry3, Vector2};

use super::obs::yaw_of;
use super::{LocoPolicyTracker, OnnxPolicy, PolicyError, VelocityCommand};
use crate::interface::{JointCommand, MeasuredState, Reference, Tracker};
use crate::robot::RobotModel;

/// How the reference becomes a velocity command.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FollowGains {
    /// How far ahead the reference's velocity is averaged (s).
    pub horizon_s: f64,
    /// Position feedback (1/s): commanded velocity per metre of planar error.
    pub k_position: f64,
    /// Yaw feedback (1/s): commanded yaw rate per radian of error.
    pub k_yaw: f64,
    /// Below this planar speed (m/s) and yaw rate (rad/s) together the command is zero.
    pub deadband: f64,
    /// Planar distance (m) from the reference pelvis within which the robot has arrived.
    pub arrive_m: f64,
    /// Yaw (rad) from the reference pelvis within which the robot has arrived.
    pub arrive_yaw_rad: f64,
    /// How long after the reference last walked (its feed-forward at or above `deadband`)
    /// a robot short of it still steps there (s).
    pub arrive_window_s: f64,
    /// Arm gains: kp (N·m/rad) per arm joint, or the policy file's where `None`.
    pub arm_kp: Option<f64>,
    /// Arm damping (N·m·s/rad) with `arm_kp`.
    pub arm_kd: Option<f64>,
    /// Show the policy its arms at its own targets instead of where the reference holds
    /// them (out of its training distribution: with the measured arms, Loco-PnP's walk
    /// went backwards under a forward command).
    pub arms_observed_as_commanded: bool,
}

impl Default for FollowGains {
    fn default() -> Self {
        Self {
            horizon_s: 1.6,
            k_position: 1.0,
            k_yaw: 1.0,
            deadband: 0.1,
            arrive_m: 0.04,
            arrive_yaw_rad: 0.08,
            arrive_window_s: 3.0,
            arm_kp: Some(100.0),
            arm_kd: Some(2.0),
            arms_observed_as_commanded: true,
        }
    }
}

/// The command range of one axis: the file's `command_ranges` entry, else +-1.
fn range(policy: &OnnxPolicy, key: &str) -> (f64, f64) {
    policy
        .metadata
        .command_ranges
        .get(key)
        .copied()
        .unwrap_or((-1.0, 1.0))
}

/// The locomotion policy driven by a reference (see the module doc).
pub struct LocoFollowTracker {
    inner: LocoPolicyTracker,
    gains: FollowGains,
    /// Model dofs the reference drives by PD (shoulders, elbows, wrists).
    arm_dofs: Vec<usize>,
    ranges: [(f64, f64); 3],
    /// Feed-forward from the last look-ahead: world planar velocity and yaw rate.
    feed_forward: Option<(Vector2<f64>, f64)>,
    /// The reference pelvis to follow from the last look-ahead (planar pose, sway removed).
    target: Option<Isometry3<f64>>,
    last: VelocityCommand,
    arrived: bool,
    /// Time since the reference last walked (s; infinite before it first does).
    since_walked_s: f64,
    /// The control period, from the spacing of the look-aheads (s).
    last_look_ahead: Option<f64>,
}

impl LocoFollowTracker {
    /// Wraps the locomotion policy `policy` for `model`.
    pub fn new(
        policy: OnnxPolicy,
        model: &RobotModel,
        gains: FollowGains,
    ) -> Result<Self, PolicyError> {
        let ranges = [
            range(&policy, "lin_vel_x"),
            range(&policy, "lin_vel_y"),
            range(&policy, "ang_vel_yaw"),
        ];
        let mut inner = LocoPolicyTracker::new(policy, model)?;
        let arm_dofs: Vec<usize> = model
            .dof_joints
            .iter()
            .enumerate()
            .filter(|(_, &j)| {
                let n = &model.joints[j].name;
                n.contains("shoulder") || n.contains("elbow") || n.contains("wrist")
            })
            .map(|(d, _)| d)
            .collect();
        if gains.arms_observed_as_commanded {
            inner.observe_as_commanded(&arm_dofs);
        }
        Ok(Self {
            inner,
            gains,
            arm_dofs,
            ranges,
            feed_forward: None,
            target: None,
            last: VelocityCommand::default(),
            arrived: true,
            since_walked_s: f64::INFINITY,
            last_look_ahead: None,
        })
    }

    /// The velocity command of the last tick.
    pub fn last_command(&self) -> VelocityCommand {
        self.last
    }

    /// The planar reference pelvis the last look-ahead set to follow (sway removed).
    pub fn followed(&self) -> Option<Isometry3<f64>> {
        self.target
    }

    /// Whether the measured pelvis was, at the last tick, within [`FollowGains::arrive_m`]
    /// and [`FollowGains::arrive_yaw_rad`] of the reference pelvis it follows.
    pub fn arrived(&self) -> bool {
        self.arrived
    }

    /// The command for the measured pelvis `measured` following the reference pelvis
    /// `reference` (with the feed-forward of the last look-ahead), and whether it has
    /// arrived.
    pub fn velocity_command(
        &self,
        reference: &Isometry3<f64>,
        measured: &Isometry3<f64>,
    ) -> (VelocityCommand, bool) {
        let (v_ff, w_ff) = self.feed_forward.unwrap_or((Vector2::zeros(), 0.0));
        let e = reference.translation.vector.xy() - measured.translation.vector.xy();
        let yaw_m = yaw_of(&measured.rotation);
        let e_yaw = wrap(yaw_of(&reference.rotation) - yaw_m);
        let arrived = e.norm() < self.gains.arrive_m && e_yaw.abs() < self.gains.arrive_yaw_rad;
        let v = v_ff + self.gains.k_position * e;
        let w = w_ff + self.gains.k_yaw * e_yaw;
        let (s, c) = yaw_m.sin_cos();
        let (vx, vy) = (c * v.x + s * v.y, -s * v.x + c * v.y);
        let clamp = |x: f64, (lo, hi): (f64, f64)| x.clamp(lo, hi);
        let cmd = VelocityCommand {
            vx: clamp(vx, self.ranges[0]),
            vy: clamp(vy, self.ranges[1]),
            yaw_rate: clamp(w, self.ranges[2]),
        };
        let (planar, d) = (cmd.vx.hypot(cmd.vy), self.gains.deadband);
        if planar >= d || cmd.yaw_rate.abs() >= d {
            (cmd, arrived)
        } else if arrived || self.since_walked_s > self.gains.arrive_window_s {
            (VelocityCommand::default(), arrived)
        } else {
            // short of the reference: step there at the slowest speed the policy walks
            let lift = if planar > 1e-9 { d / planar } else { 0.0 };
            let turn = if e_yaw.abs() > self.gains.arrive_yaw_rad {
                d * e_yaw.signum()
            } else {
                cmd.yaw_rate
            };
            let (vx, vy) = if e.norm() >= self.gains.arrive_m {
                (cmd.vx * lift, cmd.vy * lift)
            } else {
                (cmd.vx, cmd.vy)
            };
            (
                VelocityCommand {
                    vx,
                    vy,
                    yaw_rate: turn,
                },
                false,
            )
        }
    }
}

fn wrap(a: f64) -> f64 {
    use std::f64::consts::PI;
    (a + PI).rem_euclid(2.0 * PI) - PI
}

impl Tracker for LocoFollowTracker {
    fn name(&self) -> &str {
        "loco-policy"
    }

    fn look_ahead(&mut self, now: f64, reference_at: &dyn Fn(f64) -> Reference) {
        let h = self.gains.horizon_s;
        let a = reference_at(now).config.base;
        let b = reference_at(now + h).config.base;
        let v = (b.translation.vector.xy() - a.translation.vector.xy()) / h;
        let w = wrap(yaw_of(&b.rotation) - yaw_of(&a.rotation)) / h;
        self.feed_forward = Some((v, w));
        let elapsed = self.last_look_ahead.map_or(0.0, |t| (now - t).max(0.0));
        self.last_look_ahead = Some(now);
        self.since_walked_s = if v.norm() >= self.gains.deadband || w.abs() >= self.gains.deadband {
            0.0
        } else {
            self.since_walked_s + elapsed
        };
        // the pelvis averaged over the horizon (the sway cancels), brought back to now
        const SAMPLES: usize = 9;
        let mut mean = Vector2::zeros();
        for k in 0..SAMPLES {
            let t = now + h * k as f64 / (SAMPLES - 1) as f64;
            mean += reference_at(t).config.base.translation.vector.xy();
        }
        let mean = mean / SAMPLES as f64 - v * (0.5 * h);
        let yaw = yaw_of(&a.rotation);
        self.target = Some(Isometry3::from_parts(
            nalgebra::Translation3::new(mean.x, mean.y, a.translation.vector.z),
            nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        ));
    }

    fn command(&mut self, reference: &Reference, measured: &MeasuredState) -> JointCommand {
        let target = self.target.take().unwrap_or(reference.config.base);
        (self.last, self.arrived) = self.velocity_command(&target, &measured.config.base);
        self.inner.set_command(self.last);
        let mut cmd = self.inner.command(reference, measured);
        for &d in &self.arm_dofs {
            cmd.q[d] = reference.config.q[d];
            cmd.qd[d] = reference.qd[d];
            if let (Some(kp), Some(kd)) = (self.gains.arm_kp, self.gains.arm_kd) {
                cmd.kp[d] = kp;
                cmd.kd[d] = kd;
            }
        }
        cmd
    }

    fn effort(&self) -> &[f64] {
        self.inner.effort()
    }
}
