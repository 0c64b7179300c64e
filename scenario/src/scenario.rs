//! Scenario files (TOML): the plant, the controller and the run, validated in
//! one place with errors that name the field, the value and the bound.

use rtarm_control::safety::SafetyConfig;
use rtarm_control::ControllerConfig;
use rtarm_model::N;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario file {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("scenario file {path} is not a regular file ({kind}): a scenario must be a regular file")]
    NotRegular { path: String, kind: &'static str },
    #[error("scenario file {path} is {len} bytes long: a scenario file must be at most {max} bytes")]
    TooLarge { path: String, len: u64, max: u64 },
    #[error("scenario file {path} is malformed: {source}")]
    Parse { path: String, source: toml::de::Error },
    #[error("scenario {name}: {field} = {value} is out of range: {bound}")]
    OutOfRange { name: String, field: &'static str, value: f64, bound: &'static str },
    #[error("scenario {name}: {source}")]
    Controller { name: String, source: rtarm_control::ConfigError },
    #[error("scenario {name}: {source}")]
    Safety { name: String, source: rtarm_control::safety::SafetyConfigError },
    #[error("scenario {name}: {source}")]
    Plant { name: String, source: rtarm_plant_sim::PlantError },
    #[error("scenario {name}: plant.{section}.{source}")]
    PlantModel { name: String, section: &'static str, source: rtarm_model::ModelError },
    #[error("scenario {name}: robot description {path}: {message}")]
    Urdf { name: String, path: String, message: String },
    #[error("scenario {name}: name must be 1-64 characters of [A-Za-z0-9_-]")]
    BadName { name: String },
}

pub use rtarm_plant_sim::config::{InitialState, PlantConfig};

/// The text of a scenario file: a regular file of at most the config size bound
/// (the project's one config reader), with errors naming the path.
pub fn read_scenario_text(path: &Path) -> Result<String, ScenarioError> {
    use rtarm_ipc::config_file::{read_config_text, ReadError, MAX_CONFIG_BYTES};
    let p = path.display().to_string();
    read_config_text(path).map_err(|e| match e {
        ReadError::Io(source) => ScenarioError::Io { path: p.clone(), source },
        ReadError::NotRegular(kind) => ScenarioError::NotRegular { path: p.clone(), kind },
        ReadError::TooLarge(len) => ScenarioError::TooLarge { path: p, len, max: MAX_CONFIG_BYTES },
    })
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Scenario {
    pub name: String,
    pub duration_s: f64,
    pub initial: InitialState,
    pub plant: PlantConfig,
    pub controller: ControllerConfig,
    /// Command shaping between the law and the plant (`[safety]` of the daemon
    /// config): the same in the in-process runner and the two-process run.
    /// Absent: no limits.
    #[serde(default, skip_serializing_if = "SafetyConfig::is_unlimited")]
    pub safety: SafetyConfig,
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = read_scenario_text(path)?;
        Self::parse(&text, &path.display().to_string())
    }

    pub fn parse(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let s: Scenario =
            toml::from_str(text).map_err(|source| ScenarioError::Parse { path: origin.to_string(), source })?;
        s.validate()?;
        Ok(s)
    }

    pub fn validate(&self) -> Result<(), ScenarioError> {
        let name = || self.name.clone();
        if self.name.is_empty()
            || self.name.len() > 64
            || !self.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(ScenarioError::BadName { name: name() });
        }
        let range = |field: &'static str, value: f64, ok: bool, bound: &'static str| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(ScenarioError::OutOfRange { name: name(), field, value, bound })
            }
        };
        range("duration-s", self.duration_s, self.duration_s > 0.0 && self.duration_s <= 86_400.0, "must lie in (0, 86400] s")?;
        const TH: [&str; N] = ["initial.theta-rad[0]", "initial.theta-rad[1]", "initial.theta-rad[2]"];
        const TD: [&str; N] = ["initial.theta-dot-rad-s[0]", "initial.theta-dot-rad-s[1]", "initial.theta-dot-rad-s[2]"];
        for i in 0..N {
            range(TH[i], self.initial.theta_rad[i], self.initial.theta_rad[i].abs() <= 100.0, "|theta| must be <= 100 rad")?;
            range(TD[i], self.initial.theta_dot_rad_s[i], self.initial.theta_dot_rad_s[i].abs() <= 100.0, "|theta_dot| must be <= 100 rad/s")?;
        }
        self.controller.validate().map_err(|source| ScenarioError::Controller { name: name(), source })?;
        self.safety.validate().map_err(|source| ScenarioError::Safety { name: name(), source })?;
        self.plant.geometry.validate().map_err(|source| ScenarioError::PlantModel { name: name(), section: "geometry", source })?;
        self.plant.links.validate().map_err(|source| ScenarioError::PlantModel { name: name(), section: "links", source })?;
        self.plant.integrator.validate().map_err(|source| ScenarioError::Plant { name: name(), source })?;
        Ok(())
    }

    /// Number of control ticks: t = 0, T, ..., duration (both ends included).
    pub fn ticks(&self) -> u64 {
        (self.duration_s * self.controller.rate_hz).round() as u64 + 1
    }
}
