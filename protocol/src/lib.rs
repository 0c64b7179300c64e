//! The rtarm wire contract: the messages that travel between the controller
//! (`rtarm-daemon`) and the plant (`rtarm-plant-sim` or a hardware driver), the
//! service names, the service settings and the protocol version.
//!
//! Every message is `#[repr(C)]`, holds only integers, `f64` and fixed-size arrays
//! of them (no pointers, no heap), and is sent zero-copy over iceoryx2. The sizes
//! follow from [`N_JOINTS`], [`N_TASK`] and [`N_PARAMS`]: an arm with more joints is
//! a change of these constants (and a [`PROTOCOL_VERSION`] bump), not a rewrite.
//!
//! The values of [`Telemetry::fault`] are [`Fault`], one enum from which the
//! [`fault_code`] constants, the C header's `RTARM_FAULT_CODE_*`, the fault rows of
//! `docs/protocol.md` and the launcher's fault names come.
//!
//! This crate does no I/O. `docs/protocol.md` is the prose form of this file for
//! driver authors; `tests/layout.rs` pins every offset and size.

mod messages;
mod names;
mod params;

pub use messages::*;
pub use names::*;
pub use params::*;

/// Number of joints of the arm (the planar 3-joint arm of Section 7 of the paper).
pub const N_JOINTS: usize = 3;

/// Dimension of the task-space position vector x (planar end-effector position).
pub const N_TASK: usize = 2;

/// Number of dynamic parameters phi of Eq. (68): six inertial, three viscous friction.
pub const N_PARAMS: usize = 9;

/// Version of the wire contract. Bumped whenever a message's layout, a field's
/// meaning, a service name or a service setting changes; `tests/layout.rs` fails
/// when a layout changes without a bump. A receiver rejects a message whose
/// version differs from its own.
pub const PROTOCOL_VERSION: u32 = 3;
