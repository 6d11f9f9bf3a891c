//! # ur5e: the robot model
//!
//! The UR5e of MuJoCo Menagerie (`shared/ur5e-model.md`): its kinematic tree and inertias
//! ([`model`]), forward kinematics of the tool site, the geometric Jacobian and closed-form
//! inverse kinematics with all eight branches ([`kinematics`]), and f64 articulated rigid-body
//! dynamics: recursive Newton–Euler for the bias forces and the composite-rigid-body algorithm
//! for the mass matrix ([`dynamics`]).
//!
//! It is its own crate because two processes need the same robot: the simulator (`ur5e-sim`)
//! integrates the dynamics, and the controller (`isochrond`) turns desired tool positions into
//! joint targets with the same kinematics. Neither should depend on the other.

pub mod dynamics;
pub mod kinematics;
pub mod model;
pub mod spatial;

pub use dynamics::{bias, forward_dynamics, mass_matrix};
pub use kinematics::{Pose, Solutions, ik, ik_nearest, jacobian, tool_pose};
pub use model::{DOF, HOME, Joint, MAX_JOINT_SPEED, UR5E};

/// Joint-space vector.
pub type JointVec = nalgebra::SVector<f64, DOF>;
