//! The arm scenario file (TOML): the robot (a URDF, base and tip links,
//! gravity), the initial state, the plant (its payload, integrator), the
//! controller (the general law's configuration) and the torque limits. Every
//! field is validated; errors name the field, the value and the bound.

use crate::scenario::ScenarioError;
use rtarm_control::arm::ArmLawConfig;
use rtarm_model::chain::Chain;
use rtarm_plant_sim::chain_plant::PayloadConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The arm, from its URDF.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct RobotConfig {
    /// Path of the URDF, relative to the scenario file's directory.
    pub urdf: PathBuf,
    pub base_link: String,
    pub tip_link: String,
    #[serde(default = "default_gravity")]
    pub gravity_m_s2: [f64; 3],
}

fn default_gravity() -> [f64; 3] {
    rtarm_model::chain::DEFAULT_GRAVITY
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ArmInitial {
    pub q_rad: Vec<f64>,
    #[serde(default)]
    pub qd_rad_s: Option<Vec<f64>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ArmPlantConfig {
    /// RK4 substeps per control period.
    pub substeps: u32,
    /// A payload on the tip link the controller is not told about.
    #[serde(default)]
    pub payload: Option<PayloadConfig>,
}

/// Torque limits: each joint's URDF `<limit effort>` times `effort-fraction`,
/// or `torque-max-nm` (one per joint) for a URDF without effort limits.
/// A demand above the limit is saturated to it, counted per tick and
/// reported (never silently); with `fault-on-saturation` the run ends instead.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ArmSafety {
    #[serde(default = "one")]
    pub effort_fraction: f64,
    #[serde(default)]
    pub torque_max_nm: Option<Vec<f64>>,
    #[serde(default)]
    pub fault_on_saturation: bool,
}

fn one() -> f64 {
    1.0
}

impl ArmSafety {
    /// The torque limit of each joint of `chain`.
    pub fn limits(&self, chain: &Chain) -> Vec<f64> {
        match &self.torque_max_nm {
            Some(v) => v.clone(),
            None => chain.joints().iter().map(|j| j.effort * self.effort_fraction).collect(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ArmScenario {
    pub name: String,
    pub duration_s: f64,
    pub robot: RobotConfig,
    pub initial: ArmInitial,
    pub plant: ArmPlantConfig,
    pub controller: ArmLawConfig,
    pub safety: ArmSafety,
}

/// A scenario with its arm read from the URDF.
#[derive(Debug, Clone)]
pub struct LoadedArmScenario {
    pub scenario: ArmScenario,
    /// The `<robot name>` of the URDF.
    pub robot_name: String,
    /// The controller's model: the URDF's chain with the scenario's gravity.
    pub chain: Chain,
    pub urdf_path: PathBuf,
}

impl ArmScenario {
    /// Reads and validates a scenario file and the URDF it names.
    pub fn load(path: &Path) -> Result<LoadedArmScenario, ScenarioError> {
        let p = path.display().to_string();
        let text = crate::scenario::read_scenario_text(path)?;
        let s: ArmScenario = toml::from_str(&text).map_err(|source| ScenarioError::Parse { path: p.clone(), source })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let urdf_path = dir.join(&s.robot.urdf);
        let urdf = std::fs::read_to_string(&urdf_path)
            .map_err(|source| ScenarioError::Io { path: urdf_path.display().to_string(), source })?;
        s.with_urdf(&urdf, urdf_path)
    }

    /// Validates the scenario against the URDF text.
    pub fn with_urdf(self, urdf: &str, urdf_path: PathBuf) -> Result<LoadedArmScenario, ScenarioError> {
        let name = self.name.clone();
        if name.is_empty() || name.len() > 64 || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
            return Err(ScenarioError::BadName { name });
        }
        let range = |field: &'static str, value: f64, ok: bool, bound: &'static str| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(ScenarioError::OutOfRange { name: name.clone(), field, value, bound })
            }
        };
        range("duration-s", self.duration_s, self.duration_s > 0.0 && self.duration_s <= 86_400.0, "must lie in (0, 86400] s")?;
        for g in self.robot.gravity_m_s2 {
            range("robot.gravity-m-s2", g, g.abs() <= 100.0, "|component| must be <= 100 m/s^2")?;
        }
        let mut chain = rtarm_model::urdf::chain_from_urdf_str(urdf, &self.robot.base_link, &self.robot.tip_link)
            .map_err(|e| ScenarioError::Urdf { name: name.clone(), path: urdf_path.display().to_string(), message: e.to_string() })?;
        chain.set_gravity(nalgebra::Vector3::from(self.robot.gravity_m_s2));
        let robot_name = urdf_robot_name(urdf).unwrap_or_else(|| "unnamed".to_string());
        let n = chain.n();
        range("initial.q-rad (entries)", self.initial.q_rad.len() as f64, self.initial.q_rad.len() == n, "needs one entry per moving joint of the chain")?;
        for (i, (&q, j)) in self.initial.q_rad.iter().zip(chain.joints()).enumerate() {
            let _ = i;
            range("initial.q-rad[]", q, q >= j.lower && q <= j.upper, "must lie inside the joint's URDF limits")?;
        }
        if let Some(qd) = &self.initial.qd_rad_s {
            range("initial.qd-rad-s (entries)", qd.len() as f64, qd.len() == n, "needs one entry per moving joint of the chain")?;
            for &v in qd {
                range("initial.qd-rad-s[]", v, v.abs() <= 100.0, "|qd| must be <= 100 rad/s")?;
            }
        }
        range("plant.substeps", self.plant.substeps as f64, (1..=10_000).contains(&self.plant.substeps), "must lie in [1, 10000]")?;
        if let Some(p) = &self.plant.payload {
            p.validate().map_err(|e| ScenarioError::Urdf { name: name.clone(), path: "plant.payload".into(), message: e.to_string() })?;
        }
        let f = self.safety.effort_fraction;
        range("safety.effort-fraction", f, f > 0.0 && f <= 1.0, "must lie in (0, 1]: torque limits are a fraction of the URDF's effort limits")?;
        match &self.safety.torque_max_nm {
            Some(v) => {
                range("safety.torque-max-nm (entries)", v.len() as f64, v.len() == n, "needs one entry per moving joint of the chain")?;
                for &t in v {
                    range("safety.torque-max-nm[]", t, t > 0.0 && t <= 1e5, "must lie in (0, 1e5] N m")?;
                }
            }
            None => {
                for j in chain.joints() {
                    range("URDF <limit effort>", j.effort, j.effort > 0.0, "every joint needs a finite positive effort limit (the torque limit), or set safety.torque-max-nm")?;
                }
            }
        }
        let lower: Vec<f64> = chain.joints().iter().map(|j| j.lower).collect();
        let upper: Vec<f64> = chain.joints().iter().map(|j| j.upper).collect();
        self.controller.validate(n, &lower, &upper).map_err(|source| ScenarioError::Controller { name: name.clone(), source })?;
        Ok(LoadedArmScenario { scenario: self, robot_name, chain, urdf_path })
    }

    pub fn ticks(&self) -> u64 {
        (self.duration_s * self.controller.rate_hz).round() as u64 + 1
    }
}

/// `<robot name="...">` of a URDF.
fn urdf_robot_name(text: &str) -> Option<String> {
    let i = text.find("<robot")?;
    let rest = &text[i..];
    let j = rest.find("name=")? + 5;
    let q = rest[j..].chars().next()?;
    let body = &rest[j + 1..];
    Some(body[..body.find(q)?].to_string())
}
