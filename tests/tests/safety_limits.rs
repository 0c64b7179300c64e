//! Torque saturation, rate limit and the joint-limit hard guard in the real
//! daemon: flagged in telemetry when active, and the published torque obeys them.

use rtarm_control::safety::{shaping_flags, JointGuardConfig};
use rtarm_ipc::Pacing;
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_protocol::fault_code;
use rtarm_system_tests::{ipc_options, paper_scenario, record_run, Domain};

/// A 2 s paper run with the scenario's `[safety]` edited; the exit codes of
/// both processes are returned with the frames.
fn run_with(name: &str, edit: impl FnOnce(&mut rtarm_control::safety::SafetyConfig)) -> rtarm_system_tests::Recorded {
    let d = Domain::new(name);
    let o = ipc_options(&d, Pacing::Fast);
    let s = paper_scenario(Some(1.999));
    let mut dc = daemon_config(&s, &o);
    edit(&mut dc.safety);
    let pc = plant_config(&s, &o);
    let r = record_run(&d, &dc, &pc, &[]);
    assert_eq!(r.frames.len(), 2000);
    r
}

fn run(name: &str, edit: impl FnOnce(&mut rtarm_control::safety::SafetyConfig)) -> Vec<rtarm_protocol::Telemetry> {
    let r = run_with(name, edit);
    assert!(r.daemon.success() && r.plant.success(), "daemon {}:\n{}", r.daemon, r.daemon_log);
    r.frames
}

#[test]
fn saturation_bounds_every_published_torque_and_is_flagged_when_active() {
    // The paper's 1 kHz transient reaches about 30 N m; saturate at 2 N m.
    let frames = run("saturation", |c| c.torque_max_nm = Some([2.0; 3]));
    let mut active = 0;
    for f in &frames {
        assert!(f.tau.iter().all(|t| t.abs() <= 2.0), "tick {}: {:?}", f.state_seq, f.tau);
        let at_bound = f.tau.iter().any(|t| t.abs() == 2.0);
        assert_eq!(f.shaping_flags & shaping_flags::SATURATED != 0, at_bound, "tick {}", f.state_seq);
        active += usize::from(at_bound);
    }
    assert!(active > 10, "saturation was active on {active} ticks");
}

#[test]
fn joint_guard_trips_at_the_limit_and_the_torque_ramps_to_zero_under_the_rate_limit() {
    // theta2 passes 0.7 rad at about 0.9 s in the paper scenario.
    let r = run_with("joint_guard", |c| {
        c.joint_guard = Some(JointGuardConfig { min_rad: [0.45, 0.45, 0.05], max_rad: [2.05, 0.7, 6.05], velocity_margin_s: 0.0 });
        c.torque_rate_max_nm_s = Some([2000.0; 3]);
    });
    // A run after a guard trip is a failed run: both processes say so (exit 2).
    assert_eq!(r.daemon.code(), Some(2), "daemon:\n{}", r.daemon_log);
    assert!(r.daemon_log.contains("rtarm-daemon: the joint-limit guard tripped: joint 1 at 0.70"), "{}", r.daemon_log);
    assert_eq!(r.plant.code(), Some(2), "plant:\n{}", r.plant_log);
    assert!(r.plant_log.contains("the controller stopped after a fault, a hold or a joint-guard trip"), "{}", r.plant_log);
    let frames = r.frames;
    let trip = frames.iter().position(|f| f.fault == fault_code::JOINT_GUARD).expect("the guard tripped");
    assert!(frames[trip].theta[1] > 0.7, "tripped at theta2 = {}", frames[trip].theta[1]);
    assert!(frames[..trip].iter().all(|f| f.theta[1] <= 0.7 && f.shaping_flags & shaping_flags::GUARD_TRIPPED == 0));
    // Latched from there on; the torque steps by at most 2 N m per tick down to 0 and stays there.
    for w in frames[trip..].windows(2) {
        assert_ne!(w[1].shaping_flags & shaping_flags::GUARD_TRIPPED, 0);
        for i in 0..3 {
            assert!((w[1].tau[i] - w[0].tau[i]).abs() <= 2.0 + 1e-9, "tick {}: step {}", w[1].state_seq, w[1].tau[i] - w[0].tau[i]);
            assert!(w[1].tau[i].abs() <= w[0].tau[i].abs() + 1e-12, "tick {}: the torque does not grow again", w[1].state_seq);
        }
    }
    assert_eq!(frames.last().unwrap().tau, [0.0; 3]);
}

/// Configs that disagree (issue 12): a plant at 500 Hz against a controller at
/// 1 kHz is a named fault (plant time would run twice as fast), not a silent run.
#[test]
fn a_plant_at_another_rate_is_a_named_fault_and_both_runs_fail() {
    let d = Domain::new("rate_mismatch");
    let o = ipc_options(&d, Pacing::Fast);
    let s = paper_scenario(Some(1.999));
    let dc = daemon_config(&s, &o);
    let mut pc = plant_config(&s, &o);
    pc.rate_hz = 500.0;
    let r = record_run(&d, &dc, &pc, &[]);
    assert_eq!(r.daemon.code(), Some(2), "daemon:\n{}", r.daemon_log);
    let want = "rtarm-daemon: fault 11 (plant period differs from the controller's) at state 50: safe command sent; \
                the plant's states advance by 0.002000 s per state";
    assert!(r.daemon_log.contains(want), "expected {want:?} in:\n{}", r.daemon_log);
    assert_eq!(r.plant.code(), Some(2), "plant:\n{}", r.plant_log);
    let last = r.frames.last().unwrap();
    assert_eq!((last.fault, last.state_seq), (fault_code::RATE_MISMATCH, 50));
}
