//! Floating-base rigid-body dynamics of the kinematic tree: inverse dynamics (the recursive
//! Newton–Euler algorithm), the joint-space mass matrix, and the contact wrench a motion
//! needs from the ground.
//!
//! The equations of motion, in the conventions of [`super::kinematics`] (generalized velocity
//! `v` = root linear velocity at its origin and angular velocity, both in world axes, then
//! `q̇`; `a = v̇`, the root's part the classical acceleration of its origin):
//!
//! `M(q) a + h(q, v) = Sᵀ τ + Σ J_cᵀ f_c`,
//!
//! with `h` the Coriolis, centrifugal and gravity forces. [`RobotModel::inverse_dynamics`]
//! gives the left side for any `a`; its first six entries are the force and the moment (about
//! the root origin, world axes) that the environment must apply to the robot for that motion,
//! since the root is unactuated. Rotor armature is not included (the simulator adds it to the
//! joint diagonal; add [`super::ActuatorSpec::armature`] to `M` where it matters).
//!
//! Why our own: the tree and its conventions are wbumi's (the IK, the trackers and the
//! simulator read the same [`RobotModel`]); the Rust rigid-body crates with RNEA (e.g.
//! `rapier3d`'s multibodies) keep their dynamics internal to the simulation, and a tracker
//! must not read the simulator's model, only its own.

use nalgebra::{DMatrix, DVector, Point3, Vector3};

use super::kinematics::{Configuration, LinkPoses};
use super::model::{JointKind, RobotModel};

/// The total wrench the ground (or whatever the robot touches) must apply for a motion: the
/// unactuated root's rows of the inverse dynamics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactWrench {
    /// Total force on the robot, world axes (N).
    pub force: Vector3<f64>,
    /// Total moment about the world origin, world axes (N·m).
    pub moment: Vector3<f64>,
}

impl ContactWrench {
    /// The point on the plane `z = height` about which the wrench has no horizontal moment
    /// (the zero-moment point of the motion, or centre of pressure of the contact forces);
    /// `None` when the force does not push up (`force.z` below `min_normal_n`): the motion
    /// needs the robot pulled down or thrown, which the ground cannot do.
    pub fn zmp(&self, height: f64, min_normal_n: f64) -> Option<Point3<f64>> {
        let f = self.force;
        if f.z < min_normal_n.max(1e-9) {
            return None;
        }
        // moment about p = (x, y, h): n_p = n_0 - p × f; its x and y components vanish
        let n = self.moment;
        let x = (-n.y + height * f.x) / f.z;
        let y = (n.x + height * f.y) / f.z;
        Some(Point3::new(x, y, height))
    }
}

impl RobotModel {
    /// Inverse dynamics (recursive Newton–Euler, world axes): the generalized force
    /// `M(q) a + h(q, v)` (length [`Self::nv`]) that moves the robot at configuration `cfg`
    /// with velocity `v` at acceleration `a` under `gravity` (world, m/s², e.g. `[0, 0,
    /// −9.81]`). Entries 0–2 are the force and 3–5 the moment about the root origin that the
    /// unactuated root needs from outside; the rest are the joint torques (N·m) or forces (N)
    /// with no contact.
    ///
    /// # Panics
    /// If `v` or `a` is not of length [`Self::nv`].
    pub fn inverse_dynamics(
        &self,
        cfg: &Configuration,
        v: &[f64],
        a: &[f64],
        gravity: &Vector3<f64>,
    ) -> DVector<f64> {
        self.inverse_dynamics_at(&self.forward_kinematics(cfg), v, a, gravity)
    }

    /// [`Self::inverse_dynamics`] at a configuration whose link poses `fk` the caller has
    /// already computed.
    ///
    /// # Panics
    /// If `v` or `a` is not of length [`Self::nv`].
    pub fn inverse_dynamics_at(
        &self,
        fk: &LinkPoses,
        v: &[f64],
        a: &[f64],
        gravity: &Vector3<f64>,
    ) -> DVector<f64> {
        let nv = self.nv();
        assert_eq!(v.len(), nv, "velocity length");
        assert_eq!(a.len(), nv, "acceleration length");
        let n = self.links.len();
        // forward: each link's angular velocity and acceleration, and its origin's linear
        // velocity-free acceleration (classical), all in world axes
        let mut w = vec![Vector3::zeros(); n];
        let mut wd = vec![Vector3::zeros(); n];
        let mut acc = vec![Vector3::zeros(); n];
        w[0] = Vector3::new(v[3], v[4], v[5]);
        wd[0] = Vector3::new(a[3], a[4], a[5]);
        acc[0] = Vector3::new(a[0], a[1], a[2]);
        let origin = |i: usize| fk.poses[i].translation.vector;
        for i in 1..n {
            let Some(j) = self.links[i].parent_joint else {
                continue;
            };
            let joint = &self.joints[j];
            let p = joint.parent_link;
            let r = origin(i) - origin(p);
            let (wp, wdp) = (w[p], wd[p]);
            w[i] = wp;
            wd[i] = wdp;
            acc[i] = acc[p] + wdp.cross(&r) + wp.cross(&wp.cross(&r));
            if let Some(d) = joint.dof {
                let axis = fk.poses[i].rotation * joint.axis.into_inner();
                let (qd, qdd) = (v[6 + d], a[6 + d]);
                match joint.kind {
                    JointKind::Prismatic => {
                        acc[i] += axis * qdd + 2.0 * wp.cross(&(axis * qd));
                    }
                    JointKind::Revolute | JointKind::Continuous => {
                        w[i] += axis * qd;
                        wd[i] += axis * qdd + wp.cross(&(axis * qd));
                    }
                    JointKind::Fixed => {}
                }
            }
        }
        // backward: the force and the moment (about its origin) each link's joint transmits
        let mut force = vec![Vector3::zeros(); n];
        let mut moment = vec![Vector3::zeros(); n];
        for i in 0..n {
            let link = &self.links[i];
            if link.mass <= 0.0 {
                continue;
            }
            let rot = fk.poses[i].rotation;
            let rc = rot * link.com;
            let a_com = acc[i] + wd[i].cross(&rc) + w[i].cross(&w[i].cross(&rc));
            let f = link.mass * (a_com - gravity);
            let inertia =
                rot.to_rotation_matrix() * link.inertia * rot.to_rotation_matrix().transpose();
            force[i] = f;
            moment[i] = inertia * wd[i] + w[i].cross(&(inertia * w[i])) + rc.cross(&f);
        }
        let mut tau = DVector::zeros(nv);
        for i in (1..n).rev() {
            let Some(j) = self.links[i].parent_joint else {
                continue;
            };
            let joint = &self.joints[j];
            if let Some(d) = joint.dof {
                let axis = fk.poses[i].rotation * joint.axis.into_inner();
                tau[6 + d] = match joint.kind {
                    JointKind::Prismatic => axis.dot(&force[i]),
                    _ => axis.dot(&moment[i]),
                };
            }
            let p = joint.parent_link;
            let r = origin(i) - origin(p);
            let (f, m) = (force[i], moment[i]);
            force[p] += f;
            moment[p] += m + r.cross(&f);
        }
        tau.fixed_rows_mut::<3>(0).copy_from(&force[0]);
        tau.fixed_rows_mut::<3>(3).copy_from(&moment[0]);
        tau
    }

    /// The joint-space mass matrix `M(q)` (nv x nv, symmetric positive definite), by the
    /// composite-rigid-body algorithm: each link's spatial inertia about the root origin (world
    /// axes), summed over its subtree, gives the entries `M_ij = S_iᵀ I_c(j) S_j` between a dof
    /// `i` and every dof `j` at or below it, `S` a dof's motion (its axis, and the velocity it
    /// gives the point at the root origin). Rotor armature is not included. Cost on the G1:
    /// a few µs (`wbumi check-references` prints it), where its columns by
    /// [`Self::inverse_dynamics`] (the same matrix; a test checks it) took about 120 µs.
    pub fn mass_matrix(&self, cfg: &Configuration) -> DMatrix<f64> {
        self.mass_matrix_at(&self.forward_kinematics(cfg))
    }

    /// [`Self::mass_matrix`] at a configuration whose link poses `fk` the caller has already
    /// computed.
    pub fn mass_matrix_at(&self, fk: &LinkPoses) -> DMatrix<f64> {
        let nv = self.nv();
        let n = self.links.len();
        let root = fk.poses[0].translation.vector;
        // spatial inertias about the root origin in (angular, linear) order: the blocks
        // I_o = I_c + m [c]ₓ[c]ₓᵀ, m [c]ₓ and m 1, kept as (I_o, m c, m)
        let mut rot_inertia = vec![nalgebra::Matrix3::zeros(); n];
        let mut first_moment = vec![Vector3::zeros(); n];
        let mut mass = vec![0.0; n];
        for (i, link) in self.links.iter().enumerate() {
            if link.mass <= 0.0 {
                continue;
            }
            let rot = fk.poses[i].rotation.to_rotation_matrix();
            let c = fk.poses[i].translation.vector + rot * link.com - root;
            let cx = c.cross_matrix();
            rot_inertia[i] = rot * link.inertia * rot.transpose() + link.mass * cx * cx.transpose();
            first_moment[i] = link.mass * c;
            mass[i] = link.mass;
        }
        // composite inertias: children come after their parents
        for i in (1..n).rev() {
            let Some(j) = self.links[i].parent_joint else {
                continue;
            };
            let p = self.joints[j].parent_link;
            let (ri, fi, mi) = (rot_inertia[i], first_moment[i], mass[i]);
            rot_inertia[p] += ri;
            first_moment[p] += fi;
            mass[p] += mi;
        }
        // the force `I S` of a unit motion `S = (ω, v_o)` on a composite: (angular, linear)
        let force = |k: usize, w: &Vector3<f64>, v: &Vector3<f64>| {
            let (io, h, m) = (&rot_inertia[k], &first_moment[k], mass[k]);
            (io * w + h.cross(v), m * v - h.cross(w))
        };
        // each dof's motion and the link it moves
        let mut motion: Vec<(usize, Vector3<f64>, Vector3<f64>)> = Vec::with_capacity(nv);
        for k in 0..3 {
            motion.push((0, Vector3::zeros(), Vector3::ith(k, 1.0)));
        }
        for k in 0..3 {
            motion.push((0, Vector3::ith(k, 1.0), Vector3::zeros()));
        }
        motion.resize(nv, (0, Vector3::zeros(), Vector3::zeros()));
        for i in 1..n {
            let Some(j) = self.links[i].parent_joint else {
                continue;
            };
            let joint = &self.joints[j];
            let Some(d) = joint.dof else {
                continue;
            };
            let axis = fk.poses[i].rotation * joint.axis.into_inner();
            let at = fk.poses[i].translation.vector - root;
            motion[6 + d] = match joint.kind {
                JointKind::Prismatic => (i, Vector3::zeros(), axis),
                _ => (i, axis, at.cross(&axis)),
            };
        }
        // the dof of each link's parent joint (none for the root and fixed joints)
        let mut dof_of_link = vec![None; n];
        for (k, (link, _, _)) in motion.iter().enumerate().skip(6) {
            dof_of_link[*link] = Some(k);
        }
        let mut m = DMatrix::zeros(nv, nv);
        let dot = |k: usize, f: &(Vector3<f64>, Vector3<f64>)| {
            motion[k].1.dot(&f.0) + motion[k].2.dot(&f.1)
        };
        for j in 0..nv {
            let (link, w, v) = motion[j];
            let f = force(link, &w, &v);
            // the dofs at and above link `j`'s: its own, its ancestors', the root's
            let mut i = link;
            if j >= 6 {
                loop {
                    if let Some(k) = dof_of_link[i] {
                        let e = dot(k, &f);
                        m[(k, j)] = e;
                        m[(j, k)] = e;
                    }
                    match self.links[i].parent_joint {
                        Some(pj) => i = self.joints[pj].parent_link,
                        None => break,
                    }
                }
            }
            for k in 0..6 {
                let e = dot(k, &f);
                m[(k, j)] = e;
                m[(j, k)] = e;
            }
        }
        m
    }

    /// The contact wrench a motion needs: the root's rows of [`Self::inverse_dynamics`],
    /// the moment taken about the world origin.
    pub fn contact_wrench(
        &self,
        cfg: &Configuration,
        v: &[f64],
        a: &[f64],
        gravity: &Vector3<f64>,
    ) -> ContactWrench {
        let tau = self.inverse_dynamics(cfg, v, a, gravity);
        let force = Vector3::new(tau[0], tau[1], tau[2]);
        let about_root = Vector3::new(tau[3], tau[4], tau[5]);
        ContactWrench {
            force,
            moment: about_root + cfg.base.translation.vector.cross(&force),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{load_g1, standing::standing_configuration};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    const G: Vector3<f64> = Vector3::new(0.0, 0.0, -9.81);

    /// A G1 configuration away from every symmetry, and a velocity and acceleration with
    /// every entry nonzero.
    fn g1_state() -> (RobotModel, Configuration, Vec<f64>, Vec<f64>) {
        let (model, table) = load_g1().unwrap();
        let mut cfg = standing_configuration(&model, &table);
        cfg.base = Isometry3::from_parts(
            Translation3::new(0.3, -0.2, 0.75),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7),
        );
        for (d, q) in cfg.q.iter_mut().enumerate() {
            *q += 0.3 * ((d as f64) * 1.7).sin();
        }
        let nv = model.nv();
        let v = (0..nv).map(|k| ((k as f64) * 0.9 + 0.3).cos()).collect();
        let a = (0..nv)
            .map(|k| ((k as f64) * 1.3 + 0.5).sin() * 2.0)
            .collect();
        (model, cfg, v, a)
    }

    #[test]
    fn at_rest_the_inverse_dynamics_is_the_generalized_gravity_force() {
        // g(q) = m g J_com,zᵀ (the CoM Jacobian, independently computed)
        let (model, cfg, _, _) = g1_state();
        let zero = vec![0.0; model.nv()];
        let tau = model.inverse_dynamics(&cfg, &zero, &zero, &G);
        let jc = model.com_jacobian(&model.forward_kinematics(&cfg));
        let mg = model.total_mass() * 9.81;
        for k in 0..model.nv() {
            assert!(
                (tau[k] - mg * jc[(2, k)]).abs() < 1e-9,
                "entry {k}: {} against {}",
                tau[k],
                mg * jc[(2, k)]
            );
        }
    }

    /// `M = Σ_i J_c,iᵀ m_i J_c,i + J_ω,iᵀ I_i J_ω,i`, from the point Jacobians at each link's
    /// centre of mass: a computation that shares nothing with the recursions.
    fn mass_matrix_from_jacobians(model: &RobotModel, cfg: &Configuration) -> DMatrix<f64> {
        let fk = model.forward_kinematics(cfg);
        let nv = model.nv();
        let mut expected = DMatrix::zeros(nv, nv);
        for (i, link) in model.links.iter().enumerate() {
            if link.mass <= 0.0 {
                continue;
            }
            let j = model.point_jacobian(&fk, i, &link.com);
            let (jv, jw) = (j.rows(0, 3), j.rows(3, 3));
            let rot = fk.poses[i].rotation.to_rotation_matrix();
            let inertia = DMatrix::from_iterator(
                3,
                3,
                (rot * link.inertia * rot.transpose()).iter().copied(),
            );
            expected += jv.transpose() * jv * link.mass + jw.transpose() * &inertia * jw;
        }
        expected
    }

    #[test]
    fn the_mass_matrix_is_the_sum_of_the_links_inertias_through_their_jacobians() {
        let (model, cfg, _, _) = g1_state();
        let m = model.mass_matrix(&cfg);
        let err = (&m - mass_matrix_from_jacobians(&model, &cfg)).abs().max();
        assert!(err < 1e-9, "largest difference {err}");
        assert!((m[(0, 0)] - model.total_mass()).abs() < 1e-9);
        assert!(m.clone().cholesky().is_some(), "positive definite");
    }

    #[test]
    fn the_mass_matrix_of_a_branched_tree_with_a_slider_matches_both_other_computations() {
        // two branches off the base (entries between them are zero) and a prismatic joint,
        // which the G1 does not have
        let urdf = r#"<robot name="slider">
          <link name="base"><inertial><origin xyz="0 0 0"/><mass value="3"/>
            <inertia ixx="0.2" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.15"/></inertial></link>
          <link name="arm"><inertial><origin xyz="0.1 0 0.3"/><mass value="1"/>
            <inertia ixx="0.02" ixy="0.001" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
          <link name="rail"><inertial><origin xyz="0 0.05 0.1"/><mass value="0.7"/>
            <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.01"/></inertial></link>
          <link name="leg"><inertial><origin xyz="0 0 -0.2"/><mass value="1.5"/>
            <inertia ixx="0.03" ixy="0" ixz="0.002" iyy="0.03" iyz="0" izz="0.01"/></inertial></link>
          <joint name="shoulder" type="revolute"><parent link="base"/><child link="arm"/>
            <origin xyz="0 0.2 0.1" rpy="0.3 0 0"/><axis xyz="0 1 0"/>
            <limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
          <joint name="slide" type="prismatic"><parent link="arm"/><child link="rail"/>
            <origin xyz="0 0 0.5" rpy="0 0.2 0"/><axis xyz="0 0 1"/>
            <limit lower="-1" upper="1" effort="10" velocity="5"/></joint>
          <joint name="hip" type="revolute"><parent link="base"/><child link="leg"/>
            <origin xyz="0 -0.1 -0.1" rpy="0 0 0"/><axis xyz="1 0 0"/>
            <limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
        </robot>"#;
        let model = RobotModel::from_urdf_str(urdf, "slider.urdf").unwrap();
        assert_eq!(model.nv(), 9);
        let cfg = Configuration {
            base: Isometry3::from_parts(
                Translation3::new(0.4, -0.3, 1.1),
                UnitQuaternion::from_euler_angles(0.2, 0.1, -0.5),
            ),
            q: vec![0.4, 0.15, -0.7],
        };
        let m = model.mass_matrix(&cfg);
        let err = (&m - mass_matrix_from_jacobians(&model, &cfg)).abs().max();
        assert!(
            err < 1e-12,
            "against the Jacobians: largest difference {err}"
        );
        let a: Vec<f64> = (0..9).map(|k| ((k as f64) * 1.1 + 0.2).sin()).collect();
        let zero = vec![0.0; 9];
        let expected = model.inverse_dynamics(&cfg, &zero, &a, &Vector3::zeros());
        let err = (&m * DVector::from_column_slice(&a) - expected).abs().max();
        assert!(err < 1e-12, "against RNEA: largest difference {err}");
        // the two branches do not couple through the mass matrix
        let (slide, hip) = (
            6 + model.dof_index("slide").unwrap(),
            6 + model.dof_index("hip").unwrap(),
        );
        assert_eq!(m[(slide, hip)], 0.0);
        assert!(
            m[(slide, slide)] > 0.69 && m[(slide, slide)] < 0.71,
            "{}",
            m[(slide, slide)]
        );
    }

    #[test]
    fn the_mass_matrix_times_an_acceleration_is_the_inverse_dynamics_without_velocity_or_gravity() {
        // the composite-rigid-body matrix against the recursion it replaced: M a = RNEA(q, 0, a)
        let (model, cfg, _, a) = g1_state();
        let zero = vec![0.0; model.nv()];
        let expected = model.inverse_dynamics(&cfg, &zero, &a, &Vector3::zeros());
        let got = model.mass_matrix(&cfg) * DVector::from_column_slice(&a);
        let err = (&got - &expected).abs().max();
        assert!(err < 1e-9, "largest difference {err}");
    }

    #[test]
    fn the_velocity_terms_change_the_kinetic_energy_as_the_power_says() {
        // with no gravity and a = M⁻¹ (τ − h), dT/dt = vᵀ τ: the energy T = ½ vᵀ M v along
        // the motion, by finite differences, against the power of the inverse dynamics'
        // force; wrong Coriolis or centrifugal terms break it
        let (model, cfg, v, a) = g1_state();
        let zero = Vector3::zeros();
        let tau = model.inverse_dynamics(&cfg, &v, &a, &zero);
        let power: f64 = tau.iter().zip(&v).map(|(t, v)| t * v).sum();
        let energy = |h: f64| {
            let vh: Vec<f64> = v.iter().zip(&a).map(|(v, a)| v + a * h).collect();
            // second-order position: q(h) = q + v h + ½ a h², via the midpoint velocity
            let mid: Vec<f64> = v.iter().zip(&a).map(|(v, a)| v + a * h * 0.5).collect();
            let c = cfg.integrate(&mid, h);
            let vv = DVector::from_vec(vh);
            0.5 * (vv.transpose() * model.mass_matrix(&c) * &vv)[(0, 0)]
        };
        let h = 1e-5;
        let rate = (energy(h) - energy(-h)) / (2.0 * h);
        assert!(
            (rate - power).abs() < 1e-4 * power.abs().max(1.0),
            "dT/dt {rate} against power {power}"
        );
    }

    #[test]
    fn the_contact_wrench_is_the_rate_of_change_of_momentum_plus_weight() {
        // the root's rows: the force is m (c̈ − g), with c̈ from finite differences of the
        // centre of mass along the motion
        let (model, cfg, v, a) = g1_state();
        let wrench = model.contact_wrench(&cfg, &v, &a, &G);
        let com_at = |h: f64| {
            let mid: Vec<f64> = v.iter().zip(&a).map(|(v, a)| v + a * h * 0.5).collect();
            model.center_of_mass(&model.forward_kinematics(&cfg.integrate(&mid, h)))
        };
        let h = 1e-4;
        let cdd = (com_at(h) - 2.0 * com_at(0.0) + com_at(-h)) / (h * h);
        let expected = model.total_mass() * (cdd - G);
        assert!(
            (wrench.force - expected).norm() < 1e-5,
            "{:?} against {:?}",
            wrench.force,
            expected
        );
        // the moment about the world origin is the rate of change of the angular momentum
        // about it, L = Σ m_i c_i × ċ_i + I_i ω_i, plus the weight's moment c × m g (this
        // catches the links' gyroscopic terms, which do no work)
        let momentum_at = |h: f64| {
            let mid: Vec<f64> = v.iter().zip(&a).map(|(v, a)| v + a * h * 0.5).collect();
            let c = cfg.integrate(&mid, h);
            let vh = DVector::from_iterator(v.len(), v.iter().zip(&a).map(|(v, a)| v + a * h));
            let fk = model.forward_kinematics(&c);
            let mut l = Vector3::zeros();
            for (i, link) in model.links.iter().enumerate() {
                if link.mass <= 0.0 {
                    continue;
                }
                let j = model.point_jacobian(&fk, i, &link.com);
                let t = &j * &vh;
                let (vc, w) = (
                    t.fixed_rows::<3>(0).into_owned(),
                    t.fixed_rows::<3>(3).into_owned(),
                );
                let rot = fk.poses[i].rotation.to_rotation_matrix();
                let com = (fk.poses[i] * Point3::from(link.com)).coords;
                l += com.cross(&(vc * link.mass)) + rot * link.inertia * rot.transpose() * w;
            }
            l
        };
        let dl = (momentum_at(h) - momentum_at(-h)) / (2.0 * h);
        let com = model.center_of_mass(&model.forward_kinematics(&cfg));
        let expected = dl - com.cross(&(G * model.total_mass()));
        assert!(
            (wrench.moment - expected).norm() < 1e-5,
            "{:?} against {:?}",
            wrench.moment,
            expected
        );
        // standing still, the zero-moment point is under the centre of mass
        let zero = vec![0.0; model.nv()];
        let still = model.contact_wrench(&cfg, &zero, &zero, &G);
        let zmp = still.zmp(0.0, 1.0).unwrap();
        assert!(
            (zmp.coords.xy() - com.xy()).norm() < 1e-9,
            "{zmp:?} against {com:?}"
        );
        // a free fall needs no ground: no zero-moment point
        let mut fall = zero.clone();
        fall[2] = -9.81;
        let falling = model.contact_wrench(&cfg, &zero, &fall, &G);
        assert!(falling.force.norm() < 1e-9);
        assert!(falling.zmp(0.0, 1.0).is_none());
    }
}
