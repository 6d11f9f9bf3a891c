//! `isochronctl`: operate isochrond from the shell, record, export and replay runs, and run the
//! one-command demo.
//!
//! Exit codes: 0 done, 1 error, 2 usage, 3 the daemon is not running, 4 command refused, 5 a
//! replay that does not match its recording, 6 a replay that matched until it had to stop.

mod client;
mod demo;
mod procs;
mod recording;
mod soak;
mod view;

use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{CommandFactory, Parser, Subcommand, ValueEnum};
use ipc_types::ports::RequestError;
use ipc_types::{CommandReply, ControlKind, Lifecycle, PolicyKind, Telemetry, text_str};
use isochron::feedback::{CalibrationState, LagSource};

use crate::client::Client;

#[derive(Parser)]
#[command(
    name = "isochronctl",
    version,
    about = "Control the isochrond daemon over iceoryx2, record and replay runs, or run the demo",
    after_help = "Exit codes: 0 done, 1 error, 2 usage, 3 the daemon is not running, 4 command refused, 5 a replay \
                  that does not match its recording, 6 a replay that matched everything it compared but had to \
                  stop early (a SIGHUP reload, a lost tick)."
)]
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
    /// Wait until isochrond answers (it is configured and its loop runs), up to --timeout:
    /// exit 0 when it does, 3 when it does not. For scripts that start it.
    Wait,
    /// Start the motion from where the robot is (or again after `hold`), with the gentle resume
    /// of a cut; refused unless the robot is near the start pose or where a hold left it. Waits
    /// until the daemon runs.
    #[command(alias = "resume")]
    Start,
    /// Bring the robot to rest where it is and hold it there; waits until the daemon holds.
    Hold,
    /// Cut control for a while (the simulator keeps its last target): e.g. --duration 6s.
    /// Simulator only: a real robot ignores it.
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
    /// Interactive feedback on or off; on optionally with a new gain g (1/s), in one request
    /// (a refused gain changes nothing).
    Feedback {
        state: OnOff,
        #[arg(long)]
        gain: Option<f64>,
    },
    /// Gaussian force noise at the tool, σ in N (0 stops it). Simulator only.
    Noise {
        #[arg(long)]
        sigma: f64,
    },
    /// Measure the feedback's lag τ on the running robot (feedback held off for about one
    /// period) and wait for the result; a refused calibration keeps the last good τ.
    Calibrate {
        /// Return as soon as the daemon accepted, without waiting for the result.
        #[arg(long)]
        no_wait: bool,
    },
    /// Record every service (states, targets, ticks, telemetry, commands) to MCAP; start it
    /// before isochrond to make the recording replayable.
    Record(recording::RecordArgs),
    /// Export a recording as CSV files, or in MCAP's ROS 2 profile.
    Export(recording::ExportArgs),
    /// Serve the live run to Foxglove over its WebSocket protocol: the recorder's channels
    /// (states, ticks, telemetry) and the tool's frame and paths for the 3D panel.
    View(view::ViewArgs),
    /// Replay a recording through the controller it recorded (bit for bit), or a what-if
    /// through another model or gain.
    Replay(recording::ReplayArgs),
    /// The size, alignment and field offsets of every message, as JSON: what a client in
    /// another language checks its mirrors against (clients/python does).
    Layouts,
    /// Every service of a namespace as JSON: its name, message type, history, buffers, how
    /// many may publish and who alone may (the registry the ports open them from).
    Services,
    /// The main job: start ur5e-sim and isochrond with the shipped lemniscate model, run the
    /// figure-eight with an injected anomaly, print tracking RMSE, recovery and jitter.
    Demo(demo::DemoArgs),
    /// A soak: ur5e-sim and isochrond in real time under a cycle of faults (cut, noise, hold and
    /// start, slow motion, SIGHUP, calibration, the simulator killed and restarted) for
    /// --duration; exit 0 when every fault was recovered from within its round, no tick was
    /// lost, the daemon's memory did not grow and it stopped cleanly, else 1.
    Soak(soak::SoakArgs),
}

pub(crate) fn parse_seconds(s: &str) -> Result<f64, String> {
    let t = s.trim();
    let (num, mult) = if let Some(v) = t.strip_suffix("ms") {
        (v, 1e-3)
    } else if let Some(v) = t.strip_suffix("min") {
        (v, 60.0)
    } else if let Some(v) = t.strip_suffix('h') {
        (v, 3600.0)
    } else if let Some(v) = t.strip_suffix('s') {
        (v, 1.0)
    } else {
        (t, 1.0)
    };
    num.trim()
        .parse::<f64>()
        .map(|v| v * mult)
        .map_err(|_| format!("'{s}' is not a duration like 6s, 500ms, 10min or 1h"))
}

fn print_json(v: &impl serde::Serialize) -> anyhow::Result<ExitCode> {
    println!("{}", serde_json::to_string_pretty(v)?);
    Ok(ExitCode::SUCCESS)
}

fn print_reply(r: &CommandReply, json: bool) {
    if json {
        println!("{}", telemetry_json(r));
    } else {
        println!("{}", text_str(&r.message));
    }
}

/// A reply as JSON: whether it was accepted, its message, and the status in the one JSON form
/// the recordings use (`isochron_record::schema::TelemetryMsg`).
fn telemetry_json(r: &CommandReply) -> serde_json::Value {
    #[derive(serde::Serialize)]
    struct Reply<'a> {
        accepted: bool,
        message: &'a str,
        #[serde(flatten)]
        telemetry: isochron_record::schema::TelemetryMsg,
    }
    let reply = Reply { accepted: r.accepted == 1, message: text_str(&r.message), telemetry: (&r.telemetry).into() };
    serde_json::to_value(reply).unwrap_or_default()
}

fn policy_name(t: &Telemetry) -> &'static str {
    t.policy().map(PolicyKind::name).unwrap_or("unknown")
}

fn lag_source(t: &Telemetry) -> &'static str {
    LagSource::from_u32(t.lag_source).map(LagSource::name).unwrap_or("unknown")
}

fn calibration_name(t: &Telemetry) -> &'static str {
    CalibrationState::name_of_code(t.calibration)
}

/// The lifecycle line of the status: running, or holding and whether a start would be taken.
fn lifecycle_text(t: &Telemetry) -> String {
    match t.lifecycle() {
        Ok(Lifecycle::Running) => "running".into(),
        Ok(Lifecycle::Holding) if t.start_distance_rad < 0.0 => "holding, no recent robot state".into(),
        Ok(Lifecycle::Holding) => format!(
            "holding: the robot is {:.3} rad from the start pose (or where it was held); `isochronctl start` starts the motion",
            t.start_distance_rad
        ),
        Err(_) => "lifecycle unknown".into(),
    }
}

fn status_text(t: &Telemetry) -> String {
    if t.ticks == 0 {
        // The loop sends its first snapshot after its first second (or first change).
        return "isochrond is starting: no snapshot from its loop yet (ask again in a second)".into();
    }
    let faults = ipc_types::fault::names(t.faults);
    let tracking = if t.tracking_error >= 0.0 {
        format!("tracking error {:.1} mm", t.tracking_error * 1e3)
    } else {
        "no tracking error (the last tick held the robot or had no state)".into()
    };
    let mut s = format!(
        "{}\npolicy {}, {} mode, rate {:.0} Hz, {} ticks, {} overruns, faults: {}\nfeedback {}, speed {}, scale {}\nphase {:.3} rad, {tracking}",
        lifecycle_text(t),
        policy_name(t),
        t.mode().map(|m| m.name()).unwrap_or("unknown"),
        t.rate_hz,
        t.ticks,
        t.overruns,
        if faults.is_empty() { "none".to_string() } else { faults.join(", ") },
        if t.feedback_on == 1 { "on" } else { "off" },
        t.speed,
        t.scale,
        t.phase,
    );
    if t.policy().is_ok_and(PolicyKind::has_feedback) {
        s += &format!(
            "\ngain g = {} 1/s (schedule now ×{:.2}), lag τ = {:.0} ms ({}), phase bias {:+.3} rad, residual {:+.3} rad; calibration {}",
            t.feedback_gain,
            t.gain_schedule,
            t.lag_s * 1e3,
            lag_source(t),
            t.phase_bias,
            t.phase_residual,
            calibration_name(t)
        );
    }
    s
}

fn stats_text(t: &Telemetry) -> String {
    ipc_types::jitter_table(t)
}

fn main() -> ExitCode {
    // Piped into `head` and the like, end quietly as shell tools do instead of panicking on
    // the closed pipe. SAFETY: restores a signal's default action before any thread exists.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = Cli::parse();
    if let Command::Feedback { state: OnOff::Off, gain: Some(_) } = &cli.command {
        Cli::command()
            .error(
                clap::error::ErrorKind::ArgumentConflict,
                "--gain goes with `feedback on`: a gain for feedback that is off would take a second request",
            )
            .exit();
    }
    let offline = match &cli.command {
        Command::Demo(a) => Some(("demo", demo::run(a).map(|()| ExitCode::SUCCESS))),
        Command::Soak(a) => {
            Some(("soak", soak::run(a).map(|passed| if passed { ExitCode::SUCCESS } else { ExitCode::from(1) })))
        }
        Command::Record(a) => Some(("record", recording::record(a))),
        Command::Export(a) => Some(("export", recording::export(a))),
        Command::View(a) => Some(("view", view::view(a))),
        Command::Replay(a) => Some(("replay", recording::replay(a, cli.json))),
        Command::Layouts => Some(("layouts", print_json(&ipc_types::layouts()))),
        Command::Services => Some(("services", print_json(&ipc_types::service::SPECS))),
        _ => None,
    };
    if let Some((name, result)) = offline {
        return result.unwrap_or_else(|e| {
            eprintln!("isochronctl {name}: error: {e:#}");
            ExitCode::from(1)
        });
    }
    match run(&cli) {
        Ok(code) => code,
        Err(e @ RequestError::NoReply { .. }) => {
            eprintln!("isochronctl: {e}");
            ExitCode::from(3)
        }
        Err(e) => {
            eprintln!("isochronctl: error: {e}");
            ExitCode::from(1)
        }
    }
}

fn run(cli: &Cli) -> Result<ExitCode, RequestError> {
    let timeout = Duration::from_secs_f64(cli.timeout.max(0.05));
    let (kind, value) = match &cli.command {
        Command::Demo(_)
        | Command::Soak(_)
        | Command::Record(_)
        | Command::Export(_)
        | Command::View(_)
        | Command::Replay(_)
        | Command::Layouts
        | Command::Services => {
            unreachable!("handled in main")
        }
        Command::Status | Command::Stats | Command::Wait => (ControlKind::Status, 0.0),
        Command::Anomaly { duration } => (ControlKind::Anomaly, *duration),
        Command::Slow { factor } => (ControlKind::SlowMotion, *factor),
        Command::Reshape { scale } => (ControlKind::Reshape, *scale),
        // On with a gain is one request, so that a refused gain leaves the feedback as it was.
        Command::Feedback { state: OnOff::On, gain: Some(g) } => (ControlKind::FeedbackOn, *g),
        Command::Feedback { state, .. } => (ControlKind::Feedback, if matches!(state, OnOff::On) { 1.0 } else { 0.0 }),
        Command::Noise { sigma } => (ControlKind::ForceNoise, *sigma),
        Command::Calibrate { .. } => (ControlKind::Calibrate, 0.0),
        Command::Start => (ControlKind::Start, 0.0),
        Command::Hold => (ControlKind::Hold, 0.0),
    };
    let client = Client::new()?;
    if let Command::Start = &cli.command {
        // A daemon that is starting has not measured the robot yet: wait (up to --timeout) for
        // a snapshot that has, so that a script may start it right after launching it.
        let since = Instant::now();
        loop {
            let t = client.request(ControlKind::Status, 0.0, timeout)?.telemetry;
            let measured = t.ticks > 0 && (t.start_distance_rad >= 0.0 || t.lifecycle() == Ok(Lifecycle::Running));
            if measured || since.elapsed() >= timeout {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    let mut reply = client.request(kind, value, timeout)?;
    if let (Command::Calibrate { no_wait: false }, true) = (&cli.command, reply.accepted == 1) {
        // The window is about one period of the model plus the settle time: poll until the
        // loop reports a result (or give up after a minute).
        let start = Instant::now();
        loop {
            std::thread::sleep(Duration::from_millis(200));
            reply = client.request(ControlKind::Status, 0.0, timeout)?;
            if reply.telemetry.calibration != 1 || start.elapsed() > Duration::from_secs(60) {
                break;
            }
        }
        let t = &reply.telemetry;
        if !cli.json {
            match t.calibration {
                2 => println!(
                    "calibrated: lag τ = {:.0} ms, phase bias {:+.3} rad (see the daemon's log for the residual spread)",
                    t.lag_s * 1e3,
                    t.phase_bias
                ),
                3 => println!(
                    "calibration refused (the daemon's log says why); keeping τ = {:.0} ms ({})",
                    t.lag_s * 1e3,
                    lag_source(t)
                ),
                _ => println!("calibration still running after 60 s"),
            }
        } else {
            print_reply(&reply, true);
        }
        return Ok(ExitCode::from(if t.calibration == 2 { 0 } else { 4 }));
    }
    let want = match &cli.command {
        Command::Start => Some(Lifecycle::Running),
        Command::Hold => Some(Lifecycle::Holding),
        _ => None,
    };
    if let (Some(want), true) = (want, reply.accepted == 1) {
        // The loop decides a start on its next state: wait for its snapshot to show it.
        let start = Instant::now();
        // Holding: also until a held tick measured the robot (a stale state may come first).
        let shown =
            |t: &Telemetry| t.lifecycle() == Ok(want) && (want == Lifecycle::Running || t.start_distance_rad >= 0.0);
        while !shown(&reply.telemetry) && start.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(50));
            reply = client.request(ControlKind::Status, 0.0, timeout)?;
        }
        let reached = reply.telemetry.lifecycle() == Ok(want);
        if cli.json {
            print_reply(&reply, true);
        } else if reached {
            println!("{}", lifecycle_text(&reply.telemetry));
        } else {
            println!("the daemon accepted the request but is not {want} after 2 s (its log says why)");
        }
        return Ok(ExitCode::from(if reached { 0 } else { 4 }));
    }
    match (&cli.command, cli.json) {
        (_, true) => print_reply(&reply, true),
        (Command::Status, false) => println!("{}", status_text(&reply.telemetry)),
        (Command::Stats, false) => println!("{}", stats_text(&reply.telemetry)),
        (Command::Wait, false) => println!("isochrond is running"),
        _ => print_reply(&reply, false),
    }
    Ok(if reply.accepted == 1 { ExitCode::SUCCESS } else { ExitCode::from(4) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_status_names_its_faults_and_prints_no_placeholder_numbers() {
        assert!(status_text(&Telemetry::default()).contains("starting"), "no snapshot yet");
        let t = Telemetry {
            ticks: 10,
            faults: ipc_types::fault::LIMIT | ipc_types::fault::STALE_STATE,
            tracking_error: -1.0,
            ..Default::default()
        };
        let text = status_text(&t);
        assert!(text.contains("faults: stale state, limit") && !text.contains("0x"), "{text}");
        assert!(text.contains("no tracking error") && !text.contains("-1000"), "{text}");
        let t = Telemetry { ticks: 10, tracking_error: 0.0123, ..Default::default() };
        assert!(status_text(&t).contains("faults: none") && status_text(&t).contains("12.3 mm"));
        let t = Telemetry { ticks: 10, lifecycle: Lifecycle::Holding.into(), start_distance_rad: 0.0123, ..t };
        assert!(
            status_text(&t).starts_with("holding: the robot is 0.012 rad from the start pose"),
            "{}",
            status_text(&t)
        );
        let t = Telemetry { start_distance_rad: -1.0, ..t };
        assert!(status_text(&t).starts_with("holding, no recent robot state"), "{}", status_text(&t));
        let t = Telemetry { lifecycle: Lifecycle::Running.into(), ..t };
        assert!(status_text(&t).starts_with("running\n"), "{}", status_text(&t));
    }
}
