//! SIGINT/SIGTERM handling: the process owns its signals (iceoryx2's own handler
//! is disabled on every node, see [`crate::open_node`]) and turns them into a
//! flag that the loop polls between ticks.

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Installs the SIGINT/SIGTERM handler (once per process).
pub fn install() -> Result<(), ctrlc::Error> {
    ctrlc::set_handler(|| REQUESTED.store(true, Ordering::SeqCst))
}

/// Whether a shutdown was requested.
#[inline]
pub fn requested() -> bool {
    REQUESTED.load(Ordering::Relaxed)
}

/// Requests a shutdown from inside the process (tests, fatal errors).
pub fn request() {
    REQUESTED.store(true, Ordering::SeqCst);
}
