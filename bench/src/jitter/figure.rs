//! The figure of a case: both sides' latency histograms side by side.

use super::histogram::UsHistogram;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use rtarm_scenario::plot::ensure_font;
use std::path::Path;

const FONT: &str = rtarm_scenario::plot::FONT;
const SIZE_PX: (u32, u32) = (1400, 650);
const BLUE: RGBColor = RGBColor(31, 119, 180);
const ORANGE: RGBColor = RGBColor(255, 127, 14);
const RED: RGBColor = RGBColor(200, 0, 0);

/// 1, 2, 5 × 10^n at or above `v`.
fn nice_ceiling(v: f64) -> f64 {
    let mut p = 1.0;
    loop {
        for m in [1.0, 2.0, 5.0] {
            if m * p >= v {
                return m * p;
            }
        }
        p *= 10.0;
    }
}

/// The two latency distributions side by side: log-count histograms over a
/// log latency axis, the same axes in both panels.
pub fn write_plot(path: &Path, title: &str, daemon: &UsHistogram, cyclictest: &UsHistogram) -> anyhow::Result<()> {
    ensure_font()?;
    let top = daemon.max_us().max(cyclictest.max_us()).min(daemon.limit_us());
    let x_hi = nice_ceiling(top as f64 + 1.0).max(10.0);
    let peak = daemon.buckets().iter().chain(cyclictest.buckets()).copied().max().unwrap_or(1).max(1);
    let y_hi = nice_ceiling(peak as f64 * 2.0);
    let root = BitMapBackend::new(path, SIZE_PX).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, (FONT, 24))?;
    let panels = root.split_evenly((1, 2));
    panel(&panels[0], "controller (rtarm-daemon)", daemon, BLUE, x_hi, y_hi)?;
    panel(&panels[1], "cyclictest", cyclictest, ORANGE, x_hi, y_hi)?;
    root.present()?;
    Ok(())
}

fn panel(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    name: &str,
    h: &UsHistogram,
    color: RGBColor,
    x_hi: f64,
    y_hi: f64,
) -> anyhow::Result<()> {
    let x_lo = 0.5;
    let y_lo = 0.5;
    let mut chart = ChartBuilder::on(area)
        .caption(name, (FONT, 20))
        .margin(15)
        .margin_right(35)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d((x_lo..x_hi).log_scale(), (y_lo..y_hi).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("wake-up latency [µs] (log scale; bucket k = [k, k+1) µs)")
        .y_desc("count (log scale)")
        .x_label_formatter(&|v| format!("{v}"))
        .y_label_formatter(&|v| if *v >= 1.0 { format!("{v:.0}") } else { String::new() })
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .draw()?;
    let bars = h.buckets().iter().enumerate().filter(|(_, &c)| c > 0).map(|(k, &c)| {
        // At least 1 % of the value wide, so that a lone sample far out stays visible.
        let x0 = (k as f64).max(x_lo);
        let x1 = ((k + 1) as f64).max(x0 * 1.01);
        Rectangle::new([(x0, y_lo), (x1, c as f64)], color.filled())
    });
    chart.draw_series(bars)?;
    let p = h.percentiles();
    for (v, label) in [(p.p99_us, "p99"), (p.p999_us, "p99.9")] {
        if v > x_lo && v < x_hi {
            chart.draw_series(DashedLineSeries::new([(v, y_lo), (v, y_hi)], 6, 4, RED.stroke_width(1)))?;
            chart.draw_series(std::iter::once(Text::new(
                label.to_string(),
                (v * 1.03, y_hi / 3.0),
                (FONT, 14).into_font().color(&RED),
            )))?;
        }
    }
    let mut lines = vec![
        format!("samples {}", p.samples),
        format!("p50 {:.2} µs", p.p50_us),
        format!("p90 {:.2} µs", p.p90_us),
        format!("p99 {:.2} µs", p.p99_us),
        format!("p99.9 {:.2} µs", p.p999_us),
        format!("max {:.0} µs", p.max_us),
    ];
    if h.overflows() > 0 {
        lines.push(format!("{} overflows ≥ {} µs", h.overflows(), h.limit_us()));
    }
    let (w, _) = area.dim_in_pixel();
    let style = TextStyle::from((FONT, 15).into_font()).pos(Pos::new(HPos::Right, VPos::Top));
    for (i, l) in lines.iter().enumerate() {
        area.draw(&Text::new(l.clone(), (w as i32 - 30, 50 + 20 * i as i32), style.clone()))?;
    }
    Ok(())
}
