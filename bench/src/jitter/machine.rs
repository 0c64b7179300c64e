//! The machine: its CPU times and load during a run, the hold on
//! `/dev/cpu_dma_latency`, and the load generator of the `loaded` cases.

use anyhow::{bail, Context};
use nix::sched::{sched_setaffinity, CpuSet};
use nix::unistd::Pid;
use serde::Serialize;
use std::io::Write as _;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Per-CPU jiffies from /proc/stat: (busy, steal, total).
#[derive(Debug, Clone)]
pub(super) struct CpuTimes(Vec<(u64, u64, u64)>);

pub(super) fn read_cpu_times() -> anyhow::Result<CpuTimes> {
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

pub(super) fn machine_state(before: &CpuTimes, after: &CpuTimes) -> MachineState {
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
pub(super) struct DmaLatencyHold(pub(super) Option<std::fs::File>);

impl DmaLatencyHold {
    pub(super) fn acquire() -> Self {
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

/// Busy-spins on `cpu` at SCHED_OTHER until killed (`rtarm bench load`).
pub fn spin_load(cpu: u32) -> anyhow::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // libc, not nix: nix has no sched_setscheduler.
    // SAFETY: valid sched_param; pid 0 is the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } != 0 {
        bail!("cannot set SCHED_OTHER: {}", std::io::Error::last_os_error());
    }
    let mut set = CpuSet::new();
    if let Err(e) = set.set(cpu as usize).and_then(|()| sched_setaffinity(Pid::from_raw(0), &set)) {
        bail!("--cpu = {cpu}: pinning refused: {}", std::io::Error::from(e));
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
pub(super) struct LoadGenerator(Child);

impl LoadGenerator {
    pub(super) fn start(cpu: u32) -> anyhow::Result<Self> {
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
