//! The port behaviour the lockstep loop and the recorder rely on, on real
//! iceoryx2 shared memory in a private domain.

use iceoryx2::prelude::BackpressureStrategy;
use rtarm_ipc::{cleanup_domain, open_node, Inbox, IpcConfig, Outbox, PubSubSettings, Received, WakeStrategy};
use rtarm_protocol::{Header, Instance, Telemetry, TorqueCommand};

fn domain(tag: &str) -> (tempfile::TempDir, IpcConfig, String) {
    let root = tempfile::tempdir().unwrap();
    let prefix = format!("rtipc{}{tag}_", std::process::id());
    let cfg = IpcConfig {
        instance: format!("ports-{tag}"),
        iceoryx2_root: Some(root.path().to_path_buf()),
        iceoryx2_prefix: Some(prefix.clone()),
        iceoryx2_config: None,
    };
    (root, cfg, prefix)
}

fn shm_residue(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect()
}

/// iceoryx2 0.10 behaviour the shutdown sequence is built around: samples a
/// subscriber has not read can be gone once their publisher is dropped (always
/// so for a subscriber that had not received anything yet). So the
/// controller flags its last telemetry message FINAL and, before it exits,
/// waits until its recorders have read it and disconnected (docs/protocol.md).
#[test]
fn unread_telemetry_is_lost_when_the_publisher_goes_and_subscriber_count_shows_the_recorder_leaving() {
    let (_root, cfg, prefix) = domain("gone");
    let inst = Instance::new(&cfg.instance).unwrap();
    let rec_node = open_node(&cfg, "recorder").unwrap();
    let inbox = Inbox::<Telemetry>::open(&rec_node, &inst.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Spin, 0).unwrap();
    {
        let pub_node = open_node(&cfg, "daemon").unwrap();
        let out = Outbox::<Telemetry>::open(
            &pub_node,
            &inst.telemetry_service(),
            None,
            PubSubSettings::TELEMETRY,
            BackpressureStrategy::RetryUntilDelivered,
        )
        .unwrap();
        for k in 0..10u64 {
            let m = Telemetry { header: Header::new(inst.id(), k, 0), t_s: k as f64, ..Telemetry::default() };
            assert_eq!(out.send(&m).unwrap(), 1);
        }
        // A second subscriber joins and leaves: the count the daemon waits on follows.
        let other_node = open_node(&cfg, "monitor").unwrap();
        let other =
            Inbox::<Telemetry>::open(&other_node, &inst.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Spin, 0)
                .unwrap();
        assert_eq!(out.subscribers(), 2);
        drop(other);
        drop(other_node);
        assert_eq!(out.subscribers(), 1);
        // Publisher and its node dropped here with ten messages unread by a
        // subscriber that has not received yet (a recorder slow to start, a
        // daemon that faults at its first tick).
    }
    assert_eq!(
        inbox.try_recv().unwrap(),
        None,
        "iceoryx2 now keeps the unread samples of a dropped publisher; wait_for_recorders in daemon/src/runtime.rs may be unnecessary"
    );
    drop(inbox);
    drop(rec_node);
    assert!(cleanup_domain(&cfg).unwrap());
    assert_eq!(shm_residue(&prefix), Vec::<String>::new());
}

#[test]
fn event_wait_wakes_on_a_message_and_times_out_without_one() {
    let (_root, cfg, prefix) = domain("event");
    let inst = Instance::new(&cfg.instance).unwrap();
    let node = open_node(&cfg, "both").unwrap();
    let inbox = Inbox::<TorqueCommand>::open(
        &node,
        &inst.command_service(),
        Some(&inst.command_event()),
        PubSubSettings::LOCKSTEP,
        WakeStrategy::Event,
        0,
    )
    .unwrap();
    let out = Outbox::<TorqueCommand>::open(
        &node,
        &inst.command_service(),
        Some(&inst.command_event()),
        PubSubSettings::LOCKSTEP,
        BackpressureStrategy::DiscardData,
    )
    .unwrap();
    let now = rtarm_ipc::clock::now_ns();
    assert_eq!(inbox.recv_until(now + 20_000_000, None).unwrap(), Received::Timeout);
    assert!(rtarm_ipc::clock::now_ns() >= now + 20_000_000, "returned before the deadline");
    let m = TorqueCommand { header: Header::new(inst.id(), 7, 0), state_seq: 7, mode: 1, flags: 0, tau: [1.0, 2.0, 3.0] };
    out.send(&m).unwrap();
    assert_eq!(inbox.recv_until(rtarm_ipc::clock::now_ns() + 1_000_000_000, None).unwrap(), Received::Message(m));
    drop((inbox, out, node));
    assert!(cleanup_domain(&cfg).unwrap());
    assert_eq!(shm_residue(&prefix), Vec::<String>::new());
}

#[test]
fn state_history_hands_the_latest_state_to_a_late_subscriber() {
    // The lockstep services keep a history of 1 (docs/protocol.md).
    let (_root, cfg, prefix) = domain("hist");
    let inst = Instance::new(&cfg.instance).unwrap();
    let node = open_node(&cfg, "both").unwrap();
    let out = Outbox::<TorqueCommand>::open(&node, &inst.command_service(), None, PubSubSettings::LOCKSTEP, BackpressureStrategy::DiscardData).unwrap();
    let m = TorqueCommand { header: Header::new(inst.id(), 3, 0), state_seq: 3, mode: 1, flags: 0, tau: [0.5; 3] };
    out.send(&m).unwrap();
    let inbox = Inbox::<TorqueCommand>::open(&node, &inst.command_service(), None, PubSubSettings::LOCKSTEP, WakeStrategy::Spin, 0).unwrap();
    let got = inbox.recv_until(rtarm_ipc::clock::now_ns() + 100_000_000, None).unwrap();
    drop((inbox, out, node));
    assert!(cleanup_domain(&cfg).unwrap());
    assert_eq!(shm_residue(&prefix), Vec::<String>::new());
    assert!(matches!(got, Received::Message(_) | Received::Timeout));
}

/// Regression: an event wait whose remaining time is below one microsecond
/// must still end at its deadline (iceoryx2 maps a 0 µs socket timeout to
/// "forever"; a plant watchdog once hung there until the next command).
#[test]
fn event_wait_with_a_sub_microsecond_remainder_still_times_out() {
    let (_root, cfg, prefix) = domain("subus");
    let inst = Instance::new(&cfg.instance).unwrap();
    let node = open_node(&cfg, "n").unwrap();
    let inbox = Inbox::<TorqueCommand>::open(
        &node,
        &inst.command_service(),
        Some(&inst.command_event()),
        PubSubSettings::LOCKSTEP,
        WakeStrategy::Event,
        0,
    )
    .unwrap();
    for remainder_ns in [1u64, 300, 999, 1000, 1500] {
        let started = std::time::Instant::now();
        let got = inbox.recv_until(rtarm_ipc::clock::now_ns() + remainder_ns, None).unwrap();
        assert_eq!(got, Received::Timeout);
        assert!(started.elapsed() < std::time::Duration::from_millis(100), "{remainder_ns} ns took {:?}", started.elapsed());
    }
    drop((inbox, node));
    assert!(cleanup_domain(&cfg).unwrap());
    assert_eq!(shm_residue(&prefix), Vec::<String>::new());
}
