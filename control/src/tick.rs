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
use crate::resync::ResyncRefusal;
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
    /// Consecutive ticks whose raw torque exceeded the demand bound.
    over_demand: u32,
}

impl Tick {
    /// Builds the law from `cfg` and the shaper from `safety` (at the law's period).
    pub fn new(cfg: ControllerConfig, safety: &SafetyConfig) -> Result<Self, TickError> {
        let controller = Controller::new(cfg)?;
        let shaper = CommandShaper::new(safety, cfg.period_s())?;
        Ok(Tick { controller, shaper, fresh: true, over_demand: 0 })
    }

    /// One tick at time `t_s` with the measured `state`: the law's torque,
    /// shaped (joint guard, saturation, rate limit). When shaping changed the
    /// torque the law is told what was applied (its filtered torque of Eq. (32)
    /// must be that of the applied torque). On a control fault nothing is
    /// published and the caller commands the safe state: that includes a law
    /// that demands more than `demand-factor` times the saturation for
    /// `demand-ticks` ticks in a row ([`ControlFault::TorqueDemand`]), which
    /// saturation would otherwise hide.
    pub fn step(&mut self, t_s: f64, state: &ArmState) -> Result<TickOutput, ControlFault> {
        let out = self.controller.step(t_s, state)?;
        if self.shaper.demand_exceeded(&out.tau) {
            self.over_demand += 1;
            if self.over_demand >= self.shaper.demand_ticks() {
                return Err(ControlFault::TorqueDemand);
            }
        } else {
            self.over_demand = 0;
        }
        self.shape(state, out)
    }

    fn shape(&mut self, state: &ArmState, out: crate::controller::StepOutput) -> Result<TickOutput, ControlFault> {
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

    /// Re-synchronises at run time `t_s` with `state`, before that tick's
    /// [`Tick::step`], after a hold, a plant restart or a gap: the law keeps its
    /// estimate and its path and plans the transition back to it
    /// ([`Controller::resync`]); the shaper ramps from the safe torque again. On
    /// a refusal the caller holds the arm ([`Tick::hold`]). No allocation.
    pub fn resync(&mut self, t_s: f64, state: &ArmState) -> Result<(), ResyncRefusal> {
        self.fresh = true;
        self.over_demand = 0;
        self.controller.resync(t_s, state)
    }

    /// One tick of the hold at `theta_hold` ([`Controller::hold_step`]), shaped
    /// like a control tick (saturation, rate limit, joint guard).
    pub fn hold(&mut self, t_s: f64, theta_hold: &VecN, state: &ArmState) -> Result<TickOutput, ControlFault> {
        let out = self.controller.hold_step(t_s, theta_hold, state)?;
        self.shape(state, out)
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
