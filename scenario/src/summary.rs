//! The statistics of one run that Section 7 of the paper argues from: tracking
//! error, beta (Eq. 66), joint-limit margins and the parameter estimate.
//!
//! Conventions, stated once:
//! * time is the controller's tick time `telemetry.t_s`; windows such as
//!   "t >= 1 s" include a tick that sits on the boundary up to [`WINDOW_TOL_S`]
//!   (k * T is not exact in binary floating point);
//! * ||e|| is the Euclidean norm of e = x_d - x, Eq. (17), in metres;
//! * joint limits are the controller's (`controller.limits`), and every joint is
//!   checked against its own limits directly — never through beta, whose sign
//!   flips back when two joints are out of range (controller-notes 9);
//! * a statistic over an empty set of ticks is `None` (`null` in JSON): a run that
//!   faulted at 0.5 s has no ticks after 1 s.

use crate::runner::Trace;
use crate::scenario::Scenario;
use anyhow::Context;
use rtarm_model::{VecN, N, P};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Tolerance on window boundaries, s.
pub const WINDOW_TOL_S: f64 = 1e-9;
/// Tolerance of the joint-limit check, rad.
pub const JOINT_LIMIT_TOL_RAD: f64 = 1e-6;
/// Start of the "after the initial transient" window, s.
pub const SETTLED_FROM_S: f64 = 1.0;
/// Length of the final window of the tracking error, s.
pub const LAST_WINDOW_S: f64 = 10.0;
/// The torque rate is reported apart for the first ticks (the start-up: the first torque
/// steps from the resting zero), s.
pub const TORQUE_RATE_FROM_S: f64 = 0.01;

/// A figure of summary.json that is not finite is written as the string "NaN",
/// "inf" or "-inf" (JSON has no such numbers, and serde_json would write null,
/// which here means "no data"); read back the same way.
mod explicit {
    use serde::{Deserialize, Deserializer, Serializer};

    #[derive(Deserialize)]
    #[serde(untagged)]
    pub(super) enum Figure {
        Number(f64),
        Word(String),
    }

    pub(super) fn to_f64<E: serde::de::Error>(f: Figure) -> Result<f64, E> {
        match f {
            Figure::Number(v) => Ok(v),
            Figure::Word(w) => match w.as_str() {
                "NaN" => Ok(f64::NAN),
                "inf" => Ok(f64::INFINITY),
                "-inf" => Ok(f64::NEG_INFINITY),
                other => Err(E::custom(format!("expected a number, \"NaN\", \"inf\" or \"-inf\", found \"{other}\""))),
            },
        }
    }

    pub(super) fn word(v: f64) -> &'static str {
        if v.is_nan() {
            "NaN"
        } else if v > 0.0 {
            "inf"
        } else {
            "-inf"
        }
    }

    pub fn serialize<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            None => s.serialize_none(),
            Some(x) if x.is_finite() => s.serialize_some(x),
            Some(x) => s.serialize_some(word(*x)),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        Option::<Figure>::deserialize(d)?.map(to_f64).transpose()
    }
}

/// [`explicit`] for an array of figures.
mod explicit_array {
    use super::explicit::{to_f64, word, Figure};
    use serde::ser::SerializeTuple;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer, const K: usize>(v: &Option<[f64; K]>, s: S) -> Result<S::Ok, S::Error> {
        struct Row<'a, const K: usize>(&'a [f64; K]);
        impl<const K: usize> serde::Serialize for Row<'_, K> {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let mut t = s.serialize_tuple(K)?;
                for x in self.0 {
                    if x.is_finite() {
                        t.serialize_element(x)?;
                    } else {
                        t.serialize_element(word(*x))?;
                    }
                }
                t.end()
            }
        }
        match v {
            None => s.serialize_none(),
            Some(a) => s.serialize_some(&Row(a)),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>, const K: usize>(d: D) -> Result<Option<[f64; K]>, D::Error> {
        let Some(v) = Option::<Vec<Figure>>::deserialize(d)? else { return Ok(None) };
        let n = v.len();
        let vals: Vec<f64> = v.into_iter().map(to_f64).collect::<Result<_, D::Error>>()?;
        vals.try_into().map(Some).map_err(|_| serde::de::Error::invalid_length(n, &"an array of the parameter count"))
    }
}

/// Summary of one run; written as `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Sub-task gain k_s of Eq. (60).
    pub k_s: f64,
    /// Simulated time reached: the last tick's t, s (0 when no tick ran).
    pub duration_s: f64,
    /// Simulated time the scenario asked for, s.
    pub duration_planned_s: f64,
    /// Number of ticks recorded.
    pub ticks: u64,
    /// Number of ticks the scenario asked for (t = 0, T, ..., duration).
    pub ticks_planned: u64,
    /// No fault and every planned tick ran.
    pub completed: bool,
    /// The fault that ended the run early, if any.
    pub fault: Option<String>,
    /// min beta(theta) over all ticks, Eq. (66).
    #[serde(with = "explicit")]
    pub min_beta: Option<f64>,
    /// Ticks where at least one joint is outside [min - 1e-6, max + 1e-6] rad.
    pub joint_limit_violation_ticks: u64,
    /// The same count for each joint.
    pub joint_limit_violation_ticks_per_joint: [u64; N],
    /// max ||e|| over all ticks, m.
    #[serde(with = "explicit")]
    pub max_tracking_error_m: Option<f64>,
    /// max ||e|| over t >= duration_s - 10 s, m.
    #[serde(with = "explicit")]
    pub max_tracking_error_last_10s_m: Option<f64>,
    /// ||e|| at the last tick, m.
    #[serde(with = "explicit")]
    pub final_tracking_error_m: Option<f64>,
    /// min beta over t >= 1 s.
    #[serde(with = "explicit")]
    pub min_beta_after_1s: Option<f64>,
    /// Mean beta over the ticks with t >= 1 s.
    #[serde(with = "explicit")]
    pub mean_beta_after_1s: Option<f64>,
    /// Smallest signed distance of any joint to its nearest limit over t >= 1 s, rad
    /// (negative when outside).
    #[serde(with = "explicit")]
    pub min_joint_margin_after_1s_rad: Option<f64>,
    /// phi_hat at the last tick.
    #[serde(with = "explicit_array")]
    pub phi_hat_final: Option<[f64; P]>,
    /// The plant's true phi.
    pub phi_true: [f64; P],
    /// ||phi_hat_final - phi|| / ||phi||.
    #[serde(with = "explicit")]
    pub phi_hat_rel_error_final: Option<f64>,
    /// max |tau_i| over all ticks and joints, N m (the torque sent, after shaping).
    #[serde(with = "explicit")]
    pub max_torque_nm: Option<f64>,
    /// max |tau_i(k) - tau_i(k-1)| / (t_k - t_(k-1)) over ticks with t_k > 10 ms, N m/s.
    #[serde(with = "explicit")]
    pub max_torque_rate_nm_per_s: Option<f64>,
    /// The same over the ticks with t_k <= 10 ms (the start-up), N m/s.
    #[serde(with = "explicit")]
    pub max_torque_rate_first_10ms_nm_per_s: Option<f64>,
    /// Ticks where the projection of Remark 4 changed the least-squares step.
    pub projection_active_ticks: u64,
    /// Largest number of Newton steps the projection took in one tick.
    pub max_projection_newton_steps: u32,
    /// How the run was executed: two processes over iceoryx2 (absent for an in-process run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ipc: Option<IpcSummary>,
}

/// The two-process side of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IpcSummary {
    pub pacing: String,
    pub daemon_wake: String,
    pub plant_wake: String,
    /// Wall-clock time from starting the processes to both having exited, s.
    pub wall_s: f64,
    /// Deadlines the controller missed (timer pacing; 0 otherwise).
    pub deadline_misses: u64,
    /// Telemetry messages that never reached the recorder.
    pub telemetry_gaps: u64,
    /// Exit status of rtarm-daemon and rtarm-plant-sim, as printed by the OS.
    pub daemon_exit: String,
    pub plant_exit: String,
    /// Telemetry log file (relative to the output directory).
    pub telemetry_log: String,
    /// The same telemetry as an MCAP recording with ROS 2 messages (relative to the
    /// output directory; docs/recording.md).
    #[serde(default)]
    pub telemetry_mcap: String,
    /// The plant: `rtarm-plant-sim`, or the `--plant-cmd` driver command.
    #[serde(default)]
    pub plant_driver: String,
    /// Gains at the first tick and after every accepted live change
    /// (`rtarm param set`), from the telemetry's `gains` and `param_revision`.
    #[serde(default)]
    pub gains: Vec<GainsInEffect>,
}

/// The gains in effect from one tick on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GainsInEffect {
    /// Telemetry sequence number and controller time from which they apply.
    pub from_seq: u64,
    pub from_t_s: f64,
    /// Accepted live changes before this tick.
    pub revision: u32,
    /// As in `[controller.gains]` (the same keys).
    pub gains: rtarm_control::Gains,
}

/// The entries of [`IpcSummary::gains`]: the first control tick's gains and
/// every tick at which the revision count steps (stop records are skipped).
pub fn gains_in_effect(frames: &[rtarm_protocol::Telemetry]) -> Vec<GainsInEffect> {
    let mut out: Vec<GainsInEffect> = Vec::new();
    for f in frames.iter().filter(|f| f.flags & rtarm_protocol::telemetry_flags::SAFE_COMMAND == 0) {
        if out.last().is_some_and(|g| g.revision == f.param_revision) {
            continue;
        }
        out.push(GainsInEffect {
            from_seq: f.header.seq,
            from_t_s: f.t_s,
            revision: f.param_revision,
            gains: rtarm_daemon::params::gains_from_array(&f.gains),
        });
    }
    out
}

/// Running min / max / mean of a scalar.
#[derive(Debug, Clone, Copy)]
struct Stat {
    n: u64,
    min: f64,
    max: f64,
    sum: f64,
}

impl Stat {
    const EMPTY: Stat = Stat { n: 0, min: f64::INFINITY, max: f64::NEG_INFINITY, sum: 0.0 };

    fn push(&mut self, v: f64) {
        self.n += 1;
        // f64::min/max would skip a NaN; a NaN must show up in the summary.
        self.min = if v < self.min || v.is_nan() { v } else { self.min };
        self.max = if v > self.max || v.is_nan() { v } else { self.max };
        self.sum += v;
    }
    fn min(&self) -> Option<f64> {
        (self.n > 0).then_some(self.min)
    }
    fn max(&self) -> Option<f64> {
        (self.n > 0).then_some(self.max)
    }
    fn mean(&self) -> Option<f64> {
        (self.n > 0).then(|| self.sum / self.n as f64)
    }
}

impl Summary {
    /// Computes the summary of `trace`, a run of `scenario`.
    pub fn new(scenario: &Scenario, trace: &Trace) -> Summary {
        let limits = &scenario.controller.limits;
        let samples = &trace.samples;
        let duration_s = samples.last().map_or(0.0, |s| s.telemetry.t_s);
        let last_from_s = duration_s - LAST_WINDOW_S;

        let mut beta = Stat::EMPTY;
        let mut beta_settled = Stat::EMPTY;
        let mut err = Stat::EMPTY;
        let mut err_last = Stat::EMPTY;
        let mut margin_settled = Stat::EMPTY;
        let mut violation_ticks = 0u64;
        let mut violation_per_joint = [0u64; N];
        let mut projection_active_ticks = 0u64;
        let mut max_projection_newton_steps = 0u32;
        let mut torque = Stat::EMPTY;
        let mut torque_rate = Stat::EMPTY;
        let mut torque_rate_start = Stat::EMPTY;
        let mut prev: Option<(f64, VecN)> = None;

        for s in samples {
            let tm = &s.telemetry;
            let theta = &s.plant.theta;
            let e = tm.e.norm();
            beta.push(tm.beta);
            err.push(e);
            if tm.t_s >= last_from_s - WINDOW_TOL_S {
                err_last.push(e);
            }
            if tm.t_s >= SETTLED_FROM_S - WINDOW_TOL_S {
                beta_settled.push(tm.beta);
                margin_settled.push(limits.min_margin(theta));
            }
            let mut any = false;
            for (i, count) in violation_per_joint.iter_mut().enumerate() {
                let inside = theta[i] >= limits.min_rad[i] - JOINT_LIMIT_TOL_RAD
                    && theta[i] <= limits.max_rad[i] + JOINT_LIMIT_TOL_RAD;
                if !inside {
                    *count += 1;
                    any = true;
                }
            }
            violation_ticks += u64::from(any);
            projection_active_ticks += u64::from(tm.projection_active);
            max_projection_newton_steps = max_projection_newton_steps.max(tm.projection_newton_steps);
            torque.push(s.tau.amax());
            if let Some((t_prev, tau_prev)) = prev {
                let rate = (s.tau - tau_prev).amax() / (tm.t_s - t_prev);
                if tm.t_s > TORQUE_RATE_FROM_S + WINDOW_TOL_S {
                    torque_rate.push(rate);
                } else {
                    torque_rate_start.push(rate);
                }
            }
            prev = Some((tm.t_s, s.tau));
        }

        let last = samples.last();
        let phi_hat_final = last.map(|s| s.telemetry.phi_hat);
        let ticks = samples.len() as u64;
        Summary {
            scenario: scenario.name.clone(),
            k_s: scenario.controller.gains.k_s,
            duration_s,
            duration_planned_s: scenario.duration_s,
            ticks,
            ticks_planned: scenario.ticks(),
            completed: trace.fault.is_none() && ticks == scenario.ticks(),
            fault: trace.fault.as_ref().map(|f| f.to_string()),
            min_beta: beta.min(),
            joint_limit_violation_ticks: violation_ticks,
            joint_limit_violation_ticks_per_joint: violation_per_joint,
            max_tracking_error_m: err.max(),
            max_tracking_error_last_10s_m: err_last.max(),
            final_tracking_error_m: last.map(|s| s.telemetry.e.norm()),
            min_beta_after_1s: beta_settled.min(),
            mean_beta_after_1s: beta_settled.mean(),
            min_joint_margin_after_1s_rad: margin_settled.min(),
            phi_hat_final: phi_hat_final.map(|p| p.into()),
            phi_true: trace.phi_true.into(),
            phi_hat_rel_error_final: phi_hat_final.map(|p| (p - trace.phi_true).norm() / trace.phi_true.norm()),
            max_torque_nm: torque.max(),
            max_torque_rate_nm_per_s: torque_rate.max(),
            max_torque_rate_first_10ms_nm_per_s: torque_rate_start.max(),
            projection_active_ticks,
            max_projection_newton_steps,
            ipc: None,
        }
    }

    /// Writes the summary as pretty-printed JSON.
    pub fn write_json(&self, path: &Path) -> anyhow::Result<()> {
        let mut text = serde_json::to_string_pretty(self).context("cannot serialise the summary")?;
        text.push('\n');
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    /// One line for a person: ticks, duration, late error, beta, violations, fault.
    pub fn human_line(&self) -> String {
        let mut line = format!(
            "{}: k_s = {}, {} of {} ticks, {:.3} s; max |e| last 10 s {} mm; min beta after 1 s {}; \
             joint-limit violations {} ticks {:?}",
            self.scenario,
            self.k_s,
            self.ticks,
            self.ticks_planned,
            self.duration_s,
            fmt_opt(self.max_tracking_error_last_10s_m.map(|e| e * 1e3), 3),
            fmt_opt(self.min_beta_after_1s, 4),
            self.joint_limit_violation_ticks,
            self.joint_limit_violation_ticks_per_joint,
        );
        match &self.fault {
            Some(f) => line.push_str(&format!("; FAULT: {f}")),
            None if !self.completed => line.push_str("; INCOMPLETE"),
            None => {}
        }
        line
    }
}

/// The comparison the paper makes with Figs. 5 and 6: the first summary with
/// k_s > 0 against the first with k_s = 0. `None` unless both exist.
pub fn sub_task_comparison(summaries: &[Summary]) -> Option<String> {
    let on = summaries.iter().find(|s| s.k_s > 0.0)?;
    let off = summaries.iter().find(|s| s.k_s == 0.0)?;
    Some(format!(
        "sub-task effect: min joint margin after 1 s ks{}={} rad vs ks{}={} rad, mean beta after 1 s {} vs {}",
        on.k_s,
        fmt_opt(on.min_joint_margin_after_1s_rad, 4),
        off.k_s,
        fmt_opt(off.min_joint_margin_after_1s_rad, 4),
        fmt_opt(on.mean_beta_after_1s, 3),
        fmt_opt(off.mean_beta_after_1s, 3),
    ))
}

fn fmt_opt(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "n/a".to_string(), |v| format!("{v:.decimals$}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runner::{RunFault, Sample};
    use rtarm_control::Telemetry;
    use rtarm_model::{JointLimits, VecM, VecN, VecP};
    use rtarm_plant_sim::{PlantFault, PlantState};

    const TOML: &str = include_str!("../../deploy/scenarios/paper-ks2.toml");

    /// A 1 kHz scenario of 12 s (12 001 planned ticks) with the paper's limits and k_s = 2.
    fn scenario() -> Scenario {
        let mut s = Scenario::parse(TOML, "paper-ks2.toml").unwrap();
        s.name = "hand-made".into();
        s.duration_s = 12.0;
        s.controller.rate_hz = 1000.0;
        s.controller.limits = JointLimits::PAPER;
        s.controller.gains.k_s = 2.0;
        s
    }

    fn phi_true() -> VecP {
        VecP::from([1.0, 2.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0]) // ||phi|| = 5
    }

    /// A tick at `t_s` with the given theta, e and beta; phi_hat = 0.
    fn sample(t_s: f64, theta: [f64; 3], e: [f64; 2], beta: f64, steps: Option<u32>) -> Sample {
        let plant = PlantState {
            t_s,
            theta: VecN::from(theta),
            theta_dot: VecN::zeros(),
            x: VecM::zeros(),
            x_dot: VecM::zeros(),
        };
        let telemetry = Telemetry {
            t_s,
            x_d: VecM::zeros(),
            e: VecM::from(e),
            beta,
            y_a: 0.0,
            z: VecN::zeros(),
            y: VecM::zeros(),
            p: VecN::zeros(),
            phi_hat: VecP::zeros(),
            projection_active: steps.is_some(),
            projection_newton_steps: steps.unwrap_or(0),
        };
        Sample { plant, tau: VecN::zeros(), shaping_flags: 0, telemetry }
    }

    /// Limits: min [0.5, 0.5, 0.1], max [2.0, 2.0, 6.0] rad. The comments give each
    /// tick's smallest joint margin where it matters.
    fn hand_trace() -> Trace {
        let inside = [1.0, 1.0, 3.0]; // margins 0.5, 0.5, 2.9 -> 0.5
        let mut phi_hat_last = sample(12.0, [1.2, 1.0, 3.0], [0.0, 0.002], 2.0, None);
        phi_hat_last.telemetry.phi_hat = VecP::from([1.0, 2.0, 2.0, 0.0, 0.0, 0.0, 0.0, 3.0, 4.0]);
        let samples = vec![
            // t < 1 s: only the all-tick statistics see these.
            sample(0.0, [0.5, 0.5, 3.3], [0.0, 0.0], 0.0, None),
            sample(0.5, [0.4, 0.5, 3.3], [0.3, 0.4], -5.0, Some(7)), // joint 1 out; ||e|| = 0.5
            // t >= 1 s (the boundary tick included).
            sample(1.0, [1.9, 1.0, 3.0], [0.18, 0.24], 1.0, None), // margin 0.1; ||e|| = 0.3
            // t >= 2 s = duration - 10 s: the last window, its boundary tick included.
            sample(2.0, inside, [0.09, 0.12], 3.0, Some(3)), // ||e|| = 0.15
            sample(2.0 + 1e-12, [1.0, 2.1, 3.0], [0.06, 0.08], 0.25, None), // joint 2 out by 0.1; ||e|| = 0.1
            sample(7.0, [1.0, 2.0 + 5e-7, 3.0], [0.0, 0.02], 4.0, Some(12)), // within the 1e-6 tolerance
            sample(9.0, [1.0, 1.0, 6.0 + 2e-6], [0.0, 0.0], 3.75, None), // joint 3 out by 2e-6
            phi_hat_last,
        ];
        Trace { samples, phi_true: phi_true(), fault: None }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.abs().max(1.0)
    }

    #[test]
    fn hand_made_trace_gives_exact_statistics() {
        let s = Summary::new(&scenario(), &hand_trace());
        assert_eq!(s.scenario, "hand-made");
        assert_eq!(s.k_s, 2.0);
        assert_eq!(s.duration_s, 12.0);
        assert_eq!(s.duration_planned_s, 12.0);
        assert_eq!(s.ticks, 8);
        assert_eq!(s.ticks_planned, 12_001);
        assert!(!s.completed, "8 of 12 001 ticks is not complete");
        assert_eq!(s.fault, None);
        // The beta of t = 0.5 s counts for min_beta only.
        assert_eq!(s.min_beta, Some(-5.0));
        assert_eq!(s.min_beta_after_1s, Some(0.25));
        // Mean over t = 1, 2, 2+, 7, 9, 12: (1 + 3 + 0.25 + 4 + 3.75 + 2) / 6 = 14 / 6.
        assert!(close(s.mean_beta_after_1s.unwrap(), 14.0 / 6.0));
        // Joint 1 out at 0.5 s, joint 2 out at 2+ s, joint 3 out at 9 s; 2 + 5e-7 is tolerated.
        assert_eq!(s.joint_limit_violation_ticks, 3);
        assert_eq!(s.joint_limit_violation_ticks_per_joint, [1, 1, 1]);
        assert!(close(s.max_tracking_error_m.unwrap(), 0.5));
        // Window [2, 12] s: ||e|| = 0.15 (on the boundary), 0.1, 0.02, 0, 0.002; not the 0.3 at 1 s.
        assert!(close(s.max_tracking_error_last_10s_m.unwrap(), 0.15));
        assert!(close(s.final_tracking_error_m.unwrap(), 0.002));
        // Over t >= 1 s the smallest margin is joint 2 at 2.1 rad: 2.0 - 2.1.
        assert!(close(s.min_joint_margin_after_1s_rad.unwrap(), -0.1));
        assert_eq!(s.phi_hat_final, Some([1.0, 2.0, 2.0, 0.0, 0.0, 0.0, 0.0, 3.0, 4.0]));
        assert_eq!(s.phi_true, [1.0, 2.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0]);
        // ||phi_hat - phi|| = 3, ||phi|| = 5.
        assert!(close(s.phi_hat_rel_error_final.unwrap(), 0.6));
        assert_eq!(s.projection_active_ticks, 3);
        assert_eq!(s.max_projection_newton_steps, 12);
    }

    #[test]
    fn last_window_includes_its_boundary_tick() {
        // Ticks at k * 1 ms: the t = 35 s boundary of a 45 s run must be in the window
        // even though 35_000 * 0.001 is not exactly 35 in binary.
        let mut sc = scenario();
        sc.duration_s = 45.0;
        let t0 = 35_000.0 * 0.001 - 5e-15;
        let samples = vec![
            sample(34.999, [1.0; 3], [0.9, 0.0], 1.0, None),
            sample(t0, [1.0; 3], [0.2, 0.0], 1.0, None),
            sample(45_000.0 * 0.001, [1.0; 3], [0.1, 0.0], 1.0, None),
        ];
        let s = Summary::new(&sc, &Trace { samples, phi_true: phi_true(), fault: None });
        assert!(close(s.max_tracking_error_last_10s_m.unwrap(), 0.2));
        assert!(close(s.max_tracking_error_m.unwrap(), 0.9));
    }

    #[test]
    fn violation_on_one_joint_only_is_counted_for_that_joint() {
        // theta_2 above its max for two ticks, theta_1 and theta_3 inside throughout.
        let samples = vec![
            sample(0.0, [1.0, 1.0, 3.0], [0.0; 2], 1.0, None),
            sample(1.0, [1.0, 2.2, 3.0], [0.0; 2], 1.0, None),
            sample(2.0, [1.0, 2.0 + 2e-6, 3.0], [0.0; 2], 1.0, None),
            sample(3.0, [1.0, 2.0, 3.0], [0.0; 2], 1.0, None),
        ];
        let s = Summary::new(&scenario(), &Trace { samples, phi_true: phi_true(), fault: None });
        assert_eq!(s.joint_limit_violation_ticks, 2);
        assert_eq!(s.joint_limit_violation_ticks_per_joint, [0, 2, 0]);
        assert!(close(s.min_joint_margin_after_1s_rad.unwrap(), -0.2));
    }

    #[test]
    fn two_joints_out_with_positive_beta_still_count_as_violations() {
        // controller-notes 9: theta = [0.03, 2.27, 3.22] gives beta = +6.4.
        let limits = scenario().controller.limits;
        let theta = VecN::from([0.03, 2.27, 3.22]);
        let beta = limits.beta(&theta);
        assert!(beta > 6.0);
        let samples = vec![sample(0.0, [0.03, 2.27, 3.22], [0.0; 2], beta, None)];
        let s = Summary::new(&scenario(), &Trace { samples, phi_true: phi_true(), fault: None });
        assert_eq!(s.joint_limit_violation_ticks, 1);
        assert_eq!(s.joint_limit_violation_ticks_per_joint, [1, 1, 0]);
    }

    #[test]
    fn faulted_run_is_not_completed_and_reports_the_fault() {
        let mut trace = hand_trace();
        trace.samples.truncate(2);
        trace.fault = Some(RunFault::Plant { t_s: 0.5, fault: PlantFault::NonFiniteState });
        let s = Summary::new(&scenario(), &trace);
        assert!(!s.completed);
        assert_eq!(
            s.fault.as_deref(),
            Some("plant fault at t = 0.500 s: plant state became non-finite (integration diverged)")
        );
        assert_eq!(s.duration_s, 0.5);
        // No tick after 1 s: those statistics are absent, not made up.
        assert_eq!(s.min_beta_after_1s, None);
        assert_eq!(s.mean_beta_after_1s, None);
        assert_eq!(s.min_joint_margin_after_1s_rad, None);
        assert!(close(s.max_tracking_error_last_10s_m.unwrap(), 0.5));
        assert!(s.human_line().contains("FAULT: plant fault at t = 0.500 s"));
    }

    #[test]
    fn empty_trace_has_no_statistics_and_round_trips_through_json() {
        let trace = Trace {
            samples: vec![],
            phi_true: phi_true(),
            fault: Some(RunFault::Controller { t_s: 0.0, fault: rtarm_control::ControlFault::KinematicSingularity }),
        };
        let s = Summary::new(&scenario(), &trace);
        assert_eq!((s.ticks, s.duration_s, s.completed), (0, 0.0, false));
        assert_eq!((s.min_beta, s.max_tracking_error_m, s.phi_hat_final), (None, None, None));
        let back: Summary = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn non_finite_figures_are_explicit_strings_not_null() {
        let trace = Trace { samples: vec![], phi_true: phi_true(), fault: None };
        let mut s = Summary::new(&scenario(), &trace);
        s.max_tracking_error_m = Some(f64::NAN);
        s.max_torque_nm = Some(f64::INFINITY);
        s.min_joint_margin_after_1s_rad = Some(f64::NEG_INFINITY);
        s.final_tracking_error_m = Some(1.5e-4);
        let mut phi = [0.25; P];
        phi[3] = f64::NAN;
        s.phi_hat_final = Some(phi);
        let v: serde_json::Value = serde_json::to_value(&s).unwrap();
        assert_eq!(v["max_tracking_error_m"], "NaN");
        assert_eq!(v["max_torque_nm"], "inf");
        assert_eq!(v["min_joint_margin_after_1s_rad"], "-inf");
        assert_eq!(v["final_tracking_error_m"], 1.5e-4);
        assert_eq!(v["min_beta"], serde_json::Value::Null, "no data stays null");
        assert_eq!(v["phi_hat_final"][3], "NaN");
        assert_eq!(v["phi_hat_final"][0], 0.25);
        let back: Summary = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert!(back.max_tracking_error_m.unwrap().is_nan() && back.phi_hat_final.unwrap()[3].is_nan());
        assert_eq!(back.max_torque_nm, Some(f64::INFINITY));
        let bad = serde_json::to_string(&s).unwrap().replace("\"-inf\"", "\"minus\"");
        let e = serde_json::from_str::<Summary>(&bad).unwrap_err().to_string();
        assert!(e.contains("expected a number, \"NaN\", \"inf\" or \"-inf\", found \"minus\""), "{e}");
    }

    #[test]
    fn completed_run_and_comparison_line() {
        let mut sc = scenario();
        sc.duration_s = 0.002; // ticks at 0, 1, 2 ms
        let samples = (0..3).map(|k| sample(k as f64 * 1e-3, [1.0; 3], [0.0; 2], 1.0, None)).collect();
        let on = Summary::new(&sc, &Trace { samples, phi_true: phi_true(), fault: None });
        assert!(on.completed);
        assert_eq!(on.ticks, 3);

        let mut ks2 = Summary::new(&scenario(), &hand_trace());
        let mut ks0 = ks2.clone();
        ks0.k_s = 0.0;
        ks0.min_joint_margin_after_1s_rad = Some(0.026);
        ks0.mean_beta_after_1s = Some(1.8);
        ks2.min_joint_margin_after_1s_rad = Some(0.041);
        ks2.mean_beta_after_1s = Some(2.38);
        assert_eq!(
            sub_task_comparison(&[ks0.clone(), ks2.clone()]).unwrap(),
            "sub-task effect: min joint margin after 1 s ks2=0.0410 rad vs ks0=0.0260 rad, mean beta after 1 s 2.380 vs 1.800"
        );
        assert_eq!(sub_task_comparison(&[ks2]), None);
    }

    #[test]
    fn torque_peak_and_rate_with_the_first_10_ms_apart() {
        let s = scenario();
        let taus: [(f64, [f64; 3]); 5] = [
            (0.000, [0.0, 0.0, 0.0]),
            (0.005, [0.0, 2.0, 0.0]),   // start-up: 400 N m/s
            (0.010, [0.0, 2.0, 0.0]),   // still the first 10 ms: 0
            (0.011, [0.0, 2.0, -0.25]), // 250 N m/s
            (0.012, [-3.0, 2.0, -0.3]), // 3000 N m/s on joint 1; |tau| peak 3
        ];
        let samples = taus
            .iter()
            .map(|&(t, tau)| Sample { tau: VecN::from(tau), ..sample(t, [0.1, 0.2, 0.3], [0.0, 0.0], 1.0, None) })
            .collect();
        let trace = Trace { samples, phi_true: phi_true(), fault: None };
        let sm = Summary::new(&s, &trace);
        assert_eq!(sm.max_torque_nm, Some(3.0));
        let rate = sm.max_torque_rate_nm_per_s.unwrap();
        assert!((rate - 3000.0).abs() < 1e-6, "{rate}");
        let start = sm.max_torque_rate_first_10ms_nm_per_s.unwrap();
        assert!((start - 400.0).abs() < 1e-9, "{start}");
        let empty = Summary::new(&s, &Trace { samples: vec![], phi_true: phi_true(), fault: None });
        assert_eq!((empty.max_torque_nm, empty.max_torque_rate_nm_per_s, empty.max_torque_rate_first_10ms_nm_per_s), (None, None, None));
    }
}
