//! The headline scenario (issue 14): the Panda with an unannounced 1.5 kg payload,
//! 30 s at 1 kHz with gravity, run in one process as `rtarm run` runs it —
//! adaptive with the joint-limit sub-task, with adaptation off (the estimate
//! frozen at the URDF prior), and adaptive without the sub-task.

use rtarm_scenario::arm::{run_arm, ArmScenario, ArmSummary};
use std::path::PathBuf;

fn summary(file: &str) -> ArmSummary {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios").join(file);
    let s = ArmScenario::load(&path).unwrap();
    let trace = run_arm(&s).unwrap();
    let sm = ArmSummary::new(&s, &trace);
    println!("{}", sm.human_line());
    sm
}

#[test]
fn panda_payload_adaptive_beats_the_fixed_model_tenfold_and_the_sub_task_widens_the_margin() {
    let ad = summary("panda-payload.toml");
    let fixed = summary("panda-payload-fixed.toml");
    let nosub = summary("panda-payload-nosub.toml");
    for s in [&ad, &fixed, &nosub] {
        assert!(s.completed, "{}: {:?}", s.scenario, s.fault);
        assert_eq!((s.arm.as_str(), s.joints, s.task_dims), ("panda", 7, 3));
        assert_eq!(s.joint_limit_violation_ticks, 0, "{}", s.scenario);
        // No torque above the URDF's effort limits, and none saturated.
        assert!(s.max_torque_ratio <= 1.0, "{}: {}", s.scenario, s.max_torque_ratio);
        assert_eq!(s.saturated_ticks, 0, "{}", s.scenario);
    }
    assert!(ad.adaptation && !fixed.adaptation && nosub.adaptation);
    assert_eq!((ad.subtask.as_str(), nosub.subtask.as_str()), ("joint-limits", "none"));
    // Must: max ||e|| over the last 10 s <= 1 mm (goal 0.1 mm; measured 0.059 mm);
    // no transient above 2 cm after 1 s (measured 1.46 mm); beta > 0 after 1 s.
    assert!(ad.max_error_late_m <= 1e-3, "late error {} m", ad.max_error_late_m);
    assert!(ad.max_error_after_settle_m <= 0.02, "transient {} m", ad.max_error_after_settle_m);
    assert!(ad.min_beta_after_settle > 0.0);
    // The point of adaptive control: at most a tenth of the fixed model's late error
    // (measured 0.059 mm against 47.7 mm).
    assert!(ad.max_error_late_m <= 0.1 * fixed.max_error_late_m, "{} vs {}", ad.max_error_late_m, fixed.max_error_late_m);
    // The estimate of the payload link's mass ends within 1 % of the truth (prior 1.47 kg, truth 2.97 kg).
    let p = &ad.payload_link;
    assert!((p.mass_final_kg - p.mass_true_kg).abs() <= 0.01 * p.mass_true_kg, "{p:?}");
    assert!((p.mass_prior_kg - p.mass_true_kg).abs() > 1.4);
    // The sub-task raises the smallest joint margin.
    assert!(ad.smallest_joint_margin_rad > nosub.smallest_joint_margin_rad, "{} vs {}", ad.smallest_joint_margin_rad, nosub.smallest_joint_margin_rad);
}
