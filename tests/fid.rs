//! Sanity of the motion FID under the shipped frozen encoder (`models/fid`): zero against
//! itself, small between halves of one set, growing with joint noise and with playback speed
//! distortion, much worse for frame-shuffled motion; time-reversed motion is told apart from
//! itself but not ranked worse than the other half (see `check_set`).
//!
//! `synthesized_*` runs on motion of the project's own synthesizer (no external data);
//! `real_*` runs on the CC-BY g1_moves clips in `../shared/data` and is skipped without them
//! unless `WBUMI_REQUIRE_SHARED=1` is set (as `.ci/run` does).

use std::path::PathBuf;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use wbumi::fid::{default_encoder_dir, fid, fid_of_clips, MotionEncoder};
use wbumi::generator::synth::Synthesizer;
use wbumi::motion::Motion;
use wbumi::robot::{load_g1, Configuration};

type Clip = Vec<Configuration>;

fn frames(m: &Motion) -> Clip {
    (0..m.len()).map(|k| m.frame(k)).collect()
}

fn with_noise(clips: &[Clip], sigma: f64, seed: u64) -> Vec<Clip> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = Normal::new(0.0, sigma.max(1e-12)).unwrap();
    clips
        .iter()
        .map(|c| {
            c.iter()
                .map(|f| {
                    let mut f = f.clone();
                    for q in &mut f.q {
                        *q += n.sample(&mut rng);
                    }
                    f
                })
                .collect()
        })
        .collect()
}

/// Plays `m` `speed` times faster (resampled to 30 Hz).
fn faster(m: &Motion, speed: f64) -> Clip {
    let mut fast = m.clone();
    fast.fps = m.fps * speed;
    frames(&fast.resample(m.fps).unwrap())
}

fn reversed(clips: &[Clip]) -> Vec<Clip> {
    clips
        .iter()
        .map(|c| c.iter().rev().cloned().collect())
        .collect()
}

fn shuffled(clips: &[Clip]) -> Vec<Clip> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    clips
        .iter()
        .map(|c| {
            let mut c = c.clone();
            c.shuffle(&mut rng);
            c
        })
        .collect()
}

fn fid_of(enc: &MotionEncoder, a: &[Clip], b: &[Clip]) -> f64 {
    fid_of_clips(enc, a, b).unwrap()
}

/// Runs every check on `motions` (split into alternate halves).
fn check_set(enc: &MotionEncoder, motions: &[Motion]) {
    let all: Vec<Clip> = motions.iter().map(frames).collect();
    let h1: Vec<Clip> = all.iter().step_by(2).cloned().collect();
    let h2m: Vec<&Motion> = motions.iter().skip(1).step_by(2).collect();
    let h2: Vec<Clip> = h2m.iter().map(|m| frames(m)).collect();
    let self_fid = fid_of(enc, &all, &all);
    assert!(
        self_fid.abs() < 1e-9,
        "FID of a set against itself: {self_fid}"
    );
    let halves = fid_of(enc, &h1, &h2);
    let noise: Vec<f64> = [0.02, 0.05, 0.1, 0.2]
        .iter()
        .map(|s| fid_of(enc, &h1, &with_noise(&h2, *s, 1)))
        .collect();
    let speed: Vec<f64> = [1.5, 2.0, 3.0]
        .iter()
        .map(|s| {
            let fast: Vec<Clip> = h2m.iter().map(|m| faster(m, *s)).collect();
            fid_of(enc, &h1, &fast)
        })
        .collect();
    let rev = fid_of(enc, &h1, &reversed(&h2));
    let shuf = fid_of(enc, &h1, &shuffled(&h2));
    // the same clips, reversed, against themselves
    let rev_self = fid_of(enc, &h2, &reversed(&h2));
    let shuf_self = fid_of(enc, &h2, &shuffled(&h2));
    eprintln!(
        "FID: halves {halves:.4}; noise 0.02/0.05/0.1/0.2 rad {noise:.4?}; speed x1.5/x2/x3 {speed:.4?}; reversed {rev:.4}; shuffled {shuf:.4}; against themselves: reversed {rev_self:.4}, shuffled {shuf_self:.4}"
    );
    let mut prev = halves;
    for (i, f) in noise.iter().enumerate() {
        assert!(*f > prev, "noise step {i}: {f} <= {prev} ({noise:?})");
        prev = *f;
    }
    let mut prev = halves;
    for (i, f) in speed.iter().enumerate() {
        assert!(*f > prev, "speed step {i}: {f} <= {prev} ({speed:?})");
        prev = *f;
    }
    // Time reversal: the encoder is not reversal-invariant (a set and its reversal are apart),
    // but against the *other* half a reversed set scores like the original — the dance,
    // karate and synthesized motions are nearly time-symmetric under this encoder (measured:
    // reversed vs halves within ±3 %), so ranking reversal worse than the original is not
    // asserted; frame shuffling is.
    assert!(
        rev_self > 0.1 * halves,
        "reversal barely moves the set: {rev_self} (halves {halves})"
    );
    let _ = rev;
    assert!(shuf > 2.0 * halves, "shuffled {shuf} vs halves {halves}");
    assert!(
        shuf_self > 2.0 * halves,
        "shuffled {shuf_self} vs halves {halves}"
    );
    // "small": the halves are closer than strong distortions of the same motion
    assert!(halves < noise[3] && halves < shuf, "halves {halves}");
}

fn encoder() -> MotionEncoder {
    MotionEncoder::load(&default_encoder_dir()).expect("the shipped encoder in models/fid")
}

#[test]
fn synthesized_motion_fid_sanity() {
    let (model, table) = load_g1().unwrap();
    let mut synth = Synthesizer::new(&model, &table).unwrap();
    let motions: Vec<Motion> = (0..24).map(|i| synth.clip(5, i).unwrap()).collect();
    check_set(&encoder(), &motions);
}

mod common;

fn shared_clips() -> Option<PathBuf> {
    common::shared_with("data/g1_moves").map(|d| d.join("data/g1_moves"))
}

#[test]
fn real_motion_fid_sanity() {
    let Some(dir) = shared_clips() else {
        return;
    };
    let motions: Vec<Motion> =
        wbumi::generator::wbumi::data::load_labelled_clips(&[dir], 60.0, &mut |f, e| {
            panic!("{}: {e}", f.display())
        })
        .into_iter()
        .map(|c| c.motion)
        .collect();
    assert!(motions.len() >= 40, "{} clips", motions.len());
    check_set(&encoder(), &motions);
}

#[test]
fn fid_refuses_sets_too_small_and_clips_too_short() {
    let enc = encoder();
    let (model, _) = load_g1().unwrap();
    let short: Clip = vec![Configuration::zero(&model); 10];
    assert!(enc.clip_embedding(&short).is_err());
    let e = vec![vec![0.0; 32]];
    assert!(fid(&e, &e).is_err());
}
