//! The rhythmic dynamic movement primitive (Ijspeert et al. 2013), the paper's baseline.
//!
//! One phase shared by every observable, one transformation system per observable:
//!
//! ```text
//! τ φ̇ = 1,   τ ż = α_z (β_z (g − y) − z) + f(φ),   τ ẏ = z,
//! f(φ) = r Σ ψ_i w_i / Σ ψ_i,   ψ_i = exp(h (cos(φ − c_i) − 1)),
//! ```
//!
//! with τ = 1/ω (one period is 2πτ). Weights come from locally weighted regression on one
//! demonstrated period; the goal is the midpoint of the demonstration's range and the centres
//! lie evenly on [0, 2π), as pydmps chooses. Temporal scaling divides τ by a speed factor;
//! amplitude scaling sets r (the steady orbit scales by r about g).

use std::f64::consts::TAU;
use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::latent::phase;

/// Format version of `dmp.toml`.
pub const FORMAT: u32 = 1;

/// Why a DMP could not be read or fitted.
#[derive(Debug, Error)]
pub enum DmpError {
    /// The file could not be read or parsed.
    #[error("cannot read the DMP file {path}: {reason}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// Read, but inconsistent.
    #[error("invalid DMP {path}: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// The demonstration cannot be fitted (too short, non-finite).
    #[error("cannot fit a DMP: {0}")]
    Fit(String),
}

/// Fitting choices (pydmps' defaults for the gains, h = N).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DmpParams {
    /// α_z of the transformation system.
    pub alpha_z: f64,
    /// β_z; `None` = α_z/4 (critically damped).
    pub beta_z: Option<f64>,
    /// Number of basis functions N.
    pub n_basis: usize,
}

impl Default for DmpParams {
    fn default() -> Self {
        Self { alpha_z: 25.0, beta_z: None, n_basis: 50 }
    }
}

/// A fitted rhythmic DMP, serialisable as `dmp.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dmp {
    /// [`FORMAT`].
    pub format: u32,
    /// The observables, as in the model card.
    pub observables: Vec<String>,
    /// Frequency of the shared phase, rad/s (τ = 1/ω).
    pub omega: f64,
    /// α_z of the transformation system.
    pub alpha_z: f64,
    /// β_z of the transformation system.
    pub beta_z: f64,
    /// Basis width.
    pub h: f64,
    /// Basis centres on [0, 2π).
    pub centres: Vec<f64>,
    /// Goal (centre of oscillation), one per observable.
    pub goal: Vec<f64>,
    /// Weights, one row of `centres.len()` per observable.
    pub weights: Vec<Vec<f64>>,
    /// The demonstrated period, subsampled: phases (rad, wrapped) and observations, used to
    /// start the phase where the robot is.
    pub orbit_phase: Vec<f64>,
    /// The observations at those phases.
    pub orbit: Vec<Vec<f64>>,
}

/// The integrator's state: phase (unwrapped), positions y and scaled velocities z = τẏ.
#[derive(Debug, Clone, PartialEq)]
pub struct DmpState {
    /// Phase, unwrapped, rad.
    pub phi: f64,
    /// Positions, one per observable.
    pub y: Vec<f64>,
    /// Scaled velocities τẏ, one per observable.
    pub z: Vec<f64>,
    /// The basis activations ψ_i(φ), shared by every observable within a sub-step (scratch,
    /// so that a step neither allocates nor evaluates the basis once per observable).
    psi: Vec<f64>,
}

impl Dmp {
    /// Fits to one demonstrated period or more: `samples` is row-major (T × n), sampled every
    /// `dt` s, with phase `phi0` at the first sample and frequency `omega` (rad/s).
    pub fn fit(
        observables: &[String],
        samples: &[f64],
        dt: f64,
        omega: f64,
        phi0: f64,
        p: DmpParams,
    ) -> Result<Self, DmpError> {
        let n = observables.len();
        if n == 0 || samples.len() % n != 0 {
            return Err(DmpError::Fit(format!("{} values do not make rows of {n} observables", samples.len())));
        }
        let t_len = samples.len() / n;
        if !(omega > 0.0 && omega.is_finite()) || !(dt > 0.0 && dt.is_finite()) {
            return Err(DmpError::Fit(format!("need ω > 0 and Δt > 0 (got ω = {omega}, Δt = {dt})")));
        }
        if (t_len as f64) * dt * omega < TAU * 0.999 {
            return Err(DmpError::Fit(format!(
                "{t_len} samples at Δt = {dt} s cover less than one period (2π/ω = {:.3} s)",
                TAU / omega
            )));
        }
        if samples.iter().any(|v| !v.is_finite()) {
            return Err(DmpError::Fit("the demonstration holds NaN or infinite values".into()));
        }
        if p.n_basis < 2 || !(p.alpha_z > 0.0) {
            return Err(DmpError::Fit("need at least two basis functions and α_z > 0".into()));
        }
        let alpha_z = p.alpha_z;
        let beta_z = p.beta_z.unwrap_or(alpha_z / 4.0);
        let tau = 1.0 / omega;
        let nb = p.n_basis;
        let centres: Vec<f64> = (0..nb).map(|i| TAU * i as f64 / nb as f64).collect();
        let h = nb as f64;
        let col = |j: usize| -> Vec<f64> { (0..t_len).map(|k| samples[k * n + j]).collect() };
        let phis: Vec<f64> = (0..t_len).map(|k| phi0 + omega * dt * k as f64).collect();

        let mut goal = Vec::with_capacity(n);
        let mut weights = Vec::with_capacity(n);
        for j in 0..n {
            let y = col(j);
            let (lo, hi) = y.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
            let g = 0.5 * (lo + hi);
            let (yd, ydd) = derivatives(&y, dt);
            // f_target = τ²ÿ − α_z(β_z(g − y) − τẏ), regressed onto each basis (r = 1).
            let f: Vec<f64> =
                (0..t_len).map(|k| tau * tau * ydd[k] - alpha_z * (beta_z * (g - y[k]) - tau * yd[k])).collect();
            let w = centres
                .iter()
                .map(|&c| {
                    let (mut num, mut den) = (0.0, 0.0);
                    for k in 0..t_len {
                        let psi = basis(h, c, phis[k]);
                        num += psi * f[k];
                        den += psi;
                    }
                    if den > 1e-12 { num / den } else { 0.0 }
                })
                .collect();
            goal.push(g);
            weights.push(w);
        }
        // Keep at most ~200 samples of the first period for phase initialisation.
        let per_period = ((TAU / omega) / dt).ceil() as usize;
        let stride = (per_period / 200).max(1);
        let idx: Vec<usize> = (0..per_period.min(t_len)).step_by(stride).collect();
        let orbit_phase = idx.iter().map(|&k| phase::wrap(phis[k])).collect();
        let orbit = idx.iter().map(|&k| samples[k * n..(k + 1) * n].to_vec()).collect();
        Ok(Self {
            format: FORMAT,
            observables: observables.to_vec(),
            omega,
            alpha_z,
            beta_z,
            h,
            centres,
            goal,
            weights,
            orbit_phase,
            orbit,
        })
    }

    /// Number of observables.
    pub fn n_obs(&self) -> usize {
        self.observables.len()
    }

    /// A state at phase `phi` with positions `y` and scaled velocities `z`.
    pub fn state(&self, phi: f64, y: Vec<f64>, z: Vec<f64>) -> DmpState {
        DmpState { phi, y, z, psi: vec![0.0; self.centres.len()] }
    }

    /// The state that starts from observation x: y = x; z = τ·ẏ where x holds the velocity
    /// of that observable (named `v<name>`), else 0; and the phase of the demonstrated sample
    /// nearest to x in the observables that are not velocities (each weighed by its range:
    /// a robot starting at rest is at no point of the orbit in velocity).
    pub fn start(&self, x: &[f64]) -> DmpState {
        let n = self.n_obs();
        let velocity_of = |j: usize| -> Option<usize> {
            let base = self.observables[j].strip_prefix('v')?;
            self.observables.iter().position(|o| o == base)
        };
        let range: Vec<f64> = (0..n)
            .map(|j| {
                let (lo, hi) =
                    self.orbit.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), o| (a.min(o[j]), b.max(o[j])));
                (hi - lo).max(1e-9)
            })
            .collect();
        let nearest = self
            .orbit
            .iter()
            .map(|o| {
                (0..n).filter(|&j| velocity_of(j).is_none()).map(|j| ((o[j] - x[j]) / range[j]).powi(2)).sum::<f64>()
            })
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(k, _)| k)
            .unwrap_or(0);
        let phi = self.orbit_phase.get(nearest).copied().unwrap_or(0.0);
        let z = (0..n)
            .map(|j| {
                let v = format!("v{}", self.observables[j]);
                self.observables.iter().position(|o| *o == v).map_or(0.0, |k| x[k] / self.omega)
            })
            .collect();
        self.state(phi, x.to_vec(), z)
    }

    /// Advances by `dt` s with temporal scaling `speed` (τ → τ/speed) and amplitude `r` per
    /// observable. Semi-implicit Euler on sub-steps small against the spring's period.
    pub fn step(&self, s: &mut DmpState, dt: f64, speed: f64, r: &[f64]) {
        let rate = self.omega * speed; // 1/τ_eff
        let stiff = (self.alpha_z * self.beta_z).sqrt() * rate; // natural frequency, rad/s
        let subs = ((dt * stiff / 0.05).ceil() as usize).clamp(1, 1000);
        let h = dt / subs as f64;
        for _ in 0..subs {
            let mut den = 0.0;
            for (p, c) in s.psi.iter_mut().zip(&self.centres) {
                *p = basis(self.h, *c, s.phi);
                den += *p;
            }
            for j in 0..self.n_obs() {
                // f_j = r_j Σψ_i w_ji / Σψ_i
                let num: f64 = s.psi.iter().zip(&self.weights[j]).map(|(p, w)| p * w).sum();
                let f = r[j] * (num / den);
                let zd = rate * (self.alpha_z * (self.beta_z * (self.goal[j] - s.y[j]) - s.z[j]) + f);
                s.z[j] += h * zd;
                s.y[j] += h * rate * s.z[j];
            }
            s.phi += h * rate;
        }
    }

    /// Open-loop rollout of `steps` samples (the first is `start.y`), row-major.
    pub fn rollout(&self, start: &DmpState, steps: usize, dt: f64, speed: f64, r: &[f64]) -> Vec<f64> {
        let mut s = start.clone();
        let mut out = Vec::with_capacity(steps * self.n_obs());
        for k in 0..steps {
            if k > 0 {
                self.step(&mut s, dt, speed, r);
            }
            out.extend_from_slice(&s.y);
        }
        out
    }

    /// Counts agree and every number is finite.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.n_obs();
        let nb = self.centres.len();
        if self.format != FORMAT {
            return Err(format!("format {} (this build reads {FORMAT})", self.format));
        }
        if n == 0 || nb == 0 {
            return Err("no observables or no basis functions".into());
        }
        if self.goal.len() != n || self.weights.len() != n || self.weights.iter().any(|w| w.len() != nb) {
            return Err(format!("goal/weights do not match {n} observables × {nb} basis functions"));
        }
        if self.orbit.is_empty()
            || self.orbit.len() != self.orbit_phase.len()
            || self.orbit.iter().any(|o| o.len() != n)
        {
            return Err("orbit samples do not match the observables".into());
        }
        let finite = [self.omega, self.alpha_z, self.beta_z, self.h].iter().all(|v| v.is_finite() && *v > 0.0);
        let all = self.goal.iter().chain(self.weights.iter().flatten()).chain(self.orbit.iter().flatten());
        if !finite || !all.clone().all(|v| v.is_finite()) {
            return Err("non-finite or non-positive parameters".into());
        }
        Ok(())
    }

    /// Reads and validates a `dmp.toml`.
    pub fn load(path: &Path) -> Result<Self, DmpError> {
        let p = path.display().to_string();
        let text =
            std::fs::read_to_string(path).map_err(|e| DmpError::Read { path: p.clone(), reason: e.to_string() })?;
        let d: Dmp = toml::from_str(&text).map_err(|e| DmpError::Invalid { path: p.clone(), reason: e.to_string() })?;
        d.validate().map_err(|reason| DmpError::Invalid { path: p, reason })?;
        Ok(d)
    }

    /// Writes it as `dmp.toml`.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let text = toml::to_string(self).map_err(std::io::Error::other)?;
        std::fs::write(path, format!("# Rhythmic DMP (isochron_model::dmp), fitted by isochron-train dmp\n{text}"))
    }
}

/// ψ(φ) = exp(h (cos(φ − c) − 1)): 1 at the centre, falling off around the circle.
fn basis(h: f64, c: f64, phi: f64) -> f64 {
    (h * ((phi - c).cos() - 1.0)).exp()
}

/// First and second derivatives by central differences (one-sided at the ends).
fn derivatives(y: &[f64], dt: f64) -> (Vec<f64>, Vec<f64>) {
    let n = y.len();
    let d = |v: &[f64]| -> Vec<f64> {
        (0..n)
            .map(|k| match k {
                0 => (v[1] - v[0]) / dt,
                k if k == n - 1 => (v[n - 1] - v[n - 2]) / dt,
                k => (v[k + 1] - v[k - 1]) / (2.0 * dt),
            })
            .collect()
    };
    let yd = d(y);
    let ydd = d(&yd);
    (yd, ydd)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("x{i}")).collect()
    }

    /// y = 0.3 + 0.5 sin(ωt), two periods at 100 Hz.
    fn sine(omega: f64, dt: f64, periods: f64) -> Vec<f64> {
        let steps = (periods * TAU / omega / dt).round() as usize;
        (0..steps).map(|k| 0.3 + 0.5 * (omega * dt * k as f64).sin()).collect()
    }

    /// A DMP fitted to two periods of that sine.
    fn fit_sine(omega: f64, dt: f64) -> Dmp {
        Dmp::fit(&names(1), &sine(omega, dt, 2.0), dt, omega, 0.0, DmpParams::default()).unwrap()
    }

    fn steady(d: &Dmp, speed: f64, r: f64, dt: f64, secs: f64) -> (DmpState, Vec<f64>) {
        // Start on the demonstrated orbit at phase 0, let it run, return the state.
        let mut s = d.state(0.0, vec![0.3], vec![0.5]);
        let steps = (secs / dt) as usize;
        let mut ys = Vec::new();
        for _ in 0..steps {
            d.step(&mut s, dt, speed, &[r]);
            ys.push(s.y[0]);
        }
        (s, ys)
    }

    #[test]
    fn a_pure_sine_is_reproduced() {
        let (omega, dt) = (2.0, 0.01);
        let d = fit_sine(omega, dt);
        assert!((d.goal[0] - 0.3).abs() < 1e-3);
        // From the demonstration's first state, the rollout follows the sine for 3 periods.
        let start = d.state(0.0, vec![0.3], vec![0.5]);
        let steps = (3.0 * TAU / omega / dt) as usize;
        let y = d.rollout(&start, steps, dt, 1.0, &[1.0]);
        let err = (0..steps).map(|k| (y[k] - (0.3 + 0.5 * (omega * dt * k as f64).sin())).abs()).fold(0.0, f64::max);
        // LWR with h = N averages f over a kernel of width ~1/√N rad, and the normalised basis
        // smooths again: a harmonic loses ~e^{-1/N} of its amplitude, 2 % at N = 50.
        assert!(err < 0.015, "max error {err} (3 % of the amplitude)");
    }

    #[test]
    fn temporal_scaling_stretches_time() {
        let (omega, dt) = (2.0, 0.005);
        let d = fit_sine(omega, dt);
        let (_, fast) = steady(&d, 1.0, 1.0, dt, 10.0);
        let (_, slow) = steady(&d, 0.5, 1.0, dt, 20.0);
        // y_slow(t) = y_fast(t/2): compare every other slow sample.
        let err = (0..fast.len()).map(|k| (slow[2 * k + 1] - fast[k]).abs()).fold(0.0, f64::max);
        assert!(err < 5e-3, "max error {err}");
    }

    #[test]
    fn amplitude_scaling_scales_the_orbit_about_the_goal() {
        let (omega, dt) = (2.0, 0.005);
        let d = fit_sine(omega, dt);
        // After the transient, amplitude r = 0.5 halves the swing about g.
        let (_, full) = steady(&d, 1.0, 1.0, dt, 20.0);
        let (_, half) = steady(&d, 1.0, 0.5, dt, 20.0);
        let tail = full.len() / 2;
        let err = (tail..full.len()).map(|k| ((half[k] - d.goal[0]) - 0.5 * (full[k] - d.goal[0])).abs());
        let err = err.fold(0.0, f64::max);
        assert!(err < 1e-6, "max error {err}");
        let swing = full[tail..].iter().cloned().fold(f64::NEG_INFINITY, f64::max) - d.goal[0];
        assert!((swing - 0.5).abs() < 0.015, "swing {swing}");
    }

    #[test]
    fn start_finds_the_phase_of_the_nearest_sample() {
        let (omega, dt) = (2.0, 0.01);
        let d = fit_sine(omega, dt);
        let s = d.start(&[0.8]);
        assert!((s.phi - std::f64::consts::FRAC_PI_2).abs() < 0.05, "phi {}", s.phi);
        assert_eq!(s.z, vec![0.0]);
    }

    #[test]
    fn bad_input_is_refused_and_files_round_trip() {
        let (omega, dt) = (2.0, 0.01);
        let short = sine(omega, dt, 0.5);
        assert!(matches!(Dmp::fit(&names(1), &short, dt, omega, 0.0, DmpParams::default()), Err(DmpError::Fit(_))));
        let mut nan = sine(omega, dt, 2.0);
        nan[10] = f64::NAN;
        assert!(Dmp::fit(&names(1), &nan, dt, omega, 0.0, DmpParams::default()).is_err());
        let d = fit_sine(omega, dt);
        let dir = std::env::temp_dir().join(format!("isochron-dmp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("dmp.toml");
        d.save(&path).unwrap();
        assert_eq!(Dmp::load(&path).unwrap(), d);
        std::fs::write(&path, "format = 1\nobservables = [\"x\"]\n").unwrap();
        let err = Dmp::load(&path).unwrap_err().to_string();
        assert!(err.contains("invalid DMP"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
