//! rtarm's scenario runner: scenario files, the in-process closed loop (the
//! controller's `Tick` and the plant integrator in one process), the
//! two-process run (`rtarm-daemon` and a plant driver over iceoryx2), the
//! driver launch contract, telemetry logs, summaries and the paper's figures.
//! The theorem tests of the law (`tests/controller_theory.rs`) run on it.

pub mod arm;
pub mod driver;
pub mod ipc_run;
pub mod log_trace;
pub mod mcap_log;
pub mod plot;
pub mod record;
pub mod ros2msg;
pub mod runner;
pub mod scenario;
pub mod summary;
pub mod telemetry_log;
