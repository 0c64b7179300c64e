//! The supervision of the plant's states, as a plain struct: which state may be
//! controlled from, which is a fault, when to hold, when to re-sync, when to stop.
//!
//! Pure: the loop ([`crate::runtime`]) waits, receives and sends; the supervisor
//! only decides. Time is passed in (it is used only to rate-limit log lines), so
//! every row of docs/protocol.md's fault table is unit-tested here without
//! processes.

use crate::config::PlantShutdownPolicy;
use rtarm_protocol::{fault_code, state_status, JointState, PROTOCOL_VERSION};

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
    /// the [`rtarm_control::ControlFault::code`] for a control-law fault (0 otherwise).
    Fault { fault: u32, detail: u32, state_seq: u64 },
}

/// What the loop does with a state (or with the lack of one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Run the control law on this state. `resync`: re-anchor the law first
    /// (after a hold, a new plant session or a gap in the sequence).
    Control { resync: bool },
    /// Answer `state_seq` with the safe command. With `record`, the event is
    /// recorded first (a `SAFE_COMMAND` telemetry message with that
    /// [`fault_code`], which also sends the safe command); `log`: a log line is
    /// due (at most one per second).
    Safe { state_seq: u64, record: Option<u32>, log: bool },
    /// The plant latched communication lost: answer `state_seq` with the reset
    /// command, after recording the fault when `record` is set.
    Reset { state_seq: u64, record: Option<u32>, log: bool },
    /// Nothing to send (the plant's shutdown, seen again while holding).
    Ignore,
    /// End the loop.
    Stop(DaemonEnd),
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

/// Minimum time between two fault log lines (telemetry has every fault).
const FAULT_LOG_INTERVAL_NS: u64 = 1_000_000_000;

/// Consecutive states with SAFE_TORQUE while controlling that make a fault
/// ([`fault_code::SAFE_TORQUE_STREAM`]): the plant is not applying what the law
/// believes it applies. More than the state buffer (8) a late controller can
/// find queued after a stall, and 25 ms at 1 kHz.
pub const SAFE_TORQUE_STREAM_STATES: u32 = 25;

/// States of one session after which the plant's period is measured from its
/// `t_s` ([`fault_code::RATE_MISMATCH`]).
pub const RATE_CHECK_STATES: u64 = 50;

/// Largest relative difference between the plant's measured period and the
/// controller's before it is [`fault_code::RATE_MISMATCH`].
pub const RATE_TOLERANCE: f64 = 0.05;

/// The supervisor's state: the plant session and sequence we are locked to,
/// hold, counters.
#[derive(Debug, Clone)]
pub struct Supervisor {
    instance_id: u32,
    on_plant_shutdown: PlantShutdownPolicy,
    /// (session, next sequence number) we are locked to; None until the first state.
    sync: Option<(u32, u64)>,
    expected_seq: u64,
    holding: bool,
    faults: u32,
    resyncs: u32,
    guard_reported: bool,
    last_state: JointState,
    next_fault_log_ns: u64,
    /// The controller's period, s.
    period_s: f64,
    /// (session, seq, t_s) the plant's period is measured from.
    rate_ref: Option<(u32, u64, f64)>,
    /// The plant's measured period when it did not match, s.
    rate_mismatch: Option<f64>,
    /// Consecutive controlled states carrying SAFE_TORQUE.
    safe_torque_run: u32,
}

impl Supervisor {
    /// A supervisor for `instance_id` at the controller's period `period_s` that
    /// has seen `first` arrive (not yet judged).
    pub fn new(instance_id: u32, on_plant_shutdown: PlantShutdownPolicy, period_s: f64, first: &JointState) -> Self {
        Supervisor {
            instance_id,
            on_plant_shutdown,
            sync: None,
            expected_seq: first.header.seq,
            holding: false,
            faults: 0,
            resyncs: 0,
            guard_reported: false,
            last_state: *first,
            next_fault_log_ns: 0,
            period_s,
            rate_ref: None,
            rate_mismatch: None,
            safe_torque_run: 0,
        }
    }

    /// Judges one state that arrived at `now_ns`.
    pub fn on_state(&mut self, state: &JointState, now_ns: u64) -> Verdict {
        let h = state.header;
        if h.protocol_version != PROTOCOL_VERSION || h.instance_id != self.instance_id {
            return self.fault(fault_code::BAD_HEADER, h.seq, true, now_ns);
        }
        if !state_is_plausible(state) {
            return self.fault(fault_code::BAD_VALUE, h.seq, true, now_ns);
        }
        if state.status & state_status::SHUTDOWN != 0 {
            self.last_state = *state;
            return match self.on_plant_shutdown {
                PlantShutdownPolicy::Stop => Verdict::Stop(DaemonEnd::PlantShutdown),
                // Hold the safe state until a plant (a new session) comes back; the
                // stop is recorded (fault 0, not counted) once.
                PlantShutdownPolicy::Hold if !self.holding => {
                    self.holding = true;
                    Verdict::Safe { state_seq: h.seq, record: Some(fault_code::NONE), log: false }
                }
                PlantShutdownPolicy::Hold => Verdict::Ignore,
            };
        }
        if state.status & state_status::PLANT_FAULT != 0 {
            self.last_state = *state;
            return Verdict::Stop(DaemonEnd::Fault { fault: fault_code::PLANT_FAULT, detail: 0, state_seq: h.seq });
        }
        if state.status & state_status::COMM_LOST != 0 {
            // The plant latched "communication lost": only our explicit reset clears it.
            let (record, log) = if self.holding {
                (None, false)
            } else {
                self.count_and_hold(true);
                (Some(fault_code::COMM_LOST), self.log_due(now_ns))
            };
            return Verdict::Reset { state_seq: h.seq, record, log };
        }
        let mut resync = match self.sync {
            // Repeated or reordered (older) state of the same session: never
            // controlled from; answered with the safe command, which the plant
            // discards as stale. Control goes on with the genuine sequence.
            Some((session, next)) if session == state.session && h.seq < next => {
                return self.fault(fault_code::BAD_SEQUENCE, h.seq, false, now_ns);
            }
            Some((session, next)) if session == state.session && h.seq == next => false,
            None => false,
            // A new session (the plant restarted) or a gap.
            Some(_) => true,
        };
        if self.holding {
            resync = true;
        }
        if resync {
            self.resyncs = self.resyncs.saturating_add(1);
            self.holding = false;
        }
        let first_of_sync = resync || self.sync.is_none();
        self.sync = Some((state.session, h.seq + 1));
        self.expected_seq = h.seq + 1;
        self.last_state = *state;
        if first_of_sync {
            self.safe_torque_run = 0;
            self.rate_ref = Some((state.session, h.seq, state.t_s));
        } else if let Some(end) = self.check_stream(state) {
            return Verdict::Stop(end);
        }
        Verdict::Control { resync }
    }

    /// The checks over consecutive controlled states of one session: the
    /// plant's period against ours, and a stream of SAFE_TORQUE answers.
    fn check_stream(&mut self, state: &JointState) -> Option<DaemonEnd> {
        let seq = state.header.seq;
        let fault = |fault| Some(DaemonEnd::Fault { fault, detail: 0, state_seq: seq });
        if state.status & state_status::SAFE_TORQUE != 0 {
            self.safe_torque_run += 1;
            if self.safe_torque_run >= SAFE_TORQUE_STREAM_STATES {
                return fault(fault_code::SAFE_TORQUE_STREAM);
            }
        } else {
            self.safe_torque_run = 0;
        }
        if let Some((session, seq0, t0)) = self.rate_ref {
            if session == state.session && seq >= seq0 + RATE_CHECK_STATES {
                self.rate_ref = None;
                let measured = (state.t_s - t0) / (seq - seq0) as f64;
                if !((measured - self.period_s).abs() <= RATE_TOLERANCE * self.period_s) {
                    self.rate_mismatch = Some(measured);
                    return fault(fault_code::RATE_MISMATCH);
                }
            }
        }
        None
    }

    /// The plant's period measured from its state times, when it differed from
    /// the controller's (the [`fault_code::RATE_MISMATCH`] stop), s.
    pub fn rate_mismatch(&self) -> Option<f64> {
        self.rate_mismatch
    }

    /// No new state within the peer timeout (stale plant): hold the safe state
    /// and keep waiting for the plant, or a new one.
    pub fn on_timeout(&mut self, now_ns: u64) -> Verdict {
        if self.holding {
            Verdict::Safe { state_seq: self.expected_seq, record: None, log: false }
        } else {
            self.fault(fault_code::PEER_TIMEOUT, self.last_state.header.seq, true, now_ns)
        }
    }

    /// A re-sync was refused and the arm is held: a fault, counted once (the
    /// hold is terminal).
    pub fn on_arm_hold(&mut self) {
        self.faults = self.faults.saturating_add(1);
    }

    /// The joint guard tripped: counted once per run (the trip is latched).
    /// Returns whether this is the first report.
    pub fn on_guard_trip(&mut self) -> bool {
        if self.guard_reported {
            return false;
        }
        self.guard_reported = true;
        self.faults = self.faults.saturating_add(1);
        true
    }

    fn fault(&mut self, code: u32, state_seq: u64, hold: bool, now_ns: u64) -> Verdict {
        self.count_and_hold(hold);
        Verdict::Safe { state_seq, record: Some(code), log: self.log_due(now_ns) }
    }

    fn count_and_hold(&mut self, hold: bool) {
        self.faults = self.faults.saturating_add(1);
        if hold {
            self.holding = true;
        }
    }

    /// A fault log line at most once a second (a flood of bad messages must not
    /// become a flood of log lines).
    fn log_due(&mut self, now_ns: u64) -> bool {
        if now_ns >= self.next_fault_log_ns {
            self.next_fault_log_ns = now_ns.saturating_add(FAULT_LOG_INTERVAL_NS);
            true
        } else {
            false
        }
    }

    /// Holding the safe state (no control until the next re-sync).
    pub fn holding(&self) -> bool {
        self.holding
    }

    /// Faults detected since start.
    pub fn faults(&self) -> u32 {
        self.faults
    }

    /// Re-synchronisations since start.
    pub fn resyncs(&self) -> u32 {
        self.resyncs
    }

    /// The sequence number of the state the next command should answer.
    pub fn expected_seq(&self) -> u64 {
        self.expected_seq
    }

    /// The last state accepted (controlled from, or the plant's shutdown/fault state).
    pub fn last_state(&self) -> &JointState {
        &self.last_state
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtarm_protocol::Header;

    const ID: u32 = 0xabcd;
    const S: u64 = 1_000_000_000;

    fn state(session: u32, seq: u64) -> JointState {
        JointState {
            header: Header::new(ID, seq, 0),
            t_s: seq as f64 * 1e-3,
            status: 0,
            session,
            theta: [0.1, 0.2, 0.3],
            theta_dot: [0.0; 3],
            x: [0.5, 0.5],
            x_dot: [0.0; 2],
        }
    }

    fn running(policy: PlantShutdownPolicy) -> Supervisor {
        let first = state(7, 0);
        let mut s = Supervisor::new(ID, policy, 1e-3, &first);
        assert_eq!(s.on_state(&first, 0), Verdict::Control { resync: false });
        assert_eq!(s.on_state(&state(7, 1), 0), Verdict::Control { resync: false });
        s
    }

    #[test]
    fn the_genuine_sequence_is_controlled_without_resync() {
        let s = running(PlantShutdownPolicy::Stop);
        assert_eq!((s.expected_seq(), s.faults(), s.resyncs(), s.holding()), (2, 0, 0, false));
    }

    #[test]
    fn a_stale_plant_holds_once_then_answers_safe_without_recording() {
        let mut s = running(PlantShutdownPolicy::Stop);
        assert_eq!(s.on_timeout(5 * S), Verdict::Safe { state_seq: 1, record: Some(fault_code::PEER_TIMEOUT), log: true });
        assert!(s.holding());
        assert_eq!(s.on_timeout(6 * S), Verdict::Safe { state_seq: 2, record: None, log: false });
        assert_eq!(s.faults(), 1);
        // The next valid state re-syncs.
        assert_eq!(s.on_state(&state(7, 900), 7 * S), Verdict::Control { resync: true });
        assert_eq!((s.holding(), s.resyncs(), s.expected_seq()), (false, 1, 901));
    }

    #[test]
    fn a_foreign_version_or_instance_is_a_bad_header_and_holds() {
        let mut s = running(PlantShutdownPolicy::Stop);
        let mut m = state(7, 2);
        m.header.protocol_version = PROTOCOL_VERSION + 1;
        assert_eq!(s.on_state(&m, S), Verdict::Safe { state_seq: 2, record: Some(fault_code::BAD_HEADER), log: true });
        assert!(s.holding());
        let mut m = state(7, 3);
        m.header.instance_id = ID + 1;
        // Counted, held, but the log line is rate-limited within the second.
        assert_eq!(s.on_state(&m, S + 1), Verdict::Safe { state_seq: 3, record: Some(fault_code::BAD_HEADER), log: false });
        assert_eq!(s.faults(), 2);
        // Log again after a second.
        assert_eq!(s.on_state(&m, 2 * S), Verdict::Safe { state_seq: 3, record: Some(fault_code::BAD_HEADER), log: true });
        assert_eq!(s.on_state(&state(7, 4), 2 * S), Verdict::Control { resync: true });
    }

    #[test]
    fn implausible_values_are_bad_values_and_hold() {
        let cases: [fn(&mut JointState); 6] = [
            |m| m.theta[1] = f64::NAN,
            |m| m.theta[0] = 100.5,
            |m| m.theta_dot[2] = -1000.5,
            |m| m.x[0] = f64::INFINITY,
            |m| m.x_dot[1] = 2000.0,
            |m| m.t_s = 2e9,
        ];
        for (k, edit) in cases.iter().enumerate() {
            let mut s = running(PlantShutdownPolicy::Stop);
            let mut m = state(7, 2);
            edit(&mut m);
            assert!(!state_is_plausible(&m), "case {k}");
            assert_eq!(s.on_state(&m, S), Verdict::Safe { state_seq: 2, record: Some(fault_code::BAD_VALUE), log: true }, "case {k}");
            assert!(s.holding(), "case {k}");
            // The bad state is not the last accepted one.
            assert_eq!(s.last_state().header.seq, 1, "case {k}");
        }
        let mut edge = state(7, 2);
        edge.theta = [100.0, -100.0, 0.0];
        edge.theta_dot = [1000.0, -1000.0, 0.0];
        assert!(state_is_plausible(&edge), "the bounds themselves are plausible");
    }

    #[test]
    fn replayed_or_reordered_states_are_answered_safe_without_hold() {
        let mut s = running(PlantShutdownPolicy::Stop);
        assert_eq!(s.on_state(&state(7, 2), 0), Verdict::Control { resync: false });
        for (k, old) in [2, 0, 1].into_iter().enumerate() {
            assert_eq!(s.on_state(&state(7, old), S * (k as u64 + 1)), Verdict::Safe {
                state_seq: old,
                record: Some(fault_code::BAD_SEQUENCE),
                log: true
            });
            assert!(!s.holding());
        }
        assert_eq!(s.faults(), 3);
        // Control goes on with the genuine sequence, no re-sync.
        assert_eq!(s.on_state(&state(7, 3), 5 * S), Verdict::Control { resync: false });
        assert_eq!(s.resyncs(), 0);
    }

    #[test]
    fn a_gap_or_a_new_session_resyncs_without_a_fault() {
        let mut s = running(PlantShutdownPolicy::Stop);
        assert_eq!(s.on_state(&state(7, 10), 0), Verdict::Control { resync: true });
        // A restarted plant: a new session, its sequence from 0 again.
        assert_eq!(s.on_state(&state(8, 0), 0), Verdict::Control { resync: true });
        assert_eq!(s.on_state(&state(8, 1), 0), Verdict::Control { resync: false });
        assert_eq!((s.faults(), s.resyncs(), s.expected_seq()), (0, 2, 2));
    }

    #[test]
    fn a_latched_plant_is_reset_and_held_until_it_unlatches() {
        let mut s = running(PlantShutdownPolicy::Stop);
        let mut m = state(7, 40);
        m.status = state_status::COMM_LOST | state_status::SAFE_TORQUE;
        assert_eq!(s.on_state(&m, S), Verdict::Reset { state_seq: 40, record: Some(fault_code::COMM_LOST), log: true });
        assert!(s.holding());
        m.header.seq = 41;
        assert_eq!(s.on_state(&m, S), Verdict::Reset { state_seq: 41, record: None, log: false });
        assert_eq!(s.faults(), 1);
        assert_eq!(s.on_state(&state(7, 42), S), Verdict::Control { resync: true });
    }

    #[test]
    fn a_plant_fault_stops_the_loop() {
        let mut s = running(PlantShutdownPolicy::Hold);
        let mut m = state(7, 2);
        m.status = state_status::PLANT_FAULT;
        assert_eq!(s.on_state(&m, 0), Verdict::Stop(DaemonEnd::Fault { fault: fault_code::PLANT_FAULT, detail: 0, state_seq: 2 }));
        assert_eq!(s.last_state().status, state_status::PLANT_FAULT);
    }

    #[test]
    fn the_plants_shutdown_stops_or_holds_as_configured() {
        let mut down = state(7, 2);
        down.status = state_status::SHUTDOWN;
        let mut s = running(PlantShutdownPolicy::Stop);
        assert_eq!(s.on_state(&down, 0), Verdict::Stop(DaemonEnd::PlantShutdown));

        let mut s = running(PlantShutdownPolicy::Hold);
        assert_eq!(s.on_state(&down, 0), Verdict::Safe { state_seq: 2, record: Some(fault_code::NONE), log: false });
        assert!(s.holding());
        assert_eq!(s.faults(), 0, "a clean shutdown is not a fault");
        assert_eq!(s.on_state(&down, 0), Verdict::Ignore);
        // A new plant: re-sync, the hold ends.
        assert_eq!(s.on_state(&state(9, 0), 0), Verdict::Control { resync: true });
        assert!(!s.holding());
    }

    #[test]
    fn a_stream_of_safe_torque_answers_stops_the_loop() {
        let mut s = running(PlantShutdownPolicy::Stop);
        let mut seq = 2;
        // Fewer in a row than the bound, then a normal state: no fault.
        for _ in 0..SAFE_TORQUE_STREAM_STATES - 1 {
            let mut m = state(7, seq);
            m.status = state_status::SAFE_TORQUE;
            assert_eq!(s.on_state(&m, 0), Verdict::Control { resync: false });
            seq += 1;
        }
        assert_eq!(s.on_state(&state(7, seq), 0), Verdict::Control { resync: false });
        seq += 1;
        for k in 0..SAFE_TORQUE_STREAM_STATES {
            let mut m = state(7, seq);
            m.status = state_status::SAFE_TORQUE;
            let v = s.on_state(&m, 0);
            if k + 1 < SAFE_TORQUE_STREAM_STATES {
                assert_eq!(v, Verdict::Control { resync: false });
            } else {
                assert_eq!(v, Verdict::Stop(DaemonEnd::Fault { fault: fault_code::SAFE_TORQUE_STREAM, detail: 0, state_seq: seq }));
            }
            seq += 1;
        }
    }

    #[test]
    fn a_plant_at_another_rate_is_a_rate_mismatch() {
        // A plant at 500 Hz (t_s advancing 2 ms per state) against a 1 kHz controller.
        let at = |seq: u64| JointState { t_s: seq as f64 * 2e-3, ..state(7, seq) };
        let mut s = Supervisor::new(ID, PlantShutdownPolicy::Stop, 1e-3, &at(0));
        for seq in 0..RATE_CHECK_STATES {
            assert_eq!(s.on_state(&at(seq), 0), Verdict::Control { resync: false }, "state {seq}");
        }
        let n = RATE_CHECK_STATES;
        assert_eq!(
            s.on_state(&at(n), 0),
            Verdict::Stop(DaemonEnd::Fault { fault: fault_code::RATE_MISMATCH, detail: 0, state_seq: n })
        );
        assert!((s.rate_mismatch().unwrap() - 2e-3).abs() < 1e-15);
        // 4 % off is within the tolerance; the check runs once per session.
        let at = |seq: u64| JointState { t_s: seq as f64 * 1.04e-3, ..state(7, seq) };
        let mut s = Supervisor::new(ID, PlantShutdownPolicy::Stop, 1e-3, &at(0));
        for seq in 0..3 * RATE_CHECK_STATES {
            assert_eq!(s.on_state(&at(seq), 0), Verdict::Control { resync: false }, "state {seq}");
        }
    }

    #[test]
    fn the_guard_trip_is_counted_once() {
        let mut s = running(PlantShutdownPolicy::Stop);
        assert!(s.on_guard_trip());
        assert!(!s.on_guard_trip());
        assert_eq!(s.faults(), 1);
    }
}
