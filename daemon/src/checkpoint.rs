//! Checkpoints of the least-squares estimator, so learned parameters survive a
//! restart: psi_hat (phi_hat = L psi_hat) and the information matrix Gamma^-1
//! of Eqs. (46)-(48) are saved atomically (write, fsync, rename, fsync the
//! directory) and restored on start. A missing file is a first start; a
//! corrupt, foreign or implausible checkpoint is refused with an error naming
//! the file and the values, and the controller keeps its configured initial
//! estimate.
//!
//! Saving is not real-time work: the loop copies [`Controller::estimator_state`]
//! (a `Copy` value, no allocation) into a [`Checkpoint`] and hands it to a
//! non-real-time thread, which calls [`save_atomic`].
//!
//! # File format, version 2
//!
//! All integers little-endian. `len` is the file length in bytes.
//!
//! ```text
//! offset     size  field
//! 0          8     magic, the ASCII bytes "RTARMCKP"
//! 8          4     format version, u32 = 2
//! 12         n     postcard encoding of `Checkpoint`, in field order:
//!                    fingerprint     u64, postcard varint (LEB128, 1-10 bytes)
//!                    created_unix_s  u64, varint
//!                    ticks           u64, varint
//!                    state.psi_hat   10 x f64, 8 bytes each (IEEE 754 bits, LE),
//!                                    psi = [J1, m2, h2, J2, m3, h3, J3, f1, f2, f3]
//!                    state.gamma_inv 10 x 10 f64, row-major (row 0 first), 8 bytes each
//!                    run             option tag, 1 byte: 0 none, 1 some, then
//!                      session       u32, varint (1-5 bytes): the plant session of the run
//!                      origin.t0_s   f64: run time of the path's anchor, s
//!                      origin.start  2 x f64: x_d(t0), m
//!                  (fixed-size arrays carry no length prefix; n = 884..=940)
//! len - 4    4     CRC-32 (IEEE 802.3, as crc32fast) of bytes 0 .. len - 4, u32
//! ```
//!
//! so a version-2 file is 900 to 956 bytes long. Version 1 (without `run`) is
//! refused as unsupported: the estimate in it is not lost, the daemon starts from
//! its configured initial estimate and the next save writes version 2.
//!
//! `run` lets a restarted controller resume the run's path: when the plant's
//! session is still the checkpoint's (the plant kept running while the controller
//! restarted), the path keeps its anchor and the first tick is a re-sync
//! (`rtarm_control::resync`); otherwise a new path starts at the first state.
//!
//! # Fingerprint
//!
//! An estimate is only meaningful for the same link-data coordinates and the same
//! consistent set. [`fingerprint`] is FNV-1a 64 (offset basis 0xcbf29ce484222325,
//! prime 0x100000001b3) over these 48 bytes, each value as a u64 LE (f64 as its
//! IEEE 754 bits):
//!
//! ```text
//! Q (= 10), N (= 3), link-lengths-m[0..3], estimator.inertia-floor-kgm2, estimator.mass-floor-kg
//! ```
//!
//! The geometry fixes the map phi = L psi; the floors fix the set C that psi_hat
//! must lie strictly inside. Gains, rate, joint limits, Gamma(t0), the initial
//! estimate and the trajectory are deliberately left out: they may change between
//! runs without invalidating psi_hat or Gamma^-1. A change of the meaning of psi
//! itself (a code change) must bump the format version.

pub use rtarm_control::estimator::{EstimatorState, RestoreError, SYMMETRY_REL_TOL};
use rtarm_control::controller::PathOrigin;
use rtarm_control::{Controller, ControllerConfig};
use rtarm_model::{N, Q};
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// The magic bytes at offset 0.
pub const MAGIC: [u8; 8] = *b"RTARMCKP";
/// The format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 2;
/// Magic and version.
const HEADER_LEN: usize = 12;
const CRC_LEN: usize = 4;
/// f64 bytes of the state: Q + Q^2 values.
const STATE_LEN: usize = 8 * (Q + Q * Q);
/// Bytes of `run` when present: tag, session varint (at most 5), 3 f64.
const RUN_MAX_LEN: usize = 1 + 5 + 8 * 3;
/// Shortest version-2 file: three one-byte varints, no `run` (its tag only).
pub const MIN_FILE_LEN: usize = HEADER_LEN + 3 + STATE_LEN + 1 + CRC_LEN;
/// Longest version-2 file: three ten-byte varints and the longest `run`.
pub const MAX_FILE_LEN: usize = HEADER_LEN + 3 * 10 + STATE_LEN + RUN_MAX_LEN + CRC_LEN;
/// The run a checkpoint was taken in: the plant session and the path's anchor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunPoint {
    pub session: u32,
    pub origin: PathOrigin,
}
/// The content of a checkpoint file (after the magic and the version).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// [`fingerprint`] of the configuration the estimate was learned under.
    pub fingerprint: u64,
    /// Wall-clock time of the capture, seconds since the Unix epoch.
    pub created_unix_s: u64,
    /// Controller ticks run when the state was captured (the caller's count).
    pub ticks: u64,
    pub state: EstimatorState,
    /// The run (plant session and path anchor), once the path is anchored.
    pub run: Option<RunPoint>,
}

impl Checkpoint {
    /// Captures `controller`'s estimator with its fingerprint, and the run's
    /// path anchor with the plant `session` it belongs to. Allocation-free; time
    /// is passed in.
    pub fn capture(controller: &Controller, ticks: u64, created_unix_s: u64, session: u32) -> Self {
        Checkpoint {
            fingerprint: fingerprint(controller.config()),
            created_unix_s,
            ticks,
            state: controller.estimator_state(),
            run: controller.path_origin().map(|origin| RunPoint { session, origin }),
        }
    }
}

/// FNV-1a 64 of Q, N, the link lengths and the consistent-set floors (module docs).
pub fn fingerprint(cfg: &ControllerConfig) -> u64 {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let l = cfg.geometry.link_lengths_m;
    let words: [u64; 7] = [
        Q as u64,
        N as u64,
        l[0].to_bits(),
        l[1].to_bits(),
        l[2].to_bits(),
        cfg.estimator.inertia_floor_kgm2.to_bits(),
        cfg.estimator.mass_floor_kg.to_bits(),
    ];
    let mut h = OFFSET;
    for w in words {
        for b in w.to_le_bytes() {
            // FNV-1a: h = (h xor byte) * prime (mod 2^64).
            h = (h ^ u64::from(b)).wrapping_mul(PRIME);
        }
    }
    h
}

/// Errors saving or loading a checkpoint. Each names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// No checkpoint at the path: a first start, not a fault.
    #[error("checkpoint {}: no such file", .path.display())]
    NotFound { path: PathBuf },
    #[error("checkpoint {}: {op}: {source}", .path.display())]
    Io {
        path: PathBuf,
        op: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("checkpoint {}: the path does not name a file", .path.display())]
    InvalidPath { path: PathBuf },
    #[error("checkpoint {}: bad magic \"{found}\", expected \"RTARMCKP\" (not a checkpoint file)", .path.display())]
    BadMagic { path: PathBuf, found: String },
    #[error("checkpoint {}: format version {found} is not supported (this build reads version {supported})", .path.display())]
    UnsupportedVersion { path: PathBuf, found: u32, supported: u32 },
    #[error("checkpoint {}: {len} bytes, a version-2 checkpoint has {min} to {max} bytes (truncated or not a checkpoint)", .path.display())]
    Size { path: PathBuf, len: u64, min: usize, max: usize },
    #[error("checkpoint {}: CRC-32 mismatch: stored {stored:#010x}, computed {computed:#010x} (corrupt or truncated)", .path.display())]
    Crc { path: PathBuf, stored: u32, computed: u32 },
    #[error("checkpoint {}: payload does not decode: {source}", .path.display())]
    Decode {
        path: PathBuf,
        #[source]
        source: postcard::Error,
    },
    #[error("checkpoint {}: {count} unexpected bytes after the payload", .path.display())]
    TrailingBytes { path: PathBuf, count: usize },
    #[error(
        "checkpoint {}: fingerprint {found:#018x} does not match this controller's {expected:#018x} \
         (geometry, consistent-set floors or Q differ)", .path.display()
    )]
    Mismatch { path: PathBuf, found: u64, expected: u64 },
    #[error("checkpoint {}: payload does not encode: {source}", .path.display())]
    Encode {
        path: PathBuf,
        #[source]
        source: postcard::Error,
    },
    #[error("checkpoint {}: estimate refused: {source}", .path.display())]
    Restore {
        path: PathBuf,
        #[source]
        source: RestoreError,
    },
}

/// The bytes of a checkpoint file (module docs).
fn encode(path: &Path, cp: &Checkpoint) -> Result<Vec<u8>, CheckpointError> {
    let mut out = Vec::with_capacity(MAX_FILE_LEN);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    let mut out = postcard::to_extend(cp, out).map_err(|source| CheckpointError::Encode { path: path.to_path_buf(), source })?;
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// Parses the bytes of a checkpoint file and checks its fingerprint.
fn decode(path: &Path, bytes: &[u8], expected_fingerprint: u64) -> Result<Checkpoint, CheckpointError> {
    let p = || path.to_path_buf();
    let len = bytes.len();
    let head = len.min(MAGIC.len());
    if bytes[..head] != MAGIC[..head] {
        return Err(CheckpointError::BadMagic { path: p(), found: bytes[..head].escape_ascii().to_string() });
    }
    let size_err = || CheckpointError::Size { path: p(), len: len as u64, min: MIN_FILE_LEN, max: MAX_FILE_LEN };
    let version_bytes: [u8; 4] = bytes.get(8..HEADER_LEN).and_then(|b| b.try_into().ok()).ok_or_else(size_err)?;
    let version = u32::from_le_bytes(version_bytes);
    if version != FORMAT_VERSION {
        return Err(CheckpointError::UnsupportedVersion { path: p(), found: version, supported: FORMAT_VERSION });
    }
    if !(MIN_FILE_LEN..=MAX_FILE_LEN).contains(&len) {
        return Err(size_err());
    }
    let (body, trailer) = bytes.split_at(len - CRC_LEN);
    let stored = u32::from_le_bytes(trailer.try_into().map_err(|_| size_err())?);
    let computed = crc32fast::hash(body);
    if stored != computed {
        return Err(CheckpointError::Crc { path: p(), stored, computed });
    }
    let (cp, rest): (Checkpoint, &[u8]) =
        postcard::take_from_bytes(&body[HEADER_LEN..]).map_err(|source| CheckpointError::Decode { path: p(), source })?;
    if !rest.is_empty() {
        return Err(CheckpointError::TrailingBytes { path: p(), count: rest.len() });
    }
    if cp.fingerprint != expected_fingerprint {
        return Err(CheckpointError::Mismatch { path: p(), found: cp.fingerprint, expected: expected_fingerprint });
    }
    Ok(cp)
}

/// `<path>.tmp`, in the same directory as `path`.
pub fn tmp_path(path: &Path) -> Result<PathBuf, CheckpointError> {
    let name = path.file_name().ok_or_else(|| CheckpointError::InvalidPath { path: path.to_path_buf() })?;
    let mut tmp = name.to_os_string();
    tmp.push(".tmp");
    Ok(path.with_file_name(tmp))
}

/// The directory holding `path` (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Writes `cp` to `<path>.tmp`, fsyncs it, renames it over `path` and fsyncs the
/// directory. `path` holds either its previous content or the complete new file,
/// never a partial one; on failure the temporary file is removed. Not real-time
/// work, and not for concurrent savers of the same path.
pub fn save_atomic(path: &Path, cp: &Checkpoint) -> Result<(), CheckpointError> {
    let tmp = tmp_path(path)?;
    let bytes = encode(path, cp)?;
    let io = |p: &Path, op: &'static str| {
        let p = p.to_path_buf();
        move |source| CheckpointError::Io { path: p, op, source }
    };
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(&tmp)
        .map_err(io(&tmp, "create temporary file"))?;
    let written = file
        .write_all(&bytes)
        .map_err(io(&tmp, "write temporary file"))
        .and_then(|()| file.sync_all().map_err(io(&tmp, "fsync temporary file")));
    drop(file);
    let renamed = written.and_then(|()| std::fs::rename(&tmp, path).map_err(io(path, "rename temporary file over")));
    if let Err(e) = renamed {
        // Best effort; the target is untouched either way.
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    // Make the rename itself durable.
    let dir = parent_dir(path);
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io(dir, "fsync directory"))
}

/// Reads and checks the checkpoint at `path`: magic, version, size, CRC, payload,
/// fingerprint. The estimate itself is checked when applied
/// ([`Controller::restore_estimator`]).
pub fn load(path: &Path, expected_fingerprint: u64) -> Result<Checkpoint, CheckpointError> {
    let file = std::fs::File::open(path).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            CheckpointError::NotFound { path: path.to_path_buf() }
        } else {
            CheckpointError::Io { path: path.to_path_buf(), op: "open", source }
        }
    })?;
    // Read at most one byte more than a valid file can have.
    let mut bytes = Vec::with_capacity(MAX_FILE_LEN + 1);
    file.take(MAX_FILE_LEN as u64 + 1)
        .read_to_end(&mut bytes)
        .map_err(|source| CheckpointError::Io { path: path.to_path_buf(), op: "read", source })?;
    decode(path, &bytes, expected_fingerprint)
}

/// What [`restore_or_initial`] did.
#[derive(Debug)]
pub enum RestoreOutcome {
    /// The estimator continues from the checkpoint; `run` is the run it was taken in.
    Restored { ticks: u64, created_unix_s: u64, run: Option<RunPoint> },
    /// No file at the path: a first start; the configured initial values are used.
    NoCheckpoint,
    /// The checkpoint was refused; the configured initial values are used. Log it.
    Refused(CheckpointError),
}

/// Restores `controller`'s estimator from `path` if a valid checkpoint for its
/// configuration is there. Call on a freshly built controller: on `NoCheckpoint`
/// and `Refused` its estimator is left exactly as it was (the configured initial
/// values).
pub fn restore_or_initial(controller: &mut Controller, path: &Path) -> RestoreOutcome {
    let cp = match load(path, fingerprint(controller.config())) {
        Ok(cp) => cp,
        Err(CheckpointError::NotFound { .. }) => return RestoreOutcome::NoCheckpoint,
        Err(e) => return RestoreOutcome::Refused(e),
    };
    match controller.restore_estimator(&cp.state) {
        Ok(()) => RestoreOutcome::Restored { ticks: cp.ticks, created_unix_s: cp.created_unix_s, run: cp.run },
        Err(source) => RestoreOutcome::Refused(CheckpointError::Restore { path: path.to_path_buf(), source }),
    }
}

/// The `[checkpoint]` section of the daemon config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct CheckpointConfig {
    /// The checkpoint file; `<path>.tmp` is used next to it while saving. A relative
    /// path is relative to the daemon's working directory (`/` under systemd).
    pub path: PathBuf,
    /// Seconds between saves (another save happens on shutdown).
    #[serde(default = "default_interval_s")]
    pub interval_s: f64,
}

fn default_interval_s() -> f64 {
    CheckpointConfig::DEFAULT_INTERVAL_S
}

/// Errors of the `[checkpoint]` config section.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckpointConfigError {
    #[error("checkpoint.{field} = {value} is out of range: {bound}")]
    OutOfRange { field: &'static str, value: f64, bound: &'static str },
    #[error("checkpoint.path = \"{}\" is invalid: {problem}", .value.display())]
    Path { value: PathBuf, problem: &'static str },
    #[error("checkpoint.path = \"{}\" is invalid: parent directory \"{}\" does not exist", .value.display(), .parent.display())]
    NoParentDirectory { value: PathBuf, parent: PathBuf },
}

impl CheckpointConfig {
    pub const DEFAULT_INTERVAL_S: f64 = 60.0;
    pub const MIN_INTERVAL_S: f64 = 0.1;
    pub const MAX_INTERVAL_S: f64 = 86_400.0;

    pub fn validate(&self) -> Result<(), CheckpointConfigError> {
        let v = self.interval_s;
        if !(v.is_finite() && (Self::MIN_INTERVAL_S..=Self::MAX_INTERVAL_S).contains(&v)) {
            return Err(CheckpointConfigError::OutOfRange { field: "interval-s", value: v, bound: "must lie in [0.1, 86400] s" });
        }
        let path_err = |problem| CheckpointConfigError::Path { value: self.path.clone(), problem };
        if self.path.as_os_str().is_empty() {
            return Err(path_err("must not be empty"));
        }
        if self.path.file_name().is_none() {
            return Err(path_err("must end in a file name"));
        }
        if self.path.is_dir() {
            return Err(path_err("is a directory, must be a file"));
        }
        let parent = parent_dir(&self.path);
        if !parent.is_dir() {
            return Err(CheckpointConfigError::NoParentDirectory { value: self.path.clone(), parent: parent.to_path_buf() });
        }
        Ok(())
    }

    /// The save interval (clamped to the valid range; the default if not finite).
    pub fn interval(&self) -> std::time::Duration {
        let s = self.interval_s.clamp(Self::MIN_INTERVAL_S, Self::MAX_INTERVAL_S);
        std::time::Duration::try_from_secs_f64(s).unwrap_or(std::time::Duration::from_secs(60))
    }
}

/// Saves checkpoints off the control thread: the loop hands over a copy of the
/// estimate (a `Copy` struct) through a bounded channel and never waits.
pub struct Saver {
    tx: std::sync::mpsc::SyncSender<Checkpoint>,
    thread: std::thread::JoinHandle<()>,
}

impl Saver {
    pub fn start(path: std::path::PathBuf) -> std::io::Result<Self> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Checkpoint>(1);
        let thread = std::thread::Builder::new().name("rtarm-checkpoint".into()).spawn(move || {
            rtarm_ipc::rt::demote_current_thread();
            for mut cp in rx {
                if cp.created_unix_s == 0 {
                    cp.created_unix_s =
                        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
                }
                match save_atomic(&path, &cp) {
                    Ok(()) => tracing::debug!(path = %path.display(), ticks = cp.ticks, "checkpoint saved"),
                    Err(e) => tracing::error!("checkpoint not saved: {e}"),
                }
            }
        })?;
        Ok(Self { tx, thread })
    }

    /// Never blocks: if the previous save is still in progress, this one is dropped.
    pub fn submit(&self, cp: Checkpoint) {
        let _ = self.tx.try_send(cp);
    }

    /// Saves `cp` and waits for the thread.
    pub fn finish(self, cp: Checkpoint) {
        let _ = self.tx.send(cp);
        drop(self.tx);
        let _ = self.thread.join();
    }
}
