//! `rtarm-daemon`'s loop: wait, receive, decide, control, send.
//!
//! One tick: wait for the trigger (timer pacing: the absolute deadline
//! t0 + k T; plant and fast pacing: the state's arrival), take state k, let the
//! [`Supervisor`] judge it, run the shared [`Tick`] (law and shaping, the same
//! as the in-process runner), publish the torque that answers state k, publish
//! telemetry. No allocation, lock or logging inside a tick; statistics leave the
//! loop once a second through [`crate::stats`].

pub use crate::config::{DaemonConfig, DaemonConfigError, PlantShutdownPolicy, TestHooks};
use crate::checkpoint::{Checkpoint, RestoreOutcome, Saver};
use crate::params::{gains_array, ParamService, Polled};
use crate::stats::{Reporter, Window};
pub use crate::supervisor::{state_is_plausible, DaemonEnd};
use crate::supervisor::{Supervisor, Verdict};
use crate::telemetry::{arm_state, Counters, TelemetryBuilder, TickTiming};
use iceoryx2::prelude::BackpressureStrategy;
use crate::checkpoint::RunPoint;
use rtarm_control::safety::GuardTrip;
use rtarm_control::{ControlFault, ResyncRefusal, Tick, TickOutput};
use rtarm_model::VecN;
use rtarm_ipc::{clock, shutdown, Inbox, Node, OverrunPolicy, Outbox, Pacing, PubSubSettings, Received};
use rtarm_protocol::{
    command_flags, command_mode, fault_code, telemetry_flags, Header, Instance, JointState, Telemetry, TorqueCommand,
};
use std::time::Duration;

/// Summary of a daemon run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DaemonReport {
    pub end: DaemonEnd,
    pub ticks: u64,
    pub deadline_misses: u64,
    /// Periods passed over by the `skip` overrun policy.
    pub skipped_periods: u64,
    /// Telemetry messages that reached no subscriber although one was connected
    /// at start (discard back-pressure).
    pub telemetry_undelivered: u64,
    /// The run ended holding the arm: why the re-sync was refused.
    pub held: Option<ResyncRefusal>,
    /// The joint guard tripped during the run.
    pub guard: Option<GuardTrip>,
    /// The plant's period when it differed from ours (a RATE_MISMATCH stop), s.
    pub plant_period_s: Option<f64>,
}

impl DaemonReport {
    /// Why the run counts as failed (exit 2), if it does: a fault stop, a hold
    /// or a guard trip.
    pub fn failure(&self) -> Option<String> {
        if let DaemonEnd::Fault { fault, detail, state_seq } = self.end {
            let name = rtarm_protocol::Fault::from_code(fault).map_or("unknown fault", |f| f.name());
            let mut m = format!("fault {fault} ({name}) at state {state_seq}: safe command sent");
            if fault == fault_code::CONTROL_LAW {
                if let Some(f) = ControlFault::from_code(detail) {
                    m.push_str(&format!(" ({f})"));
                }
            }
            if let Some(p) = self.plant_period_s {
                m.push_str(&format!("; the plant's states advance by {:.6} s per state", p));
            }
            return Some(m);
        }
        if let Some(r) = self.held {
            return Some(format!("the run ended holding the arm: re-sync refused: {r}"));
        }
        if let Some(g) = self.guard {
            return Some(format!("the joint-limit guard tripped: joint {} at {:.4} rad, bound {} rad", g.joint, g.theta, g.bound));
        }
        None
    }
}

/// Errors that prevent the loop from running at all.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Ipc(#[from] rtarm_ipc::IpcError),
    #[error("controller: {0}")]
    Controller(#[from] rtarm_control::Error),
    #[error("no plant state on {service} within {timeout_ms} ms")]
    NoPlant { service: String, timeout_ms: u64 },
    #[error("cannot start the statistics thread: {0}")]
    Stats(std::io::Error),
}

/// Longest wait for the telemetry subscribers to read the FINAL message and leave.
pub const TELEMETRY_LINGER: Duration = Duration::from_secs(2);

fn setup_error(what: &str, detail: impl std::fmt::Display) -> DaemonError {
    DaemonError::Ipc(rtarm_ipc::IpcError::Setup { what: what.into(), detail: detail.to_string() })
}

/// Runs the loop until `run.ticks`, the plant's shutdown, a signal or a fault.
pub fn run(cfg: &DaemonConfig) -> Result<DaemonReport, DaemonError> {
    let instance = cfg.ipc.validate().map_err(|e| setup_error("use the ipc config", e))?;
    let _span = tracing::info_span!("daemon", instance = %instance).entered();
    let io = Io::open(cfg, &instance)?;
    let mut tick = Tick::new(cfg.controller, &cfg.safety).map_err(|e| match e {
        rtarm_control::TickError::Controller(e) => DaemonError::Controller(e),
        rtarm_control::TickError::Safety(e) => setup_error("use the safety config", e),
    })?;
    let (saver, restored_run) = start_checkpoints(cfg, &mut tick)?;
    // The reporter thread first: it must not inherit the loop's real-time policy.
    let reporter = Reporter::start().map_err(DaemonError::Stats)?;
    let rt = rtarm_ipc::rt::apply(&cfg.realtime);
    rt.log("rtarm-daemon");
    let t = cfg.timing;
    tracing::info!(pacing = ?t.pacing, wake = ?t.wake, rate_hz = cfg.controller.rate_hz, ticks = ?cfg.run.ticks, "waiting for the plant");

    // The first state: within the startup timeout.
    let first = match io.state_in.recv_until(clock::now_ns() + t.startup_timeout_ms * 1_000_000, None)? {
        Received::Message(m) => m,
        Received::Shutdown => {
            reporter.finish(Window::new());
            return Ok(DaemonReport {
                end: DaemonEnd::Signal,
                ticks: 0,
                deadline_misses: 0,
                skipped_periods: 0,
                telemetry_undelivered: 0,
                held: None,
                guard: None,
                plant_period_s: None,
            });
        }
        Received::Timeout => {
            return Err(DaemonError::NoPlant { service: instance.state_service(), timeout_ms: t.startup_timeout_ms });
        }
    };
    tracing::info!(first_seq = first.header.seq, "plant found; running");
    // A controller restarted while the plant ran on resumes the run's path.
    let resume_path = match restored_run {
        Some(run) if run.session == first.session => {
            tick.controller_mut().set_path_origin(run.origin);
            tracing::info!(session = run.session, t0_s = run.origin.t0_s, "same plant session as the checkpoint: resuming its path");
            true
        }
        Some(run) => {
            tracing::info!(checkpoint_session = run.session, session = first.session, "a new plant session: a new path from the first state");
            false
        }
        None => false,
    };
    let id = instance.id();
    let period_ns = rtarm_ipc::period_ns(cfg.controller.rate_hz);
    let t0 = clock::now_ns();
    let mut d = Daemon {
        cfg,
        period_ns,
        telemetry_subscribers: io.tel_out.subscribers(),
        io,
        tick,
        sup: Supervisor::new(id, cfg.on_plant_shutdown, cfg.controller.period_s(), &first),
        builder: TelemetryBuilder { instance_id: id, period_s: cfg.controller.period_s(), rt_flags: rt.flags, rt_priority: rt.priority },
        reporter,
        window: Window::new(),
        saver,
        control_fault: None,
        arm_hold: None,
        guard: None,
        resume_path,
        time_offset_s: 0.0,
        last_t_s: None,
        ticks: 0,
        tel_seq: 0,
        t0,
        slot: 0,
        skipped: 0,
        misses: 0,
        undelivered: 0,
        last_cmd_ns: None,
        last_arrival_ns: None,
        allocs_at_wake: None,
        next_report: t0 + 1_000_000_000,
        next_checkpoint: cfg.checkpoint.as_ref().map(|c| t0 + (c.interval_s * 1e9) as u64),
    };
    let end = d.run_loop(first)?;
    d.finish(end)
}

/// Restores the estimate from the checkpoint, if one is configured, and starts
/// the thread that saves it. Returns the saver and the run the checkpoint was
/// taken in.
fn start_checkpoints(cfg: &DaemonConfig, tick: &mut Tick) -> Result<(Option<Saver>, Option<RunPoint>), DaemonError> {
    let Some(c) = &cfg.checkpoint else { return Ok((None, None)) };
    let run = match crate::checkpoint::restore_or_initial(tick.controller_mut(), &c.path) {
        RestoreOutcome::Restored { ticks, created_unix_s, run } => {
            tracing::info!(path = %c.path.display(), ticks, created_unix_s, "estimate restored from the checkpoint");
            run
        }
        RestoreOutcome::NoCheckpoint => {
            tracing::info!(path = %c.path.display(), "no checkpoint yet: configured initial estimate");
            None
        }
        RestoreOutcome::Refused(e) => {
            tracing::error!("checkpoint refused, using the configured initial estimate: {e}");
            None
        }
    };
    Ok((Some(Saver::start(c.path.clone()).map_err(DaemonError::Stats)?), run))
}

/// The daemon's ports: state in, command and telemetry out, the parameter service.
struct Io {
    state_in: Inbox<JointState>,
    cmd_out: Outbox<TorqueCommand>,
    tel_out: Outbox<Telemetry>,
    params: ParamService,
    /// Declared last: dropped after the ports.
    _node: Node,
}

impl Io {
    fn open(cfg: &DaemonConfig, instance: &Instance) -> Result<Self, DaemonError> {
        let t = cfg.timing;
        let node = rtarm_ipc::open_node(&cfg.ipc, "rtarm-daemon")?;
        let state_in = Inbox::<JointState>::open(
            &node,
            &instance.state_service(),
            Some(&instance.state_event()),
            PubSubSettings::LOCKSTEP,
            t.wake,
            t.spin_margin_us * 1000,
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
        let tel_out =
            Outbox::<Telemetry>::open(&node, &instance.telemetry_service(), None, PubSubSettings::TELEMETRY, telemetry_backpressure)?;
        // Always served: reads are always answered, changes only when enabled.
        let params = ParamService::open(&node, &instance.params_service(), instance.id(), cfg.live_params, cfg.controller.gains)?;
        Ok(Io { state_in, cmd_out, tel_out, params, _node: node })
    }
}

/// What the receive step brought.
enum Incoming {
    State(JointState),
    Timeout,
    Signal,
}

/// The loop's state between ticks.
struct Daemon<'a> {
    cfg: &'a DaemonConfig,
    period_ns: u64,
    io: Io,
    telemetry_subscribers: usize,
    tick: Tick,
    sup: Supervisor,
    builder: TelemetryBuilder,
    reporter: Reporter,
    window: Window,
    saver: Option<Saver>,
    control_fault: Option<ControlFault>,
    /// Holding the arm since a refused re-sync: where, and why. Terminal: the
    /// run ends holding (exit 2).
    arm_hold: Option<(VecN, ResyncRefusal)>,
    /// The joint guard's trip, once it tripped.
    guard: Option<GuardTrip>,
    /// The path was restored from the checkpoint: the first tick re-syncs to it.
    resume_path: bool,
    /// Run time = state seq x T + offset; the offset keeps the run's time
    /// counting across a new plant session (whose sequence starts again).
    time_offset_s: f64,
    last_t_s: Option<f64>,
    /// Control ticks run (the command sequence number).
    ticks: u64,
    tel_seq: u64,
    /// Start of the deadline grid t0 + slot T (timer pacing).
    t0: u64,
    slot: u64,
    skipped: u64,
    misses: u64,
    undelivered: u64,
    last_cmd_ns: Option<u64>,
    last_arrival_ns: Option<u64>,
    allocs_at_wake: Option<u64>,
    next_report: u64,
    next_checkpoint: Option<u64>,
}

impl Daemon<'_> {
    fn run_loop(&mut self, first: JointState) -> Result<DaemonEnd, DaemonError> {
        let t = self.cfg.timing;
        let mut pending = Some(first);
        loop {
            // 1. Trigger. While holding there is no clock: the loop waits for the plant.
            let scheduled = match t.pacing {
                Pacing::Timer if !self.sup.holding() => {
                    let d = self.t0 + self.slot * self.period_ns;
                    clock::wait_until_ns(d, t.wake, t.spin_margin_us * 1000);
                    Some(d)
                }
                _ => None,
            };
            if self.sup.holding() {
                // No tick to protect while holding, and a tool must get its answer.
                self.serve_params(self.ticks);
            }
            let woke_ns = clock::now_ns();
            rtarm_ipc::notify::heartbeat(); // the loop went round (service-manager watchdog): a store
            let allocs = self.allocations_since_last_wake();
            if shutdown::requested() {
                return Ok(DaemonEnd::Signal);
            }

            // 2. State k, judged.
            let state = match pending.take() {
                Some(s) => s,
                None => match self.receive(woke_ns)? {
                    Incoming::State(m) => m,
                    Incoming::Signal => return Ok(DaemonEnd::Signal),
                    Incoming::Timeout => {
                        let was_holding = self.sup.holding();
                        let verdict = self.sup.on_timeout(clock::now_ns());
                        let last = *self.sup.last_state();
                        self.act(verdict, &last)?;
                        if !was_holding {
                            tracing::warn!(expected_seq = self.sup.expected_seq(), timeout_ms = t.peer_timeout_ms,
                                "no state from the plant: holding the safe state");
                        }
                        continue;
                    }
                },
            };
            let arrival_ns = clock::now_ns();
            self.last_arrival_ns = Some(arrival_ns);
            let resync = match self.sup.on_state(&state, arrival_ns) {
                Verdict::Control { resync } => resync,
                Verdict::Stop(end) => return Ok(end),
                other => {
                    self.act(other, &state)?;
                    continue;
                }
            };

            // 3. Control and send.
            if let Some(end) = self.control(&state, resync, scheduled, woke_ns, arrival_ns, allocs)? {
                return Ok(end);
            }
        }
    }

    /// What the control thread allocated since the last wake-up (u32::MAX: unknown).
    fn allocations_since_last_wake(&mut self) -> u32 {
        let now = rtarm_ipc::alloc_count::thread_allocations();
        let n = match (now, self.allocs_at_wake) {
            (Some(now), Some(then)) if self.ticks > 0 => (now - then).min(u64::from(u32::MAX - 1)) as u32,
            _ => u32::MAX,
        };
        self.allocs_at_wake = now;
        n
    }

    fn receive(&mut self, woke_ns: u64) -> Result<Incoming, DaemonError> {
        let t = self.cfg.timing;
        let expected = match t.pacing {
            Pacing::Plant => self.last_arrival_ns.map(|a| a + self.period_ns),
            _ => None,
        };
        Ok(match self.io.state_in.recv_until(woke_ns + t.peer_timeout_ms * 1_000_000, expected)? {
            Received::Message(m) => Incoming::State(m),
            Received::Shutdown => Incoming::Signal,
            Received::Timeout => Incoming::Timeout,
        })
    }

    /// Carries out a verdict that is not a control tick.
    fn act(&mut self, verdict: Verdict, state: &JointState) -> Result<(), DaemonError> {
        match verdict {
            Verdict::Safe { record: Some(code), log, .. } => self.record(code, state, log)?,
            Verdict::Safe { state_seq, record: None, .. } => self.send_safe(state_seq, 0)?,
            Verdict::Reset { state_seq, record, log } => {
                if let Some(code) = record {
                    self.record(code, state, log)?;
                }
                self.send(&TorqueCommand {
                    header: Header::new(self.builder.instance_id, self.ticks, clock::now_ns()),
                    state_seq,
                    mode: command_mode::RESET,
                    flags: 0,
                    tau: [0.0; rtarm_protocol::N_JOINTS],
                })?;
            }
            Verdict::Ignore | Verdict::Control { .. } | Verdict::Stop(_) => {}
        }
        if let Verdict::Safe { record: Some(fault_code::NONE), .. } = verdict {
            tracing::info!(state_seq = state.header.seq, session = state.session,
                "the plant shut down: holding the safe state until a plant comes back");
        }
        Ok(())
    }

    /// A detected event the loop survives: answered with the safe command and
    /// recorded in telemetry (a SAFE_COMMAND message, not a tick).
    fn record(&mut self, code: u32, state: &JointState, log: bool) -> Result<(), DaemonError> {
        self.send_safe(state.header.seq, 0)?;
        let flags = if self.sup.holding() { telemetry_flags::HOLDING } else { 0 };
        let phi_hat = self.tick.controller().phi_hat();
        let tel = self.builder.record(self.tel_seq, clock::now_ns(), state, state.header.seq, code, 0, flags, &phi_hat, &self.counters());
        self.tel_seq += 1;
        let _ = self.io.tel_out.send(&tel);
        if log && code != fault_code::NONE {
            tracing::warn!(fault = code, state_seq = state.header.seq, faults = self.sup.faults(), holding = self.sup.holding(),
                "fault detected; safe command sent");
        }
        Ok(())
    }

    fn send_safe(&mut self, state_seq: u64, flags: u32) -> Result<(), DaemonError> {
        self.send(&TorqueCommand {
            header: Header::new(self.builder.instance_id, self.ticks, clock::now_ns()),
            state_seq,
            mode: command_mode::SAFE,
            flags,
            tau: [0.0; rtarm_protocol::N_JOINTS],
        })
    }

    fn send(&mut self, cmd: &TorqueCommand) -> Result<(), DaemonError> {
        self.io.cmd_out.send(cmd)?;
        Ok(())
    }

    fn counters(&self) -> Counters {
        Counters {
            deadline_misses: self.misses,
            skipped_periods: self.skipped,
            fault_count: self.sup.faults(),
            resyncs: self.sup.resyncs(),
            param_revision: self.io.params.revision(),
            gains: gains_array(&self.tick.controller().config().gains),
        }
    }

    /// One control tick on an accepted state: re-sync if asked, the law and
    /// shaping, the command, the telemetry, then the work between ticks.
    /// Returns the end of the loop, if this tick ends it.
    fn control(
        &mut self,
        state: &JointState,
        resync: bool,
        scheduled: Option<u64>,
        woke_ns: u64,
        arrival_ns: u64,
        allocs: u32,
    ) -> Result<Option<DaemonEnd>, DaemonError> {
        let seq = state.header.seq;
        let t_s = self.run_time(seq, resync);
        let arm = arm_state(state);
        // Re-sync after a hold, a plant restart (new session), a gap or a
        // controller restart: the law resumes its path at the run's time
        // through a checked transition, or the arm is held (rtarm_control::resync).
        // (take first: `||` would skip it when the supervisor already asks for a re-sync)
        let resume = std::mem::take(&mut self.resume_path);
        let resync = resync || resume;
        let mut refused = None;
        if resync {
            if self.cfg.timing.pacing == Pacing::Timer {
                // A new deadline grid from now.
                self.t0 = clock::now_ns();
                self.slot = 0;
            }
            if self.arm_hold.is_none() {
                if let Err(r) = self.tick.resync(t_s, &arm) {
                    self.arm_hold = Some((VecN::from(state.theta), r));
                    self.sup.on_arm_hold();
                    refused = Some(r);
                }
            } else {
                // Still holding: the plant applied its safe torque meanwhile, so the
                // hold's torque ramps up again from zero under the rate limit.
                self.tick.set_safe();
            }
        }

        // The law (or the hold) and the shaping; time from the sequence number, as in the in-process runner.
        let stepped = match &self.arm_hold {
            Some((theta_hold, _)) => self.tick.hold(t_s, theta_hold, &arm),
            None => self.tick.step(t_s, &arm),
        };
        let out = match stepped {
            Ok(o) => o,
            Err(f) => {
                self.control_fault = Some(f);
                return Ok(Some(DaemonEnd::Fault { fault: fault_code::CONTROL_LAW, detail: f.code(), state_seq: seq }));
            }
        };
        let guard_first = out.guard.is_some() && self.sup.on_guard_trip();
        if self.guard.is_none() {
            self.guard = out.guard;
        }

        let mut cmd = TorqueCommand {
            header: Header::new(self.builder.instance_id, self.ticks, 0),
            state_seq: seq,
            mode: command_mode::CONTROL,
            flags: 0,
            tau: [0.0; rtarm_protocol::N_JOINTS],
        };
        cmd.tau.copy_from_slice(out.tau.as_slice());
        if self.cfg.test_hooks.late_tick == Some(self.ticks) {
            clock::spin_until_ns(clock::now_ns() + self.cfg.test_hooks.late_by_us * 1000);
        }
        let cmd_ns = clock::now_ns();
        cmd.header.stamp_ns = cmd_ns;
        self.send(&cmd)?;
        rtarm_ipc::notify::ready(); // a good cycle is out: READY=1 (a store; sent off the loop)

        self.publish_tick(state, &out, t_s, resync, scheduled, woke_ns, arrival_ns, cmd_ns, allocs)?;

        // Events of this tick: a re-sync goes to the reporter thread (logged with the
        // next statistics line: a log line here would allocate in the re-sync tick).
        if resync {
            let transition_s = self.tick.controller().blend().map(|b| b.duration_s());
            self.window.resync = Some(crate::stats::ResyncEvent {
                session: state.session,
                seq,
                t_s,
                resyncs: self.sup.resyncs(),
                transition_s,
                refused,
                holding: refused.is_none() && self.arm_hold.is_some(),
            });
        }
        if let (true, Some(trip)) = (guard_first, out.guard) {
            tracing::error!(joint = trip.joint, theta = trip.theta, bound = trip.bound, "joint-limit guard tripped: torque ramps to zero");
        }
        Ok(self.between_ticks(cmd_ns))
    }

    /// The run's time at state `seq`: seq x T, plus the offset that keeps it
    /// counting forward when a re-sync comes from a new plant session (whose
    /// sequence starts again), so the path resumes where the run is, never
    /// from its start.
    fn run_time(&mut self, seq: u64, resync: bool) -> f64 {
        let period = self.builder.period_s;
        let mut t = seq as f64 * period + self.time_offset_s;
        if let Some(last) = self.last_t_s {
            if resync && t <= last {
                self.time_offset_s += last + period - t;
                t = last + period;
            }
        }
        self.last_t_s = Some(t);
        t
    }

    /// The telemetry of a control tick.
    #[allow(clippy::too_many_arguments)]
    fn publish_tick(
        &mut self,
        state: &JointState,
        out: &TickOutput,
        t_s: f64,
        resync: bool,
        scheduled: Option<u64>,
        woke_ns: u64,
        arrival_ns: u64,
        cmd_ns: u64,
        allocs: u32,
    ) -> Result<(), DaemonError> {
        let compute_ns = cmd_ns.saturating_sub(arrival_ns);
        let missed = scheduled.is_some_and(|d| cmd_ns > d + self.period_ns);
        self.misses += u64::from(missed);
        let round_trip = if resync { None } else { self.last_cmd_ns.map(|c| state.header.stamp_ns.saturating_sub(c)) };
        let wake = scheduled.map(|d| woke_ns as i64 - d as i64);
        let timing = TickTiming {
            stamp_ns: clock::now_ns(),
            wake_latency_ns: wake.unwrap_or(0),
            compute_ns,
            round_trip_ns: round_trip.unwrap_or(0),
            heap_allocations: allocs,
        };
        let mut tel = self.builder.tick(self.tel_seq, state, out, timing, &self.counters());
        tel.t_s = t_s;
        if out.guard.is_some() {
            tel.fault = fault_code::JOINT_GUARD;
        } else if self.arm_hold.is_some() {
            tel.fault = fault_code::RESYNC_HOLD;
            tel.flags |= telemetry_flags::HOLDING;
        }
        if missed {
            tel.flags |= telemetry_flags::DEADLINE_MISSED;
        }
        if resync {
            tel.flags |= telemetry_flags::RESYNC;
        }
        if self.cfg.run.ticks.is_some_and(|n| self.ticks + 1 >= n) {
            tel.flags |= telemetry_flags::FINAL;
        }
        self.tel_seq += 1;
        if self.io.tel_out.send(&tel)? < self.telemetry_subscribers {
            self.undelivered += 1;
        }
        self.window.record(wake.map(|w| w.max(0) as u64), compute_ns, round_trip, missed);
        Ok(())
    }

    /// After a tick's command and telemetry are out: the parameter service, the
    /// deadline grid, the end of the run, the checkpoint, the statistics.
    fn between_ticks(&mut self, cmd_ns: u64) -> Option<DaemonEnd> {
        // At most one request per tick; a change applies from the next tick.
        self.serve_params(self.ticks + 1);
        self.last_cmd_ns = Some(cmd_ns);
        self.ticks += 1;
        self.slot += 1;
        let t = self.cfg.timing;
        if t.pacing == Pacing::Timer && t.overrun == OverrunPolicy::Skip {
            // Next deadline: the first grid point still in the future.
            let next_free = (clock::now_ns().saturating_sub(self.t0)) / self.period_ns + 1;
            if next_free > self.slot {
                self.skipped += next_free - self.slot;
                self.slot = next_free;
            }
        }
        if self.cfg.run.ticks.is_some_and(|n| self.ticks >= n) {
            return Some(DaemonEnd::Completed);
        }
        // Checkpoint at its interval: the estimate is copied (no allocation) and
        // handed to the saver thread.
        if let (Some(at), Some(sv), Some(c)) = (self.next_checkpoint, &self.saver, &self.cfg.checkpoint) {
            if cmd_ns >= at {
                sv.submit(Checkpoint::capture(self.tick.controller(), self.ticks, 0, self.sup.last_state().session));
                self.next_checkpoint = Some(cmd_ns + (c.interval_s * 1e9) as u64);
            }
        }
        // Once a second.
        if cmd_ns >= self.next_report {
            self.reporter.submit(&mut self.window);
            self.next_report = cmd_ns.max(self.next_report) + 1_000_000_000;
        }
        None
    }

    /// Answers at most one parameter request; an accepted change applies from
    /// control tick `next_tick`.
    fn serve_params(&mut self, next_tick: u64) {
        // The gains in effect are the law's own (a re-sync keeps the law).
        let mut gains = self.tick.controller().config().gains;
        match self.io.params.poll(&mut gains, next_tick) {
            Polled::Nothing | Polled::Read => {}
            Polled::Changed { from, to, revision } => {
                self.tick.controller_mut().set_gains(gains);
                tracing::info!(revision, from = ?from, to = ?to, from_tick = next_tick, "gains changed by a live request");
            }
            Polled::Refused { status, field, reason } => {
                let end = reason.iter().position(|&b| b == 0).unwrap_or(reason.len());
                tracing::warn!(status, field, reason = %String::from_utf8_lossy(&reason[..end]), "live parameter request refused");
            }
            Polled::Failed => tracing::warn!("parameter service: a request could not be read or answered"),
        }
    }

    /// The stop: the last (safe) command, the stop record, the last checkpoint,
    /// and the waits that let the peers read what was sent.
    fn finish(mut self, end: DaemonEnd) -> Result<DaemonReport, DaemonError> {
        rtarm_ipc::notify::stopping(); // STOPPING=1 (a store; sent off the loop)
        // The last command is always the safe one, flagged as the controller's last.
        let final_state_seq = match end {
            DaemonEnd::Fault { state_seq, .. } => state_seq,
            _ => self.sup.expected_seq(),
        };
        let report = DaemonReport {
            end,
            ticks: self.ticks,
            deadline_misses: self.misses,
            skipped_periods: self.skipped,
            telemetry_undelivered: self.undelivered,
            held: self.arm_hold.map(|(_, r)| r),
            guard: self.guard,
            plant_period_s: self.sup.rate_mismatch(),
        };
        // The plant's run fails with ours (command_flags::FAULT).
        let fault_flag = if report.failure().is_some() { command_flags::FAULT } else { 0 };
        self.send_safe(final_state_seq, command_flags::SHUTDOWN | fault_flag)?;
        if end != DaemonEnd::Completed {
            self.record_stop(end, final_state_seq);
        }
        self.reporter.finish(self.window);
        if let Some(sv) = self.saver {
            // The last estimate, saved on shutdown whatever the reason (a fault
            // leaves the estimate as it was before the faulty tick).
            let unix = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
            sv.finish(Checkpoint::capture(self.tick.controller(), self.ticks, unix, self.sup.last_state().session));
        }
        // Before exiting, the plant must have read the last command (iceoryx2 drops
        // the unread samples of a publisher that is gone): wait for the plant's last
        // state or for the plant to leave, unless that last state has been seen.
        let t = self.cfg.timing;
        if end != DaemonEnd::PlantShutdown {
            let peer = self
                .io
                .state_in
                .wait_for_last(Duration::from_millis(t.peer_timeout_ms), |s| s.status & rtarm_protocol::state_status::SHUTDOWN != 0)?;
            if peer == rtarm_ipc::PeerEnd::Timeout {
                tracing::warn!(timeout_ms = t.peer_timeout_ms, "the plant neither acknowledged the shutdown command nor left");
            }
        }
        wait_for_recorders(&self.io.tel_out, TELEMETRY_LINGER);
        Ok(report)
    }

    /// The stop is recorded too (the state last seen, zero torque, the fault if
    /// any), flagged FINAL, so no telemetry is lost.
    fn record_stop(&mut self, end: DaemonEnd, final_state_seq: u64) {
        let (fault, detail, state_seq) = match end {
            DaemonEnd::Fault { fault, detail, state_seq } => (fault, detail, state_seq),
            _ => (fault_code::NONE, 0, final_state_seq),
        };
        let phi_hat = self.tick.controller().phi_hat();
        let last = *self.sup.last_state();
        let tel = self.builder.record(
            self.tel_seq,
            clock::now_ns(),
            &last,
            state_seq,
            fault,
            detail,
            telemetry_flags::FINAL,
            &phi_hat,
            &self.counters(),
        );
        let _ = self.io.tel_out.send(&tel);
        match (end, self.control_fault) {
            (_, Some(f)) => tracing::error!(state_seq, fault = %f, "control law fault; safe command sent"),
            (DaemonEnd::Fault { .. }, None) => tracing::error!(state_seq, fault, "fault; safe command sent"),
            _ => tracing::info!(state_seq, end = ?end, "stopping; safe command sent"),
        }
    }
}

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
