//! A scenario's perturbations drawn for one rollout from its seed, and applied: the
//! simulated robot's masses and the ground friction, the pushes, the latency spike, the
//! sensor noise the trackers and the generator read, the dropped control ticks. The
//! metrics keep reading the simulator's ground truth.

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::interface::{JointCommand, MeasuredState};
use crate::robot::RobotModel;
use crate::scenario::{Perturbations, Scenario};
use crate::sim::{RobotSim, SimConfig};

/// One push: a horizontal force on the pelvis over `[start_s, end_s)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Push {
    /// Start (s).
    pub start_s: f64,
    /// End (s).
    pub end_s: f64,
    /// The force (N, world frame).
    pub force: Vector3<f64>,
}

/// The perturbations of one rollout, drawn.
pub struct DrawnPerturbations {
    spec: Perturbations,
    /// The pushes, in time order.
    pub pushes: Vec<Push>,
    /// The latency spike: from this time (s) on, the next generator call and the next
    /// planner observation take `factor` times their latency.
    pub latency_spike: Option<(f64, f64)>,
    /// Friction of the ground and the robot, if perturbed.
    pub friction: Option<f64>,
    /// Each link's mass factor, if perturbed.
    pub mass_scale: Option<Vec<f64>>,
    /// The control ticks lost.
    pub dropped_ticks: Vec<usize>,
    sensor_rng: ChaCha8Rng,
    /// The last command sent (kept only when ticks are dropped).
    last_command: Option<JointCommand>,
    /// Whether a push force is set on the simulator.
    pushing: bool,
}

fn uniform(rng: &mut ChaCha8Rng, r: [f64; 2]) -> f64 {
    if r[1] > r[0] {
        rng.random_range(r[0]..=r[1])
    } else {
        r[0]
    }
}

impl DrawnPerturbations {
    /// Draws `scenario`'s perturbations for the rollout of `seed` (`links` of the robot,
    /// `ticks` control ticks of `control_dt`).
    pub fn draw(
        scenario: &Scenario,
        seed: u64,
        links: usize,
        ticks: usize,
        control_dt: f64,
    ) -> Self {
        let spec = scenario.perturbations.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7065_7274_7572_62);
        let duration = scenario.duration_s;
        let mut pushes: Vec<Push> = spec
            .push
            .iter()
            .flat_map(|p| {
                let window = p
                    .window_s
                    .unwrap_or([1.0f64.min(duration), (duration - 1.0).max(0.0)]);
                (0..p.count)
                    .map(|_| {
                        let start_s = uniform(&mut rng, window);
                        let length = uniform(&mut rng, p.duration_s);
                        let magnitude = uniform(&mut rng, p.force_n);
                        let heading = rng.random_range(0.0..std::f64::consts::TAU);
                        Push {
                            start_s,
                            end_s: start_s + length,
                            force: Vector3::new(heading.cos(), heading.sin(), 0.0) * magnitude,
                        }
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        pushes.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        let latency_spike = spec.latency_spike.map(|r| {
            let at = uniform(&mut rng, [1.0f64.min(duration), (duration - 1.5).max(0.0)]);
            (at, uniform(&mut rng, r))
        });
        let friction = spec.friction.map(|r| uniform(&mut rng, r));
        let mass_scale = spec
            .mass_scale
            .map(|r| (0..links).map(|_| uniform(&mut rng, r)).collect());
        let mut dropped_ticks: Vec<usize> = (0..spec.dropped_ticks)
            .map(|_| rng.random_range(ticks.min(50)..ticks.max(51)))
            .collect();
        dropped_ticks.sort();
        let _ = control_dt;
        Self {
            spec,
            pushes,
            latency_spike,
            friction,
            mass_scale,
            dropped_ticks,
            sensor_rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6e6f_6973_65),
            last_command: None,
            pushing: false,
        }
    }

    /// Whether anything is perturbed.
    pub fn any(&self) -> bool {
        !self.spec.is_none()
    }

    /// The EE planner's error factor.
    pub fn planner_noise_scale(&self) -> f64 {
        self.spec.planner_noise_scale.unwrap_or(1.0)
    }

    /// The simulated robot: `model` with its links' masses and inertias scaled, if perturbed.
    pub fn simulated_model(&self, model: &RobotModel) -> Option<RobotModel> {
        let scale = self.mass_scale.as_ref()?;
        let mut m = model.clone();
        for (link, f) in m.links.iter_mut().zip(scale) {
            link.mass *= f;
            link.inertia *= *f;
        }
        Some(m)
    }

    /// The physics configuration with the friction drawn.
    pub fn simulated_physics(&self, sim: &SimConfig) -> SimConfig {
        let mut c = sim.clone();
        if let Some(f) = self.friction {
            c.friction = f;
        }
        c
    }

    /// The push force on the pelvis at `t` (zero between pushes).
    pub fn push_at(&self, t: f64) -> Vector3<f64> {
        self.pushes
            .iter()
            .filter(|p| p.start_s <= t + 1e-9 && t + 1e-9 < p.end_s)
            .map(|p| p.force)
            .sum()
    }

    /// The command of control tick `tick`: the tracker's (`compute`), or, on a lost tick,
    /// the previous one held by the motors.
    pub fn command(&mut self, tick: usize, compute: impl FnOnce() -> JointCommand) -> JointCommand {
        let cmd = match self.last_command.take() {
            Some(previous) if self.drops(tick) => previous,
            _ => compute(),
        };
        if !self.dropped_ticks.is_empty() {
            self.last_command = Some(cmd.clone());
        }
        cmd
    }

    /// Sets the push on the pelvis for the control tick that starts at `t`.
    pub fn push(&mut self, sim: &mut RobotSim, t: f64) {
        let force = self.push_at(t);
        if self.pushing || force != Vector3::zeros() {
            sim.set_root_push(&force);
            self.pushing = force != Vector3::zeros();
        }
    }

    /// The EE planner of `spec`'s error scaled and its latency spike set.
    pub fn planner(
        &self,
        spec: &crate::scenario::PlannerSpec,
        script: crate::scenario::EeScript,
        hands: [nalgebra::Isometry3<f64>; 2],
        rng: ChaCha8Rng,
    ) -> super::EePlanner {
        let mut spec = spec.clone();
        let noise = self.planner_noise_scale();
        spec.noise_position_m = spec.noise_position_m.map(|v| v * noise);
        spec.noise_rotation_deg = spec.noise_rotation_deg.map(|v| v * noise);
        let mut planner = super::EePlanner::new(&spec, script, hands, rng);
        if let Some((at, factor)) = self.latency_spike {
            planner.set_latency_spike(at, factor);
        }
        planner
    }

    /// Whether control tick `tick` is lost.
    pub fn drops(&self, tick: usize) -> bool {
        self.dropped_ticks.binary_search(&tick).is_ok()
    }

    /// What the robot's sensors read of the true state `truth`: encoder noise on the
    /// joints, IMU noise on the base orientation (a tilt about a horizontal axis) and its
    /// angular velocity.
    pub fn sensed(&mut self, truth: &MeasuredState) -> MeasuredState {
        let mut m = truth.clone();
        if let Some(e) = &self.spec.encoder_noise {
            add_noise(&mut self.sensor_rng, &mut m.config.q, e.position_rad);
            add_noise(&mut self.sensor_rng, &mut m.qd, e.velocity_rad_s);
        }
        if let Some(n) = &self.spec.imu_noise {
            let mut tilt = vec![0.0; 2];
            add_noise(&mut self.sensor_rng, &mut tilt, n.tilt_rad);
            let r = UnitQuaternion::from_scaled_axis(Vector3::new(tilt[0], tilt[1], 0.0));
            m.config.base.rotation = r * m.config.base.rotation;
            let mut w = vec![0.0; 3];
            add_noise(&mut self.sensor_rng, &mut w, n.gyro_rad_s);
            m.base_ang_vel += Vector3::new(w[0], w[1], w[2]);
        }
        m
    }

    /// Whether the sensors are perturbed (else [`Self::sensed`] is the truth).
    pub fn noisy_sensors(&self) -> bool {
        self.spec.encoder_noise.is_some() || self.spec.imu_noise.is_some()
    }
}

fn add_noise(rng: &mut ChaCha8Rng, values: &mut [f64], std: f64) {
    if std <= 0.0 {
        return;
    }
    let normal = Normal::new(0.0, std).expect("checked std");
    for v in values {
        *v += normal.sample(rng);
    }
}
