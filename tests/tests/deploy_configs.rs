//! The example configs in deploy/config/ parse, and describe the paper scenario
//! (the same controller and plant as deploy/scenarios/paper-ks2.toml).

use rtarm_daemon::runtime::DaemonConfig;
use rtarm_ipc::Pacing;
use rtarm_plant_sim::config::PlantSimConfig;
use rtarm_system_tests::paper_scenario;
use std::path::Path;

#[test]
fn example_daemon_config_is_the_paper_controller_in_timer_pacing() {
    let cfg = DaemonConfig::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/config/daemon.toml"))).unwrap();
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
    let cfg = PlantSimConfig::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/config/plant-sim.toml"))).unwrap();
    let s = paper_scenario(None);
    assert_eq!(cfg.plant, s.plant);
    assert_eq!(cfg.initial, s.initial);
    assert_eq!(cfg.rate_hz, s.controller.rate_hz);
    assert_eq!(cfg.timing.pacing, Pacing::Timer);
    assert_eq!(cfg.realtime, rtarm_ipc::RealtimeConfig::fifo(80, Some(0)));
}
