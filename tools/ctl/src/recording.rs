//! `isochronctl record`, `export` and `replay`: thin wrappers around `isochron_record`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use isochron_record::Recording;

use crate::replay::ReplayOptions;

/// Exit status of a replay that does not match its recording.
pub const REPLAY_DIFFERS: u8 = 5;
/// Exit status of a replay that matched everything it compared but had to stop early.
pub const REPLAY_INCOMPLETE: u8 = 6;

#[derive(Args)]
pub struct RecordArgs {
    /// The MCAP file to write.
    #[arg(long, default_value = "run.mcap")]
    pub out: PathBuf,
    /// Stop after this long: a duration (60s, 10min, 1.5), at most 1e6 s; default: on
    /// SIGINT/SIGTERM.
    #[arg(long, value_parser = ipc_types::cli::seconds, allow_negative_numbers = true)]
    pub duration: Option<f64>,
}

#[derive(Args)]
#[command(group(clap::ArgGroup::new("to").required(true).multiple(true).args(["csv", "ros2"])))]
pub struct ExportArgs {
    /// The recording.
    pub recording: PathBuf,
    /// Write states.csv, targets.csv, ticks.csv and commands.csv here, and columns.csv: every
    /// column with its unit.
    #[arg(long, value_name = "DIR")]
    pub csv: Option<PathBuf>,
    /// Write the recording in MCAP's ROS 2 profile to this file: /joint_states
    /// (sensor_msgs/msg/JointState), /isochron/tool_pose (geometry_msgs/msg/PoseStamped),
    /// /isochron/joint_targets and /isochron/tick, for ROS 2 bag tools and Foxglove.
    #[arg(long, value_name = "FILE")]
    pub ros2: Option<PathBuf>,
}

#[derive(Args)]
pub struct RecoverArgs {
    /// The recording to recover (left as it is).
    pub recording: PathBuf,
    /// Where to write the recovered file; default: beside it, `NAME.recovered.mcap`.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

#[derive(Args)]
pub struct ReplayArgs {
    /// The recording (from `isochronctl record` or `demo`).
    pub recording: PathBuf,
    /// What-if: replay the recorded states through this model instead.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// What-if: replay with this full feedback gain g (1/s, within [0, 100]) throughout.
    #[arg(long, value_parser = ipc_types::cli::number_in(isochron_control::feedback::GAIN_RANGE.0, isochron_control::feedback::GAIN_RANGE.1),
          allow_negative_numbers = true)]
    pub gain: Option<f64>,
}

pub fn record(a: &RecordArgs) -> Result<ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("cannot install signal handlers")?;
    }
    let duration = a.duration.map(Duration::from_secs_f64);
    let summary = isochron_record::record(&a.out, &ipc_types::service::namespace(), duration, &stop, || {
        eprintln!(
            "recording namespace '{}' into {} ({}; Ctrl-C stops)",
            ipc_types::service::namespace(),
            a.out.display(),
            a.duration.map(|d| format!("for {d} s")).unwrap_or_else(|| "until stopped".into())
        )
    })?;
    println!("recorded {:.1} s into {}:\n{}", summary.seconds, a.out.display(), summary.table());
    if summary.lost() > 0 {
        println!("lost {} messages (the recorder fell behind; see the file's metadata)", summary.lost());
    }
    Ok(ExitCode::SUCCESS)
}

pub fn export(a: &ExportArgs) -> Result<ExitCode> {
    let rec = Recording::read(&a.recording)?;
    if let Some(dir) = &a.csv {
        for f in isochron_record::export::export_csv(&rec, dir)? {
            println!("{}", f.display());
        }
    }
    if let Some(path) = &a.ros2 {
        let summary = isochron_record::ros2::export_ros2(&rec, path)?;
        let topics: Vec<String> = summary.messages.iter().map(|(t, n)| format!("{t} {n}")).collect();
        println!("{} (ROS 2 profile: {})", path.display(), topics.join(", "));
    }
    Ok(ExitCode::SUCCESS)
}

pub fn recover(a: &RecoverArgs, json: bool) -> Result<ExitCode> {
    let out = a.out.clone().unwrap_or_else(|| a.recording.with_extension("recovered.mcap"));
    let report = isochron_record::recover(&a.recording, &out)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{}", report.text(&a.recording, &out));
    }
    Ok(ExitCode::SUCCESS)
}

pub fn replay(a: &ReplayArgs, json: bool) -> Result<ExitCode> {
    let rec = Recording::read(&a.recording)?;
    let opts = ReplayOptions { model: a.model.clone(), gain: a.gain };
    let report = crate::replay::replay(&rec, &opts)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{}", report.text());
    }
    Ok(if opts.is_what_if() || report.all_bit_exact() {
        ExitCode::SUCCESS
    } else if report.compared_bit_exact() {
        // Everything compared matched, but the replay had to stop (a SIGHUP, a lost tick).
        ExitCode::from(REPLAY_INCOMPLETE)
    } else {
        ExitCode::from(REPLAY_DIFFERS)
    })
}
