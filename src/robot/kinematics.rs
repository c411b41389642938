//! Floating-base forward kinematics, frame Jacobians and the centre of mass.
//!
//! Conventions (the same everywhere in wbumi):
//! - a configuration is the pelvis (root link) pose in the world plus joint positions `q`;
//! - a generalized velocity `v` has `6 + ndof` entries: the root's linear velocity (world
//!   frame, at the root origin), the root's angular velocity (world frame), then `q̇`;
//! - a frame Jacobian maps `v` to the frame's linear velocity at its origin and its angular
//!   velocity, both in world axes (Pinocchio's LOCAL_WORLD_ALIGNED), rows `[linear; angular]`.

use nalgebra::{DMatrix, Isometry3, Matrix3xX, Point3, Translation3, UnitQuaternion, Vector3};

use super::model::{JointKind, RobotModel};

/// A floating-base configuration: root pose and joint positions.
#[derive(Debug, Clone, PartialEq)]
pub struct Configuration {
    /// Pose of the root link (the G1's pelvis) in the world.
    pub base: Isometry3<f64>,
    /// Joint positions, one per degree of freedom (rad or m).
    pub q: Vec<f64>,
}

impl Configuration {
    /// The root at the world origin and every joint at zero.
    pub fn zero(model: &RobotModel) -> Self {
        Self {
            base: Isometry3::identity(),
            q: vec![0.0; model.ndof()],
        }
    }

    /// Integrates a generalized velocity over `dt` (root rotation by the exponential map,
    /// world-frame angular velocity).
    pub fn integrate(&self, v: &[f64], dt: f64) -> Self {
        let lin = Vector3::new(v[0], v[1], v[2]) * dt;
        let ang = Vector3::new(v[3], v[4], v[5]) * dt;
        let rot = UnitQuaternion::from_scaled_axis(ang) * self.base.rotation;
        let base =
            Isometry3::from_parts(Translation3::from(self.base.translation.vector + lin), rot);
        let q = self
            .q
            .iter()
            .zip(&v[6..])
            .map(|(q, qd)| q + qd * dt)
            .collect();
        Self { base, q }
    }
}

/// World poses of every link and frame for one configuration.
#[derive(Debug, Clone)]
pub struct LinkPoses {
    /// World pose of each link, indexed as [`RobotModel::links`].
    pub poses: Vec<Isometry3<f64>>,
}

impl LinkPoses {
    /// World pose of link `i`.
    pub fn get(&self, i: usize) -> &Isometry3<f64> {
        &self.poses[i]
    }
}

/// The motion a joint adds at position `q`: a rotation about, or translation along, its axis.
fn joint_motion(kind: JointKind, axis: &nalgebra::Unit<Vector3<f64>>, q: f64) -> Isometry3<f64> {
    match kind {
        JointKind::Fixed => Isometry3::identity(),
        JointKind::Revolute | JointKind::Continuous => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(axis, q),
        ),
        JointKind::Prismatic => Isometry3::from_parts(
            Translation3::from(axis.into_inner() * q),
            UnitQuaternion::identity(),
        ),
    }
}

/// Writes the linear rows of the floating-base columns for a point at `r` from the root:
/// `[I, -[r]x]` (identity for the root's linear velocity, `w x r` for its angular velocity).
fn write_base_linear_columns<R, S>(
    jac: &mut nalgebra::Matrix<f64, R, nalgebra::Dyn, S>,
    r: &Vector3<f64>,
) where
    R: nalgebra::Dim,
    S: nalgebra::StorageMut<f64, R, nalgebra::Dyn>,
{
    for i in 0..3 {
        jac[(i, i)] = 1.0;
    }
    jac[(0, 4)] = r.z;
    jac[(0, 5)] = -r.y;
    jac[(1, 3)] = -r.z;
    jac[(1, 5)] = r.x;
    jac[(2, 3)] = r.y;
    jac[(2, 4)] = -r.x;
}

impl RobotModel {
    /// The dofs on the chain from the root to `link`, root first.
    pub fn chain_dofs(&self, link: usize) -> Vec<usize> {
        let mut dofs = Vec::new();
        let mut l = link;
        while let Some(j) = self.links[l].parent_joint {
            if let Some(d) = self.joints[j].dof {
                dofs.push(d);
            }
            l = self.joints[j].parent_link;
        }
        dofs.reverse();
        dofs
    }

    /// World poses of all links for `cfg` (one pass, parents before children).
    pub fn forward_kinematics(&self, cfg: &Configuration) -> LinkPoses {
        let mut poses = Vec::with_capacity(self.links.len());
        for link in &self.links {
            let pose = match link.parent_joint {
                None => cfg.base,
                Some(j) => {
                    let joint = &self.joints[j];
                    let q = joint.dof.map_or(0.0, |d| cfg.q[d]);
                    poses[joint.parent_link]
                        * joint.origin
                        * joint_motion(joint.kind, &joint.axis, q)
                }
            };
            poses.push(pose);
        }
        LinkPoses { poses }
    }

    /// Jacobian (6 x nv, rows `[linear; angular]`, world axes) of the point `offset` (in the
    /// link's frame) rigidly attached to `link`.
    pub fn point_jacobian(
        &self,
        fk: &LinkPoses,
        link: usize,
        offset: &Vector3<f64>,
    ) -> DMatrix<f64> {
        let mut jac = DMatrix::zeros(6, self.nv());
        self.point_jacobian_into(fk, link, offset, &mut jac);
        jac
    }

    /// [`Self::point_jacobian`] written into `jac` (6 x nv), without allocating; every entry
    /// is overwritten.
    pub fn point_jacobian_into(
        &self,
        fk: &LinkPoses,
        link: usize,
        offset: &Vector3<f64>,
        jac: &mut DMatrix<f64>,
    ) {
        assert_eq!(jac.shape(), (6, self.nv()), "jacobian buffer shape");
        jac.fill(0.0);
        let p = fk.poses[link] * Point3::from(*offset);
        let root = fk.poses[0].translation.vector;
        // base: v_p = v_root + w x (p - root)
        write_base_linear_columns(jac, &(p.coords - root));
        for i in 0..3 {
            jac[(3 + i, 3 + i)] = 1.0;
        }
        let mut l = link;
        while let Some(j) = self.links[l].parent_joint {
            let joint = &self.joints[j];
            if let Some(d) = joint.dof {
                let frame = &fk.poses[joint.child_link];
                let a = frame.rotation * joint.axis.into_inner();
                let col = 6 + d;
                match joint.kind {
                    JointKind::Prismatic => {
                        jac.fixed_view_mut::<3, 1>(0, col).copy_from(&a);
                    }
                    _ => {
                        let lin = a.cross(&(p.coords - frame.translation.vector));
                        jac.fixed_view_mut::<3, 1>(0, col).copy_from(&lin);
                        jac.fixed_view_mut::<3, 1>(3, col).copy_from(&a);
                    }
                }
            }
            l = joint.parent_link;
        }
    }

    /// Jacobian (6 x nv) of the origin of `link` (or frame).
    pub fn frame_jacobian(&self, fk: &LinkPoses, link: usize) -> DMatrix<f64> {
        self.point_jacobian(fk, link, &Vector3::zeros())
    }

    /// Centre of mass of the whole robot in the world (m).
    pub fn center_of_mass(&self, fk: &LinkPoses) -> Vector3<f64> {
        let mut acc = Vector3::zeros();
        let mut m = 0.0;
        for (link, pose) in self.links.iter().zip(&fk.poses) {
            if link.mass > 0.0 {
                acc += (pose * Point3::from(link.com)).coords * link.mass;
                m += link.mass;
            }
        }
        if m > 0.0 {
            acc / m
        } else {
            fk.poses[0].translation.vector
        }
    }

    /// Jacobian (3 x nv) of the centre of mass, in one backward pass: column `6 + d` is
    /// `a_d × (c_sub − o_d) · m_sub / M` with `m_sub`, `c_sub` the mass and CoM of the subtree
    /// that joint `d` moves.
    pub fn com_jacobian(&self, fk: &LinkPoses) -> Matrix3xX<f64> {
        let total = self.total_mass();
        let mut jac = Matrix3xX::zeros(self.nv());
        if total <= 0.0 {
            return jac;
        }
        let n = self.links.len();
        // subtree mass and first moment, accumulated children-first (links are topological)
        let mut m_sub = vec![0.0; n];
        let mut first = vec![Vector3::zeros(); n];
        for i in (0..n).rev() {
            let link = &self.links[i];
            m_sub[i] += link.mass;
            first[i] += (fk.poses[i] * Point3::from(link.com)).coords * link.mass;
            if let Some(j) = link.parent_joint {
                let p = self.joints[j].parent_link;
                m_sub[p] += m_sub[i];
                let f = first[i];
                first[p] += f;
            }
        }
        let com = first[0] / total;
        write_base_linear_columns(&mut jac, &(com - fk.poses[0].translation.vector));
        for joint in &self.joints {
            let Some(d) = joint.dof else { continue };
            let c = joint.child_link;
            if m_sub[c] <= 0.0 {
                continue;
            }
            let frame = &fk.poses[c];
            let a = frame.rotation * joint.axis.into_inner();
            let col = match joint.kind {
                JointKind::Prismatic => a * (m_sub[c] / total),
                _ => {
                    a.cross(&(first[c] / m_sub[c] - frame.translation.vector)) * (m_sub[c] / total)
                }
            };
            jac.fixed_view_mut::<3, 1>(0, 6 + d).copy_from(&col);
        }
        jac
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::test_model::two_link_arm;

    #[test]
    fn fk_of_a_planar_arm_matches_trigonometry() {
        let model = two_link_arm();
        let mut cfg = Configuration::zero(&model);
        cfg.q = vec![0.3, -0.7];
        let fk = model.forward_kinematics(&cfg);
        let tip = fk.poses[model.link_index("tip").unwrap()]
            .translation
            .vector;
        // links of 1 m and 0.5 m rotating about +y: x = l1 sin? -> with axis y, rotating the
        // +z offset: x = l sin(q), z = l cos(q)
        let x = 1.0 * 0.3f64.sin() + 0.5 * (0.3f64 - 0.7).sin();
        let z = 1.0 * 0.3f64.cos() + 0.5 * (0.3f64 - 0.7).cos();
        assert!((tip - Vector3::new(x, 0.0, z)).norm() < 1e-12, "{tip:?}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let model = two_link_arm();
        let mut cfg = Configuration::zero(&model);
        cfg.base = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.9),
            UnitQuaternion::from_euler_angles(0.2, -0.1, 0.7),
        );
        cfg.q = vec![0.4, 0.9];
        let tip = model.link_index("tip").unwrap();
        let fk = model.forward_kinematics(&cfg);
        let jac = model.frame_jacobian(&fk, tip);
        let h = 1e-6;
        for k in 0..model.nv() {
            let mut v = vec![0.0; model.nv()];
            v[k] = 1.0;
            let plus = model.forward_kinematics(&cfg.integrate(&v, h));
            let minus = model.forward_kinematics(&cfg.integrate(&v, -h));
            let dp = (plus.poses[tip].translation.vector - minus.poses[tip].translation.vector)
                / (2.0 * h);
            let dr = (plus.poses[tip].rotation * minus.poses[tip].rotation.inverse()).scaled_axis()
                / (2.0 * h);
            for i in 0..3 {
                assert!((jac[(i, k)] - dp[i]).abs() < 1e-6, "lin col {k}");
                assert!((jac[(3 + i, k)] - dr[i]).abs() < 1e-6, "ang col {k}");
            }
        }
        let jc = model.com_jacobian(&fk);
        for k in 0..model.nv() {
            let mut v = vec![0.0; model.nv()];
            v[k] = 1.0;
            let plus = model.center_of_mass(&model.forward_kinematics(&cfg.integrate(&v, h)));
            let minus = model.center_of_mass(&model.forward_kinematics(&cfg.integrate(&v, -h)));
            let d = (plus - minus) / (2.0 * h);
            for i in 0..3 {
                assert!((jc[(i, k)] - d[i]).abs() < 1e-6, "com col {k}");
            }
        }
    }
}
