//! The controller and the simulated UR5e in one process, stepped in lockstep: every 20 ms of
//! simulated time the controller (`isochron_control::controller::Controller`, the same code isochrond
//! runs, through the one tick driver `isochron_runtime::Step`) sees the robot state and offers
//! a PD target, then the physics runs 10 steps of 2 ms. Deterministic for a seed; the
//! cross-process path is covered by the integration tests.

use anyhow::{Context, Result};
use isochron_control::controller::Controller;
use isochron_control::policy::{Policy, TickParams};
use isochron_model::observe::Observation;
use isochron_runtime::config::DaemonConfig;
use isochron_runtime::{Step, Update};
use ur5e::JointVec;
use ur5e_sim::config::SimConfig;
use ur5e_sim::sim::Sim;

/// What happens to the robot during a run.
#[derive(Debug, Clone, Copy)]
pub struct Conditions {
    pub duration: f64,
    /// Tool force noise σ (N per axis), resampled at the control rate.
    pub noise_sigma: f64,
    /// Control cut [from, until) in s (targets ignored: the servo holds the last one).
    pub cut: Option<(f64, f64)>,
    /// A push: a constant tool force (N, world frame) over [from, until) s.
    pub push: Option<(f64, f64, [f64; 3])>,
    /// A protective stop over [from, until) s, as a UR raises one and the dashboard's unlock
    /// ends it: the arm holds where it is, ignores targets and reports the stop.
    pub stop: Option<(f64, f64)>,
    /// The operator's `isochronctl hold` at `from` and `start` at `until` (s); a hold from 0
    /// is a controller that comes up holding, and its first start.
    pub hold: Option<(f64, f64)>,
    /// No state reaches the controller over [from, until) s (a bridge or a network that
    /// stalled) while the robot runs on: without targets its servo holds where it is after
    /// the simulator's target timeout, as `ur5e-sim` and the RTDE bridge do.
    pub gap: Option<(f64, f64)>,
    /// The robot stopped (SIGSTOP of `ur5e-sim`) at `at` s for `seconds` s of the controller's
    /// clock: the physics frozen mid-motion, no state meanwhile; it then continues from where
    /// it froze, moving, and holds there at once (its target timed out while it was stopped).
    pub freeze: Option<(f64, f64)>,
    pub params: TickParams,
    pub seed: u64,
}

impl Conditions {
    /// A run of `duration` s without noise, cut, push, stop, hold, gap or freeze, at the
    /// default tick (speed and scale 1, feedback on), noise seed 7: what each scenario varies
    /// from.
    pub fn calm(duration: f64) -> Self {
        Self {
            duration,
            noise_sigma: 0.0,
            cut: None,
            push: None,
            stop: None,
            hold: None,
            gap: None,
            freeze: None,
            params: TickParams::default(),
            seed: 7,
        }
    }
}

/// Samples every `sample_dt` s: time, measured tool position, velocity and orientation,
/// desired position, first phase.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    pub t: Vec<f64>,
    pub pos: Vec<[f64; 3]>,
    pub vel: Vec<[f64; 3]>,
    /// The tool's orientation (w, x, y, z).
    pub rot: Vec<[f64; 4]>,
    pub desired: Vec<[f64; 3]>,
    pub phase: Vec<f64>,
    /// The fastest joint's speed, rad/s.
    pub joint_speed: Vec<f64>,
    /// Ticks on which the controller raised a fault bit: it held the robot, or a limit (the
    /// workspace, the joint speed, the tool or joint lead over the measured robot) acted.
    pub fault_ticks: usize,
    /// Ticks on which the controller held a robot that reported a stop (`ROBOT_STOPPED`).
    pub stopped_ticks: usize,
    /// How the policy's lag calibration ended (None: the policy has no feedback).
    pub calibration: Option<String>,
    /// How many of its calibrations the policy refused.
    pub calibrations_refused: usize,
    /// Why the operator's start (`Conditions::hold`) was refused, if it was.
    pub start_refused: Option<String>,
    /// The fault bits of the tick at each sample (sampled at the control period: every tick's).
    pub faults: Vec<u32>,
}

impl Trace {
    /// The samples with t in [from, until).
    pub fn during(&self, from: f64, until: f64) -> Vec<usize> {
        (0..self.t.len()).filter(|&k| self.t[k] >= from && self.t[k] < until).collect()
    }

    /// Why a figure over [from, until) of this run would not be sound: the run covers less than
    /// `needs_s` of the window (`until` may be infinite: to the run's end). None when it covers
    /// enough. Tables print the reason in the figure's place, never a number over a clipped
    /// window.
    pub fn too_short(&self, from: f64, until: f64, needs_s: f64) -> Option<String> {
        let step = if self.t.len() >= 2 { self.t[1] - self.t[0] } else { 0.0 };
        let end = self.t.last().map_or(0.0, |t| t + step);
        let covered = (until.min(end) - from).max(0.0);
        (covered + 1e-9 < needs_s)
            .then(|| format!("— (the run covers {covered:.1} s from t = {from:.1} s; it needs {needs_s:.1} s)"))
    }

    /// The highest tool speed over the samples `ks`.
    pub fn peak_speed(&self, ks: &[usize]) -> f64 {
        isochron_model::run_metrics::peak_speed(&self.vel, ks)
    }

    /// How far the first phase advanced between the first samples at `from` and at `until`
    /// (the first and the last sample where there is none).
    pub fn phase_advance(&self, from: f64, until: f64) -> f64 {
        let a = self.t.iter().position(|&t| t >= from).unwrap_or(0);
        let b = self.t.iter().position(|&t| t >= until).unwrap_or(self.t.len() - 1);
        self.phase[b] - self.phase[a]
    }

    /// One coordinate of the tool position against time, for plots.
    pub fn series(&self, axis: usize) -> Vec<(f64, f64)> {
        self.t.iter().zip(&self.pos).map(|(t, p)| (*t, p[axis])).collect()
    }
}

pub const CONTROL_PERIOD: f64 = 0.02;

/// Runs `policy` on the robot from joint configuration `q0` at rest, in the controller of the
/// built-in daemon config with the motion running from the first tick
/// ([`DaemonConfig::running_controller`]).
pub fn run(policy: Box<dyn Policy>, obs: Observation, q0: JointVec, c: &Conditions, sample_dt: f64) -> Result<Trace> {
    run_controller(DaemonConfig::built_in().running_controller(policy, obs), q0, c, sample_dt)
}

/// Runs `controller` (as `DaemonConfig::controller` builds it for isochrond) on the robot from
/// joint configuration `q0` at rest.
pub fn run_controller(controller: Controller, q0: JointVec, c: &Conditions, sample_dt: f64) -> Result<Trace> {
    let mut cfg = SimConfig::default();
    cfg.initial_q = q0.into();
    cfg.ipc.control_period_s = CONTROL_PERIOD;
    let mut sim = Sim::new(&cfg, c.seed);
    if c.noise_sigma > 0.0 {
        sim.disturbance.noise_sigma = c.noise_sigma;
        sim.disturbance.noise_rate_hz = 1.0 / CONTROL_PERIOD;
    }
    if let Some((a, b)) = c.cut {
        sim.disturbance.cut_from = a;
        sim.disturbance.cut_until = b;
    }
    if let Some((a, b, f)) = c.push {
        sim.disturbance.constant = f.into();
        sim.disturbance.constant_from = a;
        sim.disturbance.constant_until = b;
    }
    let mut tick = Step { controller, params: c.params };
    let substeps = (CONTROL_PERIOD / sim.dt).round() as usize;
    let sample_every = (sample_dt / sim.dt).round() as usize;
    let steps = (c.duration / sim.dt).round() as usize;
    let mut trace = Trace::default();
    let mut desired = [f64::NAN; 3];
    let mut phase = 0.0;
    let (mut faults, mut refused, mut gap_held, mut frozen) = (0, false, false, false);
    for step in 0..steps {
        if step % substeps == 0 {
            if let Some((a, b)) = c.stop {
                let stopped = sim.t >= a && sim.t < b;
                if stopped && !sim.disturbance.protective_stop {
                    sim.hold();
                }
                sim.disturbance.protective_stop = stopped;
            }
            if let Some((a, b)) = c.hold {
                let t = (step / substeps) as f64 * CONTROL_PERIOD;
                // A hold is always accepted; a start may be refused (it is decided on the next
                // state, where `take_start_refusal` below reads it, or refused at once while
                // the motion runs).
                let asked = if (t - a).abs() < CONTROL_PERIOD / 2.0 {
                    Some(Update::Hold)
                } else if (t - b).abs() < CONTROL_PERIOD / 2.0 {
                    Some(Update::Start)
                } else {
                    None
                };
                if let Some(why) = asked.and_then(|u| tick.apply(u).refused) {
                    trace.start_refused.get_or_insert_with(|| why.to_string());
                }
            }
            let flags = ur5e_sim::run::status_flags(&sim, false);
            let state = ur5e_sim::run::state_message(&sim, (step / substeps) as u64 + 1, flags, 0);
            if let Some((at, seconds)) = c.freeze {
                if sim.t >= at && !std::mem::replace(&mut frozen, true) {
                    for _ in 0..(seconds / CONTROL_PERIOD).round() as usize {
                        tick.tick(None, 0.0, CONTROL_PERIOD);
                    }
                    sim.hold();
                }
            }
            let in_gap = c.gap.is_some_and(|(a, b)| sim.t >= a && sim.t < b);
            let out = tick.tick((!in_gap).then_some(&state), 0.0, CONTROL_PERIOD);
            if let Some((a, _)) = c.gap {
                if in_gap && sim.t - a >= cfg.ipc.target_timeout_s && !std::mem::replace(&mut gap_held, true) {
                    sim.hold();
                }
            }
            if let Some(r) = tick.controller.take_start_refusal() {
                trace.start_refused.get_or_insert_with(|| r.to_string());
            }
            if out.faults != 0 {
                trace.fault_ticks += 1;
            }
            faults = out.faults;
            let now_refused = tick
                .controller
                .policy()
                .feedback()
                .map(|f| f.status())
                .is_some_and(|f| matches!(f.calibration, isochron_control::feedback::CalibrationState::Refused(_)));
            if now_refused && !refused {
                trace.calibrations_refused += 1;
            }
            refused = now_refused;
            if out.faults & ipc_types::fault::ROBOT_STOPPED != 0 {
                trace.stopped_ticks += 1;
            }
            if out.send {
                sim.offer_target(JointVec::from(out.q), JointVec::from(out.qd));
            }
            if out.desired_pos[0].is_finite() {
                desired = out.desired_pos;
            }
            phase = out.phase;
        }
        if step % sample_every == 0 {
            let (p, r, v) = sim.tool();
            trace.t.push(sim.t);
            trace.pos.push(p);
            trace.rot.push(r);
            trace.vel.push(v);
            trace.desired.push(desired);
            trace.phase.push(phase);
            trace.joint_speed.push(sim.qd.amax());
            trace.faults.push(faults);
        }
        sim.step();
    }
    trace.calibration = tick.controller.policy().feedback().map(|f| f.status().calibration.to_string());
    Ok(trace)
}

/// The joints (the IK branch nearest home) that put the tool at `p` in the home orientation.
pub fn joints_at(p: [f64; 3]) -> Result<JointVec> {
    let pose = ur5e_sim::demo::pose_at(glam::DVec3::new(p[0], p[1], p[2]));
    ur5e::ik_nearest(&pose, &JointVec::from(ur5e::HOME))
        .with_context(|| format!("the tool position {p:?} is out of reach"))
}
