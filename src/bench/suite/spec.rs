//! The suite file: which scenarios, variants and trackers run, how many rollouts, and the
//! regression tolerances; validated before any rollout runs.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::deploy::Variant;
use crate::sim::PhysicsPreset;
use crate::trackers::TrackerKind;

/// Errors of the suite.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    /// A suite or results file could not be read or written.
    #[error("{file}: {message}")]
    File {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A suite field is invalid.
    #[error("{file}: {field}: {message}")]
    Invalid {
        /// The file.
        file: PathBuf,
        /// The field.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A scenario of the suite failed to load.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
}

/// A suite file (`scenarios/suites/<name>.toml`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SuiteSpec {
    /// Suite name (the results folder).
    pub name: String,
    /// Scenario names or files.
    pub scenarios: Vec<String>,
    /// Variant names: built-in ones ([`Variant::AVAILABLE`]) or declared in `[[variant]]`.
    pub variants: Vec<String>,
    /// Variants declared by the file (`[[variant]]` tables): a built-in variant with fields
    /// changed, e.g. another generator checkpoint.
    #[serde(default, rename = "variant", skip_serializing_if = "Vec::is_empty")]
    pub declared_variants: Vec<VariantSpec>,
    /// Rollouts per scenario, variant and tracker.
    pub rollouts: usize,
    /// Suite seed.
    #[serde(default)]
    pub seed: u64,
    /// Physics preset.
    #[serde(default = "default_physics")]
    pub physics: PhysicsPreset,
    /// The trackers that execute every scenario × variant (cells are scenario × variant ×
    /// tracker); empty in a file that names one `tracker` instead (see [`SuiteSpec::find`]).
    #[serde(default, deserialize_with = "non_empty_trackers")]
    pub trackers: Vec<TrackerKind>,
    /// One tracker (the older spelling of `trackers = [...]`): read, folded into
    /// `trackers`, never written.
    #[serde(default, skip_serializing)]
    pub tracker: Option<TrackerKind>,
    /// Gains of the balance tracker (a `[balance_gains]` table of
    /// [`crate::control::BalanceGains`] fields; the ones it leaves out keep their defaults);
    /// none: the defaults. Only with a tracker that uses them (`balance`, `tsid`, `hybrid`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub balance_gains: Option<crate::control::BalanceGains>,
    /// Regression tolerances for `wbumi compare` and the CI gate.
    #[serde(default)]
    pub tolerance: Tolerance,
    /// The generator's replan latency in the loop: the paper's figure, simulated (the
    /// default, deterministic), or each call's measured wall time on this machine.
    #[serde(default, skip_serializing_if = "Latency::is_paper")]
    pub latency: Latency,
    /// Perturbations every scenario runs under (`[[perturbation]]` tables): each makes a
    /// copy `<scenario>~<name>` of every scenario with its fields overlaid on the scenario's
    /// `[perturbations]`; none: the scenarios as they are.
    #[serde(
        default,
        rename = "perturbation",
        skip_serializing_if = "Vec::is_empty"
    )]
    pub perturbations: Vec<PerturbationCase>,
}

/// A perturbation of a suite (`[[perturbation]]`), applied to every scenario; `family` and
/// `magnitude` place it in a sweep (the REPORT finds, per tracker, the first magnitude of
/// each family at which fewer than 90 % of the rollouts stay upright).
///
/// ```toml
/// [[perturbation]]
/// name = "push-100"
/// family = "push force (N)"
/// magnitude = 100
/// with = { push = { force_n = [100, 100], duration_s = [0.15, 0.15] } }
/// ```
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PerturbationCase {
    /// Its name (the scenario copies are `<scenario>~<name>`).
    pub name: String,
    /// The sweep it belongs to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub family: Option<String>,
    /// Its magnitude in the sweep.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub magnitude: Option<f64>,
    /// The perturbations (a scenario's `[perturbations]` fields; none: the nominal case).
    #[serde(default)]
    pub with: crate::scenario::Perturbations,
}

/// A variant declared in a suite file: the built-in variant `base` with the fields given
/// changed.
///
/// ```toml
/// [[variant]]
/// name = "wbumi-long"
/// base = "wbumi"
/// checkpoint = "models/generator/long"   # relative to the working directory
/// ```
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct VariantSpec {
    /// Its name in `variants` and the reports (not a built-in name).
    pub name: String,
    /// The built-in variant it starts from.
    pub base: String,
    /// Column label (default: the name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// Generator checkpoint folder, or a velocity-field ONNX file (`.onnx`, the interface of
    /// [`crate::generator::wbumi::onnx`]) (learned bases only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<PathBuf>,
    /// Measured-state feedback into the generator history.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub feedback: Option<bool>,
    /// The measured root position and yaw in that feedback too (`false`: the paper's mask,
    /// joints and base tilt only); learned bases with feedback only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub feedback_root: Option<bool>,
    /// Whether the generator sees the EE look-ahead (learned bases only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub look_ahead: Option<bool>,
    /// Simulated generator latency (s), in [0, 1].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency_s: Option<f64>,
    /// Frames over which a new generation is blended in, 1 to 32.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blend_frames: Option<usize>,
}

impl VariantSpec {
    /// The variant it declares; the error is (field, what is wrong).
    fn resolve(&self) -> Result<Variant, (&'static str, String)> {
        use crate::deploy::ReferenceSource;
        if self.name.trim().is_empty() {
            return Err(("name", "must not be empty".into()));
        }
        if Variant::AVAILABLE.contains(&self.name.as_str()) {
            return Err((
                "name",
                format!(
                    "\"{}\" is a built-in variant; declare a new name",
                    self.name
                ),
            ));
        }
        let mut v = Variant::named(&self.base).map_err(|e| ("base", e.to_string()))?;
        v.name = self.name.clone();
        v.label = self.label.clone().unwrap_or_else(|| self.name.clone());
        let learned = matches!(v.source, ReferenceSource::Wbumi { .. });
        if let Some(dir) = &self.checkpoint {
            if !learned {
                return Err((
                    "checkpoint",
                    format!("\"{}\" runs no learned generator", self.base),
                ));
            }
            let onnx = dir.extension().is_some_and(|e| e == "onnx");
            if onnx && !dir.is_file() {
                return Err((
                    "checkpoint",
                    format!("{}: no such velocity-field ONNX file", dir.display()),
                ));
            }
            if !onnx && !dir.join("config.json").is_file() {
                return Err((
                    "checkpoint",
                    format!(
                        "{} holds no generator checkpoint (config.json)",
                        dir.display()
                    ),
                ));
            }
            v.checkpoint = Some(dir.clone());
        }
        if let Some(look_ahead) = self.look_ahead {
            match &mut v.source {
                ReferenceSource::Wbumi { look_ahead: l } => *l = look_ahead,
                _ => return Err(("look_ahead", format!("\"{}\" has no look-ahead", self.base))),
            }
        }
        if let Some(feedback) = self.feedback {
            v.feedback = feedback;
            v.feedback_root &= feedback;
        }
        if let Some(root) = self.feedback_root {
            if root && !(learned && v.feedback) {
                return Err((
                    "feedback_root",
                    format!("\"{}\" feeds no measured state back", self.name),
                ));
            }
            v.feedback_root = root;
        }
        if let Some(latency) = self.latency_s {
            if !(0.0..=1.0).contains(&latency) {
                return Err(("latency_s", format!("must be in [0, 1] s, got {latency}")));
            }
            v.latency_s = Some(latency);
        }
        if let Some(blend) = self.blend_frames {
            if !(1..=crate::generator::PRIMITIVE).contains(&blend) {
                return Err(("blend_frames", format!("must be in 1..=32, got {blend}")));
            }
            v.blend_frames = blend;
        }
        Ok(v)
    }
}

/// `trackers`, refused when the file writes it empty (absent is fine: see `tracker`).
fn non_empty_trackers<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Vec<TrackerKind>, D::Error> {
    let trackers = Vec::<TrackerKind>::deserialize(d)?;
    if trackers.is_empty() {
        return Err(serde::de::Error::custom(
            "trackers: must name at least one tracker",
        ));
    }
    Ok(trackers)
}

fn default_physics() -> PhysicsPreset {
    PhysicsPreset::Fast
}

/// When a cell counts as regressed against a baseline: a metric mean grows by more than
/// `max(absolute, relative · |baseline|)` in its unit, or a success rate drops by more than
/// `success_drop` (absolute).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Tolerance {
    /// Relative growth allowed.
    pub relative: f64,
    /// Absolute growth allowed (metric units: cm, cm/s, deg).
    pub absolute: f64,
    /// Success-rate drop allowed.
    pub success_drop: f64,
    /// A change is flagged only beyond this many standard errors of the difference, as
    /// the two cells' own spread estimates it (metrics: each cell's std / √n; success:
    /// each rate's √(p (1 − p) / n)); 0: the fixed tolerances alone.
    pub noise_z: f64,
}

impl Default for Tolerance {
    fn default() -> Self {
        Self {
            relative: 0.10,
            absolute: 0.05,
            success_drop: 0.2,
            noise_z: 3.0,
        }
    }
}

/// The replan latency a suite runs its generator variants with.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Latency {
    /// The paper's figure (104 ms on an RTX 4090), simulated: deterministic.
    #[default]
    Paper,
    /// Each call's measured wall time: the loop as this machine would run it; not
    /// reproducible bit for bit.
    Measured,
}

impl Latency {
    /// Whether this is the default.
    pub fn is_paper(&self) -> bool {
        *self == Self::Paper
    }
}

/// The folder of the shipped suites.
pub fn suite_dir() -> PathBuf {
    crate::scenario::scenario_dir().join("suites")
}

impl SuiteSpec {
    /// The file [`Self::find`] reads for `name_or_path`.
    pub fn file_of(name_or_path: &str) -> PathBuf {
        let p = Path::new(name_or_path);
        if p.extension().is_some_and(|e| e == "toml") {
            p.to_path_buf()
        } else {
            suite_dir().join(format!("{name_or_path}.toml"))
        }
    }

    /// Loads a suite by name (`scenarios/suites/<name>.toml`) or path.
    pub fn find(name_or_path: &str) -> Result<Self, SuiteError> {
        let file = Self::file_of(name_or_path);
        let text = crate::files::read_text(&file).map_err(|e| SuiteError::File {
            file: file.clone(),
            message: e.to_string(),
        })?;
        let mut spec: SuiteSpec = toml::from_str(&text).map_err(|e| SuiteError::File {
            file: file.clone(),
            message: e.to_string().trim_end().to_string(),
        })?;
        spec.fold_tracker(&file)?;
        spec.validate(&file)?;
        Ok(spec)
    }

    /// Folds the one-tracker spelling (`tracker = "pd"`) into `trackers`; neither set: `pd`.
    /// Both set is an error naming `file`.
    pub fn fold_tracker(&mut self, file: &Path) -> Result<(), SuiteError> {
        match (self.tracker.take(), self.trackers.is_empty()) {
            (Some(t), true) => self.trackers = vec![t],
            (None, true) => self.trackers = vec![TrackerKind::Pd],
            (None, false) => {}
            (Some(_), false) => {
                return Err(SuiteError::Invalid {
                    file: file.to_path_buf(),
                    field: "tracker".into(),
                    message: "set together with `trackers`; name them all in `trackers`".into(),
                })
            }
        }
        Ok(())
    }

    /// Checks the suite's fields (at least one rollout, scenario and tracker, known variants
    /// and physics preset, no tracker twice, the policy files of the learned trackers present
    /// and unaltered, balance gains that fit a tracker); errors name `file`, the field and the
    /// value.
    pub fn validate(&self, file: &Path) -> Result<(), SuiteError> {
        let bad = |field: &str, message: String| SuiteError::Invalid {
            file: file.to_path_buf(),
            field: field.into(),
            message,
        };
        if self.rollouts == 0 {
            return Err(bad("rollouts", "must be at least 1".into()));
        }
        if self.scenarios.is_empty() {
            return Err(bad("scenarios", "must name at least one scenario".into()));
        }
        for (i, d) in self.declared_variants.iter().enumerate() {
            if self.declared_variants[..i].iter().any(|o| o.name == d.name) {
                return Err(bad(
                    &format!("variant[{i}].name"),
                    format!("\"{}\" declared twice", d.name),
                ));
            }
            d.resolve()
                .map_err(|(field, message)| bad(&format!("variant[{i}].{field}"), message))?;
        }
        for (i, v) in self.variants.iter().enumerate() {
            self.variant(v)
                .map_err(|e| bad(&format!("variants[{i}]"), e))?;
        }
        if self.trackers.is_empty() {
            return Err(bad("trackers", "must name at least one tracker".into()));
        }
        for (i, t) in self.trackers.iter().enumerate() {
            let field = format!("trackers[{i}]");
            if self.trackers[..i].contains(t) {
                return Err(bad(&field, format!("\"{}\" named twice", t.name())));
            }
            for policy in t.policy_files() {
                crate::policy::vendored::verify(policy).map_err(|e| {
                    bad(
                        &field,
                        format!("\"{}\" needs the policy file {policy:?}: {e}", t.name()),
                    )
                })?;
            }
        }
        for (i, p) in self.perturbations.iter().enumerate() {
            let field = |f: &str| format!("perturbation[{i}].{f}");
            if p.name.trim().is_empty() || p.name.contains('~') {
                return Err(bad(
                    &field("name"),
                    format!("must be non-empty and without '~', got {:?}", p.name),
                ));
            }
            if self.perturbations[..i].iter().any(|o| o.name == p.name) {
                return Err(bad(
                    &field("name"),
                    format!("\"{}\" declared twice", p.name),
                ));
            }
            if p.family.is_some() != p.magnitude.is_some_and(f64::is_finite) {
                return Err(bad(
                    &field("magnitude"),
                    "a sweep point needs both family and a finite magnitude".into(),
                ));
            }
            p.with.check(600.0).map_err(|(f, message)| {
                bad(&field(&f.replace("perturbations.", "with.")), message)
            })?;
        }
        self.check_balance_gains()
            .map_err(|(field, message)| bad(&field, message))
    }

    /// The variant `name` as this suite runs it: declared in the file or built in, its
    /// latency each call's wall time under `latency = "measured"`.
    pub fn variant(&self, name: &str) -> Result<Variant, String> {
        let mut v = match self.declared_variants.iter().find(|d| d.name == name) {
            Some(d) => d
                .resolve()
                .map_err(|(field, message)| format!("{field}: {message}"))?,
            None => Variant::named(name).map_err(|e| {
                let declared: Vec<&str> = self
                    .declared_variants
                    .iter()
                    .map(|d| d.name.as_str())
                    .collect();
                if declared.is_empty() {
                    e.to_string()
                } else {
                    format!("{e}; declared: {}", declared.join(", "))
                }
            })?,
        };
        if self.latency == Latency::Measured
            && v.latency_s == Some(crate::deploy::PAPER_GENERATOR_LATENCY_S)
        {
            v.latency_s = None;
        }
        Ok(v)
    }

    /// Whether the suite's balance gains fit its tracker and are valid
    /// ([`crate::control::BalanceGains::check`]); the error is (field, what is wrong).
    pub fn check_balance_gains(&self) -> Result<(), (String, String)> {
        let Some(g) = &self.balance_gains else {
            return Ok(());
        };
        if !self.trackers.iter().any(|t| t.uses_balance_gains()) {
            let names: Vec<&str> = self.trackers.iter().map(|t| t.name()).collect();
            return Err((
                "balance_gains".into(),
                format!(
                    "set, but no tracker uses them (trackers {names:?}; they apply to `balance`, `tsid` and `hybrid`)"
                ),
            ));
        }
        g.check()
            .map_err(|(field, message)| (format!("balance_gains.{field}"), message))
    }
}

/// The seed of rollout `index` of `scenario` in a suite seeded `suite_seed`. It does not
/// depend on the variant, so every method meets the same planner noise and initial state in
/// rollout `index` (paired comparisons).
pub fn rollout_seed(suite_seed: u64, scenario: &str, index: usize) -> u64 {
    // FNV-1a over the name, then splitmix64 of the mix
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in scenario.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    let mut z = h
        ^ suite_seed.wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ (index as u64).wrapping_mul(0xd1b5_4a32_d192_ed03);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_physics_preset_is_refused_with_the_known_ones() {
        let text = "name = \"x\"\nscenarios = [\"drawer_close\"]\nvariants = [\"ik\"]\n\
                    rollouts = 1\nphysics = \"turbo\"\n";
        let e = toml::from_str::<SuiteSpec>(text).unwrap_err().to_string();
        assert!(
            e.contains("physics") && e.contains("turbo") && e.contains("accurate"),
            "{e}"
        );
        let ok = text.replace("turbo", "default");
        let spec: SuiteSpec = toml::from_str(&ok).unwrap();
        assert_eq!(spec.physics, PhysicsPreset::Accurate);
    }

    #[test]
    fn seeds_differ_per_scenario_and_index_not_per_variant() {
        let a = rollout_seed(0, "shelf_pnp", 0);
        assert_ne!(a, rollout_seed(0, "shelf_pnp", 1));
        assert_ne!(a, rollout_seed(0, "drawer_close", 0));
        assert_ne!(a, rollout_seed(1, "shelf_pnp", 0));
        assert_eq!(a, rollout_seed(0, "shelf_pnp", 0));
    }

    #[test]
    fn the_root_is_fed_back_by_default_and_the_papers_mask_can_be_declared() {
        let named = |n: &str| Variant::named(n).unwrap();
        assert!(named("wbumi").feedback_root && named("wbumi-no-lookahead").feedback_root);
        assert!(!named("wbumi-no-feedback").feedback_root && !named("ik").feedback_root);
        let declared = |feedback, feedback_root| {
            VariantSpec {
                name: "x".into(),
                base: "wbumi".into(),
                label: None,
                checkpoint: None,
                feedback,
                feedback_root,
                look_ahead: None,
                latency_s: None,
                blend_frames: None,
            }
            .resolve()
            .unwrap()
        };
        let paper = declared(None, Some(false));
        assert!(paper.feedback && !paper.feedback_root);
        let off = declared(Some(false), None);
        assert!(!off.feedback && !off.feedback_root);
    }
}
