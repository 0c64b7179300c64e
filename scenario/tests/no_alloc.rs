//! No heap allocation inside `Controller::step` or `Plant::step`, checked with a
//! counting global allocator over a closed-loop run that exercises the projection.

use rtarm_ipc::alloc_count::{CountingAllocator, ThreadAllocations};
use rtarm_scenario::{runner, scenario::Scenario};
use std::path::PathBuf;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// `f`'s result and the allocations it made on this thread (other test threads are not counted).
fn armed<T>(f: impl FnOnce() -> T) -> (T, u64) {
    let before = ThreadAllocations::now().expect("CountingAllocator is the global allocator");
    let r = f();
    (r, ThreadAllocations::now().unwrap().since(before).count)
}

#[test]
fn controller_and_plant_steps_do_not_allocate() {
    CountingAllocator::mark_installed();
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper-ks2.toml");
    let mut s = Scenario::load(&path).unwrap();
    s.duration_s = 5.0;
    let (mut plant, mut ctrl) = runner::build(&s).unwrap();
    let period = s.controller.period_s();
    let (mut ctrl_allocs, mut plant_allocs, mut projected) = (0u64, 0u64, 0u64);
    let mut state = plant.state();
    // The counter itself must work: a Vec allocation while armed is seen.
    let (_v, n) = armed(|| vec![1u8; 16]);
    assert_eq!(n, 1);
    for k in 0..s.ticks() {
        let (out, n) = armed(|| ctrl.step(k as f64 * period, &runner::arm_state(&state)));
        ctrl_allocs += n;
        let out = out.unwrap();
        projected += out.telemetry.projection_active as u64;
        let (st, n) = armed(|| plant.step(&out.tau, period));
        plant_allocs += n;
        state = st.unwrap();
    }
    assert!(projected > 0, "the run must exercise the projection");
    assert_eq!(ctrl_allocs, 0, "Controller::step allocated");
    assert_eq!(plant_allocs, 0, "Plant::step allocated");
}

#[test]
fn the_resync_tick_and_the_hold_do_not_allocate() {
    CountingAllocator::mark_installed();
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper-ks2.toml");
    let s = Scenario::load(&path).unwrap();
    let (mut plant, mut tick) = runner::build_tick(&s).unwrap();
    let period = s.controller.period_s();
    let mut k = 0u64;
    let run = |tick: &mut rtarm_control::Tick, plant: &mut rtarm_plant_sim::Plant, k: &mut u64, n: u64| {
        for _ in 0..n {
            let out = tick.step(*k as f64 * period, &runner::arm_state(&plant.state())).unwrap();
            plant.step(&out.tau, period).unwrap();
            *k += 1;
        }
    };
    run(&mut tick, &mut plant, &mut k, 5000);
    // A stall: 500 periods later, re-sync (transition planned, path ahead checked) and step.
    k += 500;
    let st = runner::arm_state(&plant.state());
    let (r, n) = armed(|| tick.resync(k as f64 * period, &st));
    r.unwrap();
    assert!(tick.controller().blend().is_some(), "a transition was planned");
    assert_eq!(n, 0, "Tick::resync allocated");
    let (out, n) = armed(|| tick.step(k as f64 * period, &st));
    out.unwrap();
    assert_eq!(n, 0, "the first step after the re-sync allocated");
    k += 1;
    // The hold.
    let theta = st.theta;
    let (out, n) = armed(|| tick.hold(k as f64 * period, &theta, &st));
    out.unwrap();
    assert_eq!(n, 0, "Tick::hold allocated");
}
