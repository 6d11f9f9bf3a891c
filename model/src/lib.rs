//! # isochron-model: what a trained model is and how it is evaluated
//!
//! What the offline trainer (`isochron-train`) and the real-time controller must agree on, and
//! nothing of either:
//!
//! - [`card`]: the model card (`model.toml`) that describes an exported model;
//! - [`latent`]: the analytic latent flow (φ += ωt, r ← r·e^{−λt}) and the phase helpers
//!   (wrap, unwrap, shortest signed angle, the cycle), in f64;
//! - [`eval`]: the tract-based loader and evaluator of the exported `encoder.onnx` /
//!   `decoder.onnx`, checked against the card when loaded;
//! - [`observe`]: robot state → observation, and the slow-motion / reshape transforms;
//! - [`dmp`]: the rhythmic DMP, the paper's baseline, fitted and evaluated;
//! - [`run_metrics`]: scores of a run (realised period, time-aligned error and drift, orbit
//!   distance, peak speed).
//!
//! The control law that runs a model on a robot is `isochron-control`; the loop that runs
//! the control law is `isochron-runtime`.

#![warn(missing_docs)]

pub mod card;
pub mod dmp;
pub mod eval;
pub mod latent;
pub mod observe;
pub mod run_metrics;

pub use card::ModelCard;
pub use eval::{LoadError, PhaseAmplitudeModel};
