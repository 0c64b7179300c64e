//! Service-manager notifications (`sd_notify`) of the real binaries: each test
//! binds a unix datagram socket, starts `rtarm-daemon` / `rtarm-plant-sim` with
//! `NOTIFY_SOCKET` pointing to it (and `WATCHDOG_USEC` where the watchdog is
//! tested), as systemd would, and checks what arrives and when:
//!
//! * the daemon sends `READY=1` only after its first good control cycle (after
//!   the first control command is published: its stamp precedes the datagram),
//!   never while it waits for a plant;
//! * the plant sends `READY=1` once it serves, before any controller exists;
//! * both send `STOPPING=1` when they stop, after `READY=1`, once;
//! * `WATCHDOG=1` goes out while the daemon's loop goes round, also while it
//!   holds the safe state without a plant, and stops while the loop is stuck
//!   in a tick.

use rtarm_ipc::{open_node, Inbox, Pacing, PubSubSettings, RealtimeConfig, Received, WakeStrategy};
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_protocol::{command_mode, Instance, TorqueCommand};
use rtarm_system_tests::{ipc_options, paper_scenario, Domain, Proc};
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const SIGTERM: i32 = 15;
const SIGKILL: i32 = 9;

/// One datagram: when it arrived (CLOCK_MONOTONIC ns, the clock the binaries
/// stamp their messages with) and its text.
#[derive(Debug, Clone)]
struct Note {
    at_ns: u64,
    text: String,
}

impl Note {
    fn has(&self, line: &str) -> bool {
        self.text.lines().any(|l| l == line)
    }
}

/// The service manager's end: a bound datagram socket read by a thread that
/// timestamps every datagram on arrival.
struct NotifySocket {
    path: std::path::PathBuf,
    notes: Arc<Mutex<Vec<Note>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl NotifySocket {
    fn bind(dir: &Path, name: &str) -> Self {
        let path = dir.join(name);
        let sock = UnixDatagram::bind(&path).unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        let notes = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (n, s) = (notes.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while !s.load(Ordering::Relaxed) {
                if let Ok(len) = sock.recv(&mut buf) {
                    let at_ns = rtarm_ipc::clock::now_ns();
                    n.lock().unwrap().push(Note { at_ns, text: String::from_utf8_lossy(&buf[..len]).into_owned() });
                }
            }
        });
        Self { path, notes, stop, thread: Some(thread) }
    }

    fn notes(&self) -> Vec<Note> {
        self.notes.lock().unwrap().clone()
    }

    /// Waits until a datagram with the line `line` has arrived.
    fn wait_for(&self, line: &str, limit: Duration) -> Option<Note> {
        let end = std::time::Instant::now() + limit;
        loop {
            if let Some(n) = self.notes().into_iter().find(|n| n.has(line)) {
                return Some(n);
            }
            if std::time::Instant::now() > end {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn count(&self, line: &str) -> usize {
        self.notes().iter().filter(|n| n.has(line)).count()
    }
}

impl Drop for NotifySocket {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// As the harness's `spawn`, with extra environment variables.
fn spawn_env(d: &Domain, bin: &Path, name: &str, config: &impl serde::Serialize, env: &[(&str, &str)]) -> Proc {
    let cfg_path = d.work.path().join(format!("{name}.toml"));
    std::fs::write(&cfg_path, toml::to_string(config).expect("config serialises")).unwrap();
    let log = d.work.path().join(format!("{name}.log"));
    let mut cmd = std::process::Command::new(bin);
    cmd.arg("--config").arg(&cfg_path).args(rtarm_system_tests::test_hook_flag(&cfg_path)).env("RUST_LOG", "info").env_remove("NOTIFY_SOCKET").env_remove("WATCHDOG_USEC");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let child = cmd
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", bin.display()));
    Proc { child, log }
}

/// Configs of an unbounded timer-paced run in `d`, as plain processes (no
/// SCHED_FIFO: the watchdog test spins inside a tick for seconds).
fn configs(d: &Domain) -> (rtarm_daemon::runtime::DaemonConfig, rtarm_plant_sim::config::PlantSimConfig, rtarm_scenario::ipc_run::IpcRunOptions) {
    let o = ipc_options(d, Pacing::Timer);
    let s = paper_scenario(None);
    let mut dc = daemon_config(&s, &o);
    dc.run.ticks = None;
    dc.realtime = RealtimeConfig::default();
    dc.timing.startup_timeout_ms = 20_000;
    let mut pc = plant_config(&s, &o);
    pc.run.ticks = None;
    pc.realtime = RealtimeConfig::default();
    pc.timing.startup_timeout_ms = 20_000;
    (dc, pc, o)
}

/// Order and multiplicity of READY/STOPPING: one each, READY first, nothing after STOPPING.
fn check_ready_then_stopping(notes: &[Note], who: &str) {
    let ready: Vec<usize> = (0..notes.len()).filter(|&i| notes[i].has("READY=1")).collect();
    let stopping: Vec<usize> = (0..notes.len()).filter(|&i| notes[i].has("STOPPING=1")).collect();
    assert_eq!(ready.len(), 1, "{who}: one READY=1: {notes:#?}");
    assert_eq!(stopping.len(), 1, "{who}: one STOPPING=1: {notes:#?}");
    assert!(ready[0] < stopping[0], "{who}: READY=1 before STOPPING=1: {notes:#?}");
    assert!(notes[stopping[0] + 1..].is_empty(), "{who}: nothing after STOPPING=1: {notes:#?}");
    assert!(notes[stopping[0]].has("STATUS=stopping"), "{notes:#?}");
}

#[test]
fn daemon_is_ready_only_after_its_first_control_cycle_and_stopping_when_it_stops() {
    let d = Domain::new("notify_daemon");
    let (dc, mut pc, o) = configs(&d);
    // The plant ends the run after 1000 states; the daemon stops on its last state.
    pc.run.ticks = Some(1000);
    let sock = NotifySocket::bind(d.work.path(), "daemon-notify.sock");
    let mut daemon = spawn_env(&d, &o.daemon_bin, "daemon", &dc, &[("NOTIFY_SOCKET", sock.path.to_str().unwrap())]);

    // No plant yet: the daemon says what it waits for, and is not ready.
    let waiting = sock.wait_for(&format!("STATUS=waiting for the plant on rtarm/{}/plant/state", d.instance), Duration::from_secs(5));
    assert!(waiting.is_some(), "no waiting status: {:#?}\n{}", sock.notes(), daemon.log_text());
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(sock.count("READY=1"), 0, "READY=1 before any plant: {:#?}", sock.notes());

    // The first control command's stamp (taken just before it is sent) precedes READY=1.
    let instance = Instance::new(&d.instance).unwrap();
    let node = open_node(&d.ipc(), "test-command-tap").unwrap();
    let commands = Inbox::<TorqueCommand>::open(
        &node,
        &instance.command_service(),
        Some(&instance.command_event()),
        PubSubSettings::LOCKSTEP,
        WakeStrategy::Event,
        0,
    )
    .unwrap();
    let mut plant = spawn_env(&d, &o.plant_bin, "plant", &pc, &[]);
    let first_control = loop {
        match commands.recv_until(rtarm_ipc::clock::now_ns() + 10_000_000_000, None).unwrap() {
            Received::Message(c) if c.mode == command_mode::CONTROL => break c,
            Received::Message(_) => {}
            other => panic!("no control command within 10 s ({other:?}); daemon log:\n{}", daemon.log_text()),
        }
    };
    drop(commands);
    let ready = sock.wait_for("READY=1", Duration::from_secs(5)).unwrap_or_else(|| panic!("no READY=1: {:#?}", sock.notes()));
    assert!(
        ready.at_ns > first_control.header.stamp_ns,
        "READY=1 arrived at {} ns, before the first control command was sent at {} ns",
        ready.at_ns,
        first_control.header.stamp_ns
    );
    assert!(ready.has(&format!("STATUS=controlling rtarm/{} at 1000 Hz, timer pacing", d.instance)), "{ready:?}");

    let ds = daemon.wait(Duration::from_secs(20));
    let ps = plant.wait(Duration::from_secs(10));
    assert!(ds.success() && ps.success(), "daemon {ds}:\n{}\nplant {ps}:\n{}", daemon.log_text(), plant.log_text());
    let notes = sock.notes();
    check_ready_then_stopping(&notes, "daemon");
    assert_eq!(sock.count("WATCHDOG=1"), 0, "no WatchdogSec, no pings: {notes:#?}");
    drop((daemon, plant, node, sock));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

#[test]
fn plant_is_ready_before_any_controller_and_stopping_on_sigterm() {
    let d = Domain::new("notify_plant");
    let (dc, pc, o) = configs(&d);
    let sock = NotifySocket::bind(d.work.path(), "plant-notify.sock");
    let mut plant = spawn_env(&d, &o.plant_bin, "plant", &pc, &[("NOTIFY_SOCKET", sock.path.to_str().unwrap())]);
    // Ready with no controller at all: the daemon's unit is ordered after this one.
    let ready = sock.wait_for("READY=1", Duration::from_secs(10)).unwrap_or_else(|| panic!("no READY=1: {:#?}\n{}", sock.notes(), plant.log_text()));
    assert!(ready.has(&format!("STATUS=serving rtarm/{} at 1000 Hz, timer pacing", d.instance)), "{ready:?}");
    let mut daemon = spawn_env(&d, &o.daemon_bin, "daemon", &dc, &[]);
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(sock.count("STOPPING=1"), 0, "{:#?}", sock.notes());
    plant.signal(SIGTERM);
    let ps = plant.wait(Duration::from_secs(10));
    let ds = daemon.wait(Duration::from_secs(10));
    assert!(ds.success() && ps.success(), "daemon {ds}:\n{}\nplant {ps}:\n{}", daemon.log_text(), plant.log_text());
    assert!(plant.log_text().contains("end=Signal"), "{}", plant.log_text());
    check_ready_then_stopping(&sock.notes(), "plant");
    drop((daemon, plant, sock));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

/// Largest gap between consecutive `WATCHDOG=1` datagrams that arrived within
/// [from_ns, to_ns], in ms, and how many arrived there.
fn watchdog_pings(notes: &[Note], from_ns: u64, to_ns: u64) -> (u64, usize) {
    let at: Vec<u64> = notes.iter().filter(|n| n.has("WATCHDOG=1") && n.at_ns >= from_ns && n.at_ns <= to_ns).map(|n| n.at_ns).collect();
    let max_gap = at.windows(2).map(|w| (w[1] - w[0]) / 1_000_000).max().unwrap_or(u64::MAX);
    (max_gap, at.len())
}

#[test]
fn watchdog_pings_while_the_loop_goes_round_holding_included_and_not_while_it_hangs() {
    let d = Domain::new("notify_watchdog");
    let (mut dc, pc, o) = configs(&d);
    // W = 1 s: a check every 500 ms. The hold loop goes round every 200 ms.
    dc.timing.peer_timeout_ms = 200;
    // Tick 1500 hangs inside the tick (busy) for 4 s: the loop does not go round.
    dc.test_hooks.late_tick = Some(1500);
    dc.test_hooks.late_by_us = 4_000_000;
    let sock = NotifySocket::bind(d.work.path(), "daemon-notify.sock");
    let mut plant = spawn_env(&d, &o.plant_bin, "plant", &pc, &[]);
    let mut daemon = spawn_env(
        &d,
        &o.daemon_bin,
        "daemon",
        &dc,
        &[("NOTIFY_SOCKET", sock.path.to_str().unwrap()), ("WATCHDOG_USEC", "1000000")],
    );
    let ready = sock.wait_for("READY=1", Duration::from_secs(10)).unwrap_or_else(|| panic!("no READY=1: {:#?}\n{}", sock.notes(), daemon.log_text()));
    // Run through the hang (1.5 s + 4 s) and 2 s past it, then kill the plant:
    // the daemon holds the safe state, its loop waiting 200 ms at a time.
    std::thread::sleep(Duration::from_millis(7500));
    let killed_ns = rtarm_ipc::clock::now_ns();
    plant.signal(SIGKILL);
    let _ = plant.wait(Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(3500));
    let stop_ns = rtarm_ipc::clock::now_ns();
    daemon.signal(SIGTERM);
    let ds = daemon.wait(Duration::from_secs(10));
    let log = daemon.log_text();
    assert!(ds.success(), "daemon {ds}:\n{log}");
    assert!(log.contains("holding the safe state"), "the daemon held after the plant was killed:\n{log}");
    let notes = sock.notes();

    // While the loop hung in tick 1500 no ping went out for at least 3 s (the
    // 4-s hang less up to one check interval at each end); systemd, with
    // WatchdogSec=1s, would have restarted it.
    let (gap_running, n_running) = watchdog_pings(&notes, ready.at_ns, killed_ns);
    assert!(gap_running >= 3000, "largest gap before the kill {gap_running} ms ({n_running} pings): {notes:#?}\n{log}");
    // Held without a plant: pings every check (500 ms), never 1 s apart.
    let (gap_holding, n_holding) = watchdog_pings(&notes, killed_ns + 500_000_000, stop_ns);
    assert!(n_holding >= 4 && gap_holding < 1000, "while holding: {n_holding} pings, largest gap {gap_holding} ms: {notes:#?}");
    // After the hang, before the kill: the loop runs and pings resume.
    let hang_end = notes
        .iter()
        .filter(|n| n.has("WATCHDOG=1") && n.at_ns < killed_ns)
        .map(|n| n.at_ns)
        .collect::<Vec<_>>()
        .windows(2)
        .find(|w| w[1] - w[0] >= 3_000_000_000)
        .map(|w| w[1])
        .expect("the hang's gap");
    let (gap_after, n_after) = watchdog_pings(&notes, hang_end, killed_ns);
    eprintln!(
        "WATCHDOG=1 pings: running {n_running} (largest gap {gap_running} ms, the hang), after the hang {n_after} \
         (largest gap {gap_after} ms), holding {n_holding} (largest gap {gap_holding} ms)"
    );
    assert!(n_after >= 2 && gap_after < 1000, "after the hang: {n_after} pings, largest gap {gap_after} ms: {notes:#?}");
    check_ready_then_stopping(&notes, "daemon");
    drop((daemon, plant, sock));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}
