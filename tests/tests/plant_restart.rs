//! `on-plant-shutdown = "hold"` (the deployed daemon): when the plant shuts
//! down cleanly (a driver restarted, the plant unit stopped), the controller
//! holds the safe state instead of exiting, and re-syncs to the next plant.

use nix::sys::signal::Signal;
use rtarm_daemon::runtime::PlantShutdownPolicy;
use rtarm_ipc::{clock, open_node, Inbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_scenario::ipc_run::{daemon_config, locate_binaries, plant_config};
use rtarm_protocol::{fault_code, telemetry_flags, Instance, Telemetry};
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain};
use std::time::Duration;

/// Receives telemetry until `stop` returns true for a message (then returns it), or panics after `limit`.
fn until(inbox: &Inbox<Telemetry>, frames: &mut Vec<Telemetry>, limit: Duration, stop: impl Fn(&Telemetry) -> bool, what: &str) -> Telemetry {
    let end = clock::now_ns() + limit.as_nanos() as u64;
    loop {
        match inbox.recv_until(end, None).unwrap() {
            Received::Message(m) => {
                frames.push(m);
                if stop(&m) {
                    return m;
                }
            }
            other => panic!("{what}: not within {limit:?} ({other:?})"),
        }
    }
}

#[test]
fn with_hold_the_daemon_survives_a_plant_shutdown_and_resyncs_to_the_next_plant() {
    let d = Domain::new("plant_restart");
    let (daemon_bin, plant_bin) = locate_binaries().unwrap();
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(Some(0.999));
    let mut dc = daemon_config(&s, &o);
    dc.run.ticks = None;
    dc.on_plant_shutdown = PlantShutdownPolicy::Hold;
    dc.timing.peer_timeout_ms = 100;
    let pc = plant_config(&s, &o); // 1000 states, then SHUTDOWN.

    let node = open_node(&d.ipc(), "test-recorder").unwrap();
    let instance = Instance::new(&d.instance).unwrap();
    let tel = Inbox::<Telemetry>::open(&node, &instance.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Event, 0)
        .unwrap();
    let mut frames = Vec::new();
    let mut plant1 = spawn(&d, &plant_bin, "plant1", &pc);
    let mut daemon = spawn(&d, &daemon_bin, "daemon", &dc);

    // The first plant ends its run: the daemon records the stop and holds.
    let hold = until(&tel, &mut frames, Duration::from_secs(20), |m| m.flags & telemetry_flags::HOLDING != 0, "hold after the plant's shutdown");
    assert!(plant1.wait(Duration::from_secs(5)).success(), "plant 1: {}", plant1.log_text());
    // The holding controller's safe command answers the SHUTDOWN state: the plant
    // knows its last state was read and does not wait out its peer timeout.
    assert!(!plant1.log_text().contains("neither acknowledged"), "{}", plant1.log_text());
    assert_eq!(hold.fault, fault_code::NONE, "a plant's clean shutdown is not a fault");
    assert_eq!(hold.fault_count, 0);
    assert_eq!(hold.flags & telemetry_flags::SAFE_COMMAND, telemetry_flags::SAFE_COMMAND);
    let controlled_1 = frames.iter().filter(|f| f.flags & telemetry_flags::SAFE_COMMAND == 0).count();
    assert_eq!(controlled_1, 1000, "every state of plant 1 was controlled");

    // Still alive after 3 peer timeouts without any plant.
    std::thread::sleep(Duration::from_millis(300));
    assert!(matches!(daemon.child.try_wait(), Ok(None)), "the daemon must hold, not exit: {}", daemon.log_text());

    // While it holds, the parameter service still answers (and a change applies
    // to the control law the re-sync builds).
    let mut params = rtarm_daemon::params::ParamClient::open(&node, &instance).unwrap();
    let r = params.set(&[(rtarm_protocol::gain::K_S, 1.5)], Duration::from_secs(2)).expect("answered while holding");
    assert_eq!(r.status, rtarm_protocol::param_status::ACCEPTED, "{}", r.reason_str());
    drop(params);

    // A new plant: re-sync on its state 0, then control again.
    let mut plant2 = spawn(&d, &plant_bin, "plant2", &pc);
    let resync = until(&tel, &mut frames, Duration::from_secs(20), |m| m.flags & telemetry_flags::RESYNC != 0, "re-sync to plant 2");
    assert_eq!(resync.state_seq, 0, "re-synced on the new plant's first state");
    assert_eq!(resync.resyncs, 1);
    let back = until(&tel, &mut frames, Duration::from_secs(20), |m| m.state_seq == 500 && m.flags & telemetry_flags::SAFE_COMMAND == 0, "control of plant 2");
    assert_eq!(back.fault, fault_code::NONE);
    assert_eq!((back.gains[rtarm_protocol::gain::K_S], back.param_revision), (1.5, 1), "the change made while holding is in effect");

    // SIGTERM: both stop cleanly (the daemon's last command stops plant 2).
    daemon.signal(Signal::SIGTERM as i32);
    until(&tel, &mut frames, Duration::from_secs(10), |m| m.flags & telemetry_flags::FINAL != 0, "FINAL telemetry");
    drop(tel);
    assert!(daemon.wait(Duration::from_secs(10)).success(), "daemon: {}", daemon.log_text());
    assert!(plant2.wait(Duration::from_secs(10)).success(), "plant 2: {}", plant2.log_text());
    assert!(frames.iter().all(|f| f.fault == fault_code::NONE), "no fault anywhere");
    assert!(daemon.log_text().contains("the plant shut down: holding the safe state"), "{}", daemon.log_text());
    drop((daemon, plant1, plant2, node));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}
