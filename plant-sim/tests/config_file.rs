//! `rtarm-plant-sim --config FILE`: one test per rule of the plant config. Each
//! test derives an invalid file from deploy/config/plant-sim.toml by one textual
//! edit, runs the real binary on it and checks: exit status 1, the message naming
//! the field (its full dotted path), the value and the bound, no panic, nothing
//! left in /dev/shm. Values just inside a bound are checked with
//! `PlantSimConfig::parse` (a valid file would start the simulator).

use rtarm_plant_sim::config::PlantSimConfig;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};

const PLANT: &str = env!("CARGO_BIN_EXE_rtarm-plant-sim");
const BASE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/config/plant-sim.toml");
const DEPLOYED_ICEORYX2: &str = "/etc/rtarm/iceoryx2.toml";
const SHIPPED_ICEORYX2: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/iceoryx2/iceoryx2.toml");

/// The example plant config in a fresh directory, with a private iceoryx2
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
        let prefix = format!("rtpcf{tag}_");
        let text = std::fs::read_to_string(BASE).unwrap();
        let text = replace_once(
            &text,
            "instance = \"rtarm\"\n",
            &format!("instance = \"pcf{tag}\"\niceoryx2-root = \"{}\"\niceoryx2-prefix = \"{prefix}\"\n", root.display()),
        );
        let text = replace_once(&text, "startup-timeout-ms = 10000\n", "startup-timeout-ms = 200\n");
        // The installed iceoryx2 config is the repository's (its root and prefix overridden above).
        let text = replace_once(&text, &format!("iceoryx2-config = \"{DEPLOYED_ICEORYX2}\"\n"), &format!("iceoryx2-config = \"{SHIPPED_ICEORYX2}\"\n"));
        Case { dir, prefix, text }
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

    /// Removes `key` from the `nth` section headed `header`.
    fn unset_at(mut self, header: &str, nth: usize, key: &str) -> Case {
        self = self.set_at(header, nth, key, "@REMOVED@");
        self.text = replace_once(&self.text, &format!("\n{key} = @REMOVED@\n"), "\n");
        self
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
        let path = self.dir().join("plant-sim.toml");
        std::fs::write(&path, &self.text).unwrap();
        path
    }

    /// Runs the binary on the file: exit status 1, no panic, no residue; returns (path, stderr).
    fn run(&self) -> (String, String) {
        let path = self.write();
        let out = Command::new(PLANT).arg("--config").arg(&path).env_remove("RUST_LOG").output().unwrap();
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
        let want = format!("rtarm-plant-sim: error: plant config {path}: {message}\n");
        assert!(stderr.contains(&want), "expected {want:?} in:\n{stderr}");
    }

    /// The file is refused by the TOML/serde stage with all of `fragments` in the message.
    fn malformed(self, fragments: &[&str]) {
        let (path, stderr) = self.run();
        let want = format!("rtarm-plant-sim: error: plant config {path} is malformed: TOML parse error");
        assert!(stderr.contains(&want), "expected {want:?} in:\n{stderr}");
        for f in fragments {
            assert!(stderr.contains(f), "expected {f:?} in:\n{stderr}");
        }
    }

    /// The file passes validation.
    fn accepted(self) -> PlantSimConfig {
        PlantSimConfig::parse(&self.text, "test").unwrap_or_else(|e| panic!("{e}\nconfig:\n{}", self.text))
    }
}

fn cpu_count() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

#[test]
fn the_base_of_these_tests_is_valid() {
    let cfg = Case::new().accepted();
    assert_eq!(cfg.timing.startup_timeout_ms, 200);
    // ... and a run of it ends with "no controller" within the startup timeout, cleanly.
    let (_, stderr) = Case::new().run();
    assert!(stderr.contains("rtarm-plant-sim: error: "), "{stderr}");
    assert!(stderr.contains("200 ms"), "{stderr}");
}

// ---- file level ----------------------------------------------------------------

#[test]
fn unknown_top_level_key_is_refused() {
    Case::new().replace("\nrate-hz = 1000.0\n", "\nrate-hz = 1000.0\nbogus = 1\n").malformed(&[
        "bogus = 1",
        "unknown field `bogus`, expected one of `rate-hz`, `ipc`, `timing`, `run`, `realtime`, `watchdog`, `initial`, `plant`",
    ]);
}

#[test]
fn unknown_section_is_refused() {
    Case::new().append("[bogus]\nx = 1").malformed(&["[bogus]", "unknown field `bogus`, expected one of `rate-hz`"]);
}

#[test]
fn missing_initial_section_is_refused() {
    Case::new().drop_section("[initial]").malformed(&["missing field `initial`"]);
}

// ---- rate-hz ------------------------------------------------------------------------

const RATE: &str = "rate-hz = 1000.0\n";

#[test]
fn rate_below_10_hz_is_refused() {
    Case::new().replace(RATE, "rate-hz = 9.99\n").rejects("rate-hz = 9.99 is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn rate_above_100_khz_is_refused() {
    Case::new().replace(RATE, "rate-hz = 100001.0\n").rejects("rate-hz = 100001 is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn rate_nan_is_refused() {
    Case::new().replace(RATE, "rate-hz = nan\n").rejects("rate-hz = NaN is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn rate_missing_is_refused() {
    Case::new().replace(RATE, "").malformed(&["missing field `rate-hz`"]);
}

#[test]
fn rate_of_wrong_type_is_refused() {
    Case::new().replace(RATE, "rate-hz = \"fast\"\n").malformed(&["rate-hz = \"fast\"", "invalid type: string \"fast\", expected f64"]);
}

#[test]
fn rate_just_inside_its_bounds_is_accepted() {
    assert_eq!(Case::new().replace(RATE, "rate-hz = 10.0\n").accepted().rate_hz, 10.0);
    // 100 kHz: a 10 us period, so the spin margin must fit in it.
    let cfg = Case::new().replace(RATE, "rate-hz = 100000.0\n").set("[timing]", "spin-margin-us", "10").accepted();
    assert_eq!(cfg.rate_hz, 100_000.0);
}

// ---- [ipc] ------------------------------------------------------------------------

const INSTANCE_BOUND: &str = "it must be 1-64 characters of [A-Za-z0-9_-]";
const ROOT_BOUND: &str = "it must be an absolute path of at most 200 bytes";
const PREFIX_BOUND: &str = "it must be 1-32 characters of [A-Za-z0-9_-]";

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
fn ipc_iceoryx2_config_missing_is_refused() {
    let c = Case::new();
    let p = c.dir().join("no-such-iceoryx2.toml").display().to_string();
    c.set("[ipc]", "iceoryx2-config", &format!("\"{p}\""))
        .rejects(&format!("ipc.iceoryx2-config = \"{p}\" is invalid: cannot read it: No such file or directory (os error 2)"));
}

#[test]
fn ipc_iceoryx2_config_relative_is_refused() {
    Case::new()
        .set("[ipc]", "iceoryx2-config", "\"iceoryx2.toml\"")
        .rejects("ipc.iceoryx2-config = \"iceoryx2.toml\" is invalid: it must be an absolute path (valid UTF-8)");
}

#[test]
fn ipc_values_just_inside_their_bounds_are_accepted() {
    let cfg = Case::new().set("[ipc]", "instance", &format!("\"{}\"", "a".repeat(64))).accepted();
    assert_eq!(cfg.ipc.instance.len(), 64);
    let root = format!("/{}", "r".repeat(199));
    let cfg = Case::new().set("[ipc]", "iceoryx2-root", &format!("\"{root}\"")).accepted();
    assert_eq!(cfg.ipc.iceoryx2_root.unwrap().as_os_str().len(), 200);
    let cfg = Case::new().set("[ipc]", "iceoryx2-prefix", &format!("\"{}\"", "p".repeat(32))).accepted();
    assert_eq!(cfg.ipc.iceoryx2_prefix.unwrap().len(), 32);
}

// ---- [timing] (bounds against the period of rate-hz = 1000) -------------------------------

const TIMING: &str = "[timing]";
const PEER_BOUND: &str = "two control periods <= peer-timeout-ms <= 60000";

#[test]
fn timing_spin_margin_above_the_period_is_refused() {
    Case::new()
        .set(TIMING, "spin-margin-us", "1001")
        .rejects("timing.spin-margin-us = 1001 is out of range: 0 <= spin-margin-us <= the control period");
}

#[test]
fn timing_peer_timeout_zero_is_refused() {
    Case::new().set(TIMING, "peer-timeout-ms", "0").rejects(&format!("timing.peer-timeout-ms = 0 is out of range: {PEER_BOUND}"));
}

#[test]
fn timing_peer_timeout_below_two_periods_is_refused() {
    Case::new().set(TIMING, "peer-timeout-ms", "1").rejects(&format!("timing.peer-timeout-ms = 1 is out of range: {PEER_BOUND}"));
}

#[test]
fn timing_peer_timeout_below_two_periods_at_10_hz_is_refused() {
    Case::new()
        .replace(RATE, "rate-hz = 10.0\n")
        .set(TIMING, "peer-timeout-ms", "199")
        .rejects(&format!("timing.peer-timeout-ms = 199 is out of range: {PEER_BOUND}"));
}

#[test]
fn timing_peer_timeout_above_60000_is_refused() {
    Case::new().set(TIMING, "peer-timeout-ms", "60001").rejects(&format!("timing.peer-timeout-ms = 60001 is out of range: {PEER_BOUND}"));
}

#[test]
fn timing_startup_timeout_zero_is_refused() {
    Case::new()
        .set(TIMING, "startup-timeout-ms", "0")
        .rejects("timing.startup-timeout-ms = 0 is out of range: 1 <= startup-timeout-ms <= 600000");
}

#[test]
fn timing_startup_timeout_above_600000_is_refused() {
    Case::new()
        .set(TIMING, "startup-timeout-ms", "600001")
        .rejects("timing.startup-timeout-ms = 600001 is out of range: 1 <= startup-timeout-ms <= 600000");
}

#[test]
fn timing_unknown_pacing_is_refused() {
    Case::new()
        .set(TIMING, "pacing", "\"warp\"")
        .malformed(&["pacing = \"warp\"", "unknown variant `warp`, expected one of `timer`, `plant`, `fast`"]);
}

#[test]
fn timing_unknown_wake_is_refused() {
    Case::new()
        .set(TIMING, "wake", "\"nap\"")
        .malformed(&["wake = \"nap\"", "unknown variant `nap`, expected one of `spin`, `event`, `sleep-then-spin`"]);
}

#[test]
fn timing_missing_pacing_is_refused() {
    Case::new().unset(TIMING, "pacing").malformed(&["[timing]", "missing field `pacing`"]);
}

#[test]
fn timing_negative_peer_timeout_is_refused() {
    Case::new().set(TIMING, "peer-timeout-ms", "-1").malformed(&["peer-timeout-ms = -1", "invalid value: integer `-1`, expected u64"]);
}

#[test]
fn timing_unknown_key_is_refused() {
    Case::new().after(TIMING, "bogus = 1").malformed(&[
        "bogus = 1",
        "unknown field `bogus`, expected one of `pacing`, `wake`, `spin-margin-us`, `peer-timeout-ms`, `startup-timeout-ms`, `overrun`",
    ]);
}

#[test]
fn timing_values_just_inside_their_bounds_are_accepted() {
    let rows: [(&str, Case); 6] = [
        ("spin-margin-us = the period", Case::new().set(TIMING, "spin-margin-us", "1000")),
        ("peer-timeout-ms = two periods", Case::new().set(TIMING, "peer-timeout-ms", "2")),
        ("peer-timeout-ms = two periods at 10 Hz", Case::new().replace(RATE, "rate-hz = 10.0\n").set(TIMING, "peer-timeout-ms", "200")),
        ("peer-timeout-ms = 60000", Case::new().set(TIMING, "peer-timeout-ms", "60000")),
        ("startup-timeout-ms = 1", Case::new().set(TIMING, "startup-timeout-ms", "1")),
        ("startup-timeout-ms = 600000", Case::new().set(TIMING, "startup-timeout-ms", "600000")),
    ];
    for (what, case) in rows {
        if let Err(e) = PlantSimConfig::parse(&case.text, "test") {
            panic!("{what}: {e}");
        }
    }
}

// ---- [run] ----------------------------------------------------------------------------

#[test]
fn run_ticks_zero_is_refused() {
    Case::new().append("[run]\nticks = 0").rejects("run.ticks = 0 is out of range: run.ticks >= 1");
}

#[test]
fn run_unknown_key_is_refused() {
    Case::new().append("[run]\nstates = 5").malformed(&["states = 5", "unknown field `states`, expected `ticks`"]);
}

#[test]
fn run_ticks_one_is_accepted() {
    assert_eq!(Case::new().append("[run]\nticks = 1").accepted().run.ticks, Some(1));
}

// ---- [realtime] -----------------------------------------------------------------------------

const RT: &str = "[realtime]";

#[test]
fn realtime_priority_zero_is_refused() {
    Case::new().set(RT, "priority", "0").rejects("realtime.priority = 0 is out of range: 1 <= priority <= 99");
}

#[test]
fn realtime_priority_100_is_refused() {
    Case::new().set(RT, "priority", "100").rejects("realtime.priority = 100 is out of range: 1 <= priority <= 99");
}

#[test]
fn realtime_cpu_equal_to_the_cpu_count_is_refused() {
    let n = cpu_count();
    Case::new().set(RT, "cpu", &n.to_string()).rejects(&format!("realtime.cpu = {n} is out of range: 0 <= cpu < the number of CPUs"));
}

#[test]
fn realtime_prefault_stack_above_8192_kib_is_refused() {
    Case::new()
        .set(RT, "prefault-stack-kib", "8193")
        .rejects("realtime.prefault-stack-kib = 8193 is out of range: 0 <= prefault-stack-kib <= 8192");
}

#[test]
fn realtime_unknown_policy_is_refused() {
    Case::new().set(RT, "policy", "\"rr\"").malformed(&["policy = \"rr\"", "unknown variant `rr`, expected `fifo` or `other`"]);
}

#[test]
fn realtime_cpu_of_wrong_type_is_refused() {
    Case::new().set(RT, "cpu", "-1").malformed(&["cpu = -1", "invalid value: integer `-1`, expected u32"]);
}

#[test]
fn realtime_unknown_key_is_refused() {
    Case::new().after(RT, "nice = 5").malformed(&[
        "nice = 5",
        "unknown field `nice`, expected one of `policy`, `priority`, `lock-memory`, `cpu`, `prefault-stack-kib`",
    ]);
}

#[test]
fn realtime_values_just_inside_their_bounds_are_accepted() {
    assert_eq!(Case::new().set(RT, "priority", "1").accepted().realtime.priority, 1);
    assert_eq!(Case::new().set(RT, "priority", "99").accepted().realtime.priority, 99);
    let last = cpu_count() as u32 - 1;
    assert_eq!(Case::new().set(RT, "cpu", &last.to_string()).accepted().realtime.cpu, Some(last));
    assert_eq!(Case::new().set(RT, "prefault-stack-kib", "8192").accepted().realtime.prefault_stack_kib, 8192);
}

// ---- [watchdog] (absent from the example: appended) -----------------------------------------

fn watchdog(body: &str) -> Case {
    Case::new().append(&format!("[watchdog]\n{body}"))
}

#[test]
fn watchdog_deadline_zero_is_refused() {
    watchdog("deadline-ms = 0.0").rejects("watchdog.deadline-ms = 0 is out of range: must lie in (0, 60000] ms");
}

#[test]
fn watchdog_deadline_above_60_s_is_refused() {
    watchdog("deadline-ms = 60000.5").rejects("watchdog.deadline-ms = 60000.5 is out of range: must lie in (0, 60000] ms");
}

#[test]
fn watchdog_deadline_nan_is_refused() {
    watchdog("deadline-ms = nan").rejects("watchdog.deadline-ms = NaN is out of range: must lie in (0, 60000] ms");
}

#[test]
fn watchdog_latch_zero_is_refused() {
    watchdog("latch-after-misses = 0").rejects("watchdog.latch-after-misses = 0 is out of range: must lie in [1, 1000000]");
}

#[test]
fn watchdog_latch_above_1e6_is_refused() {
    watchdog("latch-after-misses = 1000001").rejects("watchdog.latch-after-misses = 1000001 is out of range: must lie in [1, 1000000]");
}

#[test]
fn watchdog_negative_braking_kd_is_refused() {
    watchdog("braking-kd-nms = [-1.0, 5.0, 5.0]").rejects("watchdog.braking-kd-nms[0] = -1 is out of range: must lie in [0, 1e4] N m s/rad");
}

#[test]
fn watchdog_braking_kd_above_1e4_is_refused() {
    watchdog("braking-kd-nms = [5.0, 5.0, 10001.0]").rejects("watchdog.braking-kd-nms[2] = 10001 is out of range: must lie in [0, 1e4] N m s/rad");
}

#[test]
fn watchdog_unknown_safe_torque_is_refused() {
    watchdog("safe-torque = \"hold\"").malformed(&["safe-torque = \"hold\"", "unknown variant `hold`, expected `zero` or `braking`"]);
}

#[test]
fn watchdog_latch_of_wrong_type_is_refused() {
    watchdog("latch-after-misses = 1.5").malformed(&["latch-after-misses = 1.5", "invalid type: floating point `1.5`, expected u32"]);
}

#[test]
fn watchdog_unknown_key_is_refused() {
    watchdog("timeout-ms = 5.0").malformed(&[
        "timeout-ms = 5.0",
        "unknown field `timeout-ms`, expected one of `deadline-ms`, `latch-after-misses`, `safe-torque`, `braking-kd-nms`",
    ]);
}

#[test]
fn watchdog_values_just_inside_their_bounds_are_accepted() {
    let cfg = watchdog("deadline-ms = 60000.0\nlatch-after-misses = 1\nsafe-torque = \"zero\"\nbraking-kd-nms = [0.0, 1e4, 0.0]").accepted();
    assert_eq!(cfg.watchdog.deadline_ms, 60_000.0);
    assert_eq!(cfg.watchdog.latch_after_misses, 1);
    let cfg = watchdog("deadline-ms = 1e-6\nlatch-after-misses = 1000000").accepted();
    assert_eq!(cfg.watchdog.latch_after_misses, 1_000_000);
}

// ---- [initial] ----------------------------------------------------------------------------------

const INITIAL: &str = "[initial]";

#[test]
fn initial_theta_beyond_100_rad_is_refused() {
    Case::new()
        .set(INITIAL, "theta-rad", "[100.5, 0.5, 3.3]")
        .rejects("initial.theta-rad[0] = 100.5 is out of range: |theta| must be <= 100 rad");
}

#[test]
fn initial_theta_nan_is_refused() {
    Case::new()
        .set(INITIAL, "theta-rad", "[0.5, 0.5, nan]")
        .rejects("initial.theta-rad[2] = NaN is out of range: |theta| must be <= 100 rad");
}

#[test]
fn initial_theta_dot_beyond_100_rad_s_is_refused() {
    Case::new()
        .set(INITIAL, "theta-dot-rad-s", "[0.0, -101.0, 0.0]")
        .rejects("initial.theta-dot-rad-s[1] = -101 is out of range: |theta_dot| must be <= 100 rad/s");
}

#[test]
fn initial_missing_theta_is_refused() {
    Case::new().unset(INITIAL, "theta-rad").malformed(&["[initial]", "missing field `theta-rad`"]);
}

#[test]
fn initial_theta_of_two_elements_is_refused() {
    Case::new()
        .set(INITIAL, "theta-rad", "[0.5, 0.5]")
        .malformed(&["theta-rad = [0.5, 0.5]", "invalid length 2, expected an array of length 3"]);
}

#[test]
fn initial_theta_of_four_elements_is_refused() {
    Case::new()
        .set(INITIAL, "theta-rad", "[0.5, 0.5, 3.3, 0.0]")
        .malformed(&["theta-rad = [0.5, 0.5, 3.3, 0.0]", "invalid length 4", "expected an array of length 3"]);
}

#[test]
fn initial_unknown_key_is_refused() {
    Case::new().after(INITIAL, "t-s = 0.0").malformed(&["t-s = 0.0", "unknown field `t-s`, expected `theta-rad` or `theta-dot-rad-s`"]);
}

#[test]
fn initial_values_just_inside_their_bounds_are_accepted() {
    let cfg = Case::new().set(INITIAL, "theta-rad", "[100.0, -100.0, 0.0]").set(INITIAL, "theta-dot-rad-s", "[100.0, -100.0, 0.0]").accepted();
    assert_eq!(cfg.initial.theta_rad, [100.0, -100.0, 0.0]);
    // theta-dot-rad-s is optional (at rest).
    assert_eq!(Case::new().unset(INITIAL, "theta-dot-rad-s").accepted().initial.theta_dot_rad_s, [0.0; 3]);
}

// ---- [plant.geometry], [[plant.links.links]], [plant.integrator] ----------------------------------

const GEOMETRY: &str = "[plant.geometry]";
const LINK: &str = "[[plant.links.links]]";
const INTEGRATOR: &str = "[plant.integrator]";

#[test]
fn plant_link_length_at_1_mm_is_refused() {
    Case::new()
        .set(GEOMETRY, "link-lengths-m", "[0.001, 0.36, 0.32]")
        .rejects("plant.geometry.link-lengths-m[0] = 0.001 is out of range: must lie in (0.001, 100) m");
}

#[test]
fn plant_link_length_of_100_m_is_refused() {
    Case::new()
        .set(GEOMETRY, "link-lengths-m", "[0.4, 0.36, 100.0]")
        .rejects("plant.geometry.link-lengths-m[2] = 100 is out of range: must lie in (0.001, 100) m");
}

#[test]
fn plant_link_lengths_of_wrong_length_are_refused() {
    Case::new()
        .set(GEOMETRY, "link-lengths-m", "[0.4, 0.36]")
        .malformed(&["link-lengths-m = [0.4, 0.36]", "invalid length 2, expected an array of length 3"]);
}

#[test]
fn plant_link_mass_zero_is_refused() {
    Case::new()
        .set_at(LINK, 0, "mass-kg", "0.0")
        .rejects("plant.links.links[0].mass-kg = 0 is out of range: must lie in (0, 1e4) kg");
}

#[test]
fn plant_link_mass_of_1e4_kg_is_refused() {
    Case::new()
        .set_at(LINK, 2, "mass-kg", "1e4")
        .rejects("plant.links.links[2].mass-kg = 10000 is out of range: must lie in (0, 1e4) kg");
}

#[test]
fn plant_link_com_of_100_m_is_refused() {
    Case::new()
        .set_at(LINK, 1, "com-m", "-100.0")
        .rejects("plant.links.links[1].com-m = -100 is out of range: |com| must be below 100 m");
}

#[test]
fn plant_link_negative_inertia_is_refused() {
    Case::new()
        .set_at(LINK, 0, "inertia-com-kgm2", "-0.1")
        .rejects("plant.links.links[0].inertia-com-kgm2 = -0.1 is out of range: must lie in [0, 1e4) kg m^2");
}

#[test]
fn plant_link_inertia_of_1e4_is_refused() {
    Case::new()
        .set_at(LINK, 1, "inertia-com-kgm2", "1e4")
        .rejects("plant.links.links[1].inertia-com-kgm2 = 10000 is out of range: must lie in [0, 1e4) kg m^2");
}

#[test]
fn plant_link_negative_friction_is_refused() {
    Case::new()
        .set_at(LINK, 2, "friction-nms", "-1.0")
        .rejects("plant.links.links[2].friction-nms = -1 is out of range: must lie in [0, 1e4) N m s");
}

#[test]
fn plant_link_friction_of_1e4_is_refused() {
    Case::new()
        .set_at(LINK, 0, "friction-nms", "1e4")
        .rejects("plant.links.links[0].friction-nms = 10000 is out of range: must lie in [0, 1e4) N m s");
}

#[test]
fn plant_two_links_are_refused() {
    let c = Case::new();
    let at = c.text.rfind(LINK).unwrap();
    let end = at + c.text[at..].find(INTEGRATOR).unwrap();
    let text = format!("{}{}", &c.text[..at], &c.text[end..]);
    Case { text, ..c }.malformed(&["invalid length 2, expected an array of length 3"]);
}

#[test]
fn plant_link_missing_mass_is_refused() {
    Case::new().unset_at(LINK, 1, "mass-kg").malformed(&["missing field `mass-kg`"]);
}

#[test]
fn plant_link_unknown_key_is_refused() {
    Case::new().replace("\nmass-kg = 3.6\n", "\nmass-kg = 3.6\nlength-m = 0.4\n").malformed(&[
        "length-m = 0.4",
        "unknown field `length-m`, expected one of `mass-kg`, `com-m`, `inertia-com-kgm2`, `friction-nms`",
    ]);
}

#[test]
fn plant_integrator_substeps_zero_is_refused() {
    Case::new().set(INTEGRATOR, "substeps", "0").rejects("plant.integrator.substeps = 0 is out of range: must lie in [1, 10000]");
}

#[test]
fn plant_integrator_substeps_above_10000_is_refused() {
    Case::new().set(INTEGRATOR, "substeps", "10001").rejects("plant.integrator.substeps = 10001 is out of range: must lie in [1, 10000]");
}

#[test]
fn plant_integrator_negative_substeps_are_refused() {
    Case::new().set(INTEGRATOR, "substeps", "-4").malformed(&["substeps = -4", "invalid value: integer `-4`, expected u32"]);
}

#[test]
fn plant_unknown_keys_are_refused() {
    let rows = [
        (INTEGRATOR, "method = \"rk4\"", "unknown field `method`, expected `substeps`"),
        (GEOMETRY, "links = 3", "unknown field `links`, expected `link-lengths-m`"),
    ];
    for (section, line, want) in rows {
        let key = line.split(' ').next().unwrap();
        Case::new().after(section, line).malformed(&[&format!("| {key}"), want]);
    }
    Case::new()
        .replace("\n[plant.geometry]\n", "\n[plant]\ngravity = 9.81\n\n[plant.geometry]\n")
        .malformed(&["gravity = 9.81", "unknown field `gravity`, expected one of `geometry`, `links`, `integrator`"]);
    Case::new()
        .replace("\n[plant.integrator]\n", "\n[plant.links]\ncount = 3\n\n[plant.integrator]\n")
        .malformed(&["count = 3", "unknown field `count`, expected `links`"]);
}

#[test]
fn plant_missing_integrator_is_refused() {
    Case::new().drop_section(INTEGRATOR).malformed(&["missing field `integrator`"]);
}

#[test]
fn plant_values_just_inside_their_bounds_are_accepted() {
    let rows: Vec<(&str, Case)> = vec![
        ("link lengths just inside (0.001, 100)", Case::new().set(GEOMETRY, "link-lengths-m", "[0.0011, 0.36, 99.9]")),
        ("mass just above 0", Case::new().set_at(LINK, 0, "mass-kg", "1e-9")),
        ("mass just below 1e4", Case::new().set_at(LINK, 2, "mass-kg", "9999.9")),
        ("com at 0 and negative", Case::new().set_at(LINK, 0, "com-m", "0.0").set_at(LINK, 1, "com-m", "-99.9")),
        ("inertia just below 1e4", Case::new().set_at(LINK, 1, "inertia-com-kgm2", "9999.9")),
        ("friction 0 and just below 1e4", Case::new().set_at(LINK, 0, "friction-nms", "0.0").set_at(LINK, 2, "friction-nms", "9999.9")),
        ("substeps = 1", Case::new().set(INTEGRATOR, "substeps", "1")),
        ("substeps = 10000", Case::new().set(INTEGRATOR, "substeps", "10000")),
    ];
    for (what, case) in rows {
        if let Err(e) = PlantSimConfig::parse(&case.text, "test") {
            panic!("{what}: {e}");
        }
    }
}
