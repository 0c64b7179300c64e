//! The paper scenario over IPC: two real processes in lockstep produce the
//! same trace as the in-process runner, bit for bit.

use rtarm_ipc::Pacing;
use rtarm_launcher::ipc_run::run_ipc;
use rtarm_launcher::runner;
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
