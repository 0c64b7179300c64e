//! `rtarm run --plant-cmd CMD`: the plant started per the driver launch
//! contract (`sh -c CMD`, plant config in RTARM_PLANT_CONFIG, own process
//! group, output in plant.log). With the built rtarm-plant-sim as the command,
//! the 45 s paper scenario in fast pacing is bit-identical to the in-process
//! reference, as with the built-in plant (tests/tests/lockstep.rs).

use rtarm_scenario::ipc_run::{locate_binaries, locate_binary};
use rtarm_scenario::runner;
use rtarm_scenario::telemetry_log::read_log;
use rtarm_plant_sim::config::PlantSimConfig;
use rtarm_system_tests::{assert_bit_identical, paper_scenario, Domain};
use std::process::Command;

#[test]
fn run_with_plant_sim_as_the_plant_cmd_is_bit_identical_to_in_process() {
    let d = Domain::new("plant_cmd");
    let s = paper_scenario(None);
    let inproc = runner::run(&s).unwrap();
    let rtarm = locate_binary("RTARM_BIN", "rtarm").expect("rtarm is built");
    let plant = locate_binaries().expect("binaries are built").1;
    // A compound command: the marker shows this command, not the built-in plant, ran.
    let cmd = format!("echo started-through-plant-cmd; exec {} --config \"$RTARM_PLANT_CONFIG\"", plant.display());
    let out_dir = d.work.path().join("out");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/scenarios/paper-ks2.toml");
    let out = Command::new(rtarm)
        .args(["run", "--pacing", "fast", "--scenario", scenario, "--instance", &d.instance, "--iceoryx2-prefix", &d.prefix])
        .arg("--iceoryx2-root")
        .arg(d.root.path())
        .arg("--out")
        .arg(&out_dir)
        .arg("--plant-cmd")
        .arg(&cmd)
        .output()
        .expect("rtarm runs");
    let dir = out_dir.join(&s.name);
    let plant_log = std::fs::read_to_string(dir.join("plant.log")).unwrap_or_default();
    assert!(
        out.status.success(),
        "rtarm run: {}\nstderr:\n{}\nplant.log:\n{plant_log}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(plant_log.contains("started-through-plant-cmd"), "plant.log:\n{plant_log}");
    // The plant config the driver got is a valid rtarm-plant-sim config of this run.
    let pc = PlantSimConfig::load(&dir.join("plant.toml")).unwrap();
    assert_eq!((pc.ipc.instance.as_str(), pc.run.ticks), (d.instance.as_str(), Some(s.ticks())));
    let log = read_log(&dir.join("telemetry.rtlog")).unwrap();
    assert!(log.is_intact());
    assert_bit_identical(&log.frames, &inproc);
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}
