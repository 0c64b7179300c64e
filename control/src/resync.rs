//! Re-synchronisation after a stall, a plant restart or a controller restart:
//! the desired path resumes where the run's time now is, approached from the
//! arm's current state by a smooth transition, or the arm is held.
//!
//! The desired trajectory is a function of the run's time t (Section 7,
//! controller-notes 8), anchored once per run at x_d(t0). A re-sync at t_r does
//! not re-anchor it: the law tracks
//!
//! ```text
//! x_d(t) = x_path(t) + b(t - t_r),   0 <= t - t_r <= T_b,
//! x_d(t) = x_path(t),                t - t_r > T_b,
//! ```
//!
//! where b is the quintic with b(0) = x(t_r) - x_path(t_r),
//! b'(0) = xdot(t_r) - xdot_path(t_r), b''(0) = 0 and b = b' = b'' = 0 at T_b
//! (minimum jerk for a start at rest; the velocity term carries the arm's
//! motion over). So e(t_r) = 0 and edot(t_r) = 0: the law starts without a step
//! in its error. T_b starts at `transition-s` and is doubled (up to
//! `max-transition-s`) until the transition's added speed and acceleration stay
//! within `max-speed-m-s` and `max-accel-m-s2`.
//!
//! Before resuming, the path ahead (the transition and `check-ahead-s` after it)
//! is checked: every sample inside the reach less
//! `reach-margin-m`, and reachable by inverse kinematics followed from the
//! current joint angles with every joint inside `[controller.limits]` widened by
//! `limit-tolerance-rad`. Where
//! either fails the re-sync is refused with a [`ResyncRefusal`] naming the time,
//! the point and the bound, and the caller holds the arm ([`crate::Tick::hold`]).
//!
//! Everything here is fixed-size: no allocation in the re-sync tick.

use crate::trajectory::Trajectory;
use rtarm_model::{ArmGeometry, JointLimits, MatN, VecM, VecN, M};
use serde::{Deserialize, Serialize};

/// What a re-sync does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OnResync {
    /// Resume the path at the run's time through a checked transition; hold
    /// when the check fails.
    #[default]
    Resume,
    /// Always hold the arm (position hold with the estimated model) and report
    /// the fault: an operator restarts the run.
    Hold,
}

/// `[controller.resync]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct ResyncConfig {
    pub on_resync: OnResync,
    /// Shortest transition T_b, s.
    pub transition_s: f64,
    /// Longest transition, s: beyond it the speed and acceleration bounds cannot
    /// be met and the re-sync is refused.
    pub max_transition_s: f64,
    /// Bound on the transition's added task-space speed max |b'|, m/s.
    pub max_speed_m_s: f64,
    /// Bound on the transition's added task-space acceleration max |b''|, m/s^2.
    pub max_accel_m_s2: f64,
    /// The path ahead must stay this far inside the reach (a stretched arm is
    /// singular, Remark 2), m.
    pub reach_margin_m: f64,
    /// How far past the transition the path is checked, s.
    pub check_ahead_s: f64,
    /// The path ahead must be reachable with every joint inside
    /// [controller.limits] widened by this, rad. The sub-task keeps the joints
    /// inside the limits themselves; the paper's start lies on them and its path
    /// grazes them in its first second, where the law's lag keeps the arm inside.
    pub limit_tolerance_rad: f64,
}

impl Default for ResyncConfig {
    /// Resume; T_b from 1 s up to 8 s; 0.25 m/s and 1 m/s^2 added; 2 cm inside
    /// the reach; the path checked 10 s past the transition, reachable within
    /// the joint limits widened by 0.05 rad.
    fn default() -> Self {
        ResyncConfig {
            on_resync: OnResync::Resume,
            transition_s: 1.0,
            max_transition_s: 8.0,
            max_speed_m_s: 0.25,
            max_accel_m_s2: 1.0,
            reach_margin_m: 0.02,
            check_ahead_s: 10.0,
            limit_tolerance_rad: 0.05,
        }
    }
}

impl ResyncConfig {
    pub fn validate(&self) -> Result<(), crate::ConfigError> {
        use crate::ConfigError::OutOfRange;
        let check = |field, value: f64, ok: bool, bound| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(OutOfRange { field, value, bound })
            }
        };
        let t = self.transition_s;
        check("resync.transition-s", t, t >= 0.01 && t <= 60.0, "must lie in [0.01, 60] s")?;
        let tm = self.max_transition_s;
        check("resync.max-transition-s", tm, tm >= t && tm <= 600.0, "must lie in [resync.transition-s, 600] s")?;
        let v = self.max_speed_m_s;
        check("resync.max-speed-m-s", v, v > 0.0 && v <= 10.0, "must lie in (0, 10] m/s")?;
        let a = self.max_accel_m_s2;
        check("resync.max-accel-m-s2", a, a > 0.0 && a <= 1000.0, "must lie in (0, 1000] m/s^2")?;
        let r = self.reach_margin_m;
        check("resync.reach-margin-m", r, (0.0..=1.0).contains(&r), "must lie in [0, 1] m")?;
        let h = self.check_ahead_s;
        check("resync.check-ahead-s", h, (0.0..=3600.0).contains(&h), "must lie in [0, 3600] s")?;
        let l = self.limit_tolerance_rad;
        check("resync.limit-tolerance-rad", l, (0.0..=1.0).contains(&l), "must lie in [0, 1] rad")?;
        Ok(())
    }
}

/// Why a re-sync holds the arm instead of resuming the path.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ResyncRefusal {
    #[error("on-resync = \"hold\" is configured")]
    Configured,
    #[error(
        "the transition back to the path needs {speed_m_s:.3} m/s and {accel_m_s2:.3} m/s^2 over the longest \
         transition {duration_s} s, bounds {max_speed_m_s} m/s and {max_accel_m_s2} m/s^2 (offset {offset_m:.4} m)"
    )]
    TransitionTooFast {
        speed_m_s: f64,
        accel_m_s2: f64,
        duration_s: f64,
        max_speed_m_s: f64,
        max_accel_m_s2: f64,
        offset_m: f64,
    },
    #[error("the path at t = {t_s:.3} s, x = [{x_m:.4}, {y_m:.4}] m, is {radius_m:.4} m from the base: outside the reach {reach_m:.4} m less the margin {margin_m} m")]
    OutOfReach { t_s: f64, x_m: f64, y_m: f64, radius_m: f64, reach_m: f64, margin_m: f64 },
    #[error(
        "the path at t = {t_s:.3} s, x = [{x_m:.4}, {y_m:.4}] m, is not reachable with the joints inside \
         [controller.limits] widened by resync.limit-tolerance-rad (joint {joint} would be at {theta_rad:.4} rad, \
         range [{min_rad:.4}, {max_rad:.4}] rad)"
    )]
    OutsideJointLimits { t_s: f64, x_m: f64, y_m: f64, joint: usize, theta_rad: f64, min_rad: f64, max_rad: f64 },
    #[error("the arm is at a kinematic singularity at the re-sync (det J J^T too small, Remark 2)")]
    Singular,
    #[error("the re-sync state is not finite")]
    NonFiniteState,
}

/// The quintic transition b of the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blend {
    t_start_s: f64,
    duration_s: f64,
    /// b_k(s) = sum_j c[k][j] s^j.
    c: [[f64; 6]; M],
}

/// Samples of the transition for its speed/acceleration bounds.
const BLEND_SAMPLES: usize = 64;
/// Samples of the path ahead for the workspace check.
const PATH_SAMPLES: usize = 256;
/// Inverse-kinematics iterations per sample (warm-started from the previous one).
const IK_ITERATIONS: usize = 8;
/// A sample counts as reached within this distance, m.
const IK_TOLERANCE_M: f64 = 1e-5;

impl Blend {
    /// The quintic from offset `p0` and offset velocity `v0` to zero over `duration_s`.
    fn new(t_start_s: f64, duration_s: f64, p0: VecM, v0: VecM) -> Self {
        let t = duration_s;
        let mut c = [[0.0; 6]; M];
        for k in 0..M {
            let (p, v) = (p0[k], v0[k]);
            c[k] = [
                p,
                v,
                0.0,
                -(10.0 * p + 6.0 * v * t) / t.powi(3),
                (15.0 * p + 8.0 * v * t) / t.powi(4),
                -(6.0 * p + 3.0 * v * t) / t.powi(5),
            ];
        }
        Blend { t_start_s, duration_s, c }
    }

    /// Plans the transition at `t_s` from the measured (x, xdot) to the path's
    /// (x_p, xdot_p): the shortest T_b (doubling from `cfg.transition_s`) whose
    /// added speed and acceleration are within the bounds.
    pub fn plan(t_s: f64, x: VecM, x_dot: VecM, path: (VecM, VecM), cfg: &ResyncConfig) -> Result<Blend, ResyncRefusal> {
        let (p0, v0) = (x - path.0, x_dot - path.1);
        let mut duration = cfg.transition_s;
        loop {
            let b = Blend::new(t_s, duration, p0, v0);
            let (speed, accel) = b.peaks();
            if speed <= cfg.max_speed_m_s && accel <= cfg.max_accel_m_s2 {
                return Ok(b);
            }
            if duration >= cfg.max_transition_s {
                return Err(ResyncRefusal::TransitionTooFast {
                    speed_m_s: speed,
                    accel_m_s2: accel,
                    duration_s: duration,
                    max_speed_m_s: cfg.max_speed_m_s,
                    max_accel_m_s2: cfg.max_accel_m_s2,
                    offset_m: p0.norm(),
                });
            }
            duration = (duration * 2.0).min(cfg.max_transition_s);
        }
    }

    /// max |b'| and max |b''| over the transition (sampled, ends included).
    fn peaks(&self) -> (f64, f64) {
        let (mut speed, mut accel) = (0.0_f64, 0.0_f64);
        for i in 0..=BLEND_SAMPLES {
            let s = self.duration_s * i as f64 / BLEND_SAMPLES as f64;
            let (_, v, a) = self.eval(s);
            speed = speed.max(v.norm());
            accel = accel.max(a.norm());
        }
        (speed, accel)
    }

    /// (b, b', b'') at `s` seconds into the transition.
    fn eval(&self, s: f64) -> (VecM, VecM, VecM) {
        let (mut b, mut bd, mut bdd) = (VecM::zeros(), VecM::zeros(), VecM::zeros());
        for k in 0..M {
            let c = &self.c[k];
            b[k] = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))));
            bd[k] = c[1] + s * (2.0 * c[2] + s * (3.0 * c[3] + s * (4.0 * c[4] + s * 5.0 * c[5])));
            bdd[k] = 2.0 * c[2] + s * (6.0 * c[3] + s * (12.0 * c[4] + s * 20.0 * c[5]));
        }
        (b, bd, bdd)
    }

    /// The transition's (b, b', b'') at run time `t_s`; `None` once it is over.
    pub fn at(&self, t_s: f64) -> Option<(VecM, VecM, VecM)> {
        let s = t_s - self.t_start_s;
        if s > self.duration_s {
            None
        } else {
            Some(self.eval(s.max(0.0)))
        }
    }

    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }
}

/// Checks the path ahead of a re-sync at `t_r` (run time, path time `t_r - t0`):
/// the transition `blend` followed by `cfg.check_ahead_s`, in [`PATH_SAMPLES`]
/// samples. Each sample must lie inside the reach
/// less `cfg.reach_margin_m` and be reachable by inverse kinematics followed
/// from `theta` with every joint inside `limits`.
#[allow(clippy::too_many_arguments)]
pub fn check_path_ahead(
    geometry: &ArmGeometry,
    limits: &JointLimits,
    cfg: &ResyncConfig,
    path: &Trajectory,
    t0_s: f64,
    t_r: f64,
    blend: &Blend,
    theta: &VecN,
) -> Result<(), ResyncRefusal> {
    let horizon = blend.duration_s() + cfg.check_ahead_s;
    let reach = geometry.reach();
    let tol = cfg.limit_tolerance_rad;
    let range = Range { min: limits.min_rad.map(|v| v - tol), max: limits.max_rad.map(|v| v + tol) };
    let mut th = *theta;
    for i in 0..=PATH_SAMPLES {
        let t = t_r + horizon * i as f64 / PATH_SAMPLES as f64;
        let (mut x, _, _) = path.at(t - t0_s);
        if let Some((b, _, _)) = blend.at(t) {
            x += b;
        }
        let r = x.norm();
        if !(r <= reach - cfg.reach_margin_m) {
            return Err(ResyncRefusal::OutOfReach { t_s: t, x_m: x[0], y_m: x[1], radius_m: r, reach_m: reach, margin_m: cfg.reach_margin_m });
        }
        th = follow(geometry, &range, th, &x).map_err(|(joint, theta_rad)| ResyncRefusal::OutsideJointLimits {
            t_s: t,
            x_m: x[0],
            y_m: x[1],
            joint,
            theta_rad,
            min_rad: range.min[joint],
            max_rad: range.max[joint],
        })?;
    }
    Ok(())
}

/// Joint ranges of the check, rad.
#[derive(Debug, Clone, Copy)]
struct Range {
    min: [f64; rtarm_model::N],
    max: [f64; rtarm_model::N],
}

impl Range {
    fn margin(&self, k: usize, theta: f64) -> f64 {
        (theta - self.min[k]).min(self.max[k] - theta)
    }
}

/// Damped least-squares inverse kinematics to `target` from `theta`, kept inside
/// `limits` by clamping: a joint that reaches a limit is clamped there and
/// leaves the Jacobian for the rest of the solve, the others take up the task
/// (a redundant arm has one to spare). A small null-space pull towards the
/// middle of each free joint's range is the sub-task's aim (Eq. 66). Returns the
/// solution (a joint on its limit counts as inside: the paper's start is), or
/// the joint and angle the solve needed beyond its limits.
fn follow(geometry: &ArmGeometry, limits: &Range, mut theta: VecN, target: &VecM) -> Result<VecN, (usize, f64)> {
    const DAMPING: f64 = 1e-8;
    const CENTRE_GAIN: f64 = 0.2;
    let n = theta.len();
    let mut free = [true; rtarm_model::N];
    // The furthest a clamped joint was asked to go beyond its limit.
    let mut wanted: Option<(usize, f64, f64)> = None;
    for _ in 0..IK_ITERATIONS {
        let err = target - geometry.forward(&theta);
        if err.norm() < IK_TOLERANCE_M * 1e-3 {
            break;
        }
        let (mut j, _) = geometry.jacobian(&theta, &VecN::zeros());
        let mut centre = VecN::zeros();
        for k in 0..n {
            if free[k] {
                centre[k] = CENTRE_GAIN * (0.5 * (limits.min[k] + limits.max[k]) - theta[k]);
            } else {
                j.column_mut(k).fill(0.0);
            }
        }
        let jjt = j * j.transpose() + rtarm_model::MatM::identity() * DAMPING;
        let Some(inv) = jjt.try_inverse() else { break };
        let j_pinv = j.transpose() * inv;
        let null: MatN = MatN::identity() - j_pinv * j;
        let mut next = theta + j_pinv * err + null * centre;
        for k in 0..n {
            let (lo, hi) = (limits.min[k], limits.max[k]);
            let clamped = next[k].clamp(lo, hi);
            if clamped != next[k] {
                let beyond = (next[k] - clamped).abs();
                if wanted.is_none_or(|w| beyond > w.2) {
                    wanted = Some((k, next[k], beyond));
                }
                next[k] = clamped;
                free[k] = false;
            }
        }
        theta = next;
    }
    let reached = (target - geometry.forward(&theta)).norm() <= IK_TOLERANCE_M;
    match (reached, wanted) {
        (true, _) => Ok(theta),
        (false, Some((k, th, _))) => Err((k, th)),
        (false, None) => {
            let k = (0..n).min_by(|&a, &b| limits.margin(a, theta[a]).total_cmp(&limits.margin(b, theta[b]))).unwrap_or(0);
            Err((k, theta[k]))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrajectoryConfig;

    fn range(l: &JointLimits, tol: f64) -> Range {
        Range { min: l.min_rad.map(|v| v - tol), max: l.max_rad.map(|v| v + tol) }
    }

    #[test]
    fn blend_meets_its_boundary_conditions() {
        let (p0, v0) = (VecM::new(0.03, -0.02), VecM::new(-0.01, 0.05));
        let b = Blend::new(2.0, 1.5, p0, v0);
        let (x, v, a) = b.at(2.0).unwrap();
        assert_eq!((x, v, a), (p0, v0, VecM::zeros()));
        let (x, v, a) = b.eval(1.5);
        assert!(x.norm() < 1e-15 && v.norm() < 1e-15 && a.norm() < 1e-14, "{x} {v} {a}");
        assert_eq!(b.at(3.5 + 1e-9), None);
    }

    #[test]
    fn plan_lengthens_the_transition_to_meet_the_bounds() {
        let cfg = ResyncConfig { max_accel_m_s2: 0.1, ..ResyncConfig::default() };
        let path = (VecM::zeros(), VecM::zeros());
        // Minimum jerk from rest: max |b''| = 10/sqrt(3) d / T^2 = 5.77 d / T^2; d = 0.1 m
        // needs T >= sqrt(5.77) = 2.4 s: 1 s and 2 s fail, 4 s passes.
        let b = Blend::plan(0.0, VecM::new(0.1, 0.0), VecM::zeros(), path, &cfg).unwrap();
        assert_eq!(b.duration_s(), 4.0);
        let (_, accel) = b.peaks();
        assert!((accel - 5.7735 * 0.1 / 16.0).abs() < 1e-3, "{accel}");
        let far = Blend::plan(0.0, VecM::new(5.0, 0.0), VecM::zeros(), path, &cfg).unwrap_err();
        assert!(matches!(far, ResyncRefusal::TransitionTooFast { duration_s, .. } if duration_s == 8.0), "{far}");
    }

    /// The paper's start theta(t0) = [0.5, 0.5, 3.3] (on the limits of joints 1 and 2).
    fn paper_path() -> (Trajectory, VecN) {
        let theta = VecN::new(0.5, 0.5, 3.3);
        let x0 = ArmGeometry::PAPER.forward(&theta);
        (Trajectory::new(&TrajectoryConfig::PAPER, x0), theta)
    }

    /// The joint angles on the path at `t`, followed from the start.
    fn theta_on_path(path: &Trajectory, theta0: VecN, t: f64) -> VecN {
        let mut th = theta0;
        for i in 0..=1000 {
            let (x, _, _) = path.at(t * i as f64 / 1000.0);
            th = follow(&ArmGeometry::PAPER, &range(&JointLimits::PAPER, 0.05), th, &x).unwrap_or_else(|e| panic!("t = {t}: {e:?}"));
        }
        th
    }

    fn check_at(t_r: f64) -> Result<(), ResyncRefusal> {
        let (path, theta0) = paper_path();
        let cfg = ResyncConfig::default();
        let (xp, vp, _) = path.at(t_r);
        let b = Blend::plan(t_r, xp, vp, (xp, vp), &cfg).unwrap();
        let theta = theta_on_path(&path, theta0, t_r);
        check_path_ahead(&ArmGeometry::PAPER, &JointLimits::PAPER, &cfg, &path, 0.0, t_r, &b, &theta)
    }

    #[test]
    fn the_paper_path_passes_the_check_inside_its_workspace() {
        for t_r in [0.0, 0.06, 0.5, 7.5, 20.0, 30.0] {
            check_at(t_r).unwrap_or_else(|e| panic!("t_r = {t_r}: {e}"));
        }
    }

    #[test]
    fn the_paper_path_fails_the_check_before_it_leaves_the_joint_limit_workspace() {
        // controller-notes 9: the path leaves the joint-limit workspace after about 49 s;
        // a re-sync at 45 s looks 1 + 10 s ahead.
        let e = check_at(45.0).unwrap_err();
        assert!(matches!(e, ResyncRefusal::OutsideJointLimits { t_s, .. } if t_s > 45.0 && t_s < 56.0), "{e}");
    }

    #[test]
    fn a_path_re_anchored_at_the_resync_is_refused_before_it_leaves_the_reach() {
        // The runaway of issue 12: at 20 s the path re-anchored at the arm's position
        // and replayed from its start passes the reach at about 41 s.
        let (path, theta0) = paper_path();
        let theta = theta_on_path(&path, theta0, 20.0);
        let (x20, _, _) = path.at(20.0);
        let replayed = Trajectory::new(&TrajectoryConfig::PAPER, x20);
        let cfg = ResyncConfig { check_ahead_s: 25.0, ..ResyncConfig::default() };
        let (xp, vp, _) = replayed.at(0.0);
        let b = Blend::plan(20.0, xp, vp, (xp, vp), &cfg).unwrap();
        let e = check_path_ahead(&ArmGeometry::PAPER, &JointLimits::PAPER, &cfg, &replayed, 20.0, 20.0, &b, &theta).unwrap_err();
        assert!(matches!(e, ResyncRefusal::OutOfReach { .. } | ResyncRefusal::OutsideJointLimits { .. }), "{e}");
        assert!(e.to_string().starts_with("the path at t = "), "{e}");
    }

    #[test]
    fn joint_limits_are_checked() {
        // A point well inside the reach that needs joint 1 beyond its 2.0 rad limit
        // (a base angle near pi).
        let limits = JointLimits::PAPER;
        let theta = VecN::new(1.0, 1.0, 1.0);
        let target = ArmGeometry::PAPER.forward(&VecN::new(3.0, 0.6, 0.6));
        let e = follow(&ArmGeometry::PAPER, &range(&limits, 0.0), theta, &target).unwrap_err();
        assert_eq!(e.0, 0, "{e:?}");
    }

    #[test]
    fn defaults_are_valid_and_bounds_named() {
        assert_eq!(ResyncConfig::default().validate(), Ok(()));
        let e = ResyncConfig { transition_s: 0.0, ..ResyncConfig::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "controller.resync.transition-s = 0 is out of range: must lie in [0.01, 60] s");
        let e = ResyncConfig { max_transition_s: 0.5, ..ResyncConfig::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("resync.max-transition-s = 0.5"), "{e}");
    }
}
