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

// The loops index several parallel per-link arrays by the link number.
#![allow(clippy::needless_range_loop)]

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

    /// Every slack positive semidefinite (to 1e-12 of the link's trace) and every friction >= 0.
    pub fn contains(&self, x: &DVector<f64>) -> bool {
        (0..self.n).all(|i| {
            let s = self.slack(x, i);
            s.symmetric_eigenvalues().min() >= -1e-12 * pseudo_inertia(&link(x, i)).trace().abs()
        }) && (0..self.n).all(|i| x[LINK_PARAMS * self.n + i] >= 0.0)
    }

    /// Every slack strictly positive (definite).
    pub fn contains_strictly(&self, x: &DVector<f64>) -> bool {
        (0..self.n).all(|i| Cholesky::new(self.slack(x, i)).is_some())
            && (0..self.n).all(|i| x[LINK_PARAMS * self.n + i] > 0.0)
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

/// Largest number of coordinates of a reduced projection (three links and two
/// frictions); a larger active set falls back to the full projection.
pub const MAX_REDUCED: usize = 3 * LINK_PARAMS + 2;
/// The size of the common case: one link (and one friction).
const SMALL_REDUCED: usize = LINK_PARAMS + 1;

/// The constraints a reduced projection enforces: some links' pseudo-inertia
/// margins and some joints' friction signs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ActiveSet {
    /// Bit i: link i's `J_i - E > 0`; bit 16 + i: joint i's `f_i > 0`.
    bits: u32,
}

impl ActiveSet {
    pub fn link(&self, i: usize) -> bool {
        self.bits & (1 << i) != 0
    }
    pub fn friction(&self, i: usize) -> bool {
        self.bits & (1 << (16 + i)) != 0
    }
    pub fn is_empty(&self) -> bool {
        self.bits == 0
    }
    fn dims(&self, n: usize) -> usize {
        (0..n).filter(|&i| self.link(i)).count() * LINK_PARAMS + (0..n).filter(|&i| self.friction(i)).count()
    }
    pub fn union(self, other: ActiveSet) -> ActiveSet {
        ActiveSet { bits: self.bits | other.bits }
    }
}

impl PseudoInertiaSet {
    /// The constraints x violates (not strictly satisfied).
    pub fn violated(&self, x: &DVector<f64>) -> ActiveSet {
        let mut bits = 0;
        for i in 0..self.n {
            if Cholesky::new(self.slack(x, i)).is_none() {
                bits |= 1 << i;
            }
            if !(x[LINK_PARAMS * self.n + i] > 0.0) {
                bits |= 1 << (16 + i);
            }
        }
        ActiveSet { bits }
    }

    /// The projection of `p` onto the set in the metric `gamma_inv` (= Gamma^-1),
    /// into `ws.x`: first on the constraints `p` violates only
    /// ([`Self::project_reduced`], a projection of a few links' ten parameters);
    /// when the lifted result violates another constraint, again with that one
    /// added; the full projection ([`Self::project`]) when the active set
    /// outgrows [`MAX_REDUCED`]. Either way the result is strictly inside the set
    /// and satisfies the guarantee of [`Self::project`] for every point of the
    /// set. Returns the Newton steps.
    pub fn project_active(
        &self,
        p: &DVector<f64>,
        gamma: &DMatrix<f64>,
        gamma_inv: &DMatrix<f64>,
        start: &DVector<f64>,
        ws: &mut Workspace,
    ) -> Result<u32, ProjectionFault> {
        let mut active = self.violated(p);
        let mut steps = 0;
        for _ in 0..4 {
            match self.project_reduced(active, p, gamma, start, ws) {
                Ok(s) => {
                    steps += s;
                    let more = self.violated(&ws.x);
                    if more.is_empty() {
                        return Ok(steps);
                    }
                    active = active.union(more);
                }
                Err(_) => break,
            }
        }
        Ok(steps + self.project(p, gamma_inv, start, ws)?)
    }

    /// The projection onto the constraints of `active` only, in the metric
    /// H = Gamma^-1, through the Schur complement: for x_B = u fixed, the
    /// minimum of `1/2 ||x - p||_H^2` over the other coordinates is
    /// `1/2 (u - p_B)^T (Gamma_BB)^-1 (u - p_B)`, reached at
    /// `x = p + Gamma_:B (Gamma_BB)^-1 (u - p_B)`. The barrier involves u only, so
    /// the barrier problem reduces the same way for every mu: the log-barrier
    /// Newton method and stopping rule of [`Self::project`] on the |B|-dimensional
    /// u give exactly its iterates, and its guarantee holds for every q that
    /// satisfies the constraints of `active` (a superset of the set, which holds
    /// the true parameters). The caller checks the lifted result against the
    /// other constraints. Fixed-size work: no allocation.
    pub fn project_reduced(
        &self,
        active: ActiveSet,
        p: &DVector<f64>,
        gamma: &DMatrix<f64>,
        start: &DVector<f64>,
        ws: &mut Workspace,
    ) -> Result<u32, ProjectionFault> {
        let d = active.dims(self.n);
        if d == 0 || d > MAX_REDUCED {
            return Err(ProjectionFault::InfeasibleStart);
        }
        // Fixed sizes padded with identity past d: a small one for the common case.
        if d <= SMALL_REDUCED {
            self.project_reduced_in::<SMALL_REDUCED>(active, p, gamma, start, ws)
        } else {
            self.project_reduced_in::<MAX_REDUCED>(active, p, gamma, start, ws)
        }
    }

    fn project_reduced_in<const R: usize>(
        &self,
        active: ActiveSet,
        p: &DVector<f64>,
        gamma: &DMatrix<f64>,
        start: &DVector<f64>,
        ws: &mut Workspace,
    ) -> Result<u32, ProjectionFault> {
        type V<const R: usize> = nalgebra::SVector<f64, R>;
        type M<const R: usize> = nalgebra::SMatrix<f64, R, R>;
        let n = self.n;
        let d = active.dims(n);
        // Selected coordinates: the links' ten, then the frictions.
        let mut idx = [0usize; R];
        
        let mut k = 0;
        for i in 0..n {
            if active.link(i) {
                for j in 0..LINK_PARAMS {
                    idx[k + j] = LINK_PARAMS * i + j;
                }
                k += LINK_PARAMS;
            }
        }
        let fric_from = k;
        for i in 0..n {
            if active.friction(i) {
                idx[k] = LINK_PARAMS * n + i;
                k += 1;
            }
        }
        let mut g_bb = M::<R>::identity();
        for a in 0..d {
            for b in 0..d {
                g_bb[(a, b)] = gamma[(idx[a], idx[b])];
            }
        }
        let g_chol = Cholesky::new(g_bb).ok_or(ProjectionFault::NotPositiveDefinite)?;
        let mut h = g_chol.inverse();
        for a in d..R {
            for b in 0..R {
                h[(a, b)] = if a == b { 1.0 } else { 0.0 };
                h[(b, a)] = if a == b { 1.0 } else { 0.0 };
            }
        }
        let h = (h + h.transpose()) * 0.5;
        let mut pb = V::<R>::zeros();
        let mut u = V::<R>::zeros();
        for a in 0..d {
            pb[a] = p[idx[a]];
            u[a] = start[idx[a]];
        }
        let link_block = |v: &V<R>, at: usize| LinkParams::from_column_slice(&v.as_slice()[at..at + LINK_PARAMS]);
        let feasible = |v: &V<R>| -> bool {
            let mut at = 0;
            while at < fric_from {
                if Cholesky::new(pseudo_inertia(&link_block(v, at)) - self.floor).is_none() {
                    return false;
                }
                at += LINK_PARAMS;
            }
            (fric_from..d).all(|a| v[a] > 0.0)
        };
        if !feasible(&u) {
            return Err(ProjectionFault::InfeasibleStart);
        }
        // The warm start on the verge of the boundary: 1e-6 of the way to the interior point.
        let thin = {
            let mut t = f64::INFINITY;
            let mut at = 0;
            while at < fric_from {
                let j = pseudo_inertia(&link_block(&u, at));
                t = t.min((j - self.floor).symmetric_eigenvalues().min() / j.trace().abs().max(1e-300));
                at += LINK_PARAMS;
            }
            for a in fric_from..d {
                t = t.min(u[a]);
            }
            t
        };
        if thin < 1e-9 {
            for a in 0..d {
                u[a] = (1.0 - 1e-6) * u[a] + 1e-6 * self.interior[idx[a]];
            }
        }
        let dist = |v: &V<R>| {
            let e = v - pb;
            0.5 * (h * e).dot(&e)
        };
        let barrier = |v: &V<R>, mu: f64, grad: &mut V<R>, hess: &mut M<R>| -> f64 {
            let mut val = 0.0;
            let mut at = 0;
            while at < fric_from {
                let Some(c) = Cholesky::new(pseudo_inertia(&link_block(v, at)) - self.floor) else { return f64::INFINITY };
                val -= 2.0 * (0..4).map(|q| c.l_dirty()[(q, q)].ln()).sum::<f64>();
                let l_inv = c.l().try_inverse().unwrap_or_else(Matrix4::zeros);
                let mut gk = [Matrix4::zeros(); LINK_PARAMS];
                for q in 0..LINK_PARAMS {
                    gk[q] = l_inv * self.basis[q] * l_inv.transpose();
                }
                for q in 0..LINK_PARAMS {
                    grad[at + q] -= mu * gk[q].trace();
                    for r in q..LINK_PARAMS {
                        let t = gk[q].dot(&gk[r]);
                        hess[(at + q, at + r)] += mu * t;
                        if r != q {
                            hess[(at + r, at + q)] += mu * t;
                        }
                    }
                }
                at += LINK_PARAMS;
            }
            for a in fric_from..d {
                val -= v[a].ln();
                grad[a] -= mu / v[a];
                hess[(a, a)] += mu / (v[a] * v[a]);
            }
            val
        };
        let nu = ((fric_from / LINK_PARAMS) * 4 + (d - fric_from)) as f64;
        let d0 = dist(&u);
        let mut steps = 0u32;
        if d0 > 0.0 {
            let mut mu = d0 / nu;
            let mu_final = mu * REL_GAP;
            'outer: loop {
                loop {
                    let mut grad = h * (u - pb);
                    let mut hess = h;
                    let b = barrier(&u, mu, &mut grad, &mut hess);
                    let chol = Cholesky::new(hess).ok_or(ProjectionFault::NotPositiveDefinite)?;
                    let dx = -chol.solve(&grad);
                    let decrement_sq = -grad.dot(&dx);
                    steps += 1;
                    if steps > MAX_NEWTON_STEPS {
                        return Err(ProjectionFault::NoConvergence);
                    }
                    if decrement_sq <= 1e-3 * mu || dx.amax() <= 1e-15 * u.amax() {
                        let un = u + dx;
                        if feasible(&un) {
                            u = un;
                        }
                        break;
                    }
                    let f0 = dist(&u) + mu * b;
                    let mut t = 1.0;
                    let t_min = 1.0 / (1.0 + (decrement_sq / mu).sqrt());
                    loop {
                        let un = u + dx * t;
                        if feasible(&un) {
                            let mut g2 = V::<R>::zeros();
                            let mut h2 = M::<R>::zeros();
                            let fn_ = dist(&un) + mu * barrier(&un, 1.0, &mut g2, &mut h2);
                            if fn_ <= f0 - 0.25 * t * decrement_sq || t <= t_min {
                                u = un;
                                break;
                            }
                        } else if t <= t_min {
                            return Err(ProjectionFault::NoConvergence);
                        }
                        t = (t * 0.5).max(t_min);
                    }
                }
                let moved_sq = 2.0 * dist(&u);
                if 2.0 * mu * nu <= 0.5 * moved_sq || mu <= mu_final {
                    break 'outer;
                }
                mu /= MU_FACTOR;
            }
        }
        // Lift: x = p + Gamma_:B y, y = (Gamma_BB)^-1 (u - p_B).
        let y = h * (u - pb);
        ws.x.copy_from(p);
        for a in 0..d {
            ws.x.axpy(y[a], &gamma.column(idx[a]), 1.0);
        }
        // The selected coordinates are u exactly (round-off of the lift aside).
        for a in 0..d {
            ws.x[idx[a]] = u[a];
        }
        Ok(steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A symmetric positive definite metric with couplings between the links.
    fn metric(p: usize) -> DMatrix<f64> {
        let a = DMatrix::from_fn(p, p, |i, j| (((i * 7 + j * 3) % 11) as f64 / 11.0 - 0.5) * 0.3);
        &a * a.transpose() + DMatrix::identity(p, p) * 0.5
    }

    /// The guarantee of `project` for points q of the set:
    /// ||x - q||_H^2 <= ||p - q||_H^2 - 1/2 ||p - x||_H^2.
    fn assert_guarantee(h: &DMatrix<f64>, p: &DVector<f64>, x: &DVector<f64>, q: &DVector<f64>) {
        let n2 = |v: DVector<f64>| (h * &v).dot(&v);
        let lhs = n2(x - q);
        let rhs = n2(p - q) - 0.5 * n2(p - x);
        assert!(lhs <= rhs * (1.0 + 1e-9) + 1e-15, "||x - q||^2 = {lhs} > {rhs}");
    }

    fn points_of_the_set(set: &PseudoInertiaSet) -> Vec<DVector<f64>> {
        let c = set.interior_point();
        let mut out = vec![c.clone() * 2.0, c.clone() * 1.1];
        // A link at its floor: a point mass 0.2 m out along x plus the margin.
        let mut q = c.clone();
        let r = nalgebra::Vector4::new(0.2, 0.0, 0.0, 1.0);
        let j = r * r.transpose() * 0.8 + set.floor;
        q.rows_mut(0, LINK_PARAMS).copy_from(&rtarm_model::chain::link_params_of_pseudo_inertia(&j));
        out.push(q);
        out
    }

    #[test]
    fn reduced_projection_is_feasible_and_keeps_the_guarantee() {
        let set = PseudoInertiaSet::new(3, 1e-4, 1e-3);
        let p_dim = set.params();
        let gamma = metric(p_dim);
        let h = gamma.clone().try_inverse().unwrap();
        let start = set.interior_point();
        // Link 3 given a negative mass and a first moment its mass cannot carry.
        let mut target = start.clone();
        target[20] = -0.2;
        target[21] = 0.3;
        let active = set.violated(&target);
        assert!(active.link(2) && !active.link(0) && !active.link(1));
        let mut ws = Workspace::new(p_dim);
        set.project_active(&target, &gamma, &h, &start, &mut ws).unwrap();
        let x = ws.x.clone();
        assert!(set.contains_strictly(&x));
        for q in points_of_the_set(&set) {
            assert!(set.contains(&q));
            assert_guarantee(&h, &target, &x, &q);
        }
        // The full projection meets the same guarantee (a different point of the
        // central path: its barrier has more terms).
        set.project(&target, &h, &start, &mut ws).unwrap();
        for q in points_of_the_set(&set) {
            assert_guarantee(&h, &target, &ws.x, &q);
        }
    }

    #[test]
    fn a_friction_below_zero_is_projected_on_its_own() {
        let set = PseudoInertiaSet::new(2, 1e-4, 1e-3);
        let p_dim = set.params();
        let gamma = metric(p_dim);
        let h = gamma.clone().try_inverse().unwrap();
        let start = set.interior_point();
        let mut target = start.clone();
        target[21] = -0.5;
        let active = set.violated(&target);
        assert!(active.friction(1) && !active.friction(0) && !active.link(0) && !active.link(1));
        let mut ws = Workspace::new(p_dim);
        let steps = set.project_active(&target, &gamma, &h, &start, &mut ws).unwrap();
        assert!(steps > 0);
        assert!(set.contains_strictly(&ws.x));
        for q in points_of_the_set(&set) {
            assert_guarantee(&h, &target, &ws.x, &q);
        }
    }

    #[test]
    fn a_start_outside_the_constraints_is_refused() {
        let set = PseudoInertiaSet::new(2, 1e-4, 1e-3);
        let gamma = metric(set.params());
        let mut bad = set.interior_point();
        bad[0] = -1.0;
        let active = set.violated(&bad);
        let mut ws = Workspace::new(set.params());
        assert_eq!(set.project_reduced(active, &bad, &gamma, &bad, &mut ws), Err(ProjectionFault::InfeasibleStart));
    }
}
