//! Per-thread heap-allocation counting, for the allocation audit of the control
//! loop. A binary installs [`CountingAllocator`] as its global allocator; the
//! loop reads [`thread_allocations`] at tick boundaries. Counting is one
//! thread-local increment per allocation on top of the system allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};

thread_local! {
    static COUNT: Cell<u64> = const { Cell::new(0) };
}
static INSTALLED: AtomicBool = AtomicBool::new(false);

/// The system allocator, counting allocations (and reallocations) per thread.
pub struct CountingAllocator;

#[inline]
fn bump() {
    // try_with: the thread-local may be gone while a thread is being torn down.
    let _ = COUNT.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: forwards every call to the system allocator unchanged.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        bump();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        bump();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        bump();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

impl CountingAllocator {
    /// Call once from `main` to say that this allocator is the global one.
    pub fn mark_installed() {
        INSTALLED.store(true, Ordering::Relaxed);
    }
}

/// Allocations made by the calling thread so far, or `None` when the counting
/// allocator is not the process's global allocator.
#[inline]
pub fn thread_allocations() -> Option<u64> {
    if INSTALLED.load(Ordering::Relaxed) {
        Some(COUNT.with(|c| c.get()))
    } else {
        None
    }
}
