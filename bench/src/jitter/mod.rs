//! `rtarm bench jitter`: the wake-up latency of the controller's timer-paced
//! loop against the machine's own limit, measured by `cyclictest` (Debian
//! package rt-tests) on the same CPU, at the same priority, the same rate.
//!
//! Each case is one control rate × one load: `idle`, or `loaded` with a
//! SCHED_OTHER busy-spinner pinned to the other CPU (CPU 0, beside the plant;
//! the controller's control thread and cyclictest's measurement thread are on
//! CPU 1). Per case the two measurements alternate, A B A B …, one pair after
//! the other, so slow drifts of the machine hit both sides alike:
//!
//! * A: `rtarm-daemon` + `rtarm-plant-sim` on the paper scenario, timer pacing,
//!   the controller sleeping to absolute deadlines (`clock_nanosleep`),
//!   SCHED_FIFO 80, memory locked, overrun policy `skip`. A tick's wake-up
//!   latency is `Telemetry::wake_latency_ns` (tick 0 left out: its deadline is
//!   the start); a skipped period is a missed period, not a sample.
//! * B: `cyclictest -m -a 1 -p 80 --policy=fifo -i <period µs> -D <s> -q -h
//!   <limit>`; its per-µs histogram is parsed. cyclictest skips a missed period
//!   without counting it, so its missed periods are the expected periods
//!   (seconds × rate) minus its samples.
//!
//! Both sides are compared on cyclictest's scale: latencies truncated to whole
//! µs (cyclictest's buckets; the controller's ns values are truncated the same
//! way), percentiles interpolated linearly within a µs bucket (the same
//! estimator on both sides; cyclictest alone would give whole µs only) and
//! capped at the side's maximum. A latency at or beyond the histogram limit is
//! an overflow: it counts as a sample at the limit (a lower bound). The
//! controller's unquantized percentiles are reported beside them (`exact_us`).
//!
//! Every run records the machine's state: per-CPU busy and steal % over the
//! run (`/proc/stat` deltas) and `/proc/loadavg`. `/dev/cpu_dma_latency` is
//! held at 0 for the whole benchmark where it can be opened (cyclictest does
//! so itself during its runs), so both sides see the same power management.
//!
//! The goals (median pair ratio daemon / cyclictest <= 1.05 at p50, p90, p99,
//! <= 1.2 at p99.9; daemon missed periods <= 1.1 × cyclictest's) are reported,
//! never asserted.
//!
//! This file holds the options and [`run`]; `controller` is run A,
//! `cyclictest` run B and its output, `histogram` both latency histograms,
//! `machine` the machine's state and the load generator, `report` jitter.json,
//! the goals and the table, `figure` the plot.

mod controller;
mod cyclictest;
mod figure;
mod histogram;
mod machine;
mod report;

pub use cyclictest::{
    cyclictest_args, expected_periods, find_cyclictest, missed_periods, parse_cyclictest, CyclictestOutput,
    CyclictestParseError,
};
pub use figure::write_plot;
pub use histogram::{HdrSummary, Percentiles, UsHistogram};
pub use machine::{spin_load, MachineState};
pub use report::{
    case_table, CaseReport, CyclictestRunReport, DaemonRunReport, GoalCase, Goals, GoalsMet, JitterReport, MissedBoth,
    PairReport, RtGranted, Settings, SideReport,
};

use anyhow::{bail, Context};
use machine::{machine_state, read_cpu_times, DmaLatencyHold, LoadGenerator};
use report::{goals_line, CaseTotals, ESTIMATOR, GOAL_STATEMENT};
use rtarm_scenario::ipc_run::locate_binaries;
use rtarm_scenario::scenario::Scenario;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Goal of the median pair ratio at p50, p90 and p99.
pub const GOAL_RATIO: f64 = 1.05;
/// Goal of the median pair ratio at p99.9.
pub const GOAL_RATIO_P999: f64 = 1.2;
/// Goal of the controller's missed periods, as a multiple of cyclictest's.
pub const GOAL_MISSED_FACTOR: f64 = 1.1;
/// Histogram limit of both sides (`cyclictest -h`), µs.
pub const HISTOGRAM_LIMIT_US: u64 = 100_000;
/// SCHED_FIFO priority of the control thread and of cyclictest's thread.
pub const PRIORITY: u32 = 80;
/// CPU of the control thread and of cyclictest's measurement thread.
pub const MEASURED_CPU: u32 = 1;
/// CPU of the plant and of the load generator.
pub const OTHER_CPU: u32 = 0;
/// Longest run, s: the paper scenario's desired path leaves the workspace after about 49 s.
pub const MAX_SECONDS: u32 = 45;
/// Scenario file of the benchmark, relative to the workspace root.
pub const SCENARIO: &str = "deploy/scenarios/paper-ks2.toml";
/// The JSON report's file name in the output directory.
pub const REPORT_FILE: &str = "jitter.json";

/// The load of a case.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Load {
    /// Nothing else runs.
    Idle,
    /// A SCHED_OTHER busy-spinner pinned to the other CPU.
    Loaded,
}

impl Load {
    pub fn name(self) -> &'static str {
        match self {
            Load::Idle => "idle",
            Load::Loaded => "loaded",
        }
    }
}

/// Validated options of `rtarm bench jitter`.
#[derive(Debug, Clone)]
pub struct JitterOptions {
    /// Control rates, Hz; each period must be a whole number of µs (cyclictest's `-i`).
    pub rates_hz: Vec<u32>,
    pub loads: Vec<Load>,
    /// A B pairs per case.
    pub pairs: u32,
    /// Length of each run, s.
    pub seconds: u32,
    pub out: PathBuf,
    /// cyclictest executable; `None`: looked up in PATH, then /usr/bin and /usr/sbin.
    pub cyclictest: Option<PathBuf>,
    /// Scenario file of the controller runs.
    pub scenario: PathBuf,
    /// Recorded in the report only (the caller has already chosen the quick defaults).
    pub quick: bool,
}

/// Defaults of the full benchmark: (rates Hz, pairs, seconds).
pub const DEFAULTS: ([u32; 2], u32, u32) = ([1000, 4000], 3, 10);
/// Defaults of `--quick`: the same cases and pairs, 1 s runs (about 35 s in all on 2 CPUs).
pub const QUICK_DEFAULTS: ([u32; 2], u32, u32) = ([1000, 4000], 3, 1);

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JitterConfigError {
    #[error("{field} = {value} is out of range: {bound}")]
    OutOfRange { field: &'static str, value: String, bound: &'static str },
}

impl JitterOptions {
    pub fn validate(&self) -> Result<(), JitterConfigError> {
        let bad = |field, value: String, bound| Err(JitterConfigError::OutOfRange { field, value, bound });
        if self.rates_hz.is_empty() {
            return bad("--rates", "(none)".into(), "at least one rate");
        }
        for &r in &self.rates_hz {
            if r == 0 || 1_000_000 % r != 0 {
                return bad(
                    "--rates",
                    format!("{r} Hz"),
                    "the period 1e6 / rate must be a whole number of µs (e.g. 1000, 2000, 4000)",
                );
            }
        }
        if self.loads.is_empty() {
            return bad("--load", "(none)".into(), "idle, loaded or both");
        }
        if !(1..=100).contains(&self.pairs) {
            return bad("--pairs", self.pairs.to_string(), "1 <= pairs <= 100");
        }
        if !(1..=MAX_SECONDS).contains(&self.seconds) {
            return bad(
                "--seconds",
                self.seconds.to_string(),
                "1 <= seconds <= 45 (the paper scenario's path leaves the workspace after ~49 s)",
            );
        }
        Ok(())
    }
}

/// The scenario file: in the current directory if present there, else in the
/// workspace this binary was built from.
pub fn default_scenario() -> PathBuf {
    let local = PathBuf::from(SCENARIO);
    if local.is_file() {
        return local;
    }
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest).join(SCENARIO)
}

/// Everything the runs share.
struct Bench {
    scenario: Scenario,
    daemon_bin: PathBuf,
    plant_bin: PathBuf,
    cyclictest: PathBuf,
    seconds: u32,
}

/// Runs the benchmark, prints the table, writes `jitter.json` and the figures.
pub fn run(o: &JitterOptions) -> anyhow::Result<JitterReport> {
    o.validate()?;
    let started = Instant::now();
    let cyclictest = find_cyclictest(o.cyclictest.as_deref())?;
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cpus < 2 {
        bail!("the jitter benchmark needs 2 CPUs (controller and cyclictest on CPU 1, plant and load on CPU 0); this machine has {cpus}");
    }
    let scenario =
        Scenario::load(&o.scenario).with_context(|| format!("cannot load scenario file {}", o.scenario.display()))?;
    let (daemon_bin, plant_bin) = locate_binaries()?;
    std::fs::create_dir_all(&o.out).with_context(|| format!("cannot create {}", o.out.display()))?;
    rtarm_ipc::shutdown::install().context("cannot install the SIGINT/SIGTERM handler")?;
    warn_if_busy()?;
    let dma = DmaLatencyHold::acquire();
    let dma_held = dma.0.is_some();
    let bench = Bench { scenario, daemon_bin, plant_bin, cyclictest: cyclictest.clone(), seconds: o.seconds };

    let n_cases = o.rates_hz.len() * o.loads.len();
    eprintln!(
        "jitter: {n_cases} cases × {} pairs × 2 runs of {} s (controller vs {})",
        o.pairs,
        o.seconds,
        cyclictest.display()
    );
    let mut cases = Vec::with_capacity(n_cases);
    for &load in &o.loads {
        for &rate in &o.rates_hz {
            let case = run_case(&bench, o, rate, load)?;
            print!("{}", case_table(&case));
            cases.push(case);
        }
    }
    drop(dma);
    let goals = Goals {
        statement: GOAL_STATEMENT,
        asserted: false,
        ratio_p50_max: GOAL_RATIO,
        ratio_p90_max: GOAL_RATIO,
        ratio_p99_max: GOAL_RATIO,
        ratio_p999_max: GOAL_RATIO_P999,
        missed_periods_factor_max: GOAL_MISSED_FACTOR,
        cases: cases.iter().map(|c| GoalCase { rate_hz: c.rate_hz, load: c.load, met: c.goals_met }).collect(),
    };
    let report = JitterReport {
        benchmark: "jitter",
        kernel: std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default().trim().to_string(),
        cpus,
        settings: Settings {
            quick: o.quick,
            rates_hz: o.rates_hz.clone(),
            loads: o.loads.clone(),
            pairs: o.pairs,
            seconds: o.seconds,
            scenario: o.scenario.display().to_string(),
            cyclictest: cyclictest.display().to_string(),
            cyclictest_args_example: cyclictest_args(o.rates_hz[0], o.seconds).join(" "),
            histogram_limit_us: HISTOGRAM_LIMIT_US,
            priority: PRIORITY,
            measured_cpu: MEASURED_CPU,
            other_cpu: OTHER_CPU,
            cpu_dma_latency_held: dma_held,
            estimator: ESTIMATOR,
        },
        goals,
        cases,
        wall_s: started.elapsed().as_secs_f64(),
    };
    let path = o.out.join(REPORT_FILE);
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(&path, json + "\n").with_context(|| format!("cannot write {}", path.display()))?;
    println!("{}", goals_line(&report));
    println!("wrote {} and {} figures in {:.0} s", path.display(), report.cases.len(), report.wall_s);
    Ok(report)
}

/// Warns when the machine is busy before the benchmark starts (the results would be noisy).
fn warn_if_busy() -> anyhow::Result<()> {
    let before = read_cpu_times()?;
    std::thread::sleep(Duration::from_millis(500));
    let m = machine_state(&before, &read_cpu_times()?);
    if m.cpu_busy_pct.iter().any(|&b| b > 20.0) {
        let busy: Vec<String> = m.cpu_busy_pct.iter().map(|b| format!("{b:.0} %")).collect();
        eprintln!(
            "jitter: warning: the machine is not idle (CPU busy {}, load average {}); the results will be noisy",
            busy.join(", "),
            m.loadavg_text
        );
    }
    Ok(())
}

fn run_case(bench: &Bench, o: &JitterOptions, rate: u32, load: Load) -> anyhow::Result<CaseReport> {
    let _load = match load {
        Load::Idle => None,
        Load::Loaded => Some(LoadGenerator::start(OTHER_CPU)?),
    };
    let mut totals = CaseTotals::new(o.pairs as usize);
    for p in 1..=o.pairs as usize {
        let a =
            bench.daemon_run(rate).with_context(|| format!("{rate} Hz {}: pair {p}, controller run", load.name()))?;
        interrupted()?;
        let b = bench
            .cyclictest_run(rate)
            .with_context(|| format!("{rate} Hz {}: pair {p}, cyclictest run", load.name()))?;
        interrupted()?;
        let (pa, pb) = (a.wake.percentiles(), b.out.histogram.percentiles());
        eprintln!(
            "  {rate} Hz {:6} pair {p}/{}: p99 {:7.1} / {:7.1} µs, max {:6.0} / {:6.0} µs, missed {} / {} (controller / cyclictest)",
            load.name(),
            o.pairs,
            pa.p99_us,
            pb.p99_us,
            pa.max_us,
            pb.max_us,
            a.missed,
            b.missed
        );
        if !(a.rt.fifo && a.rt.mlock && a.rt.pinned) {
            eprintln!(
                "jitter: warning: the controller's real-time setup was not fully granted (SCHED_FIFO {}, mlock {}, pinned {}); see its log",
                a.rt.fifo, a.rt.mlock, a.rt.pinned
            );
        }
        if !b.stderr.is_empty() {
            tracing::warn!("cyclictest wrote on stderr: {}", b.stderr);
        }
        totals.add(p, (a, pa), (b, pb))?;
    }
    let plot = format!("jitter_{rate}hz_{}.png", load.name());
    let title = format!(
        "Wake-up latency at {rate} Hz, {}: controller vs cyclictest ({} runs of {} s each)",
        load.name(),
        o.pairs,
        o.seconds
    );
    write_plot(&o.out.join(&plot), &title, &totals.daemon, &totals.cyclictest)
        .with_context(|| format!("cannot write {}", o.out.join(&plot).display()))?;
    Ok(totals.into_report(o, rate, load, plot))
}

fn interrupted() -> anyhow::Result<()> {
    if rtarm_ipc::shutdown::requested() {
        bail!("interrupted");
    }
    Ok(())
}
