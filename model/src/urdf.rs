//! Reading a serial [`Chain`] from a URDF robot description (issue 14).
//!
//! [`chain_from_urdf_str`] parses the document (the caller reads the file: this
//! crate does no I/O) with
//! `urdf-rs`, walk from the tip link up through the parent joints to the base
//! link, and build one body per moving joint:
//!
//! * `revolute` and `continuous` joints become [`JointKind::Revolute`]
//!   (continuous: no position limits), `prismatic` becomes
//!   [`JointKind::Prismatic`]; `floating`, `planar` and `spherical` on the path
//!   are an error.
//! * A `fixed` joint merges its child link into the body above it: the pose is
//!   composed into the next joint's placement (or the tip offset) and the mass,
//!   centre of mass and inertia are combined in that body's frame with the
//!   parallel-axis theorem. Links fixed to the base (before the first moving
//!   joint) belong to the immobile base: their inertia plays no part.
//! * Only the path from base to tip matters. Other branches (e.g. the fingers of
//!   a gripper beside the chosen tip) are ignored, with their mass: a branch
//!   carried rigidly by the chain is not added to it. Choose the tip so that the
//!   path holds every body that moves with the arm, or add the payload later.
//!
//! Errors ([`UrdfError`]) name the element, the value and the rule broken.
//! Every link the joints move must have an `<inertial>` element (a massless link
//! says so with `<mass value="0"/>` and a zero `<inertia>`); its mass must be
//! finite and `>= 0` and its inertia about the centre of mass symmetric positive
//! semidefinite with the triangle inequalities `Ixx + Iyy >= Izz` (and the
//! cyclic ones) on its diagonal and on its principal moments, to a relative
//! tolerance of 1e-9 of the trace. Every number read is finite.

use crate::chain::{Chain, ChainJoint, JointKind, RigidInertia, MAX_JOINTS};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use std::collections::{HashMap, HashSet};

/// Why a URDF could not give a chain.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UrdfError {
    #[error("the URDF does not parse: {0}")]
    Parse(String),
    #[error("{role} link \"{name}\" is not a <link> of the robot")]
    MissingLink { role: &'static str, name: String },
    #[error("link \"{link}\" is the child of two joints, \"{first}\" and \"{second}\": a URDF is a tree")]
    TwoParents { link: String, first: String, second: String },
    #[error("tip link \"{tip}\" is not below base link \"{base}\": going up from the tip ends at the root link \"{root}\"")]
    NotReachable { base: String, tip: String, root: String },
    #[error("joint \"{joint}\" has type=\"{kind}\": only revolute, continuous, prismatic and fixed joints are supported on the chain")]
    UnsupportedJoint { joint: String, kind: String },
    #[error("the path from \"{base}\" to \"{tip}\" has no moving joint")]
    NoMovingJoint { base: String, tip: String },
    #[error("the path from \"{base}\" to \"{tip}\" has {count} moving joints, more than MAX_JOINTS = {max}")]
    TooManyJoints { base: String, tip: String, count: usize, max: usize },
    #[error("link \"{link}\" has no <inertial>: every link moved by a joint needs one (a massless link says <mass value=\"0\"/> with a zero <inertia>)")]
    MissingInertial { link: String },
    #[error("link \"{link}\": <inertial><mass value=\"{value}\"> is negative: a rigid body's mass must be >= 0")]
    NegativeMass { link: String, value: f64 },
    #[error("link \"{link}\": <inertial><inertia> is not physically realisable: {detail}")]
    InertiaNotRealisable { link: String, detail: String },
    #[error("{element} {attribute}=\"{value}\" is not a finite number")]
    NonFinite { element: String, attribute: &'static str, value: f64 },
    #[error("joint \"{joint}\": <axis xyz=\"{x} {y} {z}\"> has zero length: a joint axis must be a nonzero vector")]
    ZeroAxis { joint: String, x: f64, y: f64, z: f64 },
    #[error("joint \"{joint}\" of type=\"{kind}\" has no <limit>: a revolute or prismatic joint needs one (use type=\"continuous\" for an unlimited rotation)")]
    MissingLimit { joint: String, kind: &'static str },
    #[error("joint \"{joint}\": <limit lower=\"{lower}\" upper=\"{upper}\">: lower must be <= upper")]
    BadLimits { joint: String, lower: f64, upper: f64 },
    #[error("joint \"{joint}\": <dynamics damping=\"{value}\"> is negative: viscous damping must be >= 0")]
    NegativeDamping { joint: String, value: f64 },
}

/// Parses a URDF document and extracts the chain from `base` to `tip`.
pub fn chain_from_urdf_str(text: &str, base: &str, tip: &str) -> Result<Chain, UrdfError> {
    let robot = urdf_rs::read_from_string(text).map_err(|e| UrdfError::Parse(e.to_string()))?;
    // urdf-rs fills a missing <inertial> or <limit> with zeros; whether the
    // element is there is read from the XML itself.
    let present = present(text)?;
    let with_inertial = &present.inertial;
    let links: HashMap<&str, &urdf_rs::Link> = robot.links.iter().map(|l| (l.name.as_str(), l)).collect();
    for (role, name) in [("base", base), ("tip", tip)] {
        if !links.contains_key(name) {
            return Err(UrdfError::MissingLink { role, name: name.to_string() });
        }
    }
    let mut parent_joint: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
    for j in &robot.joints {
        if let Some(first) = parent_joint.insert(j.child.link.as_str(), j) {
            return Err(UrdfError::TwoParents { link: j.child.link.clone(), first: first.name.clone(), second: j.name.clone() });
        }
    }
    // Up from the tip to the base.
    let mut path: Vec<&urdf_rs::Joint> = Vec::new();
    let mut at = tip;
    while at != base {
        match parent_joint.get(at) {
            Some(j) => {
                path.push(j);
                at = j.parent.link.as_str();
                if path.len() > robot.joints.len() {
                    // A cycle (a link its own ancestor): no tree.
                    return Err(UrdfError::NotReachable { base: base.into(), tip: tip.into(), root: at.into() });
                }
            }
            None => return Err(UrdfError::NotReachable { base: base.into(), tip: tip.into(), root: at.into() }),
        }
    }
    path.reverse();

    let moving = path.iter().filter(|j| !matches!(j.joint_type, urdf_rs::JointType::Fixed)).count();
    for j in &path {
        let kind = match j.joint_type {
            urdf_rs::JointType::Floating => "floating",
            urdf_rs::JointType::Planar => "planar",
            urdf_rs::JointType::Spherical => "spherical",
            _ => continue,
        };
        return Err(UrdfError::UnsupportedJoint { joint: j.name.clone(), kind: kind.into() });
    }
    if moving == 0 {
        return Err(UrdfError::NoMovingJoint { base: base.into(), tip: tip.into() });
    }
    if moving > MAX_JOINTS {
        return Err(UrdfError::TooManyJoints { base: base.into(), tip: tip.into(), count: moving, max: MAX_JOINTS });
    }

    let mut joints: Vec<ChainJoint> = Vec::new();
    // Pose of the current link's frame in the current body's frame.
    let mut pending = Isometry3::identity();
    for j in &path {
        let origin = pose(&format!("joint \"{}\" <origin>", j.name), &j.origin)?;
        let child = links[j.child.link.as_str()];
        match j.joint_type {
            urdf_rs::JointType::Fixed => {
                pending *= origin;
                // Links fixed to the base are part of the immobile base.
                if let Some(body) = joints.last_mut() {
                    let inertia = link_inertia(child, with_inertial)?;
                    body.inertia = body.inertia.combined(&inertia.transformed(&pending));
                } else if with_inertial.contains(child.name.as_str()) {
                    link_inertia(child, with_inertial)?;
                }
            }
            _ => {
                let kind = if matches!(j.joint_type, urdf_rs::JointType::Prismatic) { JointKind::Prismatic } else { JointKind::Revolute };
                let a = j.axis.xyz.0;
                for (v, name) in a.iter().zip(["axis x", "axis y", "axis z"]) {
                    finite(&format!("joint \"{}\" <axis>", j.name), name, *v)?;
                }
                let axis = Vector3::new(a[0], a[1], a[2]);
                if !(axis.norm() > 0.0) {
                    return Err(UrdfError::ZeroAxis { joint: j.name.clone(), x: a[0], y: a[1], z: a[2] });
                }
                let continuous = matches!(j.joint_type, urdf_rs::JointType::Continuous);
                let (lower, upper, effort, velocity) = if continuous {
                    (f64::NEG_INFINITY, f64::INFINITY, limit_or_inf(j.limit.effort), limit_or_inf(j.limit.velocity))
                } else {
                    if !present.limit.contains(j.name.as_str()) {
                        return Err(UrdfError::MissingLimit { joint: j.name.clone(), kind: if kind == JointKind::Prismatic { "prismatic" } else { "revolute" } });
                    }
                    let el = format!("joint \"{}\" <limit>", j.name);
                    // urdf-rs reads an absent bound of URDF >= 1.2 as an infinity.
                    for (v, attr) in [(j.limit.lower, "lower"), (j.limit.upper, "upper")] {
                        if v.is_nan() {
                            return Err(UrdfError::NonFinite { element: el.clone(), attribute: attr, value: v });
                        }
                    }
                    if j.limit.lower > j.limit.upper {
                        return Err(UrdfError::BadLimits { joint: j.name.clone(), lower: j.limit.lower, upper: j.limit.upper });
                    }
                    (j.limit.lower, j.limit.upper, limit_or_inf(j.limit.effort), limit_or_inf(j.limit.velocity))
                };
                let damping = match &j.dynamics {
                    Some(d) => {
                        finite(&format!("joint \"{}\" <dynamics>", j.name), "damping", d.damping)?;
                        if d.damping < 0.0 {
                            return Err(UrdfError::NegativeDamping { joint: j.name.clone(), value: d.damping });
                        }
                        d.damping
                    }
                    None => 0.0,
                };
                joints.push(ChainJoint {
                    name: j.name.clone(),
                    link: child.name.clone(),
                    kind,
                    x_tree: pending * origin,
                    axis: axis.normalize(),
                    lower,
                    upper,
                    effort,
                    velocity,
                    damping,
                    inertia: link_inertia(child, with_inertial)?,
                });
                pending = Isometry3::identity();
            }
        }
    }
    Ok(Chain::new(base.to_string(), tip.to_string(), joints, pending))
}

/// An effort or velocity bound: 0 or absent (URDF < 1.2 default) means none.
fn limit_or_inf(v: f64) -> f64 {
    if v > 0.0 && v.is_finite() {
        v
    } else {
        f64::INFINITY
    }
}

fn finite(element: &str, attribute: &'static str, value: f64) -> Result<f64, UrdfError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(UrdfError::NonFinite { element: element.to_string(), attribute, value })
    }
}

/// `<origin xyz rpy>` as a pose: translation xyz, rotation `Rz(y) Ry(p) Rx(r)`
/// (URDF fixed-axis roll-pitch-yaw).
fn pose(element: &str, p: &urdf_rs::Pose) -> Result<Isometry3<f64>, UrdfError> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    for (v, a) in [(x, "xyz x"), (y, "xyz y"), (z, "xyz z"), (r, "rpy roll"), (pi, "rpy pitch"), (ya, "rpy yaw")] {
        finite(element, a, v)?;
    }
    // nalgebra's from_euler_angles(roll, pitch, yaw) is Rz(yaw) Ry(pitch) Rx(roll).
    Ok(Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, pi, ya)))
}

/// What urdf-rs's defaults hide: which links have an `<inertial>` child and
/// which joints a `<limit>` child.
struct Present {
    inertial: HashSet<String>,
    limit: HashSet<String>,
}

fn present(text: &str) -> Result<Present, UrdfError> {
    let root: xml::Element = text.parse().map_err(|e: xml::BuilderError| UrdfError::Parse(e.to_string()))?;
    let names = |tag: &str, child: &str| -> HashSet<String> {
        root.get_children(tag, None)
            .filter(|l| l.get_child(child, None).is_some())
            .filter_map(|l| l.get_attribute("name", None).map(str::to_string))
            .collect()
    };
    Ok(Present { inertial: names("link", "inertial"), limit: names("joint", "limit") })
}

/// The link's inertia in its own frame, checked (see the module docs).
fn link_inertia(link: &urdf_rs::Link, with_inertial: &HashSet<String>) -> Result<RigidInertia, UrdfError> {
    if !with_inertial.contains(link.name.as_str()) {
        return Err(UrdfError::MissingInertial { link: link.name.clone() });
    }
    let inl = &link.inertial;
    let el = format!("link \"{}\" <inertial>", link.name);
    let origin = pose(&format!("{el}<origin>"), &inl.origin)?;
    let m = finite(&format!("{el}<mass>"), "value", inl.mass.value)?;
    if m < 0.0 {
        return Err(UrdfError::NegativeMass { link: link.name.clone(), value: m });
    }
    let i = &inl.inertia;
    let iel = format!("{el}<inertia>");
    for (v, a) in [(i.ixx, "ixx"), (i.ixy, "ixy"), (i.ixz, "ixz"), (i.iyy, "iyy"), (i.iyz, "iyz"), (i.izz, "izz")] {
        finite(&iel, a, v)?;
    }
    let ic = Matrix3::new(i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz);
    check_realisable(&link.name, &ic)?;
    // The <inertial><origin> frame holds the centre of mass at its origin and the
    // inertia's axes: rotate the inertia into the link frame.
    Ok(RigidInertia { mass: m, com: Vector3::zeros(), inertia_com: ic }.transformed(&origin))
}

/// The inertia about the centre of mass of a rigid body: symmetric PSD and the
/// triangle inequalities, on the diagonal given and on the principal moments.
fn check_realisable(link: &str, ic: &Matrix3<f64>) -> Result<(), UrdfError> {
    let tol = 1e-9 * ic.trace().abs().max(f64::MIN_POSITIVE);
    let bad = |detail: String| Err(UrdfError::InertiaNotRealisable { link: link.to_string(), detail });
    let d = [ic[(0, 0)], ic[(1, 1)], ic[(2, 2)]];
    let names = ["ixx", "iyy", "izz"];
    for k in 0..3 {
        let (a, b, c) = (k, (k + 1) % 3, (k + 2) % 3);
        if d[a] + d[b] < d[c] - tol {
            return bad(format!(
                "{} + {} = {} < {} = {} breaks the triangle inequality (a body's moments satisfy {0} + {1} >= {3})",
                names[a],
                names[b],
                d[a] + d[b],
                names[c],
                d[c]
            ));
        }
    }
    let e = ic.symmetric_eigenvalues();
    let mut p = [e[0], e[1], e[2]];
    p.sort_by(f64::total_cmp);
    if p[0] < -tol {
        return bad(format!("its smallest principal moment {} is negative (the tensor must be positive semidefinite)", p[0]));
    }
    if p[0] + p[1] < p[2] - tol {
        return bad(format!(
            "principal moments {} + {} < {} break the triangle inequality (each moment <= the sum of the other two)",
            p[0], p[1], p[2]
        ));
    }
    Ok(())
}
