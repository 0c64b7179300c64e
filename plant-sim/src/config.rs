//! Configuration of the simulated plant: the arm (true geometry and link data),
//! the integrator and the initial state, plus the `rtarm-plant-sim` process
//! settings (`[ipc]`, `[timing]`, `[run]`).

use crate::{IntegratorConfig, PlantError};
use rtarm_ipc::config_file::{ConfigFile, ConfigFileError};
use rtarm_ipc::{IpcConfig, RunLimits, TimingConfig};
use rtarm_model::{ArmGeometry, LinkDataSet, N};
use serde::{Deserialize, Serialize};

/// Initial state of the arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct InitialState {
    #[serde(deserialize_with = "rtarm_model::exact::array")]
    pub theta_rad: [f64; N],
    #[serde(default, deserialize_with = "rtarm_model::exact::array")]
    pub theta_dot_rad_s: [f64; N],
}

impl InitialState {
    pub fn validate(&self) -> Result<(), PlantError> {
        const TH: [&str; N] = ["initial.theta-rad[0]", "initial.theta-rad[1]", "initial.theta-rad[2]"];
        const TD: [&str; N] = ["initial.theta-dot-rad-s[0]", "initial.theta-dot-rad-s[1]", "initial.theta-dot-rad-s[2]"];
        for i in 0..N {
            let (th, td) = (self.theta_rad[i], self.theta_dot_rad_s[i]);
            if !(th.is_finite() && th.abs() <= 100.0) {
                return Err(PlantError::OutOfRange { field: TH[i], value: th, bound: "|theta| must be <= 100 rad" });
            }
            if !(td.is_finite() && td.abs() <= 100.0) {
                return Err(PlantError::OutOfRange { field: TD[i], value: td, bound: "|theta_dot| must be <= 100 rad/s" });
            }
        }
        Ok(())
    }
}

/// The simulated plant: its true geometry and link data, and the integrator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct PlantConfig {
    pub geometry: ArmGeometry,
    pub links: LinkDataSet,
    pub integrator: IntegratorConfig,
}

impl PlantConfig {
    pub fn validate(&self) -> Result<(), PlantError> {
        self.geometry.validate()?;
        self.links.validate()?;
        self.integrator.validate()
    }
}

/// What the plant applies when the controller's command is missing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SafeTorque {
    /// tau = 0: the arm coasts and its viscous friction brakes it.
    Zero,
    /// tau = -K_d theta_dot: active viscous braking.
    Braking,
}

/// `[watchdog]`: the plant's side of the contract (docs/protocol.md): when no
/// command for the current state arrives within `deadline-ms` of its
/// publication, the plant applies the safe torque for the period and publishes
/// the next state with the SAFE_TORQUE bit; after `latch-after-misses` misses in
/// a row it latches COMM_LOST, which only a RESET command clears.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct WatchdogConfig {
    #[serde(default = "default_deadline_ms")]
    pub deadline_ms: f64,
    #[serde(default = "default_latch")]
    pub latch_after_misses: u32,
    #[serde(default = "default_safe_torque")]
    pub safe_torque: SafeTorque,
    /// K_d of `braking`, N m s/rad per joint.
    #[serde(default = "default_kd", deserialize_with = "rtarm_model::exact::array")]
    pub braking_kd_nms: [f64; N],
}

fn default_deadline_ms() -> f64 {
    20.0
}
fn default_latch() -> u32 {
    20
}
fn default_safe_torque() -> SafeTorque {
    SafeTorque::Braking
}
fn default_kd() -> [f64; N] {
    [5.0; N]
}

impl Default for WatchdogConfig {
    /// 20 ms deadline, latched after 20 misses in a row (in the spirit of
    /// libfranka's 20 ms), viscous braking with K_d = 5 N m s/rad.
    fn default() -> Self {
        Self {
            deadline_ms: default_deadline_ms(),
            latch_after_misses: default_latch(),
            safe_torque: default_safe_torque(),
            braking_kd_nms: default_kd(),
        }
    }
}

impl WatchdogConfig {
    pub fn validate(&self) -> Result<(), PlantError> {
        let out = |field, value: f64, bound| PlantError::OutOfRange { field, value, bound };
        if !(self.deadline_ms.is_finite() && self.deadline_ms > 0.0 && self.deadline_ms <= 60_000.0) {
            return Err(out("watchdog.deadline-ms", self.deadline_ms, "must lie in (0, 60000] ms"));
        }
        if !(1..=1_000_000).contains(&self.latch_after_misses) {
            return Err(out("watchdog.latch-after-misses", self.latch_after_misses as f64, "must lie in [1, 1000000]"));
        }
        const KD: [&str; N] = ["watchdog.braking-kd-nms[0]", "watchdog.braking-kd-nms[1]", "watchdog.braking-kd-nms[2]"];
        for (i, kd) in self.braking_kd_nms.iter().enumerate() {
            if !(kd.is_finite() && (0.0..=1e4).contains(kd)) {
                return Err(out(KD[i], *kd, "must lie in [0, 1e4] N m s/rad"));
            }
        }
        Ok(())
    }
}

/// Errors of the `rtarm-plant-sim` config file: each names the file ("plant config PATH").
pub type PlantSimConfigError = ConfigFileError<PlantSimConfigInvalid>;

/// Why a parsed plant config is invalid: the field, the value and the bound.
#[derive(Debug, thiserror::Error)]
pub enum PlantSimConfigInvalid {
    #[error("rate-hz = {value} is out of range: must lie in [10, 100000] Hz")]
    Rate { value: f64 },
    #[error(
        "watchdog.deadline-ms = {value} is out of range: must be at least 2 periods ({min_ms} ms at rate-hz = {rate_hz}); \
         a shorter deadline applies the safe torque to nearly every command"
    )]
    WatchdogBelowPeriods { value: f64, min_ms: f64, rate_hz: f64 },
    #[error(transparent)]
    Plant(#[from] PlantError),
    #[error("plant.{section}.{source}")]
    Model { section: &'static str, source: rtarm_model::ModelError },
    #[error(transparent)]
    Ipc(#[from] rtarm_ipc::IpcConfigError),
}

/// The `rtarm-plant-sim` config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct PlantSimConfig {
    /// Control rate; the plant integrates one period of 1 / rate-hz per command.
    /// Must equal the controller's.
    pub rate_hz: f64,
    #[serde(default)]
    pub ipc: IpcConfig,
    pub timing: TimingConfig,
    #[serde(default)]
    pub run: RunLimits,
    /// Real-time setup of the server thread (absent: plain SCHED_OTHER).
    #[serde(default)]
    pub realtime: rtarm_ipc::RealtimeConfig,
    /// The watchdog (absent: the defaults of [`WatchdogConfig`]).
    #[serde(default)]
    pub watchdog: WatchdogConfig,
    pub initial: InitialState,
    pub plant: PlantConfig,
}

impl ConfigFile for PlantSimConfig {
    const WHAT: &'static str = "plant config";
    type Invalid = PlantSimConfigInvalid;

    fn validate(&self) -> Result<(), PlantSimConfigInvalid> {
        if !(self.rate_hz.is_finite() && (10.0..=100_000.0).contains(&self.rate_hz)) {
            return Err(PlantSimConfigInvalid::Rate { value: self.rate_hz });
        }
        // Each part with the full dotted path of its fields.
        let model = |section| move |source| PlantSimConfigInvalid::Model { section, source };
        self.plant.geometry.validate().map_err(model("geometry"))?;
        self.plant.links.validate().map_err(model("links"))?;
        self.plant.integrator.validate()?;
        self.initial.validate()?;
        self.watchdog.validate()?;
        let min_ms = 2.0 * 1e3 / self.rate_hz;
        if !(self.watchdog.deadline_ms >= min_ms) {
            return Err(PlantSimConfigInvalid::WatchdogBelowPeriods { value: self.watchdog.deadline_ms, min_ms, rate_hz: self.rate_hz });
        }
        self.ipc.validate()?;
        self.timing.validate(rtarm_ipc::period_ns(self.rate_hz))?;
        self.run.validate()?;
        self.realtime.validate()?;
        Ok(())
    }
}

impl PlantSimConfig {
    /// Reads, parses and validates a plant config file ([`ConfigFile::load`]).
    pub fn load(path: &std::path::Path) -> Result<Self, PlantSimConfigError> {
        <Self as ConfigFile>::load(path)
    }

    /// Parses and validates a plant config ([`ConfigFile::parse`]).
    pub fn parse(text: &str, origin: &str) -> Result<Self, PlantSimConfigError> {
        <Self as ConfigFile>::parse(text, origin)
    }

    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
}

impl rtarm_ipc::participant::ParticipantConfig for PlantSimConfig {
    fn ipc(&self) -> &IpcConfig {
        &self.ipc
    }

    fn run_limits_mut(&mut self) -> &mut RunLimits {
        &mut self.run
    }

    /// READY=1 once the services are open (the daemon's unit is ordered after
    /// this one, so the plant must not wait for it), STOPPING=1 when the stop
    /// begins, WATCHDOG=1 while states go out.
    fn notify_settings(&self) -> rtarm_ipc::notify::Settings {
        rtarm_ipc::notify::Settings {
            waiting_status: "starting".into(),
            ready_status: format!(
                "serving rtarm/{} at {} Hz, {} pacing",
                self.ipc.instance,
                self.rate_hz,
                format!("{:?}", self.timing.pacing).to_lowercase()
            ),
            // Once running, a state goes out at least once per watchdog deadline.
            max_loop_gap: std::time::Duration::from_secs_f64(self.watchdog.deadline_ms / 1e3)
                + std::time::Duration::from_secs_f64(self.period_s()),
        }
    }
}
