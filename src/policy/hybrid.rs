//! The hybrid tracker (`--tracker hybrid`): the locomotion policy ([`LocoFollowTracker`])
//! while the reference walks, a stance tracker (`balance` as `make_tracker` builds it) while
//! it stands and manipulates, with the commands blended over a switch.
//!
//! The reference walks while its pelvis, over the look-ahead horizon, moves faster than
//! [`HybridGains::walk_speed`] or turns faster than [`HybridGains::walk_yaw_rate`]; a switch
//! happens once the other mode has been asked for [`HybridGains::hold_s`] in a row (back to
//! standing only once the robot has arrived where the reference stands, or after
//! [`HybridGains::arrive_timeout_s`]), and the
//! commanded targets, gains and feed-forward move from one tracker's to the other's over
//! [`HybridGains::blend_s`] (no jump in a commanded joint). Both trackers run every tick, so
//! each is ready when it takes over. "Arrived" means the walking tracker has stood within
//! its tolerance on both loaded feet for [`HybridGains::settle_s`]: a switch in mid-stride
//! hands the stance tracker a split stance.
//!
//! From the first walk on, both trackers get the reference with its arm joints re-solved for
//! the measured body ([`super::reach`]), so the hands go where the reference puts them in
//! the world even where the walk ended a few centimetres off its footsteps. A reference
//! that never walks is tracked as `balance` tracks it.

use nalgebra::Isometry3;

use super::follow::LocoFollowTracker;
use super::obs::yaw_of;
use crate::interface::{JointCommand, MeasuredState, Reference, Tracker};

/// When the hybrid tracker switches and how it blends.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HybridGains {
    /// Look-ahead horizon for the walking test (s).
    pub horizon_s: f64,
    /// Planar pelvis speed above which the reference walks (m/s).
    pub walk_speed: f64,
    /// Pelvis yaw rate above which the reference walks (rad/s).
    pub walk_yaw_rate: f64,
    /// How long the other mode must be asked for before a switch (s).
    pub hold_s: f64,
    /// Blend time of a switch (s).
    pub blend_s: f64,
    /// Back to standing only once the walking tracker has arrived where the reference
    /// stands ([`LocoFollowTracker::arrived`]), or this long after the reference stopped (s).
    pub arrive_timeout_s: f64,
    /// ... and once it has stood on both feet, each carrying at least
    /// [`Self::stance_share`] of their total normal force, for this long (s): a switch in
    /// mid-stride hands the stance tracker a split stance.
    pub settle_s: f64,
    /// See [`Self::settle_s`].
    pub stance_share: f64,
    /// The walking tracker's arrival distance ([`super::follow::FollowGains::arrive_m`])
    /// under the hybrid (m): wider than the policy's own, since the arms' world-frame
    /// correction ([`Self::reach`]) makes up what is left, and a robot that keeps stepping
    /// to within 4 cm reaches the stance tracker only after the arrive timeout, in
    /// mid-manipulation.
    pub walk_arrive_m: f64,
    /// Both trackers' arm targets re-solved for world-frame hands ([`super::reach`]) from the
    /// first walk on (faded in over `blend_s`): the offset a walk leaves is made up by the
    /// arms. `None` leaves them on the reference's joints, as before any walk.
    pub reach: Option<super::reach::ReachGains>,
}

impl Default for HybridGains {
    fn default() -> Self {
        Self {
            horizon_s: 0.8,
            walk_speed: 0.15,
            walk_yaw_rate: 0.2,
            hold_s: 0.2,
            blend_s: 0.4,
            arrive_timeout_s: 3.0,
            settle_s: 0.3,
            stance_share: 0.2,
            walk_arrive_m: 0.08,
            reach: Some(super::reach::ReachGains::default()),
        }
    }
}

impl HybridGains {
    /// The gains of the walking tracker under the hybrid: the policy's defaults with
    /// [`Self::walk_arrive_m`].
    pub fn follow_gains(&self) -> super::follow::FollowGains {
        super::follow::FollowGains {
            arrive_m: self.walk_arrive_m,
            ..super::follow::FollowGains::default()
        }
    }
}

/// Which tracker leads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// The locomotion policy.
    Walk,
    /// The stance tracker.
    Stand,
}

/// See the module doc.
pub struct HybridTracker {
    walk: LocoFollowTracker,
    stand: Box<dyn Tracker>,
    gains: HybridGains,
    control_dt: f64,
    mode: Mode,
    /// Share of the walking tracker in the command (0 standing, 1 walking).
    share: f64,
    asked_walk: bool,
    asked_for_s: f64,
    /// The time [`Tracker::look_ahead`] last showed (s).
    now: f64,
    switch_times: Vec<f64>,
    /// How long the robot has stood arrived on both feet (s).
    settled_s: f64,
    /// Share of the world-hands correction (0 before the first walk, then up to 1).
    reach_share: f64,
    reach: Option<super::reach::WorldHands>,
}

impl HybridTracker {
    /// Starts standing.
    pub fn new(
        walk: LocoFollowTracker,
        stand: Box<dyn Tracker>,
        model: &crate::robot::RobotModel,
        gains: HybridGains,
        control_dt: f64,
    ) -> Self {
        let reach = gains
            .reach
            .clone()
            .and_then(|g| super::reach::WorldHands::new(model, g));
        Self {
            reach,
            walk,
            stand,
            gains,
            control_dt,
            mode: Mode::Stand,
            share: 0.0,
            asked_walk: false,
            asked_for_s: 0.0,
            now: 0.0,
            switch_times: Vec::new(),
            settled_s: 0.0,
            reach_share: 0.0,
        }
    }

    /// The leading tracker.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Switches so far.
    pub fn switches(&self) -> usize {
        self.switch_times.len()
    }

    /// The walking tracker's share of the last command (0..1).
    pub fn share(&self) -> f64 {
        self.share
    }

    /// Whether the reference pelvis moving from `a` to `b` in `dt` walks.
    fn walks(&self, a: &Isometry3<f64>, b: &Isometry3<f64>, dt: f64) -> bool {
        let v = (b.translation.vector.xy() - a.translation.vector.xy()).norm() / dt;
        let mut dyaw = yaw_of(&b.rotation) - yaw_of(&a.rotation);
        dyaw = (dyaw + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
            - std::f64::consts::PI;
        v > self.gains.walk_speed || (dyaw / dt).abs() > self.gains.walk_yaw_rate
    }
}

fn blend(a: &[f64], b: &[f64], s: f64) -> Vec<f64> {
    a.iter()
        .zip(b)
        .map(|(x, y)| (1.0 - s) * x + s * y)
        .collect()
}

impl Tracker for HybridTracker {
    fn name(&self) -> &str {
        "hybrid"
    }

    fn look_ahead(&mut self, now: f64, reference_at: &dyn Fn(f64) -> Reference) {
        self.now = now;
        self.walk.look_ahead(now, reference_at);
        self.stand.look_ahead(now, reference_at);
        let h = self.gains.horizon_s;
        let walking = self.walks(
            &reference_at(now).config.base,
            &reference_at(now + h).config.base,
            h,
        );
        if walking == self.asked_walk {
            self.asked_for_s += self.control_dt;
        } else {
            self.asked_walk = walking;
            self.asked_for_s = self.control_dt;
        }
    }

    fn command(&mut self, reference: &Reference, measured: &MeasuredState) -> JointCommand {
        let wanted = if self.asked_walk {
            Mode::Walk
        } else {
            Mode::Stand
        };
        let held = self.asked_for_s + 1e-9 >= self.gains.hold_s;
        // a walk ends where the reference stands: the stance tracker cannot step there
        let [l, r] = measured.feet.map(|f| f.normal_force_n.max(0.0));
        let double = l.min(r) >= self.gains.stance_share * (l + r) && l + r > 0.0;
        self.settled_s = if self.walk.arrived() && double {
            self.settled_s + self.control_dt
        } else {
            0.0
        };
        let arrived = self.settled_s + 1e-9 >= self.gains.settle_s
            || self.asked_for_s + 1e-9 >= self.gains.arrive_timeout_s;
        if wanted != self.mode && held && (wanted == Mode::Walk || arrived) {
            self.mode = wanted;
            self.switch_times.push(self.now);
        }
        let step = self.control_dt / self.gains.blend_s.max(self.control_dt);
        self.share = match self.mode {
            Mode::Walk => (self.share + step).min(1.0),
            Mode::Stand => (self.share - step).max(0.0),
        };
        // the arms make up the offset a walk leaves: from the first walk on, faded in
        if !self.switch_times.is_empty() {
            self.reach_share = (self.reach_share + step).min(1.0);
        }
        let weight = self.reach_share;
        let retargeted = match self.reach.as_mut() {
            Some(r) if weight > 0.0 => Some(r.retarget(reference, measured, weight)),
            _ => None,
        };
        let reached = retargeted.as_ref().unwrap_or(reference);
        let w = self.walk.command(reached, measured);
        let s = self.stand.command(reached, measured);
        let k = self.share;
        JointCommand {
            q: blend(&s.q, &w.q, k),
            qd: blend(&s.qd, &w.qd, k),
            kp: blend(&s.kp, &w.kp, k),
            kd: blend(&s.kd, &w.kd, k),
            tau_ff: blend(&s.tau_ff, &w.tau_ff, k),
        }
    }

    fn effort(&self) -> &[f64] {
        self.stand.effort()
    }

    fn telemetry(&self) -> Option<&dyn crate::interface::Telemetry> {
        self.stand.telemetry()
    }

    fn switch_times(&self) -> Option<&[f64]> {
        Some(&self.switch_times)
    }
}
