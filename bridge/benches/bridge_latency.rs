//! What the bridge costs and how late its data arrives (issue 16's benchmarks), with the real
//! processes: timer-paced paper runs at 1 kHz (rtarm-daemon and rtarm-plant-sim over iceoryx2),
//! in interleaved pairs — one with rtarm-bridge and a Zenoh subscriber (this process, loopback)
//! attached, one without — so that a drift of the machine's load hits both alike.
//!
//! * End-to-end latency: the daemon's publication (`Telemetry::header.stamp_ns`,
//!   CLOCK_MONOTONIC) to the Zenoh subscriber's callback (CLOCK_MONOTONIC), every message:
//!   p50 / p99 / p99.9 / max.
//! * The bridge's CPU use: user + system time from /proc/PID/stat over the run, as a fraction
//!   of one core.
//! * The daemon's wake-up latency p99 with the bridge attached against without (from its own
//!   telemetry, `wake_latency_ns`): goal ratio <= 1.05 (median over the pairs).
//!
//! Run: `cargo build --release --workspace && cargo bench -p rtarm-bridge --bench bridge_latency`
//! (5 pairs of 10 s runs); `-- --quick`: one pair of 2 s runs.

use rtarm_ipc::{open_node, Inbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_protocol::{telemetry_flags, Instance, Telemetry, PROTOCOL_VERSION};
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain, Proc};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;

fn quick() -> bool {
    std::env::args().any(|a| a == "--quick")
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn percentile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((sorted.len() as f64 - 1.0) * q).round() as usize]
}

/// User + system CPU time of `pid`, s.
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the ")" of the command name: state is field 3, utime 14, stime 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let (u, s): (f64, f64) = (f.get(11)?.parse().ok()?, f.get(12)?.parse().ok()?);
    // SAFETY: sysconf has no preconditions.
    let tck = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some((u + s) / tck)
}

struct RunResult {
    wake_p99_ns: u64,
    latencies_ns: Vec<u64>,
    bridge_cpu: Option<f64>,
    ticks: usize,
}

fn one_run(duration_s: f64, with_bridge: bool) -> RunResult {
    let d = Domain::new(if with_bridge { "bench_bridge_on" } else { "bench_bridge_off" });
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(Some(duration_s));
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let latencies = Arc::new(Mutex::new(Vec::with_capacity((duration_s * 1000.0) as usize + 10)));
    let mut bridge: Option<Proc> = None;
    let mut session = None;
    let mut sub = None;
    if with_bridge {
        let log = d.work.path().join("bridge.log");
        let f = std::fs::File::create(&log).unwrap();
        let child = Command::new(rtarm_scenario::ipc_run::locate_binary("RTARM_BRIDGE_BIN", "rtarm-bridge").expect("rtarm-bridge is built"))
            .args(["--instance", &d.instance, "--iceoryx2-prefix", &d.prefix])
            .arg("--iceoryx2-root")
            .arg(d.root.path())
            .args(["--listen", &endpoint])
            .stdout(f.try_clone().unwrap())
            .stderr(f)
            .stdin(Stdio::null())
            .spawn()
            .expect("rtarm-bridge starts");
        bridge = Some(Proc { child, log });
        std::thread::sleep(Duration::from_millis(1000));
        let mut c = zenoh::Config::default();
        c.insert_json5("mode", "\"peer\"").unwrap();
        c.insert_json5("scouting/multicast/enabled", "false").unwrap();
        c.insert_json5("scouting/gossip/enabled", "false").unwrap();
        c.insert_json5("listen/endpoints", "[]").unwrap();
        c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).unwrap();
        let z = zenoh::open(c).wait().expect("a Zenoh session on loopback");
        let l = latencies.clone();
        let key = format!("rtarm/@v{PROTOCOL_VERSION}/{}/telemetry", d.instance);
        sub = Some(
            z.declare_subscriber(key)
                .callback(move |sample| {
                    let now = rtarm_ipc::clock::now_ns();
                    if let Ok(m) = rtarm_scenario::ros2msg::decode_cdr::<Telemetry>(&sample.payload().to_bytes()) {
                        l.lock().unwrap().push(now.saturating_sub(m.header.stamp_ns));
                    }
                })
                .wait()
                .expect("subscribed"),
        );
        session = Some(z);
        std::thread::sleep(Duration::from_millis(500));
    }
    let cpu0 = bridge.as_ref().and_then(|b| cpu_seconds(b.child.id()));
    let instance = Instance::new(&d.instance).unwrap();
    let node = open_node(&d.ipc(), "bench-recorder").unwrap();
    let inbox = Inbox::<Telemetry>::open(&node, &instance.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Event, 0).unwrap();
    let mut plant = spawn(&d, &o.plant_bin, "plant", &plant_config(&s, &o));
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon", &daemon_config(&s, &o));
    let mut wake = Vec::new();
    let mut ticks = 0;
    loop {
        match inbox.recv_until(rtarm_ipc::clock::now_ns() + 10_000_000_000, None).unwrap() {
            Received::Message(m) => {
                ticks += 1;
                if m.wake_latency_ns > 0 {
                    wake.push(m.wake_latency_ns as u64);
                }
                if m.flags & telemetry_flags::FINAL != 0 {
                    break;
                }
            }
            other => panic!("no telemetry within 10 s ({other:?}); daemon log:\n{}", daemon.log_text()),
        }
    }
    let cpu1 = bridge.as_ref().and_then(|b| cpu_seconds(b.child.id()));
    assert!(daemon.wait(Duration::from_secs(20)).success(), "daemon:\n{}", daemon.log_text());
    assert!(plant.wait(Duration::from_secs(20)).success());
    std::thread::sleep(Duration::from_millis(300));
    drop(sub);
    drop(session);
    if let Some(mut b) = bridge {
        b.signal(15);
        b.wait(Duration::from_secs(20));
    }
    drop((daemon, plant, node));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    wake.sort_unstable();
    let mut lat = std::mem::take(&mut *latencies.lock().unwrap());
    lat.sort_unstable();
    RunResult {
        wake_p99_ns: percentile(&wake, 0.99),
        latencies_ns: lat,
        bridge_cpu: match (cpu0, cpu1) {
            (Some(a), Some(b)) => Some((b - a) / duration_s),
            _ => None,
        },
        ticks,
    }
}

fn main() {
    let (pairs, duration_s) = if quick() { (1, 2.0) } else { (5, 10.0) };
    let mut ratios = Vec::new();
    let mut all_lat = Vec::new();
    let mut cpu = Vec::new();
    for k in 0..pairs {
        // Alternate which goes first, so neither always runs on a warmer machine.
        let (on, off) = if k % 2 == 0 {
            let on = one_run(duration_s, true);
            (on, one_run(duration_s, false))
        } else {
            let off = one_run(duration_s, false);
            (one_run(duration_s, true), off)
        };
        let lost = on.ticks as i64 - on.latencies_ns.len() as i64;
        println!(
            "pair {k}: wake-up p99 {:.1} us with the bridge, {:.1} us without (ratio {:.3}); {} of {} messages reached the subscriber ({lost} not); bridge CPU {}",
            on.wake_p99_ns as f64 / 1e3,
            off.wake_p99_ns as f64 / 1e3,
            on.wake_p99_ns as f64 / off.wake_p99_ns.max(1) as f64,
            on.latencies_ns.len(),
            on.ticks,
            on.bridge_cpu.map_or("n/a".into(), |c| format!("{:.1} % of a core", 100.0 * c)),
        );
        ratios.push(on.wake_p99_ns as f64 / off.wake_p99_ns.max(1) as f64);
        all_lat.extend(on.latencies_ns);
        if let Some(c) = on.bridge_cpu {
            cpu.push(c);
        }
    }
    all_lat.sort_unstable();
    ratios.sort_by(f64::total_cmp);
    println!(
        "bridge end-to-end latency (daemon publish -> Zenoh subscriber, loopback): n = {}, p50 = {:.1} us, p99 = {:.1} us, p99.9 = {:.1} us, max = {:.1} us",
        all_lat.len(),
        percentile(&all_lat, 0.5) as f64 / 1e3,
        percentile(&all_lat, 0.99) as f64 / 1e3,
        percentile(&all_lat, 0.999) as f64 / 1e3,
        all_lat.last().copied().unwrap_or(0) as f64 / 1e3
    );
    println!(
        "daemon wake-up p99 ratio with/without bridge: median {:.3} over {} pairs (goal <= 1.05); bridge CPU at 1 kHz: mean {:.1} % of a core",
        ratios[ratios.len() / 2],
        ratios.len(),
        100.0 * cpu.iter().sum::<f64>() / cpu.len().max(1) as f64
    );
}
