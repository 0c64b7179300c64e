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
    #[error("cannot create the iceoryx2 root {}: {reason} ([ipc] iceoryx2-root must be a directory this user can create)", .path.display())]
    RootCreate { path: PathBuf, reason: String },
}

/// Checks the domain of `cfg` (module docs).
pub fn check(cfg: &IpcConfig) -> Result<(), crate::IpcError> {
    let (root, prefix) = crate::ports::root_and_prefix(&crate::iceoryx2_config(cfg)?);
    check_paths(&root, Path::new("/dev/shm"), &prefix, nix::unistd::geteuid().as_raw()).map_err(crate::IpcError::Domain)
}

/// [`check`] on explicit paths, as user `me`.
pub fn check_paths(root: &Path, shm: &Path, prefix: &str, me: u32) -> Result<(), DomainError> {
    let io = |path: &Path, e: std::io::Error| DomainError::Io { path: path.to_path_buf(), reason: e.to_string() };
    // The root directory; created here (0700) when it does not exist yet, so a
    // root that cannot be created is named here rather than an iceoryx2
    // `InternalError` later.
    let root_dir = root.components().as_path();
    match std::fs::symlink_metadata(root_dir) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound || e.raw_os_error() == Some(nix::errno::Errno::ENOTDIR as i32) => {
            use std::os::unix::fs::DirBuilderExt;
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(root_dir)
                .map_err(|e| DomainError::RootCreate { path: root_dir.to_path_buf(), reason: e.to_string() })?;
        }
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

/// The iceoryx2 root of the launcher's runs when none is given: a directory of
/// this user's, never iceoryx2's shared default in the temporary directory (where
/// another user could create it first). `$XDG_RUNTIME_DIR/rtarm/iceoryx2` when the
/// runtime directory is set and this user's alone (mode without group/other
/// write), else `/tmp/rtarm-<uid>/iceoryx2`, whose parent is created 0700 or must
/// already be this user's and not accessible to others.
pub fn user_root() -> Result<PathBuf, DomainError> {
    let me = nix::unistd::geteuid().as_raw();
    if let Some(dir) = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from) {
        if dir.is_absolute() {
            if let Ok(m) = std::fs::symlink_metadata(&dir) {
                if m.file_type().is_dir() && m.uid() == me && m.mode() & 0o022 == 0 {
                    return Ok(dir.join("rtarm").join("iceoryx2"));
                }
            }
        }
    }
    let parent = std::env::temp_dir().join(format!("rtarm-{me}"));
    match std::fs::symlink_metadata(&parent) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            use std::os::unix::fs::DirBuilderExt;
            std::fs::DirBuilder::new()
                .mode(0o700)
                .create(&parent)
                .map_err(|e| DomainError::RootCreate { path: parent.clone(), reason: e.to_string() })?;
        }
        Err(e) => return Err(DomainError::Io { path: parent, reason: e.to_string() }),
        Ok(m) => {
            let mode = m.mode() & 0o7777;
            if !m.file_type().is_dir() {
                return Err(DomainError::RootNotDir { path: parent });
            }
            if m.uid() != me {
                return Err(DomainError::RootOwner { path: parent, owner: m.uid(), me, mode });
            }
            if mode & 0o077 != 0 {
                return Err(DomainError::RootMode { path: parent, owner: m.uid(), mode });
            }
        }
    }
    Ok(parent.join("iceoryx2"))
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
        // A missing root is created, owner-only.
        let absent = dir.path().join("absent/iox2");
        assert_eq!(check_paths(&absent, &shm, "p_", me), Ok(()));
        assert_eq!(std::fs::metadata(&absent).unwrap().mode() & 0o777, 0o700);
        // One that cannot be created is named.
        let file = dir.path().join("a-file");
        std::fs::write(&file, b"").unwrap();
        let e = check_paths(&file.join("iox2"), &shm, "p_", me).unwrap_err();
        assert!(e.to_string().starts_with(&format!("cannot create the iceoryx2 root {}/iox2: ", file.display())), "{e}");
        let e = check_paths(&file, &shm, "p_", me).unwrap_err();
        assert!(matches!(e, DomainError::RootNotDir { .. }), "{e}");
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
        let e = check_paths(&dir.path().join("absent-2"), &shm, "p_", me + 1).unwrap_err();
        assert!(matches!(&e, DomainError::FileOwner { path, .. } if path == &f), "{e}");
        assert!(e.to_string().contains("it blocks or disturbs this iceoryx2 domain"), "{e}");
    }
}
