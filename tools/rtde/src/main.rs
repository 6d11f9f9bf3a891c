//! `isochron-rtde`: the bridge between isochrond and a UR robot over RTDE.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use ipc_types::ports::IpcError;
use isochron_rtde::RtdeError;
use isochron_rtde::bridge::{self, BridgeConfig};

#[derive(Parser)]
#[command(
    name = "isochron-rtde",
    version,
    about = "Bridge isochrond (iceoryx2) to a UR robot (RTDE 30004, URScript 30002), and its dashboard (29999)",
    after_help = "Exit status: 0 stopped by SIGTERM/SIGINT; 1 an error (connection, config, robot; the message says \
                  which); 2 bad arguments; 3 the robot is taken: another RTDE client holds the servo registers, or \
                  another robot (simulator or bridge) already publishes states in this namespace."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Publish the robot's state on robot/state and drive it with the targets of robot/target.
    Bridge {
        /// Bridge config (TOML).
        #[arg(long, default_value = "config/isochron-rtde.toml")]
        config: PathBuf,
        /// Override the robot's address.
        #[arg(long)]
        host: Option<String>,
        /// Override the RTDE port.
        #[arg(long, allow_negative_numbers = true)]
        rtde_port: Option<u16>,
        /// Override the URScript (secondary) port.
        #[arg(long, allow_negative_numbers = true)]
        script_port: Option<u16>,
        /// Write the run's summary (counts, the RTDE path's latency percentiles) as JSON here.
        #[arg(long)]
        report: Option<PathBuf>,
        /// A dry run for bring-up: publish the robot's state and read isochrond's targets, but
        /// upload no program and write no register (the robot never moves); the summary says
        /// how far the targets would have sent it.
        #[arg(long)]
        read_only: bool,
    },
    /// Send one command to the robot's dashboard server (29999) and print its reply, e.g.
    /// `power on`, `brake release`, `unlock protective stop`, `play`, `stop`, `robotmode`,
    /// `safetystatus`, `programState`.
    Dashboard {
        /// The command's words.
        #[arg(required = true, num_args = 1..)]
        command: Vec<String>,
        /// Bridge config (TOML), for the robot's host and dashboard port.
        #[arg(long, default_value = "config/isochron-rtde.toml")]
        config: PathBuf,
        /// Override the robot's address.
        #[arg(long)]
        host: Option<String>,
        /// Override the dashboard port.
        #[arg(long, allow_negative_numbers = true)]
        port: Option<u16>,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let result = match Cli::parse().command {
        Command::Bridge { config, host, rtde_port, script_port, report, read_only } => {
            run(config, host, rtde_port, script_port, report, read_only)
        }
        Command::Dashboard { command, config, host, port } => dashboard(&command.join(" "), config, host, port),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("isochron-rtde: error: {e:#}");
            let in_use = e.chain().any(|c| {
                matches!(c.downcast_ref::<RtdeError>(), Some(RtdeError::InUse { .. }))
                    || matches!(c.downcast_ref::<IpcError>(), Some(IpcError::Claimed { .. }))
            });
            ExitCode::from(if in_use { 3 } else { 1 })
        }
    }
}

fn run(
    config: PathBuf,
    host: Option<String>,
    rtde_port: Option<u16>,
    script_port: Option<u16>,
    report: Option<PathBuf>,
    read_only: bool,
) -> Result<()> {
    let mut cfg = BridgeConfig::load(&config)?;
    if let Some(h) = host {
        cfg.host = h;
    }
    if let Some(p) = rtde_port {
        cfg.rtde_port = p;
    }
    if let Some(p) = script_port {
        cfg.script_port = p;
    }
    cfg.validate()?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, stop.clone()).context("cannot install signal handlers")?;
    }
    let s = bridge::run(&cfg, &stop, read_only)?;
    if read_only {
        println!(
            "isochron-rtde: dry run, nothing sent to the robot; {} targets read, the farthest {:.3} rad from the \
             measured joints (joint {})",
            s.targets, s.largest_target_lead_rad, s.largest_target_lead_joint
        );
    }
    let (l, h, i) = (&s.rtde_latency_us, &s.handling_us, &s.interval_error_us);
    println!(
        "isochron-rtde: {} packages, {} states, {} targets ({} dropped, {} too old), {} stops for lack of targets; RTDE path \
         latency (state received → its target applied, minus the controller's handling) p50 {} µs, p99 {} µs; the \
         bridge's handling p50 {} µs, p99 {} µs; package interval error p50 {} µs, p99 {} µs",
        s.packages, s.states, s.targets, s.dropped, s.stale, s.timeouts, l.p50, l.p99, h.p50, h.p99, i.p50, i.p99
    );
    if let Some(path) = report {
        std::fs::write(&path, serde_json::to_string_pretty(&s)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

fn dashboard(command: &str, config: PathBuf, host: Option<String>, port: Option<u16>) -> Result<()> {
    let cfg = BridgeConfig::load(&config)?;
    let addr = format!("{}:{}", host.unwrap_or(cfg.host), port.unwrap_or(cfg.dashboard_port));
    let reply = isochron_rtde::dashboard::command(addr.as_str(), command, std::time::Duration::from_secs(3))
        .with_context(|| format!("the dashboard server at {addr}"))?;
    println!("{reply}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    /// Every numeric option: `-1` reaches its parser, NaN and the infinities are refused, each
    /// has help (`ipc_types::cli::problems`).
    #[test]
    fn every_numeric_option_parses_safely() {
        let problems = ipc_types::cli::problems(&super::Cli::command());
        assert!(problems.is_empty(), "{problems:#?}");
    }
}
