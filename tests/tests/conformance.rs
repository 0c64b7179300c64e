//! `rtarm conformance --driver CMD` with real processes: the built
//! `rtarm-plant-sim` passes every check, and drivers that break one duty of
//! the contract fail the check that names it (and, where the phases are
//! independent, only that one). Each case asserts on the `--json` report check
//! by check, not only on the exit status.

use rtarm_conformance::{check, Report};
use rtarm_scenario::ipc_run::{locate_binaries, locate_binary};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

/// One conformance run at a time: two lockstep pairs on 2 cores would only measure each other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn rtarm() -> PathBuf {
    locate_binary("RTARM_BIN", "rtarm").expect("rtarm is built (cargo build --release --workspace)")
}

fn plant_sim() -> PathBuf {
    locate_binaries().expect("binaries are built").1
}

/// The reference driver command of the launch contract.
fn plant_sim_cmd() -> String {
    format!("{} --config \"$RTARM_PLANT_CONFIG\"", plant_sim().display())
}

/// plant-sim started on a copy of the generated config with one line rewritten
/// (`sed` expression), so that it disagrees with what the launcher asked for.
fn rewritten(sed: &str) -> String {
    format!(
        "sed '{sed}' \"$RTARM_PLANT_CONFIG\" > \"$RTARM_PLANT_CONFIG.changed\" && exec {} --config \"$RTARM_PLANT_CONFIG.changed\"",
        plant_sim().display()
    )
}

struct Outcome {
    code: Option<i32>,
    report: Report,
    stdout: String,
    elapsed: Duration,
}

impl Outcome {
    fn get(&self, name: &str) -> &rtarm_conformance::Check {
        self.report.check(name).unwrap_or_else(|| panic!("no check {name} in the report:\n{}", self.stdout))
    }

    fn assert_pass(&self, names: &[&str]) {
        for n in names {
            let c = self.get(n);
            assert!(c.pass, "{n} should pass: {}\nrule: {}\n{}", c.detail, c.rule, self.stdout);
        }
    }

    fn assert_fail(&self, names: &[&str]) {
        for n in names {
            let c = self.get(n);
            assert!(!c.pass, "{n} should fail: {}\n{}", c.detail, self.stdout);
        }
    }
}

/// Runs `rtarm conformance --driver DRIVER --json FILE ARGS...` and reads the report back.
fn conformance(driver: &str, args: &[&str]) -> Outcome {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("report.json");
    let started = Instant::now();
    let out = Command::new(rtarm())
        .arg("conformance")
        .arg("--driver")
        .arg(driver)
        .arg("--json")
        .arg(&json)
        .args(args)
        .output()
        .expect("rtarm runs");
    let elapsed = started.elapsed();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let text = std::fs::read_to_string(&json).unwrap_or_else(|e| {
        panic!("no JSON report ({e}); stdout:\n{stdout}\nstderr:\n{}", String::from_utf8_lossy(&out.stderr))
    });
    let report: Report = serde_json::from_str(&text).expect("the JSON report parses");
    // The domain is private and gone, whatever the verdict.
    let left = rtarm_ipc::domain_files(&report.iceoryx2_prefix, std::path::Path::new(&report.iceoryx2_root));
    assert!(left.is_empty(), "iceoryx2 residue of the run: {left:?}");
    assert!(
        report.iceoryx2_root.is_empty() || !std::path::Path::new(&report.iceoryx2_root).exists(),
        "the iceoryx2 root {} is removed",
        report.iceoryx2_root
    );
    Outcome { code: out.status.code(), report, stdout, elapsed }
}

#[test]
fn plant_sim_passes_every_check() {
    let _s = serial();
    let cmd = plant_sim_cmd();
    let o = conformance(&cmd, &[]);
    assert_eq!(o.code, Some(0), "{}", o.stdout);
    assert_eq!(o.report.verdict, "PASS");
    assert_eq!(o.report.setup_error, None);
    let names: Vec<&str> = o.report.checks.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, check::ALL, "every check, in order");
    o.assert_pass(&check::ALL);
    assert!(o.stdout.trim_end().ends_with("conformance: PASS (15/15)"), "{}", o.stdout);
    // The report names the driver and what it was measured against.
    assert_eq!(o.report.driver, cmd);
    assert!(o.stdout.contains(&cmd));
    let v = rtarm_protocol::PROTOCOL_VERSION;
    assert!(o.report.measured_against.contains(&format!("protocol version {v}")), "{}", o.report.measured_against);
    assert_eq!((o.report.rate_hz, o.report.ticks, o.report.deadline_ms, o.report.latch_after_misses), (1000.0, 2000, 20.0, 5));
    // The numbers behind the verdicts.
    let lat = &o.get(check::REPLY_LATENCY).values;
    assert!(lat["p99_us"] <= 1000.0 && lat["max_us"] < 20_000.0 && lat["samples"] == 2000.0, "{lat:?}");
    let wd = &o.get(check::WATCHDOG_SAFE_TORQUE).values;
    assert!((19.0..=30.0).contains(&wd["first_ms"]), "{wd:?}");
    assert_eq!(o.get(check::WATCHDOG_LATCH).values["misses"], 5.0);
    assert_eq!(o.get(check::SEQUENCE).values["ticks"], 2000.0);
    // A passing run removes its temporary work directory.
    assert!(!o.report.work_dir_kept && !std::path::Path::new(&o.report.work_dir).exists());
}

#[test]
fn a_driver_that_never_starts_fails_startup_within_the_timeout() {
    let _s = serial();
    let o = conformance("sleep 30", &["--timeout-s", "2"]);
    assert_eq!(o.code, Some(1), "{}", o.stdout);
    assert_eq!(o.report.verdict, "FAIL");
    o.assert_fail(&[check::SERVICES, check::STARTUP]);
    assert!(o.get(check::STARTUP).detail.contains("within 2000 ms"), "{}", o.get(check::STARTUP).detail);
    // Never started: everything else is reported, as not run, and nothing is retried.
    assert_eq!(o.report.checks.len(), check::ALL.len());
    o.assert_fail(&check::ALL);
    assert!(o.get(check::SHUTDOWN_SIGTERM).detail.starts_with("not run"));
    assert_eq!(o.report.driver_logs.len(), 1, "one start only");
    assert!(o.elapsed < Duration::from_secs(10), "bounded: {:?}", o.elapsed);
    assert!(o.stdout.contains("conformance: FAIL (15 failed)"), "{}", o.stdout);
    // A failed run keeps its work directory with the config and the log.
    assert!(o.report.work_dir_kept && std::path::Path::new(&o.report.driver_logs[0]).exists());
    let _ = std::fs::remove_dir_all(&o.report.work_dir);
}

#[test]
fn a_driver_that_exits_at_once_fails_startup_with_its_exit_status() {
    let _s = serial();
    let o = conformance(&format!("{} --config /nonexistent/plant.toml", plant_sim().display()), &["--timeout-s", "5"]);
    assert_eq!(o.code, Some(1));
    o.assert_fail(&[check::SERVICES, check::STARTUP]);
    let d = &o.get(check::STARTUP).detail;
    assert!(d.contains("exited (exit status: 1)") && d.contains("cannot read plant config"), "{d}");
    assert!(o.elapsed < Duration::from_secs(5), "{:?}", o.elapsed);
    let _ = std::fs::remove_dir_all(&o.report.work_dir);
}

#[test]
fn a_driver_whose_watchdog_waits_2_s_fails_the_watchdog_check_only() {
    let _s = serial();
    let o = conformance(&rewritten("s/^deadline-ms = .*/deadline-ms = 2000.0/"), &[]);
    assert_eq!(o.code, Some(1), "{}", o.stdout);
    o.assert_fail(&[check::WATCHDOG_SAFE_TORQUE]);
    let d = &o.get(check::WATCHDOG_SAFE_TORQUE).detail;
    assert!(d.contains("no state within"), "{d}");
    // The lockstep duties are met, and the shutdown phases run on a fresh start.
    o.assert_pass(&[
        check::SERVICES,
        check::STARTUP,
        check::STATE_FIELDS,
        check::SEQUENCE,
        check::REPLY_LATENCY,
        check::TORQUE_APPLIED,
        check::STALE_COMMAND,
        check::BAD_COMMAND,
        check::SHUTDOWN_COMMAND,
        check::SHUTDOWN_SIGTERM,
        check::NO_RESIDUE,
    ]);
    assert_eq!(o.report.driver_logs.len(), 3, "restarted for the shutdown phase: {:?}", o.report.driver_logs);
    let _ = std::fs::remove_dir_all(&o.report.work_dir);
}

#[test]
fn a_driver_that_latches_after_1000_misses_fails_the_latch_check() {
    let _s = serial();
    let o = conformance(&rewritten("s/^latch-after-misses = .*/latch-after-misses = 1000/"), &[]);
    assert_eq!(o.code, Some(1), "{}", o.stdout);
    // The safe torque is applied on time; the latch never comes.
    o.assert_pass(&[check::WATCHDOG_SAFE_TORQUE]);
    o.assert_fail(&[check::WATCHDOG_LATCH, check::LATCH_HOLDS, check::RESET_CLEARS]);
    let d = &o.get(check::WATCHDOG_LATCH).detail;
    assert!(d.contains("no COMM_LOST after 8 missed commands (expected after 5)"), "{d}");
    o.assert_pass(&[check::SEQUENCE, check::BAD_COMMAND, check::SHUTDOWN_COMMAND, check::SHUTDOWN_SIGTERM, check::NO_RESIDUE]);
    assert_eq!(o.report.driver_logs.len(), 2, "lockstep resumed: no restart");
    let _ = std::fs::remove_dir_all(&o.report.work_dir);
}

#[test]
fn a_driver_that_exits_nonzero_after_stopping_fails_both_shutdown_checks() {
    let _s = serial();
    let o = conformance(&format!("{}; exit 3", plant_sim_cmd()), &[]);
    assert_eq!(o.code, Some(1), "{}", o.stdout);
    o.assert_fail(&[check::SHUTDOWN_COMMAND, check::SHUTDOWN_SIGTERM]);
    for n in [check::SHUTDOWN_COMMAND, check::SHUTDOWN_SIGTERM] {
        let d = &o.get(n).detail;
        assert!(d.contains("SHUTDOWN state") && d.contains("exited with exit status: 3"), "{n}: {d}");
    }
    // Everything up to the stop conforms.
    o.assert_pass(&check::ALL[..check::ALL.len() - 3]);
    let _ = std::fs::remove_dir_all(&o.report.work_dir);
}

#[test]
fn bad_options_are_a_setup_error() {
    let _s = serial();
    let o = conformance(&plant_sim_cmd(), &["--rate-hz", "0"]);
    assert_eq!(o.code, Some(2), "{}", o.stdout);
    assert_eq!(o.report.verdict, "ERROR");
    assert!(o.report.setup_error.as_deref().is_some_and(|e| e.contains("--rate-hz = 0")), "{:?}", o.report.setup_error);
    assert!(o.report.checks.is_empty());
    assert!(o.stdout.contains("conformance: ERROR: --rate-hz = 0"), "{}", o.stdout);
}
