//! The sim-to-sim bench: the holosoma policies on the same commands in rapier and, when
//! python3 has `mujoco` and `onnxruntime`, in MuJoCo (`bench/mujoco_policies.py`), side by
//! side.

use std::path::Path;
use std::process::Command;

use crate::deploy::policy_run::{self as run, RunError, RunOptions, Schedule};
use crate::policy::{vendored, LocoPolicyTracker, TrackPolicyTracker, VelocityCommand};
use crate::robot::{ActuatorTable, RobotModel};
use crate::sim::SimConfig;

/// One bench case.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Case {
    /// The locomotion policy under [`Schedule::walk`].
    Walk {
        /// Forward velocity (m/s).
        vx: f64,
        /// Leftward velocity (m/s).
        vy: f64,
        /// Yaw rate (rad/s).
        yaw_rate: f64,
        /// Simulated seconds.
        seconds: f64,
    },
    /// The tracking policy's clip.
    Track {
        /// Simulated seconds (capped at the clip's length).
        seconds: f64,
    },
}

/// The cases: walks at vx -0.3, 0.25, 0.5, 1.0, vy 0.3 and yaw 0.5 for 15 s, and
/// the dance for `dance_seconds`.
pub fn standard_cases(dance_seconds: f64) -> Vec<Case> {
    let walk = |vx, vy, yaw_rate| Case::Walk {
        vx,
        vy,
        yaw_rate,
        seconds: 15.0,
    };
    vec![
        walk(-0.3, 0.0, 0.0),
        walk(0.25, 0.0, 0.0),
        walk(0.5, 0.0, 0.0),
        walk(1.0, 0.0, 0.0),
        walk(0.0, 0.3, 0.0),
        walk(0.0, 0.0, 0.5),
        Case::Track {
            // finite, for the JSON the MuJoCo side reads; the clip's end stops it first
            seconds: dance_seconds.min(1e6),
        },
    ]
}

/// The figures of one case in one engine.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, Default)]
pub struct Figures {
    /// Seconds simulated.
    pub seconds: f64,
    /// Whether it fell.
    pub fell: bool,
    /// When.
    pub fall_time_s: Option<f64>,
    /// Walk: displacement along the command (m).
    pub distance_m: Option<f64>,
    /// Walk: displacement across it (m).
    pub lateral_m: Option<f64>,
    /// Walk: yaw change (rad).
    pub dyaw_rad: Option<f64>,
    /// Walk: yaw change minus the commanded (rad).
    pub heading_error_rad: Option<f64>,
    /// Walk: per sole, the horizontal slide under load (m).
    pub stance_slip_m: Option<[f64; 2]>,
    /// Walk: per sole, the summed |turn| about the vertical under load (rad).
    pub stance_twist_rad: Option<[f64; 2]>,
    /// Track: mean absolute joint error to the clip (rad).
    pub joint_error_rad: Option<f64>,
    /// Policy cost (µs per tick).
    pub policy_us_per_tick: f64,
    /// Physics cost (µs per step); rapier only.
    pub physics_us_per_step: Option<f64>,
    /// Wall ms per simulated second; rapier only.
    pub ms_per_sim_s: Option<f64>,
}

/// A case with its rapier and MuJoCo figures.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Row {
    /// The case.
    pub case: Case,
    /// Rapier at the bench's preset.
    pub rapier: Figures,
    /// MuJoCo, when it ran.
    pub mujoco: Option<Figures>,
}

/// Runs `case` in rapier.
pub fn run_rapier(
    model: &RobotModel,
    table: &ActuatorTable,
    sim: &SimConfig,
    case: &Case,
) -> Result<Figures, RunError> {
    match *case {
        Case::Walk {
            vx,
            vy,
            yaw_rate,
            seconds,
        } => {
            let mut t = LocoPolicyTracker::new(vendored::load("loco-ppo")?, model)?;
            let schedule = Schedule::walk(VelocityCommand { vx, vy, yaw_rate }, seconds);
            let opts = RunOptions {
                sim: sim.clone(),
                seconds,
                stop_at_fall: true,
            };
            let s = run::walk(model, table, &mut t, &schedule, &opts, &mut |_| {})?;
            Ok(Figures {
                seconds: s.seconds,
                fell: s.fell,
                fall_time_s: s.fall_time_s,
                distance_m: Some(s.distance_m),
                lateral_m: Some(s.lateral_m),
                dyaw_rad: Some(s.dyaw_rad),
                heading_error_rad: Some(s.heading_error_rad),
                stance_slip_m: Some(s.stance_slip_m),
                stance_twist_rad: Some(s.stance_twist_rad),
                joint_error_rad: None,
                policy_us_per_tick: s.policy_us_per_tick,
                physics_us_per_step: Some(s.physics_us_per_step),
                ms_per_sim_s: Some(s.ms_per_sim_s),
            })
        }
        Case::Track { seconds } => {
            let mut t = TrackPolicyTracker::new(vendored::load("dance-ppo")?, model)?;
            let opts = RunOptions {
                sim: sim.clone(),
                seconds,
                stop_at_fall: true,
            };
            let s = run::track(model, table, &mut t, &opts, &mut |_| {})?;
            Ok(Figures {
                seconds: s.seconds,
                fell: s.fell,
                fall_time_s: s.fall_time_s,
                joint_error_rad: Some(s.joint_error_rad),
                policy_us_per_tick: s.policy_us_per_tick,
                physics_us_per_step: Some(s.physics_us_per_step),
                ms_per_sim_s: Some(s.ms_per_sim_s),
                ..Default::default()
            })
        }
    }
}

/// Runs `cases` in MuJoCo through `script` (python3) on `scene` at physics step `dt`.
pub fn run_mujoco(
    script: &Path,
    scene: &Path,
    cases: &[Case],
    dt: f64,
) -> Result<(String, Vec<Figures>), String> {
    let cases_json = serde_json::to_string(cases).map_err(|e| e.to_string())?;
    let out = Command::new("python3")
        .arg(script)
        .arg(scene)
        .arg(vendored::holosoma_dir())
        .arg(&cases_json)
        .arg(dt.to_string())
        .output()
        .map_err(|e| format!("cannot run python3: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ));
    }
    #[derive(serde::Deserialize)]
    struct Reply {
        mujoco: String,
        results: Vec<Figures>,
    }
    let reply: Reply = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("{}: unreadable output: {e}", script.display()))?;
    if reply.results.len() != cases.len() {
        return Err(format!(
            "{}: {} results for {} cases",
            script.display(),
            reply.results.len(),
            cases.len()
        ));
    }
    Ok((reply.mujoco, reply.results))
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |x| format!("{x:.digits$}"))
}

fn case_label(c: &Case) -> String {
    match c {
        Case::Walk {
            vx, vy, yaw_rate, ..
        } => {
            if *yaw_rate != 0.0 {
                format!("walk yaw {yaw_rate} rad/s")
            } else if *vy != 0.0 {
                format!("walk vy {vy} m/s")
            } else {
                format!("walk vx {vx} m/s")
            }
        }
        Case::Track { .. } => "dance".into(),
    }
}

fn fell_text(f: &Figures) -> String {
    match (f.fell, f.fall_time_s) {
        (true, Some(t)) => format!("fell {t:.2} s"),
        (true, None) => "fell".into(),
        (false, _) => format!("up {:.1} s", f.seconds),
    }
}

/// The table as Markdown: per case, rapier and MuJoCo figures side by side.
pub fn markdown(rows: &[Row], sim: &SimConfig, mujoco_version: Option<&str>) -> String {
    let mut s = format!(
        "rapier preset `{}` (dt {} s, {} substeps){}\n\n",
        sim.name,
        sim.dt,
        sim.substeps,
        mujoco_version.map_or(String::new(), |v| format!("; MuJoCo {v} (dt 0.005 s)"))
    );
    s.push_str("| case | rapier | MuJoCo | distance (m) rapier / MuJoCo | lateral (m) | turned (rad) | heading err (rad) | joint err (rad) |\n");
    s.push_str("| --- | --- | --- | --- | --- | --- | --- | --- |\n");
    for r in rows {
        let m = r.mujoco.as_ref();
        let pair = |a: Option<f64>, b: Option<Option<f64>>, d: usize| match b {
            Some(b) => format!("{} / {}", opt(a, d), opt(b, d)),
            None => opt(a, d),
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            case_label(&r.case),
            fell_text(&r.rapier),
            m.map_or("–".into(), fell_text),
            pair(r.rapier.distance_m, m.map(|f| f.distance_m), 2),
            pair(r.rapier.lateral_m, m.map(|f| f.lateral_m), 2),
            pair(r.rapier.dyaw_rad, m.map(|f| f.dyaw_rad), 2),
            pair(
                r.rapier.heading_error_rad,
                m.map(|f| f.heading_error_rad),
                3
            ),
            pair(r.rapier.joint_error_rad, m.map(|f| f.joint_error_rad), 4),
        ));
    }
    s.push_str("\nsoles under load (> 5 % of the weight), left + right: slide (m) and turn about the vertical (rad)\n\n");
    s.push_str("| case | slide rapier / MuJoCo | turn rapier / MuJoCo |\n| --- | --- | --- |\n");
    let sum = |v: Option<[f64; 2]>| v.map(|[a, b]| a + b);
    for r in rows.iter().filter(|r| r.rapier.stance_slip_m.is_some()) {
        let m = r.mujoco.as_ref();
        s.push_str(&format!(
            "| {} | {} / {} | {} / {} |\n",
            case_label(&r.case),
            opt(sum(r.rapier.stance_slip_m), 3),
            opt(m.and_then(|f| sum(f.stance_slip_m)), 3),
            opt(sum(r.rapier.stance_twist_rad), 2),
            opt(m.and_then(|f| sum(f.stance_twist_rad)), 2),
        ));
    }
    s
}
