//! The REPORT's robustness section for a suite with `[[perturbation]]` cases: per tracker,
//! survival (upright) and success per perturbation and task; per sweep family, the upright
//! rate at each magnitude and the first magnitude at which it drops below 90 %.

use std::fmt::Write;

use super::{CellSummary, SuiteSummary};

/// The upright rate below which a tracker counts as broken by a perturbation.
pub const UPRIGHT_THRESHOLD: f64 = 0.9;

/// (task, perturbation) of a perturbed cell's scenario name (`task~perturbation`).
pub fn split_scenario(name: &str) -> Option<(&str, &str)> {
    name.split_once('~')
}

/// Upright and success counts and the rollouts, summed over cells.
#[derive(Default, Clone, Copy)]
struct Tally {
    upright: usize,
    success: usize,
    n: usize,
}

impl Tally {
    fn of<'a>(cells: impl Iterator<Item = &'a CellSummary>) -> Self {
        cells.fold(Self::default(), |t, c| Self {
            upright: t.upright + c.upright.successes,
            success: t.success + c.success.successes,
            n: t.n + c.rollouts,
        })
    }

    fn upright_rate(&self) -> Option<f64> {
        (self.n > 0).then(|| self.upright as f64 / self.n as f64)
    }
}

/// The section (empty for a suite without perturbations).
pub fn robustness_markdown(summary: &SuiteSummary) -> String {
    let spec = &summary.suite;
    if spec.perturbations.is_empty() {
        return String::new();
    }
    let mut s = String::from("## Robustness\n\n");
    s.push_str("Every task under every perturbation (drawn per rollout from its seed; rollout i of a task meets the same planner noise and initial state under every perturbation). Each entry: rollouts that stayed upright / that succeeded, of n (all variants).\n\n");
    let mut tasks: Vec<&str> = Vec::new();
    let mut trackers: Vec<&str> = Vec::new();
    for c in &summary.cells {
        if let Some((task, _)) = split_scenario(&c.scenario) {
            if !tasks.contains(&task) {
                tasks.push(task);
            }
        }
        if !trackers.contains(&c.tracker.as_str()) {
            trackers.push(&c.tracker);
        }
    }
    let cells_of = |tracker: &str, task: Option<&str>, pert: &str| {
        Tally::of(summary.cells.iter().filter(move |c| {
            c.tracker == tracker
                && split_scenario(&c.scenario)
                    .is_some_and(|(t, p)| p == pert && task.is_none_or(|want| want == t))
        }))
    };
    for tracker in &trackers {
        let _ = writeln!(s, "### Tracker `{tracker}`\n");
        let _ = write!(s, "| perturbation |");
        for t in &tasks {
            let _ = write!(s, " {t} |");
        }
        s.push_str(" all tasks: upright | all tasks: success |\n|---|");
        s.push_str(&"---:|".repeat(tasks.len() + 2));
        s.push('\n');
        for p in &spec.perturbations {
            let _ = write!(s, "| `{}` |", p.name);
            for t in &tasks {
                let x = cells_of(tracker, Some(t), &p.name);
                let _ = write!(s, " {}/{}/{} |", x.upright, x.success, x.n);
            }
            let all = cells_of(tracker, None, &p.name);
            let pct = |k: usize| {
                if all.n == 0 {
                    "--".to_string()
                } else {
                    format!("{:.0} %", 100.0 * k as f64 / all.n as f64)
                }
            };
            let _ = writeln!(s, " {} | {} |", pct(all.upright), pct(all.success));
        }
        s.push('\n');
    }
    sweeps(&mut s, summary, &trackers, &tasks, &cells_of);
    s
}

/// One table per sweep family: upright rate per tracker and magnitude, and the first
/// magnitude below [`UPRIGHT_THRESHOLD`].
fn sweeps(
    s: &mut String,
    summary: &SuiteSummary,
    trackers: &[&str],
    tasks: &[&str],
    cells_of: &dyn Fn(&str, Option<&str>, &str) -> Tally,
) {
    let spec = &summary.suite;
    let mut families: Vec<&str> = Vec::new();
    for p in &spec.perturbations {
        if let Some(f) = p.family.as_deref() {
            if !families.contains(&f) {
                families.push(f);
            }
        }
    }
    if families.is_empty() {
        return;
    }
    let nominal = spec.perturbations.iter().find(|p| p.with.is_none());
    let _ = writeln!(
        s,
        "### Sweeps: where each tracker first drops below {:.0} % upright\n",
        100.0 * UPRIGHT_THRESHOLD
    );
    s.push_str("Magnitudes in the order the suite declares them (mild to severe). Upright rate at each, over the tasks the tracker survives unperturbed (at least 90 % upright in the nominal case; all tasks when the suite has no nominal case), all variants; the last column is the first magnitude below the threshold (none: it held at every magnitude tried).\n\n");
    for family in families {
        let points: Vec<(&str, f64)> = spec
            .perturbations
            .iter()
            .filter(|p| p.family.as_deref() == Some(family))
            .filter_map(|p| Some((p.name.as_str(), p.magnitude?)))
            .collect();
        let _ = writeln!(s, "**{family}**\n");
        s.push_str("| tracker | tasks |");
        for (_, m) in &points {
            let _ = write!(s, " {m} |");
        }
        let _ = writeln!(s, " first below {:.0} % |", 100.0 * UPRIGHT_THRESHOLD);
        s.push_str("|---|");
        s.push_str(&"---:|".repeat(points.len() + 2));
        s.push('\n');
        let rate = |r: Option<f64>| r.map_or("--".to_string(), |r| format!("{:.0} %", 100.0 * r));
        for tracker in trackers {
            let survived: Vec<&str> = tasks
                .iter()
                .copied()
                .filter(|t| {
                    nominal.is_none_or(|n| {
                        cells_of(tracker, Some(t), &n.name)
                            .upright_rate()
                            .is_some_and(|r| r >= UPRIGHT_THRESHOLD)
                    })
                })
                .collect();
            let _ = write!(s, "| `{tracker}` | {} of {} |", survived.len(), tasks.len());
            let pooled = |name: &str| {
                let mut t = Tally::default();
                for task in &survived {
                    let x = cells_of(tracker, Some(task), name);
                    t.upright += x.upright;
                    t.success += x.success;
                    t.n += x.n;
                }
                t
            };
            let mut first = None;
            for (name, m) in &points {
                let r = pooled(name).upright_rate();
                if first.is_none() && r.is_some_and(|r| r < UPRIGHT_THRESHOLD) {
                    first = Some(*m);
                }
                let _ = write!(s, " {} |", rate(r));
            }
            let _ = writeln!(
                s,
                " {} |",
                first.map_or("none".to_string(), |m| format!("**{m}**"))
            );
        }
        s.push('\n');
    }
}
