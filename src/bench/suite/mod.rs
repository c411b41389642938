//! The benchmark suite: trackers × scenarios × variants × rollouts, run in parallel (rayon), summarized
//! as the paper does (each metric averaged over a rollout's frames, then mean ± std across
//! rollouts; success rates with 95 % Wilson intervals), written atomically to
//! `results/<suite>/` as `summary.json`, `rollouts.csv`, `REPORT.md`, `timing.json` and SVG
//! plots. `summary.json` and `rollouts.csv` hold no wall times, so the same seeds give the
//! same bytes whatever the thread count.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::bench::provenance::Provenance;
use crate::deploy::{run_rollout, RolloutResult, RolloutSetup, Variant};
use crate::robot::{ActuatorTable, RobotModel};
use crate::scenario::{find_scenario, Scenario};
use crate::sim::SimConfig;

mod journal;
mod paired;
mod report;
mod robustness;
mod spec;
mod summary;

pub use journal::{
    merge_journals, run_slice, Journal, JournalHeader, JournalState, Shard, JOURNAL_FILE,
};
pub use paired::{paired_compare, read_rollouts_csv, PairedDelta, RolloutRow};
pub use report::{report_markdown, scenario_plot_svg, PAPER_SHELF_TABLE};
pub use robustness::{robustness_markdown, split_scenario, UPRIGHT_THRESHOLD};
pub use spec::{
    rollout_seed, suite_dir, Latency, PerturbationCase, SuiteError, SuiteSpec, Tolerance,
    VariantSpec,
};
pub use summary::{
    compare, read_summary, rollouts_csv, summarize_cell, CellSummary, Delta, SuiteSummary,
    SwitchSummary, FALL_AFTER_SWITCH_S, METRICS,
};

/// The control rate of every suite rollout (Hz).
pub const CONTROL_HZ: f64 = 50.0;

/// Wall-time figures of a run (kept out of the deterministic files).
#[derive(Debug, Clone, Serialize)]
pub struct SuiteTiming {
    /// Threads used (the most of any segment).
    pub threads: usize,
    /// The CPU (`/proc/cpuinfo`'s model name; "unknown" elsewhere).
    pub cpu_model: String,
    /// Wall time of the whole suite (s); the sum of the segments' for a resumed or merged run.
    pub wall_s: f64,
    /// Rollouts per wall second (of the segments that finished: a killed process's
    /// rollouts are kept, its wall time is not known).
    pub rollouts_per_s: f64,
    /// Simulated seconds per wall second, all threads together.
    pub sim_s_per_wall_s: f64,
    /// Mean generator wall time per call (ms), per variant: the measured replan latency.
    pub generator_ms_per_call: BTreeMap<String, f64>,
    /// 95th percentile of the generator's wall time per call (ms), per variant.
    pub generator_ms_p95: BTreeMap<String, f64>,
    /// The processes that ran the rollouts (one; several for a resumed or merged run, whose
    /// wall time above is their sum).
    pub segments: Vec<SegmentTiming>,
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
        r.failure = Some(crate::deploy::RolloutFailure::Panic { message: msg });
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

/// One rollout of a suite as a run keeps it (in its journal, for resuming and merging):
/// its place in the suite's job order, its result and its FID feature.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct RolloutRecord {
    /// Its index in the suite's job order (tracker, scenario, variant, rollout).
    pub job: usize,
    /// The result (without its executed motion).
    pub rollout: RolloutResult,
    /// The executed motion's FID feature (scenarios with a clip; none when it fell before one window).
    #[serde(default)]
    pub feature: Option<Vec<f64>>,
    /// The rollout's wall time (s); not part of the deterministic files.
    #[serde(default)]
    pub wall_s: f64,
    /// The generator's wall time of each call (s); not part of the deterministic files.
    #[serde(default)]
    pub generator_call_wall_s: Vec<f64>,
}

/// One process's share of a run: the rollouts it ran and its wall time.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct SegmentTiming {
    /// The slice it ran (`K/N`).
    pub shard: String,
    /// Threads used.
    pub threads: usize,
    /// The CPU.
    pub cpu_model: String,
    /// Rollouts it ran.
    pub rollouts: usize,
    /// Its wall time (s).
    pub wall_s: f64,
}

/// A suite resolved before its first rollout: scenarios, variants, physics, the FID
/// references and the provenance, and the jobs in suite order (tracker, scenario, variant,
/// rollout).
pub struct SuitePlan {
    /// The suite.
    pub spec: SuiteSpec,
    scenarios: Vec<Scenario>,
    variants: Vec<Variant>,
    sim: SimConfig,
    encoder: Option<crate::fid::MotionEncoder>,
    reference_features: Vec<Option<Vec<f64>>>,
    /// What the run reads: the checkout, the inputs' hashes, the resolved parameters.
    pub provenance: Provenance,
}

/// One job of a plan: indices into the suite's trackers, scenarios and variants, and the
/// rollout's index in its cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Job {
    /// Index into `spec.trackers`.
    pub tracker: usize,
    /// Index into `spec.scenarios`.
    pub scenario: usize,
    /// Index into `spec.variants`.
    pub variant: usize,
    /// The rollout's index in its cell.
    pub index: usize,
}

impl SuitePlan {
    /// Resolves `spec` (checked as a file is); `suite_files` (the suite file and any gains
    /// file it was read with) are hashed into the provenance with the inputs the suite reads.
    pub fn new(spec: &SuiteSpec, suite_files: &[PathBuf]) -> Result<Self, SuiteError> {
        // a spec built in code, or changed after it was read, is checked as a file is
        spec.validate(Path::new(&format!("suite {}", spec.name)))?;
        let scenarios = perturbed_scenarios(
            spec,
            spec.scenarios
                .iter()
                .map(|s| find_scenario(s))
                .collect::<Result<_, _>>()?,
        )?;
        let variants: Vec<Variant> = spec
            .variants
            .iter()
            .map(|v| spec.variant(v).expect("validated"))
            .collect();
        let sim = SimConfig::of(spec.physics);
        // the recorded motions' FID features (scenarios with a clip, when the encoder loads)
        let encoder = scenarios
            .iter()
            .any(|s| s.loaded_motion.is_some())
            .then(|| crate::fid::MotionEncoder::load(&crate::fid::default_encoder_dir()).ok())
            .flatten();
        let reference_features = recorded_features(&scenarios, encoder.as_ref());
        // before the rollouts: the files as they were read, not as they are after an hour
        let mut provenance = suite_provenance(spec, &scenarios, &variants, &sim);
        for f in suite_files {
            provenance.add_file(f);
        }
        Ok(Self {
            spec: spec.clone(),
            scenarios,
            variants,
            sim,
            encoder,
            reference_features,
            provenance,
        })
    }

    /// The number of rollouts in the suite.
    pub fn job_count(&self) -> usize {
        let s = &self.spec;
        s.trackers.len() * self.scenarios.len() * s.variants.len() * s.rollouts
    }

    /// Job `j` of the suite order.
    pub fn job(&self, j: usize) -> Job {
        let s = &self.spec;
        let index = j % s.rollouts;
        let rest = j / s.rollouts;
        let variant = rest % s.variants.len();
        let rest = rest / s.variants.len();
        Job {
            tracker: rest / self.scenarios.len(),
            scenario: rest % self.scenarios.len(),
            variant,
            index,
        }
    }

    /// The scenarios the cells run (each scenario under each perturbation, when the suite
    /// declares some), in suite order.
    pub fn scenarios(&self) -> &[Scenario] {
        &self.scenarios
    }

    /// The variants, in suite order.
    pub fn variants(&self) -> &[Variant] {
        &self.variants
    }

    /// Job `j` in words: `tracker/scenario/variant #index`.
    pub fn describe_job(&self, j: usize) -> String {
        let job = self.job(j);
        format!(
            "{}/{}/{} #{}",
            self.spec.trackers[job.tracker].name(),
            self.scenarios[job.scenario].name,
            self.variants[job.variant].name,
            job.index
        )
    }

    /// Runs the jobs `jobs` on `threads` threads (0: all cores), calling `on_done(record,
    /// done, total)` after each rollout; an error from it (a journal that cannot be written)
    /// stops the run (the rollouts not yet started are skipped) and is returned. Records come
    /// back in the order of `jobs`.
    pub fn run_jobs(
        &self,
        model: &RobotModel,
        table: &ActuatorTable,
        jobs: &[usize],
        threads: usize,
        on_done: &(dyn Fn(&RolloutRecord, usize, usize) -> Result<(), SuiteError> + Sync),
    ) -> Result<(Vec<RolloutRecord>, usize), SuiteError> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| SuiteError::File {
                file: PathBuf::from("<thread pool>"),
                message: e.to_string(),
            })?;
        let total = jobs.len();
        let done = std::sync::atomic::AtomicUsize::new(0);
        let first_error = std::sync::Mutex::new(None::<SuiteError>);
        let stopped = std::sync::atomic::AtomicBool::new(false);
        let records: Vec<Option<RolloutRecord>> = pool.install(|| {
            jobs.par_iter()
                .map(|&j| {
                    if stopped.load(std::sync::atomic::Ordering::Relaxed) {
                        return None;
                    }
                    let record = self.run_job(model, table, j);
                    let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                    if let Err(e) = on_done(&record, d, total) {
                        stopped.store(true, std::sync::atomic::Ordering::Relaxed);
                        first_error.lock().expect("not poisoned").get_or_insert(e);
                    }
                    Some(record)
                })
                .collect()
        });
        if let Some(e) = first_error.into_inner().expect("not poisoned") {
            return Err(e);
        }
        Ok((
            records
                .into_iter()
                .map(|r| r.expect("not stopped"))
                .collect(),
            pool.current_num_threads(),
        ))
    }

    /// Runs one job (panics caught).
    pub fn run_job(&self, model: &RobotModel, table: &ActuatorTable, j: usize) -> RolloutRecord {
        let job = self.job(j);
        let sc = &self.scenarios[job.scenario];
        let setup = RolloutSetup {
            model,
            table,
            sim: &self.sim,
            tracker: self.spec.trackers[job.tracker],
            balance_gains: self.spec.balance_gains.as_ref(),
            scenario: sc,
            variant: &self.variants[job.variant],
            seed: rollout_seed(self.spec.seed, sc.seed_name(), job.index),
            control_hz: CONTROL_HZ,
        };
        let mut r = run_rollout_caught(&setup, job.index);
        let feature = match (&self.encoder, &self.reference_features[job.scenario]) {
            (Some(e), Some(_)) => e.clip_embedding(&r.executed).ok(),
            _ => None,
        };
        r.executed = Vec::new();
        RolloutRecord {
            job: j,
            wall_s: r.wall_s,
            generator_call_wall_s: r.generator_call_wall_s.clone(),
            rollout: r,
            feature,
        }
    }

    /// The suite's summary from a record of every job (any order; each job exactly once),
    /// with the wall-time figures of the segments that ran them.
    pub fn finish(
        &self,
        mut records: Vec<RolloutRecord>,
        segments: Vec<SegmentTiming>,
    ) -> Result<SuiteRun, SuiteError> {
        records.sort_by_key(|r| r.job);
        let expected = self.job_count();
        let covered =
            records.len() == expected && records.iter().enumerate().all(|(i, r)| r.job == i);
        if !covered {
            return Err(SuiteError::Invalid {
                file: PathBuf::from(format!("suite {}", self.spec.name)),
                field: "rollouts".into(),
                message: format!(
                    "{} records for {expected} rollouts: each rollout must be recorded exactly once",
                    records.len()
                ),
            });
        }
        let (rollouts, features): (Vec<RolloutResult>, Vec<Option<Vec<f64>>>) = records
            .into_iter()
            .map(|mut r| {
                r.rollout.wall_s = r.wall_s;
                r.rollout.generator_call_wall_s = r.generator_call_wall_s;
                (r.rollout, r.feature)
            })
            .unzip();
        let mut cells = Vec::new();
        for &tracker in &self.spec.trackers {
            for (si, sc) in self.scenarios.iter().enumerate() {
                for v in &self.variants {
                    let in_cell = |r: &RolloutResult| {
                        r.scenario == sc.name && r.variant == v.name && r.tracker == tracker.name()
                    };
                    let rs: Vec<&RolloutResult> = rollouts.iter().filter(|r| in_cell(r)).collect();
                    let mut cell = summarize_cell(&sc.name, v, tracker, &rs);
                    if let Some(reference) = self.reference_features[si].as_ref() {
                        // rollouts that fell before one FID window have no feature
                        let exec: Vec<Vec<f64>> = rollouts
                            .iter()
                            .zip(&features)
                            .filter(|(r, _)| in_cell(r) && r.measured())
                            .filter_map(|(_, f)| f.clone())
                            .collect();
                        let refs = vec![reference.clone(); exec.len()];
                        cell.fid = crate::fid::fid(&exec, &refs).ok();
                    }
                    cells.push(cell);
                }
            }
        }
        let (generator_ms_per_call, generator_ms_p95) =
            generator_call_ms(&self.variants, &rollouts);
        // the segments' own rollouts (a killed process's rollouts are kept, its time is not)
        let timed = segments
            .iter()
            .map(|s| s.rollouts)
            .sum::<usize>()
            .min(rollouts.len());
        let sim_s: f64 = rollouts.iter().map(|r| r.sim_seconds).sum::<f64>() * timed as f64
            / rollouts.len().max(1) as f64;
        let wall_s: f64 = segments.iter().map(|s| s.wall_s).sum();
        let timing = SuiteTiming {
            threads: segments.iter().map(|s| s.threads).max().unwrap_or(0),
            cpu_model: segments
                .last()
                .map_or_else(cpu_model, |s| s.cpu_model.clone()),
            wall_s,
            rollouts_per_s: timed as f64 / wall_s.max(1e-9),
            sim_s_per_wall_s: sim_s / wall_s.max(1e-9),
            generator_ms_per_call,
            generator_ms_p95,
            segments,
        };
        Ok(SuiteRun {
            summary: SuiteSummary {
                suite: self.spec.clone(),
                version: env!("CARGO_PKG_VERSION").into(),
                cells,
                provenance: Some(self.provenance.clone()),
            },
            rollouts,
            timing,
        })
    }
}

/// Runs a whole suite in this process on `threads` threads (0: all cores), calling
/// `progress(done, total)` after each rollout; nothing is journaled.
pub fn run_suite(
    spec: &SuiteSpec,
    model: &RobotModel,
    table: &ActuatorTable,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SuiteRun, SuiteError> {
    let plan = SuitePlan::new(spec, &[])?;
    let jobs: Vec<usize> = (0..plan.job_count()).collect();
    let clock = Instant::now();
    let (records, threads) = plan.run_jobs(model, table, &jobs, threads, &|_, d, n| {
        progress(d, n);
        Ok(())
    })?;
    let segment = SegmentTiming {
        shard: "1/1".into(),
        threads,
        cpu_model: cpu_model(),
        rollouts: records.len(),
        wall_s: clock.elapsed().as_secs_f64(),
    };
    plan.finish(records, vec![segment])
}

/// Each scenario under each of the suite's perturbations (`<scenario>~<perturbation>`,
/// scenario-major), its own `[perturbations]` overlaid; the scenarios as they are when the
/// suite declares none.
fn perturbed_scenarios(
    spec: &SuiteSpec,
    scenarios: Vec<Scenario>,
) -> Result<Vec<Scenario>, SuiteError> {
    if spec.perturbations.is_empty() {
        return Ok(scenarios);
    }
    let mut out = Vec::new();
    for sc in &scenarios {
        for (i, p) in spec.perturbations.iter().enumerate() {
            let mut copy = sc.clone();
            copy.name = format!("{}~{}", sc.name, p.name);
            copy.perturbations = sc.perturbations.overlaid(&p.with);
            copy.perturbations
                .check(sc.duration_s)
                .map_err(|(field, message)| SuiteError::Invalid {
                    file: sc.file.clone(),
                    field: format!("{field} (with the suite's perturbation[{i}] {:?})", p.name),
                    message,
                })?;
            out.push(copy);
        }
    }
    Ok(out)
}

/// Each scenario's recorded motion as an FID feature (none without a clip or an encoder).
fn recorded_features(
    scenarios: &[Scenario],
    encoder: Option<&crate::fid::MotionEncoder>,
) -> Vec<Option<Vec<f64>>> {
    scenarios
        .iter()
        .map(|s| {
            let (e, m) = (encoder?, s.loaded_motion.as_deref()?);
            let m = m.resample(crate::generator::FPS).ok()?;
            let n = ((s.duration_s * m.fps) as usize + 1).min(m.len());
            let frames: Vec<_> = (0..n).map(|k| m.frame(k)).collect();
            e.clip_embedding(&frames).ok()
        })
        .collect()
}

/// The generator calls' wall time per variant (ms): mean and 95th percentile.
fn generator_call_ms(
    variants: &[Variant],
    rollouts: &[RolloutResult],
) -> (BTreeMap<String, f64>, BTreeMap<String, f64>) {
    let mut mean_ms = BTreeMap::new();
    let mut p95_ms = BTreeMap::new();
    for v in variants {
        let mut calls: Vec<f64> = rollouts
            .iter()
            .filter(|r| r.variant == v.name)
            .flat_map(|r| r.generator_call_wall_s.iter().copied())
            .collect();
        if calls.is_empty() {
            continue;
        }
        calls.sort_by(f64::total_cmp);
        let mean = calls.iter().sum::<f64>() / calls.len() as f64;
        let p95 = calls[((calls.len() - 1) as f64 * 0.95).round() as usize];
        mean_ms.insert(v.name.clone(), 1e3 * mean);
        p95_ms.insert(v.name.clone(), 1e3 * p95);
    }
    (mean_ms, p95_ms)
}

/// The CPU's model name (Linux `/proc/cpuinfo`), for timing figures.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// The provenance of a suite run: the checkout, the files it reads (robot, scenarios and
/// their clips, checkpoint, encoder, policies) and every resolved parameter. The suite file
/// itself is added by whoever read it ([`Provenance::add_file`]).
pub fn suite_provenance(
    spec: &SuiteSpec,
    scenarios: &[Scenario],
    variants: &[Variant],
    sim: &SimConfig,
) -> Provenance {
    use crate::deploy::ReferenceSource;
    let mut p = Provenance::of_checkout();
    p.add_file(&crate::robot::g1_urdf_path());
    p.add_file(&crate::robot::g1_model_dir().join("g1_29dof.toml"));
    for sc in scenarios {
        p.add_file(&sc.file);
        let dir = sc.file.parent().unwrap_or(Path::new("."));
        if let Some(m) = &sc.motion {
            p.add_file(&dir.join(&m.file));
        }
        if let Some(e) = &sc.ee_trajectory {
            p.add_file(&dir.join(e));
        }
    }
    let mut checkpoints: Vec<PathBuf> = variants
        .iter()
        .filter(|v| matches!(v.source, ReferenceSource::Wbumi { .. }))
        .map(Variant::checkpoint_dir)
        .collect();
    checkpoints.dedup();
    for dir in &checkpoints {
        if dir.is_file() {
            p.add_file(dir); // a velocity-field ONNX file
        } else {
            p.add_dir(dir);
        }
    }
    if !checkpoints.is_empty() {
        p.add_parameters(
            "generator.ode_steps",
            &crate::generator::wbumi::infer::ODE_STEPS,
        );
    }
    if scenarios.iter().any(|s| s.motion.is_some()) {
        p.add_dir(&crate::fid::default_encoder_dir());
    }
    if spec.trackers.iter().any(|t| !t.policy_files().is_empty()) {
        p.add_dir(&crate::policy::vendored::holosoma_dir());
    }
    p.add_parameters("physics", sim);
    p.add_parameters("control_hz", &CONTROL_HZ);
    for v in variants {
        p.add_parameters(&format!("variants.{}", v.name), v);
    }
    let gains = spec.balance_gains.clone().unwrap_or_default();
    for &t in &spec.trackers {
        p.add_parameters(
            &format!("trackers.{}", t.name()),
            &crate::trackers::tracker_parameters(t, &gains),
        );
    }
    p
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SuiteError> {
    crate::motion::write_atomic(path, bytes).map_err(|e| SuiteError::File {
        file: path.to_path_buf(),
        message: e.to_string(),
    })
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
    let mut plotted: Vec<(&str, &str)> = Vec::new();
    for c in &run.summary.cells {
        // a perturbed suite: the plots of the unperturbed copies only
        let perturbed = split_scenario(&c.scenario).is_some_and(|(_, p)| {
            run.summary
                .suite
                .perturbations
                .iter()
                .any(|q| q.name == p && !q.with.is_none())
        });
        if !perturbed && !plotted.contains(&(c.tracker.as_str(), c.scenario.as_str())) {
            plotted.push((&c.tracker, &c.scenario));
        }
    }
    for (tracker, sc) in plotted {
        put(
            &report::plot_path(tracker, sc),
            scenario_plot_svg(&run.summary, tracker, sc).into_bytes(),
        )?;
    }
    Ok(written)
}
