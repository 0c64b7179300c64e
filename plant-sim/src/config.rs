//! Configuration of the simulated plant: the arm (true geometry and link data),
//! the integrator and the initial state, plus the `rtarm-plant-sim` process
//! settings (`[ipc]`, `[timing]`, `[run]`).

use crate::{IntegratorConfig, PlantError};
use rtarm_ipc::{IpcConfig, RunLimits, TimingConfig};
use rtarm_model::{ArmGeometry, LinkDataSet, N};
use serde::{Deserialize, Serialize};

/// Initial state of the arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct InitialState {
    pub theta_rad: [f64; N],
    #[serde(default)]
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

/// Errors of the `rtarm-plant-sim` config file.
#[derive(Debug, thiserror::Error)]
pub enum PlantSimConfigError {
    #[error("cannot read plant config {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("plant config {path} is malformed: {source}")]
    Parse { path: String, source: toml::de::Error },
    #[error("plant config {path}: rate-hz = {value} is out of range: must lie in [10, 100000] Hz")]
    Rate { path: String, value: f64 },
    #[error("plant config {path}: plant.{source}")]
    Plant { path: String, source: PlantError },
    #[error("plant config {path}: {source}")]
    Ipc { path: String, source: rtarm_ipc::IpcConfigError },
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
    pub initial: InitialState,
    pub plant: PlantConfig,
}

impl PlantSimConfig {
    pub fn load(path: &std::path::Path) -> Result<Self, PlantSimConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| PlantSimConfigError::Io { path: p.clone(), source })?;
        Self::parse(&text, &p)
    }

    pub fn parse(text: &str, origin: &str) -> Result<Self, PlantSimConfigError> {
        let path = || origin.to_string();
        let cfg: Self = toml::from_str(text).map_err(|source| PlantSimConfigError::Parse { path: path(), source })?;
        if !(cfg.rate_hz.is_finite() && (10.0..=100_000.0).contains(&cfg.rate_hz)) {
            return Err(PlantSimConfigError::Rate { path: path(), value: cfg.rate_hz });
        }
        cfg.plant.validate().map_err(|source| PlantSimConfigError::Plant { path: path(), source })?;
        cfg.initial.validate().map_err(|source| PlantSimConfigError::Plant { path: path(), source })?;
        cfg.ipc.validate().map_err(|source| PlantSimConfigError::Ipc { path: path(), source })?;
        cfg.timing
            .validate(rtarm_ipc::period_ns(cfg.rate_hz))
            .map_err(|source| PlantSimConfigError::Ipc { path: path(), source })?;
        cfg.run.validate().map_err(|source| PlantSimConfigError::Ipc { path: path(), source })?;
        cfg.realtime.validate().map_err(|source| PlantSimConfigError::Ipc { path: path(), source })?;
        Ok(cfg)
    }

    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
}
