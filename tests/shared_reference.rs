//! Checks against the reference material in `../shared` (official G1 models, real clips).
//!
//! NEEDS `../shared`: without it each test prints "skipped" and passes, unless
//! `WBUMI_REQUIRE_SHARED=1` is set (as `.ci/run` does), which turns a missing folder into a
//! failure.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wbumi::motion::{self, g1csv, npz, read_motion, Motion};
use wbumi::robot::{load_g1, Configuration, RobotModel};

mod common;

fn shared() -> Option<PathBuf> {
    common::shared_with("reference")
}

fn official(shared: &Path) -> RobotModel {
    RobotModel::from_urdf_file(shared.join("reference/g1/unitree_ros/g1_29dof_rev_1_0.urdf"))
        .unwrap()
}

#[test]
fn official_models_load_with_mesh_warnings_and_masses_match() {
    let Some(s) = shared() else { return };
    let ours = load_g1().unwrap().0;
    let rev1 = official(&s);
    assert!(
        !rev1.warnings.is_empty(),
        "meshes should be reported as warnings"
    );
    assert_eq!(rev1.ndof(), 29);
    assert!(
        (ours.total_mass() - rev1.total_mass()).abs() < 1e-6,
        "{} vs {}",
        ours.total_mass(),
        rev1.total_mass()
    );
    for f in [
        "unitree_ros/g1_29dof_mode_15.urdf",
        "holosoma/g1_29dof.urdf",
    ] {
        let m = RobotModel::from_urdf_file(s.join("reference/g1").join(f)).unwrap();
        assert_eq!(m.ndof(), 29, "{f}");
        assert_eq!(m.dof_names(), ours.dof_names(), "{f}");
    }
}

#[test]
fn fk_matches_the_official_model_on_100_random_configurations() {
    let Some(s) = shared() else { return };
    let ours = load_g1().unwrap().0;
    let rev1 = official(&s);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let common: Vec<(usize, usize)> = rev1
        .links
        .iter()
        .enumerate()
        .filter_map(|(i, l)| Some((ours.link_index(&l.name)?, i)))
        .collect();
    assert_eq!(
        common.len(),
        rev1.links.len(),
        "every official link is in our model"
    );
    let hand_sole = [
        "left_rubber_hand",
        "right_rubber_hand",
        "left_ankle_roll_link",
        "right_ankle_roll_link",
    ];
    let mut worst = 0.0f64;
    for _ in 0..100 {
        let base = Isometry3::from_parts(
            Translation3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(0.0..1.5),
            ),
            UnitQuaternion::from_euler_angles(
                rng.random_range(-3.0..3.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(-3.0..3.0),
            ),
        );
        let q: Vec<f64> = ours
            .dof_joints
            .iter()
            .map(|&j| {
                let l = ours.joints[j].limits;
                rng.random_range(l.lower..l.upper)
            })
            .collect();
        let cfg = Configuration { base, q };
        let a = ours.forward_kinematics(&cfg);
        let b = rev1.forward_kinematics(&cfg);
        for &(io, ir) in &common {
            let d = (a.poses[io].translation.vector - b.poses[ir].translation.vector).norm();
            let r = a.poses[io].rotation.angle_to(&b.poses[ir].rotation);
            worst = worst.max(d);
            assert!(
                d < 1e-6 && r < 1e-6,
                "{}: {d} m, {r} rad",
                rev1.links[ir].name
            );
        }
        for name in hand_sole {
            assert!(ours.link_index(name).is_some());
        }
        let ca = ours.center_of_mass(&a);
        let cb = rev1.center_of_mass(&b);
        assert!((ca - cb).norm() < 1e-9);
    }
    eprintln!("worst link position difference over 100 configurations: {worst:e} m");
}

#[test]
fn committed_model_equals_a_fresh_generation() {
    let Some(s) = shared() else { return };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::env::temp_dir().join(format!("wbumi-gen-{}", std::process::id()));
    std::fs::create_dir_all(&out).unwrap();
    let status = std::process::Command::new("python3")
        .arg(root.join("models/g1/generate.py"))
        .arg(s.join("reference/g1"))
        .arg(&out)
        .status()
        .expect("python3 runs");
    assert!(status.success());
    for f in ["g1_29dof.urdf", "g1_29dof.toml"] {
        let fresh = std::fs::read_to_string(out.join(f)).unwrap();
        let committed = std::fs::read_to_string(root.join("models/g1").join(f)).unwrap();
        assert!(
            fresh == committed,
            "models/g1/{f} is stale: rerun models/g1/generate.py"
        );
    }
    std::fs::remove_dir_all(&out).ok();
}

fn clips(s: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![s.join("data")];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if matches!(p.extension().and_then(|e| e.to_str()), Some("csv" | "npz")) {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

fn same_tracks(a: &Motion, b: &Motion) -> bool {
    a.fps == b.fps
        && a.root_pos == b.root_pos
        && a.root_quat == b.root_quat
        && a.joint_pos == b.joint_pos
        && a.objects == b.objects
        && a.extras == b.extras
}

#[test]
fn every_shared_clip_loads_and_round_trips_bit_exactly() {
    let Some(s) = shared() else { return };
    let tmp = std::env::temp_dir().join(format!("wbumi-rt-{}", std::process::id()));
    let all = clips(&s);
    assert!(
        all.len() >= 62,
        "expected 59 CSV + 3 npz clips, found {}",
        all.len()
    );
    let mut frames = 0;
    for path in &all {
        let is_npz = path.extension().unwrap() == "npz";
        // g1_moves CSVs are 60 fps (their dataset card)
        let m = read_motion(path, if is_npz { None } else { Some(60.0) })
            .unwrap_or_else(|e| panic!("{e}"));
        frames += m.len();
        let out = tmp.join(path.file_name().unwrap());
        let back = if is_npz {
            npz::write(&m, &out).unwrap();
            npz::read(&out).unwrap()
        } else {
            g1csv::write(&m, &out).unwrap();
            g1csv::read(&out, 60.0).unwrap()
        };
        assert!(
            same_tracks(&m, &back),
            "{} does not round-trip",
            path.display()
        );
        let r = m.resample(30.0).unwrap();
        assert!((r.duration() - m.duration()).abs() <= 1.0 / 30.0 + 1e-9);
    }
    eprintln!(
        "{} clips, {} frames read and round-tripped",
        all.len(),
        frames
    );
    std::fs::remove_dir_all(&tmp).ok();
}

#[test]
fn holosoma_body_positions_agree_with_our_fk() {
    let Some(s) = shared() else { return };
    let ours = load_g1().unwrap().0;
    for f in ["sub3_largebox_003_mj.npz", "motion_crawl_slope.npz"] {
        let m = motion::read_motion(&s.join("data/holosoma_g1").join(f), None).unwrap();
        let names = m.extras["body_names"].strings().unwrap().to_vec();
        let pos = m.extras["body_pos_w"].to_f64().unwrap();
        let nb = names.len();
        let (mut legs, mut upper) = (0.0f64, 0.0f64);
        for k in 0..m.len() {
            let fk = ours.forward_kinematics(&m.frame(k));
            for (bi, bn) in names.iter().enumerate() {
                let Some(li) = ours
                    .link_index(bn)
                    .or_else(|| ours.link_index(bn.trim_end_matches("_link")))
                else {
                    continue;
                };
                let o = Vector3::new(
                    pos[(k * nb + bi) * 3],
                    pos[(k * nb + bi) * 3 + 1],
                    pos[(k * nb + bi) * 3 + 2],
                );
                let d = (fk.poses[li].translation.vector - o).norm();
                if bn.contains("hip")
                    || bn.contains("knee")
                    || bn.contains("ankle")
                    || bn.starts_with("pelvis")
                    || bn == "waist_yaw_link"
                {
                    legs = legs.max(d);
                } else {
                    upper = upper.max(d);
                }
            }
        }
        eprintln!("{f}: max residual legs/pelvis {legs:.2e} m, waist and above {upper:.4} m");
        // Legs and pelvis: the stored poses are our FK to rounding. Above the waist the clip's
        // generating model differs (see models/g1/README.md): about 1 cm, never more than 2.
        assert!(legs < 1e-5, "{f}: legs {legs}");
        assert!(upper > 1e-3 && upper < 0.02, "{f}: upper body {upper}");
    }
}

#[test]
fn ik_tracks_real_clip_targets_like_the_brief_demands() {
    let Some(s) = shared() else { return };
    let (model, table) = load_g1().unwrap();
    let posture = table.stand_pose();
    for (clip, fps) in [
        ("holosoma_g1/sub3_largebox_003_mj.npz", None),
        ("g1_moves/dance/B_DadDance/B_DadDance.csv", Some(60.0)),
    ] {
        let mut m = read_motion(&s.join("data").join(clip), fps)
            .unwrap()
            .resample(30.0)
            .unwrap();
        m.root_pos.truncate(200);
        m.root_quat.truncate(200);
        m.joint_pos.truncate(200);
        let r = wbumi::bench::ik::bench_clip(&model, &posture, &m, 3).unwrap();
        eprintln!("{clip}: {r:?}");
        // reachable targets (the clip's own FK): within 0.5 cm / 1 deg, soles within 2 mm
        assert!(
            r.hand_pos_max_cm < 0.5,
            "{clip}: hand {} cm",
            r.hand_pos_max_cm
        );
        assert!(
            r.hand_rot_max_deg < 1.0,
            "{clip}: hand {} deg",
            r.hand_rot_max_deg
        );
        assert!(
            r.sole_pos_max_mm < 2.0,
            "{clip}: sole {} mm",
            r.sole_pos_max_mm
        );
        assert!(r.within_limits);
    }
}

#[test]
fn a_calm_clip_asks_the_ground_for_nothing_impossible_a_karate_clip_does_at_once() {
    // the g1_moves references by inverse dynamics (`wbumi check-references`): B_Fence1
    // (shifting weight at a fence) stays feasible through its first 12 s; M_Move8 (karate)
    // needs the ZMP far outside its soles within 2 s, and spins it
    let Some(s) = shared() else { return };
    let (model, _) = load_g1().unwrap();
    let opts = wbumi::control::feasibility::DemandOptions::default();
    let demand = |clip: &str| {
        let m = read_motion(&s.join("data/g1_moves").join(clip), Some(60.0)).unwrap();
        wbumi::deploy::episode::replay_reference_demand(&model, &m, 12.0, &opts)
    };
    let calm = demand("bonus/B_Fence1/B_Fence1.csv");
    eprintln!("B_Fence1: {calm:?}");
    assert_eq!(calm.first_infeasible_s, None);
    assert!(calm.zmp_outside_max_m < opts.zmp_tolerance_m);
    let karate = demand("karate/M_Move8/M_Move8.csv");
    eprintln!("M_Move8: {karate:?}");
    assert!(karate.first_infeasible_s.is_some_and(|t| t < 2.0));
    assert!(karate.zmp_outside_max_m > 0.5);
    assert!(karate.first_spin_s.is_some());
}

/// A real clip written in BeyondMimic's / mjlab's npz layout (joints (T, 29) in their own
/// order, the root in `body_pos_w` / `body_quat_w`) reads back as the clip and replays in
/// physics exactly as the CSV it came from.
#[test]
fn a_beyondmimic_layout_clip_reads_and_replays_as_its_csv() {
    use wbumi::motion::npy::{NpyArray, NpyData};
    use wbumi::robot::G1_JOINT_NAMES;
    let Some(s) = shared() else { return };
    let csv = read_motion(
        &s.join("data/g1_moves/dance/B_DadDance/B_DadDance.csv"),
        Some(60.0),
    )
    .unwrap();
    let n = csv.len() as u64;
    // the file's joint order: the G1's, left and right sides swapped in blocks
    let mut order: Vec<usize> = (0..29).collect();
    order.rotate_left(6);
    let names: Vec<String> = order
        .iter()
        .map(|&d| G1_JOINT_NAMES[d].to_string())
        .collect();
    let strings = |v: Vec<String>| NpyArray {
        shape: vec![v.len() as u64],
        data: NpyData::Str {
            width: v.iter().map(|s| s.len() as u64).max().unwrap(),
            values: v,
        },
    };
    let mut jp = Vec::new();
    let (mut pos, mut quat) = (Vec::new(), Vec::new());
    for k in 0..csv.len() {
        jp.extend(order.iter().map(|&d| csv.joint_pos[k][d]));
        // body 0 a marker, body 1 the pelvis
        let (p, q) = (csv.root_pos[k], csv.root_quat[k]);
        pos.extend([0.0, 0.0, 0.0, p.x, p.y, p.z]);
        quat.extend([1.0, 0.0, 0.0, 0.0, q.w, q.i, q.j, q.k]);
    }
    let mut arrays = std::collections::BTreeMap::new();
    arrays.insert("fps".to_string(), NpyArray::f64(vec![1], vec![csv.fps]));
    arrays.insert("joint_pos".to_string(), NpyArray::f64(vec![n, 29], jp));
    arrays.insert("body_pos_w".to_string(), NpyArray::f64(vec![n, 2, 3], pos));
    arrays.insert(
        "body_quat_w".to_string(),
        NpyArray::f64(vec![n, 2, 4], quat),
    );
    arrays.insert("joint_names".to_string(), strings(names));
    arrays.insert(
        "body_names".to_string(),
        strings(vec!["marker".into(), "pelvis".into()]),
    );
    let dir = std::env::temp_dir().join(format!("wbumi-bm-{}", std::process::id()));
    let path = dir.join("B_DadDance.npz");
    npz::write_arrays(&path, &arrays).unwrap();
    let bm = read_motion(&path, None).unwrap();
    assert_eq!(bm.fps, csv.fps);
    assert_eq!(bm.joint_pos, csv.joint_pos, "joints");
    assert_eq!(bm.root_pos, csv.root_pos, "root position");
    assert_eq!(bm.root_quat, csv.root_quat, "root orientation");
    // the body arrays travel on as extras; the joint names were consumed
    assert!(bm.extras.contains_key("body_pos_w") && !bm.extras.contains_key("joint_names"));

    let (model, table) = load_g1().unwrap();
    let sim = wbumi::sim::SimConfig::accurate();
    // the whole 3 s, fall or not (PD alone falls on this dance): the two runs must agree
    let opts = wbumi::deploy::episode::EpisodeOptions {
        seconds: 3.0,
        stop_at_fall: false,
        ..Default::default()
    };
    let run = |m: &Motion| {
        let mut tracker = wbumi::trackers::make_tracker(
            wbumi::trackers::TrackerKind::Pd,
            &model,
            &table,
            wbumi::control::GravityFeedForward::Stance,
            1.0 / opts.control_hz,
        )
        .unwrap();
        let (e, _) =
            wbumi::deploy::episode::replay(&model, &table, &sim, tracker.as_mut(), m, &opts)
                .unwrap();
        (
            e.seconds,
            e.pelvis_height_min_m,
            e.max_tilt_deg,
            e.joint_rms_rad,
            e.fell,
        )
    };
    let (a, b) = (run(&csv), run(&bm));
    assert_eq!(a, b);
    assert!(a.0 > 2.9, "{a:?}");
    std::fs::remove_dir_all(&dir).ok();
}
