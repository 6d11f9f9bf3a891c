//! Helpers shared by the cross-crate tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use isochron_train::{Problem, TrainConfig, artifact, train};

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Loads a shipped training config, with optional overrides of iterations and seed.
pub fn problem(config: &str, iterations: Option<usize>, hidden: Option<Vec<usize>>) -> Problem {
    let (mut cfg, text) = TrainConfig::load(&repo().join(config)).expect("config loads");
    if let Some(i) = iterations {
        cfg.train.iterations = i;
    }
    if let Some(h) = hidden {
        cfg.model.hidden = h;
    }
    Problem::new(cfg, text).expect("problem builds")
}

/// Trains `pb` and writes the model directory into `dir`; returns the burn-side held-out RMSE.
pub fn train_and_export(pb: &Problem, dir: &Path) -> (train::Trained, f64) {
    let trained = train::train(pb, pb.cfg.seed, pb.cfg.train.iterations, |_| {}, |_, _| {});
    let rmse = trained.evals.last().unwrap().1;
    artifact::write(dir, pb, &trained, rmse).expect("export passes the parity check");
    (trained, rmse)
}
