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
// One test per rule of the daemon's own parts, on deploy/config/daemon.toml,
// with the harness shared with the plant (rtarm_system_tests::config_case): each
// test derives an invalid file from the example config by one textual edit,
// runs the real binary on it and checks: exit status 1, the message naming the
// field (its full dotted path), the value and the bound, no panic, nothing left
// in /dev/shm. Values just inside a bound are checked with `DaemonConfig::parse`
// (a valid file would start the daemon). The shared sections ([ipc], [timing],
// [run], [realtime]) and the validity of the base file are tested for both
// binaries in tests/tests/config_file.rs.
// ---------------------------------------------------------------------------

use rtarm_daemon::runtime::DaemonConfig;
use rtarm_system_tests::config_case::{Binary, Case};

/// The example daemon config, made private (see `Case::new`).
fn case() -> Case {
    Case::new(Binary::Daemon)
}

// ---- file level -------------------------------------------------------------
// These stay per binary: the top-level keys (and so the expected lists) differ
// between the two files; the shared sections are tests/tests/config_file.rs.

#[test]
fn unknown_top_level_key_is_refused() {
    case().replace("\n[ipc]\n", "\nbogus = 1\n[ipc]\n").malformed(&[
        "bogus = 1",
        "unknown field `bogus`, expected one of `ipc`, `timing`, `run`, `realtime`, `safety`, `checkpoint`, `live-params`, `on-plant-shutdown`, `test-hooks`, `controller`",
    ]);
}

#[test]
fn unknown_section_is_refused() {
    case().append("[bogus]\nx = 1").malformed(&["[bogus]", "unknown field `bogus`, expected one of `ipc`"]);
}

#[test]
fn missing_timing_section_is_refused() {
    case()
        .drop_section("[timing]")
        .malformed(&["missing field `timing`"]);
}

#[test]
fn missing_controller_section_is_refused() {
    let c = case();
    let at = c.text.find("[controller]").unwrap();
    let text = c.text[..at].to_string();
    c.with_text(text).malformed(&["missing field `controller`"]);
}

// ---- [safety] (the example sets every key) ---------------------------------------------

const SAFETY: &str = "[safety]";
const GUARD: &str = "[safety.joint-guard]";

#[test]
fn safety_torque_max_zero_is_refused() {
    case()
        .set(SAFETY, "torque-max-nm", "[0.0, 50.0, 50.0]")
        .rejects("safety.torque-max-nm[0] = 0 is out of range: must lie in (0, 1e4] N m");
}

#[test]
fn safety_torque_max_above_1e4_is_refused() {
    case()
        .set(SAFETY, "torque-max-nm", "[50.0, 50.0, 10001.0]")
        .rejects("safety.torque-max-nm[2] = 10001 is out of range: must lie in (0, 1e4] N m");
}

#[test]
fn safety_torque_max_nan_is_refused() {
    case()
        .set(SAFETY, "torque-max-nm", "[50.0, nan, 50.0]")
        .rejects("safety.torque-max-nm[1] = NaN is out of range: must lie in (0, 1e4] N m");
}

#[test]
fn safety_torque_rate_zero_is_refused() {
    case()
        .set(SAFETY, "torque-rate-max-nm-s", "[0.0, 1000.0, 1000.0]")
        .rejects("safety.torque-rate-max-nm-s[0] = 0 is out of range: must lie in (0, 1e7] N m/s");
}

#[test]
fn safety_torque_rate_above_1e7_is_refused() {
    case()
        .set(SAFETY, "torque-rate-max-nm-s", "[1000.0, 2e7, 1000.0]")
        .rejects("safety.torque-rate-max-nm-s[1] = 20000000 is out of range: must lie in (0, 1e7] N m/s");
}

#[test]
fn safety_torque_max_of_wrong_length_is_refused() {
    case()
        .set(SAFETY, "torque-max-nm", "[50.0, 50.0]")
        .malformed(&["torque-max-nm = [50.0, 50.0]", "invalid length 2, expected an array of length 3"]);
}

#[test]
fn safety_joint_guard_min_beyond_100_rad_is_refused() {
    case()
        .set(GUARD, "min-rad", "[0.0, -101.0, 0.0]")
        .rejects("safety.joint-guard.min-rad[1] = -101 is out of range: |value| must be <= 100 rad");
}

#[test]
fn safety_joint_guard_max_beyond_100_rad_is_refused() {
    case()
        .set(GUARD, "max-rad", "[3.0, 3.0, 101.0]")
        .rejects("safety.joint-guard.max-rad[2] = 101 is out of range: |value| must be <= 100 rad");
}

#[test]
fn safety_joint_guard_min_not_below_max_is_refused() {
    case()
        .set(GUARD, "min-rad", "[1.0, 0.0, 0.0]")
        .set(GUARD, "max-rad", "[1.0, 3.0, 6.5]")
        .rejects("safety.joint-guard.min-rad[0] = 1 is out of range: must be < safety.joint-guard.max-rad[0] = 1");
}

#[test]
fn safety_joint_guard_negative_velocity_margin_is_refused() {
    case()
        .set(GUARD, "velocity-margin-s", "-0.1")
        .rejects("safety.joint-guard.velocity-margin-s = -0.1 is out of range: must lie in [0, 1] s");
}

#[test]
fn safety_joint_guard_velocity_margin_above_1_s_is_refused() {
    case()
        .set(GUARD, "velocity-margin-s", "1.5")
        .rejects("safety.joint-guard.velocity-margin-s = 1.5 is out of range: must lie in [0, 1] s");
}

#[test]
fn safety_joint_guard_missing_max_is_refused() {
    case().unset(GUARD, "max-rad").malformed(&["[safety.joint-guard]", "missing field `max-rad`"]);
}

#[test]
fn safety_unknown_key_is_refused() {
    case().after(SAFETY, "torque-min-nm = 1.0").malformed(&[
        "torque-min-nm = 1.0",
        "unknown field `torque-min-nm`, expected one of `torque-max-nm`, `torque-rate-max-nm-s`, `joint-guard`",
    ]);
}

#[test]
fn safety_joint_guard_unknown_key_is_refused() {
    case()
        .after(GUARD, "bogus = 1")
        .malformed(&["bogus = 1", "unknown field `bogus`, expected one of `min-rad`, `max-rad`, `velocity-margin-s`"]);
}

#[test]
fn safety_values_just_inside_their_bounds_are_accepted() {
    let cfg = case()
        .set(SAFETY, "torque-max-nm", "[1e4, 1e-9, 1.0]")
        .set(SAFETY, "torque-rate-max-nm-s", "[1e7, 1e-9, 1.0]")
        .accepted_daemon();
    assert_eq!(cfg.safety.torque_max_nm, Some([1e4, 1e-9, 1.0]));
    assert_eq!(cfg.safety.torque_rate_max_nm_s, Some([1e7, 1e-9, 1.0]));
    let cfg = case()
        .set(GUARD, "min-rad", "[-100.0, 0.0, 0.0]")
        .set(GUARD, "max-rad", "[100.0, 1e-9, 6.5]")
        .set(GUARD, "velocity-margin-s", "1.0")
        .accepted_daemon();
    assert_eq!(cfg.safety.joint_guard.unwrap().velocity_margin_s, 1.0);
    let cfg = case().set(GUARD, "velocity-margin-s", "0.0").accepted_daemon();
    assert_eq!(cfg.safety.joint_guard.unwrap().velocity_margin_s, 0.0);
    // Every key is optional: no [safety] at all is no limit.
    let cfg = case().drop_section(GUARD).drop_section(SAFETY).accepted_daemon();
    assert!(cfg.safety.is_unlimited());
}

// ---- [checkpoint] -------------------------------------------------------------------------

fn checkpoint(path: &str, interval: &str) -> String {
    format!("[checkpoint]\npath = \"{path}\"\ninterval-s = {interval}")
}

#[test]
fn checkpoint_interval_below_0_1_s_is_refused() {
    let c = case();
    let p = c.dir().join("ckpt.bin").display().to_string();
    c.append(&checkpoint(&p, "0.05")).rejects("checkpoint.interval-s = 0.05 is out of range: must lie in [0.1, 86400] s");
}

#[test]
fn checkpoint_interval_above_a_day_is_refused() {
    let c = case();
    let p = c.dir().join("ckpt.bin").display().to_string();
    c.append(&checkpoint(&p, "86401.0")).rejects("checkpoint.interval-s = 86401 is out of range: must lie in [0.1, 86400] s");
}

#[test]
fn checkpoint_interval_nan_is_refused() {
    let c = case();
    let p = c.dir().join("ckpt.bin").display().to_string();
    c.append(&checkpoint(&p, "nan")).rejects("checkpoint.interval-s = NaN is out of range: must lie in [0.1, 86400] s");
}

#[test]
fn checkpoint_path_empty_is_refused() {
    case().append(&checkpoint("", "60.0")).rejects("checkpoint.path = \"\" is invalid: must not be empty");
}

#[test]
fn checkpoint_path_without_a_file_name_is_refused() {
    let c = case();
    let p = format!("{}/..", c.dir().display());
    c.append(&checkpoint(&p, "60.0")).rejects(&format!("checkpoint.path = \"{p}\" is invalid: must end in a file name"));
}

#[test]
fn checkpoint_path_that_is_a_directory_is_refused() {
    let c = case();
    let p = c.dir().join("iox2").display().to_string();
    c.append(&checkpoint(&p, "60.0")).rejects(&format!("checkpoint.path = \"{p}\" is invalid: is a directory, must be a file"));
}

#[test]
fn checkpoint_path_in_a_missing_directory_is_refused() {
    let c = case();
    let parent = c.dir().join("missing").display().to_string();
    let p = format!("{parent}/ckpt.bin");
    c.append(&checkpoint(&p, "60.0"))
        .rejects(&format!("checkpoint.path = \"{p}\" is invalid: parent directory \"{parent}\" does not exist"));
}

#[test]
fn checkpoint_missing_path_is_refused() {
    case().append("[checkpoint]\ninterval-s = 60.0").malformed(&["missing field `path`"]);
}

#[test]
fn checkpoint_unknown_key_is_refused() {
    let c = case();
    let p = c.dir().join("ckpt.bin").display().to_string();
    c.append(&format!("{}\nkeep = 3", checkpoint(&p, "60.0")))
        .malformed(&["keep = 3", "unknown field `keep`, expected `path` or `interval-s`"]);
}

#[test]
fn checkpoint_values_just_inside_their_bounds_are_accepted() {
    for interval in ["0.1", "86400.0"] {
        let c = case();
        let p = c.dir().join("ckpt.bin").display().to_string();
        let cfg = c.append(&checkpoint(&p, interval)).accepted_daemon();
        assert_eq!(cfg.checkpoint.unwrap().interval_s, interval.parse::<f64>().unwrap());
    }
}

// ---- [test-hooks] -------------------------------------------------------------------------

#[test]
fn test_hooks_late_by_above_10_s_is_refused() {
    case()
        .append("[test-hooks]\nlate-tick = 5\nlate-by-us = 10000001")
        .rejects("test-hooks.late-by-us = 10000001 is out of range: late-by-us <= 10000000");
}

#[test]
fn test_hooks_unknown_key_is_refused() {
    case()
        .append("[test-hooks]\nlate-tick = 5\nearly-by-us = 1")
        .malformed(&["early-by-us = 1", "unknown field `early-by-us`, expected `late-tick` or `late-by-us`"]);
}

#[test]
fn test_hooks_late_by_10_s_is_accepted() {
    let cfg = case().append("[test-hooks]\nlate-tick = 5\nlate-by-us = 10000000").accepted_daemon();
    assert_eq!(cfg.test_hooks.late_by_us, 10_000_000);
}

// ---- [controller] ---------------------------------------------------------------------------
// BUG (every validation row below is ignored for it): the daemon prints
// "controller.controller.<field>": DaemonConfigError::Controller adds
// "controller." and so does ConfigError.

#[test]
fn controller_rate_below_10_hz_is_refused() {
    case().set("[controller]", "rate-hz", "9.99").rejects("controller.rate-hz = 9.99 is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn controller_rate_above_100_khz_is_refused() {
    case().set("[controller]", "rate-hz", "100001.0").rejects("controller.rate-hz = 100001 is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn controller_rate_nan_is_refused() {
    case().set("[controller]", "rate-hz", "nan").rejects("controller.rate-hz = NaN is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn controller_rate_of_wrong_type_is_refused() {
    case().set("[controller]", "rate-hz", "\"fast\"").malformed(&["rate-hz = \"fast\"", "invalid type: string \"fast\", expected f64"]);
}

#[test]
fn controller_link_length_at_1_mm_is_refused() {
    case()
        .replace("link-lengths-m = [0.4, 0.36, 0.32]", "link-lengths-m = [0.001, 0.36, 0.32]")
        .rejects("controller.geometry.link-lengths-m[0] = 0.001 is out of range: must lie in (0.001, 100) m");
}

#[test]
fn controller_link_length_of_100_m_is_refused() {
    case()
        .replace("link-lengths-m = [0.4, 0.36, 0.32]", "link-lengths-m = [0.4, 0.36, 100.0]")
        .rejects("controller.geometry.link-lengths-m[2] = 100 is out of range: must lie in (0.001, 100) m");
}

#[test]
fn controller_link_lengths_of_wrong_length_are_refused() {
    case()
        .replace("link-lengths-m = [0.4, 0.36, 0.32]", "link-lengths-m = [0.4, 0.36]")
        .malformed(&["link-lengths-m = [0.4, 0.36]", "invalid length 2, expected an array of length 3"]);
}

#[test]
fn controller_link_lengths_with_an_extra_element_are_refused() {
    case()
        .replace("link-lengths-m = [0.4, 0.36, 0.32]", "link-lengths-m = [0.4, 0.36, 0.32, 7.0]")
        .malformed(&["link-lengths-m = [0.4, 0.36, 0.32, 7.0]", "invalid length 4", "expected an array of length 3"]);
}

#[test]
fn controller_limits_min_zero_is_refused() {
    case()
        .set("[controller.limits]", "min-rad", "[0.0, 0.5, 0.1]")
        .rejects("controller.limits.min-rad[0] = 0 is out of range: must be > 0 (Eq. 66 divides by theta_min)");
}

#[test]
fn controller_limits_max_not_above_min_is_refused() {
    case()
        .set("[controller.limits]", "max-rad", "[2.0, 0.5, 6.0]")
        .rejects("controller.limits.max-rad[1] = 0.5 is out of range: must exceed the joint's min-rad");
}

#[test]
fn controller_limits_max_of_100_rad_is_refused() {
    case()
        .set("[controller.limits]", "max-rad", "[2.0, 2.0, 100.0]")
        .rejects("controller.limits.max-rad[2] = 100 is out of range: must be below 100 rad");
}

#[test]
fn controller_gain_alpha_zero_is_refused() {
    case().set("[controller.gains]", "alpha", "0.0").rejects("controller.gains.alpha = 0 is out of range: must lie in (0, 1e4] 1/s");
}

#[test]
fn controller_gain_sigma1_negative_is_refused() {
    case().set("[controller.gains]", "sigma1", "-1.0").rejects("controller.gains.sigma1 = -1 is out of range: must lie in (0, 1e4] 1/s");
}

#[test]
fn controller_gain_sigma2_above_1e4_is_refused() {
    case().set("[controller.gains]", "sigma2", "10001.0").rejects("controller.gains.sigma2 = 10001 is out of range: must lie in (0, 1e4] 1/s");
}

#[test]
fn controller_gain_k_n_zero_is_refused() {
    case().set("[controller.gains]", "k-n", "0.0").rejects("controller.gains.k-n = 0 is out of range: must lie in (0, 1e4] 1/s");
}

#[test]
fn controller_gain_k_y_above_1e3_is_refused() {
    case().set("[controller.gains]", "k-y", "1001.0").rejects("controller.gains.k-y = 1001 is out of range: must lie in (0, 1e3]");
}

#[test]
fn controller_gain_k_y_zero_is_refused() {
    case().set("[controller.gains]", "k-y", "0.0").rejects("controller.gains.k-y = 0 is out of range: must lie in (0, 1e3]");
}

#[test]
fn controller_gain_k_s_negative_is_refused() {
    case().set("[controller.gains]", "k-s", "-0.5").rejects("controller.gains.k-s = -0.5 is out of range: must lie in [0, 1e4]");
}

#[test]
fn controller_gain_k_s_above_1e4_is_refused() {
    case().set("[controller.gains]", "k-s", "10001.0").rejects("controller.gains.k-s = 10001 is out of range: must lie in [0, 1e4]");
}

#[test]
fn controller_gains_missing_k_s_is_refused() {
    case().unset("[controller.gains]", "k-s").malformed(&["[controller.gains]", "missing field `k-s`"]);
}

#[test]
fn controller_inertia_floor_zero_is_refused() {
    case()
        .set("[controller.estimator]", "inertia-floor-kgm2", "0.0")
        .rejects("controller.estimator.inertia-floor-kgm2 = 0 is out of range: must lie in (0, 1] kg m^2");
}

#[test]
fn controller_inertia_floor_above_1_is_refused() {
    case()
        .set("[controller.estimator]", "inertia-floor-kgm2", "1.5")
        .rejects("controller.estimator.inertia-floor-kgm2 = 1.5 is out of range: must lie in (0, 1] kg m^2");
}

#[test]
fn controller_mass_floor_zero_is_refused() {
    case()
        .set("[controller.estimator]", "mass-floor-kg", "0.0")
        .rejects("controller.estimator.mass-floor-kg = 0 is out of range: must lie in (0, 100] kg");
}

#[test]
fn controller_mass_floor_above_100_kg_is_refused() {
    case()
        .set("[controller.estimator]", "mass-floor-kg", "101.0")
        .rejects("controller.estimator.mass-floor-kg = 101 is out of range: must lie in (0, 100] kg");
}

#[test]
fn controller_initial_link_data_above_1e4_is_refused() {
    case()
        .set("[controller.estimator]", "initial-link-data", "[10001.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]")
        .rejects("controller.estimator.initial-link-data[0] = 10001 is out of range: |value| must be <= 1e4 (SI)");
}

#[test]
fn controller_initial_link_data_below_minus_1e4_is_refused() {
    case()
        .set("[controller.estimator]", "initial-link-data", "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -10001.0]")
        .rejects("controller.estimator.initial-link-data[9] = -10001 is out of range: |value| must be <= 1e4 (SI)");
}

#[test]
fn controller_gamma0_diagonal_zero_is_refused() {
    case()
        .set("[controller.estimator.gamma0]", "diagonal", "[0.0, 90.0, 14.4, 2.304, 90.0, 14.4, 2.304, 1000.0, 1000.0, 1000.0]")
        .rejects("controller.estimator.gamma0.diagonal[0] = 0 is out of range: must lie in (0, 1e12] (positive definite Gamma(t0))");
}

#[test]
fn controller_gamma0_diagonal_above_1e12_is_refused() {
    case()
        .set("[controller.estimator.gamma0]", "diagonal", "[2.304, 90.0, 14.4, 2.304, 90.0, 14.4, 2.304, 1000.0, 1000.0, 1e13]")
        .rejects("controller.estimator.gamma0.diagonal[9] = 10000000000000 is out of range: must lie in (0, 1e12] (positive definite Gamma(t0))");
}

fn paper_phi_identity(extra: &str) -> Case {
    const G: &str = "[controller.estimator.gamma0]";
    let c = case().set(G, "kind", "\"paper-phi-identity\"").unset(G, "diagonal");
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
    case()
        .set("[controller.estimator.gamma0]", "kind", "\"identity\"")
        .malformed(&["kind = \"identity\"", "unknown variant `identity`, expected `paper-phi-identity` or `link-data-diagonal`"]);
}

#[test]
fn controller_gamma0_missing_diagonal_is_refused() {
    case().unset("[controller.estimator.gamma0]", "diagonal").malformed(&["[controller.estimator.gamma0]", "missing field `diagonal`"]);
}

#[test]
fn controller_gamma0_unknown_key_is_refused() {
    case()
        .after("[controller.estimator.gamma0]", "scale = 2.0")
        .malformed(&["[controller.estimator.gamma0]", "unknown field `scale`, expected `diagonal`"]);
}

#[test]
fn controller_trajectory_speed_above_10_m_s_is_refused() {
    case()
        .set("[controller.trajectory]", "speed-m-s", "[10.5, 0.05]")
        .rejects("controller.trajectory.speed-m-s[0] = 10.5 is out of range: |speed| must be <= 10 m/s");
}

#[test]
fn controller_trajectory_omega_zero_is_refused() {
    case()
        .set("[controller.trajectory]", "omega-rad-s", "[0.1, 0.0]")
        .rejects("controller.trajectory.omega-rad-s[1] = 0 is out of range: must lie in (0, 1e3] rad/s");
}

#[test]
fn controller_trajectory_omega_above_1e3_is_refused() {
    case()
        .set("[controller.trajectory]", "omega-rad-s", "[1001.0, 0.2]")
        .rejects("controller.trajectory.omega-rad-s[0] = 1001 is out of range: must lie in (0, 1e3] rad/s");
}

#[test]
fn controller_trajectory_start_beyond_100_m_is_refused() {
    case()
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
        case().after(section, line).malformed(&[&format!("| {key}"), want]);
    }
}

#[test]
fn controller_values_just_inside_their_bounds_are_accepted() {
    let rows: Vec<(&str, Case)> = vec![
        ("rate-hz = 10", case().set("[controller]", "rate-hz", "10.0")),
        (
            "rate-hz = 100000 (spin margin within its 10 us period)",
            case().set("[controller]", "rate-hz", "100000.0").set("[timing]", "spin-margin-us", "10"),
        ),
        (
            "link lengths just inside (0.001, 100)",
            case().replace("link-lengths-m = [0.4, 0.36, 0.32]", "link-lengths-m = [0.0011, 0.36, 99.9]"),
        ),
        (
            "limits: small min, max just below 100",
            case()
                .set("[controller.limits]", "min-rad", "[1e-9, 0.5, 0.1]")
                .set("[controller.limits]", "max-rad", "[2.0, 2.0, 99.9]"),
        ),
        (
            "gains at their upper bounds (live bounds left to their defaults around them)",
            case()
                .drop_section("[live-params]")
                .set("[controller.gains]", "alpha", "1e4")
                .set("[controller.gains]", "sigma1", "1e4")
                .set("[controller.gains]", "sigma2", "1e4")
                .set("[controller.gains]", "k-n", "1e4")
                .set("[controller.gains]", "k-y", "1e3")
                .set("[controller.gains]", "k-s", "1e4"),
        ),
        ("k-s = 0 switches the sub-task off", case().set("[controller.gains]", "k-s", "0.0")),
        (
            "floors at their upper bounds",
            case().set("[controller.estimator]", "inertia-floor-kgm2", "1.0").set("[controller.estimator]", "mass-floor-kg", "100.0"),
        ),
        (
            "initial link data at +-1e4",
            case().set("[controller.estimator]", "initial-link-data", "[1e4, -1e4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]"),
        ),
        (
            "gamma0 diagonal at 1e12",
            case().set("[controller.estimator.gamma0]", "diagonal", "[1e12, 1e12, 1e12, 1e12, 1e12, 1e12, 1e12, 1e12, 1e12, 1e-9]"),
        ),
        ("gamma0 paper-phi-identity with the default null-space information", paper_phi_identity("")),
        (
            "trajectory at its bounds",
            case()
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
    paper_phi_identity("null-space-information = 1e12").accepted_daemon();
}

// [live-params]: the bounds of live gain changes (rtarm_daemon::params).

#[test]
fn live_params_range_above_the_structural_bound_is_refused() {
    case()
        .set("[live-params]", "k-y", "[0.05, 2000.0]")
        .rejects("live-params.k-y = [0.05, 2000] is invalid: need 0 < min <= max <= 1e3");
}

#[test]
fn live_params_range_with_min_above_max_is_refused() {
    case()
        .set("[live-params]", "k-s", "[3.0, 1.0]")
        .rejects("live-params.k-s = [3, 1] is invalid: need 0 <= min <= max <= 1e4");
}

#[test]
fn live_params_range_excluding_the_configured_gain_is_refused() {
    case().set("[live-params]", "sigma1", "[5.0, 10.0]").rejects(
        "controller.gains.sigma1 = 4 lies outside live-params.sigma1 = [5, 10]: the configured gain must be inside its live bounds",
    );
}

#[test]
fn live_params_of_wrong_length_or_unknown_key_are_refused() {
    case().set("[live-params]", "k-s", "[0.0, 1.0, 2.0]").malformed(&["k-s"]);
    case().after("[live-params]", "alpha = [0.5, 2.0]").malformed(&["unknown field `alpha`"]);
}

#[test]
fn live_params_section_is_accepted_and_read() {
    let cfg = case().set("[live-params]", "enabled", "false").unset("[live-params]", "sigma1").accepted_daemon();
    assert_eq!(cfg.live_params.enabled, Some(false));
    assert_eq!(cfg.live_params.k_s, Some([0.0, 10.0]));
    assert_eq!(cfg.live_params.sigma1, None, "left out: the default range");
}

#[test]
fn on_plant_shutdown_of_unknown_value_is_refused() {
    case().replace("on-plant-shutdown = \"hold\"\n", "on-plant-shutdown = \"pause\"\n").malformed(&["unknown variant `pause`, expected `stop` or `hold`"]);
}
