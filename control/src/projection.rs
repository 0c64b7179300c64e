//! The projection of Remark 4: keep the link-data estimate psi_hat physically
//! consistent, so that M(theta, L psi_hat) stays positive definite at every
//! theta, by projecting each least-squares step onto the consistent set in the
//! metric Gamma^-1 of the least-squares Lyapunov function (Appendix C).
//! See docs/controller.md for the design and why the metric matters.
//!
//! The consistent set C (controller-notes 6):
//!
//! ```text
//! J1 - I_min >= 0
//! m_i - m_min >= 0, m_i (J_i - I_min) - h_i^2 >= 0               (i = 2, 3)
//! f_i >= 0                                                       (i = 1, 2, 3)
//! ```
//!
//! i.e. every link has a mass of at least m_min, a rotational inertia about its
//! centre of mass J_i - h_i^2/m_i >= I_min, and passive friction. (m_min > 0
//! keeps the cones away from their apex, where the boundary is not smooth.) On C,
//! M(theta, L psi) >= I_min [[3,2,1],[2,2,1],[1,1,1]] > 0 for every theta.
//! C is convex (a product of half-spaces and rotated second-order cones), so the
//! projection in any fixed metric is unique and non-expansive in that metric.
//!
//! The solver is a log-barrier Newton method on
//! `1/2 (x - p)^T H (x - p) - mu sum log(slack)`, warm-started at the previous
//! (strictly feasible) estimate, with mu driven down geometrically. Newton's
//! method on a self-concordant barrier is affine-invariant, so the very uneven
//! scaling of H = Gamma^-1 (its eigenvalues spread over many decades as
//! information accumulates) does not slow it down. Fixed-size, allocation-free.

use rtarm_model::params::idx;
use rtarm_model::{MatQ, VecQ};

/// Barrier parameter of C: one per half-space (J1, m2, m3, f1..f3), two per rotated cone.
const NU: f64 = 6.0 + 2.0 * 2.0;
/// mu is divided by this factor after each centring.
const MU_FACTOR: f64 = 16.0;
/// Stop at the latest when nu * mu has fallen below this fraction of the initial distance.
const REL_GAP: f64 = 1e-12;
/// Hard cap on Newton steps (a fault if exceeded).
pub const MAX_NEWTON_STEPS: u32 = 400;

/// The consistent set C.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConsistentSet {
    /// I_min: lower bound on each link's rotational inertia about its centre of mass.
    pub inertia_floor_kgm2: f64,
    /// m_min: lower bound on the masses of links 2 and 3.
    pub mass_floor_kg: f64,
}

/// Why a projection could not be computed (never expected; a fault if seen).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ProjectionFault {
    #[error("projection start point is not strictly inside the consistent set")]
    InfeasibleStart,
    #[error("projection Newton system is not positive definite")]
    NotPositiveDefinite,
    #[error("projection did not converge within {MAX_NEWTON_STEPS} Newton steps")]
    NoConvergence,
}

/// Result of one projection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projected {
    pub x: VecQ,
    pub newton_steps: u32,
}

impl ConsistentSet {
    /// All slacks strictly positive.
    pub fn contains_strictly(&self, x: &VecQ) -> bool {
        let imin = self.inertia_floor_kgm2;
        if !(x[idx::J1] - imin > 0.0) {
            return false;
        }
        for &f in &idx::FRICTION {
            if !(x[f] > 0.0) {
                return false;
            }
        }
        for &(m, h, j) in &idx::CONES {
            // m > m_min > 0, then u = J - I_min - h^2/m > 0 is m (J - I_min) - h^2 > 0.
            if !(x[m] - self.mass_floor_kg > 0.0 && x[j] - imin - x[h] * x[h] / x[m] > 0.0) {
                return false;
            }
        }
        true
    }

    /// Smallest rotational inertia about a centre of mass implied by x (J1 for
    /// link 1, J_i - h_i^2/m_i for links 2, 3); `I_min` bounds it from below on C.
    pub fn min_link_inertia(&self, x: &VecQ) -> f64 {
        let mut v = x[idx::J1];
        for &(m, h, j) in &idx::CONES {
            v = v.min(if x[m] > 0.0 { x[j] - x[h] * x[h] / x[m] } else { f64::NEG_INFINITY });
        }
        v
    }

    /// Barrier value, gradient and Hessian at a strictly feasible x.
    ///
    /// The cone term -log(m (J - I_min) - h^2) is evaluated as -log m - log u with
    /// u = J - I_min - h^2/m, whose Hessian is a sum of three positive semidefinite
    /// rank-one terms, e_m e_m^T/m^2 + grad u grad u^T/u^2 + 2/(m u) w w^T with
    /// w = (-h/m, 0, 1) on (m, J, h); so the Newton matrix stays numerically positive
    /// definite even when a slack is tiny.
    fn barrier(&self, x: &VecQ) -> (f64, VecQ, MatQ) {
        let imin = self.inertia_floor_kgm2;
        let mut val = 0.0;
        let mut grad = VecQ::zeros();
        let mut hess = MatQ::zeros();
        let lin = |val: &mut f64, grad: &mut VecQ, hess: &mut MatQ, i: usize, s: f64| {
            *val -= s.ln();
            grad[i] -= 1.0 / s;
            hess[(i, i)] += 1.0 / (s * s);
        };
        lin(&mut val, &mut grad, &mut hess, idx::J1, x[idx::J1] - imin);
        for &f in &idx::FRICTION {
            lin(&mut val, &mut grad, &mut hess, f, x[f]);
        }
        for &(m, h, j) in &idx::CONES {
            lin(&mut val, &mut grad, &mut hess, m, x[m] - self.mass_floor_kg);
            let (a, c) = (x[m], x[h]);
            let u = x[j] - imin - c * c / a;
            val -= a.ln() + u.ln();
            // Coordinates (m, J, h).
            let ids = [m, j, h];
            let du = [c * c / (a * a), 1.0, -2.0 * c / a];
            let w = [-c / a, 0.0, 1.0];
            grad[m] -= 1.0 / a;
            hess[(m, m)] += 1.0 / (a * a);
            for r in 0..3 {
                grad[ids[r]] -= du[r] / u;
                for q in 0..3 {
                    hess[(ids[r], ids[q])] += du[r] * du[q] / (u * u) + 2.0 / (a * u) * w[r] * w[q];
                }
            }
        }
        (val, grad, hess)
    }

    /// argmin over C of (x - p)^T H (x - p), to a relative accuracy of about 1e-12 in
    /// that objective, starting from a strictly feasible `start`. The result is strictly
    /// feasible. H must be symmetric positive definite.
    pub fn project(&self, p: &VecQ, h: &MatQ, start: &VecQ) -> Result<Projected, ProjectionFault> {
        if !self.contains_strictly(start) {
            return Err(ProjectionFault::InfeasibleStart);
        }
        let dist = |x: &VecQ| {
            let d = x - p;
            0.5 * (h * d).dot(&d)
        };
        let d0 = dist(start);
        // A start that already is (numerically) the target.
        if !(d0 > 0.0) {
            return Ok(Projected { x: *start, newton_steps: 0 });
        }
        let mut x = *start;
        let mut mu = d0 / NU;
        let mu_final = mu * REL_GAP;
        let mut steps = 0u32;
        loop {
            // Centring: Newton's method on F_mu = dist + mu * barrier.
            loop {
                let (b, gb, hb) = self.barrier(&x);
                let grad = h * (x - p) + gb * mu;
                let hess = h + hb * mu;
                let chol = hess.cholesky().ok_or(ProjectionFault::NotPositiveDefinite)?;
                let dx = -chol.solve(&grad);
                let decrement_sq = -grad.dot(&dx);
                steps += 1;
                if steps > MAX_NEWTON_STEPS {
                    return Err(ProjectionFault::NoConvergence);
                }
                // Centred for this mu, or the step is below the resolution of x.
                let resolution = 1e-15 * x.amax();
                if decrement_sq <= 1e-3 * mu || dx.amax() <= resolution {
                    // Close enough to the central point for this mu: accept the
                    // full Newton step if it keeps strict feasibility, then move on.
                    let xn = x + dx;
                    if self.contains_strictly(&xn) {
                        x = xn;
                    }
                    break;
                }
                // Damped step (self-concordant): 1/(1 + lambda) is always feasible;
                // then backtrack on F_mu from the full step for speed.
                let f0 = dist(&x) + mu * b;
                let mut t = 1.0;
                let t_min = 1.0 / (1.0 + (decrement_sq / mu).sqrt());
                loop {
                    let xn = x + dx * t;
                    if self.contains_strictly(&xn) {
                        let fn_ = dist(&xn) + mu * self.barrier_value(&xn);
                        if fn_ <= f0 - 0.25 * t * decrement_sq || t <= t_min {
                            x = xn;
                            break;
                        }
                    } else if t <= t_min {
                        // Cannot happen for a self-concordant barrier in exact arithmetic.
                        return Err(ProjectionFault::NoConvergence);
                    }
                    t = (t * 0.5).max(t_min);
                }
            }
            // Stop when the barrier's pull is provably smaller than the distance moved:
            // for a mu-centred x and any q in C, <grad B(x), q - x> <= nu gives
            // ||x - q||_H^2 <= ||p - q||_H^2 - ||p - x||_H^2 + 2 mu nu, so with
            // 2 mu nu <= ||p - x||_H^2 / 2 the result is closer than p to every
            // point of C, the true parameters included (non-expansive, Appendix C).
            let moved_sq = 2.0 * dist(&x);
            if 2.0 * mu * NU <= 0.5 * moved_sq || mu <= mu_final {
                return Ok(Projected { x, newton_steps: steps });
            }
            mu /= MU_FACTOR;
        }
    }

    fn barrier_value(&self, x: &VecQ) -> f64 {
        let imin = self.inertia_floor_kgm2;
        let mut val = -(x[idx::J1] - imin).ln();
        for &f in &idx::FRICTION {
            val -= x[f].ln();
        }
        for &(m, h, j) in &idx::CONES {
            val -= (x[m] - self.mass_floor_kg).ln() + (x[m] * (x[j] - imin) - x[h] * x[h]).ln();
        }
        val
    }

    /// A strictly feasible point well inside C, to start the very first projection.
    pub fn interior_point(&self) -> VecQ {
        let imin = self.inertia_floor_kgm2;
        let mut x = VecQ::zeros();
        x[idx::J1] = 2.0 * imin;
        for &(m, _, j) in &idx::CONES {
            x[m] = 2.0 * self.mass_floor_kg + 1.0;
            x[j] = 2.0 * imin;
        }
        for &f in &idx::FRICTION {
            x[f] = 1.0;
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set() -> ConsistentSet {
        ConsistentSet { inertia_floor_kgm2: 1e-3, mass_floor_kg: 1e-2 }
    }

    #[test]
    fn projection_of_interior_point_is_itself() {
        let c = set();
        let mut p = c.interior_point();
        p[idx::M2] = 2.0;
        p[idx::H2] = 0.1;
        p[idx::J2] = 0.5;
        let h = MatQ::identity();
        let r = c.project(&p, &h, &c.interior_point()).unwrap();
        assert!((r.x - p).norm() < 1e-6, "moved by {}", (r.x - p).norm());
    }

    /// The solver's guarantee (see `project`): for every q in C,
    /// ||x - q||_H^2 <= ||p - q||_H^2 - 1/2 ||p - x||_H^2.
    fn assert_guarantee(h: &MatQ, p: &VecQ, x: &VecQ, q: &VecQ) {
        let n2 = |v: VecQ| (h * v).dot(&v);
        let lhs = n2(x - q);
        let rhs = n2(p - q) - 0.5 * n2(p - x);
        assert!(lhs <= rhs * (1.0 + 1e-9) + 1e-15, "||x - q||^2 = {lhs} > {rhs}");
    }

    #[test]
    fn projection_onto_half_space_in_diagonal_metric() {
        // Only the friction bound violated, diagonal metric: the exact projection x* sets f2 = 0
        // and leaves all else alone. The barrier solution is strictly feasible, moved towards
        // x*, and satisfies the non-expansive guarantee for x* and for an interior point.
        let c = set();
        let mut p = c.interior_point();
        p[idx::F2] = -3.0;
        let mut h = MatQ::identity();
        h[(idx::F2, idx::F2)] = 100.0;
        let r = c.project(&p, &h, &c.interior_point()).unwrap();
        assert!(c.contains_strictly(&r.x));
        let mut exact = p;
        exact[idx::F2] = 0.0;
        assert!(r.x[idx::F2] > 0.0 && r.x[idx::F2] < 0.1, "f2 = {}", r.x[idx::F2]);
        assert_guarantee(&h, &p, &r.x, &exact);
        assert_guarantee(&h, &p, &r.x, &(c.interior_point() * 2.0));
    }

    #[test]
    fn projection_onto_cone_is_nonexpansive_towards_boundary_points() {
        // (m, h, J) = (1, 1, I_min) is outside (1 * 0 < 1^2). The result is strictly feasible,
        // near the cone's boundary, and satisfies the guarantee for points on the boundary of
        // the cone and deep inside it.
        let c = set();
        let mut p = c.interior_point();
        p[idx::M3] = 1.0;
        p[idx::H3] = 1.0;
        p[idx::J3] = 1e-3;
        let h = MatQ::identity();
        let start = c.interior_point();
        let r = c.project(&p, &h, &start).unwrap();
        assert!(c.contains_strictly(&r.x));
        let g = |x: &VecQ| x[idx::M3] * (x[idx::J3] - 1e-3) - x[idx::H3] * x[idx::H3];
        assert!(g(&r.x) < 0.1, "g = {}", g(&r.x));
        for (m, hh) in [(0.8, 0.8), (1.0, 0.9), (0.6, 0.7), (2.0, 1.0)] {
            let mut q = p;
            q[idx::M3] = m;
            q[idx::H3] = hh;
            q[idx::J3] = 1e-3 + hh * hh / m; // on the boundary
            assert_guarantee(&h, &p, &r.x, &q);
        }
        assert_guarantee(&h, &p, &r.x, &(start * 3.0));
    }

    #[test]
    fn projection_is_nonexpansive_in_its_metric() {
        // For any q in C: ||proj(p) - q||_H <= ||p - q||_H.
        let c = set();
        let mut h = MatQ::identity();
        for i in 0..10 {
            for j in 0..10 {
                h[(i, j)] += 0.3 * ((i * 7 + j * 3) % 5) as f64 / 5.0 * if i == j { 3.0 } else { 0.1 };
            }
        }
        let h = (h + h.transpose()) * 0.5 + MatQ::identity() * 2.0;
        let mut p = VecQ::zeros();
        for i in 0..10 {
            p[i] = ((i as f64) * 1.7).sin() * 2.0;
        }
        let r = c.project(&p, &h, &c.interior_point()).unwrap();
        let q = c.interior_point() * 3.0;
        let norm = |v: VecQ| (h * v).dot(&v).sqrt();
        assert!(norm(r.x - q) <= norm(p - q) + 1e-9);
        assert!(c.contains_strictly(&r.x));
    }
}
