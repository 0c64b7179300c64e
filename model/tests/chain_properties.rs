//! Physical properties of random serial chains (model/src/chain.rs), by proptest.
//!
//! A chain has 1..=8 joints, each revolute (70 %) or prismatic, with a random
//! placement (origin in [-0.5, 0.5]^3 m, roll-pitch-yaw in [-pi, pi]^3), a random
//! unit axis, a viscous coefficient in [0, 1], and a body that is physically
//! consistent by construction: mass in [0.1, 5] kg, centre of mass in [-0.3, 0.3]^3
//! m, rotational inertia about the centre of mass `R diag(d) R^T` with R random and
//! `d = m (s_y + s_z, s_x + s_z, s_x + s_y)` from second moments s in [1e-4, 5e-2]^3
//! m^2 (so the triangle inequalities hold), plus a random tip offset. States: q in
//! [-pi, pi], qd in [-2, 2], qdd in [-3, 3] per joint; gravity the default.
//!
//! Properties and their bounds (worst value measured over 20 000 random cases, all
//! relative to max(1, the largest entry of the reference), as model/tests/identities.rs):
//! * M is symmetric (exactly: the CRBA writes both triangles from one number) and
//!   positive definite (Cholesky succeeds; the smallest eigenvalue > 0);
//! * `Mdot - 2C` is skew-symmetric, with Mdot from `mass_matrix_dot_of` (1e-12;
//!   measured 1.7e-14) and from a fourth-order central difference of `mass_matrix`
//!   along `q + t qd` (1e-7; measured 8.1e-10), and the two Mdot agree (1e-7;
//!   measured 4.1e-10);
//! * `Y_h(q, qd) pi + d/dt (M(q) qd) = inverse_dynamics(q, qd, qdd)` with
//!   `d/dt (M qd) = M qdd + Mdot qd`, Mdot from `mass_matrix_dot_of` (1e-12; measured
//!   1.9e-14) and, independently, d/dt of `M(q(t)) qd(t)` along `q(t) = q + t qd +
//!   t^2/2 qdd` by central differences (1e-7; measured 4.8e-11);
//! * the pseudo-inertia of every generated link is positive semidefinite (its
//!   smallest eigenvalue >= -1e-12 of its trace; here > 0, the bodies are strictly
//!   consistent: measured >= 8.0e-5 of the trace), and `link_params_of_pseudo_inertia`
//!   inverts `pseudo_inertia` (1e-14 of the largest parameter; measured 1.5e-16);
//! * a URDF written from the same random chain (an independent `Rz Ry Rx` here)
//!   gives the same M, inverse dynamics and tip pose through `chain_from_urdf_str`
//!   (1e-12; measured 1.4e-14);
//! * kinetic energy is conserved with tau = 0, no gravity and no damping: RK4 at
//!   1 kHz over 10 s, `max_t |T(t) - T(0)| / T(0)`; see [`ENERGY_DRIFT_BOUND`].
//!
//! Cases: 256 per property (random seed), 24 for the energy (a fixed seed); the
//! file runs in about 7 s (`cargo test -p rtarm-model --test chain_properties`).

use nalgebra::{Isometry3, Matrix3, Rotation3, SymmetricEigen, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use rtarm_model::chain::{
    link_params_of_pseudo_inertia, pseudo_inertia, Chain, ChainJoint, JMat, JVec, JointKind, RigidInertia, MAX_JOINTS,
};
use rtarm_model::urdf::chain_from_urdf_str;
use std::f64::consts::PI;

/// Exact identities (analytic Mdot): relative to the largest entry.
const TOL_EXACT: f64 = 1e-12;
/// Against central differences (step `H_S`): relative to the largest entry.
const TOL_FD: f64 = 1e-7;
const H_S: f64 = 1e-4;
/// `max_t |T(t) - T(0)| / T(0)` over the 10 s of every case of
/// `kinetic_energy_is_conserved`: 1.5 x the worst of its 24 fixed-seed cases,
/// 1.75e-9 (n = 7, T(0) = 42 J; the median case drifts ~1e-12). RK4's error grows
/// with the fastest motion: over 400 cases of other seeds the median was 2.8e-13,
/// the worst 1.2e-6 (n = 7, T(0) = 105 J), so a random seed here would fail now and
/// then; a wrong C, M or integrator drifts by O(1).
const ENERGY_DRIFT_BOUND: f64 = 1.5 * 1.75e-9;

#[derive(Debug, Clone)]
struct JointSpec {
    prismatic: bool,
    xyz: [f64; 3],
    rpy: [f64; 3],
    axis: [f64; 3],
    damping: f64,
    mass: f64,
    com: [f64; 3],
    /// Second moments of the mass distribution along the principal axes, per unit mass.
    second_moments: [f64; 3],
    /// Roll-pitch-yaw of the principal axes in the body frame.
    inertia_rpy: [f64; 3],
}

#[derive(Debug, Clone)]
struct ChainSpec {
    joints: Vec<JointSpec>,
    tip_xyz: [f64; 3],
    tip_rpy: [f64; 3],
}

/// `Rz(yaw) Ry(pitch) Rx(roll)`, the URDF convention, written out.
fn rot_rpy(rpy: &[f64; 3]) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), rpy[2])
        * Rotation3::from_axis_angle(&Vector3::y_axis(), rpy[1])
        * Rotation3::from_axis_angle(&Vector3::x_axis(), rpy[0])
}

fn pose(xyz: &[f64; 3], rpy: &[f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_rotation_matrix(&rot_rpy(rpy)),
    )
}

impl JointSpec {
    fn principal_moments(&self) -> [f64; 3] {
        let [sx, sy, sz] = self.second_moments;
        [self.mass * (sy + sz), self.mass * (sx + sz), self.mass * (sx + sy)]
    }

    fn inertia(&self) -> RigidInertia {
        let r = rot_rpy(&self.inertia_rpy);
        let d = Matrix3::from_diagonal(&Vector3::from(self.principal_moments()));
        RigidInertia {
            mass: self.mass,
            com: Vector3::from(self.com),
            inertia_com: r.matrix() * d * r.matrix().transpose(),
        }
    }
}

impl ChainSpec {
    fn n(&self) -> usize {
        self.joints.len()
    }

    /// The chain through `Chain::new`; `damped = false` zeroes every viscous coefficient.
    fn chain(&self, damped: bool) -> Chain {
        let joints = self
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| ChainJoint {
                name: format!("j{}", i + 1),
                link: format!("l{}", i + 1),
                kind: if j.prismatic { JointKind::Prismatic } else { JointKind::Revolute },
                x_tree: pose(&j.xyz, &j.rpy),
                axis: Vector3::from(j.axis).normalize(),
                lower: -10.0,
                upper: 10.0,
                effort: f64::INFINITY,
                velocity: f64::INFINITY,
                damping: if damped { j.damping } else { 0.0 },
                inertia: j.inertia(),
            })
            .collect();
        Chain::new("l0".into(), "tip".into(), joints, pose(&self.tip_xyz, &self.tip_rpy))
    }

    /// The same chain as a URDF document, base `l0`, tip `tip` (floats in Rust's
    /// shortest round-trip form, so they parse back exactly).
    fn urdf(&self) -> String {
        let v3 = |v: &[f64; 3]| format!("{} {} {}", v[0], v[1], v[2]);
        let mut u = String::from("<robot name=\"random\">\n<link name=\"l0\"/>\n");
        for (i, j) in self.joints.iter().enumerate() {
            let [ixx, iyy, izz] = j.principal_moments();
            u += &format!(
                "<link name=\"l{}\"><inertial><origin xyz=\"{}\" rpy=\"{}\"/><mass value=\"{}\"/>\
                 <inertia ixx=\"{ixx}\" ixy=\"0\" ixz=\"0\" iyy=\"{iyy}\" iyz=\"0\" izz=\"{izz}\"/></inertial></link>\n",
                i + 1,
                v3(&j.com),
                v3(&j.inertia_rpy),
                j.mass
            );
            u += &format!(
                "<joint name=\"j{}\" type=\"{}\"><origin xyz=\"{}\" rpy=\"{}\"/><parent link=\"l{i}\"/><child link=\"l{}\"/>\
                 <axis xyz=\"{}\"/><limit lower=\"-10\" upper=\"10\" effort=\"1\" velocity=\"1\"/><dynamics damping=\"{}\"/></joint>\n",
                i + 1,
                if j.prismatic { "prismatic" } else { "revolute" },
                v3(&j.xyz),
                v3(&j.rpy),
                i + 1,
                v3(&j.axis),
                j.damping
            );
        }
        u += &format!(
            "<link name=\"tip\"><inertial><mass value=\"0\"/><inertia ixx=\"0\" ixy=\"0\" ixz=\"0\" iyy=\"0\" iyz=\"0\" izz=\"0\"/></inertial></link>\n\
             <joint name=\"tip_joint\" type=\"fixed\"><origin xyz=\"{}\" rpy=\"{}\"/><parent link=\"l{}\"/><child link=\"tip\"/></joint>\n</robot>\n",
            v3(&self.tip_xyz),
            v3(&self.tip_rpy),
            self.n()
        );
        u
    }
}

fn arr3(range: std::ops::RangeInclusive<f64>) -> impl Strategy<Value = [f64; 3]> {
    prop::array::uniform3(range)
}

fn joint_spec() -> impl Strategy<Value = JointSpec> {
    let axis = arr3(-1.0..=1.0).prop_filter("axis not too short", |a| Vector3::from(*a).norm() > 0.2);
    (
        prop::bool::weighted(0.3),
        arr3(-0.5..=0.5),
        arr3(-PI..=PI),
        axis,
        0.0..=1.0f64,
        0.1..=5.0f64,
        arr3(-0.3..=0.3),
        arr3(1e-4..=5e-2),
        arr3(-PI..=PI),
    )
        .prop_map(|(prismatic, xyz, rpy, axis, damping, mass, com, second_moments, inertia_rpy)| JointSpec {
            prismatic,
            xyz,
            rpy,
            axis,
            damping,
            mass,
            com,
            second_moments,
            inertia_rpy,
        })
}

fn chain_spec() -> impl Strategy<Value = ChainSpec> {
    (prop::collection::vec(joint_spec(), 1..=8), arr3(-0.3..=0.3), arr3(-PI..=PI))
        .prop_map(|(joints, tip_xyz, tip_rpy)| ChainSpec { joints, tip_xyz, tip_rpy })
}

/// A joint vector of n entries in [-scale, scale], zero past n.
fn jvec(n: usize, scale: f64) -> impl Strategy<Value = JVec> {
    prop::collection::vec(-scale..=scale, n).prop_map(|x| {
        let mut v = JVec::zeros();
        v.rows_mut(0, x.len()).copy_from_slice(&x);
        v
    })
}

/// A chain and a state (q, qd, qdd) of its size.
fn chain_and_state() -> impl Strategy<Value = (ChainSpec, JVec, JVec, JVec)> {
    chain_spec().prop_flat_map(|s| {
        let n = s.n();
        (Just(s), jvec(n, PI), jvec(n, 2.0), jvec(n, 3.0))
    })
}

/// `max|a - b| / max(1, max|b|)` over the whole (zero-padded) matrices.
fn rel<const R: usize, const C: usize>(a: &nalgebra::SMatrix<f64, R, C>, b: &nalgebra::SMatrix<f64, R, C>) -> f64 {
    (a - b).amax() / b.amax().max(1.0)
}

/// d/dt f at t = 0 by the fourth-order central stencil with step `H_S`.
fn ddt<const R: usize, const C: usize>(
    f: impl Fn(f64) -> nalgebra::SMatrix<f64, R, C>,
) -> nalgebra::SMatrix<f64, R, C> {
    let h = H_S;
    (f(-2.0 * h) - f(2.0 * h) + (f(h) - f(-h)) * 8.0) / (12.0 * h)
}

/// M with ones on the diagonal past n, so the fixed 12 x 12 Cholesky applies.
fn padded(m: &JMat, n: usize) -> JMat {
    let mut p = *m;
    for i in n..MAX_JOINTS {
        p[(i, i)] = 1.0;
    }
    p
}

fn config(cases: u32) -> ProptestConfig {
    // No failure persistence: a failing case is printed, nothing is written to the tree.
    ProptestConfig { cases, failure_persistence: None, ..ProptestConfig::default() }
}

proptest! {
    #![proptest_config(config(256))]

    #[test]
    fn mass_matrix_is_symmetric_positive_definite((spec, q, _qd, _qdd) in chain_and_state()) {
        let (c, n) = (spec.chain(true), spec.n());
        let m = c.mass_matrix(&q);
        prop_assert_eq!(m, m.transpose());
        prop_assert!(padded(&m, n).cholesky().is_some(), "M not positive definite: {m}");
        let eig = SymmetricEigen::new(m.view((0, 0), (n, n)).into_owned()).eigenvalues;
        prop_assert!(eig.min() > 0.0, "eigenvalues of M: {eig}");
    }

    #[test]
    fn mdot_minus_2c_is_skew_symmetric((spec, q, qd, _qdd) in chain_and_state()) {
        let c = spec.chain(true);
        let md = c.mass_matrix_dot_of(&q, &qd, &c.params());
        let md_fd = ddt(|t| c.mass_matrix(&(q + qd * t)));
        let cm = c.coriolis_matrix(&q, &qd);
        let skew = |d: &JMat| {
            let n = d - cm * 2.0;
            (n + n.transpose()).amax() / d.amax().max(1.0)
        };
        prop_assert!(skew(&md) < TOL_EXACT, "Mdot_of - 2C not skew: {:e}", skew(&md));
        prop_assert!(skew(&md_fd) < TOL_FD, "Mdot_fd - 2C not skew: {:e}", skew(&md_fd));
        prop_assert!(rel(&md, &md_fd) < TOL_FD, "Mdot_of vs differences: {:e}", rel(&md, &md_fd));
    }

    #[test]
    fn h_regressor_plus_momentum_rate_is_inverse_dynamics((spec, q, qd, qdd) in chain_and_state()) {
        let c = spec.chain(true);
        let pi = c.params();
        let tau = c.inverse_dynamics(&q, &qd, &qdd);
        let h = c.h_regressor(&q, &qd) * pi;
        let p_dot = c.mass_matrix(&q) * qdd + c.mass_matrix_dot_of(&q, &qd, &pi) * qd;
        let p_dot_fd = ddt(|t| c.mass_matrix(&(q + qd * t + qdd * (0.5 * t * t))) * (qd + qdd * t));
        prop_assert!(rel(&(h + p_dot), &tau) < TOL_EXACT, "Y_h pi + M qdd + Mdot qd vs tau: {:e}", rel(&(h + p_dot), &tau));
        prop_assert!(rel(&(h + p_dot_fd), &tau) < TOL_FD, "Y_h pi + d/dt(M qd) (differences) vs tau: {:e}", rel(&(h + p_dot_fd), &tau));
    }

    #[test]
    fn pseudo_inertia_of_every_link_is_psd(spec in chain_spec()) {
        let c = spec.chain(true);
        for j in c.joints() {
            let p = j.inertia.params();
            let pj = pseudo_inertia(&p);
            let eig = SymmetricEigen::new(pj).eigenvalues;
            prop_assert!(eig.min() >= -1e-12 * pj.trace(), "pseudo-inertia of {} not PSD: {eig}", j.link);
            prop_assert!(eig.min() > 0.0, "pseudo-inertia of {} singular: {eig}", j.link);
            let back = link_params_of_pseudo_inertia(&pj);
            prop_assert!((back - p).amax() <= 1e-14 * p.amax(), "round trip of {}: {back} vs {p}", j.link);
        }
    }

    #[test]
    fn urdf_of_the_chain_gives_the_same_dynamics((spec, q, qd, qdd) in chain_and_state()) {
        let ours = spec.chain(true);
        let text = spec.urdf();
        let parsed = chain_from_urdf_str(&text, "l0", "tip").map_err(|e| TestCaseError::fail(format!("{e}\n{text}")))?;
        prop_assert_eq!(parsed.n(), spec.n());
        prop_assert_eq!(parsed.damping(), ours.damping());
        let (m, m_u) = (ours.mass_matrix(&q), parsed.mass_matrix(&q));
        let (t, t_u) = (ours.inverse_dynamics(&q, &qd, &qdd), parsed.inverse_dynamics(&q, &qd, &qdd));
        let (p, p_u) = (ours.tip_pose(&q).to_homogeneous(), parsed.tip_pose(&q).to_homogeneous());
        prop_assert!(rel(&m_u, &m) < TOL_EXACT, "M: {:e}", rel(&m_u, &m));
        prop_assert!(rel(&t_u, &t) < TOL_EXACT, "tau: {:e}", rel(&t_u, &t));
        prop_assert!(rel(&p_u, &p) < TOL_EXACT, "tip pose: {:e}", rel(&p_u, &p));
    }
}

/// `qdd = M^-1 (-C qd)`: tau = 0 and the chain's gravity and damping zero.
fn free_acceleration(c: &Chain, q: &JVec, qd: &JVec) -> JVec {
    let m = padded(&c.mass_matrix(q), c.n());
    m.cholesky().expect("M is positive definite").solve(&(-c.coriolis_torque(q, qd)))
}

fn kinetic_energy(c: &Chain, q: &JVec, qd: &JVec) -> f64 {
    0.5 * qd.dot(&(c.mass_matrix(q) * qd))
}

/// Largest `|T(t) - T(0)| / T(0)` over `steps` classical RK4 steps of `dt_s`.
fn energy_drift(c: &Chain, mut q: JVec, mut qd: JVec, dt_s: f64, steps: usize) -> f64 {
    let t0 = kinetic_energy(c, &q, &qd);
    let mut worst = 0.0f64;
    for _ in 0..steps {
        let k1 = (qd, free_acceleration(c, &q, &qd));
        let (q2, v2) = (q + k1.0 * (0.5 * dt_s), qd + k1.1 * (0.5 * dt_s));
        let k2 = (v2, free_acceleration(c, &q2, &v2));
        let (q3, v3) = (q + k2.0 * (0.5 * dt_s), qd + k2.1 * (0.5 * dt_s));
        let k3 = (v3, free_acceleration(c, &q3, &v3));
        let (q4, v4) = (q + k3.0 * dt_s, qd + k3.1 * dt_s);
        let k4 = (v4, free_acceleration(c, &q4, &v4));
        q += (k1.0 + (k2.0 + k3.0) * 2.0 + k4.0) * (dt_s / 6.0);
        qd += (k1.1 + (k2.1 + k3.1) * 2.0 + k4.1) * (dt_s / 6.0);
        worst = worst.max((kinetic_energy(c, &q, &qd) - t0).abs() / t0);
    }
    worst
}

proptest! {
    // 10 s at 1 kHz is 40 000 evaluations of the forward dynamics per case. A fixed
    // seed: the bound below was measured on exactly these cases.
    #![proptest_config(ProptestConfig { rng_seed: RngSeed::Fixed(20261222), ..config(24) })]

    /// tau = 0, g = 0, D = 0: T = (1/2) qd^T M qd stays constant. RK4 at 1 kHz over
    /// 10 s from qd in [-2, 2] per joint.
    #[test]
    fn kinetic_energy_is_conserved((spec, q, qd, _qdd) in chain_and_state()) {
        let mut c = spec.chain(false);
        c.set_gravity(Vector3::zeros());
        prop_assume!(kinetic_energy(&c, &q, &qd) > 0.0);
        let drift = energy_drift(&c, q, qd, 1e-3, 10_000);
        eprintln!("n = {}, T(0) = {:.3e} J, drift {drift:.3e}", spec.n(), kinetic_energy(&c, &q, &qd));
        prop_assert!(drift < ENERGY_DRIFT_BOUND, "kinetic energy drift {drift:e} over 10 s (bound {ENERGY_DRIFT_BOUND:e})");
    }
}
