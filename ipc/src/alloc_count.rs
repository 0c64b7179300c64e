//! Per-thread heap-allocation counting, for the allocation audit of the control
//! loop. A binary installs [`CountingAllocator`] as its global allocator; the
//! loop reads [`thread_allocations`] at tick boundaries. Counting is one
//! thread-local update per allocation on top of the system allocator.
//!
//! This is the workspace's one counting allocator: the allocation tests install
//! it too and measure a closure with [`ThreadAllocations::now`] before and after.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};

thread_local! {
    static TOTALS: Cell<ThreadAllocations> = const { Cell::new(ThreadAllocations { count: 0, bytes: 0 }) };
}
static INSTALLED: AtomicBool = AtomicBool::new(false);

/// The system allocator, counting allocations (and reallocations) per thread,
/// and the bytes they asked for.
pub struct CountingAllocator;

#[inline]
fn bump(bytes: usize) {
    // try_with: the thread-local may be gone while a thread is being torn down.
    let _ = TOTALS.try_with(|t| {
        let ThreadAllocations { count, bytes: sum } = t.get();
        t.set(ThreadAllocations { count: count + 1, bytes: sum + bytes as u64 });
    });
}

// SAFETY: forwards every call to the system allocator unchanged.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        bump(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        bump(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        bump(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

impl CountingAllocator {
    /// Call once from `main` (or a test) to say that this allocator is the global one.
    pub fn mark_installed() {
        INSTALLED.store(true, Ordering::Relaxed);
    }
}

/// Allocations made by the calling thread so far, or `None` when the counting
/// allocator is not the process's global allocator.
#[inline]
pub fn thread_allocations() -> Option<u64> {
    ThreadAllocations::now().map(|t| t.count)
}

/// The calling thread's allocation totals: a snapshot, or the difference of two.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ThreadAllocations {
    /// Calls of `alloc`, `alloc_zeroed` and `realloc`.
    pub count: u64,
    /// Bytes those calls asked for (a `realloc` counts its new size).
    pub bytes: u64,
}

impl ThreadAllocations {
    /// The calling thread's totals so far, or `None` when the counting allocator
    /// is not the process's global allocator.
    #[inline]
    pub fn now() -> Option<ThreadAllocations> {
        if INSTALLED.load(Ordering::Relaxed) {
            Some(TOTALS.with(Cell::get))
        } else {
            None
        }
    }

    /// What the thread allocated between the snapshot `earlier` and this one.
    #[inline]
    pub fn since(self, earlier: ThreadAllocations) -> ThreadAllocations {
        ThreadAllocations { count: self.count - earlier.count, bytes: self.bytes - earlier.bytes }
    }
}
