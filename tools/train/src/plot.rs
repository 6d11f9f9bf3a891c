//! Loss curves as a PNG (plotters).

use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::prelude::*;

use crate::loss::Terms;
use crate::train::Trained;

/// Log-scale loss terms per iteration (smoothed over 20 iterations) and the held-out RMSE.
pub fn loss_curves(path: &Path, tr: &Trained) -> Result<()> {
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let smooth = |f: &dyn Fn(usize) -> f64| -> Vec<(f64, f64)> {
        let w = 20;
        (0..tr.history.len())
            .step_by(w.min(tr.history.len()).max(1))
            .map(|i| {
                let end = (i + w).min(tr.history.len());
                let v = (i..end).map(f).sum::<f64>() / (end - i) as f64;
                (i as f64, v.max(1e-12))
            })
            .collect()
    };
    let mut series: Vec<(String, Vec<(f64, f64)>)> = vec![("total".into(), smooth(&|i| tr.history[i].total))];
    for (k, name) in Terms::NAMES.iter().enumerate() {
        series.push((name.to_string(), smooth(&|i| tr.history[i].terms.values()[k])));
    }
    series.push(("held-out RMSE".into(), tr.evals.iter().map(|e| (e.iteration as f64, e.rmse.max(1e-12))).collect()));
    let (lo, hi) = series
        .iter()
        .flat_map(|(_, s)| s.iter().map(|p| p.1))
        .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let x_max = tr.history.len().max(1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption("isochron-train: loss terms", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0f64..x_max, (lo * 0.8..hi * 1.25).log_scale())
        .map_err(|e| anyhow!("{e}"))?;
    chart.configure_mesh().x_desc("iteration").y_desc("value").draw().map_err(|e| anyhow!("{e}"))?;
    for (i, (name, pts)) in series.into_iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(pts, color.stroke_width(2)))
            .map_err(|e| anyhow!("{e}"))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}
