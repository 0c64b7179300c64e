//! The telemetry messages the daemon publishes: one per control tick, and one
//! per recorded event (a fault, a hold, the stop), built in one place.
//!
//! The state's conversion into the law's input is here too ([`arm_state`]): the
//! one place where wire arrays become nalgebra vectors.

use rtarm_control::{ArmState, TickOutput};
use rtarm_model::{VecM, VecN, VecP};
use rtarm_protocol::{telemetry_flags, Header, JointState, Telemetry, N_GAINS};

/// Copies a state message into the control law's input (the one conversion point).
pub fn arm_state(m: &JointState) -> ArmState {
    ArmState {
        theta: VecN::from(m.theta),
        theta_dot: VecN::from(m.theta_dot),
        x: VecM::from(m.x),
        x_dot: VecM::from(m.x_dot),
    }
}

/// The run's counters as every message carries them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Counters {
    pub deadline_misses: u64,
    pub skipped_periods: u64,
    pub fault_count: u32,
    pub resyncs: u32,
    pub param_revision: u32,
    pub gains: [f64; N_GAINS],
}

/// What is the same in every message of a run.
#[derive(Debug, Clone, Copy)]
pub struct TelemetryBuilder {
    pub instance_id: u32,
    pub period_s: f64,
    /// `rt_flags` and `rt_priority`: what the real-time setup got.
    pub rt_flags: u32,
    pub rt_priority: u32,
}

/// The timing figures of one control tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickTiming {
    pub stamp_ns: u64,
    pub wake_latency_ns: i64,
    pub compute_ns: u64,
    pub round_trip_ns: u64,
    pub heap_allocations: u32,
}

impl TelemetryBuilder {
    /// The message of control tick `seq`, which answered `state` with `out.tau`.
    pub fn tick(&self, seq: u64, state: &JointState, out: &TickOutput, timing: TickTiming, c: &Counters) -> Telemetry {
        let t = &out.telemetry;
        let mut m = Telemetry {
            header: Header::new(self.instance_id, seq, timing.stamp_ns),
            state_seq: state.header.seq,
            t_s: t.t_s,
            state_t_s: state.t_s,
            theta: state.theta,
            theta_dot: state.theta_dot,
            x: state.x,
            x_dot: state.x_dot,
            beta: t.beta,
            y_a: t.y_a,
            projection_newton_steps: t.projection_newton_steps,
            flags: if t.projection_active { telemetry_flags::PROJECTION_ACTIVE } else { 0 },
            shaping_flags: out.shaping_flags,
            wake_latency_ns: timing.wake_latency_ns,
            compute_ns: timing.compute_ns,
            round_trip_ns: timing.round_trip_ns,
            heap_allocations: timing.heap_allocations,
            state_status: state.status,
            ..self.common(c)
        };
        m.tau.copy_from_slice(out.tau.as_slice());
        m.x_d.copy_from_slice(t.x_d.as_slice());
        m.e.copy_from_slice(t.e.as_slice());
        m.z.copy_from_slice(t.z.as_slice());
        m.y.copy_from_slice(t.y.as_slice());
        m.p.copy_from_slice(t.p.as_slice());
        m.phi_hat.copy_from_slice(t.phi_hat.as_slice());
        m
    }

    /// The record of an event that is not a control tick: the safe command
    /// answering `state_seq` was sent (`SAFE_COMMAND` plus `flags`); `state` is
    /// the state it concerns, `fault`/`detail` why, `phi_hat` the estimate then.
    #[allow(clippy::too_many_arguments)]
    pub fn record(
        &self,
        seq: u64,
        stamp_ns: u64,
        state: &JointState,
        state_seq: u64,
        fault: u32,
        detail: u32,
        flags: u32,
        phi_hat: &VecP,
        c: &Counters,
    ) -> Telemetry {
        let mut m = Telemetry {
            header: Header::new(self.instance_id, seq, stamp_ns),
            state_seq,
            t_s: state_seq as f64 * self.period_s,
            state_t_s: state.t_s,
            theta: state.theta,
            theta_dot: state.theta_dot,
            x: state.x,
            x_dot: state.x_dot,
            fault,
            fault_detail: detail,
            flags: telemetry_flags::SAFE_COMMAND | flags,
            heap_allocations: u32::MAX,
            state_status: state.status,
            ..self.common(c)
        };
        m.phi_hat.copy_from_slice(phi_hat.as_slice());
        m
    }

    fn common(&self, c: &Counters) -> Telemetry {
        Telemetry {
            deadline_misses: c.deadline_misses,
            skipped_periods: c.skipped_periods,
            rt_flags: self.rt_flags,
            rt_priority: self.rt_priority,
            fault_count: c.fault_count,
            resyncs: c.resyncs,
            param_revision: c.param_revision,
            gains: c.gains,
            ..Telemetry::default()
        }
    }
}
