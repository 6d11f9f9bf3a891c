//! # isochronctl: operate isochrond, record and replay its runs, run the demo and the soak
//!
//! The library behind the `isochronctl` binary, which parses the command line and calls into it:
//!
//! - [`client`]: the controller's command service, with a timeout;
//! - [`status`]: the status, lifecycle and jitter texts and the `--json` form of a reply;
//! - [`recording`]: `record`, `export` and `replay` on files;
//! - [`replay`]: a recording replayed through the controller its manifest describes;
//! - [`view`]: the live run in Foxglove;
//! - [`demo`]: the one-command demo (processes, the cut, its analysis);
//! - [`soak`]: faults injected for an hour, and what must hold after each;
//! - [`teach`]: demonstrations taken on the arm in freedrive, one recording per take;
//! - [`procs`]: the processes a demo or soak starts, in their namespace.

pub mod client;
pub mod demo;
pub mod procs;
pub mod recording;
pub mod replay;
pub mod soak;
pub mod status;
pub mod teach;
pub mod view;

/// Arguments that parse one by one but do not fit together (a demo's cut past its end): exit
/// 2, as for any other usage error.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);
