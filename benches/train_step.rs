//! One training step of the limit-cycle workload of `config/train/limit_cycle.toml` (64
//! windows × 100 steps, the encoder and one batched decoder pass over both latent sets, six
//! losses, Adam), at hidden 128 and 512.
//!
//! `cargo bench --bench train_step`

use criterion::{Criterion, criterion_group, criterion_main};
use isochron_train::{Problem, TrainConfig, train::Trainer};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn problem(hidden: usize) -> Problem {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/train/limit_cycle.toml");
    let (mut cfg, text) = TrainConfig::load(&path).expect("config");
    cfg.model.hidden = vec![hidden, hidden];
    Problem::new(cfg, text).expect("problem")
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("train_step");
    group.sample_size(10);
    for hidden in [128, 512] {
        let pb = problem(hidden);
        let mut trainer = Trainer::new(&pb, 0);
        let mut it = 0;
        group.bench_function(format!("limit_cycle_hidden{hidden}"), |b| {
            b.iter(|| {
                it += 1;
                trainer.step(it, 1e-3)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
