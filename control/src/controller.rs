//! The adaptive task-space controller of Eqs. (17)-(66) as a plain struct:
//! state in, torque out, time passed in; no I/O, no allocation, no logging.
//!
//! Discrete-time realisation (docs/controller.md has the reasoning):
//! * the filters of Eq. (32) and Appendix B (controller-notes 2) are integrated
//!   exactly: tau is held constant over a period (zero-order hold), so Eq. (32)
//!   has an exact discrete form; the regressor filter's input is interpolated
//!   linearly between ticks (first-order hold);
//! * the least-squares update (46)-(48) runs in information form in the
//!   link-data coordinates psi (phi = L psi) and is followed by the projection
//!   of Remark 4 onto the physically consistent set in the metric Gamma^-1;
//! * phi_hat_dot for u2 (controller-notes 3) is the difference quotient of the
//!   projected estimate over the period.

use crate::config::{ControllerConfig, Gamma0};
use crate::projection::{ConsistentSet, ProjectionFault};
use crate::resync::{Blend, OnResync, ResyncRefusal};
use crate::trajectory::Trajectory;
use nalgebra::Cholesky;
use rtarm_model::{
    dynamics::Basis, MatN, MatNP, MatNQ, MatPQ, MatQ, ParamMap, VecM, VecN, VecP, VecQ,
};

/// Measured state of the arm at one tick (what the plant or a driver reports).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    pub theta: VecN,
    pub theta_dot: VecN,
    /// Task-space position, measured (Section 2: x, xdot, theta, thetadot measurable).
    pub x: VecM,
    pub x_dot: VecM,
}

/// Why a tick could not produce a torque. The caller commands the safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ControlFault {
    #[error("state field {0} is not finite")]
    NonFiniteState(&'static str),
    #[error("time stamp does not advance (dt <= 0 or not finite)")]
    TimeNotAdvancing,
    #[error("arm is at a kinematic singularity (det J J^T too small, Remark 2)")]
    KinematicSingularity,
    #[error("estimated inertia matrix M_hat is not positive definite")]
    SingularInertiaEstimate,
    #[error("least-squares information matrix is not positive definite")]
    InformationNotPositiveDefinite,
    #[error("parameter projection failed: {0}")]
    Projection(ProjectionFault),
    #[error("computed torque is not finite")]
    NonFiniteTorque,
    #[error("the law demanded more than safety.demand-factor x safety.torque-max-nm for safety.demand-ticks consecutive ticks")]
    TorqueDemand,
}

impl ControlFault {
    /// Stable number of the fault kind, sent on the wire as `Telemetry::fault_detail`.
    pub fn code(&self) -> u32 {
        match self {
            ControlFault::NonFiniteState(_) => 1,
            ControlFault::TimeNotAdvancing => 2,
            ControlFault::KinematicSingularity => 3,
            ControlFault::SingularInertiaEstimate => 4,
            ControlFault::InformationNotPositiveDefinite => 5,
            ControlFault::Projection(ProjectionFault::InfeasibleStart) => 6,
            ControlFault::Projection(ProjectionFault::NotPositiveDefinite) => 7,
            ControlFault::Projection(ProjectionFault::NoConvergence) => 8,
            ControlFault::NonFiniteTorque => 9,
            ControlFault::TorqueDemand => 10,
        }
    }

    /// Every kind, in code order (`ALL[i].code() == i + 1`); a non-finite state
    /// field stands without its name, which the code does not carry.
    pub const ALL: [ControlFault; 10] = [
        ControlFault::NonFiniteState("(see the controller log)"),
        ControlFault::TimeNotAdvancing,
        ControlFault::KinematicSingularity,
        ControlFault::SingularInertiaEstimate,
        ControlFault::InformationNotPositiveDefinite,
        ControlFault::Projection(ProjectionFault::InfeasibleStart),
        ControlFault::Projection(ProjectionFault::NotPositiveDefinite),
        ControlFault::Projection(ProjectionFault::NoConvergence),
        ControlFault::NonFiniteTorque,
        ControlFault::TorqueDemand,
    ];

    /// The fault of a [`ControlFault::code`].
    pub fn from_code(code: u32) -> Option<ControlFault> {
        let i = usize::try_from(code).ok()?.checked_sub(1)?;
        ControlFault::ALL.get(i).copied()
    }
}

/// Per-tick signals for telemetry and tests (cheap to fill; no allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Telemetry {
    pub t_s: f64,
    pub x_d: VecM,
    /// e = x_d - x, Eq. (17).
    pub e: VecM,
    pub beta: f64,
    pub y_a: f64,
    /// Prediction error z, Eq. (33).
    pub z: VecN,
    /// y = r - (1/alpha) J z, Eq. (41).
    pub y: VecM,
    /// p = edot_N - (1/alpha) (I - J+J) z, Eq. (52).
    pub p: VecN,
    /// phi_hat used at this tick.
    pub phi_hat: VecP,
    /// Whether the projection of Remark 4 changed the least-squares step of this tick.
    pub projection_active: bool,
    pub projection_newton_steps: u32,
}

/// Output of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    pub tau: VecN,
    pub telemetry: Telemetry,
}

/// The controller.
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    map: ParamMap,
    set: ConsistentSet,
    period_s: f64,
    /// The desired path, anchored once per run at its first tick (t0_s); a
    /// re-sync keeps it (crate::resync).
    trajectory: Option<Trajectory>,
    /// The transition back to the path after the last re-sync, while it lasts.
    blend: Option<Blend>,
    /// The filters start afresh at the next tick (the first, or after a re-sync).
    filters_fresh: bool,
    // Filter states.
    t0_s: f64,
    t_prev_s: f64,
    /// P of Appendix B for general alpha (controller-notes 2), one column per parameter.
    p_filter: MatNP,
    /// The filter input alpha (A - Bdot thetadot - alpha M_j thetadot) at the previous tick.
    p_input_prev: MatNP,
    /// tau_f of Eq. (32) and the torque held since the previous tick.
    tau_f: VecN,
    tau_prev: VecN,
    // Estimator states (link-data coordinates).
    gamma_inv: MatQ,
    psi_hat: VecQ,
    /// W = M_hat^-1 Y_f L of the last tick: the regressor the estimator used (Eq. 46).
    w_last: MatNQ,
}

impl Controller {
    /// Builds the controller; the initial estimate is projected into the consistent set.
    pub fn new(cfg: ControllerConfig) -> Result<Self, crate::Error> {
        cfg.validate()?;
        let map = ParamMap::new(&cfg.geometry);
        let set = ConsistentSet { inertia_floor_kgm2: cfg.estimator.inertia_floor_kgm2, mass_floor_kg: cfg.estimator.mass_floor_kg };
        let gamma_inv = initial_information(&cfg.estimator.gamma0, &map.l);
        let psi0 = VecQ::from_column_slice(&cfg.estimator.initial_link_data);
        let psi_hat = if set.contains_strictly(&psi0) {
            psi0
        } else {
            // Remark 4: bring phi_hat(t0) into the admissible set, in the metric Gamma(t0)^-1.
            set.project(&psi0, &gamma_inv, &set.interior_point()).map_err(ControlFault::Projection)?.x
        };
        Ok(Controller {
            map,
            set,
            period_s: cfg.period_s(),
            trajectory: None,
            blend: None,
            filters_fresh: true,
            t0_s: 0.0,
            t_prev_s: 0.0,
            p_filter: MatNP::zeros(),
            p_input_prev: MatNP::zeros(),
            tau_f: VecN::zeros(),
            tau_prev: VecN::zeros(),
            gamma_inv,
            psi_hat,
            w_last: MatNQ::zeros(),
            cfg,
        })
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// Changes the gains from the next step on (live parameter changes,
    /// `crate::params`). alpha must not change: it is the pole of the filter
    /// states (Eq. 32, controller-notes 2); the caller refuses such a change.
    pub fn set_gains(&mut self, gains: crate::config::Gains) {
        debug_assert_eq!(gains.alpha.to_bits(), self.cfg.gains.alpha.to_bits(), "alpha is not live");
        self.cfg.gains = gains;
    }

    /// Current estimate phi_hat = L psi_hat.
    pub fn phi_hat(&self) -> VecP {
        self.map.phi(&self.psi_hat)
    }

    /// Current estimate in link-data coordinates.
    pub fn psi_hat(&self) -> VecQ {
        self.psi_hat
    }

    /// W = M_hat^-1 Y_f L of the last tick: the regressor of the least-squares
    /// update (Eqs. 46-47) in link-data coordinates, so z = W (psi - psi_hat) up
    /// to the filters' discretisation (Eq. 34). For tests of the estimator.
    pub fn last_regressor(&self) -> &MatNQ {
        &self.w_last
    }

    /// Gamma^-1 in link-data coordinates (Eq. 47, information form).
    pub fn gamma_inv(&self) -> &MatQ {
        &self.gamma_inv
    }

    pub fn consistent_set(&self) -> &ConsistentSet {
        &self.set
    }

    pub fn param_map(&self) -> &ParamMap {
        &self.map
    }

    /// (Y_f, tau_f) of the last tick (Appendix B with controller-notes 2, Eq. 32), given
    /// that tick's theta and theta_dot (Y_f = P + alpha M_j theta_dot). For tests and telemetry.
    pub fn filtered(&self, theta: &VecN, theta_dot: &VecN) -> (MatNP, VecN) {
        let b = Basis::at(theta);
        (self.p_filter + b.m_theta_dot(theta_dot) * self.cfg.gains.alpha, self.tau_f)
    }

    /// One control tick at time `t_s` with the measured `state`.
    pub fn step(&mut self, t_s: f64, state: &ArmState) -> Result<StepOutput, ControlFault> {
        check_finite(state)?;
        let g = self.cfg.gains;
        let alpha = g.alpha;
        let (theta, theta_dot) = (&state.theta, &state.theta_dot);
        let kin = self.cfg.geometry.kinematics(theta, theta_dot).ok_or(ControlFault::KinematicSingularity)?;
        let basis = Basis::at(theta);
        let m_td = basis.m_theta_dot(theta_dot);
        // Filter input of Appendix B for general alpha (controller-notes 2):
        // Pdot = -alpha P + alpha (A - Bdot thetadot - alpha M_j thetadot).
        let p_input = (basis.regressor_drift(theta_dot) - m_td * alpha) * alpha;

        let traj = match self.trajectory {
            Some(traj) => traj,
            None => {
                if !t_s.is_finite() {
                    return Err(ControlFault::TimeNotAdvancing);
                }
                self.t0_s = t_s;
                // x_d(t0) = x(t0) unless configured (controller-notes 8).
                let start = self.cfg.trajectory.start_m.map(VecM::from).unwrap_or(state.x);
                let traj = Trajectory::new(&self.cfg.trajectory, start);
                self.trajectory = Some(traj);
                traj
            }
        };
        if self.filters_fresh {
            if !t_s.is_finite() {
                return Err(ControlFault::TimeNotAdvancing);
            }
            // P(t0) = -alpha M_j(theta(t0)) thetadot(t0), so Y_f(t0) = 0 (Eq. 31); tau_f(t0) = 0 (Eq. 32).
            // After a re-sync the filters restart the same way at t_r (Eq. 31 with t0 = t_r).
            self.p_filter = -m_td * alpha;
            self.tau_f = VecN::zeros();
            self.filters_fresh = false;
        } else {
            let dt = t_s - self.t_prev_s;
            if !(dt > 0.0 && dt.is_finite()) {
                return Err(ControlFault::TimeNotAdvancing);
            }
            let decay = (-alpha * dt).exp();
            // Exact discretisation of Pdot = -alpha P + u(t), u linear between ticks:
            // P+ = E P + (c0 - c1) u_prev + c1 u, c0 = (1 - E)/alpha, c1 = 1/alpha - (1 - E)/(alpha^2 dt).
            let c0 = (1.0 - decay) / alpha;
            let c1 = 1.0 / alpha - (1.0 - decay) / (alpha * alpha * dt);
            self.p_filter = self.p_filter * decay + self.p_input_prev * (c0 - c1) + p_input * c1;
            // Eq. (32) with tau held over the period: exact.
            self.tau_f = self.tau_f * decay + self.tau_prev * (1.0 - decay);
        }
        // Y_f = P + alpha M_j thetadot (controller-notes 2).
        let y_f: MatNP = self.p_filter + m_td * alpha;

        // Estimated inertia at this tick, Eq. (22).
        let phi_hat = self.map.phi(&self.psi_hat);
        let m_hat = basis.inertia(&phi_hat);
        let m_hat_chol = Cholesky::new(m_hat).ok_or(ControlFault::SingularInertiaEstimate)?;
        // Prediction error, Eq. (33): z = M_hat^-1 (tau_f - Y_f phi_hat).
        let z = m_hat_chol.solve(&(self.tau_f - y_f * phi_hat));

        // Least-squares update, Eqs. (46)-(48), in information form on psi:
        // W = M_hat^-1 Y_f L; Gamma^-1 += T W^T W (Eq. 47); psi_hat += T Gamma W^T z (Eq. 46).
        let t_step = self.period_s;
        let y_f_l: MatNQ = y_f * self.map.l;
        let w: MatNQ = m_hat_chol.solve(&y_f_l);
        self.gamma_inv += w.transpose() * w * t_step;
        // Symmetrise against round-off so Gamma^-1 stays exactly symmetric.
        self.gamma_inv = (self.gamma_inv + self.gamma_inv.transpose()) * 0.5;
        let info_chol = Cholesky::new(self.gamma_inv).ok_or(ControlFault::InformationNotPositiveDefinite)?;
        let psi_ls = self.psi_hat + info_chol.solve(&(w.transpose() * z)) * t_step;
        // Remark 4: projection onto the consistent set in the metric Gamma^-1.
        let (psi_next, projection_active, projection_newton_steps) = if self.set.contains_strictly(&psi_ls) {
            (psi_ls, false, 0)
        } else {
            let r = self.set.project(&psi_ls, &self.gamma_inv, &self.psi_hat).map_err(ControlFault::Projection)?;
            (r.x, true, r.newton_steps)
        };
        // phi_hat_dot as the difference quotient of the projected estimate (controller-notes 6).
        let phi_hat_dot: VecP = self.map.l * ((psi_next - self.psi_hat) / t_step);

        // Sub-task, Eqs. (56)-(60).
        let st = self.cfg.limits.subtask(theta, g.k_y);
        // Eq. (60): g = -k_s J_s^T y_a.
        let g_vec: VecN = st.j_s * (-g.k_s * st.y_a);
        // gdot = -k_s (d/dt J_s^T y_a + J_s^T ydot_a), d/dt J_s^T = H(y_a) thetadot, ydot_a = J_s thetadot (Eq. 57).
        let g_dot: VecN = (st.hess_y_a * theta_dot * st.y_a + st.j_s * st.j_s.dot(theta_dot)) * (-g.k_s);
        let null = &kin.null_proj;
        // Eq. (49): edot_N = (I - J+J)(g - thetadot); Eq. (52): p = edot_N - (1/alpha)(I - J+J) z.
        let e_dot_n: VecN = null * (g_vec - theta_dot);
        let p: VecN = e_dot_n - null * z / alpha;
        // Eq. (54), sign of the J_phi term corrected (controller-notes 5):
        // phi_N = (I - J+J)(gdot + k_n p + z) - J_phi (g - thetadot - z/alpha).
        let phi_n: VecN = null * (g_dot + p * g.k_n + z) - kin.j_phi * (g_vec - theta_dot - z / alpha);

        // Task space, Eqs. (17), (27), (37), (41), (43).
        let tr = t_s - self.t0_s;
        let (mut x_d, mut x_d_dot, mut x_d_ddot) = traj.at(tr);
        // After a re-sync: the transition from the re-sync state to the path (crate::resync).
        if let Some(blend) = self.blend {
            match blend.at(t_s) {
                Some((b, bd, bdd)) => {
                    x_d += b;
                    x_d_dot += bd;
                    x_d_ddot += bdd;
                }
                None => self.blend = None,
            }
        }
        let e = x_d - state.x;
        let e_dot = x_d_dot - state.x_dot;
        let r = e_dot + e * g.sigma1;
        let jz: VecM = kin.j * z;
        let y = r - jz / alpha;
        // Eq. (43) with J z, not J zdot (controller-notes 4).
        let u_aux: VecM = jz * (1.0 - g.sigma2 / alpha) - kin.j_dot * z / alpha;
        // Eq. (27).
        let u1: VecM = x_d_ddot + e_dot * g.k_v() + e * g.k_p() - kin.j_dot * theta_dot + u_aux;
        // Eq. (35) with phi_hat_dot (controller-notes 3):
        // u2 = (1/alpha)(Y_f phi_hat_dot + Mhat_dot z), Mhat_dot = sum_k dM/dtheta_k(phi_hat) thetadot_k + M(theta, phi_hat_dot).
        let m_hat_dot: MatN = basis.inertia_dot(&phi_hat, theta_dot) + basis.inertia(&phi_hat_dot);
        let u2: VecN = (y_f * phi_hat_dot + m_hat_dot * z) / alpha;
        // Eq. (26): tau = M_hat (J+ u1 + phi_N) + N_hat + u2.
        let n_hat = basis.nonlinear(&phi_hat, theta_dot);
        let tau: VecN = m_hat * (kin.j_pinv * u1 + phi_n) + n_hat + u2;
        if !tau.iter().all(|v| v.is_finite()) {
            return Err(ControlFault::NonFiniteTorque);
        }

        self.psi_hat = psi_next;
        self.w_last = w;
        self.p_input_prev = p_input;
        self.tau_prev = tau;
        self.t_prev_s = t_s;
        Ok(StepOutput {
            tau,
            telemetry: Telemetry {
                t_s,
                x_d,
                e,
                beta: st.beta,
                y_a: st.y_a,
                z,
                y,
                p,
                phi_hat,
                projection_active,
                projection_newton_steps,
            },
        })
    }
}

fn check_finite(s: &ArmState) -> Result<(), ControlFault> {
    if !s.theta.iter().all(|v| v.is_finite()) {
        return Err(ControlFault::NonFiniteState("theta"));
    }
    if !s.theta_dot.iter().all(|v| v.is_finite()) {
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

/// Gamma(t0)^-1 in link-data coordinates.
fn initial_information(gamma0: &Gamma0, l: &MatPQ) -> MatQ {
    match *gamma0 {
        Gamma0::LinkDataDiagonal { diagonal } => {
            MatQ::from_diagonal(&VecQ::from_iterator(diagonal.iter().map(|g| 1.0 / g)))
        }
        Gamma0::PaperPhiIdentity { null_space_information } => {
            // Gamma_phi(t0) = I_9  <=>  information on psi = L^T I_9 L, which is singular on
            // null(L); give those directions `null_space_information`.
            let ltl: MatQ = l.transpose() * l;
            let eig = ltl.symmetric_eigen();
            let scale = eig.eigenvalues.max();
            let mut p_null = MatQ::zeros();
            for k in 0..rtarm_model::Q {
                if eig.eigenvalues[k] < 1e-10 * scale {
                    let v = eig.eigenvectors.column(k);
                    p_null += v * v.transpose();
                }
            }
            ltl + p_null * null_space_information
        }
    }
}

// The estimator state that survives a restart or a re-sync (crate::estimator), and
// the applied torque.
impl Controller {
    /// psi_hat and Gamma^-1, copied out (no allocation; safe to call in the loop).
    pub fn estimator_state(&self) -> crate::estimator::EstimatorState {
        crate::estimator::EstimatorState::from_parts(&self.psi_hat, &self.gamma_inv)
    }

    /// Replaces psi_hat and Gamma^-1 with `s` after checking it
    /// ([`crate::estimator::EstimatorState::validated`]: finite, Gamma^-1 symmetric
    /// positive definite, psi_hat strictly inside the consistent set). On an error
    /// nothing changes.
    ///
    /// Nothing else derives from the estimate between ticks: `step` recomputes
    /// phi_hat = L psi_hat at every tick, and phi_hat_dot is the difference quotient
    /// of that tick's projected estimate against psi_hat (controller-notes 6), so the
    /// next tick is well-defined. The filter and trajectory states are untouched: a
    /// controller that has not ticked yet still starts at its first tick.
    pub fn restore_estimator(&mut self, s: &crate::estimator::EstimatorState) -> Result<(), crate::estimator::RestoreError> {
        let (psi_hat, gamma_inv) = s.validated(&self.set)?;
        self.psi_hat = psi_hat;
        self.gamma_inv = gamma_inv;
        Ok(())
    }

    /// Tells the law which torque was actually applied over the period that
    /// follows the last `step` (after saturation, rate limiting or the joint
    /// guard): the filtered torque tau_f of Eq. (32) must be that of the applied
    /// torque, or the prediction error z (Eq. 33) would blame the model for the
    /// limiter. Not calling it means the computed torque was applied.
    pub fn set_applied_torque(&mut self, tau: VecN) {
        self.tau_prev = tau;
    }
}

/// Where and when the run's desired path is anchored: x_d(t0) and t0 (run time, s).
/// Survives a re-sync and, through the checkpoint, a restart of the controller.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PathOrigin {
    pub t0_s: f64,
    pub start_m: [f64; rtarm_model::M],
}

// Re-synchronisation and the hold (crate::resync).
impl Controller {
    /// The anchor of the desired path, once the first tick has run.
    pub fn path_origin(&self) -> Option<PathOrigin> {
        self.trajectory.map(|t| PathOrigin { t0_s: self.t0_s, start_m: t.start().into() })
    }

    /// Anchors the path at `origin` before the first tick (a controller restarted
    /// from its checkpoint resumes the run's path instead of starting a new one).
    /// The first tick must then be a [`Controller::resync`].
    pub fn set_path_origin(&mut self, origin: PathOrigin) {
        self.t0_s = origin.t0_s;
        self.trajectory = Some(Trajectory::new(&self.cfg.trajectory, VecM::from(origin.start_m)));
    }

    /// Re-synchronises at run time `t_s` with `state` before that tick's
    /// [`Controller::step`]: the filters restart (Eq. 31 at t_r), the estimate
    /// and the path's anchor are kept, and the transition back to the path is
    /// planned and the path ahead checked (crate::resync). On a refusal the
    /// caller holds the arm; the law is left ready for a later re-sync.
    /// Fixed-size work only: no allocation.
    pub fn resync(&mut self, t_s: f64, state: &ArmState) -> Result<(), ResyncRefusal> {
        self.filters_fresh = true;
        self.blend = None;
        let rc = self.cfg.resync;
        if rc.on_resync == OnResync::Hold {
            return Err(ResyncRefusal::Configured);
        }
        if check_finite(state).is_err() || !t_s.is_finite() {
            return Err(ResyncRefusal::NonFiniteState);
        }
        let Some(traj) = self.trajectory else {
            // Nothing to resume: the first tick anchors the path at this state.
            return Ok(());
        };
        if self.cfg.geometry.kinematics(&state.theta, &state.theta_dot).is_none() {
            return Err(ResyncRefusal::Singular);
        }
        let (xp, vp, _) = traj.at(t_s - self.t0_s);
        let blend = Blend::plan(t_s, state.x, state.x_dot, (xp, vp), &rc)?;
        crate::resync::check_path_ahead(&self.cfg.geometry, &self.cfg.limits, &rc, &traj, self.t0_s, t_s, &blend, &state.theta)?;
        self.blend = Some(blend);
        Ok(())
    }

    /// The transition in progress, if any.
    pub fn blend(&self) -> Option<&Blend> {
        self.blend.as_ref()
    }

    /// One tick of the hold at `theta_hold` (a joint-space PD with the
    /// estimated model, Eq. 22's M_hat and N_hat at phi_hat):
    /// tau = M_hat (k_p (theta_hold - theta) - k_v theta_dot) + N_hat, with the
    /// law's own k_p = sigma1 sigma2 and k_v = sigma1 + sigma2 (Eq. 38) as joint
    /// gains. The estimator and the filters do not run while holding; the
    /// telemetry's x_d is x(theta_hold), its z, y and p are zero.
    pub fn hold_step(&self, t_s: f64, theta_hold: &VecN, state: &ArmState) -> Result<StepOutput, ControlFault> {
        check_finite(state)?;
        let g = self.cfg.gains;
        let phi_hat = self.map.phi(&self.psi_hat);
        let basis = Basis::at(&state.theta);
        let accel: VecN = (theta_hold - state.theta) * g.k_p() - state.theta_dot * g.k_v();
        let tau = basis.inertia(&phi_hat) * accel + basis.nonlinear(&phi_hat, &state.theta_dot);
        if !tau.iter().all(|v| v.is_finite()) {
            return Err(ControlFault::NonFiniteTorque);
        }
        let x_d = self.cfg.geometry.forward(theta_hold);
        let st = self.cfg.limits.subtask(&state.theta, g.k_y);
        Ok(StepOutput {
            tau,
            telemetry: Telemetry {
                t_s,
                x_d,
                e: x_d - state.x,
                beta: st.beta,
                y_a: st.y_a,
                z: VecN::zeros(),
                y: VecM::zeros(),
                p: VecN::zeros(),
                phi_hat,
                projection_active: false,
                projection_newton_steps: 0,
            },
        })
    }
}

#[cfg(test)]
mod fault_code_tests {
    use super::*;

    #[test]
    fn fault_codes_round_trip_and_are_distinct() {
        let mut seen = std::collections::BTreeSet::new();
        for (i, f) in ControlFault::ALL.iter().enumerate() {
            assert_eq!(f.code() as usize, i + 1, "{f}: ALL is in code order");
            assert_eq!(ControlFault::from_code(f.code()), Some(*f));
            assert!(seen.insert(f.to_string()), "two codes share a message");
        }
        assert_eq!(ControlFault::from_code(0), None);
        assert_eq!(ControlFault::from_code(ControlFault::ALL.len() as u32 + 1), None);
    }
}
