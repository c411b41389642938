//! One module per command group of the `wbumi` binary: each parses its arguments, calls the
//! library and prints.

pub mod bench;
pub mod clips;
pub mod generator;
pub mod policy;
pub mod simulate;

use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use std::path::PathBuf;

use wbumi::control::GravityFeedForward;
use wbumi::deploy::episode::EpisodeSummary;
use wbumi::interface::Tracker;
use wbumi::motion::read_motion;
use wbumi::sim::{PhysicsPreset, SimConfig};
use wbumi::trackers::{make_tracker, TrackerKind};

use wbumi::control::BalanceGains;
use wbumi::robot::{self, ActuatorTable, RobotModel};

/// Reads a TOML file of balance gains (the fields it leaves out keep their defaults) and
/// checks them.
pub fn read_balance_gains(path: &Path) -> Result<BalanceGains> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let gains = toml::from_str::<BalanceGains>(&text)
        .with_context(|| format!("{}: not balance gains", path.display()))?;
    gains
        .check()
        .map_err(|(field, message)| anyhow!("{}: {field}: {message}", path.display()))?;
    Ok(gains)
}

pub fn load_default() -> Result<(RobotModel, ActuatorTable)> {
    robot::load_g1().context("loading wbumi's G1 model")
}

#[derive(clap::Args, Clone)]
pub struct PhysicsArgs {
    /// Physics preset: accurate (dt 0.002, 1 substep), fast (dt 0.005, 2), reference (dt 0.002, 4).
    #[arg(long, value_enum, default_value_t = PhysicsPreset::Accurate)]
    pub physics: PhysicsPreset,
    /// Override the physics step (s).
    #[arg(long)]
    pub dt: Option<f64>,
    /// Override the solver substeps.
    #[arg(long)]
    pub substeps: Option<usize>,
    /// Let robot links collide with each other.
    #[arg(long)]
    pub self_collision: bool,
    /// Feed-forward for the PD tracker: stance (quasi-static inverse dynamics in double
    /// support), upper-body (gravity of the waist and arm subtrees) or off.
    #[arg(long, value_enum, default_value = "stance")]
    pub gravity_ff: GravityFeedForward,
    /// ROOT ASSIST: hold the pelvis on the reference root with a virtual spring-damper (an
    /// external wrench no real robot has; its force is reported). For kinematic plausibility only.
    #[arg(long)]
    pub root_assist: bool,
    /// Tracker: pd (joint PD + feed-forward), balance (IK stabilizer with DCM feedback), tsid
    /// (the same stabilizer realized by task-space inverse dynamics; experimental) or
    /// loco-policy (holosoma's locomotion policy commanded from the reference, arms by PD).
    #[arg(long, value_enum, default_value = "pd")]
    pub tracker: TrackerKind,
    /// Print one JSON object instead of a summary.
    #[arg(long)]
    pub json: bool,
}

impl PhysicsArgs {
    pub fn tracker(&self, model: &RobotModel, table: &ActuatorTable) -> Result<Box<dyn Tracker>> {
        Ok(make_tracker(
            self.tracker,
            model,
            table,
            self.gravity_ff,
            0.02,
        )?)
    }

    pub fn config(&self) -> Result<SimConfig> {
        let mut c = SimConfig::preset_with(self.physics, self.dt, self.substeps);
        c.self_collision = self.self_collision;
        Ok(c)
    }
}

pub fn collect_clips(p: &std::path::Path, out: &mut Vec<PathBuf>) -> Result<()> {
    if p.is_dir() {
        for e in std::fs::read_dir(p).with_context(|| format!("reading {}", p.display()))? {
            collect_clips(&e?.path(), out)?;
        }
    } else if matches!(p.extension().and_then(|e| e.to_str()), Some("csv" | "npz")) {
        out.push(p.to_path_buf());
    } else if !p.exists() {
        bail!("{}: no such file or folder", p.display());
    }
    Ok(())
}

/// A `--speed` factor must be a positive, finite fraction.
pub fn check_speed(speed: f64) -> Result<()> {
    if speed > 0.0 && speed.is_finite() {
        Ok(())
    } else {
        bail!("--speed must be positive and finite, got {speed}")
    }
}

/// Reads the clips of a command that goes over many (`fps` for files that do not store it),
/// each played at `speed`: a clip that cannot be read is reported and skipped, and the
/// command fails, with every reason, when no clip is left (or none was found).
pub fn read_clips_at_speed(
    files: &[PathBuf],
    fps: f64,
    speed: f64,
) -> Result<Vec<wbumi::motion::Motion>> {
    if files.is_empty() {
        bail!("no motion clips (.csv or .npz) in the given --motion paths");
    }
    let mut clips = Vec::new();
    let mut refused = Vec::new();
    for file in files {
        match read_motion(file, Some(fps)) {
            Ok(mut clip) => {
                clip.fps *= speed;
                clips.push(clip);
            }
            Err(e) => {
                let e = naming_file(file, &e.to_string());
                eprintln!("skipped {e}");
                refused.push(format!("  {e}"));
            }
        }
    }
    if clips.is_empty() {
        bail!(
            "every one of the {} clips was refused:\n{}",
            files.len(),
            refused.join("\n")
        );
    }
    Ok(clips)
}

/// An error message that names `file` (most readers' errors already start with it).
pub fn naming_file(file: &Path, message: &str) -> String {
    let name = file.display().to_string();
    if message.starts_with(&name) {
        message.to_string()
    } else {
        format!("{name}: {message}")
    }
}

/// A time in seconds with two decimals, or `-` for none.
pub fn seconds_or_dash(t: Option<f64>) -> String {
    t.map(|t| format!("{t:.2}")).unwrap_or_else(|| "-".into())
}

pub fn print_episode(what: &str, s: &EpisodeSummary, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
        return Ok(());
    }
    println!(
        "{what}: {} s simulated with {} (dt {}, {} substeps), tracker {}",
        s.seconds, s.sim, s.dt, s.substeps, s.tracker
    );
    println!(
        "  pelvis height {:.4} m at start, min {:.4}, max {:.4}; max deviation {:.2} cm, horizontal drift {:.2} cm",
        s.pelvis_height_start_m,
        s.pelvis_height_min_m,
        s.pelvis_height_max_m,
        s.pelvis_max_deviation_m * 100.0,
        s.horizontal_drift_m * 100.0
    );
    println!(
        "  max tilt {:.2} deg, joint tracking RMS {:.4} rad, torque/effort mean {:.3} max {:.3}",
        s.max_tilt_deg, s.joint_rms_rad, s.mean_torque_ratio, s.max_torque_ratio
    );
    match (s.fell, s.fall_time_s) {
        (true, Some(t)) => println!(
            "  FELL at {t:.2} s{}",
            s.error
                .as_ref()
                .map(|e| format!(" ({e})"))
                .unwrap_or_default()
        ),
        _ => println!("  stayed up"),
    }
    if s.root_assist {
        println!(
            "  ROOT ASSIST ON: an external spring-damper held the pelvis (force mean {:.1} N, max {:.1} N)",
            s.root_assist_mean_force_n, s.root_assist_max_force_n
        );
    }
    println!(
        "  wall {:.2} s, real-time factor {:.2}, tracker {:.1} us per control tick",
        s.wall_s, s.real_time_factor, s.tracker_us_per_tick
    );
    Ok(())
}
