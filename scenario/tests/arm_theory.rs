//! The theorems of the paper checked on a 7-joint arm with gravity (the Panda
//! of deploy/scenarios/panda-payload.toml, carrying a payload its controller
//! is not told about), through the general law of control/src/arm, from the
//! URDF's prior (so every term multiplying z is exercised) and from the true
//! parameters, at 1, 2 and 4 kHz: Eq. (45), Eq. (D5), z = W pi_tilde (Eq. 34),
//! V of Appendix C non-increasing, M_hat positive definite and every link's
//! estimate physically consistent at every tick; no allocation in `step`;
//! two runs bit-identical.

use nalgebra::DVector;
use rtarm_control::arm::ArmController;
use rtarm_ipc::alloc_count::{CountingAllocator, ThreadAllocations};
use rtarm_scenario::arm::{run::run_arm_with, ArmSample, ArmScenario, LoadedArmScenario};
use std::path::PathBuf;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn panda(rate_hz: f64, duration_s: f64, truth: bool) -> LoadedArmScenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/panda-payload.toml");
    let mut s = ArmScenario::load(&path).unwrap();
    s.scenario.controller.rate_hz = rate_hz;
    s.scenario.duration_s = duration_s;
    if truth {
        // The controller's model is the plant's arm, payload included.
        let (_, plant) = rtarm_scenario::arm::run::build(&s).unwrap();
        s.chain = plant.chain().clone();
        s.scenario.plant.payload = None;
    }
    s
}

/// Per-tick records of one run.
struct Run {
    t: Vec<f64>,
    y: Vec<f64>,
    p: Vec<f64>,
    /// ||z - W pi_tilde|| and ||z||.
    z_gap: Vec<f64>,
    z_norm: Vec<f64>,
    /// V_k = 1/2 pi_tilde^T Gamma^-1 pi_tilde after tick k, and V before the first.
    v: Vec<f64>,
    v0: f64,
    consistent: bool,
    m_hat_pd: bool,
    samples: Vec<ArmSample>,
}

fn run(s: &LoadedArmScenario) -> Run {
    let (_, plant) = rtarm_scenario::arm::run::build(s).unwrap();
    let law0 = ArmController::new(s.scenario.controller.clone(), s.chain.clone(), None).unwrap();
    let truth: DVector<f64> = law0.compact(&plant.true_params());
    let vf = |law: &ArmController, pi: &DVector<f64>| {
        let d = pi - &truth;
        0.5 * (law.gamma_inv() * &d).dot(&d)
    };
    let mut r = Run {
        t: vec![],
        y: vec![],
        p: vec![],
        z_gap: vec![],
        z_norm: vec![],
        v: vec![],
        v0: vf(&law0, law0.pi_hat()),
        consistent: true,
        m_hat_pd: true,
        samples: vec![],
    };
    let mut pi_prev = law0.pi_hat().clone();
    let n = s.chain.n();
    let trace = run_arm_with(s, |law, smp| {
        let tel = &smp.telemetry;
        r.t.push(tel.t_s);
        r.y.push(tel.y.norm());
        r.p.push(tel.p.norm());
        // Eq. (34): z = W (pi - pi_hat) with the estimate the tick used.
        let w = law.last_regressor();
        let pred = w * (&truth - &pi_prev);
        let mut gap = 0.0;
        let mut zn = 0.0;
        for i in 0..n {
            gap += (tel.z[i] - pred[i]).powi(2);
            zn += tel.z[i] * tel.z[i];
        }
        r.z_gap.push(gap.sqrt());
        r.z_norm.push(zn.sqrt());
        r.v.push(vf(law, law.pi_hat()));
        r.consistent &= law.consistent_set().contains_strictly(law.pi_hat());
        let m = law.chain().mass_matrix_of(&smp.plant.q, &law.pi_hat_full());
        let mn = nalgebra::DMatrix::from_fn(n, n, |i, j| m[(i, j)]);
        r.m_hat_pd &= mn.cholesky().is_some();
        pi_prev = law.pi_hat().clone();
    })
    .unwrap();
    assert!(trace.fault.is_none(), "{:?}", trace.fault);
    r.samples = trace.samples;
    r
}

/// The largest deviations of one run from the theorems over its 0.5 s.
#[derive(Debug)]
struct Gaps {
    /// max | ||y(t)|| - ||y(t0)|| exp(-sigma2 t) |, Eq. (45).
    y: f64,
    /// max | ||p(t)|| - ||p(t0)|| exp(-k_n t) |, Eq. (D5).
    p: f64,
    /// max ||z - W pi_tilde||, Eq. (34).
    z: f64,
    /// max (V_k - V_k-1) / V_k-1 and V at the end against V(t0).
    dv_rel: f64,
    v0: f64,
    v_end: f64,
}

fn gaps(truth: bool, rate: f64) -> Gaps {
    let s = panda(rate, 0.5, truth);
    let r = run(&s);
    assert!(r.consistent, "an estimate left the consistent set (rate {rate}, truth {truth})");
    assert!(r.m_hat_pd, "M_hat not positive definite at some tick (rate {rate}, truth {truth})");
    let g = s.scenario.controller.gains;
    let (y0, p0) = (r.y[0], r.p[0]);
    let mut out = Gaps { y: 0.0, p: 0.0, z: 0.0, dv_rel: f64::NEG_INFINITY, v0: r.v0, v_end: *r.v.last().unwrap() };
    let mut v_prev = r.v0;
    for k in 0..r.t.len() {
        let t = r.t[k];
        out.y = out.y.max((r.y[k] - y0 * (-g.sigma2 * t).exp()).abs());
        out.p = out.p.max((r.p[k] - p0 * (-g.k_n * t).exp()).abs());
        out.z = out.z.max(r.z_gap[k]);
        if v_prev > 0.0 {
            out.dv_rel = out.dv_rel.max((r.v[k] - v_prev) / v_prev);
        }
        v_prev = r.v[k];
    }
    // y(t0) = xdot_d(t0) (the arm at rest on the path's start), p(t0) = (I - J+J) g(t0).
    assert!((y0 - 0.2 * 0.418_879_020_478_639_06).abs() < 1e-12, "y(t0) = {y0}");
    assert!(p0 > 0.1, "p(t0) = {p0}: the sub-task must act at t0 for D5 to be exercised");
    println!("truth {truth} rate {rate}: {out:?}");
    out
}

const RATES: [f64; 3] = [1000.0, 2000.0, 4000.0];

/// From the URDF's prior, with the unknown payload: every term that multiplies z
/// is exercised (max ||z|| is 3.3 over the first 0.5 s). Measured at 1/2/4 kHz:
/// Eq. 45 gap 2.74e-4 / 1.39e-4 / 7.02e-5, D5 gap 4.06e-3 / 2.08e-3 / 1.05e-3
/// (both first order in T), z gap 6.09e-5 / 1.51e-5 / 3.76e-6 (second order);
/// V never increased, V(0.5 s)/V(t0) = 0.64. Bounds: 1.5x the 1 kHz figure
/// scaled by the order.
#[test]
fn theorems_hold_from_the_prior_and_shrink_with_the_period() {
    let g: Vec<Gaps> = RATES.iter().map(|&r| gaps(false, r)).collect();
    for (k, x) in g.iter().enumerate() {
        let h = (1u32 << k) as f64;
        assert!(x.y <= 1.5 * 2.74e-4 / h, "Eq. 45 at {} Hz: {:e}", RATES[k], x.y);
        assert!(x.p <= 1.5 * 4.06e-3 / h, "D5 at {} Hz: {:e}", RATES[k], x.p);
        assert!(x.z <= 1.5 * 6.09e-5 / (h * h), "Eq. 34 at {} Hz: {:e}", RATES[k], x.z);
        // V of Appendix C computed from the plant's true parameters, not the
        // estimator's bookkeeping: non-increasing every tick, and it falls over the run.
        assert!(x.dv_rel <= 1e-12, "V rose by {:e} (relative) in one tick at {} Hz", x.dv_rel, RATES[k]);
        assert!(x.v_end <= 0.7 * x.v0, "V(0.5 s) = {:e} against V(t0) = {:e}", x.v_end, x.v0);
    }
    for k in 1..3 {
        let (a, b) = (&g[k - 1], &g[k]);
        assert!(a.y / b.y > 1.8 && a.y / b.y < 2.2, "Eq. 45 gap not first order: {:e} -> {:e}", a.y, b.y);
        assert!(a.p / b.p > 1.8 && a.p / b.p < 2.2, "D5 gap not first order: {:e} -> {:e}", a.p, b.p);
        assert!(a.z / b.z > 3.5, "Eq. 34 gap not second order: {:e} -> {:e}", a.z, b.z);
    }
}

/// From the true parameters (payload known): z is only the discretisation
/// error and V (0 at t0) stays at its level. Measured at 1/2/4 kHz: Eq. 45 gap
/// 2.24e-4 / 1.12e-4 / 5.57e-5, D5 2.44e-4 / 1.30e-4 / 6.74e-5, z gap 1.57e-5 /
/// 3.93e-6 / 9.83e-7, V(0.5 s) 7.8e-12 / 4.9e-13 / 3.0e-14.
#[test]
fn theorems_hold_from_the_truth_and_shrink_with_the_period() {
    let g: Vec<Gaps> = RATES.iter().map(|&r| gaps(true, r)).collect();
    for (k, x) in g.iter().enumerate() {
        let h = (1u32 << k) as f64;
        assert_eq!(x.v0, 0.0);
        assert!(x.y <= 1.5 * 2.24e-4 / h, "Eq. 45 at {} Hz: {:e}", RATES[k], x.y);
        assert!(x.p <= 1.5 * 2.44e-4 / h, "D5 at {} Hz: {:e}", RATES[k], x.p);
        assert!(x.z <= 1.5 * 1.57e-5 / (h * h), "Eq. 34 at {} Hz: {:e}", RATES[k], x.z);
        assert!(x.v_end <= 1.5 * 7.8e-12 / (h * h * h * h), "V(0.5 s) at {} Hz: {:e}", RATES[k], x.v_end);
    }
    for k in 1..3 {
        let (a, b) = (&g[k - 1], &g[k]);
        assert!(a.y / b.y > 1.8 && a.y / b.y < 2.2, "Eq. 45 gap not first order: {:e} -> {:e}", a.y, b.y);
        assert!(a.p / b.p > 1.8 && a.p / b.p < 2.2, "D5 gap not first order: {:e} -> {:e}", a.p, b.p);
        assert!(a.z / b.z > 3.5, "Eq. 34 gap not second order: {:e} -> {:e}", a.z, b.z);
    }
}

/// `ArmController::step` and `ChainPlant::step` do not allocate on the 7-joint
/// arm, over a run long enough to meet the projection.
#[test]
fn steps_do_not_allocate_on_the_panda() {
    CountingAllocator::mark_installed();
    let s = panda(1000.0, 3.0, false);
    let (mut law, mut plant) = rtarm_scenario::arm::run::build(&s).unwrap();
    let armed = |f: &mut dyn FnMut()| {
        let before = ThreadAllocations::now().expect("CountingAllocator is the global allocator");
        f();
        ThreadAllocations::now().unwrap().since(before).count
    };
    let mut v = Vec::new();
    assert_eq!(armed(&mut || v = vec![1u8; 16]), 1, "the counter sees an allocation");
    let (mut law_allocs, mut plant_allocs, mut projected) = (0, 0, 0u64);
    let mut state = plant.state();
    for k in 0..s.scenario.ticks() {
        let st = rtarm_control::arm::ArmStateN { q: state.q, qd: state.qd, x: state.x, x_dot: state.x_dot };
        let mut out = None;
        law_allocs += armed(&mut || out = Some(law.step(k as f64 * 1e-3, &st).unwrap()));
        let (tau, tel) = out.unwrap();
        projected += tel.projection_active as u64;
        let mut next = None;
        plant_allocs += armed(&mut || next = Some(plant.step(&tau, 1e-3).unwrap()));
        state = next.unwrap();
    }
    println!("projection active at {projected} ticks");
    assert!(projected > 0, "the run must exercise the projection");
    assert_eq!(law_allocs, 0, "ArmController::step allocated");
    assert_eq!(plant_allocs, 0, "ChainPlant::step allocated");
}

/// Two runs of the same scenario give the same trace bit for bit.
#[test]
fn two_runs_are_bit_identical() {
    let s = panda(1000.0, 1.0, false);
    let a = rtarm_scenario::arm::run_arm(&s).unwrap();
    let b = rtarm_scenario::arm::run_arm(&s).unwrap();
    assert_eq!(a.samples.len(), 1001);
    assert_eq!(a.samples, b.samples);
}

/// The manipulability sub-task (Remark 7): its gradient against central
/// differences of beta = sqrt(det(J J^T)), and on the Panda (15 s, one period of
/// the path) it raises the smallest and the mean manipulability after 1 s against
/// no sub-task, while the task is still tracked.
#[test]
fn manipulability_gradient_and_sub_task() {
    use rtarm_control::arm::SubtaskConfig;
    let s = panda(1000.0, 15.0, false);
    let law = ArmController::new(s.scenario.controller.clone(), s.chain.clone(), None).unwrap();
    let mut q = rtarm_model::chain::JVec::zeros();
    for (i, v) in s.scenario.initial.q_rad.iter().enumerate() {
        q[i] = *v + 0.1 * (i as f64 - 3.0);
    }
    let (b0, g) = law.manipulability(&q).unwrap();
    for k in 0..7 {
        let mut e = rtarm_model::chain::JVec::zeros();
        e[k] = 1e-6;
        let fd = (law.manipulability(&(q + e)).unwrap().0 - law.manipulability(&(q - e)).unwrap().0) / 2e-6;
        assert!((fd - g[k]).abs() <= 1e-8 * b0.max(g.amax()), "d beta/dq_{k}: {} vs {fd}", g[k]);
    }
    // Eqs. (49), (52) at the first tick from rest: the filters start at 0, so z = 0 exactly
    // and p = (I - J+J) g with g = -k_s y_a J_s^T = k_s k_y y_a^2 grad beta (Eqs. 56, 58; Remark 7).
    {
        let mut s = panda(1000.0, 1.0, false);
        s.scenario.controller.subtask = SubtaskConfig::Manipulability;
        let cfg = s.scenario.controller.clone();
        let mut law = ArmController::new(cfg.clone(), s.chain.clone(), None).unwrap();
        let offset = nalgebra::Vector3::from(cfg.task.offset_m);
        let x = s.chain.point_position(&q, &offset);
        let st = rtarm_control::arm::ArmStateN { q, qd: rtarm_model::chain::JVec::zeros(), x, x_dot: nalgebra::Vector3::zeros() };
        let (_, tel) = law.step(0.0, &st).unwrap();
        let (gn, m) = (cfg.gains, 3);
        let y_a = (-gn.k_y * b0).exp();
        let want_g = g * (gn.k_s * gn.k_y * y_a * y_a);
        let j3 = s.chain.point_jacobian(&q, &offset);
        let j = nalgebra::DMatrix::from_fn(m, 7, |r, c| j3[(r, c)]);
        let jp = j.transpose() * (&j * j.transpose()).try_inverse().unwrap();
        let null = nalgebra::DMatrix::<f64>::identity(7, 7) - &jp * &j;
        let want_p = &null * nalgebra::DVector::from_fn(7, |i, _| want_g[i]);
        assert_eq!(tel.z.norm(), 0.0, "fresh filters");
        for i in 0..7 {
            assert!((tel.p[i] - want_p[i]).abs() <= 1e-12 * want_p.amax().max(1e-12), "p_{i}: {} vs {}", tel.p[i], want_p[i]);
        }
        assert!(want_p.amax() > 1e-6, "a non-trivial check: {want_p}");
    }
    let stats = |sub: SubtaskConfig| {
        let mut s = panda(1000.0, 15.0, false);
        s.scenario.controller.subtask = sub;
        // The path keeps the Panda far from singular (beta >= 0.076); the null-space motion
        // gets a strong gain: k_s = 100 (measured with / without: min beta 0.07660 / 0.07643,
        // mean 0.1258 / 0.1234, late error 0.30 / 0.27 mm; k_s = 2 changes beta by 0.3 %).
        s.scenario.controller.gains.k_s = 100.0;
        let law = ArmController::new(s.scenario.controller.clone(), s.chain.clone(), None).unwrap();
        let tr = rtarm_scenario::arm::run_arm(&s).unwrap();
        assert!(tr.fault.is_none(), "{:?}", tr.fault);
        let b: Vec<f64> = tr.samples.iter().filter(|x| x.telemetry.t_s >= 1.0).map(|x| law.manipulability(&x.plant.q).unwrap().0).collect();
        let late = tr.samples.iter().filter(|x| x.telemetry.t_s >= 5.0).map(|x| x.telemetry.e.norm()).fold(0.0, f64::max);
        (b.iter().copied().fold(f64::INFINITY, f64::min), b.iter().sum::<f64>() / b.len() as f64, late)
    };
    let with = stats(SubtaskConfig::Manipulability);
    let without = stats(SubtaskConfig::None);
    println!("manipulability min/mean/late-error: with {with:?}, without {without:?}");
    assert!(with.0 > without.0, "min manipulability {} vs {}", with.0, without.0);
    assert!(with.1 > without.1, "mean manipulability {} vs {}", with.1, without.1);
    assert!(with.2 <= 2e-3, "the task is still tracked: {} m", with.2);
}
