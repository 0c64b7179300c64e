//! Malformed arm scenario files are refused with an error naming the field, the
//! value and the bound (scenario/src/arm/file.rs, control/src/arm/config.rs).

use rtarm_scenario::arm::ArmScenario;
use std::path::{Path, PathBuf};

fn shipped() -> String {
    std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/panda-payload.toml")).unwrap()
}

/// Loads `text` as a scenario file beside a copy of the shipped robots.
fn load(text: &str) -> Result<(), String> {
    let dir = tempfile::tempdir().unwrap();
    let robots = dir.path().join("robots");
    std::fs::create_dir(&robots).unwrap();
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/robots/panda.urdf");
    std::fs::copy(src, robots.join("panda.urdf")).unwrap();
    let scen = dir.path().join("scenarios");
    std::fs::create_dir(&scen).unwrap();
    let path = scen.join("s.toml");
    std::fs::write(&path, text).unwrap();
    ArmScenario::load(Path::new(&path)).map(|_| ()).map_err(|e| {
        let mut s = e.to_string();
        let mut src = std::error::Error::source(&e);
        while let Some(c) = src {
            s.push_str(": ");
            s.push_str(&c.to_string());
            src = c.source();
        }
        s
    })
}

fn refused(from: &str, to: &str, needles: &[&str]) {
    let text = shipped();
    assert!(text.contains(from), "the shipped scenario has {from:?}");
    let err = load(&text.replacen(from, to, 1)).expect_err(&format!("{to:?} must be refused"));
    for n in needles {
        assert!(err.contains(n), "error for {to:?} does not name {n:?}: {err}");
    }
}

#[test]
fn the_shipped_scenario_loads() {
    load(&shipped()).unwrap();
}

#[test]
fn bad_fields_are_named() {
    refused("mass-kg = 1.5", "mass-kg = -1.5", &["payload.mass-kg", "-1.5", "[0, 100] kg"]);
    refused("offset-m = [0.0, 0.0, 0.10]", "offset-m = [0.0, 0.0, 5.0]", &["payload.offset-m", "2 m"]);
    refused("q-rad = [0.0,", "q-rad = [0.0, 0.0,", &["initial.q-rad (entries)", "one entry per moving joint"]);
    refused("q-rad = [0.0,", "q-rad = [3.5,", &["initial.q-rad[]", "3.5", "URDF limits"]);
    refused("substeps = 4", "substeps = 0", &["plant.substeps", "[1, 10000]"]);
    refused("rate-hz = 1000.0", "rate-hz = 1.0", &["rate-hz", "[10, 100000] Hz"]);
    refused("alpha = 20.0", "alpha = -1.0", &["gains.alpha", "-1"]);
    refused("amplitude-m = [0.10, 0.20, 0.08]", "amplitude-m = [0.10, 0.20]", &["trajectory.amplitude-m", "one entry per task coordinate"]);
    refused("second-moment-floor-kgm2 = 1e-7", "second-moment-floor-kgm2 = 0.0", &["estimator.second-moment-floor-kgm2", "(0, 1] kg m^2"]);
    refused("link = 7", "link = 9", &["estimator.links[].link", "1..=n"]);
    refused("effort-fraction = 1.0", "effort-fraction = 1.5", &["safety.effort-fraction", "(0, 1]"]);
    refused("mass-kg = 0.02", "mass-kg = 0.0", &["estimator.uncertainty.mass-kg", "(0, 1e4]"]);
    refused("kind = \"position-3d\"", "kind = \"position-6d\"", &["unknown variant", "position-6d"]);
    refused("tip-link = \"panda_hand\"", "tip-link = \"panda_nowhere\"", &["panda.urdf", "panda_nowhere"]);
    refused("urdf = \"../robots/panda.urdf\"", "urdf = \"../robots/none.urdf\"", &["none.urdf"]);
    refused("duration-s = 30.0", "duration-s = 30.0\nspeed = 3", &["unknown field", "speed"]);
}

#[test]
fn a_urdf_without_effort_limits_needs_torque_limits() {
    let text = std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper-ks2-urdf.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let robots = dir.path().join("robots");
    std::fs::create_dir(&robots).unwrap();
    std::fs::copy(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/robots/planar3.urdf"), robots.join("planar3.urdf")).unwrap();
    let scen = dir.path().join("scenarios");
    std::fs::create_dir(&scen).unwrap();
    let path = scen.join("s.toml");
    std::fs::write(&path, text.replace("torque-max-nm = [50.0, 50.0, 50.0]", "effort-fraction = 1.0")).unwrap();
    let err = ArmScenario::load(&path).unwrap_err().to_string();
    assert!(err.contains("<limit effort>") && err.contains("safety.torque-max-nm"), "{err}");
    std::fs::write(&path, text.replace("[50.0, 50.0, 50.0]", "[50.0, 50.0]")).unwrap();
    let err = ArmScenario::load(&path).unwrap_err().to_string();
    assert!(err.contains("safety.torque-max-nm (entries)"), "{err}");
}
