//! The C interface: its header generated from `targets/c-abi/src/lib.rs` (cbindgen; `cargo
//! xtask c-header` writes it, the test command fails when the checked-in copy differs), and
//! the static library for a user's own MCU (`cargo xtask c-lib`), and the C example
//! (`targets/c-example`) built with Debian's `arm-none-eabi-gcc` against exactly that library,
//! for `cargo xtask firmware --c` to run in QEMU like the Rust firmware.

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

/// Targets whose cores have the DSP extension (the library's `dsp` feature).
const DSP_TARGETS: [&str; 4] = [
    "thumbv7em-none-eabihf",
    "thumbv7em-none-eabi",
    "thumbv8m.main-none-eabihf",
    "thumbv8m.main-none-eabi",
];

/// Targets `cargo xtask c-lib` builds for: the DSP ones and the Cortex-M0+/M3 ones without.
pub const C_LIB_TARGETS: [&str; 6] = [
    "thumbv7em-none-eabihf",
    "thumbv7em-none-eabi",
    "thumbv8m.main-none-eabihf",
    "thumbv8m.main-none-eabi",
    "thumbv7m-none-eabi",
    "thumbv6m-none-eabi",
];

/// Builds the static library for `target` with the engines of `presets` (cargo features
/// `edge`, `paper`; `dsp` where the core has it) and copies `libcalib.a` and `calib.h` into
/// `out`; returns the library's path there.
pub fn c_lib(target: &str, presets: &[&str], out: &Path) -> Result<PathBuf, String> {
    if !C_LIB_TARGETS.contains(&target) {
        return Err(format!(
            "c-lib: target {target:?} is not one the core is built for: {}",
            C_LIB_TARGETS.join(", ")
        ));
    }
    if presets.is_empty() || presets.iter().any(|p| !matches!(*p, "edge" | "paper")) {
        return Err(format!(
            "c-lib: --preset {presets:?}: edge, paper or both (edge,paper)"
        ));
    }
    crate::ensure_rustup("target", target)?;
    let mut features: Vec<&str> = presets.to_vec();
    if DSP_TARGETS.contains(&target) {
        features.push("dsp");
    }
    let features = features.join(",");
    let build_dir = absolute(&target_dir()).join(format!("c-abi-{}", features.replace(',', "-")));
    let lib_cargo = |args: &[&str], tool_args: &[&str]| {
        let mut c = cargo();
        c.current_dir(crate_dir())
            .env("CARGO_TARGET_DIR", &build_dir)
            .args(args)
            .args(["--release", "--target", target, "--no-default-features"])
            .args(["--features", &features]);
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
        &format!("the C interface's static library for {target} ({features})"),
        &mut lib_cargo(&["build"], &[]),
    )?;
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let built = build_dir.join(target).join("release/libcalib.a");
    let lib = out.join("libcalib.a");
    for (from, to) in [(built, lib.clone()), (header_path(), out.join("calib.h"))] {
        std::fs::copy(&from, &to)
            .map_err(|e| format!("copying {} to {}: {e}", from.display(), to.display()))?;
    }
    let bytes = std::fs::metadata(&lib).map(|m| m.len()).unwrap_or(0);
    eprintln!(
        "    wrote {} ({bytes} bytes) and calib.h for {target} ({features})",
        lib.display()
    );
    Ok(lib)
}

/// Builds the C example for `preset` with `work`'s `model.h` (from `calib export
/// --c-array`) and `input.bin` embedded; returns its ELF file.
pub fn build_example(preset: &str, work: &Path) -> Result<PathBuf, String> {
    check_header()?;
    ensure_apt("arm-none-eabi-gcc", "gcc-arm-none-eabi")?;
    // The library exactly as `cargo xtask c-lib` builds it for a user's own firmware.
    let preset_feature = if preset == "paper" { "paper" } else { "edge" };
    let lib = c_lib(MCU_TARGET, &[preset_feature], &work.join("c-lib"))?;
    let example = crate::workspace_root().join("targets/c-example");
    let elf = work.join("firmware-c.elf");
    // The engine this library was built without (model.h names the one the blob needs).
    let other = if preset == "paper" {
        "CALIB_PRESET_EDGE"
    } else {
        "CALIB_PRESET_PAPER"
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
    .arg(format!("-I{}", work.join("c-lib").display()))
    .arg(format!("-I{}", work.display()))
    .arg(format!(
        "-DINPUT_PATH=\"{}\"",
        work.join("input.bin").display()
    ))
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
