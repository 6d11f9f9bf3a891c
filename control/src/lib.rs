//! # isochron-control: the control law
//!
//! What runs a trained model (`isochron-model`) on a robot, one tick at a time, free of any
//! loop, clock or transport:
//!
//! - [`policy`]: the phase-amplitude policy with interactive feedback, and the rhythmic DMP
//!   baseline behind the same interface;
//! - [`feedback`]: lag-aware interactive feedback: gains and their schedule, the lag and its
//!   calibration;
//! - [`controller`]: the tick with its safety rules (IK, limits, the lifecycle, fail-safe hold);
//!   its state is one state machine per concern (`lifecycle`: the motion's lifecycle and its
//!   hold, how the policy stands to the robot, the speed ramp after a rest).
//!
//! The fixed-rate loop, the operator's commands and the daemon's config are
//! `isochron-runtime`'s.

#![warn(missing_docs)]

pub mod controller;
pub mod feedback;
mod lifecycle;
pub mod policy;

pub use controller::Controller;
