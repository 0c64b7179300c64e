//! One control tick, the same in every run mode: the law, then the command
//! shaping, then the applied torque handed back to the law.
//!
//! `state in -> command + telemetry out` (libfranka's `control(state, dt) ->
//! torques`). The daemon's loop and the in-process runner both call
//! [`Tick::step`]; only their source of states and sink of commands differ, so
//! shaping (saturation, rate limit, joint guard) acts identically in both.
//!
//! Time is passed in (the state's sequence number times the period in both run
//! modes), never read here. No allocation, I/O or logging.

use crate::config::ControllerConfig;
use crate::controller::{ArmState, ControlFault, Controller, Telemetry};
use crate::estimator::RestoreError;
use crate::safety::{CommandShaper, GuardTrip, SafetyConfig, SafetyConfigError};
use rtarm_model::VecN;

/// Errors building a [`Tick`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TickError {
    #[error("controller: {0}")]
    Controller(#[from] crate::Error),
    #[error(transparent)]
    Safety(#[from] SafetyConfigError),
}

/// What one tick produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// The torque to publish (after shaping), N m. Always finite.
    pub tau: VecN,
    /// The law's own torque before shaping, N m.
    pub tau_raw: VecN,
    /// [`crate::safety::shaping_flags`] bits of this tick.
    pub shaping_flags: u32,
    /// The latched joint-guard trip, if any.
    pub guard: Option<GuardTrip>,
    /// The law's per-tick signals.
    pub telemetry: Telemetry,
}

/// The controller with its command shaper.
#[derive(Debug, Clone)]
pub struct Tick {
    controller: Controller,
    shaper: CommandShaper,
    /// The first step after construction or [`Tick::resync`] ramps from the safe torque.
    fresh: bool,
}

impl Tick {
    /// Builds the law from `cfg` and the shaper from `safety` (at the law's period).
    pub fn new(cfg: ControllerConfig, safety: &SafetyConfig) -> Result<Self, TickError> {
        let controller = Controller::new(cfg)?;
        let shaper = CommandShaper::new(safety, cfg.period_s())?;
        Ok(Tick { controller, shaper, fresh: true })
    }

    /// One tick at time `t_s` with the measured `state`: the law's torque,
    /// shaped (joint guard, saturation, rate limit). When shaping changed the
    /// torque the law is told what was applied (its filtered torque of Eq. (32)
    /// must be that of the applied torque). On a control fault nothing is
    /// published and the caller commands the safe state.
    pub fn step(&mut self, t_s: f64, state: &ArmState) -> Result<TickOutput, ControlFault> {
        let out = self.controller.step(t_s, state)?;
        if self.fresh {
            // A (re)started loop ramps up from the safe torque.
            self.shaper.reset(VecN::zeros());
            self.fresh = false;
        }
        let shaped = self.shaper.shape(&out.tau, &state.theta, &state.theta_dot);
        if shaped.flags != 0 {
            self.controller.set_applied_torque(shaped.tau);
        }
        Ok(TickOutput {
            tau: shaped.tau,
            tau_raw: out.tau,
            shaping_flags: shaped.flags,
            guard: shaped.guard,
            telemetry: out.telemetry,
        })
    }

    /// Re-synchronises after a hold, a plant restart or a gap: a fresh control
    /// law built from `cfg` (filters and trajectory anchored at the next state)
    /// with the learned estimate carried over, and the shaper ramping from the
    /// safe torque again. Returns why the estimate could not be carried over (the
    /// configured initial estimate is used then), or an error when the law
    /// cannot be built at all (the old one is kept).
    pub fn resync(&mut self, cfg: ControllerConfig) -> Result<Option<RestoreError>, crate::Error> {
        let mut fresh = Controller::new(cfg)?;
        let carried = fresh.restore_estimator(&self.controller.estimator_state()).err();
        self.controller = fresh;
        self.fresh = true;
        Ok(carried)
    }

    /// Records that the safe command was sent instead of a shaped one.
    pub fn set_safe(&mut self) {
        self.shaper.set_safe();
    }

    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The law, for changes between ticks (live gains, a restored estimate).
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.controller
    }

    pub fn shaper(&self) -> &CommandShaper {
        &self.shaper
    }
}
