//! The three messages of the contract.

use crate::{N_JOINTS, N_PARAMS, N_TASK};
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// Common first field of every message.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rtarm::Header")]
pub struct Header {
    /// [`crate::PROTOCOL_VERSION`] of the sender.
    pub protocol_version: u32,
    /// [`crate::instance_id`] of the sender's instance prefix: a message that
    /// reaches another robot's services is detected, not obeyed.
    pub instance_id: u32,
    /// Sequence number: for JointState, Telemetry and ParamResponse the
    /// message number on its service, starting at 0 and incremented by
    /// exactly one per message; for TorqueCommand the controller's tick count
    /// (safe, reset and final commands may repeat it: a plant matches commands
    /// by `state_seq` and does not check this); for ParamRequest the client's
    /// request number.
    pub seq: u64,
    /// The sender's `CLOCK_MONOTONIC` at publication, in nanoseconds.
    pub stamp_ns: u64,
}

impl Header {
    pub fn new(instance_id: u32, seq: u64, stamp_ns: u64) -> Self {
        Self { protocol_version: crate::PROTOCOL_VERSION, instance_id, seq, stamp_ns }
    }
}

/// Bits of [`JointState::status`].
pub mod state_status {
    /// The plant is applying its safe torque because the command for the previous
    /// state did not arrive in time (watchdog).
    pub const SAFE_TORQUE: u32 = 1 << 0;
    /// Communication-lost fault latched; only a controller reset clears it.
    pub const COMM_LOST: u32 = 1 << 1;
    /// The integrator (or the hardware) reported a fault; the state is the last good one.
    pub const PLANT_FAULT: u32 = 1 << 2;
    /// The plant is shutting down: this is its last state, it will not wait for a command.
    pub const SHUTDOWN: u32 = 1 << 3;
}

/// Joint and task-space state, published by the plant once per period.
///
/// In lockstep, state `seq = k` is answered by exactly one [`TorqueCommand`] with
/// `state_seq = k`; the plant then integrates (or the hardware runs) one period
/// with that torque and publishes state `k + 1`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rtarm::JointState")]
pub struct JointState {
    pub header: Header,
    /// Plant time of this state, seconds (simulated time for the simulator).
    pub t_s: f64,
    /// [`state_status`] bits.
    pub status: u32,
    /// Random number chosen when the plant (or driver) starts: a new value means
    /// the plant restarted and its sequence numbers start again.
    pub session: u32,
    /// Joint angles, rad.
    pub theta: [f64; N_JOINTS],
    /// Joint velocities, rad/s.
    pub theta_dot: [f64; N_JOINTS],
    /// Task-space (end-effector) position, m.
    pub x: [f64; N_TASK],
    /// Task-space velocity, m/s.
    pub x_dot: [f64; N_TASK],
}

/// Values of [`TorqueCommand::mode`].
pub mod command_mode {
    /// Normal control: apply `tau`.
    pub const CONTROL: u32 = 1;
    /// The controller commands the safe state (its `tau` is zero); sent on a
    /// controller fault and as the last command before the controller stops.
    pub const SAFE: u32 = 2;
    /// Clears the plant's communication-lost latch; the plant applies its safe
    /// torque for this period and accepts control commands again.
    pub const RESET: u32 = 3;
}

/// Bits of [`TorqueCommand::flags`].
pub mod command_flags {
    /// This is the controller's last command: it is shutting down.
    pub const SHUTDOWN: u32 = 1 << 0;
    /// With SHUTDOWN: the controller stops because of a fault, a hold or a
    /// joint-guard trip (the plant's run ends in a fault too, exit 2).
    pub const FAULT: u32 = 1 << 1;
}

/// Joint torque command, published by the controller in answer to one state.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rtarm::TorqueCommand")]
pub struct TorqueCommand {
    pub header: Header,
    /// `header.seq` of the [`JointState`] this command answers.
    pub state_seq: u64,
    /// [`command_mode`] value.
    pub mode: u32,
    /// [`command_flags`] bits.
    pub flags: u32,
    /// Joint torques, N m.
    pub tau: [f64; N_JOINTS],
}

/// Bits of [`Telemetry::flags`].
pub mod telemetry_flags {
    /// The Remark 4 projection changed this tick's least-squares step.
    pub const PROJECTION_ACTIVE: u32 = 1 << 0;
    /// This tick's deadline was missed (timer pacing).
    pub const DEADLINE_MISSED: u32 = 1 << 1;
    /// This message records the controller's safe stop, not a control tick: the
    /// command sent was the safe command (see `fault`; 0 for a stop by signal or
    /// by the plant's shutdown).
    pub const SAFE_COMMAND: u32 = 1 << 2;
    /// The controller's last telemetry message. A recorder that has read it
    /// disconnects; the controller waits for that (bounded) before it exits,
    /// because iceoryx2 drops the unread samples of a publisher that is gone.
    pub const FINAL: u32 = 1 << 3;
    /// The controller holds the safe state, waiting for a plant it can sync to.
    pub const HOLDING: u32 = 1 << 4;
    /// First tick after a re-synchronisation (after a hold or a plant restart).
    pub const RESYNC: u32 = 1 << 5;
}

/// Declares [`Fault`] and the constants of [`fault_code`] from one list, so that a fault is
/// added in exactly one place (the `faults!` call below). Per fault: the variant and its code,
/// the constant's name, [`Fault::name`], [`Fault::description`] and, but for `None`,
/// [`Fault::doc`] (also the rustdoc of the variant and the constant, and the constant's
/// comment in the C header).
macro_rules! faults {
    ($(
        $variant:ident = $code:literal {
            constant: $constant:ident,
            name: $name:literal,
            description: $description:literal
            $(, doc: $doc:literal)? $(,)?
        }
    )*) => {
        /// A value of [`Telemetry::fault`]: what the controller detected on a tick. The wire
        /// carries [`Fault::code`] (the [`fault_code`] constants); the C header has them as
        /// `RTARM_FAULT_CODE_<NAME>`, `docs/protocol.md` lists them, and the CLI prints
        /// [`Fault::name`].
        #[repr(u32)]
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum Fault {
            $($(#[doc = $doc])? $variant = $code,)*
        }

        impl Fault {
            /// Every fault, in code order (`ALL[i].code() == i`).
            pub const ALL: [Fault; [$(Fault::$variant),*].len()] = [$(Fault::$variant),*];

            /// The value on the wire ([`Telemetry::fault`]).
            pub const fn code(self) -> u32 {
                self as u32
            }

            /// The fault whose [`code`](Fault::code) is `code`; `None` for a code this
            /// version does not know.
            pub const fn from_code(code: u32) -> Option<Fault> {
                match code {
                    $($code => Some(Fault::$variant),)*
                    _ => None,
                }
            }

            /// What the CLI calls it: "plant timeout", "joint-limit guard"; "none" for 0.
            pub const fn name(self) -> &'static str {
                match self {
                    $(Fault::$variant => $name,)*
                }
            }

            /// The name of its [`fault_code`] constant: "PEER_TIMEOUT" for
            /// `fault_code::PEER_TIMEOUT` (C: `RTARM_FAULT_CODE_PEER_TIMEOUT`).
            pub const fn const_name(self) -> &'static str {
                match self {
                    $(Fault::$variant => stringify!($constant),)*
                }
            }

            /// Short description, as the `fault` row of the Telemetry table in
            /// `docs/protocol.md` words it: "plant timeout (stale)".
            pub const fn description(self) -> &'static str {
                match self {
                    $(Fault::$variant => $description,)*
                }
            }

            /// One sentence on when it is raised (the rustdoc of the variant and of the
            /// [`fault_code`] constant); empty for [`Fault::None`].
            pub const fn doc(self) -> &'static str {
                match self {
                    $(Fault::$variant => concat!("" $(, $doc)?),)*
                }
            }
        }

        /// The body of [`fault_code`]: `pub const NAME: u32 = code;` per fault.
        macro_rules! fault_code_constants {
            () => {
                $($(#[doc = $doc])? pub const $constant: u32 = $code;)*
            };
        }
    };
}

faults! {
    None = 0 {
        constant: NONE,
        name: "none",
        description: "none",
    }
    ControlLaw = 1 {
        constant: CONTROL_LAW,
        name: "control law",
        description: "control law",
        doc: "The control law reported a fault (non-finite input or output, projection failure).",
    }
    BadHeader = 2 {
        constant: BAD_HEADER,
        name: "bad protocol version or instance",
        description: "bad header",
        doc: "A state arrived with a protocol version or instance id that is not ours.",
    }
    PeerTimeout = 3 {
        constant: PEER_TIMEOUT,
        name: "plant timeout",
        description: "plant timeout (stale)",
        doc: "The plant did not publish the expected state within the peer timeout.",
    }
    BadSequence = 4 {
        constant: BAD_SEQUENCE,
        name: "state out of sequence",
        description: "out of sequence (repeated or older)",
        doc: "A state arrived out of sequence.",
    }
    PlantFault = 5 {
        constant: PLANT_FAULT,
        name: "plant fault",
        description: "plant fault",
        doc: "The plant reported a fault in its status bits.",
    }
    BadValue = 6 {
        constant: BAD_VALUE,
        name: "implausible state value",
        description: "bad value (non-finite or impossible)",
        doc: "A state field is not finite or physically impossible.",
    }
    CommLost = 7 {
        constant: COMM_LOST,
        name: "plant latched communication lost",
        description: "communication lost (plant latched)",
        doc: "The plant latched communication-lost (its watchdog); the controller resets it.",
    }
    JointGuard = 8 {
        constant: JOINT_GUARD,
        name: "joint-limit guard",
        description: "joint guard",
        doc: "The joint-limit hard guard tripped.",
    }
    SafeTorqueStream = 9 {
        constant: SAFE_TORQUE_STREAM,
        name: "plant not applying commands",
        description: "plant applying its safe torque to consecutive control commands",
        doc: "The plant answered consecutive control commands with SAFE_TORQUE while the controller was controlling.",
    }
    ResyncHold = 10 {
        constant: RESYNC_HOLD,
        name: "re-sync refused: holding the arm",
        description: "re-sync refused, holding the arm",
        doc: "A re-sync could not resume the path (or on-resync = hold): the controller holds the arm.",
    }
    RateMismatch = 11 {
        constant: RATE_MISMATCH,
        name: "plant period differs from the controller's",
        description: "plant period differs from the controller's",
        doc: "The plant's state times advance by another period than the controller's rate-hz.",
    }
}

/// Values of [`Telemetry::fault`] (0 = none).
pub mod fault_code {
    fault_code_constants!();
}

/// Per-tick telemetry of the controller: the state it saw, the torque it sent,
/// the internal signals of the control law, timing and faults. Self-contained:
/// a log of these messages is enough to draw Figs. 1-6.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rtarm::Telemetry")]
pub struct Telemetry {
    /// `seq` is the controller's tick count (one message per tick).
    pub header: Header,
    /// `header.seq` of the state this tick answered.
    pub state_seq: u64,
    /// Controller time of this tick, s (`state_seq` times the period).
    pub t_s: f64,
    /// The state the tick used (copied from the [`JointState`]).
    pub state_t_s: f64,
    pub theta: [f64; N_JOINTS],
    pub theta_dot: [f64; N_JOINTS],
    pub x: [f64; N_TASK],
    pub x_dot: [f64; N_TASK],
    /// Torque sent, N m.
    pub tau: [f64; N_JOINTS],
    /// Desired task-space position x_d(t), m.
    pub x_d: [f64; N_TASK],
    /// Tracking error e = x_d - x, Eq. (17), m.
    pub e: [f64; N_TASK],
    /// Sub-task objective beta(theta), Eq. (63).
    pub beta: f64,
    /// Sub-task potential y_a, Eq. (64).
    pub y_a: f64,
    /// Prediction error z, Eq. (33).
    pub z: [f64; N_JOINTS],
    /// Filtered task-space error y, Eq. (41).
    pub y: [f64; N_TASK],
    /// Null-space error p, Eq. (52).
    pub p: [f64; N_JOINTS],
    /// Parameter estimate used this tick.
    #[serde(with = "BigArray")]
    pub phi_hat: [f64; N_PARAMS],
    /// Wake-up latency of this tick (actual - scheduled), ns; 0 unless timer pacing.
    pub wake_latency_ns: i64,
    /// Time from the state's arrival to the command's publication, ns.
    pub compute_ns: u64,
    /// Lockstep round trip of the previous tick: command published to the next
    /// state received, ns (0 for the first tick).
    pub round_trip_ns: u64,
    /// Deadlines missed since start (timer pacing).
    pub deadline_misses: u64,
    /// Newton steps the projection took this tick.
    pub projection_newton_steps: u32,
    /// [`telemetry_flags`] bits.
    pub flags: u32,
    /// [`fault_code`] of this tick.
    pub fault: u32,
    /// Kind of control-law fault when `fault` is `CONTROL_LAW` (see
    /// `rtarm_daemon::ControlFault::code`), else 0.
    pub fault_detail: u32,
    /// Periods passed over by the `skip` overrun policy since start (timer pacing).
    pub skipped_periods: u64,
    /// What the controller's real-time setup achieved: bits 1 SCHED_FIFO,
    /// 2 memory locked, 4 pinned to a CPU, 8 stack pre-faulted.
    pub rt_flags: u32,
    /// SCHED_FIFO priority in effect (0: SCHED_OTHER).
    pub rt_priority: u32,
    /// Heap allocations the control thread made during the previous tick (from
    /// one wake-up to the next, IPC included); `u32::MAX` when not measured.
    pub heap_allocations: u32,
    /// [`state_status`] bits of the state this message is about.
    pub state_status: u32,
    /// Faults detected since start (bad header, bad value, out of sequence,
    /// stale plant, communication lost, ...).
    pub fault_count: u32,
    /// Re-synchronisations with the plant since start.
    pub resyncs: u32,
    /// Command-shaping bits of this tick (saturation, rate limit, joint guard).
    pub shaping_flags: u32,
    /// Accepted live parameter changes since start (the parameter service,
    /// [`crate::ParamRequest`]); it steps on the first tick that runs with
    /// the new gains.
    pub param_revision: u32,
    /// Control gains in effect this tick, indexed by [`crate::gain`]:
    /// alpha, sigma1, sigma2, k_n, k_y, k_s.
    pub gains: [f64; crate::N_GAINS],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_codes_are_distinct_and_the_discriminants() {
        for (i, f) in Fault::ALL.iter().enumerate() {
            assert_eq!(f.code(), *f as u32, "{f:?}");
            assert_eq!(f.code() as usize, i, "Fault::ALL is not in code order at {f:?}");
        }
        let mut codes: Vec<u32> = Fault::ALL.iter().map(|f| f.code()).collect();
        codes.sort_unstable();
        codes.dedup();
        assert_eq!(codes.len(), Fault::ALL.len(), "two faults share a code");
    }

    #[test]
    fn fault_from_code_round_trips_and_rejects_unknown_codes() {
        for f in Fault::ALL {
            assert_eq!(Fault::from_code(f.code()), Some(f));
        }
        assert_eq!(Fault::from_code(Fault::ALL.len() as u32), None);
        assert_eq!(Fault::from_code(u32::MAX), None);
    }

    #[test]
    fn fault_code_constants_are_the_codes() {
        assert_eq!(fault_code::NONE, Fault::None.code());
        assert_eq!(fault_code::CONTROL_LAW, Fault::ControlLaw.code());
        assert_eq!(fault_code::JOINT_GUARD, Fault::JointGuard.code());
        assert_eq!(Fault::None.name(), "none");
    }

    /// `CommLost` is `COMM_LOST`: the constant is the variant in SCREAMING_SNAKE_CASE, and
    /// the texts are filled in.
    #[test]
    fn fault_names_follow_the_variants() {
        for f in Fault::ALL {
            let mut screaming = String::new();
            for (i, c) in format!("{f:?}").chars().enumerate() {
                if c.is_ascii_uppercase() && i > 0 {
                    screaming.push('_');
                }
                screaming.push(c.to_ascii_uppercase());
            }
            assert_eq!(f.const_name(), screaming);
            assert!(!f.name().is_empty() && !f.description().is_empty(), "{f:?}");
            assert_eq!(f.doc().is_empty(), f == Fault::None, "{f:?}: doc {:?}", f.doc());
        }
    }
}
