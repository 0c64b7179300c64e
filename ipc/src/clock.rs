//! `CLOCK_MONOTONIC` time in nanoseconds and absolute-deadline waiting.

use nix::time::{clock_gettime, ClockId};

/// Current `CLOCK_MONOTONIC` time, ns.
#[inline]
pub fn now_ns() -> u64 {
    // The same clock_gettime(CLOCK_MONOTONIC) call (vDSO), on the stack; a
    // failure (none on Linux) reads as 0.
    match clock_gettime(ClockId::CLOCK_MONOTONIC) {
        Ok(ts) => ts.tv_sec() as u64 * 1_000_000_000 + ts.tv_nsec() as u64,
        Err(_) => 0,
    }
}

/// Sleeps until the absolute `CLOCK_MONOTONIC` time `deadline_ns`
/// (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`), resuming after signals.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // libc, not nix: nix's clock_nanosleep passes a remaining-time pointer; the loop's sleep stays this exact call.
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut())
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Busy-waits until `deadline_ns`.
#[inline]
pub fn spin_until_ns(deadline_ns: u64) {
    while now_ns() < deadline_ns {
        std::hint::spin_loop();
    }
}

/// Waits for an absolute deadline with the given strategy: `spin` busy-waits,
/// `event` sleeps (there is no event to wait for; the kernel timer is the event),
/// `sleep-then-spin` sleeps until `margin_ns` before the deadline, then spins.
pub fn wait_until_ns(deadline_ns: u64, wake: crate::WakeStrategy, margin_ns: u64) {
    use crate::WakeStrategy::*;
    match wake {
        Spin => spin_until_ns(deadline_ns),
        Event => sleep_until_ns(deadline_ns),
        SleepThenSpin => {
            let wake_at = deadline_ns.saturating_sub(margin_ns);
            if now_ns() < wake_at {
                sleep_until_ns(wake_at);
            }
            spin_until_ns(deadline_ns);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleep_until_never_returns_early() {
        for wake in [crate::WakeStrategy::Spin, crate::WakeStrategy::Event, crate::WakeStrategy::SleepThenSpin] {
            let deadline = now_ns() + 2_000_000;
            wait_until_ns(deadline, wake, 500_000);
            assert!(now_ns() >= deadline, "{wake:?} returned before its deadline");
        }
    }

    #[test]
    fn monotonic_clock_is_monotonic() {
        let a = now_ns();
        let b = now_ns();
        assert!(b >= a);
    }
}
