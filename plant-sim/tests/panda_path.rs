//! The Panda scenario's desired path (plant-sim/examples/panda_path.rs, which
//! has the design and the numbers) meets its criteria: closed with period
//! <= 30 s, extent >= 0.3 m, peak speed <= 0.2 m/s, and tracked by DLS IK with a
//! null-space pull to mid-range from q0 over 2 periods at 1 kHz, every joint
//! keeps >= 0.15 rad from its URDF limits with an IK position error < 1e-6 m;
//! also without the null-space term and with a 4x stronger one, over 4 periods.

#[allow(dead_code)]
#[path = "../examples/panda_path.rs"]
mod panda_path;

use panda_path::*;

#[test]
fn panda_path_meets_its_design_criteria() {
    let chain = panda();
    let path = chosen(&chain);
    // x_d(0) = x(q0), at the flange.
    assert!((path.position(0.0) - path.x0).norm() < 1e-15);
    let rep = track(&chain, &Q0, &path, 2, K_NULL);
    println!("smallest margins {:?} rad, max IK error {:e} m", rep.margin_rad, rep.max_ik_error_m);
    for (name, value, bound, pass) in criteria(&path, &rep) {
        assert!(pass, "{name} {bound:e}: {value:e}");
    }
    for k_null in [0.0, 4.0 * K_NULL] {
        let r = track(&chain, &Q0, &path, 4, k_null);
        println!("k_null = {k_null}: smallest margins {:?} rad, max IK error {:e} m", r.margin_rad, r.max_ik_error_m);
        for (i, &m) in r.margin_rad.iter().enumerate() {
            assert!(m >= MIN_MARGIN_RAD, "k_null = {k_null}: joint {} comes within {m} rad of a limit", i + 1);
        }
        assert!(r.max_ik_error_m < MAX_IK_ERROR_M);
    }
}
