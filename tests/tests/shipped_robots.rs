//! The robot descriptions shipped in deploy/robots carry their sources' numbers.
//!
//! `deploy/robots/panda.urdf` against the Franka Panda URDF of the PyPI package
//! example-robot-data 6.0.0 in the test venv (found through the package's own
//! install record and checked against its sha256 there, by
//! tests/python/urdf_numbers.py): the same joints and links, and every number —
//! each joint's type, parent, child, `<origin xyz rpy>`, `<axis>`, `<limit lower
//! upper effort velocity>` and `<dynamics damping friction>`, each link's
//! `<inertial>` (origin, mass, the six inertia entries) — equal to 1e-12
//! relative. Both files are read by Python's ElementTree; then the chain rtarm's
//! own reader (urdf-rs, model/src/urdf.rs) builds from the shipped file is
//! checked against the package's numbers too: joint placements, axes, limits,
//! damping, and each body's mass, centre of mass and inertia.
//!
//! The venv comes from `rtarm_system_tests::python` (tests/python/requirements.txt);
//! without Python, network or the package this test fails naming what is missing.

use nalgebra::{Matrix3, Rotation3, Vector3};
use rtarm_model::chain::Chain;
use rtarm_model::urdf::chain_from_urdf_str;
use rtarm_system_tests::python::{python, workspace_root};
use serde_json::Value;
use std::process::Command;

const TOL: f64 = 1e-12;
const DIST: &str = "example-robot-data";
const VERSION: &str = "6.0.0";
const PANDA_IN_PACKAGE: &str = "robots/panda_description/urdf/panda.urdf";

fn numbers(ours: &str) -> Value {
    let script = workspace_root().join("tests/python/urdf_numbers.py");
    let urdf = workspace_root().join(ours);
    let py = python();
    let out = Command::new(&py)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .arg(&script)
        .arg(&urdf)
        .args([DIST, VERSION, PANDA_IN_PACKAGE])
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
    serde_json::from_slice(&out.stdout).expect("the script prints JSON")
}

/// `|a - b| <= 1e-12 |b|` (so a zero must be matched by a zero).
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= TOL * b.abs()
}

/// Walks two JSON trees side by side; every difference (a key on one side only,
/// a string, a null, an array length, a number beyond TOL) is recorded with its
/// path. Returns how many numbers were compared.
fn compare(at: &str, ours: &Value, theirs: &Value, diffs: &mut Vec<String>) -> usize {
    match (ours, theirs) {
        (Value::Object(a), Value::Object(b)) => {
            let mut n = 0;
            for k in a.keys().filter(|k| !b.contains_key(*k)) {
                diffs.push(format!("{at}.{k}: only in the shipped file"));
            }
            for (k, vb) in b {
                match a.get(k) {
                    Some(va) => n += compare(&format!("{at}.{k}"), va, vb, diffs),
                    None => diffs.push(format!("{at}.{k}: missing from the shipped file")),
                }
            }
            n
        }
        (Value::Array(a), Value::Array(b)) if a.len() == b.len() => {
            a.iter().zip(b).enumerate().map(|(i, (va, vb))| compare(&format!("{at}[{i}]"), va, vb, diffs)).sum()
        }
        (Value::Number(a), Value::Number(b)) => {
            let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
            if !close(a, b) {
                diffs.push(format!("{at}: {a} in the shipped file, {b} in the package"));
            }
            1
        }
        (a, b) => {
            if a != b {
                diffs.push(format!("{at}: {a} in the shipped file, {b} in the package"));
            }
            0
        }
    }
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("a number")
}

fn v3(v: &Value) -> Vector3<f64> {
    let a = v.as_array().expect("3 numbers");
    Vector3::new(f(&a[0]), f(&a[1]), f(&a[2]))
}

fn assert_v3(what: &str, ours: &Vector3<f64>, theirs: &Vector3<f64>) {
    assert!((0..3).all(|i| close(ours[i], theirs[i])), "{what}: rtarm reads {ours:?}, the package says {theirs:?}");
}

/// The chain rtarm builds from the shipped file against the package's numbers:
/// path panda_link0 -> panda_link7 (no fixed joint, so every body is one link),
/// then -> panda_link8 for the flange offset.
fn check_reader(text: &str, package: &Value) {
    let chain: Chain = chain_from_urdf_str(text, "panda_link0", "panda_link7").expect("rtarm reads the shipped Panda");
    assert_eq!(chain.n(), 7);
    for j in chain.joints() {
        let pj = &package["joints"][&j.name];
        assert_eq!(pj["type"], "revolute", "{}", j.name);
        assert_eq!(pj["child"], j.link.as_str());
        assert_v3(&format!("{} origin xyz", j.name), &j.x_tree.translation.vector, &v3(&pj["origin_xyz"]));
        let rpy = v3(&pj["origin_rpy"]);
        let r = Rotation3::from_euler_angles(rpy.x, rpy.y, rpy.z);
        let dr = (j.x_tree.rotation.to_rotation_matrix().matrix() - r.matrix()).amax();
        assert!(dr <= TOL, "{} origin rpy: rotation differs by {dr:e}", j.name);
        let axis = v3(&pj["axis"]);
        assert_v3(&format!("{} axis", j.name), &j.axis, &(axis / axis.norm()));
        let lim: Vec<f64> = pj["limit"].as_array().unwrap().iter().map(|x| f(&x[0])).collect();
        for (what, ours, theirs) in [("lower", j.lower, lim[0]), ("upper", j.upper, lim[1]), ("effort", j.effort, lim[2]), ("velocity", j.velocity, lim[3])] {
            assert!(close(ours, theirs), "{} limit {what}: rtarm reads {ours}, the package says {theirs}", j.name);
        }
        let damping = f(&pj["dynamics"][0][0]);
        assert!(close(j.damping, damping), "{} damping: rtarm reads {}, the package says {damping}", j.name, j.damping);
        let pl = &package["links"][&j.link];
        assert_eq!(v3(&pl["origin_rpy"]), Vector3::zeros(), "{}: the check below assumes an unrotated inertial frame", j.link);
        assert!(close(j.inertia.mass, f(&pl["mass"][0])), "{} mass", j.link);
        assert_v3(&format!("{} centre of mass", j.link), &j.inertia.com, &v3(&pl["origin_xyz"]));
        let i: Vec<f64> = pl["inertia"].as_array().unwrap().iter().map(|x| f(&x[0])).collect();
        let theirs = Matrix3::new(i[0], i[1], i[2], i[1], i[3], i[4], i[2], i[4], i[5]);
        let di = (j.inertia.inertia_com - theirs).amax();
        assert!(di <= TOL * theirs.amax(), "{} inertia: rtarm reads {}, the package says {theirs}", j.link, j.inertia.inertia_com);
    }
    let flange = chain_from_urdf_str(text, "panda_link0", "panda_link8").expect("to the flange");
    assert_v3("panda_joint8 origin", &flange.tip_offset().translation.vector, &v3(&package["joints"]["panda_joint8"]["origin_xyz"]));
}

#[test]
fn shipped_panda_urdf_has_the_numbers_of_example_robot_data() {
    let r = numbers("deploy/robots/panda.urdf");
    let (ours, theirs) = (&r["ours"], &r["package"]);
    println!("package file: {}", r["package_urdf"]);
    // Not vacuous: the Panda with hand and fingers, 12 joints and 13 links.
    assert_eq!(theirs["joints"].as_object().unwrap().len(), 12);
    assert_eq!(theirs["links"].as_object().unwrap().len(), 13);
    let mut diffs = Vec::new();
    let count = compare("panda", ours, theirs, &mut diffs);
    assert!(diffs.is_empty(), "deploy/robots/panda.urdf differs from {}:\n{}", r["package_urdf"], diffs.join("\n"));
    println!("{count} numbers equal to {TOL:e}");
    assert!(count > 200, "only {count} numbers compared");
    let text = std::fs::read_to_string(workspace_root().join("deploy/robots/panda.urdf")).unwrap();
    check_reader(&text, theirs);
}

/// The comparison sees a change: a shipped file with one inertia entry altered
/// in the 11th digit, an extra joint and a different limit is reported.
#[test]
fn the_comparison_reports_a_changed_number() {
    let r = numbers("deploy/robots/panda.urdf");
    let mut ours = r["ours"].clone();
    let ixx = &mut ours["links"]["panda_link3"]["inertia"][0][0];
    *ixx = Value::from(ixx.as_f64().unwrap() * (1.0 + 1e-11));
    ours["joints"]["panda_joint4"]["limit"][1][0] = Value::from(-0.0699);
    ours["joints"]["extra"] = Value::Null;
    let mut diffs = Vec::new();
    compare("panda", &ours, &r["package"], &mut diffs);
    assert_eq!(diffs.len(), 3, "{diffs:?}");
    assert!(diffs[0].starts_with("panda.joints.extra: only in the shipped file"), "{diffs:?}");
    assert!(diffs.iter().any(|d| d.starts_with("panda.joints.panda_joint4.limit[1][0]: -0.0699")), "{diffs:?}");
    assert!(diffs.iter().any(|d| d.starts_with("panda.links.panda_link3.inertia[0][0]")), "{diffs:?}");
}
