use rtarm_launcher::{runner, scenario::Scenario};
fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let mut s = Scenario::load(std::path::Path::new(&args[1]))?;
    s.controller.rate_hz = args[2].parse()?;
    s.duration_s = args[3].parse()?;
    let every: usize = args[4].parse()?;
    let tr = runner::run(&s)?;
    let y0 = tr.samples[0].telemetry.y;
    for (k, smp) in tr.samples.iter().enumerate() {
        if k % every == 0 {
            let t = smp.telemetry.t_s;
            let yd = (smp.telemetry.y - y0 * (-8.0 * t).exp()).norm();
            println!("t {:.4} |p| {:.3e} ydev {:.3e} |z| {:.3e} |e| {:.3e} proj {} tau {:.3?} m_hat_phi {:.2e} {:.2e} {:.2e} f {:.2e}", t, smp.telemetry.p.norm(), yd, smp.telemetry.z.norm(), smp.telemetry.e.norm(), smp.telemetry.projection_active, smp.tau.as_slice(), smp.telemetry.phi_hat[0], smp.telemetry.phi_hat[1], smp.telemetry.phi_hat[2], smp.telemetry.phi_hat[6]);
        }
    }
    Ok(())
}
