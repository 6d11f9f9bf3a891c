//! The phase anchor: a phase for every training sample, read from the demonstrations
//! themselves, and the term that fits the encoder's phase head to it.
//!
//! Why: the six losses judge the encoder only through the decoder and the flow, and they are
//! met as well by an encoder whose phase folds (one lobe of a figure-eight read as the other's
//! phases plus a large amplitude) as by one that covers the circle; a third of lemniscate
//! trainings settled there (docs/RESULTS.md, "The phase anchor"). Nor do they say where on the
//! cycle a resting start goes.
//!
//! What: a demonstration that reaches the cycle has, at every sample k, the asymptotic phase
//! θ_j + ω·k·Δt, its resting start included, as long as the demonstrator keeps its own clock
//! (the simulator's demonstrations track a clocked figure-eight, pushes included; a person
//! who restarts the motion mid-run should cut the run there). θ_j is read against one cycle
//! c(ψ) for all runs, a Fourier series in ψ = ω t + θ, as the best shift of a scan refined by
//! a parabola, on whichever one-period window of the run lies nearest the cycle (the last,
//! and those ending half a period, a period, … earlier, past the first period): a late push
//! leaves an earlier window on the cycle. The cycle is fitted to the first run's last window,
//! the shifts read, the cycle refitted to every run's window on it, and the shifts read
//! again. A run with no window on that cycle is left out, and so is one shorter than two
//! periods.

use std::f64::consts::TAU;

use anyhow::{Result, bail};
use nalgebra::{DMatrix, DVector};

use crate::data::Dataset;

/// Harmonics of the cycle's Fourier series.
const HARMONICS: usize = 8;
/// Shifts scanned over one turn.
const SHIFTS: usize = 512;
/// The cycle's table: evaluations per turn.
const TABLE: usize = 1024;
/// A run none of whose one-period windows comes within this of the common cycle (RMS over the
/// observables, in training standard deviations) never reaches the cycle: it is left out.
pub const MAX_RESIDUAL: f64 = 0.2;

/// What the anchor read of one training run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunPhase {
    /// θ_j (rad, in [0, 2π)): the phase at the run's first sample.
    pub theta: f64,
    /// RMS distance of its window nearest the cycle from the common cycle at θ_j, in training
    /// standard deviations (per observable).
    pub residual: f64,
}

impl RunPhase {
    /// Whether the run reaches the common cycle, so that its samples are anchored.
    pub fn anchored(&self) -> bool {
        self.residual <= MAX_RESIDUAL
    }
}

/// The refusal of data none of whose runs reaches a common cycle.
fn no_common_cycle(data: &Dataset) -> anyhow::Error {
    anyhow::anyhow!(
        "the phase anchor found no run of {} on a common cycle (no period of any run lies within {MAX_RESIDUAL} \
         standard deviations of it): switch train.anchor off for this data",
        data.origin
    )
}

/// Every anchored sample, normalised, with its phase as (cos θ, sin θ).
#[derive(Debug, Clone)]
pub struct PhaseAnchor {
    pub n_obs: usize,
    /// [N, n_obs], normalised as the network sees them.
    pub x: Vec<f32>,
    /// [N, 2]: (cos, sin) of each sample's phase.
    pub target: Vec<f32>,
    /// The samples of each anchored run's first period (its start and the transient from it).
    pub first_period: Vec<usize>,
    /// One per training run, in order (None: shorter than two periods).
    pub runs: Vec<Option<RunPhase>>,
    /// The common cycle the runs' phases are read on, normalised.
    pub cycle: Cycle,
}

impl PhaseAnchor {
    /// Reads the phase of every sample of `data` (a one-phase model's training runs) at
    /// frequency `omega` (rad/s); `mean` and `std` normalise the observables.
    pub fn new(data: &Dataset, omega: f64, mean: &[f64], std: &[f64]) -> Result<Self> {
        let n = data.n_obs();
        let period = (TAU / omega / data.dt).round() as usize;
        if period < 8 {
            bail!(
                "the phase anchor needs at least 8 samples a period, got {period} (ω = {omega} rad/s, Δt = {} s)",
                data.dt
            );
        }
        let norm = |traj: &[f64]| -> Vec<f64> {
            traj.iter().enumerate().map(|(i, v)| (v - mean[i % n]) / std[i % n]).collect()
        };
        let runs: Vec<Vec<f64>> = data.trajectories.iter().map(|t| norm(&t.data)).collect();
        // Windows of one period, the last one and those ending half a period, a period, …
        // earlier (none in the first period: the start's transient), of each run two periods
        // long or more; the run's phase is read on the window nearest the cycle (a late push
        // leaves earlier windows on it).
        let windows: Vec<Vec<Window>> = runs
            .iter()
            .map(|r| {
                let len = r.len() / n;
                let mut w = Vec::new();
                let mut end = len;
                while len >= 2 * period && end >= 2 * period {
                    w.push(Window { first: end - period, x: &r[(end - period) * n..end * n] });
                    end -= period / 2;
                }
                w
            })
            .collect();
        let Some(first) = windows.iter().find_map(|w| w.first()) else {
            bail!(
                "the phase anchor needs runs at least two periods long ({} samples at Δt = {} s); {} has none",
                2 * period,
                data.dt,
                data.origin
            )
        };
        let w = omega * data.dt;
        let harmonics = HARMONICS.min(period / 3);
        // Each run's phase on its window nearest `cycle`, and which window that is.
        let read_all = |cycle: &Cycle| -> Vec<Option<(usize, RunPhase)>> {
            windows
                .iter()
                .map(|ws| {
                    ws.iter()
                        .enumerate()
                        .map(|(i, l)| {
                            let (theta, residual) = cycle.best_theta(l, w);
                            (i, RunPhase { theta, residual })
                        })
                        .min_by(|a, b| a.1.residual.total_cmp(&b.1.residual))
                })
                .collect()
        };
        let cycle = Cycle::fit(&[(first, 0.0)], n, w, harmonics)?;
        let on: Vec<(&Window, f64)> = windows
            .iter()
            .zip(read_all(&cycle))
            .filter_map(|(ws, r)| r.filter(|(_, p)| p.anchored()).map(|(i, p)| (&ws[i], p.theta)))
            .collect();
        if on.is_empty() {
            return Err(no_common_cycle(data));
        }
        let cycle = Cycle::fit(&on, n, w, harmonics)?;

        let mut anchor = Self {
            n_obs: n,
            x: Vec::new(),
            target: Vec::new(),
            first_period: Vec::new(),
            runs: Vec::with_capacity(runs.len()),
            cycle,
        };
        for (run, r) in runs.iter().zip(read_all(&anchor.cycle)) {
            let phase = r.map(|(_, p)| p);
            if let Some(RunPhase { theta, .. }) = phase.filter(RunPhase::anchored) {
                for (k, row) in run.chunks_exact(n).enumerate() {
                    let phi = theta + w * k as f64;
                    if k < period {
                        anchor.first_period.push(anchor.target.len() / 2);
                    }
                    anchor.x.extend(row.iter().map(|&v| v as f32));
                    anchor.target.extend([phi.cos() as f32, phi.sin() as f32]);
                }
            }
            anchor.runs.push(phase);
        }
        if anchor.x.is_empty() {
            return Err(no_common_cycle(data));
        }
        Ok(anchor)
    }

    /// Anchored samples.
    pub fn len(&self) -> usize {
        self.target.len() / 2
    }

    pub fn is_empty(&self) -> bool {
        self.target.is_empty()
    }

    /// Runs anchored, of those read.
    pub fn anchored_runs(&self) -> usize {
        self.runs.iter().flatten().filter(|r| r.anchored()).count()
    }
}

/// One period of a run: where they start (sample index) and their normalised samples.
struct Window<'a> {
    first: usize,
    x: &'a [f64],
}

/// The common cycle c(ψ), tabulated over one turn.
#[derive(Debug, Clone)]
pub struct Cycle {
    n: usize,
    /// [TABLE, n]: c(2π·g/TABLE).
    table: Vec<f64>,
}

impl Cycle {
    /// Least squares Fourier series through the windows' samples, each at ψ = θ + w·k.
    fn fit(runs: &[(&Window, f64)], n: usize, w: f64, harmonics: usize) -> Result<Self> {
        let width = 2 * harmonics + 1;
        let basis = |psi: f64, out: &mut [f64]| {
            out[0] = 1.0;
            for h in 1..=harmonics {
                let (s, c) = (h as f64 * psi).sin_cos();
                out[2 * h - 1] = c;
                out[2 * h] = s;
            }
        };
        let mut ata = DMatrix::<f64>::zeros(width, width);
        let mut atx = DMatrix::<f64>::zeros(width, n);
        let mut b = vec![0.0; width];
        for (window, theta) in runs {
            for (j, row) in window.x.chunks_exact(n).enumerate() {
                basis(theta + w * (window.first + j) as f64, &mut b);
                let bv = DVector::from_column_slice(&b);
                ata += &bv * bv.transpose();
                for (i, &v) in row.iter().enumerate() {
                    for (r, &bi) in b.iter().enumerate() {
                        atx[(r, i)] += bi * v;
                    }
                }
            }
        }
        let Some(chol) = ata.cholesky() else {
            bail!("the phase anchor's cycle fit is singular (too few samples on the cycle)")
        };
        let coef = chol.solve(&atx);
        let mut table = vec![0.0; TABLE * n];
        for (g, row) in table.chunks_exact_mut(n).enumerate() {
            basis(TAU * g as f64 / TABLE as f64, &mut b);
            for (i, v) in row.iter_mut().enumerate() {
                *v = (0..width).map(|r| b[r] * coef[(r, i)]).sum();
            }
        }
        Ok(Self { n, table })
    }

    /// c(ψ), linearly interpolated in the table.
    pub fn at(&self, psi: f64, out: &mut [f64]) {
        let u = psi.rem_euclid(TAU) / TAU * TABLE as f64;
        let g = (u.floor() as usize).min(TABLE - 1);
        let f = u - g as f64;
        let (a, b) = (&self.table[g * self.n..(g + 1) * self.n], &self.table[((g + 1) % TABLE) * self.n..]);
        for i in 0..self.n {
            out[i] = a[i] + f * (b[i] - a[i]);
        }
    }

    /// The ψ in [0, 2π) of the table's point nearest `x` (normalised) in the observables `dims`,
    /// each distance in physical units (times `std`, the normalisation's): an axis along which
    /// the cycle barely moves must not outweigh the others.
    pub fn nearest(&self, x: &[f64], dims: std::ops::Range<usize>, std: &[f64]) -> f64 {
        let d = |g: usize| dims.clone().map(|i| ((self.table[g * self.n + i] - x[i]) * std[i]).powi(2)).sum::<f64>();
        let g = (0..TABLE).min_by(|&a, &b| d(a).total_cmp(&d(b))).unwrap_or(0);
        TAU * g as f64 / TABLE as f64
    }

    /// Mean squared distance per observable of the window's samples from c(θ + w·k).
    fn cost(&self, window: &Window, w: f64, theta: f64) -> f64 {
        let mut c = vec![0.0; self.n];
        let mut sum = 0.0;
        for (j, row) in window.x.chunks_exact(self.n).enumerate() {
            self.at(theta + w * (window.first + j) as f64, &mut c);
            sum += row.iter().zip(&c).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
        }
        sum / window.x.len() as f64
    }

    /// The θ in [0, 2π) that puts the window's samples nearest the cycle, and the RMS distance there.
    fn best_theta(&self, window: &Window, w: f64) -> (f64, f64) {
        let step = TAU / SHIFTS as f64;
        let costs: Vec<f64> = (0..SHIFTS).map(|s| self.cost(window, w, s as f64 * step)).collect();
        let s = (0..SHIFTS).min_by(|&a, &b| costs[a].total_cmp(&costs[b])).unwrap_or(0);
        let frac = isochron_model::run_metrics::parabola_min_offset(
            costs[(s + SHIFTS - 1) % SHIFTS],
            costs[s],
            costs[(s + 1) % SHIFTS],
        );
        let theta = ((s as f64 + frac) * step).rem_euclid(TAU);
        (theta, self.cost(window, w, theta).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Trajectory;
    use isochron_model::latent::phase::shortest;

    /// A figure-eight in (x, y) with velocities, every run started at its own phase θ_j from
    /// rest-like offsets that decay, and one run that never reaches the cycle.
    fn runs(thetas: &[f64], omega: f64, dt: f64, len: usize) -> Dataset {
        let eight = |p: f64| [p.sin(), 0.5 * (2.0 * p).sin(), omega * p.cos(), omega * (2.0 * p).cos()];
        let trajectories = thetas
            .iter()
            .enumerate()
            .map(|(j, &th)| Trajectory {
                data: (0..len)
                    .flat_map(|k| {
                        let t = k as f64 * dt;
                        let decay = (-t).exp() * (0.3 + 0.1 * j as f64);
                        let e = eight(th + omega * t);
                        [e[0] + decay, e[1] - decay, e[2], e[3]]
                    })
                    .collect(),
            })
            .collect();
        Dataset {
            observables: ["x", "y", "vx", "vy"].map(String::from).to_vec(),
            dt,
            trajectories,
            origin: "test".into(),
            tempo_period: None,
        }
    }

    #[test]
    fn each_run_is_read_at_its_own_phase_from_its_first_sample() {
        let (omega, dt) = (1.3, 0.05);
        let thetas = [0.4, 2.0, 3.5, 5.9, 1.1];
        let mut data = runs(&thetas, omega, dt, 400);
        // A run that wanders off: not on the cycle at its end.
        data.trajectories.push(Trajectory { data: (0..400).flat_map(|k| [0.02 * k as f64, 1.0, 0.0, -0.5]).collect() });
        // Shorter than two periods (2 · 97 samples): not read.
        data.trajectories.push(Trajectory { data: data.trajectories[1].data[..190 * 4].to_vec() });
        let (mean, std) = data.moments();
        let anchor = PhaseAnchor::new(&data, omega, &mean, &std).unwrap();
        assert_eq!(anchor.runs.len(), 7);
        let base = anchor.runs[0].unwrap().theta - thetas[0];
        for (j, th) in thetas.iter().enumerate() {
            let r = anchor.runs[j].unwrap();
            let off = shortest(th + base, r.theta);
            assert!(off.abs() < 0.01 && r.residual < 0.01 && r.anchored(), "run {j}: {r:?}, {off:+.4} off");
        }
        let off_cycle = anchor.runs[5].unwrap();
        assert!(!off_cycle.anchored() && off_cycle.residual > MAX_RESIDUAL, "{off_cycle:?}");
        assert_eq!(anchor.runs[6], None);
        assert_eq!((anchor.anchored_runs(), anchor.len()), (5, 5 * 400));
        assert_eq!(anchor.first_period.len(), 5 * 97);
        assert_eq!(anchor.first_period[97..99], [400, 401], "run 1's first period starts at its first sample");
        // The first sample of run 2 carries θ₂ (in the common cycle's origin), the 100th θ₂ + 99ωΔt.
        let at = |k: usize| f64::from(anchor.target[2 * k + 1]).atan2(f64::from(anchor.target[2 * k]));
        for k in [2 * 400, 2 * 400 + 99] {
            let want = thetas[2] + base + omega * dt * (k - 800) as f64;
            let off = shortest(want, at(k));
            assert!(off.abs() < 0.01, "sample {k}: {off:+.4}");
        }
    }

    #[test]
    fn data_without_a_run_of_two_periods_is_refused_with_the_reason() {
        let data = runs(&[0.0, 1.0], 1.3, 0.05, 190);
        let (mean, std) = data.moments();
        let err = PhaseAnchor::new(&data, 1.3, &mean, &std).unwrap_err().to_string();
        assert!(err.contains("two periods") && err.contains("194"), "{err}");
    }
}
