//! The robot stage: the kinematic tree loaded from a URDF, its kinematics, and the actuator
//! table (armature, default gains, standing pose) that travels with a model.

pub mod actuators;
pub mod dynamics;
pub mod kinematics;
pub mod model;
pub mod standing;
mod urdf;

pub use actuators::{ActuatorSpec, ActuatorTable};
pub use dynamics::ContactWrench;
pub use kinematics::{Configuration, LinkPoses};
pub use model::{
    Geometry, JointKind, JointLimits, JointSpec, LinkSpec, RobotError, RobotModel, Shape,
};

use std::path::{Path, PathBuf};

/// The G1 joint count (29 actuated joints, Unitree order).
pub const G1_DOF: usize = 29;

/// The 29 G1 joint names in Unitree's order (the order of every G1 motion file).
pub const G1_JOINT_NAMES: [&str; G1_DOF] = [
    "left_hip_pitch_joint",
    "left_hip_roll_joint",
    "left_hip_yaw_joint",
    "left_knee_joint",
    "left_ankle_pitch_joint",
    "left_ankle_roll_joint",
    "right_hip_pitch_joint",
    "right_hip_roll_joint",
    "right_hip_yaw_joint",
    "right_knee_joint",
    "right_ankle_pitch_joint",
    "right_ankle_roll_joint",
    "waist_yaw_joint",
    "waist_roll_joint",
    "waist_pitch_joint",
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
];

/// Named frames of wbumi's G1 model that the paper's conditions use.
pub mod g1_frames {
    /// Left hand EE frame (the paper's left end-effector).
    pub const LEFT_HAND: &str = "left_hand_ee";
    /// Right hand EE frame.
    pub const RIGHT_HAND: &str = "right_hand_ee";
    /// Left sole frame (centre of the sole plane, 3.5 cm below the ankle roll axis).
    pub const LEFT_SOLE: &str = "left_sole";
    /// Right sole frame.
    pub const RIGHT_SOLE: &str = "right_sole";
    /// Left ankle link (foot contact labels use its height and speed).
    pub const LEFT_ANKLE: &str = "left_ankle_roll_link";
    /// Right ankle link.
    pub const RIGHT_ANKLE: &str = "right_ankle_roll_link";
    /// The root link.
    pub const PELVIS: &str = "pelvis";
}

/// Directory of wbumi's own G1 model (`models/g1` in the repository).
pub fn g1_model_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join("g1")
}

/// Path of wbumi's G1 URDF.
pub fn g1_urdf_path() -> PathBuf {
    g1_model_dir().join("g1_29dof.urdf")
}

/// Loads wbumi's G1 model and its actuator table.
pub fn load_g1() -> Result<(RobotModel, ActuatorTable), RobotError> {
    let model = RobotModel::from_urdf_file(g1_urdf_path())?;
    let table = ActuatorTable::from_file(g1_model_dir().join("g1_29dof.toml"), &model)?;
    Ok((model, table))
}

#[cfg(test)]
pub(crate) mod test_model {
    use super::RobotModel;

    /// A two-link arm on a base: joints about +y, links 1 m and 0.5 m along +z.
    pub fn two_link_arm() -> RobotModel {
        let urdf = r#"<robot name="arm">
          <link name="base"><inertial><origin xyz="0 0 0"/><mass value="2"/>
            <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
          <link name="upper"><inertial><origin xyz="0 0 0.5"/><mass value="1"/>
            <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
          <link name="lower"><inertial><origin xyz="0.1 0 0.25"/><mass value="0.5"/>
            <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
          <link name="tip"/>
          <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/>
            <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
            <limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
          <joint name="j2" type="revolute"><parent link="upper"/><child link="lower"/>
            <origin xyz="0 0 1" rpy="0 0 0"/><axis xyz="0 1 0"/>
            <limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
          <joint name="tip_joint" type="fixed"><parent link="lower"/><child link="tip"/>
            <origin xyz="0 0 0.5" rpy="0 0 0"/></joint>
        </robot>"#;
        RobotModel::from_urdf_str(urdf, "arm.urdf").unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn g1_loads_with_unitree_joint_order() {
        let (model, table) = load_g1().unwrap();
        assert_eq!(model.ndof(), G1_DOF);
        assert_eq!(model.dof_names(), G1_JOINT_NAMES.to_vec());
        assert!(model.warnings.is_empty(), "{:?}", model.warnings);
        assert_eq!(table.joints.len(), G1_DOF);
        for name in [
            g1_frames::LEFT_HAND,
            g1_frames::RIGHT_HAND,
            g1_frames::LEFT_SOLE,
            g1_frames::RIGHT_SOLE,
        ] {
            assert!(model.link_index(name).is_some(), "{name}");
        }
        // Official rev 1.0 total mass (sum of the URDF's 35 inertials).
        assert!((model.total_mass() - 33.34114202).abs() < 1e-6);
    }

    #[test]
    fn malformed_urdf_names_file_and_element() {
        let bad = r#"<robot name="r"><link name="a"/><link name="b"/>
          <joint name="j" type="revolute"><parent link="a"/><child link="c"/>
          <axis xyz="0 0 1"/><limit lower="0" upper="1" effort="1" velocity="1"/></joint></robot>"#;
        let err = RobotModel::from_urdf_str(bad, "bad.urdf")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("bad.urdf") && err.contains("joint \"j\"") && err.contains("\"c\""),
            "{err}"
        );
        let err = RobotModel::from_urdf_str("<robot><link", "x.urdf")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("x.urdf: cannot parse URDF"), "{err}");
        let zero_axis = r#"<robot name="r"><link name="a"/><link name="b"/>
          <joint name="j" type="revolute"><parent link="a"/><child link="b"/>
          <axis xyz="0 0 0"/><limit lower="0" upper="1" effort="1" velocity="1"/></joint></robot>"#;
        let err = RobotModel::from_urdf_str(zero_axis, "z.urdf")
            .unwrap_err()
            .to_string();
        assert!(err.contains("<axis xyz>"), "{err}");
        let two_roots = r#"<robot name="r"><link name="a"/><link name="b"/></robot>"#;
        let err = RobotModel::from_urdf_str(two_roots, "t.urdf")
            .unwrap_err()
            .to_string();
        assert!(err.contains("one root link"), "{err}");
    }
}
