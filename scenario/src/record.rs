//! `rtarm record`: a standalone recorder of a running instance's telemetry into MCAP
//! files (docs/recording.md, "rtarm record").
//!
//! It is a plain SCHED_OTHER process with its own iceoryx2 subscriber on the telemetry
//! service: in timer and plant pacing the controller publishes with back-pressure
//! `DiscardData`, so a recorder that falls behind loses messages (counted from the
//! sequence numbers, as gaps) and never slows the control loop. It drops its subscriber
//! after a run's FINAL message (the controller waits for its recorders to leave before it
//! exits) and subscribes again for the next run. A file is finished (summary and index
//! written, a valid MCAP) on rotation, at the end of a run, on SIGINT/SIGTERM and at
//! `--duration-s`; a recorder killed with SIGKILL leaves a file without summary whose
//! finished chunks (about a second each) `mcap recover` (the MCAP CLI) restores; rtarm's own
//! reader ([`crate::mcap_log::read_mcap`]) needs a finished file.

use crate::mcap_log::McapWriter;
use crate::telemetry_log::LogMeta;
use anyhow::Context as _;
use rtarm_ipc::{shutdown, Inbox, IpcConfig, PubSubSettings, WakeStrategy};
use rtarm_protocol::{telemetry_flags, Instance, Telemetry};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What to record and where.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub ipc: IpcConfig,
    /// Directory of the MCAP files (created if missing).
    pub out_dir: PathBuf,
    /// Start a new file once the current one holds this many telemetry messages' worth of
    /// bytes (compressed size is not known until a chunk closes; the estimate is ~700 B
    /// per tick before compression). `None`: no size limit.
    pub rotate_bytes: Option<u64>,
    /// Start a new file after this long. `None`: no time limit.
    pub rotate_after: Option<Duration>,
    /// Stop after this long (`None`: until a signal).
    pub duration: Option<Duration>,
    /// Stop after the first run's FINAL message.
    pub one_run: bool,
}

/// What a recorder did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordReport {
    pub files: Vec<PathBuf>,
    pub messages: u64,
    /// Telemetry messages missing between received ones (sequence-number jumps).
    pub gaps: u64,
    pub runs: u64,
}

/// Telemetry bytes per tick assumed for `rotate_bytes` (CDR size of both messages).
const BYTES_PER_TICK: u64 = 700;

struct Segment {
    writer: McapWriter<std::io::BufWriter<std::fs::File>>,
    path: PathBuf,
    opened: Instant,
    ticks: u64,
}

/// Records until a signal, `duration` or (with `one_run`) the end of a run.
pub fn record(o: &RecordOptions) -> anyhow::Result<RecordReport> {
    std::fs::create_dir_all(&o.out_dir).with_context(|| format!("cannot create {}", o.out_dir.display()))?;
    let instance = Instance::new(&o.ipc.instance)?;
    let node = rtarm_ipc::open_node(&o.ipc, "rtarm-record")?;
    let started = Instant::now();
    let mut report = RecordReport::default();
    let mut inbox = Some(open_inbox(&node, &instance)?);
    let mut seg: Option<Segment> = None;
    let mut next_seq: Option<u64> = None;
    let mut first_t: Option<f64> = None;
    let mut file_index = 0u32;
    let mut next_status = Instant::now() + Duration::from_secs(1);
    let mut since_status = (0u64, 0u64);
    loop {
        if shutdown::requested() || o.duration.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        let mut got = false;
        while let Some(m) = match &inbox {
            Some(i) => i.try_recv()?,
            None => None,
        } {
            got = true;
            // A new run (a restarted controller counts from 0 again) starts a new file.
            if next_seq.is_some_and(|n| m.header.seq < n.saturating_sub(1)) {
                finish(&mut seg, &mut report)?;
                next_seq = None;
            }
            if let Some(n) = next_seq {
                if m.header.seq > n {
                    report.gaps += m.header.seq - n;
                    since_status.1 += m.header.seq - n;
                }
            }
            next_seq = Some(m.header.seq + 1);
            let rotate = seg.as_ref().is_some_and(|s| {
                o.rotate_bytes.is_some_and(|b| s.ticks * BYTES_PER_TICK >= b) || o.rotate_after.is_some_and(|d| s.opened.elapsed() >= d)
            });
            if rotate {
                finish(&mut seg, &mut report)?;
            }
            if seg.is_none() {
                let rate_hz = match first_t {
                    Some(t0) if m.t_s > t0 => 1.0 / (m.t_s - t0),
                    _ => 0.0,
                };
                seg = Some(open_segment(o, &mut file_index, rate_hz)?);
            }
            first_t.get_or_insert(m.t_s);
            let s = seg.as_mut().expect("opened above");
            s.writer.append(&m).with_context(|| format!("cannot write {}", s.path.display()))?;
            s.ticks += 1;
            report.messages += 1;
            since_status.0 += 1;
            if m.flags & telemetry_flags::FINAL != 0 {
                // Leave, so the controller can exit; finish the run's file.
                inbox = None;
                report.runs += 1;
                finish(&mut seg, &mut report)?;
                next_seq = None;
                first_t = None;
                if o.one_run {
                    return Ok(report);
                }
            }
        }
        if inbox.is_none() {
            // Between runs: subscribe again once this run's controller is gone. It waits
            // for its telemetry subscribers to leave (at most TELEMETRY_LINGER) after its
            // last message; subscribing earlier would hold it up. A controller that starts
            // again sooner than this loses its first messages to the recorder.
            let until = Instant::now() + rtarm_daemon::runtime::TELEMETRY_LINGER + Duration::from_millis(500);
            while Instant::now() < until && !shutdown::requested() {
                std::thread::sleep(Duration::from_millis(20));
            }
            inbox = Some(open_inbox(&node, &instance)?);
        }
        if Instant::now() >= next_status {
            next_status += Duration::from_secs(1);
            tracing::info!(messages = since_status.0, gaps = since_status.1, total = report.messages, "recording");
            since_status = (0, 0);
        }
        if !got {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    finish(&mut seg, &mut report)?;
    Ok(report)
}

fn open_inbox(node: &rtarm_ipc::Node, instance: &Instance) -> anyhow::Result<Inbox<Telemetry>> {
    Ok(Inbox::<Telemetry>::open(node, &instance.telemetry_service(), None, PubSubSettings::TELEMETRY, WakeStrategy::Spin, 0)?)
}

fn open_segment(o: &RecordOptions, index: &mut u32, rate_hz: f64) -> anyhow::Result<Segment> {
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let path = o.out_dir.join(format!("{}-{now}-{:04}.mcap", crate::mcap_log::topic_name_part(&o.ipc.instance), *index));
    *index += 1;
    let meta = LogMeta { scenario_name: format!("live {}", o.ipc.instance), scenario_toml: String::new(), pacing: "live".into(), rate_hz, created_unix_s: now };
    let writer = McapWriter::create(&path, &meta, &o.ipc.instance)?;
    tracing::info!(file = %path.display(), "recording into");
    Ok(Segment { writer, path, opened: Instant::now(), ticks: 0 })
}

fn finish(seg: &mut Option<Segment>, report: &mut RecordReport) -> anyhow::Result<()> {
    if let Some(s) = seg.take() {
        s.writer.finish().with_context(|| format!("cannot finish {}", s.path.display()))?;
        report.files.push(s.path);
    }
    Ok(())
}

/// The files of a recorder's output directory, oldest first (their names sort by time and index).
pub fn recorded_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|e| e == "mcap")).collect();
    v.sort();
    Ok(v)
}
