//! rtarm_model's URDF chain against an independent implementation: Pinocchio
//! (PyPI `pin`) on the Franka Panda URDF of PyPI `example-robot-data`, base
//! `panda_link0`, tip `panda_hand` (7 revolute joints; link8 and the hand merged
//! through fixed joints; the fingers, a side branch, dropped on both sides).
//! Compared at random states: RNEA, the mass matrix, gravity, the Coriolis
//! torque and matrix (computeCoriolisMatrix), the position Jacobian of a task
//! point, J_dot qd, the dynamic parameters and the torque regressor. Relative deviation of each quantity:
//! `max|ours - pinocchio| / max|pinocchio|` over its entries, the largest over
//! the states; must stay below 1e-9.
//!
//! The venv comes from `rtarm_system_tests::python` (tests/python/requirements.txt);
//! without Python or network this test fails, it is not skipped.

use nalgebra::Vector3;
use rtarm_model::chain::{Chain, JVec, LINK_PARAMS, MAX_JOINTS};
use rtarm_model::urdf::chain_from_urdf_str;
use rtarm_system_tests::python::{python, workspace_root};
use serde_json::Value;
use std::process::Command;

const BASE: &str = "panda_link0";
const TIP: &str = "panda_hand";
const OFFSET: [f64; 3] = [0.01, -0.02, 0.1034];
const TOL: f64 = 1e-9;

fn reference(seed: u64, count: usize) -> Value {
    let script = workspace_root().join("tests/python/pinocchio_reference.py");
    let py = python();
    let out = Command::new(&py)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .arg(&script)
        .args([BASE, TIP])
        .args(OFFSET.map(|x| x.to_string()))
        .args([seed.to_string(), count.to_string()])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {} {}: {e}", py.display(), script.display()));
    assert!(
        out.status.success(),
        "{} {} failed ({}):\n{}",
        py.display(),
        script.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the reference script prints JSON")
}

fn vec_of(v: &Value) -> Vec<f64> {
    v.as_array().expect("an array").iter().map(|x| x.as_f64().expect("a number")).collect()
}

fn mat_of(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().expect("an array of rows").iter().map(vec_of).collect()
}

fn jvec(x: &[f64]) -> JVec {
    let mut v = JVec::zeros();
    v.rows_mut(0, x.len()).copy_from_slice(x);
    v
}

/// `max|a - b| / max|b|` over matching entries.
fn rel_dev(ours: impl IntoIterator<Item = f64>, theirs: impl IntoIterator<Item = f64>) -> f64 {
    let (mut d, mut s) = (0.0f64, 0.0f64);
    let mut count = 0;
    for (a, b) in ours.into_iter().zip(theirs) {
        assert!(a.is_finite() && b.is_finite());
        d = d.max((a - b).abs());
        s = s.max(b.abs());
        count += 1;
    }
    assert!(count > 0);
    if s == 0.0 {
        d
    } else {
        d / s
    }
}

/// Pinocchio's 10 parameters `[m, mc, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]` at our
/// index k (`[m, mc, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]`): Iyy and Ixz swap.
fn pin_index(k: usize) -> usize {
    match k {
        6 => 7,
        7 => 6,
        k => k,
    }
}

#[test]
fn panda_chain_matches_pinocchio() {
    let r = reference(20261218, 12);
    let urdf = r["urdf"].as_str().unwrap();
    // The copy in deploy/robots (used by model/tests without a venv) is this file.
    let text = std::fs::read_to_string(urdf).unwrap_or_else(|e| panic!("cannot read {urdf}: {e}"));
    let ours_copy = std::fs::read_to_string(workspace_root().join("deploy/robots/panda.urdf")).unwrap();
    assert!(ours_copy == text, "deploy/robots/panda.urdf differs from {urdf}");
    let chain: Chain = chain_from_urdf_str(&text, BASE, TIP).unwrap();
    let n = chain.n();
    assert_eq!(n as u64, r["nv"].as_u64().unwrap());
    let names: Vec<&str> = r["joint_names"].as_array().unwrap().iter().map(|x| x.as_str().unwrap()).collect();
    assert_eq!(names, chain.joints().iter().map(|j| j.name.as_str()).collect::<Vec<_>>());

    // Parameters.
    let ours = chain.params();
    let pin_params: Vec<Vec<f64>> = mat_of(&r["params"]);
    let dev_params = rel_dev(
        (0..n).flat_map(|i| (0..LINK_PARAMS).map(move |k| (i, k))).map(|(i, k)| ours[LINK_PARAMS * i + k]),
        (0..n).flat_map(|i| (0..LINK_PARAMS).map(move |k| (i, k))).map(|(i, k)| pin_params[i][pin_index(k)]),
    );

    let off = Vector3::from(OFFSET);
    let mut worst = [0.0f64; 9];
    let labels = ["rnea", "crba", "gravity", "coriolis", "jacobian", "jdot_qd", "regressor", "Y*pi", "C - C_pin: skew, nulls qd"];
    for s in r["states"].as_array().unwrap() {
        let (q, qd, qdd) = (jvec(&vec_of(&s["q"])), jvec(&vec_of(&s["v"])), jvec(&vec_of(&s["a"])));
        let tau = chain.rnea(&q, &qd, &qdd);
        let m = chain.mass_matrix(&q);
        let g = chain.gravity_torque(&q);
        let c = chain.coriolis_torque(&q, &qd);
        let jac = chain.point_jacobian(&q, &off);
        let jdot = chain.point_jdot_qd(&q, &qd, &off);
        let y = chain.regressor(&q, &qd, &qdd);
        let cm = chain.coriolis_matrix(&q, &qd);
        let (pm, pj, py) = (mat_of(&s["crba"]), mat_of(&s["jacobian"]), mat_of(&s["regressor"]));
        let pc = mat_of(&s["coriolis_matrix"]);
        let devs = [
            rel_dev((0..n).map(|i| tau[i]), vec_of(&s["rnea"])),
            rel_dev((0..n).flat_map(|i| (0..n).map(move |j| (i, j))).map(|(i, j)| m[(i, j)]), pm.iter().flatten().copied()),
            rel_dev((0..n).map(|i| g[i]), vec_of(&s["gravity"])),
            rel_dev((0..n).map(|i| c[i]), vec_of(&s["coriolis"])),
            rel_dev((0..3).flat_map(|i| (0..n).map(move |j| (i, j))).map(|(i, j)| jac[(i, j)]), pj.iter().flatten().copied()),
            rel_dev(jdot.iter().copied(), vec_of(&s["jdot_v"])),
            rel_dev(
                (0..n).flat_map(|i| (0..n * LINK_PARAMS).map(move |k| (i, k))).map(|(i, k)| y[(i, k)]),
                (0..n).flat_map(|i| (0..n * LINK_PARAMS).map(move |k| (i, k))).map(|(i, k)| py[i][LINK_PARAMS * (k / LINK_PARAMS) + pin_index(k % LINK_PARAMS)]),
            ),
            // Our regressor times our parameters (friction columns included) against
            // Pinocchio's rnea plus the URDF's damping.
            rel_dev(
                (0..n).map(|i| (y * chain.params())[i]),
                vec_of(&s["rnea"]).iter().enumerate().map(|(i, t)| t + chain.damping()[i] * qd[i]).collect::<Vec<_>>(),
            ),
            // A Coriolis matrix is not unique: two with `Mdot - 2C` skew differ by a
            // skew-symmetric D with D qd = 0. Deviation: of (C_ours - C_pin) from its
            // skew part, and of (C_ours - C_pin) qd from 0, relative to max|C_pin|.
            {
                let d = |i: usize, j: usize| cm[(i, j)] - pc[i][j];
                let sym = (0..n).flat_map(|i| (0..n).map(move |j| (i, j))).map(|(i, j)| 0.5 * (d(i, j) + d(j, i)));
                let dq = (0..n).map(|i| (0..n).map(|j| d(i, j) * qd[j]).sum::<f64>());
                let scale = pc.iter().flatten().fold(0.0f64, |a, b| a.max(b.abs()));
                sym.chain(dq).fold(0.0f64, |a, b| a.max(b.abs())) / scale
            },
        ];
        for (w, d) in worst.iter_mut().zip(devs) {
            *w = w.max(d);
        }
        // The friction columns hold qd.
        for i in 0..n {
            assert_eq!(y[(i, LINK_PARAMS * MAX_JOINTS + i)], qd[i]);
        }
    }
    eprintln!("max relative deviation from Pinocchio over {} states:", r["states"].as_array().unwrap().len());
    eprintln!("  {:<28} {dev_params:.3e}", "params");
    for (l, w) in labels.iter().zip(worst) {
        eprintln!("  {l:<28} {w:.3e}");
    }
    assert!(dev_params < TOL, "parameters deviate by {dev_params:e}");
    for (l, w) in labels.iter().zip(worst) {
        assert!(w < TOL, "{l} deviates from Pinocchio by {w:e} (relative), more than {TOL:e}");
    }
}
