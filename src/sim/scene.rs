//! Scene objects in the robot's world: fixed furniture, free bodies, drawers on damped
//! prismatic joints, and a gripper model per hand (closing near an object attaches it with a
//! fixed joint; opening releases it with the velocity it has).
//!
//! A held object does not collide with the robot (the fingers that would hold it are not
//! modelled), nor for [`RELEASE_NO_COLLISION_S`] after release, so that a release inside the
//! hand's shapes does not pop it.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;

use super::{from_pose, from_vec, to_pose, to_vec, RobotSim, SimError};
use crate::scenario::{BodyKind, ObjectSpec, Scenario};

/// How long a released object keeps ignoring the robot (s).
pub const RELEASE_NO_COLLISION_S: f64 = 0.3;

/// Collision groups: the robot is group 1, scene objects group 2, the ground all.
pub(crate) const ROBOT_GROUP: Group = Group::GROUP_1;
const OBJECT_GROUP: Group = Group::GROUP_2;

/// One object of the scene in the world.
#[derive(Debug, Clone)]
pub(crate) struct SceneBody {
    pub(crate) name: String,
    pub(crate) body: RigidBodyHandle,
    pub(crate) collider: ColliderHandle,
    pub(crate) kind: BodyKind,
    /// A drawer's closed pose and opening axis (world).
    pub(crate) slide: Option<(Vector3<f64>, Vector3<f64>)>,
    /// Until when (sim time) it ignores the robot after a release.
    pub(crate) ignore_robot_until: f64,
}

/// What a hand holds.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Held {
    pub(crate) object: usize,
    pub(crate) joint: ImpulseJointHandle,
}

/// The scene part of a [`RobotSim`].
#[derive(Debug, Clone, Default)]
pub(crate) struct SceneState {
    pub(crate) objects: Vec<SceneBody>,
    pub(crate) held: [Option<Held>; 2],
}

fn shape_of(o: &ObjectSpec) -> ColliderBuilder {
    match o.shape.as_str() {
        "box" => {
            let s = o.size.expect("validated");
            ColliderBuilder::cuboid(
                (s[0] * 0.5) as f32,
                (s[1] * 0.5) as f32,
                (s[2] * 0.5) as f32,
            )
        }
        "cylinder" => {
            let (r, h) = (o.radius.expect("validated"), o.height.expect("validated"));
            // rapier's cylinder is along y: rotated to z below
            ColliderBuilder::cylinder((h * 0.5) as f32, r as f32).rotation(
                rapier3d::math::Vector::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0),
            )
        }
        _ => ColliderBuilder::ball(o.radius.expect("validated") as f32),
    }
}

/// An object's world pose as written in its spec.
pub fn spec_pose(o: &ObjectSpec) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(o.position[0], o.position[1], o.position[2]),
        UnitQuaternion::from_euler_angles(0.0, 0.0, o.yaw_deg.to_radians()),
    )
}

impl RobotSim {
    /// Adds the objects of `scenario` to the world (drawers start `open_m` out).
    pub fn add_scene(&mut self, scenario: &Scenario) -> Result<(), SimError> {
        for o in &scenario.objects {
            let mut pose = spec_pose(o);
            let slide = o.slide.as_ref().map(|s| {
                let axis = Vector3::new(s.axis[0], s.axis[1], s.axis[2]);
                (pose.translation.vector, axis)
            });
            if let (Some(s), Some((_, axis))) = (&o.slide, slide) {
                pose.translation.vector += axis * s.open_m;
            }
            let builder = match o.body {
                BodyKind::Fixed => RigidBodyBuilder::fixed(),
                BodyKind::Dynamic | BodyKind::Drawer => {
                    RigidBodyBuilder::dynamic().can_sleep(false)
                }
            };
            let body = self
                .world
                .bodies
                .insert(builder.pose(to_pose(&pose)).build());
            let mut collider =
                shape_of(o)
                    .friction(o.friction as f32)
                    .collision_groups(InteractionGroups::new(
                        OBJECT_GROUP,
                        Group::ALL,
                        InteractionTestMode::And,
                    ));
            collider = match o.mass_kg {
                Some(m) if o.body != BodyKind::Fixed => collider.mass(m as f32),
                _ => collider,
            };
            let collider = self.world.colliders.insert_with_parent(
                collider.build(),
                body,
                &mut self.world.bodies,
            );
            if let (Some(s), Some((closed, axis))) = (&o.slide, slide) {
                let parent = self
                    .scene
                    .objects
                    .iter()
                    .find(|p| p.name == s.parent)
                    .ok_or_else(|| SimError::Config {
                        field: "slide.parent",
                        message: format!("{}: no object \"{}\"", o.name, s.parent),
                    })?;
                let parent_pose = from_pose(self.world.bodies[parent.body].position());
                let anchor = parent_pose.inverse() * Point3::from(closed);
                let axis1 = parent_pose.rotation.inverse() * axis;
                let axis2 = pose.rotation.inverse() * axis;
                let joint = PrismaticJointBuilder::new(to_vec(&axis1))
                    .local_axis1(to_vec(&axis1))
                    .local_axis2(to_vec(&axis2))
                    .local_anchor1(to_vec(&anchor.coords))
                    .local_anchor2(rapier3d::math::Vector::ZERO)
                    .limits([0.0, s.travel_m as f32])
                    .motor_model(MotorModel::ForceBased)
                    .motor_velocity(0.0, s.damping_n_s_m as f32)
                    .contacts_enabled(false);
                self.world
                    .impulse_joints
                    .insert(parent.body, body, joint, true);
            }
            self.scene.objects.push(SceneBody {
                name: o.name.clone(),
                body,
                collider,
                kind: o.body,
                slide,
                ignore_robot_until: f64::NEG_INFINITY,
            });
        }
        Ok(())
    }

    /// Number of scene objects.
    pub fn num_objects(&self) -> usize {
        self.scene.objects.len()
    }

    /// Index of a scene object by name.
    pub fn object_index(&self, name: &str) -> Option<usize> {
        self.scene.objects.iter().position(|o| o.name == name)
    }

    /// Name of scene object `i`.
    pub fn object_name(&self, i: usize) -> &str {
        &self.scene.objects[i].name
    }

    /// World pose of scene object `i`.
    pub fn object_pose(&self, i: usize) -> Isometry3<f64> {
        from_pose(self.world.bodies[self.scene.objects[i].body].position())
    }

    /// Linear velocity of scene object `i` (m/s).
    pub fn object_velocity(&self, i: usize) -> Vector3<f64> {
        from_vec(self.world.bodies[self.scene.objects[i].body].linvel())
    }

    /// A drawer's opening along its slide (m; 0 = closed); `None` for other objects.
    pub fn drawer_opening(&self, i: usize) -> Option<f64> {
        let (closed, axis) = self.scene.objects[i].slide?;
        Some((self.object_pose(i).translation.vector - closed).dot(&axis))
    }

    /// The object hand `hand` (0 left, 1 right) holds.
    pub fn held_object(&self, hand: usize) -> Option<usize> {
        self.scene.held[hand].map(|h| h.object)
    }

    /// Closes hand `hand`, whose EE frame is model link `ee_link`: attaches the nearest free
    /// object whose surface is within `radius` of the EE point with a fixed joint at their
    /// current relative pose. Returns the object, or `None` when nothing is in reach.
    pub fn gripper_close(&mut self, hand: usize, ee_link: usize, radius: f64) -> Option<usize> {
        if self.scene.held[hand].is_some() {
            return self.scene.held[hand].map(|h| h.object);
        }
        let ee = self.link_pose(ee_link).translation.vector;
        let held_by_other = self.scene.held[1 - hand].map(|h| h.object);
        let mut best: Option<(usize, f64)> = None;
        for (i, o) in self.scene.objects.iter().enumerate() {
            if o.kind != BodyKind::Dynamic || Some(i) == held_by_other {
                continue;
            }
            let co = &self.world.colliders[o.collider];
            let d = co
                .shape()
                .distance_to_point(co.position(), to_vec(&ee), true) as f64;
            if d <= radius && best.is_none_or(|(_, b)| d < b) {
                best = Some((i, d));
            }
        }
        let (i, _) = best?;
        let hand_body = self.bodies[self.link_body[ee_link].0].handle;
        let hb = from_pose(self.world.bodies[hand_body].position());
        let ob = self.object_pose(i);
        let joint = FixedJointBuilder::new()
            .local_frame1(to_pose(&(hb.inverse() * ob)))
            .local_frame2(rapier3d::math::Pose::IDENTITY)
            .contacts_enabled(false);
        let o = &self.scene.objects[i];
        let joint = self
            .world
            .impulse_joints
            .insert(hand_body, o.body, joint, true);
        self.set_ignore_robot(i, true);
        self.scene.held[hand] = Some(Held { object: i, joint });
        Some(i)
    }

    /// Opens hand `hand`: releases what it holds (with the velocity it has). Returns it.
    pub fn gripper_open(&mut self, hand: usize) -> Option<usize> {
        let h = self.scene.held[hand].take()?;
        self.world.impulse_joints.remove(h.joint, true);
        self.scene.objects[h.object].ignore_robot_until = self.time + RELEASE_NO_COLLISION_S;
        Some(h.object)
    }

    /// Restores robot collisions of released objects whose grace time has passed (called
    /// every step).
    pub(crate) fn update_scene_collisions(&mut self) {
        for i in 0..self.scene.objects.len() {
            let o = &self.scene.objects[i];
            let held = self.scene.held.iter().flatten().any(|h| h.object == i);
            if !held && o.ignore_robot_until.is_finite() && self.time >= o.ignore_robot_until {
                self.scene.objects[i].ignore_robot_until = f64::NEG_INFINITY;
                self.set_ignore_robot(i, false);
            }
        }
    }

    fn set_ignore_robot(&mut self, i: usize, ignore: bool) {
        let filter = if ignore {
            Group::ALL.difference(ROBOT_GROUP)
        } else {
            Group::ALL
        };
        let c = self.scene.objects[i].collider;
        self.world.colliders[c].set_collision_groups(InteractionGroups::new(
            OBJECT_GROUP,
            filter,
            InteractionTestMode::And,
        ));
    }
}
