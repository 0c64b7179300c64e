//! Once-a-second statistics of the control loop without logging, locking or
//! allocating in the loop: the loop records into a [`Window`] of pre-sized HDR
//! histograms and, once a second, swaps it with an empty one handed back by the
//! reporter thread, which formats the line.

use hdrhistogram::Histogram;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};

/// Largest recorded value: 10 s in ns (larger values saturate).
const MAX_NS: u64 = 10_000_000_000;

/// One second of loop statistics.
#[derive(Debug, Clone)]
pub struct Window {
    pub ticks: u64,
    pub deadline_misses: u64,
    pub total_ticks: u64,
    pub total_misses: u64,
    /// Wake-up latency (actual - scheduled) of timer-paced ticks, ns.
    pub wake_ns: Histogram<u64>,
    /// State received to command published, ns.
    pub compute_ns: Histogram<u64>,
    /// Command published to next state published by the plant, ns.
    pub round_trip_ns: Histogram<u64>,
    /// The last re-sync of this window, logged by the reporter thread (a log
    /// line in the loop would allocate in the re-sync tick).
    pub resync: Option<ResyncEvent>,
}

/// A re-sync, as the reporter thread logs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResyncEvent {
    pub session: u32,
    pub seq: u64,
    pub t_s: f64,
    pub resyncs: u32,
    /// Resumed: the transition's length, s.
    pub transition_s: Option<f64>,
    /// Refused: why (the arm is held).
    pub refused: Option<rtarm_control::ResyncRefusal>,
    /// Already holding the arm from an earlier refusal.
    pub holding: bool,
}

impl Window {
    pub fn new() -> Self {
        let h = || Histogram::new_with_bounds(1, MAX_NS, 3).expect("static histogram bounds are valid");
        Self { ticks: 0, deadline_misses: 0, total_ticks: 0, total_misses: 0, wake_ns: h(), compute_ns: h(), round_trip_ns: h(), resync: None }
    }

    fn clear(&mut self) {
        self.ticks = 0;
        self.deadline_misses = 0;
        self.wake_ns.reset();
        self.compute_ns.reset();
        self.round_trip_ns.reset();
        self.resync = None;
    }

    /// Records one tick. Allocation-free: the histograms are sized at creation.
    #[inline]
    pub fn record(&mut self, wake_ns: Option<u64>, compute_ns: u64, round_trip_ns: Option<u64>, missed: bool) {
        self.ticks += 1;
        self.total_ticks += 1;
        if missed {
            self.deadline_misses += 1;
            self.total_misses += 1;
        }
        if let Some(w) = wake_ns {
            self.wake_ns.saturating_record(w.max(1));
        }
        self.compute_ns.saturating_record(compute_ns.max(1));
        if let Some(r) = round_trip_ns {
            self.round_trip_ns.saturating_record(r.max(1));
        }
    }
}

impl Default for Window {
    fn default() -> Self {
        Self::new()
    }
}

/// The loop's end of the reporter.
pub struct Reporter {
    to_thread: SyncSender<Window>,
    from_thread: Receiver<Window>,
    thread: Option<std::thread::JoinHandle<()>>,
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn log_resync(e: &ResyncEvent) {
    let ResyncEvent { session, seq, t_s, resyncs, .. } = *e;
    match (e.refused, e.transition_s) {
        (Some(r), _) => tracing::error!(session, seq, t_s, resyncs, "re-sync refused, holding the arm: {r}"),
        _ if e.holding => tracing::warn!(session, seq, t_s, resyncs, "re-synchronised; still holding the arm"),
        (None, Some(transition_s)) => {
            tracing::info!(session, seq, t_s, resyncs, transition_s, "re-synchronised with the plant: resuming the path")
        }
        (None, None) => tracing::info!(session, seq, t_s, resyncs, "re-synchronised with the plant"),
    }
}

fn line(w: &Window) {
    if let Some(e) = &w.resync {
        log_resync(e);
    }
    let q = |h: &Histogram<u64>, p: f64| if h.is_empty() { 0.0 } else { us(h.value_at_quantile(p)) };
    tracing::info!(
        target: "rtarm::stats",
        ticks = w.ticks,
        total = w.total_ticks,
        misses = w.deadline_misses,
        total_misses = w.total_misses,
        wake_p50_us = q(&w.wake_ns, 0.5),
        wake_p99_us = q(&w.wake_ns, 0.99),
        wake_max_us = if w.wake_ns.is_empty() { 0.0 } else { us(w.wake_ns.max()) },
        compute_p50_us = q(&w.compute_ns, 0.5),
        compute_p99_us = q(&w.compute_ns, 0.99),
        compute_max_us = if w.compute_ns.is_empty() { 0.0 } else { us(w.compute_ns.max()) },
        rtt_p50_us = q(&w.round_trip_ns, 0.5),
        rtt_p99_us = q(&w.round_trip_ns, 0.99),
        "control loop"
    );
}

impl Reporter {
    /// Starts the reporter thread with one spare window.
    pub fn start() -> std::io::Result<Self> {
        let (to_thread, rx) = sync_channel::<Window>(1);
        let (tx_back, from_thread) = sync_channel::<Window>(2);
        tx_back.send(Window::new()).expect("fresh channel has room");
        let thread = std::thread::Builder::new().name("rtarm-stats".into()).spawn(move || {
            // In case it was started from a real-time thread: formatting is not real-time work.
            rtarm_ipc::rt::demote_current_thread();
            for mut w in rx {
                line(&w);
                w.clear();
                if tx_back.send(w).is_err() {
                    break;
                }
            }
        })?;
        Ok(Self { to_thread, from_thread, thread: Some(thread) })
    }

    /// Hands `window` to the reporter and puts an empty one in its place, if the
    /// reporter has one to give back; otherwise keeps accumulating (the next
    /// line then covers more than a second). Never blocks, never allocates.
    pub fn submit(&mut self, window: &mut Window) {
        if let Ok(mut spare) = self.from_thread.try_recv() {
            spare.total_ticks = window.total_ticks;
            spare.total_misses = window.total_misses;
            std::mem::swap(window, &mut spare);
            match self.to_thread.try_send(spare) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {}
            }
        }
    }

    /// Prints the last partial window and stops the thread.
    pub fn finish(mut self, window: Window) {
        let _ = self.to_thread.send(window);
        drop(self.to_thread);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
