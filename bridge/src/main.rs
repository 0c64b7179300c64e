//! `rtarm-bridge`: a running instance's telemetry, status and parameter service on Zenoh
//! (docs/remote.md). Exit status: 0 after SIGINT/SIGTERM or --duration-s, 1 on an error
//! (bad flags or config, the Zenoh session or the iceoryx2 domain cannot be opened).

use anyhow::Context as _;
use clap::Parser;
use rtarm_bridge::{listens_on_loopback_only, BridgeOptions, ZenohOptions, DEFAULT_LISTEN};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "rtarm-bridge",
    version,
    about = "Publish a running rtarm instance's telemetry and status on Zenoh and serve its parameters (docs/remote.md); never part of the controller's process"
)]
struct Args {
    #[command(flatten)]
    join: rtarm_bridge::join::JoinArgs,
    /// Zenoh endpoint to listen on, repeatable (default: tcp/127.0.0.1:7447, loopback only;
    /// name an interface's address to be reachable from other machines — docs/remote.md,
    /// "Security").
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Listen nowhere (with --connect: reach the network only through a router).
    #[arg(long, conflicts_with = "listen")]
    no_listen: bool,
    /// Zenoh endpoint to connect to (a router or a peer), repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// A Zenoh configuration file (JSON5) to start from, for user/password authentication;
    /// the endpoints above and "no scouting" are applied over it.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Rate of the decimated telemetry stream (<prefix>/telemetry/decimated), Hz.
    #[arg(long, default_value_t = 10.0, value_name = "HZ")]
    decimate_hz: f64,
    /// Forward parameter changes (set queries) to the controller; without it they are refused.
    #[arg(long)]
    allow_param_set: bool,
    /// How long a parameter request waits for the controller's answer, s.
    #[arg(long, default_value_t = 2.0, value_name = "S")]
    param_timeout_s: f64,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, value_name = "S")]
    duration_s: Option<f64>,
    /// Log more on stderr: -v info, -vv debug. Without -v, RUST_LOG applies (default: warn).
    #[arg(short, long, action = clap::ArgAction::Count)]
    verbose: u8,
}

fn options(a: &Args) -> anyhow::Result<BridgeOptions> {
    let ipc = a.join.domain()?;
    let listen = if a.no_listen {
        Vec::new()
    } else if a.listen.is_empty() {
        vec![DEFAULT_LISTEN.to_string()]
    } else {
        a.listen.clone()
    };
    let secs = |name: &str, s: f64| -> anyhow::Result<Duration> {
        if s.is_finite() && s > 0.0 && s <= 1e7 {
            Ok(Duration::from_secs_f64(s))
        } else {
            anyhow::bail!("--{name} {s}: must lie in (0, 1e7] s")
        }
    };
    Ok(BridgeOptions {
        ipc,
        zenoh: ZenohOptions { listen, connect: a.connect.clone(), config_file: a.zenoh_config.clone() },
        decimate_hz: a.decimate_hz,
        allow_param_set: a.allow_param_set,
        param_timeout: secs("param-timeout-s", a.param_timeout_s)?,
        duration: a.duration_s.map(|s| secs("duration-s", s)).transpose()?,
    })
}

fn main() -> ExitCode {
    let a = match Args::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { ExitCode::from(64) } else { ExitCode::SUCCESS };
        }
    };
    let level = match a.verbose {
        0 => None,
        1 => Some("info"),
        2 => Some("debug"),
        _ => Some("trace"),
    };
    let filter = match level {
        Some(l) => tracing_subscriber::EnvFilter::new(format!("rtarm={l},rtarm_bridge={l},zenoh=warn")),
        None => tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
    };
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
    let result = options(&a).and_then(|o| {
        o.validate()?;
        if !listens_on_loopback_only(&o.zenoh.listen) {
            tracing::warn!(listen = ?o.zenoh.listen, "listening beyond loopback: anyone who reaches these endpoints sees the telemetry; see docs/remote.md, Security");
        }
        rtarm_ipc::shutdown::install().context("cannot install the signal handlers")?;
        rtarm_bridge::run(&o)
    });
    match result {
        Ok(r) => {
            println!(
                "bridged {} telemetry messages ({} decimated) of {} run(s); {} missed (gaps); {} parameter queries",
                r.messages, r.decimated, r.runs, r.gaps, r.param_queries
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("rtarm-bridge: {e:#}");
            ExitCode::FAILURE
        }
    }
}
