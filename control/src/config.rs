//! Controller configuration: raw serde structs, validated by `validate()` with
//! an error that names the field, the value and the bound.

use rtarm_model::{ArmGeometry, JointLimits, ModelError, M, Q};
use serde::{Deserialize, Serialize};

/// Errors of controller configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("controller.{field} = {value} is out of range: {bound}")]
    OutOfRange { field: &'static str, value: f64, bound: &'static str },
    #[error("controller.{section}.{source}")]
    Model { section: &'static str, source: ModelError },
}

fn check(field: &'static str, value: f64, ok: bool, bound: &'static str) -> Result<(), ConfigError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange { field, value, bound })
    }
}

/// Control gains of Section 7. k_v = sigma1 + sigma2 and k_p = sigma1 sigma2 follow from Eq. (38).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Gains {
    /// Filter pole alpha of Eqs. (31), (32).
    pub alpha: f64,
    pub sigma1: f64,
    pub sigma2: f64,
    /// Null-space gain k_n of Eq. (54).
    pub k_n: f64,
    /// Sub-task shaping k_y of Eq. (56).
    pub k_y: f64,
    /// Sub-task gain k_s of Eq. (60); 0 switches the sub-task off.
    pub k_s: f64,
}

impl Gains {
    /// alpha = 1, sigma1 = 4, sigma2 = 8, k_n = 8, k_y = 1, k_s = 2.
    pub const PAPER: Gains = Gains { alpha: 1.0, sigma1: 4.0, sigma2: 8.0, k_n: 8.0, k_y: 1.0, k_s: 2.0 };

    pub fn validate(&self) -> Result<(), ConfigError> {
        check("gains.alpha", self.alpha, self.alpha > 0.0 && self.alpha <= 1e4, "must lie in (0, 1e4] 1/s")?;
        check("gains.sigma1", self.sigma1, self.sigma1 > 0.0 && self.sigma1 <= 1e4, "must lie in (0, 1e4] 1/s")?;
        check("gains.sigma2", self.sigma2, self.sigma2 > 0.0 && self.sigma2 <= 1e4, "must lie in (0, 1e4] 1/s")?;
        check("gains.k-n", self.k_n, self.k_n > 0.0 && self.k_n <= 1e4, "must lie in (0, 1e4] 1/s")?;
        check("gains.k-y", self.k_y, self.k_y > 0.0 && self.k_y <= 1e3, "must lie in (0, 1e3]")?;
        check("gains.k-s", self.k_s, self.k_s >= 0.0 && self.k_s <= 1e4, "must lie in [0, 1e4]")?;
        Ok(())
    }

    /// k_v = sigma1 + sigma2, Eq. (38).
    pub fn k_v(&self) -> f64 {
        self.sigma1 + self.sigma2
    }

    /// k_p = sigma1 sigma2, Eq. (38).
    pub fn k_p(&self) -> f64 {
        self.sigma1 * self.sigma2
    }
}

/// The initial least-squares gain Gamma(t0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "kebab-case", rename_all_fields = "kebab-case")]
pub enum Gamma0 {
    /// The paper's literal Gamma(t0) = I_9 on phi. In the link-data coordinates this is the
    /// information L^T L, plus `null-space-information` on the two directions of psi that
    /// do not change phi (which no measurement ever informs).
    PaperPhiIdentity {
        #[serde(default = "default_null_information")]
        null_space_information: f64,
    },
    /// A diagonal Gamma(t0) on psi = [J1, m2, h2, J2, m3, h3, J3, f1, f2, f3] in SI
    /// units (kg m^2, kg, kg m, kg m^2, kg, kg m, kg m^2, N m s, N m s, N m s), squared.
    LinkDataDiagonal {
        #[serde(deserialize_with = "rtarm_model::exact::array")]
        diagonal: [f64; Q],
    },
}

fn default_null_information() -> f64 {
    1.0
}

/// Least-squares estimator settings (Eqs. 46-48 and Remark 4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct EstimatorConfig {
    /// I_min: every link's estimated rotational inertia about its centre of mass is kept
    /// at or above this (controller-notes 6), which keeps M_hat >= 0.308 I_min.
    pub inertia_floor_kgm2: f64,
    /// m_min: the estimated masses of links 2 and 3 are kept at or above this.
    pub mass_floor_kg: f64,
    /// The initial estimate in link-data coordinates before it is projected into the
    /// consistent set; all zeros is the paper's phi_hat(t0) = 0.
    #[serde(default)]
    #[serde(deserialize_with = "rtarm_model::exact::array")]
    pub initial_link_data: [f64; Q],
    pub gamma0: Gamma0,
}

impl EstimatorConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let imin = self.inertia_floor_kgm2;
        check("estimator.inertia-floor-kgm2", imin, imin > 0.0 && imin <= 1.0, "must lie in (0, 1] kg m^2")?;
        let mmin = self.mass_floor_kg;
        check("estimator.mass-floor-kg", mmin, mmin > 0.0 && mmin <= 100.0, "must lie in (0, 100] kg")?;
        const INIT: [&str; Q] = [
            "estimator.initial-link-data[0]", "estimator.initial-link-data[1]",
            "estimator.initial-link-data[2]", "estimator.initial-link-data[3]",
            "estimator.initial-link-data[4]", "estimator.initial-link-data[5]",
            "estimator.initial-link-data[6]", "estimator.initial-link-data[7]",
            "estimator.initial-link-data[8]", "estimator.initial-link-data[9]",
        ];
        for (i, v) in self.initial_link_data.iter().enumerate() {
            check(INIT[i], *v, v.abs() <= 1e4, "|value| must be <= 1e4 (SI)")?;
        }
        match self.gamma0 {
            Gamma0::PaperPhiIdentity { null_space_information: w } => {
                check("estimator.gamma0.null-space-information", w, w > 0.0 && w <= 1e12, "must lie in (0, 1e12]")?;
            }
            Gamma0::LinkDataDiagonal { diagonal } => {
                const D: [&str; Q] = [
                    "estimator.gamma0.diagonal[0]", "estimator.gamma0.diagonal[1]",
                    "estimator.gamma0.diagonal[2]", "estimator.gamma0.diagonal[3]",
                    "estimator.gamma0.diagonal[4]", "estimator.gamma0.diagonal[5]",
                    "estimator.gamma0.diagonal[6]", "estimator.gamma0.diagonal[7]",
                    "estimator.gamma0.diagonal[8]", "estimator.gamma0.diagonal[9]",
                ];
                for (i, v) in diagonal.iter().enumerate() {
                    check(D[i], *v, *v > 0.0 && *v <= 1e12, "must lie in (0, 1e12] (positive definite Gamma(t0))")?;
                }
            }
        }
        Ok(())
    }
}

/// The desired task-space trajectory of Section 7 (controller-notes 8):
/// xdot_d = [-v1 sin(w1 t), v2 cos(w2 t)], so
/// x_d(t) = x_d(t0) + [v1/w1 (cos(w1 t) - 1), v2/w2 sin(w2 t)].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct TrajectoryConfig {
    /// v1, v2.
    #[serde(deserialize_with = "rtarm_model::exact::array")]
    pub speed_m_s: [f64; M],
    /// w1, w2.
    #[serde(deserialize_with = "rtarm_model::exact::array")]
    pub omega_rad_s: [f64; M],
    /// x_d(t0); absent: the end-effector position at the first tick (x_d(t0) = x(t0)).
    #[serde(default, deserialize_with = "rtarm_model::exact::option_array")]
    pub start_m: Option<[f64; M]>,
}

impl TrajectoryConfig {
    /// xdot_d = 0.05 [-sin(0.1 t), cos(0.2 t)], starting at x(theta(t0)).
    pub const PAPER: TrajectoryConfig = TrajectoryConfig { speed_m_s: [0.05, 0.05], omega_rad_s: [0.1, 0.2], start_m: None };

    pub fn validate(&self) -> Result<(), ConfigError> {
        const V: [&str; 2] = ["trajectory.speed-m-s[0]", "trajectory.speed-m-s[1]"];
        const W: [&str; 2] = ["trajectory.omega-rad-s[0]", "trajectory.omega-rad-s[1]"];
        const S: [&str; 2] = ["trajectory.start-m[0]", "trajectory.start-m[1]"];
        for i in 0..2 {
            check(V[i], self.speed_m_s[i], self.speed_m_s[i].abs() <= 10.0, "|speed| must be <= 10 m/s")?;
            check(W[i], self.omega_rad_s[i], self.omega_rad_s[i] > 0.0 && self.omega_rad_s[i] <= 1e3, "must lie in (0, 1e3] rad/s")?;
            if let Some(s) = self.start_m {
                check(S[i], s[i], s[i].abs() <= 100.0, "|start| must be <= 100 m")?;
            }
        }
        Ok(())
    }
}

/// Everything the controller needs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ControllerConfig {
    /// Nominal control rate; its period is the step of the parameter update.
    pub rate_hz: f64,
    pub geometry: ArmGeometry,
    pub limits: JointLimits,
    pub gains: Gains,
    pub estimator: EstimatorConfig,
    pub trajectory: TrajectoryConfig,
    /// What a re-sync does (crate::resync); absent: resume through a checked transition.
    #[serde(default)]
    pub resync: crate::resync::ResyncConfig,
}

impl ControllerConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check("rate-hz", self.rate_hz, self.rate_hz >= 10.0 && self.rate_hz <= 100_000.0, "must lie in [10, 100000] Hz")?;
        self.geometry.validate().map_err(|source| ConfigError::Model { section: "geometry", source })?;
        self.limits.validate().map_err(|source| ConfigError::Model { section: "limits", source })?;
        self.gains.validate()?;
        self.estimator.validate()?;
        self.trajectory.validate()?;
        self.resync.validate()?;
        Ok(())
    }

    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
}
