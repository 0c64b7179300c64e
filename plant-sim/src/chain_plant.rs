//! A simulated serial arm of any [`Chain`] (up to `MAX_JOINTS` joints):
//!
//! ```text
//! M(q) qdd + C(q, qd) qd + g(q) + D qd = tau
//! ```
//!
//! integrated as [`crate::Plant`] integrates Eq. (68): fixed-step classical RK4,
//! `substeps` steps per control period, the torque held over the whole period
//! (zero-order hold). Forward dynamics: `qdd = M(q)^-1 (tau - rnea(q, qd, 0) - D qd)`,
//! M from the CRBA ([`Chain::mass_matrix`]) and the bias from the RNEA with
//! gravity and no acceleration ([`Chain::rnea`]), solved by a Cholesky
//! factorisation of the fixed 12 x 12 matrix whose block past n is made the
//! identity (so the joints past n stay at rest). Everything in [`ChainPlant::step`]
//! is on the stack: no allocation.
//!
//! A **payload** ([`PayloadConfig`]) is a point mass rigidly attached to the tip
//! link, added to the last body's inertia when the plant is built. The controller
//! is not told about it: [`ChainPlant::true_params`] reports the parameters with
//! it, for the test harness to compare estimates against.

use crate::PlantFault;
use nalgebra::{Matrix3, Point3, Vector3};
use rtarm_model::chain::{Chain, JVec, ParamVec, RigidInertia, MAX_JOINTS};
use serde::{Deserialize, Serialize};

/// Bounds of [`PayloadConfig`].
pub const PAYLOAD_MAX_MASS_KG: f64 = 100.0;
pub const PAYLOAD_MAX_OFFSET_M: f64 = 2.0;
/// Bounds of the RK4 substeps per control period (as [`crate::IntegratorConfig`]).
pub const MAX_SUBSTEPS: u32 = 10_000;

/// Errors of building a [`ChainPlant`]; each names the field and the bound.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChainPlantError {
    #[error("{field} = {value} is out of range: {bound}")]
    OutOfRange { field: &'static str, value: f64, bound: &'static str },
    #[error("{field} has {len} entries: the chain has n = {n} joints")]
    Length { field: &'static str, len: usize, n: usize },
    #[error("{field}[{index}] = {value} is not a finite number")]
    NonFinite { field: &'static str, index: usize, value: f64 },
}

/// A point mass rigidly attached to the tip link, unknown to the controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct PayloadConfig {
    /// Mass, in [0, 100] kg.
    pub mass_kg: f64,
    /// Position of the mass in the tip link's frame, |offset| <= 2 m.
    pub offset_m: [f64; 3],
}

impl PayloadConfig {
    pub fn validate(&self) -> Result<(), ChainPlantError> {
        let m = self.mass_kg;
        if !(m.is_finite() && (0.0..=PAYLOAD_MAX_MASS_KG).contains(&m)) {
            return Err(ChainPlantError::OutOfRange { field: "payload.mass-kg", value: m, bound: "must lie in [0, 100] kg" });
        }
        for (i, &v) in self.offset_m.iter().enumerate() {
            if !v.is_finite() {
                return Err(ChainPlantError::NonFinite { field: "payload.offset-m", index: i, value: v });
            }
        }
        let norm = Vector3::from(self.offset_m).norm();
        if norm > PAYLOAD_MAX_OFFSET_M {
            return Err(ChainPlantError::OutOfRange { field: "|payload.offset-m|", value: norm, bound: "must be at most 2 m" });
        }
        Ok(())
    }

    /// The payload as a rigid inertia in the last body's frame, for a chain whose
    /// tip link has pose `tip_offset` in that body.
    fn inertia_in_last_body(&self, chain: &Chain) -> RigidInertia {
        let com = (chain.tip_offset() * Point3::from(Vector3::from(self.offset_m))).coords;
        RigidInertia { mass: self.mass_kg, com, inertia_com: Matrix3::zeros() }
    }
}

/// Joint state and the task point, as a driver reports them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainPlantState {
    pub t_s: f64,
    /// Joint positions (rad or m), zero past n.
    pub q: JVec,
    /// Joint velocities, zero past n.
    pub qd: JVec,
    /// Task point in the base frame: `point_position(q, task_offset)`.
    pub x: Vector3<f64>,
    /// Its velocity `J(q) qd`.
    pub x_dot: Vector3<f64>,
}

/// The simulated serial arm (see the module docs).
#[derive(Debug, Clone)]
pub struct ChainPlant {
    /// The arm with the payload merged into its last body.
    chain: Chain,
    payload: Option<PayloadConfig>,
    task_offset: Vector3<f64>,
    substeps: u32,
    t_s: f64,
    q: JVec,
    qd: JVec,
}

fn joint_vector(field: &'static str, v: &[f64], n: usize) -> Result<JVec, ChainPlantError> {
    if v.len() != n {
        return Err(ChainPlantError::Length { field, len: v.len(), n });
    }
    let mut out = JVec::zeros();
    for (i, &x) in v.iter().enumerate() {
        if !x.is_finite() {
            return Err(ChainPlantError::NonFinite { field, index: i, value: x });
        }
        out[i] = x;
    }
    Ok(out)
}

impl ChainPlant {
    /// The plant of `chain` (its gravity and damping as set) carrying `payload`,
    /// reporting the point `task_offset` of the tip link's frame, at rest or moving
    /// from `(q0, qd0)` (n entries each, finite).
    pub fn new(
        chain: Chain,
        payload: Option<PayloadConfig>,
        task_offset: Vector3<f64>,
        substeps: u32,
        q0: &[f64],
        qd0: &[f64],
    ) -> Result<Self, ChainPlantError> {
        if !(1..=MAX_SUBSTEPS).contains(&substeps) {
            return Err(ChainPlantError::OutOfRange { field: "substeps", value: substeps as f64, bound: "must lie in [1, 10000]" });
        }
        for (i, &v) in task_offset.iter().enumerate() {
            if !v.is_finite() {
                return Err(ChainPlantError::NonFinite { field: "task-offset", index: i, value: v });
            }
        }
        let n = chain.n();
        let q = joint_vector("q0", q0, n)?;
        let qd = joint_vector("qd0", qd0, n)?;
        let chain = match &payload {
            Some(p) => {
                p.validate()?;
                with_payload(&chain, p)
            }
            None => chain,
        };
        Ok(ChainPlant { chain, payload, task_offset, substeps, t_s: 0.0, q, qd })
    }

    /// The plant's arm, payload included.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    pub fn payload(&self) -> Option<&PayloadConfig> {
        self.payload.as_ref()
    }

    pub fn task_offset(&self) -> &Vector3<f64> {
        &self.task_offset
    }

    /// The true parameter vector (`Chain::params` layout), payload included.
    pub fn true_params(&self) -> ParamVec {
        self.chain.params()
    }

    pub fn state(&self) -> ChainPlantState {
        let jac = self.chain.point_jacobian(&self.q, &self.task_offset);
        ChainPlantState {
            t_s: self.t_s,
            q: self.q,
            qd: self.qd,
            x: self.chain.point_position(&self.q, &self.task_offset),
            x_dot: jac * self.qd,
        }
    }

    /// `qdd = M^-1 (tau - rnea(q, qd, 0) - D qd)`; zero past n.
    fn acceleration(&self, q: &JVec, qd: &JVec, tau: &JVec) -> Result<JVec, PlantFault> {
        let n = self.chain.n();
        let mut m = self.chain.mass_matrix(q);
        for i in n..MAX_JOINTS {
            m[(i, i)] = 1.0;
        }
        let bias = self.chain.rnea(q, qd, &JVec::zeros()) + self.chain.damping().component_mul(qd);
        let mut rhs = JVec::zeros();
        for i in 0..n {
            rhs[i] = tau[i] - bias[i];
        }
        m.cholesky().map(|c| c.solve(&rhs)).ok_or(PlantFault::IndefiniteInertia)
    }

    /// Advance one control period `dt_s` (> 0) with `tau` held constant
    /// (zero-order hold), by `substeps` classical RK4 steps. Entries of `tau` past
    /// n are ignored. A refused or failed step leaves the state unchanged.
    /// Allocation-free.
    pub fn step(&mut self, tau: &JVec, dt_s: f64) -> Result<ChainPlantState, PlantFault> {
        let n = self.chain.n();
        if !tau.iter().take(n).all(|v| v.is_finite()) {
            return Err(PlantFault::NonFiniteTorque);
        }
        let mut tau_n = JVec::zeros();
        tau_n.rows_mut(0, n).copy_from(&tau.rows(0, n));
        let h = dt_s / self.substeps as f64;
        let (mut q, mut qd) = (self.q, self.qd);
        for _ in 0..self.substeps {
            let a1 = self.acceleration(&q, &qd, &tau_n)?;
            let (q2, qd2) = (q + qd * (0.5 * h), qd + a1 * (0.5 * h));
            let a2 = self.acceleration(&q2, &qd2, &tau_n)?;
            let (q3, qd3) = (q + qd2 * (0.5 * h), qd + a2 * (0.5 * h));
            let a3 = self.acceleration(&q3, &qd3, &tau_n)?;
            let (q4, qd4) = (q + qd3 * h, qd + a3 * h);
            let a4 = self.acceleration(&q4, &qd4, &tau_n)?;
            q += (qd + (qd2 + qd3) * 2.0 + qd4) * (h / 6.0);
            qd += (a1 + (a2 + a3) * 2.0 + a4) * (h / 6.0);
        }
        if !q.iter().chain(qd.iter()).all(|v| v.is_finite()) {
            return Err(PlantFault::NonFiniteState);
        }
        self.q = q;
        self.qd = qd;
        self.t_s += dt_s;
        Ok(self.state())
    }
}

/// `chain` with the payload's point mass merged into its last body (same
/// gravity, damping, tip offset).
fn with_payload(chain: &Chain, p: &PayloadConfig) -> Chain {
    let mut joints = chain.joints().to_vec();
    let last = joints.last_mut().expect("a chain has at least one joint");
    last.inertia = last.inertia.combined(&p.inertia_in_last_body(chain));
    let mut out = Chain::new(chain.base_link().to_string(), chain.tip_link().to_string(), joints, *chain.tip_offset());
    out.set_gravity(*chain.gravity());
    out
}
