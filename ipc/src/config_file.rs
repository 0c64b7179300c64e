//! Loading a TOML config file in two stages (read and parse, then validate),
//! the same for every participant: each error names the file, and the
//! validation error names the field, the value and the bound.

use serde::de::DeserializeOwned;
use std::path::Path;

/// Errors of a config file. `what` is the kind of file ("daemon config",
/// "plant config"); every message names it and the file's path.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError<E: std::error::Error + 'static> {
    #[error("cannot read {what} {path}: {source}")]
    Io { what: &'static str, path: String, source: std::io::Error },
    #[error("{what} {path} is malformed: {source}")]
    Parse { what: &'static str, path: String, source: toml::de::Error },
    #[error("{what} {path}: {source}")]
    Invalid { what: &'static str, path: String, source: E },
}

/// A config file: TOML into `Self` (serde), then [`ConfigFile::validate`].
pub trait ConfigFile: DeserializeOwned {
    /// The kind of file in messages: "daemon config".
    const WHAT: &'static str;
    /// Why a parsed file is invalid (names the field, the value and the bound).
    type Invalid: std::error::Error + 'static;

    fn validate(&self) -> Result<(), Self::Invalid>;

    /// Reads, parses and validates the file at `path`.
    fn load(path: &Path) -> Result<Self, ConfigFileError<Self::Invalid>> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Io { what: Self::WHAT, path: p.clone(), source })?;
        Self::parse(&text, &p)
    }

    /// Parses and validates `text`; `origin` names it in messages.
    fn parse(text: &str, origin: &str) -> Result<Self, ConfigFileError<Self::Invalid>> {
        let cfg: Self =
            toml::from_str(text).map_err(|source| ConfigFileError::Parse { what: Self::WHAT, path: origin.to_string(), source })?;
        cfg.validate().map_err(|source| ConfigFileError::Invalid { what: Self::WHAT, path: origin.to_string(), source })?;
        Ok(cfg)
    }
}
