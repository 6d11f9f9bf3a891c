//! The cross-crate and cross-process tests, in one binary (one release link instead of one
//! per file), a module per area. Tests that start processes give each its own namespace
//! (`common::Namespace`), so they run side by side without meeting.

mod common;
mod daemon_e2e;
mod daemon_faults;
mod experiments_quick;
mod export_parity;
mod python_client;
mod readme;
mod recordings;
mod ros2;
mod rtde;
mod sim_ipc;
mod teach;
mod train_limit_cycle;
mod verdict;
