//! rtarm-bridge against real processes: a timer-paced paper run (rtarm-daemon and
//! rtarm-plant-sim over iceoryx2) with the bridge attached and a remote peer built on Zenoh's
//! own Python binding (PyPI `eclipse-zenoh`, tests/python/zenoh_peer.py) connected to it on
//! loopback. The peer must receive every telemetry message, decoded equal to the local
//! recording; the decimated stream at its rate; the status stream; and a parameter get, an
//! accepted set and a refused set must come back as the controller decided them. A bridge
//! without --allow-param-set refuses a set, a malformed query gets an error reply and the
//! bridge lives on; a bridge killed with SIGKILL mid-run changes nothing for the controller.
//!
//! Network: every Zenoh endpoint is on 127.0.0.1, scouting is off on both sides.

use rtarm_ipc::{open_node, Inbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_protocol::{telemetry_flags, Instance, Telemetry, PROTOCOL_VERSION};
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_system_tests::{ipc_options, paper_scenario, python, spawn, Domain, Proc};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::os::unix::process::ExitStatusExt;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Timer-paced runs pin to the same CPUs at SCHED_FIFO: one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn start_bridge(d: &Domain, endpoint: &str, extra: &[&str], log_name: &str) -> Proc {
    let log = d.work.path().join(log_name);
    let f = std::fs::File::create(&log).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_rtarm-bridge"))
        .args(["-v", "--instance", &d.instance, "--iceoryx2-prefix", &d.prefix])
        .arg("--iceoryx2-root")
        .arg(d.root.path())
        .args(["--listen", endpoint])
        .args(extra)
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .stdin(Stdio::null())
        .spawn()
        .expect("rtarm-bridge starts");
    Proc { child, log }
}

fn start_peer(d: &Domain, mode: &str, endpoint: &str, out: &Path, ready: &Path) -> Proc {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/python/zenoh_peer.py");
    let log = d.work.path().join(format!("peer-{mode}.log"));
    let f = std::fs::File::create(&log).unwrap();
    let prefix = format!("rtarm/@v{PROTOCOL_VERSION}/{}", d.instance);
    let child = Command::new(python::python())
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .arg(script)
        .args([mode, endpoint, &prefix])
        .arg(out)
        .arg(ready)
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .stdin(Stdio::null())
        .spawn()
        .expect("the Python peer starts");
    Proc { child, log }
}

fn wait_for_file(p: &Path, limit: Duration, peer: &mut Proc, bridge: &Proc) {
    let end = Instant::now() + limit;
    while !p.exists() {
        if let Ok(Some(st)) = peer.child.try_wait() {
            panic!("the peer exited ({st}) before it was ready:\n{}\nbridge:\n{}", peer.log_text(), bridge.log_text());
        }
        assert!(Instant::now() < end, "the peer was not ready within {limit:?}:\n{}\nbridge:\n{}", peer.log_text(), bridge.log_text());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Subscribes to the instance's telemetry (the local recording), starts plant and daemon,
/// and records until the FINAL message.
fn run_paper(d: &Domain, duration_s: f64, during: impl FnOnce(&mut Vec<Telemetry>)) -> (Vec<Telemetry>, Proc, Proc) {
    let o = ipc_options(d, Pacing::Timer);
    let s = paper_scenario(Some(duration_s));
    let instance = Instance::new(&d.instance).unwrap();
    let node = open_node(&d.ipc(), "test-recorder").unwrap();
    let inbox = Inbox::<Telemetry>::open(&node, &instance.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Event, 0).unwrap();
    let plant = spawn(d, &o.plant_bin, "plant", &plant_config(&s, &o));
    let daemon = spawn(d, &o.daemon_bin, "daemon", &daemon_config(&s, &o));
    let mut frames = Vec::new();
    let mut during = Some(during);
    loop {
        match inbox.recv_until(rtarm_ipc::clock::now_ns() + 10_000_000_000, None).unwrap() {
            Received::Message(m) => {
                frames.push(m);
                if frames.len() == 1000 {
                    if let Some(f) = during.take() {
                        f(&mut frames);
                    }
                }
                if m.flags & telemetry_flags::FINAL != 0 {
                    break;
                }
            }
            other => panic!("no telemetry within 10 s ({other:?}); daemon log:\n{}", daemon.log_text()),
        }
    }
    (frames, daemon, plant)
}

fn bits(v: f64) -> Value {
    Value::from(v.to_bits())
}

fn bits_of(v: &[f64]) -> Value {
    Value::Array(v.iter().map(|x| bits(*x)).collect())
}

#[test]
fn a_remote_zenoh_peer_sees_every_message_the_status_and_tunes_through_the_bridge() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let d = Domain::new("bridge_run");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut bridge = start_bridge(&d, &endpoint, &["--allow-param-set", "--decimate-hz", "10"], "bridge.log");
    let (out, ready) = (d.work.path().join("peer.json"), d.work.path().join("peer.ready"));
    let mut peer = start_peer(&d, "run", &endpoint, &out, &ready);
    wait_for_file(&ready, Duration::from_secs(60), &mut peer, &bridge);
    let (frames, mut daemon, mut plant) = run_paper(&d, 3.0, |_| {});
    let (ds, ps) = (daemon.wait(Duration::from_secs(20)), plant.wait(Duration::from_secs(20)));
    let pst = peer.wait(Duration::from_secs(90));
    bridge.signal(15);
    let bst = bridge.wait(Duration::from_secs(20));
    let logs = format!("daemon:\n{}\npeer:\n{}\nbridge:\n{}", daemon.log_text(), peer.log_text(), bridge.log_text());
    assert!(ds.success() && ps.success() && pst.success() && bst.success(), "daemon {ds}, plant {ps}, peer {pst}, bridge {bst}\n{logs}");
    drop((daemon, plant, bridge));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();

    let r: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let prefix = format!("rtarm/@v{PROTOCOL_VERSION}/{}", d.instance);
    assert_eq!(r["liveliness"], serde_json::json!([format!("{prefix}/bridge")]));
    assert_eq!(frames.len(), 3001, "3 s at 1 kHz and the stop record");
    assert!(frames.iter().all(|m| m.fault == 0), "a clean run");

    // Every telemetry message, in order, decoded equal to the local recording (bit for bit).
    let tel = r["telemetry"].as_array().unwrap();
    assert_eq!(tel.len(), frames.len(), "messages through the bridge\n{logs}");
    for (k, (t, m)) in tel.iter().zip(&frames).enumerate() {
        assert_eq!(t["seq"], m.header.seq, "message {k}");
        assert_eq!(t["t_s"], bits(m.t_s), "message {k}");
        assert_eq!(t["theta"], bits_of(&m.theta), "message {k}");
        assert_eq!(t["tau"], bits_of(&m.tau), "message {k}");
        assert_eq!(t["e"], bits_of(&m.e), "message {k}");
        assert_eq!(t["phi_hat"], bits_of(&m.phi_hat), "message {k}");
        assert_eq!(t["gains"], bits_of(&m.gains), "message {k}");
        assert_eq!(t["param_revision"], m.param_revision, "message {k}");
        assert_eq!(t["flags"], m.flags, "message {k}");
    }
    let enc = r["encodings"]["telemetry"].as_str().unwrap();
    assert!(enc.starts_with("application/cdr") && enc.contains("rtarm_msgs/msg/Telemetry"), "{enc}");
    let js = r["joint_states"].as_array().unwrap();
    assert_eq!(js.len(), frames.len());
    for (j, m) in js.iter().zip(&frames) {
        assert_eq!(j["name"], serde_json::json!(["joint1", "joint2", "joint3"]));
        assert_eq!(j["position"], bits_of(&m.theta));
        assert_eq!(j["effort"], bits_of(&m.tau));
    }

    // The decimated stream: 10 Hz in controller time, i.e. every 100th tick from the first.
    let dec: Vec<u64> = r["decimated"].as_array().unwrap().iter().map(|x| x["seq"].as_u64().unwrap()).collect();
    assert!(dec.len() == 30 || dec.len() == 31, "{} decimated messages: {dec:?}", dec.len());
    for (i, s) in dec.iter().take(30).enumerate() {
        assert_eq!(*s, 100 * i as u64, "decimated message {i}: {dec:?}");
    }

    // The status stream counts every message once, with no gaps, and reports the latencies.
    let status = r["status"].as_array().unwrap();
    assert!(status.len() >= 3, "{} status messages", status.len());
    let counted: u64 = status.iter().map(|s| s["messages"].as_u64().unwrap()).sum();
    assert_eq!(counted, frames.len() as u64, "status windows: {status:?}");
    assert!(status.iter().all(|s| s["gaps"] == 0 && s["instance"] == d.instance.as_str() && s["protocol_version"] == PROTOCOL_VERSION));
    let busy: Vec<&Value> = status.iter().filter(|s| s["messages"].as_u64().unwrap() > 500).collect();
    assert!(!busy.is_empty());
    for s in &busy {
        let c = &s["compute_ns"];
        assert!(c["p50"].as_u64().unwrap() > 0 && c["p50"].as_u64() <= c["p99"].as_u64() && c["p99"].as_u64() <= c["max"].as_u64(), "{s}");
        assert!(s["wake_latency_ns"]["p99"].as_u64().unwrap() > 0, "timer pacing measures the wake-up: {s}");
    }
    assert!(status.iter().any(|s| s["final_message"] == true), "the run's end is reported");

    // Parameters: the same outcomes as `rtarm param` gives locally (tests/tests/params.rs).
    let p = &r["params"];
    let answer = |name: &str| -> &Value {
        let a = p[name].as_array().unwrap_or_else(|| panic!("{name}: {p}"));
        assert_eq!(a.len(), 1, "{name}: one reply: {a:?}");
        assert_eq!(a[0][0], "ok", "{name}: {a:?}");
        &a[0][1]
    };
    let get = answer("get");
    assert_eq!((get["status"].as_str(), get["revision"].as_u64()), (Some("accepted"), Some(0)));
    assert_eq!(get["gains"], serde_json::json!({"alpha": 1.0, "sigma1": 4.0, "sigma2": 8.0, "k-n": 8.0, "k-y": 1.0, "k-s": 2.0}));
    let acc = answer("accepted");
    assert_eq!((acc["status"].as_str(), acc["revision"].as_u64()), (Some("accepted"), Some(1)), "{acc}");
    assert_eq!((acc["gains"]["k-s"].as_f64(), acc["gains"]["sigma1"].as_f64()), (Some(0.5), Some(5.0)));
    let from = acc["effective_tick"].as_u64().unwrap() as usize;
    assert!(from > 0 && from < 3000, "{acc}");
    assert_eq!((frames[from - 1].param_revision, frames[from].param_revision), (0, 1), "the change took effect on the tick the answer names");
    let refused = answer("refused");
    assert_eq!((refused["status"].as_str(), refused["field"].as_str()), (Some("rejected"), Some("k-s")));
    assert_eq!(refused["reason"], "k-s = 50 is out of range: must lie in [0, 20] (live-params.k-s)");
    assert_eq!(refused["gains"]["k-s"].as_f64(), Some(0.5), "a refused change changes nothing");
    assert_eq!(answer("get_after")["gains"]["k-s"].as_f64(), Some(0.5));
    assert!(bridge_report_ok(&d.work.path().join("bridge.log"), frames.len()), "{logs}");
}

fn bridge_report_ok(log: &Path, messages: usize) -> bool {
    std::fs::read_to_string(log).unwrap_or_default().contains(&format!("bridged {messages} telemetry messages"))
}

#[test]
fn without_allow_param_set_a_set_is_refused_and_malformed_queries_get_an_error_reply() {
    let d = Domain::new("bridge_refusals");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut bridge = start_bridge(&d, &endpoint, &[], "bridge.log");
    let (out, ready) = (d.work.path().join("peer.json"), d.work.path().join("peer.ready"));
    let mut peer = start_peer(&d, "refusals", &endpoint, &out, &ready);
    let pst = peer.wait(Duration::from_secs(90));
    bridge.signal(15);
    let bst = bridge.wait(Duration::from_secs(20));
    let logs = format!("peer:\n{}\nbridge:\n{}", peer.log_text(), bridge.log_text());
    assert!(pst.success() && bst.success(), "peer {pst}, bridge {bst}\n{logs}");
    drop(bridge);
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();

    let r: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let prefix = format!("rtarm/@v{PROTOCOL_VERSION}/{}", d.instance);
    let err = |name: &str| -> String {
        let a = r[name].as_array().unwrap_or_else(|| panic!("{name}: {r}"));
        assert_eq!(a.len(), 1, "{name}: {a:?}");
        assert_eq!(a[0][0], "err", "{name}: {a:?}");
        a[0][1].as_str().unwrap().to_string()
    };
    assert_eq!(err("set"), "parameter changes are not allowed through this bridge (it runs without --allow-param-set)");
    assert_eq!(err("not_a_number"), "k-s = \"fast\" is not a number");
    assert_eq!(err("unknown_gain"), "\"kp\" is not a gain: one of alpha, sigma1, sigma2, k-n, k-y, k-s");
    let get = err("get");
    assert!(get.starts_with(&format!("no controller serves rtarm/{}/controller/params", d.instance)), "{get}");
    assert!(err("schema_unknown").starts_with(&format!("no schema at {prefix}/schema/nothing")));
    assert_eq!(r["liveliness_after"], serde_json::json!([format!("{prefix}/bridge")]), "the bridge lives on");
}

#[test]
fn a_bridge_killed_mid_run_changes_nothing_for_the_controller_and_a_new_one_resumes() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let d = Domain::new("bridge_kill");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut first = start_bridge(&d, &endpoint, &[], "bridge-1.log");
    std::thread::sleep(Duration::from_millis(1500)); // subscribed before the run starts
    let second_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut second: Option<Proc> = None;
    let (frames, mut daemon, mut plant) = run_paper(&d, 3.0, |_| {
        // About 1 s into the run.
        first.signal(9);
        second = Some(start_bridge(&d, &second_endpoint, &[], "bridge-2.log"));
    });
    let (ds, ps) = (daemon.wait(Duration::from_secs(20)), plant.wait(Duration::from_secs(20)));
    let fst = first.wait(Duration::from_secs(5));
    let mut second = second.expect("started during the run");
    std::thread::sleep(Duration::from_millis(200));
    second.signal(15);
    let sst = second.wait(Duration::from_secs(20));
    let logs = format!("daemon:\n{}\nbridge 2:\n{}", daemon.log_text(), second.log_text());
    assert!(ds.success() && ps.success(), "daemon {ds}, plant {ps}\n{logs}");
    assert_eq!(fst.signal(), Some(9), "the first bridge was killed");
    assert!(sst.success(), "{logs}");
    // Control went on: every tick, in sequence, no fault.
    assert_eq!(frames.len(), 3001);
    for (k, m) in frames.iter().enumerate() {
        assert_eq!(m.header.seq, k as u64);
        assert_eq!(m.fault, 0, "tick {k}\n{logs}");
    }
    // The new bridge took over: it bridged the rest of the run to its FINAL message.
    let text = second.log_text();
    let n: usize = text
        .lines()
        .find_map(|l| l.strip_prefix("bridged ").and_then(|r| r.split_whitespace().next()).and_then(|v| v.parse().ok()))
        .unwrap_or_else(|| panic!("no report:\n{text}"));
    // It started after tick 1000 and bridged from its first message to FINAL without a gap
    // (how soon it was up depends on the machine's load).
    assert!(n > 0 && n < 2001, "the second bridge bridged {n} messages\n{text}");
    assert!(text.contains("of 1 run(s); 0 missed (gaps)"), "it saw the run's FINAL message, missing nothing\n{text}");
    drop((daemon, plant, first, second));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

#[test]
fn rtarm_param_and_status_reach_the_instance_through_the_bridge_as_they_do_locally() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let d = Domain::new("bridge_cli");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut bridge = start_bridge(&d, &endpoint, &["--allow-param-set"], "bridge.log");
    std::thread::sleep(Duration::from_millis(1500)); // up before the run starts
    let rtarm = rtarm_scenario::ipc_run::locate_binary("RTARM_BIN", "rtarm").expect("rtarm is built");
    let root = d.root.path().to_str().unwrap().to_string();
    let local = ["--instance", &d.instance, "--iceoryx2-root", &root, "--iceoryx2-prefix", &d.prefix];
    let remote = ["--instance", &d.instance, "--remote", &endpoint];
    let mut outs = Vec::new();
    // The six commands take about 4 s (two of them watch one second each): the run lasts 8 s.
    let (frames, mut daemon, mut plant) = run_paper(&d, 8.0, |_| {
        let run = |args: Vec<&str>| Command::new(&rtarm).args(&args).stdin(Stdio::null()).output().unwrap();
        outs.push(run([&["status"][..], &remote[2..], &remote[..2]].concat()));
        outs.push(run([&["param"][..], &remote[..], &["set", "k-s=50"]].concat()));
        outs.push(run([&["param"][..], &remote[..], &["set", "k-s=0.5"]].concat()));
        outs.push(run([&["status"][..], &local[..]].concat()));
        outs.push(run([&["param"][..], &local[..], &["set", "k-s=50"]].concat()));
        outs.push(run([&["param"][..], &remote[..], &["get"]].concat()));
    });
    let (ds, ps) = (daemon.wait(Duration::from_secs(20)), plant.wait(Duration::from_secs(20)));
    bridge.signal(15);
    let bst = bridge.wait(Duration::from_secs(20));
    let text = |o: &std::process::Output| format!("exit {}\nstdout:\n{}\nstderr:\n{}", o.status, String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    let all: Vec<String> = outs.iter().map(text).collect();
    let logs = format!("daemon:\n{}\nbridge:\n{}\ncommands:\n{}", daemon.log_text(), bridge.log_text(), all.join("\n---\n"));
    assert!(ds.success() && ps.success() && bst.success(), "{logs}");
    drop((daemon, plant, bridge));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
    assert_eq!(outs.len(), 6, "{logs}");
    let stdout = |i: usize| String::from_utf8_lossy(&outs[i].stdout).into_owned();
    let stderr = |i: usize| String::from_utf8_lossy(&outs[i].stderr).into_owned();

    // Status, through the bridge and computed locally: one second of a 1 kHz run.
    for i in [0, 3] {
        assert!(outs[i].status.success(), "{}", all[i]);
        let s: Value = serde_json::from_str(&stdout(i)).unwrap_or_else(|e| panic!("{e}: {}", all[i]));
        assert_eq!(s["instance"], d.instance.as_str(), "{}", all[i]);
        // About 1000: messages are counted on receipt over one second of the reader's wall
        // clock, so a reader that was descheduled counts a few hundred early or late.
        let n = s["messages"].as_u64().unwrap();
        assert!((500..=1500).contains(&n), "{n} messages in one second: {}", all[i]);
        assert_eq!(s["gaps"], 0, "{}", all[i]);
        assert!(s["compute_ns"]["p50"].as_u64().unwrap() > 0, "{}", all[i]);
    }
    // A refused set: exit 1 with the controller's reason, remote as local.
    let reason = "the controller refused the change (rejected): k-s = 50 is out of range: must lie in [0, 20] (live-params.k-s)";
    for i in [1, 4] {
        assert_eq!(outs[i].status.code(), Some(1), "{}", all[i]);
        assert!(stderr(i).contains(reason), "{}", all[i]);
    }
    // Printed alike: the gains other than k-s (which the accepted set changed in between).
    let rows = |s: String| s.lines().filter(|l| l.starts_with("  ") && !l.trim_start().starts_with("k-s")).map(str::to_string).collect::<Vec<_>>();
    assert_eq!(rows(stdout(1)), rows(stdout(4)), "remote and local print the gains alike");
    assert_eq!(rows(stdout(1)).len(), 5);
    // An accepted set through the bridge takes effect on the tick it names.
    assert!(outs[2].status.success(), "{}", all[2]);
    let first = stdout(2).lines().next().unwrap_or_default().to_string();
    let from: usize = first
        .strip_prefix("revision 1 (effective from controller tick ")
        .and_then(|r| r.strip_suffix(')'))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{}", all[2]));
    assert_eq!((frames[from - 1].param_revision, frames[from].param_revision), (0, 1));
    let get = stdout(5);
    assert!(get.starts_with("revision 1 ") && get.lines().any(|l| l.trim_start().starts_with("k-s") && l.contains(" 0.5 ")), "{}", all[5]);
}
