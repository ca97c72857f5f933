//! `cargo xtask <task>`: the project's automation, in Rust so it runs wherever cargo does.
//!
//! `cargo xtask test` is the one command that checks everything (it is what `.ci/run`
//! calls): formatting, clippy with warnings as errors, every workspace test in release
//! (the tests train small models, which debug builds make needlessly slow), and the
//! firmware core built for the Cortex-M4 target with no std and no alloc, and the firmware
//! run in QEMU and compared bit for bit with the host engine ([`firmware`]). Tools that are
//! missing (rustfmt, clippy, the thumbv7em target, QEMU) are installed, and the install is said.

use std::process::{Command, ExitCode};
use std::time::Instant;

mod bench;
mod bench_fleet;
mod bench_predict;
mod bench_short;
mod c_abi;
mod datasheet;
mod firmware;
mod kills;
mod profile;
mod uci_cuts;

/// `cargo doc` of the libraries whose documentation the test command checks.
const DOCUMENTED: [&str; 8] = [
    "doc",
    "--no-deps",
    "-p",
    "firmware-core",
    "-p",
    "host-trainer",
    "-p",
    "export",
];

/// The MCU target the firmware core must build for.
const MCU_TARGET: &str = "thumbv7em-none-eabihf";

fn cargo() -> Command {
    Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
}

fn run(step: &str, cmd: &mut Command) -> Result<(), String> {
    eprintln!("==> {step}");
    let started = Instant::now();
    let status = cmd
        .status()
        .map_err(|e| format!("{step}: could not start {:?}: {e}", cmd.get_program()))?;
    eprintln!(
        "    {step}: {} in {:.1} s",
        if status.success() { "ok" } else { "FAILED" },
        started.elapsed().as_secs_f64()
    );
    if status.success() {
        Ok(())
    } else {
        Err(format!("{step} failed ({status})"))
    }
}

fn rustup_lists(args: &[&str], wanted: &str) -> bool {
    Command::new("rustup")
        .args(args)
        .output()
        .map(|o| {
            String::from_utf8_lossy(&o.stdout)
                .lines()
                .any(|l| l.starts_with(wanted))
        })
        .unwrap_or(false)
}

/// Installs a rustup component or target when it is missing.
fn ensure_rustup(kind: &str, name: &str) -> Result<(), String> {
    let list: &[&str] = if kind == "target" {
        &["target", "list", "--installed"]
    } else {
        &["component", "list", "--installed"]
    };
    if rustup_lists(list, name) {
        return Ok(());
    }
    eprintln!("==> {name} is missing: installing it with rustup");
    run(
        &format!("rustup {kind} add {name}"),
        Command::new("rustup").args([kind, "add", name]),
    )
}

fn test() -> Result<(), String> {
    ensure_rustup("component", "rustfmt")?;
    ensure_rustup("component", "clippy")?;
    ensure_rustup("target", MCU_TARGET)?;
    run(
        "format check",
        cargo().args(["fmt", "--all", "--", "--check"]),
    )?;
    run(
        "format check of the firmware (targets/cortex-m4)",
        cargo().args([
            "fmt",
            "--manifest-path",
            "targets/cortex-m4/Cargo.toml",
            "--",
            "--check",
        ]),
    )?;
    run(
        "format check of the board package (targets/nucleo-f411re)",
        cargo().args([
            "fmt",
            "--manifest-path",
            "targets/nucleo-f411re/Cargo.toml",
            "--",
            "--check",
        ]),
    )?;
    run(
        "format check of the C interface (targets/c-abi)",
        cargo().args([
            "fmt",
            "--manifest-path",
            "targets/c-abi/Cargo.toml",
            "--",
            "--check",
        ]),
    )?;
    run(
        "clippy (warnings are errors)",
        cargo().args([
            "clippy",
            "--workspace",
            "--all-targets",
            "--release",
            "--",
            "-D",
            "warnings",
        ]),
    )?;
    run(
        "firmware-core for the MCU (no std, no alloc)",
        cargo().args([
            "build",
            "--release",
            "-p",
            "firmware-core",
            "--target",
            MCU_TARGET,
        ]),
    )?;
    run(
        "firmware-core for the MCU with defmt",
        cargo().args([
            "build",
            "--release",
            "-p",
            "firmware-core",
            "--features",
            "defmt",
            "--target",
            MCU_TARGET,
        ]),
    )?;
    run(
        "the libraries' documentation: firmware-core, host-trainer, export (rustdoc warnings, broken links, are errors)",
        cargo().args(DOCUMENTED).env("RUSTDOCFLAGS", "-D warnings"),
    )?;
    board_package()?;
    eprintln!("==> the dot-product kernels on the Cortex-M4 (QEMU)");
    firmware::kernel_test()?;
    eprintln!("==> the C header is current");
    c_abi::check_header()?;
    run(
        "workspace tests (release)",
        cargo().args(["test", "--workspace", "--release"]),
    )?;
    // The fleet on a real scheduler: the test starts and stops its own one-node cluster.
    firmware::ensure_apt("munged", "munge")?;
    // (sbatch --version needs a cluster's configuration; the daemons print theirs without.)
    firmware::ensure_apt_probed("slurmctld", "-V", "slurm-wlm")?;
    firmware::ensure_apt("chromium", "chromium")?;
    run(
        "a fleet on a real one-node Slurm cluster (munged, slurmctld, slurmd), its report in headless Chromium",
        cargo().args([
            "test",
            "--release",
            "-p",
            "calib",
            "--test",
            "fleet",
            "--",
            "--ignored",
        ]),
    )?;
    let figures = firmware::firmware("edge", firmware::Program::Rust, firmware::Network::Student)?;
    eprintln!("{}", figures.text());
    firmware::within_budget(&figures)?;
    let figures = firmware::firmware("edge", firmware::Program::C, firmware::Network::Student)?;
    eprintln!("{}", figures.text());
    eprintln!("all checks passed");
    Ok(())
}

/// Builds the real-board package (`targets/nucleo-f411re`) with clippy: it must compile and
/// link (no board here to run it on).
fn board_package() -> Result<(), String> {
    let dir = workspace_root().join("targets/nucleo-f411re");
    let target = firmware::absolute(&firmware::target_dir()).join("nucleo-f411re");
    for (step, args) in [
        (
            "clippy on the board package (warnings are errors)",
            &["clippy", "--release", "--", "-D", "warnings"][..],
        ),
        (
            "the board package for the NUCLEO-F411RE (release, links)",
            &["build", "--release"][..],
        ),
    ] {
        run(
            step,
            cargo()
                .current_dir(&dir)
                .env("CARGO_TARGET_DIR", &target)
                .args(args),
        )?;
    }
    Ok(())
}

/// Times `calib simulate` on the full default plant, `runs` times, and reports
/// the median, min and max wall time (each run writes all six CSVs to a fresh folder).
fn bench_sim(runs: usize) -> Result<(), String> {
    run(
        "build calib (release)",
        cargo().args(["build", "--release", "-p", "calib"]),
    )?;
    let target = std::env::var("CARGO_TARGET_DIR").unwrap_or_else(|_| "target".into());
    let bin = std::path::Path::new(&target).join("release/calib");
    let out = std::env::temp_dir().join(format!("calib-bench-sim-{}", std::process::id()));
    let mut times = Vec::with_capacity(runs);
    for i in 0..runs {
        let _ = std::fs::remove_dir_all(&out);
        let started = Instant::now();
        let o = Command::new(&bin)
            .args(["simulate", "--out"])
            .arg(&out)
            .output()
            .map_err(|e| format!("could not start {}: {e}", bin.display()))?;
        let secs = started.elapsed().as_secs_f64();
        if !o.status.success() {
            return Err(format!(
                "simulate failed: {}",
                String::from_utf8_lossy(&o.stderr)
            ));
        }
        eprintln!("    run {}/{runs}: {secs:.3} s", i + 1);
        times.push(secs);
    }
    let _ = std::fs::remove_dir_all(&out);
    times.sort_by(f64::total_cmp);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "simulate full default plant (S 72 h + 5 x 24 h, 345,600 samples, 6 CSVs): median {:.3} s, min {:.3} s, max {:.3} s over {runs} runs on {cores} cores",
        times[times.len() / 2],
        times[0],
        times[times.len() - 1]
    );
    Ok(())
}

/// The workspace root. `cargo run` sets `CARGO_MANIFEST_DIR` for the program it runs, so this
/// is the checkout being worked on even when the build cache is shared with another checkout
/// (the compile-time value would be the path the binary was first built from).
pub fn workspace_root() -> std::path::PathBuf {
    let xtask = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    xtask.join("..")
}

/// `c-lib`'s options: target, presets, output folder.
fn c_lib_args(args: &[String]) -> Result<(String, String, std::path::PathBuf), String> {
    let mut target = MCU_TARGET.to_string();
    let mut presets = "edge".to_string();
    let mut out = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || {
            it.next()
                .cloned()
                .ok_or_else(|| format!("c-lib: {a} needs a value\n\n{HELP}"))
        };
        match a.as_str() {
            "--target" => target = value()?,
            "--preset" => presets = value()?,
            "--out" => out = Some(std::path::PathBuf::from(value()?)),
            other => return Err(format!("c-lib: unknown option {other:?}\n\n{HELP}")),
        }
    }
    let out = out.ok_or_else(|| format!("c-lib: --out DIR is required\n\n{HELP}"))?;
    Ok((target, presets, out))
}

const HELP: &str = "usage: cargo xtask <task>

tasks:
  test             every check: fmt, clippy -D warnings, the firmware core for
                   thumbv7em-none-eabihf, the dot-product kernels tested on the Cortex-M4 in
                   QEMU, all workspace tests in release, a fleet on a real one-node Slurm
                   cluster, the firmware (Rust and C) bit-exact in QEMU; installs missing rustup
                   components, targets, QEMU, munge, slurm-wlm and chromium
  bench-sim [N]    time simulating the full default plant N times (default 5)
  bench-fleet [N] [--target-hours H] [--jobs J]
                   a simulated fleet of N units (default 100, 24 h, 2 workers) through plan,
                   source, a local pool and report: units per hour, median seconds per stage
  bench-short [--quick]
                   short cuts of the real UCI record (four gases, hourly windows of 150, 240
                   and 504 rows, daily means) trained and evaluated with the defaults: what
                   ships against the best classical correction on test, interval coverage
  bench-predict [GB]  calib predict on a CSV of about GB gigabytes (default 1): rows/s, peak memory
  kills [N] [--seed S]
                   train a small run straight, then N times (default 100) SIGKILL the same
                   training at seeded random times and resume it to the end; every exported
                   blob must equal the straight run's byte for byte
  fuzz [--execs N] [--seed S]
                   the seeded fuzz campaign of tests/tests/fuzz.rs at length (default
                   1,000,000 executions, seed 1): mutated blobs (raw, payload with valid
                   CRCs, header dimensions) through load and push, mutated CSVs through the
                   reader; any panic fails and its input is saved in the target folder
  c-lib --out DIR [--target T] [--preset edge|paper|edge,paper]
                   the C interface for your own firmware: libcalib.a and calib.h into DIR,
                   for T (default thumbv7em-none-eabihf; also thumbv7em-none-eabi,
                   thumbv8m.main-none-eabi[hf] with the DSP kernels, thumbv7m-none-eabi and
                   thumbv6m-none-eabi without), with the engines of the presets (default edge)
  golden           regenerate firmware-core/tests/golden (a tiny blob, a recording, the host
                   engine's outputs) for the core's own bit-exact test
  firmware [--preset edge|paper|tiny] [--c] [--json]
                   build targets/cortex-m4 (or, with --c, the C example targets/c-example
                   through the C interface targets/c-abi, with arm-none-eabi-gcc) with a
                   freshly exported blob and a recorded stream, run it in QEMU (QEMU and the
                   compiler installed with apt-get when missing), check every output against
                   the host engine bit for bit, and report instructions per step,
                   multiply-accumulates, flash, static RAM and stack
  datasheet [--json] [--write]
                   run the firmware of every preset (tiny, edge, paper) in QEMU, bit-exact,
                   and print the datasheet table: flash, static RAM, stack peak,
                   instructions per step, multiply-accumulates, instructions per MAC and
                   the SMLAD floor, blob size, f32/blob; --write puts it into the README
  profile [--preset edge|paper|tiny]
                   build and run the preset's firmware (as `firmware`), then run it again
                   under QEMU's block trace for about 30 steps and print the instructions per
                   function, largest first
  c-header         regenerate targets/c-abi/include/calib.h from targets/c-abi/src/lib.rs
                   (cbindgen); the test command fails when the checked-in copy differs";

/// `firmware`'s options: `--preset P` (default edge), `--c` and `--json`; anything else is
/// refused.
fn firmware_args(
    args: &[String],
) -> Result<(&str, firmware::Program, firmware::Network, bool), String> {
    let (mut preset, mut program, mut json) = ("edge", firmware::Program::Rust, false);
    let mut network = firmware::Network::Student;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--json" => json = true,
            "--c" => program = firmware::Program::C,
            "--dense" => network = firmware::Network::Dense,
            "--preset" => {
                preset = it
                    .next()
                    .ok_or(format!("--preset takes edge, paper or tiny\n\n{HELP}"))?
                    .as_str()
            }
            other => return Err(format!("firmware: unknown option {other:?}\n\n{HELP}")),
        }
    }
    Ok((preset, program, network, json))
}

/// `fuzz`'s options: `--execs N` (default 1,000,000) and `--seed S` (default 1).
fn fuzz_args(args: &[String]) -> Result<(u64, u64), String> {
    let (mut execs, mut seed) = (1_000_000u64, 1u64);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let value = |it: &mut std::slice::Iter<'_, String>| -> Result<u64, String> {
            it.next()
                .and_then(|s| s.parse().ok())
                .ok_or(format!("fuzz: {a} takes a number\n\n{HELP}"))
        };
        match a.as_str() {
            "--execs" => execs = value(&mut it)?,
            "--seed" => seed = value(&mut it)?,
            other => return Err(format!("fuzz: unknown option {other:?}\n\n{HELP}")),
        }
    }
    Ok((execs, seed))
}

/// `kills`' options: a number of runs (default 100) and `--seed S` (default 0).
fn kills_args(args: &[String]) -> Result<(usize, u64), String> {
    let (mut n, mut seed) = (100, 0);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--seed" => {
                seed = it
                    .next()
                    .and_then(|s| s.parse().ok())
                    .ok_or(format!("--seed takes a number\n\n{HELP}"))?
            }
            other => {
                n = other.parse().ok().filter(|&n| n > 0).ok_or(format!(
                    "kills: {other:?} is not a positive number of runs\n\n{HELP}"
                ))?
            }
        }
    }
    Ok((n, seed))
}

/// `bench-fleet N [--target-hours H] [--jobs J]`: (units, hours, jobs).
fn bench_fleet_args(args: &[String]) -> Result<(usize, f64, usize), String> {
    let bad = || format!("bench-fleet N [--target-hours H] [--jobs J]\n\n{HELP}");
    let mut it = args.iter();
    let n = match it.next().map(|n| n.parse::<usize>()) {
        None => 100,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => return Err(bad()),
    };
    let (mut hours, mut jobs) = (24.0, 2);
    while let Some(flag) = it.next() {
        let value = it.next().ok_or_else(bad)?;
        match flag.as_str() {
            "--target-hours" => hours = value.parse().map_err(|_| bad())?,
            "--jobs" => jobs = value.parse().map_err(|_| bad())?,
            _ => return Err(bad()),
        }
    }
    Ok((n, hours, jobs))
}

/// The fuzz campaign: `execs` seeded executions of the fuzz test.
fn fuzz(execs: u64, seed: u64) -> Result<(), String> {
    run(
        &format!("fuzz campaign: {execs} executions, seed {seed}"),
        cargo()
            .args([
                "test",
                "--release",
                "-p",
                "tests",
                "--test",
                "fuzz",
                "--",
                "--nocapture",
            ])
            .env("FUZZ_EXECS", execs.to_string())
            .env("FUZZ_SEED", seed.to_string()),
    )
}

fn main() -> ExitCode {
    let task = std::env::args().nth(1);
    let result = match task.as_deref() {
        Some("test") => test(),
        Some("bench-sim") => match std::env::args().nth(2).map(|n| n.parse::<usize>()) {
            None => bench_sim(5),
            Some(Ok(n)) if n > 0 => bench_sim(n),
            Some(_) => Err(format!(
                "bench-sim takes a positive number of runs\n\n{HELP}"
            )),
        },
        Some("bench-predict") => match std::env::args().nth(2).map(|n| n.parse::<f64>()) {
            None => bench_predict::bench_predict(1.0),
            Some(Ok(gb)) if gb > 0.0 => bench_predict::bench_predict(gb),
            Some(_) => Err(format!(
                "bench-predict takes a positive size in gigabytes\n\n{HELP}"
            )),
        },
        Some("bench-fleet") => {
            let args: Vec<String> = std::env::args().skip(2).collect();
            bench_fleet_args(&args)
                .and_then(|(n, hours, jobs)| bench_fleet::bench_fleet(n, hours, jobs))
        }
        Some("bench-short") => match std::env::args().nth(2).as_deref() {
            None => bench_short::bench_short(false),
            Some("--quick") => bench_short::bench_short(true),
            Some(other) => Err(format!("bench-short: unknown option {other:?}\n\n{HELP}")),
        },
        Some("golden") => firmware::golden(),
        Some("c-header") => c_abi::write_header(),
        Some("c-lib") => {
            let args: Vec<String> = std::env::args().skip(2).collect();
            c_lib_args(&args).and_then(|(target, presets, out)| {
                let presets: Vec<&str> = presets.split(',').collect();
                c_abi::c_lib(&target, &presets, &out).map(|_| ())
            })
        }
        Some("profile") => {
            let args: Vec<String> = std::env::args().skip(2).collect();
            match firmware_args(&args).and_then(|(preset, program, network, _)| {
                if program == firmware::Program::C {
                    return Err(format!("profile: --c is not supported\n\n{HELP}"));
                }
                firmware::firmware(preset, program, network)?;
                profile::profile(preset, 30)
            }) {
                Ok(()) => Ok(()),
                Err(e) => Err(e),
            }
        }
        Some("datasheet") => {
            let args: Vec<String> = std::env::args().skip(2).collect();
            let mut json = false;
            let mut write = false;
            let mut bad = None;
            for a in &args {
                match a.as_str() {
                    "--json" => json = true,
                    "--write" => write = true,
                    other => bad = Some(other.to_string()),
                }
            }
            match bad {
                Some(other) => Err(format!("datasheet: unknown option {other:?}\n\n{HELP}")),
                None => datasheet::datasheet(json, write),
            }
        }
        Some("fuzz") => {
            let args: Vec<String> = std::env::args().skip(2).collect();
            fuzz_args(&args).and_then(|(execs, seed)| fuzz(execs, seed))
        }
        Some("kills") => {
            let args: Vec<String> = std::env::args().skip(2).collect();
            kills_args(&args).and_then(|(n, seed)| {
                run(
                    "build calib (release)",
                    cargo().args(["build", "--release", "-p", "calib"]),
                )?;
                kills::kills(n, seed).map(|s| println!("{s}"))
            })
        }
        Some("firmware") => {
            let args: Vec<String> = std::env::args().skip(2).collect();
            match firmware_args(&args).and_then(|(preset, program, network, json)| {
                firmware::firmware(preset, program, network).map(|f| (f, json))
            }) {
                Ok((f, true)) => {
                    println!("{}", serde_json::to_string_pretty(&f).unwrap_or_default());
                    Ok(())
                }
                Ok((f, false)) => {
                    println!("{}", f.text());
                    Ok(())
                }
                Err(e) => Err(e),
            }
        }
        Some("-h" | "--help" | "help") | None => {
            println!("{HELP}");
            return ExitCode::SUCCESS;
        }
        Some(other) => Err(format!("unknown task {other:?}\n\n{HELP}")),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            // 2: the task was asked for wrongly; 1: it ran and a step failed.
            ExitCode::from(if e.contains(HELP) { 2 } else { 1 })
        }
    }
}
