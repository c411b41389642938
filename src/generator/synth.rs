//! The motion synthesizer: labelled G1 whole-body motion from the IK running randomized,
//! manipulation-centric programs (reaches from the floor to overhead, pick-and-place, carry
//! while walking, side steps and turns, fast toss-like swings, weight shifts, idle).
//!
//! A program is hand keyframes in the *support frame* (midpoint of the soles, their mean
//! heading; it moves with the feet when the program walks), minimum-jerk timing between
//! keyframes, a support schedule, and optionally a CoM path. The IK (2 iterations per 30 Hz
//! frame) turns it into motion: feet planted in stance, CoM over the support, joint position
//! and velocity limits respected. Everything is deterministic by seed: clip `i` draws from a
//! ChaCha8 stream seeded with `(seed, i)`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::ik_reference::pelvis_facing;
use super::support::{min_jerk, SupportSchedule};
use super::{GeneratorError, FPS};
use crate::ik::{IkSolver, IkTargets, IkWeights, SoleTarget};
use crate::motion::npy::{NpyArray, NpyData};
use crate::motion::{npz, Motion, MotionError};
use crate::robot::{
    g1_frames, standing::standing_configuration, ActuatorTable, RobotModel, G1_DOF, G1_JOINT_NAMES,
};

/// The action categories the synthesizer produces.
pub const CATEGORIES: [&str; 10] = [
    "reach",
    "two_hand_reach",
    "low_reach",
    "pick_place",
    "carry_walk",
    "carry_side_step",
    "carry_turn",
    "toss_swing",
    "weight_shift",
    "idle",
];

/// How deep a synthesized reach may squat: the pelvis stays above this height (m).
pub const MIN_PELVIS_HEIGHT_M: f64 = 0.45;

/// How far synthesized motion keeps the ankles inside their limits (rad).
pub const ANKLE_MARGIN_RAD: f64 = 0.08;

/// IK iterations per 30 Hz frame.
pub const ITERATIONS: usize = 3;

/// The synthesizer IK's default pelvis orientation weight (against the CoM's 10). With the
/// pelvis height held, as walks hold it, the IK rolls the pelvis to put the CoM over the
/// stance foot: walks roll it 0.28-0.34 rad at this weight, at most 0.12 at 10 (a real
/// human walk, the holosoma box carry's, rolls it up to 0.12).
pub const DEFAULT_PELVIS_ORIENTATION_WEIGHT: f64 = 0.1;

/// Errors of the synthesizer.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// The IK failed.
    #[error(transparent)]
    Generator(#[from] GeneratorError),
    /// Writing a clip failed.
    #[error(transparent)]
    Motion(#[from] MotionError),
    /// A bad option.
    #[error("synth option {field}: {message}")]
    Option {
        /// The option.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// A hand keyframe: time (s) and the pose of each hand in the support frame (`None`: keep
/// the previous keyframe's).
#[derive(Debug, Clone)]
struct Key {
    t: f64,
    hands: [Option<Isometry3<f64>>; 2],
}

/// One randomized program.
struct Program {
    keys: Vec<Key>,
    support: SupportSchedule,
    com: Option<Vec<(f64, Vector2<f64>)>>,
    /// Hold the pelvis at its rest height (walking) instead of letting reaches squat.
    hold_height: bool,
    duration: f64,
}

/// The support frame at time `t`: midpoint of the sole targets, their mean heading.
fn support_frame(s: &SupportSchedule, t: f64) -> Isometry3<f64> {
    let soles = s.sole_targets(t);
    let mut mid = Vector3::zeros();
    for x in soles {
        if let SoleTarget::Stance(p) | SoleTarget::Swing(p) = x {
            mid += p.translation.vector;
        }
    }
    mid *= 0.5;
    mid.z = 0.0;
    Isometry3::from_parts(Translation3::from(mid), pelvis_facing(&soles, 0.0))
}

fn blend(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(a.translation.vector.lerp(&b.translation.vector, s)),
        a.rotation.slerp(&b.rotation, s),
    )
}

/// Hand poses (support frame) at time `t` from keyframes, minimum jerk between them.
fn hands_at(keys: &[Key], rest: [Isometry3<f64>; 2], t: f64) -> [Isometry3<f64>; 2] {
    let mut out = rest;
    for side in 0..2 {
        // the keyframes that set this hand
        let mut prev: (f64, Isometry3<f64>) = (0.0, rest[side]);
        let mut next: Option<(f64, Isometry3<f64>)> = None;
        for k in keys {
            if let Some(p) = k.hands[side] {
                if k.t <= t {
                    prev = (k.t, p);
                } else {
                    next = Some((k.t, p));
                    break;
                }
            }
        }
        out[side] = match next {
            Some((tn, pn)) if tn > prev.0 => {
                blend(&prev.1, &pn, min_jerk((t - prev.0) / (tn - prev.0)))
            }
            _ => prev.1,
        };
    }
    out
}

fn hand_at(rest: &Isometry3<f64>, p: Vector3<f64>, pitch: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(p),
        UnitQuaternion::from_euler_angles(0.0, pitch, 0.0) * rest.rotation,
    )
}

/// What a program's keys are drawn around: the hands' rest poses, the soles, the side of a
/// one-hand program (and its sign in y), the speed factor of its motions.
#[derive(Clone, Copy)]
struct Frame {
    rest: [Isometry3<f64>; 2],
    soles: [Isometry3<f64>; 2],
    side: usize,
    sgn: f64,
    speed: f64,
}

/// One hand's reaches (low ones with the hand pitched down), each held, then back to rest.
fn reach_keys(
    f: &Frame,
    category: &str,
    keys: &mut Vec<Key>,
    mut t: f64,
    rng: &mut ChaCha8Rng,
) -> f64 {
    let Frame {
        rest,
        side,
        sgn,
        speed,
        ..
    } = *f;
    let dur = |base: f64| base / speed;
    let (zlo, zhi) = if category == "low_reach" {
        (0.15, 0.4)
    } else {
        (0.45, 1.45)
    };
    for _ in 0..rng.random_range(1..=3) {
        let p = Vector3::new(
            rng.random_range(0.25..0.5),
            sgn * rng.random_range(0.05..0.35),
            rng.random_range(zlo..zhi),
        );
        let pitch = if p.z < 0.5 {
            rng.random_range(0.4..1.0)
        } else {
            rng.random_range(-0.3..0.3)
        };
        t += dur(rng.random_range(0.8..1.5));
        let mut h = [None, None];
        h[side] = Some(hand_at(&rest[side], p, pitch));
        keys.push(Key { t, hands: h });
        t += rng.random_range(0.2..0.8);
        keys.push(Key { t, hands: h });
    }
    t += dur(rng.random_range(0.8..1.5));
    let mut h = [None, None];
    h[side] = Some(rest[side]);
    keys.push(Key { t, hands: h });
    t
}

/// Both hands' reaches around a centre, each held, then back to rest.
fn two_hand_reach_keys(f: &Frame, keys: &mut Vec<Key>, mut t: f64, rng: &mut ChaCha8Rng) -> f64 {
    let Frame { rest, speed, .. } = *f;
    let dur = |base: f64| base / speed;
    for _ in 0..rng.random_range(1..=2) {
        let c = Vector3::new(
            rng.random_range(0.3..0.5),
            rng.random_range(-0.1..0.1),
            rng.random_range(0.35..1.3),
        );
        let half = rng.random_range(0.12..0.22);
        let pitch = if c.z < 0.5 { 0.6 } else { 0.0 };
        t += dur(rng.random_range(1.0..1.6));
        let h = [
            Some(hand_at(&rest[0], c + Vector3::new(0.0, half, 0.0), pitch)),
            Some(hand_at(&rest[1], c - Vector3::new(0.0, half, 0.0), pitch)),
        ];
        keys.push(Key { t, hands: h });
        t += rng.random_range(0.3..0.8);
        keys.push(Key { t, hands: h });
    }
    t += dur(1.2);
    keys.push(Key {
        t,
        hands: [Some(rest[0]), Some(rest[1])],
    });
    t
}

/// A pick low and a place higher with one hand, each held for the grasp, then rest.
fn pick_place_keys(f: &Frame, keys: &mut Vec<Key>, mut t: f64, rng: &mut ChaCha8Rng) -> f64 {
    let Frame {
        rest,
        side,
        sgn,
        speed,
        ..
    } = *f;
    let dur = |base: f64| base / speed;
    let a = Vector3::new(
        rng.random_range(0.3..0.45),
        sgn * rng.random_range(0.1..0.3),
        rng.random_range(0.2..0.7),
    );
    let b = Vector3::new(
        rng.random_range(0.3..0.5),
        sgn * rng.random_range(-0.05..0.35),
        rng.random_range(0.6..1.3),
    );
    for (p, pitch) in [(a, 0.6), (b, 0.0)] {
        let mut h = [None, None];
        h[side] = Some(hand_at(&rest[side], p, pitch));
        t += dur(rng.random_range(0.9..1.5));
        keys.push(Key { t, hands: h });
        t += rng.random_range(0.3..0.6); // grasp / release
        keys.push(Key { t, hands: h });
    }
    t += dur(1.2);
    let mut h = [None, None];
    h[side] = Some(rest[side]);
    keys.push(Key { t, hands: h });
    t
}

/// Both hands carrying while the feet walk, side-step or turn: the keys and the walk.
fn carry_keys(
    f: &Frame,
    category: &str,
    keys: &mut Vec<Key>,
    mut t: f64,
    rng: &mut ChaCha8Rng,
) -> (f64, SupportSchedule) {
    let Frame {
        rest,
        soles,
        sgn,
        speed,
        ..
    } = *f;
    let dur = |base: f64| base / speed;
    let c = Vector3::new(
        rng.random_range(0.3..0.4),
        0.0,
        rng.random_range(0.75..0.95),
    );
    let half = rng.random_range(0.14..0.2);
    let carry = [
        Some(hand_at(&rest[0], c + Vector3::new(0.0, half, 0.0), 0.0)),
        Some(hand_at(&rest[1], c - Vector3::new(0.0, half, 0.0), 0.0)),
    ];
    t += dur(1.2);
    keys.push(Key { t, hands: carry });
    let (dx, dy, dyaw, steps) = match category {
        "carry_walk" => (
            rng.random_range(0.5..1.5),
            0.0,
            0.0,
            rng.random_range(4..=7),
        ),
        "carry_side_step" => (
            0.0,
            sgn * rng.random_range(0.15..0.45),
            0.0,
            rng.random_range(2..=4),
        ),
        _ => (
            0.0,
            0.0,
            sgn * rng.random_range(0.6..1.6),
            rng.random_range(3..=5),
        ),
    };
    // Quasi-static walking: the CoM moves ~12 cm onto the stance foot in double
    // support, and a 7 cm wide foot can decelerate it by at most ω²·3.5 cm ≈ 0.4 m/s²,
    // so a min-jerk transfer needs about 1.2 s or more to be executable in physics.
    let shift = rng.random_range(1.3..1.8);
    let swing = rng.random_range(0.5..0.7);
    let mut walk = SupportSchedule::walk(soles, dx, dy, dyaw, steps, shift, swing);
    for s in &mut walk.steps {
        s.lift_s += t;
        s.land_s += t;
    }
    t = walk.end_s() + 0.6;
    keys.push(Key { t, hands: carry });
    t += dur(1.2);
    keys.push(Key {
        t,
        hands: [Some(rest[0]), Some(rest[1])],
    });
    (t, walk)
}

/// One hand swung back, then fast forward and up to a release, then rest.
fn toss_swing_keys(f: &Frame, keys: &mut Vec<Key>, mut t: f64, rng: &mut ChaCha8Rng) -> f64 {
    let Frame {
        rest,
        side,
        sgn,
        speed,
        ..
    } = *f;
    let dur = |base: f64| base / speed;
    let back = Vector3::new(
        rng.random_range(0.0..0.15),
        sgn * rng.random_range(0.15..0.3),
        rng.random_range(0.45..0.7),
    );
    let release = Vector3::new(
        rng.random_range(0.35..0.5),
        sgn * rng.random_range(0.05..0.25),
        rng.random_range(1.0..1.4),
    );
    let mut h = [None, None];
    h[side] = Some(hand_at(&rest[side], back, 0.3));
    t += dur(1.0);
    keys.push(Key { t, hands: h });
    t += rng.random_range(0.2..0.4);
    keys.push(Key { t, hands: h });
    h[side] = Some(hand_at(&rest[side], release, -0.3));
    t += rng.random_range(0.3..0.5); // the fast swing
    keys.push(Key { t, hands: h });
    t += rng.random_range(0.2..0.5);
    keys.push(Key { t, hands: h });
    h[side] = Some(rest[side]);
    t += dur(1.2);
    keys.push(Key { t, hands: h });
    t
}

/// The CoM path of weight shifts towards a foot and back, feet planted.
fn weight_shift_path(
    f: &Frame,
    mut t: f64,
    rng: &mut ChaCha8Rng,
) -> (f64, Vec<(f64, Vector2<f64>)>) {
    let Frame { soles, .. } = *f;
    let mid = (soles[0].translation.vector + soles[1].translation.vector).xy() * 0.5;
    let mut path = vec![(0.0, mid)];
    for _ in 0..rng.random_range(1..=3) {
        let foot = if rng.random_bool(0.5) { 0 } else { 1 };
        let towards = soles[foot].translation.vector.xy();
        let k = rng.random_range(0.4..0.8);
        // slow enough to be executable (see the walking programs)
        t += rng.random_range(1.3..2.0);
        path.push((t, mid.lerp(&towards, k)));
        t += rng.random_range(0.2..0.8);
        path.push((t, mid.lerp(&towards, k)));
    }
    t += rng.random_range(1.3..2.0);
    path.push((t, mid));
    (t, path)
}

/// Idle: a few centimetres of sway of both hands.
fn idle_keys(f: &Frame, keys: &mut Vec<Key>, mut t: f64, rng: &mut ChaCha8Rng) -> f64 {
    let Frame { rest, .. } = *f;
    for _ in 0..rng.random_range(2..=4) {
        t += rng.random_range(0.8..1.6);
        let mut h = [None, None];
        for (s, slot) in h.iter_mut().enumerate() {
            let d = Vector3::new(
                rng.random_range(-0.04..0.04),
                rng.random_range(-0.03..0.03),
                rng.random_range(-0.04..0.04),
            );
            *slot = Some(Isometry3::from_parts(
                Translation3::from(rest[s].translation.vector + d),
                rest[s].rotation,
            ));
        }
        keys.push(Key { t, hands: h });
    }
    t += 1.0;
    keys.push(Key {
        t,
        hands: [Some(rest[0]), Some(rest[1])],
    });
    t
}

/// Draws one program of `category`.
fn program(
    category: &'static str,
    rest: [Isometry3<f64>; 2],
    soles: [Isometry3<f64>; 2],
    rng: &mut ChaCha8Rng,
) -> Program {
    let speed: f64 = rng.random_range(0.7..1.4);
    let mut keys = Vec::new();
    let mut support = SupportSchedule::double_support(soles);
    let mut com = None;
    let side = if rng.random_bool(0.5) { 0 } else { 1 };
    let sgn = if side == 0 { 1.0 } else { -1.0 };
    let mut t = rng.random_range(0.2..0.6);
    let f = Frame {
        rest,
        soles,
        side,
        sgn,
        speed,
    };
    match category {
        "reach" | "low_reach" => t = reach_keys(&f, category, &mut keys, t, rng),
        "two_hand_reach" => t = two_hand_reach_keys(&f, &mut keys, t, rng),
        "pick_place" => t = pick_place_keys(&f, &mut keys, t, rng),
        "carry_walk" | "carry_side_step" | "carry_turn" => {
            (t, support) = carry_keys(&f, category, &mut keys, t, rng);
        }
        "toss_swing" => t = toss_swing_keys(&f, &mut keys, t, rng),
        "weight_shift" => {
            let (end, path) = weight_shift_path(&f, t, rng);
            t = end;
            com = Some(path);
        }
        _ => t = idle_keys(&f, &mut keys, t, rng),
    }
    let hold_height = !support.steps.is_empty();
    Program {
        keys,
        support,
        com,
        hold_height,
        duration: t + 0.3,
    }
}

fn com_at(path: &[(f64, Vector2<f64>)], t: f64) -> Vector2<f64> {
    for w in path.windows(2) {
        if t < w[1].0 {
            let s = if w[1].0 > w[0].0 {
                (t - w[0].0) / (w[1].0 - w[0].0)
            } else {
                1.0
            };
            return w[0].1.lerp(&w[1].1, min_jerk(s));
        }
    }
    path.last().map(|p| p.1).unwrap_or_else(Vector2::zeros)
}

/// The synthesizer's settings.
#[derive(Debug, Clone)]
pub struct SynthOptions {
    /// Hours of motion to produce.
    pub hours: f64,
    /// Seed.
    pub seed: u64,
}

/// What a run produced.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SynthReport {
    /// Clips written.
    pub clips: usize,
    /// Frames written (30 Hz).
    pub frames: usize,
    /// Seconds of motion.
    pub motion_s: f64,
    /// Wall time (s).
    pub wall_s: f64,
    /// Clips per category.
    pub histogram: BTreeMap<String, usize>,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// A synthesizer bound to a model.
pub struct Synthesizer {
    ik: IkSolver,
    model: RobotModel,
    stand: crate::robot::Configuration,
    rest_local: [Isometry3<f64>; 2],
    soles: [Isometry3<f64>; 2],
    rest_height: f64,
}

impl Synthesizer {
    /// A synthesizer for wbumi's G1 (`model` and its actuator table).
    pub fn new(model: &RobotModel, table: &ActuatorTable) -> Result<Self, SynthError> {
        let mut stand = standing_configuration(model, table);
        // stronger posture regularization than the IK reference: synthesized motion should
        // look natural (bent knees, upright waist) more than it must hit targets to 0.1 mm
        let weights = IkWeights {
            posture: 1e-3,
            smoothness: 0.1,
            pelvis_orientation: DEFAULT_PELVIS_ORIENTATION_WEIGHT,
            ..IkWeights::default()
        };
        let mut ik =
            IkSolver::new(model, stand.q.clone(), weights).map_err(GeneratorError::from)?;
        // keep ankles ANKLE_MARGIN_RAD inside their stops: a foot on an ankle stop has no
        // torque left to balance with once the motion is played in physics
        ik.extra_margin = model
            .dof_joints
            .iter()
            .map(|&j| {
                if model.joints[j].name.contains("ankle") {
                    ANKLE_MARGIN_RAD
                } else {
                    0.0
                }
            })
            .collect();
        let fk = model.forward_kinematics(&stand);
        let soles = ik.sole_links().map(|l| fk.poses[l]);
        let hands = ik.hand_links().map(|l| fk.poses[l]);
        // settle into the IK's own rest (CoM over the centre of the soles) so that clips do
        // not start with a jump
        let rest = IkTargets {
            hands: [Some(hands[0]), Some(hands[1])],
            soles: [SoleTarget::Stance(soles[0]), SoleTarget::Stance(soles[1])],
            pelvis_rotation: Some(stand.base.rotation),
            pelvis_height: None,
            pelvis_min_height: None,
            com_xy: None,
            posture: None,
        };
        for _ in 0..90 {
            stand = ik
                .solve_frame(&stand, 1.0 / FPS, &rest, 2)
                .map_err(GeneratorError::from)?;
        }
        let fk = model.forward_kinematics(&stand);
        let frame = support_frame(&SupportSchedule::double_support(soles), 0.0);
        let rest_local = ik.hand_links().map(|l| frame.inverse() * fk.poses[l]);
        let rest_height = stand.base.translation.vector.z;
        Ok(Self {
            ik,
            model: model.clone(),
            stand,
            rest_local,
            soles,
            rest_height,
        })
    }

    /// Sets the IK's pelvis orientation weight (default
    /// [`DEFAULT_PELVIS_ORIENTATION_WEIGHT`]) for the clips synthesized from now on; it must
    /// be finite and positive. The rest pose every clip starts from was settled in
    /// [`Self::new`] with the default weight and is kept.
    pub fn set_pelvis_orientation_weight(&mut self, weight: f64) -> Result<(), SynthError> {
        if !(weight.is_finite() && weight > 0.0) {
            return Err(SynthError::Option {
                field: "pelvis_orientation_weight",
                message: format!("must be finite and positive, got {weight}"),
            });
        }
        self.ik.weights.pelvis_orientation = weight;
        Ok(())
    }

    /// Synthesizes clip `index` of the stream `seed` (deterministic).
    pub fn clip(&mut self, seed: u64, index: u64) -> Result<Motion, SynthError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(index);
        let category = CATEGORIES[rng.random_range(0..CATEGORIES.len())];
        let p = program(category, self.rest_local, self.soles, &mut rng);
        let n = (p.duration * FPS).ceil() as usize + 1;
        let mut m = Motion::empty_from_file(
            Path::new(&format!("synth_{seed}_{index:05}_{category}")),
            "synth",
            FPS,
        );
        m.category = Some(category.to_string());
        self.ik.reset_warm_start();
        let mut c = self.stand.clone();
        for k in 0..n {
            let t = k as f64 / FPS;
            if k > 0 {
                let frame = support_frame(&p.support, t);
                let local = hands_at(&p.keys, self.rest_local, t);
                let soles = p.support.sole_targets(t);
                let targets = IkTargets {
                    hands: [Some(frame * local[0]), Some(frame * local[1])],
                    soles,
                    pelvis_rotation: Some(pelvis_facing(&soles, 0.0)),
                    pelvis_height: p.hold_height.then_some(self.rest_height),
                    pelvis_min_height: Some(MIN_PELVIS_HEIGHT_M),
                    com_xy: Some(match &p.com {
                        Some(path) => com_at(path, t),
                        None => p.support.com_target(t),
                    }),
                    posture: None,
                };
                c = self
                    .ik
                    .solve_frame(&c, 1.0 / FPS, &targets, ITERATIONS)
                    .map_err(GeneratorError::from)?;
            }
            m.root_pos.push(c.base.translation.vector);
            m.root_quat.push(*c.base.rotation.quaternion());
            let mut q = [0.0; G1_DOF];
            q.copy_from_slice(&c.q);
            m.joint_pos.push(q);
        }
        m.extras.insert(
            "category".into(),
            NpyArray {
                shape: vec![1],
                data: NpyData::Str {
                    width: 32,
                    values: vec![category.to_string()],
                },
            },
        );
        m.extras.insert(
            "joint_names".into(),
            NpyArray {
                shape: vec![G1_DOF as u64],
                data: NpyData::Str {
                    width: 32,
                    values: G1_JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
                },
            },
        );
        m.validate().map_err(SynthError::Motion)?;
        Ok(m)
    }

    /// The model.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// Writes clips to `out` until `opts.hours` of motion exist; `progress(report)` is called
    /// after each clip.
    pub fn run(
        &mut self,
        opts: &SynthOptions,
        out: &Path,
        mut progress: impl FnMut(&SynthReport),
    ) -> Result<SynthReport, SynthError> {
        if !(opts.hours.is_finite() && opts.hours > 0.0) {
            return Err(SynthError::Option {
                field: "hours",
                message: format!("must be positive, got {}", opts.hours),
            });
        }
        let clock = Instant::now();
        let mut report = SynthReport {
            clips: 0,
            frames: 0,
            motion_s: 0.0,
            wall_s: 0.0,
            histogram: BTreeMap::new(),
            files: Vec::new(),
        };
        let mut index = 0u64;
        while report.motion_s < opts.hours * 3600.0 {
            let m = self.clip(opts.seed, index)?;
            let path = out.join(format!("{}.npz", m.name));
            npz::write(&m, &path)?;
            report.clips += 1;
            report.frames += m.len();
            report.motion_s += m.duration();
            *report
                .histogram
                .entry(m.category.clone().unwrap_or_default())
                .or_default() += 1;
            report.files.push(path);
            report.wall_s = clock.elapsed().as_secs_f64();
            progress(&report);
            index += 1;
        }
        Ok(report)
    }
}

/// Foot figures of a clip: largest drift of a planted sole over each stance interval (m).
pub fn max_stance_drift(model: &RobotModel, m: &Motion) -> f64 {
    let soles = [
        model.link_index(g1_frames::LEFT_SOLE),
        model.link_index(g1_frames::RIGHT_SOLE),
    ];
    let mut anchor: [Option<Vector3<f64>>; 2] = [None, None];
    let mut worst: f64 = 0.0;
    let mut prev: [Option<Vector3<f64>>; 2] = [None, None];
    for k in 0..m.len() {
        let fk = model.forward_kinematics(&m.frame(k));
        for s in 0..2 {
            let Some(l) = soles[s] else { continue };
            let p = fk.poses[l].translation.vector;
            // planted: on the ground (below 1 cm) and barely moving (< 1 mm per frame)
            let planted = p.z < 0.01 && prev[s].is_some_and(|q| (p - q).norm() < 1e-3);
            if planted {
                let a = *anchor[s].get_or_insert(p);
                worst = worst.max((p - a).norm());
            } else {
                anchor[s] = None;
            }
            prev[s] = Some(p);
        }
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::load_g1;

    #[test]
    fn clips_are_deterministic_valid_and_planted() {
        let (model, table) = load_g1().unwrap();
        let mut s = Synthesizer::new(&model, &table).unwrap();
        let a = s.clip(7, 3).unwrap();
        let b = s.clip(7, 3).unwrap();
        assert_eq!(a, b, "same seed and index give the same clip");
        let ik = IkSolver::new(&model, vec![0.0; G1_DOF], IkWeights::default()).unwrap();
        let mut seen = std::collections::BTreeSet::new();
        for i in 0..24 {
            let m = s.clip(11, i).unwrap();
            seen.insert(m.category.clone().unwrap());
            for q in &m.joint_pos {
                assert!(
                    ik.within_limits(q, 1e-9),
                    "{}: joint limit violated",
                    m.name
                );
            }
            for w in m.joint_pos.windows(2) {
                for d in 0..G1_DOF {
                    let v = (w[1][d] - w[0][d]).abs() * FPS;
                    let vmax = model.joints[model.dof_joints[d]].limits.velocity;
                    assert!(
                        v <= vmax * (1.0 + 1e-9),
                        "{}: joint {d} at {v} rad/s",
                        m.name
                    );
                }
            }
            let drift = max_stance_drift(&model, &m);
            assert!(drift < 0.002, "{}: stance sole drifted {drift} m", m.name);
        }
        assert!(seen.len() >= 6, "categories drawn: {seen:?}");
    }

    #[test]
    fn the_pelvis_orientation_weight_sets_how_far_walks_roll_the_pelvis() {
        let (model, table) = load_g1().unwrap();
        let max_roll = |weight: Option<f64>| {
            let mut s = Synthesizer::new(&model, &table).unwrap();
            if let Some(w) = weight {
                s.set_pelvis_orientation_weight(w).unwrap();
            }
            // the first walk of stream 5 (as `wbumi data synth --seed 5` draws them)
            let m = (0..40)
                .map(|i| s.clip(5, i).unwrap())
                .find(|m| m.category.as_deref() == Some("carry_walk"))
                .expect("a walk among the first 40 clips");
            (0..m.len())
                .map(|k| m.frame(k).base.rotation.euler_angles().0.abs())
                .fold(0.0, f64::max)
        };
        let rolling = max_roll(None);
        let upright = max_roll(Some(10.0));
        assert!(rolling > 0.2, "default weight: {rolling} rad");
        assert!(upright < 0.15, "weight 10: {upright} rad");
        let mut s = Synthesizer::new(&model, &table).unwrap();
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = s.set_pelvis_orientation_weight(bad).unwrap_err();
            assert!(e.to_string().contains("pelvis_orientation_weight"), "{e}");
        }
    }
}
