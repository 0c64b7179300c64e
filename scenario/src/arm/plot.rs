//! PNG figures of an arm scenario run, in the look of the paper's figures
//! ([`crate::plot`]: the embedded font, [`SIZE_PX`], the palette, at most
//! [`MAX_POINTS`] points per line, legends in a column on the right):
//!
//! * `path.png` — the task-space path, actual x as a line and desired x_d as
//!   rings at round times: top view (x-y) and side view (x-z) at one common
//!   scale, equal in x and y; only the x-y panel for a planar task (m = 2);
//! * `error.png` — ||e||(t) on a logarithmic axis with references at 1 mm and 0.1 mm;
//! * `joints.png` — every joint's q_i(t) in its own panel with its URDF limits;
//! * `beta.png` — the joint-limit function beta(t) and y_a(t) = exp(-k_y beta)
//!   (without a sub-task, which reports beta = 0, computed from q with the
//!   half-range scale, as the paper's Fig. 6 shows beta for k_s = 0);
//! * `torque.png` — tau_i(t) / tau_i,max, the applied torque as a fraction of the limit;
//! * `payload.png` — the last link's estimated mass and first moment against
//!   their true values (with the payload) and the controller's prior.
//!
//! A run that ended early is drawn up to its last tick, on the time axis of the
//! planned duration, with a red line naming the fault at the bottom.

use super::file::LoadedArmScenario;
use super::run::{ArmSample, ArmTrace};
use crate::plot::{
    draw_lines, ensure_font, plot_err, side_legend, span, tick_formatter, time_panel, Area, DrawFn, Line, FONT, GREY,
    LEGEND_W_PX, LIMIT, MAX_POINTS, PALETTE, SIZE_PX,
};
use anyhow::Context;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use rtarm_control::arm::subtask::Limits;
use rtarm_control::arm::{LimitScale, SubtaskConfig};
use rtarm_model::chain::JointKind;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// The figures' file names, in the order [`write_figures`] returns them.
pub const FIGURES: [&str; 6] = ["path.png", "error.png", "joints.png", "beta.png", "torque.png", "payload.png"];

/// Reference lines of the error figure: (value in m, label).
const ERROR_REFS: [(f64, &str); 2] = [(1e-3, "1 mm"), (1e-4, "0.1 mm")];

/// Writes the figures of `trace` ([`FIGURES`]) into `dir` (created if missing)
/// and returns their paths. A trace without a single tick is an error naming
/// the scenario (and the fault that ended it); nothing is written then.
pub fn write_figures(s: &LoadedArmScenario, trace: &ArmTrace, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let name = &s.scenario.name;
    if trace.samples.is_empty() {
        let why = trace.fault.as_deref().map(|f| format!(" ({f})")).unwrap_or_default();
        anyhow::bail!("scenario {name}: the run recorded no tick{why}, so there are no figures to draw");
    }
    ensure_font()?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let fig = ArmFigures::new(s, trace);
    let jobs: [(&str, &DrawFn); 6] = [
        (FIGURES[0], &|a| fig.path(a)),
        (FIGURES[1], &|a| fig.error(a)),
        (FIGURES[2], &|a| fig.joints(a)),
        (FIGURES[3], &|a| fig.beta(a)),
        (FIGURES[4], &|a| fig.torque(a)),
        (FIGURES[5], &|a| fig.payload(a)),
    ];
    let mut written = Vec::with_capacity(jobs.len());
    for (file, draw) in jobs {
        let path = dir.join(file);
        {
            let root = BitMapBackend::new(&path, SIZE_PX).into_drawing_area();
            root.fill(&WHITE).map_err(plot_err)?;
            let body = match &trace.fault {
                Some(fault) => {
                    let (body, strip) = root.split_vertically(SIZE_PX.1 - 30);
                    let style = (FONT, 18).into_font().color(&LIMIT).pos(Pos::new(HPos::Left, VPos::Center));
                    strip.draw(&Text::new(format!("run ended early: {fault}"), (10, 15), style)).map_err(plot_err)?;
                    body
                }
                None => root.clone(),
            };
            draw(&body).with_context(|| format!("scenario {name}: cannot draw {}", path.display()))?;
            root.present().map_err(plot_err).with_context(|| format!("cannot write {}", path.display()))?;
        }
        written.push(path);
    }
    Ok(written)
}

/// Radius of the rings that mark x_d on the path, pixels, and about how many there are.
const RING_PX: i32 = 4;
const RINGS: f64 = 120.0;

/// Margins and label areas of the path panels, pixels (the equal scale needs them).
const PATH_MARGIN_PX: u32 = 16;
const PATH_X_LABEL_PX: u32 = 55;
const PATH_Y_LABEL_PX: u32 = 75;

/// The decimated trace and the labels shared by all figures.
struct ArmFigures<'t> {
    samples: Vec<&'t ArmSample>,
    trace: &'t ArmTrace,
    /// Time axis end: the planned duration (a faulted run stops short of it), s.
    t_end_s: f64,
    /// The control period and the time between two rings of x_d on the path, s.
    period_s: f64,
    ring_step_s: f64,
    /// "(scenario, arm, adaptive)" for the titles.
    tag: String,
    /// Joint names and units ("rad" or "m"), from the chain.
    joints: Vec<(String, &'static str)>,
    /// The last link's URDF name.
    last_link: String,
    /// Without a sub-task: the joint limits to compute beta from q (when all are finite).
    limits: Option<Limits>,
    no_subtask: bool,
    k_y: f64,
}

impl<'t> ArmFigures<'t> {
    fn new(s: &LoadedArmScenario, trace: &'t ArmTrace) -> Self {
        let len = trace.samples.len();
        let stride = len.div_ceil(MAX_POINTS).max(1);
        let mut samples: Vec<&ArmSample> = trace.samples.iter().step_by(stride).collect();
        if len > 0 && !(len - 1).is_multiple_of(stride) {
            samples.push(&trace.samples[len - 1]);
        }
        let t_last = trace.samples.last().map_or(0.0, |x| x.telemetry.t_s);
        let sc = &s.scenario;
        let adapt = if sc.controller.estimator.adapt { "adaptive" } else { "adaptation off" };
        let joints = s
            .chain
            .joints()
            .iter()
            .map(|j| (j.name.clone(), if j.kind == JointKind::Prismatic { "m" } else { "rad" }))
            .collect();
        ArmFigures {
            samples,
            trace,
            t_end_s: sc.duration_s.max(t_last),
            period_s: sc.controller.period_s(),
            ring_step_s: ring_step(sc.duration_s.max(t_last), sc.controller.period_s()),
            tag: format!("({}, {}, {adapt})", sc.name, s.robot_name),
            joints,
            last_link: s.chain.joints().last().map_or_else(String::new, |j| j.link.clone()),
            limits: match sc.controller.subtask {
                SubtaskConfig::None if trace.lower.iter().chain(&trace.upper).all(|v| v.is_finite()) => {
                    Some(Limits::new(trace.n, &trace.lower, &trace.upper, LimitScale::HalfRange))
                }
                _ => None,
            },
            no_subtask: sc.controller.subtask == SubtaskConfig::None,
            k_y: sc.controller.gains.k_y,
        }
    }

    /// (t, f(sample)) over the decimated ticks, non-finite values dropped.
    fn series(&self, f: impl Fn(&ArmSample) -> f64) -> Vec<(f64, f64)> {
        self.samples.iter().map(|s| (s.telemetry.t_s, f(s))).filter(|(_, v)| v.is_finite()).collect()
    }

    /// Horizontal line at `v` over the whole time axis.
    fn hline(&self, v: f64) -> Vec<(f64, f64)> {
        vec![(0.0, v), (self.t_end_s, v)]
    }

    /// (f(sample)[a], f(sample)[b]) over the decimated ticks, non-finite points dropped.
    fn plane(&self, a: usize, b: usize, f: impl Fn(&ArmSample) -> [f64; 3]) -> Vec<(f64, f64)> {
        self.samples.iter().map(|s| f(s)).map(|p| (p[a], p[b])).filter(|p| p.0.is_finite() && p.1.is_finite()).collect()
    }

    /// The task-space path: top view (x-y) and, for m = 3, side view (x-z),
    /// at one scale (one metre is as long in every direction of both panels).
    fn path(&self, root: &Area) -> anyhow::Result<()> {
        let root = title(root, &format!("Task-space path, desired x_d and actual x {}", self.tag))?;
        let (plots, side) = root.split_horizontally(root.dim_in_pixel().0.saturating_sub(LEGEND_W_PX));
        let views: &[(usize, &str, &str)] = if self.trace.m >= 3 {
            &[(1, "top view (x–y)", "y [m]"), (2, "side view (x–z)", "z [m]")]
        } else {
            &[(1, "x–y", "y [m]")]
        };
        let desired = |s: &ArmSample| [s.telemetry.x_d[0], s.telemetry.x_d[1], s.telemetry.x_d[2]];
        let actual = |s: &ArmSample| [s.plant.x[0], s.plant.x[1], s.plant.x[2]];
        // Every tick of the whole trace (not only the decimated ones) on the ring grid.
        let at_ring = |s: &&ArmSample| {
            let k = (s.telemetry.t_s / self.ring_step_s).round();
            (s.telemetry.t_s - k * self.ring_step_s).abs() < 0.5 * self.period_s
        };
        let mut panels = Vec::new();
        for (area, (axis, caption, _)) in plots.split_evenly((1, views.len())).iter().zip(views) {
            let area = area.titled(caption, (FONT, 20))?;
            let lines = [self.plane(0, *axis, actual), self.plane(0, *axis, desired)];
            panels.push((area, lines));
        }
        // One scale for all panels: the largest metres per pixel any range needs.
        let (w, h) = panels[0].0.dim_in_pixel();
        let plot_px = (
            w.saturating_sub(2 * PATH_MARGIN_PX + PATH_Y_LABEL_PX).max(1) as f64,
            h.saturating_sub(2 * PATH_MARGIN_PX + PATH_X_LABEL_PX).max(1) as f64,
        );
        let x = span(panels.iter().flat_map(|(_, l)| l.iter().flatten().map(|p| p.0)));
        let verticals: Vec<Range<f64>> = panels.iter().map(|(_, l)| span(l.iter().flatten().map(|p| p.1))).collect();
        let m_per_px =
            verticals.iter().map(|v| (v.end - v.start) / plot_px.1).fold((x.end - x.start) / plot_px.0, f64::max);
        let centred = |r: &Range<f64>, px: f64| {
            let (c, half) = ((r.start + r.end) / 2.0, m_per_px * px / 2.0);
            (c - half)..(c + half)
        };
        let x = centred(&x, plot_px.0);
        for ((area, [act, _]), (v, (axis, _, y_desc))) in panels.into_iter().zip(verticals.iter().zip(views)) {
            let y = centred(v, plot_px.1);
            let (x_fmt, y_fmt) = (tick_formatter(&x), tick_formatter(&y));
            let mut chart = ChartBuilder::on(&area)
                .margin(PATH_MARGIN_PX)
                .x_label_area_size(PATH_X_LABEL_PX)
                .y_label_area_size(PATH_Y_LABEL_PX)
                .build_cartesian_2d(x.clone(), y)?;
            chart
                .configure_mesh()
                .x_desc("x [m]")
                .y_desc(*y_desc)
                .x_labels(6)
                .x_label_formatter(&x_fmt)
                .y_label_formatter(&y_fmt)
                .label_style((FONT, 15))
                .axis_desc_style((FONT, 18))
                .draw()?;
            let (start, end) = (act.first().copied(), act.last().copied());
            // x_d as rings every few ticks over x as a line: both stay visible where
            // they coincide (a dashed x_d over a line hides it, and laps fill the gaps).
            // plotters fills a wide line of many short segments with holes; three
            // 1-px lines, one pixel apart, make a solid one 2 px wide.
            let act = thin(act, m_per_px);
            for (dx, dy) in [(0.0, 0.0), (m_per_px, 0.0), (0.0, m_per_px)] {
                let shifted = act.iter().map(move |p| (p.0 + dx, p.1 + dy));
                chart.draw_series(LineSeries::new(shifted, PALETTE[0].stroke_width(1)))?;
            }
            let rings = self.trace.samples.iter().filter(at_ring).map(desired).map(|p| (p[0], p[*axis]));
            chart.draw_series(
                rings
                    .filter(|p| p.0.is_finite() && p.1.is_finite())
                    .map(|p| Circle::new(p, RING_PX, BLACK.stroke_width(1))),
            )?;
            // The start on top: a closed path ends where it began.
            if let Some(p) = end {
                chart.draw_series(std::iter::once(TriangleMarker::new(p, 9, PALETTE[2].filled())))?;
            }
            if let Some(p) = start {
                chart.draw_series(std::iter::once(Circle::new(p, 5, PALETTE[1].filled())))?;
            }
        }
        self.path_legend(&side)
    }

    /// The path figure's legend, in side_legend's look: the line, the rings, the markers.
    fn path_legend(&self, side: &Area) -> anyhow::Result<()> {
        const ROW_PX: i32 = 24;
        let (w, _) = side.dim_in_pixel();
        let (x0, y0) = (6, 14);
        side.draw(&Rectangle::new([(x0, y0), (w as i32 - 8, y0 + 4 * ROW_PX + 10)], BLACK.stroke_width(1)))?;
        let text = |label: String, y| {
            Text::new(
                label,
                (x0 + 36, y),
                TextStyle::from((FONT, 16).into_font()).pos(Pos::new(HPos::Left, VPos::Center)),
            )
        };
        let (xm, row) = (x0 + 8 + 14, |k: i32| y0 + 17 + ROW_PX * k);
        side.draw(&PathElement::new(vec![(x0 + 8, row(0)), (x0 + 28, row(0))], PALETTE[0].stroke_width(2)))?;
        side.draw(&text("actual x".into(), row(0)))?;
        side.draw(&Circle::new((xm, row(1)), RING_PX, BLACK.stroke_width(1)))?;
        side.draw(&text(format!("desired x_d, {:.2} s", self.ring_step_s), row(1)))?;
        side.draw(&Circle::new((xm, row(2)), 5, PALETTE[1].filled()))?;
        side.draw(&text("x at t = 0".into(), row(2)))?;
        let end_t = self.samples.last().map_or(0.0, |s| s.telemetry.t_s);
        side.draw(&TriangleMarker::new((xm, row(3)), 7, PALETTE[2].filled()))?;
        side.draw(&text(format!("x at t = {end_t:.1} s"), row(3)))?;
        Ok(())
    }

    /// ||e||(t), logarithmic, with the 1 mm and 0.1 mm references.
    fn error(&self, root: &Area) -> anyhow::Result<()> {
        let root = title(root, &format!("Tracking error ‖e‖ = ‖x_d − x‖ {}", self.tag))?;
        let norm = Line::solid("‖e‖", PALETTE[0], self.series(|s| s.telemetry.e.norm()));
        log_panel_with_refs(&root, norm, &ERROR_REFS, "‖e‖ [m], log scale", self.t_end_s)
    }

    /// q_i(t) with the joint's limits, one panel per joint, the legend in the last cell.
    fn joints(&self, root: &Area) -> anyhow::Result<()> {
        let root = title(root, &format!("Joint positions and their URDF limits {}", self.tag))?;
        let n = self.trace.n;
        let cols = if n >= 3 { 2 } else { 1 };
        let rows = (n + 1).div_ceil(cols);
        let cells = root.split_evenly((rows, cols));
        let t = 0.0..self.t_end_s.max(1e-9);
        let t_fmt = tick_formatter(&t);
        let mut margins = Vec::with_capacity(n);
        for (i, cell) in cells.iter().take(n).enumerate() {
            let (name, unit) = &self.joints[i];
            let (lo, hi) = (self.trace.lower[i], self.trace.upper[i]);
            let q = self.series(|s| s.plant.q[i]);
            let limits: Vec<f64> = [lo, hi].into_iter().filter(|v| v.is_finite()).collect();
            let y = span(q.iter().map(|p| p.1).chain(limits.iter().copied()));
            let margin = q.iter().map(|p| (p.1 - lo).min(hi - p.1)).fold(f64::INFINITY, f64::min);
            margins.push(margin);
            let y_fmt = tick_formatter(&y);
            let mut chart = ChartBuilder::on(cell)
                .caption(format!("q{} ({name})", i + 1), (FONT, 16))
                .margin(6)
                .margin_right(22)
                .x_label_area_size(38)
                .y_label_area_size(70)
                .build_cartesian_2d(t.clone(), y)?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc(format!("q{} [{unit}]", i + 1))
                .x_labels(7)
                .y_labels(5)
                .x_label_formatter(&t_fmt)
                .y_label_formatter(&y_fmt)
                .label_style((FONT, 13))
                .axis_desc_style((FONT, 14))
                .draw()?;
            let mut lines = vec![Line::solid("", PALETTE[0], q)];
            lines.extend(limits.iter().map(|&v| Line::dashed("", LIMIT, self.hline(v))));
            draw_lines(&mut chart, &lines)?;
        }
        if let Some(cell) = cells.get(n) {
            let lines = [Line::solid("q_i(t)", PALETTE[0], Vec::new()), Line::dashed("URDF limits", LIMIT, Vec::new())];
            let (w, _) = cell.dim_in_pixel();
            let (legend, note) = cell.split_horizontally(w.min(LEGEND_W_PX + 20));
            side_legend(&legend, &lines)?;
            let (k, margin) =
                margins
                    .iter()
                    .copied()
                    .enumerate()
                    .fold((0, f64::INFINITY), |a, (k, m)| if m < a.1 { (k, m) } else { a });
            if margin.is_finite() {
                let style = TextStyle::from((FONT, 15).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
                let unit = self.joints[k].1;
                note.draw(&Text::new("smallest margin to a limit:", (10, 28), style.clone()))?;
                note.draw(&Text::new(format!("{margin:.3} {unit} (q{})", k + 1), (10, 50), style))?;
            }
        }
        Ok(())
    }

    /// beta(t) and y_a(t) = exp(-k_y beta), Eq. (56). Without a sub-task the law
    /// reports beta = 0; beta is then computed from q (half-range scale), as
    /// the paper's Fig. 6 shows it for k_s = 0, and labelled as such.
    fn beta(&self, root: &Area) -> anyhow::Result<()> {
        let (beta, y_a) = match &self.limits {
            None => (self.series(|s| s.telemetry.beta), self.series(|s| s.telemetry.y_a)),
            Some(limits) => (
                self.series(|s| limits.subtask(&s.plant.q, self.k_y).beta),
                self.series(|s| limits.subtask(&s.plant.q, self.k_y).y_a),
            ),
        };
        let what = match (self.no_subtask, &self.limits) {
            (false, _) => "Joint-limit sub-task: β(q(t)) and y_a(t), Eq. (56)",
            (true, Some(_)) => "No sub-task: β(q(t)) and y_a(t) from q, unused by the law",
            (true, None) => "No sub-task: β and y_a as reported (0 and 1)",
        };
        let root = title(root, &format!("{what} {}", self.tag))?;
        let panels = root.split_evenly((2, 1));
        let beta = [Line::solid("β(q(t))", PALETTE[0], beta), Line::dashed("β = 0", GREY, self.hline(0.0))];
        time_panel(&panels[0], &beta, "β [-]", self.t_end_s, None)?;
        let y_a = [Line::solid("y_a = exp(−k_y β)", PALETTE[1], y_a)];
        time_panel(&panels[1], &y_a, &format!("y_a [-], k_y = {}", self.k_y), self.t_end_s, None)?;
        Ok(())
    }

    /// tau_i(t) / tau_i,max with the limits at +-1.
    fn torque(&self, root: &Area) -> anyhow::Result<()> {
        let root = title(root, &format!("Applied torque as a fraction of its limit {}", self.tag))?;
        let mut lines = Vec::with_capacity(self.trace.n + 2);
        for (i, &limit) in self.trace.effort_limit.iter().enumerate().take(self.trace.n) {
            let unit = if self.joints[i].1 == "m" { "N" } else { "N m" };
            let label = format!("τ{} / {} {unit}", i + 1, fmt_limit(limit));
            lines.push(Line::solid(label, joint_color(i), self.series(|s| s.tau[i] / limit)));
        }
        lines.push(Line::dashed("±1 (the limit)", LIMIT, self.hline(1.0)));
        lines.push(Line::dashed("", LIMIT, self.hline(-1.0)));
        time_panel(&root, &lines, "τ_i / τ_i,max [-]", self.t_end_s, None)
    }

    /// The last link's mass and first moment: estimate, truth (with the payload), prior.
    fn payload(&self, root: &Area) -> anyhow::Result<()> {
        let root = title(root, &format!("Last link {}: mass m, first moment h {}", self.last_link, self.tag))?;
        let panels = root.split_evenly((2, 1));
        let (truth, prior) = (self.trace.last_link_truth, self.trace.last_link_prior);
        let mass = [
            Line::dashed("prior m", GREY, self.hline(prior[0])),
            Line::dashed("true m", PALETTE[0], self.hline(truth[0])),
            Line::solid("m_hat", PALETTE[0], self.series(|s| s.last_link_estimate[0])),
        ];
        time_panel(&panels[0], &mass, "m [kg]", self.t_end_s, None)?;
        let mut moments = Vec::new();
        for (k, &h) in prior.iter().enumerate().skip(1) {
            let label = if k == 1 { "prior h (grey)" } else { "" };
            moments.push(Line::dashed(label, GREY, self.hline(h)));
        }
        for (k, axis) in (1..4).zip(["x", "y", "z"]) {
            moments.push(Line::dashed(format!("true h_{axis}"), PALETTE[k], self.hline(truth[k])));
        }
        for (k, axis) in (1..4).zip(["x", "y", "z"]) {
            moments.push(Line::solid(format!("h_hat_{axis}"), PALETTE[k], self.series(|s| s.last_link_estimate[k])));
        }
        time_panel(&panels[1], &moments, "h [kg m]", self.t_end_s, None)
    }
}

/// The points at least `min_dist` from the previously kept one; the first and last always kept.
fn thin(points: Vec<(f64, f64)>, min_dist: f64) -> Vec<(f64, f64)> {
    let mut kept: Vec<(f64, f64)> = Vec::with_capacity(points.len());
    for (k, &p) in points.iter().enumerate() {
        let far = kept.last().is_none_or(|q| (p.0 - q.0).hypot(p.1 - q.1) >= min_dist);
        if far || k + 1 == points.len() {
            kept.push(p);
        }
    }
    kept
}

/// About t_end_s / RINGS, a whole number of periods, rounded to 1, 2 or 5 times a power of ten.
fn ring_step(t_end_s: f64, period_s: f64) -> f64 {
    let raw = (t_end_s / RINGS).max(period_s);
    let decade = 10f64.powf(raw.log10().floor());
    let nice = [1.0, 2.0, 5.0, 10.0].into_iter().map(|k| k * decade).find(|&v| v >= raw).unwrap_or(raw);
    (nice / period_s).round().max(1.0) * period_s
}

/// Joint i's colour: the palette without its red, which marks limits.
fn joint_color(i: usize) -> RGBColor {
    const COLORS: [usize; 8] = [0, 2, 3, 4, 5, 6, 7, 8];
    PALETTE[COLORS[i % COLORS.len()]]
}

/// The title of a figure at 26 px, smaller if it would not fit the width.
fn title<'a>(area: &Area<'a>, text: &str) -> anyhow::Result<Area<'a>> {
    let width = area.dim_in_pixel().0.saturating_sub(20);
    let mut size = 26;
    while size > 14 && area.estimate_text_size(text, &TextStyle::from((FONT, size).into_font()))?.0 > width {
        size -= 1;
    }
    Ok(area.titled(text, (FONT, size))?)
}

/// An effort limit without trailing zeros: 87, 12, 0.5.
fn fmt_limit(v: f64) -> String {
    let text = format!("{v:.2}");
    text.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Like [`crate::plot::log_panel`], with dashed horizontal references labelled
/// on the plot (and in the legend) that the y range always includes.
fn log_panel_with_refs(
    area: &Area,
    line: Line,
    refs: &[(f64, &str)],
    y_desc: &str,
    t_end_s: f64,
) -> anyhow::Result<()> {
    let (plot, side) = area.split_horizontally(area.dim_in_pixel().0.saturating_sub(LEGEND_W_PX));
    let points: Vec<(f64, f64)> = line.points.iter().copied().filter(|p| p.1 > 0.0).collect();
    let y = log_range(points.iter().map(|p| p.1).chain(refs.iter().map(|r| r.0)));
    let t = 0.0..t_end_s.max(1e-9);
    let t_fmt = tick_formatter(&t);
    let y_fmt = |v: &f64| format!("{v:.0e}");
    let mut chart = ChartBuilder::on(&plot)
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(t.clone(), y.clone().log_scale())?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(y_desc)
        .x_label_formatter(&t_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 18))
        .draw()?;
    let label_style = TextStyle::from((FONT, 16).into_font()).color(&GREY);
    for &(v, label) in refs {
        chart.draw_series(DashedLineSeries::new([(t.start, v), (t.end, v)], 8, 6, GREY.stroke_width(2)))?;
        // At the line's right end, just above it (below it at the top of the axis).
        let (at, v_pos) = if v * 1.5 < y.end { (v * 1.08, VPos::Bottom) } else { (v / 1.08, VPos::Top) };
        let style = label_style.pos(Pos::new(HPos::Right, v_pos));
        chart.draw_series(std::iter::once(Text::new(label.to_string(), (t.end * 0.995, at), style)))?;
    }
    chart.draw_series(LineSeries::new(points, line.color.stroke_width(2)))?;
    let legend = [line, Line::dashed("references", GREY, Vec::new())];
    side_legend(&side, &legend)
}

/// Whole decades around the positive finite values (1e-6..1 when there are
/// none), widened a hair so that the end decades get their tick labels.
fn log_range(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (1e-6, 1.0) };
    let lo = 10f64.powf(lo.log10().floor()) * (1.0 - 1e-6);
    let hi = (10f64.powf(hi.log10().ceil()) * (1.0 + 1e-6)).max(lo * 10.0);
    lo..hi
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_range_covers_whole_decades() {
        let r = log_range([3e-5, 2e-3, 0.0, f64::NAN].into_iter());
        assert!(r.start < 1e-5 && r.start > 0.99e-5, "{r:?}");
        assert!(r.end > 1e-2 && r.end < 1.01e-2, "{r:?}");
        assert_eq!(log_range(std::iter::empty()).start.log10().round(), -6.0);
    }

    #[test]
    fn thin_keeps_the_ends_and_spaces_the_rest() {
        let points: Vec<(f64, f64)> = (0..=100).map(|k| (k as f64 * 0.1, 0.0)).collect();
        let kept = thin(points, 1.0);
        assert_eq!(kept.first(), Some(&(0.0, 0.0)));
        assert_eq!(kept.last(), Some(&(10.0, 0.0)));
        assert!(kept.windows(2).all(|w| w[1].0 - w[0].0 >= 0.99 - 1e-12), "{kept:?}");
        assert!(kept.len() <= 12);
    }

    #[test]
    fn ring_steps_are_round_and_whole_periods() {
        assert!((ring_step(30.0, 1e-3) - 0.5).abs() < 1e-12);
        assert!((ring_step(45.0, 1e-3) - 0.5).abs() < 1e-12);
        assert!((ring_step(2.0, 1e-3) - 0.02).abs() < 1e-12);
        assert!((ring_step(0.01, 1e-3) - 1e-3).abs() < 1e-15);
    }

    #[test]
    fn effort_limits_print_without_trailing_zeros() {
        assert_eq!(fmt_limit(87.0), "87");
        assert_eq!(fmt_limit(0.5), "0.5");
        assert_eq!(fmt_limit(12.25), "12.25");
    }
}
