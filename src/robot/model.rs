//! The robot description: links, joints, inertials and shapes, loaded from a URDF.
//!
//! Every link of the file is kept (fixed links are named frames for kinematics); the
//! simulator merges fixed links into their parent itself. Joints with a degree of freedom are
//! numbered in the file's declaration order, which for Unitree's files is Unitree's joint order.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Unit, Vector3};
use rapier3d_urdf::urdf_rs;

/// Errors met while loading a robot description.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The file could not be read or is not well-formed URDF XML.
    #[error("{file}: cannot parse URDF: {message}")]
    Parse {
        /// The file.
        file: PathBuf,
        /// What the URDF parser reported.
        message: String,
    },
    /// The file parsed but an element is invalid.
    #[error("{file}: {element}: {message}")]
    Invalid {
        /// The file.
        file: PathBuf,
        /// The offending element, e.g. `joint "left_knee_joint"`.
        element: String,
        /// What is wrong and what was expected.
        message: String,
    },
    /// A sidecar actuator table could not be read.
    #[error("{file}: {message}")]
    Actuators {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// How a joint moves its child link relative to its parent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JointKind {
    /// No motion: the child is a frame rigidly attached to the parent.
    Fixed,
    /// Rotation about the axis within limits.
    Revolute,
    /// Rotation about the axis without limits.
    Continuous,
    /// Translation along the axis within limits.
    Prismatic,
}

/// Position, velocity and effort limits of a joint (SI units: rad or m, rad/s or m/s, N·m or N).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct JointLimits {
    /// Lower position limit.
    pub lower: f64,
    /// Upper position limit.
    pub upper: f64,
    /// Maximum effort the actuator delivers.
    pub effort: f64,
    /// Maximum speed.
    pub velocity: f64,
}

/// One joint of the tree. Its frame is the child link's frame (URDF convention).
#[derive(Debug, Clone)]
pub struct JointSpec {
    /// The joint's name.
    pub name: String,
    /// How it moves.
    pub kind: JointKind,
    /// Index of the parent link in [`RobotModel::links`].
    pub parent_link: usize,
    /// Index of the child link in [`RobotModel::links`].
    pub child_link: usize,
    /// Pose of the joint (= child link) frame in the parent link frame at q = 0.
    pub origin: Isometry3<f64>,
    /// Unit axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Limits (zero for fixed joints).
    pub limits: JointLimits,
    /// Index into the configuration vector `q`, for joints with a degree of freedom.
    pub dof: Option<usize>,
}

/// A primitive shape, in a link's frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Geometry {
    /// A box with these half extents (m).
    Box {
        /// Half extents along x, y, z.
        half_extents: Vector3<f64>,
    },
    /// A sphere.
    Sphere {
        /// Radius (m).
        radius: f64,
    },
    /// A cylinder along the shape frame's z axis (URDF convention).
    Cylinder {
        /// Radius (m).
        radius: f64,
        /// Length (m).
        length: f64,
    },
    /// A capsule along the shape frame's z axis; `length` excludes the caps.
    Capsule {
        /// Radius (m).
        radius: f64,
        /// Length of the cylindrical part (m).
        length: f64,
    },
    /// A mesh file; wbumi does not load meshes (a warning is recorded instead).
    Mesh {
        /// The mesh file name as written in the URDF.
        filename: String,
    },
}

/// A collision or visual shape attached to a link.
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    /// Pose of the shape in the link frame.
    pub origin: Isometry3<f64>,
    /// The primitive.
    pub geometry: Geometry,
    /// Colour (RGBA) from the visual's material, if any.
    pub rgba: Option<[f64; 4]>,
}

/// One link: its inertial figures and shapes.
#[derive(Debug, Clone)]
pub struct LinkSpec {
    /// The link's name.
    pub name: String,
    /// Index of the joint whose child this link is (`None` for the root).
    pub parent_joint: Option<usize>,
    /// Mass (kg); zero for pure frames.
    pub mass: f64,
    /// Centre of mass in the link frame (m).
    pub com: Vector3<f64>,
    /// Rotational inertia about the centre of mass, in the link frame (kg·m²).
    pub inertia: Matrix3<f64>,
    /// Collision shapes.
    pub collisions: Vec<Shape>,
    /// Visual shapes.
    pub visuals: Vec<Shape>,
}

/// A robot description: a tree of links joined by joints, rooted at a floating base.
///
/// Links are stored root first, each after its parent, so one forward pass over
/// [`RobotModel::links`] visits parents before children.
#[derive(Debug, Clone)]
pub struct RobotModel {
    /// The robot's name from the URDF.
    pub name: String,
    /// The file it came from.
    pub source: PathBuf,
    /// Links in topological order (root first).
    pub links: Vec<LinkSpec>,
    /// Joints; `joints[j].child_link` has `parent_joint == Some(j)`.
    pub joints: Vec<JointSpec>,
    /// Joint index of each degree of freedom, in declaration order (`dof` numbering).
    pub dof_joints: Vec<usize>,
    /// Non-fatal findings (ignored meshes, ...).
    pub warnings: Vec<String>,
}

impl RobotModel {
    /// Loads a URDF file. Meshes are recorded as warnings, never errors.
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Self, RobotError> {
        let path = path.as_ref();
        let text = crate::files::read_text(path).map_err(|e| RobotError::Parse {
            file: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_urdf_str(&text, path)
    }

    /// Parses URDF text; `source` names the file in errors.
    pub fn from_urdf_str(text: &str, source: impl AsRef<Path>) -> Result<Self, RobotError> {
        let file = source.as_ref().to_path_buf();
        let robot = urdf_rs::read_from_string(text).map_err(|e| RobotError::Parse {
            file: file.clone(),
            message: match xml_error_place(text) {
                Some(place) => format!("{e} ({place})"),
                None => e.to_string(),
            },
        })?;
        Self::from_urdf(&robot, file)
    }

    /// Number of degrees of freedom of the joints (29 for the G1), excluding the floating base.
    pub fn ndof(&self) -> usize {
        self.dof_joints.len()
    }

    /// Number of generalized velocities: 6 for the floating base plus [`Self::ndof`].
    pub fn nv(&self) -> usize {
        6 + self.ndof()
    }

    /// Total mass of all links (kg).
    pub fn total_mass(&self) -> f64 {
        self.links.iter().map(|l| l.mass).sum()
    }

    /// Index of the link (or frame) with this name.
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// Index of the joint with this name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The degree-of-freedom index of the joint with this name.
    pub fn dof_index(&self, name: &str) -> Option<usize> {
        self.joint_index(name).and_then(|j| self.joints[j].dof)
    }

    /// Names of the joints with a degree of freedom, in `q` order.
    pub fn dof_names(&self) -> Vec<&str> {
        self.dof_joints
            .iter()
            .map(|&j| self.joints[j].name.as_str())
            .collect()
    }

    /// The parent link of `link`, if any.
    pub fn parent_link(&self, link: usize) -> Option<usize> {
        self.links[link]
            .parent_joint
            .map(|j| self.joints[j].parent_link)
    }
}

/// Where the XML of `text` is first malformed (`line L, column C: why`), when it is.
fn xml_error_place(text: &str) -> Option<String> {
    use xml::common::Position;
    for event in xml::reader::EventReader::new(text.as_bytes()) {
        if let Err(e) = event {
            let p = e.position();
            return Some(format!(
                "line {}, column {}: {}",
                p.row + 1,
                p.column + 1,
                e.msg()
            ));
        }
    }
    None
}
