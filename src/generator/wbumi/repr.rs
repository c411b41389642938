//! The paper's representations (Table `tab:method-representation`), anchored at the first
//! history frame of a segment: the 73-D whole-body state and the 50-D EE condition.
//!
//! Anchor: the root position `p₀` and yaw `ψ₀` of the segment's first frame. Planar root
//! motion and EE displacements are measured from their initial positions and rotated by
//! `R_z(−ψ₀)`; EE rotations are relative to their initial orientations; orientation anchors
//! are expressed in the initial heading frame. Roll, pitch and heights are absolute (gravity
//! fixes them), so the encoding is invariant to a global yaw and horizontal translation.
//!
//! Whole-body state, per frame (73):
//! | index | feature | size |
//! | --- | --- | --- |
//! | 0..4 | sin roll, cos roll, sin pitch, cos pitch | 4 |
//! | 4 | yaw increment (rad) | 1 |
//! | 5..8 | root translation increment, heading frame (m) | 3 |
//! | 8 | root height (m) | 1 |
//! | 9..13 | planar pose: x, y (m) from the anchor, sin and cos of yaw − ψ₀ | 4 |
//! | 13..42 | joint positions (rad) | 29 |
//! | 42..71 | joint increments (rad per frame) | 29 |
//! | 71..73 | left/right foot contact (0/1) | 2 |
//!
//! EE condition, per frame (50): per hand, position from its initial position in the heading
//! frame (3) and 6D of `R₀ᵀ R` (6), 18 in all; initial heights (2); initial heading-frame 6D
//! orientations (12); per hand, position increment in the heading frame (3) and 6D of
//! `R_{i−1}ᵀ R_i` (6), 18 in all. The layout is: `[rel_L(9), rel_R(9), h_L, h_R, anchor_L(6),
//! anchor_R(6), inc_L(9), inc_R(9)]`.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::robot::Configuration;

/// Size of the whole-body state.
pub const BODY_DIM: usize = 73;
/// Size of the EE condition.
pub const EE_DIM: usize = 50;
/// Index of the first joint position in the body state.
pub const JOINTS_AT: usize = 13;
/// Index of the first joint increment.
pub const JOINT_INC_AT: usize = 42;
/// Index of the left foot contact.
pub const CONTACT_AT: usize = 71;
/// Actuated joints (the G1's 29).
pub const NJ: usize = 29;

/// The segment anchor: the first frame's root position and yaw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// Root position at the first frame (m).
    pub position: Vector3<f64>,
    /// Root yaw at the first frame (rad).
    pub yaw: f64,
}

/// Yaw, pitch, roll of a rotation (`R = R_z(yaw) R_y(pitch) R_x(roll)`).
pub fn ypr(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    let (roll, pitch, yaw) = q.euler_angles();
    (yaw, pitch, roll)
}

/// Wraps an angle to (−π, π].
pub fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut x = a % t;
    if x > std::f64::consts::PI {
        x -= t;
    } else if x <= -std::f64::consts::PI {
        x += t;
    }
    x
}

impl Anchor {
    /// The anchor of a root pose.
    pub fn of(root: &Isometry3<f64>) -> Self {
        Self {
            position: root.translation.vector,
            yaw: ypr(&root.rotation).0,
        }
    }

    /// `R_z(−ψ₀)`.
    pub fn inverse_heading(&self) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vector3::z_axis(), -self.yaw)
    }
}

/// The 6D representation of a rotation: its first two columns, stacked.
pub fn rot6d(r: &Matrix3<f64>) -> [f64; 6] {
    [
        r[(0, 0)],
        r[(1, 0)],
        r[(2, 0)],
        r[(0, 1)],
        r[(1, 1)],
        r[(2, 1)],
    ]
}

/// The rotation of a 6D representation (Gram–Schmidt).
pub fn from_rot6d(v: &[f64]) -> Rotation3<f64> {
    let a = Vector3::new(v[0], v[1], v[2]);
    let b = Vector3::new(v[3], v[4], v[5]);
    let x = a.try_normalize(1e-12).unwrap_or(Vector3::x());
    let y = (b - x * x.dot(&b))
        .try_normalize(1e-12)
        .unwrap_or_else(|| x.cross(&Vector3::z()).normalize());
    let z = x.cross(&y);
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]))
}

/// Encodes root poses and joints of consecutive frames (`prev`: the frame before the first,
/// for the first increments; `None` gives zero increments) with foot contacts.
pub fn encode_body(
    frames: &[Configuration],
    contacts: &[[bool; 2]],
    prev: Option<&Configuration>,
    anchor: &Anchor,
) -> Vec<[f64; BODY_DIM]> {
    let inv = anchor.inverse_heading();
    let mut out = Vec::with_capacity(frames.len());
    for (i, c) in frames.iter().enumerate() {
        let before = if i > 0 { Some(&frames[i - 1]) } else { prev };
        let (yaw, pitch, roll) = ypr(&c.base.rotation);
        let p = c.base.translation.vector;
        let mut s = [0.0; BODY_DIM];
        s[0] = roll.sin();
        s[1] = roll.cos();
        s[2] = pitch.sin();
        s[3] = pitch.cos();
        if let Some(b) = before {
            s[4] = wrap(yaw - ypr(&b.base.rotation).0);
            let d = inv * (p - b.base.translation.vector);
            s[5..8].copy_from_slice(d.as_slice());
        }
        s[8] = p.z;
        let planar = inv * (p - anchor.position);
        s[9] = planar.x;
        s[10] = planar.y;
        let rel_yaw = yaw - anchor.yaw;
        s[11] = rel_yaw.sin();
        s[12] = rel_yaw.cos();
        for j in 0..NJ {
            s[JOINTS_AT + j] = c.q[j];
            s[JOINT_INC_AT + j] = before.map_or(0.0, |b| c.q[j] - b.q[j]);
        }
        s[CONTACT_AT] = f64::from(u8::from(contacts.get(i).is_some_and(|c| c[0])));
        s[CONTACT_AT + 1] = f64::from(u8::from(contacts.get(i).is_some_and(|c| c[1])));
        out.push(s);
    }
    out
}

/// Decodes body states back to root poses and joints (root yaw and planar position from the
/// planar pose, height absolute, roll and pitch from their sine–cosine pairs, joints from
/// the positions), with the foot contact features clamped to [0, 1].
pub fn decode_body(states: &[[f64; BODY_DIM]], anchor: &Anchor) -> Vec<(Configuration, [f64; 2])> {
    let heading = Rotation3::from_axis_angle(&Vector3::z_axis(), anchor.yaw);
    states
        .iter()
        .map(|s| {
            let roll = s[0].atan2(s[1]);
            let pitch = s[2].atan2(s[3]);
            let yaw = anchor.yaw + s[11].atan2(s[12]);
            let planar = heading * Vector3::new(s[9], s[10], 0.0);
            let p = Vector3::new(
                anchor.position.x + planar.x,
                anchor.position.y + planar.y,
                s[8],
            );
            let rotation = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
            let cfg = Configuration {
                base: Isometry3::from_parts(Translation3::from(p), rotation),
                q: s[JOINTS_AT..JOINTS_AT + NJ].to_vec(),
            };
            (
                cfg,
                [
                    s[CONTACT_AT].clamp(0.0, 1.0),
                    s[CONTACT_AT + 1].clamp(0.0, 1.0),
                ],
            )
        })
        .collect()
}

/// Encodes both hands' poses of consecutive frames; `initial` are the hands at the segment's
/// first history frame (the anchors), `prev` the frame before the first (for increments).
pub fn encode_ee(
    hands: &[[Isometry3<f64>; 2]],
    initial: &[Isometry3<f64>; 2],
    prev: Option<&[Isometry3<f64>; 2]>,
    anchor: &Anchor,
) -> Vec<[f64; EE_DIM]> {
    let inv = anchor.inverse_heading();
    let mut out = Vec::with_capacity(hands.len());
    for (i, hs) in hands.iter().enumerate() {
        let before = if i > 0 { Some(&hands[i - 1]) } else { prev };
        let mut s = [0.0; EE_DIM];
        for h in 0..2 {
            let p = hs[h].translation.vector;
            let r = hs[h].rotation.to_rotation_matrix();
            let r0 = initial[h].rotation.to_rotation_matrix();
            // relative pose
            let rel = inv * (p - initial[h].translation.vector);
            s[9 * h..9 * h + 3].copy_from_slice(rel.as_slice());
            s[9 * h + 3..9 * h + 9].copy_from_slice(&rot6d((r0.transpose() * r).matrix()));
            // anchors
            s[18 + h] = initial[h].translation.vector.z;
            s[20 + 6 * h..26 + 6 * h].copy_from_slice(&rot6d((inv * r0).matrix()));
            // increments
            let (dp, dr) = match before {
                Some(b) => (
                    inv * (p - b[h].translation.vector),
                    b[h].rotation.to_rotation_matrix().transpose() * r,
                ),
                None => (Vector3::zeros(), Rotation3::identity()),
            };
            s[32 + 9 * h..35 + 9 * h].copy_from_slice(dp.as_slice());
            s[35 + 9 * h..41 + 9 * h].copy_from_slice(&rot6d(dr.matrix()));
        }
        out.push(s);
    }
    out
}

/// The look-ahead samples of the paper's `Sample_d`: from the frames after the aligned
/// `aligned` ones, every `stride`-th of the next `horizon` (`H+F+d, H+F+2d, ..., H+F+K`,
/// 1-based).
pub fn sample_look_ahead<T: Copy>(
    frames: &[T],
    aligned: usize,
    horizon: usize,
    stride: usize,
) -> Vec<T> {
    (1..=horizon / stride)
        .map(|k| frames[(aligned + k * stride - 1).min(frames.len() - 1)])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::synth::Synthesizer;
    use crate::robot::{g1_frames, load_g1};

    fn clip_frames() -> (crate::robot::RobotModel, Vec<Configuration>) {
        let (model, table) = load_g1().unwrap();
        let mut synth = Synthesizer::new(&model, &table).unwrap();
        let clip = synth.clip(3, 2).unwrap();
        let frames: Vec<Configuration> = (0..clip.len().min(72)).map(|k| clip.frame(k)).collect();
        (model, frames)
    }

    fn hands(
        model: &crate::robot::RobotModel,
        frames: &[Configuration],
    ) -> Vec<[Isometry3<f64>; 2]> {
        let l = model.link_index(g1_frames::LEFT_HAND).unwrap();
        let r = model.link_index(g1_frames::RIGHT_HAND).unwrap();
        frames
            .iter()
            .map(|c| {
                let fk = model.forward_kinematics(c);
                [fk.poses[l], fk.poses[r]]
            })
            .collect()
    }

    #[test]
    fn encode_then_decode_reproduces_the_clip() {
        let (_, frames) = clip_frames();
        let anchor = Anchor::of(&frames[0].base);
        let contacts = vec![[true, false]; frames.len()];
        let s = encode_body(&frames[1..], &contacts, Some(&frames[0]), &anchor);
        assert_eq!(s[0].len(), 73);
        let back = decode_body(&s, &anchor);
        for (c, (d, contact)) in frames[1..].iter().zip(&back) {
            assert!((c.base.translation.vector - d.base.translation.vector).norm() < 1e-9);
            assert!(c.base.rotation.angle_to(&d.base.rotation) < 1e-9);
            assert!(c.q.iter().zip(&d.q).all(|(a, b)| (a - b).abs() < 1e-12));
            assert_eq!(*contact, [1.0, 0.0]);
        }
        // increments are consistent with the positions
        for k in 1..s.len() {
            for j in 0..NJ {
                assert!(
                    (s[k][JOINT_INC_AT + j] - (s[k][JOINTS_AT + j] - s[k - 1][JOINTS_AT + j]))
                        .abs()
                        < 1e-12
                );
            }
        }
    }

    #[test]
    fn the_encodings_are_invariant_to_a_global_yaw_and_horizontal_translation() {
        let (model, frames) = clip_frames();
        let g = Isometry3::from_parts(
            Translation3::new(3.0, -1.5, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2.3),
        );
        let moved: Vec<Configuration> = frames
            .iter()
            .map(|c| Configuration {
                base: g * c.base,
                q: c.q.clone(),
            })
            .collect();
        let contacts = vec![[false, true]; frames.len()];
        let a0 = Anchor::of(&frames[0].base);
        let a1 = Anchor::of(&moved[0].base);
        let b0 = encode_body(&frames, &contacts, None, &a0);
        let b1 = encode_body(&moved, &contacts, None, &a1);
        let h0 = hands(&model, &frames);
        let h1 = hands(&model, &moved);
        let e0 = encode_ee(&h0[1..], &h0[0], Some(&h0[0]), &a0);
        let e1 = encode_ee(&h1[1..], &h1[0], Some(&h1[0]), &a1);
        for (x, y) in b0.iter().zip(&b1) {
            assert!(
                x.iter().zip(y).all(|(a, b)| (a - b).abs() < 1e-9),
                "body differs"
            );
        }
        for (x, y) in e0.iter().zip(&e1) {
            assert!(
                x.iter().zip(y).all(|(a, b)| (a - b).abs() < 1e-9),
                "ee differs"
            );
        }
        // and the decoding puts the moved clip back where it was moved to
        let back = decode_body(&b1, &a1);
        assert!(
            (back[10].0.base.translation.vector - moved[10].base.translation.vector).norm() < 1e-9
        );
    }

    #[test]
    fn ee_features_mean_what_the_table_says() {
        let (model, frames) = clip_frames();
        let h = hands(&model, &frames);
        let a = Anchor::of(&frames[0].base);
        let e = encode_ee(&h, &h[0], None, &a);
        assert_eq!(e[0].len(), 50);
        // at the first frame: zero displacement, identity relative rotation, zero increments
        assert!(e[0][..3].iter().all(|v| v.abs() < 1e-12));
        let id = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        assert!(e[0][3..9]
            .iter()
            .zip(id)
            .all(|(a, b)| (a - b).abs() < 1e-12));
        assert!(e[0][35..41]
            .iter()
            .zip(id)
            .all(|(a, b)| (a - b).abs() < 1e-12));
        assert_eq!(e[0][18], h[0][0].translation.vector.z);
        assert_eq!(e[0][19], h[0][1].translation.vector.z);
        // anchors are the same in every frame of the segment
        assert!(e.iter().all(|f| f[18..32] == e[0][18..32]));
        // 6D round trip
        let r = h[5][1].rotation.to_rotation_matrix();
        assert!((from_rot6d(&rot6d(r.matrix())).matrix() - r.matrix()).norm() < 1e-12);
        // the right hand's displacement at frame 20, rotated back, is the world displacement
        let d = Rotation3::from_axis_angle(&Vector3::z_axis(), a.yaw)
            * Vector3::new(e[20][9], e[20][10], e[20][11]);
        assert!((d - (h[20][1].translation.vector - h[0][1].translation.vector)).norm() < 1e-12);
    }

    #[test]
    fn look_ahead_takes_every_dth_of_the_next_k_frames() {
        let frames: Vec<usize> = (0..72).collect();
        let s = sample_look_ahead(&frames, 40, 32, 4);
        assert_eq!(s, vec![43, 47, 51, 55, 59, 63, 67, 71]);
    }
}
