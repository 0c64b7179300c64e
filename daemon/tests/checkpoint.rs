//! Learned parameters survive restarts: the estimator checkpoint round-trips bit for
//! bit, the file is exactly the documented bytes, and every corrupt, foreign or
//! implausible checkpoint is refused with the controller left at its configured
//! initial values.

use rtarm_daemon::checkpoint::{
    self, Checkpoint, CheckpointConfig, CheckpointConfigError, CheckpointError, EstimatorState, RestoreError,
    RestoreOutcome,
};
use rtarm_control::{ArmState, Controller, ControllerConfig, StepOutput};
use rtarm_model::{Dynamics, LinkDataSet, ParamMap, VecN, Q};
use std::path::{Path, PathBuf};

fn paper_config() -> ControllerConfig {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/scenarios/paper-ks2.toml")).unwrap();
    // The [controller...] sections of the scenario are a daemon's [controller].
    let at = text.find("[controller]").expect("scenario has a [controller] section");
    #[derive(serde::Deserialize)]
    struct Wrapper {
        controller: ControllerConfig,
    }
    let w: Wrapper = toml::from_str(&text[at..]).unwrap();
    w.controller
}

/// The arm of the paper in closed loop with `ctrl` (point-mass links, 8 N m s friction),
/// semi-implicit Euler with 4 substeps and the torque held over each period.
struct Sim {
    cfg: ControllerConfig,
    plant: Dynamics,
    theta: VecN,
    theta_dot: VecN,
    tick: u64,
}

impl Sim {
    fn new(cfg: ControllerConfig) -> Self {
        let phi = ParamMap::new(&cfg.geometry).phi(&LinkDataSet::paper().psi());
        Sim { cfg, plant: Dynamics::new(phi), theta: VecN::new(0.5, 0.5, 3.3), theta_dot: VecN::zeros(), tick: 0 }
    }

    fn t_s(&self) -> f64 {
        self.tick as f64 * self.cfg.period_s()
    }

    fn state(&self) -> ArmState {
        let (j, _) = self.cfg.geometry.jacobian(&self.theta, &self.theta_dot);
        ArmState { theta: self.theta, theta_dot: self.theta_dot, x: self.cfg.geometry.forward(&self.theta), x_dot: j * self.theta_dot }
    }

    fn advance(&mut self, tau: &VecN) {
        let h = self.cfg.period_s() / 4.0;
        for _ in 0..4 {
            let acc = self.plant.acceleration(&self.theta, &self.theta_dot, tau).unwrap();
            self.theta_dot += acc * h;
            self.theta += self.theta_dot * h;
        }
        self.tick += 1;
    }

    /// Steps `ctrl` `n` times in closed loop.
    fn run(&mut self, ctrl: &mut Controller, n: u64) {
        for _ in 0..n {
            let out = ctrl.step(self.t_s(), &self.state()).unwrap();
            self.advance(&out.tau);
        }
    }
}

fn estimator_bits(c: &Controller) -> Vec<u64> {
    let s = c.estimator_state();
    s.psi_hat.iter().chain(s.gamma_inv.iter().flatten()).map(|v| v.to_bits()).collect()
}

fn output_bits(o: &StepOutput) -> Vec<u64> {
    let t = &o.telemetry;
    let mut v: Vec<u64> = o.tau.iter().chain(t.x_d.iter()).chain(t.e.iter()).chain(t.z.iter()).chain(t.y.iter()).chain(t.p.iter()).chain(t.phi_hat.iter()).map(|x| x.to_bits()).collect();
    v.extend([t.t_s.to_bits(), t.beta.to_bits(), t.y_a.to_bits(), t.projection_active as u64, u64::from(t.projection_newton_steps)]);
    v
}

/// A controller that has learned for 3 s of the paper's run, and its checkpoint.
fn learned() -> (Controller, Sim, Checkpoint) {
    let cfg = paper_config();
    let mut ctrl = Controller::new(cfg).unwrap();
    let mut sim = Sim::new(cfg);
    sim.run(&mut ctrl, 3000);
    let cp = Checkpoint::capture(&ctrl, sim.tick, 1_700_000_000, 77);
    (ctrl, sim, cp)
}

fn fresh() -> Controller {
    Controller::new(paper_config()).unwrap()
}

// --- Independent reference implementations of the documented format -------------

/// CRC-32 (IEEE 802.3, reflected, poly 0xEDB88320), bit by bit.
fn crc32_ref(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 { (c >> 1) ^ 0xEDB8_8320 } else { c >> 1 };
        }
    }
    !c
}

/// LEB128 varint, as postcard writes integers.
fn varint(mut v: u64, out: &mut Vec<u8>) {
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(b);
            return;
        }
        out.push(b | 0x80);
    }
}

fn documented_bytes(version: u32, cp: &Checkpoint) -> Vec<u8> {
    let mut b = b"RTARMCKP".to_vec();
    b.extend(version.to_le_bytes());
    varint(cp.fingerprint, &mut b);
    varint(cp.created_unix_s, &mut b);
    varint(cp.ticks, &mut b);
    for v in cp.state.psi_hat.iter().chain(cp.state.gamma_inv.iter().flatten()) {
        b.extend(v.to_le_bytes());
    }
    // Version 2: the run (option tag, session varint, t0_s, start[2]).
    match &cp.run {
        None => b.push(0),
        Some(r) => {
            b.push(1);
            varint(u64::from(r.session), &mut b);
            for v in [r.origin.t0_s, r.origin.start_m[0], r.origin.start_m[1]] {
                b.extend(v.to_le_bytes());
            }
        }
    }
    let crc = crc32_ref(&b);
    b.extend(crc.to_le_bytes());
    b
}

fn fnv1a_ref(words: &[u64]) -> u64 {
    let mut h = 0xcbf29ce484222325u64;
    for w in words {
        for b in w.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x100000001b3);
        }
    }
    h
}

/// Rewrites the CRC trailer so only the intended defect remains.
fn fix_crc(bytes: &mut [u8]) {
    let n = bytes.len() - 4;
    let crc = crc32_ref(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
}

/// `restore_or_initial` on a fresh controller from `path`: refused, and the controller
/// is indistinguishable from a fresh one (estimator bits and the next ticks' outputs).
fn assert_refused_and_initial(path: &Path) -> CheckpointError {
    let mut c = fresh();
    let reference = fresh();
    let err = match checkpoint::restore_or_initial(&mut c, path) {
        RestoreOutcome::Refused(e) => e,
        other => panic!("{} was not refused: {other:?}", path.display()),
    };
    assert_eq!(estimator_bits(&c), estimator_bits(&reference), "{err}");
    let (mut c, mut r) = (c, reference);
    let mut sim = Sim::new(paper_config());
    for _ in 0..20 {
        let (oc, or) = (c.step(sim.t_s(), &sim.state()).unwrap(), r.step(sim.t_s(), &sim.state()).unwrap());
        assert_eq!(output_bits(&oc), output_bits(&or));
        sim.advance(&oc.tau);
    }
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()), "error does not name the file: {msg}");
    err
}

// --- Round trip --------------------------------------------------------------------

#[test]
fn a_restored_estimator_is_bit_identical_and_steps_identically() {
    let (mut a, mut sim, cp) = learned();
    let initial = fresh();
    // Learning happened: the estimate moved away from the initial one.
    assert_ne!(estimator_bits(&a), estimator_bits(&initial));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("estimator.ckp");
    checkpoint::save_atomic(&path, &cp).unwrap();

    // Restart: a fresh controller continues from the checkpoint, bit for bit.
    let mut b = fresh();
    match checkpoint::restore_or_initial(&mut b, &path) {
        RestoreOutcome::Restored { ticks, created_unix_s, run } => {
            assert_eq!(ticks, 3000);
            assert_eq!(created_unix_s, 1_700_000_000);
            assert_eq!(run, cp.run);
            assert_eq!(run.unwrap().session, 77);
            assert_eq!(run.unwrap().origin, a.path_origin().unwrap());
        }
        other => panic!("not restored: {other:?}"),
    }
    assert_eq!(estimator_bits(&b), estimator_bits(&a));
    assert_eq!(b.phi_hat().map(f64::to_bits), a.phi_hat().map(f64::to_bits));

    // Mid-run: a copy of `a` whose estimate is first replaced by the initial one and
    // then restored from the file steps exactly like `a` (nothing stale is left).
    let mut a2 = a.clone();
    a2.restore_estimator(&initial.estimator_state()).unwrap();
    assert_eq!(estimator_bits(&a2), estimator_bits(&initial));
    assert!(matches!(checkpoint::restore_or_initial(&mut a2, &path), RestoreOutcome::Restored { ticks: 3000, .. }));
    let mut sim2 = Sim { theta: sim.theta, theta_dot: sim.theta_dot, tick: sim.tick, ..Sim::new(paper_config()) };
    for _ in 0..200 {
        let (oa, oa2) = (a.step(sim.t_s(), &sim.state()).unwrap(), a2.step(sim2.t_s(), &sim2.state()).unwrap());
        assert_eq!(output_bits(&oa), output_bits(&oa2));
        sim.advance(&oa.tau);
        sim2.advance(&oa2.tau);
    }

    // After a restart the controller still starts at its first tick: Y_f(t0) = 0 and
    // tau_f(t0) = 0 give z = 0 (Eq. 33), and x_d(t0) = x(t0); the estimate used is the
    // restored one. A fresh controller restored in memory steps bit-identically.
    let mut d = fresh();
    d.restore_estimator(&cp.state).unwrap();
    let start = Sim::new(paper_config());
    let (ob, od) = (b.step(0.0, &start.state()).unwrap(), d.step(0.0, &start.state()).unwrap());
    assert_eq!(output_bits(&ob), output_bits(&od));
    assert!(ob.telemetry.z.iter().all(|v| *v == 0.0), "z(t0) = {:?}", ob.telemetry.z);
    assert_eq!(ob.telemetry.x_d, start.state().x);
    let phi_restored = ParamMap::new(&paper_config().geometry).phi(&nalgebra::SVector::<f64, Q>::from(cp.state.psi_hat));
    assert_eq!(ob.telemetry.phi_hat.map(f64::to_bits), phi_restored.map(f64::to_bits));
    let o_initial = fresh().step(0.0, &start.state()).unwrap();
    assert_ne!(output_bits(&ob), output_bits(&o_initial), "the restored estimate changes the torque");
}

#[test]
fn the_file_is_exactly_the_documented_bytes() {
    assert_eq!(crc32_ref(b"123456789"), 0xCBF4_3926, "reference CRC-32 check value");
    let (_, _, cp) = learned();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("estimator.ckp");
    checkpoint::save_atomic(&path, &cp).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(bytes, documented_bytes(2, &cp));
    // Parsed field by field: magic, version 2, ticks = 3000 as a two-byte varint, CRC.
    assert_eq!(&bytes[..8], b"RTARMCKP");
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 2);
    let n = bytes.len();
    assert_eq!(u32::from_le_bytes(bytes[n - 4..].try_into().unwrap()), crc32_ref(&bytes[..n - 4]));
    // fingerprint: 10 varint bytes (top bit set) ; 1.7e9 s: 5 bytes; 3000: 2 bytes.
    let mut head = Vec::new();
    varint(cp.fingerprint, &mut head);
    varint(1_700_000_000, &mut head);
    varint(3000, &mut head);
    assert_eq!(&bytes[12..12 + head.len()], &head[..]);
    // run: tag 1, session 77 (one byte), t0_s and start: 3 f64.
    assert_eq!(n, 12 + head.len() + 8 * (Q + Q * Q) + 1 + 1 + 24 + 4);
    assert!((checkpoint::MIN_FILE_LEN..=checkpoint::MAX_FILE_LEN).contains(&n));
    assert_eq!((checkpoint::MIN_FILE_LEN, checkpoint::MAX_FILE_LEN), (900, 956));
    let run = 12 + head.len() + 8 * (Q + Q * Q);
    assert_eq!(&bytes[run..run + 2], &[1, 77]);
    assert_eq!(f64::from_le_bytes(bytes[run + 2..run + 10].try_into().unwrap()), 0.0, "t0_s of a run from t = 0");
    // psi_hat then gamma_inv row-major, f64 LE.
    let f = |k: usize| f64::from_le_bytes(bytes[12 + head.len() + 8 * k..][..8].try_into().unwrap());
    assert_eq!(f(0).to_bits(), cp.state.psi_hat[0].to_bits());
    assert_eq!(f(Q + 3 * Q + 7).to_bits(), cp.state.gamma_inv[3][7].to_bits());
    // And it loads back to the same value.
    assert_eq!(checkpoint::load(&path, cp.fingerprint).unwrap(), cp);
}

#[test]
fn the_fingerprint_covers_geometry_floors_and_q_only() {
    let cfg = paper_config();
    let fp = checkpoint::fingerprint(&cfg);
    let l = cfg.geometry.link_lengths_m;
    let e = cfg.estimator;
    assert_eq!(
        fp,
        fnv1a_ref(&[10, 3, l[0].to_bits(), l[1].to_bits(), l[2].to_bits(), e.inertia_floor_kgm2.to_bits(), e.mass_floor_kg.to_bits()])
    );
    // Not in it: gains, rate, limits, Gamma(t0), initial estimate, trajectory.
    let mut other = cfg;
    other.gains.sigma1 = 5.0;
    other.gains.k_s = 0.0;
    other.rate_hz = 500.0;
    other.limits.max_rad[2] = 5.5;
    other.estimator.initial_link_data[0] = 0.1;
    other.trajectory.speed_m_s = [0.01, 0.02];
    other.trajectory.start_m = Some([0.3, 0.4]);
    if let rtarm_control::Gamma0::LinkDataDiagonal { ref mut diagonal } = other.estimator.gamma0 {
        diagonal[0] = 1.0;
    }
    assert_eq!(checkpoint::fingerprint(&other), fp);
    // In it: every link length and both floors.
    for i in 0..3 {
        let mut g = cfg;
        g.geometry.link_lengths_m[i] += 0.01;
        assert_ne!(checkpoint::fingerprint(&g), fp, "link length {i}");
    }
    let mut g = cfg;
    g.estimator.inertia_floor_kgm2 = 2e-3;
    assert_ne!(checkpoint::fingerprint(&g), fp);
    let mut g = cfg;
    g.estimator.mass_floor_kg = 2e-2;
    assert_ne!(checkpoint::fingerprint(&g), fp);
}

// --- Corrupt and foreign files -----------------------------------------------------

fn saved_bytes() -> (tempfile::TempDir, PathBuf, Vec<u8>, Checkpoint) {
    let (_, _, cp) = learned();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("estimator.ckp");
    checkpoint::save_atomic(&path, &cp).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    (dir, path, bytes, cp)
}

#[test]
fn every_flipped_byte_is_refused_with_the_matching_error() {
    let (_dir, path, good, cp) = saved_bytes();
    for k in 0..good.len() {
        let mut bytes = good.clone();
        bytes[k] ^= 0x5a;
        std::fs::write(&path, &bytes).unwrap();
        match checkpoint::load(&path, cp.fingerprint) {
            Err(CheckpointError::BadMagic { .. }) if k < 8 => {}
            Err(CheckpointError::UnsupportedVersion { found, supported: 2, .. }) if (8..12).contains(&k) => {
                assert_eq!(found, 2 ^ (0x5a << (8 * (k - 8))));
            }
            Err(CheckpointError::Crc { stored, computed, .. }) if k >= 12 => {
                let n = bytes.len();
                assert_eq!(stored, u32::from_le_bytes(bytes[n - 4..].try_into().unwrap()));
                assert_eq!(computed, crc32_ref(&bytes[..n - 4]));
                assert_ne!(stored, computed);
            }
            other => panic!("byte {k} flipped: {other:?}"),
        }
    }
    // One of them through restore_or_initial: refused, controller at its initial values.
    let mut bytes = good.clone();
    bytes[500] ^= 0x01;
    std::fs::write(&path, &bytes).unwrap();
    let err = assert_refused_and_initial(&path);
    assert!(matches!(err, CheckpointError::Crc { .. }), "{err}");
    assert!(err.to_string().contains("CRC-32 mismatch: stored 0x"), "{err}");
}

#[test]
fn every_truncation_is_refused_without_panicking() {
    let (_dir, path, good, cp) = saved_bytes();
    for len in 0..good.len() {
        std::fs::write(&path, &good[..len]).unwrap();
        match checkpoint::load(&path, cp.fingerprint) {
            Err(CheckpointError::Size { len: l, min: 900, max: 956, .. }) if len < 900 => assert_eq!(l, len as u64),
            Err(CheckpointError::Crc { .. }) if len >= 900 => {}
            other => panic!("truncated to {len} bytes: {other:?}"),
        }
    }
    // Too long: one byte appended.
    let mut long = good.clone();
    long.push(0);
    std::fs::write(&path, &long).unwrap();
    assert!(matches!(checkpoint::load(&path, cp.fingerprint), Err(CheckpointError::Crc { .. })));
    std::fs::write(&path, vec![0x42; 5000]).unwrap();
    assert!(matches!(checkpoint::load(&path, cp.fingerprint), Err(CheckpointError::BadMagic { .. })));
    std::fs::write(&path, &good[..600]).unwrap();
    let err = assert_refused_and_initial(&path);
    assert!(err.to_string().contains("600 bytes, a version-2 checkpoint has 900 to 956 bytes"), "{err}");
}

#[test]
fn wrong_magic_and_future_version_are_refused() {
    let (_dir, path, good, cp) = saved_bytes();
    let mut bytes = good.clone();
    bytes[7] = b'Q';
    fix_crc(&mut bytes);
    std::fs::write(&path, &bytes).unwrap();
    match checkpoint::load(&path, cp.fingerprint) {
        Err(CheckpointError::BadMagic { found, .. }) => assert_eq!(found, "RTARMCKQ"),
        other => panic!("{other:?}"),
    }
    let err = assert_refused_and_initial(&path);
    assert!(err.to_string().contains("bad magic \"RTARMCKQ\", expected \"RTARMCKP\""), "{err}");

    std::fs::write(&path, "[checkpoint]\npath = \"x\"\n").unwrap();
    assert!(matches!(checkpoint::load(&path, cp.fingerprint), Err(CheckpointError::BadMagic { .. })));

    let future = documented_bytes(3, &cp);
    std::fs::write(&path, &future).unwrap();
    match checkpoint::load(&path, cp.fingerprint) {
        Err(CheckpointError::UnsupportedVersion { found: 3, supported: 2, .. }) => {}
        other => panic!("{other:?}"),
    }
    let err = assert_refused_and_initial(&path);
    assert!(err.to_string().contains("format version 3 is not supported (this build reads version 2)"), "{err}");
}

#[test]
fn a_checkpoint_of_another_geometry_is_a_mismatch_naming_both_fingerprints() {
    let (_dir, path, _, cp) = saved_bytes();
    let mut cfg = paper_config();
    cfg.geometry.link_lengths_m[1] = 0.38;
    let expected = checkpoint::fingerprint(&cfg);
    assert_ne!(expected, cp.fingerprint);
    let mut c = Controller::new(cfg).unwrap();
    let before = estimator_bits(&c);
    match checkpoint::restore_or_initial(&mut c, &path) {
        RestoreOutcome::Refused(e @ CheckpointError::Mismatch { found, expected: exp, .. }) => {
            assert_eq!((found, exp), (cp.fingerprint, expected));
            let msg = e.to_string();
            assert!(msg.contains(&format!("{:#018x}", cp.fingerprint)), "{msg}");
            assert!(msg.contains(&format!("{expected:#018x}")), "{msg}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(estimator_bits(&c), before);
    // Another consistent-set floor: a mismatch too.
    let mut cfg = paper_config();
    cfg.estimator.mass_floor_kg = 0.5;
    let mut c = Controller::new(cfg).unwrap();
    assert!(matches!(checkpoint::restore_or_initial(&mut c, &path), RestoreOutcome::Refused(CheckpointError::Mismatch { .. })));
}

#[test]
fn implausible_estimates_with_a_valid_crc_are_refused_by_restore() {
    let (_, _, cp) = learned();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("estimator.ckp");
    let with = |f: &dyn Fn(&mut EstimatorState)| {
        let mut c = cp;
        f(&mut c.state);
        checkpoint::save_atomic(&path, &c).unwrap();
        // The file itself is sound; the estimate is what gets refused.
        assert_eq!(std::fs::read(&path).unwrap(), documented_bytes(2, &c));
        assert!(checkpoint::load(&path, cp.fingerprint).is_ok());
        match assert_refused_and_initial(&path) {
            CheckpointError::Restore { source, .. } => source,
            other => panic!("{other}"),
        }
    };
    let g00 = cp.state.gamma_inv[0][0];

    // Gamma^-1 not positive definite: a negative diagonal entry.
    match with(&|s| s.gamma_inv[0][0] = -1.0) {
        RestoreError::InformationNotPositiveDefinite { min_eigenvalue } => assert!(min_eigenvalue < 0.0),
        other => panic!("{other}"),
    }
    // Rank one short: row and column 9 zero.
    match with(&|s| {
        for k in 0..Q {
            s.gamma_inv[9][k] = 0.0;
            s.gamma_inv[k][9] = 0.0;
        }
    }) {
        RestoreError::InformationNotPositiveDefinite { min_eigenvalue } => assert!(min_eigenvalue <= 1e-9 * g00, "{min_eigenvalue}"),
        other => panic!("{other}"),
    }
    // Not symmetric beyond the tolerance.
    let g01 = cp.state.gamma_inv[0][1];
    match with(&|s| s.gamma_inv[0][1] = g01 + 1e-3 * g00) {
        RestoreError::AsymmetricInformation { row: 0, col: 1, upper, lower, tolerance } => {
            assert_eq!((upper, lower, tolerance), (g01 + 1e-3 * g00, g01, 1e-9));
        }
        other => panic!("{other}"),
    }
    // Not finite.
    assert_eq!(
        with(&|s| s.psi_hat[4] = f64::NAN).to_string(),
        "psi_hat[4] (m3) = NaN is not finite"
    );
    assert!(matches!(
        with(&|s| s.gamma_inv[2][5] = f64::INFINITY),
        RestoreError::NonFiniteInformation { row: 2, col: 5, value } if value == f64::INFINITY
    ));
    // psi_hat outside the consistent set (floors 1e-3 kg m^2, 1e-2 kg).
    assert_eq!(
        with(&|s| s.psi_hat[0] = 5e-4),
        RestoreError::OutsideConsistentSet { constraint: "J1 - inertia-floor-kgm2", value: 5e-4 - 1e-3 }
    );
    assert_eq!(with(&|s| s.psi_hat[8] = -0.5), RestoreError::OutsideConsistentSet { constraint: "f2", value: -0.5 });
    assert_eq!(
        with(&|s| s.psi_hat[4] = 0.0),
        RestoreError::OutsideConsistentSet { constraint: "m3 - mass-floor-kg", value: -1e-2 }
    );
    // Link 2 with an inertia about its centre of mass below the floor: J2 = h2^2/m2.
    let (m2, h2) = (cp.state.psi_hat[1], cp.state.psi_hat[2]);
    match with(&|s| s.psi_hat[3] = h2 * h2 / m2) {
        RestoreError::OutsideConsistentSet { constraint: "J2 - inertia-floor-kgm2 - h2^2/m2", value } => {
            assert!((value + 1e-3).abs() < 1e-12, "{value}");
        }
        other => panic!("{other}"),
    }
    // A payload with a trailing byte under a valid CRC.
    let mut bytes = documented_bytes(2, &cp);
    let n = bytes.len();
    bytes.insert(n - 4, 0);
    fix_crc(&mut bytes);
    std::fs::write(&path, &bytes).unwrap();
    assert!(matches!(assert_refused_and_initial(&path), CheckpointError::TrailingBytes { count: 1, .. }));
}

#[test]
fn an_asymmetry_within_round_off_is_accepted_and_symmetrised() {
    let (_, _, cp) = learned();
    let mut s = cp.state;
    let g = s.gamma_inv[0][1];
    s.gamma_inv[0][1] = g * (1.0 + 1e-12);
    let mut c = fresh();
    c.restore_estimator(&s).unwrap();
    let back = c.estimator_state();
    assert_eq!(back.gamma_inv[0][1], back.gamma_inv[1][0]);
    assert_eq!(back.gamma_inv[0][1], 0.5 * g * (1.0 + 1e-12) + 0.5 * g);
}

#[test]
fn a_missing_file_is_no_checkpoint_and_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("never-written.ckp");
    let mut c = fresh();
    assert!(matches!(checkpoint::restore_or_initial(&mut c, &path), RestoreOutcome::NoCheckpoint));
    assert_eq!(estimator_bits(&c), estimator_bits(&fresh()));
    assert!(matches!(checkpoint::load(&path, 0), Err(CheckpointError::NotFound { .. })));
    // A missing directory is a first start as well.
    let nested = dir.path().join("no-such-dir").join("x.ckp");
    assert!(matches!(checkpoint::restore_or_initial(&mut c, &nested), RestoreOutcome::NoCheckpoint));
}

// --- Atomicity -------------------------------------------------------------------

fn dir_entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

#[test]
fn a_save_leaves_no_tmp_and_a_failed_save_leaves_the_old_file_untouched() {
    let (_, _, cp) = learned();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("estimator.ckp");
    let tmp = dir.path().join("estimator.ckp.tmp");
    assert_eq!(checkpoint::tmp_path(&path).unwrap(), tmp);
    checkpoint::save_atomic(&path, &cp).unwrap();
    assert_eq!(dir_entries(dir.path()), ["estimator.ckp"]);
    let old = std::fs::read(&path).unwrap();

    // A later save replaces it completely.
    let newer = Checkpoint { ticks: 9000, created_unix_s: 1_700_000_600, ..cp };
    checkpoint::save_atomic(&path, &newer).unwrap();
    assert_eq!(dir_entries(dir.path()), ["estimator.ckp"]);
    assert_eq!(checkpoint::load(&path, cp.fingerprint).unwrap(), newer);
    checkpoint::save_atomic(&path, &cp).unwrap();

    // The temporary file cannot be created (a directory is in the way): the old
    // checkpoint is untouched and the error names the temporary file.
    std::fs::create_dir(&tmp).unwrap();
    match checkpoint::save_atomic(&path, &newer) {
        Err(e @ CheckpointError::Io { op: "create temporary file", .. }) => {
            assert!(e.to_string().contains(&tmp.display().to_string()), "{e}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(std::fs::read(&path).unwrap(), old);
    std::fs::remove_dir(&tmp).unwrap();

    // The rename fails (the target is a directory): the temporary file is removed.
    let target_dir = dir.path().join("occupied");
    std::fs::create_dir(&target_dir).unwrap();
    assert!(matches!(checkpoint::save_atomic(&target_dir, &cp), Err(CheckpointError::Io { op: "rename temporary file over", .. })));
    assert_eq!(dir_entries(dir.path()), ["estimator.ckp", "occupied"]);
    std::fs::remove_dir(&target_dir).unwrap();

    // A path in a directory that does not exist: an error, nothing created.
    let missing = dir.path().join("no-such-dir").join("estimator.ckp");
    assert!(matches!(checkpoint::save_atomic(&missing, &cp), Err(CheckpointError::Io { op: "create temporary file", .. })));
    assert_eq!(dir_entries(dir.path()), ["estimator.ckp"]);
    assert_eq!(std::fs::read(&path).unwrap(), old);

    // A path without a file name.
    assert!(matches!(checkpoint::save_atomic(Path::new("/"), &cp), Err(CheckpointError::InvalidPath { .. })));
}

/// Runs `f` on a new thread whose effective capabilities are cleared. capset(2)
/// acts on the calling thread only, so the rest of the test process keeps its
/// own. Without CAP_DAC_OVERRIDE a root user is bound by permission bits like
/// any other user (CI runs as root); for an unprivileged user nothing changes.
#[cfg(target_os = "linux")]
fn without_capabilities<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    #[repr(C)]
    struct CapHeader {
        version: u32,
        pid: i32,
    }
    #[repr(C)]
    #[derive(Clone, Copy, Default)]
    struct CapData {
        effective: u32,
        permitted: u32,
        inheritable: u32,
    }
    extern "C" {
        fn capget(header: *mut CapHeader, data: *mut CapData) -> i32;
        fn capset(header: *mut CapHeader, data: *const CapData) -> i32;
    }
    /// _LINUX_CAPABILITY_VERSION_3: two data words (capabilities 0-31, 32-63).
    const VERSION_3: u32 = 0x2008_0522;
    std::thread::spawn(move || {
        // pid 0: the calling thread.
        let mut header = CapHeader { version: VERSION_3, pid: 0 };
        let mut data = [CapData::default(); 2];
        // SAFETY: header and two data words, as the version-3 ABI asks.
        let r = unsafe { capget(&mut header, data.as_mut_ptr()) };
        assert_eq!(r, 0, "capget: {}", std::io::Error::last_os_error());
        for d in &mut data {
            d.effective = 0;
        }
        // SAFETY: as above; clearing effective capabilities needs no privilege.
        let r = unsafe { capset(&mut header, data.as_ptr()) };
        assert_eq!(r, 0, "capset: {}", std::io::Error::last_os_error());
        f()
    })
    .join()
    .unwrap()
}

#[cfg(target_os = "linux")]
#[test]
fn a_save_into_a_read_only_directory_fails_and_leaves_the_old_file_untouched() {
    use std::os::unix::fs::PermissionsExt;
    let (_, _, cp) = learned();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("estimator.ckp");
    checkpoint::save_atomic(&path, &cp).unwrap();
    let old = std::fs::read(&path).unwrap();
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o555)).unwrap();
    let newer = Checkpoint { ticks: 1, ..cp };
    let (d, p) = (dir.path().to_path_buf(), path.clone());
    // Permission bits do not bind a privileged user (root, CAP_DAC_OVERRIDE): the
    // save runs on a thread without capabilities.
    let (probe, result) = without_capabilities(move || {
        let probe = std::fs::write(d.join("probe"), b"");
        (probe, checkpoint::save_atomic(&p, &newer))
    });
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let probe = probe.err().map(|e| e.kind());
    assert_eq!(
        probe,
        Some(std::io::ErrorKind::PermissionDenied),
        "a plain write into the 0555 directory, without capabilities, must be refused \
         (a file system that ignores permission bits cannot run this test)"
    );
    assert!(matches!(result, Err(CheckpointError::Io { op: "create temporary file", .. })), "{result:?}");
    assert_eq!(std::fs::read(&path).unwrap(), old);
    assert_eq!(dir_entries(dir.path()), ["estimator.ckp"]);
}

#[test]
fn a_checkpoint_can_be_handed_to_a_saver_thread() {
    fn send_clone<T: Send + Clone + 'static>() {}
    send_clone::<Checkpoint>();
    let (_, _, cp) = learned();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("estimator.ckp");
    let p = path.clone();
    std::thread::spawn(move || checkpoint::save_atomic(&p, &cp)).join().unwrap().unwrap();
    assert_eq!(checkpoint::load(&path, cp.fingerprint).unwrap(), cp);
}

// --- Config ------------------------------------------------------------------------

#[test]
fn the_checkpoint_config_parses_and_each_rule_names_field_value_and_bound() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("estimator.ckp");
    let parse = |s: &str| toml::from_str::<CheckpointConfig>(s);
    let c = parse(&format!("path = {:?}", file.display().to_string())).unwrap();
    assert_eq!((c.path.as_path(), c.interval_s), (file.as_path(), 60.0));
    assert_eq!(c.validate(), Ok(()));
    assert_eq!(c.interval(), std::time::Duration::from_secs(60));
    let c = parse(&format!("path = {:?}\ninterval-s = 0.5", file.display().to_string())).unwrap();
    assert_eq!(c.validate(), Ok(()));
    assert!(parse("path = \"x\"\ninterval = 5.0").unwrap_err().to_string().contains("unknown field `interval`"));

    let with = |path: PathBuf, interval_s: f64| CheckpointConfig { path, interval_s }.validate().unwrap_err().to_string();
    assert_eq!(with(file.clone(), 0.05), "checkpoint.interval-s = 0.05 is out of range: must lie in [0.1, 86400] s");
    assert_eq!(with(file.clone(), 90_000.0), "checkpoint.interval-s = 90000 is out of range: must lie in [0.1, 86400] s");
    assert!(with(file.clone(), f64::NAN).starts_with("checkpoint.interval-s = NaN is out of range"));
    assert_eq!(with(PathBuf::new(), 1.0), "checkpoint.path = \"\" is invalid: must not be empty");
    let missing = dir.path().join("nope").join("estimator.ckp");
    assert_eq!(
        with(missing.clone(), 1.0),
        format!("checkpoint.path = \"{}\" is invalid: parent directory \"{}\" does not exist", missing.display(), dir.path().join("nope").display())
    );
    assert!(matches!(
        CheckpointConfig { path: dir.path().to_path_buf(), interval_s: 1.0 }.validate(),
        Err(CheckpointConfigError::Path { problem: "is a directory, must be a file", .. })
    ));
}
