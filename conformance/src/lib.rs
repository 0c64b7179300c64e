//! `rtarm conformance --driver CMD`: checks a plant driver against the wire
//! contract (`docs/protocol.md`) by playing the controller's side itself.
//!
//! The driver is started per the driver launch contract ([`crate::driver`]) in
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

use rtarm_scenario::driver::{Driver, DriverProgram};
use rtarm_scenario::scenario::Scenario;
use iceoryx2::prelude::{ipc, BackpressureStrategy, CallbackProgression, MessagingPattern, ServiceName, ZeroCopySend};
use iceoryx2::service::Service as _;
use rtarm_ipc::{clock, Inbox, IpcConfig, Node, Outbox, PubSubSettings, Received, WakeStrategy};
use rtarm_plant_sim::config::{PlantSimConfig, WatchdogConfig};
use rtarm_protocol::{command_flags, command_mode, state_status, Header, Instance, JointState, TorqueCommand, PROTOCOL_VERSION};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitStatus;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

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

/// One check's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    pub name: String,
    pub pass: bool,
    /// What PASS means, with its bounds.
    pub rule: String,
    /// What was measured (or why it was not).
    pub detail: String,
    /// Measured numbers (units in the key).
    #[serde(default)]
    pub values: BTreeMap<String, f64>,
}

/// The result of a conformance run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// The driver command under test.
    pub driver: String,
    /// What it was measured against (our controller side, the contract, the settings).
    pub measured_against: String,
    pub protocol_version: u32,
    pub rate_hz: f64,
    pub ticks: u64,
    pub deadline_ms: f64,
    pub latch_after_misses: u32,
    pub slack_ms: f64,
    pub startup_timeout_ms: u64,
    pub instance: String,
    pub iceoryx2_root: String,
    pub iceoryx2_prefix: String,
    pub work_dir: String,
    /// Whether `work_dir` is still there after the run.
    pub work_dir_kept: bool,
    /// Log file of each start of the driver.
    pub driver_logs: Vec<String>,
    pub checks: Vec<Check>,
    /// Set when the run could not be carried out (exit status 2).
    pub setup_error: Option<String>,
    /// "PASS", "FAIL" or "ERROR".
    pub verdict: String,
}

impl Report {
    pub fn check(&self, name: &str) -> Option<&Check> {
        self.checks.iter().find(|c| c.name == name)
    }

    pub fn failed(&self) -> usize {
        self.checks.iter().filter(|c| !c.pass).count()
    }

    pub fn passed(&self) -> bool {
        self.setup_error.is_none() && self.failed() == 0 && self.checks.len() == check::ALL.len()
    }

    /// 0 every check passed, 1 a check failed, 2 setup error.
    pub fn exit_code(&self) -> u8 {
        if self.setup_error.is_some() {
            2
        } else if self.passed() {
            0
        } else {
            1
        }
    }

    /// The last line: `conformance: PASS (n/n)`, `conformance: FAIL (k failed)` or `conformance: ERROR: ...`.
    pub fn summary_line(&self) -> String {
        match &self.setup_error {
            Some(e) => format!("conformance: ERROR: {e}"),
            None if self.passed() => format!("conformance: PASS ({}/{})", self.checks.len(), self.checks.len()),
            None => format!("conformance: FAIL ({} failed)", self.failed()),
        }
    }

    /// The human-readable report: header, table of checks (the rule under each
    /// failed one), the summary line.
    pub fn render(&self) -> String {
        let mut out = String::new();
        out.push_str(&format!("rtarm conformance\n  driver:   {}\n  against:  {}\n", self.driver, self.measured_against));
        out.push_str(&format!(
            "  work dir: {}{}\n",
            self.work_dir,
            if self.work_dir_kept { "" } else { " (removed)" }
        ));
        if !self.checks.is_empty() {
            let w = self.checks.iter().map(|c| c.name.len()).max().unwrap_or(5).max(5);
            out.push_str(&format!("\n  {:<w$}  result  detail\n", "check"));
            for c in &self.checks {
                out.push_str(&format!("  {:<w$}  {:<6}  {}\n", c.name, if c.pass { "PASS" } else { "FAIL" }, c.detail));
                if !c.pass {
                    out.push_str(&format!("  {:<w$}          rule: {}\n", "", c.rule));
                }
            }
        }
        if !self.passed() && self.work_dir_kept {
            for l in &self.driver_logs {
                out.push_str(&format!("  driver log: {l}\n"));
            }
        }
        out.push('\n');
        out.push_str(&self.summary_line());
        out.push('\n');
        out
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

/// Slack of the watchdog timing: max(5 ms, 50 % of the deadline).
pub fn slack_ms(deadline_ms: f64) -> f64 {
    (0.5 * deadline_ms).max(5.0)
}

/// Lower tolerance of the watchdog timing (a safe state may arrive this much
/// before the deadline, measured between our arrival times), ns.
const EARLY_TOLERANCE_NS: u64 = 1_000_000;
/// |t_s - seq T| allowed, s.
const T_S_TOLERANCE_S: f64 = 1e-6;
/// Torque of the torque-applied probe, N m.
const TORQUE_PROBE_NM: f64 = 1.0;
/// Smallest velocity change that counts, rad/s.
const TORQUE_EPS_RAD_S: f64 = 1e-6;
/// How long a driver may take to stop (last state and exit), ms.
const SHUTDOWN_LIMIT_MS: u64 = 2000;
/// Lockstep ticks of the second start before its SIGTERM.
const SIGTERM_WARMUP_TICKS: u64 = 10;
const KNOWN_STATUS: u32 =
    state_status::SAFE_TORQUE | state_status::COMM_LOST | state_status::PLANT_FAULT | state_status::SHUTDOWN;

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
    let rt = if o.realtime {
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
    };
    report.measured_against = format!(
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
    );

    let mut ctx = ctx;
    let mut checks: Vec<Check> = Vec::new();
    let outcome = phases(&mut ctx, &mut checks);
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

/// An exclusive `flock` on `$TMPDIR/rtarm-conformance.lock`, held for a run
/// (released when the file is closed).
struct MachineTurn {
    _lock: std::fs::File,
}

impl MachineTurn {
    fn take() -> Result<Self, String> {
        use std::os::unix::io::AsRawFd;
        let path = std::env::temp_dir().join("rtarm-conformance.lock");
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| format!("cannot open {}: {e}", path.display()))?;
        // SAFETY: flock on a file descriptor we own.
        if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            tracing::info!(lock = %path.display(), "another conformance run is in progress; waiting for it");
            loop {
                // SAFETY: as above.
                if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX) } == 0 {
                    break;
                }
                let e = std::io::Error::last_os_error();
                if e.raw_os_error() != Some(libc::EINTR) {
                    return Err(format!("cannot lock {}: {e}", path.display()));
                }
                if rtarm_ipc::shutdown::requested() {
                    return Err("interrupted".into());
                }
            }
        }
        Ok(Self { _lock: f })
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

fn make(name: &str, pass: bool, rule: impl Into<String>, detail: impl Into<String>) -> Check {
    Check { name: name.into(), pass, rule: rule.into(), detail: detail.into(), values: BTreeMap::new() }
}

/// Adds measured numbers (non-finite ones are left out: JSON has no NaN).
fn with(mut c: Check, values: &[(&str, f64)]) -> Check {
    for (k, v) in values {
        if v.is_finite() {
            c.values.insert((*k).to_string(), *v);
        }
    }
    c
}

// ---------------------------------------------------------------------------
// The rules, worded once.

fn rule_services(c: &Ctx) -> String {
    format!(
        "the driver creates {} ({}) and {} ({}) with the contract's type name, size, alignment and settings \
         (buffer 8, history 1, safe overflow, 1 publisher / 4 subscribers, 8 nodes, 2 borrowed samples) and the \
         state-ready event (2 notifiers, 4 listeners, 8 nodes) within the startup timeout; ours open with our types and \
         settings; its publisher and subscriber are connected and state 0 is notified on state-ready (within 100 ms of its arrival)",
        c.instance.state_service(),
        type_name::<JointState>(),
        c.instance.command_service(),
        type_name::<TorqueCommand>()
    )
}

fn rule_startup(c: &Ctx) -> String {
    format!(
        "state 0 arrives within startup-timeout-ms = {} after our subscriber connects, with seq 0, protocol_version {}, \
         instance_id = FNV-1a({:?}) = {:#010x}, session != 0, status 0, finite values, t_s = 0",
        c.startup_ns / 1_000_000,
        PROTOCOL_VERSION,
        c.instance.as_str(),
        c.id
    )
}

fn rule_fields(c: &Ctx) -> String {
    format!(
        "every state received: protocol_version {}, instance_id {:#010x}, session != 0, only known status bits (0x{:x}), \
         finite values, |t_s - seq x T| <= {} s (SHUTDOWN and PLANT_FAULT states repeat the last good state and are exempt \
         from the t_s rule)",
        PROTOCOL_VERSION, c.id, KNOWN_STATUS, T_S_TOLERANCE_S
    )
}

fn rule_sequence(c: &Ctx) -> String {
    format!(
        "over {} lockstep ticks (a CONTROL command per state, timer-paced at T, gentle torques |tau| <= 0.2 N m): no state \
         arrives before its command is sent, state k+1 follows command k (no gap, no repeat), the session stays constant, \
         stamp_ns strictly increases, and no state carries a status bit",
        c.ticks
    )
}

fn rule_latency(c: &Ctx) -> String {
    format!(
        "latency = our command's publication to the next state's arrival (our CLOCK_MONOTONIC), over every sequence tick: \
         p99 <= T = {} ms and max < the watchdog deadline {} ms",
        Ctx::ms(c.period_ns),
        c.deadline_ms()
    )
}

fn rule_torque(k: u64) -> String {
    format!(
        "per joint j, lockstep from the current state: {k} ticks of zero torque change theta_dot_j by d0, then {k} ticks of \
         +{TORQUE_PROBE_NM} N m on joint j alone by d+, then {k} of -{TORQUE_PROBE_NM} N m by d- (then {k} zero); PASS when \
         d+ > d0 + {TORQUE_EPS_RAD_S} and d- < d0 - {TORQUE_EPS_RAD_S} rad/s (the diagonal of M^-1 is positive: a joint \
         driven alone accelerates in the commanded direction; a weak sanity check of the torque's sign and joint order, not \
         of the dynamics)"
    )
}

fn stale_wait_ns(c: &Ctx) -> u64 {
    ((c.deadline_ns as f64 * 0.4) as u64).clamp(1_000_000, 50_000_000)
}

fn rule_stale(c: &Ctx) -> String {
    format!(
        "commands answering older states (state_seq = k-1 and 0 while state k is current) are discarded: no state is \
         published within {} ms (0.4 x deadline, 1-50 ms), and the command for state k then yields state k+1 without \
         SAFE_TORQUE",
        Ctx::ms(stale_wait_ns(c))
    )
}

fn rule_bad(c: &Ctx) -> String {
    format!(
        "a CONTROL command with tau = NaN, +inf, or {} N m (> 1e4) is answered, before the watchdog deadline {} ms, by \
         state k+1 with SAFE_TORQUE and without COMM_LOST; the next good command yields a state with status 0",
        2.0 * rtarm_plant_sim::server::MAX_COMMAND_TORQUE_NM,
        c.deadline_ms()
    )
}

fn rule_watchdog(c: &Ctx) -> String {
    format!(
        "with the command withheld, each next state carries SAFE_TORQUE and arrives {}..{} ms after the previous state \
         (deadline {} ms - 1 ms .. deadline + slack, slack = max(5 ms, 50 % of the deadline) = {} ms; times between our \
         arrivals); checked on every withheld period up to the latch",
        c.deadline_ms() - Ctx::ms(EARLY_TOLERANCE_NS),
        c.deadline_ms() + Ctx::ms(c.slack_ns),
        c.deadline_ms(),
        Ctx::ms(c.slack_ns)
    )
}

fn rule_latch(c: &Ctx) -> String {
    format!(
        "with commands withheld, the state after exactly latch-after-misses = {} misses in a row is the first with \
         COMM_LOST (together with SAFE_TORQUE); we withhold at most {} periods",
        c.latch_after,
        c.latch_after + 3
    )
}

fn rule_latch_holds(c: &Ctx) -> String {
    format!(
        "while latched, a CONTROL command answering the current state does not clear the latch: the next state (within {} ms) \
         still carries COMM_LOST",
        Ctx::ms(c.withheld_limit_ns())
    )
}

fn rule_reset(c: &Ctx) -> String {
    format!(
        "while latched, a RESET command answering the current state is answered before the deadline {} ms by state k+1 \
         without COMM_LOST; a CONTROL command after it yields a state with status 0",
        c.deadline_ms()
    )
}

fn rule_shutdown_command() -> String {
    format!(
        "a SAFE command with the SHUTDOWN flag answering state k: the driver publishes a state with the SHUTDOWN bit and \
         exits with status 0, both within {SHUTDOWN_LIMIT_MS} ms of the command"
    )
}

fn rule_sigterm() -> String {
    format!(
        "a second start of the driver, {SIGTERM_WARMUP_TICKS} lockstep ticks, then SIGTERM to the driver (every process of its \
         group but a waiting `sh -c` wrapper): it publishes a state with the SHUTDOWN bit (we answer it with our SAFE+SHUTDOWN last command) and exits with status 0, both \
         within {SHUTDOWN_LIMIT_MS} ms of the signal"
    )
}

fn rule_residue(c: &Ctx) -> String {
    format!(
        "after each clean stop of the driver (and our node dropped) the domain has no node left, alive or dead (a dead node \
         is a driver that did not release its iceoryx2 resources); after rtarm_ipc::cleanup_domain no file with the prefix \
         {:?} is left in /dev/shm or under the root",
        c.ipc.iceoryx2_prefix.as_deref().unwrap_or("")
    )
}

// ---------------------------------------------------------------------------
// Per-state audit.

struct Audit {
    id: u32,
    instance: String,
    period_s: f64,
    states: u64,
    bad: u64,
    first: Vec<String>,
}

impl Audit {
    fn new(id: u32, instance: &Instance, period_s: f64) -> Self {
        Self { id, instance: instance.as_str().to_string(), period_s, states: 0, bad: 0, first: Vec::new() }
    }

    fn look(&mut self, s: &JointState) {
        self.states += 1;
        if let Some(why) = field_problem(s, self.id, &self.instance, self.period_s) {
            self.bad += 1;
            if self.first.len() < 3 {
                self.first.push(format!("state {}: {why}", s.header.seq));
            }
        }
    }
}

/// The first thing wrong with a state's fields, if any.
fn field_problem(s: &JointState, id: u32, instance: &str, period_s: f64) -> Option<String> {
    if s.header.protocol_version != PROTOCOL_VERSION {
        return Some(format!("protocol_version {} (ours is {PROTOCOL_VERSION})", s.header.protocol_version));
    }
    if s.header.instance_id != id {
        return Some(format!("instance_id {:#010x} (FNV-1a of {instance:?} is {id:#010x})", s.header.instance_id));
    }
    if s.session == 0 {
        return Some("session 0 (must be nonzero)".into());
    }
    if s.status & !KNOWN_STATUS != 0 {
        return Some(format!("unknown status bits {:#x}", s.status & !KNOWN_STATUS));
    }
    let fields: [(&str, &[f64]); 5] =
        [("t_s", std::slice::from_ref(&s.t_s)), ("theta", &s.theta), ("theta_dot", &s.theta_dot), ("x", &s.x), ("x_dot", &s.x_dot)];
    for (name, v) in fields {
        if let Some(x) = v.iter().find(|x| !x.is_finite()) {
            return Some(format!("{name} holds {x}"));
        }
    }
    let expected = s.header.seq as f64 * period_s;
    if s.status & (state_status::SHUTDOWN | state_status::PLANT_FAULT) == 0 && (s.t_s - expected).abs() > T_S_TOLERANCE_S {
        return Some(format!("t_s = {} s, expected seq x T = {expected} s", s.t_s));
    }
    None
}

// ---------------------------------------------------------------------------
// One start of the driver with our controller side.

enum Got {
    State(JointState, u64),
    Timeout,
    Exited(ExitStatus),
}

struct Session {
    // Field order is drop order: our ports, our node, then the driver.
    states: Inbox<JointState>,
    commands: Outbox<TorqueCommand>,
    node: Node,
    driver: Driver,
    id: u32,
    cmd_seq: u64,
    /// The last state received and its arrival time.
    cur: JointState,
    cur_at: u64,
    /// Why the session is no longer in lockstep (then it is not reused).
    broken: Option<String>,
    /// Timer grid of paced commands.
    grid_t0: u64,
    grid_k: u64,
}

impl Session {
    fn send(&mut self, state_seq: u64, mode: u32, flags: u32, tau: [f64; 3]) -> Result<u64, Abort> {
        let now = clock::now_ns();
        let cmd = TorqueCommand { header: Header::new(self.id, self.cmd_seq, now), state_seq, mode, flags, tau };
        self.cmd_seq += 1;
        self.commands.send(&cmd)?;
        Ok(now)
    }

    /// Sends a command answering the current state at the next slot of the timer grid.
    fn send_paced(&mut self, period_ns: u64, mode: u32, tau: [f64; 3]) -> Result<u64, Abort> {
        self.grid_k += 1;
        let due = self.grid_t0 + self.grid_k * period_ns;
        let now = clock::now_ns();
        if due + period_ns < now || due < self.cur_at {
            // Far behind (a withheld phase) or the grid is older than the state: restart it here.
            self.grid_t0 = now.max(self.cur_at);
            self.grid_k = 0;
        } else if due > now {
            clock::sleep_until_ns(due);
        }
        self.send(self.cur.header.seq, mode, 0, tau)
    }

    /// Waits for the next state until `deadline_ns` (our monotonic clock),
    /// watching the driver process; every state is audited and becomes current.
    fn recv_until(&mut self, audit: &mut Audit, deadline_ns: u64) -> Result<Got, Abort> {
        loop {
            let now = clock::now_ns();
            let chunk = deadline_ns.min(now + 50_000_000);
            match self.states.recv_until(chunk, None)? {
                Received::Message(m) => {
                    let at = clock::now_ns();
                    audit.look(&m);
                    self.cur = m;
                    self.cur_at = at;
                    return Ok(Got::State(m, at));
                }
                Received::Shutdown => return Err(Abort::Interrupted),
                Received::Timeout => {
                    if let Some(st) = self.driver.try_wait()? {
                        // One last look: it may have published before it went.
                        if let Some(m) = self.states.try_recv()? {
                            let at = clock::now_ns();
                            audit.look(&m);
                            self.cur = m;
                            self.cur_at = at;
                            return Ok(Got::State(m, at));
                        }
                        return Ok(Got::Exited(st));
                    }
                    if clock::now_ns() >= deadline_ns {
                        return Ok(Got::Timeout);
                    }
                }
            }
        }
    }

    /// One good lockstep tick: a paced CONTROL command, the next state in
    /// sequence within deadline + slack, no status bit. `None` marks the session broken.
    fn tick(&mut self, c: &mut Ctx, tau: [f64; 3]) -> Result<Option<(JointState, u64, u64)>, Abort> {
        let expect = self.cur.header.seq + 1;
        let sent = self.send_paced(c.period_ns, command_mode::CONTROL, tau)?;
        let why = match self.recv_until(&mut c.audit, sent + c.deadline_ns + c.slack_ns)? {
            Got::State(m, at) if m.header.seq == expect && m.status == 0 => return Ok(Some((m, sent, at))),
            Got::State(m, _) => format!("state {} with status {:#x} after command for {}", m.header.seq, m.status, expect - 1),
            Got::Timeout => format!("no state within {} ms of the command for state {}", Ctx::ms(c.deadline_ns + c.slack_ns), expect - 1),
            Got::Exited(st) => format!("the driver exited ({st}) waiting for state {expect}"),
        };
        self.broken.get_or_insert(why);
        Ok(None)
    }
}

fn type_name<T: ZeroCopySend>() -> &'static str {
    // SAFETY: only reads the name our own derive gave the type.
    unsafe { <T as ZeroCopySend>::type_name() }
}

fn service_name(name: &str) -> Result<ServiceName, Abort> {
    ServiceName::new(name).map_err(|e| Abort::Setup(format!("service name {name:?}: {e:?}")))
}

fn exists(c: &Ctx, name: &str, pattern: MessagingPattern) -> Result<bool, Abort> {
    ipc::Service::does_exist(&service_name(name)?, &c.ice, pattern)
        .map_err(|e| Abort::Setup(format!("cannot look up service {name:?}: {e:?}")))
}

/// How a publish-subscribe service's static config differs from the contract's.
fn pubsub_mismatches<T: ZeroCopySend>(c: &Ctx, name: &str) -> Result<Vec<String>, Abort> {
    let details = ipc::Service::details(&service_name(name)?, &c.ice, MessagingPattern::PublishSubscribe)
        .map_err(|e| Abort::Setup(format!("cannot read service {name:?}: {e:?}")))?;
    let Some(d) = details else { return Ok(vec![format!("{name} does not exist")]) };
    let s = d.static_details.publish_subscribe();
    let p = &s.message_type_details().payload;
    let mut out = Vec::new();
    let want = PubSubSettings::LOCKSTEP;
    let mut cmp = |what: &str, got: String, want: String| {
        if got != want {
            out.push(format!("{name}: {what} {got} (contract: {want})"));
        }
    };
    cmp("payload type name", p.type_name().to_string(), type_name::<T>().to_string());
    cmp("payload size", p.size().to_string(), std::mem::size_of::<T>().to_string());
    cmp("payload alignment", p.alignment().to_string(), std::mem::align_of::<T>().to_string());
    cmp("subscriber max buffer size", s.subscriber_max_buffer_size().to_string(), want.subscriber_max_buffer_size.to_string());
    cmp("history size", s.history_size().to_string(), want.history_size.to_string());
    cmp("safe overflow", s.has_safe_overflow().to_string(), want.safe_overflow.to_string());
    cmp("max publishers", s.max_publishers().to_string(), want.max_publishers.to_string());
    cmp("max subscribers", s.max_subscribers().to_string(), want.max_subscribers.to_string());
    cmp("max nodes", s.max_nodes().to_string(), want.max_nodes.to_string());
    cmp(
        "subscriber max borrowed samples",
        s.subscriber_max_borrowed_samples().to_string(),
        want.subscriber_max_borrowed_samples.to_string(),
    );
    Ok(out)
}

fn event_mismatches(c: &Ctx, name: &str) -> Result<Vec<String>, Abort> {
    use rtarm_protocol::event_service as e;
    let details = ipc::Service::details(&service_name(name)?, &c.ice, MessagingPattern::Event)
        .map_err(|err| Abort::Setup(format!("cannot read service {name:?}: {err:?}")))?;
    let Some(d) = details else { return Ok(vec![format!("{name} does not exist")]) };
    let s = d.static_details.event();
    let mut out = Vec::new();
    for (what, got, want) in [
        ("max notifiers", s.max_notifiers(), e::MAX_NOTIFIERS),
        ("max listeners", s.max_listeners(), e::MAX_LISTENERS),
        ("max nodes", s.max_nodes(), e::MAX_NODES),
    ] {
        if got != want {
            out.push(format!("{name}: {what} {got} (contract: {want})"));
        }
    }
    Ok(out)
}

fn tail(d: &Driver) -> String {
    let t = d.log_tail(3).replace('\n', " | ");
    if t.is_empty() {
        format!("log {} is empty", d.log_path().display())
    } else {
        format!("log {}: {t}", d.log_path().display())
    }
}

/// What a start of the driver came to.
struct Start {
    session: Option<Session>,
    services: Check,
    startup: Check,
}

/// Starts the driver and our side, up to state 0.
fn start(c: &mut Ctx, label: &str) -> Result<Start, Abort> {
    c.starts += 1;
    let mut driver = Driver::start(&c.program, &c.cfg, &c.work_dir, label)?;
    c.logs.push(driver.log_path().to_path_buf());
    let (rs, ru) = (rule_services(c), rule_startup(c));
    let fail = |services: String, startup: String| Start {
        session: None,
        services: make(check::SERVICES, false, rs.clone(), services),
        startup: make(check::STARTUP, false, ru.clone(), startup),
    };
    let state_service = c.instance.state_service();
    let command_service = c.instance.command_service();
    let started = clock::now_ns();
    // 1. The driver creates the state service.
    loop {
        if rtarm_ipc::shutdown::requested() {
            return Err(Abort::Interrupted);
        }
        if exists(c, &state_service, MessagingPattern::PublishSubscribe)? {
            break;
        }
        if let Some(st) = driver.try_wait()? {
            let why = format!("the driver exited ({st}) {:.0} ms after its start without creating {state_service}; {}", Ctx::ms(clock::now_ns() - started), tail(&driver));
            return Ok(fail(why.clone(), format!("no state 0: {why}")));
        }
        if clock::now_ns() >= started + c.startup_ns {
            let why = format!("no {state_service} within {} ms of the driver's start", c.startup_ns / 1_000_000);
            let _ = driver.stop(Duration::from_secs(2));
            return Ok(fail(format!("{why}; {}", tail(&driver)), format!("no state 0: {why}")));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    // The command service normally appears with it; allow it half a second more.
    let mut problems: Vec<String> = Vec::new();
    let cmd_deadline = clock::now_ns() + 500_000_000;
    while !exists(c, &command_service, MessagingPattern::PublishSubscribe)? {
        if clock::now_ns() >= cmd_deadline {
            problems.push(format!("the driver did not create {command_service} (we did)"));
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    problems.extend(pubsub_mismatches::<JointState>(c, &state_service)?);
    if exists(c, &command_service, MessagingPattern::PublishSubscribe)? {
        problems.extend(pubsub_mismatches::<TorqueCommand>(c, &command_service)?);
    }
    if exists(c, &c.instance.state_event(), MessagingPattern::Event)? {
        problems.extend(event_mismatches(c, &c.instance.state_event())?);
    } else {
        problems.push(format!("the driver did not create {} (we did)", c.instance.state_event()));
    }

    // 2. Our side, with the contract's types and settings.
    let node = rtarm_ipc::open_node(&c.ipc, "rtarm-conformance")?;
    let opened = (|| -> Result<_, rtarm_ipc::IpcError> {
        let commands = Outbox::<TorqueCommand>::open(
            &node,
            &command_service,
            Some(&c.instance.command_event()),
            PubSubSettings::LOCKSTEP,
            BackpressureStrategy::DiscardData,
        )?;
        Ok(commands)
    })();
    let commands = match opened {
        Ok(x) => x,
        Err(e) => {
            let _ = driver.stop(Duration::from_secs(2));
            return Ok(fail(format!("cannot open the command side: {e}"), "not run: the services could not be opened".into()));
        }
    };
    let probe = open_probe(&node, &c.instance.state_event());
    let probe = match probe {
        Ok(p) => p,
        Err(e) => {
            let _ = driver.stop(Duration::from_secs(2));
            return Ok(fail(format!("cannot listen on {}: {e}", c.instance.state_event()), "not run: the services could not be opened".into()));
        }
    };
    let states = match Inbox::<JointState>::open(
        &node,
        &state_service,
        Some(&c.instance.state_event()),
        PubSubSettings::LOCKSTEP,
        WakeStrategy::Event,
        0,
    ) {
        Ok(s) => s,
        Err(e) => {
            let _ = driver.stop(Duration::from_secs(2));
            return Ok(fail(format!("cannot subscribe to {state_service}: {e}"), "not run: the services could not be opened".into()));
        }
    };
    let subscribed = clock::now_ns();
    let mut s = Session {
        states,
        commands,
        node,
        driver,
        id: c.id,
        cmd_seq: 0,
        cur: JointState::default(),
        cur_at: subscribed,
        broken: None,
        grid_t0: 0,
        grid_k: 0,
    };

    // 3. State 0 within the startup timeout.
    let first = s.recv_until(&mut c.audit, subscribed + c.startup_ns)?;
    // The sample can be seen a moment before its notification is sent: give
    // the notification 100 ms once the state is there.
    let notified = match (&first, probe.1.try_wait(|_| {}).unwrap_or(0)) {
        (Got::State(..), 0) => probe.1.timed_wait(|_| {}, Duration::from_millis(100)).unwrap_or(0),
        (_, n) => n,
    };
    drop(probe);
    let (m, at) = match first {
        Got::State(m, at) => (m, at),
        Got::Timeout => {
            let why = format!("no state within {} ms of our subscriber's connection", c.startup_ns / 1_000_000);
            let _ = s.driver.stop(Duration::from_secs(2));
            let t = tail(&s.driver);
            problems.push(format!("no state 0 to check the notification with; {t}"));
            return Ok(fail(problems.join("; "), format!("{why}; {t}")));
        }
        Got::Exited(st) => {
            let why = format!("the driver exited ({st}) before publishing state 0; {}", tail(&s.driver));
            problems.push("no state 0 to check the notification with".into());
            return Ok(fail(problems.join("; "), why));
        }
    };
    let after_ms = Ctx::ms(at - subscribed);
    let mut wrong: Vec<String> = Vec::new();
    if m.header.seq != 0 {
        wrong.push(format!("first state has seq {}", m.header.seq));
    }
    if let Some(p) = field_problem(&m, c.id, c.instance.as_str(), c.period_s) {
        wrong.push(p);
    }
    if m.status != 0 {
        wrong.push(format!("status {:#x} (nothing has been applied yet: 0)", m.status));
    }
    let startup = if wrong.is_empty() {
        with(
            make(
                check::STARTUP,
                true,
                ru.clone(),
                format!(
                    "state 0 {after_ms:.2} ms after our subscriber connected (bound {} ms): version {}, instance {:#010x}, \
                     session {:#010x}, status 0, t_s {}",
                    c.startup_ns / 1_000_000,
                    m.header.protocol_version,
                    m.header.instance_id,
                    m.session,
                    m.t_s
                ),
            ),
            &[("state0_after_ms", after_ms)],
        )
    } else {
        make(check::STARTUP, false, ru.clone(), format!("state 0 after {after_ms:.1} ms: {}", wrong.join("; ")))
    };
    if notified == 0 {
        problems.push(format!("no notification on {} within 100 ms of state 0", c.instance.state_event()));
    }
    if s.states.publishers() == 0 {
        problems.push(format!("no publisher connected to {state_service}"));
    }
    if s.commands.subscribers() == 0 {
        problems.push(format!("no subscriber connected to {command_service}"));
    }
    let services = if problems.is_empty() {
        make(
            check::SERVICES,
            true,
            rs,
            format!(
                "{state_service} ({}, {} B) and {command_service} ({}, {} B) created by the driver with the contract's \
                 settings, opened with ours; state-ready notified",
                type_name::<JointState>(),
                std::mem::size_of::<JointState>(),
                type_name::<TorqueCommand>(),
                std::mem::size_of::<TorqueCommand>()
            ),
        )
    } else {
        make(check::SERVICES, false, rs, problems.join("; "))
    };
    s.grid_t0 = at;
    if !wrong.is_empty() {
        s.broken = Some("state 0 was not valid".into());
    }
    Ok(Start { session: Some(s), services, startup })
}

type Probe = (iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, iceoryx2::port::listener::Listener<ipc::Service>);

/// A listener of its own on the state-ready event, to see state 0 notified.
fn open_probe(node: &Node, name: &str) -> Result<Probe, String> {
    use rtarm_protocol::event_service as e;
    let n = ServiceName::new(name).map_err(|err| format!("{err:?}"))?;
    let f = node
        .service_builder(&n)
        .event()
        .max_notifiers(e::MAX_NOTIFIERS)
        .max_listeners(e::MAX_LISTENERS)
        .max_nodes(e::MAX_NODES)
        .open_or_create()
        .map_err(|err| format!("{err:?}"))?;
    let l = f.listener_builder().create().map_err(|err| format!("{err:?}"))?;
    Ok((f, l))
}

/// Stops a session's driver (if it still runs) and our side; after a clean
/// stop the domain's nodes are counted for the residue check.
fn end(c: &mut Ctx, s: Session, label: Option<&str>) -> Result<(), Abort> {
    let Session { states, commands, node, mut driver, .. } = s;
    // Our side first: a driver waiting for our last command sees us leave.
    drop((states, commands, node));
    let st = driver.stop(Duration::from_secs(2))?;
    if let (Some(label), true) = (label, st.success()) {
        let (alive, dead) = census(c)?;
        c.census.push((label.to_string(), alive, dead));
    }
    // Whatever it left (a killed driver leaves its node behind): gone before the next start.
    let _ = rtarm_ipc::cleanup_domain(&c.ipc);
    Ok(())
}

fn census(c: &Ctx) -> Result<(usize, usize), Abort> {
    let (mut alive, mut dead) = (0usize, 0usize);
    iceoryx2::node::Node::<ipc::Service>::list(&c.ice, |state| {
        match state {
            iceoryx2::node::NodeState::Dead(_) => dead += 1,
            _ => alive += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| Abort::Setup(format!("cannot list the nodes of the domain: {e:?}")))?;
    Ok((alive, dead))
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

fn not_run(name: &str, rule: String, why: &str) -> Check {
    make(name, false, rule, format!("not run: {why}"))
}

/// A session usable for the next phase: `s` if still in lockstep, else a fresh start.
fn usable(c: &mut Ctx, s: Option<Session>, label: &str) -> Result<Result<Session, String>, Abort> {
    if let Some(s) = s {
        if s.broken.is_none() {
            return Ok(Ok(s));
        }
        let why = s.broken.clone().unwrap_or_default();
        end(c, s, None)?;
        tracing::info!("restarting the driver for the next phase: {why}");
    }
    let st = start(c, label)?;
    match st.session {
        Some(s) if s.broken.is_none() => Ok(Ok(s)),
        Some(s) => {
            end(c, s, None)?;
            Ok(Err(format!("restart {label}: {}", st.startup.detail)))
        }
        None => Ok(Err(format!("restart {label} failed: {}", st.startup.detail))),
    }
}

// ---------------------------------------------------------------------------
// The phases.

/// A phase after the first start: its label (the driver's log name on a
/// restart), its body, and the checks it reports with their rules.
type PhaseRow = (&'static str, fn(&mut Ctx, &mut Session) -> Result<Vec<Check>, Abort>, Vec<(&'static str, String)>);

fn phases(c: &mut Ctx, out: &mut Vec<Check>) -> Result<(), Abort> {
    let a = start(c, "driver-a")?;
    out.push(a.services);
    out.push(a.startup);
    let never_started = a.session.is_none();
    let mut session = a.session;
    // state-fields goes here once every state has been seen.
    let fields_at = out.len();
    match session.as_mut().filter(|s| s.broken.is_none()) {
        Some(s) => {
            let (seq, lat) = phase_sequence(c, s)?;
            out.push(seq);
            out.push(lat);
        }
        None => {
            let why = if never_started { "the driver never published state 0" } else { "state 0 was not valid" };
            out.push(not_run(check::SEQUENCE, rule_sequence(c), why));
            out.push(not_run(check::REPLY_LATENCY, rule_latency(c), why));
        }
    }
    // Each later phase on the same driver while it is in lockstep, else on a
    // fresh start (a driver that never started is not started again).
    let phases: [PhaseRow; 4] = [
        ("driver-torque", |c, s| Ok(vec![phase_torque(c, s)?]), vec![(check::TORQUE_APPLIED, rule_torque(torque_ticks(c)))]),
        ("driver-stale", |c, s| Ok(vec![phase_stale(c, s)?]), vec![(check::STALE_COMMAND, rule_stale(c))]),
        ("driver-bad", |c, s| Ok(vec![phase_bad(c, s)?]), vec![(check::BAD_COMMAND, rule_bad(c))]),
        (
            "driver-watchdog",
            phase_watchdog,
            vec![
                (check::WATCHDOG_SAFE_TORQUE, rule_watchdog(c)),
                (check::WATCHDOG_LATCH, rule_latch(c)),
                (check::LATCH_HOLDS, rule_latch_holds(c)),
                (check::RESET_CLEARS, rule_reset(c)),
            ],
        ),
    ];
    for (label, phase, names) in phases {
        let s = if never_started { Err("the driver never started".to_string()) } else { usable(c, session.take(), label)? };
        match s {
            Ok(mut s) => {
                out.extend(phase(c, &mut s)?);
                session = Some(s);
            }
            Err(why) => out.extend(names.into_iter().map(|(n, r)| not_run(n, r, &why))),
        }
    }
    if never_started {
        let why = "the driver never started";
        out.push(not_run(check::SHUTDOWN_COMMAND, rule_shutdown_command(), why));
        out.push(not_run(check::SHUTDOWN_SIGTERM, rule_sigterm(), why));
    } else {
        match usable(c, session.take(), "driver-shutdown")? {
            Ok(s) => out.push(phase_shutdown_command(c, s)?),
            Err(why) => out.push(not_run(check::SHUTDOWN_COMMAND, rule_shutdown_command(), &why)),
        }
        out.push(phase_sigterm(c)?);
    }
    if let Some(s) = session.take() {
        end(c, s, None)?;
    }
    // The per-state audit covers every state of every start.
    let fields = if c.audit.states == 0 {
        not_run(check::STATE_FIELDS, rule_fields(c), "no state was received")
    } else if c.audit.bad == 0 {
        with(
            make(check::STATE_FIELDS, true, rule_fields(c), format!("{} states from {} starts, all valid", c.audit.states, c.starts)),
            &[("states", c.audit.states as f64)],
        )
    } else {
        make(
            check::STATE_FIELDS,
            false,
            rule_fields(c),
            format!("{} of {} states invalid; first: {}", c.audit.bad, c.audit.states, c.audit.first.join("; ")),
        )
    };
    out.insert(fields_at, fields);
    out.push(phase_residue(c)?);
    Ok(())
}

/// Gentle torque of tick k: a slow sinusoid per joint with a little damping, |tau| <= 0.2 N m.
fn gentle(k: u64, period_s: f64, s: &JointState) -> [f64; 3] {
    let t = k as f64 * period_s;
    let mut tau = [0.0; 3];
    for (j, v) in tau.iter_mut().enumerate() {
        let phase = std::f64::consts::TAU * (0.5 * t + j as f64 / 3.0);
        *v = (0.05 * phase.sin() - 0.2 * s.theta_dot[j]).clamp(-0.2, 0.2);
    }
    tau
}

fn phase_sequence(c: &mut Ctx, s: &mut Session) -> Result<(Check, Check), Abort> {
    let mut lat: Vec<u64> = Vec::with_capacity(c.ticks as usize);
    let mut problems: Vec<String> = Vec::new();
    let mut count = 0u64;
    let session_id = s.cur.session;
    let mut last_stamp = s.cur.header.stamp_ns;
    let mut done = 0u64;
    for k in 0..c.ticks {
        let mut note = |p: String, problems: &mut Vec<String>| {
            count += 1;
            if problems.len() < 3 {
                problems.push(p);
            }
        };
        // Lockstep: nothing arrives before the command is out (checked at its time slot).
        let due = s.grid_t0 + (s.grid_k + 1) * c.period_ns;
        if due > clock::now_ns() {
            clock::sleep_until_ns(due);
        }
        while let Some(m) = s.states.try_recv()? {
            c.audit.look(&m);
            note(format!("state {} arrived before the command for state {} was sent", m.header.seq, s.cur.header.seq), &mut problems);
            s.cur = m;
            s.cur_at = clock::now_ns();
        }
        let expect = s.cur.header.seq + 1;
        let tau = gentle(k, c.period_s, &s.cur);
        let sent = s.send_paced(c.period_ns, command_mode::CONTROL, tau)?;
        match s.recv_until(&mut c.audit, sent + c.deadline_ns + c.slack_ns)? {
            Got::State(m, at) => {
                lat.push(at - sent);
                done += 1;
                if m.header.seq != expect {
                    note(format!("state {} after the command for state {} (expected {expect})", m.header.seq, expect - 1), &mut problems);
                }
                if m.session != session_id {
                    note(format!("state {} has session {:#010x} (was {session_id:#010x})", m.header.seq, m.session), &mut problems);
                }
                if m.header.stamp_ns <= last_stamp {
                    note(format!("state {} stamp_ns {} not after {last_stamp}", m.header.seq, m.header.stamp_ns), &mut problems);
                }
                last_stamp = m.header.stamp_ns;
                if m.status != 0 {
                    note(format!("state {} has status {:#x} although its command was in time", m.header.seq, m.status), &mut problems);
                }
            }
            Got::Timeout => {
                note(
                    format!("no state within {} ms of the command for state {}", Ctx::ms(c.deadline_ns + c.slack_ns), expect - 1),
                    &mut problems,
                );
                s.broken = Some(format!("no reply at tick {k}"));
                break;
            }
            Got::Exited(st) => {
                note(format!("the driver exited ({st}) at tick {k}; {}", tail(&s.driver)), &mut problems);
                s.broken = Some(format!("the driver exited at tick {k}"));
                break;
            }
        }
    }
    let seq = if count == 0 {
        with(
            make(
                check::SEQUENCE,
                true,
                rule_sequence(c),
                format!(
                    "{} ticks: states 1..={} each after its command, session {session_id:#010x} constant, stamps increasing",
                    c.ticks, s.cur.header.seq
                ),
            ),
            &[("ticks", done as f64)],
        )
    } else {
        with(
            make(check::SEQUENCE, false, rule_sequence(c), format!("{count} problems in {done} of {} ticks; first: {}", c.ticks, problems.join("; "))),
            &[("ticks", done as f64), ("problems", count as f64)],
        )
    };
    let latency = if lat.is_empty() {
        not_run(check::REPLY_LATENCY, rule_latency(c), "no reply was received")
    } else {
        lat.sort_unstable();
        let p = |q: f64| {
            let n = lat.len();
            lat[((q * n as f64).ceil() as usize).clamp(1, n) - 1]
        };
        let (p50, p99, max) = (p(0.5), p(0.99), *lat.last().unwrap_or(&0));
        let pass = lat.len() as u64 == c.ticks && p99 <= c.period_ns && max < c.deadline_ns;
        let us = |ns: u64| ns as f64 / 1e3;
        with(
            make(
                check::REPLY_LATENCY,
                pass,
                rule_latency(c),
                format!(
                    "p50 {:.0} us, p99 {:.0} us, max {:.0} us over {} replies (bounds: p99 <= {:.0} us, max < {} ms){}",
                    us(p50),
                    us(p99),
                    us(max),
                    lat.len(),
                    us(c.period_ns),
                    c.deadline_ms(),
                    if lat.len() as u64 == c.ticks { String::new() } else { format!("; only {} of {} ticks answered", lat.len(), c.ticks) }
                ),
            ),
            &[("p50_us", us(p50)), ("p99_us", us(p99)), ("max_us", us(max)), ("samples", lat.len() as f64)],
        )
    };
    Ok((seq, latency))
}

fn torque_ticks(c: &Ctx) -> u64 {
    ((0.02 / c.period_s).round() as u64).max(10)
}

fn phase_torque(c: &mut Ctx, s: &mut Session) -> Result<Check, Abort> {
    let k = torque_ticks(c);
    let rule = rule_torque(k);
    if let Some(why) = &s.broken {
        return Ok(not_run(check::TORQUE_APPLIED, rule, why));
    }
    // Runs `k` ticks of `tau`; returns the change of theta_dot.
    let mut segment = |s: &mut Session, tau: [f64; 3]| -> Result<Option<[f64; 3]>, Abort> {
        let before = s.cur.theta_dot;
        for _ in 0..k {
            if s.tick(c, tau)?.is_none() {
                return Ok(None);
            }
        }
        let after = s.cur.theta_dot;
        Ok(Some([after[0] - before[0], after[1] - before[1], after[2] - before[2]]))
    };
    let mut lines = Vec::new();
    let mut pass = true;
    let mut values = Vec::new();
    for j in 0..3 {
        let mut plus = [0.0; 3];
        plus[j] = TORQUE_PROBE_NM;
        let minus = plus.map(|v| -v);
        let Some(d0) = segment(s, [0.0; 3])? else { break };
        let Some(dp) = segment(s, plus)? else { break };
        let Some(dm) = segment(s, minus)? else { break };
        if segment(s, [0.0; 3])?.is_none() {
            break;
        }
        let ok = dp[j] > d0[j] + TORQUE_EPS_RAD_S && dm[j] < d0[j] - TORQUE_EPS_RAD_S;
        pass &= ok;
        lines.push(format!("joint {j}: d+ {:+.4}, d- {:+.4} vs d0 {:+.4} rad/s{}", dp[j], dm[j], d0[j], if ok { "" } else { " (wrong)" }));
        values.push((j, dp[j], dm[j], d0[j]));
    }
    if let Some(why) = &s.broken {
        return Ok(make(check::TORQUE_APPLIED, false, rule, format!("lockstep broke during the probe: {why}; {}", lines.join("; "))));
    }
    let mut check = make(check::TORQUE_APPLIED, pass, rule, format!("{} (±{TORQUE_PROBE_NM} N m for {k} ticks)", lines.join("; ")));
    for (j, dp, dm, d0) in values {
        check.values.insert(format!("joint{j}_d_plus_rad_s"), dp);
        check.values.insert(format!("joint{j}_d_minus_rad_s"), dm);
        check.values.insert(format!("joint{j}_d_zero_rad_s"), d0);
    }
    Ok(check)
}

fn phase_stale(c: &mut Ctx, s: &mut Session) -> Result<Check, Abort> {
    let rule = rule_stale(c);
    if let Some(why) = &s.broken {
        return Ok(not_run(check::STALE_COMMAND, rule, why));
    }
    // A fresh, paced state first, so the stale commands come early in its period.
    if s.tick(c, [0.0; 3])?.is_none() {
        return Ok(not_run(check::STALE_COMMAND, rule, s.broken.as_deref().unwrap_or("")));
    }
    let k = s.cur.header.seq;
    let mut olds = vec![k - 1];
    if k >= 2 {
        olds.push(0);
    }
    let mut sent = 0;
    for &old in &olds {
        sent = s.send(old, command_mode::CONTROL, 0, [0.5; 3])?;
    }
    let wait = stale_wait_ns(c);
    match s.recv_until(&mut c.audit, sent + wait)? {
        Got::State(m, at) => {
            s.broken = Some("a stale command was answered".into());
            return Ok(make(
                check::STALE_COMMAND,
                false,
                rule,
                format!(
                    "state {} (status {:#x}) published {:.2} ms after stale commands for states {olds:?} while state {k} was current",
                    m.header.seq,
                    m.status,
                    Ctx::ms(at - sent)
                ),
            ));
        }
        Got::Exited(st) => {
            s.broken = Some("exited".into());
            return Ok(make(check::STALE_COMMAND, false, rule, format!("the driver exited ({st}) on a stale command; {}", tail(&s.driver))));
        }
        Got::Timeout => {}
    }
    // The genuine command is still in time.
    let sent = s.send(k, command_mode::CONTROL, 0, [0.0; 3])?;
    let check = match s.recv_until(&mut c.audit, sent + c.deadline_ns + c.slack_ns)? {
        Got::State(m, at) if m.header.seq == k + 1 && m.status & state_status::SAFE_TORQUE == 0 => make(
            check::STALE_COMMAND,
            true,
            rule,
            format!(
                "stale commands for states {olds:?} at state {k}: no state within {:.0} ms; the command for {k} then gave state {} (status {:#x}) after {:.2} ms",
                Ctx::ms(wait),
                m.header.seq,
                m.status,
                Ctx::ms(at - sent)
            ),
        ),
        Got::State(m, _) => {
            s.broken = Some("unexpected state after the stale commands".into());
            make(
                check::STALE_COMMAND,
                false,
                rule,
                format!("after the stale commands, the command for state {k} gave state {} with status {:#x}", m.header.seq, m.status),
            )
        }
        Got::Timeout => {
            s.broken = Some("no state after the stale commands".into());
            make(check::STALE_COMMAND, false, rule, format!("after the stale commands, no state answered the command for state {k}"))
        }
        Got::Exited(st) => {
            s.broken = Some("exited".into());
            make(check::STALE_COMMAND, false, rule, format!("the driver exited ({st}); {}", tail(&s.driver)))
        }
    };
    Ok(check)
}

fn phase_bad(c: &mut Ctx, s: &mut Session) -> Result<Check, Abort> {
    let rule = rule_bad(c);
    if let Some(why) = &s.broken {
        return Ok(not_run(check::BAD_COMMAND, rule, why));
    }
    let big = 2.0 * rtarm_plant_sim::server::MAX_COMMAND_TORQUE_NM;
    let cases: [(&str, [f64; 3]); 3] =
        [("NaN", [f64::NAN, 0.0, 0.0]), ("+inf", [0.0, f64::INFINITY, 0.0]), ("2e4 N m", [0.0, 0.0, big])];
    let mut lines = Vec::new();
    let mut pass = true;
    for (what, tau) in cases {
        if s.tick(c, [0.0; 3])?.is_none() {
            pass = false;
            lines.push(format!("{what}: not run, lockstep broke before it"));
            break;
        }
        let k = s.cur.header.seq;
        let sent = s.send(k, command_mode::CONTROL, 0, tau)?;
        match s.recv_until(&mut c.audit, sent + c.deadline_ns + c.slack_ns)? {
            Got::State(m, at) => {
                let dt = at - sent;
                let ok = m.header.seq == k + 1
                    && m.status & state_status::SAFE_TORQUE != 0
                    && m.status & state_status::COMM_LOST == 0
                    && dt < c.deadline_ns;
                pass &= ok;
                lines.push(format!("{what}: state {} status {:#x} after {:.2} ms{}", m.header.seq, m.status, Ctx::ms(dt), if ok { "" } else { " (wrong)" }));
            }
            Got::Timeout => {
                pass = false;
                lines.push(format!("{what}: no state within {} ms", Ctx::ms(c.deadline_ns + c.slack_ns)));
                s.broken = Some("no state after a bad command".into());
                break;
            }
            Got::Exited(st) => {
                pass = false;
                lines.push(format!("{what}: the driver exited ({st}); {}", tail(&s.driver)));
                s.broken = Some("exited on a bad command".into());
                break;
            }
        }
    }
    // The next good command is applied again.
    if s.broken.is_none() {
        match s.tick(c, [0.0; 3])? {
            Some((m, _, _)) => lines.push(format!("then state {} status 0", m.header.seq)),
            None => {
                pass = false;
                lines.push(format!("then: {}", s.broken.clone().unwrap_or_default()));
            }
        }
    }
    Ok(make(check::BAD_COMMAND, pass, rule, lines.join("; ")))
}

fn phase_watchdog(c: &mut Ctx, s: &mut Session) -> Result<Vec<Check>, Abort> {
    let (rw, rl, rh, rr) = (rule_watchdog(c), rule_latch(c), rule_latch_holds(c), rule_reset(c));
    let mut out = Vec::new();
    // A fresh state, then silence.
    if s.tick(c, [0.0; 3])?.is_none() {
        let why = s.broken.clone().unwrap_or_default();
        return Ok(vec![
            not_run(check::WATCHDOG_SAFE_TORQUE, rw, &why),
            not_run(check::WATCHDOG_LATCH, rl, &why),
            not_run(check::LATCH_HOLDS, rh, &why),
            not_run(check::RESET_CLEARS, rr, &why),
        ]);
    }
    let start_seq = s.cur.header.seq;
    let limit = c.withheld_limit_ns();
    let mut misses: Vec<(JointState, u64)> = Vec::new();
    let mut stop_note: Option<String> = None;
    let mut prev_at = s.cur_at;
    for _ in 0..(c.latch_after + 3) {
        match s.recv_until(&mut c.audit, prev_at + limit)? {
            Got::State(m, at) => {
                misses.push((m, at - prev_at));
                prev_at = at;
                if m.status & state_status::COMM_LOST != 0 {
                    break;
                }
            }
            Got::Timeout => {
                stop_note = Some(format!(
                    "no state within {:.0} ms after state {} with the command withheld",
                    Ctx::ms(limit),
                    s.cur.header.seq
                ));
                s.broken = stop_note.clone();
                break;
            }
            Got::Exited(st) => {
                stop_note = Some(format!("the driver exited ({st}) with the command withheld; {}", tail(&s.driver)));
                s.broken = stop_note.clone();
                break;
            }
        }
    }
    // watchdog-safe-torque
    let (lo, hi) = (c.deadline_ns.saturating_sub(EARLY_TOLERANCE_NS), c.deadline_ns + c.slack_ns);
    let mut wrong = Vec::new();
    for (i, (m, dt)) in misses.iter().enumerate() {
        let mut w = Vec::new();
        if m.header.seq != start_seq + 1 + i as u64 {
            w.push(format!("seq {} (expected {})", m.header.seq, start_seq + 1 + i as u64));
        }
        if m.status & state_status::SAFE_TORQUE == 0 {
            w.push(format!("status {:#x} without SAFE_TORQUE", m.status));
        }
        if !(lo..=hi).contains(dt) {
            w.push(format!("after {:.2} ms", Ctx::ms(*dt)));
        }
        if !w.is_empty() && wrong.len() < 3 {
            wrong.push(format!("withheld period {}: {}", i + 1, w.join(", ")));
        }
    }
    let times: Vec<f64> = misses.iter().map(|(_, dt)| Ctx::ms(*dt)).collect();
    let (first, min, max) = (
        times.first().copied().unwrap_or(f64::NAN),
        times.iter().copied().fold(f64::INFINITY, f64::min),
        times.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let safe = if misses.is_empty() {
        make(check::WATCHDOG_SAFE_TORQUE, false, rw, stop_note.clone().unwrap_or_else(|| "no state".into()))
    } else {
        let pass = wrong.is_empty();
        let mut detail = format!(
            "first safe state {first:.2} ms after state {start_seq}; {} withheld periods {min:.2}..{max:.2} ms (bounds {:.1}..{:.1} ms)",
            misses.len(),
            Ctx::ms(lo),
            Ctx::ms(hi)
        );
        if !pass {
            detail.push_str(&format!("; {}", wrong.join("; ")));
        }
        if let Some(n) = &stop_note {
            detail.push_str(&format!("; then {n}"));
        }
        with(make(check::WATCHDOG_SAFE_TORQUE, pass, rw, detail), &[("first_ms", first), ("min_ms", min), ("max_ms", max)])
    };
    out.push(safe);
    // watchdog-latch
    let latched_at = misses.iter().position(|(m, _)| m.status & state_status::COMM_LOST != 0).map(|i| i + 1);
    let latch = match latched_at {
        Some(n) => {
            let (m, _) = misses[n - 1];
            let pass = n as u32 == c.latch_after && m.status & state_status::SAFE_TORQUE != 0;
            with(
                make(
                    check::WATCHDOG_LATCH,
                    pass,
                    rl,
                    format!("COMM_LOST first on state {} after {n} missed commands (expected {}), status {:#x}", m.header.seq, c.latch_after, m.status),
                ),
                &[("misses", n as f64)],
            )
        }
        None => make(
            check::WATCHDOG_LATCH,
            false,
            rl,
            match &stop_note {
                Some(n) => format!("no COMM_LOST after {} missed commands (expected after {}); {n}", misses.len(), c.latch_after),
                None => format!("no COMM_LOST after {} missed commands (expected after {})", misses.len(), c.latch_after),
            },
        ),
    };
    out.push(latch);
    if latched_at.is_none() || s.broken.is_some() {
        let why = if latched_at.is_none() { "COMM_LOST never latched".to_string() } else { s.broken.clone().unwrap_or_default() };
        out.push(not_run(check::LATCH_HOLDS, rh, &why));
        out.push(not_run(check::RESET_CLEARS, rr, &why));
        if latched_at.is_none() && s.broken.is_none() {
            // Commands were withheld; a good tick shows whether lockstep resumes.
            if s.tick(c, [0.0; 3])?.is_none() {
                s.broken.get_or_insert("lockstep did not resume after the withheld commands".into());
            }
        }
        return Ok(out);
    }
    // latch-holds
    let k = s.cur.header.seq;
    let sent = s.send(k, command_mode::CONTROL, 0, [0.1, 0.0, 0.0])?;
    let holds = match s.recv_until(&mut c.audit, s.cur_at + limit)? {
        Got::State(m, at) => {
            let pass = m.status & state_status::COMM_LOST != 0;
            make(
                check::LATCH_HOLDS,
                pass,
                rh,
                format!("after a CONTROL command for latched state {k}: state {} status {:#x} after {:.2} ms", m.header.seq, m.status, Ctx::ms(at - sent)),
            )
        }
        Got::Timeout => {
            s.broken = Some("no state while latched".into());
            make(check::LATCH_HOLDS, false, rh, format!("no state within {:.0} ms while latched", Ctx::ms(limit)))
        }
        Got::Exited(st) => {
            s.broken = Some("exited".into());
            make(check::LATCH_HOLDS, false, rh, format!("the driver exited ({st}); {}", tail(&s.driver)))
        }
    };
    let holds_pass = holds.pass;
    out.push(holds);
    if s.broken.is_some() {
        out.push(not_run(check::RESET_CLEARS, rr, s.broken.as_deref().unwrap_or("")));
        return Ok(out);
    }
    // reset-clears
    let k = s.cur.header.seq;
    let was_latched = s.cur.status & state_status::COMM_LOST != 0;
    let sent = s.send(k, command_mode::RESET, 0, [0.0; 3])?;
    let reset = match s.recv_until(&mut c.audit, sent + c.deadline_ns + c.slack_ns)? {
        Got::State(m, at) => {
            let dt = at - sent;
            let cleared = m.header.seq == k + 1 && m.status & state_status::COMM_LOST == 0 && dt < c.deadline_ns;
            let mut detail =
                format!("RESET for state {k}{}: state {} status {:#x} after {:.2} ms", if was_latched { " (latched)" } else { "" }, m.header.seq, m.status, Ctx::ms(dt));
            let mut pass = cleared && was_latched;
            if cleared {
                match s.tick(c, [0.0; 3])? {
                    Some((m2, sent2, at2)) => {
                        detail.push_str(&format!("; then CONTROL: state {} status 0 after {:.2} ms", m2.header.seq, Ctx::ms(at2 - sent2)))
                    }
                    None => {
                        pass = false;
                        detail.push_str(&format!("; then CONTROL: {}", s.broken.clone().unwrap_or_default()));
                    }
                }
            } else {
                s.broken = Some("the reset did not clear the latch".into());
            }
            if !holds_pass && !was_latched {
                detail.push_str("; the latch had already cleared on a CONTROL command");
            }
            make(check::RESET_CLEARS, pass, rr, detail)
        }
        Got::Timeout => {
            s.broken = Some("no state after the reset".into());
            make(check::RESET_CLEARS, false, rr, format!("no state within {} ms of the RESET for state {k}", Ctx::ms(c.deadline_ns + c.slack_ns)))
        }
        Got::Exited(st) => {
            s.broken = Some("exited".into());
            make(check::RESET_CLEARS, false, rr, format!("the driver exited ({st}); {}", tail(&s.driver)))
        }
    };
    out.push(reset);
    Ok(out)
}

fn phase_shutdown_command(c: &mut Ctx, mut s: Session) -> Result<Check, Abort> {
    let rule = rule_shutdown_command();
    let k = s.cur.header.seq;
    let sent = s.send(k, command_mode::SAFE, command_flags::SHUTDOWN, [0.0; 3])?;
    let limit = sent + SHUTDOWN_LIMIT_MS * 1_000_000;
    let (last, others) = wait_shutdown_state(c, &mut s, limit, false)?;
    let remaining = Duration::from_nanos(limit.saturating_sub(clock::now_ns()));
    let exit = s.driver.wait_timeout(remaining)?;
    let exited_ms = Ctx::ms(clock::now_ns() - sent);
    let mut parts = Vec::new();
    let pass = judge_stop(&s, last, others, exit, sent, exited_ms, &format!("after the command for state {k}"), "after the command (stopped with SIGTERM/SIGKILL)", &mut parts);
    let clean = matches!(exit, Some(st) if st.success());
    end(c, s, clean.then_some("the shutdown-command stop"))?;
    Ok(with(make(check::SHUTDOWN_COMMAND, pass, rule, parts.join("; ")), &[("exit_ms", exited_ms)]))
}

/// The verdict on a stop that began at `since` (ns): a SHUTDOWN state came,
/// and the driver exited 0, within the limit. Describes both into `parts`.
#[allow(clippy::too_many_arguments)]
fn judge_stop(
    s: &Session,
    last: Option<(JointState, u64)>,
    others: u64,
    exit: Option<std::process::ExitStatus>,
    since: u64,
    exited_ms: f64,
    state_when: &str,
    still_running_when: &str,
    parts: &mut Vec<String>,
) -> bool {
    let mut pass = true;
    match last {
        Some((m, at)) => parts.push(format!("SHUTDOWN state {} (status {:#x}) {:.2} ms {state_when}", m.header.seq, m.status, Ctx::ms(at - since))),
        None => {
            pass = false;
            parts.push(format!("no state with the SHUTDOWN bit within {SHUTDOWN_LIMIT_MS} ms"));
        }
    }
    if others > 0 {
        parts.push(format!("{others} states without SHUTDOWN before it"));
    }
    match exit {
        Some(st) if st.success() => parts.push(format!("exit 0 after {exited_ms:.1} ms")),
        Some(st) => {
            pass = false;
            parts.push(format!("exited with {st}; {}", tail(&s.driver)));
        }
        None => {
            pass = false;
            parts.push(format!("still running {SHUTDOWN_LIMIT_MS} ms {still_running_when}"));
        }
    }
    pass
}

/// Waits for the state with the SHUTDOWN bit until `limit`; with `answer`,
/// answers other states with a zero CONTROL command and the SHUTDOWN state with
/// our last command (SAFE + SHUTDOWN). Returns it and how many other states came first.
fn wait_shutdown_state(c: &mut Ctx, s: &mut Session, limit: u64, answer: bool) -> Result<(Option<(JointState, u64)>, u64), Abort> {
    let mut others = 0;
    loop {
        match s.recv_until(&mut c.audit, limit)? {
            Got::State(m, at) if m.status & state_status::SHUTDOWN != 0 => {
                if answer {
                    s.send(m.header.seq, command_mode::SAFE, command_flags::SHUTDOWN, [0.0; 3])?;
                }
                return Ok((Some((m, at)), others));
            }
            Got::State(m, _) => {
                others += 1;
                if answer {
                    s.send(m.header.seq, command_mode::CONTROL, 0, [0.0; 3])?;
                }
            }
            Got::Timeout | Got::Exited(_) => return Ok((None, others)),
        }
    }
}

fn phase_sigterm(c: &mut Ctx) -> Result<Check, Abort> {
    let rule = rule_sigterm();
    let b = start(c, "driver-sigterm")?;
    let mut s = match b.session {
        Some(s) if s.broken.is_none() => s,
        Some(s) => {
            end(c, s, None)?;
            return Ok(make(check::SHUTDOWN_SIGTERM, false, rule, format!("second start: {}", b.startup.detail)));
        }
        None => return Ok(make(check::SHUTDOWN_SIGTERM, false, rule, format!("second start failed: {}", b.startup.detail))),
    };
    for _ in 0..SIGTERM_WARMUP_TICKS {
        if s.tick(c, [0.0; 3])?.is_none() {
            let why = s.broken.clone().unwrap_or_default();
            end(c, s, None)?;
            return Ok(make(check::SHUTDOWN_SIGTERM, false, rule, format!("second start: lockstep broke before the signal: {why}")));
        }
    }
    let k = s.cur.header.seq;
    let signalled = clock::now_ns();
    s.driver.terminate();
    let limit = signalled + SHUTDOWN_LIMIT_MS * 1_000_000;
    let (last, others) = wait_shutdown_state(c, &mut s, limit, true)?;
    let remaining = Duration::from_nanos(limit.saturating_sub(clock::now_ns()));
    let exit = s.driver.wait_timeout(remaining)?;
    let exited_ms = Ctx::ms(clock::now_ns() - signalled);
    let mut parts = vec![format!("SIGTERM at state {k}")];
    let pass = judge_stop(&s, last, others, exit, signalled, exited_ms, "after SIGTERM", "after SIGTERM (killed)", &mut parts);
    let clean = matches!(exit, Some(st) if st.success());
    end(c, s, clean.then_some("the SIGTERM stop"))?;
    Ok(with(make(check::SHUTDOWN_SIGTERM, pass, rule, parts.join("; ")), &[("exit_ms", exited_ms)]))
}

fn phase_residue(c: &mut Ctx) -> Result<Check, Abort> {
    let rule = rule_residue(c);
    let mut parts = Vec::new();
    let mut pass = true;
    if c.census.is_empty() {
        parts.push("no clean stop of the driver to inspect".to_string());
    }
    for (label, alive, dead) in &c.census {
        if *alive + *dead == 0 {
            parts.push(format!("after {label}: no node left"));
        } else {
            pass = false;
            parts.push(format!("after {label}: {alive} alive and {dead} dead nodes left"));
        }
    }
    let _ = rtarm_ipc::cleanup_domain(&c.ipc);
    let prefix = c.ipc.iceoryx2_prefix.clone().unwrap_or_default();
    let root = c.ipc.iceoryx2_root.clone().unwrap_or_default();
    let files = rtarm_ipc::domain_files(&prefix, &root);
    if files.is_empty() {
        parts.push(format!("after cleanup_domain no file with prefix {prefix} in /dev/shm or under the root"));
    } else {
        pass = false;
        let shown: Vec<String> = files.iter().take(3).map(|p| p.display().to_string()).collect();
        parts.push(format!("{} files left after cleanup_domain: {}", files.len(), shown.join(", ")));
    }
    let inspected = !c.census.is_empty();
    Ok(make(check::NO_RESIDUE, pass && inspected, rule, parts.join("; ")))
}
