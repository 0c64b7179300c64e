//! The estimator state that survives a restart or a re-sync (psi_hat and
//! Gamma^-1 of Eqs. (46)-(48)), and its validation against the consistent set
//! of Remark 4. The file format that stores it is the daemon's
//! (`rtarm_daemon::checkpoint`); this module only knows the values.

use crate::projection::ConsistentSet;
use nalgebra::Cholesky;
use rtarm_model::params::idx;
use rtarm_model::{MatQ, VecQ, Q};
use serde::{Deserialize, Serialize};

/// Relative tolerance of the symmetry check of Gamma^-1 on restore:
/// |A_ij - A_ji| <= tol max(|A_ij|, |A_ji|, sqrt(A_ii A_jj)).
pub const SYMMETRY_REL_TOL: f64 = 1e-9;

/// The estimator state that survives a restart, in link-data coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EstimatorState {
    /// psi_hat = [J1, m2, h2, J2, m3, h3, J3, f1, f2, f3] (SI units).
    pub psi_hat: [f64; Q],
    /// Gamma^-1 (Eq. 47, information form), row-major: `gamma_inv[row][col]`.
    pub gamma_inv: [[f64; Q]; Q],
}

/// Why an estimator state was refused by [`crate::Controller::restore_estimator`].
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RestoreError {
    #[error("psi_hat[{index}] ({name}) = {value} is not finite")]
    NonFiniteEstimate { index: usize, name: &'static str, value: f64 },
    #[error("gamma_inv[{row}][{col}] = {value} is not finite")]
    NonFiniteInformation { row: usize, col: usize, value: f64 },
    #[error(
        "gamma_inv is not symmetric: [{row}][{col}] = {upper:e} but [{col}][{row}] = {lower:e} \
         (relative tolerance {tolerance:e})"
    )]
    AsymmetricInformation { row: usize, col: usize, upper: f64, lower: f64, tolerance: f64 },
    #[error("gamma_inv is not positive definite (Cholesky failed): smallest eigenvalue {min_eigenvalue:e}, must be > 0")]
    InformationNotPositiveDefinite { min_eigenvalue: f64 },
    #[error("psi_hat is not strictly inside the consistent set: {constraint} = {value:e}, must be > 0")]
    OutsideConsistentSet { constraint: &'static str, value: f64 },
}

impl EstimatorState {
    /// The state of (psi_hat, Gamma^-1).
    pub fn from_parts(psi_hat: &VecQ, gamma_inv: &MatQ) -> Self {
        let mut s = EstimatorState { psi_hat: [0.0; Q], gamma_inv: [[0.0; Q]; Q] };
        for i in 0..Q {
            s.psi_hat[i] = psi_hat[i];
            for j in 0..Q {
                s.gamma_inv[i][j] = gamma_inv[(i, j)];
            }
        }
        s
    }

    /// Checks the state against `set` and returns (psi_hat, Gamma^-1) ready to use:
    /// every value finite; Gamma^-1 symmetric to [`SYMMETRY_REL_TOL`] (made exactly
    /// symmetric, as the update of Eq. (47) keeps it) and positive definite;
    /// psi_hat strictly inside the consistent set (Remark 4).
    pub fn validated(&self, set: &ConsistentSet) -> Result<(VecQ, MatQ), RestoreError> {
        for (index, &value) in self.psi_hat.iter().enumerate() {
            if !value.is_finite() {
                return Err(RestoreError::NonFiniteEstimate { index, name: idx::NAMES[index], value });
            }
        }
        for (row, r) in self.gamma_inv.iter().enumerate() {
            for (col, &value) in r.iter().enumerate() {
                if !value.is_finite() {
                    return Err(RestoreError::NonFiniteInformation { row, col, value });
                }
            }
        }
        let psi = VecQ::from_column_slice(&self.psi_hat);
        let mut g = MatQ::zeros();
        for i in 0..Q {
            g[(i, i)] = self.gamma_inv[i][i];
            for j in (i + 1)..Q {
                let (upper, lower) = (self.gamma_inv[i][j], self.gamma_inv[j][i]);
                let diag_scale = (self.gamma_inv[i][i] * self.gamma_inv[j][j]).abs().sqrt();
                let scale = upper.abs().max(lower.abs()).max(diag_scale);
                if !((upper - lower).abs() <= SYMMETRY_REL_TOL * scale) {
                    return Err(RestoreError::AsymmetricInformation { row: i, col: j, upper, lower, tolerance: SYMMETRY_REL_TOL });
                }
                // Exact when already symmetric (no bits change on a round trip).
                let v = if upper == lower { upper } else { 0.5 * upper + 0.5 * lower };
                g[(i, j)] = v;
                g[(j, i)] = v;
            }
        }
        if Cholesky::new(g).is_none() {
            return Err(RestoreError::InformationNotPositiveDefinite { min_eigenvalue: g.symmetric_eigenvalues().min() });
        }
        if !set.contains_strictly(&psi) {
            let (constraint, value) = first_violation(set, &psi);
            return Err(RestoreError::OutsideConsistentSet { constraint, value });
        }
        Ok((psi, g))
    }
}

/// The first slack of C (projection.rs, in the order `contains_strictly` checks them)
/// that is not strictly positive.
fn first_violation(set: &ConsistentSet, x: &VecQ) -> (&'static str, f64) {
    let imin = set.inertia_floor_kgm2;
    if !(x[idx::J1] - imin > 0.0) {
        return ("J1 - inertia-floor-kgm2", x[idx::J1] - imin);
    }
    const F: [&str; 3] = ["f1", "f2", "f3"];
    for (k, &f) in idx::FRICTION.iter().enumerate() {
        if !(x[f] > 0.0) {
            return (F[k], x[f]);
        }
    }
    const MASS: [&str; 2] = ["m2 - mass-floor-kg", "m3 - mass-floor-kg"];
    const INERTIA: [&str; 2] = ["J2 - inertia-floor-kgm2 - h2^2/m2", "J3 - inertia-floor-kgm2 - h3^2/m3"];
    for (k, &(m, h, j)) in idx::CONES.iter().enumerate() {
        if !(x[m] - set.mass_floor_kg > 0.0) {
            return (MASS[k], x[m] - set.mass_floor_kg);
        }
        let u = x[j] - imin - x[h] * x[h] / x[m];
        if !(u > 0.0) {
            return (INERTIA[k], u);
        }
    }
    ("smallest link inertia - inertia-floor-kgm2", set.min_link_inertia(x) - imin)
}

