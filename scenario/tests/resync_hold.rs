//! The hold of rtarm_control::resync in closed loop with the plant integrator:
//! `on-resync = "hold"` refuses every re-sync, and the hold (a joint PD with the
//! estimated model, Eq. 38's gains) brings the arm to rest at the held angles.

use rtarm_control::{OnResync, ResyncRefusal};
use rtarm_scenario::{runner, scenario::Scenario};
use std::path::PathBuf;

#[test]
fn on_resync_hold_refuses_and_the_hold_brings_the_arm_to_rest_where_it_was() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper-ks2.toml");
    let mut s = Scenario::load(&path).unwrap();
    s.controller.resync.on_resync = OnResync::Hold;
    let (mut plant, mut tick) = runner::build_tick(&s).unwrap();
    let period = s.controller.period_s();
    // 5 s of the paper run: the arm moves along the path and the estimate learns.
    let mut k = 0u64;
    for _ in 0..5000 {
        let out = tick.step(k as f64 * period, &runner::arm_state(&plant.state())).unwrap();
        plant.step(&out.tau, period).unwrap();
        k += 1;
    }
    let st = runner::arm_state(&plant.state());
    let speed0 = st.theta_dot.norm();
    assert!(speed0 > 0.01, "the arm is moving when the hold starts ({speed0} rad/s)");
    assert_eq!(tick.resync(k as f64 * period, &st), Err(ResyncRefusal::Configured));
    let theta_hold = st.theta;
    let mut peak = 0.0f64;
    for _ in 0..3000 {
        let ps = runner::arm_state(&plant.state());
        let out = tick.hold(k as f64 * period, &theta_hold, &ps).unwrap();
        peak = peak.max(out.tau.amax());
        plant.step(&out.tau, period).unwrap();
        k += 1;
    }
    let end = plant.state();
    let (err, speed) = ((end.theta - theta_hold).amax(), end.theta_dot.amax());
    eprintln!("hold: after 3 s |theta - theta_hold| = {err:.2e} rad, |theta_dot| = {speed:.2e} rad/s, peak |tau| {peak:.2} N m");
    // The arm was moving at speed0; the PD (k_p = 32, k_v = 12, poles at 4 and 8 1/s)
    // with the learned model brings it back to the held angles: after 3 s (12 time
    // constants of the slow pole) it sits there (measured 1.0e-7 rad, 4.2e-7 rad/s).
    assert!(err < 1e-5, "held {err} rad away");
    assert!(speed < 1e-5, "still moving at {speed} rad/s after 3 s");
    assert!(peak < 50.0, "the hold stays inside the scenario's 50 N m saturation ({peak} N m)");
}
