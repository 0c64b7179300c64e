//! The numeric functions of `rtarm_model::chain` do not allocate: a counting
//! global allocator sees no allocation on this thread while they run.

use nalgebra::Vector3;
use rtarm_model::chain::JVec;
use rtarm_model::urdf::chain_from_urdf_str;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static WATCH: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if WATCH.with(|w| w.get()) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if WATCH.with(|w| w.get()) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn numeric_functions_do_not_allocate() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/robots/panda.urdf")).unwrap();
    let c = chain_from_urdf_str(&text, "panda_link0", "panda_hand").unwrap();
    let mut q = JVec::zeros();
    let mut qd = JVec::zeros();
    let mut qdd = JVec::zeros();
    for i in 0..7 {
        q[i] = 0.1 * i as f64 - 0.3;
        qd[i] = 0.2 - 0.05 * i as f64;
        qdd[i] = 0.3 * (i as f64).sin();
    }
    let off = Vector3::new(0.0, 0.0, 0.1);
    let before = ALLOCS.load(Ordering::SeqCst);
    WATCH.with(|w| w.set(true));
    let mut sink = 0.0;
    sink += c.forward_kinematics(&q)[6].translation.vector.x;
    sink += c.tip_pose(&q).translation.vector.y;
    sink += c.rnea(&q, &qd, &qdd).sum();
    sink += c.inverse_dynamics(&q, &qd, &qdd).sum();
    sink += c.gravity_torque(&q).sum();
    sink += c.coriolis_torque(&q, &qd).sum();
    sink += c.coriolis_matrix(&q, &qd).sum();
    sink += c.mass_matrix(&q).sum();
    sink += c.point_position(&q, &off).sum();
    sink += c.point_jacobian(&q, &off).sum();
    sink += c.point_jdot_qd(&q, &qd, &off).sum();
    sink += c.regressor(&q, &qd, &qdd).sum();
    sink += c.params().sum();
    WATCH.with(|w| w.set(false));
    let during = ALLOCS.load(Ordering::SeqCst) - before;
    assert!(sink.is_finite());
    assert_eq!(during, 0, "the numeric functions allocated {during} times");
    // The counter works: parsing allocates.
    WATCH.with(|w| w.set(true));
    let _ = chain_from_urdf_str(&text, "panda_link0", "panda_hand");
    WATCH.with(|w| w.set(false));
    assert!(ALLOCS.load(Ordering::SeqCst) > before);
}
