//! The systemd deployment in deploy/: the units pass `systemd-analyze verify`
//! (ExecStart= pointed at the built binaries in a temporary copy), carry the
//! settings the real-time loop and the shared memory need and agree with the
//! deployed configs, their system-call filter admits every call the binaries
//! make (traced with strace), and deploy/install.sh is idempotent.

use nix::sys::resource::{getrlimit, rlim_t, Resource, RLIM_INFINITY};
use rtarm_daemon::runtime::DaemonConfig;
use rtarm_plant_sim::config::PlantSimConfig;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

const DEPLOY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy");
const UNITS: [&str; 5] = ["rtarm-daemon.service", "rtarm-plant-sim.service", "rtarm-record.service", "rtarm-bridge.service", "rtarm.target"];

/// A unit file as (section, key, value) triples, in order; comments and blank lines dropped.
fn parse_unit(text: &str) -> Vec<(String, String, String)> {
    let mut section = String::new();
    let mut out = Vec::new();
    for line in text.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        if let Some(s) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = s.to_string();
            continue;
        }
        let (k, v) = line.split_once('=').unwrap_or_else(|| panic!("not key=value: {line:?}"));
        out.push((section.clone(), k.trim().to_string(), v.trim().to_string()));
    }
    out
}

struct Unit {
    name: &'static str,
    entries: Vec<(String, String, String)>,
}

impl Unit {
    fn load(name: &'static str) -> Unit {
        let text = std::fs::read_to_string(Path::new(DEPLOY).join("systemd").join(name)).unwrap();
        Unit { name, entries: parse_unit(&text) }
    }

    /// Every value of `key` in `section`.
    fn all(&self, section: &str, key: &str) -> Vec<&str> {
        self.entries.iter().filter(|(s, k, _)| s == section && k == key).map(|(_, _, v)| v.as_str()).collect()
    }

    /// The one value of `key` in `section`.
    fn get(&self, section: &str, key: &str) -> &str {
        match self.all(section, key).as_slice() {
            [v] => v,
            other => panic!("{}: expected one [{section}] {key}=, found {other:?}", self.name),
        }
    }

    fn has(&self, key: &str) -> bool {
        self.entries.iter().any(|(_, k, _)| k == key)
    }

    fn expect(&self, section: &str, key: &str, value: &str) {
        assert_eq!(self.get(section, key), value, "{}: [{section}] {key}=", self.name);
    }
}

/// systemd's time span syntax as used here: "5s", "500ms", "2min", "30".
fn seconds(span: &str) -> f64 {
    let (num, unit) = span.split_at(span.find(|c: char| !c.is_ascii_digit() && c != '.').unwrap_or(span.len()));
    let n: f64 = num.parse().unwrap_or_else(|_| panic!("time span {span:?}"));
    n * match unit {
        "" | "s" | "sec" => 1.0,
        "ms" | "msec" => 1e-3,
        "min" | "m" => 60.0,
        other => panic!("time unit {other:?} in {span:?}"),
    }
}

fn deployed_configs() -> (DaemonConfig, PlantSimConfig, tempfile::TempDir) {
    // The installed paths replaced by the repository's iceoryx2 config and a
    // temporary state directory (see deploy_configs.rs).
    let state = tempfile::tempdir().unwrap();
    let local = format!("iceoryx2-config = \"{DEPLOY}/iceoryx2/iceoryx2.toml\"");
    let d = std::fs::read_to_string(format!("{DEPLOY}/config/daemon.toml"))
        .unwrap()
        .replace("iceoryx2-config = \"/etc/rtarm/iceoryx2.toml\"", &local)
        .replace("\"/var/lib/rtarm/estimate.ckpt\"", &format!("\"{}/estimate.ckpt\"", state.path().display()));
    let p = std::fs::read_to_string(format!("{DEPLOY}/config/plant-sim.toml"))
        .unwrap()
        .replace("iceoryx2-config = \"/etc/rtarm/iceoryx2.toml\"", &local);
    (DaemonConfig::parse(&d, "daemon.toml").unwrap(), PlantSimConfig::parse(&p, "plant-sim.toml").unwrap(), state)
}

#[test]
fn units_carry_the_real_time_and_shared_memory_settings_and_match_the_configs() {
    let (dc, pc, _state) = deployed_configs();
    let daemon = Unit::load("rtarm-daemon.service");
    let plant = Unit::load("rtarm-plant-sim.service");
    let daemon_text = std::fs::read_to_string(format!("{DEPLOY}/config/daemon.toml")).unwrap();
    for (u, cpu, priority, exec) in [
        (&daemon, dc.realtime.cpu, dc.realtime.priority, "/usr/local/bin/rtarm-daemon --config /etc/rtarm/daemon.toml"),
        (&plant, pc.realtime.cpu, pc.realtime.priority, "/usr/local/bin/rtarm-plant-sim --config /etc/rtarm/plant-sim.toml"),
    ] {
        let s = "Service";
        u.expect(s, "Type", "notify");
        u.expect(s, "NotifyAccess", "main");
        u.expect(s, "ExecStart", exec);
        u.expect(s, "User", "rtarm");
        u.expect(s, "Group", "rtarm");
        u.expect(s, "Restart", "on-failure");
        assert!(seconds(u.get(s, "RestartSec")) >= 1.0, "{}", u.name);
        assert!(u.get("Unit", "StartLimitBurst").parse::<u32>().unwrap() >= 5, "{}", u.name);
        assert!(seconds(u.get("Unit", "StartLimitIntervalSec")) > 0.0, "{}", u.name);
        // The unit's scheduling is the config's: systemd starts the process as
        // the config's real-time setup will make its loop thread.
        assert_eq!(u.get(s, "CPUAffinity"), cpu.expect("deployed configs pin the loop").to_string(), "{}: CPUAffinity = [realtime] cpu", u.name);
        u.expect(s, "CPUSchedulingPolicy", "fifo");
        assert_eq!(dc.realtime.policy, rtarm_ipc::SchedPolicy::Fifo);
        u.expect(s, "CPUSchedulingPriority", &priority.to_string());
        assert!(u.get(s, "LimitRTPRIO").parse::<u32>().unwrap() >= priority, "{}: LimitRTPRIO >= [realtime] priority", u.name);
        u.expect(s, "LimitMEMLOCK", "infinity");
        // One iceoryx2 root for both units, under /run/rtarm, never removed by
        // the stop of either.
        u.expect(s, "RuntimeDirectory", "rtarm");
        u.expect(s, "RuntimeDirectoryPreserve", "yes");
        // Nothing that hides or deletes the shared memory, or forbids SCHED_FIFO.
        for forbidden in ["PrivateDevices", "RemoveIPC", "DynamicUser", "RestrictRealtime", "PrivateNetwork", "PrivateIPC"] {
            assert!(!u.has(forbidden), "{}: {forbidden}= breaks the shared memory or the real-time setup", u.name);
        }
        assert!(seconds(u.get(s, "TimeoutStopSec")) >= 5.0, "{}", u.name);
        u.expect("Unit", "PartOf", "rtarm.target");
        let wanted: BTreeSet<&str> = u.get("Install", "WantedBy").split_whitespace().collect();
        assert_eq!(wanted, BTreeSet::from(["multi-user.target", "rtarm.target"]), "{}", u.name);
    }
    // PrivateTmp= is safe only because the iceoryx2 root is not under /tmp.
    let effective = rtarm_ipc::ports::iceoryx2_config(&dc.ipc).unwrap();
    let root = format!("{}", effective.global.root_path());
    assert!(root.starts_with("/run/rtarm/"), "iceoryx2 root {root} is under RuntimeDirectory=rtarm");
    assert_eq!(daemon.get("Service", "PrivateTmp"), "yes");
    // The daemon's checkpoint lives in its StateDirectory.
    daemon.expect("Service", "StateDirectory", "rtarm");
    assert!(daemon_text.contains("path = \"/var/lib/rtarm/estimate.ckpt\""), "deployed [checkpoint] path under /var/lib/rtarm");
    assert!(dc.checkpoint.is_some());
    // Start-up: the plant is ready once it serves and comes first; the daemon
    // waits for a plant at most startup-timeout-ms, well inside its start timeout.
    plant.expect("Unit", "Before", "rtarm-daemon.service");
    assert!(daemon.all("Unit", "After").is_empty() && daemon.all("Unit", "Wants").is_empty(), "the daemon's unit names no plant");
    assert!(seconds(daemon.get("Service", "TimeoutStartSec")) > dc.timing.startup_timeout_ms as f64 / 1e3);
    // Watchdog: above twice the longest gap between two passes of each loop
    // (the daemon's hold loop: peer-timeout-ms; the plant: its watchdog deadline).
    assert!(seconds(daemon.get("Service", "WatchdogSec")) > 2.0 * dc.timing.peer_timeout_ms as f64 / 1e3);
    assert!(seconds(plant.get("Service", "WatchdogSec")) > 2.0 * pc.watchdog.deadline_ms / 1e3);
    // The deployed daemon outlives its plant: it holds and re-syncs (tests/tests/plant_restart.rs).
    assert_eq!(dc.on_plant_shutdown, rtarm_daemon::runtime::PlantShutdownPolicy::Hold);
    // A clean exit without a stop request (the peer stopped) restarts.
    daemon.expect("Service", "RestartForceExitStatus", "0");
    plant.expect("Service", "RestartForceExitStatus", "0");
    // The dedicated user.
    let sysusers = std::fs::read_to_string(format!("{DEPLOY}/sysusers.d/rtarm.conf")).unwrap();
    assert!(sysusers.lines().any(|l| l.split_whitespace().take(2).eq(["u", "rtarm"])), "{sysusers}");
    let target = Unit::load("rtarm.target");
    assert!(!target.get("Unit", "Description").is_empty());
}

/// systemd-analyze from PATH or /usr/bin; a prerequisite (.ci/run installs it): its absence fails the test.
fn systemd_analyze() -> PathBuf {
    let candidates = std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).map(|d| d.join("systemd-analyze")).collect::<Vec<_>>())
        .unwrap_or_default();
    candidates.into_iter().chain([PathBuf::from("/usr/bin/systemd-analyze")]).find(|p| p.is_file()).unwrap_or_else(|| {
        panic!("systemd-analyze is not in PATH or /usr/bin: install the Debian package systemd (apt-get install systemd), as .ci/run does")
    })
}

/// A tool at a fixed path, which the test needs; `package` is the Debian package that ships it.
fn require_tool(path: &str, package: &str) {
    assert!(Path::new(path).is_file(), "{path} is missing: install the Debian package {package} (apt-get install {package})");
}

/// The rtarm launcher next to the daemon, where `cargo test --workspace` builds it.
fn require_launcher_binary(daemon_bin: &Path) {
    let rtarm = daemon_bin.with_file_name("rtarm");
    assert!(
        rtarm.is_file(),
        "the rtarm launcher binary is not built at {}: build it with `cargo build --release -p rtarm-launcher` \
         (`cargo test --workspace --release` builds it)",
        rtarm.display()
    );
}

fn user_exists(name: &str) -> bool {
    Command::new("getent").args(["passwd", name]).output().is_ok_and(|o| o.status.success())
}

/// CAP_SYS_RESOURCE, capability number 24 (linux/capability.h).
const CAP_SYS_RESOURCE: u32 = 24;

/// Whether this process holds capability `cap` in its effective set (/proc/self/status CapEff).
fn effective_capability(cap: u32) -> bool {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let hex = status.lines().find_map(|l| l.strip_prefix("CapEff:")).expect("CapEff in /proc/self/status").trim();
    u64::from_str_radix(hex, 16).unwrap() & (1 << cap) != 0
}

/// (soft, hard) of this process's RLIMIT_RTPRIO and RLIMIT_MEMLOCK.
fn rtprio_and_memlock_limits() -> [(rlim_t, rlim_t); 2] {
    [Resource::RLIMIT_RTPRIO, Resource::RLIMIT_MEMLOCK]
        .map(|res| getrlimit(res).unwrap_or_else(|e| panic!("getrlimit: {}", std::io::Error::from(e))))
}

#[test]
fn units_pass_systemd_analyze_verify() {
    let analyze = systemd_analyze();
    let (daemon_bin, plant_bin) = rtarm_scenario::ipc_run::locate_binaries().expect("binaries are built");
    let dir = tempfile::tempdir().unwrap();
    // `verify` checks that ExecStart= is executable: point it at the built
    // binaries. It does not look the user up (systemd 252); where it might and
    // rtarm does not exist, verify the copy as root and say so.
    let substitute_user = !user_exists("rtarm");
    let mut files = Vec::new();
    for name in UNITS {
        let mut text = std::fs::read_to_string(Path::new(DEPLOY).join("systemd").join(name)).unwrap();
        text = text
            .replace("ExecStart=/usr/local/bin/rtarm-daemon ", &format!("ExecStart={} ", daemon_bin.display()))
            .replace("ExecStart=/usr/local/bin/rtarm-plant-sim ", &format!("ExecStart={} ", plant_bin.display()))
            .replace("ExecStart=/usr/local/bin/rtarm ", &format!("ExecStart={} ", daemon_bin.with_file_name("rtarm").display()))
            .replace("ExecStart=/usr/local/bin/rtarm-bridge ", &format!("ExecStart={} ", daemon_bin.with_file_name("rtarm-bridge").display()));
        if substitute_user {
            text = text.replace("User=rtarm\n", "User=root\n").replace("Group=rtarm\n", "Group=root\n");
        }
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        files.push(path);
    }
    let out = Command::new(&analyze).arg("verify").arg("--man=no").args(&files).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    eprintln!(
        "{} verify --man=no {:?} (User=/Group= {}): exit {}, output:\n{text}",
        analyze.display(),
        UNITS,
        if substitute_user { "rtarm replaced by root: no user rtarm here" } else { "rtarm" },
        out.status
    );
    let ours: Vec<&str> =
        text.lines().filter(|l| UNITS.iter().any(|u| l.contains(u)) || l.contains(&*dir.path().to_string_lossy())).collect();
    assert!(ours.is_empty(), "systemd-analyze verify complains about our units:\n{}", ours.join("\n"));
    assert!(out.status.success(), "systemd-analyze verify failed:\n{text}");

    // The hardening as systemd rates it (offline): "OK" or better.
    for name in ["rtarm-daemon.service", "rtarm-plant-sim.service", "rtarm-record.service", "rtarm-bridge.service"] {
        let out = Command::new(&analyze).args(["security", "--offline=yes", "--no-pager"]).arg(dir.path().join(name)).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
        let line = text.lines().find(|l| l.contains("Overall exposure level")).unwrap_or_else(|| {
            panic!("systemd-analyze security --offline gave no rating for {name} (needs systemd >= 250):\n{text}")
        });
        eprintln!("{}", line.trim());
        let score: f64 = line.split(':').nth(1).and_then(|r| r.split_whitespace().next()).and_then(|v| v.parse().ok()).unwrap();
        assert!(score <= 2.5, "{name}: exposure {score} (was 1.7-1.8 when written): {line}");
    }
}

// ---- the system-call filter against the calls the binaries really make --------------

/// `@system-service` expanded: every system call name in the set and its nested sets.
fn syscall_set(analyze: &Path, set: &str, out: &mut BTreeSet<String>) {
    let text = Command::new(analyze).args(["syscall-filter", set]).output().unwrap();
    let text = String::from_utf8_lossy(&text.stdout).into_owned();
    for line in text.lines().skip(1) {
        let item = line.trim();
        if item.is_empty() || item.starts_with('#') {
            continue;
        }
        if item.starts_with('@') {
            syscall_set(analyze, item, out);
        } else {
            out.insert(item.to_string());
        }
    }
}

/// System calls named in an `strace -f` log, and the address families of its `socket` calls.
fn traced_calls(log: &str) -> (BTreeSet<String>, BTreeSet<String>) {
    let mut calls = BTreeSet::new();
    let mut families = BTreeSet::new();
    for line in log.lines() {
        // "PID name(args...) = ret", "PID <... name resumed> ...", "PID +++ exited ..."
        let rest = line.split_once(' ').map_or(line, |(_, r)| r).trim_start();
        let name: String = if let Some(r) = rest.strip_prefix("<... ") {
            r.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect()
        } else {
            let n: String = rest.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
            if !rest[n.len()..].starts_with('(') {
                continue;
            }
            n
        };
        if name.is_empty() {
            continue;
        }
        if name == "socket" {
            if let Some(args) = rest.strip_prefix("socket(") {
                families.insert(args.split(',').next().unwrap_or("").to_string());
            }
        }
        calls.insert(name);
    }
    (calls, families)
}

#[test]
fn the_system_call_filter_admits_every_call_of_a_deployed_run() {
    let analyze = systemd_analyze();
    require_tool("/usr/bin/strace", "strace");
    let mut allowed = BTreeSet::new();
    syscall_set(&analyze, "@system-service", &mut allowed);
    assert!(allowed.contains("mlockall") && allowed.contains("sched_setscheduler") && allowed.len() > 200);
    for name in ["rtarm-daemon.service", "rtarm-plant-sim.service"] {
        let u = Unit::load(name);
        assert_eq!(u.all("Service", "SystemCallFilter"), ["@system-service"], "{name}: this test checks exactly that filter");
        u.expect("Service", "RestrictAddressFamilies", "AF_UNIX");
    }

    // The deployed configs in a private domain, with the deployed real-time
    // setup, a checkpoint, the service-manager notifier and its watchdog on.
    let d = rtarm_system_tests::Domain::new("deploy_syscalls");
    let (mut dc, mut pc, _state) = deployed_configs();
    for ipc in [&mut dc.ipc, &mut pc.ipc] {
        ipc.instance = d.instance.clone();
        ipc.iceoryx2_root = Some(d.root.path().to_path_buf());
        ipc.iceoryx2_prefix = Some(d.prefix.clone());
    }
    let two_cpus = std::thread::available_parallelism().map_or(1, |n| n.get()) >= 2;
    if !two_cpus {
        dc.realtime.cpu = Some(0);
    }
    if let Some(c) = &mut dc.checkpoint {
        c.interval_s = 0.2;
    }
    dc.run.ticks = Some(1500);
    pc.run.ticks = Some(1500);
    let (daemon_bin, plant_bin) = rtarm_scenario::ipc_run::locate_binaries().expect("binaries are built");
    let sock_path = d.work.path().join("notify.sock");
    let sock = std::os::unix::net::UnixDatagram::bind(&sock_path).unwrap();
    let mut procs = Vec::new();
    for (name, bin, cfg) in [("plant", &plant_bin, toml::to_string(&pc).unwrap()), ("daemon", &daemon_bin, toml::to_string(&dc).unwrap())] {
        let cfg_path = d.work.path().join(format!("{name}.toml"));
        std::fs::write(&cfg_path, cfg).unwrap();
        let trace = d.work.path().join(format!("{name}.strace"));
        let child = Command::new("/usr/bin/strace")
            .args(["-f", "-qq", "-o"])
            .arg(&trace)
            .arg(bin)
            .arg("--config")
            .arg(&cfg_path)
            .env("NOTIFY_SOCKET", &sock_path)
            .env("WATCHDOG_USEC", "5000000")
            .env("RUST_LOG", "info")
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(d.work.path().join(format!("{name}.log"))).unwrap())
            .spawn()
            .unwrap();
        procs.push((name, rtarm_system_tests::Proc { child, log: d.work.path().join(format!("{name}.log")) }, trace));
    }
    let mut used = BTreeSet::new();
    let mut families = BTreeSet::new();
    for (name, mut p, trace) in procs.into_iter().rev() {
        let st = p.wait(std::time::Duration::from_secs(60));
        assert!(st.success(), "{name} {st}:\n{}", p.log_text());
        let (c, f) = traced_calls(&std::fs::read_to_string(&trace).unwrap());
        assert!(c.contains("clock_nanosleep") || c.contains("futex"), "{name}: the trace parsed ({} calls)", c.len());
        used.extend(c);
        families.extend(f);
    }
    drop(sock);
    // execve is the traced start itself (systemd does it before the filter applies).
    let refused: Vec<&String> = used.iter().filter(|c| !allowed.contains(*c)).collect();
    eprintln!("{} distinct system calls traced: {used:?}; socket families {families:?}", used.len());
    assert!(refused.is_empty(), "calls outside SystemCallFilter=@system-service: {refused:?}");
    assert!(families.iter().all(|f| f == "AF_UNIX"), "socket families {families:?} outside RestrictAddressFamilies=AF_UNIX");
    for must in ["mlockall", "sched_setscheduler", "sched_setaffinity", "clock_nanosleep", "sendto", "rename"] {
        assert!(used.contains(must) || (must == "sendto" && used.contains("sendmsg")) || (must == "rename" && used.contains("renameat2")), "{must} was not exercised: {used:?}");
    }
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

// ---- deploy/install.sh ----------------------------------------------------------------

fn install(args: &[&str]) -> (bool, String) {
    let (daemon_bin, _) = rtarm_scenario::ipc_run::locate_binaries().expect("binaries are built");
    let from = daemon_bin.parent().unwrap();
    let out = Command::new("bash").arg(format!("{DEPLOY}/install.sh")).arg("--from").arg(from).args(args).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

/// The files under `base`, as paths relative to it.
fn files_under(base: &Path) -> BTreeSet<PathBuf> {
    fn walk(base: &Path, dir: &Path, out: &mut BTreeSet<PathBuf>) {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                if e.path().is_dir() {
                    walk(base, &e.path(), out);
                } else {
                    out.insert(e.path().strip_prefix(base).unwrap().to_path_buf());
                }
            }
        }
    }
    let mut out = BTreeSet::new();
    walk(base, base, &mut out);
    out
}

#[test]
fn install_sh_is_idempotent_keeps_edited_configs_and_enables_nothing() {
    let (daemon_bin, _) = rtarm_scenario::ipc_run::locate_binaries().expect("binaries are built");
    require_launcher_binary(&daemon_bin);
    let root = tempfile::tempdir().unwrap();
    let dest = root.path().to_str().unwrap();

    // --dry-run touches nothing.
    let (ok, out) = install(&["--destdir", dest, "--dry-run"]);
    assert!(ok, "{out}");
    assert!(files_under(root.path()).is_empty(), "dry run wrote files:\n{out}");
    assert!(out.contains("+ install -D -m 0755"), "{out}");

    let (ok, out) = install(&["--destdir", dest]);
    assert!(ok, "{out}");
    let want: BTreeSet<PathBuf> = [
        "usr/local/bin/rtarm-daemon",
        "usr/local/bin/rtarm-plant-sim",
        "usr/local/bin/rtarm",
        "usr/local/bin/rtarm-bridge",
        "etc/rtarm/daemon.toml",
        "etc/rtarm/plant-sim.toml",
        "etc/rtarm/iceoryx2.toml",
        "etc/systemd/system/rtarm-daemon.service",
        "etc/systemd/system/rtarm-plant-sim.service",
        "etc/systemd/system/rtarm-record.service",
        "etc/systemd/system/rtarm-bridge.service",
        "etc/systemd/system/rtarm.target",
        "etc/sysusers.d/rtarm.conf",
    ]
    .into_iter()
    .map(PathBuf::from)
    .collect();
    assert_eq!(files_under(root.path()), want, "{out}");
    assert!(!out.contains("+ systemctl") && !out.contains("+ systemd-sysusers"), "a staged install touches no live system:\n{out}");
    for (src, dst) in [("systemd/rtarm-daemon.service", "etc/systemd/system/rtarm-daemon.service"), ("config/daemon.toml", "etc/rtarm/daemon.toml")] {
        assert_eq!(std::fs::read(format!("{DEPLOY}/{src}")).unwrap(), std::fs::read(root.path().join(dst)).unwrap(), "{dst}");
    }

    // The iceoryx2 config gets a per-install random prefix (rtarm_<16 hex>_), mode 0640, and
    // is otherwise the shipped one: another user cannot predict the domain's file names.
    let installed = std::fs::read_to_string(root.path().join("etc/rtarm/iceoryx2.toml")).unwrap();
    let line = installed.lines().find(|l| l.starts_with("prefix = ")).expect("a prefix line");
    let hex = line.strip_prefix("prefix = \"rtarm_").and_then(|r| r.strip_suffix("_\"")).unwrap_or_else(|| panic!("{line}"));
    assert!(hex.len() == 16 && hex.chars().all(|c| c.is_ascii_hexdigit()), "{line}");
    let shipped = std::fs::read_to_string(format!("{DEPLOY}/iceoryx2/iceoryx2.toml")).unwrap();
    assert_eq!(installed.replace(line, "prefix = \"rtarm_\""), shipped);
    use std::os::unix::fs::PermissionsExt;
    assert_eq!(std::fs::metadata(root.path().join("etc/rtarm/iceoryx2.toml")).unwrap().permissions().mode() & 0o777, 0o640);
    let other = tempfile::tempdir().unwrap();
    let (ok, out) = install(&["--destdir", other.path().to_str().unwrap()]);
    assert!(ok, "{out}");
    let second = std::fs::read_to_string(other.path().join("etc/rtarm/iceoryx2.toml")).unwrap();
    assert_ne!(second, installed, "two installs got the same prefix");

    // Again: nothing to do.
    let (ok, out) = install(&["--destdir", dest]);
    assert!(ok, "{out}");
    assert!(!out.contains("+ install"), "second run changed something:\n{out}");

    // An edited config is kept; the shipped one goes beside it.
    let cfg = root.path().join("etc/rtarm/daemon.toml");
    let edited = std::fs::read_to_string(&cfg).unwrap().replace("priority = 80", "priority = 70");
    std::fs::write(&cfg, &edited).unwrap();
    let (ok, out) = install(&["--destdir", dest]);
    assert!(ok, "{out}");
    assert_eq!(std::fs::read_to_string(&cfg).unwrap(), edited, "the edited config was overwritten:\n{out}");
    assert_eq!(
        std::fs::read(root.path().join("etc/rtarm/daemon.toml.new")).unwrap(),
        std::fs::read(format!("{DEPLOY}/config/daemon.toml")).unwrap()
    );
    assert!(out.contains("kept "), "{out}");
    let (ok, out) = install(&["--destdir", dest]);
    assert!(ok && !out.contains("+ install"), "third run changed something:\n{out}");

    // --prefix moves the binaries and the units' ExecStart= with them.
    let other = tempfile::tempdir().unwrap();
    let (ok, out) = install(&["--destdir", other.path().to_str().unwrap(), "--prefix", "/opt/rtarm"]);
    assert!(ok, "{out}");
    assert!(other.path().join("opt/rtarm/bin/rtarm-daemon").is_file(), "{out}");
    let unit = std::fs::read_to_string(other.path().join("etc/systemd/system/rtarm-daemon.service")).unwrap();
    assert!(unit.contains("\nExecStart=/opt/rtarm/bin/rtarm-daemon --config /etc/rtarm/daemon.toml\n"), "{unit}");

    // Bad usage is refused.
    let (ok, out) = install(&["--destdir", dest, "--enable"]);
    assert!(!ok && out.contains("cannot be combined"), "{out}");
    let (ok, out) = install(&["--bogus"]);
    assert!(!ok && out.contains("unknown option --bogus"), "{out}");
}

// ---- the limits are enough: no capability needed --------------------------------------

#[test]
fn the_units_limits_give_an_unprivileged_user_fifo_80_and_locked_memory() {
    // What the units do (User=, CapabilityBoundingSet= empty, LimitRTPRIO=80,
    // LimitMEMLOCK=infinity), done with prlimit and setpriv: both processes run
    // as `nobody` without any capability, with the deployed [realtime] setup.
    //
    // Raising the hard limits needs CAP_SYS_RESOURCE. systemd has it when it applies
    // LimitRTPRIO=/LimitMEMLOCK=; a container may withhold it even from root (as the
    // sandbox this was written in does), and then no process in it can go above the
    // hard limits it was given. That is a limit of the machine, not a missing
    // package, so it does not fail the test; it selects an explicit fallback, whose
    // outcome is asserted: the processes run as nobody without capabilities under
    // the machine's own limits, each refused step falls back as docs/realtime.md
    // says, and the domain and the checkpoint still work for the unprivileged user.
    // Which of the two ran is printed and decided by the machine, never by a failure.
    assert_eq!(nix::unistd::geteuid().as_raw(), 0, "needs root, to start the processes as the user nobody (CI runs as root)");
    require_tool("/usr/bin/prlimit", "util-linux");
    require_tool("/usr/bin/setpriv", "util-linux");
    assert!(user_exists("nobody"), "needs the user nobody (Debian's base-passwd creates it)");
    let cap_sys_resource = effective_capability(CAP_SYS_RESOURCE);
    let [(rtprio_soft, rtprio_hard), (memlock_soft, memlock_hard)] = rtprio_and_memlock_limits();
    let limits = cap_sys_resource || (rtprio_hard >= 80 && memlock_hard == RLIM_INFINITY);
    let raise = Command::new("/usr/bin/prlimit").args(["--rtprio=80", "--memlock=unlimited", "true"]).output().unwrap();
    let raise_err = String::from_utf8_lossy(&raise.stderr).trim().to_string();
    assert_eq!(
        raise.status.success(),
        limits,
        "prlimit --rtprio=80 --memlock=unlimited succeeds exactly when CAP_SYS_RESOURCE is held ({cap_sys_resource}) \
         or the hard limits allow it (RLIMIT_RTPRIO {rtprio_hard}, RLIMIT_MEMLOCK {memlock_hard}): {raise_err}"
    );
    if limits {
        eprintln!("limits raised by prlimit (CAP_SYS_RESOURCE {cap_sys_resource}): the LimitRTPRIO=/LimitMEMLOCK= claim is checked");
    } else {
        assert!(raise_err.contains("Operation not permitted"), "prlimit refused for another reason than EPERM: {raise_err}");
        eprintln!(
            "FALLBACK, asserted: no CAP_SYS_RESOURCE here and hard limits RLIMIT_RTPRIO {rtprio_hard}, RLIMIT_MEMLOCK \
             {memlock_hard} bytes ({raise_err}); the run checks the refusals under the machine's limits (RLIMIT_RTPRIO \
             {rtprio_soft}, RLIMIT_MEMLOCK {memlock_soft} bytes) instead of LimitRTPRIO=80/LimitMEMLOCK=infinity"
        );
    }
    let d = rtarm_system_tests::Domain::new("deploy_limits");
    // The domain's root path belongs to the unprivileged user, as /run/rtarm to rtarm.
    let nobody = Command::new("id").args(["-u", "nobody"]).output().unwrap();
    let uid: u32 = String::from_utf8_lossy(&nobody.stdout).trim().parse().unwrap();
    let gid = Command::new("id").args(["-g", "nobody"]).output().unwrap();
    let gid: u32 = String::from_utf8_lossy(&gid.stdout).trim().parse().unwrap();
    std::os::unix::fs::chown(d.root.path(), Some(uid), Some(gid)).unwrap();
    let (mut dc, mut pc, state) = deployed_configs();
    std::os::unix::fs::chown(state.path(), Some(uid), Some(gid)).unwrap();
    for ipc in [&mut dc.ipc, &mut pc.ipc] {
        ipc.instance = d.instance.clone();
        ipc.iceoryx2_root = Some(d.root.path().to_path_buf());
        ipc.iceoryx2_prefix = Some(d.prefix.clone());
    }
    if std::thread::available_parallelism().map_or(1, |n| n.get()) < 2 {
        dc.realtime.cpu = Some(0);
    }
    dc.run.ticks = Some(500);
    pc.run.ticks = Some(500);
    let (daemon_bin, plant_bin) = rtarm_scenario::ipc_run::locate_binaries().expect("binaries are built");
    let (u, g) = (format!("--reuid={uid}"), format!("--regid={gid}"));
    let limit_args = ["/usr/bin/prlimit", "--rtprio=80", "--memlock=unlimited"];
    let drop_args = ["/usr/bin/setpriv", &u, &g, "--clear-groups", "--inh-caps=-all", "--bounding-set=-all", "--no-new-privs"];
    let wrapper: Vec<&str> = if limits { limit_args.iter().chain(&drop_args).copied().collect() } else { drop_args.to_vec() };
    let mut plant = rtarm_system_tests::spawn_wrapped(&d, &wrapper, &plant_bin, "plant", &pc);
    let mut daemon = rtarm_system_tests::spawn_wrapped(&d, &wrapper, &daemon_bin, "daemon", &dc);
    let ds = daemon.wait(std::time::Duration::from_secs(30));
    let ps = plant.wait(std::time::Duration::from_secs(30));
    let (dl, pl) = (daemon.log_text(), plant.log_text());
    assert!(ds.success() && ps.success(), "daemon {ds}:\n{dl}\nplant {ps}:\n{pl}");
    for (who, log, cpu, priority) in
        [("rtarm-daemon", &dl, dc.realtime.cpu, dc.realtime.priority), ("rtarm-plant-sim", &pl, pc.realtime.cpu, pc.realtime.priority)]
    {
        let line = log.lines().find(|l| l.contains(&format!("{who}: real-time setup"))).unwrap_or_else(|| panic!("{log}"));
        eprintln!("as nobody without capabilities (limits raised: {limits}): {}", line.trim());
        let pinned = format!("cpu=Some({})", cpu.unwrap());
        if limits {
            for want in ["fifo=true", "priority=80", "memory_locked=true", &pinned] {
                assert!(line.contains(want), "{who}: {want} missing in {line:?}\n{log}");
            }
            assert!(!log.contains("refused"), "{who}: a real-time step was refused:\n{log}");
        } else {
            // The fallback: the machine's own limits, inherited by nobody. SCHED_FIFO
            // without CAP_SYS_NICE is granted exactly when RLIMIT_RTPRIO allows the
            // priority (0 here: refused); pinning needs no privilege; mlockall, under
            // RLIMIT_MEMLOCK, is granted or refused with exactly one warning.
            let fifo = rtprio_soft >= rlim_t::from(priority);
            let fifo_want = if fifo { "fifo=true" } else { "fifo=false" };
            for want in [fifo_want, &pinned] {
                assert!(line.contains(want), "{who}: {want} missing in {line:?} (RLIMIT_RTPRIO {rtprio_soft})\n{log}");
            }
            let refused = format!("SCHED_FIFO priority {priority} refused");
            assert_eq!(log.contains(&refused), !fifo, "{who}: {refused:?} expected {}:\n{log}", !fifo);
            let locked = line.contains("memory_locked=true");
            assert!(locked || line.contains("memory_locked=false"), "{who}: {line:?}");
            let mlock_warnings = log.lines().filter(|l| l.contains("WARN") && l.contains("mlockall")).count();
            assert_eq!(mlock_warnings, usize::from(!locked), "{who}: one warning exactly when mlockall was refused:\n{log}");
        }
    }
    assert!(state.path().join("estimate.ckpt").is_file(), "the unprivileged daemon saved its checkpoint:\n{dl}");
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}
