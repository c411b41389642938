//! Episodes: a tracker following a reference in physics, with the figures that say whether
//! the robot stayed up (pelvis height, drift, tilt, tracking error, torques, fall time).

use std::time::Instant;

use nalgebra::{Isometry3, Vector3};

use crate::control::feasibility::{reference_demand, DemandOptions, ReferenceDemand};
use crate::interface::{pd_law_torque, MeasuredState, Tracker};
use crate::motion::{Motion, Reference};
use crate::robot::{ActuatorTable, Configuration, RobotModel};
use crate::sim::{RobotSim, SimConfig, SimError};

pub use super::fall::{has_fallen, tilt_deg, FALL_PELVIS_HEIGHT_M};

/// Settings of an episode.
#[derive(Debug, Clone)]
pub struct EpisodeOptions {
    /// Control rate (Hz); the physics rate must be a whole multiple of it.
    pub control_hz: f64,
    /// Simulated duration (s).
    pub seconds: f64,
    /// Stop at the first fall (the figures then cover the time before it).
    pub stop_at_fall: bool,
    /// Root assist: a virtual spring-damper pulling the pelvis to the reference root, an
    /// external wrench no real robot has. Off by default; reported when on.
    pub root_assist: Option<crate::sim::RootAssistGains>,
}

impl Default for EpisodeOptions {
    fn default() -> Self {
        Self {
            control_hz: 50.0,
            seconds: 10.0,
            stop_at_fall: true,
            root_assist: None,
        }
    }
}

/// What an episode measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EpisodeSummary {
    /// Physics preset name.
    pub sim: String,
    /// Physics step (s).
    pub dt: f64,
    /// Solver substeps.
    pub substeps: usize,
    /// Tracker name.
    pub tracker: String,
    /// Simulated seconds actually run.
    pub seconds: f64,
    /// Physics steps run.
    pub steps: u64,
    /// Pelvis height at the start (m).
    pub pelvis_height_start_m: f64,
    /// Lowest pelvis height (m).
    pub pelvis_height_min_m: f64,
    /// Highest pelvis height (m).
    pub pelvis_height_max_m: f64,
    /// Largest 3-D distance of the pelvis from its start (m) (stand) or from the reference
    /// root (replay).
    pub pelvis_max_deviation_m: f64,
    /// Largest horizontal distance of the pelvis from its start (stand) or from the
    /// reference root (replay) (m).
    pub horizontal_drift_m: f64,
    /// Largest base tilt (angle between the pelvis z axis and world z), degrees.
    pub max_tilt_deg: f64,
    /// RMS of joint position error against the reference over ticks and joints (rad).
    pub joint_rms_rad: f64,
    /// Root-relative MPJPE against the reference over the massive links, mean over ticks (cm).
    pub mpjpe_root_relative_cm: f64,
    /// Whether the robot fell (pelvis < 0.5 m or tilt > 45 deg; relative to the reference
    /// where it goes lower, see [`has_fallen`]).
    pub fell: bool,
    /// Time of the fall (s).
    pub fall_time_s: Option<f64>,
    /// Mean |PD torque| / effort limit over ticks and joints.
    pub mean_torque_ratio: f64,
    /// Largest |PD torque| / effort limit.
    pub max_torque_ratio: f64,
    /// Whether the root assist was on (then the robot was held by an external wrench).
    pub root_assist: bool,
    /// Mean root assist force magnitude (N); 0 without assist.
    pub root_assist_mean_force_n: f64,
    /// Largest root assist force magnitude (N).
    pub root_assist_max_force_n: f64,
    /// Set when physics diverged; the episode is then failed.
    pub error: Option<String>,
    /// Wall time of the physics and control loop (s).
    pub wall_s: f64,
    /// Mean wall time of one tracker command (µs per control tick).
    pub tracker_us_per_tick: f64,
    /// Real-time factor: simulated seconds per wall second.
    pub real_time_factor: f64,
}

pub use crate::robot::standing::{ground_height_offset, standing_configuration};

/// Positions (m) of the links that carry mass (> 10 g), the bodies of every MPJPE in wbumi.
pub fn massive_link_positions(model: &RobotModel, cfg: &Configuration) -> Vec<Vector3<f64>> {
    let fk = model.forward_kinematics(cfg);
    model
        .links
        .iter()
        .zip(&fk.poses)
        .filter(|(l, _)| l.mass > 0.01)
        .map(|(_, p)| p.translation.vector)
        .collect()
}

/// Root-relative MPJPE (cm) of one executed frame against its reference frame, over the
/// massive links, by the metrics crate's definition. The root (pelvis) is the first link.
pub fn frame_mpjpe_root_relative_cm(
    model: &RobotModel,
    executed: &Configuration,
    reference: &Configuration,
) -> f64 {
    let a = massive_link_positions(model, executed);
    let b = massive_link_positions(model, reference);
    crate::metrics::pose::mpjpe_root_relative_cm(&[b], &[a], 0)
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f64::NAN)
}

/// What an episode observer sees at each control tick (after the tick's physics steps the
/// state is measured anew on the next tick).
pub struct TickRecord<'a> {
    /// The measured state at the start of the tick.
    pub measured: &'a MeasuredState,
    /// The reference for the tick.
    pub reference: &'a Reference,
    /// The command sent.
    pub command: &'a crate::interface::JointCommand,
    /// Robot-ground contacts of the last physics step.
    pub contacts: Vec<crate::sim::ContactPoint>,
    /// The tracker's own record of this tick ([`Tracker::telemetry`]).
    pub telemetry: Option<&'a dyn crate::interface::Telemetry>,
}

/// The physics steps per control tick; an error unless the physics step divides the
/// control period.
fn steps_per_tick(control_hz: f64, dt: f64) -> Result<usize, SimError> {
    let ratio = 1.0 / (control_hz * dt);
    let steps_per_tick = ratio.round() as usize;
    if steps_per_tick == 0 || (ratio - steps_per_tick as f64).abs() > 1e-6 {
        return Err(SimError::Config {
            field: "dt",
            message: format!(
                "the physics step {dt} s must divide the control period 1/{control_hz} s"
            ),
        });
    }
    Ok(steps_per_tick)
}

impl EpisodeSummary {
    /// The summary of an episode not yet run, its pelvis at `start_z`.
    fn starting(
        sim_config: &SimConfig,
        tracker: &str,
        start_z: f64,
        opts: &EpisodeOptions,
    ) -> Self {
        Self {
            sim: sim_config.name.clone(),
            dt: sim_config.dt,
            substeps: sim_config.substeps,
            tracker: tracker.to_string(),
            seconds: 0.0,
            steps: 0,
            pelvis_height_start_m: start_z,
            pelvis_height_min_m: start_z,
            pelvis_height_max_m: start_z,
            pelvis_max_deviation_m: 0.0,
            horizontal_drift_m: 0.0,
            max_tilt_deg: 0.0,
            joint_rms_rad: 0.0,
            mpjpe_root_relative_cm: 0.0,
            fell: false,
            fall_time_s: None,
            mean_torque_ratio: 0.0,
            max_torque_ratio: 0.0,
            root_assist: opts.root_assist.is_some(),
            root_assist_mean_force_n: 0.0,
            root_assist_max_force_n: 0.0,
            error: None,
            wall_s: 0.0,
            tracker_us_per_tick: 0.0,
            real_time_factor: 0.0,
        }
    }
}

/// Running sums of an episode, turned into its means at the end.
#[derive(Default)]
struct Totals {
    assist_sum: f64,
    tracker_s: f64,
    tracker_ticks: usize,
    mpjpe_sum: f64,
    mpjpe_n: usize,
    sq_err: f64,
    n_err: usize,
    torque_sum: f64,
}

impl Totals {
    /// Writes the means into `s` (its wall time and duration already set).
    fn finish(&self, s: &mut EpisodeSummary) {
        let mean = |sum: f64, n: usize| if n > 0 { sum / n as f64 } else { 0.0 };
        s.real_time_factor = if s.wall_s > 0.0 {
            s.seconds / s.wall_s
        } else {
            0.0
        };
        s.root_assist_mean_force_n = mean(self.assist_sum, self.tracker_ticks);
        s.tracker_us_per_tick = mean(1e6 * self.tracker_s, self.tracker_ticks);
        s.mpjpe_root_relative_cm = mean(self.mpjpe_sum, self.mpjpe_n);
        s.joint_rms_rad = mean(self.sq_err, self.n_err).sqrt();
        s.mean_torque_ratio = mean(self.torque_sum, self.n_err);
    }
}

/// Runs a tracker against `reference(t)` from `initial`. A physics blow-up ends the episode
/// with `error` set (and `fell`), never a panic.
pub fn run_episode(
    model: &RobotModel,
    table: &ActuatorTable,
    sim_config: &SimConfig,
    tracker: &mut dyn Tracker,
    initial: &Configuration,
    reference: &dyn Fn(f64) -> Reference,
    follow_root: bool,
    opts: &EpisodeOptions,
) -> Result<EpisodeSummary, SimError> {
    run_episode_observed(
        model,
        table,
        sim_config,
        tracker,
        initial,
        reference,
        follow_root,
        opts,
        &mut |_| {},
    )
}

/// [`run_episode`] with an observer called at every control tick (for logging).
#[allow(clippy::too_many_arguments)]
pub fn run_episode_observed(
    model: &RobotModel,
    table: &ActuatorTable,
    sim_config: &SimConfig,
    tracker: &mut dyn Tracker,
    initial: &Configuration,
    reference: &dyn Fn(f64) -> Reference,
    follow_root: bool,
    opts: &EpisodeOptions,
    observer: &mut dyn FnMut(TickRecord<'_>),
) -> Result<EpisodeSummary, SimError> {
    let steps_per_tick = steps_per_tick(opts.control_hz, sim_config.dt)?;
    let mut sim = RobotSim::new(model, table, sim_config, initial)?;
    let start = sim.measure().config.base.translation.vector;
    let ticks = (opts.seconds * opts.control_hz).round() as usize;
    let mut s = EpisodeSummary::starting(sim_config, tracker.name(), start.z, opts);
    let mut totals = Totals::default();
    let effort = tracker.effort().to_vec();
    let clock = Instant::now();
    'ticks: for tick in 0..ticks {
        let t = tick as f64 / opts.control_hz;
        let measured = sim.measure();
        let r = reference(t);
        for (q, qr) in measured.config.q.iter().zip(&r.config.q) {
            totals.sq_err += (q - qr).powi(2);
            totals.n_err += 1;
        }
        totals.mpjpe_sum += frame_mpjpe_root_relative_cm(model, &measured.config, &r.config);
        totals.mpjpe_n += 1;
        let t_cmd = Instant::now();
        tracker.look_ahead(t, reference);
        let cmd = tracker.command(&r, &measured);
        totals.tracker_s += t_cmd.elapsed().as_secs_f64();
        totals.tracker_ticks += 1;
        for (d, tau) in pd_law_torque(&cmd, &measured, &effort).iter().enumerate() {
            if effort[d] > 0.0 {
                let ratio = tau.abs() / effort[d];
                totals.torque_sum += ratio;
                s.max_torque_ratio = s.max_torque_ratio.max(ratio);
            }
        }
        observer(TickRecord {
            measured: &measured,
            reference: &r,
            command: &cmd,
            contacts: sim.ground_contacts(),
            telemetry: tracker.telemetry(),
        });
        sim.apply_command(&cmd);
        for _ in 0..steps_per_tick {
            // the assist is recomputed every physics step (held over a whole tick, its
            // damping would be an explicit 20 ms integration and go unstable)
            if let Some(g) = &opts.root_assist {
                let (f, _) = sim.set_root_assist(&r.config.base, g);
                totals.assist_sum += f.norm() / steps_per_tick as f64;
                s.root_assist_max_force_n = s.root_assist_max_force_n.max(f.norm());
            }
            if let Err(e) = sim.step() {
                s.error = Some(e.to_string());
                s.fell = true;
                s.fall_time_s.get_or_insert(sim.time());
                break 'ticks;
            }
        }
        let base = sim.measure().config.base;
        let p = base.translation.vector;
        let ref_base = reference(t + 1.0 / opts.control_hz).config.base;
        let anchor = if follow_root {
            ref_base.translation.vector
        } else {
            start
        };
        let d = p - anchor;
        s.pelvis_height_min_m = s.pelvis_height_min_m.min(p.z);
        s.pelvis_height_max_m = s.pelvis_height_max_m.max(p.z);
        s.pelvis_max_deviation_m = s.pelvis_max_deviation_m.max(d.norm());
        s.horizontal_drift_m = s.horizontal_drift_m.max(d.xy().norm());
        let tilt = tilt_deg(&base);
        s.max_tilt_deg = s.max_tilt_deg.max(tilt);
        if !s.fell && has_fallen(&base, &ref_base) {
            s.fell = true;
            s.fall_time_s = Some(sim.time());
            if opts.stop_at_fall {
                break;
            }
        }
    }
    s.wall_s = clock.elapsed().as_secs_f64();
    s.seconds = sim.time();
    s.steps = (s.seconds / sim_config.dt).round() as u64;
    totals.finish(&mut s);
    Ok(s)
}

/// Stands the robot in its default pose for `opts.seconds` with a PD tracker.
pub fn stand(
    model: &RobotModel,
    table: &ActuatorTable,
    sim_config: &SimConfig,
    tracker: &mut dyn Tracker,
    opts: &EpisodeOptions,
) -> Result<EpisodeSummary, SimError> {
    let initial = standing_configuration(model, table);
    let target = Reference {
        config: initial.clone(),
        qd: vec![0.0; model.ndof()],
    };
    run_episode(
        model,
        table,
        sim_config,
        tracker,
        &initial,
        &|_| target.clone(),
        false,
        opts,
    )
}

/// A sole of a clip's first frame whose frame origin is below this height (m) stands: the
/// replay starts with it flat on the ground (the balancing tracker's contact height).
pub const START_STANCE_HEIGHT_M: f64 = 0.05;

/// A clip's first frame made standable: `cfg` (on the ground, see [`ground_height_offset`])
/// with every sole whose origin is below [`START_STANCE_HEIGHT_M`] put flat on the ground
/// where it stands (x, y, yaw) by the whole-body IK, moving the legs and the base only (the
/// upper body and the pelvis orientation kept, and the horizontal CoM, unless it lies
/// beyond the standing soles: then it is moved inside them by the balancing tracker's
/// single-sole plan margin, [`crate::control::BalanceGains::plan_margin_m`], also for two
/// soles), then set on the ground again. Retargeted clips stand on pitched feet
/// (g1_moves: 0.1-0.3 rad toes down, the other sole up to 4 cm above the ground): played
/// from the frame as it is, the robot starts on one toe and drops; the holosoma box carry
/// with its object starts bent over the box with its CoM 7 mm beyond the toes, and tipped
/// onto them from the first tick even played at a quarter speed. `cfg` unchanged when no
/// sole stands or the IK fails.
pub fn standable_start(model: &RobotModel, cfg: &Configuration) -> Configuration {
    use crate::ik::{legs_serve_tasks, IkSolver, IkTargets, IkWeights, SoleTarget};
    use crate::robot::g1_frames;
    let fk = model.forward_kinematics(cfg);
    let soles = [g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE].map(|n| model.link_index(n));
    let [Some(left), Some(right)] = soles else {
        return cfg.clone();
    };
    let targets = [left, right].map(|l| {
        let p = fk.poses[l];
        if p.translation.vector.z < START_STANCE_HEIGHT_M {
            SoleTarget::Stance(crate::ik::planar(&p))
        } else {
            SoleTarget::Swing(p)
        }
    });
    if !targets.iter().any(|t| matches!(t, SoleTarget::Stance(_))) {
        return cfg.clone();
    }
    let Ok(mut ik) = IkSolver::new(model, cfg.q.clone(), IkWeights::default()) else {
        return cfg.clone();
    };
    // the upper body keeps its pose; the legs (and the base) stand the feet flat
    ik.posture_scale = legs_serve_tasks(model, 1e8);
    // the CoM kept where it is inside the standing soles' support region (shrunk by the
    // balancing tracker's single-sole plan margin, `BalanceGains::plan_margin_m`); one
    // beyond it is moved onto its edge: the robot starts standing still
    let stance: Vec<Isometry3<f64>> = targets
        .iter()
        .filter_map(|t| match t {
            SoleTarget::Stance(p) => Some(*p),
            _ => None,
        })
        .collect();
    let com = crate::control::preview::support_zmp(
        model.center_of_mass(&fk).xy(),
        &stance,
        crate::control::BalanceGains::default().plan_margin_m,
    );
    let goal = IkTargets {
        hands: [None, None],
        soles: targets,
        pelvis_rotation: Some(cfg.base.rotation),
        pelvis_height: None,
        pelvis_min_height: None,
        com_xy: Some(com),
        posture: Some(cfg.q.clone()),
    };
    // a long frame: the joint velocity limits do not bind
    match ik.solve_frame(cfg, 10.0, &goal, 30) {
        Ok(mut c) if c.q.iter().all(|v| v.is_finite()) => {
            c.base.translation.vector.z += ground_height_offset(model, &c);
            c
        }
        _ => cfg.clone(),
    }
}

/// PD-tracks a clip from its first frame (root lifted or lowered so the lowest sole touches
/// the ground; the offset is applied to the whole reference), started from
/// [`standable_start`].
pub fn replay(
    model: &RobotModel,
    table: &ActuatorTable,
    sim_config: &SimConfig,
    tracker: &mut dyn Tracker,
    motion: &Motion,
    opts: &EpisodeOptions,
) -> Result<(EpisodeSummary, f64), SimError> {
    replay_observed(model, table, sim_config, tracker, motion, opts, &mut |_| {})
}

/// The clip's reference at `t` as a replay plays it: lifted or lowered by `dz`, the offset
/// that sets its first frame on the ground.
fn reference_on_ground(motion: &Motion, dz: f64, t: f64) -> Reference {
    let mut r = motion.reference(t);
    r.config.base.translation.vector.z += dz;
    r
}

/// What a clip's reference asks of the ground over its first `seconds` (at most its
/// duration), as [`replay`] plays it: set on the ground by its first frame
/// ([`crate::control::feasibility::reference_demand`]).
pub fn replay_reference_demand(
    model: &RobotModel,
    motion: &Motion,
    seconds: f64,
    opts: &DemandOptions,
) -> ReferenceDemand {
    let dz = ground_height_offset(model, &motion.frame(0));
    let at = |t: f64| reference_on_ground(motion, dz, t).config;
    reference_demand(model, &at, seconds.min(motion.duration()), opts)
}

/// [`replay`] with an observer at every control tick.
pub fn replay_observed(
    model: &RobotModel,
    table: &ActuatorTable,
    sim_config: &SimConfig,
    tracker: &mut dyn Tracker,
    motion: &Motion,
    opts: &EpisodeOptions,
    observer: &mut dyn FnMut(TickRecord<'_>),
) -> Result<(EpisodeSummary, f64), SimError> {
    let mut initial = motion.frame(0);
    let dz = ground_height_offset(model, &initial);
    initial.base.translation.vector.z += dz;
    let initial = standable_start(model, &initial);
    let reference = |t: f64| reference_on_ground(motion, dz, t);
    let mut o = opts.clone();
    o.seconds = o.seconds.min(motion.duration());
    let s = run_episode_observed(
        model, table, sim_config, tracker, &initial, &reference, true, &o, observer,
    )?;
    Ok((s, dz))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{g1_frames, load_g1, standing::standing_configuration};

    #[test]
    fn a_replay_starts_with_its_standing_soles_flat_on_the_ground() {
        // the standing pose, the left foot pitched toes down 0.25 rad and the right knee
        // bent so that the right sole is off the ground, set on the ground: the robot stands
        // on the left toe
        let (model, table) = load_g1().unwrap();
        let mut cfg = standing_configuration(&model, &table);
        let d = |n: &str| model.dof_index(n).unwrap();
        cfg.q[d("left_ankle_pitch_joint")] += 0.25;
        cfg.q[d("right_knee_joint")] += 0.1;
        cfg.q[d("left_shoulder_pitch_joint")] = -0.8;
        cfg.base.translation.vector.z += ground_height_offset(&model, &cfg);
        let soles =
            [g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE].map(|n| model.link_index(n).unwrap());
        let tilt = |p: &Isometry3<f64>| (p.rotation * Vector3::z()).z.clamp(-1.0, 1.0).acos();
        let fk = model.forward_kinematics(&cfg);
        let right_up = fk.poses[soles[1]].translation.vector.z;
        assert!(tilt(&fk.poses[soles[0]]) > 0.2, "the left foot is pitched");
        assert!(
            right_up > 0.005 && right_up < START_STANCE_HEIGHT_M,
            "right sole at {right_up}"
        );
        let start = standable_start(&model, &cfg);
        let fk_start = model.forward_kinematics(&start);
        for (s, &l) in soles.iter().enumerate() {
            let p = fk_start.poses[l];
            assert!(tilt(&p) < 0.01, "sole {s} tilts {} rad", tilt(&p));
            // flat and on the ground where it stood in the plane
            assert!(
                p.translation.vector.z.abs() < 2e-3,
                "sole {s} at z {}",
                p.translation.vector.z
            );
            let moved = (p.translation.vector.xy() - fk.poses[l].translation.vector.xy()).norm();
            assert!(moved < 0.03, "sole {s} moved {moved} m in the plane");
        }
        // the upper body, the pelvis orientation and the CoM are kept
        let legs = crate::ik::legs_serve_tasks(&model, 0.0);
        for k in (0..model.ndof()).filter(|&k| legs[k] == 0.0) {
            assert!((start.q[k] - cfg.q[k]).abs() < 1e-3, "dof {k} moved");
        }
        assert!(start.base.rotation.angle_to(&cfg.base.rotation) < 0.01);
        let com = |f: &crate::robot::LinkPoses| model.center_of_mass(f).xy();
        assert!((com(&fk_start) - com(&fk)).norm() < 5e-3);
        // a sole well above the ground is left where it is
        let mut lifted = cfg.clone();
        lifted.q[d("right_knee_joint")] += 0.8;
        lifted.q[d("right_hip_pitch_joint")] -= 0.6;
        let fk_l = model.forward_kinematics(&lifted);
        let high = fk_l.poses[soles[1]].translation.vector;
        assert!(high.z > START_STANCE_HEIGHT_M, "right sole at {}", high.z);
        let fk_ls = model.forward_kinematics(&standable_start(&model, &lifted));
        assert!((fk_ls.poses[soles[1]].translation.vector - high).norm() < 0.01);
        assert!(tilt(&fk_ls.poses[soles[0]]) < 0.01);
    }

    #[test]
    fn a_replay_whose_first_frame_leans_beyond_its_toes_starts_with_its_com_over_the_soles() {
        // the standing pose pitched forward as a whole about the pelvis: once its soles are
        // flat, its CoM lies beyond their toes; the start moves it inside the support by
        // the tracker's single-sole plan margin (kept where it was, it would start falling)
        let (model, table) = load_g1().unwrap();
        let mut cfg = standing_configuration(&model, &table);
        cfg.base.rotation =
            nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.3, 0.0) * cfg.base.rotation;
        cfg.base.translation.vector.z += ground_height_offset(&model, &cfg);
        let soles =
            [g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE].map(|n| model.link_index(n).unwrap());
        let start = standable_start(&model, &cfg);
        let fk = model.forward_kinematics(&start);
        let flat: Vec<Isometry3<f64>> = soles.iter().map(|&l| fk.poses[l]).collect();
        let com = model.center_of_mass(&fk).xy();
        let before = model.center_of_mass(&model.forward_kinematics(&cfg)).xy();
        let margin = crate::control::BalanceGains::default().plan_margin_m;
        let inside = crate::control::preview::support_zmp(com, &flat, margin);
        let beyond = crate::control::preview::support_zmp(before, &flat, 0.0);
        assert!(
            (before - beyond).norm() > 0.02,
            "the frame's CoM {before:?} is beyond the flattened soles by {}",
            (before - beyond).norm()
        );
        assert!(
            (com - inside).norm() < 3e-3,
            "the start's CoM {com:?} is {} m outside the support shrunk by {margin}",
            (com - inside).norm()
        );
        for &l in &soles {
            let tilt = (fk.poses[l].rotation * Vector3::z())
                .z
                .clamp(-1.0, 1.0)
                .acos();
            assert!(tilt < 0.01 && fk.poses[l].translation.vector.z.abs() < 2e-3);
        }
    }
}
