//! The offline evaluation (Table `tab:offline`) on clips of held-out action categories,
//! conditioned on the clip's own hands (FK), under two protocols ([`Protocol`]): the paper's
//! (two primitives from the clip's own history, at every primitive boundary) and one long
//! autoregressive rollout per clip (each primitive's history is the previous generation).
//! The generated motion is compared with the clip.

use nalgebra::{Isometry3, Quaternion, Vector3};
use serde::Serialize;

use crate::generator::wbumi::data::{ClipKinematics, OracleMode};
use crate::generator::wbumi::infer::WbumiGenerator;
use crate::generator::{EeFrame, HISTORY, LOOK_AHEAD, PRIMITIVE};
use crate::metrics;
use crate::robot::{g1_frames, Configuration, RobotModel};

/// How the generated motion is produced from a clip.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
pub enum Protocol {
    /// The paper's: at every primitive boundary of the clip, two primitives from the clip's
    /// own H frames of history (the second primitive's history is the first's output).
    #[default]
    Paper,
    /// One autoregressive rollout per clip from its first H frames, as long as the clip
    /// allows: errors accumulate over the whole clip.
    Long,
}

impl Protocol {
    /// The clip frames one segment needs: the history, the generated primitives and the
    /// look-ahead of the last.
    pub fn frames_needed(self) -> usize {
        match self {
            Self::Paper => HISTORY + 2 * PRIMITIVE + LOOK_AHEAD,
            Self::Long => HISTORY + PRIMITIVE + LOOK_AHEAD,
        }
    }

    /// The label in reports.
    pub fn label(self) -> &'static str {
        match self {
            Self::Paper => "paper protocol (2 primitives from the clip's history, every window)",
            Self::Long => "long rollout (one autoregressive rollout per clip)",
        }
    }
}

/// An offline evaluation that could not give a row.
#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    /// No clip gave figures: an empty row would print zeros.
    #[error("offline `{condition}`, {protocol:?} protocol: no clip gave figures ({failed} of {clips} left out; first: {first})")]
    Empty {
        /// The condition.
        condition: String,
        /// The protocol.
        protocol: Protocol,
        /// Clips given.
        clips: usize,
        /// Clips that failed.
        failed: usize,
        /// The first failure.
        first: String,
    },
}

/// The figures of one condition under one protocol, averaged over the generated segments
/// (each averaged over its frames).
#[derive(Debug, Clone, Default, Serialize)]
pub struct OfflineRow {
    /// Condition name.
    pub condition: String,
    /// How the segments were generated.
    pub protocol: Protocol,
    /// Clips that gave at least one segment.
    pub clips: usize,
    /// Generated segments evaluated (one per clip for the long rollout; one per window for
    /// the paper's protocol).
    pub segments: usize,
    /// Clips left out: too short for one segment, or their generation or figures failed.
    pub failed: usize,
    /// Why they failed (one line each, at most 5).
    pub failures: Vec<String>,
    /// Generated frames evaluated.
    pub frames: usize,
    /// EE position error (cm).
    pub ee_pos_cm: f64,
    /// EE velocity error (m/s).
    pub ee_vel_m_s: f64,
    /// EE orientation error (deg).
    pub ee_orient_deg: f64,
    /// Foot velocity during the generated motion's inferred contact (m/s).
    pub foot_vel_m_s: f64,
    /// Joint rotation error (deg).
    pub joint_rot_deg: f64,
    /// Global FK joint-position error (m).
    pub joint_pos_m: f64,
    /// Hand jitter of the generated motion (mm per frame): the mean norm of the second
    /// difference of the hand positions, both hands.
    pub hand_jitter_mm: f64,
    /// FID of the generated segments against the clip's own frames there (the frozen
    /// encoder of [`crate::fid`]), with its bootstrap 95 % interval; `None` without an
    /// encoder or with fewer than 2 segments.
    pub fid: Option<crate::fid::FidInterval>,
}

/// Bootstrap resamples of the offline FID interval.
pub const FID_RESAMPLES: usize = 200;

/// The paper's Table `tab:offline` rows (EE pos cm, EE vel m/s, EE orient deg, foot vel m/s,
/// joint rot deg, joint pos m, FID).
pub const PAPER_OFFLINE: [(&str, [f64; 7]); 4] = [
    (
        "WB-UMI w/o look-ahead",
        [5.77, 0.0438, 2.52, 0.0590, 5.31, 0.0583, 0.0280],
    ),
    ("WB-UMI", [4.25, 0.0364, 1.42, 0.0536, 4.27, 0.0439, 0.0202]),
    (
        "EE+root (oracle)",
        [3.93, 0.0439, 2.43, 0.0669, 4.31, 0.0289, 0.0175],
    ),
    (
        "EE+root+feet (oracle)",
        [3.87, 0.0323, 1.78, 0.0236, 2.56, 0.0163, 0.0079],
    ),
];

/// Per-clip figures (the same fields as a row).
fn clip_figures(
    model: &RobotModel,
    gt: &[Configuration],
    generated: &[Configuration],
    fps: f64,
) -> Option<[f64; 7]> {
    let links = |n: &str| model.link_index(n);
    let (hl, hr) = (links(g1_frames::LEFT_HAND)?, links(g1_frames::RIGHT_HAND)?);
    let (al, ar) = (
        links(g1_frames::LEFT_ANKLE)?,
        links(g1_frames::RIGHT_ANKLE)?,
    );
    let massive: Vec<usize> = (0..model.links.len())
        .filter(|&i| model.links[i].mass > 0.01)
        .collect();
    let mut hp = [[Vec::new(), Vec::new()], [Vec::new(), Vec::new()]];
    let mut hq: [[Vec<Quaternion<f64>>; 2]; 2] = Default::default();
    let mut ankles = [Vec::new(), Vec::new()];
    let mut bodies = [Vec::new(), Vec::new()];
    for (s, frames) in [gt, generated].iter().enumerate() {
        for c in frames.iter() {
            let fk = model.forward_kinematics(c);
            for (h, l) in [hl, hr].into_iter().enumerate() {
                hp[s][h].push(fk.poses[l].translation.vector);
                hq[s][h].push(*fk.poses[l].rotation.quaternion());
            }
            if s == 1 {
                ankles[0].push(fk.poses[al].translation.vector);
                ankles[1].push(fk.poses[ar].translation.vector);
            }
            bodies[s].push(
                massive
                    .iter()
                    .map(|&i| fk.poses[i].translation.vector)
                    .collect::<Vec<Vector3<f64>>>(),
            );
        }
    }
    let mean = |v: &[f64]| metrics::aggregate::mean_over_frames("offline", v).ok();
    let mut f = [0.0; 7];
    let mut slip = Vec::new();
    for h in 0..2 {
        f[0] += 0.5 * mean(&metrics::ee::position_error_cm(&hp[0][h], &hp[1][h]).ok()?)?;
        f[1] +=
            0.5 * mean(&metrics::ee::velocity_error_cm_s(&hp[0][h], &hp[1][h], fps).ok()?)? / 100.0;
        f[2] += 0.5 * mean(&metrics::ee::orientation_error_deg(&hq[0][h], &hq[1][h]).ok()?)?;
        let labels = metrics::foot::contact_labels(&ankles[h], fps).ok()?;
        // a foot with no stance frame has no slip to count (the mean is over the others)
        if let Some(fs) = metrics::foot::foot_slip(&ankles[h], &labels, fps).ok()? {
            slip.push(fs.slip_cm_s / 100.0);
        }
    }
    f[3] = if slip.is_empty() {
        f64::NAN
    } else {
        slip.iter().sum::<f64>() / slip.len() as f64
    };
    let qa: Vec<Vec<f64>> = gt.iter().map(|c| c.q.clone()).collect();
    let qb: Vec<Vec<f64>> = generated.iter().map(|c| c.q.clone()).collect();
    f[4] = mean(&metrics::pose::joint_rotation_error_deg(&qa, &qb).ok()?)?;
    f[5] = mean(&metrics::pose::fk_joint_position_error_m(&bodies[0], &bodies[1]).ok()?)?;
    f[6] = 0.5 * (hand_jitter_mm(&hp[1][0])? + hand_jitter_mm(&hp[1][1])?);
    Some(f)
}

/// Generates `primitives` primitives (as many as the clip allows if `None`) from the clip's
/// frames `start..start + H` as history, each next primitive's history the previous output;
/// returns the generated frames, which stand for the clip's `start + H..`.
fn generate_from(
    generator: &WbumiGenerator,
    clip: &ClipKinematics,
    mode: OracleMode,
    start: usize,
    primitives: Option<usize>,
    seed: u64,
) -> Result<Vec<Configuration>, crate::generator::GeneratorError> {
    let n = clip.frames.len();
    let ee: Vec<EeFrame> = clip
        .hands
        .iter()
        .map(|h: &[Isometry3<f64>; 2]| EeFrame {
            left: h[0],
            right: h[1],
        })
        .collect();
    let mut history: Vec<Configuration> = clip.frames[start..start + HISTORY].to_vec();
    let mut out = Vec::new();
    let mut p = 0;
    while start + HISTORY + (p + 1) * PRIMITIVE + LOOK_AHEAD <= n
        && primitives.is_none_or(|m| p < m)
    {
        let s = start + p * PRIMITIVE;
        let span = s..s + HISTORY + PRIMITIVE + LOOK_AHEAD;
        let window: Vec<EeFrame> = ee[span.clone()].to_vec();
        let oracle = (mode != OracleMode::None)
            .then(|| (&clip.frames[span.clone()], &clip.ankles[span.clone()], mode));
        let prim = generator.primitive_with_oracle(
            &history,
            &window,
            oracle,
            seed.wrapping_add(p as u64),
        )?;
        out.extend(prim.iter().cloned());
        let mut all = history.clone();
        all.extend(prim);
        history = all[all.len() - HISTORY..].to_vec();
        p += 1;
    }
    Ok(out)
}

/// Generates a clip autoregressively from its first H frames; returns the generated frames
/// after the history (as many whole primitives as the clip allows).
pub fn autoregressive(
    generator: &WbumiGenerator,
    clip: &ClipKinematics,
    mode: OracleMode,
    seed: u64,
) -> Result<Vec<Configuration>, crate::generator::GeneratorError> {
    generate_from(generator, clip, mode, 0, None, seed)
}

/// The segments a protocol generates from a clip: (first clip frame it stands for, frames).
pub fn segments(
    generator: &WbumiGenerator,
    clip: &ClipKinematics,
    mode: OracleMode,
    protocol: Protocol,
    seed: u64,
) -> Result<Vec<(usize, Vec<Configuration>)>, crate::generator::GeneratorError> {
    match protocol {
        Protocol::Long => Ok(vec![(
            HISTORY,
            autoregressive(generator, clip, mode, seed)?,
        )]),
        Protocol::Paper => {
            let n = clip.frames.len();
            let mut out = Vec::new();
            let mut start = 0;
            while start + HISTORY + 2 * PRIMITIVE + LOOK_AHEAD <= n {
                let s = seed.wrapping_mul(1_000_003).wrapping_add(start as u64);
                let g = generate_from(generator, clip, mode, start, Some(2), s)?;
                out.push((start + HISTORY, g));
                start += PRIMITIVE;
            }
            Ok(out)
        }
    }
}

/// Evaluates `generator` on the clips with the oracle conditions `mode` under `protocol`;
/// `condition` names the row. A clip that fails is counted and left out; a row without any
/// segment is an error, never a row of zeros.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    model: &RobotModel,
    generator: &WbumiGenerator,
    clips: &[ClipKinematics],
    condition: &str,
    mode: OracleMode,
    protocol: Protocol,
    encoder: Option<&crate::fid::MotionEncoder>,
    fps: f64,
) -> Result<OfflineRow, OfflineError> {
    let mut row = OfflineRow {
        condition: condition.to_string(),
        protocol,
        ..Default::default()
    };
    let mut sums = [0.0; 7];
    let mut foot_segments = 0usize;
    let (mut gen_set, mut gt_set) = (Vec::new(), Vec::new());
    let fail = |row: &mut OfflineRow, why: String| {
        row.failed += 1;
        if row.failures.len() < 5 {
            row.failures.push(why);
        }
    };
    for (i, c) in clips.iter().enumerate() {
        let segs = match segments(generator, c, mode, protocol, i as u64) {
            Ok(s) if s.iter().any(|(_, g)| !g.is_empty()) => s,
            Ok(_) => {
                let why = format!(
                    "clip {i}: {} frames, shorter than one segment of this protocol ({})",
                    c.frames.len(),
                    protocol.frames_needed()
                );
                fail(&mut row, why);
                continue;
            }
            Err(e) => {
                fail(&mut row, format!("clip {i}: {e}"));
                continue;
            }
        };
        let mut any = false;
        for (start, generated) in segs {
            let gt = &c.frames[start..start + generated.len()];
            let Some(f) = clip_figures(model, gt, &generated, fps) else {
                continue;
            };
            for k in 0..7 {
                if k == 3 && f[k].is_nan() {
                    continue; // neither foot had a stance frame
                }
                sums[k] += f[k];
            }
            foot_segments += usize::from(!f[3].is_nan());
            row.segments += 1;
            row.frames += generated.len();
            gt_set.push(gt.to_vec());
            gen_set.push(generated);
            any = true;
        }
        if any {
            row.clips += 1;
        } else {
            fail(&mut row, format!("clip {i}: no segment gave figures"));
        }
    }
    if row.segments == 0 {
        return Err(OfflineError::Empty {
            condition: condition.to_string(),
            protocol,
            clips: clips.len(),
            failed: row.failed,
            first: row
                .failures
                .first()
                .cloned()
                .unwrap_or_else(|| "no clips given".into()),
        });
    }
    row.fid = encoder.and_then(|e| {
        let (a, _) = e.set_embeddings(&gen_set).ok()?;
        let (b, _) = e.set_embeddings(&gt_set).ok()?;
        crate::fid::fid_bootstrap(&a, &b, FID_RESAMPLES, 0).ok()
    });
    let n = row.segments as f64;
    row.ee_pos_cm = sums[0] / n;
    row.ee_vel_m_s = sums[1] / n;
    row.ee_orient_deg = sums[2] / n;
    row.foot_vel_m_s = sums[3] / foot_segments.max(1) as f64;
    row.joint_rot_deg = sums[4] / n;
    row.joint_pos_m = sums[5] / n;
    row.hand_jitter_mm = sums[6] / n;
    Ok(row)
}

/// The offline report in the paper's layout, with the paper's figures beside.
pub fn report_markdown(
    rows: &[OfflineRow],
    reference_foot_vel: f64,
    reference_jitter_mm: f64,
) -> String {
    let mut s = String::from("| Condition | EE pos. (cm) | EE vel. (m/s) | EE orient. (deg) | Foot vel. (m/s) | Joint rot. (deg) | Joint pos. (m) | FID | Hand jitter (mm) |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in rows {
        let protocol = match r.protocol {
            Protocol::Paper => "paper protocol",
            Protocol::Long => "long rollout",
        };
        let failed = if r.failed > 0 {
            format!(", {} left out", r.failed)
        } else {
            String::new()
        };
        s.push_str(&format!(
            "| wbumi: {}, {protocol} ({} clips, {} segments, {} frames{failed}) | {:.2} | {:.4} | {:.2} | {:.4} | {:.2} | {:.4} | {} | {:.2} |\n",
            r.condition, r.clips, r.segments, r.frames, r.ee_pos_cm, r.ee_vel_m_s, r.ee_orient_deg, r.foot_vel_m_s, r.joint_rot_deg, r.joint_pos_m,
            r.fid.map_or("n/a".into(), |f| format!("{:.4} [{:.4}, {:.4}]", f.fid, f.ci95_low, f.ci95_high)),
            r.hand_jitter_mm
        ));
    }
    s.push_str(&format!(
        "| wbumi: reference motion | - | - | - | {reference_foot_vel:.4} | - | - | - | {reference_jitter_mm:.2} |\n"
    ));
    for (name, v) in PAPER_OFFLINE {
        s.push_str(&format!(
            "| paper: {name} | {:.2} | {:.4} | {:.2} | {:.4} | {:.2} | {:.4} | {:.4} | - |\n",
            v[0], v[1], v[2], v[3], v[4], v[5], v[6]
        ));
    }
    s.push_str("| paper: reference motion | - | - | - | 0.008 | - | - | - | - |\n");
    s.push_str("\nFID: bootstrap 95 % interval in brackets (segments resampled 200 times, generated and reference together; bias-corrected: the resampled FIDs run high by a noisier mean, and that excess is taken off); two FIDs whose intervals overlap are not told apart by these clips.\n");
    let failed: Vec<String> = rows
        .iter()
        .flat_map(|r| {
            r.failures
                .iter()
                .map(move |f| format!("- {}, {:?}: {f}", r.condition, r.protocol))
        })
        .collect();
    if !failed.is_empty() {
        s.push_str("\nClips left out of their rows (too short for a segment, or their generation failed), counted in them:\n\n");
        s.push_str(&failed.join("\n"));
        s.push('\n');
    }
    s
}

/// Mean norm of the second difference of a hand's positions (mm per frame); `None` under 3
/// frames.
pub fn hand_jitter_mm(p: &[Vector3<f64>]) -> Option<f64> {
    if p.len() < 3 {
        return None;
    }
    let s: f64 = p
        .windows(3)
        .map(|w| (w[2] - 2.0 * w[1] + w[0]).norm())
        .sum();
    Some(1000.0 * s / (p.len() - 2) as f64)
}

/// Hand jitter of the reference clips themselves (mm per frame), after their history.
pub fn reference_hand_jitter(model: &RobotModel, clips: &[ClipKinematics]) -> f64 {
    let (Some(hl), Some(hr)) = (
        model.link_index(g1_frames::LEFT_HAND),
        model.link_index(g1_frames::RIGHT_HAND),
    ) else {
        return f64::NAN;
    };
    let mut s = 0.0;
    let mut n = 0;
    for c in clips {
        for l in [hl, hr] {
            let p: Vec<Vector3<f64>> = c.frames[HISTORY.min(c.frames.len())..]
                .iter()
                .map(|f| model.forward_kinematics(f).poses[l].translation.vector)
                .collect();
            if let Some(j) = hand_jitter_mm(&p) {
                s += j;
                n += 1;
            }
        }
    }
    s / n.max(1) as f64
}

/// Foot velocity of the reference clips themselves (m/s), the table's last row.
pub fn reference_foot_velocity(model: &RobotModel, clips: &[ClipKinematics], fps: f64) -> f64 {
    let (Some(al), Some(ar)) = (
        model.link_index(g1_frames::LEFT_ANKLE),
        model.link_index(g1_frames::RIGHT_ANKLE),
    ) else {
        return f64::NAN;
    };
    let mut s = 0.0;
    let mut n = 0;
    for c in clips {
        for l in [al, ar] {
            let a: Vec<Vector3<f64>> = c.frames[HISTORY..]
                .iter()
                .map(|f| model.forward_kinematics(f).poses[l].translation.vector)
                .collect();
            if let Ok(lab) = metrics::foot::contact_labels(&a, fps) {
                if let Ok(Some(fs)) = metrics::foot::foot_slip(&a, &lab, fps) {
                    s += fs.slip_cm_s / 100.0;
                    n += 1;
                }
            }
        }
    }
    s / n.max(1) as f64
}

/// The conditions of the offline table, in its row order: (label, look-ahead given, the
/// oracle inputs).
pub const CONDITIONS: [(&str, bool, OracleMode); 4] = [
    ("w/o look-ahead", false, OracleMode::None),
    ("full", true, OracleMode::None),
    ("EE+root (oracle)", true, OracleMode::Root),
    ("EE+root+feet (oracle)", true, OracleMode::RootFeet),
];

/// The clips of one split of a checkpoint, ready for [`evaluate`].
#[derive(Default)]
pub struct SplitClips {
    /// Their kinematics, each cut to the time asked for.
    pub clips: Vec<ClipKinematics>,
    /// The split's categories (as the checkpoint's manifest assigns them).
    pub categories: Vec<String>,
    /// Categories of the clips given that the checkpoint was not trained with (left out).
    pub unknown: Vec<String>,
}

/// The category → split table of a checkpoint's `manifest.json` (`splits`), so that
/// held-out categories stay held out whatever clips are given.
pub fn checkpoint_splits(
    manifest: &serde_json::Value,
) -> Option<std::collections::BTreeMap<String, String>> {
    Some(
        manifest["splits"]
            .as_object()?
            .iter()
            .map(|(k, v)| (k.clone(), v.as_str().unwrap_or("").to_string()))
            .collect(),
    )
}

/// The labelled `clips` (category, motion) of `split` under `splits`: at most `max_clips`,
/// spread evenly over those in the split, each cut to its first `max_seconds`; clips whose
/// kinematics cannot be computed are left out.
pub fn split_clips(
    model: &RobotModel,
    clips: &[(String, crate::motion::Motion)],
    splits: &std::collections::BTreeMap<String, String>,
    split: &str,
    max_clips: usize,
    max_seconds: f64,
) -> SplitClips {
    let unknown: std::collections::BTreeSet<&str> = clips
        .iter()
        .filter(|(c, _)| !splits.contains_key(c))
        .map(|(c, _)| c.as_str())
        .collect();
    let chosen: Vec<&crate::motion::Motion> = clips
        .iter()
        .filter(|(c, _)| splits.get(c).is_some_and(|s| s == split))
        .map(|(_, m)| m)
        .collect();
    let step = (chosen.len() as f64 / max_clips.max(1) as f64).max(1.0);
    let mut kin = Vec::new();
    let mut i = 0.0;
    while (i as usize) < chosen.len() && kin.len() < max_clips {
        let m = chosen[i as usize];
        let n = ((max_seconds * m.fps) as usize).min(m.len());
        let mut cut = m.clone();
        cut.root_pos.truncate(n);
        cut.root_quat.truncate(n);
        cut.joint_pos.truncate(n);
        if let Some(k) = crate::generator::wbumi::data::clip_kinematics(model, &cut) {
            kin.push(k);
        }
        i += step;
    }
    SplitClips {
        clips: kin,
        categories: splits
            .iter()
            .filter(|(_, s)| *s == split)
            .map(|(c, _)| c.clone())
            .collect(),
        unknown: unknown.into_iter().map(str::to_string).collect(),
    }
}
