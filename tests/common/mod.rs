//! Helpers shared by the integration tests.

use std::path::{Path, PathBuf};

/// `../shared/<marker>`'s parent folder `../shared` if `marker` exists there; otherwise
/// `None` with a "skipped" line, or a panic when `WBUMI_REQUIRE_SHARED` is set (as `.ci/run`
/// does), which turns missing reference material into a failure.
#[allow(dead_code)]
pub fn shared_with(marker: &str) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    if dir.join(marker).exists() {
        return Some(dir);
    }
    if std::env::var("WBUMI_REQUIRE_SHARED").is_ok() {
        panic!(
            "WBUMI_REQUIRE_SHARED is set but {} is missing",
            dir.join(marker).display()
        );
    }
    eprintln!("skipped: {} not found", dir.join(marker).display());
    None
}

/// Shortened copies of two shipped scenarios (2 s each) in a temporary folder.
#[allow(dead_code)]
pub fn short_scenarios(dir: &std::path::Path) -> Vec<String> {
    std::fs::create_dir_all(dir).unwrap();
    ["drawer_close", "ball_toss"]
        .iter()
        .map(|name| {
            let text = std::fs::read_to_string(
                wbumi::scenario::scenario_dir().join(format!("{name}.toml")),
            )
            .unwrap();
            let mut s = wbumi::scenario::Scenario::from_toml_str(&text, std::path::Path::new(name))
                .unwrap();
            let old = format!("duration_s = {}", s.duration_s);
            assert!(text.contains(&old), "{name}: {old}");
            // keep keyframes and events inside the shorter duration
            let keep_t = 1.9;
            let mut out = String::new();
            let mut skip = false;
            for block in text.split("\n[[") {
                let is_timed = block.starts_with("keyframes]]") || block.starts_with("gripper]]");
                let t = block.lines().find_map(|l| {
                    l.strip_prefix("t = ")
                        .map(|v| v.trim().parse::<f64>().unwrap())
                });
                skip = is_timed && t.is_some_and(|t| t > keep_t);
                if !skip {
                    if !out.is_empty() {
                        out.push_str("\n[[");
                    }
                    out.push_str(block);
                }
            }
            let _ = skip;
            let out = out.replace(&old, "duration_s = 2.0");
            s.duration_s = 2.0;
            let path = dir.join(format!("{name}.toml"));
            std::fs::write(&path, out).unwrap();
            path.display().to_string()
        })
        .collect()
}

/// `count` synthesized clips (seed `seed`) of at least `frames` frames, cut to `frames`, as
/// the offline evaluation takes them; panics if the synthesizer gives fewer.
#[allow(dead_code)]
pub fn synth_clips(
    frames: usize,
    seed: u64,
    count: usize,
) -> Vec<wbumi::generator::wbumi::data::ClipKinematics> {
    use wbumi::generator::synth::{SynthOptions, Synthesizer};
    let (model, table) = wbumi::robot::load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!(
        "wbumi-synth-clips-{}-{frames}-{seed}",
        std::process::id()
    ));
    let report = Synthesizer::new(&model, &table)
        .unwrap()
        .run(&SynthOptions { hours: 0.01, seed }, &dir, |_| {})
        .unwrap();
    let mut out = Vec::new();
    for f in &report.files {
        let mut m = wbumi::motion::npz::read(f).unwrap();
        if m.len() < frames {
            continue;
        }
        m.root_pos.truncate(frames);
        m.root_quat.truncate(frames);
        m.joint_pos.truncate(frames);
        out.extend(wbumi::generator::wbumi::data::clip_kinematics(&model, &m));
        if out.len() == count {
            break;
        }
    }
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(
        out.len(),
        count,
        "the synthesizer gave fewer than {count} clips of {frames} frames"
    );
    out
}
