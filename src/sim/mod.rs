//! The physics stage: the robot as a rapier reduced-coordinate multibody on a ground plane.
//!
//! Fixed links are merged into their moving ancestor (mass, centre of mass and inertia
//! combined with the parallel-axis theorem), the URDF inertials are used as given (collider
//! density 0), gravity is -Z, bodies never sleep. Joint PD runs inside rapier's implicit
//! motors (`ForceBased`, so gains are in N·m/rad) at the physics rate; the controller updates
//! targets at its own rate through [`RobotSim::apply_command`].

mod build;
pub mod scene;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;

use crate::interface::{JointCommand, MeasuredState};
use crate::robot::{ActuatorTable, Configuration, JointKind, RobotModel};
use build::{insert_bodies, insert_colliders, insert_joints, merge_fixed_links, merged_inertials};

/// Errors from building or stepping a simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The model cannot be simulated as given.
    #[error("{model}: {element}: {message}")]
    Model {
        /// The model's source file.
        model: String,
        /// The offending element.
        element: String,
        /// What is wrong.
        message: String,
    },
    /// The simulation state became non-finite or exploded.
    #[error("physics diverged at t = {time:.3} s: {what}")]
    Diverged {
        /// Simulated time of the failure (s).
        time: f64,
        /// What was found.
        what: String,
    },
    /// A configuration setting is out of range.
    #[error("simulation setting {field}: {message}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// The physics presets by name (`default` is `accurate`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum PhysicsPreset {
    /// dt 0.002 s, 1 substep: standing and replay checks.
    #[serde(alias = "default")]
    #[value(alias = "default")]
    Accurate,
    /// dt 0.005 s, 2 substeps: the suites.
    Fast,
    /// dt 0.002 s, 4 substeps: convergence checks.
    Reference,
    /// dt 0.005 s, 2 substeps, the learned policies' own runs.
    Policy,
}

impl PhysicsPreset {
    /// The preset of that name (`default`: `accurate`).
    pub fn named(name: &str) -> Option<Self> {
        match name {
            "policy" => Some(Self::Policy),
            "accurate" | "default" => Some(Self::Accurate),
            "fast" => Some(Self::Fast),
            "reference" => Some(Self::Reference),
            _ => None,
        }
    }

    /// Its name in files and reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Accurate => "accurate",
            Self::Fast => "fast",
            Self::Reference => "reference",
            Self::Policy => "policy",
        }
    }
}

/// Physics settings. `substeps` is rapier's `num_solver_iterations` (its TGS-soft solver
/// substeps the whole step that many times, rebuilding the multibody mass matrix each time).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SimConfig {
    /// A short name for reports.
    pub name: String,
    /// Physics time step (s).
    pub dt: f64,
    /// Solver substeps per step.
    pub substeps: usize,
    /// Internal PGS iterations per substep.
    pub pgs_iterations: usize,
    /// Coulomb friction of robot and ground colliders.
    pub friction: f64,
    /// Whether links of the robot collide with each other (adjacent links never do).
    pub self_collision: bool,
    /// Gravity magnitude along -Z (m/s²).
    pub gravity: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self::accurate()
    }
}

impl SimConfig {
    /// The default: 500 Hz physics, one substep of 2 ms.
    pub fn accurate() -> Self {
        Self {
            name: "accurate".into(),
            dt: 0.002,
            substeps: 1,
            pgs_iterations: 1,
            friction: 1.0,
            self_collision: false,
            gravity: 9.81,
        }
    }

    /// The fast mode: 200 Hz physics with two substeps of 2.5 ms (the longest substep
    /// measured stable for the G1 with stiff PD; 3 ms and longer substeps fall): about 24%
    /// less wall time per simulated second than `accurate`.
    pub fn fast() -> Self {
        Self {
            name: "fast".into(),
            dt: 0.005,
            substeps: 2,
            ..Self::accurate()
        }
    }

    /// A reference-quality setting: 500 Hz with four substeps (the notes' first measured
    /// configuration; about four times the cost of `accurate`).
    pub fn reference() -> Self {
        Self {
            name: "reference".into(),
            substeps: 4,
            ..Self::accurate()
        }
    }

    /// The learned trackers' preset: 200 Hz physics (the holosoma policies' training rate)
    /// with two substeps of 2.5 ms, the cheapest setting measured to walk the holosoma
    /// locomotion policy within 10 % of MuJoCo's distance and 0.3 m of its lateral drift on
    /// every bench command (`wbumi bench-policies`; one substep drifts up to 1.2 m: the
    /// stance soles slide and twist 4 to 6 times as much as in MuJoCo).
    pub fn policy() -> Self {
        Self {
            name: "policy".into(),
            ..Self::fast()
        }
    }

    /// Looks a preset up by name (`accurate`, `fast`, `reference`, `policy`).
    pub fn preset(name: &str) -> Option<Self> {
        PhysicsPreset::named(name).map(Self::of)
    }

    /// The settings of a preset.
    pub fn of(preset: PhysicsPreset) -> Self {
        match preset {
            PhysicsPreset::Policy => Self::policy(),
            PhysicsPreset::Accurate => Self::accurate(),
            PhysicsPreset::Fast => Self::fast(),
            PhysicsPreset::Reference => Self::reference(),
        }
    }

    /// The preset with its step and substeps overridden where given (the name then says
    /// so: `fast-dt0.004-sub3`).
    pub fn preset_with(preset: PhysicsPreset, dt: Option<f64>, substeps: Option<usize>) -> Self {
        let mut c = Self::of(preset);
        if let Some(dt) = dt {
            c.dt = dt;
            c.name = format!("{}-dt{dt}", c.name);
        }
        if let Some(s) = substeps {
            c.substeps = s;
            c.name = format!("{}-sub{s}", c.name);
        }
        c
    }

    /// All presets, for benchmarks.
    pub fn presets() -> Vec<Self> {
        vec![Self::accurate(), Self::fast(), Self::reference()]
    }

    fn validate(&self) -> Result<(), SimError> {
        let bad = |field, message: String| Err(SimError::Config { field, message });
        if !(self.dt > 0.0 && self.dt <= 0.02) {
            return bad("dt", format!("must be in (0, 0.02] s, got {}", self.dt));
        }
        if self.substeps == 0 || self.substeps > 64 {
            return bad("substeps", format!("must be 1..=64, got {}", self.substeps));
        }
        if self.pgs_iterations == 0 || self.pgs_iterations > 64 {
            return bad(
                "pgs_iterations",
                format!("must be 1..=64, got {}", self.pgs_iterations),
            );
        }
        if !(self.friction >= 0.0 && self.friction.is_finite()) {
            return bad("friction", format!("must be >= 0, got {}", self.friction));
        }
        if !self.gravity.is_finite() {
            return bad("gravity", "must be finite".into());
        }
        Ok(())
    }
}

fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion().coords; // i j k w
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32).normalize(),
    )
}

fn from_pose(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
            r.w as f64, r.x as f64, r.y as f64, r.z as f64,
        )),
    )
}

fn to_vec(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

fn from_vec(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

/// Gains of the root assist spring-damper (see [`RobotSim::set_root_assist`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RootAssistGains {
    /// Position stiffness (N/m).
    pub kp_n_m: f64,
    /// Linear damping (N·s/m).
    pub kd_n_s_m: f64,
    /// Orientation stiffness (N·m/rad).
    pub kp_nm_rad: f64,
    /// Angular damping (N·m·s/rad).
    pub kd_nms_rad: f64,
}

impl Default for RootAssistGains {
    fn default() -> Self {
        Self {
            kp_n_m: 3000.0,
            kd_n_s_m: 200.0,
            kp_nm_rad: 300.0,
            kd_nms_rad: 10.0,
        }
    }
}

/// A robot-ground contact point.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ContactPoint {
    /// World position (m).
    pub position: Vector3<f64>,
    /// Normal force (N).
    pub normal_force_n: f64,
}

/// One moving body of the simulation: a link with a degree of freedom (or the root) plus the
/// fixed links merged into it.
#[derive(Debug, Clone)]
struct SimBody {
    handle: RigidBodyHandle,
    /// The link whose frame is the body frame.
    link: usize,
}

/// The robot in a rapier world with a ground plane.
pub struct RobotSim {
    world: PhysicsWorld,
    config: SimConfig,
    bodies: Vec<SimBody>,
    /// For each model link: (body index, pose of the link in the body frame).
    link_body: Vec<(usize, Isometry3<f64>)>,
    /// For each dof: the multibody joint handle of its link.
    dof_handles: Vec<MultibodyJointHandle>,
    /// Effort limit per dof (N·m).
    effort: Vec<f64>,
    /// The motor axis of each dof (AngX for revolute joints, LinX for prismatic).
    dof_axis: Vec<JointAxis>,
    ground: ColliderHandle,
    time: f64,
    steps: u64,
    /// Scene objects and what the hands hold.
    scene: scene::SceneState,
    /// The body carrying each sole frame (left, right), for foot contact forces.
    foot_bodies: Option<[RigidBodyHandle; 2]>,
    /// The foot force sensors' filtered readings: per foot, the normal force (N) and its
    /// moment about the world origin (N·m, `Σ p f`), see [`FOOT_SENSOR_TIME_CONSTANT_S`].
    foot_sensor: [(f64, Vector3<f64>); 2],
}

/// Time constant (s) of the first-order filter on the foot force readings
/// ([`RobotSim::foot_contacts`]). One physics step's contact impulses are no sensor
/// reading: as a new contact point comes in, one 2 ms step can carry 1300 N on a sole and
/// the step a control tick later none, while the robot stands on it; the balance tracker's
/// force difference control, fed such a spike, moved the soles 2 cm apart in one tick and
/// bounced the robot off the floor. A foot force sensor filters (a 16 Hz low pass here), and
/// the 50 Hz control samples the filtered signal.
pub const FOOT_SENSOR_TIME_CONSTANT_S: f64 = 0.01;

impl RobotSim {
    /// Builds the world with the robot standing in `initial` (zero velocity).
    pub fn new(
        model: &RobotModel,
        actuators: &ActuatorTable,
        config: &SimConfig,
        initial: &Configuration,
    ) -> Result<Self, SimError> {
        config.validate()?;
        let model_err = |element: String, message: String| SimError::Model {
            model: model.source.display().to_string(),
            element,
            message,
        };
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -(config.gravity as f32));
        world.integration_parameters.dt = config.dt as f32;
        world.integration_parameters.num_solver_iterations = config.substeps;
        world.integration_parameters.num_internal_pgs_iterations = config.pgs_iterations;

        let (link_body, body_links) = merge_fixed_links(model);
        let inertials = merged_inertials(model, &link_body, &body_links)
            .map_err(|(l, m)| model_err(format!("link \"{}\"", model.links[l].name), m.into()))?;
        let fk = model.forward_kinematics(initial);
        let bodies = insert_bodies(&mut world, &fk, &body_links, &inertials);
        insert_colliders(&mut world, model, &link_body, &bodies, config.friction);
        // Ground: a 200 m x 200 m slab whose top face is z = 0.
        let ground_body = world.bodies.insert(
            RigidBodyBuilder::fixed()
                .translation(Vector::new(0.0, 0.0, -0.5))
                .build(),
        );
        let ground = world.colliders.insert_with_parent(
            ColliderBuilder::cuboid(100.0, 100.0, 0.5)
                .friction(config.friction as f32)
                .build(),
            ground_body,
            &mut world.bodies,
        );

        let dof_handles = insert_joints(&mut world, model, &link_body, &body_links, &bodies)
            .map_err(|(element, message)| model_err(element, message))?;
        let effort: Vec<f64> = model
            .dof_joints
            .iter()
            .map(|&j| model.joints[j].limits.effort)
            .collect();

        let dof_axis: Vec<JointAxis> = model
            .dof_joints
            .iter()
            .map(|&j| {
                if model.joints[j].kind == JointKind::Prismatic {
                    JointAxis::LinX
                } else {
                    JointAxis::AngX
                }
            })
            .collect();
        let mut sim = Self {
            dof_axis,
            world,
            config: config.clone(),
            bodies,
            link_body,
            dof_handles,
            effort,
            ground,
            time: 0.0,
            steps: 0,
            scene: scene::SceneState::default(),
            foot_bodies: None,
            foot_sensor: [(0.0, Vector3::zeros()); 2],
        };
        let sole_body = |name: &str| {
            model
                .link_index(name)
                .map(|l| sim.bodies[sim.link_body[l].0].handle)
        };
        if let (Some(l), Some(r)) = (
            sole_body(crate::robot::g1_frames::LEFT_SOLE),
            sole_body(crate::robot::g1_frames::RIGHT_SOLE),
        ) {
            sim.foot_bodies = Some([l, r]);
        }
        if let Some(h) = sim.dof_handles.first().copied() {
            let (mb, _) = sim.world.multibody_joints.get_mut(h).expect("inserted");
            mb.set_self_contacts_enabled(config.self_collision);
            for (d, &h2) in sim.dof_handles.iter().enumerate() {
                let (mb, link_id) = sim.world.multibody_joints.get_mut(h2).expect("inserted");
                let aid = mb.link(link_id).expect("link").assembly_id();
                mb.armature_mut()[aid] = actuators.joints[d].armature as f32;
            }
        }
        sim.set_configuration(initial);
        Ok(sim)
    }

    /// The settings this world runs with.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The ground collider (for contact queries).
    pub fn ground(&self) -> ColliderHandle {
        self.ground
    }

    /// Teleports the robot to `cfg` with zero velocity.
    pub fn set_configuration(&mut self, cfg: &Configuration) {
        self.foot_sensor = [(0.0, Vector3::zeros()); 2];
        let Some(&h0) = self.dof_handles.first() else {
            let root = self.bodies[0].handle;
            self.world.bodies[root].set_position(to_pose(&cfg.base), true);
            return;
        };
        let (mb, _) = self.world.multibody_joints.get_mut(h0).expect("inserted");
        let mut disp = vec![0.0f32; mb.ndofs()];
        // root free joint: translation coords and rotation
        let root = mb.root();
        let cur = from_pose(root.local_to_world());
        let dt = cfg.base.translation.vector - cur.translation.vector;
        let dr = (cfg.base.rotation * cur.rotation.inverse()).scaled_axis();
        for i in 0..3 {
            disp[i] = dt[i] as f32;
            disp[3 + i] = dr[i] as f32;
        }
        for (d, &h) in self.dof_handles.iter().enumerate() {
            let ci = self.coord_index(d);
            let (mb, link_id) = self.world.multibody_joints.get(h).expect("inserted");
            let link = mb.link(link_id).expect("link");
            disp[link.assembly_id()] = cfg.q[d] as f32 - link.joint().coords()[ci];
        }
        let (mb, _) = self.world.multibody_joints.get_mut(h0).expect("inserted");
        mb.apply_displacements(&disp);
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
        for b in &self.bodies {
            let rb = &mut self.world.bodies[b.handle];
            rb.set_linvel(Vector::ZERO, true);
            rb.set_angvel(Vector::ZERO, true);
        }
    }

    /// Sets the PD targets and gains of every joint motor (held until the next call).
    pub fn apply_command(&mut self, cmd: &JointCommand) {
        for (d, &h) in self.dof_handles.iter().enumerate() {
            let (mb, link_id) = self.world.multibody_joints.get_mut(h).expect("inserted");
            let link = mb.link_mut(link_id).expect("link");
            // Feed-forward torque folded into the position target: kp (q* + tau/kp - q) =
            // kp (q* - q) + tau, with the motor's force limit applied to the sum.
            let kp = cmd.kp[d];
            let q_target = if kp > 0.0 {
                cmd.q[d] + cmd.tau_ff[d] / kp
            } else {
                cmd.q[d]
            };
            let axis = self.dof_axis[d];
            link.joint.data.set_motor(
                axis,
                q_target as f32,
                cmd.qd[d] as f32,
                kp as f32,
                cmd.kd[d] as f32,
            );
            link.joint
                .data
                .set_motor_max_force(axis, self.effort[d] as f32);
        }
    }

    /// Sets a virtual spring-damper on the root (pelvis) towards `target` ("root assist":
    /// an external wrench no real robot has, for users who only want kinematic plausibility).
    /// The wrench, computed from the current state, is held until the next call (call it
    /// every physics step); it is returned as (force N, torque N·m), world frame.
    pub fn set_root_assist(
        &mut self,
        target: &Isometry3<f64>,
        gains: &RootAssistGains,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let root = &mut self.world.bodies[self.bodies[0].handle];
        let pose = from_pose(root.position());
        let p = pose.translation.vector;
        let v = from_vec(root.velocity_at_point(root.translation()));
        let w = from_vec(root.angvel());
        let force = (target.translation.vector - p) * gains.kp_n_m - v * gains.kd_n_s_m;
        let rot_err = (target.rotation * pose.rotation.inverse()).scaled_axis();
        let torque = rot_err * gains.kp_nm_rad - w * gains.kd_nms_rad;
        root.reset_forces(true);
        root.reset_torques(true);
        root.add_force_at_point(to_vec(&force), to_vec(&p), true);
        root.add_torque(to_vec(&torque), true);
        (force, torque)
    }

    /// Pushes the root (pelvis) with `force` (N, world frame) at its centre of mass until the
    /// next call; a zero force removes the push.
    pub fn set_root_push(&mut self, force: &Vector3<f64>) {
        let root = &mut self.world.bodies[self.bodies[0].handle];
        root.reset_forces(true);
        if *force != Vector3::zeros() {
            root.add_force(to_vec(force), true);
        }
    }

    /// Removes the root assist wrench.
    pub fn clear_root_assist(&mut self) {
        let root = &mut self.world.bodies[self.bodies[0].handle];
        root.reset_forces(true);
        root.reset_torques(true);
    }

    /// Advances one physics step; fails if the state is no longer finite or explodes.
    pub fn step(&mut self) -> Result<(), SimError> {
        self.world.step();
        self.time += self.config.dt;
        self.steps += 1;
        if !self.scene.objects.is_empty() {
            self.update_scene_collisions();
        }
        self.update_foot_sensor();
        let root = &self.world.bodies[self.bodies[0].handle];
        let p = root.translation();
        let v = root.linvel();
        let w = root.angvel();
        if !(p.is_finite() && v.is_finite() && w.is_finite()) {
            return Err(SimError::Diverged {
                time: self.time,
                what: "root pose or velocity is not finite".into(),
            });
        }
        if v.length() > 50.0 || w.length() > 200.0 || p.length() > 1e4 {
            return Err(SimError::Diverged {
                time: self.time,
                what: format!(
                    "root speed {:.1} m/s, angular speed {:.1} rad/s",
                    v.length(),
                    w.length()
                ),
            });
        }
        Ok(())
    }

    /// World pose of a model link (or frame).
    pub fn link_pose(&self, link: usize) -> Isometry3<f64> {
        let (b, off) = &self.link_body[link];
        from_pose(self.world.bodies[self.bodies[*b].handle].position()) * off
    }

    /// The measured state: root pose and velocity (world frame, at the root origin), joint
    /// positions and velocities. This is what a real G1's state estimator provides.
    pub fn measure(&self) -> MeasuredState {
        let root = &self.world.bodies[self.bodies[0].handle];
        let base = from_pose(root.position());
        let lin = from_vec(root.velocity_at_point(root.translation()));
        let ang = from_vec(root.angvel());
        let mut q = Vec::with_capacity(self.dof_handles.len());
        let mut qd = Vec::with_capacity(self.dof_handles.len());
        for (d, &h) in self.dof_handles.iter().enumerate() {
            let (mb, link_id) = self.world.multibody_joints.get(h).expect("inserted");
            let link = mb.link(link_id).expect("link");
            q.push(link.joint().coords()[self.coord_index(d)] as f64);
            qd.push(mb.joint_velocity(link)[0] as f64);
        }
        MeasuredState {
            time: self.time,
            config: Configuration { base, q },
            base_lin_vel: lin,
            base_ang_vel: ang,
            qd,
            feet: self.foot_contacts(),
        }
    }

    /// Normal force and centre of pressure of each foot's ground contacts, as foot force
    /// sensors measure them: filtered over the last steps with
    /// [`FOOT_SENSOR_TIME_CONSTANT_S`].
    pub fn foot_contacts(&self) -> [crate::interface::FootContact; 2] {
        self.foot_sensor
            .map(|(force, moment)| crate::interface::FootContact {
                normal_force_n: force,
                cop: if force > 0.0 {
                    moment / force
                } else {
                    Vector3::zeros()
                },
            })
    }

    /// Folds the last step's foot contact forces into the filtered sensor readings.
    fn update_foot_sensor(&mut self) {
        let Some(handles) = self.foot_bodies else {
            return;
        };
        let mut now = [(0.0, Vector3::zeros()); 2];
        self.for_each_ground_contact(|body, position, force| {
            if let Some(foot) = handles.iter().position(|h| Some(*h) == body) {
                now[foot].0 += force;
                now[foot].1 += position * force;
            }
        });
        let a = 1.0 - (-self.config.dt / FOOT_SENSOR_TIME_CONSTANT_S).exp();
        for (sensor, (force, moment)) in self.foot_sensor.iter_mut().zip(now) {
            sensor.0 += a * (force - sensor.0);
            sensor.1 += a * (moment - sensor.1);
        }
    }

    /// Calls `visit(body, world position, normal force N)` for every robot-ground contact
    /// point of the last step that pushed (the contact impulse over the step), `body` being
    /// the rapier body of the robot collider.
    fn for_each_ground_contact(
        &self,
        mut visit: impl FnMut(Option<RigidBodyHandle>, Vector3<f64>, f64),
    ) {
        for pair in self.world.narrow_phase.contact_pairs_with(self.ground) {
            let ground_first = pair.collider1 == self.ground;
            let other = if ground_first {
                pair.collider2
            } else {
                pair.collider1
            };
            let Some(co) = self.world.colliders.get(other) else {
                continue;
            };
            let pose = co.position();
            for m in pair.manifolds() {
                for p in &m.points {
                    if p.data.impulse <= 0.0 {
                        continue;
                    }
                    let local = if ground_first { p.local_p2 } else { p.local_p1 };
                    visit(
                        co.parent(),
                        from_vec(pose.transform_point(local)),
                        p.data.impulse as f64 / self.config.dt,
                    );
                }
            }
        }
    }

    /// Index of dof `d`'s coordinate in its multibody joint's 6-vector (3 = AngX, 0 = LinX).
    fn coord_index(&self, d: usize) -> usize {
        if self.dof_axis[d] == JointAxis::LinX {
            0
        } else {
            3
        }
    }

    /// Number of rapier bodies of the robot (after merging fixed links).
    pub fn num_bodies(&self) -> usize {
        self.bodies.len()
    }

    /// Number of robot-ground contact points in the last step.
    pub fn ground_contact_points(&self) -> usize {
        let mut n = 0;
        for pair in self.world.narrow_phase.contact_pairs_with(self.ground) {
            for m in pair.manifolds() {
                n += m.data.solver_contacts.len();
            }
        }
        n
    }

    /// Robot-ground contact points of the last step: world position and normal force (N,
    /// the contact impulse over the step).
    pub fn ground_contacts(&self) -> Vec<ContactPoint> {
        let mut out = Vec::new();
        self.for_each_ground_contact(|_, position, normal_force_n| {
            out.push(ContactPoint {
                position,
                normal_force_n,
            })
        });
        out
    }

    /// Total mass of the robot's rapier bodies (kg); equals the model's after the first step.
    pub fn robot_mass(&self) -> f64 {
        self.bodies
            .iter()
            .map(|b| self.world.bodies[b.handle].mass() as f64)
            .sum()
    }

    /// The model link that is each rapier body's frame.
    pub fn body_links(&self) -> Vec<usize> {
        self.bodies.iter().map(|b| b.link).collect()
    }
}
