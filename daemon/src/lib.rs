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
//! On top of those, the controller side:
//!
//! - [`observe`]: robot state → observation, and the slow-motion / reshape transforms;
//! - [`policy`]: the phase-amplitude policy with interactive feedback, and the rhythmic DMP
//!   baseline ([`dmp`]) behind the same interface;
//! - [`feedback`]: lag-aware interactive feedback: gains and their schedule, the lag and its
//!   calibration;
//! - [`control`]: the tick with its safety rules (IK, limits, fail-safe hold);
//! - [`config`]: the daemon's config and the policy it describes;
//! - [`runtime`]: the fixed-rate loop (given its clock and ports) and the operator's
//!   commands;
//! - [`run_metrics`]: scores of a run (realised period, time-aligned error and drift, orbit
//!   distance, peak speed);
//! - [`stats`]: HDR histograms of the loop's timing.
//!
//! The `isochrond` binary (the 50 Hz daemon) only parses arguments, loads, wires these to
//! iceoryx2 and runs them; it and the shared-memory ports come with the `daemon` feature (on by
//! default). Without it, as the trainer uses it, this crate links no iceoryx2, signal or
//! systemd code. Everything here is free of training dependencies so that the daemon stays lean.

#![warn(missing_docs)]

pub mod card;
pub mod config;
pub mod control;
pub mod dmp;
pub mod feedback;
pub mod latent;
pub mod model;
pub mod observe;
pub mod policy;
pub mod run_metrics;
pub mod runtime;
pub mod stats;

#[cfg(test)]
mod alloc_count;
#[cfg(test)]
#[global_allocator]
static ALLOCATOR: alloc_count::Counting = alloc_count::Counting;

pub use card::ModelCard;
pub use model::{LoadError, PhaseAmplitudeModel};
