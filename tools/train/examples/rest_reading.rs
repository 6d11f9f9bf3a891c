//! Where an exported one-phase model's encoder reads a tool stopped on its own cycle: the cycle
//! ζ(φ, 0) at 40 phases, each point encoded as it moves and with its velocity set to zero (a
//! robot at rest there, after a stall or a cut), against φ. A moving point reads back within
//! a few mrad; a point at rest where a figure-eight's branches cross reads the other branch,
//! which is why isochrond reads a tool at rest by its position (`rest_phase_from_position`).
//!
//! ```sh
//! cargo run --release -p isochron-train --example rest_reading -- models/lemniscate
//! ```

use std::f64::consts::TAU;
use std::path::Path;

use anyhow::{Result, bail};
use isochron_model::PhaseAmplitudeModel;
use isochron_model::latent::phase::shortest;
use isochron_model::observe::{DEFAULT_ROD_AXIS, Observation};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let [_, dir] = &args[..] else { bail!("usage: rest_reading MODEL_DIR") };
    let model = PhaseAmplitudeModel::load(Path::new(dir))?;
    let card = model.card();
    let (m, n) = (card.latent_dim, card.n_obs());
    let obs = Observation::for_card(card, DEFAULT_ROD_AXIS)?;
    let velocities: Vec<usize> = (0..n).filter(|&i| obs.is_velocity(i)).collect();
    if card.phases != 1 || velocities.is_empty() {
        bail!("a one-phase model that observes velocities, please");
    }
    let grid = 40;
    let z: Vec<f32> = (0..grid)
        .flat_map(|k| {
            let mut row = vec![0f32; m];
            row[0] = (k as f64 * model.cycle().period() / grid as f64) as f32;
            row
        })
        .collect();
    let cycle = model.decode_batch(&z)?;
    let (mut sum, mut worst, mut off) = (0.0, 0.0f64, 0);
    for (k, point) in cycle.chunks_exact(n).enumerate() {
        let phi = f64::from(z[k * m]);
        let moving: Vec<f64> = point.iter().map(|&v| f64::from(v)).collect();
        let mut rest = moving.clone();
        velocities.iter().for_each(|&i| rest[i] = 0.0);
        let (read_moving, read_rest) =
            (shortest(phi, model.encode(&moving)?[0]), shortest(phi, model.encode(&rest)?[0]));
        sum += read_rest.abs();
        worst = worst.max(read_rest.abs());
        off += usize::from(read_rest.abs() > TAU / 4.0);
        println!("phase {phi:5.2}: moving {read_moving:+.3} rad, at rest {read_rest:+.3} rad");
    }
    println!(
        "at rest: {:.3} rad off in the mean, worst {worst:.3}; {off} of {grid} beyond a quarter turn",
        sum / grid as f64
    );
    Ok(())
}
