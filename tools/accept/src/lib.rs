//! Closed-loop acceptance: a model run on the simulated UR5e in one process, in lockstep, through
//! the controller isochrond runs, and scored as the paper's experiments score it. The trainer's
//! verdict runs [`acceptance::accept`] at the end of every training of a model of the tool
//! position or of a rod held by its head;
//! `isochron-experiments` runs its scenarios on [`lockstep`].

pub mod acceptance;
pub mod lockstep;

use std::path::Path;

pub use isochron_runtime::config::DaemonConfig;

/// The daemon config the closed loop runs a model in: `path`, else the shipped
/// `config/isochrond.toml` where it exists (run from the repository), else the built-in
/// defaults; with the name to print.
pub fn daemon_config(path: Option<&Path>) -> anyhow::Result<(DaemonConfig, String)> {
    let shipped = Path::new("config/isochrond.toml");
    match path {
        Some(p) => Ok((DaemonConfig::load(p)?, p.display().to_string())),
        None if shipped.exists() => Ok((DaemonConfig::load(shipped)?, shipped.display().to_string())),
        None => Ok((DaemonConfig::built_in(), "the built-in defaults".into())),
    }
}
