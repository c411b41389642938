//! Property tests of every reader: mutated valid files (truncated, bits flipped, bytes
//! inserted or zeroed, lines dropped, doubled or swapped, numbers turned into NaN, infinities,
//! huge or wrongly typed values) never panic or hang; each is refused with an error naming
//! the file, or read into values that hold (finite numbers, positive masses, ...).
//!
//! Readers: URDF, the actuator table, scenario and suite TOML, motion CSV (G1, BONES-SEED)
//! and npz, summary.json, the ONNX policy, generator and FID checkpoints, the run journal.
//! CI runs 2,000 to 4,000 cases per reader; the `--ignored` tests run 100,000 per reader:
//! `cargo test --release --test reader_properties -- --ignored --nocapture`.

#[path = "common/mutate.rs"]
mod mutate;

use std::path::{Path, PathBuf};

use mutate::check_reader;
use wbumi::robot::{load_g1, RobotModel};

/// A scratch folder in memory where the system has one.
fn scratch(name: &str) -> PathBuf {
    let base = if Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let d = base.join(format!("wbumi-props-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn finite(what: &str, v: f64) -> Result<(), String> {
    if v.is_finite() {
        Ok(())
    } else {
        panic!("accepted a non-finite {what}: {v}")
    }
}

/// Case limits: a case slower than this is a hang.
const LIMIT_MS: f64 = 10_000.0;

/// [`check_reader`] on `file`, rewritten with each mutation before `read` reads it; every
/// refusal must name the file.
fn check_file(
    reader: &str,
    valid: &[u8],
    text: bool,
    cases: usize,
    file: &Path,
    read: &mut dyn FnMut(&Path) -> Result<(), String>,
) {
    let name = file.file_name().unwrap().to_string_lossy().into_owned();
    check_reader(reader, valid, text, cases, &name, LIMIT_MS, &mut |b, _| {
        std::fs::write(file, b).unwrap();
        read(file)
    });
}

fn urdf(cases: usize) {
    let valid = std::fs::read(repo("models/g1/g1_29dof.urdf")).unwrap();
    let dir = scratch("urdf");
    let file = dir.join("g1_29dof.urdf");
    check_file("urdf", &valid, true, cases, &file, &mut |file| {
        let m = RobotModel::from_urdf_file(&file).map_err(|e| e.to_string())?;
        for l in &m.links {
            finite("link mass", l.mass)?;
            assert!(l.mass >= 0.0, "accepted a negative mass {}", l.mass);
            for v in l.com.iter().chain(l.inertia.iter()) {
                finite("link inertia or centre of mass", *v)?;
            }
        }
        Ok(())
    });
}

fn actuators(cases: usize) {
    let (model, _) = load_g1().unwrap();
    let valid = std::fs::read(repo("models/g1/g1_29dof.toml")).unwrap();
    let dir = scratch("actuators");
    let file = dir.join("g1_29dof.toml");
    check_file("actuator table", &valid, true, cases, &file, &mut |file| {
        wbumi::robot::ActuatorTable::from_file(&file, &model)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
}

fn scenarios(cases: usize) {
    for name in ["shelf_pnp", "drawer_close", "ball_toss", "loco_pnp"] {
        let valid = std::fs::read(repo(&format!("scenarios/{name}.toml"))).unwrap();
        // beside the shipped scenarios, so that the files they name resolve
        let file = repo(&format!(
            "scenarios/.props-{name}-{}.toml",
            std::process::id()
        ));
        check_file(
            &format!("scenario {name}"),
            &valid,
            true,
            cases / 4,
            &file,
            &mut |file| {
                let s = wbumi::scenario::load_scenario(&file).map_err(|e| e.to_string())?;
                finite("duration", s.duration_s)?;
                assert!(s.duration_s > 0.0, "accepted duration {}", s.duration_s);
                Ok(())
            },
        );
        let _ = std::fs::remove_file(&file);
    }
}

fn suites(cases: usize) {
    for name in ["ci", "paper"] {
        let valid = std::fs::read(repo(&format!("scenarios/suites/{name}.toml"))).unwrap();
        let dir = scratch(&format!("suite-{name}"));
        let file = dir.join(format!("{name}.toml"));
        check_file(
            &format!("suite {name}"),
            &valid,
            true,
            cases / 2,
            &file,
            &mut |file| {
                wbumi::bench::suite::SuiteSpec::find(&file.display().to_string())
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            },
        );
    }
}

/// A short synthesized clip (the synthesizer's IK motion), 40 frames.
fn short_clip() -> wbumi::motion::Motion {
    let (model, table) = load_g1().unwrap();
    let mut s = wbumi::generator::synth::Synthesizer::new(&model, &table).unwrap();
    let mut m = s.clip(3, 0).unwrap();
    m.root_pos.truncate(40);
    m.root_quat.truncate(40);
    m.joint_pos.truncate(40);
    m.objects.clear();
    m.extras.clear();
    m
}

fn check_motion(m: &wbumi::motion::Motion) -> Result<(), String> {
    finite("fps", m.fps)?;
    assert!(m.fps > 0.0, "accepted fps {}", m.fps);
    assert!(!m.root_pos.is_empty(), "accepted a clip of no frames");
    for k in 0..m.root_pos.len() {
        for v in m.root_pos[k].iter().chain(m.root_quat[k].coords.iter()) {
            finite("root value", *v)?;
        }
        for v in &m.joint_pos[k] {
            finite("joint value", *v)?;
        }
    }
    Ok(())
}

fn motion(cases: usize, format: &str) {
    let clip = short_clip();
    let dir = scratch(&format!("motion-{format}"));
    let (file, text) = match format {
        "g1csv" => {
            let f = dir.join("clip.csv");
            wbumi::motion::g1csv::write(&clip, &f).unwrap();
            (f, true)
        }
        "bones" => {
            let f = dir.join("clip_bones.csv");
            wbumi::motion::bones::write(&clip, &f).unwrap();
            (f, true)
        }
        _ => {
            let f = dir.join("clip.npz");
            wbumi::motion::npz::write(&clip, &f).unwrap();
            (f, false)
        }
    };
    let valid = std::fs::read(&file).unwrap();
    // the clip reads back before it is mutated
    check_motion(&wbumi::motion::read_motion(&file, Some(30.0)).unwrap()).unwrap();
    check_file(
        &format!("motion {format}"),
        &valid,
        text,
        cases,
        &file,
        &mut |file| {
            let m = wbumi::motion::read_motion(&file, Some(30.0)).map_err(|e| e.to_string())?;
            check_motion(&m)
        },
    );
}

fn summary(cases: usize) {
    let valid = std::fs::read(repo("results/ci/summary.json")).unwrap();
    let dir = scratch("summary");
    let file = dir.join("summary.json");
    check_file("summary.json", &valid, true, cases, &file, &mut |file| {
        wbumi::bench::suite::read_summary(&file)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
}

fn onnx(cases: usize) {
    let path = repo("models/policies/holosoma/ppo_g1_29dof.onnx");
    let valid = std::fs::read(&path).unwrap();
    check_reader(
        "onnx policy",
        &valid,
        false,
        cases,
        "ppo_g1_29dof.onnx",
        LIMIT_MS,
        &mut |b, _| {
            wbumi::policy::onnx::OnnxPolicy::from_bytes(&path, b)
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
}

fn checkpoint(cases: usize) {
    use wbumi::generator::wbumi::{model::DitConfig, train, WbumiGenerator};
    let (model, _) = load_g1().unwrap();
    let dir = scratch("checkpoint");
    let config = DitConfig {
        depth: 1,
        width: 32,
        heads: 2,
        ..DitConfig::small()
    };
    train::write_untrained(&config, &dir).unwrap();
    WbumiGenerator::load(&dir, &model, true).unwrap();
    for (part, text) in [("model.safetensors", false), ("config.json", true)] {
        let file = dir.join(part);
        let valid = std::fs::read(&file).unwrap();
        check_file(
            &format!("checkpoint {part}"),
            &valid,
            text,
            cases / 2,
            &file,
            &mut |_| {
                WbumiGenerator::load(&dir, &model, true)
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            },
        );
        std::fs::write(&file, &valid).unwrap();
    }
}

fn fid_encoder(cases: usize) {
    let shipped = wbumi::fid::default_encoder_dir();
    let dir = scratch("fid");
    for f in ["config.json", "encoder.safetensors", "manifest.json"] {
        std::fs::copy(shipped.join(f), dir.join(f)).unwrap();
    }
    wbumi::fid::MotionEncoder::load(&dir).unwrap();
    for (part, text) in [("encoder.safetensors", false), ("config.json", true)] {
        let file = dir.join(part);
        let valid = std::fs::read(&file).unwrap();
        check_file(
            &format!("FID encoder {part}"),
            &valid,
            text,
            cases / 2,
            &file,
            &mut |_| {
                wbumi::fid::MotionEncoder::load(&dir)
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            },
        );
        std::fs::write(&file, &valid).unwrap();
    }
}

fn journal(cases: usize) {
    use wbumi::bench::suite::{Journal, JournalHeader, JournalState, Shard, SuitePlan, SuiteSpec};
    let (model, table) = load_g1().unwrap();
    let mut spec = SuiteSpec::find("ci").unwrap();
    spec.scenarios = vec!["ball_toss".into()];
    spec.variants = vec!["ik".into()];
    spec.trackers = vec![wbumi::trackers::TrackerKind::Pd];
    spec.rollouts = 2;
    let plan = SuitePlan::new(&spec, &[]).unwrap();
    let dir = scratch("journal");
    let header = JournalHeader::new(&plan, &[], Shard::WHOLE);
    let journal = Journal::create(&dir, &header).unwrap();
    let state = JournalState::new(&dir, header);
    wbumi::bench::suite::run_slice(&plan, state, &journal, &model, &table, 1, &|_, _| {}).unwrap();
    let file = dir.join("journal.jsonl");
    let valid = std::fs::read(&file).unwrap();
    assert_eq!(JournalState::read(&dir).unwrap().records.len(), 2);
    check_file("journal.jsonl", &valid, true, cases, &file, &mut |_| {
        let s = JournalState::read(&dir).map_err(|e| e.to_string())?;
        assert!(s.records.len() <= 2, "accepted {} records", s.records.len());
        Ok(())
    });
}

/// CI's case count per reader (`WBUMI_PROPERTY_CASES` overrides it).
fn ci_cases(default: usize) -> usize {
    std::env::var("WBUMI_PROPERTY_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

const FULL: usize = 100_000;

macro_rules! reader_tests {
    ($($name:ident, $full:ident, $ci:expr, $run:expr;)*) => {
        $(
            #[test]
            fn $name() {
                ($run)(ci_cases($ci));
            }
            #[test]
            #[ignore = "100,000 cases: cargo test --release --test reader_properties -- --ignored"]
            fn $full() {
                ($run)(FULL);
            }
        )*
    };
}

reader_tests! {
    urdf_mutations, urdf_mutations_100k, 3000, urdf;
    actuator_table_mutations, actuator_table_mutations_100k, 3000, actuators;
    scenario_mutations, scenario_mutations_100k, 4000, scenarios;
    suite_mutations, suite_mutations_100k, 4000, suites;
    motion_g1_csv_mutations, motion_g1_csv_mutations_100k, 3000, |n| motion(n, "g1csv");
    motion_bones_csv_mutations, motion_bones_csv_mutations_100k, 3000, |n| motion(n, "bones");
    motion_npz_mutations, motion_npz_mutations_100k, 3000, |n| motion(n, "npz");
    summary_json_mutations, summary_json_mutations_100k, 2000, summary;
    onnx_policy_mutations, onnx_policy_mutations_100k, 2000, onnx;
    checkpoint_mutations, checkpoint_mutations_100k, 2000, checkpoint;
    fid_encoder_mutations, fid_encoder_mutations_100k, 2000, fid_encoder;
    journal_mutations, journal_mutations_100k, 2000, journal;
}
