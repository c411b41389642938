//! The tracker registry: the trackers wbumi provides by name ([`TrackerKind`]), the
//! parameters each is built with (for a result's provenance) and [`make_tracker`]. Above
//! [`crate::control`] (the model-based trackers) and [`crate::policy`] (the learned ones); a
//! new tracker is added here, in the one match of each function.

use crate::control::{BalanceGains, BalanceTracker, GravityFeedForward, PdTracker};
use crate::interface::Tracker;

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
    Ik(#[from] crate::ik::IkError),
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

/// Balance gains as parameters, less the `tsid` table.
fn without_tsid(mut gains: serde_json::Value) -> serde_json::Value {
    if let Some(m) = gains.as_object_mut() {
        m.remove("tsid");
    }
    gains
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
        // the IK realization never reads the TSID gains
        TrackerKind::Balance => without_tsid(json(balance_gains)),
        TrackerKind::Tsid => json(balance_gains),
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
                "balance": without_tsid(json(balance_gains)),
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
