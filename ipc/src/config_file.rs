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
    #[error("{what} {path} is not a regular file ({kind}): a config must be a regular file")]
    NotRegular { what: &'static str, path: String, kind: &'static str },
    #[error("{what} {path} is {len} bytes long: a config file must be at most {max} bytes")]
    TooLarge { what: &'static str, path: String, len: u64, max: u64 },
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

    /// Reads, parses and validates the file at `path`: a regular file (not a
    /// FIFO, a device such as /dev/zero, or a directory, which could block or
    /// never end) of at most [`MAX_CONFIG_BYTES`].
    fn load(path: &Path) -> Result<Self, ConfigFileError<Self::Invalid>> {
        let p = path.display().to_string();
        let text = read_config_text(path).map_err(|e| e.into_error(Self::WHAT, p.clone()))?;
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

/// Longest config file read, bytes (the shipped ones are a few kB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Why a config file could not be read as text.
#[derive(Debug)]
pub enum ReadError {
    Io(std::io::Error),
    NotRegular(&'static str),
    TooLarge(u64),
}

impl ReadError {
    fn into_error<E: std::error::Error + 'static>(self, what: &'static str, path: String) -> ConfigFileError<E> {
        match self {
            ReadError::Io(source) => ConfigFileError::Io { what, path, source },
            ReadError::NotRegular(kind) => ConfigFileError::NotRegular { what, path, kind },
            ReadError::TooLarge(len) => ConfigFileError::TooLarge { what, path, len, max: MAX_CONFIG_BYTES },
        }
    }
}

/// The text of a regular file of at most [`MAX_CONFIG_BYTES`]. The file type is
/// checked on the opened file (no race with a rename), opened without blocking
/// so a FIFO cannot hang the open, and at most one byte more than the bound is
/// read whatever the size said.
pub fn read_config_text(path: &Path) -> Result<String, ReadError> {
    use std::io::Read;
    use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(nix::fcntl::OFlag::O_NONBLOCK.bits())
        .open(path)
        .map_err(ReadError::Io)?;
    let meta = file.metadata().map_err(ReadError::Io)?;
    let ft = meta.file_type();
    if !ft.is_file() {
        let kind = if ft.is_dir() {
            "a directory"
        } else if ft.is_fifo() {
            "a FIFO"
        } else if ft.is_char_device() {
            "a character device"
        } else if ft.is_block_device() {
            "a block device"
        } else if ft.is_socket() {
            "a socket"
        } else {
            "not a regular file"
        };
        return Err(ReadError::NotRegular(kind));
    }
    if meta.len() > MAX_CONFIG_BYTES {
        return Err(ReadError::TooLarge(meta.len()));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(MAX_CONFIG_BYTES + 1).read_to_end(&mut bytes).map_err(ReadError::Io)?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(ReadError::TooLarge(bytes.len() as u64));
    }
    String::from_utf8(bytes).map_err(|e| ReadError::Io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))
}

/// The `[ipc]` section of a daemon or plant config, the rest of the file ignored: how the
/// tools that join a running instance (`rtarm record`, `rtarm-bridge`) take its instance and
/// iceoryx2 domain from the daemon's own config file.
#[derive(Debug, serde::Deserialize)]
pub struct IpcSection {
    #[serde(default)]
    pub ipc: crate::IpcConfig,
}

impl ConfigFile for IpcSection {
    const WHAT: &'static str = "config";
    type Invalid = crate::IpcConfigError;
    fn validate(&self) -> Result<(), Self::Invalid> {
        self.ipc.validate().map(|_| ())
    }
}

/// The instance and iceoryx2 domain a tool joins (`rtarm record`, `rtarm-bridge`): the
/// `[ipc]` section of `config` (the daemon's file; without one, the default instance in the
/// user's root of `rtarm run`), then each of `instance`, `root`, `prefix` that is given
/// overrides it.
pub fn joined_domain(
    config: Option<&Path>,
    instance: Option<&str>,
    root: Option<&Path>,
    prefix: Option<&str>,
) -> Result<crate::IpcConfig, Box<dyn std::error::Error + Send + Sync>> {
    let mut ipc = match config {
        // The project's one config loader (a regular file of at most 1 MiB, every error naming
        // the file; [ipc] validated); the file's other sections are not the tool's business.
        Some(path) => IpcSection::load(path)?.ipc,
        None => crate::IpcConfig { iceoryx2_root: Some(crate::domain_check::user_root()?), ..crate::IpcConfig::default() },
    };
    if let Some(i) = instance {
        ipc.instance = i.to_string();
    }
    if let Some(r) = root {
        ipc.iceoryx2_root = Some(r.to_path_buf());
    }
    if let Some(p) = prefix {
        ipc.iceoryx2_prefix = Some(p.to_string());
    }
    Ok(ipc)
}
