//! The six discounted L1 losses of the paper (Sec. 3.3.2), evaluated on a batch of trajectory
//! windows with the whole horizon decoded in one batched pass (the flow is analytic).
//!
//! Where the reference code departs from the paper we follow the paper: L_Dec,Diff uses its
//! own error (the reference reuses L_Rec,Diff), and L_Dec applies the γ-weights per step
//! (the reference averages over the horizon first). See docs/DESIGN.md.

use crate::config::LossSwitches;
use crate::net::NetSpec;

/// The loss's constants for one (horizon, γ, κ, ω, λ, Δt), flat and row-major, as
/// [`crate::fused`] reads them.
#[derive(Debug, Clone)]
pub struct LossTables {
    pub horizon: usize,
    pub phases: usize,
    pub m: usize,
    pub dt: f64,
    pub kappa: f64,
    /// Rollout z_k = z₀ ⊙ mult_k + add_k, [H, M].
    pub mult: Vec<f32>,
    pub add: Vec<f32>,
    /// One step of the flow, [M].
    pub step_mult: Vec<f32>,
    pub step_add: Vec<f32>,
    /// Discount weights (1 − γ)γ^k, [H].
    pub w: Vec<f32>,
    /// The same with w₀ = 0 (terms that sum from k = 1), [H].
    pub w_from1: Vec<f32>,
    /// λ-scaled factor c_k = (1 − γd)/(1 − γ) ⊙ d^k, d = [1, e^{−λΔt}], [H, M].
    pub c: Vec<f32>,
}

impl LossTables {
    pub fn new(spec: &NetSpec, horizon: usize, gamma: f64, kappa: f64, omega: &[f64], lambda: &[f64], dt: f64) -> Self {
        let (p, m) = (spec.phases, spec.latent_dim);
        let (mut mult, mut add, mut c) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..horizon {
            let t = k as f64 * dt;
            for i in 0..m {
                if i < p {
                    mult.push(1.0);
                    add.push((omega[i] * t) as f32);
                    c.push(1.0);
                } else {
                    let d = (-lambda[i - p] * dt).exp();
                    mult.push((-lambda[i - p] * t).exp() as f32);
                    add.push(0.0);
                    c.push(((1.0 - gamma * d) / (1.0 - gamma) * d.powi(k as i32)) as f32);
                }
            }
        }
        let step_mult = (0..m).map(|i| if i < p { 1.0 } else { (-lambda[i - p] * dt).exp() as f32 }).collect();
        let step_add = (0..m).map(|i| if i < p { (omega[i] * dt) as f32 } else { 0.0 }).collect();
        let w: Vec<f32> = (0..horizon).map(|k| ((1.0 - gamma) * gamma.powi(k as i32)) as f32).collect();
        let mut w_from1 = w.clone();
        w_from1[0] = 0.0;
        Self { horizon, phases: p, m, dt, kappa, mult, add, step_mult, step_add, w, w_from1, c }
    }
}

/// Values of the six terms (each before its on/off switch).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Terms {
    pub rec: f64,
    pub enc: f64,
    pub dec: f64,
    pub lat: f64,
    pub rec_diff: f64,
    pub dec_diff: f64,
}

impl Terms {
    pub const NAMES: [&'static str; 6] = ["rec", "enc", "dec", "lat", "rec_diff", "dec_diff"];

    pub fn values(&self) -> [f64; 6] {
        [self.rec, self.enc, self.dec, self.lat, self.rec_diff, self.dec_diff]
    }

    /// The terms from their values in the order of [`Terms::NAMES`].
    pub fn from_values([rec, enc, dec, lat, rec_diff, dec_diff]: [f64; 6]) -> Self {
        Self { rec, enc, dec, lat, rec_diff, dec_diff }
    }

    /// The sum of the terms `on` switches on.
    pub fn total(&self, on: LossSwitches) -> f64 {
        self.values().iter().zip(on.flags()).filter(|(_, enabled)| *enabled).map(|(v, _)| v).sum()
    }
}
