//! A bring-your-own generator through ONNX: `models/generator/export_onnx.py` writes the
//! shipped checkpoint as a velocity-field file; tract's velocity equals candle's at every
//! Euler step of a primitive, the generated primitives agree, the offline table is the same
//! to its printed digits, the file runs in a suite as a declared variant, and files whose
//! metadata or shapes do not match are refused naming them.
//!
//! Needs python3 with numpy and onnx (`pip install onnx`); without them the tests say so
//! and pass, unless `WBUMI_REQUIRE_ONNX_EXPORT=1` is set (as `.ci/run` does).

use std::path::{Path, PathBuf};
use std::process::Command;

use candle_core::{Device, Tensor};

mod common;
use wbumi::generator::wbumi::data::OracleMode;
use wbumi::generator::wbumi::onnx::OnnxVelocityField;
use wbumi::generator::wbumi::{default_checkpoint_dir, train, WbumiGenerator};
use wbumi::generator::{EeFrame, HISTORY, LOOK_AHEAD, PRIMITIVE};
use wbumi::robot::load_g1;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Whether python3 can export (numpy and onnx importable); panics when required.
fn can_export() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import numpy, onnx"])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(
            std::env::var("WBUMI_REQUIRE_ONNX_EXPORT").as_deref() != Ok("1"),
            "WBUMI_REQUIRE_ONNX_EXPORT=1 but python3 cannot import numpy and onnx"
        );
        eprintln!("skipped: python3 cannot import numpy and onnx");
    }
    ok
}

fn export(checkpoint: &Path, out: &Path) {
    let o = Command::new("python3")
        .arg(repo().join("models/generator/export_onnx.py"))
        .arg(checkpoint)
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "export failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Runs a python snippet on the file `path` (bound as `path`, `m` the loaded model, saved
/// back after).
fn edit(path: &Path, snippet: &str) {
    let script = format!(
        "import onnx\npath = {:?}\nm = onnx.load(path)\n{snippet}\nonnx.save(m, path)\n",
        path.display().to_string()
    );
    let o = Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wbumi-onnx-gen-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn the_exported_field_equals_candle_at_every_euler_step() {
    if !can_export() {
        return;
    }
    let dir = temp("steps");
    let file = dir.join("small.onnx");
    export(&default_checkpoint_dir(), &file);
    let field = OnnxVelocityField::load(&file).unwrap();
    let (dit, ckpt) = train::load(&default_checkpoint_dir()).unwrap();
    assert_eq!(field.standardizer.body_mean, ckpt.standardizer.body_mean);
    assert_eq!(field.sampling, ckpt.sampling);
    let dev = Device::Cpu;
    let c = field.cond_dim();
    assert_eq!(c, dit.config.cond_dim());
    // a window as the sampler sees it: history rows, noise, a condition and its context
    let z0 = Tensor::randn(0f32, 1.0, (1, 40, 73), &dev).unwrap();
    let ee = Tensor::randn(0f32, 1.0, (1, 40, c), &dev).unwrap();
    let ctx = Tensor::randn(0f32, 1.0, (1, 48, c), &dev).unwrap();
    let mask = train::history_mask(1, &dev).unwrap();
    let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let (ee_v, ctx_v, mask_v) = (flat(&ee), flat(&ctx), flat(&mask));
    let steps = ckpt.sampling.euler_steps;
    let mut z = z0;
    let mut worst = 0f32;
    for k in 0..steps {
        let tau = k as f32 / steps as f32;
        let native = dit
            .forward(&z, &ee, &mask, &ctx, &Tensor::new(&[tau], &dev).unwrap())
            .unwrap();
        let native_v = flat(&native);
        let onnx_v = field
            .velocity(&flat(&z), &ee_v, &mask_v, &ctx_v, tau)
            .unwrap();
        let scale = native_v.iter().fold(0f32, |m, x| m.max(x.abs()));
        let err = max_abs(&native_v, &onnx_v);
        assert!(
            scale > 0.1,
            "step {k}: the velocity is {scale}, nothing is compared"
        );
        assert!(
            err <= 1e-4,
            "step {k}: tract and candle differ by {err} (scale {scale})"
        );
        worst = worst.max(err);
        // the native trajectory's next state (Euler)
        z = (z + (native / steps as f64).unwrap()).unwrap();
    }
    eprintln!("largest velocity difference over {steps} Euler steps: {worst:e}");

    // whole primitives through the generator: the ONNX file and the folder agree
    let (model, table) = load_g1().unwrap();
    let native = WbumiGenerator::load(&default_checkpoint_dir(), &model, true).unwrap();
    let onnx = WbumiGenerator::load(&file, &model, true).unwrap();
    assert!(onnx.checkpoint().is_none() && onnx.has_oracle_inputs());
    let stand = wbumi::robot::standing::standing_configuration(&model, &table);
    let fk = model.forward_kinematics(&stand);
    let hand = |n: &str| fk.poses[model.link_index(n).unwrap()];
    let mut ee: Vec<EeFrame> = Vec::new();
    for i in 0..HISTORY + PRIMITIVE + LOOK_AHEAD {
        let mut l = hand(wbumi::robot::g1_frames::LEFT_HAND);
        l.translation.vector.x += 0.004 * i as f64;
        ee.push(EeFrame {
            left: l,
            right: hand(wbumi::robot::g1_frames::RIGHT_HAND),
        });
    }
    let history = vec![stand.clone(); HISTORY];
    let a = native.primitive(&history, &ee, 9).unwrap();
    let b = onnx.primitive(&history, &ee, 9).unwrap();
    let dq = a
        .iter()
        .zip(&b)
        .flat_map(|(x, y)| x.q.iter().zip(&y.q).map(|(p, q)| (p - q).abs()))
        .fold(0.0, f64::max);
    assert!(dq < 1e-3, "generated joints differ by {dq} rad");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_offline_table_of_the_onnx_file_equals_the_native_one() {
    if !can_export() {
        return;
    }
    use wbumi::bench::offline::{evaluate, report_markdown, Protocol};
    let dir = temp("offline");
    let file = dir.join("small.onnx");
    export(&default_checkpoint_dir(), &file);
    let (model, _) = load_g1().unwrap();
    let kin = common::synth_clips(150, 4, 2);
    let table = |path: &Path| {
        let mut rows = Vec::new();
        for (cond, la, mode) in [
            ("full", true, OracleMode::None),
            ("w/o look-ahead", false, OracleMode::None),
            ("EE+root+feet (oracle)", true, OracleMode::RootFeet),
        ] {
            let g = WbumiGenerator::load(path, &model, la).unwrap();
            for p in [Protocol::Paper, Protocol::Long] {
                rows.push(evaluate(&model, &g, &kin, cond, mode, p, None, 30.0).unwrap());
            }
        }
        report_markdown(&rows, 0.0, 0.0)
    };
    let native = table(&default_checkpoint_dir());
    let onnx = table(&file);
    assert_eq!(native, onnx);
    assert!(native.contains("| wbumi: full, long rollout"), "{native}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn files_that_do_not_match_the_interface_are_refused_naming_what() {
    if !can_export() {
        return;
    }
    let dir = temp("refused");
    // an EE-only field (C = 50): a small untrained checkpoint without the oracle inputs
    let ck = dir.join("ee-only");
    let cfg = wbumi::generator::wbumi::model::DitConfig {
        depth: 1,
        width: 32,
        heads: 2,
        oracle: false,
        ..wbumi::generator::wbumi::model::DitConfig::small()
    };
    train::write_untrained(&cfg, &ck).unwrap();
    let good = dir.join("ee-only.onnx");
    export(&ck, &good);
    let f = OnnxVelocityField::load(&good).unwrap();
    assert!(!f.oracle && f.cond_dim() == 50);
    let (model, _) = load_g1().unwrap();
    let refused = |snippet: &str, name: &str| -> String {
        let bad = dir.join(format!("{name}.onnx"));
        std::fs::copy(&good, &bad).unwrap();
        edit(&bad, snippet);
        let e = OnnxVelocityField::load(&bad).unwrap_err().to_string();
        assert!(e.contains(&bad.display().to_string()), "{e}");
        // and through the generator, whose error says what it was loading
        let g = WbumiGenerator::load(&bad, &model, true)
            .err()
            .unwrap()
            .to_string();
        assert!(g.contains("velocity field") && g.contains(name), "{g}");
        e
    };
    let set = |key: &str, value: &str| {
        format!("for p in m.metadata_props:\n    if p.key == {key:?}:\n        p.value = {value:?}")
    };
    let e = refused(&set("wbumi.interface", "someone-else/2"), "interface");
    assert!(
        e.contains("wbumi.interface") && e.contains("someone-else/2"),
        "{e}"
    );
    let e = refused(&set("wbumi.future", "16"), "future");
    assert!(e.contains("wbumi.future") && e.contains("32"), "{e}");
    // the metadata claims the oracle condition (C = 63); the graph takes 50 features
    let both = format!(
        "{}\n{}",
        set("wbumi.oracle", "true"),
        set("wbumi.cond_dim", "63")
    );
    let e = refused(&both, "oracle");
    assert!(
        e.contains("tensor cond") && e.contains("[1, 40, 63]"),
        "{e}"
    );
    let e = refused(
        "del m.metadata_props[[p.key for p in m.metadata_props].index('wbumi.standardizer')]",
        "nostd",
    );
    assert!(
        e.contains("wbumi.standardizer") && e.contains("missing"),
        "{e}"
    );
    let e = refused(
        &set(
            "wbumi.standardizer",
            "{\"body_mean\": [0.0], \"body_std\": [1.0], \"ee_mean\": [], \"ee_std\": []}",
        ),
        "shortstd",
    );
    assert!(e.contains("body_mean has 1 values, needs 73"), "{e}");
    let e = refused(&set("wbumi.sampling", "{\"euler_steps\": 0}"), "steps");
    assert!(e.contains("euler_steps"), "{e}");
    // not an ONNX file at all
    let junk = dir.join("junk.onnx");
    std::fs::write(&junk, b"not a model").unwrap();
    let e = OnnxVelocityField::load(&junk).unwrap_err().to_string();
    assert!(e.contains("junk.onnx"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_onnx_file_runs_in_a_suite_as_a_declared_variant() {
    if !can_export() {
        return;
    }
    use wbumi::bench::suite::{run_suite, SuiteSpec};
    let dir = temp("suite");
    let file = dir.join("small.onnx");
    export(&default_checkpoint_dir(), &file);
    let scenario = common::short_scenarios(&dir.join("scenarios"))[0].clone();
    let text = format!(
        "name = \"onnx\"\nscenarios = [{scenario:?}]\n\
         variants = [\"wbumi\", \"wbumi-onnx\"]\nrollouts = 1\ntrackers = [\"pd\"]\n\n\
         [[variant]]\nname = \"wbumi-onnx\"\nbase = \"wbumi\"\ncheckpoint = {:?}\n",
        file.display().to_string()
    );
    let spec: SuiteSpec = toml::from_str(&text).unwrap();
    let (model, table) = load_g1().unwrap();
    let run = run_suite(&spec, &model, &table, 1, &|_, _| {}).unwrap();
    let cells = &run.summary.cells;
    assert_eq!(cells.len(), 2);
    let onnx = &cells[1];
    assert_eq!(onnx.variant, "wbumi-onnx");
    assert!(
        onnx.rollouts == 1 && onnx.errored.is_empty(),
        "the ONNX generator did not run in the loop: {:?}",
        onnx
    );
    // the file itself is hashed into the run's provenance
    let provenance = serde_json::to_string(&run.summary.provenance).unwrap();
    assert!(provenance.contains("small.onnx"), "{provenance}");
    // a declared .onnx path that does not exist is refused naming the field
    let bad: SuiteSpec = toml::from_str(&text.replace("small.onnx", "missing.onnx")).unwrap();
    let e = bad
        .validate(Path::new("onnx.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("variant[0].checkpoint") && e.contains("missing.onnx"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
