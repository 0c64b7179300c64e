//! `rtarm-plant-sim`: the simulated arm as a separate process, in lockstep with
//! the controller over iceoryx2. Thin binary: the shared participant skeleton
//! (flags, config, signals, notifier, cleanup, exit code) around `serve`.

use clap::Parser;
use rtarm_ipc::participant::{self, Exit};
use rtarm_plant_sim::config::PlantSimConfig;
use rtarm_plant_sim::server::{serve, ServeEnd, ServeError};
use std::process::ExitCode;

/// Exit status: 0 stopped normally (run.ticks reached, controller shutdown, signal);
/// 1 bad config or IPC setup failure; 2 the run ended in a fault (controller lost,
/// bad message, integration fault, or the controller's last command said its run
/// failed); 64 a usage error.
#[derive(Parser, Debug)]
#[command(name = "rtarm-plant-sim", version, about = "Simulated 3-joint arm (Eq. 68) serving the rtarm lockstep protocol")]
struct Cli {
    #[command(flatten)]
    args: participant::Args,
}

fn main() -> ExitCode {
    let cli: Cli = participant::parse_args();
    participant::main::<PlantSimConfig>("rtarm-plant-sim", cli.args, |cfg| match serve(cfg) {
        Ok(report) => {
            tracing::info!(end = ?report.end, states = report.states, stale_commands = report.stale_commands, "plant stopped");
            match report.end {
                ServeEnd::ControllerFault => {
                    Exit::Fault("fault: the controller stopped after a fault, a hold or a joint-guard trip (see its log)".into())
                }
                ServeEnd::Completed | ServeEnd::ControllerShutdown | ServeEnd::Signal => Exit::Success,
            }
        }
        Err(e @ (ServeError::Ipc(_) | ServeError::Plant(_) | ServeError::NoController { .. })) => Exit::Error(e.to_string()),
        Err(e) => Exit::Fault(format!("fault: {e}")),
    })
}
