//! The C interface: its header generated from `targets/c-abi/src/lib.rs` (cbindgen; `cargo
//! xtask c-header` writes it, the test command fails when the checked-in copy differs), and
//! the C example (`targets/c-example`) built with Debian's `arm-none-eabi-gcc` against the
//! static library, for `cargo xtask firmware --c` to run in QEMU like the Rust firmware.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::firmware::{absolute, ensure_apt, target_dir};
use crate::{MCU_TARGET, cargo, run};

fn crate_dir() -> PathBuf {
    crate::workspace_root().join("targets/c-abi")
}

/// The checked-in header.
pub fn header_path() -> PathBuf {
    crate_dir().join("include/calib.h")
}

/// The header as cbindgen writes it from the library's source today.
fn generated() -> Result<String, String> {
    let dir = crate_dir();
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml"))
        .map_err(|e| format!("targets/c-abi/cbindgen.toml: {e}"))?;
    let bindings = cbindgen::Builder::new()
        .with_config(config)
        .with_src(dir.join("src/lib.rs"))
        .generate()
        .map_err(|e| format!("cbindgen on targets/c-abi/src/lib.rs: {e}"))?;
    let mut out = Vec::new();
    bindings.write(&mut out);
    String::from_utf8(out).map_err(|e| e.to_string())
}

/// `cargo xtask c-header`: writes the header.
pub fn write_header() -> Result<(), String> {
    let text = generated()?;
    let path = header_path();
    std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

/// Fails when the checked-in header is not what the source generates.
pub fn check_header() -> Result<(), String> {
    let want = generated()?;
    let path = header_path();
    let have = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    if have == want {
        eprintln!("    {} matches targets/c-abi/src/lib.rs", path.display());
        Ok(())
    } else {
        Err(format!(
            "{} is out of date with targets/c-abi/src/lib.rs: run `cargo xtask c-header` and commit it",
            path.display()
        ))
    }
}

/// Builds the static library for the Cortex-M4 with the engine of `preset` only (its cargo
/// feature); returns `libcalib.a`.
fn build_library(preset: &str) -> Result<PathBuf, String> {
    let feature = if preset == "paper" { "paper" } else { "edge" };
    let target = absolute(&target_dir()).join(format!("c-abi-{feature}"));
    let lib_cargo = |args: &[&str], tool_args: &[&str]| {
        let mut c = cargo();
        c.current_dir(crate_dir())
            .env("CARGO_TARGET_DIR", &target)
            .args(args)
            .args(["--release", "--no-default-features", "--features", feature]);
        if !tool_args.is_empty() {
            c.arg("--").args(tool_args);
        }
        c
    };
    run(
        "clippy on the C interface (warnings are errors)",
        &mut lib_cargo(&["clippy"], &["-D", "warnings"]),
    )?;
    run(
        &format!("the C interface's static library for the Cortex-M4 ({feature} engine)"),
        &mut lib_cargo(&["build"], &[]),
    )?;
    Ok(target.join(MCU_TARGET).join("release/libcalib.a"))
}

/// Builds the C example for `preset` with `work`'s `model.h` (from `calib export
/// --c-array`) and `input.bin` embedded; returns its ELF file.
pub fn build_example(preset: &str, work: &Path) -> Result<PathBuf, String> {
    check_header()?;
    ensure_apt("arm-none-eabi-gcc", "gcc-arm-none-eabi")?;
    let lib = build_library(preset)?;
    let example = crate::workspace_root().join("targets/c-example");
    let elf = work.join("firmware-c.elf");
    let (state, preset_id, other) = if preset == "paper" {
        (
            "CALIB_PAPER_STATE_BYTES",
            "CALIB_PRESET_PAPER",
            "CALIB_PRESET_EDGE",
        )
    } else {
        (
            "CALIB_EDGE_STATE_BYTES",
            "CALIB_PRESET_EDGE",
            "CALIB_PRESET_PAPER",
        )
    };
    let mut gcc = Command::new("arm-none-eabi-gcc");
    gcc.args([
        "-mcpu=cortex-m4",
        "-mthumb",
        "-mfpu=fpv4-sp-d16",
        "-mfloat-abi=hard",
        "-std=c11",
        "-O2",
        "-g",
        "-ffreestanding",
        "-nostdlib",
        "-Wall",
        "-Wextra",
        "-Werror",
        "-ffunction-sections",
        "-fdata-sections",
        "-Wl,--gc-sections",
        "-Wl,-z,noexecstack",
    ])
    .arg(format!("-I{}", crate_dir().join("include").display()))
    .arg(format!("-I{}", work.display()))
    .arg(format!(
        "-DINPUT_PATH=\"{}\"",
        work.join("input.bin").display()
    ))
    .arg(format!("-DSTATE_BYTES={state}"))
    .arg(format!("-DPRESET={preset_id}"))
    .arg(format!("-DOTHER_PRESET={other}"))
    .arg("-T")
    .arg(example.join("mps2-an386.ld"))
    .arg(example.join("main.c"))
    .arg(example.join("startup.c"))
    .arg(&lib)
    .arg("-lgcc")
    .arg("-o")
    .arg(&elf);
    run(
        "the C example with arm-none-eabi-gcc (links only without panic paths)",
        &mut gcc,
    )?;
    Ok(elf)
}
