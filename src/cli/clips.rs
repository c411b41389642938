//! `wbumi bench-ik`, `bench-trackers` and `check-references`: the IK and the trackers over recorded clips.

use std::path::PathBuf;

use anyhow::{bail, Result};

use wbumi::control::feasibility::DemandOptions;
use wbumi::control::{BalanceGains, GravityFeedForward};
use wbumi::deploy::episode::{self, EpisodeOptions, EpisodeSummary};
use wbumi::motion::read_motion;
use wbumi::robot::{self};
use wbumi::sim::{PhysicsPreset, SimConfig};
use wbumi::trackers::{make_tracker_with_gains, TrackerKind};

use super::*;

/// `wbumi check-references`.
#[derive(clap::Args)]
pub struct CheckReferencesArgs {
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
}

/// One tracker's falls over the clips of `bench-trackers`.
#[derive(Clone, Default)]
struct Tally {
    falls: usize,
    ran: usize,
    us_per_tick: f64,
    /// Clip time played before a fall, and in all (s).
    played: f64,
    total: f64,
    /// For falls after the reference first asked the ground for what it cannot give: by
    /// how long (s).
    after_infeasible: Vec<f64>,
}

impl Tally {
    fn add(&mut self, s: &EpisodeSummary, duration: f64, infeasible_at: Option<f64>) {
        self.ran += 1;
        self.falls += s.fell as usize;
        self.us_per_tick += s.tracker_us_per_tick;
        self.total += duration;
        self.played += s.fall_time_s.unwrap_or(duration).min(duration);
        if let (Some(fall), Some(bad)) = (s.fall_time_s, infeasible_at) {
            if bad < fall {
                self.after_infeasible.push(fall - bad);
            }
        }
    }

    fn print(&mut self, kind: TrackerKind) {
        println!(
            "  {:<8} {}/{} fell ({:.0}%), {:.0}% of clip time played, {:.0} us per control tick",
            format!("{kind:?}").to_lowercase(),
            self.falls,
            self.ran,
            100.0 * self.falls as f64 / self.ran.max(1) as f64,
            100.0 * self.played / self.total.max(1e-9),
            self.us_per_tick / self.ran.max(1) as f64
        );
        let leads = &mut self.after_infeasible;
        leads.sort_by(f64::total_cmp);
        if !leads.is_empty() {
            println!(
                "           {} of the {} falls came after the reference first asked \
                 the ground for what it cannot give (`ref bad`, see \
                 check-references), a median {:.2} s before the fall",
                leads.len(),
                self.falls,
                leads[leads.len() / 2]
            );
        }
    }
}

/// `wbumi bench-trackers`.
#[derive(clap::Args)]
pub struct BenchTrackersArgs {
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
    #[arg(long, value_enum, default_value_t = PhysicsPreset::Accurate)]
    physics: PhysicsPreset,
    /// Gains of the balance tracker (a TOML file of `BalanceGains` fields; the ones it
    /// leaves out keep their defaults).
    #[arg(long)]
    balance_gains: Option<PathBuf>,
    /// Print JSON lines.
    #[arg(long)]
    json: bool,
}

/// `wbumi bench-ik`.
#[derive(clap::Args)]
pub struct BenchIkArgs {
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
}

/// `wbumi check-references`.
pub fn check_references(args: CheckReferencesArgs) -> Result<()> {
    let CheckReferencesArgs {
        motion,
        fps,
        seconds,
        speed,
        json,
    } = args;
    check_speed(speed)?;
    use rayon::prelude::*;
    let (model, table) = crate::cli::load_default()?;
    let mut files = Vec::new();
    for p in motion {
        collect_clips(&p, &mut files)?;
    }
    files.sort();
    let opts = DemandOptions::default();
    let clips = read_clips_at_speed(&files, fps, speed)?;
    let rows: Vec<_> = clips
        .par_iter()
        .map(|clip| {
            let demand = episode::replay_reference_demand(
                &model,
                &clip,
                seconds.unwrap_or(f64::INFINITY),
                &opts,
            );
            (clip.name.clone(), demand)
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
    Ok(())
}

/// `wbumi bench-trackers`.
pub fn bench_trackers(args: BenchTrackersArgs) -> Result<()> {
    let BenchTrackersArgs {
        motion,
        fps,
        trackers,
        seconds,
        speed,
        physics,
        balance_gains,
        json,
    } = args;
    use rayon::prelude::*;
    check_speed(speed)?;
    let (model, table) = crate::cli::load_default()?;
    let cfg = SimConfig::of(physics);
    let gains = match &balance_gains {
        Some(path) => crate::cli::read_balance_gains(path)?,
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
    let clips = read_clips_at_speed(&files, fps, speed)?;
    let rows: Vec<Result<ClipRuns>> = clips
        .par_iter()
        .map(|clip| {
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
                    1.0 / opts.control_hz,
                    &gains,
                )?;
                let (s, _) = episode::replay(&model, &table, &cfg, tracker.as_mut(), clip, &opts)?;
                out.push((ti, clip.name.clone(), clip.duration().min(opts.seconds), s));
            }
            let demand = episode::replay_reference_demand(
                &model,
                clip,
                opts.seconds,
                &DemandOptions::default(),
            );
            Ok((out, demand.first_infeasible_s))
        })
        .collect();
    let mut tallies = vec![Tally::default(); trackers.len()];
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
            tallies[ti].add(&s, duration, infeasible_at);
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
            clips.len(),
            cfg.name
        );
        for (kind, tally) in trackers.iter().zip(&mut tallies) {
            tally.print(*kind);
        }
    }
    Ok(())
}

/// `wbumi bench-ik`.
pub fn bench_ik(args: BenchIkArgs) -> Result<()> {
    let BenchIkArgs {
        motion,
        fps,
        frames,
        json,
    } = args;
    let (model, table) = crate::cli::load_default()?;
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
    Ok(())
}
