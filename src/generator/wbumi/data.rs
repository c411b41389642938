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

/// FK of a 30 Hz clip.
pub fn clip_kinematics(model: &RobotModel, clip: &Motion) -> Option<ClipKinematics> {
    let hl = model.link_index(g1_frames::LEFT_HAND)?;
    let hr = model.link_index(g1_frames::RIGHT_HAND)?;
    let al = model.link_index(g1_frames::LEFT_ANKLE)?;
    let ar = model.link_index(g1_frames::RIGHT_ANKLE)?;
    let frames: Vec<Configuration> = (0..clip.len()).map(|k| clip.frame(k)).collect();
    let mut hands = Vec::with_capacity(frames.len());
    let mut ankles: [Vec<Vector3<f64>>; 2] = [Vec::new(), Vec::new()];
    for c in &frames {
        let fk = model.forward_kinematics(c);
        hands.push([fk.poses[hl], fk.poses[hr]]);
        ankles[0].push(fk.poses[al].translation.vector);
        ankles[1].push(fk.poses[ar].translation.vector);
    }
    let l = crate::metrics::foot::contact_labels(&ankles[0], clip.fps).ok()?;
    let r = crate::metrics::foot::contact_labels(&ankles[1], clip.fps).ok()?;
    let contacts = l.into_iter().zip(r).map(|(a, b)| [a, b]).collect();
    let ankles = ankles[0]
        .iter()
        .zip(&ankles[1])
        .map(|(a, b)| [*a, *b])
        .collect();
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
    let anchor = Anchor::of(&k.frames[start].base);
    let body = encode_body(
        &k.frames[start..start + ALIGNED],
        &k.contacts[start..start + ALIGNED],
        None,
        &anchor,
    );
    let ee_all = encode_ee(
        &k.hands[start..start + WINDOW],
        &k.hands[start],
        None,
        &anchor,
    );
    let mut ee = ee_all[..ALIGNED].to_vec();
    ee.extend(sample_look_ahead(
        &ee_all,
        ALIGNED,
        LOOK_AHEAD,
        LOOK_AHEAD_STRIDE,
    ));
    let oracle = context_rows(&encode_oracle(
        &k.frames[start..start + WINDOW],
        &k.ankles[start..start + WINDOW],
        &anchor,
    ));
    Window {
        body,
        ee,
        oracle,
        category: category.to_string(),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::synth::Synthesizer;
    use crate::robot::load_g1;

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
