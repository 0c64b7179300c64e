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

use rtarm_scenario::ipc_run::{locate_binaries, run_ipc, IpcRunOptions};
use rtarm_scenario::scenario::Scenario;
use anyhow::{bail, Context};
use hdrhistogram::Histogram;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use rtarm_ipc::rt::rt_flags;
use rtarm_ipc::{IpcConfig, OverrunPolicy, Pacing, RealtimeConfig, WakeStrategy};
use rtarm_protocol::{fault_code, telemetry_flags, Telemetry};
use serde::Serialize;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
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

// ---------------------------------------------------------------------------
// Options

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

// ---------------------------------------------------------------------------
// Per-µs latency histogram (cyclictest's scale)

/// Latencies in whole µs (truncated, as cyclictest truncates), one bucket per
/// µs below the limit, and the count of latencies at or beyond the limit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UsHistogram {
    buckets: Vec<u64>,
    overflows: u64,
    max_us: u64,
}

impl UsHistogram {
    pub fn new(limit_us: u64) -> Self {
        Self { buckets: vec![0; limit_us as usize], overflows: 0, max_us: 0 }
    }

    /// The limit: buckets cover 0 .. limit_us - 1.
    pub fn limit_us(&self) -> u64 {
        self.buckets.len() as u64
    }

    /// Records one latency in ns (negative values count as 0).
    pub fn record_ns(&mut self, ns: i64) {
        self.record_us(ns.max(0) as u64 / 1000);
    }

    /// Records one latency in whole µs.
    pub fn record_us(&mut self, us: u64) {
        match self.buckets.get_mut(us as usize) {
            Some(c) => *c += 1,
            None => self.overflows += 1,
        }
        self.max_us = self.max_us.max(us);
    }

    pub fn buckets(&self) -> &[u64] {
        &self.buckets
    }
    pub fn overflows(&self) -> u64 {
        self.overflows
    }
    /// Largest latency seen, whole µs (overflows included).
    pub fn max_us(&self) -> u64 {
        self.max_us
    }
    /// Latencies below the limit.
    pub fn in_range(&self) -> u64 {
        self.buckets.iter().sum()
    }
    /// All latencies: in range plus overflows.
    pub fn samples(&self) -> u64 {
        self.in_range() + self.overflows
    }

    /// Adds `other` (same limit) into `self`.
    pub fn merge(&mut self, other: &UsHistogram) {
        assert_eq!(self.buckets.len(), other.buckets.len(), "histograms of different limits");
        for (a, b) in self.buckets.iter_mut().zip(&other.buckets) {
            *a += b;
        }
        self.overflows += other.overflows;
        self.max_us = self.max_us.max(other.max_us);
    }

    /// The q-quantile (0 < q <= 1), µs: the rank q·n located in its bucket k
    /// and interpolated linearly within [k, k + 1), capped at the maximum; a
    /// rank among the overflows gives the limit (a lower bound). 0 when empty.
    pub fn quantile_us(&self, q: f64) -> f64 {
        let n = self.samples();
        if n == 0 {
            return 0.0;
        }
        let rank = (q.clamp(0.0, 1.0) * n as f64).max(f64::MIN_POSITIVE);
        let mut below = 0u64;
        for (k, &c) in self.buckets.iter().enumerate() {
            if c == 0 {
                continue;
            }
            if (below + c) as f64 >= rank {
                let v = k as f64 + (rank - below as f64) / c as f64;
                return v.min(self.max_us as f64);
            }
            below += c;
        }
        self.limit_us() as f64
    }

    pub fn percentiles(&self) -> Percentiles {
        Percentiles {
            p50_us: self.quantile_us(0.50),
            p90_us: self.quantile_us(0.90),
            p99_us: self.quantile_us(0.99),
            p999_us: self.quantile_us(0.999),
            max_us: self.max_us as f64,
            samples: self.samples(),
        }
    }
}

/// Latency percentiles of one run or of a case, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub samples: u64,
}

// ---------------------------------------------------------------------------
// cyclictest

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CyclictestParseError {
    #[error(
        "cyclictest output line {line}: {text:?} is not a histogram row (a bucket and one thread's count expected)"
    )]
    BadRow { line: usize, text: String },
    #[error("cyclictest output line {line}: bucket {bucket} µs is out of range: the histogram limit is {limit_us} µs")]
    BucketOutOfRange { line: usize, bucket: u64, limit_us: u64 },
    #[error("cyclictest output has no `# {field}` line")]
    Missing { field: &'static str },
    #[error("cyclictest output: `# {field}` = {value:?} is not one count (one measurement thread expected)")]
    BadNumber { field: &'static str, value: String },
    #[error("cyclictest output: `# Total` = {total} but the histogram rows sum to {sum}")]
    TotalMismatch { total: u64, sum: u64 },
}

/// One cyclictest run's histogram output (`-q -h <limit>`, one thread).
#[derive(Debug, Clone, PartialEq)]
pub struct CyclictestOutput {
    /// Per-µs buckets, the overflows added back in, max = `# Max Latencies`.
    pub histogram: UsHistogram,
    /// `# Total`: the samples below the limit (cyclictest leaves the overflows out).
    pub total: u64,
    /// `# Histogram Overflows`.
    pub overflows: u64,
    /// `# Max Latencies`, µs (also of overflowed samples).
    pub max_us: u64,
    /// `# Min Latencies`, µs.
    pub min_us: Option<u64>,
    /// `# Avg Latencies`, µs.
    pub avg_us: Option<u64>,
}

impl CyclictestOutput {
    /// Samples including the overflows.
    pub fn samples(&self) -> u64 {
        self.total + self.overflows
    }
}

/// Parses the stdout of `cyclictest -q -h <limit_us>` with one measurement thread.
pub fn parse_cyclictest(text: &str, limit_us: u64) -> Result<CyclictestOutput, CyclictestParseError> {
    let mut hist = UsHistogram::new(limit_us);
    let (mut total, mut overflows, mut max, mut min, mut avg) = (None, None, None, None, None);
    let number = |field: &'static str, value: &str| -> Result<u64, CyclictestParseError> {
        let v = value.trim();
        v.parse::<u64>().map_err(|_| CyclictestParseError::BadNumber { field, value: v.to_string() })
    };
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        if let Some(comment) = line.strip_prefix('#') {
            let comment = comment.trim();
            let Some((key, value)) = comment.split_once(':') else { continue };
            match key.trim() {
                "Total" => total = Some(number("Total", value)?),
                "Histogram Overflows" => overflows = Some(number("Histogram Overflows", value)?),
                "Max Latencies" => max = Some(number("Max Latencies", value)?),
                "Min Latencies" => min = Some(number("Min Latencies", value)?),
                "Avg Latencies" => avg = Some(number("Avg Latencies", value)?),
                _ => {}
            }
            continue;
        }
        let bad = || CyclictestParseError::BadRow { line: i + 1, text: raw.to_string() };
        let mut cols = line.split_whitespace();
        let (Some(b), Some(c), None) = (cols.next(), cols.next(), cols.next()) else { return Err(bad()) };
        let (bucket, count) = (b.parse::<u64>().map_err(|_| bad())?, c.parse::<u64>().map_err(|_| bad())?);
        if bucket >= limit_us {
            return Err(CyclictestParseError::BucketOutOfRange { line: i + 1, bucket, limit_us });
        }
        hist.buckets[bucket as usize] += count;
    }
    let total = total.ok_or(CyclictestParseError::Missing { field: "Total" })?;
    let overflows = overflows.ok_or(CyclictestParseError::Missing { field: "Histogram Overflows" })?;
    let max_us = max.ok_or(CyclictestParseError::Missing { field: "Max Latencies" })?;
    let sum = hist.in_range();
    if sum != total {
        return Err(CyclictestParseError::TotalMismatch { total, sum });
    }
    hist.overflows = overflows;
    let top = hist.buckets.iter().rposition(|&c| c > 0).map_or(0, |k| k as u64);
    hist.max_us = max_us.max(top);
    Ok(CyclictestOutput { histogram: hist, total, overflows, max_us, min_us: min, avg_us: avg })
}

/// Periods of a run of `seconds` at `rate_hz`.
pub fn expected_periods(seconds: u32, rate_hz: u32) -> u64 {
    u64::from(seconds) * u64::from(rate_hz)
}

/// cyclictest's missed periods: expected periods minus samples, at least 0.
pub fn missed_periods(expected: u64, samples: u64) -> u64 {
    expected.saturating_sub(samples)
}

/// The cyclictest executable: `explicit`, or `cyclictest` in PATH, /usr/bin or /usr/sbin.
pub fn find_cyclictest(explicit: Option<&Path>) -> anyhow::Result<PathBuf> {
    const HINT: &str = "install the Debian package rt-tests (`apt-get install rt-tests`) or pass --cyclictest PATH";
    if let Some(p) = explicit {
        if p.is_file() {
            return Ok(p.to_path_buf());
        }
        bail!("--cyclictest = {} does not exist or is not a file: {HINT}", p.display());
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    let dirs = std::env::split_paths(&path).chain([PathBuf::from("/usr/bin"), PathBuf::from("/usr/sbin")]);
    for d in dirs {
        let p = d.join("cyclictest");
        if p.is_file() {
            return Ok(p);
        }
    }
    bail!("cyclictest not found in PATH, /usr/bin or /usr/sbin: {HINT}")
}

/// The arguments of one cyclictest run.
pub fn cyclictest_args(rate_hz: u32, seconds: u32) -> Vec<String> {
    vec![
        "-m".into(),
        "-a".into(),
        MEASURED_CPU.to_string(),
        "-p".into(),
        PRIORITY.to_string(),
        // Always explicit: `-p 0` alone still gives SCHED_FIFO 2.
        "--policy=fifo".into(),
        "-i".into(),
        (1_000_000 / rate_hz).to_string(),
        "-D".into(),
        seconds.to_string(),
        "-q".into(),
        "-h".into(),
        HISTOGRAM_LIMIT_US.to_string(),
    ]
}

// ---------------------------------------------------------------------------
// Machine state

/// Per-CPU jiffies from /proc/stat: (busy, steal, total).
#[derive(Debug, Clone)]
struct CpuTimes(Vec<(u64, u64, u64)>);

fn read_cpu_times() -> anyhow::Result<CpuTimes> {
    let text = std::fs::read_to_string("/proc/stat").context("cannot read /proc/stat")?;
    let mut cpus = Vec::new();
    for line in text.lines() {
        let mut f = line.split_whitespace();
        let Some(name) = f.next() else { continue };
        if !name.starts_with("cpu") || name == "cpu" {
            continue;
        }
        // user nice system idle iowait irq softirq steal (guest time is inside user).
        let v: Vec<u64> = f.take(8).map(|x| x.parse().unwrap_or(0)).collect();
        if v.len() < 8 {
            bail!("/proc/stat line {line:?} has fewer than 8 fields");
        }
        let total: u64 = v.iter().sum();
        let idle = v[3] + v[4];
        cpus.push((total - idle, v[7], total));
    }
    Ok(CpuTimes(cpus))
}

/// The machine during one run.
#[derive(Debug, Clone, Serialize)]
pub struct MachineState {
    /// Per CPU, share of the run's jiffies not idle (steal included), %.
    pub cpu_busy_pct: Vec<f64>,
    /// Per CPU, share of the run's jiffies stolen by the hypervisor, %.
    pub cpu_steal_pct: Vec<f64>,
    /// /proc/loadavg at the end of the run: 1, 5, 15 minutes.
    pub loadavg: [f64; 3],
    /// /proc/loadavg at the end of the run, as read.
    pub loadavg_text: String,
}

fn machine_state(before: &CpuTimes, after: &CpuTimes) -> MachineState {
    let (mut busy, mut steal) = (Vec::new(), Vec::new());
    for (a, b) in before.0.iter().zip(&after.0) {
        let total = b.2.saturating_sub(a.2).max(1) as f64;
        busy.push(100.0 * b.0.saturating_sub(a.0) as f64 / total);
        steal.push(100.0 * b.1.saturating_sub(a.1) as f64 / total);
    }
    let text = std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim().to_string();
    let mut la = [0.0; 3];
    for (slot, v) in la.iter_mut().zip(text.split_whitespace()) {
        *slot = v.parse().unwrap_or(0.0);
    }
    MachineState { cpu_busy_pct: busy, cpu_steal_pct: steal, loadavg: la, loadavg_text: text }
}

/// Holds `/dev/cpu_dma_latency` at 0 µs while alive (no deep C-states), where permitted.
struct DmaLatencyHold(Option<std::fs::File>);

impl DmaLatencyHold {
    fn acquire() -> Self {
        let f = std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency").and_then(|mut f| {
            f.write_all(&0i32.to_ne_bytes())?;
            Ok(f)
        });
        match f {
            Ok(f) => Self(Some(f)),
            Err(e) => {
                tracing::warn!("cannot hold /dev/cpu_dma_latency at 0: {e}; only cyclictest's runs will");
                Self(None)
            }
        }
    }
}

// ---------------------------------------------------------------------------
// Load generator

/// Busy-spins on `cpu` at SCHED_OTHER until killed (`rtarm bench load`).
pub fn spin_load(cpu: u32) -> anyhow::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: valid sched_param; pid 0 is the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } != 0 {
        bail!("cannot set SCHED_OTHER: {}", std::io::Error::last_os_error());
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it.
    let ok = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu as usize, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    };
    if !ok {
        bail!("--cpu = {cpu}: pinning refused: {}", std::io::Error::last_os_error());
    }
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    loop {
        for _ in 0..1_000_000 {
            x = std::hint::black_box(x.rotate_left(5) ^ 0x5851_f42d_4c95_7f2d).wrapping_mul(0x2545_f491_4f6c_dd1d);
        }
        std::hint::black_box(x);
    }
}

/// A running load generator, killed on drop.
struct LoadGenerator(Child);

impl LoadGenerator {
    fn start(cpu: u32) -> anyhow::Result<Self> {
        // /proc/self/exe: the running binary even if it has been replaced on disk since (a rebuild).
        let exe = PathBuf::from("/proc/self/exe");
        let child = Command::new(&exe)
            .args(["bench", "load", "--cpu", &cpu.to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start the load generator {} bench load", exe.display()))?;
        let mut g = LoadGenerator(child);
        std::thread::sleep(Duration::from_millis(300));
        if let Some(st) = g.0.try_wait()? {
            bail!("the load generator `{} bench load --cpu {cpu}` exited at once: {st}", exe.display());
        }
        Ok(g)
    }
}

impl Drop for LoadGenerator {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

// ---------------------------------------------------------------------------
// Runs

/// HDR histogram of ns values, 3 significant digits, up to 60 s.
fn ns_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds")
}

/// p50 / p99 / p99.9 / max of an HDR histogram of ns values, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HdrSummary {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

fn hdr_summary(h: &Histogram<u64>) -> HdrSummary {
    if h.is_empty() {
        return HdrSummary { p50: 0.0, p99: 0.0, p999: 0.0, max: 0.0 };
    }
    let us = |v: u64| v as f64 / 1000.0;
    HdrSummary {
        p50: us(h.value_at_quantile(0.5)),
        p99: us(h.value_at_quantile(0.99)),
        p999: us(h.value_at_quantile(0.999)),
        max: us(h.max()),
    }
}

/// What the controller's real-time setup got (all runs of a case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct RtGranted {
    pub fifo: bool,
    pub mlock: bool,
    pub pinned: bool,
    /// SCHED_FIFO priority in effect (0: SCHED_OTHER).
    pub priority: u32,
}

struct DaemonRun {
    wake: UsHistogram,
    wake_ns: Histogram<u64>,
    compute_ns: Histogram<u64>,
    round_trip_ns: Histogram<u64>,
    missed: u64,
    deadline_misses: u64,
    rt: RtGranted,
    wall_s: f64,
    machine: MachineState,
}

struct CyclictestRun {
    out: CyclictestOutput,
    missed: u64,
    wall_s: f64,
    stderr: String,
    machine: MachineState,
}

/// Everything the runs share.
struct Bench {
    scenario: Scenario,
    daemon_bin: PathBuf,
    plant_bin: PathBuf,
    cyclictest: PathBuf,
    seconds: u32,
}

static DOMAIN: AtomicU32 = AtomicU32::new(0);

impl Bench {
    /// Run A: the controller and the plant over IPC, timer pacing, skip policy.
    fn daemon_run(&self, rate_hz: u32) -> anyhow::Result<DaemonRun> {
        let mut s = self.scenario.clone();
        s.duration_s = f64::from(self.seconds);
        s.controller.rate_hz = f64::from(rate_hz);
        s.validate().context("the benchmark's scenario")?;
        let n = DOMAIN.fetch_add(1, Ordering::SeqCst);
        let tag = format!("{}_{n}", std::process::id());
        let root =
            tempfile::Builder::new().prefix("rtarm-jitter-iox2-").tempdir().context("cannot create a temp dir")?;
        let work =
            tempfile::Builder::new().prefix("rtarm-jitter-run-").tempdir().context("cannot create a temp dir")?;
        let ipc = IpcConfig {
            instance: format!("jitter-{tag}").replace('_', "-"),
            iceoryx2_root: Some(root.path().to_path_buf()),
            iceoryx2_prefix: Some(format!("jit{tag}_")),
            iceoryx2_config: None,
        };
        let opts = IpcRunOptions {
            pacing: Pacing::Timer,
            daemon_wake: WakeStrategy::Event,
            plant_wake: WakeStrategy::Event,
            ipc: ipc.clone(),
            daemon_bin: self.daemon_bin.clone(),
            plant_bin: self.plant_bin.clone(),
            plant_cmd: None,
            work_dir: work.path().to_path_buf(),
            progress: false,
            daemon_rt: RealtimeConfig::fifo(PRIORITY, Some(MEASURED_CPU)),
            plant_rt: RealtimeConfig::fifo(PRIORITY, Some(OTHER_CPU)),
            overrun: OverrunPolicy::Skip,
        };
        let before = read_cpu_times()?;
        let result = run_ipc(&s, &opts);
        let after = read_cpu_times()?;
        let cleaned = rtarm_ipc::cleanup_domain(&ipc);
        let run = match result {
            Ok(r) => r,
            Err(e) => {
                let kept = work.keep();
                return Err(e.context(format!(
                    "controller run at {rate_hz} Hz failed; its logs are kept in {}",
                    kept.display()
                )));
            }
        };
        if let Err(e) = cleaned {
            tracing::warn!("cannot clean up the iceoryx2 domain {}: {e}", root.path().display());
        }
        let expected_ticks = s.ticks();
        let last = run.frames.last().copied().unwrap_or_default();
        let faulted = run.frames.iter().find(|f| f.fault != fault_code::NONE).map(|f| (f.fault, f.t_s));
        if run.frames.len() as u64 != expected_ticks || faulted.is_some() || !run.daemon_status.success() {
            let kept = work.keep();
            bail!(
                "controller run at {rate_hz} Hz did not complete: {} of {expected_ticks} ticks recorded, fault {:?}, \
                 rtarm-daemon {}, rtarm-plant-sim {}; see daemon.log and plant.log in {}",
                run.frames.len(),
                faulted,
                run.daemon_status,
                run.plant_status,
                kept.display()
            );
        }
        let mut r = DaemonRun {
            wake: UsHistogram::new(HISTOGRAM_LIMIT_US),
            wake_ns: ns_histogram(),
            compute_ns: ns_histogram(),
            round_trip_ns: ns_histogram(),
            missed: last.skipped_periods,
            deadline_misses: last.deadline_misses,
            rt: rt_of(&last),
            wall_s: run.wall_s,
            machine: machine_state(&before, &after),
        };
        for f in ticks(&run.frames) {
            r.wake.record_ns(f.wake_latency_ns);
            r.wake_ns.saturating_record(f.wake_latency_ns.max(1) as u64);
            r.compute_ns.saturating_record(f.compute_ns.max(1));
            r.round_trip_ns.saturating_record(f.round_trip_ns.max(1));
            let rt = rt_of(f);
            r.rt = RtGranted {
                fifo: r.rt.fifo && rt.fifo,
                mlock: r.rt.mlock && rt.mlock,
                pinned: r.rt.pinned && rt.pinned,
                priority: r.rt.priority.min(rt.priority),
            };
        }
        Ok(r)
    }

    /// Run B: cyclictest at the same rate, CPU and priority.
    fn cyclictest_run(&self, rate_hz: u32) -> anyhow::Result<CyclictestRun> {
        let args = cyclictest_args(rate_hz, self.seconds);
        let shown = format!("{} {}", self.cyclictest.display(), args.join(" "));
        let before = read_cpu_times()?;
        let started = Instant::now();
        let out = Command::new(&self.cyclictest)
            .args(&args)
            .stdin(Stdio::null())
            .output()
            .with_context(|| format!("cannot run `{shown}`"))?;
        let wall_s = started.elapsed().as_secs_f64();
        let after = read_cpu_times()?;
        let stderr = String::from_utf8_lossy(&out.stderr).trim().to_string();
        if !out.status.success() {
            bail!("`{shown}` failed ({}): {stderr}", out.status);
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let parsed = parse_cyclictest(&text, HISTOGRAM_LIMIT_US)
            .with_context(|| format!("cannot read the output of `{shown}`"))?;
        let missed = missed_periods(expected_periods(self.seconds, rate_hz), parsed.samples());
        Ok(CyclictestRun { out: parsed, missed, wall_s, stderr, machine: machine_state(&before, &after) })
    }
}

/// The control ticks of a run whose wake-up latency counts: tick 0 (its
/// deadline is the start) and stop records are left out.
fn ticks(frames: &[Telemetry]) -> impl Iterator<Item = &Telemetry> {
    frames.iter().filter(|f| f.header.seq > 0 && f.flags & telemetry_flags::SAFE_COMMAND == 0)
}

fn rt_of(f: &Telemetry) -> RtGranted {
    RtGranted {
        fifo: f.rt_flags & rt_flags::FIFO != 0,
        mlock: f.rt_flags & rt_flags::MEMORY_LOCKED != 0,
        pinned: f.rt_flags & rt_flags::PINNED != 0,
        priority: f.rt_priority,
    }
}

// ---------------------------------------------------------------------------
// Report

/// One side of a case, merged over its runs.
#[derive(Debug, Clone, Serialize)]
pub struct SideReport {
    #[serde(flatten)]
    pub latency: Percentiles,
    /// Summed over the runs.
    pub missed_periods: u64,
    /// seconds × rate × runs.
    pub expected_periods: u64,
    /// Latencies at or beyond the histogram limit (counted as samples at the limit).
    pub overflows: u64,
    /// The controller's wake-up latency without the µs truncation (HDR, 3 digits).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exact_us: Option<HdrSummary>,
}

#[derive(Debug, Clone, Serialize)]
pub struct DaemonRunReport {
    #[serde(flatten)]
    pub latency: Percentiles,
    pub missed_periods: u64,
    pub deadline_misses: u64,
    pub wall_s: f64,
    pub rt_granted: RtGranted,
    pub machine: MachineState,
}

#[derive(Debug, Clone, Serialize)]
pub struct CyclictestRunReport {
    #[serde(flatten)]
    pub latency: Percentiles,
    pub missed_periods: u64,
    pub overflows: u64,
    /// cyclictest's `# Total` (without the overflows).
    pub reported_total: u64,
    pub wall_s: f64,
    #[serde(skip_serializing_if = "String::is_empty")]
    pub stderr: String,
    pub machine: MachineState,
}

#[derive(Debug, Clone, Serialize)]
pub struct PairReport {
    /// 1-based.
    pub pair: usize,
    pub daemon: DaemonRunReport,
    pub cyclictest: CyclictestRunReport,
    pub ratio_p50: f64,
    pub ratio_p90: f64,
    pub ratio_p99: f64,
    pub ratio_p999: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct MissedBoth {
    pub daemon: u64,
    pub cyclictest: u64,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct GoalsMet {
    pub ratio_p50: bool,
    pub ratio_p90: bool,
    pub ratio_p99: bool,
    pub ratio_p999: bool,
    pub missed_periods: bool,
    pub all: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct CaseReport {
    pub rate_hz: u32,
    pub load: Load,
    pub period_us: u32,
    pub seconds_per_run: u32,
    pub daemon: SideReport,
    pub cyclictest: SideReport,
    pub pairs: Vec<PairReport>,
    /// Medians over the pairs of daemon / cyclictest.
    pub ratio_p50: f64,
    pub ratio_p90: f64,
    pub ratio_p99: f64,
    pub ratio_p999: f64,
    /// The controller's deadline misses (command later than the next deadline), summed over its runs.
    pub deadline_misses: u64,
    pub missed_periods: MissedBoth,
    /// Lockstep round trip (command published to the next state received), merged over the runs.
    pub round_trip_us: HdrSummary,
    /// State arrival to command publication, merged over the runs.
    pub compute_us: HdrSummary,
    pub rt_granted: RtGranted,
    pub goals_met: GoalsMet,
    /// The figure's file name in the output directory.
    pub plot: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct GoalCase {
    pub rate_hz: u32,
    pub load: Load,
    #[serde(flatten)]
    pub met: GoalsMet,
}

#[derive(Debug, Clone, Serialize)]
pub struct Goals {
    pub statement: &'static str,
    pub asserted: bool,
    pub ratio_p50_max: f64,
    pub ratio_p90_max: f64,
    pub ratio_p99_max: f64,
    pub ratio_p999_max: f64,
    pub missed_periods_factor_max: f64,
    pub cases: Vec<GoalCase>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    pub quick: bool,
    pub rates_hz: Vec<u32>,
    pub loads: Vec<Load>,
    pub pairs: u32,
    pub seconds: u32,
    pub scenario: String,
    pub cyclictest: String,
    pub cyclictest_args_example: String,
    pub histogram_limit_us: u64,
    pub priority: u32,
    pub measured_cpu: u32,
    pub other_cpu: u32,
    pub cpu_dma_latency_held: bool,
    pub estimator: &'static str,
}

#[derive(Debug, Clone, Serialize)]
pub struct JitterReport {
    pub benchmark: &'static str,
    pub kernel: String,
    pub cpus: usize,
    pub settings: Settings,
    pub goals: Goals,
    pub cases: Vec<CaseReport>,
    pub wall_s: f64,
}

const ESTIMATOR: &str = "latencies truncated to whole µs on both sides (cyclictest's buckets); percentiles \
interpolated linearly within a µs bucket and capped at the maximum; overflows count as samples at the \
histogram limit; daemon missed periods = skipped_periods of its last tick (overrun policy skip), cyclictest \
missed periods = seconds x rate - samples (at least 0)";

const GOAL_STATEMENT: &str = "median over pairs of daemon / cyclictest wake-up latency <= 1.05 at p50, p90 and \
p99 and <= 1.2 at p99.9; daemon missed periods <= 1.1 x cyclictest's (reported, not asserted)";

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 {
        a / b
    } else {
        f64::NAN
    }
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
    let mut pairs = Vec::with_capacity(o.pairs as usize);
    let mut d_all = UsHistogram::new(HISTOGRAM_LIMIT_US);
    let mut c_all = UsHistogram::new(HISTOGRAM_LIMIT_US);
    let (mut wake_ns, mut compute_ns, mut rtt_ns) = (ns_histogram(), ns_histogram(), ns_histogram());
    let (mut d_missed, mut c_missed, mut misses) = (0u64, 0u64, 0u64);
    let mut rt: Option<RtGranted> = None;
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
        d_all.merge(&a.wake);
        c_all.merge(&b.out.histogram);
        wake_ns.add(&a.wake_ns).context("merging histograms")?;
        compute_ns.add(&a.compute_ns).context("merging histograms")?;
        rtt_ns.add(&a.round_trip_ns).context("merging histograms")?;
        d_missed += a.missed;
        c_missed += b.missed;
        misses += a.deadline_misses;
        rt = Some(match rt {
            None => a.rt,
            Some(r) => RtGranted {
                fifo: r.fifo && a.rt.fifo,
                mlock: r.mlock && a.rt.mlock,
                pinned: r.pinned && a.rt.pinned,
                priority: r.priority.min(a.rt.priority),
            },
        });
        pairs.push(PairReport {
            pair: p,
            ratio_p50: ratio(pa.p50_us, pb.p50_us),
            ratio_p90: ratio(pa.p90_us, pb.p90_us),
            ratio_p99: ratio(pa.p99_us, pb.p99_us),
            ratio_p999: ratio(pa.p999_us, pb.p999_us),
            daemon: DaemonRunReport {
                latency: pa,
                missed_periods: a.missed,
                deadline_misses: a.deadline_misses,
                wall_s: a.wall_s,
                rt_granted: a.rt,
                machine: a.machine,
            },
            cyclictest: CyclictestRunReport {
                latency: pb,
                missed_periods: b.missed,
                overflows: b.out.overflows,
                reported_total: b.out.total,
                wall_s: b.wall_s,
                stderr: b.stderr,
                machine: b.machine,
            },
        });
    }
    let med = |f: fn(&PairReport) -> f64| median(pairs.iter().map(f).collect());
    let (r50, r90, r99, r999) =
        (med(|p| p.ratio_p50), med(|p| p.ratio_p90), med(|p| p.ratio_p99), med(|p| p.ratio_p999));
    let expected = expected_periods(o.seconds, rate) * u64::from(o.pairs);
    let met = |r: f64, goal: f64| r.is_finite() && r <= goal;
    let missed_ok = d_missed as f64 <= GOAL_MISSED_FACTOR * c_missed as f64;
    let mut goals = GoalsMet {
        ratio_p50: met(r50, GOAL_RATIO),
        ratio_p90: met(r90, GOAL_RATIO),
        ratio_p99: met(r99, GOAL_RATIO),
        ratio_p999: met(r999, GOAL_RATIO_P999),
        missed_periods: missed_ok,
        all: false,
    };
    goals.all = goals.ratio_p50 && goals.ratio_p90 && goals.ratio_p99 && goals.ratio_p999 && goals.missed_periods;
    let plot = format!("jitter_{rate}hz_{}.png", load.name());
    let title = format!(
        "Wake-up latency at {rate} Hz, {}: controller vs cyclictest ({} runs of {} s each)",
        load.name(),
        o.pairs,
        o.seconds
    );
    write_plot(&o.out.join(&plot), &title, &d_all, &c_all)
        .with_context(|| format!("cannot write {}", o.out.join(&plot).display()))?;
    Ok(CaseReport {
        rate_hz: rate,
        load,
        period_us: 1_000_000 / rate,
        seconds_per_run: o.seconds,
        daemon: SideReport {
            latency: d_all.percentiles(),
            missed_periods: d_missed,
            expected_periods: expected,
            overflows: d_all.overflows(),
            exact_us: Some(hdr_summary(&wake_ns)),
        },
        cyclictest: SideReport {
            latency: c_all.percentiles(),
            missed_periods: c_missed,
            expected_periods: expected,
            overflows: c_all.overflows(),
            exact_us: None,
        },
        pairs,
        ratio_p50: r50,
        ratio_p90: r90,
        ratio_p99: r99,
        ratio_p999: r999,
        deadline_misses: misses,
        missed_periods: MissedBoth { daemon: d_missed, cyclictest: c_missed },
        round_trip_us: hdr_summary(&rtt_ns),
        compute_us: hdr_summary(&compute_ns),
        rt_granted: rt.unwrap_or(RtGranted { fifo: false, mlock: false, pinned: false, priority: 0 }),
        goals_met: goals,
        plot,
    })
}

fn interrupted() -> anyhow::Result<()> {
    if rtarm_ipc::shutdown::requested() {
        bail!("interrupted");
    }
    Ok(())
}

/// The table of one case.
pub fn case_table(c: &CaseReport) -> String {
    let mut t = String::new();
    let rt = &c.rt_granted;
    let yes = |b: bool| if b { "yes" } else { "NO" };
    let _ = writeln!(
        t,
        "\n{} Hz, {} ({} pairs × {} s; controller SCHED_FIFO {} / mlock {} / pinned {}, priority {})",
        c.rate_hz,
        c.load.name(),
        c.pairs.len(),
        c.seconds_per_run,
        yes(rt.fifo),
        yes(rt.mlock),
        yes(rt.pinned),
        rt.priority
    );
    let _ = writeln!(
        t,
        "  wake-up latency [µs]  {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>7}",
        "p50", "p90", "p99", "p99.9", "max", "samples", "missed"
    );
    for (name, s) in [("controller", &c.daemon), ("cyclictest", &c.cyclictest)] {
        let l = &s.latency;
        let _ = writeln!(
            t,
            "  {name:<20}  {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.0} {:>9} {:>7}",
            l.p50_us, l.p90_us, l.p99_us, l.p999_us, l.max_us, l.samples, s.missed_periods
        );
    }
    let rows = c
        .pairs
        .iter()
        .map(|p| (format!("ratio, pair {}", p.pair), [p.ratio_p50, p.ratio_p90, p.ratio_p99, p.ratio_p999]));
    for (label, r) in rows.chain([("ratio, median".to_string(), [c.ratio_p50, c.ratio_p90, c.ratio_p99, c.ratio_p999])])
    {
        let _ = writeln!(t, "  {label:<20}  {:>8.3} {:>8.3} {:>8.3} {:>8.3}", r[0], r[1], r[2], r[3]);
    }
    if let Some(e) = &c.daemon.exact_us {
        let _ = writeln!(
            t,
            "  {:<20}  p50 {:.2}  p99 {:.2}  p99.9 {:.2}  max {:.1} µs",
            "controller, exact", e.p50, e.p99, e.p999, e.max
        );
    }
    for (name, h) in [("round trip", &c.round_trip_us), ("compute", &c.compute_us)] {
        let _ =
            writeln!(t, "  {name:<20}  p50 {:.2}  p99 {:.2}  p99.9 {:.2}  max {:.1} µs", h.p50, h.p99, h.p999, h.max);
    }
    let mean_busy = |side: fn(&PairReport) -> &MachineState| -> String {
        let n = c.pairs.len().max(1) as f64;
        let cpus = c.pairs.first().map_or(0, |p| side(p).cpu_busy_pct.len());
        let v: Vec<String> = (0..cpus)
            .map(|i| {
                format!(
                    "{:.0}",
                    c.pairs.iter().map(|p| side(p).cpu_busy_pct.get(i).copied().unwrap_or(0.0)).sum::<f64>() / n
                )
            })
            .collect();
        v.join("/")
    };
    let _ = writeln!(
        t,
        "  machine: CPU busy % (CPU 0/1, mean over runs) {} during the controller runs, {} during cyclictest's",
        mean_busy(|p| &p.daemon.machine),
        mean_busy(|p| &p.cyclictest.machine)
    );
    let g = &c.goals_met;
    let ok = |b: bool| if b { "met" } else { "missed" };
    let _ = writeln!(
        t,
        "  goals: p50 {}, p90 {}, p99 {}, p99.9 {}, missed periods {} ({} vs {}); deadline misses {}",
        ok(g.ratio_p50),
        ok(g.ratio_p90),
        ok(g.ratio_p99),
        ok(g.ratio_p999),
        ok(g.missed_periods),
        c.missed_periods.daemon,
        c.missed_periods.cyclictest,
        c.deadline_misses
    );
    t
}

fn goals_line(r: &JitterReport) -> String {
    let met = r.goals.cases.iter().filter(|c| c.met.all).count();
    format!("\ngoals ({GOAL_STATEMENT}): all met in {met} of {} cases", r.goals.cases.len())
}

// ---------------------------------------------------------------------------
// Figure

const FONT: &str = rtarm_scenario::plot::FONT;
const SIZE_PX: (u32, u32) = (1400, 650);
const BLUE: RGBColor = RGBColor(31, 119, 180);
const ORANGE: RGBColor = RGBColor(255, 127, 14);
const RED: RGBColor = RGBColor(200, 0, 0);

use rtarm_scenario::plot::ensure_font;

/// 1, 2, 5 × 10^n at or above `v`.
fn nice_ceiling(v: f64) -> f64 {
    let mut p = 1.0;
    loop {
        for m in [1.0, 2.0, 5.0] {
            if m * p >= v {
                return m * p;
            }
        }
        p *= 10.0;
    }
}

/// The two latency distributions side by side: log-count histograms over a
/// log latency axis, the same axes in both panels.
pub fn write_plot(path: &Path, title: &str, daemon: &UsHistogram, cyclictest: &UsHistogram) -> anyhow::Result<()> {
    ensure_font()?;
    let top = daemon.max_us().max(cyclictest.max_us()).min(daemon.limit_us());
    let x_hi = nice_ceiling(top as f64 + 1.0).max(10.0);
    let peak = daemon.buckets().iter().chain(cyclictest.buckets()).copied().max().unwrap_or(1).max(1);
    let y_hi = nice_ceiling(peak as f64 * 2.0);
    let root = BitMapBackend::new(path, SIZE_PX).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, (FONT, 24))?;
    let panels = root.split_evenly((1, 2));
    panel(&panels[0], "controller (rtarm-daemon)", daemon, BLUE, x_hi, y_hi)?;
    panel(&panels[1], "cyclictest", cyclictest, ORANGE, x_hi, y_hi)?;
    root.present()?;
    Ok(())
}

fn panel(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    name: &str,
    h: &UsHistogram,
    color: RGBColor,
    x_hi: f64,
    y_hi: f64,
) -> anyhow::Result<()> {
    let x_lo = 0.5;
    let y_lo = 0.5;
    let mut chart = ChartBuilder::on(area)
        .caption(name, (FONT, 20))
        .margin(15)
        .margin_right(35)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d((x_lo..x_hi).log_scale(), (y_lo..y_hi).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("wake-up latency [µs] (log scale; bucket k = [k, k+1) µs)")
        .y_desc("count (log scale)")
        .x_label_formatter(&|v| format!("{v}"))
        .y_label_formatter(&|v| if *v >= 1.0 { format!("{v:.0}") } else { String::new() })
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .draw()?;
    let bars = h.buckets().iter().enumerate().filter(|(_, &c)| c > 0).map(|(k, &c)| {
        // At least 1 % of the value wide, so that a lone sample far out stays visible.
        let x0 = (k as f64).max(x_lo);
        let x1 = ((k + 1) as f64).max(x0 * 1.01);
        Rectangle::new([(x0, y_lo), (x1, c as f64)], color.filled())
    });
    chart.draw_series(bars)?;
    let p = h.percentiles();
    for (v, label) in [(p.p99_us, "p99"), (p.p999_us, "p99.9")] {
        if v > x_lo && v < x_hi {
            chart.draw_series(DashedLineSeries::new([(v, y_lo), (v, y_hi)], 6, 4, RED.stroke_width(1)))?;
            chart.draw_series(std::iter::once(Text::new(
                label.to_string(),
                (v * 1.03, y_hi / 3.0),
                (FONT, 14).into_font().color(&RED),
            )))?;
        }
    }
    let mut lines = vec![
        format!("samples {}", p.samples),
        format!("p50 {:.2} µs", p.p50_us),
        format!("p90 {:.2} µs", p.p90_us),
        format!("p99 {:.2} µs", p.p99_us),
        format!("p99.9 {:.2} µs", p.p999_us),
        format!("max {:.0} µs", p.max_us),
    ];
    if h.overflows() > 0 {
        lines.push(format!("{} overflows ≥ {} µs", h.overflows(), h.limit_us()));
    }
    let (w, _) = area.dim_in_pixel();
    let style = TextStyle::from((FONT, 15).into_font()).pos(Pos::new(HPos::Right, VPos::Top));
    for (i, l) in lines.iter().enumerate() {
        area.draw(&Text::new(l.clone(), (w as i32 - 30, 50 + 20 * i as i32), style.clone()))?;
    }
    Ok(())
}
