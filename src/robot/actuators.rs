//! The actuator table that travels with a model: armature and default PD gains per joint,
//! and the default standing pose. URDF has no place for these, so they live in a TOML file
//! beside the URDF (`models/g1/g1_29dof.toml`).

use std::path::Path;

use super::model::{RobotError, RobotModel};

/// One joint's actuator figures.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorSpec {
    /// Joint name (must exist in the model).
    pub name: String,
    /// Reflected rotor inertia (kg·m²).
    pub armature: f64,
    /// Default proportional gain (N·m/rad).
    pub kp: f64,
    /// Default derivative gain (N·m·s/rad).
    pub kd: f64,
    /// Position in the default standing pose (rad).
    pub stand_q: f64,
}

/// Actuator figures for every degree of freedom, in the model's `q` order.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ActuatorTable {
    /// One entry per degree of freedom, `joints[d]` for dof `d`.
    pub joints: Vec<ActuatorSpec>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct TableFile {
    joint: Vec<ActuatorSpec>,
}

impl ActuatorTable {
    /// Reads the table and orders it by the model's degrees of freedom. Every dof must appear
    /// exactly once and every figure must be finite and non-negative.
    pub fn from_file(path: impl AsRef<Path>, model: &RobotModel) -> Result<Self, RobotError> {
        let path = path.as_ref();
        let err = |message: String| RobotError::Actuators {
            file: path.to_path_buf(),
            message,
        };
        let text = crate::files::read_text(path).map_err(|e| err(e.to_string()))?;
        let file: TableFile = toml::from_str(&text).map_err(|e| err(e.to_string()))?;
        let mut slots: Vec<Option<ActuatorSpec>> = vec![None; model.ndof()];
        for (i, spec) in file.joint.into_iter().enumerate() {
            let d = model.dof_index(&spec.name).ok_or_else(|| {
                err(format!(
                    "joint[{i}].name: \"{}\" is not a joint with a degree of freedom in {}",
                    spec.name,
                    model.source.display()
                ))
            })?;
            for (field, v) in [
                ("armature", spec.armature),
                ("kp", spec.kp),
                ("kd", spec.kd),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(err(format!(
                        "joint[{i}].{field}: must be finite and >= 0, got {v}"
                    )));
                }
            }
            if !spec.stand_q.is_finite() {
                return Err(err(format!("joint[{i}].stand_q: must be finite")));
            }
            if slots[d].is_some() {
                return Err(err(format!(
                    "joint[{i}].name: \"{}\" appears twice",
                    spec.name
                )));
            }
            slots[d] = Some(spec);
        }
        let mut joints = Vec::with_capacity(slots.len());
        for (d, s) in slots.into_iter().enumerate() {
            joints.push(s.ok_or_else(|| {
                err(format!(
                    "joint \"{}\" has no entry",
                    model.joints[model.dof_joints[d]].name
                ))
            })?);
        }
        Ok(Self { joints })
    }

    /// The default standing pose, in `q` order.
    pub fn stand_pose(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.stand_q).collect()
    }
}
