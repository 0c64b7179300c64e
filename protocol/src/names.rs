//! Service names and the settings every participant must open them with.
//!
//! All services of one robot live under an instance prefix, so two robots (or
//! two tests) on one machine never share a service. iceoryx2 fails to open a
//! service whose settings differ from those it was created with, so the settings
//! below are part of the contract, not a tuning choice of one side.

/// Longest accepted instance prefix.
pub const INSTANCE_MAX_LEN: usize = 64;

/// Why an instance prefix was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("instance prefix {value:?} is invalid: it must be 1-{INSTANCE_MAX_LEN} characters of [A-Za-z0-9_-]")]
pub struct InstanceError {
    pub value: String,
}

/// A validated instance prefix.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Instance(String);

impl Instance {
    pub fn new(value: &str) -> Result<Self, InstanceError> {
        let ok = !value.is_empty()
            && value.len() <= INSTANCE_MAX_LEN
            && value.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(Self(value.to_string()))
        } else {
            Err(InstanceError { value: value.to_string() })
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The value of [`crate::Header::instance_id`] for this instance.
    pub fn id(&self) -> u32 {
        instance_id(&self.0)
    }

    /// Publish-subscribe: [`crate::JointState`], plant to controller.
    pub fn state_service(&self) -> String {
        format!("{SERVICE_PREFIX}{}{}", self.0, service_suffix::STATE)
    }

    /// Event: the plant notifies after each state it publishes.
    pub fn state_event(&self) -> String {
        format!("{SERVICE_PREFIX}{}{}", self.0, service_suffix::STATE_READY)
    }

    /// Publish-subscribe: [`crate::TorqueCommand`], controller to plant.
    pub fn command_service(&self) -> String {
        format!("{SERVICE_PREFIX}{}{}", self.0, service_suffix::COMMAND)
    }

    /// Event: the controller notifies after each command it publishes.
    pub fn command_event(&self) -> String {
        format!("{SERVICE_PREFIX}{}{}", self.0, service_suffix::COMMAND_READY)
    }

    /// Publish-subscribe: [`crate::Telemetry`], controller to recorders and monitors.
    pub fn telemetry_service(&self) -> String {
        format!("{SERVICE_PREFIX}{}{}", self.0, service_suffix::TELEMETRY)
    }

    /// Request-response: [`crate::ParamRequest`] / [`crate::ParamResponse`],
    /// clients to the controller (read and change gains while running).
    pub fn params_service(&self) -> String {
        format!("{SERVICE_PREFIX}{}{}", self.0, service_suffix::PARAMS)
    }
}

impl std::fmt::Display for Instance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Every service name is `SERVICE_PREFIX`, the instance, then a [`service_suffix`]:
/// `rtarm/<instance>/plant/state`.
pub const SERVICE_PREFIX: &str = "rtarm/";

/// The part of each service name after the instance.
pub mod service_suffix {
    /// Publish-subscribe, [`crate::JointState`], plant to controller.
    pub const STATE: &str = "/plant/state";
    /// Event: the plant notifies after each state.
    pub const STATE_READY: &str = "/plant/state-ready";
    /// Publish-subscribe, [`crate::TorqueCommand`], controller to plant.
    pub const COMMAND: &str = "/controller/command";
    /// Event: the controller notifies after each command.
    pub const COMMAND_READY: &str = "/controller/command-ready";
    /// Publish-subscribe, [`crate::Telemetry`], controller to recorders.
    pub const TELEMETRY: &str = "/controller/telemetry";
    /// Request-response, [`crate::ParamRequest`] / [`crate::ParamResponse`].
    pub const PARAMS: &str = "/controller/params";
}

/// The iceoryx2 type names of the payloads (their `#[type_name]`): a peer in
/// another language declares its types with exactly these strings (iceoryx2
/// also compares size and alignment).
pub mod type_name {
    pub const HEADER: &str = "rtarm::Header";
    pub const JOINT_STATE: &str = "rtarm::JointState";
    pub const TORQUE_COMMAND: &str = "rtarm::TorqueCommand";
    pub const TELEMETRY: &str = "rtarm::Telemetry";
    pub const PARAM_REQUEST: &str = "rtarm::ParamRequest";
    pub const PARAM_RESPONSE: &str = "rtarm::ParamResponse";
}

/// 32-bit FNV-1a hash of the instance prefix: [`crate::Header::instance_id`].
pub fn instance_id(prefix: &str) -> u32 {
    let mut h: u32 = 0x811c_9dc5;
    for b in prefix.bytes() {
        h ^= u32::from(b);
        h = h.wrapping_mul(0x0100_0193);
    }
    h
}

/// Settings of the state and command services (lockstep traffic). One message is
/// outstanding at a time; the buffer holds a few so that a late reader sees the
/// sequence it missed (and can tell), the history hands the latest state to a
/// controller that connects late, and overflow drops the oldest.
pub mod lockstep_service {
    pub const SUBSCRIBER_MAX_BUFFER_SIZE: usize = 8;
    pub const HISTORY_SIZE: usize = 1;
    pub const SAFE_OVERFLOW: bool = true;
    pub const MAX_PUBLISHERS: usize = 1;
    pub const MAX_SUBSCRIBERS: usize = 4;
    pub const MAX_NODES: usize = 8;
    pub const SUBSCRIBER_MAX_BORROWED_SAMPLES: usize = 2;
}

/// Settings of the telemetry service: a deep buffer so a recorder can fall behind
/// by seconds, no overflow (a full buffer is back-pressure, never a silent drop).
pub mod telemetry_service {
    /// 8192 messages: 8 s at 1 kHz.
    pub const SUBSCRIBER_MAX_BUFFER_SIZE: usize = 8192;
    pub const HISTORY_SIZE: usize = 0;
    pub const SAFE_OVERFLOW: bool = false;
    pub const MAX_PUBLISHERS: usize = 1;
    pub const MAX_SUBSCRIBERS: usize = 4;
    pub const MAX_NODES: usize = 8;
    pub const SUBSCRIBER_MAX_BORROWED_SAMPLES: usize = 2;
}

/// Settings of the two event services.
pub mod event_service {
    pub const MAX_NOTIFIERS: usize = 2;
    pub const MAX_LISTENERS: usize = 4;
    pub const MAX_NODES: usize = 8;
}

/// Settings of the parameter service (request-response). The controller is the
/// one server and answers one request per tick; a client has at most two
/// requests in flight and waits for its answer (no fire-and-forget), and no
/// request or response is ever dropped by overflow: a full queue is refused to
/// the client, which sees an error instead of silence.
pub mod param_service {
    pub const MAX_SERVERS: usize = 1;
    pub const MAX_CLIENTS: usize = 4;
    pub const MAX_NODES: usize = 8;
    pub const MAX_ACTIVE_REQUESTS_PER_CLIENT: usize = 2;
    pub const MAX_LOANED_REQUESTS: usize = 2;
    pub const MAX_RESPONSE_BUFFER_SIZE: usize = 2;
    pub const MAX_BORROWED_RESPONSES_PER_PENDING_RESPONSE: usize = 2;
    pub const SAFE_OVERFLOW_FOR_REQUESTS: bool = false;
    pub const SAFE_OVERFLOW_FOR_RESPONSES: bool = false;
    pub const FIRE_AND_FORGET_REQUESTS: bool = false;
}
