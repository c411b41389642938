//! `wbumi info`, `stand`, `replay`, `rollout` and `bench-physics`: the robot model and its physics.

use std::path::PathBuf;

use anyhow::{bail, Result};

use wbumi::bench::physics;
use wbumi::deploy::episode::{self, EpisodeOptions};
use wbumi::motion::read_motion;
use wbumi::robot::RobotModel;
use wbumi::sim::{PhysicsPreset, SimConfig};
use wbumi::trackers::TrackerKind;

use super::*;

/// `wbumi bench-physics`.
#[derive(clap::Args)]
pub struct BenchPhysicsArgs {
    /// Simulated seconds per configuration.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// MuJoCo scene for the reference timing (needs python3 with `mujoco`).
    #[arg(long)]
    mujoco_scene: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// `wbumi rollout`.
#[derive(clap::Args)]
pub struct RolloutArgs {
    /// Scenario name (in scenarios/) or TOML file.
    #[arg(long)]
    scenario: String,
    /// Variant: a built-in one (ik, direct-ee, replay, wbumi, wbumi-no-feedback,
    /// wbumi-no-lookahead) or, with --suite, one the suite file declares.
    #[arg(long, default_value = "ik")]
    variant: String,
    /// Resolve --variant as this suite (name or file) runs it: its `[[variant]]` tables and
    /// its latency setting.
    #[arg(long)]
    suite: Option<String>,
    /// Rollout index in its bench cell (the seed is derived from it and --seed).
    #[arg(long, default_value_t = 0)]
    index: usize,
    /// Suite seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Physics preset.
    #[arg(long, value_enum, default_value_t = PhysicsPreset::Fast)]
    physics: PhysicsPreset,
    /// Tracker.
    #[arg(long, value_enum, default_value = "pd")]
    tracker: TrackerKind,
    /// Gains of the balance tracker (a TOML file of `BalanceGains` fields; the ones it
    /// leaves out keep their defaults): a suite's `[balance_gains]`, to reproduce its
    /// rollouts.
    #[arg(long)]
    balance_gains: Option<PathBuf>,
    /// Record to this MCAP file.
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Record to this Rerun .rrd file (needs the `rerun` cargo feature).
    #[arg(long)]
    rerun: Option<PathBuf>,
    /// Stream to a Rerun viewer spawned from PATH (needs the `rerun` cargo feature).
    #[arg(long)]
    rerun_spawn: bool,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// `wbumi replay`.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// Motion file (.csv G1 / BONES-SEED, or .npz).
    #[arg(long)]
    motion: PathBuf,
    /// Frame rate for files that do not store it (G1 CSV default 30, BONES-SEED 120).
    #[arg(long)]
    fps: Option<f64>,
    /// Limit the simulated seconds.
    #[arg(long)]
    seconds: Option<f64>,
    /// Record the rollout to this MCAP file (Foxglove frame transforms + JSON channels).
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Record the rollout to this Rerun .rrd file (needs the `rerun` cargo feature).
    #[arg(long)]
    rerun: Option<PathBuf>,
    #[command(flatten)]
    physics: PhysicsArgs,
}

/// `wbumi stand`.
#[derive(clap::Args)]
pub struct StandArgs {
    /// Simulated seconds.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    #[command(flatten)]
    physics: PhysicsArgs,
}

/// `wbumi info`.
#[derive(clap::Args)]
pub struct InfoArgs {
    /// URDF file (default: wbumi's G1).
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// `wbumi info`.
pub fn info(args: InfoArgs) -> Result<()> {
    let InfoArgs { urdf, json } = args;
    let model = match urdf {
        Some(p) => RobotModel::from_urdf_file(&p)?,
        None => crate::cli::load_default()?.0,
    };
    for w in &model.warnings {
        eprintln!("warning: {w}");
    }
    if json {
        let joints: Vec<_> = model
            .dof_joints
            .iter()
            .map(|&j| {
                let s = &model.joints[j];
                serde_json::json!({"name": s.name, "kind": s.kind, "limits": s.limits})
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "name": model.name, "source": model.source, "total_mass_kg": model.total_mass(),
                "links": model.links.len(), "dof": model.ndof(), "joints": joints,
                "warnings": model.warnings.len(),
            })
        );
    } else {
        println!("{} ({})", model.name, model.source.display());
        println!(
            "  links {}, joints {}, dof {}, total mass {:.6} kg",
            model.links.len(),
            model.joints.len(),
            model.ndof(),
            model.total_mass()
        );
        println!(
            "  {:>3} {:<28} {:>9} {:>9} {:>8} {:>8}",
            "dof", "joint", "lower", "upper", "effort", "vel"
        );
        for (d, &j) in model.dof_joints.iter().enumerate() {
            let s = &model.joints[j];
            println!(
                "  {:>3} {:<28} {:>9.4} {:>9.4} {:>8.1} {:>8.1}",
                d, s.name, s.limits.lower, s.limits.upper, s.limits.effort, s.limits.velocity
            );
        }
        if !model.warnings.is_empty() {
            println!("  {} warnings (meshes are ignored)", model.warnings.len());
        }
    }
    Ok(())
}

/// `wbumi stand`.
pub fn stand(args: StandArgs) -> Result<()> {
    let StandArgs { seconds, physics } = args;
    let (model, table) = crate::cli::load_default()?;
    let cfg = physics.config()?;
    let mut tracker = physics.tracker(&model, &table)?;
    let opts = EpisodeOptions {
        seconds,
        ..Default::default()
    };
    let s = episode::stand(&model, &table, &cfg, tracker.as_mut(), &opts)?;
    print_episode("stand", &s, physics.json)?;
    Ok(())
}

/// `wbumi replay`.
pub fn replay(args: ReplayArgs) -> Result<()> {
    let ReplayArgs {
        motion,
        fps,
        seconds,
        mcap,
        rerun,
        physics,
    } = args;
    let (model, table) = crate::cli::load_default()?;
    let cfg = physics.config()?;
    let clip = read_motion(&motion, fps)?;
    let mut tracker = physics.tracker(&model, &table)?;
    let opts = EpisodeOptions {
        seconds: seconds.unwrap_or(f64::INFINITY),
        root_assist: physics.root_assist.then(Default::default),
        ..Default::default()
    };
    let mut recorder = match &mcap {
        Some(p) => Some(wbumi::log::McapRecorder::create(p, &model)?),
        None => None,
    };
    #[cfg(feature = "rerun")]
    let mut rrd = match &rerun {
        Some(p) => Some(wbumi::log::rerun_rrd::RerunRecorder::create(p, &model)?),
        None => None,
    };
    #[cfg(not(feature = "rerun"))]
    if rerun.is_some() {
        bail!("--rerun: this wbumi was built without the `rerun` feature (cargo build --release --features rerun); --mcap recordings open in Rerun too");
    }
    #[allow(unused_mut)]
    let mut rrd_error: Option<wbumi::log::LogError> = None;
    let (s, dz) = episode::replay_observed(
        &model,
        &table,
        &cfg,
        tracker.as_mut(),
        &clip,
        &opts,
        &mut |tick| {
            if let Some(r) = recorder.as_mut() {
                r.record(&tick);
            }
            #[cfg(feature = "rerun")]
            if let Some(r) = rrd.as_mut() {
                if let Err(e) = r.record(&tick) {
                    rrd_error.get_or_insert(e);
                }
            }
        },
    )?;
    if let Some(e) = rrd_error {
        return Err(e.into());
    }
    if let (Some(r), Some(p)) = (recorder, &mcap) {
        r.finish()?;
        if !physics.json {
            println!("recorded {}", p.display());
        }
    }
    #[cfg(feature = "rerun")]
    if let (Some(r), Some(p)) = (rrd, &rerun) {
        r.finish()?;
        if !physics.json {
            println!("recorded {}", p.display());
        }
    }
    if !physics.json {
        println!("{}: {} frames at {} fps ({:.2} s); root shifted {:+.4} m to put the lowest sole on the ground", clip.name, clip.len(), clip.fps, clip.duration(), dz);
    }
    print_episode("replay", &s, physics.json)?;
    Ok(())
}

/// `wbumi rollout`.
pub fn rollout(args: RolloutArgs) -> Result<()> {
    let RolloutArgs {
        scenario,
        variant,
        suite,
        index,
        seed,
        physics,
        tracker,
        balance_gains,
        mcap,
        rerun,
        rerun_spawn,
        json,
    } = args;
    if balance_gains.is_some() && !tracker.uses_balance_gains() {
        bail!(
            "--balance-gains: the gains of the balance and tsid trackers, but --tracker is neither"
        );
    }
    let gains = balance_gains
        .as_deref()
        .map(crate::cli::read_balance_gains)
        .transpose()?;
    let (model, table) = crate::cli::load_default()?;
    let scenario = wbumi::scenario::find_scenario(&scenario)?;
    let variant = match &suite {
        Some(suite) => wbumi::bench::suite::SuiteSpec::find(suite)?
            .variant(&variant)
            .map_err(|e| anyhow::anyhow!("--variant: {e}"))?,
        None => wbumi::deploy::Variant::named(&variant)?,
    };
    let sim = SimConfig::of(physics);
    let rollout_seed = wbumi::bench::suite::rollout_seed(seed, &scenario.name, index);
    let setup = wbumi::deploy::RolloutSetup {
        model: &model,
        table: &table,
        sim: &sim,
        tracker,
        balance_gains: gains.as_ref(),
        scenario: &scenario,
        variant: &variant,
        seed: rollout_seed,
        control_hz: wbumi::bench::suite::CONTROL_HZ,
    };
    let mut rec = wbumi::log::RolloutRecorders::create(
        &model,
        &scenario,
        mcap.as_deref(),
        rerun.as_deref(),
        rerun_spawn,
    )?;
    let mut r = wbumi::deploy::run_rollout(
        &setup,
        Some(&mut |t: &wbumi::deploy::RolloutTick<'_>| rec.record(t)),
    );
    r.index = index;
    for p in rec.finish()? {
        if !json {
            println!("recorded {}", p.display());
        }
    }
    if json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&r)?);
        println!(
            "wall {:.2} s for {:.2} simulated s",
            r.wall_s, r.sim_seconds
        );
    }
    Ok(())
}

/// `wbumi bench-physics`.
pub fn bench_physics(args: BenchPhysicsArgs) -> Result<()> {
    let BenchPhysicsArgs {
        seconds,
        mujoco_scene,
        json,
    } = args;
    if !(seconds > 0.0) {
        bail!("--seconds must be positive");
    }
    let (model, table) = crate::cli::load_default()?;
    // warm-up (caches, CPU clock) so that the first row is timed like the others
    physics::bench_config(&model, &table, &SimConfig::accurate(), 1.0)?;
    let mut rows = Vec::new();
    for cfg in SimConfig::presets() {
        rows.push(physics::bench_config(&model, &table, &cfg, seconds)?);
    }
    let mujoco = mujoco_scene.map(|scene| {
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("bench/mujoco_step.py");
        physics::mujoco_reference(&script, &scene, seconds)
    });
    if json {
        let mj = match &mujoco {
            Some(Ok(f)) => serde_json::to_value(f)?,
            Some(Err(e)) => serde_json::json!({"error": e}),
            None => serde_json::Value::Null,
        };
        let ratios: Vec<_> = rows
            .iter()
            .map(|r| match &mujoco {
                Some(Ok(f)) => serde_json::json!(r.median_step_us / f.median_step_us),
                _ => serde_json::Value::Null,
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({"rows": rows, "mujoco": mj, "ratio_to_mujoco": ratios})
        );
    } else {
        println!(
            "{:<10} {:>7} {:>4} {:>10} {:>10} {:>12} {:>8} {:>8} {:>8}",
            "config", "dt", "sub", "median us", "p90 us", "ms/sim-s", "RTF", "contacts", "standing"
        );
        for r in &rows {
            println!(
                "{:<10} {:>7} {:>4} {:>10.1} {:>10.1} {:>12.1} {:>8.2} {:>8} {:>8}",
                r.config,
                r.dt,
                r.substeps,
                r.median_step_us,
                r.p90_step_us,
                r.ms_per_sim_second,
                r.real_time_factor,
                r.contact_points,
                r.standing
            );
        }
        match &mujoco {
            Some(Ok(f)) => {
                println!("MuJoCo {} (dt {}): {:.1} us per step, {:.1} ms per sim-second", f.mujoco_version, f.dt, f.median_step_us, f.median_step_us / f.dt / 1e3);
                for r in &rows {
                    println!("  {}: {:.1}x MuJoCo's time per step, {:.1}x per simulated second", r.config, r.median_step_us / f.median_step_us, (r.median_step_us / r.dt) / (f.median_step_us / f.dt));
                }
            }
            Some(Err(e)) => println!("MuJoCo reference not measured: {e}"),
            None => println!("MuJoCo reference: pass --mujoco-scene ../shared/reference/g1/holosoma/scene_g1_29dof_wbt_plane.xml"),
        }
    }
    Ok(())
}
