//! The status stream: once a second, what the controller's telemetry of the last second says
//! about its health — ticks, gaps, deadline misses, faults, the real-time setup it got and
//! the latency percentiles. Computed by the bridge from the telemetry it receives, so the
//! controller does no extra work for it.

use hdrhistogram::Histogram;
use rtarm_protocol::{telemetry_flags, Fault, Telemetry, PROTOCOL_VERSION};
use serde::Serialize;

/// Percentiles of one latency over the window, ns (`None` without samples): p50 and p99 to
/// three significant digits (hdrhistogram), the maximum exact.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50: u64,
    pub p99: u64,
    pub max: u64,
}

/// The real-time setup the controller reports (`Telemetry::rt_flags`, `rt_priority`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RtGrants {
    pub sched_fifo: bool,
    pub memory_locked: bool,
    pub pinned: bool,
    pub stack_prefaulted: bool,
    pub priority: u32,
}

/// One message of `<k>/status` (JSON).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    pub instance: String,
    pub protocol_version: u32,
    /// `true` while the bridge is subscribed to a controller's telemetry (between runs: false).
    pub subscribed: bool,
    /// Telemetry messages received in this window (about one second).
    pub messages: u64,
    /// Messages missing in this window (sequence-number jumps: the bridge fell behind).
    pub gaps: u64,
    /// From the latest message: the controller's tick count and time.
    pub seq: Option<u64>,
    pub t_s: Option<f64>,
    /// From the latest message: cumulative counts since the controller started.
    pub deadline_misses: Option<u64>,
    pub skipped_periods: Option<u64>,
    pub fault_count: Option<u32>,
    pub resyncs: Option<u32>,
    pub param_revision: Option<u32>,
    /// Faults seen in this window, by name ("plant timeout"), in order, without repeats.
    pub faults: Vec<String>,
    /// The latest message was the controller's last (FINAL) or it holds the arm (HOLDING).
    pub final_message: bool,
    pub holding: bool,
    pub rt: Option<RtGrants>,
    /// Over this window: wake-up latency (timer pacing; 0 otherwise), compute time (state
    /// in to command out) and the lockstep round trip.
    pub wake_latency_ns: Option<Percentiles>,
    pub compute_ns: Option<Percentiles>,
    pub round_trip_ns: Option<Percentiles>,
    /// Ticks of the window with the projection of Remark 4 active.
    pub projection_ticks: u64,
}

/// Accumulates one window.
pub struct Window {
    instance: String,
    messages: u64,
    gaps: u64,
    last: Option<Telemetry>,
    faults: Vec<String>,
    projection_ticks: u64,
    wake: Latency,
    compute: Latency,
    round_trip: Latency,
}

/// One latency's histogram and its exact maximum.
struct Latency {
    h: Histogram<u64>,
    max: u64,
}

impl Latency {
    fn new() -> Self {
        // 1 ns .. 100 s at 3 significant digits; a larger value counts as 100 s in the
        // percentiles (the maximum stays exact).
        Self { h: Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid bounds"), max: 0 }
    }
    fn record(&mut self, v: u64) {
        self.h.saturating_record(v);
        self.max = self.max.max(v);
    }
    fn percentiles(&self) -> Option<Percentiles> {
        (!self.h.is_empty()).then(|| Percentiles { p50: self.h.value_at_quantile(0.5), p99: self.h.value_at_quantile(0.99), max: self.max })
    }
    fn reset(&mut self) {
        self.h.reset();
        self.max = 0;
    }
}

impl Window {
    pub fn new(instance: &str) -> Self {
        Self {
            instance: instance.to_string(),
            messages: 0,
            gaps: 0,
            last: None,
            faults: Vec::new(),
            projection_ticks: 0,
            wake: Latency::new(),
            compute: Latency::new(),
            round_trip: Latency::new(),
        }
    }

    /// One received message, after `gap` missing ones.
    pub fn add(&mut self, m: &Telemetry, gap: u64) {
        self.messages += 1;
        self.gaps += gap;
        if m.fault != 0 {
            let name = Fault::from_code(m.fault).map_or_else(|| format!("unknown fault code {}", m.fault), |f| f.name().to_string());
            if !self.faults.contains(&name) {
                self.faults.push(name);
            }
        }
        if m.flags & telemetry_flags::PROJECTION_ACTIVE != 0 {
            self.projection_ticks += 1;
        }
        // A latency of 0 means "not measured" (no timer pacing, the first tick's round trip).
        if m.wake_latency_ns > 0 {
            self.wake.record(m.wake_latency_ns as u64);
        }
        if m.compute_ns > 0 {
            self.compute.record(m.compute_ns);
        }
        if m.round_trip_ns > 0 {
            self.round_trip.record(m.round_trip_ns);
        }
        self.last = Some(*m);
    }

    /// The window's status; starts the next window (the latest message is kept, so an idle
    /// window still reports the controller's last known counts).
    pub fn take(&mut self, subscribed: bool) -> Status {
        let l = self.last.as_ref();
        let s = Status {
            instance: self.instance.clone(),
            protocol_version: PROTOCOL_VERSION,
            subscribed,
            messages: self.messages,
            gaps: self.gaps,
            seq: l.map(|m| m.header.seq),
            t_s: l.map(|m| m.t_s),
            deadline_misses: l.map(|m| m.deadline_misses),
            skipped_periods: l.map(|m| m.skipped_periods),
            fault_count: l.map(|m| m.fault_count),
            resyncs: l.map(|m| m.resyncs),
            param_revision: l.map(|m| m.param_revision),
            faults: std::mem::take(&mut self.faults),
            final_message: l.is_some_and(|m| m.flags & telemetry_flags::FINAL != 0),
            holding: l.is_some_and(|m| m.flags & telemetry_flags::HOLDING != 0),
            rt: l.map(|m| RtGrants {
                sched_fifo: m.rt_flags & 1 != 0,
                memory_locked: m.rt_flags & 2 != 0,
                pinned: m.rt_flags & 4 != 0,
                stack_prefaulted: m.rt_flags & 8 != 0,
                priority: m.rt_priority,
            }),
            wake_latency_ns: self.wake.percentiles(),
            compute_ns: self.compute.percentiles(),
            round_trip_ns: self.round_trip.percentiles(),
            projection_ticks: self.projection_ticks,
        };
        self.messages = 0;
        self.gaps = 0;
        self.projection_ticks = 0;
        self.wake.reset();
        self.compute.reset();
        self.round_trip.reset();
        s
    }
}

/// The status of one second of an instance's telemetry, watched from here (`rtarm status`
/// without `--remote`): a subscriber of its own for that second, left at once at a FINAL message
/// (the controller waits for its telemetry subscribers before it exits).
pub fn local_status(ipc: &rtarm_ipc::IpcConfig, instance: &rtarm_protocol::Instance) -> anyhow::Result<Status> {
    use rtarm_ipc::{Inbox, PubSubSettings, WakeStrategy};
    let node = rtarm_ipc::open_node(ipc, "rtarm-status")?;
    let inbox = Inbox::<Telemetry>::open(&node, &instance.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Spin, 0)?;
    let mut w = Window::new(instance.as_str());
    let end = std::time::Instant::now() + std::time::Duration::from_secs(1);
    let mut next: Option<u64> = None;
    while std::time::Instant::now() < end {
        match inbox.try_recv()? {
            Some(m) => {
                let gap = next.map_or(0, |n| m.header.seq.saturating_sub(n));
                next = Some(m.header.seq + 1);
                w.add(&m, gap);
                if m.flags & telemetry_flags::FINAL != 0 {
                    break;
                }
            }
            None => std::thread::sleep(std::time::Duration::from_millis(1)),
        }
    }
    Ok(w.take(true))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_counts_percentiles_and_faults_and_then_starts_again() {
        let mut w = Window::new("arm");
        for k in 0..100u64 {
            let mut m = Telemetry::default();
            m.header.seq = k;
            m.compute_ns = 1000 + k; // 1000 .. 1099
            m.wake_latency_ns = 0; // not timer-paced
            m.round_trip_ns = if k == 0 { 0 } else { 5000 };
            m.rt_flags = 1 | 4;
            m.rt_priority = 80;
            if k == 50 || k == 60 {
                m.fault = Fault::PeerTimeout.code();
            }
            m.flags = if k % 4 == 0 { telemetry_flags::PROJECTION_ACTIVE } else { 0 };
            w.add(&m, if k == 10 { 3 } else { 0 });
        }
        let s = w.take(true);
        assert_eq!((s.messages, s.gaps, s.seq, s.projection_ticks), (100, 3, Some(99), 25));
        assert_eq!(s.faults, vec!["plant timeout".to_string()]);
        let c = s.compute_ns.unwrap();
        assert_eq!((c.p50, c.max), (1049, 1099));
        assert!(c.p99 >= 1098 && c.p99 <= 1099, "{c:?}");
        assert_eq!(s.wake_latency_ns, None);
        assert_eq!(s.round_trip_ns.unwrap().max, 5000);
        assert_eq!(s.rt.unwrap(), RtGrants { sched_fifo: true, memory_locked: false, pinned: true, stack_prefaulted: false, priority: 80 });
        let idle = w.take(false);
        assert_eq!((idle.messages, idle.gaps, idle.seq, idle.subscribed), (0, 0, Some(99), false));
        assert!(idle.faults.is_empty() && idle.compute_ns.is_none());
    }
}
