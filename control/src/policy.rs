//! Motion policies behind one interface: given the measured observation, produce the desired
//! one for this tick. The phase-amplitude policy integrates the analytic latent flow and
//! couples the latent to the robot with lag-aware interactive feedback ([`crate::feedback`]).

use ipc_types::{PolicyKind, clock};

pub use crate::feedback::Gains;
use crate::feedback::{Calibration, CalibrationConfig, CalibrationState, Lag, LagSource, Refusal};
use isochron_model::dmp::{Dmp, DmpState};
use isochron_model::eval::{EvalError, PhaseAmplitudeModel};
use isochron_model::latent::phase;
use isochron_model::observe::Observation;

/// Per-tick parameters the operator can change at run time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickParams {
    /// Phase-speed factor (slow motion < 1).
    pub speed: f64,
    /// Scale of the motion about the cycle's centre.
    pub scale: f64,
    /// Interactive feedback on.
    pub feedback: bool,
}

impl Default for TickParams {
    fn default() -> Self {
        Self { speed: 1.0, scale: 1.0, feedback: true }
    }
}

/// What the feedback of a policy is doing, for status and telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedbackStatus {
    /// The full gain g (1/s) and the multiplier the schedule applied on the last tick.
    pub gain: f64,
    /// The schedule's multiplier of g on the last tick.
    pub schedule: f64,
    /// The lag τ (s) in use and where it came from.
    pub lag: f64,
    /// Where the lag came from.
    pub lag_source: crate::feedback::LagSource,
    /// The bias subtracted from the first phase's residual (rad).
    pub phase_bias: f64,
    /// The first phase's residual on the last tick (rad, after bias and φ_ff).
    pub phase_residual: f64,
    /// The lag calibration's state.
    pub calibration: CalibrationState,
}

/// A motion policy: reset from the first observation, then one step per tick.
pub trait Policy: Send {
    /// Starts from the observation `x`: z = h(x), no jump.
    fn reset(&mut self, x: &[f64]) -> Result<(), EvalError>;
    /// Restarts a motion that a stop the robot reported, or an operator's hold, interrupted,
    /// the robot at rest: a policy that can go on from where its motion left off does so while
    /// the robot is still there (`p`: the operator's settings before the stop), else it starts
    /// as [`Policy::reset`] does. True if it went on from where it left off.
    fn resume(&mut self, x: &[f64], _p: &TickParams) -> Result<bool, EvalError> {
        self.reset(x).map(|()| false)
    }
    /// Starts with the robot at rest and no motion to resume (the first start from a hold): a
    /// policy that can read where on its cycle a resting robot is starts there, else as
    /// [`Policy::reset`] does. True if it started from the reading.
    fn start_at_rest(&mut self, x: &[f64], _p: &TickParams) -> Result<bool, EvalError> {
        self.reset(x).map(|()| false)
    }
    /// Advances by `dt` seconds of robot time and writes the desired observation into `out`.
    fn tick(&mut self, x: &[f64], dt: f64, p: &TickParams, out: &mut [f64]) -> Result<(), EvalError>;
    /// The first phase, unwrapped (rad), for telemetry.
    fn phase(&self) -> f64;
    /// The first phase's period along the cycle (rad): wrapped to it, the phase is the point
    /// of the cycle. None for a policy without a phase.
    fn phase_period(&self) -> Option<f64> {
        None
    }
    /// The latent after the last tick's flow and before its feedback, and after both (phases
    /// unwrapped), for introspection; empty for a policy without one.
    fn latents(&self) -> (&[f64], &[f64]) {
        (&[], &[])
    }
    /// How many of the latent's first entries are phases.
    fn phases(&self) -> usize {
        0
    }
    /// Which policy this is (telemetry, and what the operator's commands may ask of it).
    fn kind(&self) -> PolicyKind;
    /// How long the last tick's encode and decode took (ns); policies without graphs: zeros.
    fn graph_ns(&self) -> (u64, u64) {
        (0, 0)
    }
    /// Its interactive feedback (None: a policy without one, as the DMP).
    fn feedback(&self) -> Option<&dyn Feedback> {
        None
    }
    /// Its interactive feedback, for the operator's changes.
    fn feedback_mut(&mut self) -> Option<&mut dyn Feedback> {
        None
    }
}

/// The interactive feedback of a policy that couples its latent to the robot: its gains, its
/// lag and the lag's calibration.
pub trait Feedback {
    /// New feedback gains, shape and schedule.
    fn set_gains(&mut self, gains: Gains) -> Result<(), &'static str>;
    /// A new full gain g (1/s) that keeps the configured shape, φ_ff and schedule.
    fn set_gain(&mut self, g: f64) -> Result<(), &'static str>;
    /// A lag set by hand (SIGHUP with `lag_s`).
    fn set_lag(&mut self, lag: Lag) -> Result<(), &'static str>;
    /// Starts measuring the lag (feedback held off meanwhile).
    fn calibrate(&mut self) -> Result<(), &'static str>;
    /// A fault or a control cut: a running calibration ends without a result.
    fn interrupt_calibration(&mut self);
    /// What the feedback is doing.
    fn status(&self) -> FeedbackStatus;
}

/// A calibration of `model`'s flow; the demonstrated motion's RMS size comes from the card's
/// normalisation of the position observables.
fn calibration(model: &PhaseAmplitudeModel, obs: &Observation, cfg: CalibrationConfig) -> Calibration {
    let card = model.card();
    let demo_motion_m = obs
        .position_index
        .iter()
        .flatten()
        .map(|&i| card.normalisation.std.get(i).copied().unwrap_or(0.0).powi(2))
        .sum::<f64>()
        .sqrt();
    Calibration::new(cfg, model.flow().omega(), model.flow().lambda(), model.cycle(), demo_motion_m)
}

/// The first wait before a refused start-up calibration is tried again (s).
const FIRST_RETRY_S: f64 = 2.0;

/// The rest reading counts fully below this fraction of the cycle's mean tool speed…
const AT_REST_BELOW: f64 = 0.1;
/// …and not at all above this one (linear between).
const MOVING_ABOVE: f64 = 0.3;

/// The share of the feedback's standing lead over a resting robot, ω/g, that the rest reading
/// cancels. All of it rests the desired motion on the robot, which then barely restarts (2 of
/// twenty cut points in `isochron-experiments tempo` resumed at 0.05× and 0.59×); none of it rests
/// the desired motion 0.3 rad ahead, which lunges on the restart (1.19×). Half: every point
/// resumes at 0.90–0.91× (docs/RESULTS.md, "Feedback that keeps the tempo").
const REST_LEAD_CANCELLED: f64 = 0.5;

/// How near the tool must rest to the cycle's point where its motion stopped for
/// [`Policy::resume`] to go on from there (m). After a stop the shipped model's tool rests
/// 14–20 mm from its cycle (the servo's tracking error); a tool moved farther is read afresh.
pub const RESUME_WITHIN_M: f64 = 0.03;

/// The phase of a tool at rest, read from its position ([`PhaseAmplitudePolicy::with_rest_reading`]):
/// the model's cycle ζ(φ, 0) at [`isochron_model::eval::ROUND_TRIP_PHASES`] phases, decoded once when
/// the policy is built. A state at rest carries only its position, which the encoder was never
/// trained to read alone: where a figure-eight's branches cross, the shipped encoders read a
/// robot stopped there on the other branch, 1.4–3.1 rad off, and the feedback pulled the
/// latent there (docs/RESULTS.md, "Feedback that keeps the tempo").
struct RestReading {
    /// Each cycle point's latent phase and tool position (model units).
    phase: Vec<f64>,
    position: Vec<[f64; 3]>,
    /// The cycle's mean tool speed (model units).
    mean_speed: f64,
}

impl RestReading {
    /// The cycle of a one-phase model that observes the tool's velocity; None for others.
    fn of(model: &PhaseAmplitudeModel, obs: &Observation) -> Result<Option<Self>, EvalError> {
        let card = model.card();
        if card.phases != 1 || obs.velocity_index.iter().any(Option::is_none) {
            return Ok(None);
        }
        let (m, n) = (card.latent_dim, card.n_obs());
        let z = isochron_model::eval::round_trip_latents(&model.cycle(), m);
        let x: Vec<f64> = model.decode_batch(&z)?.into_iter().map(f64::from).collect();
        let phase = z.chunks_exact(m).map(|r| f64::from(r[0])).collect();
        let position = x.chunks_exact(n).map(|r| obs.positions(r)).collect::<Vec<_>>();
        let mean_speed = x.chunks_exact(n).map(|r| obs.tool_speed(r)).sum::<f64>() / position.len().max(1) as f64;
        Ok((mean_speed.is_finite() && mean_speed > 0.0).then_some(Self { phase, position, mean_speed }))
    }

    /// How much the position's reading counts for a tool at `speed` (model units): 1 at rest,
    /// 0 when moving.
    fn weight(&self, speed: f64) -> f64 {
        let (lo, hi) = (AT_REST_BELOW * self.mean_speed, MOVING_ABOVE * self.mean_speed);
        ((hi - speed) / (hi - lo)).clamp(0.0, 1.0)
    }

    /// The phase of the cycle point nearest `pos` (model units), over the whole cycle.
    fn nearest(&self, pos: [f64; 3]) -> Option<f64> {
        let d = |p: &[f64; 3]| (0..3).map(|a| (p[a] - pos[a]).powi(2)).sum::<f64>();
        self.phase.iter().zip(&self.position).min_by(|a, b| d(a.1).total_cmp(&d(b.1))).map(|(phase, _)| *phase)
    }

    /// The residual from latent phase `near` to the cycle point nearest `pos` among those
    /// within a quarter period of it: local, so a crossing's other branch is never chosen.
    fn residual(&self, cycle: &isochron_model::latent::phase::Cycle, near: f64, pos: [f64; 3]) -> f64 {
        let quarter = 0.25 * cycle.period();
        let mut best = (f64::INFINITY, 0.0);
        for (phase, p) in self.phase.iter().zip(&self.position) {
            let r = cycle.residual(near, *phase);
            if r.abs() <= quarter {
                let d = (0..3).map(|a| (p[a] - pos[a]).powi(2)).sum::<f64>();
                if d < best.0 {
                    best = (d, r);
                }
            }
        }
        best.1
    }
}

/// The phase-amplitude policy. Per tick:
/// z ← flow(z, Δt·speed); with feedback, e = h(x̃) ⊖ flow(z, −τ·speed) − bias (+ φ_ff on the
/// phases); z ← z + k(ρ) ⊙ e, the amplitudes' correction flowed forward by τ; x_des = ζ(z).
/// ρ is the largest low-passed phase residual, k(ρ) the scheduled per-tick gain
/// ([`Gains::effective`]). A tool at rest may have its phase read by its position instead
/// ([`PhaseAmplitudePolicy::with_rest_reading`]).
pub struct PhaseAmplitudePolicy {
    model: PhaseAmplitudeModel,
    obs: Observation,
    gains: Gains,
    lag: Lag,
    calibration: Calibration,
    /// Start a calibration on the first reset.
    calibrate_on_reset: bool,
    /// While no lag is known, a refused start-up calibration is tried again after this many
    /// seconds of ticks (doubling each time, at most a minute); None: no retry.
    retry_after: Option<f64>,
    retry_in: f64,
    /// A calibration with no lag known found the model's encoder and decoder disagreeing about
    /// the phase ([`Refusal::EncoderDisagrees`]): the feedback stays off until a lag is set by
    /// hand or a calibration succeeds.
    unfit: bool,
    /// The model's own cycle decoded and encoded back, rad RMS
    /// ([`PhaseAmplitudeModel::cycle_round_trip_rad`]; NaN if the graphs failed; None for a
    /// torus). Beyond the calibration's `max_swing_rad` the model is unfit for feedback for good.
    round_trip_rad: Option<f64>,
    model_unfit: bool,
    /// The latent, phases unwrapped.
    z: Vec<f64>,
    /// The latent after this tick's flow, before the feedback.
    z_flowed: Vec<f64>,
    z_lag: Vec<f64>,
    residual: Vec<f64>,
    /// The phase residuals low-passed for the schedule (see [`Gains::filter_s`]).
    residual_lp: Vec<f64>,
    /// The phase residuals' white-noise variance (see [`Gains::noise_rad`]): minus the
    /// low-passed product of successive tick-to-tick changes, which is −σ² for white noise,
    /// ≥ 0 for a smooth ramp and ≈ 0 for a single step (a stall's onset). `residual_prev` and
    /// `step_prev`: last tick's residual and change (NaN after a reset).
    residual_var: Vec<f64>,
    residual_prev: Vec<f64>,
    step_prev: Vec<f64>,
    /// The feedback acted on the last tick.
    fed_back: bool,
    schedule: f64,
    scratch_x: Vec<f64>,
    scratch_z: Vec<f64>,
    /// The model's cycle at this tick's phases, ζ(φ, 0), while a calibration waits for it.
    scratch_cycle: Vec<f64>,
    /// h(x) of this tick.
    h: Vec<f64>,
    /// The last tick's encode and decode times, ns.
    graph_ns: (u64, u64),
    /// Read a tool at rest by its position (None: always the encoder).
    rest: Option<RestReading>,
}

impl PhaseAmplitudePolicy {
    /// Plain feedback (no lag compensation, no calibration) with `gains`.
    pub fn new(model: PhaseAmplitudeModel, obs: Observation, gains: Gains) -> Self {
        let card = model.card();
        let (m, n, p) = (card.latent_dim, card.n_obs(), card.phases);
        let cal_cfg = CalibrationConfig { at_startup: false, ..Default::default() };
        let calibration = calibration(&model, &obs, cal_cfg);
        let round_trip_rad = model.cycle_round_trip_rad().unwrap_or(Some(f64::NAN));
        let mut policy = Self {
            lag: Lag::none(m),
            calibration,
            calibrate_on_reset: false,
            retry_after: None,
            retry_in: 0.0,
            unfit: false,
            round_trip_rad,
            model_unfit: false,
            z: vec![0.0; m],
            z_flowed: vec![0.0; m],
            z_lag: vec![0.0; m],
            residual: vec![0.0; m],
            residual_lp: vec![0.0; m],
            residual_var: vec![0.0; p],
            residual_prev: vec![f64::NAN; p],
            step_prev: vec![f64::NAN; p],
            fed_back: false,
            schedule: 1.0,
            scratch_x: vec![0.0; n],
            scratch_z: vec![0.0; m],
            scratch_cycle: vec![0.0; n],
            h: vec![0.0; m],
            graph_ns: (0, 0),
            rest: None,
            model,
            obs,
            gains,
        };
        policy.check_round_trip(cal_cfg.max_swing_rad);
        policy
    }

    /// Refuses the feedback for good if the model's own cycle, decoded and encoded back,
    /// strays more than `max_rad`: no calibration, lag or command turns it on. A model that
    /// passes needs no swing check in its calibrations.
    fn check_round_trip(&mut self, max_rad: f64) {
        let Some(swing_rad) = self.round_trip_rad else { return };
        self.model_unfit = !(swing_rad <= max_rad);
        // The round trip settles what the calibration's noisy swing estimate would guess at.
        self.calibration.check_swing = false;
        if self.model_unfit {
            self.calibrate_on_reset = false;
            self.retry_after = None;
            self.calibration.state = CalibrationState::Refused(Refusal::CycleRoundTrip { swing_rad, max_rad });
        }
    }

    /// While the measured tool is all but at rest (below 10–30 % of the cycle's mean speed,
    /// blended), the feedback reads its phase from its position, the nearest point of the
    /// model's cycle within a quarter period of the latent's lagged phase, instead of the
    /// encoder's ([`RestReading`]). One-phase models that observe the tool's velocity only;
    /// the amplitudes stay the encoder's.
    pub fn with_rest_reading(mut self) -> Self {
        // Graphs that fail to decode the cycle have already made the model unfit for feedback
        // (its round trip is NaN): nothing to read then.
        self.rest = RestReading::of(&self.model, &self.obs).ok().flatten();
        self
    }

    /// Compensates the lag `lag` (by hand or from an earlier calibration); refused when it does
    /// not fit the model.
    pub fn with_lag(mut self, lag: Lag) -> Result<Self, &'static str> {
        self.set_lag(lag)?;
        Ok(self)
    }

    /// Calibrates as `cfg` says; with `cfg.at_startup`, on the first reset.
    pub fn with_calibration(mut self, cfg: CalibrationConfig) -> Self {
        self.calibration = calibration(&self.model, &self.obs, cfg);
        self.calibrate_on_reset = cfg.at_startup;
        self.retry_after = cfg.at_startup.then_some(FIRST_RETRY_S);
        self.retry_in = FIRST_RETRY_S;
        self.check_round_trip(cfg.max_swing_rad);
        self
    }

    /// The latent z, phases unwrapped.
    pub fn latent(&self) -> &[f64] {
        &self.z
    }

    /// The model it runs.
    pub fn model(&self) -> &PhaseAmplitudeModel {
        &self.model
    }

    /// The feedback gains in use.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// The lag in use.
    pub fn lag(&self) -> &Lag {
        &self.lag
    }

    /// A start-up calibration that was refused is tried again while no lag is known: without
    /// one the feedback would slow the robot. The wait doubles after each refusal.
    fn retry_startup_calibration(&mut self, dt: f64) {
        let Some(after) = self.retry_after else { return };
        if self.lag.source != LagSource::None {
            self.retry_after = None;
            return;
        }
        if !matches!(self.calibration.state, CalibrationState::Refused(_)) {
            return;
        }
        self.retry_in -= dt;
        if self.retry_in <= 0.0 {
            let next = (2.0 * after).min(60.0);
            self.retry_after = Some(next);
            self.retry_in = next;
            self.calibration.start();
        }
    }

    /// The cycle's tool position (robot units) at the phases in `scratch_z` (wrapped), its
    /// amplitudes set to zero.
    fn cycle_position(&mut self, p: &TickParams) -> Result<[f64; 3], EvalError> {
        self.scratch_z[self.model.card().phases..].fill(0.0);
        self.model.decode_into(&self.scratch_z, &mut self.scratch_cycle)?;
        self.obs.to_robot(&mut self.scratch_cycle, p.speed, p.scale);
        Ok(self.obs.positions(&self.scratch_cycle))
    }

    fn clear_residual_filters(&mut self) {
        self.residual_lp.fill(0.0);
        self.residual_var.fill(0.0);
        self.residual_prev.fill(f64::NAN);
        self.step_prev.fill(f64::NAN);
    }
}

impl Policy for PhaseAmplitudePolicy {
    fn reset(&mut self, x: &[f64]) -> Result<(), EvalError> {
        self.scratch_x.copy_from_slice(x);
        self.obs.to_model(&mut self.scratch_x, 1.0, 1.0);
        // The latent before, so that a resync mid-run keeps each phase on its unwrapped branch
        // (telemetry and phase-advance scores read the unwrapped phase).
        self.scratch_z.copy_from_slice(&self.z);
        self.model.encode_into(&self.scratch_x, &mut self.z)?;
        let cycle = self.model.cycle();
        for i in 0..self.model.card().phases {
            if self.scratch_z[i].is_finite() {
                self.z[i] = self.scratch_z[i] + cycle.residual(self.scratch_z[i], self.z[i]);
            }
        }
        self.z_flowed.copy_from_slice(&self.z);
        self.clear_residual_filters();
        // A resync ends a window that was measuring the motion before it.
        self.calibration.interrupt();
        if self.calibrate_on_reset {
            self.calibrate_on_reset = false;
            self.calibration.start_from_rest();
        }
        Ok(())
    }

    /// Goes on from the cycle's point where the tool rests, found near the latent's phase (within
    /// a quarter period: [`RestReading`]; without one, τ behind the latent's, where a robot that
    /// holds at once stops), with no amplitude, if that point is within [`RESUME_WITHIN_M`] of
    /// the tool. Not z = h(x): the encoder reads a tool at rest a quarter turn off and more where
    /// the figure-eight's branches pass near each other, and the restart then cuts across to
    /// the phase it read (35 mm off the path at the worst stopping points, against 20).
    fn resume(&mut self, x: &[f64], p: &TickParams) -> Result<bool, EvalError> {
        let phases = self.model.card().phases;
        if !self.z.iter().all(|v| v.is_finite()) {
            return self.reset(x).map(|()| false);
        }
        self.scratch_x.copy_from_slice(x);
        self.obs.to_model(&mut self.scratch_x, p.speed, p.scale);
        let tool = self.obs.positions(&self.scratch_x);
        let cycle = self.model.cycle();
        let omega = self.model.flow().omega();
        for i in 0..self.z.len() {
            self.z_lag[i] = match (i < phases, &self.rest) {
                (true, Some(rest)) => self.z[i] + rest.residual(&cycle, self.z[i], tool),
                (true, None) => self.z[i] - omega[i] * self.lag.tau * p.speed,
                (false, _) => 0.0,
            };
            self.scratch_z[i] = phase::wrap_period(self.z_lag[i], cycle.period());
        }
        let (at, tool) = (self.cycle_position(p)?, self.obs.positions(x));
        let off_m = (0..3).map(|a| (at[a] - tool[a]).powi(2)).sum::<f64>().sqrt();
        if !(off_m <= RESUME_WITHIN_M) {
            return self.reset(x).map(|()| false);
        }
        self.z.copy_from_slice(&self.z_lag);
        self.z_flowed.copy_from_slice(&self.z);
        self.clear_residual_filters();
        self.calibration.interrupt();
        Ok(true)
    }

    /// z = h(x), then, where the cycle passes within [`RESUME_WITHIN_M`] of the resting tool, the
    /// nearest of its points, amplitudes zero: the encoder reads a tool resting off its
    /// demonstrations poorly (the simulated robot at its start pose decoded 87 mm away, where
    /// the cycle passes 20 mm from it), and the start then ran to that point first.
    fn start_at_rest(&mut self, x: &[f64], p: &TickParams) -> Result<bool, EvalError> {
        self.reset(x)?;
        let Some(rest) = &self.rest else { return Ok(false) };
        self.scratch_x.copy_from_slice(x);
        self.obs.to_model(&mut self.scratch_x, p.speed, p.scale);
        let Some(nearest) = rest.nearest(self.obs.positions(&self.scratch_x)) else { return Ok(false) };
        let cycle = self.model.cycle();
        let phases = self.model.card().phases;
        self.scratch_z.fill(0.0);
        self.scratch_z[0] = phase::wrap_period(nearest, cycle.period());
        let (at, tool) = (self.cycle_position(p)?, self.obs.positions(x));
        if !((0..3).map(|a| (at[a] - tool[a]).powi(2)).sum::<f64>().sqrt() <= RESUME_WITHIN_M) {
            return Ok(false);
        }
        // On the branch of h(x)'s unwrapped phase, so that telemetry's phase does not jump.
        self.z[0] += cycle.residual(self.z[0], nearest);
        self.z[phases..].fill(0.0);
        self.z_flowed.copy_from_slice(&self.z);
        Ok(true)
    }

    fn tick(&mut self, x: &[f64], dt: f64, p: &TickParams, out: &mut [f64]) -> Result<(), EvalError> {
        self.retry_startup_calibration(dt);
        let card = self.model.card();
        let (phases, cycle) = (card.phases, card.cycle());
        self.model.flow().advance(&mut self.z, dt * p.speed);
        self.z_flowed.copy_from_slice(&self.z);
        let calibrating = self.calibration.is_running();
        let encoded = p.feedback || calibrating;
        self.graph_ns = (0, 0);
        if encoded {
            self.scratch_x.copy_from_slice(x);
            self.obs.to_model(&mut self.scratch_x, p.speed, p.scale);
            let t = clock::now_ns();
            self.model.encode_into(&self.scratch_x, &mut self.h)?;
            self.graph_ns.0 = clock::now_ns() - t;
        }
        self.schedule = 0.0;
        let feeding_back = encoded && !calibrating && p.feedback && !self.unfit && !self.model_unfit;
        if feeding_back && !self.fed_back {
            // The residual's filters start afresh whenever the feedback (re)starts.
            self.clear_residual_filters();
        }
        self.fed_back = feeding_back;
        if feeding_back {
            let h = &self.h;
            // Compare with where the latent was τ ago: that is what the lagging robot shows.
            let back = self.lag.tau * p.speed;
            self.z_lag.copy_from_slice(&self.z);
            self.model.flow().advance(&mut self.z_lag, -back);
            let mut rho: f64 = 0.0;
            let mut var: f64 = 0.0;
            let lp = if self.gains.filter_s > 0.0 { 1.0 - (-dt / self.gains.filter_s).exp() } else { 1.0 };
            // At rest, the phase the position shows near the lagged latent's.
            let omega = self.model.flow().omega();
            let rest = self.rest.as_ref().map(|r| (r, r.weight(self.obs.tool_speed(&self.scratch_x))));
            for i in 0..self.z.len() {
                self.residual[i] = if i < phases {
                    let encoded = cycle.residual(self.z_lag[i], h[i]) - self.lag.bias_at(i, cycle.angle(self.z_lag[i]));
                    let read = match rest {
                        Some((r, w)) if w > 0.0 => {
                            // From the latent now, not τ ago: a robot at rest has no lag to
                            // make up, and a desired motion τ ahead of it lunges on restart.
                            // Less part of the standing lead ω/g that a proportional feedback
                            // keeps against the flow ([`REST_LEAD_CANCELLED`]).
                            let full = self.gains.g * self.gains.shape[i];
                            let lead = if full > 0.0 { REST_LEAD_CANCELLED * omega[i] * p.speed / full } else { 0.0 };
                            let at = r.residual(&cycle, self.z_lag[i], self.obs.positions(&self.scratch_x))
                                + cycle.residual(self.z[i], self.z_lag[i])
                                - lead;
                            (1.0 - w) * encoded + w * at
                        }
                        _ => encoded,
                    };
                    read + self.gains.phi_ff[i]
                } else {
                    h[i] - self.z_lag[i] - self.lag.bias[i]
                };
                self.residual_lp[i] += lp * (self.residual[i] - self.residual_lp[i]);
                if i < phases {
                    let step = phase::shortest(self.residual_prev[i], self.residual[i]);
                    let product = -step * self.step_prev[i];
                    if product.is_finite() {
                        self.residual_var[i] += lp * (product - self.residual_var[i]);
                    }
                    self.residual_prev[i] = self.residual[i];
                    self.step_prev[i] = step;
                    rho = rho.max(self.residual_lp[i].abs());
                    var = var.max(self.residual_var[i].max(0.0));
                }
            }
            let weight = self.gains.noise_weight(var);
            self.schedule = self.gains.schedule(rho) * weight;
            let lambda = self.model.flow().lambda();
            for i in 0..self.z.len() {
                let k = 1.0 - (-self.gains.effective(i, rho) * weight * dt).exp();
                // A correction of the past latent, carried to now by the flow.
                let carry = if i < phases { 1.0 } else { (-lambda[i - phases] * back).exp() };
                self.z[i] += k * self.residual_lp[i] * carry;
            }
        }
        // The graphs run in f32: feed them wrapped phases so precision does not decay. The
        // decoder's features repeat every 2π/s′ (its learned scale), so wrapping with that period
        // changes nothing it computes, whatever s′ is.
        let period = cycle.period();
        for i in 0..self.z.len() {
            self.scratch_z[i] = if i < phases { phase::wrap_period(self.z[i], period) } else { self.z[i] };
        }
        let t = clock::now_ns();
        self.model.decode_into(&self.scratch_z, out)?;
        self.graph_ns.1 = clock::now_ns() - t;
        self.obs.to_robot(out, p.speed, p.scale);
        if calibrating {
            let (measured, desired) = (self.obs.positions(x), self.obs.positions(out));
            // While the window waits for the cycle: how far the desired tool is from the
            // cycle's point at the same phases (amplitudes zero), one more decode per tick.
            let mut off_cycle_m = 0.0;
            if self.calibration.is_settling() {
                let cycle = self.cycle_position(p)?;
                off_cycle_m = (0..3).map(|a| (desired[a] - cycle[a]).powi(2)).sum::<f64>().sqrt();
            }
            if let Some(lag) =
                self.calibration.observe(dt, p.speed, p.scale, measured, desired, &self.z, &self.h, off_cycle_m)
            {
                self.lag = lag;
                self.unfit = false;
            } else if matches!(self.calibration.state, CalibrationState::Refused(Refusal::EncoderDisagrees { .. }))
                && self.lag.source == LagSource::None
            {
                // With no lag known the feedback would run plain on a model whose encoder
                // disagrees with its decoder: off until a calibration succeeds (retried as after
                // any refusal; strong noise that is not white can look the same). With a good
                // lag from before, the refusal keeps it, as every refusal does.
                self.unfit = true;
            }
        }
        Ok(())
    }

    fn phase(&self) -> f64 {
        self.z[0]
    }

    fn phase_period(&self) -> Option<f64> {
        Some(self.model.cycle().period())
    }

    fn latents(&self) -> (&[f64], &[f64]) {
        (&self.z_flowed, &self.z)
    }

    fn phases(&self) -> usize {
        self.model.card().phases
    }

    fn kind(&self) -> PolicyKind {
        PolicyKind::PhaseAmplitude
    }

    fn graph_ns(&self) -> (u64, u64) {
        self.graph_ns
    }

    fn feedback(&self) -> Option<&dyn Feedback> {
        Some(self)
    }

    fn feedback_mut(&mut self) -> Option<&mut dyn Feedback> {
        Some(self)
    }
}

impl Feedback for PhaseAmplitudePolicy {
    fn set_gains(&mut self, gains: Gains) -> Result<(), &'static str> {
        if gains.shape.len() != self.z.len() || gains.phi_ff.len() != self.model.card().phases {
            return Err("the new gains do not fit this model's latent (shape or φ_ff of another size)");
        }
        if !crate::feedback::gain_in_range(gains.g) {
            return Err("the new gain is outside [0, 100] 1/s");
        }
        self.gains = gains;
        Ok(())
    }

    fn set_gain(&mut self, g: f64) -> Result<(), &'static str> {
        if !crate::feedback::gain_in_range(g) {
            return Err("a gain is within [0, 100] 1/s");
        }
        self.gains.g = g;
        Ok(())
    }

    fn set_lag(&mut self, lag: Lag) -> Result<(), &'static str> {
        if lag.bias.len() != self.z.len()
            || !(lag.tau.is_finite() && (0.0..=crate::feedback::MAX_LAG_S).contains(&lag.tau))
        {
            return Err("the new lag does not fit this model's latent or is outside [0, 1] s");
        }
        self.lag = lag;
        self.unfit = false;
        Ok(())
    }

    fn calibrate(&mut self) -> Result<(), &'static str> {
        if self.model_unfit {
            return Err(
                "this model's encoder and decoder disagree along its cycle (see the calibration's refusal): it runs without feedback",
            );
        }
        if self.calibration.is_running() {
            return Err("a calibration is already running");
        }
        self.calibration.start();
        Ok(())
    }

    fn interrupt_calibration(&mut self) {
        self.calibration.interrupt();
        // A retry waits for its full wait after the last cut or fault: one started at a cut's
        // end would hold the feedback off through the robot's restart.
        if let Some(after) = self.retry_after {
            self.retry_in = after;
        }
    }

    fn status(&self) -> FeedbackStatus {
        FeedbackStatus {
            gain: self.gains.g,
            schedule: self.schedule,
            lag: self.lag.tau,
            lag_source: self.lag.source,
            phase_bias: self.lag.bias[0],
            phase_residual: self.residual[0],
            calibration: self.calibration.state,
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
    /// The phase, as the DMP's one-entry latent (no feedback: before = after).
    latent: [f64; 1],
}

impl DmpPolicy {
    /// The DMP baseline on the observation layout `obs`.
    pub fn new(dmp: Dmp, obs: Observation) -> Result<Self, EvalError> {
        if dmp.n_obs() != obs.len() {
            return Err(EvalError::Shape { what: "dmp", expected: obs.len(), got: dmp.n_obs() });
        }
        let n = dmp.n_obs();
        let state = dmp.state(0.0, dmp.goal.clone(), vec![0.0; n]);
        Ok(Self { dmp, obs, state, r: vec![1.0; n], start_phase: None, latent: [0.0] })
    }

    /// Starts at this phase instead of the nearest demonstrated sample: a run that begins
    /// where the demonstration began replays it from φ = 0, as a DMP is meant to.
    pub fn starting_at_phase(mut self, phi: f64) -> Self {
        self.start_phase = Some(phi);
        self
    }

    /// The DMP it runs.
    pub fn dmp(&self) -> &Dmp {
        &self.dmp
    }

    fn check_shape(&self, x: &[f64]) -> Result<(), EvalError> {
        if x.len() != self.dmp.n_obs() {
            return Err(EvalError::Shape { what: "dmp", expected: self.dmp.n_obs(), got: x.len() });
        }
        Ok(())
    }
}

impl Policy for DmpPolicy {
    fn reset(&mut self, x: &[f64]) -> Result<(), EvalError> {
        self.check_shape(x)?;
        self.state = self.dmp.start(x);
        if let Some(phi) = self.start_phase.take() {
            self.state.phi = phi;
        }
        Ok(())
    }

    /// Goes on from the robot at rest (y = x) at the demonstrated phase nearest the resting
    /// tool within a quarter period of the phase where the motion stopped (the robot rests
    /// behind the DMP's last target, by the servo's lag), if that point of the demonstration
    /// (reshaped by the operator's scale) is within [`RESUME_WITHIN_M`] of the tool; else starts
    /// as [`Policy::reset`] does, at the demonstrated sample nearest the tool, which where the
    /// figure-eight's branches pass near each other may be the other branch's.
    fn resume(&mut self, x: &[f64], p: &TickParams) -> Result<bool, EvalError> {
        self.check_shape(x)?;
        let (phi, tool, goal) = (self.state.phi, self.obs.positions(x), self.obs.positions(&self.dmp.goal));
        let nearest = self
            .dmp
            .orbit
            .iter()
            .zip(&self.dmp.orbit_phase)
            .map(|(o, &at)| (phase::wrap(at - phi), self.obs.positions(o)))
            .filter(|(d, _)| d.abs() <= std::f64::consts::FRAC_PI_2)
            .map(|(d, o)| (d, (0..3).map(|a| (goal[a] + p.scale * (o[a] - goal[a]) - tool[a]).powi(2)).sum::<f64>()))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match nearest {
            Some((d, off2)) if phi.is_finite() && off2.sqrt() <= RESUME_WITHIN_M => {
                self.reset(x)?;
                self.state.phi = phi + d;
                Ok(true)
            }
            _ => self.reset(x).map(|()| false),
        }
    }

    fn tick(&mut self, _x: &[f64], dt: f64, p: &TickParams, out: &mut [f64]) -> Result<(), EvalError> {
        for (j, r) in self.r.iter_mut().enumerate() {
            *r = if self.obs.velocity_of[j].is_some() { p.scale * p.speed } else { p.scale };
        }
        self.dmp.step(&mut self.state, dt, p.speed, &self.r);
        out.copy_from_slice(&self.state.y);
        self.latent[0] = self.state.phi;
        Ok(())
    }

    fn phase(&self) -> f64 {
        self.state.phi
    }

    fn phase_period(&self) -> Option<f64> {
        Some(std::f64::consts::TAU)
    }

    fn latents(&self) -> (&[f64], &[f64]) {
        (&self.latent, &self.latent)
    }

    fn phases(&self) -> usize {
        1
    }

    fn kind(&self) -> PolicyKind {
        PolicyKind::Dmp
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use super::*;

    #[test]
    fn dmp_policy_keeps_velocities_the_derivatives_of_positions_in_slow_motion() {
        let (omega, dt) = (2.0, 0.01);
        let names: Vec<String> = ["x", "vx"].iter().map(|s| s.to_string()).collect();
        let demo: Vec<f64> =
            (0..700).flat_map(|k| [0.3 * (omega * dt * k as f64).sin(), 0.6 * (omega * dt * k as f64).cos()]).collect();
        let dmp = Dmp::fit(&names, &demo, dt, omega, 0.0, Default::default()).unwrap();
        let obs = Observation::new(&names, &[0.0, 0.0], None).unwrap();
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

    /// A figure-eight (x = sin θ, y = sin 2θ / 2, 0.1 m): after a stop the DMP goes on from
    /// the phase where the robot, 0.2 s behind its targets, came to rest, and restarts from the
    /// nearest demonstrated sample, as a first start does, when the tool was moved away.
    #[test]
    fn dmp_policy_resumes_where_its_motion_stopped_while_the_robot_is_there() {
        let (omega, dt) = (2.0 * std::f64::consts::PI / 5.0, 0.02);
        let names: Vec<String> = ["x", "y", "z"].iter().map(|s| s.to_string()).collect();
        let eight = |th: f64| [0.1 * th.sin(), 0.05 * (2.0 * th).sin(), 0.0];
        let demo: Vec<f64> = (0..500).flat_map(|k| eight(omega * dt * k as f64)).collect();
        let dmp = Dmp::fit(&names, &demo, dt, omega, 0.0, Default::default()).unwrap();
        let obs = Observation::new(&names, &[0.0; 3], None).unwrap();
        let mut p = DmpPolicy::new(dmp, obs).unwrap().starting_at_phase(0.0);
        p.reset(&eight(0.0)).unwrap();
        let params = TickParams::default();
        let mut out = [0.0; 3];
        let mut sent = VecDeque::new();
        // Two and a half periods: the motion stops just past the crossing, at θ = π + 0.1.
        while p.phase() < 5.0 * std::f64::consts::PI + 0.1 {
            p.tick(&out.clone(), dt, &params, &mut out).unwrap();
            sent.push_back(out);
            if sent.len() > 10 {
                sent.pop_front();
            }
        }
        let stopped = p.phase();
        let at_rest = sent[0];
        assert!(p.resume(&at_rest, &params).unwrap(), "the tool rests on the DMP's path");
        let behind = stopped - omega * 0.18;
        assert!((p.phase() - behind).abs() < 0.05, "resumed at {} for a tool resting at {behind}", p.phase());
        assert_eq!(p.state.y, at_rest.to_vec(), "from the robot at rest");
        // Moved 5 cm: read afresh, at the demonstrated sample nearest the tool.
        let moved = [at_rest[0] + 0.05, at_rest[1], at_rest[2]];
        assert!(!p.resume(&moved, &params).unwrap());
        assert!((phase::wrap(p.phase()) - phase::wrap(behind)).abs() > 0.05, "a fresh start: {}", p.phase());
        assert!(p.resume(&[0.0; 2], &params).is_err(), "a wrong shape is an error, not a panic");
    }
}

#[cfg(test)]
mod feedback_tests {
    use std::collections::VecDeque;
    use std::path::Path;

    use super::*;

    fn shipped() -> (PhaseAmplitudeModel, Observation) {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/lemniscate");
        let model = PhaseAmplitudeModel::load(&dir).expect("the shipped lemniscate model loads");
        let obs = Observation::for_card(model.card(), isochron_model::observe::DEFAULT_ROD_AXIS).unwrap();
        (model, obs)
    }

    /// Runs `p` for `seconds` against a "robot" that shows, each tick, the policy's own
    /// desired observation of `delay` ≥ 1 ticks before (a pure servo lag). Returns the phase
    /// speed (rad/s) over the last `measure` seconds.
    fn phase_speed(p: &mut PhaseAmplitudePolicy, delay: usize, seconds: f64, measure: f64) -> f64 {
        let dt = 0.02;
        let n = p.model().card().n_obs();
        let start = p.model().decode(&vec![0.0; p.model().card().latent_dim]).unwrap();
        p.reset(&start).unwrap();
        let mut past: VecDeque<Vec<f64>> = std::iter::repeat_n(start.clone(), delay).collect();
        let mut out = vec![0.0; n];
        let ticks = (seconds / dt) as usize;
        let from = ticks - (measure / dt) as usize;
        let mut phase_from = 0.0;
        for k in 0..ticks {
            let x = past.pop_front().unwrap();
            p.tick(&x, dt, &TickParams::default(), &mut out).unwrap();
            past.push_back(out.clone());
            if k == from {
                phase_from = p.phase();
            }
        }
        (p.phase() - phase_from) / (measure - dt)
    }

    /// A robot stopped at rest where the figure-eight's branches cross, 6 s with the shipped
    /// gains and a 0.2 s lag: with the rest reading the latent waits where it stopped; the
    /// encoder alone reads the stopped tool on the other branch and pulls the phase away.
    #[test]
    fn a_robot_stopped_at_the_crossing_holds_the_phase_where_it_stopped() {
        let hold = |rest: bool| {
            let (model, obs) = shipped();
            let (m, n) = (model.card().latent_dim, model.card().n_obs());
            let mut z = vec![0.0; m];
            // Where the shipped model's cycle crosses itself (`examples/rest_reading` in
            // isochron-train reads the tool at rest there 3.1 rad off).
            z[0] = 3.0;
            let moving = model.decode(&z).unwrap();
            let gains = Gains::uniform(5.0, m, 1).scheduled(0.015, 0.15, 1.0).noise_weighted(0.02);
            let mut p = PhaseAmplitudePolicy::new(model, obs, gains).with_lag(Lag::by_hand(0.2, m)).unwrap();
            if rest {
                p = p.with_rest_reading();
            }
            p.reset(&moving).unwrap();
            let start = p.phase();
            let mut stopped = moving.clone();
            stopped[3..].fill(0.0);
            let mut out = vec![0.0; n];
            for _ in 0..300 {
                p.tick(&stopped, 0.02, &TickParams::default(), &mut out).unwrap();
            }
            p.phase() - start
        };
        let (with, without) = (hold(true), hold(false));
        // Measured: with +0.18 rad (what is left of the standing lead a proportional feedback
        // keeps against the flow's ω), without -2.58 rad.
        assert!((0.0..0.4).contains(&with), "with the rest reading the phase moved {with:+.3} rad");
        assert!(without < -1.0, "without it, {without:+.3} rad: the encoder no longer misreads the crossing?");
    }

    #[test]
    fn a_resync_keeps_the_phase_on_its_unwrapped_branch() {
        let (model, obs) = shipped();
        let n = model.card().n_obs();
        let x = model.decode(&vec![0.0; model.card().latent_dim]).unwrap();
        let mut p = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(0.0, 32, 1));
        p.reset(&x).unwrap();
        let first = p.phase();
        assert!(first.abs() <= std::f64::consts::PI + 1e-3, "the first reset starts near 0: {first}");
        let mut out = vec![0.0; n];
        // Three and a half periods on: the unwrapped phase is about 22 rad.
        let omega = p.model().card().omega[0];
        let dt = 0.02;
        let ticks = (3.5 * std::f64::consts::TAU / omega / dt) as usize;
        for _ in 0..ticks {
            p.tick(&x, dt, &TickParams { feedback: false, ..Default::default() }, &mut out).unwrap();
        }
        let before = p.phase();
        p.reset(&out).unwrap();
        assert!((p.phase() - before).abs() < std::f64::consts::PI, "resync jumped branch: {before} -> {}", p.phase());
    }

    /// Stopped where the shipped model's cycle crosses itself (phase 3.0, as in
    /// `a_robot_stopped_at_the_crossing_…`), where z = h(x) reads the tool at rest on the other
    /// branch: the motion resumes at the phase it stopped, and only while the tool is still there.
    #[test]
    fn a_resume_goes_on_from_where_the_motion_stopped_while_the_robot_is_there() {
        let (model, obs) = shipped();
        let m = model.card().latent_dim;
        let x_index = obs.position_index[0].unwrap();
        let mut z = vec![0.0; m];
        z[0] = 3.0;
        let moving = model.decode(&z).unwrap();
        let mut stopped = moving.clone();
        stopped[3..].fill(0.0);
        let read = |x: &[f64]| {
            let (model, obs) = shipped();
            let mut p = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(1.0, m, 1));
            p.reset(x).unwrap();
            p.phase()
        };
        // No lag known (τ = 0): the robot rests at the phase the motion stopped.
        let mut p = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(1.0, m, 1));
        p.reset(&moving).unwrap();
        let at = p.phase();
        assert!((at - 3.0).abs() < 0.01, "the moving tool reads {at}");
        assert!(phase::shortest(read(&stopped), at).abs() > 1.5, "h(x) at rest no longer misreads the crossing");
        assert!(p.resume(&stopped, &TickParams::default()).unwrap(), "the tool is where the motion stopped");
        assert_eq!(p.phase(), at);
        assert!(p.latents().1[1..].iter().all(|&r| r == 0.0), "resumed on the cycle: {:?}", p.latents().1);
        // Moved 5 cm while stopped: read from the robot, as a reset.
        let mut moved = stopped.clone();
        moved[x_index] += 0.05;
        assert!(!p.resume(&moved, &TickParams::default()).unwrap(), "5 cm from where the motion stopped");
        assert!(phase::shortest(p.phase(), read(&moved)).abs() < 1e-9, "{} against h(x)'s {}", p.phase(), read(&moved));
        // With the rest reading, the cycle's point nearest the tool near the latent's phase: a
        // robot that stopped 0.3 rad behind (a servo's lag), or came to rest 0.2 rad ahead.
        for rested in [2.7, 3.2] {
            let (model, obs) = shipped();
            let mut z = vec![0.0; m];
            z[0] = rested;
            let mut there = model.decode(&z).unwrap();
            there[3..].fill(0.0);
            let mut p = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(1.0, m, 1)).with_rest_reading();
            p.reset(&moving).unwrap();
            assert!(p.resume(&there, &TickParams::default()).unwrap(), "at rest at phase {rested}");
            assert!((p.phase() - rested).abs() < 0.03, "resumed at {} for a tool at rest at {rested}", p.phase());
        }
    }

    #[test]
    fn lag_aware_feedback_keeps_the_tempo_of_a_lagging_robot() {
        // 5 ticks = 100 ms of lag; g = 1.5 1/s constant; the phase crosses ±π eight times.
        let (model, obs) = shipped();
        let omega = model.card().omega[0];
        let m = model.card().latent_dim;
        let mut plain = PhaseAmplitudePolicy::new(model, obs.clone(), Gains::uniform(1.5, m, 1));
        let slow = phase_speed(&mut plain, 5, 40.0, 20.0);
        assert!(slow < 0.93 * omega, "plain feedback is pulled back by the lag: {slow} vs ω {omega}");

        let (model, _) = shipped();
        let mut aware = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(1.5, m, 1))
            .with_calibration(CalibrationConfig { at_startup: true, ..Default::default() });
        let kept = phase_speed(&mut aware, 5, 40.0, 20.0);
        let lag = aware.lag().clone();
        assert_eq!(lag.source, LagSource::Calibrated);
        // The robot shows the desired of 5 ticks before; the desired is sent one tick later.
        assert!((lag.tau - 0.1).abs() < 0.01, "τ {}", lag.tau);
        assert!((kept / omega - 1.0).abs() < 0.01, "lag-aware: {kept} vs ω {omega}");
    }

    #[test]
    fn a_model_whose_encoder_disagrees_along_the_cycle_gets_no_feedback_and_keeps_its_tempo() {
        // Against a robot that shows the model's own decoded motion the shipped model's residual
        // swings 1e-3 rad after the harmonics (0.02 rad on the simulated UR5e); a limit below
        // that makes it "unfit". Without the refusal the policy would run plain feedback (no lag
        // known), which the lag slows (lag_aware_feedback_keeps_the_tempo_of_a_lagging_robot).
        let (model, obs) = shipped();
        let (omega, m) = (model.card().omega[0], model.card().latent_dim);
        let strict = CalibrationConfig { at_startup: true, max_swing_rad: 1e-4, ..Default::default() };
        let mut p = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(1.5, m, 1));
        // The model's own round trip (1e-3 rad) would refuse it first at this limit: this test
        // is about the calibration's check, which models with several phases rely on.
        p.round_trip_rad = None;
        let mut p = p.with_calibration(strict);
        assert!(p.calibration.check_swing);
        let kept = phase_speed(&mut p, 5, 40.0, 20.0);
        assert!(
            matches!(p.calibration.state, CalibrationState::Refused(Refusal::EncoderDisagrees { .. })),
            "{:?}",
            p.calibration.state
        );
        assert_eq!(p.lag().source, LagSource::None);
        assert!(p.retry_after.is_some(), "retried as after any refusal");
        assert!((kept / omega - 1.0).abs() < 1e-6, "feedback off: the latent runs at ω ({kept} vs {omega})");
        // A lag given by hand is the operator's decision: the feedback is on again.
        p.set_lag(Lag::by_hand(0.1, m)).unwrap();
        assert!(!p.unfit);
    }

    #[test]
    fn a_model_whose_own_cycle_does_not_round_trip_runs_without_feedback_for_good() {
        // A real training of the shipped recipe (seed 2) whose encoder skips part of the
        // circle; its feedback ran 26.8 % fast on the simulated UR5e.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/lemniscate-encoder-disagrees");
        let model = PhaseAmplitudeModel::load(&dir).expect("the fixture loads");
        let obs = Observation::for_card(model.card(), isochron_model::observe::DEFAULT_ROD_AXIS).unwrap();
        let (omega, m) = (model.card().omega[0], model.card().latent_dim);
        let swing = model.cycle_round_trip_rad().unwrap().unwrap();
        assert!(swing > 1.0, "{swing}");
        let cfg = CalibrationConfig { at_startup: true, ..Default::default() };
        let mut p = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(1.5, m, 1)).with_calibration(cfg);
        let CalibrationState::Refused(Refusal::CycleRoundTrip { swing_rad, max_rad }) = p.calibration.state else {
            panic!("{:?}", p.calibration.state)
        };
        assert!(swing_rad == swing && max_rad == 0.1);
        assert!(p.calibration.state.to_string().contains("feedback.calibration.max_swing_rad"));
        // No start-up window, no retry, no calibration by command, and a lag by hand does not
        // turn the feedback on: the latent runs at ω against a lagging robot.
        assert!(p.calibrate().is_err());
        p.set_lag(Lag::by_hand(0.1, m)).unwrap();
        let kept = phase_speed(&mut p, 5, 20.0, 10.0);
        assert!(!p.calibration.is_running() && p.retry_after.is_none());
        assert!((kept / omega - 1.0).abs() < 1e-6, "feedback off: the latent runs at ω ({kept} vs {omega})");
        // The shipped model reads its cycle back within a few mrad, and keeps its feedback.
        let (model, obs) = shipped();
        assert!(model.cycle_round_trip_rad().unwrap().unwrap() < 0.005);
        let p = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(1.5, m, 1)).with_calibration(cfg);
        assert!(!p.model_unfit && p.calibrate_on_reset && !p.calibration.check_swing);
    }

    #[test]
    fn a_start_up_calibration_cut_short_is_tried_again_only_once_the_cut_is_over() {
        let (model, obs) = shipped();
        let (n, m) = (model.card().n_obs(), model.card().latent_dim);
        let x = model.decode(&vec![0.0; m]).unwrap();
        let mut p = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(1.0, m, 1))
            .with_calibration(CalibrationConfig { at_startup: true, ..Default::default() });
        p.reset(&x).unwrap();
        let (dt, mut out) = (0.02, vec![0.0; n]);
        let tick =
            |p: &mut PhaseAmplitudePolicy, out: &mut Vec<f64>| p.tick(&x, dt, &TickParams::default(), out).unwrap();
        tick(&mut p, &mut out);
        assert!(p.calibration.is_running(), "the start-up window runs");
        // A cut of 5 s from here, reported after every tick (as the controller does): no window
        // starts during it, however long it lasts past the first wait of FIRST_RETRY_S.
        p.interrupt_calibration();
        for k in 0..250 {
            tick(&mut p, &mut out);
            assert!(!p.calibration.is_running(), "a window started {} s into the cut", k as f64 * dt);
            p.interrupt_calibration();
        }
        // After it, the retry waits its full FIRST_RETRY_S, then starts.
        let mut waited = 0.0;
        while !p.calibration.is_running() {
            tick(&mut p, &mut out);
            waited += dt;
            assert!(waited < FIRST_RETRY_S + 0.1, "no retry after the cut");
        }
        assert!(waited > FIRST_RETRY_S - 2.0 * dt, "retried {waited} s after the cut, not {FIRST_RETRY_S} s");
    }

    #[test]
    fn slow_motion_and_reshape_scale_time_and_space_and_the_phase_wraps_continuously() {
        let dt = 0.02;
        let run = |speed: f64, scale: f64, ticks: usize| {
            let (model, obs) = shipped();
            let m = model.card().latent_dim;
            let n = model.card().n_obs();
            let mut p = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(1.0, m, 1));
            let start = p.model().decode(&vec![0.0; m]).unwrap();
            p.reset(&start).unwrap();
            let z0 = p.phase();
            let params = TickParams { speed, scale, feedback: false };
            let mut out = vec![0.0; n];
            let mut outs = vec![];
            for _ in 0..ticks {
                p.tick(&start, dt, &params, &mut out).unwrap();
                outs.push(out.clone());
            }
            (z0, p.phase(), outs, p.model().card().omega[0], p.obs.clone())
        };
        // 2 000 ticks at half speed: the phase advances by ω·dt·speed per tick, unwrapped.
        let (z0, z1, slow, omega, obs) = run(0.5, 0.8, 2000);
        assert!((z1 - z0 - 0.5 * omega * dt * 2000.0).abs() < 1e-9, "phase {z0} → {z1}");
        let (_, _, full, _, _) = run(1.0, 1.0, 1000);
        // Half speed for twice the ticks reaches the same latent: positions scaled by 0.8
        // about the cycle's centre, velocities by 0.8 · 0.5.
        let (a, b) = (slow.last().unwrap(), full.last().unwrap());
        for i in 0..a.len() {
            let want = if obs.is_velocity(i) { 0.4 * b[i] } else { obs.centre[i] + 0.8 * (b[i] - obs.centre[i]) };
            assert!((a[i] - want).abs() < 1e-6, "observable {i}: {} vs {want}", a[i]);
        }
        // The phase crossed ±π (z1 − z0 = 4 turns) and the decoded motion never jumped: the
        // largest position step stays within what its own velocity explains.
        assert!(z1 - z0 > 3.0 * std::f64::consts::TAU);
        let pos = obs.position_index.iter().flatten().copied().collect::<Vec<_>>();
        let vel = obs.velocity_index.iter().flatten().copied().collect::<Vec<_>>();
        let peak_speed = slow.iter().flat_map(|o| vel.iter().map(move |&j| o[j].abs())).fold(0.0, f64::max);
        for w in slow.windows(2) {
            for &i in &pos {
                assert!((w[1][i] - w[0][i]).abs() <= 2.0 * peak_speed * dt + 1e-4, "a jump in observable {i}");
            }
        }
    }

    #[test]
    fn phi_ff_shifts_the_tempo_by_g_times_the_offset_and_gain_changes_keep_the_shape() {
        let (model, obs) = shipped();
        let (omega, lambda) = (model.card().omega.clone(), model.card().lambda.clone());
        let m = model.card().latent_dim;
        let lag = Lag::by_hand(0.0, m);
        // The same robot with and without an offset of 0.05 rad at g = 1 1/s: the phase runs
        // ahead by g × φ_ff = 0.05 rad/s.
        let mut g = Gains::uniform(1.0, m, 1);
        g.phi_ff = vec![0.05];
        let mut p = PhaseAmplitudePolicy::new(model, obs.clone(), g).with_lag(lag.clone()).unwrap();
        let ahead = phase_speed(&mut p, 1, 30.0, 20.0);
        let (model, _) = shipped();
        let mut p0 = PhaseAmplitudePolicy::new(model, obs, Gains::uniform(1.0, m, 1)).with_lag(lag).unwrap();
        let base = phase_speed(&mut p0, 1, 30.0, 20.0);
        assert!((ahead - base - 0.05).abs() < 0.01, "φ_ff: {ahead} vs {base}");
        // set_gain rescales and keeps the scaled shape and φ_ff.
        let mut s = Gains::scaled(0.5, &omega, &lambda);
        s.phi_ff = vec![0.3];
        p.set_gains(s.clone()).unwrap();
        p.set_gain(2.0).unwrap();
        assert_eq!(p.gains().shape, s.shape);
        assert_eq!(p.gains().phi_ff, vec![0.3]);
        assert!((p.gains().effective(1, 0.0) - 2.0 * lambda[0] / omega[0]).abs() < 1e-12);
        assert!(p.set_gain(f64::NAN).is_err());
    }
}
