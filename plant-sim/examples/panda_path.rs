//! The desired task path of the Panda scenario, and the evidence that it is
//! trackable inside the joint limits with margin.
//!
//! Task point: the flange, the origin of `panda_link8` (tip link `panda_link8`,
//! offset [0, 0, 0]), 3-D position (m = 3, n = 7: 4 redundant joints), gravity
//! -9.81 z. Path, per axis i = 0, 1, 2 (base frame):
//!
//! ```text
//! x_d,i(t) = x0_i + a_i (sin(w_i t + p_i) - sin(p_i)),   x0 = x(q0)
//! ```
//!
//! with `w_i = k_i 2 pi / T` (integer harmonics k_i, so the path is closed with
//! period T). The check: track the path with damped-least-squares IK (the task
//! error of each Newton step clamped to 1 cm, damping lambda = 1e-4 m, iterated
//! to 1e-12 m at every tick) plus a null-space term that pulls each joint
//! towards the middle of its range (`qd_0 = -k_null (q - q_mid) / range^2`,
//! projected with `I - J+ J`), from q0 at rest, at 1 kHz, over 2 periods; the
//! joints are never clamped to their limits (the margin is what is measured).
//!
//! Run: `cargo run -p rtarm-plant-sim --example panda_path --release`
//! (`-- --scan` also prints the smallest joint margin of nearby alternatives).
//! Exit status 1 when a criterion fails. `plant-sim/tests/panda_path.rs` runs
//! the same check as a test.

use nalgebra::{Matrix3, Vector3};
use rtarm_model::chain::{Chain, JMat, JVec, PosJacobian};
use rtarm_model::urdf::chain_from_urdf_str;
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

/// The Panda's standard "ready" pose [0, -pi/4, 0, -3 pi/4, 0, pi/2, pi/4] (rad).
pub const Q0: [f64; 7] = [0.0, -FRAC_PI_4, 0.0, -3.0 * FRAC_PI_4, 0.0, FRAC_PI_2, FRAC_PI_4];
pub const BASE: &str = "panda_link0";
pub const TIP: &str = "panda_link8";
/// Task point in the tip link's frame (m).
pub const TASK_OFFSET_M: [f64; 3] = [0.0, 0.0, 0.0];
/// Period of the path (s).
pub const PERIOD_S: f64 = 15.0;
/// Integer harmonics k_i: w_i = k_i 2 pi / T.
pub const HARMONICS: [u32; 3] = [1, 1, 2];
/// a_i (m).
pub const AMPLITUDE_M: [f64; 3] = [0.10, 0.20, 0.08];
/// p_i (rad).
pub const PHASE_RAD: [f64; 3] = [-FRAC_PI_2, 0.0, -FRAC_PI_2];

/// Criteria.
pub const MIN_EXTENT_M: f64 = 0.3;
pub const MAX_SPEED_M_S: f64 = 0.2;
pub const MIN_MARGIN_RAD: f64 = 0.15;
pub const MAX_IK_ERROR_M: f64 = 1e-6;
pub const MAX_PERIOD_S: f64 = 30.0;

/// One 1 kHz tick.
pub const DT_S: f64 = 1e-3;
/// Gain of the null-space pull to mid-range (1/s, times range^2).
pub const K_NULL: f64 = 2.0;
const LAMBDA_M: f64 = 1e-4;
const STEP_CLAMP_M: f64 = 0.01;
const IK_TOL_M: f64 = 1e-12;

/// The path `x0 + a (sin(w t + p) - sin p)`, per axis.
#[derive(Debug, Clone, Copy)]
pub struct Path {
    pub x0: Vector3<f64>,
    pub a: Vector3<f64>,
    pub w: Vector3<f64>,
    pub p: Vector3<f64>,
    pub period_s: f64,
}

impl Path {
    pub fn new(x0: Vector3<f64>, a: [f64; 3], harmonics: [u32; 3], p: [f64; 3], period_s: f64) -> Self {
        let w = Vector3::from(harmonics.map(|k| k as f64 * 2.0 * PI / period_s));
        Path { x0, a: Vector3::from(a), w, p: Vector3::from(p), period_s }
    }

    pub fn position(&self, t: f64) -> Vector3<f64> {
        Vector3::from_fn(|i, _| self.x0[i] + self.a[i] * ((self.w[i] * t + self.p[i]).sin() - self.p[i].sin()))
    }

    pub fn velocity(&self, t: f64) -> Vector3<f64> {
        Vector3::from_fn(|i, _| self.a[i] * self.w[i] * (self.w[i] * t + self.p[i]).cos())
    }

    /// Max over one period of |xdot_d| (sampled every 1 ms).
    pub fn peak_speed(&self) -> f64 {
        let k = (self.period_s / DT_S).round() as usize;
        (0..k).map(|i| self.velocity(i as f64 * DT_S).norm()).fold(0.0, f64::max)
    }

    /// Max over pairs of points of the distance (2000 samples of one period).
    pub fn extent(&self) -> f64 {
        let pts: Vec<Vector3<f64>> = (0..2000).map(|i| self.position(i as f64 * self.period_s / 2000.0)).collect();
        let mut d: f64 = 0.0;
        for (i, a) in pts.iter().enumerate() {
            for b in &pts[i + 1..] {
                d = d.max((a - b).norm());
            }
        }
        d
    }

    /// |x_d(T) - x_d(0)| and |xdot_d(T) - xdot_d(0)|: zero for a closed path.
    pub fn closure(&self) -> f64 {
        (self.position(self.period_s) - self.position(0.0)).norm() + (self.velocity(self.period_s) - self.velocity(0.0)).norm()
    }
}

/// What the IK run found.
#[derive(Debug, Clone)]
pub struct Report {
    /// Per joint, min over the run of min(q - lower, upper - q) (rad).
    pub margin_rad: [f64; 7],
    /// When each joint's smallest margin occurred (s).
    pub margin_t_s: [f64; 7],
    /// q at the start and at the end of the run.
    pub q_end: [f64; 7],
    pub max_ik_error_m: f64,
    pub max_qd_rad_s: [f64; 7],
    /// min over the run of sqrt(det(J J^T)) (m^3).
    pub min_manipulability: f64,
    /// max |tau_i| of the inverse dynamics (gravity -9.81 z, URDF damping) along
    /// the IK motion, qd and qdd by central differences (N m).
    pub max_tau_nm: [f64; 7],
}

pub fn panda() -> Chain {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/robots/panda.urdf");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {path}: {e}"));
    chain_from_urdf_str(&text, BASE, TIP).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn jvec(q: &[f64; 7]) -> JVec {
    let mut v = JVec::zeros();
    v.rows_mut(0, 7).copy_from_slice(q);
    v
}

/// `J^T (J J^T + lambda^2 I)^-1`, 12 x 3 (zero past n).
fn dls(j: &PosJacobian, lambda: f64) -> nalgebra::SMatrix<f64, 12, 3> {
    let jjt: Matrix3<f64> = j * j.transpose() + Matrix3::identity() * (lambda * lambda);
    j.transpose() * jjt.try_inverse().expect("J J^T + lambda^2 I is invertible")
}

/// Newton-DLS iterations until |x_d - x(q)| < IK_TOL_M (at most 50).
fn solve(chain: &Chain, q: &mut JVec, target: &Vector3<f64>, off: &Vector3<f64>) -> f64 {
    for _ in 0..50 {
        let e = target - chain.point_position(q, off);
        if e.norm() < IK_TOL_M {
            break;
        }
        let e = if e.norm() > STEP_CLAMP_M { e * (STEP_CLAMP_M / e.norm()) } else { e };
        *q += dls(&chain.point_jacobian(q, off), LAMBDA_M) * e;
    }
    (target - chain.point_position(q, off)).norm()
}

/// Tracks `path` from `q0` for `periods` periods (see the module docs).
pub fn track(chain: &Chain, q0: &[f64; 7], path: &Path, periods: u32, k_null: f64) -> Report {
    let off = Vector3::from(TASK_OFFSET_M);
    let joints = chain.joints();
    let (lo, hi): (Vec<f64>, Vec<f64>) = joints.iter().map(|j| (j.lower, j.upper)).unzip();
    let mut q = jvec(q0);
    let mut rep = Report {
        margin_rad: [f64::INFINITY; 7],
        margin_t_s: [0.0; 7],
        q_end: [0.0; 7],
        max_ik_error_m: 0.0,
        max_qd_rad_s: [0.0; 7],
        min_manipulability: f64::INFINITY,
        max_tau_nm: [0.0; 7],
    };
    let mut q_prev2 = q;
    let ticks = (periods as f64 * path.period_s / DT_S).round() as usize;
    for k in 0..=ticks {
        let t = k as f64 * DT_S;
        let q_prev = q;
        if k > 0 {
            // Feed-forward along the path plus the null-space pull to mid-range.
            let jac = chain.point_jacobian(&q, &off);
            let jp = dls(&jac, 0.0);
            let null = JMat::identity() - jp * jac;
            let mut pull = JVec::zeros();
            for i in 0..7 {
                let range = hi[i] - lo[i];
                pull[i] = -k_null * (q[i] - 0.5 * (lo[i] + hi[i])) / (range * range);
            }
            q += (jp * path.velocity(t - 0.5 * DT_S) + null * pull) * DT_S;
        }
        let err = solve(chain, &mut q, &path.position(t), &off);
        rep.max_ik_error_m = rep.max_ik_error_m.max(err);
        let jac = chain.point_jacobian(&q, &off);
        rep.min_manipulability = rep.min_manipulability.min((jac * jac.transpose()).determinant().max(0.0).sqrt());
        for i in 0..7 {
            let m = (q[i] - lo[i]).min(hi[i] - q[i]);
            if m < rep.margin_rad[i] {
                rep.margin_rad[i] = m;
                rep.margin_t_s[i] = t;
            }
            if k > 0 {
                rep.max_qd_rad_s[i] = rep.max_qd_rad_s[i].max(((q[i] - q_prev[i]) / DT_S).abs());
            }
        }
        if k > 1 {
            let qd = (q - q_prev2) / (2.0 * DT_S);
            let qdd = (q - q_prev * 2.0 + q_prev2) / (DT_S * DT_S);
            let tau = chain.inverse_dynamics(&q_prev, &qd, &qdd);
            for i in 0..7 {
                rep.max_tau_nm[i] = rep.max_tau_nm[i].max(tau[i].abs());
            }
        }
        q_prev2 = q_prev;
    }
    for i in 0..7 {
        rep.q_end[i] = q[i];
    }
    rep
}

/// The chosen path on the Panda, from x(q0).
pub fn chosen(chain: &Chain) -> Path {
    let x0 = chain.point_position(&jvec(&Q0), &Vector3::from(TASK_OFFSET_M));
    Path::new(x0, AMPLITUDE_M, HARMONICS, PHASE_RAD, PERIOD_S)
}

/// Every criterion of the design, as (name, value, bound, passed).
pub fn criteria(path: &Path, rep: &Report) -> Vec<(&'static str, f64, f64, bool)> {
    let min_margin = rep.margin_rad.iter().copied().fold(f64::INFINITY, f64::min);
    vec![
        ("period (s) <=", path.period_s, MAX_PERIOD_S, path.period_s <= MAX_PERIOD_S),
        ("closure |x_d(T) - x_d(0)| + |v_d(T) - v_d(0)| <=", path.closure(), 1e-12, path.closure() <= 1e-12),
        ("extent (m) >=", path.extent(), MIN_EXTENT_M, path.extent() >= MIN_EXTENT_M),
        ("peak speed (m/s) <=", path.peak_speed(), MAX_SPEED_M_S, path.peak_speed() <= MAX_SPEED_M_S),
        ("smallest joint margin (rad) >=", min_margin, MIN_MARGIN_RAD, min_margin >= MIN_MARGIN_RAD),
        ("max IK position error (m) <", rep.max_ik_error_m, MAX_IK_ERROR_M, rep.max_ik_error_m < MAX_IK_ERROR_M),
    ]
}

#[allow(dead_code)]
fn main() {
    let chain = panda();
    let path = chosen(&chain);
    println!("Panda path: tip {TIP}, task offset {TASK_OFFSET_M:?} m, q0 = {Q0:?}");
    println!("x0 = x(q0) = [{:.6}, {:.6}, {:.6}] m", path.x0.x, path.x0.y, path.x0.z);
    println!(
        "a = {:?} m, w = [{:.6}, {:.6}, {:.6}] rad/s (harmonics {HARMONICS:?} of 2 pi / {PERIOD_S} s), p = [{:.6}, {:.6}, {:.6}] rad",
        AMPLITUDE_M, path.w.x, path.w.y, path.w.z, path.p.x, path.p.y, path.p.z
    );
    let v0 = path.velocity(0.0);
    println!("xdot_d(0) = [{:.4}, {:.4}, {:.4}] m/s (|.| = {:.4})", v0.x, v0.y, v0.z, v0.norm());
    let rep = track(&chain, &Q0, &path, 2, K_NULL);
    println!("IK over 2 periods ({} s) at 1 kHz, k_null = {K_NULL}:", 2.0 * PERIOD_S);
    for (i, j) in chain.joints().iter().enumerate() {
        println!(
            "  {}: limits [{:+.4}, {:+.4}], q0 {:+.4}, q(end) {:+.4}, smallest margin {:.4} rad at t = {:.3} s, max |qd| {:.3} rad/s (limit {}), max |tau| {:.2} N m (effort {})",
            j.name,
            j.lower,
            j.upper,
            Q0[i],
            rep.q_end[i],
            rep.margin_rad[i],
            rep.margin_t_s[i],
            rep.max_qd_rad_s[i],
            j.velocity,
            rep.max_tau_nm[i],
            j.effort
        );
    }
    println!("  min sqrt(det J J^T) = {:.4e} m^3, max IK error {:.3e} m", rep.min_manipulability, rep.max_ik_error_m);
    let mut ok = true;
    for (name, value, bound, pass) in criteria(&path, &rep) {
        println!("  {} {name} {bound:e}: {value:.6e}", if pass { "PASS" } else { "FAIL" });
        ok &= pass;
    }
    // Robustness: the same path without the null-space term (minimum-norm joint
    // motion) and with a 4x stronger one, over 4 periods.
    for k_null in [0.0, 4.0 * K_NULL] {
        let r = track(&chain, &Q0, &path, 4, k_null);
        let m: Vec<String> = r.margin_rad.iter().map(|m| format!("{m:.3}")).collect();
        println!("  k_null = {k_null}, 4 periods: smallest margins [{}] rad, max IK error {:.1e} m", m.join(", "), r.max_ik_error_m);
        ok &= r.margin_rad.iter().all(|&m| m >= MIN_MARGIN_RAD) && r.max_ik_error_m < MAX_IK_ERROR_M;
    }
    if std::env::args().any(|a| a == "--scan") {
        scan(&chain);
    }
    if !ok {
        std::process::exit(1);
    }
}

/// The smallest joint margin for alternatives around the chosen amplitudes.
#[allow(dead_code)]
fn scan(chain: &Chain) {
    println!("scan: a_x, a_y, a_z (m) -> extent, peak speed, smallest margin (joint), max IK error");
    let x0 = chosen(chain).x0;
    for ax in [0.05, 0.10, 0.15] {
        for ay in [0.15, 0.20, 0.25] {
            for az in [0.0, 0.06, 0.12] {
                let path = Path::new(x0, [ax, ay, az], HARMONICS, PHASE_RAD, PERIOD_S);
                let rep = track(chain, &Q0, &path, 2, K_NULL);
                let (j, m) = rep.margin_rad.iter().enumerate().fold((0, f64::INFINITY), |b, (i, &m)| if m < b.1 { (i, m) } else { b });
                println!(
                    "  {ax:.2} {ay:.2} {az:.2} -> {:.3} m, {:.3} m/s, {m:.3} rad (joint {}), {:.1e} m",
                    path.extent(),
                    path.peak_speed(),
                    j + 1,
                    rep.max_ik_error_m
                );
            }
        }
    }
}
