//! The real-time setup and the overrun policy, with the real binaries: what the
//! process got is recorded in telemetry; without privileges every step falls
//! back with one clear warning; a tick made artificially late is handled as
//! `docs/realtime.md` documents for each overrun policy.

use rtarm_ipc::rt::rt_flags;
use rtarm_ipc::{OverrunPolicy, Pacing};
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_protocol::telemetry_flags;
use rtarm_system_tests::{ipc_options, paper_scenario, record_run, Domain, Recorded};

const TICKS: u64 = 600;

fn timer_run(name: &str, overrun: OverrunPolicy, late: Option<(u64, u64)>, wrapper: &[&str]) -> Recorded {
    let d = Domain::new(name);
    let mut o = ipc_options(&d, Pacing::Timer);
    o.overrun = overrun;
    let s = paper_scenario(Some((TICKS - 1) as f64 / 1000.0));
    let mut dc = daemon_config(&s, &o);
    if let Some((tick, us)) = late {
        dc.test_hooks.late_tick = Some(tick);
        dc.test_hooks.late_by_us = us;
    }
    let pc = plant_config(&s, &o);
    let r = record_run(&d, &dc, &pc, wrapper);
    assert!(r.daemon.success() && r.plant.success(), "daemon {}:\n{}\nplant {}:\n{}", r.daemon, r.daemon_log, r.plant, r.plant_log);
    assert_eq!(r.frames.len() as u64, TICKS, "every tick ran and was recorded");
    for (k, f) in r.frames.iter().enumerate() {
        assert_eq!(f.state_seq, k as u64, "lockstep sequence is contiguous");
    }
    r
}

fn is_root() -> bool {
    nix::unistd::geteuid().is_root()
}

#[test]
fn granted_setup_is_recorded_in_every_telemetry_message() {
    let r = timer_run("rt_granted", OverrunPolicy::CatchUp, None, &[]);
    let want_always = rt_flags::PINNED | rt_flags::STACK_PREFAULTED;
    for f in &r.frames {
        assert_eq!(f.rt_flags & want_always, want_always, "pinning and the stack need no privileges");
        if is_root() {
            assert_eq!(f.rt_flags & rt_flags::FIFO, rt_flags::FIFO, "root may use SCHED_FIFO");
            assert_eq!(f.rt_priority, 80);
        }
        assert_eq!(f.rt_priority != 0, f.rt_flags & rt_flags::FIFO != 0);
    }
    assert!(r.daemon_log.contains("rtarm-daemon: real-time setup"), "{}", r.daemon_log);
}

#[test]
fn without_cap_sys_nice_and_cap_ipc_lock_each_step_falls_back_with_one_warning() {
    // As root, setpriv removes the capabilities from the bounding set: the daemon
    // (root) then may not use SCHED_FIFO, and mlockall is limited by
    // RLIMIT_MEMLOCK. An unprivileged user has neither capability to begin with.
    // In both cases prlimit sets RLIMIT_RTPRIO to 0 first (lowering a limit needs
    // no privilege), so that no limit (limits.conf, a container's) grants SCHED_FIFO.
    for tool in ["/usr/bin/prlimit", "/usr/bin/setpriv"] {
        assert!(std::path::Path::new(tool).is_file(), "{tool} is missing: install the Debian package util-linux");
    }
    let wrapper: &[&str] = if is_root() {
        &["/usr/bin/prlimit", "--rtprio=0", "/usr/bin/setpriv", "--bounding-set=-sys_nice,-ipc_lock"]
    } else {
        &["/usr/bin/prlimit", "--rtprio=0"]
    };
    let r = timer_run("rt_refused", OverrunPolicy::CatchUp, None, wrapper);
    for f in &r.frames {
        assert_eq!(f.rt_flags & rt_flags::FIFO, 0, "SCHED_FIFO must have been refused");
        assert_eq!(f.rt_priority, 0);
        assert_ne!(f.rt_flags & rt_flags::PINNED, 0, "pinning still works");
    }
    let fifo_warnings = r.daemon_log.lines().filter(|l| l.contains("WARN") && l.contains("SCHED_FIFO priority 80 refused")).count();
    assert_eq!(fifo_warnings, 1, "{}", r.daemon_log);
    assert!(r.daemon_log.contains("running SCHED_OTHER"), "{}", r.daemon_log);
    let mlock_refused = r.frames[0].rt_flags & rt_flags::MEMORY_LOCKED == 0;
    eprintln!("without CAP_SYS_NICE/CAP_IPC_LOCK: rt_flags {:#x}, mlockall refused: {mlock_refused}", r.frames[0].rt_flags);
    let mlock_warnings = r.daemon_log.lines().filter(|l| l.contains("WARN") && l.contains("mlockall")).count();
    assert_eq!(mlock_warnings, usize::from(mlock_refused), "one warning exactly when mlockall was refused:\n{}", r.daemon_log);
}

/// Tick 300 is made 20 ms (20 periods) late.
const LATE: Option<(u64, u64)> = Some((300, 20_000));

#[test]
fn catch_up_runs_the_late_ticks_back_to_back_and_skips_nothing() {
    let r = timer_run("overrun_catch_up", OverrunPolicy::CatchUp, LATE, &[]);
    assert!(r.frames.iter().all(|f| f.skipped_periods == 0));
    // Tick 300 ends 20 periods late; ticks 301.. start at once and stay behind
    // their deadlines until the grid is reached again, about 19 ticks later.
    for k in 300..=315 {
        assert_ne!(r.frames[k].flags & telemetry_flags::DEADLINE_MISSED, 0, "tick {k} is late under catch-up");
    }
    // Tick 301 was due 19 periods before it could start.
    assert!(r.frames[301].wake_latency_ns > 15_000_000, "wake latency {}", r.frames[301].wake_latency_ns);
    let misses = r.frames.last().unwrap().deadline_misses;
    assert!(misses >= 16, "misses {misses}");
}

#[test]
fn skip_moves_to_the_next_future_deadline_and_counts_the_skipped_periods() {
    let r = timer_run("overrun_skip", OverrunPolicy::Skip, LATE, &[]);
    assert_ne!(r.frames[300].flags & telemetry_flags::DEADLINE_MISSED, 0, "the late tick itself missed");
    let skipped = r.frames[301].skipped_periods - r.frames[300].skipped_periods;
    assert!((19..=25).contains(&skipped), "skipped {skipped} periods after a 20-period overrun");
    // Back on the grid at once: tick 301 wakes at its (new) deadline, not 19 periods late.
    assert!(r.frames[301].wake_latency_ns < 5_000_000, "wake latency {}", r.frames[301].wake_latency_ns);
    let misses_after: u64 = r.frames[301..=320].iter().filter(|f| f.flags & telemetry_flags::DEADLINE_MISSED != 0).count() as u64;
    assert!(misses_after <= 3, "{misses_after} misses right after the skip");
}

#[test]
fn steady_state_tick_makes_exactly_two_heap_allocations() {
    // The allocation audit (docs/realtime.md): the control law allocates
    // nothing; each iceoryx2 send (command and telemetry) allocates one 48-byte
    // block for the sample's shared state (loan_uninit), freed at send.
    let r = timer_run("alloc_audit", OverrunPolicy::CatchUp, None, &[]);
    assert_eq!(r.frames[0].heap_allocations, u32::MAX, "the first tick has no previous tick");
    let steady = &r.frames[100..];
    let counts: std::collections::BTreeMap<u32, usize> = steady.iter().fold(Default::default(), |mut m, f| {
        *m.entry(f.heap_allocations).or_default() += 1;
        m
    });
    assert_eq!(counts.keys().copied().collect::<Vec<_>>(), vec![2], "allocations per steady-state tick: {counts:?}");
}
