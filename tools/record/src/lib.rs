//! # isochron-record: record, read and export isochron runs
//!
//! - [`recorder`]: subscribes to every service of a namespace and writes MCAP (JSON messages
//!   with JSON Schemas, so Foxglove and the standard MCAP readers show named fields), counting
//!   lost messages by their sequence numbers.
//! - [`reader`]: reads a recording back into the wire types.
//! - [`frames`]: the tool's frame in Foxglove's well-known schema, recorded on `/tf`.
//! - [`export`]: CSV files for spreadsheets and scripts.
//! - [`ros2`]: the recording in MCAP's ROS 2 profile (CDR with `ros2msg` schemas), for ROS 2
//!   bag tools.
//!
//! `isochronctl record` and `export` are thin wrappers around these, `isochronctl demo` records
//! every run, and `isochronctl replay` reads a recording back through the controller. This
//! crate links neither the controller nor tract.

#![warn(missing_docs)]

pub mod export;
pub mod frames;
pub mod reader;
pub mod recorder;
pub mod ros2;
pub mod schema;

pub use reader::Recording;
pub use recorder::{Recorder, RecordingSummary, record};

/// The MCAP topic of each service: its iceoryx2 service name.
pub mod topic {
    /// Robot states.
    pub const STATE: &str = ipc_types::service::ROBOT_STATE;
    /// PD targets.
    pub const TARGET: &str = ipc_types::service::PD_TARGET;
    /// The controller's tick records.
    pub const TICKS: &str = ipc_types::service::TICKS;
    /// The controller's status.
    pub const TELEMETRY: &str = ipc_types::service::TELEMETRY;
    /// Commands to the simulator.
    pub const SIM_COMMAND: &str = ipc_types::service::SIM_COMMAND;
    /// Operators' commands with their answers.
    pub const CONTROL_LOG: &str = ipc_types::service::CONTROL_LOG;
    /// What the controller runs.
    pub const MANIFEST: &str = ipc_types::service::MANIFEST;
    /// Every topic recorded: every publish-subscribe service of the registry
    /// (`ipc_types::service::SPECS`; the request-response `control` is recorded as its log)
    /// but [`NOT_RECORDED`].
    pub const ALL: [&str; 7] = [STATE, TARGET, TICKS, TELEMETRY, SIM_COMMAND, CONTROL_LOG, MANIFEST];
    /// What the recorders themselves say (their progress, for a lockstep robot to wait on): not
    /// part of the run.
    pub const NOT_RECORDED: [&str; 1] = [ipc_types::service::RECORD_PROGRESS];

    #[cfg(test)]
    mod tests {
        #[test]
        fn every_published_service_of_the_registry_is_recorded() {
            for spec in ipc_types::service::SPECS {
                let recorded = super::ALL.contains(&spec.name);
                let published = spec.response_type.is_none() && !super::NOT_RECORDED.contains(&spec.name);
                assert_eq!(recorded, published, "{}: recorded {recorded}", spec.name);
            }
        }
    }
}

/// Name of the recorder's metadata record (its per-service counts and losses).
pub const METADATA: &str = "isochron.recording";
