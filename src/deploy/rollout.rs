//! One closed-loop rollout: planner → generator (trim, blend, feedback) → tracker → physics,
//! with the paper's metrics and the scenario's success criteria.

use std::time::Instant;

use nalgebra::{Isometry3, Quaternion, UnitQuaternion, Vector3};
use rand::SeedableRng;

use super::perturb::DrawnPerturbations;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::failure::{CriterionFailure, RolloutFailure};
use super::pipeline::{make_generator, Pipeline};
use super::{ReferenceSource, Variant};
use crate::control::{BalanceGains, GravityFeedForward};
use crate::deploy::episode::{frame_mpjpe_root_relative_cm, TickRecord};
use crate::deploy::fall::{fall_of, tilt_deg};
use crate::generator::{EeFrame, SupportSchedule};
use crate::ik::{IkSolver, IkTargets, IkWeights, SoleTarget};
use crate::interface::{JointCommand, MeasuredState, Tracker};
use crate::metrics;
use crate::motion::{Motion, Reference};
use crate::robot::standing::{ground_height_offset, standing_configuration};
use crate::robot::{g1_frames, ActuatorTable, Configuration, RobotModel};
use crate::scenario::{EeScript, GripperAction, Scenario, SuccessSpec};
use crate::sim::{RobotSim, SimConfig};
use crate::trackers::{make_tracker_with_gains, TrackerKind};

/// Everything one rollout needs.
pub struct RolloutSetup<'a> {
    /// The robot model.
    pub model: &'a RobotModel,
    /// Its actuators.
    pub table: &'a ActuatorTable,
    /// Physics settings.
    pub sim: &'a SimConfig,
    /// The tracker.
    pub tracker: TrackerKind,
    /// The balance tracker's gains (none: the defaults; the other trackers ignore them).
    pub balance_gains: Option<&'a BalanceGains>,
    /// The scenario.
    pub scenario: &'a Scenario,
    /// The method.
    pub variant: &'a Variant,
    /// The rollout's seed (planner noise, initial-state noise, generator noise).
    pub seed: u64,
    /// Control rate (Hz).
    pub control_hz: f64,
}

/// The paper's per-rollout metrics (each averaged over the rollout's control ticks, 50 Hz).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RolloutMetrics {
    /// EE position error against the anchored DP targets, mean of both hands (cm).
    pub ee_pos_cm: f64,
    /// EE velocity error (backward differences), mean of both hands (cm/s).
    pub ee_vel_cm_s: f64,
    /// EE orientation error, mean of both hands (deg).
    pub ee_orient_deg: f64,
    /// Foot slip from the physics: mean horizontal ankle speed while the sole carries more
    /// than 5 % of the robot's weight, mean over the feet that had such a tick (cm/s); none
    /// when neither foot had one.
    pub foot_slip_cm_s: Option<f64>,
    /// Foot slip by the paper's inferred-stance rule (ankle below 8 cm and slower than
    /// 0.1 m/s, so at most 10 cm/s per tick), mean over the feet with a stance tick (cm/s).
    #[serde(default)]
    pub foot_slip_inferred_cm_s: Option<f64>,
    /// Feet without a loaded tick (0-2): left out of `foot_slip_cm_s`, never counted as 0.
    #[serde(default)]
    pub feet_without_stance: usize,
    /// Root-relative MPJPE of the execution against the method's own reference (cm); none
    /// for methods without a whole-body reference.
    pub mpjpe_cm: Option<f64>,
    /// Joint rotation error against the method's own reference (deg); none likewise.
    pub joint_rot_deg: Option<f64>,
    /// EE position error of the reference itself against the anchored targets, its hands
    /// placed in the world by its own root (cm): what the method asked for, before the
    /// tracker; none for methods without a whole-body reference.
    #[serde(default)]
    pub reference_ee_pos_cm: Option<f64>,
}

/// What one rollout gave.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RolloutResult {
    /// Scenario name.
    pub scenario: String,
    /// Variant name.
    pub variant: String,
    /// Tracker name (as suite files spell it).
    #[serde(default)]
    pub tracker: String,
    /// Rollout index within its cell.
    pub index: usize,
    /// Seed.
    pub seed: u64,
    /// Task success: every criterion held and the robot stayed upright.
    pub success: bool,
    /// The robot stayed upright throughout.
    pub upright: bool,
    /// Time of the fall (s).
    pub fall_time_s: Option<f64>,
    /// Why the rollout failed (first reason), if it did.
    pub failure: Option<RolloutFailure>,
    /// Whether the rollout ran to its end (no physics blow-up, generator error or panic).
    pub completed: bool,
    /// The metrics (over the ticks before a fall); none when the rollout did not run.
    pub metrics: Option<RolloutMetrics>,
    /// Simulated seconds.
    pub sim_seconds: f64,
    /// Generator calls.
    pub generator_calls: usize,
    /// Gripper events that closed on nothing.
    pub missed_grasps: usize,
    /// When a tracker with modes (`hybrid`) switched (s); none for the others.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub switch_times_s: Option<Vec<f64>>,
    /// Wall time of the rollout (s); not part of deterministic outputs.
    #[serde(skip_serializing, default)]
    pub wall_s: f64,
    /// Mean generator wall time per call (s); not part of deterministic outputs.
    #[serde(skip_serializing, default)]
    pub generator_wall_s: f64,
    /// The generator's wall time of each call (s), the measured replan latency; not part of
    /// deterministic outputs.
    #[serde(skip_serializing, default)]
    pub generator_call_wall_s: Vec<f64>,
    /// The measured whole-body motion at 30 Hz (root + joints, up to the end or the fall),
    /// for set-level metrics (FID); not serialized.
    #[serde(skip)]
    pub executed: Vec<Configuration>,
}

impl RolloutResult {
    /// Whether the rollout's metrics count: it stayed upright throughout, did not error
    /// and has metrics.
    pub fn measured(&self) -> bool {
        self.upright
            && self.metrics.is_some()
            && !self.failure.as_ref().is_some_and(RolloutFailure::is_error)
    }

    /// Whether the rollout fell within `window_s` after a tracker switch.
    pub fn fell_after_switch(&self, window_s: f64) -> bool {
        match (self.fall_time_s, &self.switch_times_s) {
            (Some(fall), Some(switches)) => switches
                .iter()
                .any(|&t| t <= fall + 1e-9 && fall - t <= window_s),
            _ => false,
        }
    }

    /// A result for `setup` that has not run (not upright, no metrics, no failure yet).
    pub fn not_run(setup: &RolloutSetup<'_>) -> Self {
        Self {
            scenario: setup.scenario.name.clone(),
            variant: setup.variant.name.clone(),
            tracker: setup.tracker.name().to_string(),
            index: 0,
            seed: setup.seed,
            success: false,
            upright: false,
            fall_time_s: None,
            failure: None,
            completed: false,
            metrics: None,
            sim_seconds: 0.0,
            generator_calls: 0,
            missed_grasps: 0,
            switch_times_s: None,
            wall_s: 0.0,
            generator_wall_s: 0.0,
            generator_call_wall_s: Vec::new(),
            executed: Vec::new(),
        }
    }
}

/// What an observer sees at each control tick.
pub struct RolloutTick<'a> {
    /// Measured state, reference, command and contacts (as in episodes).
    pub tick: TickRecord<'a>,
    /// The anchored EE targets at this tick.
    pub ee_targets: EeFrame,
    /// The executed hand EE poses.
    pub ee_executed: [Isometry3<f64>; 2],
    /// The look-ahead samples of the last generator call (world positions, both hands).
    pub look_ahead: &'a [[Vector3<f64>; 2]],
    /// Scene objects: name and pose.
    pub objects: Vec<(String, Isometry3<f64>)>,
}

fn quat(q: &UnitQuaternion<f64>) -> Quaternion<f64> {
    *q.quaternion()
}

/// Per-tick series collected for the metrics.
#[derive(Default)]
struct Series {
    target_pos: [Vec<Vector3<f64>>; 2],
    exec_pos: [Vec<Vector3<f64>>; 2],
    target_rot: [Vec<Quaternion<f64>>; 2],
    exec_rot: [Vec<Quaternion<f64>>; 2],
    ankles: [Vec<Vector3<f64>>; 2],
    /// Measured normal force on each sole (N).
    sole_force_n: [Vec<f64>; 2],
    /// The robot's weight (N).
    weight_n: f64,
    mpjpe: Vec<f64>,
    /// The reference's own hand positions (world).
    ref_pos: [Vec<Vector3<f64>>; 2],
    ref_q: Vec<Vec<f64>>,
    exec_q: Vec<Vec<f64>>,
}

impl Series {
    /// Records a tick's EE targets and executed poses, ankles and sole forces.
    fn push(
        &mut self,
        targets: &[Isometry3<f64>; 2],
        executed: &[Isometry3<f64>; 2],
        ankles: &[Isometry3<f64>; 2],
        measured: &MeasuredState,
    ) {
        for h in 0..2 {
            self.target_pos[h].push(targets[h].translation.vector);
            self.exec_pos[h].push(executed[h].translation.vector);
            self.target_rot[h].push(quat(&targets[h].rotation));
            self.exec_rot[h].push(quat(&executed[h].rotation));
            self.ankles[h].push(ankles[h].translation.vector);
            self.sole_force_n[h].push(measured.feet[h].normal_force_n.max(0.0));
        }
    }

    /// Records a tick's whole-body figures against the reference (not for the direct-EE IK,
    /// which has no whole-body reference).
    fn push_whole_body(
        &mut self,
        model: &RobotModel,
        measured: &MeasuredState,
        reference: &Reference,
        hands: [usize; 2],
    ) {
        self.mpjpe.push(frame_mpjpe_root_relative_cm(
            model,
            &measured.config,
            &reference.config,
        ));
        let fk = model.forward_kinematics(&reference.config);
        for h in 0..2 {
            self.ref_pos[h].push(fk.poses[hands[h]].translation.vector);
        }
        self.ref_q.push(reference.config.q.clone());
        self.exec_q.push(measured.config.q.clone());
    }

    fn metrics(&self, fps: f64, whole_body: bool) -> Result<RolloutMetrics, metrics::MetricError> {
        let mut m = RolloutMetrics::default();
        let (mut loaded, mut inferred) = (Vec::new(), Vec::new());
        for h in 0..2 {
            let p = metrics::ee::position_error_cm(&self.target_pos[h], &self.exec_pos[h])?;
            let v = metrics::ee::velocity_error_cm_s(&self.target_pos[h], &self.exec_pos[h], fps)?;
            let o = metrics::ee::orientation_error_deg(&self.target_rot[h], &self.exec_rot[h])?;
            m.ee_pos_cm += 0.5 * metrics::aggregate::mean_over_frames("ee pos", &p)?;
            m.ee_vel_cm_s += 0.5 * metrics::aggregate::mean_over_frames("ee vel", &v)?;
            m.ee_orient_deg += 0.5 * metrics::aggregate::mean_over_frames("ee orient", &o)?;
            let stance =
                metrics::foot::contact_labels_from_force(&self.sole_force_n[h], self.weight_n)?;
            match metrics::foot::foot_slip(&self.ankles[h], &stance, fps)? {
                Some(f) => loaded.push(f.slip_cm_s),
                None => m.feet_without_stance += 1,
            }
            let labels = metrics::foot::contact_labels(&self.ankles[h], fps)?;
            if let Some(f) = metrics::foot::foot_slip(&self.ankles[h], &labels, fps)? {
                inferred.push(f.slip_cm_s);
            }
        }
        let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        m.foot_slip_cm_s = mean(&loaded);
        m.foot_slip_inferred_cm_s = mean(&inferred);
        if whole_body {
            m.mpjpe_cm = Some(metrics::aggregate::mean_over_frames("mpjpe", &self.mpjpe)?);
            let jr = metrics::pose::joint_rotation_error_deg(&self.ref_q, &self.exec_q)?;
            m.joint_rot_deg = Some(metrics::aggregate::mean_over_frames("joint rot", &jr)?);
            let mut reference = 0.0;
            for h in 0..2 {
                let p = metrics::ee::position_error_cm(&self.target_pos[h], &self.ref_pos[h])?;
                reference += 0.5 * metrics::aggregate::mean_over_frames("reference ee pos", &p)?;
            }
            m.reference_ee_pos_cm = Some(reference);
        }
        Ok(m)
    }
}

/// The support schedule a scenario implies, from the initial soles.
pub fn support_schedule(scenario: &Scenario, soles: [Isometry3<f64>; 2]) -> SupportSchedule {
    let s = &scenario.support;
    if s.kind != "walk" {
        return SupportSchedule::double_support(soles);
    }
    let mut sched = SupportSchedule::walk(
        soles,
        s.dx_m,
        s.dy_m,
        s.dyaw_deg.to_radians(),
        2,
        s.shift_s,
        s.swing_s,
    );
    for f in &mut sched.steps {
        f.lift_s += s.start_s;
        f.land_s += s.start_s;
    }
    sched
}

/// The arm-only IK behind `direct-ee`: legs held at their posture, soles planted, the CoM
/// target moving from where the CoM starts to over the soles' centre (the IK's default) in
/// [`DIRECT_EE_COM_RAMP_S`]. With the legs held only the waist can move the CoM: aimed at
/// the soles' centre from the first tick, it bent 0.52 rad in one tick (PD, 24 rollouts:
/// shelf 16/24 successes, against 24/24 with the ramp).
struct DirectEe {
    solver: IkSolver,
    soles: [Isometry3<f64>; 2],
    /// Where the centre of mass starts (x, y).
    com0: nalgebra::Vector2<f64>,
    /// Where the CoM target ends: over the soles' centre (x, y).
    com_goal: nalgebra::Vector2<f64>,
    /// Time since the start (s).
    elapsed: f64,
    config: Configuration,
}

/// How long (s) `direct-ee` takes to bring the CoM target from where the CoM starts to over
/// the soles' centre (minimum jerk).
const DIRECT_EE_COM_RAMP_S: f64 = 1.0;

impl DirectEe {
    fn new(
        model: &RobotModel,
        initial: &Configuration,
        soles: [Isometry3<f64>; 2],
    ) -> Result<Self, String> {
        let mut solver = IkSolver::new(model, initial.q.clone(), IkWeights::default())
            .map_err(|e| e.to_string())?;
        // legs (dofs 0..12) hold their posture: a posture weight 1e7 times the default
        for d in 0..12.min(solver.posture_scale.len()) {
            solver.posture_scale[d] = 1e7;
        }
        Ok(Self {
            solver,
            soles,
            com0: model
                .center_of_mass(&model.forward_kinematics(initial))
                .xy(),
            com_goal: (soles[0].translation.vector + soles[1].translation.vector).xy() * 0.5,
            elapsed: 0.0,
            config: initial.clone(),
        })
    }

    fn step(&mut self, ee: &EeFrame, dt: f64) -> Result<Configuration, String> {
        self.elapsed += dt;
        let s = crate::generator::support::min_jerk(self.elapsed / DIRECT_EE_COM_RAMP_S);
        let targets = IkTargets {
            hands: [Some(ee.left), Some(ee.right)],
            soles: [
                SoleTarget::Stance(self.soles[0]),
                SoleTarget::Stance(self.soles[1]),
            ],
            pelvis_rotation: Some(UnitQuaternion::identity()),
            pelvis_height: None,
            pelvis_min_height: None,
            com_xy: Some(self.com0.lerp(&self.com_goal, s)),
            posture: None,
        };
        self.config = self
            .solver
            .solve_frame(&self.config, dt, &targets, 2)
            .map_err(|e| e.to_string())?;
        Ok(self.config.clone())
    }

    /// The reference of one control tick: the step's configuration, its velocity the
    /// difference from the last.
    fn reference(&mut self, ee: &EeFrame, dt: f64) -> Result<Reference, RolloutFailure> {
        let prev = self.config.clone();
        let c = self.step(ee, dt).map_err(RolloutFailure::generator)?;
        let qd = c.q.iter().zip(&prev.q).map(|(a, b)| (a - b) / dt).collect();
        Ok(Reference { config: c, qd })
    }
}

/// The model frames a rollout measures, left and right.
struct Frames {
    hands: [usize; 2],
    soles: [usize; 2],
    ankles: [usize; 2],
}

impl Frames {
    fn of(model: &RobotModel) -> Result<Self, RolloutFailure> {
        let pair = |names: [&str; 2]| {
            names
                .map(|n| model.link_index(n))
                .iter()
                .copied()
                .collect::<Option<Vec<usize>>>()
                .map(|v| [v[0], v[1]])
                .ok_or_else(|| {
                    RolloutFailure::setup(format!(
                        "model has no frame {} or {}",
                        names[0], names[1]
                    ))
                })
        };
        Ok(Self {
            hands: pair([g1_frames::LEFT_HAND, g1_frames::RIGHT_HAND])?,
            soles: pair([g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE])?,
            ankles: pair([g1_frames::LEFT_ANKLE, g1_frames::RIGHT_ANKLE])?,
        })
    }
}

/// A scenario's motion clip, lifted onto the ground.
struct Clip<'a> {
    motion: &'a Motion,
    /// The lift (m) that puts its first frame on the ground.
    dz: f64,
}

impl Clip<'_> {
    fn frame(&self, t: f64) -> Reference {
        let mut r = self.motion.reference(t);
        r.config.base.translation.vector.z += self.dz;
        r
    }
}

/// Runs one rollout. Never panics on bad physics or a failing generator: the rollout is then
/// marked failed with its reason (a panic inside is caught by the caller, see the bench).
pub fn run_rollout(
    setup: &RolloutSetup<'_>,
    observer: Option<&mut dyn FnMut(&RolloutTick<'_>)>,
) -> RolloutResult {
    let clock = Instant::now();
    let mut result = RolloutResult::not_run(setup);
    result.upright = true;
    if let Err(e) = rollout_inner(setup, &mut result, observer) {
        result.failure.get_or_insert(e);
    }
    result.success = result.failure.is_none() && result.completed && result.upright;
    result.wall_s = clock.elapsed().as_secs_f64();
    result
}

fn rollout_inner(
    setup: &RolloutSetup<'_>,
    result: &mut RolloutResult,
    mut observer: Option<&mut dyn FnMut(&RolloutTick<'_>)>,
) -> Result<(), RolloutFailure> {
    let (model, scenario, variant) = (setup.model, setup.scenario, setup.variant);
    let Frames {
        hands,
        soles: sole_links,
        ankles,
    } = Frames::of(model)?;
    let clip = scenario.loaded_motion.as_deref().map(|motion| Clip {
        motion,
        dz: ground_height_offset(model, &motion.frame(0)),
    });
    let clip_frame = |t: f64| clip.as_ref().expect("checked").frame(t);
    if variant.source == ReferenceSource::Replay && clip.is_none() {
        return Err(RolloutFailure::setup(format!(
            "the replay variant needs a scenario with a motion; {} has none",
            scenario.name
        )));
    }
    let initial = initial_configuration(setup, clip.as_ref().map(|c| c.frame(0.0).config))?;
    let fk0 = model.forward_kinematics(&initial);
    let hands0 = [fk0.poses[hands[0]], fk0.poses[hands[1]]];
    let soles0 = [fk0.poses[sole_links[0]], fk0.poses[sole_links[1]]];

    let script = match &clip {
        // the clip's own hands, unless the scenario scripts them
        Some(c) if scenario.keyframes.is_empty() && scenario.ee_samples.is_none() => {
            clip_hands(model, c.motion.len(), c.motion.fps, &clip_frame, hands)
        }
        _ => EeScript::new(scenario, hands0),
    };
    let control_dt = 1.0 / setup.control_hz;
    let ticks = (scenario.duration_s * setup.control_hz).round() as usize;
    let mut perturb =
        DrawnPerturbations::draw(scenario, setup.seed, model.links.len(), ticks, control_dt);
    let planner = perturb.planner(
        &scenario.planner,
        script,
        hands0,
        ChaCha8Rng::seed_from_u64(setup.seed ^ 0x9e37_79b9_7f4a_7c15),
    );

    let steps_per_tick = steps_per_tick(setup.sim.dt, control_dt)?;
    let (mut tracker, mut sim) = tracker_and_world(setup, &initial, control_dt, &perturb)?;

    let mut pipeline = Pipeline::new(
        planner,
        support_schedule(scenario, soles0),
        make_generator(model, variant, &initial)?,
        &initial,
    );
    pipeline.latency_spike = perturb.latency_spike;
    let mut direct = match variant.source {
        ReferenceSource::DirectEe => {
            Some(DirectEe::new(model, &initial, soles0).map_err(RolloutFailure::generator)?)
        }
        _ => None,
    };
    let replay = variant.source == ReferenceSource::Replay;

    let mut series = Series {
        weight_n: model.total_mass() * 9.81,
        ..Series::default()
    };
    let mut gripper_next = 0usize;
    let events = &scenario.gripper;

    for tick in 0..ticks {
        let t = tick as f64 * control_dt;
        let truth: MeasuredState = sim.measure();
        // what the robot's sensors read (the trackers and the generator see it; the
        // metrics keep the truth)
        let sensed;
        let measured: &MeasuredState = if perturb.noisy_sensors() {
            sensed = perturb.sensed(&truth);
            &sensed
        } else {
            &truth
        };
        if let Some(wall_s) = pipeline.advance(t, measured, model, hands, variant, setup.seed)? {
            result.generator_calls += 1;
            result.generator_call_wall_s.push(wall_s);
        }
        let (planner, stream) = (&pipeline.planner, &pipeline.stream);
        let targets = planner.target(t);
        let reference = match direct.as_mut() {
            Some(d) => d.reference(&targets, control_dt)?,
            None if replay => clip_frame(t),
            None => stream.sample(t),
        };
        if !reference.config.q.iter().all(|v| v.is_finite()) {
            return Err(RolloutFailure::generator(format!(
                "non-finite reference at t = {t:.2} s"
            )));
        }
        // the tracker may look ahead along what is already generated (the deployment's
        // reference buffer); the direct-EE IK has no future
        match direct {
            Some(_) => {}
            None if replay => tracker.look_ahead(t, &clip_frame),
            None => tracker.look_ahead(t, &|s| stream.sample(s)),
        }
        let cmd: JointCommand = perturb.command(tick, || tracker.command(&reference, measured));

        // metrics of this tick (ground truth from the simulator: the observer, not the robot)
        let exec = [sim.link_pose(hands[0]), sim.link_pose(hands[1])];
        let ankle = [sim.link_pose(ankles[0]), sim.link_pose(ankles[1])];
        series.push(&[targets.left, targets.right], &exec, &ankle, &truth);
        if direct.is_none() {
            series.push_whole_body(model, &truth, &reference, hands);
        }
        if let Some(obs) = observer.as_mut() {
            obs(&RolloutTick {
                tick: TickRecord {
                    measured: &truth,
                    reference: &reference,
                    command: &cmd,
                    contacts: sim.ground_contacts(),
                    telemetry: tracker.telemetry(),
                },
                ee_targets: targets,
                ee_executed: exec,
                look_ahead: &pipeline.look_ahead,
                objects: object_poses(&sim),
            });
        }

        sim.apply_command(&cmd);
        result.missed_grasps +=
            apply_due_gripper_events(&mut sim, events, &mut gripper_next, t + control_dt, hands);
        perturb.push(&mut sim, t);
        step_physics(&mut sim, steps_per_tick)?;
        result.sim_seconds = sim.time();
        if let Some(fell) = fall_now(&sim) {
            result.upright = false;
            result.fall_time_s = Some(sim.time());
            result.failure = Some(fell);
            break;
        }
    }
    result.executed = std::mem::take(&mut pipeline.measured_frames);
    result.switch_times_s = tracker.switch_times().map(<[f64]>::to_vec);
    finish(setup, result, &pipeline, &series, direct.is_none(), &sim)
}

/// The rollout's figures once its ticks are run: the generator's mean wall time, the
/// metrics, and (upright to the end) the success criteria.
fn finish(
    setup: &RolloutSetup<'_>,
    result: &mut RolloutResult,
    pipeline: &Pipeline,
    series: &Series,
    whole_body: bool,
    sim: &RobotSim,
) -> Result<(), RolloutFailure> {
    result.generator_wall_s = if result.generator_calls > 0 {
        pipeline.gen_wall / result.generator_calls as f64
    } else {
        0.0
    };
    let m = series
        .metrics(setup.control_hz, whole_body)
        .map_err(|e| RolloutFailure::Metrics {
            message: e.to_string(),
        })?;
    result.metrics = Some(m);
    if !result.upright {
        return Ok(());
    }
    result.completed = true;
    if let Some(f) = unmet_criterion(setup.scenario, sim)? {
        result.failure.get_or_insert(RolloutFailure::Criterion(f));
    }
    Ok(())
}

/// The physics steps per control tick: the control period must be a whole number of them.
fn steps_per_tick(physics_dt: f64, control_dt: f64) -> Result<usize, RolloutFailure> {
    let ratio = control_dt / physics_dt;
    let steps = ratio.round() as usize;
    if steps == 0 || (ratio - steps as f64).abs() > 1e-6 {
        return Err(RolloutFailure::setup(format!(
            "physics step {physics_dt} s must divide the control period {control_dt} s"
        )));
    }
    Ok(steps)
}

/// The rollout's tracker, and its world: the robot in `initial` with the scenario's scene.
fn tracker_and_world(
    setup: &RolloutSetup<'_>,
    initial: &Configuration,
    control_dt: f64,
    perturb: &DrawnPerturbations,
) -> Result<(Box<dyn Tracker>, RobotSim), RolloutFailure> {
    let model = setup.model;
    let default_gains = BalanceGains::default();
    let tracker = make_tracker_with_gains(
        setup.tracker,
        model,
        setup.table,
        GravityFeedForward::Stance,
        control_dt,
        setup.balance_gains.unwrap_or(&default_gains),
    )
    .map_err(RolloutFailure::setup)?;
    // the simulated robot and ground may differ from what the tracker knows
    let simulated = perturb.simulated_model(model);
    let physics = perturb.simulated_physics(setup.sim);
    let mut sim = RobotSim::new(
        simulated.as_ref().unwrap_or(model),
        setup.table,
        &physics,
        initial,
    )
    .map_err(RolloutFailure::setup)?;
    sim.add_scene(setup.scenario)
        .map_err(RolloutFailure::setup)?;
    Ok((tracker, sim))
}

/// Steps the physics `steps` times; a blow-up is the rollout's divergence.
fn step_physics(sim: &mut RobotSim, steps: usize) -> Result<(), RolloutFailure> {
    for _ in 0..steps {
        sim.step().map_err(|e| RolloutFailure::Diverged {
            message: e.to_string(),
        })?;
    }
    Ok(())
}

/// A fall of the rollout (the absolute rule: a scenario's reference stays upright).
fn fall_now(sim: &RobotSim) -> Option<RolloutFailure> {
    fall_of(&sim.measure().config.base, None).map(|fall| RolloutFailure::Fell {
        time_s: sim.time(),
        pelvis_m: fall.pelvis_m,
        tilt_deg: fall.tilt_deg,
    })
}

/// The scene objects' names and poses, for an observer.
fn object_poses(sim: &RobotSim) -> Vec<(String, Isometry3<f64>)> {
    (0..sim.num_objects())
        .map(|i| (sim.object_name(i).to_string(), sim.object_pose(i)))
        .collect()
}

/// Applies the gripper events from `next` that are due before `t_end` (advancing `next`);
/// returns how many closed on nothing.
fn apply_due_gripper_events(
    sim: &mut RobotSim,
    events: &[crate::scenario::GripperEventSpec],
    next: &mut usize,
    t_end: f64,
    hands: [usize; 2],
) -> usize {
    let mut missed = 0;
    while let Some(event) = events.get(*next).filter(|e| e.t < t_end - 1e-9) {
        missed += !apply_gripper_event(sim, event, hands) as usize;
        *next += 1;
    }
    missed
}

/// Closes or opens a gripper; false for a close that grasped nothing.
fn apply_gripper_event(
    sim: &mut RobotSim,
    event: &crate::scenario::GripperEventSpec,
    hands: [usize; 2],
) -> bool {
    let h = event.hand.index();
    match event.action {
        GripperAction::Close => sim
            .gripper_close(h, hands[h], event.grasp_radius_m)
            .is_some(),
        GripperAction::Open => {
            sim.gripper_open(h);
            true
        }
    }
}

/// The rollout's start: the standing pose (or the scenario clip's first frame, `clip_start`)
/// with seeded joint noise, on the ground.
fn initial_configuration(
    setup: &RolloutSetup<'_>,
    clip_start: Option<Configuration>,
) -> Result<Configuration, RolloutFailure> {
    let (model, scenario) = (setup.model, setup.scenario);
    let mut initial = clip_start.unwrap_or_else(|| standing_configuration(model, setup.table));
    if scenario.initial.joint_noise_rad > 0.0 {
        let mut rng = ChaCha8Rng::seed_from_u64(setup.seed ^ 0x1b87_3593);
        let n =
            Normal::new(0.0, scenario.initial.joint_noise_rad).map_err(RolloutFailure::setup)?;
        for (d, q) in initial.q.iter_mut().enumerate() {
            let lim = model.joints[model.dof_joints[d]].limits;
            *q = (*q + n.sample(&mut rng)).clamp(lim.lower, lim.upper);
        }
        initial.base.translation.vector.z += ground_height_offset(model, &initial);
    }
    Ok(initial)
}

/// The EE script of a clip's own hands: their poses at each of its `frames`.
fn clip_hands(
    model: &RobotModel,
    frames: usize,
    fps: f64,
    clip_frame: &dyn Fn(f64) -> Reference,
    hands: [usize; 2],
) -> EeScript {
    let mut samples: [Vec<(f64, Isometry3<f64>)>; 2] = [Vec::new(), Vec::new()];
    for k in 0..frames {
        let t = k as f64 / fps;
        let fk = model.forward_kinematics(&clip_frame(t).config);
        for h in 0..2 {
            samples[h].push((t, fk.poses[hands[h]]));
        }
    }
    EeScript::from_samples(samples)
}

/// The first of the scenario's success criteria the end state does not meet, if any (all
/// are checked: a criterion naming no object is an error wherever it stands).
fn unmet_criterion(
    scenario: &Scenario,
    sim: &RobotSim,
) -> Result<Option<CriterionFailure>, RolloutFailure> {
    let mut first = None;
    for c in &scenario.success {
        let failed = match c {
            SuccessSpec::DrawerClosed {
                object,
                tolerance_m,
            } => {
                let i = sim
                    .object_index(object)
                    .ok_or_else(|| RolloutFailure::setup(format!("no drawer {object}")))?;
                let open = sim.drawer_opening(i).unwrap_or(f64::INFINITY);
                (open > *tolerance_m).then(|| CriterionFailure::DrawerOpen {
                    object: object.clone(),
                    open_m: open,
                    tolerance_m: *tolerance_m,
                })
            }
            SuccessSpec::ObjectInRegion {
                object,
                min,
                max,
                max_tilt_deg,
            } => {
                let i = sim
                    .object_index(object)
                    .ok_or_else(|| RolloutFailure::setup(format!("no object {object}")))?;
                let p = sim.object_pose(i);
                let v = p.translation.vector;
                let inside = (0..3).all(|a| v[a] >= min[a] && v[a] <= max[a]);
                let tilt = tilt_deg(&p);
                if (0..2).any(|h| sim.held_object(h) == Some(i)) {
                    Some(CriterionFailure::StillHeld {
                        object: object.clone(),
                    })
                } else if !inside {
                    Some(CriterionFailure::OutsideRegion {
                        object: object.clone(),
                        position: [v.x, v.y, v.z],
                    })
                } else if max_tilt_deg.is_some_and(|m| tilt > m) {
                    Some(CriterionFailure::Tilted {
                        object: object.clone(),
                        tilt_deg: tilt,
                    })
                } else {
                    None
                }
            }
        };
        first = first.or(failed);
    }
    Ok(first)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deploy::feedback_frame;

    #[test]
    fn feedback_takes_joints_and_tilt_from_the_measurement_and_the_rest_from_the_reference() {
        let reference = Configuration {
            base: Isometry3::from_parts(
                nalgebra::Translation3::new(1.0, 2.0, 0.8),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
            ),
            q: vec![0.1; 3],
        };
        let measured = Configuration {
            base: Isometry3::from_parts(
                nalgebra::Translation3::new(1.1, 1.9, 0.7),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7)
                    * UnitQuaternion::from_euler_angles(0.05, -0.1, 0.0),
            ),
            q: vec![0.3; 3],
        };
        // with the root: the measured frame whole
        assert_eq!(feedback_frame(&reference, &measured, true), measured);
        let f = feedback_frame(&reference, &measured, false);
        assert_eq!(f.q, measured.q);
        assert_eq!(f.base.translation, reference.base.translation);
        let (r, p, y) = f.base.rotation.euler_angles();
        assert!((y - 0.5).abs() < 1e-9, "yaw from the reference: {y}");
        // tilt (the angle of the pelvis z axis) from the measurement
        let tilt = |q: &UnitQuaternion<f64>| (q * Vector3::z()).z.acos();
        assert!(
            (tilt(&f.base.rotation) - tilt(&measured.base.rotation)).abs() < 1e-9,
            "{r} {p}"
        );
    }

    #[test]
    fn direct_ee_starts_from_the_initial_state_and_brings_the_com_over_the_soles() {
        // the hands held where they start: the first reference frames stay at the initial
        // state (the CoM target used to jump to the soles' centre, 3.3 cm ahead of the
        // standing CoM, and the first tick bent the waist 0.52 rad), and the CoM arrives over
        // the soles' centre once the ramp is over
        let (model, table) = crate::robot::load_g1().unwrap();
        let initial = standing_configuration(&model, &table);
        let fk = model.forward_kinematics(&initial);
        let link = |n: &str| model.link_index(n).unwrap();
        let soles = [
            fk.poses[link(g1_frames::LEFT_SOLE)],
            fk.poses[link(g1_frames::RIGHT_SOLE)],
        ];
        let hands = EeFrame {
            left: fk.poses[link(g1_frames::LEFT_HAND)],
            right: fk.poses[link(g1_frames::RIGHT_HAND)],
        };
        let com = |c: &Configuration| model.center_of_mass(&model.forward_kinematics(c)).xy();
        let centre = (soles[0].translation.vector + soles[1].translation.vector).xy() * 0.5;
        assert!(
            (com(&initial) - centre).norm() > 0.02,
            "the test needs a CoM off centre"
        );
        let mut direct = DirectEe::new(&model, &initial, soles).unwrap();
        let dt = 0.02;
        let first = direct.step(&hands, dt).unwrap();
        let largest = |a: &Configuration, b: &Configuration| {
            a.q.iter()
                .zip(&b.q)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
        };
        assert!(
            largest(&first, &initial) < 0.01,
            "first tick moved a joint {} rad",
            largest(&first, &initial)
        );
        let mut prev = first;
        let mut worst_tick = 0.0_f64;
        for _ in 0..((DIRECT_EE_COM_RAMP_S + 0.5) / dt) as usize {
            let c = direct.step(&hands, dt).unwrap();
            worst_tick = worst_tick.max(largest(&c, &prev));
            prev = c;
        }
        // (the ramp moves the waist pitch at most 0.021 rad per tick; at its limit, 0.52 rad,
        // the IK turns the waist yaw for the last millimetres, up to 0.052 rad per tick)
        assert!(worst_tick < 0.1, "a tick moved a joint {worst_tick} rad");
        let off = (com(&prev) - centre).norm();
        assert!(
            off < 0.005,
            "CoM {off} m off the soles' centre after the ramp"
        );
    }
}
