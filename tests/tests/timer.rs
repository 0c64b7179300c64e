//! Real-time pacing over IPC: the controller's timer and the plant as the
//! clock. Lockstep makes the trace independent of wall-clock timing, so the
//! paper scenario is bit-identical to the in-process run even on a machine that
//! misses deadlines; the misses are counted and reported.

use rtarm_ipc::Pacing;
use rtarm_scenario::ipc_run::run_ipc;
use rtarm_scenario::runner;
use rtarm_protocol::telemetry_flags;
use rtarm_system_tests::{assert_bit_identical, ipc_options as options, paper_scenario, Domain};

/// Deadline misses are counted consistently: the running count in the last
/// message equals the number of messages flagged DEADLINE_MISSED.
fn reported_misses(frames: &[rtarm_protocol::Telemetry]) -> u64 {
    let flagged = frames.iter().filter(|f| f.flags & telemetry_flags::DEADLINE_MISSED != 0).count() as u64;
    let last = frames.last().expect("frames").deadline_misses;
    assert_eq!(last, flagged, "running miss count vs flagged ticks");
    // The count never decreases.
    assert!(frames.windows(2).all(|w| w[1].deadline_misses >= w[0].deadline_misses));
    last
}

#[test]
fn timer_mode_paper_scenario_is_bit_identical_to_in_process() {
    let d = Domain::new("timer_bit_identical");
    let s = paper_scenario(None);
    let inproc = runner::run(&s).unwrap();
    let run = run_ipc(&s, &options(&d, Pacing::Timer)).unwrap();
    assert!(run.daemon_status.success() && run.plant_status.success(), "{run:?}");
    assert_eq!(run.telemetry_gaps, 0);
    let misses = reported_misses(&run.frames);
    eprintln!("timer pacing, 45 s at 1 kHz: {misses} deadline misses of {} ticks", run.frames.len());
    assert_bit_identical(&run.frames, &inproc);
    // 45 s of simulated time on the controller's clock cannot take less wall time.
    assert!(run.wall_s >= 45.0, "wall {} s", run.wall_s);
    drop(run);
    d.assert_no_residue();
}

#[test]
fn timer_mode_10_s_at_1_khz_completes_and_reports_its_deadline_misses() {
    let d = Domain::new("timer_10s");
    let s = paper_scenario(Some(10.0));
    let run = run_ipc(&s, &options(&d, Pacing::Timer)).unwrap();
    assert!(run.daemon_status.success() && run.plant_status.success(), "{run:?}");
    assert_eq!(run.frames.len(), 10_001);
    let misses = reported_misses(&run.frames);
    eprintln!("timer pacing, 10 s at 1 kHz: {misses} deadline misses");
    // Wake-up latency is measured on every tick of timer pacing (>= 0: never early).
    assert!(run.frames.iter().all(|f| f.wake_latency_ns >= 0));
    assert!(run.frames.iter().skip(1).all(|f| f.round_trip_ns > 0));
    assert!(run.wall_s >= 10.0 && run.wall_s < 30.0, "wall {} s", run.wall_s);
    drop(run);
    d.assert_no_residue();
}

#[test]
fn plant_paced_run_is_bit_identical_to_in_process() {
    let d = Domain::new("plant_paced");
    let s = paper_scenario(Some(3.0));
    let inproc = runner::run(&s).unwrap();
    let run = run_ipc(&s, &options(&d, Pacing::Plant)).unwrap();
    assert!(run.daemon_status.success() && run.plant_status.success(), "{run:?}");
    assert_bit_identical(&run.frames, &inproc);
    assert!(run.wall_s >= 3.0, "the plant is the clock: wall {} s", run.wall_s);
    drop(run);
    d.assert_no_residue();
}

#[test]
fn every_wake_strategy_gives_the_same_trace() {
    use rtarm_ipc::WakeStrategy::*;
    let s = paper_scenario(Some(0.5));
    let inproc = runner::run(&s).unwrap();
    for (pacing, dw, pw) in [(Pacing::Fast, Event, Event), (Pacing::Fast, SleepThenSpin, Spin), (Pacing::Timer, SleepThenSpin, Event)] {
        let d = Domain::new("wake");
        let mut o = options(&d, pacing);
        o.daemon_wake = dw;
        o.plant_wake = pw;
        let run = run_ipc(&s, &o).unwrap();
        assert!(run.daemon_status.success() && run.plant_status.success(), "{pacing:?} {dw:?} {pw:?}: {run:?}");
        assert_bit_identical(&run.frames, &inproc);
        drop(run);
        d.assert_no_residue();
    }
}
