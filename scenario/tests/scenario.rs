//! The Section 7 scenario end to end, in process (controller + RK4 plant).

mod common;

use nalgebra::SymmetricEigen;
use rtarm_control::Gamma0;
use rtarm_scenario::runner::{self, Trace};
use rtarm_scenario::scenario::Scenario;
use rtarm_model::dynamics::Basis;

struct Stats {
    violations_per_joint: [u64; 3],
    min_beta_after_1s: f64,
    mean_beta_after_1s: f64,
    min_margin_after_1s: f64,
    max_e_late: f64,
    max_e: f64,
    max_phi_hat: f64,
    min_m_hat_eig: f64,
}

fn stats(s: &Scenario, tr: &Trace) -> Stats {
    let l = s.controller.limits;
    let mut st = Stats {
        violations_per_joint: [0; 3],
        min_beta_after_1s: f64::INFINITY,
        mean_beta_after_1s: 0.0,
        min_margin_after_1s: f64::INFINITY,
        max_e_late: 0.0,
        max_e: 0.0,
        max_phi_hat: 0.0,
        min_m_hat_eig: f64::INFINITY,
    };
    let mut n = 0u64;
    for smp in &tr.samples {
        let t = smp.telemetry.t_s;
        let th = smp.plant.theta;
        for i in 0..3 {
            // Each joint against its own limits (never via beta, controller-notes 9).
            if th[i] < l.min_rad[i] - 1e-6 || th[i] > l.max_rad[i] + 1e-6 {
                st.violations_per_joint[i] += 1;
            }
        }
        let e = smp.telemetry.e.norm();
        st.max_e = st.max_e.max(e);
        if t >= 35.0 {
            st.max_e_late = st.max_e_late.max(e);
        }
        if t >= 1.0 {
            st.min_beta_after_1s = st.min_beta_after_1s.min(smp.telemetry.beta);
            st.mean_beta_after_1s += smp.telemetry.beta;
            st.min_margin_after_1s = st.min_margin_after_1s.min(l.min_margin(&th));
            n += 1;
        }
        st.max_phi_hat = st.max_phi_hat.max(smp.telemetry.phi_hat.amax());
        let m_hat = Basis::at(&th).inertia(&smp.telemetry.phi_hat);
        st.min_m_hat_eig = st.min_m_hat_eig.min(SymmetricEigen::new(m_hat).eigenvalues.min());
    }
    st.mean_beta_after_1s /= n as f64;
    st
}

#[test]
fn paper_scenario_ks2_meets_tracking_and_joint_limits() {
    let s = common::scenario("paper-ks2");
    assert_eq!(s.duration_s, 45.0);
    assert_eq!(s.controller.rate_hz, 1000.0);
    let tr = runner::run(&s).unwrap();
    assert!(tr.fault.is_none(), "fault: {:?}", tr.fault);
    assert_eq!(tr.samples.len(), 45_001);
    // beta(t0) = 0: theta(t0) sits on two limits.
    assert_eq!(tr.samples[0].telemetry.beta, 0.0);
    let st = stats(&s, &tr);
    eprintln!(
        "ks2: max|e| {:.2} mm, [35,45] s {:.3} mm, min beta after 1 s {:.4}, min margin {:.4} rad, min eig M_hat {:.3e}",
        st.max_e * 1e3, st.max_e_late * 1e3, st.min_beta_after_1s, st.min_margin_after_1s, st.min_m_hat_eig
    );
    assert_eq!(st.violations_per_joint, [0, 0, 0], "ticks outside the limits per joint");
    assert!(st.min_beta_after_1s > 0.0);
    // Estimates bounded: within 10x the largest true parameter.
    assert!(st.max_phi_hat < 10.0 * tr.phi_true.amax(), "phi_hat reached {}", st.max_phi_hat);
    assert!(st.min_m_hat_eig > 0.0);
    // Must hold: max ||e|| over [35 s, 45 s] <= 5 mm. Goal: <= 1 mm with no transient above 5 cm.
    assert!(st.max_e_late <= 5e-3, "late tracking error {} m", st.max_e_late);
    assert!(st.max_e_late <= 1e-3, "goal: late tracking error {} m", st.max_e_late);
    assert!(st.max_e <= 5e-2, "goal: early transient {} m", st.max_e);
}

#[test]
fn subtask_keeps_joints_further_from_limits_than_without_it() {
    let s2 = common::scenario("paper-ks2");
    let s0 = common::scenario("paper-ks0");
    assert_eq!(s0.controller.gains.k_s, 0.0);
    let (t2, t0) = (runner::run(&s2).unwrap(), runner::run(&s0).unwrap());
    assert!(t2.fault.is_none() && t0.fault.is_none());
    let (a, b) = (stats(&s2, &t2), stats(&s0, &t0));
    eprintln!(
        "min margin after 1 s: ks2 {:.4} vs ks0 {:.4} rad; mean beta {:.3} vs {:.3}; min beta {:.4} vs {:.4}; ks0 violations {:?}",
        a.min_margin_after_1s, b.min_margin_after_1s, a.mean_beta_after_1s, b.mean_beta_after_1s,
        a.min_beta_after_1s, b.min_beta_after_1s, b.violations_per_joint
    );
    assert!(a.min_margin_after_1s > b.min_margin_after_1s);
    assert!(a.mean_beta_after_1s > b.mean_beta_after_1s);
}

#[test]
fn two_runs_give_bit_identical_traces() {
    let mut s = common::scenario("paper-ks2");
    s.duration_s = 5.0;
    let (a, b) = (runner::run(&s).unwrap(), runner::run(&s).unwrap());
    assert_eq!(a.samples.len(), b.samples.len());
    for (x, y) in a.samples.iter().zip(&b.samples) {
        // PartialEq on f64 fields: exact equality of every value (no NaN in a healthy run).
        assert_eq!(x, y);
        assert!(x.tau.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn literal_paper_gamma0_identity_ends_cleanly() {
    // Gamma(t0) = I_9 on phi, as printed. Whatever the outcome, the run ends either completed
    // or with a clear fault, never with a panic or a non-finite torque.
    let mut s = common::scenario("paper-ks2");
    s.controller.estimator.gamma0 = Gamma0::PaperPhiIdentity { null_space_information: 1.0 };
    let tr = runner::run(&s).unwrap();
    assert!(tr.samples.iter().all(|smp| smp.tau.iter().all(|v| v.is_finite())));
    let st = stats(&s, &tr);
    eprintln!(
        "Gamma(t0) = I_9: fault {:?}, ticks {}, max|e| {:.1} mm, [35,45] s {:.2} mm, violations {:?}, min margin {:.3}",
        tr.fault.as_ref().map(|f| f.to_string()), tr.samples.len(), st.max_e * 1e3, st.max_e_late * 1e3,
        st.violations_per_joint, st.min_margin_after_1s
    );
    if let Some(f) = &tr.fault {
        assert!(!f.to_string().is_empty());
    } else {
        assert_eq!(tr.samples.len(), 45_001);
    }
}

#[test]
fn malformed_scenarios_name_field_value_and_bound() {
    let text = std::fs::read_to_string(common::scenario_path("paper-ks2")).unwrap();
    let bad = text.replace("sigma1 = 4.0", "sigma1 = -1.0");
    let err = Scenario::parse(&bad, "bad.toml").unwrap_err().to_string();
    assert!(err.contains("gains.sigma1") && err.contains("-1") && err.contains("(0, 1e4]"), "{err}");
    let bad = text.replace("substeps = 4", "substeps = 0");
    let err = Scenario::parse(&bad, "bad.toml").unwrap_err().to_string();
    assert!(err.contains("substeps") && err.contains("[1, 10000]"), "{err}");
    let bad = text.replace("min-rad = [0.5, 0.5, 0.1]", "min-rad = [0.5, 2.5, 0.1]");
    let err = Scenario::parse(&bad, "bad.toml").unwrap_err().to_string();
    assert!(err.contains("limits.max-rad[1]") && err.contains("min-rad"), "{err}");
    let bad = text.replace("k-y = 1.0", "k-y = 1.0\nk-z = 3.0");
    let err = Scenario::parse(&bad, "bad.toml").unwrap_err().to_string();
    assert!(err.contains("k-z"), "{err}");
    let bad = text.replace("inertia-floor-kgm2 = 1e-3", "inertia-floor-kgm2 = nan");
    let err = Scenario::parse(&bad, "bad.toml").unwrap_err().to_string();
    assert!(err.contains("inertia-floor-kgm2") && err.contains("NaN"), "{err}");
}
