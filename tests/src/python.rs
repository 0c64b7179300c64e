//! The Python environment of the system tests and the Python plant driver
//! (`drivers/python/rtarm_plant.py`) as a process.
//!
//! [`python`] returns an interpreter that has `drivers/python/requirements.txt`
//! (the driver's packages) and `tests/python/requirements.txt` (the tests' own:
//! Pinocchio and example-robot-data for `tests/tests/model_pinocchio.rs`, mcap
//! and mcap-ros2-support for `tests/tests/mcap_reader.rs`)
//! installed: a venv under the workspace's target directory
//! (`<target>/python-venv`), built once with `python3 -m venv` and `pip install
//! -r` and reused afterwards (rebuilt when either requirements file changes). Test
//! processes and threads that ask at the same time are serialised by a lock file
//! (`flock`); the venv is built in a temporary directory and renamed into place,
//! so a half-built one is never used. A failure (no python3, no venv module, pip
//! without network) panics with the command's output: the tests that need the
//! peer fail, they are never skipped.

use crate::{Domain, Proc, Recorded};
use nix::errno::Errno;
use nix::fcntl::{Flock, FlockArg};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The workspace root (the parent of this crate's manifest directory).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ has a parent").to_path_buf()
}

/// `drivers/python/rtarm_plant.py`.
pub fn driver_script() -> PathBuf {
    workspace_root().join("drivers/python/rtarm_plant.py")
}

/// `drivers/python/requirements.txt`.
pub fn requirements() -> PathBuf {
    workspace_root().join("drivers/python/requirements.txt")
}

/// The workspace's target directory, found from the test executable's path
/// (`<target>/<profile>/deps/<test>`), as `locate_binaries` finds the binaries;
/// `CARGO_TARGET_DIR`, then `<workspace>/target` otherwise.
pub fn target_dir() -> PathBuf {
    if let Ok(exe) = std::env::current_exe() {
        let deps = exe.parent();
        if let Some(target) = deps.filter(|d| d.ends_with("deps")).and_then(Path::parent).and_then(Path::parent) {
            return target.to_path_buf();
        }
    }
    std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| workspace_root().join("target"))
}

/// `tests/python/requirements.txt`: what the tests need beyond the driver.
pub fn test_requirements() -> PathBuf {
    workspace_root().join("tests/python/requirements.txt")
}

/// The interpreter of the test venv, built on first use (see the module docs).
/// Base interpreter: `$RTARM_PYTHON3`, default `python3` from `PATH`.
pub fn python() -> PathBuf {
    static VENV: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match VENV.get_or_init(|| ensure_venv(&target_dir())) {
        Ok(p) => p.clone(),
        Err(e) => panic!("the Python environment of the tests could not be set up:\n{e}"),
    }
}

fn run(cmd: &mut Command) -> Result<String, String> {
    let shown = format!("{cmd:?}");
    let out = cmd.output().map_err(|e| format!("cannot run {shown}: {e}"))?;
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    if out.status.success() {
        Ok(text)
    } else {
        Err(format!("{shown} failed ({}):\n{text}", out.status))
    }
}

/// Holds an exclusive `flock` on a file until dropped.
struct FileLock {
    _lock: Flock<std::fs::File>,
}

impl FileLock {
    fn acquire(path: &Path) -> Result<Self, String> {
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(path)
            .map_err(|e| format!("cannot open the lock file {}: {e}", path.display()))?;
        loop {
            match Flock::lock(f, FlockArg::LockExclusive) {
                Ok(lock) => return Ok(FileLock { _lock: lock }),
                Err((back, Errno::EINTR)) => f = back,
                Err((_, e)) => return Err(format!("cannot lock {}: {}", path.display(), std::io::Error::from(e))),
            }
        }
    }
}

/// Name of the file in the venv that records the requirements it was built from.
const MARKER: &str = "rtarm-requirements.txt";

fn ensure_venv(target: &Path) -> Result<PathBuf, String> {
    let read = |p: PathBuf| std::fs::read_to_string(&p).map_err(|e| format!("cannot read {}: {e}", p.display()));
    let reqs = read(requirements())? + &read(test_requirements())?;
    std::fs::create_dir_all(target).map_err(|e| format!("cannot create {}: {e}", target.display()))?;
    let venv = target.join("python-venv");
    let interpreter = venv.join("bin/python");
    let _lock = FileLock::acquire(&target.join("python-venv.lock"))?;
    if interpreter.is_file() && std::fs::read_to_string(venv.join(MARKER)).is_ok_and(|m| m == reqs) {
        return Ok(interpreter);
    }
    // Build it beside the final place, then rename: the venv appears complete or not at all.
    let tmp = target.join(format!("python-venv.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let base = std::env::var_os("RTARM_PYTHON3").unwrap_or_else(|| "python3".into());
    let mut log = run(Command::new(&base).arg("-m").arg("venv").arg(&tmp)).map_err(|e| {
        format!("{e}\n(a Python 3.8+ with the venv module is needed: e.g. apt-get install python3-venv)")
    })?;
    log += &run(Command::new(tmp.join("bin/python"))
        .args(["-m", "pip", "install", "--disable-pip-version-check", "--no-input", "-r"])
        .arg(requirements())
        .arg("-r")
        .arg(test_requirements()))?;
    // The environment must do what the tests need: import the binding and the driver.
    let check = format!(
        "import sys; sys.path.insert(0, {:?}); import iceoryx2, rtarm_plant, pinocchio, mcap, mcap_ros2.decoder, zenoh; print('iceoryx2, rtarm_plant, pinocchio, mcap and zenoh import')",
        driver_script().parent().unwrap().display().to_string()
    );
    log += &run(Command::new(tmp.join("bin/python")).env("PYTHONDONTWRITEBYTECODE", "1").arg("-c").arg(&check))?;
    std::fs::write(tmp.join(MARKER), &reqs).map_err(|e| format!("cannot write the venv marker: {e}"))?;
    if venv.exists() {
        std::fs::remove_dir_all(&venv).map_err(|e| format!("cannot remove the old {}: {e}", venv.display()))?;
    }
    std::fs::rename(&tmp, &venv).map_err(|e| format!("cannot move {} to {}: {e}", tmp.display(), venv.display()))?;
    eprintln!("python venv built at {}:\n{}", venv.display(), log.lines().last().unwrap_or(""));
    Ok(interpreter)
}

/// The shell command line (for `sh -c`, the driver launch contract) that starts
/// the Python driver with the venv's interpreter on `$RTARM_PLANT_CONFIG`,
/// followed by `extra` (e.g. `--misbehave slow-reply`).
pub fn driver_command(extra: &str) -> String {
    let quote = |p: &Path| format!("'{}'", p.display().to_string().replace('\'', "'\\''"));
    let cmd = format!("{} {} --config \"$RTARM_PLANT_CONFIG\"", quote(&python()), quote(&driver_script()));
    if extra.is_empty() {
        cmd
    } else {
        format!("{cmd} {extra}")
    }
}

/// Writes `config` as TOML into the domain's work directory and starts the
/// Python plant driver on it (`python rtarm_plant.py --config FILE ARGS`), its
/// stderr captured to `<name>.log`.
pub fn spawn_python_plant(d: &Domain, name: &str, config: &impl serde::Serialize, args: &[&str]) -> Proc {
    let cfg_path = d.work.path().join(format!("{name}.toml"));
    std::fs::write(&cfg_path, toml::to_string(config).expect("config serialises")).unwrap();
    spawn_python_plant_file(d, name, &cfg_path, args)
}

/// As [`spawn_python_plant`] with a config file that already exists.
pub fn spawn_python_plant_file(d: &Domain, name: &str, cfg_path: &Path, args: &[&str]) -> Proc {
    let log = d.work.path().join(format!("{name}.log"));
    let py = python();
    let child = Command::new(&py)
        .arg(driver_script())
        .arg("--config")
        .arg(cfg_path)
        .args(args)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {} {}: {e}", py.display(), driver_script().display()));
    Proc { child, log }
}

/// [`crate::record_run`] with the Python driver as the plant (started with
/// `plant_args`); 20 s of telemetry silence at most.
pub fn record_python_run(
    d: &Domain,
    daemon_cfg: &rtarm_daemon::runtime::DaemonConfig,
    plant_cfg: &rtarm_plant_sim::config::PlantSimConfig,
    plant_args: &[&str],
) -> Recorded {
    crate::record_run_with(d, daemon_cfg, &[], std::time::Duration::from_secs(20), || {
        spawn_python_plant(d, "plant", plant_cfg, plant_args)
    })
}
