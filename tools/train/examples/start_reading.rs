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

use std::f64::consts::{FRAC_PI_2, PI, TAU};
use std::path::Path;

use anyhow::{Context, Result};
use isochron::PhaseAmplitudeModel;
use isochron_train::anchor::PhaseAnchor;
use isochron_train::{Problem, TrainConfig};

/// The signed difference a − b on the circle, in (−π, π].
fn circ(a: f64, b: f64) -> f64 {
    (a - b + PI).rem_euclid(TAU) - PI
}

#[derive(Default)]
struct Tally {
    runs: usize,
    read: f64,
    read_off: usize,
    nearest: f64,
    nearest_off: usize,
}

impl Tally {
    fn add(&mut self, read: f64, nearest: f64) {
        self.runs += 1;
        self.read += read.abs();
        self.read_off += usize::from(read.abs() > FRAC_PI_2);
        self.nearest += nearest.abs();
        self.nearest_off += usize::from(nearest.abs() > FRAC_PI_2);
    }
    fn line(&self, name: &str) -> String {
        let n = self.runs.max(1) as f64;
        format!(
            "{name}: {} starts; the encoder {:.2} rad off in the mean, {} beyond a quarter turn; the nearest point of \
             the decoded cycle {:.2} rad, {}",
            self.runs,
            self.read / n,
            self.read_off,
            self.nearest / n,
            self.nearest_off
        )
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
    let theta_at = |i: usize| f64::from(anchor.target[2 * i + 1]).atan2(f64::from(anchor.target[2 * i]));
    let (mut first, mut sin, mut cos) = (0, 0.0, 0.0);
    for (run, phase) in all.trajectories.iter().zip(&anchor.runs) {
        let len = run.data.len() / n;
        if phase.is_some_and(|p| p.anchored) {
            let off = model.encode(&run.data[(len - 1) * n..])?[0] - theta_at(first) - w * (len - 1) as f64;
            (sin, cos) = (sin + off.sin(), cos + off.cos());
            first += len;
        }
    }
    let origin = f64::atan2(sin, cos);
    println!("the model's phase origin lies {origin:+.3} rad from the data's (read at the runs' last samples)");
    let mut first = 0;
    let (mut train, mut held_out) = (Tally::default(), Tally::default());
    for (j, (run, phase)) in all.trajectories.iter().zip(&anchor.runs).enumerate() {
        let len = run.data.len() / n;
        let at = first;
        if phase.is_some_and(|p| p.anchored) {
            first += len;
        }
        let Some(p) = phase.filter(|p| p.anchored) else { continue };
        let theta = theta_at(at) + origin;
        let read = circ(model.encode(&run.data[..n])?[0], theta);
        let pos = &run.data[..3.min(n)];
        let nearest = (0..grid)
            .min_by(|&a, &b| {
                let d = |k: usize| (0..pos.len()).map(|i| (f64::from(cycle[k * n + i]) - pos[i]).powi(2)).sum::<f64>();
                d(a).total_cmp(&d(b))
            })
            .map(|k| circ(k as f64 * TAU / grid as f64, theta))
            .unwrap_or(f64::NAN);
        let steps = len.min(pb.cfg.train.eval_horizon());
        let pred = model.rollout(&run.data[..n], steps)?;
        let rollout = isochron::model::rollout_phase_error(&run.data[..steps * n], &pred, n, pb.dt, pb.omega[0]);
        let held = j >= pb.train.trajectories.len();
        println!(
            "run {j}{}: start read {read:+.2} rad, nearest cycle point {nearest:+.2}, rollout {} (run on the cycle \
             within {:.3} std)",
            if held { " (held out)" } else { "" },
            rollout.map_or("not read".into(), |e| format!("{e:+.2}")),
            p.residual
        );
        if held { &mut held_out } else { &mut train }.add(read, nearest);
    }
    println!("{}", train.line("training runs"));
    println!("{}", held_out.line("held-out runs"));
    Ok(())
}
