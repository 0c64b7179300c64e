//! The dynamics of Eq. (68), written through the parameter basis.
//!
//! Each inertial basis matrix has the form `M_j(theta) = f_j(theta) K_j` with a
//! constant pattern K_j and a scalar f_j in {1, 1, 1, c2, c23, c3}, so
//! `M(theta, phi) = sum_j phi_j M_j(theta)` serves the plant (true phi) and the
//! controller (phi_hat) alike, and every derivative the controller needs
//! (dM/dtheta_k, Mdot, the gradient of theta_dot^T M_j theta_dot) comes from the
//! same table.
//!
//! Inertia entries follow controller-notes 1, not the printed text:
//! m13 = phi3 + phi5 c23 + phi6 c3 and m23 = phi3 + phi6 c3 (the printed phi2
//! makes M indefinite). V_m is as printed (it is the Christoffel form).

use crate::{MatN, MatNP, VecN, VecP, N, P};

/// Number of inertial parameters (phi1..phi6); phi7..phi9 are friction.
pub const P_INERTIAL: usize = 6;

const fn pattern(rows: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    rows
}

/// Constant patterns K_j of the inertial basis (row-major), Eq. (68) with the
/// corrected m13, m23 (controller-notes 1).
const K: [[[f64; 3]; 3]; P_INERTIAL] = [
    // phi1: m11
    pattern([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
    // phi2: m12, m22
    pattern([[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]]),
    // phi3: m13, m23, m33 (controller-notes 1: phi3, not phi2, in m13 and m23)
    pattern([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0]]),
    // phi4 c2: 2 c2 in m11, c2 in m12
    pattern([[2.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
    // phi5 c23: 2 c23 in m11, c23 in m12, m13
    pattern([[2.0, 1.0, 1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]),
    // phi6 c3: 2 c3 in m11, m12, m22; c3 in m13, m23
    pattern([[2.0, 2.0, 1.0], [2.0, 2.0, 1.0], [1.0, 1.0, 0.0]]),
];

#[inline]
fn k_matrix(j: usize) -> MatN {
    let k = &K[j];
    MatN::new(k[0][0], k[0][1], k[0][2], k[1][0], k[1][1], k[1][2], k[2][0], k[2][1], k[2][2])
}

/// The configuration-dependent part of the basis at one theta: f_j and grad f_j.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Basis {
    /// f_j(theta), j = 1..6.
    pub f: [f64; P_INERTIAL],
    /// d f_j / d theta, j = 1..6.
    pub grad_f: [VecN; P_INERTIAL],
    /// s2, s3, s23, for the printed Coriolis matrix.
    s2: f64,
    s3: f64,
    s23: f64,
}

impl Basis {
    pub fn at(theta: &VecN) -> Self {
        let (s2, c2) = theta[1].sin_cos();
        let (s3, c3) = theta[2].sin_cos();
        let (s23, c23) = (theta[1] + theta[2]).sin_cos();
        let z = VecN::zeros();
        Basis {
            f: [1.0, 1.0, 1.0, c2, c23, c3],
            grad_f: [z, z, z, VecN::new(0.0, -s2, 0.0), VecN::new(0.0, -s23, -s23), VecN::new(0.0, 0.0, -s3)],
            s2,
            s3,
            s23,
        }
    }

    /// M_j(theta) = dM/dphi_j, j = 0..P-1 (zero for the friction parameters).
    pub fn m_j(&self, j: usize) -> MatN {
        if j < P_INERTIAL {
            k_matrix(j) * self.f[j]
        } else {
            MatN::zeros()
        }
    }

    /// dM_j/dtheta_k.
    pub fn dm_j(&self, j: usize, k: usize) -> MatN {
        if j < P_INERTIAL {
            k_matrix(j) * self.grad_f[j][k]
        } else {
            MatN::zeros()
        }
    }

    /// M(theta, phi) = sum_j phi_j M_j(theta), Eq. (68) with controller-notes 1.
    /// Linear in phi: pass the true phi for the plant, phi_hat for the controller,
    /// or phi_hat_dot for M(theta, phi_hat_dot).
    pub fn inertia(&self, phi: &VecP) -> MatN {
        let mut m = MatN::zeros();
        for j in 0..P_INERTIAL {
            m += k_matrix(j) * (phi[j] * self.f[j]);
        }
        m
    }

    /// sum_k dM/dtheta_k(phi) theta_dot_k: the time derivative of M(theta(t), phi)
    /// at constant phi.
    pub fn inertia_dot(&self, phi: &VecP, theta_dot: &VecN) -> MatN {
        let mut m = MatN::zeros();
        for j in 3..P_INERTIAL {
            m += k_matrix(j) * (phi[j] * self.grad_f[j].dot(theta_dot));
        }
        m
    }

    /// Centripetal-Coriolis matrix V_m(theta, theta_dot) of Eq. (68), as printed.
    pub fn coriolis(&self, phi: &VecP, td: &VecN) -> MatN {
        let (p4, p5, p6) = (phi[3], phi[4], phi[5]);
        let (s2, s3, s23) = (self.s2, self.s3, self.s23);
        let (t1, t2, t3) = (td[0], td[1], td[2]);
        let v11 = -p4 * s2 * t2 - p5 * s23 * t2 - p5 * s23 * t3 - p6 * s3 * t3;
        let v12 = -(p4 * s2 + p5 * s23) * (t1 + t2) - p5 * s23 * t3 - 2.0 * p6 * s3 * t3;
        let v13 = -(p5 * s23 + p6 * s3) * (t1 + t3) - p5 * s23 * t2;
        let v21 = (p4 * s2 + p5 * s23) * t1;
        let v22 = -p6 * s3 * t3;
        let v23 = -p6 * s3 * (2.0 * t1 + t2 + t3);
        let v31 = (p5 * s23 + p6 * s3) * t1;
        let v32 = p6 * s3 * (2.0 * t1 + t2);
        MatN::new(v11, v12, v13, v21, v22, v23, v31, v32, 0.0)
    }

    /// F_d = diag(phi7, phi8, phi9), Eq. (68).
    pub fn friction(phi: &VecP) -> MatN {
        MatN::from_diagonal(&VecN::new(phi[6], phi[7], phi[8]))
    }

    /// N(theta, theta_dot) = V_m theta_dot + F_d theta_dot (Eq. 1 with Eq. 68).
    pub fn nonlinear(&self, phi: &VecP, theta_dot: &VecN) -> VecN {
        (self.coriolis(phi, theta_dot) + Self::friction(phi)) * theta_dot
    }

    /// Column j: M_j theta_dot (the B_j^T theta_dot of Appendix B).
    pub fn m_theta_dot(&self, theta_dot: &VecN) -> MatNP {
        let mut out = MatNP::zeros();
        for j in 0..P_INERTIAL {
            out.set_column(j, &(k_matrix(j) * theta_dot * self.f[j]));
        }
        out
    }

    /// Column j: A_j - Bdot_j theta_dot = -(1/2) d/dtheta (theta_dot^T M_j theta_dot) + F_j theta_dot
    /// (controller-notes 2). With this, Y_j = M_j theta_ddot + (V_j + F_j) theta_dot
    /// = d/dt(M_j theta_dot) + (column j of this matrix).
    pub fn regressor_drift(&self, theta_dot: &VecN) -> MatNP {
        let mut out = MatNP::zeros();
        for j in 3..P_INERTIAL {
            let quad = (k_matrix(j) * theta_dot).dot(theta_dot);
            out.set_column(j, &(self.grad_f[j] * (-0.5 * quad)));
        }
        for i in 0..N {
            out[(i, P_INERTIAL + i)] = theta_dot[i];
        }
        out
    }

    /// The regressor Y(theta, theta_dot, theta_ddot) of Property 2 (Eq. 3), which
    /// needs the acceleration: for tests and for the simulator's bookkeeping only.
    pub fn regressor(&self, theta_dot: &VecN, theta_ddot: &VecN) -> MatNP {
        let mut y = MatNP::zeros();
        let mut unit = VecP::zeros();
        for j in 0..P {
            unit[j] = 1.0;
            let col = self.inertia(&unit) * theta_ddot + self.nonlinear(&unit, theta_dot);
            y.set_column(j, &col);
            unit[j] = 0.0;
        }
        y
    }
}

/// The plant dynamics of Eq. (68) with a fixed parameter vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dynamics {
    pub phi: VecP,
}

impl Dynamics {
    pub fn new(phi: VecP) -> Self {
        Dynamics { phi }
    }

    /// theta_ddot = M^-1 (tau - V_m theta_dot - F_d theta_dot), Eq. (68).
    /// `None` if M is not positive definite (never for physical phi).
    pub fn acceleration(&self, theta: &VecN, theta_dot: &VecN, tau: &VecN) -> Option<VecN> {
        let b = Basis::at(theta);
        let m = b.inertia(&self.phi);
        let rhs = tau - b.nonlinear(&self.phi, theta_dot);
        m.cholesky().map(|c| c.solve(&rhs))
    }

    /// Kinetic energy (1/2) theta_dot^T M theta_dot.
    pub fn kinetic_energy(&self, theta: &VecN, theta_dot: &VecN) -> f64 {
        0.5 * (Basis::at(theta).inertia(&self.phi) * theta_dot).dot(theta_dot)
    }
}
