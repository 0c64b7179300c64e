//! SIGTERM/SIGINT stop both processes cleanly: the controller's last command is
//! the safe one, its last telemetry message is flagged FINAL, both exit 0, and
//! nothing of the iceoryx2 domain is left.

use rtarm_ipc::{open_node, Inbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_protocol::{fault_code, telemetry_flags, Instance, Telemetry};
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain};
use std::time::Duration;

const SIGINT: i32 = 2;
const SIGTERM: i32 = 15;

/// Starts both processes without a tick limit, records telemetry for `run_for`,
/// signals `victim` and returns (daemon exit, plant exit, frames, daemon log, plant log).
fn run_and_signal(victim: &str, sig: i32) -> (std::process::ExitStatus, std::process::ExitStatus, Vec<Telemetry>, String, String) {
    let d = Domain::new(&format!("stop_{victim}_{sig}"));
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(None);
    let mut dc = daemon_config(&s, &o);
    dc.run.ticks = None;
    let mut pc = plant_config(&s, &o);
    pc.run.ticks = None;
    let instance = Instance::new(&d.instance).unwrap();
    let node = open_node(&d.ipc(), "test-recorder").unwrap();
    let tel = Inbox::<Telemetry>::open(&node, &instance.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Event, 0).unwrap();
    let mut plant = spawn(&d, &o.plant_bin, "plant", &pc);
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon", &dc);
    let mut frames = Vec::new();
    let start = std::time::Instant::now();
    let mut signalled = false;
    let mut tel = Some(tel);
    while let Some(inbox) = &tel {
        match inbox.recv_until(rtarm_ipc::clock::now_ns() + 5_000_000_000, None).unwrap() {
            Received::Message(m) => {
                frames.push(m);
                if m.flags & telemetry_flags::FINAL != 0 {
                    tel = None; // a recorder leaves after FINAL; the daemon waits for that
                }
            }
            other => panic!("no telemetry within 5 s ({other:?}); daemon log:\n{}", daemon.log_text()),
        }
        if !signalled && start.elapsed() > Duration::from_millis(700) {
            match victim {
                "daemon" => daemon.signal(sig),
                _ => plant.signal(sig),
            }
            signalled = true;
        }
    }
    let ds = daemon.wait(Duration::from_secs(5));
    let ps = plant.wait(Duration::from_secs(5));
    let (dl, pl) = (daemon.log_text(), plant.log_text());
    drop((daemon, plant, node));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
    (ds, ps, frames, dl, pl)
}

fn check_final(frames: &[Telemetry]) {
    let last = frames.last().expect("telemetry arrived");
    assert_ne!(last.flags & telemetry_flags::FINAL, 0, "last message is FINAL");
    assert_ne!(last.flags & telemetry_flags::SAFE_COMMAND, 0, "the stop is recorded as the safe command");
    assert_eq!(last.fault, fault_code::NONE);
    assert_eq!(last.tau, [0.0; 3]);
    // Every tick before it arrived: sequence numbers 0..n without a gap.
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.header.seq, k as u64);
    }
    assert!(frames.len() > 100, "ran for a while: {} ticks", frames.len());
}

#[test]
fn sigterm_to_the_daemon_stops_both_cleanly() {
    let (ds, ps, frames, dl, pl) = run_and_signal("daemon", SIGTERM);
    assert!(ds.success() && ps.success(), "daemon {ds}:\n{dl}\nplant {ps}:\n{pl}");
    check_final(&frames);
    assert!(dl.contains("end=Signal"), "{dl}");
    assert!(pl.contains("end=ControllerShutdown"), "{pl}");
}

#[test]
fn sigint_to_the_plant_stops_both_cleanly() {
    let (ds, ps, frames, dl, pl) = run_and_signal("plant", SIGINT);
    assert!(ds.success() && ps.success(), "daemon {ds}:\n{dl}\nplant {ps}:\n{pl}");
    check_final(&frames);
    assert!(pl.contains("end=Signal"), "{pl}");
    assert!(dl.contains("end=PlantShutdown"), "{dl}");
}
