//! The MCAP recording of a real two-process run (`rtarm run`, fast pacing) read by an
//! independent reader: MCAP's own Python reader and ROS 2 decoder (PyPI `mcap`,
//! `mcap-ros2-support`, tests/python/mcap_reference.py). Every telemetry message is
//! there, `seq` contiguous, every field equal bit for bit to the `.rtlog` of the same
//! run, and the JointState messages carry θ, θ̇, τ as the ROS 2 definition says.

use rtarm_scenario::ipc_run::locate_binary;
use rtarm_scenario::telemetry_log::read_log;
use rtarm_system_tests::python::{python, workspace_root};
use rtarm_system_tests::Domain;
use serde_json::Value;
use std::process::Command;

/// A serde_json value of the Rust side in the reader's form: f64 as {"f64": bits}.
fn plain(v: &Value) -> Value {
    match v {
        Value::Number(n) if n.is_f64() => serde_json::json!({ "f64": n.as_f64().unwrap().to_bits() }),
        Value::Array(a) => Value::Array(a.iter().map(plain).collect()),
        Value::Object(o) => Value::Object(o.iter().map(|(k, v)| (k.clone(), plain(v))).collect()),
        other => other.clone(),
    }
}

fn f64_bits(v: &Value) -> u64 {
    v["f64"].as_u64().unwrap_or_else(|| panic!("not an f64: {v}"))
}

#[test]
fn the_mcap_of_a_fast_paper_run_decodes_with_the_independent_reader_equal_to_the_rtlog() {
    let d = Domain::new("mcap_reader");
    let rtarm = locate_binary("RTARM_BIN", "rtarm").expect("rtarm is built");
    // The paper's k_s = 2 scenario, 3 s.
    let text = std::fs::read_to_string(workspace_root().join("deploy/scenarios/paper-ks2.toml")).unwrap();
    assert_eq!(text.matches("duration-s = 45.0").count(), 1);
    let scenario = d.work.path().join("paper-ks2.toml");
    std::fs::write(&scenario, text.replacen("duration-s = 45.0", "duration-s = 3.0", 1)).unwrap();
    let out_dir = d.work.path().join("out");
    let out = Command::new(&rtarm)
        .args(["run", "--pacing", "fast", "--instance", &d.instance, "--iceoryx2-prefix", &d.prefix])
        .arg("--iceoryx2-root")
        .arg(d.root.path())
        .arg("--scenario")
        .arg(&scenario)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .expect("rtarm runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    d.assert_no_residue();
    let run_dir = out_dir.join("paper-ks2");
    let log = read_log(&run_dir.join("telemetry.rtlog")).unwrap();
    assert!(log.is_intact());
    assert_eq!(log.frames.len(), 3001);

    let script = workspace_root().join("tests/python/mcap_reference.py");
    let py = python();
    let res = Command::new(&py).env("PYTHONDONTWRITEBYTECODE", "1").arg(&script).arg(run_dir.join("telemetry.mcap")).output().unwrap();
    assert!(res.status.success(), "{} failed:\n{}", script.display(), String::from_utf8_lossy(&res.stderr));
    let got: Value = serde_json::from_slice(&res.stdout).unwrap();

    // Channels: the topics, schemas and encodings of docs/recording.md, one message per tick each.
    let topic = |leaf: &str| format!("/rtarm/{}/{leaf}", rtarm_scenario::mcap_log::topic_name_part(&d.instance));
    let ch = &got["channels"];
    assert_eq!(ch[topic("telemetry")]["schema"], "rtarm_msgs/msg/Telemetry");
    assert_eq!(ch[topic("joint_states")]["schema"], "sensor_msgs/msg/JointState");
    for leaf in ["telemetry", "joint_states"] {
        assert_eq!(ch[topic(leaf)]["schema_encoding"], "ros2msg");
        assert_eq!(ch[topic(leaf)]["message_encoding"], "cdr");
        assert_eq!(ch[topic(leaf)]["count"], 3001);
    }
    assert!(got["chunks"].as_u64().unwrap() >= 2, "chunked: {}", got["chunks"]);
    assert_eq!(got["compression"], serde_json::json!(["zstd"]));

    let messages = got["messages"].as_array().unwrap();
    let tel: Vec<&Value> = messages.iter().filter(|m| m["topic"] == topic("telemetry")).collect();
    let js: Vec<&Value> = messages.iter().filter(|m| m["topic"] == topic("joint_states")).collect();
    assert_eq!((tel.len(), js.len()), (3001, 3001));
    for (k, (m, f)) in tel.iter().zip(&log.frames).enumerate() {
        // Every field, bit for bit, against the .rtlog of the same run; seq contiguous.
        assert_eq!(m["msg"], plain(&serde_json::to_value(f).unwrap()), "telemetry message {k}");
        assert_eq!(m["msg"]["header"]["seq"], k as u64);
        assert_eq!(m["sequence"], k as u64);
    }
    let created_ns = log.meta.created_unix_s * 1_000_000_000;
    for (k, (m, f)) in js.iter().zip(&log.frames).enumerate() {
        let msg = &m["msg"];
        assert_eq!(msg["name"], serde_json::json!(["joint1", "joint2", "joint3"]));
        for (field, want) in [("position", f.theta), ("velocity", f.theta_dot), ("effort", f.tau)] {
            let bits: Vec<u64> = msg[field].as_array().unwrap().iter().map(f64_bits).collect();
            assert_eq!(bits, want.map(f64::to_bits).to_vec(), "joint state {k}: {field}");
        }
        let t_ns = (f.t_s * 1e9).round() as u64;
        assert_eq!(m["log_time"], created_ns + t_ns);
        let stamp = &msg["header"]["stamp"];
        assert_eq!((stamp["sec"].as_u64().unwrap(), stamp["nanosec"].as_u64().unwrap()), ((created_ns + t_ns) / 1_000_000_000, (created_ns + t_ns) % 1_000_000_000));
    }
    // The run's description travels with it.
    assert_eq!(got["metadata"]["rtarm"]["scenario_name"], "paper-ks2");
    assert_eq!(got["metadata"]["rtarm"]["instance"], d.instance.as_str());
    let att = got["attachments"].as_array().unwrap();
    assert_eq!(att.len(), 1);
    assert_eq!(att[0]["name"], "scenario.toml");
    assert_eq!(att[0]["data"], log.meta.scenario_toml.as_str());
    // summary.json names the recording.
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["ipc"]["telemetry_mcap"], "telemetry.mcap");
}
