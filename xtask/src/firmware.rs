//! `cargo xtask firmware`: the engine on an emulated Cortex-M4, checked bit for bit against the
//! host engine, with its instruction count, flash, static RAM and stack.
//!
//! Steps: simulate a short plant, train a run of the preset for a few steps (the figures
//! depend on the network's shape, not on how well it is trained), `calib export` its blob,
//! `calib record` an input stream of the target (warm-up, test rows, a planted non-finite
//! reading and the gap it leaves) with the host engine's outputs, build `targets/cortex-m4`
//! with both embedded, run it in QEMU (`mps2-an386`, `-icount shift=0`) and compare every
//! output line. Instructions per step: the firmware reads SysTick (core clock) around each
//! `push`; under `-icount shift=0` one instruction is one nanosecond of virtual time and
//! SysTick counts at 25 MHz, so one tick is 40 instructions.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::{MCU_TARGET, cargo, run};

/// Instructions per SysTick tick under `-icount shift=0` (25 MHz SysTick, 1 GHz virtual).
pub const INSTRUCTIONS_PER_TICK: u64 = 40;
/// Cycles per instruction assumed for the cycle estimate (Cortex-M4, zero-wait-state memory:
/// single-cycle ALU and MAC, two-cycle loads, taken branches two to four).
pub const ASSUMED_CPI: f64 = 1.3;
/// Most instructions an `edge` step of the default export (the student) may take (median,
/// in QEMU), kept by the test command so that a slower engine does not land unnoticed.
pub const EDGE_BUDGET: u64 = 150_000;
/// The same for the run's own dense `edge` network (`--dense`).
pub const EDGE_DENSE_BUDGET: u64 = 250_000;

/// Fails when the `edge` figures exceed their budget.
pub fn within_budget(f: &Figures) -> Result<(), String> {
    let budget = match f.network {
        Network::Student => EDGE_BUDGET,
        Network::Dense => EDGE_DENSE_BUDGET,
    };
    if f.preset == "edge" && f.instructions_per_step > budget {
        return Err(format!(
            "the edge step ({:?}) takes {} instructions (median), over the budget of {budget}",
            f.network, f.instructions_per_step
        ));
    }
    Ok(())
}

/// Which network of the run the blob carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Network {
    /// The quarter-width student the demo's default export ships (`calib export --narrow 2`;
    /// distilled for a few steps here: the figures depend on the shape, not on the training).
    Student,
    /// The run's own network (`calib export --dense`).
    Dense,
}

impl Network {
    /// `calib export`'s options for it.
    fn export_args(self) -> &'static [&'static str] {
        match self {
            Network::Student => &["--narrow", "2", "--distill-steps", "20"],
            Network::Dense => &["--dense"],
        }
    }
}

/// Core clock of the estimate, Hz (a typical Cortex-M4 part).
pub const CLOCK_HZ: f64 = 168e6;

/// What `cargo xtask firmware` measures.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Figures {
    /// Model preset.
    pub preset: String,
    /// The run's network or its student.
    pub network: Network,
    /// The run's own layers as dense f32, bytes (what compression is measured against).
    pub run_f32_bytes: u64,
    /// The program that ran the engine.
    pub program: Program,
    /// Samples streamed.
    pub samples: usize,
    /// Every output equal to the host engine's.
    pub bit_exact: bool,
    /// Median instructions of one `push`.
    pub instructions_per_step: u64,
    /// Largest.
    pub instructions_per_step_max: u64,
    /// Mean.
    pub instructions_per_step_mean: f64,
    /// Multiply-accumulates of one step, the probe's share included (`Model::macs_per_step`).
    pub macs_per_step: u64,
    /// Median instructions per step over multiply-accumulates per step.
    pub instructions_per_mac: f64,
    /// The floor of a dual 16-bit multiply-accumulate (SMLAD, two per instruction): every
    /// other instruction of a step removed.
    pub smlad_floor_instructions: u64,
    /// Estimated milliseconds per step at [`CLOCK_HZ`] with [`ASSUMED_CPI`].
    pub ms_per_step_estimate: f64,
    /// Flash: vector table, code, read-only data (blob and stream included), data image.
    pub flash_bytes: u64,
    /// Of which the embedded blob.
    pub blob_bytes: u64,
    /// The same layers as dense f32 (weights and biases), bytes.
    pub f32_dense_bytes: u64,
    /// Of which the embedded input stream.
    pub stream_bytes: u64,
    /// Static RAM: .data, .bss, .uninit (the engine lives here).
    pub static_ram_bytes: u64,
    /// Peak stack, the larger of loading and streaming.
    pub stack_bytes: u64,
    /// Peak stack while streaming.
    pub stack_bytes_streaming: u64,
    /// Peak stack while loading the blob (the engine is built by value once).
    pub stack_bytes_loading: u64,
}

/// Installs QEMU's ARM system emulator with apt-get when it is missing.
pub fn ensure_qemu() -> Result<(), String> {
    ensure_apt("qemu-system-arm", "qemu-system-arm")
}

/// Installs Debian's `package` with apt-get when `binary --version` does not run.
pub fn ensure_apt(binary: &str, package: &str) -> Result<(), String> {
    ensure_apt_probed(binary, "--version", package)
}

/// Installs Debian's `package` with apt-get when `binary probe` does not run.
pub fn ensure_apt_probed(binary: &str, probe: &str, package: &str) -> Result<(), String> {
    let found = Command::new(binary)
        .arg(probe)
        .output()
        .is_ok_and(|o| o.status.success());
    if found {
        return Ok(());
    }
    eprintln!("==> {binary} is missing: installing {package} with apt-get");
    run(
        "apt-get update",
        Command::new("apt-get").args(["update", "-qq"]),
    )?;
    run(
        &format!("apt-get install {package}"),
        Command::new("apt-get").args(["install", "-y", "-qq", "--no-install-recommends", package]),
    )
}

pub fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| PathBuf::from("target"), PathBuf::from)
}

pub fn absolute(p: &Path) -> PathBuf {
    std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf())
}

/// One firmware line without its last field (the tick count), or `None` for other lines.
fn output_line(line: &str) -> Option<String> {
    let l = line.trim();
    if !["o ", "e ", "r ", "f "].iter().any(|p| l.starts_with(p)) {
        return None;
    }
    let (head, _ticks) = l.rsplit_once(' ')?;
    Some(head.to_string())
}

/// Compares the firmware's output with the host's expected lines: the first difference, if any.
pub fn compare(firmware: &str, expected: &str) -> Result<usize, String> {
    let got: Vec<String> = firmware.lines().filter_map(output_line).collect();
    let want: Vec<&str> = expected.lines().collect();
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        if g != w {
            return Err(format!(
                "output {i} differs: firmware \"{g}\", host \"{w}\""
            ));
        }
    }
    if got.len() != want.len() {
        return Err(format!(
            "firmware wrote {} outputs, host {}",
            got.len(),
            want.len()
        ));
    }
    Ok(got.len())
}

/// Sizes of the named sections of a 32-bit little-endian ELF file.
pub fn section_sizes(elf: &[u8]) -> Result<Vec<(String, u64)>, String> {
    use object::read::elf::{ElfFile32, FileHeader, SectionHeader};
    let bad = |e: object::Error| format!("not a 32-bit little-endian ELF file: {e}");
    let file = ElfFile32::<object::Endianness>::parse(elf).map_err(bad)?;
    let endian = file.endian();
    let sections = file.elf_header().sections(endian, elf).map_err(bad)?;
    sections
        .iter()
        .map(|h| {
            let name = sections.section_name(endian, h).map_err(bad)?;
            Ok((
                String::from_utf8_lossy(name).into_owned(),
                u64::from(h.sh_size(endian)),
            ))
        })
        .collect()
}

pub fn host_bin(name: &str) -> PathBuf {
    target_dir().join("release").join(name)
}

/// Runs `bin` with `args`; returns its standard output.
fn step(what: &str, bin: &Path, args: &[&str]) -> Result<String, String> {
    let o = Command::new(bin)
        .args(args)
        .output()
        .map_err(|e| format!("{what}: could not start {}: {e}", bin.display()))?;
    if o.status.success() {
        eprintln!("    {what}: ok");
        Ok(String::from_utf8_lossy(&o.stdout).into_owned())
    } else {
        Err(format!(
            "{what} failed: {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ))
    }
}

/// Simulates a short plant, trains `preset` for a few steps (the figures depend on the
/// network's shape, not on how well it is trained), exports its blob and records `rows`
/// samples with the host engine's outputs, all into `work` (`model.blob`, `input.bin`,
/// `expected.txt`).
fn assets(preset: &str, network: Network, work: &Path, rows: usize) -> Result<(), String> {
    let w = |p: &str| work.join(p).to_string_lossy().into_owned();
    let calib = host_bin("calib");
    step(
        "simulate a short plant",
        &calib,
        &[
            "simulate",
            "--out",
            &w("data"),
            "--source-hours",
            "3",
            "--target-hours",
            "3",
        ],
    )?;
    step(
        "train a few steps",
        &calib,
        &[
            "train",
            "--data",
            &w("data"),
            "--source",
            "S",
            "--target",
            "T4",
            "--preset",
            preset,
            // The network ships (not `auto`'s choice, a classical correction on so short a
            // training), so that the outputs compared bit for bit depend on every layer.
            "--method",
            "pi-longnet-cnn",
            "--steps",
            "4,2,2",
            "--grid-align",
            "0.1",
            "--grid-physics",
            "0.1",
            "--out",
            &w("run"),
        ],
    )?;
    let mut export = vec![
        "--json".to_string(),
        "export".into(),
        "--run".into(),
        w("run"),
        "--out".into(),
        w("model.blob"),
        "--c-array".into(),
        w("model.h"),
    ];
    export.extend(network.export_args().iter().map(|a| a.to_string()));
    let export: Vec<&str> = export.iter().map(String::as_str).collect();
    let json = step("export the blob", &calib, &export)?;
    std::fs::write(work.join("export.json"), json).map_err(|e| e.to_string())?;
    let rows = rows.to_string();
    step(
        "record the stream",
        &calib,
        &[
            "record",
            "--run",
            &w("run"),
            "--blob",
            &w("model.blob"),
            "--rows",
            &rows,
            "--out",
            &w("stream"),
        ],
    )?;
    // The stream's files beside the blob, where the firmware build and the golden copy look.
    for f in ["input.bin", "expected.txt"] {
        std::fs::rename(work.join("stream").join(f), work.join(f))
            .map_err(|e| format!("{}: {e}", work.join(f).display()))?;
    }
    Ok(())
}

/// Where the golden assets of firmware-core's own test live.
pub fn golden_dir() -> PathBuf {
    crate::workspace_root().join("firmware-core/tests/golden")
}

/// `cargo xtask golden`: regenerates firmware-core's golden blob, recording and expected
/// outputs (the `tiny` preset, 300 samples), so that the core's tests check `push` bit for
/// bit without burn. The same inputs give the same bytes; run it only when the blob format or
/// the engine's arithmetic changes on purpose, and commit the result.
pub fn golden() -> Result<(), String> {
    run(
        "build calib (release)",
        cargo().args(["build", "--release", "-p", "calib"]),
    )?;
    let work = absolute(&target_dir()).join("golden-work");
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).map_err(|e| format!("{}: {e}", work.display()))?;
    assets("tiny", Network::Dense, &work, 300)?;
    let dir = golden_dir();
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    for f in ["model.blob", "input.bin", "expected.txt"] {
        std::fs::copy(work.join(f), dir.join(f))
            .map_err(|e| format!("{}: {e}", dir.join(f).display()))?;
    }
    eprintln!("wrote {}", dir.display());
    Ok(())
}

/// Builds, runs and checks the firmware for `preset` (`edge` or `paper`).
/// QEMU's options for the emulated Cortex-M4 (before `-kernel ELF`): the board, semihosting
/// for the output, and one instruction per virtual nanosecond.
pub const QEMU_ARGS: [&str; 9] = [
    "-cpu",
    "cortex-m4",
    "-machine",
    "mps2-an386",
    "-nographic",
    "-semihosting-config",
    "enable=on,target=native",
    "-icount",
    "shift=0",
];

/// The Rust firmware's ELF file, as the last `firmware` build left it.
pub fn rust_elf() -> PathBuf {
    absolute(&target_dir())
        .join("firmware-m4")
        .join(MCU_TARGET)
        .join("release/firmware-m4")
}

/// Runs `elf` on the emulated Cortex-M4 for at most `seconds`; returns how it ended and its
/// semihosting output.
fn run_in_qemu(elf: &Path, seconds: u32) -> Result<(std::process::Output, String), String> {
    let o = Command::new("timeout")
        .arg(seconds.to_string())
        .arg("qemu-system-arm")
        .args(QEMU_ARGS)
        .arg("-kernel")
        .arg(elf)
        .output()
        .map_err(|e| format!("could not start qemu-system-arm: {e}"))?;
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    Ok((o, stdout))
}

/// The on-chip kernel test (`targets/cortex-m4/src/bin/kernels.rs`): the core's Cortex-M4
/// dot-product kernels against its portable loops on random cases, in QEMU; fails when a
/// kernel differs or when the test's deliberately broken kernel goes uncaught.
pub fn kernel_test() -> Result<(), String> {
    crate::ensure_rustup("target", MCU_TARGET)?;
    ensure_qemu()?;
    let fw_dir = crate::workspace_root().join("targets/cortex-m4");
    let fw_target = absolute(&target_dir()).join("firmware-m4");
    let bin = ["--release", "--bin", "kernels", "--features", "kernel-test"];
    for (step, cmd, tool) in [
        (
            "clippy on the kernel test (warnings are errors)",
            "clippy",
            &["--", "-D", "warnings"][..],
        ),
        (
            "the on-chip kernel test for the Cortex-M4 (release)",
            "build",
            &[][..],
        ),
    ] {
        run(
            step,
            cargo()
                .current_dir(&fw_dir)
                .env("CARGO_TARGET_DIR", &fw_target)
                .arg(cmd)
                .args(bin)
                .args(tool),
        )?;
    }
    let elf = fw_target.join(MCU_TARGET).join("release/kernels");
    let (o, stdout) = run_in_qemu(&elf, 300)?;
    for line in stdout.lines() {
        eprintln!("    {line}");
    }
    if !o.status.success() {
        return Err(format!("the kernel test failed in QEMU ({})", o.status));
    }
    Ok(())
}

/// Which program runs the engine on the emulated chip.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Program {
    /// `targets/cortex-m4`: Rust, the `firmware-core` crate linked directly.
    Rust,
    /// `targets/c-example`: C, through the static library and header of `targets/c-abi`.
    C,
}

/// Builds `program` for `preset` with the assets in `work` embedded; returns its ELF file.
fn build_program(program: Program, preset: &str, work: &Path) -> Result<PathBuf, String> {
    if program == Program::C {
        return crate::c_abi::build_example(preset, work);
    }
    let w = |p: &str| work.join(p).to_string_lossy().into_owned();
    let fw_dir = crate::workspace_root().join("targets/cortex-m4");
    let fw_target = absolute(&target_dir()).join("firmware-m4");
    // `cargo <args> [--features paper] [-- <tool args>]` in the firmware's folder.
    let firmware_cargo = |args: &[&str], tool_args: &[&str]| {
        let mut c = cargo();
        c.current_dir(&fw_dir)
            .args(args)
            .env("CARGO_TARGET_DIR", &fw_target)
            .env("FIRMWARE_BLOB", w("model.blob"))
            .env("FIRMWARE_INPUT", w("input.bin"));
        if preset == "paper" {
            c.args(["--features", "paper"]);
        }
        if !tool_args.is_empty() {
            c.arg("--").args(tool_args);
        }
        c
    };
    run(
        "clippy on the firmware (warnings are errors)",
        &mut firmware_cargo(&["clippy", "--release"], &["-D", "warnings"]),
    )?;
    run(
        "firmware for the Cortex-M4 (release; links only without panic paths)",
        &mut firmware_cargo(&["build", "--release"], &[]),
    )?;
    Ok(rust_elf())
}

/// Multiply-accumulates per step of the blob in `work` and the bytes of its layers as dense
/// f32, from `calib inspect --json`.
fn inspected(work: &Path) -> Result<(u64, u64), String> {
    let o = Command::new(host_bin("calib"))
        .args(["--json", "inspect"])
        .arg(work.join("model.blob"))
        .output()
        .map_err(|e| format!("calib inspect: {e}"))?;
    let v: serde_json::Value =
        serde_json::from_slice(&o.stdout).map_err(|e| format!("calib inspect --json: {e}"))?;
    let field = |k: &str| {
        v[k].as_u64()
            .ok_or_else(|| format!("calib inspect --json gave no {k}"))
    };
    Ok((field("macs_per_step")?, field("f32_dense_bytes")?))
}

pub fn firmware(preset: &str, program: Program, network: Network) -> Result<Figures, String> {
    if !matches!(preset, "edge" | "paper" | "tiny") {
        return Err(format!("unknown preset {preset:?}: edge, paper or tiny"));
    }
    crate::ensure_rustup("target", MCU_TARGET)?;
    ensure_qemu()?;
    run(
        "build calib (release)",
        cargo().args(["build", "--release", "-p", "calib"]),
    )?;
    let suffix = format!(
        "{}{}",
        if program == Program::C { "-c" } else { "" },
        if network == Network::Dense {
            "-dense"
        } else {
            ""
        }
    );
    let work = absolute(&target_dir())
        .join("firmware-work")
        .join(format!("{preset}{suffix}"));
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).map_err(|e| format!("{}: {e}", work.display()))?;
    eprintln!(
        "==> firmware assets for the {preset} preset in {}",
        work.display()
    );
    // Long enough that most steps run warmed up (the decoupling detector's low-pass: 64-256).
    let rows = if preset == "paper" { 320 } else { 1000 };
    assets(preset, network, &work, rows)?;
    let elf = build_program(program, preset, &work)?;
    eprintln!("==> QEMU mps2-an386 (cortex-m4, -icount shift=0)");
    let (o, stdout) = run_in_qemu(&elf, 900)?;
    std::fs::write(work.join("firmware.txt"), &stdout).map_err(|e| e.to_string())?;
    if !o.status.success() {
        return Err(format!(
            "the firmware failed in QEMU ({}): {}",
            o.status,
            stdout.lines().rev().take(3).collect::<Vec<_>>().join(" | ")
        ));
    }
    let expected = std::fs::read_to_string(work.join("expected.txt")).map_err(|e| e.to_string())?;
    let samples = compare(&stdout, &expected)?;
    // The comparison must catch a difference: alter one expected output and check it does.
    let altered: String = expected
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == samples / 2 {
                format!("{l}1\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    if compare(&stdout, &altered).is_ok() {
        return Err("the comparison did not catch a deliberately altered output".into());
    }
    eprintln!("    {samples} outputs bit-identical to the host engine (an altered one is caught)");
    let mut ticks: Vec<u64> = stdout
        .lines()
        .filter(|l| l.starts_with("o ") || l.starts_with("e "))
        .filter_map(|l| l.rsplit(' ').next()?.parse().ok())
        .collect();
    ticks.sort_unstable();
    let instr: Vec<u64> = ticks.iter().map(|t| t * INSTRUCTIONS_PER_TICK).collect();
    let median = instr.get(instr.len() / 2).copied().unwrap_or(0);
    let (stack_load, stack_run) = stdout
        .lines()
        .find_map(|l| {
            let mut f = l.strip_prefix("stack ")?.split(' ');
            Some((
                f.next()?.parse::<u64>().ok()?,
                f.next()?.parse::<u64>().ok()?,
            ))
        })
        .ok_or("the firmware did not report its stack")?;
    let elf_bytes = std::fs::read(&elf).map_err(|e| e.to_string())?;
    let sections = section_sizes(&elf_bytes)?;
    let size = |names: &[&str]| -> u64 {
        sections
            .iter()
            .filter(|(n, _)| names.contains(&n.as_str()))
            .map(|(_, s)| s)
            .sum()
    };
    let file_len = |p: &str| std::fs::metadata(work.join(p)).map_or(0, |m| m.len());
    let (macs, f32_dense_bytes) = inspected(&work)?;
    let exported: serde_json::Value = std::fs::read(work.join("export.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    let run_f32_bytes = exported["compression"]["run_f32_bytes"]
        .as_u64()
        .unwrap_or(f32_dense_bytes);
    Ok(Figures {
        preset: preset.to_string(),
        network,
        run_f32_bytes,
        program,
        samples,
        bit_exact: true,
        instructions_per_step: median,
        instructions_per_step_max: instr.last().copied().unwrap_or(0),
        instructions_per_step_mean: instr.iter().sum::<u64>() as f64 / instr.len().max(1) as f64,
        macs_per_step: macs,
        instructions_per_mac: median as f64 / macs.max(1) as f64,
        smlad_floor_instructions: macs.div_ceil(2),
        ms_per_step_estimate: median as f64 * ASSUMED_CPI / CLOCK_HZ * 1e3,
        flash_bytes: size(&[".vector_table", ".text", ".rodata", ".data"]),
        blob_bytes: file_len("model.blob"),
        f32_dense_bytes,
        stream_bytes: file_len("input.bin"),
        static_ram_bytes: size(&[".data", ".bss", ".uninit"]),
        stack_bytes: stack_load.max(stack_run),
        stack_bytes_streaming: stack_run,
        stack_bytes_loading: stack_load,
    })
}

impl Figures {
    /// The human-readable summary.
    pub fn text(&self) -> String {
        format!(
            "{} firmware ({} preset, {:?} network) in QEMU: {} outputs bit-exact; {} instructions per step median \
             (max {}, mean {:.0}; about {:.1} ms at {:.0} MHz with CPI {ASSUMED_CPI}); {} multiply-accumulates \
             per step, {:.2} instructions each (SMLAD floor {} instructions); flash {} B \
             (blob {} B, recorded stream {} B); static RAM {} B; stack {} B while loading, {} B while streaming",
            match self.program {
                Program::Rust => "Rust",
                Program::C => "C",
            },
            self.preset,
            self.network,
            self.samples,
            self.instructions_per_step,
            self.instructions_per_step_max,
            self.instructions_per_step_mean,
            self.ms_per_step_estimate,
            CLOCK_HZ / 1e6,
            self.macs_per_step,
            self.instructions_per_mac,
            self.smlad_floor_instructions,
            self.flash_bytes,
            self.blob_bytes,
            self.stream_bytes,
            self.static_ram_bytes,
            self.stack_bytes_loading,
            self.stack_bytes_streaming,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FIRMWARE: &str =
        "overhead 0\no 0 100 -2 0 0 12000\no 1 101 -3 1 0 11000\ne 2 1 6\nstack 10 20\ndone 3\n";
    const HOST: &str = "o 0 100 -2 0 0\no 1 101 -3 1 0\ne 2 1\n";

    #[test]
    fn equal_outputs_pass_and_any_altered_one_fails() {
        assert_eq!(compare(FIRMWARE, HOST), Ok(3));
        assert!(compare(FIRMWARE, &HOST.replace("101", "102")).is_err());
        assert!(compare(FIRMWARE, &HOST.replace("-3 1 0", "-3 2 0")).is_err());
        assert!(compare(FIRMWARE, &HOST.replace("e 2 1", "e 2 4")).is_err());
        // A missing or extra line is a difference too.
        assert!(compare(FIRMWARE, "o 0 100 -2 0 0\no 1 101 -3 1 0\n").is_err());
        assert!(compare(FIRMWARE, &format!("{HOST}o 3 1 1 1 0\n")).is_err());
    }

    #[test]
    fn elf_section_sizes_are_read() {
        assert!(section_sizes(b"not an elf").is_err());
        // The test binary itself is a 64-bit ELF: refused as not 32-bit, not misread.
        let me = std::fs::read(std::env::current_exe().unwrap()).unwrap();
        assert!(section_sizes(&me).is_err());
    }
}
