//! Playing a policy in rapier: a walk under a velocity schedule, or the tracking file's
//! embedded clip, with the figures that compare engines (distance and drift against the
//! command, joint error to the clip, falls, cost per tick).

use std::path::Path;
use std::time::Instant;

use nalgebra::{Isometry3, Vector3};

use crate::deploy::episode::{ground_height_offset, TickRecord};
use crate::deploy::fall::{fall_of, has_fallen};
use crate::interface::{MeasuredState, Reference, Tracker};
use crate::policy::obs::yaw_of;
use crate::policy::{
    holosoma_default_pose, LocoPolicyTracker, PolicyError, TrackPolicyTracker, VelocityCommand,
    POLICY_HZ,
};
use crate::robot::{ActuatorTable, Configuration, RobotModel};
use crate::sim::{RobotSim, SimConfig, SimError};

/// Errors of a policy run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The policy failed.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// The simulation could not be built.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// A schedule file is malformed.
    #[error("{file}: {message}")]
    Schedule {
        /// The file.
        file: String,
        /// What is wrong (with the field).
        message: String,
    },
}

/// One segment of a velocity schedule: the command from `at` seconds on.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleSegment {
    /// Start time (s).
    pub at: f64,
    /// Forward velocity (m/s).
    #[serde(default)]
    pub vx: f64,
    /// Leftward velocity (m/s).
    #[serde(default)]
    pub vy: f64,
    /// Yaw rate (rad/s).
    #[serde(default)]
    pub yaw_rate: f64,
}

/// A piecewise-constant velocity command over time.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schedule {
    /// Segments in increasing `at`; before the first, the command is zero.
    pub segment: Vec<ScheduleSegment>,
}

impl Schedule {
    /// The bench's schedule: stand 1 s, `command` from 1 s to `seconds - 2`, stand after.
    pub fn walk(command: VelocityCommand, seconds: f64) -> Self {
        let seg = |at, c: VelocityCommand| ScheduleSegment {
            at,
            vx: c.vx,
            vy: c.vy,
            yaw_rate: c.yaw_rate,
        };
        Self {
            segment: vec![
                seg(1.0, command),
                seg((seconds - 2.0).max(1.0), VelocityCommand::default()),
            ],
        }
    }

    /// Reads a TOML schedule (`[[segment]] at = 1.0, vx = 0.5, ...`); times must increase
    /// and commands be finite.
    pub fn from_file(path: &Path) -> Result<Self, RunError> {
        let err = |message: String| RunError::Schedule {
            file: path.display().to_string(),
            message,
        };
        let text = crate::files::read_text(path).map_err(|e| err(e.to_string()))?;
        let s: Schedule = toml::from_str(&text).map_err(|e| err(e.to_string()))?;
        for (i, seg) in s.segment.iter().enumerate() {
            if ![seg.at, seg.vx, seg.vy, seg.yaw_rate]
                .iter()
                .all(|v| v.is_finite())
                || seg.at < 0.0
            {
                return Err(err(format!(
                    "segment[{i}]: at must be >= 0 and every figure finite"
                )));
            }
            if i > 0 && seg.at <= s.segment[i - 1].at {
                return Err(err(format!(
                    "segment[{i}].at: {} does not follow {}",
                    seg.at,
                    s.segment[i - 1].at
                )));
            }
        }
        Ok(s)
    }

    /// The command at time `t`.
    pub fn at(&self, t: f64) -> VelocityCommand {
        self.segment
            .iter()
            .rev()
            .find(|s| t + 1e-9 >= s.at)
            .map(|s| VelocityCommand {
                vx: s.vx,
                vy: s.vy,
                yaw_rate: s.yaw_rate,
            })
            .unwrap_or_default()
    }
}

/// Settings of a policy run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Physics.
    pub sim: SimConfig,
    /// Simulated seconds (a track run stops at the clip's end).
    pub seconds: f64,
    /// Stop at the first fall.
    pub stop_at_fall: bool,
}

/// What a walk measured. Displacements are in the start heading frame (x forward, y left).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct WalkSummary {
    /// Physics preset.
    pub sim: String,
    /// Physics step (s) and substeps.
    pub dt: f64,
    /// Solver substeps.
    pub substeps: usize,
    /// Simulated seconds run.
    pub seconds: f64,
    /// Whether the robot fell (pelvis below 0.5 m or tilted over 45 degrees) or physics failed.
    pub fell: bool,
    /// When.
    pub fall_time_s: Option<f64>,
    /// Set when the physics or the policy failed.
    pub error: Option<String>,
    /// Pelvis displacement, start heading frame (m).
    pub dx_m: f64,
    /// Pelvis displacement to the left (m).
    pub dy_m: f64,
    /// Yaw change (rad), unwrapped.
    pub dyaw_rad: f64,
    /// The displacement the command asks for, integrated in the commanded heading (m).
    pub commanded_dx_m: f64,
    /// Its leftward part (m).
    pub commanded_dy_m: f64,
    /// Commanded yaw change (rad).
    pub commanded_dyaw_rad: f64,
    /// Displacement along the commanded direction (m); for a pure turn, the displacement's norm.
    pub distance_m: f64,
    /// Displacement across the commanded direction, left positive (m).
    pub lateral_m: f64,
    /// Yaw change minus the commanded one (rad).
    pub heading_error_rad: f64,
    /// Per sole (left, right): how far it slid horizontally while it carried more than 5 %
    /// of the robot's weight (m), summed over control ticks.
    pub stance_slip_m: [f64; 2],
    /// Per sole: how far it turned about the vertical while carrying weight (rad, summed |dyaw|).
    pub stance_twist_rad: [f64; 2],
    /// Per sole: its summed signed yaw turn while carrying weight (rad; negative: clockwise).
    pub stance_yaw_rad: [f64; 2],
    /// Per sole: the share of control ticks it carried weight.
    pub stance_share: [f64; 2],
    /// Mean policy cost (observation + inference), µs per control tick.
    pub policy_us_per_tick: f64,
    /// Mean physics cost, µs per physics step.
    pub physics_us_per_step: f64,
    /// Wall time per simulated second, policy and physics (ms).
    pub ms_per_sim_s: f64,
}

/// Foot slip under load: per sole, the horizontal slide and the turn about the vertical
/// between control ticks while the sole carries more than [`StanceSlip::LOAD_SHARE`] of the
/// weight at both ends of the tick (what foot force sensors and a foot pose give).
#[derive(Debug, Clone, Default)]
pub struct StanceSlip {
    last: [Option<Isometry3<f64>>; 2],
    /// Summed horizontal slide per sole (m).
    pub slip_m: [f64; 2],
    /// Summed |yaw turn| per sole (rad).
    pub twist_rad: [f64; 2],
    /// Summed signed yaw turn per sole (rad).
    pub yaw_rad: [f64; 2],
    /// Ticks with the sole loaded.
    pub loaded_ticks: [u64; 2],
    /// Ticks seen.
    pub ticks: u64,
}

impl StanceSlip {
    /// A sole carrying more than this share of the weight is in stance.
    pub const LOAD_SHARE: f64 = 0.05;

    /// Adds one tick: the soles' poses and normal forces, the robot's weight (N).
    pub fn add(&mut self, soles: [Isometry3<f64>; 2], force_n: [f64; 2], weight_n: f64) {
        self.ticks += 1;
        for s in 0..2 {
            let loaded = force_n[s] > Self::LOAD_SHARE * weight_n;
            if loaded {
                self.loaded_ticks[s] += 1;
                if let Some(prev) = self.last[s] {
                    let d = soles[s].translation.vector - prev.translation.vector;
                    self.slip_m[s] += d.xy().norm();
                    let dyaw = wrap_angle(yaw_of(&soles[s].rotation) - yaw_of(&prev.rotation));
                    self.twist_rad[s] += dyaw.abs();
                    self.yaw_rad[s] += dyaw;
                }
                self.last[s] = Some(soles[s]);
            } else {
                self.last[s] = None;
            }
        }
    }

    fn share(&self) -> [f64; 2] {
        let t = self.ticks.max(1) as f64;
        [
            self.loaded_ticks[0] as f64 / t,
            self.loaded_ticks[1] as f64 / t,
        ]
    }
}

/// What a tracking run measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrackSummary {
    /// Physics preset.
    pub sim: String,
    /// Physics step (s).
    pub dt: f64,
    /// Solver substeps.
    pub substeps: usize,
    /// Frames of the embedded clip and its length (s).
    pub clip_frames: usize,
    /// Clip length (s).
    pub clip_seconds: f64,
    /// Simulated seconds run.
    pub seconds: f64,
    /// Whether the robot fell or physics failed.
    pub fell: bool,
    /// When.
    pub fall_time_s: Option<f64>,
    /// Set when the physics or the policy failed.
    pub error: Option<String>,
    /// Mean over ticks of the mean absolute joint error to the clip (rad).
    pub joint_error_rad: f64,
    /// Mean root-relative MPJPE to the clip over the massive links (cm).
    pub mpjpe_root_relative_cm: f64,
    /// Mean horizontal distance of the pelvis from the clip's (m).
    pub pelvis_xy_error_m: f64,
    /// Mean policy cost (observation + inference), µs per control tick.
    pub policy_us_per_tick: f64,
    /// Mean physics cost, µs per physics step.
    pub physics_us_per_step: f64,
    /// Wall time per simulated second, policy and physics (ms).
    pub ms_per_sim_s: f64,
}

fn steps_per_tick(sim: &SimConfig) -> Result<usize, SimError> {
    let ratio = 1.0 / (POLICY_HZ * sim.dt);
    let n = ratio.round() as usize;
    if n == 0 || (ratio - n as f64).abs() > 1e-6 {
        return Err(SimError::Config {
            field: "dt",
            message: format!(
                "the physics step {} s must divide the policy period 1/{POLICY_HZ} s",
                sim.dt
            ),
        });
    }
    Ok(n)
}

/// The default pose with the soles on the ground, facing +x.
pub fn walk_start(model: &RobotModel) -> Configuration {
    let mut cfg = Configuration {
        base: Isometry3::identity(),
        q: holosoma_default_pose(model),
    };
    cfg.base.translation.vector.z += ground_height_offset(model, &cfg);
    cfg
}

fn fallen(base: &Isometry3<f64>) -> bool {
    fall_of(base, None).is_some()
}

/// Cost counters of a run.
#[derive(Default)]
struct Clock {
    policy_s: f64,
    ticks: u64,
    physics_s: f64,
    steps: u64,
}

impl Clock {
    fn policy_us(&self) -> f64 {
        if self.ticks == 0 {
            0.0
        } else {
            1e6 * self.policy_s / self.ticks as f64
        }
    }
    fn physics_us(&self) -> f64 {
        if self.steps == 0 {
            0.0
        } else {
            1e6 * self.physics_s / self.steps as f64
        }
    }
}

/// Advances one control tick: the command, the physics steps. Returns an error text when
/// physics failed.
#[allow(clippy::too_many_arguments)]
fn tick(
    sim: &mut RobotSim,
    tracker: &mut dyn Tracker,
    reference: &Reference,
    measured: &MeasuredState,
    n_steps: usize,
    clock: &mut Clock,
    observer: &mut dyn FnMut(TickRecord<'_>),
) -> Option<String> {
    let t = Instant::now();
    let cmd = tracker.command(reference, measured);
    clock.policy_s += t.elapsed().as_secs_f64();
    clock.ticks += 1;
    observer(TickRecord {
        measured,
        reference,
        command: &cmd,
        contacts: sim.ground_contacts(),
        telemetry: None,
    });
    sim.apply_command(&cmd);
    let t = Instant::now();
    for _ in 0..n_steps {
        if let Err(e) = sim.step() {
            clock.physics_s += t.elapsed().as_secs_f64();
            return Some(e.to_string());
        }
        clock.steps += 1;
    }
    clock.physics_s += t.elapsed().as_secs_f64();
    None
}

/// Walks the locomotion policy under `schedule` from the default pose.
pub fn walk(
    model: &RobotModel,
    table: &ActuatorTable,
    tracker: &mut LocoPolicyTracker,
    schedule: &Schedule,
    opts: &RunOptions,
    observer: &mut dyn FnMut(TickRecord<'_>),
) -> Result<WalkSummary, RunError> {
    let n_steps = steps_per_tick(&opts.sim)?;
    let start = walk_start(model);
    let mut sim = RobotSim::new(model, table, &opts.sim, &start)?;
    let start_pose = sim.measure().config.base;
    let yaw0 = yaw_of(&start_pose.rotation);
    let ticks = (opts.seconds * POLICY_HZ).round() as usize;
    let mut clock = Clock::default();
    let (mut fell, mut fall_time, mut error) = (false, None, None);
    // the commanded path, integrated in the commanded heading
    let (mut cx, mut cy, mut cyaw) = (0.0f64, 0.0f64, 0.0f64);
    let dt_tick = 1.0 / POLICY_HZ;
    let soles = [
        model.link_index(crate::robot::g1_frames::LEFT_SOLE),
        model.link_index(crate::robot::g1_frames::RIGHT_SOLE),
    ];
    let weight = model.total_mass() * opts.sim.gravity;
    let mut slip = StanceSlip::default();
    // the yaw change, unwrapped tick by tick
    let (mut turned, mut last_yaw) = (0.0f64, yaw0);
    let default_pose = holosoma_default_pose(model);
    // measured once per tick: after a tick's steps, for its fall test and the next command
    let mut measured = sim.measure();
    let wall = Instant::now();
    for k in 0..ticks {
        let t = k as f64 * dt_tick;
        let c = schedule.at(t);
        tracker.set_command(c);
        if let [Some(l), Some(r)] = soles {
            let f = &measured.feet;
            slip.add(
                [sim.link_pose(l), sim.link_pose(r)],
                [f[0].normal_force_n, f[1].normal_force_n],
                weight,
            );
        }
        let reference = Reference {
            config: Configuration {
                base: measured.config.base,
                q: default_pose.clone(),
            },
            qd: vec![0.0; model.ndof()],
        };
        if let Some(e) = tick(
            &mut sim, tracker, &reference, &measured, n_steps, &mut clock, observer,
        ) {
            error = Some(e);
        }
        if let Some(e) = tracker.error() {
            error.get_or_insert(e.to_string());
        }
        let (s, co) = cyaw.sin_cos();
        cx += (c.vx * co - c.vy * s) * dt_tick;
        cy += (c.vx * s + c.vy * co) * dt_tick;
        cyaw += c.yaw_rate * dt_tick;
        measured = sim.measure();
        let base = measured.config.base;
        let yaw = yaw_of(&base.rotation);
        turned += wrap_angle(yaw - last_yaw);
        last_yaw = yaw;
        if error.is_some() || (!fell && fallen(&base)) {
            fell = true;
            fall_time.get_or_insert(sim.time());
            if opts.stop_at_fall || error.is_some() {
                break;
            }
        }
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let end = sim.measure().config.base;
    let d =
        start_pose.rotation.inverse() * (end.translation.vector - start_pose.translation.vector);
    let dyaw = turned;
    let dir = Vector3::new(cx, cy, 0.0);
    let (distance, lateral) = if dir.norm() > 1e-6 {
        let u = dir / dir.norm();
        (d.x * u.x + d.y * u.y, -d.x * u.y + d.y * u.x)
    } else {
        (d.xy().norm(), 0.0)
    };
    Ok(WalkSummary {
        sim: opts.sim.name.clone(),
        dt: opts.sim.dt,
        substeps: opts.sim.substeps,
        seconds: sim.time(),
        fell,
        fall_time_s: fall_time,
        error,
        dx_m: d.x,
        dy_m: d.y,
        dyaw_rad: dyaw,
        commanded_dx_m: cx,
        commanded_dy_m: cy,
        commanded_dyaw_rad: cyaw,
        distance_m: distance,
        lateral_m: lateral,
        heading_error_rad: dyaw - cyaw,
        stance_slip_m: slip.slip_m,
        stance_twist_rad: slip.twist_rad,
        stance_yaw_rad: slip.yaw_rad,
        stance_share: slip.share(),
        policy_us_per_tick: clock.policy_us(),
        physics_us_per_step: clock.physics_us(),
        ms_per_sim_s: if sim.time() > 0.0 {
            1e3 * wall_s / sim.time()
        } else {
            0.0
        },
    })
}

fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    (a + PI).rem_euclid(2.0 * PI) - PI
}

/// Plays the tracking file's clip from its first frame (soles set on the ground) until the
/// clip ends or `opts.seconds` pass.
pub fn track(
    model: &RobotModel,
    table: &ActuatorTable,
    tracker: &mut TrackPolicyTracker,
    opts: &RunOptions,
    observer: &mut dyn FnMut(TickRecord<'_>),
) -> Result<TrackSummary, RunError> {
    let n_steps = steps_per_tick(&opts.sim)?;
    let frames = tracker.frames();
    let clip: Vec<Configuration> = (0..frames)
        .map(|t| tracker.clip_configuration(t))
        .collect::<Result<_, _>>()?;
    let dz = ground_height_offset(model, &clip[0]);
    let mut start = clip[0].clone();
    start.base.translation.vector.z += dz;
    let mut sim = RobotSim::new(model, table, &opts.sim, &start)?;
    let ticks = ((opts.seconds * POLICY_HZ).round() as usize).min(frames);
    let mut clock = Clock::default();
    let (mut fell, mut fall_time, mut error) = (false, None, None);
    let (mut joint_err, mut mpjpe, mut xy_err, mut n) = (0.0, 0.0, 0.0, 0usize);
    let mut measured = sim.measure();
    let wall = Instant::now();
    for (k, frame) in clip.iter().enumerate().take(ticks) {
        let mut reference = Reference {
            config: frame.clone(),
            qd: vec![0.0; model.ndof()],
        };
        reference.config.base.translation.vector.z += dz;
        let q = &measured.config.q;
        joint_err += q
            .iter()
            .zip(&frame.q)
            .map(|(a, b)| (a - b).abs())
            .sum::<f64>()
            / q.len() as f64;
        mpjpe += crate::deploy::episode::frame_mpjpe_root_relative_cm(
            model,
            &measured.config,
            &reference.config,
        );
        xy_err += (measured.config.base.translation.vector.xy()
            - reference.config.base.translation.vector.xy())
        .norm();
        n += 1;
        debug_assert_eq!(tracker.time_step(), k);
        if let Some(e) = tick(
            &mut sim, tracker, &reference, &measured, n_steps, &mut clock, observer,
        ) {
            error = Some(e);
        }
        if let Some(e) = tracker.error() {
            error.get_or_insert(e.to_string());
        }
        measured = sim.measure();
        let base = measured.config.base;
        // relative to the clip's pelvis: the dance itself goes low
        let next = &clip[(k + 1).min(frames - 1)];
        let mut ref_base = next.base;
        ref_base.translation.vector.z += dz;
        if error.is_some() || (!fell && has_fallen(&base, &ref_base)) {
            fell = true;
            fall_time.get_or_insert(sim.time());
            if opts.stop_at_fall || error.is_some() {
                break;
            }
        }
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let mean = |s: f64| if n > 0 { s / n as f64 } else { 0.0 };
    Ok(TrackSummary {
        sim: opts.sim.name.clone(),
        dt: opts.sim.dt,
        substeps: opts.sim.substeps,
        clip_frames: frames,
        clip_seconds: frames as f64 / POLICY_HZ,
        seconds: sim.time(),
        fell,
        fall_time_s: fall_time,
        error,
        joint_error_rad: mean(joint_err),
        mpjpe_root_relative_cm: mean(mpjpe),
        pelvis_xy_error_m: mean(xy_err),
        policy_us_per_tick: clock.policy_us(),
        physics_us_per_step: clock.physics_us(),
        ms_per_sim_s: if sim.time() > 0.0 {
            1e3 * wall_s / sim.time()
        } else {
            0.0
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_holds_each_segment_from_its_time() {
        let s = Schedule::walk(
            VelocityCommand {
                vx: 0.5,
                vy: 0.1,
                yaw_rate: 0.2,
            },
            15.0,
        );
        assert_eq!(s.at(0.99), VelocityCommand::default());
        assert_eq!(s.at(1.0).vx, 0.5);
        assert_eq!(s.at(12.99).yaw_rate, 0.2);
        assert_eq!(s.at(13.0), VelocityCommand::default());
    }

    #[test]
    fn schedule_files_name_the_bad_segment() {
        let dir = std::env::temp_dir().join(format!("wbumi-schedule-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let ok = write(
            "ok.toml",
            "[[segment]]\nat = 1.0\nvx = 0.5\n[[segment]]\nat = 3.0\n",
        );
        let s = Schedule::from_file(&ok).unwrap();
        assert_eq!(s.at(2.0).vx, 0.5);
        assert_eq!(s.at(3.5).vx, 0.0);
        let back = write(
            "back.toml",
            "[[segment]]\nat = 2.0\n[[segment]]\nat = 1.0\n",
        );
        let e = Schedule::from_file(&back).unwrap_err().to_string();
        assert!(
            e.contains("back.toml") && e.contains("segment[1].at"),
            "{e}"
        );
        let typo = write("typo.toml", "[[segment]]\nat = 1.0\nvz = 0.5\n");
        let e = Schedule::from_file(&typo).unwrap_err().to_string();
        assert!(e.contains("typo.toml") && e.contains("vz"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn stance_slip_counts_only_loaded_soles() {
        let at = |x: f64, yaw: f64| {
            Isometry3::from_parts(
                nalgebra::Translation3::new(x, 0.0, 0.0),
                nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            )
        };
        let mut s = StanceSlip::default();
        // left loaded and sliding 1 cm and turning 0.01 rad a tick; right in the air moving fast
        for k in 0..11 {
            let k = k as f64;
            s.add(
                [at(0.01 * k, -0.01 * k), at(0.1 * k, 0.0)],
                [200.0, 0.0],
                300.0,
            );
        }
        assert!((s.slip_m[0] - 0.1).abs() < 1e-12);
        assert!((s.twist_rad[0] - 0.1).abs() < 1e-12);
        assert!((s.yaw_rad[0] + 0.1).abs() < 1e-12);
        assert_eq!(s.slip_m[1], 0.0);
        // a sole that touches down starts counting from where it landed
        s.add([at(0.1, -0.1), at(5.0, 0.0)], [200.0, 100.0], 300.0);
        s.add([at(0.1, -0.1), at(5.02, 0.0)], [200.0, 100.0], 300.0);
        assert!((s.slip_m[1] - 0.02).abs() < 1e-12);
        assert_eq!(s.share(), [1.0, 2.0 / 13.0]);
    }
}
