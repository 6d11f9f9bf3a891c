//! The model card, `model.toml`: everything needed, beside `encoder.onnx` and `decoder.onnx`,
//! to run an exported model with any ONNX runtime: z(t) = flow(h(x₀), t), x̂ = ζ(z(t)).
//!
//! The top-level keys (`observables`, `dt`, `phases`, `latent_dim`, `omega`, `lambda`) are the
//! contract; the tables below them record how the model was made.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::latent::phase::Cycle;
use crate::latent::{Flow, FlowError};

/// Version of the card format written by this crate.
pub const CARD_FORMAT: u32 = 1;

/// Why a model card was refused; each names the file.
#[derive(Debug, Error)]
pub enum CardError {
    /// The file could not be read.
    // The causes are part of the message, not `source()`s: a chain printed whole (anyhow's
    // `{:#}`) would say them twice ("No such file or directory (os error 2): No such file or
    // directory (os error 2)").
    #[error("cannot read model card {path}: {error}")]
    Io {
        /// The card's path.
        path: String,
        /// The read error.
        error: std::io::Error,
    },
    /// Not TOML of a model card (a missing or unknown field, a wrong type).
    #[error("model card {path} is not valid TOML for a model card: {error}")]
    Parse {
        /// The card's path.
        path: String,
        /// The parser's error, with the field.
        error: Box<toml::de::Error>,
    },
    /// Well-formed but inconsistent (counts, rates, normalisation, phase scales).
    #[error("model card {path}: {reason}")]
    Invalid {
        /// The card's path.
        path: String,
        /// What is wrong, naming the field.
        reason: String,
    },
}

/// Per-observable affine normalisation, applied inside the exported graphs:
/// x_n = (x − mean) / std. Recorded so that a reader knows the scale the losses saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// Mean of each observable (also the centre reshape scales about).
    pub mean: Vec<f64>,
    /// Standard deviation of each observable.
    pub std: Vec<f64>,
}

/// The network shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Network {
    /// Hidden layer widths of both MLPs, e.g. [512, 512].
    pub hidden: Vec<usize>,
    /// Learned phase scale s of the encoder head (φ = s·atan2(b, a)).
    pub encoder_phase_scale: f64,
    /// Learned phase scale s′ of the decoder features (cos s′φ, sin s′φ).
    pub decoder_phase_scale: f64,
    /// ONNX opset the graphs were written with.
    pub opset: i64,
}

/// How ω and λ were chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Estimation {
    /// Frequencies (Hz) found by autocorrelation, one per phase.
    pub autocorr_hz: Vec<f64>,
    /// The same rhythms at their peaks of the fine spectrum: the estimate ω was taken from
    /// (cards written before it existed leave it empty).
    #[serde(default)]
    pub refined_hz: Vec<f64>,
    /// Frequencies (Hz) of the FFT peaks, one per phase, as the cross-check.
    pub fft_hz: Vec<f64>,
    /// λ range (rad/s) suggested by the FFT spectrum.
    pub fft_lambda_range: Vec<f64>,
    /// `estimated`, or `config` when the training config overrode the estimate.
    pub omega_source: String,
    /// The same for λ.
    pub lambda_source: String,
}

/// Provenance and results of training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Training {
    /// The training config, verbatim.
    pub config: String,
    /// The training seed.
    pub seed: u64,
    /// Optimiser steps.
    pub iterations: usize,
    /// Discount γ of the losses.
    pub gamma: f64,
    /// Window length H, steps.
    pub horizon: usize,
    /// SHA-256 of the training data (f64 little-endian, trajectory by trajectory).
    pub data_hash: String,
    /// Trajectories trained on.
    pub train_trajectories: usize,
    /// Trajectories held out.
    pub test_trajectories: usize,
    /// Loss terms at the end of training (mean over the last iterations).
    pub final_losses: BTreeMap<String, f64>,
    /// Open-loop rollout RMSE on the held-out trajectories, physical units.
    pub heldout_rmse: f64,
    /// Training wall time, s.
    pub wall_seconds: f64,
}

/// `model.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    /// Card format version (`CARD_FORMAT`).
    pub format: u32,
    /// The model's name.
    pub name: String,
    /// Observable names, in the column order of `x`.
    pub observables: Vec<String>,
    /// Sampling interval of the data, seconds.
    pub dt: f64,
    /// Number of phases P.
    pub phases: usize,
    /// Latent dimension M (phases plus amplitudes).
    pub latent_dim: usize,
    /// Characteristic frequencies, rad/s, P values.
    pub omega: Vec<f64>,
    /// Characteristic exponents, rad/s, M − P values.
    pub lambda: Vec<f64>,
    /// The encoder's ONNX file, relative to the card.
    pub encoder: String,
    /// The decoder's ONNX file, relative to the card.
    pub decoder: String,
    /// For observables of a rod's head and tail: its length (m), the mean head–tail distance
    /// of the training data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rod_length_m: Option<f64>,
    /// How observations were normalised for training.
    pub normalisation: Normalisation,
    /// The network's shape and learned phase scales.
    pub network: Network,
    /// How ω and λ were estimated.
    #[serde(default)]
    pub estimation: Estimation,
    /// How the model was trained.
    #[serde(default)]
    pub training: Training,
}

/// How far the learned phase scales may be from 1 (see [`ModelCard::validate`]).
pub const PHASE_SCALE_TOLERANCE: f64 = 0.05;

impl ModelCard {
    /// Number of observables.
    pub fn n_obs(&self) -> usize {
        self.observables.len()
    }

    /// The latent flow this card describes.
    pub fn flow(&self) -> Result<Flow, FlowError> {
        Flow::new(self.omega.clone(), self.lambda.clone())
    }

    /// The phase cycle of the learned phase scales: how latent and encoded phases compare.
    pub fn cycle(&self) -> Cycle {
        Cycle { s_enc: self.network.encoder_phase_scale, s_dec: self.network.decoder_phase_scale }
    }

    /// Reads and validates a card.
    pub fn load(path: &Path) -> Result<Self, CardError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|error| CardError::Io { path: p.clone(), error })?;
        Self::parse(&text, &p)
    }

    /// Parses and validates a card; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, CardError> {
        let card: ModelCard =
            toml::from_str(text).map_err(|e| CardError::Parse { path: origin.to_string(), error: Box::new(e) })?;
        card.validate().map_err(|reason| CardError::Invalid { path: origin.to_string(), reason })?;
        Ok(card)
    }

    /// The card as `model.toml` text.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a model card always serialises")
    }

    /// Internal consistency: counts agree, rates are finite, the normalisation is usable.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != CARD_FORMAT {
            return Err(format!("format {} is not supported (expected {CARD_FORMAT})", self.format));
        }
        let n = self.observables.len();
        if n == 0 {
            return Err("no observables".into());
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(format!("dt must be a positive number of seconds, got {}", self.dt));
        }
        if self.phases == 0 || self.phases > self.latent_dim {
            return Err(format!("phases = {} must be between 1 and latent_dim = {}", self.phases, self.latent_dim));
        }
        if self.omega.len() != self.phases {
            return Err(format!("omega has {} values, phases = {}", self.omega.len(), self.phases));
        }
        if self.lambda.len() != self.latent_dim - self.phases {
            return Err(format!(
                "lambda has {} values, latent_dim − phases = {}",
                self.lambda.len(),
                self.latent_dim - self.phases
            ));
        }
        self.flow().map_err(|e| e.to_string())?;
        let norm = &self.normalisation;
        if norm.mean.len() != n || norm.std.len() != n {
            return Err(format!(
                "normalisation has {} means and {} stds for {n} observables",
                norm.mean.len(),
                norm.std.len()
            ));
        }
        if norm.mean.iter().any(|v| !v.is_finite()) || norm.std.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err("normalisation means must be finite and stds positive".into());
        }
        if let Some(l) = self.rod_length_m
            && !(l.is_finite() && l > 0.0)
        {
            return Err(format!("rod_length_m = {l} must be a positive length in metres"));
        }
        if self.encoder.is_empty() || self.decoder.is_empty() {
            return Err("encoder and decoder file names must be given".into());
        }
        // One cycle is 2π of latent phase (ω = 2π/T). The decoder's input is wrapped with its own
        // period 2π/s′, which is exact; but the encoder's s·atan2 covers 2πs per cycle, so at
        // its branch cut h(x) jumps by 2π(s − 1) against the circle the feedback compares on.
        // Trained models have |s − 1| < 0.002 (0.013 after 30 iterations); a scale far from 1
        // is a model that has not learned its cycle.
        for (field, v) in [
            ("network.encoder_phase_scale", self.network.encoder_phase_scale),
            ("network.decoder_phase_scale", self.network.decoder_phase_scale),
        ] {
            if !(v.is_finite() && (v - 1.0).abs() <= PHASE_SCALE_TOLERANCE) {
                return Err(format!(
                    "{field} = {v} is more than {PHASE_SCALE_TOLERANCE} from 1: one cycle of the latent phase (2π, from \
                     ω) would not be one cycle of the network's; train longer or with another seed (trainings usually \
                     stay within 0.002, but a seed can fail: two lemniscate trainings ended at 0.926 and 0.946)"
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn sample_card() -> ModelCard {
        ModelCard {
            format: CARD_FORMAT,
            name: "test".into(),
            observables: vec!["x1".into(), "x2".into()],
            dt: 0.01,
            phases: 1,
            latent_dim: 3,
            omega: vec![2.0],
            lambda: vec![1.0, 2.0],
            encoder: "encoder.onnx".into(),
            decoder: "decoder.onnx".into(),
            rod_length_m: None,
            normalisation: Normalisation { mean: vec![0.0, 0.0], std: vec![1.0, 1.0] },
            network: Network { hidden: vec![8, 8], encoder_phase_scale: 1.0, decoder_phase_scale: 1.0, opset: 17 },
            estimation: Estimation::default(),
            training: Training::default(),
        }
    }

    #[test]
    fn round_trip() {
        let card = sample_card();
        let back = ModelCard::parse(&card.to_toml(), "mem").unwrap();
        assert_eq!(card, back);
    }

    #[test]
    fn inconsistent_counts_are_refused() {
        let mut card = sample_card();
        card.lambda.pop();
        let err = ModelCard::parse(&card.to_toml(), "m.toml").unwrap_err().to_string();
        assert!(err.contains("lambda has 1 values"), "{err}");

        let mut card = sample_card();
        card.normalisation.std[1] = 0.0;
        assert!(card.validate().unwrap_err().contains("stds positive"));

        let mut card = sample_card();
        card.phases = 0;
        assert!(card.validate().unwrap_err().contains("phases = 0"));
    }

    #[test]
    fn phase_scales_far_from_one_are_refused_with_the_field() {
        let mut card = sample_card();
        card.network.decoder_phase_scale = 1.013;
        card.validate().expect("a briefly trained model (30 iterations) is within the tolerance");
        card.network.decoder_phase_scale = 1.08;
        let err = ModelCard::parse(&card.to_toml(), "synthetic/model.toml").unwrap_err().to_string();
        assert!(err.contains("synthetic/model.toml") && err.contains("network.decoder_phase_scale = 1.08"), "{err}");
        assert!(err.contains("train longer"), "{err}");
        let mut card = sample_card();
        card.network.encoder_phase_scale = f64::NAN;
        assert!(card.validate().unwrap_err().contains("network.encoder_phase_scale"));
    }

    #[test]
    fn garbage_is_a_parse_error() {
        let err = ModelCard::parse("observables = 3", "bad.toml").unwrap_err();
        assert!(matches!(err, CardError::Parse { .. }), "{err}");
        assert!(err.to_string().contains("bad.toml"));
    }
}
