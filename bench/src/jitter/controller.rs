//! Run A of a pair: `rtarm-daemon` and `rtarm-plant-sim` over IPC in a
//! private domain, timer pacing, overrun policy skip; the wake-up latency,
//! compute time and round trip of its ticks.

use super::histogram::{ns_histogram, UsHistogram};
use super::machine::{machine_state, read_cpu_times, MachineState};
use super::report::RtGranted;
use super::{Bench, HISTOGRAM_LIMIT_US, MEASURED_CPU, OTHER_CPU, PRIORITY};
use anyhow::{bail, Context};
use hdrhistogram::Histogram;
use rtarm_ipc::rt::rt_flags;
use rtarm_ipc::{IpcConfig, OverrunPolicy, Pacing, RealtimeConfig, WakeStrategy};
use rtarm_protocol::{fault_code, telemetry_flags, Telemetry};
use rtarm_scenario::ipc_run::{run_ipc, IpcRunOptions};
use std::sync::atomic::{AtomicU32, Ordering};

/// Run A of a pair.
pub(super) struct DaemonRun {
    pub(super) wake: UsHistogram,
    pub(super) wake_ns: Histogram<u64>,
    pub(super) compute_ns: Histogram<u64>,
    pub(super) round_trip_ns: Histogram<u64>,
    pub(super) missed: u64,
    pub(super) deadline_misses: u64,
    pub(super) rt: RtGranted,
    pub(super) wall_s: f64,
    pub(super) machine: MachineState,
}

static DOMAIN: AtomicU32 = AtomicU32::new(0);

impl Bench {
    /// Run A: the controller and the plant over IPC, timer pacing, skip policy.
    pub(super) fn daemon_run(&self, rate_hz: u32) -> anyhow::Result<DaemonRun> {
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
            r.rt = r.rt.and(rt_of(f));
        }
        Ok(r)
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
