//! Explore estimator settings on a scenario and print its summary as JSON:
//!
//! `cargo run --release -p rtarm-scenario --example tune -- FILE [paper | g_J g_m g_h g_f] [i_min] [m_min] [rate_hz] [duration_s]`
//!
//! `paper` selects the literal Gamma(t0) = I_9 on phi; four numbers give a link-data-diagonal
//! Gamma(t0) with one value per kind of coordinate (second moments, masses, first moments,
//! friction), in SI units squared. docs/controller.md's Gamma(t0) table was made with this.
use rtarm_control::Gamma0;
use rtarm_scenario::{runner, scenario::Scenario, summary::Summary};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).ok_or_else(|| anyhow::anyhow!("usage: tune FILE [...]"))?;
    let mut s = Scenario::load(std::path::Path::new(path))?;
    let num = |i: usize| -> anyhow::Result<Option<f64>> { args.get(i).map(|a| a.parse::<f64>()).transpose().map_err(Into::into) };
    match args.get(2).map(String::as_str) {
        Some("paper") => s.controller.estimator.gamma0 = Gamma0::PaperPhiIdentity { null_space_information: 1.0 },
        Some(_) => {
            let g = |i: usize| -> anyhow::Result<f64> { num(i)?.ok_or_else(|| anyhow::anyhow!("need four Gamma(t0) values")) };
            let (gj, gm, gh, gf) = (g(2)?, g(3)?, g(4)?, g(5)?);
            s.controller.estimator.gamma0 = Gamma0::LinkDataDiagonal { diagonal: [gj, gm, gh, gj, gm, gh, gj, gf, gf, gf] };
        }
        None => {}
    }
    if let Some(v) = num(6)? { s.controller.estimator.inertia_floor_kgm2 = v; }
    if let Some(v) = num(7)? { s.controller.estimator.mass_floor_kg = v; }
    if let Some(v) = num(8)? { s.controller.rate_hz = v; }
    if let Some(v) = num(9)? { s.duration_s = v; }
    s.validate()?;
    let t = std::time::Instant::now();
    let tr = runner::run(&s)?;
    eprintln!("ran in {:?}", t.elapsed());
    let summary = Summary::new(&s, &tr);
    println!("{}", summary.human_line());
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}
