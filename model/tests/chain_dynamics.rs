//! model/src/chain.rs: internal consistency of the rigid-body algorithms on the
//! Franka Panda of deploy/robots/panda.urdf (7 revolute joints, the hand merged
//! through two fixed joints) and on a small chain with a prismatic and a
//! continuous joint. Pinocchio's agreement is tests/tests/model_pinocchio.rs.

use nalgebra::{DMatrix, Vector3};
use rtarm_model::chain::{Chain, JVec, MAX_JOINTS};
use rtarm_model::urdf::chain_from_urdf_str;

fn panda() -> Chain {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/robots/panda.urdf");
    chain_from_urdf_str(&std::fs::read_to_string(path).unwrap(), "panda_link0", "panda_hand").unwrap()
}

/// A 3-joint chain: revolute about y, prismatic along a slanted axis, continuous
/// about x, with rotated origins and COM frames, damping on each joint.
fn mixed() -> Chain {
    let inl = |m: f64, c: &str| {
        format!(
            r#"<inertial><origin xyz="{c}" rpy="0.2 -0.1 0.3"/><mass value="{m}"/><inertia ixx="0.05" ixy="0.004" ixz="-0.003" iyy="0.06" iyz="0.002" izz="0.07"/></inertial>"#
        )
    };
    let u = format!(
        r#"<robot name="m">
        <link name="b"/>
        <link name="a">{}</link><link name="p">{}</link><link name="c">{}</link>
        <joint name="j1" type="revolute"><origin xyz="0 0 0.4" rpy="0.1 0 0"/><parent link="b"/><child link="a"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/><dynamics damping="0.3"/></joint>
        <joint name="j2" type="prismatic"><origin xyz="0.3 0 0.1" rpy="0 0.4 0"/><parent link="a"/><child link="p"/><axis xyz="1 1 0"/><limit lower="-0.2" upper="0.5" effort="1" velocity="1"/><dynamics damping="1.5"/></joint>
        <joint name="j3" type="continuous"><origin xyz="0.2 0.1 0" rpy="0 0 -0.6"/><parent link="p"/><child link="c"/><axis xyz="1 0 0"/><dynamics damping="0.05"/></joint>
        </robot>"#,
        inl(2.0, "0.1 0.02 0"),
        inl(1.0, "0 0.05 0.03"),
        inl(0.5, "0.04 0 -0.02")
    );
    chain_from_urdf_str(&u, "b", "c").unwrap()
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
    fn vec(&mut self, n: usize, scale: f64) -> JVec {
        let mut v = JVec::zeros();
        for i in 0..n {
            v[i] = scale * self.next();
        }
        v
    }
}

fn rel(a: f64, scale: f64) -> f64 {
    a / scale.max(1.0)
}

fn check_chain(c: &Chain, seed: u64) {
    let n = c.n();
    let mut rng = Rng(seed);
    for _ in 0..20 {
        let (q, qd, qdd) = (rng.vec(n, 2.0), rng.vec(n, 3.0), rng.vec(n, 5.0));
        let g = c.gravity_torque(&q);
        let z = JVec::zeros();
        // RNEA(q, 0, 0) = g(q).
        assert!((c.rnea(&q, &z, &z) - g).norm() < 1e-12);
        // RNEA(q, qd, qdd) = M qdd + RNEA(q, qd, 0) and RNEA(q, qd, 0) = c + g.
        let m = c.mass_matrix(&q);
        let tau = c.rnea(&q, &qd, &qdd);
        let rhs = m * qdd + c.rnea(&q, &qd, &z);
        assert!(rel((tau - rhs).norm(), tau.norm()) < 1e-12, "{tau} vs {rhs}");
        assert!((c.rnea(&q, &qd, &z) - (c.coriolis_torque(&q, &qd) + g)).norm() < 1e-12);
        // M symmetric positive definite on the n x n block, zero beyond.
        assert!((m - m.transpose()).norm() < 1e-14);
        let mn = DMatrix::from_fn(n, n, |i, j| m[(i, j)]);
        assert!(mn.clone().cholesky().is_some(), "M not positive definite: {mn}");
        for i in n..MAX_JOINTS {
            assert!(m.row(i).norm() == 0.0 && m.column(i).norm() == 0.0);
        }
        // C qd = Coriolis torque; Mdot - 2C skew (Mdot by a central difference along qd).
        let cm = c.coriolis_matrix(&q, &qd);
        let cq = c.coriolis_torque(&q, &qd);
        assert!(rel((cm * qd - cq).norm(), cq.norm()) < 1e-12, "C qd {} vs {cq}", cm * qd);
        let hm = 1e-6;
        let mdot = (c.mass_matrix(&(q + qd * hm)) - c.mass_matrix(&(q - qd * hm))) / (2.0 * hm);
        let n_skew = mdot - 2.0 * cm;
        assert!(rel((n_skew + n_skew.transpose()).norm(), mdot.norm()) < 1e-7, "Mdot - 2C not skew: {n_skew}");
        // Y pi = RNEA + D qd.
        let y = c.regressor(&q, &qd, &qdd);
        let id = c.inverse_dynamics(&q, &qd, &qdd);
        let ypi = y * c.params();
        assert!(rel((ypi - id).norm(), id.norm()) < 1e-12, "Y pi = {ypi}, tau = {id}");
        // J_dot qd against a central difference of J along qd.
        let off = Vector3::new(0.03, -0.02, 0.05);
        let h = 1e-6;
        let jp = c.point_jacobian(&(q + qd * h), &off);
        let jm = c.point_jacobian(&(q - qd * h), &off);
        let fd = (jp - jm) / (2.0 * h) * qd;
        let an = c.point_jdot_qd(&q, &qd, &off);
        assert!(rel((fd - an).norm(), an.norm()) < 1e-6, "J_dot qd {an} vs finite difference {fd}");
        // J against a central difference of the point's position.
        let jac = c.point_jacobian(&q, &off);
        for k in 0..n {
            let mut e = JVec::zeros();
            e[k] = h;
            let d = (c.point_position(&(q + e), &off) - c.point_position(&(q - e), &off)) / (2.0 * h);
            assert!((d - jac.column(k)).norm() < 1e-8, "J column {k}: {} vs {d}", jac.column(k));
        }
        // Kinetic energy 1/2 qd^T M qd: its rate equals qd^T (tau - g) (power
        // balance with Mdot - 2C skew), checked by a difference along the motion.
        let ke = |q: &JVec, qd: &JVec| 0.5 * qd.dot(&(c.mass_matrix(q) * qd));
        let dt = 1e-6;
        let ked = (ke(&(q + qd * dt + qdd * (dt * dt / 2.0)), &(qd + qdd * dt)) - ke(&(q - qd * dt + qdd * (dt * dt / 2.0)), &(qd - qdd * dt)))
            / (2.0 * dt);
        let power = qd.dot(&(tau - g));
        assert!(rel((ked - power).abs(), power.abs()) < 1e-5, "dT/dt {ked} vs qd.(tau - g) {power}");
    }
}

#[test]
fn panda_reads_with_seven_joints_and_the_hand_merged() {
    let c = panda();
    assert_eq!(c.n(), 7);
    assert_eq!(c.joints()[6].link, "panda_link7");
    // link7 0.735522 + link8 0 + hand 0.73.
    assert!((c.joints()[6].inertia.mass - (0.735522 + 0.73)).abs() < 1e-12);
    assert_eq!(c.joints()[3].lower, -3.0718);
    assert_eq!(c.joints()[0].damping, 0.003);
}

#[test]
fn panda_consistency() {
    check_chain(&panda(), 0x9E37_79B9_7F4A_7C15);
}

#[test]
fn mixed_chain_consistency() {
    let c = mixed();
    assert_eq!(c.n(), 3);
    check_chain(&c, 42);
}

#[test]
fn gravity_is_configurable() {
    let mut c = panda();
    let q = Rng(7).vec(7, 1.0);
    let g1 = c.gravity_torque(&q);
    c.set_gravity(Vector3::new(0.0, 0.0, -2.0 * 9.81));
    assert!((c.gravity_torque(&q) - 2.0 * g1).norm() < 1e-12);
    c.set_gravity(Vector3::zeros());
    assert!(c.gravity_torque(&q).norm() == 0.0);
}

/// The gravity torque is the gradient of the potential energy V(q) = -sum_i m_i g . c_i(q)
/// (c_i: link i's centre of mass in the base frame), for a gravity vector with all three
/// components (the default has only z: a sign slip in x or y would go unseen). Central
/// differences with step 1e-6 rad: error ~1e-9 N m relative to the torque's size.
#[test]
fn gravity_torque_is_the_gradient_of_the_potential_energy_for_any_gravity_direction() {
    for c in [panda(), mixed()] {
        let mut c = c;
        let g = Vector3::new(2.3, -4.1, -8.2);
        c.set_gravity(g);
        let n = c.n();
        let energy = |q: &JVec| -> f64 {
            let frames = c.forward_kinematics(q);
            (0..n).map(|i| {
                let b = &c.joints()[i].inertia;
                -b.mass * g.dot(&(frames[i] * nalgebra::Point3::from(b.com)).coords)
            }).sum()
        };
        let mut rng = Rng(11);
        for _ in 0..20 {
            let q = rng.vec(n, 1.5);
            let tau = c.gravity_torque(&q);
            let h = 1e-6;
            for k in 0..n {
                let (mut qp, mut qm) = (q, q);
                qp[k] += h;
                qm[k] -= h;
                let d = (energy(&qp) - energy(&qm)) / (2.0 * h);
                assert!((tau[k] - d).abs() <= 1e-6 * (1.0 + tau.norm()), "joint {k}: tau_g {} against dV/dq {d}", tau[k]);
            }
        }
    }
}
