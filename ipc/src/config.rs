//! The `[ipc]` and `[timing]` sections shared by the controller's and the
//! plant's config files, validated with errors that name the field, the value
//! and the bound.

use rtarm_protocol::Instance;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IpcConfigError {
    #[error("ipc.instance: {0}")]
    Instance(#[from] rtarm_protocol::InstanceError),
    #[error("ipc.iceoryx2-root = {value:?} is invalid: it must be an absolute path of at most 200 bytes")]
    Root { value: String },
    #[error("ipc.iceoryx2-prefix = {value:?} is invalid: it must be 1-32 characters of [A-Za-z0-9_-]")]
    Prefix { value: String },
    #[error("ipc.iceoryx2-config = {value:?} is invalid: {problem}")]
    Iceoryx2Config { value: String, problem: String },
    #[error("{field} = {value} is out of range: {bound}")]
    OutOfRange { field: &'static str, value: u64, bound: &'static str },
}

/// `[ipc]`: which robot (instance prefix) and which iceoryx2 domain (root path
/// and file prefix). Two processes talk only if all three agree.
///
/// The iceoryx2 configuration is iceoryx2's defaults, or the file
/// `iceoryx2-config` when given (the one a C or Python driver loads too); then
/// `iceoryx2-root` and `iceoryx2-prefix`, when given, override its root path and
/// prefix. iceoryx2's own search (`config/iceoryx2.toml` in the working
/// directory, the user's and `/etc/iceoryx2/`) is never used.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct IpcConfig {
    /// Instance prefix of the service names (`rtarm/<instance>/...`).
    #[serde(default = "default_instance")]
    pub instance: String,
    /// iceoryx2 root path (its service and node files). Default: iceoryx2's, `/tmp/iceoryx2/`.
    #[serde(default)]
    pub iceoryx2_root: Option<PathBuf>,
    /// iceoryx2 file-name prefix of everything it creates, in `/dev/shm` too. Default: iceoryx2's, `iox2_`.
    #[serde(default)]
    pub iceoryx2_prefix: Option<String>,
    /// iceoryx2 config file (TOML, iceoryx2 0.10's format, absolute path), e.g.
    /// `/etc/rtarm/iceoryx2.toml`. Absent: iceoryx2's built-in defaults.
    #[serde(default)]
    pub iceoryx2_config: Option<PathBuf>,
}

fn default_instance() -> String {
    "rtarm".to_string()
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self { instance: default_instance(), iceoryx2_root: None, iceoryx2_prefix: None, iceoryx2_config: None }
    }
}

impl IpcConfig {
    pub fn validate(&self) -> Result<Instance, IpcConfigError> {
        let instance = Instance::new(&self.instance)?;
        if let Some(root) = &self.iceoryx2_root {
            let s = root.to_string_lossy();
            if !root.is_absolute() || s.len() > 200 || root.to_str().is_none() {
                return Err(IpcConfigError::Root { value: s.into_owned() });
            }
        }
        if let Some(prefix) = &self.iceoryx2_prefix {
            let ok = !prefix.is_empty()
                && prefix.len() <= 32
                && prefix.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
            if !ok {
                return Err(IpcConfigError::Prefix { value: prefix.clone() });
            }
        }
        if let Some(path) = &self.iceoryx2_config {
            load_iceoryx2_config(path)?;
        }
        Ok(instance)
    }
}

/// Loads an iceoryx2 0.10 config file: an absolute path to a readable TOML file
/// whose every key is one of iceoryx2's (iceoryx2 itself ignores unknown keys;
/// a misspelt one would silently leave a default in place). Keys left out take
/// iceoryx2's defaults, as with iceoryx2's `Config::from_file`. Errors name
/// `ipc.iceoryx2-config`, the path and the problem.
pub fn load_iceoryx2_config(path: &std::path::Path) -> Result<iceoryx2::config::Config, IpcConfigError> {
    let bad = |problem: String| IpcConfigError::Iceoryx2Config { value: path.to_string_lossy().into_owned(), problem };
    if !path.is_absolute() || path.to_str().is_none() {
        return Err(bad("it must be an absolute path (valid UTF-8)".into()));
    }
    let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read it: {e}")))?;
    let config: iceoryx2::config::Config =
        toml::from_str(&text).map_err(|e| bad(format!("not an iceoryx2 0.10 config: {}", e.to_string().trim_end())))?;
    let given: toml::Table = toml::from_str(&text).map_err(|e| bad(format!("not TOML: {e}")))?;
    let known = toml::Table::try_from(&config).map_err(|e| bad(format!("cannot re-serialise it: {e}")))?;
    if let Some(key) = unknown_key(&given, &known, "") {
        return Err(bad(format!("unknown key `{key}` (not an iceoryx2 0.10 setting)")));
    }
    Ok(config)
}

/// The first key of `given` (dotted path) that `known` does not have.
fn unknown_key(given: &toml::Table, known: &toml::Table, at: &str) -> Option<String> {
    for (k, v) in given {
        let path = if at.is_empty() { k.clone() } else { format!("{at}.{k}") };
        match (v, known.get(k)) {
            (_, None) => return Some(path),
            (toml::Value::Table(g), Some(toml::Value::Table(n))) => {
                if let Some(p) = unknown_key(g, n, &path) {
                    return Some(p);
                }
            }
            _ => {}
        }
    }
    None
}

/// Who is the clock of the lockstep loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Pacing {
    /// The controller's own fixed-rate clock with absolute deadlines; the plant
    /// answers each command at once.
    Timer,
    /// The plant is the clock (as robot hardware is): it publishes a state each
    /// period; the controller wakes on its arrival.
    Plant,
    /// Lockstep as fast as possible (simulation studies): no clock at all.
    Fast,
}

/// How a process waits for a message or a deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WakeStrategy {
    /// Busy-poll: lowest latency, one core at 100 %. Under SCHED_FIFO the kernel's
    /// RT throttling stops a thread that never sleeps for 50 ms of every second.
    Spin,
    /// Block on an iceoryx2 event (messages) or on `clock_nanosleep` (deadlines):
    /// no CPU while waiting, tens of microseconds of wake-up latency. On a topic
    /// without an event service (telemetry) it polls every 200 µs.
    Event,
    /// Sleep until `spin-margin-us` before the expected time, then busy-poll.
    /// Messages whose arrival time is not known in advance are polled.
    SleepThenSpin,
}

/// What a timer-paced loop does when a tick ends after the next deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OverrunPolicy {
    /// Keep the deadline grid t0 + kT for tick k: late ticks run back to back
    /// until the loop is on time again. Every period gets its tick; wall-clock
    /// time and controller time stay equal once caught up.
    #[default]
    CatchUp,
    /// Move on to the next deadline on the grid that is still in the future; the
    /// periods passed over are counted (`skipped_periods`) and get no tick. The
    /// lockstep sequence still advances by one per tick (the plant integrates one
    /// period per command), so the controller's time t = seq T falls behind the
    /// wall clock by the skipped periods — as cyclictest does, a missed period is
    /// not a sample.
    Skip,
}

/// `[timing]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct TimingConfig {
    pub pacing: Pacing,
    pub wake: WakeStrategy,
    /// Margin of `sleep-then-spin`, µs.
    #[serde(default = "default_spin_margin_us")]
    pub spin_margin_us: u64,
    /// How long to wait for the peer's next message once running, ms.
    #[serde(default = "default_peer_timeout_ms")]
    pub peer_timeout_ms: u64,
    /// How long to wait for the peer to appear at start, ms.
    #[serde(default = "default_startup_timeout_ms")]
    pub startup_timeout_ms: u64,
    /// Overrun policy of timer pacing.
    #[serde(default)]
    pub overrun: OverrunPolicy,
}

fn default_spin_margin_us() -> u64 {
    100
}
fn default_peer_timeout_ms() -> u64 {
    1000
}
fn default_startup_timeout_ms() -> u64 {
    10_000
}

impl TimingConfig {
    pub fn new(pacing: Pacing, wake: WakeStrategy) -> Self {
        Self {
            pacing,
            wake,
            spin_margin_us: default_spin_margin_us(),
            peer_timeout_ms: default_peer_timeout_ms(),
            startup_timeout_ms: default_startup_timeout_ms(),
            overrun: OverrunPolicy::CatchUp,
        }
    }

    /// Validates against the control period.
    pub fn validate(&self, period_ns: u64) -> Result<(), IpcConfigError> {
        let period_us = period_ns / 1000;
        if self.spin_margin_us > period_us {
            return Err(IpcConfigError::OutOfRange {
                field: "timing.spin-margin-us",
                value: self.spin_margin_us,
                bound: "0 <= spin-margin-us <= the control period",
            });
        }
        if !(1..=60_000).contains(&self.peer_timeout_ms) || self.peer_timeout_ms * 1_000_000 < 2 * period_ns {
            return Err(IpcConfigError::OutOfRange {
                field: "timing.peer-timeout-ms",
                value: self.peer_timeout_ms,
                bound: "two control periods <= peer-timeout-ms <= 60000",
            });
        }
        if !(1..=600_000).contains(&self.startup_timeout_ms) {
            return Err(IpcConfigError::OutOfRange {
                field: "timing.startup-timeout-ms",
                value: self.startup_timeout_ms,
                bound: "1 <= startup-timeout-ms <= 600000",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_prefix_and_root_are_named() {
        let c = IpcConfig { iceoryx2_prefix: Some("a/b".into()), ..IpcConfig::default() };
        assert!(c.validate().unwrap_err().to_string().contains("ipc.iceoryx2-prefix = \"a/b\""));
        let c = IpcConfig { iceoryx2_root: Some("relative".into()), ..IpcConfig::default() };
        assert!(c.validate().unwrap_err().to_string().contains("ipc.iceoryx2-root = \"relative\""));
        let c = IpcConfig { instance: "a b".into(), ..IpcConfig::default() };
        assert!(c.validate().unwrap_err().to_string().starts_with("ipc.instance"));
    }

    fn iceoryx2_config_error(text: Option<&str>, name: &str) -> (String, String) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        if let Some(t) = text {
            std::fs::write(&path, t).unwrap();
        }
        let c = IpcConfig { iceoryx2_config: Some(path.clone()), ..IpcConfig::default() };
        (path.display().to_string(), c.validate().unwrap_err().to_string())
    }

    #[test]
    fn iceoryx2_config_problems_are_named() {
        let c = IpcConfig { iceoryx2_config: Some("etc/iceoryx2.toml".into()), ..IpcConfig::default() };
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "ipc.iceoryx2-config = \"etc/iceoryx2.toml\" is invalid: it must be an absolute path (valid UTF-8)"
        );
        let (p, e) = iceoryx2_config_error(None, "missing.toml");
        assert_eq!(e, format!("ipc.iceoryx2-config = {p:?} is invalid: cannot read it: No such file or directory (os error 2)"));
        let (p, e) = iceoryx2_config_error(Some("[global\n"), "broken.toml");
        assert!(e.starts_with(&format!("ipc.iceoryx2-config = {p:?} is invalid: not an iceoryx2 0.10 config: TOML parse error")), "{e}");
        let (p, e) = iceoryx2_config_error(Some("[global]\nprefix = 7\n"), "type.toml");
        assert!(e.starts_with(&format!("ipc.iceoryx2-config = {p:?} is invalid: not an iceoryx2 0.10 config:")), "{e}");
        assert!(e.contains("prefix"), "{e}");
        let (p, e) = iceoryx2_config_error(Some("[global.node]\ndirectry = \"nodes\"\n"), "typo.toml");
        assert_eq!(e, format!("ipc.iceoryx2-config = {p:?} is invalid: unknown key `global.node.directry` (not an iceoryx2 0.10 setting)"));
        let (p, e) = iceoryx2_config_error(Some("[bogus]\nx = 1\n"), "section.toml");
        assert_eq!(e, format!("ipc.iceoryx2-config = {p:?} is invalid: unknown key `bogus` (not an iceoryx2 0.10 setting)"));
    }

    #[test]
    fn a_partial_iceoryx2_config_takes_iceoryx2s_defaults_for_the_rest() {
        use iceoryx2::prelude::SemanticString;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("partial.toml");
        std::fs::write(&path, "[global]\nprefix = \"part_\"\n[defaults.event]\nmax-listeners = 3\n").unwrap();
        let c = load_iceoryx2_config(&path).unwrap();
        let mut want = iceoryx2::config::Config::default();
        want.global.prefix = iceoryx2::prelude::FileName::new(b"part_").unwrap();
        want.defaults.event.max_listeners = 3;
        assert_eq!(c, want);
    }

    #[test]
    fn timing_bounds_are_named() {
        let mut t = TimingConfig::new(Pacing::Timer, WakeStrategy::SleepThenSpin);
        assert!(t.validate(1_000_000).is_ok());
        t.spin_margin_us = 1001;
        let e = t.validate(1_000_000).unwrap_err().to_string();
        assert_eq!(e, "timing.spin-margin-us = 1001 is out of range: 0 <= spin-margin-us <= the control period");
        t.spin_margin_us = 0;
        t.peer_timeout_ms = 0;
        assert!(t.validate(1_000_000).unwrap_err().to_string().contains("timing.peer-timeout-ms = 0"));
    }

    #[test]
    fn timing_parses_kebab_case() {
        let t: TimingConfig = toml::from_str("pacing = \"fast\"\nwake = \"sleep-then-spin\"\n").unwrap();
        assert_eq!(t.pacing, Pacing::Fast);
        assert_eq!(t.wake, WakeStrategy::SleepThenSpin);
        assert_eq!(t.peer_timeout_ms, 1000);
    }
}

/// `[run]`: when the process stops on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct RunLimits {
    /// Number of lockstep ticks (states published by the plant, states answered
    /// by the controller) after which the process stops. Absent: run until
    /// stopped by a signal or by the peer.
    #[serde(default)]
    pub ticks: Option<u64>,
}

impl RunLimits {
    pub fn validate(&self) -> Result<(), IpcConfigError> {
        match self.ticks {
            Some(0) => Err(IpcConfigError::OutOfRange { field: "run.ticks", value: 0, bound: "run.ticks >= 1" }),
            _ => Ok(()),
        }
    }
}

/// Control period in ns for a rate in Hz (rounded to the nearest ns).
pub fn period_ns(rate_hz: f64) -> u64 {
    (1e9 / rate_hz).round() as u64
}
