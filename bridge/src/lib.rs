//! `rtarm-bridge`: a running instance's telemetry, status and parameter service on Zenoh, for
//! monitors and tuning tools on another machine (docs/remote.md).
//!
//! The bridge is its own SCHED_OTHER process, never part of the controller's. It joins the
//! instance's iceoryx2 domain as one more telemetry subscriber and parameter client — in
//! real-time pacing the controller publishes telemetry with back-pressure `DiscardData`, so
//! a bridge that falls behind (a slow link, a stalled peer) loses messages on its own side,
//! counted as gaps from the sequence numbers, and never slows the control loop. Nothing
//! reaches the controller from the network but parameter requests, and those only with
//! `--allow-param-set`; no torque command crosses the network.
//!
//! Key expressions (`<k>` = `rtarm/@v<protocol version>/<instance>`, see [`Keys`]):
//!
//! | key | kind | payload |
//! | --- | --- | --- |
//! | `<k>/telemetry` | publication, every message | CDR `rtarm_msgs/msg/Telemetry` (the MCAP schema) |
//! | `<k>/joint_states` | publication, every message | CDR `sensor_msgs/msg/JointState` |
//! | `<k>/telemetry/decimated` | publication, `--decimate-hz` | CDR `rtarm_msgs/msg/Telemetry` |
//! | `<k>/status` | publication, once a second | JSON ([`status::Status`]) |
//! | `<k>/bridge` | liveliness token | — |
//! | `<k>/params` | queryable | get: no parameters; set: `?k-s=0.5;sigma1=5` → JSON answer |
//! | `<k>/schema/telemetry`, `<k>/schema/joint_states` | queryable | the `ros2msg` definitions |
//!
//! Zenoh never scouts from here: multicast and gossip scouting are off, the bridge listens
//! on the endpoints it is given (default `tcp/127.0.0.1:7447`, loopback) and connects only
//! to the ones it is told.

pub mod client;
pub mod join;
pub mod params;
pub mod status;

use anyhow::{anyhow, Context as _};
use rtarm_ipc::{shutdown, Inbox, IpcConfig, PubSubSettings, WakeStrategy};
use rtarm_protocol::{telemetry_flags, Instance, Telemetry, PROTOCOL_VERSION};
use rtarm_scenario::mcap_log::{self, JOINT_STATE_SCHEMA, TELEMETRY_SCHEMA};
use rtarm_scenario::ros2msg::encode_cdr;
use std::time::{Duration, Instant};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// Where the bridge listens when no endpoint is named: loopback only.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// The key expressions of one instance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

impl Keys {
    /// `rtarm/@v<PROTOCOL_VERSION>/<instance>`: the protocol version is part of every key,
    /// so a tool of another protocol version sees nothing rather than misreading it.
    pub fn new(instance: &Instance) -> Self {
        Self { prefix: format!("rtarm/@v{PROTOCOL_VERSION}/{}", instance.as_str()) }
    }
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
    pub fn telemetry(&self) -> String {
        format!("{}/telemetry", self.prefix)
    }
    pub fn telemetry_decimated(&self) -> String {
        format!("{}/telemetry/decimated", self.prefix)
    }
    pub fn joint_states(&self) -> String {
        format!("{}/joint_states", self.prefix)
    }
    pub fn status(&self) -> String {
        format!("{}/status", self.prefix)
    }
    pub fn liveliness(&self) -> String {
        format!("{}/bridge", self.prefix)
    }
    pub fn params(&self) -> String {
        format!("{}/params", self.prefix)
    }
    pub fn schema_telemetry(&self) -> String {
        format!("{}/schema/telemetry", self.prefix)
    }
    pub fn schema_joint_states(&self) -> String {
        format!("{}/schema/joint_states", self.prefix)
    }
}

/// The Zenoh side of the bridge.
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohOptions {
    /// Endpoints to listen on (`tcp/127.0.0.1:7447`); empty: listen nowhere.
    pub listen: Vec<String>,
    /// Endpoints to connect to (a router or a peer); empty: none.
    pub connect: Vec<String>,
    /// A Zenoh configuration file (JSON5) to start from, for authentication or TLS
    /// (docs/remote.md); the endpoints above and the scouting rule are applied over it.
    pub config_file: Option<std::path::PathBuf>,
}

impl Default for ZenohOptions {
    fn default() -> Self {
        Self { listen: vec![DEFAULT_LISTEN.to_string()], connect: Vec::new(), config_file: None }
    }
}

/// Everything the bridge needs.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    pub ipc: IpcConfig,
    pub zenoh: ZenohOptions,
    /// Rate of `<k>/telemetry/decimated`, in controller time, Hz.
    pub decimate_hz: f64,
    /// Forward `set` queries to the controller; without it they are refused.
    pub allow_param_set: bool,
    /// How long a parameter request may wait for the controller's answer.
    pub param_timeout: Duration,
    /// Stop after this long (`None`: until SIGINT/SIGTERM).
    pub duration: Option<Duration>,
}

/// Largest decimated rate, Hz: above it, subscribe to the full-rate stream.
pub const MAX_DECIMATE_HZ: f64 = 1000.0;

impl BridgeOptions {
    /// Errors name the option, the value and the bound.
    pub fn validate(&self) -> anyhow::Result<Instance> {
        let instance = self.ipc.validate().context("ipc settings")?;
        if !(self.decimate_hz.is_finite() && self.decimate_hz > 0.0 && self.decimate_hz <= MAX_DECIMATE_HZ) {
            anyhow::bail!("--decimate-hz {}: must lie in (0, {MAX_DECIMATE_HZ}] Hz", self.decimate_hz);
        }
        let t = self.param_timeout.as_secs_f64();
        if !(t > 0.0 && t <= 60.0) {
            anyhow::bail!("--param-timeout-s {t}: must lie in (0, 60] s");
        }
        for e in self.zenoh.listen.iter().chain(&self.zenoh.connect) {
            validate_endpoint(e)?;
        }
        Ok(instance)
    }
}

/// An endpoint is `tcp/<host>:<port>` (this build has the TCP transport only).
pub fn validate_endpoint(e: &str) -> anyhow::Result<()> {
    let Some(rest) = e.strip_prefix("tcp/") else {
        anyhow::bail!("endpoint {e:?}: must be tcp/<host>:<port> (this build of the bridge has the TCP transport only)");
    };
    let Some((host, port)) = rest.rsplit_once(':') else {
        anyhow::bail!("endpoint {e:?}: must be tcp/<host>:<port>, the port is missing");
    };
    if host.is_empty() {
        anyhow::bail!("endpoint {e:?}: the host is empty");
    }
    if port.parse::<u16>().is_err() {
        anyhow::bail!("endpoint {e:?}: port {port:?} must be a number in [0, 65535]");
    }
    Ok(())
}

/// Whether every listen endpoint is on loopback (127.0.0.0/8, ::1, localhost).
pub fn listens_on_loopback_only(listen: &[String]) -> bool {
    listen.iter().all(|e| {
        let host = e.strip_prefix("tcp/").and_then(|r| r.rsplit_once(':')).map_or("", |(h, _)| h);
        let host = host.trim_start_matches('[').trim_end_matches(']');
        host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|a| a.is_loopback())
    })
}

/// The Zenoh configuration: peer mode, no multicast or gossip scouting, the given endpoints.
pub fn zenoh_config(o: &ZenohOptions) -> anyhow::Result<zenoh::Config> {
    let mut c = match &o.config_file {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| anyhow!("Zenoh config {}: {e}", p.display()))?,
        None => zenoh::Config::default(),
    };
    let json = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
    let set = |c: &mut zenoh::Config, key: &str, value: &str| c.insert_json5(key, value).map_err(|e| anyhow!("Zenoh config {key} = {value}: {e}"));
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    set(&mut c, "listen/endpoints", &json(&o.listen))?;
    set(&mut c, "connect/endpoints", &json(&o.connect))?;
    Ok(c)
}

/// What a bridge did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BridgeReport {
    /// Telemetry messages published on `<k>/telemetry`.
    pub messages: u64,
    /// Telemetry messages missing between received ones (sequence-number jumps).
    pub gaps: u64,
    /// Messages published on `<k>/telemetry/decimated`.
    pub decimated: u64,
    /// Runs seen to their FINAL message.
    pub runs: u64,
    /// Parameter queries answered (including refusals and errors).
    pub param_queries: u64,
}

pub(crate) fn zerr(what: &str) -> impl FnOnce(zenoh::Error) -> anyhow::Error + '_ {
    move |e| anyhow!("{what}: {e}")
}

/// Runs the bridge until a signal or `duration`.
pub fn run(o: &BridgeOptions) -> anyhow::Result<BridgeReport> {
    let instance = o.validate()?;
    let keys = Keys::new(&instance);
    let node = rtarm_ipc::open_node(&o.ipc, "rtarm-bridge").context("cannot join the iceoryx2 domain")?;
    let session = zenoh::open(zenoh_config(&o.zenoh)?).wait().map_err(zerr("cannot open the Zenoh session"))?;
    let cdr = |schema: &str| Encoding::APPLICATION_CDR.with_schema(schema.to_string());
    // The full-rate streams block the bridge (not the controller) when the link is full, so
    // a subscriber gets every message the bridge received; the decimated and status
    // streams drop instead, so a slow link sees the latest.
    let telemetry_pub = session
        .declare_publisher(keys.telemetry())
        .encoding(cdr(TELEMETRY_SCHEMA))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr("cannot declare the telemetry publisher"))?;
    let joint_pub = session
        .declare_publisher(keys.joint_states())
        .encoding(cdr(JOINT_STATE_SCHEMA))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr("cannot declare the joint-state publisher"))?;
    let decimated_pub = session
        .declare_publisher(keys.telemetry_decimated())
        .encoding(cdr(TELEMETRY_SCHEMA))
        .congestion_control(CongestionControl::Drop)
        .wait()
        .map_err(zerr("cannot declare the decimated publisher"))?;
    let status_pub = session
        .declare_publisher(keys.status())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Drop)
        .wait()
        .map_err(zerr("cannot declare the status publisher"))?;
    let params_q = session.declare_queryable(keys.params()).wait().map_err(zerr("cannot declare the parameter queryable"))?;
    let schema_q = session.declare_queryable(format!("{}/schema/*", keys.prefix())).wait().map_err(zerr("cannot declare the schema queryable"))?;
    let _token = session.liveliness().declare_token(keys.liveliness()).wait().map_err(zerr("cannot declare the liveliness token"))?;
    let schemas = [(keys.schema_telemetry(), mcap_log::telemetry_definition()?), (keys.schema_joint_states(), mcap_log::joint_state_definition()?)];
    tracing::info!(prefix = keys.prefix(), listen = ?o.zenoh.listen, connect = ?o.zenoh.connect, "bridge up");

    let started = Instant::now();
    let mut report = BridgeReport::default();
    let mut window = status::Window::new(instance.as_str());
    let mut next_status = Instant::now() + Duration::from_secs(1);
    let mut inbox = Some(open_inbox(&node, &instance)?);
    let mut next_seq: Option<u64> = None;
    let mut next_decimated_t: Option<f64> = None;
    let mut resubscribe_at: Option<Instant> = None;
    let decimate_period = 1.0 / o.decimate_hz;
    loop {
        if shutdown::requested() || o.duration.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        let mut got = false;
        while let Some(m) = match &inbox {
            Some(i) => i.try_recv()?,
            None => None,
        } {
            got = true;
            // A restarted controller counts from 0 again.
            if next_seq.is_some_and(|n| m.header.seq < n.saturating_sub(1)) {
                next_seq = None;
                next_decimated_t = None;
            }
            let gap = next_seq.map_or(0, |n| m.header.seq.saturating_sub(n));
            report.gaps += gap;
            next_seq = Some(m.header.seq + 1);
            window.add(&m, gap);
            let now_ns = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
            let bytes = encode_cdr(&m)?;
            telemetry_pub.put(bytes.clone()).wait().map_err(zerr("cannot publish telemetry"))?;
            joint_pub.put(encode_cdr(&mcap_log::joint_state(&m, now_ns))?).wait().map_err(zerr("cannot publish joint states"))?;
            report.messages += 1;
            // Decimation in controller time: the first message, then the first at or after
            // each multiple of the period.
            if next_decimated_t.is_none_or(|t| m.t_s >= t - 1e-9 * decimate_period) {
                decimated_pub.put(bytes).wait().map_err(zerr("cannot publish decimated telemetry"))?;
                report.decimated += 1;
                let base = next_decimated_t.unwrap_or(m.t_s);
                let mut next = base + decimate_period;
                while next <= m.t_s {
                    next += decimate_period;
                }
                next_decimated_t = Some(next);
            }
            if m.flags & telemetry_flags::FINAL != 0 {
                // Leave, so the controller can exit (it waits for its telemetry subscribers
                // after its last message), and subscribe again for the next run once it is gone.
                inbox = None;
                report.runs += 1;
                next_seq = None;
                next_decimated_t = None;
                resubscribe_at = Some(Instant::now() + rtarm_daemon::runtime::TELEMETRY_LINGER + Duration::from_millis(500));
                break;
            }
        }
        if inbox.is_none() && resubscribe_at.is_some_and(|t| Instant::now() >= t) {
            inbox = Some(open_inbox(&node, &instance)?);
            resubscribe_at = None;
        }
        while let Ok(Some(q)) = params_q.try_recv() {
            report.param_queries += 1;
            params::answer(&q, &node, &instance, o.allow_param_set, o.param_timeout);
        }
        while let Ok(Some(q)) = schema_q.try_recv() {
            let key = q.key_expr().as_str().to_string();
            let r = match schemas.iter().find(|(k, _)| *k == key) {
                Some((k, text)) => q.reply(k.clone(), text.clone()).encoding(Encoding::TEXT_PLAIN).wait(),
                None => q.reply_err(format!("no schema at {key}: {} or {}", schemas[0].0, schemas[1].0)).wait(),
            };
            if let Err(e) = r {
                tracing::warn!("cannot answer a schema query: {e}");
            }
        }
        if Instant::now() >= next_status {
            next_status += Duration::from_secs(1);
            let s = window.take(inbox.is_some());
            status_pub.put(serde_json::to_vec(&s)?).wait().map_err(zerr("cannot publish the status"))?;
            tracing::info!(messages = s.messages, gaps = s.gaps, total = report.messages, "bridging");
        }
        if !got {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    drop(session);
    Ok(report)
}

fn open_inbox(node: &rtarm_ipc::Node, instance: &Instance) -> anyhow::Result<Inbox<Telemetry>> {
    Ok(Inbox::<Telemetry>::open(node, &instance.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Spin, 0)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_carry_the_protocol_version_and_the_instance() {
        let k = Keys::new(&Instance::new("arm-2").unwrap());
        assert_eq!(k.telemetry(), format!("rtarm/@v{PROTOCOL_VERSION}/arm-2/telemetry"));
        assert_eq!(k.params(), format!("rtarm/@v{PROTOCOL_VERSION}/arm-2/params"));
        assert_eq!(k.liveliness(), format!("rtarm/@v{PROTOCOL_VERSION}/arm-2/bridge"));
    }

    #[test]
    fn endpoints_are_checked_and_loopback_is_recognised() {
        assert!(validate_endpoint("tcp/127.0.0.1:7447").is_ok());
        assert!(validate_endpoint("tcp/[::1]:7447").is_ok());
        let e = validate_endpoint("udp/127.0.0.1:7447").unwrap_err().to_string();
        assert!(e.contains("TCP transport only"), "{e}");
        let e = validate_endpoint("tcp/127.0.0.1").unwrap_err().to_string();
        assert!(e.contains("port is missing"), "{e}");
        let e = validate_endpoint("tcp/127.0.0.1:70000").unwrap_err().to_string();
        assert!(e.contains("[0, 65535]"), "{e}");
        assert!(listens_on_loopback_only(&["tcp/127.0.0.1:7447".into(), "tcp/[::1]:1".into(), "tcp/localhost:2".into()]));
        assert!(!listens_on_loopback_only(&["tcp/0.0.0.0:7447".into()]));
        assert!(!listens_on_loopback_only(&["tcp/192.168.1.5:7447".into()]));
    }

    #[test]
    fn the_zenoh_config_never_scouts() {
        let c = zenoh_config(&ZenohOptions::default()).unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("scouting/gossip/enabled").unwrap(), "false");
        assert_eq!(c.get_json("listen/endpoints").unwrap(), "[\"tcp/127.0.0.1:7447\"]");
        assert_eq!(c.get_json("mode").unwrap(), "\"peer\"");
    }

    #[test]
    fn options_name_the_bad_value_and_the_bound() {
        let mut o = BridgeOptions {
            ipc: IpcConfig::default(),
            zenoh: ZenohOptions::default(),
            decimate_hz: 0.0,
            allow_param_set: false,
            param_timeout: Duration::from_secs(1),
            duration: None,
        };
        let e = o.validate().unwrap_err().to_string();
        assert_eq!(e, "--decimate-hz 0: must lie in (0, 1000] Hz");
        o.decimate_hz = 10.0;
        o.param_timeout = Duration::from_secs(61);
        assert_eq!(o.validate().unwrap_err().to_string(), "--param-timeout-s 61: must lie in (0, 60] s");
    }
}
