//! `isochronctl`: operate isochrond from the shell, record, export and replay runs, and run the
//! one-command demo.
//!
//! Exit status: 0 done, 1 error, 2 usage, 3 the daemon is not running, 4 command refused, 5 a
//! replay that does not match its recording, 6 a replay that matched until it had to stop.

mod client;
mod demo;
mod procs;
mod recording;
mod replay;
mod soak;
mod view;

use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{CommandFactory, Parser, Subcommand, ValueEnum};
use ipc_types::LagSource;
use ipc_types::ports::RequestError;
use ipc_types::{CommandReply, ControlKind, Lifecycle, PolicyKind, Telemetry, cli, text_str};
use isochron_control::feedback::GAIN_RANGE;
use isochron_runtime::commands::{NOISE_N, SCALE, SPEED};

use crate::client::Client;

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

/// Arguments that parse one by one but do not fit together (a demo's cut past its end): exit
/// 2, as for any other usage error.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct UsageError(pub String);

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
/// the recordings use (the `Telemetry`'s, `ipc_types::json`).
fn telemetry_json(r: &CommandReply) -> serde_json::Value {
    use ipc_types::json::Field;
    let mut v = r.telemetry.to_json();
    if let serde_json::Value::Object(m) = &mut v {
        m.insert("accepted".into(), (r.accepted == 1).into());
        m.insert("message".into(), text_str(&r.message).into());
    }
    v
}

fn policy_name(t: &Telemetry) -> &'static str {
    t.policy().map(PolicyKind::name).unwrap_or("unknown")
}

fn lag_source(t: &Telemetry) -> &'static str {
    t.lag_source().map(LagSource::name).unwrap_or("unknown")
}

fn calibration_name(t: &Telemetry) -> &'static str {
    t.calibration().map(ipc_types::CalibrationStatus::name).unwrap_or("unknown")
}

/// The joint's name (0 = base … 5 = wrist 3).
fn joint_name(j: u32) -> &'static str {
    ur5e::UR5E.joints.get(j as usize).map(|j| j.name).unwrap_or("unknown joint")
}

/// The lifecycle line of the status: running (and what the robot reports while it does), or
/// holding and what a start would do now.
fn lifecycle_text(t: &Telemetry) -> String {
    use ipc_types::state_flags::{CONTROL_CUT, STOPPED};
    let stopped = t.faults & ipc_types::fault::ROBOT_STOPPED != 0 || t.state_flags & STOPPED != 0;
    let stop_names = || ipc_types::state_flags::names(t.state_flags & STOPPED).join(", ");
    match t.lifecycle() {
        Ok(Lifecycle::Running) if stopped => format!(
            "running, the robot reports a stop ({}): its position is held, and the motion goes on when the stop is \
             cleared",
            stop_names()
        ),
        Ok(Lifecycle::Running) if t.state_flags & CONTROL_CUT != 0 => {
            "running, control cut: the robot does not follow targets; the feedback holds the phase until it does".into()
        }
        Ok(Lifecycle::Running) => "running".into(),
        Ok(Lifecycle::Holding) if t.start_distance_rad < 0.0 => {
            "holding, no recent robot state: a start would be refused until the robot (ur5e-sim, the RTDE bridge) \
             publishes states"
                .into()
        }
        Ok(Lifecycle::Holding) if stopped => format!(
            "holding, the robot reports a stop ({}): a start would be refused; clear the stop first",
            stop_names()
        ),
        Ok(Lifecycle::Holding) if t.start_distance_rad > t.max_start_distance_rad => format!(
            "holding: joint {} ({}) is {:.3} rad from the start pose (or where it was held), beyond \
             max_start_distance_rad = {} rad: a start would be refused; move the robot there first",
            t.start_joint,
            joint_name(t.start_joint),
            t.start_distance_rad,
            t.max_start_distance_rad
        ),
        Ok(Lifecycle::Holding) => format!(
            "holding: the robot is {:.3} rad from the start pose (or where it was held), within {} rad; \
             `isochronctl start` starts the motion",
            t.start_distance_rad, t.max_start_distance_rad
        ),
        Err(_) => "lifecycle unknown".into(),
    }
}

/// The feedback's state: on, off, or on but held off by a running calibration.
fn feedback_text(t: &Telemetry) -> &'static str {
    match (t.feedback_on == 1, t.calibration() == Ok(ipc_types::CalibrationStatus::Running)) {
        (true, true) => "on, held off while the calibration measures",
        (true, false) => "on",
        (false, _) => "off",
    }
}

/// The phase as a point of the cycle (wrapped) and the cycles run, or none before the first
/// start.
fn phase_text(t: &Telemetry) -> String {
    if !t.phase.is_finite() {
        return "no phase yet (the motion has not run)".into();
    }
    if t.phase_period > 0.0 {
        let cycles = (t.phase / t.phase_period).floor();
        let wrapped = t.phase - cycles * t.phase_period;
        format!("phase {wrapped:.3} of {:.3} rad, cycle {cycles:.0}", t.phase_period)
    } else {
        format!("phase {:.3} rad", t.phase)
    }
}

/// The calibration's state, with what a running one is doing.
fn calibration_text(t: &Telemetry) -> String {
    match t.calibration {
        1 if t.calibration_progress <= 0.0 => "running (waiting for the robot to settle onto the cycle)".into(),
        1 => format!("running ({:.0} % of its window measured)", t.calibration_progress * 100.0),
        _ => calibration_name(t).into(),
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
        "{}\npolicy {}, {} mode, rate {:.0} Hz, {} ticks, {} overruns, faults: {}\nfeedback {}, speed {}, scale {}\n{}, {tracking}",
        lifecycle_text(t),
        policy_name(t),
        t.mode().map(|m| m.name()).unwrap_or("unknown"),
        t.rate_hz,
        t.ticks,
        t.overruns,
        if faults.is_empty() { "none".to_string() } else { faults.join(", ") },
        feedback_text(t),
        t.speed,
        t.scale,
        phase_text(t),
    );
    if t.policy().is_ok_and(PolicyKind::has_feedback) {
        s += &format!("\ngain g = {} 1/s (schedule now ×{:.2}), ", t.feedback_gain, t.gain_schedule);
        if t.lag_source() == Ok(LagSource::None) {
            s += &format!("lag τ not known yet; calibration {}", calibration_text(t));
        } else {
            s += &format!(
                "lag τ = {:.0} ms ({}), phase bias {:+.3} rad, residual {:+.3} rad; calibration {}",
                t.lag_s * 1e3,
                lag_source(t),
                t.phase_bias,
                t.phase_residual,
                calibration_text(t)
            );
        }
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

/// Whether a start would be taken now: a robot state near a start pose, no reported stop.
fn startable(t: &Telemetry) -> bool {
    t.lifecycle() == Ok(Lifecycle::Holding)
        && t.start_distance_rad >= 0.0
        && t.start_distance_rad <= t.max_start_distance_rad
        && t.faults & ipc_types::fault::ROBOT_STOPPED == 0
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
        let t = Telemetry {
            ticks: 10,
            lifecycle: Lifecycle::Holding.into(),
            start_distance_rad: 0.0123,
            max_start_distance_rad: 0.2,
            phase: f64::NAN,
            ..t
        };
        let text = status_text(&t);
        assert!(text.starts_with("holding: the robot is 0.012 rad from the start pose"), "{text}");
        assert!(text.contains("`isochronctl start` starts the motion") && text.contains("no phase yet"), "{text}");
        let far = Telemetry { start_distance_rad: 0.5, start_joint: 2, ..t };
        let text = status_text(&far);
        assert!(text.contains("joint 2 (elbow) is 0.500 rad") && text.contains("a start would be refused"), "{text}");
        assert!(!text.contains("`isochronctl start` starts"), "{text}");
        let stopped = Telemetry { faults: ipc_types::fault::ROBOT_STOPPED, ..t };
        assert!(status_text(&stopped).contains("a start would be refused; clear the stop"));
        let t = Telemetry { start_distance_rad: -1.0, ..t };
        assert!(status_text(&t).starts_with("holding, no recent robot state"), "{}", status_text(&t));
        let t = Telemetry { lifecycle: Lifecycle::Running.into(), ..t };
        assert!(status_text(&t).starts_with("running\n"), "{}", status_text(&t));
        let cut = Telemetry { state_flags: ipc_types::state_flags::CONTROL_CUT, ..t };
        assert!(status_text(&cut).starts_with("running, control cut"), "{}", status_text(&cut));
    }

    #[test]
    fn the_status_shows_no_placeholder_as_a_measurement() {
        let t = Telemetry {
            ticks: 10,
            policy: PolicyKind::PhaseAmplitude.into(),
            lifecycle: Lifecycle::Running.into(),
            feedback_on: 1,
            calibration: 1,
            phase: 4.0 * std::f64::consts::TAU + 1.0,
            phase_period: std::f64::consts::TAU,
            ..Default::default()
        };
        let text = status_text(&t);
        assert!(text.contains("feedback on, held off while the calibration measures"), "{text}");
        assert!(text.contains("phase 1.000 of 6.283 rad, cycle 4"), "{text}");
        assert!(text.contains("lag τ not known yet; calibration running (waiting for the robot to settle"), "{text}");
        assert!(!text.contains("τ = 0 ms") && !text.contains("bias"), "{text}");
        let t = Telemetry { calibration: 2, lag_source: 2, lag_s: 0.2, calibration_progress: 0.0, ..t };
        let text = status_text(&t);
        assert!(text.contains("feedback on,") && text.contains("lag τ = 200 ms (calibrated)"), "{text}");
    }

    #[test]
    fn every_numeric_option_parses_safely() {
        let problems = ipc_types::cli::problems(&Cli::command());
        assert!(problems.is_empty(), "{problems:#?}");
    }
}
