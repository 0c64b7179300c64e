//! The C header of the wire contract, `protocol/include/rtarm_protocol.h`, which the generator
//! in `xtask/src/c_header.rs` writes (settings in `protocol/cbindgen.toml`).
//!
//! * `header_is_up_to_date` fails while the checked-in file differs from what the generator
//!   makes. Regenerate with
//!
//!   ```text
//!   cargo run -p xtask -- c-header
//!   ```
//!
//! * `header_matches_rust_layout_in_c` writes a C program with the sizes, alignments, field
//!   offsets, field sizes and constant values that Rust computes (`size_of`, `offset_of!`, the
//!   constants themselves), compiles it against the generated header with `cc -std=c11 -Wall
//!   -Wextra -Werror -pedantic` (a `static_assert` per number) and runs it: it prints the
//!   layout it sees, which must equal Rust's. `header_compiles_as_cxx` compiles the same
//!   program as C++17. There is no skip: without a compiler these tests fail (CI has gcc).
//! * `tables_cover_the_whole_contract` fails when a wire type, a field or a constant is added
//!   to `protocol/src` but not to the tables below, so the C check never silently covers less
//!   than the contract.

use rtarm_protocol::*;
use std::fmt::Write as _;
use std::fs;
use std::mem::{align_of, offset_of, size_of};
use std::process::{Command, Output};
use std::sync::OnceLock;
use xtask::c_header::{self, REGENERATE_COMMAND};

// ---------------------------------------------------------------------------------------------
// What Rust says: every wire type with every field, and every constant. Kept complete by
// `tables_cover_the_whole_contract`.
// ---------------------------------------------------------------------------------------------

struct TypeLayout {
    /// Rust name; the C name is `rtarm_<name>`.
    name: &'static str,
    size: usize,
    align: usize,
    fields: Vec<FieldLayout>,
}

struct FieldLayout {
    name: &'static str,
    offset: usize,
    size: usize,
}

/// `Name { field, ... }` for each type: size, alignment and per field offset and size.
macro_rules! layouts {
    ($($ty:ident { $($field:ident),* $(,)? })*) => {
        vec![$(TypeLayout {
            name: stringify!($ty),
            size: size_of::<$ty>(),
            align: align_of::<$ty>(),
            fields: vec![$(FieldLayout {
                name: stringify!($field),
                offset: offset_of!($ty, $field),
                size: field_size(|v: &$ty| &v.$field),
            }),*],
        }),*]
    };
}

fn field_size<T, F>(_field: impl Fn(&T) -> &F) -> usize {
    size_of::<F>()
}

struct Constant {
    /// Rust path below the crate root: `N_JOINTS`, `state_status::SHUTDOWN`.
    path: String,
    value: Value,
}

impl Constant {
    /// `RTARM_N_JOINTS`, `RTARM_STATE_STATUS_SHUTDOWN`.
    fn c_name(&self) -> String {
        format!("RTARM_{}", self.path.replace("::", "_").to_uppercase())
    }
}

enum Value {
    /// A C integer literal of the value (with a `ULL`/`LL` suffix).
    Int(String),
    Bool(bool),
    Str(&'static str),
    Strs(Vec<&'static str>),
}

trait ToValue {
    fn to_value(&self) -> Value;
}

macro_rules! int_values {
    ($suffix:literal: $($t:ty),*) => {
        $(impl ToValue for $t {
            fn to_value(&self) -> Value {
                Value::Int(format!("{}{}", self, $suffix))
            }
        })*
    };
}
int_values!("ULL": u8, u16, u32, u64, usize);
int_values!("LL": i8, i16, i32, i64, isize);

impl ToValue for bool {
    fn to_value(&self) -> Value {
        Value::Bool(*self)
    }
}

impl ToValue for &'static str {
    fn to_value(&self) -> Value {
        Value::Str(self)
    }
}

impl<const N: usize> ToValue for [&'static str; N] {
    fn to_value(&self) -> Value {
        Value::Strs(self.to_vec())
    }
}

/// `NAME` or `module::NAME` for each constant, with its value.
macro_rules! constants {
    ($($($seg:ident)::+),* $(,)?) => {
        vec![$(Constant {
            path: [$(stringify!($seg)),+].join("::"),
            value: ToValue::to_value(&$($seg)::+),
        }),*]
    };
}

fn wire_types() -> Vec<TypeLayout> {
    layouts! {
        Header { protocol_version, instance_id, seq, stamp_ns }
        JointState { header, t_s, status, session, theta, theta_dot, x, x_dot }
        TorqueCommand { header, state_seq, mode, flags, tau }
        Telemetry {
            header, state_seq, t_s, state_t_s, theta, theta_dot, x, x_dot, tau, x_d, e, beta, y_a,
            z, y, p, phi_hat, wake_latency_ns, compute_ns, round_trip_ns, deadline_misses,
            projection_newton_steps, flags, fault, fault_detail, skipped_periods, rt_flags,
            rt_priority, heap_allocations, state_status, fault_count, resyncs, shaping_flags,
            param_revision, gains,
        }
        ParamRequest { header, op, set_mask, gains }
        ParamResponse {
            header, request_seq, status, field, revision, _reserved, effective_tick, gains, min,
            max, reason,
        }
    }
}

fn constants() -> Vec<Constant> {
    let faults = Fault::ALL.iter().map(|f| Constant {
        path: format!("fault_code::{}", f.const_name()),
        value: f.code().to_value(),
    });
    let mut constants = constants! {
        N_JOINTS, N_TASK, N_PARAMS, PROTOCOL_VERSION, INSTANCE_MAX_LEN, N_GAINS, PARAM_NO_FIELD,
        PARAM_REASON_LEN,
        state_status::SAFE_TORQUE, state_status::COMM_LOST, state_status::PLANT_FAULT,
        state_status::SHUTDOWN,
        command_mode::CONTROL, command_mode::SAFE, command_mode::RESET,
        command_flags::SHUTDOWN, command_flags::FAULT,
        telemetry_flags::PROJECTION_ACTIVE, telemetry_flags::DEADLINE_MISSED,
        telemetry_flags::SAFE_COMMAND, telemetry_flags::FINAL, telemetry_flags::HOLDING,
        telemetry_flags::RESYNC,
        lockstep_service::SUBSCRIBER_MAX_BUFFER_SIZE, lockstep_service::HISTORY_SIZE,
        lockstep_service::SAFE_OVERFLOW, lockstep_service::MAX_PUBLISHERS,
        lockstep_service::MAX_SUBSCRIBERS, lockstep_service::MAX_NODES,
        lockstep_service::SUBSCRIBER_MAX_BORROWED_SAMPLES,
        telemetry_service::SUBSCRIBER_MAX_BUFFER_SIZE, telemetry_service::HISTORY_SIZE,
        telemetry_service::SAFE_OVERFLOW, telemetry_service::MAX_PUBLISHERS,
        telemetry_service::MAX_SUBSCRIBERS, telemetry_service::MAX_NODES,
        telemetry_service::SUBSCRIBER_MAX_BORROWED_SAMPLES,
        event_service::MAX_NOTIFIERS, event_service::MAX_LISTENERS, event_service::MAX_NODES,
        param_service::MAX_SERVERS, param_service::MAX_CLIENTS, param_service::MAX_NODES,
        param_service::MAX_ACTIVE_REQUESTS_PER_CLIENT, param_service::MAX_LOANED_REQUESTS,
        param_service::MAX_RESPONSE_BUFFER_SIZE,
        param_service::MAX_BORROWED_RESPONSES_PER_PENDING_RESPONSE,
        param_service::SAFE_OVERFLOW_FOR_REQUESTS, param_service::SAFE_OVERFLOW_FOR_RESPONSES,
        param_service::FIRE_AND_FORGET_REQUESTS,
        gain::ALPHA, gain::SIGMA1, gain::SIGMA2, gain::K_N, gain::K_Y, gain::K_S, gain::NAMES,
        param_op::GET, param_op::SET,
        param_status::ACCEPTED, param_status::REJECTED, param_status::BAD_REQUEST,
        SERVICE_PREFIX,
        service_suffix::STATE, service_suffix::STATE_READY, service_suffix::COMMAND,
        service_suffix::COMMAND_READY, service_suffix::TELEMETRY, service_suffix::PARAMS,
        type_name::HEADER, type_name::JOINT_STATE, type_name::TORQUE_COMMAND,
        type_name::TELEMETRY, type_name::PARAM_REQUEST, type_name::PARAM_RESPONSE,
    };
    constants.extend(faults);
    constants
}

// ---------------------------------------------------------------------------------------------
// The tests.
// ---------------------------------------------------------------------------------------------

#[test]
fn header_is_up_to_date() {
    let generated = &generated().header;
    let path = c_header::header_path(&xtask::workspace_root());
    let Ok(current) = fs::read_to_string(&path) else {
        panic!(
            "{} is missing. Generate it with:\n\n    {REGENERATE_COMMAND}\n",
            path.display()
        );
    };
    if let Some(difference) = c_header::first_difference(&current, generated) {
        panic!(
            "{} is stale: it is not what the generator (xtask/src/c_header.rs) makes from \
             protocol/src and protocol/cbindgen.toml ({difference}).\nRegenerate it with:\n\n    \
             {REGENERATE_COMMAND}\n\nand commit it.",
            path.display()
        );
    }
}

#[test]
fn header_banner_says_generated_and_has_the_version() {
    let header = &generated().header;
    let banner = &header[..header.find("\n */\n").expect("the header has no banner")];
    assert!(banner.contains("GENERATED FILE, DO NOT EDIT"), "{banner}");
    assert!(banner.contains(REGENERATE_COMMAND), "{banner}");
    assert!(
        banner.contains(&format!("(protocol version {PROTOCOL_VERSION})")),
        "the banner lacks the protocol version:\n{banner}"
    );
    assert!(header.contains(&format!(
        "#define RTARM_PROTOCOL_VERSION {PROTOCOL_VERSION}\n"
    )));
}

#[test]
fn tables_cover_the_whole_contract() {
    let contract = &generated().contract;
    let mut wrong = Vec::new();

    let table: Vec<(String, Vec<String>)> = wire_types()
        .iter()
        .map(|t| {
            (
                t.name.to_string(),
                t.fields.iter().map(|f| f.name.to_string()).collect(),
            )
        })
        .collect();
    let source = &contract.types;
    for (name, fields) in source {
        match table.iter().find(|(n, _)| n == name) {
            None => wrong.push(format!("wire type {name} is missing from wire_types()")),
            Some((_, listed)) if listed != fields => wrong.push(format!(
                "wire_types() lists {name} {{ {} }}, the source has {name} {{ {} }}",
                listed.join(", "),
                fields.join(", ")
            )),
            Some(_) => {}
        }
    }
    for (name, _) in &table {
        if !source.iter().any(|(n, _)| n == name) {
            wrong.push(format!(
                "wire_types() lists {name}, which is no #[repr(C)] type"
            ));
        }
    }

    let table: Vec<String> = constants().into_iter().map(|c| c.path).collect();
    let source = &contract.constants;
    for path in source {
        if !table.contains(path) {
            wrong.push(format!("constant {path} is missing from constants()"));
        }
    }
    for path in &table {
        if !source.contains(path) {
            wrong.push(format!(
                "constants() lists {path}, which the header generator did not find"
            ));
        }
    }

    assert!(
        wrong.is_empty(),
        "the tables of protocol/tests/c_header.rs do not match protocol/src:\n  {}\nUpdate \
         wire_types() / constants() there (and regenerate the header: {REGENERATE_COMMAND}).",
        wrong.join("\n  ")
    );
}

#[test]
fn header_matches_rust_layout_in_c() {
    let dir = check_program_dir();
    let cc = tool("CC", "cc");
    let exe = dir.path().join("check");
    let output = run(
        Command::new(&cc)
            .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-o"])
            .arg(&exe)
            .arg(dir.path().join("check.c"))
            .current_dir(dir.path()),
        &cc,
    );
    assert_compiled(&output, &cc, "C");
    let output = run(&mut Command::new(&exe), "the compiled check program");
    assert!(
        output.status.success(),
        "the check program failed: {output:?}"
    );
    let printed = String::from_utf8(output.stdout).unwrap();
    let expected = expected_printout();
    if printed != expected {
        let d = c_header::first_difference(&printed, &expected).unwrap();
        panic!(
            "the C program sees another layout than Rust, line {}:\n  C:    {:?}\n  Rust: {:?}",
            d.line, d.old, d.new
        );
    }
}

#[test]
fn header_compiles_as_cxx() {
    let dir = check_program_dir();
    let cxx = tool("CXX", "c++");
    let output = run(
        Command::new(&cxx)
            .args([
                "-std=c++17",
                "-Wall",
                "-Wextra",
                "-Werror",
                "-pedantic",
                "-fsyntax-only",
            ])
            .args(["-x", "c++"])
            .arg(dir.path().join("check.c"))
            .current_dir(dir.path()),
        &cxx,
    );
    assert_compiled(&output, &cxx, "C++");
}

// ---------------------------------------------------------------------------------------------
// The C check program.
// ---------------------------------------------------------------------------------------------

/// A tempdir with the generated header and `check.c`.
fn check_program_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    fs::write(dir.path().join("rtarm_protocol.h"), &generated().header).unwrap();
    fs::write(dir.path().join("check.c"), check_program()).unwrap();
    dir
}

fn check_program() -> String {
    let mut asserts = String::new();
    let mut prints = String::new();
    let mut statics = String::new();
    for t in wire_types() {
        let c = format!("rtarm_{}", t.name);
        let what = format!("size_of::<{}>() = {}", t.name, t.size);
        writeln!(
            asserts,
            "static_assert(sizeof({c}) == {}, \"{what}\");",
            t.size
        )
        .unwrap();
        let what = format!("align_of::<{}>() = {}", t.name, t.align);
        writeln!(
            asserts,
            "static_assert(alignof({c}) == {}, \"{what}\");",
            t.align
        )
        .unwrap();
        writeln!(
            prints,
            "    printf(\"type {c} size %zu align %zu\\n\", sizeof({c}), (size_t)alignof({c}));"
        )
        .unwrap();
        for f in &t.fields {
            let member = format!("(({c} *)0)->{}", f.name);
            let what = format!("offset_of!({}, {}) = {}", t.name, f.name, f.offset);
            writeln!(
                asserts,
                "static_assert(offsetof({c}, {}) == {}, \"{what}\");",
                f.name, f.offset
            )
            .unwrap();
            let what = format!("size of {}.{} = {}", t.name, f.name, f.size);
            writeln!(
                asserts,
                "static_assert(sizeof({member}) == {}, \"{what}\");",
                f.size
            )
            .unwrap();
            writeln!(
                prints,
                "    printf(\"field {c}.{0} offset %zu size %zu\\n\", offsetof({c}, {0}), sizeof({member}));",
                f.name
            )
            .unwrap();
        }
    }
    for (i, k) in constants().iter().enumerate() {
        let name = k.c_name();
        match &k.value {
            Value::Int(v) => writeln!(
                asserts,
                "static_assert({name} == {v}, \"{} = {v}\");",
                k.path
            )
            .unwrap(),
            Value::Bool(v) => writeln!(
                asserts,
                "static_assert({name} == {v}, \"{} = {v}\");",
                k.path
            )
            .unwrap(),
            Value::Str(_) => {
                writeln!(prints, "    printf(\"string {name} %s\\n\", {name});").unwrap()
            }
            Value::Strs(v) => {
                writeln!(statics, "static const char *const strings_{i}[] = {name};").unwrap();
                let n = v.len();
                writeln!(
                    asserts,
                    "static_assert(sizeof(strings_{i}) / sizeof(strings_{i}[0]) == {n}, \"{} has {n} strings\");",
                    k.path
                )
                .unwrap();
                for j in 0..n {
                    writeln!(
                        prints,
                        "    printf(\"string {name}[{j}] %s\\n\", strings_{i}[{j}]);"
                    )
                    .unwrap();
                }
            }
        }
    }
    format!(
        "/* Written by protocol/tests/c_header.rs: the layout and constants Rust computes. */\n\
         #include \"rtarm_protocol.h\"\n\
         #include \"rtarm_protocol.h\" /* the include guard works */\n\
         #include <assert.h>\n\
         #include <stddef.h>\n\
         #include <stdio.h>\n\
         #ifndef __cplusplus\n\
         #include <stdalign.h>\n\
         #endif\n\n\
         {statics}\n{asserts}\n\
         int main(void) {{\n{prints}    return 0;\n}}\n"
    )
}

/// What the check program prints when the header is right.
fn expected_printout() -> String {
    let mut out = String::new();
    for t in wire_types() {
        let c = format!("rtarm_{}", t.name);
        writeln!(out, "type {c} size {} align {}", t.size, t.align).unwrap();
        for f in &t.fields {
            writeln!(
                out,
                "field {c}.{} offset {} size {}",
                f.name, f.offset, f.size
            )
            .unwrap();
        }
    }
    for k in constants() {
        match &k.value {
            Value::Int(_) | Value::Bool(_) => {}
            Value::Str(s) => writeln!(out, "string {} {s}", k.c_name()).unwrap(),
            Value::Strs(v) => {
                for (j, s) in v.iter().enumerate() {
                    writeln!(out, "string {}[{j}] {s}", k.c_name()).unwrap();
                }
            }
        }
    }
    out
}

/// `$CC` / `$CXX`, else the default name.
fn tool(var: &str, default: &str) -> String {
    std::env::var(var)
        .ok()
        .filter(|v| !v.is_empty())
        .unwrap_or_else(|| default.to_string())
}

fn run(command: &mut Command, program: &str) -> Output {
    match command.output() {
        Ok(output) => output,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => panic!(
            "`{program}` was not found. This test needs a C and a C++ compiler and does not skip \
             without them (CI has gcc): install them (Debian: apt-get install gcc g++) or point \
             CC / CXX at them."
        ),
        Err(e) => panic!("running `{program}`: {e}"),
    }
}

fn assert_compiled(output: &Output, compiler: &str, language: &str) {
    assert!(
        output.status.success(),
        "the {language} check program does not compile with `{compiler}`: the header does not \
         match the Rust layout or constants (the static_assert message names the Rust value), \
         or it is not valid {language}. If the header is stale, regenerate it first: \
         {REGENERATE_COMMAND}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// What the generator makes, once per test binary.
struct Generated {
    header: String,
    contract: c_header::Contract,
}

fn generated() -> &'static Generated {
    static GENERATED: OnceLock<Generated> = OnceLock::new();
    GENERATED.get_or_init(|| {
        let root = xtask::workspace_root();
        let header = c_header::generate(&root).unwrap_or_else(|e| panic!("{e:#}"));
        let contract = c_header::contract(&root).unwrap_or_else(|e| panic!("{e:#}"));
        Generated { header, contract }
    })
}
