//! One run per instance (issue 12): a second daemon, or a second `rtarm run`,
//! on an instance in use is refused naming the PID that holds it, before it
//! touches a service; nothing is left in the domain afterwards.

use rtarm_ipc::Pacing;
use rtarm_scenario::ipc_run::{daemon_config, locate_binary};
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain};
use std::process::Command;
use std::time::{Duration, Instant};

/// A daemon that waits for a plant that never comes (holding the instance).
fn waiting_daemon(d: &Domain) -> (rtarm_system_tests::Proc, std::path::PathBuf) {
    let o = ipc_options(d, Pacing::Fast);
    let mut dc = daemon_config(&paper_scenario(None), &o);
    dc.timing.startup_timeout_ms = 60_000;
    let daemon = spawn(d, &o.daemon_bin, "daemon-a", &dc);
    let lock = rtarm_ipc::instance_lock::lock_path(&d.ipc(), "rtarm-daemon").unwrap();
    let until = Instant::now() + Duration::from_secs(10);
    while !std::fs::read_to_string(&lock).is_ok_and(|pid| pid == daemon.child.id().to_string()) {
        assert!(Instant::now() < until, "the first daemon took the lock {}:\n{}", lock.display(), daemon.log_text());
        std::thread::sleep(Duration::from_millis(5));
    }
    (daemon, lock)
}

#[test]
fn a_second_daemon_on_the_instance_is_refused_naming_the_first_ones_pid() {
    let d = Domain::new("instance_daemon");
    let (mut first, lock) = waiting_daemon(&d);
    let o = ipc_options(&d, Pacing::Fast);
    let dc = daemon_config(&paper_scenario(None), &o);
    let mut second = spawn(&d, &o.daemon_bin, "daemon-b", &dc);
    let st = second.wait(Duration::from_secs(10));
    assert_eq!(st.code(), Some(1), "{}", second.log_text());
    let want = format!(
        "rtarm-daemon: error: instance {} is in use by PID {} (rtarm-daemon; lock file {})",
        d.instance,
        first.child.id(),
        lock.display()
    );
    assert!(second.log_text().contains(&want), "expected {want:?} in:\n{}", second.log_text());
    first.signal(15);
    assert!(first.wait(Duration::from_secs(10)).success(), "{}", first.log_text());
    assert!(!lock.exists(), "the lock file goes with its holder");
    drop((first, second));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

#[test]
fn rtarm_run_on_an_instance_in_use_is_refused_before_it_starts_anything() {
    let d = Domain::new("instance_run");
    let (mut first, lock) = waiting_daemon(&d);
    let rtarm = locate_binary("RTARM_BIN", "rtarm").expect("rtarm is built");
    let out_dir = d.work.path().join("out");
    let out = Command::new(rtarm)
        .args(["run", "--pacing", "fast", "--instance", &d.instance, "--iceoryx2-prefix", &d.prefix])
        .arg("--iceoryx2-root")
        .arg(d.root.path())
        .arg("--out")
        .arg(&out_dir)
        .output()
        .expect("rtarm runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let want = format!("instance {} is in use by PID {} (rtarm-daemon; lock file {})", d.instance, first.child.id(), lock.display());
    assert!(stderr.contains(&want), "expected {want:?} in:\n{stderr}");
    // Nothing was started or recorded.
    assert!(!out_dir.join("paper-ks2").join("telemetry.rtlog").exists());
    first.signal(15);
    assert!(first.wait(Duration::from_secs(10)).success(), "{}", first.log_text());
    drop(first);
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

#[test]
fn a_state_monitor_started_before_the_controller_does_not_break_the_start() {
    use rtarm_ipc::{open_node, Inbox, PubSubSettings, WakeStrategy};
    use rtarm_protocol::{Instance, JointState};
    use rtarm_scenario::ipc_run::plant_config;
    let d = Domain::new("early_monitor");
    let o = ipc_options(&d, Pacing::Fast);
    let s = paper_scenario(Some(0.999));
    let dc = daemon_config(&s, &o);
    let pc = plant_config(&s, &o);
    // A monitor reads the plant's states before any controller exists.
    let inst = Instance::new(&d.instance).unwrap();
    let node = open_node(&d.ipc(), "early-monitor").unwrap();
    let states = Inbox::<JointState>::open(&node, &inst.state_service(), None, PubSubSettings::LOCKSTEP, WakeStrategy::Spin, 0).unwrap();
    let mut plant = spawn(&d, &o.plant_bin, "plant", &pc);
    std::thread::sleep(Duration::from_millis(1000));
    // The plant has not started the run for the monitor: no state yet.
    assert!(states.try_recv().unwrap().is_none(), "the plant published a state before a controller came");
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon", &dc);
    let (ds, ps) = (daemon.wait(Duration::from_secs(20)), plant.wait(Duration::from_secs(20)));
    assert!(ds.success() && ps.success(), "daemon {ds}: {}\nplant {ps}: {}", daemon.log_text(), plant.log_text());
    assert!(daemon.log_text().contains("ticks=1000"), "the whole run was controlled:\n{}", daemon.log_text());
    drop((states, node, daemon, plant));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}
