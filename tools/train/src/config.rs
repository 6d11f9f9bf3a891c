//! The training config (`config/train/*.toml`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::systems::{Protocol, System};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Model name, written into the card.
    pub name: String,
    #[serde(default)]
    pub seed: u64,
    pub data: DataConfig,
    pub model: ModelConfig,
    #[serde(default)]
    pub estimation: EstimationConfig,
    pub train: TrainParams,
    #[serde(default)]
    pub verdict: VerdictConfig,
}

/// How the verdict judges the trained model (`[verdict]`).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerdictConfig {
    /// The daemon config the closed loop runs the model in, relative to this file (default:
    /// config/isochrond.toml where it exists); `--daemon-config` overrides it. A rod's model
    /// needs one with `[tool] rod_axis` and a start pose holding the rod as its takes begin.
    pub daemon_config: Option<PathBuf>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// A built-in generator (`limit_cycle`, `stuart_landau`, `rossler`) ...
    pub system: Option<SystemKind>,
    /// Limit-cycle parameters α and ω (rad/s); defaults 1 and 2.
    pub alpha: Option<f64>,
    pub omega: Option<f64>,
    /// ... or CSV files, relative to the config file.
    #[serde(default)]
    pub csv: Vec<PathBuf>,
    /// ... or takes recorded on the robot, relative to the config file, one take each
    /// ([`crate::takes`]): isochron MCAP recordings (`isochronctl teach`, `record`) or ROS 2
    /// bags in MCAP (`/joint_states` of the UR's six joints; the `.mcap` or the bag's
    /// directory): the tool's position and velocity resampled to `dt`.
    #[serde(default)]
    pub recordings: Vec<PathBuf>,
    /// Takes: the rest before and after the motion is trimmed (tool speed at most this, m/s;
    /// default 0.01).
    pub trim_speed: Option<f64>,
    /// Takes: split each into starts of this length (s), one every `start_every` s (default:
    /// the length); without it each take is one trajectory.
    pub start_length: Option<f64>,
    pub start_every: Option<f64>,
    pub observables: Option<Vec<String>>,
    pub time_column: Option<String>,
    pub trajectory_column: Option<String>,
    /// Δt (s) for CSV without a time column, or for a generator (default: its reference Δt).
    pub dt: Option<f64>,
    /// Generator: number of trajectories and samples per trajectory (default: reference).
    pub trajectories: Option<usize>,
    pub steps: Option<usize>,
    /// Generator seed (default: the config's seed, so data and initial weights move together).
    pub seed: Option<u64>,
    /// Fraction of trajectories (the first ones) used for training; the rest are held out.
    #[serde(default = "half")]
    pub train_fraction: f64,
}

/// The built-in generators by name.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SystemKind {
    LimitCycle,
    StuartLandau,
    Rossler,
}

impl DataConfig {
    /// The generator this config names, with its parameters.
    pub fn generator(&self) -> Option<System> {
        self.system.map(|k| match k {
            SystemKind::LimitCycle => {
                System::LimitCycle { alpha: self.alpha.unwrap_or(1.0), omega: self.omega.unwrap_or(2.0) }
            }
            SystemKind::StuartLandau => System::StuartLandau,
            SystemKind::Rossler => System::Rossler,
        })
    }

    /// The generator and its protocol: the reference's, with this config's `trajectories`,
    /// `steps` and `dt` where set. None for CSV data.
    pub fn generated(&self) -> Option<(System, Protocol)> {
        let system = self.generator()?;
        let r = system.reference_protocol();
        let p = Protocol {
            trajectories: self.trajectories.unwrap_or(r.trajectories),
            steps: self.steps.unwrap_or(r.steps),
            dt: self.dt.unwrap_or(r.dt),
        };
        Some((system, p))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub phases: usize,
    pub latent_dim: usize,
    pub hidden: Vec<usize>,
    /// Normalise observables by their training mean/std (inside the exported graph).
    #[serde(default = "yes")]
    pub normalise: bool,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimationConfig {
    /// Override the estimated characteristic frequencies, rad/s.
    pub omega: Option<Vec<f64>>,
    /// Override the estimated λ range, rad/s.
    pub lambda_range: Option<[f64; 2]>,
}

/// Which of the six loss terms are on (all by default; the ablation turns some off).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossSwitches {
    #[serde(default = "yes")]
    pub rec: bool,
    #[serde(default = "yes")]
    pub enc: bool,
    #[serde(default = "yes")]
    pub dec: bool,
    #[serde(default = "yes")]
    pub lat: bool,
    #[serde(default = "yes")]
    pub rec_diff: bool,
    #[serde(default = "yes")]
    pub dec_diff: bool,
}

impl Default for LossSwitches {
    fn default() -> Self {
        Self { rec: true, enc: true, dec: true, lat: true, rec_diff: true, dec_diff: true }
    }
}

impl LossSwitches {
    /// Parses "all" or a list of terms to switch off, e.g. "-rec,-rec_diff".
    pub fn without(terms: &[&str]) -> Result<Self> {
        let mut s = Self::default();
        for t in terms {
            match *t {
                "rec" => s.rec = false,
                "enc" => s.enc = false,
                "dec" => s.dec = false,
                "lat" => s.lat = false,
                "rec_diff" => s.rec_diff = false,
                "dec_diff" => s.dec_diff = false,
                other => {
                    bail!("unknown loss term '{other}' (rec, enc, dec, lat, rec_diff, dec_diff)")
                }
            }
        }
        s.check()?;
        Ok(s)
    }

    /// The switches in the order of `loss::Terms::NAMES`.
    pub fn flags(&self) -> [bool; 6] {
        [self.rec, self.enc, self.dec, self.lat, self.rec_diff, self.dec_diff]
    }

    /// At least one term must be on: a loss of nothing trains nothing.
    pub fn check(&self) -> Result<()> {
        if !self.flags().contains(&true) {
            bail!("train.losses: every term is off; keep at least one of rec, enc, dec, lat, rec_diff, dec_diff");
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainParams {
    pub iterations: usize,
    /// Trajectory windows per batch, sampled with replacement.
    #[serde(default = "batch")]
    pub batch: usize,
    /// Window length in samples.
    pub horizon: usize,
    #[serde(default = "lr")]
    pub lr: f64,
    /// Final learning rate of a cosine decay (equal to `lr` for a constant rate).
    pub lr_final: Option<f64>,
    pub gamma: f64,
    /// Intensity κ of the filtering terms (the reference keeps sigmoid(0) = 0.5).
    #[serde(default = "kappa")]
    pub kappa: f64,
    /// Scale of the Laplace latent noise ε.
    #[serde(default = "noise")]
    pub noise: f64,
    #[serde(default = "eps")]
    pub adam_epsilon: f64,
    #[serde(default)]
    pub losses: LossSwitches,
    /// How training windows are cut from the trajectories (default `random`).
    #[serde(default)]
    pub windows: Windows,
    /// Held-out rollout length for evaluation (default: the horizon).
    pub eval_steps: Option<usize>,
    /// Evaluate the held-out RMSE every this many iterations (0: only at the end).
    #[serde(default)]
    pub eval_every: usize,
    /// After this many iterations, read the decoded cycle back (one-phase models) and restart
    /// with the next seed if the encoder reads any of it more than a quarter turn off, the
    /// early sign of a training that fails (0, the default: never; a run cut shorter by
    /// `--iters` is not checked; docs/RESULTS.md, "The phase anchor").
    #[serde(default)]
    pub restart_check: usize,
    /// At most this many restarts; the last seed then trains to the end whatever it reads.
    #[serde(default = "max_restarts")]
    pub max_restarts: usize,
    /// The phase anchor (one-phase models, [`crate::anchor`]): the encoder's phase head fitted
    /// to the phase the demonstrations themselves show. Off unless a config asks.
    pub anchor: Option<AnchorParams>,
}

/// `[train.anchor]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorParams {
    /// Steps of the anchor term alone (at `lr`) before the six losses start: training starts
    /// from an encoder whose phase covers the circle as the data does.
    #[serde(default)]
    pub pretrain: usize,
    /// The term's weight beside the six losses, every step (0: the anchored start only).
    #[serde(default)]
    pub weight: f64,
    /// Anchored samples drawn per step.
    #[serde(default = "anchor_samples")]
    pub samples: usize,
    /// The share of them drawn from the runs' first periods (their resting starts and the
    /// transients from them), the rest from every sample: a few hundred starts among tens of
    /// thousands of samples would otherwise hardly count.
    #[serde(default = "half")]
    pub start_share: f64,
}

impl AnchorParams {
    fn check(&self, phases: usize) -> Result<()> {
        if phases != 1 {
            bail!("train.anchor reads one phase from the data; this model has {phases} (remove [train.anchor])");
        }
        if !(self.weight.is_finite() && self.weight >= 0.0) {
            bail!("train.anchor.weight must be a finite number ≥ 0, got {}", self.weight);
        }
        if self.samples == 0 {
            bail!("train.anchor.samples must be ≥ 1");
        }
        if !(0.0..=1.0).contains(&self.start_share) {
            bail!("train.anchor.start_share must be in [0, 1], got {}", self.start_share);
        }
        if self.pretrain == 0 && self.weight == 0.0 {
            bail!("train.anchor does nothing with pretrain = 0 and weight = 0: set one, or remove [train.anchor]");
        }
        Ok(())
    }
}

impl TrainParams {
    /// The held-out rollout's length: `eval_steps`, or the horizon.
    pub fn eval_horizon(&self) -> usize {
        self.eval_steps.unwrap_or(self.horizon)
    }
}

/// Where a training window of `horizon` samples starts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Windows {
    /// Anywhere (uniform start): every sample is equally likely to be in a window, so a
    /// trajectory's first samples (its transient) are rarely at a window's start.
    #[default]
    Random,
    /// At 0, H, 2H, … (the reference's split of each trajectory into horizon-long chunks): a
    /// trajectory's start begins one window in every len/H.
    Split,
}

fn half() -> f64 {
    0.5
}
fn yes() -> bool {
    true
}
fn batch() -> usize {
    255
}
fn lr() -> f64 {
    1e-3
}
fn kappa() -> f64 {
    0.5
}
fn noise() -> f64 {
    1e-5
}
fn eps() -> f64 {
    1e-8
}
fn max_restarts() -> usize {
    4
}
fn anchor_samples() -> usize {
    1024
}

impl TrainConfig {
    pub fn load(path: &Path) -> Result<(Self, String)> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read config {}", path.display()))?;
        let mut cfg: TrainConfig =
            toml::from_str(&text).with_context(|| format!("invalid config {}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        for p in cfg.data.csv.iter_mut().chain(cfg.data.recordings.iter_mut()).chain(cfg.verdict.daemon_config.as_mut())
        {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        cfg.validate().with_context(|| format!("invalid config {}", path.display()))?;
        Ok((cfg, text))
    }

    pub fn validate(&self) -> Result<()> {
        let m = &self.model;
        if m.phases == 0 || m.latent_dim < m.phases {
            bail!("model: need 1 ≤ phases ≤ latent_dim, got phases = {}, latent_dim = {}", m.phases, m.latent_dim);
        }
        if m.hidden.is_empty() || m.hidden.contains(&0) {
            bail!("model.hidden must list positive layer widths");
        }
        let d = &self.data;
        let sources = [d.system.is_some(), !d.csv.is_empty(), !d.recordings.is_empty()];
        if sources.iter().filter(|&&s| s).count() != 1 {
            bail!("data: give exactly one of `system`, `csv` or `recordings`");
        }
        if !d.recordings.is_empty() {
            if !d.dt.is_some_and(|dt| dt > 0.0 && dt.is_finite()) {
                bail!("data.dt: recordings are resampled to it; give the model's Δt, e.g. dt = 0.05");
            }
            if d.observables.is_some() || d.time_column.is_some() || d.trajectory_column.is_some() {
                bail!(
                    "data: recordings give x, y, z, vx, vy, vz on the robot's clock; `observables`, `time_column` and `trajectory_column` are for CSV"
                );
            }
            if !d.trim_speed.is_none_or(|v| v >= 0.0 && v.is_finite()) {
                bail!("data.trim_speed must be a speed ≥ 0 m/s");
            }
            if !d.start_length.is_none_or(|v| v > 0.0 && v.is_finite())
                || !d.start_every.is_none_or(|v| v > 0.0 && v.is_finite())
            {
                bail!("data.start_length and data.start_every must be positive durations, s");
            }
        } else if d.trim_speed.is_some() || d.start_length.is_some() || d.start_every.is_some() {
            bail!("data: trim_speed, start_length and start_every apply to `recordings` only");
        }
        let t = &self.train;
        if !(0.0 < t.gamma && t.gamma < 1.0) {
            bail!("train.gamma must be in (0, 1), got {}", t.gamma);
        }
        if t.horizon < 2 || t.batch == 0 {
            bail!("train.horizon must be ≥ 2 and train.batch ≥ 1");
        }
        if !(0.0..=1.0).contains(&t.kappa) {
            bail!("train.kappa must be in [0, 1]");
        }
        if t.restart_check >= t.iterations && t.restart_check > 0 {
            bail!(
                "train.restart_check ({}) must come before the end of the run (iterations = {}); 0 turns it off",
                t.restart_check,
                t.iterations
            );
        }
        if let Some(w) = &self.estimation.omega {
            if w.len() != m.phases || w.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                bail!("estimation.omega needs {} positive values (rad/s)", m.phases);
            }
        }
        if let Some([lo, hi]) = self.estimation.lambda_range {
            if !(lo > 0.0 && hi >= lo && hi.is_finite()) {
                bail!("estimation.lambda_range must be 0 < min ≤ max, got [{lo}, {hi}]");
            }
        }
        if !(0.0 < self.data.train_fraction && self.data.train_fraction < 1.0) {
            bail!("data.train_fraction must be in (0, 1)");
        }
        self.train.losses.check()?;
        if let Some(a) = &self.train.anchor {
            a.check(m.phases)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_loss_with_every_term_off_is_refused() {
        let all = ["rec", "enc", "dec", "lat", "rec_diff", "dec_diff"];
        let err = LossSwitches::without(&all).unwrap_err().to_string();
        assert!(err.contains("keep at least one"), "{err}");
        assert!(LossSwitches::without(&all[1..]).is_ok(), "one term left is a loss");
    }

    #[test]
    fn a_restart_check_after_the_end_of_the_run_is_refused() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/train/limit_cycle_ci.toml");
        let (mut cfg, _) = TrainConfig::load(&path).expect("the shipped config");
        assert_eq!(cfg.train.restart_check, 0, "off unless a config asks");
        cfg.train.restart_check = cfg.train.iterations;
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("train.restart_check") && err.contains("0 turns it off"), "{err}");
        cfg.train.restart_check = cfg.train.iterations - 1;
        assert!(cfg.validate().is_ok());
    }

    #[test]
    fn a_phase_anchor_that_cannot_work_or_does_nothing_is_refused_with_the_field() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/train/lemniscate_transients.toml");
        let (cfg, _) = TrainConfig::load(&path).expect("the shipped config");
        let a = cfg.train.anchor.expect("the shipped recipe anchors the phase");
        let with = |f: &dyn Fn(&mut TrainConfig)| {
            let mut c = cfg.clone();
            f(&mut c);
            c.validate().err().map(|e| e.to_string())
        };
        assert_eq!(with(&|_| {}), None);
        let torus = with(&|c| {
            c.model.phases = 2;
        });
        assert!(torus.as_deref().is_some_and(|e| e.contains("train.anchor") && e.contains("has 2")), "{torus:?}");
        for (bad, field) in [
            (AnchorParams { weight: f64::NAN, ..a }, "train.anchor.weight"),
            (AnchorParams { weight: -1.0, ..a }, "train.anchor.weight"),
            (AnchorParams { samples: 0, ..a }, "train.anchor.samples"),
            (AnchorParams { start_share: 1.5, ..a }, "train.anchor.start_share"),
            (AnchorParams { pretrain: 0, weight: 0.0, ..a }, "does nothing"),
        ] {
            let err = with(&|c| c.train.anchor = Some(bad));
            assert!(err.as_deref().is_some_and(|e| e.contains(field)), "{bad:?}: {err:?}");
        }
        let unknown = toml::from_str::<AnchorParams>("pretrain = 5\nwieght = 1.0").unwrap_err().to_string();
        assert!(unknown.contains("wieght"), "{unknown}");
    }
}
