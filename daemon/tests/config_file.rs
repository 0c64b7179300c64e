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
