//! iceoryx2 glue shared by `rtarm-daemon`, `rtarm-plant-sim` and the launcher.
//!
//! The contract (messages, names, settings) is `rtarm-protocol`; this crate
//! applies it: it creates a node with an explicit iceoryx2 configuration (root
//! path and prefix from our config, never iceoryx2's working-directory search,
//! signal handling disabled so that the process owns SIGINT/SIGTERM), opens the
//! services with the contract's settings, and provides the clock, the wait
//! strategies and the shutdown flag. It depends on neither the controller nor the
//! plant, so both sides of the wire share it without depending on each other.

pub mod alloc_count;
pub mod clock;
pub mod config;
pub mod config_file;
pub mod domain_check;
pub mod instance_lock;
pub mod logging;
pub mod notify;
pub mod participant;
pub mod ports;
pub mod rt;
pub mod shutdown;

pub use config::{period_ns, IpcConfig, IpcConfigError, OverrunPolicy, Pacing, RunLimits, TimingConfig, WakeStrategy};
pub use rt::{RealtimeConfig, RtReport, SchedPolicy};
pub use ports::{cleanup_domain, domain_files, iceoryx2_config, open_node, Inbox, IpcError, Node, Outbox, PeerEnd, PubSubSettings, Received};
