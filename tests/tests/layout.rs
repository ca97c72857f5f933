//! The README's dependency list is the code's: every crate of ours depends on exactly the
//! crates of ours the README says, so the drawn direction (commands on top, `firmware-core` at
//! the bottom) cannot silently drift.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Our crates: manifest folder -> package name.
const CRATES: [(&str, &str); 7] = [
    ("host-trainer/cli", "calib"),
    ("export", "export"),
    ("host-trainer", "host-trainer"),
    ("firmware-core", "firmware-core"),
    ("targets/cortex-m4", "targets/cortex-m4"),
    ("targets/c-abi", "targets/c-abi"),
    ("targets/nucleo-f411re", "targets/nucleo-f411re"),
];

/// The crates of ours a manifest lists under `[dependencies]`.
fn ours(manifest: &str) -> Vec<String> {
    let mut deps = Vec::new();
    let mut in_deps = false;
    for line in manifest.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            in_deps = line == "[dependencies]";
            continue;
        }
        if !in_deps {
            continue;
        }
        let name = line.split(['=', '.', ' ']).next().unwrap_or("");
        if CRATES.iter().any(|(_, n)| *n == name) {
            deps.push(name.to_string());
        }
    }
    deps.sort();
    deps
}

#[test]
fn the_readme_dependency_list_matches_every_manifest() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let start = readme
        .find("<!-- dependencies -->")
        .expect("README marks its list");
    let end = readme.find("<!-- /dependencies -->").unwrap();
    let mut drawn = BTreeMap::new();
    for line in readme[start..end].lines().filter(|l| l.contains("──>")) {
        let (from, to) = line.split_once("──>").unwrap();
        let from = from.split_whitespace().next().unwrap().to_string();
        let mut to: Vec<String> = to
            .split(',')
            .map(|t| t.trim().to_string())
            .filter(|t| !t.starts_with('('))
            .collect();
        to.sort();
        drawn.insert(from, to);
    }
    assert_eq!(drawn.len(), CRATES.len(), "{drawn:?}");
    for (dir, name) in CRATES {
        let manifest = std::fs::read_to_string(root().join(dir).join("Cargo.toml")).unwrap();
        assert_eq!(
            drawn.get(name),
            Some(&ours(&manifest)),
            "{dir}/Cargo.toml against the README's list"
        );
    }
}

/// Module of a source file relative to `src`, cut to `depth` path segments
/// (`study/cells.rs` -> `study` at depth 1, `study::cells` at depth 2).
fn module_of(rel: &Path, depth: usize) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .with_extension("")
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts.truncate(depth);
    parts
}

/// The code of a file without comments and without its `#[cfg(test)]` module.
fn code(text: &str) -> String {
    let text = text.split("#[cfg(test)]").next().unwrap_or("");
    text.lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Edges `module -> module it names` of a crate's `src`, at `depth`.
fn module_graph(src: &Path, depth: usize) -> BTreeMap<String, std::collections::BTreeSet<String>> {
    let mut graph: BTreeMap<String, std::collections::BTreeSet<String>> = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = path.strip_prefix(src).unwrap();
            let me = module_of(rel, depth);
            let text = code(&std::fs::read_to_string(&path).unwrap());
            let words = |prefix: &str| -> Vec<Vec<String>> {
                text.match_indices(prefix)
                    .map(|(i, _)| {
                        text[i + prefix.len()..]
                            .split(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                            .next()
                            .unwrap_or("")
                            .split("::")
                            .filter(|s| !s.is_empty())
                            .map(str::to_string)
                            .collect()
                    })
                    .collect()
            };
            let mut targets: Vec<Vec<String>> = words("crate::");
            // `super::x` from a file of module `a::b` names `a::x`.
            let own = module_of(rel, usize::MAX);
            let parent = own
                .split_last()
                .map(|(_, p)| p.to_vec())
                .unwrap_or_default();
            for w in words("super::") {
                targets.push(parent.iter().cloned().chain(w).collect());
            }
            for mut t in targets {
                t.truncate(depth);
                if !t.is_empty() && t != me && !me.starts_with(&t) {
                    graph.entry(me.join("::")).or_default().insert(t.join("::"));
                }
            }
        }
    }
    graph
}

/// A cycle in `graph`, if any: a path that comes back to its start.
fn cycle(graph: &BTreeMap<String, std::collections::BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        g: &BTreeMap<String, std::collections::BTreeSet<String>>,
        node: &str,
        path: &mut Vec<String>,
        done: &mut std::collections::BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| p == node) {
            let mut c = path[i..].to_vec();
            c.push(node.to_string());
            return Some(c);
        }
        if done.contains(node) {
            return None;
        }
        path.push(node.to_string());
        for next in g.get(node).into_iter().flatten() {
            if let Some(c) = visit(g, next, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(node.to_string());
        None
    }
    let mut done = std::collections::BTreeSet::new();
    graph
        .keys()
        .find_map(|k| visit(graph, k, &mut Vec::new(), &mut done))
}

/// Every `.rs` file under `dir`.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = entry.path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn unsafe_code_is_allowed_only_in_the_dsp_module() {
    // The workspace denies unsafe code; one module may allow it (three one-instruction DSP
    // wrappers and one loop that reads its slices through pointers). The programs under targets/ (a C interface, firmware) are not workspace
    // members and hold their own, commented, unsafe blocks.
    let mut files = Vec::new();
    for krate in ["host-trainer", "export", "firmware-core", "tests", "xtask"] {
        rust_files(&root().join(krate), &mut files);
    }
    assert!(files.len() > 50, "{} files", files.len());
    let allowed: Vec<String> = files
        .iter()
        .filter(|p| {
            let text = std::fs::read_to_string(p).unwrap_or_default();
            text.contains(&["allow(", "unsafe_code)"].concat())
        })
        .map(|p| p.strip_prefix(root()).unwrap_or(p).display().to_string())
        .collect();
    assert_eq!(allowed, vec!["firmware-core/src/dsp.rs".to_string()]);
}

#[test]
fn no_module_imports_a_module_that_imports_it() {
    for krate in [
        "host-trainer/src",
        "host-trainer/cli/src",
        "export/src",
        "firmware-core/src",
    ] {
        for depth in [1, 2] {
            let g = module_graph(&root().join(krate), depth);
            assert!(!g.is_empty() || krate == "firmware-core/src" || depth == 2);
            if let Some(c) = cycle(&g) {
                panic!("{krate}: modules import each other: {}", c.join(" -> "));
            }
        }
    }
}

#[test]
fn the_cycle_check_finds_a_planted_cycle() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a.rs"), "use crate::b::X;\n").unwrap();
    std::fs::write(dir.path().join("b.rs"), "// crate::a in a comment\n").unwrap();
    assert_eq!(cycle(&module_graph(dir.path(), 1)), None);
    std::fs::write(dir.path().join("b.rs"), "fn f() { crate::a::g() }\n").unwrap();
    assert!(cycle(&module_graph(dir.path(), 1)).is_some());
}
