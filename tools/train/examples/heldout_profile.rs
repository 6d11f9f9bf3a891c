//! Where an exported model's held-out error lies on a fresh set of a built-in system (the set of
//! `isochron-train eval --fresh N`, the same generator seed): the RMS error over the
//! trajectories at steps along the rollout, the score with the first steps' error removed (what
//! the transient from the start costs), and the worst trajectories with their starts.
//!
//! ```sh
//! cargo run --release -p isochron-train --example heldout_profile -- \
//!     config/train/stuart_landau.toml MODEL_DIR 200 25
//! ```

use std::path::Path;

use anyhow::{Context, Result, bail};
use isochron_model::PhaseAmplitudeModel;
use isochron_train::TrainConfig;
use isochron_train::systems::FRESH_SEED;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let [_, config, model, count, head] = &args[..] else {
        bail!("usage: heldout_profile CONFIG.toml MODEL_DIR TRAJECTORIES FIRST_STEPS")
    };
    let (cfg, _) = TrainConfig::load(Path::new(config))?;
    let model = PhaseAmplitudeModel::load(Path::new(model))?;
    let count: usize = count.parse().context("TRAJECTORIES")?;
    let head: usize = head.parse().context("FIRST_STEPS")?;
    let Some((system, protocol)) = cfg.data.generated() else { bail!("{config} reads CSV, not a built-in system") };
    let fresh = system.fresh(protocol, count, FRESH_SEED);
    let n = model.card().n_obs();
    let steps = cfg.train.eval_horizon().min(protocol.steps);
    // Per step, the squared error summed over trajectories; per trajectory, its RMSE whole and
    // with the first `head` steps counted as exact.
    let mut by_step = vec![0.0; steps];
    let mut scores = Vec::new();
    for t in &fresh.trajectories {
        let pred = model.rollout(&t.data[..n], steps)?;
        let (mut whole, mut past) = (0.0, 0.0);
        for (k, sum) in by_step.iter_mut().enumerate() {
            let e: f64 = (0..n).map(|i| (t.data[k * n + i] - pred[k * n + i]).powi(2)).sum();
            *sum += e;
            whole += e;
            if k >= head {
                past += e;
            }
        }
        scores.push(((whole / steps as f64).sqrt(), (past / steps as f64).sqrt(), &t.data[..n]));
    }
    let mean = |f: fn(&(f64, f64, &[f64])) -> f64| scores.iter().map(f).sum::<f64>() / scores.len() as f64;
    println!(
        "{count} fresh trajectories (seed {FRESH_SEED}), {steps} steps: RMSE {:.4} in the mean; {:.4} with the first {head} \
         steps counted exact",
        mean(|s| s.0),
        mean(|s| s.1)
    );
    let marks: Vec<usize> = (0..head.min(steps))
        .step_by(head.div_ceil(5).max(1))
        .chain((head..steps).step_by((steps / 10).max(1)))
        .collect();
    for k in marks {
        println!("  step {k:4}: RMS over the trajectories {:.4}", (by_step[k] / count as f64).sqrt());
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|a, b| scores[*b].0.total_cmp(&scores[*a].0));
    println!("worst trajectories (RMSE, start):");
    for &i in order.iter().take(8) {
        let start: Vec<String> = scores[i].2.iter().map(|v| format!("{v:+.3}")).collect();
        println!("  {i:4}  {:.4}  [{}]", scores[i].0, start.join(", "));
    }
    Ok(())
}
