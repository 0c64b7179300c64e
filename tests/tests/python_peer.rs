//! The real `rtarm-daemon` against the Python plant driver
//! (`drivers/python/rtarm_plant.py`) over iceoryx2: the Python peer speaks the
//! same wire contract, lockstep and watchdog as `rtarm-plant-sim`, and its
//! arithmetic follows the Rust plant's, so the paper scenario gives the
//! in-process reference's trajectory. Every test checks /dev/shm residue.
//!
//! The Python environment is a venv under the target directory built on first
//! use (`rtarm_system_tests::python`); without Python or network these tests
//! fail, they are not skipped.

use iceoryx2::prelude::ZeroCopySend;
use rtarm_ipc::{clock, open_node, Inbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_scenario::log_trace::sample_from_wire;
use rtarm_scenario::runner::{self, Trace};
use rtarm_scenario::summary::Summary;
use rtarm_protocol::{state_status, telemetry_flags, Header, Instance, JointState, TorqueCommand};
use rtarm_conformance::{self as conformance, check, ConformanceOptions, Report};
use rtarm_system_tests::python::{
    driver_command, driver_script, python, record_python_run, spawn_python_plant, spawn_python_plant_file,
};
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain, Recorded};
use std::time::{Duration, Instant};

/// The runs with real processes one after the other: on a 2-core machine two
/// spinning lockstep pairs at once would only measure each other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Tolerance on the trajectory against the in-process reference, rad and rad/s.
/// The port keeps nalgebra's order of operations, so the runs agree bit for bit
/// on one machine (the test reports it); the tolerance is what the contract
/// with the Python peer promises.
const TRAJECTORY_TOL: f64 = 1e-9;

/// Largest |theta| and |theta_dot| differences between a run and the reference,
/// and the number of ticks that are bit-identical (every field of the sample).
fn compare(frames: &[rtarm_protocol::Telemetry], reference: &Trace) -> (f64, f64, usize) {
    let (mut dth, mut dtd, mut identical) = (0.0f64, 0.0f64, 0usize);
    for (w, r) in frames.iter().zip(&reference.samples) {
        let s = sample_from_wire(w);
        dth = dth.max((s.plant.theta - r.plant.theta).amax());
        dtd = dtd.max((s.plant.theta_dot - r.plant.theta_dot).amax());
        identical += usize::from(format!("{s:?}") == format!("{r:?}"));
    }
    (dth, dtd, identical)
}

/// The outcome every complete run must have: both processes exit 0, one
/// telemetry message per tick, none of them a fault or a safe command, every
/// state with no status bit, the last message FINAL, sequence numbers 0, 1, ...
fn assert_clean_run(r: &Recorded, ticks: u64) {
    let logs = || format!("daemon log:\n{}\nplant log:\n{}", r.daemon_log, r.plant_log);
    assert!(r.daemon.success(), "daemon exit {}; {}", r.daemon, logs());
    assert!(r.plant.success(), "python plant exit {}; {}", r.plant, logs());
    assert_eq!(r.frames.len() as u64, ticks, "one telemetry message per tick; {}", logs());
    for (k, f) in r.frames.iter().enumerate() {
        assert_eq!((f.fault, f.flags & telemetry_flags::SAFE_COMMAND), (0, 0), "tick {k} faulted: {f:?}");
        assert_eq!(f.state_status, 0, "tick {k}: state status bits {:#x}", f.state_status);
        assert_eq!((f.header.seq, f.state_seq), (k as u64, k as u64), "sequence numbers of tick {k}");
    }
    assert_ne!(r.frames.last().unwrap().flags & telemetry_flags::FINAL, 0, "the last message is FINAL");
    assert_eq!(r.frames.last().unwrap().resyncs, 0);
}

/// Runs scenario `s` with `pacing`: the real daemon against the Python peer.
fn run_against_python(d: &Domain, s: &rtarm_scenario::scenario::Scenario, pacing: Pacing) -> (Recorded, f64) {
    let o = ipc_options(d, pacing);
    let dc = daemon_config(s, &o);
    let pc = plant_config(s, &o);
    let started = Instant::now();
    let r = record_python_run(d, &dc, &pc, &[]);
    (r, started.elapsed().as_secs_f64())
}

#[test]
fn python_peer_layout_version_type_names_and_settings_equal_rtarm_protocol() {
    use rtarm_protocol::{event_service as ev, lockstep_service as ls, PROTOCOL_VERSION};
    use std::mem::{align_of, offset_of, size_of};
    // The constant, as written in the file (one definition, `PROTOCOL_VERSION = N`).
    let text = std::fs::read_to_string(driver_script()).unwrap();
    let defs: Vec<u32> = text
        .lines()
        .filter_map(|l| l.strip_prefix("PROTOCOL_VERSION = "))
        .map(|v| v.trim().parse().expect("PROTOCOL_VERSION = <integer>"))
        .collect();
    assert_eq!(defs, vec![PROTOCOL_VERSION], "PROTOCOL_VERSION in {}", driver_script().display());

    // What the Python module itself reports (ctypes sizes and offsets).
    let code = format!(
        "import sys, json; sys.path.insert(0, {:?}); import rtarm_plant; print(json.dumps(rtarm_plant.layout()))",
        driver_script().parent().unwrap().display().to_string()
    );
    let out = std::process::Command::new(python()).env("PYTHONDONTWRITEBYTECODE", "1").arg("-c").arg(&code).output().unwrap();
    assert!(out.status.success(), "python -c layout(): {}", String::from_utf8_lossy(&out.stderr));
    let l: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(l["PROTOCOL_VERSION"], PROTOCOL_VERSION);

    let check = |name: &str, type_name: &str, size: usize, align: usize, offsets: &[(&str, usize)]| {
        let m = &l["messages"][name];
        assert_eq!(m["type_name"], type_name, "{name}: iceoryx2 type name");
        assert_eq!(m["size"], size, "{name}: size");
        assert_eq!(m["align"], align, "{name}: alignment");
        let py_fields = m["offsets"].as_object().unwrap();
        assert_eq!(py_fields.len(), offsets.len(), "{name}: fields {py_fields:?}");
        for (field, off) in offsets {
            assert_eq!(m["offsets"][*field], *off, "{name}.{field}: offset");
        }
    };
    // SAFETY: type_name only returns the #[type_name] string.
    let tn = |f: unsafe fn() -> &'static str| unsafe { f() };
    check(
        "Header",
        tn(<Header as ZeroCopySend>::type_name),
        size_of::<Header>(),
        align_of::<Header>(),
        &[
            ("protocol_version", offset_of!(Header, protocol_version)),
            ("instance_id", offset_of!(Header, instance_id)),
            ("seq", offset_of!(Header, seq)),
            ("stamp_ns", offset_of!(Header, stamp_ns)),
        ],
    );
    check(
        "JointState",
        tn(<JointState as ZeroCopySend>::type_name),
        size_of::<JointState>(),
        align_of::<JointState>(),
        &[
            ("header", offset_of!(JointState, header)),
            ("t_s", offset_of!(JointState, t_s)),
            ("status", offset_of!(JointState, status)),
            ("session", offset_of!(JointState, session)),
            ("theta", offset_of!(JointState, theta)),
            ("theta_dot", offset_of!(JointState, theta_dot)),
            ("x", offset_of!(JointState, x)),
            ("x_dot", offset_of!(JointState, x_dot)),
        ],
    );
    check(
        "TorqueCommand",
        tn(<TorqueCommand as ZeroCopySend>::type_name),
        size_of::<TorqueCommand>(),
        align_of::<TorqueCommand>(),
        &[
            ("header", offset_of!(TorqueCommand, header)),
            ("state_seq", offset_of!(TorqueCommand, state_seq)),
            ("mode", offset_of!(TorqueCommand, mode)),
            ("flags", offset_of!(TorqueCommand, flags)),
            ("tau", offset_of!(TorqueCommand, tau)),
        ],
    );
    let s = &l["lockstep_service"];
    assert_eq!(s["subscriber_max_buffer_size"], ls::SUBSCRIBER_MAX_BUFFER_SIZE);
    assert_eq!(s["history_size"], ls::HISTORY_SIZE);
    assert_eq!(s["safe_overflow"], ls::SAFE_OVERFLOW);
    assert_eq!(s["max_publishers"], ls::MAX_PUBLISHERS);
    assert_eq!(s["max_subscribers"], ls::MAX_SUBSCRIBERS);
    assert_eq!(s["max_nodes"], ls::MAX_NODES);
    assert_eq!(s["subscriber_max_borrowed_samples"], ls::SUBSCRIBER_MAX_BORROWED_SAMPLES);
    let e = &l["event_service"];
    assert_eq!(e["max_notifiers"], ev::MAX_NOTIFIERS);
    assert_eq!(e["max_listeners"], ev::MAX_LISTENERS);
    assert_eq!(e["max_nodes"], ev::MAX_NODES);
}

#[test]
fn paper_scenario_fast_against_the_python_peer_equals_the_in_process_reference() {
    let _serial = serial();
    let d = Domain::new("py_fast_paper");
    let s = paper_scenario(None);
    let reference = runner::run(&s).unwrap();
    assert!(reference.fault.is_none());
    let (r, wall_s) = run_against_python(&d, &s, Pacing::Fast);
    assert_clean_run(&r, s.ticks());
    let (dth, dtd, identical) = compare(&r.frames, &reference);
    eprintln!(
        "python peer, fast pacing: {} ticks in {wall_s:.2} s ({:.0} ticks/s); against the in-process reference: \
         max |dtheta| = {dth:e} rad, max |dtheta_dot| = {dtd:e} rad/s, {identical} of {} ticks bit-identical",
        r.frames.len(),
        r.frames.len() as f64 / wall_s,
        r.frames.len()
    );
    assert!(dth <= TRAJECTORY_TOL && dtd <= TRAJECTORY_TOL, "trajectory differs: {dth:e} rad, {dtd:e} rad/s");
    // The paper's outcome, computed as the run's summary computes it.
    let trace = Trace { samples: r.frames.iter().map(sample_from_wire).collect(), phi_true: reference.phi_true, fault: None };
    let sum = Summary::new(&s, &trace);
    assert!(sum.completed, "{sum:?}");
    let e_last = sum.max_tracking_error_last_10s_m.unwrap();
    assert!(e_last < 0.5e-3, "max ||e|| over [35, 45] s = {e_last} m");
    assert_eq!(sum.joint_limit_violation_ticks, 0, "{sum:?}");
    assert!(r.plant_log.contains("plant stopped end=completed"), "{}", r.plant_log);
    d.assert_no_residue();
}

#[test]
fn timer_pacing_3_s_against_the_python_peer_with_the_deployed_iceoryx2_config_equals_the_in_process_reference() {
    let _serial = serial();
    let d = Domain::new("py_timer");
    let s = paper_scenario(Some(3.0));
    let reference = runner::run(&s).unwrap();
    // Both sides load the deployed iceoryx2 config file ([ipc] iceoryx2-config);
    // the test domain's root and prefix override its own.
    let o = ipc_options(&d, Pacing::Timer);
    let file = Some(rtarm_system_tests::python::workspace_root().join("deploy/iceoryx2/iceoryx2.toml"));
    let mut dc = daemon_config(&s, &o);
    dc.ipc.iceoryx2_config = file.clone();
    let mut pc = plant_config(&s, &o);
    pc.ipc.iceoryx2_config = file;
    let started = Instant::now();
    let r = record_python_run(&d, &dc, &pc, &[]);
    let wall_s = started.elapsed().as_secs_f64();
    assert_clean_run(&r, s.ticks());
    let (dth, dtd, identical) = compare(&r.frames, &reference);
    let misses = r.frames.last().unwrap().deadline_misses;
    eprintln!(
        "python peer, timer pacing 3 s: wall {wall_s:.2} s, {misses} deadline misses; max |dtheta| = {dth:e} rad, \
         max |dtheta_dot| = {dtd:e} rad/s, {identical} of {} ticks bit-identical",
        r.frames.len()
    );
    assert!(dth <= TRAJECTORY_TOL && dtd <= TRAJECTORY_TOL, "trajectory differs: {dth:e} rad, {dtd:e} rad/s");
    // 3 s on the controller's clock cannot take less wall time.
    assert!(wall_s >= 3.0, "wall {wall_s} s");
    d.assert_no_residue();
}

#[test]
fn daemon_killed_mid_run_the_python_peer_applies_the_safe_torque_and_latches_comm_lost() {
    let _serial = serial();
    const DEADLINE_MS: f64 = 50.0;
    const LATCH: u32 = 5;
    let d = Domain::new("py_watchdog");
    let mut o = ipc_options(&d, Pacing::Timer);
    o.daemon_rt = Default::default();
    o.plant_rt = Default::default();
    let s = paper_scenario(None);
    let mut dc = daemon_config(&s, &o);
    dc.run.ticks = None;
    let mut pc = plant_config(&s, &o);
    pc.run.ticks = None;
    pc.watchdog.deadline_ms = DEADLINE_MS;
    pc.watchdog.latch_after_misses = LATCH;
    let inst = Instance::new(&d.instance).unwrap();
    let node = open_node(&d.ipc(), "test-monitor").unwrap();
    let mut plant = spawn_python_plant(&d, "plant", &pc, &[]);
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon", &dc);
    let logs = |daemon: &rtarm_system_tests::Proc, plant: &rtarm_system_tests::Proc| {
        format!("daemon log:\n{}\npython plant log:\n{}", daemon.log_text(), plant.log_text())
    };
    // The state monitor subscribes once the daemon runs: a subscriber that came
    // first would count as "the controller" for the plant's start (docs/protocol.md,
    // Lockstep), and state 0 would go to it alone.
    let tel = Inbox::<rtarm_protocol::Telemetry>::open(&node, &inst.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Event, 0).unwrap();
    let mut ticks = 0;
    let start_by = clock::now_ns() + 20_000_000_000;
    while ticks < 10 {
        match tel.recv_until(start_by, None).unwrap() {
            Received::Message(_) => ticks += 1,
            other => panic!("the loop did not start ({other:?}); {}", logs(&daemon, &plant)),
        }
    }
    drop(tel);
    let states = Inbox::<JointState>::open(
        &node,
        &inst.state_service(),
        Some(&inst.state_event()),
        PubSubSettings::LOCKSTEP,
        WakeStrategy::Event,
        0,
    )
    .unwrap();
    let next = |until_ns: u64| match states.recv_until(until_ns, None).unwrap() {
        Received::Message(m) => Some((m, clock::now_ns())),
        _ => None,
    };
    // The loop runs under control: 300 states without a status bit.
    let mut controlled = 0;
    let start_by = clock::now_ns() + 20_000_000_000;
    while controlled < 300 {
        match next(start_by) {
            Some((m, _)) if m.status == 0 => controlled += 1,
            Some(_) => {}
            None => panic!("the loop did not run ({controlled} controlled states); {}", logs(&daemon, &plant)),
        }
    }
    daemon.signal(9);
    let killed_ns = clock::now_ns();
    let _ = daemon.wait(Duration::from_secs(5));
    // Every state from now on: the plant publishes one per deadline with the safe torque.
    let mut seen: Vec<(JointState, u64)> = Vec::new();
    while seen.iter().filter(|(m, _)| m.status & state_status::COMM_LOST != 0).count() < 3 {
        match next(clock::now_ns() + 2_000_000_000) {
            Some(x) => seen.push(x),
            None => panic!("no state for 2 s after the kill; seen {:?}; {}", seen.iter().map(|(m, _)| (m.header.seq, m.status)).collect::<Vec<_>>(), logs(&daemon, &plant)),
        }
        assert!(seen.len() < 10_000, "no COMM_LOST latch; {}", logs(&daemon, &plant));
    }
    let safe: Vec<&(JointState, u64)> = seen.iter().filter(|(m, _)| m.status & state_status::SAFE_TORQUE != 0).collect();
    let statuses: Vec<(u64, u32)> = safe.iter().map(|(m, _)| (m.header.seq, m.status)).collect();
    let first_ms = (safe[0].1 - killed_ns) as f64 / 1e6;
    // The first missed command costs at most one deadline after the kill (plus scheduling slack).
    assert!(first_ms <= DEADLINE_MS + 150.0, "first SAFE_TORQUE state {first_ms:.1} ms after the kill: {statuses:?}");
    // Consecutive sequence numbers, one per deadline, latched after LATCH misses in a row.
    assert!(safe.windows(2).all(|w| w[1].0.header.seq == w[0].0.header.seq + 1), "{statuses:?}");
    let gaps_ms: Vec<f64> = safe.windows(2).map(|w| (w[1].1 - w[0].1) as f64 / 1e6).collect();
    // One per deadline, never faster: the peer keeps an absolute deadline grid, so a late
    // wake-up (a loaded machine) is followed by a shorter interval, but the i-th state never
    // comes before the i-th deadline after the first (10 % slack).
    let since_first: Vec<f64> = safe.iter().map(|(_, t)| (t - safe[0].1) as f64 / 1e6).collect();
    assert!(
        since_first.iter().enumerate().all(|(i, t)| *t >= (i as f64 - 0.1) * DEADLINE_MS),
        "a state per deadline: intervals {gaps_ms:?}"
    );
    // Kept to the deadline, not to the kernel's jiffy-rounded socket timeout (up to 8 ms late at HZ = 250).
    let mut sorted = gaps_ms.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!(median <= DEADLINE_MS + 3.0, "median state interval {median:.2} ms for a {DEADLINE_MS} ms deadline: {gaps_ms:?}");
    let n_before_latch = safe.iter().take_while(|(m, _)| m.status == state_status::SAFE_TORQUE).count();
    assert_eq!(n_before_latch, LATCH as usize - 1, "latched on the {LATCH}th miss: {statuses:?}");
    assert!(safe[n_before_latch..].iter().all(|(m, _)| m.status == state_status::SAFE_TORQUE | state_status::COMM_LOST), "{statuses:?}");
    // The safe torque is the viscous braking: the arm slows down.
    let speed = |m: &JointState| m.theta_dot.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(speed(&safe.last().unwrap().0) <= speed(&safe[0].0) + 1e-12, "braking");
    eprintln!(
        "python peer watchdog: first SAFE_TORQUE state {first_ms:.1} ms after kill -9 of the daemon, a state every \
         {:.2}-{:.2} ms (median {median:.2} ms) for a {DEADLINE_MS} ms deadline, COMM_LOST after {LATCH} misses",
        sorted[0],
        sorted[sorted.len() - 1]
    );
    // SIGTERM: a last state with SHUTDOWN (the controller is gone: it does not wait), exit 0.
    plant.signal(15);
    let st = plant.wait(Duration::from_secs(10));
    assert!(st.success(), "python plant exit {st}; {}", logs(&daemon, &plant));
    let mut last = None;
    while let Some((m, _)) = next(clock::now_ns() + 200_000_000) {
        last = Some(m);
    }
    let last = last.expect("the plant's last state");
    assert_ne!(last.status & state_status::SHUTDOWN, 0, "last state {last:?}");
    drop((states, node, daemon, plant));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

/// A paper-scenario plant config with one line replaced (or added to its section).
fn config_with(d: &Domain, name: &str, edit: impl Fn(&mut toml::Table)) -> std::path::PathBuf {
    let o = ipc_options(d, Pacing::Fast);
    let pc = plant_config(&paper_scenario(None), &o);
    let mut t: toml::Table = toml::from_str(&toml::to_string(&pc).unwrap()).unwrap();
    edit(&mut t);
    let path = d.work.path().join(format!("{name}.toml"));
    std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
    path
}

fn table<'a>(t: &'a mut toml::Table, path: &[&str]) -> &'a mut toml::Table {
    path.iter().fold(t, |t, k| t.entry(k.to_string()).or_insert_with(|| toml::Value::Table(Default::default())).as_table_mut().unwrap())
}

#[test]
fn bad_plant_configs_exit_1_naming_the_field_and_the_bound() {
    let d = Domain::new("py_bad_config");
    type Edit = Box<dyn Fn(&mut toml::Table)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "deadline",
            Box::new(|t| {
                table(t, &["watchdog"]).insert("deadline-ms".into(), 0.0.into());
            }),
            "watchdog.deadline-ms = 0 is out of range: must lie in (0, 60000] ms",
        ),
        (
            "substeps",
            Box::new(|t| {
                table(t, &["plant", "integrator"]).insert("substeps".into(), 0.into());
            }),
            "plant.integrator.substeps = 0 is out of range: must lie in [1, 10000]",
        ),
        (
            "rate",
            Box::new(|t| {
                t.insert("rate-hz".into(), 5.0.into());
            }),
            "rate-hz = 5 is out of range: must lie in [10, 100000] Hz",
        ),
        (
            "theta",
            Box::new(|t| {
                table(t, &["initial"]).insert("theta-rad".into(), toml::Value::Array(vec![0.5.into(), 0.5.into(), 300.0.into()]));
            }),
            "initial.theta-rad[2] = 300 is out of range: |theta| must be <= 100 rad",
        ),
        (
            "short-array",
            Box::new(|t| {
                table(t, &["plant", "geometry"]).insert("link-lengths-m".into(), toml::Value::Array(vec![0.4.into(), 0.36.into()]));
            }),
            "`plant.geometry.link-lengths-m`: expected an array of exactly 3 numbers",
        ),
        (
            "unknown-key",
            Box::new(|t| {
                table(t, &["timing"]).insert("pacingg".into(), "fast".into());
            }),
            "unknown field `timing.pacingg`",
        ),
        (
            "bad-enum",
            Box::new(|t| {
                table(t, &["watchdog"]).insert("safe-torque".into(), "brake".into());
            }),
            "unknown variant `brake` for `watchdog.safe-torque`",
        ),
        (
            "missing",
            Box::new(|t| {
                t.remove("initial");
            }),
            "missing field `initial`",
        ),
        (
            "peer-timeout",
            Box::new(|t| {
                table(t, &["timing"]).insert("peer-timeout-ms".into(), 1.into());
            }),
            "timing.peer-timeout-ms = 1 is out of range: two control periods <= peer-timeout-ms <= 60000",
        ),
        (
            "iceoryx2-config",
            Box::new(|t| {
                table(t, &["ipc"]).insert("iceoryx2-config".into(), "/nonexistent/iceoryx2.toml".into());
            }),
            "ipc.iceoryx2-config = \"/nonexistent/iceoryx2.toml\" is invalid: cannot read it",
        ),
        (
            "prefix",
            Box::new(|t| {
                table(t, &["ipc"]).insert("iceoryx2-prefix".into(), "a/b".into());
            }),
            "ipc.iceoryx2-prefix = \"a/b\" is invalid",
        ),
    ];
    for (name, edit, expected) in cases {
        let path = config_with(&d, name, edit);
        let mut p = spawn_python_plant_file(&d, name, &path, &[]);
        let st = p.wait(Duration::from_secs(30));
        let log = p.log_text();
        assert_eq!(st.code(), Some(1), "{name}: exit {st}; log:\n{log}");
        assert!(log.contains(expected), "{name}: expected {expected:?} in:\n{log}");
        assert!(log.contains(&path.display().to_string()), "{name}: the file is named:\n{log}");
    }
    // The paper config itself is accepted: with no controller it waits, then exits 1 naming the service.
    let path = config_with(&d, "good", |t| {
        table(t, &["timing"]).insert("startup-timeout-ms".into(), 300.into());
    });
    let mut p = spawn_python_plant_file(&d, "good", &path, &[]);
    let st = p.wait(Duration::from_secs(30));
    let log = p.log_text();
    assert_eq!(st.code(), Some(1), "no controller: exit {st}; log:\n{log}");
    assert!(log.contains("no controller subscribed to rtarm/") && log.contains("within 300 ms"), "{log}");
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

/// Nothing of a conformance run's private domain is left in /dev/shm or under its root.
fn assert_conformance_domain_clean(r: &Report) {
    let left = rtarm_ipc::domain_files(&r.iceoryx2_prefix, std::path::Path::new(&r.iceoryx2_root));
    assert!(left.is_empty(), "conformance domain residue (/dev/shm, {}): {left:?}", r.iceoryx2_root);
}

/// Attempts of the passing conformance run. The suite's timing checks are
/// real-time bounds measured on a shared machine (p99 reply latency <= 1 ms, a
/// state within 30 ms, the state-0 notification seen at once), and
/// rtarm-plant-sim itself misses one of them now and then on a loaded 2-core
/// VM; a driver that breaks a rule fails every attempt.
const CONFORMANCE_ATTEMPTS: usize = 3;

#[test]
fn the_python_peer_passes_rtarm_conformance() {
    let _serial = serial();
    let d = Domain::new("py_conformance");
    let mut failed = Vec::new();
    for attempt in 1..=CONFORMANCE_ATTEMPTS {
        let o = ConformanceOptions {
            work_dir: Some(d.work.path().join(format!("conformance-{attempt}"))),
            ..ConformanceOptions::new(driver_command(""))
        };
        let r = conformance::run(&o);
        assert_conformance_domain_clean(&r);
        if r.passed() {
            assert_eq!(r.checks.len(), check::ALL.len());
            eprintln!("{}", r.render());
            if !failed.is_empty() {
                eprintln!("(passed at attempt {attempt}; earlier attempts:\n{})", failed.join("\n"));
            }
            d.assert_no_residue();
            return;
        }
        eprintln!("conformance attempt {attempt} of {CONFORMANCE_ATTEMPTS} failed:\n{}", r.render());
        failed.push(r.render());
    }
    panic!("the Python peer fails rtarm conformance in {CONFORMANCE_ATTEMPTS} attempts:\n{}", failed.join("\n"));
}

#[test]
fn each_misbehaviour_of_the_python_peer_fails_the_conformance_check_it_breaks() {
    let _serial = serial();
    let d = Domain::new("py_misbehave");
    // (--misbehave kind, the check it must fail). 300 ticks: skip-seq jumps at state 100.
    let cases = [
        ("no-watchdog", check::WATCHDOG_SAFE_TORQUE),
        ("skip-seq", check::SEQUENCE),
        ("ignore-shutdown", check::SHUTDOWN_COMMAND),
        ("wrong-version", check::STARTUP),
        ("slow-reply", check::REPLY_LATENCY),
    ];
    let mut summary = Vec::new();
    for (kind, broken) in cases {
        let o = ConformanceOptions {
            ticks: 300,
            work_dir: Some(d.work.path().join(kind)),
            ..ConformanceOptions::new(driver_command(&format!("--misbehave {kind}")))
        };
        let r = conformance::run(&o);
        assert!(r.setup_error.is_none(), "{kind}: {}", r.render());
        let c = r.check(broken).unwrap_or_else(|| panic!("{kind}: no check {broken}:\n{}", r.render()));
        assert!(!c.pass, "--misbehave {kind} passes {broken}:\n{}", r.render());
        assert_eq!((r.verdict.as_str(), r.exit_code()), ("FAIL", 1), "{kind}:\n{}", r.render());
        let failed: Vec<&str> = r.checks.iter().filter(|c| !c.pass).map(|c| c.name.as_str()).collect();
        summary.push(format!("{kind}: FAIL {failed:?}"));
        assert_conformance_domain_clean(&r);
    }
    eprintln!("python peer --misbehave under rtarm conformance:\n  {}", summary.join("\n  "));
    d.assert_no_residue();
}
