//! A suite's deterministic results: the per-cell summaries (`summary.json`), the per-rollout
//! rows (`rollouts.csv`) and the comparison against a baseline.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{SuiteError, SuiteSpec, Tolerance};
use crate::deploy::{RolloutResult, Variant};
use crate::metrics::aggregate::{SuccessRate, Summary};
use crate::trackers::TrackerKind;

/// The metrics of the report, in table order: (key, row label).
pub const METRICS: [(&str, &str); 8] = [
    ("ee_pos_cm", "EE pos. (cm)"),
    ("ee_vel_cm_s", "EE vel. (cm/s)"),
    ("ee_orient_deg", "EE orient. (deg)"),
    ("foot_slip_cm_s", "Foot slip, loaded sole (cm/s)"),
    ("foot_slip_inferred_cm_s", "Foot slip, paper's rule (cm/s)"),
    ("mpjpe_cm", "Root-rel. MPJPE (cm)"),
    ("joint_rot_deg", "Joint rot. err. (deg)"),
    ("reference_ee_pos_cm", "Reference's EE pos. (cm)"),
];

/// The window after a tracker switch within which a fall is counted against the switch (s).
pub const FALL_AFTER_SWITCH_S: f64 = 1.0;

/// How often a tracker with modes switched in a cell, and the falls that followed a switch.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SwitchSummary {
    /// Switches per rollout, mean over the cell's rollouts.
    pub per_rollout: f64,
    /// The most switches in one rollout.
    pub max: usize,
    /// Falls within [`FALL_AFTER_SWITCH_S`] after a switch.
    pub falls_after_switch: usize,
    /// Falls in all.
    pub falls: usize,
}

/// The summary of one scenario × variant × tracker cell.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CellSummary {
    /// Scenario.
    pub scenario: String,
    /// Variant.
    pub variant: String,
    /// Tracker (as suite files spell it; empty in a summary written before the tracker axis,
    /// whose one tracker is the suite's).
    #[serde(default)]
    pub tracker: String,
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
    /// Per metric: mean ± std over the [`Self::measured`] rollouts that produced it (none
    /// where no rollout did, or the metric does not apply). A rollout that fell is not in it:
    /// its figures up to the fall would rank a fall as good tracking.
    pub metrics: BTreeMap<String, Option<Summary>>,
    /// Rollouts the metrics and the FID are over: upright throughout, no error.
    #[serde(default)]
    pub measured: usize,
    /// Rollouts that fell.
    #[serde(default)]
    pub fell: usize,
    /// Rollouts that errored (physics blow-up, generator, setup or metrics error, panic),
    /// by kind; they have no metrics.
    #[serde(default)]
    pub errored: BTreeMap<String, usize>,
    /// Feet without a loaded tick, summed over the measured rollouts: left out of the
    /// loaded-sole foot slip, never counted as 0.
    #[serde(default)]
    pub feet_without_stance: usize,
    /// Failure reasons (first word group) and their counts.
    pub failures: BTreeMap<String, usize>,
    /// FID of the executed whole-body motions of the cell's rollouts against the scenario's
    /// recorded motion (scenarios with a `[motion]` clip and the shipped encoder only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fid: Option<f64>,
    /// Mode switches (trackers with modes only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub switches: Option<SwitchSummary>,
}

/// A suite's results.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SuiteSummary {
    /// The suite as run.
    pub suite: SuiteSpec,
    /// wbumi version.
    pub version: String,
    /// One entry per tracker × scenario × variant, in suite order.
    pub cells: Vec<CellSummary>,
    /// What made it: commit, input files' sha256, resolved parameters (none in a summary
    /// written before provenance was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::bench::provenance::Provenance>,
}

fn metric_value(r: &RolloutResult, key: &str) -> Option<f64> {
    let m = r.metrics.as_ref()?;
    match key {
        "ee_pos_cm" => Some(m.ee_pos_cm),
        "ee_vel_cm_s" => Some(m.ee_vel_cm_s),
        "ee_orient_deg" => Some(m.ee_orient_deg),
        "foot_slip_cm_s" => m.foot_slip_cm_s,
        "foot_slip_inferred_cm_s" => m.foot_slip_inferred_cm_s,
        "mpjpe_cm" => m.mpjpe_cm,
        "joint_rot_deg" => m.joint_rot_deg,
        "reference_ee_pos_cm" => m.reference_ee_pos_cm,
        _ => None,
    }
    .filter(|v| v.is_finite())
}

/// Summarizes the rollouts of one cell.
pub fn summarize_cell(
    scenario: &str,
    variant: &Variant,
    tracker: TrackerKind,
    rollouts: &[&RolloutResult],
) -> CellSummary {
    let n = rollouts.len();
    let successes = rollouts.iter().filter(|r| r.success).count();
    let upright = rollouts.iter().filter(|r| r.upright).count();
    let measured: Vec<&RolloutResult> = rollouts.iter().copied().filter(|r| r.measured()).collect();
    let mut metrics = BTreeMap::new();
    for (key, _) in METRICS {
        let vals: Vec<f64> = measured
            .iter()
            .filter_map(|r| metric_value(r, key))
            .collect();
        metrics.insert(key.to_string(), Summary::of("metric", &vals).ok());
    }
    let mut failures = BTreeMap::new();
    let mut errored = BTreeMap::new();
    for r in rollouts {
        if let Some(f) = &r.failure {
            *failures.entry(f.class().to_string()).or_insert(0) += 1;
            if f.is_error() {
                *errored.entry(f.class().to_string()).or_insert(0) += 1;
            }
        }
    }
    let feet_without_stance = measured
        .iter()
        .filter_map(|r| r.metrics.as_ref())
        .map(|m| m.feet_without_stance)
        .sum();
    let rate = |k| SuccessRate::new(k, n).expect("n > 0");
    let switched: Vec<usize> = rollouts
        .iter()
        .filter_map(|r| r.switch_times_s.as_ref().map(Vec::len))
        .collect();
    let switches = (!switched.is_empty()).then(|| SwitchSummary {
        per_rollout: switched.iter().sum::<usize>() as f64 / switched.len() as f64,
        max: switched.iter().copied().max().unwrap_or(0),
        falls_after_switch: rollouts
            .iter()
            .filter(|r| r.fell_after_switch(FALL_AFTER_SWITCH_S))
            .count(),
        falls: rollouts.iter().filter(|r| r.fall_time_s.is_some()).count(),
    });
    CellSummary {
        scenario: scenario.to_string(),
        variant: variant.name.clone(),
        tracker: tracker.name().to_string(),
        label: variant.label.clone(),
        rollouts: n,
        completed: rollouts.iter().filter(|r| r.completed).count(),
        success: rate(successes),
        upright: rate(upright),
        fid: None,
        metrics,
        measured: measured.len(),
        fell: rollouts.iter().filter(|r| r.fall_time_s.is_some()).count(),
        errored,
        feet_without_stance,
        failures,
        switches,
    }
}

/// `rollouts.csv`: one row per rollout (no wall times).
pub fn rollouts_csv(rollouts: &[RolloutResult]) -> String {
    let mut s = String::from("scenario,variant,tracker,index,seed,success,upright,completed,fall_time_s,missed_grasps,generator_calls,sim_seconds,switches");
    for (k, _) in METRICS {
        s.push(',');
        s.push_str(k);
    }
    s.push_str(",failure\n");
    let opt = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.6}"));
    for r in rollouts {
        let _ = write!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{:.3},{}",
            r.scenario,
            r.variant,
            r.tracker,
            r.index,
            r.seed,
            r.success,
            r.upright,
            r.completed,
            opt(r.fall_time_s),
            r.missed_grasps,
            r.generator_calls,
            r.sim_seconds,
            r.switch_times_s
                .as_ref()
                .map_or(String::new(), |t| t.len().to_string())
        );
        for (k, _) in METRICS {
            s.push(',');
            s.push_str(&opt(metric_value(r, k)));
        }
        let f = r
            .failure
            .as_ref()
            .map_or(String::new(), |f| f.to_string())
            .replace('"', "'");
        let _ = writeln!(s, ",\"{f}\"");
    }
    s
}

/// Reads a `summary.json` (one written before the tracker axis too: its one `tracker` is
/// every cell's).
pub fn read_summary(path: &Path) -> Result<SuiteSummary, SuiteError> {
    let text = crate::files::read_text(path).map_err(|e| SuiteError::File {
        file: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut summary: SuiteSummary = serde_json::from_str(&text).map_err(|e| SuiteError::File {
        file: path.to_path_buf(),
        message: e.to_string(),
    })?;
    summary.suite.fold_tracker(path)?;
    let only = summary.suite.trackers[0].name();
    for c in summary.cells.iter_mut().filter(|c| c.tracker.is_empty()) {
        c.tracker = only.to_string();
    }
    Ok(summary)
}

/// One compared figure.
#[derive(Debug, Clone, Serialize)]
pub struct Delta {
    /// Scenario.
    pub scenario: String,
    /// Variant.
    pub variant: String,
    /// Tracker.
    pub tracker: String,
    /// Metric key or `success`.
    pub metric: String,
    /// Baseline value.
    pub baseline: f64,
    /// New value.
    pub new: f64,
    /// Whether the change is a regression beyond the tolerance.
    pub regression: bool,
}

/// The standard error of a mean from its cell's spread.
fn standard_error(m: &Summary) -> f64 {
    if m.n > 1 {
        m.std_sample / (m.n as f64).sqrt()
    } else {
        0.0
    }
}

/// Whether a metric grew beyond the tolerance and beyond the noise of the two cells (a
/// NaN never passes).
fn metric_grew(base: &Summary, new: &Summary, tol: &Tolerance) -> bool {
    let growth = new.mean - base.mean;
    if growth.is_nan() {
        return true;
    }
    let noise = tol.noise_z * standard_error(base).hypot(standard_error(new));
    growth > tol.absolute.max(tol.relative * base.mean.abs()) && growth > noise
}

/// Whether a success rate dropped beyond the tolerance and beyond the noise of the two
/// rates (each rate's own binomial standard error, so a cell that always succeeded and now
/// always fails is flagged at any n).
fn success_dropped(base: &SuccessRate, new: &SuccessRate, tol: &Tolerance) -> bool {
    let se = |r: &SuccessRate| (r.rate * (1.0 - r.rate) / r.n.max(1) as f64).sqrt();
    let drop = base.rate - new.rate;
    drop > tol.success_drop && drop > tol.noise_z * se(base).hypot(se(new))
}

/// Compares `new` against `baseline` cell by cell; cells or metrics missing from either side
/// are reported as regressions when the baseline has them.
pub fn compare(baseline: &SuiteSummary, new: &SuiteSummary, tol: &Tolerance) -> Vec<Delta> {
    let mut out = Vec::new();
    for b in &baseline.cells {
        let n = new
            .cells
            .iter()
            .find(|c| c.scenario == b.scenario && c.variant == b.variant && c.tracker == b.tracker);
        let Some(n) = n else {
            out.push(Delta {
                scenario: b.scenario.clone(),
                variant: b.variant.clone(),
                tracker: b.tracker.clone(),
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
            tracker: b.tracker.clone(),
            metric: "success".into(),
            baseline: b.success.rate,
            new: n.success.rate,
            regression: success_dropped(&b.success, &n.success, tol),
        });
        for (key, _) in METRICS {
            let bm = b.metrics.get(key).cloned().flatten();
            let nm = n.metrics.get(key).cloned().flatten();
            if let Some(bm) = bm {
                let (new_v, reg) = match nm {
                    Some(nm) => (nm.mean, metric_grew(&bm, &nm, tol)),
                    // measured rollouts without the metric: a bug; no measured rollout any
                    // more: as serious as the loss of the upright rollouts that measured it
                    None if n.measured > 0 => (f64::NAN, true),
                    None => (f64::NAN, success_dropped(&b.upright, &n.upright, tol)),
                };
                out.push(Delta {
                    scenario: b.scenario.clone(),
                    variant: b.variant.clone(),
                    tracker: b.tracker.clone(),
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

    /// A one-scenario suite under `pd` with these variants.
    fn spec(variants: &[&str], rollouts: usize) -> SuiteSpec {
        SuiteSpec {
            name: "t".into(),
            scenarios: vec!["s".into()],
            variants: variants.iter().map(|v| v.to_string()).collect(),
            declared_variants: Vec::new(),
            rollouts,
            seed: 0,
            physics: crate::sim::PhysicsPreset::Fast,
            trackers: vec![TrackerKind::Pd],
            tracker: None,
            balance_gains: None,
            tolerance: Tolerance::default(),
            latency: Default::default(),
            perturbations: Vec::new(),
        }
    }

    fn result(variant: &str, i: usize, ee: f64, success: bool) -> RolloutResult {
        RolloutResult {
            scenario: "s".into(),
            variant: variant.into(),
            tracker: "pd".into(),
            index: i,
            seed: 0,
            success,
            upright: true,
            fall_time_s: None,
            failure: (!success).then(|| {
                crate::deploy::RolloutFailure::Criterion(
                    crate::deploy::CriterionFailure::OutsideRegion {
                        object: "bottle".into(),
                        position: [0.0; 3],
                    },
                )
            }),
            completed: true,
            metrics: Some(RolloutMetrics {
                ee_pos_cm: ee,
                mpjpe_cm: None,
                ..Default::default()
            }),
            sim_seconds: 1.0,
            generator_calls: 1,
            missed_grasps: 0,
            switch_times_s: None,
            wall_s: 0.0,
            generator_wall_s: 0.0,
            generator_call_wall_s: Vec::new(),
            executed: Vec::new(),
        }
    }

    #[test]
    fn cells_summarize_and_compare_flags_regressions() {
        let v = Variant::named("ik").unwrap();
        let rs = [result("ik", 0, 1.0, true), result("ik", 1, 3.0, false)];
        let refs: Vec<&RolloutResult> = rs.iter().collect();
        let c = summarize_cell("s", &v, TrackerKind::Pd, &refs);
        let ee = c.metrics["ee_pos_cm"].unwrap();
        assert_eq!(ee.mean, 2.0);
        assert!((ee.std_sample - 2f64.sqrt()).abs() < 1e-12);
        assert!(c.metrics["mpjpe_cm"].is_none());
        assert_eq!(c.success.successes, 1);
        assert_eq!(c.failures["object outside target"], 1);
        let spec = spec(&["ik"], 2);
        let base = SuiteSummary {
            suite: spec,
            version: "0".into(),
            cells: vec![c.clone()],
            provenance: None,
        };
        assert!(compare(&base, &base, &Tolerance::default())
            .iter()
            .all(|d| !d.regression));
        let mut worse = base.clone();
        worse.cells[0]
            .metrics
            .insert("ee_pos_cm".into(), Some(Summary { mean: 2.5, ..ee }));
        let fixed = Tolerance {
            noise_z: 0.0,
            ..Tolerance::default()
        };
        let d = compare(&base, &worse, &fixed);
        assert!(d.iter().any(|d| d.metric == "ee_pos_cm" && d.regression));
        // ... but 2.0 -> 2.5 cm is well inside the noise of two rollouts 2 cm apart
        assert!(compare(&base, &worse, &Tolerance::default())
            .iter()
            .all(|d| !d.regression));
        worse.cells[0]
            .metrics
            .insert("ee_pos_cm".into(), Some(Summary { mean: 8.0, ..ee }));
        assert!(compare(&base, &worse, &Tolerance::default())
            .iter()
            .any(|d| d.metric == "ee_pos_cm" && d.regression));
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
        let md = super::super::report_markdown(&base, None);
        assert!(md.contains("| EE pos. (cm) | 2.00 ± 1.41 (2/2) |"), "{md}");
        assert!(super::super::scenario_plot_svg(&base, "pd", "s").starts_with("<svg"));
    }

    #[test]
    fn a_fall_is_in_no_mean_and_a_cell_with_falls_is_never_bold() {
        let v = Variant::named("ik").unwrap();
        // `ik`: two upright rollouts at 4 cm; `falls`: one at 3 cm upright, and a fall whose
        // figures up to the fall (0.5 cm) would otherwise win
        let steady = [result("ik", 0, 4.0, true), result("ik", 1, 4.0, true)];
        let mut fell = result("falls", 1, 0.5, false);
        fell.upright = false;
        fell.fall_time_s = Some(1.2);
        fell.failure = Some(crate::deploy::RolloutFailure::Fell {
            time_s: 1.2,
            pelvis_m: 0.4,
            tilt_deg: 50.0,
        });
        let mut errored = result("falls", 2, 0.1, false);
        errored.metrics = None;
        errored.completed = false;
        errored.failure = Some(crate::deploy::RolloutFailure::Panic {
            message: "boom".into(),
        });
        let falls = [result("falls", 0, 3.0, true), fell, errored];
        let a = summarize_cell("s", &v, TrackerKind::Pd, &steady.iter().collect::<Vec<_>>());
        let mut b = summarize_cell("s", &v, TrackerKind::Pd, &falls.iter().collect::<Vec<_>>());
        b.label = "Falls".into();
        b.variant = "falls".into();
        assert_eq!((b.measured, b.fell, b.rollouts), (1, 1, 3));
        assert_eq!(b.errored["panic"], 1);
        let ee = b.metrics["ee_pos_cm"].unwrap();
        assert_eq!(
            (ee.mean, ee.n),
            (3.0, 1),
            "the fall's 0.5 cm is not in the mean"
        );
        let spec = spec(&["ik", "falls"], 3);
        let summary = SuiteSummary {
            suite: spec,
            version: "0".into(),
            cells: vec![a.clone(), b.clone()],
            provenance: None,
        };
        let md = super::super::report_markdown(&summary, None);
        // 3.0 < 4.0, but the cell with a fall is not ranked: no bold anywhere
        assert!(
            md.contains("| EE pos. (cm) | 4.00 ± 0.00 (2/2) | 3.00 ± 0.00 (1/3) |"),
            "{md}"
        );
        assert!(!md.contains("**"), "{md}");
        assert!(md.contains("| Fell | 0/2 | 1/3 |"), "{md}");
        assert!(md.contains("| Errored | 0/2 | 1/3 (panic ×1) |"), "{md}");
        // two fully measured cells: the lower one is bold
        let mut c = a.clone();
        c.variant = "other".into();
        c.metrics.insert(
            "ee_pos_cm".into(),
            Some(Summary {
                mean: 5.0,
                ..a.metrics["ee_pos_cm"].unwrap()
            }),
        );
        let both = SuiteSummary {
            cells: vec![a, c, b],
            ..summary
        };
        let md = super::super::report_markdown(&both, None);
        assert!(
            md.contains(
                "| EE pos. (cm) | **4.00 ± 0.00** (2/2) | 5.00 ± 0.00 (2/2) | 3.00 ± 0.00 (1/3) |"
            ),
            "{md}"
        );
    }

    #[test]
    fn a_success_drop_is_flagged_only_beyond_its_binomial_noise() {
        let tol = Tolerance {
            success_drop: 0.26,
            ..Tolerance::default()
        };
        let r = |k, n| SuccessRate::new(k, n).unwrap();
        // 4 rollouts: always -> never is a regression; 4 -> 2 of 4 is within the noise
        assert!(success_dropped(&r(4, 4), &r(0, 4), &tol));
        assert!(!success_dropped(&r(4, 4), &r(2, 4), &tol));
        assert!(!success_dropped(&r(2, 4), &r(0, 4), &tol));
        // 100 rollouts: the same halving is far beyond it
        assert!(success_dropped(&r(100, 100), &r(50, 100), &tol));
        assert!(success_dropped(&r(80, 100), &r(50, 100), &tol));
        assert!(!success_dropped(&r(80, 100), &r(70, 100), &tol));
        // the fixed tolerance alone (noise_z 0) is the old rule
        let fixed = Tolerance {
            noise_z: 0.0,
            ..tol
        };
        assert!(success_dropped(&r(4, 4), &r(2, 4), &fixed));
    }
}
