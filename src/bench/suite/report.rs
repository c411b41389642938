//! `REPORT.md` and the SVG plots of a suite's results.

use std::fmt::Write as _;

use super::{CellSummary, SuiteSpec, SuiteSummary, SuiteTiming, METRICS};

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

/// The suite's trackers in backticks, with the balance gains that differ from the defaults
/// when the suite sets them (`` `balance` with `k_dcm = 0.8` ``).
fn trackers_label(spec: &SuiteSpec) -> String {
    let names: Vec<String> = spec
        .trackers
        .iter()
        .map(|t| format!("`{}`", t.name()))
        .collect();
    let mut label = names.join(", ");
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
            label.push_str(" (balance gains: the defaults)");
        } else {
            label.push_str(&format!(" with balance gains `{}`", changed.join(", ")));
        }
    }
    label
}

/// The path of a tracker's plot of one scenario, relative to the results folder.
pub fn plot_path(tracker: &str, scenario: &str) -> String {
    format!("plots/{tracker}/{scenario}.svg")
}

/// The distinct values of `key` over the cells, in first-seen order.
fn distinct<'a>(
    cells: &[&'a CellSummary],
    key: impl Fn(&'a CellSummary) -> &'a str,
) -> Vec<&'a str> {
    let mut out: Vec<&str> = Vec::new();
    for c in cells {
        let k = key(c);
        if !out.contains(&k) {
            out.push(k);
        }
    }
    out
}

/// Whether every rollout of the cell stayed upright and was measured (only such cells are
/// ranked: a rollout that fell or errored is not in the means).
fn all_measured(c: &CellSummary) -> bool {
    c.measured == c.rollouts && c.rollouts > 0
}

fn success_cell(r: &crate::metrics::aggregate::SuccessRate) -> String {
    format!(
        "{:.0}% [{:.0}, {:.0}]",
        100.0 * r.rate,
        100.0 * r.ci95_low,
        100.0 * r.ci95_high
    )
}

/// `REPORT.md`: per tracker and scenario the paper's table layout (metric rows, method
/// columns, mean ± std, lowest mean in bold) and the success rates with 95 % intervals;
/// with several trackers, success tracker against tracker; for trackers with modes, the
/// switches and the falls that followed one.
pub fn report_markdown(summary: &SuiteSummary, timing: Option<&SuiteTiming>) -> String {
    let mut s = String::new();
    let spec = &summary.suite;
    let _ = writeln!(s, "# wbumi bench: suite `{}`\n", spec.name);
    let _ = writeln!(
        s,
        "{} rollouts per cell; physics `{}`, trackers {}, seed {}; wbumi {}. Metrics are averaged over each rollout's 50 Hz control ticks, then mean ± sample std across the rollouts that stayed upright and did not error; each cell gives that n / rollouts. A rollout that fell is in the Fell row and in no mean. The lowest mean is bold only among the cells where every rollout was measured. Foot slip (loaded sole): horizontal ankle speed while the sole carries more than 5 % of the robot's weight (the contact forces); the paper's rule (ankle below 8 cm and slower than 0.1 m/s, which caps it at 10 cm/s) is the row below; a foot that was never in stance is left out, not counted as 0. EE errors are against the anchored DP-stand-in targets; MPJPE and joint error against each method's own reference (they do not apply to `direct-ee`, which has none); the reference's EE pos. is the reference's own hands (placed by its own root) against the same targets: what the method asked of the tracker. Where a scenario has a recorded motion, FID compares the clip features (frozen encoder `models/fid`) of the rollouts' executed motions with the clip's (a point mass: FID = ‖μ − f_clip‖² + tr Σ).\n",
        spec.rollouts, spec.physics.name(), trackers_label(spec), spec.seed, summary.version
    );
    provenance_header(&mut s, summary);
    // a perturbed suite: the detailed tables are its nominal cells' (the rest are the
    // robustness section's)
    let nominal = |c: &&CellSummary| match super::split_scenario(&c.scenario) {
        None => true,
        Some((_, p)) => spec
            .perturbations
            .iter()
            .any(|q| q.name == p && q.with.is_none()),
    };
    let all: Vec<&CellSummary> = summary.cells.iter().filter(nominal).collect();
    let trackers = distinct(&all, |c| c.tracker.as_str());
    for tracker in &trackers {
        let cells: Vec<&CellSummary> = all
            .iter()
            .copied()
            .filter(|c| c.tracker == *tracker)
            .collect();
        let _ = writeln!(s, "## Tracker `{tracker}`\n");
        for sc in distinct(&cells, |c| c.scenario.as_str()) {
            let of: Vec<&CellSummary> =
                cells.iter().copied().filter(|c| c.scenario == sc).collect();
            scenario_section(&mut s, tracker, sc, &of);
        }
        success_table(&mut s, tracker, &cells);
    }
    s.push_str(&super::robustness_markdown(summary));
    if trackers.len() > 1 {
        tracker_vs_tracker(&mut s, &all, &trackers);
    }
    switch_table(&mut s, &all);
    if all.iter().any(|c| c.scenario == "shelf_pnp") {
        s.push_str("## The paper, for reference\n\nTable `tab:tracker-execution` (shelf PnP, SONIC tracker on a real UMI trajectory, 100 repetitions):\n\n| Metric | IK (ref.) | Direct EE-WBC | WB-UMI w/o feedback | WB-UMI (full) |\n|---|---:|---:|---:|---:|\n");
        for (label, v) in PAPER_SHELF_TABLE {
            let _ = writeln!(s, "| {label} | {} | {} | {} | {} |", v[0], v[1], v[2], v[3]);
        }
        s.push('\n');
    }
    s.push_str("Paper (real robot, WB-UMI hierarchy, 10 trials): drawer closing 9/10, shelf PnP 8/10, ball toss 3/10, Loco-PnP 4/10.\n");
    if let Some(t) = timing {
        let _ = writeln!(
            s,
            "\nWall time {:.1} s on {} threads ({}): {:.2} rollouts/s, {:.1} simulated s per wall s (timing.json).",
            t.wall_s, t.threads, t.cpu_model, t.rollouts_per_s, t.sim_s_per_wall_s
        );
        let measured: Vec<String> = t
            .generator_ms_per_call
            .iter()
            .map(|(v, mean)| {
                let p95 = t.generator_ms_p95.get(v).copied().unwrap_or(f64::NAN);
                format!("`{v}` {mean:.1} ms mean, {p95:.1} ms p95")
            })
            .collect();
        if !measured.is_empty() {
            let _ = writeln!(
                s,
                "Reference generation, measured wall time per call on this machine: {}.",
                measured.join("; ")
            );
        }
    }
    s
}

/// The commit, the input files (short sha256) and the count of resolved parameters.
fn provenance_header(s: &mut String, summary: &SuiteSummary) {
    let Some(p) = &summary.provenance else {
        s.push_str("Provenance: not recorded (a summary from before it was).\n\n");
        return;
    };
    let commit = p
        .commit
        .as_deref()
        .map_or("(no git checkout)".to_string(), |c| {
            c.chars().take(12).collect()
        });
    let dirty = match p.dirty {
        Some(true) => " with uncommitted changes",
        Some(false) => " (clean)",
        None => "",
    };
    let _ = writeln!(
        s,
        "Provenance: commit `{commit}`{dirty}; {} resolved parameters (defaults included) in `summary.json`; inputs (sha256, first 12):\n",
        p.parameters.len()
    );
    for (path, hash) in &p.inputs {
        let h: String = hash.chars().take(12).collect();
        let _ = writeln!(s, "- `{path}` `{h}`");
    }
    s.push('\n');
    let paper = serde_json::json!(crate::deploy::PAPER_GENERATOR_LATENCY_S);
    // the variants whose `latency_s` parameter satisfies `keep`
    let with_latency = |keep: &dyn Fn(&serde_json::Value) -> bool| -> Vec<String> {
        p.parameters
            .iter()
            .filter(|(k, v)| k.starts_with("variants.") && k.ends_with(".latency_s") && keep(v))
            .map(|(k, _)| format!("`{}`", &k["variants.".len()..k.len() - ".latency_s".len()]))
            .collect()
    };
    let delayed = with_latency(&|v| *v == paper);
    let measured = with_latency(&|v| v.is_null());
    if !measured.is_empty() {
        let _ = writeln!(
            s,
            "Replan latency of {}: measured, each call's wall time on this machine (`timing.json`: mean and 95th percentile); such a run is not reproducible bit for bit.\n",
            measured.join(", ")
        );
    }
    if !delayed.is_empty() {
        let _ = writeln!(
            s,
            "Replan latency of {}: simulated, {:.0} ms, the paper's figure (RTX 4090), not measured here; the generator's measured wall time per call is in `timing.json`.\n",
            delayed.join(", "),
            1e3 * crate::deploy::PAPER_GENERATOR_LATENCY_S
        );
    }
}

/// One scenario's table under one tracker: metric rows, variant columns, then FID, success,
/// upright, the failure counts and the plot.
fn scenario_section(s: &mut String, tracker: &str, sc: &str, cells: &[&CellSummary]) {
    let _ = writeln!(s, "### {sc}\n");
    let _ = write!(s, "| Metric (↓) |");
    for c in cells {
        let _ = write!(s, " {} |", c.label);
    }
    let _ = write!(s, "\n|---|");
    for _ in cells {
        s.push_str("---:|");
    }
    s.push('\n');
    // bold: the lowest mean among the cells where every rollout stayed up and was measured
    let full: Vec<bool> = cells.iter().map(|c| all_measured(c)).collect();
    let comparable = full.iter().filter(|&&f| f).count() > 1;
    for (key, label) in METRICS {
        let best = cells
            .iter()
            .zip(&full)
            .filter(|(_, &f)| f)
            .filter_map(|(c, _)| c.metrics.get(key).cloned().flatten().map(|m| m.mean))
            .fold(f64::INFINITY, f64::min);
        let _ = write!(s, "| {label} |");
        for (c, &f) in cells.iter().zip(&full) {
            match c.metrics.get(key).cloned().flatten() {
                Some(m) if f && comparable && m.mean == best => {
                    let _ = write!(
                        s,
                        " **{:.2} ± {:.2}** ({}/{}) |",
                        m.mean, m.std_sample, m.n, c.rollouts
                    );
                }
                Some(m) => {
                    let _ = write!(
                        s,
                        " {:.2} ± {:.2} ({}/{}) |",
                        m.mean, m.std_sample, m.n, c.rollouts
                    );
                }
                // no rollout measured; or measured, and the metric does not apply
                None if c.measured == 0 => {
                    let _ = write!(s, " -- (0/{}) |", c.rollouts);
                }
                None => s.push_str(" -- |"),
            }
        }
        s.push('\n');
    }
    if cells.iter().any(|c| c.fid.is_some()) {
        let best = cells
            .iter()
            .zip(&full)
            .filter(|(_, &f)| f)
            .filter_map(|(c, _)| c.fid)
            .fold(f64::INFINITY, f64::min);
        s.push_str("| FID vs the recorded motion |");
        for (c, &f) in cells.iter().zip(&full) {
            let fmt = |f: f64| {
                if f < 1e-3 {
                    format!("{f:.1e}")
                } else {
                    format!("{f:.4}")
                }
            };
            match c.fid {
                Some(v) if f && comparable && v == best => {
                    let _ = write!(s, " **{}** ({}/{}) |", fmt(v), c.measured, c.rollouts);
                }
                Some(v) => {
                    let _ = write!(s, " {} ({}/{}) |", fmt(v), c.measured, c.rollouts);
                }
                None => {
                    let _ = write!(s, " -- ({}/{}) |", c.measured, c.rollouts);
                }
            }
        }
        s.push('\n');
    }
    let _ = write!(s, "| Success (95% CI) |");
    for c in cells {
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
    s.push('\n');
    let _ = write!(s, "| Fell |");
    for c in cells {
        let _ = write!(s, " {}/{} |", c.fell, c.rollouts);
    }
    let _ = write!(s, "\n| Errored |");
    for c in cells {
        let n: usize = c.errored.values().sum();
        if n == 0 {
            let _ = write!(s, " 0/{} |", c.rollouts);
        } else {
            let why: Vec<String> = c.errored.iter().map(|(k, n)| format!("{k} ×{n}")).collect();
            let _ = write!(s, " {n}/{} ({}) |", c.rollouts, why.join(", "));
        }
    }
    s.push('\n');
    if cells.iter().any(|c| c.feet_without_stance > 0) {
        let _ = write!(s, "| Feet never loaded (left out of foot slip) |");
        for c in cells {
            let _ = write!(s, " {} |", c.feet_without_stance);
        }
        s.push('\n');
    }
    s.push('\n');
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
    let _ = writeln!(s, "![{sc} under {tracker}]({})\n", plot_path(tracker, sc));
}

/// Success rates of one tracker: scenario rows, variant columns.
fn success_table(s: &mut String, tracker: &str, cells: &[&CellSummary]) {
    let _ = write!(s, "### Success rates under `{tracker}`\n\n| Scenario |");
    let variants = distinct(cells, |c| c.variant.as_str());
    for v in &variants {
        let label = cells
            .iter()
            .find(|c| c.variant == *v)
            .map_or(*v, |c| c.label.as_str());
        let _ = write!(s, " {label} |");
    }
    s.push_str("\n|---|");
    for _ in &variants {
        s.push_str("---:|");
    }
    s.push('\n');
    for sc in distinct(cells, |c| c.scenario.as_str()) {
        let _ = write!(s, "| {sc} |");
        for v in &variants {
            match cells.iter().find(|c| c.scenario == sc && c.variant == *v) {
                Some(c) => {
                    let _ = write!(s, " {} |", success_cell(&c.success));
                }
                None => s.push_str(" -- |"),
            }
        }
        s.push('\n');
    }
    s.push('\n');
}

/// Success of every scenario × variant under each tracker side by side, with upright counts.
fn tracker_vs_tracker(s: &mut String, cells: &[&CellSummary], trackers: &[&str]) {
    s.push_str("## Success, tracker against tracker\n\nEach cell: success rate [95% CI], then upright / rollouts.\n\n| Scenario | Variant |");
    for t in trackers {
        let _ = write!(s, " `{t}` |");
    }
    s.push_str("\n|---|---|");
    for _ in trackers {
        s.push_str("---:|");
    }
    s.push('\n');
    for sc in distinct(cells, |c| c.scenario.as_str()) {
        for v in distinct(cells, |c| c.variant.as_str()) {
            let _ = write!(s, "| {sc} | `{v}` |");
            for t in trackers {
                match cells
                    .iter()
                    .find(|c| c.scenario == sc && c.variant == v && c.tracker == *t)
                {
                    Some(c) => {
                        let _ = write!(
                            s,
                            " {}, {}/{} up |",
                            success_cell(&c.success),
                            c.upright.successes,
                            c.upright.n
                        );
                    }
                    None => s.push_str(" -- |"),
                }
            }
            s.push('\n');
        }
    }
    s.push('\n');
}

/// The mode switches of the trackers that have modes, and the falls that followed one.
fn switch_table(s: &mut String, cells: &[&CellSummary]) {
    let with: Vec<(&CellSummary, &super::SwitchSummary)> = cells
        .iter()
        .filter_map(|c| c.switches.as_ref().map(|w| (*c, w)))
        .collect();
    if with.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "## Mode switches\n\nTrackers with modes only. A fall counts against a switch when it comes within {:.0} s after one.\n\n| Tracker | Scenario | Variant | Switches per rollout (max) | Falls | Falls ≤ {:.0} s after a switch |\n|---|---|---|---:|---:|---:|",
        super::FALL_AFTER_SWITCH_S,
        super::FALL_AFTER_SWITCH_S
    );
    for (c, w) in with {
        let _ = writeln!(
            s,
            "| `{}` | {} | `{}` | {:.2} ({}) | {} | {} |",
            c.tracker, c.scenario, c.variant, w.per_rollout, w.max, w.falls, w.falls_after_switch
        );
    }
    s.push('\n');
}

/// An SVG bar chart of one scenario's metrics under one tracker: one group per metric, one
/// bar per variant, with ±1 std whiskers.
pub fn scenario_plot_svg(summary: &SuiteSummary, tracker: &str, scenario: &str) -> String {
    use plotters::prelude::*;
    let cells: Vec<&CellSummary> = summary
        .cells
        .iter()
        .filter(|c| c.scenario == scenario && c.tracker == tracker)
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
                format!("{scenario} under {tracker}: mean ± std over rollouts"),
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
