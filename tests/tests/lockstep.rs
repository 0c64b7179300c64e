//! The paper scenario over IPC: two real processes in lockstep produce the
//! same trace as the in-process runner, bit for bit.

use rtarm_ipc::Pacing;
use rtarm_launcher::ipc_run::{default_wake, locate_binaries, run_ipc, IpcRunOptions};
use rtarm_launcher::log_trace::sample_from_wire;
use rtarm_launcher::runner;
use rtarm_system_tests::{paper_scenario, Domain};

fn options(d: &Domain, pacing: Pacing) -> IpcRunOptions {
    let (daemon_bin, plant_bin) = locate_binaries().expect("binaries are built");
    let (daemon_wake, plant_wake) = default_wake(pacing);
    IpcRunOptions {
        pacing,
        daemon_wake,
        plant_wake,
        ipc: d.ipc(),
        daemon_bin,
        plant_bin,
        work_dir: d.work.path().to_path_buf(),
        progress: false,
    }
}

fn assert_bit_identical(ipc: &[rtarm_protocol::Telemetry], inproc: &runner::Trace) {
    assert_eq!(ipc.len(), inproc.samples.len(), "tick count");
    for (k, (w, s)) in ipc.iter().zip(&inproc.samples).enumerate() {
        let got = sample_from_wire(w);
        // Debug formatting of f64 is exact (shortest round-trip), so equal
        // strings mean equal bits, including the sign of zero.
        assert_eq!(format!("{got:?}"), format!("{s:?}"), "tick {k} differs");
        assert_eq!(w.state_seq, k as u64);
        assert_eq!(w.header.seq, k as u64);
    }
}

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
