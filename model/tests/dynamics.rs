//! The dynamics of Eq. (68) as the model writes them (`Basis`, `Dynamics`,
//! `ParamMap`) against the theory:
//!
//! * M(theta, phi) symmetric positive definite for the paper's phi at every theta
//!   (dense grid), with the eigenvalues of controller-notes 1 at theta(t0);
//! * the printed m13 = phi2 + ... (and m23 = phi2 + ...) would make M indefinite,
//!   our basis uses phi3 (controller-notes 1);
//! * Mdot - 2 V_m skew-symmetric, V_m theta_dot equal to the Christoffel vector;
//! * the regressor Y (Property 2) and its split Y_j = d/dt(M_j theta_dot) + drift_j
//!   (controller-notes 2);
//! * Eq. (68) against an independent recursive Newton-Euler computation from link
//!   data, for the paper's point masses and for random rigid links.
//!
//! Tolerances: algebraic comparisons 1e-12 (absolute for O(1) quantities, else
//! relative to max(1, size)); Newton-Euler 1e-12 N m absolute; finite differences
//! use the fourth-order central stencil
//! f'(0) ~ (f(-2h) - 8 f(-h) + 8 f(h) - f(2h)) / (12 h), h = 1e-4, with a 1e-6
//! relative tolerance (worst measured on 1e5 samples: 1.8e-10, for the gradient of
//! theta_dot^T M_j theta_dot; 7.6e-12 for Mdot). All properties also passed with
//! 20000 cases each.

use nalgebra::{SMatrix, SymmetricEigen};
use proptest::prelude::*;
use rtarm_model::{ArmGeometry, Basis, Dynamics, LinkData, LinkDataSet, MatN, ParamMap, VecN, VecP, N, P};
use std::f64::consts::PI;

const TOL: f64 = 1e-12;
const TOL_FD: f64 = 1e-6;
const H: f64 = 1e-4;

fn config() -> ProptestConfig {
    // No failure persistence: a failing case is printed, nothing is written to the tree.
    ProptestConfig { cases: 1024, failure_persistence: None, ..ProptestConfig::default() }
}

fn vec3(range: std::ops::RangeInclusive<f64>) -> impl Strategy<Value = VecN> {
    prop::array::uniform3(range).prop_map(|a| VecN::new(a[0], a[1], a[2]))
}

fn theta() -> impl Strategy<Value = VecN> {
    vec3(-PI..=PI)
}

fn theta_dot() -> impl Strategy<Value = VecN> {
    vec3(-3.0..=3.0)
}

fn theta_ddot() -> impl Strategy<Value = VecN> {
    vec3(-10.0..=10.0)
}

/// An arbitrary parameter vector (the identities below are linear in phi, so they
/// must hold for any phi, physical or not).
fn any_phi() -> impl Strategy<Value = VecP> {
    prop::array::uniform9(-2.0..=2.0f64).prop_map(|a| VecP::from_column_slice(&a))
}

/// phi of the paper arm through the model's own map, phi = L psi.
fn paper_phi() -> VecP {
    ParamMap::new(&ArmGeometry::PAPER).phi(&LinkDataSet::paper().psi())
}

fn unit_phi(j: usize) -> VecP {
    let mut e = VecP::zeros();
    e[j] = 1.0;
    e
}

/// d/dt f at t = 0, fourth-order central stencil with step H.
fn ddt<const R: usize, const C: usize>(f: impl Fn(f64) -> SMatrix<f64, R, C>) -> SMatrix<f64, R, C> {
    (f(-2.0 * H) - f(2.0 * H) + (f(H) - f(-H)) * 8.0) / (12.0 * H)
}

fn sorted_eigenvalues(m: &MatN) -> [f64; N] {
    let mut ev: [f64; N] = SymmetricEigen::new(*m).eigenvalues.into();
    ev.sort_by(f64::total_cmp);
    ev
}

/// `x` equals `reference` to 3 significant digits: within half a unit of the
/// third significant digit of the reference.
fn same_to_3_digits(x: f64, reference: f64) -> bool {
    let unit = 10f64.powf(reference.abs().log10().floor() - 2.0);
    (x - reference).abs() <= 0.5 * unit
}

/// M(theta, phi) written out entry by entry from Eq. (68), with m13 and m23 either
/// as printed (phi2) or as corrected by controller-notes 1 (phi3).
fn closed_form_inertia(phi: &VecP, theta: &VecN, printed: bool) -> MatN {
    let (c2, c3, c23) = (theta[1].cos(), theta[2].cos(), (theta[1] + theta[2]).cos());
    let p = |i: usize| phi[i - 1];
    let k = if printed { p(2) } else { p(3) };
    let m11 = p(1) + 2.0 * p(4) * c2 + 2.0 * p(5) * c23 + 2.0 * p(6) * c3;
    let m12 = p(2) + p(4) * c2 + p(5) * c23 + 2.0 * p(6) * c3;
    let m13 = k + p(5) * c23 + p(6) * c3;
    let m22 = p(2) + 2.0 * p(6) * c3;
    let m23 = k + p(6) * c3;
    let m33 = p(3);
    MatN::new(m11, m12, m13, m12, m22, m23, m13, m23, m33)
}

// ---------------------------------------------------------------------------
// Inertia matrix
// ---------------------------------------------------------------------------

/// Controller-notes 1 and 8: the paper's phi from the point-mass formulas, by hand:
/// phi1 = 3.6 (0.2^2) + 2.6 (0.4^2 + 0.18^2) + 2.0 (0.4^2 + 0.36^2 + 0.16^2) = 1.27464
/// (notes 8 prints it rounded, 1.2746), phi2 = 0.39464, phi3 = 0.0512, phi4 = 0.4752,
/// phi5 = 0.128, phi6 = 0.1152, phi7..9 = 8. The model's L psi must reproduce them.
#[test]
fn paper_phi_matches_controller_notes() {
    let expected = [1.27464, 0.39464, 0.0512, 0.4752, 0.128, 0.1152, 8.0, 8.0, 8.0];
    let phi = paper_phi();
    for (j, &e) in expected.iter().enumerate() {
        assert!((phi[j] - e).abs() < 1e-12, "phi{} = {}, expected {}", j + 1, phi[j], e);
    }
}

/// M(theta, phi) for the paper's phi is symmetric positive definite over a
/// 181 x 181 grid of (theta2, theta3) in [-pi, pi]^2 (M does not depend on theta1).
/// Measured smallest eigenvalue over the grid: 2.658e-3, at theta2 = theta3 = 0 (a grid
/// point, and a stationary point of M by symmetry); controller-notes 1: about 0.0027.
#[test]
fn inertia_is_symmetric_positive_definite_on_grid() {
    let phi = paper_phi();
    const STEPS: usize = 181;
    let mut min_ev = f64::INFINITY;
    let mut argmin = (0.0, 0.0);
    for a in 0..STEPS {
        for b in 0..STEPS {
            let t2 = -PI + 2.0 * PI * a as f64 / (STEPS - 1) as f64;
            let t3 = -PI + 2.0 * PI * b as f64 / (STEPS - 1) as f64;
            let m = Basis::at(&VecN::new(0.0, t2, t3)).inertia(&phi);
            assert_eq!(m, m.transpose(), "M not symmetric at theta2 = {t2}, theta3 = {t3}");
            assert!(m.cholesky().is_some(), "Cholesky of M fails at theta2 = {t2}, theta3 = {t3}");
            let ev = sorted_eigenvalues(&m)[0];
            if ev < min_ev {
                min_ev = ev;
                argmin = (t2, t3);
            }
        }
    }
    println!(
        "smallest eigenvalue of M over the grid: {min_ev:.6e} at theta2 = {:.4}, theta3 = {:.4}",
        argmin.0, argmin.1
    );
    assert!(min_ev > 0.0, "M indefinite: smallest eigenvalue {min_ev:e} at {argmin:?}");
    // Controller-notes 1 says about 0.0027: check it to those two significant digits.
    assert!((2.65e-3..2.75e-3).contains(&min_ev), "smallest eigenvalue {min_ev:e}, expected 0.0027");
}

/// M depends on theta2 and theta3 only (the grid above relies on it).
#[test]
fn inertia_does_not_depend_on_theta1() {
    let phi = paper_phi();
    let m0 = Basis::at(&VecN::new(0.0, 0.7, -2.1)).inertia(&phi);
    for t1 in [-3.0, -1.0, 0.4, 2.5] {
        let m = Basis::at(&VecN::new(t1, 0.7, -2.1)).inertia(&phi);
        assert!((m - m0).amax() < TOL, "M changes with theta1 = {t1}");
    }
}

/// Controller-notes 1: at theta(t0) = [0.5, 0.5, 3.3] the eigenvalues of M are
/// 0.0154, 0.0447, 1.837.
#[test]
fn inertia_eigenvalues_at_initial_configuration() {
    let m = Basis::at(&VecN::new(0.5, 0.5, 3.3)).inertia(&paper_phi());
    let ev = sorted_eigenvalues(&m);
    println!("eigenvalues of M at theta(t0): {ev:?}");
    for (x, r) in ev.iter().zip([0.0154, 0.0447, 1.837]) {
        assert!(same_to_3_digits(*x, r), "eigenvalues {ev:?}, expected [0.0154, 0.0447, 1.837]");
    }
}

/// Regression guard for the misprint in Eq. (68): the printed
/// m13 = phi2 + phi5 c23 + phi6 c3 (and m23 = phi2 + phi6 c3) makes M indefinite at theta(t0), eigenvalues
/// -0.196, 0.238, 1.855 (controller-notes 1). The model must use phi3 there.
#[test]
fn regression_printed_m13_m23_with_phi2_is_indefinite_model_uses_phi3() {
    let phi = paper_phi();
    let theta0 = VecN::new(0.5, 0.5, 3.3);
    let printed = closed_form_inertia(&phi, &theta0, true);
    let ev = sorted_eigenvalues(&printed);
    println!("eigenvalues of the printed M at theta(t0): {ev:?}");
    for (x, r) in ev.iter().zip([-0.196, 0.238, 1.855]) {
        assert!(same_to_3_digits(*x, r), "printed M eigenvalues {ev:?}, expected [-0.196, 0.238, 1.855]");
    }
    let model = Basis::at(&theta0).inertia(&phi);
    // The model's matrix is not the printed one, and differs exactly in m13, m23 (by phi3 - phi2).
    let diff = model - printed;
    for (i, j) in [(0, 2), (1, 2), (2, 0), (2, 1)] {
        assert!((diff[(i, j)] - (phi[2] - phi[1])).abs() < TOL, "entry ({i},{j}) differs by {}", diff[(i, j)]);
    }
    let others = [(0, 0), (0, 1), (1, 0), (1, 1), (2, 2)];
    assert!(others.iter().all(|&(i, j)| diff[(i, j)].abs() < TOL), "unexpected difference {diff}");
    assert!(sorted_eigenvalues(&model)[0] > 0.0);
}

proptest! {
    #![proptest_config(config())]

    /// The basis M(theta, phi) = sum_j phi_j M_j equals Eq. (68) written entry by
    /// entry (corrected m13, m23), for any phi; `m_j` is dM/dphi_j.
    #[test]
    fn inertia_matches_corrected_closed_form(theta in theta(), phi in any_phi()) {
        let b = Basis::at(&theta);
        let expected = closed_form_inertia(&phi, &theta, false);
        prop_assert!((b.inertia(&phi) - expected).amax() < TOL);
        let mut sum = MatN::zeros();
        for j in 0..P {
            sum += b.m_j(j) * phi[j];
        }
        prop_assert!((sum - expected).amax() < TOL);
    }

    /// `inertia_dot` and `dm_j` are the derivatives of M along theta(t) = theta + t
    /// theta_dot and in each theta_k (finite differences).
    #[test]
    fn inertia_derivatives_match_finite_difference(theta in theta(), td in theta_dot(), phi in any_phi()) {
        let b = Basis::at(&theta);
        let fd = ddt(|t| Basis::at(&(theta + td * t)).inertia(&phi));
        let an = b.inertia_dot(&phi, &td);
        let err = (fd - an).amax() / an.amax().max(1.0);
        prop_assert!(err < TOL_FD, "Mdot: relative error {err:e}");
        for j in 0..P {
            for k in 0..N {
                let ek = VecN::ith(k, 1.0);
                let fd = ddt(|t| Basis::at(&(theta + ek * t)).m_j(j));
                let an = b.dm_j(j, k);
                prop_assert!((fd - an).amax() < TOL_FD, "dM_{j}/dtheta_{k}: {fd} vs {an}");
            }
        }
    }

    /// Mdot - 2 V_m is skew-symmetric, Mdot from `inertia_dot` (1e-12) and from a
    /// finite difference of M along theta_dot (1e-6 relative), for the paper's phi
    /// and for an arbitrary phi (V_m and M are both linear in phi).
    #[test]
    fn mdot_minus_2vm_is_skew_symmetric(theta in theta(), td in theta_dot(), phi in any_phi()) {
        let b = Basis::at(&theta);
        for phi in [paper_phi(), phi] {
            let s = b.inertia_dot(&phi, &td) - b.coriolis(&phi, &td) * 2.0;
            let asym = (s + s.transpose()).amax();
            prop_assert!(asym < TOL * s.amax().max(1.0), "|S + S^T| = {asym:e}, S = {s}");
            let mdot_fd = ddt(|t| Basis::at(&(theta + td * t)).inertia(&phi));
            let s_fd = mdot_fd - b.coriolis(&phi, &td) * 2.0;
            let asym_fd = (s_fd + s_fd.transpose()).amax();
            prop_assert!(asym_fd < TOL_FD * s_fd.amax().max(1.0), "finite-difference |S + S^T| = {asym_fd:e}");
        }
    }

    /// The printed Coriolis vector V_m theta_dot equals the Christoffel vector
    /// Mdot theta_dot - (1/2) d/dtheta (theta_dot^T M theta_dot), for every basis
    /// parameter separately (phi = e_j). The gradient is a finite difference in
    /// each theta_k (1e-6 relative) and, separately, the analytic one from `dm_j` (1e-12).
    #[test]
    fn coriolis_vector_is_christoffel_per_parameter(theta in theta(), td in theta_dot()) {
        let b = Basis::at(&theta);
        for j in 0..P {
            let e = unit_phi(j);
            let printed = b.coriolis(&e, &td) * td;
            let quad = |th: &VecN| (Basis::at(th).inertia(&e) * td).dot(&td);
            let mut grad_fd = VecN::zeros();
            let mut grad_an = VecN::zeros();
            for k in 0..N {
                let ek = VecN::ith(k, 1.0);
                grad_fd[k] = ddt(|t| SMatrix::<f64, 1, 1>::new(quad(&(theta + ek * t))))[0];
                grad_an[k] = (b.dm_j(j, k) * td).dot(&td);
            }
            let mdot_td = b.inertia_dot(&e, &td) * td;
            let chris_fd = mdot_td - grad_fd * 0.5;
            let chris_an = mdot_td - grad_an * 0.5;
            let scale = printed.amax().max(1.0);
            prop_assert!((printed - chris_an).amax() < TOL * scale,
                "phi{}: V_m td = {printed:?}, Christoffel (analytic) = {chris_an:?}", j + 1);
            prop_assert!((printed - chris_fd).amax() < TOL_FD * scale,
                "phi{}: V_m td = {printed:?}, Christoffel (finite difference) = {chris_fd:?}", j + 1);
        }
    }

    /// Property 2: Y(theta, theta_dot, theta_ddot) phi = M theta_ddot + V_m theta_dot
    /// + F_d theta_dot, and `Dynamics::acceleration` inverts it.
    #[test]
    fn regressor_times_phi_is_the_dynamics(theta in theta(), td in theta_dot(), tdd in theta_ddot(), phi in any_phi()) {
        let b = Basis::at(&theta);
        for phi in [paper_phi(), phi] {
            let lhs = b.regressor(&td, &tdd) * phi;
            let rhs = b.inertia(&phi) * tdd + b.coriolis(&phi, &td) * td + Basis::friction(&phi) * td;
            let scale = rhs.amax().max(1.0);
            prop_assert!((lhs - rhs).amax() < TOL * scale, "Y phi = {lhs:?}, dynamics = {rhs:?}");
            let nonlinear = (b.coriolis(&phi, &td) + Basis::friction(&phi)) * td;
            prop_assert!((b.nonlinear(&phi, &td) - nonlinear).amax() < TOL * scale, "N = V_m td + F_d td");
        }
        let phi = paper_phi();
        let tau = b.inertia(&phi) * tdd + b.nonlinear(&phi, &td);
        let acc = Dynamics::new(phi).acceleration(&theta, &td, &tau).expect("M is positive definite");
        prop_assert!((acc - tdd).amax() < 1e-8 * tdd.amax().max(1.0), "M^-1 (tau - N) = {acc:?}, expected {tdd:?}");
    }

    /// Controller-notes 2: for every column j, Y_j = d/dt(M_j theta_dot) + column j of
    /// `regressor_drift(theta_dot)`, with d/dt(M_j theta_dot) = sum_k dM_j/dtheta_k
    /// theta_dot_k theta_dot + M_j theta_ddot. Also `m_theta_dot` column j = M_j theta_dot.
    #[test]
    fn regressor_columns_split_into_derivative_and_drift(theta in theta(), td in theta_dot(), tdd in theta_ddot()) {
        let b = Basis::at(&theta);
        let y = b.regressor(&td, &tdd);
        let drift = b.regressor_drift(&td);
        let mtd = b.m_theta_dot(&td);
        for j in 0..P {
            let mut d_mj = MatN::zeros();
            for k in 0..N {
                d_mj += b.dm_j(j, k) * td[k];
            }
            let ddt_mj_td = d_mj * td + b.m_j(j) * tdd;
            let split = ddt_mj_td + drift.column(j);
            let scale = y.column(j).amax().max(1.0);
            prop_assert!((y.column(j) - split).amax() < TOL * scale,
                "column {j}: Y_j = {:?}, d/dt(M_j td) + drift_j = {split:?}", y.column(j));
            prop_assert!((mtd.column(j) - b.m_j(j) * td).amax() < TOL * scale, "m_theta_dot column {j}");
        }
    }
}

// ---------------------------------------------------------------------------
// Independent Newton-Euler
// ---------------------------------------------------------------------------

/// One rigid link of a planar serial chain, written independently of `rtarm_model`.
#[derive(Debug, Clone, Copy)]
struct Link {
    length_m: f64,
    mass_kg: f64,
    /// Distance of the centre of mass from the link's joint, along the link.
    com_m: f64,
    /// Rotational inertia about the centre of mass.
    inertia_com_kgm2: f64,
    /// Viscous friction of the joint.
    friction_nms: f64,
}

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// Recursive Newton-Euler inverse dynamics of a planar chain of revolute joints
/// (axes perpendicular to the plane, base fixed, no gravity):
/// tau = ID(theta, theta_dot, theta_ddot), including viscous joint friction.
fn newton_euler(links: &[Link; N], theta: &VecN, td: &VecN, tdd: &VecN) -> VecN {
    // Forward pass: absolute angle, angular velocity and acceleration of each link,
    // linear acceleration of its joint and of its centre of mass.
    let mut q = 0.0;
    let mut w = 0.0;
    let mut dw = 0.0;
    let mut a_joint = [0.0, 0.0];
    let mut u = [[0.0; 2]; N];
    let mut a_com = [[0.0; 2]; N];
    let mut alpha = [0.0; N];
    for i in 0..N {
        q += theta[i];
        w += td[i];
        dw += tdd[i];
        let along = [q.cos(), q.sin()];
        let normal = [-q.sin(), q.cos()];
        // a(r) = a_joint + dw r n - w^2 r u for the point at distance r along the link.
        let at = |r: f64| {
            [
                a_joint[0] + dw * r * normal[0] - w * w * r * along[0],
                a_joint[1] + dw * r * normal[1] - w * w * r * along[1],
            ]
        };
        a_com[i] = at(links[i].com_m);
        u[i] = along;
        alpha[i] = dw;
        a_joint = at(links[i].length_m);
    }
    // Backward pass: f_i is the force link i-1 exerts on link i at joint i, n_i the
    // moment; link i+1 exerts -f_{i+1}, -n_{i+1} on link i at joint i+1.
    let mut f_next = [0.0, 0.0];
    let mut n_next = 0.0;
    let mut tau = VecN::zeros();
    for i in (0..N).rev() {
        let l = &links[i];
        let f = [f_next[0] + l.mass_kg * a_com[i][0], f_next[1] + l.mass_kg * a_com[i][1]];
        // Moments about the centre of mass c: I alpha = n_i - n_{i+1} + (p_i - c) x f_i - (p_{i+1} - c) x f_{i+1},
        // with p_i - c = -lc u and p_{i+1} - c = (l - lc) u.
        let r_joint = [-l.com_m * u[i][0], -l.com_m * u[i][1]];
        let r_next = [(l.length_m - l.com_m) * u[i][0], (l.length_m - l.com_m) * u[i][1]];
        let n = l.inertia_com_kgm2 * alpha[i] + n_next - cross(r_joint, f) + cross(r_next, f_next);
        tau[i] = n + l.friction_nms * td[i];
        f_next = f;
        n_next = n;
    }
    tau
}

fn chain(geometry: &ArmGeometry, data: &LinkDataSet) -> [Link; N] {
    std::array::from_fn(|i| Link {
        length_m: geometry.link_lengths_m[i],
        mass_kg: data.links[i].mass_kg,
        com_m: data.links[i].com_m,
        inertia_com_kgm2: data.links[i].inertia_com_kgm2,
        friction_nms: data.links[i].friction_nms,
    })
}

/// Compare Eq. (68) with phi = L psi against Newton-Euler: the full torque, and
/// separately the inertia columns (theta_dot = 0) and the velocity terms (theta_ddot = 0).
fn check_against_newton_euler(
    geometry: &ArmGeometry,
    data: &LinkDataSet,
    theta: &VecN,
    td: &VecN,
    tdd: &VecN,
) -> Result<(), TestCaseError> {
    let phi = ParamMap::new(geometry).phi(&data.psi());
    let links = chain(geometry, data);
    let b = Basis::at(theta);
    let m = b.inertia(&phi);
    let model = m * tdd + b.coriolis(&phi, td) * td + Basis::friction(&phi) * td;
    let ne = newton_euler(&links, theta, td, tdd);
    prop_assert!((model - ne).amax() < 1e-12, "Eq. 68 tau = {model:?}, Newton-Euler tau = {ne:?}");
    for k in 0..N {
        let col = newton_euler(&links, theta, &VecN::zeros(), &VecN::ith(k, 1.0));
        prop_assert!((m.column(k) - col).amax() < 1e-12, "M column {k}: {:?} vs Newton-Euler {col:?}", m.column(k));
    }
    let vel = newton_euler(&links, theta, td, &VecN::zeros());
    let model_vel = b.nonlinear(&phi, td);
    prop_assert!((model_vel - vel).amax() < 1e-12, "V_m td + F_d td = {model_vel:?}, Newton-Euler {vel:?}");
    Ok(())
}

fn link_data() -> impl Strategy<Value = LinkData> {
    // com anywhere in [0, 1] of the link length (scaled below), inertia up to 0.2 kg m^2.
    (0.1..=5.0f64, 0.0..=1.0f64, 0.0..=0.2f64, 0.0..=10.0f64).prop_map(
        |(mass_kg, com, inertia_com_kgm2, friction_nms)| LinkData {
            mass_kg,
            com_m: com,
            inertia_com_kgm2,
            friction_nms,
        },
    )
}

fn random_arm() -> impl Strategy<Value = (ArmGeometry, LinkDataSet)> {
    (prop::array::uniform3(0.1..=1.0f64), prop::array::uniform3(link_data())).prop_map(|(lengths, mut links)| {
        for i in 0..N {
            links[i].com_m *= lengths[i];
        }
        (ArmGeometry { link_lengths_m: lengths }, LinkDataSet { links })
    })
}

/// The reference Newton-Euler is itself checked against a closed form: one link,
/// tau = (I + m lc^2) theta_ddot + f theta_dot.
#[test]
fn newton_euler_reference_single_link_closed_form() {
    let mut links = [Link { length_m: 0.5, mass_kg: 0.0, com_m: 0.0, inertia_com_kgm2: 0.0, friction_nms: 0.0 }; N];
    links[0] = Link { length_m: 0.5, mass_kg: 2.0, com_m: 0.3, inertia_com_kgm2: 0.05, friction_nms: 1.5 };
    let tau = newton_euler(&links, &VecN::new(0.7, 0.0, 0.0), &VecN::new(2.0, 0.0, 0.0), &VecN::new(3.0, 0.0, 0.0));
    let expected = (0.05 + 2.0 * 0.09) * 3.0 + 1.5 * 2.0;
    assert!((tau[0] - expected).abs() < 1e-14, "tau1 = {}, expected {expected}", tau[0]);
    assert!(tau[1].abs() < 1e-14 && tau[2].abs() < 1e-14);
}

proptest! {
    #![proptest_config(config())]

    /// Eq. (68) with the paper's link data (point masses at the link midpoints) equals
    /// Newton-Euler to 1e-12 N m.
    #[test]
    fn eq68_matches_newton_euler_paper_arm(theta in theta(), td in theta_dot(), tdd in theta_ddot()) {
        check_against_newton_euler(&ArmGeometry::PAPER, &LinkDataSet::paper(), &theta, &td, &tdd)?;
    }

    /// Eq. (68) with phi = L psi for random rigid links (nonzero rotational inertia,
    /// centre of mass anywhere along the link, random lengths and friction) equals
    /// Newton-Euler to 1e-12 N m.
    #[test]
    fn eq68_matches_newton_euler_random_links(
        (geometry, data) in random_arm(),
        theta in theta(),
        td in theta_dot(),
        tdd in theta_ddot(),
    ) {
        check_against_newton_euler(&geometry, &data, &theta, &td, &tdd)?;
    }
}
