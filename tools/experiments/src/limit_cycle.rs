//! The simple limit cycle (the paper's Fig. 5): held-out RMSE against the amount of training
//! data and against α, and the learned vector field against the true one.

use std::path::Path;

use anyhow::Result;
use isochron_model::PhaseAmplitudeModel;

use crate::figure::{self, Plot, Series};
use crate::jobs::{self, Job};
use crate::{Budget, results};

/// Held-out trajectories in every run: the reference protocol's 250 (100 steps each).
const TEST_TRAJECTORIES: usize = 250;
const STEPS: usize = 100;

fn job(base: &isochron_train::TrainConfig, text: &str, data_steps: usize, alpha: f64, b: &Budget) -> Job {
    let mut cfg = base.clone();
    let train = data_steps / STEPS;
    cfg.data.trajectories = Some(train + TEST_TRAJECTORIES);
    cfg.data.steps = Some(STEPS);
    cfg.data.train_fraction = train as f64 / (train + TEST_TRAJECTORIES) as f64;
    cfg.data.alpha = Some(alpha);
    // λ = 2α is the system's exponent; ω stays 2 rad/s.
    cfg.estimation.lambda_range = Some([2.0 * alpha, 2.0 * alpha]);
    cfg.train.eval_every = 0;
    Job {
        label: format!("limit cycle, {} k steps, α = {alpha}", data_steps / 1000),
        cfg,
        config_text: text.to_string(),
        iterations: b.study_iters,
        out: None,
    }
}

pub fn run(b: &Budget, figures: &Path, work: &Path) -> Result<String> {
    let (base, text) = jobs::load("config/train/limit_cycle.toml")?;
    let sizes: &[usize] = if b.quick { &[5_000, 10_000] } else { &[5_000, 10_000, 50_000, 100_000] };
    let alphas: &[f64] = if b.quick { &[1.0] } else { &[0.5, 1.0, 2.0] };
    let mut list: Vec<Job> = sizes.iter().map(|&s| job(&base, &text, s, 1.0, b)).collect();
    let largest = *sizes.last().expect("sizes");
    let field_dir = work.join("limit_cycle_field");
    for &a in alphas {
        let mut j = job(&base, &text, largest, a, b);
        if a == 1.0 {
            j.out = Some(field_dir.clone());
        }
        list.push(j);
    }
    // α = 1 at the largest size appears in both studies: train it once.
    let dup = sizes.len() - 1;
    list.remove(dup);
    let out = jobs::run(list, b.threads)?;
    let alpha_one = sizes.len() - 1 + alphas.iter().position(|&a| a == 1.0).expect("α = 1 is studied");
    let mut size_rows = Vec::new();
    for (i, &s) in sizes.iter().enumerate() {
        let o = if i == dup { &out[alpha_one] } else { &out[i] };
        size_rows.push(vec![format!("{} k", s / 1000), format!("{}", s / STEPS), format!("{:.4}", o.rmse)]);
    }
    let mut alpha_rows = Vec::new();
    for (k, &a) in alphas.iter().enumerate() {
        let o = &out[sizes.len() - 1 + k];
        alpha_rows.push(vec![
            format!("{a}"),
            format!("{}", 2.0 * a),
            format!("{:.4}", o.rmse),
            format!("{:.4}", o.rmse / a.sqrt()),
        ]);
    }
    let curve: Vec<(f64, f64)> =
        sizes.iter().zip(&size_rows).map(|(&s, r)| ((s as f64).log10(), r[2].parse().unwrap_or(f64::NAN))).collect();
    figure::write(
        &figures.join("limit_cycle_data_size"),
        &Plot {
            title: "Simple limit cycle: held-out RMSE vs training data".into(),
            x_label: "log10(training steps)".into(),
            y_label: "RMSE".into(),
            series: vec![Series::line("held-out RMSE", curve)],
        },
    )?;
    let field = vector_field(&field_dir, figures)?;
    Ok(format!(
        "Simple limit cycle (ω = 2 rad/s), config/train/limit_cycle.toml with {} iterations per run \
         (shipped: {}), seed {}; {TEST_TRAJECTORIES} held-out trajectories of {STEPS} steps in every \
         run (the paper tests on 100 × 400). Figures: `docs/figures/limit_cycle_data_size.*`, \
         `docs/figures/limit_cycle_field.*`.\n\n**RMSE vs training data (α = 1)**\n\n{}\n**RMSE vs α \
         ({} k steps)** — the cycle's radius is √α, so the last column divides by it.\n\n{}\n\
         **Vector field** (α = 1, {} k steps): over a 21 × 21 grid on [−2, 2]², points with \
         0.3 ≤ |x| ≤ 2, the learned field d/dt ζ(flow(h(x), t)) at t = 0 against the true \
         one: median relative error {:.3}, 90th percentile {:.3}; median angle error {:.1}°.\n",
        b.study_iters,
        base.train.iterations,
        base.seed,
        results::table(&["training steps", "trajectories", "held-out RMSE"], &size_rows),
        largest / 1000,
        results::table(&["α", "λ (rad/s)", "held-out RMSE", "RMSE / √α"], &alpha_rows),
        largest / 1000,
        field.median,
        field.p90,
        field.median_angle_deg
    ))
}

struct FieldError {
    median: f64,
    p90: f64,
    median_angle_deg: f64,
}

fn true_field(x: f64, y: f64) -> (f64, f64) {
    let (alpha, omega) = (1.0, 2.0);
    let r2 = x * x + y * y;
    (alpha * x - omega * y - x * r2, omega * x + alpha * y - y * r2)
}

/// Compares the learned field (central difference of the decoded flow, δ = 20 ms) with the
/// true one and draws both as arrows.
fn vector_field(model_dir: &Path, figures: &Path) -> Result<FieldError> {
    let model = PhaseAmplitudeModel::load(model_dir)?;
    let delta = 0.02;
    let mut rel = Vec::new();
    let mut ang = Vec::new();
    let (mut learned_arrows, mut true_arrows) = (Vec::new(), Vec::new());
    let n = 21;
    for i in 0..n {
        for j in 0..n {
            let (x, y) = (-2.0 + 4.0 * i as f64 / (n - 1) as f64, -2.0 + 4.0 * j as f64 / (n - 1) as f64);
            let r = (x * x + y * y).sqrt();
            if !(0.3..=2.0).contains(&r) {
                continue;
            }
            let z0 = model.encode(&[x, y])?;
            let mut zp = z0.clone();
            let mut zm = z0.clone();
            model.flow().advance(&mut zp, delta);
            model.flow().advance(&mut zm, -delta);
            let (xp, xm) = (model.decode(&wrap(&zp, 1))?, model.decode(&wrap(&zm, 1))?);
            let v = ((xp[0] - xm[0]) / (2.0 * delta), (xp[1] - xm[1]) / (2.0 * delta));
            let t = true_field(x, y);
            let tn = (t.0 * t.0 + t.1 * t.1).sqrt();
            rel.push(((v.0 - t.0).powi(2) + (v.1 - t.1).powi(2)).sqrt() / tn.max(1e-9));
            let vn = (v.0 * v.0 + v.1 * v.1).sqrt();
            ang.push(((v.0 * t.0 + v.1 * t.1) / (vn * tn).max(1e-12)).clamp(-1.0, 1.0).acos().to_degrees());
            // Arrows scaled to a common length for legibility.
            let s = 0.15;
            true_arrows.extend([(x, y), (x + s * t.0 / tn.max(1e-9), y + s * t.1 / tn.max(1e-9))]);
            learned_arrows.extend([(x, y), (x + s * v.0 / vn.max(1e-9), y + s * v.1 / vn.max(1e-9))]);
        }
    }
    let circle: Vec<(f64, f64)> =
        (0..=100).map(|k| std::f64::consts::TAU * k as f64 / 100.0).map(|a| (a.cos(), a.sin())).collect();
    figure::write(
        &figures.join("limit_cycle_field"),
        &Plot {
            title: "Simple limit cycle: learned vs true vector field (unit arrows)".into(),
            x_label: "x1".into(),
            y_label: "x2".into(),
            series: vec![
                Series { name: "true".into(), points: true_arrows, segments: true },
                Series { name: "learned".into(), points: learned_arrows, segments: true },
                Series::line("limit cycle", circle),
            ],
        },
    )?;
    Ok(FieldError {
        median: percentile(&mut rel, 0.5),
        p90: percentile(&mut rel, 0.9),
        median_angle_deg: percentile(&mut ang, 0.5),
    })
}

fn wrap(z: &[f64], phases: usize) -> Vec<f64> {
    z.iter().enumerate().map(|(i, &v)| if i < phases { isochron_model::latent::phase::wrap(v) } else { v }).collect()
}

pub fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}
