//! Building the rapier world of a robot model: fixed links merged into their moving
//! ancestor, one dynamic body per moving link with the merged inertials, the collision
//! shapes, and the multibody joints.

use nalgebra::{Isometry3, Matrix3, UnitQuaternion, Vector3};
use rapier3d::math::Pose;
use rapier3d::prelude::*;

use super::{scene, to_pose, to_vec, SimBody};
use crate::robot::{Geometry, JointKind, LinkPoses, RobotModel};

/// Per link: its body and its pose in the body frame; and per body: the link whose frame
/// the body frame is.
pub(super) fn merge_fixed_links(model: &RobotModel) -> (Vec<(usize, Isometry3<f64>)>, Vec<usize>) {
    let mut link_body: Vec<(usize, Isometry3<f64>)> = Vec::with_capacity(model.links.len());
    let mut body_links: Vec<usize> = Vec::new();
    for (i, link) in model.links.iter().enumerate() {
        match link.parent_joint {
            Some(j) if model.joints[j].kind == JointKind::Fixed => {
                let joint = &model.joints[j];
                let (b, off) = link_body[joint.parent_link];
                link_body.push((b, off * joint.origin));
            }
            _ => {
                link_body.push((body_links.len(), Isometry3::identity()));
                body_links.push(i);
            }
        }
    }
    (link_body, body_links)
}

/// A body's merged mass, centre of mass and inertia (body frame).
pub(super) struct Inertial {
    mass: f64,
    com: Vector3<f64>,
    inertia: Matrix3<f64>,
}

/// The merged inertials of the bodies (parallel-axis theorem); the offending link and why
/// for a body without positive mass.
pub(super) fn merged_inertials(
    model: &RobotModel,
    link_body: &[(usize, Isometry3<f64>)],
    body_links: &[usize],
) -> Result<Vec<Inertial>, (usize, &'static str)> {
    let mut masses = vec![0.0f64; body_links.len()];
    let mut first = vec![Vector3::zeros(); body_links.len()];
    for (i, link) in model.links.iter().enumerate() {
        let (b, off) = &link_body[i];
        masses[*b] += link.mass;
        first[*b] += (off * nalgebra::Point3::from(link.com)).coords * link.mass;
    }
    let coms: Vec<Vector3<f64>> = first
        .iter()
        .zip(&masses)
        .map(|(f, &m)| if m > 0.0 { f / m } else { Vector3::zeros() })
        .collect();
    let mut inertias = vec![Matrix3::zeros(); body_links.len()];
    for (i, link) in model.links.iter().enumerate() {
        let (b, off) = &link_body[i];
        let r = off.rotation.to_rotation_matrix();
        let c = (off * nalgebra::Point3::from(link.com)).coords - coms[*b];
        inertias[*b] += r.matrix() * link.inertia * r.matrix().transpose()
            + link.mass * (Matrix3::identity() * c.dot(&c) - c * c.transpose());
    }
    for (b, &l) in body_links.iter().enumerate() {
        if !(masses[b] > 0.0) {
            return Err((
                l,
                "a moving link (with its merged fixed children) needs a positive mass",
            ));
        }
    }

    Ok((0..body_links.len())
        .map(|b| Inertial {
            mass: masses[b],
            com: coms[b],
            inertia: inertias[b],
        })
        .collect())
}

/// One dynamic body per moving link, at its pose in `fk`, with its merged inertial.
pub(super) fn insert_bodies(
    world: &mut PhysicsWorld,
    fk: &LinkPoses,
    body_links: &[usize],
    inertials: &[Inertial],
) -> Vec<SimBody> {
    let mut bodies = Vec::with_capacity(body_links.len());
    for (b, &l) in body_links.iter().enumerate() {
        let it = inertials[b].inertia;
        let mat = rapier3d::math::Matrix::from_cols_array(&[
            it[(0, 0)] as f32,
            it[(1, 0)] as f32,
            it[(2, 0)] as f32,
            it[(0, 1)] as f32,
            it[(1, 1)] as f32,
            it[(2, 1)] as f32,
            it[(0, 2)] as f32,
            it[(1, 2)] as f32,
            it[(2, 2)] as f32,
        ]);
        let mprops = MassProperties::with_inertia_matrix(
            to_vec(&inertials[b].com),
            inertials[b].mass as f32,
            mat,
        );
        let rb = RigidBodyBuilder::dynamic()
            .pose(to_pose(&fk.poses[l]))
            .can_sleep(false)
            .additional_mass_properties(mprops)
            .build();
        let handle = world.bodies.insert(rb);
        bodies.push(SimBody { handle, link: l });
    }
    bodies
}

/// The links' collision shapes (meshes skipped), massless, on their bodies.
pub(super) fn insert_colliders(
    world: &mut PhysicsWorld,
    model: &RobotModel,
    link_body: &[(usize, Isometry3<f64>)],
    bodies: &[SimBody],
    friction: f64,
) {
    for (i, link) in model.links.iter().enumerate() {
        let (b, off) = link_body[i];
        for shape in &link.collisions {
            let builder = match &shape.geometry {
                Geometry::Box { half_extents: h } => {
                    ColliderBuilder::cuboid(h.x as f32, h.y as f32, h.z as f32)
                }
                Geometry::Sphere { radius } => ColliderBuilder::ball(*radius as f32),
                // rapier's cylinder is along +Y; URDF's along +Z: rotated in `local` below.
                Geometry::Cylinder { radius, length } => {
                    ColliderBuilder::cylinder((*length * 0.5) as f32, *radius as f32)
                }
                Geometry::Capsule { radius, length } => {
                    ColliderBuilder::capsule_z((*length * 0.5) as f32, *radius as f32)
                }
                Geometry::Mesh { .. } => continue,
            };
            let mut local = off * shape.origin;
            if matches!(shape.geometry, Geometry::Cylinder { .. }) {
                local *= UnitQuaternion::from_axis_angle(
                    &Vector3::x_axis(),
                    std::f64::consts::FRAC_PI_2,
                );
            }
            let collider = builder
                .position(to_pose(&local))
                .density(0.0)
                .friction(friction as f32)
                .collision_groups(InteractionGroups::new(
                    scene::ROBOT_GROUP,
                    Group::ALL,
                    InteractionTestMode::And,
                ))
                .build();
            world
                .colliders
                .insert_with_parent(collider, bodies[b].handle, &mut world.bodies);
        }
    }
}

/// The multibody joints, parents before children, with force-based motors and the URDF
/// limits: one handle per DoF; the offending element and why for a joint rapier refuses.
pub(super) fn insert_joints(
    world: &mut PhysicsWorld,
    model: &RobotModel,
    link_body: &[(usize, Isometry3<f64>)],
    body_links: &[usize],
    bodies: &[SimBody],
) -> Result<Vec<MultibodyJointHandle>, (String, String)> {
    let mut dof_handles = vec![None; model.ndof()];
    for (b, &l) in body_links.iter().enumerate() {
        let Some(j) = model.links[l].parent_joint else {
            continue;
        };
        let joint = &model.joints[j];
        let (parent_body, poff) = link_body[joint.parent_link];
        let basis = GenericJoint::complete_ang_frame(to_vec(&joint.axis.into_inner()));
        let basis = Pose::from_rotation(basis);
        let frame1 = to_pose(&(poff * joint.origin)) * basis;
        let frame2 = basis;
        let limits = joint.limits;
        let generic = match joint.kind {
            JointKind::Revolute | JointKind::Continuous => {
                let mut g = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                    .local_frame1(frame1)
                    .local_frame2(frame2)
                    .contacts_enabled(false)
                    .motor_model(JointAxis::AngX, MotorModel::ForceBased)
                    .motor_max_force(JointAxis::AngX, limits.effort as f32);
                if joint.kind == JointKind::Revolute {
                    g = g.limits(JointAxis::AngX, [limits.lower as f32, limits.upper as f32]);
                }
                g.build()
            }
            JointKind::Prismatic => GenericJointBuilder::new(JointAxesMask::LOCKED_PRISMATIC_AXES)
                .local_frame1(frame1)
                .local_frame2(frame2)
                .contacts_enabled(false)
                .motor_model(JointAxis::LinX, MotorModel::ForceBased)
                .motor_max_force(JointAxis::LinX, limits.effort as f32)
                .limits(JointAxis::LinX, [limits.lower as f32, limits.upper as f32])
                .build(),
            JointKind::Fixed => unreachable!("fixed links are merged"),
        };
        let handle = world
            .multibody_joints
            .insert(bodies[parent_body].handle, bodies[b].handle, generic, true)
            .ok_or_else(|| {
                (
                    format!("joint \"{}\"", joint.name),
                    "rapier refused the multibody joint (a loop?)".to_string(),
                )
            })?;
        dof_handles[joint.dof.expect("moving joint has a dof")] = Some(handle);
    }
    dof_handles
        .into_iter()
        .enumerate()
        .map(|(d, h)| {
            h.ok_or_else(|| {
                (
                    format!("joint \"{}\"", model.joints[model.dof_joints[d]].name),
                    "has no body".to_string(),
                )
            })
        })
        .collect()
}
