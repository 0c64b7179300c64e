//! The example configs in deploy/config/ parse, and describe the paper scenario
//! (the same controller and plant as deploy/scenarios/paper-ks2.toml). They are
//! the installed configs (deploy/install.sh puts them in /etc/rtarm/), so they
//! name the installed paths; here those are replaced by the repository's
//! iceoryx2 config and a temporary state directory before validation.

use rtarm_daemon::runtime::DaemonConfig;
use rtarm_ipc::Pacing;
use rtarm_plant_sim::config::PlantSimConfig;
use rtarm_system_tests::paper_scenario;
use std::path::Path;

const DAEMON: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/config/daemon.toml");
const PLANT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/config/plant-sim.toml");
const ICEORYX2: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/iceoryx2/iceoryx2.toml");
const DEPLOYED_ICEORYX2: &str = "iceoryx2-config = \"/etc/rtarm/iceoryx2.toml\"\n";
const DEPLOYED_CHECKPOINT: &str = "path = \"/var/lib/rtarm/estimate.ckpt\"\n";

/// `text` with its one occurrence of `from` replaced (the test fails if `from` is not there once).
fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "expected one {from:?} in:\n{text}");
    text.replacen(from, to, 1)
}

fn local_iceoryx2() -> String {
    format!("iceoryx2-config = \"{ICEORYX2}\"\n")
}

fn daemon_config(state_dir: &Path) -> DaemonConfig {
    let text = std::fs::read_to_string(DAEMON).unwrap();
    let text = replace_once(&text, DEPLOYED_ICEORYX2, &local_iceoryx2());
    let text = replace_once(&text, DEPLOYED_CHECKPOINT, &format!("path = \"{}/estimate.ckpt\"\n", state_dir.display()));
    DaemonConfig::parse(&text, DAEMON).unwrap()
}

fn plant_config() -> PlantSimConfig {
    let text = std::fs::read_to_string(PLANT).unwrap();
    PlantSimConfig::parse(&replace_once(&text, DEPLOYED_ICEORYX2, &local_iceoryx2()), PLANT).unwrap()
}

#[test]
fn example_configs_name_the_installed_paths() {
    // One [ipc] domain from the installed iceoryx2 config, for both, and the
    // checkpoint in the daemon unit's StateDirectory=rtarm.
    let state = tempfile::tempdir().unwrap();
    let d = daemon_config(state.path());
    let p = plant_config();
    assert_eq!(d.ipc, p.ipc);
    assert_eq!((d.ipc.iceoryx2_root.as_ref(), d.ipc.iceoryx2_prefix.as_ref()), (None, None), "root and prefix come from the file");
    assert_eq!(d.checkpoint.expect("the deployed daemon checkpoints").path, state.path().join("estimate.ckpt"));
    let effective = rtarm_ipc::ports::iceoryx2_config(&d.ipc).unwrap();
    assert_eq!(format!("{}", effective.global.root_path()), "/run/rtarm/iceoryx2/");
    assert_eq!(format!("{}", effective.global.prefix), "rtarm_");
}

#[test]
fn example_daemon_config_is_the_paper_controller_in_timer_pacing() {
    let state = tempfile::tempdir().unwrap();
    let cfg = daemon_config(state.path());
    let s = paper_scenario(None);
    assert_eq!(cfg.controller, s.controller);
    assert_eq!(cfg.timing.pacing, Pacing::Timer);
    assert_eq!(cfg.run.ticks, None);
    assert_eq!(cfg.ipc.instance, "rtarm");
    assert_eq!(cfg.realtime, rtarm_ipc::RealtimeConfig::fifo(80, Some(1)));
    assert_eq!(cfg.safety.torque_max_nm, Some([50.0; 3]));
    let guard = cfg.safety.joint_guard.expect("the example guards the joints");
    // The hard guard lies outside the sub-task's limits (it is the last line, not the first).
    for i in 0..3 {
        assert!(guard.min_rad[i] < cfg.controller.limits.min_rad[i] && guard.max_rad[i] > cfg.controller.limits.max_rad[i]);
    }
}

#[test]
fn example_plant_config_is_the_paper_plant_at_the_controllers_rate() {
    let cfg = plant_config();
    let s = paper_scenario(None);
    assert_eq!(cfg.plant, s.plant);
    assert_eq!(cfg.initial, s.initial);
    assert_eq!(cfg.rate_hz, s.controller.rate_hz);
    assert_eq!(cfg.timing.pacing, Pacing::Timer);
    assert_eq!(cfg.realtime, rtarm_ipc::RealtimeConfig::fifo(80, Some(0)));
}
