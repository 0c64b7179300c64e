//! Telemetry log files: every [`Telemetry`] message the controller published,
//! in order, after one metadata frame that says which scenario produced them.
//!
//! # Format (log-format version 1)
//!
//! All integers of the file header and of the frame headers are little-endian.
//!
//! File header, 16 bytes:
//!
//! | offset | size | content                                                          |
//! |-------:|-----:|------------------------------------------------------------------|
//! |      0 |    8 | magic, the ASCII bytes `RTARMLOG` (`52 54 41 52 4D 4C 4F 47`)     |
//! |      8 |    4 | u32 log-format version, [`LOG_FORMAT_VERSION`] = 1               |
//! |     12 |    4 | u32 wire-protocol version, [`rtarm_protocol::PROTOCOL_VERSION`]  |
//!
//! Then frames, back to back from offset 16 to the end of the file. A frame is
//!
//! | offset | size | content                                                          |
//! |-------:|-----:|------------------------------------------------------------------|
//! |      0 |    4 | u32 payload length L, in bytes (at most [`MAX_FRAME_LEN`] = 1 MiB) |
//! |      4 |    4 | u32 CRC-32 of the L payload bytes (IEEE 802.3 / zlib CRC-32: reflected polynomial `0xEDB88320`, initial value and final XOR `0xFFFFFFFF`; what `crc32fast` computes) |
//! |      8 |    L | payload: the postcard 1.x encoding of one value                  |
//!
//! * Frame 0 is the metadata frame; its payload is a [`LogMeta`]. Every later frame's
//!   payload is one [`Telemetry`] message, in publication order. Messages number
//!   frames in file order from 0, so telemetry frame k (0-based) is frame k + 1.
//! * The payload is the postcard encoding of the Rust struct, fields in declaration
//!   order, no field names and no padding: unsigned integers (`u32`, `u64`) as
//!   LEB128 varints (7 bits per byte, least significant group first, high bit set
//!   on every byte but the last), `i64` zigzag-mapped (`(n << 1) ^ (n >> 63)`) and
//!   then varint, `f64` as its 8 IEEE-754 bytes little-endian, a fixed-size array
//!   `[T; K]` as its K elements with no length prefix, a `String` as a varint byte
//!   length followed by the UTF-8 bytes. The payload must be consumed exactly; a
//!   frame with bytes left over after the value is corrupt.
//! * Because the payload follows the layout of `Telemetry`, a change of that struct
//!   is a [`rtarm_protocol::PROTOCOL_VERSION`] bump, and a reader rejects a log
//!   whose protocol version is not its own rather than misreading it.
//!
//! # Reading
//!
//! A recorder that is killed leaves a partial last frame, and a disk can flip a
//! byte anywhere. [`read_log`] reads frames in order; at a frame that is
//! incomplete or corrupt — length or CRC field cut short, payload cut short,
//! length above [`MAX_FRAME_LEN`], CRC mismatch, payload that does not decode —
//! it **resynchronises**: it searches the following bytes for the next offset at
//! which a complete telemetry frame (length at most [`MAX_RESYNC_LEN`], matching
//! CRC, exact decode) begins, skips to it and goes on, so one damaged frame costs
//! that frame, not the rest of the file. Each skipped stretch is a [`Skip`]; a
//! damaged tail with no valid frame after it is the [`Truncation`]; both are
//! logged once (`tracing` warnings). Only a file that is not a usable log at all
//! is an error ([`LogError`]): unreadable, bad magic, unsupported log-format
//! version, protocol-version mismatch, missing or corrupt metadata frame.

use rtarm_protocol::Telemetry;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// The 8 bytes every telemetry log starts with.
pub const MAGIC: [u8; 8] = *b"RTARMLOG";
/// Version of the file layout described in the module documentation.
pub const LOG_FORMAT_VERSION: u32 = 1;
/// Size of the file header (magic, log-format version, protocol version), bytes.
pub const FILE_HEADER_LEN: usize = 16;
/// Size of a frame header (payload length, CRC-32), bytes.
pub const FRAME_HEADER_LEN: usize = 8;
/// Largest payload length a frame may declare, bytes (1 MiB); a longer one is corruption.
pub const MAX_FRAME_LEN: u32 = 1 << 20;

/// Payload of the first frame: what produced the telemetry that follows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogMeta {
    /// The scenario's `name`.
    pub scenario_name: String,
    /// The scenario file's full text (TOML), so the log alone reproduces the run.
    pub scenario_toml: String,
    /// How the controller was paced (for example `lockstep` or `timer`).
    pub pacing: String,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Wall-clock creation time of the log, seconds since the Unix epoch.
    pub created_unix_s: u64,
}

/// Errors that make a file unusable as a telemetry log.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("cannot {op} telemetry log {path}: {source}")]
    Io { op: &'static str, path: String, source: io::Error },
    #[error("{path} is not an rtarm telemetry log: it is {len} bytes long, shorter than the {FILE_HEADER_LEN}-byte file header")]
    ShortHeader { path: String, len: u64 },
    #[error("{path} is not an rtarm telemetry log: it starts with b\"{}\", expected b\"RTARMLOG\"", found.escape_ascii())]
    BadMagic { path: String, found: [u8; 8] },
    #[error("telemetry log {path} has log-format version {found}; this build reads version {supported} only")]
    UnsupportedFormatVersion { path: String, found: u32, supported: u32 },
    #[error(
        "telemetry log {path} was written with protocol version {found}; this build uses protocol version {expected}"
    )]
    ProtocolVersionMismatch { path: String, found: u32, expected: u32 },
    #[error("telemetry log {path}: the metadata frame (frame 0) is missing or corrupt: {reason}")]
    BadMeta { path: String, reason: String },
    #[error("cannot encode frame {frame} of telemetry log {path}: {source}")]
    Encode { path: String, frame: u64, source: postcard::Error },
    #[error("cannot write frame {frame} of telemetry log {path}: its payload is {len} bytes, above the {MAX_FRAME_LEN}-byte limit")]
    FrameTooLarge { path: String, frame: u64, len: usize },
}

/// Where and why [`read_log`] stopped before the end of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Truncation {
    /// Bytes from the start of the file to the end of the last complete, valid frame.
    pub valid_bytes: u64,
    /// Bytes after `valid_bytes` that were not used (file length - `valid_bytes`).
    pub dropped_bytes: u64,
    /// What was wrong with the first frame that was not used.
    pub reason: String,
}

/// A damaged stretch in the middle of a log that [`read_log`] skipped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skip {
    /// File offset of the first byte skipped (the start of the damaged frame).
    pub at: u64,
    /// Bytes skipped up to the next valid frame.
    pub bytes: u64,
    /// What was wrong with the damaged frame.
    pub reason: String,
}

/// Longest payload a resynchronisation accepts as a telemetry frame, bytes (an
/// encoded [`Telemetry`] is shorter than the struct; this also bounds the work
/// of the search at each offset).
pub const MAX_RESYNC_LEN: u32 = 2 * std::mem::size_of::<Telemetry>() as u32;

/// Everything [`read_log`] recovered from a log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogContents {
    pub meta: LogMeta,
    /// The telemetry frames, in file order (those of skipped stretches left out).
    pub frames: Vec<Telemetry>,
    /// Damaged stretches skipped in the middle of the file; empty for an intact log.
    pub skipped: Vec<Skip>,
    /// `None` when the file ended exactly after a valid frame.
    pub truncation: Option<Truncation>,
}

impl LogContents {
    /// Whether every byte of the file was used (no skip, no truncation).
    pub fn is_intact(&self) -> bool {
        self.skipped.is_empty() && self.truncation.is_none()
    }
}

/// The 16-byte file header of a log written by this build.
fn file_header() -> [u8; FILE_HEADER_LEN] {
    let mut h = [0u8; FILE_HEADER_LEN];
    h[0..8].copy_from_slice(&MAGIC);
    h[8..12].copy_from_slice(&LOG_FORMAT_VERSION.to_le_bytes());
    h[12..16].copy_from_slice(&rtarm_protocol::PROTOCOL_VERSION.to_le_bytes());
    h
}

/// Why a frame could not be encoded.
#[derive(Debug)]
enum EncodeError {
    Postcard(postcard::Error),
    TooLarge(usize),
}

/// Replaces the contents of `buf` with one whole frame (length, CRC, payload) of
/// `value`. Keeps `buf`'s capacity, so a reused buffer stops allocating once it
/// has held the largest frame.
fn encode_frame<T: Serialize + ?Sized>(value: &T, buf: &mut Vec<u8>) -> Result<(), EncodeError> {
    let mut b = std::mem::take(buf);
    b.clear();
    b.extend_from_slice(&[0u8; FRAME_HEADER_LEN]);
    b = postcard::to_extend(value, b).map_err(EncodeError::Postcard)?;
    let len = b.len() - FRAME_HEADER_LEN;
    if len > MAX_FRAME_LEN as usize {
        return Err(EncodeError::TooLarge(len));
    }
    let crc = crc32fast::hash(&b[FRAME_HEADER_LEN..]);
    b[0..4].copy_from_slice(&(len as u32).to_le_bytes());
    b[4..8].copy_from_slice(&crc.to_le_bytes());
    *buf = b;
    Ok(())
}

/// Writes a telemetry log: the header and metadata frame at creation, then one
/// frame per [`LogWriter::append`].
#[derive(Debug)]
pub struct LogWriter {
    path: PathBuf,
    out: BufWriter<File>,
    /// Frame buffer, reused for every frame.
    buf: Vec<u8>,
    /// Telemetry frames written (the metadata frame not counted).
    frames: u64,
}

impl LogWriter {
    /// Creates (or truncates) `path` and writes the file header and the metadata frame.
    pub fn create(path: &Path, meta: &LogMeta) -> Result<Self, LogError> {
        let p = || path.display().to_string();
        let file = File::create(path).map_err(|source| LogError::Io { op: "create", path: p(), source })?;
        let mut w =
            LogWriter { path: path.to_path_buf(), out: BufWriter::new(file), buf: Vec::with_capacity(512), frames: 0 };
        w.write_io(&file_header())?;
        w.write_frame(meta, 0)?;
        Ok(w)
    }

    /// Appends one telemetry frame. No allocation once the buffers have warmed up.
    pub fn append(&mut self, t: &Telemetry) -> Result<(), LogError> {
        self.write_frame(t, self.frames + 1)?;
        self.frames += 1;
        Ok(())
    }

    /// Telemetry frames appended so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Hands the buffered frames to the operating system.
    pub fn flush(&mut self) -> Result<(), LogError> {
        self.out.flush().map_err(|source| self.io_error("write", source))
    }

    /// Flushes, waits for the data to reach the disk (fsync) and returns the
    /// number of telemetry frames written (the metadata frame not counted).
    pub fn finish(mut self) -> Result<u64, LogError> {
        self.flush()?;
        self.out.get_ref().sync_all().map_err(|source| self.io_error("sync", source))?;
        Ok(self.frames)
    }

    /// `frame` is the frame's index in the file (0 = metadata), for messages.
    fn write_frame<T: Serialize + ?Sized>(&mut self, value: &T, frame: u64) -> Result<(), LogError> {
        let path = || self.path.display().to_string();
        encode_frame(value, &mut self.buf).map_err(|e| match e {
            EncodeError::Postcard(source) => LogError::Encode { path: path(), frame, source },
            EncodeError::TooLarge(len) => LogError::FrameTooLarge { path: path(), frame, len },
        })?;
        self.out.write_all(&self.buf).map_err(|source| LogError::Io { op: "write", path: path(), source })
    }

    fn write_io(&mut self, bytes: &[u8]) -> Result<(), LogError> {
        self.out.write_all(bytes).map_err(|source| self.io_error("write", source))
    }

    fn io_error(&self, op: &'static str, source: io::Error) -> LogError {
        LogError::Io { op, path: self.path.display().to_string(), source }
    }
}

/// What is wrong with a frame; its `Display` is [`Truncation::reason`].
#[derive(Debug)]
enum FrameFault {
    ShortLength { have: usize },
    ShortCrc { have: usize },
    TooLong { len: u32 },
    ShortPayload { len: u32, have: usize },
    Crc { stored: u32, computed: u32 },
    Decode { len: u32, what: &'static str, source: postcard::Error },
    Trailing { len: u32, what: &'static str, left: usize },
}

impl fmt::Display for FrameFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameFault::ShortLength { have } => write!(f, "length field cut short ({have} of 4 bytes)"),
            FrameFault::ShortCrc { have } => write!(f, "CRC field cut short ({} of 4 bytes)", have - 4),
            FrameFault::TooLong { len } => {
                write!(f, "declared payload length {len} bytes exceeds the {MAX_FRAME_LEN}-byte limit")
            }
            FrameFault::ShortPayload { len, have } => write!(f, "payload cut short ({have} of {len} bytes)"),
            FrameFault::Crc { stored, computed } => {
                write!(f, "CRC mismatch: stored {stored:#010x}, payload has {computed:#010x}")
            }
            FrameFault::Decode { len, what, source } => {
                write!(f, "{len}-byte payload does not decode as {what}: {source}")
            }
            FrameFault::Trailing { len, what, left } => {
                write!(f, "{len}-byte payload has {left} bytes left over after the {what}")
            }
        }
    }
}

/// Reads as many bytes as fit in `buf`, fewer only at end of file; returns the count.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// Outcome of reading one frame.
enum Next<T> {
    Frame(T),
    /// The file ends exactly at a frame boundary.
    End,
    /// A bad frame; `consumed` bytes of it were read.
    Bad {
        fault: FrameFault,
        consumed: u64,
    },
}

/// Reads frames one after the other, keeping count of the valid bytes.
struct FrameReader<R> {
    inner: R,
    /// Bytes up to the end of the last valid frame.
    valid_bytes: u64,
    payload: Vec<u8>,
    /// The raw bytes (header and payload) of the last frame read.
    last_raw: Vec<u8>,
}

impl<R: Read> FrameReader<R> {
    fn next<T: DeserializeOwned>(&mut self, what: &'static str) -> io::Result<Next<T>> {
        let mut head = [0u8; FRAME_HEADER_LEN];
        let have = read_full(&mut self.inner, &mut head)?;
        self.last_raw.clear();
        self.last_raw.extend_from_slice(&head[..have]);
        let bad = |fault, consumed: usize| Ok(Next::Bad { fault, consumed: consumed as u64 });
        match have {
            0 => return Ok(Next::End),
            1..4 => return bad(FrameFault::ShortLength { have }, have),
            4..FRAME_HEADER_LEN => return bad(FrameFault::ShortCrc { have }, have),
            _ => {}
        }
        let len = u32::from_le_bytes([head[0], head[1], head[2], head[3]]);
        let stored = u32::from_le_bytes([head[4], head[5], head[6], head[7]]);
        if len > MAX_FRAME_LEN {
            return bad(FrameFault::TooLong { len }, FRAME_HEADER_LEN);
        }
        self.payload.resize(len as usize, 0);
        let got = read_full(&mut self.inner, &mut self.payload)?;
        self.last_raw.extend_from_slice(&self.payload[..got]);
        if got < len as usize {
            return bad(FrameFault::ShortPayload { len, have: got }, FRAME_HEADER_LEN + got);
        }
        let consumed = FRAME_HEADER_LEN + len as usize;
        let computed = crc32fast::hash(&self.payload);
        if computed != stored {
            return bad(FrameFault::Crc { stored, computed }, consumed);
        }
        match postcard::take_from_bytes::<T>(&self.payload) {
            Err(source) => bad(FrameFault::Decode { len, what, source }, consumed),
            Ok((_, rest)) if !rest.is_empty() => bad(FrameFault::Trailing { len, what, left: rest.len() }, consumed),
            Ok((value, _)) => {
                self.valid_bytes += consumed as u64;
                Ok(Next::Frame(value))
            }
        }
    }
}

/// Reads a whole telemetry log. A damaged tail is not an error: see the module
/// documentation and [`LogContents::truncation`].
pub fn read_log(path: &Path) -> Result<LogContents, LogError> {
    let p = || path.display().to_string();
    let read_err = |source| LogError::Io { op: "read", path: p(), source };
    let file = File::open(path).map_err(|source| LogError::Io { op: "open", path: p(), source })?;
    let mut inner = BufReader::with_capacity(1 << 16, file);

    let mut header = [0u8; FILE_HEADER_LEN];
    let have = read_full(&mut inner, &mut header).map_err(read_err)?;
    if have >= MAGIC.len() && header[..8] != MAGIC {
        return Err(LogError::BadMagic { path: p(), found: header[..8].try_into().expect("8 bytes") });
    }
    if have < FILE_HEADER_LEN {
        return Err(LogError::ShortHeader { path: p(), len: have as u64 });
    }
    let format = u32::from_le_bytes([header[8], header[9], header[10], header[11]]);
    if format != LOG_FORMAT_VERSION {
        return Err(LogError::UnsupportedFormatVersion { path: p(), found: format, supported: LOG_FORMAT_VERSION });
    }
    let protocol = u32::from_le_bytes([header[12], header[13], header[14], header[15]]);
    if protocol != rtarm_protocol::PROTOCOL_VERSION {
        return Err(LogError::ProtocolVersionMismatch {
            path: p(),
            found: protocol,
            expected: rtarm_protocol::PROTOCOL_VERSION,
        });
    }

    let mut reader = FrameReader { inner, valid_bytes: FILE_HEADER_LEN as u64, payload: Vec::with_capacity(512), last_raw: Vec::with_capacity(512) };
    let meta: LogMeta = match reader.next("LogMeta").map_err(read_err)? {
        Next::Frame(m) => m,
        Next::End => return Err(LogError::BadMeta { path: p(), reason: "the file ends after the file header".into() }),
        Next::Bad { fault, .. } => return Err(LogError::BadMeta { path: p(), reason: fault.to_string() }),
    };

    let mut frames = Vec::new();
    let (fault, consumed) = loop {
        match reader.next::<Telemetry>("Telemetry").map_err(read_err)? {
            Next::Frame(t) => frames.push(t),
            Next::End => return Ok(LogContents { meta, frames, skipped: Vec::new(), truncation: None }),
            Next::Bad { fault, consumed } => break (fault, consumed),
        }
    };
    // A damaged frame: the rest of the file in memory, from the damaged frame's start.
    let base = reader.valid_bytes;
    let mut tail = Vec::new();
    tail.extend_from_slice(&reader.last_raw[..consumed as usize]);
    reader.inner.read_to_end(&mut tail).map_err(read_err)?;
    let (skipped, truncation) = resync(&tail, base, fault.to_string(), &mut frames);
    for k in &skipped {
        tracing::warn!(
            "telemetry log {} is damaged at byte {}: {}; skipped {} bytes to the next valid frame",
            path.display(),
            k.at,
            k.reason,
            k.bytes
        );
    }
    if let Some(t) = &truncation {
        // Without a skip before it, the damaged frame's number is known.
        let at = if skipped.is_empty() { format!("frame {} (frame 0 is the metadata)", frames.len() + 1) } else { format!("byte {}", t.valid_bytes) };
        tracing::warn!(
            "telemetry log {} is damaged at {at}: {}; kept {} telemetry frames ({} bytes), dropped {} bytes",
            path.display(),
            t.reason,
            frames.len(),
            t.valid_bytes,
            t.dropped_bytes
        );
    }
    Ok(LogContents { meta, frames, skipped, truncation })
}

/// Whether a complete, valid telemetry frame starts at `tail[i..]`.
fn frame_at(tail: &[u8], i: usize) -> bool {
    let Some(head) = tail.get(i..i + FRAME_HEADER_LEN) else { return false };
    let len = u32::from_le_bytes([head[0], head[1], head[2], head[3]]);
    if len > MAX_RESYNC_LEN {
        return false;
    }
    let Some(payload) = tail.get(i + FRAME_HEADER_LEN..i + FRAME_HEADER_LEN + len as usize) else { return false };
    let stored = u32::from_le_bytes([head[4], head[5], head[6], head[7]]);
    crc32fast::hash(payload) == stored && matches!(postcard::take_from_bytes::<Telemetry>(payload), Ok((_, rest)) if rest.is_empty())
}

/// Reads `tail` (file offset `base`, starting with a damaged frame whose fault
/// is `reason`) by skipping to each next valid frame; returns the skips and the
/// truncation of a damaged end.
fn resync(tail: &[u8], base: u64, mut reason: String, frames: &mut Vec<Telemetry>) -> (Vec<Skip>, Option<Truncation>) {
    let mut skipped = Vec::new();
    let mut pos = 0usize;
    loop {
        let Some(next) = (pos + 1..tail.len()).find(|&i| frame_at(tail, i)) else {
            let t = Truncation { valid_bytes: base + pos as u64, dropped_bytes: (tail.len() - pos) as u64, reason };
            return (skipped, Some(t));
        };
        skipped.push(Skip { at: base + pos as u64, bytes: (next - pos) as u64, reason });
        pos = next;
        let mut r = FrameReader { inner: &tail[pos..], valid_bytes: 0, payload: Vec::new(), last_raw: Vec::new() };
        loop {
            match r.next::<Telemetry>("Telemetry").expect("reading from a slice does not fail") {
                Next::Frame(t) => frames.push(t),
                Next::End => return (skipped, None),
                Next::Bad { fault, .. } => {
                    reason = fault.to_string();
                    pos += r.valid_bytes as usize;
                    break;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta() -> LogMeta {
        LogMeta {
            scenario_name: "s".into(),
            scenario_toml: "ab".into(),
            pacing: "lockstep".into(),
            rate_hz: 1000.0,
            created_unix_s: 300,
        }
    }

    fn read_one<T: DeserializeOwned>(bytes: &[u8]) -> Next<T> {
        let mut r = FrameReader { inner: bytes, valid_bytes: 0, payload: Vec::new(), last_raw: Vec::new() };
        r.next("value").expect("reading from a slice does not fail")
    }

    #[test]
    fn file_header_is_magic_then_two_le_versions() {
        let h = file_header();
        assert_eq!(&h[..8], b"RTARMLOG");
        assert_eq!(h[8..12], [1, 0, 0, 0]);
        assert_eq!(h[12..16], rtarm_protocol::PROTOCOL_VERSION.to_le_bytes());
    }

    #[test]
    fn meta_frame_bytes_are_length_crc_postcard() {
        let mut buf = Vec::new();
        encode_frame(&meta(), &mut buf).unwrap();
        // postcard: varint length + bytes per String, f64 LE, u64 varint (300 = 0xAC 0x02).
        let mut payload = vec![1, b's', 2, b'a', b'b', 8];
        payload.extend_from_slice(b"lockstep");
        payload.extend_from_slice(&1000.0f64.to_le_bytes());
        payload.extend_from_slice(&[0xAC, 0x02]);
        assert_eq!(buf[0..4], (payload.len() as u32).to_le_bytes());
        assert_eq!(buf[4..8], crc32fast::hash(&payload).to_le_bytes());
        assert_eq!(&buf[8..], &payload[..]);
    }

    #[test]
    fn crc_is_the_ieee_crc32() {
        // The standard check value of CRC-32/ISO-HDLC.
        assert_eq!(crc32fast::hash(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn telemetry_frame_round_trips_and_reuses_the_buffer() {
        let mut t = Telemetry { state_seq: u64::MAX, wake_latency_ns: i64::MIN, beta: -0.0, ..Default::default() };
        t.phi_hat[8] = f64::from_bits(1);
        let mut buf = Vec::new();
        encode_frame(&t, &mut buf).unwrap();
        let cap = buf.capacity();
        let ptr = buf.as_ptr();
        encode_frame(&t, &mut buf).unwrap();
        assert_eq!((buf.capacity(), buf.as_ptr()), (cap, ptr), "a warm buffer is reused");
        match read_one::<Telemetry>(&buf) {
            Next::Frame(back) => {
                assert_eq!(back, t);
                assert_eq!(back.beta.to_bits(), (-0.0f64).to_bits());
            }
            _ => panic!("frame did not decode"),
        }
    }

    #[test]
    fn damaged_frames_are_classified() {
        let mut buf = Vec::new();
        encode_frame(&meta(), &mut buf).unwrap();
        let n = buf.len();
        let fault = |bytes: &[u8]| match read_one::<LogMeta>(bytes) {
            Next::Bad { fault, consumed } => (fault, consumed),
            Next::End => panic!("unexpected end"),
            Next::Frame(_) => panic!("unexpected frame"),
        };
        assert!(matches!(read_one::<LogMeta>(&[]), Next::End));
        assert!(matches!(fault(&buf[..3]), (FrameFault::ShortLength { have: 3 }, 3)));
        assert!(matches!(fault(&buf[..5]), (FrameFault::ShortCrc { have: 5 }, 5)));
        assert!(
            matches!(fault(&buf[..n - 1]), (FrameFault::ShortPayload { have, .. }, c) if have == n - 9 && c == n as u64 - 1)
        );

        let mut flipped = buf.clone();
        flipped[n - 1] ^= 0x40;
        assert!(matches!(fault(&flipped), (FrameFault::Crc { .. }, c) if c == n as u64));

        let mut long = buf.clone();
        long[0..4].copy_from_slice(&(MAX_FRAME_LEN + 1).to_le_bytes());
        assert!(matches!(fault(&long), (FrameFault::TooLong { len }, 8) if len == MAX_FRAME_LEN + 1));

        // A valid CRC over bytes that are not a LogMeta: a String length beyond the payload.
        let junk = [0x7F];
        let mut bad = (junk.len() as u32).to_le_bytes().to_vec();
        bad.extend_from_slice(&crc32fast::hash(&junk).to_le_bytes());
        bad.extend_from_slice(&junk);
        assert!(matches!(fault(&bad), (FrameFault::Decode { .. }, 9)));

        // A valid CRC over a LogMeta followed by an extra byte.
        let mut payload = buf[8..].to_vec();
        payload.push(0);
        let mut extra = (payload.len() as u32).to_le_bytes().to_vec();
        extra.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        extra.extend_from_slice(&payload);
        assert!(matches!(fault(&extra), (FrameFault::Trailing { left: 1, .. }, _)));
    }

    #[test]
    fn oversize_payload_is_refused_at_write() {
        let m = LogMeta { scenario_toml: "x".repeat(MAX_FRAME_LEN as usize), ..meta() };
        assert!(
            matches!(encode_frame(&m, &mut Vec::new()), Err(EncodeError::TooLarge(len)) if len > MAX_FRAME_LEN as usize)
        );
    }
}
