//! Size limits a reviewer can hold the code to: no file of the engine or the export tool above
//! 600 lines, no function anywhere in the workspace above 120 lines (test code aside).
//!
//! A function that has to stay longer would be listed in [`DEBT`] with its length: a listed
//! function that grows fails, one that got short enough must leave the list.

use std::path::{Path, PathBuf};

/// Most lines of a file in `firmware-core/src` and `export/src`.
const FILE_LINES: usize = 600;
/// Most lines of a function, signature to closing brace.
const FN_LINES: usize = 120;

/// Functions above [`FN_LINES`] not yet split: (file, function, its length today). Empty
/// since the last ten were split; a function that must stay long would be listed here, with
/// the reason, and may then only shrink.
const DEBT: [(&str, &str, usize); 0] = [];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Every `.rs` file under `dir`, test folders and build output left out.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = entry.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if p.is_dir() {
            if !matches!(name, "tests" | "target" | ".git") {
                rust_files(&p, out);
            }
        } else if name.ends_with(".rs") {
            out.push(p);
        }
    }
}

/// The text with comments, string and character literals blanked (newlines kept), so that
/// braces can be counted.
fn blank_literals(src: &str) -> String {
    let b: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    let blank = |c: char| if c == '\n' { '\n' } else { ' ' };
    let at = |j: usize| b.get(j).copied().unwrap_or('\0');
    while i < b.len() {
        if b[i] == '/' && at(i + 1) == '/' {
            while i < b.len() && b[i] != '\n' {
                out.push(' ');
                i += 1;
            }
        } else if b[i] == '/' && at(i + 1) == '*' {
            while i < b.len() && !(b[i] == '*' && at(i + 1) == '/') {
                out.push(blank(b[i]));
                i += 1;
            }
            out.push_str("  ");
            i += 2;
        } else if b[i] == 'r'
            && (at(i + 1) == '"' || (at(i + 1) == '#' && at(i + 2) == '"'))
            && (i == 0 || !(b[i - 1].is_alphanumeric() || b[i - 1] == '_'))
        {
            let hashes = if at(i + 1) == '#' { 1 } else { 0 };
            let open = 2 + hashes;
            out.extend(std::iter::repeat_n(' ', open));
            i += open;
            while i < b.len() && !(b[i] == '"' && (hashes == 0 || at(i + 1) == '#')) {
                out.push(blank(b[i]));
                i += 1;
            }
            out.extend(std::iter::repeat_n(' ', 1 + hashes));
            i += 1 + hashes;
        } else if b[i] == '"' {
            out.push(' ');
            i += 1;
            while i < b.len() && b[i] != '"' {
                let step = if b[i] == '\\' { 2 } else { 1 };
                for _ in 0..step {
                    if i < b.len() {
                        out.push(blank(b[i]));
                        i += 1;
                    }
                }
            }
            out.push(' ');
            i += 1;
        } else if b[i] == '\'' && (at(i + 2) == '\'' || at(i + 1) == '\\') {
            // A character literal ('x' or '\n', '\u{..}'); a lifetime has no closing quote.
            let mut j = i + 1 + usize::from(at(i + 1) == '\\');
            while j < b.len() && b[j] != '\'' {
                j += 1;
            }
            out.extend(std::iter::repeat_n(' ', j + 1 - i));
            i = j + 1;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    out
}

/// The name of the function a line starts, if it starts one.
fn fn_name(line: &str) -> Option<&str> {
    let mut words = line.split_whitespace().peekable();
    while let Some(w) = words.next() {
        match w {
            "pub" | "const" | "async" | "unsafe" | "extern" | "\"C\"" => continue,
            w if w.starts_with("pub(") => continue,
            "fn" => {
                let name = words.next()?;
                let end = name
                    .find(|c: char| !(c.is_alphanumeric() || c == '_'))
                    .unwrap_or(name.len());
                return Some(&name[..end]);
            }
            _ => return None,
        }
    }
    None
}

/// Every function of `src` longer than `limit` lines, as (name, lines); test modules
/// (`#[cfg(test)] mod`) left out.
fn long_functions(src: &str, limit: usize) -> Vec<(String, usize)> {
    let text = blank_literals(src);
    let lines: Vec<&str> = text.lines().collect();
    let mut test_lines = vec![false; lines.len()];
    for (i, l) in lines.iter().enumerate() {
        if l.trim() != "#[cfg(test)]" {
            continue;
        }
        let Some(m) = (i + 1..lines.len()).find(|&k| !lines[k].trim().is_empty()) else {
            continue;
        };
        if !lines[m]
            .trim_start()
            .trim_start_matches("pub ")
            .starts_with("mod ")
        {
            continue;
        }
        let mut depth = 0i64;
        for (k, flag) in test_lines.iter_mut().enumerate().skip(m) {
            depth += lines[k].matches('{').count() as i64 - lines[k].matches('}').count() as i64;
            *flag = true;
            if depth == 0 && k > m {
                break;
            }
        }
    }
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let Some(name) = fn_name(l).filter(|_| !test_lines[i]) else {
            continue;
        };
        let mut depth = 0i64;
        let mut opened = false;
        'scan: for (k, line) in lines.iter().enumerate().skip(i) {
            for ch in line.chars() {
                match ch {
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' => depth -= 1,
                    // A declaration without a body (a trait method, an extern item).
                    ';' if !opened => break 'scan,
                    _ => {}
                }
                if opened && depth == 0 {
                    if k + 1 - i > limit {
                        out.push((name.to_string(), k + 1 - i));
                    }
                    break 'scan;
                }
            }
        }
    }
    out
}

fn workspace_files() -> Vec<(String, String)> {
    let mut files = Vec::new();
    for dir in [
        "host-trainer",
        "export",
        "firmware-core",
        "xtask",
        "targets",
    ] {
        rust_files(&root().join(dir), &mut files);
    }
    files
        .into_iter()
        .map(|p| {
            let rel = p.strip_prefix(root()).unwrap_or(&p).display().to_string();
            (rel, std::fs::read_to_string(&p).unwrap_or_default())
        })
        .collect()
}

#[test]
fn no_engine_or_export_file_is_above_600_lines() {
    let files = workspace_files();
    let checked: Vec<&(String, String)> = files
        .iter()
        .filter(|(rel, _)| rel.starts_with("firmware-core/src") || rel.starts_with("export/src"))
        .collect();
    assert!(checked.len() > 20, "{} files", checked.len());
    let long: Vec<(String, usize)> = checked
        .iter()
        .map(|(rel, text)| (rel.clone(), text.lines().count()))
        .filter(|(_, n)| *n > FILE_LINES)
        .collect();
    assert!(long.is_empty(), "files above {FILE_LINES} lines: {long:?}");
}

#[test]
fn no_function_is_above_120_lines() {
    let files = workspace_files();
    assert!(files.len() > 80, "{} files", files.len());
    let mut found: Vec<(String, String, usize)> = Vec::new();
    for (rel, text) in &files {
        for (name, n) in long_functions(text, FN_LINES) {
            found.push((rel.clone(), name, n));
        }
    }
    for (rel, name, n) in &found {
        let listed = DEBT.iter().find(|(f, g, _)| f == rel && g == name);
        match listed {
            None => panic!("{rel}: fn {name} is {n} lines, above {FN_LINES}: split it"),
            Some((_, _, max)) => assert!(
                n <= max,
                "{rel}: fn {name} grew to {n} lines (listed at {max}): split it"
            ),
        }
    }
    for (f, g, _) in DEBT {
        assert!(
            found.iter().any(|(rel, name, _)| rel == f && name == g),
            "{f}: fn {g} is no longer above {FN_LINES} lines (or gone): take it off DEBT"
        );
    }
}

#[test]
fn the_measure_counts_a_long_function_and_ignores_strings_comments_and_tests() {
    let body = "    let x = 1;\n".repeat(130);
    let src = format!(
        "/// doc {{\nfn long() {{\n    let s = \"}}\";\n    let c = '}}';\n    // }}\n{body}}}\n\nfn short<'a>(x: &'a str) -> &'a str {{\n    x\n}}\n\n#[cfg(test)]\nmod tests {{\n    fn huge() {{\n{body}    }}\n}}\n"
    );
    assert_eq!(long_functions(&src, 120), vec![("long".to_string(), 135)]);
    assert!(long_functions(&src, 200).is_empty());
}
