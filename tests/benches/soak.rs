//! Soak benchmark (on demand, not in CI): a long timer-mode run of the real
//! `rtarm-daemon` and `rtarm-plant-sim` with the resident memory (VmRSS) of
//! both sampled at a fixed interval; reports whether it stays flat.
//!
//! cargo build --release --locked
//! cargo bench -p rtarm-system-tests --bench soak -- [--minutes 60] [--sample-s 60] [--quick] [--out FILE]
//!
//! `--quick`: 30 s, sampled every 5 s. The scenario is the paper's controller
//! on the paper plant at 1 kHz without a tick limit; its desired path leaves
//! the workspace after about 49 s, so the soak uses k_s = 2 with the path
//! speeds scaled down (the loop's work per tick is the same).

use anyhow::{bail, Context, Result};
use rtarm_ipc::{clock, open_node, Inbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_protocol::{Instance, Telemetry};
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain};
use std::time::{Duration, Instant};

fn rss_kib(pid: u32) -> Result<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).with_context(|| format!("process {pid} is gone"))?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).context("no VmRSS line")?;
    Ok(line.split_whitespace().nth(1).context("malformed VmRSS")?.parse()?)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let get = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).cloned();
    let quick = args.iter().any(|a| a == "--quick");
    let minutes: f64 = get("--minutes").map(|v| v.parse()).transpose()?.unwrap_or(if quick { 0.5 } else { 60.0 });
    let sample_s: f64 = get("--sample-s").map(|v| v.parse()).transpose()?.unwrap_or(if quick { 5.0 } else { 60.0 });
    let out = get("--out").unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../target/bench-results/soak.json").to_string());

    let d = Domain::new("soak");
    let o = ipc_options(&d, Pacing::Timer);
    let mut s = paper_scenario(None);
    s.controller.trajectory.speed_m_s = [0.001, 0.001];
    let mut dc = daemon_config(&s, &o);
    dc.run.ticks = None;
    let mut pc = plant_config(&s, &o);
    pc.run.ticks = None;
    let inst = Instance::new(&d.instance)?;
    let node = open_node(&d.ipc(), "soak-recorder")?;
    let tel = Inbox::<Telemetry>::open(&node, &inst.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Event, 0)?;
    let mut plant = spawn(&d, &o.plant_bin, "plant", &pc);
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon", &dc);
    let started = Instant::now();
    let total = Duration::from_secs_f64(minutes * 60.0);
    let mut samples: Vec<(f64, u64, u64, u64, u64, u64)> = Vec::new();
    let (mut ticks, mut last) = (0u64, Telemetry::default());
    let mut next_sample = Duration::ZERO;
    println!("soak: {minutes} min, RSS sampled every {sample_s} s (daemon pid {}, plant pid {})", daemon.child.id(), plant.child.id());
    println!("{:>8} {:>10} {:>14} {:>14} {:>10} {:>10}", "t s", "ticks", "daemon RSS KiB", "plant RSS KiB", "misses", "faults");
    while started.elapsed() < total {
        if let Received::Message(m) = tel.recv_until(clock::now_ns() + 50_000_000, None)? {
            ticks += 1;
            last = m;
        }
        while let Some(m) = tel.try_recv()? {
            ticks += 1;
            last = m;
        }
        if started.elapsed() >= next_sample {
            let (dr, pr) = (rss_kib(daemon.child.id())?, rss_kib(plant.child.id())?);
            let t = started.elapsed().as_secs_f64();
            println!("{t:>8.0} {ticks:>10} {dr:>14} {pr:>14} {:>10} {:>10}", last.deadline_misses, last.fault_count);
            samples.push((t, ticks, dr, pr, last.deadline_misses, u64::from(last.fault_count)));
            next_sample += Duration::from_secs_f64(sample_s);
        }
    }
    daemon.signal(15);
    let ds = daemon.wait(Duration::from_secs(10));
    let ps = plant.wait(Duration::from_secs(10));
    drop((tel, node, daemon, plant));
    rtarm_ipc::cleanup_domain(&d.ipc())?;
    if !(ds.success() && ps.success()) {
        bail!("daemon {ds}, plant {ps}");
    }
    // Flatness: growth from the second sample (after start-up) to the last.
    let base = samples.get(1).or(samples.first()).context("no samples")?;
    let end = samples.last().context("no samples")?;
    let (dg, pg) = (end.2 as i64 - base.2 as i64, end.3 as i64 - base.3 as i64);
    println!("RSS growth from t = {:.0} s to t = {:.0} s: daemon {dg:+} KiB, plant {pg:+} KiB; {} ticks, {} deadline misses", base.0, end.0, end.1, end.4);
    let json = serde_json::json!({
        "minutes": minutes, "sample_s": sample_s, "ticks": end.1, "deadline_misses": end.4, "faults": end.5,
        "daemon_rss_growth_kib": dg, "plant_rss_growth_kib": pg,
        "samples": samples.iter().map(|s| serde_json::json!({"t_s": s.0, "ticks": s.1, "daemon_rss_kib": s.2, "plant_rss_kib": s.3, "deadline_misses": s.4})).collect::<Vec<_>>(),
    });
    if let Some(dir) = std::path::Path::new(&out).parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&out, serde_json::to_string_pretty(&json)?)?;
    println!("JSON: {out}");
    Ok(())
}
