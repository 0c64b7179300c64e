//! One process per role and instance: a second `rtarm-daemon` (or
//! `rtarm-plant-sim`, or `rtarm run`) on an instance already in use is refused
//! with "instance NAME is in use by PID N", before it touches the instance's
//! services, rather than failing later with an iceoryx2 error that does not say
//! why (or, for a recorder, recording another run's telemetry).
//!
//! The lock is an advisory `flock(2)` on `<root>/rtarm.<prefix><instance>.<role>.lock`
//! in the domain's iceoryx2 root directory, holding the holder's PID as text. The
//! kernel drops it when the holder exits however it exits (kill -9 included), so a
//! stale file never blocks; [`crate::cleanup_domain`] removes stale files, and a
//! holder removes its own on a clean exit.

use crate::IpcConfig;
use nix::fcntl::{Flock, FlockArg};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// Why the lock was not taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error("instance {instance} is in use by PID {pid} ({role}; lock file {})", .path.display())]
    InUse { instance: String, role: String, pid: String, path: PathBuf },
    #[error("cannot use the instance lock file {}: {source}", .path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error(transparent)]
    Ipc(#[from] crate::IpcError),
}

/// The held lock; released (and its file removed) on drop.
#[derive(Debug)]
pub struct InstanceLock {
    path: PathBuf,
    file: Option<Flock<std::fs::File>>,
}

impl Drop for InstanceLock {
    fn drop(&mut self) {
        // Remove the file while still holding the lock, then release it.
        let _ = std::fs::remove_file(&self.path);
        self.file.take();
    }
}

/// Suffix of every lock file.
pub const LOCK_SUFFIX: &str = ".lock";

/// The lock file of `role` on the instance of `cfg`.
pub fn lock_path(cfg: &IpcConfig, role: &str) -> Result<PathBuf, crate::IpcError> {
    let (root, prefix) = crate::ports::root_and_prefix(&crate::iceoryx2_config(cfg)?);
    Ok(root.join(format!("rtarm.{prefix}{}.{role}{LOCK_SUFFIX}", cfg.instance)))
}

fn open(path: &Path) -> Result<std::fs::File, LockError> {
    let io = |source| LockError::Io { path: path.to_path_buf(), source };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).mode(0o600).open(path).map_err(io)
}

/// Takes the lock of `role` (`rtarm-daemon`, `rtarm-plant-sim`, `rtarm-run`) on
/// the instance of `cfg`, or says which PID holds it.
pub fn acquire(cfg: &IpcConfig, role: &str) -> Result<InstanceLock, LockError> {
    let path = lock_path(cfg, role)?;
    let file = open(&path)?;
    match Flock::lock(file, FlockArg::LockExclusiveNonblock) {
        Ok(mut held) => {
            let io = |source| LockError::Io { path: path.clone(), source };
            held.set_len(0).map_err(io)?;
            held.rewind().map_err(io)?;
            write!(held, "{}", std::process::id()).map_err(io)?;
            Ok(InstanceLock { path, file: Some(held) })
        }
        Err((mut file, nix::errno::Errno::EWOULDBLOCK)) => {
            let mut pid = String::new();
            let _ = file.read_to_string(&mut pid);
            let pid = if pid.trim().is_empty() { "unknown".to_string() } else { pid.trim().to_string() };
            Err(LockError::InUse { instance: cfg.instance.clone(), role: role.to_string(), pid, path })
        }
        Err((_, e)) => Err(LockError::Io { path, source: std::io::Error::from(e) }),
    }
}

/// Removes the lock files under `root` that nobody holds (left by a killed
/// process). Returns how many were removed.
pub fn remove_stale(root: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(root) else { return 0 };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !(name.starts_with("rtarm.") && name.ends_with(LOCK_SUFFIX)) {
            continue;
        }
        let Ok(file) = std::fs::OpenOptions::new().read(true).open(e.path()) else { continue };
        if let Ok(held) = Flock::lock(file, FlockArg::LockExclusiveNonblock) {
            if std::fs::remove_file(e.path()).is_ok() {
                removed += 1;
            }
            drop(held);
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(root: &Path) -> IpcConfig {
        IpcConfig { instance: "lock-test".into(), iceoryx2_root: Some(root.to_path_buf()), iceoryx2_prefix: Some("lt_".into()), iceoryx2_config: None }
    }

    #[test]
    fn a_second_holder_is_refused_naming_the_pid_and_the_file_goes_with_the_first() {
        let dir = tempfile::tempdir().unwrap();
        let c = cfg(dir.path());
        let first = acquire(&c, "rtarm-daemon").unwrap();
        let path = lock_path(&c, "rtarm-daemon").unwrap();
        assert_eq!(path, dir.path().join("rtarm.lt_lock-test.rtarm-daemon.lock"));
        let e = acquire(&c, "rtarm-daemon").unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("instance lock-test is in use by PID {} (rtarm-daemon; lock file {})", std::process::id(), path.display())
        );
        // Another role is independent.
        let plant = acquire(&c, "rtarm-plant-sim").unwrap();
        drop(first);
        assert!(!path.exists());
        let again = acquire(&c, "rtarm-daemon").unwrap();
        drop((again, plant));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "nothing left");
    }

    #[test]
    fn stale_files_are_removed_held_ones_kept() {
        let dir = tempfile::tempdir().unwrap();
        let c = cfg(dir.path());
        let held = acquire(&c, "rtarm-daemon").unwrap();
        let stale = dir.path().join("rtarm.lt_lock-test.rtarm-plant-sim.lock");
        std::fs::write(&stale, "99999").unwrap();
        assert_eq!(remove_stale(dir.path()), 1);
        assert!(!stale.exists());
        assert!(lock_path(&c, "rtarm-daemon").unwrap().exists());
        drop(held);
    }
}
