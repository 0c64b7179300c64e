//! Physical invariants of `ChainPlant` (M qdd + C qd + g + D qd = tau, classical
//! RK4, torque held over the 1 kHz control period):
//!
//! * gravity off, no damping, no torque: kinetic energy is conserved, on a
//!   random 7-joint chain and on the Panda;
//! * gravity on, no damping, no torque: kinetic + potential energy is conserved;
//! * tau = g(q0) holds the Panda at rest at q0;
//! * the payload adds exactly its mass and first moment to the last body;
//! * bad payloads, lengths and numbers are refused by name; a non-finite torque is
//!   refused and leaves the state unchanged;
//! * `step` does not allocate (a counting global allocator).

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use rtarm_model::chain::{Chain, ChainJoint, JVec, JointKind, RigidInertia, LINK_PARAMS};
use rtarm_model::urdf::chain_from_urdf_str;
use rtarm_plant_sim::chain_plant::{ChainPlant, ChainPlantError, PayloadConfig};
use rtarm_plant_sim::PlantFault;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};
use std::sync::atomic::{AtomicUsize, Ordering};

/// One 1 kHz control period.
const DT_S: f64 = 1e-3;
/// The Panda's "ready" pose [0, -pi/4, 0, -3 pi/4, 0, pi/2, pi/4].
const Q_READY: [f64; 7] = [0.0, -FRAC_PI_4, 0.0, -3.0 * FRAC_PI_4, 0.0, FRAC_PI_2, FRAC_PI_4];

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static WATCH: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if WATCH.with(|w| w.get()) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if WATCH.with(|w| w.get()) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn panda_urdf() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/robots/panda.urdf")).expect("panda.urdf")
}

/// The Panda from panda_link0 to the flange panda_link8 (the hand not included).
fn panda() -> Chain {
    chain_from_urdf_str(&panda_urdf(), "panda_link0", "panda_link8").expect("panda chain")
}

/// `chain` with every joint's damping set to zero (same gravity).
fn undamped(chain: &Chain) -> Chain {
    let mut joints = chain.joints().to_vec();
    for j in joints.iter_mut() {
        j.damping = 0.0;
    }
    let mut out = Chain::new(chain.base_link().into(), chain.tip_link().into(), joints, *chain.tip_offset());
    out.set_gravity(*chain.gravity());
    out
}

/// Deterministic pseudo-random numbers in [-1, 1) (xorshift64*).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let x = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
        (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
    fn v3(&mut self, scale: f64) -> Vector3<f64> {
        Vector3::new(self.next(), self.next(), self.next()) * scale
    }
    fn rotation(&mut self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_scaled_axis(self.v3(3.0))
    }
}

/// A random 7-joint chain (revolute; joint 4 prismatic if `prismatic`), no
/// damping: random joint placements and axes, masses 0.5..2.5 kg, centres of mass
/// within 0.1 m, and principal moments (a, b, c) in a random frame with the
/// triangle inequalities.
fn random_chain(seed: u64, prismatic: bool) -> Chain {
    let mut r = Rng(seed);
    let joints = (0..7)
        .map(|i| {
            let kind = if prismatic && i == 3 { JointKind::Prismatic } else { JointKind::Revolute };
            let (a, b) = (0.01 + 0.01 * r.next().abs(), 0.01 + 0.01 * r.next().abs());
            let c = (a - b).abs() + (a + b - (a - b).abs()) * (0.1 + 0.8 * r.next().abs());
            let rot = r.rotation().to_rotation_matrix();
            let rot = rot.matrix();
            ChainJoint {
                name: format!("j{i}"),
                link: format!("l{i}"),
                kind,
                x_tree: Isometry3::from_parts(Translation3::from(r.v3(0.2)), r.rotation()),
                axis: r.v3(1.0).normalize(),
                lower: -3.0,
                upper: 3.0,
                effort: f64::INFINITY,
                velocity: f64::INFINITY,
                damping: 0.0,
                inertia: RigidInertia {
                    mass: 1.5 + r.next(),
                    com: r.v3(0.1),
                    inertia_com: rot * Matrix3::from_diagonal(&Vector3::new(a, b, c)) * rot.transpose(),
                },
            }
        })
        .collect();
    let tip = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.1), UnitQuaternion::identity());
    Chain::new("base".into(), "tip".into(), joints, tip)
}

fn kinetic(p: &ChainPlant) -> f64 {
    let s = p.state();
    0.5 * (p.chain().mass_matrix(&s.q) * s.qd).dot(&s.qd)
}

/// `-sum_i m_i g . p_com,i` (base frame).
fn potential(p: &ChainPlant) -> f64 {
    let c = p.chain();
    let fk = c.forward_kinematics(&p.state().q);
    c.joints().iter().enumerate().map(|(i, j)| -j.inertia.mass * c.gravity().dot(&(fk[i] * Point3::from(j.inertia.com)).coords)).sum()
}

/// Steps 10 s at 1 kHz with tau = 0 and returns max |E - E0| / E0 of `energy`,
/// and the largest joint excursion from the start.
fn drift_over_10_s(p: &mut ChainPlant, energy: impl Fn(&ChainPlant) -> f64) -> (f64, f64, f64) {
    let e0 = energy(p);
    let q0 = p.state().q;
    let mut drift: f64 = 0.0;
    let mut moved: f64 = 0.0;
    for _ in 0..10_000 {
        p.step(&JVec::zeros(), DT_S).expect("step");
        drift = drift.max((energy(p) - e0).abs() / e0.abs());
        moved = moved.max((p.state().q - q0).amax());
    }
    assert!((p.state().t_s - 10.0).abs() < 1e-9);
    (e0, drift, moved)
}

fn start(n: usize, seed: u64, scale_q: f64, scale_qd: f64) -> (Vec<f64>, Vec<f64>) {
    let mut r = Rng(seed);
    ((0..n).map(|_| scale_q * r.next()).collect(), (0..n).map(|_| scale_qd * r.next()).collect())
}

/// RK4 steps per 1 ms period in the conservation tests: one, so that the energy
/// error measured is RK4's truncation error, reproducible to about 20 % when the
/// start is perturbed by 1e-12 relative (these motions are chaotic). With the
/// shipped 4 substeps it is 16x to 256x smaller and at the round-off level,
/// where such a perturbation scatters it by up to 3.6x (measured: 2.4e-14 to
/// 5.1e-14 relative for the free Panda, 7.5e-10 to 2.7e-9 for the falling one),
/// too noisy for a 1.5x bound.
const ENERGY_SUBSTEPS: u32 = 1;

/// Gravity off, D = 0, tau = 0: (1/2) qd^T M qd is a constant of motion.
/// Random 7-joint chain with a prismatic joint, qd0 up to 1.5 rad/s: measured
/// max relative drift over 10 s 2.63e-13 (E0 = 0.599 J; 2.40e-13 to 2.80e-13
/// under 1e-12 perturbations of qd0). Bound: 1.5x the measured value.
#[test]
fn random_chain_free_motion_conserves_kinetic_energy() {
    const BOUND: f64 = 4.0e-13;
    let mut c = random_chain(7, true);
    c.set_gravity(Vector3::zeros());
    let (q0, qd0) = start(7, 11, 1.0, 1.5);
    let mut p = ChainPlant::new(c, None, Vector3::zeros(), ENERGY_SUBSTEPS, &q0, &qd0).expect("plant");
    let (e0, drift, moved) = drift_over_10_s(&mut p, kinetic);
    println!("random chain: E0 = {e0:.4} J, max relative kinetic-energy drift over 10 s {drift:.3e}, max |q - q0| {moved:.2}");
    assert!(e0 > 0.01, "E0 = {e0}");
    assert!(moved > 1.0, "the chain hardly moved: {moved}");
    assert!(drift < BOUND, "relative kinetic-energy drift {drift:e} exceeds {BOUND:e}");
}

/// The same on the Panda to panda_link8 (damping zeroed), from the ready pose
/// with qd0 up to 1 rad/s: measured 4.94e-13 (E0 = 0.266 J; 4.82e-13 to
/// 4.99e-13 perturbed). Bound: 1.5x the measured value.
#[test]
fn panda_free_motion_conserves_kinetic_energy() {
    const BOUND: f64 = 7.4e-13;
    let mut c = undamped(&panda());
    c.set_gravity(Vector3::zeros());
    let (_, qd0) = start(7, 5, 0.0, 1.0);
    let mut p = ChainPlant::new(c, None, Vector3::zeros(), ENERGY_SUBSTEPS, &Q_READY, &qd0).expect("plant");
    let (e0, drift, moved) = drift_over_10_s(&mut p, kinetic);
    println!("panda: E0 = {e0:.4} J, max relative kinetic-energy drift over 10 s {drift:.3e}, max |q - q0| {moved:.2}");
    assert!(moved > 1.0, "the arm hardly moved: {moved}");
    assert!(drift < BOUND, "relative kinetic-energy drift {drift:e} exceeds {BOUND:e}");
}

/// Gravity on, D = 0, tau = 0: T + V with V = -sum m_i g . p_com,i is conserved.
/// The Panda falls from the ready pose (qd0 up to 0.5 rad/s) and swings through
/// for 10 s, reaching T_max = 79.3 J: measured max |E - E0| = 3.6e-5 J, 4.60e-7
/// of T_max (the scale of the energy exchanged; 3.66e-7 to 4.60e-7 perturbed).
/// Bound: 1.5x the measured value.
#[test]
fn panda_falling_under_gravity_conserves_total_energy() {
    const BOUND: f64 = 6.9e-7;
    let c = undamped(&panda());
    let (_, qd0) = start(7, 9, 0.0, 0.5);
    let mut p = ChainPlant::new(c, None, Vector3::zeros(), ENERGY_SUBSTEPS, &Q_READY, &qd0).expect("plant");
    let e0 = kinetic(&p) + potential(&p);
    let (mut drift, mut t_max): (f64, f64) = (0.0, 0.0);
    for _ in 0..10_000 {
        p.step(&JVec::zeros(), DT_S).expect("step");
        let t = kinetic(&p);
        t_max = t_max.max(t);
        drift = drift.max((t + potential(&p) - e0).abs());
    }
    println!("panda under gravity: max kinetic energy {t_max:.3} J, max |E - E0| {drift:.3e} J, relative {:.3e}", drift / t_max);
    assert!(t_max > 5.0, "the arm hardly fell: T_max = {t_max}");
    assert!(drift / t_max < BOUND, "relative total-energy drift {:e} exceeds {BOUND:e}", drift / t_max);
}

/// The same on a random all-revolute chain: T_max = 59.8 J, measured max
/// |E - E0| = 4.1e-6 J, 6.81e-8 of T_max (6.63e-8 to 6.81e-8 perturbed). Bound:
/// 1.5x the measured value.
#[test]
fn random_chain_under_gravity_conserves_total_energy() {
    const BOUND: f64 = 1.0e-7;
    let c = random_chain(3, false);
    let (q0, qd0) = start(7, 4, 1.0, 0.5);
    let mut p = ChainPlant::new(c, None, Vector3::zeros(), ENERGY_SUBSTEPS, &q0, &qd0).expect("plant");
    let e0 = kinetic(&p) + potential(&p);
    let (mut drift, mut t_max): (f64, f64) = (0.0, 0.0);
    for _ in 0..10_000 {
        p.step(&JVec::zeros(), DT_S).expect("step");
        let t = kinetic(&p);
        t_max = t_max.max(t);
        drift = drift.max((t + potential(&p) - e0).abs());
    }
    println!("random chain under gravity: max kinetic energy {t_max:.3} J, max |E - E0| {drift:.3e} J, relative {:.3e}", drift / t_max);
    assert!(t_max > 1.0, "the chain hardly fell: T_max = {t_max}");
    assert!(drift / t_max < BOUND, "relative total-energy drift {:e} exceeds {BOUND:e}", drift / t_max);
}

/// tau = g(q0), held, keeps the Panda (with its URDF damping) at rest at q0:
/// measured max |q - q0| over 1 s: exactly 0 (M qdd = tau - rnea(q0, 0, 0) is
/// evaluated by the same code as g(q0), so qdd = 0 bit for bit); bound 1e-9 rad.
#[test]
fn gravity_torque_holds_the_panda_still() {
    let c = panda();
    let mut q0 = JVec::zeros();
    q0.rows_mut(0, 7).copy_from_slice(&Q_READY);
    let tau = c.gravity_torque(&q0);
    assert!(tau.amax() > 10.0, "g(q0) = {tau}");
    let mut p = ChainPlant::new(c, None, Vector3::zeros(), 4, &Q_READY, &[0.0; 7]).expect("plant");
    let mut drift: f64 = 0.0;
    for _ in 0..1000 {
        let s = p.step(&tau, DT_S).expect("step");
        drift = drift.max((s.q - q0).amax());
    }
    println!("static hold: max |q - q0| over 1 s = {drift:.3e} rad");
    assert!(drift < 1e-9, "the arm drifted {drift:e} rad under tau = g(q0)");
    // Without the gravity torque it falls (the check is not vacuous).
    let mut fall = ChainPlant::new(panda(), None, Vector3::zeros(), 4, &Q_READY, &[0.0; 7]).expect("plant");
    for _ in 0..100 {
        fall.step(&JVec::zeros(), DT_S).expect("step");
    }
    assert!((fall.state().q - q0).amax() > 1e-3);
}

/// The payload's point mass adds exactly `mass_kg` to the last body's mass and
/// `mass_kg * offset` (the offset in the last body's frame: through the tip
/// offset, here panda_link8 = link7 + 0.107 m along z) to its first moment, and
/// `m (|r|^2 1 - r r^T)` to its inertia about the origin; nothing else changes.
#[test]
fn payload_adds_mass_and_first_moment_to_the_last_body() {
    let c = panda();
    let before = c.params();
    let payload = PayloadConfig { mass_kg: 1.25, offset_m: [0.02, -0.03, 0.1] };
    let p = ChainPlant::new(c.clone(), Some(payload), Vector3::zeros(), 4, &Q_READY, &[0.0; 7]).expect("plant");
    let after = p.true_params();
    let last = LINK_PARAMS * 6;
    let r = (c.tip_offset() * Point3::from(Vector3::from(payload.offset_m))).coords;
    assert!((r - Vector3::new(0.02, -0.03, 0.207)).amax() < 1e-16, "{r}");
    assert_eq!(after[last], before[last] + 1.25, "mass");
    let h_delta = Vector3::new(after[last + 1], after[last + 2], after[last + 3]) - Vector3::new(before[last + 1], before[last + 2], before[last + 3]);
    assert!((h_delta - r * 1.25).amax() < 1e-15, "first moment changed by {h_delta}, expected {}", r * 1.25);
    let i_delta = 1.25 * (Matrix3::identity() * r.norm_squared() - r * r.transpose());
    let expect = [i_delta[(0, 0)], i_delta[(0, 1)], i_delta[(0, 2)], i_delta[(1, 1)], i_delta[(1, 2)], i_delta[(2, 2)]];
    for (k, e) in expect.iter().enumerate() {
        let d = after[last + 4 + k] - before[last + 4 + k];
        assert!((d - e).abs() < 1e-15, "inertia entry {k}: changed by {d}, expected {e}");
    }
    for k in (0..after.len()).filter(|k| !(last..last + LINK_PARAMS).contains(k)) {
        assert_eq!(after[k], before[k], "parameter {k} changed");
    }
    // And the dynamics see it: the gravity torque of joint 2 grows.
    let mut q = JVec::zeros();
    q.rows_mut(0, 7).copy_from_slice(&Q_READY);
    assert!((p.chain().gravity_torque(&q) - c.gravity_torque(&q)).amax() > 1.0);
    // A zero payload changes nothing.
    let zero = ChainPlant::new(c.clone(), Some(PayloadConfig { mass_kg: 0.0, offset_m: [0.0; 3] }), Vector3::zeros(), 4, &Q_READY, &[0.0; 7]).unwrap();
    assert_eq!(zero.true_params(), before);
}

fn err(payload: Option<PayloadConfig>, substeps: u32, q0: &[f64], qd0: &[f64]) -> String {
    ChainPlant::new(panda(), payload, Vector3::zeros(), substeps, q0, qd0).expect_err("must be refused").to_string()
}

#[test]
fn bad_payload_lengths_and_numbers_are_refused_by_name() {
    let z = [0.0; 7];
    let pl = |m: f64, o: [f64; 3]| Some(PayloadConfig { mass_kg: m, offset_m: o });
    assert_eq!(err(pl(-0.1, [0.0; 3]), 4, &z, &z), "payload.mass-kg = -0.1 is out of range: must lie in [0, 100] kg");
    assert_eq!(err(pl(100.5, [0.0; 3]), 4, &z, &z), "payload.mass-kg = 100.5 is out of range: must lie in [0, 100] kg");
    assert_eq!(err(pl(f64::NAN, [0.0; 3]), 4, &z, &z), "payload.mass-kg = NaN is out of range: must lie in [0, 100] kg");
    assert_eq!(err(pl(1.0, [0.0, f64::INFINITY, 0.0]), 4, &z, &z), "payload.offset-m[1] = inf is not a finite number");
    assert_eq!(err(pl(1.0, [1.2, 0.0, 1.6001]), 4, &z, &z).split(" = ").next().unwrap(), "|payload.offset-m|");
    assert!(err(pl(1.0, [1.2, 0.0, 1.6001]), 4, &z, &z).ends_with("is out of range: must be at most 2 m"));
    // The bounds themselves are accepted.
    ChainPlant::new(panda(), pl(100.0, [1.2, 0.0, 1.6]), Vector3::zeros(), 4, &z, &z).expect("bounds are inclusive");
    assert_eq!(err(None, 4, &z[..6], &z), "q0 has 6 entries: the chain has n = 7 joints");
    assert_eq!(err(None, 4, &z, &[0.0; 8]), "qd0 has 8 entries: the chain has n = 7 joints");
    assert_eq!(err(None, 4, &[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0], &z), "q0[2] = NaN is not a finite number");
    assert_eq!(err(None, 0, &z, &z), "substeps = 0 is out of range: must lie in [1, 10000]");
    assert_eq!(err(None, 10_001, &z, &z), "substeps = 10001 is out of range: must lie in [1, 10000]");
    let e = ChainPlant::new(panda(), None, Vector3::new(0.0, f64::NAN, 0.0), 4, &z, &z).unwrap_err();
    assert!(matches!(e, ChainPlantError::NonFinite { field: "task-offset", index: 1, .. }), "{e}");
    assert_eq!(e.to_string(), "task-offset[1] = NaN is not a finite number");
}

#[test]
fn non_finite_torque_is_refused_and_state_unchanged() {
    let mut p = ChainPlant::new(panda(), None, Vector3::zeros(), 4, &Q_READY, &[0.1; 7]).unwrap();
    p.step(&JVec::zeros(), DT_S).unwrap();
    let before = p.state();
    let mut bad = JVec::zeros();
    bad[6] = f64::NAN;
    assert_eq!(p.step(&bad, DT_S), Err(PlantFault::NonFiniteTorque));
    assert_eq!(p.state(), before);
    // Entries past n are ignored.
    let mut past = JVec::zeros();
    past[7] = f64::NAN;
    past[11] = 1e9;
    let mut twin = p.clone();
    assert_eq!(p.step(&past, DT_S), twin.step(&JVec::zeros(), DT_S));
    assert!(p.state().q.rows(7, 5).iter().all(|&v| v == 0.0));
}

/// The reported task point: x = point_position(q, offset), x_dot = J qd, and
/// x_dot agrees with the central difference of x along the motion.
#[test]
fn state_reports_the_task_point() {
    let off = Vector3::new(0.0, 0.0, 0.1);
    let mut p = ChainPlant::new(panda(), None, off, 8, &Q_READY, &[0.3, -0.2, 0.1, 0.4, -0.3, 0.2, 0.5]).unwrap();
    let s0 = p.state();
    assert_eq!(s0.x, p.chain().point_position(&s0.q, &off));
    let s1 = p.step(&JVec::zeros(), DT_S).unwrap();
    let s2 = p.step(&JVec::zeros(), DT_S).unwrap();
    let fd = (s2.x - s0.x) / (2.0 * DT_S);
    assert!((fd - s1.x_dot).amax() < 1e-5 * s1.x_dot.amax().max(1.0), "{fd} vs {}", s1.x_dot);
}

#[test]
fn step_does_not_allocate() {
    let mut p = ChainPlant::new(panda(), Some(PayloadConfig { mass_kg: 1.0, offset_m: [0.0, 0.0, 0.05] }), Vector3::zeros(), 4, &Q_READY, &[0.2; 7])
        .unwrap();
    let mut tau = JVec::zeros();
    tau[1] = 1.0;
    let before = ALLOCS.load(Ordering::SeqCst);
    WATCH.with(|w| w.set(true));
    let mut sink = 0.0;
    for _ in 0..100 {
        sink += p.step(&tau, DT_S).map(|s| s.x.x).unwrap_or(f64::NAN);
    }
    sink += p.state().x_dot.y;
    WATCH.with(|w| w.set(false));
    let during = ALLOCS.load(Ordering::SeqCst) - before;
    assert!(sink.is_finite());
    assert_eq!(during, 0, "100 steps allocated {during} times");
    // The counter works.
    WATCH.with(|w| w.set(true));
    let _ = panda();
    WATCH.with(|w| w.set(false));
    assert!(ALLOCS.load(Ordering::SeqCst) > before);
}
