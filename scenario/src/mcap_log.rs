//! Telemetry as MCAP with ROS 2 messages (`docs/recording.md`): the format Foxglove,
//! PlotJuggler, Rerun and `ros2 bag` open.
//!
//! Channels, both `cdr`-encoded with `ros2msg` schemas:
//! * `/rtarm/<instance>/joint_states` (the instance name as a ROS 2 name token,
//!   [`topic_name_part`]): `sensor_msgs/msg/JointState` — joint names, θ (rad),
//!   θ̇ (rad/s) and the torque sent τ (N m) as position, velocity, effort;
//! * `/rtarm/<instance>/telemetry`: `rtarm_msgs/msg/Telemetry`, every field of
//!   `rtarm_protocol::Telemetry` in its order, the schema generated from the struct
//!   ([`crate::ros2msg`]; pinned by `scenario/tests/mcap.rs`).
//!
//! Time: a message's log and publish time, and the JointState stamp, are the run's start
//! (the log's `created_unix_s`) plus the tick's controller time `t_s`, in nanoseconds since
//! the Unix epoch; the telemetry's own `header.stamp_ns` (the daemon's CLOCK_MONOTONIC) is
//! kept in the message. The MCAP sequence number is the telemetry's `header.seq` (modulo 2³²).
//! The scenario file is an attachment (`scenario.toml`, `application/toml`) and the log's
//! metadata a metadata record `rtarm`. Chunks are zstd-compressed and hold about one second
//! of a 1 kHz run each, so a writer that dies loses at most about a second.

use crate::ros2msg::{decode_cdr, definition, encode_cdr};
use crate::telemetry_log::{LogMeta, LogContents};
use anyhow::{bail, Context as _};
use rtarm_protocol::{Telemetry, N_JOINTS};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

/// ROS 2 `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

/// ROS 2 `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StdHeader {
    pub stamp: Time,
    pub frame_id: String,
}

/// ROS 2 `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub header: StdHeader,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

/// Schema name of the telemetry channel.
pub const TELEMETRY_SCHEMA: &str = "rtarm_msgs/msg/Telemetry";
/// Schema name of the joint-state channel.
pub const JOINT_STATE_SCHEMA: &str = "sensor_msgs/msg/JointState";
/// Chunk size: about one second of a 1 kHz run (a telemetry message is ~570 bytes in CDR,
/// a JointState ~130).
pub const CHUNK_BYTES: u64 = 700 * 1000;

/// The ROS 2 name of a Rust struct of the recording.
fn ros_name(rust: &str) -> String {
    match rust {
        "Time" => "builtin_interfaces/Time".into(),
        "StdHeader" => "std_msgs/Header".into(),
        "JointState" => "sensor_msgs/JointState".into(),
        other => format!("rtarm_msgs/{other}"),
    }
}

/// The `ros2msg` schema of the telemetry channel.
pub fn telemetry_definition() -> anyhow::Result<String> {
    let sample = Telemetry::default();
    Ok(definition(&sample, &ros_name)?)
}

/// The `ros2msg` schema of the joint-state channel (the ROS 2 definition's fields).
pub fn joint_state_definition() -> anyhow::Result<String> {
    Ok(definition(&joint_state(&Telemetry::default(), 0), &ros_name)?)
}

/// Joint names in the recording: `joint1` .. `jointN`, base to tip.
pub fn joint_names() -> Vec<String> {
    (1..=N_JOINTS).map(|i| format!("joint{i}")).collect()
}

/// The `sensor_msgs/msg/JointState` of one tick (θ, θ̇, τ), stamped `time_ns` (ns since the epoch).
pub fn joint_state(t: &Telemetry, time_ns: u64) -> JointState {
    JointState {
        header: StdHeader { stamp: ros_time(time_ns), frame_id: String::new() },
        name: joint_names(),
        position: t.theta.to_vec(),
        velocity: t.theta_dot.to_vec(),
        effort: t.tau.to_vec(),
    }
}

fn ros_time(ns: u64) -> Time {
    Time { sec: (ns / 1_000_000_000).min(i32::MAX as u64) as i32, nanosec: (ns % 1_000_000_000) as u32 }
}

/// The time of a tick in the recording: the run's start plus its controller time, ns.
pub fn message_time_ns(meta: &LogMeta, t: &Telemetry) -> u64 {
    let t_ns = if t.t_s.is_finite() && t.t_s > 0.0 { (t.t_s * 1e9).round() as u64 } else { 0 };
    meta.created_unix_s.saturating_mul(1_000_000_000).saturating_add(t_ns)
}

/// `instance` as a ROS 2 name token: every character other than an ASCII letter, digit
/// or `_` becomes `_` (ROS 2 names allow no `-`), and a leading digit gets a `_` before it.
pub fn topic_name_part(instance: &str) -> String {
    let mut s: String = instance.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect();
    if s.starts_with(|c: char| c.is_ascii_digit()) {
        s.insert(0, '_');
    }
    s
}

/// Writes an MCAP recording of telemetry, message by message.
pub struct McapWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    meta: LogMeta,
    telemetry_channel: u16,
    joint_channel: u16,
    messages: u64,
}

impl McapWriter<BufWriter<File>> {
    /// Creates `path` (truncating it) for the run described by `meta`, whose instance is `instance`.
    pub fn create(path: &Path, meta: &LogMeta, instance: &str) -> anyhow::Result<Self> {
        let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        McapWriter::new(BufWriter::new(file), meta, instance).with_context(|| format!("cannot write {}", path.display()))
    }
}

impl<W: Write + Seek> McapWriter<W> {
    pub fn new(w: W, meta: &LogMeta, instance: &str) -> anyhow::Result<Self> {
        if instance.is_empty() {
            bail!("instance: must not be empty (it is part of the topic names)");
        }
        let topic_instance = topic_name_part(instance);
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_BYTES))
            .profile("ros2")
            .library(concat!("rtarm ", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        let tel_schema = writer.add_schema(TELEMETRY_SCHEMA, "ros2msg", telemetry_definition()?.as_bytes())?;
        let js_schema = writer.add_schema(JOINT_STATE_SCHEMA, "ros2msg", joint_state_definition()?.as_bytes())?;
        let none = BTreeMap::new();
        let telemetry_channel = writer.add_channel(tel_schema, &format!("/rtarm/{topic_instance}/telemetry"), "cdr", &none)?;
        let joint_channel = writer.add_channel(js_schema, &format!("/rtarm/{topic_instance}/joint_states"), "cdr", &none)?;
        let created_ns = meta.created_unix_s.saturating_mul(1_000_000_000);
        writer.attach(&mcap::Attachment {
            log_time: created_ns,
            create_time: created_ns,
            name: "scenario.toml".into(),
            media_type: "application/toml".into(),
            data: std::borrow::Cow::Borrowed(meta.scenario_toml.as_bytes()),
        })?;
        let mut m = BTreeMap::new();
        m.insert("scenario_name".to_string(), meta.scenario_name.clone());
        m.insert("pacing".to_string(), meta.pacing.clone());
        m.insert("rate_hz".to_string(), format!("{}", meta.rate_hz));
        m.insert("created_unix_s".to_string(), meta.created_unix_s.to_string());
        m.insert("protocol_version".to_string(), rtarm_protocol::PROTOCOL_VERSION.to_string());
        m.insert("instance".to_string(), instance.to_string());
        writer.write_metadata(&mcap::records::Metadata { name: "rtarm".into(), metadata: m })?;
        Ok(McapWriter { writer, meta: meta.clone(), telemetry_channel, joint_channel, messages: 0 })
    }

    /// Appends one tick: its telemetry and its joint state.
    pub fn append(&mut self, t: &Telemetry) -> anyhow::Result<()> {
        let time = message_time_ns(&self.meta, t);
        let header = |channel_id| mcap::records::MessageHeader { channel_id, sequence: t.header.seq as u32, log_time: time, publish_time: time };
        self.writer.write_to_known_channel(&header(self.telemetry_channel), &encode_cdr(t)?)?;
        self.writer.write_to_known_channel(&header(self.joint_channel), &encode_cdr(&joint_state(t, time))?)?;
        self.messages += 2;
        Ok(())
    }

    /// Ends the file (summary and index) and returns the number of messages written.
    pub fn finish(mut self) -> anyhow::Result<u64> {
        self.writer.finish()?;
        self.writer.into_inner().flush()?;
        Ok(self.messages)
    }
}

/// Converts a telemetry recording (a `.rtlog`, or an MCAP file: [`read_recording`]) to
/// MCAP. A damaged log is converted as far as it reads, with a warning naming what was
/// left out.
pub fn export_mcap(log: &Path, out: &Path, instance: &str) -> anyhow::Result<u64> {
    let contents: LogContents = read_recording(log)?;
    if !contents.is_intact() {
        tracing::warn!(skipped = contents.skipped.len(), truncated = contents.truncation.is_some(),
            "{}: damaged stretches are left out of the MCAP recording", log.display());
    }
    write_mcap(&contents, out, instance)
}

/// Writes `contents` (a telemetry log as read) as the MCAP file `out`; returns the
/// number of messages written.
pub fn write_mcap(contents: &LogContents, out: &Path, instance: &str) -> anyhow::Result<u64> {
    let mut w = McapWriter::create(out, &contents.meta, instance)?;
    for t in &contents.frames {
        w.append(t).with_context(|| format!("cannot write {}", out.display()))?;
    }
    w.finish().with_context(|| format!("cannot finish {}", out.display()))
}

/// The 8 bytes an MCAP file starts with.
pub const MCAP_MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// A telemetry recording in either format, told apart by its first bytes: an MCAP file
/// written by [`McapWriter`] (its metadata record and scenario attachment give the log's
/// metadata back), else a `.rtlog` ([`crate::telemetry_log::read_log`]).
pub fn read_recording(path: &Path) -> anyhow::Result<LogContents> {
    let mut head = [0u8; 8];
    let n = {
        use std::io::Read;
        let mut f = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        f.read(&mut head).with_context(|| format!("cannot read {}", path.display()))?
    };
    if n < 8 || &head != MCAP_MAGIC {
        return Ok(crate::telemetry_log::read_log(path)?);
    }
    let c = read_mcap(path)?;
    let field = |k: &str| c.metadata.get(k).ok_or_else(|| anyhow::anyhow!("{}: the rtarm metadata record has no {k:?} (not an rtarm recording?)", path.display()));
    let meta = LogMeta {
        scenario_name: field("scenario_name")?.clone(),
        scenario_toml: c.scenario_toml.clone().ok_or_else(|| anyhow::anyhow!("{}: no scenario.toml attachment", path.display()))?,
        pacing: field("pacing")?.clone(),
        rate_hz: field("rate_hz")?.parse().with_context(|| format!("{}: metadata rate_hz", path.display()))?,
        created_unix_s: field("created_unix_s")?.parse().with_context(|| format!("{}: metadata created_unix_s", path.display()))?,
    };
    if let Some(v) = c.metadata.get("protocol_version") {
        anyhow::ensure!(
            v == &rtarm_protocol::PROTOCOL_VERSION.to_string(),
            "{}: recorded with protocol version {v}; this build uses protocol version {}",
            path.display(),
            rtarm_protocol::PROTOCOL_VERSION
        );
    }
    Ok(LogContents { meta, frames: c.telemetry, skipped: Vec::new(), truncation: None })
}

/// What [`read_mcap`] found: the telemetry and joint states in file order.
#[derive(Debug, Clone)]
pub struct McapContents {
    pub telemetry: Vec<Telemetry>,
    pub joint_states: Vec<JointState>,
    /// The `rtarm` metadata record.
    pub metadata: BTreeMap<String, String>,
    /// The scenario attachment's text.
    pub scenario_toml: Option<String>,
}

/// Reads an MCAP recording written by [`McapWriter`] (any file with those schemas).
pub fn read_mcap(path: &Path) -> anyhow::Result<McapContents> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut telemetry = Vec::new();
    let mut joint_states = Vec::new();
    for m in mcap::MessageStream::new(&bytes).with_context(|| format!("{} is not an MCAP file", path.display()))? {
        let m = m.with_context(|| format!("{}: a damaged record", path.display()))?;
        let schema = m.channel.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("");
        match schema {
            TELEMETRY_SCHEMA => telemetry.push(decode_cdr::<Telemetry>(&m.data).map_err(|e| anyhow::anyhow!("{}: telemetry message {}: {e}", path.display(), m.sequence))?),
            JOINT_STATE_SCHEMA => joint_states.push(decode_cdr::<JointState>(&m.data).map_err(|e| anyhow::anyhow!("{}: joint state {}: {e}", path.display(), m.sequence))?),
            _ => {}
        }
    }
    let summary = mcap::read::Summary::read(&bytes)?.ok_or_else(|| anyhow::anyhow!("{}: no summary section (the writer did not finish)", path.display()))?;
    let mut metadata = BTreeMap::new();
    for idx in &summary.metadata_indexes {
        let md = mcap::read::metadata(&bytes, idx)?;
        if md.name == "rtarm" {
            metadata = md.metadata;
        }
    }
    let mut scenario_toml = None;
    for idx in &summary.attachment_indexes {
        let a = mcap::read::attachment(&bytes, idx)?;
        if a.name == "scenario.toml" {
            scenario_toml = Some(String::from_utf8_lossy(&a.data).into_owned());
        }
    }
    Ok(McapContents { telemetry, joint_states, metadata, scenario_toml })
}
