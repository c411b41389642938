//! The IK benchmark: track the hand, sole and pelvis poses of real clips (reachable targets:
//! the clip's own FK) frame by frame at 30 Hz, with 1, 2 and 3 iterations per frame, and
//! report time per iteration and accuracy (the figures measured for mink in the brief).

use std::time::Instant;

use crate::ik::{IkError, IkSolver, IkTargets, IkWeights, SoleTarget};
use crate::motion::Motion;
use crate::robot::{Configuration, RobotModel};

/// Figures for one clip at one iteration count.
#[derive(Debug, Clone, serde::Serialize)]
pub struct IkBenchRow {
    /// Clip name.
    pub clip: String,
    /// Frames tracked.
    pub frames: usize,
    /// IK iterations per frame.
    pub iterations: usize,
    /// Median wall time per iteration (µs).
    pub median_iteration_us: f64,
    /// Mean hand position error over frames and hands (cm).
    pub hand_pos_mean_cm: f64,
    /// Largest hand position error (cm).
    pub hand_pos_max_cm: f64,
    /// Mean hand orientation error (deg).
    pub hand_rot_mean_deg: f64,
    /// Largest hand orientation error (deg).
    pub hand_rot_max_deg: f64,
    /// Mean sole position error (mm).
    pub sole_pos_mean_mm: f64,
    /// Largest sole position error (mm).
    pub sole_pos_max_mm: f64,
    /// Mean pelvis position error against the clip's pelvis (cm) (height and orientation are
    /// tasks; the horizontal position is free).
    pub pelvis_pos_mean_cm: f64,
    /// Frames whose clip configuration itself is outside the model's joint limits.
    pub clip_frames_outside_limits: usize,
    /// Whether every IK solution was within the joint limits.
    pub within_limits: bool,
}

/// Tracks `clip` (already at 30 Hz) with `iterations` IK iterations per frame.
pub fn bench_clip(
    model: &RobotModel,
    posture: &[f64],
    clip: &Motion,
    iterations: usize,
) -> Result<IkBenchRow, IkError> {
    let mut ik = IkSolver::new(model, posture.to_vec(), IkWeights::default())?;
    let hands = ik.hand_links();
    let soles = ik.sole_links();
    let dt = 1.0 / clip.fps;
    let mut cfg: Configuration = clip.frame(0);
    let mut times = Vec::with_capacity(clip.len() * iterations);
    let (mut hp, mut hpmax, mut hr, mut hrmax) = (0.0, 0.0f64, 0.0, 0.0f64);
    let (mut sp, mut spmax, mut pp) = (0.0, 0.0f64, 0.0);
    let mut outside = 0;
    let mut within = true;
    for k in 1..clip.len() {
        let goal = clip.frame(k);
        if !ik.within_limits(&goal.q, 1e-9) {
            outside += 1;
        }
        let fk = model.forward_kinematics(&goal);
        let targets = IkTargets {
            hands: [Some(fk.poses[hands[0]]), Some(fk.poses[hands[1]])],
            soles: [
                SoleTarget::Stance(fk.poses[soles[0]]),
                SoleTarget::Stance(fk.poses[soles[1]]),
            ],
            pelvis_rotation: Some(goal.base.rotation),
            pelvis_height: Some(goal.base.translation.vector.z),
            pelvis_min_height: None,
            com_xy: Some(model.center_of_mass(&fk).xy()),
            posture: None,
        };
        let start = cfg.clone();
        for _ in 0..iterations {
            let t0 = Instant::now();
            cfg = ik.iterate(&cfg, &start, dt, &targets)?.0;
            times.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        within &= ik.within_limits(&cfg.q, 1e-9);
        let sol = model.forward_kinematics(&cfg);
        for s in 0..2 {
            let h = (sol.poses[hands[s]].translation.vector
                - fk.poses[hands[s]].translation.vector)
                .norm();
            let r = sol.poses[hands[s]]
                .rotation
                .angle_to(&fk.poses[hands[s]].rotation);
            let f = (sol.poses[soles[s]].translation.vector
                - fk.poses[soles[s]].translation.vector)
                .norm();
            hp += h;
            hpmax = hpmax.max(h);
            hr += r;
            hrmax = hrmax.max(r);
            sp += f;
            spmax = spmax.max(f);
        }
        pp += (cfg.base.translation.vector - goal.base.translation.vector).norm();
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let n = (clip.len() - 1).max(1) as f64;
    Ok(IkBenchRow {
        clip: clip.name.clone(),
        frames: clip.len(),
        iterations,
        median_iteration_us: times.get(times.len() / 2).copied().unwrap_or(0.0),
        hand_pos_mean_cm: 100.0 * hp / (2.0 * n),
        hand_pos_max_cm: 100.0 * hpmax,
        hand_rot_mean_deg: (hr / (2.0 * n)).to_degrees(),
        hand_rot_max_deg: hrmax.to_degrees(),
        sole_pos_mean_mm: 1000.0 * sp / (2.0 * n),
        sole_pos_max_mm: 1000.0 * spmax,
        pelvis_pos_mean_cm: 100.0 * pp / n,
        clip_frames_outside_limits: outside,
        within_limits: within,
    })
}
