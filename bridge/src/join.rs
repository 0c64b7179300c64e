//! The command-line flags by which a tool joins a running instance (`rtarm record`,
//! `rtarm status`, `rtarm-bridge`): one definition, flattened into each command.

use std::path::PathBuf;

#[derive(clap::Args, Debug, Clone, Default)]
pub struct JoinArgs {
    /// Take the instance and the iceoryx2 domain from the [ipc] section of this config
    /// file (the daemon's, e.g. /etc/rtarm/daemon.toml); the flags below override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// iceoryx2 instance prefix of the controller's services (default: rtarm).
    #[arg(long)]
    pub instance: Option<String>,
    /// iceoryx2 root path of the controller's domain (default: that of `rtarm run`,
    /// $XDG_RUNTIME_DIR/rtarm/iceoryx2, else /tmp/rtarm-<uid>/iceoryx2).
    #[arg(long, value_name = "DIR")]
    pub iceoryx2_root: Option<PathBuf>,
    /// iceoryx2 file prefix of the controller's domain (default: iceoryx2's).
    #[arg(long)]
    pub iceoryx2_prefix: Option<String>,
}

impl JoinArgs {
    /// The domain these flags name ([`rtarm_ipc::config_file::joined_domain`]).
    pub fn domain(&self) -> anyhow::Result<rtarm_ipc::IpcConfig> {
        rtarm_ipc::config_file::joined_domain(self.config.as_deref(), self.instance.as_deref(), self.iceoryx2_root.as_deref(), self.iceoryx2_prefix.as_deref())
            .map_err(|e| anyhow::anyhow!("{e}"))
    }
}
