//! Observation builders for holosoma's G1 policies, written from `holosoma_inference`
//! 0.1.3 (`policies/base.py`, `locomotion.py`, `wbt.py`, `config/config_values/*.py`).
//!
//! Both kinds concatenate their terms in alphabetical order of the term names (the package
//! sorts `obs_dict` before flattening, in training and inference), each term multiplied by
//! its scale; history length 1.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// One observation term: its name, scale and unscaled values.
#[derive(Debug, Clone, PartialEq)]
pub struct Term {
    /// The term's name (the sort key).
    pub name: &'static str,
    /// Multiplied into every value.
    pub scale: f64,
    /// The values before scaling.
    pub values: Vec<f64>,
}

/// Concatenates `terms` in alphabetical order of their names, each scaled, as f32.
pub fn concat_sorted(mut terms: Vec<Term>) -> Vec<f32> {
    terms.sort_by(|a, b| a.name.cmp(b.name));
    terms
        .iter()
        .flat_map(|t| t.values.iter().map(move |v| (v * t.scale) as f32))
        .collect()
}

/// The IMU's view of the pelvis: its gyro and the gravity direction, both in the pelvis
/// frame (what `base_ang_vel` and `projected_gravity` are).
pub fn imu_terms(
    pelvis: &UnitQuaternion<f64>,
    ang_vel_world: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let inv = pelvis.inverse();
    (inv * ang_vel_world, inv * Vector3::new(0.0, 0.0, -1.0))
}

/// Locomotion term scales (`loco_g1_29dof` in the package's observation config).
pub mod loco_scale {
    /// `base_ang_vel`.
    pub const BASE_ANG_VEL: f64 = 0.25;
    /// `dof_vel`.
    pub const DOF_VEL: f64 = 0.05;
}

/// The locomotion policy's gait clock: two phases (left, right) in [-pi, pi).
#[derive(Debug, Clone, PartialEq)]
pub struct GaitPhase {
    /// Left and right phase (rad).
    pub phase: [f64; 2],
    /// Whether the last update saw a standing command.
    pub standing: bool,
    /// Phase advance per policy step (rad): 2 pi / (rate x gait period).
    pub step: f64,
}

impl GaitPhase {
    /// The phase at policy start, (0, pi), for a policy at `rate_hz` and a gait of
    /// `period_s` (the package: 50 Hz, 1 s).
    pub fn new(rate_hz: f64, period_s: f64) -> Self {
        Self {
            phase: [0.0, std::f64::consts::PI],
            standing: false,
            step: 2.0 * std::f64::consts::PI / (rate_hz * period_s),
        }
    }

    /// One policy step under the command (vx, vy, yaw rate), before the observation is
    /// built: advance and wrap to [-pi, pi); both phases at pi while the command's linear
    /// and angular norms are each below 0.01; back to (0, pi) when motion resumes.
    pub fn update(&mut self, lin: [f64; 2], ang: f64) {
        use std::f64::consts::PI;
        for p in &mut self.phase {
            // numpy's fmod, as the package: the sign follows the dividend
            *p = (*p + self.step + PI) % (2.0 * PI) - PI;
        }
        let still = lin[0].hypot(lin[1]) < 0.01 && ang.abs() < 0.01;
        if still {
            self.phase = [PI, PI];
            self.standing = true;
        } else if self.standing {
            self.phase = [0.0, PI];
            self.standing = false;
        }
    }
}

/// What the locomotion observation is made of, in the policy's joint order.
#[derive(Debug, Clone, PartialEq)]
pub struct LocoInputs<'a> {
    /// The last raw (clipped, unscaled) action.
    pub last_action: &'a [f64],
    /// Pelvis gyro, pelvis frame (rad/s).
    pub gyro: Vector3<f64>,
    /// Gravity direction in the pelvis frame.
    pub projected_gravity: Vector3<f64>,
    /// Commanded (vx, vy) (m/s, heading frame).
    pub command_lin: [f64; 2],
    /// Commanded yaw rate (rad/s).
    pub command_ang: f64,
    /// Gait phase.
    pub phase: [f64; 2],
    /// Joint positions minus the default pose (rad).
    pub dof_pos_rel: &'a [f64],
    /// Joint velocities (rad/s).
    pub dof_vel: &'a [f64],
}

/// The 100-value locomotion observation `actor_obs`.
pub fn loco_observation(x: &LocoInputs<'_>) -> Vec<f32> {
    let v3 = |v: Vector3<f64>| vec![v.x, v.y, v.z];
    concat_sorted(vec![
        Term {
            name: "base_ang_vel",
            scale: loco_scale::BASE_ANG_VEL,
            values: v3(x.gyro),
        },
        Term {
            name: "projected_gravity",
            scale: 1.0,
            values: v3(x.projected_gravity),
        },
        Term {
            name: "command_lin_vel",
            scale: 1.0,
            values: x.command_lin.to_vec(),
        },
        Term {
            name: "command_ang_vel",
            scale: 1.0,
            values: vec![x.command_ang],
        },
        Term {
            name: "dof_pos",
            scale: 1.0,
            values: x.dof_pos_rel.to_vec(),
        },
        Term {
            name: "dof_vel",
            scale: loco_scale::DOF_VEL,
            values: x.dof_vel.to_vec(),
        },
        Term {
            name: "actions",
            scale: 1.0,
            values: x.last_action.to_vec(),
        },
        Term {
            name: "sin_phase",
            scale: 1.0,
            values: x.phase.iter().map(|p| p.sin()).collect(),
        },
        Term {
            name: "cos_phase",
            scale: 1.0,
            values: x.phase.iter().map(|p| p.cos()).collect(),
        },
    ])
}

/// Yaw of a rotation (rad), as the package's `quat_to_rpy`.
pub fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().2
}

/// `q` with the yaw `offset` taken off: Rz(-offset) q (the package's `_remove_yaw_offset`).
pub fn remove_yaw(q: &UnitQuaternion<f64>, offset: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -offset) * q
}

/// The tracking term `motion_ref_ori_b`: the reference torso orientation in the robot's
/// torso frame, each with its yaw at start removed, as the first two columns of the
/// rotation matrix, row by row.
pub fn motion_ref_ori_b(
    robot_torso: &UnitQuaternion<f64>,
    robot_yaw0: f64,
    ref_torso: &UnitQuaternion<f64>,
    ref_yaw0: f64,
) -> [f64; 6] {
    let robot = remove_yaw(robot_torso, robot_yaw0);
    let reference = remove_yaw(ref_torso, ref_yaw0);
    let m: Matrix3<f64> = (robot.inverse() * reference)
        .to_rotation_matrix()
        .into_inner();
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(1, 0)],
        m[(1, 1)],
        m[(2, 0)],
        m[(2, 1)],
    ]
}

/// What the tracking observation is made of, in the policy's joint order.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackInputs<'a> {
    /// The last raw (clipped, unscaled) action.
    pub last_action: &'a [f64],
    /// Pelvis gyro, pelvis frame (rad/s).
    pub gyro: Vector3<f64>,
    /// Joint positions minus the default pose (rad).
    pub dof_pos_rel: &'a [f64],
    /// Joint velocities (rad/s).
    pub dof_vel: &'a [f64],
    /// The clip's joint positions then velocities the file returned at the previous call.
    pub motion_command: &'a [f64],
    /// [`motion_ref_ori_b`].
    pub ref_ori_b: [f64; 6],
}

/// The 154-value tracking observation `obs` (all terms unscaled).
pub fn track_observation(x: &TrackInputs<'_>) -> Vec<f32> {
    concat_sorted(vec![
        Term {
            name: "motion_command",
            scale: 1.0,
            values: x.motion_command.to_vec(),
        },
        Term {
            name: "motion_ref_ori_b",
            scale: 1.0,
            values: x.ref_ori_b.to_vec(),
        },
        Term {
            name: "base_ang_vel",
            scale: 1.0,
            values: vec![x.gyro.x, x.gyro.y, x.gyro.z],
        },
        Term {
            name: "dof_pos",
            scale: 1.0,
            values: x.dof_pos_rel.to_vec(),
        },
        Term {
            name: "dof_vel",
            scale: 1.0,
            values: x.dof_vel.to_vec(),
        },
        Term {
            name: "actions",
            scale: 1.0,
            values: x.last_action.to_vec(),
        },
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn ramp(n: usize, start: f64) -> Vec<f64> {
        (0..n).map(|i| start + i as f64).collect()
    }

    #[test]
    fn loco_terms_are_in_alphabetical_order_with_their_scales() {
        let action = ramp(29, 1000.0);
        let pos = ramp(29, 2000.0);
        let vel = ramp(29, 3000.0);
        let obs = loco_observation(&LocoInputs {
            last_action: &action,
            gyro: Vector3::new(4.0, 8.0, 12.0),
            projected_gravity: Vector3::new(0.1, 0.2, -0.9),
            command_lin: [0.5, -0.25],
            command_ang: 0.75,
            phase: [0.0, PI / 2.0],
            dof_pos_rel: &pos,
            dof_vel: &vel,
        });
        assert_eq!(obs.len(), 100);
        // actions 0..29, base_ang_vel 29..32 (x 0.25), command_ang_vel 32, command_lin_vel
        // 33..35, cos_phase 35..37, dof_pos 37..66, dof_vel 66..95 (x 0.05),
        // projected_gravity 95..98, sin_phase 98..100
        assert_eq!(obs[0], 1000.0);
        assert_eq!(obs[28], 1028.0);
        assert_eq!(&obs[29..32], &[1.0, 2.0, 3.0]);
        assert_eq!(obs[32], 0.75);
        assert_eq!(&obs[33..35], &[0.5, -0.25]);
        assert_eq!(obs[35], 1.0);
        assert!(obs[36].abs() < 1e-7);
        assert_eq!(obs[37], 2000.0);
        assert_eq!(obs[65], 2028.0);
        assert_eq!(obs[66], 150.0);
        assert_eq!(obs[94], (3028.0 * 0.05) as f32);
        assert_eq!(&obs[95..98], &[0.1, 0.2, -0.9]);
        assert_eq!(obs[98], 0.0);
        assert_eq!(obs[99], 1.0);
    }

    #[test]
    fn gait_phase_follows_the_package_rule() {
        let mut g = GaitPhase::new(50.0, 1.0);
        // moving: advances 2 pi / 50 per step from (0, pi), the right phase wrapping to -pi
        g.update([0.5, 0.0], 0.0);
        assert!((g.phase[0] - 2.0 * PI / 50.0).abs() < 1e-12);
        assert!((g.phase[1] - (-PI + 2.0 * PI / 50.0)).abs() < 1e-12);
        for _ in 0..49 {
            g.update([0.5, 0.0], 0.0);
        }
        // a whole period later: back at the start (to rounding)
        assert!(g.phase[0].abs() < 1e-9, "{:?}", g.phase);
        // a command below 0.01 in norm stands: both at pi
        g.update([0.005, 0.005], 0.005);
        assert_eq!(g.phase, [PI, PI]);
        assert!(g.standing);
        g.update([0.0, 0.0], 0.0);
        assert_eq!(g.phase, [PI, PI]);
        // motion resumes: reset to (0, pi) at this very step
        g.update([0.0, 0.0], 0.3);
        assert_eq!(g.phase, [0.0, PI]);
        assert!(!g.standing);
        // the yaw rate alone counts as motion; so does vy
        g.update([0.0, 0.3], 0.0);
        assert!((g.phase[0] - 2.0 * PI / 50.0).abs() < 1e-12);
    }

    #[test]
    fn imu_terms_are_in_the_pelvis_frame() {
        // pelvis yawed 90 deg and pitched: gravity seen in its own frame, gyro rotated back
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI / 2.0);
        let (gyro, g) = imu_terms(&yaw, &Vector3::new(1.0, 0.0, 0.0));
        assert!((gyro - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!((g - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        let pitch = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3);
        let (_, g) = imu_terms(&pitch, &Vector3::zeros());
        // nose down (positive pitch about y): gravity has a +x part in the body frame
        assert!((g - Vector3::new(0.3f64.sin(), 0.0, -0.3f64.cos())).norm() < 1e-12);
    }

    #[test]
    fn track_terms_are_in_alphabetical_order() {
        let action = ramp(29, 1000.0);
        let pos = ramp(29, 2000.0);
        let vel = ramp(29, 3000.0);
        let cmd = ramp(58, 4000.0);
        let obs = track_observation(&TrackInputs {
            last_action: &action,
            gyro: Vector3::new(4.0, 8.0, 12.0),
            dof_pos_rel: &pos,
            dof_vel: &vel,
            motion_command: &cmd,
            ref_ori_b: [11.0, 12.0, 13.0, 14.0, 15.0, 16.0],
        });
        assert_eq!(obs.len(), 154);
        // actions 0..29, base_ang_vel 29..32 (unscaled), dof_pos 32..61, dof_vel 61..90,
        // motion_command 90..148, motion_ref_ori_b 148..154
        assert_eq!(obs[0], 1000.0);
        assert_eq!(&obs[29..32], &[4.0, 8.0, 12.0]);
        assert_eq!(obs[32], 2000.0);
        assert_eq!(obs[61], 3000.0);
        assert_eq!(obs[90], 4000.0);
        assert_eq!(obs[147], 4057.0);
        assert_eq!(&obs[148..154], &[11.0, 12.0, 13.0, 14.0, 15.0, 16.0]);
    }

    #[test]
    fn ref_orientation_removes_each_sides_start_yaw() {
        let z = |a: f64| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a);
        let x = |a: f64| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a);
        // the robot starts facing 1.0 rad, the clip 0.2 rad: once both start yaws are
        // removed, robot and clip agree and the term is the identity's two columns
        let id = motion_ref_ori_b(&z(1.0), 1.0, &z(0.2), 0.2);
        let expect = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0];
        for (a, b) in id.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12, "{id:?}");
        }
        // without the offsets the term shows the 0.8 rad yaw difference
        let raw = motion_ref_ori_b(&z(1.0), 0.0, &z(0.2), 0.0);
        assert!((raw[0] - (-0.8f64).cos()).abs() < 1e-12);
        assert!((raw[2] - (-0.8f64).sin()).abs() < 1e-12);
        // the clip rolled by 0.1 rad relative to the robot: R = Rx(0.1), row-major columns 0, 1
        let r = motion_ref_ori_b(&z(1.0), 1.0, &(z(0.2) * x(0.1)), 0.2);
        let (s, c) = 0.1f64.sin_cos();
        let expect = [1.0, 0.0, 0.0, c, 0.0, s];
        for (a, b) in r.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12, "{r:?}");
        }
    }
}
