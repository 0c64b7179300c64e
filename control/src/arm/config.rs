//! Configuration of the general law (any serial arm, controller-notes 10):
//! raw serde structs, validated by `validate()` against the arm they drive,
//! with an error that names the field, the value and the bound.

use crate::config::{ConfigError, Gains};
use serde::{Deserialize, Serialize};

fn check(field: &'static str, value: f64, ok: bool, bound: &'static str) -> Result<(), ConfigError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange { field, value, bound })
    }
}

/// The task coordinates x of Eq. (2): the position of a point fixed in the tip link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskKind {
    /// m = 2: the base frame's x and y (the paper's planar task).
    PlanarXy,
    /// m = 3: the point's position in the base frame.
    #[serde(rename = "position-3d")]
    Position3d,
}

impl TaskKind {
    /// m, the task dimension.
    pub fn dims(self) -> usize {
        match self {
            TaskKind::PlanarXy => 2,
            TaskKind::Position3d => 3,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            TaskKind::PlanarXy => "planar-xy",
            TaskKind::Position3d => "position-3d",
        }
    }
}

/// The task: its kind and the point, as an offset in the tip link's frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct TaskConfig {
    pub kind: TaskKind,
    #[serde(default)]
    pub offset_m: [f64; 3],
}

/// How the joint-limit factors of beta are scaled (controller-notes 10).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LimitScale {
    /// Eq. (66): `(1 - theta/max)(theta/min - 1)`, i.e. the scale `max min`;
    /// needs 0 < min.
    Paper,
    /// `(max - theta)(theta - min) / ((max - min)/2)^2`: limits of any sign,
    /// each factor 1 at mid-range.
    HalfRange,
}

/// The sub-task of Eqs. (56)-(60): which beta the null-space motion raises.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "kebab-case", rename_all_fields = "kebab-case")]
pub enum SubtaskConfig {
    /// Joint-limit avoidance: beta = prod_i b_i(theta_i), the limits those of
    /// the arm (the URDF's, or the scenario's override).
    JointLimits { scale: LimitScale },
    /// Singularity avoidance (Remark 7): beta = sqrt(det(J J^T)), the task
    /// Jacobian's manipulability.
    Manipulability,
    /// No sub-task: g = 0 (Eq. 60 with k_s = 0), whatever k_s says.
    None,
}

impl SubtaskConfig {
    pub fn name(&self) -> &'static str {
        match self {
            SubtaskConfig::JointLimits { .. } => "joint-limits",
            SubtaskConfig::Manipulability => "manipulability",
            SubtaskConfig::None => "none",
        }
    }
}

/// Where the estimate starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Prior {
    /// phi_hat(t0) = 0 (Section 7), projected into the consistent set.
    Zero,
    /// The controller's model's own parameters (the URDF's nominal values).
    Model,
}

/// Standard deviations of the initial estimate, per kind of parameter (SI):
/// Gamma(t0) = diag(sigma^2), the least-squares Lyapunov function's metric at t0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Uncertainty {
    pub mass_kg: f64,
    pub first_moment_kgm: f64,
    pub inertia_kgm2: f64,
    pub friction_nms: f64,
}

/// The least-squares estimator (Eqs. 46-48) and its consistent set (Remark 4,
/// controller-notes 10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ArmEstimatorConfig {
    /// false: phi_hat stays at the prior (the non-adaptive baseline).
    pub adapt: bool,
    pub prior: Prior,
    /// Gamma(t0) of every link not listed in `links`.
    pub uncertainty: Uncertainty,
    /// Per-link Gamma(t0), by index 1..=n (e.g. a larger one where a payload may hang).
    #[serde(default)]
    pub links: Vec<LinkUncertainty>,
    /// Every link's pseudo-inertia is kept >= diag(e, e, e, m_min): a second
    /// moment of at least `second-moment-floor-kgm2` along every axis and a
    /// mass of at least `mass-floor-kg`.
    pub second_moment_floor_kgm2: f64,
    pub mass_floor_kg: f64,
}

/// The uncertainty of one link (1-based index along the chain).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct LinkUncertainty {
    pub link: usize,
    #[serde(flatten)]
    pub uncertainty: Uncertainty,
}

impl Uncertainty {
    fn validate(&self) -> Result<(), ConfigError> {
        let pos = |f, v: f64| check(f, v, v > 0.0 && v <= 1e4, "must lie in (0, 1e4] (SI)");
        pos("estimator.uncertainty.mass-kg", self.mass_kg)?;
        pos("estimator.uncertainty.first-moment-kgm", self.first_moment_kgm)?;
        pos("estimator.uncertainty.inertia-kgm2", self.inertia_kgm2)?;
        pos("estimator.uncertainty.friction-nms", self.friction_nms)?;
        Ok(())
    }
}

/// x_d(t) = x_d(t0) + a_i (sin(w_i t + p_i) - sin p_i) per task axis i: a closed
/// path when the w_i are commensurate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct HarmonicPath {
    pub amplitude_m: Vec<f64>,
    pub omega_rad_s: Vec<f64>,
    pub phase_rad: Vec<f64>,
}

/// Everything the general law needs besides the arm's model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ArmLawConfig {
    pub rate_hz: f64,
    pub task: TaskConfig,
    pub gains: Gains,
    pub subtask: SubtaskConfig,
    pub estimator: ArmEstimatorConfig,
    pub trajectory: HarmonicPath,
}

impl ArmLawConfig {
    /// Checks every field for an arm of `n` joints with limits `lower`/`upper`.
    pub fn validate(&self, n: usize, lower: &[f64], upper: &[f64]) -> Result<(), ConfigError> {
        check("rate-hz", self.rate_hz, (10.0..=100_000.0).contains(&self.rate_hz), "must lie in [10, 100000] Hz")?;
        self.gains.validate()?;
        let m = self.task.kind.dims();
        check("task.kind", m as f64, m < n, "the task dimension must be below the number of joints (a redundant arm)")?;
        for (i, v) in self.task.offset_m.iter().enumerate() {
            const F: [&str; 3] = ["task.offset-m[0]", "task.offset-m[1]", "task.offset-m[2]"];
            check(F[i], *v, v.abs() <= 2.0, "|offset| must be <= 2 m")?;
        }
        if let SubtaskConfig::JointLimits { scale } = self.subtask {
            for i in 0..n {
                check("limits (lower)", lower[i], lower[i] < upper[i], "every joint needs finite limits with lower < upper for the joint-limit sub-task")?;
                check("limits (upper)", upper[i], upper[i] > lower[i], "every joint needs finite limits with lower < upper for the joint-limit sub-task")?;
                if scale == LimitScale::Paper {
                    check("subtask.scale = paper: limits (lower)", lower[i], lower[i] > 0.0, "Eq. (66) needs 0 < lower; use scale = \"half-range\"")?;
                }
            }
        }
        let e = &self.estimator;
        e.uncertainty.validate()?;
        for l in &e.links {
            check("estimator.links[].link", l.link as f64, l.link >= 1 && l.link <= n, "must be a link index 1..=n")?;
            l.uncertainty.validate()?;
        }
        check("estimator.second-moment-floor-kgm2", e.second_moment_floor_kgm2, e.second_moment_floor_kgm2 > 0.0 && e.second_moment_floor_kgm2 <= 1.0, "must lie in (0, 1] kg m^2")?;
        check("estimator.mass-floor-kg", e.mass_floor_kg, e.mass_floor_kg > 0.0 && e.mass_floor_kg <= 100.0, "must lie in (0, 100] kg")?;
        let t = &self.trajectory;
        for (field, len) in [("trajectory.amplitude-m", t.amplitude_m.len()), ("trajectory.omega-rad-s", t.omega_rad_s.len()), ("trajectory.phase-rad", t.phase_rad.len())] {
            check(field, len as f64, len == m, "needs one entry per task coordinate")?;
        }
        for i in 0..m {
            check("trajectory.amplitude-m[]", t.amplitude_m[i], t.amplitude_m[i].abs() <= 2.0, "|amplitude| must be <= 2 m")?;
            check("trajectory.omega-rad-s[]", t.omega_rad_s[i], t.omega_rad_s[i] >= 0.0 && t.omega_rad_s[i] <= 100.0, "must lie in [0, 100] rad/s")?;
            check("trajectory.phase-rad[]", t.phase_rad[i], t.phase_rad[i].abs() <= 100.0, "|phase| must be <= 100 rad")?;
        }
        Ok(())
    }

    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
}
