//! Pins the wire layout. A driver in C or Python reads these offsets, so a
//! change to any of them is a protocol change: this test fails until the table
//! below is updated *and* PROTOCOL_VERSION is bumped to the table's version.

use rtarm_protocol::*;
use std::mem::{align_of, offset_of, size_of};

/// The version the table below describes.
const PINNED_VERSION: u32 = 3;

fn check(name: &str, size: usize, expected_size: usize, fields: &[(&str, usize, usize)]) {
    let mut wrong = Vec::new();
    if size != expected_size {
        wrong.push(format!("size_of::<{name}>() = {size}, pinned {expected_size}"));
    }
    for &(field, offset, expected) in fields {
        if offset != expected {
            wrong.push(format!("{name}.{field} at offset {offset}, pinned {expected}"));
        }
    }
    assert!(
        wrong.is_empty(),
        "wire layout of {name} changed: {wrong:?}. Update the table in protocol/tests/layout.rs, \
         docs/protocol.md and bump PROTOCOL_VERSION"
    );
}

#[test]
fn protocol_version_is_the_pinned_one() {
    assert_eq!(
        PROTOCOL_VERSION, PINNED_VERSION,
        "PROTOCOL_VERSION changed: re-pin the layout table for the new version"
    );
}

#[test]
fn header_layout_is_pinned() {
    check(
        "Header",
        size_of::<Header>(),
        24,
        &[
            ("protocol_version", offset_of!(Header, protocol_version), 0),
            ("instance_id", offset_of!(Header, instance_id), 4),
            ("seq", offset_of!(Header, seq), 8),
            ("stamp_ns", offset_of!(Header, stamp_ns), 16),
        ],
    );
}

#[test]
fn joint_state_layout_is_pinned() {
    check(
        "JointState",
        size_of::<JointState>(),
        120,
        &[
            ("header", offset_of!(JointState, header), 0),
            ("t_s", offset_of!(JointState, t_s), 24),
            ("status", offset_of!(JointState, status), 32),
            ("session", offset_of!(JointState, session), 36),
            ("theta", offset_of!(JointState, theta), 40),
            ("theta_dot", offset_of!(JointState, theta_dot), 64),
            ("x", offset_of!(JointState, x), 88),
            ("x_dot", offset_of!(JointState, x_dot), 104),
        ],
    );
}

#[test]
fn torque_command_layout_is_pinned() {
    check(
        "TorqueCommand",
        size_of::<TorqueCommand>(),
        64,
        &[
            ("header", offset_of!(TorqueCommand, header), 0),
            ("state_seq", offset_of!(TorqueCommand, state_seq), 24),
            ("mode", offset_of!(TorqueCommand, mode), 32),
            ("flags", offset_of!(TorqueCommand, flags), 36),
            ("tau", offset_of!(TorqueCommand, tau), 40),
        ],
    );
}

#[test]
fn telemetry_layout_is_pinned() {
    check(
        "Telemetry",
        size_of::<Telemetry>(),
        472,
        &[
            ("header", offset_of!(Telemetry, header), 0),
            ("state_seq", offset_of!(Telemetry, state_seq), 24),
            ("t_s", offset_of!(Telemetry, t_s), 32),
            ("state_t_s", offset_of!(Telemetry, state_t_s), 40),
            ("theta", offset_of!(Telemetry, theta), 48),
            ("theta_dot", offset_of!(Telemetry, theta_dot), 72),
            ("x", offset_of!(Telemetry, x), 96),
            ("x_dot", offset_of!(Telemetry, x_dot), 112),
            ("tau", offset_of!(Telemetry, tau), 128),
            ("x_d", offset_of!(Telemetry, x_d), 152),
            ("e", offset_of!(Telemetry, e), 168),
            ("beta", offset_of!(Telemetry, beta), 184),
            ("y_a", offset_of!(Telemetry, y_a), 192),
            ("z", offset_of!(Telemetry, z), 200),
            ("y", offset_of!(Telemetry, y), 224),
            ("p", offset_of!(Telemetry, p), 240),
            ("phi_hat", offset_of!(Telemetry, phi_hat), 264),
            ("wake_latency_ns", offset_of!(Telemetry, wake_latency_ns), 336),
            ("compute_ns", offset_of!(Telemetry, compute_ns), 344),
            ("round_trip_ns", offset_of!(Telemetry, round_trip_ns), 352),
            ("deadline_misses", offset_of!(Telemetry, deadline_misses), 360),
            ("projection_newton_steps", offset_of!(Telemetry, projection_newton_steps), 368),
            ("flags", offset_of!(Telemetry, flags), 372),
            ("fault", offset_of!(Telemetry, fault), 376),
            ("fault_detail", offset_of!(Telemetry, fault_detail), 380),
            ("skipped_periods", offset_of!(Telemetry, skipped_periods), 384),
            ("rt_flags", offset_of!(Telemetry, rt_flags), 392),
            ("rt_priority", offset_of!(Telemetry, rt_priority), 396),
            ("heap_allocations", offset_of!(Telemetry, heap_allocations), 400),
            ("state_status", offset_of!(Telemetry, state_status), 404),
            ("fault_count", offset_of!(Telemetry, fault_count), 408),
            ("resyncs", offset_of!(Telemetry, resyncs), 412),
            ("shaping_flags", offset_of!(Telemetry, shaping_flags), 416),
            ("param_revision", offset_of!(Telemetry, param_revision), 420),
            ("gains", offset_of!(Telemetry, gains), 424),
        ],
    );
}

#[test]
fn param_request_layout_is_pinned() {
    check(
        "ParamRequest",
        size_of::<ParamRequest>(),
        80,
        &[
            ("header", offset_of!(ParamRequest, header), 0),
            ("op", offset_of!(ParamRequest, op), 24),
            ("set_mask", offset_of!(ParamRequest, set_mask), 28),
            ("gains", offset_of!(ParamRequest, gains), 32),
        ],
    );
}

#[test]
fn param_response_layout_is_pinned() {
    check(
        "ParamResponse",
        size_of::<ParamResponse>(),
        328,
        &[
            ("header", offset_of!(ParamResponse, header), 0),
            ("request_seq", offset_of!(ParamResponse, request_seq), 24),
            ("status", offset_of!(ParamResponse, status), 32),
            ("field", offset_of!(ParamResponse, field), 36),
            ("revision", offset_of!(ParamResponse, revision), 40),
            ("_reserved", offset_of!(ParamResponse, _reserved), 44),
            ("effective_tick", offset_of!(ParamResponse, effective_tick), 48),
            ("gains", offset_of!(ParamResponse, gains), 56),
            ("min", offset_of!(ParamResponse, min), 104),
            ("max", offset_of!(ParamResponse, max), 152),
            ("reason", offset_of!(ParamResponse, reason), 200),
        ],
    );
}

#[test]
fn messages_are_eight_byte_aligned_with_no_tail_padding() {
    assert_eq!(align_of::<JointState>(), 8);
    assert_eq!(align_of::<TorqueCommand>(), 8);
    assert_eq!(align_of::<Telemetry>(), 8);
    assert_eq!(align_of::<ParamRequest>(), 8);
    assert_eq!(align_of::<ParamResponse>(), 8);
}

#[test]
fn instance_id_is_fnv1a_32() {
    // Reference values of 32-bit FNV-1a (offset basis 2166136261, prime 16777619).
    assert_eq!(instance_id(""), 0x811c_9dc5);
    assert_eq!(instance_id("a"), 0xe40c_292c);
    assert_eq!(instance_id("foobar"), 0xbf9c_f968);
}

#[test]
fn instance_prefix_is_validated() {
    assert!(Instance::new("rtarm").is_ok());
    assert!(Instance::new("robot-2_a").is_ok());
    for bad in ["", "a/b", "a b", "ä", &"x".repeat(65)] {
        let err = Instance::new(bad).unwrap_err();
        assert!(err.to_string().contains("1-64 characters"), "{err}");
    }
    let i = Instance::new("r1").unwrap();
    assert_eq!(i.state_service(), "rtarm/r1/plant/state");
    assert_eq!(i.command_service(), "rtarm/r1/controller/command");
    assert_eq!(i.telemetry_service(), "rtarm/r1/controller/telemetry");
}

#[test]
fn type_name_constants_are_the_payloads_iceoryx2_type_names() {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: type_name only returns the #[type_name] string of the type.
    let names = unsafe {
        [
            <Header as ZeroCopySend>::type_name(),
            <JointState as ZeroCopySend>::type_name(),
            <TorqueCommand as ZeroCopySend>::type_name(),
            <Telemetry as ZeroCopySend>::type_name(),
            <ParamRequest as ZeroCopySend>::type_name(),
            <ParamResponse as ZeroCopySend>::type_name(),
        ]
    };
    assert_eq!(
        names,
        [
            type_name::HEADER,
            type_name::JOINT_STATE,
            type_name::TORQUE_COMMAND,
            type_name::TELEMETRY,
            type_name::PARAM_REQUEST,
            type_name::PARAM_RESPONSE
        ]
    );
}

#[test]
fn service_names_are_prefix_instance_suffix() {
    let i = Instance::new("arm-7").unwrap();
    assert_eq!(i.state_service(), "rtarm/arm-7/plant/state");
    assert_eq!(i.state_event(), "rtarm/arm-7/plant/state-ready");
    assert_eq!(i.command_service(), "rtarm/arm-7/controller/command");
    assert_eq!(i.command_event(), "rtarm/arm-7/controller/command-ready");
    assert_eq!(i.telemetry_service(), "rtarm/arm-7/controller/telemetry");
    assert_eq!(i.params_service(), "rtarm/arm-7/controller/params");
    assert_eq!(format!("{SERVICE_PREFIX}arm-7{}", service_suffix::STATE), i.state_service());
}
