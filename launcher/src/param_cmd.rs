//! `rtarm param`: read or change a running controller's gains through its
//! parameter service (`rtarm/<instance>/controller/params`).
//!
//! `rtarm param get` prints the gains in effect with their live bounds;
//! `rtarm param set k-s=0.5 sigma1=5` changes them (all-or-nothing) and prints
//! the controller's answer. A refused change exits 1 with the controller's
//! reason, which names the field, the value and the bound.

use anyhow::{bail, Context};
use rtarm_daemon::params::{gain_index, ParamClient};
use rtarm_ipc::IpcConfig;
use rtarm_protocol::{gain, param_status, Instance, ParamResponse, N_GAINS};
use std::time::Duration;

/// Parses `name=value` pairs (`k-s=0.5`, `k_s=0.5`).
pub fn parse_changes(items: &[String]) -> anyhow::Result<Vec<(usize, f64)>> {
    let mut out: Vec<(usize, f64)> = Vec::new();
    for item in items {
        let (name, value) = item.split_once('=').with_context(|| format!("{item:?}: expected NAME=VALUE, e.g. k-s=0.5"))?;
        let i = gain_index(name.trim())
            .with_context(|| format!("{name:?} is not a gain: one of {}", gain::NAMES.join(", ")))?;
        let v: f64 = value.trim().parse().with_context(|| format!("{name} = {value:?} is not a number"))?;
        if out.iter().any(|(j, _)| *j == i) {
            bail!("{} is given twice", gain::NAMES[i]);
        }
        out.push((i, v));
    }
    if out.is_empty() {
        bail!("nothing to set: give NAME=VALUE pairs, e.g. k-s=0.5");
    }
    Ok(out)
}

/// One line per gain: value in effect and live bounds.
pub fn format_response(r: &ParamResponse) -> String {
    let mut s = format!("revision {} (effective from controller tick {})\n", r.revision, r.effective_tick);
    for i in 0..N_GAINS {
        let bounds = if i == gain::ALPHA { "fixed while running".to_string() } else { format!("[{}, {}]", r.min[i], r.max[i]) };
        s.push_str(&format!("  {:<7} {:>10}   live bounds {bounds}\n", gain::NAMES[i], r.gains[i]));
    }
    s
}

/// Runs `rtarm param get` (`changes` empty) or `rtarm param set`; a refusal is
/// an error carrying the controller's reason.
pub fn run(ipc: &IpcConfig, changes: &[(usize, f64)], timeout: Duration) -> anyhow::Result<()> {
    let instance = Instance::new(&ipc.instance)?;
    ipc.validate().context("ipc settings")?;
    let node = rtarm_ipc::open_node(ipc, "rtarm-param").context("cannot join the iceoryx2 domain")?;
    let mut client = ParamClient::open(&node, &instance).context("cannot open the parameter service")?;
    let t0 = std::time::Instant::now();
    while client.servers() == 0 {
        if t0.elapsed() >= timeout {
            bail!("no controller serves {} (is rtarm-daemon running with this instance and iceoryx2 root/prefix?)", instance.params_service());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let r = if changes.is_empty() { client.get(timeout)? } else { client.set(changes, timeout)? };
    drop(client);
    drop(node);
    match r.status {
        param_status::ACCEPTED => {
            print!("{}", format_response(&r));
            Ok(())
        }
        _ => {
            let kind = if r.status == param_status::REJECTED { "rejected" } else { "bad request" };
            print!("{}", format_response(&r));
            bail!("the controller refused the change ({kind}): {}", r.reason_str())
        }
    }
}

/// `rtarm param --remote ENDPOINT`: the same request through the instance's bridge
/// (docs/remote.md), printed as the local command prints it; a refusal by the controller is an
/// error with its reason, as locally, and so is a request the bridge did not forward.
pub fn run_remote(endpoint: &str, instance: &str, changes: &[(usize, f64)], timeout: Duration) -> anyhow::Result<()> {
    let instance = Instance::new(instance)?;
    let a = rtarm_bridge::client::remote_param(endpoint, &instance, changes, timeout)?;
    print!("{}", format_answer(&a)?);
    match a["status"].as_str() {
        Some("accepted") => Ok(()),
        Some(kind) => bail!("the controller refused the change ({kind}): {}", a["reason"].as_str().unwrap_or("")),
        None => bail!("the bridge's answer has no status: {a}"),
    }
}

/// [`format_response`] of a bridge's JSON answer (`rtarm_bridge::params::Answer`).
pub fn format_answer(a: &serde_json::Value) -> anyhow::Result<String> {
    let num = |v: &serde_json::Value, what: &str| v.as_f64().with_context(|| format!("the bridge's answer has no number {what}: {a}"));
    let mut s = format!(
        "revision {} (effective from controller tick {})\n",
        a["revision"].as_u64().context("the bridge's answer has no revision")?,
        a["effective_tick"].as_u64().context("the bridge's answer has no effective_tick")?
    );
    for (i, name) in gain::NAMES.iter().enumerate() {
        let value = num(&a["gains"][name], name)?;
        let bounds = if i == gain::ALPHA { "fixed while running".to_string() } else { format!("[{}, {}]", num(&a["min"][name], name)?, num(&a["max"][name], name)?) };
        s.push_str(&format!("  {:<7} {:>10}   live bounds {bounds}\n", name, value));
    }
    Ok(s)
}
