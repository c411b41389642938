//! Paired comparison of two variants from a result's `rollouts.csv`: rollout `i` of a
//! scenario has the same seed under every variant, so two variants are compared on the
//! rollouts where both stayed upright (and were measured), metric by metric, with the mean
//! of the per-rollout differences and its 95 % interval.

use std::collections::BTreeMap;
use std::path::Path;

use super::{SuiteError, METRICS};

/// One row of `rollouts.csv`, the fields a paired comparison needs.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutRow {
    /// Scenario.
    pub scenario: String,
    /// Variant.
    pub variant: String,
    /// Tracker.
    pub tracker: String,
    /// Index in its cell.
    pub index: usize,
    /// Seed.
    pub seed: u64,
    /// Stayed upright throughout.
    pub upright: bool,
    /// Metric values by key (absent where the rollout has none).
    pub metrics: BTreeMap<String, f64>,
}

fn bad(file: &Path, line: usize, message: String) -> SuiteError {
    SuiteError::File {
        file: file.to_path_buf(),
        message: format!("line {line}: {message}"),
    }
}

/// Reads `rollouts.csv` (the last column, the quoted failure text, is skipped).
pub fn read_rollouts_csv(path: &Path) -> Result<Vec<RolloutRow>, SuiteError> {
    let text = crate::files::read_text(path).map_err(|e| SuiteError::File {
        file: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| bad(path, 1, "empty file".into()))?
        .split(',')
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| bad(path, 1, format!("no column {name:?}")))
    };
    let (sc, va, tr, ix, se, up) = (
        col("scenario")?,
        col("variant")?,
        col("tracker")?,
        col("index")?,
        col("seed")?,
        col("upright")?,
    );
    let failure = col("failure")?;
    let mut rows = Vec::new();
    for (k, line) in lines.enumerate() {
        let n = k + 2;
        // the failure text (last, quoted) may hold commas: split only the fields before it
        let fields: Vec<&str> = line.splitn(failure + 1, ',').collect();
        if fields.len() < failure {
            return Err(bad(
                path,
                n,
                format!("{} fields, expected {}", fields.len(), failure + 1),
            ));
        }
        let num = |i: usize, what: &str| {
            fields[i]
                .parse::<u64>()
                .map_err(|e| bad(path, n, format!("{what} {:?}: {e}", fields[i])))
        };
        let mut metrics = BTreeMap::new();
        for (key, _) in METRICS {
            if let Some(i) = header.iter().position(|h| *h == key) {
                if i < failure && !fields[i].is_empty() {
                    let v: f64 = fields[i]
                        .parse()
                        .map_err(|e| bad(path, n, format!("{key} {:?}: {e}", fields[i])))?;
                    metrics.insert(key.to_string(), v);
                }
            }
        }
        rows.push(RolloutRow {
            scenario: fields[sc].to_string(),
            variant: fields[va].to_string(),
            tracker: fields[tr].to_string(),
            index: num(ix, "index")? as usize,
            seed: num(se, "seed")?,
            upright: match fields[up] {
                "true" => true,
                "false" => false,
                o => {
                    return Err(bad(
                        path,
                        n,
                        format!("upright {o:?}: expected true or false"),
                    ))
                }
            },
            metrics,
        });
    }
    Ok(rows)
}

/// One metric of one scenario × tracker, `b` against `a` on their shared upright rollouts.
#[derive(Debug, Clone, PartialEq)]
pub struct PairedDelta {
    /// Scenario.
    pub scenario: String,
    /// Tracker.
    pub tracker: String,
    /// Metric key.
    pub metric: String,
    /// Pairs (same scenario, tracker, index and seed; both upright, both with the metric).
    pub pairs: usize,
    /// Rollouts of the scenario × tracker under `a` (the pairs' denominator).
    pub rollouts: usize,
    /// Mean of `a` over the pairs.
    pub mean_a: f64,
    /// Mean of `b` over the pairs.
    pub mean_b: f64,
    /// Mean of `b − a` over the pairs, and its 95 % interval (normal approximation; none
    /// below 2 pairs).
    pub mean_difference: f64,
    /// Half-width of the 95 % interval of the mean difference.
    pub ci95_half_width: Option<f64>,
}

/// Compares variant `b` with variant `a`, per scenario × tracker and metric, on the rollouts
/// where both stayed upright.
pub fn paired_compare(rows: &[RolloutRow], a: &str, b: &str) -> Vec<PairedDelta> {
    let mut cells: Vec<(&str, &str)> = Vec::new();
    for r in rows.iter().filter(|r| r.variant == a) {
        if !cells.contains(&(r.scenario.as_str(), r.tracker.as_str())) {
            cells.push((&r.scenario, &r.tracker));
        }
    }
    let mut out = Vec::new();
    for (sc, tr) in cells {
        let of = |v: &str| -> Vec<&RolloutRow> {
            rows.iter()
                .filter(|r| r.variant == v && r.scenario == sc && r.tracker == tr)
                .collect()
        };
        let (ra, rb) = (of(a), of(b));
        for (key, _) in METRICS {
            let pairs: Vec<(f64, f64)> = ra
                .iter()
                .filter(|x| x.upright)
                .filter_map(|x| {
                    let y = rb
                        .iter()
                        .find(|y| y.index == x.index && y.seed == x.seed && y.upright)?;
                    Some((*x.metrics.get(key)?, *y.metrics.get(key)?))
                })
                .collect();
            if pairs.is_empty() {
                continue;
            }
            let n = pairs.len() as f64;
            let d: Vec<f64> = pairs.iter().map(|(x, y)| y - x).collect();
            let md = d.iter().sum::<f64>() / n;
            let ci = (pairs.len() > 1).then(|| {
                let var = d.iter().map(|v| (v - md).powi(2)).sum::<f64>() / (n - 1.0);
                1.96 * (var / n).sqrt()
            });
            out.push(PairedDelta {
                scenario: sc.to_string(),
                tracker: tr.to_string(),
                metric: key.to_string(),
                pairs: pairs.len(),
                rollouts: ra.len(),
                mean_a: pairs.iter().map(|p| p.0).sum::<f64>() / n,
                mean_b: pairs.iter().map(|p| p.1).sum::<f64>() / n,
                mean_difference: md,
                ci95_half_width: ci,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_rollouts_where_both_stayed_up_are_paired() {
        let dir = std::env::temp_dir().join(format!("wbumi-paired-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("rollouts.csv");
        let mut csv = String::from("scenario,variant,tracker,index,seed,success,upright,completed,fall_time_s,missed_grasps,generator_calls,sim_seconds,switches");
        for (k, _) in METRICS {
            csv.push(',');
            csv.push_str(k);
        }
        csv.push_str(",failure\n");
        let blank = ",".repeat(METRICS.len() - 1);
        // a: 2, 4, 6 cm (index 2 fell with 0.1 cm up to its fall); b: 3, 5, 9 (all up)
        for (v, i, up, ee) in [
            ("a", 0, true, 2.0),
            ("a", 1, true, 4.0),
            ("a", 2, false, 0.1),
            ("b", 0, true, 3.0),
            ("b", 1, true, 5.0),
            ("b", 2, true, 9.0),
        ] {
            csv.push_str(&format!(
                "s,{v},pd,{i},{},true,{up},true,,0,0,1.000,,{ee}{blank},\"fell, at 1 s\"\n",
                10 + i
            ));
        }
        std::fs::write(&path, csv).unwrap();
        let rows = read_rollouts_csv(&path).unwrap();
        assert_eq!(rows.len(), 6);
        let d = paired_compare(&rows, "a", "b");
        assert_eq!(d.len(), 1, "only EE position has values: {d:?}");
        let e = &d[0];
        assert_eq!((e.pairs, e.rollouts), (2, 3));
        assert_eq!((e.mean_a, e.mean_b, e.mean_difference), (3.0, 4.0, 1.0));
        assert_eq!(e.ci95_half_width, Some(0.0));
        std::fs::write(&path, "scenario,variant\ns,a\n").unwrap();
        let err = read_rollouts_csv(&path).unwrap_err().to_string();
        assert!(
            err.contains("rollouts.csv") && err.contains("tracker"),
            "{err}"
        );
    }
}
