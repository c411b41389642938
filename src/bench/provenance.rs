//! What made a result: the code (git commit and whether the tree had changes), the sha256 of
//! every input file, and every resolved parameter (defaults included), so that two results
//! made from different gains or files differ in their headers and `wbumi compare` can name
//! the difference.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// A result's provenance (`summary.json`'s `provenance`).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Provenance {
    /// The git commit of the checkout the inputs were read from; none outside a git checkout.
    pub commit: Option<String>,
    /// Whether tracked files other than `results/` differed from that commit.
    pub dirty: Option<bool>,
    /// sha256 (hex) of every input file, by its path relative to the repository.
    pub inputs: BTreeMap<String, String>,
    /// Every resolved parameter by a dotted name (`trackers.hybrid.balance.k_dcm`).
    pub parameters: BTreeMap<String, serde_json::Value>,
}

/// The repository the binary reads its shipped files from.
pub fn repository_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `path` relative to the repository (or to the working folder) when it lies inside it;
/// otherwise `…/<folder>/<file name>`, so that no report carries a machine's absolute path.
pub fn relative_path(path: &Path) -> String {
    let canon = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    let roots = [
        repository_root().canonicalize().ok(),
        std::env::current_dir()
            .ok()
            .and_then(|d| d.canonicalize().ok()),
    ];
    for root in roots.iter().flatten() {
        if let Ok(rel) = canon.strip_prefix(root) {
            return rel.to_string_lossy().replace('\\', "/");
        }
    }
    if path.is_relative() {
        return path.to_string_lossy().replace('\\', "/");
    }
    let name = |p: Option<&Path>| {
        p.and_then(Path::file_name)
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
    };
    match name(canon.parent()) {
        parent if parent.is_empty() => format!("…/{}", name(Some(&canon))),
        parent => format!("…/{parent}/{}", name(Some(&canon))),
    }
}

/// sha256 of a file's bytes (hex); `missing: <error>` when it cannot be read, so a missing
/// input still shows in a comparison.
pub fn file_sha256(path: &Path) -> String {
    match std::fs::read(path) {
        Ok(bytes) => {
            let digest = Sha256::digest(&bytes);
            digest.iter().map(|b| format!("{b:02x}")).collect()
        }
        Err(e) => format!("missing: {e}"),
    }
}

fn git(args: &[&str]) -> Option<String> {
    let out = std::process::Command::new("git")
        .arg("-C")
        .arg(repository_root())
        .args(args)
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

impl Provenance {
    /// The commit and dirty flag of the repository (none where git or the checkout is
    /// absent); no inputs or parameters yet.
    pub fn of_checkout() -> Self {
        let commit = git(&["rev-parse", "HEAD"]);
        let dirty = commit.as_ref().and_then(|_| {
            git(&[
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ".",
                ":(exclude)results",
            ])
            .map(|s| !s.is_empty())
        });
        Self {
            commit,
            dirty,
            ..Self::default()
        }
    }

    /// Hashes `path` into the inputs. Two different files outside the repository whose
    /// short names meet keep both entries (the later one as `<name> #2`, ...).
    pub fn add_file(&mut self, path: &Path) {
        let key = relative_path(path);
        let hash = file_sha256(path);
        let mut unique = key.clone();
        let mut n = 1;
        while self.inputs.get(&unique).is_some_and(|h| *h != hash) {
            n += 1;
            unique = format!("{key} #{n}");
        }
        self.inputs.insert(unique, hash);
    }

    /// Hashes every file directly in `dir` (sorted) into the inputs.
    pub fn add_dir(&mut self, dir: &Path) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            self.inputs
                .insert(relative_path(dir), "missing: not a folder".into());
            return;
        };
        let mut files: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_file())
            .collect();
        files.sort();
        for f in files {
            self.add_file(&f);
        }
    }

    /// Adds `value` (any serializable parameter set) under `prefix`, one entry per leaf
    /// field (`prefix.field.subfield`), so that a changed gain is named on its own.
    pub fn add_parameters(&mut self, prefix: &str, value: &impl Serialize) {
        match serde_json::to_value(value) {
            Ok(v) => flatten(prefix, &v, &mut self.parameters),
            Err(e) => {
                self.parameters
                    .insert(prefix.to_string(), format!("unserializable: {e}").into());
            }
        }
    }

    /// What differs between two provenances, a line each: commit, inputs, parameters.
    pub fn differences(&self, other: &Provenance) -> Vec<String> {
        let mut out = Vec::new();
        let show = |v: Option<&String>| v.map_or("(none)".to_string(), |s| short(s));
        if self.commit != other.commit || self.dirty != other.dirty {
            out.push(format!(
                "commit: {}{} -> {}{}",
                show(self.commit.as_ref()),
                if self.dirty == Some(true) {
                    " (dirty)"
                } else {
                    ""
                },
                show(other.commit.as_ref()),
                if other.dirty == Some(true) {
                    " (dirty)"
                } else {
                    ""
                },
            ));
        }
        for (kind, a, b) in [
            ("input", &self.inputs, &other.inputs),
            (
                "parameter",
                &stringify(&self.parameters),
                &stringify(&other.parameters),
            ),
        ] {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let (x, y) = (a.get(k), b.get(k));
                if x != y {
                    let fmt = |v: Option<&String>| {
                        v.map_or("(absent)".to_string(), |s| {
                            if kind == "input" {
                                short(s)
                            } else {
                                s.clone()
                            }
                        })
                    };
                    out.push(format!("{kind} {k}: {} -> {}", fmt(x), fmt(y)));
                }
            }
        }
        out
    }
}

/// The first 12 characters of a hash (or the whole of a shorter text).
fn short(s: &str) -> String {
    if s.len() > 12 && s.chars().all(|c| c.is_ascii_hexdigit()) {
        s[..12].to_string()
    } else {
        s.to_string()
    }
}

fn stringify(m: &BTreeMap<String, serde_json::Value>) -> BTreeMap<String, String> {
    m.iter().map(|(k, v)| (k.clone(), v.to_string())).collect()
}

fn flatten(prefix: &str, v: &serde_json::Value, out: &mut BTreeMap<String, serde_json::Value>) {
    match v {
        serde_json::Value::Object(map) if !map.is_empty() => {
            for (k, x) in map {
                flatten(&format!("{prefix}.{k}"), x, out);
            }
        }
        other => {
            out.insert(prefix.to_string(), other.clone());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_changed_gain_and_a_changed_file_are_named() {
        let mut a = Provenance::default();
        a.add_parameters("trackers.balance", &crate::control::BalanceGains::default());
        a.inputs.insert("scenarios/x.toml".into(), "ab".repeat(32));
        let mut b = a.clone();
        let mut g = crate::control::BalanceGains::default();
        g.k_zmp *= 0.5;
        b.add_parameters("trackers.balance", &g);
        b.inputs.insert("scenarios/x.toml".into(), "cd".repeat(32));
        let d = a.differences(&b);
        assert_eq!(d.len(), 2, "{d:?}");
        assert!(d
            .iter()
            .any(|l| l.starts_with("parameter trackers.balance.k_zmp: ")));
        assert!(d
            .iter()
            .any(|l| l == "input scenarios/x.toml: abababababab -> cdcdcdcdcdcd"));
        assert!(a.differences(&a).is_empty());
    }

    #[test]
    fn paths_are_relative_to_the_repository_and_never_absolute() {
        let urdf = crate::robot::g1_urdf_path();
        assert_eq!(relative_path(&urdf), "models/g1/g1_29dof.urdf");
        let outside = Path::new("/nonexistent-wbumi-dir/clip.csv");
        assert_eq!(relative_path(outside), "…/nonexistent-wbumi-dir/clip.csv");
        let mut p = Provenance::default();
        p.add_file(outside);
        assert!(p.inputs["…/nonexistent-wbumi-dir/clip.csv"].starts_with("missing: "));
        p.add_file(&urdf);
        assert_eq!(p.inputs["models/g1/g1_29dof.urdf"].len(), 64);
        // two different files under one short name keep both entries
        let dir = std::env::temp_dir().join(format!("wbumi-prov-{}", std::process::id()));
        for (sub, text) in [("a", "one"), ("b", "two")] {
            let d = dir.join(sub).join("same");
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("f.txt"), text).unwrap();
            p.add_file(&d.join("f.txt"));
        }
        assert!(p.inputs.contains_key("…/same/f.txt"));
        assert!(p.inputs.contains_key("…/same/f.txt #2"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
