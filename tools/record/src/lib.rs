//! # isochron-record: record, read and export isochron runs
//!
//! - [`recorder`]: subscribes to every service of a namespace and writes MCAP (JSON messages
//!   with JSON Schemas, so Foxglove and the standard MCAP readers show named fields), counting
//!   lost messages by their sequence numbers.
//! - [`reader`]: reads a recording back into the wire types.
//! - [`durable`]: the files are complete MCAP at every commit (once a second), so that a
//!   recorder killed or a power cut leaves a recording that the standard readers open;
//!   [`recover`] rewrites one with its summary, or one torn mid-write with what is whole.
//!
//! Both loop over the registry (`ipc_types::service::for_each_topic`), and each message's JSON
//! form and schema come from its one definition (`ipc_types::json`): a new service or field
//! needs no code here.
//! - [`frames`]: the tool's frame in Foxglove's well-known schema, recorded on `/tf`.
//! - [`export`]: CSV files for spreadsheets and scripts.
//! - [`ros2`]: the recording in MCAP's ROS 2 profile (CDR with `ros2msg` schemas), for ROS 2
//!   bag tools, and a ROS 2 bag's `/joint_states` read back (the trainer's takes from bags).
//!
//! The recorder needs the shared-memory ports (the default feature `recorder`); without it the
//! crate reads, recovers and exports files only (the trainer reads recorded takes so).
//!
//! `isochronctl record` and `export` are thin wrappers around these, `isochronctl demo` records
//! every run, and `isochronctl replay` reads a recording back through the controller. This
//! crate links neither the controller nor tract.

#![warn(missing_docs)]

pub mod durable;
pub mod export;
pub mod frames;
pub mod reader;
#[cfg(feature = "recorder")]
pub mod recorder;
pub mod recover;
pub mod ros2;
pub mod summary;

pub use reader::Recording;
#[cfg(feature = "recorder")]
pub use recorder::{Recorder, record};
pub use recover::{Recovered, recover};
pub use summary::{RecordingSummary, SeqStats};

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
    /// What the recorders themselves say (their progress, for a lockstep robot to wait on): not
    /// part of the run. Every other publish-subscribe service of the registry is recorded (the
    /// request-response `control` as its log, `control/log`).
    pub const NOT_RECORDED: [&str; 1] = [ipc_types::service::RECORD_PROGRESS];

    #[cfg(test)]
    mod tests {
        #[test]
        fn what_is_not_recorded_is_a_service_of_the_registry() {
            for name in super::NOT_RECORDED {
                assert!(ipc_types::service::find(name).is_some(), "{name}");
            }
        }
    }
}

/// An MCAP file being written by this crate: complete at every commit ([`durable`]).
pub type McapWriter = mcap::Writer<durable::DurableFile>;

/// A new MCAP file at `path` in `profile` ("" or "ros2"), written by this crate: each chunk
/// whole, the file complete at every `flush` ([`durable::DurableFile`]).
pub fn create_mcap(path: &std::path::Path, profile: &str) -> anyhow::Result<McapWriter> {
    use anyhow::Context;
    let file = std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    mcap::WriteOptions::new()
        .profile(profile)
        .library(concat!("isochron-record ", env!("CARGO_PKG_VERSION")))
        .disable_seeking(true)
        .create(durable::DurableFile::new(file))
        .with_context(|| format!("cannot start the MCAP file {}", path.display()))
}

/// Finishes `out`, a file made by [`create_mcap`] at `path`: its summary and footer replace
/// the provisional end of the last commit.
pub fn finish_mcap(mut out: McapWriter, path: &std::path::Path) -> anyhow::Result<mcap::Summary> {
    use anyhow::Context;
    let summary = out.finish().with_context(|| format!("cannot finish {}", path.display()))?;
    out.into_inner().close().with_context(|| format!("cannot finish {}", path.display()))?;
    Ok(summary)
}

/// The JSON Schema of `M`'s JSON form, as MCAP stores it.
pub fn json_schema<M: ipc_types::Message>() -> Vec<u8> {
    M::json_schema().to_string().into_bytes()
}

/// Name of the recorder's metadata record (its per-service counts and losses).
pub const METADATA: &str = "isochron.recording";
