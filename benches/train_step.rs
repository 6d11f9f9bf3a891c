//! One training step (the encoder and one batched decoder pass over both latent sets, six
//! losses, Adam) of both shipped workload shapes, at hidden 128 and 512:
//! - the limit cycle of `config/train/limit_cycle.toml`: 64 windows × 100 steps, 2 observables,
//!   a latent of 2;
//! - the lemniscate of `config/train/lemniscate.toml`: 64 windows × 300 steps, 6 observables,
//!   a latent of 32 (`lemniscate_transients.toml` has the same shapes).
//!
//! Each through the trainer's fused step (`fused`, hand-derived gradients) and, with
//! `--features burn`, through burn's autodiff (`autodiff`, the reference it is checked against).
//!
//! `cargo bench --bench train_step` (`-- lemniscate` for one workload; `--features burn --
//! autodiff` for the reference). criterion keeps each figure in `target/criterion/train_step/<name>/new/
//! estimates.json`. The PyTorch anchor for the same shapes is
//! `../shared/bench/torch_train_step.py`; docs/RESULTS.md has both.

use criterion::{Criterion, criterion_group, criterion_main};
use isochron_train::train::Trainer;
use isochron_train::{Problem, TrainConfig};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn problem(config: &str, hidden: usize) -> Problem {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/train").join(config);
    let (mut cfg, text) = TrainConfig::load(&path).expect("config");
    cfg.model.hidden = vec![hidden, hidden];
    Problem::new(cfg, text).expect("problem")
}

fn bench(c: &mut Criterion) {
    // As isochron-train does (its `main`): freed pages are kept for the next step.
    isochron_train::alloc::keep_freed_pages();
    let mut group = c.benchmark_group("train_step");
    group.sample_size(10);
    for (name, config) in [("limit_cycle", "limit_cycle.toml"), ("lemniscate", "lemniscate.toml")] {
        for hidden in [128, 512] {
            let pb = problem(config, hidden);
            let mut trainer = Trainer::new(&pb, 0);
            let mut it = 0;
            group.bench_function(format!("{name}_hidden{hidden}_fused"), |b| {
                b.iter(|| {
                    it += 1;
                    trainer.step(it, 1e-3)
                })
            });
            #[cfg(feature = "burn")]
            {
                let mut reference = isochron_train::reference::AutodiffTrainer::new(&pb, 0);
                group.bench_function(format!("{name}_hidden{hidden}_autodiff"), |b| {
                    b.iter(|| {
                        it += 1;
                        reference.step(it, 1e-3)
                    })
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
