//! Prints the `ros2msg` schemas of rtarm's MCAP recordings (docs/recording.md):
//! `cargo run -p rtarm-scenario --example ros2_schema -- telemetry | joint-state`.
//! `deploy/ros2/rtarm_msgs/msg/*.msg` are this output, split at the `MSG:` lines;
//! `scenario/tests/mcap.rs` fails while they differ.
fn main() -> anyhow::Result<()> {
    let which = std::env::args().nth(1).unwrap_or_else(|| "telemetry".into());
    let text = match which.as_str() {
        "telemetry" => rtarm_scenario::mcap_log::telemetry_definition()?,
        "joint-state" => rtarm_scenario::mcap_log::joint_state_definition()?,
        other => anyhow::bail!("unknown schema {other:?}: telemetry or joint-state"),
    };
    print!("{text}");
    Ok(())
}
