//! An independent reference implementation of the control law, driven with the
//! same state sequence as the real one (`rtarm_control::Controller`) and
//! compared with it tick by tick to 1e-9 relative: tau, phi_hat = L psi_hat and
//! Gamma^-1. A tracking tolerance cannot tell a wrong law from a right one when
//! both track (u_aux of Eq. 43 dropped, the J_dot z term of Eq. 43 with the wrong
//! sign, Eq. 54 without its z terms, Eq. 35 without M_hat_dot z); this can.
//!
//! # What the reference is, and what it shares with the real law
//!
//! Written from shared/spec/paper.md, controller-notes.md (which overrides the
//! printed text) and docs/controller.md, in another form: dynamic-size
//! `DMatrix`/`DVector`, closed forms per entry, LU solves where the real law
//! uses Cholesky. It shares no code with `control/src/controller.rs` or with
//! `rtarm_model`'s kinematics, dynamics, parameter map or sub-task:
//!
//! * M(theta, phi): Eq. (68) entry by entry with m13, m23 of controller-notes 1;
//!   dM/dtheta_k by hand; N_hat = V_m theta_dot + F theta_dot in its Christoffel form
//!   Mdot theta_dot - (1/2) d/dtheta (theta_dot^T M theta_dot) + F theta_dot (the test
//!   `closed_forms_agree_with_the_link_data_lagrangian_and_the_printed_coriolis_terms`
//!   checks it against the printed V_m).
//! * L (phi = L psi): written from the definitions of the link data (m_i, h_i =
//!   m_i lc_i, J_i = I_i + m_i lc_i^2) and checked against a Lagrangian of the three
//!   links computed directly from the link data (same test).
//! * J, J_dot per entry (Section 7); J+ = J^T (J J^T)^-1 (Eq. 5); J_phi in the
//!   closed form (I - J+J) J_dot^T (J+)^T, which equals Eq. (14) (derivation at
//!   [`kinematics`]; checked against finite differences of J+).
//! * The filtered regressor (Appendix B for general alpha, controller-notes 2) as two
//!   first-order filters, Y_f = alpha (U - F_U) + F_D with U_j = M_j theta_dot,
//!   D_j = -(1/2) d/dtheta (theta_dot^T M_j theta_dot) + F_j theta_dot, F_U = alpha/(s+alpha) U
//!   started at U(t0), F_D = alpha/(s+alpha) D started at 0 (the real law keeps the one
//!   filter P = F_D - alpha F_U). Both inputs are held first-order (linear between
//!   ticks) and integrated exactly, as docs/controller.md 5 says; tau_f of Eq. (32)
//!   exactly for tau held over the period (zero-order hold). Coefficients from
//!   `exp_m1`, derived here.
//! * Least squares in information form on psi (Eqs. 46-48, docs/controller.md 2, 5):
//!   W = M_hat^-1 Y_f L, Gamma^-1 += T W^T W (symmetrised), psi+ = psi + T Gamma W^T z.
//! * Sub-task (Eqs. 56-60, 66): beta as a product of (max - theta)(theta - min)/(max min),
//!   its gradient and Hessian by hand, and g = -k_s J_s^T y_a = k_s k_y y_a^2 grad beta,
//!   gdot = k_s k_y y_a^2 (hess beta theta_dot - 2 k_y (grad beta . theta_dot) grad beta)
//!   (the same as -k_s (H(y_a) theta_dot y_a + J_s^T J_s theta_dot), written through beta).
//! * Eqs. (17), (27), (35) with phi_hat_dot (controller-notes 3), (37), (41), (43) with
//!   J z (controller-notes 4), (49), (52), (54) with the minus sign (controller-notes 5),
//!   (26); the trajectory of controller-notes 8.
//!
//! Reused from the crate: the config types (to read the scenario), `Controller`
//! (the thing under test) and, indirectly, the projection of Remark 4: the
//! projection is an iterative barrier solver, and reproducing its iterate to 1e-9
//! independently is not the point of this test. So:
//!
//! * psi_hat(t0) is the real controller's (the paper's phi_hat(t0) = 0 projected
//!   into the consistent set by `Controller::new`);
//! * at a tick where the real controller's telemetry says `projection_active`, the
//!   reference takes the real controller's projected step: its next psi is its own
//!   psi plus (real psi_hat after the tick - real psi_hat before it), and phi_hat_dot
//!   of u2 in that tick is L times that step over T. Everything else of the tick
//!   (Y_f, z, W, Gamma^-1, u1, u2, phi_N, tau) is the reference's own, and at every
//!   other tick its own least-squares step is used. The ticks are counted and the
//!   count is asserted against the number stated at each test (667 of 45 001 with
//!   k_s = 2; 18 875 with k_s = 0, where a constraint of C binds for long stretches;
//!   see the tests). Each borrowed step is checked (`check_borrowed_step`): the
//!   projected psi is strictly inside C by the reference's own membership test, and it
//!   is non-expansive against the reference's own least-squares step in the metric
//!   Gamma^-1. At every tick the reference's membership test of its own
//!   least-squares step must agree with the real law's decision to project.
//! * Why the step and not the real psi itself: the two estimates drift apart by
//!   round-off (up to a few 1e-11 relative over a run: the solves with M_hat near its
//!   floor and with Gamma^-1, whose eigenvalues spread over decades, amplify it), and
//!   overwriting the reference's psi with the real one puts that drift, divided by
//!   T, into phi_hat_dot: with k_s = 0 that produced a single-tick tau error of
//!   3.1e-9 (tick 12 267, the first tick of a long projected stretch) — an artefact of
//!   the resynchronisation, not of either law. Borrowing the step keeps the
//!   reference's psi its own.
//!
//! The reference filters its own torque (tau_f); the plant gets the real one. The
//! closed loop is the real one: `rtarm_plant_sim::Plant` driven by the real
//! controller's torque, states fed to both.
//!
//! Agreement: for each quantity, max |real - reference| / max(max |reference|, TINY)
//! <= 1e-9 at every tick; the test fails at the first tick where it does not, naming
//! the quantity, the tick and the error. Observed over the 45 s runs: at most 3e-11
//! (tau, phi_hat, Gamma^-1), nearly all of it from the filter coefficients: the
//! reference computes 1 - E as -expm1(-alpha T) and c1 as (T - c0)/(alpha T), the real
//! law 1 - exp(-alpha T) and 1/alpha - (1 - E)/(alpha^2 T); both are within ~1e-13 of
//! the exact values, and Y_f = P + alpha U is a difference of nearly equal terms
//! that magnifies that. With the real law's formulas swapped in, the worst errors
//! were 5e-13 (tau), 2e-13 (phi_hat), 5e-12 (Gamma^-1).

// `!(a <= b)` is used on purpose: it is also true when a value is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{DMatrix, DVector};
use rtarm_control::{ArmState, Controller, ControllerConfig, Gamma0};
use rtarm_model::VecN;
use rtarm_plant_sim::config::{InitialState, PlantConfig};
use rtarm_plant_sim::Plant;
use serde::Deserialize;
use std::path::PathBuf;
use std::time::Instant;

/// Relative agreement required per tick.
const TOL: f64 = 1e-9;
/// Floor of the scale in the relative error; far below every scale of the asserted
/// quantities (the smallest max |reference| of each is printed per run: 2.1e-2 N m
/// for tau, 7.7e-3 for phi_hat, 0.43 for Gamma^-1). It binds only for z at the
/// first tick, where both laws give z = 0.
const TINY: f64 = 1e-12;
/// Relative slack of the non-expansiveness check of a borrowed projection step.
const NONEXPANSIVE_SLACK: f64 = 1e-6;

// ------------------------------------------------------------------ scenario

/// The parts of a scenario file (scenario/src/scenario.rs) this test needs.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct ScenarioFile {
    name: String,
    duration_s: f64,
    initial: InitialState,
    plant: PlantConfig,
    controller: ControllerConfig,
    /// Command shaping between the law and the plant. The comparison assumes the
    /// law's torque is applied: the shipped limits must never engage (checked per tick).
    #[serde(default)]
    safety: rtarm_control::safety::SafetyConfig,
}

fn load(file: &str) -> ScenarioFile {
    let path: PathBuf = [env!("CARGO_MANIFEST_DIR"), "..", "deploy", "scenarios", file].iter().collect();
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let s: ScenarioFile = toml::from_str(&text).unwrap_or_else(|e| panic!("{} is malformed: {e}", path.display()));
    s
}

// ------------------------------------------------------------- closed forms

/// The sines and cosines of the paper's notation: c1 = cos(theta1), c12 =
/// cos(theta1 + theta2), c123, and the relative c2, c3, c23 that M depends on.
struct Trig {
    s1: f64,
    c1: f64,
    s12: f64,
    c12: f64,
    s123: f64,
    c123: f64,
    s2: f64,
    c2: f64,
    s3: f64,
    c3: f64,
    s23: f64,
    c23: f64,
}

fn trig(th: &DVector<f64>) -> Trig {
    let (s1, c1) = th[0].sin_cos();
    let (s12, c12) = (th[0] + th[1]).sin_cos();
    let (s123, c123) = (th[0] + th[1] + th[2]).sin_cos();
    let (s2, c2) = th[1].sin_cos();
    let (s3, c3) = th[2].sin_cos();
    let (s23, c23) = (th[1] + th[2]).sin_cos();
    Trig { s1, c1, s12, c12, s123, c123, s2, c2, s3, c3, s23, c23 }
}

fn sym3(m11: f64, m12: f64, m13: f64, m22: f64, m23: f64, m33: f64) -> DMatrix<f64> {
    DMatrix::from_row_slice(3, 3, &[m11, m12, m13, m12, m22, m23, m13, m23, m33])
}

/// M(theta, phi), Eq. (68) with m13 = phi3 + phi5 c23 + phi6 c3, m23 = phi3 + phi6 c3
/// (controller-notes 1). Linear in phi, so M(theta, e_j) is dM/dphi_j.
fn inertia(t: &Trig, phi: &DVector<f64>) -> DMatrix<f64> {
    let p = |i: usize| phi[i - 1];
    sym3(
        p(1) + 2.0 * p(4) * t.c2 + 2.0 * p(5) * t.c23 + 2.0 * p(6) * t.c3,
        p(2) + p(4) * t.c2 + p(5) * t.c23 + 2.0 * p(6) * t.c3,
        p(3) + p(5) * t.c23 + p(6) * t.c3,
        p(2) + 2.0 * p(6) * t.c3,
        p(3) + p(6) * t.c3,
        p(3),
    )
}

/// dM(theta, phi)/dtheta_k (k = 0, 1, 2), by hand from Eq. (68).
fn inertia_partial(t: &Trig, phi: &DVector<f64>, k: usize) -> DMatrix<f64> {
    let p = |i: usize| phi[i - 1];
    match k {
        0 => DMatrix::zeros(3, 3),
        // d c2 = -s2, d c23 = -s23.
        1 => sym3(
            -2.0 * p(4) * t.s2 - 2.0 * p(5) * t.s23,
            -p(4) * t.s2 - p(5) * t.s23,
            -p(5) * t.s23,
            0.0,
            0.0,
            0.0,
        ),
        // d c23 = -s23, d c3 = -s3.
        2 => sym3(
            -2.0 * p(5) * t.s23 - 2.0 * p(6) * t.s3,
            -p(5) * t.s23 - 2.0 * p(6) * t.s3,
            -p(5) * t.s23 - p(6) * t.s3,
            -2.0 * p(6) * t.s3,
            -p(6) * t.s3,
            0.0,
        ),
        _ => unreachable!("three joints"),
    }
}

/// dM(theta(t), phi)/dt at constant phi.
fn inertia_rate(t: &Trig, phi: &DVector<f64>, thd: &DVector<f64>) -> DMatrix<f64> {
    (0..3).fold(DMatrix::zeros(3, 3), |acc, k| acc + inertia_partial(t, phi, k) * thd[k])
}

/// The drift part of Y(theta, theta_dot, theta_ddot) phi without the acceleration:
/// -(1/2) d/dtheta (theta_dot^T M theta_dot) + F_d theta_dot (controller-notes 2).
fn drift(t: &Trig, phi: &DVector<f64>, thd: &DVector<f64>) -> DVector<f64> {
    DVector::from_fn(3, |k, _| -0.5 * (inertia_partial(t, phi, k) * thd).dot(thd) + phi[6 + k] * thd[k])
}

/// N(theta, theta_dot) = V_m theta_dot + F_d theta_dot of Eq. (68) in the Christoffel
/// form Mdot theta_dot - (1/2) d/dtheta (theta_dot^T M theta_dot) + F_d theta_dot.
fn nonlinear(t: &Trig, phi: &DVector<f64>, thd: &DVector<f64>) -> DVector<f64> {
    inertia_rate(t, phi, thd) * thd + drift(t, phi, thd)
}

fn unit(n: usize, j: usize) -> DVector<f64> {
    DVector::from_fn(n, |i, _| if i == j { 1.0 } else { 0.0 })
}

/// The regressor signals, one column per parameter: U_j = M_j theta_dot and
/// D_j = -(1/2) d/dtheta (theta_dot^T M_j theta_dot) + F_j theta_dot, so that
/// Y_j = d/dt U_j + D_j (Eq. 3 without the acceleration).
fn regressor_signals(t: &Trig, thd: &DVector<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
    let mut u = DMatrix::zeros(3, 9);
    let mut d = DMatrix::zeros(3, 9);
    for j in 0..9 {
        let e = unit(9, j);
        u.set_column(j, &(inertia(t, &e) * thd));
        d.set_column(j, &drift(t, &e, thd));
    }
    (u, d)
}

/// phi = L psi, psi = [J1, m2, h2, J2, m3, h3, J3, f1, f2, f3], from the link data
/// (m_i, h_i = m_i lc_i, J_i = I_i + m_i lc_i^2): the kinetic energy of link i is
/// (1/2) m_i |v_i|^2 + h_i w_i (v_i . n_i) + (1/2) J_i w_i^2 (v_i the velocity of its
/// joint, w_i its angular velocity, n_i the normal of the link), which gives
/// phi1 = J1 + l1^2 m2 + J2 + (l1^2 + l2^2) m3 + J3, phi2 = J2 + l2^2 m3 + J3, phi3 = J3,
/// phi4 = l1 h2 + l1 l2 m3, phi5 = l1 h3, phi6 = l2 h3, phi7..9 = f1..f3.
fn link_map(l: [f64; 3]) -> DMatrix<f64> {
    let (l1, l2) = (l[0], l[1]);
    #[rustfmt::skip]
    let rows = [
        // J1   m2       h2   J2   m3                 h3   J3   f1   f2   f3
        [1.0,  l1 * l1, 0.0, 1.0, l1 * l1 + l2 * l2, 0.0, 1.0, 0.0, 0.0, 0.0],
        [0.0,  0.0,     0.0, 1.0, l2 * l2,           0.0, 1.0, 0.0, 0.0, 0.0],
        [0.0,  0.0,     0.0, 0.0, 0.0,               0.0, 1.0, 0.0, 0.0, 0.0],
        [0.0,  0.0,     l1,  0.0, l1 * l2,           0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0,  0.0,     0.0, 0.0, 0.0,               l1,  0.0, 0.0, 0.0, 0.0],
        [0.0,  0.0,     0.0, 0.0, 0.0,               l2,  0.0, 0.0, 0.0, 0.0],
        [0.0,  0.0,     0.0, 0.0, 0.0,               0.0, 0.0, 1.0, 0.0, 0.0],
        [0.0,  0.0,     0.0, 0.0, 0.0,               0.0, 0.0, 0.0, 1.0, 0.0],
        [0.0,  0.0,     0.0, 0.0, 0.0,               0.0, 0.0, 0.0, 0.0, 1.0],
    ];
    DMatrix::from_fn(9, 10, |i, j| rows[i][j])
}

/// A basis of null(L), solved by hand: choose m2, m3; then h3 = J3 = f = 0,
/// J2 = -l2^2 m3, h2 = -l2 m3, J1 = -l1^2 (m2 + m3).
fn link_map_null_basis(l: [f64; 3]) -> DMatrix<f64> {
    let (l1, l2) = (l[0], l[1]);
    let mut v = DMatrix::zeros(10, 2);
    v[(0, 0)] = -l1 * l1;
    v[(1, 0)] = 1.0;
    v[(0, 1)] = -l1 * l1;
    v[(2, 1)] = -l2;
    v[(3, 1)] = -l2 * l2;
    v[(4, 1)] = 1.0;
    v
}

/// Kinematic quantities at one instant.
struct Kin {
    j: DMatrix<f64>,
    j_dot: DMatrix<f64>,
    j_pinv: DMatrix<f64>,
    null: DMatrix<f64>,
    j_phi: DMatrix<f64>,
}

/// J and J_dot of Section 7 (J 2x3, the printed matrix transposed back), J+ of
/// Eq. (5), I - J+J, and J_phi of Eq. (14) in the form (I - J+J) J_dot^T (J+)^T:
/// with A = (J J^T)^-1, d/dt J+ = J_dot^T A - J^T A (J_dot J^T + J J_dot^T) A, so
/// d/dt(J+) J = J_dot^T A J - J+ J_dot J+J - J+J J_dot^T A J, and adding J+ J_dot J+J
/// leaves (I - J+J) J_dot^T A J = (I - J+J) J_dot^T (J+)^T.
fn kinematics(l: [f64; 3], th: &DVector<f64>, thd: &DVector<f64>) -> Kin {
    let t = trig(th);
    let [l1, l2, l3] = l;
    let (w1, w12, w123) = (thd[0], thd[0] + thd[1], thd[0] + thd[1] + thd[2]);
    #[rustfmt::skip]
    let j = DMatrix::from_row_slice(2, 3, &[
        -l1 * t.s1 - l2 * t.s12 - l3 * t.s123, -l2 * t.s12 - l3 * t.s123, -l3 * t.s123,
        l1 * t.c1 + l2 * t.c12 + l3 * t.c123, l2 * t.c12 + l3 * t.c123, l3 * t.c123,
    ]);
    #[rustfmt::skip]
    let j_dot = DMatrix::from_row_slice(2, 3, &[
        -l1 * t.c1 * w1 - l2 * t.c12 * w12 - l3 * t.c123 * w123, -l2 * t.c12 * w12 - l3 * t.c123 * w123, -l3 * t.c123 * w123,
        -l1 * t.s1 * w1 - l2 * t.s12 * w12 - l3 * t.s123 * w123, -l2 * t.s12 * w12 - l3 * t.s123 * w123, -l3 * t.s123 * w123,
    ]);
    let a = (&j * j.transpose()).try_inverse().expect("J J^T invertible away from singularities (Remark 2)");
    let j_pinv = j.transpose() * a;
    let null = DMatrix::identity(3, 3) - &j_pinv * &j;
    let j_phi = &null * j_dot.transpose() * j_pinv.transpose();
    Kin { j, j_dot, j_pinv, null, j_phi }
}

/// beta of Eq. (66), its gradient and Hessian. Each factor is written
/// (max - theta)(theta - min)/(max min), equal to (1 - theta/max)(theta/min - 1).
struct Beta {
    beta: f64,
    grad: DVector<f64>,
    hess: DMatrix<f64>,
}

fn beta(min: [f64; 3], max: [f64; 3], th: &DVector<f64>) -> Beta {
    let mut b = [0.0; 3];
    let mut db = [0.0; 3];
    let mut ddb = [0.0; 3];
    for i in 0..3 {
        let s = max[i] * min[i];
        b[i] = (max[i] - th[i]) * (th[i] - min[i]) / s;
        db[i] = (max[i] + min[i] - 2.0 * th[i]) / s;
        ddb[i] = -2.0 / s;
    }
    let grad = DVector::from_column_slice(&[db[0] * b[1] * b[2], b[0] * db[1] * b[2], b[0] * b[1] * db[2]]);
    #[rustfmt::skip]
    let hess = DMatrix::from_row_slice(3, 3, &[
        ddb[0] * b[1] * b[2], db[0] * db[1] * b[2], db[0] * b[1] * db[2],
        db[0] * db[1] * b[2], b[0] * ddb[1] * b[2], b[0] * db[1] * db[2],
        db[0] * b[1] * db[2], b[0] * db[1] * db[2], b[0] * b[1] * ddb[2],
    ]);
    Beta { beta: b[0] * b[1] * b[2], grad, hess }
}

/// g of Eq. (60) and its time derivative. With y_a = exp(-k_y beta) (Eq. 56) and
/// J_s = dy_a/dtheta = -k_y y_a grad beta^T (Eq. 58): g = -k_s J_s^T y_a =
/// k_s k_y y_a^2 grad beta, and, with ydot_a = -k_y y_a grad beta . theta_dot (Eq. 57),
/// gdot = k_s k_y y_a^2 (hess beta theta_dot - 2 k_y (grad beta . theta_dot) grad beta).
fn subtask_g(bt: &Beta, k_y: f64, k_s: f64, thd: &DVector<f64>) -> (DVector<f64>, DVector<f64>) {
    let y_a = (-k_y * bt.beta).exp();
    let c = k_s * k_y * y_a * y_a;
    let g = &bt.grad * c;
    let g_dot = (&bt.hess * thd - &bt.grad * (2.0 * k_y * bt.grad.dot(thd))) * c;
    (g, g_dot)
}

/// One period of xdot = -alpha x + v(t), v linear from v0 to v1 (first-order hold),
/// integrated exactly: x1 = E x0 + c0 v0 + c1 (v1 - v0) with E = exp(-alpha dt),
/// c0 = int_0^dt exp(-alpha (dt - s)) ds = (1 - E)/alpha and
/// c1 = (1/dt) int_0^dt exp(-alpha (dt - s)) s ds = (dt - c0)/(alpha dt) (by parts).
fn foh(x0: &DMatrix<f64>, v0: &DMatrix<f64>, v1: &DMatrix<f64>, alpha: f64, dt: f64) -> DMatrix<f64> {
    let e = (-alpha * dt).exp();
    let c0 = -(-alpha * dt).exp_m1() / alpha;
    let c1 = (dt - c0) / (alpha * dt);
    x0 * e + v0 * c0 + (v1 - v0) * c1
}

/// The consistent set C of Remark 4 (docs/controller.md 3), strict: J1 > I_min,
/// f_i > 0, m_i > m_min and m_i (J_i - I_min) > h_i^2 (i = 2, 3).
fn strictly_consistent(psi: &DVector<f64>, i_min: f64, m_min: f64) -> bool {
    let cone = |m: f64, h: f64, j: f64| m > m_min && m * (j - i_min) > h * h;
    psi[0] > i_min && psi[7] > 0.0 && psi[8] > 0.0 && psi[9] > 0.0 && cone(psi[1], psi[2], psi[3]) && cone(psi[4], psi[5], psi[6])
}

// ------------------------------------------------------------- the reference

/// What the reference computes at one tick.
struct RefTick {
    tau: DVector<f64>,
    z: DVector<f64>,
    /// The reference's own least-squares step psi+ (before any projection).
    psi_ls: DVector<f64>,
    /// Whether psi+ is strictly inside C.
    ls_step_consistent: bool,
}

/// The real controller's projection at a tick where it was active: its psi_hat
/// before and after the tick.
struct Borrowed {
    prev: DVector<f64>,
    next: DVector<f64>,
}

/// The reference law: constants from the config, and its own state.
struct ReferenceLaw {
    cfg: ControllerConfig,
    l_map: DMatrix<f64>,
    /// The estimator's nominal period T.
    period_s: f64,
    started: bool,
    t0_s: f64,
    t_prev_s: f64,
    x_d0: DVector<f64>,
    /// F_U = alpha/(s + alpha) U with F_U(t0) = U(t0), and its input alpha U of the previous tick.
    f_u: DMatrix<f64>,
    f_u_in_prev: DMatrix<f64>,
    /// F_D = alpha/(s + alpha) D with F_D(t0) = 0, and its input alpha D of the previous tick.
    f_d: DMatrix<f64>,
    f_d_in_prev: DMatrix<f64>,
    tau_f: DVector<f64>,
    tau_prev: DVector<f64>,
    gamma_inv: DMatrix<f64>,
    psi: DVector<f64>,
}

impl ReferenceLaw {
    /// `psi0`: psi_hat(t0), the real controller's (its initial projection; see the module docs).
    fn new(cfg: &ControllerConfig, psi0: DVector<f64>) -> Self {
        let l = cfg.geometry.link_lengths_m;
        let l_map = link_map(l);
        let gamma_inv = match cfg.estimator.gamma0 {
            Gamma0::LinkDataDiagonal { diagonal } => DMatrix::from_diagonal(&DVector::from_iterator(10, diagonal.iter().map(|g| 1.0 / g))),
            // Gamma_phi(t0) = I_9: information L^T L on psi, plus w on the orthogonal
            // projector onto null(L) (no measurement informs those directions).
            Gamma0::PaperPhiIdentity { null_space_information: w } => {
                let v = link_map_null_basis(l);
                let p_null = &v * (v.transpose() * &v).try_inverse().expect("independent basis") * v.transpose();
                l_map.transpose() * &l_map + p_null * w
            }
        };
        ReferenceLaw {
            cfg: *cfg,
            l_map,
            period_s: 1.0 / cfg.rate_hz,
            started: false,
            t0_s: 0.0,
            t_prev_s: 0.0,
            x_d0: DVector::zeros(2),
            f_u: DMatrix::zeros(3, 9),
            f_u_in_prev: DMatrix::zeros(3, 9),
            f_d: DMatrix::zeros(3, 9),
            f_d_in_prev: DMatrix::zeros(3, 9),
            tau_f: DVector::zeros(3),
            tau_prev: DVector::zeros(3),
            gamma_inv,
            psi: psi0,
        }
    }

    fn phi_hat(&self) -> DVector<f64> {
        &self.l_map * &self.psi
    }

    /// x_d, xdot_d, xddot_d at t since t0 (controller-notes 8):
    /// x_d = x_d(t0) + [v1/w1 (cos(w1 t) - 1), v2/w2 sin(w2 t)].
    fn desired(&self, t: f64) -> (DVector<f64>, DVector<f64>, DVector<f64>) {
        let [v1, v2] = self.cfg.trajectory.speed_m_s;
        let [w1, w2] = self.cfg.trajectory.omega_rad_s;
        let x_d = &self.x_d0 + DVector::from_column_slice(&[v1 / w1 * ((w1 * t).cos() - 1.0), v2 / w2 * (w2 * t).sin()]);
        let x_d_dot = DVector::from_column_slice(&[-v1 * (w1 * t).sin(), v2 * (w2 * t).cos()]);
        let x_d_ddot = DVector::from_column_slice(&[-v1 * w1 * (w1 * t).cos(), -v2 * w2 * (w2 * t).sin()]);
        (x_d, x_d_dot, x_d_ddot)
    }

    /// Advances the filters to `t_s` and returns Y_f (Appendix B, controller-notes 2).
    fn filters(&mut self, t_s: f64, x: &DVector<f64>, u: &DMatrix<f64>, d: &DMatrix<f64>) -> DMatrix<f64> {
        let alpha = self.cfg.gains.alpha;
        let (u_in, d_in) = (u * alpha, d * alpha);
        if !self.started {
            self.t0_s = t_s;
            self.x_d0 = match self.cfg.trajectory.start_m {
                Some(s) => DVector::from_column_slice(&s),
                None => x.clone(),
            };
            // Y_f(t0) = 0 (Eq. 31), tau_f(t0) = 0 (Eq. 32).
            self.f_u = u.clone();
            self.f_d = DMatrix::zeros(3, 9);
            self.tau_f = DVector::zeros(3);
        } else {
            // The filters run on the measured time stamps (docs/controller.md 5).
            let dt = t_s - self.t_prev_s;
            self.f_u = foh(&self.f_u, &self.f_u_in_prev, &u_in, alpha, dt);
            self.f_d = foh(&self.f_d, &self.f_d_in_prev, &d_in, alpha, dt);
            // Eq. (32), tau held over the period.
            self.tau_f = &self.tau_f * (-alpha * dt).exp() - &self.tau_prev * (-alpha * dt).exp_m1();
        }
        self.f_u_in_prev = u_in;
        self.f_d_in_prev = d_in;
        (u - &self.f_u) * alpha + &self.f_d
    }

    /// One tick. `projected`: the real controller's projection at a tick where it was
    /// active (see the module docs), else `None`.
    fn step(&mut self, t_s: f64, s: &ArmState, projected: Option<&Borrowed>) -> RefTick {
        let g = self.cfg.gains;
        let alpha = g.alpha;
        let th = DVector::from_column_slice(s.theta.as_slice());
        let thd = DVector::from_column_slice(s.theta_dot.as_slice());
        let x = DVector::from_column_slice(s.x.as_slice());
        let x_dot = DVector::from_column_slice(s.x_dot.as_slice());
        let tr = trig(&th);
        let kin = kinematics(self.cfg.geometry.link_lengths_m, &th, &thd);
        let (u, d) = regressor_signals(&tr, &thd);
        let y_f = self.filters(t_s, &x, &u, &d);

        // Eq. (33) with M_hat = M(theta, phi_hat), Eq. (22).
        let phi_hat = self.phi_hat();
        let m_hat = inertia(&tr, &phi_hat);
        let m_hat_lu = m_hat.clone().lu();
        let z = m_hat_lu.solve(&(&self.tau_f - &y_f * &phi_hat)).expect("M_hat invertible (Remark 4)");

        // Eqs. (46)-(47) in information form on psi: W = M_hat^-1 Y_f L.
        let t_step = self.period_s;
        let w = m_hat_lu.solve(&(&y_f * &self.l_map)).expect("M_hat invertible");
        self.gamma_inv += w.transpose() * &w * t_step;
        self.gamma_inv = (&self.gamma_inv + self.gamma_inv.transpose()) * 0.5;
        let step = self.gamma_inv.clone().cholesky().expect("Gamma^-1 positive definite (Remark 3)").solve(&(w.transpose() * &z));
        let psi_ls = &self.psi + step * t_step;
        let est = &self.cfg.estimator;
        let ls_step_consistent = strictly_consistent(&psi_ls, est.inertia_floor_kgm2, est.mass_floor_kg);
        // The projected step of the real law where its projection was active (module docs).
        let psi_next = match projected {
            Some(b) => &self.psi + (&b.next - &b.prev),
            None => psi_ls.clone(),
        };
        // controller-notes 3 and 6: phi_hat_dot as the difference quotient over T.
        let phi_hat_dot = &self.l_map * (&psi_next - &self.psi) / t_step;

        // Null space, Eqs. (49), (52), (54) with the sign of controller-notes 5, (56)-(60), (66).
        let lim = self.cfg.limits;
        let bt = beta(lim.min_rad, lim.max_rad, &th);
        let (g_vec, g_dot) = subtask_g(&bt, g.k_y, g.k_s, &thd);
        let e_dot_n = &kin.null * (&g_vec - &thd);
        let p = &e_dot_n - &kin.null * &z / alpha;
        let phi_n = &kin.null * (&g_dot + &p * g.k_n + &z) - &kin.j_phi * (&g_vec - &thd - &z / alpha);

        // Task space, Eqs. (17), (27), (38), (43) with J z (controller-notes 4).
        let (x_d, x_d_dot, x_d_ddot) = self.desired(t_s - self.t0_s);
        let e = x_d - &x;
        let e_dot = x_d_dot - &x_dot;
        let (k_v, k_p) = (g.sigma1 + g.sigma2, g.sigma1 * g.sigma2);
        let u_aux = &kin.j * &z * (1.0 - g.sigma2 / alpha) - &kin.j_dot * &z / alpha;
        let u1 = x_d_ddot + &e_dot * k_v + &e * k_p - &kin.j_dot * &thd + u_aux;

        // Eq. (35) with phi_hat_dot (controller-notes 3).
        let m_hat_dot = inertia_rate(&tr, &phi_hat, &thd) + inertia(&tr, &phi_hat_dot);
        let u2 = (&y_f * &phi_hat_dot + m_hat_dot * &z) / alpha;
        // Eq. (26).
        let tau = &m_hat * (&kin.j_pinv * u1 + phi_n) + nonlinear(&tr, &phi_hat, &thd) + u2;

        self.psi = psi_next;
        self.tau_prev = tau.clone();
        self.t_prev_s = t_s;
        self.started = true;
        RefTick { tau, z, psi_ls, ls_step_consistent }
    }
}

// ------------------------------------------------------------- comparison

/// max |a - b| / max(max |b|, TINY), b the reference; also max |a - b| and max |b|.
fn rel_err(real: &[f64], reference: &[f64]) -> (f64, f64, f64) {
    assert_eq!(real.len(), reference.len());
    let abs = real.iter().zip(reference).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    let scale = reference.iter().map(|b| b.abs()).fold(0.0, f64::max);
    (abs / scale.max(TINY), abs, scale)
}

/// Worst relative error of one quantity over a run.
struct Agreement {
    name: &'static str,
    /// Asserted at every tick (else a diagnostic only).
    asserted: bool,
    worst: f64,
    worst_tick: usize,
    min_scale: f64,
}

impl Agreement {
    fn new(name: &'static str, asserted: bool) -> Self {
        Agreement { name, asserted, worst: 0.0, worst_tick: 0, min_scale: f64::INFINITY }
    }

    fn record(&mut self, case: &str, tick: usize, t_s: f64, real: &[f64], reference: &[f64]) {
        let (rel, abs, scale) = rel_err(real, reference);
        if !(rel <= self.worst) {
            self.worst = rel;
            self.worst_tick = tick;
        }
        self.min_scale = self.min_scale.min(scale);
        if self.asserted && !(rel <= TOL) {
            panic!(
                "{case}: the real law and the reference disagree at tick {tick} (t = {t_s:.3} s): {} rel. error {rel:.3e} > {TOL:e} \
                 (max |real - reference| = {abs:.3e}, max |reference| = {scale:.3e})\n  real:      {real:?}\n  reference: {reference:?}",
                self.name
            );
        }
    }

    fn report(&self) {
        println!(
            "  {:<16} worst rel. error {:.3e} at tick {:>5} (smallest max|reference| over the run {:.3e})",
            self.name, self.worst, self.worst_tick, self.min_scale
        );
    }
}

/// Checks the real projection's step at a tick where the reference borrowed it:
/// the projected psi is strictly inside C (the reference's own membership test), and
/// it is non-expansive against the reference's own least-squares step in the metric
/// Gamma^-1 (docs/controller.md 3, the solver's stopping rule): with q the previous
/// estimate, psi+ = q + (the reference's least-squares step) and x the projected point,
/// |x - q|^2 + 1/2 |psi+ - x|^2 <= |psi+ - q|^2. Returns the ratio of the two sides.
fn check_borrowed_step(case: &str, tick: usize, cfg: &ControllerConfig, gamma_inv: &DMatrix<f64>, b: &Borrowed, ls_step: &DVector<f64>) -> f64 {
    let est = &cfg.estimator;
    assert!(
        strictly_consistent(&b.next, est.inertia_floor_kgm2, est.mass_floor_kg),
        "{case}: tick {tick}: the real projected psi_hat {:?} is not strictly inside C",
        b.next.as_slice()
    );
    let norm_sq = |v: DVector<f64>| (gamma_inv * &v).dot(&v);
    let psi_plus = &b.prev + ls_step;
    let lhs = norm_sq(&b.next - &b.prev) + 0.5 * norm_sq(&psi_plus - &b.next);
    let rhs = norm_sq(&psi_plus - &b.prev);
    let ratio = lhs / rhs;
    // The slack covers round-off: the differences are of steps 1e-8 of psi values about 1.
    assert!(
        ratio <= 1.0 + NONEXPANSIVE_SLACK,
        "{case}: tick {tick}: the real projection is not non-expansive against the reference's least-squares step \
         (|x - q|^2 + |psi+ - x|^2 / 2 = {lhs:.6e} > |psi+ - q|^2 = {rhs:.6e})"
    );
    ratio
}

/// Drives the real closed loop of scenario `file` (its whole duration) and compares
/// the reference with the real law at every tick. `max_projection_ticks`: the most
/// ticks at which the reference may borrow the real projection's step.
fn compare_on(file: &str, max_projection_ticks: usize) {
    compare(load(file), max_projection_ticks);
}

/// As [`compare_on`], for a scenario changed in code.
fn compare(sc: ScenarioFile, max_projection_ticks: usize) {
    let started = Instant::now();
    let cfg = sc.controller;
    let mut ctrl = Controller::new(cfg).unwrap_or_else(|e| panic!("{}: controller: {e}", sc.name));
    let (rel, _, _) = rel_err(ctrl.param_map().l.as_slice(), link_map(cfg.geometry.link_lengths_m).as_slice());
    assert!(rel <= 1e-15, "{}: the real law's L differs from the link-data definition (rel {rel:e})", sc.name);
    let psi0 = DVector::from_column_slice(ctrl.psi_hat().as_slice());
    let est = &cfg.estimator;
    assert!(strictly_consistent(&psi0, est.inertia_floor_kgm2, est.mass_floor_kg), "{}: psi_hat(t0) outside C", sc.name);
    let mut reference = ReferenceLaw::new(&cfg, psi0);
    let (rel, _, _) = rel_err(ctrl.gamma_inv().as_slice(), reference.gamma_inv.as_slice());
    assert!(rel <= TOL, "{}: Gamma(t0)^-1 differs (rel {rel:e})", sc.name);

    let (th0, thd0) = (VecN::from(sc.initial.theta_rad), VecN::from(sc.initial.theta_dot_rad_s));
    let mut plant = Plant::new(sc.plant.geometry, &sc.plant.links, sc.plant.integrator, th0, thd0)
        .unwrap_or_else(|e| panic!("{}: plant: {e}", sc.name));
    let period_s = 1.0 / cfg.rate_hz;
    let ticks = (sc.duration_s * cfg.rate_hz).round() as usize + 1;

    let mut tau = Agreement::new("tau", true);
    let mut phi = Agreement::new("phi_hat", true);
    let mut gamma = Agreement::new("Gamma^-1", true);
    let mut z = Agreement::new("z (diagnostic)", false);
    let (mut projection_ticks, mut worst_ratio) = (0usize, 0.0f64);
    let mut shaper = rtarm_control::safety::CommandShaper::new(&sc.safety, period_s).unwrap();
    for k in 0..ticks {
        let t_s = k as f64 * period_s;
        let ps = plant.state();
        let s = ArmState { theta: ps.theta, theta_dot: ps.theta_dot, x: ps.x, x_dot: ps.x_dot };
        let psi_real_prev = DVector::from_column_slice(ctrl.psi_hat().as_slice());
        let out = ctrl.step(t_s, &s).unwrap_or_else(|f| panic!("{}: controller fault at tick {k}: {f}", sc.name));
        let active = out.telemetry.projection_active;
        let borrowed = active.then(|| Borrowed { prev: psi_real_prev, next: DVector::from_column_slice(ctrl.psi_hat().as_slice()) });
        let psi_ref_prev = reference.psi.clone();
        let r = reference.step(t_s, &s, borrowed.as_ref());

        // The reference's own test of C must agree with the real projection's decision.
        assert_eq!(
            r.ls_step_consistent, !active,
            "{}: tick {k}: the real law says projection_active = {active}, the reference's least-squares step {:?} is {} C",
            sc.name,
            r.psi_ls.as_slice(),
            if r.ls_step_consistent { "strictly inside" } else { "not strictly inside" }
        );
        if let Some(b) = &borrowed {
            projection_ticks += 1;
            let ratio = check_borrowed_step(&sc.name, k, &cfg, &reference.gamma_inv, b, &(&r.psi_ls - &psi_ref_prev));
            worst_ratio = worst_ratio.max(ratio);
        }
        // The scenario's [safety] limits stay out of the way on the paper runs
        // (deploy/scenarios: set above what the nominal run needs).
        let shaped = shaper.shape(&out.tau, &s.theta, &s.theta_dot);
        assert_eq!(shaped.flags, 0, "{}: tick {k}: the [safety] limits engaged (flags {:#x}) on tau {:?}", sc.name, shaped.flags, out.tau.as_slice());
        tau.record(&sc.name, k, t_s, out.tau.as_slice(), r.tau.as_slice());
        phi.record(&sc.name, k, t_s, ctrl.phi_hat().as_slice(), reference.phi_hat().as_slice());
        gamma.record(&sc.name, k, t_s, ctrl.gamma_inv().as_slice(), reference.gamma_inv.as_slice());
        z.record(&sc.name, k, t_s, out.telemetry.z.as_slice(), r.z.as_slice());
        if k + 1 < ticks {
            plant.step(&out.tau, period_s).unwrap_or_else(|f| panic!("{}: plant fault at tick {k}: {f}", sc.name));
        }
    }

    println!(
        "{}: {ticks} ticks ({} s) in {:.2} s wall; real projection active at {projection_ticks} ticks ({:.2} %), \
         worst non-expansiveness ratio of its steps 1 {:+.2e}",
        sc.name,
        sc.duration_s,
        started.elapsed().as_secs_f64(),
        100.0 * projection_ticks as f64 / ticks as f64,
        worst_ratio - 1.0
    );
    for a in [&tau, &phi, &gamma, &z] {
        a.report();
    }
    assert!(
        projection_ticks <= max_projection_ticks,
        "{}: the real projection was active at {projection_ticks} of {ticks} ticks, more than the {max_projection_ticks} stated",
        sc.name
    );
}

/// k_s = 2: the projection acts at 667 of 45 001 ticks (1.5 %; docs/controller.md 3),
/// mostly in the first 1.5 s.
#[test]
fn reference_law_agrees_tick_by_tick_on_the_paper_scenario_ks2() {
    compare_on("paper-ks2.toml", 700);
}

/// k_s = 0: the projection acts at 18 875 of 45 001 ticks (42 %): 1 551 in the first
/// 1.61 s, then at every tick from 12.267 s to 28.142 s and from 43.553 s to the end,
/// where link 2's cone (J2 - h2^2/m2 >= I_min; the true arm's point masses have no
/// rotational inertia) binds.
/// There the reference borrows the real projection's step at every tick; each such
/// step is checked by `check_borrowed_step` against the reference's own
/// least-squares step, and every other quantity of the tick is the reference's own.
#[test]
fn reference_law_agrees_tick_by_tick_on_the_paper_scenario_ks0() {
    compare_on("paper-ks0.toml", 19_000);
}

/// General alpha (the paper's runs have alpha = 1, where multiplying and dividing by
/// alpha agree) and an arm already moving at t0 (the paper's starts at rest, where
/// P(t0) = -alpha M_j thetadot(t0) is zero): the k_s = 2 scenario over 5 s with
/// alpha = 2.5 and thetadot(t0) = [0.1, -0.2, 0.15] rad/s.
#[test]
fn reference_law_agrees_tick_by_tick_for_alpha_2_5_from_a_moving_start() {
    let mut sc = load("paper-ks2.toml");
    sc.duration_s = 5.0;
    sc.controller.gains.alpha = 2.5;
    sc.initial.theta_dot_rad_s = [0.1, -0.2, 0.15];
    // The projection acts at 2 049 of 5 001 ticks.
    compare(sc, 2_100);
}


// ------------------------------------------------ checks of the closed forms

/// A small deterministic generator (xorshift64*), uniform in [lo, hi).
struct Rng(u64);

impl Rng {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let u = (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    }

    fn vector(&mut self, n: usize, lo: f64, hi: f64) -> DVector<f64> {
        DVector::from_fn(n, |_, _| self.uniform(lo, hi))
    }
}

fn max_abs(m: &DMatrix<f64>) -> f64 {
    m.iter().map(|v| v.abs()).fold(0.0, f64::max)
}

/// M(theta) of the links directly from their data psi: sum over links of
/// m A^T A + h (A^T n a^T + a n^T A) + J a a^T, with v = A theta_dot the velocity of the
/// link's joint, w = a . theta_dot its angular velocity and n its normal.
fn inertia_from_link_data(l: [f64; 3], th: &DVector<f64>, psi: &DVector<f64>) -> DMatrix<f64> {
    let q = [th[0], th[0] + th[1], th[0] + th[1] + th[2]];
    let normal = |qi: f64| DVector::from_column_slice(&[-qi.sin(), qi.cos()]);
    let row = |v: [f64; 3]| DMatrix::from_row_slice(1, 3, &v);
    let a = [row([1.0, 0.0, 0.0]), row([1.0, 1.0, 0.0]), row([1.0, 1.0, 1.0])];
    let a2 = normal(q[0]) * &a[0] * l[0];
    let a3 = &a2 + normal(q[1]) * &a[1] * l[1];
    let link = |am: &DMatrix<f64>, ai: &DMatrix<f64>, n: DVector<f64>, m: f64, h: f64, j: f64| {
        let cross = am.transpose() * n * ai;
        am.transpose() * am * m + (&cross + cross.transpose()) * h + ai.transpose() * ai * j
    };
    let link1 = a[0].transpose() * &a[0] * psi[0];
    link1 + link(&a2, &a[1], normal(q[1]), psi[1], psi[2], psi[3]) + link(&a3, &a[2], normal(q[2]), psi[4], psi[5], psi[6])
}

/// V_m theta_dot as printed in Eq. (68).
fn printed_coriolis(t: &Trig, phi: &DVector<f64>, td: &DVector<f64>) -> DVector<f64> {
    let (p4, p5, p6) = (phi[3], phi[4], phi[5]);
    let (t1, t2, t3) = (td[0], td[1], td[2]);
    #[rustfmt::skip]
    let v = DMatrix::from_row_slice(3, 3, &[
        -p4 * t.s2 * t2 - p5 * t.s23 * t2 - p5 * t.s23 * t3 - p6 * t.s3 * t3,
        -(p4 * t.s2 + p5 * t.s23) * (t1 + t2) - p5 * t.s23 * t3 - 2.0 * p6 * t.s3 * t3,
        -(p5 * t.s23 + p6 * t.s3) * (t1 + t3) - p5 * t.s23 * t2,
        (p4 * t.s2 + p5 * t.s23) * t1, -p6 * t.s3 * t3, -p6 * t.s3 * (2.0 * t1 + t2 + t3),
        (p5 * t.s23 + p6 * t.s3) * t1, p6 * t.s3 * (2.0 * t1 + t2), 0.0,
    ]);
    v * td
}

#[test]
fn closed_forms_agree_with_the_link_data_lagrangian_and_the_printed_coriolis_terms() {
    let l = [0.40, 0.36, 0.32];
    let l_map = link_map(l);
    assert!(max_abs(&(&l_map * link_map_null_basis(l))) <= 1e-15, "null(L) basis");
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    for _ in 0..200 {
        let th = rng.vector(3, -4.0, 4.0);
        let thd = rng.vector(3, -3.0, 3.0);
        let psi = rng.vector(10, -2.0, 2.0);
        let phi = &l_map * &psi;
        let t = trig(&th);
        // Eq. (68) with controller-notes 1 and L, against the links' own kinetic energy.
        let m = inertia(&t, &phi);
        let err = max_abs(&(&m - inertia_from_link_data(l, &th, &psi)));
        assert!(err <= 1e-13 * (1.0 + max_abs(&m)), "M(theta, L psi) against the link-data Lagrangian: {err:e}");
        // dM/dtheta_k against central differences.
        for k in 0..3 {
            let h = 1e-6;
            let (tp, tm) = (trig(&(&th + unit(3, k) * h)), trig(&(&th - unit(3, k) * h)));
            let fd = (inertia(&tp, &phi) - inertia(&tm, &phi)) / (2.0 * h);
            assert!(max_abs(&(fd - inertia_partial(&t, &phi, k))) <= 1e-8, "dM/dtheta_{k}");
        }
        // The Christoffel form of N against the printed V_m (controller-notes 1).
        let n_ref = nonlinear(&t, &phi, &thd);
        let n_printed = printed_coriolis(&t, &phi, &thd) + DVector::from_fn(3, |i, _| phi[6 + i] * thd[i]);
        assert!((&n_ref - &n_printed).amax() <= 1e-12 * (1.0 + n_ref.amax()), "N: Christoffel form against the printed V_m");
    }
}

#[test]
fn kinematics_and_subtask_closed_forms_agree_with_finite_differences() {
    let l = [0.40, 0.36, 0.32];
    let (min, max) = ([0.5, 0.5, 0.1], [2.0, 2.0, 6.0]);
    let mut rng = Rng(0xD1B5_4A32_D192_ED03);
    let h = 1e-6;
    for _ in 0..200 {
        let th = DVector::from_column_slice(&[rng.uniform(0.5, 2.0), rng.uniform(0.5, 2.0), rng.uniform(0.1, 6.0)]);
        let thd = rng.vector(3, -2.0, 2.0);
        let (kp, km) = (kinematics(l, &(&th + &thd * h), &thd), kinematics(l, &(&th - &thd * h), &thd));
        let k = kinematics(l, &th, &thd);
        if (&k.j * k.j.transpose()).determinant() < 1e-3 {
            continue;
        }
        assert!(max_abs(&(&k.j * &k.j_pinv - DMatrix::identity(2, 2))) <= 1e-12, "J J+ = I (Eq. 6)");
        assert!(max_abs(&(&k.j * &k.null)) <= 1e-12, "J (I - J+J) = 0 (Eq. 11)");
        let j_dot_fd = (&kp.j - &km.j) / (2.0 * h);
        assert!(max_abs(&(j_dot_fd - &k.j_dot)) <= 1e-7, "J_dot");
        // Eq. (14) with d/dt J+ by central differences.
        let j_pinv_dot = (&kp.j_pinv - &km.j_pinv) / (2.0 * h);
        let j_phi_eq14 = &j_pinv_dot * &k.j + &k.j_pinv * &k.j_dot * &k.j_pinv * &k.j;
        assert!(max_abs(&(j_phi_eq14 - &k.j_phi)) <= 1e-6 * (1.0 + max_abs(&k.j_phi)), "J_phi against Eq. (14)");
        // beta: gradient, Hessian and gdot against central differences.
        let b = beta(min, max, &th);
        for i in 0..3 {
            let (bp, bm) = (beta(min, max, &(&th + unit(3, i) * h)), beta(min, max, &(&th - unit(3, i) * h)));
            assert!(((bp.beta - bm.beta) / (2.0 * h) - b.grad[i]).abs() <= 1e-7, "grad beta");
            assert!(((&bp.grad - &bm.grad) / (2.0 * h) - b.hess.column(i)).amax() <= 1e-6, "hess beta");
        }
        let (k_y, k_s) = (1.0, 2.0);
        let y_a = (-k_y * b.beta).exp();
        let (g, g_dot) = subtask_g(&b, k_y, k_s, &thd);
        // Eq. (60) written with J_s of Eq. (58).
        let j_s = &b.grad * (-k_y * y_a);
        assert!((&g - j_s * (-k_s * y_a)).amax() <= 1e-14, "g = -k_s J_s^T y_a");
        let (gp, _) = subtask_g(&beta(min, max, &(&th + &thd * h)), k_y, k_s, &thd);
        let (gm, _) = subtask_g(&beta(min, max, &(&th - &thd * h)), k_y, k_s, &thd);
        assert!(((gp - gm) / (2.0 * h) - g_dot).amax() <= 1e-6, "gdot");
    }
}

#[test]
fn first_order_hold_step_is_the_exact_solution_for_a_linear_input() {
    // xdot = -alpha x + v0 + (v1 - v0) s/dt over one period, by fine RK4.
    let (alpha, dt, x0, v0, v1) = (2.5, 1e-2, 0.7, -1.3, 4.1);
    let f = |s: f64, x: f64| -alpha * x + v0 + (v1 - v0) * s / dt;
    let n = 1000;
    let h = dt / n as f64;
    let mut x = x0;
    for i in 0..n {
        let s = i as f64 * h;
        let k1 = f(s, x);
        let k2 = f(s + 0.5 * h, x + 0.5 * h * k1);
        let k3 = f(s + 0.5 * h, x + 0.5 * h * k2);
        let k4 = f(s + h, x + h * k3);
        x += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
    }
    let m = |v: f64| DMatrix::from_element(1, 1, v);
    let exact = foh(&m(x0), &m(v0), &m(v1), alpha, dt)[(0, 0)];
    assert!((exact - x).abs() <= 1e-14, "FOH step {exact} against RK4 {x}");
}
