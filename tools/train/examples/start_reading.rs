//! Where an exported one-phase model reads each demonstration's start, against the phase the
//! run itself shows (its clock, read on the cycle by `isochron_train::anchor`), for the
//! config's training and held-out runs; beside it, the phase of the point of the model's
//! decoded cycle nearest the start's position (its first three observables: what a reading by
//! position alone gives), and the open-loop rollout's phase error past the transient.
//!
//! ```sh
//! cargo run --release -p isochron-train --example start_reading -- \
//!     config/train/lemniscate_transients.toml models/lemniscate
//! ```

use std::f64::consts::TAU;
use std::path::Path;

use anyhow::{Context, Result};
use isochron_model::PhaseAmplitudeModel;
use isochron_model::latent::phase::shortest;
use isochron_train::anchor::PhaseAnchor;
use isochron_train::verdict::StartPhases;
use isochron_train::{Problem, TrainConfig};

/// One line of a summary: the encoder's readings against the nearest cycle point's.
fn line(name: &str, read: &[Option<f64>], nearest: &[Option<f64>]) -> String {
    match (StartPhases::of(read), StartPhases::of(nearest)) {
        (Some(r), Some(c)) => format!(
            "{name}: {} starts; the encoder {:.2} rad off in the mean, {} beyond a quarter turn; the nearest point of \
             the decoded cycle {:.2} rad, {}",
            r.read, r.mean, r.off, c.mean, c.off
        ),
        _ => format!("{name}: no start read"),
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let [_, config, model] = &args[..] else { anyhow::bail!("usage: start_reading CONFIG.toml MODEL_DIR") };
    let (cfg, text) = TrainConfig::load(Path::new(config))?;
    let pb = Problem::new(cfg, text)?;
    let model = PhaseAmplitudeModel::load(Path::new(model))?;
    let (n, m) = (pb.spec.n_obs, pb.spec.latent_dim);
    // The runs' phases, training and held-out read against one cycle.
    let mut all = pb.train.clone();
    all.trajectories.extend(pb.test.trajectories.iter().cloned());
    let anchor = PhaseAnchor::new(&all, pb.omega[0], &pb.mean, &pb.std).context("reading the runs' phases")?;
    // The model's cycle at 512 phases, and where its phase origin lies from the data's (the
    // encoder's reading of the runs' last samples, on the cycle, in the circular mean).
    let grid = 512;
    let z: Vec<f32> = (0..grid)
        .flat_map(|k| {
            let mut row = vec![0f32; m];
            row[0] = (k as f64 * TAU / grid as f64) as f32;
            row
        })
        .collect();
    let cycle = model.decode_batch(&z)?;
    let w = pb.omega[0] * pb.dt;
    let on_cycle = || {
        all.trajectories
            .iter()
            .zip(&anchor.runs)
            .enumerate()
            .filter_map(|(j, (run, p))| Some((j, run, p.filter(|p| p.anchored())?)))
    };
    let (mut sin, mut cos) = (0.0, 0.0);
    for (_, run, p) in on_cycle() {
        let len = run.data.len() / n;
        let off = shortest(p.theta + w * (len - 1) as f64, model.encode(&run.data[(len - 1) * n..])?[0]);
        (sin, cos) = (sin + off.sin(), cos + off.cos());
    }
    let origin = f64::atan2(sin, cos);
    println!("the model's phase origin lies {origin:+.3} rad from the data's (read at the runs' last samples)");
    let (mut read, mut nearest) = ([Vec::new(), Vec::new()], [Vec::new(), Vec::new()]);
    for (j, run, p) in on_cycle() {
        let len = run.data.len() / n;
        let theta = p.theta + origin;
        let start = shortest(theta, model.encode(&run.data[..n])?[0]);
        let pos = &run.data[..3.min(n)];
        let near = (0..grid)
            .min_by(|&a, &b| {
                let d = |k: usize| (0..pos.len()).map(|i| (f64::from(cycle[k * n + i]) - pos[i]).powi(2)).sum::<f64>();
                d(a).total_cmp(&d(b))
            })
            .map(|k| shortest(theta, k as f64 * TAU / grid as f64))
            .unwrap_or(f64::NAN);
        let steps = len.min(pb.cfg.train.eval_horizon());
        let pred = model.rollout(&run.data[..n], steps)?;
        let rollout = isochron_model::eval::rollout_phase_error(&run.data[..steps * n], &pred, n, pb.dt, pb.omega[0]);
        let held = j >= pb.train.trajectories.len();
        println!(
            "run {j}{}: start read {start:+.2} rad, nearest cycle point {near:+.2}, rollout {} (run on the cycle \
             within {:.3} std)",
            if held { " (held out)" } else { "" },
            rollout.map_or("not read".into(), |e| format!("{e:+.2}")),
            p.residual
        );
        read[usize::from(held)].push(Some(start));
        nearest[usize::from(held)].push(Some(near));
    }
    println!("{}", line("training runs", &read[0], &nearest[0]));
    println!("{}", line("held-out runs", &read[1], &nearest[1]));
    Ok(())
}
