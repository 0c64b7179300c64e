//! Explore estimator settings on a scenario: `cargo run --release -p rtarm-launcher --example tune -- FILE [g_J g_m g_h g_f] [imin] [mmin]`
//! Prints the tracking and sub-task metrics for a link-data-diagonal Gamma(t0) built from
//! per-kind gains (J-type, mass, first moment, friction).
use rtarm_daemon::Gamma0;
use rtarm_launcher::{runner, scenario::Scenario};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let mut s = Scenario::load(std::path::Path::new(&args[1]))?;
    let num = |i: usize, d: f64| args.get(i).map(|a| a.parse::<f64>().unwrap()).unwrap_or(d);
    if args.len() > 2 && args[2] == "paper" {
        s.controller.estimator.gamma0 = Gamma0::PaperPhiIdentity { null_space_information: 1.0 };
    } else if args.len() > 2 {
        let (gj, gm, gh, gf) = (num(2, 1.0), num(3, 1.0), num(4, 1.0), num(5, 100.0));
        s.controller.estimator.gamma0 = Gamma0::LinkDataDiagonal { diagonal: [gj, gm, gh, gj, gm, gh, gj, gf, gf, gf] };
    }
    s.controller.estimator.inertia_floor_kgm2 = num(6, s.controller.estimator.inertia_floor_kgm2);
    s.controller.estimator.mass_floor_kg = num(7, s.controller.estimator.mass_floor_kg);
    if let Some(r) = args.get(8) { s.controller.rate_hz = r.parse()?; }
    if let Some(d) = args.get(9) { s.duration_s = d.parse()?; }
    let t = std::time::Instant::now();
    let tr = runner::run(&s)?;
    let el = t.elapsed();
    let (mut max_all, mut max_late, mut t_max) = (0.0f64, 0.0f64, 0.0);
    let (mut proj, mut steps, mut maxsteps) = (0u64, 0u64, 0u32);
    let (mut viol, mut min_margin, mut min_beta, mut sum_beta, mut nb) = (0u64, f64::INFINITY, f64::INFINITY, 0.0, 0u64);
    let l = s.controller.limits;
    let y0 = tr.samples[0].telemetry.y; let (mut pmax, mut ydev) = (0.0f64, 0.0f64);
    for smp in &tr.samples {
        let tt = smp.telemetry.t_s;
        let e = smp.telemetry.e.norm();
        if e > max_all { max_all = e; t_max = tt; }
        if tt >= s.duration_s - 10.0 { max_late = max_late.max(e); }
        if smp.telemetry.projection_active { proj += 1; steps += smp.telemetry.projection_newton_steps as u64; maxsteps = maxsteps.max(smp.telemetry.projection_newton_steps); }
        if tt <= 2.0 { pmax = pmax.max(smp.telemetry.p.norm()); }
        if tt <= 0.5 { ydev = ydev.max((smp.telemetry.y - y0 * (-s.controller.gains.sigma2 * tt).exp()).norm()); }
        let th = smp.plant.theta;
        if (0..3).any(|i| th[i] < l.min_rad[i] - 1e-6 || th[i] > l.max_rad[i] + 1e-6) { viol += 1; }
        if tt >= 1.0 { min_margin = min_margin.min(l.min_margin(&th)); min_beta = min_beta.min(smp.telemetry.beta); sum_beta += smp.telemetry.beta; nb += 1; }
    }
    let last = tr.samples.last().unwrap();
    let ph = last.telemetry.phi_hat;
    let rel = (ph - tr.phi_true).norm() / tr.phi_true.norm();
    println!("{} ticks {:?} fault {:?}", tr.samples.len(), el, tr.fault.map(|f| f.to_string()));
    println!("max|e| {:.2} mm at {:.2} s; last10 {:.3} mm; final {:.4} mm", max_all * 1e3, t_max, max_late * 1e3, last.telemetry.e.norm() * 1e3);
    println!("viol {viol} min_margin {:.4} min_beta {:.4} mean_beta {:.3} | proj {proj} mean steps {:.1} max {maxsteps} | phi rel err {:.3}", min_margin, min_beta, sum_beta / nb.max(1) as f64, steps as f64 / proj.max(1) as f64, rel);
    println!("max|p| [0,2s] {pmax:.3e}  max ydev [0,0.5s] {ydev:.3e}");
    println!("phi_hat {:.4?}", ph.as_slice());
    Ok(())
}
