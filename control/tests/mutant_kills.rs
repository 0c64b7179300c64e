//! Tests written against the mutants of `cargo mutants` (.cargo/mutants.toml) that the
//! reference law, the safety tests and the theory tests let survive: each asserts a
//! specific value or invariant of control/src/estimator.rs, controller.rs or
//! projection.rs that those tests do not look at.

// `!(a <= b)` is used on purpose: it is also true when a value is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use rtarm_control::{ArmState, ConsistentSet, ControlFault, Controller, ControllerConfig, EstimatorState, Gamma0, RestoreError};
use rtarm_model::dynamics::Basis;
use rtarm_model::params::idx;
use rtarm_model::{MatNP, MatQ, VecM, VecN, VecQ, Q};
use std::path::PathBuf;

/// The floors of the paper scenarios.
const I_MIN: f64 = 1e-3;
const M_MIN: f64 = 1e-2;

fn set() -> ConsistentSet {
    ConsistentSet { inertia_floor_kgm2: I_MIN, mass_floor_kg: M_MIN }
}

// ------------------------------------------------------------ estimator.rs

/// A point strictly inside C: J1 = 0.1; links 2, 3 with m = 2, h = 0.3, J = 0.2
/// (J - I_min - h^2/m = 0.154); friction 1, 2, 3.
fn inside() -> [f64; Q] {
    [0.1, 2.0, 0.3, 0.2, 2.0, 0.3, 0.2, 1.0, 2.0, 3.0]
}

/// A symmetric, positive definite (diagonally dominant) Gamma^-1 with non-zero
/// off-diagonal entries.
fn information() -> [[f64; Q]; Q] {
    let mut g = [[0.0; Q]; Q];
    for (i, row) in g.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = if i == j { 10.0 + i as f64 } else { 0.01 * (1 + i + j) as f64 + 1e-3 * (i * j) as f64 };
        }
    }
    g
}

fn state(psi: [f64; Q], g: [[f64; Q]; Q]) -> EstimatorState {
    EstimatorState { psi_hat: psi, gamma_inv: g }
}

fn refusal(psi: [f64; Q]) -> RestoreError {
    state(psi, information()).validated(&set()).expect_err("must be refused")
}

#[test]
fn from_parts_copies_psi_and_gamma_row_major() {
    let psi = VecQ::from_column_slice(&inside());
    let g = MatQ::from_fn(|i, j| (1 + i * Q + j) as f64);
    let s = EstimatorState::from_parts(&psi, &g);
    assert_eq!(s.psi_hat, inside());
    for i in 0..Q {
        for j in 0..Q {
            assert_eq!(s.gamma_inv[i][j], (1 + i * Q + j) as f64, "[{i}][{j}]");
        }
    }
}

#[test]
fn a_valid_state_is_returned_bit_for_bit() {
    let g = information();
    let (psi, gm) = state(inside(), g).validated(&set()).unwrap();
    assert_eq!(psi.as_slice(), &inside());
    for i in 0..Q {
        for j in 0..Q {
            assert_eq!(gm[(i, j)].to_bits(), g[i][j].to_bits(), "Gamma^-1 [{i}][{j}]");
        }
    }
}

#[test]
fn non_finite_values_are_named() {
    let mut psi = inside();
    psi[idx::H3] = f64::NAN;
    match refusal(psi) {
        RestoreError::NonFiniteEstimate { index: 5, name: "h3", value } => assert!(value.is_nan()),
        other => panic!("{other}"),
    }
    let mut g = information();
    g[3][7] = f64::NEG_INFINITY;
    assert_eq!(
        state(inside(), g).validated(&set()),
        Err(RestoreError::NonFiniteInformation { row: 3, col: 7, value: f64::NEG_INFINITY })
    );
}

/// The symmetry tolerance is 1e-9 of max(|A_ij|, |A_ji|, sqrt(A_ii A_jj)); with A_ii = 100,
/// A_jj = 1e-4 and a zero entry, sqrt(A_ii A_jj) = 0.1 alone sets it to 1e-10.
#[test]
fn symmetry_tolerance_uses_the_geometric_mean_of_the_diagonal() {
    let mut g = [[0.0; Q]; Q];
    for (i, row) in g.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    g[0][0] = 100.0;
    g[1][1] = 1e-4;
    // 0.5e-10 < 1e-10: accepted and averaged (0.5 a + 0.5 b, not either side).
    g[0][1] = 0.5e-10;
    let (_, gm) = state(inside(), g).validated(&set()).unwrap();
    assert_eq!(gm[(0, 1)], 0.5 * 0.5e-10);
    assert_eq!(gm[(1, 0)], 0.5 * 0.5e-10);
    // 2e-10 > 1e-10: refused (a sum or quotient of the diagonal would accept it).
    g[0][1] = 2e-10;
    assert_eq!(
        state(inside(), g).validated(&set()),
        Err(RestoreError::AsymmetricInformation { row: 0, col: 1, upper: 2e-10, lower: 0.0, tolerance: 1e-9 })
    );
    // The same from the lower triangle.
    g[0][1] = 0.0;
    g[1][0] = 2e-10;
    assert_eq!(
        state(inside(), g).validated(&set()),
        Err(RestoreError::AsymmetricInformation { row: 0, col: 1, upper: 0.0, lower: 2e-10, tolerance: 1e-9 })
    );
}

#[test]
fn an_asymmetry_within_tolerance_is_averaged_everywhere_including_row_zero() {
    let mut g = information();
    // Relative asymmetries of 1e-12 in row 0 (columns 2 and 9) and inside the matrix.
    for &(i, j) in &[(0usize, 2usize), (0, 9), (4, 6)] {
        g[i][j] *= 1.0 + 1e-12;
    }
    let (_, gm) = state(inside(), g).validated(&set()).unwrap();
    for i in 0..Q {
        for j in 0..Q {
            let (a, b) = (g[i][j], g[j][i]);
            let want = if a == b { a } else { 0.5 * a + 0.5 * b };
            assert_eq!(gm[(i, j)], want, "[{i}][{j}]");
            assert_eq!(gm[(i, j)], gm[(j, i)]);
        }
    }
    assert_ne!(gm[(0, 2)], g[0][2]);
    assert_ne!(gm[(0, 2)], g[2][0]);
}

#[test]
fn an_indefinite_information_is_refused_with_its_smallest_eigenvalue() {
    let mut g = [[0.0; Q]; Q];
    for (i, row) in g.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    // [[1, 2], [2, 1]] block: eigenvalues 3 and -1.
    g[2][5] = 2.0;
    g[5][2] = 2.0;
    match state(inside(), g).validated(&set()) {
        Err(RestoreError::InformationNotPositiveDefinite { min_eigenvalue }) => {
            assert!((min_eigenvalue + 1.0).abs() < 1e-12, "{min_eigenvalue}")
        }
        other => panic!("{other:?}"),
    }
}

/// Each constraint of C on its own, violated and exactly on its boundary (a slack of
/// exactly 0 is outside: C is entered strictly), with the constraint's name and slack.
#[test]
fn the_first_violated_constraint_is_named_with_its_slack() {
    let with = |k: usize, v: f64| {
        let mut p = inside();
        p[k] = v;
        refusal(p)
    };
    let outside = |constraint: &'static str, value: f64| RestoreError::OutsideConsistentSet { constraint, value };
    assert_eq!(with(idx::J1, 5e-4), outside("J1 - inertia-floor-kgm2", 5e-4 - I_MIN));
    assert_eq!(with(idx::J1, I_MIN), outside("J1 - inertia-floor-kgm2", 0.0));
    assert_eq!(with(idx::F1, -0.5), outside("f1", -0.5));
    assert_eq!(with(idx::F2, 0.0), outside("f2", 0.0));
    assert_eq!(with(idx::F3, -2.0), outside("f3", -2.0));
    assert_eq!(with(idx::M2, 5e-3), outside("m2 - mass-floor-kg", 5e-3 - M_MIN));
    assert_eq!(with(idx::M3, M_MIN), outside("m3 - mass-floor-kg", 0.0));
    assert_eq!(with(idx::M2, -1.0), outside("m2 - mass-floor-kg", -1.0 - M_MIN));
    // Cone of link 2: J2 below I_min + h2^2/m2 (0.001 + 0.045).
    let (m, h, j) = (2.0, 0.3, 0.04);
    assert_eq!(with(idx::J2, j), outside("J2 - inertia-floor-kgm2 - h2^2/m2", j - I_MIN - h * h / m));
    // Cone of link 3 exactly on its boundary: h3 = 0, J3 = I_min.
    let mut p = inside();
    p[idx::H3] = 0.0;
    p[idx::J3] = I_MIN;
    assert_eq!(refusal(p), outside("J3 - inertia-floor-kgm2 - h3^2/m3", 0.0));
    // A negative first moment counts through its square.
    let mut p = inside();
    p[idx::H2] = -0.3;
    p[idx::J2] = 0.03;
    assert_eq!(refusal(p), outside("J2 - inertia-floor-kgm2 - h2^2/m2", 0.03 - I_MIN - 0.09 / 2.0));
    // Several violations: the first in the order J1, f1..f3, (m2, cone 2), (m3, cone 3).
    let mut p = inside();
    p[idx::J3] = 0.0;
    p[idx::M2] = 0.0;
    p[idx::F3] = -1.0;
    assert_eq!(refusal(p), outside("f3", -1.0));
    p[idx::F3] = 1.0;
    assert_eq!(refusal(p), outside("m2 - mass-floor-kg", -M_MIN));
    p[idx::M2] = 2.0;
    assert_eq!(refusal(p), outside("J3 - inertia-floor-kgm2 - h3^2/m3", 0.0 - I_MIN - 0.09 / 2.0));
}

// ----------------------------------------------------------- projection.rs

/// Gradient and Hessian of the barrier of C at a strictly feasible x, written from its
/// definition -log(J1 - I_min) - sum log f_i - sum_i [log(m_i - m_min) + log s_i] with
/// s_i = m_i (J_i - I_min) - h_i^2 (the textbook form, not the solver's factored one).
fn barrier_derivatives(x: &VecQ) -> (VecQ, MatQ) {
    let mut g = VecQ::zeros();
    let mut hs = MatQ::zeros();
    let mut linear = |i: usize, s: f64| {
        g[i] -= 1.0 / s;
        hs[(i, i)] += 1.0 / (s * s);
    };
    linear(idx::J1, x[idx::J1] - I_MIN);
    for &f in &idx::FRICTION {
        linear(f, x[f]);
    }
    for &(m, _, _) in &idx::CONES {
        linear(m, x[m] - M_MIN);
    }
    for &(m, h, j) in &idx::CONES {
        let s = x[m] * (x[j] - I_MIN) - x[h] * x[h];
        let ids = [m, j, h];
        let ds = [x[j] - I_MIN, x[m], -2.0 * x[h]];
        // d2s: d2s/dm dJ = 1, d2s/dh2 = -2.
        let d2s = |a: usize, b: usize| match (a, b) {
            (0, 1) | (1, 0) => 1.0,
            (2, 2) => -2.0,
            _ => 0.0,
        };
        for a in 0..3 {
            g[ids[a]] -= ds[a] / s;
            for b in 0..3 {
                hs[(ids[a], ids[b])] += ds[a] * ds[b] / (s * s) - d2s(a, b) / s;
            }
        }
    }
    (g, hs)
}

/// A symmetric positive definite metric with off-diagonal coupling and a spread of
/// scales, like a Gamma^-1 after some learning.
fn metric() -> MatQ {
    let a = MatQ::from_fn(|i, j| (((i * 7 + j * 3) % 11) as f64 - 5.0) / 5.0 + if i == j { 1.0 } else { 0.0 });
    let d = VecQ::from_fn(|i, _| 10f64.powf(i as f64 / 3.0 - 1.0));
    MatQ::from_diagonal(&d) * a * a.transpose() * MatQ::from_diagonal(&d) + MatQ::identity() * 1e-2
}

/// A least-squares step that leaves C on every kind of constraint: J1 below I_min,
/// f2 negative, link 2 with too little inertia about its centre of mass, m3 below m_min.
fn outside() -> VecQ {
    VecQ::from_column_slice(&[4e-4, 1.5, 0.6, 0.1, 5e-3, 0.02, 0.05, 2.0, -0.7, 0.3])
}

/// The result x of `project(p, h, start)` is a centred point of the barrier method for one
/// of its mu: mu_k = d0 / nu / 16^k with d0 = ||start - p||_h^2 / 2 and nu = 10 (its
/// residual h (x - p) + mu_k grad B(x) has a Newton decrement^2 below 1e-3 mu_k, the
/// solver's centring test), and the solver stopped at the first such mu_k with
/// 2 mu_k nu <= ||p - x||_h^2 / 2 (so mu_{k-1} = 16 mu_k, whose centred point is no closer
/// to p, had not). Returns k.
fn assert_centred(c: &ConsistentSet, h: &MatQ, p: &VecQ, start: &VecQ, x: &VecQ) -> i32 {
    const NU: f64 = 10.0;
    assert!(c.contains_strictly(x));
    let (g, hb) = barrier_derivatives(x);
    let pull = h * (x - p);
    let mu_fit = -g.dot(&pull) / g.dot(&g);
    let mu0 = 0.5 * (h * (start - p)).dot(&(start - p)) / NU;
    let k_real = (mu0 / mu_fit).ln() / 16f64.ln();
    let k = k_real.round() as i32;
    let mu = mu0 / 16f64.powi(k);
    let r = pull + g * mu;
    let newton = (h + hb * mu).cholesky().expect("Newton matrix positive definite");
    let decrement_sq = r.dot(&newton.solve(&r));
    let moved_sq = (h * (x - p)).dot(&(x - p));
    eprintln!(
        "k = {k} ({k_real:.4}), mu = {mu:.3e}, decrement^2 / mu = {:.3e}, 2 mu nu / (||p - x||^2 / 2) = {:.4}",
        decrement_sq / mu,
        4.0 * mu * NU / moved_sq
    );
    assert!((k_real - k as f64).abs() < 0.05, "mu {mu_fit:e} is not d0 / nu / 16^k: k = {k_real}");
    assert!(decrement_sq <= 1e-3 * mu, "not centred: decrement^2 = {decrement_sq:e} > 1e-3 mu = {:e}", 1e-3 * mu);
    assert!(2.0 * mu * NU <= 0.5 * moved_sq * (1.0 + 1e-9), "stopped before the rule: 2 mu nu = {:e}", 2.0 * mu * NU);
    assert!(k == 0 || 2.0 * 16.0 * mu * NU > 0.5 * moved_sq, "went on past the rule: 2 mu nu = {:e}", 2.0 * mu * NU);
    k
}

/// The Newton step counts of the problems of `projection_result_is_centred_and_stops_by_the_rule`,
/// as measured (the solver is deterministic). They pin the path of the solver, not only its
/// result: a line search that accepts a step which does not decrease the barrier objective,
/// or a wrong Newton matrix, still ends on the central path but needs other steps. docs/controller.md 3
/// states 18-40 steps per active projection in the paper runs; a deliberate change of the
/// solver updates these numbers.
const NEWTON_STEPS: [u32; 2] = [34, 23];

#[test]
fn projection_result_is_centred_and_stops_by_the_rule() {
    let c = set();
    let h = metric();
    let p = outside();
    let r = c.project(&p, &h, &c.interior_point()).unwrap();
    eprintln!("newton steps {}; x = {:?}", r.newton_steps, r.x.as_slice());
    assert_centred(&c, &h, &p, &c.interior_point(), &r.x);
    assert_eq!(r.newton_steps, NEWTON_STEPS[0]);
    // Identity metric, from a different start: the same kind of point.
    let eye = MatQ::identity();
    let start = VecQ::from_column_slice(&[0.5, 3.0, 0.0, 0.5, 3.0, 0.0, 0.5, 5.0, 5.0, 5.0]);
    let r = c.project(&p, &eye, &start).unwrap();
    eprintln!("newton steps {}; x = {:?}", r.newton_steps, r.x.as_slice());
    assert_centred(&c, &eye, &p, &start, &r.x);
    assert_eq!(r.newton_steps, NEWTON_STEPS[1]);
}

#[test]
fn membership_of_c_is_strict_on_every_constraint() {
    let c = set();
    let x = VecQ::from_column_slice(&inside());
    assert!(c.contains_strictly(&x));
    let with = |k: usize, v: f64| {
        let mut y = x;
        y[k] = v;
        c.contains_strictly(&y)
    };
    // Each bound: just inside is in, on it or beyond is out.
    assert!(with(idx::J1, I_MIN * 1.001) && !with(idx::J1, I_MIN) && !with(idx::J1, 0.5 * I_MIN) && !with(idx::J1, -1.0));
    for &f in &idx::FRICTION {
        assert!(with(f, 1e-9) && !with(f, 0.0) && !with(f, -1e-9), "f index {f}");
    }
    for &(m, h, j) in &idx::CONES {
        // Mass bound alone (h = 0 keeps the cone satisfied down to m -> 0).
        let mut y = x;
        y[h] = 0.0;
        y[m] = M_MIN * 1.001;
        assert!(c.contains_strictly(&y));
        y[m] = M_MIN;
        assert!(!c.contains_strictly(&y), "m = m_min is outside");
        y[m] = 0.5 * M_MIN;
        assert!(!c.contains_strictly(&y));
        // Cone alone: m = 2, h = 0.3, J - I_min = h^2/m = 0.045 is its boundary.
        let mut y = x;
        y[j] = I_MIN + 0.045 + 1e-9;
        assert!(c.contains_strictly(&y));
        y[j] = I_MIN + 0.045 - 1e-9;
        assert!(!c.contains_strictly(&y), "cone (m, h, J) = ({m}, {h}, {j}) violated");
        // The sign of h does not matter.
        y[h] = -0.3;
        assert!(!c.contains_strictly(&y));
        y[j] = I_MIN + 0.045 + 1e-9;
        assert!(c.contains_strictly(&y));
    }
    // A large first moment with a large mass: the cone holds though J < h (m (J - I_min) > h^2).
    let mut y = x;
    y[idx::M3] = 100.0;
    y[idx::H3] = 1.0;
    y[idx::J3] = 0.012;
    assert!(c.contains_strictly(&y));
    y[idx::J3] = 0.0105;
    assert!(!c.contains_strictly(&y));
}

#[test]
fn min_link_inertia_is_the_smallest_inertia_about_a_centre_of_mass() {
    let c = set();
    let x = VecQ::from_column_slice(&inside());
    // J1 = 0.1; links 2, 3: 0.2 - 0.09/2 = 0.155.
    assert!((c.min_link_inertia(&x) - 0.1).abs() < 1e-15);
    let mut y = x;
    y[idx::H3] = 0.8;
    y[idx::M3] = 4.0;
    assert!((c.min_link_inertia(&y) - (0.2 - 0.64 / 4.0)).abs() < 1e-15, "{}", c.min_link_inertia(&y));
    y[idx::M2] = 0.0;
    assert_eq!(c.min_link_inertia(&y), f64::NEG_INFINITY);
    // A massless link without a first moment (h^2/m would be 0/0) is not a finite inertia.
    y[idx::H2] = 0.0;
    assert_eq!(c.min_link_inertia(&y), f64::NEG_INFINITY);
    y[idx::M2] = -1.0;
    assert_eq!(c.min_link_inertia(&y), f64::NEG_INFINITY);
}

#[test]
fn the_interior_point_and_degenerate_projections() {
    let c = set();
    let x = c.interior_point();
    let want = [2.0 * I_MIN, 1.0 + 2.0 * M_MIN, 0.0, 2.0 * I_MIN, 1.0 + 2.0 * M_MIN, 0.0, 2.0 * I_MIN, 1.0, 1.0, 1.0];
    assert_eq!(x.as_slice(), &want);
    assert!(c.contains_strictly(&x));
    // Target = start: returned as it is, without a Newton step.
    let h = metric();
    let r = c.project(&x, &h, &x).unwrap();
    assert_eq!((r.x, r.newton_steps), (x, 0));
    // An infeasible start is refused.
    let mut bad = x;
    bad[idx::F1] = 0.0;
    assert_eq!(c.project(&outside(), &h, &bad), Err(rtarm_control::ProjectionFault::InfeasibleStart));
    // A target inside C is (nearly) reached: the barrier's pull vanishes with mu.
    let p = VecQ::from_column_slice(&inside());
    let r = c.project(&p, &h, &x).unwrap();
    assert!((r.x - p).amax() < 1e-4, "{}", (r.x - p).amax());
}

/// A small deterministic generator (xorshift64*), uniform in [0, 1).
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// 400 random projections: metrics with scales over six decades, targets in [-2, 2]^10,
/// starts pushed to within 1e-8 of some bounds. Every one converges, and the Newton steps
/// are pinned as measured: 17 870 in all (23 to 84 each). The problems above are all
/// solved with full Newton steps; these exercise the damped steps and the line search
/// (backtracking floor 1/(1 + lambda), the sufficient-decrease test and the barrier value
/// it evaluates), whose mistakes change the path, not the end point. A deliberate
/// change of the solver updates the number.
#[test]
fn random_projections_converge_in_the_pinned_number_of_newton_steps() {
    let c = set();
    let mut rng = Rng(0x1234_5678_9ABC_DEF1);
    let (mut total, mut most) = (0u32, 0u32);
    for case in 0..400 {
        let a = MatQ::from_fn(|_, _| rng.uniform() * 2.0 - 1.0);
        let d = VecQ::from_fn(|_, _| 10f64.powf(rng.uniform() * 6.0 - 3.0));
        let h = MatQ::from_diagonal(&d) * (a * a.transpose() + MatQ::identity() * 0.1) * MatQ::from_diagonal(&d);
        let p = VecQ::from_fn(|_, _| rng.uniform() * 4.0 - 2.0);
        let mut start = c.interior_point();
        for k in 0..10 {
            if rng.uniform() < 0.3 {
                match k {
                    idx::J1 => start[k] = I_MIN + 10f64.powf(-rng.uniform() * 8.0),
                    idx::F1 | idx::F2 | idx::F3 => start[k] = 10f64.powf(-rng.uniform() * 8.0),
                    idx::M2 | idx::M3 => start[k] = M_MIN + 10f64.powf(-rng.uniform() * 8.0),
                    _ => {}
                }
            }
        }
        let r = c.project(&p, &h, &start).unwrap_or_else(|e| panic!("case {case}: {e}"));
        assert!(c.contains_strictly(&r.x), "case {case}");
        total += r.newton_steps;
        most = most.max(r.newton_steps);
    }
    assert_eq!((total, most), (17_870, 84));
}

// ----------------------------------------------------------- controller.rs

/// The [controller] table of a shipped scenario.
fn scenario_config(file: &str) -> ControllerConfig {
    let path: PathBuf = [env!("CARGO_MANIFEST_DIR"), "..", "deploy", "scenarios", file].iter().collect();
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let doc: toml::Table = toml::from_str(&text).unwrap();
    doc["controller"].clone().try_into().unwrap()
}

/// The k_s = 2 paper scenario's law with alpha = 2.5 (alpha = 1 cannot tell a product
/// with alpha from a quotient).
fn config() -> ControllerConfig {
    let mut c = scenario_config("paper-ks2.toml");
    c.gains.alpha = 2.5;
    c
}

/// A measured state at theta, thetadot (x, xdot from the law's own kinematics).
fn arm(c: &ControllerConfig, theta: VecN, theta_dot: VecN) -> ArmState {
    let (j, _) = c.geometry.jacobian(&theta, &theta_dot);
    ArmState { theta, theta_dot, x: c.geometry.forward(&theta), x_dot: j * theta_dot }
}

fn moving(c: &ControllerConfig) -> ArmState {
    arm(c, VecN::new(0.9, 1.1, 2.4), VecN::new(0.3, -0.2, 0.25))
}

/// Near the paper's start, slowly moving: a re-sync there resumes the path.
fn near_start(c: &ControllerConfig) -> ArmState {
    arm(c, VecN::new(0.6, 0.7, 3.1), VecN::new(0.02, -0.01, 0.03))
}

/// Every value of a tick, as bits.
fn bits(o: &rtarm_control::StepOutput) -> Vec<u64> {
    let t = &o.telemetry;
    o.tau
        .iter()
        .chain(t.x_d.iter())
        .chain(t.e.iter())
        .chain([t.t_s, t.beta, t.y_a].iter())
        .chain(t.z.iter())
        .chain(t.y.iter())
        .chain(t.p.iter())
        .chain(t.phi_hat.iter())
        .map(|v| v.to_bits())
        .collect()
}

#[test]
fn the_filters_start_at_zero_and_tau_f_follows_the_applied_torque() {
    let c = config();
    let mut ctrl = Controller::new(c).unwrap();
    let s0 = moving(&c);
    ctrl.step(0.0, &s0).unwrap();
    // Eq. (31): Y_f(t0) = P(t0) + alpha M_j thetadot(t0) = 0 with P(t0) = -alpha M_j thetadot(t0).
    let (y_f, tau_f) = ctrl.filtered(&s0.theta, &s0.theta_dot);
    assert!(y_f.amax() <= 1e-15, "Y_f(t0) = {y_f}");
    assert_eq!(tau_f, VecN::zeros());
    // The applied torque, not the computed one, enters tau_f (Eq. 32, zero-order hold).
    let applied = VecN::new(1.5, -2.0, 0.5);
    ctrl.set_applied_torque(applied);
    let t1 = 1e-3;
    let s1 = arm(&c, s0.theta + s0.theta_dot * t1, s0.theta_dot);
    ctrl.step(t1, &s1).unwrap();
    let (y_f1, tau_f1) = ctrl.filtered(&s1.theta, &s1.theta_dot);
    let gain = 1.0 - (-c.gains.alpha * t1).exp();
    assert!((tau_f1 - applied * gain).amax() <= 1e-15, "tau_f = {tau_f1}, want {}", applied * gain);
    // Y_f after one tick: P(t1) + alpha M_j(theta1) thetadot1 with P of the first-order hold
    // from P(t0) = -alpha M_j(theta0) thetadot0, inputs u = alpha (A - Bdot thetadot - alpha M_j thetadot).
    let alpha = c.gains.alpha;
    let (b0, b1) = (Basis::at(&s0.theta), Basis::at(&s1.theta));
    let u = |b: &Basis, td: &VecN| (b.regressor_drift(td) - b.m_theta_dot(td) * alpha) * alpha;
    let e = (-alpha * t1).exp();
    let c0 = (1.0 - e) / alpha;
    let c1 = 1.0 / alpha - (1.0 - e) / (alpha * alpha * t1);
    let p1: MatNP = -b0.m_theta_dot(&s0.theta_dot) * alpha * e + u(&b0, &s0.theta_dot) * (c0 - c1) + u(&b1, &s1.theta_dot) * c1;
    let want = p1 + b1.m_theta_dot(&s1.theta_dot) * alpha;
    assert!((y_f1 - want).amax() <= 1e-12 * want.amax(), "Y_f(t1) = {y_f1}, want {want}");
    assert!(want.amax() > 1e-6);
}

/// W = M_hat^-1 Y_f L of the tick, checked through Eq. (33): M_hat z = tau_f - Y_f phi_hat,
/// and Y_f phi_hat = M_hat W psi_hat.
#[test]
fn the_last_regressor_is_m_hat_inverse_y_f_l() {
    let c = config();
    let mut ctrl = Controller::new(c).unwrap();
    let mut s = moving(&c);
    let period = 1e-3;
    for k in 0..50 {
        let t = k as f64 * period;
        let psi = ctrl.psi_hat();
        let out = ctrl.step(t, &s).unwrap();
        let (y_f, tau_f) = ctrl.filtered(&s.theta, &s.theta_dot);
        let m_hat = Basis::at(&s.theta).inertia(&ctrl.param_map().phi(&psi));
        let w = *ctrl.last_regressor();
        let want_w = m_hat.cholesky().unwrap().solve(&(y_f * ctrl.param_map().l));
        assert!((w - want_w).amax() <= 1e-9 * want_w.amax().max(1e-12), "tick {k}: W");
        let lhs: VecN = m_hat * out.telemetry.z;
        let rhs: VecN = tau_f - m_hat * (w * psi);
        assert!((lhs - rhs).amax() <= 1e-9 * rhs.amax().max(1e-9), "tick {k}: M_hat z = {lhs}, tau_f - Y_f phi_hat = {rhs}");
        s = arm(&c, s.theta + s.theta_dot * period, s.theta_dot);
    }
    assert!(ctrl.last_regressor().amax() > 1e-6);
}

#[test]
fn set_gains_takes_effect_at_the_next_step() {
    let c = config();
    let mut changed = c;
    changed.gains.sigma1 = 6.0;
    changed.gains.k_n = 3.0;
    changed.gains.k_s = 0.5;
    let s = moving(&c);
    let mut a = Controller::new(c).unwrap();
    a.set_gains(changed.gains);
    assert_eq!(a.config().gains, changed.gains);
    let mut b = Controller::new(changed).unwrap();
    let mut d = Controller::new(c).unwrap();
    let (oa, ob, od) = (a.step(0.0, &s).unwrap(), b.step(0.0, &s).unwrap(), d.step(0.0, &s).unwrap());
    assert_eq!(bits(&oa), bits(&ob));
    assert_ne!(oa.tau, od.tau);
}

#[test]
fn accessors_return_the_law_s_own_objects() {
    let c = config();
    let ctrl = Controller::new(c).unwrap();
    assert_eq!(*ctrl.config(), c);
    assert_eq!(*ctrl.consistent_set(), ConsistentSet { inertia_floor_kgm2: 1e-3, mass_floor_kg: 1e-2 });
    // phi = L psi with L of the geometry: phi_4 = l1 h2 (Eq. 68 through the link data).
    let mut psi = VecQ::zeros();
    psi[idx::H2] = 1.0;
    let phi = ctrl.param_map().phi(&psi);
    assert!((phi[3] - c.geometry.link_lengths_m[0]).abs() < 1e-15, "{phi}");
    assert_eq!(ctrl.phi_hat(), ctrl.param_map().phi(&ctrl.psi_hat()));
    // The state out and back in is the identity.
    let st = ctrl.estimator_state();
    assert_eq!(st.psi_hat, <[f64; Q]>::try_from(ctrl.psi_hat().as_slice()).unwrap());
    assert_eq!(st.gamma_inv[7][7], 1.0 / 1000.0);
    assert_eq!(st.gamma_inv[0][0], 1.0 / 2.304);
    let mut other = Controller::new(c).unwrap();
    let mut moved = st;
    moved.psi_hat[idx::F1] = 3.0;
    moved.gamma_inv[1][1] = 7.0;
    other.restore_estimator(&moved).unwrap();
    assert_eq!(other.psi_hat()[idx::F1], 3.0);
    assert_eq!(other.gamma_inv()[(1, 1)], 7.0);
    // A refused state changes nothing.
    let mut bad = moved;
    bad.psi_hat[idx::F2] = -1.0;
    assert!(other.restore_estimator(&bad).is_err());
    assert_eq!(other.estimator_state(), moved);
}

#[test]
fn time_must_advance_and_be_finite() {
    let c = config();
    let s = near_start(&c);
    let mut ctrl = Controller::new(c).unwrap();
    assert_eq!(ctrl.step(f64::NAN, &s).unwrap_err(), ControlFault::TimeNotAdvancing);
    assert_eq!(ctrl.step(f64::INFINITY, &s).unwrap_err(), ControlFault::TimeNotAdvancing);
    ctrl.step(1.0, &s).unwrap();
    for t in [1.0, 0.999, f64::NAN, f64::INFINITY] {
        assert_eq!(ctrl.step(t, &s).unwrap_err(), ControlFault::TimeNotAdvancing, "t = {t}");
    }
    ctrl.step(1.0 + 1e-3, &s).unwrap();
    // Right after a re-sync the filters restart: a non-finite time is still refused.
    ctrl.resync(1.002, &s).unwrap();
    assert_eq!(ctrl.step(f64::NAN, &s).unwrap_err(), ControlFault::TimeNotAdvancing);
}

#[test]
fn non_finite_state_fields_are_named_and_singular_arms_refused() {
    let c = config();
    let good = moving(&c);
    let mut ctrl = Controller::new(c).unwrap();
    let cases: [(&str, fn(&mut ArmState)); 4] = [
        ("theta", |s| s.theta[1] = f64::NAN),
        ("theta_dot", |s| s.theta_dot[2] = f64::INFINITY),
        ("x", |s| s.x[0] = f64::NAN),
        ("x_dot", |s| s.x_dot[1] = f64::NEG_INFINITY),
    ];
    for (name, spoil) in cases {
        let mut s = good;
        spoil(&mut s);
        assert_eq!(ctrl.step(0.0, &s).unwrap_err(), ControlFault::NonFiniteState(name));
        assert_eq!(ctrl.hold_step(0.0, &good.theta, &s).unwrap_err(), ControlFault::NonFiniteState(name));
    }
    // Stretched out (theta2 = theta3 = 0): J J^T singular (Remark 2).
    let straight = arm(&c, VecN::new(0.7, 0.0, 0.0), VecN::zeros());
    assert_eq!(ctrl.step(0.0, &straight).unwrap_err(), ControlFault::KinematicSingularity);
    ctrl.step(0.0, &good).unwrap();
}

/// The hold of crate::resync: tau = M_hat (k_p (theta_hold - theta) - k_v theta_dot) + N_hat.
#[test]
fn hold_step_is_the_joint_pd_with_the_estimated_model() {
    let c = config();
    let mut ctrl = Controller::new(c).unwrap();
    let mut psi = ctrl.estimator_state();
    psi.psi_hat = [0.1, 2.0, 0.3, 0.2, 1.5, 0.25, 0.12, 1.0, 2.0, 3.0];
    ctrl.restore_estimator(&psi).unwrap();
    let s = moving(&c);
    let hold = VecN::new(1.0, 1.0, 2.0);
    let out = ctrl.hold_step(3.0, &hold, &s).unwrap();
    let phi = ctrl.phi_hat();
    let b = Basis::at(&s.theta);
    let (kp, kv) = (4.0 * 8.0, 4.0 + 8.0);
    let accel = (hold - s.theta) * kp - s.theta_dot * kv;
    let want: VecN = b.inertia(&phi) * accel + b.nonlinear(&phi, &s.theta_dot);
    assert!((out.tau - want).amax() <= 1e-12 * want.amax(), "tau = {}, want {want}", out.tau);
    let t = &out.telemetry;
    assert_eq!(t.t_s, 3.0);
    assert_eq!(t.x_d, c.geometry.forward(&hold));
    assert_eq!(t.e, c.geometry.forward(&hold) - s.x);
    let st = c.limits.subtask(&s.theta, c.gains.k_y);
    assert_eq!((t.beta, t.y_a), (st.beta, st.y_a));
    assert_eq!((t.z, t.y, t.p), (VecN::zeros(), VecM::zeros(), VecN::zeros()));
    assert_eq!(t.phi_hat, phi);
    assert!(!t.projection_active);
    // Holding does not run the estimator.
    assert_eq!(ctrl.estimator_state(), psi);
    // A non-finite model gives the fault, not a torque.
    let fast = arm(&c, s.theta, VecN::new(1e200, 1e200, 1e200));
    assert_eq!(ctrl.hold_step(3.0, &hold, &fast).unwrap_err(), ControlFault::NonFiniteTorque);
}

#[test]
fn a_non_finite_torque_is_a_fault_and_changes_nothing() {
    let c = config();
    let mut ctrl = Controller::new(c).unwrap();
    let fast = arm(&c, VecN::new(0.9, 1.1, 2.4), VecN::new(1e160, -1e160, 1e160));
    let before = ctrl.estimator_state();
    match ctrl.step(0.0, &fast) {
        Err(ControlFault::NonFiniteTorque) => {}
        other => panic!("{other:?}"),
    }
    assert_eq!(ctrl.estimator_state(), before);
}

#[test]
fn the_path_origin_is_set_at_the_first_tick_and_can_be_restored() {
    let c = config();
    let s = near_start(&c);
    let mut ctrl = Controller::new(c).unwrap();
    assert_eq!(ctrl.path_origin(), None);
    ctrl.step(2.0, &s).unwrap();
    let o = ctrl.path_origin().unwrap();
    assert_eq!(o.t0_s, 2.0);
    assert_eq!(VecM::from(o.start_m), s.x);
    // A restarted law resumes that path: its x_d at run time t is the path's x_d(t - t0).
    let mut again = Controller::new(c).unwrap();
    again.set_path_origin(rtarm_control::controller::PathOrigin { t0_s: 1.5, start_m: [0.1, 0.6] });
    again.resync(2.0, &s).unwrap();
    let out = again.step(2.0, &s).unwrap();
    let path = rtarm_control::trajectory::Trajectory::new(&c.trajectory, VecM::new(0.1, 0.6));
    let blend = again.blend().copied();
    let (xp, _, _) = path.at(0.5);
    // At the re-sync the transition starts at the measured state: x_d = x.
    assert!((out.telemetry.x_d - s.x).amax() <= 1e-12, "x_d = {}, x = {}", out.telemetry.x_d, s.x);
    assert!(blend.is_some());
    assert!((xp - s.x).amax() > 1e-3);
    assert_eq!(again.path_origin().unwrap().t0_s, 1.5);
}

#[test]
fn a_configured_hold_and_a_non_finite_state_refuse_the_resync() {
    let mut c = config();
    let s = near_start(&c);
    let mut ctrl = Controller::new(c).unwrap();
    ctrl.step(0.0, &s).unwrap();
    let mut bad = s;
    bad.x[0] = f64::NAN;
    assert_eq!(ctrl.resync(0.5, &bad), Err(rtarm_control::ResyncRefusal::NonFiniteState));
    assert_eq!(ctrl.resync(f64::NAN, &s), Err(rtarm_control::ResyncRefusal::NonFiniteState));
    assert!(ctrl.resync(0.5, &s).is_ok());
    c.resync.on_resync = rtarm_control::OnResync::Hold;
    let mut held = Controller::new(c).unwrap();
    held.step(0.0, &s).unwrap();
    assert_eq!(held.resync(0.5, &s), Err(rtarm_control::ResyncRefusal::Configured));
}

/// Gamma(t0) = I_9 on phi is the information L^T L on psi plus `null-space-information`
/// on null(L): for psi in null(L), psi^T G psi = w |psi|^2; for psi orthogonal to it,
/// psi^T G psi = |L psi|^2.
#[test]
fn the_paper_phi_identity_information() {
    let mut c = config();
    c.estimator.gamma0 = Gamma0::PaperPhiIdentity { null_space_information: 7.0 };
    let ctrl = Controller::new(c).unwrap();
    let g = *ctrl.gamma_inv();
    let l = ctrl.param_map().l;
    let ltl: MatQ = l.transpose() * l;
    let eig = ltl.symmetric_eigen();
    let scale = eig.eigenvalues.max();
    let mut nulls = 0;
    for k in 0..Q {
        let v: VecQ = eig.eigenvectors.column(k).into();
        let q = v.dot(&(g * v));
        if eig.eigenvalues[k] < 1e-10 * scale {
            nulls += 1;
            assert!((q - 7.0).abs() < 1e-9, "null direction {k}: {q}");
        } else {
            assert!((q - (l * v).norm_squared()).abs() < 1e-9 * scale, "direction {k}: {q}");
        }
    }
    assert_eq!(nulls, 2);
    assert!((g - g.transpose()).amax() < 1e-12);
    // Links of 50, 40, 30 m: L^T L of scale 2.8e7, whose null eigenvalues are round-off
    // (~5e-15): they are told from the others (>= 0.99) by 1e-10 of that scale.
    let mut long = c;
    long.geometry.link_lengths_m = [50.0, 40.0, 30.0];
    let ctrl = Controller::new(long).unwrap();
    let (g, l) = (*ctrl.gamma_inv(), ctrl.param_map().l);
    let ltl: MatQ = l.transpose() * l;
    let eig = ltl.symmetric_eigen();
    let scale = eig.eigenvalues.max();
    assert!(scale > 1e7, "scale {scale}");
    let mut nulls = 0;
    for k in 0..Q {
        if eig.eigenvalues[k] < 1e-10 * scale {
            nulls += 1;
            let v: VecQ = eig.eigenvectors.column(k).into();
            assert!((v.dot(&(g * v)) - 7.0).abs() < 1e-6, "null direction {k}: {}", v.dot(&(g * v)));
        }
    }
    assert_eq!(nulls, 2);
    // The link-data diagonal: Gamma(t0)^-1 = diag(1 / gamma_i).
    let d = Controller::new(config()).unwrap();
    let want = MatQ::from_diagonal(&VecQ::from_column_slice(&[2.304, 90.0, 14.4, 2.304, 90.0, 14.4, 2.304, 1000.0, 1000.0, 1000.0]).map(|v| 1.0 / v));
    assert_eq!(*d.gamma_inv(), want);
}

/// The telemetry of a tick against its definitions: x_d and e (Eq. 17) on the path of
/// controller-notes 8 anchored at x(t0), y = r - (1/alpha) J z (Eq. 41) with r = edot +
/// sigma1 e (Eq. 37), p = (I - J+J)(g - thetadot) - (1/alpha)(I - J+J) z (Eqs. 49, 52) with
/// g = -k_s J_s^T y_a (Eq. 60), beta and y_a (Eq. 56), phi_hat = L psi_hat before the tick.
#[test]
fn telemetry_signals_follow_their_equations() {
    let c = config();
    let (alpha, sigma1, k_s) = (c.gains.alpha, c.gains.sigma1, c.gains.k_s);
    let mut ctrl = Controller::new(c).unwrap();
    let mut s = moving(&c);
    let (t0, period) = (0.25, 1e-3);
    let path = rtarm_control::trajectory::Trajectory::new(&c.trajectory, s.x);
    for k in 0..40 {
        let t = t0 + k as f64 * period;
        let phi_before = ctrl.phi_hat();
        let out = ctrl.step(t, &s).unwrap();
        let tm = &out.telemetry;
        let (x_d, x_d_dot, _) = path.at(t - t0);
        assert_eq!(tm.t_s, t);
        assert!((tm.x_d - x_d).amax() <= 1e-15, "tick {k}: x_d");
        assert!((tm.e - (x_d - s.x)).amax() <= 1e-15, "tick {k}: e");
        let kin = c.geometry.kinematics(&s.theta, &s.theta_dot).unwrap();
        let r = (x_d_dot - s.x_dot) + (x_d - s.x) * sigma1;
        let y = r - kin.j * tm.z / alpha;
        assert!((tm.y - y).amax() <= 1e-12 * (1.0 + y.amax()), "tick {k}: y = {}, want {y}", tm.y);
        let st = c.limits.subtask(&s.theta, c.gains.k_y);
        assert_eq!((tm.beta, tm.y_a), (st.beta, st.y_a));
        let g = st.j_s * (-k_s * st.y_a);
        let p = kin.null_proj * (g - s.theta_dot) - kin.null_proj * tm.z / alpha;
        assert!((tm.p - p).amax() <= 1e-12 * (1.0 + p.amax()), "tick {k}: p = {}, want {p}", tm.p);
        assert_eq!(tm.phi_hat, phi_before);
        if k > 0 {
            // (|z| reaches 0.23 by tick 39.)
            assert!(tm.z.amax() > 1e-6, "tick {k}: z = {}: too small to tell y from r", tm.z);
        }
        s = arm(&c, s.theta + s.theta_dot * period, s.theta_dot);
    }
}

/// After a re-sync the desired (x_d, xdot_d, xddot_d) is the path plus the transition
/// (crate::resync). With the arm at rest and no torque applied, Y_f = 0, tau_f = 0, so
/// z = 0, the estimate stays and Eq. (26) reduces to
/// tau = M_hat (J+ (xddot_d + k_v edot + k_p e) + k_n (I - J+J) g) (Jdot = 0, J_phi = 0,
/// N_hat = 0, u2 = 0, gdot = 0 at thetadot = 0), computed here along the transition.
#[test]
fn after_a_resync_the_law_follows_path_plus_transition() {
    let c = config();
    let g = c.gains;
    let rest = arm(&c, VecN::new(0.6, 0.7, 3.1), VecN::zeros());
    let mut ctrl = Controller::new(c).unwrap();
    let origin = rtarm_control::controller::PathOrigin { t0_s: 1.0, start_m: [rest.x[0] + 0.01, rest.x[1] - 0.02] };
    ctrl.set_path_origin(origin);
    let t_r = 3.0;
    ctrl.resync(t_r, &rest).unwrap();
    let blend = *ctrl.blend().expect("a transition is planned");
    let path = rtarm_control::trajectory::Trajectory::new(&c.trajectory, VecM::from(origin.start_m));
    let psi = ctrl.psi_hat();
    let phi = ctrl.phi_hat();
    let kin = c.geometry.kinematics(&rest.theta, &rest.theta_dot).unwrap();
    let m_hat = Basis::at(&rest.theta).inertia(&phi);
    let st = c.limits.subtask(&rest.theta, g.k_y);
    let g_vec = st.j_s * (-g.k_s * st.y_a);
    let mut checked = 0;
    for t in [t_r, t_r + 0.05, t_r + 0.3, t_r + 0.7, t_r + blend.duration_s() * 0.9, t_r + blend.duration_s() + 0.5] {
        let out = ctrl.step(t, &rest).unwrap();
        ctrl.set_applied_torque(VecN::zeros());
        let (mut x_d, mut xd_dot, mut xd_ddot) = path.at(t - origin.t0_s);
        if let Some((b, bd, bdd)) = blend.at(t) {
            x_d += b;
            xd_dot += bd;
            xd_ddot += bdd;
            checked += 1;
        }
        assert_eq!(out.telemetry.z, VecN::zeros(), "t = {t}");
        if t == t_r {
            // The transition starts at the measured state: x_d = x, xdot_d = xdot (y = r = 0).
            assert!((out.telemetry.x_d - rest.x).amax() <= 1e-14, "x_d(t_r) = {}, x = {}", out.telemetry.x_d, rest.x);
            assert!(out.telemetry.y.amax() <= 1e-14, "y(t_r) = {}", out.telemetry.y);
        }
        assert!((out.telemetry.x_d - x_d).amax() <= 1e-14, "t = {t}: x_d = {}, want {x_d}", out.telemetry.x_d);
        let (e, e_dot) = (x_d - rest.x, xd_dot - rest.x_dot);
        assert!((out.telemetry.y - (e_dot + e * g.sigma1)).amax() <= 1e-14, "t = {t}: y = r");
        let u1 = xd_ddot + e_dot * g.k_v() + e * g.k_p();
        let want: VecN = m_hat * (kin.j_pinv * u1 + kin.null_proj * g_vec * g.k_n);
        assert!((out.tau - want).amax() <= 1e-9 * want.amax(), "t = {t}: tau = {}, want {want}", out.tau);
    }
    assert_eq!(checked, 5);
    // z = 0 throughout: the estimate did not move.
    assert_eq!(ctrl.psi_hat(), psi);
    assert!(ctrl.blend().is_none(), "the transition is over");
}
