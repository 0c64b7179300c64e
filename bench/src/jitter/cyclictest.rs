//! cyclictest: finding it, its arguments, running it (run B of a pair) and
//! parsing its histogram output.

use super::histogram::UsHistogram;
use super::machine::{machine_state, read_cpu_times, MachineState};
use super::{Bench, HISTOGRAM_LIMIT_US, MEASURED_CPU, PRIORITY};
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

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

/// Run B of a pair.
pub(super) struct CyclictestRun {
    pub(super) out: CyclictestOutput,
    pub(super) missed: u64,
    pub(super) wall_s: f64,
    pub(super) stderr: String,
    pub(super) machine: MachineState,
}

impl Bench {
    /// Run B: cyclictest at the same rate, CPU and priority.
    pub(super) fn cyclictest_run(&self, rate_hz: u32) -> anyhow::Result<CyclictestRun> {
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
