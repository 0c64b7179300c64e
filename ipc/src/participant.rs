//! The skeleton both participant binaries (`rtarm-daemon`, `rtarm-plant-sim`)
//! share: flags, the config file, the `--ticks` override, the signal handler,
//! the service-manager notifier, the domain cleanup and the exit code. Each
//! binary's `main` is this plus its own `run`.
//!
//! Exit status: 0 stopped normally; 1 bad config, setup failure (nothing
//! started or the peer never came); 2 the run ended in a fault (a hold and a
//! guard trip included); 64 (EX_USAGE) a usage error.

use crate::config_file::ConfigFile;
use crate::{IpcConfig, RunLimits};
use clap::ArgAction;
use std::path::PathBuf;
use std::process::ExitCode;

/// The flags every participant takes.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Config file (TOML); deploy/config/ has the installed examples.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Stop after this many states (overrides run.ticks).
    #[arg(long)]
    pub ticks: Option<u64>,
    /// -v info, -vv debug. Without -v, RUST_LOG applies (default: info).
    #[arg(short, long, action = ArgAction::Count)]
    pub verbose: u8,
}

/// EX_USAGE of sysexits.h: the exit status of a usage error (bad flags).
pub const EXIT_USAGE: u8 = 64;

/// Parses the command line; a usage error prints clap's message and exits 64
/// (EX_USAGE), not 2, which is the status of a run that ended in a fault.
/// `--help` and `--version` print and exit 0.
pub fn parse_args<T: clap::Parser>() -> T {
    match T::try_parse() {
        Ok(t) => t,
        Err(e) => {
            let code = if e.use_stderr() { i32::from(EXIT_USAGE) } else { 0 };
            let _ = e.print();
            std::process::exit(code);
        }
    }
}

/// A participant's config file: what the skeleton needs of it.
pub trait ParticipantConfig: ConfigFile {
    fn ipc(&self) -> &IpcConfig;
    fn run_limits_mut(&mut self) -> &mut RunLimits;
    /// What the service manager is told (status lines, the loop's longest gap).
    fn notify_settings(&self) -> crate::notify::Settings;
}

/// How a participant's run ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Exit {
    /// Stopped normally: exit 0.
    Success,
    /// Could not run (setup, no peer): `NAME: error: MESSAGE`, exit 1.
    Error(String),
    /// The run ended in a fault: `NAME: MESSAGE`, exit 2.
    Fault(String),
}

/// Runs a participant: loads and validates `args.config`, applies `--ticks`,
/// installs the signal handler and the notifier, calls `run`, cleans the
/// iceoryx2 domain up when this was its last node, and maps the end to the
/// exit status. `name` starts every message ("rtarm-daemon").
pub fn main<C: ParticipantConfig>(name: &str, args: Args, run: impl FnOnce(&C) -> Exit) -> ExitCode {
    crate::logging::init(args.verbose);
    let fail = |message: String| {
        eprintln!("{name}: error: {message}");
        ExitCode::from(1)
    };
    let mut cfg = match C::load(&args.config) {
        Ok(c) => c,
        Err(e) => return fail(e.to_string()),
    };
    if let Some(t) = args.ticks {
        cfg.run_limits_mut().ticks = Some(t);
    }
    if let Err(e) = cfg.run_limits_mut().validate() {
        return fail(e.to_string());
    }
    // The domain is this user's alone (crate::domain_check), then one process per
    // role and instance (crate::instance_lock), before any service is touched.
    if let Err(e) = crate::domain_check::check(cfg.ipc()) {
        return fail(e.to_string());
    }
    let lock = match crate::instance_lock::acquire(cfg.ipc(), name) {
        Ok(l) => l,
        Err(e) => return fail(e.to_string()),
    };
    if let Err(e) = crate::shutdown::install() {
        return fail(format!("cannot install the signal handler: {e}"));
    }
    // Under systemd (NOTIFY_SOCKET set): READY=1, STOPPING=1 and WATCHDOG=1 as
    // each participant's loop says (crate::notify). Without a service manager: nothing.
    let notifier = match crate::notify::start(cfg.notify_settings()) {
        Ok(n) => n,
        Err(e) => return fail(format!("cannot start the service-manager notifier: {e}")),
    };
    let exit = run(&cfg);
    notifier.finish();
    drop(lock);
    // Best effort: if this was the last node of the domain, leave nothing behind.
    let _ = crate::cleanup_domain(cfg.ipc());
    match exit {
        Exit::Success => ExitCode::SUCCESS,
        Exit::Error(m) => fail(m),
        Exit::Fault(m) => {
            eprintln!("{name}: {m}");
            ExitCode::from(2)
        }
    }
}
