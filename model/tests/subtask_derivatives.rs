//! The hand-derived derivatives of the joint-limit sub-task (`model/src/subtask.rs`)
//! against central finite differences, over random configurations strictly inside
//! random joint limits and the paper's (Section 7):
//! * grad beta and the Hessian of beta (Eq. 66) against differences of beta and of grad beta;
//! * J_s = dy_a/dtheta (Eq. 58) against differences of y_a = exp(-k_y beta) (Eq. 56);
//! * `hess_y_a` (what d/dt J_s^T = hess_y_a theta_dot uses) against differences of J_s;
//! * both Hessians are symmetric, exactly.
//!
//! Step and tolerance: the central difference (f(x + h e_j) - f(x - h e_j)) / (2 h)
//! has truncation error h^2/6 |f'''| and round-off about eps |f| / h; errors are
//! compared relative to the scale max(max |analytic|, max |f|) (the |f| term keeps the
//! comparison meaningful where the derivative itself is near zero, e.g. at the centre
//! of every joint's range), with h = 1e-5 rad.
//! * beta is a quadratic in each theta_j, and grad beta linear in it: their central
//!   differences are exact up to round-off, ~1e-11 of the scale.
//! * y_a = exp(-k_y beta) along theta_j is exp(-s t) with s = k_y |d beta/d theta_j|, so
//!   the relative truncation error is (s h)^2 / 6, for J_s and for the Hessian alike.
//!   With k_y max(beta) = c <= 10 (see `case`), s <= c max(b_j') / max(b_j) =
//!   4 c / (theta_max - theta_min) <= 80 for ranges of at least 0.5 rad: (80 h)^2 / 6 = 1.1e-7.
//!
//! The tolerance is 1e-6 of the scale: ten times that bound (worst measured over 1e5
//! samples: 1.1e-10 for beta, 9.7e-8 for y_a), and far below a wrong term, which is of
//! the order of the scale itself. A much larger k_y |grad beta| would need a smaller
//! step, not a looser tolerance.

use proptest::prelude::*;
use rtarm_model::{JointLimits, MatN, VecN, N};

/// Finite-difference step in theta (rad).
const H_RAD: f64 = 1e-5;
/// Largest difference allowed, relative to max(max |analytic|, max |differenced function|).
const TOL_REL: f64 = 1e-6;

fn config() -> ProptestConfig {
    // No failure persistence: a failing case is printed, nothing is written to the tree.
    ProptestConfig { cases: 4096, failure_persistence: None, ..ProptestConfig::default() }
}

/// Valid limits (`JointLimits::validate`): theta_min in [0.05, 2], theta_max 0.5..6 above it.
fn random_limits() -> impl Strategy<Value = JointLimits> {
    proptest::array::uniform3((0.05f64..2.0, 0.5f64..6.0)).prop_map(|j| {
        let l = JointLimits { min_rad: j.map(|(lo, _)| lo), max_rad: j.map(|(lo, w)| lo + w) };
        l.validate().expect("the strategy makes valid limits");
        l
    })
}

/// The maximum of beta over the limits' box, at its centre: each factor
/// (1 - t/max)(t/min - 1) peaks at t = (min + max)/2 with (max - min)^2 / (4 min max).
fn beta_max(l: &JointLimits) -> f64 {
    (0..N).map(|i| (l.max_rad[i] - l.min_rad[i]).powi(2) / (4.0 * l.min_rad[i] * l.max_rad[i])).product()
}

/// (limits, theta strictly inside them, k_y): the paper's limits and gain, or random
/// limits with k_y such that k_y max(beta) lies in [0.1, 10], as the paper's does (4.6):
/// a gain that makes y_a = exp(-k_y beta) vary over the workspace, neither constant 1
/// nor underflowing to 0.
fn case() -> impl Strategy<Value = (JointLimits, VecN, f64)> {
    let random = (random_limits(), 0.1f64..10.0).prop_map(|(l, c)| (l, c / beta_max(&l)));
    let limits_and_gain = prop_oneof![Just((JointLimits::PAPER, 1.0)), random];
    (limits_and_gain, proptest::array::uniform3(0.001f64..0.999)).prop_map(|((l, k_y), u)| {
        let theta = VecN::from_fn(|i, _| l.min_rad[i] + u[i] * (l.max_rad[i] - l.min_rad[i]));
        assert!(l.min_margin(&theta) > 0.0);
        (l, theta, k_y)
    })
}

fn unit(j: usize) -> VecN {
    VecN::from_fn(|i, _| if i == j { 1.0 } else { 0.0 })
}

/// Central differences of a scalar function: the gradient.
fn fd_gradient(f: impl Fn(&VecN) -> f64, theta: &VecN) -> VecN {
    VecN::from_fn(|j, _| (f(&(theta + unit(j) * H_RAD)) - f(&(theta - unit(j) * H_RAD))) / (2.0 * H_RAD))
}

/// Central differences of a vector function: the Jacobian, entry (i, j) = d g_i / d theta_j.
fn fd_jacobian(g: impl Fn(&VecN) -> VecN, theta: &VecN) -> MatN {
    let mut jac = MatN::zeros();
    for j in 0..N {
        let col = (g(&(theta + unit(j) * H_RAD)) - g(&(theta - unit(j) * H_RAD))) / (2.0 * H_RAD);
        jac.set_column(j, &col);
    }
    jac
}

fn max_abs<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> f64 {
    m.iter().fold(0.0, |a, x| a.max(x.abs()))
}

/// max |fd - analytic| / max(max |analytic|, `f_scale`), `f_scale` the size of the differenced function.
fn rel_error<const R: usize, const C: usize>(
    fd: &nalgebra::SMatrix<f64, R, C>,
    analytic: &nalgebra::SMatrix<f64, R, C>,
    f_scale: f64,
) -> f64 {
    let scale = max_abs(analytic).max(f_scale);
    assert!(scale > 0.0 && scale.is_finite(), "scale {scale}");
    max_abs(&(fd - analytic)) / scale
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn grad_beta_and_hessian_of_beta_match_central_differences((limits, theta, _k_y) in case()) {
        let (beta, grad, hess) = limits.beta_derivatives(&theta);
        prop_assert_eq!(beta, limits.beta(&theta));
        let fd_grad = fd_gradient(|t| limits.beta(t), &theta);
        let e = rel_error(&fd_grad, &grad, beta.abs());
        prop_assert!(e <= TOL_REL, "grad beta: relative error {:e}\nanalytic {}\nfd {}", e, grad, fd_grad);
        let fd_hess = fd_jacobian(|t| limits.beta_derivatives(t).1, &theta);
        let e = rel_error(&fd_hess, &hess, max_abs(&grad));
        prop_assert!(e <= TOL_REL, "hessian of beta: relative error {:e}\nanalytic {}\nfd {}", e, hess, fd_hess);
        // Symmetric by construction (each off-diagonal entry computed once, written twice).
        prop_assert_eq!(hess, hess.transpose());
    }

    #[test]
    fn j_s_and_hess_y_a_match_central_differences((limits, theta, k_y) in case()) {
        let st = limits.subtask(&theta, k_y);
        // Eq. (56) and the stored beta.
        prop_assert_eq!(st.beta, limits.beta(&theta));
        prop_assert_eq!(st.y_a, (-k_y * st.beta).exp());
        let y_a = |t: &VecN| limits.subtask(t, k_y).y_a;
        let fd_j_s = fd_gradient(y_a, &theta);
        let e = rel_error(&fd_j_s, &st.j_s, st.y_a);
        prop_assert!(e <= TOL_REL, "J_s: relative error {:e}\nanalytic {}\nfd {}", e, st.j_s, fd_j_s);
        let fd_hess = fd_jacobian(|t| limits.subtask(t, k_y).j_s, &theta);
        let e = rel_error(&fd_hess, &st.hess_y_a, max_abs(&st.j_s));
        prop_assert!(e <= TOL_REL, "hess_y_a: relative error {:e}\nanalytic {}\nfd {}", e, st.hess_y_a, fd_hess);
        // k_y^2 y_a g g^T - k_y y_a H: both terms are exactly symmetric in floating point
        // (g_i g_j = g_j g_i, H symmetric), so the sum is too.
        prop_assert_eq!(st.hess_y_a, st.hess_y_a.transpose());
    }
}

