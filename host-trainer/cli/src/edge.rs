//! `export`, `inspect`, `verify`, `record`, `latency`: a finished run becomes an integer
//! blob for the firmware core, and the blob is checked and timed against the run. Also the
//! study's view of these (`EdgeMeasure`), so that the study calls the export library directly.

use std::path::{Path, PathBuf};

use export::build::{self, BuildReport, BuildRequest, MonitorsFit};
use export::inspect::{self, Inspection};
use export::verify::{self, VerifyReport};
use export::{ExportError, latency};
use host_trainer::files::write_bytes;
use host_trainer::outputs::OutputFolder;
use host_trainer::study::int_engine::{AlarmPoint, EdgeError, EdgeMeasure, LatencyPoint, Verified};
use serde::Serialize;

use crate::error::CliError;
use crate::output::Output;

/// `export`'s options: what to build, and where to write it.
#[derive(clap::Args)]
pub struct ExportArgs {
    #[command(flatten)]
    pub build: BuildRequest,
    #[command(flatten)]
    pub overwrite: crate::args::Overwrite,
    /// Blob file to write (written atomically).
    #[arg(long, display_order = 1)]
    pub out: PathBuf,
    /// Also write the blob as a C header: an aligned `calib_model_blob` array with its
    /// size, channel order, sampling interval and run id as defines (for C firmware
    /// linking `targets/c-abi`).
    #[arg(long, value_name = "HEADER", display_order = 8)]
    pub c_array: Option<PathBuf>,
}

impl ExportArgs {
    /// What `calib export --run RUN --out OUT` builds: the most compressed candidate within
    /// the default loss.
    pub fn default_for(run: &Path, out: &Path) -> Self {
        let mut args = ExportArgs::plain(run, out);
        args.build.dense = false;
        args
    }

    /// The blob of `run` into `out` as it is (see [`BuildRequest::of`]).
    pub fn plain(run: &Path, out: &Path) -> Self {
        ExportArgs {
            build: BuildRequest::of(run),
            overwrite: crate::args::Overwrite::default(),
            out: out.to_path_buf(),
            c_array: None,
        }
    }
}

/// Builds the blob of `args.build` and writes it atomically to `args.out`; returns its
/// inspection and what the build did.
pub fn write_blob(args: &ExportArgs) -> Result<(Inspection, BuildReport), CliError> {
    if let Some(line) = args.build.announce() {
        eprintln!("{line}");
    }
    let (bytes, report) = build::build_reported(&args.build)?;
    for line in report.lines() {
        eprintln!("{line}");
    }
    write_bytes(&args.out, &bytes)?;
    if let Some(header) = &args.c_array {
        let text = export::c_array::for_run(&args.build.run, &bytes)?;
        write_bytes(header, text.as_bytes())?;
    }
    let inspection = inspect::inspect_bytes(&bytes).map_err(|error| {
        CliError::Export(ExportError::Blob {
            path: args.out.clone(),
            error,
        })
    })?;
    Ok((inspection, report))
}

/// What `export` wrote.
#[derive(Serialize)]
struct Exported<'a> {
    blob: &'a Path,
    #[serde(skip_serializing_if = "Option::is_none")]
    c_array: Option<&'a Path>,
    #[serde(flatten)]
    inspection: &'a Inspection,
    /// What the alarms were fitted on and expect.
    #[serde(skip_serializing_if = "Option::is_none")]
    monitors: Option<MonitorsFit>,
    /// Which network the blob carries, among which candidates, and why.
    #[serde(skip_serializing_if = "Option::is_none")]
    compression: Option<export::compress::Choice>,
    /// `--sweep`'s figure.
    #[serde(skip_serializing_if = "Option::is_none")]
    figure: Option<&'a Path>,
}

/// The network a blob carries and how much smaller it is than the run's f32 layers: the
/// compression's choice, or the run's own network (`--dense`, `--prune`).
pub fn shipped_network(
    compression: Option<&export::compress::Choice>,
    info: &Inspection,
) -> (String, f64) {
    match compression {
        Some(c) => (c.shipped().name.clone(), c.shipped().f32_ratio),
        None => (
            "run".into(),
            info.f32_dense_bytes as f64 / info.blob_bytes as f64,
        ),
    }
}

/// Where `export --sweep --out X.blob` draws its figure: `X.sweep.png`.
pub fn sweep_figure(blob: &Path) -> PathBuf {
    blob.with_extension("sweep.png")
}

/// `export`.
pub fn export_cmd(args: &ExportArgs, output: Output) -> Result<(), CliError> {
    let force = args.overwrite.force;
    OutputFolder::claim_file(&args.out, "export", force)?;
    if let Some(header) = &args.c_array {
        OutputFolder::claim_file(header, "export", force)?;
    }
    let figure = args.build.sweep.then(|| sweep_figure(&args.out));
    if let Some(png) = &figure {
        OutputFolder::claim_file(png, "export", force)?;
    }
    eprintln!(
        "export: building {} from {}",
        args.out.display(),
        args.build.run.display()
    );
    let (info, report) = write_blob(args)?;
    if let (Some(png), Some(c)) = (&figure, &report.compression) {
        c.figure(png, &args.build.run.display().to_string())?;
    }
    output.emit(
        &Exported {
            blob: &args.out,
            c_array: args.c_array.as_deref(),
            inspection: &info,
            monitors: report.monitors,
            compression: report.compression.clone(),
            figure: figure.as_deref(),
        },
        || {
            let (model, ratio) = shipped_network(report.compression.as_ref(), &info);
            if let Some(c) = report.compression.as_ref().filter(|_| args.build.sweep) {
                print!("{}", c.table());
            }
            println!(
                "wrote {} ({} bytes, {:.1}x smaller than the run's f32 layers, network: {model}, {:.1} % zero weights)",
                args.out.display(),
                info.blob_bytes,
                ratio,
                100.0 * info.sparsity
            );
            if let Some(h) = &args.c_array {
                println!("wrote {} (the blob as a C array)", h.display());
            }
            if let Some(png) = &figure {
                println!("wrote {} (size against accuracy per candidate)", png.display());
            }
        },
    );
    Ok(())
}

/// `inspect`, the channels named by `run` when given.
pub fn inspect(blob: &Path, run: Option<&Path>, output: Output) -> Result<(), CliError> {
    let mut info = inspect::inspect(blob)?;
    if let Some(run) = run {
        info = info.named_by(run, blob)?;
    }
    output.emit(&info, || print!("{}", info.table()));
    Ok(())
}

/// `verify`: the report (with the false alarms on held-out `streams`, the injected step
/// `step` units when given), and a failed check (exit 1) when a bound is missed.
pub fn verify_cmd(
    run: &Path,
    blob: &Path,
    (streams, step): (&[PathBuf], Option<f32>),
    output: Output,
) -> Result<(), CliError> {
    let r = verify::verify_with(run, blob, streams, step)?;
    output.emit(&r, || print!("{}", r.text()));
    passed(&r)
}

/// Ok when both accuracy bounds of `r` hold.
pub fn passed(r: &VerifyReport) -> Result<(), CliError> {
    if r.passed {
        Ok(())
    } else {
        Err(CliError::CheckFailed(format!(
            "verify: an accuracy bound is exceeded (RMSE ratio {:.4}, p99 |float - int| {:.4} against bound {:.4})",
            r.rmse_ratio, r.p99_abs_diff, r.p99_bound
        )))
    }
}

/// What `record` wrote.
#[derive(Serialize)]
struct Recorded<'a> {
    folder: &'a Path,
    samples: usize,
}

/// `record`.
pub fn record(
    run: &Path,
    blob: &Path,
    rows: usize,
    out: &Path,
    force: bool,
    output: Output,
) -> Result<(), CliError> {
    let mut folder = OutputFolder::claim(out, "record", force)?;
    folder.files(&export::record::FILES)?;
    let samples = export::record::record(run, blob, rows, out)?;
    output.emit(
        &Recorded {
            folder: out,
            samples,
        },
        || println!("recorded {samples} samples into {}", out.display()),
    );
    Ok(())
}

/// What `latency` measured.
#[derive(Serialize)]
struct Latency {
    #[serde(flatten)]
    step: latency::LatencyReport,
    windows: Vec<latency::WindowRow>,
}

/// `latency`: an engine step against the float model's full-window forward.
pub fn latency_cmd(run: &Path, blob: &Path, windows: bool, output: Output) -> Result<(), CliError> {
    let l = Latency {
        step: latency::bench(run, blob)?,
        windows: if windows {
            latency::windows(run, &|rf| eprintln!("  window {rf}: timed"))?
        } else {
            Vec::new()
        },
    };
    output.emit(&l, || {
        print!("{}", l.step.text());
        for row in &l.windows {
            println!(
                "  window {:>5}: int step {:>8.1} us, float full-window {:>9.1} us",
                row.window,
                row.int_step_ns_median / 1e3,
                row.float_window_ns_median / 1e3
            );
        }
    });
    Ok(())
}

/// The study's integer-engine figures, from the export library.
pub struct Edge;

impl EdgeMeasure for Edge {
    fn verify(&self, run: &Path, blob: &Path) -> Result<Verified, EdgeError> {
        write_blob(&ExportArgs::plain(run, blob))?;
        let r = verify::verify(run, blob)?;
        let point = |i: &verify::Injection| AlarmPoint {
            offset: f64::from(i.offset_spreads),
            injections: i.injections as u64,
            detected: i.detected as u64,
            delay_median: i.delay_median,
        };
        let mut sweep: Vec<AlarmPoint> = std::iter::once(&r.injected)
            .chain(&r.sweep)
            .map(point)
            .collect();
        sweep.sort_by(|a, b| a.offset.total_cmp(&b.offset));
        Ok(Verified {
            rmse_ratio: r.rmse_ratio,
            p99_abs_diff: r.p99_abs_diff,
            false_alarms_per_24h: r.false_alarms_per_24h,
            sweep,
        })
    }

    fn latency(&self, run: &Path) -> Result<Vec<LatencyPoint>, EdgeError> {
        Ok(
            latency::windows(run, &|rf| eprintln!("  window {rf}: timed"))?
                .iter()
                .map(|w| LatencyPoint {
                    window: w.window as u64,
                    float_ms: w.float_window_ns_median / 1e6,
                    int_us: w.int_step_ns_median / 1e3,
                })
                .collect(),
        )
    }
}
