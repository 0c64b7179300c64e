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

/// A property of the information-form update (Eq. 47 adds T W^T W >= 0 and symmetrises) for
/// any W: this guards the update's form, not the estimator's regressor (see
/// `estimator_regressor_w_predicts_z_from_the_true_parameters` for that).
#[test]
fn information_form_update_keeps_gamma_symmetric_positive_definite_and_non_increasing() {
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

/// A property of the projection of Remark 4 (every estimate lies in the consistent set, where
/// M_hat >= the inertia floor by construction): this guards the projection, not the law.
#[test]
fn projection_keeps_m_hat_above_the_inertia_floor() {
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
    let (mut prev_v, mut v0, mut v_end): (Option<f64>, f64, f64) = (None, f64::NAN, f64::NAN);
    let mut worst = 0.0f64;
    let tr = runner::run_with(&s, |c, _| {
        let d = c.psi_hat() - psi_star;
        let v = 0.5 * (c.gamma_inv() * d).dot(&d);
        match prev_v {
            Some(p) => worst = worst.max((v - p) / p.max(1e-300)),
            None => v0 = v,
        }
        prev_v = Some(v);
        v_end = v;
    })
    .unwrap();
    assert!(tr.fault.is_none());
    eprintln!("largest relative one-tick increase of V over 45 s: {worst:.3e}; V from {v0:.4e} to {v_end:.4e}");
    // Measured: exactly 0 (V never rises in a tick). The bound is round-off: 1e-12 relative.
    assert!(worst <= 1e-12, "V increased by a relative {worst:.3e} in one tick");
    assert!(v_end <= v0 * (1.0 + 1e-12), "V rose over the run: {v0:e} -> {v_end:e}");
    assert!(v_end < 0.5 * v0, "V must fall over the run: {v0:e} -> {v_end:e}");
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


// ---------------------------------------------------------------------------------------------
// From starts away from the truth: every term of the law that multiplies z is exercised (from
// the true phi, z is only filter round-off and a law without u_aux, or with a wrong J_dot z or
// M_hat_dot z term, passes the checks above).
// ---------------------------------------------------------------------------------------------

const RATES_HZ: [f64; 4] = [1000.0, 2000.0, 4000.0, 8000.0];

/// The paper scenario from phi_hat(t0) = 0 (as printed in Section 7) or from initial link data
/// 2 psi (twice the plant's: M_hat != M from the first tick on).
fn away_start(double_truth: bool) -> rtarm_scenario::scenario::Scenario {
    let mut s = common::scenario("paper-ks2");
    if double_truth {
        let psi = s.plant.links.psi();
        for (v, p) in s.controller.estimator.initial_link_data.iter_mut().zip(psi.iter()) {
            *v = 2.0 * p;
        }
    }
    s
}

/// Eq. (45) deviation as in `eq45_deviation`, from the given scenario.
fn eq45_from(s0: &rtarm_scenario::scenario::Scenario, rate_hz: f64) -> f64 {
    let mut s = s0.clone();
    s.controller.rate_hz = rate_hz;
    s.duration_s = 0.5;
    let tr = runner::run(&s).unwrap();
    assert!(tr.fault.is_none(), "{:?}", tr.fault);
    let y0 = tr.samples[0].telemetry.y;
    let sigma2 = s.controller.gains.sigma2;
    tr.samples.iter().map(|smp| (smp.telemetry.y - y0 * (-sigma2 * smp.telemetry.t_s).exp()).norm()).fold(0.0, f64::max)
}

/// Eq. (D5): max ||p|| over the first 2 s (p(t0) = 0: grad beta = 0 at theta(t0)).
fn d5_from(s0: &rtarm_scenario::scenario::Scenario, rate_hz: f64) -> f64 {
    let mut s = s0.clone();
    s.controller.rate_hz = rate_hz;
    s.duration_s = 2.0;
    let tr = runner::run(&s).unwrap();
    assert!(tr.fault.is_none(), "{:?}", tr.fault);
    assert!(tr.samples[0].telemetry.p.norm() < 1e-15);
    tr.samples.iter().map(|smp| smp.telemetry.p.norm()).fold(0.0, f64::max)
}

/// Checks a discretisation error measured at `RATES_HZ` against its levels (each bound 1.5x the
/// value measured on this code) and its shrink with the period: the observed order between
/// 4 and 8 kHz at least 0.9 and between 2 and 8 kHz at least 0.85 (a term of the law that is
/// wrong gives an error that does not vanish: order ~0).
fn assert_levels_and_order(what: &str, got: [f64; 4], measured: [f64; 4]) {
    eprintln!("{what}: {got:?} at {RATES_HZ:?} Hz");
    for ((g, m), r) in got.iter().zip(measured).zip(RATES_HZ) {
        assert!(*g <= 1.5 * m, "{what} at {r} Hz: {g:.4e} above 1.5 x the measured {m:.4e}");
    }
    let order = |a: f64, b: f64, ratio: f64| (a / b).ln() / ratio.ln();
    let (o48, o28) = (order(got[2], got[3], 2.0), order(got[1], got[3], 4.0));
    eprintln!("{what}: observed order {o48:.3} (4 -> 8 kHz), {o28:.3} (2 -> 8 kHz)");
    assert!(o48 >= 0.9, "{what} does not shrink with the period: order {o48:.3} between 4 and 8 kHz ({got:?})");
    assert!(o28 >= 0.85, "{what} does not shrink with the period: order {o28:.3} between 2 and 8 kHz ({got:?})");
}

#[test]
fn eq45_from_phi_hat_zero_at_four_rates() {
    let s = away_start(false);
    let got = RATES_HZ.map(|r| eq45_from(&s, r));
    // Measured 2026-12-17: 3.094e-3, 1.825e-3, 1.005e-3, 5.298e-4 (||y(t0)|| = 0.05).
    assert_levels_and_order("Eq. 45 deviation from phi_hat(t0) = 0", got, [3.094e-3, 1.825e-3, 1.005e-3, 5.298e-4]);
}

#[test]
fn eq45_from_twice_the_true_link_data_at_four_rates() {
    // Eq. (45) holds for any invertible M_hat: here M_hat != M from the start.
    let s = away_start(true);
    let got = RATES_HZ.map(|r| eq45_from(&s, r));
    // Measured 2026-12-17: 6.989e-1, 3.920e-1, 2.023e-1, 1.022e-1 (large: the start-up burst
    // of a far start, issue "robust starts"; the order is what the theorem guarantees).
    assert_levels_and_order("Eq. 45 deviation from 2 psi", got, [6.989e-1, 3.920e-1, 2.023e-1, 1.022e-1]);
}

#[test]
fn eqd5_from_phi_hat_zero_at_four_rates() {
    let s = away_start(false);
    let got = RATES_HZ.map(|r| d5_from(&s, r));
    // Measured 2026-12-17: 2.624e-1 (the 1 kHz torque burst, docs/controller.md), 1.292e-2,
    // 6.488e-3, 3.274e-3.
    assert_levels_and_order("Eq. D5 max ||p|| from phi_hat(t0) = 0", got, [2.624e-1, 1.292e-2, 6.488e-3, 3.274e-3]);
}

#[test]
fn eqd5_from_twice_the_true_link_data_at_four_rates() {
    let s = away_start(true);
    let got = RATES_HZ.map(|r| d5_from(&s, r));
    // Measured 2026-12-17: 1.478, 9.019e-1, 4.869e-1, 2.506e-1.
    assert_levels_and_order("Eq. D5 max ||p|| from 2 psi", got, [1.478, 9.019e-1, 4.869e-1, 2.506e-1]);
}

/// Largest ||z - W (psi* - psi_hat)|| with W the regressor the estimator itself used at that
/// tick (`Controller::last_regressor`, W = M_hat^-1 Y_f L) and psi* the plant's truth (a
/// consistent equivalent): Eq. (34) in link-data coordinates. Returns (over the run, over
/// t > 1 s), from phi_hat(t0) = 0, 5 s at `rate_hz`.
fn w_deviation(rate_hz: f64) -> (f64, f64) {
    let mut s = common::scenario("paper-ks2");
    s.controller.rate_hz = rate_hz;
    s.duration_s = 5.0;
    let (_, ctrl) = runner::build(&s).unwrap();
    let psi_star = consistent_equivalent(&s, ctrl.consistent_set());
    // psi_hat used at a tick = the estimate after the tick before (at the first, the initial one).
    let mut psi_used = ctrl.psi_hat();
    let (mut worst, mut late) = (0.0f64, 0.0f64);
    let tr = runner::run_with(&s, |c, smp| {
        let d = (smp.telemetry.z - c.last_regressor() * (psi_star - psi_used)).norm();
        worst = worst.max(d);
        if smp.telemetry.t_s > 1.0 {
            late = late.max(d);
        }
        psi_used = c.psi_hat();
    })
    .unwrap();
    assert!(tr.fault.is_none());
    (worst, late)
}

#[test]
fn estimator_regressor_w_predicts_z_from_the_true_parameters() {
    // A W without M_hat^-1, or with a wrong column, or a psi_hat that is not the one z was
    // formed with, fails this: z = M_hat^-1 (tau_f - Y_f phi_hat) = W (psi* - psi_hat) exactly
    // in continuous time (Eq. 34 with phi = L psi*), so the deviation is the filters'
    // discretisation.
    let got = RATES_HZ.map(w_deviation);
    let all = got.map(|g| g.0);
    let late = got.map(|g| g.1);
    eprintln!("z - W psi_tilde: worst {all:?}, after 1 s {late:?} at {RATES_HZ:?} Hz (max ||z|| ~ 1.07)");
    // Measured 2026-12-17 (over the run): 7.804e-2 (the 1 kHz burst), 1.066e-3, 2.370e-4,
    // 5.562e-5; after 1 s: 3.488e-3, 9.873e-4, 2.356e-4, 5.562e-5. Bounds 1.5x.
    let measured_all = [7.804e-2, 1.066e-3, 2.370e-4, 5.562e-5];
    let measured_late = [3.488e-3, 9.873e-4, 2.356e-4, 5.562e-5];
    for k in 0..4 {
        assert!(all[k] <= 1.5 * measured_all[k], "at {} Hz: {:.4e} above 1.5 x {:.4e}", RATES_HZ[k], all[k], measured_all[k]);
        assert!(late[k] <= 1.5 * measured_late[k], "after 1 s at {} Hz: {:.4e} above 1.5 x {:.4e}", RATES_HZ[k], late[k], measured_late[k]);
    }
    // Second order in the period here (ratio ~4.3 per halving); at least first order asserted.
    assert_first_order(all[1], all[3], "z - W psi_tilde, 2 -> 8 kHz (a 4x shorter period)");
}
