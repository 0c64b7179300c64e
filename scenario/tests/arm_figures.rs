//! The figures of an arm scenario (scenario/src/arm/plot.rs): the Panda
//! payload scenario, shortened to 2 s, writes six PNGs of the figure size that
//! are not blank; a run that ended early is still drawn; a run without a tick
//! is an error naming the scenario.

use rtarm_scenario::arm::plot::{write_figures, FIGURES};
use rtarm_scenario::arm::{run_arm, ArmScenario, ArmTrace, LoadedArmScenario};
use rtarm_scenario::plot::SIZE_PX;
use std::path::{Path, PathBuf};

const PNG_MAGIC: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
/// A white 1000 x 700 PNG compresses to a few kB; every figure carries far more.
const MIN_BYTES: usize = 10_000;

fn panda_payload_2s() -> LoadedArmScenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/panda-payload.toml");
    let mut loaded = ArmScenario::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    loaded.scenario.duration_s = 2.0;
    loaded
}

/// Width and height from the IHDR chunk, which a PNG must start with.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert!(bytes.len() > 24 && bytes[..8] == PNG_MAGIC, "not a PNG");
    assert_eq!(&bytes[12..16], b"IHDR", "the first chunk is not IHDR");
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

fn check_figures(written: &[PathBuf], dir: &Path) {
    let expected: Vec<PathBuf> = FIGURES.iter().map(|f| dir.join(f)).collect();
    assert_eq!(written, expected.as_slice(), "the figures, in order");
    for name in ["path.png", "error.png", "joints.png", "beta.png", "torque.png", "payload.png"] {
        let path = dir.join(name);
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(png_size(&bytes), SIZE_PX, "{name}: pixel size");
        assert!(bytes.len() > MIN_BYTES, "{name}: {} bytes, looks blank (at least {MIN_BYTES} expected)", bytes.len());
    }
}

#[test]
fn panda_payload_writes_six_figures() {
    let s = panda_payload_2s();
    let trace = run_arm(&s).expect("run");
    assert!(trace.fault.is_none(), "{:?}", trace.fault);
    assert_eq!(trace.samples.len() as u64, s.scenario.ticks());
    let dir = tempfile::tempdir().unwrap();

    let full = dir.path().join("full");
    let written = write_figures(&s, &trace, &full).expect("figures");
    check_figures(&written, &full);

    // A run that ended early (as after a fault): drawn up to its last tick.
    let early = ArmTrace {
        samples: trace.samples[..trace.samples.len() / 3].to_vec(),
        fault: Some("controller fault at t = 0.667 s: test".into()),
        ..trace.clone()
    };
    let part = dir.path().join("early");
    let written = write_figures(&s, &early, &part).expect("figures of a run that ended early");
    check_figures(&written, &part);

    // A single tick still draws.
    let one = ArmTrace { samples: trace.samples[..1].to_vec(), ..trace.clone() };
    let single = dir.path().join("one");
    let written = write_figures(&s, &one, &single).expect("figures of one tick");
    assert_eq!(written.len(), FIGURES.len());

    // No tick at all: an error naming the scenario, and nothing written.
    let empty = ArmTrace { samples: Vec::new(), fault: Some("controller fault at t = 0.000 s: test".into()), ..trace };
    let none = dir.path().join("none");
    let err = write_figures(&s, &empty, &none).expect_err("an empty trace has no figures");
    let text = format!("{err:#}");
    assert!(text.contains("panda-payload") && text.contains("t = 0.000 s"), "{text}");
    assert!(!none.exists(), "nothing is written for an empty trace");
}
