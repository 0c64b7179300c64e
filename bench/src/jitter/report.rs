//! The JSON report (`jitter.json`): the cases, their pairs and sides, the
//! goals and the settings; a case's runs merged into its report; the table
//! printed per case.

use super::controller::DaemonRun;
use super::cyclictest::CyclictestRun;
use super::histogram::{hdr_summary, ns_histogram, HdrSummary, Percentiles, UsHistogram};
use super::machine::MachineState;
use super::{
    expected_periods, JitterOptions, Load, GOAL_MISSED_FACTOR, GOAL_RATIO, GOAL_RATIO_P999, HISTOGRAM_LIMIT_US,
};
use anyhow::Context;
use hdrhistogram::Histogram;
use serde::Serialize;
use std::fmt::Write as _;

/// What the controller's real-time setup got (all runs of a case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct RtGranted {
    pub fifo: bool,
    pub mlock: bool,
    pub pinned: bool,
    /// SCHED_FIFO priority in effect (0: SCHED_OTHER).
    pub priority: u32,
}

impl RtGranted {
    /// What both setups got: each step granted to both, the lower priority.
    pub(super) fn and(self, other: RtGranted) -> RtGranted {
        RtGranted {
            fifo: self.fifo && other.fifo,
            mlock: self.mlock && other.mlock,
            pinned: self.pinned && other.pinned,
            priority: self.priority.min(other.priority),
        }
    }
}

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

pub(super) const ESTIMATOR: &str = "latencies truncated to whole µs on both sides (cyclictest's buckets); percentiles \
interpolated linearly within a µs bucket and capped at the maximum; overflows count as samples at the \
histogram limit; daemon missed periods = skipped_periods of its last tick (overrun policy skip), cyclictest \
missed periods = seconds x rate - samples (at least 0)";

pub(super) const GOAL_STATEMENT: &str = "median over pairs of daemon / cyclictest wake-up latency <= 1.05 at p50, p90 and \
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

/// A case's runs, merged pair by pair.
pub(super) struct CaseTotals {
    /// The controller's wake-up latencies over every run.
    pub(super) daemon: UsHistogram,
    /// cyclictest's latencies over every run.
    pub(super) cyclictest: UsHistogram,
    wake_ns: Histogram<u64>,
    compute_ns: Histogram<u64>,
    round_trip_ns: Histogram<u64>,
    daemon_missed: u64,
    cyclictest_missed: u64,
    deadline_misses: u64,
    rt: Option<RtGranted>,
    pairs: Vec<PairReport>,
}

impl CaseTotals {
    pub(super) fn new(pairs: usize) -> Self {
        Self {
            daemon: UsHistogram::new(HISTOGRAM_LIMIT_US),
            cyclictest: UsHistogram::new(HISTOGRAM_LIMIT_US),
            wake_ns: ns_histogram(),
            compute_ns: ns_histogram(),
            round_trip_ns: ns_histogram(),
            daemon_missed: 0,
            cyclictest_missed: 0,
            deadline_misses: 0,
            rt: None,
            pairs: Vec::with_capacity(pairs),
        }
    }

    /// Adds pair `p` (1-based): run A and run B, each with its percentiles.
    pub(super) fn add(
        &mut self,
        p: usize,
        (a, pa): (DaemonRun, Percentiles),
        (b, pb): (CyclictestRun, Percentiles),
    ) -> anyhow::Result<()> {
        self.daemon.merge(&a.wake);
        self.cyclictest.merge(&b.out.histogram);
        self.wake_ns.add(&a.wake_ns).context("merging histograms")?;
        self.compute_ns.add(&a.compute_ns).context("merging histograms")?;
        self.round_trip_ns.add(&a.round_trip_ns).context("merging histograms")?;
        self.daemon_missed += a.missed;
        self.cyclictest_missed += b.missed;
        self.deadline_misses += a.deadline_misses;
        self.rt = Some(match self.rt {
            None => a.rt,
            Some(r) => r.and(a.rt),
        });
        self.pairs.push(PairReport {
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
        Ok(())
    }

    /// The case's report: the medians of the pair ratios and the goals; `plot`
    /// is the figure's file name.
    pub(super) fn into_report(self, o: &JitterOptions, rate: u32, load: Load, plot: String) -> CaseReport {
        let pairs = self.pairs;
        let med = |f: fn(&PairReport) -> f64| median(pairs.iter().map(f).collect());
        let (r50, r90, r99, r999) =
            (med(|p| p.ratio_p50), med(|p| p.ratio_p90), med(|p| p.ratio_p99), med(|p| p.ratio_p999));
        let expected = expected_periods(o.seconds, rate) * u64::from(o.pairs);
        let (d_missed, c_missed) = (self.daemon_missed, self.cyclictest_missed);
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
        CaseReport {
            rate_hz: rate,
            load,
            period_us: 1_000_000 / rate,
            seconds_per_run: o.seconds,
            daemon: SideReport {
                latency: self.daemon.percentiles(),
                missed_periods: d_missed,
                expected_periods: expected,
                overflows: self.daemon.overflows(),
                exact_us: Some(hdr_summary(&self.wake_ns)),
            },
            cyclictest: SideReport {
                latency: self.cyclictest.percentiles(),
                missed_periods: c_missed,
                expected_periods: expected,
                overflows: self.cyclictest.overflows(),
                exact_us: None,
            },
            pairs,
            ratio_p50: r50,
            ratio_p90: r90,
            ratio_p99: r99,
            ratio_p999: r999,
            deadline_misses: self.deadline_misses,
            missed_periods: MissedBoth { daemon: d_missed, cyclictest: c_missed },
            round_trip_us: hdr_summary(&self.round_trip_ns),
            compute_us: hdr_summary(&self.compute_ns),
            rt_granted: self.rt.unwrap_or(RtGranted { fifo: false, mlock: false, pinned: false, priority: 0 }),
            goals_met: goals,
            plot,
        }
    }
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

pub(super) fn goals_line(r: &JitterReport) -> String {
    let met = r.goals.cases.iter().filter(|c| c.met.all).count();
    format!("\ngoals ({GOAL_STATEMENT}): all met in {met} of {} cases", r.goals.cases.len())
}
