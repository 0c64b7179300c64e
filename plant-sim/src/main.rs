//! `rtarm-plant-sim`: the simulated arm as a separate process, in lockstep with
//! the controller over iceoryx2. Thin binary: flags, config, `serve`, exit code.

use clap::{ArgAction, Parser};
use rtarm_plant_sim::config::PlantSimConfig;
use rtarm_plant_sim::server::{serve, ServeEnd};
use std::path::PathBuf;
use std::process::ExitCode;

/// Exit status: 0 stopped normally (run.ticks reached, controller shutdown, signal);
/// 1 bad config or IPC setup failure; 2 the run ended in a fault (controller lost,
/// bad message, integration fault).
#[derive(Parser, Debug)]
#[command(name = "rtarm-plant-sim", version, about = "Simulated 3-joint arm (Eq. 68) serving the rtarm lockstep protocol")]
struct Cli {
    /// Plant config file (TOML): rate-hz, [ipc], [timing], [run], [initial], [plant].
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Stop after this many states (overrides run.ticks).
    #[arg(long)]
    ticks: Option<u64>,
    /// -v info, -vv debug. Without -v, RUST_LOG applies (default: info).
    #[arg(short, long, action = ArgAction::Count)]
    verbose: u8,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    rtarm_ipc::logging::init(cli.verbose);
    let mut cfg = match PlantSimConfig::load(&cli.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("rtarm-plant-sim: error: {e}");
            return ExitCode::from(1);
        }
    };
    if let Some(t) = cli.ticks {
        cfg.run.ticks = Some(t);
    }
    if let Err(e) = cfg.run.validate() {
        eprintln!("rtarm-plant-sim: error: {e}");
        return ExitCode::from(1);
    }
    if let Err(e) = rtarm_ipc::shutdown::install() {
        eprintln!("rtarm-plant-sim: error: cannot install the signal handler: {e}");
        return ExitCode::from(1);
    }
    // Under systemd (NOTIFY_SOCKET set): READY=1 once the services are open (the
    // daemon's unit is ordered after this one, so the plant must not wait for it),
    // STOPPING=1 when the stop begins, WATCHDOG=1 while states go out
    // (rtarm_ipc::notify). Without a service manager: nothing.
    let notifier = match rtarm_ipc::notify::start(rtarm_ipc::notify::Settings {
        waiting_status: "starting".into(),
        ready_status: format!("serving rtarm/{} at {} Hz, {} pacing", cfg.ipc.instance, cfg.rate_hz, format!("{:?}", cfg.timing.pacing).to_lowercase()),
        // Once running, a state goes out at least once per watchdog deadline.
        max_loop_gap: std::time::Duration::from_secs_f64(cfg.watchdog.deadline_ms / 1e3)
            + std::time::Duration::from_secs_f64(cfg.period_s()),
    }) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("rtarm-plant-sim: error: cannot start the service-manager notifier: {e}");
            return ExitCode::from(1);
        }
    };
    let result = serve(&cfg);
    notifier.finish();
    // Best effort: if this was the last node of the domain, leave nothing behind.
    let _ = rtarm_ipc::cleanup_domain(&cfg.ipc);
    match result {
        Ok(report) => {
            tracing::info!(end = ?report.end, states = report.states, stale_commands = report.stale_commands, "plant stopped");
            debug_assert!(matches!(report.end, ServeEnd::Completed | ServeEnd::ControllerShutdown | ServeEnd::Signal));
            ExitCode::SUCCESS
        }
        Err(e @ (rtarm_plant_sim::server::ServeError::Ipc(_)
        | rtarm_plant_sim::server::ServeError::Plant(_)
        | rtarm_plant_sim::server::ServeError::NoController { .. })) => {
            eprintln!("rtarm-plant-sim: error: {e}");
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("rtarm-plant-sim: fault: {e}");
            ExitCode::from(2)
        }
    }
}
