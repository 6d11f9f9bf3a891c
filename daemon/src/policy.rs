//! Motion policies behind one interface: given the measured observation, produce the desired
//! one for this tick. The phase-amplitude policy integrates the analytic latent flow and
//! couples the latent to the robot with interactive feedback.

use crate::dmp::{Dmp, DmpState};
use crate::latent::phase;
use crate::model::{EvalError, PhaseAmplitudeModel};
use crate::observe::Observation;

/// Per-tick parameters the operator can change at run time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickParams {
    /// Phase-speed factor (slow motion < 1).
    pub speed: f64,
    /// Scale of the motion about the cycle's centre.
    pub scale: f64,
    pub feedback: bool,
}

impl Default for TickParams {
    fn default() -> Self {
        Self { speed: 1.0, scale: 1.0, feedback: true }
    }
}

/// A motion policy: reset from the first observation, then one step per tick.
pub trait Policy: Send {
    fn reset(&mut self, x: &[f64]) -> Result<(), EvalError>;
    /// Advances by `dt` seconds of robot time and writes the desired observation into `out`.
    fn tick(&mut self, x: &[f64], dt: f64, p: &TickParams, out: &mut [f64]) -> Result<(), EvalError>;
    /// The first phase, unwrapped (rad), for telemetry.
    fn phase(&self) -> f64;
    fn name(&self) -> &'static str;
    /// New feedback gains (policies without feedback ignore them).
    fn set_gains(&mut self, _gains: Gains) {}
}

/// Feedback gains in continuous time (1/s), one per latent; the per-tick gain is
/// k = 1 − e^{−gΔt}, so behaviour does not depend on the loop rate.
#[derive(Debug, Clone, PartialEq)]
pub struct Gains {
    pub g: Vec<f64>,
    /// Phase feed-forward φ_ff (rad), one per phase.
    pub phi_ff: Vec<f64>,
}

impl Gains {
    /// The same gain g for every latent.
    pub fn uniform(g: f64, latent_dim: usize, phases: usize) -> Self {
        Self { g: vec![g; latent_dim], phi_ff: vec![0.0; phases] }
    }

    /// The baton experiment's scaling: g_i = g/ω₀ · [ω, λ]_i with ω₀ the slowest frequency.
    pub fn scaled(g: f64, omega: &[f64], lambda: &[f64]) -> Self {
        let w0 = omega.iter().cloned().fold(f64::INFINITY, f64::min);
        Self { g: omega.iter().chain(lambda).map(|r| g / w0 * r).collect(), phi_ff: vec![0.0; omega.len()] }
    }

    /// Converts a per-step gain k of a discrete filter with step `dt` (as the paper gives
    /// them) into the continuous gain: g = −ln(1 − k)/dt.
    pub fn continuous_from_step(k: f64, dt: f64) -> f64 {
        -(1.0 - k).ln() / dt
    }
}

/// The phase-amplitude policy: z_pred = flow(z, Δt·speed); z = z_pred + k ⊙ (h(x̃) − z_pred)
/// (phases by the shortest wrapped angle, plus φ_ff); x_des = ζ(z).
pub struct PhaseAmplitudePolicy {
    model: PhaseAmplitudeModel,
    obs: Observation,
    pub gains: Gains,
    /// The latent, phases unwrapped.
    z: Vec<f64>,
    scratch_x: Vec<f64>,
    scratch_z: Vec<f64>,
}

impl PhaseAmplitudePolicy {
    pub fn new(model: PhaseAmplitudeModel, obs: Observation, gains: Gains) -> Self {
        let m = model.card().latent_dim;
        let n = model.card().n_obs();
        Self { model, obs, gains, z: vec![0.0; m], scratch_x: vec![0.0; n], scratch_z: vec![0.0; m] }
    }

    pub fn latent(&self) -> &[f64] {
        &self.z
    }

    pub fn model(&self) -> &PhaseAmplitudeModel {
        &self.model
    }
}

impl Policy for PhaseAmplitudePolicy {
    fn reset(&mut self, x: &[f64]) -> Result<(), EvalError> {
        self.scratch_x.copy_from_slice(x);
        self.obs.to_model(&mut self.scratch_x, 1.0, 1.0);
        self.z = self.model.encode(&self.scratch_x)?;
        Ok(())
    }

    fn tick(&mut self, x: &[f64], dt: f64, p: &TickParams, out: &mut [f64]) -> Result<(), EvalError> {
        let phases = self.model.card().phases;
        self.model.flow().advance(&mut self.z, dt * p.speed);
        if p.feedback {
            self.scratch_x.copy_from_slice(x);
            self.obs.to_model(&mut self.scratch_x, p.speed, p.scale);
            let h = self.model.encode(&self.scratch_x)?;
            for i in 0..self.z.len() {
                let k = 1.0 - (-self.gains.g[i] * dt).exp();
                let dz =
                    if i < phases { phase::shortest(self.z[i], h[i]) + self.gains.phi_ff[i] } else { h[i] - self.z[i] };
                self.z[i] += k * dz;
            }
        }
        // The graphs run in f32: feed them wrapped phases so precision does not decay.
        for i in 0..self.z.len() {
            self.scratch_z[i] = if i < phases { phase::wrap(self.z[i]) } else { self.z[i] };
        }
        let x_des = self.model.decode(&self.scratch_z)?;
        out.copy_from_slice(&x_des);
        self.obs.to_robot(out, p.speed, p.scale);
        Ok(())
    }

    fn phase(&self) -> f64 {
        self.z[0]
    }

    fn name(&self) -> &'static str {
        "phase-amplitude"
    }

    fn set_gains(&mut self, gains: Gains) {
        if gains.g.len() == self.z.len() && gains.phi_ff.len() == self.model.card().phases {
            self.gains = gains;
        }
    }
}

/// The rhythmic DMP baseline behind the same interface: no coupling to the robot (the
/// classical DMP runs open loop once started); slow motion scales τ and reshape scales the
/// amplitude r, velocity observables by speed × scale so that they stay the derivatives of
/// the positions.
pub struct DmpPolicy {
    dmp: Dmp,
    obs: Observation,
    state: DmpState,
    r: Vec<f64>,
    start_phase: Option<f64>,
}

impl DmpPolicy {
    pub fn new(dmp: Dmp, obs: Observation) -> Result<Self, EvalError> {
        if dmp.n_obs() != obs.len() {
            return Err(EvalError::Shape { what: "dmp", expected: obs.len(), got: dmp.n_obs() });
        }
        let n = dmp.n_obs();
        let state = dmp.state(0.0, dmp.goal.clone(), vec![0.0; n]);
        Ok(Self { dmp, obs, state, r: vec![1.0; n], start_phase: None })
    }

    /// Starts at this phase instead of the nearest demonstrated sample: a run that begins
    /// where the demonstration began replays it from φ = 0, as a DMP is meant to.
    pub fn starting_at_phase(mut self, phi: f64) -> Self {
        self.start_phase = Some(phi);
        self
    }

    pub fn dmp(&self) -> &Dmp {
        &self.dmp
    }
}

impl Policy for DmpPolicy {
    fn reset(&mut self, x: &[f64]) -> Result<(), EvalError> {
        if x.len() != self.dmp.n_obs() {
            return Err(EvalError::Shape { what: "dmp", expected: self.dmp.n_obs(), got: x.len() });
        }
        self.state = self.dmp.start(x);
        if let Some(phi) = self.start_phase.take() {
            self.state.phi = phi;
        }
        Ok(())
    }

    fn tick(&mut self, _x: &[f64], dt: f64, p: &TickParams, out: &mut [f64]) -> Result<(), EvalError> {
        for (j, r) in self.r.iter_mut().enumerate() {
            *r = if self.obs.velocity_of[j].is_some() { p.scale * p.speed } else { p.scale };
        }
        self.dmp.step(&mut self.state, dt, p.speed, &self.r);
        out.copy_from_slice(&self.state.y);
        Ok(())
    }

    fn phase(&self) -> f64 {
        self.state.phi
    }

    fn name(&self) -> &'static str {
        "dmp"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dmp_policy_keeps_velocities_the_derivatives_of_positions_in_slow_motion() {
        let (omega, dt) = (2.0, 0.01);
        let names: Vec<String> = ["x", "vx"].iter().map(|s| s.to_string()).collect();
        let demo: Vec<f64> =
            (0..700).flat_map(|k| [0.3 * (omega * dt * k as f64).sin(), 0.6 * (omega * dt * k as f64).cos()]).collect();
        let dmp = Dmp::fit(&names, &demo, dt, omega, 0.0, Default::default()).unwrap();
        let obs = Observation::new(&names, &[0.0, 0.0]).unwrap();
        let mut p = DmpPolicy::new(dmp, obs).unwrap().starting_at_phase(0.0);
        p.reset(&[0.0, 0.6]).unwrap();
        let params = TickParams { speed: 0.5, scale: 0.5, feedback: false };
        let mut out = [0.0; 2];
        let mut xs = Vec::new();
        for _ in 0..2000 {
            p.tick(&[0.0, 0.0], dt, &params, &mut out).unwrap();
            xs.push(out);
        }
        // After the transient: x swings ±0.3·0.5 and vx is its derivative (±0.15·ω·0.5).
        let tail = &xs[1000..];
        let amp = tail.iter().map(|o| o[0].abs()).fold(0.0, f64::max);
        assert!((amp - 0.15).abs() < 0.005, "amplitude {amp}");
        for k in 1..tail.len() - 1 {
            let fd = (tail[k + 1][0] - tail[k - 1][0]) / (2.0 * dt);
            assert!((fd - tail[k][1]).abs() < 0.01, "dx/dt {fd} vs vx {}", tail[k][1]);
        }
    }

    #[test]
    fn gain_conversion_round_trips() {
        let g = Gains::continuous_from_step(5e-2, 0.05);
        assert!((1.0 - (-g * 0.05f64).exp() - 5e-2).abs() < 1e-12);
        let s = Gains::scaled(0.02, &[1.0, 3.0], &[3.19, 9.42]);
        assert_eq!(s.g.len(), 4);
        assert!((s.g[0] - 0.02).abs() < 1e-12 && (s.g[1] - 0.06).abs() < 1e-12);
    }
}
