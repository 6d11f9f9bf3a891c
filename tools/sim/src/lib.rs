//! # ur5e-sim: the robot every experiment runs on
//!
//! A simulator process for the Menagerie UR5e: the rigid-body dynamics of the `ur5e` crate
//! integrated as MuJoCo's `implicitfast` does ([`sim`]), the joint PD servo ([`servo`]),
//! disturbances (tool forces, control cuts), the iceoryx2 loop in real-time or lockstep mode
//! ([`run`]), paced in lockstep by the recorders ([`recorders`]), the lemniscate
//! demonstrations ([`demo`]), and freedrive with a simulated hand that teaches by guiding the
//! arm ([`hand`]).

pub mod config;
pub mod demo;
pub mod hand;
pub mod lemniscate;
pub mod recorders;
pub mod rtde;
pub mod run;
pub mod servo;
pub mod sim;
