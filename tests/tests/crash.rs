//! Crash recovery with real processes: `kill -9` of either process at a random
//! tick, then a restart. The survivor detects the loss within its stated time,
//! holds the safe state, and resumes when the peer returns; the torque after
//! recovery ramps from the safe torque (no step beyond the rate limit); the
//! dead process's iceoryx2 resources are cleaned up and nothing is left.

use rtarm_ipc::{clock, open_node, Inbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_protocol::{fault_code, state_status, telemetry_flags, Instance, JointState, Telemetry};
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain};
use std::time::Duration;

const TRIALS: usize = 10;

/// The two crash tests run one after the other: each pins its processes to
/// the same two CPUs at SCHED_FIFO 80, and their timing assertions are about
/// one survivor at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
/// The daemon's rate limit in these tests: 2 N m per 1 ms tick.
const RATE_NM_S: f64 = 2000.0;

/// A deterministic pseudo-random tick count in [lo, hi) for trial `i`.
fn random_ms(i: usize, lo: u64, hi: u64) -> u64 {
    let mut z = (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ u64::from(std::process::id());
    z = (z ^ (z >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    lo + (z ^ (z >> 29)) % (hi - lo)
}

fn drain<T: Copy + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(inbox: &Inbox<T>, until_ns: u64, mut f: impl FnMut(T)) {
    drain_while(inbox, until_ns, |m| {
        f(m);
        true
    })
}

/// Receives until `until_ns` or until `f` returns false.
fn drain_while<T: Copy + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    inbox: &Inbox<T>,
    until_ns: u64,
    mut f: impl FnMut(T) -> bool,
) {
    loop {
        match inbox.recv_until(until_ns, None).unwrap() {
            Received::Message(m) => {
                if !f(m) {
                    return;
                }
            }
            _ => return,
        }
    }
}

#[test]
fn kill_9_of_the_plant_is_detected_held_and_recovered_ten_times() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let d = Domain::new("crash_plant");
    let o = ipc_options(&d, Pacing::Timer);
    // Each restarted plant puts the arm back at its initial pose, and the law
    // resumes the path at the run's time from there (rtarm_control::resync). The
    // path is slowed down (same work per tick) so it stays near that pose, and the
    // pose is inside the joint limits rather than on them (the paper's start):
    // re-entering the path from the paper's start 10 times would test the
    // sub-task's edge, not the recovery (tests/tests/resync.rs resumes the paper
    // path itself at full speed).
    let mut s = paper_scenario(None);
    s.controller.trajectory.speed_m_s = [0.001, 0.001];
    s.initial.theta_rad = [1.0, 1.0, 2.0];
    let mut dc = daemon_config(&s, &o);
    dc.run.ticks = None;
    dc.timing.peer_timeout_ms = 50;
    dc.safety.torque_rate_max_nm_s = Some([RATE_NM_S; 3]);
    let mut pc = plant_config(&s, &o);
    pc.run.ticks = None;
    let inst = Instance::new(&d.instance).unwrap();
    let node = open_node(&d.ipc(), "test-monitor").unwrap();
    let tel = Inbox::<Telemetry>::open(&node, &inst.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Event, 0).unwrap();
    let mut plant = spawn(&d, &o.plant_bin, "plant-0", &pc);
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon", &dc);
    let (mut worst_detect_ms, mut worst_step_nm) = (0.0f64, 0.0f64);
    for trial in 0..TRIALS {
        // Wait until the loop runs (a loaded machine starts processes slowly),
        // then run for a random time and kill -9 the plant.
        let mut ticks = 0;
        let start_by = clock::now_ns() + 10_000_000_000;
        while ticks < 10 && clock::now_ns() < start_by {
            drain(&tel, clock::now_ns() + 10_000_000, |t| ticks += u64::from(t.flags & telemetry_flags::SAFE_COMMAND == 0));
        }
        assert!(ticks >= 10, "trial {trial}: the loop runs ({ticks} ticks); daemon log:\n{}", daemon.log_text());
        let run_ms = random_ms(trial, 100, 400);
        drain(&tel, clock::now_ns() + run_ms * 1_000_000, |_| {});
        let killed_ns = clock::now_ns();
        plant.signal(9);
        let _ = plant.wait(Duration::from_secs(5));
        // The daemon detects the silence within its peer timeout (50 ms) and holds.
        let mut detected = None;
        drain(&tel, clock::now_ns() + 500_000_000, |t| {
            if t.fault == fault_code::PEER_TIMEOUT && detected.is_none() {
                assert_ne!(t.flags & telemetry_flags::HOLDING, 0);
                detected = Some(t.header.stamp_ns);
            }
        });
        let detect_ms = (detected.unwrap_or_else(|| panic!("trial {trial}: no PEER_TIMEOUT; log:\n{}", daemon.log_text())) - killed_ns) as f64 / 1e6;
        worst_detect_ms = worst_detect_ms.max(detect_ms);
        assert!(detect_ms < 50.0 + 100.0, "trial {trial}: detected after {detect_ms} ms");
        // Restart the plant: the daemon re-syncs to the new session and resumes,
        // its torque ramping from the safe (zero) torque.
        plant = spawn(&d, &o.plant_bin, &format!("plant-{}", trial + 1), &pc);
        let mut first_after = None;
        drain(&tel, clock::now_ns() + 2_000_000_000, |t| {
            if first_after.is_none() && t.flags & telemetry_flags::RESYNC != 0 {
                first_after = Some(t);
            }
        });
        let t = first_after.unwrap_or_else(|| panic!("trial {trial}: no re-sync; daemon log:\n{}", daemon.log_text()));
        assert_eq!(t.state_seq, 0, "a restarted plant starts at sequence 0");
        let step = t.tau.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        worst_step_nm = worst_step_nm.max(step);
        assert!(step <= RATE_NM_S * 1e-3 + 1e-9, "trial {trial}: torque step {step} N m at recovery");
    }
    eprintln!("kill -9 plant: {TRIALS} trials, worst detection {worst_detect_ms:.1} ms, worst torque step at recovery {worst_step_nm:.3} N m");
    daemon.signal(15);
    plant.signal(15);
    assert!(daemon.wait(Duration::from_secs(10)).success(), "{}", daemon.log_text());
    let _ = plant.wait(Duration::from_secs(10));
    drop((tel, node, daemon, plant));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

#[test]
fn kill_9_of_the_daemon_is_caught_by_the_plant_watchdog_and_a_new_daemon_resets_and_resumes_ten_times() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let d = Domain::new("crash_daemon");
    let o = ipc_options(&d, Pacing::Timer);
    // The path is slowed down (same work per tick), as in the plant test; a
    // restarted daemon resumes it from its checkpoint (tests/tests/resync.rs
    // does so on the paper path at full speed).
    let mut s = paper_scenario(None);
    s.controller.trajectory.speed_m_s = [0.001, 0.001];
    let mut dc = daemon_config(&s, &o);
    dc.run.ticks = None;
    dc.safety.torque_rate_max_nm_s = Some([RATE_NM_S; 3]);
    dc.checkpoint = Some(rtarm_daemon::checkpoint::CheckpointConfig { path: d.work.path().join("estimate.ckpt"), interval_s: 0.1 });
    let mut pc = plant_config(&s, &o);
    pc.run.ticks = None;
    pc.watchdog.deadline_ms = 20.0;
    pc.watchdog.latch_after_misses = 5;
    let inst = Instance::new(&d.instance).unwrap();
    let node = open_node(&d.ipc(), "test-monitor").unwrap();
    let states = Inbox::<JointState>::open(&node, &inst.state_service(), None, PubSubSettings::LOCKSTEP, WakeStrategy::Event, 0).unwrap();
    let mut plant = spawn(&d, &o.plant_bin, "plant", &pc);
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon-0", &dc);
    let mut worst_detect_ms = 0.0f64;
    for trial in 0..TRIALS {
        // Wait until the daemon controls the plant, then a random time, then kill -9.
        let mut controlled = 0;
        let start_by = clock::now_ns() + 10_000_000_000;
        while controlled < 10 && clock::now_ns() < start_by {
            drain(&states, clock::now_ns() + 10_000_000, |m| controlled += u64::from(m.status == 0));
        }
        assert!(controlled >= 10, "trial {trial}: the plant is controlled ({controlled} states); daemon log:\n{}", daemon.log_text());
        let run_ms = random_ms(trial, 100, 400);
        drain(&states, clock::now_ns() + run_ms * 1_000_000, |_| {});
        let killed_ns = clock::now_ns();
        daemon.signal(9);
        let _ = daemon.wait(Duration::from_secs(5));
        // The plant's watchdog applies the safe torque within its 20 ms deadline, then latches.
        let (mut first_safe, mut latched) = (None, false);
        let mut seen = Vec::new();
        drain_while(&states, clock::now_ns() + 1_000_000_000, |m| {
            if m.status & state_status::SAFE_TORQUE != 0 && first_safe.is_none() {
                first_safe = Some(m.header.stamp_ns);
            }
            seen.push((m.header.seq, m.status, (m.header.stamp_ns.saturating_sub(killed_ns)) / 1000));
            latched |= m.status & state_status::COMM_LOST != 0;
            !latched
        });
        let detect_ms = (first_safe.expect("the watchdog applied the safe torque") - killed_ns) as f64 / 1e6;
        worst_detect_ms = worst_detect_ms.max(detect_ms);
        assert!(detect_ms < 20.0 + 100.0, "trial {trial}: safe torque after {detect_ms} ms");
        assert!(latched, "trial {trial}: communication lost was latched; states (seq, status, us after the kill) {seen:?}; plant log:\n{}", plant.log_text());
        // A new daemon: cleans up the dead one's resources, resets the latch, resumes.
        daemon = spawn(&d, &o.daemon_bin, &format!("daemon-{}", trial + 1), &dc);
        let mut resumed = false;
        drain_while(&states, clock::now_ns() + 10_000_000_000, |m| {
            resumed |= m.status == 0;
            !resumed
        });
        assert!(resumed, "trial {trial}: control resumed; daemon log:\n{}", daemon.log_text());
        if trial > 0 {
            // The learned estimate survived the crash (saved every 0.1 s).
            let log = std::fs::read_to_string(d.work.path().join(format!("daemon-{}.log", trial + 1))).unwrap();
            assert!(log.contains("estimate restored from the checkpoint"), "trial {trial}:\n{log}");
        }
    }
    eprintln!("kill -9 daemon: {TRIALS} trials, worst watchdog detection {worst_detect_ms:.1} ms");
    daemon.signal(15);
    assert!(daemon.wait(Duration::from_secs(10)).success(), "{}", daemon.log_text());
    let _ = plant.wait(Duration::from_secs(10));
    drop((states, node, daemon, plant));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}
