//! The analytic solution of the phase-amplitude latent dynamics:
//! φᵢ(t) = φᵢ(0) + ωᵢ t and r_j(t) = r_j(0) · e^{−λ_j t}. No numerical integration: any horizon
//! can be evaluated in closed form, which is what makes a 50 Hz CPU controller cheap.

use thiserror::Error;

/// Why a [`Flow`] could not be built.
#[derive(Debug, Error, PartialEq)]
pub enum FlowError {
    /// No phase coordinate.
    #[error("a latent space needs at least one phase")]
    NoPhase,
    /// A rate that is not a finite non-negative number.
    #[error("{what} has a non-finite or negative value {value}")]
    BadRate {
        /// Which rates: ω or λ.
        what: &'static str,
        /// The value.
        value: f64,
    },
}

/// The characteristic frequencies ω (rad/s, one per phase) and exponents λ (rad/s, one per
/// amplitude) of a latent space z = [φ, r] of dimension M = P + len(λ).
#[derive(Debug, Clone, PartialEq)]
pub struct Flow {
    omega: Vec<f64>,
    lambda: Vec<f64>,
}

impl Flow {
    /// A flow with these phase frequencies ω and amplitude rates λ (rad/s).
    pub fn new(omega: Vec<f64>, lambda: Vec<f64>) -> Result<Self, FlowError> {
        if omega.is_empty() {
            return Err(FlowError::NoPhase);
        }
        for (what, values) in [("omega", &omega), ("lambda", &lambda)] {
            if let Some(&value) = values.iter().find(|v| !v.is_finite() || **v < 0.0) {
                return Err(FlowError::BadRate { what, value });
            }
        }
        Ok(Self { omega, lambda })
    }

    /// Number of phases P.
    pub fn phases(&self) -> usize {
        self.omega.len()
    }

    /// Latent dimension M.
    pub fn latent_dim(&self) -> usize {
        self.omega.len() + self.lambda.len()
    }

    /// The phase frequencies ω, rad/s.
    pub fn omega(&self) -> &[f64] {
        &self.omega
    }

    /// The amplitude rates λ, 1/s.
    pub fn lambda(&self) -> &[f64] {
        &self.lambda
    }

    /// This flow with every amplitude decaying at least at `rate` (1/s): λ_j ← max(λ_j, rate).
    /// A run-time choice (`isochron_runtime::config::DaemonConfig::min_decay_rate`), not the trained
    /// flow: a mode slower than anything in the demonstrations holds a transient for tens of
    /// seconds that the demonstrator's robot ended in one. Non-finite or negative: unchanged.
    pub fn with_min_decay(&self, rate: f64) -> Self {
        let rate = if rate.is_finite() { rate.max(0.0) } else { 0.0 };
        Self { omega: self.omega.clone(), lambda: self.lambda.iter().map(|l| l.max(rate)).collect() }
    }

    /// How many amplitudes decay slower than `rate` (1/s): those [`Self::with_min_decay`] raises.
    pub fn slower_than(&self, rate: f64) -> usize {
        self.lambda.iter().filter(|&&l| l < rate).count()
    }

    /// Advances `z` by `t` seconds in place. Phases are not wrapped: callers that need
    /// (−π, π] use [`super::phase::wrap`].
    ///
    /// # Panics
    /// If `z.len()` is not the latent dimension (a programming error, not an input error).
    pub fn advance(&self, z: &mut [f64], t: f64) {
        assert_eq!(z.len(), self.latent_dim(), "latent vector length");
        let (phi, r) = z.split_at_mut(self.omega.len());
        for (p, w) in phi.iter_mut().zip(&self.omega) {
            *p += w * t;
        }
        for (a, l) in r.iter_mut().zip(&self.lambda) {
            *a *= (-l * t).exp();
        }
    }

    /// z(t) for a copy of `z0`.
    pub fn at(&self, z0: &[f64], t: f64) -> Vec<f64> {
        let mut z = z0.to_vec();
        self.advance(&mut z, t);
        z
    }

    /// The open-loop rollout z_k = flow(z₀, k·dt) for k = 0..steps, row-major [steps, M].
    pub fn rollout(&self, z0: &[f64], dt: f64, steps: usize) -> Vec<f64> {
        let m = self.latent_dim();
        let mut out = Vec::with_capacity(steps * m);
        for k in 0..steps {
            out.extend(self.at(z0, k as f64 * dt));
        }
        out
    }
}

/// `n` values evenly spaced on a log scale from `lo` to `hi` inclusive (the reference's fixed λ).
pub fn log_spaced(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    match n {
        0 => vec![],
        1 => vec![lo],
        _ => {
            let (a, b) = (lo.ln(), hi.ln());
            (0..n).map(|i| (a + (b - a) * i as f64 / (n - 1) as f64).exp()).collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flow_is_a_semigroup() {
        let f = Flow::new(vec![2.0, 0.5], vec![0.3, 1.0, 4.0]).unwrap();
        let z0 = [0.1, -1.0, 1.0, -2.0, 0.5];
        let direct = f.at(&z0, 0.7);
        let twice = f.at(&f.at(&z0, 0.3), 0.4);
        for (a, b) in direct.iter().zip(&twice) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!((direct[0] - (0.1 + 1.4)).abs() < 1e-12);
        assert!((direct[2] - (-0.3f64 * 0.7).exp()).abs() < 1e-12);
    }

    #[test]
    fn rollout_rows_match_at() {
        let f = Flow::new(vec![2.0], vec![2.0]).unwrap();
        let r = f.rollout(&[0.0, 1.0], 0.1, 5);
        assert_eq!(r.len(), 10);
        assert!((r[8] - 0.8).abs() < 1e-12);
        assert!((r[9] - (-0.8f64).exp()).abs() < 1e-12);
    }

    #[test]
    fn bad_rates_are_refused() {
        assert_eq!(Flow::new(vec![], vec![1.0]), Err(FlowError::NoPhase));
        assert!(matches!(Flow::new(vec![1.0], vec![f64::NAN]), Err(FlowError::BadRate { what: "lambda", .. })));
    }

    #[test]
    fn a_decay_floor_raises_only_the_slower_amplitudes_and_leaves_the_phases() {
        let f = Flow::new(vec![1.25], vec![0.039, 0.3, 0.6, 2.0]).unwrap();
        let g = f.with_min_decay(0.6);
        assert_eq!(g.lambda(), &[0.6, 0.6, 0.6, 2.0]);
        assert_eq!(g.omega(), f.omega());
        assert_eq!(f.slower_than(0.6), 2);
        assert_eq!(f.with_min_decay(0.0), f);
        assert_eq!(f.with_min_decay(f64::NAN), f);
        // An amplitude at the floor halves in ln 2 / 0.6 s, not ln 2 / 0.039.
        let z = g.at(&[0.0, 1.0, 1.0, 1.0, 1.0], 2f64.ln() / 0.6);
        assert!((z[1] - 0.5).abs() < 1e-12 && (z[3] - 0.5).abs() < 1e-12 && z[4] < 0.5);
        assert!((z[0] - 1.25 * 2f64.ln() / 0.6).abs() < 1e-12);
    }

    #[test]
    // 6.283 is the reference implementation's λ bound as it writes it, not 2π.
    #[allow(clippy::approx_constant)]
    fn log_spacing_endpoints() {
        let v = log_spaced(0.039, 6.283, 31);
        assert_eq!(v.len(), 31);
        assert!((v[0] - 0.039).abs() < 1e-12 && (v[30] - 6.283).abs() < 1e-9);
        assert!(v.windows(2).all(|w| w[1] > w[0]));
        assert_eq!(log_spaced(2.0, 2.0, 1), vec![2.0]);
    }
}
