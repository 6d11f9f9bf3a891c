//! How often a recipe fails: trains each of a range of seeds on a config's schedule up to an
//! iteration (default: its `restart_check`, else the end) and reports, per seed, how many of the
//! decoded cycle's phases the encoder misreads, and each start's phase once past the transient
//! (training and held-out runs, the open-loop rollout against its run).
//!
//! ```sh
//! cargo run --release -p isochron-train --example seed_sweep -- \
//!     --config config/train/lemniscate_transients.toml --seeds 0..20
//! ```

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use clap::Parser;
use isochron_train::train::{Trainer, cycle_misreads, learning_rate, rollout};
use isochron_train::verdict::StartPhases;
use isochron_train::{Problem, TrainConfig};

#[derive(Parser)]
struct Args {
    /// Training config (TOML).
    #[arg(long)]
    config: PathBuf,
    /// Seeds, as START..END (END excluded).
    #[arg(long, default_value = "0..20")]
    seeds: String,
    /// Stop each run after this many iterations of the config's schedule (default: the config's
    /// restart_check, or its whole run).
    #[arg(long)]
    at: Option<usize>,
}

/// Each start's phase error past the transient, summed up as "mean rad / beyond π/2 of read".
fn start_phases(pb: &Problem, net: &isochron_train::net::PaNet, runs: &[isochron_train::data::Trajectory]) -> String {
    let n = pb.spec.n_obs;
    let steps = pb.cfg.train.eval_horizon();
    let pred = rollout(net, pb, &runs.iter().map(|t| &t.data[..n]).collect::<Vec<_>>());
    let errors: Vec<Option<f64>> = runs
        .iter()
        .zip(&pred)
        .map(|(t, p)| isochron_model::eval::rollout_phase_error(&t.data[..steps * n], p, n, pb.dt, pb.omega[0]))
        .collect();
    match StartPhases::of(&errors) {
        Some(p) => format!("{:.2} rad / {} of {}", p.mean, p.off, p.read),
        None => "not read".into(),
    }
}

fn main() -> Result<()> {
    let a = Args::parse();
    let Some((lo, hi)) = a.seeds.split_once("..") else { bail!("--seeds takes START..END, e.g. 0..20") };
    let (lo, hi): (u64, u64) = (lo.parse()?, hi.parse()?);
    let (cfg, text) = TrainConfig::load(&a.config)?;
    let t = cfg.train.clone();
    let at = a.at.unwrap_or(if t.restart_check > 0 { t.restart_check } else { t.iterations }).min(t.iterations);
    let pb = Problem::new(cfg, text)?;
    println!(
        "seed | misread of 256 at iteration {at} | train starts: mean / > π/2 | held-out starts: mean / > π/2 | s"
    );
    let mut clean = 0;
    for seed in lo..hi {
        let started = Instant::now();
        let mut trainer = Trainer::new(&pb, seed);
        trainer.anchored_start();
        for it in 0..at {
            trainer.step(it, learning_rate(&t, it, t.iterations));
        }
        let net = trainer.net();
        let misread = cycle_misreads(&net, &pb.spec).unwrap_or(0);
        clean += usize::from(misread == 0);
        let (train, held_out) =
            (start_phases(&pb, &net, &pb.train.trajectories), start_phases(&pb, &net, &pb.test.trajectories));
        println!("{seed} | {misread} | {train} | {held_out} | {:.0}", started.elapsed().as_secs_f64());
    }
    println!("{clean} of {} seeds read their decoded cycle back at iteration {at}", hi - lo);
    Ok(())
}
