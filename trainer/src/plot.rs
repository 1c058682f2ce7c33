//! The loss curves as a PNG (plotters, bitmap backend): total loss black, action loss red,
//! prediction loss blue, log-scaled loss over iterations, with a grid line per decade. No
//! text is drawn: plotters' font rendering needs system fonts a server may lack; the numbers
//! are in `losses.csv` beside the plot.

use std::path::Path;

use plotters::prelude::*;

use crate::train::LossRow;

pub fn loss_curves(path: &Path, rows: &[LossRow]) -> Result<(), String> {
    // plotters picks the encoder from the extension, so the temporary name ends in .png too.
    let tmp = path.with_file_name(".loss.partial.png");
    draw(&tmp, rows).map_err(|e| format!("cannot draw the loss plot: {e}"))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("cannot rename {}: {e}", tmp.display()))
}

fn draw(path: &Path, rows: &[LossRow]) -> Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    type Column<'a> = &'a dyn Fn(&LossRow) -> f64;
    let series: [(Column, RGBColor); 3] =
        [(&|r| r.loss, BLACK), (&|r| r.action_loss, RED), (&|r| r.prediction_loss, BLUE)];
    let values = rows.iter().flat_map(|r| [r.loss, r.action_loss, r.prediction_loss]).filter(|v| *v > 0.0);
    let (lo, hi) = values.fold((f64::INFINITY, 0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (lo, hi) = if lo.is_finite() && hi > 0.0 {
        (10f64.powf(lo.log10().floor()), 10f64.powf(hi.log10().ceil().max(lo.log10().floor() + 1.0)))
    } else {
        (1e-3, 1.0)
    };
    let max_it = rows.last().map_or(1, |r| r.iteration.max(1));
    let area = root.margin(20, 20, 20, 20);
    let mut chart = ChartBuilder::on(&area).build_cartesian_2d(0u64..max_it, (lo..hi).log_scale())?;
    let plot = chart.plotting_area();
    plot.draw(&Rectangle::new([(0, lo), (max_it, hi)], ShapeStyle::from(&BLACK).stroke_width(1)))?;
    let mut decade = lo;
    while decade < hi {
        plot.draw(&PathElement::new(vec![(0, decade), (max_it, decade)], RGBColor(210, 210, 210)))?;
        decade *= 10.0;
    }
    for (get, colour) in series {
        let pts: Vec<(u64, f64)> = rows.iter().map(|r| (r.iteration, get(r))).filter(|p| p.1 > 0.0).collect();
        chart.draw_series(LineSeries::new(pts, ShapeStyle::from(&colour).stroke_width(2)))?;
    }
    root.present()?;
    Ok(())
}
