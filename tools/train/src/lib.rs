//! # isochron-train: the offline trainer
//!
//! Learns the phase-amplitude encoder h and decoder ζ from demonstrations and exports them as
//! standalone ONNX graphs with a model card (see the `isochron` crate for the runtime side).
//!
//! Pipeline: [`data`] / [`systems`] / [`takes`] (demonstrations: CSV, generated, recorded on
//! the robot) → [`estimate`] (ω, λ range) →
//! [`problem`] (split, normalise, fix ω and λ; [`anchor`]: the data's own phase) → [`net`]
//! (plain f32 weights) + [`loss`] → [`fused`] (the step with hand-derived gradients, which
//! [`train`] runs) → [`export`] + [`artifact`] (ONNX, model card, tract parity check).
//! With `--features burn`, `reference` holds the same network and losses in burn with its
//! autodiff, which the tests check the fused step against.
//! [`verdict`] judges the result (usable or not, and why).
//! [`baseline`] fits the rhythmic DMP to the same demonstrations.

pub mod alloc;
pub mod anchor;
pub mod artifact;
pub mod baseline;
pub mod config;
pub mod data;
pub mod estimate;
pub mod export;
pub mod floor;
pub mod fused;
mod linalg;
pub mod loss;
pub mod net;
pub mod plot;
pub mod problem;
#[cfg(feature = "burn")]
pub mod reference;
pub mod systems;
pub mod takes;
pub mod train;
pub mod verdict;

pub use config::TrainConfig;
pub use problem::Problem;
