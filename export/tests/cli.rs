//! The `export` command line refuses bad input loudly: a non-zero exit and a message that
//! names the file and what is wrong.

use std::process::Command;

fn export(args: &[&str]) -> (i32, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_export"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn bad_blobs_and_runs_are_refused_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.blob");
    std::fs::write(&junk, b"PICB\x01\x00tooshort").unwrap();
    let (code, err) = export(&["inspect", junk.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("junk.blob") && err.contains("truncated"),
        "{err}"
    );

    let other = dir.path().join("other.bin");
    std::fs::write(&other, vec![7u8; 100]).unwrap();
    let (code, err) = export(&["inspect", other.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("not a blob"), "{err}");

    let (code, err) = export(&["inspect", dir.path().join("missing.blob").to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("missing.blob"), "{err}");

    let run = dir.path().join("no-run");
    let (code, err) = export(&[
        "build",
        "--run",
        run.to_str().unwrap(),
        "--out",
        junk.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("no-run"), "{err}");
    // A refused build leaves the existing file alone.
    assert_eq!(std::fs::read(&junk).unwrap(), b"PICB\x01\x00tooshort");

    let (code, _) = export(&[
        "build",
        "--run",
        run.to_str().unwrap(),
        "--out",
        "x",
        "--prune",
        "abc",
    ]);
    assert_ne!(code, 0);
}
