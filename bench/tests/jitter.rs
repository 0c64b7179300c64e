//! `rtarm bench jitter`: the cyclictest output parser on a captured real output,
//! the µs histogram's arithmetic, and a smoke run of the built binary that checks
//! the shape of jitter.json (never a timing value).

use rtarm_bench::jitter::{
    expected_periods, find_cyclictest, missed_periods, parse_cyclictest, CyclictestParseError, UsHistogram,
};
use serde_json::Value;
use std::path::Path;
use std::process::Command;

/// Captured from `cyclictest -m -a 1 -p 80 --policy=fifo -i 250 -D 2 -q -h 20` (rt-tests 2.4,
/// 2 CPUs, Firecracker VM): 2 s at 4 kHz = 8000 periods, 7995 below the 20 µs limit, 5 overflows.
const CAPTURED: &str = "\
# /dev/cpu_dma_latency set to 0us
# Histogram
000000 000000
000001 000000
000002 006485
000003 001357
000004 000141
000005 000006
000006 000000
000007 000003
000008 000002
000009 000000
000010 000000
000011 000000
000012 000000
000013 000000
000014 000000
000015 000001
000016 000000
000017 000000
000018 000000
000019 000000
# Total: 000007995
# Min Latencies: 00002
# Avg Latencies: 00002
# Max Latencies: 00070
# Histogram Overflows: 00005
# Histogram Overflow at cycle number:
# Thread 0: 00654 00676 02220 04268 06316
";

#[test]
fn parser_reads_buckets_totals_overflows_and_max() {
    let out = parse_cyclictest(CAPTURED, 20).expect("captured output parses");
    let h = &out.histogram;
    assert_eq!(h.limit_us(), 20);
    assert_eq!(h.buckets()[2], 6485);
    assert_eq!(h.buckets()[3], 1357);
    assert_eq!(h.buckets()[15], 1);
    assert_eq!(h.in_range(), 7995);
    assert_eq!(out.total, 7995);
    assert_eq!(out.overflows, 5);
    assert_eq!(h.overflows(), 5);
    // cyclictest's Total leaves the overflows out; they are added back.
    assert_eq!(out.samples(), 8000);
    assert_eq!(h.samples(), 8000);
    assert_eq!(out.max_us, 70);
    assert_eq!(h.max_us(), 70);
    assert_eq!(out.min_us, Some(2));
    assert_eq!(out.avg_us, Some(2));
}

#[test]
fn missed_periods_are_expected_minus_samples_clamped_at_zero() {
    let out = parse_cyclictest(CAPTURED, 20).unwrap();
    assert_eq!(expected_periods(2, 4000), 8000);
    assert_eq!(missed_periods(expected_periods(2, 4000), out.samples()), 0);
    // Had the run been 2 s at 4100 Hz, 200 periods would have been skipped.
    assert_eq!(missed_periods(expected_periods(2, 4100), out.samples()), 200);
    // More samples than periods (a partial last period) is no negative miss.
    assert_eq!(missed_periods(expected_periods(2, 3000), out.samples()), 0);
}

#[test]
fn quantiles_interpolate_within_buckets_and_overflows_give_the_limit() {
    let h = parse_cyclictest(CAPTURED, 20).unwrap().histogram;
    // Rank 0.5 * 8000 = 4000 of 6485 in bucket 2.
    assert!((h.quantile_us(0.5) - (2.0 + 4000.0 / 6485.0)).abs() < 1e-12);
    // Rank 7992: the last of the 3 samples in bucket 7 (6485 + 1357 + 141 + 6 + 3).
    assert!((h.quantile_us(0.999) - 8.0).abs() < 1e-12);
    // Rank 7996 lies among the 5 overflows: the limit, a lower bound.
    assert_eq!(h.quantile_us(0.9995), 20.0);
    let p = h.percentiles();
    assert!(p.p50_us <= p.p90_us && p.p90_us <= p.p99_us && p.p99_us <= p.p999_us && p.p999_us <= p.max_us);
    assert_eq!(p.samples, 8000);
}

#[test]
fn parser_rejects_malformed_output() {
    assert_eq!(
        parse_cyclictest(CAPTURED, 10).unwrap_err(),
        CyclictestParseError::BucketOutOfRange { line: 13, bucket: 10, limit_us: 10 }
    );
    let wrong_total = CAPTURED.replace("# Total: 000007995", "# Total: 000007990");
    assert_eq!(
        parse_cyclictest(&wrong_total, 20).unwrap_err(),
        CyclictestParseError::TotalMismatch { total: 7990, sum: 7995 }
    );
    let no_overflows = CAPTURED.replace("# Histogram Overflows: 00005\n", "");
    assert_eq!(
        parse_cyclictest(&no_overflows, 20).unwrap_err(),
        CyclictestParseError::Missing { field: "Histogram Overflows" }
    );
    let two_threads = CAPTURED.replace("000002 006485", "000002 006485 000001");
    assert!(matches!(parse_cyclictest(&two_threads, 20), Err(CyclictestParseError::BadRow { line: 5, .. })));
    let e = parse_cyclictest(&CAPTURED.replace("# Max Latencies: 00070", "# Max Latencies: 00070 00012"), 20);
    assert!(e.unwrap_err().to_string().contains("one measurement thread"));
}

#[test]
fn us_histogram_truncates_like_cyclictest() {
    let mut h = UsHistogram::new(5);
    h.record_ns(2_999); // 2 µs
    h.record_ns(-10); // 0
    h.record_ns(5_000); // at the limit: overflow
    h.record_us(4);
    assert_eq!(h.buckets(), &[1, 0, 1, 0, 1]);
    assert_eq!((h.in_range(), h.overflows(), h.samples(), h.max_us()), (3, 1, 4, 5));
    let mut m = h.clone();
    m.merge(&h);
    assert_eq!((m.samples(), m.overflows(), m.max_us()), (8, 2, 5));
    assert_eq!(UsHistogram::new(5).percentiles().samples, 0);
}

// ---------------------------------------------------------------------------
// Smoke run

const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

fn get<'a>(v: &'a Value, key: &str, ctx: &str) -> &'a Value {
    v.get(key).unwrap_or_else(|| panic!("{ctx}: key {key:?} missing in {v}"))
}

fn num(v: &Value, key: &str, ctx: &str) -> f64 {
    get(v, key, ctx).as_f64().unwrap_or_else(|| panic!("{ctx}.{key} is not a number: {v}"))
}

fn uint(v: &Value, key: &str, ctx: &str) -> u64 {
    get(v, key, ctx).as_u64().unwrap_or_else(|| panic!("{ctx}.{key} is not an unsigned integer: {v}"))
}

fn boolean(v: &Value, key: &str, ctx: &str) -> bool {
    get(v, key, ctx).as_bool().unwrap_or_else(|| panic!("{ctx}.{key} is not a boolean: {v}"))
}

/// p50..max present, numbers, non-decreasing; samples > 0; missed_periods an integer.
fn check_side(v: &Value, ctx: &str) {
    assert!(v.is_object(), "{ctx} is not an object");
    let p: Vec<f64> = ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"].iter().map(|k| num(v, k, ctx)).collect();
    assert!(p.iter().all(|x| x.is_finite() && *x >= 0.0), "{ctx}: {p:?}");
    assert!(p.windows(2).all(|w| w[0] <= w[1]), "{ctx}: percentiles decrease: {p:?}");
    assert!(uint(v, "samples", ctx) > 0, "{ctx}: no samples");
    uint(v, "missed_periods", ctx);
}

fn check_ratios(v: &Value, ctx: &str) {
    for k in ["ratio_p50", "ratio_p90", "ratio_p99", "ratio_p999"] {
        let r = num(v, k, ctx);
        assert!(r.is_finite() && r > 0.0, "{ctx}.{k} = {r}");
    }
}

fn check_machine(v: &Value, ctx: &str) {
    let m = get(v, "machine", ctx);
    let busy = get(m, "cpu_busy_pct", ctx).as_array().unwrap_or_else(|| panic!("{ctx}.machine.cpu_busy_pct"));
    assert!(!busy.is_empty() && busy.iter().all(Value::is_number), "{ctx}.machine.cpu_busy_pct: {m}");
    let la = get(m, "loadavg", ctx).as_array().unwrap_or_else(|| panic!("{ctx}.machine.loadavg"));
    assert!(la.len() == 3 && la.iter().all(Value::is_number), "{ctx}.machine.loadavg: {m}");
    assert!(get(m, "loadavg_text", ctx).is_string());
}

fn check_summary(v: &Value, key: &str, ctx: &str) {
    let s = get(v, key, ctx);
    for k in ["p50", "p99", "p999", "max"] {
        assert!(num(s, k, &format!("{ctx}.{key}")).is_finite());
    }
}

#[test]
fn quick_smoke_run_writes_a_complete_report() {
    // Prerequisites (.ci/run provides both): their absence fails the test.
    if let Err(e) = find_cyclictest(None) {
        panic!("this smoke run needs cyclictest: {e:#}");
    }
    assert_eq!(nix::unistd::geteuid().as_raw(), 0, "this smoke run needs root: cyclictest runs SCHED_FIFO with mlockall (CI runs as root)");
    let out = tempfile::Builder::new().prefix("rtarm-jitter-test-").tempdir().unwrap();
    let args = ["bench", "jitter", "--quick", "--rates", "1000", "--load", "idle", "--pairs", "1", "--seconds", "1"];
    let o = Command::new(rtarm_bin())
        .args(args)
        .arg("--out")
        .arg(out.path())
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
        .output()
        .expect("rtarm runs");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "rtarm bench jitter failed: {}\nstdout:\n{stdout}\nstderr:\n{stderr}", o.status);

    let text = std::fs::read_to_string(out.path().join("jitter.json")).expect("jitter.json written");
    let r: Value = serde_json::from_str(&text).expect("jitter.json is JSON");
    let goals = get(&r, "goals", "report");
    for k in ["ratio_p50_max", "ratio_p90_max", "ratio_p99_max", "ratio_p999_max", "missed_periods_factor_max"] {
        num(goals, k, "goals");
    }
    assert!(get(goals, "statement", "goals").is_string());
    assert_eq!(get(goals, "cases", "goals").as_array().map(Vec::len), Some(1));
    let cases = get(&r, "cases", "report").as_array().expect("cases is an array");
    assert_eq!(cases.len(), 1);
    for (i, c) in cases.iter().enumerate() {
        let ctx = format!("cases[{i}]");
        assert_eq!(uint(c, "rate_hz", &ctx), 1000);
        assert_eq!(get(c, "load", &ctx).as_str(), Some("idle"));
        check_side(get(c, "daemon", &ctx), &format!("{ctx}.daemon"));
        check_side(get(c, "cyclictest", &ctx), &format!("{ctx}.cyclictest"));
        check_ratios(c, &ctx);
        let pairs = get(c, "pairs", &ctx).as_array().expect("pairs is an array");
        assert_eq!(pairs.len(), 1);
        for (j, p) in pairs.iter().enumerate() {
            let pctx = format!("{ctx}.pairs[{j}]");
            for side in ["daemon", "cyclictest"] {
                let s = get(p, side, &pctx);
                check_side(s, &format!("{pctx}.{side}"));
                check_machine(s, &format!("{pctx}.{side}"));
            }
            check_ratios(p, &pctx);
        }
        uint(c, "deadline_misses", &ctx);
        let missed = get(c, "missed_periods", &ctx);
        uint(missed, "daemon", &ctx);
        uint(missed, "cyclictest", &ctx);
        check_summary(c, "round_trip_us", &ctx);
        check_summary(c, "compute_us", &ctx);
        let rt = get(c, "rt_granted", &ctx);
        for k in ["fifo", "mlock", "pinned"] {
            boolean(rt, k, &format!("{ctx}.rt_granted"));
        }
        let met = get(c, "goals_met", &ctx);
        for k in ["ratio_p50", "ratio_p90", "ratio_p99", "ratio_p999", "missed_periods", "all"] {
            boolean(met, k, &format!("{ctx}.goals_met"));
        }
        let plot = get(c, "plot", &ctx).as_str().expect("plot is a file name");
        assert_eq!(plot, "jitter_1000hz_idle.png");
        let png = std::fs::read(out.path().join(plot)).expect("the figure is written");
        assert!(png.starts_with(PNG_MAGIC), "{plot} is not a PNG");
    }
}

fn rtarm_fails(args: &[&str]) -> String {
    let out = tempfile::Builder::new().prefix("rtarm-jitter-test-").tempdir().unwrap();
    let o =
        Command::new(rtarm_bin()).args(args).arg("--out").arg(out.path()).output().expect("rtarm runs");
    assert_eq!(o.status.code(), Some(1), "{args:?} should fail with exit status 1");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn missing_cyclictest_names_the_package_to_install() {
    let e = rtarm_fails(&["bench", "jitter", "--quick", "--cyclictest", "/nonexistent/cyclictest"]);
    assert!(e.contains("--cyclictest = /nonexistent/cyclictest") && e.contains("apt-get install rt-tests"), "{e}");
}

#[test]
fn rate_without_a_whole_microsecond_period_is_rejected() {
    let e = rtarm_fails(&["bench", "jitter", "--rates", "1000,3000"]);
    assert!(e.contains("--rates = 3000 Hz is out of range"), "{e}");
    let e = rtarm_fails(&["bench", "jitter", "--seconds", "60"]);
    assert!(e.contains("--seconds = 60 is out of range"), "{e}");
}

/// The `rtarm` binary of this build (the CLI crate's; found next to the test executable).
fn rtarm_bin() -> std::path::PathBuf {
    rtarm_scenario::ipc_run::locate_binary("RTARM_BIN", "rtarm").expect("the rtarm binary is built (cargo build --release -p rtarm-launcher)")
}
