//! The vendored holosoma policies: tract against onnxruntime, the checks that refuse a
//! file, and short runs in rapier.

use std::path::{Path, PathBuf};

use prost::Message;
use tract_onnx::pb::ModelProto;

use wbumi::deploy::policy_run::{self as run, RunOptions, Schedule};
use wbumi::interface::Tracker;
use wbumi::policy::{
    vendored, LocoPolicyTracker, OnnxPolicy, PolicyError, TrackPolicyTracker, VelocityCommand,
};
use wbumi::sim::SimConfig;

fn fixture() -> serde_json::Value {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/policies/onnxruntime.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn floats(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

#[test]
fn tract_equals_onnxruntime() {
    let f = fixture();
    let loco = vendored::load("loco-ppo").unwrap();
    let dance = vendored::load("dance-ppo").unwrap();
    let mut n = 0;
    for case in f["cases"].as_array().unwrap() {
        let p = match case["policy"].as_str().unwrap() {
            "loco-ppo" => &loco,
            "dance-ppo" => &dance,
            other => panic!("unknown policy {other}"),
        };
        let inputs: Vec<Vec<f32>> = p
            .inputs
            .iter()
            .map(|s| floats(&case["inputs"][&s.name]))
            .collect();
        let refs: Vec<&[f32]> = inputs.iter().map(|v| v.as_slice()).collect();
        let out = p.run(&refs).unwrap();
        for (spec, got) in p.outputs.iter().zip(&out) {
            let want = floats(&case["outputs"][&spec.name]);
            assert_eq!(got.len(), want.len(), "{}", spec.name);
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-5 * b.abs().max(1.0),
                    "{} {}[{i}]: tract {a}, onnxruntime {b}",
                    case["policy"],
                    spec.name
                );
            }
            n += 1;
        }
    }
    // 8 locomotion cases x 1 output, 8 tracking cases x 5 outputs
    assert_eq!(n, 48);
}

fn g1() -> (wbumi::robot::RobotModel, wbumi::robot::ActuatorTable) {
    wbumi::robot::load_g1().unwrap()
}

fn vendored_bytes(file: &str) -> Vec<u8> {
    std::fs::read(vendored::holosoma_dir().join(file)).unwrap()
}

/// The locomotion file with its metadata entry `key` replaced (or removed, for `None`).
fn with_metadata(key: &str, value: Option<&str>) -> Vec<u8> {
    let mut proto = ModelProto::decode(&vendored_bytes("ppo_g1_29dof.onnx")[..]).unwrap();
    proto.metadata_props.retain(|e| e.key != key);
    if let Some(v) = value {
        proto
            .metadata_props
            .push(tract_onnx::pb::StringStringEntryProto {
                key: key.into(),
                value: v.into(),
            });
    }
    proto.encode_to_vec()
}

fn loco_dof_names() -> Vec<String> {
    vendored::load("loco-ppo").unwrap().metadata.dof_names
}

#[test]
fn metadata_mismatches_are_refused_naming_what_differs() {
    let (model, _) = g1();
    let path = Path::new("mutated.onnx");
    // an unknown joint
    let mut names = loco_dof_names();
    names[3] = "left_knee_jiont".into();
    let bytes = with_metadata("dof_names", Some(&serde_json::to_string(&names).unwrap()));
    let p = OnnxPolicy::from_bytes(path, &bytes).unwrap();
    let e = LocoPolicyTracker::new(p, &model)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("mutated.onnx") && e.contains("left_knee_jiont"),
        "{e}"
    );
    // a joint twice (and so one missing)
    let mut names = loco_dof_names();
    names[4] = names[3].clone();
    let bytes = with_metadata("dof_names", Some(&serde_json::to_string(&names).unwrap()));
    let p = OnnxPolicy::from_bytes(path, &bytes).unwrap();
    let e = LocoPolicyTracker::new(p, &model)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("left_knee_joint twice"), "{e}");
    // kp missing; kd of the wrong length; kp not a number
    let e = OnnxPolicy::from_bytes(path, &with_metadata("kp", None)).unwrap_err();
    assert!(
        matches!(&e, PolicyError::Metadata { key, .. } if key == "kp"),
        "{e}"
    );
    let e = OnnxPolicy::from_bytes(path, &with_metadata("kd", Some("[1.0, 2.0]"))).unwrap_err();
    assert!(
        e.to_string()
            .contains("metadata kd: 2 values for 29 dof_names"),
        "{e}"
    );
    let e = OnnxPolicy::from_bytes(path, &with_metadata("kp", Some("{\"a\": 1}"))).unwrap_err();
    assert!(
        e.to_string().contains("metadata kp: not a list of numbers"),
        "{e}"
    );
    // a negative gain
    let mut kp = vec![40.0; 29];
    kp[7] = -1.0;
    let e = OnnxPolicy::from_bytes(
        path,
        &with_metadata("kp", Some(&serde_json::to_string(&kp).unwrap())),
    )
    .unwrap_err();
    assert!(e.to_string().contains("kp: [7] = -1"), "{e}");
}

#[test]
fn a_policy_of_the_other_kind_or_shape_is_refused() {
    let (model, _) = g1();
    let e = LocoPolicyTracker::new(vendored::load("dance-ppo").unwrap(), &model)
        .err()
        .expect("refused");
    assert!(
        e.to_string()
            .contains("tensor actor_obs: the file has no input"),
        "{e}"
    );
    let e = TrackPolicyTracker::new(vendored::load("loco-ppo").unwrap(), &model)
        .err()
        .expect("refused");
    assert!(
        e.to_string().contains("tensor obs: the file has no input"),
        "{e}"
    );
    // the observation input declared one wider than the graph's weights take: refused at
    // load, naming the file (tract cannot type it) or at the tracker (the shape differs)
    let mut proto = ModelProto::decode(&vendored_bytes("ppo_g1_29dof.onnx")[..]).unwrap();
    let graph = proto.graph.as_mut().unwrap();
    let input = graph
        .input
        .iter_mut()
        .find(|i| i.name == "actor_obs")
        .unwrap();
    if let Some(tract_onnx::pb::type_proto::Value::TensorType(t)) =
        input.r#type.as_mut().and_then(|t| t.value.as_mut())
    {
        let dim = &mut t.shape.as_mut().unwrap().dim[1];
        dim.value = Some(tract_onnx::pb::tensor_shape_proto::dimension::Value::DimValue(101));
    }
    let bytes = proto.encode_to_vec();
    let msg = match OnnxPolicy::from_bytes(Path::new("wide.onnx"), &bytes) {
        Err(e) => e.to_string(),
        Ok(p) => LocoPolicyTracker::new(p, &model)
            .err()
            .expect("refused")
            .to_string(),
    };
    assert!(msg.contains("wide.onnx"), "{msg}");
    // not ONNX at all
    let e = OnnxPolicy::from_bytes(Path::new("junk.onnx"), b"not a model").unwrap_err();
    assert!(
        e.to_string().starts_with("junk.onnx: not an ONNX model"),
        "{e}"
    );
}

fn copy_vendored() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("wbumi-vendored-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for f in ["manifest.toml", "ppo_g1_29dof.onnx"] {
        std::fs::copy(vendored::holosoma_dir().join(f), dir.join(f)).unwrap();
    }
    dir
}

#[test]
fn an_altered_or_missing_vendored_file_names_the_expected_hash() {
    let dir = copy_vendored();
    assert!(vendored::load_from(&dir, "loco-ppo").is_ok());
    let manifest = vendored::read_manifest(&dir).unwrap();
    let loco = manifest.file.iter().find(|f| f.name == "loco-ppo").unwrap();
    let mut bytes = std::fs::read(dir.join("ppo_g1_29dof.onnx")).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(dir.join("ppo_g1_29dof.onnx"), &bytes).unwrap();
    let e = vendored::load_from(&dir, "loco-ppo")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("ppo_g1_29dof.onnx") && e.contains(&format!("expected {}", loco.sha256)),
        "{e}"
    );
    // the suite's check (hash only, no parse) refuses it the same way
    let e = vendored::verify_in(&dir, "loco-ppo")
        .unwrap_err()
        .to_string();
    assert!(e.contains(&format!("expected {}", loco.sha256)), "{e}");
    std::fs::remove_file(dir.join("ppo_g1_29dof.onnx")).unwrap();
    for e in [
        vendored::load_from(&dir, "loco-ppo")
            .unwrap_err()
            .to_string(),
        vendored::verify_in(&dir, "loco-ppo")
            .unwrap_err()
            .to_string(),
    ] {
        assert!(
            e.contains("ppo_g1_29dof.onnx")
                && e.contains(&format!("expected sha256 {}", loco.sha256)),
            "{e}"
        );
    }
    let e = vendored::load_from(&dir, "walker").unwrap_err().to_string();
    assert!(e.contains("no vendored policy named \"walker\""), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_tracking_action_scale_is_the_packages() {
    // holosoma_inference 0.1.3, config/config_values/robot.py: G1_29DOF_PER_JOINT_ACTION_SCALE
    let package = [
        0.547546465219,
        0.350661466378,
        0.547546465219,
        0.350661466378,
        0.438577313919,
        0.438577313919,
        0.547546465219,
        0.350661466378,
        0.547546465219,
        0.350661466378,
        0.438577313919,
        0.438577313919,
        0.547546465219,
        0.438577313919,
        0.438577313919,
        0.438577313919,
        0.438577313919,
        0.438577313919,
        0.438577313919,
        0.438577313919,
        0.074500870329,
        0.074500870329,
        0.438577313919,
        0.438577313919,
        0.438577313919,
        0.438577313919,
        0.438577313919,
        0.074500870329,
        0.074500870329,
    ];
    let p = vendored::load("dance-ppo").unwrap();
    assert!(p.metadata.action_scale.is_none());
    let effort: Vec<f64> = p
        .metadata
        .dof_names
        .iter()
        .map(|j| wbumi::policy::holosoma_g1_effort(j).unwrap())
        .collect();
    let scale = wbumi::policy::trackers::track_action_scale(&effort, &p.metadata.kp);
    for (i, (a, b)) in scale.iter().zip(package).enumerate() {
        assert!((a - b).abs() < 1e-9, "joint {i}: {a} vs the package's {b}");
    }
}

#[test]
fn the_dance_file_embeds_its_6574_frame_clip() {
    let (model, _) = g1();
    let t = TrackPolicyTracker::new(vendored::load("dance-ppo").unwrap(), &model).unwrap();
    assert_eq!(t.frames(), 6574);
    // past the end the file holds the last frame
    let last = t.clip_frame(6573).unwrap();
    assert_eq!(t.clip_frame(7000).unwrap(), last);
    assert_ne!(t.clip_frame(6572).unwrap().q, last.q);
    // the start pose puts the torso where the clip says, at a standing height
    let cfg = t.clip_configuration(0).unwrap();
    let torso = model.forward_kinematics(&cfg).poses[model.link_index("torso_link").unwrap()];
    let f0 = t.clip_frame(0).unwrap();
    assert!((torso.translation.vector - f0.ref_pos).norm() < 1e-9);
    assert!(torso.rotation.angle_to(&f0.ref_quat) < 1e-9);
    assert!(
        (0.7..0.85).contains(&cfg.base.translation.vector.z),
        "{}",
        cfg.base
    );
}

#[test]
fn the_locomotion_observation_of_a_standing_robot() {
    // at the default pose, still and upright, at zero command: every term is zero but the
    // gravity (0, 0, -1) and the phase, both feet at pi (sin 0, cos -1)
    let (model, table) = g1();
    let mut t = LocoPolicyTracker::new(vendored::load("loco-ppo").unwrap(), &model).unwrap();
    let sim = wbumi::sim::RobotSim::new(
        &model,
        &table,
        &SimConfig::policy(),
        &run::walk_start(&model),
    )
    .unwrap();
    let o = t.observe(&sim.measure());
    assert_eq!(o.len(), 100);
    for (i, v) in o.iter().enumerate() {
        let want = match i {
            35 | 36 => -1.0, // cos_phase
            97 => -1.0,      // projected gravity z
            _ => 0.0,
        };
        assert!((v - want).abs() < 1e-5, "obs[{i}] = {v}, expected {want}");
    }
    // a command: the phase starts at (0, pi), the command terms carry it
    t.set_command(VelocityCommand {
        vx: 0.5,
        vy: -0.1,
        yaw_rate: 0.2,
    });
    let o = t.observe(&sim.measure());
    assert_eq!(&o[32..35], &[0.2, 0.5, -0.1]);
    assert_eq!(&o[35..37], &[1.0, -1.0]);
    assert_eq!(&o[98..100], &[0.0, (std::f64::consts::PI).sin() as f32]);
}

#[test]
fn the_locomotion_policy_walks_3_s_at_half_a_metre_per_second_in_rapier() {
    let (model, table) = g1();
    let mut t = LocoPolicyTracker::new(vendored::load("loco-ppo").unwrap(), &model).unwrap();
    let schedule = Schedule {
        segment: vec![run::ScheduleSegment {
            at: 0.5,
            vx: 0.5,
            vy: 0.0,
            yaw_rate: 0.0,
        }],
    };
    let opts = RunOptions {
        sim: SimConfig::policy(),
        seconds: 3.0,
        stop_at_fall: true,
    };
    let s = run::walk(&model, &table, &mut t, &schedule, &opts, &mut |_| {}).unwrap();
    assert!(!s.fell, "{s:?}");
    assert!(s.error.is_none(), "{s:?}");
    assert!((s.seconds - 3.0).abs() < 1e-6);
    // 2.5 s at 0.5 m/s asks for 1.25 m; the policy starts from rest
    assert!((0.6..1.6).contains(&s.distance_m), "{s:?}");
    assert!(s.lateral_m.abs() < 0.25, "{s:?}");
    assert!(t.name() == "loco-policy");
}

#[test]
fn the_dance_plays_its_first_5_s_in_rapier() {
    let (model, table) = g1();
    let mut t = TrackPolicyTracker::new(vendored::load("dance-ppo").unwrap(), &model).unwrap();
    let opts = RunOptions {
        sim: SimConfig::policy(),
        seconds: 5.0,
        stop_at_fall: true,
    };
    let s = run::track(&model, &table, &mut t, &opts, &mut |_| {}).unwrap();
    assert!(!s.fell, "{s:?}");
    assert_eq!(t.time_step(), 250);
    assert!(s.joint_error_rad < 0.15, "{s:?}");
}

#[test]
fn loco_policy_follows_the_reference_pelvis_in_its_own_heading_frame() {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use wbumi::policy::follow::{FollowGains, LocoFollowTracker};
    let (model, _) = g1();
    let gains = FollowGains::default();
    let mut t =
        LocoFollowTracker::new(vendored::load("loco-ppo").unwrap(), &model, gains.clone()).unwrap();
    let pose = |x: f64, y: f64, yaw: f64| {
        Isometry3::from_parts(
            Translation3::new(x, y, 0.78),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        )
    };
    // on the reference and never shown the future: stand (zero command)
    let (c, arrived) = t.velocity_command(&pose(1.0, 2.0, 0.3), &pose(1.0, 2.0, 0.3));
    assert_eq!(c, VelocityCommand::default());
    assert!(arrived);
    // 2 cm short: arrived, still standing; 6 cm short of a reference that never walked (a
    // standing task): not arrived, but not stepped to either
    let (c, arrived) = t.velocity_command(&pose(1.02, 2.0, 0.3), &pose(1.0, 2.0, 0.3));
    assert!(arrived && c == VelocityCommand::default(), "{c:?}");
    let (c, arrived) = t.velocity_command(&pose(1.06, 2.0, 0.0), &pose(1.0, 2.0, 0.0));
    assert!(!arrived && c == VelocityCommand::default(), "{c:?}");
    // the reference 0.3 m to the robot's left while the robot faces +y: the world error
    // (-0.3, 0) is to its left, a positive vy of k_position x 0.3
    let (c, _) = t.velocity_command(
        &pose(0.7, 0.0, std::f64::consts::FRAC_PI_2),
        &pose(1.0, 0.0, std::f64::consts::FRAC_PI_2),
    );
    assert!(
        c.vx.abs() < 1e-9 && (c.vy - gains.k_position * 0.3).abs() < 1e-9,
        "{c:?}"
    );
    // a reference walking +x at 0.5 m/s: the feed-forward from the look-ahead
    let walking = |s: f64| wbumi::interface::Reference {
        config: wbumi::robot::Configuration {
            base: pose(0.5 * s, 0.0, 0.0),
            q: vec![0.0; 29],
        },
        qd: vec![0.0; 29],
    };
    t.look_ahead(1.0, &walking);
    let (c, _) = t.velocity_command(&pose(0.5, 0.0, 0.0), &pose(0.5, 0.0, 0.0));
    assert!(
        (c.vx - 0.5).abs() < 1e-9 && c.vy.abs() < 1e-9 && c.yaw_rate.abs() < 1e-9,
        "{c:?}"
    );
    // far behind: clamped at the file's range (+-1 m/s)
    let (c, _) = t.velocity_command(&pose(5.0, 0.0, 0.0), &pose(0.0, 0.0, 0.0));
    assert_eq!(c.vx, 1.0);
    // the walk just ended (the reference stands from now on): 6 cm short, the command (k x
    // 0.06 = 0.06 m/s, below the policy's walking threshold) is raised to the threshold
    let stopped = |_: f64| wbumi::interface::Reference {
        config: wbumi::robot::Configuration {
            base: pose(1.06, 2.0, 0.0),
            q: vec![0.0; 29],
        },
        qd: vec![0.0; 29],
    };
    t.look_ahead(1.02, &stopped);
    let (c, arrived) = t.velocity_command(&pose(1.06, 2.0, 0.0), &pose(1.0, 2.0, 0.0));
    assert!(!arrived, "{c:?}");
    assert!(
        (c.vx - gains.deadband).abs() < 1e-9 && c.vy.abs() < 1e-9,
        "{c:?}"
    );
    // long after it: stood short, as in a standing task
    t.look_ahead(1.02 + gains.arrive_window_s + 0.1, &stopped);
    let (c, _) = t.velocity_command(&pose(1.06, 2.0, 0.0), &pose(1.0, 2.0, 0.0));
    assert_eq!(c, VelocityCommand::default());
    // a walk that sways ±0.15 m sideways once per stride (the horizon): the robot on the
    // sway's centre line is commanded straight ahead, whatever the phase
    let swaying = |s: f64| wbumi::interface::Reference {
        config: wbumi::robot::Configuration {
            base: pose(
                0.2 * s,
                0.15 * (std::f64::consts::TAU * s / gains.horizon_s).sin(),
                0.0,
            ),
            q: vec![0.0; 29],
        },
        qd: vec![0.0; 29],
    };
    for now in [1.0, 1.2, 1.5, 1.9] {
        t.look_ahead(now, &swaying);
        let followed = t.followed().expect("a look-ahead was shown");
        let (c, _) = t.velocity_command(&followed, &pose(0.2 * now, 0.0, 0.0));
        assert!(
            (c.vx - 0.2).abs() < 0.02 && c.vy.abs() < 0.03,
            "at {now} s: {c:?}"
        );
    }
}

#[test]
fn joints_another_controller_drives_are_observed_at_the_policys_targets() {
    let (model, table) = g1();
    let mut t = LocoPolicyTracker::new(vendored::load("loco-ppo").unwrap(), &model).unwrap();
    let left_elbow = model.dof_index("left_elbow_joint").unwrap();
    t.observe_as_commanded(&[left_elbow]);
    let start = run::walk_start(&model);
    let sim = wbumi::sim::RobotSim::new(&model, &table, &SimConfig::policy(), &start).unwrap();
    let m = sim.measure();
    let r = wbumi::interface::Reference {
        config: m.config.clone(),
        qd: m.qd.clone(),
    };
    let _ = t.command(&r, &m);
    let o = t.observe(&m);
    // dof_pos block starts at 37 (policy order = model order for the G1): the elbow shows
    // 0.25 x its last action, not its measured offset from the default pose; its velocity 0
    let shown = o[37 + left_elbow] as f64;
    let action = o[left_elbow] as f64; // the actions term (first block) is the last raw action
                                       // (measured, the elbow sits at the default pose: 0; the policy's target is not)
    assert!(action.abs() > 1e-3, "{action}");
    assert!(
        (shown - 0.25 * action).abs() < 1e-5,
        "shown {shown}, action {action}"
    );
    assert_eq!(o[66 + left_elbow], 0.0);
    // the other joints are measured: the right elbow is at its measured offset
    let right_elbow = model.dof_index("right_elbow_joint").unwrap();
    let measured = (m.config.q[right_elbow] - 0.6) as f32;
    assert!((o[37 + right_elbow] - measured).abs() < 1e-6);
}

/// A standing reference: the configuration `start` with its pelvis moved to `x` (m), facing +x.
fn pelvis_at_x(
    model: &wbumi::robot::RobotModel,
    start: &wbumi::robot::Configuration,
    x: f64,
) -> wbumi::interface::Reference {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    let mut config = start.clone();
    config.base = Isometry3::from_parts(
        Translation3::new(x, 0.0, start.base.translation.z),
        UnitQuaternion::identity(),
    );
    wbumi::interface::Reference {
        config,
        qd: vec![0.0; model.ndof()],
    }
}

#[test]
fn the_hybrid_tracker_blends_its_commands_over_a_switch() {
    use wbumi::control::GravityFeedForward;
    use wbumi::trackers::{make_tracker, TrackerKind};
    let (model, table) = g1();
    let mut t = make_tracker(
        TrackerKind::Hybrid,
        &model,
        &table,
        GravityFeedForward::Stance,
        0.02,
    )
    .unwrap();
    let start = run::walk_start(&model);
    let sim = wbumi::sim::RobotSim::new(&model, &table, &SimConfig::policy(), &start).unwrap();
    let measured = sim.measure();
    // a reference that stands until 1 s, then walks +x at 0.5 m/s
    let at = |s: f64| {
        let x = 0.5 * (s - 1.0).max(0.0);
        pelvis_at_x(&model, &start, x)
    };
    let mut last: Option<Vec<f64>> = None;
    let mut largest_step = 0.0f64;
    let mut stand_q = None;
    let mut walk_q = None;
    for k in 0..150 {
        let now = k as f64 * 0.02;
        t.look_ahead(now, &at);
        let c = t.command(&at(now), &measured);
        if k == 5 {
            stand_q = Some(c.q.clone());
        }
        if k == 149 {
            walk_q = Some(c.q.clone());
        }
        if let Some(prev) = &last {
            for (a, b) in c.q.iter().zip(prev) {
                largest_step = largest_step.max((a - b).abs());
            }
        }
        last = Some(c.q);
    }
    let (s, w) = (stand_q.unwrap(), walk_q.unwrap());
    let gap = s
        .iter()
        .zip(&w)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    // the two trackers' targets differ by far more than any one tick's change: a blend
    // (0.4 s, 20 ticks), not a jump; the policy's own tick-to-tick change is bounded too
    assert!(gap > 0.1, "the trackers' targets should differ: {gap}");
    assert!(
        largest_step < 0.5 * gap,
        "a tick moved a target by {largest_step} rad of a {gap} rad gap"
    );
}

#[test]
fn the_hybrid_tracker_stands_only_once_both_feet_carry_the_robot() {
    use wbumi::control::GravityFeedForward;
    use wbumi::interface::FootContact;
    use wbumi::trackers::{make_tracker, TrackerKind};
    let (model, table) = g1();
    let start = run::walk_start(&model);
    let sim = wbumi::sim::RobotSim::new(&model, &table, &SimConfig::policy(), &start).unwrap();
    // a reference that walks out and back between 0.2 and 1.0 s and stands where the robot
    // is before and after
    let at = |s: f64| {
        let x = if (0.2..1.0).contains(&s) {
            0.3 * (std::f64::consts::PI * (s - 0.2) / 0.8).sin()
        } else {
            0.0
        };
        pelvis_at_x(&model, &start, x)
    };
    let switches = |left_n: f64| {
        let mut t = make_tracker(
            TrackerKind::Hybrid,
            &model,
            &table,
            GravityFeedForward::Stance,
            0.02,
        )
        .unwrap();
        let mut measured = sim.measure();
        measured.feet[0] = FootContact {
            normal_force_n: left_n,
            ..Default::default()
        };
        measured.feet[1] = FootContact {
            normal_force_n: 170.0,
            ..Default::default()
        };
        for k in 0..150 {
            let now = k as f64 * 0.02;
            measured.time = now;
            t.look_ahead(now, &at);
            t.command(&at(now), &measured);
        }
        t.switch_times().unwrap().to_vec()
    };
    // on both feet: walks, then stands again once the reference has stood for a while
    let both = switches(170.0);
    assert_eq!(both.len(), 2, "switches {both:?}");
    assert!(both[1] > 1.0 && both[1] < 2.0, "switches {both:?}");
    // on one foot (mid-stride), it keeps walking until the reference has stood 3 s
    let one = switches(0.0);
    assert_eq!(one.len(), 1, "switches {one:?}");
}
