//! `rtarm record` against a real timer-paced run (daemon and plant-sim over iceoryx2):
//! it records every telemetry message of the run into rotated MCAP files, leaves at the
//! FINAL message so the controller can exit, and a recorder killed with SIGKILL mid-run
//! changes nothing for the controller (no fault, telemetry and control go on, exit 0).

use rtarm_ipc::{clock, open_node, Inbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_protocol::{telemetry_flags, Instance, Telemetry};
use rtarm_scenario::ipc_run::{daemon_config, locate_binary, plant_config};
use rtarm_scenario::mcap_log::read_mcap;
use rtarm_scenario::record::recorded_files;
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain, Proc};
use std::process::{Command, Stdio};
use std::time::Duration;

/// Timer-paced runs pin to the same CPUs at SCHED_FIFO: one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// `rtarm record` on the domain: given by flags, or (`config`) by the [ipc] section of a
/// daemon config file, as the systemd unit does.
fn start_recorder(d: &Domain, out: &std::path::Path, config: Option<&std::path::Path>, extra: &[&str]) -> Proc {
    let rtarm = locate_binary("RTARM_BIN", "rtarm").expect("rtarm is built");
    let log = d.work.path().join("record.log");
    let f = std::fs::File::create(&log).unwrap();
    let mut cmd = Command::new(rtarm);
    cmd.args(["-v", "record"]);
    match config {
        Some(c) => cmd.arg("--config").arg(c),
        None => cmd.args(["--instance", &d.instance, "--iceoryx2-prefix", &d.prefix]).arg("--iceoryx2-root").arg(d.root.path()),
    };
    let child = cmd
        .arg("--out")
        .arg(out)
        .args(extra)
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .stdin(Stdio::null())
        .spawn()
        .expect("rtarm record starts");
    Proc { child, log }
}

#[test]
fn a_recorder_records_every_message_of_a_timer_run_into_rotated_files_and_leaves_at_its_end() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let d = Domain::new("record_run");
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(Some(3.5));
    let out = d.work.path().join("rec");
    let mut rec = start_recorder(&d, &out, None, &["--one-run", "--rotate-s", "1"]);
    std::thread::sleep(Duration::from_millis(500)); // subscribed before the controller starts
    let mut plant = spawn(&d, &o.plant_bin, "plant", &plant_config(&s, &o));
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon", &daemon_config(&s, &o));
    let (ds, ps) = (daemon.wait(Duration::from_secs(30)), plant.wait(Duration::from_secs(30)));
    let rs = rec.wait(Duration::from_secs(10));
    let logs = format!("daemon:\n{}\nplant:\n{}\nrecord:\n{}", daemon.log_text(), plant.log_text(), rec.log_text());
    assert!(ds.success() && ps.success() && rs.success(), "daemon {ds}, plant {ps}, recorder {rs}\n{logs}");
    // The controller did not wait for its recorder at exit: it left after FINAL.
    assert!(!daemon.log_text().contains("telemetry subscribers still connected"), "{logs}");
    let files = recorded_files(&out).unwrap();
    assert!(files.len() >= 3, "rotated every second: {files:?}\n{logs}");
    let mut seqs = Vec::new();
    for f in &files {
        let c = read_mcap(f).unwrap_or_else(|e| panic!("{}: {e:#}", f.display()));
        assert_eq!(c.telemetry.len(), c.joint_states.len());
        assert_eq!(c.metadata["instance"], d.instance.as_str());
        seqs.extend(c.telemetry.iter().map(|t| t.header.seq));
    }
    let ticks = (3.5f64 * 1000.0).round() as u64 + 1;
    assert_eq!(seqs, (0..ticks).collect::<Vec<_>>(), "every message once, in order, across the files");
    assert!(rec.log_text().contains(&format!("recorded {ticks} telemetry messages of 1 run(s) into {} file(s)", files.len())), "{logs}");
    assert!(rec.log_text().contains("0 missed (gaps)"), "{logs}");
    drop((rec, daemon, plant));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

#[test]
fn a_recorder_killed_mid_run_changes_nothing_for_the_controller() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let d = Domain::new("record_kill");
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(Some(3.0));
    let out = d.work.path().join("rec");
    // The test's own subscriber sees the whole run.
    let node = open_node(&d.ipc(), "test-monitor").unwrap();
    let inst = Instance::new(&d.instance).unwrap();
    let tel = Inbox::<Telemetry>::open(&node, &inst.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Spin, 0).unwrap();
    let dc = daemon_config(&s, &o);
    let cfg = d.work.path().join("recorder-daemon.toml");
    std::fs::write(&cfg, toml::to_string(&dc).unwrap()).unwrap();
    let rec = start_recorder(&d, &out, Some(&cfg), &[]);
    std::thread::sleep(Duration::from_millis(500));
    let mut plant = spawn(&d, &o.plant_bin, "plant", &plant_config(&s, &o));
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon", &dc);
    let mut frames: Vec<Telemetry> = Vec::new();
    let end = clock::now_ns() + 30_000_000_000;
    let mut killed = false;
    while let Received::Message(m) = tel.recv_until(end, None).unwrap() {
        frames.push(m);
        if !killed && m.t_s >= 1.5 {
            rec.signal(9);
            killed = true;
        }
        if m.flags & telemetry_flags::FINAL != 0 {
            break;
        }
    }
    drop(tel);
    let (ds, ps) = (daemon.wait(Duration::from_secs(20)), plant.wait(Duration::from_secs(20)));
    let logs = format!("daemon:\n{}\nplant:\n{}\nrecord:\n{}", daemon.log_text(), plant.log_text(), rec.log_text());
    assert!(killed, "the run reached 1.5 s\n{logs}");
    assert!(ds.success() && ps.success(), "daemon {ds}, plant {ps}\n{logs}");
    // Telemetry and control went on through the kill: every tick, no fault, no gap.
    assert_eq!(frames.len(), 3001, "{logs}");
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.header.seq, k as u64);
        assert_eq!(f.fault, 0, "tick {k} recorded fault {}\n{logs}", f.fault);
    }
    assert_eq!(frames.last().unwrap().fault_count, 0);
    // It had found the domain from the config file and was recording: its (unfinished) file.
    assert_eq!(recorded_files(&out).unwrap().len(), 1, "{logs}");
    drop((rec, daemon, plant, node));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

#[test]
fn a_recorder_left_running_records_two_runs_into_two_files_and_stops_on_sigterm() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let d = Domain::new("record_two_runs");
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(Some(1.0));
    let out = d.work.path().join("rec");
    let mut rec = start_recorder(&d, &out, None, &[]);
    std::thread::sleep(Duration::from_millis(500));
    for run in 0..2 {
        if run == 1 {
            // The recorder subscribes again 2.5 s after the first run's FINAL message.
            std::thread::sleep(Duration::from_millis(3500));
        }
        let mut plant = spawn(&d, &o.plant_bin, &format!("plant{run}"), &plant_config(&s, &o));
        let mut daemon = spawn(&d, &o.daemon_bin, &format!("daemon{run}"), &daemon_config(&s, &o));
        let (ds, ps) = (daemon.wait(Duration::from_secs(20)), plant.wait(Duration::from_secs(20)));
        assert!(ds.success() && ps.success(), "run {run}: daemon {ds}: {}\nplant {ps}: {}\nrecord: {}", daemon.log_text(), plant.log_text(), rec.log_text());
        assert!(!daemon.log_text().contains("telemetry subscribers still connected"), "run {run}: the recorder held the controller up:\n{}", daemon.log_text());
    }
    rec.signal(15);
    let rs = rec.wait(Duration::from_secs(10));
    assert!(rs.success(), "recorder {rs}: {}", rec.log_text());
    let files = recorded_files(&out).unwrap();
    assert_eq!(files.len(), 2, "{files:?}\n{}", rec.log_text());
    for f in &files {
        let c = read_mcap(f).unwrap_or_else(|e| panic!("{}: {e:#}", f.display()));
        assert_eq!(c.telemetry.iter().map(|t| t.header.seq).collect::<Vec<_>>(), (0..1001).collect::<Vec<_>>(), "{}", f.display());
        assert_ne!(c.telemetry.last().unwrap().flags & telemetry_flags::FINAL, 0);
    }
    assert!(rec.log_text().contains("recorded 2002 telemetry messages of 2 run(s) into 2 file(s)"), "{}", rec.log_text());
    drop(rec);
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}
