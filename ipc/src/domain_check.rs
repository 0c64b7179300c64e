//! StrictModes for an iceoryx2 domain (after OpenSSH's `StrictModes`): before a
//! process creates its node, the domain's root directory and its files in
//! `/dev/shm` must belong to this user and be writable by nobody else.
//! Otherwise another local user could block the domain (an empty file with the
//! predictable name of its management segment makes every later start fail with
//! iceoryx2's `UnableToGenerateUniqueNodeId`, which names no file) or disturb it
//! (move the service files of a root directory they own). Each refusal names the
//! path, its owner and its mode, and says what to do.
//!
//! A file of the domain that is this user's but group- or world-writable is
//! tightened to 0600 instead of refused: iceoryx2 creates its management segment
//! 0666 and [`crate::open_node`] restricts it right after, so a concurrent start
//! can see it in between.

use crate::IpcConfig;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// Why a domain is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DomainError {
    #[error(
        "iceoryx2 root {} is owned by uid {owner}, not by this user (uid {me}), mode {mode:04o}: another user could \
         move or replace the domain's files; use a directory of your own ([ipc] iceoryx2-root, or --iceoryx2-root)", .path.display()
    )]
    RootOwner { path: PathBuf, owner: u32, me: u32, mode: u32 },
    #[error(
        "iceoryx2 root {} has mode {mode:04o}, writable by group or others (owner uid {owner}): another user could move \
         or replace the domain's files; chmod go-w it, or use a directory of your own ([ipc] iceoryx2-root)", .path.display()
    )]
    RootMode { path: PathBuf, owner: u32, mode: u32 },
    #[error("iceoryx2 root {} is not a directory (a symbolic link or a file): use a directory of your own ([ipc] iceoryx2-root)", .path.display())]
    RootNotDir { path: PathBuf },
    #[error(
        "domain file {} is owned by uid {owner}, not by this user (uid {me}), mode {mode:04o}: it blocks or disturbs \
         this iceoryx2 domain; have its owner or root remove it, or use another [ipc] iceoryx2-prefix", .path.display()
    )]
    FileOwner { path: PathBuf, owner: u32, me: u32, mode: u32 },
    #[error("cannot inspect {}: {reason}", .path.display())]
    Io { path: PathBuf, reason: String },
}

/// The root directory and file prefix of `cfg`'s iceoryx2 domain.
fn root_and_prefix(cfg: &IpcConfig) -> Result<(PathBuf, String), crate::IpcError> {
    use iceoryx2::prelude::*;
    let config = crate::iceoryx2_config(cfg)?;
    let root = PathBuf::from(config.global.root_path().to_string());
    let prefix = String::from_utf8_lossy(config.global.prefix.as_bytes()).into_owned();
    Ok((root, prefix))
}

/// Checks the domain of `cfg` (module docs).
pub fn check(cfg: &IpcConfig) -> Result<(), crate::IpcError> {
    let (root, prefix) = root_and_prefix(cfg)?;
    check_paths(&root, Path::new("/dev/shm"), &prefix, nix::unistd::geteuid().as_raw()).map_err(crate::IpcError::Domain)
}

/// [`check`] on explicit paths, as user `me`.
pub fn check_paths(root: &Path, shm: &Path, prefix: &str, me: u32) -> Result<(), DomainError> {
    let io = |path: &Path, e: std::io::Error| DomainError::Io { path: path.to_path_buf(), reason: e.to_string() };
    // The root directory, if it exists already (iceoryx2 creates it 0755 otherwise).
    let root_dir = root.components().as_path();
    match std::fs::symlink_metadata(root_dir) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(io(root_dir, e)),
        Ok(m) => {
            if !m.file_type().is_dir() {
                return Err(DomainError::RootNotDir { path: root_dir.to_path_buf() });
            }
            let mode = m.mode() & 0o7777;
            if m.uid() != me {
                return Err(DomainError::RootOwner { path: root_dir.to_path_buf(), owner: m.uid(), me, mode });
            }
            if mode & 0o022 != 0 {
                return Err(DomainError::RootMode { path: root_dir.to_path_buf(), owner: m.uid(), mode });
            }
        }
    }
    // The domain's files in /dev/shm: those starting with its prefix.
    if prefix.is_empty() {
        return Ok(());
    }
    let entries = match std::fs::read_dir(shm) {
        Ok(e) => e,
        Err(e) => return Err(io(shm, e)),
    };
    for e in entries.flatten() {
        let name = e.file_name();
        if !name.to_string_lossy().starts_with(prefix) {
            continue;
        }
        let path = e.path();
        let Ok(m) = std::fs::symlink_metadata(&path) else { continue };
        let mode = m.mode() & 0o7777;
        if m.uid() != me {
            return Err(DomainError::FileOwner { path, owner: m.uid(), me, mode });
        }
        if mode & 0o022 != 0 && m.file_type().is_file() {
            let _ = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_root_of_another_user_or_writable_by_others_is_refused_naming_path_owner_and_mode() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("root");
        let shm = dir.path().join("shm");
        std::fs::create_dir(&root).unwrap();
        std::fs::create_dir(&shm).unwrap();
        let me = nix::unistd::geteuid().as_raw();
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700)).unwrap();
        assert_eq!(check_paths(&root, &shm, "p_", me), Ok(()));
        // As if another user: our uid + 1.
        let e = check_paths(&root, &shm, "p_", me + 1).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "iceoryx2 root {} is owned by uid {me}, not by this user (uid {}), mode 0700: another user could move or \
                 replace the domain's files; use a directory of your own ([ipc] iceoryx2-root, or --iceoryx2-root)",
                root.display(),
                me + 1
            )
        );
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_paths(&root, &shm, "p_", me).unwrap_err();
        assert!(matches!(e, DomainError::RootMode { mode: 0o777, .. }), "{e}");
        assert!(e.to_string().contains("has mode 0777, writable by group or others"), "{e}");
        // A missing root is fine (iceoryx2 creates it 0755).
        assert_eq!(check_paths(&dir.path().join("absent"), &shm, "p_", me), Ok(()));
    }

    #[test]
    fn a_domain_file_of_another_user_is_refused_and_our_own_is_tightened() {
        let dir = tempfile::tempdir().unwrap();
        let shm = dir.path().join("shm");
        std::fs::create_dir(&shm).unwrap();
        let me = nix::unistd::geteuid().as_raw();
        let f = shm.join("p_node.0_10_0.global_mgmt");
        std::fs::write(&f, b"").unwrap();
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o666)).unwrap();
        std::fs::write(shm.join("other_file"), b"").unwrap();
        // Ours: tightened to 0600, no error.
        assert_eq!(check_paths(&dir.path().join("absent"), &shm, "p_", me), Ok(()));
        assert_eq!(std::fs::metadata(&f).unwrap().mode() & 0o777, 0o600);
        // Another user's: refused by name.
        let e = check_paths(&dir.path().join("absent"), &shm, "p_", me + 1).unwrap_err();
        assert!(matches!(&e, DomainError::FileOwner { path, .. } if path == &f), "{e}");
        assert!(e.to_string().contains("it blocks or disturbs this iceoryx2 domain"), "{e}");
    }
}
