//! The joint-limit sub-task of Section 7: beta (Eq. 66), y_a (Eq. 56),
//! J_s = dy_a/dtheta (Eq. 58), and the Hessian of y_a that gdot needs.

use crate::{check, MatN, ModelError, VecN, N};
use serde::{Deserialize, Serialize};

/// Joint limits theta_min < theta_max, both positive (Eq. 66 divides by theta_min).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct JointLimits {
    #[serde(deserialize_with = "crate::exact::array")]
    pub min_rad: [f64; N],
    #[serde(deserialize_with = "crate::exact::array")]
    pub max_rad: [f64; N],
}

impl JointLimits {
    /// Section 7: theta_min = [0.5, 0.5, 0.1], theta_max = [2.0, 2.0, 6.0] rad.
    pub const PAPER: JointLimits = JointLimits { min_rad: [0.5, 0.5, 0.1], max_rad: [2.0, 2.0, 6.0] };

    pub fn validate(&self) -> Result<(), ModelError> {
        const MIN: [&str; N] = ["min-rad[0]", "min-rad[1]", "min-rad[2]"];
        const MAX: [&str; N] = ["max-rad[0]", "max-rad[1]", "max-rad[2]"];
        for i in 0..N {
            let (lo, hi) = (self.min_rad[i], self.max_rad[i]);
            check(MIN[i], lo, lo > 0.0, "must be > 0 (Eq. 66 divides by theta_min)")?;
            check(MAX[i], hi, hi > lo, "must exceed the joint's min-rad")?;
            check(MAX[i], hi, hi < 100.0, "must be below 100 rad")?;
        }
        Ok(())
    }

    /// Signed distance of joint i to its nearest limit (negative when outside).
    pub fn margin(&self, i: usize, theta_i: f64) -> f64 {
        (theta_i - self.min_rad[i]).min(self.max_rad[i] - theta_i)
    }

    /// Smallest signed margin over all joints.
    pub fn min_margin(&self, theta: &VecN) -> f64 {
        (0..N).map(|i| self.margin(i, theta[i])).fold(f64::INFINITY, f64::min)
    }

    /// beta(theta), Eq. (66).
    pub fn beta(&self, theta: &VecN) -> f64 {
        (0..N).map(|i| self.factor(i, theta[i]).0).product()
    }

    /// (b_i, b_i', b_i'') of the factor b_i = (1 - theta_i/max_i)(theta_i/min_i - 1).
    #[inline]
    fn factor(&self, i: usize, t: f64) -> (f64, f64, f64) {
        let (lo, hi) = (self.min_rad[i], self.max_rad[i]);
        let a = 1.0 - t / hi;
        let b = t / lo - 1.0;
        (a * b, a / lo - b / hi, -2.0 / (lo * hi))
    }

    /// beta, grad beta and the Hessian of beta.
    pub fn beta_derivatives(&self, theta: &VecN) -> (f64, VecN, MatN) {
        let mut b = [0.0; N];
        let mut db = [0.0; N];
        let mut ddb = [0.0; N];
        for i in 0..N {
            (b[i], db[i], ddb[i]) = self.factor(i, theta[i]);
        }
        // Products over all factors except one or two; no division, so zeros are safe.
        let prod_except = |skip: &[usize]| -> f64 {
            (0..N).filter(|k| !skip.contains(k)).map(|k| b[k]).product()
        };
        let beta = prod_except(&[]);
        let mut grad = VecN::zeros();
        let mut hess = MatN::zeros();
        for i in 0..N {
            grad[i] = db[i] * prod_except(&[i]);
            hess[(i, i)] = ddb[i] * prod_except(&[i]);
            for j in (i + 1)..N {
                let h = db[i] * db[j] * prod_except(&[i, j]);
                hess[(i, j)] = h;
                hess[(j, i)] = h;
            }
        }
        (beta, grad, hess)
    }

    /// The sub-task signals at theta for the gain k_y.
    pub fn subtask(&self, theta: &VecN, k_y: f64) -> SubTask {
        let (beta, grad_beta, hess_beta) = self.beta_derivatives(theta);
        // Eq. (56).
        let y_a = (-k_y * beta).exp();
        // Eq. (58): J_s = dy_a/dtheta = -k_y y_a grad beta (stored as a column).
        let j_s = grad_beta * (-k_y * y_a);
        // d^2 y_a / dtheta^2 = k_y^2 y_a grad beta grad beta^T - k_y y_a hess beta.
        let hess_y_a = (grad_beta * grad_beta.transpose()) * (k_y * k_y * y_a) - hess_beta * (k_y * y_a);
        SubTask { beta, grad_beta, y_a, j_s, hess_y_a }
    }
}

/// Sub-task signals at one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubTask {
    pub beta: f64,
    pub grad_beta: VecN,
    /// y_a = exp(-k_y beta), Eq. (56).
    pub y_a: f64,
    /// J_s^T (Eq. 58), as a column vector.
    pub j_s: VecN,
    /// Hessian of y_a; d/dt J_s^T = hess_y_a theta_dot.
    pub hess_y_a: MatN,
}
