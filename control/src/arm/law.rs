//! The paper's law for n joints and an m-dimensional task, with gravity
//! (Eqs. 17-66 in general dimensions, controller-notes 10), on a
//! [`rtarm_model::chain::Chain`]: state in, torque out, no I/O, no allocation
//! in `step` (every buffer is sized in `new`).
//!
//! The same discrete-time realisation as the planar law (crate::controller,
//! docs/controller.md): the filters of Eq. (32) and of the general filtered
//! regressor (controller-notes 10) are integrated exactly for a torque held
//! over the period and a regressor-filter input interpolated linearly; the
//! least-squares update (46)-(48) runs as recursive least squares
//! (Gamma and Gamma^-1 both kept); the projection of Remark 4 keeps every
//! link's pseudo-inertia above a margin (super::consistent); phi_hat_dot is
//! the difference quotient of the projected estimate (controller-notes 6).

use super::config::{ArmLawConfig, Prior, SubtaskConfig, Uncertainty};
use super::consistent::{PseudoInertiaSet, Workspace};
use super::subtask::Limits;
use crate::controller::ControlFault;
use nalgebra::{Cholesky, DMatrix, DVector, SMatrix, Vector3};
use rtarm_model::chain::{Chain, JMat, JVec, ParamVec, Regressor, LINK_PARAMS, MAX_JOINTS};

/// 3 x MAX_JOINTS: a task Jacobian with zero rows past m.
type TaskJac = SMatrix<f64, 3, MAX_JOINTS>;
/// MAX_JOINTS x 3: its pseudo-inverse.
type TaskJacT = SMatrix<f64, MAX_JOINTS, 3>;

/// Measured state of an n-joint arm (entries past n, m are zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmStateN {
    pub q: JVec,
    pub qd: JVec,
    /// Task coordinates (measured, Section 2), zero past m.
    pub x: Vector3<f64>,
    pub x_dot: Vector3<f64>,
}

/// Per-tick signals (no allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmTelemetry {
    pub t_s: f64,
    pub x_d: Vector3<f64>,
    /// e = x_d - x, Eq. (17).
    pub e: Vector3<f64>,
    pub beta: f64,
    pub y_a: f64,
    /// z, Eq. (33).
    pub z: JVec,
    /// y = r - J z / alpha, Eq. (41).
    pub y: Vector3<f64>,
    /// p, Eq. (52).
    pub p: JVec,
    pub projection_active: bool,
    pub projection_newton_steps: u32,
}

/// The general controller.
#[derive(Debug, Clone)]
pub struct ArmController {
    cfg: ArmLawConfig,
    chain: Chain,
    n: usize,
    m: usize,
    p: usize,
    offset: Vector3<f64>,
    limits: Limits,
    set: PseudoInertiaSet,
    period_s: f64,
    reach_m: f64,
    anchored: bool,
    start: Vector3<f64>,
    t0_s: f64,
    t_prev_s: f64,
    filters_fresh: bool,
    p_filter: DMatrix<f64>,
    p_input: DMatrix<f64>,
    p_input_prev: DMatrix<f64>,
    y_f: DMatrix<f64>,
    tau_f: JVec,
    tau_prev: JVec,
    pi_hat: DVector<f64>,
    pi_next: DVector<f64>,
    pi_dot: DVector<f64>,
    gamma: DMatrix<f64>,
    gamma_inv: DMatrix<f64>,
    /// W = M_hat^-1 Y_f (n x p), the regressor of Eqs. (46)-(47).
    w: DMatrix<f64>,
    /// G^T = W Gamma (n x p) and K^T = S^-1 G^T (the RLS gain, transposed).
    gt: DMatrix<f64>,
    kt: DMatrix<f64>,
    /// W^T and K (p x n): the same numbers as W and K^T, laid out for contiguous columns.
    wt: DMatrix<f64>,
    k: DMatrix<f64>,
    zn: DVector<f64>,
    yv: DVector<f64>,
    ws: Workspace,
}

/// Column of the full (MAX_PARAMS) layout of compact parameter c.
#[inline]
fn full_col(n: usize, c: usize) -> usize {
    if c < LINK_PARAMS * n {
        c
    } else {
        LINK_PARAMS * MAX_JOINTS + (c - LINK_PARAMS * n)
    }
}

fn gamma0_diag(u: &Uncertainty, k: usize) -> f64 {
    let s = match k {
        0 => u.mass_kg,
        1..=3 => u.first_moment_kgm,
        _ => u.inertia_kgm2,
    };
    s * s
}

/// Cholesky of the n x n block of a padded matrix (identity past n).
fn chol_n(a: &JMat, n: usize) -> Option<Cholesky<f64, nalgebra::Const<MAX_JOINTS>>> {
    let mut m = *a;
    for i in n..MAX_JOINTS {
        m[(i, i)] = 1.0;
    }
    Cholesky::new(m)
}

impl ArmController {
    /// Builds the law for the arm `chain` (the controller's model: kinematics,
    /// gravity, nominal parameters). Limits are the chain's joints' unless
    /// `limits` overrides them.
    pub fn new(cfg: ArmLawConfig, chain: Chain, limits: Option<(&[f64], &[f64])>) -> Result<Self, crate::Error> {
        let n = chain.n();
        let (lo, hi): (Vec<f64>, Vec<f64>) = match limits {
            Some((l, u)) => (l.to_vec(), u.to_vec()),
            None => chain.joints().iter().map(|j| (j.lower, j.upper)).unzip(),
        };
        cfg.validate(n, &lo, &hi)?;
        let m = cfg.task.kind.dims();
        let p = (LINK_PARAMS + 1) * n;
        let scale = match cfg.subtask {
            SubtaskConfig::JointLimits { scale } => scale,
            SubtaskConfig::Manipulability | SubtaskConfig::None => super::config::LimitScale::HalfRange,
        };
        let limits = Limits::new(n, &lo, &hi, scale);
        let e = &cfg.estimator;
        let set = PseudoInertiaSet::new(n, e.second_moment_floor_kgm2, e.mass_floor_kg);
        // Gamma(t0) = diag(sigma^2) (controller-notes 10: the uncertainty of the prior).
        let mut g0 = DVector::zeros(p);
        for i in 0..n {
            let u = e.links.iter().find(|l| l.link == i + 1).map(|l| l.uncertainty).unwrap_or(e.uncertainty);
            for k in 0..LINK_PARAMS {
                g0[LINK_PARAMS * i + k] = gamma0_diag(&u, k);
            }
            g0[LINK_PARAMS * n + i] = u.friction_nms * u.friction_nms;
        }
        let gamma = DMatrix::from_diagonal(&g0);
        let gamma_inv = DMatrix::from_diagonal(&g0.map(|v| 1.0 / v));
        let full = chain.params();
        let prior = match e.prior {
            Prior::Zero => DVector::zeros(p),
            Prior::Model => DVector::from_fn(p, |c, _| full[full_col(n, c)]),
        };
        let mut ws = Workspace::new(p);
        let pi_hat = if set.contains_strictly(&prior) {
            prior
        } else {
            // Remark 4: bring the prior into the set, in the metric Gamma(t0)^-1.
            set.project(&prior, &gamma_inv, &set.interior_point(), &mut ws).map_err(ControlFault::Projection)?;
            ws.x.clone()
        };
        let reach_m = chain.joints().iter().map(|j| j.x_tree.translation.vector.norm()).sum::<f64>()
            + (chain.tip_offset().translation.vector + Vector3::from(cfg.task.offset_m)).norm();
        Ok(ArmController {
            n,
            m,
            p,
            offset: Vector3::from(cfg.task.offset_m),
            limits,
            set,
            period_s: cfg.period_s(),
            reach_m,
            anchored: false,
            start: Vector3::zeros(),
            t0_s: 0.0,
            t_prev_s: 0.0,
            filters_fresh: true,
            p_filter: DMatrix::zeros(n, p),
            p_input: DMatrix::zeros(n, p),
            p_input_prev: DMatrix::zeros(n, p),
            y_f: DMatrix::zeros(n, p),
            tau_f: JVec::zeros(),
            tau_prev: JVec::zeros(),
            pi_next: pi_hat.clone(),
            pi_dot: DVector::zeros(p),
            pi_hat,
            gamma,
            gamma_inv,
            w: DMatrix::zeros(n, p),
            gt: DMatrix::zeros(n, p),
            kt: DMatrix::zeros(n, p),
            wt: DMatrix::zeros(p, n),
            k: DMatrix::zeros(p, n),
            zn: DVector::zeros(n),
            yv: DVector::zeros(n),
            ws,
            chain,
            cfg,
        })
    }

    pub fn config(&self) -> &ArmLawConfig {
        &self.cfg
    }
    pub fn chain(&self) -> &Chain {
        &self.chain
    }
    pub fn limits(&self) -> &Limits {
        &self.limits
    }
    pub fn consistent_set(&self) -> &PseudoInertiaSet {
        &self.set
    }
    /// The estimate in the compact layout (p = 11 n).
    pub fn pi_hat(&self) -> &DVector<f64> {
        &self.pi_hat
    }
    /// The estimate in the chain's layout ([`Chain::params`]).
    pub fn pi_hat_full(&self) -> ParamVec {
        self.expand(&self.pi_hat)
    }
    /// Compact vector of a full-layout parameter vector.
    pub fn compact(&self, full: &ParamVec) -> DVector<f64> {
        DVector::from_fn(self.p, |c, _| full[full_col(self.n, c)])
    }
    pub fn gamma_inv(&self) -> &DMatrix<f64> {
        &self.gamma_inv
    }
    pub fn gamma(&self) -> &DMatrix<f64> {
        &self.gamma
    }
    /// W = M_hat^-1 Y_f of the last tick (n x p, compact columns).
    pub fn last_regressor(&self) -> &DMatrix<f64> {
        &self.w
    }
    /// The filtered torque tau_f of the last tick (Eq. 32).
    pub fn tau_f(&self) -> &JVec {
        &self.tau_f
    }

    fn expand(&self, c: &DVector<f64>) -> ParamVec {
        let mut f = ParamVec::zeros();
        for k in 0..self.p {
            f[full_col(self.n, k)] = c[k];
        }
        f
    }

    /// x_d, xdot_d, xddot_d at time t since t0.
    fn path(&self, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let tr = &self.cfg.trajectory;
        let (mut x, mut v, mut a) = (self.start, Vector3::zeros(), Vector3::zeros());
        for i in 0..self.m {
            let (amp, w, ph) = (tr.amplitude_m[i], tr.omega_rad_s[i], tr.phase_rad[i]);
            let (s, c) = (w * t + ph).sin_cos();
            x[i] += amp * (s - ph.sin());
            v[i] = amp * w * c;
            a[i] = -amp * w * w * s;
        }
        (x, v, a)
    }

    /// The task Jacobian's manipulability `beta = sqrt(det(J J^T))` (Remark 7) and
    /// its gradient, `d beta / d q_k = beta tr((J J^T)^-1 J (dJ/dq_k)^T)`; `None`
    /// at a singularity.
    pub fn manipulability(&self, q: &JVec) -> Option<(f64, JVec)> {
        let m = self.m;
        let j3 = self.chain.point_jacobian(q, &self.offset);
        let dj = self.chain.point_jacobian_derivatives(q, &self.offset);
        let mut j = TaskJac::zeros();
        for r in 0..m {
            j.set_row(r, &j3.row(r));
        }
        let mut a = j * j.transpose();
        for r in m..3 {
            a[(r, r)] = 1.0;
        }
        let det = a.determinant();
        if !(det > 0.0) {
            return None;
        }
        let beta = det.sqrt();
        let mut a_inv = a.try_inverse()?;
        for r in m..3 {
            a_inv[(r, r)] = 0.0;
        }
        let b = a_inv * j;
        let mut grad = JVec::zeros();
        for k in 0..self.n {
            let mut acc = 0.0;
            for r in 0..m {
                for c in 0..self.n {
                    acc += b[(r, c)] * dj[k][(r, c)];
                }
            }
            grad[k] = beta * acc;
        }
        Some((beta, grad))
    }

    /// Tells the law which torque was applied over the coming period
    /// (after shaping): tau_f of Eq. (32) must be that of the applied torque.
    pub fn set_applied_torque(&mut self, tau: JVec) {
        self.tau_prev = tau;
    }

    fn check_finite(&self, s: &ArmStateN) -> Result<(), ControlFault> {
        if !s.q.iter().all(|v| v.is_finite()) {
            return Err(ControlFault::NonFiniteState("theta"));
        }
        if !s.qd.iter().all(|v| v.is_finite()) {
            return Err(ControlFault::NonFiniteState("theta_dot"));
        }
        if !s.x.iter().all(|v| v.is_finite()) {
            return Err(ControlFault::NonFiniteState("x"));
        }
        if !s.x_dot.iter().all(|v| v.is_finite()) {
            return Err(ControlFault::NonFiniteState("x_dot"));
        }
        Ok(())
    }

    fn compact_rows(&self, src: &Regressor, dst: &mut DMatrix<f64>, scale: f64) {
        for c in 0..self.p {
            let fc = full_col(self.n, c);
            for r in 0..self.n {
                dst[(r, c)] = scale * src[(r, fc)];
            }
        }
    }

    /// One control tick at run time `t_s` with the measured `state`.
    pub fn step(&mut self, t_s: f64, state: &ArmStateN) -> Result<(JVec, ArmTelemetry), ControlFault> {
        self.check_finite(state)?;
        if !t_s.is_finite() {
            return Err(ControlFault::TimeNotAdvancing);
        }
        let g = self.cfg.gains;
        let alpha = g.alpha;
        let (n, m, p) = (self.n, self.m, self.p);
        let (q, qd) = (&state.q, &state.qd);

        // Filtered regressor, controller-notes 10: Y_f = alpha Y_p + P,
        // Pdot = -alpha P + alpha (Y_h - alpha Y_p), P(t0) = -alpha Y_p(t0).
        let yp = self.chain.momentum_regressor(q, qd);
        let yh = self.chain.h_regressor(q, qd);
        for c in 0..p {
            let fc = full_col(n, c);
            for r in 0..n {
                self.p_input[(r, c)] = alpha * (yh[(r, fc)] - alpha * yp[(r, fc)]);
            }
        }
        if !self.anchored {
            self.t0_s = t_s;
            self.start = state.x;
            self.anchored = true;
        }
        let mut y_f = std::mem::take(&mut self.y_f);
        self.compact_rows(&yp, &mut y_f, alpha);
        if self.filters_fresh {
            // Y_f(t0) = 0 and tau_f(t0) = 0 (Eqs. 31, 32).
            self.p_filter.copy_from(&y_f);
            self.p_filter.neg_mut();
            self.tau_f = JVec::zeros();
            self.filters_fresh = false;
        } else {
            let dt = t_s - self.t_prev_s;
            if !(dt > 0.0 && dt.is_finite()) {
                self.y_f = y_f;
                return Err(ControlFault::TimeNotAdvancing);
            }
            let decay = (-alpha * dt).exp();
            // Exact for an input linear between ticks (crate::controller).
            let c0 = (1.0 - decay) / alpha;
            let c1 = 1.0 / alpha - (1.0 - decay) / (alpha * alpha * dt);
            let (a_prev, a_now) = (c0 - c1, c1);
            for ((pf, &u0), &u1) in self.p_filter.iter_mut().zip(self.p_input_prev.iter()).zip(self.p_input.iter()) {
                *pf = *pf * decay + u0 * a_prev + u1 * a_now;
            }
            // Eq. (32), tau held over the period: exact.
            self.tau_f = self.tau_f * decay + self.tau_prev * (1.0 - decay);
        }
        y_f += &self.p_filter;
        self.y_f = y_f;

        // M_hat and z, Eqs. (22), (33).
        let pi_full = self.expand(&self.pi_hat);
        let m_hat = self.chain.mass_matrix_of(q, &pi_full);
        let m_chol = chol_n(&m_hat, n).ok_or(ControlFault::SingularInertiaEstimate)?;
        // Y_f phi_hat (gemv into a buffer sized in `new`: no allocation).
        self.yv.gemv(1.0, &self.y_f, &self.pi_hat, 0.0);
        let mut yfp = JVec::zeros();
        for r in 0..n {
            yfp[r] = self.yv[r];
        }
        let z: JVec = m_chol.solve(&(self.tau_f - yfp));
        // W = M_hat^-1 Y_f, with M_hat^-1 formed once (n x n).
        let m_inv = m_chol.inverse();
        for c in 0..p {
            let col = self.y_f.column(c);
            for r in 0..n {
                let mut acc = 0.0;
                for k in 0..n {
                    acc += m_inv[(r, k)] * col[k];
                }
                self.w[(r, c)] = acc;
            }
        }

        // Least squares, Eqs. (46)-(48), as recursive least squares over one
        // period: Gamma+^-1 = Gamma^-1 + T W^T W (Eq. 47, information form);
        // Gamma+ = Gamma - K G^T with G = Gamma W^T, S = I/T + W G, K = G S^-1;
        // psi+ = psi + T Gamma+ W^T z = psi + K z (Eq. 46 with Gamma+).
        let t_step = self.period_s;
        let (mut projection_active, mut projection_newton_steps) = (false, 0);
        if self.cfg.estimator.adapt {
            // W^T (p x n, column r = row r of W, contiguous), then G^T = W Gamma with
            // G^T[r, c] = <W^T[:, r], Gamma[:, c]>: contiguous dot products of length p
            // (gemm would allocate packing buffers).
            {
                let (w, wt) = (self.w.as_slice(), self.wt.as_mut_slice());
                for c in 0..p {
                    for r in 0..n {
                        wt[r * p + c] = w[c * n + r];
                    }
                }
                let (wt, gam, gt) = (self.wt.as_slice(), self.gamma.as_slice(), self.gt.as_mut_slice());
                for c in 0..p {
                    let gc = &gam[c * p..(c + 1) * p];
                    for r in 0..n {
                        gt[c * n + r] = dot(&wt[r * p..(r + 1) * p], gc);
                    }
                }
            }
            let mut s = JMat::zeros();
            for r in 0..n {
                for c in 0..n {
                    s[(r, c)] = self.gt.row(r).dot(&self.w.row(c));
                }
                s[(r, r)] += 1.0 / t_step;
            }
            let s = (s + s.transpose()) * 0.5;
            let s_inv = chol_n(&s, n).ok_or(ControlFault::InformationNotPositiveDefinite)?.inverse();
            // K^T = S^-1 G^T.
            for c in 0..p {
                let col = self.gt.column(c);
                for r in 0..n {
                    let mut acc = 0.0;
                    for k in 0..n {
                        acc += s_inv[(r, k)] * col[k];
                    }
                    self.kt[(r, c)] = acc;
                }
            }
            for r in 0..n {
                self.zn[r] = z[r];
            }
            self.pi_next.copy_from(&self.pi_hat);
            self.pi_next.gemv_tr(1.0, &self.kt, &self.zn, 1.0);
            // Gamma -= K G^T (= G S^-1 G^T, symmetric) and Gamma^-1 += T W^T W, column by
            // column on the upper triangle as axpys over contiguous columns of K (p x n) and
            // W^T, then mirrored, so both stay exactly symmetric.
            {
                let (kt, k) = (self.kt.as_slice(), self.k.as_mut_slice());
                for c in 0..p {
                    for r in 0..n {
                        k[r * p + c] = kt[c * n + r];
                    }
                }
                let (k, gt, w, wt) = (self.k.as_slice(), self.gt.as_slice(), self.w.as_slice(), self.wt.as_slice());
                let (gam, ginv) = (self.gamma.as_mut_slice(), self.gamma_inv.as_mut_slice());
                for j in 0..p {
                    let (gcol, icol) = (&mut gam[j * p..j * p + j + 1], &mut ginv[j * p..j * p + j + 1]);
                    for r in 0..n {
                        let (g, wv) = (gt[j * n + r], t_step * w[j * n + r]);
                        for (x, &kv) in gcol.iter_mut().zip(&k[r * p..r * p + j + 1]) {
                            *x -= kv * g;
                        }
                        for (x, &wr) in icol.iter_mut().zip(&wt[r * p..r * p + j + 1]) {
                            *x += wr * wv;
                        }
                    }
                }
                for j in 0..p {
                    for i in 0..j {
                        gam[i * p + j] = gam[j * p + i];
                        ginv[i * p + j] = ginv[j * p + i];
                    }
                }
            }
            // Remark 4: projection onto the consistent set in the metric Gamma^-1.
            if !self.set.contains_strictly(&self.pi_next) {
                let steps = self.project()?;
                self.pi_next.copy_from(&self.ws.x);
                projection_active = true;
                projection_newton_steps = steps;
            }
            // phi_hat_dot as the difference quotient (controller-notes 6).
            self.pi_dot.copy_from(&self.pi_next);
            self.pi_dot -= &self.pi_hat;
            self.pi_dot /= t_step;
        } else {
            self.pi_next.copy_from(&self.pi_hat);
            self.pi_dot.fill(0.0);
        }

        // Kinematics, Eqs. (4)-(16): J, Jdot (rows past m zero), J+, I - J+J, J_phi.
        let j3 = self.chain.point_jacobian(q, &self.offset);
        let jd3 = self.chain.point_jacobian_dot(q, qd, &self.offset);
        let mut j = TaskJac::zeros();
        let mut jd = TaskJac::zeros();
        for r in 0..m {
            j.set_row(r, &j3.row(r));
            jd.set_row(r, &jd3.row(r));
        }
        let mut jjt = j * j.transpose();
        for r in m..3 {
            jjt[(r, r)] = 1.0;
        }
        // Remark 2: det(J J^T) away from zero (the reach^(2m) scale makes it unitless).
        if !(jjt.determinant() > 1e-12 * self.reach_m.powi(2 * m as i32)) {
            return Err(ControlFault::KinematicSingularity);
        }
        let mut jjt_inv = jjt.try_inverse().ok_or(ControlFault::KinematicSingularity)?;
        for r in m..3 {
            jjt_inv[(r, r)] = 0.0;
        }
        let j_pinv: TaskJacT = j.transpose() * jjt_inv;
        let jjt_dot = jd * j.transpose() + j * jd.transpose();
        let j_pinv_dot: TaskJacT = jd.transpose() * jjt_inv - j.transpose() * jjt_inv * jjt_dot * jjt_inv;
        let pj: JMat = j_pinv * j;
        let mut null = -pj;
        for i in 0..n {
            null[(i, i)] += 1.0;
        }
        // Eq. (14).
        let j_phi: JMat = j_pinv_dot * j + j_pinv * jd * pj;

        // Sub-task, Eqs. (56)-(60).
        let (beta, y_a, g_vec, g_dot) = match self.cfg.subtask {
            SubtaskConfig::JointLimits { .. } => {
                let st = self.limits.subtask(q, g.k_y);
                let gv: JVec = st.j_s * (-g.k_s * st.y_a);
                let gd: JVec = (st.hess_y_a * qd * st.y_a + st.j_s * st.j_s.dot(qd)) * (-g.k_s);
                (st.beta, st.y_a, gv, gd)
            }
            SubtaskConfig::Manipulability => {
                // Remark 7: beta = sqrt(det(J J^T)); y_a = exp(-k_y beta) (Eq. 56),
                // J_s^T = -k_y y_a grad beta (Eq. 58). d/dt J_s^T = H_ya qd with
                // H_ya qd = k_y^2 y_a grad beta (grad beta . qd) - k_y y_a (H_beta qd),
                // H_beta qd by central differences of the analytic gradient along qd.
                let (beta, gb) = self.manipulability(q).ok_or(ControlFault::KinematicSingularity)?;
                let speed = qd.norm();
                let h_qd = if speed > 0.0 {
                    let h = 1e-6 / speed;
                    let (_, gp) = self.manipulability(&(q + qd * h)).ok_or(ControlFault::KinematicSingularity)?;
                    let (_, gm) = self.manipulability(&(q - qd * h)).ok_or(ControlFault::KinematicSingularity)?;
                    (gp - gm) / (2.0 * h)
                } else {
                    JVec::zeros()
                };
                let y_a = (-g.k_y * beta).exp();
                let j_s = gb * (-g.k_y * y_a);
                let hya_qd = gb * (g.k_y * g.k_y * y_a * gb.dot(qd)) - h_qd * (g.k_y * y_a);
                let gv: JVec = j_s * (-g.k_s * y_a);
                let gd: JVec = (hya_qd * y_a + j_s * j_s.dot(qd)) * (-g.k_s);
                (beta, y_a, gv, gd)
            }
            SubtaskConfig::None => (0.0, 1.0, JVec::zeros(), JVec::zeros()),
        };
        // Eqs. (49), (52).
        let e_dot_n: JVec = null * (g_vec - qd);
        let p_vec: JVec = e_dot_n - null * z / alpha;
        // Eq. (54), sign of the J_phi term corrected (controller-notes 5).
        let phi_n: JVec = null * (g_dot + p_vec * g.k_n + z) - j_phi * (g_vec - qd - z / alpha);

        // Task space, Eqs. (17), (27), (37), (41), (43).
        let (x_d, x_d_dot, x_d_ddot) = self.path(t_s - self.t0_s);
        let e = x_d - state.x;
        let e_dot = x_d_dot - state.x_dot;
        let r = e_dot + e * g.sigma1;
        let jz: Vector3<f64> = j * z;
        let y = r - jz / alpha;
        // Eq. (43) with J z (controller-notes 4).
        let u_aux = jz * (1.0 - g.sigma2 / alpha) - jd * z / alpha;
        // Eq. (27).
        let u1 = x_d_ddot + e_dot * g.k_v() + e * g.k_p() - jd * qd + u_aux;
        // Eq. (35) with phi_hat_dot (controller-notes 3): u2 = (Y_f phi_hat_dot + Mhat_dot z)/alpha,
        // Mhat_dot = dM/dt(q, qd; phi_hat) + M(q, phi_hat_dot).
        let pi_dot_full = self.expand(&self.pi_dot);
        let m_hat_dot = self.chain.mass_matrix_dot_of(q, qd, &pi_full) + self.chain.mass_matrix_of(q, &pi_dot_full);
        self.yv.gemv(1.0, &self.y_f, &self.pi_dot, 0.0);
        let mut yf_pd = JVec::zeros();
        for r in 0..n {
            yf_pd[r] = self.yv[r];
        }
        let u2: JVec = (yf_pd + m_hat_dot * z) / alpha;
        // Eq. (26): tau = M_hat (J+ u1 + phi_N) + N_hat + u2, with N_hat = C qd + g + F qd at phi_hat.
        let n_hat = self.chain.nonlinear_of(q, qd, &pi_full);
        let tau: JVec = m_hat * (j_pinv * u1 + phi_n) + n_hat + u2;
        if !tau.iter().all(|v| v.is_finite()) {
            return Err(ControlFault::NonFiniteTorque);
        }

        std::mem::swap(&mut self.pi_hat, &mut self.pi_next);
        std::mem::swap(&mut self.p_input_prev, &mut self.p_input);
        self.tau_prev = tau;
        self.t_prev_s = t_s;
        Ok((
            tau,
            ArmTelemetry {
                t_s,
                x_d,
                e,
                beta,
                y_a,
                z,
                y,
                p: p_vec,
                projection_active,
                projection_newton_steps,
            },
        ))
    }
}

impl ArmController {
    /// Remark 4: the least-squares step `pi_next` onto the consistent set in the
    /// metric Gamma^-1, into `ws.x`. First on the constraints it violates only
    /// (super::consistent::PseudoInertiaSet::project_reduced, a projection of a
    /// few links' ten parameters); when the lifted result violates another
    /// constraint, again with that one added; the full projection when the
    /// active set outgrows the reduced one.
    fn project(&mut self) -> Result<u32, ControlFault> {
        self.set.project_active(&self.pi_next, &self.gamma, &self.gamma_inv, &self.pi_hat, &mut self.ws).map_err(ControlFault::Projection)
    }
}

/// <a, b> with four partial sums (independent accumulators the compiler can vectorise).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}
