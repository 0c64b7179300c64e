//! The rtarm command line's library: scenario files, the in-process closed
//! loop, summaries and figures.

pub mod cli;
pub mod conformance;
pub mod driver;
pub mod ipc_run;
pub mod jitter;
pub mod log_trace;
pub mod param_cmd;
pub mod plot;
pub mod runner;
pub mod scenario;
pub mod summary;
pub mod telemetry_log;
