//! The library's module graph: which modules use which (`crate::` and `super::` paths in
//! `src/`, comments left out), at two levels (`control`, `control::balance`), a module and
//! its own descendants merged. The tests fail on an import circle, and on a use of a
//! top-level module that sits above the user in [`LAYERS`].

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The library's top-level modules from the bottom up: a module uses only those before it
/// (the README's layout says why each sits where it does).
const LAYERS: &[&str] = &[
    "files",
    "onnx",
    "robot",
    "motion",
    "ik",
    "interface",
    "generator",
    "fid",
    "scenario",
    "sim",
    "control",
    "policy",
    "trackers",
    "deploy",
    "log",
    "bench",
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The module path of a file under `src/` (`control/balance/mod.rs` -> control, balance).
fn module_path(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .with_extension("")
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    parts
}

fn without_comments(text: &str) -> String {
    text.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn ident_at(s: &str) -> Option<&str> {
    let end = s
        .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .unwrap_or(s.len());
    (end > 0).then(|| &s[..end])
}

/// Every path that follows a `crate::` or `super::` in `text`, resolved against `module`
/// (a `{a, b::c}` group gives one path per item).
fn referenced_paths(text: &str, module: &[String]) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    for (head, base) in [
        ("crate::", Vec::new()),
        ("super::", module[..module.len().saturating_sub(1)].to_vec()),
    ] {
        let mut from = 0;
        while let Some(i) = text[from..].find(head) {
            let start = from + i;
            from = start + head.len();
            let before = text[..start].chars().next_back();
            if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let mut path = base.clone();
            let mut rest = &text[from..];
            loop {
                if let Some(group) = rest.strip_prefix('{') {
                    let close = group.find('}').unwrap_or(group.len());
                    for item in group[..close].split(',') {
                        // an item is a path itself (`robot::Model`); its modules count
                        let mut p = path.clone();
                        p.extend(
                            item.trim()
                                .split("::")
                                .map_while(|seg| {
                                    ident_at(seg.trim()).filter(|id| id.len() == seg.trim().len())
                                })
                                .map(str::to_string),
                        );
                        if p.len() > path.len() {
                            out.push(p);
                        }
                    }
                    break;
                }
                let Some(id) = ident_at(rest) else { break };
                path.push(id.to_string());
                rest = &rest[id.len()..];
                match rest.strip_prefix("::") {
                    Some(r) => rest = r,
                    None => break,
                }
            }
            if path.len() > base.len() {
                out.push(path);
            }
        }
    }
    out
}

fn node(path: &[String]) -> String {
    path.iter().take(2).cloned().collect::<Vec<_>>().join("::")
}

fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let is_module = |mods: &[String]| {
        let p = mods.iter().fold(src.clone(), |p, m| p.join(m));
        p.is_dir() || p.with_extension("rs").is_file()
    };
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in files {
        let module = module_path(f.strip_prefix(&src).unwrap());
        if matches!(module[0].as_str(), "main" | "lib" | "cli") {
            continue;
        }
        let from = node(&module);
        let text = without_comments(&std::fs::read_to_string(&f).unwrap());
        for path in referenced_paths(&text, &module) {
            // the module part: lower-case segments that name a file or folder
            let mut mods: Vec<String> = path
                .into_iter()
                .take_while(|s| s.starts_with(|c: char| c.is_ascii_lowercase()))
                .collect();
            while !mods.is_empty() && !is_module(&mods) {
                mods.pop();
            }
            if mods.is_empty() {
                continue;
            }
            let to = node(&mods);
            let related = to == from
                || to.starts_with(&format!("{from}::"))
                || from.starts_with(&format!("{to}::"));
            if !related {
                edges.entry(from.clone()).or_default().insert(to);
            }
        }
    }
    edges
}

/// The strongly connected components with more than one module, each sorted.
fn circles(edges: &BTreeMap<String, BTreeSet<String>>) -> BTreeSet<Vec<String>> {
    let nodes: BTreeSet<String> = edges
        .iter()
        .flat_map(|(a, bs)| std::iter::once(a.clone()).chain(bs.iter().cloned()))
        .collect();
    let reach = |a: &String| {
        let mut seen = BTreeSet::new();
        let mut stack = vec![a.clone()];
        while let Some(n) = stack.pop() {
            for b in edges.get(&n).into_iter().flatten() {
                if seen.insert(b.clone()) {
                    stack.push(b.clone());
                }
            }
        }
        seen
    };
    let reached: BTreeMap<&String, BTreeSet<String>> =
        nodes.iter().map(|n| (n, reach(n))).collect();
    nodes
        .iter()
        .map(|n| {
            let mut c: Vec<String> = nodes
                .iter()
                .filter(|m| *m == n || (reached[n].contains(*m) && reached[*m].contains(n)))
                .cloned()
                .collect();
            c.sort();
            c
        })
        .filter(|c| c.len() > 1)
        .collect()
}

#[test]
fn there_is_no_import_circle() {
    let found = circles(&graph());
    assert!(found.is_empty(), "import circles: {found:?}");
}

/// The layers a graph breaks: `(user, used)` for every use of a module at or above the
/// user's layer, and the top-level modules missing from `layers`.
fn layer_violations(
    edges: &BTreeMap<String, BTreeSet<String>>,
    layers: &[&str],
) -> (Vec<(String, String)>, BTreeSet<String>) {
    let top = |n: &str| n.split("::").next().unwrap_or(n).to_string();
    let rank = |n: &str| layers.iter().position(|l| *l == top(n));
    let mut unplaced = BTreeSet::new();
    let mut upward = Vec::new();
    for (from, tos) in edges {
        for to in tos {
            match (rank(from), rank(to)) {
                (Some(a), Some(b)) if top(from) != top(to) && b >= a => {
                    upward.push((from.clone(), to.clone()))
                }
                (None, _) => {
                    unplaced.insert(top(from));
                }
                (_, None) => {
                    unplaced.insert(top(to));
                }
                _ => {}
            }
        }
    }
    (upward, unplaced)
}

#[test]
fn every_module_uses_only_the_layers_below_it() {
    let (upward, unplaced) = layer_violations(&graph(), LAYERS);
    assert!(unplaced.is_empty(), "modules not in LAYERS: {unplaced:?}");
    assert!(upward.is_empty(), "uses of a layer above: {upward:?}");
}

#[test]
fn a_use_of_a_layer_above_is_found() {
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    edges
        .entry("sim::scene".into())
        .or_default()
        .insert("control".into());
    edges
        .entry("control::pd".into())
        .or_default()
        .insert("robot".into());
    edges
        .entry("control::pd".into())
        .or_default()
        .insert("control::gains".into());
    let (upward, unplaced) = layer_violations(&edges, &["robot", "sim", "control"]);
    assert_eq!(
        upward,
        vec![("sim::scene".to_string(), "control".to_string())]
    );
    assert!(unplaced.is_empty());
    let (_, unplaced) = layer_violations(&edges, &["robot", "control"]);
    assert_eq!(unplaced.into_iter().collect::<Vec<_>>(), ["sim"]);
}

#[test]
fn a_circle_is_found_where_there_is_one() {
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    edges.entry("a".into()).or_default().insert("b".into());
    edges.entry("b".into()).or_default().insert("c".into());
    edges.entry("c".into()).or_default().insert("a".into());
    edges.entry("c".into()).or_default().insert("d".into());
    let found = circles(&edges);
    assert_eq!(found.len(), 1);
    assert_eq!(found.iter().next().unwrap(), &["a", "b", "c"]);
}

#[test]
fn paths_are_read_with_their_groups_and_relative_to_the_module() {
    let module = vec!["control".to_string(), "tsid".to_string()];
    let paths = referenced_paths(
        "use super::balance::{BalanceGains, X};\nuse crate::{robot::Model, sim};\n",
        &module,
    );
    let s: Vec<String> = paths.iter().map(|p| p.join("::")).collect();
    assert!(
        s.contains(&"control::balance::BalanceGains".to_string()),
        "{s:?}"
    );
    assert!(s.contains(&"robot::Model".to_string()), "{s:?}");
    assert!(s.contains(&"sim".to_string()), "{s:?}");
}
