//! `rtarm conformance --driver CMD`: checks a plant driver against the wire
//! contract (`docs/protocol.md`) by playing the controller's side itself.
//!
//! The driver is started per the driver launch contract ([`rtarm_scenario::driver`]) in
//! a private iceoryx2 domain (a fresh root directory, a unique file prefix and
//! instance), with a short watchdog (`--deadline-ms`, `--latch-after`) written
//! into its config and environment. This module then opens the state and
//! command services with the contract's types and settings, answers the
//! driver's states in lockstep on a timer (the `timer` pacing of the daemon)
//! and provokes each duty of the contract in turn: stale and bad commands,
//! withheld commands (watchdog, latch, reset), and both ways of stopping.
//! Every check is PASS or FAIL with a one-line detail (what was measured,
//! against which bound); [`Rule`s](check) are stated in the report.
//!
//! Phases, and what a failure costs the later ones:
//! 1. start A: `services`, `startup`, then `sequence` and `reply-latency` on it;
//! 2. `torque-applied`, `stale-command`, `bad-command`, then the watchdog
//!    (`watchdog-safe-torque`, `watchdog-latch`, `latch-holds`,
//!    `reset-clears`), then `shutdown-command`: each on the same driver while
//!    it is in lockstep, else on a fresh start (a gap or a status bit is a
//!    failed check, not a lost driver; no reply or an exit is);
//! 3. start B: `shutdown-sigterm`;
//! 4. `state-fields` (every state of every start) and `no-residue`.
//!
//! A driver that never started (A) is not started again: every later check
//! fails as not run.
//!
//! [`run`] is the library entry point (the Python peer's tests call it too);
//! `rtarm conformance` is a thin command-line layer over it.
//!
//! This file holds the options, [`run`] and the context the phases share;
//! `report` the checks and the report, `rules` what each check requires,
//! `session` one start of the driver with our controller side, `phases` the
//! duties provoked and judged.

mod phases;
mod report;
mod rules;
mod session;

pub use report::{Check, Report};
pub use rules::slack_ms;

use nix::errno::Errno;
use nix::fcntl::{Flock, FlockArg};
use rtarm_ipc::{clock, IpcConfig, WakeStrategy};
use rtarm_plant_sim::config::{PlantSimConfig, WatchdogConfig};
use rtarm_protocol::{Instance, JointState, TorqueCommand, PROTOCOL_VERSION};
use rtarm_scenario::driver::DriverProgram;
use rtarm_scenario::scenario::Scenario;
use session::Audit;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};

/// Names of the checks, in report order (stable: tests and the JSON report use them).
pub mod check {
    pub const SERVICES: &str = "services";
    pub const STARTUP: &str = "startup";
    pub const STATE_FIELDS: &str = "state-fields";
    pub const SEQUENCE: &str = "sequence";
    pub const REPLY_LATENCY: &str = "reply-latency";
    pub const TORQUE_APPLIED: &str = "torque-applied";
    pub const STALE_COMMAND: &str = "stale-command";
    pub const BAD_COMMAND: &str = "bad-command";
    pub const WATCHDOG_SAFE_TORQUE: &str = "watchdog-safe-torque";
    pub const WATCHDOG_LATCH: &str = "watchdog-latch";
    pub const LATCH_HOLDS: &str = "latch-holds";
    pub const RESET_CLEARS: &str = "reset-clears";
    pub const SHUTDOWN_COMMAND: &str = "shutdown-command";
    pub const SHUTDOWN_SIGTERM: &str = "shutdown-sigterm";
    pub const NO_RESIDUE: &str = "no-residue";
    pub const ALL: [&str; 15] = [
        SERVICES,
        STARTUP,
        STATE_FIELDS,
        SEQUENCE,
        REPLY_LATENCY,
        TORQUE_APPLIED,
        STALE_COMMAND,
        BAD_COMMAND,
        WATCHDOG_SAFE_TORQUE,
        WATCHDOG_LATCH,
        LATCH_HOLDS,
        RESET_CLEARS,
        SHUTDOWN_COMMAND,
        SHUTDOWN_SIGTERM,
        NO_RESIDUE,
    ];
}

/// How a conformance run is set up.
#[derive(Debug, Clone)]
pub struct ConformanceOptions {
    /// The driver, a shell command (`sh -c`), e.g.
    /// `target/release/rtarm-plant-sim --config "$RTARM_PLANT_CONFIG"`.
    pub driver: String,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Lockstep ticks of the sequence phase.
    pub ticks: u64,
    /// Watchdog deadline the driver is configured with, ms.
    pub deadline_ms: f64,
    /// Watchdog misses in a row before COMM_LOST latches.
    pub latch_after: u32,
    /// Startup timeout: how long the driver has to create its services and
    /// then to publish state 0 once our subscriber is connected, s (also
    /// written as `[timing] startup-timeout-ms`).
    pub timeout_s: f64,
    /// Where the plant configs and driver logs go. `None`: a temporary
    /// directory, removed when every check passed and kept otherwise.
    pub work_dir: Option<PathBuf>,
    /// The arm written into the plant config. `None`: the paper scenario
    /// (deploy/scenarios/paper-ks2.toml, built in).
    pub scenario: Option<Scenario>,
    /// SCHED_FIFO for the driver (in its config, as `rtarm run` does in timer
    /// pacing) and for the measuring thread; each falls back with a warning
    /// where the machine does not permit it.
    pub realtime: bool,
    /// `[timing] wake` of the generated config: how `rtarm-plant-sim` (and a
    /// driver built on `rtarm_ipc`) waits for our commands. Default `event`,
    /// as `rtarm run` configures the plant in timer pacing (no spinning).
    pub driver_wake: WakeStrategy,
}

impl ConformanceOptions {
    /// The defaults: 1000 Hz, 2000 ticks, watchdog 20 ms / 5 misses, 10 s startup timeout.
    pub fn new(driver: impl Into<String>) -> Self {
        Self {
            driver: driver.into(),
            rate_hz: 1000.0,
            ticks: 2000,
            deadline_ms: 20.0,
            latch_after: 5,
            timeout_s: 10.0,
            work_dir: None,
            scenario: None,
            realtime: true,
            driver_wake: rtarm_scenario::ipc_run::default_wake(rtarm_ipc::Pacing::Timer).1,
        }
    }
}

/// Runs the conformance checks against `o.driver` (on a thread of its own, so
/// that the real-time setup of the measuring thread never touches the caller's).
pub fn run(o: &ConformanceOptions) -> Report {
    let opts = o.clone();
    let joined = std::thread::Builder::new().name("rtarm-conformance".into()).spawn(move || run_here(&opts));
    match joined.map(|h| h.join()) {
        Ok(Ok(report)) => report,
        Ok(Err(_)) => error_report(o, "internal error: the conformance thread panicked".into()),
        Err(e) => error_report(o, format!("cannot start the conformance thread: {e}")),
    }
}

fn error_report(o: &ConformanceOptions, e: String) -> Report {
    Report {
        driver: o.driver.clone(),
        measured_against: String::new(),
        protocol_version: PROTOCOL_VERSION,
        rate_hz: o.rate_hz,
        ticks: o.ticks,
        deadline_ms: o.deadline_ms,
        latch_after_misses: o.latch_after,
        slack_ms: slack_ms(o.deadline_ms),
        startup_timeout_ms: (o.timeout_s * 1000.0) as u64,
        instance: String::new(),
        iceoryx2_root: String::new(),
        iceoryx2_prefix: String::new(),
        work_dir: String::new(),
        work_dir_kept: false,
        driver_logs: Vec::new(),
        checks: Vec::new(),
        setup_error: Some(e),
        verdict: "ERROR".into(),
    }
}

static RUNS: AtomicU32 = AtomicU32::new(0);

/// The run cannot go on: a setup failure on our side, or an interruption.
#[derive(Debug)]
enum Abort {
    Setup(String),
    Interrupted,
}

impl From<rtarm_scenario::driver::DriverError> for Abort {
    fn from(e: rtarm_scenario::driver::DriverError) -> Self {
        Abort::Setup(e.to_string())
    }
}

impl From<rtarm_ipc::IpcError> for Abort {
    fn from(e: rtarm_ipc::IpcError) -> Self {
        Abort::Setup(format!("our controller side: {e}"))
    }
}

fn validate(o: &ConformanceOptions) -> Result<(), String> {
    let bad = |flag: &str, value: String, bound: &str| Err(format!("{flag} = {value} is out of range: {bound}"));
    if !(o.rate_hz.is_finite() && (10.0..=100_000.0).contains(&o.rate_hz)) {
        return bad("--rate-hz", o.rate_hz.to_string(), "must lie in [10, 100000] Hz");
    }
    if !(1..=10_000_000).contains(&o.ticks) {
        return bad("--ticks", o.ticks.to_string(), "must lie in [1, 10000000]");
    }
    let period_ms = 1000.0 / o.rate_hz;
    if !(o.deadline_ms.is_finite() && o.deadline_ms >= 2.0 * period_ms && o.deadline_ms <= 60_000.0) {
        return bad("--deadline-ms", o.deadline_ms.to_string(), "must lie in [2 control periods, 60000] ms");
    }
    if !(1..=1000).contains(&o.latch_after) {
        return bad("--latch-after", o.latch_after.to_string(), "must lie in [1, 1000]");
    }
    if !(o.timeout_s.is_finite() && o.timeout_s > 0.0 && o.timeout_s <= 600.0) {
        return bad("--timeout-s", o.timeout_s.to_string(), "must lie in (0, 600] s");
    }
    if o.driver.trim().is_empty() {
        return Err("--driver is empty".into());
    }
    Ok(())
}

/// Everything the phases share.
struct Ctx {
    program: DriverProgram,
    cfg: PlantSimConfig,
    ipc: IpcConfig,
    ice: iceoryx2::config::Config,
    instance: Instance,
    id: u32,
    period_ns: u64,
    period_s: f64,
    deadline_ns: u64,
    slack_ns: u64,
    startup_ns: u64,
    latch_after: u32,
    ticks: u64,
    work_dir: PathBuf,
    starts: u32,
    logs: Vec<PathBuf>,
    /// Per-state field audit, over every start.
    audit: Audit,
    /// Node census after each clean stop: (which stop, alive, dead).
    census: Vec<(String, usize, usize)>,
}

impl Ctx {
    fn ms(ns: u64) -> f64 {
        ns as f64 / 1e6
    }

    fn deadline_ms(&self) -> f64 {
        Self::ms(self.deadline_ns)
    }

    /// How long to wait for a state while commands are withheld before calling it missing.
    fn withheld_limit_ns(&self) -> u64 {
        self.deadline_ns + self.slack_ns + self.deadline_ns.max(100_000_000)
    }
}

fn run_here(o: &ConformanceOptions) -> Report {
    let mut report = error_report(o, String::new());
    report.setup_error = None;
    if let Err(e) = validate(o) {
        report.setup_error = Some(e);
        report.verdict = "ERROR".into();
        return report;
    }
    // One conformance run per machine at a time: two lockstep pairs on the
    // same CPUs would only measure each other.
    let waited_from = clock::now_ns();
    let _turn = match MachineTurn::take() {
        Ok(t) => t,
        Err(e) => return fail_setup(report, e),
    };
    let waited_s = (clock::now_ns() - waited_from) as f64 / 1e9;
    // The private domain.
    let n = RUNS.fetch_add(1, Ordering::SeqCst);
    let tag = format!("{}_{n}", std::process::id());
    let root = match tempfile::Builder::new().prefix("rtarm-conformance-iox2-").tempdir() {
        Ok(r) => r,
        Err(e) => return fail_setup(report, format!("cannot create the iceoryx2 root directory: {e}")),
    };
    let ipc = IpcConfig {
        instance: format!("conformance-{tag}").replace('_', "-"),
        iceoryx2_root: Some(root.path().to_path_buf()),
        iceoryx2_prefix: Some(format!("rtc{tag}_")),
        ..IpcConfig::default()
    };
    report.instance = ipc.instance.clone();
    report.iceoryx2_root = root.path().display().to_string();
    report.iceoryx2_prefix = ipc.iceoryx2_prefix.clone().unwrap_or_default();
    let (work_dir, temp_work) = match &o.work_dir {
        Some(d) => match std::fs::create_dir_all(d) {
            Ok(()) => (d.clone(), None),
            Err(e) => return fail_setup(report, format!("cannot create the work directory {}: {e}", d.display())),
        },
        None => match tempfile::Builder::new().prefix("rtarm-conformance-").tempdir() {
            Ok(t) => (t.path().to_path_buf(), Some(t)),
            Err(e) => return fail_setup(report, format!("cannot create a work directory: {e}")),
        },
    };
    report.work_dir = work_dir.display().to_string();
    report.work_dir_kept = true;

    let ctx = match context(o, ipc, work_dir) {
        Ok(c) => c,
        Err(e) => {
            let mut r = fail_setup(report, e);
            r.work_dir_kept = keep(temp_work, false);
            return r;
        }
    };
    report.startup_timeout_ms = ctx.cfg.timing.startup_timeout_ms;
    let rt = measuring_thread_realtime(o);
    report.measured_against = measured_against(o, &ctx, &rt, waited_s);

    let mut ctx = ctx;
    let mut checks: Vec<Check> = Vec::new();
    let outcome = phases::phases(&mut ctx, &mut checks);
    report.driver_logs = ctx.logs.iter().map(|p| p.display().to_string()).collect();
    match outcome {
        Ok(()) => {}
        Err(Abort::Setup(e)) => report.setup_error = Some(e),
        Err(Abort::Interrupted) => report.setup_error = Some("interrupted".into()),
    }
    report.checks = checks;
    // Never leave the domain behind, whatever happened (residue was checked above).
    let _ = rtarm_ipc::cleanup_domain(&ctx.ipc);
    remove_prefixed_shm(&report.iceoryx2_prefix);
    drop(root);
    report.verdict = if report.setup_error.is_some() {
        "ERROR".into()
    } else if report.passed() {
        "PASS".into()
    } else {
        "FAIL".into()
    };
    report.work_dir_kept = keep(temp_work, report.passed());
    report
}

/// Puts the measuring thread (this one) on the real-time setup of the
/// controller in timer pacing, where `o.realtime` asks for it; describes what it got.
fn measuring_thread_realtime(o: &ConformanceOptions) -> String {
    if o.realtime {
        let (ours, _) = rtarm_scenario::ipc_run::default_realtime(rtarm_ipc::Pacing::Timer);
        let r = rtarm_ipc::rt::apply(&rtarm_ipc::RealtimeConfig { lock_memory: false, prefault_stack_kib: 0, ..ours });
        for w in &r.warnings {
            tracing::warn!("conformance controller thread: {w}");
        }
        if r.flags & rtarm_ipc::rt::rt_flags::FIFO != 0 {
            format!("SCHED_FIFO {}{}", r.priority, r.cpu.map_or(String::new(), |c| format!(" on CPU {c}")))
        } else {
            "SCHED_OTHER (SCHED_FIFO refused)".to_string()
        }
    } else {
        "SCHED_OTHER".to_string()
    }
}

/// What the run is measured against, for the report's header.
fn measured_against(o: &ConformanceOptions, ctx: &Ctx, rt: &str, waited_s: f64) -> String {
    format!(
        "the rtarm conformance controller (rtarm-conformance {}, iceoryx2 0.10) and docs/protocol.md: protocol version {}, \
         JointState {} B / TorqueCommand {} B, {} Hz (T = {} ms), timer pacing, {} lockstep ticks, watchdog deadline {} ms \
         + slack {} ms, latch after {} misses, startup timeout {} ms; plant config [timing] pacing timer, wake {}; \
         controller thread {rt}{}",
        env!("CARGO_PKG_VERSION"),
        PROTOCOL_VERSION,
        std::mem::size_of::<JointState>(),
        std::mem::size_of::<TorqueCommand>(),
        o.rate_hz,
        1000.0 / o.rate_hz,
        o.ticks,
        o.deadline_ms,
        slack_ms(o.deadline_ms),
        o.latch_after,
        ctx.cfg.timing.startup_timeout_ms,
        match o.driver_wake {
            WakeStrategy::Spin => "spin",
            WakeStrategy::Event => "event",
            WakeStrategy::SleepThenSpin => "sleep-then-spin",
        },
        if waited_s >= 0.1 { format!("; waited {waited_s:.1} s for another conformance run to finish") } else { String::new() },
    )
}

/// An exclusive `flock` on `$TMPDIR/rtarm-conformance.lock`, held for a run
/// (released when dropped).
struct MachineTurn {
    _lock: Flock<std::fs::File>,
}

impl MachineTurn {
    fn take() -> Result<Self, String> {
        let path = std::env::temp_dir().join("rtarm-conformance.lock");
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| format!("cannot open {}: {e}", path.display()))?;
        let mut f = match Flock::lock(f, FlockArg::LockExclusiveNonblock) {
            Ok(lock) => return Ok(Self { _lock: lock }),
            Err((f, _)) => f,
        };
        tracing::info!(lock = %path.display(), "another conformance run is in progress; waiting for it");
        loop {
            match Flock::lock(f, FlockArg::LockExclusive) {
                Ok(lock) => return Ok(Self { _lock: lock }),
                Err((_, e)) if e != Errno::EINTR => {
                    return Err(format!("cannot lock {}: {}", path.display(), std::io::Error::from(e)))
                }
                Err((back, _)) => f = back,
            }
            if rtarm_ipc::shutdown::requested() {
                return Err("interrupted".into());
            }
        }
    }
}

fn fail_setup(mut r: Report, e: String) -> Report {
    r.setup_error = Some(e);
    r.verdict = "ERROR".into();
    r
}

/// Keeps a temporary work directory unless everything passed; returns whether the directory remains.
fn keep(temp: Option<tempfile::TempDir>, passed: bool) -> bool {
    match temp {
        None => true,
        Some(t) if passed => {
            drop(t);
            false
        }
        Some(t) => {
            let _ = t.keep();
            true
        }
    }
}

fn context(o: &ConformanceOptions, ipc: IpcConfig, work_dir: PathBuf) -> Result<Ctx, String> {
    let instance = ipc.validate().map_err(|e| e.to_string())?;
    let s = match &o.scenario {
        Some(s) => s.clone(),
        None => Scenario::parse(include_str!("../../deploy/scenarios/paper-ks2.toml"), "built-in paper-ks2")
            .map_err(|e| e.to_string())?,
    };
    let (_, plant_rt) = rtarm_scenario::ipc_run::default_realtime(rtarm_ipc::Pacing::Timer);
    let mut timing = rtarm_ipc::TimingConfig::new(rtarm_ipc::Pacing::Timer, o.driver_wake);
    timing.startup_timeout_ms = (o.timeout_s * 1000.0).round().max(1.0) as u64;
    let cfg = PlantSimConfig {
        rate_hz: o.rate_hz,
        ipc: ipc.clone(),
        timing,
        run: Default::default(),
        realtime: if o.realtime { plant_rt } else { Default::default() },
        watchdog: WatchdogConfig { deadline_ms: o.deadline_ms, latch_after_misses: o.latch_after, ..Default::default() },
        initial: s.initial,
        plant: s.plant,
    };
    // The file must be one rtarm-plant-sim accepts.
    let text = toml::to_string(&cfg).map_err(|e| format!("cannot serialise the plant config: {e}"))?;
    PlantSimConfig::parse(&text, "the generated plant config").map_err(|e| e.to_string())?;
    let ice = rtarm_ipc::ports::iceoryx2_config(&ipc).map_err(|e| e.to_string())?;
    let period_ns = rtarm_ipc::period_ns(o.rate_hz);
    let deadline_ns = (o.deadline_ms * 1e6) as u64;
    Ok(Ctx {
        program: DriverProgram::Shell(o.driver.clone()),
        id: instance.id(),
        audit: Audit::new(instance.id(), &instance, 1.0 / o.rate_hz),
        instance,
        cfg,
        ipc,
        ice,
        period_ns,
        period_s: 1.0 / o.rate_hz,
        deadline_ns,
        slack_ns: (slack_ms(o.deadline_ms) * 1e6) as u64,
        startup_ns: (o.timeout_s * 1e9) as u64,
        latch_after: o.latch_after,
        ticks: o.ticks,
        work_dir,
        starts: 0,
        logs: Vec::new(),
        census: Vec::new(),
    })
}

/// Our prefix is unique to this run: what is left of it in /dev/shm is ours to remove.
fn remove_prefixed_shm(prefix: &str) {
    if prefix.is_empty() {
        return;
    }
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}
