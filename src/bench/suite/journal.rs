//! A run's journal (`journal.jsonl` in its results folder): a header line (the suite as
//! resolved, its provenance and the slice of the jobs the run owns), then one line per
//! finished rollout, each appended with one write and synced, so that a killed run keeps
//! every rollout it finished. `wbumi bench --resume` continues a journal; `wbumi merge`
//! joins the journals of a suite's shards into one result.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};

use super::{RolloutRecord, SegmentTiming, SuiteError, SuitePlan, SuiteSpec};
use crate::bench::provenance::Provenance;

/// The journal's file name in a results folder.
pub const JOURNAL_FILE: &str = "journal.jsonl";

/// The most rollouts a journal's suite may have (a bound on what a corrupted header can ask).
const MAX_JOBS: usize = 100_000_000;

/// The journal format this build writes and reads.
const FORMAT: u32 = 1;

/// The K-th of N deterministic slices of a suite's jobs: job `j` belongs to slice
/// `j mod N + 1`, so every slice holds every cell's rollouts in turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// K, from 1.
    pub index: usize,
    /// N.
    pub count: usize,
}

impl Shard {
    /// The whole suite (1/1).
    pub const WHOLE: Shard = Shard { index: 1, count: 1 };

    /// Whether job `job` belongs to this slice.
    pub fn owns(&self, job: usize) -> bool {
        job % self.count == self.index - 1
    }

    /// This slice's jobs of a suite of `total`.
    pub fn jobs(&self, total: usize) -> Vec<usize> {
        (0..total).filter(|&j| self.owns(j)).collect()
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl std::str::FromStr for Shard {
    type Err = String;

    /// `K/N` with 1 <= K <= N.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| format!("{s:?}: expected K/N (the K-th of N slices), e.g. 2/7"))?;
        let parse = |v: &str, what: &str| {
            v.trim()
                .parse::<usize>()
                .map_err(|e| format!("{s:?}: {what} {v:?}: {e}"))
        };
        let (index, count) = (parse(k, "K")?, parse(n, "N")?);
        if count == 0 || index == 0 || index > count {
            return Err(format!("{s:?}: expected 1 <= K <= N"));
        }
        Ok(Shard { index, count })
    }
}

/// The journal's first line.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct JournalHeader {
    /// The journal format.
    pub wbumi_journal: u32,
    /// The suite as resolved (the command line's overrides applied).
    pub suite: SuiteSpec,
    /// The files the suite was read with (suite file, gains file), hashed into the provenance.
    pub suite_files: Vec<PathBuf>,
    /// The slice of the jobs this run owns.
    pub shard: Shard,
    /// The suite's jobs (all slices).
    pub jobs: usize,
    /// The provenance the run started with.
    pub provenance: Provenance,
}

impl JournalHeader {
    /// The header of a run of `plan`'s slice `shard`.
    pub fn new(plan: &SuitePlan, suite_files: &[PathBuf], shard: Shard) -> Self {
        Self {
            wbumi_journal: FORMAT,
            suite: plan.spec.clone(),
            suite_files: suite_files.to_vec(),
            shard,
            jobs: plan.job_count(),
            provenance: plan.provenance.clone(),
        }
    }

    /// Refuses a plan whose checkout, inputs or parameters differ from the journal's, naming
    /// the differences (a run continues or merges only with what it started with).
    pub fn check_plan(&self, plan: &SuitePlan, file: &Path) -> Result<(), SuiteError> {
        self.check_against(plan, file, true)
    }

    /// As [`Self::check_plan`], the commit left out: for a process that only summarizes the
    /// rollouts (`wbumi merge`), whose inputs and parameters must still be the run's.
    pub fn check_inputs(&self, plan: &SuitePlan, file: &Path) -> Result<(), SuiteError> {
        self.check_against(plan, file, false)
    }

    fn check_against(&self, plan: &SuitePlan, file: &Path, code: bool) -> Result<(), SuiteError> {
        let differences: Vec<String> = self
            .provenance
            .differences(&plan.provenance)
            .into_iter()
            .filter(|d| code || !d.starts_with("commit:"))
            .collect();
        if differences.is_empty() && plan.job_count() == self.jobs {
            return Ok(());
        }
        Err(SuiteError::Invalid {
            file: file.to_path_buf(),
            field: "provenance".into(),
            message: format!(
                "this checkout's inputs differ from the run's ({}); continue or merge it with the commit and files it started with",
                differences.join("; ")
            ),
        })
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SegmentLine {
    segment: SegmentTiming,
}

/// A journal as read back: its header, records and segments.
#[derive(Debug, Clone)]
pub struct JournalState {
    /// The file.
    pub file: PathBuf,
    /// The header.
    pub header: JournalHeader,
    /// The finished rollouts, in the order they finished.
    pub records: Vec<RolloutRecord>,
    /// The processes that ran them and finished.
    pub segments: Vec<SegmentTiming>,
    /// Bytes of the complete lines (a torn last line, from a kill during its write, is
    /// after them).
    complete_len: u64,
}

impl JournalState {
    /// Reads `dir/journal.jsonl`; a last line without its newline (a kill during its write)
    /// is left out, any other unreadable line is an error naming it. The records are checked
    /// against the header: each of the slice's jobs at most once.
    pub fn read(dir: &Path) -> Result<Self, SuiteError> {
        let file = dir.join(JOURNAL_FILE);
        let bytes = std::fs::read(&file).map_err(|e| SuiteError::File {
            file: file.clone(),
            message: e.to_string(),
        })?;
        let bad = |line: usize, message: String| SuiteError::Invalid {
            file: file.clone(),
            field: format!("line {line}"),
            message,
        };
        let complete_len = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        let text = std::str::from_utf8(&bytes[..complete_len])
            .map_err(|e| bad(0, format!("not UTF-8: {e}")))?;
        let mut lines = text.lines().enumerate();
        let header: JournalHeader = match lines.next() {
            Some((_, l)) => serde_json::from_str(l).map_err(|e| {
                bad(
                    1,
                    format!("not a wbumi journal header (this build writes format {FORMAT}): {e}"),
                )
            })?,
            None => {
                return Err(bad(
                    1,
                    "empty: no header (the run was killed before its first line)".into(),
                ))
            }
        };
        if header.shard.count == 0
            || header.shard.index == 0
            || header.shard.index > header.shard.count
        {
            return Err(bad(
                1,
                format!("shard {}: expected 1 <= K <= N", header.shard),
            ));
        }
        if header.jobs > MAX_JOBS {
            return Err(bad(
                1,
                format!(
                    "jobs {}: more than a suite can have ({MAX_JOBS})",
                    header.jobs
                ),
            ));
        }
        if header.wbumi_journal != FORMAT {
            return Err(bad(
                1,
                format!(
                    "journal format {} (this build reads {FORMAT})",
                    header.wbumi_journal
                ),
            ));
        }
        let mut records = Vec::new();
        let mut segments = Vec::new();
        for (i, l) in lines {
            if l.starts_with("{\"segment\"") {
                let s: SegmentLine =
                    serde_json::from_str(l).map_err(|e| bad(i + 1, e.to_string()))?;
                segments.push(s.segment);
            } else {
                let r: RolloutRecord =
                    serde_json::from_str(l).map_err(|e| bad(i + 1, e.to_string()))?;
                records.push(r);
            }
        }
        let state = Self {
            file,
            header,
            records,
            segments,
            complete_len: complete_len as u64,
        };
        state.check_records()?;
        Ok(state)
    }

    /// Each record a job of the header's slice, none twice.
    fn check_records(&self) -> Result<(), SuiteError> {
        let h = &self.header;
        let mut seen = BTreeMap::new();
        for (n, r) in self.records.iter().enumerate() {
            let problem = if r.job >= h.jobs {
                Some(format!("job {} of a suite of {}", r.job, h.jobs))
            } else if !h.shard.owns(r.job) {
                Some(format!("job {} is not in slice {}", r.job, h.shard))
            } else {
                seen.insert(r.job, n).map(|first| {
                    format!(
                        "job {} recorded twice (records {} and {})",
                        r.job,
                        first + 1,
                        n + 1
                    )
                })
            };
            if let Some(message) = problem {
                return Err(SuiteError::Invalid {
                    file: self.file.clone(),
                    field: format!("record {}", n + 1),
                    message,
                });
            }
        }
        Ok(())
    }

    /// The slice's jobs not recorded yet, in suite order.
    pub fn missing(&self) -> Vec<usize> {
        let done: std::collections::BTreeSet<usize> = self.records.iter().map(|r| r.job).collect();
        self.header
            .shard
            .jobs(self.header.jobs)
            .into_iter()
            .filter(|j| !done.contains(j))
            .collect()
    }
}

/// An open journal that finished rollouts are appended to (from any thread).
pub struct Journal {
    file: PathBuf,
    handle: Mutex<File>,
}

impl Journal {
    /// Starts `dir/journal.jsonl` with `header` (replacing a journal that was there).
    pub fn create(dir: &Path, header: &JournalHeader) -> Result<Self, SuiteError> {
        let file = dir.join(JOURNAL_FILE);
        let mut line = serde_json::to_string(header).expect("header serializes");
        line.push('\n');
        crate::motion::write_atomic(&file, line.as_bytes()).map_err(|e| SuiteError::File {
            file: file.clone(),
            message: e.to_string(),
        })?;
        Self::open_append(file)
    }

    /// Opens a journal read back for appending, cutting off a torn last line.
    pub fn reopen(state: &JournalState) -> Result<Self, SuiteError> {
        let io = |e: std::io::Error| SuiteError::File {
            file: state.file.clone(),
            message: e.to_string(),
        };
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&state.file)
            .map_err(io)?;
        f.set_len(state.complete_len).map_err(io)?;
        f.sync_all().map_err(io)?;
        Self::open_append(state.file.clone())
    }

    fn open_append(file: PathBuf) -> Result<Self, SuiteError> {
        let handle = std::fs::OpenOptions::new()
            .append(true)
            .open(&file)
            .map_err(|e| SuiteError::File {
                file: file.clone(),
                message: e.to_string(),
            })?;
        Ok(Self {
            file,
            handle: Mutex::new(handle),
        })
    }

    fn append_line(&self, mut line: String) -> Result<(), SuiteError> {
        line.push('\n');
        let mut f = self.handle.lock().expect("journal lock not poisoned");
        f.write_all(line.as_bytes())
            .and_then(|()| f.sync_data())
            .map_err(|e| SuiteError::File {
                file: self.file.clone(),
                message: e.to_string(),
            })
    }

    /// Appends a finished rollout.
    pub fn append(&self, record: &RolloutRecord) -> Result<(), SuiteError> {
        self.append_line(serde_json::to_string(record).expect("record serializes"))
    }

    /// Appends the timing of a process that finished its share.
    pub fn append_segment(&self, segment: &SegmentTiming) -> Result<(), SuiteError> {
        self.append_line(
            serde_json::to_string(&SegmentLine {
                segment: segment.clone(),
            })
            .expect("segment serializes"),
        )
    }
}

/// Reads the journals of a suite's shards and checks that they are one suite's slices, all
/// of them once and each complete: the same suite, jobs, slice count and provenance (commit,
/// input hashes, parameters). Returns the common header, every record and every segment.
pub fn merge_journals(
    dirs: &[PathBuf],
) -> Result<(JournalHeader, Vec<RolloutRecord>, Vec<SegmentTiming>), SuiteError> {
    let states: Vec<JournalState> = dirs
        .iter()
        .map(|d| JournalState::read(d))
        .collect::<Result<_, _>>()?;
    let Some(first) = states.first() else {
        return Err(SuiteError::File {
            file: PathBuf::from("merge"),
            message: "no shard folders given".into(),
        });
    };
    let h0 = &first.header;
    let mismatch = |s: &JournalState, field: &str, message: String| SuiteError::Invalid {
        file: s.file.clone(),
        field: field.into(),
        message: format!("{message} (against {})", first.file.display()),
    };
    let mut slices: BTreeMap<usize, &JournalState> = BTreeMap::new();
    for s in &states {
        let h = &s.header;
        if h.suite != h0.suite {
            let a = serde_json::to_value(&h0.suite).expect("suite serializes");
            let b = serde_json::to_value(&h.suite).expect("suite serializes");
            let fields: Vec<String> = a
                .as_object()
                .into_iter()
                .flatten()
                .chain(b.as_object().into_iter().flatten())
                .filter(|(k, _)| a.get(k.as_str()) != b.get(k.as_str()))
                .map(|(k, _)| k.clone())
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect();
            return Err(mismatch(
                s,
                "suite",
                format!("another suite (differing in: {})", fields.join(", ")),
            ));
        }
        if h.shard.count != h0.shard.count || h.jobs != h0.jobs {
            return Err(mismatch(
                s,
                "shard",
                format!(
                    "slice {} of a suite of {} jobs, not of {} slices of {}",
                    h.shard, h.jobs, h0.shard.count, h0.jobs
                ),
            ));
        }
        let differences = h0.provenance.differences(&h.provenance);
        if !differences.is_empty() {
            return Err(mismatch(
                s,
                "provenance",
                format!("ran other code or inputs: {}", differences.join("; ")),
            ));
        }
        if let Some(other) = slices.insert(h.shard.index, s) {
            return Err(mismatch(
                s,
                "shard",
                format!(
                    "slice {} given twice: here and in {}",
                    h.shard,
                    other.file.display()
                ),
            ));
        }
    }
    let absent: Vec<String> = (1..=h0.shard.count)
        .filter(|k| !slices.contains_key(k))
        .map(|k| format!("{k}/{}", h0.shard.count))
        .collect();
    if !absent.is_empty() {
        return Err(SuiteError::Invalid {
            file: PathBuf::from("merge"),
            field: "shard".into(),
            message: format!("slices missing: {}", absent.join(", ")),
        });
    }
    let mut records = Vec::new();
    let mut segments = Vec::new();
    for s in slices.into_values() {
        let missing = s.missing();
        if let Some(&j) = missing.first() {
            return Err(SuiteError::Invalid {
                file: s.file.clone(),
                field: "rollouts".into(),
                message: format!(
                    "slice {} is incomplete: {} of its {} rollouts not recorded (the first: job {j}); continue it with `wbumi bench --resume {}`",
                    s.header.shard,
                    missing.len(),
                    s.header.shard.jobs(s.header.jobs).len(),
                    s.file.parent().unwrap_or(Path::new(".")).display()
                ),
            });
        }
        records.extend(s.records.iter().cloned());
        segments.extend(s.segments.iter().cloned());
    }
    Ok((h0.clone(), records, segments))
}

/// Runs the jobs of `state`'s slice that it has not recorded (all of them for a new
/// journal), appending each to `journal` as it finishes and then this process's segment.
/// Returns every record of the slice and every segment, the earlier ones included.
#[allow(clippy::too_many_arguments)]
pub fn run_slice(
    plan: &SuitePlan,
    state: JournalState,
    journal: &Journal,
    model: &crate::robot::RobotModel,
    table: &crate::robot::ActuatorTable,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<(Vec<RolloutRecord>, Vec<SegmentTiming>), SuiteError> {
    let jobs = state.missing();
    let clock = std::time::Instant::now();
    let (new, threads) = plan.run_jobs(model, table, &jobs, threads, &|r, d, n| {
        journal.append(r)?;
        progress(d, n);
        Ok(())
    })?;
    let segment = SegmentTiming {
        shard: state.header.shard.to_string(),
        threads,
        cpu_model: super::cpu_model(),
        rollouts: new.len(),
        wall_s: clock.elapsed().as_secs_f64(),
    };
    journal.append_segment(&segment)?;
    let mut records = state.records;
    records.extend(new);
    let mut segments = state.segments;
    segments.push(segment);
    Ok((records, segments))
}

impl JournalState {
    /// The state of a journal just created with `header` (nothing recorded).
    pub fn new(dir: &Path, header: JournalHeader) -> Self {
        Self {
            file: dir.join(JOURNAL_FILE),
            header,
            records: Vec::new(),
            segments: Vec::new(),
            complete_len: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_partition_the_jobs_and_parse_as_k_of_n() {
        for n in [1, 3, 7] {
            let mut all: Vec<usize> = (1..=n)
                .flat_map(|k| Shard { index: k, count: n }.jobs(80))
                .collect();
            all.sort();
            assert_eq!(all, (0..80).collect::<Vec<_>>());
        }
        assert_eq!(
            "2/7".parse::<Shard>().unwrap(),
            Shard { index: 2, count: 7 }
        );
        for bad in ["0/3", "4/3", "3", "a/3", "1/0", ""] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn a_header_with_an_impossible_slice_is_refused() {
        let dir = std::env::temp_dir().join(format!("wbumi-journal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let header = r#"{"wbumi_journal":1,"suite":{"name":"x","scenarios":["a"],"variants":["ik"],"rollouts":1},"suite_files":[],"shard":{"index":1,"count":0},"jobs":4,"provenance":{"commit":null,"dirty":null,"inputs":{},"parameters":{}}}"#;
        std::fs::write(dir.join(JOURNAL_FILE), format!("{header}\n{{\"job\":3}}\n")).unwrap();
        let e = JournalState::read(&dir).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("shard 1/0"), "{e}");
        let huge = header
            .replace(r#""count":0"#, r#""count":1"#)
            .replace(r#""jobs":4"#, r#""jobs":1000000000000"#);
        std::fs::write(dir.join(JOURNAL_FILE), format!("{huge}\n")).unwrap();
        let e = JournalState::read(&dir).unwrap_err().to_string();
        assert!(e.contains("jobs 1000000000000"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
