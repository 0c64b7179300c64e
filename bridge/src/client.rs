//! The other end: `rtarm param --remote` and `rtarm status --remote` reach an instance through
//! its bridge. A Zenoh session in client mode, connected to the one endpoint given, listening
//! nowhere and never scouting.

use crate::{validate_endpoint, zerr, Keys};
use anyhow::{anyhow, bail, Context as _};
use rtarm_protocol::{gain, Instance};
use std::time::Duration;
use zenoh::Wait;

/// The configuration of a tool's session: client mode, `endpoint` only, no scouting.
pub fn client_config(endpoint: &str) -> anyhow::Result<zenoh::Config> {
    validate_endpoint(endpoint)?;
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, key: &str, value: &str| c.insert_json5(key, value).map_err(|e| anyhow!("Zenoh config {key} = {value}: {e}"));
    set(&mut c, "mode", "\"client\"")?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    set(&mut c, "listen/endpoints", "[]")?;
    set(&mut c, "connect/endpoints", &serde_json::to_string(&[endpoint]).expect("a string serialises"))?;
    Ok(c)
}

fn open(endpoint: &str, timeout: Duration) -> anyhow::Result<zenoh::Session> {
    let mut c = client_config(endpoint)?;
    // A client that cannot reach its endpoint fails to open instead of retrying forever.
    c.insert_json5("connect/timeout_ms", &timeout.as_millis().to_string()).map_err(|e| anyhow!("Zenoh config connect/timeout_ms: {e}"))?;
    c.insert_json5("connect/exit_on_failure", "true").map_err(|e| anyhow!("Zenoh config connect/exit_on_failure: {e}"))?;
    zenoh::open(c).wait().map_err(|e| anyhow!("cannot reach a bridge at {endpoint}: {e}"))
}

/// The selector of a parameter query: `<k>/params` (get) or `<k>/params?k-s=0.5;sigma1=5`.
pub fn param_selector(keys: &Keys, changes: &[(usize, f64)]) -> String {
    let mut s = keys.params();
    for (k, (i, v)) in changes.iter().enumerate() {
        s.push(if k == 0 { '?' } else { ';' });
        s.push_str(&format!("{}={v:?}", gain::NAMES[*i]));
    }
    s
}

/// A parameter get (`changes` empty) or set through the bridge at `endpoint`: the
/// controller's answer ([`crate::params::Answer`] as JSON), or an error with the bridge's
/// reason when the request never reached the controller.
pub fn remote_param(endpoint: &str, instance: &Instance, changes: &[(usize, f64)], timeout: Duration) -> anyhow::Result<serde_json::Value> {
    let session = open(endpoint, timeout)?;
    let selector = param_selector(&Keys::new(instance), changes);
    let replies = session.get(&selector).timeout(timeout).wait().map_err(zerr("cannot send the query"))?;
    let reply = replies.recv_timeout(timeout + Duration::from_millis(500)).map_err(|e| anyhow!("no answer to {selector}: {e}"))?;
    let Some(reply) = reply else {
        bail!("no bridge answered {selector} within {} ms (is rtarm-bridge running for instance {}?)", timeout.as_millis(), instance.as_str());
    };
    match reply.result() {
        Ok(sample) => serde_json::from_slice(&sample.payload().to_bytes()).with_context(|| format!("the answer to {selector} is not JSON")),
        Err(e) => bail!("the bridge refused {selector}: {}", String::from_utf8_lossy(&e.payload().to_bytes())),
    }
}

/// The next message of the instance's status stream through the bridge at `endpoint`.
pub fn remote_status(endpoint: &str, instance: &Instance, timeout: Duration) -> anyhow::Result<serde_json::Value> {
    let session = open(endpoint, timeout)?;
    let key = Keys::new(instance).status();
    let sub = session.declare_subscriber(&key).wait().map_err(zerr("cannot subscribe to the status"))?;
    match sub.recv_timeout(timeout).map_err(|e| anyhow!("status stream: {e}"))? {
        Some(sample) => serde_json::from_slice(&sample.payload().to_bytes()).with_context(|| format!("a message on {key} is not JSON")),
        None => bail!("no status on {key} within {} ms (is rtarm-bridge running for instance {}?)", timeout.as_millis(), instance.as_str()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn selectors_name_the_gains_and_the_config_never_scouts() {
        let keys = Keys::new(&Instance::new("arm").unwrap());
        assert_eq!(param_selector(&keys, &[]), format!("{}/params", keys.prefix()));
        assert_eq!(param_selector(&keys, &[(gain::K_S, 0.5), (gain::SIGMA1, 5.0)]), format!("{}/params?k-s=0.5;sigma1=5.0", keys.prefix()));
        let c = client_config("tcp/127.0.0.1:7447").unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"client\"");
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("listen/endpoints").unwrap(), "[]");
        assert!(client_config("udp/127.0.0.1:7447").is_err());
    }
}
