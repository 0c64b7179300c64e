//! The joint-limit sub-task for n joints with limits of any sign
//! (controller-notes 10): beta = prod_i b_i(theta_i), y_a = exp(-k_y beta)
//! (Eq. 56), J_s^T = dy_a/dtheta (Eq. 58) and the Hessian of y_a that gdot
//! needs (Eq. 60). With `LimitScale::Paper` each factor is Eq. (66)'s.

use super::config::LimitScale;
use rtarm_model::chain::{JMat, JVec, MAX_JOINTS};

/// Joint limits and the scale of each factor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub n: usize,
    pub lower: JVec,
    pub upper: JVec,
    /// s_i: b_i = (upper_i - theta)(theta - lower_i) / s_i.
    pub scale: JVec,
}

/// Sub-task signals at one configuration (zero past n).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubTaskN {
    pub beta: f64,
    pub y_a: f64,
    /// J_s^T (Eq. 58), a column.
    pub j_s: JVec,
    /// Hessian of y_a: d/dt J_s^T = hess_y_a theta_dot.
    pub hess_y_a: JMat,
}

impl Limits {
    pub fn new(n: usize, lower: &[f64], upper: &[f64], kind: LimitScale) -> Self {
        let (mut lo, mut hi, mut s) = (JVec::zeros(), JVec::zeros(), JVec::zeros());
        for i in 0..n {
            lo[i] = lower[i];
            hi[i] = upper[i];
            s[i] = match kind {
                // (1 - t/hi)(t/lo - 1) = (hi - t)(t - lo)/(hi lo), Eq. (66).
                LimitScale::Paper => hi[i] * lo[i],
                LimitScale::HalfRange => 0.25 * (hi[i] - lo[i]) * (hi[i] - lo[i]),
            };
        }
        Limits { n, lower: lo, upper: hi, scale: s }
    }

    /// Signed distance of joint i to its nearest limit.
    pub fn margin(&self, i: usize, t: f64) -> f64 {
        (t - self.lower[i]).min(self.upper[i] - t)
    }

    pub fn min_margin(&self, theta: &JVec) -> f64 {
        (0..self.n).map(|i| self.margin(i, theta[i])).fold(f64::INFINITY, f64::min)
    }

    /// (b, b', b'') of factor i.
    fn factor(&self, i: usize, t: f64) -> (f64, f64, f64) {
        let (lo, hi, s) = (self.lower[i], self.upper[i], self.scale[i]);
        ((hi - t) * (t - lo) / s, (hi + lo - 2.0 * t) / s, -2.0 / s)
    }

    /// beta, grad beta and its Hessian. Products over all factors but one or
    /// two, without division, so a zero factor is safe.
    pub fn beta_derivatives(&self, theta: &JVec) -> (f64, JVec, JMat) {
        let n = self.n;
        let mut b = [0.0; MAX_JOINTS];
        let mut db = [0.0; MAX_JOINTS];
        let mut ddb = [0.0; MAX_JOINTS];
        for i in 0..n {
            (b[i], db[i], ddb[i]) = self.factor(i, theta[i]);
        }
        let prod_except = |i: usize, j: usize| -> f64 { (0..n).filter(|&k| k != i && k != j).map(|k| b[k]).product() };
        let beta: f64 = b[..n].iter().product();
        let mut grad = JVec::zeros();
        let mut hess = JMat::zeros();
        for i in 0..n {
            let pi = prod_except(i, i);
            grad[i] = db[i] * pi;
            hess[(i, i)] = ddb[i] * pi;
            for j in (i + 1)..n {
                let h = db[i] * db[j] * prod_except(i, j);
                hess[(i, j)] = h;
                hess[(j, i)] = h;
            }
        }
        (beta, grad, hess)
    }

    /// The sub-task signals for the gain k_y (Eqs. 56, 58).
    pub fn subtask(&self, theta: &JVec, k_y: f64) -> SubTaskN {
        let (beta, gb, hb) = self.beta_derivatives(theta);
        let y_a = (-k_y * beta).exp();
        let j_s = gb * (-k_y * y_a);
        let hess_y_a = (gb * gb.transpose()) * (k_y * k_y * y_a) - hb * (k_y * y_a);
        SubTaskN { beta, y_a, j_s, hess_y_a }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtarm_model::{JointLimits, VecN};

    #[test]
    fn paper_scale_is_eq_66_exactly() {
        let p = JointLimits::PAPER;
        let l = Limits::new(3, &p.min_rad, &p.max_rad, LimitScale::Paper);
        for th in [[0.5, 0.5, 3.3], [1.0, 1.7, 0.4], [2.3, 0.2, 5.0]] {
            let (b0, g0, h0) = p.beta_derivatives(&VecN::from(th));
            let mut t = JVec::zeros();
            t.fixed_rows_mut::<3>(0).copy_from(&VecN::from(th));
            let (b, g, h) = l.beta_derivatives(&t);
            assert!((b - b0).abs() <= 1e-13 * b0.abs().max(1.0), "{b} vs {b0}");
            for i in 0..3 {
                assert!((g[i] - g0[i]).abs() <= 1e-12 * g0.amax().max(1.0));
                for j in 0..3 {
                    assert!((h[(i, j)] - h0[(i, j)]).abs() <= 1e-12 * h0.amax().max(1.0));
                }
            }
        }
    }

    #[test]
    fn half_range_factors_are_one_at_mid_range_and_gradients_match_differences() {
        let lo = [-2.9, -1.76, -2.9, -3.07, -2.9, -0.0175, -2.9];
        let hi = [2.9, 1.76, 2.9, -0.07, 2.9, 3.75, 2.9];
        let l = Limits::new(7, &lo, &hi, LimitScale::HalfRange);
        let mut mid = JVec::zeros();
        for i in 0..7 {
            mid[i] = 0.5 * (lo[i] + hi[i]);
        }
        assert!((l.beta_derivatives(&mid).0 - 1.0).abs() < 1e-15);
        let mut q = mid;
        for i in 0..7 {
            q[i] += 0.3 * (i as f64 - 3.0) / 3.0;
        }
        let (_, g, h) = l.beta_derivatives(&q);
        let eps = 1e-6;
        for k in 0..7 {
            let mut dq = JVec::zeros();
            dq[k] = eps;
            let (bp, gp, _) = l.beta_derivatives(&(q + dq));
            let (bm, gm, _) = l.beta_derivatives(&(q - dq));
            assert!(((bp - bm) / (2.0 * eps) - g[k]).abs() < 1e-8);
            for i in 0..7 {
                assert!(((gp[i] - gm[i]) / (2.0 * eps) - h[(i, k)]).abs() < 1e-7);
            }
        }
    }
}
