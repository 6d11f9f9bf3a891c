//! `config/isochrond.toml`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use isochron::control::Limits;
use serde::{Deserialize, Serialize};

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
    pub mode: String,
    /// `phase_amplitude` (the model) or `dmp` (the rhythmic DMP baseline in `dmp`).
    #[serde(default = "phase_amplitude")]
    pub policy: String,
    /// The DMP file for `policy = "dmp"` (default: `dmp.toml` in the model directory).
    pub dmp: Option<PathBuf>,
    #[serde(default)]
    pub feedback: FeedbackConfig,
    #[serde(default)]
    pub limits: Limits,
    #[serde(default)]
    pub realtime: RealtimeConfig,
    /// Where to write the jitter percentile table and HDR log on shutdown (optional).
    pub report_dir: Option<PathBuf>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeedbackConfig {
    pub enabled: bool,
    /// Continuous-time gain g (1/s); per tick k = 1 − e^{−gΔt}. The paper's per-step gain
    /// 5e-2 at Δt = 50 ms is g = 1.026; the shipped default 1.5 is measured (docs/RESULTS.md).
    pub gain: f64,
    /// Scale per latent as g/ω₀ · [ω, λ] (the baton experiment).
    pub scaled: bool,
    /// Phase feed-forward φ_ff (rad), one per phase (empty: zeros).
    pub phi_ff: Vec<f64>,
}

impl Default for FeedbackConfig {
    fn default() -> Self {
        Self { enabled: true, gain: 1.5, scaled: false, phi_ff: vec![] }
    }
}

/// Optional hardening; each falls back with a warning when not permitted.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the loop thread (1–99; 0: normal scheduling).
    pub fifo_priority: i32,
    /// Pin the loop thread to this CPU.
    pub cpu: Option<usize>,
    /// Lock all pages in memory.
    pub mlockall: bool,
}

fn rate() -> f64 {
    50.0
}
fn realtime() -> String {
    "realtime".into()
}
fn phase_amplitude() -> String {
    "phase_amplitude".into()
}

impl DaemonConfig {
    pub fn dmp_path(&self) -> PathBuf {
        self.dmp.clone().unwrap_or_else(|| self.model.join("dmp.toml"))
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let cfg: DaemonConfig =
            toml::from_str(&text).with_context(|| format!("invalid daemon config {}", path.display()))?;
        cfg.validate().with_context(|| format!("invalid daemon config {}", path.display()))?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        if !(self.rate_hz.is_finite() && (1.0..=1000.0).contains(&self.rate_hz)) {
            bail!("rate_hz must be within 1..1000, got {}", self.rate_hz);
        }
        if self.mode != "realtime" && self.mode != "lockstep" {
            bail!("mode must be realtime or lockstep, not '{}'", self.mode);
        }
        if self.policy != "phase_amplitude" && self.policy != "dmp" {
            bail!("policy must be phase_amplitude or dmp, not '{}'", self.policy);
        }
        let f = &self.feedback;
        if !(f.gain.is_finite() && f.gain >= 0.0 && f.gain <= 1000.0) {
            bail!("feedback.gain must be within 0..1000 (1/s), got {}", f.gain);
        }
        if f.phi_ff.iter().any(|v| !v.is_finite()) {
            bail!("feedback.phi_ff must be finite");
        }
        let l = &self.limits;
        for a in 0..3 {
            if !(l.workspace_min[a].is_finite()
                && l.workspace_max[a].is_finite()
                && l.workspace_min[a] < l.workspace_max[a])
            {
                bail!("limits.workspace_min must be below limits.workspace_max on every axis");
            }
        }
        if !(l.max_joint_speed > 0.0 && l.max_joint_speed.is_finite()) || !(l.stale_after_s > 0.0) {
            bail!("limits.max_joint_speed and limits.stale_after_s must be positive");
        }
        if !(0..=99).contains(&self.realtime.fifo_priority) {
            bail!("realtime.fifo_priority must be within 0..99");
        }
        Ok(())
    }
}
