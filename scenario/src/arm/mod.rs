//! Scenarios of any serial arm described by a URDF (issue 14, controller-notes
//! 10): the file format ([`ArmScenario`]), the in-process closed loop of the
//! general law ([`rtarm_control::arm::ArmController`]) with the general plant
//! ([`rtarm_plant_sim::chain_plant::ChainPlant`]), the summary and the figures.
//! The two-process run of these scenarios needs the n-joint wire contract
//! (the next issue); until then they run in one process.

pub mod file;
pub mod plot;
pub mod run;
pub mod summary;

pub use file::{ArmScenario, LoadedArmScenario};
pub use run::{run_arm, ArmSample, ArmTrace};
pub use summary::ArmSummary;

/// Whether a scenario file's TOML describes an arm of its own (`[robot]`
/// table) rather than the paper's planar arm.
pub fn is_arm_scenario(text: &str) -> bool {
    toml::from_str::<toml::Table>(text).map(|t| t.contains_key("robot")).unwrap_or(false)
}
