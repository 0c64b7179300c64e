//! The paper's law for any serial arm (n joints, an m-dimensional task,
//! gravity; controller-notes 10) on the general model of
//! [`rtarm_model::chain`]: [`ArmController`]. The planar 3-joint law of
//! Section 7 (crate::controller) stays the daemon's law until the wire
//! contract carries n joints.

pub mod config;
pub mod consistent;
pub mod law;
pub mod subtask;

pub use config::{ArmLawConfig, HarmonicPath, LimitScale, Prior, SubtaskConfig, TaskConfig, TaskKind, Uncertainty};
pub use law::{ArmController, ArmStateN, ArmTelemetry};
