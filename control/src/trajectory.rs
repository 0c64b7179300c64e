//! Desired task-space trajectory of Section 7 (controller-notes 8).

use crate::config::TrajectoryConfig;
use rtarm_model::{VecM, M};

/// x_d(t) = x_d(t0) + [v1/w1 (cos(w1 t) - 1), v2/w2 sin(w2 t)],
/// so xdot_d = [-v1 sin(w1 t), v2 cos(w2 t)] as printed in Section 7.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trajectory {
    start: VecM,
    v: [f64; M],
    w: [f64; M],
}

impl Trajectory {
    pub fn new(cfg: &TrajectoryConfig, start: VecM) -> Self {
        Trajectory { start, v: cfg.speed_m_s, w: cfg.omega_rad_s }
    }

    /// (x_d, xdot_d, xddot_d) at time t since t0.
    pub fn at(&self, t: f64) -> (VecM, VecM, VecM) {
        let [v1, v2] = self.v;
        let [w1, w2] = self.w;
        let (s1, c1) = (w1 * t).sin_cos();
        let (s2, c2) = (w2 * t).sin_cos();
        let x = self.start + VecM::new(v1 / w1 * (c1 - 1.0), v2 / w2 * s2);
        let xd = VecM::new(-v1 * s1, v2 * c2);
        let xdd = VecM::new(-v1 * w1 * c1, -v2 * w2 * s2);
        (x, xd, xdd)
    }

    /// x_d(t0), the anchor of the path.
    pub fn start(&self) -> VecM {
        self.start
    }
}
