//! `rtarm-daemon`: the adaptive controller as a fixed-rate process over iceoryx2.
//! Thin binary: the shared participant skeleton (flags, config, signals,
//! notifier, cleanup, exit code) around `runtime::run`.

use clap::Parser;
use rtarm_daemon::runtime::{run, DaemonConfig, DaemonEnd};
use rtarm_ipc::participant::{self, Exit};
use std::process::ExitCode;

/// Exit status: 0 stopped normally (run.ticks reached, plant shutdown, signal);
/// 1 bad config, IPC setup failure or no plant; 2 the loop ended in a fault (the
/// safe command was sent).
#[derive(Parser, Debug)]
#[command(name = "rtarm-daemon", version, about = "rtarm adaptive task-space controller over iceoryx2")]
struct Cli {
    #[command(flatten)]
    args: participant::Args,
}

/// Counts heap allocations per thread for the loop's allocation audit
/// (telemetry `heap_allocations`).
#[global_allocator]
static ALLOCATOR: rtarm_ipc::alloc_count::CountingAllocator = rtarm_ipc::alloc_count::CountingAllocator;

fn main() -> ExitCode {
    rtarm_ipc::alloc_count::CountingAllocator::mark_installed();
    let cli = Cli::parse();
    participant::main::<DaemonConfig>("rtarm-daemon", cli.args, |cfg| match run(cfg) {
        Ok(r) => {
            tracing::info!(end = ?r.end, ticks = r.ticks, deadline_misses = r.deadline_misses,
                telemetry_undelivered = r.telemetry_undelivered, "daemon stopped");
            match r.end {
                DaemonEnd::Fault { fault, state_seq, .. } => Exit::Fault(format!("fault {fault} at state {state_seq}: safe command sent")),
                _ => Exit::Success,
            }
        }
        Err(e) => Exit::Error(e.to_string()),
    })
}
