//! The default standing configuration of a model: its actuator table's pose with the soles
//! on the ground and the centre of mass over the ankles.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use super::{g1_frames, ActuatorTable, Configuration, RobotModel};

/// The root height that puts the lowest sole of `cfg` on the ground (z = 0).
pub fn ground_height_offset(model: &RobotModel, cfg: &Configuration) -> f64 {
    let fk = model.forward_kinematics(cfg);
    let mut lowest = f64::INFINITY;
    for name in [g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE] {
        if let Some(i) = model.link_index(name) {
            // the sole plane's corners (the contact spheres' extent)
            for (x, y) in [
                (-0.085, -0.03),
                (-0.085, 0.03),
                (0.085, -0.03),
                (0.085, 0.03),
            ] {
                let p = fk.poses[i] * nalgebra::Point3::new(x, y, 0.0);
                lowest = lowest.min(p.z);
            }
        }
    }
    if lowest.is_finite() {
        -lowest
    } else {
        0.0
    }
}

/// Horizontal offset (x, m) of the centre of mass from the midpoint of the two ankle links.
fn com_ahead_of_ankles(model: &RobotModel, cfg: &Configuration) -> f64 {
    let fk = model.forward_kinematics(cfg);
    let com = model.center_of_mass(&fk);
    let mut ankle_x = 0.0;
    let mut n = 0.0;
    for name in [g1_frames::LEFT_ANKLE, g1_frames::RIGHT_ANKLE] {
        if let Some(i) = model.link_index(name) {
            ankle_x += fk.poses[i].translation.vector.x;
            n += 1.0;
        }
    }
    if n > 0.0 {
        com.x - ankle_x / n
    } else {
        0.0
    }
}

/// The default standing configuration: the actuator table's pose, soles on the ground, with
/// the ankle and hip pitch angles shifted by the same amount in opposite directions (feet
/// flat, pelvis upright) until the centre of mass is above the ankle axes, so that the
/// ankles carry no static torque and PD alone holds the pose without a lean.
pub fn standing_configuration(model: &RobotModel, table: &ActuatorTable) -> Configuration {
    let mut cfg = Configuration {
        base: Isometry3::identity(),
        q: table.stand_pose(),
    };
    let pitch = |side: &str, joint: &str| model.dof_index(&format!("{side}_{joint}_pitch_joint"));
    let dofs: Vec<(usize, usize)> = ["left", "right"]
        .iter()
        .filter_map(|s| Some((pitch(s, "ankle")?, pitch(s, "hip")?)))
        .collect();
    if !dofs.is_empty() {
        let shifted = |delta: f64| {
            let mut c = cfg.clone();
            for &(a, h) in &dofs {
                c.q[a] += delta;
                c.q[h] -= delta;
            }
            c
        };
        // secant iterations on the CoM's horizontal offset from the ankles
        let (mut d0, mut d1) = (0.0, 0.02);
        let (mut f0, mut f1) = (
            com_ahead_of_ankles(model, &shifted(d0)),
            com_ahead_of_ankles(model, &shifted(d1)),
        );
        for _ in 0..20 {
            if (f1 - f0).abs() < 1e-15 || f1.abs() < 1e-9 {
                break;
            }
            let d2 = d1 - f1 * (d1 - d0) / (f1 - f0);
            d0 = d1;
            f0 = f1;
            d1 = d2.clamp(-0.3, 0.3);
            f1 = com_ahead_of_ankles(model, &shifted(d1));
        }
        if f1.abs() < 1e-6 {
            cfg = shifted(d1);
        }
    }
    let dz = ground_height_offset(model, &cfg);
    cfg.base = Isometry3::from_parts(Translation3::new(0.0, 0.0, dz), UnitQuaternion::identity());
    cfg
}
