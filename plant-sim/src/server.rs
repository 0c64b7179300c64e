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

/// Runs the lockstep server until `run.ticks`, the controller's shutdown
/// command, a signal, or an error.
pub fn serve(cfg: &PlantSimConfig) -> Result<ServeReport, ServeError> {
    let instance = cfg.ipc.validate().map_err(|e| ServeError::Ipc(rtarm_ipc::IpcError::Setup {
        what: "use the ipc config".into(),
        detail: e.to_string(),
    }))?;
    let id = instance.id();
    let period_ns = rtarm_ipc::period_ns(cfg.rate_hz);
    let period_s = cfg.period_s();
    let t = &cfg.timing;
    let margin_ns = t.spin_margin_us * 1000;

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
        margin_ns,
    )?;
    let mut plant = Plant::new(
        cfg.plant.geometry,
        &cfg.plant.links,
        cfg.plant.integrator,
        VecN::from(cfg.initial.theta_rad),
        VecN::from(cfg.initial.theta_dot_rad_s),
    )?;

    rtarm_ipc::rt::apply(&cfg.realtime).log("rtarm-plant-sim");
    // Services open: the plant serves (READY=1 under systemd, before any controller comes).
    rtarm_ipc::notify::ready();
    tracing::info!(instance = %instance, pacing = ?t.pacing, wake = ?t.wake, rate_hz = cfg.rate_hz, "waiting for a controller");
    if !state_out.wait_for_subscribers(1, Duration::from_millis(t.startup_timeout_ms)) {
        if shutdown::requested() {
            return Ok(ServeReport { end: ServeEnd::Signal, states: 0, stale_commands: 0 });
        }
        return Err(ServeError::NoController { service: instance.state_service(), timeout_ms: t.startup_timeout_ms });
    }

    let session = new_session();
    let publish = |seq: u64, status: u32, s: &PlantState| -> Result<u64, ServeError> {
        let mut m = joint_state(id, session, seq, status, s);
        let now = clock::now_ns();
        m.header.stamp_ns = now;
        state_out.send(&m)?;
        Ok(now)
    };

    let mut state = plant.state();
    let mut seq: u64 = 0;
    let mut stale: u64 = 0;
    let w = cfg.watchdog;
    let watchdog_ns = (w.deadline_ms * 1e6) as u64;
    let mut misses: u32 = 0;
    let mut latched = false;
    let mut counters = WatchdogCounters::default();
    // Status bits of the next state: what was applied over the period before it.
    let mut status: u32 = 0;
    let t0 = clock::now_ns();
    let mut published_ns = publish(seq, status, &state)?;
    let mut last_cmd_ns: Option<u64> = None;
    let mut next_report = t0 + 1_000_000_000;
    let mut window_ticks: u64 = 0;

    // Every way out of the loop names the end, the status bits of the plant's
    // last state, and whether the controller's last command has been seen.
    let (end, final_status, controller_done): (Result<ServeEnd, ServeError>, u32, bool) = loop {
        // Wait for the command that answers state `seq`. The first state waits
        // for the controller's start (the arm is at rest and nothing is applied);
        // every later one has the watchdog deadline.
        let deadline = if seq == 0 && last_cmd_ns.is_none() {
            published_ns + t.startup_timeout_ms * 1_000_000
        } else {
            published_ns + watchdog_ns
        };
        let expected = match t.pacing {
            Pacing::Fast => None,
            _ => last_cmd_ns.map(|c| c + period_ns),
        };
        // What to apply over the next period: the command's torque or the safe torque.
        let tau = match cmd_in.recv_until(deadline, expected)? {
            Received::Message(cmd) => {
                if cmd.header.protocol_version != PROTOCOL_VERSION || cmd.header.instance_id != id {
                    // Not our controller's: never obeyed.
                    counters.bad_header += 1;
                    continue;
                }
                if cmd.flags & command_flags::SHUTDOWN != 0 {
                    break (Ok(ServeEnd::ControllerShutdown), 0, true);
                }
                if cmd.state_seq != seq {
                    // An answer to an older state (it arrived after we moved on): not ours to apply.
                    stale += 1;
                    continue;
                }
                last_cmd_ns = Some(clock::now_ns());
                match cmd.mode {
                    command_mode::RESET => {
                        if latched {
                            tracing::info!(seq, "communication-lost latch cleared by the controller");
                        }
                        latched = false;
                        misses = 0;
                        status = 0;
                        safe_torque(&w, &state)
                    }
                    _ if latched => {
                        // Only an explicit reset clears the latch.
                        counters.ignored_while_latched += 1;
                        continue;
                    }
                    command_mode::CONTROL if valid_torque(&cmd.tau) => {
                        misses = 0;
                        status = 0;
                        VecN::from(cmd.tau)
                    }
                    command_mode::CONTROL => {
                        counters.bad_torque += 1;
                        misses = 0;
                        status = state_status::SAFE_TORQUE;
                        safe_torque(&w, &state)
                    }
                    _ => {
                        misses = 0;
                        status = 0;
                        safe_torque(&w, &state)
                    }
                }
            }
            Received::Timeout if seq == 0 && last_cmd_ns.is_none() => {
                break (
                    Err(ServeError::ControllerTimeout { seq, timeout_ms: t.startup_timeout_ms }),
                    state_status::COMM_LOST,
                    false,
                );
            }
            Received::Timeout => {
                // Watchdog: no command in time. Apply the safe torque for this
                // period and move on; latch after `latch-after-misses` in a row.
                misses = misses.saturating_add(1);
                counters.watchdog_misses += 1;
                if misses >= w.latch_after_misses && !latched {
                    latched = true;
                    counters.latches += 1;
                    tracing::warn!(seq, misses, "communication lost: safe torque latched until the controller resets");
                }
                status = state_status::SAFE_TORQUE | if latched { state_status::COMM_LOST } else { 0 };
                safe_torque(&w, &state)
            }
            Received::Shutdown => break (Ok(ServeEnd::Signal), 0, false),
        };

        if cfg.run.ticks.is_some_and(|n| seq + 1 >= n) {
            // The last state has been answered.
            break (Ok(ServeEnd::Completed), 0, false);
        }
        if t.pacing == Pacing::Plant {
            clock::wait_until_ns(t0 + (seq + 1) * period_ns, t.wake, margin_ns);
        }
        state = match plant.step(&tau, period_s) {
            Ok(s) => s,
            Err(fault) => break (Err(ServeError::Integration { seq, fault }), state_status::PLANT_FAULT, false),
        };
        seq += 1;
        published_ns = publish(seq, status, &state)?;
        rtarm_ipc::notify::heartbeat(); // a state is out (service-manager watchdog): a store
        window_ticks += 1;

        // Once a second, between ticks: one statistics line.
        if published_ns >= next_report {
            tracing::info!(
                ticks = seq,
                per_s = window_ticks,
                stale_commands = stale,
                watchdog_misses = counters.watchdog_misses,
                latched,
                bad_header = counters.bad_header,
                bad_torque = counters.bad_torque,
                "plant running"
            );
            window_ticks = 0;
            next_report += 1_000_000_000;
            if next_report < published_ns {
                next_report = published_ns + 1_000_000_000;
            }
        }
    };
    rtarm_ipc::notify::stopping();
    tracing::info!(?counters, "plant watchdog and validation counters");

    // The plant's last state (the last good one) says that it stops. Before the
    // plant exits, the controller must have read it: wait for a command that
    // answers it (a holding controller's safe command) or the controller's last
    // command, or for the controller to leave (docs/protocol.md, Shutdown).
    let last_seq = seq + 1;
    publish(last_seq, state_status::SHUTDOWN | final_status, &state)?;
    if !controller_done {
        let peer = cmd_in.wait_for_last(Duration::from_millis(t.peer_timeout_ms), |c| {
            c.flags & command_flags::SHUTDOWN != 0 || c.state_seq == last_seq
        })?;
        if peer == rtarm_ipc::PeerEnd::Timeout {
            tracing::warn!(timeout_ms = t.peer_timeout_ms, "the controller neither acknowledged the plant's shutdown nor left");
        }
    }
    let end = end?;
    Ok(ServeReport { end, states: seq + 2, stale_commands: stale })
}
