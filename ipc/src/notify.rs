//! Service-manager notifications (systemd's `sd_notify(3)` protocol) that a
//! real-time loop can drive.
//!
//! The loop never talks to the service manager. It calls [`ready`],
//! [`heartbeat`] and [`stopping`], each a relaxed atomic load and at most one
//! relaxed store to a process-wide flag or counter: no system call, no
//! allocation, no lock, so they may sit inside a control tick. A helper thread,
//! started by [`start`] only when `NOTIFY_SOCKET` is set (otherwise nothing is
//! started and the three calls only store), drops to SCHED_OTHER and reads the
//! atomics every [`POLL`] (and at every watchdog check). It sends, through the
//! `sd-notify` crate:
//!
//! * `STATUS=<waiting text>` once at start;
//! * `READY=1` + `STATUS=<ready text>` once, after the first [`ready`] — never
//!   after `STOPPING=1`;
//! * `STOPPING=1` + `STATUS=stopping` once, after [`stopping`], a
//!   SIGINT/SIGTERM seen by [`crate::shutdown`], or [`Notifier::finish`]
//!   (also when the notifier is dropped), whichever comes first;
//! * `WATCHDOG=1` when the unit has `WatchdogSec=` W (`WATCHDOG_USEC`, see
//!   [`sd_notify::watchdog_enabled`]) and the loop is advancing. Every W/2 the
//!   thread checks the [`heartbeat`] counter. Before the loop's first heartbeat
//!   (start-up: the process waits for its peer at most its own
//!   `startup-timeout-ms`, then exits by itself) every check pings. After it, a
//!   check pings only if the counter moved since the previous check. After
//!   `STOPPING=1` nothing pings (systemd's stop timeout takes over).
//!
//! So a loop whose iterations are at most W/2 apart is never restarted, and a
//! loop that stops going round (hung in a call, spinning inside a tick,
//! deadlocked) misses the ping of the next check and is killed by systemd
//! between W and 1.5 W after its last iteration. What one iteration is, is the
//! loop's business: `rtarm-daemon` counts every pass of its loop, a control tick
//! or a pass of the hold loop (which, while it waits for a plant, goes round at
//! least once per `peer-timeout-ms`), so holding legitimately keeps the
//! watchdog fed and a hung loop does not. `rtarm-plant-sim` counts every state
//! it publishes (at least one per watchdog `deadline-ms` once running). [`start`]
//! warns when W/2 is not above the longest gap the caller declares.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// How often the helper thread looks at the flags (READY and STOPPING go out
/// within this time of being flagged).
pub const POLL: Duration = Duration::from_millis(50);

/// What the loop flags; read by the helper thread.
struct Beacon {
    ready: AtomicBool,
    stopping: AtomicBool,
    heartbeat: AtomicU64,
}

static BEACON: Beacon = Beacon { ready: AtomicBool::new(false), stopping: AtomicBool::new(false), heartbeat: AtomicU64::new(0) };

/// The service is up (the daemon: its first good control cycle is out; the
/// plant: it serves). Idempotent; real-time safe (a load, the first time a
/// store).
#[inline]
pub fn ready() {
    if !BEACON.ready.load(Ordering::Relaxed) {
        BEACON.ready.store(true, Ordering::Relaxed);
    }
}

/// The loop went round once. Real-time safe: a load and a store of one counter
/// (no read-modify-write: one thread, the loop's, writes it; a lost count
/// between two writers could only delay the watchdog by one iteration).
#[inline]
pub fn heartbeat() {
    let n = BEACON.heartbeat.load(Ordering::Relaxed);
    BEACON.heartbeat.store(n.wrapping_add(1), Ordering::Relaxed);
}

/// Shutdown has begun. Idempotent; real-time safe.
#[inline]
pub fn stopping() {
    if !BEACON.stopping.load(Ordering::Relaxed) {
        BEACON.stopping.store(true, Ordering::Relaxed);
    }
}

/// The texts and the loop's timing [`start`] needs.
#[derive(Debug, Clone)]
pub struct Settings {
    /// `STATUS=` sent at start, before `READY=1` (e.g. "waiting for the plant").
    pub waiting_status: String,
    /// `STATUS=` sent with `READY=1`.
    pub ready_status: String,
    /// The longest legitimate time between two [`heartbeat`]s once the loop
    /// runs (the daemon: `peer-timeout-ms`, its hold loop's pace). Only used to
    /// warn about a `WatchdogSec=` that would kill a healthy loop.
    pub max_loop_gap: Duration,
}

/// The running helper thread (or nothing, without `NOTIFY_SOCKET`). Dropping it
/// is [`Notifier::finish`].
pub struct Notifier {
    thread: Option<(std::thread::JoinHandle<()>, Arc<AtomicBool>)>,
}

/// Starts the helper thread if the process runs under a service manager
/// (`NOTIFY_SOCKET` set). Start it before the real-time setup of the calling
/// thread; it demotes itself to SCHED_OTHER in any case (systemd's
/// `CPUSchedulingPolicy=fifo` makes every thread start SCHED_FIFO).
pub fn start(settings: Settings) -> std::io::Result<Notifier> {
    if std::env::var_os("NOTIFY_SOCKET").is_none() {
        return Ok(Notifier { thread: None });
    }
    let watchdog = sd_notify::watchdog_enabled();
    match watchdog {
        Some(w) if w / 2 <= settings.max_loop_gap => tracing::warn!(
            watchdog_ms = w.as_millis() as u64,
            max_loop_gap_ms = settings.max_loop_gap.as_millis() as u64,
            "WatchdogSec is not above twice the loop's longest legitimate gap: a healthy loop may be restarted"
        ),
        Some(w) => tracing::info!(watchdog_ms = w.as_millis() as u64, "service-manager watchdog enabled"),
        None => {}
    }
    let quit = Arc::new(AtomicBool::new(false));
    let q = quit.clone();
    let thread = std::thread::Builder::new()
        .name("rtarm-notify".into())
        .spawn(move || run_thread(Supervisor::new(watchdog, crate::clock::now_ns()), settings, &q))?;
    Ok(Notifier { thread: Some((thread, quit)) })
}

impl Notifier {
    /// Flags [`stopping`], lets the thread send what is pending (`READY=1` if
    /// flagged and not yet sent, then `STOPPING=1`) and waits for it.
    pub fn finish(self) {
        drop(self);
    }
}

impl Drop for Notifier {
    fn drop(&mut self) {
        stopping();
        if let Some((thread, quit)) = self.thread.take() {
            quit.store(true, Ordering::Release);
            thread.thread().unpark();
            let _ = thread.join();
        }
    }
}

fn run_thread(mut sup: Supervisor, settings: Settings, quit: &AtomicBool) {
    crate::rt::demote_current_thread();
    let mut failed = false;
    let mut send = |state: &[sd_notify::NotifyState]| {
        if let Err(e) = sd_notify::notify(state) {
            if !failed {
                failed = true;
                tracing::warn!("cannot notify the service manager: {e}");
            }
        }
    };
    send(&[sd_notify::NotifyState::Status(&settings.waiting_status)]);
    loop {
        let quitting = quit.load(Ordering::Acquire);
        let seen = Observation {
            ready: BEACON.ready.load(Ordering::Relaxed),
            stopping: quitting || BEACON.stopping.load(Ordering::Relaxed) || crate::shutdown::requested(),
            heartbeat: BEACON.heartbeat.load(Ordering::Relaxed),
        };
        let now = crate::clock::now_ns();
        let out = sup.poll(now, seen);
        if out.ready {
            send(&[sd_notify::NotifyState::Ready, sd_notify::NotifyState::Status(&settings.ready_status)]);
        }
        if out.watchdog {
            send(&[sd_notify::NotifyState::Watchdog]);
        }
        if out.stopping {
            send(&[sd_notify::NotifyState::Stopping, sd_notify::NotifyState::Status("stopping")]);
        }
        if quitting {
            return;
        }
        std::thread::park_timeout(Duration::from_nanos(sup.next_wake_ns(now).saturating_sub(now)).min(POLL));
    }
}

/// What the helper thread read from the atomics at one poll.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Observation {
    ready: bool,
    stopping: bool,
    heartbeat: u64,
}

/// What to send after one poll, in this order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Outgoing {
    ready: bool,
    watchdog: bool,
    stopping: bool,
}

/// The notification rules of the module documentation, free of time sources
/// and sockets.
#[derive(Debug)]
struct Supervisor {
    /// W/2 in ns, if the unit has a watchdog.
    check_every_ns: Option<u64>,
    next_check_ns: u64,
    /// Heartbeat counter at the previous watchdog check.
    last_heartbeat: u64,
    sent_ready: bool,
    sent_stopping: bool,
}

impl Supervisor {
    fn new(watchdog: Option<Duration>, now_ns: u64) -> Self {
        let check_every_ns = watchdog.map(|w| (w.as_nanos() as u64 / 2).max(1));
        Self {
            check_every_ns,
            next_check_ns: now_ns,
            last_heartbeat: 0,
            sent_ready: false,
            sent_stopping: false,
        }
    }

    fn poll(&mut self, now_ns: u64, seen: Observation) -> Outgoing {
        let mut out = Outgoing::default();
        if seen.ready && !self.sent_ready && !self.sent_stopping {
            self.sent_ready = true;
            out.ready = true;
        }
        if let Some(every) = self.check_every_ns {
            if now_ns >= self.next_check_ns && !self.sent_stopping && !seen.stopping {
                // Before the first heartbeat the loop has not started: ping.
                out.watchdog = seen.heartbeat == 0 || seen.heartbeat != self.last_heartbeat;
                self.last_heartbeat = seen.heartbeat;
                // On the grid, never more than one check per poll after a stall
                // of the helper thread itself.
                self.next_check_ns = (self.next_check_ns + every).max(now_ns + every / 2);
            }
        }
        if seen.stopping && !self.sent_stopping {
            self.sent_stopping = true;
            out.stopping = true;
        }
        out
    }

    /// When the next watchdog check is due (far future without a watchdog).
    fn next_wake_ns(&self, now_ns: u64) -> u64 {
        match self.check_every_ns {
            Some(_) if !self.sent_stopping => self.next_check_ns.max(now_ns),
            _ => u64::MAX,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn seen(ready: bool, stopping: bool, heartbeat: u64) -> Observation {
        Observation { ready, stopping, heartbeat }
    }

    #[test]
    fn ready_once_only_after_it_is_flagged_then_stopping_once() {
        let mut s = Supervisor::new(None, 0);
        assert_eq!(s.poll(0, seen(false, false, 0)), Outgoing::default());
        assert_eq!(s.poll(50 * MS, seen(false, false, 7)), Outgoing::default());
        assert_eq!(s.poll(100 * MS, seen(true, false, 8)), Outgoing { ready: true, ..Outgoing::default() });
        assert_eq!(s.poll(150 * MS, seen(true, false, 9)), Outgoing::default());
        assert_eq!(s.poll(200 * MS, seen(true, true, 9)), Outgoing { stopping: true, ..Outgoing::default() });
        assert_eq!(s.poll(250 * MS, seen(true, true, 9)), Outgoing::default());
    }

    #[test]
    fn ready_and_stopping_in_one_poll_go_out_in_that_order_and_ready_never_after_stopping() {
        let mut s = Supervisor::new(None, 0);
        assert_eq!(s.poll(0, seen(true, true, 1)), Outgoing { ready: true, watchdog: false, stopping: true });
        let mut s = Supervisor::new(None, 0);
        assert_eq!(s.poll(0, seen(false, true, 0)), Outgoing { stopping: true, ..Outgoing::default() });
        // A loop that flags ready after the stop has begun does not announce it.
        assert_eq!(s.poll(MS, seen(true, true, 1)), Outgoing::default());
    }

    #[test]
    fn without_a_watchdog_nothing_pings() {
        let mut s = Supervisor::new(None, 0);
        for k in 0..100 {
            assert!(!s.poll(k * 50 * MS, seen(true, false, k)).watchdog);
        }
        assert_eq!(s.next_wake_ns(0), u64::MAX);
    }

    /// Pings at the checks of a W = 1 s watchdog (every 500 ms) for a heartbeat
    /// sequence given per check.
    fn pings(beats_at_checks: &[u64]) -> Vec<bool> {
        let mut s = Supervisor::new(Some(Duration::from_secs(1)), 0);
        beats_at_checks.iter().enumerate().map(|(k, &hb)| s.poll(k as u64 * 500 * MS, seen(true, false, hb)).watchdog).collect()
    }

    #[test]
    fn watchdog_pings_before_the_loop_starts_and_then_only_while_it_advances() {
        // Checks 0-1: no heartbeat yet (start-up): ping. 2-4: advancing. 5-7:
        // stalled at 30: no ping from the first check that sees no progress.
        // 8: advancing again.
        let beats = [0, 0, 10, 20, 30, 30, 30, 30, 31];
        assert_eq!(pings(&beats), [true, true, true, true, true, false, false, false, true]);
    }

    #[test]
    fn watchdog_checks_run_on_a_w_over_2_grid_between_polls() {
        let mut s = Supervisor::new(Some(Duration::from_secs(1)), 0);
        assert!(s.poll(0, seen(false, false, 0)).watchdog);
        // Polls between checks never ping and do not consume the progress.
        assert!(!s.poll(100 * MS, seen(false, false, 5)).watchdog);
        assert!(!s.poll(499 * MS, seen(false, false, 6)).watchdog);
        assert_eq!(s.next_wake_ns(499 * MS), 500 * MS);
        assert!(s.poll(500 * MS, seen(false, false, 6)).watchdog);
        assert!(!s.poll(1000 * MS, seen(false, false, 6)).watchdog);
        assert!(s.poll(1500 * MS, seen(false, false, 7)).watchdog);
    }

    #[test]
    fn no_watchdog_ping_once_stopping() {
        let mut s = Supervisor::new(Some(Duration::from_secs(1)), 0);
        assert!(s.poll(0, seen(true, false, 1)).watchdog);
        let out = s.poll(500 * MS, seen(true, true, 2));
        assert!(out.stopping && !out.watchdog);
        assert!(!s.poll(1000 * MS, seen(true, true, 3)).watchdog);
        assert_eq!(s.next_wake_ns(1000 * MS), u64::MAX);
    }

    #[test]
    fn a_late_helper_thread_does_not_burst_checks() {
        let mut s = Supervisor::new(Some(Duration::from_secs(1)), 0);
        assert!(s.poll(0, seen(true, false, 1)).watchdog);
        // The thread itself was stalled for 3 s: one check, then back on a grid
        // at least W/4 ahead, not six checks in a row.
        assert!(s.poll(3000 * MS, seen(true, false, 2)).watchdog);
        assert!(!s.poll(3001 * MS, seen(true, false, 3)).watchdog);
    }

    #[test]
    fn the_loop_side_calls_only_store() {
        // Without NOTIFY_SOCKET nothing runs; the calls are plain stores.
        heartbeat();
        ready();
        ready();
        let before = BEACON.heartbeat.load(Ordering::Relaxed);
        heartbeat();
        assert_eq!(BEACON.heartbeat.load(Ordering::Relaxed), before + 1);
        assert!(BEACON.ready.load(Ordering::Relaxed));
    }
}
