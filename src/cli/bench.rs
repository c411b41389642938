//! `wbumi bench` and `wbumi compare`: run a suite (trackers × scenarios × variants ×
//! rollouts), write its results, gate it against a baseline; compare two results.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};

use wbumi::bench::suite::{
    self as bs, Delta, Journal, JournalHeader, JournalState, Shard, SuitePlan, SuiteSpec,
    JOURNAL_FILE,
};
use wbumi::deploy::{RolloutResult, RolloutSetup, RolloutTick};
use wbumi::robot::{ActuatorTable, RobotModel};
use wbumi::sim::SimConfig;
use wbumi::trackers::TrackerKind;

/// `wbumi bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// Suite name (scenarios/suites/<name>.toml: paper, ci) or file.
    #[arg(long, default_value = "paper")]
    suite: String,
    /// Override the rollouts per cell.
    #[arg(long)]
    rollouts: Option<usize>,
    /// Only these variants (default: the suite's).
    #[arg(long, num_args = 1..)]
    variants: Vec<String>,
    /// Only these trackers (default: the suite's).
    #[arg(long, num_args = 1.., value_enum)]
    trackers: Vec<TrackerKind>,
    /// Threads (default: all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Output folder (default: results/<suite>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run only the K-th of N slices of the suite's rollouts (rollout j belongs to slice
    /// j mod N + 1) and journal them in the output folder; `wbumi merge` joins the N
    /// folders into the suite's result.
    #[arg(long, value_name = "K/N")]
    shard: Option<Shard>,
    /// Continue the run (or shard) journaled in DIR: the rollouts it recorded are kept, the
    /// rest run; its suite, overrides and slice come from the journal.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["suite", "rollouts", "variants", "trackers", "out", "shard", "balance_gains", "latency"])]
    resume: Option<PathBuf>,
    /// Compare against this summary.json and fail on regressions beyond the suite's tolerance.
    #[arg(long)]
    baseline: Option<PathBuf>,
    /// Record the K worst rollouts of each cell to <out>/recordings/ (MCAP; .rrd too with the `rerun` feature).
    #[arg(long, default_value_t = 0)]
    record_worst: usize,
    /// Gains of the balance tracker (a TOML file of `BalanceGains` fields; the ones it
    /// leaves out keep their defaults), in place of the suite's `[balance_gains]`; they
    /// are written to summary.json with the suite. Only for a suite with a tracker that uses
    /// them (`balance`, `tsid`, `hybrid`).
    #[arg(long)]
    balance_gains: Option<PathBuf>,
    /// The generator's replan latency in the loop: `paper` (104 ms, simulated,
    /// deterministic) or `measured` (each call's wall time here; not reproducible bit for
    /// bit). Default: the suite's.
    #[arg(long, value_enum)]
    latency: Option<bs::Latency>,
}

/// `wbumi merge`.
#[derive(clap::Args)]
pub struct MergeArgs {
    /// The shards' output folders (each holds its journal.jsonl), every slice once.
    #[arg(required = true)]
    shards: Vec<PathBuf>,
    /// Output folder (default: results/<suite>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Compare against this summary.json and fail on regressions beyond the suite's tolerance.
    #[arg(long)]
    baseline: Option<PathBuf>,
}

/// `wbumi compare`.
#[derive(clap::Args)]
pub struct CompareArgs {
    /// Baseline (with --paired: the one result whose variants are compared).
    baseline: PathBuf,
    /// New results (not with --paired).
    #[arg(required_unless_present = "paired", conflicts_with = "paired")]
    new: Option<PathBuf>,
    /// Compare variant B against variant A in one result (its rollouts.csv), per scenario ×
    /// tracker, on the rollouts (same seeds) where both stayed upright.
    #[arg(long, num_args = 2, value_names = ["A", "B"])]
    paired: Vec<String>,
}

/// The suite of `wbumi bench`'s arguments, overrides applied and checked, and the files it
/// was read from.
fn resolved_suite(args: &BenchArgs) -> Result<(SuiteSpec, Vec<PathBuf>)> {
    let mut spec = SuiteSpec::find(&args.suite)?;
    let mut files = vec![SuiteSpec::file_of(&args.suite)];
    if let Some(path) = &args.balance_gains {
        spec.balance_gains = Some(super::read_balance_gains(path)?);
        files.push(path.clone());
    }
    if let Some(n) = args.rollouts {
        spec.rollouts = n;
    }
    if let Some(l) = args.latency {
        spec.latency = l;
    }
    if !args.variants.is_empty() {
        spec.variants = args.variants.clone();
    }
    if !args.trackers.is_empty() {
        spec.trackers = args.trackers.clone();
    }
    // the overrides are checked as the file's fields are
    spec.validate(Path::new("the command line")).map_err(|e| {
        anyhow!(
            "--suite {} with the command line's overrides: {e}",
            args.suite
        )
    })?;
    Ok((spec, files))
}

/// A new run's journal in `dir`, refusing to overwrite one that is not finished.
fn start_journal(dir: &Path, header: JournalHeader) -> Result<(Journal, JournalState)> {
    if dir.join(JOURNAL_FILE).exists() {
        let unfinished = match JournalState::read(dir) {
            Ok(old) => (!old.missing().is_empty()).then(|| {
                format!(
                    "{} of its slice's rollouts not run yet",
                    old.missing().len()
                )
            }),
            Err(e) => Some(format!("unreadable: {e}")),
        };
        if let Some(why) = unfinished {
            bail!(
                "{} holds an unfinished run ({why}): continue it with `wbumi bench --resume {}`, or remove the journal to start afresh",
                dir.join(JOURNAL_FILE).display(),
                dir.display()
            );
        }
    }
    let journal = Journal::create(dir, &header)?;
    Ok((journal, JournalState::new(dir, header)))
}

/// Runs `wbumi bench`.
pub fn bench(args: BenchArgs) -> Result<()> {
    let (model, table) = super::load_default()?;
    let (plan, state, journal, dir) = if let Some(dir) = &args.resume {
        let state = JournalState::read(dir)?;
        let plan = SuitePlan::new(&state.header.suite, &state.header.suite_files)?;
        state.header.check_plan(&plan, &state.file)?;
        let journal = Journal::reopen(&state)?;
        eprintln!(
            "resuming {} (slice {}): {} rollouts recorded, {} to run",
            dir.display(),
            state.header.shard,
            state.records.len(),
            state.missing().len()
        );
        (plan, state, journal, dir.clone())
    } else {
        if args.shard.is_some_and(|s| s.count > 1)
            && (args.baseline.is_some() || args.record_worst > 0)
        {
            bail!("--baseline and --record-worst apply to the whole suite: give them to `wbumi merge` (baseline) or a whole run, not to one shard");
        }
        let (spec, files) = resolved_suite(&args)?;
        let plan = SuitePlan::new(&spec, &files)?;
        let dir = args
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from("results").join(&spec.name));
        let header = JournalHeader::new(&plan, &files, args.shard.unwrap_or(Shard::WHOLE));
        let (journal, state) = start_journal(&dir, header)?;
        (plan, state, journal, dir)
    };
    let spec = &plan.spec;
    let shard = state.header.shard;
    let todo = state.missing().len();
    let perturbations = match spec.perturbations.len() {
        0 => String::new(),
        n => format!(" x {n} perturbations"),
    };
    eprintln!(
        "bench {}: {} trackers x {} scenarios{perturbations} x {} variants x {} rollouts = {} rollouts{}",
        spec.name,
        spec.trackers.len(),
        spec.scenarios.len(),
        spec.variants.len(),
        spec.rollouts,
        plan.job_count(),
        if shard == Shard::WHOLE {
            String::new()
        } else {
            format!("; slice {shard}: {todo} of them")
        }
    );
    let bar = indicatif::ProgressBar::new(todo as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} rollouts, {elapsed} elapsed, ETA {eta}",
        )
        .expect("template"),
    );
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let (records, segments) = bs::run_slice(
        &plan,
        state,
        &journal,
        &model,
        &table,
        args.threads,
        &|d, n| {
            bar.set_position(d as u64);
            if !tty && (d * 10 / n) != ((d - 1) * 10 / n) {
                eprintln!("  {d}/{n} rollouts");
            }
        },
    )?;
    bar.finish_and_clear();
    if shard.count > 1 {
        println!(
            "slice {shard}: {} rollouts recorded in {}; join the {} slices with `wbumi merge`",
            records.len(),
            dir.join(JOURNAL_FILE).display(),
            shard.count
        );
        return Ok(());
    }
    let run = plan.finish(records, segments)?;
    write_and_report(&run, &dir, args.baseline.as_deref())?;
    if args.record_worst > 0 {
        record_worst_rollouts(
            &model,
            &table,
            &plan,
            &run.rollouts,
            args.record_worst,
            &dir.join("recordings"),
        )?;
    }
    Ok(())
}

/// Runs `wbumi merge`.
pub fn merge(args: MergeArgs) -> Result<()> {
    let (header, records, segments) = bs::merge_journals(&args.shards)?;
    let plan = SuitePlan::new(&header.suite, &header.suite_files)?;
    // the shards ran the rollouts (their commit is the result's); this process only
    // summarizes them, with the same inputs and parameters
    header.check_inputs(&plan, Path::new("merge (this checkout)"))?;
    let mut plan = plan;
    plan.provenance = header.provenance.clone();
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("results").join(&header.suite.name));
    eprintln!(
        "merge {}: {} slices, {} rollouts",
        header.suite.name,
        header.shard.count,
        records.len()
    );
    let run = plan.finish(records, segments)?;
    write_and_report(&run, &dir, args.baseline.as_deref())
}

/// Writes a finished run's files into `dir`, prints its cells and, with a baseline, gates it.
fn write_and_report(run: &bs::SuiteRun, dir: &Path, baseline: Option<&Path>) -> Result<()> {
    for p in bs::write_results(dir, run)? {
        println!("wrote {}", p.display());
    }
    let total = run.rollouts.len();
    println!(
        "{total} rollouts in {:.1} s on {} threads ({} segments): {:.2} rollouts/s, {:.1} simulated s per wall s",
        run.timing.wall_s,
        run.timing.threads,
        run.timing.segments.len(),
        run.timing.rollouts_per_s,
        run.timing.sim_s_per_wall_s
    );
    for c in &run.summary.cells {
        let ee = c.metrics["ee_pos_cm"].map_or("--".into(), |m| {
            format!("{:.2} ± {:.2}", m.mean, m.std_sample)
        });
        println!(
            "  {:11} {:14} {:18} success {:3}/{:<3} upright {:3}/{:<3} EE pos {} cm",
            c.tracker,
            c.scenario,
            c.variant,
            c.success.successes,
            c.success.n,
            c.upright.successes,
            c.upright.n,
            ee
        );
    }
    if let Some(b) = baseline {
        let base = bs::read_summary(b)?;
        print_provenance_differences(&base, &run.summary);
        let deltas = bs::compare(&base, &run.summary, &run.summary.suite.tolerance);
        print_deltas(&deltas);
        let n = deltas.iter().filter(|d| d.regression).count();
        if n > 0 {
            bail!("{n} regressions against {}", b.display());
        }
        println!("no regressions against {}", b.display());
    }
    Ok(())
}

/// Runs `wbumi compare`.
pub fn compare(args: CompareArgs) -> Result<()> {
    let path = |p: PathBuf| {
        if p.is_dir() {
            p.join("summary.json")
        } else {
            p
        }
    };
    if let [a, b] = args.paired.as_slice() {
        return compare_paired(&args.baseline, a, b);
    }
    let new = args
        .new
        .context("compare needs a second result (or --paired A B)")?;
    let (bp, np) = (path(args.baseline), path(new));
    let base = bs::read_summary(&bp)?;
    let new = bs::read_summary(&np)?;
    print_provenance_differences(&base, &new);
    let deltas = bs::compare(&base, &new, &new.suite.tolerance);
    print_deltas(&deltas);
    let n = deltas.iter().filter(|d| d.regression).count();
    if n > 0 {
        bail!(
            "{n} regressions of {} against {}",
            np.display(),
            bp.display()
        );
    }
    Ok(())
}

/// `wbumi compare RESULT --paired A B`.
fn compare_paired(result: &Path, a: &str, b: &str) -> Result<()> {
    let csv = if result.is_dir() {
        result.join("rollouts.csv")
    } else {
        result.to_path_buf()
    };
    let rows = bs::read_rollouts_csv(&csv)?;
    for v in [a, b] {
        if !rows.iter().any(|r| r.variant == v) {
            bail!("{}: no rollouts of variant {v:?}", csv.display());
        }
    }
    let deltas = bs::paired_compare(&rows, a, b);
    println!("`{b}` against `{a}` on the rollouts (same seeds) where both stayed upright; difference = {b} - {a}, 95 % interval");
    println!(
        "{:11} {:14} {:24} {:>9} {:>10} {:>10} {:>18}",
        "tracker", "scenario", "metric", "pairs", a, b, "difference"
    );
    for d in deltas {
        let ci = d
            .ci95_half_width
            .map_or(String::new(), |h| format!(" ± {h:.3}"));
        println!(
            "{:11} {:14} {:24} {:>5}/{:<3} {:10.3} {:10.3} {:>+10.3}{ci}",
            d.tracker,
            d.scenario,
            d.metric,
            d.pairs,
            d.rollouts,
            d.mean_a,
            d.mean_b,
            d.mean_difference
        );
    }
    Ok(())
}

/// What made the two results differ (commit, input files, parameters), before the figures.
fn print_provenance_differences(base: &bs::SuiteSummary, new: &bs::SuiteSummary) {
    match (&base.provenance, &new.provenance) {
        (Some(a), Some(b)) => {
            let d = a.differences(b);
            if d.is_empty() {
                println!("provenance: same commit, inputs and parameters");
            } else {
                println!("provenance: {} differences (baseline -> new)", d.len());
                for line in d {
                    println!("  {line}");
                }
            }
        }
        (None, _) | (_, None) => {
            println!(
                "provenance: not recorded in one of the two results; inputs cannot be compared"
            )
        }
    }
}

fn print_deltas(deltas: &[Delta]) {
    println!(
        "{:11} {:14} {:18} {:16} {:>10} {:>10} {:>9}",
        "tracker", "scenario", "variant", "metric", "baseline", "new", "delta"
    );
    for d in deltas {
        println!(
            "{:11} {:14} {:18} {:16} {:10.3} {:10.3} {:+9.3}{}",
            d.tracker,
            d.scenario,
            d.variant,
            d.metric,
            d.baseline,
            d.new,
            d.new - d.baseline,
            if d.regression { "  REGRESSION" } else { "" }
        );
    }
}

/// Re-runs (bit-identically) and records the `k` worst rollouts of each cell: failed ones
/// first, then by EE position error.
fn record_worst_rollouts(
    model: &RobotModel,
    table: &ActuatorTable,
    plan: &SuitePlan,
    rollouts: &[RolloutResult],
    k: usize,
    dir: &Path,
) -> Result<()> {
    let spec = &plan.spec;
    let sim = SimConfig::of(spec.physics);
    for &tracker in &spec.trackers {
        for scenario in plan.scenarios() {
            for variant in plan.variants() {
                let mut cell: Vec<&RolloutResult> = rollouts
                    .iter()
                    .filter(|r| {
                        r.scenario == scenario.name
                            && r.variant == variant.name
                            && r.tracker == tracker.name()
                    })
                    .collect();
                let badness = |r: &RolloutResult| {
                    (
                        !r.success as u8,
                        r.metrics.as_ref().map_or(f64::INFINITY, |m| m.ee_pos_cm),
                    )
                };
                cell.sort_by(|a, b| {
                    badness(b)
                        .partial_cmp(&badness(a))
                        .unwrap_or(std::cmp::Ordering::Equal)
                });
                for r in cell.into_iter().take(k) {
                    let stem = format!(
                        "{}_{}_{}_{:03}",
                        tracker.name(),
                        scenario.name,
                        variant.name,
                        r.index
                    );
                    let mcap = dir.join(format!("{stem}.mcap"));
                    let rrd = dir.join(format!("{stem}.rrd"));
                    let want_rrd = cfg!(feature = "rerun");
                    let mut rec = wbumi::log::RolloutRecorders::create(
                        model,
                        scenario,
                        Some(&mcap),
                        want_rrd.then_some(rrd.as_path()),
                        false,
                    )?;
                    let setup = RolloutSetup {
                        model,
                        table,
                        sim: &sim,
                        tracker,
                        balance_gains: spec.balance_gains.as_ref(),
                        scenario,
                        variant,
                        seed: r.seed,
                        control_hz: 50.0,
                    };
                    let again = wbumi::deploy::run_rollout(
                        &setup,
                        Some(&mut |t: &RolloutTick<'_>| rec.record(t)),
                    );
                    for p in rec.finish()? {
                        println!(
                            "recorded {} ({})",
                            p.display(),
                            again
                                .failure
                                .as_ref()
                                .map_or("success".to_string(), |f| f.to_string())
                        );
                    }
                }
            }
        }
    }
    Ok(())
}
