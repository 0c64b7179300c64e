//! The paper scenario over IPC: two real processes in lockstep produce the
//! same trace as the in-process runner, bit for bit.

use rtarm_ipc::Pacing;
use rtarm_scenario::ipc_run::run_ipc;
use rtarm_scenario::runner;
use rtarm_system_tests::{assert_bit_identical, ipc_options as options, paper_scenario, Domain};

#[test]
fn fast_mode_trace_is_bit_identical_to_in_process() {
    let d = Domain::new("fast_bit_identical");
    let s = paper_scenario(None);
    let inproc = runner::run(&s).unwrap();
    let run = run_ipc(&s, &options(&d, Pacing::Fast)).unwrap();
    assert!(run.daemon_status.success(), "daemon: {:?}", run.daemon_status);
    assert!(run.plant_status.success(), "plant: {:?}", run.plant_status);
    assert_eq!(run.telemetry_gaps, 0);
    assert_bit_identical(&run.frames, &inproc);
    drop(run);
    d.assert_no_residue();
}

/// Both run modes share the controller's `Tick` (law, shaping, applied torque
/// back to the law): with torque saturation and a rate limit engaged the two
/// traces are still bit-identical, and the limits did act.
#[test]
fn shaped_fast_mode_trace_is_bit_identical_to_in_process() {
    use rtarm_control::safety::shaping_flags::{RATE_LIMITED, SATURATED};
    let d = Domain::new("shaped_bit_identical");
    let mut s = paper_scenario(Some(3.0));
    // The 1 kHz start-up burst reaches ~30 N m at ~3.9e4 N m/s (docs/controller.md):
    // both limits engage there.
    s.safety.torque_max_nm = Some([10.0; 3]);
    s.safety.torque_rate_max_nm_s = Some([1000.0; 3]);
    let inproc = runner::run(&s).unwrap();
    assert!(inproc.fault.is_none(), "{:?}", inproc.fault);
    let saturated = inproc.samples.iter().filter(|m| m.shaping_flags & SATURATED != 0).count();
    let rate_limited = inproc.samples.iter().filter(|m| m.shaping_flags & RATE_LIMITED != 0).count();
    assert!(saturated > 0 && rate_limited > 0, "limits engaged: {saturated} saturated, {rate_limited} rate-limited ticks");
    assert!(inproc.samples.iter().all(|m| m.tau.iter().all(|t| t.abs() <= 10.0)));
    let run = run_ipc(&s, &options(&d, Pacing::Fast)).unwrap();
    assert!(run.daemon_status.success(), "daemon: {:?}", run.daemon_status);
    assert!(run.plant_status.success(), "plant: {:?}", run.plant_status);
    assert_eq!(run.telemetry_gaps, 0);
    assert_bit_identical(&run.frames, &inproc);
    eprintln!("shaped run: {saturated} saturated and {rate_limited} rate-limited ticks of {}", inproc.samples.len());
    drop(run);
    d.assert_no_residue();
}
