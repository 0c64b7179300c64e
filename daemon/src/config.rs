//! The `rtarm-daemon` config file: the shared process sections (`[ipc]`,
//! `[timing]`, `[run]`, `[realtime]`) and the controller's own (`[safety]`,
//! `[checkpoint]`, `[live-params]`, `on-plant-shutdown`, `[controller]`).

use rtarm_control::ControllerConfig;
use rtarm_ipc::config_file::{ConfigFile, ConfigFileError};
use rtarm_ipc::{IpcConfig, RealtimeConfig, RunLimits, TimingConfig};
use serde::{Deserialize, Serialize};

/// The `rtarm-daemon` config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct DaemonConfig {
    #[serde(default)]
    pub ipc: IpcConfig,
    pub timing: TimingConfig,
    #[serde(default)]
    pub run: RunLimits,
    /// Real-time setup of the control thread (absent: plain SCHED_OTHER).
    #[serde(default)]
    pub realtime: RealtimeConfig,
    /// Command shaping between the law and the wire: torque saturation, rate
    /// limit, joint-limit hard guard (absent: no limits).
    #[serde(default)]
    pub safety: rtarm_control::safety::SafetyConfig,
    /// Checkpointing of phi_hat and Gamma (absent: no checkpoint).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<crate::checkpoint::CheckpointConfig>,
    /// The parameter service: live changes of the gains within bounds
    /// (absent: enabled, default bounds; see [`crate::params`]).
    #[serde(default)]
    pub live_params: crate::params::LiveParamsConfig,
    /// What the daemon does when the plant announces its shutdown: `stop`
    /// (end the run, the default: a simulation ends with its plant) or `hold`
    /// (hold the safe state and re-sync when a plant comes back, as a service
    /// does while its driver is restarted).
    #[serde(default)]
    pub on_plant_shutdown: PlantShutdownPolicy,
    /// Fault injection for tests of the timing machinery. Never set in production.
    #[serde(default, skip_serializing_if = "TestHooks::is_off")]
    pub test_hooks: TestHooks,
    pub controller: ControllerConfig,
}

/// `on-plant-shutdown`: see [`DaemonConfig::on_plant_shutdown`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantShutdownPolicy {
    #[default]
    Stop,
    Hold,
}

/// `[test-hooks]`: makes one tick artificially late, to test the overrun policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct TestHooks {
    /// Index of the tick to delay.
    #[serde(default)]
    pub late_tick: Option<u64>,
    /// How long that tick busy-waits before it publishes its command, µs.
    #[serde(default)]
    pub late_by_us: u64,
}

impl TestHooks {
    /// No hook set (the daemon runs a `[test-hooks]` config only with
    /// `--allow-test-hooks`).
    pub fn is_off(&self) -> bool {
        self.late_tick.is_none()
    }
}

/// Errors of the daemon config file: each names the file ("daemon config PATH").
pub type DaemonConfigError = ConfigFileError<DaemonConfigInvalid>;

/// Why a parsed daemon config is invalid: the field, the value and the bound.
#[derive(Debug, thiserror::Error)]
pub enum DaemonConfigInvalid {
    #[error(transparent)]
    Controller(#[from] rtarm_control::ConfigError),
    #[error(transparent)]
    Ipc(#[from] rtarm_ipc::IpcConfigError),
    #[error(transparent)]
    Safety(#[from] rtarm_control::safety::SafetyConfigError),
    #[error(transparent)]
    Checkpoint(#[from] crate::checkpoint::CheckpointConfigError),
    #[error(transparent)]
    LiveParams(#[from] crate::params::LiveParamsConfigError),
}

impl ConfigFile for DaemonConfig {
    const WHAT: &'static str = "daemon config";
    type Invalid = DaemonConfigInvalid;

    fn validate(&self) -> Result<(), DaemonConfigInvalid> {
        self.controller.validate()?;
        self.ipc.validate()?;
        self.timing.validate(rtarm_ipc::period_ns(self.controller.rate_hz))?;
        self.run.validate()?;
        self.realtime.validate()?;
        self.safety.validate()?;
        if let Some(c) = &self.checkpoint {
            c.validate()?;
        }
        self.live_params.validate(&self.controller.gains)?;
        if self.test_hooks.late_by_us > 10_000_000 {
            return Err(DaemonConfigInvalid::Ipc(rtarm_ipc::IpcConfigError::OutOfRange {
                field: "test-hooks.late-by-us",
                value: self.test_hooks.late_by_us,
                bound: "late-by-us <= 10000000",
            }));
        }
        Ok(())
    }
}

impl DaemonConfig {
    /// Reads, parses and validates a daemon config file ([`ConfigFile::load`]).
    pub fn load(path: &std::path::Path) -> Result<Self, DaemonConfigError> {
        <Self as ConfigFile>::load(path)
    }

    /// Parses and validates a daemon config ([`ConfigFile::parse`]).
    pub fn parse(text: &str, origin: &str) -> Result<Self, DaemonConfigError> {
        <Self as ConfigFile>::parse(text, origin)
    }
}

impl rtarm_ipc::participant::ParticipantConfig for DaemonConfig {
    fn ipc(&self) -> &IpcConfig {
        &self.ipc
    }

    fn run_limits_mut(&mut self) -> &mut RunLimits {
        &mut self.run
    }

    /// READY=1 after the first good control cycle, STOPPING=1 when the stop
    /// begins, WATCHDOG=1 while the loop goes round.
    fn notify_settings(&self) -> rtarm_ipc::notify::Settings {
        rtarm_ipc::notify::Settings {
            waiting_status: format!("waiting for the plant on rtarm/{}/plant/state", self.ipc.instance),
            ready_status: format!(
                "controlling rtarm/{} at {} Hz, {} pacing",
                self.ipc.instance,
                self.controller.rate_hz,
                format!("{:?}", self.timing.pacing).to_lowercase()
            ),
            // The hold loop goes round once per peer timeout while it waits for a plant.
            max_loop_gap: std::time::Duration::from_millis(self.timing.peer_timeout_ms)
                + std::time::Duration::from_secs_f64(self.controller.period_s()),
        }
    }
}
