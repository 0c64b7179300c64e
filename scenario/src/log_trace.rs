//! From a telemetry log back to the in-process record of a run ([`Trace`]), so
//! the summary and the figures of a two-process run come from the same code as
//! those of an in-process run; and the log as CSV for other tools.
//!
//! The wire [`Telemetry`] carries plain arrays; this module is the one place
//! where they become the nalgebra types of [`Sample`]. The conversion is an
//! exact copy: no value is recomputed or rounded.

use crate::plot;
use crate::runner::{Sample, Trace};
use crate::scenario::Scenario;
use crate::summary::Summary;
use crate::telemetry_log::LogContents;
use anyhow::Context;
use rtarm_model::{VecM, VecN, VecP};
use rtarm_plant_sim::{Plant, PlantState};
use rtarm_protocol::{telemetry_flags, Telemetry, N_JOINTS, N_PARAMS, N_TASK};
use std::fmt::Display;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// The [`Sample`] of one wire telemetry message: the state the tick used, the
/// torque it sent and the control law's signals, copied field by field.
pub fn sample_from_wire(t: &Telemetry) -> Sample {
    Sample {
        plant: PlantState {
            t_s: t.state_t_s,
            theta: VecN::from(t.theta),
            theta_dot: VecN::from(t.theta_dot),
            x: VecM::from(t.x),
            x_dot: VecM::from(t.x_dot),
        },
        tau: VecN::from(t.tau),
        shaping_flags: t.shaping_flags,
        telemetry: rtarm_control::Telemetry {
            t_s: t.t_s,
            x_d: VecM::from(t.x_d),
            e: VecM::from(t.e),
            beta: t.beta,
            y_a: t.y_a,
            z: VecN::from(t.z),
            y: VecM::from(t.y),
            p: VecN::from(t.p),
            phi_hat: VecP::from(t.phi_hat),
            projection_active: t.flags & telemetry_flags::PROJECTION_ACTIVE != 0,
            projection_newton_steps: t.projection_newton_steps,
        },
    }
}

/// The scenario embedded in a log and the [`Trace`] of its control ticks (a
/// frame flagged `SAFE_COMMAND` records the controller's stop, not a tick, and
/// is left out). `phi_true` is that of the scenario's plant; `fault` is `None`
/// (the caller decides what counts as a fault: see the frames' `fault` codes and
/// the log's truncation).
pub fn trace_from_log(contents: &LogContents) -> anyhow::Result<(Scenario, Trace)> {
    let meta = &contents.meta;
    let origin = format!("the scenario embedded in the telemetry log (scenario-name {:?})", meta.scenario_name);
    let scenario = Scenario::parse(&meta.scenario_toml, &origin)?;
    if scenario.name != meta.scenario_name {
        tracing::warn!(
            "telemetry log metadata names scenario {:?}, its embedded scenario file names {:?}; using the file",
            meta.scenario_name,
            scenario.name
        );
    }
    let plant = &scenario.plant;
    let phi_true = Plant::new(
        plant.geometry,
        &plant.links,
        plant.integrator,
        VecN::from(scenario.initial.theta_rad),
        VecN::from(scenario.initial.theta_dot_rad_s),
    )
    .with_context(|| format!("scenario {}: cannot build the plant", scenario.name))?
    .phi();
    let samples = contents
        .frames
        .iter()
        .filter(|f| f.flags & rtarm_protocol::telemetry_flags::SAFE_COMMAND == 0)
        .map(sample_from_wire)
        .collect();
    Ok((scenario, Trace { samples, phi_true, fault: None }))
}

/// Column names of [`write_csv`], in order. Vector components are numbered from 1
/// (`theta1` .. `theta3`), their count taken from the protocol's sizes.
pub fn csv_columns() -> Vec<String> {
    // (name, None) is a scalar column; (name, Some(n)) the n components of a vector.
    let columns = [
        ("seq", None),
        ("state_seq", None),
        ("t_s", None),
        ("state_t_s", None),
        ("theta", Some(N_JOINTS)),
        ("theta_dot", Some(N_JOINTS)),
        ("x", Some(N_TASK)),
        ("x_dot", Some(N_TASK)),
        ("tau", Some(N_JOINTS)),
        ("x_d", Some(N_TASK)),
        ("e", Some(N_TASK)),
        ("e_norm", None),
        ("beta", None),
        ("y_a", None),
        ("z", Some(N_JOINTS)),
        ("z_norm", None),
        ("y", Some(N_TASK)),
        ("y_norm", None),
        ("p", Some(N_JOINTS)),
        ("p_norm", None),
        ("phi_hat", Some(N_PARAMS)),
        ("wake_latency_ns", None),
        ("compute_ns", None),
        ("round_trip_ns", None),
        ("deadline_misses", None),
        ("projection_newton_steps", None),
        ("flags", None),
        ("fault", None),
        ("fault_detail", None),
        ("skipped_periods", None),
        ("rt_flags", None),
        ("rt_priority", None),
        ("heap_allocations", None),
        ("state_status", None),
        ("fault_count", None),
        ("resyncs", None),
        ("shaping_flags", None),
        ("param_revision", None),
    ];
    let mut c = Vec::with_capacity(72);
    for (name, n) in columns {
        match n {
            None => c.push(name.to_string()),
            Some(n) => c.extend((1..=n).map(|i| format!("{name}{i}"))),
        }
    }
    // The gains in effect, by their config names: gain_alpha .. gain_k_s.
    c.extend(rtarm_protocol::gain::NAMES.iter().map(|g| format!("gain_{}", g.replace('-', "_"))));
    c
}

/// One CSV row, written value by value.
struct Row<'w, W> {
    out: &'w mut W,
    first: bool,
}

impl<W: Write> Row<'_, W> {
    /// `Display` of an `f64` is the shortest decimal that parses back to the same bits.
    fn v(&mut self, v: impl Display) -> io::Result<()> {
        if !self.first {
            self.out.write_all(b",")?;
        }
        self.first = false;
        write!(self.out, "{v}")
    }
    fn all(&mut self, vs: &[f64]) -> io::Result<()> {
        vs.iter().try_for_each(|v| self.v(v))
    }
}

/// Writes the frames of `contents` as CSV: the [`csv_columns`] header line, then
/// one row per frame. Floats are written with `Display` (shortest round-trip
/// decimal, no exponent; `NaN`, `inf`, `-inf`), so every value parses back to
/// the same bits. The norms are Euclidean, computed as [`Summary`] computes them.
/// `out` is written in small pieces: pass a buffered writer.
pub fn write_csv(contents: &LogContents, out: &mut impl Write) -> io::Result<()> {
    writeln!(out, "{}", csv_columns().join(","))?;
    for t in &contents.frames {
        let mut r = Row { out: &mut *out, first: true };
        r.v(t.header.seq)?;
        r.v(t.state_seq)?;
        r.v(t.t_s)?;
        r.v(t.state_t_s)?;
        r.all(&t.theta)?;
        r.all(&t.theta_dot)?;
        r.all(&t.x)?;
        r.all(&t.x_dot)?;
        r.all(&t.tau)?;
        r.all(&t.x_d)?;
        r.all(&t.e)?;
        r.v(VecM::from(t.e).norm())?;
        r.v(t.beta)?;
        r.v(t.y_a)?;
        r.all(&t.z)?;
        r.v(VecN::from(t.z).norm())?;
        r.all(&t.y)?;
        r.v(VecM::from(t.y).norm())?;
        r.all(&t.p)?;
        r.v(VecN::from(t.p).norm())?;
        r.all(&t.phi_hat)?;
        r.v(t.wake_latency_ns)?;
        r.v(t.compute_ns)?;
        r.v(t.round_trip_ns)?;
        r.v(t.deadline_misses)?;
        r.v(t.projection_newton_steps)?;
        r.v(t.flags)?;
        r.v(t.fault)?;
        r.v(t.fault_detail)?;
        r.v(t.skipped_periods)?;
        r.v(t.rt_flags)?;
        r.v(t.rt_priority)?;
        r.v(t.heap_allocations)?;
        r.v(t.state_status)?;
        r.v(t.fault_count)?;
        r.v(t.resyncs)?;
        r.v(t.shaping_flags)?;
        r.v(t.param_revision)?;
        r.all(&t.gains)?;
        out.write_all(b"\n")?;
    }
    Ok(())
}

/// `rtarm plot <log>`: reads the log, writes the figures and `summary.json` into
/// `out_dir` (created if missing) and returns the paths written, `summary.json` last.
pub fn plot_log(log: &Path, out_dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let contents = crate::mcap_log::read_recording(log)?;
    let (scenario, trace) = trace_from_log(&contents).with_context(|| format!("telemetry log {}", log.display()))?;
    let mut written = plot::write_figures(&scenario, &trace, out_dir)?;
    let summary_path = out_dir.join("summary.json");
    Summary::new(&scenario, &trace).write_json(&summary_path)?;
    written.push(summary_path);
    Ok(written)
}

/// `rtarm export --csv <log>`: writes the log as CSV ([`write_csv`]) to `out`, or
/// to standard output when `None` (a closed pipe there ends the export quietly).
pub fn export_csv(log: &Path, out: Option<&Path>) -> anyhow::Result<()> {
    let contents = crate::mcap_log::read_recording(log)?;
    match out {
        Some(path) => {
            let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
            let mut w = BufWriter::new(file);
            write_csv(&contents, &mut w)
                .and_then(|()| w.flush())
                .with_context(|| format!("cannot write {}", path.display()))
        }
        None => {
            let mut w = BufWriter::new(io::stdout().lock());
            match write_csv(&contents, &mut w).and_then(|()| w.flush()) {
                Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Ok(()),
                r => r.context("cannot write the CSV to standard output"),
            }
        }
    }
}
