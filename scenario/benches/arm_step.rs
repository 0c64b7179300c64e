//! `ArmController::step` latency on the Franka Panda (7 joints, m = 3, adaptation and the
//! joint-limit sub-task on, gravity, 77 parameters): the panda-payload scenario is run in
//! closed loop to record the states the controller sees, then replayed into a fresh
//! controller, so every measured tick does the work it did in the real run.
//!
//! * criterion: median time of one tick over the recorded sequence;
//! * a percentile pass: every tick of the 30 s run timed on its own, p50 / p99 / p99.9 / max
//!   for all ticks and separately for the ticks where the projection is active.
//!
//! Run: `cargo bench -p rtarm-scenario --bench arm_step` (`-- --quick` for a smoke run).
//! Goal (issue 14): median <= 20 us, p99 <= 100 us including the projection ticks.

use criterion::{criterion_group, Criterion};
use rtarm_control::arm::{ArmController, ArmStateN};
use rtarm_scenario::arm::{run_arm, ArmScenario, LoadedArmScenario};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

fn recorded(duration_s: f64) -> (LoadedArmScenario, Vec<(f64, ArmStateN, bool)>) {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/panda-payload.toml");
    let mut s = ArmScenario::load(&p).expect("scenario");
    s.scenario.duration_s = duration_s;
    let tr = run_arm(&s).expect("run");
    let states = tr
        .samples
        .iter()
        .map(|m| {
            let st = ArmStateN { q: m.plant.q, qd: m.plant.qd, x: m.plant.x, x_dot: m.plant.x_dot };
            (m.telemetry.t_s, st, m.telemetry.projection_active)
        })
        .collect();
    (s, states)
}

fn fresh(s: &LoadedArmScenario) -> ArmController {
    ArmController::new(s.scenario.controller.clone(), s.chain.clone(), None).unwrap()
}

fn quick() -> bool {
    std::env::args().any(|a| a == "--quick")
}

fn bench_step(c: &mut Criterion) {
    let (s, states) = recorded(if quick() { 2.0 } else { 30.0 });
    let start = fresh(&s);
    let mut law = start.clone();
    let mut k = 0usize;
    c.bench_function("arm_step_panda_payload", |b| {
        b.iter(|| {
            if k == states.len() {
                law = start.clone();
                k = 0;
            }
            let (t, st, _) = &states[k];
            k += 1;
            black_box(law.step(*t, black_box(st)).unwrap())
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
    let duration = if quick() { 2.0 } else { 30.0 };
    let (s, states) = recorded(duration);
    let (mut all, mut proj, mut plain) = (Vec::new(), Vec::new(), Vec::new());
    let mut law = fresh(&s);
    for (t, st, active) in &states {
        let t0 = Instant::now();
        let out = law.step(*t, st).unwrap();
        let dt = t0.elapsed().as_nanos() as u64;
        black_box(out);
        all.push(dt);
        if *active { proj.push(dt) } else { plain.push(dt) }
    }
    println!("arm step, panda-payload ({duration} s at 1 kHz), per-tick wall time:");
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
