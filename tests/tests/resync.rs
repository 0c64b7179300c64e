//! Re-sync on the paper path at full speed, with real processes (issue 12):
//! a 2 s SIGSTOP of the plant at t = 20 s, and a kill -9 of the daemon at
//! t = 20 s followed by a restart from its checkpoint. Either way the run's
//! time keeps counting, the law resumes the path where the run now is
//! (rtarm_control::resync), the arm stays inside its joint limits, no
//! published torque exceeds the configured saturation, the tracking error is
//! back under 1 mm within RECOVERY_S of the re-sync, and both processes exit 0.
//!
//! Before this, the path was re-anchored at the arm's position on every
//! re-sync and replayed from its start: from 20 s it passed the arm's reach at
//! about 41 s, with torques up to 1e21 N m and both processes exiting 0.

use rtarm_ipc::{clock, open_node, Inbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_protocol::{fault_code, telemetry_flags, Instance, Telemetry};
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain, Proc};
use std::time::Duration;

/// The two runs pin processes to the same CPUs at SCHED_FIFO: one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Stated recovery time: the transition (1 s, doubled while it would need more
/// than 0.25 m/s or 1 m/s^2 added) plus the law's settling.
const RECOVERY_S: f64 = 3.0;
/// Late tracking error after recovery, m.
const LATE_ERROR_M: f64 = 1e-3;
/// controller-notes 9: joint angles inside [controller.limits] to this tolerance.
const LIMIT_TOL_RAD: f64 = 1e-6;

/// Receives telemetry until `until_ns`, the FINAL message, or `stop` returning true.
fn collect(tel: &Inbox<Telemetry>, frames: &mut Vec<Telemetry>, until_ns: u64, mut stop: impl FnMut(&Telemetry) -> bool) -> bool {
    loop {
        match tel.recv_until(until_ns, None).unwrap() {
            Received::Message(m) => {
                frames.push(m);
                if m.flags & telemetry_flags::FINAL != 0 || stop(&m) {
                    return true;
                }
            }
            _ => return false,
        }
    }
}

/// What every frame of a resumed run must show, and where it re-synced.
fn check_run(frames: &[Telemetry], s: &rtarm_scenario::scenario::Scenario, logs: &str) -> f64 {
    let lim = s.controller.limits;
    let tau_max = s.safety.torque_max_nm.expect("the paper scenario has a saturation");
    let ticks: Vec<&Telemetry> = frames.iter().filter(|f| f.flags & telemetry_flags::SAFE_COMMAND == 0).collect();
    assert!(ticks.len() > 40_000, "{} control ticks of 45 000", ticks.len());
    for f in frames {
        assert!(
            !matches!(f.fault, fault_code::RESYNC_HOLD | fault_code::JOINT_GUARD | fault_code::CONTROL_LAW | fault_code::SAFE_TORQUE_STREAM),
            "fault {} at t = {:.3} s\n{logs}",
            f.fault,
            f.t_s
        );
        for j in 0..3 {
            assert!(f.tau[j].abs() <= tau_max[j], "tau[{j}] = {} N m at t = {:.3} s beyond {} N m", f.tau[j], f.t_s, tau_max[j]);
        }
    }
    for f in &ticks {
        for j in 0..3 {
            let th = f.theta[j];
            assert!(
                th >= lim.min_rad[j] - LIMIT_TOL_RAD && th <= lim.max_rad[j] + LIMIT_TOL_RAD,
                "joint {j} at {th} rad at t = {:.3} s, limits [{}, {}]",
                f.t_s,
                lim.min_rad[j],
                lim.max_rad[j]
            );
        }
    }
    // Time is the run's: it never goes back, and the last tick is near 45 s.
    for w in ticks.windows(2) {
        assert!(w[1].t_s > w[0].t_s, "time went back from {} to {} s", w[0].t_s, w[1].t_s);
    }
    let last = ticks.last().unwrap();
    assert!(last.t_s > 44.0 && last.t_s < 45.5, "last tick at {} s", last.t_s);
    let resyncs: Vec<&&Telemetry> = ticks.iter().filter(|f| f.flags & telemetry_flags::RESYNC != 0).collect();
    assert_eq!(resyncs.len(), 1, "one re-sync: {:?}\n{logs}", resyncs.iter().map(|f| (f.t_s, f.state_seq, f.header.seq)).collect::<Vec<_>>());
    let t_r = resyncs[0].t_s;
    assert!((19.9..21.0).contains(&t_r), "re-synced at t = {t_r} s: the run's time, not the path's start");
    // e = 0 at the re-sync: the transition starts at the arm.
    let e0 = (resyncs[0].e[0].powi(2) + resyncs[0].e[1].powi(2)).sqrt();
    assert!(e0 < 1e-9, "|e| = {e0} m at the re-sync");
    let late = ticks.iter().filter(|f| f.t_s >= t_r + RECOVERY_S).map(|f| (f.e[0].powi(2) + f.e[1].powi(2)).sqrt()).fold(0.0, f64::max);
    let worst = ticks.iter().filter(|f| f.t_s >= t_r).map(|f| (f.e[0].powi(2) + f.e[1].powi(2)).sqrt()).fold(0.0, f64::max);
    let peak = frames.iter().flat_map(|f| f.tau).fold(0.0f64, |m, v| m.max(v.abs()));
    eprintln!("re-sync at {t_r:.3} s: max |e| after it {:.3} mm, after {RECOVERY_S} s {:.4} mm, peak |tau| {peak:.2} N m", worst * 1e3, late * 1e3);
    assert!(late < LATE_ERROR_M, "late error {late} m after t = {} s", t_r + RECOVERY_S);
    t_r
}

fn monitor(d: &Domain) -> (rtarm_ipc::Node, Inbox<Telemetry>) {
    let inst = Instance::new(&d.instance).unwrap();
    let node = open_node(&d.ipc(), "test-monitor").unwrap();
    let tel = Inbox::<Telemetry>::open(&node, &inst.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Event, 0).unwrap();
    (node, tel)
}

fn logs(procs: &[&Proc]) -> String {
    procs.iter().map(|p| format!("--- {}:\n{}", p.log.display(), p.log_text())).collect()
}

#[test]
fn a_2_s_plant_stall_at_20_s_resumes_the_path_inside_the_limits() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let d = Domain::new("resync_stall");
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(None);
    let mut dc = daemon_config(&s, &o);
    // The plant ends the run (its 45 000 states); the stall costs control ticks.
    dc.run.ticks = None;
    dc.timing.peer_timeout_ms = 200;
    let pc = plant_config(&s, &o);
    let (node, tel) = monitor(&d);
    let plant = spawn(&d, &o.plant_bin, "plant", &pc);
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon", &dc);
    let mut plant = plant;
    let mut frames = Vec::new();
    let end = clock::now_ns() + 120_000_000_000;
    assert!(collect(&tel, &mut frames, end, |f| f.t_s >= 20.0), "reached 20 s\n{}", logs(&[&daemon, &plant]));
    plant.signal(19); // SIGSTOP
    collect(&tel, &mut frames, clock::now_ns() + 2_000_000_000, |_| false);
    plant.signal(18); // SIGCONT
    assert!(collect(&tel, &mut frames, end, |_| false), "the run finished\n{}", logs(&[&daemon, &plant]));
    let ds = daemon.wait(Duration::from_secs(10));
    let ps = plant.wait(Duration::from_secs(10));
    let l = logs(&[&daemon, &plant]);
    assert!(frames.iter().any(|f| f.fault == fault_code::PEER_TIMEOUT), "the stall was detected\n{l}");
    check_run(&frames, &s, &l);
    // The law's part of the re-sync tick is allocation-free (scenario/tests/no_alloc.rs);
    // the daemon's loop iteration of the re-sync allocates what every steady-state tick
    // does (tests/tests/realtime.rs, docs/realtime.md): one 48-byte block per iceoryx2 0.10
    // send, command and telemetry, and nothing for the re-sync itself. A tick's
    // `heap_allocations` counts from the wake-up before it, so the next tick's is the
    // re-sync iteration's, and the re-sync tick's own is the stalled iteration before it
    // (the safe command alone).
    let k = frames.iter().position(|f| f.flags & telemetry_flags::RESYNC != 0).unwrap();
    let (r, next) = (&frames[k], &frames[k + 1]);
    eprintln!(
        "re-sync tick: {} us from state to command; loop allocations {} (iteration before), {} (re-sync iteration)",
        r.compute_ns / 1000,
        r.heap_allocations,
        next.heap_allocations
    );
    assert_eq!(next.heap_allocations, 2, "the re-sync iteration allocates only the two sends' blocks");
    assert_eq!(r.heap_allocations, 1, "the iteration before (a timeout: the safe command) allocates one block");
    assert!(l.contains("resuming the path"), "{l}");
    assert!(ds.success() && ps.success(), "daemon {ds}, plant {ps}\n{l}");
    drop((tel, node, daemon, plant));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

#[test]
fn a_daemon_killed_at_20_s_and_restarted_from_its_checkpoint_resumes_the_path() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let d = Domain::new("resync_restart");
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(None);
    let mut dc = daemon_config(&s, &o);
    dc.run.ticks = None;
    dc.checkpoint = Some(rtarm_daemon::checkpoint::CheckpointConfig { path: d.work.path().join("estimate.ckpt"), interval_s: 0.1 });
    let mut pc = plant_config(&s, &o);
    pc.watchdog.deadline_ms = 20.0;
    pc.watchdog.latch_after_misses = 5;
    let (node, tel) = monitor(&d);
    let mut plant = spawn(&d, &o.plant_bin, "plant", &pc);
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon-0", &dc);
    let mut frames = Vec::new();
    let end = clock::now_ns() + 120_000_000_000;
    assert!(collect(&tel, &mut frames, end, |f| f.t_s >= 20.0), "reached 20 s\n{}", logs(&[&daemon, &plant]));
    daemon.signal(9);
    let _ = daemon.wait(Duration::from_secs(5));
    let first = logs(&[&daemon]);
    std::thread::sleep(Duration::from_millis(300));
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon-1", &dc);
    assert!(collect(&tel, &mut frames, end, |_| false), "the run finished\n{}", logs(&[&daemon, &plant]));
    let ds = daemon.wait(Duration::from_secs(10));
    let ps = plant.wait(Duration::from_secs(10));
    let l = first + &logs(&[&daemon, &plant]);
    assert!(l.contains("estimate restored from the checkpoint"), "{l}");
    assert!(l.contains("same plant session as the checkpoint: resuming its path"), "{l}");
    // The killed daemon's telemetry stops at ~20 s; the new one's carries on from there.
    check_run(&frames, &s, &l);
    assert!(ds.success() && ps.success(), "daemon {ds}, plant {ps}\n{l}");
    drop((tel, node, daemon, plant));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}
