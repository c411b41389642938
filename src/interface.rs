//! What passes between the stages of a control tick: the measured state a real G1 provides
//! (joint encoders, the base estimate, foot force sensors), the joint commands of the inner
//! PD loop, and the [`Tracker`] that turns a reference and a measurement into commands. Below
//! [`crate::sim`], which measures and executes, and [`crate::control`] and
//! [`crate::policy`], which implement trackers.

pub use crate::motion::Reference;
use crate::robot::Configuration;
use nalgebra::Vector3;

/// The measured robot state at one control tick.
#[derive(Debug, Clone)]
pub struct MeasuredState {
    /// Simulated time (s).
    pub time: f64,
    /// Root pose and joint positions.
    pub config: Configuration,
    /// Root linear velocity at its origin, world frame (m/s).
    pub base_lin_vel: Vector3<f64>,
    /// Root angular velocity, world frame (rad/s).
    pub base_ang_vel: Vector3<f64>,
    /// Joint velocities (rad/s).
    pub qd: Vec<f64>,
    /// Ground contact of each foot (left, right), as foot force sensors measure it: zero
    /// where the simulation has no G1 sole frames.
    pub feet: [FootContact; 2],
}

/// The measured ground contact of one foot: total normal force and centre of pressure.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FootContact {
    /// Total normal force (N); 0 when the foot is off the ground.
    pub normal_force_n: f64,
    /// Centre of pressure, world frame (m); meaningless when the force is 0.
    pub cop: Vector3<f64>,
}

/// Per-joint motor commands for the inner (physics-rate) PD loop:
/// `tau = clamp(kp (q - q_meas) + kd (qd - qd_meas) + tau_ff, ±effort)`.
#[derive(Debug, Clone, PartialEq)]
pub struct JointCommand {
    /// Position targets (rad).
    pub q: Vec<f64>,
    /// Velocity targets (rad/s).
    pub qd: Vec<f64>,
    /// Proportional gains (N·m/rad).
    pub kp: Vec<f64>,
    /// Derivative gains (N·m·s/rad).
    pub kd: Vec<f64>,
    /// Feed-forward torques (N·m).
    pub tau_ff: Vec<f64>,
}

/// Anything that turns a reference and a measurement into joint commands.
pub trait Tracker {
    /// A short name for reports.
    fn name(&self) -> &str;
    /// The command for this tick.
    fn command(&mut self, reference: &Reference, measured: &MeasuredState) -> JointCommand;
    /// Shows the tracker the reference ahead before this tick's [`Tracker::command`]:
    /// `reference_at(t)` is the reference at time `t ≥ now` (s). Trackers that plan ahead
    /// sample it; the default ignores it (as does a tracker never shown one).
    fn look_ahead(&mut self, _now: f64, _reference_at: &dyn Fn(f64) -> Reference) {}
    /// Effort limit per dof (N·m), for torque reports.
    fn effort(&self) -> &[f64];
    /// What the tracker computed at its last tick, as its own typed record, for logs (a
    /// tracker without one, or before its first tick that computes one: none).
    fn telemetry(&self) -> Option<&dyn Telemetry> {
        None
    }
    /// Times (s, as shown by [`Tracker::look_ahead`]) at which a tracker that switches
    /// between modes switched; none for a tracker without modes.
    fn switch_times(&self) -> Option<&[f64]> {
        None
    }
}

/// A tracker's own record of what it computed at a tick (a stabilizer's CoM, DCM and ZMP,
/// say), for logs: each kind of record has its MCAP topic and JSON schema.
pub trait Telemetry: std::fmt::Debug {
    /// The MCAP topic the record is written to (`/balance`).
    fn topic(&self) -> &'static str;
    /// The name of the record's JSON schema (`wbumi.Balance`).
    fn schema_name(&self) -> &'static str;
    /// The record's JSON schema.
    fn schema(&self) -> serde_json::Value;
    /// The record as JSON, as the schema describes it.
    fn to_json(&self) -> serde_json::Value;
}

/// The torque the inner PD law applies at the measured state, clamped to effort. Rapier does
/// not report motor torques, and its motors are implicit (they use the end-of-step velocity),
/// so this is the law evaluated at the start of the tick:
/// `clamp(kp (q* - q) + kd (qd* - qd) + tau_ff, ±effort)`.
pub fn pd_law_torque(cmd: &JointCommand, measured: &MeasuredState, effort: &[f64]) -> Vec<f64> {
    (0..cmd.q.len())
        .map(|d| {
            let t = cmd.kp[d] * (cmd.q[d] - measured.config.q[d])
                + cmd.kd[d] * (cmd.qd[d] - measured.qd[d])
                + cmd.tau_ff[d];
            t.clamp(-effort[d], effort[d])
        })
        .collect()
}
