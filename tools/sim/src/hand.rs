//! Teaching by hand in the simulator: freedrive (the servo off, gravity compensated, lightly
//! damped, as a UR's freedrive) and a simulated person's hand that guides the tool through a
//! demonstration, for tests and demos of the teach workflow.
//!
//! The hand holds the tool with a spring and a damper (position and orientation) and moves it
//! along the paper's figure-eight with a person's imperfections: a take starts from rest
//! wherever the arm was left, joins the path over [`HandConfig::approach_s`] while picking up
//! speed, keeps a tempo that drifts within ±[`HandConfig::tempo_drift`], trembles by
//! [`HandConfig::tremor_m`], and slows to a stop at its end, where the hand lets go. Everything
//! random is drawn from the take's seed, so a run is exact.

use glam::DVec3;
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::lemniscate::Lemniscate;

/// `[hand]` of the simulator config: the simulated hand's grip and imperfections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HandConfig {
    /// The grip's stiffness, N/m, and damping, N s/m.
    pub stiffness: f64,
    pub damping: f64,
    /// The grip on the tool's orientation (held as it was when the take began), N m/rad and
    /// N m s/rad.
    pub rot_stiffness: f64,
    pub rot_damping: f64,
    /// The tempo drifts within ± this share of the figure-eight's (0.2 Hz).
    pub tempo_drift: f64,
    /// Tremor amplitude, m (three tones between 6 and 11 Hz on each axis).
    pub tremor_m: f64,
    /// From rest onto the path and up to speed, s; and down to rest at the end, s.
    pub approach_s: f64,
    pub stop_s: f64,
    /// The first take's seed; take k draws from seed + k.
    pub seed: u64,
}

impl Default for HandConfig {
    fn default() -> Self {
        Self {
            stiffness: 1500.0,
            damping: 150.0,
            rot_stiffness: 40.0,
            rot_damping: 4.0,
            tempo_drift: 0.05,
            tremor_m: 0.002,
            approach_s: 1.5,
            stop_s: 1.0,
            seed: 1,
        }
    }
}

impl HandConfig {
    /// The fields' bounds, each named.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("stiffness", self.stiffness),
            ("damping", self.damping),
            ("rot_stiffness", self.rot_stiffness),
            ("rot_damping", self.rot_damping),
            ("approach_s", self.approach_s),
            ("stop_s", self.stop_s),
        ];
        for (name, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return Err(format!("hand.{name} must be positive, got {v}"));
            }
        }
        if !(0.0..0.5).contains(&self.tempo_drift) {
            return Err(format!("hand.tempo_drift must be within [0, 0.5), got {}", self.tempo_drift));
        }
        if !(0.0..=0.02).contains(&self.tremor_m) {
            return Err(format!("hand.tremor_m must be within [0, 0.02] m, got {}", self.tremor_m));
        }
        Ok(())
    }
}

/// The freedrive's damping on every joint, N m s/rad: the arm glides, and stops within about a
/// second when let go.
pub const FREEDRIVE_DAMPING: f64 = 2.0;

/// One take of the hand: where it began and what it draws.
#[derive(Debug, Clone)]
struct Take {
    /// Simulated time it began, s, and its length, s.
    t0: f64,
    duration: f64,
    /// The path's phase nearest the resting tool, rad, and the tool there.
    phase0: f64,
    rest: DVec3,
    /// The orientation held.
    orientation: UnitQuaternion<f64>,
    /// Tempo drift: two slow tones (amplitude share, angular frequency rad/s, phase).
    drift: [(f64, f64, f64); 2],
    /// Tremor: per axis three tones (amplitude m, angular frequency rad/s, phase).
    tremor: [[(f64, f64, f64); 3]; 3],
}

/// The simulated hand (see the module's doc).
#[derive(Debug, Clone)]
pub struct Hand {
    pub cfg: HandConfig,
    path: Lemniscate,
    take: Option<Take>,
    takes: u64,
    /// The path's phase now, rad.
    phase: f64,
    /// The hand's point and its velocity now.
    point: DVec3,
    point_vel: DVec3,
}

fn smoothstep(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

impl Hand {
    pub fn new(cfg: HandConfig) -> Self {
        Self {
            cfg,
            path: Lemniscate::paper(),
            take: None,
            takes: 0,
            phase: 0.0,
            point: DVec3::ZERO,
            point_vel: DVec3::ZERO,
        }
    }

    /// The path's angular frequency, rad/s.
    fn omega(&self) -> f64 {
        std::f64::consts::TAU * self.path.freq_hz
    }

    /// The path at phase `phase` (rad).
    fn on_path(&self, phase: f64) -> DVec3 {
        self.path.position(phase / self.omega())
    }

    /// Grasps the tool resting at `tool` (orientation `orientation`) at time `t` and guides it
    /// for `duration` s; a take under way is replaced.
    pub fn start_take(&mut self, t: f64, duration: f64, tool: [f64; 3], orientation: UnitQuaternion<f64>) {
        let mut rng = StdRng::seed_from_u64(self.cfg.seed.wrapping_add(self.takes));
        self.takes += 1;
        let rest = DVec3::from_array(tool);
        let phase0 = (0..1000)
            .map(|k| k as f64 * std::f64::consts::TAU / 1000.0)
            .min_by(|a, b| self.on_path(*a).distance(rest).total_cmp(&self.on_path(*b).distance(rest)))
            .unwrap_or(0.0);
        let drift_tone = |rng: &mut StdRng, share: f64| {
            let period = rng.random_range(6.0..16.0);
            (share, std::f64::consts::TAU / period, rng.random_range(0.0..std::f64::consts::TAU))
        };
        let drift = [drift_tone(&mut rng, 0.6), drift_tone(&mut rng, 0.4)];
        let tremor = std::array::from_fn(|_| {
            std::array::from_fn(|_| {
                let hz: f64 = rng.random_range(6.0..11.0);
                (1.0 / 3.0, std::f64::consts::TAU * hz, rng.random_range(0.0..std::f64::consts::TAU))
            })
        });
        self.phase = phase0;
        self.point = rest;
        self.point_vel = DVec3::ZERO;
        self.take = Some(Take { t0: t, duration, phase0, rest, orientation, drift, tremor });
    }

    /// A take is under way at `t`.
    pub fn holds(&self, t: f64) -> bool {
        self.take.as_ref().is_some_and(|k| t >= k.t0 && t < k.t0 + k.duration)
    }

    /// Moves the hand's point to time `t + dt`.
    pub fn advance(&mut self, t: f64, dt: f64) {
        let Some(take) = &self.take else { return };
        let tau = t + dt - take.t0;
        if tau >= take.duration {
            self.take = None;
            return;
        }
        let up = smoothstep(tau / self.cfg.approach_s);
        let down = smoothstep((take.duration - tau) / self.cfg.stop_s);
        let drift: f64 = take.drift.iter().map(|(a, w, p)| a * (w * tau + p).sin()).sum::<f64>() * self.cfg.tempo_drift;
        self.phase += self.omega() * (1.0 + drift) * up * down * dt;
        let offset = (take.rest - self.on_path(take.phase0)) * (1.0 - up);
        let tremor = DVec3::from_array(std::array::from_fn(|axis| {
            take.tremor[axis].iter().map(|(a, w, p)| a * (w * tau + p).sin()).sum::<f64>()
                * self.cfg.tremor_m
                * up
                * down
        }));
        let point = self.on_path(self.phase) + offset + tremor;
        self.point_vel = (point - self.point) / dt;
        self.point = point;
    }

    /// The hand's force (N) and torque (N m) on the tool, world frame, for the tool at `pos`
    /// moving at `vel`, turned `orientation` and turning at `omega`; zero between takes.
    pub fn wrench(
        &self,
        t: f64,
        pos: &Vector3<f64>,
        vel: &Vector3<f64>,
        orientation: &UnitQuaternion<f64>,
        omega: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let Some(take) = self.take.as_ref().filter(|_| self.holds(t)) else {
            return (Vector3::zeros(), Vector3::zeros());
        };
        let p = Vector3::new(self.point.x, self.point.y, self.point.z);
        let v = Vector3::new(self.point_vel.x, self.point_vel.y, self.point_vel.z);
        let force = (p - pos) * self.cfg.stiffness + (v - vel) * self.cfg.damping;
        let turn = (take.orientation * orientation.inverse()).scaled_axis();
        let torque = turn * self.cfg.rot_stiffness - omega * self.cfg.rot_damping;
        (force, torque)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SimConfig;
    use crate::sim::Sim;

    fn tool(sim: &Sim) -> (DVec3, f64) {
        let (p, _, v) = sim.tool();
        (DVec3::from_array(p), DVec3::from_array(v).length())
    }

    /// Freedrive floats the arm where it is; three takes of the hand guide it along the
    /// figure-eight, each from where the last left it, and leave it at rest.
    #[test]
    fn in_freedrive_the_hand_guides_the_tool_along_the_figure_eight_and_lets_it_rest() {
        let mut cfg = SimConfig::default();
        // Off the path: the first take must pick the arm up where it rests.
        cfg.initial_q = [0.1, -1.7, 1.6, -1.5, -1.57, 0.0];
        // Interpolating between targets, the servo must not blend from the target it had before
        // freedrive when freedrive ends (below).
        cfg.servo.interpolate = true;
        let mut sim = Sim::new(&cfg, 0);
        sim.set_freedrive(true);
        let start = tool(&sim).0;
        for _ in 0..500 {
            sim.step();
        }
        let (still, speed) = tool(&sim);
        assert!(still.distance(start) < 1e-3 && speed < 1e-3, "freedrive holds the arm: {} m", still.distance(start));
        let path = Lemniscate::paper();
        let off_path = |p: DVec3| {
            (0..2000).map(|k| path.position(k as f64 * 5.0 / 2000.0).distance(p)).fold(f64::INFINITY, f64::min)
        };
        for take in 0..3 {
            sim.start_hand_take(20.0);
            let (mut worst, mut sum, mut n, mut crossings, mut last_x) = (0.0f64, 0.0, 0.0, Vec::new(), f64::NAN);
            for k in 0..(22.0 / sim.dt) as usize {
                sim.step();
                let (p, _) = tool(&sim);
                let tau = k as f64 * sim.dt;
                if (3.0..19.0).contains(&tau) {
                    let d = off_path(p);
                    (worst, sum, n) = (worst.max(d), sum + d * d, n + 1.0);
                    let x = p.x - path.centre.x;
                    if last_x < 0.0 && x >= 0.0 {
                        crossings.push(tau);
                    }
                    last_x = x;
                }
            }
            let period = (crossings.last().unwrap() - crossings[0]) / (crossings.len() - 1) as f64;
            let (_, speed) = tool(&sim);
            eprintln!(
                "take {take}: {:.1} mm RMS off the path (worst {:.1}), period {period:.3} s, {:.1} mm/s at its end",
                1e3 * (sum / n).sqrt(),
                1e3 * worst,
                1e3 * speed
            );
            // Measured: 1.4 mm RMS, at worst 2.9 mm; periods 4.961-5.008 s; 0.3-0.5 mm/s.
            assert!((sum / n).sqrt() < 0.003 && worst < 0.005, "take {take}: {:.1} mm off the path", 1e3 * worst);
            assert!((period / 5.0 - 1.0).abs() < 0.06, "take {take}: period {period}");
            assert!(speed < 0.005, "take {take}: the arm still moves at {speed} m/s");
        }
        // Freedrive off: the servo holds where the hand left the arm, not where the arm was
        // before; it sags under gravity as a servo started there at rest does.
        let left = tool(&sim).0;
        let mut fresh = Sim::new(&SimConfig { initial_q: sim.q.into(), ..cfg.clone() }, 0);
        sim.set_freedrive(false);
        let (mut moved, mut sag) = (0.0f64, 0.0f64);
        for _ in 0..500 {
            sim.step();
            fresh.step();
            moved = moved.max(tool(&sim).0.distance(left));
            sag = sag.max(tool(&fresh).0.distance(left));
        }
        let (_, speed) = tool(&sim);
        assert!(
            moved < sag + 1e-3 && speed < 1e-3,
            "moved up to {moved} m after freedrive; a servo started there sags {sag} m"
        );
    }
}
