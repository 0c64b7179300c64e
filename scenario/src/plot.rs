//! PNG figures of Section 7 of the paper from one run: the task-space path
//! (Fig. 1), beta (Fig. 2, or Fig. 6 when k_s = 0), the tracking error (Fig. 3),
//! the parameter estimates (Fig. 4) and the joint positions with their limits
//! (Fig. 5).
//!
//! Text is drawn with the DejaVu Sans font embedded in the binary: no system
//! fonts are looked up. Long traces are decimated to at most [`MAX_POINTS`]
//! points per line (every k-th tick, the last tick always kept).

use crate::runner::{Sample, Trace};
use crate::scenario::Scenario;
use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Figure size, pixels.
pub const SIZE_PX: (u32, u32) = (1000, 700);
/// Largest number of points drawn per line.
pub const MAX_POINTS: usize = 5000;

/// The family name the embedded font is registered under.
pub const FONT: &str = "sans-serif";
const FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

pub(crate) const PALETTE: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];
pub(crate) const GREY: RGBColor = RGBColor(90, 90, 90);
pub(crate) const LIMIT: RGBColor = RGBColor(200, 0, 0);

pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
pub(crate) type DrawFn<'f> = dyn Fn(&Area) -> anyhow::Result<()> + 'f;

/// Registers the embedded font as "sans-serif", once per process.
pub fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok());
    anyhow::ensure!(ok, "the embedded font scenario/assets/DejaVuSans.ttf could not be loaded");
    Ok(())
}

/// Writes the figures of `trace` into `dir` (created if missing) and returns their paths.
/// A run that ended early is drawn up to its last tick.
pub fn write_figures(scenario: &Scenario, trace: &Trace, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    ensure_font()?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let fig = Figures::new(scenario, trace);
    let ks0 = scenario.controller.gains.k_s == 0.0;
    let beta_name = if ks0 { "fig6_beta_ks0.png" } else { "fig2_beta.png" };
    let jobs: [(&str, &DrawFn); 5] = [
        ("fig1_task_path.png", &|a| fig.task_path(a)),
        (beta_name, &|a| fig.beta(a)),
        ("fig3_tracking_error.png", &|a| fig.tracking_error(a)),
        ("fig4_phi_hat.png", &|a| fig.phi_hat(a)),
        ("fig5_joints.png", &|a| fig.joints(a)),
    ];
    let mut written = Vec::with_capacity(jobs.len());
    for (name, draw) in jobs {
        let path = dir.join(name);
        {
            let root = BitMapBackend::new(&path, SIZE_PX).into_drawing_area();
            root.fill(&WHITE).map_err(plot_err)?;
            // A run that ended early gets a red line at the bottom naming the fault.
            let body = match fig.fault_note() {
                Some(text) => {
                    let (body, strip) = root.split_vertically(SIZE_PX.1 - 30);
                    let style = (FONT, 18).into_font().color(&LIMIT).pos(Pos::new(HPos::Left, VPos::Center));
                    strip.draw(&Text::new(text, (10, 15), style)).map_err(plot_err)?;
                    body
                }
                None => root.clone(),
            };
            draw(&body).with_context(|| format!("cannot draw {}", path.display()))?;
            root.present().map_err(plot_err).with_context(|| format!("cannot write {}", path.display()))?;
        }
        written.push(path);
    }
    Ok(written)
}

/// Converts a plotters error (which borrows nothing, but is generic) into anyhow.
pub(crate) fn plot_err<E: std::error::Error + Send + Sync + 'static>(e: DrawingAreaErrorKind<E>) -> anyhow::Error {
    anyhow::Error::new(e)
}

/// The decimated trace and the labels shared by all figures.
struct Figures<'t> {
    samples: Vec<&'t Sample>,
    trace: &'t Trace,
    /// Time axis end: the planned duration (a faulted run stops short of it), s.
    t_end_s: f64,
    /// "(scenario, k_s = ...)" for the titles.
    tag: String,
    limits: rtarm_model::JointLimits,
    /// The sub-task is off: beta is Fig. 6, not Fig. 2.
    ks0: bool,
}

/// One line of a panel.
pub(crate) struct Line {
    pub(crate) label: String,
    pub(crate) color: RGBColor,
    pub(crate) dashed: bool,
    pub(crate) points: Vec<(f64, f64)>,
}

impl Line {
    pub(crate) fn solid(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Line {
        Line { label: label.into(), color, dashed: false, points }
    }
    pub(crate) fn dashed(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Line {
        Line { label: label.into(), color, dashed: true, points }
    }
}

impl<'t> Figures<'t> {
    fn new(scenario: &Scenario, trace: &'t Trace) -> Self {
        let n = trace.samples.len();
        let stride = n.div_ceil(MAX_POINTS).max(1);
        let mut samples: Vec<&Sample> = trace.samples.iter().step_by(stride).collect();
        if n > 0 && (n - 1) % stride != 0 {
            samples.push(&trace.samples[n - 1]);
        }
        let t_last = trace.samples.last().map_or(0.0, |s| s.telemetry.t_s);
        Figures {
            samples,
            trace,
            t_end_s: scenario.duration_s.max(t_last),
            tag: format!("({}, k_s = {})", scenario.name, scenario.controller.gains.k_s),
            limits: scenario.controller.limits,
            ks0: scenario.controller.gains.k_s == 0.0,
        }
    }

    /// (t, f(sample)) over the decimated ticks, non-finite values dropped.
    fn series(&self, f: impl Fn(&Sample) -> f64) -> Vec<(f64, f64)> {
        self.samples.iter().map(|s| (s.telemetry.t_s, f(s))).filter(|(_, v)| v.is_finite()).collect()
    }

    /// Horizontal line at `v` over the whole time axis.
    fn hline(&self, v: f64) -> Vec<(f64, f64)> {
        vec![(0.0, v), (self.t_end_s, v)]
    }

    fn fault_note(&self) -> Option<String> {
        self.trace.fault.as_ref().map(|f| format!("run ended early: {f}"))
    }

    /// Fig. 1: x and x_d in the plane, equal scales on both axes.
    fn task_path(&self, root: &Area) -> anyhow::Result<()> {
        let desired: Vec<(f64, f64)> = self
            .samples
            .iter()
            .map(|s| (s.telemetry.x_d[0], s.telemetry.x_d[1]))
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        let actual: Vec<(f64, f64)> = self
            .samples
            .iter()
            .map(|s| (s.plant.x[0], s.plant.x[1]))
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        let all = || desired.iter().chain(actual.iter());
        let (mut xr, mut yr) = (span(all().map(|p| p.0)), span(all().map(|p| p.1)));
        // Plot area of a 1000 x 700 figure minus title, margins and label areas.
        let plot_px = (SIZE_PX.0 as f64 - 2.0 * 20.0 - 80.0, SIZE_PX.1 as f64 - 50.0 - 2.0 * 20.0 - 60.0);
        equal_aspect(&mut xr, &mut yr, plot_px.0 / plot_px.1);

        let root = root.titled(&format!("Fig. 1 — end-effector path in the task space {}", self.tag), (FONT, 26))?;
        let (x_fmt, y_fmt) = (tick_formatter(&xr), tick_formatter(&yr));
        let mut chart = ChartBuilder::on(&root)
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(80)
            .build_cartesian_2d(xr, yr)?;
        chart
            .configure_mesh()
            .x_desc("x1 [m]")
            .y_desc("x2 [m]")
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .label_style((FONT, 16))
            .axis_desc_style((FONT, 20))
            .draw()?;
        // The desired path on top, dashed, so that both stay visible where they coincide.
        let path_style = PALETTE[0].stroke_width(2);
        chart
            .draw_series(LineSeries::new(actual, path_style))?
            .label("actual x")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], path_style));
        let desired_style = BLACK.stroke_width(2);
        chart.draw_series(DashedLineSeries::new(desired, 8, 6, desired_style))?.label("desired x_d").legend(
            move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (9, 0)], desired_style)
                    + PathElement::new(vec![(15, 0), (24, 0)], desired_style)
            },
        );
        if let Some(s) = self.samples.first() {
            let start = (s.plant.x[0], s.plant.x[1]);
            chart
                .draw_series(std::iter::once(Circle::new(start, 6, PALETTE[1].filled())))?
                .label("x(t0)")
                .legend(|(x, y)| Circle::new((x + 10, y), 5, PALETTE[1].filled()));
        }
        if let Some(s) = self.samples.last() {
            let end = (s.plant.x[0], s.plant.x[1]);
            chart
                .draw_series(std::iter::once(TriangleMarker::new(end, 8, PALETTE[2].filled())))?
                .label(format!("x at t = {:.1} s", s.telemetry.t_s))
                .legend(|(x, y)| TriangleMarker::new((x + 10, y), 7, PALETTE[2].filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, 16))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    }

    /// Fig. 2 (Fig. 6 when k_s = 0): beta(theta(t)), Eq. (66).
    fn beta(&self, root: &Area) -> anyhow::Result<()> {
        let title = if self.ks0 {
            format!("Fig. 6 — β(θ(t)) without the sub-task controller {}", self.tag)
        } else {
            format!("Fig. 2 — joint-limit sub-task function β(θ(t)), Eq. (66) {}", self.tag)
        };
        let root = root.titled(&title, (FONT, 26))?;
        let lines = [
            Line::solid("β(θ(t))", PALETTE[0], self.series(|s| s.telemetry.beta)),
            Line::dashed("β = 0", GREY, self.hline(0.0)),
        ];
        time_panel(&root, &lines, "β [-]", self.t_end_s, None)?;
        Ok(())
    }

    /// Fig. 3: e1, e2 (linear) and ||e|| (logarithmic).
    fn tracking_error(&self, root: &Area) -> anyhow::Result<()> {
        let root = root.titled(&format!("Fig. 3 — tracking error e = x_d − x {}", self.tag), (FONT, 26))?;
        let panels = root.split_evenly((2, 1));
        let lines = [
            Line::solid("e1", PALETTE[0], self.series(|s| s.telemetry.e[0])),
            Line::solid("e2", PALETTE[1], self.series(|s| s.telemetry.e[1])),
            Line::dashed("", GREY, self.hline(0.0)),
        ];
        time_panel(&panels[0], &lines, "e [m]", self.t_end_s, None)?;
        let norm = Line::solid("‖e‖", PALETTE[2], self.series(|s| s.telemetry.e.norm()));
        log_panel(&panels[1], norm, "‖e‖ [m], log scale", self.t_end_s)?;
        Ok(())
    }

    /// Fig. 4: phi_hat(t), inertial phi1..6 and friction phi7..9, true values dashed.
    fn phi_hat(&self, root: &Area) -> anyhow::Result<()> {
        let root =
            root.titled(&format!("Fig. 4 — parameter estimates φ_hat(t), true φ dashed {}", self.tag), (FONT, 26))?;
        let panels = root.split_evenly((2, 1));
        for (panel, (range, y_desc)) in panels.iter().zip([(0..6, "φ1..φ6 [kg m²]"), (6..9, "φ7..φ9 [N m s/rad]")])
        {
            let mut lines = Vec::new();
            for i in range.clone() {
                lines.push(Line::solid(format!("φ_hat{}", i + 1), PALETTE[i], self.series(|s| s.telemetry.phi_hat[i])));
            }
            for (k, i) in range.enumerate() {
                // One legend entry stands for all the dashed true values.
                let label = if k == 0 { "true φ (dashed)" } else { "" };
                lines.push(Line::dashed(label, PALETTE[i], self.hline(self.trace.phi_true[i])));
            }
            time_panel(panel, &lines, y_desc, self.t_end_s, None)?;
        }
        Ok(())
    }

    /// Fig. 5: theta_i(t) with each joint's limits, one panel per joint.
    fn joints(&self, root: &Area) -> anyhow::Result<()> {
        let root = root.titled(&format!("Fig. 5 — joint positions and their limits {}", self.tag), (FONT, 26))?;
        let panels = root.split_evenly((3, 1));
        for (i, panel) in panels.iter().enumerate() {
            let (lo, hi) = (self.limits.min_rad[i], self.limits.max_rad[i]);
            let theta = self.series(|s| s.plant.theta[i]);
            let y = span(theta.iter().map(|p| p.1).chain([lo, hi]));
            let lines = [
                Line::solid(format!("θ{}", i + 1), PALETTE[i], theta),
                Line::dashed(format!("limits {lo}, {hi} rad"), LIMIT, self.hline(lo)),
                Line::dashed("", LIMIT, self.hline(hi)),
            ];
            time_panel(panel, &lines, &format!("θ{} [rad]", i + 1), self.t_end_s, Some(y))?;
        }
        Ok(())
    }
}

pub(crate) type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// Width of the legend column to the right of a time panel, pixels.
pub(crate) const LEGEND_W_PX: u32 = 200;

/// A panel over t in [0, t_end_s] with linear y and its legend in a column on the right.
pub(crate) fn time_panel(
    area: &Area,
    lines: &[Line],
    y_desc: &str,
    t_end_s: f64,
    y: Option<Range<f64>>,
) -> anyhow::Result<()> {
    let (plot, side) = area.split_horizontally(area.dim_in_pixel().0.saturating_sub(LEGEND_W_PX));
    let y = y.unwrap_or_else(|| span(lines.iter().flat_map(|l| l.points.iter().map(|p| p.1))));
    let t = 0.0..t_end_s.max(1e-9);
    let (t_fmt, y_fmt) = (tick_formatter(&t), tick_formatter(&y));
    let mut chart =
        ChartBuilder::on(&plot).margin(12).x_label_area_size(45).y_label_area_size(80).build_cartesian_2d(t, y)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(y_desc)
        .x_label_formatter(&t_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 18))
        .draw()?;
    draw_lines(&mut chart, lines)?;
    side_legend(&side, lines)
}

/// A panel over t in [0, t_end_s] with logarithmic y; values <= 0 are left out.
fn log_panel(area: &Area, line: Line, y_desc: &str, t_end_s: f64) -> anyhow::Result<()> {
    let (plot, side) = area.split_horizontally(area.dim_in_pixel().0.saturating_sub(LEGEND_W_PX));
    let points: Vec<(f64, f64)> = line.points.iter().copied().filter(|p| p.1 > 0.0).collect();
    let lo = points.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let hi = points.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (1e-6, 1.0) };
    // Whole decades, widened a hair so that the end decades get their tick labels.
    let lo = 10f64.powf(lo.log10().floor()) * (1.0 - 1e-6);
    let hi = (10f64.powf(hi.log10().ceil()) * (1.0 + 1e-6)).max(lo * 10.0);
    let t = 0.0..t_end_s.max(1e-9);
    let t_fmt = tick_formatter(&t);
    let y_fmt = |v: &f64| format!("{v:.0e}");
    let mut chart = ChartBuilder::on(&plot)
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(t, (lo..hi).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(y_desc)
        .x_label_formatter(&t_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 18))
        .draw()?;
    chart.draw_series(LineSeries::new(points, line.color.stroke_width(2)))?;
    side_legend(&side, std::slice::from_ref(&line))
}

pub(crate) fn draw_lines<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>, lines: &[Line]) -> anyhow::Result<()> {
    for line in lines {
        let style = line.color.stroke_width(2);
        if line.dashed {
            chart.draw_series(DashedLineSeries::new(line.points.iter().copied(), 8, 6, style))?;
        } else {
            chart.draw_series(LineSeries::new(line.points.iter().copied(), style))?;
        }
    }
    Ok(())
}

/// The legend of `lines` (those with a label), top-down in `area`.
pub(crate) fn side_legend(area: &Area, lines: &[Line]) -> anyhow::Result<()> {
    const ROW_PX: i32 = 24;
    let entries: Vec<&Line> = lines.iter().filter(|l| !l.label.is_empty()).collect();
    if entries.is_empty() {
        return Ok(());
    }
    let (w, _) = area.dim_in_pixel();
    let (x0, y0) = (6, 14);
    let box_h = ROW_PX * entries.len() as i32 + 10;
    area.draw(&Rectangle::new([(x0, y0), (w as i32 - 8, y0 + box_h)], BLACK.stroke_width(1)))?;
    for (k, line) in entries.iter().enumerate() {
        let y = y0 + 17 + ROW_PX * k as i32;
        let style = line.color.stroke_width(2);
        let (x, gap) = (x0 + 8, if line.dashed { 6 } else { 0 });
        area.draw(&PathElement::new(vec![(x, y), (x + 10, y)], style))?;
        area.draw(&PathElement::new(vec![(x + 10 + gap, y), (x + 28, y)], style))?;
        let text = TextStyle::from((FONT, 16).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
        area.draw(&Text::new(line.label.clone(), (x + 36, y), text))?;
    }
    Ok(())
}

/// Tick labels with as many decimals as the tick step needs, and no "-0".
pub(crate) fn tick_formatter(range: &Range<f64>) -> impl Fn(&f64) -> String {
    let step = (range.end - range.start).abs() / 10.0;
    let decimals = if step > 0.0 { (-step.log10().floor()).clamp(0.0, 9.0) as usize } else { 1 };
    move |v: &f64| {
        let text = format!("{v:.decimals$}");
        match text.strip_prefix('-') {
            Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
            _ => text,
        }
    }
}

/// The range of the finite values, padded by 5 %; (0, 1) when there are none.
pub(crate) fn span(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (lo, hi) =
        values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let pad = if hi > lo { 0.05 * (hi - lo) } else { 0.1 * lo.abs().max(1e-3) };
    (lo - pad)..(hi + pad)
}

/// Widens one of the ranges so that one unit has the same length in x and y
/// on a plot area of width/height `aspect`.
fn equal_aspect(x: &mut Range<f64>, y: &mut Range<f64>, aspect: f64) {
    let (w, h) = (x.end - x.start, y.end - y.start);
    if w / h < aspect {
        let grow = (h * aspect - w) / 2.0;
        *x = (x.start - grow)..(x.end + grow);
    } else {
        let grow = (w / aspect - h) / 2.0;
        *y = (y.start - grow)..(y.end + grow);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn span_pads_and_handles_degenerate_input() {
        let r = span([1.0, 3.0, f64::NAN].into_iter());
        assert!((r.start - 0.9).abs() < 1e-12 && (r.end - 3.1).abs() < 1e-12);
        assert_eq!(span(std::iter::empty()), 0.0..1.0);
        let r = span([2.0].into_iter());
        assert!(r.start < 2.0 && r.end > 2.0);
    }

    #[test]
    fn equal_aspect_matches_the_pixel_ratio() {
        let (mut x, mut y) = (0.0..1.0, 0.0..1.0);
        equal_aspect(&mut x, &mut y, 2.0);
        assert_eq!((x.end - x.start) / (y.end - y.start), 2.0);
        assert_eq!(y, 0.0..1.0);
    }
}
