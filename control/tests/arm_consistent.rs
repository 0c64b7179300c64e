//! The consistent set of the general n-joint law and its projection
//! (control/src/arm/consistent.rs), checked against what the module documents,
//! with every reference value computed here from the definitions:
//!
//! * the set: link i's pseudo-inertia `J_i = [[Sigma_i, h_i], [h_i^T, m_i]]`
//!   (`Sigma = 1/2 tr(I_O) 1 - I_O`, the second moment about the link origin)
//!   with `J_i - E >= 0`, `E = diag(e, e, e, m_min)`, and every viscous friction >= 0;
//! * `project(p, H, start)`: a point x strictly inside with
//!   `||x - q||_H^2 <= ||p - q||_H^2 - 1/2 ||p - x||_H^2` for every q of the set,
//!   reached by the log-barrier Newton method (so x is a centred point of the
//!   barrier's central path);
//! * `project_active`: the same guarantee; on the constraints p violates, the
//!   reduced projection, whose iterates are exactly those of `project` when
//!   every constraint is active; the full projection past `MAX_REDUCED`.
//!
//! The mutants of `cargo mutants` (.cargo/mutants-arm.toml) in the full
//! projection, its barrier and the set's predicates are what these tests are
//! written against: the closed-loop tests reach the full projection only as the
//! fallback of the reduced one. All data come from a fixed-seed generator.

// `!(a <= b)` is used on purpose: it is also true when a value is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};
use rtarm_control::arm::consistent::{PseudoInertiaSet, Workspace, MAX_NEWTON_STEPS, MAX_REDUCED};
use rtarm_control::ProjectionFault;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

/// Ten standard parameters per link: `[m, h_x, h_y, h_z, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]`.
const LP: usize = 10;

/// The floors of the tests (those of the law's configurations are of this order).
const E_FLOOR: f64 = 1e-4;
const M_FLOOR: f64 = 1e-2;

// ------------------------------------------------------------------ harness

static HUNG: AtomicBool = AtomicBool::new(false);

/// Runs a test body on its own thread and fails it if it has not finished in
/// 20 s (every body here takes well under a second in release): a mutant that
/// makes the Newton loop spin for ever then fails the test instead of hanging
/// the binary. Once one body has hung the others fail at once (the binary has
/// failed anyway, and the spinning thread would slow them down).
fn guarded(body: fn()) {
    assert!(!HUNG.load(Ordering::SeqCst), "an earlier test hung");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let r = std::panic::catch_unwind(body);
        let _ = tx.send(r);
    });
    match rx.recv_timeout(Duration::from_secs(20)) {
        Ok(Ok(())) => {}
        Ok(Err(payload)) => std::panic::resume_unwind(payload),
        Err(_) => {
            HUNG.store(true, Ordering::SeqCst);
            panic!("the test body did not finish within 20 s");
        }
    }
}

/// splitmix64: a fixed-seed generator, no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }
    fn log_range(&mut self, a: f64, b: f64) -> f64 {
        (a.ln() + (b.ln() - a.ln()) * self.unit()).exp()
    }
    fn normal(&mut self) -> f64 {
        let u = 1.0 - self.unit();
        let v = self.unit();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
    fn vec3(&mut self, r: f64) -> Vector3<f64> {
        Vector3::new(self.range(-r, r), self.range(-r, r), self.range(-r, r))
    }
    fn rotation(&mut self) -> Matrix3<f64> {
        let q = Quaternion::new(self.normal(), self.normal(), self.normal(), self.normal());
        UnitQuaternion::from_quaternion(q).to_rotation_matrix().into_inner()
    }
}

// ------------------------------------------------- the set, from its definition

/// `J = [[Sigma, h], [h^T, m]]`, `Sigma = 1/2 tr(I_O) 1 - I_O` (since `I_O = tr(Sigma) 1 - Sigma`).
fn pseudo_inertia_def(l: &[f64]) -> Matrix4<f64> {
    let i_o = Matrix3::new(l[4], l[5], l[6], l[5], l[7], l[8], l[6], l[8], l[9]);
    let sigma = Matrix3::identity() * (0.5 * i_o.trace()) - i_o;
    let mut j = Matrix4::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&sigma);
    for a in 0..3 {
        j[(a, 3)] = l[1 + a];
        j[(3, a)] = l[1 + a];
    }
    j[(3, 3)] = l[0];
    j
}

fn floor_matrix(e: f64, m: f64) -> Matrix4<f64> {
    Matrix4::from_diagonal(&Vector4::new(e, e, e, m))
}

fn link_of(x: &DVector<f64>, i: usize) -> &[f64] {
    &x.as_slice()[LP * i..LP * (i + 1)]
}

/// `J_i(x) - E`, from the definition.
fn slack_def(x: &DVector<f64>, i: usize, e: f64, m: f64) -> Matrix4<f64> {
    pseudo_inertia_def(link_of(x, i)) - floor_matrix(e, m)
}

fn min_eig(s: &Matrix4<f64>) -> f64 {
    s.symmetric_eigenvalues().min()
}

/// A rigid body: mass, centre of mass, rotational inertia about the centre of mass.
struct Body {
    m: f64,
    c: Vector3<f64>,
    i_c: Matrix3<f64>,
}

impl Body {
    /// The ten parameters about the link origin (parallel-axis theorem).
    fn params(&self) -> [f64; LP] {
        let h = self.c * self.m;
        let i = self.i_c + (Matrix3::identity() * self.c.norm_squared() - self.c * self.c.transpose()) * self.m;
        [self.m, h.x, h.y, h.z, i[(0, 0)], i[(0, 1)], i[(0, 2)], i[(1, 1)], i[(1, 2)], i[(2, 2)]]
    }
    fn point(m: f64, c: Vector3<f64>) -> Body {
        Body { m, c, i_c: Matrix3::zeros() }
    }
    /// A uniform box of sides a, b, c, rotated by r, centred at c.
    fn cuboid(m: f64, c: Vector3<f64>, r: Matrix3<f64>, s: Vector3<f64>) -> Body {
        let d = Matrix3::from_diagonal(&Vector3::new(s.y * s.y + s.z * s.z, s.x * s.x + s.z * s.z, s.x * s.x + s.y * s.y)) * (m / 12.0);
        Body { m, c, i_c: r * d * r.transpose() }
    }
}

/// The link whose pseudo-inertia is exactly E (mass m_min at the origin with
/// second moment e along each axis: `I_O = 2 e 1`): on the boundary, `J - E = 0`.
fn floor_link(e: f64, m: f64) -> [f64; LP] {
    [m, 0.0, 0.0, 0.0, 2.0 * e, 0.0, 0.0, 2.0 * e, 0.0, 2.0 * e]
}

fn add(a: &mut [f64; LP], b: &[f64; LP], s: f64) {
    for k in 0..LP {
        a[k] += s * b[k];
    }
}

/// A body whose pseudo-inertia is positive definite: a box (a positive definite
/// `J`, the box having volume) plus up to three point masses (each `J` rank one).
fn random_body(rng: &mut Rng) -> [f64; LP] {
    let m = rng.log_range(0.05, 20.0);
    let sides = Vector3::new(rng.log_range(0.01, 0.6), rng.log_range(0.01, 0.6), rng.log_range(0.01, 0.6));
    let r = rng.rotation();
    let c = rng.vec3(0.3);
    let mut l = Body::cuboid(m, c, r, sides).params();
    for _ in 0..(rng.next() % 4) {
        let pm = Body::point(rng.log_range(0.01, 1.0), rng.vec3(0.4)).params();
        add(&mut l, &pm, 1.0);
    }
    l
}

/// A link strictly inside: the floor link plus a random body.
fn random_link_inside(rng: &mut Rng, e: f64, m: f64) -> [f64; LP] {
    let mut l = floor_link(e, m);
    add(&mut l, &random_body(rng), 1.0);
    l
}

fn assemble(links: &[[f64; LP]], friction: &[f64]) -> DVector<f64> {
    let n = links.len();
    let mut x = DVector::zeros((LP + 1) * n);
    for (i, l) in links.iter().enumerate() {
        x.rows_mut(LP * i, LP).copy_from_slice(l);
        x[LP * n + i] = friction[i];
    }
    x
}

fn random_inside(rng: &mut Rng, n: usize) -> DVector<f64> {
    let links: Vec<_> = (0..n).map(|_| random_link_inside(rng, E_FLOOR, M_FLOOR)).collect();
    let f: Vec<_> = (0..n).map(|_| rng.log_range(0.01, 10.0)).collect();
    assemble(&links, &f)
}

/// Strictly inside by the definition: every `J_i - E` with a positive smallest
/// eigenvalue (by more than round-off) and every friction positive.
fn strictly_inside_def(x: &DVector<f64>, n: usize) -> bool {
    (0..n).all(|i| min_eig(&slack_def(x, i, E_FLOOR, M_FLOOR)) > 1e-12 * pseudo_inertia_def(link_of(x, i)).trace()) && (0..n).all(|i| x[LP * n + i] > 0.0)
}

/// A random symmetric positive definite metric `H = Q diag(lambda) Q^T` with
/// eigenvalues spread log-uniformly over `decades`, and its inverse.
fn random_metric(rng: &mut Rng, p: usize, decades: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let a = DMatrix::from_fn(p, p, |_, _| rng.normal());
    let q = a.qr().q();
    let lam: Vec<f64> = (0..p).map(|_| 10f64.powf(rng.range(-0.5 * decades, 0.5 * decades))).collect();
    let mut h = DMatrix::zeros(p, p);
    let mut g = DMatrix::zeros(p, p);
    for k in 0..p {
        let col = q.column(k);
        h += col * col.transpose() * lam[k];
        g += col * col.transpose() / lam[k];
    }
    let h = (&h + h.transpose()) * 0.5;
    let g = (&g + g.transpose()) * 0.5;
    (h, g)
}

fn norm_sq(h: &DMatrix<f64>, v: &DVector<f64>) -> f64 {
    (h * v).dot(v)
}

// ------------------------------------------------ targets outside the set

#[derive(Debug, Clone, Copy)]
enum Outside {
    /// One link's mass made negative.
    NegativeMass(usize),
    /// One link replaced by a body whose principal moments (a, a, 3a) break
    /// the triangle inequality (`Izz > Ixx + Iyy`: a negative second moment).
    BrokenTriangle(usize),
    /// One link's first moment far beyond what its mass and second moment carry.
    FarCom(usize),
    /// One joint's friction made negative.
    NegativeFriction(usize),
    /// Several links and a friction at once.
    Several,
}

fn make_outside(rng: &mut Rng, inside: &DVector<f64>, n: usize, how: Outside) -> DVector<f64> {
    let mut p = inside.clone();
    match how {
        Outside::NegativeMass(i) => p[LP * i] *= -0.5,
        Outside::BrokenTriangle(i) => {
            let a = rng.log_range(1e-3, 0.1);
            let r = rng.rotation();
            let b = Body { m: rng.log_range(0.1, 5.0), c: Vector3::zeros(), i_c: r * Matrix3::from_diagonal(&Vector3::new(a, a, 3.0 * a)) * r.transpose() };
            p.rows_mut(LP * i, LP).copy_from_slice(&b.params());
        }
        Outside::FarCom(i) => {
            let j = pseudo_inertia_def(link_of(&p, i));
            let reach = (j[(3, 3)] * j.trace()).sqrt();
            let d = rng.vec3(1.0).normalize() * (3.0 * reach);
            for a in 0..3 {
                p[LP * i + 1 + a] += d[a];
            }
        }
        Outside::NegativeFriction(i) => p[LP * n + i] = -rng.log_range(0.01, 5.0),
        Outside::Several => {
            for i in (0..n).step_by(2) {
                p[LP * i] *= -0.5;
            }
            p[LP * n + n - 1] = -1.0;
            if n > 1 {
                p[LP * n] = -0.3;
            }
        }
    }
    // The target is outside by the definition (the construction's claim, checked).
    assert!((0..n).any(|i| min_eig(&slack_def(&p, i, E_FLOOR, M_FLOOR)) < 0.0) || (0..n).any(|i| p[LP * n + i] < 0.0), "{how:?} left the target inside");
    p
}

// ------------------------------------------------ points of the set

/// Points q of the set against which the guarantee is checked, chosen where it
/// is tight or far: the corner where every `J_i = E` and every friction is 0
/// (there `grad B(x) . (q - x)` reaches the barrier parameter nu = 5 n, so the
/// stopping rule is exactly what bounds the guarantee); that corner on one link only;
/// rank-deficient boundary links (three point masses on the floor); random
/// interior points; far points (`t q`, t >= 1, is in the set: `t J - E =
/// t (J - E) + (t - 1) E`) and x plus a large step along a direction of the
/// set's recession cone (a body's `J >= 0`, friction >= 0).
fn points_of_the_set(rng: &mut Rng, n: usize, x: &DVector<f64>) -> Vec<DVector<f64>> {
    let corner = assemble(&vec![floor_link(E_FLOOR, M_FLOOR); n], &vec![0.0; n]);
    let mut out = vec![corner.clone()];
    for _ in 0..3 {
        let inner = random_inside(rng, n);
        out.push(inner.clone());
        out.push(&inner * 1e3);
        let j = (rng.next() % n as u64) as usize;
        let mut mixed = inner.clone();
        mixed.rows_mut(LP * j, LP).copy_from(&corner.rows(LP * j, LP));
        mixed[LP * n + j] = 0.0;
        out.push(mixed);
        let mut thin = inner;
        for i in 0..n {
            let mut l = floor_link(E_FLOOR, M_FLOOR);
            for _ in 0..3 {
                add(&mut l, &Body::point(rng.log_range(0.1, 3.0), rng.vec3(0.3)).params(), 1.0);
            }
            thin.rows_mut(LP * i, LP).copy_from_slice(&l);
        }
        out.push(thin);
        let mut d = DVector::zeros((LP + 1) * n);
        for i in 0..n {
            d.rows_mut(LP * i, LP).copy_from_slice(&random_body(rng));
            d[LP * n + i] = rng.unit();
        }
        out.push(x + d * 1e3);
    }
    out
}

// ------------------------------------------------ the projection's guarantee

/// `(p - x)^T H (q - x) <= 1/4 ||p - x||_H^2`, which expands to the documented
/// `||x - q||_H^2 <= ||p - q||_H^2 - 1/2 ||p - x||_H^2` (write p - q = (p - x) + (x - q))
/// and is numerically sound for far q. On the barrier's central path
/// `H (p - x) = mu grad B(x)`, and `grad B(x) . (q - x) <= nu` (= 5 n, the barrier
/// parameter) for every q of the set, so `(p - x)^T H (q - x) <= mu nu`; the method
/// stops once `2 mu nu <= 1/2 ||p - x||_H^2`, or once `nu mu` is below 1e-12 of
/// the initial distance `1/2 ||start - p||_H^2`. Tolerances: 1e-6 relative (the
/// centring is inexact: one Newton step after a decrement of 1e-3) and 1e-9 of
/// `||start - p||_H^2` (the second exit, with a factor 2000 of room).
fn assert_guarantee(h: &DMatrix<f64>, p: &DVector<f64>, start: &DVector<f64>, x: &DVector<f64>, q: &DVector<f64>, what: &str) {
    let hpx = h * (p - x);
    let vi = hpx.dot(&(q - x));
    let quarter = 0.25 * hpx.dot(&(p - x));
    let tol = 1e-6 * quarter + 1e-9 * norm_sq(h, &(start - p));
    assert!(vi <= quarter + tol, "{what}: (p - x)^T H (q - x) = {vi:e} > 1/4 ||p - x||_H^2 = {quarter:e} (tol {tol:e})");
}

/// The basis `A_k = dJ/dpi_k`, from the definition.
fn basis() -> [Matrix4<f64>; LP] {
    let mut b = [Matrix4::zeros(); LP];
    for (k, a) in b.iter_mut().enumerate() {
        let mut e = [0.0; LP];
        e[k] = 1.0;
        *a = pseudo_inertia_def(&e);
    }
    b
}

/// Gradient and Hessian of `B(x) = -sum log det(J_i - E) - sum log f_i`:
/// `dB/dpi_k = -tr(S^-1 A_k)`, `d2B = tr(S^-1 A_k S^-1 A_l)`, `-1/f`, `1/f^2`.
fn barrier_derivatives(x: &DVector<f64>, n: usize) -> (DVector<f64>, DMatrix<f64>) {
    let p = (LP + 1) * n;
    let a = basis();
    let mut g = DVector::zeros(p);
    let mut hb = DMatrix::zeros(p, p);
    for i in 0..n {
        let s_inv = slack_def(x, i, E_FLOOR, M_FLOOR).try_inverse().expect("strictly inside");
        let sa: Vec<Matrix4<f64>> = a.iter().map(|ak| s_inv * ak).collect();
        for k in 0..LP {
            g[LP * i + k] = -sa[k].trace();
            for l in 0..LP {
                hb[(LP * i + k, LP * i + l)] = (sa[k] * sa[l]).trace();
            }
        }
    }
    for i in 0..n {
        let f = x[LP * n + i];
        g[LP * n + i] = -1.0 / f;
        hb[(LP * n + i, LP * n + i)] = 1.0 / (f * f);
    }
    (g, hb)
}

/// The smallest Newton decrement `lambda^2 = r^T (H + mu B'')^-1 r / mu`,
/// `r = H (x - p) + mu B'(x)`, of `1/2 ||x - p||_H^2 + mu B(x)` at x over the
/// barrier weights mu near the one that best explains x (least squares in the
/// H^-1 norm). Zero on the central path.
fn centring(h: &DMatrix<f64>, gamma: &DMatrix<f64>, p: &DVector<f64>, x: &DVector<f64>, n: usize) -> (f64, f64) {
    let (g, hb) = barrier_derivatives(x, n);
    let hx = h * (x - p);
    let mu0 = -g.dot(&(x - p)) / (gamma * &g).dot(&g);
    assert!(mu0 > 0.0, "H (p - x) points out of the set's barrier: mu = {mu0:e}");
    let lambda_sq = |mu: f64| {
        let r = &hx + &g * mu;
        let m = h + &hb * mu;
        let chol = m.cholesky().expect("H + mu B'' is positive definite");
        chol.solve(&r).dot(&r) / mu
    };
    // A grid over a factor 4 either way, then golden sections on log mu.
    let mut best = (f64::INFINITY, 0.0);
    for k in -40..=40 {
        let t = k as f64 / 20.0 * std::f64::consts::LN_2;
        let v = lambda_sq(mu0 * t.exp());
        if v < best.0 {
            best = (v, t);
        }
    }
    let (mut a, mut b) = (best.1 - 0.05 * std::f64::consts::LN_2, best.1 + 0.05 * std::f64::consts::LN_2);
    let gr = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..40 {
        let (c, d) = (b - gr * (b - a), a + gr * (b - a));
        if lambda_sq(mu0 * c.exp()) < lambda_sq(mu0 * d.exp()) {
            b = d;
        } else {
            a = c;
        }
    }
    let t = 0.5 * (a + b);
    let v = lambda_sq(mu0 * t.exp());
    if v < best.0 {
        (v, mu0 * t.exp())
    } else {
        (best.0, mu0 * best.1.exp())
    }
}

struct Outcome {
    result: Result<u32, ProjectionFault>,
    x: DVector<f64>,
}

fn run_project(set: &PseudoInertiaSet, p: &DVector<f64>, h: &DMatrix<f64>, start: &DVector<f64>) -> Outcome {
    let mut ws = Workspace::new(set.params());
    let result = set.project(p, h, start, &mut ws);
    Outcome { result, x: ws.x }
}

fn run_active(set: &PseudoInertiaSet, p: &DVector<f64>, gamma: &DMatrix<f64>, h: &DMatrix<f64>, start: &DVector<f64>) -> Outcome {
    let mut ws = Workspace::new(set.params());
    let result = set.project_active(p, gamma, h, start, &mut ws);
    Outcome { result, x: ws.x }
}

fn steps_of(o: &Outcome, what: &str) -> u32 {
    match o.result {
        Ok(s) => s,
        Err(e) => panic!("{what}: {e:?}"),
    }
}

// ======================================================================== tests

/// `slack(x, i)` is `J_i - E` with J from the definition, on hand-built links of
/// a two-link arm (different floors so that + and - E differ in every diagonal entry).
#[test]
fn slack_is_the_pseudo_inertia_less_the_floor() {
    guarded(|| {
        let (e, m) = (0.03, 0.7);
        let set = PseudoInertiaSet::new(2, e, m);
        let l0 = Body::cuboid(2.0, Vector3::new(0.1, -0.2, 0.05), Matrix3::identity(), Vector3::new(0.3, 0.2, 0.1)).params();
        let mut l1 = Body::point(0.5, Vector3::new(0.0, 0.3, -0.1)).params();
        add(&mut l1, &Body::point(1.5, Vector3::new(0.2, 0.0, 0.1)).params(), 1.0);
        let x = assemble(&[l0, l1], &[0.4, 0.0]);
        for i in 0..2 {
            let want = pseudo_inertia_def(link_of(&x, i)) - floor_matrix(e, m);
            let got = set.slack(&x, i);
            assert!((got - want).amax() <= 1e-14 * want.amax(), "link {i}: slack {got} != J - E {want}");
        }
        // The floor is what the set stores.
        assert_eq!(set.floor, floor_matrix(e, m));
        assert_eq!(set.params(), 22);
        assert_eq!(set.n, 2);
    });
}

/// `contains` and `contains_strictly` against the definition on hand-built
/// points: inside, exactly on the boundary (contains, not strictly), each way
/// out, a friction out on either joint, and the documented tolerance of
/// `contains` (a slack eigenvalue down to -1e-12 of the link's trace).
#[test]
fn contains_and_contains_strictly_follow_the_definition() {
    guarded(|| {
        let set = PseudoInertiaSet::new(2, E_FLOOR, M_FLOOR);
        let mut rng = Rng(11);
        let inside = random_inside(&mut rng, 2);
        assert!(strictly_inside_def(&inside, 2));
        assert!(set.contains(&inside) && set.contains_strictly(&inside));
        assert!(set.contains_strictly(&set.interior_point()) && set.contains(&set.interior_point()));

        // Exactly on the boundary, in binary fractions so that J - E is computed
        // without round-off: a link at the floor (J - E = 0), a link of mass m_min
        // (J - E = diag(s, s, s, 0)), a flat link (second moment e along z), a
        // friction of 0 on either joint.
        let (eb, mb) = (2f64.powi(-10), 2f64.powi(-7));
        let bset = PseudoInertiaSet::new(2, eb, mb);
        let diag_link = |sx: f64, sy: f64, sz: f64, dm: f64| {
            let (sx, sy, sz) = (eb + sx, eb + sy, eb + sz);
            [mb + dm, 0.0, 0.0, 0.0, sy + sz, 0.0, 0.0, sx + sz, 0.0, sx + sy]
        };
        let inner = diag_link(0.25, 0.5, 0.125, 1.0);
        let bx = assemble(&[inner, inner], &[1.0, 0.5]);
        assert!(bset.contains(&bx) && bset.contains_strictly(&bx));
        for (what, l0, l1, f) in [
            ("link 0 at the floor", diag_link(0.0, 0.0, 0.0, 0.0), inner, [1.0, 1.0]),
            ("link 1 at the mass floor", inner, diag_link(0.25, 0.5, 0.125, 0.0), [1.0, 1.0]),
            ("link 1 flat along z", inner, diag_link(0.25, 0.5, 0.0, 1.0), [1.0, 1.0]),
            ("friction 0 zero", inner, inner, [0.0, 1.0]),
            ("friction 1 zero", inner, inner, [1.0, 0.0]),
        ] {
            let x = assemble(&[l0, l1], &f);
            let ev = (0..2).map(|i| min_eig(&slack_def(&x, i, eb, mb))).fold(f64::INFINITY, f64::min);
            assert!(ev == 0.0 || f.contains(&0.0), "{what}: the construction, smallest eigenvalue {ev:e}");
            assert!(bset.contains(&x), "{what}: on the boundary, in the set");
            assert!(!bset.contains_strictly(&x), "{what}: on the boundary, not strictly inside");
        }
        // Just outside: by a binary fraction of the mass or the second moment.
        for (what, l1, f) in [
            ("mass below the floor", diag_link(0.25, 0.5, 0.125, -2f64.powi(-20)), [1.0, 1.0]),
            ("second moment below the floor", diag_link(0.25, -2f64.powi(-20), 0.125, 1.0), [1.0, 1.0]),
            ("friction below zero", inner, [1.0, -2f64.powi(-30)]),
        ] {
            let x = assemble(&[inner, l1], &f);
            assert!(!bset.contains(&x) && !bset.contains_strictly(&x), "{what}");
        }

        // Outside, each way, on each link and each joint.
        for how in [
            Outside::NegativeMass(0),
            Outside::NegativeMass(1),
            Outside::BrokenTriangle(0),
            Outside::BrokenTriangle(1),
            Outside::FarCom(1),
            Outside::NegativeFriction(0),
            Outside::NegativeFriction(1),
            Outside::Several,
        ] {
            let x = make_outside(&mut rng, &inside, 2, how);
            assert!(!set.contains(&x), "{how:?}: outside, contains");
            assert!(!set.contains_strictly(&x), "{how:?}: outside, contains_strictly");
        }
        // One link: the friction is the last entry.
        let set1 = PseudoInertiaSet::new(1, E_FLOOR, M_FLOOR);
        let mut x1 = random_inside(&mut rng, 1);
        assert!(set1.contains(&x1) && set1.contains_strictly(&x1));
        x1[10] = -1e-3;
        assert!(!set1.contains(&x1) && !set1.contains_strictly(&x1));

        // The tolerance: J - E = diag(s, s, s, -d) has the smallest eigenvalue -d
        // exactly; tr J = 3 (e + s) + m_min - d. d = 0.5e-12 tr J is within the
        // tolerance, d = 2e-12 tr J is not, for a large and a small link.
        for s in [10.0, 0.01] {
            for (k, inside_tol) in [(0.5e-12, true), (2e-12, false)] {
                let tr = 3.0 * (E_FLOOR + s) + M_FLOOR;
                let d = k * tr;
                let l = [M_FLOOR - d, 0.0, 0.0, 0.0, 2.0 * (E_FLOOR + s), 0.0, 0.0, 2.0 * (E_FLOOR + s), 0.0, 2.0 * (E_FLOOR + s)];
                let x = assemble(&[l, random_link_inside(&mut rng, E_FLOOR, M_FLOOR)], &[1.0, 1.0]);
                let ev = min_eig(&slack_def(&x, 0, E_FLOOR, M_FLOOR));
                assert!((ev + d).abs() < 1e-3 * d, "the construction: {ev:e} vs {:e}", -d);
                assert_eq!(set.contains(&x), inside_tol, "s = {s}, eigenvalue {k:e} tr J below zero");
                assert!(!set.contains_strictly(&x));
            }
        }
    });
}

/// `interior_point` is strictly inside whatever the floors (the law accepts
/// second-moment floors up to 1 kg m^2 and mass floors up to 100 kg).
#[test]
fn the_interior_point_is_strictly_inside_for_any_floors() {
    guarded(|| {
        for n in [1, 2, 7] {
            for (e, m) in [(1e-6, 1e-6), (E_FLOOR, M_FLOOR), (0.1, 5.0), (1.0, 100.0)] {
                let set = PseudoInertiaSet::new(n, e, m);
                let c = set.interior_point();
                assert_eq!(c.len(), 11 * n);
                for i in 0..n {
                    let ev = min_eig(&slack_def(&c, i, e, m));
                    assert!(ev > 0.0, "n = {n}, floors ({e}, {m}), link {i}: smallest slack eigenvalue {ev}");
                    assert!(c[LP * n + i] > 0.0);
                }
                assert!(set.contains_strictly(&c));
            }
        }
    });
}

/// A target strictly inside is its own projection: from itself, with no Newton
/// step and unchanged (bit for bit: nothing is to be done); from another start,
/// to within the second exit of the stopping rule (`nu mu` below 1e-12 of the
/// initial distance gives `||p - x||_H^2 <= 1e-12 ||start - p||_H^2` on the
/// central path; 1e-9 leaves room for the inexact centring), after some steps.
#[test]
fn a_target_strictly_inside_is_kept() {
    guarded(|| {
        let mut rng = Rng(23);
        for n in [1, 2, 7] {
            let set = PseudoInertiaSet::new(n, E_FLOOR, M_FLOOR);
            for case in 0..4 {
                let (h, gamma) = random_metric(&mut rng, set.params(), 4.0);
                let mut p = random_inside(&mut rng, n);
                if case == 3 {
                    // Thin but not on the verge: frictions of 1e-9 N m s and 1e-6.
                    p[LP * n] = 1e-9;
                    p[LP * n + n - 1] = 1e-6;
                }
                assert!(set.contains_strictly(&p));
                let what = format!("n = {n}, case {case}");
                let o = run_project(&set, &p, &h, &p);
                assert_eq!(steps_of(&o, &what), 0, "{what}: no Newton step from the target itself");
                assert_eq!(o.x, p, "{what}: the target itself is returned");
                let o = run_active(&set, &p, &gamma, &h, &p);
                assert_eq!(steps_of(&o, &what), 0, "{what}: project_active");
                assert_eq!(o.x, p, "{what}: project_active returns the target itself");

                let start = if case % 2 == 0 { set.interior_point() } else { random_inside(&mut rng, n) };
                for (via, o) in [("project", run_project(&set, &p, &h, &start)), ("project_active", run_active(&set, &p, &gamma, &h, &start))] {
                    let s = steps_of(&o, &what);
                    assert!(s > 0 && s <= MAX_NEWTON_STEPS, "{what}, {via}: {s} steps from another start");
                    assert!(set.contains_strictly(&o.x), "{what}, {via}");
                    let off = norm_sq(&h, &(&o.x - &p));
                    let d0 = norm_sq(&h, &(&start - &p));
                    assert!(off <= 1e-9 * d0, "{what}, {via}: ||x - p||_H^2 = {off:e} of ||start - p||_H^2 = {d0:e}");
                }
            }
        }
    });
}

/// The full projection of targets outside in every way (one link's mass, its
/// triangle inequality, its first moment, a friction, several at once), for
/// 1, 2 and 7 links, in random metrics with eigenvalues over six decades, from
/// the interior point and from random points of the set: a result strictly
/// inside after 1 to MAX_NEWTON_STEPS steps, the guarantee for points of the
/// set where it is tight and far, and a point of the barrier's central path
/// (the Newton decrement at x below 1e-5: centring stops at 1e-3 and takes one
/// more Newton step, which squares it, `lambda+ <= (lambda / (1 - lambda))^2`).
#[test]
fn the_full_projection_is_inside_keeps_the_guarantee_and_is_centred() {
    guarded(|| {
        let mut rng = Rng(5);
        let mut worst_centring: f64 = 0.0;
        for n in [1, 2, 7] {
            let set = PseudoInertiaSet::new(n, E_FLOOR, M_FLOOR);
            let mut kinds = vec![
                Outside::NegativeMass(n - 1),
                Outside::BrokenTriangle(0),
                Outside::FarCom(n / 2),
                Outside::NegativeFriction(n - 1),
                Outside::NegativeFriction(0),
                Outside::Several,
            ];
            if n == 7 {
                kinds.extend([Outside::NegativeMass(3), Outside::BrokenTriangle(5), Outside::NegativeFriction(4), Outside::Several]);
            }
            for (case, &how) in kinds.iter().enumerate() {
                let (h, gamma) = random_metric(&mut rng, set.params(), 6.0);
                let inside = random_inside(&mut rng, n);
                let p = make_outside(&mut rng, &inside, n, how);
                let start = if case % 2 == 0 { set.interior_point() } else { random_inside(&mut rng, n) };
                let what = format!("n = {n}, {how:?}");
                let o = run_project(&set, &p, &h, &start);
                let s = steps_of(&o, &what);
                assert!(s > 0 && s <= MAX_NEWTON_STEPS, "{what}: {s} steps");
                assert!(set.contains_strictly(&o.x), "{what}: result not strictly inside");
                for q in points_of_the_set(&mut rng, n, &o.x) {
                    assert!(set.contains(&q));
                    assert_guarantee(&h, &p, &start, &o.x, &q, &what);
                }
                assert_guarantee(&h, &p, &start, &o.x, &inside, &what);
                let (lam, _) = centring(&h, &gamma, &p, &o.x, n);
                worst_centring = worst_centring.max(lam);
                assert!(lam <= 1e-5, "{what}: Newton decrement {lam:e} at the result");
            }
        }
        eprintln!("worst centring {worst_centring:e}");
    });
}

/// When p violates every constraint of a one- or two-link arm (11 n <=
/// MAX_REDUCED coordinates), project_active's reduced projection is over every
/// coordinate with the metric (Gamma_BB)^-1 = H, and its documentation says it
/// then gives exactly the iterates of `project`: the same number of Newton steps
/// and the same point (to the round-off of inverting Gamma). From several
/// starts: the interior point, a random point, a friction of exactly 1e-9 (not
/// yet on the verge: thinner than 1e-9 is), a friction of 1e-140 and a link
/// mass slack of 1e-15 (on the verge: both paths move the start towards the
/// interior point first), and a link whose slack is thin only relative to its
/// trace (smallest eigenvalue 1e-8, trace 15: on the verge too).
#[test]
fn the_reduced_projection_over_every_coordinate_is_the_full_one() {
    guarded(|| {
        let mut rng = Rng(77);
        for n in [1, 2] {
            let set = PseudoInertiaSet::new(n, E_FLOOR, M_FLOOR);
            for case in 0..60 {
                let (h, gamma) = random_metric(&mut rng, set.params(), 3.0);
                let inside = random_inside(&mut rng, n);
                let mut p = inside.clone();
                for i in 0..n {
                    match (case + i) % 3 {
                        0 => p[LP * i] *= -0.5,
                        1 => p = make_outside(&mut rng, &p, n, Outside::BrokenTriangle(i)),
                        _ => p = make_outside(&mut rng, &p, n, Outside::FarCom(i)),
                    }
                    p[LP * n + i] = -rng.log_range(0.01, 2.0);
                }
                let violated = set.violated(&p);
                assert!((0..n).all(|i| violated.link(i) && violated.friction(i)), "case {case}: every constraint violated");
                let mut start = if case % 2 == 0 { set.interior_point() } else { random_inside(&mut rng, n) };
                match case % 6 {
                    2 => start[LP * n + n - 1] = 1e-9,
                    3 => start[LP * n + n - 1] = 1e-140,
                    4 => {
                        // Mass slack 1e-15 (what a slack of a 0.01 kg floor can resolve).
                        let l = [M_FLOOR + 1e-15, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.2, 0.0, 0.2];
                        start.rows_mut(LP * (n - 1), LP).copy_from_slice(&l);
                    }
                    5 => {
                        let s = 5.0;
                        let l = [M_FLOOR + 1e-8, 0.0, 0.0, 0.0, 2.0 * (E_FLOOR + s), 0.0, 0.0, 2.0 * (E_FLOOR + s), 0.0, 2.0 * (E_FLOOR + s)];
                        start.rows_mut(0, LP).copy_from_slice(&l);
                    }
                    _ => {}
                }
                assert!(set.contains_strictly(&start));
                let what = format!("n = {n}, case {case}");
                let full = run_project(&set, &p, &h, &start);
                let act = run_active(&set, &p, &gamma, &h, &start);
                let sf = steps_of(&full, &what);
                let sa = steps_of(&act, &what);
                assert!(sf > 0 && sf <= MAX_NEWTON_STEPS);
                assert_eq!(sf, sa, "{what}: Newton steps of project and of the reduced projection");
                let diff = norm_sq(&h, &(&full.x - &act.x)).sqrt();
                let moved = norm_sq(&h, &(&full.x - &p)).sqrt();
                assert!(diff <= 1e-8 * moved, "{what}: ||x_full - x_reduced||_H = {diff:e}, ||p - x||_H = {moved:e}");
                assert!(set.contains_strictly(&full.x) && set.contains_strictly(&act.x));
            }
        }
    });
}

/// An active set beyond MAX_REDUCED coordinates (three links and three
/// frictions: 33) is projected by the full projection: project_active returns
/// exactly what project returns, which is inside with the guarantee.
#[test]
fn an_active_set_beyond_max_reduced_falls_back_to_the_full_projection() {
    guarded(|| {
        let mut rng = Rng(91);
        for n in [3, 7] {
            let set = PseudoInertiaSet::new(n, E_FLOOR, M_FLOOR);
            let (h, gamma) = random_metric(&mut rng, set.params(), 5.0);
            let inside = random_inside(&mut rng, n);
            let mut p = inside.clone();
            for i in 0..3 {
                p[LP * i] *= -0.5;
                p[LP * n + i] = -0.5;
            }
            let v = set.violated(&p);
            let dims: usize = (0..n).map(|i| if v.link(i) { LP } else { 0 } + usize::from(v.friction(i))).sum();
            assert!(dims > MAX_REDUCED, "{dims} active coordinates");
            let start = set.interior_point();
            let full = run_project(&set, &p, &h, &start);
            let act = run_active(&set, &p, &gamma, &h, &start);
            let what = format!("n = {n}");
            let s = steps_of(&full, &what);
            assert!(s > 0);
            assert_eq!(steps_of(&act, &what), s);
            assert_eq!(act.x, full.x, "{what}: the fallback is the full projection");
            assert!(set.contains_strictly(&act.x));
            for q in points_of_the_set(&mut rng, n, &act.x) {
                assert_guarantee(&h, &p, &start, &act.x, &q, &what);
            }
            let (lam, _) = centring(&h, &gamma, &p, &act.x, n);
            assert!(lam <= 1e-5, "{what}: Newton decrement {lam:e} at the result");
        }
    });
}

/// When p violates only some constraints, project_active (reduced, Schur
/// complement) and project (full) solve different barrier problems; both are
/// strictly inside with the guarantee for every q of the set, and they agree to
/// within the bound the guarantee gives: with q = x* (the exact projection) and
/// `||p - x*|| <= ||p - x||`, `||x - x*||_H <= ||p - x||_H / sqrt 2` for each.
#[test]
fn the_reduced_and_the_full_projections_agree_within_the_guarantee() {
    guarded(|| {
        let mut rng = Rng(313);
        for n in [2, 7] {
            let set = PseudoInertiaSet::new(n, E_FLOOR, M_FLOOR);
            for how in [Outside::NegativeMass(n - 1), Outside::BrokenTriangle(0), Outside::NegativeFriction(n - 1), Outside::FarCom(1), Outside::Several] {
                let (h, gamma) = random_metric(&mut rng, set.params(), 6.0);
                let inside = random_inside(&mut rng, n);
                let p = make_outside(&mut rng, &inside, n, how);
                let start = random_inside(&mut rng, n);
                let what = format!("n = {n}, {how:?}");
                let full = run_project(&set, &p, &h, &start);
                let act = run_active(&set, &p, &gamma, &h, &start);
                assert!(steps_of(&full, &what) > 0 && steps_of(&act, &what) > 0);
                for o in [&full, &act] {
                    assert!(set.contains_strictly(&o.x), "{what}");
                    for q in points_of_the_set(&mut rng, n, &o.x) {
                        assert_guarantee(&h, &p, &start, &o.x, &q, &what);
                    }
                }
                let diff = norm_sq(&h, &(&full.x - &act.x)).sqrt();
                let bound = (norm_sq(&h, &(&p - &full.x)).sqrt() + norm_sq(&h, &(&p - &act.x)).sqrt()) / 2f64.sqrt();
                assert!(diff <= bound * (1.0 + 1e-6), "{what}: {diff:e} > {bound:e}");
            }
        }
    });
}

/// The start is only a warm start: any strictly feasible one is accepted, even
/// on the verge of the boundary (a friction of 1e-140 on any joint: near
/// f = 0 a Newton step of the barrier doubles f, so unaided Newton would need
/// ~465 steps to leave it, more than MAX_NEWTON_STEPS), with the same
/// guarantee; a start outside or on the boundary is refused.
#[test]
fn a_start_on_the_verge_of_the_boundary_is_accepted() {
    guarded(|| {
        let mut rng = Rng(4242);
        for n in [1, 2, 7] {
            let set = PseudoInertiaSet::new(n, E_FLOOR, M_FLOOR);
            for j in [0, n / 2, n - 1] {
                for case in 0..2 {
                    let (h, gamma) = random_metric(&mut rng, set.params(), 4.0);
                    let inside = random_inside(&mut rng, n);
                    let p = make_outside(&mut rng, &inside, n, Outside::NegativeMass(n - 1 - j));
                    let mut start = if case == 0 { random_inside(&mut rng, n) } else { set.interior_point() };
                    start[LP * n + j] = 1e-140;
                    assert!(set.contains_strictly(&start));
                    let what = format!("n = {n}, joint {j}, case {case}");
                    let o = run_project(&set, &p, &h, &start);
                    let s = steps_of(&o, &what);
                    assert!(s > 0 && s <= MAX_NEWTON_STEPS);
                    assert!(set.contains_strictly(&o.x), "{what}");
                    for q in points_of_the_set(&mut rng, n, &o.x) {
                        assert_guarantee(&h, &p, &start, &o.x, &q, &what);
                    }
                    let (lam, _) = centring(&h, &gamma, &p, &o.x, n);
                    assert!(lam <= 1e-5, "{what}: Newton decrement {lam:e} at the result");
                }
            }
            let (h, _) = random_metric(&mut rng, set.params(), 2.0);
            let p = random_inside(&mut rng, n);
            for bad in [Outside::NegativeMass(n - 1), Outside::NegativeFriction(n - 1)] {
                let start = make_outside(&mut rng, &p, n, bad);
                assert_eq!(run_project(&set, &p, &h, &start).result, Err(ProjectionFault::InfeasibleStart), "n = {n}, {bad:?}");
            }
            let mut edge = p.clone();
            edge[LP * n + n - 1] = 0.0;
            assert_eq!(run_project(&set, &p, &h, &edge).result, Err(ProjectionFault::InfeasibleStart), "n = {n}, friction 0");
        }
    });
}

/// The projection does not depend on the unit of mass: with masses, first and
/// second moments, frictions and the floors in a unit 2^20 times smaller or
/// larger (so every `J - E` is scaled by s) and the metric scaled by 1/s^2 (it
/// weighs squared parameters), the projection of s p from s start is s x, after
/// the same Newton steps: distances are unchanged, and the barrier changes by a
/// constant only. Binary factors keep every product exact, so the agreement is
/// to round-off (of the barrier's constant in the line search's comparisons).
/// (The one absolute scale of the method, a start's friction on the verge below
/// 1e-9 N m s, is far from every start here: frictions of 1e-2 to 1e1, times s.)
#[test]
fn the_projection_does_not_depend_on_the_unit_of_mass() {
    guarded(|| {
        let mut rng = Rng(8080);
        for n in [1, 2, 7] {
            let set = PseudoInertiaSet::new(n, E_FLOOR, M_FLOOR);
            for how in [Outside::NegativeMass(0), Outside::BrokenTriangle(n - 1), Outside::NegativeFriction(n / 2), Outside::Several] {
                let (h, _) = random_metric(&mut rng, set.params(), 4.0);
                let inside = random_inside(&mut rng, n);
                let p = make_outside(&mut rng, &inside, n, how);
                let start = random_inside(&mut rng, n);
                let what = format!("n = {n}, {how:?}");
                let base = run_project(&set, &p, &h, &start);
                let steps = steps_of(&base, &what);
                let moved = norm_sq(&h, &(&base.x - &p)).sqrt();
                for k in [-20, 20] {
                    let s = 2f64.powi(k);
                    let set_s = PseudoInertiaSet::new(n, E_FLOOR * s, M_FLOOR * s);
                    let o = run_project(&set_s, &(&p * s), &(&h / (s * s)), &(&start * s));
                    let what = format!("{what}, unit 2^{k}");
                    assert_eq!(steps_of(&o, &what), steps, "{what}: Newton steps");
                    assert!(set_s.contains_strictly(&o.x), "{what}");
                    let diff = norm_sq(&h, &(&o.x / s - &base.x)).sqrt();
                    assert!(diff <= 1e-9 * moved, "{what}: ||x_s / s - x||_H = {diff:e}, ||p - x||_H = {moved:e}");
                }
            }
        }
    });
}
