//! rtarm_model's URDF chain against an independent implementation: Pinocchio
//! (PyPI `pin`) on four arms of PyPI `example-robot-data` (the side branches, such
//! as fingers, dropped on both sides):
//!
//! * Franka Panda, `panda_link0` -> `panda_hand` (7 revolute; link8 and the hand
//!   merged through fixed joints; `<dynamics damping>` 0.003);
//! * UR5, `base_link` -> `tool0` (6 revolute; tool0 a rotated fixed frame);
//! * Kinova Jaco j2s6s200, `base` -> `j2s6s200_end_effector` (6 joints, three of them
//!   `continuous`, which Pinocchio holds as (cos, sin); a fixed mounting joint before
//!   the first moving joint);
//! * UFactory xArm7, `link_base` -> `link7` (7 revolute, damping 10 .. 2).
//!
//! At 200 random states per arm (q in [-2, 2], qd in [-3, 3], qdd in [-5, 5]):
//! forward kinematics (every joint frame, the tip frame, the task point), the
//! position Jacobian of a task point, `J_dot qd` and `J_dot` (getFrameJacobianTimeVariation,
//! LOCAL_WORLD_ALIGNED), RNEA, M, g, the Coriolis vector and matrix, Mdot = C + C^T, the
//! torque regressor (Y pi = tau + D qd, and Y against computeJointTorqueRegressor),
//! the momentum regressor Y_p (against computeJointTorqueRegressor at zero velocity and
//! gravity, and Y_p pi = M qd), Y_h (Y_h pi = -C^T qd + g + D qd, and column by column),
//! the Mdot v regressor column by column, and M, N, tau at a random parameter vector.
//! D is Pinocchio's own reading of `<dynamics damping>` (its algorithms do not use it).
//! Relative deviation of each quantity: `max|ours - pinocchio| / max|pinocchio|` over its
//! entries, the largest over the states; must stay below 1e-10.
//!
//! The venv comes from `rtarm_system_tests::python` (tests/python/requirements.txt);
//! without Python or network this test fails, it is not skipped.

use nalgebra::Vector3;
use rtarm_model::chain::{Chain, JVec, ParamVec, Regressor, LINK_PARAMS, MAX_JOINTS};
use rtarm_model::urdf::chain_from_urdf_str;
use rtarm_system_tests::python::{python, workspace_root};
use serde_json::Value;
use std::process::Command;

const TOL: f64 = 1e-10;
const STATES: usize = 200;

/// One arm of example-robot-data: the URDF below its `robots` directory, the
/// chain's base and tip links, a task point in the tip's frame, the seed of the states.
struct Arm {
    urdf: &'static str,
    base: &'static str,
    tip: &'static str,
    offset: [f64; 3],
    seed: u64,
}

const PANDA: Arm = Arm {
    urdf: "panda_description/urdf/panda.urdf",
    base: "panda_link0",
    tip: "panda_hand",
    offset: [0.01, -0.02, 0.1034],
    seed: 20261218,
};
const UR5: Arm = Arm {
    urdf: "ur_description/urdf/ur5_robot.urdf",
    base: "base_link",
    tip: "tool0",
    offset: [0.0, 0.03, 0.12],
    seed: 20261219,
};
const KINOVA: Arm = Arm {
    urdf: "kinova_description/robots/kinova.urdf",
    base: "base",
    tip: "j2s6s200_end_effector",
    offset: [-0.02, 0.01, 0.16],
    seed: 20261220,
};
const XARM7: Arm = Arm {
    urdf: "xarm_description/urdf/xarm7.urdf",
    base: "link_base",
    tip: "link7",
    offset: [0.0, 0.0, 0.15],
    seed: 20261221,
};

fn reference(arm: &Arm) -> Value {
    let script = workspace_root().join("tests/python/pinocchio_reference.py");
    let py = python();
    let out = Command::new(&py)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .arg(&script)
        .args([arm.urdf, arm.base, arm.tip])
        .args(arm.offset.map(|x| x.to_string()))
        .args([arm.seed.to_string(), STATES.to_string()])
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

/// `max|a - b| / max|b|` over matching entries (the absolute deviation when b is 0).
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

/// Our n x 10 n body columns against Pinocchio's (computeJointTorqueRegressor's order).
fn regressor_dev(ours: &Regressor, theirs: &[Vec<f64>], n: usize) -> f64 {
    let cells = || (0..n).flat_map(|i| (0..n * LINK_PARAMS).map(move |k| (i, k)));
    rel_dev(
        cells().map(|(i, k)| ours[(i, k)]),
        cells().map(|(i, k)| theirs[i][LINK_PARAMS * (k / LINK_PARAMS) + pin_index(k % LINK_PARAMS)]),
    )
}

/// n x n (or 3 x n) entries of ours against Pinocchio's rows.
fn mat_dev<const R: usize>(
    ours: &nalgebra::SMatrix<f64, R, MAX_JOINTS>,
    theirs: &[Vec<f64>],
    rows: usize,
    n: usize,
) -> f64 {
    let cells = || (0..rows).flat_map(|i| (0..n).map(move |j| (i, j)));
    rel_dev(cells().map(|(i, j)| ours[(i, j)]), cells().map(|(i, j)| theirs[i][j]))
}

fn vec_dev(ours: &JVec, theirs: &Value, n: usize) -> f64 {
    rel_dev((0..n).map(|i| ours[i]), vec_of(theirs))
}

/// A parameter vector in our layout from Pinocchio's per-body parameters and
/// viscous coefficients.
fn params_from_pin(bodies: &[Vec<f64>], damping: &[f64]) -> ParamVec {
    let mut p = ParamVec::zeros();
    for (i, b) in bodies.iter().enumerate() {
        for k in 0..LINK_PARAMS {
            p[LINK_PARAMS * i + k] = b[pin_index(k)];
        }
        p[LINK_PARAMS * MAX_JOINTS + i] = damping[i];
    }
    p
}

const LABELS: [&str; 28] = [
    "fk: joint frames",
    "fk: tip frame",
    "fk: task point",
    "jacobian",
    "jdot_qd",
    "jacobian_dot",
    "rnea",
    "crba",
    "gravity",
    "coriolis C qd",
    "C - C_pin: skew, nulls qd",
    "Mdot = C + C^T",
    "regressor Y",
    "Y pi = rnea + D qd",
    "Y_p vs Y(q, 0, qd), no g",
    "Y_p pi = M qd",
    "Y_h columns",
    "Y_h pi = -C^T qd + g + D qd",
    "Y_md(q, qd, a) columns",
    "Y_md pi = (C + C^T) a",
    "rnea - (Y_p(qdd) + Y_h) pi",
    "M(q, pi_r)",
    "N(q, qd, pi_r)",
    "tau(q, qd, qdd, pi_r)",
    "params",
    "damping",
    "friction columns",
    "rows/columns past n are 0",
];

/// Every deviation of one state, in the order of [`LABELS`] (the last four are
/// filled by the caller).
fn state_devs(chain: &Chain, s: &Value, off: &Vector3<f64>, d_pin: &JVec) -> Vec<f64> {
    let n = chain.n();
    let truth = chain.params();
    let (q, qd, qdd) = (jvec(&vec_of(&s["q"])), jvec(&vec_of(&s["v"])), jvec(&vec_of(&s["a"])));
    let fk = chain.forward_kinematics(&q);
    let oimi = s["joint_placements"].as_array().unwrap();
    let fk_dev = rel_dev(
        (0..n).flat_map(|i| fk[i].to_homogeneous().transpose().iter().copied().collect::<Vec<_>>()),
        oimi.iter().flat_map(|m| mat_of(m).into_iter().flatten()),
    );
    let tip = chain.tip_pose(&q).to_homogeneous().transpose();
    let tip_dev = rel_dev(tip.iter().copied(), mat_of(&s["tip_placement"]).into_iter().flatten());
    let point_dev = rel_dev(chain.point_position(&q, off).iter().copied(), vec_of(&s["point"]));

    let y = chain.regressor(&q, &qd, &qdd);
    let yp = chain.momentum_regressor(&q, &qd);
    let yh = chain.h_regressor(&q, &qd);
    let ymd = chain.mass_matrix_dot_regressor(&q, &qd, &qdd);
    let cm = chain.coriolis_matrix(&q, &qd);
    let pc = mat_of(&s["coriolis_matrix"]);
    // A Coriolis matrix is not unique: two with `Mdot - 2C` skew differ by a
    // skew-symmetric D with D qd = 0. Deviation: of (C_ours - C_pin) from its
    // skew part, and of (C_ours - C_pin) qd from 0, relative to max|C_pin|.
    let c_dev = {
        let d = |i: usize, j: usize| cm[(i, j)] - pc[i][j];
        let sym = (0..n).flat_map(|i| (0..n).map(move |j| (i, j))).map(|(i, j)| 0.5 * (d(i, j) + d(j, i)));
        let dq = (0..n).map(|i| (0..n).map(|j| d(i, j) * qd[j]).sum::<f64>());
        let scale = pc.iter().flatten().fold(0.0f64, |a, b| a.max(b.abs()));
        sym.chain(dq).fold(0.0f64, |a, b| a.max(b.abs())) / scale
    };
    // The joint torque of the parameters: tau = d/dt(M qd) + h = Y_p(q, qdd) pi + Y_md(q, qd, qd) pi + Y_h pi.
    let split = (chain.momentum_regressor(&q, &qdd) + chain.mass_matrix_dot_regressor(&q, &qd, &qd) + yh) * truth;
    let tau_pin: Vec<f64> = vec_of(&s["rnea"]).iter().enumerate().map(|(i, t)| t + d_pin[i] * qd[i]).collect();

    let pr = params_from_pin(&mat_of(&s["rand_params"]), &vec_of(&s["rand_damping"]));
    vec![
        fk_dev,
        tip_dev,
        point_dev,
        mat_dev(&chain.point_jacobian(&q, off), &mat_of(&s["jacobian"]), 3, n),
        rel_dev(chain.point_jdot_qd(&q, &qd, off).iter().copied(), vec_of(&s["jdot_v"])),
        mat_dev(&chain.point_jacobian_dot(&q, &qd, off), &mat_of(&s["jdot"]), 3, n),
        vec_dev(&chain.rnea(&q, &qd, &qdd), &s["rnea"], n),
        mat_dev(&chain.mass_matrix(&q), &mat_of(&s["crba"]), n, n),
        vec_dev(&chain.gravity_torque(&q), &s["gravity"], n),
        vec_dev(&chain.coriolis_torque(&q, &qd), &s["coriolis"], n),
        c_dev,
        mat_dev(&chain.mass_matrix_dot_of(&q, &qd, &truth), &mat_of(&s["mdot"]), n, n),
        regressor_dev(&y, &mat_of(&s["regressor"]), n),
        rel_dev((0..n).map(|i| (y * truth)[i]), tau_pin.iter().copied()),
        regressor_dev(&yp, &mat_of(&s["momentum_regressor"]), n),
        vec_dev(&(yp * truth), &s["m_v"], n),
        regressor_dev(&yh, &mat_of(&s["h_regressor"]), n),
        vec_dev(&(yh * truth), &s["h"], n),
        regressor_dev(&ymd, &mat_of(&s["mdot_regressor"]), n),
        {
            let md: Vec<Vec<f64>> = mat_of(&s["mdot"]);
            let md_a = (0..n).map(|i| (0..n).map(|j| md[i][j] * qdd[j]).sum::<f64>());
            rel_dev((0..n).map(|i| (ymd * truth)[i]), md_a)
        },
        rel_dev((0..n).map(|i| split[i]), tau_pin.iter().copied()),
        mat_dev(&chain.mass_matrix_of(&q, &pr), &mat_of(&s["rand_crba"]), n, n),
        vec_dev(&chain.nonlinear_of(&q, &qd, &pr), &s["rand_nonlinear"], n),
        vec_dev(&chain.inverse_dynamics_of(&q, &qd, &qdd, &pr), &s["rand_rnea"], n),
    ]
}

/// Exact structural facts of one state's regressors: the friction column of
/// joint i is qd_i in Y and Y_h and 0 in Y_p and Y_md; nothing past row/column n.
fn structure(chain: &Chain, s: &Value) -> (f64, f64) {
    let n = chain.n();
    let (q, qd, qdd) = (jvec(&vec_of(&s["q"])), jvec(&vec_of(&s["v"])), jvec(&vec_of(&s["a"])));
    let ys = [
        (chain.regressor(&q, &qd, &qdd), qd),
        (chain.h_regressor(&q, &qd), qd),
        (chain.momentum_regressor(&q, &qd), JVec::zeros()),
        (chain.mass_matrix_dot_regressor(&q, &qd, &qdd), JVec::zeros()),
    ];
    let mut friction = 0.0f64;
    let mut outside = 0.0f64;
    for (y, want) in &ys {
        for i in 0..MAX_JOINTS {
            for k in 0..LINK_PARAMS * MAX_JOINTS + MAX_JOINTS {
                let body = k < LINK_PARAMS * MAX_JOINTS;
                let v = y[(i, k)];
                if !body && k - LINK_PARAMS * MAX_JOINTS == i {
                    friction = friction.max((v - if i < n { want[i] } else { 0.0 }).abs());
                } else if i >= n || (body && k >= LINK_PARAMS * n) || !body {
                    outside = outside.max(v.abs());
                }
            }
        }
    }
    (friction, outside)
}

fn check_arm(arm: &Arm) -> String {
    let r = reference(arm);
    let urdf = r["urdf"].as_str().unwrap().to_string();
    let text = std::fs::read_to_string(&urdf).unwrap_or_else(|e| panic!("cannot read {urdf}: {e}"));
    let chain: Chain = chain_from_urdf_str(&text, arm.base, arm.tip).unwrap();
    let n = chain.n();
    assert_eq!(n as u64, r["nv"].as_u64().unwrap());
    let names: Vec<&str> = r["joint_names"].as_array().unwrap().iter().map(|x| x.as_str().unwrap()).collect();
    assert_eq!(names, chain.joints().iter().map(|j| j.name.as_str()).collect::<Vec<_>>());
    let d_pin = jvec(&vec_of(&r["damping"]));

    let ours = chain.params();
    let pin_params = mat_of(&r["params"]);
    let cells = || (0..n).flat_map(|i| (0..LINK_PARAMS).map(move |k| (i, k)));
    let dev_params =
        rel_dev(cells().map(|(i, k)| ours[LINK_PARAMS * i + k]), cells().map(|(i, k)| pin_params[i][pin_index(k)]));
    let dev_damping = (0..n).map(|i| (chain.damping()[i] - d_pin[i]).abs()).fold(0.0, f64::max);

    let off = Vector3::from(arm.offset);
    let states = r["states"].as_array().unwrap();
    assert_eq!(states.len(), STATES);
    let mut worst = [0.0f64; LABELS.len()];
    for s in states {
        let mut devs = state_devs(&chain, s, &off, &d_pin);
        let (friction, outside) = structure(&chain, s);
        devs.extend([dev_params, dev_damping, friction, outside]);
        assert_eq!(devs.len(), LABELS.len());
        for (w, d) in worst.iter_mut().zip(devs) {
            *w = w.max(d);
        }
    }
    let mut report = format!(
        "{} ({} -> {}, n = {n}), max relative deviation from Pinocchio over {} states:\n",
        arm.urdf,
        arm.base,
        arm.tip,
        states.len()
    );
    for (l, w) in LABELS.iter().zip(worst) {
        report += &format!("  {l:<30} {w:.3e}\n");
    }
    eprint!("{report}");
    let bad: Vec<String> =
        LABELS.iter().zip(worst).filter(|(_, w)| !(*w < TOL)).map(|(l, w)| format!("{l}: {w:e}")).collect();
    assert!(bad.is_empty(), "{}: deviations above {TOL:e} (relative):\n  {}\n{report}", arm.urdf, bad.join("\n  "));
    urdf
}

#[test]
fn panda_chain_matches_pinocchio() {
    let urdf = check_arm(&PANDA);
    // The copy in deploy/robots (used by model/tests without a venv) is this file.
    let text = std::fs::read_to_string(&urdf).unwrap();
    let ours_copy = std::fs::read_to_string(workspace_root().join("deploy/robots/panda.urdf")).unwrap();
    assert!(ours_copy == text, "deploy/robots/panda.urdf differs from {urdf}");
}

#[test]
fn ur5_chain_matches_pinocchio() {
    check_arm(&UR5);
}

#[test]
fn kinova_chain_matches_pinocchio() {
    check_arm(&KINOVA);
}

#[test]
fn xarm7_chain_matches_pinocchio() {
    check_arm(&XARM7);
}
