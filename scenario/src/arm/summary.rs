//! summary.json of an arm scenario: the outcome figures a user compares runs by.

// The loops index several parallel per-link arrays by the link number.
#![allow(clippy::needless_range_loop)]

use super::file::LoadedArmScenario;
use super::run::ArmTrace;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Joint positions count as outside their limits beyond this (rad or m).
pub const LIMIT_TOLERANCE: f64 = 1e-6;
/// The tracking windows: the last 10 s, and everything after the first 1 s.
pub const LATE_WINDOW_S: f64 = 10.0;
pub const SETTLE_S: f64 = 1.0;
/// The torque rate is reported after this start-up time.
pub const RATE_AFTER_S: f64 = 0.01;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PayloadReport {
    /// The last link's mass (kg) and first moment (kg m, in its frame): the
    /// plant's (with the payload), the controller's prior, its final estimate.
    pub mass_true_kg: f64,
    pub mass_prior_kg: f64,
    pub mass_final_kg: f64,
    pub first_moment_true_kgm: [f64; 3],
    pub first_moment_prior_kgm: [f64; 3],
    pub first_moment_final_kgm: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmSummary {
    pub scenario: String,
    /// The URDF's `<robot name>`.
    pub arm: String,
    pub joints: usize,
    pub task_dims: usize,
    pub adaptation: bool,
    /// The sub-task's kind, or "none".
    pub subtask: String,
    pub completed: bool,
    pub fault: Option<String>,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub ticks: usize,
    /// max ||e|| over the last 10 s, and after the first 1 s (m).
    pub max_error_late_m: f64,
    pub max_error_after_settle_m: f64,
    pub rms_error_late_m: f64,
    /// Ticks with a joint more than 1e-6 outside its URDF limits.
    pub joint_limit_violation_ticks: usize,
    /// Smallest distance of each joint to its nearest limit over the run (rad).
    pub min_joint_margin_rad: Vec<f64>,
    pub smallest_joint_margin_rad: f64,
    /// min beta after the first 1 s (0 without a sub-task).
    pub min_beta_after_settle: f64,
    pub max_torque_nm: f64,
    /// max |tau_k - tau_k-1| / T after the first 10 ms.
    pub max_torque_rate_nm_per_s: f64,
    /// Largest |tau_i| / limit_i of the torque the law demanded (limit_i: the torque
    /// limit of `[safety]`, the URDF's effort limit by default).
    pub max_torque_ratio: f64,
    /// Ticks at which a demand was saturated to the torque limit.
    pub saturated_ticks: usize,
    pub projection_active_ticks: usize,
    pub max_projection_newton_steps: u32,
    pub payload_link: PayloadReport,
}

impl ArmSummary {
    pub fn new(s: &LoadedArmScenario, trace: &ArmTrace) -> Self {
        let sc = &s.scenario;
        let n = trace.n;
        let t_end = trace.samples.last().map_or(0.0, |x| x.telemetry.t_s);
        let mut max_late = 0.0f64;
        let mut sum_late = 0.0;
        let mut cnt_late = 0usize;
        let mut max_settle = 0.0f64;
        let mut violations = 0;
        let mut margins = vec![f64::INFINITY; n];
        let mut min_beta = f64::INFINITY;
        let (mut max_tau, mut max_rate, mut max_ratio) = (0.0f64, 0.0f64, 0.0f64);
        let period = sc.controller.period_s();
        let mut prev: Option<rtarm_model::chain::JVec> = None;
        for smp in &trace.samples {
            let t = smp.telemetry.t_s;
            let e = smp.telemetry.e.norm();
            if t >= sc.duration_s - LATE_WINDOW_S {
                max_late = max_late.max(e);
                sum_late += e * e;
                cnt_late += 1;
            }
            if t >= SETTLE_S {
                max_settle = max_settle.max(e);
                min_beta = min_beta.min(smp.telemetry.beta);
            }
            let mut out = false;
            for i in 0..n {
                let q = smp.plant.q[i];
                let m = (q - trace.lower[i]).min(trace.upper[i] - q);
                margins[i] = margins[i].min(m);
                out |= m < -LIMIT_TOLERANCE;
                max_tau = max_tau.max(smp.tau[i].abs());
                max_ratio = max_ratio.max(smp.tau_law[i].abs() / trace.effort_limit[i]);
            }
            violations += out as usize;
            if let Some(p) = prev {
                if t >= RATE_AFTER_S {
                    max_rate = max_rate.max((smp.tau - p).amax() / period);
                }
            }
            prev = Some(smp.tau);
        }
        let last = trace.samples.last().map(|x| x.last_link_estimate).unwrap_or(trace.last_link_prior);
        let three = |v: [f64; 4]| [v[1], v[2], v[3]];
        let completed = trace.fault.is_none() && (t_end - sc.duration_s).abs() < 0.5 * period;
        ArmSummary {
            scenario: sc.name.clone(),
            arm: s.robot_name.clone(),
            joints: n,
            task_dims: trace.m,
            adaptation: sc.controller.estimator.adapt,
            subtask: sc.controller.subtask.name().to_string(),
            completed,
            fault: trace.fault.clone(),
            duration_s: sc.duration_s,
            rate_hz: sc.controller.rate_hz,
            ticks: trace.samples.len(),
            max_error_late_m: max_late,
            max_error_after_settle_m: max_settle,
            rms_error_late_m: if cnt_late > 0 { (sum_late / cnt_late as f64).sqrt() } else { f64::NAN },
            joint_limit_violation_ticks: violations,
            smallest_joint_margin_rad: margins.iter().copied().fold(f64::INFINITY, f64::min),
            min_joint_margin_rad: margins,
            min_beta_after_settle: if min_beta.is_finite() { min_beta } else { 0.0 },
            max_torque_nm: max_tau,
            max_torque_rate_nm_per_s: max_rate,
            max_torque_ratio: max_ratio,
            saturated_ticks: trace.samples.iter().filter(|x| x.saturated).count(),
            projection_active_ticks: trace.samples.iter().filter(|x| x.telemetry.projection_active).count(),
            max_projection_newton_steps: trace.samples.iter().map(|x| x.telemetry.projection_newton_steps).max().unwrap_or(0),
            payload_link: PayloadReport {
                mass_true_kg: trace.last_link_truth[0],
                mass_prior_kg: trace.last_link_prior[0],
                mass_final_kg: last[0],
                first_moment_true_kgm: three(trace.last_link_truth),
                first_moment_prior_kgm: three(trace.last_link_prior),
                first_moment_final_kgm: three(last),
            },
        }
    }

    pub fn write_json(&self, path: &Path) -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(self)?;
        std::fs::write(path, text + "\n").map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))
    }

    /// One line for the terminal.
    pub fn human_line(&self) -> String {
        format!(
            "{}: {} ({} joints, m = {}), adaptation {}, sub-task {}: max |e| last {:.0} s {:.3} mm, after {:.0} s {:.2} mm; \
             joint-limit ticks {}, smallest margin {:.3} rad; max |tau| {:.1} N m ({:.0} % of effort), {} saturated ticks; \
             payload-link mass {:.3} kg (true {:.3}, prior {:.3}){}",
            self.scenario,
            self.arm,
            self.joints,
            self.task_dims,
            if self.adaptation { "on" } else { "off" },
            self.subtask,
            LATE_WINDOW_S,
            self.max_error_late_m * 1e3,
            SETTLE_S,
            self.max_error_after_settle_m * 1e3,
            self.joint_limit_violation_ticks,
            self.smallest_joint_margin_rad,
            self.max_torque_nm,
            self.max_torque_ratio * 100.0,
            self.saturated_ticks,
            self.payload_link.mass_final_kg,
            self.payload_link.mass_true_kg,
            self.payload_link.mass_prior_kg,
            if self.completed { String::new() } else { format!("; ENDED EARLY: {}", self.fault.as_deref().unwrap_or("?")) }
        )
    }
}
