//! No heap allocation inside `Controller::step` or `Plant::step`, checked with a
//! counting global allocator over a closed-loop run that exercises the projection.

use rtarm_launcher::{runner, scenario::Scenario};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::PathBuf;

struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // Only this thread's allocations while armed (other test threads are ignored).
        let _ = ARMED.try_with(|a| {
            if a.get() {
                COUNT.with(|c| c.set(c.get() + 1));
            }
        });
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ARMED.try_with(|a| {
            if a.get() {
                COUNT.with(|c| c.set(c.get() + 1));
            }
        });
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn armed<T>(f: impl FnOnce() -> T) -> (T, u64) {
    COUNT.with(|c| c.set(0));
    ARMED.with(|a| a.set(true));
    let r = f();
    ARMED.with(|a| a.set(false));
    (r, COUNT.with(|c| c.get()))
}

#[test]
fn controller_and_plant_steps_do_not_allocate() {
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
