//! [`RobotModel::from_urdf`]: a parsed URDF read into the model's parts: the link tree checked (one root, no cycle,
//! one parent per link) and ordered, each link's inertial and shapes, each joint's kind,
//! axis, limits and origin. Errors are (element, message); the caller adds the file.

use std::collections::HashMap;

use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};
use rapier3d_urdf::urdf_rs;

use std::path::PathBuf;

use super::model::{
    Geometry, JointKind, JointLimits, JointSpec, LinkSpec, RobotError, RobotModel, Shape,
};

impl RobotModel {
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
        let tree = LinkTree::of(robot).map_err(|(e, m)| invalid(e, m))?;
        let mut warnings = Vec::new();
        let mut links = Vec::with_capacity(tree.order.len());
        for &oi in &tree.order {
            links.push(link_spec(robot, oi, &mut warnings).map_err(|(e, m)| invalid(e, m))?);
        }
        let mut joints = Vec::with_capacity(robot.joints.len());
        let mut dof_joints = Vec::new();
        for j in &robot.joints {
            let (kind, axis, limits, origin) = joint_parts(j).map_err(|(e, m)| invalid(e, m))?;
            let dof = if kind == JointKind::Fixed {
                None
            } else {
                dof_joints.push(joints.len());
                Some(dof_joints.len() - 1)
            };
            let child = tree.new_index[tree.by_name[j.child.link.as_str()]];
            links[child].parent_joint = Some(joints.len());
            joints.push(JointSpec {
                name: j.name.clone(),
                kind,
                parent_link: tree.new_index[tree.by_name[j.parent.link.as_str()]],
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
}

/// What is wrong, and where: (element, message).
type Invalid = (String, String);

pub(super) fn pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    // URDF rpy: fixed-axis roll (x), pitch (y), yaw (z): R = Rz(yaw) Ry(pitch) Rx(roll).
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, ya),
    )
}

/// Whether every figure of a URDF pose is finite.
fn finite_pose(p: &urdf_rs::Pose) -> bool {
    p.xyz.0.iter().chain(p.rpy.0.iter()).all(|v| v.is_finite())
}

/// The sizes of a primitive shape, which must be finite and >= 0 (meshes have none).
fn geometry_sizes(g: &urdf_rs::Geometry) -> Vec<f64> {
    match g {
        urdf_rs::Geometry::Box { size } => size.0.to_vec(),
        urdf_rs::Geometry::Sphere { radius } => vec![*radius],
        urdf_rs::Geometry::Cylinder { radius, length }
        | urdf_rs::Geometry::Capsule { radius, length } => vec![*radius, *length],
        urdf_rs::Geometry::Mesh { .. } => Vec::new(),
    }
}

pub(super) fn geometry(g: &urdf_rs::Geometry) -> Geometry {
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

/// The links in topological order (depth-first from the root, children in the joints'
/// declaration order).
pub(super) struct LinkTree<'a> {
    /// URDF link index by name.
    pub by_name: HashMap<&'a str, usize>,
    /// URDF link indices in model order.
    pub order: Vec<usize>,
    /// Model index of each URDF link.
    pub new_index: Vec<usize>,
}

impl<'a> LinkTree<'a> {
    /// The tree of `robot`'s links (at least one), or what makes it no tree.
    pub(super) fn of(robot: &'a urdf_rs::Robot) -> Result<Self, Invalid> {
        let mut by_name: HashMap<&str, usize> = HashMap::new();
        for (i, l) in robot.links.iter().enumerate() {
            if by_name.insert(l.name.as_str(), i).is_some() {
                return Err((format!("link \"{}\"", l.name), "is declared twice".into()));
            }
        }
        // parent joint of each urdf link
        let mut parent_of: Vec<Option<usize>> = vec![None; robot.links.len()];
        let mut joint_names: HashMap<&str, usize> = HashMap::new();
        for (ji, j) in robot.joints.iter().enumerate() {
            let el = || format!("joint \"{}\"", j.name);
            if joint_names.insert(j.name.as_str(), ji).is_some() {
                return Err((el(), "is declared twice".into()));
            }
            let p = *by_name.get(j.parent.link.as_str()).ok_or_else(|| {
                (
                    el(),
                    format!("parent link \"{}\" is not declared", j.parent.link),
                )
            })?;
            let c = *by_name.get(j.child.link.as_str()).ok_or_else(|| {
                (
                    el(),
                    format!("child link \"{}\" is not declared", j.child.link),
                )
            })?;
            if p == c {
                return Err((el(), "parent and child are the same link".into()));
            }
            if let Some(other) = parent_of[c] {
                return Err((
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
            return Err((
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
            return Err((
                "robot".into(),
                "the joints form a cycle: some links are not reachable from the root".into(),
            ));
        }
        let mut new_index = vec![usize::MAX; robot.links.len()];
        for (ni, &oi) in order.iter().enumerate() {
            new_index[oi] = ni;
        }

        Ok(Self {
            by_name,
            order,
            new_index,
        })
    }
}

/// The `oi`-th URDF link as a model link (no parent joint yet); mesh shapes are kept as
/// such with a warning.
pub(super) fn link_spec(
    robot: &urdf_rs::Robot,
    oi: usize,
    warnings: &mut Vec<String>,
) -> Result<LinkSpec, Invalid> {
    let l = &robot.links[oi];
    let el = || format!("link \"{}\"", l.name);
    let m = l.inertial.mass.value;
    if !m.is_finite() || m < 0.0 {
        return Err((
            el(),
            format!("<mass value> must be finite and >= 0, got {m}"),
        ));
    }
    let it = &l.inertial.inertia;
    let i_local = Matrix3::new(
        it.ixx, it.ixy, it.ixz, it.ixy, it.iyy, it.iyz, it.ixz, it.iyz, it.izz,
    );
    if i_local.iter().any(|v| !v.is_finite()) {
        return Err((el(), "<inertia> has a non-finite entry".into()));
    }
    if m > 0.0 {
        let eig = i_local.symmetric_eigenvalues();
        if eig.iter().any(|&e| e < -1e-12) {
            return Err((
                el(),
                format!("<inertia> is not positive semi-definite (eigenvalues {eig:?})"),
            ));
        }
    }
    if !finite_pose(&l.inertial.origin) {
        return Err((el(), "<inertial><origin> has a non-finite value".into()));
    }
    for (what, origin, g) in l
        .collision
        .iter()
        .map(|c| ("collision", &c.origin, &c.geometry))
        .chain(l.visual.iter().map(|v| ("visual", &v.origin, &v.geometry)))
    {
        if !finite_pose(origin) {
            return Err((el(), format!("<{what}><origin> has a non-finite value")));
        }
        if geometry_sizes(g)
            .iter()
            .any(|v| !(v.is_finite() && *v >= 0.0))
        {
            return Err((
                el(),
                format!(
                    "<{what}><geometry> sizes must be finite and >= 0, got {:?}",
                    geometry_sizes(g)
                ),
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
    Ok(LinkSpec {
        name: l.name.clone(),
        parent_joint: None,
        mass: m,
        com: io.translation.vector,
        inertia,
        collisions,
        visuals,
    })
}

/// A URDF joint's kind, unit axis, limits and origin.
pub(super) fn joint_parts(
    j: &urdf_rs::Joint,
) -> Result<(JointKind, Unit<Vector3<f64>>, JointLimits, Isometry3<f64>), Invalid> {
    let el = || format!("joint \"{}\"", j.name);
    let kind = match j.joint_type {
        urdf_rs::JointType::Fixed => JointKind::Fixed,
        urdf_rs::JointType::Revolute => JointKind::Revolute,
        urdf_rs::JointType::Continuous => JointKind::Continuous,
        urdf_rs::JointType::Prismatic => JointKind::Prismatic,
        ref other => {
            return Err((
                el(),
                format!("type {other:?} is not supported (fixed, revolute, continuous, prismatic)"),
            ))
        }
    };
    let a = Vector3::from(j.axis.xyz.0);
    let axis = if kind == JointKind::Fixed {
        Vector3::x_axis()
    } else {
        if !(a.norm() > 1e-9) || a.iter().any(|v| !v.is_finite()) {
            return Err((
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
            return Err((
                el(),
                format!("<limit> lower {lower} must not exceed upper {upper}"),
            ));
        }
        if !(lim.effort >= 0.0) || !(lim.velocity >= 0.0) {
            return Err((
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
        return Err((el(), "<origin> has a non-finite value".into()));
    }
    Ok((kind, axis, limits, origin))
}
