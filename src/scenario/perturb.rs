//! Perturbations a real deployment meets, as a scenario's `[perturbations]` table (and a
//! suite's `[[perturbation]]` overlays): pushes on the pelvis, one latency spike of the
//! generator and the EE planner, a larger planner error, ground friction, link masses,
//! joint-encoder and IMU noise, dropped control ticks. Each range is drawn per rollout from
//! its seed (`deploy::perturb`).

use serde::{Deserialize, Serialize};

/// The perturbations of a rollout; every field left out is off.
///
/// ```toml
/// [perturbations]
/// push = { force_n = [50, 150], duration_s = [0.1, 0.2] }
/// latency_spike = [2.0, 3.0]
/// planner_noise_scale = 2.0
/// friction = [0.4, 1.0]
/// mass_scale = [0.9, 1.1]
/// encoder_noise = { position_rad = 0.01, velocity_rad_s = 0.1 }
/// imu_noise = { tilt_rad = 0.01, gyro_rad_s = 0.05 }
/// dropped_ticks = 1
/// ```
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Perturbations {
    /// Horizontal pushes on the pelvis.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub push: Option<PushSpec>,
    /// One replan (of the generator and of the EE planner) whose latency is multiplied by a
    /// factor drawn in `[min, max]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency_spike: Option<[f64; 2]>,
    /// The EE planner's (the diffusion policy stand-in's) error, times this factor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planner_noise_scale: Option<f64>,
    /// The ground's (and the robot's) Coulomb friction, drawn in `[min, max]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction: Option<[f64; 2]>,
    /// Each link's mass and inertia times a factor drawn in `[min, max]` (the simulated robot
    /// only; the trackers keep the nominal model).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_scale: Option<[f64; 2]>,
    /// Gaussian noise of the joint encoders (what the trackers and the generator read).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder_noise: Option<EncoderNoise>,
    /// Gaussian noise of the IMU (base orientation and angular velocity).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imu_noise: Option<ImuNoise>,
    /// Control ticks lost, at random times: the previous command is held.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub dropped_ticks: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// Pushes on the pelvis: a horizontal force of a random direction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PushSpec {
    /// Force (N), drawn in `[min, max]`.
    pub force_n: [f64; 2],
    /// Duration (s), drawn in `[min, max]`.
    pub duration_s: [f64; 2],
    /// Pushes per rollout.
    #[serde(default = "one")]
    pub count: usize,
    /// When they start (s), drawn in `[min, max]`; default: from 1 s to 1 s before the end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window_s: Option<[f64; 2]>,
}

fn one() -> usize {
    1
}

/// Joint-encoder noise (standard deviations).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderNoise {
    /// Of joint positions (rad).
    pub position_rad: f64,
    /// Of joint velocities (rad/s).
    #[serde(default)]
    pub velocity_rad_s: f64,
}

/// IMU noise (standard deviations).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuNoise {
    /// Of the base orientation, about the horizontal axes (rad).
    pub tilt_rad: f64,
    /// Of the base angular velocity (rad/s).
    #[serde(default)]
    pub gyro_rad_s: f64,
}

impl Perturbations {
    /// Whether nothing is perturbed.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// `self` with the fields `over` sets replaced by its.
    pub fn overlaid(&self, over: &Perturbations) -> Perturbations {
        Perturbations {
            push: over.push.clone().or_else(|| self.push.clone()),
            latency_spike: over.latency_spike.or(self.latency_spike),
            planner_noise_scale: over.planner_noise_scale.or(self.planner_noise_scale),
            friction: over.friction.or(self.friction),
            mass_scale: over.mass_scale.or(self.mass_scale),
            encoder_noise: over
                .encoder_noise
                .clone()
                .or_else(|| self.encoder_noise.clone()),
            imu_noise: over.imu_noise.clone().or_else(|| self.imu_noise.clone()),
            dropped_ticks: if over.dropped_ticks > 0 {
                over.dropped_ticks
            } else {
                self.dropped_ticks
            },
        }
    }

    /// Checks every range; the first problem as (field under `perturbations.`, message).
    pub fn check(&self, duration_s: f64) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((format!("perturbations.{f}"), m));
        let range = |f: &str, r: [f64; 2], lo: f64, hi: f64| {
            if r.iter().all(|v| v.is_finite()) && lo <= r[0] && r[0] <= r[1] && r[1] <= hi {
                Ok(())
            } else {
                bad(
                    f,
                    format!("must be [min, max] with {lo} <= min <= max <= {hi}, got {r:?}"),
                )
            }
        };
        if let Some(p) = &self.push {
            range("push.force_n", p.force_n, 0.0, 2000.0)?;
            range("push.duration_s", p.duration_s, 0.0, 5.0)?;
            if p.count == 0 || p.count > 100 {
                return bad("push.count", format!("must be in 1..=100, got {}", p.count));
            }
            if let Some(w) = p.window_s {
                range("push.window_s", w, 0.0, duration_s)?;
            }
        }
        if let Some(r) = self.latency_spike {
            range("latency_spike", r, 1.0, 100.0)?;
        }
        if let Some(s) = self.planner_noise_scale {
            range("planner_noise_scale", [s, s], 0.0, 100.0)?;
        }
        if let Some(r) = self.friction {
            range("friction", r, 0.0, 10.0)?;
        }
        if let Some(r) = self.mass_scale {
            range("mass_scale", r, 0.1, 10.0)?;
        }
        if let Some(e) = &self.encoder_noise {
            range("encoder_noise.position_rad", [e.position_rad; 2], 0.0, 1.0)?;
            range(
                "encoder_noise.velocity_rad_s",
                [e.velocity_rad_s; 2],
                0.0,
                100.0,
            )?;
        }
        if let Some(n) = &self.imu_noise {
            range("imu_noise.tilt_rad", [n.tilt_rad; 2], 0.0, 1.0)?;
            range("imu_noise.gyro_rad_s", [n.gyro_rad_s; 2], 0.0, 100.0)?;
        }
        if self.dropped_ticks > 1000 {
            return bad(
                "dropped_ticks",
                format!("must be at most 1000, got {}", self.dropped_ticks),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_reads_checks_and_overlays() {
        let p: Perturbations = toml::from_str(
            "push = { force_n = [50, 150], duration_s = [0.1, 0.2] }\nfriction = [0.4, 1.0]\ndropped_ticks = 1\n",
        )
        .unwrap();
        assert_eq!(p.push.as_ref().unwrap().count, 1);
        p.check(8.0).unwrap();
        let over = Perturbations {
            friction: Some([0.5, 0.5]),
            ..Default::default()
        };
        let o = p.overlaid(&over);
        assert_eq!(o.friction, Some([0.5, 0.5]));
        assert_eq!(o.push, p.push);
        let bad = Perturbations {
            friction: Some([1.0, 0.4]),
            ..Default::default()
        };
        assert_eq!(bad.check(8.0).unwrap_err().0, "perturbations.friction");
        assert!(toml::from_str::<Perturbations>("wind = 3").is_err());
        assert!(Perturbations::default().is_none());
    }
}
