//! # isochron: the phase-amplitude runtime
//!
//! This crate owns what the offline trainer (`isochron-train`) and the real-time controller
//! must agree on:
//!
//! - [`card`]: the model card (`model.toml`) that describes an exported model;
//! - [`latent`]: the analytic latent flow (φ += ωt, r ← r·e^{−λt}) and the phase helpers
//!   (wrap, unwrap, shortest signed angle), in f64;
//! - [`model`]: the tract-based loader and evaluator of the exported `encoder.onnx` /
//!   `decoder.onnx`, checked against the card when loaded.
//!
//! Everything here is deliberately free of training dependencies so that the daemon stays lean.

pub mod card;
pub mod latent;
pub mod model;

pub use card::ModelCard;
pub use model::{LoadError, PhaseAmplitudeModel};
