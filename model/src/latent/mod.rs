//! The latent space z = [φ₁..φ_P, r₁..r_{M−P}]: its analytic flow and the phase arithmetic.

pub mod flow;
pub mod phase;

pub use flow::{Flow, FlowError};
