//! Lockstep round trip as the controller sees it: a `TorqueCommand` published →
//! the real `rtarm-plant-sim` process receives it, integrates one period (RK4,
//! the scenario's substeps) and publishes its `JointState` → that state received
//! back. This process plays the controller; its ports are opened exactly as
//! `daemon/src/runtime.rs` opens them.
//!
//! Modes: `spin` (both sides busy-poll) and `event` (both sides block on the
//! iceoryx2 events). Each mode gets its own private iceoryx2 domain and its own
//! plant process, which stops by itself after `run.ticks`; afterwards the domain
//! is cleaned up and checked for residue.
//!
//! Reports p50 / p90 / p99 / p99.9 / max in µs per mode, on stdout and as JSON
//! (`target/bench-results/lockstep_rtt.json`, or `--out FILE`).
//! Goal (printed, not asserted): p99 <= 10 µs in spin mode.
//!
//! Run: `cargo build --release --workspace`, then
//! `cargo bench -p rtarm-system-tests --bench lockstep_rtt` (`-- --quick` for a smoke run).

use anyhow::{bail, Context, Result};
use hdrhistogram::Histogram;
use iceoryx2::prelude::BackpressureStrategy;
use rtarm_ipc::{clock, Inbox, Outbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_scenario::ipc_run::{locate_binaries, plant_config, IpcRunOptions};
use rtarm_scenario::scenario::Scenario;
use rtarm_protocol::{command_mode, state_status, Header, Instance, JointState, TorqueCommand, PROTOCOL_VERSION};
use rtarm_system_tests::{paper_scenario, Domain};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Goal of the spin mode, µs (printed beside the result, not asserted).
const GOAL_SPIN_P99_US: f64 = 10.0;
/// Round trips discarded at the start of each mode.
const WARMUP: u64 = 1000;
/// Longest wait for one state once running (the plant's peer timeout is 1 s).
const STATE_TIMEOUT: Duration = Duration::from_secs(2);
/// Longest wait for the first state (the plant's startup timeout is 10 s).
const STARTUP_TIMEOUT: Duration = Duration::from_secs(15);

const USAGE: &str = "\
lockstep_rtt: command -> real rtarm-plant-sim (one RK4 period) -> state round trip

  --quick       5 000 spin / 1 000 event samples (default 200 000 / 20 000)
  --out FILE    JSON report (default: <target>/bench-results/lockstep_rtt.json)
  --help        this text
Other arguments (cargo passes --bench) are ignored.";

struct Args {
    quick: bool,
    out: Option<PathBuf>,
}

fn parse_args() -> Result<Option<Args>> {
    let mut args = Args { quick: false, out: None };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--quick" => args.quick = true,
            "--out" => args.out = Some(it.next().context("--out needs a file name")?.into()),
            "-h" | "--help" => {
                println!("{USAGE}");
                return Ok(None);
            }
            _ => {
                if let Some(p) = a.strip_prefix("--out=") {
                    args.out = Some(p.into());
                } // else: `--bench`, filters and other harness flags.
            }
        }
    }
    Ok(Some(args))
}

/// `<target>/bench-results/<file>`: the bench executable is `<target>/<profile>/deps/<name>-<hash>`.
fn default_out(file: &str) -> PathBuf {
    let target = std::env::current_exe()
        .ok()
        .and_then(|e| Some(e.parent()?.parent()?.parent()?.to_path_buf()))
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../target")));
    target.join("bench-results").join(file)
}

#[derive(Debug, Clone, Copy)]
struct Mode {
    name: &'static str,
    wake: WakeStrategy,
    samples: u64,
}

/// Round-trip times of one mode, ns.
struct ModeResult {
    mode: Mode,
    /// Command published → state received (the measured quantity).
    rtt: Histogram<u64>,
    /// Command published → plant's state stamp (command delivery, plant wake-up, integration).
    out_leg: Histogram<u64>,
    /// Plant's state stamp → state received (state delivery, our wake-up).
    back_leg: Histogram<u64>,
    wall_s: f64,
}

fn histogram() -> Histogram<u64> {
    // 1 ns .. 60 s, 3 significant digits: fixed size, `saturating_record` never allocates.
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds")
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("lockstep_rtt: error: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn run() -> Result<()> {
    let Some(args) = parse_args()? else { return Ok(()) };
    let (_, plant_bin) = locate_binaries().context(
        "the rtarm-daemon and rtarm-plant-sim binaries must be built first: run `cargo build --release --workspace`",
    )?;
    rtarm_ipc::shutdown::install().context("cannot install the signal handler")?;
    let scenario = paper_scenario(None);
    let (spin_n, event_n) = if args.quick { (5_000, 1_000) } else { (200_000, 20_000) };
    let modes = [
        Mode { name: "spin", wake: WakeStrategy::Spin, samples: spin_n },
        Mode { name: "event", wake: WakeStrategy::Event, samples: event_n },
    ];
    println!(
        "lockstep_rtt: scenario {} (plant RK4, {} substeps per period), plant {}, {} CPUs, warm-up {WARMUP}",
        scenario.name,
        scenario.plant.integrator.substeps,
        plant_bin.display(),
        std::thread::available_parallelism().map_or(0, |n| n.get()),
    );
    let mut results = Vec::new();
    for mode in modes {
        let r = run_mode(&scenario, &plant_bin, mode).with_context(|| format!("mode {}", mode.name))?;
        results.push(r);
    }
    print_table(&results);
    let out = args.out.unwrap_or_else(|| default_out("lockstep_rtt.json"));
    write_json(&out, &scenario, args.quick, &results)?;
    println!("JSON: {}", out.display());
    Ok(())
}

fn spawn_plant(bin: &Path, config: &Path, log: &Path) -> Result<Child> {
    let err = std::fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    Command::new(bin)
        .arg("--config")
        .arg(config)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .with_context(|| format!("cannot start {}", bin.display()))
}

/// Waits for the plant to exit by itself (it does after run.ticks, or after its
/// peer timeout when we stopped answering); kills it after `grace`.
fn wait_plant(child: &mut Child, grace: Duration) -> Result<ExitStatus> {
    let end = Instant::now() + grace;
    loop {
        if let Some(st) = child.try_wait()? {
            return Ok(st);
        }
        if Instant::now() >= end {
            child.kill()?;
            return Ok(child.wait()?);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn run_mode(scenario: &Scenario, plant_bin: &Path, mode: Mode) -> Result<ModeResult> {
    let d = Domain::new(&format!("lockstep_rtt_{}", mode.name));
    let ipc = d.ipc();
    let instance = ipc.validate()?;
    let opts = IpcRunOptions {
        pacing: Pacing::Fast,
        daemon_wake: mode.wake,
        plant_wake: mode.wake,
        ipc: ipc.clone(),
        daemon_bin: PathBuf::new(),
        plant_bin: plant_bin.to_path_buf(),
        plant_cmd: None,
        work_dir: d.work.path().to_path_buf(),
        progress: false,
        daemon_rt: Default::default(),
        plant_rt: Default::default(),
        overrun: Default::default(),
    };
    let mut pcfg = plant_config(scenario, &opts);
    // States 1 ..= ticks - 1 answer an integrated command; state `ticks` is the
    // plant's SHUTDOWN state (no integration) and is not counted.
    let ticks = WARMUP + mode.samples + 1;
    pcfg.run.ticks = Some(ticks);
    let plant_toml = d.work.path().join("plant.toml");
    let plant_log = d.work.path().join("plant.log");
    std::fs::write(&plant_toml, toml::to_string(&pcfg)?)
        .with_context(|| format!("cannot write {}", plant_toml.display()))?;

    let (measured, status) = {
        let node = rtarm_ipc::open_node(&ipc, "rtarm-bench-controller")?;
        let state_in = Inbox::<JointState>::open(
            &node,
            &instance.state_service(),
            Some(&instance.state_event()),
            PubSubSettings::LOCKSTEP,
            mode.wake,
            0,
        )?;
        let cmd_out = Outbox::<TorqueCommand>::open(
            &node,
            &instance.command_service(),
            Some(&instance.command_event()),
            PubSubSettings::LOCKSTEP,
            BackpressureStrategy::DiscardData,
        )?;
        let mut plant = spawn_plant(plant_bin, &plant_toml, &plant_log)?;
        let measured = measure(&state_in, &cmd_out, &instance, ticks, mode);
        let grace = if measured.is_ok() { Duration::from_secs(5) } else { Duration::from_secs(3) };
        let status = wait_plant(&mut plant, grace);
        (measured, status)
        // Ports and node dropped here, before the domain is cleaned up.
    };
    let cleaned = rtarm_ipc::cleanup_domain(&ipc);
    let plant_stderr = || std::fs::read_to_string(&plant_log).unwrap_or_default();
    let result = measured.with_context(|| format!("plant log:\n{}", plant_stderr()))?;
    let status = status?;
    if !status.success() {
        bail!("rtarm-plant-sim exited with {status}; its log:\n{}", plant_stderr());
    }
    check_clean(&d, cleaned)?;
    Ok(result)
}

fn check_clean(d: &Domain, cleaned: Result<bool, rtarm_ipc::IpcError>) -> Result<()> {
    if !cleaned? {
        bail!("iceoryx2 nodes of the domain are still alive after the run");
    }
    let residue = d.residue();
    if !residue.is_empty() {
        bail!("iceoryx2 residue after the run: {residue:?}");
    }
    Ok(())
}

/// The controller side of the lockstep loop: answer state k, time until state k + 1.
fn measure(
    state_in: &Inbox<JointState>,
    cmd_out: &Outbox<TorqueCommand>,
    instance: &Instance,
    ticks: u64,
    mode: Mode,
) -> Result<ModeResult> {
    let id = instance.id();
    let (mut rtt, mut out_leg, mut back_leg) = (histogram(), histogram(), histogram());
    let mut state = match state_in.recv_until(clock::now_ns() + STARTUP_TIMEOUT.as_nanos() as u64, None)? {
        Received::Message(m) => m,
        Received::Timeout => bail!("no first state from the plant within {} s", STARTUP_TIMEOUT.as_secs()),
        Received::Shutdown => bail!("interrupted"),
    };
    if state.header.seq != 0 {
        bail!("first state has seq {}, expected 0", state.header.seq);
    }
    let started = Instant::now();
    let mut cmd = TorqueCommand {
        header: Header::new(id, 0, 0),
        state_seq: 0,
        mode: command_mode::CONTROL,
        flags: 0,
        tau: [0.0; rtarm_protocol::N_JOINTS],
    };
    for k in 0..ticks {
        let h = state.header;
        if h.protocol_version != PROTOCOL_VERSION || h.instance_id != id {
            bail!("state {} has protocol version {} / instance id {:#010x}", h.seq, h.protocol_version, h.instance_id);
        }
        if h.seq != k {
            bail!("state seq {} arrived, expected {k}", h.seq);
        }
        if state.status & !state_status::SHUTDOWN != 0 {
            bail!("state {k} has status {:#x}", state.status);
        }
        cmd.state_seq = k;
        let publish_ns = clock::now_ns();
        cmd.header = Header::new(id, k, publish_ns);
        cmd_out.send(&cmd)?;
        state = match state_in.recv_until(publish_ns + STATE_TIMEOUT.as_nanos() as u64, None)? {
            Received::Message(m) => m,
            Received::Timeout => bail!("no state {} within {} s", k + 1, STATE_TIMEOUT.as_secs()),
            Received::Shutdown => bail!("interrupted"),
        };
        let arrival_ns = clock::now_ns();
        if state.status & state_status::SHUTDOWN != 0 {
            // The plant's last state: sent without integrating.
            if k + 1 != ticks {
                bail!("plant shut down after state {k}, expected {ticks} states");
            }
            break;
        }
        if k >= WARMUP {
            rtt.saturating_record(arrival_ns - publish_ns);
            out_leg.saturating_record(state.header.stamp_ns.saturating_sub(publish_ns));
            back_leg.saturating_record(arrival_ns.saturating_sub(state.header.stamp_ns));
        }
    }
    if rtt.len() != mode.samples {
        bail!("recorded {} round trips, expected {}", rtt.len(), mode.samples);
    }
    Ok(ModeResult { mode, rtt, out_leg, back_leg, wall_s: started.elapsed().as_secs_f64() })
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

const QUANTILES: [(&str, f64); 4] = [("p50", 0.5), ("p90", 0.9), ("p99", 0.99), ("p99.9", 0.999)];

fn print_table(results: &[ModeResult]) {
    println!();
    println!("lockstep round trip (command published -> state received), us");
    println!(
        "{:<6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>8}",
        "mode", "samples", "p50", "p90", "p99", "p99.9", "max", "mean"
    );
    for r in results {
        let h = &r.rtt;
        let q: Vec<String> = QUANTILES.iter().map(|(_, q)| format!("{:>8.2}", us(h.value_at_quantile(*q)))).collect();
        println!("{:<6} {:>8} {} {:>9.2} {:>8.2}", r.mode.name, h.len(), q.join(" "), us(h.max()), h.mean() / 1e3);
    }
    println!("legs, p50 / p99 us: command -> plant publish (delivery + wake + RK4), plant publish -> received");
    for r in results {
        println!(
            "{:<6} {:>7.2} / {:<7.2}  {:>7.2} / {:<7.2}   ({:.2} s)",
            r.mode.name,
            us(r.out_leg.value_at_quantile(0.5)),
            us(r.out_leg.value_at_quantile(0.99)),
            us(r.back_leg.value_at_quantile(0.5)),
            us(r.back_leg.value_at_quantile(0.99)),
            r.wall_s
        );
    }
    if let Some(spin) = results.iter().find(|r| r.mode.name == "spin") {
        let p99 = us(spin.rtt.value_at_quantile(0.99));
        let verdict = if p99 <= GOAL_SPIN_P99_US { "met" } else { "NOT met" };
        println!("goal: spin p99 <= {GOAL_SPIN_P99_US} us: {verdict} (p99 = {p99:.2} us)");
    }
}

fn summary(h: &Histogram<u64>) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    m.insert("samples".into(), h.len().into());
    for (name, q) in QUANTILES {
        m.insert(format!("{}_us", name.replace('.', "")), us(h.value_at_quantile(q)).into());
    }
    m.insert("max_us".into(), us(h.max()).into());
    m.insert("mean_us".into(), (h.mean() / 1e3).into());
    serde_json::Value::Object(m)
}

fn write_json(out: &Path, scenario: &Scenario, quick: bool, results: &[ModeResult]) -> Result<()> {
    let modes: Vec<serde_json::Value> = results
        .iter()
        .map(|r| {
            serde_json::json!({
                "mode": r.mode.name,
                "wake": format!("{:?}", r.mode.wake).to_lowercase(),
                "warmup": WARMUP,
                "wall_s": r.wall_s,
                "round_trip": summary(&r.rtt),
                "command_to_plant_publish": summary(&r.out_leg),
                "plant_publish_to_received": summary(&r.back_leg),
            })
        })
        .collect();
    let spin_p99 = results.iter().find(|r| r.mode.name == "spin").map(|r| us(r.rtt.value_at_quantile(0.99)));
    let doc = serde_json::json!({
        "bench": "lockstep_rtt",
        "quick": quick,
        "scenario": scenario.name,
        "substeps": scenario.plant.integrator.substeps,
        "cpus": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "goal": { "spin_p99_us_max": GOAL_SPIN_P99_US, "met": spin_p99.map(|p| p <= GOAL_SPIN_P99_US) },
        "modes": modes,
    });
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    std::fs::write(out, serde_json::to_string_pretty(&doc)? + "\n")
        .with_context(|| format!("cannot write {}", out.display()))
}
