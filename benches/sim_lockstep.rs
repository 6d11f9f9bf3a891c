//! Simulator speed: one 20 ms control period (10 physics steps at 500 Hz, Menagerie servo,
//! gravity, implicit integration) per iteration. Real-time factor = 20 ms / time per period.
//!
//! `cargo bench --bench sim_lockstep`

use criterion::{Criterion, criterion_group, criterion_main};
use ur5e::JointVec;
use ur5e_sim::config::SimConfig;
use ur5e_sim::sim::Sim;

fn bench(c: &mut Criterion) {
    let cfg = SimConfig::default();
    let mut sim = Sim::new(&cfg, 0);
    let mut k = 0u64;
    c.bench_function("sim_control_period_500hz", |b| {
        b.iter(|| {
            k += 1;
            let mut q = JointVec::from(ur5e::HOME);
            q[0] += 0.1 * (k as f64 * 0.02).sin();
            sim.offer_target(q, JointVec::zeros());
            for _ in 0..10 {
                sim.step();
            }
            sim.q[0]
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
