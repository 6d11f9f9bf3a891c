//! `isochronctl`: operate isochrond from the shell, record, export and replay runs, and run the
//! one-command demo.
//!
//! Exit status: 0 done, 1 error, 2 usage, 3 the daemon is not running, 4 command refused, 5 a
//! replay that does not match its recording, 6 a replay that matched until it had to stop.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{CommandFactory, Parser, Subcommand, ValueEnum};
use ipc_types::ports::RequestError;
use ipc_types::{ControlKind, Lifecycle, Telemetry, cli};
use isochron_control::feedback::GAIN_RANGE;
use isochron_runtime::commands::{NOISE_N, SCALE, SPEED};

use isochronctl::client::Client;
use isochronctl::status::{lag_source, lifecycle_text, print_reply, startable, stats_text, status_text};
use isochronctl::{UsageError, demo, recording, soak, teach, view};

#[derive(Parser)]
#[command(
    name = "isochronctl",
    version,
    about = "Control the isochrond daemon over iceoryx2, record and replay runs, or run the demo",
    after_help = "Exit status: 0 done, 1 error, 2 usage, 3 the daemon is not running, 4 command refused, 5 a replay \
                  that does not match its recording, 6 a replay that matched everything it compared but had to \
                  stop early (a SIGHUP reload, a lost tick)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Print the reply as JSON.
    #[arg(long, global = true)]
    json: bool,
    /// How long to wait for the daemon: a duration (2, 500ms, 1min), above 0, at most 1e6 s.
    #[arg(long, global = true, default_value = "2", value_parser = cli::positive_seconds, allow_negative_numbers = true)]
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
    /// Wait until isochrond's loop answers (configured, ticking, its first snapshot sent: what
    /// `status` then shows), up to --timeout: exit 0 when it does, 3 when it does not. For
    /// scripts that start it.
    Wait {
        /// Also wait until a start would be taken now (a robot state within the start pose's
        /// distance, no reported stop) or the motion runs; exit 4 if not by --timeout.
        #[arg(long)]
        ready: bool,
    },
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
        /// How long the cut lasts: a duration (6s, 500ms, 1.5), within [0, 60] s.
        #[arg(long, value_parser = cli::seconds, allow_negative_numbers = true)]
        duration: f64,
    },
    /// Scale the phase speed (0.1–2).
    Slow {
        #[arg(long, value_parser = cli::number, allow_negative_numbers = true,
              help = format!("The phase-speed factor, within [{}, {}] (1: the demonstrated tempo)", SPEED.0, SPEED.1))]
        factor: f64,
    },
    /// Scale the motion about the cycle's centre (0.2–1.5).
    Reshape {
        #[arg(long, value_parser = cli::number, allow_negative_numbers = true,
              help = format!("The motion's scale about the cycle's centre, within [{}, {}] (1: as demonstrated)", SCALE.0, SCALE.1))]
        scale: f64,
    },
    /// Interactive feedback on or off; on optionally with a new gain g (1/s), in one request
    /// (a refused gain changes nothing).
    Feedback {
        state: OnOff,
        #[arg(long, value_parser = cli::number, allow_negative_numbers = true,
              help = format!("With `on`: the full feedback gain g, 1/s, within [{}, {}]", GAIN_RANGE.0, GAIN_RANGE.1))]
        gain: Option<f64>,
    },
    /// Gaussian force noise at the tool, σ in N (0 stops it). Simulator only.
    Noise {
        #[arg(long, value_parser = cli::number, allow_negative_numbers = true,
              help = format!("The noise's standard deviation σ, N, within [{}, {}] (0 stops it)", NOISE_N.0, NOISE_N.1))]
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
    /// Teach by hand: freedrive on, one recording per take (DIR/take-N.mcap), freedrive off;
    /// `--hand`: the simulator's simulated hand guides the takes.
    Teach(teach::TeachArgs),
    /// Rewrite a recording that did not end cleanly (the recorder killed, a power cut, a full
    /// disk) as a finished one with its summary, keeping every whole record.
    Recover(recording::RecoverArgs),
    /// Serve the live run to Foxglove over its WebSocket protocol: the recorder's channels
    /// (states, ticks, telemetry) and the tool's frame and paths for the 3D panel.
    View(view::ViewArgs),
    /// Replay a recording through the controller it recorded (bit for bit), or a what-if
    /// through another model or gain.
    Replay(recording::ReplayArgs),
    /// The size, alignment and field offsets of every message, as JSON: what a client in
    /// another language checks its mirrors against (clients/python does).
    Layouts,
    /// Every wire enum's variants and discriminants, as JSON: what a client in another language
    /// checks its mirrors of the codes against (clients/python does).
    Enums,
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

fn print_json(v: &impl serde::Serialize) -> anyhow::Result<ExitCode> {
    println!("{}", serde_json::to_string_pretty(v)?);
    Ok(ExitCode::SUCCESS)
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
        Command::Recover(a) => Some(("recover", recording::recover(a, cli.json))),
        Command::Teach(a) => Some((
            "teach",
            teach::run(a).map(|takes| {
                let files: Vec<String> = takes.iter().map(|t| t.path.display().to_string()).collect();
                println!("{} takes: {}", takes.len(), files.join(" "));
                println!("next: list them in `[data] recordings` of a training config (docs/teach.md) and train it");
                ExitCode::SUCCESS
            }),
        )),
        Command::View(a) => Some(("view", view::view(a))),
        Command::Replay(a) => Some(("replay", recording::replay(a, cli.json))),
        Command::Layouts => Some(("layouts", print_json(&ipc_types::layouts()))),
        Command::Services => Some(("services", print_json(&ipc_types::service::SPECS))),
        Command::Enums => Some(("enums", print_json(&ipc_types::wire_enums()))),
        _ => None,
    };
    if let Some((name, result)) = offline {
        return result.unwrap_or_else(|e| match e.downcast_ref::<UsageError>() {
            // The arguments parsed one by one but do not fit together: a usage error, as clap's.
            Some(UsageError(why)) => {
                eprintln!("isochronctl {name}: error: {why}");
                ExitCode::from(2)
            }
            None => {
                eprintln!("isochronctl {name}: error: {e:#}");
                ExitCode::from(1)
            }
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
    let timeout = Duration::from_secs_f64(cli.timeout);
    let (kind, value) = match &cli.command {
        Command::Demo(_)
        | Command::Soak(_)
        | Command::Record(_)
        | Command::Export(_)
        | Command::Recover(_)
        | Command::Teach(_)
        | Command::View(_)
        | Command::Replay(_)
        | Command::Layouts
        | Command::Enums
        | Command::Services => {
            unreachable!("handled in main")
        }
        Command::Status | Command::Stats | Command::Wait { .. } => (ControlKind::Status, 0.0),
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
    if let Command::Wait { ready } = &cli.command {
        return wait(&client, *ready, timeout, cli.json);
    }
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
        _ => print_reply(&reply, false),
    }
    Ok(if reply.accepted == 1 { ExitCode::SUCCESS } else { ExitCode::from(4) })
}

/// `wait`: polls until the loop's first snapshot has reached the command side (every `status`
/// after this shows it), and with `ready` until a start would be taken or the motion runs.
fn wait(client: &Client, ready: bool, timeout: Duration, json: bool) -> Result<ExitCode, RequestError> {
    let since = Instant::now();
    loop {
        // Each request waits at most what is left of --timeout, so that the whole wait does too.
        let left = timeout.saturating_sub(since.elapsed()).max(Duration::from_millis(50));
        let reply = match client.request(ControlKind::Status, 0.0, left) {
            Ok(r) => Some(r),
            Err(RequestError::NoReply { .. }) if since.elapsed() < timeout => None,
            Err(e) => return Err(e),
        };
        if let Some(r) = &reply {
            let t = &r.telemetry;
            let running = t.lifecycle() == Ok(Lifecycle::Running);
            let answered = t.ticks > 0;
            if answered && (!ready || running || startable(t)) {
                if json {
                    print_reply(r, true);
                } else if ready {
                    println!("isochrond is ready: {}", lifecycle_text(t));
                } else {
                    println!("isochrond is running its loop: {}", lifecycle_text(t));
                }
                return Ok(ExitCode::SUCCESS);
            }
            if since.elapsed() >= timeout {
                if !answered {
                    eprintln!("isochronctl: isochrond answers but its loop has sent no snapshot within {timeout:?}");
                    return Ok(ExitCode::from(3));
                }
                eprintln!("isochronctl: not ready within {timeout:?}: {}", lifecycle_text(t));
                return Ok(ExitCode::from(4));
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_numeric_option_parses_safely() {
        let problems = ipc_types::cli::problems(&Cli::command());
        assert!(problems.is_empty(), "{problems:#?}");
    }
}
