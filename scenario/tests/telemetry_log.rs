//! The telemetry log file: bit-exact round trips, the documented byte layout,
//! recovery from a damaged tail, the header errors, CSV export and the way back
//! from a log to the in-process trace, summary and figures.

use rtarm_ipc::alloc_count::{CountingAllocator, ThreadAllocations};
use rtarm_scenario::log_trace::{csv_columns, export_csv, plot_log, sample_from_wire, trace_from_log, write_csv};
use rtarm_scenario::runner::{self, Sample};
use rtarm_scenario::scenario::Scenario;
use rtarm_scenario::summary::Summary;
use rtarm_scenario::telemetry_log::{
    read_log, LogContents, LogError, LogMeta, LogWriter, LOG_FORMAT_VERSION, MAX_FRAME_LEN,
};
use rtarm_protocol::{telemetry_flags, Header, Telemetry, PROTOCOL_VERSION};
use std::path::{Path, PathBuf};

const PAPER_KS2: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/scenarios/paper-ks2.toml");

// ---- the workspace's counting allocator, for the no-allocation check of `append` ----

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

// ---- test data ----

/// splitmix64: a deterministic source of bit patterns.
struct Gen(u64);

/// Values a byte format gets wrong first.
const SPECIAL: [f64; 17] = [
    -0.0,
    0.0,
    f64::from_bits(1),                     // smallest subnormal, 4.9e-324
    f64::from_bits(0x000F_FFFF_FFFF_FFFF), // largest subnormal
    f64::MIN_POSITIVE,
    f64::MAX,
    f64::MIN,
    1e300,
    -1e-300,
    f64::INFINITY,
    f64::NEG_INFINITY,
    f64::from_bits(0x7FF8_0000_DEAD_BEEF), // quiet NaN with a payload
    f64::from_bits(0xFFF0_0000_0000_0001), // negative signalling NaN
    f64::EPSILON,
    0.1,
    -1.0 / 3.0,
    1.0,
];

impl Gen {
    fn u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// A special value, an arbitrary bit pattern, or a moderate value of either sign.
    fn f64(&mut self) -> f64 {
        let r = self.u64();
        match r % 4 {
            0 => SPECIAL[(r >> 8) as usize % SPECIAL.len()],
            1 => f64::from_bits(self.u64()),
            _ => self.u64() as i64 as f64 * 1e-18,
        }
    }
    fn arr<const K: usize>(&mut self) -> [f64; K] {
        std::array::from_fn(|_| self.f64())
    }
    /// Small, large and extreme integers (varints of every length).
    fn int(&mut self) -> u64 {
        let r = self.u64();
        match r % 4 {
            0 => [0, 1, 127, 128, u64::MAX, u64::MAX >> 1, 1 << 63][(r >> 8) as usize % 7],
            1 => r >> (r % 64),
            _ => self.u64(),
        }
    }
}

/// Telemetry message `k`: every field distinct and non-trivial.
fn telemetry(k: u64) -> Telemetry {
    let mut g = Gen(k.wrapping_mul(0xA24B_AED4_963E_E407) ^ 0x5EED);
    Telemetry {
        header: Header { protocol_version: PROTOCOL_VERSION, instance_id: g.int() as u32, seq: k, stamp_ns: g.int() },
        state_seq: g.int(),
        t_s: g.f64(),
        state_t_s: g.f64(),
        theta: g.arr(),
        theta_dot: g.arr(),
        x: g.arr(),
        x_dot: g.arr(),
        tau: g.arr(),
        x_d: g.arr(),
        e: g.arr(),
        beta: g.f64(),
        y_a: g.f64(),
        z: g.arr(),
        y: g.arr(),
        p: g.arr(),
        phi_hat: g.arr(),
        wake_latency_ns: g.int() as i64,
        compute_ns: g.int(),
        round_trip_ns: g.int(),
        deadline_misses: g.int(),
        projection_newton_steps: g.int() as u32,
        // Any bits but SAFE_COMMAND, which marks a stop record rather than a tick.
        flags: (g.int() as u32) & !telemetry_flags::SAFE_COMMAND,
        fault: g.int() as u32,
        fault_detail: g.int() as u32,
        skipped_periods: g.int(),
        rt_flags: g.int() as u32,
        rt_priority: g.int() as u32,
        heap_allocations: g.int() as u32,
        state_status: g.int() as u32,
        fault_count: g.int() as u32,
        resyncs: g.int() as u32,
        shaping_flags: g.int() as u32,
        param_revision: g.int() as u32,
        gains: g.arr(),
    }
}

/// Every field of `t` as bits, in declaration order (NaN payloads and -0 included).
fn bits(t: &Telemetry) -> Vec<u64> {
    let h = &t.header;
    let mut v = vec![h.protocol_version as u64, h.instance_id as u64, h.seq, h.stamp_ns, t.state_seq];
    let mut f = |xs: &[f64]| v.extend(xs.iter().map(|x| x.to_bits()));
    f(&[t.t_s, t.state_t_s]);
    f(&t.theta);
    f(&t.theta_dot);
    f(&t.x);
    f(&t.x_dot);
    f(&t.tau);
    f(&t.x_d);
    f(&t.e);
    f(&[t.beta, t.y_a]);
    f(&t.z);
    f(&t.y);
    f(&t.p);
    f(&t.phi_hat);
    v.extend([
        t.wake_latency_ns as u64,
        t.compute_ns,
        t.round_trip_ns,
        t.deadline_misses,
        t.projection_newton_steps as u64,
        t.flags as u64,
        t.fault as u64,
        t.fault_detail as u64,
        t.skipped_periods,
        t.rt_flags as u64,
        t.rt_priority as u64,
        t.heap_allocations as u64,
        t.state_status as u64,
        t.fault_count as u64,
        t.resyncs as u64,
        t.shaping_flags as u64,
        t.param_revision as u64,
    ]);
    v.extend(t.gains.iter().map(|x| x.to_bits()));
    v
}

fn assert_bit_identical(got: &[Telemetry], want: &[Telemetry]) {
    assert_eq!(got.len(), want.len());
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        assert_eq!(bits(g), bits(w), "frame {k} differs");
    }
}

fn meta(scenario_toml: &str) -> LogMeta {
    LogMeta {
        scenario_name: "paper-ks2".into(),
        scenario_toml: scenario_toml.into(),
        pacing: "lockstep".into(),
        rate_hz: 1000.0,
        created_unix_s: 1_767_225_600,
    }
}

fn paper_ks2_text() -> String {
    std::fs::read_to_string(PAPER_KS2).expect("checked-in scenario")
}

/// Writes a log of `frames` and returns its path.
fn write_log(dir: &Path, name: &str, m: &LogMeta, frames: &[Telemetry]) -> PathBuf {
    let path = dir.join(name);
    let mut w = LogWriter::create(&path, m).unwrap();
    for t in frames {
        w.append(t).unwrap();
    }
    assert_eq!(w.finish().unwrap(), frames.len() as u64);
    path
}

fn frames(n: u64) -> Vec<Telemetry> {
    (0..n).map(telemetry).collect()
}

/// Byte offsets of the frames, read with the documented layout alone: the start of
/// every frame (index 0 = the metadata frame), then the end of the last one.
fn frame_offsets(bytes: &[u8]) -> Vec<usize> {
    let mut at = 16;
    let mut offsets = vec![at];
    while at < bytes.len() {
        let len = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        at += 8 + len;
        offsets.push(at);
    }
    assert_eq!(at, bytes.len(), "frames end exactly at the end of the file");
    offsets
}

// ---- round trip and layout ----

#[test]
fn round_trip_of_1000_frames_is_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let want = frames(1000);
    let m = meta(&paper_ks2_text());
    let path = write_log(dir.path(), "run.log", &m, &want);
    let got = read_log(&path).unwrap();
    assert_eq!(got.meta, m);
    assert_eq!(got.truncation, None);
    assert_bit_identical(&got.frames, &want);
    // The generator did reach the special values.
    let all: Vec<u64> = want.iter().flat_map(bits).collect();
    for x in [-0.0f64, f64::from_bits(1), f64::MAX, f64::from_bits(0xFFF0_0000_0000_0001)] {
        assert!(all.contains(&x.to_bits()), "{x:e} not exercised");
    }
    assert!(want.iter().any(|t| t.compute_ns == u64::MAX) && want.iter().any(|t| t.wake_latency_ns < 0));
}

#[test]
fn file_is_laid_out_as_documented() {
    let dir = tempfile::tempdir().unwrap();
    let want = frames(50);
    let m = meta("name = \"x\"");
    let path = write_log(dir.path(), "run.log", &m, &want);
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[0..8], b"RTARMLOG");
    assert_eq!(bytes[8..12], 1u32.to_le_bytes());
    assert_eq!(bytes[12..16], PROTOCOL_VERSION.to_le_bytes());
    let offsets = frame_offsets(&bytes);
    assert_eq!(offsets.len(), 1 + want.len() + 1);
    for (i, w) in offsets.windows(2).enumerate() {
        let (start, end) = (w[0], w[1]);
        let len = u32::from_le_bytes(bytes[start..start + 4].try_into().unwrap()) as usize;
        let crc = u32::from_le_bytes(bytes[start + 4..start + 8].try_into().unwrap());
        let payload = &bytes[start + 8..end];
        assert_eq!(payload.len(), len);
        assert_eq!(crc, crc32fast::hash(payload), "frame {i} CRC");
        if i == 0 {
            assert_eq!(postcard::from_bytes::<LogMeta>(payload).unwrap(), m);
            assert_eq!(payload, postcard::to_stdvec(&m).unwrap());
        } else {
            assert_eq!(payload, postcard::to_stdvec(&want[i - 1]).unwrap(), "frame {i} payload");
        }
    }
}

#[test]
fn append_does_not_allocate_after_warm_up() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.log");
    let mut w = LogWriter::create(&path, &meta("")).unwrap();
    // The largest Telemetry encoding (every varint at its longest) warms the buffer up.
    let mut big = telemetry(0);
    big.header = Header { protocol_version: u32::MAX, instance_id: u32::MAX, seq: u64::MAX, stamp_ns: u64::MAX };
    (big.state_seq, big.compute_ns, big.round_trip_ns, big.deadline_misses) = (u64::MAX, u64::MAX, u64::MAX, u64::MAX);
    (big.wake_latency_ns, big.projection_newton_steps, big.flags, big.fault) = (i64::MIN, u32::MAX, u32::MAX, u32::MAX);
    w.append(&big).unwrap();
    let msgs = frames(2000);
    CountingAllocator::mark_installed();
    // This thread's allocations only (other test threads are not counted).
    let before = ThreadAllocations::now().expect("CountingAllocator is the global allocator");
    for t in &msgs {
        w.append(t).unwrap();
    }
    let during = ThreadAllocations::now().unwrap().since(before);
    assert_eq!(during, ThreadAllocations::default(), "allocations in 2000 appends");
    assert_eq!(w.finish().unwrap(), 2001);
}

// ---- damaged files ----

#[test]
fn truncated_file_keeps_the_complete_frames_before_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let want = frames(100);
    let path = write_log(dir.path(), "run.log", &meta(&paper_ks2_text()), &want);
    let bytes = std::fs::read(&path).unwrap();
    let offsets = frame_offsets(&bytes);
    let (last, end) = (offsets[100], offsets[101]); // the 100th telemetry frame
    let payload_len = end - last - 8;
    assert!(payload_len > 100);

    // (cut, frames kept, None = no truncation or Some((dropped bytes, reason fragment)))
    type Case<'a> = (usize, usize, Option<(usize, &'a str)>);
    let cases: [Case; 8] = [
        (end, 100, None),
        (last, 99, None),
        (last + 2, 99, Some((2, "length field cut short (2 of 4 bytes)"))),
        (last + 4, 99, Some((4, "CRC field cut short (0 of 4 bytes)"))),
        (last + 7, 99, Some((7, "CRC field cut short (3 of 4 bytes)"))),
        (last + 8, 99, Some((8, &format!("payload cut short (0 of {payload_len} bytes)")))),
        (last + 8 + payload_len / 2, 99, Some((8 + payload_len / 2, "payload cut short"))),
        (end - 1, 99, Some((8 + payload_len - 1, &format!("payload cut short ({} of", payload_len - 1)))),
    ];
    for (cut, kept, trunc) in cases {
        let cut_path = dir.path().join(format!("cut-{cut}.log"));
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let got = read_log(&cut_path).unwrap();
        assert_bit_identical(&got.frames, &want[..kept]);
        match trunc {
            None => assert_eq!(got.truncation, None, "cut at {cut}"),
            Some((dropped, reason)) => {
                let t = got.truncation.unwrap_or_else(|| panic!("cut at {cut}: no truncation reported"));
                assert_eq!((t.valid_bytes, t.dropped_bytes), (last as u64, dropped as u64), "cut at {cut}");
                assert!(t.reason.contains(reason), "cut at {cut}: reason {:?}", t.reason);
            }
        }
    }
}

#[test]
fn flipped_byte_in_the_last_payload_is_a_crc_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    let want = frames(100);
    let path = write_log(dir.path(), "run.log", &meta(""), &want);
    let mut bytes = std::fs::read(&path).unwrap();
    let offsets = frame_offsets(&bytes);
    let (last, end) = (offsets[100], offsets[101]);
    bytes[last + 8 + (end - last - 8) / 2] ^= 0x10;
    std::fs::write(&path, &bytes).unwrap();
    let got = read_log(&path).unwrap();
    assert_bit_identical(&got.frames, &want[..99]);
    let t = got.truncation.unwrap();
    assert_eq!((t.valid_bytes, t.dropped_bytes), (last as u64, (end - last) as u64));
    assert!(t.reason.starts_with("CRC mismatch: stored 0x"), "{}", t.reason);
}

#[test]
fn damage_in_the_middle_costs_only_the_damaged_frame() {
    let dir = tempfile::tempdir().unwrap();
    let want = frames(100);
    let path = write_log(dir.path(), "run.log", &meta(""), &want);
    let good = std::fs::read(&path).unwrap();
    let offsets = frame_offsets(&good);
    // Frame 51 (telemetry frame 50): a CRC bit flipped; frame 11: a payload byte;
    // frame 71: its length field.
    for (frame, byte) in [(51usize, 5usize), (11, 40), (71, 1)] {
        let mut bytes = good.clone();
        bytes[offsets[frame] + byte] ^= 0x01;
        std::fs::write(&path, &bytes).unwrap();
        let got = read_log(&path).unwrap();
        let k = frame - 1;
        let kept: Vec<_> = want[..k].iter().chain(&want[k + 1..]).copied().collect();
        assert_bit_identical(&got.frames, &kept);
        assert_eq!(got.truncation, None, "frame {frame}");
        assert_eq!(got.skipped.len(), 1, "frame {frame}: {:?}", got.skipped);
        let s = &got.skipped[0];
        assert_eq!((s.at, s.bytes), (offsets[frame] as u64, (offsets[frame + 1] - offsets[frame]) as u64), "frame {frame}");
        assert!(!got.is_intact());
    }
    // Two damaged frames in a row and one further on: three frames lost, two skips.
    let mut bytes = good.clone();
    for frame in [30usize, 31, 60] {
        bytes[offsets[frame] + 8] ^= 0x80;
    }
    std::fs::write(&path, &bytes).unwrap();
    let got = read_log(&path).unwrap();
    assert_eq!(got.frames.len(), 97);
    assert_eq!(got.skipped.iter().map(|s| (s.at, s.bytes)).collect::<Vec<_>>(), vec![
        (offsets[30] as u64, (offsets[32] - offsets[30]) as u64),
        (offsets[60] as u64, (offsets[61] - offsets[60]) as u64)
    ]);
    assert!(got.skipped[0].reason.starts_with("CRC mismatch"), "{}", got.skipped[0].reason);
}

#[test]
fn length_above_one_mib_is_corruption() {
    let dir = tempfile::tempdir().unwrap();
    let want = frames(10);
    let path = write_log(dir.path(), "run.log", &meta(""), &want);
    let mut bytes = std::fs::read(&path).unwrap();
    let offsets = frame_offsets(&bytes);
    bytes[offsets[10]..offsets[10] + 4].copy_from_slice(&(MAX_FRAME_LEN + 1).to_le_bytes());
    // Pad so that the bogus length would even fit in the file.
    bytes.resize(bytes.len() + MAX_FRAME_LEN as usize + 8, 0);
    std::fs::write(&path, &bytes).unwrap();
    let got = read_log(&path).unwrap();
    assert_bit_identical(&got.frames, &want[..9]);
    let t = got.truncation.unwrap();
    assert_eq!((t.valid_bytes, t.dropped_bytes), (offsets[10] as u64, (bytes.len() - offsets[10]) as u64));
    assert!(t.reason.contains("1048577") && t.reason.contains("1048576"), "{}", t.reason);
}

#[test]
fn valid_crc_over_a_non_telemetry_payload_is_a_decode_failure() {
    let dir = tempfile::tempdir().unwrap();
    let want = frames(3);
    let path = write_log(dir.path(), "run.log", &meta(""), &want);
    let mut bytes = std::fs::read(&path).unwrap();
    let valid = bytes.len();
    let junk = [0xFFu8; 4]; // an unterminated varint, then the payload ends
    bytes.extend_from_slice(&(junk.len() as u32).to_le_bytes());
    bytes.extend_from_slice(&crc32fast::hash(&junk).to_le_bytes());
    bytes.extend_from_slice(&junk);
    std::fs::write(&path, &bytes).unwrap();
    let got = read_log(&path).unwrap();
    assert_bit_identical(&got.frames, &want);
    let t = got.truncation.unwrap();
    assert_eq!((t.valid_bytes, t.dropped_bytes), (valid as u64, 12));
    assert!(t.reason.contains("does not decode as Telemetry"), "{}", t.reason);
}

/// A `tracing` writer into a shared buffer.
#[derive(Clone, Default)]
struct Captured(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl std::io::Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn truncation_emits_one_warning_naming_file_frame_and_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_log(dir.path(), "run.log", &meta(""), &frames(100));
    let bytes = std::fs::read(&path).unwrap();
    let last = frame_offsets(&bytes)[100];
    std::fs::write(&path, &bytes[..last + 6]).unwrap();

    let captured = Captured::default();
    let writer = captured.clone();
    let subscriber = tracing_subscriber::fmt().with_writer(move || writer.clone()).with_ansi(false).finish();
    let got = tracing::subscriber::with_default(subscriber, || read_log(&path).unwrap());
    assert_eq!(got.frames.len(), 99);
    let text = String::from_utf8(captured.0.lock().unwrap().clone()).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 1, "{text}");
    let want = format!(
        "telemetry log {} is damaged at frame 100 (frame 0 is the metadata): CRC field cut short (2 of 4 bytes); \
         kept 99 telemetry frames ({last} bytes), dropped 6 bytes",
        path.display()
    );
    assert!(lines[0].contains("WARN") && lines[0].ends_with(&want), "{}", lines[0]);
}

// ---- header errors ----

/// A 5-frame log with `patch` applied to its first bytes; returns the read error.
fn read_patched(dir: &Path, name: &str, at: usize, patch: &[u8]) -> (PathBuf, LogError) {
    let path = write_log(dir, name, &meta(""), &frames(5));
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[at..at + patch.len()].copy_from_slice(patch);
    std::fs::write(&path, &bytes).unwrap();
    (path.clone(), read_log(&path).unwrap_err())
}

#[test]
fn bad_magic_is_an_error_naming_file_and_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let (path, err) = read_patched(dir.path(), "a.log", 0, b"NOTALOG!");
    assert!(matches!(&err, LogError::BadMagic { found, .. } if found == b"NOTALOG!"), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()) && msg.contains("b\"NOTALOG!\""), "{msg}");
}

#[test]
fn unsupported_log_format_version_is_an_error_naming_both_versions() {
    let dir = tempfile::tempdir().unwrap();
    let (path, err) = read_patched(dir.path(), "a.log", 8, &7u32.to_le_bytes());
    assert!(
        matches!(err, LogError::UnsupportedFormatVersion { found: 7, supported: LOG_FORMAT_VERSION, .. }),
        "{err:?}"
    );
    assert_eq!(
        err.to_string(),
        format!("telemetry log {} has log-format version 7; this build reads version 1 only", path.display())
    );
}

#[test]
fn protocol_version_mismatch_is_an_error_naming_both_versions() {
    let dir = tempfile::tempdir().unwrap();
    let (path, err) = read_patched(dir.path(), "a.log", 12, &(PROTOCOL_VERSION + 41).to_le_bytes());
    assert!(
        matches!(err, LogError::ProtocolVersionMismatch { found, expected: PROTOCOL_VERSION, .. } if found == PROTOCOL_VERSION + 41),
        "{err:?}"
    );
    assert_eq!(
        err.to_string(),
        format!(
            "telemetry log {} was written with protocol version {}; this build uses protocol version {}",
            path.display(),
            PROTOCOL_VERSION + 41,
            PROTOCOL_VERSION
        )
    );
}

#[test]
fn missing_or_corrupt_meta_and_short_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_log(dir.path(), "run.log", &meta("abc"), &frames(2));
    let bytes = std::fs::read(&path).unwrap();
    let offsets = frame_offsets(&bytes);

    let header_only = dir.path().join("header-only.log");
    std::fs::write(&header_only, &bytes[..16]).unwrap();
    let err = read_log(&header_only).unwrap_err();
    assert!(
        matches!(&err, LogError::BadMeta { reason, .. } if reason == "the file ends after the file header"),
        "{err:?}"
    );

    let cut_meta = dir.path().join("cut-meta.log");
    std::fs::write(&cut_meta, &bytes[..offsets[1] - 1]).unwrap();
    let err = read_log(&cut_meta).unwrap_err();
    assert!(matches!(&err, LogError::BadMeta { reason, .. } if reason.starts_with("payload cut short")), "{err:?}");

    let mut flipped = bytes.clone();
    flipped[offsets[1] - 1] ^= 1;
    let bad_meta = dir.path().join("bad-meta.log");
    std::fs::write(&bad_meta, &flipped).unwrap();
    let err = read_log(&bad_meta).unwrap_err();
    assert!(err.to_string().contains("metadata frame (frame 0) is missing or corrupt: CRC mismatch"), "{err}");

    let short = dir.path().join("short.log");
    std::fs::write(&short, &bytes[..11]).unwrap();
    assert!(matches!(read_log(&short).unwrap_err(), LogError::ShortHeader { len: 11, .. }));

    let missing = dir.path().join("missing.log");
    let err = read_log(&missing).unwrap_err();
    assert!(matches!(&err, LogError::Io { op: "open", .. }), "{err:?}");
    assert!(err.to_string().contains(&missing.display().to_string()));
}

// ---- CSV ----

fn column<'a>(names: &[String], row: &[&'a str], name: &str) -> &'a str {
    row[names.iter().position(|n| n == name).unwrap_or_else(|| panic!("no column {name}"))]
}

fn same_f64(text: &str, want: f64) -> bool {
    let got: f64 = text.parse().unwrap_or_else(|e| panic!("{text:?}: {e}"));
    // Display writes every NaN as "NaN": its sign and payload are not kept.
    got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan())
}

#[test]
fn csv_has_the_documented_columns_and_round_trips_every_value() {
    let want = frames(300);
    let contents = LogContents { meta: meta(""), frames: want.clone(), skipped: vec![], truncation: None };
    let mut out = Vec::new();
    write_csv(&contents, &mut out).unwrap();
    let text = String::from_utf8(out).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 1 + want.len());
    assert_eq!(
        lines[0],
        "seq,state_seq,t_s,state_t_s,theta1,theta2,theta3,theta_dot1,theta_dot2,theta_dot3,x1,x2,x_dot1,x_dot2,\
         tau1,tau2,tau3,x_d1,x_d2,e1,e2,e_norm,beta,y_a,z1,z2,z3,z_norm,y1,y2,y_norm,p1,p2,p3,p_norm,\
         phi_hat1,phi_hat2,phi_hat3,phi_hat4,phi_hat5,phi_hat6,phi_hat7,phi_hat8,phi_hat9,\
         wake_latency_ns,compute_ns,round_trip_ns,deadline_misses,projection_newton_steps,flags,fault,fault_detail,skipped_periods,rt_flags,rt_priority,heap_allocations,state_status,fault_count,resyncs,shaping_flags,\
         param_revision,gain_alpha,gain_sigma1,gain_sigma2,gain_k_n,gain_k_y,gain_k_s"
    );
    let names = csv_columns();
    assert_eq!(names.join(","), lines[0]);
    assert_eq!(names.len(), 67);
    for (t, line) in want.iter().zip(&lines[1..]) {
        let row: Vec<&str> = line.split(',').collect();
        assert_eq!(row.len(), names.len(), "row {line}");
        let c = |name| column(&names, &row, name);
        assert_eq!(c("seq"), t.header.seq.to_string());
        assert_eq!(c("wake_latency_ns"), t.wake_latency_ns.to_string());
        assert_eq!(c("compute_ns").parse::<u64>().unwrap(), t.compute_ns);
        assert_eq!(c("fault").parse::<u32>().unwrap(), t.fault);
        assert_eq!(c("param_revision").parse::<u32>().unwrap(), t.param_revision);
        let floats = [
            ("t_s", t.t_s),
            ("state_t_s", t.state_t_s),
            ("theta1", t.theta[0]),
            ("theta3", t.theta[2]),
            ("x_dot2", t.x_dot[1]),
            ("tau2", t.tau[1]),
            ("e2", t.e[1]),
            ("e_norm", (t.e[0] * t.e[0] + t.e[1] * t.e[1]).sqrt()),
            ("beta", t.beta),
            ("z3", t.z[2]),
            ("p1", t.p[0]),
            ("phi_hat1", t.phi_hat[0]),
            ("phi_hat9", t.phi_hat[8]),
            ("gain_alpha", t.gains[0]),
            ("gain_k_s", t.gains[5]),
        ];
        for (name, v) in floats {
            assert!(same_f64(c(name), v), "seq {}: {name} = {:?}, want {v:e}", t.header.seq, c(name));
        }
    }
    // The extreme values are among them (Display writes them without an exponent).
    assert!(text.contains(",-0,") && text.contains(",NaN,") && text.contains(",inf,") && text.contains(",-inf,"));
}

#[test]
fn export_csv_writes_one_row_per_frame_to_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let want = frames(20);
    let log = write_log(dir.path(), "run.log", &meta(""), &want);
    let out = dir.path().join("run.csv");
    export_csv(&log, Some(&out)).unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 21);
    assert!(lines[20].starts_with("19,"));
}

// ---- back to the in-process trace ----

#[test]
fn trace_from_log_parses_the_scenario_and_copies_every_field() {
    let text = paper_ks2_text();
    let mut want = frames(200);
    want[0].flags = telemetry_flags::PROJECTION_ACTIVE;
    want[1].flags = !(telemetry_flags::PROJECTION_ACTIVE | telemetry_flags::SAFE_COMMAND);
    let contents = LogContents { meta: meta(&text), frames: want.clone(), skipped: vec![], truncation: None };
    let (scenario, trace) = trace_from_log(&contents).unwrap();
    // A stop record (SAFE_COMMAND) is not a control tick.
    let mut with_stop = contents.clone();
    with_stop.frames.push(Telemetry { flags: telemetry_flags::SAFE_COMMAND | telemetry_flags::FINAL, ..want[199] });
    assert_eq!(trace_from_log(&with_stop).unwrap().1.samples.len(), 200);
    let expected = Scenario::parse(&text, "paper-ks2.toml").unwrap();
    assert_eq!(scenario, expected);
    assert_eq!(scenario.name, "paper-ks2");
    assert!(trace.fault.is_none());
    assert_eq!(trace.phi_true, runner::build(&expected).unwrap().0.phi());
    assert_eq!(trace.samples.len(), 200);
    for (s, t) in trace.samples.iter().zip(&want) {
        let b = |xs: &[f64]| xs.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let (p, tm) = (&s.plant, &s.telemetry);
        assert_eq!(p.t_s.to_bits(), t.state_t_s.to_bits());
        assert_eq!(b(p.theta.as_slice()), b(&t.theta));
        assert_eq!(b(p.theta_dot.as_slice()), b(&t.theta_dot));
        assert_eq!(b(p.x.as_slice()), b(&t.x));
        assert_eq!(b(p.x_dot.as_slice()), b(&t.x_dot));
        assert_eq!(b(s.tau.as_slice()), b(&t.tau));
        assert_eq!(tm.t_s.to_bits(), t.t_s.to_bits());
        assert_eq!(b(tm.x_d.as_slice()), b(&t.x_d));
        assert_eq!(b(tm.e.as_slice()), b(&t.e));
        assert_eq!((tm.beta.to_bits(), tm.y_a.to_bits()), (t.beta.to_bits(), t.y_a.to_bits()));
        assert_eq!(b(tm.z.as_slice()), b(&t.z));
        assert_eq!(b(tm.y.as_slice()), b(&t.y));
        assert_eq!(b(tm.p.as_slice()), b(&t.p));
        assert_eq!(b(tm.phi_hat.as_slice()), b(&t.phi_hat));
        assert_eq!(tm.projection_active, t.flags & telemetry_flags::PROJECTION_ACTIVE != 0);
        assert_eq!(tm.projection_newton_steps, t.projection_newton_steps);
    }
    assert!(trace.samples[0].telemetry.projection_active);
    assert!(!trace.samples[1].telemetry.projection_active);
}

#[test]
fn trace_from_log_rejects_a_bad_embedded_scenario() {
    let contents = LogContents { meta: meta("name = 3"), frames: vec![], skipped: vec![], truncation: None };
    let err = trace_from_log(&contents).unwrap_err();
    assert!(format!("{err:#}").contains("embedded in the telemetry log"), "{err:#}");
}

/// What the daemon publishes for one in-process sample (the test's own copy).
fn wire_from_sample(k: u64, s: &Sample) -> Telemetry {
    let tm = &s.telemetry;
    Telemetry {
        header: Header::new(7, k, 1000 * k),
        state_seq: k,
        t_s: tm.t_s,
        state_t_s: s.plant.t_s,
        theta: s.plant.theta.into(),
        theta_dot: s.plant.theta_dot.into(),
        x: s.plant.x.into(),
        x_dot: s.plant.x_dot.into(),
        tau: s.tau.into(),
        x_d: tm.x_d.into(),
        e: tm.e.into(),
        beta: tm.beta,
        y_a: tm.y_a,
        z: tm.z.into(),
        y: tm.y.into(),
        p: tm.p.into(),
        phi_hat: tm.phi_hat.into(),
        projection_newton_steps: tm.projection_newton_steps,
        flags: if tm.projection_active { telemetry_flags::PROJECTION_ACTIVE } else { 0 },
        ..Telemetry::default()
    }
}

#[test]
fn plot_log_gives_the_summary_of_the_in_process_run() {
    let text = paper_ks2_text();
    assert!(text.contains("duration-s = 45.0\n"));
    let short = text.replace("duration-s = 45.0\n", "duration-s = 1.5\n");
    let scenario = Scenario::parse(&short, "paper-ks2 shortened").unwrap();
    let trace = runner::run(&scenario).unwrap();
    assert!(trace.fault.is_none());
    assert_eq!(trace.samples.len(), 1501);
    assert!(trace.samples.iter().any(|s| s.telemetry.projection_active), "the run exercises the projection");

    let dir = tempfile::tempdir().unwrap();
    let wire: Vec<Telemetry> = trace.samples.iter().enumerate().map(|(k, s)| wire_from_sample(k as u64, s)).collect();
    let log = write_log(dir.path(), "run.log", &meta(&short), &wire);
    let samples: Vec<Sample> = read_log(&log).unwrap().frames.iter().map(sample_from_wire).collect();
    assert_eq!(samples, trace.samples, "wire -> log -> sample is lossless");

    let out = dir.path().join("figures");
    let written = plot_log(&log, &out).unwrap();
    let names: Vec<String> = written.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(
        names,
        [
            "fig1_task_path.png",
            "fig2_beta.png",
            "fig3_tracking_error.png",
            "fig4_phi_hat.png",
            "fig5_joints.png",
            "summary.json"
        ]
    );
    for p in &written {
        assert!(std::fs::metadata(p).unwrap().len() > 0, "{} is empty", p.display());
    }
    let reference = dir.path().join("reference.json");
    Summary::new(&scenario, &trace).write_json(&reference).unwrap();
    assert_eq!(std::fs::read_to_string(out.join("summary.json")).unwrap(), std::fs::read_to_string(reference).unwrap());
}
