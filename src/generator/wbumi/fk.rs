//! Differentiable forward kinematics in candle, for the FK-based training losses (L_EE, the
//! FK term of L_coord, L_skate): the root pose from the decoded body features, then the
//! kinematic chains of a few links (hands, elbows, knees, ankles) of the robot model, all as
//! tensor operations so the gradient flows back to the body features.
//!
//! Rotations are `(N, 3, 3)` tensors, positions `(N, 3, 1)`, in the segment's anchor frame
//! (the frame of [`super::repr`]: planar position from the anchor, absolute height, yaw
//! relative to the anchor's).

use candle_core::{Device, Result, Tensor, D};

use super::repr::{JOINTS_AT, NJ};
use crate::robot::{g1_frames, JointKind, RobotModel};

/// One joint of the chains: the child's pose from the parent's.
struct Step {
    parent: usize,
    child: usize,
    /// The joint origin's rotation (3, 3) and translation (3, 1).
    origin_r: Tensor,
    origin_p: Tensor,
    /// Revolute joints: the axis' cross-product matrix K and K² (3, 3), and the dof.
    revolute: Option<(Tensor, Tensor, usize)>,
}

/// The links whose poses the losses use.
pub const FK_LINKS: [&str; 8] = [
    g1_frames::LEFT_HAND,
    g1_frames::RIGHT_HAND,
    g1_frames::LEFT_ANKLE,
    g1_frames::RIGHT_ANKLE,
    "left_elbow_link",
    "right_elbow_link",
    "left_knee_link",
    "right_knee_link",
];

/// Index of the hands and ankles in [`FK_LINKS`].
pub const FK_HANDS: [usize; 2] = [0, 1];
/// Index of the ankles in [`FK_LINKS`].
pub const FK_ANKLES: [usize; 2] = [2, 3];

/// The chains from the root to the target links, as tensor constants.
pub struct TensorFk {
    steps: Vec<Step>,
    /// Slot (link index) of each target.
    targets: Vec<usize>,
    root: usize,
    links: usize,
}

fn mat3(m: &nalgebra::Matrix3<f64>, dev: &Device) -> Result<Tensor> {
    let v: Vec<f32> = (0..3)
        .flat_map(|r| (0..3).map(move |c| m[(r, c)] as f32))
        .collect();
    Tensor::from_vec(v, (3, 3), dev)
}

impl TensorFk {
    /// The chains of `links` in `model` (names that the model lacks are an error naming them).
    pub fn new(model: &RobotModel, links: &[&str]) -> std::result::Result<Self, String> {
        let dev = Device::Cpu;
        let mut targets = Vec::new();
        let mut joints = std::collections::BTreeSet::new();
        let mut root = None;
        for name in links {
            let l = model
                .link_index(name)
                .ok_or_else(|| format!("model {} has no link {name}", model.name))?;
            targets.push(l);
            let mut cur = l;
            while let Some(j) = model.links[cur].parent_joint {
                joints.insert((model.joints[j].child_link, j));
                cur = model.joints[j].parent_link;
            }
            root = Some(cur);
        }
        let c = |e: candle_core::Error| e.to_string();
        let mut steps = Vec::new();
        // links are stored parents before children, so the child index orders the chain
        for (_, j) in joints {
            let joint = &model.joints[j];
            let r = joint.origin.rotation.to_rotation_matrix().into_inner();
            let t = joint.origin.translation.vector;
            let revolute = match (joint.kind, joint.dof) {
                (JointKind::Revolute | JointKind::Continuous, Some(d)) => {
                    let a = joint.axis.into_inner();
                    let k = a.cross_matrix();
                    Some((
                        mat3(&k, &dev).map_err(c)?,
                        mat3(&(k * k), &dev).map_err(c)?,
                        d,
                    ))
                }
                (JointKind::Fixed, _) => None,
                (kind, _) => {
                    return Err(format!("joint {}: {kind:?} is not supported", joint.name))
                }
            };
            steps.push(Step {
                parent: joint.parent_link,
                child: joint.child_link,
                origin_r: mat3(&r, &dev).map_err(c)?,
                origin_p: Tensor::from_vec(vec![t.x as f32, t.y as f32, t.z as f32], (3, 1), &dev)
                    .map_err(c)?,
                revolute,
            });
        }
        Ok(Self {
            steps,
            targets,
            root: root.unwrap_or(0),
            links: model.links.len(),
        })
    }

    /// The G1 loss links ([`FK_LINKS`]).
    pub fn g1_loss_links(model: &RobotModel) -> std::result::Result<Self, String> {
        Self::new(model, &FK_LINKS)
    }

    /// Root rotation (N, 3, 3) and position (N, 3, 1) from raw (not standardized) body
    /// features (N, 73): roll, pitch from their sine–cosine pairs, yaw relative to the anchor
    /// from the planar pose, position (x, y, height).
    pub fn root_pose(body: &Tensor) -> Result<(Tensor, Tensor)> {
        let n = body.dim(0)?;
        let col = |i: usize| body.narrow(1, i, 1);
        let pair = |s: usize, c: usize| -> Result<(Tensor, Tensor)> {
            let (a, b) = (col(s)?, col(c)?);
            let r = ((a.sqr()? + b.sqr()?)? + 1e-6)?.sqrt()?;
            Ok((a.broadcast_div(&r)?, b.broadcast_div(&r)?))
        };
        let (sr, cr) = pair(0, 1)?;
        let (sp, cp) = pair(2, 3)?;
        let (sy, cy) = pair(11, 12)?;
        // R = Rz(yaw) Ry(pitch) Rx(roll)
        let e = [
            (&cy * &cp)?,
            ((&cy * &sp)? * &sr - (&sy * &cr)?)?,
            ((&cy * &sp)? * &cr + (&sy * &sr)?)?,
            (&sy * &cp)?,
            ((&sy * &sp)? * &sr + (&cy * &cr)?)?,
            ((&sy * &sp)? * &cr - (&cy * &sr)?)?,
            sp.neg()?,
            (&cp * &sr)?,
            (&cp * &cr)?,
        ];
        let r = Tensor::cat(&e, 1)?.reshape((n, 3, 3))?;
        let p = Tensor::cat(&[col(9)?, col(10)?, col(8)?], 1)?.reshape((n, 3, 1))?;
        Ok((r, p))
    }

    /// Poses of the target links for raw body features (N, 73): per target, rotation
    /// (N, 3, 3) and position (N, 3, 1).
    pub fn forward(&self, body: &Tensor) -> Result<Vec<(Tensor, Tensor)>> {
        let n = body.dim(0)?;
        let dev = body.device();
        let (r0, p0) = Self::root_pose(body)?;
        let q = body.narrow(1, JOINTS_AT, NJ)?;
        let eye = Tensor::eye(3, candle_core::DType::F32, dev)?.unsqueeze(0)?;
        let mut poses: Vec<Option<(Tensor, Tensor)>> = vec![None; self.links];
        poses[self.root] = Some((r0, p0));
        for s in &self.steps {
            let Some((rp, pp)) = poses[s.parent].clone() else {
                continue;
            };
            let p = (&pp + rp.broadcast_matmul(&s.origin_p)?)?;
            let mut r = rp.broadcast_matmul(&s.origin_r)?;
            if let Some((k, k2, d)) = &s.revolute {
                let qd = q.narrow(1, *d, 1)?.reshape((n, 1, 1))?;
                let m = eye
                    .broadcast_add(&qd.sin()?.broadcast_mul(&k.unsqueeze(0)?)?)?
                    .broadcast_add(&(1.0 - qd.cos()?)?.broadcast_mul(&k2.unsqueeze(0)?)?)?;
                r = r.matmul(&m)?;
            }
            poses[s.child] = Some((r, p));
        }
        self.targets
            .iter()
            .map(|&t| {
                poses[t]
                    .clone()
                    .ok_or_else(|| candle_core::Error::Msg(format!("link {t} not reached")))
            })
            .collect()
    }
}

/// Stacks target positions (each (N, 3, 1)) into (N, T, 3).
pub fn stack_positions(poses: &[(Tensor, Tensor)]) -> Result<Tensor> {
    let ps: Vec<Tensor> = poses
        .iter()
        .map(|(_, p)| p.squeeze(D::Minus1))
        .collect::<Result<_>>()?;
    Tensor::stack(&ps, 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::wbumi::repr::{encode_body, Anchor, BODY_DIM};
    use crate::robot::{load_g1, Configuration};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use rand::{Rng, SeedableRng};

    #[test]
    fn tensor_fk_matches_the_model_fk() {
        let (model, _) = load_g1().unwrap();
        let fk = TensorFk::g1_loss_links(&model).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let anchor = Anchor {
            position: Vector3::new(0.3, -0.2, 0.7),
            yaw: 0.4,
        };
        let mut cfgs = Vec::new();
        for _ in 0..5 {
            let mut c = Configuration::zero(&model);
            c.base = Isometry3::from_parts(
                Translation3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    0.75,
                ),
                UnitQuaternion::from_euler_angles(
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-3.0..3.0),
                ),
            );
            for q in &mut c.q {
                *q = rng.random_range(-0.8..0.8);
            }
            cfgs.push(c);
        }
        let rows = encode_body(&cfgs, &[[false; 2]; 5], None, &anchor);
        let flat: Vec<f32> = rows
            .iter()
            .flat_map(|r| r.iter().map(|v| *v as f32))
            .collect();
        let body = Tensor::from_vec(flat, (5, BODY_DIM), &Device::Cpu).unwrap();
        let out = fk.forward(&body).unwrap();
        let inv = anchor.inverse_heading();
        for (t, name) in FK_LINKS.iter().enumerate() {
            let l = model.link_index(name).unwrap();
            let p = out[t].1.to_vec3::<f32>().unwrap();
            let r = out[t].0.to_vec3::<f32>().unwrap();
            for (i, c) in cfgs.iter().enumerate() {
                let w = model.forward_kinematics(c).poses[l];
                let mut e = inv * (w.translation.vector - anchor.position);
                e.z = w.translation.vector.z;
                for k in 0..3 {
                    assert!((p[i][k][0] as f64 - e[k]).abs() < 1e-4, "{name} {i} {k}");
                }
                let er = (inv * w.rotation.to_rotation_matrix()).into_inner();
                for a in 0..3 {
                    for b in 0..3 {
                        assert!((r[i][a][b] as f64 - er[(a, b)]).abs() < 1e-4, "{name} rot");
                    }
                }
            }
        }
    }
}
