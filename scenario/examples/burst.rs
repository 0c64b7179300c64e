//! Anatomy of the 1 kHz adaptive transient (docs/controller.md §5, "the 1 kHz torque burst"):
//! per tick in a time window, the torque, ||z||, the eigenvalues of M^-1 M_hat (how wrong the
//! inertia estimate is, against the plant's truth), S = T lambda_max(W Gamma W^T) (the share
//! of z the least-squares step removes in one tick) and the estimator's part of Eq. (35),
//! u2_est = (Y_f phi_hat_dot + M(theta, phi_hat_dot) z) / alpha, which equals
//! -M_hat_{k+1} (z+ - z) / (alpha T) with z+ the prediction error of this tick's data at the
//! updated estimate (printed as a check). Then the run's peak torque and rates.
//!
//! `cargo run --release -p rtarm-scenario --example burst -- FILE [rate_hz] [t_from_s] [t_to_s]`
//!
//! e.g. `deploy/scenarios/paper-ks2.toml 1000 0.66 0.68` shows the burst; at 4000 Hz the
//! same window is smooth.
use nalgebra::Cholesky;
use rtarm_model::{dynamics::Basis, MatN, VecN, VecQ};
use rtarm_scenario::{runner, scenario::Scenario, summary::Summary};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).ok_or_else(|| anyhow::anyhow!("usage: burst FILE [rate_hz] [t_from_s] [t_to_s]"))?;
    let mut s = Scenario::load(std::path::Path::new(path))?;
    let num = |i: usize, d: f64| -> anyhow::Result<f64> { Ok(args.get(i).map(|a| a.parse::<f64>()).transpose()?.unwrap_or(d)) };
    s.controller.rate_hz = num(2, s.controller.rate_hz)?;
    let (t_from, t_to) = (num(3, 0.66)?, num(4, 0.68)?);
    s.validate()?;
    let period = s.controller.period_s();
    let alpha = s.controller.gains.alpha;
    let (plant, _) = runner::build(&s)?;
    let phi_true = plant.phi();
    let mut prev: Option<VecQ> = None; // psi_hat before the tick (the previous tick's update)
    let tr = runner::run_with(&s, |c, smp| {
        let t = smp.telemetry.t_s;
        if let Some(psi_prev) = prev.filter(|_| t >= t_from && t <= t_to) {
            let th = &smp.plant.theta;
            let b = Basis::at(th);
            let m = b.inertia(&phi_true);
            let m_hat = b.inertia(&smp.telemetry.phi_hat);
            let ratio = m.try_inverse().map(|mi| mi * m_hat).unwrap_or_else(MatN::zeros).complex_eigenvalues();
            let w = c.last_regressor();
            let gamma = c.gamma_inv().try_inverse().unwrap_or_else(rtarm_model::MatQ::zeros);
            let s_max = (w * gamma * w.transpose() * period).symmetric_eigenvalues().max();
            let (y_f, tau_f) = c.filtered(th, &smp.plant.theta_dot);
            let l = c.param_map().l;
            let dphi = l * (c.psi_hat() - psi_prev);
            let z = smp.telemetry.z;
            let u2_est: VecN = (y_f * dphi + b.inertia(&dphi) * z) / (alpha * period);
            let m_next = b.inertia(&(l * c.psi_hat()));
            let z_plus = Cholesky::new(m_next).map(|ch| ch.solve(&(tau_f - y_f * (l * c.psi_hat())))).unwrap_or(z);
            let check = (m_next * (z_plus - z) / (alpha * period) + u2_est).norm();
            println!(
                "{t:.4} tau [{:7.2} {:7.2} {:7.2}] |z| {:8.3e} eig(M^-1 M_hat) [{:6.2} {:6.2} {:6.2}] S {:6.3} |u2_est| {:7.3} (identity residual {:.1e}) proj {}",
                smp.tau[0], smp.tau[1], smp.tau[2], z.norm(), ratio[0].re, ratio[1].re, ratio[2].re, s_max, u2_est.norm(), check,
                smp.telemetry.projection_active as u8
            );
        }
        prev = Some(c.psi_hat());
    })?;
    let (mut t_peak, mut peak) = (0.0, 0.0);
    for smp in &tr.samples {
        if smp.tau.amax() > peak {
            peak = smp.tau.amax();
            t_peak = smp.telemetry.t_s;
        }
    }
    let summary = Summary::new(&s, &tr);
    println!("{}", summary.human_line());
    println!(
        "peak |tau| {peak:.3} N m at {t_peak:.3} s; max torque rate after 10 ms {:.1} N m/s, in the first 10 ms {:.1} N m/s",
        summary.max_torque_rate_nm_per_s.unwrap_or(f64::NAN),
        summary.max_torque_rate_first_10ms_nm_per_s.unwrap_or(f64::NAN)
    );
    Ok(())
}
