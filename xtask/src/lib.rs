//! The workspace's own tasks, run as `cargo run -p xtask -- <task>`:
//!
//! * `c-header`: writes `protocol/include/rtarm_protocol.h`, the C form of the wire contract
//!   ([`c_header`]); `c-header --check` exits 1, naming the first differing line, while the
//!   checked-in header is stale.
//!
//! The logic lives here so that `rtarm-protocol`'s tests reach it; `main.rs` only parses
//! the command line.

use std::path::{Path, PathBuf};

pub mod c_header;

/// The workspace this crate was built in (the parent of `xtask/`).
pub fn workspace_root() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest).to_path_buf()
}
