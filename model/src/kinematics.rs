//! Forward kinematics and the Jacobian family of the planar n-link arm
//! (Section 7), and the pseudo-inverse identities of Section 3.

use crate::{check, MatM, MatMN, MatN, MatNM, ModelError, VecM, VecN, N};
use serde::{Deserialize, Serialize};

/// Link lengths of the planar arm, in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ArmGeometry {
    #[serde(deserialize_with = "crate::exact::array")]
    pub link_lengths_m: [f64; N],
}

impl ArmGeometry {
    /// The arm of Section 7: l = 0.40, 0.36, 0.32 m.
    pub const PAPER: ArmGeometry = ArmGeometry { link_lengths_m: [0.40, 0.36, 0.32] };

    pub fn validate(&self) -> Result<(), ModelError> {
        const FIELDS: [&str; N] = ["link-lengths-m[0]", "link-lengths-m[1]", "link-lengths-m[2]"];
        for (i, &l) in self.link_lengths_m.iter().enumerate() {
            check(FIELDS[i], l, l > 1e-3 && l < 100.0, "must lie in (0.001, 100) m")?;
        }
        Ok(())
    }
}

/// Everything the controller needs from the kinematics at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    /// x(theta), Section 7 forward kinematics.
    pub x: VecM,
    /// J(theta), m x n (printed transposed in the paper; controller-notes 1).
    pub j: MatMN,
    /// dJ/dt along theta_dot.
    pub j_dot: MatMN,
    /// J+ = J^T (J J^T)^-1, Eq. (5).
    pub j_pinv: MatNM,
    /// d(J+)/dt.
    pub j_pinv_dot: MatNM,
    /// I - J+ J, the null-space projector (Eqs. 9-12).
    pub null_proj: MatN,
    /// J_phi = dJ+/dt J + J+ dJ/dt J+ J, Eq. (14).
    pub j_phi: MatN,
    /// det(J J^T); the distance from a kinematic singularity (Remark 2).
    pub manipulability_sq: f64,
}

/// Cumulative absolute link angles: q_i = theta_1 + ... + theta_i.
#[inline]
fn absolute_angles(theta: &VecN) -> VecN {
    let mut q = VecN::zeros();
    let mut acc = 0.0;
    for i in 0..N {
        acc += theta[i];
        q[i] = acc;
    }
    q
}

impl ArmGeometry {
    /// Forward kinematics x(theta) (Section 7).
    pub fn forward(&self, theta: &VecN) -> VecM {
        let q = absolute_angles(theta);
        let mut x = VecM::zeros();
        for i in 0..N {
            let (s, c) = q[i].sin_cos();
            x[0] += self.link_lengths_m[i] * c;
            x[1] += self.link_lengths_m[i] * s;
        }
        x
    }

    /// J(theta) and dJ/dt for the velocity theta_dot. Column k of J is the sum over
    /// links i >= k of l_i [-sin q_i, cos q_i].
    pub fn jacobian(&self, theta: &VecN, theta_dot: &VecN) -> (MatMN, MatMN) {
        let q = absolute_angles(theta);
        let w = absolute_angles(theta_dot);
        let mut j = MatMN::zeros();
        let mut j_dot = MatMN::zeros();
        // Accumulate from the distal link towards the base.
        let (mut a0, mut a1, mut b0, mut b1) = (0.0, 0.0, 0.0, 0.0);
        for k in (0..N).rev() {
            let (s, c) = q[k].sin_cos();
            let l = self.link_lengths_m[k];
            a0 += -l * s;
            a1 += l * c;
            b0 += -l * c * w[k];
            b1 += -l * s * w[k];
            j[(0, k)] = a0;
            j[(1, k)] = a1;
            j_dot[(0, k)] = b0;
            j_dot[(1, k)] = b1;
        }
        (j, j_dot)
    }

    /// The full set of kinematic quantities at (theta, theta_dot). Returns `None`
    /// when J J^T cannot be inverted (a kinematic singularity, Remark 2).
    pub fn kinematics(&self, theta: &VecN, theta_dot: &VecN) -> Option<Kinematics> {
        let x = self.forward(theta);
        let (j, j_dot) = self.jacobian(theta, theta_dot);
        let jjt: MatM = j * j.transpose();
        let det = jjt.determinant();
        let scale = self.reach().powi(4);
        if !(det > 1e-12 * scale) {
            return None;
        }
        let jjt_inv = jjt.try_inverse()?;
        // Eq. (5).
        let j_pinv: MatNM = j.transpose() * jjt_inv;
        // d/dt [J^T (J J^T)^-1] = Jdot^T (JJ^T)^-1 - J^T (JJ^T)^-1 (Jdot J^T + J Jdot^T) (JJ^T)^-1.
        let jjt_dot: MatM = j_dot * j.transpose() + j * j_dot.transpose();
        let j_pinv_dot: MatNM =
            j_dot.transpose() * jjt_inv - j.transpose() * jjt_inv * jjt_dot * jjt_inv;
        let pj: MatN = j_pinv * j;
        let null_proj = MatN::identity() - pj;
        // Eq. (14).
        let j_phi: MatN = j_pinv_dot * j + j_pinv * j_dot * pj;
        Some(Kinematics { x, j, j_dot, j_pinv, j_pinv_dot, null_proj, j_phi, manipulability_sq: det })
    }

    /// Sum of link lengths, the reach of the arm in metres.
    pub fn reach(&self) -> f64 {
        self.link_lengths_m.iter().sum()
    }
}
