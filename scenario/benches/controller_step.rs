//! Controller `step` latency for the full law (Eqs. 17-66 with the projection of Remark 4).
//!
//! The paper scenario is first run in closed loop to record the states the controller
//! sees; the benchmark then replays those states into a fresh controller, so every
//! measured tick does exactly the work it did in the real run (including the ticks where
//! the projection is active).
//!
//! * criterion: median time of one tick, replaying the recorded sequence;
//! * a percentile pass: every tick of the 45 s run timed on its own, reported as
//!   p50 / p99 / p99.9 / max for all ticks and separately for projection-active ticks.
//!
//! Run: `cargo bench -p rtarm-scenario --bench controller_step` (`-- --quick` for a smoke run).

use criterion::{criterion_group, Criterion};
use rtarm_control::{ArmState, Controller};
use rtarm_scenario::runner;
use rtarm_scenario::scenario::Scenario;
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

fn scenario() -> Scenario {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper-ks2.toml");
    Scenario::load(&p).expect("scenario")
}

fn recorded() -> (Scenario, Vec<(f64, ArmState, bool)>) {
    let s = scenario();
    let tr = runner::run(&s).expect("run");
    let states = tr
        .samples
        .iter()
        .map(|smp| (smp.telemetry.t_s, runner::arm_state(&smp.plant), smp.telemetry.projection_active))
        .collect();
    (s, states)
}

fn bench_step(c: &mut Criterion) {
    let (s, states) = recorded();
    let fresh = Controller::new(s.controller).unwrap();
    let mut ctrl = fresh.clone();
    let mut k = 0usize;
    c.bench_function("controller_step_paper_ks2", |b| {
        b.iter(|| {
            if k == states.len() {
                ctrl = fresh.clone();
                k = 0;
            }
            let (t, st, _) = &states[k];
            k += 1;
            black_box(ctrl.step(*t, black_box(st)).unwrap())
        })
    });
}

fn percentile(sorted: &[u64], q: f64) -> u64 {
    sorted[((sorted.len() as f64 - 1.0) * q).round() as usize]
}

fn report(name: &str, mut ns: Vec<u64>) {
    if ns.is_empty() {
        println!("{name}: no ticks");
        return;
    }
    ns.sort_unstable();
    println!(
        "{name}: n = {}, p50 = {:.2} us, p99 = {:.2} us, p99.9 = {:.2} us, max = {:.2} us",
        ns.len(),
        percentile(&ns, 0.5) as f64 / 1e3,
        percentile(&ns, 0.99) as f64 / 1e3,
        percentile(&ns, 0.999) as f64 / 1e3,
        *ns.last().unwrap() as f64 / 1e3
    );
}

fn percentiles() {
    let (s, states) = recorded();
    let quick = std::env::args().any(|a| a == "--quick");
    let passes = if quick { 1 } else { 5 };
    let (mut all, mut proj, mut plain) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..passes {
        let mut ctrl = Controller::new(s.controller).unwrap();
        for (t, st, active) in &states {
            let t0 = Instant::now();
            let out = ctrl.step(*t, st).unwrap();
            let dt = t0.elapsed().as_nanos() as u64;
            black_box(out);
            all.push(dt);
            if *active { proj.push(dt) } else { plain.push(dt) }
        }
    }
    println!("controller step, paper-ks2 (45 s at 1 kHz), {passes} pass(es), per-tick wall time:");
    report("  all ticks", all);
    report("  projection inactive", plain);
    report("  projection active", proj);
}

criterion_group!(benches, bench_step);

fn main() {
    benches();
    criterion::Criterion::default().configure_from_args().final_summary();
    percentiles();
}
