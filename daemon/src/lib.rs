//! rtarm controller: the adaptive task-space law of Tatlicioglu et al. (2009)
//! with least-squares estimation and the null-space joint-limit sub-task.
//!
//! [`Controller`] is a plain struct: `step(t, state) -> torque`, no I/O.

// `!(a > b)` is used on purpose: it is also true when a value is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod checkpoint;
pub mod config;
pub mod controller;
pub mod params;
pub mod projection;
pub mod runtime;
pub mod safety;
pub mod stats;
pub mod trajectory;

pub use config::{ConfigError, ControllerConfig, EstimatorConfig, Gains, Gamma0, TrajectoryConfig};
pub use controller::{ArmState, ControlFault, Controller, StepOutput, Telemetry};
pub use projection::{ConsistentSet, ProjectionFault};

/// Errors building a controller.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("initial estimate: {0}")]
    Initial(#[from] ControlFault),
}
