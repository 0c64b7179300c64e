//! The two-process run: the launcher writes the controller's and the plant's
//! config files from a scenario, starts `rtarm-daemon` and the plant driver
//! (`rtarm-plant-sim`, or any driver command, see [`crate::driver`]) as real
//! processes over iceoryx2, records every telemetry message to a log file,
//! shows progress, and stops both cleanly.

use crate::driver::{Driver, DriverProgram};
use crate::scenario::Scenario;
use crate::telemetry_log::{LogMeta, LogWriter};
use anyhow::{bail, Context};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use rtarm_daemon::runtime::DaemonConfig;
use rtarm_ipc::{
    shutdown, Inbox, IpcConfig, OverrunPolicy, Pacing, PubSubSettings, RealtimeConfig, RunLimits, TimingConfig, WakeStrategy,
};
use rtarm_plant_sim::config::PlantSimConfig;
use rtarm_protocol::{Instance, Telemetry};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// How to run a scenario over IPC.
#[derive(Debug, Clone)]
pub struct IpcRunOptions {
    pub pacing: Pacing,
    pub daemon_wake: WakeStrategy,
    pub plant_wake: WakeStrategy,
    /// Instance prefix and iceoryx2 domain of both processes.
    pub ipc: IpcConfig,
    pub daemon_bin: PathBuf,
    pub plant_bin: PathBuf,
    /// The plant as a driver command, started per the driver launch contract
    /// (`sh -c CMD` with `RTARM_PLANT_CONFIG` etc., see [`crate::driver`]).
    /// `None`: `plant_bin --config plant.toml`, in its own process group too.
    pub plant_cmd: Option<String>,
    /// Receives daemon.toml, plant.toml, daemon.log, plant.log and the telemetry log.
    pub work_dir: PathBuf,
    /// Print a progress line once a second.
    pub progress: bool,
    /// Real-time setup of the controller and of the plant.
    pub daemon_rt: RealtimeConfig,
    pub plant_rt: RealtimeConfig,
    /// Overrun policy of timer pacing.
    pub overrun: OverrunPolicy,
}

/// The default real-time setup of a pacing mode, (controller, plant): for the
/// real-time modes SCHED_FIFO 80, memory locked, controller on CPU 1 and plant
/// on CPU 0 (when there are two); for `fast`, a plain process (a spinning
/// SCHED_FIFO thread would be throttled by the kernel and starve the machine).
pub fn default_realtime(pacing: Pacing) -> (RealtimeConfig, RealtimeConfig) {
    match pacing {
        Pacing::Fast => (RealtimeConfig::default(), RealtimeConfig::default()),
        Pacing::Timer | Pacing::Plant => {
            let two = std::thread::available_parallelism().map_or(1, |n| n.get()) >= 2;
            (
                RealtimeConfig::fifo(80, Some(if two { 1 } else { 0 })),
                RealtimeConfig::fifo(80, Some(0)),
            )
        }
    }
}

/// The default wake-up strategies of a pacing mode, (controller, plant).
///
/// * `timer`: the controller sleeps to its absolute deadline (`clock_nanosleep`);
///   the plant blocks on the command event. Neither spins: on 2 cores two
///   spinning processes leave nothing for the rest of the system, and under
///   SCHED_FIFO a thread that never sleeps is throttled for 50 ms each second.
///   The event wake-up (tens of µs) is off the critical path: the plant's answer
///   is needed only at the next deadline, a whole period later.
/// * `plant`: the plant sleeps to its deadline, the controller blocks on the
///   state event; again no spinning.
/// * `fast`: both spin; it is a simulation study, throughput is the point.
pub fn default_wake(pacing: Pacing) -> (WakeStrategy, WakeStrategy) {
    match pacing {
        Pacing::Timer => (WakeStrategy::Event, WakeStrategy::Event),
        Pacing::Plant => (WakeStrategy::Event, WakeStrategy::Event),
        Pacing::Fast => (WakeStrategy::Spin, WakeStrategy::Spin),
    }
}

/// The controller's config for a scenario (its `[controller]` and `[safety]` sections unchanged).
pub fn daemon_config(s: &Scenario, o: &IpcRunOptions) -> DaemonConfig {
    DaemonConfig {
        ipc: o.ipc.clone(),
        timing: TimingConfig { overrun: o.overrun, ..TimingConfig::new(o.pacing, o.daemon_wake) },
        run: RunLimits { ticks: Some(s.ticks()) },
        realtime: o.daemon_rt,
        safety: s.safety,
        checkpoint: None,
        live_params: Default::default(),
        on_plant_shutdown: Default::default(),
        test_hooks: Default::default(),
        controller: s.controller,
    }
}

/// The plant's config for a scenario.
pub fn plant_config(s: &Scenario, o: &IpcRunOptions) -> PlantSimConfig {
    PlantSimConfig {
        rate_hz: s.controller.rate_hz,
        ipc: o.ipc.clone(),
        timing: TimingConfig::new(o.pacing, o.plant_wake),
        run: RunLimits { ticks: Some(s.ticks()) },
        realtime: o.plant_rt,
        watchdog: simulation_watchdog(),
        initial: s.initial,
        plant: s.plant,
    }
}

/// The watchdog of simulated runs: 500 ms, not the hardware-like 20 ms default.
/// A simulated arm does not move while it waits for a command, so a late
/// command is no hazard, and this VM's scheduling tail reaches tens of
/// milliseconds: a 20 ms watchdog would apply the safe torque now and then and
/// make the run differ from the in-process reference. A lost controller is
/// still detected (in 500 ms).
pub fn simulation_watchdog() -> rtarm_plant_sim::config::WatchdogConfig {
    rtarm_plant_sim::config::WatchdogConfig { deadline_ms: 500.0, ..Default::default() }
}

/// `rtarm-daemon` and `rtarm-plant-sim` next to the running executable (the
/// workspace's target directory), or where the environment variables
/// `RTARM_DAEMON_BIN` / `RTARM_PLANT_SIM_BIN` point.
pub fn locate_binaries() -> anyhow::Result<(PathBuf, PathBuf)> {
    Ok((locate_binary("RTARM_DAEMON_BIN", "rtarm-daemon")?, locate_binary("RTARM_PLANT_SIM_BIN", "rtarm-plant-sim")?))
}

/// One executable of the workspace: where `var` points, else `name` next to
/// the running executable (or one directory up, for test executables in
/// target/<profile>/deps).
pub fn locate_binary(var: &str, name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot find the running executable")?;
    let mut dirs: Vec<PathBuf> = Vec::new();
    if let Some(d) = exe.parent() {
        dirs.push(d.to_path_buf());
        // Test executables live in target/<profile>/deps.
        if let Some(p) = d.parent() {
            dirs.push(p.to_path_buf());
        }
    }
    if let Some(p) = std::env::var_os(var) {
        return Ok(PathBuf::from(p));
    }
    dirs.iter().map(|d| d.join(name)).find(|p| p.is_file()).with_context(|| {
        format!(
            "cannot find the {name} executable next to {} (build it with `cargo build --release`, or set {var})",
            exe.display()
        )
    })
}

/// Result of a two-process run.
#[derive(Debug)]
pub struct IpcRun {
    pub log_path: PathBuf,
    /// Every telemetry message received, in order.
    pub frames: Vec<Telemetry>,
    pub daemon_status: ExitStatus,
    pub plant_status: ExitStatus,
    /// Telemetry sequence numbers that never arrived.
    pub telemetry_gaps: u64,
    pub wall_s: f64,
}

fn spawn(bin: &Path, config: &Path, log: &Path) -> anyhow::Result<Child> {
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

fn signal(child: &Child, sig: Signal) {
    // The pid of a child we own; a stale pid only yields ESRCH.
    let _ = kill(Pid::from_raw(child.id() as i32), sig);
}

/// Stops a child: SIGTERM, then SIGKILL after `grace`.
fn stop(child: &mut Child, grace: Duration) -> anyhow::Result<ExitStatus> {
    if let Some(st) = child.try_wait()? {
        return Ok(st);
    }
    signal(child, Signal::SIGTERM);
    let end = Instant::now() + grace;
    while Instant::now() < end {
        if let Some(st) = child.try_wait()? {
            return Ok(st);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill()?;
    Ok(child.wait()?)
}

/// How long the plant may run on after the controller exited before the run is
/// ended (the plant's own shutdown, on the controller's last command, comes well
/// within it).
const DAEMON_GONE_GRACE: Duration = Duration::from_secs(3);

/// Runs a scenario as two processes and records its telemetry. The scenario
/// must configure every limit of `[safety]` (saturation, rate limit, joint
/// guard): no config the launcher writes runs the arm without them.
pub fn run_ipc(s: &Scenario, o: &IpcRunOptions) -> anyhow::Result<IpcRun> {
    if let Err(field) = s.safety.is_complete() {
        bail!(
            "scenario {}: {field} is not configured: every run has torque saturation (safety.torque-max-nm), a torque-rate \
             limit (safety.torque-rate-max-nm-s) and the joint guard ([safety.joint-guard]); deploy/scenarios/ has examples",
            s.name
        );
    }
    let instance: Instance = o.ipc.validate()?;
    // One run per instance: held for the whole run, and the controller's and the
    // plant's locks probed, so a second run fails here naming the PID, before it
    // starts a process or records another run's telemetry (rtarm_ipc::instance_lock).
    use rtarm_ipc::instance_lock;
    let _run_lock = instance_lock::acquire(&o.ipc, "rtarm-run")?;
    for role in ["rtarm-daemon", "rtarm-plant-sim"] {
        drop(instance_lock::acquire(&o.ipc, role)?);
    }
    std::fs::create_dir_all(&o.work_dir).with_context(|| format!("cannot create {}", o.work_dir.display()))?;
    let dcfg = daemon_config(s, o);
    let pcfg = plant_config(s, o);
    let daemon_toml = o.work_dir.join("daemon.toml");
    std::fs::write(&daemon_toml, toml::to_string(&dcfg)?).with_context(|| format!("cannot write {}", daemon_toml.display()))?;
    let plant_program = match &o.plant_cmd {
        Some(cmd) => DriverProgram::Shell(cmd.clone()),
        None => DriverProgram::Binary(o.plant_bin.clone()),
    };
    let ticks = s.ticks();

    // The recorder subscribes before the daemon exists, so it sees every message.
    let node = rtarm_ipc::open_node(&o.ipc, "rtarm-recorder")?;
    let tel_in = Inbox::<Telemetry>::open(
        &node,
        &instance.telemetry_service(),
        None,
        PubSubSettings::TELEMETRY,
        WakeStrategy::Spin,
        0,
    )?;
    let log_path = o.work_dir.join("telemetry.rtlog");
    let meta = LogMeta {
        scenario_name: s.name.clone(),
        scenario_toml: toml::to_string(s)?,
        pacing: format!("{:?}", o.pacing).to_lowercase(),
        rate_hz: s.controller.rate_hz,
        created_unix_s: std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()),
    };
    let mut writer = LogWriter::create(&log_path, &meta)?;

    let started = Instant::now();
    // Writes plant.toml, logs to plant.log.
    let mut plant = Driver::start(&plant_program, &pcfg, &o.work_dir, "plant")?;
    let mut daemon = match spawn(&o.daemon_bin, &daemon_toml, &o.work_dir.join("daemon.log")) {
        Ok(d) => d,
        Err(e) => {
            let _ = plant.stop(Duration::from_secs(2));
            return Err(e);
        }
    };
    tracing::info!(plant = plant.pid(), daemon = daemon.id(), instance = %instance, "processes started");

    let mut frames: Vec<Telemetry> = Vec::with_capacity(ticks as usize + 1);
    let mut gaps: u64 = 0;
    let mut next_seq: u64 = 0;
    let mut next_progress = Instant::now() + Duration::from_secs(1);
    let mut last_message = Instant::now();
    let silence_limit = Duration::from_secs(15);
    let mut forwarded_signal = false;
    let mut exited: Option<Instant> = None;
    let mut tel_in = Some(tel_in);
    let mut final_at: Option<Instant> = None;
    let mut daemon_gone: Option<Instant> = None;
    loop {
        let mut got = false;
        while let Some(m) = match &tel_in {
            Some(inbox) => inbox.try_recv()?,
            None => None,
        } {
            got = true;
            if m.header.seq > next_seq {
                gaps += m.header.seq - next_seq;
            }
            next_seq = m.header.seq + 1;
            writer.append(&m)?;
            frames.push(m);
            if m.flags & rtarm_protocol::telemetry_flags::FINAL != 0 {
                // The controller waits for its recorders to leave before it exits.
                tel_in = None;
                final_at = Some(Instant::now());
            }
        }
        if got {
            last_message = Instant::now();
        }
        if shutdown::requested() && !forwarded_signal {
            signal(&daemon, Signal::SIGTERM);
            plant.terminate();
            forwarded_signal = true;
        }
        let daemon_exited = daemon.try_wait()?.is_some();
        let done = daemon_exited && plant.try_wait()?.is_some();
        if daemon_exited && !done {
            // The controller is gone (a crash, a kill -9) and the plant holds its safe
            // torque waiting for a controller that will not come: stop it after a grace
            // period, so the run still ends with a summary of what was recorded.
            match daemon_gone {
                None => daemon_gone = Some(Instant::now()),
                Some(t) if t.elapsed() > DAEMON_GONE_GRACE => {
                    tracing::warn!("rtarm-daemon exited while the plant runs: stopping the plant; the summary covers what was recorded");
                    let _ = plant.stop(Duration::from_secs(2));
                    break;
                }
                Some(_) => {}
            }
        }
        if final_at.is_some_and(|t| t.elapsed() > Duration::from_secs(5)) {
            // The processes had 5 s to stop after the last message: stop() below ends them.
            break;
        }
        if done {
            // Both gone: one more drain after a short pause, then stop.
            match exited {
                None => exited = Some(Instant::now()),
                Some(t) if t.elapsed() > Duration::from_millis(50) => break,
                Some(_) => {}
            }
        }
        if !got {
            if last_message.elapsed() > silence_limit && !done && tel_in.is_some() {
                let _ = stop(&mut daemon, Duration::from_secs(2));
                let _ = plant.stop(Duration::from_secs(2));
                bail!(
                    "no telemetry for {} s (see {} and {})",
                    silence_limit.as_secs(),
                    o.work_dir.join("daemon.log").display(),
                    o.work_dir.join("plant.log").display()
                );
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        if o.progress && Instant::now() >= next_progress {
            next_progress += Duration::from_secs(1);
            if let Some(last) = frames.last() {
                eprintln!(
                    "  {}: t = {:6.2} s of {:.0} s ({:3.0} %), {} deadline misses",
                    s.name,
                    last.t_s,
                    s.duration_s,
                    100.0 * frames.len() as f64 / ticks as f64,
                    last.deadline_misses
                );
            }
        }
    }
    writer.flush()?;
    let daemon_status = stop(&mut daemon, Duration::from_secs(2))?;
    let plant_status = plant.stop(Duration::from_secs(2))?;
    writer.finish()?;
    drop(tel_in);
    drop(node);
    if !rtarm_ipc::cleanup_domain(&o.ipc)? {
        tracing::warn!("other iceoryx2 nodes are alive in this domain; its management segment is left in place");
    }
    Ok(IpcRun { log_path, frames, daemon_status, plant_status, telemetry_gaps: gaps, wall_s: started.elapsed().as_secs_f64() })
}
