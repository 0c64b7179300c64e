//! The lockstep server: `rtarm-plant-sim`'s loop. State k out, torque k in,
//! integrate one period, state k + 1 out.
//!
//! Pacing (see `docs/protocol.md`): with `timer` and `fast` the plant answers each
//! command at once; with `plant` it is the clock and publishes state k + 1 at
//! its own absolute deadline t0 + (k + 1) T.

use crate::config::PlantSimConfig;
use crate::{Plant, PlantState};
use rtarm_ipc::{clock, shutdown, Inbox, Outbox, Pacing, PubSubSettings, Received};
use rtarm_model::VecN;
use rtarm_protocol::{command_flags, command_mode, state_status, Header, JointState, TorqueCommand, PROTOCOL_VERSION};
use std::time::Duration;

/// How the server stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServeEnd {
    /// `run.ticks` states were published and answered.
    Completed,
    /// The controller sent its shutdown command.
    ControllerShutdown,
    /// The controller sent its shutdown command flagged FAULT: its run ended in
    /// a fault, a hold or a joint-guard trip (exit 2, like the controller's).
    ControllerFault,
    /// SIGINT/SIGTERM.
    Signal,
}

/// Summary of a serve run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServeReport {
    pub end: ServeEnd,
    /// States published (the last, SHUTDOWN-flagged state included).
    pub states: u64,
    /// Commands that answered an older state (discarded).
    pub stale_commands: u64,
}

/// Errors that end the server with a non-zero exit.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Ipc(#[from] rtarm_ipc::IpcError),
    #[error("plant: {0}")]
    Plant(#[from] crate::PlantError),
    #[error("no controller subscribed to {service} within {timeout_ms} ms")]
    NoController { service: String, timeout_ms: u64 },
    #[error("no command for state {seq} within {timeout_ms} ms: controller lost")]
    ControllerTimeout { seq: u64, timeout_ms: u64 },
    #[error("command for state {seq} has protocol version {got} (ours is {PROTOCOL_VERSION}) or instance id {instance:#010x} (ours is {ours:#010x})")]
    BadHeader { seq: u64, got: u32, instance: u32, ours: u32 },
    #[error("integration fault after state {seq}: {fault}")]
    Integration { seq: u64, fault: crate::PlantFault },
}

/// What the watchdog and the command validation saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WatchdogCounters {
    /// Periods with no command in time (safe torque applied).
    pub watchdog_misses: u64,
    /// Times the communication-lost latch was set.
    pub latches: u64,
    /// Commands with a foreign protocol version or instance (ignored).
    pub bad_header: u64,
    /// Commands with a non-finite or out-of-range torque (safe torque applied).
    pub bad_torque: u64,
    /// Control commands ignored because the latch was set.
    pub ignored_while_latched: u64,
}

/// Largest torque magnitude a command may carry, N m; anything beyond is a bad command.
pub const MAX_COMMAND_TORQUE_NM: f64 = 1e4;

fn valid_torque(tau: &[f64; rtarm_protocol::N_JOINTS]) -> bool {
    tau.iter().all(|v| v.is_finite() && v.abs() <= MAX_COMMAND_TORQUE_NM)
}

/// The configured safe torque at the current state: zero, or viscous braking -K_d theta_dot.
fn safe_torque(w: &crate::config::WatchdogConfig, s: &PlantState) -> VecN {
    match w.safe_torque {
        crate::config::SafeTorque::Zero => VecN::zeros(),
        crate::config::SafeTorque::Braking => -VecN::from(w.braking_kd_nms).component_mul(&s.theta_dot),
    }
}

/// A session number for this start of the plant: nonzero, and different from
/// the previous start's with overwhelming probability.
fn new_session() -> u32 {
    let x = clock::now_ns() ^ (u64::from(std::process::id()) << 32);
    // SplitMix64 finaliser.
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) as u32).max(1)
}

fn joint_state(instance_id: u32, session: u32, seq: u64, status: u32, s: &PlantState) -> JointState {
    let mut m = JointState {
        header: Header::new(instance_id, seq, 0),
        t_s: s.t_s,
        status,
        session,
        theta: [0.0; rtarm_protocol::N_JOINTS],
        theta_dot: [0.0; rtarm_protocol::N_JOINTS],
        x: [0.0; rtarm_protocol::N_TASK],
        x_dot: [0.0; rtarm_protocol::N_TASK],
    };
    m.theta.copy_from_slice(s.theta.as_slice());
    m.theta_dot.copy_from_slice(s.theta_dot.as_slice());
    m.x.copy_from_slice(s.x.as_slice());
    m.x_dot.copy_from_slice(s.x_dot.as_slice());
    m
}

/// What the plant does with one command (docs/protocol.md, the plant's
/// per-command decision table).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decision {
    /// A foreign protocol version or instance: never obeyed, counted.
    BadHeader,
    /// The controller's last command; `fault`: flagged FAULT.
    Shutdown { fault: bool },
    /// An answer to an older state (it arrived after the plant moved on).
    Stale,
    /// A control command while communication-lost is latched: ignored, counted.
    IgnoredWhileLatched,
    /// Apply this torque over the next period (`None`: the configured safe torque).
    Apply { tau: Option<[f64; rtarm_protocol::N_JOINTS]> },
}

/// The plant's watchdog and command validation: the miss count, the
/// communication-lost latch, the status bits of the next state, the counters.
/// Pure: the loop passes in what arrived (or that nothing did).
#[derive(Debug, Clone, Copy)]
pub struct Watchdog {
    latch_after_misses: u32,
    misses: u32,
    latched: bool,
    /// Status bits of the next state: what was applied over the period before it.
    status: u32,
    pub counters: WatchdogCounters,
}

impl Watchdog {
    pub fn new(cfg: &crate::config::WatchdogConfig) -> Self {
        Watchdog { latch_after_misses: cfg.latch_after_misses, misses: 0, latched: false, status: 0, counters: WatchdogCounters::default() }
    }

    /// Decides on a command received while state `seq` is current.
    pub fn on_command(&mut self, cmd: &TorqueCommand, seq: u64, instance_id: u32) -> Decision {
        if cmd.header.protocol_version != PROTOCOL_VERSION || cmd.header.instance_id != instance_id {
            self.counters.bad_header += 1;
            return Decision::BadHeader;
        }
        if cmd.flags & command_flags::SHUTDOWN != 0 {
            return Decision::Shutdown { fault: cmd.flags & command_flags::FAULT != 0 };
        }
        if cmd.state_seq != seq {
            return Decision::Stale;
        }
        match cmd.mode {
            command_mode::RESET => {
                if self.latched {
                    tracing::info!(seq, "communication-lost latch cleared by the controller");
                }
                self.latched = false;
                self.answered(0, None)
            }
            // Only an explicit reset clears the latch.
            _ if self.latched => {
                self.counters.ignored_while_latched += 1;
                Decision::IgnoredWhileLatched
            }
            command_mode::CONTROL if valid_torque(&cmd.tau) => self.answered(0, Some(cmd.tau)),
            command_mode::CONTROL => {
                self.counters.bad_torque += 1;
                self.answered(state_status::SAFE_TORQUE, None)
            }
            // SAFE (and any other mode): the safe torque, as commanded.
            _ => self.answered(0, None),
        }
    }

    fn answered(&mut self, status: u32, tau: Option<[f64; rtarm_protocol::N_JOINTS]>) -> Decision {
        self.misses = 0;
        self.status = status;
        Decision::Apply { tau }
    }

    /// No command in time: the safe torque for this period; latch after
    /// `latch-after-misses` misses in a row. Returns whether this miss latched.
    pub fn on_miss(&mut self) -> bool {
        self.misses = self.misses.saturating_add(1);
        self.counters.watchdog_misses += 1;
        let latches = self.misses >= self.latch_after_misses && !self.latched;
        if latches {
            self.latched = true;
            self.counters.latches += 1;
        }
        self.status = state_status::SAFE_TORQUE | if self.latched { state_status::COMM_LOST } else { 0 };
        latches
    }

    /// Status bits of the next state.
    pub fn status(&self) -> u32 {
        self.status
    }

    pub fn latched(&self) -> bool {
        self.latched
    }

    pub fn misses(&self) -> u32 {
        self.misses
    }
}

/// The server's ports.
struct Io {
    state_out: Outbox<JointState>,
    cmd_in: Inbox<TorqueCommand>,
    /// Declared last: dropped after the ports.
    _node: rtarm_ipc::Node,
}

/// Runs the lockstep server until `run.ticks`, the controller's shutdown
/// command, a signal, or an error.
pub fn serve(cfg: &PlantSimConfig) -> Result<ServeReport, ServeError> {
    let instance = cfg.ipc.validate().map_err(|e| ServeError::Ipc(rtarm_ipc::IpcError::Setup {
        what: "use the ipc config".into(),
        detail: e.to_string(),
    }))?;
    let t = &cfg.timing;
    let node = rtarm_ipc::open_node(&cfg.ipc, "rtarm-plant-sim")?;
    let state_out = Outbox::<JointState>::open(
        &node,
        &instance.state_service(),
        Some(&instance.state_event()),
        PubSubSettings::LOCKSTEP,
        iceoryx2::prelude::BackpressureStrategy::DiscardData,
    )?;
    let cmd_in = Inbox::<TorqueCommand>::open(
        &node,
        &instance.command_service(),
        Some(&instance.command_event()),
        PubSubSettings::LOCKSTEP,
        t.wake,
        t.spin_margin_us * 1000,
    )?;
    let io = Io { state_out, cmd_in, _node: node };
    let plant = Plant::from_config(&cfg.plant, &cfg.initial)?;

    rtarm_ipc::rt::apply(&cfg.realtime).log("rtarm-plant-sim");
    // Services open: the plant serves (READY=1 under systemd, before any controller comes).
    rtarm_ipc::notify::ready();
    tracing::info!(instance = %instance, pacing = ?t.pacing, wake = ?t.wake, rate_hz = cfg.rate_hz, "waiting for a controller");
    // A controller is there once it subscribes to the states *and* publishes
    // commands: a monitor that only reads the states must not start the run (the
    // first state would then wait for a first command that may come too late).
    let until = clock::now_ns() + t.startup_timeout_ms * 1_000_000;
    let mut controller = false;
    while !shutdown::requested() && clock::now_ns() < until {
        if io.state_out.subscribers() >= 1 && io.cmd_in.publishers() >= 1 {
            controller = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    if !controller {
        if shutdown::requested() {
            return Ok(ServeReport { end: ServeEnd::Signal, states: 0, stale_commands: 0 });
        }
        return Err(ServeError::NoController { service: instance.state_service(), timeout_ms: t.startup_timeout_ms });
    }
    let t0 = clock::now_ns();
    let mut server = Server {
        cfg,
        instance_id: instance.id(),
        session: new_session(),
        period_ns: rtarm_ipc::period_ns(cfg.rate_hz),
        io,
        state: plant.state(),
        plant,
        watchdog: Watchdog::new(&cfg.watchdog),
        seq: 0,
        stale: 0,
        t0,
        published_ns: 0,
        last_cmd_ns: None,
        next_report: t0 + 1_000_000_000,
        window_ticks: 0,
    };
    server.published_ns = server.publish(0, 0)?;
    let (end, final_status, controller_done) = server.run_loop()?;
    server.finish(end, final_status, controller_done)
}

/// The loop's state between periods.
struct Server<'a> {
    cfg: &'a PlantSimConfig,
    instance_id: u32,
    session: u32,
    period_ns: u64,
    io: Io,
    plant: Plant,
    state: PlantState,
    watchdog: Watchdog,
    seq: u64,
    stale: u64,
    t0: u64,
    published_ns: u64,
    last_cmd_ns: Option<u64>,
    next_report: u64,
    window_ticks: u64,
}

/// How the loop ended: the end, the status bits of the plant's last state, and
/// whether the controller's last command has been seen.
type LoopEnd = (Result<ServeEnd, ServeError>, u32, bool);

impl Server<'_> {
    fn publish(&self, seq: u64, status: u32) -> Result<u64, ServeError> {
        let mut m = joint_state(self.instance_id, self.session, seq, status, &self.state);
        let now = clock::now_ns();
        m.header.stamp_ns = now;
        self.io.state_out.send(&m)?;
        Ok(now)
    }

    fn run_loop(&mut self) -> Result<LoopEnd, ServeError> {
        let t = &self.cfg.timing;
        loop {
            // What to apply over the next period: the command's torque or the safe torque.
            let tau = match self.wait_command()? {
                Ok(tau) => tau,
                Err(end) => return Ok(end),
            };
            if self.cfg.run.ticks.is_some_and(|n| self.seq + 1 >= n) {
                // The last state has been answered.
                return Ok((Ok(ServeEnd::Completed), 0, false));
            }
            if t.pacing == Pacing::Plant {
                clock::wait_until_ns(self.t0 + (self.seq + 1) * self.period_ns, t.wake, t.spin_margin_us * 1000);
            }
            self.state = match self.plant.step(&tau, self.cfg.period_s()) {
                Ok(s) => s,
                Err(fault) => return Ok((Err(ServeError::Integration { seq: self.seq, fault }), state_status::PLANT_FAULT, false)),
            };
            self.seq += 1;
            self.published_ns = self.publish(self.seq, self.watchdog.status())?;
            rtarm_ipc::notify::heartbeat(); // a state is out (service-manager watchdog): a store
            self.window_ticks += 1;
            self.report_once_a_second();
        }
    }

    /// Waits for the command that answers state `seq`. The first state waits for
    /// the controller's start (the arm is at rest and nothing is applied); every
    /// later one has the watchdog deadline. Returns the torque for the next
    /// period, or the end of the loop.
    fn wait_command(&mut self) -> Result<Result<VecN, LoopEnd>, ServeError> {
        let t = &self.cfg.timing;
        loop {
            let first = self.seq == 0 && self.last_cmd_ns.is_none();
            let deadline = if first {
                self.published_ns + t.startup_timeout_ms * 1_000_000
            } else {
                self.published_ns + (self.cfg.watchdog.deadline_ms * 1e6) as u64
            };
            let expected = match t.pacing {
                Pacing::Fast => None,
                _ => self.last_cmd_ns.map(|c| c + self.period_ns),
            };
            match self.io.cmd_in.recv_until(deadline, expected)? {
                Received::Message(cmd) => match self.watchdog.on_command(&cmd, self.seq, self.instance_id) {
                    Decision::BadHeader => {}
                    Decision::Shutdown { fault } => {
                        let end = if fault { ServeEnd::ControllerFault } else { ServeEnd::ControllerShutdown };
                        return Ok(Err((Ok(end), 0, true)));
                    }
                    Decision::Stale => self.stale += 1,
                    Decision::IgnoredWhileLatched => self.last_cmd_ns = Some(clock::now_ns()),
                    Decision::Apply { tau } => {
                        self.last_cmd_ns = Some(clock::now_ns());
                        return Ok(Ok(tau.map_or_else(|| safe_torque(&self.cfg.watchdog, &self.state), VecN::from)));
                    }
                },
                Received::Timeout if first => {
                    let e = ServeError::ControllerTimeout { seq: self.seq, timeout_ms: t.startup_timeout_ms };
                    return Ok(Err((Err(e), state_status::COMM_LOST, false)));
                }
                Received::Timeout => {
                    // Watchdog: no command in time. The safe torque for this period.
                    if self.watchdog.on_miss() {
                        tracing::warn!(seq = self.seq, misses = self.watchdog.misses(),
                            "communication lost: safe torque latched until the controller resets");
                    }
                    return Ok(Ok(safe_torque(&self.cfg.watchdog, &self.state)));
                }
                Received::Shutdown => return Ok(Err((Ok(ServeEnd::Signal), 0, false))),
            }
        }
    }

    /// Once a second, between periods: one statistics line.
    fn report_once_a_second(&mut self) {
        if self.published_ns < self.next_report {
            return;
        }
        let c = &self.watchdog.counters;
        tracing::info!(
            ticks = self.seq,
            per_s = self.window_ticks,
            stale_commands = self.stale,
            watchdog_misses = c.watchdog_misses,
            latched = self.watchdog.latched(),
            bad_header = c.bad_header,
            bad_torque = c.bad_torque,
            "plant running"
        );
        self.window_ticks = 0;
        self.next_report += 1_000_000_000;
        if self.next_report < self.published_ns {
            self.next_report = self.published_ns + 1_000_000_000;
        }
    }

    /// The plant's last state (the last good one) says that it stops. Before the
    /// plant exits, the controller must have read it: wait for a command that
    /// answers it (a holding controller's safe command) or the controller's last
    /// command, or for the controller to leave (docs/protocol.md, Shutdown).
    fn finish(self, end: Result<ServeEnd, ServeError>, final_status: u32, controller_done: bool) -> Result<ServeReport, ServeError> {
        rtarm_ipc::notify::stopping();
        tracing::info!(counters = ?self.watchdog.counters, "plant watchdog and validation counters");
        let last_seq = self.seq + 1;
        self.publish(last_seq, state_status::SHUTDOWN | final_status)?;
        let mut end = end;
        if !controller_done {
            let t = &self.cfg.timing;
            // The controller's last command may say that its run failed (FAULT).
            let failed = std::cell::Cell::new(false);
            let peer = self.io.cmd_in.wait_for_last(Duration::from_millis(t.peer_timeout_ms), |c| {
                let shutdown = c.flags & command_flags::SHUTDOWN != 0;
                failed.set(shutdown && c.flags & command_flags::FAULT != 0);
                shutdown || c.state_seq == last_seq
            })?;
            if peer == rtarm_ipc::PeerEnd::Timeout {
                tracing::warn!(timeout_ms = t.peer_timeout_ms, "the controller neither acknowledged the plant's shutdown nor left");
            }
            if failed.get() && matches!(end, Ok(ServeEnd::Completed)) {
                end = Ok(ServeEnd::ControllerFault);
            }
        }
        let end = end?;
        Ok(ServeReport { end, states: self.seq + 2, stale_commands: self.stale })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ID: u32 = 0x1234;

    fn cmd(seq: u64, mode: u32, tau: [f64; 3]) -> TorqueCommand {
        TorqueCommand { header: Header::new(ID, seq, 0), state_seq: seq, mode, flags: 0, tau }
    }

    fn watchdog(latch: u32) -> Watchdog {
        Watchdog::new(&crate::config::WatchdogConfig { latch_after_misses: latch, ..Default::default() })
    }

    #[test]
    fn a_valid_control_command_is_applied_and_clears_the_miss_count() {
        let mut w = watchdog(3);
        w.on_miss();
        assert_eq!(w.on_command(&cmd(5, command_mode::CONTROL, [1.0, -2.0, 3.0]), 5, ID), Decision::Apply { tau: Some([1.0, -2.0, 3.0]) });
        assert_eq!((w.misses(), w.status()), (0, 0));
    }

    #[test]
    fn foreign_stale_and_shutdown_commands_are_not_obeyed() {
        let mut w = watchdog(3);
        let mut c = cmd(5, command_mode::CONTROL, [1.0; 3]);
        c.header.protocol_version += 1;
        assert_eq!(w.on_command(&c, 5, ID), Decision::BadHeader);
        assert_eq!(w.on_command(&cmd(5, command_mode::CONTROL, [1.0; 3]), 5, ID + 1), Decision::BadHeader);
        assert_eq!(w.counters.bad_header, 2);
        assert_eq!(w.on_command(&cmd(4, command_mode::CONTROL, [1.0; 3]), 5, ID), Decision::Stale);
        let mut last = cmd(9, command_mode::SAFE, [0.0; 3]);
        last.flags = command_flags::SHUTDOWN;
        assert_eq!(w.on_command(&last, 5, ID), Decision::Shutdown { fault: false }, "the last command counts whatever state it answers");
        last.flags = command_flags::SHUTDOWN | command_flags::FAULT;
        assert_eq!(w.on_command(&last, 5, ID), Decision::Shutdown { fault: true }, "a failed controller run fails the plant's");
    }

    #[test]
    fn an_implausible_torque_gets_the_safe_torque_and_the_safe_torque_bit() {
        for tau in [[f64::NAN, 0.0, 0.0], [0.0, 1e4 + 1.0, 0.0], [0.0, 0.0, f64::NEG_INFINITY]] {
            let mut w = watchdog(3);
            assert_eq!(w.on_command(&cmd(1, command_mode::CONTROL, tau), 1, ID), Decision::Apply { tau: None });
            assert_eq!(w.status(), state_status::SAFE_TORQUE);
            assert_eq!(w.counters.bad_torque, 1);
        }
        let mut w = watchdog(3);
        assert_eq!(w.on_command(&cmd(1, command_mode::CONTROL, [1e4, -1e4, 0.0]), 1, ID), Decision::Apply { tau: Some([1e4, -1e4, 0.0]) });
    }

    #[test]
    fn misses_latch_comm_lost_which_only_a_reset_clears() {
        let mut w = watchdog(3);
        assert!(!w.on_miss());
        assert!(!w.on_miss());
        assert_eq!(w.status(), state_status::SAFE_TORQUE);
        assert!(w.on_miss(), "the third miss in a row latches");
        assert_eq!(w.status(), state_status::SAFE_TORQUE | state_status::COMM_LOST);
        assert!(!w.on_miss(), "latched once");
        assert_eq!(w.counters.latches, 1);
        assert_eq!(w.on_command(&cmd(7, command_mode::CONTROL, [1.0; 3]), 7, ID), Decision::IgnoredWhileLatched);
        assert_eq!(w.on_command(&cmd(7, command_mode::SAFE, [0.0; 3]), 7, ID), Decision::IgnoredWhileLatched);
        assert_eq!(w.counters.ignored_while_latched, 2);
        assert_eq!(w.on_command(&cmd(7, command_mode::RESET, [0.0; 3]), 7, ID), Decision::Apply { tau: None });
        assert!(!w.latched());
        assert_eq!((w.misses(), w.status()), (0, 0));
        assert_eq!(w.on_command(&cmd(8, command_mode::CONTROL, [1.0; 3]), 8, ID), Decision::Apply { tau: Some([1.0; 3]) });
    }

    #[test]
    fn a_safe_command_applies_the_safe_torque_without_the_bit() {
        let mut w = watchdog(3);
        assert_eq!(w.on_command(&cmd(2, command_mode::SAFE, [5.0; 3]), 2, ID), Decision::Apply { tau: None });
        assert_eq!(w.status(), 0);
    }
}
