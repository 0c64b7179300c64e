//! The pseudo-inverse identities of Section 3 (Eqs. 6-16) for the paper arm
//! (`ArmGeometry::PAPER`), over random configurations theta in [-pi, pi]^3 and
//! velocities theta_dot in [-3, 3]^3 rad/s, and the time derivatives the
//! controller uses (Jdot, d/dt J+, J_phi of Eq. 14) against finite differences
//! along the path theta(t) = theta + t theta_dot.
//!
//! Configurations near a kinematic singularity are rejected: `kinematics`
//! returns `None`, or det(J J^T) = `manipulability_sq` < 1e-3 (Remark 2). About
//! 1 % of the samples are rejected; above that threshold |J+| stays below ~40.
//!
//! Tolerances (all measured on 2e5 random samples before being set):
//! * identities without J_phi (Eqs. 6-12): 1e-10 absolute on the largest entry of
//!   the residual (worst measured 6.7e-12, for J+ J J+ = J+ where |J+| ~ 40);
//! * identities with J_phi (Eqs. 15, 16): 1e-10 relative to max(1, max|J_phi|)
//!   (worst measured 4.4e-11 absolute with max|J_phi| ~ 26);
//! * finite differences: fourth-order central stencil
//!   f'(0) ~ (f(-2h) - 8 f(-h) + 8 f(h) - f(2h)) / (12 h), h = 1e-4 s, compared
//!   with tolerance 1e-6 relative to max(1, max|analytic|) (worst measured 1.4e-9).

use nalgebra::SMatrix;
use proptest::prelude::*;
use rtarm_model::{ArmGeometry, Kinematics, MatM, MatN, VecN};
use std::f64::consts::PI;

const GEOMETRY: ArmGeometry = ArmGeometry::PAPER;
/// Reject configurations with det(J J^T) below this (Remark 2).
const MIN_MANIPULABILITY_SQ: f64 = 1e-3;
/// Algebraic identities.
const TOL_ALGEBRAIC: f64 = 1e-10;
/// Finite-difference comparisons (relative).
const TOL_FD: f64 = 1e-6;
/// Time step of the finite-difference stencil along theta(t) = theta + t theta_dot.
const H_S: f64 = 1e-4;

fn config() -> ProptestConfig {
    // No failure persistence: a failing case is printed, nothing is written to the tree.
    ProptestConfig { cases: 2048, failure_persistence: None, ..ProptestConfig::default() }
}

fn vec3(range: std::ops::RangeInclusive<f64>) -> impl Strategy<Value = VecN> {
    prop::array::uniform3(range).prop_map(|a| VecN::new(a[0], a[1], a[2]))
}

/// (theta, theta_dot) with theta in [-pi, pi]^3, theta_dot in [-3, 3]^3.
fn state() -> impl Strategy<Value = (VecN, VecN)> {
    (vec3(-PI..=PI), vec3(-3.0..=3.0))
}

/// The kinematics at a non-singular configuration, or `None` (then the case is rejected).
fn regular(theta: &VecN, theta_dot: &VecN) -> Option<Kinematics> {
    GEOMETRY.kinematics(theta, theta_dot).filter(|k| k.manipulability_sq >= MIN_MANIPULABILITY_SQ)
}

/// Kinematics at theta + t theta_dot (same velocity): a point of the straight path.
fn along(theta: &VecN, theta_dot: &VecN, t: f64) -> Kinematics {
    GEOMETRY
        .kinematics(&(theta + theta_dot * t), theta_dot)
        .expect("a 4e-4 rad step from a regular configuration stays regular")
}

/// d/dt f at t = 0 by the fourth-order central stencil with step `H_S`.
fn ddt<const R: usize, const C: usize>(f: impl Fn(f64) -> SMatrix<f64, R, C>) -> SMatrix<f64, R, C> {
    let h = H_S;
    (f(-2.0 * h) - f(2.0 * h) + (f(h) - f(-h)) * 8.0) / (12.0 * h)
}

/// Largest entry of |a - b| relative to max(1, max|b|).
fn rel_err<const R: usize, const C: usize>(a: &SMatrix<f64, R, C>, b: &SMatrix<f64, R, C>) -> f64 {
    (a - b).amax() / b.amax().max(1.0)
}

proptest! {
    #![proptest_config(config())]

    /// Eq. (6): J J+ = I_m.
    #[test]
    fn eq6_j_jpinv_is_identity((theta, theta_dot) in state()) {
        let k = regular(&theta, &theta_dot);
        prop_assume!(k.is_some());
        let k = k.unwrap();
        let err = (k.j * k.j_pinv - MatM::identity()).amax();
        prop_assert!(err < TOL_ALGEBRAIC, "|J J+ - I| = {err:e}");
    }

    /// Eqs. (7)-(8): the four Moore-Penrose conditions.
    #[test]
    fn eq7_eq8_moore_penrose_conditions((theta, theta_dot) in state()) {
        let k = regular(&theta, &theta_dot);
        prop_assume!(k.is_some());
        let k = k.unwrap();
        let (j, jp) = (k.j, k.j_pinv);
        let e1 = (j * jp * j - j).amax();
        let e2 = (jp * j * jp - jp).amax();
        let pj = jp * j;
        let jpj = j * jp;
        let e3 = (pj.transpose() - pj).amax();
        let e4 = (jpj.transpose() - jpj).amax();
        prop_assert!(e1 < TOL_ALGEBRAIC, "|J J+ J - J| = {e1:e}");
        prop_assert!(e2 < TOL_ALGEBRAIC, "|J+ J J+ - J+| = {e2:e}");
        prop_assert!(e3 < TOL_ALGEBRAIC, "|(J+ J)^T - J+ J| = {e3:e}");
        prop_assert!(e4 < TOL_ALGEBRAIC, "|(J J+)^T - J J+| = {e4:e}");
    }

    /// Eqs. (9)-(12): I - J+J is a symmetric idempotent, J (I - J+J) = 0, (I - J+J) J+ = 0.
    /// Also checks that `null_proj` is I - J+ J.
    #[test]
    fn eq9_to_eq12_null_space_projector((theta, theta_dot) in state()) {
        let k = regular(&theta, &theta_dot);
        prop_assume!(k.is_some());
        let k = k.unwrap();
        let p = k.null_proj;
        let e0 = (p - (MatN::identity() - k.j_pinv * k.j)).amax();
        let e9 = (p * p - p).amax();
        let e10 = (p.transpose() - p).amax();
        let e11 = (k.j * p).amax();
        let e12 = (p * k.j_pinv).amax();
        prop_assert!(e0 < TOL_ALGEBRAIC, "|null_proj - (I - J+J)| = {e0:e}");
        prop_assert!(e9 < TOL_ALGEBRAIC, "Eq. 9: |P P - P| = {e9:e}");
        prop_assert!(e10 < TOL_ALGEBRAIC, "Eq. 10: |P^T - P| = {e10:e}");
        prop_assert!(e11 < TOL_ALGEBRAIC, "Eq. 11: |J P| = {e11:e}");
        prop_assert!(e12 < TOL_ALGEBRAIC, "Eq. 12: |P J+| = {e12:e}");
        // The projector is not trivially zero: its trace is n - m = 1.
        prop_assert!((p.trace() - 1.0).abs() < TOL_ALGEBRAIC, "tr(I - J+J) = {}", p.trace());
    }

    /// Eqs. (15)-(16): J J_phi = 0 and (I - J+J) J_phi = J_phi.
    #[test]
    fn eq15_eq16_j_phi_lies_in_the_null_space((theta, theta_dot) in state()) {
        let k = regular(&theta, &theta_dot);
        prop_assume!(k.is_some());
        let k = k.unwrap();
        let scale = k.j_phi.amax().max(1.0);
        let e15 = (k.j * k.j_phi).amax() / scale;
        let e16 = (k.null_proj * k.j_phi - k.j_phi).amax() / scale;
        prop_assert!(e15 < TOL_ALGEBRAIC, "Eq. 15: |J J_phi| / max(1, |J_phi|) = {e15:e}");
        prop_assert!(e16 < TOL_ALGEBRAIC, "Eq. 16: |P J_phi - J_phi| / max(1, |J_phi|) = {e16:e}");
    }

    /// Jdot = dJ/dt along theta(t) = theta + t theta_dot, against the finite difference of J.
    #[test]
    fn jdot_matches_finite_difference((theta, theta_dot) in state()) {
        let k = regular(&theta, &theta_dot);
        prop_assume!(k.is_some());
        let k = k.unwrap();
        let fd = ddt(|t| along(&theta, &theta_dot, t).j);
        let err = rel_err(&fd, &k.j_dot);
        prop_assert!(err < TOL_FD, "Jdot: relative error {err:e}\nanalytic {}\nfd {}", k.j_dot, fd);
    }

    /// d/dt J+ (the `j_pinv_dot` field) against the finite difference of J+.
    #[test]
    fn jpinv_dot_matches_finite_difference((theta, theta_dot) in state()) {
        let k = regular(&theta, &theta_dot);
        prop_assume!(k.is_some());
        let k = k.unwrap();
        let fd = ddt(|t| along(&theta, &theta_dot, t).j_pinv);
        let err = rel_err(&fd, &k.j_pinv_dot);
        prop_assert!(err < TOL_FD, "d/dt J+: relative error {err:e}\nanalytic {}\nfd {}", k.j_pinv_dot, fd);
    }

    /// Eq. (13): d/dt (J+ J) = J_phi + J+ Jdot (I - J+J), the left side by finite
    /// difference of J+ J along the path, J_phi from Eq. (14) as the model computes it.
    #[test]
    fn eq13_derivative_of_jpinv_j((theta, theta_dot) in state()) {
        let k = regular(&theta, &theta_dot);
        prop_assume!(k.is_some());
        let k = k.unwrap();
        let fd = ddt(|t| {
            let q = along(&theta, &theta_dot, t);
            q.j_pinv * q.j
        });
        let rhs = k.j_phi + k.j_pinv * k.j_dot * k.null_proj;
        let err = rel_err(&fd, &rhs);
        prop_assert!(err < TOL_FD, "Eq. 13: relative error {err:e}\nrhs {}\nfd {}", rhs, fd);
        // Eq. (14) itself: J_phi = d(J+)/dt J + J+ Jdot J+ J.
        let j_phi = k.j_pinv_dot * k.j + k.j_pinv * k.j_dot * k.j_pinv * k.j;
        let e14 = (j_phi - k.j_phi).amax() / k.j_phi.amax().max(1.0);
        prop_assert!(e14 < TOL_ALGEBRAIC, "Eq. 14: {e14:e}");
    }
}

/// The rejection threshold is meaningful: a stretched-out arm (theta2 = theta3 = 0)
/// is singular and is refused or flagged, a bent one is not.
#[test]
fn singular_configurations_are_detected() {
    let stretched = GEOMETRY.kinematics(&VecN::new(0.3, 0.0, 0.0), &VecN::zeros());
    assert!(stretched.is_none_or(|k| k.manipulability_sq < MIN_MANIPULABILITY_SQ));
    let bent = GEOMETRY.kinematics(&VecN::new(0.5, 0.5, 3.3), &VecN::zeros()).expect("theta(t0) is regular");
    assert!(bent.manipulability_sq > MIN_MANIPULABILITY_SQ, "det(J J^T) at theta(t0) = {}", bent.manipulability_sq);
}
