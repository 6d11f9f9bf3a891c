//! What the data allows an open-loop model: the floor its held-out scores are read against.
//!
//! A start at rest carries only its position, and where on the cycle such a start goes is the
//! demonstrator's clock at that moment, which the position may not tell (the figure-eight's
//! branches pass a few centimetres apart; docs/RESULTS.md, "Resting starts"). The floor
//! predictor reads each start by its position alone: the point of the data's own cycle nearest
//! the start (the common cycle of [`crate::anchor`], fitted to the training runs), run on at
//! the data's ω.
//! Its RMSE and its per-start phase errors, computed as the model's are, are the floor: no
//! model reading the same starts from the same positions can be expected to do much better.

use anyhow::Result;
use isochron_model::eval::{rollout_phase_error, trajectory_rmse};

use crate::anchor::PhaseAnchor;
use crate::data::Dataset;

/// The floor predictor's scores over the runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Floor {
    /// Mean over runs of the rollout RMSE (physical units).
    pub rmse: f64,
    /// Each run's phase error past the transient (None: under two periods).
    pub start_phase: Vec<Option<f64>>,
}

/// The floor of the `scored` runs (row-major, `n` observables at `dt`, scored over their first
/// `steps`) for a one-phase model normalised by `mean` and `std`, on the cycle of `data` (the
/// demonstrations it learnt from, whose every run the cycle is fitted to) at the data's own
/// frequency (estimated as a training estimates it, not the model's); a start is read by its
/// first `position_dims` observables. An error where the data's runs share no cycle.
pub fn floor(
    data: &Dataset,
    scored: &[&[f64]],
    (mean, std): (&[f64], &[f64]),
    position_dims: usize,
    steps: usize,
) -> Result<Floor> {
    let (n, dt) = (data.n_obs(), data.dt);
    let omega = data_omega(data)?;
    let anchor = PhaseAnchor::new(data, omega, mean, std)?;
    let (mut sum, mut start_phase) = (0.0, Vec::with_capacity(scored.len()));
    let mut c = vec![0.0; n];
    for run in scored {
        let len = (run.len() / n).min(steps);
        let x0: Vec<f64> = (0..n).map(|i| (run[i] - mean[i]) / std[i]).collect();
        let psi = anchor.cycle.nearest(&x0, 0..position_dims.min(n), std);
        let mut pred = Vec::with_capacity(len * n);
        for k in 0..len {
            anchor.cycle.at(psi + omega * dt * k as f64, &mut c);
            pred.extend((0..n).map(|i| mean[i] + std[i] * c[i]));
        }
        sum += trajectory_rmse(&run[..len * n], &pred, n);
        start_phase.push(rollout_phase_error(&run[..len * n], &pred, n, dt, omega));
    }
    Ok(Floor { rmse: sum / scored.len().max(1) as f64, start_phase })
}

/// The data's own frequency (rad/s), estimated as a training estimates it.
pub fn data_omega(ds: &Dataset) -> Result<f64> {
    match crate::estimate::estimate(ds, 1).hz.first() {
        Some(hz) if hz.is_finite() && *hz > 0.0 => Ok(std::f64::consts::TAU * hz),
        _ => anyhow::bail!("no frequency could be estimated from {}", ds.origin),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs of one circle started at rest-like offsets at their own phases: the floor reads
    /// each start by position; a start placed on the cycle is read exactly, and one placed
    /// nearer the opposite point half a turn off.
    #[test]
    fn the_floor_reads_each_start_by_its_position_on_the_data_s_cycle() {
        let (dt, omega, len) = (0.05, 1.25, 400);
        let circle = |p: f64| [p.cos(), p.sin(), -omega * p.sin(), omega * p.cos()];
        let run = |theta: f64, start: Option<[f64; 2]>| -> Vec<f64> {
            (0..len)
                .flat_map(|k| {
                    let mut e = circle(theta + omega * dt * k as f64);
                    if let (Some(s), 0) = (start, k) {
                        (e[0], e[1], e[2], e[3]) = (s[0], s[1], 0.0, 0.0);
                    }
                    e
                })
                .collect()
        };
        let on = run(0.3, None);
        // Its first sample put at the opposite point of the circle: read half a turn off.
        let opposite = run(1.1, Some([(1.1 + std::f64::consts::PI).cos(), (1.1 + std::f64::consts::PI).sin()]));
        let runs = [on.as_slice(), run(2.0, None).as_slice(), opposite.as_slice()].map(|r| r.to_vec());
        let refs: Vec<&[f64]> = runs.iter().map(Vec::as_slice).collect();
        let data = Dataset {
            observables: ["x", "y", "vx", "vy"].map(String::from).to_vec(),
            dt,
            trajectories: runs.iter().map(|r| crate::data::Trajectory { data: r.clone() }).collect(),
            origin: "test".into(),
            tempo_period: None,
        };
        let f = floor(&data, &refs, (&[0.0; 4], &[1.0, 1.0, omega, omega]), 2, 300).unwrap();
        let e: Vec<f64> = f.start_phase.iter().map(|e| e.unwrap()).collect();
        assert!(e[0].abs() < 0.02 && e[1].abs() < 0.02, "{e:?}");
        assert!((e[2].abs() - std::f64::consts::PI).abs() < 0.05, "{e:?}");
        assert!(f.rmse > 0.3, "the misread start dominates the RMSE: {}", f.rmse);
    }
}
