//! The compression figure `calib export --sweep` draws: every candidate blob's size against
//! its RMSE over the run's float model, on validation (what chose) and test (reported), with
//! the accepted loss as a line, so a reader sees what each byte saved costs.

use plotters::prelude::*;
use std::path::Path;

use crate::files::FileError;
use crate::plots::{BASELINE, Err, NETWORK, PRODUCT, bounds, register};

/// One candidate of the figure.
#[derive(Clone, Debug)]
pub struct ParetoPoint {
    /// Its name (`run`, `student d=8 w=4 r=4`).
    pub name: String,
    /// Blob bytes.
    pub bytes: f64,
    /// Validation RMSE over the run's float model.
    pub validation: f64,
    /// Test RMSE over the run's float model, when measured.
    pub test: Option<f64>,
    /// Whether it ships.
    pub shipped: bool,
}

/// Draws `points` into the PNG `path`, titled `title`, with the accepted ratio `1 + max_loss`.
pub fn pareto(
    path: &Path,
    title: &str,
    points: &[ParetoPoint],
    max_loss: f64,
) -> Result<(), FileError> {
    draw(path, title, points, max_loss).map_err(|e| FileError::Figure {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

fn draw(path: &Path, title: &str, points: &[ParetoPoint], max_loss: f64) -> Result<(), Err> {
    register();
    let kb = |p: &ParetoPoint| p.bytes / 1024.0;
    let ratios = points
        .iter()
        .flat_map(|p| std::iter::once(p.validation).chain(p.test))
        .chain([1.0, 1.0 + max_loss]);
    let (y0, y1) = bounds(ratios);
    let (x0, x1) = bounds(points.iter().map(kb).chain([0.0]));
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x0.max(0.0)..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("blob size (KiB)")
        .y_desc("RMSE / the run's float model's")
        .label_style(("sans-serif", 15))
        .draw()?;
    let limit = 1.0 + max_loss;
    chart
        .draw_series(LineSeries::new(
            [(x0.max(0.0), limit), (x1, limit)],
            BASELINE.stroke_width(2),
        ))?
        .label(format!("accepted loss ({:.1} %)", 100.0 * max_loss))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BASELINE));
    chart
        .draw_series(
            points
                .iter()
                .map(|p| Circle::new((kb(p), p.validation), 6, NETWORK.filled())),
        )?
        .label("validation (chooses)")
        .legend(|(x, y)| Circle::new((x + 10, y), 6, NETWORK.filled()));
    chart
        .draw_series(points.iter().filter_map(|p| {
            p.test
                .map(|t| TriangleMarker::new((kb(p), t), 7, BLACK.filled()))
        }))?
        .label("test (reported only)")
        .legend(|(x, y)| TriangleMarker::new((x + 10, y), 7, BLACK.filled()));
    chart
        .draw_series(
            points
                .iter()
                .filter(|p| p.shipped)
                .map(|p| Circle::new((kb(p), p.validation), 12, PRODUCT.stroke_width(3))),
        )?
        .label("shipped")
        .legend(|(x, y)| Circle::new((x + 10, y), 8, PRODUCT.stroke_width(3)));
    // Names beside their points, offset in pixels so that they cover no marker.
    chart.draw_series(points.iter().map(|p| {
        EmptyElement::at((kb(p), p.validation))
            + Text::new(p.name.clone(), (14, -20), ("sans-serif", 14))
    }))?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()?;
    root.present()?;
    Ok(())
}
