//! Throughput of the two-process system in `fast` pacing: the 45 s paper
//! scenario (45 001 ticks at 1 kHz) run by `run_ipc` — the real `rtarm-daemon`
//! and `rtarm-plant-sim`, both spinning (`default_wake(Fast)`), with the
//! recorder — N times, each in its own private iceoryx2 domain.
//!
//! ticks/s = frames / (stamp of the last telemetry frame − stamp of the first);
//! the stamps are the daemon's `CLOCK_MONOTONIC`, so process start-up and the
//! shutdown linger are excluded. The wall time of the whole `run_ipc` call
//! (config files, process start, run, shutdown, cleanup) is reported beside it.
//! Also the per-tick `compute_ns` and `round_trip_ns` of the telemetry.
//!
//! Goal (printed, not asserted): >= 200 000 ticks/s, i.e. the 45 s scenario in
//! under 0.25 s of loop time.
//!
//! Run: `cargo build --release --workspace`, then
//! `cargo bench -p rtarm-system-tests --bench fast_throughput` (`-- --quick` for one repetition).
//! JSON: `target/bench-results/fast_throughput.json`, or `--out FILE`.

use anyhow::{bail, ensure, Context, Result};
use hdrhistogram::Histogram;
use rtarm_ipc::Pacing;
use rtarm_scenario::ipc_run::{default_wake, locate_binaries, run_ipc, IpcRunOptions};
use rtarm_scenario::scenario::Scenario;
use rtarm_system_tests::{paper_scenario, Domain};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Goal, ticks per second of loop time (printed, not asserted).
const GOAL_TICKS_PER_S: f64 = 200_000.0;

const USAGE: &str = "\
fast_throughput: the 45 s paper scenario over IPC in fast pacing, ticks/s

  --quick       1 repetition (default 5)
  --reps N      N repetitions
  --out FILE    JSON report (default: <target>/bench-results/fast_throughput.json)
  --help        this text
Other arguments (cargo passes --bench) are ignored.";

struct Args {
    reps: usize,
    quick: bool,
    out: Option<PathBuf>,
}

fn parse_args() -> Result<Option<Args>> {
    let mut args = Args { reps: 5, quick: false, out: None };
    let mut reps = None;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--quick" => args.quick = true,
            "--out" => args.out = Some(it.next().context("--out needs a file name")?.into()),
            "--reps" => reps = Some(it.next().context("--reps needs a number")?),
            "-h" | "--help" => {
                println!("{USAGE}");
                return Ok(None);
            }
            _ => {
                if let Some(p) = a.strip_prefix("--out=") {
                    args.out = Some(p.into());
                } else if let Some(n) = a.strip_prefix("--reps=") {
                    reps = Some(n.to_string());
                } // else: `--bench`, filters and other harness flags.
            }
        }
    }
    if args.quick {
        args.reps = 1;
    }
    if let Some(n) = reps {
        args.reps =
            n.parse().ok().filter(|&n| n >= 1).with_context(|| format!("--reps = {n:?}: must be an integer >= 1"))?;
    }
    Ok(Some(args))
}

/// `<target>/bench-results/<file>`: the bench executable is `<target>/<profile>/deps/<name>-<hash>`.
fn default_out(file: &str) -> PathBuf {
    let target = std::env::current_exe()
        .ok()
        .and_then(|e| Some(e.parent()?.parent()?.parent()?.to_path_buf()))
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../target")));
    target.join("bench-results").join(file)
}

/// One repetition.
struct Rep {
    frames: u64,
    /// Last telemetry stamp − first, s.
    loop_s: f64,
    ticks_per_s: f64,
    /// The whole `run_ipc` call, s.
    wall_s: f64,
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds")
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fast_throughput: error: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn run() -> Result<()> {
    let Some(args) = parse_args()? else { return Ok(()) };
    let (daemon_bin, plant_bin) = locate_binaries().context(
        "the rtarm-daemon and rtarm-plant-sim binaries must be built first: run `cargo build --release --workspace`",
    )?;
    let scenario = paper_scenario(None);
    let ticks = scenario.ticks();
    let (daemon_wake, plant_wake) = default_wake(Pacing::Fast);
    println!(
        "fast_throughput: scenario {} ({} s, {ticks} ticks), wake daemon {daemon_wake:?} / plant {plant_wake:?}, {} CPUs, {} repetitions",
        scenario.name,
        scenario.duration_s,
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        args.reps,
    );
    let (mut compute, mut round_trip) = (histogram(), histogram());
    let mut reps = Vec::with_capacity(args.reps);
    println!("{:>4} {:>7} {:>9} {:>11} {:>8}", "rep", "frames", "loop s", "ticks/s", "wall s");
    for i in 0..args.reps {
        let d = Domain::new("fast_throughput");
        let opts = IpcRunOptions {
            pacing: Pacing::Fast,
            daemon_wake,
            plant_wake,
            ipc: d.ipc(),
            daemon_bin: daemon_bin.clone(),
            plant_bin: plant_bin.clone(),
            plant_cmd: None,
            work_dir: d.work.path().to_path_buf(),
            progress: false,
            daemon_rt: Default::default(),
            plant_rt: Default::default(),
            overrun: Default::default(),
        };
        let started = Instant::now();
        let run = run_ipc(&scenario, &opts).with_context(|| format!("repetition {}", i + 1))?;
        let wall_s = started.elapsed().as_secs_f64();
        ensure!(run.daemon_status.success(), "repetition {}: rtarm-daemon exited with {}", i + 1, run.daemon_status);
        ensure!(run.plant_status.success(), "repetition {}: rtarm-plant-sim exited with {}", i + 1, run.plant_status);
        ensure!(run.telemetry_gaps == 0, "repetition {}: {} telemetry frames lost", i + 1, run.telemetry_gaps);
        ensure!(
            run.frames.len() as u64 == ticks,
            "repetition {}: {} telemetry frames, expected {ticks}",
            i + 1,
            run.frames.len()
        );
        let (first, last) = (run.frames[0].header.stamp_ns, run.frames[run.frames.len() - 1].header.stamp_ns);
        let loop_s = last.saturating_sub(first) as f64 / 1e9;
        let frames = run.frames.len() as u64;
        let rep = Rep { frames, loop_s, ticks_per_s: frames as f64 / loop_s, wall_s };
        for (k, f) in run.frames.iter().enumerate() {
            compute.saturating_record(f.compute_ns);
            // round_trip_ns is that of the previous tick; tick 0 has none.
            if k > 0 {
                round_trip.saturating_record(f.round_trip_ns);
            }
        }
        println!("{:>4} {:>7} {:>9.4} {:>11.0} {:>8.3}", i + 1, rep.frames, rep.loop_s, rep.ticks_per_s, rep.wall_s);
        reps.push(rep);
        drop(run);
        let residue = d.residue();
        if !residue.is_empty() {
            bail!("repetition {}: iceoryx2 residue after the run: {residue:?}", i + 1);
        }
    }

    let tps = Stats::of(reps.iter().map(|r| r.ticks_per_s));
    let loop_s = Stats::of(reps.iter().map(|r| r.loop_s));
    let wall = Stats::of(reps.iter().map(|r| r.wall_s));
    println!();
    println!("{:<16} {:>11} {:>11} {:>11}", "over repetitions", "p50", "min", "max");
    println!("{:<16} {:>11.0} {:>11.0} {:>11.0}", "ticks/s", tps.p50, tps.min, tps.max);
    println!("{:<16} {:>11.4} {:>11.4} {:>11.4}", "loop s", loop_s.p50, loop_s.min, loop_s.max);
    println!("{:<16} {:>11.3} {:>11.3} {:>11.3}", "wall s", wall.p50, wall.min, wall.max);
    println!();
    println!("{:<16} {:>9} {:>8} {:>8} {:>8} {:>9}", "per tick, us", "samples", "p50", "p99", "p99.9", "max");
    for (name, h) in [("compute_ns", &compute), ("round_trip_ns", &round_trip)] {
        println!(
            "{:<16} {:>9} {:>8.2} {:>8.2} {:>8.2} {:>9.2}",
            name,
            h.len(),
            us(h.value_at_quantile(0.5)),
            us(h.value_at_quantile(0.99)),
            us(h.value_at_quantile(0.999)),
            us(h.max())
        );
    }
    let met = tps.p50 >= GOAL_TICKS_PER_S;
    println!(
        "goal: >= {GOAL_TICKS_PER_S:.0} ticks/s (45 s scenario in < {:.3} s): {} (p50 = {:.0} ticks/s, {:.4} s)",
        ticks as f64 / GOAL_TICKS_PER_S,
        if met { "met" } else { "NOT met" },
        tps.p50,
        loop_s.p50
    );

    let out = args.out.clone().unwrap_or_else(|| default_out("fast_throughput.json"));
    write_json(&out, &scenario, &args, &reps, [tps, loop_s, wall], &compute, &round_trip, met)?;
    println!("JSON: {}", out.display());
    Ok(())
}

#[derive(Debug, Clone, Copy)]
struct Stats {
    p50: f64,
    min: f64,
    max: f64,
}

impl Stats {
    fn of(values: impl Iterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let p50 = if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) };
        Self { p50, min: v[0], max: v[n - 1] }
    }

    fn json(&self) -> serde_json::Value {
        serde_json::json!({ "p50": self.p50, "min": self.min, "max": self.max })
    }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

fn percentiles(h: &Histogram<u64>) -> serde_json::Value {
    serde_json::json!({
        "samples": h.len(),
        "p50_us": us(h.value_at_quantile(0.5)),
        "p99_us": us(h.value_at_quantile(0.99)),
        "p999_us": us(h.value_at_quantile(0.999)),
        "max_us": us(h.max()),
        "mean_us": h.mean() / 1e3,
    })
}

#[allow(clippy::too_many_arguments)]
fn write_json(
    out: &Path,
    scenario: &Scenario,
    args: &Args,
    reps: &[Rep],
    [tps, loop_s, wall]: [Stats; 3],
    compute: &Histogram<u64>,
    round_trip: &Histogram<u64>,
    met: bool,
) -> Result<()> {
    let per_rep: Vec<serde_json::Value> = reps
        .iter()
        .map(|r| serde_json::json!({ "frames": r.frames, "loop_s": r.loop_s, "ticks_per_s": r.ticks_per_s, "wall_s": r.wall_s }))
        .collect();
    let doc = serde_json::json!({
        "bench": "fast_throughput",
        "quick": args.quick,
        "scenario": scenario.name,
        "duration_s": scenario.duration_s,
        "ticks": scenario.ticks(),
        "cpus": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "repetitions": per_rep,
        "ticks_per_s": tps.json(),
        "loop_s": loop_s.json(),
        "wall_s": wall.json(),
        "compute_ns": percentiles(compute),
        "round_trip_ns": percentiles(round_trip),
        "goal": { "ticks_per_s_min": GOAL_TICKS_PER_S, "met": met },
    });
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    std::fs::write(out, serde_json::to_string_pretty(&doc)? + "\n")
        .with_context(|| format!("cannot write {}", out.display()))
}
