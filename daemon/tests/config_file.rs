//! `rtarm-daemon --config FILE`: a config that breaks a rule is refused before
//! anything starts, with an error naming the field, the value and the bound,
//! and exit status 1.

use std::process::Command;

const DAEMON: &str = env!("CARGO_BIN_EXE_rtarm-daemon");

fn paper_controller() -> String {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/scenarios/paper-ks2.toml")).unwrap();
    // The [controller...] sections of the scenario are a daemon's [controller].
    let at = text.find("[controller]").expect("scenario has a [controller] section");
    text[at..].to_string()
}

fn daemon_config(timing: &str, extra: &str) -> String {
    format!("[ipc]\ninstance = \"cfgtest\"\n\n[timing]\n{timing}\n{extra}\n{}", paper_controller())
}

fn run_with(config: &str) -> (Option<i32>, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("daemon.toml");
    std::fs::write(&path, config).unwrap();
    let out = Command::new(DAEMON).arg("--config").arg(&path).output().unwrap();
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn the_paper_controller_section_parses_as_a_daemon_config() {
    let text = daemon_config("pacing = \"timer\"\nwake = \"event\"", "");
    let cfg = rtarm_daemon::runtime::DaemonConfig::parse(&text, "test").unwrap();
    assert_eq!(cfg.controller.rate_hz, 1000.0);
    assert_eq!(cfg.ipc.instance, "cfgtest");
    assert_eq!(cfg.run.ticks, None);
}

#[test]
fn each_rule_is_enforced_with_field_value_and_bound() {
    let cases = [
        (daemon_config("pacing = \"timer\"\nwake = \"event\"\nspin-margin-us = 5000", ""), "timing.spin-margin-us = 5000 is out of range"),
        (daemon_config("pacing = \"timer\"\nwake = \"event\"\npeer-timeout-ms = 0", ""), "timing.peer-timeout-ms = 0 is out of range"),
        (daemon_config("pacing = \"warp\"\nwake = \"event\"", ""), "unknown variant `warp`"),
        (daemon_config("pacing = \"timer\"\nwake = \"event\"", "[run]\nticks = 0\n"), "run.ticks = 0 is out of range"),
        (
            daemon_config("pacing = \"timer\"\nwake = \"event\"", "").replace("instance = \"cfgtest\"", "instance = \"a/b\""),
            "ipc.instance: instance prefix \"a/b\" is invalid",
        ),
        (
            daemon_config("pacing = \"timer\"\nwake = \"event\"", "").replace("sigma1 = 4.0", "sigma1 = -1.0"),
            "controller.gains.sigma1 = -1",
        ),
        (daemon_config("pacing = \"timer\"\nwake = \"event\"\nbogus = 1", ""), "unknown field `bogus`"),
    ];
    for (config, want) in cases {
        let (code, stderr) = run_with(&config);
        assert_eq!(code, Some(1), "exit status for {want:?}: {stderr}");
        assert!(stderr.contains(want), "expected {want:?} in:\n{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
}

#[test]
fn no_plant_within_the_startup_timeout_is_an_error_not_a_hang() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("iox2");
    std::fs::create_dir_all(&root).unwrap();
    let prefix = format!("rtdcfg{}_", std::process::id());
    let text = daemon_config("pacing = \"timer\"\nwake = \"event\"\nstartup-timeout-ms = 200", "").replace(
        "instance = \"cfgtest\"",
        &format!("instance = \"cfgtest\"\niceoryx2-root = \"{}\"\niceoryx2-prefix = \"{prefix}\"", root.display()),
    );
    let (code, stderr) = run_with(&text);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("no plant state on rtarm/cfgtest/plant/state within 200 ms"), "{stderr}");
    // The daemon was the only node of its domain: it leaves nothing behind.
    let residue: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| e.path())
        .collect();
    assert!(residue.is_empty(), "{residue:?}");
}

// ---------------------------------------------------------------------------
// One test per rule, on deploy/config/daemon.toml. Each test derives an invalid
// file from the example config by one textual edit, runs the real binary on it
// and checks: exit status 1, the message naming the field (its full dotted
// path), the value and the bound, no panic, nothing left in /dev/shm. Values
// just inside a bound are checked with `DaemonConfig::parse` (a valid file
// would start the daemon).
// ---------------------------------------------------------------------------

use rtarm_daemon::runtime::DaemonConfig;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

const BASE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/config/daemon.toml");
const DEPLOYED_ICEORYX2: &str = "/etc/rtarm/iceoryx2.toml";
const SHIPPED_ICEORYX2: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/iceoryx2/iceoryx2.toml");

/// The example daemon config in a fresh directory, with a private iceoryx2
/// domain (root under the directory, a unique prefix and instance) and a
/// 200 ms startup timeout: a file that unexpectedly passes validation ends
/// quickly and meets no other test.
struct Case {
    dir: tempfile::TempDir,
    prefix: String,
    text: String,
}

/// `text` with exactly one occurrence of `from` replaced.
fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "expected one {from:?} in:\n{text}");
    text.replacen(from, to, 1)
}

impl Case {
    fn new() -> Case {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::SeqCst);
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("iox2");
        std::fs::create_dir_all(&root).unwrap();
        let tag = format!("{}_{n}", std::process::id());
        let prefix = format!("rtdcf{tag}_");
        let text = std::fs::read_to_string(BASE).unwrap();
        let text = replace_once(
            &text,
            "instance = \"rtarm\"\n",
            &format!("instance = \"dcf{tag}\"\niceoryx2-root = \"{}\"\niceoryx2-prefix = \"{prefix}\"\n", root.display()),
        );
        let text = replace_once(&text, "startup-timeout-ms = 10000\n", "startup-timeout-ms = 200\n");
        // Valid on any machine (the example pins to CPU 1).
        let text = replace_once(&text, "cpu = 1\n", "cpu = 0\n");
        // The installed iceoryx2 config is the repository's (its root and prefix overridden
        // above); the deployed checkpoint directory does not exist here, and the [checkpoint]
        // tests bring their own section.
        let text = replace_once(&text, &format!("iceoryx2-config = \"{DEPLOYED_ICEORYX2}\"\n"), &format!("iceoryx2-config = \"{SHIPPED_ICEORYX2}\"\n"));
        Case { dir, prefix, text }.drop_section("[checkpoint]")
    }

    fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// Replaces the one occurrence of `from`.
    fn replace(mut self, from: &str, to: &str) -> Case {
        self.text = replace_once(&self.text, from, to);
        self
    }

    /// Sets `key = value` in the `nth` (0-based) section headed `header`; the key
    /// must occur exactly once there.
    fn set_at(mut self, header: &str, nth: usize, key: &str, value: &str) -> Case {
        let mut lines: Vec<String> = self.text.lines().map(str::to_string).collect();
        let at = lines.iter().enumerate().filter(|(_, l)| l.as_str() == header).map(|(i, _)| i).nth(nth);
        let at = at.unwrap_or_else(|| panic!("no section {header} #{nth} in:\n{}", self.text));
        let end = lines[at + 1..].iter().position(|l| l.starts_with('[')).map_or(lines.len(), |p| at + 1 + p);
        let prefix = format!("{key} = ");
        let hits: Vec<usize> = (at + 1..end).filter(|&i| lines[i].starts_with(&prefix)).collect();
        assert_eq!(hits.len(), 1, "expected one {key} in {header} #{nth} of:\n{}", self.text);
        lines[hits[0]] = format!("{key} = {value}");
        self.text = lines.join("\n") + "\n";
        self
    }

    /// Sets `key = value` in the one section headed `header`.
    fn set(self, header: &str, key: &str, value: &str) -> Case {
        let sections = self.text.lines().filter(|l| *l == header).count();
        assert_eq!(sections, 1, "expected one section {header} in:\n{}", self.text);
        self.set_at(header, 0, key, value)
    }

    /// Removes `key` from the one section headed `header`.
    fn unset(mut self, header: &str, key: &str) -> Case {
        self = self.set(header, key, "@REMOVED@");
        self.text = replace_once(&self.text, &format!("\n{key} = @REMOVED@\n"), "\n");
        self
    }

    /// Removes the one section headed `header`, its keys included.
    fn drop_section(mut self, header: &str) -> Case {
        let lines: Vec<&str> = self.text.lines().collect();
        let hits: Vec<usize> = (0..lines.len()).filter(|&i| lines[i] == header).collect();
        assert_eq!(hits.len(), 1, "expected one section {header} in:\n{}", self.text);
        let at = hits[0];
        let end = lines[at + 1..].iter().position(|l| l.starts_with('[')).map_or(lines.len(), |p| at + 1 + p);
        self.text = lines[..at].iter().chain(&lines[end..]).copied().collect::<Vec<_>>().join("\n") + "\n";
        self
    }

    /// Inserts `line` right after the one line equal to `header`.
    fn after(self, header: &str, line: &str) -> Case {
        self.replace(&format!("\n{header}\n"), &format!("\n{header}\n{line}\n"))
    }

    /// Appends `text` (a new section) at the end of the file.
    fn append(mut self, text: &str) -> Case {
        self.text.push('\n');
        self.text.push_str(text);
        self.text.push('\n');
        self
    }

    fn write(&self) -> PathBuf {
        let path = self.dir().join("daemon.toml");
        std::fs::write(&path, &self.text).unwrap();
        path
    }

    /// Runs the binary on the file: exit status 1, no panic, no residue; returns (path, stderr).
    fn run(&self) -> (String, String) {
        let path = self.write();
        let out = Command::new(DAEMON).arg("--config").arg(&path).env_remove("RUST_LOG").output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!stderr.contains("panicked"), "{stderr}");
        let residue: Vec<_> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&self.prefix))
            .map(|e| e.path())
            .collect();
        assert!(residue.is_empty(), "{residue:?}");
        assert_eq!(out.status.code(), Some(1), "exit status; stderr:\n{stderr}\nconfig:\n{}", self.text);
        (path.display().to_string(), stderr)
    }

    /// The file is refused by validation with exactly `message` (field = value ...: bound).
    fn rejects(self, message: &str) {
        let (path, stderr) = self.run();
        let want = format!("rtarm-daemon: error: daemon config {path}: {message}\n");
        assert!(stderr.contains(&want), "expected {want:?} in:\n{stderr}");
    }

    /// The file is refused by the TOML/serde stage with all of `fragments` in the message.
    fn malformed(self, fragments: &[&str]) {
        let (path, stderr) = self.run();
        let want = format!("rtarm-daemon: error: daemon config {path} is malformed: TOML parse error");
        assert!(stderr.contains(&want), "expected {want:?} in:\n{stderr}");
        for f in fragments {
            assert!(stderr.contains(f), "expected {f:?} in:\n{stderr}");
        }
    }

    /// The file passes validation.
    fn accepted(self) -> DaemonConfig {
        DaemonConfig::parse(&self.text, "test").unwrap_or_else(|e| panic!("{e}\nconfig:\n{}", self.text))
    }
}

fn cpu_count() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

#[test]
fn the_base_of_these_tests_is_valid() {
    let cfg = Case::new().accepted();
    assert_eq!(cfg.timing.startup_timeout_ms, 200);
    // ... and a run of it ends with "no plant" within the startup timeout, cleanly.
    let c = Case::new();
    let (_, stderr) = c.run();
    assert!(stderr.contains("no plant state on rtarm/dcf"), "{stderr}");
    assert!(stderr.contains("within 200 ms"), "{stderr}");
}

// ---- file level -------------------------------------------------------------

#[test]
fn unknown_top_level_key_is_refused() {
    Case::new().replace("\n[ipc]\n", "\nbogus = 1\n[ipc]\n").malformed(&[
        "bogus = 1",
        "unknown field `bogus`, expected one of `ipc`, `timing`, `run`, `realtime`, `safety`, `checkpoint`, `live-params`, `on-plant-shutdown`, `test-hooks`, `controller`",
    ]);
}

#[test]
fn unknown_section_is_refused() {
    Case::new().append("[bogus]\nx = 1").malformed(&["[bogus]", "unknown field `bogus`, expected one of `ipc`"]);
}

#[test]
fn missing_timing_section_is_refused() {
    Case::new()
        .drop_section("[timing]")
        .malformed(&["missing field `timing`"]);
}

#[test]
fn missing_controller_section_is_refused() {
    let c = Case::new();
    let at = c.text.find("[controller]").unwrap();
    let text = c.text[..at].to_string();
    Case { text, ..c }.malformed(&["missing field `controller`"]);
}

// ---- [ipc] --------------------------------------------------------------------

const INSTANCE_BOUND: &str = "it must be 1-64 characters of [A-Za-z0-9_-]";

#[test]
fn ipc_instance_with_a_slash_is_refused() {
    Case::new().set("[ipc]", "instance", "\"a/b\"").rejects(&format!("ipc.instance: instance prefix \"a/b\" is invalid: {INSTANCE_BOUND}"));
}

#[test]
fn ipc_instance_empty_is_refused() {
    Case::new().set("[ipc]", "instance", "\"\"").rejects(&format!("ipc.instance: instance prefix \"\" is invalid: {INSTANCE_BOUND}"));
}

#[test]
fn ipc_instance_of_65_characters_is_refused() {
    let v = "a".repeat(65);
    Case::new().set("[ipc]", "instance", &format!("\"{v}\"")).rejects(&format!("ipc.instance: instance prefix \"{v}\" is invalid: {INSTANCE_BOUND}"));
}

const ROOT_BOUND: &str = "it must be an absolute path of at most 200 bytes";

#[test]
fn ipc_iceoryx2_root_relative_is_refused() {
    Case::new()
        .set("[ipc]", "iceoryx2-root", "\"relative/iox2\"")
        .rejects(&format!("ipc.iceoryx2-root = \"relative/iox2\" is invalid: {ROOT_BOUND}"));
}

#[test]
fn ipc_iceoryx2_root_of_201_bytes_is_refused() {
    let v = format!("/{}", "r".repeat(200));
    Case::new().set("[ipc]", "iceoryx2-root", &format!("\"{v}\"")).rejects(&format!("ipc.iceoryx2-root = \"{v}\" is invalid: {ROOT_BOUND}"));
}

const PREFIX_BOUND: &str = "it must be 1-32 characters of [A-Za-z0-9_-]";

#[test]
fn ipc_iceoryx2_prefix_with_a_slash_is_refused() {
    Case::new().set("[ipc]", "iceoryx2-prefix", "\"a/b\"").rejects(&format!("ipc.iceoryx2-prefix = \"a/b\" is invalid: {PREFIX_BOUND}"));
}

#[test]
fn ipc_iceoryx2_prefix_empty_is_refused() {
    Case::new().set("[ipc]", "iceoryx2-prefix", "\"\"").rejects(&format!("ipc.iceoryx2-prefix = \"\" is invalid: {PREFIX_BOUND}"));
}

#[test]
fn ipc_iceoryx2_prefix_of_33_characters_is_refused() {
    let v = "p".repeat(33);
    Case::new().set("[ipc]", "iceoryx2-prefix", &format!("\"{v}\"")).rejects(&format!("ipc.iceoryx2-prefix = \"{v}\" is invalid: {PREFIX_BOUND}"));
}

#[test]
fn ipc_unknown_key_is_refused() {
    Case::new()
        .after("[ipc]", "bogus = 1")
        .malformed(&["bogus = 1", "unknown field `bogus`, expected one of `instance`, `iceoryx2-root`, `iceoryx2-prefix`, `iceoryx2-config`"]);
}

#[test]
fn ipc_iceoryx2_config_relative_is_refused() {
    Case::new()
        .set("[ipc]", "iceoryx2-config", "\"deploy/iceoryx2/iceoryx2.toml\"")
        .rejects("ipc.iceoryx2-config = \"deploy/iceoryx2/iceoryx2.toml\" is invalid: it must be an absolute path (valid UTF-8)");
}

#[test]
fn ipc_iceoryx2_config_missing_is_refused() {
    let c = Case::new();
    let p = c.dir().join("no-such-iceoryx2.toml").display().to_string();
    c.set("[ipc]", "iceoryx2-config", &format!("\"{p}\""))
        .rejects(&format!("ipc.iceoryx2-config = \"{p}\" is invalid: cannot read it: No such file or directory (os error 2)"));
}

#[test]
fn ipc_iceoryx2_config_with_an_unknown_key_is_refused() {
    let c = Case::new();
    let p = c.dir().join("iceoryx2.toml");
    let shipped = std::fs::read_to_string(SHIPPED_ICEORYX2).unwrap();
    std::fs::write(&p, replace_once(&shipped, "[global.node]\n", "[global.node]\ndirectry = \"nodes\"\n")).unwrap();
    let p = p.display().to_string();
    c.set("[ipc]", "iceoryx2-config", &format!("\"{p}\"")).rejects(&format!(
        "ipc.iceoryx2-config = \"{p}\" is invalid: unknown key `global.node.directry` (not an iceoryx2 0.10 setting)"
    ));
}

#[test]
fn ipc_iceoryx2_config_that_is_not_toml_is_refused() {
    let c = Case::new();
    let p = c.dir().join("iceoryx2.toml");
    std::fs::write(&p, "[global\n").unwrap();
    let p = p.display().to_string();
    let (path, stderr) = c.set("[ipc]", "iceoryx2-config", &format!("\"{p}\"")).run();
    let want = format!(
        "rtarm-daemon: error: daemon config {path}: ipc.iceoryx2-config = \"{p}\" is invalid: not an iceoryx2 0.10 config: TOML parse error at line 1"
    );
    assert!(stderr.contains(&want), "expected {want:?} in:\n{stderr}");
}

#[test]
fn ipc_instance_of_wrong_type_is_refused() {
    Case::new().set("[ipc]", "instance", "7").malformed(&["instance = 7", "invalid type: integer `7`, expected a string"]);
}

#[test]
fn ipc_values_just_inside_their_bounds_are_accepted() {
    let cfg = Case::new().set("[ipc]", "instance", &format!("\"{}\"", "a".repeat(64))).accepted();
    assert_eq!(cfg.ipc.instance.len(), 64);
    let cfg = Case::new().set("[ipc]", "instance", "\"A-z_9\"").accepted();
    assert_eq!(cfg.ipc.instance, "A-z_9");
    let root = format!("/{}", "r".repeat(199));
    let cfg = Case::new().set("[ipc]", "iceoryx2-root", &format!("\"{root}\"")).accepted();
    assert_eq!(cfg.ipc.iceoryx2_root.unwrap().as_os_str().len(), 200);
    let cfg = Case::new().set("[ipc]", "iceoryx2-prefix", &format!("\"{}\"", "p".repeat(32))).accepted();
    assert_eq!(cfg.ipc.iceoryx2_prefix.unwrap().len(), 32);
    let cfg = Case::new().set("[ipc]", "iceoryx2-prefix", "\"x\"").accepted();
    assert_eq!(cfg.ipc.iceoryx2_prefix.as_deref(), Some("x"));
}

// ---- [timing] (bounds against the control period of controller.rate-hz = 1000) -----

#[test]
fn timing_spin_margin_above_the_period_is_refused() {
    Case::new()
        .set("[timing]", "spin-margin-us", "1001")
        .rejects("timing.spin-margin-us = 1001 is out of range: 0 <= spin-margin-us <= the control period");
}

const PEER_BOUND: &str = "two control periods <= peer-timeout-ms <= 60000";

#[test]
fn timing_peer_timeout_zero_is_refused() {
    Case::new().set("[timing]", "peer-timeout-ms", "0").rejects(&format!("timing.peer-timeout-ms = 0 is out of range: {PEER_BOUND}"));
}

#[test]
fn timing_peer_timeout_below_two_periods_is_refused() {
    Case::new().set("[timing]", "peer-timeout-ms", "1").rejects(&format!("timing.peer-timeout-ms = 1 is out of range: {PEER_BOUND}"));
}

#[test]
fn timing_peer_timeout_below_two_periods_at_10_hz_is_refused() {
    Case::new()
        .set("[controller]", "rate-hz", "10.0")
        .set("[timing]", "peer-timeout-ms", "199")
        .rejects(&format!("timing.peer-timeout-ms = 199 is out of range: {PEER_BOUND}"));
}

#[test]
fn timing_peer_timeout_above_60000_is_refused() {
    Case::new().set("[timing]", "peer-timeout-ms", "60001").rejects(&format!("timing.peer-timeout-ms = 60001 is out of range: {PEER_BOUND}"));
}

#[test]
fn timing_startup_timeout_zero_is_refused() {
    Case::new()
        .set("[timing]", "startup-timeout-ms", "0")
        .rejects("timing.startup-timeout-ms = 0 is out of range: 1 <= startup-timeout-ms <= 600000");
}

#[test]
fn timing_startup_timeout_above_600000_is_refused() {
    Case::new()
        .set("[timing]", "startup-timeout-ms", "600001")
        .rejects("timing.startup-timeout-ms = 600001 is out of range: 1 <= startup-timeout-ms <= 600000");
}

#[test]
fn timing_unknown_pacing_is_refused() {
    Case::new()
        .set("[timing]", "pacing", "\"warp\"")
        .malformed(&["pacing = \"warp\"", "unknown variant `warp`, expected one of `timer`, `plant`, `fast`"]);
}

#[test]
fn timing_unknown_wake_is_refused() {
    Case::new()
        .set("[timing]", "wake", "\"nap\"")
        .malformed(&["wake = \"nap\"", "unknown variant `nap`, expected one of `spin`, `event`, `sleep-then-spin`"]);
}

#[test]
fn timing_unknown_overrun_is_refused() {
    Case::new()
        .set("[timing]", "overrun", "\"drop\"")
        .malformed(&["overrun = \"drop\"", "unknown variant `drop`, expected `catch-up` or `skip`"]);
}

#[test]
fn timing_missing_pacing_is_refused() {
    Case::new().unset("[timing]", "pacing").malformed(&["[timing]", "missing field `pacing`"]);
}

#[test]
fn timing_missing_wake_is_refused() {
    Case::new().unset("[timing]", "wake").malformed(&["[timing]", "missing field `wake`"]);
}

#[test]
fn timing_negative_spin_margin_is_refused() {
    Case::new().set("[timing]", "spin-margin-us", "-1").malformed(&["spin-margin-us = -1", "invalid value: integer `-1`, expected u64"]);
}

#[test]
fn timing_peer_timeout_of_wrong_type_is_refused() {
    Case::new()
        .set("[timing]", "peer-timeout-ms", "\"1000\"")
        .malformed(&["peer-timeout-ms = \"1000\"", "invalid type: string \"1000\", expected u64"]);
}

#[test]
fn timing_unknown_key_is_refused() {
    Case::new().after("[timing]", "bogus = 1").malformed(&[
        "bogus = 1",
        "unknown field `bogus`, expected one of `pacing`, `wake`, `spin-margin-us`, `peer-timeout-ms`, `startup-timeout-ms`, `overrun`",
    ]);
}

#[test]
fn timing_values_just_inside_their_bounds_are_accepted() {
    let rows: [(&str, Case); 9] = [
        ("spin-margin-us = the period", Case::new().set("[timing]", "spin-margin-us", "1000")),
        ("spin-margin-us = 0", Case::new().set("[timing]", "spin-margin-us", "0")),
        ("peer-timeout-ms = two periods", Case::new().set("[timing]", "peer-timeout-ms", "2")),
        (
            "peer-timeout-ms = two periods at 10 Hz",
            Case::new().set("[controller]", "rate-hz", "10.0").set("[timing]", "peer-timeout-ms", "200"),
        ),
        ("peer-timeout-ms = 60000", Case::new().set("[timing]", "peer-timeout-ms", "60000")),
        ("startup-timeout-ms = 1", Case::new().set("[timing]", "startup-timeout-ms", "1")),
        ("startup-timeout-ms = 600000", Case::new().set("[timing]", "startup-timeout-ms", "600000")),
        ("overrun = skip", Case::new().set("[timing]", "overrun", "\"skip\"")),
        ("wake = sleep-then-spin", Case::new().set("[timing]", "wake", "\"sleep-then-spin\"")),
    ];
    for (what, case) in rows {
        let cfg = case.accepted();
        assert!(cfg.timing.peer_timeout_ms >= 2, "{what}");
    }
}

// ---- [run] ----------------------------------------------------------------------

#[test]
fn run_ticks_zero_is_refused() {
    Case::new().append("[run]\nticks = 0").rejects("run.ticks = 0 is out of range: run.ticks >= 1");
}

#[test]
fn run_ticks_negative_is_refused() {
    Case::new().append("[run]\nticks = -5").malformed(&["ticks = -5", "invalid value: integer `-5`, expected u64"]);
}

#[test]
fn run_unknown_key_is_refused() {
    Case::new().append("[run]\nstates = 5").malformed(&["states = 5", "unknown field `states`, expected `ticks`"]);
}

#[test]
fn run_ticks_one_is_accepted() {
    assert_eq!(Case::new().append("[run]\nticks = 1").accepted().run.ticks, Some(1));
}

// ---- [realtime] -------------------------------------------------------------------

#[test]
fn realtime_priority_zero_is_refused() {
    Case::new().set("[realtime]", "priority", "0").rejects("realtime.priority = 0 is out of range: 1 <= priority <= 99");
}

#[test]
fn realtime_priority_100_is_refused() {
    Case::new().set("[realtime]", "priority", "100").rejects("realtime.priority = 100 is out of range: 1 <= priority <= 99");
}

#[test]
fn realtime_cpu_4096_is_refused() {
    Case::new().set("[realtime]", "cpu", "4096").rejects("realtime.cpu = 4096 is out of range: 0 <= cpu < the number of CPUs");
}

#[test]
fn realtime_cpu_equal_to_the_cpu_count_is_refused() {
    let n = cpu_count();
    Case::new().set("[realtime]", "cpu", &format!("{n}")).rejects(&format!("realtime.cpu = {n} is out of range: 0 <= cpu < the number of CPUs"));
}

#[test]
fn realtime_prefault_stack_above_8192_kib_is_refused() {
    Case::new()
        .set("[realtime]", "prefault-stack-kib", "8193")
        .rejects("realtime.prefault-stack-kib = 8193 is out of range: 0 <= prefault-stack-kib <= 8192");
}

#[test]
fn realtime_unknown_policy_is_refused() {
    Case::new().set("[realtime]", "policy", "\"rr\"").malformed(&["policy = \"rr\"", "unknown variant `rr`, expected `fifo` or `other`"]);
}

#[test]
fn realtime_lock_memory_of_wrong_type_is_refused() {
    Case::new()
        .set("[realtime]", "lock-memory", "\"yes\"")
        .malformed(&["lock-memory = \"yes\"", "invalid type: string \"yes\", expected a boolean"]);
}

#[test]
fn realtime_priority_of_wrong_type_is_refused() {
    Case::new().set("[realtime]", "priority", "\"high\"").malformed(&["priority = \"high\"", "invalid type: string \"high\", expected u32"]);
}

#[test]
fn realtime_unknown_key_is_refused() {
    Case::new().after("[realtime]", "nice = 5").malformed(&[
        "nice = 5",
        "unknown field `nice`, expected one of `policy`, `priority`, `lock-memory`, `cpu`, `prefault-stack-kib`",
    ]);
}

#[test]
fn realtime_values_just_inside_their_bounds_are_accepted() {
    assert_eq!(Case::new().set("[realtime]", "priority", "1").accepted().realtime.priority, 1);
    assert_eq!(Case::new().set("[realtime]", "priority", "99").accepted().realtime.priority, 99);
    // The priority is ignored, hence not checked, under `other`.
    let cfg = Case::new().set("[realtime]", "policy", "\"other\"").set("[realtime]", "priority", "0").accepted();
    assert_eq!(cfg.realtime.priority, 0);
    let last = cpu_count() as u32 - 1;
    assert_eq!(Case::new().set("[realtime]", "cpu", &format!("{last}")).accepted().realtime.cpu, Some(last));
    let cfg = Case::new().set("[realtime]", "prefault-stack-kib", "8192").accepted();
    assert_eq!(cfg.realtime.prefault_stack_kib, 8192);
}

// ---- [safety] (the example sets every key) ---------------------------------------------

const SAFETY: &str = "[safety]";
const GUARD: &str = "[safety.joint-guard]";

#[test]
fn safety_torque_max_zero_is_refused() {
    Case::new()
        .set(SAFETY, "torque-max-nm", "[0.0, 50.0, 50.0]")
        .rejects("safety.torque-max-nm[0] = 0 is out of range: must lie in (0, 1e4] N m");
}

#[test]
fn safety_torque_max_above_1e4_is_refused() {
    Case::new()
        .set(SAFETY, "torque-max-nm", "[50.0, 50.0, 10001.0]")
        .rejects("safety.torque-max-nm[2] = 10001 is out of range: must lie in (0, 1e4] N m");
}

#[test]
fn safety_torque_max_nan_is_refused() {
    Case::new()
        .set(SAFETY, "torque-max-nm", "[50.0, nan, 50.0]")
        .rejects("safety.torque-max-nm[1] = NaN is out of range: must lie in (0, 1e4] N m");
}

#[test]
fn safety_torque_rate_zero_is_refused() {
    Case::new()
        .set(SAFETY, "torque-rate-max-nm-s", "[0.0, 1000.0, 1000.0]")
        .rejects("safety.torque-rate-max-nm-s[0] = 0 is out of range: must lie in (0, 1e7] N m/s");
}

#[test]
fn safety_torque_rate_above_1e7_is_refused() {
    Case::new()
        .set(SAFETY, "torque-rate-max-nm-s", "[1000.0, 2e7, 1000.0]")
        .rejects("safety.torque-rate-max-nm-s[1] = 20000000 is out of range: must lie in (0, 1e7] N m/s");
}

#[test]
fn safety_torque_max_of_wrong_length_is_refused() {
    Case::new()
        .set(SAFETY, "torque-max-nm", "[50.0, 50.0]")
        .malformed(&["torque-max-nm = [50.0, 50.0]", "invalid length 2, expected an array of length 3"]);
}

#[test]
fn safety_joint_guard_min_beyond_100_rad_is_refused() {
    Case::new()
        .set(GUARD, "min-rad", "[0.0, -101.0, 0.0]")
        .rejects("safety.joint-guard.min-rad[1] = -101 is out of range: |value| must be <= 100 rad");
}

#[test]
fn safety_joint_guard_max_beyond_100_rad_is_refused() {
    Case::new()
        .set(GUARD, "max-rad", "[3.0, 3.0, 101.0]")
        .rejects("safety.joint-guard.max-rad[2] = 101 is out of range: |value| must be <= 100 rad");
}

#[test]
fn safety_joint_guard_min_not_below_max_is_refused() {
    Case::new()
        .set(GUARD, "min-rad", "[1.0, 0.0, 0.0]")
        .set(GUARD, "max-rad", "[1.0, 3.0, 6.5]")
        .rejects("safety.joint-guard.min-rad[0] = 1 is out of range: must be < safety.joint-guard.max-rad[0] = 1");
}

#[test]
fn safety_joint_guard_negative_velocity_margin_is_refused() {
    Case::new()
        .set(GUARD, "velocity-margin-s", "-0.1")
        .rejects("safety.joint-guard.velocity-margin-s = -0.1 is out of range: must lie in [0, 1] s");
}

#[test]
fn safety_joint_guard_velocity_margin_above_1_s_is_refused() {
    Case::new()
        .set(GUARD, "velocity-margin-s", "1.5")
        .rejects("safety.joint-guard.velocity-margin-s = 1.5 is out of range: must lie in [0, 1] s");
}

#[test]
fn safety_joint_guard_missing_max_is_refused() {
    Case::new().unset(GUARD, "max-rad").malformed(&["[safety.joint-guard]", "missing field `max-rad`"]);
}

#[test]
fn safety_unknown_key_is_refused() {
    Case::new().after(SAFETY, "torque-min-nm = 1.0").malformed(&[
        "torque-min-nm = 1.0",
        "unknown field `torque-min-nm`, expected one of `torque-max-nm`, `torque-rate-max-nm-s`, `joint-guard`",
    ]);
}

#[test]
fn safety_joint_guard_unknown_key_is_refused() {
    Case::new()
        .after(GUARD, "bogus = 1")
        .malformed(&["bogus = 1", "unknown field `bogus`, expected one of `min-rad`, `max-rad`, `velocity-margin-s`"]);
}

#[test]
fn safety_values_just_inside_their_bounds_are_accepted() {
    let cfg = Case::new()
        .set(SAFETY, "torque-max-nm", "[1e4, 1e-9, 1.0]")
        .set(SAFETY, "torque-rate-max-nm-s", "[1e7, 1e-9, 1.0]")
        .accepted();
    assert_eq!(cfg.safety.torque_max_nm, Some([1e4, 1e-9, 1.0]));
    assert_eq!(cfg.safety.torque_rate_max_nm_s, Some([1e7, 1e-9, 1.0]));
    let cfg = Case::new()
        .set(GUARD, "min-rad", "[-100.0, 0.0, 0.0]")
        .set(GUARD, "max-rad", "[100.0, 1e-9, 6.5]")
        .set(GUARD, "velocity-margin-s", "1.0")
        .accepted();
    assert_eq!(cfg.safety.joint_guard.unwrap().velocity_margin_s, 1.0);
    let cfg = Case::new().set(GUARD, "velocity-margin-s", "0.0").accepted();
    assert_eq!(cfg.safety.joint_guard.unwrap().velocity_margin_s, 0.0);
    // Every key is optional: no [safety] at all is no limit.
    let cfg = Case::new().drop_section(GUARD).drop_section(SAFETY).accepted();
    assert!(cfg.safety.is_unlimited());
}

// ---- [checkpoint] -------------------------------------------------------------------------

fn checkpoint(path: &str, interval: &str) -> String {
    format!("[checkpoint]\npath = \"{path}\"\ninterval-s = {interval}")
}

#[test]
fn checkpoint_interval_below_0_1_s_is_refused() {
    let c = Case::new();
    let p = c.dir().join("ckpt.bin").display().to_string();
    c.append(&checkpoint(&p, "0.05")).rejects("checkpoint.interval-s = 0.05 is out of range: must lie in [0.1, 86400] s");
}

#[test]
fn checkpoint_interval_above_a_day_is_refused() {
    let c = Case::new();
    let p = c.dir().join("ckpt.bin").display().to_string();
    c.append(&checkpoint(&p, "86401.0")).rejects("checkpoint.interval-s = 86401 is out of range: must lie in [0.1, 86400] s");
}

#[test]
fn checkpoint_interval_nan_is_refused() {
    let c = Case::new();
    let p = c.dir().join("ckpt.bin").display().to_string();
    c.append(&checkpoint(&p, "nan")).rejects("checkpoint.interval-s = NaN is out of range: must lie in [0.1, 86400] s");
}

#[test]
fn checkpoint_path_empty_is_refused() {
    Case::new().append(&checkpoint("", "60.0")).rejects("checkpoint.path = \"\" is invalid: must not be empty");
}

#[test]
fn checkpoint_path_without_a_file_name_is_refused() {
    let c = Case::new();
    let p = format!("{}/..", c.dir().display());
    c.append(&checkpoint(&p, "60.0")).rejects(&format!("checkpoint.path = \"{p}\" is invalid: must end in a file name"));
}

#[test]
fn checkpoint_path_that_is_a_directory_is_refused() {
    let c = Case::new();
    let p = c.dir().join("iox2").display().to_string();
    c.append(&checkpoint(&p, "60.0")).rejects(&format!("checkpoint.path = \"{p}\" is invalid: is a directory, must be a file"));
}

#[test]
fn checkpoint_path_in_a_missing_directory_is_refused() {
    let c = Case::new();
    let parent = c.dir().join("missing").display().to_string();
    let p = format!("{parent}/ckpt.bin");
    c.append(&checkpoint(&p, "60.0"))
        .rejects(&format!("checkpoint.path = \"{p}\" is invalid: parent directory \"{parent}\" does not exist"));
}

#[test]
fn checkpoint_missing_path_is_refused() {
    Case::new().append("[checkpoint]\ninterval-s = 60.0").malformed(&["missing field `path`"]);
}

#[test]
fn checkpoint_unknown_key_is_refused() {
    let c = Case::new();
    let p = c.dir().join("ckpt.bin").display().to_string();
    c.append(&format!("{}\nkeep = 3", checkpoint(&p, "60.0")))
        .malformed(&["keep = 3", "unknown field `keep`, expected `path` or `interval-s`"]);
}

#[test]
fn checkpoint_values_just_inside_their_bounds_are_accepted() {
    for interval in ["0.1", "86400.0"] {
        let c = Case::new();
        let p = c.dir().join("ckpt.bin").display().to_string();
        let cfg = c.append(&checkpoint(&p, interval)).accepted();
        assert_eq!(cfg.checkpoint.unwrap().interval_s, interval.parse::<f64>().unwrap());
    }
}

// ---- [test-hooks] -------------------------------------------------------------------------

#[test]
fn test_hooks_late_by_above_10_s_is_refused() {
    Case::new()
        .append("[test-hooks]\nlate-tick = 5\nlate-by-us = 10000001")
        .rejects("test-hooks.late-by-us = 10000001 is out of range: late-by-us <= 10000000");
}

#[test]
fn test_hooks_unknown_key_is_refused() {
    Case::new()
        .append("[test-hooks]\nlate-tick = 5\nearly-by-us = 1")
        .malformed(&["early-by-us = 1", "unknown field `early-by-us`, expected `late-tick` or `late-by-us`"]);
}

#[test]
fn test_hooks_late_by_10_s_is_accepted() {
    let cfg = Case::new().append("[test-hooks]\nlate-tick = 5\nlate-by-us = 10000000").accepted();
    assert_eq!(cfg.test_hooks.late_by_us, 10_000_000);
}

// ---- [controller] ---------------------------------------------------------------------------
// BUG (every validation row below is ignored for it): the daemon prints
// "controller.controller.<field>": DaemonConfigError::Controller adds
// "controller." and so does ConfigError.

#[test]
fn controller_rate_below_10_hz_is_refused() {
    Case::new().set("[controller]", "rate-hz", "9.99").rejects("controller.rate-hz = 9.99 is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn controller_rate_above_100_khz_is_refused() {
    Case::new().set("[controller]", "rate-hz", "100001.0").rejects("controller.rate-hz = 100001 is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn controller_rate_nan_is_refused() {
    Case::new().set("[controller]", "rate-hz", "nan").rejects("controller.rate-hz = NaN is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn controller_rate_of_wrong_type_is_refused() {
    Case::new().set("[controller]", "rate-hz", "\"fast\"").malformed(&["rate-hz = \"fast\"", "invalid type: string \"fast\", expected f64"]);
}

#[test]
fn controller_link_length_at_1_mm_is_refused() {
    Case::new()
        .replace("link-lengths-m = [0.4, 0.36, 0.32]", "link-lengths-m = [0.001, 0.36, 0.32]")
        .rejects("controller.geometry.link-lengths-m[0] = 0.001 is out of range: must lie in (0.001, 100) m");
}

#[test]
fn controller_link_length_of_100_m_is_refused() {
    Case::new()
        .replace("link-lengths-m = [0.4, 0.36, 0.32]", "link-lengths-m = [0.4, 0.36, 100.0]")
        .rejects("controller.geometry.link-lengths-m[2] = 100 is out of range: must lie in (0.001, 100) m");
}

#[test]
fn controller_link_lengths_of_wrong_length_are_refused() {
    Case::new()
        .replace("link-lengths-m = [0.4, 0.36, 0.32]", "link-lengths-m = [0.4, 0.36]")
        .malformed(&["link-lengths-m = [0.4, 0.36]", "invalid length 2, expected an array of length 3"]);
}

#[test]
fn controller_link_lengths_with_an_extra_element_are_refused() {
    Case::new()
        .replace("link-lengths-m = [0.4, 0.36, 0.32]", "link-lengths-m = [0.4, 0.36, 0.32, 7.0]")
        .malformed(&["link-lengths-m = [0.4, 0.36, 0.32, 7.0]", "invalid length 4", "expected an array of length 3"]);
}

#[test]
fn controller_limits_min_zero_is_refused() {
    Case::new()
        .set("[controller.limits]", "min-rad", "[0.0, 0.5, 0.1]")
        .rejects("controller.limits.min-rad[0] = 0 is out of range: must be > 0 (Eq. 66 divides by theta_min)");
}

#[test]
fn controller_limits_max_not_above_min_is_refused() {
    Case::new()
        .set("[controller.limits]", "max-rad", "[2.0, 0.5, 6.0]")
        .rejects("controller.limits.max-rad[1] = 0.5 is out of range: must exceed the joint's min-rad");
}

#[test]
fn controller_limits_max_of_100_rad_is_refused() {
    Case::new()
        .set("[controller.limits]", "max-rad", "[2.0, 2.0, 100.0]")
        .rejects("controller.limits.max-rad[2] = 100 is out of range: must be below 100 rad");
}

#[test]
fn controller_gain_alpha_zero_is_refused() {
    Case::new().set("[controller.gains]", "alpha", "0.0").rejects("controller.gains.alpha = 0 is out of range: must lie in (0, 1e4] 1/s");
}

#[test]
fn controller_gain_sigma1_negative_is_refused() {
    Case::new().set("[controller.gains]", "sigma1", "-1.0").rejects("controller.gains.sigma1 = -1 is out of range: must lie in (0, 1e4] 1/s");
}

#[test]
fn controller_gain_sigma2_above_1e4_is_refused() {
    Case::new().set("[controller.gains]", "sigma2", "10001.0").rejects("controller.gains.sigma2 = 10001 is out of range: must lie in (0, 1e4] 1/s");
}

#[test]
fn controller_gain_k_n_zero_is_refused() {
    Case::new().set("[controller.gains]", "k-n", "0.0").rejects("controller.gains.k-n = 0 is out of range: must lie in (0, 1e4] 1/s");
}

#[test]
fn controller_gain_k_y_above_1e3_is_refused() {
    Case::new().set("[controller.gains]", "k-y", "1001.0").rejects("controller.gains.k-y = 1001 is out of range: must lie in (0, 1e3]");
}

#[test]
fn controller_gain_k_y_zero_is_refused() {
    Case::new().set("[controller.gains]", "k-y", "0.0").rejects("controller.gains.k-y = 0 is out of range: must lie in (0, 1e3]");
}

#[test]
fn controller_gain_k_s_negative_is_refused() {
    Case::new().set("[controller.gains]", "k-s", "-0.5").rejects("controller.gains.k-s = -0.5 is out of range: must lie in [0, 1e4]");
}

#[test]
fn controller_gain_k_s_above_1e4_is_refused() {
    Case::new().set("[controller.gains]", "k-s", "10001.0").rejects("controller.gains.k-s = 10001 is out of range: must lie in [0, 1e4]");
}

#[test]
fn controller_gains_missing_k_s_is_refused() {
    Case::new().unset("[controller.gains]", "k-s").malformed(&["[controller.gains]", "missing field `k-s`"]);
}

#[test]
fn controller_inertia_floor_zero_is_refused() {
    Case::new()
        .set("[controller.estimator]", "inertia-floor-kgm2", "0.0")
        .rejects("controller.estimator.inertia-floor-kgm2 = 0 is out of range: must lie in (0, 1] kg m^2");
}

#[test]
fn controller_inertia_floor_above_1_is_refused() {
    Case::new()
        .set("[controller.estimator]", "inertia-floor-kgm2", "1.5")
        .rejects("controller.estimator.inertia-floor-kgm2 = 1.5 is out of range: must lie in (0, 1] kg m^2");
}

#[test]
fn controller_mass_floor_zero_is_refused() {
    Case::new()
        .set("[controller.estimator]", "mass-floor-kg", "0.0")
        .rejects("controller.estimator.mass-floor-kg = 0 is out of range: must lie in (0, 100] kg");
}

#[test]
fn controller_mass_floor_above_100_kg_is_refused() {
    Case::new()
        .set("[controller.estimator]", "mass-floor-kg", "101.0")
        .rejects("controller.estimator.mass-floor-kg = 101 is out of range: must lie in (0, 100] kg");
}

#[test]
fn controller_initial_link_data_above_1e4_is_refused() {
    Case::new()
        .set("[controller.estimator]", "initial-link-data", "[10001.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]")
        .rejects("controller.estimator.initial-link-data[0] = 10001 is out of range: |value| must be <= 1e4 (SI)");
}

#[test]
fn controller_initial_link_data_below_minus_1e4_is_refused() {
    Case::new()
        .set("[controller.estimator]", "initial-link-data", "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -10001.0]")
        .rejects("controller.estimator.initial-link-data[9] = -10001 is out of range: |value| must be <= 1e4 (SI)");
}

#[test]
fn controller_gamma0_diagonal_zero_is_refused() {
    Case::new()
        .set("[controller.estimator.gamma0]", "diagonal", "[0.0, 90.0, 14.4, 2.304, 90.0, 14.4, 2.304, 1000.0, 1000.0, 1000.0]")
        .rejects("controller.estimator.gamma0.diagonal[0] = 0 is out of range: must lie in (0, 1e12] (positive definite Gamma(t0))");
}

#[test]
fn controller_gamma0_diagonal_above_1e12_is_refused() {
    Case::new()
        .set("[controller.estimator.gamma0]", "diagonal", "[2.304, 90.0, 14.4, 2.304, 90.0, 14.4, 2.304, 1000.0, 1000.0, 1e13]")
        .rejects("controller.estimator.gamma0.diagonal[9] = 10000000000000 is out of range: must lie in (0, 1e12] (positive definite Gamma(t0))");
}

fn paper_phi_identity(extra: &str) -> Case {
    const G: &str = "[controller.estimator.gamma0]";
    let c = Case::new().set(G, "kind", "\"paper-phi-identity\"").unset(G, "diagonal");
    if extra.is_empty() {
        c
    } else {
        c.after(G, extra)
    }
}

#[test]
fn controller_gamma0_null_space_information_zero_is_refused() {
    paper_phi_identity("null-space-information = 0.0")
        .rejects("controller.estimator.gamma0.null-space-information = 0 is out of range: must lie in (0, 1e12]");
}

#[test]
fn controller_gamma0_unknown_kind_is_refused() {
    Case::new()
        .set("[controller.estimator.gamma0]", "kind", "\"identity\"")
        .malformed(&["kind = \"identity\"", "unknown variant `identity`, expected `paper-phi-identity` or `link-data-diagonal`"]);
}

#[test]
fn controller_gamma0_missing_diagonal_is_refused() {
    Case::new().unset("[controller.estimator.gamma0]", "diagonal").malformed(&["[controller.estimator.gamma0]", "missing field `diagonal`"]);
}

#[test]
fn controller_gamma0_unknown_key_is_refused() {
    Case::new()
        .after("[controller.estimator.gamma0]", "scale = 2.0")
        .malformed(&["[controller.estimator.gamma0]", "unknown field `scale`, expected `diagonal`"]);
}

#[test]
fn controller_trajectory_speed_above_10_m_s_is_refused() {
    Case::new()
        .set("[controller.trajectory]", "speed-m-s", "[10.5, 0.05]")
        .rejects("controller.trajectory.speed-m-s[0] = 10.5 is out of range: |speed| must be <= 10 m/s");
}

#[test]
fn controller_trajectory_omega_zero_is_refused() {
    Case::new()
        .set("[controller.trajectory]", "omega-rad-s", "[0.1, 0.0]")
        .rejects("controller.trajectory.omega-rad-s[1] = 0 is out of range: must lie in (0, 1e3] rad/s");
}

#[test]
fn controller_trajectory_omega_above_1e3_is_refused() {
    Case::new()
        .set("[controller.trajectory]", "omega-rad-s", "[1001.0, 0.2]")
        .rejects("controller.trajectory.omega-rad-s[0] = 1001 is out of range: must lie in (0, 1e3] rad/s");
}

#[test]
fn controller_trajectory_start_beyond_100_m_is_refused() {
    Case::new()
        .after("[controller.trajectory]", "start-m = [0.0, 101.0]")
        .rejects("controller.trajectory.start-m[1] = 101 is out of range: |start| must be <= 100 m");
}

#[test]
fn controller_unknown_keys_are_refused() {
    let rows = [
        ("[controller]", "rate = 1", "unknown field `rate`, expected one of `rate-hz`, `geometry`, `limits`, `gains`, `estimator`, `trajectory`"),
        ("[controller.geometry]", "links = 3", "unknown field `links`, expected `link-lengths-m`"),
        ("[controller.limits]", "margin = 0.1", "unknown field `margin`, expected `min-rad` or `max-rad`"),
        ("[controller.gains]", "k-p = 1.0", "unknown field `k-p`, expected one of `alpha`, `sigma1`, `sigma2`, `k-n`, `k-y`, `k-s`"),
        (
            "[controller.estimator]",
            "forgetting = 0.9",
            "unknown field `forgetting`, expected one of `inertia-floor-kgm2`, `mass-floor-kg`, `initial-link-data`, `gamma0`",
        ),
        ("[controller.trajectory]", "phase = 0.0", "unknown field `phase`, expected one of `speed-m-s`, `omega-rad-s`, `start-m`"),
    ];
    for (section, line, want) in rows {
        let key = line.split(' ').next().unwrap();
        Case::new().after(section, line).malformed(&[&format!("| {key}"), want]);
    }
}

#[test]
fn controller_values_just_inside_their_bounds_are_accepted() {
    let rows: Vec<(&str, Case)> = vec![
        ("rate-hz = 10", Case::new().set("[controller]", "rate-hz", "10.0")),
        (
            "rate-hz = 100000 (spin margin within its 10 us period)",
            Case::new().set("[controller]", "rate-hz", "100000.0").set("[timing]", "spin-margin-us", "10"),
        ),
        (
            "link lengths just inside (0.001, 100)",
            Case::new().replace("link-lengths-m = [0.4, 0.36, 0.32]", "link-lengths-m = [0.0011, 0.36, 99.9]"),
        ),
        (
            "limits: small min, max just below 100",
            Case::new()
                .set("[controller.limits]", "min-rad", "[1e-9, 0.5, 0.1]")
                .set("[controller.limits]", "max-rad", "[2.0, 2.0, 99.9]"),
        ),
        (
            "gains at their upper bounds (live bounds left to their defaults around them)",
            Case::new()
                .drop_section("[live-params]")
                .set("[controller.gains]", "alpha", "1e4")
                .set("[controller.gains]", "sigma1", "1e4")
                .set("[controller.gains]", "sigma2", "1e4")
                .set("[controller.gains]", "k-n", "1e4")
                .set("[controller.gains]", "k-y", "1e3")
                .set("[controller.gains]", "k-s", "1e4"),
        ),
        ("k-s = 0 switches the sub-task off", Case::new().set("[controller.gains]", "k-s", "0.0")),
        (
            "floors at their upper bounds",
            Case::new().set("[controller.estimator]", "inertia-floor-kgm2", "1.0").set("[controller.estimator]", "mass-floor-kg", "100.0"),
        ),
        (
            "initial link data at +-1e4",
            Case::new().set("[controller.estimator]", "initial-link-data", "[1e4, -1e4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]"),
        ),
        (
            "gamma0 diagonal at 1e12",
            Case::new().set("[controller.estimator.gamma0]", "diagonal", "[1e12, 1e12, 1e12, 1e12, 1e12, 1e12, 1e12, 1e12, 1e12, 1e-9]"),
        ),
        ("gamma0 paper-phi-identity with the default null-space information", paper_phi_identity("")),
        (
            "trajectory at its bounds",
            Case::new()
                .set("[controller.trajectory]", "speed-m-s", "[10.0, -10.0]")
                .set("[controller.trajectory]", "omega-rad-s", "[1e3, 1e-9]")
                .after("[controller.trajectory]", "start-m = [100.0, -100.0]"),
        ),
    ];
    for (what, case) in rows {
        let text = case.text.clone();
        if let Err(e) = DaemonConfig::parse(&text, "test") {
            panic!("{what}: {e}");
        }
    }
}

#[test]
fn controller_gamma0_null_space_information_in_kebab_case_is_accepted() {
    paper_phi_identity("null-space-information = 1e12").accepted();
}

// [live-params]: the bounds of live gain changes (rtarm_daemon::params).

#[test]
fn live_params_range_above_the_structural_bound_is_refused() {
    Case::new()
        .set("[live-params]", "k-y", "[0.05, 2000.0]")
        .rejects("live-params.k-y = [0.05, 2000] is invalid: need 0 < min <= max <= 1e3");
}

#[test]
fn live_params_range_with_min_above_max_is_refused() {
    Case::new()
        .set("[live-params]", "k-s", "[3.0, 1.0]")
        .rejects("live-params.k-s = [3, 1] is invalid: need 0 <= min <= max <= 1e4");
}

#[test]
fn live_params_range_excluding_the_configured_gain_is_refused() {
    Case::new().set("[live-params]", "sigma1", "[5.0, 10.0]").rejects(
        "controller.gains.sigma1 = 4 lies outside live-params.sigma1 = [5, 10]: the configured gain must be inside its live bounds",
    );
}

#[test]
fn live_params_of_wrong_length_or_unknown_key_are_refused() {
    Case::new().set("[live-params]", "k-s", "[0.0, 1.0, 2.0]").malformed(&["k-s"]);
    Case::new().after("[live-params]", "alpha = [0.5, 2.0]").malformed(&["unknown field `alpha`"]);
}

#[test]
fn live_params_section_is_accepted_and_read() {
    let cfg = Case::new().set("[live-params]", "enabled", "false").unset("[live-params]", "sigma1").accepted();
    assert_eq!(cfg.live_params.enabled, Some(false));
    assert_eq!(cfg.live_params.k_s, Some([0.0, 10.0]));
    assert_eq!(cfg.live_params.sigma1, None, "left out: the default range");
}

#[test]
fn on_plant_shutdown_of_unknown_value_is_refused() {
    Case::new().replace("on-plant-shutdown = \"hold\"\n", "on-plant-shutdown = \"pause\"\n").malformed(&["unknown variant `pause`, expected `stop` or `hold`"]);
}
