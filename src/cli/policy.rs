//! `wbumi policy walk|track` and `wbumi bench-policies`: parse, call the library, print.

use std::path::PathBuf;

use anyhow::{Context, Result};

use wbumi::bench::policies::{self as bench, Row};
use wbumi::deploy::episode::TickRecord;
use wbumi::deploy::policy_run::{self as run, RunOptions, Schedule};
use wbumi::log::McapRecorder;
use wbumi::policy::{vendored, LocoPolicyTracker, TrackPolicyTracker, VelocityCommand};
use wbumi::robot::{self, ActuatorTable, RobotModel};
use wbumi::sim::{PhysicsPreset, SimConfig};

/// Physics for a policy command.
#[derive(clap::Args, Clone)]
pub struct PolicyPhysics {
    /// Physics preset (policy: dt 0.005 s; accurate, fast, reference).
    #[arg(long, value_enum, default_value_t = PhysicsPreset::Policy)]
    physics: PhysicsPreset,
    /// Override the physics step (s); must divide the 20 ms policy period.
    #[arg(long)]
    dt: Option<f64>,
    /// Override the solver substeps.
    #[arg(long)]
    substeps: Option<usize>,
    /// Override the PGS iterations per substep.
    #[arg(long)]
    pgs_iterations: Option<usize>,
    /// Override the Coulomb friction of robot and ground.
    #[arg(long)]
    friction: Option<f64>,
    /// Give the joints the effort limits the policies were trained with (ankles and waist
    /// roll/pitch 50 N·m where wbumi's URDF says 35).
    #[arg(long)]
    training_efforts: bool,
}

impl PolicyPhysics {
    fn config(&self) -> Result<SimConfig> {
        let mut c = SimConfig::preset_with(self.physics, self.dt, self.substeps);
        if let Some(n) = self.pgs_iterations {
            c.pgs_iterations = n;
            c.name = format!("{}-pgs{n}", c.name);
        }
        if let Some(f) = self.friction {
            c.friction = f;
            c.name = format!("{}-mu{f}", c.name);
        }
        Ok(c)
    }
}

/// Recording options.
#[derive(clap::Args, Clone)]
pub struct Recording {
    /// Record the run to this MCAP file.
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Record the run to this Rerun .rrd file (needs the `rerun` cargo feature).
    #[arg(long)]
    rerun: Option<PathBuf>,
}

/// `wbumi policy ...`.
#[derive(clap::Subcommand)]
pub enum PolicyCmd {
    /// Walk the locomotion policy at a velocity command (or a schedule) from the default pose.
    Walk {
        /// Vendored policy name (loco-ppo) or ONNX file.
        #[arg(long, default_value = "loco-ppo")]
        policy: String,
        /// Forward velocity (m/s), from 1 s to 2 s before the end.
        #[arg(long, default_value_t = 0.5, allow_hyphen_values = true)]
        vx: f64,
        /// Leftward velocity (m/s).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        vy: f64,
        /// Yaw rate (rad/s).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        yaw_rate: f64,
        /// A TOML schedule (`[[segment]] at = 1.0, vx = 0.5`) instead of the three above.
        #[arg(long)]
        schedule: Option<PathBuf>,
        /// Simulated seconds.
        #[arg(long, default_value_t = 15.0)]
        seconds: f64,
        #[command(flatten)]
        physics: PolicyPhysics,
        #[command(flatten)]
        recording: Recording,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Play the tracking policy's embedded clip from its first frame.
    Track {
        /// Vendored policy name (dance-ppo) or ONNX file.
        #[arg(long, default_value = "dance-ppo")]
        policy: String,
        /// Limit the simulated seconds (default: the whole clip).
        #[arg(long)]
        seconds: Option<f64>,
        #[command(flatten)]
        physics: PolicyPhysics,
        #[command(flatten)]
        recording: Recording,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
}

fn load_g1() -> Result<(RobotModel, ActuatorTable)> {
    robot::load_g1().context("loading wbumi's G1 model")
}

/// Runs `f` with an observer that writes the requested recordings.
fn with_recording<T>(
    model: &RobotModel,
    rec: &Recording,
    json: bool,
    f: impl FnOnce(&mut dyn FnMut(TickRecord<'_>)) -> Result<T>,
) -> Result<T> {
    let mut mcap = match &rec.mcap {
        Some(p) => Some(McapRecorder::create(p, model)?),
        None => None,
    };
    #[cfg(feature = "rerun")]
    let mut rrd = match &rec.rerun {
        Some(p) => Some(wbumi::log::rerun_rrd::RerunRecorder::create(p, model)?),
        None => None,
    };
    #[cfg(not(feature = "rerun"))]
    if rec.rerun.is_some() {
        anyhow::bail!("--rerun: this wbumi was built without the `rerun` feature (cargo build --release --features rerun); --mcap recordings open in Rerun too");
    }
    #[allow(unused_mut)]
    let mut rrd_error: Option<wbumi::log::LogError> = None;
    let out = f(&mut |tick| {
        if let Some(r) = mcap.as_mut() {
            r.record(&tick);
        }
        #[cfg(feature = "rerun")]
        if let Some(r) = rrd.as_mut() {
            if let Err(e) = r.record(&tick) {
                rrd_error.get_or_insert(e);
            }
        }
    })?;
    if let Some(e) = rrd_error {
        return Err(e.into());
    }
    if let (Some(r), Some(p)) = (mcap, &rec.mcap) {
        r.finish()?;
        if !json {
            println!("recorded {}", p.display());
        }
    }
    #[cfg(feature = "rerun")]
    if let (Some(r), Some(p)) = (rrd, &rec.rerun) {
        r.finish()?;
        if !json {
            println!("recorded {}", p.display());
        }
    }
    Ok(out)
}

fn fell_line(fell: bool, at: Option<f64>, error: &Option<String>) -> String {
    match (fell, at) {
        (true, Some(t)) => format!(
            "FELL at {t:.2} s{}",
            error
                .as_ref()
                .map(|e| format!(" ({e})"))
                .unwrap_or_default()
        ),
        (true, None) => "FELL".into(),
        _ => "stayed up".into(),
    }
}

/// `wbumi policy ...`.
pub fn policy(cmd: PolicyCmd) -> Result<()> {
    let (model, table) = load_g1()?;
    let physics = match &cmd {
        PolicyCmd::Walk { physics, .. } | PolicyCmd::Track { physics, .. } => physics,
    };
    let model = if physics.training_efforts {
        wbumi::policy::with_training_efforts(&model)
    } else {
        model
    };
    match cmd {
        PolicyCmd::Walk {
            policy,
            vx,
            vy,
            yaw_rate,
            schedule,
            seconds,
            physics,
            recording,
            json,
        } => {
            let sim = physics.config()?;
            let mut tracker =
                LocoPolicyTracker::new(vendored::load_named_or_path(&policy)?, &model)?;
            let schedule = match &schedule {
                Some(p) => Schedule::from_file(p)?,
                None => Schedule::walk(VelocityCommand { vx, vy, yaw_rate }, seconds),
            };
            let opts = RunOptions {
                sim,
                seconds,
                stop_at_fall: true,
            };
            let s = with_recording(&model, &recording, json, |obs| {
                Ok(run::walk(
                    &model,
                    &table,
                    &mut tracker,
                    &schedule,
                    &opts,
                    obs,
                )?)
            })?;
            if json {
                println!("{}", serde_json::to_string(&s)?);
                return Ok(());
            }
            println!(
                "walk: {:.2} s simulated with {} (dt {}, {} substeps), policy {policy}",
                s.seconds, s.sim, s.dt, s.substeps
            );
            println!(
                "  moved dx {:+.3} m, dy {:+.3} m, yaw {:+.3} rad (commanded {:+.3}, {:+.3}, {:+.3})",
                s.dx_m, s.dy_m, s.dyaw_rad, s.commanded_dx_m, s.commanded_dy_m, s.commanded_dyaw_rad
            );
            println!(
                "  along the command {:.3} m, across {:+.3} m, heading error {:+.3} rad",
                s.distance_m, s.lateral_m, s.heading_error_rad
            );
            println!(
                "  soles under load (left, right): {:.0} / {:.0} % of ticks, slid {:.3} / {:.3} m, turned {:.3} / {:.3} rad (signed {:+.3} / {:+.3})",
                100.0 * s.stance_share[0],
                100.0 * s.stance_share[1],
                s.stance_slip_m[0],
                s.stance_slip_m[1],
                s.stance_twist_rad[0],
                s.stance_twist_rad[1],
                s.stance_yaw_rad[0],
                s.stance_yaw_rad[1]
            );
            println!("  {}", fell_line(s.fell, s.fall_time_s, &s.error));
            println!(
                "  cost: policy {:.1} us per tick, physics {:.1} us per step, {:.1} ms per simulated second",
                s.policy_us_per_tick, s.physics_us_per_step, s.ms_per_sim_s
            );
        }
        PolicyCmd::Track {
            policy,
            seconds,
            physics,
            recording,
            json,
        } => {
            let sim = physics.config()?;
            let mut tracker =
                TrackPolicyTracker::new(vendored::load_named_or_path(&policy)?, &model)?;
            let opts = RunOptions {
                sim,
                seconds: seconds.unwrap_or(f64::INFINITY),
                stop_at_fall: true,
            };
            let s = with_recording(&model, &recording, json, |obs| {
                Ok(run::track(&model, &table, &mut tracker, &opts, obs)?)
            })?;
            if json {
                println!("{}", serde_json::to_string(&s)?);
                return Ok(());
            }
            println!(
                "track: {:.2} s of the {:.2} s clip ({} frames) with {} (dt {}, {} substeps), policy {policy}",
                s.seconds, s.clip_seconds, s.clip_frames, s.sim, s.dt, s.substeps
            );
            println!(
                "  joint error to the clip {:.4} rad (mean |q - q_clip|), MPJPE {:.2} cm, pelvis xy {:.3} m",
                s.joint_error_rad, s.mpjpe_root_relative_cm, s.pelvis_xy_error_m
            );
            println!("  {}", fell_line(s.fell, s.fall_time_s, &s.error));
            println!(
                "  cost: policy {:.1} us per tick, physics {:.1} us per step, {:.1} ms per simulated second",
                s.policy_us_per_tick, s.physics_us_per_step, s.ms_per_sim_s
            );
        }
    }
    Ok(())
}

/// `wbumi bench-policies`.
#[derive(clap::Args)]
pub struct BenchPoliciesArgs {
    /// Also run every case in MuJoCo (python3 with mujoco and onnxruntime) on this scene
    /// (holosoma's `scene_g1_29dof_wbt_plane.xml`).
    #[arg(long)]
    mujoco: Option<PathBuf>,
    /// Seconds of the dance (default: the whole 131.5 s clip).
    #[arg(long, default_value_t = f64::INFINITY)]
    dance_seconds: f64,
    #[command(flatten)]
    physics: PolicyPhysics,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// `wbumi bench-policies`.
pub fn bench_policies(args: BenchPoliciesArgs) -> Result<()> {
    let (model, table) = load_g1()?;
    let model = if args.physics.training_efforts {
        wbumi::policy::with_training_efforts(&model)
    } else {
        model
    };
    let sim = args.physics.config()?;
    let cases = bench::standard_cases(args.dance_seconds);
    let mujoco = match &args.mujoco {
        Some(scene) => {
            let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("bench/mujoco_policies.py");
            Some(bench::run_mujoco(&script, scene, &cases, 0.005).map_err(anyhow::Error::msg)?)
        }
        None => None,
    };
    let mut rows = Vec::with_capacity(cases.len());
    for (i, case) in cases.iter().enumerate() {
        let rapier = bench::run_rapier(&model, &table, &sim, case)?;
        rows.push(Row {
            case: case.clone(),
            rapier,
            mujoco: mujoco.as_ref().map(|(_, r)| r[i].clone()),
        });
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({"sim": sim, "mujoco": mujoco.as_ref().map(|(v, _)| v), "rows": rows})
        );
        return Ok(());
    }
    print!(
        "{}",
        bench::markdown(&rows, &sim, mujoco.as_ref().map(|(v, _)| v.as_str()))
    );
    let costs: Vec<&Row> = rows
        .iter()
        .filter(|r| r.rapier.physics_us_per_step.is_some())
        .collect();
    if let Some(r) = costs.first() {
        println!(
            "\nrapier cost ({}): policy {:.1} us per tick, physics {:.1} us per step, {:.1} ms per simulated second (first case)",
            sim.name,
            r.rapier.policy_us_per_tick,
            r.rapier.physics_us_per_step.unwrap_or(0.0),
            r.rapier.ms_per_sim_s.unwrap_or(0.0)
        );
    }
    Ok(())
}
