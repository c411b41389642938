//! Scenarios: scripted tasks read from `scenarios/*.toml` — the scene objects, the EE
//! trajectories of both hands (timed keyframes, min-jerk between them), gripper events, the
//! support schedule, the DP stand-in's settings and the success criteria.
//!
//! Every file is validated on load; an error names the file and the field
//! (`scenarios/shelf_pnp.toml: objects[2].size: ...`). Coordinates are world coordinates of
//! the robot's start: pelvis above the origin, facing +x, z up, metres and degrees.

mod perturb;
mod spec;
mod trajectory;

use std::path::{Path, PathBuf};

pub use perturb::{EncoderNoise, ImuNoise, Perturbations, PushSpec};
pub use spec::*;
pub use trajectory::{EeScript, HandTrajectory};

/// Errors while reading a scenario.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The TOML does not parse or does not match the schema (the message names the field).
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: PathBuf,
        /// toml's message, with line and column.
        message: String,
    },
    /// A field has a value that cannot be used.
    #[error("{file}: {field}: {message}")]
    Invalid {
        /// The file.
        file: PathBuf,
        /// The field path (`objects[2].size`).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// No scenario of that name in the scenario folder.
    #[error("no scenario \"{name}\" in {dir} (have: {have})")]
    Unknown {
        /// The name asked for.
        name: String,
        /// The folder searched.
        dir: PathBuf,
        /// The names found.
        have: String,
    },
}

/// The folder of the shipped scenarios (`<repo>/scenarios`).
pub fn scenario_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios")
}

/// Reads and validates a scenario file.
pub fn load_scenario(path: &Path) -> Result<Scenario, ScenarioError> {
    let text = crate::files::read_text(path).map_err(|source| ScenarioError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    Scenario::from_toml_str(&text, path)
}

/// Resolves a scenario by name (a file `<dir>/<name>.toml`) or by path.
pub fn find_scenario(name_or_path: &str) -> Result<Scenario, ScenarioError> {
    let p = Path::new(name_or_path);
    if p.extension().is_some_and(|e| e == "toml") || p.exists() {
        return load_scenario(p);
    }
    let dir = scenario_dir();
    let file = dir.join(format!("{name_or_path}.toml"));
    if file.exists() {
        return load_scenario(&file);
    }
    let mut have: Vec<String> = std::fs::read_dir(&dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let p = e.path();
            if p.extension()? != "toml" {
                return None;
            }
            Some(p.file_stem()?.to_string_lossy().into_owned())
        })
        .collect();
    have.sort();
    Err(ScenarioError::Unknown {
        name: name_or_path.to_string(),
        dir,
        have: have.join(", "),
    })
}
