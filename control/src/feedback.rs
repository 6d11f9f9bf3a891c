//! Interactive feedback that keeps the tempo.
//!
//! The PD servo follows the desired motion with a lag τ: the robot at time t is where the
//! desired motion was at t − τ. Comparing h(x(t)) with the latent z(t) would therefore see a
//! phase error of −ωτ on every tick, and feedback would pull the phase back and slow the robot
//! (36 % at g = 1.5 1/s with the shipped model). Since the flow is analytic, the policy
//! compares h(x(t)) with the latent's own past, flow(z, −τ) (phases − ωτ, amplitudes ·e^{λτ}),
//! and corrects the latent by what that comparison finds.
//!
//! What remains in the comparison on the nominal cycle (the encoder's bias along the cycle, the
//! servo's shrinking of the orbit) is measured too: [`Calibration`] runs with the feedback held
//! off, estimates τ by the shift that best aligns the measured tool with the desired one, and
//! takes the lag-compensated residual's mean (per latent) and, for the phases, its first
//! harmonics along the cycle as the bias to subtract. The tempo is very sensitive to what is
//! left: the phase speed changes by g × bias to first order, and a residual that swings by σ
//! along the cycle slows a constant-gain loop by about (gσ/ω)² to second order. So the gain is
//! also scheduled on the size of the (low-passed) phase residual ([`Gains::effective`]): a
//! small fraction of g for the small residuals of the nominal cycle, the full g for the large
//! ones of a stall or a push; and weighted down by the residual's white noise
//! ([`Gains::noise_weight`]), which force noise at the tool raises and a stall does not.

use isochron_model::latent::phase::Cycle;

/// Feedback gains in continuous time (1/s): g · shape_i for latent i, so that a run-time change
/// of g keeps the configured shape. The per-tick gain is k = 1 − e^{−g_i(ρ)Δt}, so behaviour does
/// not depend on the loop rate.
#[derive(Debug, Clone, PartialEq)]
pub struct Gains {
    /// The full gain g (1/s): what a large residual (a stall, a push) is corrected with.
    pub g: f64,
    /// Per-latent multipliers of g (all 1: uniform; g/ω₀ · [ω, λ]: scaled).
    pub shape: Vec<f64>,
    /// Phase feed-forward φ_ff (rad), one per phase: an explicit offset added to the phase
    /// residual on top of the lag compensation.
    pub phi_ff: Vec<f64>,
    /// The fraction of g used on a zero residual (1: a constant gain).
    pub nominal_fraction: f64,
    /// The phase residual (rad) at which the gain is half-way between nominal and full.
    pub threshold: f64,
    /// Time constant (s) of the low-pass on the residual that the correction and the schedule
    /// read (0: none): the encoder's tick-to-tick jitter must not drive the gain, a stall's
    /// steadily growing residual must.
    pub filter_s: f64,
    /// The phase residual's white noise (rad) at which the gain is halved: the gain is
    /// weighted by σ₀²/(σ₀² + var), var the residual's white-noise variance estimated from the
    /// product of successive tick-to-tick changes (−σ² for white noise, ≈ 0 for the single
    /// step of a stall's onset, ≥ 0 for a smooth drift). A noisy measurement lowers the gain;
    /// a stall or a push does not. 0: no weighting.
    pub noise_rad: f64,
}

impl Gains {
    /// The same gain g for every latent, constant (no schedule).
    pub fn uniform(g: f64, latent_dim: usize, phases: usize) -> Self {
        Self {
            g,
            shape: vec![1.0; latent_dim],
            phi_ff: vec![0.0; phases],
            nominal_fraction: 1.0,
            threshold: 1.0,
            filter_s: 0.0,
            noise_rad: 0.0,
        }
    }

    /// The baton experiment's scaling: g_i = g/ω₀ · [ω, λ]_i with ω₀ the slowest frequency.
    pub fn scaled(g: f64, omega: &[f64], lambda: &[f64]) -> Self {
        let w0 = omega.iter().cloned().fold(f64::INFINITY, f64::min);
        let shape = omega.iter().chain(lambda).map(|r| r / w0).collect();
        Self { shape, ..Self::uniform(g, omega.len() + lambda.len(), omega.len()) }
    }

    /// With the residual-dependent schedule: `fraction` of g on small residuals, rising to g
    /// beyond `threshold` rad of the phase residual low-passed with time constant `filter_s`.
    pub fn scheduled(mut self, fraction: f64, threshold: f64, filter_s: f64) -> Self {
        self.nominal_fraction = fraction;
        self.threshold = threshold;
        self.filter_s = filter_s;
        self
    }

    /// With the gain weighted down by the residual's white noise (σ₀ = `noise_rad`).
    pub fn noise_weighted(mut self, noise_rad: f64) -> Self {
        self.noise_rad = noise_rad;
        self
    }

    /// The multiplier of g for a phase residual of size ρ (rad):
    /// β + (1 − β) ρ²/(ρ² + ρ₀²), β the nominal fraction and ρ₀ the threshold. Smooth, even,
    /// β at 0 and 1 for ρ ≫ ρ₀.
    pub fn schedule(&self, rho: f64) -> f64 {
        let b = self.nominal_fraction;
        if b >= 1.0 {
            return 1.0;
        }
        let r2 = rho * rho;
        if r2.is_infinite() {
            // ∞/∞ would be NaN: an unbounded residual gets the full gain.
            return 1.0;
        }
        b + (1.0 - b) * r2 / (r2 + self.threshold * self.threshold)
    }

    /// The gain of latent i (1/s) for a phase residual of size ρ.
    pub fn effective(&self, i: usize, rho: f64) -> f64 {
        self.g * self.shape[i] * self.schedule(rho)
    }

    /// The weight σ₀²/(σ₀² + var) of a residual whose white-noise variance is `var`.
    pub fn noise_weight(&self, var: f64) -> f64 {
        if self.noise_rad <= 0.0 {
            return 1.0;
        }
        let s2 = self.noise_rad * self.noise_rad;
        s2 / (s2 + var)
    }

    /// Converts a per-step gain k of a discrete filter with step `dt` (as the paper gives
    /// them) into the continuous gain: g = −ln(1 − k)/dt.
    pub fn continuous_from_step(k: f64, dt: f64) -> f64 {
        -(1.0 - k).ln() / dt
    }
}

pub use ipc_types::LagSource;

/// The lag compensation in use: τ and the bias subtracted from the residual.
#[derive(Debug, Clone, PartialEq)]
pub struct Lag {
    /// τ (s of robot time).
    pub tau: f64,
    /// Mean lag-compensated residual on the nominal cycle, one per latent (phases in rad).
    pub bias: Vec<f64>,
    /// The phases' residual along the cycle about that mean: for phase i and harmonic n
    /// (1-based), `wave[i][n - 1] = (a, b)` of a·cos(nφ) + b·sin(nφ), φ the lagged phase.
    pub wave: Vec<Vec<(f64, f64)>>,
    /// Where τ came from.
    pub source: LagSource,
}

impl Lag {
    /// No lag known: τ = 0, no bias.
    pub fn none(latent_dim: usize) -> Self {
        Self { tau: 0.0, bias: vec![0.0; latent_dim], wave: Vec::new(), source: LagSource::None }
    }

    /// τ set by hand (`[feedback] lag_s`), no bias.
    pub fn by_hand(tau: f64, latent_dim: usize) -> Self {
        Self { tau, bias: vec![0.0; latent_dim], wave: Vec::new(), source: LagSource::Config }
    }

    /// The bias of latent i's residual (phases: at the lagged phase's cycle angle φ,
    /// [`Cycle::angle`]).
    pub fn bias_at(&self, i: usize, phi: f64) -> f64 {
        let mut b = self.bias[i];
        if let Some(w) = self.wave.get(i) {
            for (n, (a, s)) in w.iter().enumerate() {
                let (sin, cos) = ((n + 1) as f64 * phi).sin_cos();
                b += a * cos + s * sin;
            }
        }
        b
    }
}

/// How a calibration window is run (`[feedback.calibration]`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Calibrate when the loop starts (feedback held off meanwhile).
    pub at_startup: bool,
    /// Seconds to let the robot settle onto the motion before measuring, at least; then the
    /// window waits until the desired motion is on the model's cycle (see
    /// [`ON_CYCLE_FRACTION`]), at most `settle_max_s` in all. A window measured on the way to
    /// the cycle, from a start off it, calibrates the transient: its bias then holds the robot
    /// on a distorted cycle for the whole run.
    pub settle_s: f64,
    /// The longest wait for the cycle, s (from the window's start).
    pub settle_max_s: f64,
    /// Measure over this many periods of the slowest phase (whole periods: the encoder's bias
    /// along the cycle averages out).
    pub periods: f64,
    /// Longest lag searched (s).
    pub max_lag_s: f64,
    /// Harmonics of the phase residual along the cycle to subtract (0: its mean only).
    pub harmonics: usize,
    /// The most the phase residual may still swing along the cycle once the mean, the
    /// harmonics and its white noise (estimated from successive tick-to-tick changes) are
    /// subtracted (rad RMS). More means the model's encoder and decoder disagree
    /// about the phase along the cycle, which no bias corrects: the feedback would cost the
    /// tempo, so the calibration is refused and, with no lag known, the feedback stays off.
    pub max_swing_rad: f64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            at_startup: true,
            settle_s: 1.0,
            settle_max_s: 20.0,
            periods: 1.0,
            max_lag_s: 0.5,
            harmonics: 4,
            max_swing_rad: 0.1,
        }
    }
}

impl CalibrationConfig {
    /// The config's values within their ranges, or a message naming the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.settle_s.is_finite() && (0.0..=30.0).contains(&self.settle_s)) {
            return Err(format!("feedback.calibration.settle_s must be within [0, 30] s, got {}", self.settle_s));
        }
        if !(self.settle_max_s.is_finite() && (self.settle_s..=60.0).contains(&self.settle_max_s)) {
            return Err(format!(
                "feedback.calibration.settle_max_s must be within [settle_s, 60] s = [{}, 60] s, got {}",
                self.settle_s, self.settle_max_s
            ));
        }
        if !(self.periods.is_finite() && (0.5..=10.0).contains(&self.periods)) {
            return Err(format!("feedback.calibration.periods must be within [0.5, 10], got {}", self.periods));
        }
        if !(self.max_lag_s.is_finite() && (0.05..=MAX_LAG_S).contains(&self.max_lag_s)) {
            return Err(format!(
                "feedback.calibration.max_lag_s must be within [0.05, {MAX_LAG_S}] s, got {}",
                self.max_lag_s
            ));
        }
        if self.harmonics > MAX_HARMONICS {
            return Err(format!(
                "feedback.calibration.harmonics must be within [0, {MAX_HARMONICS}], got {}",
                self.harmonics
            ));
        }
        if !(self.max_swing_rad.is_finite() && self.max_swing_rad > 0.0 && self.max_swing_rad <= std::f64::consts::PI) {
            return Err(format!(
                "feedback.calibration.max_swing_rad must be within (0, π] rad, got {}",
                self.max_swing_rad
            ));
        }
        Ok(())
    }
}

/// The most harmonics a calibration fits (one period at 50 Hz has 250 samples).
pub const MAX_HARMONICS: usize = 8;
/// The desired tool counts as on the model's cycle within this fraction of the demonstrated
/// motion's RMS size (5 mm for the shipped figure-eight) of the cycle's point at its phases.
pub const ON_CYCLE_FRACTION: f64 = 0.05;

/// The longest lag a calibration can search (s); with the fastest loop (1 kHz) it sizes the
/// preallocated history.
pub const MAX_LAG_S: f64 = 1.0;

/// The one valid range of the full feedback gain g (1/s): in configs, in the operator's
/// commands and in the policy. Above 100 1/s the correction would close within half a tick
/// at 50 Hz.
pub const GAIN_RANGE: (f64, f64) = (0.0, 100.0);

/// Whether `g` is a valid full gain ([`GAIN_RANGE`]).
pub fn gain_in_range(g: f64) -> bool {
    g.is_finite() && g >= GAIN_RANGE.0 && g <= GAIN_RANGE.1
}
const MAX_RATE_HZ: f64 = 1000.0;
const HISTORY: usize = (MAX_LAG_S * MAX_RATE_HZ) as usize + 3;

/// The stall check of a calibration window: the measured tool's speed and the desired one's,
/// each low-passed over this long (s).
const STALL_FILTER_S: f64 = 0.1;
/// A window is refused as [`Refusal::Stalled`] when the measured tool moves at less than this
/// fraction of the desired one's speed. Following, the two are within a few tens of percent
/// (the servo's lag shifts the speed profile by 0.2 s); a stopped robot's falls below it
/// within about 0.2 s.
const STALL_SPEED_RATIO: f64 = 0.25;
/// The desired tool counts as moving above this fraction of the demonstration's typical speed
/// (√2·ω₀·its RMS size): a desired motion at rest stalls nothing.
const MOVING_FRACTION: f64 = 0.25;
/// A window that starts with the robot at rest (on a reset) gives it this long to pick up the
/// motion before the stall check counts (s).
const STALL_GRACE_S: f64 = 0.5;

/// Why a calibration gave no lag (the last good one is kept).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Refusal {
    /// The measured tool barely moved: RMS motion (m) against the demonstration's.
    AtRest {
        /// The measured RMS motion, m.
        motion_m: f64,
        /// The demonstration's, m.
        demo_m: f64,
    },
    /// The robot does not follow the desired motion: residual after the best shift, as a
    /// fraction of the motion (a control cut, a hand on the robot, a collision).
    NotFollowing {
        /// Residual over motion.
        residual: f64,
    },
    /// The best shift lies on the edge of the searched range [0, max] s.
    LagOutOfRange {
        /// The range's end, s.
        max_s: f64,
    },
    /// The measured tool got further from the desired one than the longest lag explains
    /// (m): the robot is held, stopped or pushed. Ends the window at once, so the feedback
    /// is back on.
    FarFromDesired {
        /// How far, m.
        distance_m: f64,
        /// The most the longest lag explains, m.
        bound_m: f64,
    },
    /// The measured tool all but stopped while the desired one moves (m/s): the robot is held,
    /// cut off or blocked. Ends the window at once, so the feedback is back on and the
    /// desired motion waits for the robot.
    Stalled {
        /// The measured tool's speed, low-passed, m/s.
        robot_mps: f64,
        /// The desired tool's, m/s.
        desired_mps: f64,
    },
    /// A fault, a control cut or a resync during the window.
    Interrupted,
    /// The tick rate or the speed/scale changed while the window measured (a change while it
    /// settles starts the settle again).
    ConditionsChanged,
    /// The phase residual still swings along the cycle after the mean, the harmonics and its
    /// white noise are subtracted: the encoder and the decoder disagree about the phase (a
    /// badly trained model).
    EncoderDisagrees {
        /// What is left of the swing, rad RMS.
        swing_rad: f64,
        /// The configured most, rad RMS.
        max_rad: f64,
    },
    /// The model's own cycle, decoded and encoded back, strays from its phase
    /// ([`isochron_model::PhaseAmplitudeModel::cycle_round_trip_rad`]): found when the policy is built,
    /// with no robot and no noise involved, and final for that model.
    CycleRoundTrip {
        /// The round trip's swing, rad RMS.
        swing_rad: f64,
        /// The configured most (the same `max_swing_rad`), rad RMS.
        max_rad: f64,
    },
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Self::AtRest { motion_m, demo_m } => write!(
                f,
                "the robot barely moved ({:.1} mm RMS against the demonstration's {:.1} mm): at rest?",
                motion_m * 1e3,
                demo_m * 1e3
            ),
            Self::NotFollowing { residual } => write!(
                f,
                "the robot does not follow the desired motion (residual {:.0} % of the motion after the best shift)",
                residual * 100.0
            ),
            Self::LagOutOfRange { max_s } => {
                write!(f, "the best lag is at the edge of the searched range [0, {max_s}] s")
            }
            Self::FarFromDesired { distance_m, bound_m } => write!(
                f,
                "the robot got {:.0} mm from the desired motion (more than the {:.0} mm a lag explains): held, stopped or pushed?",
                distance_m * 1e3,
                bound_m * 1e3
            ),
            Self::Stalled { robot_mps, desired_mps } => write!(
                f,
                "the robot all but stopped ({:.0} mm/s while the desired motion moves at {:.0} mm/s): held, cut off or blocked?",
                robot_mps * 1e3,
                desired_mps * 1e3
            ),
            Self::Interrupted => write!(f, "interrupted by a fault, a control cut or a resync"),
            Self::ConditionsChanged => write!(f, "the tick rate, speed or scale changed while it measured"),
            Self::EncoderDisagrees { swing_rad, max_rad } => write!(
                f,
                "the phase residual still swings {swing_rad:.3} rad RMS along the cycle after the harmonics and its noise \
                 (feedback.calibration.max_swing_rad = {max_rad}): the model's encoder and decoder disagree about \
                 the phase, and feedback on it would cost the tempo; with no lag known the feedback stays off \
                 (retrain the model, e.g. with another seed)"
            ),
            Self::CycleRoundTrip { swing_rad, max_rad } => write!(
                f,
                "the model's own cycle, decoded and encoded back, strays {swing_rad:.3} rad RMS from its phase \
                 (feedback.calibration.max_swing_rad = {max_rad}): the model's encoder and decoder disagree about \
                 the phase, and feedback on it would cost the tempo, so it runs without feedback (retrain the \
                 model, e.g. with another seed)"
            ),
        }
    }
}

/// Where a calibration stands.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum CalibrationState {
    /// None asked for yet.
    #[default]
    Idle,
    /// Measuring; feedback is held off. `progress` in [0, 1].
    Running {
        /// The window's fraction done, [0, 1].
        progress: f64,
    },
    /// Done: τ (s), the mean phase bias (rad, first phase), the spread of the phase residual
    /// about it (rad RMS) and what is left of the spread once the harmonics are subtracted.
    Done {
        /// The lag τ, s.
        tau: f64,
        /// Mean bias of the first phase's residual, rad.
        phase_bias: f64,
        /// The residual's spread about it, rad RMS.
        phase_spread: f64,
        /// The spread left after the harmonics, rad RMS.
        spread_left: f64,
    },
    /// No lag from this window (the last good one is kept).
    Refused(Refusal),
}

impl CalibrationState {
    /// What telemetry says of it.
    pub fn status(&self) -> ipc_types::CalibrationStatus {
        use ipc_types::CalibrationStatus as S;
        match self {
            Self::Idle => S::NotRun,
            Self::Running { .. } => S::Running,
            Self::Done { .. } => S::Done,
            Self::Refused(_) => S::Refused,
        }
    }
}

impl std::fmt::Display for CalibrationState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Idle => write!(f, "not run"),
            Self::Running { progress } => write!(f, "running ({:.0} %)", progress * 100.0),
            Self::Done { tau, phase_bias, phase_spread, spread_left } => write!(
                f,
                "τ = {:.0} ms, phase bias {:+.3} rad, residual swing {:.3} → {:.3} rad after the harmonics",
                tau * 1e3,
                phase_bias,
                phase_spread,
                spread_left
            ),
            Self::Refused(r) => write!(f, "refused: {r}"),
        }
    }
}

/// A calibration in progress: streaming sums only, preallocated, so a tick stays cheap.
///
/// Per tick it receives the measured and the desired tool position (robot world), the latent
/// z and the encoding h(x) of the measurement, with the feedback off. τ is the shift j·Δt (refined
/// between ticks by a parabola) that minimises Σ‖p(t) − p_des(t − jΔt)‖². The residual that the
/// feedback will compare is linear in what is summed: for a phase, the residual from z to h on
/// the model's cycle ([`Cycle::residual`]) + ωτ; for an amplitude, h − z·e^{λτ}. So its mean
/// for the τ found at the end needs no stored history.
#[derive(Debug, Clone)]
pub struct Calibration {
    cfg: CalibrationConfig,
    /// The flow's rates (rad/s): ω per phase, λ per amplitude.
    omega: Vec<f64>,
    lambda: Vec<f64>,
    /// The slowest phase's ω (rad/s): the window covers whole periods of it.
    omega0: f64,
    /// How latent and encoded phases compare, and the cycle's angle of a latent phase.
    cycle: Cycle,
    /// RMS size of the demonstrated motion (m), to judge "at rest" and "far from the desired".
    demo_motion_m: f64,
    /// Window: settle, then measure (s of robot time; set on the first tick, from the speed).
    measure_s: f64,
    elapsed: f64,
    /// When the measuring began (s into the window); None while settling.
    measuring_since: Option<f64>,
    dt: f64,
    speed: f64,
    scale: f64,
    /// Desired positions, newest first, as a ring.
    history: Vec<[f64; 3]>,
    head: usize,
    filled: usize,
    /// Σ‖p − p_des(−j)‖² per candidate shift j.
    cost: Vec<f64>,
    /// Σ p and Σ‖p‖² (motion size).
    sum_p: [f64; 3],
    sum_p2: f64,
    n: usize,
    /// Σ d and Σ d² per phase, d the residual from z to h on the cycle; Σ h and Σ z per
    /// amplitude.
    sum_dphi: Vec<f64>,
    sum_dphi2: Vec<f64>,
    /// The first phase's last residual and its change, and the sum of the products of
    /// successive changes: minus the residual's white-noise variance, per product.
    prev_dphi: f64,
    prev_step: f64,
    sum_step_products: f64,
    n_products: usize,
    /// Σ d·(cos nφ, sin nφ) and Σ (cos nφ, sin nφ) per phase and harmonic, φ = s′z
    /// (row-major [phase][n]): the second removes the mean's leakage from a window that is
    /// not exactly whole periods.
    sum_wave: Vec<(f64, f64)>,
    sum_basis: Vec<(f64, f64)>,
    sum_h: Vec<f64>,
    sum_z: Vec<f64>,
    /// The stall check: last tick's measured and desired tool positions, both tools' speeds
    /// low-passed over [`STALL_FILTER_S`] (NaN until two ticks are in), and how long from the
    /// window's start it is not counted (s).
    last_positions: Option<([f64; 3], [f64; 3])>,
    robot_speed: f64,
    desired_speed: f64,
    stall_grace_s: f64,
    /// Where the calibration stands.
    pub state: CalibrationState,
    /// Refuse a residual that still swings along the cycle ([`Refusal::EncoderDisagrees`]).
    /// Off for a one-phase model whose own cycle round-trips (the policy checks that when it
    /// is built): under strong force noise this estimate errs both ways, the round trip does not.
    pub check_swing: bool,
}

impl Calibration {
    /// A calibration of a latent flow with rates `omega` and `lambda` on the phase cycle
    /// `cycle`, for a demonstration whose tool motion has RMS size `demo_motion_m` (m).
    pub fn new(cfg: CalibrationConfig, omega: &[f64], lambda: &[f64], cycle: Cycle, demo_motion_m: f64) -> Self {
        let phases = omega.len();
        let amplitudes = lambda.len();
        Self {
            cfg,
            omega: omega.to_vec(),
            lambda: lambda.to_vec(),
            omega0: omega.iter().cloned().fold(f64::INFINITY, f64::min),
            cycle,
            demo_motion_m,
            measure_s: 0.0,
            elapsed: 0.0,
            measuring_since: None,
            dt: 0.0,
            speed: 1.0,
            scale: 1.0,
            history: vec![[0.0; 3]; HISTORY],
            head: 0,
            filled: 0,
            cost: vec![0.0; HISTORY],
            sum_p: [0.0; 3],
            sum_p2: 0.0,
            n: 0,
            sum_dphi: vec![0.0; phases],
            sum_dphi2: vec![0.0; phases],
            prev_dphi: f64::NAN,
            prev_step: f64::NAN,
            sum_step_products: 0.0,
            n_products: 0,
            sum_wave: vec![(0.0, 0.0); phases * cfg.harmonics],
            sum_basis: vec![(0.0, 0.0); phases * cfg.harmonics],
            sum_h: vec![0.0; amplitudes],
            sum_z: vec![0.0; amplitudes],
            last_positions: None,
            robot_speed: f64::NAN,
            desired_speed: f64::NAN,
            stall_grace_s: 0.0,
            state: CalibrationState::Idle,
            check_swing: true,
        }
    }

    /// A window is being measured (feedback held off).
    pub fn is_running(&self) -> bool {
        matches!(self.state, CalibrationState::Running { .. })
    }

    /// The window is waiting for the robot to settle onto the cycle (not yet measuring).
    pub fn is_settling(&self) -> bool {
        self.is_running() && self.measuring_since.is_none()
    }

    /// How far (m) the desired tool may be from the model's cycle to count as on it: a
    /// fraction [`ON_CYCLE_FRACTION`] of the demonstrated motion's RMS size (× the reshape scale).
    pub fn on_cycle_tolerance_m(&self) -> f64 {
        ON_CYCLE_FRACTION * self.demo_motion_m * self.scale
    }

    /// Starts a window: settle (at least `settle_s`, then until on the cycle, at most
    /// `settle_max_s`), then measure `periods` × 2π/(s′ω₀ · speed), whole periods of the motion.
    /// A robot that stops meanwhile ends it at once ([`Refusal::Stalled`]).
    pub fn start(&mut self) {
        self.start_with_grace(0.0);
    }

    /// As [`Self::start`], for a robot that starts at rest (a reset): the stall check waits
    /// [`STALL_GRACE_S`] for it to pick up the motion.
    pub fn start_from_rest(&mut self) {
        self.start_with_grace(STALL_GRACE_S);
    }

    fn start_with_grace(&mut self, grace_s: f64) {
        (self.last_positions, self.robot_speed, self.desired_speed) = (None, f64::NAN, f64::NAN);
        self.stall_grace_s = grace_s;
        self.elapsed = 0.0;
        self.measuring_since = None;
        self.dt = 0.0;
        self.head = 0;
        self.filled = 0;
        self.cost.fill(0.0);
        self.sum_p = [0.0; 3];
        self.sum_p2 = 0.0;
        self.n = 0;
        for v in [&mut self.sum_dphi, &mut self.sum_dphi2, &mut self.sum_h, &mut self.sum_z] {
            v.fill(0.0);
        }
        (self.prev_dphi, self.prev_step, self.sum_step_products, self.n_products) = (f64::NAN, f64::NAN, 0.0, 0);
        self.sum_wave.fill((0.0, 0.0));
        self.sum_basis.fill((0.0, 0.0));
        self.state = CalibrationState::Running { progress: 0.0 };
    }

    /// Ends a running window without a result.
    pub fn interrupt(&mut self) {
        if self.is_running() {
            self.state = CalibrationState::Refused(Refusal::Interrupted);
        }
    }

    /// Shifts searched: 0..=max_shift ticks.
    fn max_shift(&self) -> usize {
        ((self.cfg.max_lag_s / self.dt).ceil() as usize + 1).min(HISTORY - 2)
    }

    /// One tick of the window (feedback off). `p`/`p_des`: measured and desired tool position;
    /// `z`: the latent (phases unwrapped); `h`: h(x); `off_cycle_m`: how far the desired tool
    /// is from the model's cycle at the same phases (only read while settling). Returns the
    /// lag when the window completes with one.
    #[allow(clippy::too_many_arguments)]
    pub fn observe(
        &mut self,
        dt: f64,
        speed: f64,
        scale: f64,
        p: [f64; 3],
        p_des: [f64; 3],
        z: &[f64],
        h: &[f64],
        off_cycle_m: f64,
    ) -> Option<Lag> {
        if !self.is_running() {
            return None;
        }
        let changed = (dt - self.dt).abs() > 1e-9 * self.dt.max(1e-9) || speed != self.speed || scale != self.scale;
        if changed && self.elapsed > 0.0 && self.measuring_since.is_none() {
            // Still settling: the settle starts again under the new conditions (a start's speed
            // ramp changes the speed every tick for its first second; measuring through it was
            // refused at every start).
            let grace = self.stall_grace_s;
            self.start_with_grace(grace);
        }
        if self.elapsed == 0.0 {
            (self.dt, self.speed, self.scale) = (dt, speed, scale);
            self.measure_s = self.cfg.periods * self.cycle.period() / (self.omega0 * speed);
        } else if changed {
            self.state = CalibrationState::Refused(Refusal::ConditionsChanged);
            return None;
        }
        self.elapsed += dt;
        // Further from the desired motion than a lag of max_lag_s can explain (the motion's
        // speed is about ω₀·√2·its RMS size): stop now rather than run on with feedback off.
        let bound = 2.0 * self.omega0 * self.speed * self.demo_motion_m * self.scale * self.cfg.max_lag_s + 0.02;
        let distance = (0..3).map(|a| (p[a] - p_des[a]).powi(2)).sum::<f64>().sqrt();
        if distance > bound {
            self.state = CalibrationState::Refused(Refusal::FarFromDesired { distance_m: distance, bound_m: bound });
            return None;
        }
        if let Some(refusal) = self.stall(dt, p, p_des) {
            self.state = CalibrationState::Refused(refusal);
            return None;
        }
        // Keep the desired history through the settle time, so the first measured tick has
        // its past.
        self.head = (self.head + HISTORY - 1) % HISTORY;
        self.history[self.head] = p_des;
        self.filled = (self.filled + 1).min(HISTORY);
        if self.measuring_since.is_none()
            && self.elapsed > self.cfg.settle_s
            && (off_cycle_m <= self.on_cycle_tolerance_m() || self.elapsed > self.cfg.settle_max_s)
        {
            // From the start of this tick's interval, so that a window that settles at once
            // measures exactly `measure_s` after `settle_s`.
            self.measuring_since = Some(self.elapsed - dt);
        }
        // Progress counts the measuring (the settling's length is not known ahead).
        let measured_s = self.measuring_since.map(|t0| self.elapsed - t0).unwrap_or(0.0);
        self.state = CalibrationState::Running { progress: (measured_s / self.measure_s).min(1.0) };
        if self.measuring_since.is_some() {
            let jmax = self.max_shift();
            if self.filled > jmax {
                for j in 0..=jmax {
                    let d = self.history[(self.head + j) % HISTORY];
                    self.cost[j] += (0..3).map(|a| (p[a] - d[a]).powi(2)).sum::<f64>();
                }
                for a in 0..3 {
                    self.sum_p[a] += p[a];
                }
                self.sum_p2 += p.iter().map(|v| v * v).sum::<f64>();
                let phases = self.omega.len();
                let nh = self.cfg.harmonics;
                for i in 0..phases {
                    let d = self.cycle.residual(z[i], h[i]);
                    self.sum_dphi[i] += d;
                    self.sum_dphi2[i] += d * d;
                    if i == 0 {
                        let step = d - self.prev_dphi;
                        if (step * self.prev_step).is_finite() {
                            self.sum_step_products += step * self.prev_step;
                            self.n_products += 1;
                        }
                        (self.prev_dphi, self.prev_step) = (d, step);
                    }
                    let angle = self.cycle.angle(z[i]);
                    for n in 0..nh {
                        let (sin, cos) = ((n + 1) as f64 * angle).sin_cos();
                        let w = &mut self.sum_wave[i * nh + n];
                        w.0 += d * cos;
                        w.1 += d * sin;
                        let b = &mut self.sum_basis[i * nh + n];
                        b.0 += cos;
                        b.1 += sin;
                    }
                }
                for j in 0..self.lambda.len() {
                    self.sum_h[j] += h[phases + j];
                    self.sum_z[j] += z[phases + j];
                }
                self.n += 1;
            }
        }
        if self.measuring_since.is_none() || measured_s + 0.5 * dt < self.measure_s {
            return None;
        }
        match self.finish() {
            Ok((lag, spread, spread_left)) => {
                self.state =
                    CalibrationState::Done { tau: lag.tau, phase_bias: lag.bias[0], phase_spread: spread, spread_left };
                Some(lag)
            }
            Err(r) => {
                self.state = CalibrationState::Refused(r);
                None
            }
        }
    }

    /// The stall check of one tick: both tools' speeds low-passed; a robot that all but stopped
    /// while the desired tool moves is a stall. With the feedback off the latent would run on
    /// (in a 6 s cut, a whole period) until the desired tool is farther than a lag explains,
    /// which on a figure-eight depends on where the robot stopped.
    fn stall(&mut self, dt: f64, p: [f64; 3], p_des: [f64; 3]) -> Option<Refusal> {
        let speed_from = |a: [f64; 3], b: [f64; 3]| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt() / dt;
        if let Some((last_p, last_des)) = self.last_positions.replace((p, p_des)) {
            let (robot, desired) = (speed_from(p, last_p), speed_from(p_des, last_des));
            if self.robot_speed.is_nan() {
                (self.robot_speed, self.desired_speed) = (robot, desired);
            } else {
                let a = 1.0 - (-dt / STALL_FILTER_S).exp();
                self.robot_speed += a * (robot - self.robot_speed);
                self.desired_speed += a * (desired - self.desired_speed);
            }
        }
        let typical = std::f64::consts::SQRT_2 * self.omega0 * self.speed * self.demo_motion_m * self.scale;
        let stalled = self.elapsed > self.stall_grace_s
            && self.desired_speed > MOVING_FRACTION * typical
            && self.robot_speed < STALL_SPEED_RATIO * self.desired_speed;
        stalled.then_some(Refusal::Stalled { robot_mps: self.robot_speed, desired_mps: self.desired_speed })
    }

    fn finish(&self) -> Result<(Lag, f64, f64), Refusal> {
        let (omega, lambda, demo_motion_m) = (&self.omega, &self.lambda, self.demo_motion_m);
        let n = self.n.max(1) as f64;
        let mean2: f64 = self.sum_p.iter().map(|s| (s / n).powi(2)).sum();
        let motion = (self.sum_p2 / n - mean2).max(0.0).sqrt();
        if self.n < 10 || motion < 0.2 * demo_motion_m {
            return Err(Refusal::AtRest { motion_m: motion, demo_m: demo_motion_m });
        }
        let jmax = self.max_shift();
        let (j, c) =
            self.cost[..=jmax].iter().copied().enumerate().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap_or((0, 0.0));
        let residual = (c / n).sqrt() / motion;
        if residual > 0.5 {
            return Err(Refusal::NotFollowing { residual });
        }
        if j == 0 || j == jmax {
            return Err(Refusal::LagOutOfRange { max_s: self.cfg.max_lag_s });
        }
        // The parabola through the three costs about the minimum.
        let frac = isochron_model::run_metrics::parabola_min_offset(self.cost[j - 1], self.cost[j], self.cost[j + 1]);
        let tau = (j as f64 + frac) * self.dt;
        // The lagged latent is flow(z, −τ·speed): the latent ran at `speed`.
        let t = tau * self.speed;
        let phases = omega.len();
        let mut bias = Vec::with_capacity(phases + lambda.len());
        for i in 0..phases {
            bias.push(self.sum_dphi[i] / n + omega[i] * t);
        }
        for (k, l) in lambda.iter().enumerate() {
            bias.push((self.sum_h[k] - self.sum_z[k] * (l * t).exp()) / n);
        }
        // Over whole periods of a uniformly advancing phase, the harmonics are projections:
        // a_n = 2/N Σ (d − d̄) cos nφ. They were summed against the cycle's angle φ = s′z; the
        // feedback evaluates them at the lagged phase's, φ − s′ωτ, so each is rotated by ns′ωτ.
        let nh = self.cfg.harmonics;
        let mut wave = vec![Vec::with_capacity(nh); phases];
        for (i, w) in wave.iter_mut().enumerate() {
            let mean = self.sum_dphi[i] / n;
            for k in 0..nh {
                let ((a, b), (bc, bs)) = (self.sum_wave[i * nh + k], self.sum_basis[i * nh + k]);
                let (a, b) = (2.0 * (a - mean * bc) / n, 2.0 * (b - mean * bs) / n);
                let (sin, cos) = ((k + 1) as f64 * self.cycle.angle(omega[i] * t)).sin_cos();
                w.push((a * cos + b * sin, b * cos - a * sin));
            }
        }
        let m0 = self.sum_dphi[0] / n;
        let var = (self.sum_dphi2[0] / n - m0 * m0).max(0.0);
        let captured: f64 = wave[0].iter().map(|(a, b)| 0.5 * (a * a + b * b)).sum();
        let spread_left = (var - captured).max(0.0).sqrt();
        // What is left without the residual's white noise: a disagreement of encoder and
        // decoder is smooth along the cycle, so it stays. The changes are taken unwrapped, so a
        // residual that jumps across ±π counts each jump as a change of about 2π; force noise
        // makes it jump often, and that is most of what passes 100 N of noise (0.485 rad of
        // "white" on the shipped model, 0.120 with wrapped changes, which would refuse it:
        // docs/RESULTS.md, "The phase anchor"). Under 100 N
        // it still refused the shipped model in some windows (0.128 rad left) and passed a
        // broken one (0.000), hence `check_swing`.
        let white = (-self.sum_step_products / self.n_products.max(1) as f64).max(0.0);
        let smooth_left = (var - captured - white).max(0.0).sqrt();
        if self.check_swing && smooth_left > self.cfg.max_swing_rad {
            return Err(Refusal::EncoderDisagrees { swing_rad: smooth_left, max_rad: self.cfg.max_swing_rad });
        }
        Ok((Lag { tau, bias, wave, source: LagSource::Calibrated }, var.sqrt(), spread_left))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    #[test]
    fn the_schedule_runs_from_the_nominal_fraction_to_the_full_gain() {
        let g = Gains::uniform(2.0, 3, 1).scheduled(0.1, 0.2, 0.3);
        assert!((g.effective(0, 0.0) - 0.2).abs() < 1e-12);
        assert!((g.schedule(0.2) - 0.55).abs() < 1e-12, "half-way at the threshold");
        assert!(g.schedule(5.0) > 0.998 && g.schedule(-0.3) == g.schedule(0.3));
        assert_eq!(g.schedule(f64::INFINITY), 1.0, "the full gain, not NaN");
        assert_eq!(Gains::uniform(2.0, 3, 1).schedule(0.01), 1.0, "unscheduled: constant");
        let s = Gains::scaled(0.02, &[1.0, 3.0], &[3.19, 9.42]);
        assert!((s.effective(1, 0.0) - 0.06).abs() < 1e-12 && (s.effective(3, 0.0) - 0.1884).abs() < 1e-12);
        let k = Gains::continuous_from_step(5e-2, 0.05);
        assert!((1.0 - (-k * 0.05f64).exp() - 5e-2).abs() < 1e-12);
    }

    /// The calibration `drive` feeds: one phase at ω = 1.2566 rad/s, one amplitude at
    /// λ = 0.5 rad/s, a demonstrated motion of 0.08 m RMS.
    fn test_calibration() -> Calibration {
        Calibration::new(CalibrationConfig::default(), &[1.2566], &[0.5], Cycle::UNIT, 0.08)
    }

    /// Drives a calibration with a sinusoidal "robot" that lags a sinusoidal desired motion by
    /// `lag` s, and a latent whose encoding trails it by a known phase.
    fn drive(cal: &mut Calibration, lag: f64, amp: f64, dt: f64, cut_from: f64) -> Option<Lag> {
        drive_wave(cal, lag, amp, dt, cut_from, 0.0)
    }

    /// As [`drive`], with an encoder bias that also swings by `wave` rad along the cycle.
    fn drive_wave(cal: &mut Calibration, lag: f64, amp: f64, dt: f64, cut_from: f64, wave: f64) -> Option<Lag> {
        drive_off_cycle(cal, lag, amp, dt, cut_from, wave, &|_| 0.0).0
    }

    /// As [`drive_wave`], with the desired motion `off_cycle(t)` m from the model's cycle;
    /// also returns when the window ended (s).
    fn drive_off_cycle(
        cal: &mut Calibration,
        lag: f64,
        amp: f64,
        dt: f64,
        cut_from: f64,
        wave: f64,
        off_cycle: &dyn Fn(f64) -> f64,
    ) -> (Option<Lag>, f64) {
        let (w, lam) = (1.2566, 0.5);
        let mut t = 0.0;
        for _ in 0..100_000 {
            t += dt;
            let des = |t: f64| [0.1 * (w * t).sin(), 0.05 * (2.0 * w * t).sin(), 0.4];
            let mut p = des(t - lag);
            if t > cut_from {
                p = des(cut_from - lag);
            }
            let p = [amp * p[0], amp * p[1], p[2]];
            let z = [w * t, 0.3 * (-lam * t).exp()];
            // h(x) encodes the robot's lagged phase, plus an encoder bias of 0.05 rad (and a
            // swing along the cycle), and the lagged amplitude.
            let phi = w * (t - lag);
            let h = [phi + 0.05 + wave * (phi + 0.4).cos(), 0.3 * (-lam * (t - lag)).exp()];
            if let Some(l) = cal.observe(dt, 1.0, 1.0, p, des(t), &z, &h, off_cycle(t)) {
                return (Some(l), t);
            }
            if !cal.is_running() {
                return (None, t);
            }
        }
        (None, t)
    }

    #[test]
    fn the_window_measures_once_the_motion_is_on_the_cycle_and_at_most_after_settle_max_s() {
        let (dt, lag) = (0.02, 0.2);
        let period = TAU / 1.2566;
        // On the cycle from the start: settle_s (1 s), then one period.
        let mut cal = test_calibration();
        cal.start();
        let (l, done) = drive_off_cycle(&mut cal, lag, 1.0, dt, f64::INFINITY, 0.0, &|_| 0.0);
        assert!(l.is_some() && (done - (1.0 + period)).abs() < 1.5 * dt, "done at {done}");
        // A transient 20 mm off the cycle decaying over 2 s: within the 4 mm tolerance (5 % of
        // 0.08 m) after 2 ln 5 = 3.2 s; settling meanwhile shows no progress.
        let tol = cal.on_cycle_tolerance_m();
        assert!((tol - 0.004).abs() < 1e-12);
        let mut cal = test_calibration();
        cal.start();
        let off = |t: f64| 0.02 * (-t / 2.0).exp();
        for k in 1..=100 {
            cal.observe(dt, 1.0, 1.0, [0.0, 0.0, 0.4], [0.0, 0.0, 0.4], &[0.0, 0.1], &[0.0, 0.1], off(k as f64 * dt));
        }
        assert!(cal.is_settling() && matches!(cal.state, CalibrationState::Running { progress } if progress == 0.0));
        let mut cal = test_calibration();
        cal.start();
        let (l, done) = drive_off_cycle(&mut cal, lag, 1.0, dt, f64::INFINITY, 0.0, &off);
        let on_at = 2.0 * (0.02 / tol).ln();
        assert!(l.is_some() && (done - (on_at + period)).abs() < 1.5 * dt, "done at {done}, on the cycle at {on_at}");
        assert!((l.unwrap().tau - lag).abs() < 0.01);
        // Never on the cycle: measured from settle_max_s (20 s) anyway.
        let mut cal = test_calibration();
        cal.start();
        let (l, done) = drive_off_cycle(&mut cal, lag, 1.0, dt, f64::INFINITY, 0.0, &|_| 0.05);
        assert!(l.is_some() && (done - (20.0 + period)).abs() < 1.5 * dt, "done at {done}");
    }

    #[test]
    fn a_swing_the_harmonics_do_not_remove_is_refused() {
        // An encoder bias swinging 0.3 rad along the cycle (0.21 rad RMS): subtracted by the
        // harmonics, accepted; with the mean only, refused as a model whose encoder and decoder
        // disagree.
        let (dt, lag) = (0.02, 0.2);
        let mut cal = test_calibration();
        cal.start();
        assert!(drive_wave(&mut cal, lag, 1.0, dt, f64::INFINITY, 0.3).is_some(), "{:?}", cal.state);
        let cfg = CalibrationConfig { harmonics: 0, ..Default::default() };
        let mut cal = Calibration::new(cfg, &[1.2566], &[0.5], Cycle::UNIT, 0.08);
        cal.start();
        assert!(drive_wave(&mut cal, lag, 1.0, dt, f64::INFINITY, 0.3).is_none());
        let CalibrationState::Refused(Refusal::EncoderDisagrees { swing_rad, max_rad }) = cal.state else {
            panic!("{:?}", cal.state)
        };
        assert!((swing_rad - 0.3 / 2f64.sqrt()).abs() < 0.01 && max_rad == 0.1, "{swing_rad} {max_rad}");
        assert!(cal.state.to_string().contains("feedback.calibration.max_swing_rad"), "{}", cal.state);
        let bad = CalibrationConfig { max_swing_rad: 0.0, ..Default::default() };
        assert!(bad.validate().unwrap_err().contains("feedback.calibration.max_swing_rad"));
        // White noise of 0.3 rad RMS on the encoder's phase (force noise kicks it so) is not a
        // disagreement: accepted, its mean bias found.
        let mut cal = test_calibration();
        cal.start();
        let (w, mut t, mut seed) = (1.2566, 0.0, 12345u64);
        let mut lag_found = None;
        while cal.is_running() && t < 60.0 {
            t += dt;
            // A uniform draw of variance 0.09 from a 64-bit LCG.
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let noise = 0.3 * 3f64.sqrt() * (2.0 * (seed >> 11) as f64 / (1u64 << 53) as f64 - 1.0);
            let des = |t: f64| [0.1 * (w * t).sin(), 0.05 * (2.0 * w * t).sin(), 0.4];
            let h = [w * (t - lag) + 0.05 + noise, 0.3 * (-0.5 * (t - lag)).exp()];
            let z = [w * t, 0.3 * (-0.5 * t).exp()];
            lag_found = lag_found.or(cal.observe(dt, 1.0, 1.0, des(t - lag), des(t), &z, &h, 0.0));
        }
        let l = lag_found.unwrap_or_else(|| panic!("refused: {:?}", cal.state));
        assert!((l.tau - lag).abs() < 0.01 && (l.bias[0] - 0.05).abs() < 0.05, "{l:?}");
    }

    #[test]
    fn calibration_finds_the_lag_between_ticks_and_the_encoder_bias() {
        for (dt, lag) in [(0.02, 0.093), (0.001, 0.0414), (0.02, 0.25)] {
            let mut cal = test_calibration();
            cal.start();
            let l = drive_wave(&mut cal, lag, 1.0, dt, f64::INFINITY, 0.1).expect("a lag");
            assert!((l.tau - lag).abs() < 0.05 * dt, "dt {dt}: τ {} vs {lag}", l.tau);
            // Residual of h against flow(z, −τ): the encoder's 0.05 rad and its swing along
            // the lagged phase; the amplitude's 0.
            assert!((l.bias[0] - 0.05).abs() < 0.002, "{l:?}");
            for phi in [0.0, 1.0, 2.5, -2.0] {
                let want = 0.05 + 0.1 * (phi + 0.4f64).cos();
                assert!(
                    (l.bias_at(0, phi) - want).abs() < 0.004,
                    "dt {dt} at {phi}: {} vs {want}; {l:?}",
                    l.bias_at(0, phi)
                );
            }
            assert!(l.bias[1].abs() < 1e-3, "{l:?}");
            let CalibrationState::Done { phase_spread, spread_left, .. } = cal.state else { panic!() };
            assert!((phase_spread - 0.1 / 2f64.sqrt()).abs() < 0.005 && spread_left < 0.01, "{:?}", cal.state);
            assert_eq!(l.source, LagSource::Calibrated);
            assert!(matches!(cal.state, CalibrationState::Done { .. }));
        }
    }

    #[test]
    fn calibration_refuses_a_robot_at_rest_a_cut_and_changed_conditions() {
        let mut cal = test_calibration();
        cal.start();
        let z = [0.0, 0.0];
        for _ in 0..10_000 {
            cal.observe(0.02, 1.0, 1.0, [0.0, 0.0, 0.4], [0.0, 0.0, 0.4], &z, &z, 0.0);
            if !cal.is_running() {
                break;
            }
        }
        assert!(matches!(cal.state, CalibrationState::Refused(Refusal::AtRest { .. })), "{:?}", cal.state);
        // A robot that barely follows a moving desired motion is stalled, at once.
        cal.start();
        let (lag, ended) = drive_off_cycle(&mut cal, 0.1, 0.01, 0.02, f64::INFINITY, 0.0, &|_| 0.0);
        assert!(lag.is_none() && ended < 0.1, "ended at {ended} s");
        assert!(matches!(cal.state, CalibrationState::Refused(Refusal::Stalled { .. })), "{:?}", cal.state);
        // From rest it is given half a second to pick up the motion.
        cal.start_from_rest();
        let (_, ended) = drive_off_cycle(&mut cal, 0.1, 0.01, 0.02, f64::INFINITY, 0.0, &|_| 0.0);
        assert!((ended - STALL_GRACE_S).abs() < 0.03, "ended at {ended} s");
        // A cut: the window ends within a fifth of a second of the stop, long before the desired
        // motion is farther from the stopped robot than a lag explains.
        cal.start_from_rest();
        let (lag, ended) = drive_off_cycle(&mut cal, 0.1, 1.0, 0.02, 2.5, 0.0, &|_| 0.0);
        assert!(lag.is_none() && ended - 2.5 < 0.2, "a cut from 2.5 s ended the window at {ended} s");
        let CalibrationState::Refused(Refusal::Stalled { robot_mps, desired_mps }) = cal.state else {
            panic!("{:?}", cal.state)
        };
        assert!(robot_mps < STALL_SPEED_RATIO * desired_mps, "{:?}", cal.state);
        cal.start();
        assert!(drive(&mut cal, 0.7, 1.0, 0.02, f64::INFINITY).is_none(), "beyond max_lag_s");
        assert!(matches!(cal.state, CalibrationState::Refused(Refusal::LagOutOfRange { .. })), "{:?}", cal.state);
        cal.start();
        let z = [0.0, 0.0];
        // A speed that changes while the window settles (a start's ramp) starts the settle
        // again; one that changes while it measures ends it.
        for k in 1..=50 {
            cal.observe(0.02, k as f64 / 50.0, 1.0, [0.0; 3], [0.0; 3], &z, &z, 0.0);
        }
        assert!(cal.is_settling() && cal.state == CalibrationState::Running { progress: 0.0 }, "{:?}", cal.state);
        for _ in 0..60 {
            cal.observe(0.02, 1.0, 1.0, [0.0; 3], [0.0; 3], &z, &z, 0.0);
        }
        assert!(!cal.is_settling() && cal.is_running(), "measuring after 1.2 s at one speed: {:?}", cal.state);
        cal.observe(0.02, 0.5, 1.0, [0.0; 3], [0.0; 3], &z, &z, 0.0);
        assert_eq!(cal.state, CalibrationState::Refused(Refusal::ConditionsChanged));
        cal.start();
        cal.interrupt();
        assert_eq!(cal.state, CalibrationState::Refused(Refusal::Interrupted));
    }
}
