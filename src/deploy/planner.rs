//! The EE planner standing in for the diffusion policy (paper: DP at 10 Hz, action horizon
//! 40, 64 ms latency). At each observation it reads the hand poses `T_obs` (from the measured
//! state, as the real DP reads proprioception), predicts the next `horizon` actions of the
//! scripted trajectory as poses relative to `T_obs` — with a prediction error that grows
//! linearly over the horizon — and the chunk becomes usable `latency_s` later.
//! The error is `σ(h) w(τ)`: its std `σ` grows with the look-ahead `h = τ − t_obs` of the
//! action, and `w` is one smooth unit Gaussian process per rollout (independent knots every
//! [`NOISE_KNOT_S`], smoothstep between them), so consecutive chunks agree where they
//! overlap, as a trained policy's do, rather than jumping at 10 Hz. Targets are then anchored to the source observation,
//! `T_target = T_obs T_rel` (eq. `eq:deployment-anchor`).
//!
//! The stand-in is a goal-aware oracle: it knows the scripted world-frame trajectory, so with
//! zero noise the anchored targets equal the script whatever the hand's tracking error. Its
//! imperfection is the noise, the latency and the 10 Hz chunk switching.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::generator::EeFrame;
use crate::scenario::{EeScript, PlannerSpec};

/// Spacing of the knots of the planner's error process (s).
pub const NOISE_KNOT_S: f64 = 0.5;

/// One predicted action chunk.
#[derive(Debug, Clone)]
pub struct Chunk {
    /// Observation time (s).
    pub t_obs: f64,
    /// When the chunk can be used (s).
    pub available_s: f64,
    /// Hand poses at the observation (left, right).
    pub anchors: [Isometry3<f64>; 2],
    /// Predicted relative poses, action `i` at `t_obs + i / rate` (action 0 is the current
    /// step, as in a DP's action chunk).
    pub relative: Vec<[Isometry3<f64>; 2]>,
}

/// The DP stand-in.
pub struct EePlanner {
    spec: PlannerSpec,
    script: EeScript,
    rng: ChaCha8Rng,
    active: Option<Chunk>,
    pending: Vec<Chunk>,
    next_obs_s: f64,
    /// Hand poses before any chunk is active (the initial observation).
    initial: [Isometry3<f64>; 2],
    /// Knots of the error process: (position, rotation) per hand, unit std.
    knots: Vec<[(Vector3<f64>, Vector3<f64>); 2]>,
    /// A latency spike not yet taken: from this time (s) on, the next observation's chunk
    /// takes this factor times the latency.
    latency_spike: Option<(f64, f64)>,
}

fn gauss3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    )
}

impl EePlanner {
    /// A planner for `script` with the hands initially at `initial`, noise from `rng`.
    pub fn new(
        spec: &PlannerSpec,
        script: EeScript,
        initial: [Isometry3<f64>; 2],
        rng: ChaCha8Rng,
    ) -> Self {
        Self {
            spec: spec.clone(),
            script,
            rng,
            active: None,
            pending: Vec::new(),
            next_obs_s: 0.0,
            initial,
            knots: Vec::new(),
            latency_spike: None,
        }
    }

    /// From `at_s` on, the next observation's chunk takes `factor` times the latency (once).
    pub fn set_latency_spike(&mut self, at_s: f64, factor: f64) {
        self.latency_spike = Some((at_s, factor));
    }

    /// The unit error process of hand `h` at time `tau`: (position, rotation) vectors.
    fn error_process(&mut self, tau: f64, h: usize) -> (Vector3<f64>, Vector3<f64>) {
        let x = (tau / NOISE_KNOT_S).max(0.0);
        let k = x.floor() as usize;
        while self.knots.len() <= k + 1 {
            let mut knot = [(Vector3::zeros(), Vector3::zeros()); 2];
            for kh in &mut knot {
                *kh = (gauss3(&mut self.rng), gauss3(&mut self.rng));
            }
            self.knots.push(knot);
        }
        let f = x - k as f64;
        let w = f * f * (3.0 - 2.0 * f);
        let (a, b) = (self.knots[k][h], self.knots[k + 1][h]);
        (a.0.lerp(&b.0, w), a.1.lerp(&b.1, w))
    }

    /// The scripted trajectory.
    pub fn script(&self) -> &EeScript {
        &self.script
    }

    /// Whether an observation is due at `t`.
    pub fn observation_due(&self, t: f64) -> bool {
        t + 1e-9 >= self.next_obs_s
    }

    /// Takes an observation of the hands at `t` and predicts a chunk.
    pub fn observe(&mut self, t: f64, hands: [Isometry3<f64>; 2]) {
        let s = self.spec.clone();
        let n = s.horizon;
        let mut relative = Vec::with_capacity(n);
        for i in 0..n {
            let f = if n > 1 {
                i as f64 / (n - 1) as f64
            } else {
                0.0
            };
            let sp = s.noise_position_m[0] + (s.noise_position_m[1] - s.noise_position_m[0]) * f;
            let sr = (s.noise_rotation_deg[0]
                + (s.noise_rotation_deg[1] - s.noise_rotation_deg[0]) * f)
                .to_radians();
            let tau = t + i as f64 / s.rate_hz;
            let goal = self.script.sample(tau);
            let mut out = [Isometry3::identity(); 2];
            for (h, g) in [goal.left, goal.right].into_iter().enumerate() {
                let (wp, wr) = self.error_process(tau, h);
                let noisy = Isometry3::from_parts(
                    Translation3::from(g.translation.vector + wp * sp),
                    UnitQuaternion::from_scaled_axis(wr * sr) * g.rotation,
                );
                out[h] = hands[h].inverse() * noisy;
            }
            relative.push(out);
        }
        let mut latency = s.latency_s;
        if let Some((at, factor)) = self.latency_spike {
            if t + 1e-9 >= at {
                latency *= factor;
                self.latency_spike = None;
            }
        }
        self.pending.push(Chunk {
            t_obs: t,
            available_s: t + latency,
            anchors: hands,
            relative,
        });
        self.next_obs_s += 1.0 / s.rate_hz;
    }

    /// Makes the newest chunk that is available by `t` the active one.
    pub fn update(&mut self, t: f64) {
        while let Some(pos) = self.pending.iter().position(|c| c.available_s <= t + 1e-9) {
            let c = self.pending.remove(pos);
            if self.active.as_ref().is_none_or(|a| a.t_obs < c.t_obs) {
                self.active = Some(c);
            }
        }
    }

    /// The anchored EE targets at time `t` from the active chunk (interpolated between
    /// actions, the last action after the horizon);
    /// before any chunk is active, the initial hand poses.
    pub fn target(&self, t: f64) -> EeFrame {
        let Some(c) = &self.active else {
            return EeFrame {
                left: self.initial[0],
                right: self.initial[1],
            };
        };
        let s = ((t - c.t_obs) * self.spec.rate_hz).max(0.0);
        let i = s.floor() as usize;
        let frac = s - i as f64;
        let last = c.relative.len() - 1;
        let rel_at = |k: usize, h: usize| -> Isometry3<f64> { c.relative[k.min(last)][h] };
        let pose = |h: usize| {
            let (a, b) = (rel_at(i, h), rel_at(i + 1, h));
            let rel = Isometry3::from_parts(
                Translation3::from(a.translation.vector.lerp(&b.translation.vector, frac)),
                a.rotation.slerp(&b.rotation, frac),
            );
            c.anchors[h] * rel
        };
        EeFrame {
            left: pose(0),
            right: pose(1),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{HandTrajectory, Scenario};
    use rand::SeedableRng;

    fn script() -> EeScript {
        let a = Isometry3::translation(0.1, 0.2, 0.7);
        let b = Isometry3::translation(0.4, 0.2, 0.9);
        EeScript {
            hands: [
                HandTrajectory {
                    keys: vec![(0.0, a), (2.0, b)],
                    linear: false,
                },
                HandTrajectory {
                    keys: vec![(0.0, Isometry3::translation(0.1, -0.2, 0.7))],
                    linear: false,
                },
            ],
        }
    }

    #[test]
    fn anchored_targets_follow_the_script_without_noise_whatever_the_observed_pose() {
        let _ = Scenario::from_toml_str; // (the script normally comes from a scenario)
        let spec = PlannerSpec {
            noise_position_m: [0.0, 0.0],
            noise_rotation_deg: [0.0, 0.0],
            ..PlannerSpec::default()
        };
        let s = script();
        let init = [s.hands[0].sample(0.0), s.hands[1].sample(0.0)];
        let mut p = EePlanner::new(&spec, s.clone(), init, ChaCha8Rng::seed_from_u64(0));
        // the observed hand lags 3 cm behind: anchoring still gives the scripted targets
        let lagging = [
            Isometry3::translation(0.07, 0.2, 0.7)
                * UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0),
            init[1],
        ];
        assert!(p.observation_due(0.0));
        p.observe(0.0, lagging);
        p.update(0.05);
        assert_eq!(
            p.target(0.5).left,
            init[0],
            "not yet available (64 ms latency)"
        );
        p.update(0.07);
        for t in [0.0, 0.1, 0.35, 1.0, 3.9] {
            let want = s.hands[0].sample(t);
            let got = p.target(t).left;
            // exact at the actions, linear between them (min-jerk deviates by < 2 mm)
            assert!(
                (got.translation.vector - want.translation.vector).norm() < 2e-3,
                "t {t}"
            );
            assert!(got.rotation.angle_to(&want.rotation) < 1e-9, "t {t}");
        }
    }

    #[test]
    fn noise_grows_over_the_horizon_and_is_seeded() {
        let spec = PlannerSpec::default();
        let s = script();
        let init = [s.hands[0].sample(0.0), s.hands[1].sample(0.0)];
        let run = |seed: u64| {
            let mut errs = vec![0.0; 2];
            // at 0.0 and 3.5 s (knots of the error process: unit std there)
            for k in 0..200 {
                let mut p = EePlanner::new(
                    &spec,
                    s.clone(),
                    init,
                    ChaCha8Rng::seed_from_u64(seed * 1000 + k),
                );
                p.observe(0.0, init);
                p.update(1.0);
                for (j, t) in [0.0, 3.5].into_iter().enumerate() {
                    errs[j] += (p.target(t).right.translation.vector - init[1].translation.vector)
                        .norm_squared();
                }
            }
            errs.iter()
                .map(|e| (e / 200.0 / 3.0).sqrt())
                .collect::<Vec<_>>()
        };
        let a = run(1);
        assert_eq!(a, run(1));
        assert!((a[0] - 0.002).abs() < 0.0006, "first action std {}", a[0]);
        let want = 0.002 + 0.018 * 35.0 / 39.0;
        assert!(
            (a[1] - want).abs() < 0.2 * want,
            "action 35 std {} (want {want})",
            a[1]
        );
    }
}
