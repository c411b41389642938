//! The robot description: links, joints, inertials and shapes, loaded from a URDF.
//!
//! Every link of the file is kept (fixed links are named frames for kinematics); the
//! simulator merges fixed links into their parent itself. Joints with a degree of freedom are
//! numbered in the file's declaration order, which for Unitree's files is Unitree's joint order.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};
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

fn pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    // URDF rpy: fixed-axis roll (x), pitch (y), yaw (z): R = Rz(yaw) Ry(pitch) Rx(roll).
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, ya),
    )
}

fn geometry(g: &urdf_rs::Geometry) -> Geometry {
    match g {
        urdf_rs::Geometry::Box { size } => Geometry::Box {
            half_extents: Vector3::new(size.0[0], size.0[1], size.0[2]) * 0.5,
        },
        urdf_rs::Geometry::Sphere { radius } => Geometry::Sphere { radius: *radius },
        urdf_rs::Geometry::Cylinder { radius, length } => Geometry::Cylinder {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Geometry::Capsule {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Mesh { filename, .. } => Geometry::Mesh {
            filename: filename.clone(),
        },
    }
}

impl RobotModel {
    /// Loads a URDF file. Meshes are recorded as warnings, never errors.
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Self, RobotError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| RobotError::Parse {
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
            message: e.to_string(),
        })?;
        Self::from_urdf(&robot, file)
    }

    /// Builds the model from a parsed `urdf_rs::Robot`.
    pub fn from_urdf(robot: &urdf_rs::Robot, file: PathBuf) -> Result<Self, RobotError> {
        let invalid = |element: String, message: String| RobotError::Invalid {
            file: file.clone(),
            element,
            message,
        };
        if robot.links.is_empty() {
            return Err(invalid("robot".into(), "has no <link>".into()));
        }
        let mut by_name: HashMap<&str, usize> = HashMap::new();
        for (i, l) in robot.links.iter().enumerate() {
            if by_name.insert(l.name.as_str(), i).is_some() {
                return Err(invalid(
                    format!("link \"{}\"", l.name),
                    "is declared twice".into(),
                ));
            }
        }
        // parent joint of each urdf link
        let mut parent_of: Vec<Option<usize>> = vec![None; robot.links.len()];
        let mut joint_names: HashMap<&str, usize> = HashMap::new();
        for (ji, j) in robot.joints.iter().enumerate() {
            let el = || format!("joint \"{}\"", j.name);
            if joint_names.insert(j.name.as_str(), ji).is_some() {
                return Err(invalid(el(), "is declared twice".into()));
            }
            let p = *by_name.get(j.parent.link.as_str()).ok_or_else(|| {
                invalid(
                    el(),
                    format!("parent link \"{}\" is not declared", j.parent.link),
                )
            })?;
            let c = *by_name.get(j.child.link.as_str()).ok_or_else(|| {
                invalid(
                    el(),
                    format!("child link \"{}\" is not declared", j.child.link),
                )
            })?;
            if p == c {
                return Err(invalid(el(), "parent and child are the same link".into()));
            }
            if let Some(other) = parent_of[c] {
                return Err(invalid(
                    el(),
                    format!(
                        "link \"{}\" already has parent joint \"{}\"",
                        j.child.link, robot.joints[other].name
                    ),
                ));
            }
            parent_of[c] = Some(ji);
        }
        let roots: Vec<usize> = (0..robot.links.len())
            .filter(|&i| parent_of[i].is_none())
            .collect();
        if roots.len() != 1 {
            let names: Vec<&str> = roots
                .iter()
                .map(|&i| robot.links[i].name.as_str())
                .collect();
            return Err(invalid(
                "robot".into(),
                format!(
                    "expected one root link, found {} ({})",
                    names.len(),
                    names.join(", ")
                ),
            ));
        }
        // children lists in declaration order of joints
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
        for j in &robot.joints {
            children[by_name[j.parent.link.as_str()]].push(by_name[j.child.link.as_str()]);
        }
        // topological order (depth-first, children in joint declaration order)
        let mut order = Vec::with_capacity(robot.links.len());
        let mut stack = vec![roots[0]];
        while let Some(l) = stack.pop() {
            order.push(l);
            for &c in children[l].iter().rev() {
                stack.push(c);
            }
        }
        if order.len() != robot.links.len() {
            return Err(invalid(
                "robot".into(),
                "the joints form a cycle: some links are not reachable from the root".into(),
            ));
        }
        let mut new_index = vec![usize::MAX; robot.links.len()];
        for (ni, &oi) in order.iter().enumerate() {
            new_index[oi] = ni;
        }

        let mut warnings = Vec::new();
        let mut links = Vec::with_capacity(order.len());
        for &oi in &order {
            let l = &robot.links[oi];
            let el = || format!("link \"{}\"", l.name);
            let m = l.inertial.mass.value;
            if !m.is_finite() || m < 0.0 {
                return Err(invalid(
                    el(),
                    format!("<mass value> must be finite and >= 0, got {m}"),
                ));
            }
            let it = &l.inertial.inertia;
            let i_local = Matrix3::new(
                it.ixx, it.ixy, it.ixz, it.ixy, it.iyy, it.iyz, it.ixz, it.iyz, it.izz,
            );
            if i_local.iter().any(|v| !v.is_finite()) {
                return Err(invalid(el(), "<inertia> has a non-finite entry".into()));
            }
            if m > 0.0 {
                let eig = i_local.symmetric_eigenvalues();
                if eig.iter().any(|&e| e < -1e-12) {
                    return Err(invalid(
                        el(),
                        format!("<inertia> is not positive semi-definite (eigenvalues {eig:?})"),
                    ));
                }
            }
            let io = pose(&l.inertial.origin);
            let r = io.rotation.to_rotation_matrix();
            let inertia = r.matrix() * i_local * r.matrix().transpose();
            let mut shape = |origin: &urdf_rs::Pose,
                             g: &urdf_rs::Geometry,
                             rgba: Option<[f64; 4]>,
                             what: &str|
             -> Shape {
                let geometry = geometry(g);
                if let Geometry::Mesh { filename } = &geometry {
                    warnings.push(format!(
                        "link \"{}\": {what} mesh \"{filename}\" ignored (wbumi uses primitives only)",
                        l.name
                    ));
                }
                Shape {
                    origin: pose(origin),
                    geometry,
                    rgba,
                }
            };
            let collisions = l
                .collision
                .iter()
                .map(|c| shape(&c.origin, &c.geometry, None, "collision"))
                .collect();
            let visuals = l
                .visual
                .iter()
                .map(|v| {
                    let rgba = v
                        .material
                        .as_ref()
                        .and_then(|m| {
                            m.color.as_ref().or_else(|| {
                                robot
                                    .materials
                                    .iter()
                                    .find(|g| g.name == m.name)
                                    .and_then(|g| g.color.as_ref())
                            })
                        })
                        .map(|c| c.rgba.0);
                    shape(&v.origin, &v.geometry, rgba, "visual")
                })
                .collect();
            links.push(LinkSpec {
                name: l.name.clone(),
                parent_joint: None,
                mass: m,
                com: io.translation.vector,
                inertia,
                collisions,
                visuals,
            });
        }

        let mut joints = Vec::with_capacity(robot.joints.len());
        let mut dof_joints = Vec::new();
        for j in &robot.joints {
            let el = || format!("joint \"{}\"", j.name);
            let kind = match j.joint_type {
                urdf_rs::JointType::Fixed => JointKind::Fixed,
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Continuous => JointKind::Continuous,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(invalid(
                        el(),
                        format!(
                        "type {other:?} is not supported (fixed, revolute, continuous, prismatic)"
                    ),
                    ))
                }
            };
            let a = Vector3::from(j.axis.xyz.0);
            let axis = if kind == JointKind::Fixed {
                Vector3::x_axis()
            } else {
                if !(a.norm() > 1e-9) || a.iter().any(|v| !v.is_finite()) {
                    return Err(invalid(
                        el(),
                        format!("<axis xyz> must be a non-zero vector, got {a:?}"),
                    ));
                }
                Unit::new_normalize(a)
            };
            let lim = &j.limit;
            let limits = if kind == JointKind::Fixed {
                JointLimits {
                    lower: 0.0,
                    upper: 0.0,
                    effort: 0.0,
                    velocity: 0.0,
                }
            } else {
                let (lower, upper) = if kind == JointKind::Continuous {
                    (f64::NEG_INFINITY, f64::INFINITY)
                } else {
                    (lim.lower, lim.upper)
                };
                if kind != JointKind::Continuous && !(lower <= upper) {
                    return Err(invalid(
                        el(),
                        format!("<limit> lower {lower} must not exceed upper {upper}"),
                    ));
                }
                if !(lim.effort >= 0.0) || !(lim.velocity >= 0.0) {
                    return Err(invalid(
                        el(),
                        format!(
                            "<limit> effort and velocity must be >= 0, got {} and {}",
                            lim.effort, lim.velocity
                        ),
                    ));
                }
                JointLimits {
                    lower,
                    upper,
                    effort: lim.effort,
                    velocity: lim.velocity,
                }
            };
            let origin = pose(&j.origin);
            if origin.translation.vector.iter().any(|v| !v.is_finite())
                || origin.rotation.coords.iter().any(|v| !v.is_finite())
            {
                return Err(invalid(el(), "<origin> has a non-finite value".into()));
            }
            let dof = if kind == JointKind::Fixed {
                None
            } else {
                dof_joints.push(joints.len());
                Some(dof_joints.len() - 1)
            };
            let child = new_index[by_name[j.child.link.as_str()]];
            links[child].parent_joint = Some(joints.len());
            joints.push(JointSpec {
                name: j.name.clone(),
                kind,
                parent_link: new_index[by_name[j.parent.link.as_str()]],
                child_link: child,
                origin,
                axis,
                limits,
                dof,
            });
        }
        Ok(Self {
            name: robot.name.clone(),
            source: file,
            links,
            joints,
            dof_joints,
            warnings,
        })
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
