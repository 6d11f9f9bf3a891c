//! `isochronctl teach`: demonstrations taken on the arm. It puts the robot in freedrive, records
//! each take into a file of its own (`take-1.mcap`, …: every service, as `isochronctl record`
//! does), with a clear start and stop for each, and leaves freedrive at the end, the arm held
//! where it was let go. The takes train a model with `[data] recordings` (docs/teach.md).
//!
//! The robot side enters freedrive its own way: `ur5e-sim` on `sim/command`, a UR through
//! `isochron-rtde bridge` (the servo program's `freedrive_mode()`).
//!
//! A person guides the arm: each take starts on Enter and ends on Enter or after `--take`. With
//! `--hand` the simulator's simulated hand guides it instead (`[hand]` of its config): each
//! take is `--take` long, the next after `--rest`.

use std::io::BufRead;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use ipc_types::ports::Node;
use ipc_types::{RobotState, SimCommand, SimCommandKind, state_flags};
use isochron_record::RecordingSummary;

#[derive(Args)]
pub struct TeachArgs {
    /// How many takes.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub takes: u32,
    /// Each take's length, at most (a duration: 20s, 1min); a person may end one sooner with
    /// Enter.
    #[arg(long, default_value = "20", value_parser = ipc_types::cli::positive_seconds, allow_negative_numbers = true)]
    pub take: f64,
    /// With --hand, the rest between takes (a duration).
    #[arg(long, default_value = "2", value_parser = ipc_types::cli::seconds, allow_negative_numbers = true)]
    pub rest: f64,
    /// Where the takes go: DIR/take-1.mcap, DIR/take-2.mcap, …
    #[arg(long, default_value = "out/teach")]
    pub out: PathBuf,
    /// The simulator's simulated hand guides each take, not a person (ur5e-sim only).
    #[arg(long)]
    pub hand: bool,
}

/// One take recorded.
#[derive(Debug, Clone)]
pub struct Take {
    pub path: PathBuf,
    pub summary: RecordingSummary,
}

/// How long to wait for the robot's first state, and for it to report freedrive.
const ROBOT_TIMEOUT: Duration = Duration::from_secs(5);

/// After a hand take's end, how long the recording goes on (the arm comes to rest).
const AFTER_HAND_S: f64 = 0.5;

/// Sends freedrive off when dropped: a teach that fails or is interrupted leaves the arm held.
struct Freedrive<'a> {
    commands: &'a ipc_types::ports::Publisher<SimCommand>,
}

impl Drop for Freedrive<'_> {
    fn drop(&mut self) {
        if let Err(e) = self.commands.send(SimCommand::new(SimCommandKind::Freedrive, [0.0; 4])) {
            eprintln!("isochronctl teach: could not leave freedrive ({e}); leave it at the robot");
        }
    }
}

/// The newest state within `timeout` that satisfies `ok`.
fn wait_state(
    states: &ipc_types::ports::Receiver<RobotState>,
    timeout: Duration,
    ok: impl Fn(&RobotState) -> bool,
) -> Result<Option<RobotState>> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Some(s) = states.latest()? {
            if ok(&s) {
                return Ok(Some(s));
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(None)
}

/// Records `path` in `namespace` until `stop` is set or `seconds` pass, on a thread of its own
/// (the recorder's ports belong to its thread); returns once it has subscribed.
fn start_recorder(
    path: PathBuf,
    namespace: String,
    seconds: f64,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<Result<RecordingSummary>>> {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let recording = stop.clone();
    let handle = std::thread::Builder::new().name("teach-recorder".into()).spawn(move || {
        isochron_record::record(&path, &namespace, Some(Duration::from_secs_f64(seconds)), &recording, || {
            // The receiver waits for this; if it is gone the take is being abandoned anyway.
            let _ignored = ready_tx.send(());
        })
    })?;
    if ready_rx.recv_timeout(Duration::from_secs(10)).is_err() {
        stop.store(true, Ordering::Relaxed);
        return match handle.join() {
            Ok(Err(e)) => Err(e.context("the take's recorder could not start")),
            _ => bail!("the take's recorder did not start within 10 s"),
        };
    }
    Ok(handle)
}

/// Waits for Enter on stdin, for at most `timeout` (None: it came).
fn enter_within(lines: &std::sync::mpsc::Receiver<()>, timeout: Duration) -> bool {
    lines.recv_timeout(timeout).is_ok()
}

pub fn run(a: &TeachArgs) -> Result<Vec<Take>> {
    let namespace = ipc_types::service::namespace();
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let node = Node::in_namespace(&namespace, &format!("isochronctl-teach-{}", std::process::id()))?;
    let states = node.robot_state()?.receiver()?;
    let commands = node.sim_commands()?.publisher()?;
    if wait_state(&states, ROBOT_TIMEOUT, |_| true)?.is_none() {
        bail!(
            "no robot states in namespace '{namespace}' within {} s: start ur5e-sim (or the robot's bridge) first",
            ROBOT_TIMEOUT.as_secs()
        );
    }
    commands.send(SimCommand::new(SimCommandKind::Freedrive, [1.0, 0.0, 0.0, 0.0]))?;
    let _freedrive = Freedrive { commands: &commands };
    if wait_state(&states, ROBOT_TIMEOUT, |s| s.flags & state_flags::FREEDRIVE != 0)?.is_none() {
        bail!(
            "the robot did not report freedrive within {} s: ur5e-sim enters it on `sim/command`, a UR through \
             `isochron-rtde bridge` (its servo program's freedrive_mode(); not a `--read-only` bridge, which sends \
             the robot nothing); the ROS 2 bridge cannot put an arm in freedrive yet (there: the pendant's \
             freedrive button, and `isochronctl record` for each take)",
            ROBOT_TIMEOUT.as_secs()
        );
    }
    eprintln!("freedrive on: the arm is free to guide");
    // Enter on stdin, line by line, for a person's starts and stops.
    let (line_tx, lines) = std::sync::mpsc::channel();
    if !a.hand {
        std::thread::spawn(move || {
            for _ in std::io::stdin().lock().lines() {
                if line_tx.send(()).is_err() {
                    break;
                }
            }
        });
    }
    let mut takes = Vec::new();
    for k in 1..=a.takes {
        let path = a.out.join(format!("take-{k}.mcap"));
        let stop = Arc::new(AtomicBool::new(false));
        let length = if a.hand { a.take + AFTER_HAND_S } else { a.take };
        if a.hand {
            if k > 1 {
                std::thread::sleep(Duration::from_secs_f64(a.rest));
            }
        } else {
            eprintln!("take {k} of {}: press Enter to start", a.takes);
            if !enter_within(&lines, Duration::from_secs(3600)) {
                bail!("no Enter for an hour: teach ends");
            }
        }
        let recorder = start_recorder(path.clone(), namespace.clone(), length, stop.clone())?;
        if a.hand {
            commands.send(SimCommand::new(SimCommandKind::HandTake, [a.take, 0.0, 0.0, 0.0]))?;
            eprintln!("take {k} of {}: the simulated hand guides the arm for {:.1} s", a.takes, a.take);
        } else {
            eprintln!(
                "take {k} of {}: recording; guide the arm, Enter ends the take (at most {:.0} s)",
                a.takes, a.take
            );
            if enter_within(&lines, Duration::from_secs_f64(a.take)) {
                stop.store(true, Ordering::Relaxed);
            }
        }
        let summary = match recorder.join() {
            Ok(r) => r.with_context(|| format!("take {k}: {}", path.display()))?,
            Err(_) => bail!("take {k}: the recorder's thread panicked"),
        };
        eprintln!(
            "take {k}: {} states over {:.1} s into {}",
            summary.received(isochron_record::topic::STATE),
            summary.seconds,
            path.display()
        );
        takes.push(Take { path, summary });
    }
    Ok(takes)
}
