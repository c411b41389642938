//! The holosoma policies as [`Tracker`]s: each control tick builds the observation from the
//! measured state, runs the file, and commands `default + scale x action` through the
//! file's PD gains (velocity target 0, no feed-forward), held by the inner PD at the physics
//! rate with torques clipped at the effort limits.

use std::time::Instant;

use nalgebra::UnitQuaternion;

use super::obs::{self, GaitPhase, LocoInputs, TrackInputs};
use super::{holosoma_default_pose, JointMap, OnnxPolicy, PolicyError, ACTION_CLIP, POLICY_HZ};
use crate::interface::{JointCommand, MeasuredState, Reference, Tracker};
use crate::robot::{Configuration, RobotModel};

/// A planar velocity command in the robot's heading frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct VelocityCommand {
    /// Forward velocity (m/s).
    pub vx: f64,
    /// Leftward velocity (m/s).
    pub vy: f64,
    /// Yaw rate (rad/s, counter-clockwise).
    pub yaw_rate: f64,
}

/// Shared parts of both policy trackers: the file, its joint map, gains, default pose,
/// action scale and the last raw action.
struct PolicyCore {
    name: String,
    policy: OnnxPolicy,
    map: JointMap,
    /// Default pose, policy order.
    default_q: Vec<f64>,
    /// Action scale per policy joint.
    scale: Vec<f64>,
    /// Gains, model order.
    kp: Vec<f64>,
    kd: Vec<f64>,
    effort: Vec<f64>,
    /// Last raw clipped action, policy order.
    last_action: Vec<f64>,
    inference_s: f64,
    inference_calls: u64,
}

impl PolicyCore {
    fn new(name: &str, policy: OnnxPolicy, model: &RobotModel) -> Result<Self, PolicyError> {
        let map = JointMap::new(&policy.path, &policy.metadata.dof_names, model)?;
        let default_q = map.to_policy(&holosoma_default_pose(model));
        let kp = map.to_model(&policy.metadata.kp);
        let kd = map.to_model(&policy.metadata.kd);
        let effort: Vec<f64> = model
            .dof_joints
            .iter()
            .map(|&j| model.joints[j].limits.effort)
            .collect();
        let n = map.len();
        Ok(Self {
            name: name.to_string(),
            policy,
            map,
            default_q,
            scale: vec![0.0; n],
            kp,
            kd,
            effort,
            last_action: vec![0.0; n],
            inference_s: 0.0,
            inference_calls: 0,
        })
    }

    /// Joint positions relative to the default pose and joint velocities, policy order.
    fn joint_terms(&self, m: &MeasuredState) -> (Vec<f64>, Vec<f64>) {
        let q = self.map.to_policy(&m.config.q);
        let rel = q.iter().zip(&self.default_q).map(|(a, b)| a - b).collect();
        (rel, self.map.to_policy(&m.qd))
    }

    fn run(&mut self, inputs: &[&[f32]]) -> Result<Vec<Vec<f32>>, PolicyError> {
        let t = Instant::now();
        let out = self.policy.run(inputs);
        self.inference_s += t.elapsed().as_secs_f64();
        self.inference_calls += 1;
        out
    }

    /// Stores the clipped raw action and returns the joint command it makes.
    fn command_from_action(&mut self, action: &[f32]) -> JointCommand {
        self.last_action = action
            .iter()
            .map(|&a| (a as f64).clamp(-ACTION_CLIP, ACTION_CLIP))
            .collect();
        let target: Vec<f64> = self
            .last_action
            .iter()
            .zip(&self.default_q)
            .zip(&self.scale)
            .map(|((a, d), s)| d + s * a)
            .collect();
        let n = target.len();
        JointCommand {
            q: self.map.to_model(&target),
            qd: vec![0.0; n],
            kp: self.kp.clone(),
            kd: self.kd.clone(),
            tau_ff: vec![0.0; n],
        }
    }

    /// Holds the measured joints with the file's gains (used after a failed inference, so a
    /// rollout ends as a fall or an error, never with stale targets).
    fn hold(&self, m: &MeasuredState) -> JointCommand {
        let n = m.config.q.len();
        JointCommand {
            q: m.config.q.clone(),
            qd: vec![0.0; n],
            kp: self.kp.clone(),
            kd: self.kd.clone(),
            tau_ff: vec![0.0; n],
        }
    }

    fn mean_inference_us(&self) -> f64 {
        if self.inference_calls == 0 {
            0.0
        } else {
            1e6 * self.inference_s / self.inference_calls as f64
        }
    }
}

/// The locomotion policy (`ppo_g1_29dof.onnx`): walks at the [`VelocityCommand`] set with
/// [`LocoPolicyTracker::set_command`]; the reference passed to [`Tracker::command`] is not
/// read.
pub struct LocoPolicyTracker {
    core: PolicyCore,
    command: VelocityCommand,
    phase: GaitPhase,
    last_obs: Vec<f32>,
    error: Option<PolicyError>,
    /// Policy-order joints observed at the policy's own targets (see
    /// [`LocoPolicyTracker::observe_as_commanded`]).
    observed_as_commanded: Vec<usize>,
}

/// Action scale of the locomotion policies (the package's locomotion task config).
pub const LOCO_ACTION_SCALE: f64 = 0.25;

impl LocoPolicyTracker {
    /// Checks `policy` (input `actor_obs` [1, 100], output `action` [1, n], n joints that map
    /// onto `model`) and builds the tracker at zero command.
    pub fn new(policy: OnnxPolicy, model: &RobotModel) -> Result<Self, PolicyError> {
        let n = policy.metadata.dof_names.len();
        policy.expect_tensor(false, "actor_obs", &[1, 3 * n + 13])?;
        policy.expect_tensor(true, "action", &[1, n])?;
        if policy.inputs.len() != 1 {
            return Err(crate::onnx::OnnxError::Shape {
                file: policy.path.clone(),
                tensor: policy.inputs[1].name.clone(),
                message: "a locomotion policy takes one input, actor_obs".into(),
            }
            .into());
        }
        let mut core = PolicyCore::new("loco-policy", policy, model)?;
        core.scale = vec![LOCO_ACTION_SCALE; n];
        Ok(Self {
            core,
            command: VelocityCommand::default(),
            phase: GaitPhase::new(POLICY_HZ, 1.0),
            last_obs: Vec::new(),
            error: None,
            observed_as_commanded: Vec::new(),
        })
    }

    /// Shows the policy the model dofs `dofs` at the targets it commanded, at rest, instead
    /// of as measured: for joints another controller drives (arms following a reference),
    /// whose measured positions the policy never saw in training.
    pub fn observe_as_commanded(&mut self, dofs: &[usize]) {
        self.observed_as_commanded = self
            .core
            .map
            .model_dof
            .iter()
            .enumerate()
            .filter(|(_, d)| dofs.contains(d))
            .map(|(i, _)| i)
            .collect();
    }

    /// Sets the command used from the next tick on.
    pub fn set_command(&mut self, command: VelocityCommand) {
        self.command = command;
    }

    /// The command in force.
    pub fn command_in_force(&self) -> VelocityCommand {
        self.command
    }

    /// The last observation fed to the policy.
    pub fn last_observation(&self) -> &[f32] {
        &self.last_obs
    }

    /// The first inference error, if any (the tracker then holds the joints where they are).
    pub fn error(&self) -> Option<&PolicyError> {
        self.error.as_ref()
    }

    /// Mean wall time of one inference (µs).
    pub fn inference_us(&self) -> f64 {
        self.core.mean_inference_us()
    }

    /// The observation for `measured` under the current command and phase (advances the
    /// phase as one policy step does).
    pub fn observe(&mut self, measured: &MeasuredState) -> Vec<f32> {
        let c = self.command;
        self.phase.update([c.vx, c.vy], c.yaw_rate);
        let (gyro, gravity) =
            obs::imu_terms(&measured.config.base.rotation, &measured.base_ang_vel);
        let (mut pos, mut vel) = self.core.joint_terms(measured);
        // joints another controller drives: the policy is shown its own targets, at rest
        for &i in &self.observed_as_commanded {
            pos[i] = self.core.scale[i] * self.core.last_action[i];
            vel[i] = 0.0;
        }
        obs::loco_observation(&LocoInputs {
            last_action: &self.core.last_action,
            gyro,
            projected_gravity: gravity,
            command_lin: [c.vx, c.vy],
            command_ang: c.yaw_rate,
            phase: self.phase.phase,
            dof_pos_rel: &pos,
            dof_vel: &vel,
        })
    }
}

impl Tracker for LocoPolicyTracker {
    fn name(&self) -> &str {
        &self.core.name
    }

    fn command(&mut self, _reference: &Reference, measured: &MeasuredState) -> JointCommand {
        if self.error.is_some() {
            return self.core.hold(measured);
        }
        let o = self.observe(measured);
        let result = self.core.run(&[&o]);
        self.last_obs = o;
        match result {
            Ok(out) => self.core.command_from_action(&out[0]),
            Err(e) => {
                self.error = Some(e);
                self.core.hold(measured)
            }
        }
    }

    fn effort(&self) -> &[f64] {
        &self.core.effort
    }
}

/// One frame of the clip a tracking file embeds.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipFrame {
    /// Joint positions, model order (rad).
    pub q: Vec<f64>,
    /// Joint velocities, model order (rad/s).
    pub qd: Vec<f64>,
    /// Reference body (torso) position, world (m).
    pub ref_pos: nalgebra::Vector3<f64>,
    /// Reference body (torso) orientation, world.
    pub ref_quat: UnitQuaternion<f64>,
}

/// The whole-body tracking policy (`ppo_g1_29dof_dancing.onnx`): plays the clip embedded in
/// the file from its first frame, one frame per tick; the reference passed to
/// [`Tracker::command`] is not read.
pub struct TrackPolicyTracker {
    core: PolicyCore,
    model: RobotModel,
    torso_link: usize,
    /// Frame index fed as `time_step` at the next tick.
    time_step: usize,
    frames: usize,
    /// joint_pos and joint_vel from the last call, policy order.
    motion_command: Vec<f64>,
    ref_quat: UnitQuaternion<f64>,
    motion_yaw0: f64,
    robot_yaw0: Option<f64>,
    last_obs: Vec<f32>,
    error: Option<PolicyError>,
}

/// The package's fixed rule for tracking files without an `action_scale` entry: 0.25 x
/// effort / kp per joint.
pub fn track_action_scale(effort: &[f64], kp: &[f64]) -> Vec<f64> {
    effort
        .iter()
        .zip(kp)
        .map(|(e, k)| if *k > 0.0 { 0.25 * e / k } else { 0.0 })
        .collect()
}

impl TrackPolicyTracker {
    /// Checks `policy` (inputs `obs` [1, 5n + 9] and `time_step` [1, 1]; outputs `actions`,
    /// `joint_pos`, `joint_vel` [1, n], `ref_quat_xyzw` [1, 4]; the clip length from the
    /// table `joint_pos` gathers from) and reads the clip's first frame.
    pub fn new(policy: OnnxPolicy, model: &RobotModel) -> Result<Self, PolicyError> {
        let n = policy.metadata.dof_names.len();
        policy.expect_tensor(false, "obs", &[1, 5 * n + 9])?;
        policy.expect_tensor(false, "time_step", &[1, 1])?;
        for (name, shape) in [
            ("actions", vec![1, n]),
            ("joint_pos", vec![1, n]),
            ("joint_vel", vec![1, n]),
            ("ref_pos_xyz", vec![1, 3]),
            ("ref_quat_xyzw", vec![1, 4]),
        ] {
            policy.expect_tensor(true, name, &shape)?;
        }
        let frames = policy
            .clip_frames
            .ok_or_else(|| crate::onnx::OnnxError::Shape {
                file: policy.path.clone(),
                tensor: "joint_pos".into(),
                message: "not gathered from a constant table: the clip length is unknown".into(),
            })?;
        let torso_link = model
            .link_index("torso_link")
            .ok_or_else(|| PolicyError::Joints {
                file: policy.path.clone(),
                message: format!(
                    "{} has no torso_link, the policy's reference body",
                    model.source.display()
                ),
            })?;
        let mut core = PolicyCore::new("track-policy", policy, model)?;
        core.scale = match core.policy.metadata.action_scale.clone() {
            Some(s) if s.len() == n => s,
            Some(s) if s.len() == 1 => vec![s[0]; n],
            Some(s) => {
                return Err(PolicyError::Metadata {
                    file: core.policy.path.clone(),
                    key: "action_scale".into(),
                    message: format!("{} values for {n} joints (1 or {n})", s.len()),
                })
            }
            None => {
                // the package's fallback: 0.25 x the training's effort / kp
                let names = &core.policy.metadata.dof_names;
                let effort: Vec<f64> = names
                    .iter()
                    .map(|j| {
                        super::holosoma_g1_effort(j).ok_or_else(|| PolicyError::Metadata {
                            file: core.policy.path.clone(),
                            key: "action_scale".into(),
                            message: format!(
                                "missing, and {j} has no G1 training effort to derive it from"
                            ),
                        })
                    })
                    .collect::<Result<_, _>>()?;
                track_action_scale(&effort, &core.policy.metadata.kp)
            }
        };
        let mut t = Self {
            core,
            model: model.clone(),
            torso_link,
            time_step: 0,
            frames,
            motion_command: Vec::new(),
            ref_quat: UnitQuaternion::identity(),
            motion_yaw0: 0.0,
            robot_yaw0: None,
            last_obs: Vec::new(),
            error: None,
        };
        // as the package: the first motion command is the file's answer at time_step 0 to
        // a zero observation
        let zeros = vec![0.0f32; 5 * n + 9];
        let out = run_track(&t.core.policy, &zeros, 0)?;
        t.absorb_reference(&out);
        t.motion_yaw0 = obs::yaw_of(&t.ref_quat);
        Ok(t)
    }

    fn absorb_reference(&mut self, out: &[Vec<f32>]) {
        let p = &self.core.policy;
        let get = |name: &str| &out[p.output_index(name).expect("checked at load")];
        self.motion_command = get("joint_pos")
            .iter()
            .chain(get("joint_vel").iter())
            .map(|&v| v as f64)
            .collect();
        let q = get("ref_quat_xyzw");
        self.ref_quat = UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
            q[3] as f64,
            q[0] as f64,
            q[1] as f64,
            q[2] as f64,
        ));
    }

    /// Number of frames of the embedded clip (50 Hz).
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Frame `t` of the embedded clip (clamped to its last frame, as the file does).
    pub fn clip_frame(&self, t: usize) -> Result<ClipFrame, PolicyError> {
        let n = self.core.map.len();
        let zeros = vec![0.0f32; 5 * n + 9];
        let out = run_track(&self.core.policy, &zeros, t)?;
        let p = &self.core.policy;
        let get = |name: &str| {
            out[p.output_index(name).expect("checked at load")]
                .iter()
                .map(|&v| v as f64)
                .collect::<Vec<f64>>()
        };
        let pos = get("ref_pos_xyz");
        let quat = get("ref_quat_xyzw");
        Ok(ClipFrame {
            q: self.core.map.to_model(&get("joint_pos")),
            qd: self.core.map.to_model(&get("joint_vel")),
            ref_pos: nalgebra::Vector3::new(pos[0], pos[1], pos[2]),
            ref_quat: UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
                quat[3], quat[0], quat[1], quat[2],
            )),
        })
    }

    /// The robot configuration of clip frame `t`: its joints, and the pelvis placed so the
    /// torso has the clip's reference pose.
    pub fn clip_configuration(&self, t: usize) -> Result<Configuration, PolicyError> {
        let f = self.clip_frame(t)?;
        let at_origin = Configuration {
            base: nalgebra::Isometry3::identity(),
            q: f.q,
        };
        let torso_in_pelvis = self.model.forward_kinematics(&at_origin).poses[self.torso_link];
        let torso = nalgebra::Isometry3::from_parts(f.ref_pos.into(), f.ref_quat);
        Ok(Configuration {
            base: torso * torso_in_pelvis.inverse(),
            q: at_origin.q,
        })
    }

    /// The frame index the next tick plays.
    pub fn time_step(&self) -> usize {
        self.time_step
    }

    /// The last observation fed to the policy.
    pub fn last_observation(&self) -> &[f32] {
        &self.last_obs
    }

    /// The first inference error, if any (the tracker then holds the joints where they are).
    pub fn error(&self) -> Option<&PolicyError> {
        self.error.as_ref()
    }

    /// Mean wall time of one inference (µs).
    pub fn inference_us(&self) -> f64 {
        self.core.mean_inference_us()
    }

    fn robot_torso(&self, measured: &MeasuredState) -> UnitQuaternion<f64> {
        self.model.forward_kinematics(&measured.config).poses[self.torso_link].rotation
    }

    /// The observation for `measured` (the robot's start yaw is taken at the first call).
    pub fn observe(&mut self, measured: &MeasuredState) -> Vec<f32> {
        let torso = self.robot_torso(measured);
        let robot_yaw0 = *self.robot_yaw0.get_or_insert_with(|| obs::yaw_of(&torso));
        let ref_ori_b = obs::motion_ref_ori_b(&torso, robot_yaw0, &self.ref_quat, self.motion_yaw0);
        let (gyro, _) = obs::imu_terms(&measured.config.base.rotation, &measured.base_ang_vel);
        let (pos, vel) = self.core.joint_terms(measured);
        obs::track_observation(&TrackInputs {
            last_action: &self.core.last_action,
            gyro,
            dof_pos_rel: &pos,
            dof_vel: &vel,
            motion_command: &self.motion_command,
            ref_ori_b,
        })
    }
}

/// Runs a tracking file on `obs` at frame `time_step`, whatever the order of its inputs.
fn run_track(
    policy: &OnnxPolicy,
    obs: &[f32],
    time_step: usize,
) -> Result<Vec<Vec<f32>>, PolicyError> {
    let ts = [time_step as f32];
    let mut inputs: [&[f32]; 2] = [&[], &[]];
    inputs[policy.input_index("obs").expect("checked at load")] = obs;
    inputs[policy.input_index("time_step").expect("checked at load")] = &ts;
    policy.run(&inputs)
}

impl Tracker for TrackPolicyTracker {
    fn name(&self) -> &str {
        &self.core.name
    }

    fn command(&mut self, _reference: &Reference, measured: &MeasuredState) -> JointCommand {
        if self.error.is_some() {
            return self.core.hold(measured);
        }
        let o = self.observe(measured);
        let start = Instant::now();
        let result = run_track(&self.core.policy, &o, self.time_step);
        self.core.inference_s += start.elapsed().as_secs_f64();
        self.core.inference_calls += 1;
        self.last_obs = o;
        match result {
            Ok(out) => {
                let a = self
                    .core
                    .policy
                    .output_index("actions")
                    .expect("checked at load");
                let cmd = self.core.command_from_action(&out[a]);
                self.absorb_reference(&out);
                self.time_step = (self.time_step + 1).min(self.frames.saturating_sub(1));
                cmd
            }
            Err(e) => {
                self.error = Some(e);
                self.core.hold(measured)
            }
        }
    }

    fn effort(&self) -> &[f64] {
        &self.core.effort
    }
}
