//! The README's dependency list is the code's: every crate of ours depends on exactly the
//! crates of ours the README says, so the drawn direction (commands on top, `firmware-core` at
//! the bottom) cannot silently drift.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Our crates: manifest folder -> package name.
const CRATES: [(&str, &str); 5] = [
    ("host-trainer/cli", "calib"),
    ("export", "export"),
    ("host-trainer", "host-trainer"),
    ("firmware-core", "firmware-core"),
    ("targets/cortex-m4", "targets/cortex-m4"),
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
