//! `rtarm`: runs Section 7 scenarios (controller and simulated plant as two
//! processes over iceoryx2, or in one process) and writes a summary and the
//! paper's figures for each; plots and exports telemetry logs.
//!
//! Thin binary: parsing and dispatch live in `rtarm_launcher::cli`.

fn main() -> std::process::ExitCode {
    rtarm_launcher::cli::main()
}
