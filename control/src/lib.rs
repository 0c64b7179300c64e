//! rtarm's control law: the adaptive task-space controller of Tatlicioglu et al.
//! (2009) with least-squares estimation (Eqs. 26-48), the null-space joint-limit
//! sub-task (Eqs. 49-66), the projection of Remark 4, the desired trajectory and
//! the command shaping between the law and the wire.
//!
//! Pure: no I/O, no clock, no IPC, no allocation inside a tick. [`Controller`] is
//! a plain struct, `step(t, state) -> torque`; the daemon (`rtarm-daemon`) and the
//! in-process runner wrap it in the same [`tick::Tick`].

// `!(a > b)` is used on purpose: it is also true when a value is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod arm;
pub mod config;
pub mod controller;
pub mod estimator;
pub mod projection;
pub mod resync;
pub mod safety;
pub mod tick;
pub mod trajectory;

pub use config::{ConfigError, ControllerConfig, EstimatorConfig, Gains, Gamma0, TrajectoryConfig};
pub use controller::{ArmState, ControlFault, Controller, StepOutput, Telemetry};
pub use estimator::{EstimatorState, RestoreError};
pub use projection::{ConsistentSet, ProjectionFault};
pub use resync::{OnResync, ResyncConfig, ResyncRefusal};
pub use tick::{Tick, TickError, TickOutput};

/// Errors building a controller.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("initial estimate: {0}")]
    Initial(#[from] ControlFault),
}
