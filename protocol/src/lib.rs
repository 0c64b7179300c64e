//! The rtarm wire contract.
//!
//! This crate is a leaf: the controller (`rtarm-daemon`), the plant simulator
//! (`rtarm-plant-sim`) and any hardware driver agree on these dimensions. The
//! message types and service names that travel over iceoryx2 are added here
//! when the two-process system lands; the dimensions are fixed now so that the
//! mathematics and the wire use the same constants.

/// Number of joints of the arm (the planar 3-joint arm of Section 7 of the paper).
pub const N_JOINTS: usize = 3;

/// Dimension of the task-space position vector x (planar end-effector position).
pub const N_TASK: usize = 2;

/// Number of dynamic parameters phi of Eq. (68): six inertial, three viscous friction.
pub const N_PARAMS: usize = 9;
