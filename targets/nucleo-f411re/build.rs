//! Puts memory.x on the linker's search path and picks the embedded assets: `FIRMWARE_BLOB`
//! and `FIRMWARE_INPUT` when set (a blob from `calib export`, a recording from `calib
//! record`), else the golden pair of `firmware-core/tests/golden`, so that the package always
//! builds.
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    let golden = PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("manifest dir"))
        .join("../../firmware-core/tests/golden");
    for (var, default) in [
        ("FIRMWARE_BLOB", golden.join("model.blob")),
        ("FIRMWARE_INPUT", golden.join("input.bin")),
    ] {
        println!("cargo:rerun-if-env-changed={var}");
        let path = env::var_os(var).map_or(default, PathBuf::from);
        println!("cargo:rerun-if-changed={}", path.display());
        println!("cargo:rustc-env={var}_PATH={}", path.display());
    }
}
