//! The `rtarm` command line: `run` (the Section 7 scenarios, as two processes
//! over iceoryx2 by default), `plot` and `export` (from a telemetry log).

use rtarm_scenario::ipc_run::{default_realtime, default_wake, locate_binary, run_ipc, IpcRunOptions};
use rtarm_scenario::log_trace::{export_csv, plot_log, trace_from_log};
use rtarm_scenario::runner::{self, RunFault, Trace};
use rtarm_scenario::arm::{is_arm_scenario, ArmScenario, ArmSummary, LoadedArmScenario};
use rtarm_scenario::scenario::Scenario;
use rtarm_scenario::summary::{self, IpcSummary, Summary};
use rtarm_scenario::{plot, telemetry_log};
use anyhow::Context;
use clap::{ArgAction, Parser, Subcommand, ValueEnum};
use rtarm_ipc::{IpcConfig, OverrunPolicy, Pacing, WakeStrategy};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

const EXIT_STATUS: &str = "\
Exit status:
  0  every scenario ran to its end
  1  error: unreadable or malformed scenario file, I/O failure
  2  at least one scenario ended in a fault, a hold or a joint-guard trip
     (its summary.json and figures are still written)
 64  usage error (bad flags or arguments)";

/// Scenario files run when no --scenario is given, relative to the workspace root.
const DEFAULT_SCENARIOS: [&str; 5] = [
    "deploy/scenarios/paper-ks2.toml",
    "deploy/scenarios/paper-ks0.toml",
    "deploy/scenarios/panda-payload.toml",
    "deploy/scenarios/panda-payload-fixed.toml",
    "deploy/scenarios/panda-payload-nosub.toml",
];

#[derive(Parser, Debug)]
#[command(
    name = "rtarm",
    version,
    about = "Adaptive task-space control of redundant serial arms (Tatlicioglu et al. 2009): the paper's planar 3-joint arm and any arm described by a URDF"
)]
#[command(after_help = EXIT_STATUS)]
pub struct Cli {
    /// Log more on stderr: -v info, -vv debug, -vvv trace. Without -v, RUST_LOG applies (default: warn).
    #[arg(short, long, action = ArgAction::Count, global = true)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run scenarios: the controller (rtarm-daemon) and the simulated plant (rtarm-plant-sim) as
    /// two processes over iceoryx2, or in one process with --in-process. Writes
    /// DIR/<scenario>/summary.json, the figures (PNG), the telemetry log and both processes' configs and logs.
    #[command(after_help = EXIT_STATUS)]
    Run(RunArgs),
    /// Draw Figs. 1-6 and summary.json from a telemetry log.
    Plot {
        /// Telemetry recording: telemetry.rtlog or telemetry.mcap.
        log: PathBuf,
        /// Output directory (default: the log's directory).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Overwrite summary.json and figures already in the output directory
        /// (a run's own outputs, with its `ipc` block, are otherwise kept).
        #[arg(long)]
        force: bool,
    },
    /// Export a telemetry log: as CSV, or as an MCAP recording with ROS 2 messages
    /// (sensor_msgs/JointState and rtarm_msgs/Telemetry, CDR; docs/recording.md) for
    /// Foxglove, PlotJuggler, Rerun or `ros2 bag`.
    #[command(group(clap::ArgGroup::new("format").required(true).args(["csv", "mcap"])))]
    Export {
        /// Write CSV (one row per tick, header line first).
        #[arg(long)]
        csv: bool,
        /// Write MCAP (needs --output).
        #[arg(long, requires = "output")]
        mcap: bool,
        /// The instance name in the MCAP topics (/rtarm/<instance>/...).
        #[arg(long, default_value = "rtarm", value_name = "NAME")]
        instance: String,
        /// Telemetry recording: telemetry.rtlog or telemetry.mcap.
        log: PathBuf,
        /// Output file (CSV default: stdout).
        #[arg(short, long, value_name = "FILE")]
        output: Option<PathBuf>,
    },
    /// Benchmarks: `bench jitter` compares the controller's wake-up latency with cyclictest's.
    Bench(BenchArgs),
    /// Check a plant driver against the wire contract (docs/protocol.md): start it per the driver
    /// launch contract in a private iceoryx2 domain, play the controller, and report each duty
    /// (services, startup, lockstep sequence, reply latency, torque, stale and bad commands,
    /// watchdog, latch and reset, shutdown by command and by SIGTERM, no residue) as PASS or FAIL.
    #[command(after_help = CONFORMANCE_EXIT_STATUS)]
    Conformance(ConformanceArgs),
    /// Read or change a running controller's gains (its parameter service):
    /// `rtarm param get`, `rtarm param set k-s=0.5 sigma1=5`. A refused change exits 1 with the reason.
    Param(ParamArgs),
    /// Record a running instance's telemetry into MCAP files (docs/recording.md): a
    /// SCHED_OTHER process that never slows the control loop (in real-time pacing the
    /// controller discards what a slow recorder misses; the recorder counts those gaps).
    /// Stops on SIGINT/SIGTERM, after --duration-s or, with --one-run, at the end of a run.
    Record(RecordArgs),
    /// Print a running instance's status as JSON (ticks, gaps, deadline misses, faults, real-time
    /// grants, latency percentiles): from one second of its telemetry here, or with --remote from
    /// its rtarm-bridge's status stream (docs/remote.md).
    Status(StatusArgs),
}

#[derive(clap::Args, Debug)]
struct RecordArgs {
    /// Directory of the MCAP files (<instance>-<unix time>-<index>.mcap), created if missing.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    #[command(flatten)]
    join: rtarm_bridge::join::JoinArgs,
    /// Start a new file after about this many MB of messages (before compression).
    #[arg(long, value_name = "MB")]
    rotate_mb: Option<u64>,
    /// Start a new file after this many seconds.
    #[arg(long, value_name = "S")]
    rotate_s: Option<f64>,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S")]
    duration_s: Option<f64>,
    /// Stop at the end of the first run (its FINAL telemetry message).
    #[arg(long)]
    one_run: bool,
}

fn record(a: &RecordArgs) -> anyhow::Result<()> {
    let secs = |name: &str, v: Option<f64>| -> anyhow::Result<Option<std::time::Duration>> {
        match v {
            None => Ok(None),
            Some(s) if s.is_finite() && s > 0.0 && s <= 1e7 => Ok(Some(std::time::Duration::from_secs_f64(s))),
            Some(s) => anyhow::bail!("--{name} {s}: must lie in (0, 1e7] s"),
        }
    };
    if a.rotate_mb == Some(0) {
        anyhow::bail!("--rotate-mb 0: must be at least 1 MB");
    }
    let ipc = a.join.domain()?;
    rtarm_ipc::shutdown::install()?;
    let o = rtarm_scenario::record::RecordOptions {
        ipc,
        out_dir: a.out.clone(),
        rotate_bytes: a.rotate_mb.map(|mb| mb * 1_000_000),
        rotate_after: secs("rotate-s", a.rotate_s)?,
        duration: secs("duration-s", a.duration_s)?,
        one_run: a.one_run,
    };
    let r = rtarm_scenario::record::record(&o)?;
    println!("recorded {} telemetry messages of {} run(s) into {} file(s) in {}; {} missed (gaps)", r.messages, r.runs, r.files.len(), a.out.display(), r.gaps);
    Ok(())
}

#[derive(clap::Args, Debug)]
struct ParamArgs {
    #[command(subcommand)]
    action: ParamAction,
    /// iceoryx2 instance prefix of the controller's services.
    #[arg(long, default_value = "rtarm", global = true)]
    instance: String,
    /// iceoryx2 root path of the controller's domain (default: that of `rtarm run`,
    /// $XDG_RUNTIME_DIR/rtarm/iceoryx2, else /tmp/rtarm-<uid>/iceoryx2).
    #[arg(long, value_name = "DIR", global = true)]
    iceoryx2_root: Option<PathBuf>,
    /// iceoryx2 file prefix of the controller's domain (default: iceoryx2's).
    #[arg(long, global = true)]
    iceoryx2_prefix: Option<String>,
    /// How long to wait for the controller and its answer, ms.
    #[arg(long, default_value_t = 2000, global = true)]
    timeout_ms: u64,
    /// Ask through the instance's rtarm-bridge at this Zenoh endpoint (tcp/HOST:PORT,
    /// docs/remote.md) instead of the local iceoryx2 domain.
    #[arg(long, value_name = "ENDPOINT", global = true)]
    remote: Option<String>,
}

#[derive(clap::Args, Debug)]
struct StatusArgs {
    /// Read the status stream of the instance's rtarm-bridge at this Zenoh endpoint
    /// (tcp/HOST:PORT, docs/remote.md) instead of the local telemetry.
    #[arg(long, value_name = "ENDPOINT")]
    remote: Option<String>,
    #[command(flatten)]
    join: rtarm_bridge::join::JoinArgs,
    /// How long to wait for the bridge's next status message (--remote), ms. The local status
    /// watches one second of telemetry.
    #[arg(long, default_value_t = 3000)]
    timeout_ms: u64,
}

/// `rtarm status`: one status message as JSON — the bridge's (`--remote`), or computed here
/// from one second of the local telemetry, with the bridge's own code.
fn status(a: &StatusArgs) -> anyhow::Result<()> {
    let timeout = std::time::Duration::from_millis(a.timeout_ms);
    let ipc = a.join.domain()?;
    let instance = ipc.validate().context("ipc settings")?;
    let s = match &a.remote {
        Some(endpoint) => rtarm_bridge::client::remote_status(endpoint, &instance, timeout)?,
        None => serde_json::to_value(rtarm_bridge::status::local_status(&ipc, &instance)?)?,
    };
    println!("{}", serde_json::to_string_pretty(&s)?);
    Ok(())
}

#[derive(Subcommand, Debug)]
enum ParamAction {
    /// Print the gains in effect, their live bounds and the revision.
    Get,
    /// Change gains, all or nothing: NAME=VALUE pairs (alpha sigma1 sigma2 k-n k-y k-s; alpha is fixed while running).
    Set {
        #[arg(required = true, value_name = "NAME=VALUE")]
        changes: Vec<String>,
    },
}

fn param(a: &ParamArgs) -> anyhow::Result<()> {
    let ipc = IpcConfig {
        instance: a.instance.clone(),
        iceoryx2_root: Some(match &a.iceoryx2_root {
            Some(r) => r.clone(),
            None => rtarm_ipc::domain_check::user_root()?,
        }),
        iceoryx2_prefix: a.iceoryx2_prefix.clone(),
        iceoryx2_config: None,
    };
    let changes = match &a.action {
        ParamAction::Get => Vec::new(),
        ParamAction::Set { changes } => crate::param_cmd::parse_changes(changes)?,
    };
    let timeout = std::time::Duration::from_millis(a.timeout_ms);
    match &a.remote {
        Some(endpoint) => crate::param_cmd::run_remote(endpoint, &a.instance, &changes, timeout),
        None => crate::param_cmd::run(&ipc, &changes, timeout),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PacingArg {
    Timer,
    Plant,
    Fast,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum WakeArg {
    Spin,
    Event,
    SleepThenSpin,
}

impl From<PacingArg> for Pacing {
    fn from(p: PacingArg) -> Self {
        match p {
            PacingArg::Timer => Pacing::Timer,
            PacingArg::Plant => Pacing::Plant,
            PacingArg::Fast => Pacing::Fast,
        }
    }
}

impl From<WakeArg> for WakeStrategy {
    fn from(w: WakeArg) -> Self {
        match w {
            WakeArg::Spin => WakeStrategy::Spin,
            WakeArg::Event => WakeStrategy::Event,
            WakeArg::SleepThenSpin => WakeStrategy::SleepThenSpin,
        }
    }
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// Scenario file (TOML); repeat to run several. Default: deploy/scenarios/paper-ks2.toml,
    /// paper-ks0.toml, panda-payload.toml, panda-payload-fixed.toml and panda-payload-nosub.toml, looked up in the current directory, then in the workspace
    /// this binary was built from.
    #[arg(long = "scenario", value_name = "FILE")]
    scenarios: Vec<PathBuf>,
    /// Output directory; each scenario writes into DIR/<scenario name>/.
    #[arg(long, value_name = "DIR", default_value = "out")]
    out: PathBuf,
    /// Who is the clock: the controller's timer (real time), the plant (real time), or
    /// none (lockstep as fast as possible).
    #[arg(long, value_enum, default_value = "timer")]
    pacing: PacingArg,
    /// Controller wake-up strategy (default: event for timer and plant pacing, spin for fast).
    #[arg(long, value_enum)]
    daemon_wake: Option<WakeArg>,
    /// Plant wake-up strategy (default: event for timer and plant pacing, spin for fast).
    #[arg(long, value_enum)]
    plant_wake: Option<WakeArg>,
    /// iceoryx2 instance prefix of the service names.
    #[arg(long, default_value = "rtarm")]
    instance: String,
    /// iceoryx2 root path (default: $XDG_RUNTIME_DIR/rtarm/iceoryx2, else /tmp/rtarm-<uid>/iceoryx2:
    /// a directory of this user's, not iceoryx2's shared /tmp/iceoryx2).
    #[arg(long, value_name = "DIR")]
    iceoryx2_root: Option<PathBuf>,
    /// iceoryx2 file prefix (default: iceoryx2's).
    #[arg(long)]
    iceoryx2_prefix: Option<String>,
    /// Run controller and plant in this process, without IPC (the reference runner).
    #[arg(long)]
    in_process: bool,
    /// Start the plant as this driver command instead of the built rtarm-plant-sim: run as
    /// `sh -c CMD` in its own process group with RTARM_PLANT_CONFIG (the plant config written
    /// to DIR/<scenario>/plant.toml), RTARM_INSTANCE, RTARM_ICEORYX2_ROOT, RTARM_ICEORYX2_PREFIX,
    /// RTARM_RATE_HZ, RTARM_WATCHDOG_DEADLINE_MS and RTARM_WATCHDOG_LATCH_AFTER_MISSES set;
    /// output in plant.log. Example: --plant-cmd 'target/release/rtarm-plant-sim --config "$RTARM_PLANT_CONFIG"'.
    #[arg(long, value_name = "CMD", conflicts_with = "in_process")]
    plant_cmd: Option<String>,
    /// Run both processes as plain SCHED_OTHER processes. Default for timer and plant pacing:
    /// SCHED_FIFO 80, memory locked, controller pinned to CPU 1 and plant to CPU 0 (each
    /// falls back with a warning where the machine does not permit it).
    #[arg(long)]
    no_realtime: bool,
    /// What the controller does when a tick ends after the next deadline (timer pacing).
    #[arg(long, value_enum, default_value = "catch-up")]
    overrun: OverrunArg,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum OverrunArg {
    CatchUp,
    Skip,
}

/// How a batch of runs ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    Completed,
    Faulted,
}

/// Entry point of the `rtarm` binary.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            // A usage error exits 64 (EX_USAGE, as the daemon and the plant):
            // 2 means "a scenario faulted" (for `conformance`, a setup error).
            return if e.use_stderr() { ExitCode::from(rtarm_ipc::participant::EXIT_USAGE) } else { ExitCode::SUCCESS };
        }
    };
    init_tracing(cli.verbose);
    let result = match &cli.command {
        Command::Run(args) => run(args),
        Command::Plot { log, out, force } => plot_cmd(log, out.as_deref(), *force),
        Command::Export { mcap: true, instance, log, output: Some(out), .. } => {
            rtarm_scenario::mcap_log::export_mcap(log, out, instance).map(|_| Outcome::Completed)
        }
        Command::Export { log, output, .. } => export_csv(log, output.as_deref()).map(|()| Outcome::Completed),
        Command::Bench(args) => bench(args),
        Command::Conformance(args) => return conformance_cmd(args),
        Command::Param(a) => param(a).map(|()| Outcome::Completed),
        Command::Record(a) => record(a).map(|()| Outcome::Completed),
        Command::Status(a) => status(a).map(|()| Outcome::Completed),
    };
    match result {
        Ok(Outcome::Completed) => ExitCode::SUCCESS,
        Ok(Outcome::Faulted) => ExitCode::from(2),
        Err(e) => {
            eprintln!("{}", error_report(&e));
            ExitCode::from(1)
        }
    }
}

fn init_tracing(verbose: u8) {
    use std::io::IsTerminal;
    use tracing_subscriber::EnvFilter;
    let filter = match verbose {
        0 => EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("warn")),
        1 => EnvFilter::new("info"),
        2 => EnvFilter::new("debug"),
        _ => EnvFilter::new("trace"),
    };
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}

/// "rtarm: error: ..." and one "caused by" line per cause whose text the line above
/// does not already contain (several errors here print their source inline).
fn error_report(e: &anyhow::Error) -> String {
    let mut out = format!("rtarm: error: {e}");
    let mut shown = e.to_string();
    for cause in e.chain().skip(1) {
        let text = cause.to_string();
        if !shown.contains(&text) {
            out.push_str(&format!("\n  caused by: {text}"));
        }
        shown = text;
    }
    out
}

fn plot_cmd(log: &Path, out: Option<&Path>, force: bool) -> anyhow::Result<Outcome> {
    let dir = match out {
        Some(d) => d.to_path_buf(),
        None => log.parent().map_or_else(|| PathBuf::from("."), Path::to_path_buf),
    };
    if !force {
        // What plot_log writes: summary.json and fig*.png.
        let existing: Vec<String> = std::fs::read_dir(&dir)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n == "summary.json" || (n.starts_with("fig") && n.ends_with(".png")))
            .collect();
        if !existing.is_empty() {
            let mut existing = existing;
            existing.sort();
            anyhow::bail!(
                "{} already holds {} (a run's own outputs?): not overwritten; pass --out DIR for another directory, or --force",
                dir.display(),
                existing.join(", ")
            );
        }
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let figures = plot_log(log, &dir)?;
    for f in &figures {
        println!("wrote {}", f.display());
    }
    Ok(Outcome::Completed)
}

fn run(args: &RunArgs) -> anyhow::Result<Outcome> {
    let paths = if args.scenarios.is_empty() { default_scenarios() } else { args.scenarios.clone() };
    // Load and validate every file before running any, so a typo fails fast.
    let mut scenarios: Vec<(PathBuf, Scenario)> = Vec::with_capacity(paths.len());
    let mut arm_scenarios: Vec<(PathBuf, LoadedArmScenario)> = Vec::new();
    for path in paths {
        // A scenario with a [robot] table drives an arm of its own (the general law).
        if std::fs::read_to_string(&path).map(|t| is_arm_scenario(&t)).unwrap_or(false) {
            let s = ArmScenario::load(&path).with_context(|| format!("cannot load scenario file {}", path.display()))?;
            let clash = scenarios.iter().map(|(p, o)| (p, &o.name)).chain(arm_scenarios.iter().map(|(p, o)| (p, &o.scenario.name))).find(|(_, n)| **n == s.scenario.name).map(|(p, _)| p.clone());
            if let Some(other) = clash {
                anyhow::bail!("scenario name {:?} is used by both {} and {}; each scenario writes into {}/<name>", s.scenario.name, other.display(), path.display(), args.out.display());
            }
            arm_scenarios.push((path, s));
            continue;
        }
        let s = Scenario::load(&path).with_context(|| format!("cannot load scenario file {}", path.display()))?;
        if let Some((other, _)) = arm_scenarios.iter().find(|(_, o)| o.scenario.name == s.name) {
            anyhow::bail!("scenario name {:?} is used by both {} and {}; each scenario writes into {}/<name>", s.name, other.display(), path.display(), args.out.display());
        }
        if let Some((other, _)) = scenarios.iter().find(|(_, o)| o.name == s.name) {
            anyhow::bail!(
                "scenario name {:?} is used by both {} and {}; each scenario writes into {}/<name>",
                s.name,
                other.display(),
                path.display(),
                args.out.display()
            );
        }
        scenarios.push((path, s));
    }
    let ipc = IpcConfig {
        instance: args.instance.clone(),
        // Without --iceoryx2-root: a directory of this user's (rtarm_ipc::domain_check::user_root),
        // never iceoryx2's shared default in the temporary directory.
        iceoryx2_root: Some(match &args.iceoryx2_root {
            Some(r) => r.clone(),
            None => rtarm_ipc::domain_check::user_root()?,
        }),
        iceoryx2_prefix: args.iceoryx2_prefix.clone(),
        iceoryx2_config: None,
    };
    ipc.validate()?;
    let binaries = if args.in_process || scenarios.is_empty() {
        None
    } else {
        let daemon = locate_binary("RTARM_DAEMON_BIN", "rtarm-daemon")?;
        // With --plant-cmd the built plant is not needed.
        let plant = match &args.plant_cmd {
            Some(_) => PathBuf::new(),
            None => locate_binary("RTARM_PLANT_SIM_BIN", "rtarm-plant-sim")?,
        };
        Some((daemon, plant))
    };
    if binaries.is_some() {
        rtarm_ipc::shutdown::install().context("cannot install the SIGINT/SIGTERM handler")?;
    }

    let mut summaries = Vec::with_capacity(scenarios.len());
    for (path, s) in &scenarios {
        let _span = tracing::info_span!("scenario", name = %s.name).entered();
        tracing::info!(file = %path.display(), ticks = s.ticks(), "running");
        let dir = args.out.join(&s.name);
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let (trace, ipc_summary) = match &binaries {
            None => (runner::run(s).with_context(|| format!("scenario {}: cannot start the run", s.name))?, None),
            Some((daemon_bin, plant_bin)) => {
                let pacing: Pacing = args.pacing.into();
                let (dw, pw) = default_wake(pacing);
                let (daemon_rt, plant_rt) =
                    if args.no_realtime { Default::default() } else { default_realtime(pacing) };
                let opts = IpcRunOptions {
                    daemon_rt,
                    plant_rt,
                    overrun: match args.overrun {
                        OverrunArg::CatchUp => OverrunPolicy::CatchUp,
                        OverrunArg::Skip => OverrunPolicy::Skip,
                    },
                    pacing,
                    daemon_wake: args.daemon_wake.map_or(dw, Into::into),
                    plant_wake: args.plant_wake.map_or(pw, Into::into),
                    ipc: ipc.clone(),
                    daemon_bin: daemon_bin.clone(),
                    plant_bin: plant_bin.clone(),
                    plant_cmd: args.plant_cmd.clone(),
                    work_dir: dir.clone(),
                    progress: true,
                };
                eprintln!(
                    "{}: controller and plant as two processes, pacing {:?} (wake: controller {:?}, plant {:?}){}",
                    s.name,
                    opts.pacing,
                    opts.daemon_wake,
                    opts.plant_wake,
                    opts.plant_cmd.as_ref().map_or(String::new(), |c| format!(", plant driver `{c}`"))
                );
                let (trace, ipc_summary) = run_two_processes(s, &opts)?;
                (trace, Some(ipc_summary))
            }
        };
        let mut summary = Summary::new(s, &trace);
        summary.ipc = ipc_summary;
        write_outputs(s, &trace, &summary, &dir)?;
        println!("{}", summary.human_line());
        if let Some(i) = &summary.ipc {
            println!(
                "  two processes: pacing {}, {:.2} s wall, {} deadline misses, {} telemetry gaps",
                i.pacing, i.wall_s, i.deadline_misses, i.telemetry_gaps
            );
        }
        println!("  wrote {}", dir.display());
        if let Some(fault) = &summary.fault {
            eprintln!("rtarm: scenario {} ended early: {fault}", s.name);
        }
        summaries.push(summary);
        if rtarm_ipc::shutdown::requested() {
            eprintln!("rtarm: interrupted; remaining scenarios skipped");
            break;
        }
    }
    if let Some(line) = summary::sub_task_comparison(&summaries) {
        println!("{line}");
    }
    let mut arm_completed = true;
    for (path, s) in &arm_scenarios {
        if rtarm_ipc::shutdown::requested() {
            break;
        }
        let name = &s.scenario.name;
        let _span = tracing::info_span!("scenario", name = %name).entered();
        tracing::info!(file = %path.display(), ticks = s.scenario.ticks(), "running");
        // The wire contract carries the planar arm's 3 joints; n-joint arms run in one process.
        eprintln!("{name}: {} joints from {}, controller and plant in one process", s.chain.n(), s.urdf_path.display());
        let dir = args.out.join(name);
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let trace = rtarm_scenario::arm::run_arm(s).with_context(|| format!("scenario {name}: cannot start the run"))?;
        let summary = ArmSummary::new(s, &trace);
        summary.write_json(&dir.join("summary.json"))?;
        let figures = rtarm_scenario::arm::plot::write_figures(s, &trace, &dir)
            .with_context(|| format!("scenario {name}: cannot write the figures"))?;
        tracing::info!(count = figures.len(), dir = %dir.display(), "figures written");
        println!("{}", summary.human_line());
        println!("  wrote {}", dir.display());
        if let Some(fault) = &summary.fault {
            eprintln!("rtarm: scenario {name} ended early: {fault}");
        }
        arm_completed &= summary.completed;
    }
    Ok(if summaries.iter().all(|s| s.completed) && arm_completed { Outcome::Completed } else { Outcome::Faulted })
}

/// Runs one scenario over IPC and reads its trace back from the telemetry log
/// it wrote (so the figures are drawn from the file a user keeps).
fn run_two_processes(s: &Scenario, opts: &IpcRunOptions) -> anyhow::Result<(Trace, IpcSummary)> {
    let run = run_ipc(s, opts).with_context(|| format!("scenario {}: two-process run failed", s.name))?;
    let contents = telemetry_log::read_log(&run.log_path)?;
    anyhow::ensure!(
        contents.frames.len() == run.frames.len() && contents.is_intact(),
        "telemetry log {} holds {} messages but the recorder received {}",
        run.log_path.display(),
        contents.frames.len(),
        run.frames.len()
    );
    // The same telemetry for the tools roboticists open (Foxglove, PlotJuggler, ros2 bag).
    rtarm_scenario::mcap_log::write_mcap(&contents, &opts.work_dir.join("telemetry.mcap"), &opts.ipc.instance)?;
    let (_, mut trace) = trace_from_log(&contents)?;
    // The fault that ended the run: the stop record's (the FINAL frame), or a hold
    // or a guard trip the run ended in. Faults the controller recovered from
    // (a stale or restarted plant, a bad message) are counted, not the end.
    let fault_frame = terminal_fault(&contents.frames);
    if let Some(f) = fault_frame {
        let control = (f.fault == rtarm_protocol::fault_code::CONTROL_LAW)
            .then(|| rtarm_control::ControlFault::from_code(f.fault_detail))
            .flatten();
        trace.fault = Some(match control {
            // The same fault, worded as the in-process runner words it.
            Some(fault) => RunFault::Controller { t_s: f.t_s, fault },
            None => RunFault::Process(format!(
                "the run ended in fault code {} ({}) at t = {:.3} s; see {}",
                f.fault,
                fault_name(f.fault),
                f.t_s,
                opts.work_dir.join("daemon.log").display()
            )),
        });
    } else if !run.daemon_status.success() || !run.plant_status.success() {
        trace.fault = Some(RunFault::Process(format!(
            "rtarm-daemon {}, {} {}; see daemon.log and plant.log in {}",
            run.daemon_status,
            opts.plant_cmd.as_ref().map_or("rtarm-plant-sim".to_string(), |c| format!("plant driver `{c}`")),
            run.plant_status,
            opts.work_dir.display()
        )));
    }
    let ipc = IpcSummary {
        pacing: format!("{:?}", opts.pacing).to_lowercase(),
        daemon_wake: format!("{:?}", opts.daemon_wake).to_lowercase(),
        plant_wake: format!("{:?}", opts.plant_wake).to_lowercase(),
        wall_s: run.wall_s,
        deadline_misses: run.frames.last().map_or(0, |f| f.deadline_misses),
        telemetry_gaps: run.telemetry_gaps,
        daemon_exit: run.daemon_status.to_string(),
        plant_exit: run.plant_status.to_string(),
        telemetry_log: "telemetry.rtlog".to_string(),
        telemetry_mcap: "telemetry.mcap".to_string(),
        plant_driver: opts.plant_cmd.clone().unwrap_or_else(|| "rtarm-plant-sim".to_string()),
        gains: summary::gains_in_effect(&run.frames),
    };
    Ok((trace, ipc))
}

/// The frame of the fault a run ended in (see `run_two_processes`), if any.
fn terminal_fault(frames: &[rtarm_protocol::Telemetry]) -> Option<&rtarm_protocol::Telemetry> {
    use rtarm_protocol::{fault_code as fc, telemetry_flags};
    let last = frames.iter().rev().find(|f| f.flags & telemetry_flags::FINAL != 0);
    if let Some(f) = last.filter(|f| f.fault != fc::NONE) {
        return Some(f);
    }
    frames.iter().find(|f| matches!(f.fault, fc::RESYNC_HOLD | fc::JOINT_GUARD | fc::CONTROL_LAW))
}

fn fault_name(code: u32) -> &'static str {
    rtarm_protocol::Fault::from_code(code).map_or("unknown", rtarm_protocol::Fault::name)
}


fn write_outputs(s: &Scenario, trace: &Trace, summary: &Summary, dir: &Path) -> anyhow::Result<()> {
    summary.write_json(&dir.join("summary.json"))?;
    let figures =
        plot::write_figures(s, trace, dir).with_context(|| format!("scenario {}: cannot write the figures", s.name))?;
    tracing::info!(count = figures.len(), dir = %dir.display(), "figures written");
    Ok(())
}

/// The default scenario files: in the current directory if present there, else in
/// the workspace this binary was built from.
fn default_scenarios() -> Vec<PathBuf> {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let workspace = manifest.parent().unwrap_or(manifest);
    DEFAULT_SCENARIOS
        .iter()
        .map(|rel| {
            let local = PathBuf::from(rel);
            if local.is_file() {
                local
            } else {
                workspace.join(rel)
            }
        })
        .collect()
}

#[derive(clap::Args, Debug)]
struct BenchArgs {
    #[command(subcommand)]
    bench: BenchCommand,
}

#[derive(Subcommand, Debug)]
enum BenchCommand {
    /// Wake-up latency of the controller's timer-paced loop (rtarm-daemon + rtarm-plant-sim,
    /// SCHED_FIFO 80 on CPU 1, overrun policy skip) against cyclictest on the same CPU, at the
    /// same priority and rate, idle and with a SCHED_OTHER busy load on CPU 0; runs alternate
    /// A B A B. Writes DIR/jitter.json and DIR/jitter_<rate>hz_<load>.png. Needs cyclictest
    /// (Debian package rt-tests) and root (or CAP_SYS_NICE + CAP_IPC_LOCK). Exit 0 when it
    /// completed, whether or not the goals were met; 1 on error.
    Jitter(JitterArgs),
    /// Busy-spin at SCHED_OTHER on one CPU until killed (the load generator of `bench jitter`).
    #[command(hide = true)]
    Load {
        #[arg(long)]
        cpu: u32,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum LoadArg {
    Idle,
    Loaded,
    Both,
}

#[derive(clap::Args, Debug)]
struct JitterArgs {
    /// Smoke run: the same cases and pairs with 1 s runs (well under a minute); explicit options override.
    #[arg(long)]
    quick: bool,
    /// Control rates, Hz, comma-separated; each period must be a whole number of µs [default: 1000,4000].
    #[arg(long, value_delimiter = ',', value_name = "HZ,...")]
    rates: Option<Vec<u32>>,
    /// Which loads to run.
    #[arg(long, value_enum, default_value = "both")]
    load: LoadArg,
    /// A B pairs (controller run, cyclictest run) per case [default: 3].
    #[arg(long)]
    pairs: Option<u32>,
    /// Length of each run, s (1-45) [default: 10, --quick: 1].
    #[arg(long)]
    seconds: Option<u32>,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "out/bench-jitter")]
    out: PathBuf,
    /// cyclictest executable [default: cyclictest in PATH, /usr/bin or /usr/sbin].
    #[arg(long, value_name = "PATH")]
    cyclictest: Option<PathBuf>,
    /// Scenario of the controller runs [default: deploy/scenarios/paper-ks2.toml].
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
}

fn bench(args: &BenchArgs) -> anyhow::Result<Outcome> {
    use rtarm_bench::jitter;
    match &args.bench {
        BenchCommand::Load { cpu } => jitter::spin_load(*cpu).map(|()| Outcome::Completed),
        BenchCommand::Jitter(a) => {
            let (rates, pairs, seconds) = if a.quick { jitter::QUICK_DEFAULTS } else { jitter::DEFAULTS };
            let opts = jitter::JitterOptions {
                rates_hz: a.rates.clone().unwrap_or_else(|| rates.to_vec()),
                loads: match a.load {
                    LoadArg::Idle => vec![jitter::Load::Idle],
                    LoadArg::Loaded => vec![jitter::Load::Loaded],
                    LoadArg::Both => vec![jitter::Load::Idle, jitter::Load::Loaded],
                },
                pairs: a.pairs.unwrap_or(pairs),
                seconds: a.seconds.unwrap_or(seconds),
                out: a.out.clone(),
                cyclictest: a.cyclictest.clone(),
                scenario: a.scenario.clone().unwrap_or_else(jitter::default_scenario),
                quick: a.quick,
            };
            jitter::run(&opts).map(|_| Outcome::Completed)
        }
    }
}

const CONFORMANCE_EXIT_STATUS: &str = "\
Exit status:
  0  every check passed
  1  at least one check failed (the table says which, with its rule)
  2  setup error: bad arguments, cannot create the domain or the work directory, cannot start `sh`";

#[derive(clap::Args, Debug)]
struct ConformanceArgs {
    /// The driver under test, a shell command run as `sh -c CMD` per the driver launch contract
    /// (RTARM_PLANT_CONFIG and the RTARM_* variables set), e.g.
    /// 'target/release/rtarm-plant-sim --config "$RTARM_PLANT_CONFIG"'.
    #[arg(long, value_name = "CMD")]
    driver: String,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Lockstep ticks of the sequence and latency checks.
    #[arg(long, default_value_t = 2000)]
    ticks: u64,
    /// Watchdog deadline the driver is configured with (plant config and RTARM_WATCHDOG_DEADLINE_MS), ms.
    #[arg(long, default_value_t = 20.0)]
    deadline_ms: f64,
    /// Watchdog misses in a row before COMM_LOST latches (RTARM_WATCHDOG_LATCH_AFTER_MISSES).
    #[arg(long, default_value_t = 5)]
    latch_after: u32,
    /// Startup timeout: how long the driver has to create its services, and then to publish state 0, s.
    #[arg(long, default_value_t = 10.0)]
    timeout_s: f64,
    /// Also write the report as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Directory for the generated plant configs and the driver logs (default: a temporary
    /// directory, removed when every check passed).
    #[arg(long, value_name = "DIR")]
    work_dir: Option<PathBuf>,
    /// Scenario file whose [initial] and [plant] go into the plant config (default: the paper arm).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// No SCHED_FIFO, neither for the driver (its [realtime]) nor for the measuring thread.
    #[arg(long)]
    no_realtime: bool,
    /// [timing] wake of the generated plant config: how rtarm-plant-sim waits for commands
    /// (other drivers may ignore it). Default: event, as `rtarm run` sets it in timer pacing.
    #[arg(long, value_enum, default_value = "event")]
    driver_wake: WakeArg,
}

fn conformance_cmd(a: &ConformanceArgs) -> ExitCode {
    use rtarm_conformance::{self as conformance, ConformanceOptions};
    if let Err(e) = rtarm_ipc::shutdown::install() {
        eprintln!("rtarm: error: cannot install the SIGINT/SIGTERM handler: {e}");
        return ExitCode::from(2);
    }
    let scenario = match &a.scenario {
        None => None,
        Some(p) => match Scenario::load(p) {
            Ok(s) => Some(s),
            Err(e) => {
                eprintln!("rtarm: error: cannot load scenario file {}: {e}", p.display());
                return ExitCode::from(2);
            }
        },
    };
    let o = ConformanceOptions {
        driver: a.driver.clone(),
        rate_hz: a.rate_hz,
        ticks: a.ticks,
        deadline_ms: a.deadline_ms,
        latch_after: a.latch_after,
        timeout_s: a.timeout_s,
        work_dir: a.work_dir.clone(),
        scenario,
        realtime: !a.no_realtime,
        driver_wake: a.driver_wake.into(),
    };
    eprintln!("rtarm conformance: checking `{}` ...", o.driver);
    let report = conformance::run(&o);
    print!("{}", report.render());
    if let Some(path) = &a.json {
        let written = serde_json::to_string_pretty(&report)
            .map_err(|e| e.to_string())
            .and_then(|text| std::fs::write(path, text + "\n").map_err(|e| e.to_string()));
        if let Err(e) = written {
            eprintln!("rtarm: error: cannot write {}: {e}", path.display());
            return ExitCode::from(2);
        }
    }
    ExitCode::from(report.exit_code())
}
