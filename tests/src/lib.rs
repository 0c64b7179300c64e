//! Harness of the system tests: every test gets its own iceoryx2 root path (a
//! fresh temporary directory) and its own file prefix and instance name (from
//! the process id and an atomic counter), so tests never share a service, and
//! [`Domain::assert_no_residue`] checks that nothing of the test is left in
//! `/dev/shm` or under the root path.

pub mod config_case;
pub mod python;

use rtarm_ipc::IpcConfig;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// One test's private iceoryx2 domain.
pub struct Domain {
    pub root: tempfile::TempDir,
    pub prefix: String,
    pub instance: String,
    pub work: tempfile::TempDir,
}

impl Domain {
    pub fn new(test: &str) -> Self {
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let tag = format!("{}_{}", std::process::id(), n);
        Self {
            root: tempfile::Builder::new().prefix("rtarm-iox2-").tempdir().expect("temp dir"),
            prefix: format!("rtt{tag}_"),
            instance: format!("{}-{tag}", test.replace('_', "-")),
            work: tempfile::Builder::new().prefix("rtarm-work-").tempdir().expect("temp dir"),
        }
    }

    pub fn ipc(&self) -> IpcConfig {
        IpcConfig {
            instance: self.instance.clone(),
            iceoryx2_root: Some(self.root.path().to_path_buf()),
            iceoryx2_prefix: Some(self.prefix.clone()),
            iceoryx2_config: None,
        }
    }

    /// Files of this domain in /dev/shm and under the root path.
    pub fn residue(&self) -> Vec<PathBuf> {
        rtarm_ipc::domain_files(&self.prefix, self.root.path())
    }

    pub fn assert_no_residue(&self) {
        let r = self.residue();
        assert!(r.is_empty(), "iceoryx2 residue after the test: {r:?}");
    }
}

impl Drop for Domain {
    /// Also after a failed test: the resources of its (killed) processes are
    /// removed, so one failure does not leave /dev/shm residue behind.
    fn drop(&mut self) {
        let _ = rtarm_ipc::cleanup_domain(&self.ipc());
    }
}

/// The paper scenario with k_s = 2, optionally shortened.
pub fn paper_scenario(duration_s: Option<f64>) -> rtarm_scenario::scenario::Scenario {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/scenarios/paper-ks2.toml");
    let mut s = rtarm_scenario::scenario::Scenario::load(Path::new(path)).expect("paper scenario loads");
    if let Some(d) = duration_s {
        s.duration_s = d;
    }
    s
}

/// A running rtarm binary with its stderr captured to a file.
pub struct Proc {
    pub child: std::process::Child,
    pub log: PathBuf,
}

impl Proc {
    /// Sends a signal (SIGTERM, SIGINT, ...).
    pub fn signal(&self, sig: i32) {
        let status = std::process::Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(self.child.id().to_string())
            .status()
            .expect("kill(1) runs");
        assert!(status.success(), "kill -{sig} {} failed", self.child.id());
    }

    /// Waits for the exit, at most `limit`; kills the process and panics on timeout.
    pub fn wait(&mut self, limit: std::time::Duration) -> std::process::ExitStatus {
        let end = std::time::Instant::now() + limit;
        loop {
            if let Some(st) = self.child.try_wait().expect("try_wait") {
                return st;
            }
            if std::time::Instant::now() > end {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!("process did not exit within {limit:?}; its log:\n{}", self.log_text());
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Writes `config` as TOML into the domain's work directory and starts `bin --config FILE`.
pub fn spawn(d: &Domain, bin: &Path, name: &str, config: &impl serde::Serialize) -> Proc {
    spawn_wrapped(d, &[], bin, name, config)
}

/// As [`spawn`], with `bin` started through `wrapper` (e.g. `setpriv ...`).
pub fn spawn_wrapped(d: &Domain, wrapper: &[&str], bin: &Path, name: &str, config: &impl serde::Serialize) -> Proc {
    let cfg_path = d.work.path().join(format!("{name}.toml"));
    std::fs::write(&cfg_path, toml::to_string(config).expect("config serialises")).unwrap();
    let log = d.work.path().join(format!("{name}.log"));
    let mut cmd = match wrapper.split_first() {
        Some((first, rest)) => {
            let mut c = std::process::Command::new(first);
            c.args(rest).arg(bin);
            c
        }
        None => std::process::Command::new(bin),
    };
    cmd.arg("--config").arg(&cfg_path).args(test_hook_flag(&cfg_path));
    let child = cmd
        .env("RUST_LOG", "info")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", bin.display()));
    Proc { child, log }
}

/// `--allow-test-hooks` when the config file at `path` sets a `[test-hooks]`
/// late tick (the daemon refuses such a config without the flag).
pub fn test_hook_flag(path: &Path) -> Vec<&'static str> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    if text.contains("late-tick") {
        vec!["--allow-test-hooks"]
    } else {
        Vec::new()
    }
}

/// Options of a two-process run of `pacing` in this domain, with the default
/// wake-up strategies and the built binaries.
pub fn ipc_options(d: &Domain, pacing: rtarm_ipc::Pacing) -> rtarm_scenario::ipc_run::IpcRunOptions {
    use rtarm_scenario::ipc_run::{default_realtime, default_wake, locate_binaries, IpcRunOptions};
    let (daemon_bin, plant_bin) = locate_binaries().expect("binaries are built");
    let (daemon_wake, plant_wake) = default_wake(pacing);
    let (daemon_rt, plant_rt) = default_realtime(pacing);
    IpcRunOptions {
        daemon_rt,
        plant_rt,
        overrun: rtarm_ipc::OverrunPolicy::CatchUp,
        pacing,
        daemon_wake,
        plant_wake,
        ipc: d.ipc(),
        daemon_bin,
        plant_bin,
        plant_cmd: None,
        work_dir: d.work.path().to_path_buf(),
        progress: false,
    }
}

/// Asserts that the ticks of an IPC run equal the in-process trace bit for bit
/// (Debug formatting of f64 is exact, so equal strings mean equal bits,
/// including the sign of zero).
pub fn assert_bit_identical(ipc: &[rtarm_protocol::Telemetry], inproc: &rtarm_scenario::runner::Trace) {
    use rtarm_scenario::log_trace::sample_from_wire;
    assert_eq!(ipc.len(), inproc.samples.len(), "tick count");
    for (k, (w, s)) in ipc.iter().zip(&inproc.samples).enumerate() {
        assert_eq!(format!("{:?}", sample_from_wire(w)), format!("{s:?}"), "tick {k} differs");
        assert_eq!(w.state_seq, k as u64, "state sequence number of tick {k}");
        assert_eq!(w.header.seq, k as u64, "telemetry sequence number of tick {k}");
    }
}

/// A finished two-process run started with [`record_run`].
pub struct Recorded {
    pub frames: Vec<rtarm_protocol::Telemetry>,
    pub daemon: std::process::ExitStatus,
    pub plant: std::process::ExitStatus,
    pub daemon_log: String,
    pub plant_log: String,
}

/// Starts the plant and the daemon (through `daemon_wrapper`, if any) with the
/// given configs, records telemetry until the FINAL message, waits for both,
/// cleans the domain and checks it for residue.
pub fn record_run(
    d: &Domain,
    daemon_cfg: &rtarm_daemon::runtime::DaemonConfig,
    plant_cfg: &rtarm_plant_sim::config::PlantSimConfig,
    daemon_wrapper: &[&str],
) -> Recorded {
    let (_, plant_bin) = rtarm_scenario::ipc_run::locate_binaries().expect("binaries are built");
    record_run_with(d, daemon_cfg, daemon_wrapper, std::time::Duration::from_secs(10), || spawn(d, &plant_bin, "plant", plant_cfg))
}

/// [`record_run`] with any plant: `start_plant` starts it (after the recorder
/// subscribed, before the daemon); `quiet` is the longest wait for the next
/// telemetry message.
pub fn record_run_with(
    d: &Domain,
    daemon_cfg: &rtarm_daemon::runtime::DaemonConfig,
    daemon_wrapper: &[&str],
    quiet: std::time::Duration,
    start_plant: impl FnOnce() -> Proc,
) -> Recorded {
    use rtarm_ipc::{Inbox, PubSubSettings, Received, WakeStrategy};
    let (daemon_bin, _) = rtarm_scenario::ipc_run::locate_binaries().expect("binaries are built");
    let instance = rtarm_protocol::Instance::new(&d.instance).unwrap();
    let node = rtarm_ipc::open_node(&daemon_cfg.ipc, "test-recorder").unwrap();
    let inbox = Inbox::<rtarm_protocol::Telemetry>::open(
        &node,
        &instance.telemetry_service(),
        None,
        PubSubSettings::TELEMETRY,
        WakeStrategy::Event,
        0,
    )
    .unwrap();
    let mut plant = start_plant();
    let mut daemon = spawn_wrapped(d, daemon_wrapper, &daemon_bin, "daemon", daemon_cfg);
    let mut frames = Vec::new();
    let mut tel = Some(inbox);
    while let Some(inbox) = &tel {
        match inbox.recv_until(rtarm_ipc::clock::now_ns() + quiet.as_nanos() as u64, None).unwrap() {
            Received::Message(m) => {
                frames.push(m);
                if m.flags & rtarm_protocol::telemetry_flags::FINAL != 0 {
                    tel = None;
                }
            }
            other => panic!(
                "no telemetry within {quiet:?} ({other:?}); daemon log:\n{}\nplant log:\n{}",
                daemon.log_text(),
                plant.log_text()
            ),
        }
    }
    let ds = daemon.wait(std::time::Duration::from_secs(10));
    let ps = plant.wait(std::time::Duration::from_secs(10));
    let r = Recorded { frames, daemon: ds, plant: ps, daemon_log: daemon.log_text(), plant_log: plant.log_text() };
    drop((daemon, plant, node));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
    r
}
