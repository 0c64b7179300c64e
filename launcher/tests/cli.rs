//! Runs the built `rtarm` binary on short scenarios and checks what it writes.
//! Every test works in its own directory under the system temp dir, removed at the end.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

const RTARM: &str = env!("CARGO_BIN_EXE_rtarm");
const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

/// A fresh directory, removed on drop (also when the test fails).
struct TempDir(PathBuf);

impl TempDir {
    fn new(test: &str) -> TempDir {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::SeqCst);
        let dir = std::env::temp_dir().join(format!("rtarm-cli-{}-{test}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn paper_scenario(file: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios").join(file);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `text` with exactly one occurrence of `from` replaced.
fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "expected one {from:?} in the scenario file");
    text.replacen(from, to, 1)
}

/// A paper scenario renamed to `name` and shortened to 2 s, written into `dir`.
fn short_scenario(dir: &Path, file: &str, name: &str) -> PathBuf {
    let base = file.trim_end_matches(".toml");
    let text = paper_scenario(file);
    let text = replace_once(&text, &format!("name = \"{base}\""), &format!("name = \"{name}\""));
    let text = replace_once(&text, "duration-s = 45.0", "duration-s = 2.0");
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn rtarm(args: &[&std::ffi::OsStr]) -> Output {
    let out = Command::new(RTARM).args(args).env_remove("RUST_LOG").output().expect("cannot start rtarm");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "rtarm panicked:\n{stderr}");
    out
}

/// `rtarm run` over IPC in fast pacing, in a private iceoryx2 domain (root path
/// under `out_dir`, a unique prefix and instance), which must be empty afterwards.
fn run(scenarios: &[&Path], out_dir: &Path) -> Output {
    run_paced(scenarios, out_dir, "fast")
}

fn run_paced(scenarios: &[&Path], out_dir: &Path, pacing: &str) -> Output {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, Ordering::SeqCst);
    let tag = format!("{}_{n}", std::process::id());
    let root = out_dir.with_extension("iox2");
    std::fs::create_dir_all(&root).unwrap();
    let prefix = format!("rtcli{tag}_");
    let instance = format!("cli-{tag}");
    let mut args: Vec<std::ffi::OsString> = vec!["run".into()];
    for s in scenarios {
        args.push("--scenario".into());
        args.push(s.as_os_str().into());
    }
    for (flag, value) in [
        ("--out", out_dir.as_os_str().to_owned()),
        ("--pacing", pacing.into()),
        ("--instance", instance.into()),
        ("--iceoryx2-root", root.as_os_str().to_owned()),
        ("--iceoryx2-prefix", prefix.clone().into()),
    ] {
        args.push(flag.into());
        args.push(value);
    }
    let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
    let out = rtarm(&refs);
    let shm: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| e.path())
        .collect();
    assert!(shm.is_empty(), "iceoryx2 residue in /dev/shm: {shm:?}");
    let mut files = Vec::new();
    let mut stack = vec![root.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                files.push(e.path());
            }
        }
    }
    assert!(files.is_empty(), "iceoryx2 residue under the root path: {files:?}");
    out
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn read_summary(dir: &Path) -> Value {
    let path = dir.join("summary.json");
    let body = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&body).unwrap()
}

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.len() > PNG_MAGIC.len() + 1000, "{} is nearly empty ({} bytes)", path.display(), bytes.len());
    assert!(bytes.starts_with(PNG_MAGIC), "{} is not a PNG", path.display());
}

const FIELDS: [&str; 21] = [
    "scenario",
    "k_s",
    "duration_s",
    "ticks",
    "completed",
    "fault",
    "min_beta",
    "joint_limit_violation_ticks",
    "joint_limit_violation_ticks_per_joint",
    "max_tracking_error_m",
    "max_tracking_error_last_10s_m",
    "final_tracking_error_m",
    "min_beta_after_1s",
    "mean_beta_after_1s",
    "min_joint_margin_after_1s_rad",
    "phi_hat_final",
    "phi_true",
    "phi_hat_rel_error_final",
    "projection_active_ticks",
    "max_projection_newton_steps",
    "ticks_planned",
];

fn f(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} is not a number: {}", v[key]))
}

#[test]
fn short_ks2_run_writes_a_sensible_summary_and_all_figures() {
    let tmp = TempDir::new("ks2");
    let name = format!("cli-ks2-{}", std::process::id());
    let scenario = short_scenario(tmp.path(), "paper-ks2.toml", &name);
    let out_dir = tmp.path().join("out");
    let out = run(&[&scenario], &out_dir);
    assert_eq!(out.status.code(), Some(0), "stdout:\n{}\nstderr:\n{}", text(&out.stdout), text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.contains(&name) && stdout.contains("2001 of 2001 ticks"), "{stdout}");

    let dir = out_dir.join(&name);
    let s = read_summary(&dir);
    for key in FIELDS {
        assert!(s.get(key).is_some(), "summary.json lacks {key}: {s}");
    }
    assert_eq!(s["scenario"], name.as_str());
    assert_eq!(f(&s, "k_s"), 2.0);
    assert_eq!(s["ticks"], 2001);
    assert_eq!(s["ticks_planned"], 2001);
    assert_eq!(s["completed"], true);
    assert!(s["fault"].is_null());
    assert!((f(&s, "duration_s") - 2.0).abs() < 1e-9);
    // x_d(t0) = x(t0), so the error starts at 0 and stays within the transient seen at 1 kHz (cm).
    let max_e = f(&s, "max_tracking_error_m");
    assert!(max_e > 0.0 && max_e < 0.1, "max ||e|| = {max_e}");
    assert!(f(&s, "max_tracking_error_last_10s_m") <= max_e);
    assert!(f(&s, "final_tracking_error_m") <= max_e);
    // beta(theta(t0)) = 0 (Section 7), so min beta <= 0 ... and positive once the sub-task acts.
    assert!(f(&s, "min_beta") <= 1e-9);
    assert!(f(&s, "min_beta_after_1s") > 0.0);
    assert!(f(&s, "mean_beta_after_1s") >= f(&s, "min_beta_after_1s"));
    assert!(f(&s, "min_joint_margin_after_1s_rad") > 0.0);
    assert_eq!(s["joint_limit_violation_ticks"], 0);
    assert_eq!(s["joint_limit_violation_ticks_per_joint"], serde_json::json!([0, 0, 0]));
    let phi_true: Vec<f64> = s["phi_true"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let paper = [1.2746, 0.39464, 0.0512, 0.4752, 0.128, 0.1152, 8.0, 8.0, 8.0];
    for (a, b) in phi_true.iter().zip(paper) {
        assert!((a - b).abs() < 1e-4, "phi_true {phi_true:?}");
    }
    assert_eq!(s["phi_hat_final"].as_array().unwrap().len(), 9);
    let rel = f(&s, "phi_hat_rel_error_final");
    assert!((0.0..1.0).contains(&rel), "relative phi_hat error {rel}");
    assert!(s["projection_active_ticks"].as_u64().unwrap() <= 2001);
    assert!(s["max_projection_newton_steps"].as_u64().is_some());

    for png in ["fig1_task_path.png", "fig2_beta.png", "fig3_tracking_error.png", "fig4_phi_hat.png", "fig5_joints.png"]
    {
        assert_png(&dir.join(png));
    }
    assert!(!dir.join("fig6_beta_ks0.png").exists(), "k_s = 2 draws beta as Fig. 2");

    // Two processes over IPC: their configs, logs and the telemetry log are kept.
    assert_eq!(s["ipc"]["pacing"], "fast");
    assert_eq!(s["ipc"]["telemetry_gaps"], 0);
    assert_eq!(s["ipc"]["plant_driver"], "rtarm-plant-sim");
    // No live change: one entry, the configured (paper) gains from tick 0.
    let g = s["ipc"]["gains"].as_array().expect("ipc.gains");
    assert_eq!(g.len(), 1, "{g:?}");
    assert_eq!((g[0]["from_seq"].as_u64(), g[0]["revision"].as_u64()), (Some(0), Some(0)));
    assert_eq!(
        ["alpha", "sigma1", "sigma2", "k-n", "k-y", "k-s"].map(|k| g[0]["gains"][k].as_f64().unwrap()),
        [1.0, 4.0, 8.0, 8.0, 1.0, 2.0]
    );
    for file in ["daemon.toml", "plant.toml", "daemon.log", "plant.log", "telemetry.rtlog"] {
        assert!(dir.join(file).is_file(), "{file} missing");
    }
}

#[test]
fn timer_paced_run_reports_its_deadline_misses() {
    let tmp = TempDir::new("timer");
    let name = format!("cli-timer-{}", std::process::id());
    let scenario = short_scenario(tmp.path(), "paper-ks2.toml", &name);
    let out_dir = tmp.path().join("out");
    let started = std::time::Instant::now();
    let out = run_paced(&[&scenario], &out_dir, "timer");
    let wall = started.elapsed().as_secs_f64();
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "stdout:\n{stdout}\nstderr:\n{}", text(&out.stderr));
    assert!(stdout.contains("2001 of 2001 ticks") && stdout.contains("deadline misses"), "{stdout}");
    let s = read_summary(&out_dir.join(&name));
    // 2 s of simulated time at the controller's 1 kHz clock takes at least 2 s of wall time.
    assert!(wall >= 2.0 && f(&s["ipc"], "wall_s") >= 2.0, "wall {wall} s");
    assert_eq!(s["ipc"]["pacing"], "timer");
    assert!(s["ipc"]["deadline_misses"].as_u64().is_some());
}

#[test]
fn plot_and_export_read_the_telemetry_log() {
    let tmp = TempDir::new("plot");
    let name = format!("cli-plot-{}", std::process::id());
    let scenario = short_scenario(tmp.path(), "paper-ks2.toml", &name);
    let out_dir = tmp.path().join("out");
    assert_eq!(run(&[&scenario], &out_dir).status.code(), Some(0));
    let log = out_dir.join(&name).join("telemetry.rtlog");
    let replot = tmp.path().join("replot");
    let out = rtarm(&["plot".as_ref(), log.as_os_str(), "--out".as_ref(), replot.as_os_str()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert_png(&replot.join("fig3_tracking_error.png"));
    // The summary drawn from the log equals the run's (without the run's ipc section).
    let mut original = read_summary(&out_dir.join(&name));
    let with_ipc = original.clone();
    original.as_object_mut().unwrap().remove("ipc");
    assert_eq!(read_summary(&replot), original);
    // Plotting into the run's own directory (the default) keeps its outputs
    // unless --force; a second plot into `replot` needs --force too.
    let out = rtarm(&["plot".as_ref(), log.as_os_str()]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = text(&out.stderr);
    assert!(stderr.contains("already holds fig1_task_path.png") && stderr.contains("summary.json (a run's own outputs?): not overwritten"), "{stderr}");
    assert_eq!(read_summary(&out_dir.join(&name)), with_ipc, "the run's summary (with its ipc block) is untouched");
    let out = rtarm(&["plot".as_ref(), log.as_os_str(), "--out".as_ref(), replot.as_os_str(), "--force".as_ref()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));

    let csv = tmp.path().join("t.csv");
    let out = rtarm(&["export".as_ref(), "--csv".as_ref(), log.as_os_str(), "-o".as_ref(), csv.as_os_str()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let body = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(body.lines().count(), 2002, "header + 2001 ticks");
    assert!(body.lines().next().unwrap().starts_with("seq,state_seq,t_s,"));

    // The run wrote its MCAP recording; `export --mcap` converts the log to the same messages.
    let run_mcap = rtarm_scenario::mcap_log::read_mcap(&out_dir.join(&name).join("telemetry.mcap")).unwrap();
    let mcap = tmp.path().join("t.mcap");
    let out = rtarm(&["export".as_ref(), "--mcap".as_ref(), log.as_os_str(), "-o".as_ref(), mcap.as_os_str(), "--instance".as_ref(), "arm2".as_ref()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let exported = rtarm_scenario::mcap_log::read_mcap(&mcap).unwrap();
    assert_eq!(exported.telemetry.len(), 2001);
    assert_eq!(format!("{:?}", exported.telemetry), format!("{:?}", run_mcap.telemetry));
    assert_eq!(exported.metadata["instance"], "arm2");
    // plot and export --csv read the MCAP recording as they read the log.
    let replot_mcap = tmp.path().join("replot-mcap");
    let out = rtarm(&["plot".as_ref(), mcap.as_os_str(), "--out".as_ref(), replot_mcap.as_os_str()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert_eq!(read_summary(&replot_mcap), read_summary(&replot), "the same summary from either recording");
    let csv_mcap = tmp.path().join("m.csv");
    let out = rtarm(&["export".as_ref(), "--csv".as_ref(), mcap.as_os_str(), "-o".as_ref(), csv_mcap.as_os_str()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert_eq!(std::fs::read_to_string(&csv_mcap).unwrap(), body, "the same CSV from either recording");
    // MCAP needs a file; CSV and MCAP are exclusive.
    let out = rtarm(&["export".as_ref(), "--mcap".as_ref(), log.as_os_str()]);
    assert_eq!(out.status.code(), Some(64), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("--output"));
    let out = rtarm(&["export".as_ref(), "--mcap".as_ref(), "--csv".as_ref(), log.as_os_str(), "-o".as_ref(), mcap.as_os_str()]);
    assert_eq!(out.status.code(), Some(64));
}

#[test]
fn ks0_run_draws_fig6_and_both_runs_are_compared() {
    let tmp = TempDir::new("pair");
    let pid = std::process::id();
    let (ks2, ks0) = (format!("cli-pair-ks2-{pid}"), format!("cli-pair-ks0-{pid}"));
    let on = short_scenario(tmp.path(), "paper-ks2.toml", &ks2);
    let off = short_scenario(tmp.path(), "paper-ks0.toml", &ks0);
    let out_dir = tmp.path().join("out");
    let out = run(&[&on, &off], &out_dir);
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "stdout:\n{stdout}\nstderr:\n{}", text(&out.stderr));
    assert!(stdout.contains("sub-task effect: min joint margin after 1 s ks2="), "{stdout}");
    assert!(stdout.contains("vs ks0=") && stdout.contains("mean beta after 1 s"), "{stdout}");

    let dir = out_dir.join(&ks0);
    assert_eq!(f(&read_summary(&dir), "k_s"), 0.0);
    for png in
        ["fig1_task_path.png", "fig6_beta_ks0.png", "fig3_tracking_error.png", "fig4_phi_hat.png", "fig5_joints.png"]
    {
        assert_png(&dir.join(png));
    }
    assert!(!dir.join("fig2_beta.png").exists(), "k_s = 0 draws beta as Fig. 6");
    assert_eq!(read_summary(&out_dir.join(&ks2))["completed"], true);
}

#[test]
fn negative_sigma1_is_rejected_naming_field_and_value() {
    let tmp = TempDir::new("sigma1");
    let text_in = replace_once(&paper_scenario("paper-ks2.toml"), "sigma1 = 4.0", "sigma1 = -1");
    let path = tmp.path().join("bad.toml");
    std::fs::write(&path, text_in).unwrap();
    let out = run(&[&path], &tmp.path().join("out"));
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr:\n{stderr}");
    assert!(stderr.contains("gains.sigma1") && stderr.contains("-1"), "stderr:\n{stderr}");
    assert!(stderr.contains("bad.toml"), "the message names the file:\n{stderr}");
    assert!(!tmp.path().join("out").exists(), "nothing is run or written for an invalid scenario");
}

#[test]
fn unknown_key_is_rejected_naming_the_key() {
    let tmp = TempDir::new("unknown");
    let text_in = replace_once(&paper_scenario("paper-ks2.toml"), "sigma1 = 4.0", "sigma1 = 4.0\nsigma3 = 1.0");
    let path = tmp.path().join("typo.toml");
    std::fs::write(&path, text_in).unwrap();
    let out = run(&[&path], &tmp.path().join("out"));
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr:\n{stderr}");
    assert!(stderr.contains("unknown field") && stderr.contains("sigma3"), "stderr:\n{stderr}");
}

#[test]
fn missing_scenario_file_is_an_error_not_a_panic() {
    let tmp = TempDir::new("missing");
    let path = tmp.path().join("no-such-scenario.toml");
    let out = run(&[&path], &tmp.path().join("out"));
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr:\n{stderr}");
    assert!(stderr.contains("no-such-scenario.toml"), "stderr:\n{stderr}");
}

#[test]
fn fault_at_the_first_tick_still_writes_summary_and_figures_and_exits_2() {
    // A stretched arm (theta2 = theta3 = 0) is a kinematic singularity: the controller
    // refuses the first tick (Remark 2).
    let tmp = TempDir::new("fault");
    let name = format!("cli-fault-{}", std::process::id());
    let path = short_scenario(tmp.path(), "paper-ks2.toml", &name);
    let body = replace_once(
        &std::fs::read_to_string(&path).unwrap(),
        "theta-rad = [0.5, 0.5, 3.3]",
        "theta-rad = [1.0, 0.0, 0.0]",
    );
    std::fs::write(&path, body).unwrap();
    let out_dir = tmp.path().join("out");
    let out = run(&[&path], &out_dir);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(2), "stdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(stdout.contains("FAULT: controller fault"), "{stdout}");
    assert!(stderr.contains("ended early"), "{stderr}");

    let dir = out_dir.join(&name);
    let s = read_summary(&dir);
    assert_eq!(s["completed"], false);
    assert!(s["fault"].as_str().unwrap().contains("singularity"), "{}", s["fault"]);
    assert_eq!(s["ticks"], 0);
    assert!(s["min_beta_after_1s"].is_null());
    for png in ["fig1_task_path.png", "fig2_beta.png", "fig3_tracking_error.png", "fig4_phi_hat.png", "fig5_joints.png"]
    {
        assert_png(&dir.join(png));
    }
}

#[test]
fn usage_error_exits_64_and_help_documents_the_exit_status() {
    let out = rtarm(&["run".as_ref(), "--no-such-flag".as_ref()]);
    assert_eq!(out.status.code(), Some(64));
    let out = rtarm(&["conformance".as_ref(), "--no-such-flag".as_ref()]);
    assert_eq!(out.status.code(), Some(64));
    let help = rtarm(&["run".as_ref(), "--help".as_ref()]);
    assert_eq!(help.status.code(), Some(0));
    let help = text(&help.stdout);
    assert!(help.contains("Exit status") && help.contains("2  at least one scenario ended in a fault, a hold or a joint-guard trip") && help.contains("64  usage error"), "{help}");
}

#[test]
fn sigint_stops_a_timer_run_cleanly_and_still_writes_the_outputs() {
    let tmp = TempDir::new("sigint");
    let name = format!("cli-sigint-{}", std::process::id());
    // The full 45 s scenario; interrupted after about 1.5 s.
    let body = replace_once(&paper_scenario("paper-ks2.toml"), "name = \"paper-ks2\"", &format!("name = \"{name}\""));
    let scenario = tmp.path().join("long.toml");
    std::fs::write(&scenario, body).unwrap();
    let out_dir = tmp.path().join("out");
    let root = out_dir.with_extension("iox2");
    std::fs::create_dir_all(&root).unwrap();
    let prefix = format!("rtsig{}_", std::process::id());
    let child = Command::new(RTARM)
        .args(["run", "--pacing", "timer", "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(&out_dir)
        .args(["--instance", &format!("sigint-{}", std::process::id()), "--iceoryx2-prefix", &prefix])
        .arg("--iceoryx2-root")
        .arg(&root)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let status = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let started = std::time::Instant::now();
    let out = child.wait_with_output().unwrap();
    assert!(started.elapsed().as_secs_f64() < 10.0, "rtarm took {:?} to stop", started.elapsed());
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    // An interrupted scenario is incomplete: exit 2, and its outputs are written.
    assert_eq!(out.status.code(), Some(2), "stdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(stdout.contains("INCOMPLETE"), "{stdout}");
    let dir = out_dir.join(&name);
    let s = read_summary(&dir);
    assert_eq!(s["completed"], false);
    let ticks = s["ticks"].as_u64().unwrap();
    assert!(ticks > 100 && ticks < 45_001, "ticks {ticks}");
    assert_eq!(s["ipc"]["daemon_exit"], "exit status: 0");
    assert_eq!(s["ipc"]["plant_exit"], "exit status: 0");
    assert_eq!(s["ipc"]["telemetry_gaps"], 0);
    assert_png(&dir.join("fig3_tracking_error.png"));
    let shm: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| e.path())
        .collect();
    assert!(shm.is_empty(), "iceoryx2 residue in /dev/shm: {shm:?}");
}

#[test]
fn a_daemon_killed_mid_run_still_leaves_a_summary_naming_it() {
    let tmp = TempDir::new("daemon-crash");
    let name = format!("cli-crash-{}", std::process::id());
    let scenario = short_scenario(tmp.path(), "paper-ks2.toml", &name);
    let longer = std::fs::read_to_string(&scenario).unwrap().replace("duration-s = 2.0", "duration-s = 20.0");
    std::fs::write(&scenario, longer).unwrap();
    let out_dir = tmp.path().join("out");
    let daemon_toml = out_dir.join(&name).join("daemon.toml");
    // Once the run is under way: kill -9 the daemon started with this run's config.
    let killer = std::thread::spawn(move || {
        let until = std::time::Instant::now() + std::time::Duration::from_secs(20);
        while !daemon_toml.exists() && std::time::Instant::now() < until {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        std::thread::sleep(std::time::Duration::from_millis(1500));
        let pattern = format!("rtarm-daemon --config {}", daemon_toml.display());
        Command::new("pkill").args(["-9", "-f", &pattern]).status().unwrap().success()
    });
    let out = run_paced(&[&scenario], &out_dir, "timer");
    assert!(killer.join().unwrap(), "the daemon was found and killed");
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr:\n{stderr}");
    let s = read_summary(&out_dir.join(&name));
    assert_eq!(s["completed"], false);
    let fault = s["fault"].as_str().unwrap_or_default().to_string();
    assert!(fault.contains("rtarm-daemon signal: 9"), "summary fault: {fault:?}\nstderr:\n{stderr}");
    assert!(f(&s, "duration_s") > 1.0 && f(&s, "duration_s") < 19.0, "{s}");
}
