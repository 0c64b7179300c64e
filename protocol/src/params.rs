//! The live parameter service: a request-response service on the controller
//! (`rtarm/<instance>/controller/params`, [`crate::Instance::params_service`])
//! to read the control gains and to change them while the loop runs.
//!
//! A client sends one [`ParamRequest`]; the controller answers it with exactly
//! one [`ParamResponse`] from its control thread, between two ticks. A change
//! is all-or-nothing: every value of the request is checked against the
//! controller's live bounds (`[live-params]` of the daemon config) and the
//! whole request is refused, with the field, the value and the bound in
//! `reason`, if one is outside. An accepted change takes effect on the next
//! tick, and every telemetry message carries the gains in effect and the
//! revision count ([`crate::Telemetry::gains`], `param_revision`).

use crate::Header;
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// Number of live-tunable gains.
pub const N_GAINS: usize = 6;

/// Indices of the gains in [`ParamRequest::gains`], [`ParamResponse::gains`]
/// and [`crate::Telemetry::gains`], and their names (the config file's keys).
pub mod gain {
    /// alpha of the torque filter, Eq. (32). Fixed while running (it is the
    /// pole of filter states that would be inconsistent after a change).
    pub const ALPHA: usize = 0;
    /// sigma1 of Eq. (38): k_v = sigma1 + sigma2, k_p = sigma1 sigma2.
    pub const SIGMA1: usize = 1;
    /// sigma2 of Eq. (38).
    pub const SIGMA2: usize = 2;
    /// Null-space gain k_n, Eq. (54).
    pub const K_N: usize = 3;
    /// k_y of the filtered error, Eq. (41).
    pub const K_Y: usize = 4;
    /// Sub-task gain k_s, Eq. (60); 0 switches the sub-task off.
    pub const K_S: usize = 5;
    /// Names as in `[controller.gains]` of the daemon config.
    pub const NAMES: [&str; crate::N_GAINS] = ["alpha", "sigma1", "sigma2", "k-n", "k-y", "k-s"];
}

/// Values of [`ParamRequest::op`].
pub mod param_op {
    /// Read the gains in effect and their live bounds; changes nothing.
    pub const GET: u32 = 1;
    /// Change the gains whose bit is set in `set_mask` to the request's values.
    pub const SET: u32 = 2;
}

/// Values of [`ParamResponse::status`].
pub mod param_status {
    /// Read, or changed: `gains` holds the values in effect from `effective_tick`.
    pub const ACCEPTED: u32 = 0;
    /// A value is outside its bound or not tunable while running; nothing changed.
    pub const REJECTED: u32 = 1;
    /// The request itself is malformed (foreign version or instance, unknown op,
    /// unknown mask bits, empty SET); nothing changed.
    pub const BAD_REQUEST: u32 = 2;
}

/// [`ParamResponse::field`] when no single gain is at fault.
pub const PARAM_NO_FIELD: u32 = u32::MAX;

/// Length of [`ParamResponse::reason`], bytes.
pub const PARAM_REASON_LEN: usize = 128;

/// A request to the parameter service.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rtarm::ParamRequest")]
pub struct ParamRequest {
    /// `seq` is the client's request number (echoed in the response).
    pub header: Header,
    /// [`param_op`] value.
    pub op: u32,
    /// For SET: bit i set = change gain i ([`gain`]) to `gains[i]`.
    pub set_mask: u32,
    /// New values of the masked gains; the others are ignored.
    pub gains: [f64; N_GAINS],
}

/// The controller's answer to one [`ParamRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rtarm::ParamResponse")]
pub struct ParamResponse {
    /// `seq` counts the controller's responses.
    pub header: Header,
    /// `header.seq` of the request this answers.
    pub request_seq: u64,
    /// [`param_status`] value.
    pub status: u32,
    /// Index of the gain that was refused, or [`PARAM_NO_FIELD`].
    pub field: u32,
    /// Accepted changes since the controller started (after this request).
    pub revision: u32,
    pub _reserved: u32,
    /// The controller's count of control ticks from which `gains` apply (the
    /// telemetry sequence number too, until the first fault record).
    pub effective_tick: u64,
    /// Gains in effect (after an accepted change, the new ones).
    pub gains: [f64; N_GAINS],
    /// Live bounds, inclusive: a SET value must lie in [min, max].
    pub min: [f64; N_GAINS],
    pub max: [f64; N_GAINS],
    /// Why the request was refused (UTF-8, NUL-padded; empty when accepted):
    /// names the field, the value and the bound.
    #[serde(with = "BigArray")]
    pub reason: [u8; PARAM_REASON_LEN],
}

impl Default for ParamResponse {
    fn default() -> Self {
        Self {
            header: Header::default(),
            request_seq: 0,
            status: 0,
            field: PARAM_NO_FIELD,
            revision: 0,
            _reserved: 0,
            effective_tick: 0,
            gains: [0.0; N_GAINS],
            min: [0.0; N_GAINS],
            max: [0.0; N_GAINS],
            reason: [0; PARAM_REASON_LEN],
        }
    }
}

impl ParamResponse {
    /// `reason` as text, up to the first NUL (invalid UTF-8 is replaced).
    pub fn reason_str(&self) -> std::borrow::Cow<'_, str> {
        let end = self.reason.iter().position(|&b| b == 0).unwrap_or(PARAM_REASON_LEN);
        String::from_utf8_lossy(&self.reason[..end])
    }
}
