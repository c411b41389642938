//! The control stage: trackers that turn a whole-body reference and the measured state into
//! joint motor commands. A tracker reads only what a real G1 provides: joint positions and
//! velocities, and the base pose and velocity from its state estimator.

pub mod balance;
pub mod feasibility;
pub mod pd;
pub mod preview;
pub mod tsid;

pub use balance::{BalanceGains, BalanceTelemetry, BalanceTracker};
pub use pd::{pd_law_torque, quasi_static_torques, GravityFeedForward, PdTracker};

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
    /// What the tracker's stabilizer computed at its last tick, for logs (a tracker without
    /// one, or before its first balancing tick: none).
    fn telemetry(&self) -> Option<&BalanceTelemetry> {
        None
    }
    /// Times (s, as shown by [`Tracker::look_ahead`]) at which a tracker that switches
    /// between modes switched; none for a tracker without modes.
    fn switch_times(&self) -> Option<&[f64]> {
        None
    }
}

/// The trackers wbumi provides, by name.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum TrackerKind {
    /// Joint PD with a feed-forward (see [`GravityFeedForward`]).
    Pd,
    /// The balancing tracker ([`BalanceTracker`]).
    Balance,
    /// The balancing tracker's stabilizer realized by task-space inverse dynamics
    /// ([`BalanceTracker::new_tsid`], [`tsid`]).
    Tsid,
    /// The vendored holosoma locomotion policy under a velocity command taken from the
    /// reference, arms from the reference by PD ([`crate::policy::follow`]).
    #[serde(rename = "loco-policy")]
    LocoPolicy,
    /// `loco-policy` while the reference walks, `balance` while it stands, blended over a
    /// switch ([`crate::policy::hybrid`]).
    Hybrid,
}

/// Why a tracker could not be built.
#[derive(Debug, thiserror::Error)]
pub enum TrackerError {
    /// The balancing trackers' IK.
    #[error(transparent)]
    Ik(#[from] crate::generator::ik::IkError),
    /// A learned tracker's policy file.
    #[error(transparent)]
    Policy(#[from] crate::policy::PolicyError),
}

impl TrackerKind {
    /// Every tracker, in the order reports list them.
    pub const ALL: [TrackerKind; 5] = [
        Self::Pd,
        Self::Balance,
        Self::Tsid,
        Self::LocoPolicy,
        Self::Hybrid,
    ];

    /// The name suite files and `--tracker` spell (`pd`, `loco-policy`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Pd => "pd",
            Self::Balance => "balance",
            Self::Tsid => "tsid",
            Self::LocoPolicy => "loco-policy",
            Self::Hybrid => "hybrid",
        }
    }

    /// The vendored policy files (`models/policies/`) the tracker loads.
    pub fn policy_files(self) -> &'static [&'static str] {
        match self {
            Self::LocoPolicy | Self::Hybrid => &["loco-ppo"],
            Self::Pd | Self::Balance | Self::Tsid => &[],
        }
    }

    /// Whether the tracker takes [`BalanceGains`]: the balancing tracker, its TSID
    /// realization and the hybrid (whose stance tracker it is).
    pub fn uses_balance_gains(self) -> bool {
        matches!(self, Self::Balance | Self::Tsid | Self::Hybrid)
    }
}

/// The parameters [`make_tracker`] builds `kind` with (defaults included; the joint gains
/// are the actuator table's), for a result's provenance.
pub fn tracker_parameters(kind: TrackerKind, balance_gains: &BalanceGains) -> serde_json::Value {
    use crate::policy::{follow::FollowGains, hybrid::HybridGains};
    fn json(v: &impl serde::Serialize) -> serde_json::Value {
        serde_json::to_value(v).unwrap_or(serde_json::Value::Null)
    }
    match kind {
        TrackerKind::Pd => serde_json::json!({ "feed_forward": "stance" }),
        TrackerKind::Balance | TrackerKind::Tsid => json(balance_gains),
        TrackerKind::LocoPolicy => serde_json::json!({
            "policy": "loco-ppo",
            "follow": json(&FollowGains::default()),
        }),
        TrackerKind::Hybrid => {
            let hybrid = HybridGains::default();
            serde_json::json!({
                "policy": "loco-ppo",
                "follow": json(&hybrid.follow_gains()),
                "hybrid": json(&hybrid),
                "balance": json(balance_gains),
            })
        }
    }
}

/// Builds a tracker of `kind` for `model` at control period `control_dt` (the balance
/// tracker with its default gains).
pub fn make_tracker(
    kind: TrackerKind,
    model: &crate::robot::RobotModel,
    table: &crate::robot::ActuatorTable,
    gravity_ff: GravityFeedForward,
    control_dt: f64,
) -> Result<Box<dyn Tracker>, TrackerError> {
    make_tracker_with_gains(
        kind,
        model,
        table,
        gravity_ff,
        control_dt,
        &BalanceGains::default(),
    )
}

/// [`make_tracker`] with the balance tracker's gains (ignored by the other trackers).
pub fn make_tracker_with_gains(
    kind: TrackerKind,
    model: &crate::robot::RobotModel,
    table: &crate::robot::ActuatorTable,
    gravity_ff: GravityFeedForward,
    control_dt: f64,
    balance_gains: &BalanceGains,
) -> Result<Box<dyn Tracker>, TrackerError> {
    Ok(match kind {
        TrackerKind::Pd => Box::new(PdTracker::new(model, table, gravity_ff)),
        TrackerKind::Balance | TrackerKind::Tsid => {
            let mut tracker = if kind == TrackerKind::Tsid {
                BalanceTracker::new_tsid(model, table, control_dt)?
            } else {
                BalanceTracker::new(model, table, control_dt)?
            };
            tracker.gains = balance_gains.clone();
            Box::new(tracker)
        }
        TrackerKind::LocoPolicy => Box::new(crate::policy::follow::LocoFollowTracker::new(
            crate::policy::vendored::load("loco-ppo")?,
            model,
            crate::policy::follow::FollowGains::default(),
        )?),
        TrackerKind::Hybrid => Box::new(crate::policy::hybrid::HybridTracker::new(
            crate::policy::follow::LocoFollowTracker::new(
                crate::policy::vendored::load("loco-ppo")?,
                model,
                crate::policy::hybrid::HybridGains::default().follow_gains(),
            )?,
            {
                let mut b = BalanceTracker::new(model, table, control_dt)?;
                b.gains = balance_gains.clone();
                Box::new(b)
            },
            model,
            crate::policy::hybrid::HybridGains::default(),
            control_dt,
        )),
    })
}
