//! The physics benchmark: median wall time per physics step of the standing G1 under PD
//! control, and the real-time factor, for each simulation preset; optionally MuJoCo on the
//! same machine in the same run as the reference (through `bench/mujoco_step.py`).

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use crate::control::{GravityFeedForward, PdTracker};
use crate::deploy::episode::{standing_configuration, FALL_PELVIS_HEIGHT_M};
use crate::interface::Tracker;
use crate::motion::Reference;
use crate::robot::{ActuatorTable, RobotModel};
use crate::sim::{RobotSim, SimConfig, SimError};

/// Figures for one physics configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PhysicsBenchRow {
    /// Preset name.
    pub config: String,
    /// Physics step (s).
    pub dt: f64,
    /// Solver substeps.
    pub substeps: usize,
    /// Median wall time per physics step (µs).
    pub median_step_us: f64,
    /// 90th percentile (µs).
    pub p90_step_us: f64,
    /// Wall milliseconds per simulated second (median step / dt).
    pub ms_per_sim_second: f64,
    /// Simulated seconds per wall second.
    pub real_time_factor: f64,
    /// Robot-ground contact points at the end.
    pub contact_points: usize,
    /// Whether the robot was still standing at the end (pelvis above 0.5 m).
    pub standing: bool,
    /// Steps timed.
    pub steps: usize,
}

/// Times `seconds` of standing for one configuration.
pub fn bench_config(
    model: &RobotModel,
    table: &ActuatorTable,
    config: &SimConfig,
    seconds: f64,
) -> Result<PhysicsBenchRow, SimError> {
    let initial = standing_configuration(model, table);
    let mut sim = RobotSim::new(model, table, config, &initial)?;
    let mut tracker = PdTracker::new(model, table, GravityFeedForward::Off);
    let reference = Reference {
        config: initial.clone(),
        qd: vec![0.0; model.ndof()],
    };
    let control_dt = 0.02;
    let steps_per_tick = ((control_dt / config.dt).round() as usize).max(1);
    let ticks = (seconds / control_dt).round() as usize;
    let mut times = Vec::with_capacity(ticks * steps_per_tick);
    for _ in 0..ticks {
        let m = sim.measure();
        let cmd = tracker.command(&reference, &m);
        sim.apply_command(&cmd);
        for _ in 0..steps_per_tick {
            let t0 = Instant::now();
            sim.step()?;
            times.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let median = times[times.len() / 2];
    let p90 = times[(times.len() * 9) / 10];
    let z = sim.measure().config.base.translation.vector.z;
    Ok(PhysicsBenchRow {
        config: config.name.clone(),
        dt: config.dt,
        substeps: config.substeps,
        median_step_us: median,
        p90_step_us: p90,
        ms_per_sim_second: median / config.dt / 1e3,
        real_time_factor: config.dt * 1e6 / median,
        contact_points: sim.ground_contact_points(),
        standing: z > FALL_PELVIS_HEIGHT_M,
        steps: times.len(),
    })
}

/// MuJoCo's figure from the helper script, if Python with `mujoco` is available.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct MujocoFigure {
    /// MuJoCo version.
    pub mujoco_version: String,
    /// Physics step (s).
    pub dt: f64,
    /// Median wall time per step (µs).
    pub median_step_us: f64,
    /// Steps timed.
    pub steps: usize,
}

/// Runs `bench/mujoco_step.py` on the holosoma scene; `Err` explains why it could not run.
pub fn mujoco_reference(script: &Path, scene: &Path, seconds: f64) -> Result<MujocoFigure, String> {
    let out = Command::new("python3")
        .arg(script)
        .arg(scene)
        .arg(format!("{seconds}"))
        .output()
        .map_err(|e| format!("cannot run python3: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().unwrap_or("");
    serde_json::from_str(line).map_err(|e| format!("unexpected output {line:?}: {e}"))
}
