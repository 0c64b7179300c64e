//! Cost of one 1 kHz control period of the plant simulator: `Plant::step` with
//! 4 RK4 substeps (16 evaluations of Eq. 68, each a 3x3 Cholesky solve) on the
//! paper arm, from theta(t0) = [0.5, 0.5, 3.3] with theta_dot = [1.0, -0.5, 0.8].
//!
//! Each iteration steps a fresh copy of the same plant (`iter_batched`, the copy
//! is not timed), so the measured state never drifts away from the scenario.
//! Criterion reports the median in target/criterion/plant_step/*/new/estimates.json.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use rtarm_model::{ArmGeometry, LinkDataSet, VecN};
use rtarm_plant_sim::{IntegratorConfig, Plant};
use std::hint::black_box;

/// One 1 kHz control period.
const DT_S: f64 = 1e-3;

fn plant_step(c: &mut Criterion) {
    let plant = Plant::new(
        ArmGeometry::PAPER,
        &LinkDataSet::paper(),
        IntegratorConfig { substeps: 4 },
        VecN::new(0.5, 0.5, 3.3),
        VecN::new(1.0, -0.5, 0.8),
    )
    .expect("paper arm is a valid plant");
    let tau = VecN::new(2.0, -1.0, 0.5);
    let mut group = c.benchmark_group("plant_step");
    group.bench_function("paper_arm_1khz_4_substeps", |b| {
        b.iter_batched(
            || plant.clone(),
            |mut p| p.step(black_box(&tau), black_box(DT_S)).expect("step"),
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

criterion_group!(benches, plant_step);
criterion_main!(benches);
