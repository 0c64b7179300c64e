//! The `rtarm` command line: parsing and dispatch. The work lives in the tool
//! crates: `rtarm-scenario` (run, plot, export), `rtarm-conformance`
//! (conformance), `rtarm-bench` (bench jitter), `rtarm-daemon` (param).

pub mod cli;
pub mod param_cmd;
