//! `rtarm-daemon`'s loop: the controller of [`crate::Controller`], unchanged,
//! between an iceoryx2 state subscriber and a torque publisher.
//!
//! One tick: wait for the trigger (timer pacing: the absolute deadline
//! t0 + k T; plant and fast pacing: the state's arrival), take state k, check
//! its header and sequence number, run the control law, publish the torque that
//! answers state k, publish telemetry. No allocation, lock or logging inside a
//! tick; statistics leave the loop once a second through [`crate::stats`].

use crate::config::ControllerConfig;
use crate::controller::{ArmState, Controller, StepOutput};
use crate::stats::{Reporter, Window};
use iceoryx2::prelude::BackpressureStrategy;
use rtarm_ipc::{
    clock, shutdown, Inbox, IpcConfig, OverrunPolicy, Outbox, Pacing, PubSubSettings, RealtimeConfig, Received, RunLimits,
    TimingConfig,
};
use rtarm_model::{VecM, VecN};
use rtarm_protocol::{
    command_flags, command_mode, fault_code, state_status, telemetry_flags, Header, JointState, Telemetry,
    TorqueCommand, PROTOCOL_VERSION,
};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// The `rtarm-daemon` config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct DaemonConfig {
    #[serde(default)]
    pub ipc: IpcConfig,
    pub timing: TimingConfig,
    #[serde(default)]
    pub run: RunLimits,
    /// Real-time setup of the control thread (absent: plain SCHED_OTHER).
    #[serde(default)]
    pub realtime: RealtimeConfig,
    /// Command shaping between the law and the wire: torque saturation, rate
    /// limit, joint-limit hard guard (absent: no limits).
    #[serde(default)]
    pub safety: crate::safety::SafetyConfig,
    /// Checkpointing of phi_hat and Gamma (absent: no checkpoint).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<crate::checkpoint::CheckpointConfig>,
    /// The parameter service: live changes of the gains within bounds
    /// (absent: enabled, default bounds; see [`crate::params`]).
    #[serde(default)]
    pub live_params: crate::params::LiveParamsConfig,
    /// What the daemon does when the plant announces its shutdown: `stop`
    /// (end the run, the default: a simulation ends with its plant) or `hold`
    /// (hold the safe state and re-sync when a plant comes back, as a service
    /// does while its driver is restarted).
    #[serde(default)]
    pub on_plant_shutdown: PlantShutdownPolicy,
    /// Fault injection for tests of the timing machinery. Never set in production.
    #[serde(default, skip_serializing_if = "TestHooks::is_off")]
    pub test_hooks: TestHooks,
    pub controller: ControllerConfig,
}

/// `on-plant-shutdown`: see [`DaemonConfig::on_plant_shutdown`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantShutdownPolicy {
    #[default]
    Stop,
    Hold,
}

/// `[test-hooks]`: makes one tick artificially late, to test the overrun policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct TestHooks {
    /// Index of the tick to delay.
    #[serde(default)]
    pub late_tick: Option<u64>,
    /// How long that tick busy-waits before it publishes its command, µs.
    #[serde(default)]
    pub late_by_us: u64,
}

impl TestHooks {
    fn is_off(&self) -> bool {
        self.late_tick.is_none()
    }
}

/// Errors of the daemon config file.
#[derive(Debug, thiserror::Error)]
pub enum DaemonConfigError {
    #[error("cannot read daemon config {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("daemon config {path} is malformed: {source}")]
    Parse { path: String, source: toml::de::Error },
    #[error("daemon config {path}: {source}")]
    Controller { path: String, source: crate::ConfigError },
    #[error("daemon config {path}: {source}")]
    Ipc { path: String, source: rtarm_ipc::IpcConfigError },
    #[error("daemon config {path}: {source}")]
    Safety { path: String, source: crate::safety::SafetyConfigError },
    #[error("daemon config {path}: {source}")]
    Checkpoint { path: String, source: crate::checkpoint::CheckpointConfigError },
    #[error("daemon config {path}: {source}")]
    LiveParams { path: String, source: crate::params::LiveParamsConfigError },
}

impl DaemonConfig {
    pub fn load(path: &std::path::Path) -> Result<Self, DaemonConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| DaemonConfigError::Io { path: p.clone(), source })?;
        Self::parse(&text, &p)
    }

    pub fn parse(text: &str, origin: &str) -> Result<Self, DaemonConfigError> {
        let path = || origin.to_string();
        let cfg: Self = toml::from_str(text).map_err(|source| DaemonConfigError::Parse { path: path(), source })?;
        cfg.validate().map_err(|e| match e {
            ValidateError::Controller(source) => DaemonConfigError::Controller { path: path(), source },
            ValidateError::Ipc(source) => DaemonConfigError::Ipc { path: path(), source },
            ValidateError::Safety(source) => DaemonConfigError::Safety { path: path(), source },
            ValidateError::Checkpoint(source) => DaemonConfigError::Checkpoint { path: path(), source },
            ValidateError::LiveParams(source) => DaemonConfigError::LiveParams { path: path(), source },
        })?;
        Ok(cfg)
    }

    fn validate(&self) -> Result<(), ValidateError> {
        self.controller.validate().map_err(ValidateError::Controller)?;
        self.ipc.validate().map_err(ValidateError::Ipc)?;
        self.timing.validate(rtarm_ipc::period_ns(self.controller.rate_hz)).map_err(ValidateError::Ipc)?;
        self.run.validate().map_err(ValidateError::Ipc)?;
        self.realtime.validate().map_err(ValidateError::Ipc)?;
        self.safety.validate().map_err(ValidateError::Safety)?;
        if let Some(c) = &self.checkpoint {
            c.validate().map_err(ValidateError::Checkpoint)?;
        }
        self.live_params.validate(&self.controller.gains).map_err(ValidateError::LiveParams)?;
        if self.test_hooks.late_by_us > 10_000_000 {
            return Err(ValidateError::Ipc(rtarm_ipc::IpcConfigError::OutOfRange {
                field: "test-hooks.late-by-us",
                value: self.test_hooks.late_by_us,
                bound: "late-by-us <= 10000000",
            }));
        }
        Ok(())
    }
}

enum ValidateError {
    Controller(crate::ConfigError),
    Ipc(rtarm_ipc::IpcConfigError),
    Safety(crate::safety::SafetyConfigError),
    Checkpoint(crate::checkpoint::CheckpointConfigError),
    LiveParams(crate::params::LiveParamsConfigError),
}

/// How the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DaemonEnd {
    /// `run.ticks` states answered.
    Completed,
    /// The plant announced its shutdown (SHUTDOWN status bit).
    PlantShutdown,
    /// SIGINT/SIGTERM.
    Signal,
    /// A fault: the safe command was sent; `fault` is a [`fault_code`], `detail`
    /// the [`crate::ControlFault::code`] for a control-law fault (0 otherwise).
    Fault { fault: u32, detail: u32, state_seq: u64 },
}

/// Summary of a daemon run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DaemonReport {
    pub end: DaemonEnd,
    pub ticks: u64,
    pub deadline_misses: u64,
    /// Periods passed over by the `skip` overrun policy.
    pub skipped_periods: u64,
    /// Telemetry messages that reached no subscriber although one was connected
    /// at start (discard back-pressure).
    pub telemetry_undelivered: u64,
}

/// Errors that prevent the loop from running at all.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Ipc(#[from] rtarm_ipc::IpcError),
    #[error("controller: {0}")]
    Controller(#[from] crate::Error),
    #[error("no plant state on {service} within {timeout_ms} ms")]
    NoPlant { service: String, timeout_ms: u64 },
    #[error("cannot start the statistics thread: {0}")]
    Stats(std::io::Error),
}

/// Physical plausibility of a state message: every value finite and within
/// bounds no arm of this kind reaches (|theta| <= 100 rad, |theta_dot| <= 1000
/// rad/s, |x| <= 100 m, |x_dot| <= 1000 m/s, |t| <= 1e9 s).
pub fn state_is_plausible(m: &JointState) -> bool {
    let within = |v: &[f64], bound: f64| v.iter().all(|x| x.is_finite() && x.abs() <= bound);
    within(&m.theta, 100.0)
        && within(&m.theta_dot, 1000.0)
        && within(&m.x, 100.0)
        && within(&m.x_dot, 1000.0)
        && m.t_s.is_finite()
        && m.t_s.abs() <= 1e9
}

/// Copies a state message into the control law's input (the one conversion point).
pub fn arm_state(m: &JointState) -> ArmState {
    ArmState {
        theta: VecN::from(m.theta),
        theta_dot: VecN::from(m.theta_dot),
        x: VecM::from(m.x),
        x_dot: VecM::from(m.x_dot),
    }
}

/// The telemetry message of one tick (everything but the timing fields).
pub fn telemetry_message(instance_id: u32, tick: u64, state: &JointState, out: &StepOutput) -> Telemetry {
    let t = &out.telemetry;
    let mut m = Telemetry {
        header: Header::new(instance_id, tick, 0),
        state_seq: state.header.seq,
        t_s: t.t_s,
        state_t_s: state.t_s,
        theta: state.theta,
        theta_dot: state.theta_dot,
        x: state.x,
        x_dot: state.x_dot,
        beta: t.beta,
        y_a: t.y_a,
        projection_newton_steps: t.projection_newton_steps,
        flags: if t.projection_active { telemetry_flags::PROJECTION_ACTIVE } else { 0 },
        ..Telemetry::default()
    };
    m.tau.copy_from_slice(out.tau.as_slice());
    m.x_d.copy_from_slice(t.x_d.as_slice());
    m.e.copy_from_slice(t.e.as_slice());
    m.z.copy_from_slice(t.z.as_slice());
    m.y.copy_from_slice(t.y.as_slice());
    m.p.copy_from_slice(t.p.as_slice());
    m.phi_hat.copy_from_slice(t.phi_hat.as_slice());
    m
}

/// Runs the loop until `run.ticks`, the plant's shutdown, a signal or a fault.
pub fn run(cfg: &DaemonConfig) -> Result<DaemonReport, DaemonError> {
    let instance = cfg.ipc.validate().map_err(|e| {
        DaemonError::Ipc(rtarm_ipc::IpcError::Setup { what: "use the ipc config".into(), detail: e.to_string() })
    })?;
    let id = instance.id();
    let t = cfg.timing;
    let period_ns = rtarm_ipc::period_ns(cfg.controller.rate_hz);
    let period_s = cfg.controller.period_s();
    let margin_ns = t.spin_margin_us * 1000;
    let _span = tracing::info_span!("daemon", instance = %instance).entered();

    let node = rtarm_ipc::open_node(&cfg.ipc, "rtarm-daemon")?;
    let state_in = Inbox::<JointState>::open(
        &node,
        &instance.state_service(),
        Some(&instance.state_event()),
        PubSubSettings::LOCKSTEP,
        t.wake,
        margin_ns,
    )?;
    let cmd_out = Outbox::<TorqueCommand>::open(
        &node,
        &instance.command_service(),
        Some(&instance.command_event()),
        PubSubSettings::LOCKSTEP,
        BackpressureStrategy::DiscardData,
    )?;
    // Fast pacing is a simulation study: a slow recorder slows the loop down
    // rather than lose a message. In real time the loop never waits for a
    // recorder; the recorder detects a gap from the sequence numbers.
    let telemetry_backpressure =
        if t.pacing == Pacing::Fast { BackpressureStrategy::RetryUntilDelivered } else { BackpressureStrategy::DiscardData };
    let tel_out = Outbox::<Telemetry>::open(&node, &instance.telemetry_service(), None, PubSubSettings::TELEMETRY, telemetry_backpressure)?;
    // The controller's config as it runs: the gains change with accepted live
    // changes, and a re-sync builds the fresh control law from this copy.
    let mut live_cfg = cfg.controller;
    // Always served: reads are always answered, changes only when enabled.
    let mut param_service = crate::params::ParamService::open(&node, &instance.params_service(), id, cfg.live_params, cfg.controller.gains)?;
    let mut controller = Controller::new(cfg.controller)?;
    let mut shaper = crate::safety::CommandShaper::new(&cfg.safety, period_s)
        .map_err(|e| DaemonError::Ipc(rtarm_ipc::IpcError::Setup { what: "use the safety config".into(), detail: e.to_string() }))?;
    let saver = match &cfg.checkpoint {
        Some(c) => {
            match crate::checkpoint::restore_or_initial(&mut controller, &c.path) {
                crate::checkpoint::RestoreOutcome::Restored { ticks, created_unix_s } => {
                    tracing::info!(path = %c.path.display(), ticks, created_unix_s, "estimate restored from the checkpoint")
                }
                crate::checkpoint::RestoreOutcome::NoCheckpoint => {
                    tracing::info!(path = %c.path.display(), "no checkpoint yet: configured initial estimate")
                }
                crate::checkpoint::RestoreOutcome::Refused(e) => {
                    tracing::error!("checkpoint refused, using the configured initial estimate: {e}")
                }
            }
            Some(CheckpointSaver::start(c.path.clone()).map_err(DaemonError::Stats)?)
        }
        None => None,
    };
    // The reporter thread first: it must not inherit the loop's real-time policy.
    let mut reporter = Reporter::start().map_err(DaemonError::Stats)?;
    let mut window = Window::new();
    let rt = rtarm_ipc::rt::apply(&cfg.realtime);
    rt.log("rtarm-daemon");
    tracing::info!(pacing = ?t.pacing, wake = ?t.wake, rate_hz = cfg.controller.rate_hz, ticks = ?cfg.run.ticks, "waiting for the plant");

    let safe_command = |seq: u64, state_seq: u64, flags: u32| TorqueCommand {
        header: Header::new(id, seq, clock::now_ns()),
        state_seq,
        mode: command_mode::SAFE,
        flags,
        tau: [0.0; rtarm_protocol::N_JOINTS],
    };

    // The first state: within the startup timeout.
    let first = match state_in.recv_until(clock::now_ns() + t.startup_timeout_ms * 1_000_000, None)? {
        Received::Message(m) => m,
        Received::Shutdown => {
            reporter.finish(window);
            return Ok(DaemonReport {
                end: DaemonEnd::Signal,
                ticks: 0,
                deadline_misses: 0,
                skipped_periods: 0,
                telemetry_undelivered: 0,
            });
        }
        Received::Timeout => {
            return Err(DaemonError::NoPlant { service: instance.state_service(), timeout_ms: t.startup_timeout_ms });
        }
    };
    tracing::info!(first_seq = first.header.seq, "plant found; running");
    let telemetry_subscribers = tel_out.subscribers();

    let mut t0 = clock::now_ns();
    let mut pending = Some(first);
    // The plant session and the next state sequence number we are locked to;
    // None until the first state (and after a hold, until the re-sync).
    let mut sync: Option<(u32, u64)> = None;
    let mut expected_seq = first.header.seq;
    let mut holding = false;
    let mut resync_pending = false;
    let mut faults: u32 = 0;
    let mut resyncs: u32 = 0;
    let mut tick: u64 = 0;
    let mut tel_seq: u64 = 0;
    // Index of the next deadline on the grid t0 + slot T (timer pacing).
    let mut slot: u64 = 0;
    let mut skipped: u64 = 0;
    let mut misses: u64 = 0;
    let mut undelivered: u64 = 0;
    let mut last_cmd_ns: Option<u64> = None;
    let mut last_arrival_ns: Option<u64> = None;
    let mut next_report = t0 + 1_000_000_000;
    let mut control_fault = None;
    let mut allocs_at_wake: Option<u64> = None;
    let mut last_state = first;
    let mut guard_reported = false;
    let mut next_fault_log: u64 = 0;
    let mut next_checkpoint = cfg.checkpoint.as_ref().map(|c| t0 + (c.interval_s * 1e9) as u64);

    // A detected fault that the loop survives: counted, recorded in telemetry
    // (a SAFE_COMMAND message, not a tick), answered with the safe command.
    macro_rules! record_fault {
        ($code:expr, $state:expr, $hold:expr) => {{
            faults = faults.saturating_add(1);
            record_fault!(@record $code, $state, $hold)
        }};
        // A safe stop that is not a fault (the plant shut down, on-plant-shutdown = hold).
        (@record $code:expr, $state:expr, $hold:expr) => {{
            let st: &JointState = $state;
            if $hold {
                holding = true;
            }
            cmd_out.send(&safe_command(tick, st.header.seq, 0))?;
            let mut tel = Telemetry {
                header: Header::new(id, tel_seq, clock::now_ns()),
                state_seq: st.header.seq,
                t_s: st.header.seq as f64 * period_s,
                state_t_s: st.t_s,
                theta: st.theta,
                theta_dot: st.theta_dot,
                x: st.x,
                x_dot: st.x_dot,
                fault: $code,
                flags: telemetry_flags::SAFE_COMMAND | if holding { telemetry_flags::HOLDING } else { 0 },
                deadline_misses: misses,
                skipped_periods: skipped,
                rt_flags: rt.flags,
                rt_priority: rt.priority,
                heap_allocations: u32::MAX,
                state_status: st.status,
                fault_count: faults,
                resyncs,
                param_revision: param_service.revision(),
                gains: crate::params::gains_array(&live_cfg.gains),
                ..Telemetry::default()
            };
            tel.phi_hat.copy_from_slice(controller.phi_hat().as_slice());
            tel_seq += 1;
            let _ = tel_out.send(&tel);
            // Logged too, at most once a second (a flood of bad messages must not
            // become a flood of log lines); telemetry has every one.
            let now = clock::now_ns();
            if now >= next_fault_log && $code != fault_code::NONE {
                tracing::warn!(fault = $code, state_seq = st.header.seq, faults, holding, "fault detected; safe command sent");
                next_fault_log = now + 1_000_000_000;
            }
        }};
    }

    // Answers at most one parameter request; an accepted change applies from
    // control tick `$next`. Called after a control tick's output, and at the top
    // of the loop while holding (no tick to protect then, and a tool must get
    // its answer while the arm holds).
    macro_rules! serve_params {
        ($next:expr) => {{
            let mut gains = live_cfg.gains;
            match param_service.poll(&mut gains, $next) {
                crate::params::Polled::Nothing | crate::params::Polled::Read => {}
                crate::params::Polled::Changed { from, to, revision } => {
                    live_cfg.gains = gains;
                    controller.set_gains(gains);
                    tracing::info!(revision, from = ?from, to = ?to, from_tick = $next, "gains changed by a live request");
                }
                crate::params::Polled::Refused { status, field, reason } => {
                    let end = reason.iter().position(|&b| b == 0).unwrap_or(reason.len());
                    tracing::warn!(status, field, reason = %String::from_utf8_lossy(&reason[..end]), "live parameter request refused");
                }
                crate::params::Polled::Failed => {
                    tracing::warn!("parameter service: a request could not be read or answered");
                }
            }
        }};
    }

    let end = loop {
        // Events of this tick, logged once its command and telemetry are out
        // (no logging inside a tick).
        let mut resync_log: Option<(u32, u64, u32, Option<crate::checkpoint::RestoreError>)> = None;
        let mut guard_log: Option<crate::safety::GuardTrip> = None;
        // 1. Trigger. While holding there is no clock: the loop waits for the plant.
        let scheduled = match t.pacing {
            Pacing::Timer if !holding => {
                let d = t0 + slot * period_ns;
                clock::wait_until_ns(d, t.wake, margin_ns);
                Some(d)
            }
            _ => None,
        };
        if holding {
            serve_params!(tick);
        }
        let woke_ns = clock::now_ns();
        rtarm_ipc::notify::heartbeat(); // the loop went round (service-manager watchdog): a store
        // Allocation audit: what the control thread allocated since the last wake-up.
        let allocs_now = rtarm_ipc::alloc_count::thread_allocations();
        let prev_tick_allocs = match (allocs_now, allocs_at_wake) {
            (Some(now), Some(then)) if tick > 0 => (now - then).min(u64::from(u32::MAX - 1)) as u32,
            _ => u32::MAX,
        };
        allocs_at_wake = allocs_now;
        if shutdown::requested() {
            break DaemonEnd::Signal;
        }

        // 2. State k.
        let state = match pending.take() {
            Some(s) => s,
            None => {
                let expected = match t.pacing {
                    Pacing::Plant => last_arrival_ns.map(|a| a + period_ns),
                    _ => None,
                };
                match state_in.recv_until(woke_ns + t.peer_timeout_ms * 1_000_000, expected)? {
                    Received::Message(m) => m,
                    Received::Shutdown => break DaemonEnd::Signal,
                    Received::Timeout => {
                        // Stale: no new state within the peer timeout. Hold the safe
                        // state and keep waiting for the plant (or a new one).
                        if !holding {
                            let st = last_state;
                            record_fault!(fault_code::PEER_TIMEOUT, &st, true);
                            tracing::warn!(expected_seq, timeout_ms = t.peer_timeout_ms, "no state from the plant: holding the safe state");
                        } else {
                            cmd_out.send(&safe_command(tick, expected_seq, 0))?;
                        }
                        continue;
                    }
                }
            }
        };
        let arrival_ns = clock::now_ns();
        last_arrival_ns = Some(arrival_ns);
        let h = state.header;
        if h.protocol_version != PROTOCOL_VERSION || h.instance_id != id {
            record_fault!(fault_code::BAD_HEADER, &state, true);
            continue;
        }
        if !state_is_plausible(&state) {
            record_fault!(fault_code::BAD_VALUE, &state, true);
            continue;
        }
        if state.status & state_status::SHUTDOWN != 0 {
            last_state = state;
            if cfg.on_plant_shutdown == PlantShutdownPolicy::Stop {
                break DaemonEnd::PlantShutdown;
            }
            // Hold the safe state until a plant (a new session) comes back.
            if !holding {
                record_fault!(@record fault_code::NONE, &state, true);
                tracing::info!(state_seq = h.seq, session = state.session, "the plant shut down: holding the safe state until a plant comes back");
            }
            continue;
        }
        if state.status & state_status::PLANT_FAULT != 0 {
            last_state = state;
            break DaemonEnd::Fault { fault: fault_code::PLANT_FAULT, detail: 0, state_seq: h.seq };
        }
        if state.status & state_status::COMM_LOST != 0 {
            // The plant latched "communication lost": only our explicit reset clears it.
            if !holding {
                record_fault!(fault_code::COMM_LOST, &state, true);
            }
            cmd_out.send(&TorqueCommand {
                header: Header::new(id, tick, clock::now_ns()),
                state_seq: h.seq,
                mode: command_mode::RESET,
                flags: 0,
                tau: [0.0; rtarm_protocol::N_JOINTS],
            })?;
            continue;
        }
        match sync {
            Some((session, next)) if session == state.session && h.seq < next => {
                // Repeated or reordered (older) state of the same session: never
                // controlled from; answered with the safe command, which the plant
                // discards as stale. Control goes on with the genuine sequence.
                record_fault!(fault_code::BAD_SEQUENCE, &state, false);
                continue;
            }
            Some((session, next)) if session == state.session && h.seq == next && !holding => {}
            None => {}
            Some(_) => resync_pending = true,
        }
        if holding {
            resync_pending = true;
        }
        if resync_pending {
            // Re-sync after a hold, a plant restart (new session) or a gap: a fresh
            // control law (filters and trajectory anchored at this state), the
            // learned estimate carried over.
            let mut fresh = match Controller::new(live_cfg) {
                Ok(c) => c,
                Err(_) => break DaemonEnd::Fault { fault: fault_code::CONTROL_LAW, detail: 0, state_seq: h.seq },
            };
            let carried = fresh.restore_estimator(&controller.estimator_state()).err();
            controller = fresh;
            resyncs = resyncs.saturating_add(1);
            holding = false;
            if t.pacing == Pacing::Timer {
                // A new deadline grid from now.
                t0 = clock::now_ns();
                slot = 0;
            }
            resync_log = Some((state.session, h.seq, resyncs, carried));
        }
        sync = Some((state.session, h.seq + 1));
        expected_seq = h.seq + 1;
        last_state = state;

        // 3. Control law; time from the sequence number, as in the in-process runner.
        let t_s = h.seq as f64 * period_s;
        let out = match controller.step(t_s, &arm_state(&state)) {
            Ok(o) => o,
            Err(f) => {
                control_fault = Some(f);
                break DaemonEnd::Fault { fault: fault_code::CONTROL_LAW, detail: f.code(), state_seq: h.seq };
            }
        };

        // 4. Torque, shaped: joint guard, saturation, rate limit (crate::safety).
        if resync_pending {
            // A (re)started loop ramps up from the safe torque.
            shaper.reset(VecN::zeros());
        }
        let shaped = shaper.shape(&out.tau, &VecN::from(state.theta), &VecN::from(state.theta_dot));
        if shaped.flags != 0 {
            controller.set_applied_torque(shaped.tau);
        }
        if let (Some(trip), false) = (shaped.guard, guard_reported) {
            guard_reported = true;
            faults = faults.saturating_add(1);
            guard_log = Some(trip);
        }
        let mut cmd = TorqueCommand {
            header: Header::new(id, tick, 0),
            state_seq: h.seq,
            mode: command_mode::CONTROL,
            flags: 0,
            tau: [0.0; rtarm_protocol::N_JOINTS],
        };
        cmd.tau.copy_from_slice(shaped.tau.as_slice());
        if cfg.test_hooks.late_tick == Some(tick) {
            clock::spin_until_ns(clock::now_ns() + cfg.test_hooks.late_by_us * 1000);
        }
        let cmd_ns = clock::now_ns();
        cmd.header.stamp_ns = cmd_ns;
        cmd_out.send(&cmd)?;
        rtarm_ipc::notify::ready(); // a good cycle is out: READY=1 (a store; sent off the loop)

        // 5. Telemetry.
        let compute_ns = cmd_ns.saturating_sub(arrival_ns);
        let missed = scheduled.is_some_and(|d| cmd_ns > d + period_ns);
        misses += u64::from(missed);
        let round_trip = if resync_pending { None } else { last_cmd_ns.map(|c| h.stamp_ns.saturating_sub(c)) };
        let wake = scheduled.map(|d| woke_ns as i64 - d as i64);
        let mut tel = telemetry_message(id, tel_seq, &state, &out);
        tel.tau = cmd.tau;
        tel.shaping_flags = shaped.flags;
        if shaped.guard.is_some() {
            tel.fault = fault_code::JOINT_GUARD;
        }
        tel.header.stamp_ns = clock::now_ns();
        tel.wake_latency_ns = wake.unwrap_or(0);
        tel.compute_ns = compute_ns;
        tel.round_trip_ns = round_trip.unwrap_or(0);
        tel.deadline_misses = misses;
        tel.rt_flags = rt.flags;
        tel.rt_priority = rt.priority;
        tel.skipped_periods = skipped;
        tel.heap_allocations = prev_tick_allocs;
        tel.state_status = state.status;
        tel.fault_count = faults;
        tel.resyncs = resyncs;
        tel.param_revision = param_service.revision();
        tel.gains = crate::params::gains_array(&live_cfg.gains);
        if missed {
            tel.flags |= telemetry_flags::DEADLINE_MISSED;
        }
        if resync_pending {
            tel.flags |= telemetry_flags::RESYNC;
        }
        resync_pending = false;
        let last_tick = cfg.run.ticks.is_some_and(|n| tick + 1 >= n);
        if last_tick {
            tel.flags |= telemetry_flags::FINAL;
        }
        tel_seq += 1;
        if tel_out.send(&tel)? < telemetry_subscribers {
            undelivered += 1;
        }
        window.record(wake.map(|w| w.max(0) as u64), compute_ns, round_trip, missed);
        if let Some((session, seq, n, carried)) = resync_log {
            match carried {
                None => tracing::info!(session, seq, resyncs = n, "re-synchronised with the plant"),
                Some(e) => tracing::warn!(session, seq, resyncs = n, error = %e,
                    "re-synchronised with the plant; the learned estimate could not be carried over, configured initial values used"),
            }
        }
        if let Some(trip) = guard_log {
            tracing::error!(joint = trip.joint, theta = trip.theta, bound = trip.bound, "joint-limit guard tripped: torque ramps to zero");
        }
        // Parameter service: at most one request per tick, answered after the
        // tick's command and telemetry are out; a change applies from the next tick.
        serve_params!(tick + 1);
        last_cmd_ns = Some(cmd_ns);
        tick += 1;
        slot += 1;
        if t.pacing == Pacing::Timer && t.overrun == OverrunPolicy::Skip {
            // Next deadline: the first grid point still in the future.
            let now = clock::now_ns();
            let next_free = (now.saturating_sub(t0)) / period_ns + 1;
            if next_free > slot {
                skipped += next_free - slot;
                slot = next_free;
            }
        }

        if cfg.run.ticks.is_some_and(|n| tick >= n) {
            break DaemonEnd::Completed;
        }
        // Checkpoint at its interval, after the tick's command is out: the
        // estimate is copied (no allocation) and handed to the saver thread.
        if let (Some(at), Some(sv), Some(c)) = (next_checkpoint, &saver, &cfg.checkpoint) {
            if cmd_ns >= at {
                sv.submit(crate::checkpoint::Checkpoint::capture(&controller, tick, 0));
                next_checkpoint = Some(cmd_ns + (c.interval_s * 1e9) as u64);
            }
        }
        // Once a second, after the tick's command is out.
        if cmd_ns >= next_report {
            reporter.submit(&mut window);
            next_report = cmd_ns.max(next_report) + 1_000_000_000;
        }
    };
    rtarm_ipc::notify::stopping(); // STOPPING=1 (a store; sent off the loop)

    // The last command is always the safe one, flagged as the controller's last.
    let final_state_seq = match end {
        DaemonEnd::Fault { state_seq, .. } => state_seq,
        _ => expected_seq,
    };
    cmd_out.send(&safe_command(tick, final_state_seq, command_flags::SHUTDOWN))?;
    if end != DaemonEnd::Completed {
        // The stop is recorded too (the state last seen, zero torque, the fault
        // if any), flagged FINAL, so no telemetry is lost.
        let (fault, detail, state_seq) = match end {
            DaemonEnd::Fault { fault, detail, state_seq } => (fault, detail, state_seq),
            _ => (fault_code::NONE, 0, final_state_seq),
        };
        let s = &last_state;
        let mut tel = Telemetry {
            header: Header::new(id, tel_seq, clock::now_ns()),
            state_seq,
            t_s: state_seq as f64 * period_s,
            state_t_s: s.t_s,
            theta: s.theta,
            theta_dot: s.theta_dot,
            x: s.x,
            x_dot: s.x_dot,
            fault,
            fault_detail: detail,
            flags: telemetry_flags::SAFE_COMMAND | telemetry_flags::FINAL,
            deadline_misses: misses,
            skipped_periods: skipped,
            rt_flags: rt.flags,
            rt_priority: rt.priority,
            heap_allocations: u32::MAX,
            state_status: s.status,
            fault_count: faults,
            resyncs,
            param_revision: param_service.revision(),
            gains: crate::params::gains_array(&live_cfg.gains),
            ..Telemetry::default()
        };
        tel.phi_hat.copy_from_slice(controller.phi_hat().as_slice());
        let _ = tel_out.send(&tel);
        match (end, control_fault) {
            (_, Some(f)) => tracing::error!(state_seq, fault = %f, "control law fault; safe command sent"),
            (DaemonEnd::Fault { .. }, None) => tracing::error!(state_seq, fault, "fault; safe command sent"),
            _ => tracing::info!(state_seq, end = ?end, "stopping; safe command sent"),
        }
    }
    reporter.finish(window);
    if let Some(sv) = saver {
        // The last estimate, saved on shutdown whatever the reason (a fault
        // leaves the estimate as it was before the faulty tick).
        let unix = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        sv.finish(crate::checkpoint::Checkpoint::capture(&controller, tick, unix));
    }
    // Before exiting, the plant must have read the last command (iceoryx2 drops
    // the unread samples of a publisher that is gone): wait for the plant's last
    // state or for the plant to leave, unless that last state has been seen.
    if end != DaemonEnd::PlantShutdown {
        let peer = state_in.wait_for_last(Duration::from_millis(t.peer_timeout_ms), |s| s.status & state_status::SHUTDOWN != 0)?;
        if peer == rtarm_ipc::PeerEnd::Timeout {
            tracing::warn!(timeout_ms = t.peer_timeout_ms, "the plant neither acknowledged the shutdown command nor left");
        }
    }
    wait_for_recorders(&tel_out, TELEMETRY_LINGER);
    Ok(DaemonReport { end, ticks: tick, deadline_misses: misses, skipped_periods: skipped, telemetry_undelivered: undelivered })
}

/// Longest wait for the telemetry subscribers to read the FINAL message and leave.
pub const TELEMETRY_LINGER: Duration = Duration::from_secs(2);

/// iceoryx2 drops the samples a subscriber has not read once their publisher
/// is gone, so the daemon waits until every telemetry subscriber has
/// disconnected (a recorder does after reading the FINAL message), at most `limit`.
fn wait_for_recorders(tel: &Outbox<Telemetry>, limit: Duration) {
    let end = std::time::Instant::now() + limit;
    while tel.subscribers() > 0 {
        if std::time::Instant::now() >= end {
            tracing::warn!(subscribers = tel.subscribers(), "telemetry subscribers still connected at exit; they may miss the last messages");
            return;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Saves checkpoints off the control thread: the loop hands over a copy of the
/// estimate (a `Copy` struct) through a bounded channel and never waits.
struct CheckpointSaver {
    tx: std::sync::mpsc::SyncSender<crate::checkpoint::Checkpoint>,
    thread: std::thread::JoinHandle<()>,
}

impl CheckpointSaver {
    fn start(path: std::path::PathBuf) -> std::io::Result<Self> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<crate::checkpoint::Checkpoint>(1);
        let thread = std::thread::Builder::new().name("rtarm-checkpoint".into()).spawn(move || {
            rtarm_ipc::rt::demote_current_thread();
            for mut cp in rx {
                if cp.created_unix_s == 0 {
                    cp.created_unix_s =
                        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
                }
                match crate::checkpoint::save_atomic(&path, &cp) {
                    Ok(()) => tracing::debug!(path = %path.display(), ticks = cp.ticks, "checkpoint saved"),
                    Err(e) => tracing::error!("checkpoint not saved: {e}"),
                }
            }
        })?;
        Ok(Self { tx, thread })
    }

    /// Never blocks: if the previous save is still in progress, this one is dropped.
    fn submit(&self, cp: crate::checkpoint::Checkpoint) {
        let _ = self.tx.try_send(cp);
    }

    /// Saves `cp` and waits for the thread.
    fn finish(self, cp: crate::checkpoint::Checkpoint) {
        let _ = self.tx.send(cp);
        drop(self.tx);
        let _ = self.thread.join();
    }
}
