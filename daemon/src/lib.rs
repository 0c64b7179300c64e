//! `rtarm-daemon`: the controller process. The law itself is the pure crate
//! [`rtarm_control`]; this crate is its process around it: the loop between the
//! iceoryx2 state subscriber and the torque publisher, the parameter service,
//! the checkpoint file format and the once-a-second statistics.

// `!(a > b)` is used on purpose: it is also true when a value is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod checkpoint;
pub mod config;
pub mod params;
pub mod runtime;
pub mod stats;
pub mod supervisor;
pub mod telemetry;
