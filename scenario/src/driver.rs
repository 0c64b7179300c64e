//! Starting and stopping a plant *driver*: any program that plays the plant
//! side of the protocol (`rtarm-plant-sim`, the Python peer in
//! `drivers/python/`, a hardware driver). `rtarm run --plant-cmd CMD` and
//! `rtarm conformance --driver CMD` start it the same way (the driver launch
//! contract):
//!
//! * the launcher writes a plant config in the `rtarm-plant-sim --config` TOML
//!   format ([`PlantSimConfig`]) into the work directory, `<name>.toml`;
//! * it exports [`ENV_PLANT_CONFIG`] (that file), the domain
//!   ([`ENV_INSTANCE`], [`ENV_ICEORYX2_ROOT`], [`ENV_ICEORYX2_PREFIX`]: the
//!   values in effect, iceoryx2's defaults where the config leaves them out),
//!   the rate ([`ENV_RATE_HZ`]) and the watchdog the driver must honour
//!   ([`ENV_WATCHDOG_DEADLINE_MS`], [`ENV_WATCHDOG_LATCH_AFTER_MISSES`]); a
//!   hardware driver may ignore the file and use only these;
//! * it runs `sh -c CMD` in its own process group, in the launcher's working
//!   directory, stdin from /dev/null, stdout and stderr to `<name>.log`, as a
//!   plain SCHED_OTHER process on every CPU (whatever the starting thread's
//!   real-time setup);
//! * it stops it with SIGTERM ([`Driver::terminate`]), a bounded wait, then
//!   SIGKILL to the whole group. Once the driver's first process has exited,
//!   whatever it left running in its group is killed.
//!
//! SIGTERM goes to every process of the group except a `sh -c` that is still
//! the shell: dash (Debian's `sh`) does not exec the last command of `sh -c`
//! but waits for it, and a shell killed by SIGTERM would report "killed by
//! signal 15" instead of the driver's own exit status. Spared, the shell exits
//! with the driver's status once the driver has stopped. (bash execs a simple
//! command; then the driver is the first process and gets the signal itself.)

use nix::sched::{sched_setaffinity, CpuSet};
use nix::sys::signal::{kill, killpg, Signal};
use nix::unistd::Pid;
use rtarm_plant_sim::config::PlantSimConfig;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Path of the plant config file the launcher wrote.
pub const ENV_PLANT_CONFIG: &str = "RTARM_PLANT_CONFIG";
/// Instance prefix of the service names (`rtarm/<instance>/...`).
pub const ENV_INSTANCE: &str = "RTARM_INSTANCE";
/// iceoryx2 root path in effect.
pub const ENV_ICEORYX2_ROOT: &str = "RTARM_ICEORYX2_ROOT";
/// iceoryx2 file prefix in effect.
pub const ENV_ICEORYX2_PREFIX: &str = "RTARM_ICEORYX2_PREFIX";
/// Control rate, Hz.
pub const ENV_RATE_HZ: &str = "RTARM_RATE_HZ";
/// Watchdog deadline, ms.
pub const ENV_WATCHDOG_DEADLINE_MS: &str = "RTARM_WATCHDOG_DEADLINE_MS";
/// Watchdog misses in a row before COMM_LOST latches.
pub const ENV_WATCHDOG_LATCH_AFTER_MISSES: &str = "RTARM_WATCHDOG_LATCH_AFTER_MISSES";

/// What to start.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DriverProgram {
    /// A shell command, run as `sh -c CMD`.
    Shell(String),
    /// An executable run directly as `BIN --config FILE` (the built
    /// `rtarm-plant-sim`, the default of `rtarm run`).
    Binary(PathBuf),
}

impl DriverProgram {
    /// The command as a user would type it.
    pub fn describe(&self) -> String {
        match self {
            DriverProgram::Shell(cmd) => cmd.clone(),
            DriverProgram::Binary(bin) => format!("{} --config \"${ENV_PLANT_CONFIG}\"", bin.display()),
        }
    }
}

/// Errors of starting or waiting for a driver.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("cannot serialise the plant config: {0}")]
    Serialise(#[from] toml::ser::Error),
    #[error("cannot resolve the iceoryx2 domain of the plant config: {0}")]
    Domain(#[from] rtarm_ipc::IpcError),
    #[error("cannot write the plant config {path}: {source}")]
    WriteConfig { path: PathBuf, source: std::io::Error },
    #[error("cannot create the driver log {path}: {source}")]
    Log { path: PathBuf, source: std::io::Error },
    #[error("cannot start the driver `{command}`: {source}")]
    Spawn { command: String, source: std::io::Error },
    #[error("cannot wait for the driver `{command}` (pid {pid}): {source}")]
    Wait { command: String, pid: u32, source: std::io::Error },
}

/// The environment a driver is started with (see the module documentation).
pub fn driver_env(cfg: &PlantSimConfig, config_path: &Path) -> Result<Vec<(&'static str, String)>, DriverError> {
    let ice = rtarm_ipc::ports::iceoryx2_config(&cfg.ipc)?;
    Ok(vec![
        (ENV_PLANT_CONFIG, config_path.display().to_string()),
        (ENV_INSTANCE, cfg.ipc.instance.clone()),
        (ENV_ICEORYX2_ROOT, ice.global.root_path().to_string()),
        (ENV_ICEORYX2_PREFIX, ice.global.prefix.to_string()),
        (ENV_RATE_HZ, cfg.rate_hz.to_string()),
        (ENV_WATCHDOG_DEADLINE_MS, cfg.watchdog.deadline_ms.to_string()),
        (ENV_WATCHDOG_LATCH_AFTER_MISSES, cfg.watchdog.latch_after_misses.to_string()),
    ])
}

/// A running driver: the first process of its own process group.
#[derive(Debug)]
pub struct Driver {
    child: Child,
    command: String,
    config_path: PathBuf,
    log_path: PathBuf,
    status: Option<ExitStatus>,
    /// The shell executable, when started through `sh -c`.
    shell: Option<PathBuf>,
}

/// `sh` as found in PATH, with symlinks resolved (/bin/sh -> /usr/bin/dash).
fn find_shell() -> PathBuf {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .map(|d| d.join("sh"))
        .find(|p| p.is_file())
        .map(|p| std::fs::canonicalize(&p).unwrap_or(p))
        .unwrap_or_else(|| PathBuf::from("/bin/sh"))
}

/// Processes whose process group is `pgid` (from /proc), `pgid` itself included.
fn group_members(pgid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir("/proc") else { return out };
    for e in rd.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        // "pid (comm) state ppid pgrp ...": comm may hold spaces and parentheses.
        let Some(rest) = stat.rfind(')').map(|i| &stat[i + 1..]) else { continue };
        if rest.split_whitespace().nth(2).and_then(|g| g.parse::<u32>().ok()) == Some(pgid) {
            out.push(pid);
        }
    }
    out
}

impl Driver {
    /// Writes `cfg` to `work_dir/<name>.toml` and starts `program` with its
    /// output in `work_dir/<name>.log`.
    pub fn start(program: &DriverProgram, cfg: &PlantSimConfig, work_dir: &Path, name: &str) -> Result<Self, DriverError> {
        let config_path = work_dir.join(format!("{name}.toml"));
        let log_path = work_dir.join(format!("{name}.log"));
        let text = toml::to_string(cfg)?;
        std::fs::write(&config_path, text)
            .map_err(|source| DriverError::WriteConfig { path: config_path.clone(), source })?;
        let env = driver_env(cfg, &config_path)?;
        let log = std::fs::File::create(&log_path).map_err(|source| DriverError::Log { path: log_path.clone(), source })?;
        let log2 = log.try_clone().map_err(|source| DriverError::Log { path: log_path.clone(), source })?;
        let shell = matches!(program, DriverProgram::Shell(_)).then(find_shell);
        let mut cmd = match (program, &shell) {
            (DriverProgram::Shell(c), Some(sh)) => {
                let mut cmd = Command::new(sh);
                cmd.arg("-c").arg(c);
                cmd
            }
            (DriverProgram::Shell(c), None) => {
                let mut cmd = Command::new("sh");
                cmd.arg("-c").arg(c);
                cmd
            }
            (DriverProgram::Binary(bin), _) => {
                let mut cmd = Command::new(bin);
                cmd.arg("--config").arg(&config_path);
                cmd
            }
        };
        cmd.envs(env).stdin(Stdio::null()).stdout(log).stderr(log2).process_group(0);
        // A driver starts as a plain process whatever thread starts it (the
        // conformance controller runs SCHED_FIFO on a pinned CPU): its own
        // real-time setup, if any, is its business.
        // SAFETY: between fork and exec only async-signal-safe calls
        // (sched_setscheduler, sched_setaffinity) on the child itself, no allocation.
        unsafe {
            cmd.pre_exec(|| {
                let param = libc::sched_param { sched_priority: 0 };
                // libc, not nix: nix has no sched_setscheduler.
                libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
                let mut all = CpuSet::new();
                for cpu in 0..CpuSet::count() {
                    let _ = all.set(cpu);
                }
                let _ = sched_setaffinity(Pid::from_raw(0), &all);
                Ok(())
            });
        }
        let command = program.describe();
        let child = cmd.spawn().map_err(|source| DriverError::Spawn { command: command.clone(), source })?;
        tracing::info!(pid = child.id(), command = %command, log = %log_path.display(), "driver started");
        Ok(Self { child, command, config_path, log_path, status: None, shell })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The command as started (see [`DriverProgram::describe`]).
    pub fn command(&self) -> &str {
        &self.command
    }

    pub fn config_path(&self) -> &Path {
        &self.config_path
    }

    pub fn log_path(&self) -> &Path {
        &self.log_path
    }

    /// The last `n` lines of the driver's log, for error messages.
    pub fn log_tail(&self, n: usize) -> String {
        let text = std::fs::read_to_string(&self.log_path).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(n)..].join("\n")
    }

    /// Sends `sig` to the driver's process group. Only while its first process
    /// has not been reaped: until then the group id cannot belong to anyone else.
    pub fn signal(&self, sig: Signal) {
        if self.status.is_none() {
            // The process group we created (pgid = the child's pid, which stays
            // reserved until we reap the child).
            let _ = killpg(Pid::from_raw(self.child.id() as i32), sig);
        }
    }

    /// Asks the driver to stop: SIGTERM to every process of its group, except
    /// the `sh -c` wrapper while it is still the shell and waits for others
    /// (see the module documentation). Only while the first process has not
    /// been reaped.
    pub fn terminate(&self) {
        if self.status.is_some() {
            return;
        }
        let pid = self.child.id();
        if let Some(sh) = &self.shell {
            let still_shell = std::fs::read_link(format!("/proc/{pid}/exe")).is_ok_and(|exe| &exe == sh);
            if still_shell {
                let others: Vec<u32> = group_members(pid).into_iter().filter(|&p| p != pid).collect();
                if !others.is_empty() {
                    for p in others {
                        // A member of the process group we created.
                        let _ = kill(Pid::from_raw(p as i32), Signal::SIGTERM);
                    }
                    return;
                }
            }
        }
        self.signal(Signal::SIGTERM);
    }

    /// The exit status, if the driver's first process has exited (never blocks).
    /// On exit, whatever is left in its process group is killed, then the
    /// process is reaped.
    pub fn try_wait(&mut self) -> Result<Option<ExitStatus>, DriverError> {
        if let Some(st) = self.status {
            return Ok(Some(st));
        }
        let (command, pid) = (self.command.clone(), self.child.id());
        let err = move |source| DriverError::Wait { command, pid, source };
        // libc, not nix: nix's waitid decodes the status and fails (EINVAL) for a
        // child killed by a real-time signal; only si_pid matters here.
        // SAFETY: waitid with WNOWAIT on our own child writes only into `info`.
        let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
        let rc = unsafe {
            libc::waitid(libc::P_PID, self.child.id() as libc::id_t, &mut info, libc::WEXITED | libc::WNOHANG | libc::WNOWAIT)
        };
        if rc != 0 {
            return Err(err(std::io::Error::last_os_error()));
        }
        // SAFETY: waitid filled `info` (si_pid stays 0 when nothing has exited).
        if unsafe { info.si_pid() } == 0 {
            return Ok(None);
        }
        // Exited but not reaped: the group id is still ours. Leftovers go.
        let _ = killpg(Pid::from_raw(self.child.id() as i32), Signal::SIGKILL);
        let st = self.child.wait().map_err(err)?;
        self.status = Some(st);
        Ok(Some(st))
    }

    /// Waits for the exit at most `limit`.
    pub fn wait_timeout(&mut self, limit: Duration) -> Result<Option<ExitStatus>, DriverError> {
        let end = Instant::now() + limit;
        loop {
            if let Some(st) = self.try_wait()? {
                return Ok(Some(st));
            }
            if Instant::now() >= end {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Stops the driver: [`Driver::terminate`], up to `grace` for it to exit,
    /// then SIGKILL to the group. Returns the exit status.
    pub fn stop(&mut self, grace: Duration) -> Result<ExitStatus, DriverError> {
        if let Some(st) = self.try_wait()? {
            return Ok(st);
        }
        self.terminate();
        if let Some(st) = self.wait_timeout(grace)? {
            return Ok(st);
        }
        tracing::warn!(pid = self.child.id(), command = %self.command, "driver ignored SIGTERM; killing its process group");
        self.signal(Signal::SIGKILL);
        loop {
            if let Some(st) = self.wait_timeout(Duration::from_secs(1))? {
                return Ok(st);
            }
        }
    }
}

impl Drop for Driver {
    /// A driver is never left running: one still alive here is killed with its group.
    fn drop(&mut self) {
        if self.status.is_none() {
            self.signal(Signal::SIGKILL);
            let _ = self.child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(dir: &Path) -> PlantSimConfig {
        let s: crate::scenario::Scenario =
            toml::from_str(include_str!("../../deploy/scenarios/paper-ks2.toml")).expect("paper scenario parses");
        PlantSimConfig {
            rate_hz: 500.0,
            ipc: rtarm_ipc::IpcConfig {
                instance: "driver-unit".into(),
                iceoryx2_root: Some(dir.to_path_buf()),
                iceoryx2_prefix: Some("drvunit_".into()),
                ..Default::default()
            },
            timing: rtarm_ipc::TimingConfig::new(rtarm_ipc::Pacing::Timer, rtarm_ipc::WakeStrategy::Event),
            run: Default::default(),
            realtime: Default::default(),
            watchdog: rtarm_plant_sim::config::WatchdogConfig { deadline_ms: 7.5, latch_after_misses: 3, ..Default::default() },
            initial: s.initial,
            plant: s.plant,
        }
    }

    #[test]
    fn the_driver_sees_the_contract_environment_and_config_file() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = config(dir.path());
        let program = DriverProgram::Shell(
            "echo \"$RTARM_PLANT_CONFIG|$RTARM_INSTANCE|$RTARM_ICEORYX2_ROOT|$RTARM_ICEORYX2_PREFIX|$RTARM_RATE_HZ|\
             $RTARM_WATCHDOG_DEADLINE_MS|$RTARM_WATCHDOG_LATCH_AFTER_MISSES\"; echo to-stderr >&2; \
             test \"$(ps -o pgid= $$ | tr -d ' ')\" = $$ && echo own-group"
                .into(),
        );
        let mut d = Driver::start(&program, &cfg, dir.path(), "plant").unwrap();
        let st = d.wait_timeout(Duration::from_secs(10)).unwrap().expect("exits");
        assert!(st.success(), "{st}: {}", d.log_tail(10));
        let log = std::fs::read_to_string(d.log_path()).unwrap();
        let cfg_path = dir.path().join("plant.toml");
        let root = dir.path().display().to_string();
        assert!(
            log.contains(&format!("{}|driver-unit|{root}/|drvunit_|500|7.5|3", cfg_path.display())),
            "environment: {log}"
        );
        assert!(log.contains("to-stderr"), "stderr goes to the log: {log}");
        assert!(log.contains("own-group"), "own process group: {log}");
        let back = PlantSimConfig::load(&cfg_path).expect("the written config is a valid plant-sim config");
        assert_eq!(back, cfg);
    }

    #[test]
    fn a_driver_started_from_a_real_time_thread_is_a_plain_process() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = config(dir.path());
        let d = dir.path().to_path_buf();
        let policy = std::thread::spawn(move || {
            let r = rtarm_ipc::rt::apply(&rtarm_ipc::RealtimeConfig { lock_memory: false, prefault_stack_kib: 0, ..rtarm_ipc::RealtimeConfig::fifo(10, Some(0)) });
            let program = DriverProgram::Shell("cat /proc/self/stat | cut -d' ' -f41; grep Cpus_allowed_list /proc/self/status".into());
            let mut drv = Driver::start(&program, &cfg, &d, "plain").unwrap();
            drv.wait_timeout(Duration::from_secs(10)).unwrap().expect("exits");
            (r.flags & rtarm_ipc::rt::rt_flags::FIFO != 0, std::fs::read_to_string(drv.log_path()).unwrap())
        })
        .join()
        .unwrap();
        let (was_fifo, log) = policy;
        // Field 41 of /proc/<pid>/stat is the policy: 0 SCHED_OTHER.
        assert_eq!(log.lines().next(), Some("0"), "{log}");
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        let all = if n == 1 { "0".to_string() } else { format!("0-{}", n - 1) };
        assert!(log.contains(&format!("Cpus_allowed_list:\t{all}")), "{log} (starter FIFO: {was_fifo})");
    }

    #[test]
    fn stop_ends_the_whole_group_and_kills_a_driver_that_ignores_sigterm() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = config(dir.path());
        // A polite driver: SIGTERM ends it with its own status.
        let mut d = Driver::start(&DriverProgram::Shell("exec sleep 30".into()), &cfg, dir.path(), "polite").unwrap();
        let t = Instant::now();
        let st = d.stop(Duration::from_secs(5)).unwrap();
        assert!(t.elapsed() < Duration::from_secs(3));
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(st.signal(), Some(Signal::SIGTERM as i32));
        // A driver under a shell that does not exec it: the driver gets SIGTERM,
        // the shell is spared and reports the driver's own status.
        let mut d = Driver::start(
            &DriverProgram::Shell("sh -c 'trap \"exit 0\" TERM; while :; do sleep 0.05; done'; echo after".into()),
            &cfg,
            dir.path(),
            "wrapped",
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let st = d.stop(Duration::from_secs(5)).unwrap();
        assert!(st.success(), "{st}: {}", d.log_tail(5));
        assert!(d.log_tail(5).contains("after"), "the shell went on after the driver stopped");
        // A stubborn one (and its child in the group): SIGKILL after the grace.
        let mut d = Driver::start(
            &DriverProgram::Shell("trap '' TERM; sleep 30 & echo $! > \"$(dirname \"$RTARM_PLANT_CONFIG\")/child.pid\"; wait".into()),
            &cfg,
            dir.path(),
            "stubborn",
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let t = Instant::now();
        let st = d.stop(Duration::from_millis(300)).unwrap();
        assert!(t.elapsed() >= Duration::from_millis(300) && t.elapsed() < Duration::from_secs(3));
        assert_eq!(st.signal(), Some(Signal::SIGKILL as i32));
        let child: i32 =
            std::fs::read_to_string(dir.path().join("child.pid")).ok().and_then(|s| s.trim().parse().ok()).unwrap_or(0);
        assert!(child > 0, "the stubborn driver wrote its child's pid");
        if child > 0 {
            std::thread::sleep(Duration::from_millis(100));
            // Signal 0 only probes whether the pid exists.
            let alive = kill(Pid::from_raw(child), None).is_ok()
                && !std::fs::read_to_string(format!("/proc/{child}/stat")).unwrap_or_default().contains(") Z ");
            assert!(!alive, "the driver's child {child} was killed with the group");
        }
    }
}
