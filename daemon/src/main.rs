//! `rtarm-daemon`: the adaptive controller as a fixed-rate process over iceoryx2.
//! Thin binary: the shared participant skeleton (flags, config, signals,
//! notifier, cleanup, exit code) around `runtime::run`.

use clap::Parser;
use rtarm_daemon::runtime::{run, DaemonConfig};
use rtarm_ipc::participant::{self, Exit};
use std::process::ExitCode;

/// Exit status: 0 stopped normally (run.ticks reached, plant shutdown, signal);
/// 1 bad config, IPC setup failure or no plant; 2 the run ended in a fault, a
/// hold (re-sync refused) or after a joint-guard trip (the safe command was
/// sent); 64 a usage error.
#[derive(Parser, Debug)]
#[command(name = "rtarm-daemon", version, about = "rtarm adaptive task-space controller over iceoryx2")]
struct Cli {
    #[command(flatten)]
    args: participant::Args,
    /// Run a config that sets `[test-hooks]` (an injected late tick: a test aid,
    /// never for an arm in use). Without it such a config is refused.
    #[arg(long)]
    allow_test_hooks: bool,
}

/// Counts heap allocations per thread for the loop's allocation audit
/// (telemetry `heap_allocations`).
#[global_allocator]
static ALLOCATOR: rtarm_ipc::alloc_count::CountingAllocator = rtarm_ipc::alloc_count::CountingAllocator;

fn main() -> ExitCode {
    rtarm_ipc::alloc_count::CountingAllocator::mark_installed();
    let cli: Cli = participant::parse_args();
    let allow_test_hooks = cli.allow_test_hooks;
    participant::main::<DaemonConfig>("rtarm-daemon", cli.args, |cfg| {
        if !cfg.test_hooks.is_off() {
            let h = cfg.test_hooks;
            if !allow_test_hooks {
                return Exit::Error(format!(
                    "the config sets [test-hooks] (tick {:?} made {} us late): a test aid; pass --allow-test-hooks to run it",
                    h.late_tick, h.late_by_us
                ));
            }
            tracing::warn!(late_tick = ?h.late_tick, late_by_us = h.late_by_us, "[test-hooks] active (--allow-test-hooks): a tick will be made late on purpose");
        }
        run_daemon(cfg)
    })
}

fn run_daemon(cfg: &DaemonConfig) -> Exit {
    match run(cfg) {
        Ok(r) => {
            tracing::info!(end = ?r.end, ticks = r.ticks, deadline_misses = r.deadline_misses,
                telemetry_undelivered = r.telemetry_undelivered, "daemon stopped");
            match r.failure() {
                Some(why) => Exit::Fault(why),
                None => Exit::Success,
            }
        }
        Err(e) => Exit::Error(e.to_string()),
    }
}
