//! The paper's offline protocol (Table `tab:offline`): on clips of held-out action
//! categories, start from the clip's first H frames and generate autoregressively — each
//! primitive's history is the previous generation — conditioned on the clip's own hands
//! (FK); compare the generated motion with the clip.

use nalgebra::{Isometry3, Quaternion, Vector3};
use serde::Serialize;

use super::data::{ClipKinematics, OracleMode};
use super::infer::WbumiGenerator;
use crate::generator::{EeFrame, HISTORY, LOOK_AHEAD, PRIMITIVE};
use crate::metrics;
use crate::robot::{g1_frames, Configuration, RobotModel};

/// The figures of one condition, averaged over clips (each averaged over its frames).
#[derive(Debug, Clone, Default, Serialize)]
pub struct OfflineRow {
    /// Condition name.
    pub condition: String,
    /// Clips evaluated.
    pub clips: usize,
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
    /// FID of the generated clips against the clips themselves (the frozen encoder of
    /// [`crate::fid`]); `None` without an encoder or with fewer than 2 clips.
    pub fid: Option<f64>,
}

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
) -> Option<[f64; 6]> {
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
    let mut f = [0.0; 6];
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
    Some(f)
}

/// Generates a clip autoregressively from its first H frames; returns the generated frames
/// after the history (as many whole primitives as the clip allows).
pub fn autoregressive(
    generator: &WbumiGenerator,
    clip: &ClipKinematics,
    mode: OracleMode,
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
    let mut history: Vec<Configuration> = clip.frames[..HISTORY].to_vec();
    let mut out = Vec::new();
    let mut p = 0;
    while HISTORY + (p + 1) * PRIMITIVE + LOOK_AHEAD <= n {
        let start = p * PRIMITIVE;
        let window: Vec<EeFrame> = ee[start..start + HISTORY + PRIMITIVE + LOOK_AHEAD].to_vec();
        let span = start..start + HISTORY + PRIMITIVE + LOOK_AHEAD;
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

/// Evaluates `generator` on the clips with the oracle conditions `mode`; `condition` names
/// the row.
pub fn evaluate(
    model: &RobotModel,
    generator: &WbumiGenerator,
    clips: &[ClipKinematics],
    condition: &str,
    mode: OracleMode,
    encoder: Option<&crate::fid::MotionEncoder>,
    fps: f64,
) -> OfflineRow {
    let mut row = OfflineRow {
        condition: condition.to_string(),
        ..Default::default()
    };
    let mut sums = [0.0; 6];
    let mut foot_clips = 0usize;
    let (mut gen_set, mut gt_set) = (Vec::new(), Vec::new());
    for (i, c) in clips.iter().enumerate() {
        let Ok(generated) = autoregressive(generator, c, mode, i as u64) else {
            continue;
        };
        if generated.is_empty() {
            continue;
        }
        let gt = &c.frames[HISTORY..HISTORY + generated.len()];
        if let Some(f) = clip_figures(model, gt, &generated, fps) {
            for k in 0..6 {
                if k == 3 && f[k].is_nan() {
                    continue; // neither foot of this clip had a stance frame
                }
                sums[k] += f[k];
            }
            foot_clips += usize::from(!f[3].is_nan());
            row.clips += 1;
            row.frames += generated.len();
            gt_set.push(gt.to_vec());
            gen_set.push(generated);
        }
    }
    row.fid = encoder.and_then(|e| crate::fid::fid_of_clips(e, &gen_set, &gt_set).ok());
    let n = row.clips.max(1) as f64;
    row.ee_pos_cm = sums[0] / n;
    row.ee_vel_m_s = sums[1] / n;
    row.ee_orient_deg = sums[2] / n;
    row.foot_vel_m_s = sums[3] / foot_clips.max(1) as f64;
    row.joint_rot_deg = sums[4] / n;
    row.joint_pos_m = sums[5] / n;
    row
}

/// The offline report in the paper's layout, with the paper's figures beside.
pub fn report_markdown(rows: &[OfflineRow], reference_foot_vel: f64) -> String {
    let mut s = String::from("| Condition | EE pos. (cm) | EE vel. (m/s) | EE orient. (deg) | Foot vel. (m/s) | Joint rot. (deg) | Joint pos. (m) | FID |\n|---|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in rows {
        s.push_str(&format!(
            "| wbumi: {} ({} clips, {} frames) | {:.2} | {:.4} | {:.2} | {:.4} | {:.2} | {:.4} | {} |\n",
            r.condition, r.clips, r.frames, r.ee_pos_cm, r.ee_vel_m_s, r.ee_orient_deg, r.foot_vel_m_s, r.joint_rot_deg, r.joint_pos_m,
            r.fid.map_or("n/a".into(), |f| format!("{f:.4}"))
        ));
    }
    s.push_str(&format!(
        "| wbumi: reference motion | - | - | - | {reference_foot_vel:.4} | - | - | - |\n"
    ));
    for (name, v) in PAPER_OFFLINE {
        s.push_str(&format!(
            "| paper: {name} | {:.2} | {:.4} | {:.2} | {:.4} | {:.2} | {:.4} | {:.4} |\n",
            v[0], v[1], v[2], v[3], v[4], v[5], v[6]
        ));
    }
    s.push_str("| paper: reference motion | - | - | - | 0.008 | - | - | - |\n");
    s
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
