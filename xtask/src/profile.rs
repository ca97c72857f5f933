//! `cargo xtask profile [--preset P] [--steps N]`: where the engine's instructions go on the
//! emulated Cortex-M4. Runs the last `cargo xtask firmware` build of the preset in QEMU with
//! its translation-block trace (`-d in_asm,exec,nochain`), stops after about `N` steps' worth
//! of log, and adds up the instructions executed per function (symbols from QEMU's own
//! `IN:` lines). Counts are exact for the part of the run traced; the log is streamed, not
//! kept (it grows by about 10 MB per step).

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

use crate::firmware::{QEMU_ARGS, rust_elf};

/// Instructions per function from a QEMU `in_asm,exec,nochain` log read from `log`, stopping
/// after `limit` executed blocks; largest first.
pub fn tally(log: impl BufRead, limit: u64) -> Vec<(String, u64)> {
    let mut blocks: HashMap<u32, (usize, u32)> = HashMap::new(); // pc -> (function, length)
    let mut names: Vec<String> = Vec::new();
    let mut executed: HashMap<u32, u64> = HashMap::new();
    let (mut name, mut start, mut len): (Option<usize>, Option<u32>, u32) = (None, None, 0);
    let mut seen = 0u64;
    for line in log.lines().map_while(Result::ok) {
        if let Some(sym) = line.strip_prefix("IN:") {
            let sym = sym.trim().to_string();
            let i = names.iter().position(|n| *n == sym).unwrap_or_else(|| {
                names.push(sym);
                names.len() - 1
            });
            (name, start, len) = (Some(i), None, 0);
        } else if let (Some(_), Some(hex)) = (name, line.strip_prefix("0x")) {
            if start.is_none() {
                start = hex.get(..8).and_then(|h| u32::from_str_radix(h, 16).ok());
            }
            len += 1;
        } else if line.starts_with("Trace") {
            if let (Some(n), Some(pc)) = (name.take(), start.take()) {
                blocks.insert(pc, (n, len));
            }
            let pc = line
                .split('[')
                .nth(1)
                .and_then(|f| f.split('/').nth(1))
                .and_then(|h| u32::from_str_radix(h, 16).ok());
            if let Some(pc) = pc {
                *executed.entry(pc).or_default() += 1;
            }
            seen += 1;
            if seen >= limit {
                break;
            }
        }
    }
    let mut per: HashMap<usize, u64> = HashMap::new();
    for (pc, n) in executed {
        if let Some(&(f, l)) = blocks.get(&pc) {
            *per.entry(f).or_default() += n * u64::from(l);
        }
    }
    let mut out: Vec<(String, u64)> = per
        .into_iter()
        .map(|(f, n)| (names[f].clone(), n))
        .collect();
    out.sort_by_key(|r| std::cmp::Reverse(r.1));
    out
}

/// Runs the profile and prints the top functions with their shares.
pub fn profile(preset: &str, steps: u64) -> Result<(), String> {
    let elf = rust_elf();
    if !Path::new(&elf).exists() {
        return Err(format!(
            "{} is missing: run `cargo xtask firmware --preset {preset}` first",
            elf.display()
        ));
    }
    let mut child = Command::new("qemu-system-arm")
        .args(QEMU_ARGS)
        .args(["-d", "in_asm,exec,nochain", "-D", "/dev/stderr", "-kernel"])
        .arg(&elf)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("could not start qemu-system-arm: {e}"))?;
    let log = child.stderr.take().ok_or("no QEMU log")?;
    // About 60,000 executed blocks per edge step (a block is a few instructions).
    let rows = tally(BufReader::new(log), steps.saturating_mul(60_000));
    let _ = child.kill();
    let _ = child.wait();
    let total: u64 = rows.iter().map(|r| r.1).sum();
    println!("{total} instructions traced ({preset} preset, about {steps} steps)");
    for (name, n) in rows.iter().take(20) {
        println!(
            "{:6.2} % {n:>12}  {name}",
            100.0 * *n as f64 / total.max(1) as f64
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_are_weighted_by_their_length_and_counted_per_execution() {
        let log = "----------------\nIN: f\n0x00000010:  1234  add r0, r0\n0x00000012:  1234  add r0, r0\n\nTrace 0: 0x0 [00000000/00000010/0/0] f\n----------------\nIN: g\n0x00000020:  1234  bx lr\n\nTrace 0: 0x0 [00000000/00000020/0/0] g\nTrace 0: 0x0 [00000000/00000010/0/0] f\n";
        let rows = tally(log.as_bytes(), u64::MAX);
        assert_eq!(rows, vec![("f".to_string(), 4), ("g".to_string(), 1)]);
        // The limit stops after that many executed blocks.
        assert_eq!(tally(log.as_bytes(), 1), vec![("f".to_string(), 2)]);
    }
}
