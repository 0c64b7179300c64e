//! Cost of the chain's model kernels on the Franka Panda (`deploy/robots/panda.urdf`,
//! `panda_link0` -> `panda_hand`, n = 7): `rnea`, `mass_matrix` (CRBA), `regressor`,
//! `h_regressor`, `momentum_regressor`, and for the record `mass_matrix_dot_regressor`
//! (h_regressor is `regressor(q, qd, 0) - mass_matrix_dot_regressor(q, qd, qd)`),
//! `coriolis_matrix` and `point_jacobian_dot`.
//!
//! The states (q in [-2, 2], qd in [-3, 3], qdd in [-5, 5], 1000 of them, a fixed
//! xorshift seed) are the same kind `tests/python/pinocchio_bench.py` times Pinocchio
//! on; each iteration takes the next state.
//!
//! * criterion: the time of one call per kernel;
//! * a percentile pass: every call timed on its own with `Instant` (20 000 calls per
//!   kernel), the median of an empty timed call measured alongside subtracted,
//!   printed as median and p99 in microseconds (the numbers of docs/model.md,
//!   "Benchmarks").
//!
//! Run: `cargo bench -p rtarm-model --bench chain` (`-- --quick` for a short run).

use criterion::{criterion_group, Criterion};
use nalgebra::Vector3;
use rtarm_model::chain::{Chain, JVec};
use rtarm_model::urdf::chain_from_urdf_str;
use std::hint::black_box;
use std::time::Instant;

const STATES: usize = 1000;
const TIMED_CALLS: usize = 20_000;
const OFFSET: [f64; 3] = [0.01, -0.02, 0.1034];

fn panda() -> Chain {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/robots/panda.urdf");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {path}: {e}"));
    chain_from_urdf_str(&text, "panda_link0", "panda_hand").expect("the Panda URDF reads")
}

struct State {
    q: JVec,
    qd: JVec,
    qdd: JVec,
}

fn states(n: usize) -> Vec<State> {
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let mut v = |scale: f64| {
        let mut x = JVec::zeros();
        for i in 0..n {
            x[i] = scale * next();
        }
        x
    };
    (0..STATES).map(|_| State { q: v(2.0), qd: v(3.0), qdd: v(5.0) }).collect()
}

type Kernel = fn(&Chain, &State) -> f64;

/// The kernels, each reduced to one number so nothing is optimised away
/// (`black_box` on the whole output as well).
fn kernels() -> Vec<(&'static str, Kernel)> {
    vec![
        ("rnea", |c, s| black_box(c.rnea(&s.q, &s.qd, &s.qdd))[0]),
        ("mass_matrix (CRBA)", |c, s| black_box(c.mass_matrix(&s.q))[(0, 0)]),
        ("regressor", |c, s| black_box(c.regressor(&s.q, &s.qd, &s.qdd))[(0, 0)]),
        ("h_regressor", |c, s| black_box(c.h_regressor(&s.q, &s.qd))[(0, 0)]),
        ("momentum_regressor", |c, s| black_box(c.momentum_regressor(&s.q, &s.qd))[(0, 0)]),
        ("mass_matrix_dot_regressor", |c, s| black_box(c.mass_matrix_dot_regressor(&s.q, &s.qd, &s.qd))[(0, 0)]),
        ("coriolis_matrix", |c, s| black_box(c.coriolis_matrix(&s.q, &s.qd))[(0, 0)]),
        ("point_jacobian_dot", |c, s| black_box(c.point_jacobian_dot(&s.q, &s.qd, &Vector3::from(OFFSET)))[(0, 0)]),
    ]
}

fn bench_kernels(c: &mut Criterion) {
    let chain = panda();
    let st = states(chain.n());
    let mut group = c.benchmark_group("panda");
    for (name, f) in kernels() {
        let mut k = 0usize;
        group.bench_function(name, |b| {
            b.iter(|| {
                k = (k + 1) % STATES;
                f(black_box(&chain), black_box(&st[k]))
            })
        });
    }
    group.finish();
}

fn quantile(sorted: &[u64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize] as f64
}

/// Per-call wall times (ns) of `f` over `TIMED_CALLS` calls, sorted.
fn timed(chain: &Chain, st: &[State], f: impl Fn(&Chain, &State) -> f64) -> Vec<u64> {
    let mut ns = Vec::with_capacity(TIMED_CALLS);
    let mut acc = 0.0;
    for i in 0..TIMED_CALLS {
        let s = &st[i % STATES];
        let t0 = Instant::now();
        acc += f(black_box(chain), black_box(s));
        ns.push(t0.elapsed().as_nanos() as u64);
    }
    black_box(acc);
    ns.sort_unstable();
    ns
}

fn percentiles() {
    let chain = panda();
    let st = states(chain.n());
    let empty = timed(&chain, &st, |_, s| black_box(s.q[0]));
    let overhead = quantile(&empty, 0.5);
    println!(
        "rtarm_model::chain on the Panda (n = {}), {TIMED_CALLS} calls per kernel, per call minus the median \
         empty timed call ({:.3} us):",
        chain.n(),
        overhead / 1e3
    );
    println!("  {:<26} {:>10} {:>10}", "kernel", "median us", "p99 us");
    for (name, f) in kernels() {
        // One warm-up pass, then the timed one.
        let _ = timed(&chain, &st, f);
        let ns = timed(&chain, &st, f);
        let us = |p: f64| (quantile(&ns, p) - overhead) / 1e3;
        println!("  {name:<26} {:>10.3} {:>10.3}", us(0.5), us(0.99));
    }
}

criterion_group!(benches, bench_kernels);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    percentiles();
}
