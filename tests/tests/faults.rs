//! Fault injection with real processes: a scripted plant (this test) feeds the
//! real `rtarm-daemon` corrupted, replayed and foreign state messages, and a
//! scripted controller feeds the real `rtarm-plant-sim` bad commands and stops
//! answering. Every case asserts the fault code, the safe answer, the recovery
//! and no /dev/shm residue.

use iceoryx2::prelude::BackpressureStrategy;
use rtarm_ipc::{clock, open_node, Inbox, Outbox, Pacing, PubSubSettings, Received, WakeStrategy};
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_protocol::{
    command_mode, fault_code, state_status, telemetry_flags, Header, Instance, JointState, Telemetry, TorqueCommand,
    PROTOCOL_VERSION,
};
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain};
use std::time::Duration;

/// A plausible state of the paper arm at tick `seq` of `session`.
fn state(inst: &Instance, session: u32, seq: u64) -> JointState {
    let s = paper_scenario(None);
    let geometry = s.plant.geometry;
    let theta = rtarm_model::VecN::from(s.initial.theta_rad);
    let x = geometry.forward(&theta);
    JointState {
        header: Header::new(inst.id(), seq, clock::now_ns()),
        t_s: seq as f64 * 1e-3,
        status: 0,
        session,
        theta: s.initial.theta_rad,
        theta_dot: [0.0; 3],
        x: [x[0], x[1]],
        x_dot: [0.0; 2],
    }
}

struct ScriptedPlant {
    _d: Domain,
    inst: Instance,
    _node: rtarm_ipc::Node,
    out: Outbox<JointState>,
    cmds: Inbox<TorqueCommand>,
    tel: Inbox<Telemetry>,
    daemon: rtarm_system_tests::Proc,
}

impl ScriptedPlant {
    /// The real daemon (fast pacing, 100 ms peer timeout) against this test as its plant.
    fn start(name: &str) -> Self {
        let d = Domain::new(name);
        let o = ipc_options(&d, Pacing::Fast);
        let s = paper_scenario(None);
        let mut dc = daemon_config(&s, &o);
        dc.run.ticks = None;
        dc.timing.peer_timeout_ms = 100;
        let inst = Instance::new(&d.instance).unwrap();
        let node = open_node(&d.ipc(), "scripted-plant").unwrap();
        let out = Outbox::<JointState>::open(&node, &inst.state_service(), Some(&inst.state_event()), PubSubSettings::LOCKSTEP, BackpressureStrategy::DiscardData).unwrap();
        let cmds = Inbox::<TorqueCommand>::open(&node, &inst.command_service(), Some(&inst.command_event()), PubSubSettings::LOCKSTEP, WakeStrategy::Spin, 0).unwrap();
        let tel = Inbox::<Telemetry>::open(&node, &inst.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Spin, 0).unwrap();
        let daemon = spawn(&d, &o.daemon_bin, "daemon", &dc);
        assert!(out.wait_for_subscribers(1, Duration::from_secs(10)), "the daemon subscribed");
        ScriptedPlant { _d: d, inst, _node: node, out, cmds, tel, daemon }
    }

    fn send(&self, m: &JointState) {
        self.out.send(m).unwrap();
    }

    /// The next command, within 2 s.
    fn command(&self) -> TorqueCommand {
        match self.cmds.recv_until(clock::now_ns() + 2_000_000_000, None).unwrap() {
            Received::Message(c) => c,
            other => panic!("no command ({other:?}); daemon log:\n{}", self.daemon.log_text()),
        }
    }

    fn telemetry(&self) -> Vec<Telemetry> {
        let mut v = Vec::new();
        while let Some(t) = self.tel.try_recv().unwrap() {
            v.push(t);
        }
        v
    }

    /// Runs `n` good ticks from `seq`; returns the next seq.
    fn good_ticks(&self, session: u32, seq: u64, n: u64) -> u64 {
        for k in seq..seq + n {
            self.send(&state(&self.inst, session, k));
            let c = self.command();
            assert_eq!((c.state_seq, c.mode), (k, command_mode::CONTROL), "tick {k}");
        }
        seq + n
    }

    fn finish(mut self) {
        self.daemon.signal(15);
        let st = self.daemon.wait(Duration::from_secs(10));
        assert!(st.success(), "daemon {st}:\n{}", self.daemon.log_text());
        let d = std::mem::replace(&mut self._d, Domain::new("unused"));
        drop(self);
        rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
        d.assert_no_residue();
    }
}

#[test]
fn corrupted_states_are_rejected_with_their_fault_code_and_answered_safe() {
    let p = ScriptedPlant::start("corrupt_states");
    let session = 7;
    let mut seq = p.good_ticks(session, 0, 20);
    let cases: Vec<(&str, JointState, u32)> = vec![
        ("NaN theta", JointState { theta: [f64::NAN, 0.5, 3.3], ..state(&p.inst, session, seq) }, fault_code::BAD_VALUE),
        ("inf theta_dot", JointState { theta_dot: [0.0, f64::INFINITY, 0.0], ..state(&p.inst, session, seq) }, fault_code::BAD_VALUE),
        ("huge x", JointState { x: [1e12, 0.0], ..state(&p.inst, session, seq) }, fault_code::BAD_VALUE),
        (
            "wrong version",
            JointState { header: Header { protocol_version: PROTOCOL_VERSION + 1, ..Header::new(p.inst.id(), seq, 0) }, ..state(&p.inst, session, seq) },
            fault_code::BAD_HEADER,
        ),
        ("wrong instance", JointState { header: Header::new(p.inst.id() ^ 1, seq, 0), ..state(&p.inst, session, seq) }, fault_code::BAD_HEADER),
    ];
    for (what, bad, code) in cases {
        p.telemetry();
        p.send(&bad);
        let c = p.command();
        assert_eq!(c.mode, command_mode::SAFE, "{what}: answered with the safe command");
        assert_eq!(c.tau, [0.0; 3], "{what}");
        std::thread::sleep(Duration::from_millis(20));
        let tel = p.telemetry();
        let rec = tel.iter().find(|t| t.fault == code).unwrap_or_else(|| panic!("{what}: no telemetry with fault {code}: {tel:?}"));
        assert_ne!(rec.flags & telemetry_flags::SAFE_COMMAND, 0, "{what}");
        assert_ne!(rec.flags & telemetry_flags::HOLDING, 0, "{what}: the daemon holds");
        // Recovery: the next genuine state re-syncs the daemon and control resumes.
        p.send(&state(&p.inst, session, seq));
        let c = p.command();
        assert_eq!((c.state_seq, c.mode), (seq, command_mode::CONTROL), "{what}: control resumes");
        std::thread::sleep(Duration::from_millis(5));
        let tel = p.telemetry();
        assert!(tel.iter().any(|t| t.flags & telemetry_flags::RESYNC != 0 && t.state_seq == seq), "{what}: re-sync recorded");
        seq += 1;
        seq = p.good_ticks(session, seq, 5);
    }
    let last = p.telemetry();
    let _ = last;
    p.finish();
}

#[test]
fn replayed_and_reordered_states_are_detected_and_never_controlled_from() {
    let p = ScriptedPlant::start("replay");
    let session = 9;
    let seq = p.good_ticks(session, 0, 30);
    p.telemetry();
    // Replay state 29 and reorder: state 10 arrives late.
    for old in [seq - 1, 10] {
        p.send(&state(&p.inst, session, old));
        let c = p.command();
        assert_eq!((c.state_seq, c.mode), (old, command_mode::SAFE));
    }
    std::thread::sleep(Duration::from_millis(10));
    let tel = p.telemetry();
    let seq_faults: Vec<u64> = tel.iter().filter(|t| t.fault == fault_code::BAD_SEQUENCE).map(|t| t.state_seq).collect();
    assert_eq!(seq_faults, vec![seq - 1, 10]);
    assert!(tel.iter().all(|t| t.flags & telemetry_flags::HOLDING == 0), "a replay does not interrupt control");
    // The genuine sequence goes on without a re-sync.
    p.send(&state(&p.inst, session, seq));
    assert_eq!(p.command().mode, command_mode::CONTROL);
    std::thread::sleep(Duration::from_millis(5));
    let tel = p.telemetry();
    let t = tel.iter().find(|t| t.state_seq == seq && t.fault == 0).unwrap();
    assert_eq!(t.flags & telemetry_flags::RESYNC, 0);
    assert_eq!(t.fault_count, 2);
    p.finish();
}

#[test]
fn a_stalled_plant_is_detected_within_the_peer_timeout_and_a_restarted_one_is_resynced() {
    let p = ScriptedPlant::start("stall");
    let seq = p.good_ticks(1, 0, 50);
    p.telemetry();
    let stalled_at = clock::now_ns();
    // No state for 300 ms: the daemon (peer timeout 100 ms) holds and sends the safe command.
    let c = p.command();
    let detected_after_ms = (clock::now_ns() - stalled_at) as f64 / 1e6;
    assert_eq!(c.mode, command_mode::SAFE);
    assert!((90.0..400.0).contains(&detected_after_ms), "detected after {detected_after_ms} ms");
    std::thread::sleep(Duration::from_millis(50));
    let tel = p.telemetry();
    assert!(tel.iter().any(|t| t.fault == fault_code::PEER_TIMEOUT && t.flags & telemetry_flags::HOLDING != 0), "{tel:?}");
    // A restarted plant: new session, sequence from 0. The daemon re-syncs.
    let _ = p.cmds.drain();
    p.send(&state(&p.inst, 2, 0));
    let c = loop {
        let c = p.command();
        if c.mode == command_mode::CONTROL {
            break c;
        }
    };
    assert_eq!(c.state_seq, 0);
    let _ = seq;
    p.good_ticks(2, 1, 10);
    std::thread::sleep(Duration::from_millis(5));
    let tel = p.telemetry();
    assert!(tel.iter().any(|t| t.flags & telemetry_flags::RESYNC != 0 && t.state_seq == 0 && t.resyncs >= 1));
    p.finish();
}

#[test]
fn plant_watchdog_applies_the_safe_torque_latches_and_only_a_reset_clears_it() {
    // The real plant against this test as its controller.
    let d = Domain::new("watchdog");
    let o = ipc_options(&d, Pacing::Fast);
    let s = paper_scenario(None);
    let mut pc = plant_config(&s, &o);
    pc.run.ticks = None;
    pc.watchdog.deadline_ms = 20.0;
    pc.watchdog.latch_after_misses = 5;
    let inst = Instance::new(&d.instance).unwrap();
    let node = open_node(&d.ipc(), "scripted-controller").unwrap();
    let states = Inbox::<JointState>::open(&node, &inst.state_service(), Some(&inst.state_event()), PubSubSettings::LOCKSTEP, WakeStrategy::Spin, 0).unwrap();
    let cmds = Outbox::<TorqueCommand>::open(&node, &inst.command_service(), Some(&inst.command_event()), PubSubSettings::LOCKSTEP, BackpressureStrategy::DiscardData).unwrap();
    let mut plant = spawn(&d, &o.plant_bin, "plant", &pc);
    let next = |what: &str| match states.recv_until(clock::now_ns() + 2_000_000_000, None).unwrap() {
        Received::Message(m) => m,
        other => panic!("{what}: no state ({other:?})"),
    };
    let command = |seq: u64, mode: u32, tau: [f64; 3]| {
        cmds.send(&TorqueCommand { header: Header::new(inst.id(), seq, clock::now_ns()), state_seq: seq, mode, flags: 0, tau }).unwrap();
    };
    let mut st = next("first");
    for _ in 0..10 {
        command(st.header.seq, command_mode::CONTROL, [0.1, 0.0, 0.0]);
        st = next("control");
        assert_eq!(st.status, 0);
    }
    // A NaN torque is not applied: the safe torque is, and the state says so.
    command(st.header.seq, command_mode::CONTROL, [f64::NAN, 0.0, 0.0]);
    st = next("nan");
    assert_eq!(st.status, state_status::SAFE_TORQUE);
    // Silence: each missing command costs the 20 ms deadline, then the safe torque.
    let silent_from = clock::now_ns();
    let mut statuses = Vec::new();
    for _ in 0..7 {
        st = next("silent");
        statuses.push(st.status);
    }
    let per_state_ms = (clock::now_ns() - silent_from) as f64 / 1e6 / 7.0;
    assert!(per_state_ms >= 19.0, "the plant waited its deadline: {per_state_ms} ms per state");
    assert_eq!(statuses[..4], [state_status::SAFE_TORQUE; 4]);
    assert_eq!(statuses[4..], [state_status::SAFE_TORQUE | state_status::COMM_LOST; 3], "latched after 5 misses");
    // A control command does not clear the latch ...
    command(st.header.seq, command_mode::CONTROL, [0.1, 0.0, 0.0]);
    st = next("after control while latched");
    assert_ne!(st.status & state_status::COMM_LOST, 0);
    // ... a reset does.
    command(st.header.seq, command_mode::RESET, [0.0; 3]);
    st = next("after reset");
    assert_eq!(st.status, 0);
    command(st.header.seq, command_mode::CONTROL, [0.1, 0.0, 0.0]);
    st = next("control again");
    assert_eq!(st.status, 0);
    plant.signal(15);
    let ps = plant.wait(Duration::from_secs(5));
    assert!(ps.success(), "{}", plant.log_text());
    drop((states, cmds, node, plant));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}
