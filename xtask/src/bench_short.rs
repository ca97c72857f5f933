//! `cargo xtask bench-short`: the product's promise measured where it is hardest, on short
//! cuts of the real UCI record with the defaults (`--labels all`, `--method auto`,
//! `--preset auto`): four gases (CO, NO2, NOx, benzene, each read from its own sensor), hourly
//! windows of 150, 240 and 504 rows spread over the target's eight months, and the daily means.
//! For each cut: what ships, its test RMSE over the best single classical correction's (the
//! oracle no selection can know), the network's, and the 90 % interval's test coverage; then the
//! summary a user asks for (how often and how far the shipped model trails the best line).

use std::path::Path;
use std::process::Command;

use crate::bench::median;
use crate::uci_cuts;

/// (name, the sensor read, the reference, the sensor's column after the two time columns).
const GASES: [(&str, &str, &str, usize); 4] = [
    ("co", "PT08_S1_CO", "CO_GT", 1),
    ("no2", "PT08_S4_NO2", "NO2_GT", 8),
    ("nox", "PT08_S3_NOx", "NOx_GT", 6),
    ("c6h6", "PT08_S2_NMHC", "C6H6_GT", 4),
];

/// Columns of the temperature and humidities every schema reads (after the time columns).
const AMBIENT: [usize; 3] = [10, 11, 12];

/// Hourly windows: (rows, first start, stride) over the target file: about a week, ten
/// days and three weeks of hourly co-location.
const WINDOWS: [(usize, usize, usize); 3] = [(150, 150, 600), (240, 300, 600), (504, 0, 600)];

/// Fewest valid hours a day of the daily cut needs.
const MIN_HOURS: usize = 18;

/// One cut's outcome, from its evaluation report.
struct Outcome {
    gas: &'static str,
    cut: String,
    chosen: String,
    shipped: f64,
    best: f64,
    best_name: String,
    neural: f64,
    coverage: f64,
}

fn schema(principal: &str, reference: &str) -> String {
    format!(
        "[columns]\ntime = [\"Date\", \"Time\"]\ntime_format = \"%d/%m/%Y %H:%M:%S\"\n\
         principal = \"{principal}\"\ntemperature = \"T\"\nauxiliary = [\"RH\", \"AH\"]\n\
         reference = \"{reference}\"\n\n[format]\nmissing = [\"-200\", \"\"]\n"
    )
}

fn write(path: &Path, text: &str) -> Result<(), String> {
    std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
}

fn read(path: &Path) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))
}

/// `calib train` then `calib evaluate --json` of one cut; its report.
fn run_cut(
    bin: &Path,
    source: &Path,
    target: &Path,
    schema: &Path,
    run: &Path,
) -> Result<serde_json::Value, String> {
    let s = |p: &Path| p.display().to_string();
    let calib = |args: &[String]| {
        let out = Command::new(bin)
            .args(args)
            .output()
            .map_err(|e| format!("{}: {e}", bin.display()))?;
        if out.status.success() {
            Ok(String::from_utf8_lossy(&out.stdout).into_owned())
        } else {
            Err(format!(
                "calib {} failed: {}",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr)
            ))
        }
    };
    let train = ["train", "--source", &s(source), "--target", &s(target)];
    let mut args: Vec<String> = train.iter().map(|a| a.to_string()).collect();
    args.extend(["--schema".into(), s(schema), "--out".into(), s(run)]);
    calib(&args)?;
    let report = calib(&["evaluate".into(), "--run".into(), s(run), "--json".into()])?;
    serde_json::from_str(&report).map_err(|e| format!("{}: report: {e}", run.display()))
}

fn outcome(gas: &'static str, cut: String, r: &serde_json::Value) -> Option<Outcome> {
    let num = |v: &serde_json::Value| v.as_f64();
    let (best_name, best) = r["baselines"]
        .as_object()?
        .iter()
        // The single corrections: the blend of some of them is a choice, not one of them.
        .filter(|(name, _)| {
            !["uncorrected", "classical_blend", "classical_stack"].contains(&name.as_str())
        })
        .filter_map(|(name, b)| Some((name.clone(), num(&b["rmse"])?)))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    Some(Outcome {
        gas,
        cut,
        chosen: r["chosen"].as_str()?.to_string(),
        shipped: num(&r["rmse"])?,
        best,
        best_name,
        neural: num(&r["neural"]["rmse"]).unwrap_or(f64::NAN),
        coverage: num(&r["interval"]["coverage"]).unwrap_or(f64::NAN),
    })
}

fn summary(outcomes: &[Outcome]) {
    let ratios: Vec<f64> = outcomes.iter().map(|o| o.shipped / o.best).collect();
    let count = |f: &dyn Fn(f64) -> bool| ratios.iter().filter(|&&r| f(r)).count();
    let worst = ratios.iter().copied().fold(f64::NAN, f64::max);
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    println!(
        "\n{} cuts: shipped / best classical median {:.3}, mean {mean:.3}, worst {worst:.3}; \
         {} at or below 1.000, {} above 1.02, {} above 1.05",
        ratios.len(),
        median(ratios.clone()),
        count(&|r| r <= 1.0 + 1e-9),
        count(&|r| r > 1.02),
        count(&|r| r > 1.05)
    );
    let nets: Vec<&Outcome> = outcomes
        .iter()
        .filter(|o| o.chosen.contains("neural"))
        .collect();
    let net_mean = nets.iter().map(|o| o.shipped / o.best).sum::<f64>() / nets.len().max(1) as f64;
    println!(
        "the network ships on {} cuts (mean ratio there {net_mean:.3}); the network alone is \
         below the best classical on {} of {}",
        nets.len(),
        outcomes.iter().filter(|o| o.neural < o.best).count(),
        outcomes.len()
    );
    let cov: Vec<f64> = outcomes.iter().map(|o| o.coverage).collect();
    let inside = cov.iter().filter(|&&c| (0.85..=0.95).contains(&c)).count();
    println!(
        "90 % interval coverage: median {:.1} %, {inside} of {} within 85-95 %",
        100.0 * median(cov.clone()),
        cov.len()
    );
}

/// Runs the benchmark with the release binary; `quick` keeps CO and NO2 only.
pub fn bench_short(quick: bool) -> Result<(), String> {
    let (work, bin) = crate::bench::calib_in_work_folder("bench-short")?;
    eprintln!("bench-short: cuts, runs and reports in {}", work.display());
    let uci = crate::workspace_root().join("tests/data/air-quality-uci");
    let (source, target) = (
        read(&uci.join("source.csv"))?,
        read(&uci.join("target.csv"))?,
    );
    let hourly_source = uci.join("source.csv");
    let target_rows = target.lines().count().saturating_sub(1);
    let gases = if quick { &GASES[..2] } else { &GASES[..] };
    let mut outcomes = Vec::new();
    println!(
        "{:<5} {:<16} {:<28} {:>10} {:>10} {:<22} {:>7} {:>7} {:>6}",
        "gas", "cut", "ships", "test", "best", "best classical", "ratio", "network", "cover"
    );
    for &(gas, principal, reference, column) in gases {
        let schema_path = work.join(format!("{gas}.toml"));
        write(&schema_path, &schema(principal, reference))?;
        let inputs: Vec<usize> = std::iter::once(column).chain(AMBIENT).collect();
        let daily_source = work.join(format!("{gas}-daily-source.csv"));
        let daily_target = work.join(format!("{gas}-daily-target.csv"));
        write(&daily_source, &uci_cuts::daily(&source, &inputs, MIN_HOURS))?;
        write(&daily_target, &uci_cuts::daily(&target, &inputs, MIN_HOURS))?;
        let mut cuts = vec![("daily".to_string(), daily_source, daily_target)];
        for (len, first, stride) in WINDOWS {
            for start in (first..target_rows.saturating_sub(len)).step_by(stride) {
                let path = work.join(format!("{gas}-{len}-{start}.csv"));
                write(&path, &uci_cuts::rows(&target, start, len))?;
                cuts.push((format!("{len} h from {start}"), hourly_source.clone(), path));
            }
        }
        for (cut, src, tgt) in cuts {
            let run = work.join(format!("run-{gas}-{}", cut.replace(' ', "-")));
            let report = match run_cut(&bin, &src, &tgt, &schema_path, &run) {
                Ok(r) => r,
                Err(e) => {
                    println!("{gas:<5} {cut:<16} FAILED: {e}");
                    continue;
                }
            };
            let Some(o) = outcome(gas, cut.clone(), &report) else {
                println!("{gas:<5} {cut:<16} no test references: left out");
                continue;
            };
            println!(
                "{:<5} {:<16} {:<28} {:>10.4} {:>10.4} {:<22} {:>7.3} {:>7.3} {:>5.1}%",
                o.gas,
                o.cut,
                o.chosen,
                o.shipped,
                o.best,
                o.best_name,
                o.shipped / o.best,
                o.neural / o.best,
                100.0 * o.coverage
            );
            outcomes.push(o);
        }
    }
    if outcomes.is_empty() {
        return Err("bench-short: no cut was measured".into());
    }
    summary(&outcomes);
    Ok(())
}
