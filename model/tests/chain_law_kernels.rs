//! model/src/chain.rs: the kernels of the general law (controller-notes 10) —
//! the model at an arbitrary parameter vector, the momentum regressor Y_p, the
//! Mdot v regressor, Y_h, J_dot of a task point and the pseudo-inertia —
//! against the chain's own algorithms and against finite differences, on the
//! Panda and on a chain with prismatic and continuous joints.

use nalgebra::{Matrix4, Vector3};
use rtarm_model::chain::{
    link_params_of_pseudo_inertia, pseudo_inertia, Chain, JVec, LinkParams, ParamVec, LINK_PARAMS, MAX_JOINTS,
};
use rtarm_model::urdf::chain_from_urdf_str;

fn panda() -> Chain {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/robots/panda.urdf");
    chain_from_urdf_str(&std::fs::read_to_string(path).unwrap(), "panda_link0", "panda_hand").unwrap()
}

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
    /// A parameter vector near `p` (each entry scaled by 1 +- 50 %), not
    /// necessarily physical: the identities below are linear in the parameters.
    fn params_near(&mut self, c: &Chain, p: &ParamVec) -> ParamVec {
        let mut out = *p;
        for i in 0..c.n() {
            for k in 0..LINK_PARAMS {
                out[LINK_PARAMS * i + k] *= 1.0 + 0.5 * self.next();
            }
            out[LINK_PARAMS * MAX_JOINTS + i] = 1.0 + self.next();
        }
        out
    }
}

fn close(a: f64, b: f64, scale: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * scale.max(1.0)
}

fn check(c: &Chain, seed: u64) {
    let n = c.n();
    let mut rng = Rng(seed);
    let truth = c.params();
    for _ in 0..50 {
        let (q, qd, v) = (rng.vec(n, 2.0), rng.vec(n, 3.0), rng.vec(n, 2.0));
        let pi = rng.params_near(c, &truth);
        let z = JVec::zeros();
        // The model at the chain's own parameters is the chain's model (to
        // round-off: the spatial inertia is rebuilt from the ten numbers).
        let m0 = c.mass_matrix(&q);
        assert!((c.mass_matrix_of(&q, &truth) - m0).norm() <= 1e-14 * m0.norm());
        let n0 = c.inverse_dynamics(&q, &qd, &z);
        assert!((c.nonlinear_of(&q, &qd, &truth) - n0).norm() <= 1e-13 * n0.norm().max(1.0));
        // Linear in the parameters: every kernel against the regressor at pi.
        let m = c.mass_matrix_of(&q, &pi);
        let yp = c.momentum_regressor(&q, &v) * pi;
        let mv = m * v;
        assert!((yp - mv).norm() <= 1e-12 * mv.norm().max(1.0), "Y_p pi = {yp} vs M v = {mv}");
        let nl = c.nonlinear_of(&q, &qd, &pi);
        let yn = c.regressor(&q, &qd, &z) * pi;
        assert!((nl - yn).norm() <= 1e-12 * nl.norm().max(1.0));
        let md = c.mass_matrix_dot_of(&q, &qd, &pi);
        let ymd = c.mass_matrix_dot_regressor(&q, &qd, &v) * pi;
        assert!((md * v - ymd).norm() <= 1e-12 * ymd.norm().max(1.0), "Mdot v {} vs {}", md * v, ymd);
        // Mdot by central differences of M along qd (step 1e-6: error ~1e-10).
        let h = 1e-6;
        let fd = (c.mass_matrix_of(&(q + qd * h), &pi) - c.mass_matrix_of(&(q - qd * h), &pi)) / (2.0 * h);
        for i in 0..n {
            for j in 0..n {
                assert!(close(fd[(i, j)], md[(i, j)], md.norm(), 1e-7), "Mdot[{i},{j}] {} vs fd {}", md[(i, j)], fd[(i, j)]);
            }
        }
        // Y_h pi = -C^T qd + g + F qd.
        let cm = c.coriolis_matrix(&q, &qd);
        let h_true = -cm.transpose() * qd + c.gravity_torque(&q) + c.damping().component_mul(&qd);
        let h_reg = c.h_regressor(&q, &qd) * truth;
        assert!((h_true - h_reg).norm() <= 1e-12 * h_true.norm().max(1.0), "{h_true} vs {h_reg}");
        // tau = d/dt(M qd) + h along a motion: d/dt(M qd) = M qdd + Mdot qd.
        let qdd = rng.vec(n, 4.0);
        let tau = c.inverse_dynamics(&q, &qd, &qdd);
        let rebuilt = c.mass_matrix(&q) * qdd + c.mass_matrix_dot_of(&q, &qd, &truth) * qd + h_reg;
        assert!((tau - rebuilt).norm() <= 1e-11 * tau.norm().max(1.0), "{tau} vs {rebuilt}");
        // J_dot: J_dot qd = the point's velocity-product acceleration, and central differences of J.
        let off = Vector3::new(0.01, -0.02, 0.05);
        let jd = c.point_jacobian_dot(&q, &qd, &off);
        let a = jd * qd;
        let a_ref = c.point_jdot_qd(&q, &qd, &off);
        assert!((a - a_ref).norm() <= 1e-12 * a_ref.norm().max(1.0), "{a} vs {a_ref}");
        let fdj = (c.point_jacobian(&(q + qd * h), &off) - c.point_jacobian(&(q - qd * h), &off)) / (2.0 * h);
        assert!((fdj - jd).norm() <= 1e-7 * jd.norm().max(1.0), "J_dot {jd} vs fd {fdj}");
    }
}

#[test]
fn kernels_agree_on_the_panda() {
    check(&panda(), 0x5eed_0001);
}

#[test]
fn kernels_agree_on_a_mixed_chain() {
    check(&mixed(), 0x5eed_0002);
}

#[test]
fn pseudo_inertia_round_trips_and_is_psd_for_real_links() {
    let c = panda();
    let p = c.params();
    for i in 0..c.n() {
        let l: LinkParams = p.fixed_rows::<LINK_PARAMS>(LINK_PARAMS * i).into_owned();
        let j = pseudo_inertia(&l);
        assert_eq!(j, j.transpose());
        let back = link_params_of_pseudo_inertia(&j);
        assert!((back - l).norm() <= 1e-15 * l.norm(), "{back} vs {l}");
        let eig = j.symmetric_eigenvalues();
        assert!(eig.min() > 0.0, "link {i}: pseudo-inertia eigenvalues {eig}");
        // J = int [r;1][r;1]^T dm: J_33 = m, J_i3 = h_i.
        assert_eq!(j[(3, 3)], l[0]);
        assert_eq!(j[(0, 3)], l[1]);
    }
    // A point mass m at r: J = m [r;1][r;1]^T exactly (rank one, PSD, singular).
    let r = Vector3::new(0.1, -0.2, 0.3);
    let m = 1.5;
    let i_o = (nalgebra::Matrix3::identity() * r.norm_squared() - r * r.transpose()) * m;
    let l = LinkParams::from_column_slice(&[m, m * r.x, m * r.y, m * r.z, i_o[(0, 0)], i_o[(0, 1)], i_o[(0, 2)], i_o[(1, 1)], i_o[(1, 2)], i_o[(2, 2)]]);
    let r1 = nalgebra::Vector4::new(r.x, r.y, r.z, 1.0);
    let want: Matrix4<f64> = r1 * r1.transpose() * m;
    assert!((pseudo_inertia(&l) - want).norm() < 1e-15);
    // A negative mass or a broken triangle inequality (Ixx > Iyy + Izz about the COM) is not PSD.
    let mut bad = l;
    bad[0] = -0.1;
    assert!(pseudo_inertia(&bad).symmetric_eigenvalues().min() < 0.0);
    let tri = LinkParams::from_column_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.2, 0.0, 0.2]);
    assert!(pseudo_inertia(&tri).symmetric_eigenvalues().min() < 0.0);
}

#[test]
fn jacobian_derivatives_match_central_differences() {
    for c in [panda(), mixed()] {
        let n = c.n();
        let mut rng = Rng(0x5eed_0003);
        let off = Vector3::new(0.02, 0.01, -0.03);
        for _ in 0..20 {
            let q = rng.vec(n, 2.0);
            let d = c.point_jacobian_derivatives(&q, &off);
            let h = 1e-6;
            for k in 0..n {
                let mut e = JVec::zeros();
                e[k] = h;
                let fd = (c.point_jacobian(&(q + e), &off) - c.point_jacobian(&(q - e), &off)) / (2.0 * h);
                assert!((fd - d[k]).norm() <= 1e-8 * d[k].norm().max(1.0), "dJ/dq_{k}: {} vs {}", d[k], fd);
            }
            for k in n..MAX_JOINTS {
                assert_eq!(d[k].norm(), 0.0);
            }
        }
    }
}
