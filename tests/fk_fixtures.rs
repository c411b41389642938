//! FK regression against fixtures the project computed from its own G1 model
//! (`tests/fixtures/g1_fk.json`). Needs no `../shared`. Regenerate after a deliberate model
//! change with `WBUMI_REGENERATE_FIXTURES=1 cargo test --test fk_fixtures`.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use wbumi::robot::{g1_frames, load_g1, Configuration, RobotModel};

const FRAMES: [&str; 6] = [
    g1_frames::LEFT_HAND,
    g1_frames::RIGHT_HAND,
    g1_frames::LEFT_SOLE,
    g1_frames::RIGHT_SOLE,
    "torso_link",
    "head_link",
];

#[derive(Serialize, Deserialize)]
struct Case {
    /// root x y z qw qx qy qz
    base: [f64; 7],
    q: Vec<f64>,
    /// frame name -> x y z qw qx qy qz
    frames: Vec<(String, [f64; 7])>,
    com: [f64; 3],
}

fn pose7(p: &Isometry3<f64>) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

fn random_config(model: &RobotModel, rng: &mut ChaCha8Rng) -> Configuration {
    let base = Isometry3::from_parts(
        Translation3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(0.3..1.0),
        ),
        UnitQuaternion::from_euler_angles(
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
            rng.random_range(-3.1..3.1),
        ),
    );
    let q = model
        .dof_joints
        .iter()
        .map(|&j| {
            let l = model.joints[j].limits;
            rng.random_range(l.lower..l.upper)
        })
        .collect();
    Configuration { base, q }
}

fn compute(model: &RobotModel, cfg: &Configuration) -> Case {
    let fk = model.forward_kinematics(cfg);
    let com = model.center_of_mass(&fk);
    Case {
        base: pose7(&cfg.base),
        q: cfg.q.clone(),
        frames: FRAMES
            .iter()
            .map(|f| {
                (
                    f.to_string(),
                    pose7(&fk.poses[model.link_index(f).unwrap()]),
                )
            })
            .collect(),
        com: [com.x, com.y, com.z],
    }
}

#[test]
fn g1_fk_matches_committed_fixtures() {
    let (model, _) = load_g1().unwrap();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/g1_fk.json");
    if std::env::var("WBUMI_REGENERATE_FIXTURES").is_ok() {
        let mut rng = ChaCha8Rng::seed_from_u64(2026);
        let cases: Vec<Case> = (0..20)
            .map(|_| compute(&model, &random_config(&model, &mut rng)))
            .collect();
        std::fs::write(&path, serde_json::to_string_pretty(&cases).unwrap()).unwrap();
    }
    let cases: Vec<Case> = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(cases.len(), 20);
    for (i, case) in cases.iter().enumerate() {
        let b = case.base;
        let cfg = Configuration {
            base: Isometry3::from_parts(
                Translation3::new(b[0], b[1], b[2]),
                UnitQuaternion::from_quaternion(Quaternion::new(b[3], b[4], b[5], b[6])),
            ),
            q: case.q.clone(),
        };
        let got = compute(&model, &cfg);
        for ((name, want), (_, have)) in case.frames.iter().zip(&got.frames) {
            let dp = Vector3::new(want[0] - have[0], want[1] - have[1], want[2] - have[2]).norm();
            let qa = UnitQuaternion::from_quaternion(Quaternion::new(
                want[3], want[4], want[5], want[6],
            ));
            let qb = UnitQuaternion::from_quaternion(Quaternion::new(
                have[3], have[4], have[5], have[6],
            ));
            assert!(dp < 1e-9, "case {i} {name}: position off by {dp} m");
            assert!(qa.angle_to(&qb) < 1e-9, "case {i} {name}: rotation off");
        }
        let dc = Vector3::from(case.com) - Vector3::from(got.com);
        assert!(dc.norm() < 1e-9, "case {i}: CoM off by {}", dc.norm());
    }
}
