//! Training data: windows of H + F + K frames cut from 30 Hz clips, encoded with the
//! representations of [`super::repr`], their category split and per-feature standardization.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};

use super::repr::{
    encode_body, encode_ee, sample_look_ahead, Anchor, BODY_DIM, CONTACT_AT, EE_DIM,
};
use crate::generator::{FPS, HISTORY, LOOK_AHEAD, LOOK_AHEAD_STRIDE, PRIMITIVE};
use crate::motion::Motion;
use crate::robot::{g1_frames, Configuration, RobotModel};

/// Frames of a window: H + F aligned plus K look-ahead.
pub const WINDOW: usize = HISTORY + PRIMITIVE + LOOK_AHEAD;
/// Aligned frames (body tokens).
pub const ALIGNED: usize = HISTORY + PRIMITIVE;
/// Context tokens: the aligned EE frames and the look-ahead samples.
pub const CONTEXT: usize = ALIGNED + LOOK_AHEAD / LOOK_AHEAD_STRIDE;
/// Oracle features per frame (the paper's oracle conditions, offline only): the root's
/// height, planar position and sine–cosine of relative yaw (5, as body features 8..13), and
/// both ankles' positions in the anchor frame (6; planar from the anchor in the heading
/// frame, height absolute).
pub const ORACLE_DIM: usize = 11;
/// Oracle root features within [`ORACLE_DIM`].
pub const ORACLE_ROOT: std::ops::Range<usize> = 0..5;
/// Oracle feet features within [`ORACLE_DIM`].
pub const ORACLE_FEET: std::ops::Range<usize> = 5..11;
/// Condition features per token of a model with oracle inputs: EE, oracle, and the two
/// availability flags (root, feet).
pub const COND_DIM_ORACLE: usize = EE_DIM + ORACLE_DIM + 2;

/// Which oracle body conditions accompany the EE condition (paper Table `tab:offline`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum OracleMode {
    /// EE only (what deployment has).
    None,
    /// EE + the root trajectory.
    Root,
    /// EE + the root and feet trajectories.
    RootFeet,
}

impl OracleMode {
    /// (root given, feet given).
    pub fn flags(self) -> (bool, bool) {
        match self {
            Self::None => (false, false),
            Self::Root => (true, false),
            Self::RootFeet => (true, true),
        }
    }
}

/// One training window, encoded and anchored at its first frame.
#[derive(Debug, Clone)]
pub struct Window {
    /// Body states of the H + F aligned frames.
    pub body: Vec<[f64; BODY_DIM]>,
    /// EE condition: the H + F aligned frames then the K / d look-ahead samples.
    pub ee: Vec<[f64; EE_DIM]>,
    /// Oracle features of the same frames as `ee`.
    pub oracle: Vec<[f64; ORACLE_DIM]>,
    /// The clip's action category.
    pub category: String,
    /// When the history is not the clip's (the second window of a primitive pair): the
    /// clip's own body row of the last history frame, in this window's anchor frame — what
    /// the future's first differences are measured from. `None`: the last history row.
    pub prev_gt: Option<[f64; BODY_DIM]>,
}

/// The hands and ankles of every frame of a clip (FK).
pub struct ClipKinematics {
    /// Root and joints per frame.
    pub frames: Vec<Configuration>,
    /// Hand EE poses per frame.
    pub hands: Vec<[Isometry3<f64>; 2]>,
    /// Foot contact labels per frame (ankle height < 0.08 m and speed < 0.1 m/s).
    pub contacts: Vec<[bool; 2]>,
    /// Ankle positions per frame (world).
    pub ankles: Vec<[Vector3<f64>; 2]>,
}

/// Oracle features of consecutive frames in the frame of `anchor`.
pub fn encode_oracle(
    frames: &[Configuration],
    ankles: &[[Vector3<f64>; 2]],
    anchor: &Anchor,
) -> Vec<[f64; ORACLE_DIM]> {
    let inv = anchor.inverse_heading();
    let body = encode_body(frames, &[], None, anchor);
    body.iter()
        .zip(ankles)
        .map(|(b, a)| {
            let mut o = [0.0; ORACLE_DIM];
            o[..5].copy_from_slice(&b[8..13]);
            for s in 0..2 {
                let mut p = inv * (a[s] - anchor.position);
                p.z = a[s].z;
                o[5 + 3 * s..8 + 3 * s].copy_from_slice(p.as_slice());
            }
            o
        })
        .collect()
}

/// Foot contact labels of consecutive ankle positions (world) at `fps`: ankle height < 0.08 m
/// and speed < 0.1 m/s ([`crate::metrics::foot::contact_labels`]); `None` where they cannot
/// be labelled (e.g. fewer than two frames).
pub fn contact_rows(ankles: &[[Vector3<f64>; 2]], fps: f64) -> Option<Vec<[bool; 2]>> {
    let side = |s: usize| {
        let a: Vec<Vector3<f64>> = ankles.iter().map(|p| p[s]).collect();
        crate::metrics::foot::contact_labels(&a, fps).ok()
    };
    let (l, r) = (side(0)?, side(1)?);
    Some(l.into_iter().zip(r).map(|(a, b)| [a, b]).collect())
}

/// The ankle positions (world) of `frames` (FK), links `ankle_links` (left, right), and
/// their contact labels at 30 Hz — how a generated or measured history is labelled (all
/// false where the frames are too few to label).
pub fn history_ankles_and_contacts(
    model: &RobotModel,
    ankle_links: [usize; 2],
    frames: &[Configuration],
) -> (Vec<[Vector3<f64>; 2]>, Vec<[bool; 2]>) {
    let ankles: Vec<[Vector3<f64>; 2]> = frames
        .iter()
        .map(|q| {
            let fk = model.forward_kinematics(q);
            ankle_links.map(|l| fk.poses[l].translation.vector)
        })
        .collect();
    let contacts = contact_rows(&ankles, FPS).unwrap_or_else(|| vec![[false; 2]; frames.len()]);
    (ankles, contacts)
}

/// FK of a 30 Hz clip.
pub fn clip_kinematics(model: &RobotModel, clip: &Motion) -> Option<ClipKinematics> {
    let hl = model.link_index(g1_frames::LEFT_HAND)?;
    let hr = model.link_index(g1_frames::RIGHT_HAND)?;
    let al = model.link_index(g1_frames::LEFT_ANKLE)?;
    let ar = model.link_index(g1_frames::RIGHT_ANKLE)?;
    let frames: Vec<Configuration> = (0..clip.len()).map(|k| clip.frame(k)).collect();
    let mut hands = Vec::with_capacity(frames.len());
    let mut ankles = Vec::with_capacity(frames.len());
    for c in &frames {
        let fk = model.forward_kinematics(c);
        hands.push([fk.poses[hl], fk.poses[hr]]);
        ankles.push([
            fk.poses[al].translation.vector,
            fk.poses[ar].translation.vector,
        ]);
    }
    let contacts = contact_rows(&ankles, clip.fps)?;
    Some(ClipKinematics {
        frames,
        hands,
        contacts,
        ankles,
    })
}

/// Encodes the window of `k` whose first (anchor) frame is `start` (`start + WINDOW ≤ len`).
/// The first frame's increments are zero, as at inference, where the generator sees only the
/// H history frames.
pub fn encode_window(k: &ClipKinematics, start: usize, category: &str) -> Window {
    let r = start..start + WINDOW;
    encode_window_parts(
        &k.frames[r.clone()],
        &k.contacts[start..start + ALIGNED],
        &k.hands[r.clone()],
        &k.ankles[r],
        category,
    )
}

/// Encodes a window from its world-frame parts, anchored at its first frame: `frames`,
/// `hands` and `ankles` of the WINDOW frames, `contacts` of the H + F aligned ones.
pub fn encode_window_parts(
    frames: &[Configuration],
    contacts: &[[bool; 2]],
    hands: &[[Isometry3<f64>; 2]],
    ankles: &[[Vector3<f64>; 2]],
    category: &str,
) -> Window {
    let anchor = Anchor::of(&frames[0].base);
    let body = encode_body(&frames[..ALIGNED], &contacts[..ALIGNED], None, &anchor);
    let ee_all = encode_ee(hands, &hands[0], None, &anchor);
    let mut ee = ee_all[..ALIGNED].to_vec();
    ee.extend(sample_look_ahead(
        &ee_all,
        ALIGNED,
        LOOK_AHEAD,
        LOOK_AHEAD_STRIDE,
    ));
    let oracle = context_rows(&encode_oracle(frames, ankles, &anchor));
    Window {
        body,
        ee,
        oracle,
        category: category.to_string(),
        prev_gt: None,
    }
}

/// Training clips kept whole for primitive pairs (paper: training on pairs of consecutive
/// primitives, the second's history gradually replaced by the first's generation): pair
/// `i` is the window at `starts[i]` and the one F frames later, which begins with the last
/// H frames of the first one's prediction.
pub struct PairData {
    /// The clips' kinematics.
    pub clips: Vec<ClipKinematics>,
    /// (clip, first window's start) of every pair.
    pub starts: Vec<(usize, usize)>,
    ankle_links: [usize; 2],
}

impl PairData {
    /// The pairs of the 30 Hz clips, a first window every `stride` frames.
    pub fn new(model: &RobotModel, clips: &[&Motion], stride: usize) -> Self {
        let mut out = Self {
            clips: Vec::new(),
            starts: Vec::new(),
            ankle_links: [
                model.link_index(g1_frames::LEFT_ANKLE).unwrap_or(0),
                model.link_index(g1_frames::RIGHT_ANKLE).unwrap_or(0),
            ],
        };
        for clip in clips {
            if (clip.fps - FPS).abs() > 1e-6 || clip.len() < PRIMITIVE + WINDOW {
                continue;
            }
            let Some(k) = clip_kinematics(model, clip) else {
                continue;
            };
            let c = out.clips.len();
            out.starts.extend(
                (0..=clip.len() - PRIMITIVE - WINDOW)
                    .step_by(stride.max(1))
                    .map(|s| (c, s)),
            );
            out.clips.push(k);
        }
        out
    }

    /// Pairs.
    pub fn len(&self) -> usize {
        self.starts.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.starts.is_empty()
    }

    /// The anchor of pair `i`'s first window (its first frame's root).
    pub fn anchor(&self, i: usize) -> Anchor {
        let (c, s) = self.starts[i];
        Anchor::of(&self.clips[c].frames[s].base)
    }

    /// The clip's own frames where pair `i`'s second window has its history.
    pub fn ground_truth_history(&self, i: usize) -> Vec<Configuration> {
        let (c, s) = self.starts[i];
        self.clips[c].frames[s + PRIMITIVE..s + PRIMITIVE + HISTORY].to_vec()
    }

    /// The first window of pair `i`.
    pub fn first(&self, i: usize) -> Window {
        let (c, s) = self.starts[i];
        encode_window(&self.clips[c], s, "")
    }

    /// The second window of pair `i` with its H history frames replaced by `history`
    /// (world frame; in deployment, the first primitive's last H generated frames): anchored
    /// at `history[0]` as at inference, history contacts from the FK of `history` (ankle
    /// height and speed, as inference labels them), the rest from the clip.
    pub fn second_with_history(
        &self,
        model: &RobotModel,
        i: usize,
        history: &[Configuration],
    ) -> Window {
        let (c, s) = self.starts[i];
        let k = &self.clips[c];
        let s2 = s + PRIMITIVE;
        let h = history.len().min(HISTORY);
        let mut frames: Vec<Configuration> = history[..h].to_vec();
        frames.extend_from_slice(&k.frames[s2 + h..s2 + WINDOW]);
        let (mut ankle_rows, mut contacts) =
            history_ankles_and_contacts(model, self.ankle_links, &history[..h]);
        contacts.extend_from_slice(&k.contacts[s2 + h..s2 + ALIGNED]);
        ankle_rows.extend_from_slice(&k.ankles[s2 + h..s2 + WINDOW]);
        let mut w = encode_window_parts(
            &frames,
            &contacts,
            &k.hands[s2..s2 + WINDOW],
            &ankle_rows,
            "",
        );
        // the future keeps the clip's own increments (from the clip's last history frame,
        // not from the generated one: a target that jumped back to the clip at the first
        // future frame would teach a snap at every primitive boundary), and the first
        // differences of the future are measured from the clip's last history frame
        let anchor = Anchor::of(&history[0].base);
        let gt_last = &k.frames[s2 + h - 1];
        let future = encode_body(
            &k.frames[s2 + h..s2 + ALIGNED],
            &k.contacts[s2 + h..s2 + ALIGNED],
            Some(gt_last),
            &anchor,
        );
        w.body.truncate(h);
        w.body.extend(future);
        let before = (s2 + h >= 2).then(|| &k.frames[s2 + h - 2]);
        w.prev_gt = encode_body(
            std::slice::from_ref(gt_last),
            &k.contacts[s2 + h - 1..s2 + h],
            before,
            &anchor,
        )
        .first()
        .copied();
        w
    }
}

/// The context rows of per-frame rows of a whole window: the H + F aligned rows and the
/// K / d look-ahead samples.
pub fn context_rows<T: Copy>(all: &[T]) -> Vec<T> {
    let mut out = all[..ALIGNED].to_vec();
    out.extend(sample_look_ahead(
        all,
        ALIGNED,
        LOOK_AHEAD,
        LOOK_AHEAD_STRIDE,
    ));
    out
}

/// Every window of a 30 Hz clip, starting every `stride` frames, labelled `category`.
pub fn clip_windows(
    model: &RobotModel,
    clip: &Motion,
    category: &str,
    stride: usize,
) -> Vec<Window> {
    if (clip.fps - FPS).abs() > 1e-6 || clip.len() < WINDOW {
        return Vec::new();
    }
    let Some(k) = clip_kinematics(model, clip) else {
        return Vec::new();
    };
    (0..=clip.len() - WINDOW)
        .step_by(stride.max(1))
        .map(|s| encode_window(&k, s, category))
        .collect()
}

/// Which split a category belongs to: sorted categories, every fifth (from the fifth) is
/// test, every fifth from the fourth is validation, the rest train — no category in two
/// splits.
pub fn category_splits(categories: &[String]) -> BTreeMap<String, &'static str> {
    let mut c: Vec<&String> = categories.iter().collect();
    c.sort();
    c.dedup();
    c.iter()
        .enumerate()
        .map(|(i, name)| {
            let split = match i % 5 {
                4 => "test",
                3 => "val",
                _ => "train",
            };
            ((*name).clone(), split)
        })
        .collect()
}

/// Per-feature standardization statistics (saved with the model).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Standardizer {
    /// Body feature means.
    pub body_mean: Vec<f64>,
    /// Body feature stds (floored at 1e-3; the contact features are left as 0/1).
    pub body_std: Vec<f64>,
    /// EE feature means.
    pub ee_mean: Vec<f64>,
    /// EE feature stds (floored at 1e-3).
    pub ee_std: Vec<f64>,
    /// Oracle feature means (empty in checkpoints without oracle inputs).
    #[serde(default)]
    pub oracle_mean: Vec<f64>,
    /// Oracle feature stds.
    #[serde(default)]
    pub oracle_std: Vec<f64>,
}

/// Per-feature means and standard deviations (floored at 1e-3) of fixed-size rows.
pub fn stats<const N: usize>(rows: impl Iterator<Item = [f64; N]>) -> (Vec<f64>, Vec<f64>) {
    let mut n = 0.0;
    let mut s = vec![0.0; N];
    let mut ss = vec![0.0; N];
    for r in rows {
        n += 1.0;
        for i in 0..N {
            s[i] += r[i];
            ss[i] += r[i] * r[i];
        }
    }
    let n: f64 = f64::max(n, 1.0);
    let mean: Vec<f64> = s.iter().map(|v| v / n).collect();
    let std = ss
        .iter()
        .zip(&mean)
        .map(|(q, m)| (q / n - m * m).max(0.0).sqrt().max(1e-3))
        .collect();
    (mean, std)
}

impl Standardizer {
    /// Statistics over the windows.
    pub fn fit(windows: &[Window]) -> Self {
        let (mut body_mean, mut body_std) =
            stats(windows.iter().flat_map(|w| w.body.iter().copied()));
        for i in CONTACT_AT..BODY_DIM {
            body_mean[i] = 0.0;
            body_std[i] = 1.0;
        }
        let (ee_mean, ee_std) = stats(windows.iter().flat_map(|w| w.ee.iter().copied()));
        let (oracle_mean, oracle_std) =
            stats(windows.iter().flat_map(|w| w.oracle.iter().copied()));
        Self {
            body_mean,
            body_std,
            ee_mean,
            ee_std,
            oracle_mean,
            oracle_std,
        }
    }

    /// Condition rows for a model: the standardized EE features and, when `with_oracle`
    /// (a model trained with oracle inputs), the standardized oracle features of the
    /// conditions `mode` gives on the H + F aligned tokens (zero, the mean, otherwise and on
    /// the look-ahead tokens) and the two availability flags.
    pub fn condition(
        &self,
        ee: &[[f64; EE_DIM]],
        oracle: &[[f64; ORACLE_DIM]],
        mode: OracleMode,
        with_oracle: bool,
    ) -> Vec<f32> {
        let (root, feet) = mode.flags();
        let mut out = Vec::with_capacity(ee.len() * COND_DIM_ORACLE);
        for (i, r) in ee.iter().enumerate() {
            out.extend((0..EE_DIM).map(|k| ((r[k] - self.ee_mean[k]) / self.ee_std[k]) as f32));
            if with_oracle {
                // the oracles cover the history and prediction frames, not the look-ahead
                // (paper, offline setup)
                let o = oracle
                    .get(i)
                    .filter(|_| i < ALIGNED)
                    .copied()
                    .unwrap_or([0.0; ORACLE_DIM]);
                for k in 0..ORACLE_DIM {
                    let given = i < ALIGNED && if ORACLE_ROOT.contains(&k) { root } else { feet };
                    let v = match (given, self.oracle_mean.get(k), self.oracle_std.get(k)) {
                        (true, Some(m), Some(s)) => (o[k] - m) / s,
                        _ => 0.0,
                    };
                    out.push(v as f32);
                }
                out.push(f32::from(u8::from(root)));
                out.push(f32::from(u8::from(feet)));
            }
        }
        out
    }

    /// Standardized body rows, f32, flattened.
    pub fn body(&self, rows: &[[f64; BODY_DIM]]) -> Vec<f32> {
        rows.iter()
            .flat_map(|r| {
                (0..BODY_DIM).map(move |i| ((r[i] - self.body_mean[i]) / self.body_std[i]) as f32)
            })
            .collect()
    }

    /// Body rows back from standardized values.
    pub fn unbody(&self, v: &[f32]) -> Vec<[f64; BODY_DIM]> {
        v.chunks(BODY_DIM)
            .map(|c| {
                let mut r = [0.0; BODY_DIM];
                for i in 0..BODY_DIM {
                    r[i] = c[i] as f64 * self.body_std[i] + self.body_mean[i];
                }
                r
            })
            .collect()
    }
}

/// Clip files under the given files or folders (.npz and .csv), sorted.
pub fn collect_clip_files(paths: &[PathBuf]) -> Vec<PathBuf> {
    fn walk(p: &Path, out: &mut Vec<PathBuf>) {
        if p.is_dir() {
            if let Ok(rd) = std::fs::read_dir(p) {
                for e in rd.flatten() {
                    walk(&e.path(), out);
                }
            }
        } else if p.extension().is_some_and(|e| e == "npz" || e == "csv") {
            out.push(p.to_path_buf());
        }
    }
    let mut out = Vec::new();
    for p in paths {
        walk(p, &mut out);
    }
    out.sort();
    out
}

/// A clip with its action category and file.
pub struct LabelledClip {
    /// The clip, resampled to 30 Hz.
    pub motion: Motion,
    /// Its category: the npz `category`, else the first folder under its data root, else
    /// its name.
    pub category: String,
    /// The file.
    pub file: PathBuf,
}

/// Reads every clip under the roots (CSV clips at `csv_fps`), resampled to 30 Hz; files that
/// fail to read are reported through `skipped` and left out.
pub fn load_labelled_clips(
    roots: &[PathBuf],
    csv_fps: f64,
    skipped: &mut dyn FnMut(&Path, String),
) -> Vec<LabelledClip> {
    let mut out = Vec::new();
    for root in roots {
        for f in collect_clip_files(std::slice::from_ref(root)) {
            let fps = f.extension().is_some_and(|e| e == "csv").then_some(csv_fps);
            let motion = match crate::motion::read_motion(&f, fps).and_then(|c| c.resample(FPS)) {
                Ok(m) => m,
                Err(e) => {
                    skipped(&f, e.to_string());
                    continue;
                }
            };
            let category = motion.category.clone().unwrap_or_else(|| {
                f.strip_prefix(root)
                    .ok()
                    .and_then(|r| r.components().next())
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .filter(|c| !c.ends_with(".csv") && !c.ends_with(".npz"))
                    .unwrap_or_else(|| motion.name.clone())
            });
            out.push(LabelledClip {
                motion,
                category,
                file: f,
            });
        }
    }
    out
}

/// A training set: every clip's windows, split by category (`category_splits`), with the
/// manifest a checkpoint keeps (clips, splits, window counts, stride).
pub struct SplitWindows {
    /// Training windows.
    pub train: Vec<Window>,
    /// Validation windows.
    pub val: Vec<Window>,
    /// Test windows.
    pub test: Vec<Window>,
    /// Category → split.
    pub splits: BTreeMap<String, &'static str>,
    /// The checkpoint's `manifest.json`.
    pub manifest: serde_json::Value,
}

impl SplitWindows {
    /// The windows of `clips` every `stride` frames, split by their categories.
    pub fn of(model: &RobotModel, clips: &[LabelledClip], stride: usize) -> Self {
        let mut windows: Vec<(Window, String)> = Vec::new();
        let mut listed = Vec::new();
        for c in clips {
            let w = clip_windows(model, &c.motion, &c.category, stride);
            listed.push(serde_json::json!({"file": c.file.display().to_string(), "category": c.category, "frames_30hz": c.motion.len(), "windows": w.len()}));
            windows.extend(w.into_iter().map(|w| (w, c.category.clone())));
        }
        let cats: Vec<String> = windows.iter().map(|(_, c)| c.clone()).collect();
        let splits = category_splits(&cats);
        let pick = |s: &str| -> Vec<Window> {
            windows
                .iter()
                .filter(|(_, c)| splits[c] == s)
                .map(|(w, _)| w.clone())
                .collect()
        };
        let (train, val, test) = (pick("train"), pick("val"), pick("test"));
        let manifest = serde_json::json!({"clips": listed, "splits": splits, "windows": {"train": train.len(), "val": val.len(), "test": test.len()}, "stride": stride});
        Self {
            train,
            val,
            test,
            splits,
            manifest,
        }
    }

    /// The clips of the training categories.
    pub fn train_clips<'a>(&self, clips: &'a [LabelledClip]) -> Vec<&'a Motion> {
        clips
            .iter()
            .filter(|c| self.splits.get(&c.category).copied() == Some("train"))
            .map(|c| &c.motion)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::synth::Synthesizer;
    use crate::robot::load_g1;

    #[test]
    fn a_pairs_second_window_is_the_clips_window_f_frames_later_with_the_given_history() {
        let (model, table) = load_g1().unwrap();
        let mut synth = Synthesizer::new(&model, &table).unwrap();
        let clip = synth.clip(2, 3).unwrap();
        let pairs = PairData::new(&model, &[&clip], 16);
        assert!(!pairs.is_empty());
        let k = &pairs.clips[0];
        for i in [0, pairs.len() - 1] {
            let (_, s) = pairs.starts[i];
            // with the clip's own history it is the clip's window (contacts of the history
            // are labelled from those H frames alone, as at inference: not compared)
            let gt = &k.frames[s + PRIMITIVE..s + PRIMITIVE + HISTORY];
            let w = pairs.second_with_history(&model, i, gt);
            let want = encode_window(k, s + PRIMITIVE, "");
            for (a, b) in w.body.iter().zip(&want.body) {
                assert!(a[..CONTACT_AT]
                    .iter()
                    .zip(b)
                    .all(|(x, y)| (x - y).abs() < 1e-9));
            }
            assert_eq!(w.ee, want.ee);
            assert_eq!(w.oracle, want.oracle);
            let prev = w.prev_gt.unwrap();
            assert!(prev[..CONTACT_AT]
                .iter()
                .zip(&want.body[HISTORY - 1])
                .all(|(x, y)| (x - y).abs() < 1e-9));
            assert_eq!(pairs.first(i).body, encode_window(k, s, "").body);
            // a history displaced by 10 cm moves the anchor: the future's planar position
            // in the anchor frame moves by the opposite amount
            let shifted: Vec<Configuration> = gt
                .iter()
                .map(|c| {
                    let mut c = c.clone();
                    c.base.translation.vector.x += 0.1;
                    c
                })
                .collect();
            let w2 = pairs.second_with_history(&model, i, &shifted);
            let dx = w2.body[HISTORY + 5][9] - want.body[HISTORY + 5][9];
            let dy = w2.body[HISTORY + 5][10] - want.body[HISTORY + 5][10];
            assert!(((dx * dx + dy * dy).sqrt() - 0.1).abs() < 1e-6, "{dx} {dy}");
            assert!(w2.body[0][9].abs() < 1e-12, "anchored at the given history");
            // the future's increments are the clip's, not a jump from the given history
            for j in HISTORY..ALIGNED {
                assert!((w2.body[j][5] - want.body[j][5]).abs() < 1e-9, "frame {j}");
            }
            let p2 = w2.prev_gt.unwrap();
            assert!(
                ((p2[9] - want.body[HISTORY - 1][9]).powi(2)
                    + (p2[10] - want.body[HISTORY - 1][10]).powi(2)
                    - 0.01)
                    .abs()
                    < 1e-6
            );
        }
    }

    #[test]
    fn windows_splits_and_standardization() {
        let (model, table) = load_g1().unwrap();
        let mut synth = Synthesizer::new(&model, &table).unwrap();
        let clip = synth.clip(1, 0).unwrap();
        let w = clip_windows(&model, &clip, "c", 8);
        assert!(!w.is_empty());
        assert_eq!(w[0].body.len(), 40);
        assert_eq!(w[0].ee.len(), 48);
        assert_eq!(w[0].oracle.len(), 48);
        // the oracle root features are the body's (height, planar pose)
        assert_eq!(w[0].oracle[5][..5], w[0].body[5][8..13]);
        // anchored: the first frame's planar pose is zero with zero relative heading
        assert!(w[0].body[0][9].abs() < 1e-12 && w[0].body[0][10].abs() < 1e-12);
        assert!((w[0].body[0][12] - 1.0).abs() < 1e-12);
        let st = Standardizer::fit(&w);
        let z = st.body(&w[0].body);
        let back = st.unbody(&z);
        assert!(back
            .iter()
            .zip(&w[0].body)
            .all(|(a, b)| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4)));
        // the oracle conditions: given on the aligned tokens only, with their flags
        let c = st.condition(&w[0].ee, &w[0].oracle, OracleMode::Root, true);
        assert_eq!(c.len(), CONTEXT * COND_DIM_ORACLE);
        let tok = |i: usize| &c[i * COND_DIM_ORACLE..(i + 1) * COND_DIM_ORACLE];
        assert!(tok(10)[EE_DIM..EE_DIM + 5].iter().any(|v| *v != 0.0));
        assert!(tok(10)[EE_DIM + 5..EE_DIM + 11].iter().all(|v| *v == 0.0));
        assert!(tok(ALIGNED + 2)[EE_DIM..EE_DIM + 11]
            .iter()
            .all(|v| *v == 0.0));
        assert_eq!(&tok(10)[EE_DIM + 11..], &[1.0, 0.0]);
        let feet = st.condition(&w[0].ee, &w[0].oracle, OracleMode::RootFeet, true);
        assert!(
            feet[10 * COND_DIM_ORACLE + EE_DIM + 5..10 * COND_DIM_ORACLE + EE_DIM + 11]
                .iter()
                .any(|v| *v != 0.0)
        );
        assert_eq!(
            st.condition(&w[0].ee, &w[0].oracle, OracleMode::None, false)
                .len(),
            CONTEXT * EE_DIM
        );
        let cats: Vec<String> = (0..10).map(|i| format!("c{i}")).collect();
        let s = category_splits(&cats);
        assert_eq!(s.values().filter(|v| **v == "test").count(), 2);
        assert_eq!(s.values().filter(|v| **v == "val").count(), 2);
    }
}
