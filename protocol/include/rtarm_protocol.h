/*
 * rtarm_protocol.h: the rtarm wire contract (protocol version 3) for C and C++.
 *
 * GENERATED FILE, DO NOT EDIT. It is generated from the Rust crate rtarm-protocol
 * (protocol/src/) with cbindgen and protocol/cbindgen.toml; edit those and regenerate with
 *
 *     cargo run -p xtask -- c-header
 *
 * `cargo test -p rtarm-protocol --test c_header` fails while this file is stale, and checks
 * every size, alignment, offset and constant below against the Rust definitions with a C
 * and a C++ compiler. docs/protocol.md explains what the fields mean.
 *
 * Names: Rust's `Foo` is rtarm_Foo, `NAME` is RTARM_NAME and `module::NAME` is
 * RTARM_MODULE_NAME. The comments are the Rust documentation and name Rust items.
 */

#ifndef RTARM_PROTOCOL_H
#define RTARM_PROTOCOL_H

/* Generated with cbindgen:0.29.4 */

#include <stdbool.h>
#include <stdint.h>

/**
 * Number of joints of the arm (the planar 3-joint arm of Section 7 of the paper).
 */
#define RTARM_N_JOINTS 3

/**
 * Dimension of the task-space position vector x (planar end-effector position).
 */
#define RTARM_N_TASK 2

/**
 * Number of dynamic parameters phi of Eq. (68): six inertial, three viscous friction.
 */
#define RTARM_N_PARAMS 9

/**
 * Version of the wire contract. Bumped whenever a message's layout, a field's
 * meaning, a service name or a service setting changes; `tests/layout.rs` fails
 * when a layout changes without a bump. A receiver rejects a message whose
 * version differs from its own.
 */
#define RTARM_PROTOCOL_VERSION 3

/**
 * Longest accepted instance prefix.
 */
#define RTARM_INSTANCE_MAX_LEN 64

/**
 * Number of live-tunable gains.
 */
#define RTARM_N_GAINS 6

/**
 * [`ParamResponse::field`] when no single gain is at fault.
 */
#define RTARM_PARAM_NO_FIELD UINT32_MAX

/**
 * Length of [`ParamResponse::reason`], bytes.
 */
#define RTARM_PARAM_REASON_LEN 128

/**
 * Every service name is `SERVICE_PREFIX`, the instance, then a [`service_suffix`]:
 * `rtarm/<instance>/plant/state`.
 */
#define RTARM_SERVICE_PREFIX "rtarm/"

/*
 * rtarm_protocol::state_status
 *
 * Bits of [`JointState::status`].
 */

/**
 * The plant is applying its safe torque because the command for the previous
 * state did not arrive in time (watchdog).
 */
#define RTARM_STATE_STATUS_SAFE_TORQUE (1 << 0)

/**
 * Communication-lost fault latched; only a controller reset clears it.
 */
#define RTARM_STATE_STATUS_COMM_LOST (1 << 1)

/**
 * The integrator (or the hardware) reported a fault; the state is the last good one.
 */
#define RTARM_STATE_STATUS_PLANT_FAULT (1 << 2)

/**
 * The plant is shutting down: this is its last state, it will not wait for a command.
 */
#define RTARM_STATE_STATUS_SHUTDOWN (1 << 3)

/*
 * rtarm_protocol::command_mode
 *
 * Values of [`TorqueCommand::mode`].
 */

/**
 * Normal control: apply `tau`.
 */
#define RTARM_COMMAND_MODE_CONTROL 1

/**
 * The controller commands the safe state (its `tau` is zero); sent on a
 * controller fault and as the last command before the controller stops.
 */
#define RTARM_COMMAND_MODE_SAFE 2

/**
 * Clears the plant's communication-lost latch; the plant applies its safe
 * torque for this period and accepts control commands again.
 */
#define RTARM_COMMAND_MODE_RESET 3

/*
 * rtarm_protocol::command_flags
 *
 * Bits of [`TorqueCommand::flags`].
 */

/**
 * This is the controller's last command: it is shutting down.
 */
#define RTARM_COMMAND_FLAGS_SHUTDOWN (1 << 0)

/**
 * With SHUTDOWN: the controller stops because of a fault, a hold or a
 * joint-guard trip (the plant's run ends in a fault too, exit 2).
 */
#define RTARM_COMMAND_FLAGS_FAULT (1 << 1)

/*
 * rtarm_protocol::telemetry_flags
 *
 * Bits of [`Telemetry::flags`].
 */

/**
 * The Remark 4 projection changed this tick's least-squares step.
 */
#define RTARM_TELEMETRY_FLAGS_PROJECTION_ACTIVE (1 << 0)

/**
 * This tick's deadline was missed (timer pacing).
 */
#define RTARM_TELEMETRY_FLAGS_DEADLINE_MISSED (1 << 1)

/**
 * This message records the controller's safe stop, not a control tick: the
 * command sent was the safe command (see `fault`; 0 for a stop by signal or
 * by the plant's shutdown).
 */
#define RTARM_TELEMETRY_FLAGS_SAFE_COMMAND (1 << 2)

/**
 * The controller's last telemetry message. A recorder that has read it
 * disconnects; the controller waits for that (bounded) before it exits,
 * because iceoryx2 drops the unread samples of a publisher that is gone.
 */
#define RTARM_TELEMETRY_FLAGS_FINAL (1 << 3)

/**
 * The controller holds the safe state, waiting for a plant it can sync to.
 */
#define RTARM_TELEMETRY_FLAGS_HOLDING (1 << 4)

/**
 * First tick after a re-synchronisation (after a hold or a plant restart).
 */
#define RTARM_TELEMETRY_FLAGS_RESYNC (1 << 5)

/*
 * rtarm_protocol::fault_code
 *
 * Values of [`Telemetry::fault`] (0 = none).
 */

#define RTARM_FAULT_CODE_NONE 0

/**
 * The control law reported a fault (non-finite input or output, projection failure).
 */
#define RTARM_FAULT_CODE_CONTROL_LAW 1

/**
 * A state arrived with a protocol version or instance id that is not ours.
 */
#define RTARM_FAULT_CODE_BAD_HEADER 2

/**
 * The plant did not publish the expected state within the peer timeout.
 */
#define RTARM_FAULT_CODE_PEER_TIMEOUT 3

/**
 * A state arrived out of sequence.
 */
#define RTARM_FAULT_CODE_BAD_SEQUENCE 4

/**
 * The plant reported a fault in its status bits.
 */
#define RTARM_FAULT_CODE_PLANT_FAULT 5

/**
 * A state field is not finite or physically impossible.
 */
#define RTARM_FAULT_CODE_BAD_VALUE 6

/**
 * The plant latched communication-lost (its watchdog); the controller resets it.
 */
#define RTARM_FAULT_CODE_COMM_LOST 7

/**
 * The joint-limit hard guard tripped.
 */
#define RTARM_FAULT_CODE_JOINT_GUARD 8

/**
 * The plant answered consecutive control commands with SAFE_TORQUE while the controller was controlling.
 */
#define RTARM_FAULT_CODE_SAFE_TORQUE_STREAM 9

/**
 * A re-sync could not resume the path (or on-resync = hold): the controller holds the arm.
 */
#define RTARM_FAULT_CODE_RESYNC_HOLD 10

/**
 * The plant's state times advance by another period than the controller's rate-hz.
 */
#define RTARM_FAULT_CODE_RATE_MISMATCH 11

/*
 * rtarm_protocol::service_suffix
 *
 * The part of each service name after the instance.
 */

/**
 * Publish-subscribe, [`crate::JointState`], plant to controller.
 */
#define RTARM_SERVICE_SUFFIX_STATE "/plant/state"

/**
 * Event: the plant notifies after each state.
 */
#define RTARM_SERVICE_SUFFIX_STATE_READY "/plant/state-ready"

/**
 * Publish-subscribe, [`crate::TorqueCommand`], controller to plant.
 */
#define RTARM_SERVICE_SUFFIX_COMMAND "/controller/command"

/**
 * Event: the controller notifies after each command.
 */
#define RTARM_SERVICE_SUFFIX_COMMAND_READY "/controller/command-ready"

/**
 * Publish-subscribe, [`crate::Telemetry`], controller to recorders.
 */
#define RTARM_SERVICE_SUFFIX_TELEMETRY "/controller/telemetry"

/**
 * Request-response, [`crate::ParamRequest`] / [`crate::ParamResponse`].
 */
#define RTARM_SERVICE_SUFFIX_PARAMS "/controller/params"

/*
 * rtarm_protocol::type_name
 *
 * The iceoryx2 type names of the payloads (their `#[type_name]`): a peer in
 * another language declares its types with exactly these strings (iceoryx2
 * also compares size and alignment).
 */

/**
 */
#define RTARM_TYPE_NAME_HEADER "rtarm::Header"

/**
 */
#define RTARM_TYPE_NAME_JOINT_STATE "rtarm::JointState"

/**
 */
#define RTARM_TYPE_NAME_TORQUE_COMMAND "rtarm::TorqueCommand"

/**
 */
#define RTARM_TYPE_NAME_TELEMETRY "rtarm::Telemetry"

/**
 */
#define RTARM_TYPE_NAME_PARAM_REQUEST "rtarm::ParamRequest"

/**
 */
#define RTARM_TYPE_NAME_PARAM_RESPONSE "rtarm::ParamResponse"

/*
 * rtarm_protocol::lockstep_service
 *
 * Settings of the state and command services (lockstep traffic). One message is
 * outstanding at a time; the buffer holds a few so that a late reader sees the
 * sequence it missed (and can tell), the history hands the latest state to a
 * controller that connects late, and overflow drops the oldest.
 */

#define RTARM_LOCKSTEP_SERVICE_SUBSCRIBER_MAX_BUFFER_SIZE 8

#define RTARM_LOCKSTEP_SERVICE_HISTORY_SIZE 1

#define RTARM_LOCKSTEP_SERVICE_SAFE_OVERFLOW true

#define RTARM_LOCKSTEP_SERVICE_MAX_PUBLISHERS 1

#define RTARM_LOCKSTEP_SERVICE_MAX_SUBSCRIBERS 4

#define RTARM_LOCKSTEP_SERVICE_MAX_NODES 8

#define RTARM_LOCKSTEP_SERVICE_SUBSCRIBER_MAX_BORROWED_SAMPLES 2

/*
 * rtarm_protocol::telemetry_service
 *
 * Settings of the telemetry service: a deep buffer so a recorder can fall behind
 * by seconds, no overflow (a full buffer is back-pressure, never a silent drop).
 */

/**
 * 8192 messages: 8 s at 1 kHz.
 */
#define RTARM_TELEMETRY_SERVICE_SUBSCRIBER_MAX_BUFFER_SIZE 8192

#define RTARM_TELEMETRY_SERVICE_HISTORY_SIZE 0

#define RTARM_TELEMETRY_SERVICE_SAFE_OVERFLOW false

#define RTARM_TELEMETRY_SERVICE_MAX_PUBLISHERS 1

#define RTARM_TELEMETRY_SERVICE_MAX_SUBSCRIBERS 4

#define RTARM_TELEMETRY_SERVICE_MAX_NODES 8

#define RTARM_TELEMETRY_SERVICE_SUBSCRIBER_MAX_BORROWED_SAMPLES 2

/*
 * rtarm_protocol::event_service
 *
 * Settings of the two event services.
 */

#define RTARM_EVENT_SERVICE_MAX_NOTIFIERS 2

#define RTARM_EVENT_SERVICE_MAX_LISTENERS 4

#define RTARM_EVENT_SERVICE_MAX_NODES 8

/*
 * rtarm_protocol::param_service
 *
 * Settings of the parameter service (request-response). The controller is the
 * one server and answers one request per tick; a client has at most two
 * requests in flight and waits for its answer (no fire-and-forget), and no
 * request or response is ever dropped by overflow: a full queue is refused to
 * the client, which sees an error instead of silence.
 */

#define RTARM_PARAM_SERVICE_MAX_SERVERS 1

#define RTARM_PARAM_SERVICE_MAX_CLIENTS 4

#define RTARM_PARAM_SERVICE_MAX_NODES 8

#define RTARM_PARAM_SERVICE_MAX_ACTIVE_REQUESTS_PER_CLIENT 2

#define RTARM_PARAM_SERVICE_MAX_LOANED_REQUESTS 2

#define RTARM_PARAM_SERVICE_MAX_RESPONSE_BUFFER_SIZE 2

#define RTARM_PARAM_SERVICE_MAX_BORROWED_RESPONSES_PER_PENDING_RESPONSE 2

#define RTARM_PARAM_SERVICE_SAFE_OVERFLOW_FOR_REQUESTS false

#define RTARM_PARAM_SERVICE_SAFE_OVERFLOW_FOR_RESPONSES false

#define RTARM_PARAM_SERVICE_FIRE_AND_FORGET_REQUESTS false

/*
 * rtarm_protocol::gain
 *
 * Indices of the gains in [`ParamRequest::gains`], [`ParamResponse::gains`]
 * and [`crate::Telemetry::gains`], and their names (the config file's keys).
 */

/**
 * alpha of the torque filter, Eq. (32). Fixed while running (it is the
 * pole of filter states that would be inconsistent after a change).
 */
#define RTARM_GAIN_ALPHA 0

/**
 * sigma1 of Eq. (38): k_v = sigma1 + sigma2, k_p = sigma1 sigma2.
 */
#define RTARM_GAIN_SIGMA1 1

/**
 * sigma2 of Eq. (38).
 */
#define RTARM_GAIN_SIGMA2 2

/**
 * Null-space gain k_n, Eq. (54).
 */
#define RTARM_GAIN_K_N 3

/**
 * k_y of the filtered error, Eq. (41).
 */
#define RTARM_GAIN_K_Y 4

/**
 * Sub-task gain k_s, Eq. (60); 0 switches the sub-task off.
 */
#define RTARM_GAIN_K_S 5

/**
 * Names as in `[controller.gains]` of the daemon config.
 * (An initializer: `static const char *const names[6] = RTARM_GAIN_NAMES;`.)
 */
#define RTARM_GAIN_NAMES { "alpha", "sigma1", "sigma2", "k-n", "k-y", "k-s" }

/*
 * rtarm_protocol::param_op
 *
 * Values of [`ParamRequest::op`].
 */

/**
 * Read the gains in effect and their live bounds; changes nothing.
 */
#define RTARM_PARAM_OP_GET 1

/**
 * Change the gains whose bit is set in `set_mask` to the request's values.
 */
#define RTARM_PARAM_OP_SET 2

/*
 * rtarm_protocol::param_status
 *
 * Values of [`ParamResponse::status`].
 */

/**
 * Read, or changed: `gains` holds the values in effect from `effective_tick`.
 */
#define RTARM_PARAM_STATUS_ACCEPTED 0

/**
 * A value is outside its bound or not tunable while running; nothing changed.
 */
#define RTARM_PARAM_STATUS_REJECTED 1

/**
 * The request itself is malformed (foreign version or instance, unknown op,
 * unknown mask bits, empty SET); nothing changed.
 */
#define RTARM_PARAM_STATUS_BAD_REQUEST 2

/**
 * Common first field of every message.
 */
typedef struct rtarm_Header {
    /**
     * [`crate::PROTOCOL_VERSION`] of the sender.
     */
    uint32_t protocol_version;
    /**
     * [`crate::instance_id`] of the sender's instance prefix: a message that
     * reaches another robot's services is detected, not obeyed.
     */
    uint32_t instance_id;
    /**
     * Sequence number: for JointState, Telemetry and ParamResponse the
     * message number on its service, starting at 0 and incremented by
     * exactly one per message; for TorqueCommand the controller's tick count
     * (safe, reset and final commands may repeat it: a plant matches commands
     * by `state_seq` and does not check this); for ParamRequest the client's
     * request number.
     */
    uint64_t seq;
    /**
     * The sender's `CLOCK_MONOTONIC` at publication, in nanoseconds.
     */
    uint64_t stamp_ns;
} rtarm_Header;

/**
 * Joint and task-space state, published by the plant once per period.
 *
 * In lockstep, state `seq = k` is answered by exactly one [`TorqueCommand`] with
 * `state_seq = k`; the plant then integrates (or the hardware runs) one period
 * with that torque and publishes state `k + 1`.
 */
typedef struct rtarm_JointState {
    struct rtarm_Header header;
    /**
     * Plant time of this state, seconds (simulated time for the simulator).
     */
    double t_s;
    /**
     * [`state_status`] bits.
     */
    uint32_t status;
    /**
     * Random number chosen when the plant (or driver) starts: a new value means
     * the plant restarted and its sequence numbers start again.
     */
    uint32_t session;
    /**
     * Joint angles, rad.
     */
    double theta[RTARM_N_JOINTS];
    /**
     * Joint velocities, rad/s.
     */
    double theta_dot[RTARM_N_JOINTS];
    /**
     * Task-space (end-effector) position, m.
     */
    double x[RTARM_N_TASK];
    /**
     * Task-space velocity, m/s.
     */
    double x_dot[RTARM_N_TASK];
} rtarm_JointState;

/**
 * Joint torque command, published by the controller in answer to one state.
 */
typedef struct rtarm_TorqueCommand {
    struct rtarm_Header header;
    /**
     * `header.seq` of the [`JointState`] this command answers.
     */
    uint64_t state_seq;
    /**
     * [`command_mode`] value.
     */
    uint32_t mode;
    /**
     * [`command_flags`] bits.
     */
    uint32_t flags;
    /**
     * Joint torques, N m.
     */
    double tau[RTARM_N_JOINTS];
} rtarm_TorqueCommand;

/**
 * Per-tick telemetry of the controller: the state it saw, the torque it sent,
 * the internal signals of the control law, timing and faults. Self-contained:
 * a log of these messages is enough to draw Figs. 1-6.
 */
typedef struct rtarm_Telemetry {
    /**
     * `seq` is the controller's tick count (one message per tick).
     */
    struct rtarm_Header header;
    /**
     * `header.seq` of the state this tick answered.
     */
    uint64_t state_seq;
    /**
     * Controller time of this tick, s (`state_seq` times the period).
     */
    double t_s;
    /**
     * The state the tick used (copied from the [`JointState`]).
     */
    double state_t_s;
    double theta[RTARM_N_JOINTS];
    double theta_dot[RTARM_N_JOINTS];
    double x[RTARM_N_TASK];
    double x_dot[RTARM_N_TASK];
    /**
     * Torque sent, N m.
     */
    double tau[RTARM_N_JOINTS];
    /**
     * Desired task-space position x_d(t), m.
     */
    double x_d[RTARM_N_TASK];
    /**
     * Tracking error e = x_d - x, Eq. (17), m.
     */
    double e[RTARM_N_TASK];
    /**
     * Sub-task objective beta(theta), Eq. (63).
     */
    double beta;
    /**
     * Sub-task potential y_a, Eq. (64).
     */
    double y_a;
    /**
     * Prediction error z, Eq. (33).
     */
    double z[RTARM_N_JOINTS];
    /**
     * Filtered task-space error y, Eq. (41).
     */
    double y[RTARM_N_TASK];
    /**
     * Null-space error p, Eq. (52).
     */
    double p[RTARM_N_JOINTS];
    /**
     * Parameter estimate used this tick.
     */
    double phi_hat[RTARM_N_PARAMS];
    /**
     * Wake-up latency of this tick (actual - scheduled), ns; 0 unless timer pacing.
     */
    int64_t wake_latency_ns;
    /**
     * Time from the state's arrival to the command's publication, ns.
     */
    uint64_t compute_ns;
    /**
     * Lockstep round trip of the previous tick: command published to the next
     * state received, ns (0 for the first tick).
     */
    uint64_t round_trip_ns;
    /**
     * Deadlines missed since start (timer pacing).
     */
    uint64_t deadline_misses;
    /**
     * Newton steps the projection took this tick.
     */
    uint32_t projection_newton_steps;
    /**
     * [`telemetry_flags`] bits.
     */
    uint32_t flags;
    /**
     * [`fault_code`] of this tick.
     */
    uint32_t fault;
    /**
     * Kind of control-law fault when `fault` is `CONTROL_LAW` (see
     * `rtarm_daemon::ControlFault::code`), else 0.
     */
    uint32_t fault_detail;
    /**
     * Periods passed over by the `skip` overrun policy since start (timer pacing).
     */
    uint64_t skipped_periods;
    /**
     * What the controller's real-time setup achieved: bits 1 SCHED_FIFO,
     * 2 memory locked, 4 pinned to a CPU, 8 stack pre-faulted.
     */
    uint32_t rt_flags;
    /**
     * SCHED_FIFO priority in effect (0: SCHED_OTHER).
     */
    uint32_t rt_priority;
    /**
     * Heap allocations the control thread made during the previous tick (from
     * one wake-up to the next, IPC included); `u32::MAX` when not measured.
     */
    uint32_t heap_allocations;
    /**
     * [`state_status`] bits of the state this message is about.
     */
    uint32_t state_status;
    /**
     * Faults detected since start (bad header, bad value, out of sequence,
     * stale plant, communication lost, ...).
     */
    uint32_t fault_count;
    /**
     * Re-synchronisations with the plant since start.
     */
    uint32_t resyncs;
    /**
     * Command-shaping bits of this tick (saturation, rate limit, joint guard).
     */
    uint32_t shaping_flags;
    /**
     * Accepted live parameter changes since start (the parameter service,
     * [`crate::ParamRequest`]); it steps on the first tick that runs with
     * the new gains.
     */
    uint32_t param_revision;
    /**
     * Control gains in effect this tick, indexed by [`crate::gain`]:
     * alpha, sigma1, sigma2, k_n, k_y, k_s.
     */
    double gains[RTARM_N_GAINS];
} rtarm_Telemetry;

/**
 * A request to the parameter service.
 */
typedef struct rtarm_ParamRequest {
    /**
     * `seq` is the client's request number (echoed in the response).
     */
    struct rtarm_Header header;
    /**
     * [`param_op`] value.
     */
    uint32_t op;
    /**
     * For SET: bit i set = change gain i ([`gain`]) to `gains[i]`.
     */
    uint32_t set_mask;
    /**
     * New values of the masked gains; the others are ignored.
     */
    double gains[RTARM_N_GAINS];
} rtarm_ParamRequest;

/**
 * The controller's answer to one [`ParamRequest`].
 */
typedef struct rtarm_ParamResponse {
    /**
     * `seq` counts the controller's responses.
     */
    struct rtarm_Header header;
    /**
     * `header.seq` of the request this answers.
     */
    uint64_t request_seq;
    /**
     * [`param_status`] value.
     */
    uint32_t status;
    /**
     * Index of the gain that was refused, or [`PARAM_NO_FIELD`].
     */
    uint32_t field;
    /**
     * Accepted changes since the controller started (after this request).
     */
    uint32_t revision;
    uint32_t _reserved;
    /**
     * The controller's count of control ticks from which `gains` apply (the
     * telemetry sequence number too, until the first fault record).
     */
    uint64_t effective_tick;
    /**
     * Gains in effect (after an accepted change, the new ones).
     */
    double gains[RTARM_N_GAINS];
    /**
     * Live bounds, inclusive: a SET value must lie in [min, max].
     */
    double min[RTARM_N_GAINS];
    double max[RTARM_N_GAINS];
    /**
     * Why the request was refused (UTF-8, NUL-padded; empty when accepted):
     * names the field, the value and the bound.
     */
    uint8_t reason[RTARM_PARAM_REASON_LEN];
} rtarm_ParamResponse;

#endif  /* RTARM_PROTOCOL_H */
