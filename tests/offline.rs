//! The offline evaluation under both protocols on synthesized clips with the shipped
//! checkpoint: the paper's protocol evaluates one 2-primitive segment per window, the long
//! rollout one segment per clip; the FID comes with an interval; a set of clips that gives
//! no segment is an error naming the condition, never a row of zeros.

use wbumi::bench::offline::{evaluate, report_markdown, Protocol};
use wbumi::generator::synth::{SynthOptions, Synthesizer};
use wbumi::generator::wbumi::data::{ClipKinematics, OracleMode};
use wbumi::generator::wbumi::{default_checkpoint_dir, WbumiGenerator};
use wbumi::generator::{FPS, PRIMITIVE};
use wbumi::motion::npz;
use wbumi::robot::load_g1;

mod common;

fn clips(frames: usize) -> Vec<ClipKinematics> {
    common::synth_clips(frames, 3, 2)
}

/// The full condition's row under the long rollout, without an FID.
fn full_long_rollout(
    model: &wbumi::robot::RobotModel,
    g: &WbumiGenerator,
    kin: &[ClipKinematics],
) -> Result<wbumi::bench::offline::OfflineRow, wbumi::bench::offline::OfflineError> {
    evaluate(
        model,
        g,
        kin,
        "full",
        OracleMode::None,
        Protocol::Long,
        None,
        FPS,
    )
}

#[test]
fn both_protocols_give_labelled_rows_with_an_fid_interval() {
    let (model, _) = load_g1().unwrap();
    let g = WbumiGenerator::load(&default_checkpoint_dir(), &model, true).unwrap();
    let encoder = wbumi::fid::MotionEncoder::load(&wbumi::fid::default_encoder_dir()).unwrap();
    let kin = clips(150);
    let run = |p| {
        evaluate(
            &model,
            &g,
            &kin,
            "full",
            OracleMode::None,
            p,
            Some(&encoder),
            FPS,
        )
    };
    let paper = run(Protocol::Paper).unwrap();
    let long = run(Protocol::Long).unwrap();
    // 150 frames: windows at 0 and 32 (each needs 8 + 64 + 32 frames), 2 primitives each
    assert_eq!((paper.clips, paper.segments, paper.failed), (2, 4, 0));
    assert_eq!(paper.frames, 4 * 2 * PRIMITIVE);
    // one rollout per clip: 3 primitives fit (8 + 3 * 32 + 32 <= 150)
    assert_eq!((long.clips, long.segments), (2, 2));
    assert_eq!(long.frames, 2 * 3 * PRIMITIVE);
    for r in [&paper, &long] {
        assert!(r.ee_pos_cm.is_finite() && r.ee_pos_cm > 0.0, "{r:?}");
        let f = r.fid.expect("an FID with its interval");
        assert!(f.ci95_low <= f.ci95_high && f.fid >= 0.0, "{f:?}");
    }
    let md = report_markdown(&[paper, long], 0.01, 1.0);
    assert!(
        md.contains("| wbumi: full, paper protocol (2 clips, 4 segments"),
        "{md}"
    );
    assert!(
        md.contains("| wbumi: full, long rollout (2 clips, 2 segments"),
        "{md}"
    );
    assert!(md.contains("bootstrap 95 % interval"), "{md}");
}

#[test]
fn clips_too_short_for_a_segment_are_an_error_not_zeros() {
    let (model, _) = load_g1().unwrap();
    let g = WbumiGenerator::load(&default_checkpoint_dir(), &model, true).unwrap();
    // 100 frames: the long rollout fits 1 primitive (8 + 32 + 32), the paper's none (8 + 64 + 32)
    let kin = clips(100);
    let paper = evaluate(
        &model,
        &g,
        &kin,
        "full",
        OracleMode::None,
        Protocol::Paper,
        None,
        FPS,
    );
    let e = paper.unwrap_err().to_string();
    assert!(
        e.contains("`full`") && e.contains("Paper") && e.contains("2 of 2 left out"),
        "{e}"
    );
    let long = full_long_rollout(&model, &g, &kin).unwrap();
    assert_eq!((long.segments, long.failed, long.fid), (2, 0, None));
}

/// The clips of a split: only the split's categories (others and unknown ones left out and
/// named), at most `max_clips` spread over them, each cut to `max_seconds`.
#[test]
fn a_split_takes_its_own_categories_spread_and_cut() {
    use wbumi::bench::offline::{checkpoint_splits, split_clips};
    let (model, table) = load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-offline-split-{}", std::process::id()));
    let report = Synthesizer::new(&model, &table)
        .unwrap()
        .run(
            &SynthOptions {
                hours: 0.01,
                seed: 5,
            },
            &dir,
            |_| {},
        )
        .unwrap();
    let motions: Vec<wbumi::motion::Motion> =
        report.files.iter().map(|f| npz::read(f).unwrap()).collect();
    assert!(motions.len() >= 4, "{} clips", motions.len());
    let labels = ["train_cat", "test_cat", "test_cat", "stranger"];
    let labelled: Vec<(String, wbumi::motion::Motion)> = motions
        .iter()
        .cycle()
        .take(8)
        .zip(labels.iter().cycle())
        .map(|(m, c)| (c.to_string(), m.clone()))
        .collect();
    let manifest =
        serde_json::json!({"splits": {"train_cat": "train", "test_cat": "test", "other": "test"}});
    let splits = checkpoint_splits(&manifest).unwrap();
    assert!(checkpoint_splits(&serde_json::json!({})).is_none());

    let all = split_clips(&model, &labelled, &splits, "test", 100, 2.0);
    assert_eq!(all.categories, ["other", "test_cat"]);
    assert_eq!(all.unknown, ["stranger"]);
    assert_eq!(all.clips.len(), 4, "the 4 test_cat clips");
    for (k, m) in all
        .clips
        .iter()
        .zip(labelled.iter().filter(|(c, _)| c == "test_cat"))
    {
        let n = ((2.0 * m.1.fps) as usize).min(m.1.len());
        assert_eq!(k.frames.len(), n);
        assert_eq!(k.frames[0].q, m.1.frame(0).q);
    }
    let two = split_clips(&model, &labelled, &splits, "test", 2, 2.0);
    assert_eq!(two.clips.len(), 2);
    // spread: the first and the third of the four test clips
    let test: Vec<&wbumi::motion::Motion> = labelled
        .iter()
        .filter(|(c, _)| c == "test_cat")
        .map(|(_, m)| m)
        .collect();
    assert_eq!(two.clips[1].frames[0].q, test[2].frame(0).q);
    std::fs::remove_dir_all(&dir).ok();
}

/// A training set keeps each category in one split, and its manifest counts what it holds.
#[test]
fn a_training_set_splits_by_category_and_says_so() {
    use wbumi::generator::wbumi::data::{load_labelled_clips, SplitWindows};
    let (model, table) = load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-train-set-{}", std::process::id()));
    Synthesizer::new(&model, &table)
        .unwrap()
        .run(
            &SynthOptions {
                hours: 0.01,
                seed: 7,
            },
            &dir,
            |_| {},
        )
        .unwrap();
    let clips = load_labelled_clips(std::slice::from_ref(&dir), 30.0, &mut |f, e| {
        panic!("{}: {e}", f.display())
    });
    let set = SplitWindows::of(&model, &clips, 8);
    let n = |s: &str| set.manifest["windows"][s].as_u64().unwrap() as usize;
    assert_eq!(
        (n("train"), n("val"), n("test")),
        (set.train.len(), set.val.len(), set.test.len())
    );
    assert!(!set.train.is_empty());
    let listed: usize = set.manifest["clips"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["windows"].as_u64().unwrap() as usize)
        .sum();
    assert_eq!(listed, set.train.len() + set.val.len() + set.test.len());
    let train_clips = set.train_clips(&clips);
    let in_train = clips
        .iter()
        .filter(|c| set.splits[&c.category] == "train")
        .count();
    assert_eq!(train_clips.len(), in_train);
    std::fs::remove_dir_all(&dir).ok();
}

/// The shipped checkpoint's sampling settings, each switched off in turn: EE guidance brings
/// the hands to their targets (the network alone misses them by centimetres), the smoothing
/// of the clean estimate takes the jitter out.
#[test]
fn ee_guidance_and_smoothing_each_do_what_they_say() {
    use wbumi::generator::wbumi::sampling::SamplingSettings;
    let (model, _) = load_g1().unwrap();
    let kin = clips(150);
    let shipped = default_checkpoint_dir();
    let base: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shipped.join("config.json")).unwrap())
            .unwrap();
    let settings: SamplingSettings = serde_json::from_value(base["sampling"].clone()).unwrap();
    assert!(settings.ee_guidance > 0.0 && settings.smoothing_frames > 0.0);
    let run = |sampling: SamplingSettings, name: &str| {
        let dir = std::env::temp_dir().join(format!("wbumi-offline-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut c = base.clone();
        c["sampling"] = serde_json::to_value(sampling).unwrap();
        std::fs::write(dir.join("config.json"), c.to_string()).unwrap();
        std::fs::copy(
            shipped.join("model.safetensors"),
            dir.join("model.safetensors"),
        )
        .unwrap();
        let g = WbumiGenerator::load(&dir, &model, true).unwrap();
        let r = full_long_rollout(&model, &g, &kin).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        r
    };
    let full = run(settings, "shipped");
    let unguided = run(
        SamplingSettings {
            ee_guidance: 0.0,
            ..settings
        },
        "unguided",
    );
    let raw = run(
        SamplingSettings {
            ee_guidance: 0.0,
            smoothing_frames: 0.0,
            ..settings
        },
        "raw",
    );
    assert!(
        full.ee_pos_cm < 0.6 * unguided.ee_pos_cm,
        "guided {} cm, unguided {} cm",
        full.ee_pos_cm,
        unguided.ee_pos_cm
    );
    assert!(
        unguided.hand_jitter_mm < 0.5 * raw.hand_jitter_mm,
        "smoothed {} mm, raw {} mm",
        unguided.hand_jitter_mm,
        raw.hand_jitter_mm
    );
}
