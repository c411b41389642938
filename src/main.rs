//! The `wbumi` command line: parses arguments and calls the library.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use wbumi::bench::physics;
use wbumi::control::feasibility::DemandOptions;
use wbumi::control::{
    make_tracker, make_tracker_with_gains, BalanceGains, GravityFeedForward, Tracker, TrackerKind,
};
use wbumi::motion::read_motion;
use wbumi::robot::{self, ActuatorTable, RobotModel};
use wbumi::sim::episode::{self, EpisodeOptions, EpisodeSummary};
use wbumi::sim::SimConfig;

mod cli;

#[derive(Parser)]
#[command(
    name = "wbumi",
    version,
    about = "Whole-Body UMI simulation and evaluation harness for the Unitree G1"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(clap::Args, Clone)]
struct PhysicsArgs {
    /// Physics preset: accurate (dt 0.002, 1 substep), fast (dt 0.005, 2), reference (dt 0.002, 4).
    #[arg(long, default_value = "accurate")]
    physics: String,
    /// Override the physics step (s).
    #[arg(long)]
    dt: Option<f64>,
    /// Override the solver substeps.
    #[arg(long)]
    substeps: Option<usize>,
    /// Let robot links collide with each other.
    #[arg(long)]
    self_collision: bool,
    /// Feed-forward for the PD tracker: stance (quasi-static inverse dynamics in double
    /// support), upper-body (gravity of the waist and arm subtrees) or off.
    #[arg(long, value_enum, default_value = "stance")]
    gravity_ff: GravityFeedForward,
    /// ROOT ASSIST: hold the pelvis on the reference root with a virtual spring-damper (an
    /// external wrench no real robot has; its force is reported). For kinematic plausibility only.
    #[arg(long)]
    root_assist: bool,
    /// Tracker: pd (joint PD + feed-forward), balance (IK stabilizer with DCM feedback), tsid
    /// (the same stabilizer realized by task-space inverse dynamics; experimental) or
    /// loco-policy (holosoma's locomotion policy commanded from the reference, arms by PD).
    #[arg(long, value_enum, default_value = "pd")]
    tracker: TrackerKind,
    /// Print one JSON object instead of a summary.
    #[arg(long)]
    json: bool,
}

impl PhysicsArgs {
    fn tracker(&self, model: &RobotModel, table: &ActuatorTable) -> Result<Box<dyn Tracker>> {
        Ok(make_tracker(
            self.tracker,
            model,
            table,
            self.gravity_ff,
            0.02,
        )?)
    }

    fn config(&self) -> Result<SimConfig> {
        let mut c = SimConfig::preset_with(&self.physics, self.dt, self.substeps)?;
        c.self_collision = self.self_collision;
        Ok(c)
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Print a robot model's mass, degrees of freedom and joint table.
    Info {
        /// URDF file (default: wbumi's G1).
        #[arg(long)]
        urdf: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Stand the G1 in its default pose under PD control and report stability.
    Stand {
        /// Simulated seconds.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        #[command(flatten)]
        physics: PhysicsArgs,
    },
    /// PD-track a motion clip in physics from its first frame.
    Replay {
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
    },
    /// Run one closed-loop rollout of a scenario with a variant (bit-identical to the bench's
    /// rollout of the same seed) and print its result; optionally record it.
    Rollout {
        /// Scenario name (in scenarios/) or TOML file.
        #[arg(long)]
        scenario: String,
        /// Variant: ik or direct-ee.
        #[arg(long, default_value = "ik")]
        variant: String,
        /// Rollout index in its bench cell (the seed is derived from it and --seed).
        #[arg(long, default_value_t = 0)]
        index: usize,
        /// Suite seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Physics preset.
        #[arg(long, default_value = "fast")]
        physics: String,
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
    },
    /// Run a benchmark suite (trackers x scenarios x variants x rollouts) and write results/<suite>/.
    Bench(cli::bench::BenchArgs),
    /// Compare two bench summaries (summary.json, or their folders): per-cell deltas, regressions flagged.
    Compare(cli::bench::CompareArgs),
    /// The paper's offline table: autoregressive generation on held-out categories.
    Offline {
        /// Clip folders (the split is recomputed by category as in training).
        #[arg(long, required = true, num_args = 1..)]
        data: Vec<PathBuf>,
        /// Split: test, val or train.
        #[arg(long, default_value = "test")]
        split: String,
        /// Frame rate of CSV clips.
        #[arg(long, default_value_t = 60.0)]
        csv_fps: f64,
        /// Checkpoint folder (default: models/generator/small).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// At most this many clips (spread over the split).
        #[arg(long, default_value_t = 40)]
        max_clips: usize,
        /// At most this many seconds of each clip.
        #[arg(long, default_value_t = 12.0)]
        max_seconds: f64,
        /// Also write REPORT.md and offline.json to this folder.
        #[arg(long)]
        out: Option<PathBuf>,
        /// FID encoder folder (default: models/fid).
        #[arg(long)]
        fid_encoder: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// FID between two motion sets (clip files or folders, csv / npz) under the frozen encoder.
    Fid {
        /// First set.
        a: PathBuf,
        /// Second set.
        b: PathBuf,
        /// Frame rate of CSV clips (g1_moves: 60).
        #[arg(long, default_value_t = 60.0)]
        csv_fps: f64,
        /// Encoder folder (default: models/fid).
        #[arg(long)]
        encoder: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Replan latency of the WB-UMI generator (2 primitives x 8 Euler steps) per config.
    BenchGenerator {
        /// Calls per configuration.
        #[arg(long, default_value_t = 10)]
        calls: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Training: `wbumi train generator` trains the WB-UMI flow-matching DiT.
    Train {
        #[command(subcommand)]
        command: TrainCmd,
    },
    /// Datasets: `wbumi data synth` writes labelled whole-body motion from the IK.
    Data {
        #[command(subcommand)]
        command: DataCmd,
    },
    /// Track real clips' hand, sole and pelvis poses with the IK; time per iteration, accuracy.
    BenchIk {
        /// Clips (csv / npz); default: the holosoma and a few g1_moves clips in ../shared.
        #[arg(long)]
        motion: Vec<PathBuf>,
        /// Frame rate for CSV clips (g1_moves: 60).
        #[arg(long, default_value_t = 60.0)]
        fps: f64,
        /// Frames per clip at most (after resampling to 30 Hz).
        #[arg(long, default_value_t = 300)]
        frames: usize,
        /// Print JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// Replay every clip of the given files or folders with each tracker; fall-rate table.
    BenchTrackers {
        /// Clip files or folders (searched recursively for .csv and .npz).
        #[arg(long, required = true)]
        motion: Vec<PathBuf>,
        /// Frame rate for CSV clips (g1_moves: 60).
        #[arg(long, default_value_t = 60.0)]
        fps: f64,
        /// Trackers to compare.
        #[arg(long, value_enum, num_args = 1.., default_values_t = vec![TrackerKind::Pd, TrackerKind::Balance])]
        trackers: Vec<TrackerKind>,
        /// Limit the simulated seconds per clip.
        #[arg(long)]
        seconds: Option<f64>,
        /// Play every clip at this fraction of its speed (0.5: half speed, accelerations a
        /// quarter; `--seconds` counts played time): a fall that stays at the same point of
        /// the motion is not about its dynamics.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Physics preset.
        #[arg(long, default_value = "accurate")]
        physics: String,
        /// Gains of the balance tracker (a TOML file of `BalanceGains` fields; the ones it
        /// leaves out keep their defaults).
        #[arg(long)]
        balance_gains: Option<PathBuf>,
        /// Print JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// What each clip's reference asks of the ground (inverse dynamics on the reference, no
    /// physics): when it first needs a pull, a push outside its down soles, a push with no
    /// sole down, or more friction than there is. A tracker that follows it there falls.
    CheckReferences {
        /// Clip files or folders (searched recursively for .csv and .npz).
        #[arg(long, required = true)]
        motion: Vec<PathBuf>,
        /// Frame rate for CSV clips (g1_moves: 60).
        #[arg(long, default_value_t = 60.0)]
        fps: f64,
        /// Limit the seconds examined per clip.
        #[arg(long)]
        seconds: Option<f64>,
        /// Examine every clip played at this fraction of its speed (as `bench-trackers
        /// --speed`).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Print JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// Run a pretrained G1 policy (holosoma ONNX) in rapier: walk at a velocity command, or
    /// track the clip a tracking file embeds.
    Policy {
        #[command(subcommand)]
        cmd: cli::policy::PolicyCmd,
    },
    /// The sim-to-sim bench of the vendored policies: walks at six commands and the dance,
    /// in rapier and (with --mujoco SCENE) MuJoCo, side by side.
    BenchPolicies(cli::policy::BenchPoliciesArgs),
    /// Time the physics of the standing G1 for every preset (and MuJoCo, if available).
    BenchPhysics {
        /// Simulated seconds per configuration.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// MuJoCo scene for the reference timing (needs python3 with `mujoco`).
        #[arg(long)]
        mujoco_scene: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum TrainCmd {
    /// Train the FID motion encoder (a temporal convolutional autoencoder) on real clips,
    /// leaving out the categories of the generator's validation and test splits.
    Encoder {
        /// Real clip folders or files (csv / npz).
        #[arg(long, required = true, num_args = 1..)]
        data: Vec<PathBuf>,
        /// Frame rate of CSV clips (g1_moves: 60).
        #[arg(long, default_value_t = 60.0)]
        csv_fps: f64,
        /// The generator manifest whose val / test categories are left out (default: the
        /// shipped generator's).
        #[arg(long)]
        splits_from: Option<PathBuf>,
        /// Use every category (no held-out split).
        #[arg(long)]
        all_categories: bool,
        /// Optimizer steps.
        #[arg(long, default_value_t = 3000)]
        steps: usize,
        /// Windows per batch.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Peak learning rate.
        #[arg(long, default_value_t = 1e-3)]
        lr: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Train the generator on clips (npz / csv) under the given folders; the split is by action
    /// category (npz `category`, else the first folder under the --data root).
    Generator {
        /// Clip folders or files.
        #[arg(long, required = true, num_args = 1..)]
        data: Vec<PathBuf>,
        /// Frame rate of CSV clips (g1_moves: 60).
        #[arg(long, default_value_t = 60.0)]
        csv_fps: f64,
        /// Model size: small or paper.
        #[arg(long, default_value = "small")]
        config: String,
        /// Optimizer steps.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// Windows per batch.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Peak learning rate.
        #[arg(long, default_value_t = 5.66e-4)]
        lr: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Window stride (frames).
        #[arg(long, default_value_t = 8)]
        stride: usize,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Continue from the checkpoint in --out.
        #[arg(long)]
        resume: bool,
        /// Weight of the FK-based losses (L_EE, FK L_coord, l_root, L_skate); 0: off.
        #[arg(long, default_value_t = 1.0)]
        fk_weight: f64,
        /// Train without the oracle root / feet inputs (EE condition only).
        #[arg(long)]
        no_oracle: bool,
        /// Weight of the second-difference (acceleration) term of L_coord.
        #[arg(long, default_value_t = 1.0)]
        accel_weight: f64,
        /// Largest share of a batch trained as primitive pairs whose second history the
        /// model generated (ramped up from 0 over the run); 0: ground-truth histories only.
        #[arg(long, default_value_t = 0.0)]
        pair_share: f64,
        /// Start from this checkpoint's weights and standardization (fine-tuning: a fresh
        /// schedule of --steps steps; its loss log is continued).
        #[arg(long)]
        init: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum DataCmd {
    /// Synthesize labelled G1 motion (npz clips) by running the IK on randomized programs.
    Synth {
        /// Hours of motion.
        #[arg(long)]
        hours: f64,
        /// Seed (same seed, same clips).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// The IK's pelvis orientation weight against the CoM's 10 (default 0.1: walks roll
        /// the pelvis 0.28-0.34 rad; 10 keeps it upright, at most 0.12 rad, like a real walk).
        #[arg(long)]
        pelvis_orientation_weight: Option<f64>,
    },
}

fn collect_clips(p: &std::path::Path, out: &mut Vec<PathBuf>) -> Result<()> {
    if p.is_dir() {
        for e in std::fs::read_dir(p).with_context(|| format!("reading {}", p.display()))? {
            collect_clips(&e?.path(), out)?;
        }
    } else if matches!(p.extension().and_then(|e| e.to_str()), Some("csv" | "npz")) {
        out.push(p.to_path_buf());
    }
    Ok(())
}

/// A `--speed` factor must be a positive, finite fraction.
fn check_speed(speed: f64) -> Result<()> {
    if speed > 0.0 && speed.is_finite() {
        Ok(())
    } else {
        bail!("--speed must be positive and finite, got {speed}")
    }
}

/// Reads a clip for a command that goes over many (`fps` for files that do not store it),
/// played at `speed`; a clip that cannot be read is reported and skipped.
fn read_clip_at_speed(file: &Path, fps: f64, speed: f64) -> Option<wbumi::motion::Motion> {
    match read_motion(file, Some(fps)) {
        Ok(mut clip) => {
            clip.fps *= speed;
            Some(clip)
        }
        Err(e) => {
            eprintln!("skipped {}: {e}", file.display());
            None
        }
    }
}

/// A time in seconds with two decimals, or `-` for none.
fn seconds_or_dash(t: Option<f64>) -> String {
    t.map(|t| format!("{t:.2}")).unwrap_or_else(|| "-".into())
}

fn print_episode(what: &str, s: &EpisodeSummary, json: bool) -> Result<()> {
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

fn main() -> Result<()> {
    // Die quietly on a closed pipe (`wbumi info | head`) like other command-line tools,
    // instead of Rust's default of panicking in println!.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    match cli.command {
        Cmd::Policy { cmd } => cli::policy::policy(cmd)?,
        Cmd::BenchPolicies(args) => cli::policy::bench_policies(args)?,
        Cmd::Info { urdf, json } => {
            let model = match urdf {
                Some(p) => RobotModel::from_urdf_file(&p)?,
                None => cli::load_default()?.0,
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
                        d,
                        s.name,
                        s.limits.lower,
                        s.limits.upper,
                        s.limits.effort,
                        s.limits.velocity
                    );
                }
                if !model.warnings.is_empty() {
                    println!("  {} warnings (meshes are ignored)", model.warnings.len());
                }
            }
        }
        Cmd::Stand { seconds, physics } => {
            let (model, table) = cli::load_default()?;
            let cfg = physics.config()?;
            let mut tracker = physics.tracker(&model, &table)?;
            let opts = EpisodeOptions {
                seconds,
                ..Default::default()
            };
            let s = episode::stand(&model, &table, &cfg, tracker.as_mut(), &opts)?;
            print_episode("stand", &s, physics.json)?;
        }
        Cmd::Replay {
            motion,
            fps,
            seconds,
            mcap,
            rerun,
            physics,
        } => {
            let (model, table) = cli::load_default()?;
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
        }
        Cmd::Rollout {
            scenario,
            variant,
            index,
            seed,
            physics,
            tracker,
            balance_gains,
            mcap,
            rerun,
            rerun_spawn,
            json,
        } => {
            if balance_gains.is_some() && !tracker.uses_balance_gains() {
                bail!("--balance-gains: the gains of the balance and tsid trackers, but --tracker is neither");
            }
            let gains = balance_gains
                .as_deref()
                .map(|p| cli::read_balance_gains(p))
                .transpose()?;
            let (model, table) = cli::load_default()?;
            let scenario = wbumi::scenario::find_scenario(&scenario)?;
            let variant = wbumi::deploy::Variant::named(&variant)?;
            let sim = SimConfig::preset(&physics)
                .with_context(|| format!("--physics: unknown preset \"{physics}\""))?;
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
                control_hz: 50.0,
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
        }
        Cmd::Bench(args) => cli::bench::bench(args)?,
        Cmd::Compare(args) => cli::bench::compare(args)?,
        Cmd::Train {
            command:
                TrainCmd::Encoder {
                    data,
                    csv_fps,
                    splits_from,
                    all_categories,
                    steps,
                    batch,
                    lr,
                    seed,
                    out,
                },
        } => {
            use wbumi::generator::wbumi::data as wd;
            let held: std::collections::BTreeSet<String> = if all_categories {
                Default::default()
            } else {
                let m = splits_from.unwrap_or_else(|| {
                    wbumi::generator::wbumi::default_checkpoint_dir().join("manifest.json")
                });
                let v: serde_json::Value = wbumi::generator::wbumi::train::read_json(&m)?;
                v["splits"]
                    .as_object()
                    .with_context(|| format!("{}: no splits", m.display()))?
                    .iter()
                    .filter(|(_, s)| s.as_str() != Some("train"))
                    .map(|(c, _)| c.clone())
                    .collect()
            };
            let mut clips = Vec::new();
            let mut used = std::collections::BTreeMap::<String, usize>::new();
            for c in wd::load_labelled_clips(&data, csv_fps, &mut |f, e| {
                eprintln!("skipping {}: {e}", f.display())
            }) {
                if held.contains(&c.category) {
                    continue;
                }
                *used.entry(c.category.clone()).or_default() += 1;
                clips.push(
                    (0..c.motion.len())
                        .map(|k| c.motion.frame(k))
                        .collect::<Vec<_>>(),
                );
            }
            eprintln!(
                "encoder: {} clips, categories {used:?}; held out {held:?}",
                clips.len()
            );
            let opts = wbumi::fid::EncoderTrainOptions {
                steps,
                batch,
                lr,
                seed,
                ..Default::default()
            };
            let bar = indicatif::ProgressBar::new(steps as u64);
            let clock = std::time::Instant::now();
            let enc = wbumi::fid::train_encoder(&clips, &opts, &out, &mut |r| {
                bar.set_position(r.step as u64 + 1);
                if !std::io::IsTerminal::is_terminal(&std::io::stderr()) && r.step % 500 == 0 {
                    eprintln!("step {} loss {:.4} val {:?}", r.step, r.loss, r.val_loss);
                }
            })?;
            bar.finish_and_clear();
            let man = serde_json::json!({"categories": used, "held_out": held, "clips": clips.len(), "data": data.iter().map(|d| d.display().to_string()).collect::<Vec<_>>()});
            wbumi::motion::write_atomic(
                &out.join("manifest.json"),
                &serde_json::to_vec_pretty(&man)?,
            )?;
            println!(
                "trained the FID encoder on {} windows of {} clips for {} steps in {:.0} s: loss {:.4}, held-out {:?}; wrote {}",
                enc.checkpoint.train_windows, enc.checkpoint.train_clips, steps, clock.elapsed().as_secs_f64(), enc.checkpoint.final_loss, enc.checkpoint.final_val_loss, out.display()
            );
        }
        Cmd::Fid {
            a,
            b,
            csv_fps,
            encoder,
            json,
        } => {
            use wbumi::generator::wbumi::data as wd;
            let dir = encoder.unwrap_or_else(wbumi::fid::default_encoder_dir);
            let enc = wbumi::fid::MotionEncoder::load(&dir)?;
            let load = |p: &PathBuf| -> anyhow::Result<Vec<Vec<wbumi::robot::Configuration>>> {
                let mut bad = Vec::new();
                let clips: Vec<_> =
                    wd::load_labelled_clips(std::slice::from_ref(p), csv_fps, &mut |f, e| {
                        bad.push(format!("{}: {e}", f.display()))
                    })
                    .into_iter()
                    .map(|c| (0..c.motion.len()).map(|k| c.motion.frame(k)).collect())
                    .collect();
                for b in &bad {
                    eprintln!("skipping {b}");
                }
                if clips.is_empty() {
                    bail!("{}: no readable clips", p.display());
                }
                Ok(clips)
            };
            let (ca, cb) = (load(&a)?, load(&b)?);
            let (ea, sa) = enc.set_embeddings(&ca)?;
            let (eb, sb) = enc.set_embeddings(&cb)?;
            let f = wbumi::fid::fid(&ea, &eb)?;
            if json {
                println!(
                    "{}",
                    serde_json::json!({"a": a.display().to_string(), "b": b.display().to_string(), "clips_a": ea.len(), "clips_b": eb.len(), "too_short_a": sa, "too_short_b": sb, "fid": f, "encoder": dir.display().to_string()})
                );
            } else {
                println!("FID {f:.4} ({} clips of {} vs {} clips of {}; {} + {} clips shorter than the 64-frame window left out)", ea.len(), a.display(), eb.len(), b.display(), sa, sb);
            }
        }
        Cmd::Train {
            command:
                TrainCmd::Generator {
                    data,
                    csv_fps,
                    config,
                    steps,
                    batch,
                    lr,
                    seed,
                    stride,
                    out,
                    resume,
                    fk_weight,
                    no_oracle,
                    accel_weight,
                    pair_share,
                    init,
                },
        } => {
            use wbumi::generator::wbumi::{data as wd, model::DitConfig, train as wt};
            let (model, _) = cli::load_default()?;
            let mut config = DitConfig::named(&config)
                .with_context(|| format!("--config: unknown \"{config}\" (small, paper)"))?;
            config.oracle = !no_oracle;
            let mut windows: Vec<(wd::Window, String)> = Vec::new();
            let mut manifest = Vec::new();
            let clips = wd::load_labelled_clips(&data, csv_fps, &mut |f, e| {
                eprintln!("skipping {}: {e}", f.display())
            });
            for c in &clips {
                let w = wd::clip_windows(&model, &c.motion, &c.category, stride);
                manifest.push(serde_json::json!({"file": c.file.display().to_string(), "category": c.category, "frames_30hz": c.motion.len(), "windows": w.len()}));
                windows.extend(w.into_iter().map(|w| (w, c.category.clone())));
            }
            let cats: Vec<String> = windows.iter().map(|(_, c)| c.clone()).collect();
            let splits = wd::category_splits(&cats);
            let pick = |s: &str| -> Vec<wd::Window> {
                windows
                    .iter()
                    .filter(|(_, c)| splits[c] == s)
                    .map(|(w, _)| w.clone())
                    .collect()
            };
            let (train, val, test) = (pick("train"), pick("val"), pick("test"));
            eprintln!(
                "{} windows: train {}, val {}, test {}; splits {:?}",
                windows.len(),
                train.len(),
                val.len(),
                test.len(),
                splits
            );
            std::fs::create_dir_all(&out)?;
            let man = serde_json::json!({"clips": manifest, "splits": splits, "windows": {"train": train.len(), "val": val.len(), "test": test.len()}, "stride": stride});
            wbumi::motion::write_atomic(
                &out.join("manifest.json"),
                &serde_json::to_vec_pretty(&man)?,
            )?;
            // primitive pairs from the training categories' clips only
            let pairs = (pair_share > 0.0).then(|| {
                let train_clips: Vec<&wbumi::motion::Motion> = clips
                    .iter()
                    .filter(|c| splits.get(&c.category).copied() == Some("train"))
                    .map(|c| &c.motion)
                    .collect();
                wd::PairData::new(&model, &train_clips, stride)
            });
            if let Some(p) = &pairs {
                eprintln!(
                    "{} primitive pairs for the generated-history windows",
                    p.len()
                );
            }
            let init_steps = match &init {
                Some(dir) => {
                    let c: wt::Checkpoint = wt::read_json(&dir.join("config.json"))?;
                    c.options.init_steps + c.steps_done
                }
                None => 0,
            };
            let opts = wt::TrainOptions {
                config,
                steps,
                batch,
                lr,
                seed,
                fk_weight,
                oracle_probs: if no_oracle { [0.0, 0.0] } else { [0.2, 0.2] },
                accel_weight,
                pair_share,
                init_from: init.as_ref().map(|d| d.display().to_string()),
                ..Default::default()
            };
            let set = wt::TrainSet {
                train: &train,
                val: &val,
                pairs: pairs.as_ref(),
            };
            let bar = indicatif::ProgressBar::new(steps as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} step {pos}/{len}, {elapsed} elapsed, ETA {eta} {msg}",
                )
                .expect("template"),
            );
            let clock = std::time::Instant::now();
            let c = wt::train(&model, &set, &opts, &out, resume, &mut |r| {
                bar.set_position((r.step + 1).saturating_sub(init_steps) as u64);
                bar.set_message(format!(
                    "loss {:.4} fm {:.4} val {}",
                    r.total,
                    r.fm,
                    r.val_fm.map_or("-".into(), |v| format!("{v:.4}"))
                ));
                if !std::io::IsTerminal::is_terminal(&std::io::stderr()) && r.step % 250 == 0 {
                    eprintln!(
                        "step {} loss {:.4} fm {:.4} state {:.4} coord {:.4} ee {:.4} skate {:.4} val_fm {:?} pairs {} ({:.0} s)",
                        r.step,
                        r.total,
                        r.fm,
                        r.state,
                        r.coord,
                        r.ee,
                        r.skate,
                        r.val_fm,
                        r.pairs,
                        clock.elapsed().as_secs_f64()
                    );
                }
            })?;
            bar.finish_and_clear();
            println!(
                "trained {} ({} parameters) for {} steps in {:.0} s: train L_FM {:.4}, val L_FM {:?}; wrote {}",
                c.options.config.name, c.parameters, c.steps_done, clock.elapsed().as_secs_f64(), c.final_train_fm, c.final_val_fm, out.display()
            );
        }
        Cmd::Offline {
            data,
            split,
            csv_fps,
            checkpoint,
            max_clips,
            max_seconds,
            out,
            fid_encoder,
            json,
        } => {
            use wbumi::generator::wbumi::{data as wd, offline, WbumiGenerator};
            let (model, _) = cli::load_default()?;
            let dir = checkpoint.unwrap_or_else(wbumi::generator::wbumi::default_checkpoint_dir);
            let clips: Vec<(String, wbumi::motion::Motion)> =
                wd::load_labelled_clips(&data, csv_fps, &mut |_, _| {})
                    .into_iter()
                    .map(|c| (c.category, c.motion))
                    .collect();
            // the split the checkpoint was trained with (its manifest), so that held-out
            // categories stay held out whatever clips are given
            let manifest: serde_json::Value =
                wbumi::generator::wbumi::train::read_json(&dir.join("manifest.json"))?;
            let splits: std::collections::BTreeMap<String, String> = manifest["splits"]
                .as_object()
                .context("manifest.json has no splits")?
                .iter()
                .map(|(k, v)| (k.clone(), v.as_str().unwrap_or("").to_string()))
                .collect();
            let unknown: std::collections::BTreeSet<&str> = clips
                .iter()
                .filter(|(c, _)| !splits.contains_key(c))
                .map(|(c, _)| c.as_str())
                .collect();
            if !unknown.is_empty() {
                eprintln!("offline: categories the checkpoint was not trained with are left out: {unknown:?}");
            }
            let chosen: Vec<&wbumi::motion::Motion> = clips
                .iter()
                .filter(|(c, _)| splits.get(c).is_some_and(|s| *s == split))
                .map(|(_, m)| m)
                .collect();
            let step = (chosen.len() as f64 / max_clips.max(1) as f64).max(1.0);
            let mut kin = Vec::new();
            let mut i = 0.0;
            while (i as usize) < chosen.len() && kin.len() < max_clips {
                let m = chosen[i as usize];
                let n = ((max_seconds * m.fps) as usize).min(m.len());
                let mut cut = m.clone();
                cut.root_pos.truncate(n);
                cut.root_quat.truncate(n);
                cut.joint_pos.truncate(n);
                if let Some(k) = wd::clip_kinematics(&model, &cut) {
                    kin.push(k);
                }
                i += step;
            }
            let held: Vec<&str> = splits
                .iter()
                .filter(|(_, s)| **s == split)
                .map(|(c, _)| c.as_str())
                .collect();
            eprintln!("offline: {} clips of the {split} split (categories {:?}), up to {max_seconds} s each", kin.len(), held);
            let mut rows = Vec::new();
            use wbumi::generator::wbumi::data::OracleMode;
            let encoder = match wbumi::fid::MotionEncoder::load(
                &fid_encoder
                    .clone()
                    .unwrap_or_else(wbumi::fid::default_encoder_dir),
            ) {
                Ok(e) => Some(e),
                Err(e) => {
                    eprintln!("offline: no FID ({e})");
                    None
                }
            };
            for (cond, la, mode) in [
                ("w/o look-ahead", false, OracleMode::None),
                ("full", true, OracleMode::None),
                ("EE+root (oracle)", true, OracleMode::Root),
                ("EE+root+feet (oracle)", true, OracleMode::RootFeet),
            ] {
                let g = WbumiGenerator::load(&dir, &model, la)?;
                if mode != OracleMode::None && !g.has_oracle_inputs() {
                    eprintln!("  {cond}: the checkpoint has no oracle inputs; left out");
                    continue;
                }
                let clock = std::time::Instant::now();
                let r = offline::evaluate(
                    &model,
                    &g,
                    &kin,
                    cond,
                    mode,
                    encoder.as_ref(),
                    wbumi::generator::FPS,
                );
                eprintln!(
                    "  {cond}: {} clips in {:.1} s",
                    r.clips,
                    clock.elapsed().as_secs_f64()
                );
                rows.push(r);
            }
            let reference = offline::reference_foot_velocity(&model, &kin, wbumi::generator::FPS);
            let doc = serde_json::json!({"split": split, "categories": held, "clips": kin.len(), "max_seconds": max_seconds, "checkpoint": dir.display().to_string(), "rows": rows, "reference_foot_vel_m_s": reference});
            let table = offline::report_markdown(&rows, reference);
            if let Some(o) = &out {
                let md = format!(
                    "# wbumi offline: split `{split}` (categories {held:?})\n\nAutoregressive generation (each primitive's history is the previous generation) from each clip's first H = 8 frames, conditioned on the clip's own hands; {} clips, up to {max_seconds} s each; checkpoint `{}`. EE, joint and foot figures as the paper's Table `tab:offline`; FID of the generated clips against the clips themselves under the frozen encoder `models/fid` (trained on real motion of the training split only).\n\n{table}",
                    kin.len(),
                    dir.display()
                );
                wbumi::motion::write_atomic(&o.join("REPORT.md"), md.as_bytes())?;
                wbumi::motion::write_atomic(
                    &o.join("offline.json"),
                    serde_json::to_string_pretty(&doc)?.as_bytes(),
                )?;
            }
            if json {
                println!("{doc}");
            } else {
                print!("{table}");
            }
        }
        Cmd::BenchGenerator { calls, json } => {
            use wbumi::bench::generator::{generator_latency, matmul_gflops};
            use wbumi::generator::wbumi::model::DitConfig;
            let (model, table) = cli::load_default()?;
            let stand = wbumi::robot::standing::standing_configuration(&model, &table);
            let shipped = wbumi::generator::wbumi::default_checkpoint_dir();
            let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
            let mut rows = Vec::new();
            for cfg in [DitConfig::small(), DitConfig::paper()] {
                // the paper config is timed with fresh weights (latency does not depend on them)
                let tmp = std::env::temp_dir().join(format!(
                    "wbumi-bench-gen-{}-{}",
                    cfg.name,
                    std::process::id()
                ));
                let dir = if cfg.name == "small" && shipped.join("config.json").exists() {
                    shipped.clone()
                } else {
                    wbumi::generator::wbumi::train::write_untrained(&cfg, &tmp)?;
                    tmp.clone()
                };
                let row = generator_latency(&model, &stand, &dir, calls);
                std::fs::remove_dir_all(&tmp).ok();
                let row = row?;
                if !json {
                    println!(
                        "{:5}: {} blocks, width {}, {} heads, {:.2} M parameters: replan (2 primitives x 8 Euler steps) median {:.1} ms, min {:.1} ms over {calls} calls; {:.2} GFLOP per replan, {:.1} GFLOP/s ({threads} threads; paper: 104 ms on an RTX 4090)",
                        row.config, row.depth, row.width, row.heads, row.parameters as f64 / 1e6,
                        row.median_ms, row.min_ms, row.flops / 1e9, row.gflops
                    );
                }
                rows.push(row);
            }
            // what the machine's f32 matrix products reach: at the paper model's MLP shape
            // (40 tokens) and at a large shape
            let at_model = matmul_gflops(40, 384, 1536, 50)?;
            let large = matmul_gflops(1024, 1024, 1024, 5)?;
            let need = rows
                .iter()
                .find(|r| r.config == "paper")
                .map_or(0.0, |r| r.flops / 0.104 / 1e9);
            if json {
                println!(
                    "{}",
                    serde_json::json!({"configs": rows, "threads": threads,
                        "matmul_gflops_40x384x1536": at_model, "matmul_gflops_1024": large,
                        "paper_config_gflops_needed_for_104_ms": need})
                );
            } else {
                println!(
                    "f32 matrix products on this machine: {at_model:.1} GFLOP/s at 40x384 x 384x1536, {large:.1} GFLOP/s at 1024^3; the paper config needs {need:.0} GFLOP/s to replan in 104 ms"
                );
            }
        }
        Cmd::Data {
            command:
                DataCmd::Synth {
                    hours,
                    seed,
                    out,
                    pelvis_orientation_weight,
                },
        } => {
            let (model, table) = cli::load_default()?;
            let mut synth = wbumi::generator::synth::Synthesizer::new(&model, &table)?;
            if let Some(w) = pelvis_orientation_weight {
                synth.set_pelvis_orientation_weight(w)?;
            }
            let opts = wbumi::generator::synth::SynthOptions { hours, seed };
            let mut last_print = 0.0;
            let report = synth.run(&opts, &out, |r| {
                if r.wall_s - last_print > 2.0 {
                    last_print = r.wall_s;
                    eprintln!(
                        "  {} clips, {:.1} min of motion, {:.1} s",
                        r.clips,
                        r.motion_s / 60.0,
                        r.wall_s
                    );
                }
            })?;
            // read every clip back through the motion module
            for f in &report.files {
                wbumi::motion::npz::read(f)
                    .with_context(|| format!("reading back {}", f.display()))?;
            }
            println!(
                "wrote {} clips ({} frames, {:.2} h of motion at 30 Hz) to {} in {:.1} s: {:.0} frames/s, {:.1} h of motion per CPU minute; all read back",
                report.clips, report.frames, report.motion_s / 3600.0, out.display(), report.wall_s,
                report.frames as f64 / report.wall_s, report.motion_s / 3600.0 / (report.wall_s / 60.0)
            );
            println!("category histogram:");
            let most = report.histogram.values().copied().max().unwrap_or(1);
            for (c, n) in &report.histogram {
                println!("  {c:<16} {n:>5} {}", "#".repeat((40 * n).div_ceil(most)));
            }
        }
        Cmd::CheckReferences {
            motion,
            fps,
            seconds,
            speed,
            json,
        } => {
            check_speed(speed)?;
            use rayon::prelude::*;
            let (model, table) = cli::load_default()?;
            let mut files = Vec::new();
            for p in motion {
                collect_clips(&p, &mut files)?;
            }
            files.sort();
            let opts = DemandOptions::default();
            let rows: Vec<_> = files
                .par_iter()
                .filter_map(|f| {
                    let clip = read_clip_at_speed(f, fps, speed)?;
                    let demand = episode::replay_reference_demand(
                        &model,
                        &clip,
                        seconds.unwrap_or(f64::INFINITY),
                        &opts,
                    );
                    Some((clip.name.clone(), demand))
                })
                .collect();
            if !json {
                println!(
                    "{:<34} {:>7} {:>9} {:<12} {:>8} {:>7} {:>7} {:>7} {:>8} {:>8} {:>7} {:>8}",
                    "clip",
                    "of s",
                    "first s",
                    "why",
                    "no sole",
                    "pull",
                    "zmp out",
                    "slide",
                    "zmp max",
                    "spin at",
                    "spin",
                    "spin max"
                );
            }
            let mut infeasible = 0;
            for (name, d) in &rows {
                infeasible += d.first_infeasible_s.is_some() as usize;
                if json {
                    println!("{}", serde_json::json!({"clip": name, "demand": d}));
                    continue;
                }
                let why = d
                    .first_reason
                    .map(|r| serde_json::to_value(r).unwrap_or_default())
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_else(|| "-".into());
                println!(
                    "{:<34} {:>7.2} {:>9} {:<12} {:>8.2} {:>7.2} {:>7.2} {:>7.2} {:>8.3} {:>8} {:>7.2} {:>8.3}",
                    name.chars().take(34).collect::<String>(),
                    d.seconds,
                    seconds_or_dash(d.first_infeasible_s),
                    why,
                    d.no_support_s,
                    d.pull_s,
                    d.zmp_outside_s,
                    d.slide_s,
                    d.zmp_outside_max_m,
                    seconds_or_dash(d.first_spin_s),
                    d.spin_s,
                    d.spin_offset_max_m
                );
            }
            if !json {
                // the cost of the dynamics underneath, on the standing G1 (single thread)
                let stand = robot::standing::standing_configuration(&model, &table);
                let nv = model.nv();
                let v: Vec<f64> = (0..nv).map(|k| (k as f64 * 0.9).cos()).collect();
                let g = nalgebra::Vector3::new(0.0, 0.0, -9.81);
                let time_us = |f: &dyn Fn() -> f64| {
                    let n = 2000;
                    let start = std::time::Instant::now();
                    let mut sink = 0.0;
                    for _ in 0..n {
                        sink += f();
                    }
                    std::hint::black_box(sink);
                    start.elapsed().as_secs_f64() * 1e6 / n as f64
                };
                let rnea = time_us(&|| model.inverse_dynamics(&stand, &v, &v, &g)[0]);
                let mass = time_us(&|| model.mass_matrix(&stand)[(0, 0)]);
                println!(
                    "inverse dynamics (RNEA) {rnea:.1} us, mass matrix {mass:.1} us per call \
                     (G1, one thread)"
                );
                println!(
                    "{} of {} clips ask the ground for what it cannot give for {} s or more \
                     (times in seconds; zmp max in m outside the down soles)",
                    infeasible,
                    rows.len(),
                    opts.min_duration_s
                );
            }
        }
        Cmd::BenchTrackers {
            motion,
            fps,
            trackers,
            seconds,
            speed,
            physics,
            balance_gains,
            json,
        } => {
            use rayon::prelude::*;
            check_speed(speed)?;
            let (model, table) = cli::load_default()?;
            let cfg = SimConfig::preset(&physics)
                .with_context(|| format!("--physics: unknown preset \"{physics}\""))?;
            let gains = match &balance_gains {
                Some(path) => cli::read_balance_gains(path)?,
                None => BalanceGains::default(),
            };
            let mut files = Vec::new();
            for p in motion {
                collect_clips(&p, &mut files)?;
            }
            files.sort();
            // clips run in parallel (each on its own; the output keeps the file order)
            // (tracker index, clip name, seconds of clip, summary) per tracker of one clip, and
            // when the clip's reference first asks the ground for what it cannot give
            type ClipRuns = (Vec<(usize, String, f64, EpisodeSummary)>, Option<f64>);
            let rows: Vec<Result<ClipRuns>> = files
                .par_iter()
                .map(|f| {
                    let Some(clip) = read_clip_at_speed(f, fps, speed) else {
                        return Ok((Vec::new(), None));
                    };
                    let opts = EpisodeOptions {
                        seconds: seconds.unwrap_or(f64::INFINITY),
                        ..Default::default()
                    };
                    let mut out = Vec::new();
                    for (ti, kind) in trackers.iter().enumerate() {
                        let mut tracker = make_tracker_with_gains(
                            *kind,
                            &model,
                            &table,
                            GravityFeedForward::Stance,
                            0.02,
                            &gains,
                        )?;
                        let (s, _) =
                            episode::replay(&model, &table, &cfg, tracker.as_mut(), &clip, &opts)?;
                        out.push((ti, clip.name.clone(), clip.duration().min(opts.seconds), s));
                    }
                    let demand = episode::replay_reference_demand(
                        &model,
                        &clip,
                        opts.seconds,
                        &DemandOptions::default(),
                    );
                    Ok((out, demand.first_infeasible_s))
                })
                .collect();
            let mut falls = vec![0usize; trackers.len()];
            let mut ran = vec![0usize; trackers.len()];
            let mut us_per_tick = vec![0.0f64; trackers.len()];
            let mut played = vec![0.0f64; trackers.len()];
            let mut total = vec![0.0f64; trackers.len()];
            // falls that came after the reference first asked for what the ground cannot
            // give, and by how long
            let mut after_infeasible = vec![Vec::new(); trackers.len()];
            if !json {
                println!(
                    "{:<34} {:<8} {:>6} {:>8} {:>8} {:>8} {:>9} {:>8} {:>8} {:>8}",
                    "clip",
                    "tracker",
                    "fell",
                    "at s",
                    "of s",
                    "ref bad",
                    "MPJPE cm",
                    "q RMS",
                    "tau/eff",
                    "us/tick"
                );
            }
            for row in rows {
                let (runs, infeasible_at) = row?;
                for (ti, name, duration, s) in runs {
                    ran[ti] += 1;
                    falls[ti] += s.fell as usize;
                    us_per_tick[ti] += s.tracker_us_per_tick;
                    total[ti] += duration;
                    played[ti] += s.fall_time_s.unwrap_or(duration).min(duration);
                    if let (Some(fall), Some(bad)) = (s.fall_time_s, infeasible_at) {
                        if bad < fall {
                            after_infeasible[ti].push(fall - bad);
                        }
                    }
                    if json {
                        println!(
                            "{}",
                            serde_json::json!({
                                "clip": name,
                                "summary": s,
                                "reference_first_infeasible_s": infeasible_at,
                            })
                        );
                    } else {
                        println!(
                            "{:<34} {:<8} {:>6} {:>8} {:>8.2} {:>8} {:>9.2} {:>8.3} {:>8.3} {:>8.0}",
                            name.chars().take(34).collect::<String>(),
                            s.tracker,
                            s.fell,
                            seconds_or_dash(s.fall_time_s),
                            duration,
                            seconds_or_dash(infeasible_at),
                            s.mpjpe_root_relative_cm,
                            s.joint_rms_rad,
                            s.mean_torque_ratio,
                            s.tracker_us_per_tick
                        );
                    }
                }
            }
            if !json {
                println!(
                    "fall rate over {} clips ({} physics):",
                    files.len(),
                    cfg.name
                );
                for (ti, kind) in trackers.iter().enumerate() {
                    println!(
                        "  {:<8} {}/{} fell ({:.0}%), {:.0}% of clip time played, {:.0} us per control tick",
                        format!("{kind:?}").to_lowercase(),
                        falls[ti],
                        ran[ti],
                        100.0 * falls[ti] as f64 / ran[ti].max(1) as f64,
                        100.0 * played[ti] / total[ti].max(1e-9),
                        us_per_tick[ti] / ran[ti].max(1) as f64
                    );
                    let leads = &mut after_infeasible[ti];
                    leads.sort_by(f64::total_cmp);
                    if !leads.is_empty() {
                        println!(
                            "           {} of the {} falls came after the reference first asked \
                             the ground for what it cannot give (`ref bad`, see \
                             check-references), a median {:.2} s before the fall",
                            leads.len(),
                            falls[ti],
                            leads[leads.len() / 2]
                        );
                    }
                }
            }
        }
        Cmd::BenchIk {
            motion,
            fps,
            frames,
            json,
        } => {
            let (model, table) = cli::load_default()?;
            let posture = table.stand_pose();
            let clips: Vec<PathBuf> = if motion.is_empty() {
                let s = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
                [
                    "holosoma_g1/sub3_largebox_003_mj.npz",
                    "holosoma_g1/motion_crawl_slope.npz",
                    "g1_moves/karate/B_BowKarate/B_BowKarate.csv",
                    "g1_moves/dance/B_DadDance/B_DadDance.csv",
                ]
                .iter()
                .map(|c| s.join(c))
                .filter(|p| p.exists())
                .collect()
            } else {
                motion
            };
            if clips.is_empty() {
                bail!("no clips: pass --motion FILE (the defaults live in ../shared/data)");
            }
            if !json {
                println!(
                    "{:<24} {:>6} {:>4} {:>9} {:>10} {:>10} {:>10} {:>10} {:>9} {:>9} {:>7}",
                    "clip",
                    "frames",
                    "it",
                    "us/iter",
                    "hand cm",
                    "hand max",
                    "hand deg",
                    "deg max",
                    "sole mm",
                    "sole max",
                    "limits"
                );
            }
            for path in clips {
                let mut m = read_motion(&path, Some(fps))?.resample(30.0)?;
                let n = m.len().min(frames);
                m.root_pos.truncate(n);
                m.root_quat.truncate(n);
                m.joint_pos.truncate(n);
                for it in 1..=3 {
                    let r = wbumi::bench::ik::bench_clip(&model, &posture, &m, it)?;
                    if json {
                        println!("{}", serde_json::to_string(&r)?);
                    } else {
                        println!("{:<24} {:>6} {:>4} {:>9.1} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>9.4} {:>9.4} {:>7}", r.clip, r.frames, r.iterations, r.median_iteration_us, r.hand_pos_mean_cm, r.hand_pos_max_cm, r.hand_rot_mean_deg, r.hand_rot_max_deg, r.sole_pos_mean_mm, r.sole_pos_max_mm, r.within_limits);
                    }
                }
            }
            if !json {
                println!("mink 1.3.0 (Python, holosoma G1, same kind of targets; shared brief): 160 us per iteration; hands within 0.04 cm / 0.01 deg after 2-3 iterations");
            }
        }
        Cmd::BenchPhysics {
            seconds,
            mujoco_scene,
            json,
        } => {
            if !(seconds > 0.0) {
                bail!("--seconds must be positive");
            }
            let (model, table) = cli::load_default()?;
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
                    "config",
                    "dt",
                    "sub",
                    "median us",
                    "p90 us",
                    "ms/sim-s",
                    "RTF",
                    "contacts",
                    "standing"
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
        }
    }
    Ok(())
}
