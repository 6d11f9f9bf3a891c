//! The daemon's config (`config/isochrond.toml`) and the policy it describes. In the library,
//! so that the experiments build exactly the policy the daemon ships.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use tracing::info;

use ipc_types::{Mode, PolicyKind};

use isochron_control::controller::{Controller, LifecycleConfig, Limits, home_orientation};
use isochron_control::feedback::{CalibrationConfig, Gains, Lag, MAX_LAG_S};
use isochron_control::policy::{DmpPolicy, PhaseAmplitudePolicy, Policy, TickParams};
use isochron_model::dmp::Dmp;
use isochron_model::latent::Flow;
use isochron_model::observe::{DEFAULT_ROD_AXIS, Observation, Rod};
use isochron_model::{ModelCard, PhaseAmplitudeModel};

/// The loop rates a config (or `isochrond --rate`) may ask for, Hz.
pub const RATE_HZ: (f64, f64) = (1.0, 1000.0);

/// The daemon's config file (`config/isochrond.toml`), strict: unknown fields are refused.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonConfig {
    /// Model directory (model.toml, encoder.onnx, decoder.onnx), relative to the working directory.
    pub model: PathBuf,
    /// Loop rate, Hz (1 to 1000).
    #[serde(default = "rate")]
    pub rate_hz: f64,
    /// `realtime`: tick on the clock. `lockstep`: tick once per new robot state (with a
    /// lockstep simulator: deterministic experiments).
    #[serde(default = "realtime")]
    pub mode: Mode,
    /// `phase_amplitude` (the model) or `dmp` (the rhythmic DMP baseline in `dmp`).
    #[serde(default = "phase_amplitude")]
    pub policy: PolicyKind,
    /// The DMP file for `policy = "dmp"` (default: `dmp.toml` in the model directory).
    pub dmp: Option<PathBuf>,
    /// The slowest rate (1/s) at which the model's amplitudes decay at run time: slower λ of
    /// the card are raised to it ([`isochron_model::latent::Flow::with_min_decay`]; 0: the flow as
    /// trained).
    #[serde(default = "min_decay_rate")]
    pub min_decay_rate: f64,
    /// `[feedback]`: the interactive feedback and its calibration.
    #[serde(default)]
    pub feedback: FeedbackConfig,
    /// `[limits]`: the controller's safety limits.
    #[serde(default)]
    pub limits: Limits,
    /// `[tool]`: what the robot holds.
    #[serde(default)]
    pub tool: ToolConfig,
    /// `[lifecycle]`: how the controller comes up (holding or running) and what a start
    /// accepts.
    #[serde(default)]
    pub lifecycle: LifecycleConfig,
    /// `[realtime]`: the loop thread's scheduling.
    #[serde(default)]
    pub realtime: RealtimeConfig,
    /// Where to write the jitter percentile table and HDR log on shutdown (optional).
    pub report_dir: Option<PathBuf>,
}

/// `[feedback]` of the daemon config.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeedbackConfig {
    /// Feedback on at start (`isochronctl feedback on|off` changes it at run time).
    pub enabled: bool,
    /// Full continuous-time gain g (1/s), for large residuals (a stall, a push); per tick
    /// k = 1 − e^{−g(ρ)Δt}.
    pub gain: f64,
    /// Scale per latent as g/ω₀ · [ω, λ] (the baton experiment).
    pub scaled: bool,
    /// Phase feed-forward φ_ff (rad), one per phase (empty: zeros), on top of the lag
    /// compensation.
    pub phi_ff: Vec<f64>,
    /// Fraction of g applied to a zero phase residual (1: a constant gain).
    pub nominal_fraction: f64,
    /// Phase residual (rad) at which the gain is half-way between the nominal and the full.
    pub threshold_rad: f64,
    /// Time constant (s) of the low-pass on the phase residual that the schedule reads.
    pub schedule_filter_s: f64,
    /// The residual's tick-to-tick noise (rad) at which the gain is halved (0: no weighting).
    pub noise_rad: f64,
    /// The servo's lag τ (s) by hand; unset: measured by the start-up calibration.
    pub lag_s: Option<f64>,
    /// While the robot is all but at rest, read its phase from its position near the latent's
    /// lagged phase rather than by the encoder (one-phase models that observe the tool's
    /// velocity; see `PhaseAmplitudePolicy::with_rest_reading`).
    pub rest_phase_from_position: bool,
    /// `[feedback.calibration]`: measuring the lag τ.
    pub calibration: CalibrationConfig,
}

impl Default for FeedbackConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            gain: 5.0,
            scaled: false,
            phi_ff: vec![],
            nominal_fraction: 0.015,
            threshold_rad: 0.15,
            schedule_filter_s: 1.0,
            noise_rad: 0.02,
            lag_s: None,
            rest_phase_from_position: true,
            calibration: CalibrationConfig::default(),
        }
    }
}

/// `[tool]` of the daemon config: what the robot holds, for models that observe more than the
/// tool site.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ToolConfig {
    /// The direction from a rod's head (held at the tool site) to its tail, in the tool-site
    /// frame (normalised). Its length comes from the model card.
    pub rod_axis: [f64; 3],
}

impl Default for ToolConfig {
    fn default() -> Self {
        Self { rod_axis: DEFAULT_ROD_AXIS }
    }
}

pub use ipc_types::realtime::RealtimeConfig;

fn rate() -> f64 {
    50.0
}
fn realtime() -> Mode {
    Mode::Realtime
}
fn phase_amplitude() -> PolicyKind {
    PolicyKind::PhaseAmplitude
}
fn min_decay_rate() -> f64 {
    DEFAULT_MIN_DECAY_RATE
}

/// The shipped `min_decay_rate` (1/s), chosen by `isochron-experiments lemniscate` and `tempo`
/// (docs/RESULTS.md, "Feedback that keeps the tempo").
pub const DEFAULT_MIN_DECAY_RATE: f64 = 1.0;
/// The largest `min_decay_rate` (1/s): the fastest amplitude the shipped recipe trains.
pub const MAX_MIN_DECAY_RATE: f64 = 2.0 * std::f64::consts::PI;

impl DaemonConfig {
    /// The DMP file for `policy = "dmp"`: `dmp`, or `dmp.toml` in the model directory.
    pub fn dmp_path(&self) -> PathBuf {
        self.dmp.clone().unwrap_or_else(|| self.model.join("dmp.toml"))
    }

    /// The loop period, ns (the tick's `dt`, which a replay must use bit for bit).
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }

    /// The files the configured policy is built from: the model's card and graphs, and the DMP
    /// file for `policy = "dmp"`.
    pub fn model_files(&self) -> Vec<PathBuf> {
        let mut files: Vec<PathBuf> =
            ["model.toml", "encoder.onnx", "decoder.onnx"].iter().map(|f| self.model.join(f)).collect();
        if self.policy == PolicyKind::Dmp {
            files.push(self.dmp_path());
        }
        files
    }

    /// SHA-256 of [`Self::model_files`], each one's length and bytes in turn, lower-case hex:
    /// the identity of what runs, for a recording's replay.
    pub fn model_sha256(&self) -> Result<String> {
        use sha2::Digest;
        let mut h = sha2::Sha256::new();
        for f in self.model_files() {
            let bytes = std::fs::read(&f).with_context(|| format!("cannot read {}", f.display()))?;
            h.update((bytes.len() as u64).to_le_bytes());
            h.update(&bytes);
        }
        Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
    }

    /// The config as TOML, with the model and DMP paths made absolute so that it loads from any
    /// directory (a recording's manifest).
    pub fn to_toml(&self) -> Result<String> {
        let mut c = self.clone();
        let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        c.model = abs(&c.model);
        c.dmp = c.dmp.as_deref().map(abs);
        toml::to_string(&c).context("cannot write the config as TOML")
    }

    /// Parses and validates a config from TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let cfg: DaemonConfig = toml::from_str(text).with_context(|| format!("invalid daemon config {origin}"))?;
        cfg.validate().with_context(|| format!("invalid daemon config {origin}"))?;
        Ok(cfg)
    }

    /// The built-in defaults, with the model in the current directory (the shipped config's
    /// limits and lifecycle equal them: `the_shipped_config_is_the_built_in_defaults`).
    pub fn built_in() -> Self {
        Self::from_toml("model = \".\"", "(built-in defaults)").expect("the built-in defaults are a valid config")
    }

    /// Reads and validates a config; errors name the file and the field.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let cfg: DaemonConfig =
            toml::from_str(&text).with_context(|| format!("invalid daemon config {}", path.display()))?;
        cfg.validate().with_context(|| format!("invalid daemon config {}", path.display()))?;
        Ok(cfg)
    }

    /// Checks every value that could switch a safety rule off or panic, naming the field and its range.
    pub fn validate(&self) -> Result<()> {
        if !(self.rate_hz.is_finite() && (RATE_HZ.0..=RATE_HZ.1).contains(&self.rate_hz)) {
            bail!("rate_hz must be within {}..{}, got {}", RATE_HZ.0, RATE_HZ.1, self.rate_hz);
        }
        if !(self.min_decay_rate.is_finite() && (0.0..=MAX_MIN_DECAY_RATE).contains(&self.min_decay_rate)) {
            bail!(
                "min_decay_rate must be within [0, {MAX_MIN_DECAY_RATE:.3}] 1/s (0: the model's flow as trained), got {}",
                self.min_decay_rate
            );
        }
        let f = &self.feedback;
        if !isochron_control::feedback::gain_in_range(f.gain) {
            let (lo, hi) = isochron_control::feedback::GAIN_RANGE;
            bail!("feedback.gain must be within [{lo}, {hi}] 1/s, got {}", f.gain);
        }
        if f.phi_ff.iter().any(|v| !v.is_finite()) {
            bail!("feedback.phi_ff must be finite");
        }
        if !(f.nominal_fraction.is_finite() && (0.0..=1.0).contains(&f.nominal_fraction)) {
            bail!("feedback.nominal_fraction must be within [0, 1] (1: a constant gain), got {}", f.nominal_fraction);
        }
        if !(f.threshold_rad.is_finite() && f.threshold_rad > 0.0 && f.threshold_rad <= std::f64::consts::PI) {
            bail!("feedback.threshold_rad must be within (0, π] rad, got {}", f.threshold_rad);
        }
        if !(f.schedule_filter_s.is_finite() && (0.0..=2.0).contains(&f.schedule_filter_s)) {
            bail!("feedback.schedule_filter_s must be within [0, 2] s, got {}", f.schedule_filter_s);
        }
        if !(f.noise_rad.is_finite() && (0.0..=1.0).contains(&f.noise_rad)) {
            bail!("feedback.noise_rad must be within [0, 1] rad (0: no noise weighting), got {}", f.noise_rad);
        }
        if let Some(l) = f.lag_s {
            if !(l.is_finite() && (0.0..=MAX_LAG_S).contains(&l)) {
                bail!("feedback.lag_s must be within [0, {MAX_LAG_S}] s (or left out to calibrate), got {l}");
            }
        }
        f.calibration.validate().map_err(anyhow::Error::msg)?;
        self.limits.validate(1.0 / self.rate_hz).map_err(anyhow::Error::msg)?;
        if let Err(e) = Rod::new(1.0, self.tool.rod_axis) {
            bail!("tool.rod_axis = {:?}: {e}; give the rod's direction in the tool-site frame", self.tool.rod_axis);
        }
        self.realtime.validate(1e6 / self.rate_hz).map_err(|e| anyhow::anyhow!(e))?;
        self.lifecycle.validate().map_err(|e| anyhow::anyhow!(e))?;
        Ok(())
    }
}

impl FeedbackConfig {
    /// The gains this section describes for a model running `flow`: uniform or scaled (by the
    /// rates it runs), scheduled, with φ_ff.
    pub fn gains(&self, flow: &Flow) -> Result<Gains> {
        let mut g = if self.scaled {
            Gains::scaled(self.gain, flow.omega(), flow.lambda())
        } else {
            Gains::uniform(self.gain, flow.latent_dim(), flow.phases())
        }
        .scheduled(self.nominal_fraction, self.threshold_rad, self.schedule_filter_s)
        .noise_weighted(self.noise_rad);
        if !self.phi_ff.is_empty() {
            if self.phi_ff.len() != flow.phases() {
                bail!("feedback.phi_ff has {} values for a model with {} phases", self.phi_ff.len(), flow.phases());
            }
            g.phi_ff = self.phi_ff.clone();
        }
        Ok(g)
    }

    /// The lag set by hand, if any.
    pub fn lag(&self, card: &ModelCard) -> Option<Lag> {
        self.lag_s.map(|tau| Lag::by_hand(tau, card.latent_dim))
    }

    /// The phase-amplitude policy with this feedback: the gains, a lag by hand or the start-up
    /// calibration (a lag given by hand is the operator's choice: no calibration then). Built
    /// through [`DaemonConfig::phase_amplitude`], which sets the model's flow first.
    fn phase_amplitude(&self, model: PhaseAmplitudeModel, obs: Observation) -> Result<PhaseAmplitudePolicy> {
        let card = model.card().clone();
        let gains = self.gains(model.flow())?;
        let mut pa = PhaseAmplitudePolicy::new(model, obs, gains);
        if self.rest_phase_from_position {
            pa = pa.with_rest_reading();
        }
        if let Some(lag) = self.lag(&card) {
            info!("feedback: lag τ = {:.0} ms by hand (feedback.lag_s)", lag.tau * 1e3);
            pa = pa.with_lag(lag).map_err(anyhow::Error::msg)?;
        }
        let at_startup = self.calibration.at_startup && self.lag_s.is_none();
        if at_startup {
            info!(
                "feedback: calibrating the lag at start-up (feedback held off for {} s and until the motion is on \
                 the model's cycle, at most {} s, then {} period(s))",
                self.calibration.settle_s, self.calibration.settle_max_s, self.calibration.periods
            );
        }
        Ok(pa.with_calibration(CalibrationConfig { at_startup, ..self.calibration }))
    }
}

impl DaemonConfig {
    /// The phase-amplitude policy this config describes for `model`: its flow with the decay
    /// floor, and the feedback of `[feedback]`. The daemon and the experiments build it here.
    pub fn phase_amplitude(&self, model: PhaseAmplitudeModel, obs: Observation) -> Result<PhaseAmplitudePolicy> {
        let raised = model.flow().slower_than(self.min_decay_rate);
        if raised > 0 {
            info!(
                "flow: {raised} of the model's {} amplitudes (λ from {:.3} 1/s) decay at {} 1/s (min_decay_rate)",
                model.flow().lambda().len(),
                model.flow().lambda().iter().copied().fold(f64::INFINITY, f64::min),
                self.min_decay_rate
            );
        }
        self.feedback.phase_amplitude(model.with_min_decay(self.min_decay_rate), obs)
    }

    /// The controller this config describes (its policy, observables, limits and lifecycle, the
    /// tool held at the home orientation) and the model's card: the one place a daemon, a replay or a
    /// test builds the daemon's controller.
    pub fn build_controller(&self) -> Result<(Controller, ModelCard)> {
        let (policy, card, obs) = self.build_policy()?;
        Ok((self.controller(policy, obs), card))
    }

    /// The controller isochrond runs `policy` in: this config's limits and lifecycle.
    pub fn controller(&self, policy: Box<dyn Policy>, obs: Observation) -> Controller {
        self.running_controller(policy, obs).with_lifecycle(self.lifecycle.clone())
    }

    /// The controller the experiments run `policy` in: this config's limits, with the motion
    /// running from the first state (their runs start anywhere on a demonstration, not at the
    /// start pose, so no start is asked for).
    pub fn running_controller(&self, policy: Box<dyn Policy>, obs: Observation) -> Controller {
        Controller::new(policy, obs, self.limits.clone(), home_orientation())
    }

    /// The operator's settings at start: the model's speed and size, feedback as configured.
    pub fn initial_params(&self) -> TickParams {
        TickParams { speed: 1.0, scale: 1.0, feedback: self.feedback.enabled }
    }

    /// Loads the model and builds the configured policy alone; returns it with the model's card
    /// and observation layout (see [`Self::build_controller`]).
    pub fn build_policy(&self) -> Result<(Box<dyn Policy>, ModelCard, Observation)> {
        let model = PhaseAmplitudeModel::load(&self.model)
            .with_context(|| format!("cannot load the model in {}", self.model.display()))?;
        let card = model.card().clone();
        let obs = Observation::for_card(&card, self.tool.rod_axis)
            .with_context(|| format!("the observables of {}", self.model.join("model.toml").display()))?;
        let policy: Box<dyn Policy> = if self.policy == PolicyKind::Dmp {
            let path = self.dmp_path();
            let dmp = Dmp::load(&path).with_context(|| format!("policy = \"dmp\" needs {}", path.display()))?;
            if dmp.observables != card.observables {
                bail!("{} observes {:?}, the model {:?}", path.display(), dmp.observables, card.observables);
            }
            info!(
                "policy: rhythmic DMP {} ({} basis functions, ω = {:.4} rad/s)",
                path.display(),
                dmp.centres.len(),
                dmp.omega
            );
            Box::new(DmpPolicy::new(dmp, obs.clone())?)
        } else {
            info!(
                "policy: model {} ({}): P = {}, M = {}, ω = {:?} rad/s",
                card.name,
                self.model.display(),
                card.phases,
                card.latent_dim,
                card.omega
            );
            Box::new(self.phase_amplitude(model, obs.clone())?)
        };
        Ok((policy, card, obs))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> DaemonConfig {
        DaemonConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/isochrond.toml"))
            .expect("the shipped daemon config loads")
    }

    /// The experiments' closed loop runs `Limits::default()`: the shipped limits, as long as
    /// this holds.
    #[test]
    fn the_shipped_config_is_the_built_in_defaults() {
        assert_eq!(shipped().limits, Limits::default());
        assert_eq!(shipped().lifecycle, LifecycleConfig::default());
    }

    #[test]
    fn the_shipped_config_is_the_documented_feedback() {
        let f = shipped().feedback;
        assert_eq!((f.gain, f.nominal_fraction, f.threshold_rad), (5.0, 0.015, 0.15));
        assert_eq!((f.schedule_filter_s, f.noise_rad, f.lag_s), (1.0, 0.02, None));
        assert!(f.calibration.at_startup && f.calibration.harmonics == 4);
        // The built-in defaults are the shipped ones, so a config without [feedback] behaves
        // the same.
        let d = FeedbackConfig::default();
        assert_eq!((d.gain, d.nominal_fraction, d.threshold_rad, d.noise_rad), (5.0, 0.015, 0.15, 0.02));
    }

    #[test]
    fn values_that_would_switch_a_safety_rule_off_are_refused_with_their_range() {
        let edits: [(fn(&mut DaemonConfig), &str); 14] = [
            (
                |c| c.lifecycle.max_start_distance_rad = 0.0,
                "lifecycle.max_start_distance_rad must be within (0, 1] rad",
            ),
            (|c| c.lifecycle.stop_s = f64::NAN, "lifecycle.stop_s must be within [0, 2] s"),
            (|c| c.lifecycle.start_pose[1] = 9.0, "lifecycle.start_pose: shoulder_lift = 9 rad is outside"),
            (|c| c.limits.stale_after_s = 1e6, "limits.stale_after_s must be within [0.02, 1]"),
            (|c| c.limits.stale_after_s = 0.001, "limits.stale_after_s"),
            (|c| c.limits.max_joint_speed = 10.0, "limits.max_joint_speed must be within (0, 3.1416]"),
            (|c| c.limits.max_target_lead_rad = 0.0, "limits.max_target_lead_rad"),
            (|c| c.limits.max_tool_lead_m = f64::NAN, "limits.max_tool_lead_m must be within (0, 1] m"),
            (|c| c.limits.max_tool_lead_s = -0.1, "limits.max_tool_lead_s must be within [0, 2] s"),
            (|c| c.limits.resume_ramp_s = 11.0, "limits.resume_ramp_s must be within [0, 10] s"),
            (|c| c.limits.max_rod_tilt_deg = 120.0, "limits.max_rod_tilt_deg must be within (0, 90] degrees"),
            (|c| c.tool.rod_axis = [0.0; 3], "tool.rod_axis = [0.0, 0.0, 0.0]: the rod is unusable"),
            (
                |c| c.realtime.cpu = Some(ipc_types::realtime::Cpu::Number(1024)),
                "realtime.cpu must be a CPU of this machine",
            ),
            (|c| c.realtime.fifo_priority = 100, "realtime.fifo_priority"),
        ];
        for (edit, want) in edits {
            let mut c = shipped();
            edit(&mut c);
            let err = c.validate().expect_err(want).to_string();
            assert!(err.contains(want), "{want}: {err}");
        }
    }

    #[test]
    fn the_shipped_policy_runs_its_amplitudes_at_the_decay_floor_and_the_card_keeps_the_trained_rates() {
        let mut c = shipped();
        assert_eq!(c.min_decay_rate, DEFAULT_MIN_DECAY_RATE);
        let without: DaemonConfig = toml::from_str("model = \"m\"").unwrap();
        assert_eq!(without.min_decay_rate, DEFAULT_MIN_DECAY_RATE, "a config without the key runs the shipped floor");
        c.model = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(&c.model);
        let model = PhaseAmplitudeModel::load(&c.model).unwrap();
        let trained = model.card().lambda.clone();
        assert!(trained[0] < 0.05, "the shipped model's slowest amplitude: {}", trained[0]);
        let obs = Observation::for_card(model.card(), DEFAULT_ROD_AXIS).unwrap();
        let policy = c.phase_amplitude(model, obs).unwrap();
        let running = policy.model().flow().lambda();
        assert_eq!(policy.model().card().lambda, trained);
        for (r, t) in running.iter().zip(&trained) {
            assert_eq!(*r, t.max(c.min_decay_rate));
        }
        c.min_decay_rate = 0.0;
        let model = PhaseAmplitudeModel::load(&c.model).unwrap();
        let obs = Observation::for_card(model.card(), DEFAULT_ROD_AXIS).unwrap();
        assert_eq!(c.phase_amplitude(model, obs).unwrap().model().flow().lambda(), &trained[..]);
        for bad in [-0.1, f64::NAN, 7.0] {
            c.min_decay_rate = bad;
            let err = c.validate().unwrap_err().to_string();
            assert!(err.contains("min_decay_rate must be within [0, 6.283] 1/s"), "{err}");
        }
    }

    #[test]
    fn modes_and_policies_are_read_by_name_and_unknown_ones_list_the_known() {
        let text =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/isochrond.toml")).unwrap();
        let parse = |mode: &str, policy: &str| {
            let t = text
                .replace("mode = \"realtime\"", &format!("mode = \"{mode}\""))
                .replace("policy = \"phase_amplitude\"", &format!("policy = \"{policy}\""));
            toml::from_str::<DaemonConfig>(&t)
        };
        let c = parse("lockstep", "dmp").unwrap();
        assert_eq!((c.mode, c.policy), (Mode::Lockstep, PolicyKind::Dmp));
        let err = parse("realtime", "phase-amplitude").unwrap_err().to_string();
        assert!(err.contains("phase_amplitude") && err.contains("dmp"), "{err}");
    }

    #[test]
    fn feedback_values_out_of_range_name_their_field() {
        let edits: [(fn(&mut DaemonConfig), &str); 9] = [
            (|c| c.feedback.gain = 150.0, "feedback.gain must be within [0, 100] 1/s, got 150"),
            (|c| c.feedback.nominal_fraction = 1.5, "feedback.nominal_fraction"),
            (|c| c.feedback.threshold_rad = 0.0, "feedback.threshold_rad"),
            (|c| c.feedback.schedule_filter_s = f64::NAN, "feedback.schedule_filter_s"),
            (|c| c.feedback.noise_rad = -0.1, "feedback.noise_rad"),
            (|c| c.feedback.lag_s = Some(3.0), "feedback.lag_s"),
            (|c| c.feedback.calibration.periods = 0.0, "feedback.calibration.periods"),
            (|c| c.feedback.calibration.harmonics = 99, "feedback.calibration.harmonics"),
            (|c| c.feedback.calibration.settle_max_s = 0.5, "feedback.calibration.settle_max_s"),
        ];
        for (edit, field) in edits {
            let mut c = shipped();
            edit(&mut c);
            let err = c.validate().expect_err(field).to_string();
            assert!(err.contains(field), "{field}: {err}");
        }
    }

    #[test]
    fn the_shipped_baton_config_runs_the_rod_model_and_a_rod_card_needs_its_length() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut c = DaemonConfig::load(&dir.join("config/isochrond-baton.toml")).expect("the baton config loads");
        c.model = dir.join(&c.model);
        let (_, card, obs) = c.build_policy().expect("the baton policy builds");
        let rod = obs.rod.expect("the baton model observes a rod");
        assert_eq!((card.phases, card.latent_dim, obs.len()), (2, 32, 12));
        assert!((rod.length_m - 0.35).abs() < 1e-3, "{rod:?}");
        // The card's rod length is what makes its tail observables usable.
        let mut card = card;
        card.rod_length_m = None;
        let err = Observation::for_card(&card, c.tool.rod_axis).unwrap_err().to_string();
        assert!(err.contains("rod_length_m"), "{err}");
    }

    fn home_state() -> ipc_types::RobotState {
        let q = ur5e::JointVec::from(ur5e::HOME);
        let p = ur5e::tool_pose(&q).translation.vector;
        ipc_types::RobotState { q: ur5e::HOME, tool_pos: [p.x, p.y, p.z], ..Default::default() }
    }

    /// The shipped policy (lag by hand, so no calibration window) on a robot at home, holding or
    /// started on the first state.
    fn shipped_controller(initial: ipc_types::Lifecycle) -> Controller {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut cfg = DaemonConfig::load(&dir.join("config/isochrond.toml")).unwrap();
        cfg.model = dir.join(&cfg.model);
        cfg.feedback.lag_s = Some(0.2);
        cfg.lifecycle.initial = initial;
        cfg.build_controller().unwrap().0
    }

    #[test]
    fn a_tick_allocates_nothing_besides_tracts_op_outputs() {
        let s = home_state();
        let p = TickParams::default();
        let mut held = shipped_controller(ipc_types::Lifecycle::Holding);
        held.tick(Some(&s), 0.0, 0.02, &p);
        let (_, holding) = crate::alloc_count::count(|| {
            for _ in 0..1000 {
                held.tick(Some(&s), 0.0, 0.02, &p);
            }
        });
        assert_eq!((holding, held.lifecycle()), (0, ipc_types::Lifecycle::Holding), "a held tick allocates nothing");
        let mut c = shipped_controller(ipc_types::Lifecycle::Running);
        for _ in 0..50 {
            c.tick(Some(&s), 0.0, 0.02, &p);
        }
        let (out, in_ticks) = crate::alloc_count::count(|| {
            let mut out = c.tick(Some(&s), 0.0, 0.02, &p);
            for _ in 1..1000 {
                out = c.tick(Some(&s), 0.0, 0.02, &p);
            }
            out
        });
        assert!(out.send, "{out:?}");
        // What tract allocates for the same 1000 encodes and decodes: each op's output tensor.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/lemniscate");
        let mut model = isochron_model::PhaseAmplitudeModel::load(&dir).unwrap();
        let (n, m) = (model.card().n_obs(), model.card().latent_dim);
        let (x, mut z, mut back) = (model.card().normalisation.mean.clone(), vec![0.0; m], vec![0.0; n]);
        for _ in 0..3 {
            model.encode_into(&x, &mut z).unwrap();
            model.decode_into(&z, &mut back).unwrap();
        }
        let (_, in_graphs) = crate::alloc_count::count(|| {
            for _ in 0..1000 {
                model.encode_into(&x, &mut z).unwrap();
                model.decode_into(&z, &mut back).unwrap();
            }
        });
        eprintln!("allocations per tick: {} (tract's op outputs: {})", in_ticks / 1000, in_graphs / 1000);
        assert_eq!(in_ticks, in_graphs, "the controller's own code allocates in the tick");
    }
}
