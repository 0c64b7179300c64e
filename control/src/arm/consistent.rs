//! Remark 4 for any serial arm (controller-notes 10): the estimate stays in the
//! set where every link's 4 x 4 pseudo-inertia is at least a margin,
//! `J_i(pi_i) >= E = diag(e, e, e, m_min)`, and every viscous coefficient is
//! non-negative. The set is convex (J_i is linear in pi_i, the PSD cone is
//! convex) and contains every physical arm whose links have a second moment
//! of at least e along each axis and a mass of at least m_min; on it
//! M(q, pi) is positive definite for every q (Wensing, Kim, Slotine, RA-L 2018).
//!
//! The projection in the metric H = Gamma^-1 is the log-barrier Newton method
//! of `crate::projection` with the barrier `-log det(J_i - E)` per link
//! (self-concordant, parameter 4) and `-log f_i` per joint, warm-started at
//! the previous estimate; the same stopping rule gives
//! `||x - q||_H^2 <= ||p - q||_H^2 - 1/2 ||p - x||_H^2` for every q in the set,
//! so V of Appendix C cannot increase. Allocation-free after `Workspace::new`.
//!
//! Parameter layout (compact, p = 11 n): link i's ten numbers
//! `[m, h_x, h_y, h_z, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]` at 10 i, joint i's viscous
//! coefficient at 10 n + i.

use crate::projection::ProjectionFault;
use nalgebra::{Cholesky, DMatrix, DVector, Matrix4};
use rtarm_model::chain::{pseudo_inertia, LinkParams, LINK_PARAMS};

/// mu is divided by this factor after each centring.
const MU_FACTOR: f64 = 16.0;
/// Stop at the latest when nu * mu has fallen below this fraction of the initial distance.
const REL_GAP: f64 = 1e-12;
/// Hard cap on Newton steps (a fault if exceeded).
pub const MAX_NEWTON_STEPS: u32 = 400;

/// The consistent set of an n-joint arm.
#[derive(Debug, Clone, PartialEq)]
pub struct PseudoInertiaSet {
    pub n: usize,
    /// E = diag(e, e, e, m_min).
    pub floor: Matrix4<f64>,
    /// dJ/dpi_k for the ten link parameters (constant: J is linear).
    basis: [Matrix4<f64>; LINK_PARAMS],
    /// [`Self::interior_point`], kept so the projection need not allocate it.
    interior: DVector<f64>,
}

/// Scratch of the projection, sized once for p = 11 n parameters.
#[derive(Debug, Clone)]
pub struct Workspace {
    pub x: DVector<f64>,
    grad: DVector<f64>,
    dx: DVector<f64>,
    xn: DVector<f64>,
    tmp: DVector<f64>,
    hess: DMatrix<f64>,
}

impl Workspace {
    pub fn new(p: usize) -> Self {
        Workspace {
            x: DVector::zeros(p),
            grad: DVector::zeros(p),
            dx: DVector::zeros(p),
            xn: DVector::zeros(p),
            tmp: DVector::zeros(p),
            hess: DMatrix::zeros(p, p),
        }
    }
}

fn link(x: &DVector<f64>, i: usize) -> LinkParams {
    LinkParams::from_column_slice(&x.as_slice()[LINK_PARAMS * i..LINK_PARAMS * (i + 1)])
}

impl PseudoInertiaSet {
    pub fn new(n: usize, second_moment_floor: f64, mass_floor: f64) -> Self {
        let mut basis = [Matrix4::zeros(); LINK_PARAMS];
        for (k, b) in basis.iter_mut().enumerate() {
            let mut e = LinkParams::zeros();
            e[k] = 1.0;
            *b = pseudo_inertia(&e);
        }
        let floor = Matrix4::from_diagonal(&nalgebra::Vector4::new(second_moment_floor, second_moment_floor, second_moment_floor, mass_floor));
        let mut set = PseudoInertiaSet { n, floor, basis, interior: DVector::zeros(0) };
        set.interior = set.make_interior_point();
        set
    }

    pub fn params(&self) -> usize {
        (LINK_PARAMS + 1) * self.n
    }

    /// `J_i(x) - E`.
    pub fn slack(&self, x: &DVector<f64>, i: usize) -> Matrix4<f64> {
        pseudo_inertia(&link(x, i)) - self.floor
    }

    /// Every slack strictly positive (definite).
    pub fn contains_strictly(&self, x: &DVector<f64>) -> bool {
        (0..self.n).all(|i| Cholesky::new(self.slack(x, i)).is_some())
            && (0..self.n).all(|i| x[LINK_PARAMS * self.n + i] > 0.0)
    }

    /// Smallest eigenvalue of any `J_i - E` and smallest friction: both > 0 inside.
    pub fn min_slack(&self, x: &DVector<f64>) -> (f64, f64) {
        let s = (0..self.n).map(|i| self.slack(x, i).symmetric_eigenvalues().min()).fold(f64::INFINITY, f64::min);
        let f = (0..self.n).map(|i| x[LINK_PARAMS * self.n + i]).fold(f64::INFINITY, f64::min);
        (s, f)
    }

    /// Smallest eigenvalue of any `J_i - E` relative to that link's `tr(J_i)`,
    /// and of any friction relative to 1 N m s.
    fn thinnest_relative_slack(&self, x: &DVector<f64>) -> f64 {
        let mut v = f64::INFINITY;
        for i in 0..self.n {
            let s = self.slack(x, i);
            let tr = pseudo_inertia(&link(x, i)).trace().abs().max(1e-300);
            v = v.min(s.symmetric_eigenvalues().min() / tr);
            v = v.min(x[LINK_PARAMS * self.n + i]);
        }
        v
    }

    fn nu(&self) -> f64 {
        5.0 * self.n as f64
    }

    /// A strictly feasible point: every link a 1 kg body with second moment
    /// 0.01 kg m^2 about its origin along each axis (plus the floors), friction 1.
    pub fn interior_point(&self) -> DVector<f64> {
        self.interior.clone()
    }

    fn make_interior_point(&self) -> DVector<f64> {
        let mut x = DVector::zeros(self.params());
        let j = self.floor * 2.0 + Matrix4::from_diagonal(&nalgebra::Vector4::new(0.01, 0.01, 0.01, 1.0));
        let l = rtarm_model::chain::link_params_of_pseudo_inertia(&j);
        for i in 0..self.n {
            x.rows_mut(LINK_PARAMS * i, LINK_PARAMS).copy_from(&l);
            x[LINK_PARAMS * self.n + i] = 1.0;
        }
        x
    }

    fn barrier_value(&self, x: &DVector<f64>) -> f64 {
        let mut v = 0.0;
        for i in 0..self.n {
            match Cholesky::new(self.slack(x, i)) {
                Some(c) => v -= 2.0 * (0..4).map(|k| c.l_dirty()[(k, k)].ln()).sum::<f64>(),
                None => return f64::INFINITY,
            }
        }
        for i in 0..self.n {
            v -= x[LINK_PARAMS * self.n + i].ln();
        }
        v
    }

    /// Adds `mu` times the barrier's gradient and Hessian at a strictly
    /// feasible x to `grad` and `hess`; returns the barrier's value.
    /// `d/dpi_k (-log det S) = -tr(S^-1 A_k)`, `d2 = tr(S^-1 A_k S^-1 A_l)`.
    fn add_barrier(&self, x: &DVector<f64>, mu: f64, grad: &mut DVector<f64>, hess: &mut DMatrix<f64>) -> f64 {
        let mut val = 0.0;
        for i in 0..self.n {
            let s = self.slack(x, i);
            let Some(c) = Cholesky::new(s) else { return f64::INFINITY };
            val -= 2.0 * (0..4).map(|k| c.l_dirty()[(k, k)].ln()).sum::<f64>();
            // With S = L L^T: tr(S^-1 A_k S^-1 A_l) = <G_k, G_l> (Frobenius), G_k =
            // L^-1 A_k L^-T. Computed as this Gram matrix the Hessian is positive
            // semidefinite in floating point too, however thin the slack.
            let l_inv = c.l().try_inverse().unwrap_or_else(Matrix4::zeros);
            let mut gk = [Matrix4::zeros(); LINK_PARAMS];
            for k in 0..LINK_PARAMS {
                gk[k] = l_inv * self.basis[k] * l_inv.transpose();
            }
            let o = LINK_PARAMS * i;
            for k in 0..LINK_PARAMS {
                grad[o + k] -= mu * gk[k].trace();
                for l in k..LINK_PARAMS {
                    let t = gk[k].dot(&gk[l]);
                    hess[(o + k, o + l)] += mu * t;
                    if l != k {
                        hess[(o + l, o + k)] += mu * t;
                    }
                }
            }
        }
        for i in 0..self.n {
            let k = LINK_PARAMS * self.n + i;
            let f = x[k];
            val -= f.ln();
            grad[k] -= mu / f;
            hess[(k, k)] += mu / (f * f);
        }
        val
    }

    /// argmin over the set of (x - p)^T H (x - p) from the strictly feasible
    /// `start` (the log-barrier Newton method of `crate::projection::ConsistentSet::project`,
    /// same stopping rule and guarantee). The result is `ws.x`; returns the Newton steps.
    pub fn project(&self, p: &DVector<f64>, h: &DMatrix<f64>, start: &DVector<f64>, ws: &mut Workspace) -> Result<u32, ProjectionFault> {
        if !self.contains_strictly(start) {
            return Err(ProjectionFault::InfeasibleStart);
        }
        let dist = |x: &DVector<f64>, d: &mut DVector<f64>, tmp: &mut DVector<f64>| -> f64 {
            d.copy_from(x);
            *d -= p;
            tmp.gemv(1.0, h, d, 0.0);
            0.5 * tmp.dot(d)
        };
        ws.x.copy_from(start);
        // The start is only a warm start (the guarantee holds from any strictly
        // feasible one): a start on the verge of the boundary would make the first
        // Newton system numerically singular, so move it 1e-6 of the way to the
        // set's interior point, which keeps it strictly feasible (convexity).
        if self.thinnest_relative_slack(&ws.x) < 1e-9 {
            ws.x.axpy(1e-6, &self.interior, 1.0 - 1e-6);
        }
        let d0 = dist(&ws.x, &mut ws.xn, &mut ws.tmp);
        if !(d0 > 0.0) {
            return Ok(0);
        }
        let nu = self.nu();
        let mut mu = d0 / nu;
        let mu_final = mu * REL_GAP;
        let mut steps = 0u32;
        loop {
            loop {
                // grad = H (x - p) + mu grad B; hess = H + mu hess B.
                ws.xn.copy_from(&ws.x);
                ws.xn -= p;
                ws.grad.gemv(1.0, h, &ws.xn, 0.0);
                ws.hess.copy_from(h);
                let b = self.add_barrier(&ws.x, mu, &mut ws.grad, &mut ws.hess);
                let m = std::mem::take(&mut ws.hess);
                let Some(chol) = Cholesky::new(m) else {
                    ws.hess = DMatrix::zeros(p.len(), p.len());
                    return Err(ProjectionFault::NotPositiveDefinite);
                };
                ws.dx.copy_from(&ws.grad);
                chol.solve_mut(&mut ws.dx);
                ws.hess = chol.unpack();
                ws.dx.neg_mut();
                let decrement_sq = -ws.grad.dot(&ws.dx);
                steps += 1;
                if steps > MAX_NEWTON_STEPS {
                    return Err(ProjectionFault::NoConvergence);
                }
                let resolution = 1e-15 * ws.x.amax();
                if decrement_sq <= 1e-3 * mu || ws.dx.amax() <= resolution {
                    ws.xn.copy_from(&ws.x);
                    ws.xn += &ws.dx;
                    if self.contains_strictly(&ws.xn) {
                        ws.x.copy_from(&ws.xn);
                    }
                    break;
                }
                let f0 = dist(&ws.x, &mut ws.xn, &mut ws.tmp) + mu * b;
                let mut t = 1.0;
                let t_min = 1.0 / (1.0 + (decrement_sq / mu).sqrt());
                loop {
                    ws.xn.copy_from(&ws.x);
                    ws.xn.axpy(t, &ws.dx, 1.0);
                    if self.contains_strictly(&ws.xn) {
                        let bv = self.barrier_value(&ws.xn);
                        let xn = std::mem::take(&mut ws.xn);
                        let mut d = std::mem::take(&mut ws.grad);
                        let fn_ = dist(&xn, &mut d, &mut ws.tmp) + mu * bv;
                        ws.xn = xn;
                        ws.grad = d;
                        if fn_ <= f0 - 0.25 * t * decrement_sq || t <= t_min {
                            ws.x.copy_from(&ws.xn);
                            break;
                        }
                    } else if t <= t_min {
                        return Err(ProjectionFault::NoConvergence);
                    }
                    t = (t * 0.5).max(t_min);
                }
            }
            // The stopping rule of crate::projection (non-expansive, Appendix C).
            let moved_sq = 2.0 * dist(&ws.x, &mut ws.xn, &mut ws.tmp);
            if 2.0 * mu * nu <= 0.5 * moved_sq || mu <= mu_final {
                return Ok(steps);
            }
            mu /= MU_FACTOR;
        }
    }
}
