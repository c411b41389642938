//! The suite is deterministic whatever the thread count, and its files are complete.

use wbumi::bench::suite::{rollouts_csv, run_suite, write_results, SuiteSpec, Tolerance};
use wbumi::robot::load_g1;
use wbumi::scenario::scenario_dir;
use wbumi::trackers::TrackerKind;

mod common;
use common::short_scenarios;

#[test]
fn the_same_seeds_give_identical_summaries_at_one_and_two_threads() {
    let (model, table) = load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-suite-{}", std::process::id()));
    let spec = SuiteSpec {
        name: "det".into(),
        scenarios: short_scenarios(&dir.join("scenarios")),
        // wbumi: the shipped checkpoint, whose candle inference must be thread-count independent too
        variants: vec!["ik".into(), "direct-ee".into(), "wbumi".into()],
        declared_variants: Vec::new(),
        rollouts: 2,
        seed: 7,
        physics: wbumi::sim::PhysicsPreset::Fast,
        trackers: vec![TrackerKind::Pd],
        tracker: None,
        balance_gains: None,
        tolerance: Tolerance::default(),
        latency: Default::default(),
        perturbations: Vec::new(),
    };
    let a = run_suite(&spec, &model, &table, 1, &|_, _| {}).unwrap();
    let b = run_suite(&spec, &model, &table, 2, &|_, _| {}).unwrap();
    assert_eq!(a.timing.threads, 1);
    assert_eq!(b.timing.threads, 2);
    let ja = serde_json::to_string_pretty(&a.summary).unwrap();
    let jb = serde_json::to_string_pretty(&b.summary).unwrap();
    assert_eq!(ja, jb, "summary.json differs between 1 and 2 threads");
    assert_eq!(rollouts_csv(&a.rollouts), rollouts_csv(&b.rollouts));
    // rollouts really differ from each other (seeded noise), and every rollout ran
    assert_eq!(a.rollouts.len(), 12);
    assert!(
        a.rollouts.iter().all(|r| r.metrics.is_some() && r.upright),
        "{:?}",
        a.rollouts
    );
    let ee: Vec<f64> = a
        .rollouts
        .iter()
        .map(|r| r.metrics.as_ref().unwrap().ee_pos_cm)
        .collect();
    assert!(ee[0] != ee[1], "two seeds gave the same EE error: {ee:?}");
    // the IK variant has whole-body metrics, direct-ee none
    let ik = &a.summary.cells[0];
    assert_eq!(ik.variant, "ik");
    assert!(ik.metrics["mpjpe_cm"].is_some());
    assert!(a.summary.cells[1].metrics["mpjpe_cm"].is_none());
    let wb = &a.summary.cells[2];
    assert_eq!(wb.variant, "wbumi");
    assert!(
        a.rollouts
            .iter()
            .filter(|r| r.variant == "wbumi")
            .all(|r| r.generator_calls >= 2),
        "{:?}",
        a.rollouts
    );
    // the files
    let out = dir.join("results");
    let written = write_results(&out, &a).unwrap();
    assert!(written
        .iter()
        .all(|p| std::fs::metadata(p).unwrap().len() > 0));
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(
        report.contains("### drawer_close") && report.contains("Success rates"),
        "{report}"
    );
    let back = wbumi::bench::suite::read_summary(&out.join("summary.json")).unwrap();
    assert_eq!(back, a.summary);
    std::fs::remove_dir_all(&dir).ok();
}

/// A scenario with a motion clip: `replay` executes the clip; on a scenario without one it is
/// a failed rollout with its reason, not a panic.
#[test]
fn replay_runs_a_scenario_clip_and_fails_cleanly_without_one() {
    let (model, table) = load_g1().unwrap();
    let sim = wbumi::sim::SimConfig::fast();
    let replay = wbumi::deploy::Variant::named("replay").unwrap();
    let mut with_clip = wbumi::scenario::find_scenario(
        scenario_dir()
            .join("examples/low_reach.toml")
            .to_str()
            .unwrap(),
    )
    .unwrap();
    with_clip.duration_s = 2.0;
    let setup = |scenario| wbumi::deploy::RolloutSetup {
        model: &model,
        table: &table,
        sim: &sim,
        tracker: TrackerKind::Pd,
        balance_gains: None,
        scenario,
        variant: &replay,
        seed: 1,
        control_hz: 50.0,
    };
    let r = wbumi::deploy::run_rollout(&setup(&with_clip), None);
    assert!(r.success, "{r:?}");
    let m = r.metrics.unwrap();
    assert!(m.mpjpe_cm.unwrap() < 3.0, "{m:?}");
    // the EE script is the clip's own hands, so replaying it tracks them closely, and the
    // reference (the clip) puts its hands nearer the targets than the tracker does
    assert!(m.ee_pos_cm < 3.0, "{m:?}");
    let own = m.reference_ee_pos_cm.unwrap();
    assert!(own < 0.5 * m.ee_pos_cm, "{m:?}");
    let without = wbumi::scenario::find_scenario("drawer_close").unwrap();
    let r = wbumi::deploy::run_rollout(&setup(&without), None);
    assert!(
        !r.success
            && matches!(
                &r.failure,
                Some(wbumi::deploy::RolloutFailure::Setup { message })
                    if message.contains("needs a scenario with a motion")
            ),
        "{r:?}"
    );
}

/// A scenario with a recorded motion gets an FID column (executed motion against the clip,
/// under the shipped encoder); the task scenarios, without one, do not.
#[test]
fn scenarios_with_a_recorded_motion_get_an_fid() {
    let (model, table) = load_g1().unwrap();
    let spec = SuiteSpec {
        name: "fid".into(),
        scenarios: vec![scenario_dir()
            .join("examples/low_reach.toml")
            .display()
            .to_string()],
        variants: vec!["replay".into(), "ik".into()],
        declared_variants: Vec::new(),
        rollouts: 2,
        seed: 3,
        physics: wbumi::sim::PhysicsPreset::Fast,
        trackers: vec![TrackerKind::Pd],
        tracker: None,
        balance_gains: None,
        tolerance: Tolerance::default(),
        latency: Default::default(),
        perturbations: Vec::new(),
    };
    let run = run_suite(&spec, &model, &table, 2, &|_, _| {}).unwrap();
    // over the rollouts that stayed up: a cell whose rollouts all fell has none
    for c in &run.summary.cells {
        match c.fid {
            Some(f) => assert!(
                f.is_finite() && f >= 0.0 && c.measured > 0,
                "{}: {f}",
                c.variant
            ),
            None => assert_eq!(c.measured, 0, "{}: no FID", c.variant),
        }
    }
    assert!(
        run.summary.cells.iter().any(|c| c.fid.is_some()),
        "{:?}",
        run.summary
            .cells
            .iter()
            .map(|c| (&c.variant, c.measured))
            .collect::<Vec<_>>()
    );
    let report = wbumi::bench::suite::report_markdown(&run.summary, None);
    assert!(report.contains("FID vs the recorded motion"), "{report}");
}

/// A suite's `[balance_gains]` (or `bench --balance-gains`) reach the balance tracker of
/// every rollout and are written with the suite to summary.json and REPORT.md; a misspelled,
/// non-finite or misplaced gain is refused naming it.
#[test]
fn a_suites_balance_gains_reach_the_tracker_and_its_files() {
    let (model, table) = load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-gains-{}", std::process::id()));
    let scenarios = short_scenarios(&dir.join("scenarios"));
    let suite = |extra: &str, tracker: &str| {
        let path = dir.join("suite.toml");
        let text = format!(
            "name = \"gains\"\nscenarios = [{:?}]\nvariants = [\"ik\"]\nrollouts = 1\n\
             physics = \"fast\"\ntracker = \"{tracker}\"\n{extra}",
            scenarios[0]
        );
        std::fs::write(&path, text).unwrap();
        SuiteSpec::find(path.to_str().unwrap())
    };
    // the planner off: the one gain set, the others keep their defaults
    let spec = suite("[balance_gains]\nlook_ahead_s = 0.0\n", "balance").unwrap();
    let gains = spec.balance_gains.clone().unwrap();
    assert_eq!(gains.look_ahead_s, 0.0);
    assert_eq!(gains.k_dcm, wbumi::control::BalanceGains::default().k_dcm);
    let with = run_suite(&spec, &model, &table, 1, &|_, _| {}).unwrap();
    let without = run_suite(
        &SuiteSpec {
            balance_gains: None,
            ..spec.clone()
        },
        &model,
        &table,
        1,
        &|_, _| {},
    )
    .unwrap();
    let ee = |r: &wbumi::bench::suite::SuiteRun| r.rollouts[0].metrics.as_ref().unwrap().ee_pos_cm;
    assert!(
        ee(&with) != ee(&without),
        "the gains changed nothing: EE {} cm both",
        ee(&with)
    );
    let out = dir.join("results");
    write_results(&out, &with).unwrap();
    let back = wbumi::bench::suite::read_summary(&out.join("summary.json")).unwrap();
    assert_eq!(back.suite.balance_gains, Some(gains));
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(
        report.contains("trackers `balance` with balance gains `look_ahead_s = 0.0`"),
        "{report}"
    );
    // the two results' provenance names the gain that differs, and nothing else
    let (pw, po) = (
        with.summary.provenance.as_ref().unwrap(),
        without.summary.provenance.as_ref().unwrap(),
    );
    assert_eq!(pw.parameters["trackers.balance.look_ahead_s"], 0.0);
    let diff = po.differences(pw);
    assert_eq!(diff.len(), 1, "{diff:?}");
    assert!(
        diff[0].starts_with("parameter trackers.balance.look_ahead_s: ")
            && diff[0].ends_with(" -> 0.0"),
        "{diff:?}"
    );
    // every input is hashed under a path without the machine's folders
    assert!(
        pw.inputs.contains_key("models/g1/g1_29dof.urdf"),
        "{:?}",
        pw.inputs
    );
    assert!(
        pw.inputs.keys().all(|k| !k.starts_with('/')),
        "{:?}",
        pw.inputs
    );
    assert!(pw.inputs.values().all(|h| h.len() == 64), "{:?}", pw.inputs);
    assert!(report.contains("Provenance: commit"), "{report}");
    assert!(!report.contains(&*dir.to_string_lossy()), "{report}");
    // refused, naming the gain (or the table)
    for (extra, tracker, named) in [
        ("[balance_gains]\nk_dmc = 1.0\n", "balance", "k_dmc"),
        (
            "[balance_gains]\nk_dcm = nan\n",
            "balance",
            "balance_gains.k_dcm",
        ),
        (
            "[balance_gains]\nforce_decay_s = 0.0\n",
            "balance",
            "balance_gains.force_decay_s",
        ),
        ("[balance_gains]\nk_dcm = 1.0\n", "pd", "balance_gains"),
    ] {
        let e = suite(extra, tracker).unwrap_err().to_string();
        assert!(
            e.contains(named) && e.contains("suite.toml"),
            "{extra}: {e}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A suite built in code (or changed after it was read) is checked like a suite file: an
/// unknown variant or no rollouts is an error naming the field, not a
/// panic.
#[test]
fn a_suite_built_in_code_is_checked_before_it_runs() {
    let (model, table) = load_g1().unwrap();
    let good = SuiteSpec {
        name: "code".into(),
        scenarios: vec!["drawer_close".into()],
        variants: vec!["ik".into()],
        declared_variants: Vec::new(),
        rollouts: 1,
        seed: 0,
        physics: wbumi::sim::PhysicsPreset::Fast,
        trackers: vec![TrackerKind::Pd],
        tracker: None,
        balance_gains: None,
        tolerance: Tolerance::default(),
        latency: Default::default(),
        perturbations: Vec::new(),
    };
    for (spec, field) in [
        (
            SuiteSpec {
                variants: vec!["ik".into(), "nope".into()],
                ..good.clone()
            },
            "variants[1]",
        ),
        (
            SuiteSpec {
                rollouts: 0,
                ..good.clone()
            },
            "rollouts",
        ),
    ] {
        let e = match run_suite(&spec, &model, &table, 1, &|_, _| {}) {
            Ok(_) => panic!("{field}: the suite ran"),
            Err(e) => e.to_string(),
        };
        assert!(
            e.contains("suite code") && e.contains(field),
            "{field}: {e}"
        );
    }
}

/// The tracker axis: a suite of two trackers runs every scenario × variant under each, keeps
/// the cells apart (summary, rollouts.csv, REPORT, plots, compare) and counts the hybrid's
/// switches; the rollouts of a cell meet the same seeds under either tracker.
#[test]
fn a_suite_of_two_trackers_runs_every_cell_under_each() {
    let (model, table) = load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-trackers-{}", std::process::id()));
    let spec = SuiteSpec {
        name: "axis".into(),
        scenarios: short_scenarios(&dir.join("scenarios"))[..1].to_vec(),
        variants: vec!["ik".into()],
        declared_variants: Vec::new(),
        rollouts: 2,
        seed: 1,
        physics: wbumi::sim::PhysicsPreset::Fast,
        trackers: vec![TrackerKind::Pd, TrackerKind::Hybrid],
        tracker: None,
        balance_gains: None,
        tolerance: Tolerance::default(),
        latency: Default::default(),
        perturbations: Vec::new(),
    };
    let run = run_suite(&spec, &model, &table, 2, &|_, _| {}).unwrap();
    let cells: Vec<(&str, &str)> = run
        .summary
        .cells
        .iter()
        .map(|c| (c.tracker.as_str(), c.variant.as_str()))
        .collect();
    assert_eq!(cells, [("pd", "ik"), ("hybrid", "ik")]);
    assert_eq!(run.rollouts.len(), 4);
    let seeds = |t: &str| -> Vec<u64> {
        run.rollouts
            .iter()
            .filter(|r| r.tracker == t)
            .map(|r| r.seed)
            .collect()
    };
    assert_eq!(seeds("pd"), seeds("hybrid"));
    // pd has no modes; the hybrid reports its switches (a standing scenario: none needed)
    assert!(run.summary.cells[0].switches.is_none());
    let sw = run.summary.cells[1]
        .switches
        .as_ref()
        .expect("hybrid switches");
    assert!(sw.per_rollout >= 0.0 && sw.falls_after_switch <= sw.falls);
    assert!(run
        .rollouts
        .iter()
        .filter(|r| r.tracker == "hybrid")
        .all(|r| r.switch_times_s.is_some()));
    let csv = rollouts_csv(&run.rollouts);
    assert!(csv.starts_with("scenario,variant,tracker,"), "{csv}");
    assert_eq!(
        csv.lines().filter(|l| l.contains(",hybrid,")).count(),
        2,
        "{csv}"
    );
    let out = dir.join("results");
    write_results(&out, &run).unwrap();
    assert!(out.join("plots/pd").is_dir() && out.join("plots/hybrid").is_dir());
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    for part in [
        "## Tracker `pd`",
        "## Tracker `hybrid`",
        "## Success, tracker against tracker",
        "## Mode switches",
    ] {
        assert!(report.contains(part), "{part}: {report}");
    }
    let back = wbumi::bench::suite::read_summary(&out.join("summary.json")).unwrap();
    assert_eq!(back, run.summary);
    // compare keeps the trackers apart: a baseline cell of a tracker the new run lacks is
    // missing, even though the same scenario × variant ran under the other
    let compare = wbumi::bench::suite::compare;
    assert!(compare(&back, &run.summary, &spec.tolerance)
        .iter()
        .all(|d| !d.regression));
    let mut pd_only = run.summary.clone();
    pd_only.cells.retain(|c| c.tracker == "pd");
    let d = compare(&run.summary, &pd_only, &spec.tolerance);
    assert!(
        d.iter()
            .any(|d| d.tracker == "hybrid" && d.metric == "cell missing" && d.regression),
        "{d:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Suite files name trackers by name; an unknown one, one named twice, or `tracker` beside
/// `trackers` is refused naming the file, the field and the value; the one-tracker spelling
/// still reads.
#[test]
fn a_suites_trackers_are_checked_before_any_rollout() {
    let dir = std::env::temp_dir().join(format!("wbumi-tracker-names-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let suite = |trackers: &str| {
        let path = dir.join("suite.toml");
        let text = format!(
            "name = \"t\"\nscenarios = [\"drawer_close\"]\nvariants = [\"ik\"]\nrollouts = 1\n{trackers}\n"
        );
        std::fs::write(&path, text).unwrap();
        SuiteSpec::find(path.to_str().unwrap())
    };
    assert_eq!(suite("").unwrap().trackers, [TrackerKind::Pd]);
    assert_eq!(
        suite("tracker = \"balance\"").unwrap().trackers,
        [TrackerKind::Balance]
    );
    assert_eq!(
        suite("trackers = [\"pd\", \"loco-policy\", \"hybrid\"]")
            .unwrap()
            .trackers,
        [
            TrackerKind::Pd,
            TrackerKind::LocoPolicy,
            TrackerKind::Hybrid
        ]
    );
    for (text, named) in [
        ("trackers = [\"pd\", \"sonic\"]", "sonic"),
        ("trackers = [\"pd\", \"pd\"]", "trackers[1]"),
        ("trackers = []", "trackers"),
        ("tracker = \"pd\"\ntrackers = [\"hybrid\"]", "tracker"),
    ] {
        let e = suite(text).unwrap_err().to_string();
        assert!(e.contains("suite.toml") && e.contains(named), "{text}: {e}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A suite file declares its own variants: a copy of the shipped checkpoint under a new
/// name runs as the built-in `wbumi` does (same numbers, its own cell and provenance); a
/// declared variant that shadows a built-in name, names a folder without a checkpoint, or
/// gives a checkpoint to a non-learned base is refused, naming the field.
#[test]
fn a_suite_declares_a_variant_with_its_own_checkpoint() {
    let (model, table) = load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-declared-{}", std::process::id()));
    let copy = dir.join("checkpoint");
    std::fs::create_dir_all(&copy).unwrap();
    let shipped = wbumi::generator::wbumi::default_checkpoint_dir();
    for f in ["config.json", "manifest.json", "model.safetensors"] {
        std::fs::copy(shipped.join(f), copy.join(f)).unwrap();
    }
    let scenario = short_scenarios(&dir.join("scenarios"))[0].clone();
    // and untrained weights of the same config: the checkpoint is really the one loaded
    let untrained = dir.join("untrained");
    wbumi::generator::wbumi::train::write_untrained(
        &wbumi::generator::wbumi::model::DitConfig::small(),
        &untrained,
    )
    .unwrap();
    let text = format!(
        "name = \"declared\"\nscenarios = [{scenario:?}]\n\
         variants = [\"wbumi\", \"mine\", \"untrained\"]\nrollouts = 1\ntrackers = [\"pd\"]\n\n\
         [[variant]]\nname = \"mine\"\nbase = \"wbumi\"\ncheckpoint = {:?}\n\n\
         [[variant]]\nname = \"untrained\"\nbase = \"wbumi\"\ncheckpoint = {:?}\n",
        copy.display().to_string(),
        untrained.display().to_string()
    );
    let spec: SuiteSpec = toml::from_str(&text).unwrap();
    let run = run_suite(&spec, &model, &table, 1, &|_, _| {}).unwrap();
    let cells = &run.summary.cells;
    let names: Vec<&str> = cells.iter().map(|c| c.variant.as_str()).collect();
    assert_eq!(names, ["wbumi", "mine", "untrained"]);
    let json = |c: &wbumi::bench::suite::CellSummary| {
        let mut v = serde_json::to_value(c).unwrap();
        v["variant"] = serde_json::Value::Null;
        v["label"] = serde_json::Value::Null;
        v
    };
    assert_eq!(json(&cells[0]), json(&cells[1]));
    assert_ne!(
        json(&cells[0]),
        json(&cells[2]),
        "the untrained checkpoint gave the shipped one's numbers"
    );
    let provenance = serde_json::to_string(&run.summary.provenance).unwrap();
    // each checkpoint's weights hashed (outside the repository: by their folder's name)
    for file in [
        "…/checkpoint/model.safetensors",
        "…/untrained/model.safetensors",
    ] {
        assert!(provenance.contains(file), "{file} not in {provenance}");
    }

    let refused = |extra: &str, field: &str| {
        let text = format!(
            "name = \"bad\"\nscenarios = [{scenario:?}]\nvariants = [\"ik\"]\nrollouts = 1\n\n\
             [[variant]]\n{extra}\n"
        );
        let spec: SuiteSpec = toml::from_str(&text).unwrap();
        let e = spec
            .validate(std::path::Path::new("bad.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.toml") && e.contains(field), "{field}: {e}");
    };
    refused("name = \"wbumi\"\nbase = \"ik\"", "variant[0].name");
    refused(
        "name = \"x\"\nbase = \"wbumi\"\ncheckpoint = \"/nonexistent\"",
        "variant[0].checkpoint",
    );
    refused(
        &format!(
            "name = \"x\"\nbase = \"ik\"\ncheckpoint = {:?}",
            copy.display().to_string()
        ),
        "variant[0].checkpoint",
    );
    refused("name = \"x\"\nbase = \"nope\"", "variant[0].base");
    // the root in the feedback needs a generator fed the measured state
    refused(
        "name = \"x\"\nbase = \"ik\"\nfeedback_root = true",
        "variant[0].feedback_root",
    );
    refused(
        "name = \"x\"\nbase = \"wbumi\"\nfeedback = false\nfeedback_root = true",
        "variant[0].feedback_root",
    );
    std::fs::remove_dir_all(&dir).ok();
}
