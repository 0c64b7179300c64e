//! Harness of the config-file tests of both binaries (`rtarm-daemon --config
//! FILE`, `rtarm-plant-sim --config FILE`): each test derives an invalid file
//! from the binary's example config (deploy/config/daemon.toml resp.
//! deploy/config/plant-sim.toml) by one textual edit, runs the real binary on
//! it and checks: exit status 1, the message naming the field (its full dotted
//! path), the value and the bound, no panic, nothing left in /dev/shm. Values
//! just inside a bound are checked with `DaemonConfig::parse` resp.
//! `PlantSimConfig::parse` (a valid file would start the binary).
//!
//! The tests of the shared sections (`[ipc]`, `[timing]`, `[run]`,
//! `[realtime]`) are tests/tests/config_file.rs, run for both binaries; those
//! of each binary's own sections are daemon/tests/config_file.rs and
//! plant-sim/tests/config_file.rs.
//!
//! Every assertion message names the binary, so a test looping over
//! [`Binary::ALL`] says which one failed; the methods are `#[track_caller]`,
//! so a failure points at the test's line.

use rtarm_daemon::runtime::DaemonConfig;
use rtarm_ipc::{IpcConfig, RealtimeConfig, RunLimits, TimingConfig};
use rtarm_plant_sim::config::PlantSimConfig;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

const DEPLOYED_ICEORYX2: &str = "/etc/rtarm/iceoryx2.toml";
/// The repository's iceoryx2 config (the one deploy/install.sh installs as /etc/rtarm/iceoryx2.toml).
pub const SHIPPED_ICEORYX2: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/iceoryx2/iceoryx2.toml");

/// One of the two binaries with a config file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Binary {
    Daemon,
    PlantSim,
}

impl Binary {
    pub const ALL: [Binary; 2] = [Binary::Daemon, Binary::PlantSim];

    /// The executable's name, also the prefix of its error messages.
    pub fn name(self) -> &'static str {
        match self {
            Binary::Daemon => "rtarm-daemon",
            Binary::PlantSim => "rtarm-plant-sim",
        }
    }

    /// The example config the tests derive their files from.
    pub fn example(self) -> &'static str {
        match self {
            Binary::Daemon => concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/config/daemon.toml"),
            Binary::PlantSim => concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/config/plant-sim.toml"),
        }
    }

    /// The name of the config file written for a test.
    fn file_name(self) -> &'static str {
        match self {
            Binary::Daemon => "daemon.toml",
            Binary::PlantSim => "plant-sim.toml",
        }
    }

    /// What the binary's error messages call its file: "daemon config {path}" resp. "plant config {path}".
    pub fn config_kind(self) -> &'static str {
        match self {
            Binary::Daemon => "daemon config",
            Binary::PlantSim => "plant config",
        }
    }

    /// The built executable, found as the system tests find it
    /// ([`rtarm_scenario::ipc_run::locate_binary`]: `RTARM_DAEMON_BIN` resp.
    /// `RTARM_PLANT_SIM_BIN`, else next to the test executable). Only the one
    /// binary is looked up: the daemon's own tests need no plant built.
    pub fn path(self) -> &'static Path {
        static DAEMON: OnceLock<PathBuf> = OnceLock::new();
        static PLANT: OnceLock<PathBuf> = OnceLock::new();
        let (cell, var) = match self {
            Binary::Daemon => (&DAEMON, "RTARM_DAEMON_BIN"),
            Binary::PlantSim => (&PLANT, "RTARM_PLANT_SIM_BIN"),
        };
        cell.get_or_init(|| {
            rtarm_scenario::ipc_run::locate_binary(var, self.name()).unwrap_or_else(|e| panic!("{}: {e:#}", self.name()))
        })
    }

    /// Tags of the private domain: (instance prefix, iceoryx2 file prefix).
    fn tags(self) -> (&'static str, &'static str) {
        match self {
            Binary::Daemon => ("dcf", "rtdcf"),
            Binary::PlantSim => ("pcf", "rtpcf"),
        }
    }

    /// The example file made private: a unique instance, the iceoryx2 root
    /// under `root`, the unique file `prefix`, a 200 ms startup timeout and the
    /// shipped iceoryx2 config instead of the deployed one; for the daemon also
    /// CPU 0 and no [checkpoint].
    fn private_text(self, tag: &str, root: &Path, prefix: &str) -> String {
        let text = std::fs::read_to_string(self.example()).unwrap();
        let (instance, _) = self.tags();
        let text = replace_once(
            &text,
            "instance = \"rtarm\"\n",
            &format!("instance = \"{instance}{tag}\"\niceoryx2-root = \"{}\"\niceoryx2-prefix = \"{prefix}\"\n", root.display()),
        );
        let text = replace_once(&text, "startup-timeout-ms = 10000\n", "startup-timeout-ms = 200\n");
        match self {
            Binary::Daemon => {
                // Valid on any machine (the example pins to CPU 1).
                let text = replace_once(&text, "cpu = 1\n", "cpu = 0\n");
                // The installed iceoryx2 config is the repository's (its root and prefix overridden
                // above); the deployed checkpoint directory does not exist here, and the [checkpoint]
                // tests bring their own section.
                let text = replace_once(&text, &format!("iceoryx2-config = \"{DEPLOYED_ICEORYX2}\"\n"), &format!("iceoryx2-config = \"{SHIPPED_ICEORYX2}\"\n"));
                drop_section(self, &text, "[checkpoint]")
            }
            Binary::PlantSim => {
                // The installed iceoryx2 config is the repository's (its root and prefix overridden above).
                // (The plant's example already pins to CPU 0.)
                replace_once(&text, &format!("iceoryx2-config = \"{DEPLOYED_ICEORYX2}\"\n"), &format!("iceoryx2-config = \"{SHIPPED_ICEORYX2}\"\n"))
            }
        }
    }
}

impl std::fmt::Display for Binary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// `text` with exactly one occurrence of `from` replaced.
#[track_caller]
pub fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "expected one {from:?} in:\n{text}");
    text.replacen(from, to, 1)
}

/// The number of CPUs the binaries validate `realtime.cpu` against.
pub fn cpu_count() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `text` without the one section headed `header`, its keys included.
#[track_caller]
fn drop_section(bin: Binary, text: &str, header: &str) -> String {
    let lines: Vec<&str> = text.lines().collect();
    let hits: Vec<usize> = (0..lines.len()).filter(|&i| lines[i] == header).collect();
    assert_eq!(hits.len(), 1, "{bin}: expected one section {header} in:\n{text}");
    let at = hits[0];
    let end = lines[at + 1..].iter().position(|l| l.starts_with('[')).map_or(lines.len(), |p| at + 1 + p);
    lines[..at].iter().chain(&lines[end..]).copied().collect::<Vec<_>>().join("\n") + "\n"
}

/// The example config of `bin` in a fresh directory, with a private iceoryx2
/// domain (root under the directory, a unique prefix and instance) and a
/// 200 ms startup timeout: a file that unexpectedly passes validation ends
/// quickly and meets no other test.
pub struct Case {
    bin: Binary,
    dir: tempfile::TempDir,
    prefix: String,
    /// The config file's text.
    pub text: String,
}

/// A file that passed validation.
#[derive(Debug)]
pub enum Parsed {
    Daemon(Box<DaemonConfig>),
    PlantSim(Box<PlantSimConfig>),
}

impl Parsed {
    pub fn ipc(&self) -> &IpcConfig {
        match self {
            Parsed::Daemon(c) => &c.ipc,
            Parsed::PlantSim(c) => &c.ipc,
        }
    }

    pub fn timing(&self) -> &TimingConfig {
        match self {
            Parsed::Daemon(c) => &c.timing,
            Parsed::PlantSim(c) => &c.timing,
        }
    }

    pub fn run(&self) -> &RunLimits {
        match self {
            Parsed::Daemon(c) => &c.run,
            Parsed::PlantSim(c) => &c.run,
        }
    }

    pub fn realtime(&self) -> &RealtimeConfig {
        match self {
            Parsed::Daemon(c) => &c.realtime,
            Parsed::PlantSim(c) => &c.realtime,
        }
    }
}

impl Case {
    pub fn new(bin: Binary) -> Case {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::SeqCst);
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("iox2");
        std::fs::create_dir_all(&root).unwrap();
        let tag = format!("{}_{n}", std::process::id());
        let prefix = format!("{}{tag}_", bin.tags().1);
        let text = bin.private_text(&tag, &root, &prefix);
        Case { bin, dir, prefix, text }
    }

    pub fn binary(&self) -> Binary {
        self.bin
    }

    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// The same case (directory, domain) with the file's text replaced.
    pub fn with_text(mut self, text: String) -> Case {
        self.text = text;
        self
    }

    /// Replaces the one occurrence of `from`.
    #[track_caller]
    pub fn replace(mut self, from: &str, to: &str) -> Case {
        self.text = replace_once(&self.text, from, to);
        self
    }

    /// Sets `key = value` in the `nth` (0-based) section headed `header`; the key
    /// must occur exactly once there.
    #[track_caller]
    pub fn set_at(mut self, header: &str, nth: usize, key: &str, value: &str) -> Case {
        let bin = self.bin;
        let mut lines: Vec<String> = self.text.lines().map(str::to_string).collect();
        let at = lines.iter().enumerate().filter(|(_, l)| l.as_str() == header).map(|(i, _)| i).nth(nth);
        let at = at.unwrap_or_else(|| panic!("{bin}: no section {header} #{nth} in:\n{}", self.text));
        let end = lines[at + 1..].iter().position(|l| l.starts_with('[')).map_or(lines.len(), |p| at + 1 + p);
        let prefix = format!("{key} = ");
        let hits: Vec<usize> = (at + 1..end).filter(|&i| lines[i].starts_with(&prefix)).collect();
        assert_eq!(hits.len(), 1, "{bin}: expected one {key} in {header} #{nth} of:\n{}", self.text);
        lines[hits[0]] = format!("{key} = {value}");
        self.text = lines.join("\n") + "\n";
        self
    }

    /// Sets `key = value` in the one section headed `header`.
    #[track_caller]
    pub fn set(self, header: &str, key: &str, value: &str) -> Case {
        let sections = self.text.lines().filter(|l| *l == header).count();
        assert_eq!(sections, 1, "{}: expected one section {header} in:\n{}", self.bin, self.text);
        self.set_at(header, 0, key, value)
    }

    /// Removes `key` from the `nth` section headed `header`.
    #[track_caller]
    pub fn unset_at(mut self, header: &str, nth: usize, key: &str) -> Case {
        self = self.set_at(header, nth, key, "@REMOVED@");
        self.text = replace_once(&self.text, &format!("\n{key} = @REMOVED@\n"), "\n");
        self
    }

    /// Removes `key` from the one section headed `header`.
    #[track_caller]
    pub fn unset(mut self, header: &str, key: &str) -> Case {
        self = self.set(header, key, "@REMOVED@");
        self.text = replace_once(&self.text, &format!("\n{key} = @REMOVED@\n"), "\n");
        self
    }

    /// Removes the one section headed `header`, its keys included.
    #[track_caller]
    pub fn drop_section(mut self, header: &str) -> Case {
        self.text = drop_section(self.bin, &self.text, header);
        self
    }

    /// Inserts `line` right after the one line equal to `header`.
    #[track_caller]
    pub fn after(self, header: &str, line: &str) -> Case {
        self.replace(&format!("\n{header}\n"), &format!("\n{header}\n{line}\n"))
    }

    /// Appends `text` (a new section) at the end of the file.
    pub fn append(mut self, text: &str) -> Case {
        self.text.push('\n');
        self.text.push_str(text);
        self.text.push('\n');
        self
    }

    /// Sets the control rate the [timing] bounds are checked against: the
    /// daemon's `controller.rate-hz`, the plant's top-level `rate-hz` (both
    /// 1000.0 in the examples).
    #[track_caller]
    /// Sets the rate; for the plant also a watchdog deadline of two periods
    /// (the least it accepts) when the default 20 ms is below that.
    pub fn rate_hz(self, value: &str) -> Case {
        match self.bin {
            Binary::Daemon => self.set("[controller]", "rate-hz", value),
            Binary::PlantSim => {
                let c = self.replace("rate-hz = 1000.0\n", &format!("rate-hz = {value}\n"));
                let two_periods_ms = 2e3 / value.parse::<f64>().expect("a numeric rate");
                if two_periods_ms > 20.0 {
                    c.append(&format!("[watchdog]\ndeadline-ms = {two_periods_ms:?}\n"))
                } else {
                    c
                }
            }
        }
    }

    pub fn write(&self) -> PathBuf {
        let path = self.dir().join(self.bin.file_name());
        std::fs::write(&path, &self.text).unwrap();
        path
    }

    /// Runs the binary on the file: exit status 1, no panic, no residue; returns (path, stderr).
    #[track_caller]
    pub fn run(&self) -> (String, String) {
        let bin = self.bin;
        let path = self.write();
        let out = Command::new(bin.path()).arg("--config").arg(&path).env_remove("RUST_LOG").output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!stderr.contains("panicked"), "{bin}: {stderr}");
        let residue: Vec<_> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&self.prefix))
            .map(|e| e.path())
            .collect();
        assert!(residue.is_empty(), "{bin}: {residue:?}");
        assert_eq!(out.status.code(), Some(1), "{bin}: exit status; stderr:\n{stderr}\nconfig:\n{}", self.text);
        (path.display().to_string(), stderr)
    }

    /// The file is refused by validation with exactly `message` (field = value ...: bound).
    #[track_caller]
    pub fn rejects(self, message: &str) {
        self.rejects_starting(&format!("{message}\n"));
    }

    /// The file is refused by validation with a message starting with `start`.
    #[track_caller]
    pub fn rejects_starting(self, start: &str) {
        let bin = self.bin;
        let (path, stderr) = self.run();
        let want = format!("{bin}: error: {} {path}: {start}", bin.config_kind());
        assert!(stderr.contains(&want), "{bin}: expected {want:?} in:\n{stderr}");
    }

    /// The file is refused by the TOML/serde stage with all of `fragments` in the message.
    #[track_caller]
    pub fn malformed(self, fragments: &[&str]) {
        let bin = self.bin;
        let (path, stderr) = self.run();
        let want = format!("{bin}: error: {} {path} is malformed: TOML parse error", bin.config_kind());
        assert!(stderr.contains(&want), "{bin}: expected {want:?} in:\n{stderr}");
        for f in fragments {
            assert!(stderr.contains(f), "{bin}: expected {f:?} in:\n{stderr}");
        }
    }

    /// The file passes validation (either binary).
    #[track_caller]
    pub fn accepted(self) -> Parsed {
        match self.bin {
            Binary::Daemon => Parsed::Daemon(Box::new(self.accepted_daemon())),
            Binary::PlantSim => Parsed::PlantSim(Box::new(self.accepted_plant())),
        }
    }

    /// The daemon's file passes validation.
    #[track_caller]
    pub fn accepted_daemon(self) -> DaemonConfig {
        assert_eq!(self.bin, Binary::Daemon, "accepted_daemon on a {} case", self.bin);
        DaemonConfig::parse(&self.text, "test").unwrap_or_else(|e| panic!("{}: {e}\nconfig:\n{}", self.bin, self.text))
    }

    /// The plant's file passes validation.
    #[track_caller]
    pub fn accepted_plant(self) -> PlantSimConfig {
        assert_eq!(self.bin, Binary::PlantSim, "accepted_plant on a {} case", self.bin);
        PlantSimConfig::parse(&self.text, "test").unwrap_or_else(|e| panic!("{}: {e}\nconfig:\n{}", self.bin, self.text))
    }
}
