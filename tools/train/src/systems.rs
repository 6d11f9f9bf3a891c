//! Seeded generators for the paper's benchmark systems, with the protocols of
//! `shared/reference-facts.md`.

use crate::data::{Dataset, Trajectory};
use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, StandardNormal, Uniform};

/// A built-in benchmark system and its parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum System {
    /// ẋ = [[0, −ω], [ω, 0]] x − (|x|² − α) x. Initial points at angle U(−π, π) and radius
    /// √α + 2·N(0, 1); each trajectory lasts half a period.
    LimitCycle { alpha: f64, omega: f64 },
    /// The Stuart–Landau-type 3-D oscillator (ω = 1.9, b = 0.1, c = 0.4); initial states N(0, I).
    StuartLandau,
    /// Rössler with a = b = 0.2, c = 2.5; initial states N(0, I).
    Rossler,
}

/// The generator seed of a fresh held-out set (`isochron-train eval --fresh N`): another seed
/// than any training's.
pub const FRESH_SEED: u64 = 1_000_000;

/// How many trajectories of how many samples at which interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Protocol {
    pub trajectories: usize,
    pub steps: usize,
    pub dt: f64,
}

impl System {
    pub fn observables(&self) -> Vec<String> {
        let n = match self {
            System::LimitCycle { .. } => 2,
            _ => 3,
        };
        (1..=n).map(|i| format!("x{i}")).collect()
    }

    /// The reference's data protocol for this system.
    pub fn reference_protocol(&self) -> Protocol {
        match self {
            System::LimitCycle { .. } => Protocol { trajectories: 500, steps: 100, dt: std::f64::consts::PI / 200.0 },
            System::StuartLandau => {
                Protocol { trajectories: 50, steps: 500, dt: 10.0 * std::f64::consts::TAU / 1.9 / 500.0 }
            }
            System::Rossler => Protocol { trajectories: 50, steps: 500, dt: 0.16 },
        }
    }

    /// A fresh held-out set (`isochron-train eval --fresh N`): `count` trajectories of the
    /// protocol's length and interval, from generator seed `seed` ([`FRESH_SEED`] unless asked).
    pub fn fresh(&self, p: Protocol, count: usize, seed: u64) -> Dataset {
        self.generate(Protocol { trajectories: count, ..p }, seed)
    }

    /// Generates a dataset; the same seed always gives the same data.
    pub fn generate(&self, p: Protocol, seed: u64) -> Dataset {
        let mut rng = StdRng::seed_from_u64(seed);
        let trajectories = (0..p.trajectories)
            .map(|_| {
                let data = match *self {
                    System::LimitCycle { alpha, omega } => limit_cycle(&mut rng, alpha, omega, p),
                    System::StuartLandau => integrate(&mut rng, stuart_landau, p),
                    System::Rossler => integrate(&mut rng, rossler, p),
                };
                Trajectory { data }
            })
            .collect();
        Dataset {
            observables: self.observables(),
            dt: p.dt,
            trajectories,
            origin: format!("{self:?}"),
            tempo_period: None,
        }
    }
}

/// The limit cycle has a closed-form solution in polar coordinates:
/// ρ(t)² = α / (1 + (α/ρ₀² − 1) e^{−2αt}), θ(t) = θ₀ + ωt. Sampling it is exact.
fn limit_cycle(rng: &mut StdRng, alpha: f64, omega: f64, p: Protocol) -> Vec<f64> {
    let angle = Uniform::new(-std::f64::consts::PI, std::f64::consts::PI).unwrap().sample(rng);
    let n: f64 = StandardNormal.sample(rng);
    let radius = alpha.sqrt() + 2.0 * n;
    let (x0, y0) = (radius * angle.cos(), radius * angle.sin());
    let (rho0, theta0) = ((x0 * x0 + y0 * y0).sqrt(), y0.atan2(x0));
    let mut out = Vec::with_capacity(p.steps * 2);
    for k in 0..p.steps {
        let t = k as f64 * p.dt;
        let rho = if rho0 == 0.0 {
            0.0
        } else {
            (alpha / (1.0 + (alpha / (rho0 * rho0) - 1.0) * (-2.0 * alpha * t).exp())).sqrt()
        };
        let theta = theta0 + omega * t;
        out.extend([rho * theta.cos(), rho * theta.sin()]);
    }
    out
}

fn stuart_landau(y: &[f64; 3]) -> [f64; 3] {
    let (omega, b, c) = (1.9, 0.1, 0.4);
    let a = omega + b;
    let rho2 = y[0] * y[0] + y[1] * y[1] + y[2] * y[2];
    let rho = rho2.sqrt();
    let rho_xy = (y[0] * y[0] + y[1] * y[1]).sqrt();
    // The y₃ coupling is singular on the z axis; it is bounded there (|y₁|/ρ_xy ≤ 1), so skip it.
    let coupling = if rho_xy > 1e-12 { c * y[2] * y[2] / (rho_xy * rho) } else { 0.0 };
    [
        y[0] - a * y[1] - rho2 * (y[0] - b * y[1]) + coupling * y[0],
        a * y[0] + y[1] - rho2 * (b * y[0] + y[1]) + coupling * y[1],
        (1.0 - rho2 - c * rho_xy / rho.max(1e-12)) * y[2],
    ]
}

fn rossler(y: &[f64; 3]) -> [f64; 3] {
    let (a, b, c) = (0.2, 0.2, 2.5);
    [-y[1] - y[2], y[0] + a * y[1], b + y[0] * y[2] - c * y[2]]
}

/// Fixed-step RK4 with 20 sub-steps per sample, from a N(0, I) initial state. Some N(0, I)
/// states escape to infinity (Rössler's ż = b + z(x − c) grows without bound once x stays
/// above c): such a draw is rejected and another taken, so every trajectory is an orbit of
/// the attractor.
fn integrate(rng: &mut StdRng, f: fn(&[f64; 3]) -> [f64; 3], p: Protocol) -> Vec<f64> {
    for _ in 0..1000 {
        let mut y = [0.0; 3];
        for v in &mut y {
            *v = rng.sample(StandardNormal);
        }
        if let Some(out) = integrate_from(y, f, p) {
            return out;
        }
    }
    panic!("1000 initial states in a row escaped: the system has no attractor near the origin");
}

/// The trajectory from `y`, or `None` when it leaves |y| < 1e3.
fn integrate_from(mut y: [f64; 3], f: fn(&[f64; 3]) -> [f64; 3], p: Protocol) -> Option<Vec<f64>> {
    const SUB: usize = 20;
    let h = p.dt / SUB as f64;
    let mut out = Vec::with_capacity(p.steps * 3);
    for _ in 0..p.steps {
        if !y.iter().all(|v| v.abs() < 1e3) {
            return None;
        }
        out.extend_from_slice(&y);
        for _ in 0..SUB {
            let k1 = f(&y);
            let k2 = f(&add(&y, &k1, h / 2.0));
            let k3 = f(&add(&y, &k2, h / 2.0));
            let k4 = f(&add(&y, &k3, h));
            for i in 0..3 {
                y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
    }
    Some(out)
}

fn add(y: &[f64; 3], k: &[f64; 3], h: f64) -> [f64; 3] {
    [y[0] + h * k[0], y[1] + h * k[1], y[2] + h * k[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limit_cycle_converges_to_radius_sqrt_alpha() {
        let sys = System::LimitCycle { alpha: 1.0, omega: 2.0 };
        let p = Protocol { trajectories: 20, steps: 2000, dt: 0.01 };
        let d = sys.generate(p, 7);
        for t in &d.trajectories {
            let last = &t.data[t.data.len() - 2..];
            assert!(((last[0].powi(2) + last[1].powi(2)).sqrt() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn limit_cycle_closed_form_satisfies_the_ode() {
        let sys = System::LimitCycle { alpha: 1.0, omega: 2.0 };
        let dt = 1e-4;
        let d = sys.generate(Protocol { trajectories: 3, steps: 200, dt }, 1);
        for t in &d.trajectories {
            for k in 1..199 {
                let (x, y) = (t.data[2 * k], t.data[2 * k + 1]);
                let r2 = x * x + y * y;
                let fx = x - 2.0 * y - x * r2;
                let dx = (t.data[2 * k + 2] - t.data[2 * k - 2]) / (2.0 * dt);
                assert!((dx - fx).abs() < 1e-3 * (1.0 + fx.abs()), "{dx} vs {fx}");
            }
        }
    }

    #[test]
    fn generation_is_seeded() {
        let sys = System::Rossler;
        let p = Protocol { trajectories: 2, steps: 50, dt: 0.16 };
        assert_eq!(sys.generate(p, 3).trajectories, sys.generate(p, 3).trajectories);
        assert_ne!(sys.generate(p, 3).trajectories, sys.generate(p, 4).trajectories);
    }

    #[test]
    fn rossler_trajectories_stay_on_the_attractor() {
        let d = System::Rossler.generate(System::Rossler.reference_protocol(), 0);
        assert_eq!(d.trajectories.len(), 50);
        for t in &d.trajectories {
            assert!(t.data.iter().all(|v| v.is_finite() && v.abs() < 1e3));
        }
    }

    #[test]
    fn stuart_landau_settles_on_a_bounded_orbit() {
        let d = System::StuartLandau.generate(System::StuartLandau.reference_protocol(), 0);
        for t in d.trajectories.iter().take(5) {
            let tail = &t.data[t.data.len() - 300..];
            assert!(tail.iter().all(|v| v.is_finite() && v.abs() < 2.0));
        }
    }
}
