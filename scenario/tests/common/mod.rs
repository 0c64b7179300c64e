#![allow(dead_code)]
use rtarm_scenario::scenario::Scenario;
use std::path::PathBuf;

pub fn scenario_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join("deploy").join("scenarios").join(format!("{name}.toml"))
}

/// A checked-in scenario, optionally shortened and re-rated.
pub fn scenario(name: &str) -> Scenario {
    Scenario::load(&scenario_path(name)).expect("checked-in scenario loads")
}
