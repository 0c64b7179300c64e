//! `rtarm`: runs Section 7 scenarios in process (controller and simulated plant
//! in lockstep) and writes a summary and the paper's figures for each.
//!
//! Thin binary: parse flags, call the library, map the outcome to an exit code.

use anyhow::Context;
use clap::{ArgAction, Parser, Subcommand};
use rtarm_launcher::plot;
use rtarm_launcher::runner;
use rtarm_launcher::scenario::Scenario;
use rtarm_launcher::summary::{self, Summary};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

const EXIT_STATUS: &str = "\
Exit status:
  0  every scenario ran to its end
  1  error: bad arguments, unreadable or malformed scenario file, I/O failure
  2  at least one scenario ended early in a controller or plant fault
     (its summary.json and figures are still written)";

/// Scenario files run when no --scenario is given, relative to the workspace root.
const DEFAULT_SCENARIOS: [&str; 2] = ["deploy/scenarios/paper-ks2.toml", "deploy/scenarios/paper-ks0.toml"];

#[derive(Parser, Debug)]
#[command(
    name = "rtarm",
    version,
    about = "Adaptive control of a redundant planar 3-joint arm (Tatlicioglu et al. 2009, Section 7)"
)]
#[command(after_help = EXIT_STATUS)]
struct Cli {
    /// Log more on stderr: -v info, -vv debug, -vvv trace. Without -v, RUST_LOG applies (default: warn).
    #[arg(short, long, action = ArgAction::Count, global = true)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run scenarios in process; write DIR/<scenario>/summary.json and the figures (PNG).
    #[command(after_help = EXIT_STATUS)]
    Run(RunArgs),
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// Scenario file (TOML); repeat to run several. Default: deploy/scenarios/paper-ks2.toml and
    /// deploy/scenarios/paper-ks0.toml, looked up in the current directory, then in the workspace
    /// this binary was built from.
    #[arg(long = "scenario", value_name = "FILE")]
    scenarios: Vec<PathBuf>,
    /// Output directory; each scenario writes into DIR/<scenario name>/.
    #[arg(long, value_name = "DIR", default_value = "out")]
    out: PathBuf,
}

/// How a batch of runs ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    Completed,
    Faulted,
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            // clap exits 2 on usage errors; here 2 means "a scenario faulted".
            return if e.use_stderr() { ExitCode::from(1) } else { ExitCode::SUCCESS };
        }
    };
    init_tracing(cli.verbose);
    let result = match &cli.command {
        Command::Run(args) => run(args),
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

fn run(args: &RunArgs) -> anyhow::Result<Outcome> {
    let paths = if args.scenarios.is_empty() { default_scenarios() } else { args.scenarios.clone() };
    // Load and validate every file before running any, so a typo fails fast.
    let mut scenarios: Vec<(PathBuf, Scenario)> = Vec::with_capacity(paths.len());
    for path in paths {
        let s = Scenario::load(&path).with_context(|| format!("cannot load scenario file {}", path.display()))?;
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

    let mut summaries = Vec::with_capacity(scenarios.len());
    for (path, s) in &scenarios {
        let _span = tracing::info_span!("scenario", name = %s.name).entered();
        tracing::info!(file = %path.display(), ticks = s.ticks(), "running");
        let started = std::time::Instant::now();
        let trace = runner::run(s).with_context(|| format!("scenario {}: cannot start the run", s.name))?;
        tracing::info!(elapsed_ms = started.elapsed().as_millis() as u64, ticks = trace.samples.len(), "run finished");

        let summary = Summary::new(s, &trace);
        let dir = args.out.join(&s.name);
        write_outputs(s, &trace, &summary, &dir)?;
        println!("{}", summary.human_line());
        println!("  wrote {}", dir.display());
        if let Some(fault) = &summary.fault {
            eprintln!("rtarm: scenario {} ended early: {fault}", s.name);
        }
        summaries.push(summary);
    }
    if let Some(line) = summary::sub_task_comparison(&summaries) {
        println!("{line}");
    }
    Ok(if summaries.iter().all(|s| s.completed) { Outcome::Completed } else { Outcome::Faulted })
}

fn write_outputs(s: &Scenario, trace: &runner::Trace, summary: &Summary, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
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
