//! Heap allocations of the IPC operations of a control tick, counted on the
//! calling thread by the workspace's counting allocator
//! (`rtarm_ipc::alloc_count`): the loop's budget is what this test pins.

use iceoryx2::prelude::BackpressureStrategy;
use rtarm_ipc::alloc_count::{CountingAllocator, ThreadAllocations};
use rtarm_ipc::{cleanup_domain, open_node, Inbox, IpcConfig, Outbox, PubSubSettings, Received, WakeStrategy};
use rtarm_protocol::{Header, Instance, JointState, TorqueCommand};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

// The budget per call, after warm-up, with the iceoryx2 of Cargo.lock (0.10.0).
//
// Every send allocates exactly once: `Publisher::loan_uninit` wraps the loaned
// chunk in a fresh `Arc<ChunkMutInnerSharedState>` (iceoryx2
// `port/details/chunk_mut_shared_state.rs`: the Arc's two counters, the
// publisher's Arc and three atomics, 48 bytes), freed again at send. The event
// notification, the receive and the event wait allocate nothing. The daemon's
// steady-state tick (a command and a telemetry send) therefore makes two
// allocations (tests/tests/realtime.rs). A change here after an iceoryx2
// upgrade is a change of that budget: update both, and docs/realtime.md.

/// Allocations of one `Outbox::send`, with or without an event notification.
const SEND_ALLOCS: u64 = 1;
/// Bytes of that allocation (the sample's shared state).
const SEND_BYTES: u64 = 48;
/// `Inbox::try_recv`, with a message waiting or with none: iceoryx2 does not allocate.
const RECV_ALLOCS: u64 = 0;
/// `Inbox::recv_until` woken by the event: iceoryx2 does not allocate.
const WAIT_ALLOCS: u64 = 0;

/// Allocations and bytes of `n` calls of `f` on this thread.
fn count<R>(n: u64, mut f: impl FnMut() -> R) -> ThreadAllocations {
    let before = ThreadAllocations::now().expect("CountingAllocator is the global allocator");
    for _ in 0..n {
        std::hint::black_box(f());
    }
    ThreadAllocations::now().unwrap().since(before)
}

/// `n` calls made exactly `per_call` allocations of `bytes_per_call` bytes each call.
fn assert_budget(what: &str, n: u64, got: ThreadAllocations, per_call: u64, bytes_per_call: u64) {
    eprintln!("{what}: {} allocations, {} bytes in {n} calls", got.count, got.bytes);
    assert_eq!(
        got,
        ThreadAllocations { count: n * per_call, bytes: n * bytes_per_call },
        "{what}: budget {per_call} allocation(s) of {bytes_per_call} bytes per call, {n} calls"
    );
}

#[test]
fn allocations_per_ipc_operation() {
    CountingAllocator::mark_installed();
    // The counter itself: one Vec of 16 bytes is one allocation of 16 bytes.
    assert_eq!(count(1, || vec![1u8; 16]), ThreadAllocations { count: 1, bytes: 16 });

    let root = tempfile::tempdir().unwrap();
    let prefix = format!("rtalloc{}_", std::process::id());
    let cfg = IpcConfig { instance: "alloc".into(), iceoryx2_root: Some(root.path().into()), iceoryx2_prefix: Some(prefix), iceoryx2_config: None };
    let inst = Instance::new("alloc").unwrap();
    let node = open_node(&cfg, "n").unwrap();
    let out = Outbox::<TorqueCommand>::open(&node, &inst.command_service(), Some(&inst.command_event()), PubSubSettings::LOCKSTEP, BackpressureStrategy::DiscardData).unwrap();
    let inbox = Inbox::<TorqueCommand>::open(&node, &inst.command_service(), Some(&inst.command_event()), PubSubSettings::LOCKSTEP, WakeStrategy::Event, 0).unwrap();
    let sout = Outbox::<JointState>::open(&node, &inst.state_service(), None, PubSubSettings::LOCKSTEP, BackpressureStrategy::DiscardData).unwrap();
    let sin = Inbox::<JointState>::open(&node, &inst.state_service(), None, PubSubSettings::LOCKSTEP, WakeStrategy::Spin, 0).unwrap();
    let m = TorqueCommand { header: Header::new(inst.id(), 0, 0), ..TorqueCommand::default() };

    // Warm up both pairs (connections, lazily created buffers). The first send
    // of a publisher connects it to the subscriber (and to the listener) and
    // allocates for that (measured: command with event 145 allocations, 3909
    // bytes; state 29, 944): not part of the per-tick budget, so not pinned, only shown.
    let first = count(1, || out.send(&m).unwrap());
    let first_state = count(1, || sout.send(&JointState::default()).unwrap());
    eprintln!("first send of a publisher (connection set-up): command {first:?}, state {first_state:?}");
    for _ in 0..100 {
        out.send(&m).unwrap();
        assert!(inbox.try_recv().unwrap().is_some());
        sout.send(&JointState::default()).unwrap();
        assert!(sin.try_recv().unwrap().is_some());
    }
    // Drain the message of the first send: the "empty try_recv" below finds none.
    while sin.try_recv().unwrap().is_some() {}

    let n = 1000;
    assert_budget("send+notify", n, count(n, || out.send(&m).unwrap()), SEND_ALLOCS, SEND_BYTES);
    // The LOCKSTEP buffer keeps the newest messages: the first calls receive one, the rest find none.
    assert_budget("try_recv", n, count(n, || inbox.try_recv().unwrap()), RECV_ALLOCS, 0);
    let waits = 200;
    let wait = count(waits, || {
        out.send(&m).unwrap();
        match inbox.recv_until(rtarm_ipc::clock::now_ns() + 1_000_000_000, None).unwrap() {
            Received::Message(_) => {}
            other => panic!("{other:?}"),
        }
    });
    assert_budget("send+event wait", waits, wait, SEND_ALLOCS + WAIT_ALLOCS, SEND_BYTES);
    assert_budget("empty try_recv", n, count(n, || sin.try_recv().unwrap()), RECV_ALLOCS, 0);
    assert_budget("send without event", n, count(n, || sout.send(&JointState::default()).unwrap()), SEND_ALLOCS, SEND_BYTES);
    // A received message, counted alone.
    sout.send(&JointState::default()).unwrap();
    let got = count(1, || assert!(sin.try_recv().unwrap().is_some()));
    assert_budget("try_recv of a waiting message", 1, got, RECV_ALLOCS, 0);

    drop((out, inbox, sout, sin, node));
    cleanup_domain(&cfg).unwrap();
}
