//! Learned trackers: pretrained G1 policies in ONNX files run as [`Tracker`]s.
//!
//! The files are holosoma's (`holosoma-inference` 0.1.3, Apache-2.0; vendored under
//! `models/policies/`): a locomotion policy that walks at a commanded planar velocity and
//! yaw rate, and a whole-body tracking policy that plays the dance clip embedded in its file.
//! [`onnx`] reads and checks a file and runs it on tract; [`obs`] builds the observations
//! exactly as the package does; [`trackers`] turns them into joint commands at 50 Hz with
//! the file's own PD gains; [`crate::deploy::policy_run`] plays them in rapier and
//! [`crate::bench::policies`] compares rapier with MuJoCo.
//!
//! A policy reads only what a G1 measures: joint encoders, the pelvis IMU's orientation and
//! gyro (and, for tracking, the torso orientation its forward kinematics gives).
//!
//! [`Tracker`]: crate::interface::Tracker

pub mod follow;
pub mod hybrid;
pub mod obs;
pub mod onnx;
pub mod reach;
pub mod trackers;
pub mod vendored;

use std::path::PathBuf;

pub use onnx::{JointMap, OnnxPolicy, PolicyMetadata, TensorSpec};
pub use trackers::{LocoPolicyTracker, TrackPolicyTracker, VelocityCommand};

/// Errors from reading, checking or running a policy file.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The file cannot be read, is not a model tract can run, has a tensor of another shape,
    /// or its inference failed or returned a NaN.
    #[error(transparent)]
    Onnx(#[from] crate::onnx::OnnxError),
    /// A metadata entry is missing or malformed.
    #[error("{file}: metadata {key}: {message}")]
    Metadata {
        /// The file.
        file: PathBuf,
        /// The metadata key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The policy's joints do not map onto the robot's.
    #[error("{file}: {message}")]
    Joints {
        /// The file.
        file: PathBuf,
        /// What differs.
        message: String,
    },
    /// A vendored file is missing or altered.
    #[error("{file}: {message}")]
    Vendored {
        /// The file.
        file: PathBuf,
        /// What is wrong, with the expected hash.
        message: String,
    },
}

/// The G1 pose the holosoma policies are relative to (their `default_dof_angles`, from the
/// package's `config/config_values/robot.py`), by joint name; joints not listed are 0.
pub const HOLOSOMA_G1_DEFAULT_POSE: [(&str, f64); 14] = [
    ("left_hip_pitch_joint", -0.312),
    ("left_knee_joint", 0.669),
    ("left_ankle_pitch_joint", -0.363),
    ("right_hip_pitch_joint", -0.312),
    ("right_knee_joint", 0.669),
    ("right_ankle_pitch_joint", -0.363),
    ("left_shoulder_pitch_joint", 0.2),
    ("left_shoulder_roll_joint", 0.2),
    ("left_elbow_joint", 0.6),
    ("right_shoulder_pitch_joint", 0.2),
    ("right_shoulder_roll_joint", -0.2),
    ("right_elbow_joint", 0.6),
    ("waist_yaw_joint", 0.0),
    ("waist_pitch_joint", 0.0),
];

/// [`HOLOSOMA_G1_DEFAULT_POSE`] as a vector in `model`'s dof order.
pub fn holosoma_default_pose(model: &crate::robot::RobotModel) -> Vec<f64> {
    let mut q = vec![0.0; model.ndof()];
    for (name, v) in HOLOSOMA_G1_DEFAULT_POSE {
        if let Some(d) = model.dof_index(name) {
            q[d] = v;
        }
    }
    q
}

/// The effort limits (N·m) the holosoma G1 policies were trained with (the tracking file's
/// `experiment_config` `robot.dof_effort_limit_list`, the package's MuJoCo actuators), by
/// joint-name part. wbumi's URDF (Unitree rev 1.0) gives the ankles and the waist roll and
/// pitch 35 N·m where these say 50.
pub fn holosoma_g1_effort(joint: &str) -> Option<f64> {
    let table = [
        ("hip_pitch", 88.0),
        ("hip_yaw", 88.0),
        ("hip_roll", 139.0),
        ("knee", 139.0),
        ("ankle", 50.0),
        ("waist_yaw", 88.0),
        ("waist_roll", 50.0),
        ("waist_pitch", 50.0),
        ("wrist_pitch", 5.0),
        ("wrist_yaw", 5.0),
        ("shoulder", 25.0),
        ("elbow", 25.0),
        ("wrist_roll", 25.0),
    ];
    table
        .iter()
        .find(|(part, _)| joint.contains(part))
        .map(|&(_, e)| e)
}

/// `model` with the effort limit of every joint that [`holosoma_g1_effort`] names set to the
/// training's (the others keep theirs): the robot the policies were trained on.
pub fn with_training_efforts(model: &crate::robot::RobotModel) -> crate::robot::RobotModel {
    let mut m = model.clone();
    for &j in &model.dof_joints {
        if let Some(e) = holosoma_g1_effort(&m.joints[j].name) {
            m.joints[j].limits.effort = e;
        }
    }
    m
}

/// Policy rate of the holosoma files (Hz).
pub const POLICY_HZ: f64 = 50.0;

/// Raw actions are clipped to this magnitude before use (the package's `np.clip(.., -100, 100)`).
pub const ACTION_CLIP: f64 = 100.0;
