//! The rules, worded once: what PASS means for each check, with its bounds,
//! and the tolerances and probe sizes behind them.

use crate::session::type_name;
use crate::Ctx;
use rtarm_protocol::{state_status, JointState, TorqueCommand, PROTOCOL_VERSION};

/// Slack of the watchdog timing: max(5 ms, 50 % of the deadline).
pub fn slack_ms(deadline_ms: f64) -> f64 {
    (0.5 * deadline_ms).max(5.0)
}

/// Lower tolerance of the watchdog timing (a safe state may arrive this much
/// before the deadline, measured between our arrival times), ns.
pub(crate) const EARLY_TOLERANCE_NS: u64 = 1_000_000;
/// |t_s - seq T| allowed, s.
pub(crate) const T_S_TOLERANCE_S: f64 = 1e-6;
/// Torque of the torque-applied probe, N m.
pub(crate) const TORQUE_PROBE_NM: f64 = 1.0;
/// Smallest velocity change that counts, rad/s.
pub(crate) const TORQUE_EPS_RAD_S: f64 = 1e-6;
/// How long a driver may take to stop (last state and exit), ms.
pub(crate) const SHUTDOWN_LIMIT_MS: u64 = 2000;
/// Lockstep ticks of the second start before its SIGTERM.
pub(crate) const SIGTERM_WARMUP_TICKS: u64 = 10;
pub(crate) const KNOWN_STATUS: u32 =
    state_status::SAFE_TORQUE | state_status::COMM_LOST | state_status::PLANT_FAULT | state_status::SHUTDOWN;

pub(crate) fn rule_services(c: &Ctx) -> String {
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

pub(crate) fn rule_startup(c: &Ctx) -> String {
    format!(
        "state 0 arrives within startup-timeout-ms = {} after our subscriber connects, with seq 0, protocol_version {}, \
         instance_id = FNV-1a({:?}) = {:#010x}, session != 0, status 0, finite values, t_s = 0",
        c.startup_ns / 1_000_000,
        PROTOCOL_VERSION,
        c.instance.as_str(),
        c.id
    )
}

pub(crate) fn rule_fields(c: &Ctx) -> String {
    format!(
        "every state received: protocol_version {}, instance_id {:#010x}, session != 0, only known status bits (0x{:x}), \
         finite values, |t_s - seq x T| <= {} s (SHUTDOWN and PLANT_FAULT states repeat the last good state and are exempt \
         from the t_s rule)",
        PROTOCOL_VERSION, c.id, KNOWN_STATUS, T_S_TOLERANCE_S
    )
}

pub(crate) fn rule_sequence(c: &Ctx) -> String {
    format!(
        "over {} lockstep ticks (a CONTROL command per state, timer-paced at T, gentle torques |tau| <= 0.2 N m): no state \
         arrives before its command is sent, state k+1 follows command k (no gap, no repeat), the session stays constant, \
         stamp_ns strictly increases, and no state carries a status bit",
        c.ticks
    )
}

pub(crate) fn rule_latency(c: &Ctx) -> String {
    format!(
        "latency = our command's publication to the next state's arrival (our CLOCK_MONOTONIC), over every sequence tick: \
         p99 <= T = {} ms and max < the watchdog deadline {} ms",
        Ctx::ms(c.period_ns),
        c.deadline_ms()
    )
}

pub(crate) fn rule_torque(k: u64) -> String {
    format!(
        "per joint j, lockstep from the current state: {k} ticks of zero torque change theta_dot_j by d0, then {k} ticks of \
         +{TORQUE_PROBE_NM} N m on joint j alone by d+, then {k} of -{TORQUE_PROBE_NM} N m by d- (then {k} zero); PASS when \
         d+ > d0 + {TORQUE_EPS_RAD_S} and d- < d0 - {TORQUE_EPS_RAD_S} rad/s (the diagonal of M^-1 is positive: a joint \
         driven alone accelerates in the commanded direction; a weak sanity check of the torque's sign and joint order, not \
         of the dynamics)"
    )
}

pub(crate) fn stale_wait_ns(c: &Ctx) -> u64 {
    ((c.deadline_ns as f64 * 0.4) as u64).clamp(1_000_000, 50_000_000)
}

pub(crate) fn rule_stale(c: &Ctx) -> String {
    format!(
        "commands answering older states (state_seq = k-1 and 0 while state k is current) are discarded: no state is \
         published within {} ms (0.4 x deadline, 1-50 ms), and the command for state k then yields state k+1 without \
         SAFE_TORQUE",
        Ctx::ms(stale_wait_ns(c))
    )
}

pub(crate) fn rule_bad(c: &Ctx) -> String {
    format!(
        "a CONTROL command with tau = NaN, +inf, or {} N m (> 1e4) is answered, before the watchdog deadline {} ms, by \
         state k+1 with SAFE_TORQUE and without COMM_LOST; the next good command yields a state with status 0",
        2.0 * rtarm_plant_sim::server::MAX_COMMAND_TORQUE_NM,
        c.deadline_ms()
    )
}

pub(crate) fn rule_watchdog(c: &Ctx) -> String {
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

pub(crate) fn rule_latch(c: &Ctx) -> String {
    format!(
        "with commands withheld, the state after exactly latch-after-misses = {} misses in a row is the first with \
         COMM_LOST (together with SAFE_TORQUE); we withhold at most {} periods",
        c.latch_after,
        c.latch_after + 3
    )
}

pub(crate) fn rule_latch_holds(c: &Ctx) -> String {
    format!(
        "while latched, a CONTROL command answering the current state does not clear the latch: the next state (within {} ms) \
         still carries COMM_LOST",
        Ctx::ms(c.withheld_limit_ns())
    )
}

pub(crate) fn rule_reset(c: &Ctx) -> String {
    format!(
        "while latched, a RESET command answering the current state is answered before the deadline {} ms by state k+1 \
         without COMM_LOST; a CONTROL command after it yields a state with status 0",
        c.deadline_ms()
    )
}

pub(crate) fn rule_shutdown_command() -> String {
    format!(
        "a SAFE command with the SHUTDOWN flag answering state k: the driver publishes a state with the SHUTDOWN bit and \
         exits with status 0, both within {SHUTDOWN_LIMIT_MS} ms of the command"
    )
}

pub(crate) fn rule_sigterm() -> String {
    format!(
        "a second start of the driver, {SIGTERM_WARMUP_TICKS} lockstep ticks, then SIGTERM to the driver (every process of its \
         group but a waiting `sh -c` wrapper): it publishes a state with the SHUTDOWN bit (we answer it with our SAFE+SHUTDOWN last command) and exits with status 0, both \
         within {SHUTDOWN_LIMIT_MS} ms of the signal"
    )
}

pub(crate) fn rule_residue(c: &Ctx) -> String {
    format!(
        "after each clean stop of the driver (and our node dropped) the domain has no node left, alive or dead (a dead node \
         is a driver that did not release its iceoryx2 resources); after rtarm_ipc::cleanup_domain no file with the prefix \
         {:?} is left in /dev/shm or under the root",
        c.ipc.iceoryx2_prefix.as_deref().unwrap_or("")
    )
}

/// Ticks of each segment of the torque probe: 20 ms, at least 10.
pub(crate) fn torque_ticks(c: &Ctx) -> u64 {
    ((0.02 / c.period_s).round() as u64).max(10)
}
