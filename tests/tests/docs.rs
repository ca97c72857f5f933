//! The documentation holds: every image and relative link in every Markdown file exists,
//! and nothing in the repository refers to files outside it (a user's clone has only this).

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') && name != ".ci" || name == "target" {
            continue;
        }
        if path.is_dir() {
            files(&path, out);
        } else if ["rs", "md", "toml", "sh", "txt"]
            .iter()
            .any(|e| path.extension().is_some_and(|x| x == *e))
            || name == "run"
        {
            out.push(path);
        }
    }
}

#[test]
fn nothing_refers_to_files_outside_the_repository() {
    let mut all = Vec::new();
    files(&root(), &mut all);
    assert!(all.len() > 50, "{} files", all.len());
    // Spelled in two parts so that this file does not match itself.
    let outside = ["..", "/shared"].concat();
    let design = ["DESIGN", ".md"].concat();
    for f in all {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        assert!(
            !text.contains(&outside),
            "{} refers to {outside}",
            f.display()
        );
        assert!(
            !text.contains(&design),
            "{} refers to {design}",
            f.display()
        );
    }
}

/// Relative targets of Markdown links and images, `[text](target)`, without `#anchor`.
fn links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        let Some(j) = rest.find(')') else { break };
        let target = rest[..j].split('#').next().unwrap_or("").trim();
        if !target.is_empty() && !target.contains("://") && !target.starts_with("mailto:") {
            out.push(target.to_string());
        }
    }
    out
}

#[test]
fn every_referenced_image_and_link_exists() {
    let mut all = Vec::new();
    files(&root(), &mut all);
    let mut checked = 0;
    for f in all
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "md"))
    {
        let text = std::fs::read_to_string(f).unwrap();
        for target in links(&text) {
            let path = f.parent().unwrap().join(&target);
            assert!(
                path.exists(),
                "{} refers to {target}, which does not exist",
                f.display()
            );
            checked += 1;
        }
    }
    assert!(checked > 20, "only {checked} links found");
}

#[test]
fn the_c_walk_through_in_the_docs_is_the_c_example_as_it_is() {
    let example = std::fs::read_to_string(root().join("targets/c-example/main.c")).unwrap();
    let start = example
        .find("/* walk-through: begin")
        .expect("main.c marks its walk-through");
    let end_marker = "/* walk-through: end */";
    let end = example.find(end_marker).expect("and its end") + end_marker.len();
    let region = &example[start..end];
    let docs = std::fs::read_to_string(root().join("docs/firmware.md")).unwrap();
    assert!(
        docs.contains(&format!("```c\n{region}\n```")),
        "docs/firmware.md's C walk-through differs from targets/c-example/main.c's"
    );
    // It covers every call a user's firmware makes.
    for call in [
        "calib_init",
        "calib_push",
        "calib_reference",
        "calib_acknowledge",
        "calib_maintenance",
    ] {
        assert!(region.contains(call), "the walk-through shows {call}");
    }
}
