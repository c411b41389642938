//! The active whole-body reference: 30 Hz frames with absolute frame indices, into which each
//! new generation is trimmed and blended (eq. `eq:deployment-trim-blend`), sampled at the
//! control rate by interpolation.

use nalgebra::{Translation3, UnitQuaternion};

use crate::generator::FPS;
use crate::motion::Reference;
use crate::robot::Configuration;

/// Interpolates two configurations: root position linear, root rotation slerp, joints linear.
pub fn interpolate(a: &Configuration, b: &Configuration, s: f64) -> Configuration {
    let p = a
        .base
        .translation
        .vector
        .lerp(&b.base.translation.vector, s);
    let r: UnitQuaternion<f64> = a.base.rotation.slerp(&b.base.rotation, s);
    Configuration {
        base: nalgebra::Isometry3::from_parts(Translation3::from(p), r),
        q: a.q.iter().zip(&b.q).map(|(x, y)| x + (y - x) * s).collect(),
    }
}

/// A reference held as frames `first, first + 1, ...` at 30 Hz.
#[derive(Debug, Clone)]
pub struct ReferenceStream {
    first: i64,
    frames: Vec<Configuration>,
}

impl ReferenceStream {
    /// A stream holding `config` for frames `first ..= last`.
    pub fn holding(config: &Configuration, first: i64, last: i64) -> Self {
        Self {
            first,
            frames: vec![config.clone(); (last - first + 1).max(1) as usize],
        }
    }

    /// Frame `j`, clamped to the frames held.
    pub fn frame(&self, j: i64) -> &Configuration {
        let i = (j - self.first).clamp(0, self.frames.len() as i64 - 1);
        &self.frames[i as usize]
    }

    /// Index of the last frame held.
    pub fn last_frame(&self) -> i64 {
        self.first + self.frames.len() as i64 - 1
    }

    /// Merges a generation whose frame `k` is absolute frame `first_new + k`: frames before
    /// `first_exec` (the stale prefix that can no longer be executed) are dropped; from
    /// `first_exec` on, `(1 - w) old + w new` with `w` ramping linearly from `1 / ramp` to 1
    /// over `ramp` frames (new frames where the old reference has none). Returns the offset
    /// δ = `first_exec - first_new` of the first frame used.
    pub fn merge(
        &mut self,
        first_new: i64,
        new: &[Configuration],
        first_exec: i64,
        ramp: usize,
    ) -> i64 {
        let delta = (first_exec - first_new).max(0);
        let old_last = self.last_frame();
        let mut merged = Vec::with_capacity(new.len());
        for (k, cfg) in new.iter().enumerate().skip(delta as usize) {
            let j = first_new + k as i64;
            let step = (j - (first_new + delta)) as usize + 1;
            let w = (step as f64 / ramp.max(1) as f64).min(1.0);
            if j <= old_last && w < 1.0 {
                merged.push(interpolate(self.frame(j), cfg, w));
            } else {
                merged.push(cfg.clone());
            }
        }
        if merged.is_empty() {
            return delta;
        }
        // keep the old frames up to the first merged one
        let keep_from = self.first.max(first_exec - 16);
        let start = first_new + delta;
        let mut frames: Vec<Configuration> =
            (keep_from..start).map(|j| self.frame(j).clone()).collect();
        frames.extend(merged);
        self.first = keep_from;
        self.frames = frames;
        delta
    }

    /// The reference at time `t` (s): interpolated configuration and the joint velocity of
    /// the surrounding frames.
    pub fn sample(&self, t: f64) -> Reference {
        let x = t * FPS;
        let j = x.floor() as i64;
        let s = x - j as f64;
        let (a, b) = (self.frame(j), self.frame(j + 1));
        let config = interpolate(a, b, s);
        let qd = if j + 1 > self.last_frame() || j < self.first {
            vec![0.0; a.q.len()]
        } else {
            a.q.iter().zip(&b.q).map(|(x, y)| (y - x) * FPS).collect()
        };
        Reference { config, qd }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(v: f64) -> Configuration {
        Configuration {
            base: nalgebra::Isometry3::translation(v, 0.0, 0.8),
            q: vec![v; 3],
        }
    }

    #[test]
    fn merge_trims_the_stale_prefix_and_blends_in() {
        let mut s = ReferenceStream::holding(&cfg(0.0), 0, 40);
        let new: Vec<Configuration> = (0..64).map(|_| cfg(1.0)).collect();
        // generation for frames 1..=64 arrives when frame 4 is next: 3 stale frames
        let delta = s.merge(1, &new, 4, 4);
        assert_eq!(delta, 3);
        assert_eq!(
            s.frame(3).q[0],
            0.0,
            "frames before the arrival keep the old reference"
        );
        assert!((s.frame(4).q[0] - 0.25).abs() < 1e-12);
        assert!((s.frame(5).q[0] - 0.5).abs() < 1e-12);
        assert!((s.frame(7).q[0] - 1.0).abs() < 1e-12);
        assert_eq!(s.last_frame(), 64);
        assert_eq!(s.frame(100).q[0], 1.0, "held after the end");
        // sampling between frames interpolates, with the frames' velocity
        let r = s.sample(4.5 / FPS);
        assert!((r.config.q[0] - 0.375).abs() < 1e-12);
        assert!((r.qd[0] - 0.25 * FPS).abs() < 1e-9);
    }
}
