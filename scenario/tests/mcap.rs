//! The MCAP recording (scenario/src/mcap_log.rs): schemas pinned, and a round trip
//! through the file that keeps every telemetry value bit for bit.
//! The independent reader (Python `mcap` + `mcap-ros2-support`) is in
//! tests/tests/mcap_reader.rs.

use rtarm_protocol::{Header, Telemetry, N_JOINTS};
use rtarm_scenario::mcap_log::{self, McapWriter};
use rtarm_scenario::telemetry_log::LogMeta;
use std::path::Path;

const SEP: &str = "================================================================================\n";

/// A .msg file without its comment lines (the pinned text is what remains).
fn msg_file(rel: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines().filter(|l| !l.starts_with('#')).map(|l| format!("{l}\n")).collect()
}

#[test]
fn the_telemetry_schema_is_deploy_ros2_rtarm_msgs() {
    let pinned = format!(
        "{}{SEP}MSG: rtarm_msgs/Header\n{}",
        msg_file("deploy/ros2/rtarm_msgs/msg/Telemetry.msg"),
        msg_file("deploy/ros2/rtarm_msgs/msg/Header.msg")
    );
    let generated = mcap_log::telemetry_definition().unwrap();
    assert_eq!(
        generated, pinned,
        "rtarm_protocol::Telemetry changed: regenerate deploy/ros2/rtarm_msgs/msg/*.msg with \
         `cargo run -p rtarm-scenario --example ros2_schema -- telemetry` (split at the MSG: line)"
    );
    // Every field of the wire struct is in it, in source order (a cross-check of the
    // generator against the struct's text in protocol/src/messages.rs).
    let src = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../protocol/src/messages.rs")).unwrap();
    let body = src.split("pub struct Telemetry {").nth(1).unwrap().split("\n}").next().unwrap();
    let fields: Vec<&str> = body
        .lines()
        .filter_map(|l| l.trim().strip_prefix("pub "))
        .map(|l| l.split(':').next().unwrap())
        .collect();
    let names: Vec<&str> = generated.split(SEP).next().unwrap().lines().map(|l| l.rsplit(' ').next().unwrap()).collect();
    assert_eq!(names, fields);
}

#[test]
fn the_joint_state_schema_is_the_ros2_definition() {
    // sensor_msgs/msg/JointState, std_msgs/msg/Header and builtin_interfaces/msg/Time as
    // ROS 2 defines them (comments and constants left out).
    let ros2 = format!(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n\
         {SEP}MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
         {SEP}MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    );
    assert_eq!(mcap_log::joint_state_definition().unwrap(), ros2);
}

fn meta() -> LogMeta {
    LogMeta {
        scenario_name: "round-trip".into(),
        scenario_toml: "name = \"round-trip\"\n".into(),
        pacing: "fast".into(),
        rate_hz: 1000.0,
        created_unix_s: 1_766_000_000,
    }
}

/// Frames whose every field differs from tick to tick (and from the others).
fn frames(n: u64) -> Vec<Telemetry> {
    (0..n)
        .map(|k| {
            let v = |i: usize| (k as f64) * 0.001 + i as f64 * 0.1 + 1.0 / 3.0;
            let mut t = Telemetry {
                header: Header { protocol_version: rtarm_protocol::PROTOCOL_VERSION, instance_id: 77, seq: k, stamp_ns: 5_000 + k * 1_000_000 },
                state_seq: k,
                t_s: k as f64 * 0.001,
                state_t_s: k as f64 * 0.001,
                wake_latency_ns: -(k as i64),
                compute_ns: 1000 + k,
                flags: k as u32 & 7,
                fault: (k % 5) as u32,
                heap_allocations: if k == 0 { u32::MAX } else { 2 },
                ..Telemetry::default()
            };
            for i in 0..N_JOINTS {
                t.theta[i] = v(i);
                t.theta_dot[i] = -v(i + 3);
                t.tau[i] = v(i + 6) * 10.0;
                t.z[i] = f64::from_bits(v(i).to_bits() ^ 1);
            }
            for (i, p) in t.phi_hat.iter_mut().enumerate() {
                *p = v(i + 20);
            }
            t.gains = [1.0, 4.0, 8.0, 8.0, 1.0, 2.0];
            t
        })
        .collect()
}

#[test]
fn a_recording_reads_back_bit_for_bit_with_its_joint_states_metadata_and_scenario() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.mcap");
    let want = frames(2500); // more than one chunk
    let mut w = McapWriter::create(&path, &meta(), "arm-1").unwrap();
    for t in &want {
        w.append(t).unwrap();
    }
    assert_eq!(w.finish().unwrap(), 5000);
    let got = mcap_log::read_mcap(&path).unwrap();
    assert_eq!(got.telemetry.len(), want.len());
    for (g, t) in got.telemetry.iter().zip(&want) {
        // Bit for bit: compare the encodings (f64 NaN-safe), then the values.
        assert_eq!(postcard::to_allocvec(g).unwrap(), postcard::to_allocvec(t).unwrap(), "tick {}", t.header.seq);
    }
    assert_eq!(got.joint_states.len(), want.len());
    for (js, t) in got.joint_states.iter().zip(&want) {
        assert_eq!(js.name, ["joint1", "joint2", "joint3"]);
        assert_eq!(js.position, t.theta.to_vec());
        assert_eq!(js.velocity, t.theta_dot.to_vec());
        assert_eq!(js.effort, t.tau.to_vec());
        let ns = mcap_log::message_time_ns(&meta(), t);
        assert_eq!((js.header.stamp.sec as u64, js.header.stamp.nanosec as u64), (ns / 1_000_000_000, ns % 1_000_000_000));
    }
    assert_eq!(got.metadata["scenario_name"], "round-trip");
    assert_eq!(got.metadata["instance"], "arm-1");
    assert_eq!(got.metadata["protocol_version"], rtarm_protocol::PROTOCOL_VERSION.to_string());
    assert_eq!(got.scenario_toml.as_deref(), Some("name = \"round-trip\"\n"));
}

#[test]
fn topic_names_are_ros2_name_tokens() {
    assert_eq!(mcap_log::topic_name_part("cli-123_0"), "cli_123_0");
    assert_eq!(mcap_log::topic_name_part("7arm"), "_7arm");
    assert_eq!(mcap_log::topic_name_part("rtarm"), "rtarm");
    let dir = tempfile::tempdir().unwrap();
    let e = McapWriter::create(&dir.path().join("x.mcap"), &meta(), "").err().unwrap();
    assert!(format!("{e:#}").contains("instance: must not be empty"), "{e:#}");
}
