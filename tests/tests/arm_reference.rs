//! The general law (`rtarm_control::arm::ArmController`, docs/arm.md) against an
//! independent implementation of it, tick by tick (issue 14: "the independent
//! reference of the law-tests issue extended to n joints").
//!
//! `deploy/scenarios/panda-payload.toml`, shortened to [`DURATION_S`], runs in
//! process (`run_arm_with`: the general law and the general plant in lockstep).
//! Every tick's t, q, qd, x, x_dot, the law's torque, its estimate after the
//! tick and whether the projection was active are recorded, with Gamma and
//! Gamma^-1 every [`GAMMA_EVERY`] ticks (and at t0, from a fresh controller),
//! the scenario's controller configuration, the URDF, the joint and torque
//! limits. `tests/python/arm_reference.py` (the test venv's Python with
//! Pinocchio 4.1.0 and numpy, `rtarm_system_tests::python`) rebuilds the law
//! from that: the Panda model from the URDF with Pinocchio (crba, rnea,
//! computeCoriolisMatrix, computeJointTorqueRegressor, frame Jacobians and
//! their time variation), everything else in numpy, sharing no code with
//! `control/src/arm` or `model/`; it is driven with the recorded states and
//! keeps its own filters, estimate, Gamma^-1 and torque history. Its
//! least-squares step is the information form of Eqs. (46)-(47)
//! (`Gamma^-1 += T W^T W`, then a 77 x 77 solve), where the law uses the
//! equivalent recursive-least-squares (Woodbury) form.
//!
//! **The projection** (Remark 4) is not reimplemented: at a tick where the law
//! reports it active the reference adopts the law's recorded estimate after that
//! tick (its own least-squares step is still taken to decide, independently,
//! whether the step left the consistent set; both must agree). Those ticks are
//! counted; pi_hat is compared at every other tick, tau at every tick (the
//! adopted estimate only enters the next ticks), Gamma at every recorded tick (it
//! does not depend on the projection).
//!
//! Asserted per tick, with `|.|` the largest absolute entry:
//! `|tau_ref - tau| <= TOL max(|tau|, 1)`, `|pi_ref - pi_hat| <= TOL |pi_hat|`,
//! `|Gamma_ref - Gamma| <= TOL |Gamma|` (and the same for Gamma^-1), TOL = 1e-9;
//! the initial estimate and Gamma(t0) likewise; the reference's own projection
//! verdict and saturation equal the law's at every tick; at every adopted tick the
//! law's estimate is strictly consistent and satisfies the projection's guarantee
//! `||x - q||^2 <= ||p - q||^2 - 1/2 ||p - x||^2` (metric Gamma^-1, p the
//! reference's least-squares step, q the plant's parameters, computed by the
//! reference from the URDF and the payload).
//!
//! **Measured** (16 s = 16 001 ticks at 1 kHz, which holds every switch of the
//! projection in this scenario: active over ticks 62-236, 394-8727, 10119-12174
//! and 13718-15374, never after 15.4 s; 12 222 ticks adopted, 3 779 compared),
//! largest relative deviations: tau 1.9e-14, pi_hat 7.1e-16, Gamma 1.4e-14,
//! Gamma^-1 4.3e-14; the initial pi_hat 2.2e-17 (joint 7's body, the hand merged
//! by Pinocchio, 2.8e-17 absolute), Gamma(t0) exact; no verdict differs; the
//! guarantee holds with a relative slack of at least 1.8e-9. Gamma^-1 deviates
//! most on diagonal entries of 1e6 (second moments of links 1-6, 1/sigma^2, which
//! the path barely informs): each tick adds a small T W^T W to them, and the two
//! sums round differently at ulp(1e6) = 1.2e-10, which over 16 000 ticks bounds
//! the gap by about 1e-6 (1e-12 relative). cond(Gamma^-1) is largest at t0, 4.0e6
//! (the spread of Gamma(t0)'s variances), and falls to 1.2e4 by 16 s as link 7's
//! mass is learnt, so the inverse adds nothing worse: the information form and
//! the law's recursive least squares agree to rounding. The full 30 s run (once,
//! by hand, DURATION_S = 30: 17 779 ticks compared): tau 1.9e-14, pi_hat 7.1e-16,
//! Gamma 2.7e-14, Gamma^-1 4.3e-14, cond(Gamma^-1) 1.2e4 at 30 s. The test
//! takes about 40 s (release), the reference about 2 ms a tick.
//!
//! **The test can fail**: each of these changes to the reference, one at a time,
//! fails it at tick 1 on tau (relative deviation at tick 1): Eq. (54) with the
//! printed plus on J_phi 4.7e-6; Eq. (43) with +Jdot z 4.4e-6; Mhat_dot without
//! M(q, pi_hat_dot) 8.7e-7; Eq. (46) with the old Gamma 7.7e-9; the regressor
//! filter's input held instead of linear 2.7e-5; gdot without the
//! k_y^2 y_a grad beta grad beta^T term 4.2e-6. (P(t0) = 0 instead of
//! -alpha Y_p(t0) is invisible here: the arm starts at rest, Y_p(t0) = 0.)
//!
//! The JSON exchanged is printed by serde_json (shortest round-trip) and
//! Python's `json` (repr); Python reads the law's numbers exactly, serde_json's
//! parser may be one ulp off, far below TOL. `RTARM_ARM_REFERENCE_DIR=<dir>`
//! keeps both files, and the law's Gamma snapshots, for debugging.
//!
//! Without Python or network (the venv is built on first use) this test fails;
//! it is not skipped.

// `!(d <= TOL)` on purpose: a NaN deviation fails.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use rtarm_control::arm::ArmController;
use rtarm_scenario::arm::run::{build, run_arm_with};
use rtarm_scenario::arm::ArmScenario;
use rtarm_system_tests::python::{python, workspace_root};
use serde_json::{json, Value};
use std::process::Command;
use std::time::Instant;

/// Length of the run: 16 001 ticks at 1 kHz, every switch of the projection.
const DURATION_S: f64 = 16.0;
/// Gamma and Gamma^-1 are compared every this many ticks (and at the last).
const GAMMA_EVERY: usize = 500;
/// Relative agreement asserted on tau, pi_hat, Gamma, Gamma^-1.
const TOL: f64 = 1e-9;

fn vec_of(v: &Value) -> Vec<f64> {
    v.as_array().expect("an array").iter().map(|x| x.as_f64().expect("a number")).collect()
}

fn mat_of(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().expect("an array of rows").iter().map(vec_of).collect()
}

fn amax(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |a, b| a.max(b.abs()))
}

/// `max|a - b|` over matching entries.
fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            assert!(x.is_finite() && y.is_finite(), "non-finite entry: {x} vs {y}");
            (x - y).abs()
        })
        .fold(0.0, f64::max)
}

fn flat(m: &nalgebra::DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows()).map(|r| m.row(r).iter().copied().collect()).collect()
}

/// Recorded per tick.
struct Tick {
    t: f64,
    q: Vec<f64>,
    qd: Vec<f64>,
    x: Vec<f64>,
    x_dot: Vec<f64>,
    tau_law: Vec<f64>,
    tau: Vec<f64>,
    saturated: bool,
    pi_hat: Vec<f64>,
    projection_active: bool,
}

/// The law's Gamma and Gamma^-1 after a tick (rows).
struct Snapshot {
    tick: usize,
    gamma: Vec<Vec<f64>>,
    gamma_inv: Vec<Vec<f64>>,
}

/// Largest deviation and where.
#[derive(Default, Clone, Copy)]
struct Worst {
    rel: f64,
    tick: usize,
}

impl Worst {
    fn see(&mut self, rel: f64, tick: usize) {
        if rel > self.rel || self.rel.is_nan() {
            *self = Worst { rel, tick };
        }
    }
}

#[test]
fn general_law_matches_the_independent_reference_tick_by_tick() {
    let root = workspace_root();
    let path = root.join("deploy/scenarios/panda-payload.toml");
    let mut s = ArmScenario::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    s.scenario.duration_s = DURATION_S;
    let cfg = s.scenario.controller.clone();
    let n = s.chain.n();
    let m = cfg.task.kind.dims();
    let fresh = ArmController::new(cfg.clone(), s.chain.clone(), None).expect("the scenario's law");
    let truth: Vec<f64> = {
        let (law, plant) = build(&s).expect("the scenario's law and plant");
        law.compact(&plant.true_params()).iter().copied().collect()
    };

    let started = Instant::now();
    let mut ticks: Vec<Tick> = Vec::new();
    let mut gammas: Vec<Snapshot> = Vec::new();
    let total = s.scenario.ticks() as usize;
    let trace = run_arm_with(&s, |law, sample| {
        let k = ticks.len();
        let pl = &sample.plant;
        ticks.push(Tick {
            t: sample.telemetry.t_s,
            q: pl.q.rows(0, n).iter().copied().collect(),
            qd: pl.qd.rows(0, n).iter().copied().collect(),
            x: pl.x.rows(0, m).iter().copied().collect(),
            x_dot: pl.x_dot.rows(0, m).iter().copied().collect(),
            tau_law: sample.tau_law.rows(0, n).iter().copied().collect(),
            tau: sample.tau.rows(0, n).iter().copied().collect(),
            saturated: sample.saturated,
            pi_hat: law.pi_hat().iter().copied().collect(),
            projection_active: sample.telemetry.projection_active,
        });
        if k.is_multiple_of(GAMMA_EVERY) || k + 1 == total {
            gammas.push(Snapshot { tick: k, gamma: flat(law.gamma()), gamma_inv: flat(law.gamma_inv()) });
        }
    })
    .expect("the scenario runs");
    assert!(trace.fault.is_none(), "the run faulted: {:?}", trace.fault);
    assert_eq!(ticks.len(), total);
    let rust_s = started.elapsed().as_secs_f64();

    let input = json!({
        "scenario": s.scenario.name,
        "urdf": s.urdf_path.canonicalize().expect("the URDF exists").display().to_string(),
        "base_link": s.scenario.robot.base_link,
        "tip_link": s.scenario.robot.tip_link,
        "gravity_m_s2": s.scenario.robot.gravity_m_s2,
        "n": n,
        "m": m,
        "joint_names": s.chain.joints().iter().map(|j| j.name.clone()).collect::<Vec<_>>(),
        "lower": trace.lower,
        "upper": trace.upper,
        "effort_limit": trace.effort_limit,
        "controller": serde_json::to_value(&cfg).expect("the controller configuration serialises"),
        "period_s": cfg.period_s(),
        "payload": s.scenario.plant.payload.map(|p| json!({"mass-kg": p.mass_kg, "offset-m": p.offset_m})),
        "truth": truth,
        "initial": {
            "pi_hat": fresh.pi_hat().iter().copied().collect::<Vec<f64>>(),
            "gamma": flat(fresh.gamma()),
            "gamma_inv": flat(fresh.gamma_inv()),
        },
        "ticks": ticks.iter().map(|k| json!({
            "t": k.t, "q": k.q, "qd": k.qd, "x": k.x, "x_dot": k.x_dot,
            "tau_law": k.tau_law, "tau": k.tau, "saturated": k.saturated,
            "pi_hat": k.pi_hat, "projection_active": k.projection_active,
        })).collect::<Vec<_>>(),
        "gamma_ticks": gammas.iter().map(|g| g.tick).collect::<Vec<_>>(),
    });

    // RTARM_ARM_REFERENCE_DIR keeps the exchanged files (for debugging the reference).
    let keep = std::env::var_os("RTARM_ARM_REFERENCE_DIR").map(std::path::PathBuf::from);
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dir = keep.clone().unwrap_or_else(|| tmp.path().to_path_buf());
    std::fs::create_dir_all(&dir).unwrap();
    let (in_path, out_path) = (dir.join("arm_reference_in.json"), dir.join("arm_reference_out.json"));
    std::fs::write(&in_path, serde_json::to_vec(&input).unwrap()).unwrap();
    if keep.is_some() {
        let law_gammas: Vec<Value> =
            gammas.iter().map(|g| json!({"tick": g.tick, "gamma": g.gamma, "gamma_inv": g.gamma_inv})).collect();
        std::fs::write(dir.join("arm_reference_law_gammas.json"), serde_json::to_vec(&law_gammas).unwrap()).unwrap();
    }

    let script = root.join("tests/python/arm_reference.py");
    let py = python();
    let started = Instant::now();
    let out = Command::new(&py)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .arg(&script)
        .arg(&in_path)
        .arg(&out_path)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {} {}: {e}", py.display(), script.display()));
    let python_s = started.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "{} {} failed ({}):\n{}",
        py.display(),
        script.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let r: Value = serde_json::from_slice(&std::fs::read(&out_path).expect("the reference wrote its result"))
        .expect("the reference's result is JSON");

    // t0: the prior (Pinocchio's reading of the URDF, joint 7 with the hand merged)
    // and Gamma(t0) from the stated uncertainties.
    let pi0 = vec_of(&r["initial"]["pi_hat"]);
    let pi0_law: Vec<f64> = fresh.pi_hat().iter().copied().collect();
    let dev_pi0 = max_diff(&pi0, &pi0_law) / amax(&pi0_law);
    let g0: Vec<f64> = mat_of(&r["initial"]["gamma"]).concat();
    let g0_law: Vec<f64> = flat(fresh.gamma()).concat();
    let dev_g0 = max_diff(&g0, &g0_law) / amax(&g0_law);

    let tau_ref = mat_of(&r["tau"]);
    let pi_ref = mat_of(&r["pi_hat"]);
    let proj_ref: Vec<bool> = r["projection_needed"].as_array().unwrap().iter().map(|b| b.as_bool().unwrap()).collect();
    let sat_ref: Vec<bool> = r["saturated"].as_array().unwrap().iter().map(|b| b.as_bool().unwrap()).collect();
    assert_eq!(tau_ref.len(), total);
    assert_eq!(pi_ref.len(), total);

    let (mut w_tau, mut w_pi, mut w_gam, mut w_ginv) = (Worst::default(), Worst::default(), Worst::default(), Worst::default());
    let mut bad: Vec<String> = Vec::new();
    let (mut adopted, mut verdicts) = (0, 0);
    for (k, tk) in ticks.iter().enumerate() {
        let d = max_diff(&tau_ref[k], &tk.tau_law) / amax(&tk.tau_law).max(1.0);
        w_tau.see(d, k);
        if !(d <= TOL) {
            bad.push(format!("tick {k} (t = {:.3} s): tau deviates {d:.3e} relative", tk.t));
        }
        if proj_ref[k] != tk.projection_active {
            verdicts += 1;
            bad.push(format!("tick {k}: projection needed: reference {} vs law {}", proj_ref[k], tk.projection_active));
        }
        if sat_ref[k] != tk.saturated {
            bad.push(format!("tick {k}: saturated: reference {} vs law {}", sat_ref[k], tk.saturated));
        }
        if tk.projection_active {
            adopted += 1;
            continue;
        }
        let d = max_diff(&pi_ref[k], &tk.pi_hat) / amax(&tk.pi_hat);
        w_pi.see(d, k);
        if !(d <= TOL) {
            bad.push(format!("tick {k} (t = {:.3} s): pi_hat deviates {d:.3e} relative", tk.t));
        }
    }
    let gam_ref = r["gamma"].as_array().unwrap();
    let ginv_ref = r["gamma_inv"].as_array().unwrap();
    let cond = vec_of(&r["gamma_inv_condition"]);
    assert_eq!(gam_ref.len(), gammas.len());
    for (i, snap) in gammas.iter().enumerate() {
        let (k, g, gi) = (&snap.tick, snap.gamma.concat(), snap.gamma_inv.concat());
        let d = max_diff(&mat_of(&gam_ref[i]).concat(), &g) / amax(&g);
        w_gam.see(d, *k);
        if !(d <= TOL) {
            bad.push(format!("tick {k}: Gamma deviates {d:.3e} relative (cond Gamma^-1 = {:.2e})", cond[i]));
        }
        let d = max_diff(&mat_of(&ginv_ref[i]).concat(), &gi) / amax(&gi);
        w_ginv.see(d, *k);
        if !(d <= TOL) {
            bad.push(format!("tick {k}: Gamma^-1 deviates {d:.3e} relative"));
        }
    }
    if !(dev_pi0 <= TOL) {
        bad.push(format!("initial pi_hat deviates {dev_pi0:.3e} relative"));
    }
    if !(dev_g0 <= TOL) {
        bad.push(format!("Gamma(t0) deviates {dev_g0:.3e} relative"));
    }
    let outside = vec_of(&r["adopted_outside_set"]);
    if !outside.is_empty() {
        bad.push(format!("the law's projected estimate is not strictly consistent at ticks {outside:?}"));
    }
    // The projection's guarantee towards the plant's parameters q (a point of the set):
    // ||x - q||^2 <= ||p - q||^2 - 1/2 ||p - x||^2 in Gamma^-1, slack relative to ||p - q||^2.
    let guarantee = r["guarantee_slack"].as_f64();
    if let Some(g) = guarantee {
        if !(g >= -1e-12) {
            bad.push(format!("the projection's guarantee fails by {g:.3e} (relative)"));
        }
    }
    // The reference's own checks of its model: the limits against Pinocchio's, the last
    // body (the hand merged by Pinocchio) against the law's prior of it, the plant's
    // parameters (URDF plus payload) against the plant's, the task point against x.
    let checks = r["checks"].as_object().expect("checks");
    for (name, v) in checks {
        let v = v.as_f64().unwrap();
        if !(v <= TOL) {
            bad.push(format!("reference check {name}: deviation {v:.3e}"));
        }
    }
    let cond_max = cond.iter().copied().fold(0.0, f64::max);
    let report = format!(
        "{} ticks ({DURATION_S} s of {}), law run {rust_s:.2} s, reference {python_s:.2} s ({:.2} s inside the script)\n\
         initial pi_hat {dev_pi0:.2e}, Gamma(t0) {dev_g0:.2e}\n\
         tau      max relative deviation {:.3e} (tick {})\n\
         pi_hat   max relative deviation {:.3e} (tick {}), {} ticks compared, {adopted} with the projection active adopted\n\
         Gamma    max relative deviation {:.3e} (tick {}), {} snapshots\n\
         Gamma^-1 max relative deviation {:.3e} (tick {}); cond(Gamma^-1) largest {cond_max:.2e}, last {:.2e}\n\
         projection: verdict differs at {verdicts} ticks; guarantee towards the plant's parameters with relative slack >= {:?}\n\
         reference checks (largest absolute deviations): {}\n",
        total,
        s.scenario.name,
        r["seconds"].as_f64().unwrap_or(f64::NAN),
        w_tau.rel,
        w_tau.tick,
        w_pi.rel,
        w_pi.tick,
        total - adopted,
        w_gam.rel,
        w_gam.tick,
        gammas.len(),
        w_ginv.rel,
        w_ginv.tick,
        cond.last().copied().unwrap_or(f64::NAN),
        guarantee,
        r["checks"],
    );
    eprint!("{report}");
    assert!(bad.is_empty(), "the law and the reference disagree (bound {TOL:e}):\n  {}\n{report}", bad[..bad.len().min(20)].join("\n  "));
}
