//! The policy files vendored under `models/policies/holosoma/`, found by name and checked
//! against the sha256 in its `manifest.toml` before use.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::{OnnxPolicy, PolicyError};

/// The folder of the vendored holosoma files.
pub fn holosoma_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join("policies")
        .join("holosoma")
}

/// One entry of the manifest.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VendoredFile {
    /// The name wbumi knows it by (`loco-ppo`, `dance-ppo`).
    pub name: String,
    /// The file name beside the manifest.
    pub file: String,
    /// Where it lies in the package's wheel.
    pub wheel_path: String,
    /// Its size.
    pub bytes: u64,
    /// Its sha256 (hex).
    pub sha256: String,
    /// What it is.
    pub what: String,
}

/// The manifest: the package the files come from and the files.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// PyPI package.
    pub package: String,
    /// Its version.
    pub version: String,
    /// The wheel's file name.
    pub wheel: String,
    /// The wheel's sha256.
    pub wheel_sha256: String,
    /// SPDX license of the files.
    pub license: String,
    /// Who holds it.
    pub copyright: String,
    /// The files.
    pub file: Vec<VendoredFile>,
}

/// Reads `dir/manifest.toml`.
pub fn read_manifest(dir: &Path) -> Result<Manifest, PolicyError> {
    let path = dir.join("manifest.toml");
    let text = crate::files::read_text(&path).map_err(|e| PolicyError::Vendored {
        file: path.clone(),
        message: e.to_string(),
    })?;
    toml::from_str(&text).map_err(|e| PolicyError::Vendored {
        file: path,
        message: e.to_string(),
    })
}

/// Hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// Names of the vendored files.
pub fn names() -> Result<Vec<String>, PolicyError> {
    Ok(read_manifest(&holosoma_dir())?
        .file
        .into_iter()
        .map(|f| f.name)
        .collect())
}

/// Checks that the vendored file `name` of the shipped folder is present with the
/// manifest's sha256, without parsing it; returns its path.
pub fn verify(name: &str) -> Result<PathBuf, PolicyError> {
    verify_in(&holosoma_dir(), name)
}

/// [`verify`] in `dir`.
pub fn verify_in(dir: &Path, name: &str) -> Result<PathBuf, PolicyError> {
    let (path, _) = read_verified(dir, name)?;
    Ok(path)
}

/// Loads the vendored file `name` from `dir` after checking its hash: a missing file or one
/// whose sha256 differs from the manifest's is an error naming the file and the expected
/// hash (and how to fetch it again).
pub fn load_from(dir: &Path, name: &str) -> Result<OnnxPolicy, PolicyError> {
    let (path, bytes) = read_verified(dir, name)?;
    OnnxPolicy::from_bytes(&path, &bytes)
}

/// The bytes of the vendored file `name` in `dir`, checked against the manifest's sha256.
fn read_verified(dir: &Path, name: &str) -> Result<(PathBuf, Vec<u8>), PolicyError> {
    let manifest = read_manifest(dir)?;
    let entry = manifest
        .file
        .iter()
        .find(|f| f.name == name)
        .ok_or_else(|| {
            let known: Vec<&str> = manifest.file.iter().map(|f| f.name.as_str()).collect();
            PolicyError::Vendored {
                file: dir.join("manifest.toml"),
                message: format!("no vendored policy named {name:?} (known: {known:?})"),
            }
        })?;
    let path = dir.join(&entry.file);
    let fetch = "python3 models/policies/fetch.py fetches and verifies it";
    let bytes = std::fs::read(&path).map_err(|e| PolicyError::Vendored {
        file: path.clone(),
        message: format!("{e}; expected sha256 {}; {fetch}", entry.sha256),
    })?;
    let got = sha256_hex(&bytes);
    if got != entry.sha256 {
        return Err(PolicyError::Vendored {
            file: path,
            message: format!(
                "sha256 {got}, expected {} ({} {} {}); {fetch}",
                entry.sha256, manifest.package, manifest.version, entry.wheel_path
            ),
        });
    }
    Ok((path, bytes))
}

/// [`load_from`] the shipped folder.
pub fn load(name: &str) -> Result<OnnxPolicy, PolicyError> {
    load_from(&holosoma_dir(), name)
}

/// A policy argument: a vendored name (`loco-ppo`) or a file path.
pub fn load_named_or_path(arg: &str) -> Result<OnnxPolicy, PolicyError> {
    let dir = holosoma_dir();
    let manifest = read_manifest(&dir)?;
    if manifest.file.iter().any(|f| f.name == arg) {
        load_from(&dir, arg)
    } else {
        OnnxPolicy::load(arg)
    }
}
