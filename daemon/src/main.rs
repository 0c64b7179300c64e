//! `rtarm-daemon`: the adaptive controller as a fixed-rate process over iceoryx2.
//! Thin binary: flags, config, `runtime::run`, exit code.

use clap::{ArgAction, Parser};
use rtarm_daemon::runtime::{run, DaemonConfig, DaemonEnd, DaemonError};
use std::path::PathBuf;
use std::process::ExitCode;

/// Exit status: 0 stopped normally (run.ticks reached, plant shutdown, signal);
/// 1 bad config, IPC setup failure or no plant; 2 the loop ended in a fault (the
/// safe command was sent).
#[derive(Parser, Debug)]
#[command(name = "rtarm-daemon", version, about = "rtarm adaptive task-space controller over iceoryx2")]
struct Cli {
    /// Daemon config file (TOML): [ipc], [timing], [run], [controller].
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Stop after answering this many states (overrides run.ticks).
    #[arg(long)]
    ticks: Option<u64>,
    /// -v info, -vv debug. Without -v, RUST_LOG applies (default: info).
    #[arg(short, long, action = ArgAction::Count)]
    verbose: u8,
}

/// Counts heap allocations per thread for the loop's allocation audit
/// (telemetry `heap_allocations`).
#[global_allocator]
static ALLOCATOR: rtarm_ipc::alloc_count::CountingAllocator = rtarm_ipc::alloc_count::CountingAllocator;

fn main() -> ExitCode {
    rtarm_ipc::alloc_count::CountingAllocator::mark_installed();
    let cli = Cli::parse();
    rtarm_ipc::logging::init(cli.verbose);
    let mut cfg = match DaemonConfig::load(&cli.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("rtarm-daemon: error: {e}");
            return ExitCode::from(1);
        }
    };
    if let Some(t) = cli.ticks {
        cfg.run.ticks = Some(t);
    }
    if let Err(e) = cfg.run.validate() {
        eprintln!("rtarm-daemon: error: {e}");
        return ExitCode::from(1);
    }
    if let Err(e) = rtarm_ipc::shutdown::install() {
        eprintln!("rtarm-daemon: error: cannot install the signal handler: {e}");
        return ExitCode::from(1);
    }
    // Under systemd (NOTIFY_SOCKET set): READY=1 after the first good control
    // cycle, STOPPING=1 when the stop begins, WATCHDOG=1 while the loop goes
    // round (rtarm_ipc::notify). Without a service manager: nothing.
    let notifier = match rtarm_ipc::notify::start(rtarm_ipc::notify::Settings {
        waiting_status: format!("waiting for the plant on rtarm/{}/plant/state", cfg.ipc.instance),
        ready_status: format!(
            "controlling rtarm/{} at {} Hz, {} pacing",
            cfg.ipc.instance,
            cfg.controller.rate_hz,
            format!("{:?}", cfg.timing.pacing).to_lowercase()
        ),
        // The hold loop goes round once per peer timeout while it waits for a plant.
        max_loop_gap: std::time::Duration::from_millis(cfg.timing.peer_timeout_ms)
            + std::time::Duration::from_secs_f64(cfg.controller.period_s()),
    }) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("rtarm-daemon: error: cannot start the service-manager notifier: {e}");
            return ExitCode::from(1);
        }
    };
    let result = run(&cfg);
    notifier.finish();
    // Best effort: if this was the last node of the domain, leave nothing behind.
    let _ = rtarm_ipc::cleanup_domain(&cfg.ipc);
    match result {
        Ok(r) => {
            tracing::info!(end = ?r.end, ticks = r.ticks, deadline_misses = r.deadline_misses,
                telemetry_undelivered = r.telemetry_undelivered, "daemon stopped");
            match r.end {
                DaemonEnd::Fault { fault, state_seq, .. } => {
                    eprintln!("rtarm-daemon: fault {fault} at state {state_seq}: safe command sent");
                    ExitCode::from(2)
                }
                _ => ExitCode::SUCCESS,
            }
        }
        Err(e @ DaemonError::NoPlant { .. }) | Err(e @ DaemonError::Ipc(_)) | Err(e @ DaemonError::Controller(_)) | Err(e @ DaemonError::Stats(_)) => {
            eprintln!("rtarm-daemon: error: {e}");
            ExitCode::from(1)
        }
    }
}
