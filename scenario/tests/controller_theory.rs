//! The controller against the theorems of the paper, in closed loop with the
//! simulated plant (controller-notes 7).

mod common;

use nalgebra::SymmetricEigen;
use rtarm_scenario::runner;
use rtarm_model::{dynamics::Basis, MatN, MatQ, VecM};

/// A discretisation error e(T) = c T + O(T^2): between 1 kHz and 4 kHz the observed order
/// log4(e(1 ms) / e(0.25 ms)) must be at least 0.95 (a ratio of 3.73; exactly first order
/// gives 4, an error that does not vanish with the period - such as the printed sign of
/// Eq. 54 - gives about 1).
fn assert_first_order(e_1k: f64, e_4k: f64, what: &str) {
    let order = (e_1k / e_4k).ln() / 4f64.ln();
    eprintln!("{what}: observed order {order:.3}");
    assert!(order >= 0.95, "{what} is not first order in the period: {e_1k:.3e} at 1 kHz, {e_4k:.3e} at 4 kHz (order {order:.3})");
}

/// The paper scenario with the estimator started at (a consistent equivalent of) the true
/// phi, as in controller-notes 5 and 7: the checks of Eqs. (45) and (D5) then measure the
/// discretisation of the control law itself. (From phi_hat(t0) = 0 the adaptive transient
/// adds its own, larger discretisation error at 1 kHz; docs/controller.md reports it.)
fn true_start_scenario() -> rtarm_scenario::scenario::Scenario {
    let mut s = common::scenario("paper-ks2");
    let (_, ctrl) = runner::build(&s).unwrap();
    let psi = consistent_equivalent(&s, ctrl.consistent_set());
    s.controller.estimator.initial_link_data.copy_from_slice(psi.as_slice());
    s
}

/// Eq. (45): y(t) = y(t0) exp(-sigma2 t) for any invertible M_hat. Returns the largest
/// deviation ||y(t) - y(t0) exp(-sigma2 t)|| over [0, 0.5 s] at `rate_hz`.
fn eq45_deviation(rate_hz: f64) -> (f64, VecM) {
    let mut s = true_start_scenario();
    s.controller.rate_hz = rate_hz;
    s.duration_s = 0.5;
    let tr = runner::run(&s).unwrap();
    assert!(tr.fault.is_none());
    let y0 = tr.samples[0].telemetry.y;
    let sigma2 = s.controller.gains.sigma2;
    let dev = tr
        .samples
        .iter()
        .map(|smp| (smp.telemetry.y - y0 * (-sigma2 * smp.telemetry.t_s).exp()).norm())
        .fold(0.0, f64::max);
    (dev, y0)
}

#[test]
fn eq45_y_decays_exponentially_and_error_is_first_order_in_period() {
    let (dev_1k, y0) = eq45_deviation(1000.0);
    let (dev_4k, _) = eq45_deviation(4000.0);
    // y(t0) = r(t0) = edot(t0) = xdot_d(0) = [0, 0.05] (x_d(t0) = x(t0), at rest).
    assert!((y0 - VecM::new(0.0, 0.05)).norm() < 1e-15, "y(t0) = {y0:?}");
    eprintln!("Eq. 45 max deviation over [0, 0.5 s]: {dev_1k:.3e} at 1 kHz, {dev_4k:.3e} at 4 kHz");
    // A discretisation error: small against ||y(t0)|| and shrinking at least as fast as the
    // period (4x shorter period => at least 4x smaller deviation).
    assert!(dev_1k < 0.2 * 0.05, "deviation at 1 kHz {dev_1k} against ||y(t0)|| = 0.05");
    assert_first_order(dev_1k, dev_4k, "Eq. 45 deviation");
}

/// Eq. (D5): p(t) = p(t0) exp(-k_n t) with p(t0) = 0 here (grad beta = 0 at theta(t0)),
/// so p is a pure discretisation error. Max ||p|| over the first 2 s.
fn max_p(rate_hz: f64) -> f64 {
    let mut s = true_start_scenario();
    s.controller.rate_hz = rate_hz;
    s.duration_s = 2.0;
    let tr = runner::run(&s).unwrap();
    assert!(tr.fault.is_none());
    assert!(tr.samples[0].telemetry.p.norm() < 1e-15, "p(t0) = {:?}", tr.samples[0].telemetry.p);
    tr.samples.iter().map(|smp| smp.telemetry.p.norm()).fold(0.0, f64::max)
}

#[test]
fn eqd5_null_space_error_is_discretisation_level_and_first_order() {
    let p_1k = max_p(1000.0);
    let p_4k = max_p(4000.0);
    eprintln!("Eq. D5 max ||p|| over [0, 2 s]: {p_1k:.3e} at 1 kHz, {p_4k:.3e} at 4 kHz");
    // controller-notes 5: the printed sign gives ~1.9e-2 at both rates; the corrected law
    // is at discretisation level and shrinks at least linearly with the period.
    assert!(p_1k < 0.1, "||p|| at 1 kHz {p_1k}");
    assert_first_order(p_1k, p_4k, "Eq. D5 ||p||");
}

#[test]
fn gamma_stays_symmetric_positive_definite_and_never_increases() {
    let mut s = common::scenario("paper-ks2");
    s.duration_s = 3.0;
    let mut prev: Option<MatQ> = None;
    let mut ticks = 0;
    let tr = runner::run_with(&s, |c, _| {
        let gi = *c.gamma_inv();
        // Symmetric (exactly: the update symmetrises) and positive definite.
        assert_eq!(gi, gi.transpose());
        let eig = SymmetricEigen::new(gi);
        assert!(eig.eigenvalues.min() > 0.0, "Gamma^-1 not positive definite: {:?}", eig.eigenvalues);
        if let Some(p) = prev {
            // Gamma never increases <=> Gamma^-1 never decreases: Gamma^-1(k+1) - Gamma^-1(k) >= 0.
            let d = SymmetricEigen::new(gi - p).eigenvalues.min();
            let scale = gi.norm();
            assert!(d >= -1e-12 * scale, "Gamma^-1 decreased: min eig of increment {d}, scale {scale}");
        }
        prev = Some(gi);
        ticks += 1;
    })
    .unwrap();
    assert!(tr.fault.is_none());
    assert_eq!(ticks, 3001);
}

/// Largest ||z - M_hat^-1 Y_f (phi - phi_hat)|| over the run, relative to the largest ||z||,
/// at `rate_hz` (Eq. 34; equivalently tau_f = Y_f phi, Eq. A3).
fn eq34_deviation(rate_hz: f64) -> f64 {
    let mut s = common::scenario("paper-ks2");
    s.controller.rate_hz = rate_hz;
    s.duration_s = 5.0;
    let phi = runner::build(&s).unwrap().0.phi();
    let (mut worst, mut z_max) = (0.0f64, 0.0f64);
    let tr = runner::run_with(&s, |c, smp| {
        let th = smp.plant.theta;
        let (y_f, _) = c.filtered(&th, &smp.plant.theta_dot);
        let m_hat = Basis::at(&th).inertia(&smp.telemetry.phi_hat);
        let predicted = m_hat.cholesky().unwrap().solve(&(y_f * (phi - smp.telemetry.phi_hat)));
        worst = worst.max((smp.telemetry.z - predicted).norm());
        z_max = z_max.max(smp.telemetry.z.norm());
    })
    .unwrap();
    assert!(tr.fault.is_none());
    worst / z_max
}

#[test]
fn eq34_prediction_error_matches_parameter_error() {
    // With the true phi known to the test: z = M_hat^-1 Y_f (phi - phi_hat) (Eq. 34), up to
    // the filters' discretisation, which must shrink with the period.
    let d_1k = eq34_deviation(1000.0);
    let d_4k = eq34_deviation(4000.0);
    eprintln!("Eq. 34: worst deviation relative to max ||z||: {d_1k:.3e} at 1 kHz, {d_4k:.3e} at 4 kHz");
    assert!(d_1k < 5e-2, "z deviates from M_hat^-1 Y_f phi_tilde by {d_1k:.3e} of max ||z||");
    assert_first_order(d_1k, d_4k, "Eq. 34 deviation");
}

#[test]
fn m_hat_never_singular_and_bounded_below_by_the_inertia_floor() {
    // On the consistent set, M_hat >= I_min [[3,2,1],[2,2,1],[1,1,1]], whose smallest
    // eigenvalue is 0.3080 I_min (controller-notes 6).
    let s = common::scenario("paper-ks2");
    let imin = s.controller.estimator.inertia_floor_kgm2;
    let k = MatN::new(3.0, 2.0, 1.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0);
    let floor = SymmetricEigen::new(k).eigenvalues.min() * imin;
    assert!((floor / imin - 0.3080).abs() < 1e-4);
    let mut min_eig = f64::INFINITY;
    let tr = runner::run_with(&s, |_, smp| {
        let m_hat = Basis::at(&smp.plant.theta).inertia(&smp.telemetry.phi_hat);
        min_eig = min_eig.min(SymmetricEigen::new(m_hat).eigenvalues.min());
    })
    .unwrap();
    assert!(tr.fault.is_none());
    eprintln!("smallest eigenvalue of M_hat over the run: {min_eig:.4e} (floor {floor:.4e})");
    assert!(min_eig >= floor * (1.0 - 1e-9), "M_hat eigenvalue {min_eig} below the guaranteed {floor}");
}

#[test]
fn least_squares_lyapunov_function_never_increases_in_link_data_metric() {
    // V = 1/2 (psi_hat - psi*)^T Gamma^-1 (psi_hat - psi*) for a consistent psi* that
    // reproduces the true phi (Appendix C). psi* is the plant's link data moved along
    // null(L) into the consistent set (controller-notes 6).
    let s = common::scenario("paper-ks2");
    let (plant, ctrl) = runner::build(&s).unwrap();
    let set = *ctrl.consistent_set();
    let psi_star = consistent_equivalent(&s, &set);
    assert!(set.contains_strictly(&psi_star));
    let l = ctrl.param_map().l;
    assert!((l * psi_star - plant.phi()).norm() < 1e-12);
    let mut prev_v: Option<f64> = None;
    let mut worst = 0.0f64;
    let mut s_short = s.clone();
    s_short.duration_s = 10.0;
    runner::run_with(&s_short, |c, _| {
        let d = c.psi_hat() - psi_star;
        let v = 0.5 * (c.gamma_inv() * d).dot(&d);
        if let Some(p) = prev_v {
            worst = worst.max((v - p) / p.max(1e-300));
        }
        prev_v = Some(v);
    })
    .unwrap();
    eprintln!("largest relative one-tick increase of V: {worst:.3e}");
    // V can rise only by the filters' discretisation error (z is not exactly W phi_tilde).
    assert!(worst <= 1e-3, "V increased by a relative {worst:.3e} in one tick");
}

/// The paper arm's link data, with the two free directions of null(L) used to make every
/// link's rotational inertia at least I_min (controller-notes 6: m3 up to h3^2/(J3 - I_min),
/// then J2, h2 follow from phi2, phi4, then m2 from link 2's cone, J1 from phi1).
fn consistent_equivalent(s: &rtarm_scenario::scenario::Scenario, set: &rtarm_control::ConsistentSet) -> rtarm_model::VecQ {
    use rtarm_model::params::idx::*;
    let [l1, l2, _] = s.controller.geometry.link_lengths_m;
    let psi = s.plant.links.psi();
    let phi = rtarm_model::ParamMap::new(&s.controller.geometry).phi(&psi);
    let imin = 2.0 * set.inertia_floor_kgm2; // strictly inside
    let mut x = psi;
    x[J3] = phi[2];
    x[H3] = phi[4] / l1;
    x[M3] = x[H3] * x[H3] / (x[J3] - imin);
    x[J2] = phi[1] - l2 * l2 * x[M3] - x[J3];
    x[H2] = (phi[3] - l1 * l2 * x[M3]) / l1;
    x[M2] = x[H2] * x[H2] / (x[J2] - imin);
    x[J1] = phi[0] - l1 * l1 * x[M2] - x[J2] - (l1 * l1 + l2 * l2) * x[M3] - x[J3];
    x
}

