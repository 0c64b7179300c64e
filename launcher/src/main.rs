use rtarm_launcher::{runner, scenario::Scenario};
fn main() -> anyhow::Result<()> {
    let path = std::env::args().nth(1).unwrap();
    let s = Scenario::load(std::path::Path::new(&path))?;
    let t = std::time::Instant::now();
    let tr = runner::run(&s)?;
    eprintln!("ran {} ticks in {:?}, fault {:?}", tr.samples.len(), t.elapsed(), tr.fault);
    let mut max_late = 0.0f64; let mut max_all = 0.0f64; let mut proj = 0; let mut viol = 0; let mut min_beta = f64::INFINITY; let mut maxsteps = 0; let mut sumsteps = 0u64;
    for smp in &tr.samples {
        let e = smp.telemetry.e.norm();
        max_all = max_all.max(e);
        if smp.telemetry.t_s >= 35.0 { max_late = max_late.max(e); }
        if smp.telemetry.projection_active { proj += 1; maxsteps = maxsteps.max(smp.telemetry.projection_newton_steps); sumsteps += smp.telemetry.projection_newton_steps as u64; }
        if smp.telemetry.t_s >= 1.0 { min_beta = min_beta.min(smp.telemetry.beta); }
        let th = smp.plant.theta; let l = s.controller.limits;
        for i in 0..3 { if th[i] < l.min_rad[i] - 1e-6 || th[i] > l.max_rad[i] + 1e-6 { viol += 1; break; } }
    }
    let last = tr.samples.last().unwrap();
    eprintln!("max|e| {max_all:.4e} late {max_late:.4e} proj {proj} viol {viol} minbeta {min_beta:.4}");
    eprintln!("steps max {maxsteps} mean {}", sumsteps as f64 / proj.max(1) as f64);
    eprintln!("phi_hat {:?}", last.telemetry.phi_hat.as_slice());
    eprintln!("phi     {:?}", tr.phi_true.as_slice());
    Ok(())
}
