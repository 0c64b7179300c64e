//! The in-process closed loop: the controller's [`Tick`] (law and command
//! shaping) and the plant integrator in one process, in lockstep, no IPC. The
//! two-process system runs the same `Tick` in the daemon and the same plant in
//! `rtarm-plant-sim`, so the two traces agree bit for bit.

use crate::scenario::Scenario;
use rtarm_control::{ArmState, ControlFault, Controller, Telemetry, Tick};
use rtarm_model::{VecN, VecP};
use rtarm_plant_sim::{Plant, PlantFault, PlantState};

/// One tick of the closed loop: the state the controller saw and what it did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub plant: PlantState,
    /// The torque applied (after shaping).
    pub tau: VecN,
    /// [`rtarm_control::safety::shaping_flags`] of the tick.
    pub shaping_flags: u32,
    pub telemetry: Telemetry,
}

/// Why a run ended early.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunFault {
    #[error("controller fault at t = {t_s:.3} s: {fault}")]
    Controller { t_s: f64, fault: ControlFault },
    #[error("plant fault at t = {t_s:.3} s: {fault}")]
    Plant { t_s: f64, fault: PlantFault },
    /// A two-process run ended early (a process faulted or exited, see its log).
    #[error("{0}")]
    Process(String),
}

/// The record of a run.
#[derive(Debug, Clone)]
pub struct Trace {
    pub samples: Vec<Sample>,
    /// The plant's true phi (for phi_hat error reports).
    pub phi_true: VecP,
    pub fault: Option<RunFault>,
}

/// Builds the plant and controller of a scenario.
pub fn build(s: &Scenario) -> anyhow::Result<(Plant, Controller)> {
    Ok((Plant::from_config(&s.plant, &s.initial)?, Controller::new(s.controller)?))
}

/// Builds the plant and the controller's tick (law and shaping) of a scenario.
pub fn build_tick(s: &Scenario) -> anyhow::Result<(Plant, Tick)> {
    Ok((Plant::from_config(&s.plant, &s.initial)?, Tick::new(s.controller, &s.safety)?))
}

/// Converts the plant's report into the controller's input (the one place where this happens).
pub fn arm_state(p: &PlantState) -> ArmState {
    ArmState { theta: p.theta, theta_dot: p.theta_dot, x: p.x, x_dot: p.x_dot }
}

/// Runs the scenario to its end or to the first fault. `observe` sees the
/// controller after every tick (tests use it to check internal invariants).
pub fn run_with(s: &Scenario, mut observe: impl FnMut(&Controller, &Sample)) -> anyhow::Result<Trace> {
    let (mut plant, mut tick) = build_tick(s)?;
    let ticks = s.ticks();
    let period_s = s.controller.period_s();
    let mut samples = Vec::with_capacity(ticks as usize);
    let mut fault = None;
    let mut state = plant.state();
    for k in 0..ticks {
        let t_s = k as f64 * period_s;
        let out = match tick.step(t_s, &arm_state(&state)) {
            Ok(o) => o,
            Err(f) => {
                fault = Some(RunFault::Controller { t_s, fault: f });
                break;
            }
        };
        let sample = Sample { plant: state, tau: out.tau, shaping_flags: out.shaping_flags, telemetry: out.telemetry };
        observe(tick.controller(), &sample);
        samples.push(sample);
        if k + 1 == ticks {
            break;
        }
        state = match plant.step(&out.tau, period_s) {
            Ok(st) => st,
            Err(f) => {
                fault = Some(RunFault::Plant { t_s, fault: f });
                break;
            }
        };
    }
    Ok(Trace { samples, phi_true: plant.phi(), fault })
}

/// Runs the scenario without an observer.
pub fn run(s: &Scenario) -> anyhow::Result<Trace> {
    run_with(s, |_, _| {})
}
