//! Node and port setup with the contract's settings, and the two port pairs a
//! participant uses: an [`Outbox`] (publisher + notifier) and an [`Inbox`]
//! (subscriber + listener).

use crate::clock;
use crate::config::{IpcConfig, WakeStrategy};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::{Notifier, NotifierNotifyError};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event as event_factory, publish_subscribe as pubsub_factory};
use std::fmt::Debug;
use std::time::Duration;

pub type Node = iceoryx2::node::Node<ipc::Service>;

/// Errors of IPC setup (allocating, with context) and of the loop (small, `Copy`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IpcError {
    #[error("iceoryx2: cannot {what}: {detail}")]
    Setup { what: String, detail: String },
    #[error("iceoryx2: loan failed: {0:?}")]
    Loan(LoanError),
    #[error("iceoryx2: send failed: {0:?}")]
    Send(SendError),
    #[error("iceoryx2: receive failed: {0:?}")]
    Receive(ReceiveError),
    #[error("iceoryx2: notify failed: {0:?}")]
    Notify(NotifierNotifyError),
    #[error("iceoryx2: event wait failed")]
    Wait,
    #[error(transparent)]
    Config(#[from] crate::config::IpcConfigError),
    #[error(transparent)]
    Domain(crate::domain_check::DomainError),
}

fn setup<E: Debug>(what: impl Into<String>) -> impl FnOnce(E) -> IpcError {
    let what = what.into();
    move |e| IpcError::Setup { what, detail: format!("{e:?}") }
}

/// The iceoryx2 configuration of `cfg`: the file `iceoryx2-config` if given,
/// else iceoryx2's defaults; then our root path and prefix, if given. No config
/// file is searched for.
pub fn iceoryx2_config(cfg: &IpcConfig) -> Result<Config, IpcError> {
    let mut config = match &cfg.iceoryx2_config {
        Some(path) => crate::config::load_iceoryx2_config(path)?,
        None => Config::default(),
    };
    if let Some(root) = &cfg.iceoryx2_root {
        let mut s = root.to_string_lossy().into_owned();
        if !s.ends_with('/') {
            s.push('/');
        }
        let path = iceoryx2::prelude::Path::new(s.as_bytes()).map_err(setup(format!("use root path {s:?}")))?;
        config.global.set_root_path(&path);
    }
    if let Some(prefix) = &cfg.iceoryx2_prefix {
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(setup(format!("use prefix {prefix:?}")))?;
    }
    Ok(config)
}

/// The root directory and the file prefix of an iceoryx2 configuration.
pub fn root_and_prefix(config: &Config) -> (std::path::PathBuf, String) {
    let root = std::path::PathBuf::from(config.global.root_path().to_string());
    (root, String::from_utf8_lossy(config.global.prefix.as_bytes()).into_owned())
}

/// Creates this process's node: the domain checked first
/// ([`crate::domain_check`]), explicit configuration, iceoryx2's signal
/// handling disabled (the process owns SIGINT/SIGTERM, see [`crate::shutdown`]),
/// and the resources of dead nodes of this domain cleaned up first.
pub fn open_node(cfg: &IpcConfig, name: &str) -> Result<Node, IpcError> {
    // StrictModes: the root and the domain's files are this user's alone.
    crate::domain_check::check(cfg)?;
    let config = iceoryx2_config(cfg)?;
    let node_name = NodeName::new(name).map_err(setup(format!("use node name {name:?}")))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(setup("create the node"))?;
    restrict_global_segment(&config);
    let cleaned = node.try_cleanup_dead_nodes();
    if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
        tracing::warn!(
            cleaned = cleaned.cleanups,
            failed = cleaned.failed_cleanups,
            "removed the resources of dead iceoryx2 nodes"
        );
    }
    Ok(node)
}

/// iceoryx2 creates every shared-memory segment and file of a domain owner-only
/// (0600) except its global management segment, a 16-byte node counter that it
/// makes world-writable (0666) so that any user's node can count. rtarm runs all
/// processes of a domain as one user, so it takes the world and group write
/// permission away (0600) from the segment when this process owns it: no other
/// user can write anything of the domain (docs/protocol.md, Security).
fn restrict_global_segment(config: &Config) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let (_, prefix) = root_and_prefix(config);
    let Ok(entries) = std::fs::read_dir("/dev/shm") else { return };
    let me = nix::unistd::geteuid().as_raw();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !(name.starts_with(&prefix) && name.ends_with(".global_mgmt")) {
            continue;
        }
        if let Ok(meta) = e.metadata() {
            if meta.uid() == me && meta.mode() & 0o022 != 0 {
                let _ = std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(0o600));
            }
        }
    }
}

/// Settings of a publish-subscribe service (see `rtarm_protocol::lockstep_service`).
#[derive(Debug, Clone, Copy)]
pub struct PubSubSettings {
    pub subscriber_max_buffer_size: usize,
    pub history_size: usize,
    pub safe_overflow: bool,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
    pub subscriber_max_borrowed_samples: usize,
}

impl PubSubSettings {
    pub const LOCKSTEP: Self = {
        use rtarm_protocol::lockstep_service as s;
        Self {
            subscriber_max_buffer_size: s::SUBSCRIBER_MAX_BUFFER_SIZE,
            history_size: s::HISTORY_SIZE,
            safe_overflow: s::SAFE_OVERFLOW,
            max_publishers: s::MAX_PUBLISHERS,
            max_subscribers: s::MAX_SUBSCRIBERS,
            max_nodes: s::MAX_NODES,
            subscriber_max_borrowed_samples: s::SUBSCRIBER_MAX_BORROWED_SAMPLES,
        }
    };
    pub const TELEMETRY: Self = {
        use rtarm_protocol::telemetry_service as s;
        Self {
            subscriber_max_buffer_size: s::SUBSCRIBER_MAX_BUFFER_SIZE,
            history_size: s::HISTORY_SIZE,
            safe_overflow: s::SAFE_OVERFLOW,
            max_publishers: s::MAX_PUBLISHERS,
            max_subscribers: s::MAX_SUBSCRIBERS,
            max_nodes: s::MAX_NODES,
            subscriber_max_borrowed_samples: s::SUBSCRIBER_MAX_BORROWED_SAMPLES,
        }
    };
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(setup(format!("use service name {name:?}")))
}

fn open_pubsub<T: Debug + Copy + ZeroCopySend + 'static>(
    node: &Node,
    name: &str,
    s: PubSubSettings,
) -> Result<pubsub_factory::PortFactory<ipc::Service, T, ()>, IpcError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(s.subscriber_max_buffer_size)
        .history_size(s.history_size)
        .enable_safe_overflow(s.safe_overflow)
        .max_publishers(s.max_publishers)
        .max_subscribers(s.max_subscribers)
        .max_nodes(s.max_nodes)
        .subscriber_max_borrowed_samples(s.subscriber_max_borrowed_samples)
        .open_or_create()
        .map_err(setup(format!("open or create service {name:?}")))
}

fn open_event(node: &Node, name: &str) -> Result<event_factory::PortFactory<ipc::Service>, IpcError> {
    use rtarm_protocol::event_service as s;
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(s::MAX_NOTIFIERS)
        .max_listeners(s::MAX_LISTENERS)
        .max_nodes(s::MAX_NODES)
        .open_or_create()
        .map_err(setup(format!("open or create event service {name:?}")))
}

/// Publisher side of a topic, with the notifier of its companion event service
/// (if it has one). Notifying costs nothing measurable while no listener is
/// attached, and a peer that waits with the `event` strategy attaches one.
pub struct Outbox<T: Debug + Copy + ZeroCopySend + 'static> {
    service: pubsub_factory::PortFactory<ipc::Service, T, ()>,
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Option<Notifier<ipc::Service>>,
    _event: Option<event_factory::PortFactory<ipc::Service>>,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Outbox<T> {
    pub fn open(
        node: &Node,
        name: &str,
        event: Option<&str>,
        settings: PubSubSettings,
        backpressure: BackpressureStrategy,
    ) -> Result<Self, IpcError> {
        let service = open_pubsub::<T>(node, name, settings)?;
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(backpressure)
            .create()
            .map_err(setup(format!("create a publisher on {name:?}")))?;
        let (notifier, _event) = match event {
            Some(ev) => {
                let f = open_event(node, ev)?;
                let n = f.notifier_builder().create().map_err(setup(format!("create a notifier on {ev:?}")))?;
                (Some(n), Some(f))
            }
            None => (None, None),
        };
        Ok(Self { service, publisher, notifier, _event })
    }

    /// Publishes one message (zero-copy: written into the shared-memory sample in
    /// place) and notifies listeners. Returns the number of subscribers reached.
    #[inline]
    pub fn send(&self, msg: &T) -> Result<usize, IpcError> {
        let sample = self.publisher.loan_uninit().map_err(IpcError::Loan)?;
        let sample = sample.write_payload(*msg);
        let delivered = sample.send().map_err(IpcError::Send)?;
        if let Some(n) = &self.notifier {
            n.notify().map_err(IpcError::Notify)?;
        }
        Ok(delivered)
    }

    /// Number of subscribers currently connected to the service.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Blocks until at least `n` subscribers are connected, the timeout passes
    /// (returns false) or a shutdown is requested (returns false).
    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> bool {
        let end = clock::now_ns() + timeout.as_nanos() as u64;
        while self.subscribers() < n {
            if clock::now_ns() >= end || crate::shutdown::requested() {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        true
    }
}

/// How [`Inbox::wait_for_last`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerEnd {
    LastMessage,
    Gone,
    Timeout,
}

/// What a wait on an [`Inbox`] ended with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Received<T> {
    Message(T),
    /// The deadline passed with nothing received.
    Timeout,
    /// A shutdown was requested while waiting.
    Shutdown,
}

/// Subscriber side of a topic, with a listener of its companion event service
/// when the process waits with the `event` strategy.
pub struct Inbox<T: Debug + Copy + ZeroCopySend + 'static> {
    _service: pubsub_factory::PortFactory<ipc::Service, T, ()>,
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Option<Listener<ipc::Service>>,
    _event: Option<event_factory::PortFactory<ipc::Service>>,
    wake: WakeStrategy,
    margin_ns: u64,
}

/// Poll interval of the `event` strategy on a topic without an event service, ns.
const EVENTLESS_POLL_NS: u64 = 200_000;

/// Shortest event wait, µs (see `recv_until`).
const MIN_EVENT_WAIT_US: u64 = 20;

/// Longest single block in an event wait, so that a shutdown request is seen promptly.
const EVENT_SLICE: Duration = Duration::from_millis(10);

/// Near a deadline the event wait gives way to polling with precise
/// `clock_nanosleep` steps of this length.
const NEAR_DEADLINE_POLL_NS: u64 = 50_000;

/// How late a timed event wait can return, measured once per process
/// ([`measure_event_overshoot`]); 0 until measured. iceoryx2's event is a unix
/// datagram socket whose timeout (`SO_RCVTIMEO`) the kernel rounds up to whole
/// jiffies: a 20 µs wait takes up to two jiffies (8 ms at HZ = 250, 20 ms at
/// HZ = 100). A wait that ends near a deadline would overshoot it by that much,
/// so [`Inbox::recv_until`] waits on the event only until `overshoot` before
/// the deadline and polls the rest.
static EVENT_OVERSHOOT_NS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The largest overshoot of three 20 µs timed waits on `listener` (an event
/// that arrives meanwhile only shortens one), plus a 1 ms guard. Runs once per
/// process, when the first event inbox opens (outside any control tick).
fn measure_event_overshoot(listener: &Listener<ipc::Service>) {
    use std::sync::atomic::Ordering;
    if EVENT_OVERSHOOT_NS.load(Ordering::Relaxed) != 0 {
        return;
    }
    let mut worst = 0u64;
    for _ in 0..3 {
        let t0 = clock::now_ns();
        let _ = listener.timed_wait(|_| {}, Duration::from_micros(MIN_EVENT_WAIT_US));
        worst = worst.max(clock::now_ns().saturating_sub(t0));
    }
    EVENT_OVERSHOOT_NS.store(worst + 1_000_000, Ordering::Relaxed);
}

/// The measured overshoot of a timed event wait (0 before any event inbox opened).
pub fn event_wait_overshoot_ns() -> u64 {
    EVENT_OVERSHOOT_NS.load(std::sync::atomic::Ordering::Relaxed)
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Inbox<T> {
    pub fn open(
        node: &Node,
        name: &str,
        event: Option<&str>,
        settings: PubSubSettings,
        wake: WakeStrategy,
        margin_ns: u64,
    ) -> Result<Self, IpcError> {
        let service = open_pubsub::<T>(node, name, settings)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(settings.subscriber_max_buffer_size)
            .create()
            .map_err(setup(format!("create a subscriber on {name:?}")))?;
        let (listener, _event) = match (event, wake) {
            (Some(ev), WakeStrategy::Event) => {
                let f = open_event(node, ev)?;
                let l = f.listener_builder().create().map_err(setup(format!("create a listener on {ev:?}")))?;
                measure_event_overshoot(&l);
                (Some(l), Some(f))
            }
            (Some(ev), _) => {
                // Open (or create) the event service so that its settings are
                // checked, without attaching a listener.
                (None, Some(open_event(node, ev)?))
            }
            _ => (None, None),
        };
        Ok(Self { _service: service, subscriber, listener, _event, wake, margin_ns })
    }

    /// Takes the oldest message, if any, without waiting.
    #[inline]
    pub fn try_recv(&self) -> Result<Option<T>, IpcError> {
        match self.subscriber.receive().map_err(IpcError::Receive)? {
            Some(sample) => Ok(Some(*sample.payload())),
            None => Ok(None),
        }
    }

    /// Waits for the next message until `deadline_ns` (absolute, monotonic).
    /// `expected_ns` is when it is expected (used by `sleep-then-spin`: sleeps
    /// until `margin` before it, then polls); `None` means unknown.
    pub fn recv_until(&self, deadline_ns: u64, expected_ns: Option<u64>) -> Result<Received<T>, IpcError> {
        let mut polls: u32 = 0;
        loop {
            if let Some(m) = self.try_recv()? {
                return Ok(Received::Message(m));
            }
            let now = clock::now_ns();
            if now >= deadline_ns {
                return Ok(Received::Timeout);
            }
            polls = polls.wrapping_add(1);
            if polls % 1024 == 0 && crate::shutdown::requested() {
                return Ok(Received::Shutdown);
            }
            match (self.wake, &self.listener) {
                (WakeStrategy::Event, Some(listener)) => {
                    if crate::shutdown::requested() {
                        return Ok(Received::Shutdown);
                    }
                    // Never a zero timeout: the unix-datagram event of iceoryx2 turns
                    // the timeout into SO_RCVTIMEO, where a value that truncates to
                    // 0 µs means "wait forever" (seen: a plant watchdog stuck until
                    // the next command). At least 20 µs, whole microseconds.
                    // Wait on the event only while the wait cannot overshoot the
                    // deadline (jiffy-rounded timeout, see EVENT_OVERSHOOT_NS);
                    // poll the last stretch with precise sleeps.
                    let remaining = deadline_ns - now;
                    let overshoot = event_wait_overshoot_ns();
                    if remaining <= overshoot {
                        clock::sleep_until_ns((now + NEAR_DEADLINE_POLL_NS).min(deadline_ns));
                        continue;
                    }
                    let remaining_us = ((remaining - overshoot) / 1000).max(MIN_EVENT_WAIT_US);
                    let slice = Duration::from_micros(remaining_us).min(EVENT_SLICE);
                    match listener.timed_wait(|_| {}, slice) {
                        Ok(_) => {}
                        // A signal (SIGINT/SIGTERM of our own handler) interrupted the
                        // wait: go round, the shutdown flag is checked above.
                        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
                        Err(_) => return Err(IpcError::Wait),
                    }
                }
                (WakeStrategy::Event, None) => {
                    // No event service to block on (telemetry): poll gently.
                    if crate::shutdown::requested() {
                        return Ok(Received::Shutdown);
                    }
                    clock::sleep_until_ns((now + EVENTLESS_POLL_NS).min(deadline_ns));
                }
                (WakeStrategy::SleepThenSpin, _) => match expected_ns {
                    Some(exp) if now + self.margin_ns < exp => {
                        clock::sleep_until_ns((exp - self.margin_ns).min(deadline_ns));
                    }
                    _ => std::hint::spin_loop(),
                },
                _ => std::hint::spin_loop(),
            }
        }
    }

    /// Number of publishers currently connected to the service.
    pub fn publishers(&self) -> usize {
        self._service.dynamic_config().number_of_publishers()
    }

    /// After this side has sent its last message: waits until the peer's last
    /// message arrives (`is_last`), or the peer's publisher is gone, or `limit`
    /// passes. iceoryx2 drops the samples a subscriber has not read once their
    /// publisher is gone, so a side must not exit before its peer has read its
    /// last message; seeing the peer's last message (or the peer leaving) shows
    /// that the peer is done reading.
    pub fn wait_for_last(&self, limit: Duration, is_last: impl Fn(&T) -> bool) -> Result<PeerEnd, IpcError> {
        let end = clock::now_ns() + limit.as_nanos() as u64;
        loop {
            while let Some(m) = self.try_recv()? {
                if is_last(&m) {
                    return Ok(PeerEnd::LastMessage);
                }
            }
            if self.publishers() == 0 {
                return Ok(PeerEnd::Gone);
            }
            if clock::now_ns() >= end {
                return Ok(PeerEnd::Timeout);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// Drops every message waiting in the buffer; returns how many.
    pub fn drain(&self) -> Result<usize, IpcError> {
        let mut n = 0;
        while self.try_recv()?.is_some() {
            n += 1;
        }
        Ok(n)
    }
}

/// Every file of a domain: those in `/dev/shm` whose name starts with `prefix`
/// (none for an empty prefix), and every file under `root`, recursively. A
/// domain that has been cleaned up has none; tests and the conformance suite
/// use this as their residue check.
pub fn domain_files(prefix: &str, root: &std::path::Path) -> Vec<std::path::PathBuf> {
    fn walk(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                let p = e.path();
                if p.is_dir() {
                    walk(&p, out);
                } else {
                    out.push(p);
                }
            }
        }
    }
    let mut found = Vec::new();
    if !prefix.is_empty() {
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(prefix) {
                    found.push(e.path());
                }
            }
        }
    }
    walk(root, &mut found);
    found
}

/// Removes what iceoryx2 leaves behind in a domain once its last node is gone:
/// the resources of dead nodes, and the domain's persistent global management
/// segment (a 16-byte node counter in `/dev/shm`, which iceoryx2 never deletes).
/// Does nothing while any node of the domain is alive. Returns whether the
/// domain is now empty.
pub fn cleanup_domain(cfg: &IpcConfig) -> Result<bool, IpcError> {
    let config = iceoryx2_config(cfg)?;
    let mut alive = 0usize;
    let mut dead = Vec::new();
    iceoryx2::node::Node::<ipc::Service>::list(&config, |state| {
        match state {
            iceoryx2::node::NodeState::Dead(view) => dead.push(view),
            other => {
                tracing::debug!(node = ?other, "cleanup: a node of the domain is not dead");
                alive += 1
            }
        }
        CallbackProgression::Continue
    })
    .map_err(setup("list the nodes of the domain"))?;
    for view in dead {
        let _ = view.try_remove_stale_resources();
    }
    // The instance lock files of processes that are gone (crate::instance_lock).
    crate::instance_lock::remove_stale(&root_and_prefix(&config).0);
    if alive > 0 {
        return Ok(false);
    }
    // SAFETY: iceoryx2 requires that no other process uses the domain; we have
    // just seen that no node of it is alive. A node created in the instant
    // between the check and the removal would recreate the counter segment.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) }
        .map_err(setup("remove the global management segment"))?;
    Ok(true)
}
