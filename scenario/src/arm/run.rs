//! The in-process closed loop of an arm scenario: the general law and the
//! general plant in lockstep, the torque held over each period, the torque
//! limits applied between them (saturation counted, never silent).

use super::file::LoadedArmScenario;
use nalgebra::Vector3;
use rtarm_control::arm::{ArmController, ArmStateN, ArmTelemetry};
use rtarm_model::chain::{JVec, LINK_PARAMS};
use rtarm_plant_sim::chain_plant::{ChainPlant, ChainPlantState};

/// One tick: what the controller saw and did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSample {
    pub plant: ChainPlantState,
    /// Torque applied (after the limits).
    pub tau: JVec,
    /// Torque the law demanded.
    pub tau_law: JVec,
    pub saturated: bool,
    pub telemetry: ArmTelemetry,
    /// The estimate of the last link's mass and first moment [m, h_x, h_y, h_z].
    pub last_link_estimate: [f64; 4],
}

/// The record of a run.
#[derive(Debug, Clone)]
pub struct ArmTrace {
    pub samples: Vec<ArmSample>,
    pub n: usize,
    pub m: usize,
    /// The plant's last link [m, h] (with the payload) and the controller's prior of it.
    pub last_link_truth: [f64; 4],
    pub last_link_prior: [f64; 4],
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    pub effort_limit: Vec<f64>,
    pub fault: Option<String>,
}

fn last_link(v: &[f64], n: usize) -> [f64; 4] {
    let o = LINK_PARAMS * (n - 1);
    [v[o], v[o + 1], v[o + 2], v[o + 3]]
}

/// Builds the law and the plant of a scenario.
pub fn build(s: &LoadedArmScenario) -> anyhow::Result<(ArmController, ChainPlant)> {
    let sc = &s.scenario;
    let law = ArmController::new(sc.controller.clone(), s.chain.clone(), None)?;
    let n = s.chain.n();
    let qd0 = sc.initial.qd_rad_s.clone().unwrap_or_else(|| vec![0.0; n]);
    let plant = ChainPlant::new(
        s.chain.clone(),
        sc.plant.payload,
        Vector3::from(sc.controller.task.offset_m),
        sc.plant.substeps,
        &sc.initial.q_rad,
        &qd0,
    )?;
    Ok((law, plant))
}

/// Runs the scenario to its end or its first fault; `observe` sees the law after every tick.
pub fn run_arm_with(s: &LoadedArmScenario, mut observe: impl FnMut(&ArmController, &ArmSample)) -> anyhow::Result<ArmTrace> {
    let (mut law, mut plant) = build(s)?;
    let sc = &s.scenario;
    let n = s.chain.n();
    let m = sc.controller.task.kind.dims();
    let limit: Vec<f64> = sc.safety.limits(&s.chain);
    let ticks = sc.ticks();
    let period_s = sc.controller.period_s();
    let mut samples = Vec::with_capacity(ticks as usize);
    let mut fault = None;
    let mut state = plant.state();
    let truth = law.compact(&plant.true_params());
    let last_link_truth = last_link(truth.as_slice(), n);
    let last_link_prior = last_link(law.pi_hat().as_slice(), n);
    for k in 0..ticks {
        let t_s = k as f64 * period_s;
        let mut x = Vector3::zeros();
        let mut xd = Vector3::zeros();
        for i in 0..m {
            x[i] = state.x[i];
            xd[i] = state.x_dot[i];
        }
        let st = ArmStateN { q: state.q, qd: state.qd, x, x_dot: xd };
        let (tau_law, telemetry) = match law.step(t_s, &st) {
            Ok(o) => o,
            Err(f) => {
                fault = Some(format!("controller fault at t = {t_s:.3} s: {f}"));
                break;
            }
        };
        let mut tau = tau_law;
        let mut saturated = false;
        for i in 0..n {
            if tau[i].abs() > limit[i] {
                tau[i] = limit[i].copysign(tau[i]);
                saturated = true;
            }
        }
        if saturated {
            law.set_applied_torque(tau);
        }
        let sample = ArmSample { plant: state, tau, tau_law, saturated, telemetry, last_link_estimate: last_link(law.pi_hat().as_slice(), n) };
        observe(&law, &sample);
        samples.push(sample);
        if saturated && sc.safety.fault_on_saturation {
            fault = Some(format!("torque limit reached at t = {t_s:.3} s (safety.fault-on-saturation)"));
            break;
        }
        if k + 1 == ticks {
            break;
        }
        state = match plant.step(&tau, period_s) {
            Ok(s) => s,
            Err(f) => {
                fault = Some(format!("plant fault at t = {t_s:.3} s: {f}"));
                break;
            }
        };
    }
    Ok(ArmTrace {
        samples,
        n,
        m,
        last_link_truth,
        last_link_prior,
        lower: s.chain.joints().iter().map(|j| j.lower).collect(),
        upper: s.chain.joints().iter().map(|j| j.upper).collect(),
        effort_limit: limit,
        fault,
    })
}

pub fn run_arm(s: &LoadedArmScenario) -> anyhow::Result<ArmTrace> {
    run_arm_with(s, |_, _| {})
}
