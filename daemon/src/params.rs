//! Live parameter changes: the controller's side of the parameter service
//! (`rtarm/<instance>/controller/params`, see `rtarm_protocol::ParamRequest`)
//! and a client for tools and tests.
//!
//! The control thread polls the service once per tick, after the tick's
//! command and telemetry are out, and answers at most one request per tick.
//! Checking a request allocates nothing (the refusal reason is formatted into
//! the response's fixed buffer); an accepted change takes effect on the next
//! tick and shows in every later telemetry message (`gains`,
//! `param_revision`). A change is all-or-nothing: one value out of its live
//! bound refuses the whole request, and the refusal names the field, the value
//! and the bound.
//!
//! `alpha` is never changed live: it is the pole of the torque filter of
//! Eq. (32) and of the regressor filter P (controller-notes 2), whose states
//! were built with the old value; a change needs a restart.

use rtarm_control::config::Gains;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use rtarm_ipc::{IpcError, Node};
use rtarm_protocol::{
    gain, param_op, param_service, param_status, Header, ParamRequest, ParamResponse, N_GAINS, PARAM_NO_FIELD,
    PARAM_REASON_LEN, PROTOCOL_VERSION,
};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// `[live-params]` of the daemon config: whether the service runs and the
/// inclusive bounds a live change must stay within. A range left out defaults
/// to a decade either way of the configured gain, within the gain's
/// structural range (`Gains::validate`): [g/10, min(10 g, 1e4)] (k-y: 1e3),
/// and for k_s, which may be 0, [0, min(max(10 k_s, 10), 1e4)]. With the
/// paper's gains: sigma1 [0.4, 40], sigma2 [0.8, 80], k-n [0.8, 80],
/// k-y [0.1, 10], k-s [0, 20].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct LiveParamsConfig {
    /// Serve changes (reads are always served). Default: true.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub enabled: Option<bool>,
    /// [min, max] of sigma1, 1/s.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "rtarm_model::exact::option_array")]
    pub sigma1: Option<[f64; 2]>,
    /// [min, max] of sigma2, 1/s.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "rtarm_model::exact::option_array")]
    pub sigma2: Option<[f64; 2]>,
    /// [min, max] of k_n, 1/s.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "rtarm_model::exact::option_array")]
    pub k_n: Option<[f64; 2]>,
    /// [min, max] of k_y.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "rtarm_model::exact::option_array")]
    pub k_y: Option<[f64; 2]>,
    /// [min, max] of k_s (0 switches the sub-task off).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "rtarm_model::exact::option_array")]
    pub k_s: Option<[f64; 2]>,
}

/// A `[live-params]` section that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LiveParamsConfigError {
    #[error("live-params.{field} = [{min}, {max}] is invalid: {bound}")]
    Bounds { field: &'static str, min: f64, max: f64, bound: &'static str },
    #[error("controller.gains.{field} = {value} lies outside live-params.{field} = [{min}, {max}]: the configured gain must be inside its live bounds")]
    StartOutside { field: &'static str, value: f64, min: f64, max: f64 },
}

/// name, configured range, configured gain, whether 0 is allowed, structural maximum.
type Range = (&'static str, Option<[f64; 2]>, f64, bool, f64);

impl LiveParamsConfig {
    pub fn enabled(&self) -> bool {
        self.enabled.unwrap_or(true)
    }

    fn ranges(&self, g: &Gains) -> [Range; 5] {
        [
            ("sigma1", self.sigma1, g.sigma1, false, 1e4),
            ("sigma2", self.sigma2, g.sigma2, false, 1e4),
            ("k-n", self.k_n, g.k_n, false, 1e4),
            ("k-y", self.k_y, g.k_y, false, 1e3),
            ("k-s", self.k_s, g.k_s, true, 1e4),
        ]
    }

    fn range_or_default(r: &Range) -> [f64; 2] {
        let &(_, given, g, zero_ok, hi) = r;
        given.unwrap_or(if zero_ok { [0.0, (10.0 * g).max(10.0).min(hi)] } else { [g / 10.0, (10.0 * g).min(hi)] })
    }

    /// Inclusive [min, max] per gain index ([`gain`]); alpha's is its
    /// configured value (it is not live).
    pub fn bounds(&self, start: &Gains) -> ([f64; N_GAINS], [f64; N_GAINS]) {
        let r = self.ranges(start).map(|r| Self::range_or_default(&r));
        let b = [[start.alpha, start.alpha], r[0], r[1], r[2], r[3], r[4]];
        (b.map(|r| r[0]), b.map(|r| r[1]))
    }

    /// Each configured range finite, min <= max, inside the gain's structural
    /// range (`Gains::validate`), and the configured gain inside it.
    pub fn validate(&self, start: &Gains) -> Result<(), LiveParamsConfigError> {
        for r in self.ranges(start) {
            let (field, given, value, zero_ok, hi) = r;
            let [min, max] = Self::range_or_default(&r);
            if given.is_some() {
                let bound = match (zero_ok, hi == 1e3) {
                    (true, _) => "need 0 <= min <= max <= 1e4",
                    (false, true) => "need 0 < min <= max <= 1e3",
                    (false, false) => "need 0 < min <= max <= 1e4",
                };
                let lo_ok = if zero_ok { min >= 0.0 } else { min > 0.0 };
                if !(min.is_finite() && max.is_finite() && lo_ok && min <= max && max <= hi) {
                    return Err(LiveParamsConfigError::Bounds { field, min, max, bound });
                }
            }
            if !(value >= min && value <= max) {
                return Err(LiveParamsConfigError::StartOutside { field, value, min, max });
            }
        }
        Ok(())
    }
}

/// The gains as the wire's array, indexed by [`gain`].
pub fn gains_array(g: &Gains) -> [f64; N_GAINS] {
    [g.alpha, g.sigma1, g.sigma2, g.k_n, g.k_y, g.k_s]
}

/// The wire's array as gains (inverse of [`gains_array`]).
pub fn gains_from_array(a: &[f64; N_GAINS]) -> Gains {
    Gains { alpha: a[gain::ALPHA], sigma1: a[gain::SIGMA1], sigma2: a[gain::SIGMA2], k_n: a[gain::K_N], k_y: a[gain::K_Y], k_s: a[gain::K_S] }
}

/// Writes into a fixed byte buffer, dropping what does not fit (never allocates).
struct ReasonWriter<'a> {
    buf: &'a mut [u8; PARAM_REASON_LEN],
    len: usize,
}

impl std::fmt::Write for ReasonWriter<'_> {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        // Keep one NUL at the end; cut at a char boundary.
        let room = PARAM_REASON_LEN - 1 - self.len;
        let mut n = s.len().min(room);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        self.buf[self.len..self.len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len += n;
        Ok(())
    }
}

/// The verdict on one request, before it is sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Read only.
    Read,
    /// Accepted: the new gains.
    Changed(Gains),
    /// Refused ([`param_status`] REJECTED or BAD_REQUEST); the response holds the reason.
    Refused,
}

/// Checks `req` against the live bounds and fills `resp` (status, field,
/// reason, bounds, the gains in effect afterwards). `revision` and
/// `effective_tick` are the caller's. Allocation-free.
pub fn decide(
    req: &ParamRequest,
    instance_id: u32,
    cfg: &LiveParamsConfig,
    start: &Gains,
    current: &Gains,
    resp: &mut ParamResponse,
) -> Verdict {
    let (min, max) = cfg.bounds(start);
    resp.request_seq = req.header.seq;
    resp.min = min;
    resp.max = max;
    resp.gains = gains_array(current);
    resp.field = PARAM_NO_FIELD;
    resp.reason = [0; PARAM_REASON_LEN];
    let refuse = |resp: &mut ParamResponse, status: u32, field: u32, args: std::fmt::Arguments<'_>| {
        resp.status = status;
        resp.field = field;
        let mut w = ReasonWriter { buf: &mut resp.reason, len: 0 };
        let _ = w.write_fmt(args);
        Verdict::Refused
    };
    let h = req.header;
    if h.protocol_version != PROTOCOL_VERSION {
        return refuse(resp, param_status::BAD_REQUEST, PARAM_NO_FIELD, format_args!(
            "header.protocol_version = {} but the controller speaks {PROTOCOL_VERSION}", h.protocol_version));
    }
    if h.instance_id != instance_id {
        return refuse(resp, param_status::BAD_REQUEST, PARAM_NO_FIELD, format_args!(
            "header.instance_id = {:#010x} is not this controller's ({instance_id:#010x})", h.instance_id));
    }
    match req.op {
        param_op::GET => {
            resp.status = param_status::ACCEPTED;
            return Verdict::Read;
        }
        param_op::SET => {}
        op => {
            return refuse(resp, param_status::BAD_REQUEST, PARAM_NO_FIELD, format_args!(
                "op = {op} is unknown: 1 (get) or 2 (set)"));
        }
    }
    let all = (1u32 << N_GAINS) - 1;
    if req.set_mask == 0 || req.set_mask & !all != 0 {
        return refuse(resp, param_status::BAD_REQUEST, PARAM_NO_FIELD, format_args!(
            "set_mask = {:#x} is invalid: a set needs at least one of bits 0-{}", req.set_mask, N_GAINS - 1));
    }
    if !cfg.enabled() {
        return refuse(resp, param_status::REJECTED, PARAM_NO_FIELD, format_args!(
            "live changes are disabled by the daemon config (live-params.enabled = false)"));
    }
    if req.set_mask & (1 << gain::ALPHA) != 0 {
        return refuse(resp, param_status::REJECTED, gain::ALPHA as u32, format_args!(
            "alpha cannot change while running: it is the pole of the Eq. (32) filter states; set it in the config and restart"));
    }
    let mut next = gains_array(current);
    for i in 0..N_GAINS {
        if req.set_mask & (1 << i) == 0 {
            continue;
        }
        let v = req.gains[i];
        if !(v >= min[i] && v <= max[i]) {
            return refuse(resp, param_status::REJECTED, i as u32, format_args!(
                "{} = {v} is out of range: must lie in [{}, {}] (live-params.{})", gain::NAMES[i], min[i], max[i], gain::NAMES[i]));
        }
        next[i] = v;
    }
    resp.status = param_status::ACCEPTED;
    resp.gains = next;
    Verdict::Changed(gains_from_array(&next))
}

type ParamServer = Server<ipc::Service, ParamRequest, (), ParamResponse, ()>;

/// The controller's end of the parameter service.
pub struct ParamService {
    _service: iceoryx2::service::port_factory::request_response::PortFactory<ipc::Service, ParamRequest, (), ParamResponse, ()>,
    server: ParamServer,
    instance_id: u32,
    cfg: LiveParamsConfig,
    start: Gains,
    revision: u32,
    responses: u64,
}

/// What one poll of the service did (for the caller's log, after the tick).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Polled {
    Nothing,
    Read,
    Changed { from: Gains, to: Gains, revision: u32 },
    Refused { status: u32, field: u32, reason: [u8; PARAM_REASON_LEN] },
    /// The service failed (receive or send); the loop goes on without the answer.
    Failed,
}

fn open_service(
    node: &Node,
    name: &str,
) -> Result<iceoryx2::service::port_factory::request_response::PortFactory<ipc::Service, ParamRequest, (), ParamResponse, ()>, IpcError> {
    let service_name: ServiceName = name
        .try_into()
        .map_err(|e| IpcError::Setup { what: format!("use the service name {name:?}"), detail: format!("{e:?}") })?;
    node.service_builder(&service_name)
        .request_response::<ParamRequest, ParamResponse>()
        .max_servers(param_service::MAX_SERVERS)
        .max_clients(param_service::MAX_CLIENTS)
        .max_nodes(param_service::MAX_NODES)
        .max_active_requests_per_client(param_service::MAX_ACTIVE_REQUESTS_PER_CLIENT)
        .max_loaned_requests(param_service::MAX_LOANED_REQUESTS)
        .max_response_buffer_size(param_service::MAX_RESPONSE_BUFFER_SIZE)
        .max_borrowed_responses_per_pending_response(param_service::MAX_BORROWED_RESPONSES_PER_PENDING_RESPONSE)
        .enable_safe_overflow_for_requests(param_service::SAFE_OVERFLOW_FOR_REQUESTS)
        .enable_safe_overflow_for_responses(param_service::SAFE_OVERFLOW_FOR_RESPONSES)
        .enable_fire_and_forget_requests(param_service::FIRE_AND_FORGET_REQUESTS)
        .open_or_create()
        .map_err(|e| IpcError::Setup { what: format!("open the request-response service {name:?}"), detail: format!("{e:?}") })
}

impl ParamService {
    pub fn open(node: &Node, name: &str, instance_id: u32, cfg: LiveParamsConfig, start: Gains) -> Result<Self, IpcError> {
        let service = open_service(node, name)?;
        let server = service
            .server_builder()
            .create()
            .map_err(|e| IpcError::Setup { what: format!("create the server of {name:?}"), detail: format!("{e:?}") })?;
        Ok(Self { _service: service, server, instance_id, cfg, start, revision: 0, responses: 0 })
    }

    /// Accepted changes so far.
    pub fn revision(&self) -> u32 {
        self.revision
    }

    /// Answers at most one waiting request. `current` is updated on an
    /// accepted change, which takes effect from `next_tick`.
    pub fn poll(&mut self, current: &mut Gains, next_tick: u64) -> Polled {
        let active = match self.server.receive() {
            Ok(Some(a)) => a,
            Ok(None) => return Polled::Nothing,
            Err(_) => return Polled::Failed,
        };
        let req = *active.payload();
        let mut resp = ParamResponse::default();
        let verdict = decide(&req, self.instance_id, &self.cfg, &self.start, current, &mut resp);
        let before = *current;
        if let Verdict::Changed(g) = verdict {
            *current = g;
            self.revision = self.revision.saturating_add(1);
        }
        resp.header = Header::new(self.instance_id, self.responses, rtarm_ipc::clock::now_ns());
        resp.revision = self.revision;
        resp.effective_tick = next_tick;
        self.responses += 1;
        let sent = match active.loan_uninit() {
            Ok(r) => r.write_payload(resp).send().is_ok(),
            Err(_) => false,
        };
        match verdict {
            _ if !sent => Polled::Failed,
            Verdict::Read => Polled::Read,
            Verdict::Changed(to) => Polled::Changed { from: before, to, revision: self.revision },
            Verdict::Refused => Polled::Refused { status: resp.status, field: resp.field, reason: resp.reason },
        }
    }
}

/// A client of the parameter service (the `rtarm param` command, tests).
pub struct ParamClient {
    _service: iceoryx2::service::port_factory::request_response::PortFactory<ipc::Service, ParamRequest, (), ParamResponse, ()>,
    client: iceoryx2::port::client::Client<ipc::Service, ParamRequest, (), ParamResponse, ()>,
    instance_id: u32,
    seq: u64,
}

impl ParamClient {
    /// Opens the service of `instance` (it must exist: the daemon creates it).
    pub fn open(node: &Node, instance: &rtarm_protocol::Instance) -> Result<Self, IpcError> {
        let name = instance.params_service();
        let service = open_service(node, &name)?;
        let client = service
            .client_builder()
            .create()
            .map_err(|e| IpcError::Setup { what: format!("create a client of {name:?}"), detail: format!("{e:?}") })?;
        Ok(Self { _service: service, client, instance_id: instance.id(), seq: 0 })
    }

    /// Number of servers (controllers) connected.
    pub fn servers(&self) -> usize {
        self._service.dynamic_config().number_of_servers()
    }

    /// Sends `req` (its header is filled in) and waits up to `timeout` for the answer.
    pub fn call(&mut self, mut req: ParamRequest, timeout: std::time::Duration) -> Result<ParamResponse, IpcError> {
        req.header = Header::new(self.instance_id, self.seq, rtarm_ipc::clock::now_ns());
        self.seq += 1;
        let pending = self
            .client
            .loan_uninit()
            .map_err(IpcError::Loan)?
            .write_payload(req)
            .send()
            .map_err(|e| IpcError::Setup { what: "send a parameter request".into(), detail: format!("{e:?}") })?;
        let end = std::time::Instant::now() + timeout;
        loop {
            match pending.receive() {
                Ok(Some(r)) => return Ok(*r.payload()),
                Ok(None) => {}
                Err(e) => return Err(IpcError::Receive(e)),
            }
            if std::time::Instant::now() >= end {
                return Err(IpcError::Setup {
                    what: "get an answer from the controller's parameter service".into(),
                    detail: format!("no response within {} ms", timeout.as_millis()),
                });
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
    }

    /// Reads the gains in effect and the live bounds.
    pub fn get(&mut self, timeout: std::time::Duration) -> Result<ParamResponse, IpcError> {
        self.call(ParamRequest { op: param_op::GET, ..Default::default() }, timeout)
    }

    /// Changes the named gains (all-or-nothing).
    pub fn set(&mut self, changes: &[(usize, f64)], timeout: std::time::Duration) -> Result<ParamResponse, IpcError> {
        let mut req = ParamRequest { op: param_op::SET, ..Default::default() };
        for &(i, v) in changes {
            req.set_mask |= 1 << i;
            req.gains[i] = v;
        }
        self.call(req, timeout)
    }
}

/// The index of a gain by its config name (`k-s`; `k_s` is accepted too).
pub fn gain_index(name: &str) -> Option<usize> {
    let n = name.replace('_', "-");
    gain::NAMES.iter().position(|g| *g == n)
}
