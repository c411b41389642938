//! A suite run in 1, 3 or 7 shards and merged, or killed and resumed, gives the bytes of one
//! uninterrupted run; the cluster recipes' entry scripts (docs/cluster/shard.sh and
//! merge.sh, the commands the Slurm array and the Kubernetes Indexed Job run) run here as
//! local processes; merge refuses what is not one suite's complete set of slices.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn wbumi() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_wbumi"));
    c.env("RUST_BACKTRACE", "0");
    c
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wbumi-shards-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(what: &str, out: Output) -> String {
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn refused(what: &str, out: Output, expect: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{what} was accepted");
    for e in expect {
        assert!(err.contains(e), "{what}: {e:?} not in {err}");
    }
}

/// The two deterministic files of two results are equal byte for byte.
fn assert_same_result(a: &Path, b: &Path) {
    for f in ["summary.json", "rollouts.csv"] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(
            x == y,
            "{f} of {} differs from {}'s",
            b.display(),
            a.display()
        );
    }
}

/// The recipes' shard script for slices 1..=n, all at once as local processes, with the
/// slice index in the variable the engine sets (`index(k)` gives its value), then merge.sh.
fn run_recipe(results: &Path, n: usize, var: &str, index: impl Fn(usize) -> usize, extra: &str) {
    let script = |name: &str| {
        let mut c = Command::new("bash");
        c.arg(repo().join("docs/cluster").join(name))
            .env("WBUMI_BIN", env!("CARGO_BIN_EXE_wbumi"))
            .env("WBUMI_SUITE", "ci")
            .env("WBUMI_SHARDS", n.to_string())
            .env("WBUMI_RESULTS", results)
            .env("WBUMI_THREADS", "1")
            .env("WBUMI_BENCH_ARGS", extra)
            .env("RUST_BACKTRACE", "0")
            .env_remove("SLURM_ARRAY_TASK_ID")
            .env_remove("JOB_COMPLETION_INDEX");
        c
    };
    let tasks: Vec<_> = (1..=n)
        .map(|k| {
            script("shard.sh")
                .env(var, index(k).to_string())
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for (k, t) in tasks.into_iter().enumerate() {
        ok(
            &format!("shard {}/{n}", k + 1),
            t.wait_with_output().unwrap(),
        );
    }
    ok("merge.sh", script("merge.sh").output().unwrap());
}

/// Rewrites the header (first line) of a copy of a shard's journal.
fn tampered_copy(shard: &Path, to: &Path, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    std::fs::create_dir_all(to).unwrap();
    let text = std::fs::read_to_string(shard.join("journal.jsonl")).unwrap();
    let (head, rest) = text.split_once('\n').unwrap();
    let mut h: serde_json::Value = serde_json::from_str(head).unwrap();
    edit(&mut h);
    std::fs::write(to.join("journal.jsonl"), format!("{h}\n{rest}")).unwrap();
    to.to_path_buf()
}

#[test]
fn the_ci_suite_merged_from_1_3_and_7_shards_equals_one_run() {
    let tmp = scratch("ci");
    let one = tmp.join("one");
    // every cell of the CI suite (4 trackers x 4 scenarios x 5 variants), one rollout each
    ok(
        "one process",
        wbumi()
            .args([
                "bench",
                "--suite",
                "ci",
                "--rollouts",
                "1",
                "--threads",
                "2",
                "--out",
            ])
            .arg(&one)
            .output()
            .unwrap(),
    );
    // N = 1: the run's own journal, merged
    let m1 = tmp.join("merged-1");
    ok(
        "merge 1/1",
        wbumi()
            .arg("merge")
            .arg(&one)
            .arg("--out")
            .arg(&m1)
            .output()
            .unwrap(),
    );
    assert_same_result(&one, &m1);
    // N = 3 as a Slurm array's tasks (SLURM_ARRAY_TASK_ID = 1..3)
    let slurm = tmp.join("slurm");
    run_recipe(&slurm, 3, "SLURM_ARRAY_TASK_ID", |k| k, "--rollouts 1");
    assert_same_result(&one, &slurm.join("merged"));
    // N = 7 as a Kubernetes Indexed Job's pods (JOB_COMPLETION_INDEX = 0..6)
    let k8s = tmp.join("k8s");
    run_recipe(&k8s, 7, "JOB_COMPLETION_INDEX", |k| k - 1, "--rollouts 1");
    assert_same_result(&one, &k8s.join("merged"));

    let shard = |k: usize| slurm.join(format!("shard-{k}-of-3"));
    let merge = |dirs: &[PathBuf]| {
        wbumi()
            .arg("merge")
            .args(dirs)
            .arg("--out")
            .arg(tmp.join("refused"))
            .output()
            .unwrap()
    };
    refused(
        "a slice missing",
        merge(&[shard(1), shard(3)]),
        &["slices missing: 2/3"],
    );
    refused(
        "a slice twice",
        merge(&[shard(1), shard(2), shard(2), shard(3)]),
        &["slice 2/3 given twice"],
    );
    refused(
        "slices of two splits",
        merge(&[shard(1), shard(2), k8s.join("shard-3-of-7")]),
        &["shard-3-of-7", "not of 3 slices"],
    );
    let other_commit = tampered_copy(&shard(2), &tmp.join("other-commit"), |h| {
        h["provenance"]["commit"] = "0123456789abcdef0123456789abcdef01234567".into();
    });
    refused(
        "a slice of another commit",
        merge(&[shard(1), other_commit, shard(3)]),
        &["other-commit", "provenance", "commit: "],
    );
    let other_input = tampered_copy(&shard(3), &tmp.join("other-input"), |h| {
        let inputs = h["provenance"]["inputs"].as_object_mut().unwrap();
        let key = inputs
            .keys()
            .find(|k| k.ends_with("shelf_pnp.toml"))
            .unwrap()
            .clone();
        inputs[&key] = "00".repeat(32).into();
    });
    refused(
        "a slice of other inputs",
        merge(&[shard(1), shard(2), other_input]),
        &["other-input", "shelf_pnp.toml"],
    );
    let other_suite = tampered_copy(&shard(2), &tmp.join("other-suite"), |h| {
        h["suite"]["seed"] = 5.into();
    });
    refused(
        "a slice of another suite",
        merge(&[shard(1), other_suite, shard(3)]),
        &["another suite (differing in: seed)"],
    );
    // a slice with its last rollout lost
    let short = tmp.join("incomplete");
    std::fs::create_dir_all(&short).unwrap();
    let text = std::fs::read_to_string(shard(1).join("journal.jsonl")).unwrap();
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| !l.starts_with("{\"segment\""))
        .collect();
    std::fs::write(
        short.join("journal.jsonl"),
        kept[..kept.len() - 1].join("\n") + "\n",
    )
    .unwrap();
    refused(
        "an incomplete slice",
        merge(&[short.clone(), shard(2), shard(3)]),
        &["slice 1/3 is incomplete: 1 of its", "wbumi bench --resume"],
    );
    // resuming it runs the one rollout and the slice merges again
    ok(
        "resume the incomplete slice",
        wbumi()
            .arg("bench")
            .arg("--resume")
            .arg(&short)
            .output()
            .unwrap(),
    );
    let again = tmp.join("merged-again");
    ok(
        "merge after resume",
        wbumi()
            .arg("merge")
            .args([&short, &shard(2), &shard(3)])
            .arg("--out")
            .arg(&again)
            .output()
            .unwrap(),
    );
    assert_same_result(&one, &again);
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn a_run_killed_mid_way_and_resumed_equals_an_uninterrupted_one() {
    let tmp = scratch("resume");
    let args = [
        "bench",
        "--suite",
        "ci",
        "--rollouts",
        "3",
        "--trackers",
        "pd",
        "--variants",
        "ik",
        "wbumi",
        "--threads",
        "2",
        "--out",
    ];
    let whole = tmp.join("whole");
    ok(
        "uninterrupted",
        wbumi().args(args).arg(&whole).output().unwrap(),
    );
    let killed = tmp.join("killed");
    let mut child = wbumi()
        .args(args)
        .arg(&killed)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let journal = killed.join("journal.jsonl");
    let lines = || {
        std::fs::read_to_string(&journal)
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    let start = std::time::Instant::now();
    while lines() < 8 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it was killed"
        );
        assert!(
            start.elapsed().as_secs() < 300,
            "no rollout journaled in 300 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let recorded = lines() - 1;
    assert!(
        recorded < 24,
        "the run finished before the kill ({recorded} rollouts)"
    );
    assert!(!killed.join("summary.json").exists());
    // a fresh run into the folder is refused, naming --resume
    refused(
        "a new run over an unfinished one",
        wbumi().args(args).arg(&killed).output().unwrap(),
        &["unfinished run", "--resume"],
    );
    // a torn last line (a kill during its write) is cut off and that rollout runs again
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(&journal)
        .unwrap();
    std::io::Write::write_all(&mut f, b"{\"job\":3,\"rollout\":{\"scen").unwrap();
    drop(f);
    let out = ok(
        "resume",
        wbumi()
            .arg("bench")
            .arg("--resume")
            .arg(&killed)
            .output()
            .unwrap(),
    );
    assert!(out.contains("wrote"), "{out}");
    assert_same_result(&whole, &killed);
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(killed.join("timing.json")).unwrap())
            .unwrap();
    assert_eq!(
        timing["segments"][0]["rollouts"].as_u64(),
        Some(24 - recorded as u64),
        "{timing}"
    );
    // a journal from another checkout's inputs is refused on resume
    let other = tampered_copy(&killed, &tmp.join("other"), |h| {
        h["provenance"]["parameters"]["control_hz"] = 25.0.into();
    });
    refused(
        "resume with other parameters",
        wbumi()
            .arg("bench")
            .arg("--resume")
            .arg(&other)
            .output()
            .unwrap(),
        &["provenance", "control_hz"],
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
