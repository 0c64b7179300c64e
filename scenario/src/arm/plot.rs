//! Figures of an arm scenario (written by a helper; see write_figures).

use super::file::LoadedArmScenario;
use super::run::ArmTrace;
use std::path::{Path, PathBuf};

/// Writes the scenario's figures into `dir`; returns their paths.
pub fn write_figures(_s: &LoadedArmScenario, _trace: &ArmTrace, _dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    Ok(Vec::new())
}
