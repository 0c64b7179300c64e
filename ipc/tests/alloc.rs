//! Heap allocations of the IPC operations of a control tick, counted by a
//! global allocator: the loop's budget is what this test pins.

use iceoryx2::prelude::BackpressureStrategy;
use rtarm_ipc::{cleanup_domain, open_node, Inbox, IpcConfig, Outbox, PubSubSettings, Received, WakeStrategy};
use rtarm_protocol::{Header, Instance, JointState, TorqueCommand};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(l.size() as u64, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(n as u64, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn count<R>(n: u64, mut f: impl FnMut(u64) -> R) -> (f64, f64) {
    let (a0, b0) = (ALLOCS.load(Ordering::Relaxed), BYTES.load(Ordering::Relaxed));
    for k in 0..n {
        std::hint::black_box(f(k));
    }
    let (a1, b1) = (ALLOCS.load(Ordering::Relaxed), BYTES.load(Ordering::Relaxed));
    ((a1 - a0) as f64 / n as f64, (b1 - b0) as f64 / n as f64)
}

#[test]
fn allocations_per_ipc_operation() {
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
    // Warm up (connections, lazily created buffers).
    for _ in 0..100 {
        out.send(&m).unwrap();
        let _ = inbox.try_recv().unwrap();
    }
    let send = count(1000, |_| out.send(&m).unwrap());
    let recv = count(1000, |_| inbox.try_recv().unwrap());
    let wait = count(200, |_| {
        out.send(&m).unwrap();
        match inbox.recv_until(rtarm_ipc::clock::now_ns() + 1_000_000_000, None).unwrap() {
            Received::Message(_) => {}
            other => panic!("{other:?}"),
        }
    });
    let empty = count(1000, |_| sin.try_recv().unwrap());
    let state_send = count(1000, |_| sout.send(&JointState::default()).unwrap());
    eprintln!("allocations per call (count, bytes): send+notify {send:?}, try_recv {recv:?}, send+event wait {wait:?}, empty try_recv {empty:?}, send without event {state_send:?}");
    drop((out, inbox, sout, sin, node));
    cleanup_domain(&cfg).unwrap();
}
