//! Physical invariants of the simulated plant (Eq. 68 integrated by `Plant::step`,
//! classical RK4, torque held over the control period):
//!
//! * no friction, no torque: kinetic energy is conserved (controller-notes 1), up
//!   to the integration error;
//! * friction 8 N m s, no torque: kinetic energy decreases at every tick, at least
//!   as fast as the dissipation bound allows;
//! * the integration error is fourth order in the substep;
//! * a non-finite torque is refused and leaves the state untouched.

use rtarm_model::{ArmGeometry, LinkDataSet, VecN};
use rtarm_plant_sim::{IntegratorConfig, Plant, PlantFault, PlantState};

/// One 1 kHz control period.
const DT_S: f64 = 1e-3;

fn theta0() -> VecN {
    VecN::new(0.5, 0.5, 3.3)
}

fn theta_dot0() -> VecN {
    VecN::new(1.0, -0.5, 0.8)
}

fn frictionless() -> LinkDataSet {
    let mut links = LinkDataSet::paper();
    for l in links.links.iter_mut() {
        l.friction_nms = 0.0;
    }
    links
}

fn plant(links: &LinkDataSet, substeps: u32) -> Plant {
    Plant::new(ArmGeometry::PAPER, links, IntegratorConfig { substeps }, theta0(), theta_dot0()).expect("valid plant")
}

fn energy(p: &Plant, s: &PlantState) -> f64 {
    p.dynamics().kinetic_energy(&s.theta, &s.theta_dot)
}

/// Without friction and torque, (1/2) theta_dot^T M theta_dot is a constant of
/// motion. 10 s at 1 kHz, 4 RK4 substeps: measured max |E - E0| / E0 = 4.3e-12
/// (E0 = 0.529 J; 1 substep: 1.1e-9, 2: 6.8e-11, 8: 3.0e-13). Bound: 2e-11.
#[test]
fn frictionless_free_motion_conserves_kinetic_energy() {
    const BOUND: f64 = 2e-11;
    let mut p = plant(&frictionless(), 4);
    let e0 = energy(&p, &p.state());
    assert!(e0 > 0.1, "initial kinetic energy {e0}");
    let mut drift: f64 = 0.0;
    for _ in 0..10_000 {
        let s = p.step(&VecN::zeros(), DT_S).expect("step");
        drift = drift.max((energy(&p, &s) - e0).abs() / e0);
    }
    let s = p.state();
    println!("max relative kinetic-energy drift over 10 s: {drift:.3e}");
    assert!((s.t_s - 10.0).abs() < 1e-9, "t = {}", s.t_s);
    // The arm really moved (the check is not vacuous): measured, joint 1 turned by 6.16 rad.
    assert!((s.theta - theta0()).amax() > 5.0, "theta(10 s) = {:?}", s.theta);
    assert!(drift < BOUND, "relative kinetic-energy drift {drift:e} exceeds {BOUND:e}");
}

/// With viscous friction f = 8 N m s and tau = 0, dE/dt = -f |theta_dot|^2 < 0, so E
/// must fall at every tick. Also E(t) <= E0 exp(-2 f t / lambda_max(M)) with
/// lambda_max(M) <= max_theta tr M = phi1 + phi2 + phi3 + 2 phi4 + 2 phi5 + 4 phi6
/// (at theta2 = theta3 = 0). Measured: the largest one-tick ratio E_{k+1}/E_k is
/// 0.9913 (the bound allows 0.9953), E(10 s) = 3.1e-39 J.
#[test]
fn friction_dissipates_kinetic_energy_every_tick() {
    let links = LinkDataSet::paper();
    let mut p = plant(&links, 4);
    let phi = p.phi();
    let f_min = phi[6].min(phi[7]).min(phi[8]);
    assert_eq!(f_min, 8.0);
    let max_trace = phi[0] + phi[1] + phi[2] + 2.0 * phi[3] + 2.0 * phi[4] + 4.0 * phi[5];
    let e0 = energy(&p, &p.state());
    let mut e_prev = e0;
    for k in 1..=10_000 {
        let s = p.step(&VecN::zeros(), DT_S).expect("step");
        let e = energy(&p, &s);
        assert!(e < e_prev, "kinetic energy rose at tick {k}: {e_prev:e} -> {e:e}");
        let bound = e0 * (-2.0 * f_min * s.t_s / max_trace).exp();
        assert!(e <= bound * (1.0 + 1e-9), "tick {k}: E = {e:e} above the dissipation bound {bound:e}");
        e_prev = e;
    }
    println!("kinetic energy after 10 s with friction: {e_prev:.3e} J (E0 = {e0:.4} J)");
}

/// Max over the run of the joint-state difference (theta and theta_dot, inf-norm)
/// between `substeps` and the 64-substep reference: 1 s at 1 kHz on the paper arm
/// (friction 8 N m s) with a constant torque [2, -1, 0.5] N m.
fn rk4_error(substeps: u32, reference: &[PlantState]) -> f64 {
    let tau = VecN::new(2.0, -1.0, 0.5);
    let mut p = plant(&LinkDataSet::paper(), substeps);
    reference
        .iter()
        .map(|r| {
            let s = p.step(&tau, DT_S).expect("step");
            (s.theta - r.theta).amax().max((s.theta_dot - r.theta_dot).amax())
        })
        .fold(0.0, f64::max)
}

/// RK4 is fourth order: doubling the substeps divides the error by about 2^4 = 16.
/// Measured against 64 substeps: errors 7.8e-6 (1), 4.1e-7 (2), 2.3e-8 (4), 1.4e-9 (8);
/// ratios 19.2, 17.5, 16.7. Asserted: ratio > 10 for 2 -> 4 and 4 -> 8.
#[test]
fn rk4_error_is_fourth_order_in_the_substep() {
    let tau = VecN::new(2.0, -1.0, 0.5);
    let mut reference_plant = plant(&LinkDataSet::paper(), 64);
    let reference: Vec<PlantState> = (0..1000).map(|_| reference_plant.step(&tau, DT_S).expect("step")).collect();
    let e2 = rk4_error(2, &reference);
    let e4 = rk4_error(4, &reference);
    let e8 = rk4_error(8, &reference);
    println!(
        "RK4 error vs 64 substeps: {e2:.3e} (2), {e4:.3e} (4), {e8:.3e} (8); ratios {:.2}, {:.2}",
        e2 / e4,
        e4 / e8
    );
    assert!(e2 / e4 > 10.0, "error ratio 2 -> 4 substeps: {} ({e2:e} / {e4:e})", e2 / e4);
    assert!(e4 / e8 > 10.0, "error ratio 4 -> 8 substeps: {} ({e4:e} / {e8:e})", e4 / e8);
    // The 1 kHz / 4-substep configuration is accurate in absolute terms too.
    assert!(e4 < 1e-7, "4-substep error {e4:e}");
}

/// A NaN (or infinite) torque is refused with `NonFiniteTorque` before anything is
/// integrated: state and time are unchanged, and the plant keeps working afterwards.
#[test]
fn non_finite_torque_is_refused_and_state_unchanged() {
    let mut p = plant(&LinkDataSet::paper(), 4);
    let mut twin = plant(&LinkDataSet::paper(), 4);
    let tau = VecN::new(0.3, -0.2, 0.1);
    p.step(&tau, DT_S).expect("step");
    twin.step(&tau, DT_S).expect("step");
    let before = p.state();
    for bad in [
        VecN::new(f64::NAN, 0.0, 0.0),
        VecN::new(0.0, f64::NAN, 0.0),
        VecN::new(0.0, 0.0, f64::INFINITY),
        VecN::new(f64::NEG_INFINITY, 1.0, 1.0),
    ] {
        assert_eq!(p.step(&bad, DT_S), Err(PlantFault::NonFiniteTorque), "torque {bad:?}");
        assert_eq!(p.state(), before, "state changed after refusing {bad:?}");
    }
    // The refused commands left no trace: the next valid step matches the twin's bit for bit.
    assert_eq!(p.step(&tau, DT_S), twin.step(&tau, DT_S));
}
