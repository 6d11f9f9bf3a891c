//! Demonstrations: a figure-eight (lemniscate of Gerono) through the home tool position,
//! turned into joint targets by closed-form IK at the control rate and tracked by the servo.

use glam::DVec3;
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};
use ur5e::{DOF, JointVec};

use crate::config::SimConfig;
use crate::sim::Sim;

pub use crate::lemniscate::Lemniscate;

/// The home tool orientation, held throughout the figure-eight.
pub fn home_orientation() -> nalgebra::UnitQuaternion<f64> {
    ur5e::tool_pose(&JointVec::from(ur5e::HOME)).rotation
}

/// A tool position (home orientation) as a pose.
pub fn pose_at(p: DVec3) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(Vector3::new(p.x, p.y, p.z)), home_orientation())
}

/// One recorded run: at each sample, the time, measured tool position and velocity, and the
/// desired position.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    pub t: Vec<f64>,
    pub pos: Vec<[f64; 3]>,
    pub vel: Vec<[f64; 3]>,
    pub desired: Vec<[f64; 3]>,
}

impl Recording {
    /// RMS and maximum of ‖pos − desired‖ over samples with t in [from, to], m.
    pub fn tracking_error(&self, from: f64, to: f64) -> (f64, f64) {
        let errs: Vec<f64> = (0..self.t.len())
            .filter(|&k| self.t[k] >= from && self.t[k] <= to)
            .map(|k| (0..3).map(|i| (self.pos[k][i] - self.desired[k][i]).powi(2)).sum::<f64>().sqrt())
            .collect();
        let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len().max(1) as f64).sqrt();
        (rms, errs.iter().cloned().fold(0.0, f64::max))
    }
}

/// How a demonstration starts.
#[derive(Debug, Clone, Copy)]
pub struct Start {
    /// Joint-space perturbation of the initial configuration (rad, standard deviation).
    pub joint_sigma: f64,
    /// Where on the figure-eight the run starts, as a fraction of a period. (Starting at the
    /// self-crossing at rest, 0 or 0.5, leaves the phase ambiguous to any encoder.)
    pub phase: f64,
    pub seed: u64,
    /// A push during the run: a constant tool force (N, world frame) over [t, t + 0.2 s).
    pub push: Option<(f64, [f64; 3])>,
    /// Ease in over this many seconds (0: none): the reference starts where the tool is, at
    /// rest, and blends onto the figure-eight while the figure-eight's own clock speeds up
    /// from 0 to 1, as a person starts a movement. Without it the reference runs at full speed
    /// from the first tick and the servo lunges after it.
    pub ease_s: f64,
}

/// 3x² − 2x³ on [0, 1], 0 before and 1 after.
fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// The figure-eight's clock after `t` s of a run that eases in over `ease` s: its speed is
/// smoothstep(t / ease), so it lags the wall clock by ease / 2 once eased in.
fn eased_clock(t: f64, ease: f64) -> f64 {
    if ease <= 0.0 || t >= ease {
        return t - 0.5 * ease.max(0.0);
    }
    let x = t / ease;
    ease * (x * x * x - 0.5 * x * x * x * x)
}

/// How long a demonstration's push lasts (s).
pub const PUSH_S: f64 = 0.2;

/// Tracks `lem` for `duration` s with targets every `cfg.ipc.control_period_s`, sampling every
/// `sample_dt`. The robot starts at rest at the start point's IK (perturbed by `start`).
pub fn track(
    cfg: &SimConfig,
    lem: &Lemniscate,
    duration: f64,
    sample_dt: f64,
    start: Start,
) -> anyhow::Result<Recording> {
    let mut cfg = cfg.clone();
    let q_home = JointVec::from(ur5e::HOME);
    let t_off = start.phase / lem.freq_hz;
    let q0 = ur5e::ik_nearest(&pose_at(lem.position(t_off)), &q_home)
        .ok_or_else(|| anyhow::anyhow!("the lemniscate's start is out of reach"))?;
    let mut rng = StdRng::seed_from_u64(start.seed);
    let mut q_init = q0;
    if start.joint_sigma > 0.0 {
        let n = Normal::new(0.0, start.joint_sigma)?;
        for i in 0..DOF {
            q_init[i] += n.sample(&mut rng);
        }
    }
    cfg.initial_q = q_init.into();
    let mut sim = Sim::new(&cfg, start.seed);
    if let Some((t, f)) = start.push {
        sim.disturbance.constant = f.into();
        sim.disturbance.constant_from = t;
        sim.disturbance.constant_until = t + PUSH_S;
    }
    let period = cfg.ipc.control_period_s;
    let substeps = (period / sim.dt).round() as usize;
    let sample_every = (sample_dt / sim.dt).round() as usize;
    let mut q_prev = q0;
    let start_pos = {
        let p = ur5e::tool_pose(&q_init).translation.vector;
        DVec3::new(p.x, p.y, p.z)
    };
    // Where the reference is at time t: the figure-eight on its (eased) clock, blended in from
    // the start position.
    let reference = |t: f64| {
        let on = lem.position(eased_clock(t, start.ease_s) + t_off);
        if start.ease_s > 0.0 { start_pos.lerp(on, smoothstep(t / start.ease_s)) } else { on }
    };
    let mut rec = Recording::default();
    let steps = (duration / sim.dt).round() as usize;
    for step in 0..steps {
        if step % substeps == 0 {
            let t = sim.t;
            let q = ur5e::ik_nearest(&pose_at(reference(t)), &q_prev)
                .ok_or_else(|| anyhow::anyhow!("the lemniscate leaves the workspace at t = {t:.2} s"))?;
            let qd = if step == 0 { JointVec::zeros() } else { (q - q_prev) / period };
            sim.offer_target(q, qd);
            q_prev = q;
        }
        if step % sample_every == 0 {
            let (p, _, v) = sim.tool();
            let d = reference(sim.t);
            rec.t.push(sim.t);
            rec.pos.push(p);
            rec.vel.push(v);
            rec.desired.push([d.x, d.y, d.z]);
        }
        sim.step();
    }
    Ok(rec)
}

/// Writes recordings in the trainer's CSV format (trajectory, t, six observables).
pub fn write_csv(path: &std::path::Path, recs: &[Recording]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(["trajectory", "t", "x", "y", "z", "vx", "vy", "vz"])?;
    for (i, r) in recs.iter().enumerate() {
        for k in 0..r.t.len() {
            let mut row = vec![i.to_string(), format!("{:.6}", r.t[k])];
            row.extend(r.pos[k].iter().chain(&r.vel[k]).map(|v| format!("{v:.9}")));
            w.write_record(&row)?;
        }
    }
    w.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lemniscate_velocity_is_the_derivative() {
        let l = Lemniscate::paper();
        for k in 0..50 {
            let t = k as f64 * 0.1;
            let fd = (l.position(t + 1e-6) - l.position(t - 1e-6)) / 2e-6;
            assert!((fd - l.velocity(t)).length() < 1e-7);
        }
        assert!((l.position(0.0) - l.centre).length() < 1e-12);
    }

    #[test]
    fn the_eased_clock_starts_at_rest_and_joins_the_wall_clock_smoothly() {
        let ease = 1.5;
        let speed = |t: f64| (eased_clock(t + 1e-6, ease) - eased_clock(t - 1e-6, ease)) / 2e-6;
        assert_eq!(eased_clock(0.0, ease), 0.0);
        assert!(speed(1e-5).abs() < 1e-6);
        assert!((eased_clock(ease, ease) - 0.5 * ease).abs() < 1e-12);
        assert!((speed(ease) - 1.0).abs() < 1e-6 && (speed(ease + 1.0) - 1.0).abs() < 1e-9);
        assert!((eased_clock(3.0, 0.0) - 3.0).abs() < 1e-12);
    }
}
