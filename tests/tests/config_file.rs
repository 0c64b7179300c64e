//! The shared sections of the config files of `rtarm-daemon` and
//! `rtarm-plant-sim` (`[ipc]`, `[timing]`, `[run]`, `[realtime]`, the same
//! rtarm_ipc types in both): one test per rule, each run for both binaries on
//! their example config (see [`rtarm_system_tests::config_case`]). The tests of
//! each binary's own sections are daemon/tests/config_file.rs and
//! plant-sim/tests/config_file.rs.
//!
//! Needs the built binaries: `cargo build --release -p rtarm-daemon -p rtarm-plant-sim --bins`.

use rtarm_system_tests::config_case::{cpu_count, replace_once, Binary, Case, SHIPPED_ICEORYX2};

#[test]
fn the_base_of_these_tests_is_valid() {
    for bin in Binary::ALL {
        let cfg = Case::new(bin).accepted();
        assert_eq!(cfg.timing().startup_timeout_ms, 200, "{bin}");
        // ... and a run of it ends with "no peer" within the startup timeout, cleanly.
        let (_, stderr) = Case::new(bin).run();
        match bin {
            Binary::Daemon => {
                assert!(stderr.contains("no plant state on rtarm/dcf"), "{bin}: {stderr}");
                assert!(stderr.contains("within 200 ms"), "{bin}: {stderr}");
            }
            Binary::PlantSim => {
                assert!(stderr.contains("rtarm-plant-sim: error: "), "{bin}: {stderr}");
                assert!(stderr.contains("200 ms"), "{bin}: {stderr}");
            }
        }
    }
}

// ---- [ipc] --------------------------------------------------------------------

const INSTANCE_BOUND: &str = "it must be 1-64 characters of [A-Za-z0-9_-]";

#[test]
fn ipc_instance_with_a_slash_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set("[ipc]", "instance", "\"a/b\"").rejects(&format!("ipc.instance: instance prefix \"a/b\" is invalid: {INSTANCE_BOUND}"));
    }
}

#[test]
fn ipc_instance_empty_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set("[ipc]", "instance", "\"\"").rejects(&format!("ipc.instance: instance prefix \"\" is invalid: {INSTANCE_BOUND}"));
    }
}

#[test]
fn ipc_instance_of_65_characters_is_refused() {
    let v = "a".repeat(65);
    for bin in Binary::ALL {
        Case::new(bin)
            .set("[ipc]", "instance", &format!("\"{v}\""))
            .rejects(&format!("ipc.instance: instance prefix \"{v}\" is invalid: {INSTANCE_BOUND}"));
    }
}

#[test]
fn ipc_instance_of_wrong_type_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set("[ipc]", "instance", "7").malformed(&["instance = 7", "invalid type: integer `7`, expected a string"]);
    }
}

const ROOT_BOUND: &str = "it must be an absolute path of at most 200 bytes";

#[test]
fn ipc_iceoryx2_root_relative_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .set("[ipc]", "iceoryx2-root", "\"relative/iox2\"")
            .rejects(&format!("ipc.iceoryx2-root = \"relative/iox2\" is invalid: {ROOT_BOUND}"));
    }
}

#[test]
fn ipc_iceoryx2_root_of_201_bytes_is_refused() {
    let v = format!("/{}", "r".repeat(200));
    for bin in Binary::ALL {
        Case::new(bin).set("[ipc]", "iceoryx2-root", &format!("\"{v}\"")).rejects(&format!("ipc.iceoryx2-root = \"{v}\" is invalid: {ROOT_BOUND}"));
    }
}

const PREFIX_BOUND: &str = "it must be 1-32 characters of [A-Za-z0-9_-]";

#[test]
fn ipc_iceoryx2_prefix_with_a_slash_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set("[ipc]", "iceoryx2-prefix", "\"a/b\"").rejects(&format!("ipc.iceoryx2-prefix = \"a/b\" is invalid: {PREFIX_BOUND}"));
    }
}

#[test]
fn ipc_iceoryx2_prefix_empty_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set("[ipc]", "iceoryx2-prefix", "\"\"").rejects(&format!("ipc.iceoryx2-prefix = \"\" is invalid: {PREFIX_BOUND}"));
    }
}

#[test]
fn ipc_iceoryx2_prefix_of_33_characters_is_refused() {
    let v = "p".repeat(33);
    for bin in Binary::ALL {
        Case::new(bin)
            .set("[ipc]", "iceoryx2-prefix", &format!("\"{v}\""))
            .rejects(&format!("ipc.iceoryx2-prefix = \"{v}\" is invalid: {PREFIX_BOUND}"));
    }
}

#[test]
fn ipc_unknown_key_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .after("[ipc]", "bogus = 1")
            .malformed(&["bogus = 1", "unknown field `bogus`, expected one of `instance`, `iceoryx2-root`, `iceoryx2-prefix`, `iceoryx2-config`"]);
    }
}

#[test]
fn ipc_iceoryx2_config_relative_is_refused() {
    // The daemon's copy used a relative path with directories, the plant's a bare file name: both, on both.
    for bin in Binary::ALL {
        for v in ["deploy/iceoryx2/iceoryx2.toml", "iceoryx2.toml"] {
            Case::new(bin)
                .set("[ipc]", "iceoryx2-config", &format!("\"{v}\""))
                .rejects(&format!("ipc.iceoryx2-config = \"{v}\" is invalid: it must be an absolute path (valid UTF-8)"));
        }
    }
}

#[test]
fn ipc_iceoryx2_config_missing_is_refused() {
    for bin in Binary::ALL {
        let c = Case::new(bin);
        let p = c.dir().join("no-such-iceoryx2.toml").display().to_string();
        c.set("[ipc]", "iceoryx2-config", &format!("\"{p}\""))
            .rejects(&format!("ipc.iceoryx2-config = \"{p}\" is invalid: cannot read it: No such file or directory (os error 2)"));
    }
}

#[test]
fn ipc_iceoryx2_config_with_an_unknown_key_is_refused() {
    let shipped = std::fs::read_to_string(SHIPPED_ICEORYX2).unwrap();
    for bin in Binary::ALL {
        let c = Case::new(bin);
        let p = c.dir().join("iceoryx2.toml");
        std::fs::write(&p, replace_once(&shipped, "[global.node]\n", "[global.node]\ndirectry = \"nodes\"\n")).unwrap();
        let p = p.display().to_string();
        c.set("[ipc]", "iceoryx2-config", &format!("\"{p}\"")).rejects(&format!(
            "ipc.iceoryx2-config = \"{p}\" is invalid: unknown key `global.node.directry` (not an iceoryx2 0.10 setting)"
        ));
    }
}

#[test]
fn ipc_iceoryx2_config_that_is_not_toml_is_refused() {
    for bin in Binary::ALL {
        let c = Case::new(bin);
        let p = c.dir().join("iceoryx2.toml");
        std::fs::write(&p, "[global\n").unwrap();
        let p = p.display().to_string();
        c.set("[ipc]", "iceoryx2-config", &format!("\"{p}\""))
            .rejects_starting(&format!("ipc.iceoryx2-config = \"{p}\" is invalid: not an iceoryx2 0.10 config: TOML parse error at line 1"));
    }
}

#[test]
fn ipc_values_just_inside_their_bounds_are_accepted() {
    for bin in Binary::ALL {
        let cfg = Case::new(bin).set("[ipc]", "instance", &format!("\"{}\"", "a".repeat(64))).accepted();
        assert_eq!(cfg.ipc().instance.len(), 64, "{bin}");
        let cfg = Case::new(bin).set("[ipc]", "instance", "\"A-z_9\"").accepted();
        assert_eq!(cfg.ipc().instance, "A-z_9", "{bin}");
        let root = format!("/{}", "r".repeat(199));
        let cfg = Case::new(bin).set("[ipc]", "iceoryx2-root", &format!("\"{root}\"")).accepted();
        assert_eq!(cfg.ipc().iceoryx2_root.as_ref().unwrap().as_os_str().len(), 200, "{bin}");
        let cfg = Case::new(bin).set("[ipc]", "iceoryx2-prefix", &format!("\"{}\"", "p".repeat(32))).accepted();
        assert_eq!(cfg.ipc().iceoryx2_prefix.as_ref().unwrap().len(), 32, "{bin}");
        let cfg = Case::new(bin).set("[ipc]", "iceoryx2-prefix", "\"x\"").accepted();
        assert_eq!(cfg.ipc().iceoryx2_prefix.as_deref(), Some("x"), "{bin}");
    }
}

// ---- [timing] (bounds against the control period of rate-hz = 1000: the daemon's
// controller.rate-hz, the plant's rate-hz; see Case::rate_hz) -----------------------

const TIMING: &str = "[timing]";
const PEER_BOUND: &str = "two control periods <= peer-timeout-ms <= 60000";

/// `overrun = value` in [timing]: the daemon's example sets the key, the
/// plant's leaves it to its default (catch-up), so there it is added.
fn with_overrun(bin: Binary, value: &str) -> Case {
    match bin {
        Binary::Daemon => Case::new(bin).set(TIMING, "overrun", value),
        Binary::PlantSim => Case::new(bin).after(TIMING, &format!("overrun = {value}")),
    }
}

#[test]
fn timing_spin_margin_above_the_period_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .set(TIMING, "spin-margin-us", "1001")
            .rejects("timing.spin-margin-us = 1001 is out of range: 0 <= spin-margin-us <= the control period");
    }
}

#[test]
fn timing_peer_timeout_zero_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(TIMING, "peer-timeout-ms", "0").rejects(&format!("timing.peer-timeout-ms = 0 is out of range: {PEER_BOUND}"));
    }
}

#[test]
fn timing_peer_timeout_below_two_periods_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(TIMING, "peer-timeout-ms", "1").rejects(&format!("timing.peer-timeout-ms = 1 is out of range: {PEER_BOUND}"));
    }
}

#[test]
fn timing_peer_timeout_below_two_periods_at_10_hz_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .rate_hz("10.0")
            .set(TIMING, "peer-timeout-ms", "199")
            .rejects(&format!("timing.peer-timeout-ms = 199 is out of range: {PEER_BOUND}"));
    }
}

#[test]
fn timing_peer_timeout_above_60000_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(TIMING, "peer-timeout-ms", "60001").rejects(&format!("timing.peer-timeout-ms = 60001 is out of range: {PEER_BOUND}"));
    }
}

#[test]
fn timing_startup_timeout_zero_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .set(TIMING, "startup-timeout-ms", "0")
            .rejects("timing.startup-timeout-ms = 0 is out of range: 1 <= startup-timeout-ms <= 600000");
    }
}

#[test]
fn timing_startup_timeout_above_600000_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .set(TIMING, "startup-timeout-ms", "600001")
            .rejects("timing.startup-timeout-ms = 600001 is out of range: 1 <= startup-timeout-ms <= 600000");
    }
}

#[test]
fn timing_unknown_pacing_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .set(TIMING, "pacing", "\"warp\"")
            .malformed(&["pacing = \"warp\"", "unknown variant `warp`, expected one of `timer`, `plant`, `fast`"]);
    }
}

#[test]
fn timing_unknown_wake_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .set(TIMING, "wake", "\"nap\"")
            .malformed(&["wake = \"nap\"", "unknown variant `nap`, expected one of `spin`, `event`, `sleep-then-spin`"]);
    }
}

#[test]
fn timing_unknown_overrun_is_refused() {
    for bin in Binary::ALL {
        with_overrun(bin, "\"drop\"").malformed(&["overrun = \"drop\"", "unknown variant `drop`, expected `catch-up` or `skip`"]);
    }
}

#[test]
fn timing_missing_pacing_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).unset(TIMING, "pacing").malformed(&["[timing]", "missing field `pacing`"]);
    }
}

#[test]
fn timing_missing_wake_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).unset(TIMING, "wake").malformed(&["[timing]", "missing field `wake`"]);
    }
}

#[test]
fn timing_negative_spin_margin_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(TIMING, "spin-margin-us", "-1").malformed(&["spin-margin-us = -1", "invalid value: integer `-1`, expected u64"]);
    }
}

#[test]
fn timing_negative_peer_timeout_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(TIMING, "peer-timeout-ms", "-1").malformed(&["peer-timeout-ms = -1", "invalid value: integer `-1`, expected u64"]);
    }
}

#[test]
fn timing_peer_timeout_of_wrong_type_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .set(TIMING, "peer-timeout-ms", "\"1000\"")
            .malformed(&["peer-timeout-ms = \"1000\"", "invalid type: string \"1000\", expected u64"]);
    }
}

#[test]
fn timing_unknown_key_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).after(TIMING, "bogus = 1").malformed(&[
            "bogus = 1",
            "unknown field `bogus`, expected one of `pacing`, `wake`, `spin-margin-us`, `peer-timeout-ms`, `startup-timeout-ms`, `overrun`",
        ]);
    }
}

#[test]
fn timing_values_just_inside_their_bounds_are_accepted() {
    for bin in Binary::ALL {
        let rows: [(&str, Case); 9] = [
            ("spin-margin-us = the period", Case::new(bin).set(TIMING, "spin-margin-us", "1000")),
            ("spin-margin-us = 0", Case::new(bin).set(TIMING, "spin-margin-us", "0")),
            ("peer-timeout-ms = two periods", Case::new(bin).set(TIMING, "peer-timeout-ms", "2")),
            ("peer-timeout-ms = two periods at 10 Hz", Case::new(bin).rate_hz("10.0").set(TIMING, "peer-timeout-ms", "200")),
            ("peer-timeout-ms = 60000", Case::new(bin).set(TIMING, "peer-timeout-ms", "60000")),
            ("startup-timeout-ms = 1", Case::new(bin).set(TIMING, "startup-timeout-ms", "1")),
            ("startup-timeout-ms = 600000", Case::new(bin).set(TIMING, "startup-timeout-ms", "600000")),
            ("overrun = skip", with_overrun(bin, "\"skip\"")),
            ("wake = sleep-then-spin", Case::new(bin).set(TIMING, "wake", "\"sleep-then-spin\"")),
        ];
        for (what, case) in rows {
            let cfg = case.accepted();
            assert!(cfg.timing().peer_timeout_ms >= 2, "{bin}: {what}");
        }
    }
}

// ---- [run] (absent from both examples: appended) ---------------------------------

#[test]
fn run_ticks_zero_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).append("[run]\nticks = 0").rejects("run.ticks = 0 is out of range: run.ticks >= 1");
    }
}

#[test]
fn run_ticks_negative_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).append("[run]\nticks = -5").malformed(&["ticks = -5", "invalid value: integer `-5`, expected u64"]);
    }
}

#[test]
fn run_unknown_key_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).append("[run]\nstates = 5").malformed(&["states = 5", "unknown field `states`, expected `ticks`"]);
    }
}

#[test]
fn run_ticks_one_is_accepted() {
    for bin in Binary::ALL {
        assert_eq!(Case::new(bin).append("[run]\nticks = 1").accepted().run().ticks, Some(1), "{bin}");
    }
}

// ---- [realtime] -------------------------------------------------------------------

const RT: &str = "[realtime]";

#[test]
fn realtime_priority_zero_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(RT, "priority", "0").rejects("realtime.priority = 0 is out of range: 1 <= priority <= 99");
    }
}

#[test]
fn realtime_priority_100_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(RT, "priority", "100").rejects("realtime.priority = 100 is out of range: 1 <= priority <= 99");
    }
}

#[test]
fn realtime_cpu_4096_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(RT, "cpu", "4096").rejects("realtime.cpu = 4096 is out of range: 0 <= cpu < the number of CPUs");
    }
}

#[test]
fn realtime_cpu_equal_to_the_cpu_count_is_refused() {
    let n = cpu_count();
    for bin in Binary::ALL {
        Case::new(bin).set(RT, "cpu", &n.to_string()).rejects(&format!("realtime.cpu = {n} is out of range: 0 <= cpu < the number of CPUs"));
    }
}

#[test]
fn realtime_prefault_stack_above_8192_kib_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .set(RT, "prefault-stack-kib", "8193")
            .rejects("realtime.prefault-stack-kib = 8193 is out of range: 0 <= prefault-stack-kib <= 8192");
    }
}

#[test]
fn realtime_unknown_policy_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(RT, "policy", "\"rr\"").malformed(&["policy = \"rr\"", "unknown variant `rr`, expected `fifo` or `other`"]);
    }
}

#[test]
fn realtime_lock_memory_of_wrong_type_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin)
            .set(RT, "lock-memory", "\"yes\"")
            .malformed(&["lock-memory = \"yes\"", "invalid type: string \"yes\", expected a boolean"]);
    }
}

#[test]
fn realtime_priority_of_wrong_type_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(RT, "priority", "\"high\"").malformed(&["priority = \"high\"", "invalid type: string \"high\", expected u32"]);
    }
}

#[test]
fn realtime_cpu_of_wrong_type_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).set(RT, "cpu", "-1").malformed(&["cpu = -1", "invalid value: integer `-1`, expected u32"]);
    }
}

#[test]
fn realtime_unknown_key_is_refused() {
    for bin in Binary::ALL {
        Case::new(bin).after(RT, "nice = 5").malformed(&[
            "nice = 5",
            "unknown field `nice`, expected one of `policy`, `priority`, `lock-memory`, `cpu`, `prefault-stack-kib`",
        ]);
    }
}

#[test]
fn realtime_values_just_inside_their_bounds_are_accepted() {
    for bin in Binary::ALL {
        assert_eq!(Case::new(bin).set(RT, "priority", "1").accepted().realtime().priority, 1, "{bin}");
        assert_eq!(Case::new(bin).set(RT, "priority", "99").accepted().realtime().priority, 99, "{bin}");
        // The priority is ignored, hence not checked, under `other`.
        let cfg = Case::new(bin).set(RT, "policy", "\"other\"").set(RT, "priority", "0").accepted();
        assert_eq!(cfg.realtime().priority, 0, "{bin}");
        let last = cpu_count() as u32 - 1;
        assert_eq!(Case::new(bin).set(RT, "cpu", &last.to_string()).accepted().realtime().cpu, Some(last), "{bin}");
        assert_eq!(Case::new(bin).set(RT, "prefault-stack-kib", "8192").accepted().realtime().prefault_stack_kib, 8192, "{bin}");
    }
}

// ---- inputs that could hang or mislead (issue 12) ---------------------------------------------

/// Runs `bin` with `args`; returns (exit code, stderr).
fn run_bin(bin: Binary, args: &[&std::ffi::OsStr]) -> (Option<i32>, String) {
    let out = std::process::Command::new(bin.path()).args(args).env_remove("RUST_LOG").output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{bin}: {stderr}");
    (out.status.code(), stderr)
}

#[test]
fn a_config_that_is_not_a_regular_file_is_refused_by_name_without_blocking() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("config.fifo");
    assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success(), "mkfifo runs");
    for bin in Binary::ALL {
        let kind = bin.config_kind();
        for (path, what) in [(std::path::Path::new("/dev/zero"), "a character device"), (fifo.as_path(), "a FIFO"), (dir.path(), "a directory")] {
            let (code, stderr) = run_bin(bin, &["--config".as_ref(), path.as_os_str()]);
            assert_eq!(code, Some(1), "{bin} {}: {stderr}", path.display());
            let want = format!("{bin}: error: {kind} {} is not a regular file ({what}): a config must be a regular file", path.display());
            assert!(stderr.contains(&want), "{bin}: expected {want:?} in:\n{stderr}");
        }
    }
}

#[test]
fn a_config_above_one_mebibyte_is_refused_naming_the_size() {
    let dir = tempfile::tempdir().unwrap();
    let big = dir.path().join("big.toml");
    std::fs::write(&big, format!("# {}\n", "x".repeat(1 << 20))).unwrap();
    for bin in Binary::ALL {
        let (code, stderr) = run_bin(bin, &["--config".as_ref(), big.as_os_str()]);
        assert_eq!(code, Some(1), "{bin}: {stderr}");
        let want = format!(
            "{bin}: error: {} {} is 1048579 bytes long: a config file must be at most 1048576 bytes",
            bin.config_kind(),
            big.display()
        );
        assert!(stderr.contains(&want), "{bin}: expected {want:?} in:\n{stderr}");
    }
}

#[test]
fn a_usage_error_exits_64_not_the_fault_status() {
    for bin in Binary::ALL {
        let (code, stderr) = run_bin(bin, &["--no-such-flag".as_ref()]);
        assert_eq!(code, Some(64), "{bin}: {stderr}");
        assert!(stderr.contains("unexpected argument '--no-such-flag'"), "{bin}: {stderr}");
        let (code, _) = run_bin(bin, &["--help".as_ref()]);
        assert_eq!(code, Some(0), "{bin} --help");
    }
}

#[test]
fn test_hooks_need_the_explicit_flag() {
    let case = Case::new(Binary::Daemon).append("[test-hooks]\nlate-tick = 5\nlate-by-us = 1000\n");
    let path = case.write();
    let (code, stderr) = run_bin(Binary::Daemon, &["--config".as_ref(), path.as_os_str()]);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains(
            "rtarm-daemon: error: the config sets [test-hooks] (tick Some(5) made 1000 us late): a test aid; pass --allow-test-hooks to run it"
        ),
        "{stderr}"
    );
}
