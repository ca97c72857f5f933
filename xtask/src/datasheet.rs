//! `cargo xtask datasheet`: the figures a datasheet gives, per preset, measured, not typed:
//! each preset's firmware built and run in QEMU (`firmware`, bit-exact against the host), its
//! flash, static RAM, stack peak, instructions per step, multiply-accumulates and blob size
//! in one table; `--write` puts the table into the README between its markers.

use crate::firmware::{self, Figures, Network, Program};

/// The presets, smallest first.
pub const PRESETS: [&str; 3] = ["tiny", "edge", "paper"];
/// The README's markers around the table.
const BEGIN: &str = "<!-- datasheet -->";
const END: &str = "<!-- /datasheet -->";

/// Thousands separated by commas.
fn grouped(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// The Markdown table of `rows`.
pub fn table(rows: &[Figures]) -> String {
    let mut s = String::from(
        "| preset | network | flash B | static RAM B | stack B | instructions/step median | max | MACs/step | blob B | run's f32 / blob |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for f in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1}x |\n",
            f.preset,
            match f.network {
                Network::Student => "student",
                Network::Dense => "`--dense`",
            },
            grouped(f.flash_bytes),
            grouped(f.static_ram_bytes),
            grouped(f.stack_bytes),
            grouped(f.instructions_per_step),
            grouped(f.instructions_per_step_max),
            grouped(f.macs_per_step),
            grouped(f.blob_bytes),
            f.run_f32_bytes as f64 / f.blob_bytes.max(1) as f64,
        ));
    }
    s
}

/// `text` with the part between the markers replaced by `table`.
pub fn replace_between_markers(text: &str, table: &str) -> Result<String, String> {
    let (Some(a), Some(b)) = (text.find(BEGIN), text.find(END)) else {
        return Err(format!("the README has no {BEGIN} ... {END} markers"));
    };
    if b < a {
        return Err(format!("the README's {END} comes before {BEGIN}"));
    }
    Ok(format!("{}{BEGIN}\n{table}{}", &text[..a], &text[b..]))
}

/// Runs every preset and prints (or, with `write`, also puts into the README) the table.
pub fn datasheet(json: bool, write: bool) -> Result<(), String> {
    let rows = PRESETS
        .iter()
        .flat_map(|p| [Network::Student, Network::Dense].map(|n| (p, n)))
        .map(|(p, n)| firmware::firmware(p, Program::Rust, n))
        .collect::<Result<Vec<_>, _>>()?;
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&rows).map_err(|e| e.to_string())?
        );
    } else {
        print!("{}", table(&rows));
    }
    if write {
        let path = crate::workspace_root().join("README.md");
        let text =
            std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let new = replace_between_markers(&text, &table(&rows))?;
        std::fs::write(&path, new).map_err(|e| format!("{}: {e}", path.display()))?;
        eprintln!("wrote the table into {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_grouped_and_the_table_replaces_only_its_part() {
        assert_eq!(grouped(0), "0");
        assert_eq!(grouped(999), "999");
        assert_eq!(grouped(1000), "1,000");
        assert_eq!(grouped(1234567), "1,234,567");
        let text = format!("before\n{BEGIN}\nold table\n{END}\nafter\n");
        let new = replace_between_markers(&text, "| new |\n").unwrap();
        assert_eq!(new, format!("before\n{BEGIN}\n| new |\n{END}\nafter\n"));
        assert!(replace_between_markers("no markers", "x").is_err());
    }
}
