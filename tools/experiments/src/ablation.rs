//! The loss ablation on the simple limit cycle: the ten variants of the reference, each
//! trained with the shipped config (fewer iterations, see `Budget`) on two or more seeds.

use anyhow::Result;
use isochron_train::config::LossSwitches;

use crate::jobs::{self, Job};
use crate::{Budget, results};

/// (label, terms switched off, reference mean RMSE over 5 seeds).
pub const VARIANTS: [(&str, &[&str], f64); 10] = [
    ("all terms", &[], 0.048),
    ("− q1 (Rec, RecDiff, Lat)", &["rec", "rec_diff", "lat"], 0.058),
    ("− q2 (Dec, DecDiff, Enc)", &["dec", "dec_diff", "enc"], 0.043),
    ("− Rec, RecDiff, Dec, DecDiff", &["rec", "rec_diff", "dec", "dec_diff"], 0.050),
    ("− Enc, Lat", &["enc", "lat"], 0.083),
    ("− RecDiff, DecDiff", &["rec_diff", "dec_diff"], 0.064),
    ("− Rec, RecDiff", &["rec", "rec_diff"], 0.056),
    ("− Dec, DecDiff", &["dec", "dec_diff"], 0.047),
    ("− Lat", &["lat"], 0.050),
    ("− Enc", &["enc"], 0.046),
];

pub fn run(b: &Budget) -> Result<String> {
    let (base, text) = jobs::load("config/train/limit_cycle.toml")?;
    let variants: Vec<_> = if b.quick { VARIANTS[..2].to_vec() } else { VARIANTS.to_vec() };
    let mut list = Vec::new();
    for (label, off, _) in &variants {
        for &seed in &b.seeds {
            let mut cfg = base.clone();
            cfg.seed = seed;
            cfg.train.losses = LossSwitches::without(off)?;
            cfg.train.eval_every = 0;
            list.push(Job {
                label: format!("ablation {label}, seed {seed}"),
                cfg,
                config_text: text.clone(),
                iterations: b.ablation_iters,
                out: None,
            });
        }
    }
    let out = jobs::run(list, b.threads)?;
    let mut rows = Vec::new();
    for (i, (label, _, reference)) in variants.iter().enumerate() {
        let r: Vec<f64> = out[i * b.seeds.len()..(i + 1) * b.seeds.len()].iter().map(|o| o.rmse).collect();
        let mean = r.iter().sum::<f64>() / r.len() as f64;
        rows.push(vec![
            label.to_string(),
            format!("{mean:.4}"),
            r.iter().map(|v| format!("{v:.4}")).collect::<Vec<_>>().join(" "),
            format!("{reference:.3}"),
        ]);
    }
    let secs: f64 = out.iter().map(|o| o.seconds).sum();
    Ok(format!(
        "Loss ablation on the simple limit cycle (config/train/limit_cycle.toml, hidden 128, batch 64), \
         {} iterations per run instead of the shipped {} (time budget: {} runs, {:.0} min of training), \
         seeds {:?}. Held-out open-loop RMSE; the reference column is the reference code's mean over 5 \
         seeds at its full schedule, so compare the ordering, not the level.\n\n{}",
        b.ablation_iters,
        base.train.iterations,
        out.len(),
        secs / 60.0,
        b.seeds,
        results::table(&["variant", "mean RMSE", "per seed", "reference"], &rows)
    ))
}
