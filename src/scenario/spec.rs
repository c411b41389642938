//! The scenario file schema (serde) and its validation.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::ScenarioError;

/// A scripted task.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name (`shelf_pnp`); the file stem by convention.
    pub name: String,
    /// One paragraph on what the robot must do.
    #[serde(default)]
    pub description: String,
    /// Simulated duration of a rollout (s).
    pub duration_s: f64,
    /// The DP stand-in's settings.
    #[serde(default)]
    pub planner: PlannerSpec,
    /// Per-rollout initial-state noise.
    #[serde(default)]
    pub initial: InitialSpec,
    /// The support schedule (fixed double support, or a walk).
    #[serde(default)]
    pub support: SupportSpec,
    /// Scene objects.
    #[serde(default)]
    pub objects: Vec<ObjectSpec>,
    /// EE keyframes of both hands.
    #[serde(default)]
    pub keyframes: Vec<KeyframeSpec>,
    /// Gripper events.
    #[serde(default)]
    pub gripper: Vec<GripperEventSpec>,
    /// Task success criteria (all must hold; the robot must also stay upright throughout).
    #[serde(default)]
    pub success: Vec<SuccessSpec>,
    /// A whole-body clip the scenario derives from (path relative to the scenario file):
    /// the robot starts in its first frame (lowered onto the ground), the EE script is its
    /// hands' FK unless keyframes or an EE trajectory are given, and the `replay` variant
    /// executes the clip itself.
    pub motion: Option<MotionSpec>,
    /// An EE trajectory file instead of keyframes (path relative to the scenario file):
    /// CSV with the header `t,hand,x,y,z,qx,qy,qz,qw` (hand `left`/`right`, world frame,
    /// metres, quaternion xyzw), times increasing per hand; linear between samples.
    pub ee_trajectory: Option<String>,
    /// Perturbations of every rollout (pushes, latency spikes, friction, masses, sensor
    /// noise, dropped ticks); none by default.
    #[serde(default)]
    pub perturbations: super::Perturbations,
    /// The file it was read from (set on load).
    #[serde(skip)]
    pub file: PathBuf,
    /// The clip of `motion`, loaded and resampled to 30 Hz on load.
    #[serde(skip)]
    pub loaded_motion: Option<std::sync::Arc<crate::motion::Motion>>,
    /// The samples of `ee_trajectory`, per hand, loaded on load.
    #[serde(skip)]
    pub ee_samples: Option<[Vec<(f64, nalgebra::Isometry3<f64>)>; 2]>,
}

/// A motion clip reference.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MotionSpec {
    /// The clip (G1 CSV, BONES-SEED CSV or npz), relative to the scenario file.
    pub file: String,
    /// Frame rate for formats that do not store it.
    pub fps: Option<f64>,
}

/// The stand-in for the diffusion policy: it observes the hands at `rate_hz`, predicts
/// `horizon` actions at `rate_hz` relative to the observed hand pose (from the scripted
/// trajectory, with noise growing over the horizon), and its chunk becomes available
/// `latency_s` after the observation. Targets are anchored `T_target = T_obs T_rel`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerSpec {
    /// Observation / action rate (Hz); paper: 10.
    pub rate_hz: f64,
    /// Actions per chunk; paper: 40.
    pub horizon: usize,
    /// Inference latency (s); paper: 0.064.
    pub latency_s: f64,
    /// Position noise std (m) of the first and of the last action of a chunk (linear in between).
    pub noise_position_m: [f64; 2],
    /// Rotation noise std (deg) of the first and last action.
    pub noise_rotation_deg: [f64; 2],
}

impl Default for PlannerSpec {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            horizon: 40,
            latency_s: 0.064,
            noise_position_m: [0.002, 0.02],
            noise_rotation_deg: [0.5, 3.0],
        }
    }
}

/// Initial-state noise, drawn per rollout.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct InitialSpec {
    /// Std of a Gaussian offset added to every joint of the standing pose (rad).
    pub joint_noise_rad: f64,
}

/// Which support schedule the IK reference uses (and what a walking scenario needs).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SupportSpec {
    /// `double` (feet planted where they start) or `walk`.
    pub kind: String,
    /// Walk: forward distance in the start heading frame (m).
    pub dx_m: f64,
    /// Walk: sideways distance (m).
    pub dy_m: f64,
    /// Walk: total turn (deg).
    pub dyaw_deg: f64,
    /// Walk: when the first step starts (s).
    pub start_s: f64,
    /// Walk: double-support time before each step (s).
    pub shift_s: f64,
    /// Walk: swing time of each step (s).
    pub swing_s: f64,
}

impl Default for SupportSpec {
    fn default() -> Self {
        Self {
            kind: "double".into(),
            dx_m: 0.0,
            dy_m: 0.0,
            dyaw_deg: 0.0,
            start_s: 0.0,
            shift_s: 0.6,
            swing_s: 0.5,
        }
    }
}

/// How an object moves.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum BodyKind {
    /// Fixed in the world (shelf boards, table tops, cabinet, basket walls).
    Fixed,
    /// Free rigid body (bottle, ball).
    Dynamic,
    /// A drawer: a dynamic body on a damped prismatic joint to `slide.parent`.
    Drawer,
}

/// A scene object: a primitive shape.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Unique name.
    pub name: String,
    /// `box`, `cylinder` (axis z) or `sphere`.
    pub shape: String,
    /// Box: full sizes x, y, z (m).
    pub size: Option<[f64; 3]>,
    /// Cylinder and sphere: radius (m).
    pub radius: Option<f64>,
    /// Cylinder: height (m).
    pub height: Option<f64>,
    /// Centre position (m).
    pub position: [f64; 3],
    /// Rotation about z (deg).
    #[serde(default)]
    pub yaw_deg: f64,
    /// How it moves.
    pub body: BodyKind,
    /// Mass of a dynamic body or drawer (kg).
    pub mass_kg: Option<f64>,
    /// Coulomb friction.
    #[serde(default = "default_friction")]
    pub friction: f64,
    /// A drawer's slide.
    pub slide: Option<SlideSpec>,
    /// RGBA colour for viewers.
    #[serde(default = "default_color")]
    pub color: [f32; 4],
}

fn default_friction() -> f64 {
    0.8
}

fn default_color() -> [f32; 4] {
    [0.6, 0.55, 0.5, 1.0]
}

/// A drawer's prismatic slide: the drawer moves along `axis` (world) from its closed
/// position `position` out to `travel_m`; it starts `open_m` out.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SlideSpec {
    /// The fixed object it slides in.
    pub parent: String,
    /// Opening direction (world, normalized on load).
    pub axis: [f64; 3],
    /// Full travel (m).
    pub travel_m: f64,
    /// Initial opening (m).
    pub open_m: f64,
    /// Viscous damping of the slide (N·s/m).
    #[serde(default = "default_damping")]
    pub damping_n_s_m: f64,
}

fn default_damping() -> f64 {
    20.0
}

/// Which hand.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Hand {
    /// Left.
    Left,
    /// Right.
    Right,
}

impl Hand {
    /// 0 for left, 1 for right.
    pub fn index(self) -> usize {
        match self {
            Hand::Left => 0,
            Hand::Right => 1,
        }
    }
}

/// One keyframe of one hand's EE trajectory (world). Between keyframes the pose moves with a
/// minimum-jerk profile; before the first keyframe it starts from the hand's initial pose.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct KeyframeSpec {
    /// Which hand.
    pub hand: Hand,
    /// Time the pose is reached (s).
    pub t: f64,
    /// EE position (m); omitted: the previous keyframe's (or initial) position.
    pub position: Option<[f64; 3]>,
    /// EE orientation as roll, pitch, yaw about world axes (deg); omitted: the previous
    /// keyframe's (or initial) orientation.
    pub rpy_deg: Option<[f64; 3]>,
    /// Relative rotation applied to the previous orientation, roll-pitch-yaw (deg).
    pub rotate_deg: Option<[f64; 3]>,
}

/// Close or open.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperAction {
    /// Close: attach the nearest dynamic object within `grasp_radius_m` (a fixed joint).
    Close,
    /// Open: release what the hand holds (it keeps its velocity).
    Open,
}

/// A gripper event.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GripperEventSpec {
    /// Time (s).
    pub t: f64,
    /// Which hand.
    pub hand: Hand,
    /// What it does.
    pub action: GripperAction,
    /// Largest distance (m) from the EE point to an object's surface that closing attaches.
    #[serde(default = "default_grasp_radius")]
    pub grasp_radius_m: f64,
}

fn default_grasp_radius() -> f64 {
    0.05
}

/// One success criterion, checked at the end of the rollout.
#[derive(Debug, Clone, Deserialize, PartialEq, serde::Serialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum SuccessSpec {
    /// A drawer is within `tolerance_m` of closed.
    DrawerClosed {
        /// The drawer.
        object: String,
        /// Largest remaining opening (m).
        tolerance_m: f64,
    },
    /// An object's centre lies in an axis-aligned box, tilted at most `max_tilt_deg`, and is
    /// not held by a hand.
    ObjectInRegion {
        /// The object.
        object: String,
        /// Box corner (m).
        min: [f64; 3],
        /// Opposite corner (m).
        max: [f64; 3],
        /// Largest tilt of the object's z axis (deg); omitted: any.
        max_tilt_deg: Option<f64>,
    },
}

impl Scenario {
    /// Parses and validates a scenario from TOML text (`file` names it in errors).
    pub fn from_toml_str(text: &str, file: &Path) -> Result<Self, ScenarioError> {
        let mut s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            file: file.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        s.file = file.to_path_buf();
        s.validate()?;
        s.load_files()?;
        Ok(s)
    }

    /// Resolves a path of the scenario relative to its file.
    pub fn resolve(&self, rel: &str) -> PathBuf {
        let p = Path::new(rel);
        if p.is_absolute() {
            return p.to_path_buf();
        }
        self.file
            .parent()
            .map_or_else(|| p.to_path_buf(), |d| d.join(p))
    }

    fn load_files(&mut self) -> Result<(), ScenarioError> {
        if let Some(m) = &self.motion {
            let path = self.resolve(&m.file);
            let clip = crate::motion::read_motion(&path, m.fps)
                .and_then(|c| c.resample(crate::generator::FPS))
                .map_err(|e| self.invalid("motion.file", e.to_string()))?;
            if clip.duration() + 1e-9 < self.duration_s.min(1.0) {
                return Err(self.invalid("motion.file", "the clip is shorter than 1 s"));
            }
            self.loaded_motion = Some(std::sync::Arc::new(clip));
        }
        if let Some(rel) = &self.ee_trajectory {
            let path = self.resolve(rel);
            self.ee_samples = Some(read_ee_trajectory(&path)?);
        }
        Ok(())
    }

    fn invalid(&self, field: impl Into<String>, message: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            file: self.file.clone(),
            field: field.into(),
            message: message.into(),
        }
    }

    /// Index of an object by name.
    pub fn object_index(&self, name: &str) -> Option<usize> {
        self.objects.iter().position(|o| o.name == name)
    }

    /// Checks every field; the first problem is returned, naming the field.
    pub fn validate(&mut self) -> Result<(), ScenarioError> {
        self.check_timing_planner_support()?;
        self.check_objects()?;
        for o in &mut self.objects {
            if let Some(s) = &mut o.slide {
                let n = (s.axis[0].powi(2) + s.axis[1].powi(2) + s.axis[2].powi(2)).sqrt();
                s.axis = s.axis.map(|v| v / n);
            }
        }
        self.check_script()?;
        self.check_success()?;
        self.perturbations
            .check(self.duration_s)
            .map_err(|(field, message)| self.invalid(field, message))
    }

    /// The name its rollouts' seeds derive from: a perturbed copy (`name~perturbation`, made
    /// by a suite) shares its scenario's seeds, so perturbations meet the same rollouts.
    pub fn seed_name(&self) -> &str {
        self.name.split('~').next().unwrap_or(&self.name)
    }

    /// The name, duration, EE planner, initial noise and support schedule.
    fn check_timing_planner_support(&self) -> Result<(), ScenarioError> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if self.name.trim().is_empty() {
            return Err(self.invalid("name", "must not be empty"));
        }
        if !(self.duration_s > 0.0 && self.duration_s <= 600.0) {
            return Err(self.invalid(
                "duration_s",
                format!("must be in (0, 600] s, got {}", self.duration_s),
            ));
        }
        let p = &self.planner;
        if !(p.rate_hz > 0.0 && p.rate_hz <= 100.0) {
            return Err(self.invalid(
                "planner.rate_hz",
                format!("must be in (0, 100], got {}", p.rate_hz),
            ));
        }
        if p.horizon == 0 {
            return Err(self.invalid("planner.horizon", "must be at least 1"));
        }
        if !(p.latency_s >= 0.0 && p.latency_s < 1.0) {
            return Err(self.invalid(
                "planner.latency_s",
                format!("must be in [0, 1) s, got {}", p.latency_s),
            ));
        }
        if !(finite(&p.noise_position_m) && p.noise_position_m.iter().all(|v| *v >= 0.0)) {
            return Err(self.invalid(
                "planner.noise_position_m",
                "must be two non-negative numbers",
            ));
        }
        if !(finite(&p.noise_rotation_deg) && p.noise_rotation_deg.iter().all(|v| *v >= 0.0)) {
            return Err(self.invalid(
                "planner.noise_rotation_deg",
                "must be two non-negative numbers",
            ));
        }
        if !(self.initial.joint_noise_rad >= 0.0 && self.initial.joint_noise_rad < 0.5) {
            return Err(self.invalid("initial.joint_noise_rad", "must be in [0, 0.5) rad"));
        }
        let sp = &self.support;
        match sp.kind.as_str() {
            "double" => {}
            "walk" => {
                if !finite(&[sp.dx_m, sp.dy_m, sp.dyaw_deg, sp.start_s]) || sp.start_s < 0.0 {
                    return Err(self.invalid(
                        "support",
                        "walk needs finite dx_m, dy_m, dyaw_deg and start_s >= 0",
                    ));
                }
                if !(sp.shift_s > 0.05 && sp.swing_s > 0.1) {
                    return Err(self.invalid(
                        "support.swing_s",
                        "walk needs shift_s > 0.05 s and swing_s > 0.1 s",
                    ));
                }
            }
            other => {
                return Err(self.invalid(
                    "support.kind",
                    format!("\"{other}\" is not one of: double, walk"),
                ))
            }
        }
        Ok(())
    }

    /// The scene objects: unique names, shapes, bodies, drawers' slides.
    fn check_objects(&self) -> Result<(), ScenarioError> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        let mut names = std::collections::HashSet::new();
        for (i, o) in self.objects.iter().enumerate() {
            let f = |k: &str| format!("objects[{i}].{k}");
            if o.name.is_empty() || !names.insert(o.name.clone()) {
                return Err(
                    self.invalid(f("name"), format!("\"{}\" is empty or used twice", o.name))
                );
            }
            if !finite(&o.position) || !o.yaw_deg.is_finite() {
                return Err(self.invalid(f("position"), "must be finite"));
            }
            let pos = |v: Option<f64>| v.is_some_and(|x| x.is_finite() && x > 0.0);
            match o.shape.as_str() {
                "box" => {
                    if !o
                        .size
                        .is_some_and(|s| s.iter().all(|x| x.is_finite() && *x > 0.0))
                    {
                        return Err(self.invalid(f("size"), "a box needs size = [x, y, z] > 0 (m)"));
                    }
                }
                "cylinder" => {
                    if !pos(o.radius) || !pos(o.height) {
                        return Err(self.invalid(
                            f("radius"),
                            "a cylinder needs radius > 0 and height > 0 (m)",
                        ));
                    }
                }
                "sphere" => {
                    if !pos(o.radius) {
                        return Err(self.invalid(f("radius"), "a sphere needs radius > 0 (m)"));
                    }
                }
                other => {
                    return Err(self.invalid(
                        f("shape"),
                        format!("\"{other}\" is not one of: box, cylinder, sphere"),
                    ))
                }
            }
            if !(o.friction >= 0.0 && o.friction.is_finite()) {
                return Err(self.invalid(f("friction"), "must be >= 0"));
            }
            match o.body {
                BodyKind::Fixed => {}
                BodyKind::Dynamic | BodyKind::Drawer => {
                    if !pos(o.mass_kg) {
                        return Err(self
                            .invalid(f("mass_kg"), "a dynamic body or drawer needs mass_kg > 0"));
                    }
                }
            }
            match (o.body, &o.slide) {
                (BodyKind::Drawer, None) => {
                    return Err(self.invalid(f("slide"), "a drawer needs a slide"))
                }
                (BodyKind::Drawer, Some(s)) => {
                    let parent_ok = self.objects[..i].iter().any(|p| {
                        p.name == s.parent && p.body == BodyKind::Fixed && p.yaw_deg == o.yaw_deg
                    });
                    if !parent_ok {
                        return Err(self.invalid(
                            f("slide.parent"),
                            format!("\"{}\" must name a fixed object listed before the drawer, with the drawer's yaw_deg", s.parent),
                        ));
                    }
                    let n = (s.axis[0].powi(2) + s.axis[1].powi(2) + s.axis[2].powi(2)).sqrt();
                    if !(n.is_finite() && n > 1e-9) {
                        return Err(self.invalid(f("slide.axis"), "must be a non-zero vector"));
                    }
                    if !(s.travel_m > 0.0 && s.open_m >= 0.0 && s.open_m <= s.travel_m) {
                        return Err(self.invalid(
                            f("slide.open_m"),
                            "needs travel_m > 0 and 0 <= open_m <= travel_m",
                        ));
                    }
                    if !(s.damping_n_s_m >= 0.0 && s.damping_n_s_m.is_finite()) {
                        return Err(self.invalid(f("slide.damping_n_s_m"), "must be >= 0"));
                    }
                }
                (_, Some(_)) => return Err(self.invalid(f("slide"), "only a drawer has a slide")),
                (_, None) => {}
            }
        }
        Ok(())
    }

    /// The EE script (keyframes or trajectory, the clip's rate) and the gripper events.
    fn check_script(&self) -> Result<(), ScenarioError> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if self.ee_trajectory.is_some() && !self.keyframes.is_empty() {
            return Err(self.invalid(
                "ee_trajectory",
                "give keyframes or an ee_trajectory, not both",
            ));
        }
        if let Some(m) = &self.motion {
            if m.fps.is_some_and(|f| !(f > 0.0 && f <= 1000.0)) {
                return Err(self.invalid("motion.fps", "must be in (0, 1000]"));
            }
        }
        let mut last_t = [0.0f64; 2];
        for (i, k) in self.keyframes.iter().enumerate() {
            let f = |x: &str| format!("keyframes[{i}].{x}");
            let h = k.hand.index();
            if !(k.t.is_finite() && k.t > last_t[h] && k.t <= self.duration_s) {
                return Err(self.invalid(
                    f("t"),
                    format!(
                        "{} must increase per hand, be > 0 and <= duration_s ({})",
                        k.t, self.duration_s
                    ),
                ));
            }
            last_t[h] = k.t;
            if k.position.is_some_and(|p| !finite(&p)) {
                return Err(self.invalid(f("position"), "must be finite"));
            }
            if k.rpy_deg.is_some() && k.rotate_deg.is_some() {
                return Err(self.invalid(f("rotate_deg"), "give rpy_deg or rotate_deg, not both"));
            }
            if k.rpy_deg.or(k.rotate_deg).is_some_and(|p| !finite(&p)) {
                return Err(self.invalid(f("rpy_deg"), "must be finite"));
            }
        }
        let mut closed = [false; 2];
        let mut last_g = [f64::NEG_INFINITY; 2];
        for (i, g) in self.gripper.iter().enumerate() {
            let h = g.hand.index();
            if !(g.t.is_finite() && g.t >= 0.0 && g.t <= self.duration_s && g.t > last_g[h]) {
                return Err(self.invalid(
                    format!("gripper[{i}].t"),
                    "must be in [0, duration_s] and increase per hand",
                ));
            }
            last_g[h] = g.t;
            if !(g.grasp_radius_m > 0.0 && g.grasp_radius_m < 0.5) {
                return Err(self.invalid(
                    format!("gripper[{i}].grasp_radius_m"),
                    "must be in (0, 0.5) m",
                ));
            }
            let want_closed = g.action == GripperAction::Close;
            if closed[h] == want_closed {
                return Err(self.invalid(
                    format!("gripper[{i}].action"),
                    format!(
                        "the {:?} hand is already {}",
                        g.hand,
                        if want_closed { "closed" } else { "open" }
                    ),
                ));
            }
            closed[h] = want_closed;
        }
        Ok(())
    }

    /// The success criteria: each names an object of the right kind, with ordered bounds.
    fn check_success(&self) -> Result<(), ScenarioError> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        for (i, s) in self.success.iter().enumerate() {
            let (obj, ok) = match s {
                SuccessSpec::DrawerClosed {
                    object,
                    tolerance_m,
                } => (
                    object,
                    self.objects
                        .iter()
                        .any(|o| &o.name == object && o.body == BodyKind::Drawer)
                        && *tolerance_m > 0.0,
                ),
                SuccessSpec::ObjectInRegion {
                    object,
                    min,
                    max,
                    max_tilt_deg,
                } => (
                    object,
                    self.objects
                        .iter()
                        .any(|o| &o.name == object && o.body == BodyKind::Dynamic)
                        && finite(min)
                        && finite(max)
                        && (0..3).all(|a| min[a] < max[a])
                        && max_tilt_deg.is_none_or(|v| v > 0.0),
                ),
            };
            if !ok {
                return Err(self.invalid(
                    format!("success[{i}]"),
                    format!("object \"{obj}\" must exist with the right body kind, and the bounds must be ordered"),
                ));
            }
        }
        Ok(())
    }
}

/// Reads an EE trajectory CSV (`t,hand,x,y,z,qx,qy,qz,qw`); errors name the file and line.
pub fn read_ee_trajectory(
    path: &Path,
) -> Result<[Vec<(f64, nalgebra::Isometry3<f64>)>; 2], ScenarioError> {
    let text = crate::files::read_text(path).map_err(|source| ScenarioError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    let bad = |line: usize, message: String| ScenarioError::Invalid {
        file: path.to_path_buf(),
        field: format!("line {line}"),
        message,
    };
    let mut lines = text.lines().enumerate();
    let header = lines.next().map(|(_, l)| l.trim()).unwrap_or("");
    if header.replace(' ', "") != "t,hand,x,y,z,qx,qy,qz,qw" {
        return Err(bad(
            1,
            format!("header must be t,hand,x,y,z,qx,qy,qz,qw, got \"{header}\""),
        ));
    }
    let mut out: [Vec<(f64, nalgebra::Isometry3<f64>)>; 2] = [Vec::new(), Vec::new()];
    for (i, line) in lines {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let cols: Vec<&str> = line.split(',').map(str::trim).collect();
        if cols.len() != 9 {
            return Err(bad(
                line_no,
                format!("expected 9 columns, got {}", cols.len()),
            ));
        }
        let hand = match cols[1] {
            "left" => 0,
            "right" => 1,
            other => {
                return Err(bad(
                    line_no,
                    format!("hand \"{other}\" is not left or right"),
                ))
            }
        };
        let mut v = [0.0; 8];
        for (k, idx) in [0usize, 2, 3, 4, 5, 6, 7, 8].iter().enumerate() {
            v[k] = cols[*idx]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    bad(
                        line_no,
                        format!(
                            "column {}: \"{}\" is not a finite number",
                            idx + 1,
                            cols[*idx]
                        ),
                    )
                })?;
        }
        let q = nalgebra::Quaternion::new(v[7], v[4], v[5], v[6]);
        if (q.norm() - 1.0).abs() > 1e-3 {
            return Err(bad(
                line_no,
                format!("quaternion norm {:.4} is not 1", q.norm()),
            ));
        }
        if out[hand].last().is_some_and(|(t, _)| v[0] <= *t) {
            return Err(bad(line_no, "times must increase per hand".into()));
        }
        out[hand].push((
            v[0],
            nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::new(v[1], v[2], v[3]),
                nalgebra::UnitQuaternion::from_quaternion(q),
            ),
        ));
    }
    if out.iter().any(|h| h.is_empty()) {
        return Err(bad(1, "both hands need at least one sample".into()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
name = "t"
duration_s = 2.0
[[objects]]
name = "board"
shape = "box"
size = [0.3, 0.5, 0.02]
position = [0.5, 0.0, 0.6]
body = "fixed"
[[objects]]
name = "bottle"
shape = "cylinder"
radius = 0.03
height = 0.18
position = [0.5, 0.0, 0.7]
body = "dynamic"
mass_kg = 0.3
[[keyframes]]
hand = "right"
t = 1.0
position = [0.3, -0.2, 0.8]
[[gripper]]
t = 1.0
hand = "right"
action = "close"
[[success]]
kind = "object_in_region"
object = "bottle"
min = [0.3, -0.3, 0.6]
max = [0.7, 0.3, 0.9]
"#;

    fn err(text: &str) -> String {
        Scenario::from_toml_str(text, Path::new("s.toml"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn an_ee_trajectory_file_loads_and_bad_lines_are_named() {
        let dir = std::env::temp_dir().join(format!("wbumi-eetraj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = "t,hand,x,y,z,qx,qy,qz,qw\n0.0,left,0.1,0.2,0.7,0,0,0,1\n1.0,left,0.3,0.2,0.8,0,0,0,1\n0.5,right,0.1,-0.2,0.7,0,0,0,1\n";
        std::fs::write(dir.join("ee.csv"), good).unwrap();
        let text = "name = \"t\"\nduration_s = 2.0\nee_trajectory = \"ee.csv\"\n";
        let s = Scenario::from_toml_str(text, &dir.join("s.toml")).unwrap();
        let e = s.ee_samples.as_ref().unwrap();
        assert_eq!((e[0].len(), e[1].len()), (2, 1));
        std::fs::write(
            dir.join("ee.csv"),
            good.replace("0.3,0.2,0.8", "0.3,nan,0.8"),
        )
        .unwrap();
        let err = Scenario::from_toml_str(text, &dir.join("s.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("ee.csv") && err.contains("line 3") && err.contains("column 4"),
            "{err}"
        );
        std::fs::write(dir.join("ee.csv"), good.replace("1.0,left", "0.0,left")).unwrap();
        let err = Scenario::from_toml_str(text, &dir.join("s.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("increase"), "{err}");
        let err =
            Scenario::from_toml_str(&text.replace("ee.csv", "missing.csv"), &dir.join("s.toml"))
                .unwrap_err()
                .to_string();
        assert!(err.contains("missing.csv"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_minimal_scenario_loads() {
        let s = Scenario::from_toml_str(MINIMAL, Path::new("s.toml")).unwrap();
        assert_eq!(s.objects.len(), 2);
        assert_eq!(s.planner, PlannerSpec::default());
        assert_eq!(s.support.kind, "double");
    }

    #[test]
    fn errors_name_the_file_and_the_field() {
        let e = err(&MINIMAL.replace("size = [0.3, 0.5, 0.02]", "size = [0.3, -0.5, 0.02]"));
        assert!(e.contains("s.toml") && e.contains("objects[0].size"), "{e}");
        let e = err(&MINIMAL.replace("mass_kg = 0.3", ""));
        assert!(e.contains("objects[1].mass_kg"), "{e}");
        let e = err(&MINIMAL.replace("t = 1.0\nposition", "t = 3.0\nposition"));
        assert!(e.contains("keyframes[0].t"), "{e}");
        let e = err(&MINIMAL.replace("shape = \"box\"", "shape = \"cone\""));
        assert!(e.contains("objects[0].shape") && e.contains("cone"), "{e}");
        let e = err(&MINIMAL.replace("object = \"bottle\"", "object = \"cup\""));
        assert!(e.contains("success[0]"), "{e}");
        // unknown fields and wrong types are refused by the schema, with the line
        let e = err(&MINIMAL.replace("body = \"fixed\"", "body = \"fixed\"\ncolour = 3"));
        assert!(e.contains("s.toml") && e.contains("colour"), "{e}");
        let e = err(&MINIMAL.replace("duration_s = 2.0", "duration_s = \"long\""));
        assert!(e.contains("duration_s"), "{e}");
        // a second close of the same hand
        let e = err(&format!(
            "{MINIMAL}\n[[gripper]]\nt = 1.5\nhand = \"right\"\naction = \"close\"\n"
        ));
        assert!(e.contains("gripper[1].action"), "{e}");
    }
}
