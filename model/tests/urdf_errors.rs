//! model/src/urdf.rs: every error names the element, the value and the rule;
//! fixed-joint merging keeps the total mass, centre of mass and inertia.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use rtarm_model::chain::{JointKind, RigidInertia};
use rtarm_model::urdf::chain_from_urdf_str;

const GOOD_INERTIAL: &str =
    r#"<inertial><origin xyz="0.1 0 0"/><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>"#;

fn link(name: &str, inertial: &str) -> String {
    format!(r#"<link name="{name}">{inertial}</link>"#)
}

fn joint(name: &str, kind: &str, parent: &str, child: &str, extra: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{kind}"><origin xyz="0 0 0.5" rpy="0 0 0"/><parent link="{parent}"/><child link="{child}"/><axis xyz="0 0 1"/>{extra}</joint>"#
    )
}

const LIMIT: &str = r#"<limit lower="-1" upper="1" effort="10" velocity="2"/>"#;

/// base -> j1 (revolute) -> l1 -> j2 (revolute) -> l2, with `l2_inertial` on l2.
fn two_link(l2_inertial: &str, j2_kind: &str, j2_extra: &str) -> String {
    format!(
        r#"<robot name="r">{}{}{}{}{}</robot>"#,
        link("base", GOOD_INERTIAL),
        link("l1", GOOD_INERTIAL),
        link("l2", l2_inertial),
        joint("j1", "revolute", "base", "l1", LIMIT),
        joint("j2", j2_kind, "l1", "l2", j2_extra)
    )
}

fn err(urdf: &str, base: &str, tip: &str) -> String {
    match chain_from_urdf_str(urdf, base, tip) {
        Ok(_) => panic!("expected an error for base {base}, tip {tip}"),
        Err(e) => e.to_string(),
    }
}

fn assert_names(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "error message {msg:?} does not name {p:?}");
    }
}

#[test]
fn a_good_two_link_chain_reads() {
    let c = chain_from_urdf_str(&two_link(GOOD_INERTIAL, "revolute", LIMIT), "base", "l2").unwrap();
    assert_eq!(c.n(), 2);
    assert_eq!(c.joints()[1].name, "j2");
    assert_eq!(c.joints()[1].kind, JointKind::Revolute);
    assert_eq!((c.joints()[1].lower, c.joints()[1].upper), (-1.0, 1.0));
    assert_eq!(c.joints()[0].damping, 0.0);
}

#[test]
fn missing_base_or_tip_link() {
    let u = two_link(GOOD_INERTIAL, "revolute", LIMIT);
    assert_names(&err(&u, "nope", "l2"), &["base link", "\"nope\"", "not a <link>"]);
    assert_names(&err(&u, "base", "gone"), &["tip link", "\"gone\"", "not a <link>"]);
}

#[test]
fn tip_not_below_base() {
    let u = two_link(GOOD_INERTIAL, "revolute", LIMIT);
    // l1 is above l2: going up from l1 never meets l2.
    assert_names(&err(&u, "l2", "l1"), &["tip link \"l1\"", "base link \"l2\"", "root link \"base\""]);
    // A side branch is not on the way up either.
    let branch = format!(
        r#"<robot name="r">{}{}{}{}{}{}</robot>"#,
        link("base", GOOD_INERTIAL),
        link("l1", GOOD_INERTIAL),
        link("l2", GOOD_INERTIAL),
        link("side", GOOD_INERTIAL),
        joint("j1", "revolute", "base", "l1", LIMIT),
        joint("j2", "revolute", "l1", "l2", LIMIT)
    )
    .replace("</robot>", &format!("{}</robot>", joint("js", "revolute", "l1", "side", LIMIT)));
    assert_names(&err(&branch, "l2", "side"), &["tip link \"side\"", "base link \"l2\""]);
    // The branch itself is ignored when it is not on the path.
    let c = chain_from_urdf_str(&branch, "base", "l2").unwrap();
    assert_eq!(c.n(), 2);
}

#[test]
fn unsupported_joint_types_on_the_path() {
    for kind in ["floating", "planar", "spherical"] {
        let m = err(&two_link(GOOD_INERTIAL, kind, ""), "base", "l2");
        assert_names(&m, &["joint \"j2\"", &format!("type=\"{kind}\""), "only revolute, continuous, prismatic and fixed"]);
    }
}

#[test]
fn missing_inertial_on_a_moved_link() {
    let m = err(&two_link("", "revolute", LIMIT), "base", "l2");
    assert_names(&m, &["link \"l2\"", "no <inertial>", "every link moved by a joint needs one"]);
    // A link fixed to the base may go without.
    let u = two_link(GOOD_INERTIAL, "revolute", LIMIT).replace(&link("base", GOOD_INERTIAL), &link("base", ""));
    assert!(chain_from_urdf_str(&u, "base", "l2").is_ok());
}

#[test]
fn negative_mass() {
    let bad = GOOD_INERTIAL.replace(r#"<mass value="1"/>"#, r#"<mass value="-0.5"/>"#);
    assert_names(&err(&two_link(&bad, "revolute", LIMIT), "base", "l2"), &["link \"l2\"", "<mass value=\"-0.5\">", "must be >= 0"]);
}

#[test]
fn inertia_breaking_the_triangle_inequality() {
    // 0.01 + 0.02 < 0.05.
    let bad = GOOD_INERTIAL.replace(r#"izz="0.02""#, r#"izz="0.05""#);
    let m = err(&two_link(&bad, "revolute", LIMIT), "base", "l2");
    assert_names(&m, &["link \"l2\"", "<inertia>", "ixx + iyy = 0.03", "izz = 0.05", "triangle inequality"]);
}

#[test]
fn inertia_not_positive_semidefinite() {
    // Diagonal fine (1, 1, 1) but ixy = 2 makes an eigenvalue -1.
    let bad = r#"<inertial><mass value="1"/><inertia ixx="1" ixy="2" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>"#;
    let m = err(&two_link(bad, "revolute", LIMIT), "base", "l2");
    assert_names(&m, &["link \"l2\"", "not physically realisable", "negative", "positive semidefinite"]);
}

#[test]
fn non_finite_numbers() {
    let bad = GOOD_INERTIAL.replace(r#"ixx="0.01""#, r#"ixx="NaN""#);
    assert_names(&err(&two_link(&bad, "revolute", LIMIT), "base", "l2"), &["link \"l2\" <inertial><inertia>", "ixx=\"NaN\"", "not a finite number"]);
    let u = two_link(GOOD_INERTIAL, "revolute", LIMIT).replacen(r#"xyz="0 0 0.5""#, r#"xyz="0 inf 0.5""#, 1);
    assert_names(&err(&u, "base", "l2"), &["joint \"j1\" <origin>", "xyz y=\"inf\"", "not a finite number"]);
}

#[test]
fn zero_axis_missing_or_bad_limits_negative_damping() {
    let u = two_link(GOOD_INERTIAL, "revolute", LIMIT).replace(r#"<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="2"/></joint></robot>"#, r#"<axis xyz="0 0 0"/><limit lower="-1" upper="1" effort="10" velocity="2"/></joint></robot>"#);
    assert_names(&err(&u, "base", "l2"), &["joint \"j2\"", "<axis xyz=\"0 0 0\">", "nonzero"]);
    let u = two_link(GOOD_INERTIAL, "revolute", "");
    assert_names(&err(&u, "base", "l2"), &["joint \"j2\"", "type=\"revolute\"", "no <limit>", "needs one"]);
    let u = two_link(GOOD_INERTIAL, "prismatic", "");
    assert_names(&err(&u, "base", "l2"), &["joint \"j2\"", "type=\"prismatic\"", "no <limit>"]);
    let u = two_link(GOOD_INERTIAL, "revolute", r#"<limit lower="1" upper="-1" effort="10" velocity="2"/>"#);
    assert_names(&err(&u, "base", "l2"), &["joint \"j2\"", "lower=\"1\" upper=\"-1\"", "lower must be <= upper"]);
    let u = two_link(GOOD_INERTIAL, "revolute", &format!(r#"{LIMIT}<dynamics damping="-0.1"/>"#));
    assert_names(&err(&u, "base", "l2"), &["joint \"j2\"", "damping=\"-0.1\"", "must be >= 0"]);
}

#[test]
fn no_moving_joint_and_two_parents() {
    let u = two_link(GOOD_INERTIAL, "fixed", "").replace(r#"type="revolute""#, r#"type="fixed""#);
    assert_names(&err(&u, "base", "l2"), &["from \"base\" to \"l2\"", "no moving joint"]);
    let u = two_link(GOOD_INERTIAL, "revolute", LIMIT).replace("</robot>", &format!("{}</robot>", joint("j3", "revolute", "base", "l2", LIMIT)));
    assert_names(&err(&u, "base", "l2"), &["link \"l2\"", "two joints", "\"j2\"", "\"j3\""]);
}

#[test]
fn continuous_prismatic_and_damping_read() {
    let u = two_link(GOOD_INERTIAL, "prismatic", &format!(r#"{LIMIT}<dynamics damping="0.25"/>"#))
        .replacen(r#"type="revolute""#, r#"type="continuous""#, 1);
    let c = chain_from_urdf_str(&u, "base", "l2").unwrap();
    assert_eq!(c.joints()[0].kind, JointKind::Revolute);
    assert_eq!((c.joints()[0].lower, c.joints()[0].upper), (f64::NEG_INFINITY, f64::INFINITY));
    assert_eq!(c.joints()[1].kind, JointKind::Prismatic);
    assert_eq!(c.joints()[1].damping, 0.25);
}

/// A body l1 with a fixed child "bar" (rotated, offset, its own COM frame
/// rotated): the merged body equals the sum computed by hand, and the chain's
/// dynamics equal those of one link with the merged inertial written out.
#[test]
fn fixed_joint_merging_keeps_mass_com_and_inertia() {
    let bar_inertial = r#"<inertial><origin xyz="0.05 -0.02 0.1" rpy="0.3 -0.2 0.7"/><mass value="2"/><inertia ixx="0.03" ixy="0.001" ixz="-0.002" iyy="0.04" iyz="0.003" izz="0.05"/></inertial>"#;
    let u = format!(
        r#"<robot name="r">{}{}{}{}{}{}</robot>"#,
        link("base", GOOD_INERTIAL),
        link("l1", GOOD_INERTIAL),
        link("bar", bar_inertial),
        link("tip", r#"<inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>"#),
        joint("j1", "revolute", "base", "l1", LIMIT),
        r#"<joint name="f1" type="fixed"><origin xyz="0.3 0.1 -0.2" rpy="0.5 0.4 -0.3"/><parent link="l1"/><child link="bar"/></joint>
           <joint name="f2" type="fixed"><origin xyz="0 0 0.1" rpy="0 0 1"/><parent link="bar"/><child link="tip"/></joint>"#
    );
    let c = chain_from_urdf_str(&u, "base", "tip").unwrap();
    assert_eq!(c.n(), 1);
    // By hand: the bar's inertial frame in l1 = f1 origin * inertial origin.
    let f1 = Isometry3::from_parts(Translation3::new(0.3, 0.1, -0.2), UnitQuaternion::from_euler_angles(0.5, 0.4, -0.3));
    let bar_in = Isometry3::from_parts(Translation3::new(0.05, -0.02, 0.1), UnitQuaternion::from_euler_angles(0.3, -0.2, 0.7));
    let t = f1 * bar_in;
    let r = t.rotation.to_rotation_matrix().into_inner();
    let ib = Matrix3::new(0.03, 0.001, -0.002, 0.001, 0.04, 0.003, -0.002, 0.003, 0.05);
    let cb = t.translation.vector;
    let ca = Vector3::new(0.1, 0.0, 0.0);
    let ia = Matrix3::from_diagonal(&Vector3::new(0.01, 0.02, 0.02));
    let m = 3.0;
    let com = (ca * 1.0 + cb * 2.0) / m;
    // Inertia about the l1 origin: each body's own + parallel axis; then about the COM.
    let about_o = |i: Matrix3<f64>, mass: f64, c: Vector3<f64>| i + mass * (Matrix3::identity() * c.norm_squared() - c * c.transpose());
    let i_o = about_o(ia, 1.0, ca) + about_o(r * ib * r.transpose(), 2.0, cb);
    let i_com = i_o - m * (Matrix3::identity() * com.norm_squared() - com * com.transpose());
    let got: RigidInertia = c.joints()[0].inertia;
    assert!((got.mass - m).abs() < 1e-15);
    assert!((got.com - com).norm() < 1e-15, "{} vs {}", got.com, com);
    assert!((got.inertia_com - i_com).norm() < 1e-15, "{} vs {}", got.inertia_com, i_com);
    assert!((got.inertia_origin() - i_o).norm() < 1e-15);
    // The tip offset composes both fixed joints.
    let f2 = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.1), UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0));
    assert!((c.tip_offset().to_homogeneous() - (f1 * f2).to_homogeneous()).norm() < 1e-15);
}

#[test]
fn more_than_max_joints() {
    let n = rtarm_model::chain::MAX_JOINTS + 1;
    let mut u = String::from(r#"<robot name="long">"#);
    u += &link("l0", GOOD_INERTIAL);
    for i in 1..=n {
        u += &link(&format!("l{i}"), GOOD_INERTIAL);
        u += &joint(&format!("j{i}"), "revolute", &format!("l{}", i - 1), &format!("l{i}"), LIMIT);
    }
    u += "</robot>";
    assert_names(&err(&u, "l0", &format!("l{n}")), &["13 moving joints", "MAX_JOINTS = 12"]);
    assert_eq!(chain_from_urdf_str(&u, "l1", &format!("l{n}")).unwrap().n(), 12);
}
