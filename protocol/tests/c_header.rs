//! The C header of the wire contract, `protocol/include/rtarm_protocol.h`.
//!
//! * `header_is_up_to_date` generates the header with cbindgen (settings in
//!   `protocol/cbindgen.toml`) and fails while the checked-in file differs. Regenerate with
//!
//!   ```text
//!   RTARM_BLESS=1 cargo test -p rtarm-protocol --test c_header
//!   ```
//!
//! * `header_matches_rust_layout_in_c` writes a C program with the sizes, alignments, field
//!   offsets, field sizes and constant values that Rust computes (`size_of`, `offset_of!`, the
//!   constants themselves), compiles it against the header with `cc -std=c11 -Wall -Wextra
//!   -Werror -pedantic` (a `static_assert` per number) and runs it: it prints the layout it
//!   sees, which must equal Rust's. `header_compiles_as_cxx` compiles the same program as
//!   C++17. There is no skip: without a compiler these tests fail (CI has gcc).
//! * `tables_cover_the_whole_contract` fails when a wire type, a field or a constant is added
//!   to `protocol/src` but not to the tables below, so the C check never silently covers less
//!   than the contract.
//!
//! Why the generator is more than `cbindgen --config cbindgen.toml`: cbindgen has one
//! namespace for all items and drops the path of a module, so `state_status::SHUTDOWN` and
//! `command_flags::SHUTDOWN` would both be `SHUTDOWN` and one of them would be lost
//! ("Conflicting name for constant"). So the generator reads the crate's source with syn and
//! runs cbindgen once per namespace: once per inline constants module (prefix
//! `RTARM_<MODULE>_`), once for the crate root's constants (prefix `RTARM_`) and once for the
//! `#[repr(C)]` types (prefix `rtarm_`, which also writes the banner, the include guard and
//! the includes, and takes the constants as its `after_includes`). cbindgen skips string
//! constants (`&str`, `[&str; N]`, as `gain::NAMES`); the generator writes those itself, as a
//! string literal or a brace initializer macro. Any other constant cbindgen skips (it does,
//! silently, e.g. for `usize::MAX`) makes the C check fail to compile.

use cbindgen::{Builder, Config, ItemType};
use quote::quote;
use rtarm_protocol::*;
use std::fmt::Write as _;
use std::fs;
use std::mem::{align_of, offset_of, size_of};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const BLESS_COMMAND: &str = "RTARM_BLESS=1 cargo test -p rtarm-protocol --test c_header";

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
    constants! {
        N_JOINTS, N_TASK, N_PARAMS, PROTOCOL_VERSION, INSTANCE_MAX_LEN, N_GAINS, PARAM_NO_FIELD,
        PARAM_REASON_LEN,
        state_status::SAFE_TORQUE, state_status::COMM_LOST, state_status::PLANT_FAULT,
        state_status::SHUTDOWN,
        command_mode::CONTROL, command_mode::SAFE, command_mode::RESET,
        command_flags::SHUTDOWN,
        telemetry_flags::PROJECTION_ACTIVE, telemetry_flags::DEADLINE_MISSED,
        telemetry_flags::SAFE_COMMAND, telemetry_flags::FINAL, telemetry_flags::HOLDING,
        telemetry_flags::RESYNC,
        fault_code::NONE, fault_code::CONTROL_LAW, fault_code::BAD_HEADER,
        fault_code::PEER_TIMEOUT, fault_code::BAD_SEQUENCE, fault_code::PLANT_FAULT,
        fault_code::BAD_VALUE, fault_code::COMM_LOST, fault_code::JOINT_GUARD,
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
    }
}

// ---------------------------------------------------------------------------------------------
// The tests.
// ---------------------------------------------------------------------------------------------

#[test]
fn header_is_up_to_date() {
    let generated = &generated().header;
    let path = header_path();
    let current = fs::read_to_string(&path).ok();
    if std::env::var("RTARM_BLESS").as_deref() == Ok("1") {
        if current.as_deref() != Some(generated.as_str()) {
            fs::create_dir_all(path.parent().unwrap()).unwrap();
            fs::write(&path, generated)
                .unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
            eprintln!("wrote {}", path.display());
        }
        return;
    }
    let Some(current) = current else {
        panic!(
            "{} is missing. Generate it with:\n\n    {BLESS_COMMAND}\n",
            path.display()
        );
    };
    if current != *generated {
        let (line, old, new) = first_difference(&current, generated);
        panic!(
            "{} is stale: it is not what cbindgen generates from protocol/src and \
             protocol/cbindgen.toml (first difference at line {line}:\n  checked in: {old:?}\n  \
             generated:  {new:?}).\nRegenerate it with:\n\n    {BLESS_COMMAND}\n\nand commit it.",
            path.display()
        );
    }
}

#[test]
fn header_banner_says_generated_and_has_the_version() {
    let header = &generated().header;
    let banner = &header[..header.find("\n */\n").expect("the header has no banner")];
    assert!(banner.contains("GENERATED FILE, DO NOT EDIT"), "{banner}");
    assert!(banner.contains(BLESS_COMMAND), "{banner}");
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
    let generated = generated();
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
    let source = &generated.types;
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
    let source = &generated.constants;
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
         wire_types() / constants() there (and regenerate the header: {BLESS_COMMAND}).",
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
        let (line, c, rust) = first_difference(&printed, &expected);
        panic!("the C program sees another layout than Rust, line {line}:\n  C:    {c:?}\n  Rust: {rust:?}");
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
         {BLESS_COMMAND}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

fn first_difference<'a>(a: &'a str, b: &'a str) -> (usize, &'a str, &'a str) {
    let (mut a_lines, mut b_lines) = (a.lines(), b.lines());
    for line in 1.. {
        match (a_lines.next(), b_lines.next()) {
            (Some(x), Some(y)) if x == y => continue,
            (None, None) => return (line, "", ""), // differ only in the final newline
            (x, y) => {
                return (
                    line,
                    x.unwrap_or("<end of file>"),
                    y.unwrap_or("<end of file>"),
                )
            }
        }
    }
    unreachable!()
}

fn header_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("include/rtarm_protocol.h")
}

// ---------------------------------------------------------------------------------------------
// The generator.
// ---------------------------------------------------------------------------------------------

struct Generated {
    header: String,
    /// The `#[repr(C)]` types the generator found, with their fields.
    types: Vec<(String, Vec<String>)>,
    /// The constants it found, as `NAME` / `module::NAME`.
    constants: Vec<String>,
}

fn generated() -> &'static Generated {
    static GENERATED: OnceLock<Generated> = OnceLock::new();
    GENERATED.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let krate = Crate::read(&root.join("src"));
        let header = generate(&krate, &root.join("cbindgen.toml"));
        Generated {
            header,
            types: krate
                .types
                .iter()
                .map(|t| (t.name.clone(), t.fields.clone()))
                .collect(),
            constants: krate
                .namespaces
                .iter()
                .flat_map(|ns| {
                    ns.consts
                        .iter()
                        .map(|c| rust_path(&ns.path, &c.ident.to_string()))
                })
                .collect(),
        }
    })
}

/// The public API of the crate as the header sees it.
struct Crate {
    /// `[0]` is the crate root (with the private file modules it glob re-exports, as
    /// `messages`, `names`, `params`); then each public module, in source order.
    namespaces: Vec<Namespace>,
    /// The `#[repr(C)]` types, all at the crate root, in source order.
    types: Vec<WireType>,
}

struct Namespace {
    /// Module path below the crate root; empty for the root.
    path: Vec<String>,
    doc: Vec<String>,
    consts: Vec<syn::ItemConst>,
}

struct WireType {
    name: String,
    fields: Vec<String>,
    item: syn::Item,
}

fn rust_path(module: &[String], name: &str) -> String {
    module.iter().map(|m| format!("{m}::")).collect::<String>() + name
}

impl Crate {
    fn read(src: &Path) -> Crate {
        let mut krate = Crate {
            namespaces: vec![Namespace {
                path: vec![],
                doc: vec![],
                consts: vec![],
            }],
            types: vec![],
        };
        krate.read_file(&src.join("lib.rs"), src, &[]);
        krate
    }

    /// `submodules`: the directory of the file's `mod x;` files (`src/` for lib.rs,
    /// `src/messages/` for messages.rs).
    fn read_file(&mut self, file: &Path, submodules: &Path, path: &[String]) {
        let text =
            fs::read_to_string(file).unwrap_or_else(|e| panic!("reading {}: {e}", file.display()));
        let ast = syn::parse_file(&text).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        self.read_items(&ast.items, file, submodules, path);
    }

    fn read_items(&mut self, items: &[syn::Item], file: &Path, submodules: &Path, path: &[String]) {
        let ns = self.namespace_index(path);
        let unsupported = |what: &str| -> ! {
            panic!(
                "{}: {what} in {}: protocol/tests/c_header.rs does not know how to put this \
                 into the C header; teach it",
                file.display(),
                if path.is_empty() {
                    "the crate root".to_string()
                } else {
                    path.join("::")
                }
            )
        };
        let glob_reexports: Vec<String> = items.iter().filter_map(glob_reexport).collect();
        let mut files = Vec::new();
        for item in items {
            match item {
                syn::Item::Mod(m) => {
                    if cfg(&m.attrs, file) == Cfg::Test {
                        continue;
                    }
                    let name = m.ident.to_string();
                    let public = matches!(m.vis, syn::Visibility::Public(_));
                    let flattened = !public && glob_reexports.contains(&name);
                    if !public && !flattened {
                        continue; // not part of the API
                    }
                    let sub_path = if flattened {
                        path.to_vec()
                    } else {
                        let mut p = path.to_vec();
                        p.push(name.clone());
                        let i = self.namespace_index(&p);
                        self.namespaces[i].doc = doc(&m.attrs);
                        p
                    };
                    match &m.content {
                        Some((_, inner)) => {
                            self.read_items(inner, file, &submodules.join(&name), &sub_path)
                        }
                        None => files.push((name, sub_path)),
                    }
                }
                syn::Item::Const(c) if matches!(c.vis, syn::Visibility::Public(_)) => {
                    if cfg(&c.attrs, file) == Cfg::Test {
                        continue;
                    }
                    self.namespaces[ns].consts.push(c.clone());
                }
                syn::Item::Struct(s) if is_repr_c(&s.attrs) => {
                    if !path.is_empty() {
                        unsupported(&format!("#[repr(C)] struct {}", s.ident));
                    }
                    let fields = match &s.fields {
                        syn::Fields::Named(f) => f
                            .named
                            .iter()
                            .map(|f| f.ident.as_ref().unwrap().to_string())
                            .collect(),
                        _ => unsupported(&format!("#[repr(C)] tuple struct {}", s.ident)),
                    };
                    self.types.push(WireType {
                        name: s.ident.to_string(),
                        fields,
                        item: item.clone(),
                    });
                }
                syn::Item::Enum(e) if is_repr_c(&e.attrs) => {
                    unsupported(&format!("#[repr] enum {}", e.ident))
                }
                syn::Item::Union(u) if is_repr_c(&u.attrs) => {
                    unsupported(&format!("#[repr] union {}", u.ident))
                }
                syn::Item::Type(t) if matches!(t.vis, syn::Visibility::Public(_)) => {
                    unsupported(&format!("type alias {}", t.ident))
                }
                syn::Item::Static(s) if matches!(s.vis, syn::Visibility::Public(_)) => {
                    unsupported(&format!("static {}", s.ident))
                }
                syn::Item::ForeignMod(_) => unsupported("an extern block"),
                syn::Item::Impl(i)
                    if i.items.iter().any(|i| {
                        matches!(i, syn::ImplItem::Const(c)
                            if matches!(c.vis, syn::Visibility::Public(_)))
                    }) =>
                {
                    unsupported("an associated constant")
                }
                syn::Item::Macro(m) if m.mac.path.is_ident("bitflags") => {
                    unsupported("a bitflags! type")
                }
                _ => {}
            }
        }
        for (name, sub_path) in files {
            // `mod x;` is `x.rs` or `x/mod.rs` in `submodules`; its own `mod y;` are in `x/`.
            let (flat, nested) = (
                submodules.join(format!("{name}.rs")),
                submodules.join(&name).join("mod.rs"),
            );
            let found = [flat.clone(), nested.clone()]
                .into_iter()
                .find(|f| f.exists());
            let Some(found) = found else {
                panic!(
                    "{}: found neither {} nor {}",
                    file.display(),
                    flat.display(),
                    nested.display()
                )
            };
            self.read_file(&found, &submodules.join(&name), &sub_path);
        }
    }

    fn namespace_index(&mut self, path: &[String]) -> usize {
        if let Some(i) = self.namespaces.iter().position(|n| n.path == path) {
            return i;
        }
        self.namespaces.push(Namespace {
            path: path.to_vec(),
            doc: vec![],
            consts: vec![],
        });
        self.namespaces.len() - 1
    }
}

#[derive(PartialEq)]
enum Cfg {
    None,
    Test,
}

fn cfg(attrs: &[syn::Attribute], file: &Path) -> Cfg {
    let mut result = Cfg::None;
    for attr in attrs.iter().filter(|a| a.path().is_ident("cfg")) {
        let is_test = attr.parse_args::<syn::Ident>().is_ok_and(|i| i == "test");
        assert!(
            is_test,
            "{}: a #[cfg] other than cfg(test) on a public item: the C header has no such \
             condition (teach protocol/tests/c_header.rs)",
            file.display()
        );
        result = Cfg::Test;
    }
    result
}

/// `pub use name::*;` or `pub use self::name::*;` re-exports module `name` flat.
fn glob_reexport(item: &syn::Item) -> Option<String> {
    let syn::Item::Use(u) = item else { return None };
    if !matches!(u.vis, syn::Visibility::Public(_)) {
        return None;
    }
    let mut tree = &u.tree;
    if let syn::UseTree::Path(p) = tree {
        if p.ident == "self" {
            tree = &p.tree;
        }
    }
    match tree {
        syn::UseTree::Path(p) if matches!(*p.tree, syn::UseTree::Glob(_)) => {
            Some(p.ident.to_string())
        }
        _ => None,
    }
}

fn is_repr_c(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().filter(|a| a.path().is_ident("repr")).any(|a| {
        let mut c = false;
        let _ = a.parse_nested_meta(|m| {
            c |= m.path.is_ident("C") || m.path.is_ident("transparent");
            if m.input.peek(syn::token::Paren) {
                let _args; // align(8), packed(2)
                syn::parenthesized!(_args in m.input);
            }
            Ok(())
        });
        c
    })
}

fn doc(attrs: &[syn::Attribute]) -> Vec<String> {
    attrs
        .iter()
        .filter(|a| a.path().is_ident("doc"))
        .filter_map(|a| match &a.meta {
            syn::Meta::NameValue(syn::MetaNameValue {
                value:
                    syn::Expr::Lit(syn::ExprLit {
                        lit: syn::Lit::Str(s),
                        ..
                    }),
                ..
            }) => Some(s.value()),
            _ => None,
        })
        .flat_map(|s| {
            s.lines()
                .map(|l| l.strip_prefix(' ').unwrap_or(l).to_string())
                .collect::<Vec<_>>()
        })
        .collect()
}

/// A C comment: `/**` (as cbindgen's `documentation_style = "doxy"`) for an item's
/// documentation, `/*` for a section heading.
fn c_comment(open: &str, lines: &[String]) -> String {
    let mut out = format!("{open}\n");
    for line in lines {
        let line = line.replace("*/", "* /");
        if line.is_empty() {
            out.push_str(" *\n");
        } else {
            writeln!(out, " * {line}").unwrap();
        }
    }
    out.push_str(" */\n");
    out
}

/// `&str` and `[&str; N]` constants, which cbindgen skips.
fn is_string_type(ty: &syn::Type) -> bool {
    match ty {
        syn::Type::Reference(r) => matches!(&*r.elem, syn::Type::Path(p) if p.path.is_ident("str")),
        syn::Type::Array(a) => is_string_type(&a.elem),
        _ => false,
    }
}

fn c_string(s: &str) -> String {
    let mut out = String::from("\"");
    for b in s.bytes() {
        match b {
            b'"' => out.push_str("\\\""),
            b'\\' => out.push_str("\\\\"),
            b' '..=b'~' => out.push(b as char),
            _ => write!(out, "\\{b:03o}").unwrap(),
        }
    }
    out.push('"');
    out
}

/// The generator's own rendering of a string constant: `#define NAME "text"`, or for an
/// array of strings a brace initializer, `#define NAME { "a", "b" }`.
fn string_constant(c: &syn::ItemConst, c_name: &str) -> String {
    let string = |e: &syn::Expr| match e {
        syn::Expr::Lit(syn::ExprLit {
            lit: syn::Lit::Str(s),
            ..
        }) => c_string(&s.value()),
        _ => panic!("{c_name}: only string literals are supported in string constants"),
    };
    let mut doc = doc(&c.attrs);
    let value = match &*c.expr {
        syn::Expr::Array(a) => {
            let n = a.elems.len();
            doc.push(format!(
                "(An initializer: `static const char *const names[{n}] = {c_name};`.)"
            ));
            format!(
                "{{ {} }}",
                a.elems.iter().map(string).collect::<Vec<_>>().join(", ")
            )
        }
        e => string(e),
    };
    format!("{}#define {c_name} {value}\n", c_comment("/**", &doc))
}

/// Runs cbindgen on `source` (Rust items) with `config`.
fn cbindgen(config: Config, source: String, scratch: &Path, name: &str) -> String {
    let file = scratch.join(format!("{name}.rs"));
    fs::write(&file, source).unwrap();
    let bindings = Builder::new()
        .with_config(config)
        .with_src(&file)
        .generate()
        .unwrap_or_else(|e| panic!("cbindgen on {name}: {e}"));
    let mut out = Vec::new();
    bindings.write(&mut out);
    String::from_utf8(out).unwrap()
}

fn generate(krate: &Crate, config_file: &Path) -> String {
    let base = Config::from_file(config_file).unwrap_or_else(|e| panic!("{e}"));
    let type_prefix = base
        .export
        .prefix
        .clone()
        .expect("cbindgen.toml: [export] prefix is unset");
    assert!(
        base.export.renaming_overrides_prefixing,
        "cbindgen.toml: [export] renaming_overrides_prefixing must be true (the constants' names \
         are final)"
    );
    let const_prefix = type_prefix.to_uppercase();
    let scratch = tempfile::tempdir().unwrap();

    // The constants, one cbindgen pass per namespace.
    let mut constants = String::new();
    let mut root_renames = Vec::new();
    for (i, ns) in krate.namespaces.iter().enumerate() {
        if ns.consts.is_empty() {
            continue;
        }
        let prefix: String = std::iter::once(const_prefix.clone())
            .chain(ns.path.iter().map(|m| format!("{}_", m.to_uppercase())))
            .collect();
        if ns.path.is_empty() {
            root_renames = ns.consts.iter().map(|c| c.ident.to_string()).collect();
        } else {
            let mut heading = vec![format!("rtarm_protocol::{}", ns.path.join("::"))];
            if !ns.doc.is_empty() {
                heading.push(String::new());
                heading.extend(ns.doc.iter().cloned());
            }
            write!(constants, "\n{}", c_comment("/*", &heading)).unwrap();
        }
        let (strings, plain): (Vec<_>, Vec<_>) = ns
            .consts
            .iter()
            .cloned()
            .partition(|c| is_string_type(&c.ty));
        if !plain.is_empty() {
            let mut config = base.clone();
            config.header = None;
            config.include_guard = None;
            config.pragma_once = false;
            config.autogen_warning = None;
            config.include_version = false;
            config.package_version = false;
            config.no_includes = true;
            config.sys_includes.clear();
            config.includes.clear();
            config.after_includes = None;
            config.trailer = None;
            config.export.prefix = Some(prefix.clone());
            config.export.item_types = vec![ItemType::Constants];
            config.export.rename.clear();
            let text = cbindgen(
                config,
                quote!(#(#plain)*).to_string(),
                scratch.path(),
                &format!("ns{i}"),
            );
            write!(constants, "\n{}", text.trim_start_matches('\n')).unwrap();
        }
        for c in &strings {
            write!(
                constants,
                "\n{}",
                string_constant(c, &format!("{prefix}{}", c.ident))
            )
            .unwrap();
        }
    }

    // The types, with the banner, include guard and includes; the constants go after the
    // includes. Array lengths name the root constants: give them their C names.
    let banner = base
        .header
        .clone()
        .expect("cbindgen.toml: header (the banner) is unset");
    assert!(
        banner.contains("@PROTOCOL_VERSION@"),
        "cbindgen.toml: the banner lacks @PROTOCOL_VERSION@"
    );
    let mut config = base.clone();
    config.header = Some(banner.replace("@PROTOCOL_VERSION@", &PROTOCOL_VERSION.to_string()));
    config.after_includes = Some(constants.trim_end().to_string());
    config.export.item_types = vec![ItemType::Structs];
    config.export.include = krate.types.iter().map(|t| t.name.clone()).collect();
    config.export.rename = root_renames
        .iter()
        .map(|n| (n.clone(), format!("{const_prefix}{n}")))
        .collect();
    let types: Vec<&syn::Item> = krate.types.iter().map(|t| &t.item).collect();
    cbindgen(
        config,
        quote!(#(#types)*).to_string(),
        scratch.path(),
        "types",
    )
}
