//! The benchmark suite: scenarios × variants × rollouts, run in parallel (rayon), summarized
//! as the paper does (each metric averaged over a rollout's frames, then mean ± std across
//! rollouts; success rates with 95 % Wilson intervals), written atomically to
//! `results/<suite>/` as `summary.json`, `rollouts.csv`, `REPORT.md`, `timing.json` and SVG
//! plots. `summary.json` and `rollouts.csv` hold no wall times, so the same seeds give the
//! same bytes whatever the thread count.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::control::TrackerKind;
use crate::deploy::{run_rollout, RolloutResult, RolloutSetup, Variant};
use crate::metrics::aggregate::{SuccessRate, Summary};
use crate::robot::{ActuatorTable, RobotModel};
use crate::scenario::{find_scenario, Scenario};
use crate::sim::SimConfig;

/// Errors of the suite.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    /// A suite or results file could not be read or written.
    #[error("{file}: {message}")]
    File {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A suite field is invalid.
    #[error("{file}: {field}: {message}")]
    Invalid {
        /// The file.
        file: PathBuf,
        /// The field.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A scenario of the suite failed to load.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
}

/// A suite file (`scenarios/suites/<name>.toml`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SuiteSpec {
    /// Suite name (the results folder).
    pub name: String,
    /// Scenario names or files.
    pub scenarios: Vec<String>,
    /// Variant names.
    pub variants: Vec<String>,
    /// Rollouts per scenario and variant.
    pub rollouts: usize,
    /// Suite seed.
    #[serde(default)]
    pub seed: u64,
    /// Physics preset.
    #[serde(default = "default_physics")]
    pub physics: String,
    /// Tracker.
    #[serde(default = "default_tracker")]
    pub tracker: TrackerKind,
    /// Gains of the balance tracker (a `[balance_gains]` table of
    /// [`crate::control::BalanceGains`] fields; the ones it leaves out keep their defaults);
    /// none: the defaults. Only with `tracker = "balance"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub balance_gains: Option<crate::control::BalanceGains>,
    /// Regression tolerances for `wbumi compare` and the CI gate.
    #[serde(default)]
    pub tolerance: Tolerance,
}

fn default_physics() -> String {
    "fast".into()
}

fn default_tracker() -> TrackerKind {
    TrackerKind::Pd
}

/// When a cell counts as regressed against a baseline: a metric mean grows by more than
/// `max(absolute, relative · |baseline|)` in its unit, or a success rate drops by more than
/// `success_drop` (absolute).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Tolerance {
    /// Relative growth allowed.
    pub relative: f64,
    /// Absolute growth allowed (metric units: cm, cm/s, deg).
    pub absolute: f64,
    /// Success-rate drop allowed.
    pub success_drop: f64,
}

impl Default for Tolerance {
    fn default() -> Self {
        Self {
            relative: 0.10,
            absolute: 0.05,
            success_drop: 0.2,
        }
    }
}

/// The folder of the shipped suites.
pub fn suite_dir() -> PathBuf {
    crate::scenario::scenario_dir().join("suites")
}

impl SuiteSpec {
    /// Loads a suite by name (`scenarios/suites/<name>.toml`) or path.
    pub fn find(name_or_path: &str) -> Result<Self, SuiteError> {
        let p = Path::new(name_or_path);
        let file = if p.extension().is_some_and(|e| e == "toml") {
            p.to_path_buf()
        } else {
            suite_dir().join(format!("{name_or_path}.toml"))
        };
        let text = std::fs::read_to_string(&file).map_err(|e| SuiteError::File {
            file: file.clone(),
            message: e.to_string(),
        })?;
        let spec: SuiteSpec = toml::from_str(&text).map_err(|e| SuiteError::File {
            file: file.clone(),
            message: e.to_string().trim_end().to_string(),
        })?;
        spec.validate(&file)?;
        Ok(spec)
    }

    /// Checks the suite's fields (at least one rollout and scenario, known variants and
    /// physics preset, balance gains that fit the tracker); errors name `file` and the field.
    pub fn validate(&self, file: &Path) -> Result<(), SuiteError> {
        let bad = |field: &str, message: String| SuiteError::Invalid {
            file: file.to_path_buf(),
            field: field.into(),
            message,
        };
        if self.rollouts == 0 {
            return Err(bad("rollouts", "must be at least 1".into()));
        }
        if self.scenarios.is_empty() {
            return Err(bad("scenarios", "must name at least one scenario".into()));
        }
        for (i, v) in self.variants.iter().enumerate() {
            Variant::named(v).map_err(|e| bad(&format!("variants[{i}]"), e.to_string()))?;
        }
        if SimConfig::preset(&self.physics).is_none() {
            return Err(bad(
                "physics",
                format!("unknown preset \"{}\"", self.physics),
            ));
        }
        self.check_balance_gains()
            .map_err(|(field, message)| bad(&field, message))
    }

    /// Whether the suite's balance gains fit its tracker and are valid
    /// ([`crate::control::BalanceGains::check`]); the error is (field, what is wrong).
    pub fn check_balance_gains(&self) -> Result<(), (String, String)> {
        let Some(g) = &self.balance_gains else {
            return Ok(());
        };
        if !self.tracker.uses_balance_gains() {
            return Err((
                "balance_gains".into(),
                format!(
                    "set, but the tracker is `{}`, not `balance` or `tsid`",
                    tracker_name(self.tracker)
                ),
            ));
        }
        g.check()
            .map_err(|(field, message)| (format!("balance_gains.{field}"), message))
    }
}

/// The seed of rollout `index` of `scenario` in a suite seeded `suite_seed`. It does not
/// depend on the variant, so every method meets the same planner noise and initial state in
/// rollout `index` (paired comparisons).
pub fn rollout_seed(suite_seed: u64, scenario: &str, index: usize) -> u64 {
    // FNV-1a over the name, then splitmix64 of the mix
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in scenario.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    let mut z = h
        ^ suite_seed.wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ (index as u64).wrapping_mul(0xd1b5_4a32_d192_ed03);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The metrics of the report, in table order: (key, row label).
pub const METRICS: [(&str, &str); 6] = [
    ("ee_pos_cm", "EE pos. (cm)"),
    ("ee_vel_cm_s", "EE vel. (cm/s)"),
    ("ee_orient_deg", "EE orient. (deg)"),
    ("foot_slip_cm_s", "Foot slip (cm/s)"),
    ("mpjpe_cm", "Root-rel. MPJPE (cm)"),
    ("joint_rot_deg", "Joint rot. err. (deg)"),
];

/// The summary of one scenario × variant cell.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CellSummary {
    /// Scenario.
    pub scenario: String,
    /// Variant.
    pub variant: String,
    /// Variant's column label.
    pub label: String,
    /// Rollouts run.
    pub rollouts: usize,
    /// Rollouts that ran to their end (no fall, blow-up, error or panic).
    pub completed: usize,
    /// Task success.
    pub success: SuccessRate,
    /// Stayed upright throughout.
    pub upright: SuccessRate,
    /// Per metric: mean ± std over the rollouts that produced it (none where no rollout did,
    /// or the metric does not apply).
    pub metrics: BTreeMap<String, Option<Summary>>,
    /// Failure reasons (first word group) and their counts.
    pub failures: BTreeMap<String, usize>,
    /// FID of the executed whole-body motions of the cell's rollouts against the scenario's
    /// recorded motion (scenarios with a `[motion]` clip and the shipped encoder only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fid: Option<f64>,
}

/// A suite's results.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SuiteSummary {
    /// The suite as run.
    pub suite: SuiteSpec,
    /// wbumi version.
    pub version: String,
    /// One entry per scenario × variant, in suite order.
    pub cells: Vec<CellSummary>,
}

/// Wall-time figures of a run (kept out of the deterministic files).
#[derive(Debug, Clone, Serialize)]
pub struct SuiteTiming {
    /// Threads used.
    pub threads: usize,
    /// Wall time of the whole suite (s).
    pub wall_s: f64,
    /// Rollouts per wall second.
    pub rollouts_per_s: f64,
    /// Simulated seconds per wall second, all threads together.
    pub sim_s_per_wall_s: f64,
    /// Mean generator wall time per call (ms), per variant.
    pub generator_ms_per_call: BTreeMap<String, f64>,
}

/// Short class of a failure message for the counts ("fell", "bottle outside ...").
fn failure_class(msg: &str) -> String {
    if msg.starts_with("fell") {
        "fell".into()
    } else if msg.starts_with("panic") {
        "panic".into()
    } else if msg.contains("outside its target region") {
        "object outside target".into()
    } else if msg.contains("still held") {
        "object still held".into()
    } else if msg.contains("open (") {
        "drawer not closed".into()
    } else if msg.contains("tilted") {
        "object tilted".into()
    } else if msg.contains("diverged") {
        "physics diverged".into()
    } else {
        msg.split(':')
            .next()
            .unwrap_or(msg)
            .chars()
            .take(40)
            .collect()
    }
}

fn metric_value(r: &RolloutResult, key: &str) -> Option<f64> {
    let m = r.metrics.as_ref()?;
    match key {
        "ee_pos_cm" => Some(m.ee_pos_cm),
        "ee_vel_cm_s" => Some(m.ee_vel_cm_s),
        "ee_orient_deg" => Some(m.ee_orient_deg),
        "foot_slip_cm_s" => Some(m.foot_slip_cm_s),
        "mpjpe_cm" => m.mpjpe_cm,
        "joint_rot_deg" => m.joint_rot_deg,
        _ => None,
    }
    .filter(|v| v.is_finite())
}

/// Summarizes the rollouts of one cell.
pub fn summarize_cell(
    scenario: &str,
    variant: &Variant,
    rollouts: &[&RolloutResult],
) -> CellSummary {
    let n = rollouts.len();
    let successes = rollouts.iter().filter(|r| r.success).count();
    let upright = rollouts.iter().filter(|r| r.upright).count();
    let mut metrics = BTreeMap::new();
    for (key, _) in METRICS {
        let vals: Vec<f64> = rollouts
            .iter()
            .filter_map(|r| metric_value(r, key))
            .collect();
        metrics.insert(key.to_string(), Summary::of("metric", &vals).ok());
    }
    let mut failures = BTreeMap::new();
    for r in rollouts {
        if let Some(f) = &r.failure {
            *failures.entry(failure_class(f)).or_insert(0) += 1;
        }
    }
    let rate = |k| SuccessRate::new(k, n).expect("n > 0");
    CellSummary {
        scenario: scenario.to_string(),
        variant: variant.name.clone(),
        label: variant.label.clone(),
        rollouts: n,
        completed: rollouts.iter().filter(|r| r.completed).count(),
        success: rate(successes),
        upright: rate(upright),
        fid: None,
        metrics,
        failures,
    }
}

/// One rollout with panics caught (a panicking rollout is a failed rollout, the suite goes on).
pub fn run_rollout_caught(setup: &RolloutSetup<'_>, index: usize) -> RolloutResult {
    let caught =
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_rollout(setup, None)));
    let mut r = caught.unwrap_or_else(|p| {
        let msg = p
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "unknown".into());
        let mut r = RolloutResult::not_run(setup);
        r.failure = Some(format!("panic: {msg}"));
        r
    });
    r.index = index;
    r
}

/// Everything a suite run produced.
pub struct SuiteRun {
    /// The deterministic summary.
    pub summary: SuiteSummary,
    /// Every rollout, in suite order.
    pub rollouts: Vec<RolloutResult>,
    /// Wall-time figures.
    pub timing: SuiteTiming,
}

/// Runs a suite on `threads` threads (0: all cores), calling `progress(done, total)` after
/// each rollout.
pub fn run_suite(
    spec: &SuiteSpec,
    model: &RobotModel,
    table: &ActuatorTable,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SuiteRun, SuiteError> {
    // a spec built in code, or changed after it was read, is checked as a file is
    spec.validate(Path::new(&format!("suite {}", spec.name)))?;
    let scenarios: Vec<Scenario> = spec
        .scenarios
        .iter()
        .map(|s| find_scenario(s))
        .collect::<Result<_, _>>()?;
    let variants: Vec<Variant> = spec
        .variants
        .iter()
        .map(|v| Variant::named(v).expect("validated"))
        .collect();
    let sim = SimConfig::preset(&spec.physics).expect("validated");
    let mut jobs = Vec::new();
    for (si, _) in scenarios.iter().enumerate() {
        for (vi, _) in variants.iter().enumerate() {
            for i in 0..spec.rollouts {
                jobs.push((si, vi, i));
            }
        }
    }
    let total = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| SuiteError::File {
            file: PathBuf::from("<thread pool>"),
            message: e.to_string(),
        })?;
    // the recorded motions' FID features (scenarios with a clip, when the encoder loads)
    let encoder = scenarios
        .iter()
        .any(|s| s.loaded_motion.is_some())
        .then(|| crate::fid::MotionEncoder::load(&crate::fid::default_encoder_dir()).ok())
        .flatten();
    let reference_features: Vec<Option<Vec<f64>>> = scenarios
        .iter()
        .map(|s| {
            let (e, m) = (encoder.as_ref()?, s.loaded_motion.as_deref()?);
            let m = m.resample(crate::generator::FPS).ok()?;
            let n = ((s.duration_s * m.fps) as usize + 1).min(m.len());
            let frames: Vec<_> = (0..n).map(|k| m.frame(k)).collect();
            e.clip_embedding(&frames).ok()
        })
        .collect();
    let clock = Instant::now();
    let run: Vec<(RolloutResult, Option<Vec<f64>>)> = pool.install(|| {
        jobs.par_iter()
            .map(|&(si, vi, i)| {
                let sc = &scenarios[si];
                let setup = RolloutSetup {
                    model,
                    table,
                    sim: &sim,
                    tracker: spec.tracker,
                    balance_gains: spec.balance_gains.as_ref(),
                    scenario: sc,
                    variant: &variants[vi],
                    seed: rollout_seed(spec.seed, &sc.name, i),
                    control_hz: 50.0,
                };
                let mut r = run_rollout_caught(&setup, i);
                let feature = match (&encoder, &reference_features[si]) {
                    (Some(e), Some(_)) => e.clip_embedding(&r.executed).ok(),
                    _ => None,
                };
                r.executed = Vec::new();
                let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(d, total);
                (r, feature)
            })
            .collect()
    });
    let (rollouts, features): (Vec<RolloutResult>, Vec<Option<Vec<f64>>>) = run.into_iter().unzip();
    let wall_s = clock.elapsed().as_secs_f64();
    let mut cells = Vec::new();
    for sc in &scenarios {
        for v in &variants {
            let rs: Vec<&RolloutResult> = rollouts
                .iter()
                .filter(|r| r.scenario == sc.name && r.variant == v.name)
                .collect();
            let mut cell = summarize_cell(&sc.name, v, &rs);
            if let Some(reference) = scenarios
                .iter()
                .position(|s| s.name == sc.name)
                .and_then(|si| reference_features[si].as_ref())
            {
                // rollouts that fell before one FID window have no feature
                let exec: Vec<Vec<f64>> = rollouts
                    .iter()
                    .zip(&features)
                    .filter(|(r, _)| r.scenario == sc.name && r.variant == v.name)
                    .filter_map(|(_, f)| f.clone())
                    .collect();
                let refs = vec![reference.clone(); exec.len()];
                cell.fid = crate::fid::fid(&exec, &refs).ok();
            }
            cells.push(cell);
        }
    }
    let mut generator_ms_per_call = BTreeMap::new();
    for v in &variants {
        let (mut s, mut n) = (0.0, 0usize);
        for r in rollouts
            .iter()
            .filter(|r| r.variant == v.name && r.generator_calls > 0)
        {
            s += r.generator_wall_s;
            n += 1;
        }
        if n > 0 {
            generator_ms_per_call.insert(v.name.clone(), 1e3 * s / n as f64);
        }
    }
    let sim_s: f64 = rollouts.iter().map(|r| r.sim_seconds).sum();
    let timing = SuiteTiming {
        threads: pool.current_num_threads(),
        wall_s,
        rollouts_per_s: total as f64 / wall_s.max(1e-9),
        sim_s_per_wall_s: sim_s / wall_s.max(1e-9),
        generator_ms_per_call,
    };
    Ok(SuiteRun {
        summary: SuiteSummary {
            suite: spec.clone(),
            version: env!("CARGO_PKG_VERSION").into(),
            cells,
        },
        rollouts,
        timing,
    })
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SuiteError> {
    crate::motion::write_atomic(path, bytes).map_err(|e| SuiteError::File {
        file: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// `rollouts.csv`: one row per rollout (no wall times).
pub fn rollouts_csv(rollouts: &[RolloutResult]) -> String {
    let mut s = String::from("scenario,variant,index,seed,success,upright,completed,fall_time_s,missed_grasps,generator_calls,sim_seconds");
    for (k, _) in METRICS {
        s.push(',');
        s.push_str(k);
    }
    s.push_str(",failure\n");
    let opt = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.6}"));
    for r in rollouts {
        let _ = write!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{:.3}",
            r.scenario,
            r.variant,
            r.index,
            r.seed,
            r.success,
            r.upright,
            r.completed,
            opt(r.fall_time_s),
            r.missed_grasps,
            r.generator_calls,
            r.sim_seconds
        );
        for (k, _) in METRICS {
            s.push(',');
            s.push_str(&opt(metric_value(r, k)));
        }
        let f = r.failure.clone().unwrap_or_default().replace('"', "'");
        let _ = writeln!(s, ",\"{f}\"");
    }
    s
}

/// The paper's figures for Table `tab:tracker-execution` (shelf PnP), for reference:
/// (metric, IK (ref.), Direct EE-WBC, WB-UMI w/o feedback, WB-UMI full) as "mean ± std".
pub const PAPER_SHELF_TABLE: [(&str, [&str; 4]); 5] = [
    (
        "EE vel. (cm/s)",
        ["5.40 ± 0.50", "17.49 ± 6.50", "7.85 ± 1.02", "8.36 ± 1.11"],
    ),
    (
        "EE orient. (deg)",
        [
            "12.47 ± 1.17",
            "38.89 ± 16.41",
            "6.76 ± 0.50",
            "4.97 ± 0.47",
        ],
    ),
    (
        "Foot slip (cm/s)",
        ["2.30 ± 1.30", "7.05 ± 10.55", "0.87 ± 0.54", "0.96 ± 0.63"],
    ),
    (
        "Root-rel. MPJPE (cm)",
        ["2.00 ± 0.20", "--", "2.36 ± 0.20", "1.73 ± 0.16"],
    ),
    (
        "Joint rot. err. (deg)",
        ["7.28 ± 0.46", "--", "4.33 ± 0.31", "2.65 ± 0.16"],
    ),
];

/// A tracker's name as suite files spell it (`pd`, `balance`).
fn tracker_name(tracker: TrackerKind) -> String {
    let quoted = serde_json::to_string(&tracker).unwrap_or_default();
    quoted.trim_matches('"').to_string()
}

/// The tracker's name in backticks, with the balance gains that differ from the defaults
/// when the suite sets them (`` `balance` with `k_dcm = 0.8` ``).
fn tracker_label(spec: &SuiteSpec) -> String {
    let mut label = format!("`{}`", tracker_name(spec.tracker));
    if let Some(g) = &spec.balance_gains {
        let (Ok(serde_json::Value::Object(set)), Ok(serde_json::Value::Object(default))) = (
            serde_json::to_value(g),
            serde_json::to_value(crate::control::BalanceGains::default()),
        ) else {
            return label;
        };
        let changed: Vec<String> = set
            .iter()
            .filter(|(k, v)| default.get(*k) != Some(*v))
            .map(|(k, v)| format!("{k} = {v}"))
            .collect();
        if changed.is_empty() {
            label.push_str(" (its default gains)");
        } else {
            label.push_str(&format!(" with `{}`", changed.join(", ")));
        }
    }
    label
}

/// `REPORT.md`: per scenario the paper's table layout (metric rows, method columns,
/// mean ± std, lowest mean in bold), then success rates with 95 % intervals.
pub fn report_markdown(summary: &SuiteSummary, timing: Option<&SuiteTiming>) -> String {
    let mut s = String::new();
    let spec = &summary.suite;
    let _ = writeln!(s, "# wbumi bench: suite `{}`\n", spec.name);
    let _ = writeln!(
        s,
        "{} rollouts per cell; physics `{}`, tracker {}, seed {}; wbumi {}. Metrics are averaged over each rollout's 50 Hz control ticks (up to a fall), then mean ± sample std across rollouts; lowest mean in bold. EE errors are against the anchored DP-stand-in targets; MPJPE and joint error against each method's own reference (they do not apply to `direct-ee`, which has none). Where a scenario has a recorded motion, FID compares the clip features (frozen encoder `models/fid`) of the rollouts' executed motions with the clip's (a point mass: FID = ‖μ − f_clip‖² + tr Σ).\n",
        spec.rollouts, spec.physics, tracker_label(spec), spec.seed, summary.version
    );
    let mut scenarios: Vec<&str> = Vec::new();
    for c in &summary.cells {
        if !scenarios.contains(&c.scenario.as_str()) {
            scenarios.push(&c.scenario);
        }
    }
    for sc in &scenarios {
        let cells: Vec<&CellSummary> = summary.cells.iter().filter(|c| &c.scenario == sc).collect();
        let _ = writeln!(s, "## {sc}\n");
        let _ = write!(s, "| Metric (↓) |");
        for c in &cells {
            let _ = write!(s, " {} |", c.label);
        }
        let _ = write!(s, "\n|---|");
        for _ in &cells {
            s.push_str("---:|");
        }
        s.push('\n');
        for (key, label) in METRICS {
            let best = cells
                .iter()
                .filter_map(|c| c.metrics.get(key).cloned().flatten().map(|m| m.mean))
                .fold(f64::INFINITY, f64::min);
            let _ = write!(s, "| {label} |");
            for c in &cells {
                match c.metrics.get(key).cloned().flatten() {
                    Some(m) if m.mean == best && cells.len() > 1 => {
                        let _ = write!(s, " **{:.2} ± {:.2}** |", m.mean, m.std_sample);
                    }
                    Some(m) => {
                        let _ = write!(s, " {:.2} ± {:.2} |", m.mean, m.std_sample);
                    }
                    None => s.push_str(" -- |"),
                }
            }
            s.push('\n');
        }
        if cells.iter().any(|c| c.fid.is_some()) {
            let best = cells
                .iter()
                .filter_map(|c| c.fid)
                .fold(f64::INFINITY, f64::min);
            s.push_str("| FID vs the recorded motion |");
            for c in &cells {
                let fmt = |f: f64| {
                    if f < 1e-3 {
                        format!("{f:.1e}")
                    } else {
                        format!("{f:.4}")
                    }
                };
                match c.fid {
                    Some(f) if f == best && cells.len() > 1 => {
                        let _ = write!(s, " **{}** |", fmt(f));
                    }
                    Some(f) => {
                        let _ = write!(s, " {} |", fmt(f));
                    }
                    None => s.push_str(" -- |"),
                }
            }
            s.push('\n');
        }
        let _ = write!(s, "| Success (95% CI) |");
        for c in &cells {
            let r = &c.success;
            let _ = write!(
                s,
                " {}/{} ({:.0}%; {:.0}–{:.0}%) |",
                r.successes,
                r.n,
                100.0 * r.rate,
                100.0 * r.ci95_low,
                100.0 * r.ci95_high
            );
        }
        let _ = write!(s, "\n| Upright |");
        for c in &cells {
            let _ = write!(s, " {}/{} |", c.upright.successes, c.upright.n);
        }
        s.push_str("\n\n");
        let fails: Vec<String> = cells
            .iter()
            .filter(|c| !c.failures.is_empty())
            .map(|c| {
                let list: Vec<String> = c
                    .failures
                    .iter()
                    .map(|(k, n)| format!("{k} ×{n}"))
                    .collect();
                format!("`{}`: {}", c.variant, list.join(", "))
            })
            .collect();
        if !fails.is_empty() {
            let _ = writeln!(s, "Failures — {}\n", fails.join("; "));
        }
        let _ = writeln!(s, "![{sc}](plots/{sc}.svg)\n");
        if *sc == "shelf_pnp" {
            s.push_str("Paper, Table `tab:tracker-execution` (shelf PnP, SONIC tracker on a real UMI trajectory, 100 repetitions), for reference:\n\n| Metric | IK (ref.) | Direct EE-WBC | WB-UMI w/o feedback | WB-UMI (full) |\n|---|---:|---:|---:|---:|\n");
            for (label, v) in PAPER_SHELF_TABLE {
                let _ = writeln!(s, "| {label} | {} | {} | {} | {} |", v[0], v[1], v[2], v[3]);
            }
            s.push('\n');
        }
    }
    s.push_str("## Success rates\n\n| Scenario |");
    let mut variants: Vec<(&str, &str)> = Vec::new();
    for c in &summary.cells {
        if !variants.iter().any(|(v, _)| *v == c.variant) {
            variants.push((&c.variant, &c.label));
        }
    }
    for (_, l) in &variants {
        let _ = write!(s, " {l} |");
    }
    s.push_str("\n|---|");
    for _ in &variants {
        s.push_str("---:|");
    }
    s.push('\n');
    for sc in &scenarios {
        let _ = write!(s, "| {sc} |");
        for (v, _) in &variants {
            match summary
                .cells
                .iter()
                .find(|c| &c.scenario == sc && c.variant == *v)
            {
                Some(c) => {
                    let r = &c.success;
                    let _ = write!(
                        s,
                        " {:.0}% [{:.0}, {:.0}] |",
                        100.0 * r.rate,
                        100.0 * r.ci95_low,
                        100.0 * r.ci95_high
                    );
                }
                None => s.push_str(" -- |"),
            }
        }
        s.push('\n');
    }
    s.push_str("\nPaper (real robot, WB-UMI hierarchy, 10 trials): drawer closing 9/10, shelf PnP 8/10, ball toss 3/10, Loco-PnP 4/10.\n");
    if let Some(t) = timing {
        let _ = writeln!(
            s,
            "\nWall time {:.1} s on {} threads: {:.2} rollouts/s, {:.1} simulated s per wall s (timing.json).",
            t.wall_s, t.threads, t.rollouts_per_s, t.sim_s_per_wall_s
        );
    }
    s
}

/// An SVG bar chart of one scenario's metrics: one group per metric, one bar per variant,
/// with ±1 std whiskers.
pub fn scenario_plot_svg(summary: &SuiteSummary, scenario: &str) -> String {
    use plotters::prelude::*;
    let cells: Vec<&CellSummary> = summary
        .cells
        .iter()
        .filter(|c| c.scenario == scenario)
        .collect();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 420)).into_drawing_area();
        let _ = root.fill(&WHITE);
        let ymax = cells
            .iter()
            .flat_map(|c| c.metrics.values().flatten().map(|m| m.mean + m.std_sample))
            .fold(1.0f64, f64::max)
            * 1.1;
        let groups = METRICS.len();
        let nv = cells.len().max(1);
        let chart = ChartBuilder::on(&root)
            .caption(
                format!("{scenario}: mean ± std over rollouts"),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..groups as f64, 0.0..ymax);
        let Ok(mut chart) = chart else {
            return svg_fallback(scenario);
        };
        let labels: Vec<&str> = METRICS.iter().map(|(_, l)| *l).collect();
        let _ = chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                labels.get(i).map(|l| l.to_string()).unwrap_or_default()
            })
            .y_desc("cm, cm/s or deg")
            .draw();
        let palette = [
            RGBColor(66, 133, 244),
            RGBColor(234, 67, 53),
            RGBColor(251, 188, 5),
            RGBColor(52, 168, 83),
            RGBColor(155, 89, 182),
        ];
        for (vi, c) in cells.iter().enumerate() {
            let color = palette[vi % palette.len()];
            let w = 0.8 / nv as f64;
            let bars: Vec<Rectangle<(f64, f64)>> = METRICS
                .iter()
                .enumerate()
                .filter_map(|(g, (k, _))| {
                    let m = c.metrics.get(*k).cloned().flatten()?;
                    let x0 = g as f64 + 0.1 + vi as f64 * w;
                    Some(Rectangle::new(
                        [(x0, 0.0), (x0 + w * 0.9, m.mean)],
                        color.filled(),
                    ))
                })
                .collect();
            if let Ok(a) = chart.draw_series(bars) {
                a.label(c.label.clone()).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 10, y + 5)], color.filled())
                });
            }
            let whiskers: Vec<PathElement<(f64, f64)>> = METRICS
                .iter()
                .enumerate()
                .filter_map(|(g, (k, _))| {
                    let m = c.metrics.get(*k).cloned().flatten()?;
                    let x = g as f64 + 0.1 + vi as f64 * w + w * 0.45;
                    Some(PathElement::new(
                        vec![
                            (x, (m.mean - m.std_sample).max(0.0)),
                            (x, m.mean + m.std_sample),
                        ],
                        BLACK,
                    ))
                })
                .collect();
            let _ = chart.draw_series(whiskers);
        }
        let _ = chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw();
        let _ = root.present();
    }
    svg
}

fn svg_fallback(scenario: &str) -> String {
    format!("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"300\" height=\"40\"><text x=\"5\" y=\"25\">{scenario}: no data</text></svg>")
}

/// Writes a run's files into `dir` (each atomically).
pub fn write_results(dir: &Path, run: &SuiteRun) -> Result<Vec<PathBuf>, SuiteError> {
    let mut written = Vec::new();
    let mut put = |name: &str, bytes: Vec<u8>| -> Result<(), SuiteError> {
        let p = dir.join(name);
        write_atomic(&p, &bytes)?;
        written.push(p);
        Ok(())
    };
    let mut json = serde_json::to_string_pretty(&run.summary).expect("summary serializes");
    json.push('\n');
    put("summary.json", json.into_bytes())?;
    put("rollouts.csv", rollouts_csv(&run.rollouts).into_bytes())?;
    put(
        "timing.json",
        serde_json::to_string_pretty(&run.timing)
            .expect("timing serializes")
            .into_bytes(),
    )?;
    put(
        "REPORT.md",
        report_markdown(&run.summary, Some(&run.timing)).into_bytes(),
    )?;
    let mut scenarios: Vec<&str> = Vec::new();
    for c in &run.summary.cells {
        if !scenarios.contains(&c.scenario.as_str()) {
            scenarios.push(&c.scenario);
        }
    }
    for sc in scenarios {
        put(
            &format!("plots/{sc}.svg"),
            scenario_plot_svg(&run.summary, sc).into_bytes(),
        )?;
    }
    Ok(written)
}

/// Reads a `summary.json`.
pub fn read_summary(path: &Path) -> Result<SuiteSummary, SuiteError> {
    let text = std::fs::read_to_string(path).map_err(|e| SuiteError::File {
        file: path.to_path_buf(),
        message: e.to_string(),
    })?;
    serde_json::from_str(&text).map_err(|e| SuiteError::File {
        file: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// One compared figure.
#[derive(Debug, Clone, Serialize)]
pub struct Delta {
    /// Scenario.
    pub scenario: String,
    /// Variant.
    pub variant: String,
    /// Metric key or `success`.
    pub metric: String,
    /// Baseline value.
    pub baseline: f64,
    /// New value.
    pub new: f64,
    /// Whether the change is a regression beyond the tolerance.
    pub regression: bool,
}

/// Compares `new` against `baseline` cell by cell; cells or metrics missing from either side
/// are reported as regressions when the baseline has them.
pub fn compare(baseline: &SuiteSummary, new: &SuiteSummary, tol: &Tolerance) -> Vec<Delta> {
    let mut out = Vec::new();
    for b in &baseline.cells {
        let n = new
            .cells
            .iter()
            .find(|c| c.scenario == b.scenario && c.variant == b.variant);
        let Some(n) = n else {
            out.push(Delta {
                scenario: b.scenario.clone(),
                variant: b.variant.clone(),
                metric: "cell missing".into(),
                baseline: b.rollouts as f64,
                new: 0.0,
                regression: true,
            });
            continue;
        };
        out.push(Delta {
            scenario: b.scenario.clone(),
            variant: b.variant.clone(),
            metric: "success".into(),
            baseline: b.success.rate,
            new: n.success.rate,
            regression: n.success.rate < b.success.rate - tol.success_drop,
        });
        for (key, _) in METRICS {
            let bm = b.metrics.get(key).cloned().flatten();
            let nm = n.metrics.get(key).cloned().flatten();
            if let Some(bm) = bm {
                let (new_v, reg) = match nm {
                    Some(nm) => (
                        nm.mean,
                        !(nm.mean <= bm.mean + tol.absolute.max(tol.relative * bm.mean.abs())),
                    ),
                    None => (f64::NAN, true),
                };
                out.push(Delta {
                    scenario: b.scenario.clone(),
                    variant: b.variant.clone(),
                    metric: key.to_string(),
                    baseline: bm.mean,
                    new: new_v,
                    regression: reg,
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deploy::RolloutMetrics;

    fn result(variant: &str, i: usize, ee: f64, success: bool) -> RolloutResult {
        RolloutResult {
            scenario: "s".into(),
            variant: variant.into(),
            index: i,
            seed: 0,
            success,
            upright: true,
            fall_time_s: None,
            failure: (!success).then(|| "bottle at (0, 0, 0) m, outside its target region".into()),
            completed: true,
            metrics: Some(RolloutMetrics {
                ee_pos_cm: ee,
                mpjpe_cm: None,
                ..Default::default()
            }),
            sim_seconds: 1.0,
            generator_calls: 1,
            missed_grasps: 0,
            wall_s: 0.0,
            generator_wall_s: 0.0,
            executed: Vec::new(),
        }
    }

    #[test]
    fn cells_summarize_and_compare_flags_regressions() {
        let v = Variant::named("ik").unwrap();
        let rs = [result("ik", 0, 1.0, true), result("ik", 1, 3.0, false)];
        let refs: Vec<&RolloutResult> = rs.iter().collect();
        let c = summarize_cell("s", &v, &refs);
        let ee = c.metrics["ee_pos_cm"].unwrap();
        assert_eq!(ee.mean, 2.0);
        assert!((ee.std_sample - 2f64.sqrt()).abs() < 1e-12);
        assert!(c.metrics["mpjpe_cm"].is_none());
        assert_eq!(c.success.successes, 1);
        assert_eq!(c.failures["object outside target"], 1);
        let spec = SuiteSpec {
            name: "t".into(),
            scenarios: vec!["s".into()],
            variants: vec!["ik".into()],
            rollouts: 2,
            seed: 0,
            physics: "fast".into(),
            tracker: TrackerKind::Pd,
            balance_gains: None,
            tolerance: Tolerance::default(),
        };
        let base = SuiteSummary {
            suite: spec,
            version: "0".into(),
            cells: vec![c.clone()],
        };
        assert!(compare(&base, &base, &Tolerance::default())
            .iter()
            .all(|d| !d.regression));
        let mut worse = base.clone();
        worse.cells[0]
            .metrics
            .insert("ee_pos_cm".into(), Some(Summary { mean: 2.5, ..ee }));
        let d = compare(&base, &worse, &Tolerance::default());
        assert!(d.iter().any(|d| d.metric == "ee_pos_cm" && d.regression));
        // within tolerance (10 %) is not a regression
        worse.cells[0]
            .metrics
            .insert("ee_pos_cm".into(), Some(Summary { mean: 2.15, ..ee }));
        assert!(compare(&base, &worse, &Tolerance::default())
            .iter()
            .all(|d| !d.regression));
        // NaN never passes
        worse.cells[0].metrics.insert(
            "ee_pos_cm".into(),
            Some(Summary {
                mean: f64::NAN,
                ..ee
            }),
        );
        assert!(compare(&base, &worse, &Tolerance::default())
            .iter()
            .any(|d| d.regression));
        let md = report_markdown(&base, None);
        assert!(md.contains("| EE pos. (cm) | 2.00 ± 1.41 |"), "{md}");
        assert!(scenario_plot_svg(&base, "s").starts_with("<svg"));
    }

    #[test]
    fn seeds_differ_per_scenario_and_index_not_per_variant() {
        let a = rollout_seed(0, "shelf_pnp", 0);
        assert_ne!(a, rollout_seed(0, "shelf_pnp", 1));
        assert_ne!(a, rollout_seed(0, "drawer_close", 0));
        assert_ne!(a, rollout_seed(1, "shelf_pnp", 0));
        assert_eq!(a, rollout_seed(0, "shelf_pnp", 0));
    }
}
