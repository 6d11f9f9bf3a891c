//! `isochronctl`: operate isochrond from the shell, and run the one-command demo.
//!
//! Exit codes: 0 done, 1 error, 2 usage, 3 the daemon is not running, 4 command refused.

mod client;
mod demo;

use std::time::Duration;

use clap::{Parser, Subcommand, ValueEnum};
use ipc_types::{CommandReply, ControlKind, Telemetry, text_str};

use crate::client::{Client, RequestError};

#[derive(Parser)]
#[command(name = "isochronctl", version, about = "Control the isochrond daemon over iceoryx2, or run the demo")]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Print the reply as JSON.
    #[arg(long, global = true)]
    json: bool,
    /// Seconds to wait for the daemon.
    #[arg(long, global = true, default_value_t = 2.0)]
    timeout: f64,
}

#[derive(Clone, Copy, ValueEnum)]
enum OnOff {
    On,
    Off,
}

#[derive(Subcommand)]
enum Command {
    /// Loop rate, faults, speed, scale, feedback.
    Status,
    /// Jitter percentiles (wake-up lateness, tick compute, state age).
    Stats,
    /// Cut control for a while (the simulator keeps its last target): e.g. --duration 6s.
    Anomaly {
        #[arg(long, value_parser = parse_seconds)]
        duration: f64,
    },
    /// Scale the phase speed (0.1–2).
    Slow {
        #[arg(long)]
        factor: f64,
    },
    /// Scale the motion about the cycle's centre (0.2–1.5).
    Reshape {
        #[arg(long)]
        scale: f64,
    },
    /// Interactive feedback on or off, optionally with a new gain g (1/s).
    Feedback {
        state: OnOff,
        #[arg(long)]
        gain: Option<f64>,
    },
    /// Gaussian force noise at the tool, σ in N (0 stops it).
    Noise {
        #[arg(long)]
        sigma: f64,
    },
    /// The main job: start ur5e-sim and isochrond with the shipped lemniscate model, run the
    /// figure-eight with an injected anomaly, print tracking RMSE, recovery and jitter.
    Demo(demo::DemoArgs),
}

fn parse_seconds(s: &str) -> Result<f64, String> {
    let t = s.trim();
    let (num, mult) = if let Some(v) = t.strip_suffix("ms") {
        (v, 1e-3)
    } else if let Some(v) = t.strip_suffix('s') {
        (v, 1.0)
    } else {
        (t, 1.0)
    };
    num.trim().parse::<f64>().map(|v| v * mult).map_err(|_| format!("'{s}' is not a duration like 6s or 500ms"))
}

fn print_reply(r: &CommandReply, json: bool) {
    if json {
        println!("{}", telemetry_json(r));
    } else {
        println!("{}", text_str(&r.message));
    }
}

fn telemetry_json(r: &CommandReply) -> serde_json::Value {
    let t = &r.telemetry;
    let pct = |p: &ipc_types::Percentiles| serde_json::json!({"count": p.count, "p50_us": p.p50, "p90_us": p.p90, "p99_us": p.p99, "p999_us": p.p999, "max_us": p.max});
    serde_json::json!({
        "accepted": r.accepted == 1,
        "message": text_str(&r.message),
        "ticks": t.ticks, "overruns": t.overruns, "rate_hz": t.rate_hz, "faults": t.faults,
        "policy": policy_name(t), "feedback": t.feedback_on == 1, "feedback_gain": t.feedback_gain, "speed": t.speed, "scale": t.scale,
        "phase": t.phase, "tracking_error_m": t.tracking_error,
        "wake_latency": pct(&t.wake_latency), "compute": pct(&t.compute), "state_age": pct(&t.state_age),
    })
}

fn policy_name(t: &Telemetry) -> &'static str {
    if t.policy == 1 { "dmp" } else { "phase-amplitude" }
}

fn status_text(t: &Telemetry) -> String {
    format!(
        "policy {}, rate {:.0} Hz, {} ticks, {} overruns, faults {:#x}\nfeedback {} (g = {} 1/s), speed {}, scale {}\nphase {:.3} rad, tracking error {:.1} mm",
        policy_name(t),
        t.rate_hz,
        t.ticks,
        t.overruns,
        t.faults,
        if t.feedback_on == 1 { "on" } else { "off" },
        t.feedback_gain,
        t.speed,
        t.scale,
        t.phase,
        t.tracking_error * 1e3
    )
}

fn stats_text(t: &Telemetry) -> String {
    ipc_types::jitter_table(&t.wake_latency, &t.compute, &t.state_age, t.ticks, t.overruns)
}

fn main() {
    let cli = Cli::parse();
    let timeout = Duration::from_secs_f64(cli.timeout.max(0.05));
    let (kind, value) = match &cli.command {
        Command::Demo(a) => std::process::exit(match demo::run(a) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("isochronctl demo: error: {e:#}");
                1
            }
        }),
        Command::Status | Command::Stats => (ControlKind::Status, 0.0),
        Command::Anomaly { duration } => (ControlKind::Anomaly, *duration),
        Command::Slow { factor } => (ControlKind::SlowMotion, *factor),
        Command::Reshape { scale } => (ControlKind::Reshape, *scale),
        Command::Feedback { state, .. } => (ControlKind::Feedback, if matches!(state, OnOff::On) { 1.0 } else { 0.0 }),
        Command::Noise { sigma } => (ControlKind::ForceNoise, *sigma),
    };
    let client = match Client::new() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("isochronctl: error: {e:#}");
            std::process::exit(1);
        }
    };
    let ask = |kind, value| match client.request(kind, value, timeout) {
        Ok(r) => r,
        Err(e @ RequestError::NotRunning(_)) => {
            eprintln!("isochronctl: {e}");
            std::process::exit(3);
        }
        Err(e) => {
            eprintln!("isochronctl: error: {e}");
            std::process::exit(1);
        }
    };
    let mut reply = ask(kind, value);
    if let (Command::Feedback { gain: Some(g), .. }, true) = (&cli.command, reply.accepted == 1) {
        reply = ask(ControlKind::FeedbackGain, *g);
    }
    match (&cli.command, cli.json) {
        (_, true) => print_reply(&reply, true),
        (Command::Status, false) => println!("{}", status_text(&reply.telemetry)),
        (Command::Stats, false) => println!("{}", stats_text(&reply.telemetry)),
        _ => print_reply(&reply, false),
    }
    if reply.accepted != 1 {
        std::process::exit(4);
    }
}
