//! `deploy/iceoryx2/iceoryx2.toml`, the iceoryx2 config of a deployment that
//! `[ipc] iceoryx2-config` points to (installed as /etc/rtarm/iceoryx2.toml):
//! generated from iceoryx2 0.10's defaults (root path and prefix changed), read
//! the same by rtarm and by iceoryx2's own `Config::from_file` (what a C or
//! Python driver goes through), with `[ipc] iceoryx2-root`/`iceoryx2-prefix`
//! overriding it.
//!
//! Regenerate the file after an iceoryx2 upgrade:
//! `RTARM_WRITE_DEPLOY_ICEORYX2=1 cargo test --release -p rtarm-ipc --test iceoryx2_config`.

use iceoryx2::config::Config;
use iceoryx2::prelude::SemanticString;
use rtarm_ipc::{cleanup_domain, open_node, IpcConfig};
use std::path::{Path, PathBuf};

const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/iceoryx2/iceoryx2.toml");

/// The root path and prefix of a deployment (the units' RuntimeDirectory=rtarm).
const ROOT: &str = "/run/rtarm/iceoryx2/";
const PREFIX: &str = "rtarm_";

const HEADER: &str = "\
# iceoryx2 0.10 configuration of an rtarm deployment, installed as /etc/rtarm/iceoryx2.toml and
# shared by rtarm-daemon, rtarm-plant-sim and any hardware driver: every participant of the
# domain must use the same root-path and prefix. rtarm reads it through
# [ipc] iceoryx2-config = \"/etc/rtarm/iceoryx2.toml\"; [ipc] iceoryx2-root and iceoryx2-prefix,
# when set, override global.root-path and global.prefix. A driver in C, C++ or Python loads this
# file explicitly with iceoryx2's config-from-file call; iceoryx2's own search (config/ in the
# working directory, the user's config directory, /etc/iceoryx2/) is not used by rtarm.
#
# Everything is iceoryx2 0.10's default except
#   global.root-path = /run/rtarm/iceoryx2/ (under the units' RuntimeDirectory=rtarm, which
#                      survives either unit's restart: RuntimeDirectoryPreserve=yes), and
#   global.prefix    = rtarm_ (the prefix of every file of the domain, in /dev/shm too;
#                      deploy/install.sh installs it as rtarm_<16 random hex digits>_, mode
#                      0640, so no other user can predict the names and pre-create one).
# The service settings that matter to the wire (buffer sizes, history, max ports) are set
# explicitly by each participant (docs/protocol.md); the defaults below only apply to the rest.
#
# Generated from the iceoryx2 crate's defaults by ipc/tests/iceoryx2_config.rs; regenerate with
#   RTARM_WRITE_DEPLOY_ICEORYX2=1 cargo test --release -p rtarm-ipc --test iceoryx2_config

";

fn deployment_config() -> Config {
    let mut c = Config::default();
    c.global.set_root_path(&iceoryx2::prelude::Path::new(ROOT.as_bytes()).unwrap());
    c.global.prefix = iceoryx2::prelude::FileName::new(PREFIX.as_bytes()).unwrap();
    c
}

fn generated_text() -> String {
    format!("{HEADER}{}", toml::to_string_pretty(&deployment_config()).unwrap())
}

#[test]
fn shipped_file_is_iceoryx2_defaults_with_the_rtarm_root_and_prefix() {
    let want = generated_text();
    if std::env::var_os("RTARM_WRITE_DEPLOY_ICEORYX2").is_some() {
        std::fs::write(SHIPPED, &want).unwrap();
        return;
    }
    let have = std::fs::read_to_string(SHIPPED).unwrap();
    assert!(
        have == want,
        "{SHIPPED} is not what the iceoryx2 crate's defaults give; regenerate it:\n  \
         RTARM_WRITE_DEPLOY_ICEORYX2=1 cargo test --release -p rtarm-ipc --test iceoryx2_config\n\
         expected:\n{want}"
    );
}

#[test]
fn rtarm_and_iceoryx2s_own_loader_read_the_shipped_file_the_same() {
    let ours = rtarm_ipc::config::load_iceoryx2_config(Path::new(SHIPPED)).unwrap();
    assert_eq!(ours, deployment_config());
    let path = iceoryx2::prelude::FilePath::new(SHIPPED.as_bytes()).unwrap();
    let theirs = Config::from_file(&path).unwrap();
    assert_eq!(theirs, ours);
    assert_eq!(theirs.global.root_path().as_bytes(), ROOT.as_bytes());
    assert_eq!(theirs.global.prefix.as_bytes(), PREFIX.as_bytes());
}

fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect()
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            if e.path().is_dir() {
                out.extend(files_under(&e.path()));
            } else {
                out.push(e.path());
            }
        }
    }
    out
}

#[test]
fn a_node_uses_the_file_with_root_and_prefix_from_ipc_overriding_it() {
    let dir = tempfile::tempdir().unwrap();
    // A root path that does not exist yet: iceoryx2 creates it.
    let root = dir.path().join("run/iox2");
    let prefix = format!("rtic{}_", std::process::id());
    let cfg = IpcConfig {
        instance: "iox2cfg".into(),
        iceoryx2_root: Some(root.clone()),
        iceoryx2_prefix: Some(prefix.clone()),
        iceoryx2_config: Some(SHIPPED.into()),
    };
    cfg.validate().unwrap();
    let effective = rtarm_ipc::ports::iceoryx2_config(&cfg).unwrap();
    assert_eq!(effective.global.root_path().as_bytes(), format!("{}/", root.display()).as_bytes());
    assert_eq!(effective.global.prefix.as_bytes(), prefix.as_bytes());
    // The rest comes from the file (here: the defaults), not from the code.
    assert_eq!(effective.defaults, deployment_config().defaults);
    {
        let _node = open_node(&cfg, "iox2cfg-test").unwrap();
        assert!(!files_under(&root).is_empty(), "the node's files are under the overriding root {}", root.display());
        assert!(!shm_files(&prefix).is_empty(), "the node's shared memory carries the overriding prefix {prefix}");
        assert!(shm_files("rtarm_").iter().all(|n| !n.contains("iox2cfg")));
    }
    assert!(cleanup_domain(&cfg).unwrap());
    assert!(shm_files(&prefix).is_empty(), "{:?}", shm_files(&prefix));
}

#[test]
fn without_overrides_the_files_root_and_prefix_apply() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!("rtif{}_", std::process::id());
    let file = dir.path().join("iceoryx2.toml");
    let text = std::fs::read_to_string(SHIPPED)
        .unwrap()
        .replace(&format!("root-path = \"{ROOT}\""), &format!("root-path = \"{}/\"", dir.path().join("root").display()))
        .replace(&format!("prefix = \"{PREFIX}\""), &format!("prefix = \"{prefix}\""));
    std::fs::write(&file, text).unwrap();
    let cfg = IpcConfig { iceoryx2_config: Some(file), ..IpcConfig::default() };
    let effective = rtarm_ipc::ports::iceoryx2_config(&cfg).unwrap();
    assert_eq!(effective.global.prefix.as_bytes(), prefix.as_bytes());
    assert_eq!(effective.global.root_path().as_bytes(), format!("{}/", dir.path().join("root").display()).as_bytes());
}
