//! deploy/robots/planar3.urdf is the paper's planar 3-joint arm: the `Chain`
//! read from it (base `base_link`, tip `tip`, task point at the tip's origin)
//! reproduces the closed-form model of Section 7 at 400 random states, to 1e-12
//! relative (max |chain - closed form| over the entries / max |closed form|):
//!
//! * M(theta): Eq. (68) with the corrected m13, m23 (controller-notes 1), the
//!   paper's phi (controller-notes 8), `Basis::inertia`;
//! * N(theta, theta_dot) = V_m theta_dot + F_d theta_dot, `Basis::nonlinear`,
//!   against `inverse_dynamics(theta, theta_dot, 0)` (RNEA with gravity -9.81 z,
//!   which no joint of the horizontal arm feels, plus the URDF damping);
//! * x(theta), J(theta) and Jdot theta_dot of `ArmGeometry` (rows x, y; row z zero);
//! * the joint limits and the friction of §8.
//!
//! Measured: largest deviations 1.1e-15 (M), 4.1e-16 (N), 6.6e-15 (x), 2.5e-15 (J),
//! 5.5e-15 (Jdot theta_dot); the gravity torque is exactly zero.

use nalgebra::Vector3;
use rtarm_model::chain::{Chain, JVec};
use rtarm_model::urdf::chain_from_urdf_str;
use rtarm_model::{ArmGeometry, Basis, JointLimits, LinkDataSet, ParamMap, VecN, VecP};

const TOL: f64 = 1e-12;

fn planar3() -> Chain {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/robots/planar3.urdf");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {path}: {e}"));
    chain_from_urdf_str(&text, "base_link", "tip").unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// The paper's phi: three point masses at the link midpoints (controller-notes 1),
/// `phi = L psi` of `LinkDataSet::paper()`.
fn phi_paper() -> VecP {
    ParamMap::new(&ArmGeometry::PAPER).phi(&LinkDataSet::paper().psi())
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
}

/// `max|a - b| / max|b|` over matching entries (`max|b|` floored at 1e-300).
fn rel_dev(ours: impl IntoIterator<Item = f64>, theirs: impl IntoIterator<Item = f64>) -> f64 {
    let (mut d, mut s) = (0.0f64, 0.0f64);
    for (a, b) in ours.into_iter().zip(theirs) {
        assert!(a.is_finite() && b.is_finite());
        d = d.max((a - b).abs());
        s = s.max(b.abs());
    }
    d / s.max(1e-300)
}

fn jvec(v: &VecN) -> JVec {
    let mut out = JVec::zeros();
    out.rows_mut(0, 3).copy_from(v);
    out
}

#[test]
fn the_paper_phi_is_the_urdf_link_data() {
    // The point-mass arm's phi is the one controller-notes 8 prints (to its 5 digits).
    let printed = [1.2746, 0.39464, 0.0512, 0.4752, 0.128, 0.1152, 8.0, 8.0, 8.0];
    let phi = phi_paper();
    for (k, (a, b)) in phi.iter().zip(printed).enumerate() {
        assert!((a - b).abs() <= 5e-5, "phi{} = {a}, printed {b}", k + 1);
    }
    let c = planar3();
    assert_eq!(c.n(), 3);
    assert_eq!(c.joints().iter().map(|j| j.name.as_str()).collect::<Vec<_>>(), ["joint1", "joint2", "joint3"]);
    let lim = JointLimits::PAPER;
    for (i, j) in c.joints().iter().enumerate() {
        assert_eq!((j.lower, j.upper), (lim.min_rad[i], lim.max_rad[i]), "limits of {}", j.name);
        assert_eq!(j.damping, 8.0);
        assert_eq!(j.axis, Vector3::z());
        // Point masses: no rotational inertia about the centre of mass.
        assert_eq!(j.inertia.inertia_com, nalgebra::Matrix3::zeros());
        let l = ArmGeometry::PAPER.link_lengths_m[i];
        assert_eq!(j.inertia.com, Vector3::new(0.5 * l, 0.0, 0.0));
        assert_eq!(j.inertia.mass, LinkDataSet::paper().links[i].mass_kg);
    }
    assert_eq!(c.tip_offset().translation.vector, Vector3::new(0.32, 0.0, 0.0));
}

#[test]
fn planar3_urdf_reproduces_the_closed_form_model() {
    let c = planar3();
    let phi = phi_paper();
    let geo = ArmGeometry::PAPER;
    let off = Vector3::zeros();
    let mut rng = Rng(0x5eed_2009);
    let mut worst = [0.0f64; 6];
    let labels = ["M", "N", "x", "J", "Jdot qd", "gravity"];
    for _ in 0..400 {
        let theta = VecN::new(7.0 * rng.next(), 7.0 * rng.next(), 7.0 * rng.next());
        let theta_dot = VecN::new(4.0 * rng.next(), 4.0 * rng.next(), 4.0 * rng.next());
        let (q, qd) = (jvec(&theta), jvec(&theta_dot));
        let b = Basis::at(&theta);
        let m_cf = b.inertia(&phi);
        let m = c.mass_matrix(&q);
        let n_cf = b.nonlinear(&phi, &theta_dot);
        let n = c.inverse_dynamics(&q, &qd, &JVec::zeros());
        let x_cf = geo.forward(&theta);
        let x = c.point_position(&q, &off);
        let (j_cf, jdot_cf) = geo.jacobian(&theta, &theta_dot);
        let j = c.point_jacobian(&q, &off);
        let jdqd = c.point_jdot_qd(&q, &qd, &off);
        let jdqd_cf = jdot_cf * theta_dot;
        let idx3 = |r: usize| (0..r).flat_map(|i| (0..3).map(move |k| (i, k)));
        let devs = [
            rel_dev(idx3(3).map(|(i, k)| m[(i, k)]), idx3(3).map(|(i, k)| m_cf[(i, k)])),
            rel_dev((0..3).map(|i| n[i]), n_cf.iter().copied()),
            rel_dev([x.x, x.y], [x_cf.x, x_cf.y]),
            rel_dev(idx3(2).map(|(i, k)| j[(i, k)]), idx3(2).map(|(i, k)| j_cf[(i, k)])),
            rel_dev([jdqd.x, jdqd.y], [jdqd_cf.x, jdqd_cf.y]),
            // No joint feels gravity (-9.81 z): g(theta) = 0.
            c.gravity_torque(&q).amax(),
        ];
        for (w, d) in worst.iter_mut().zip(devs) {
            *w = w.max(d);
        }
        // The motion stays in the plane: z, its Jacobian row and M past n are zero.
        assert_eq!(x.z, 0.0);
        assert!((0..3).all(|k| j[(2, k)] == 0.0));
        assert_eq!(jdqd.z, 0.0);
        assert!((3..12).all(|k| m[(k, k)] == 0.0 && n[k] == 0.0));
    }
    for (l, w) in labels.iter().zip(worst) {
        println!("{l}: max relative deviation from the closed form {w:.2e}");
        assert!(w < TOL, "{l}: relative deviation {w:e} from the closed form exceeds {TOL:e}");
    }
}
