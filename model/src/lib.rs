//! Arm model for rtarm: kinematics, dynamics, parameter basis and the
//! joint-limit sub-task of Tatlicioglu et al. (Robotica 2009), Section 7.
//!
//! Everything here is a pure function over nalgebra fixed-size types: no I/O,
//! no allocation. The dynamics are written through the parameter basis
//! `M_j = dM/dphi_j` (and the matching Coriolis and friction bases), so one
//! code path gives `M(theta, phi)` for the plant and `M(theta, phi_hat)` for
//! the controller.
//!
//! Where `controller-notes.md` corrects the printed paper, the comment says so.
//!
//! The general serial arm (issue 14) is [`chain`] (the rigid-body algorithms,
//! fixed capacity, allocation-free) read from a URDF by [`urdf`] (parsing
//! allocates; it runs once, at configuration). docs/model.md has the conventions.

// `!(a > b)` is used on purpose: it is also true when a value is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod chain;
pub mod dynamics;
pub mod exact;
pub mod kinematics;
pub mod params;
pub mod subtask;
pub mod urdf;

pub use dynamics::{Basis, Dynamics};
pub use kinematics::{ArmGeometry, Kinematics};
pub use params::{LinkData, LinkDataSet, ParamMap};
pub use subtask::{JointLimits, SubTask};

use nalgebra::{SMatrix, SVector};

/// Number of joints n (the planar arm of Section 7). `rtarm-protocol` carries the
/// same dimension for the wire; both are leaves, a test ties them together.
pub const N: usize = 3;
/// Task-space dimension m.
pub const M: usize = 2;
/// Number of dynamic parameters p (Eq. 68).
pub const P: usize = 9;
/// Number of link-data coordinates psi (see [`params`]).
pub const Q: usize = 10;

pub type VecN = SVector<f64, N>;
pub type VecM = SVector<f64, M>;
pub type VecP = SVector<f64, P>;
pub type VecQ = SVector<f64, Q>;
pub type MatN = SMatrix<f64, N, N>;
pub type MatM = SMatrix<f64, M, M>;
/// m x n, the shape of J.
pub type MatMN = SMatrix<f64, M, N>;
/// n x m, the shape of J+.
pub type MatNM = SMatrix<f64, N, M>;
/// n x p, the shape of the regressor Y and Y_f.
pub type MatNP = SMatrix<f64, N, P>;
/// p x q, the link-data -> phi map L.
pub type MatPQ = SMatrix<f64, P, Q>;
pub type MatQ = SMatrix<f64, Q, Q>;
pub type MatNQ = SMatrix<f64, N, Q>;

/// Errors of model construction (configuration), one enum for the domain.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("{field} = {value} is out of range: {bound}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        bound: &'static str,
    },
}

pub(crate) fn check(field: &'static str, value: f64, ok: bool, bound: &'static str) -> Result<(), ModelError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(ModelError::OutOfRange { field, value, bound })
    }
}
