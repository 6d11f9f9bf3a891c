//! The side thread: operator commands (the control service) and their log, forwarding to the
//! simulator, the run's manifest, telemetry publishing and logging. Everything that may block
//! or format lives here; what a command does is decided in `isochron_runtime::commands`.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use anyhow::{Result, bail};
use crossbeam_channel::{Receiver, Sender};
use ipc_types::ports::{ControlServer, IpcError, Node, Publisher};
use ipc_types::{
    CommandRecord, CommandReply, ControlCommand, Lifecycle, PolicyKind, RunManifest, SimCommand, Telemetry, fault, text,
};
use isochron_control::feedback::CalibrationState;
use isochron_control::policy::TickParams;
use isochron_runtime::commands::{Action, Commands};
use isochron_runtime::{Event, Reloaded, Update};
use tracing::{error, info, warn};

pub struct Side {
    handle: JoinHandle<()>,
}

/// What the side thread is given: its channels to the loop and the starting settings.
pub struct SideArgs {
    pub updates: Sender<Update>,
    pub events: Receiver<Event>,
    /// What this controller runs, published once for recorders (None: too large to publish).
    pub manifest: Option<Box<RunManifest>>,
    pub stop: Arc<AtomicBool>,
    pub params: TickParams,
    pub policy: PolicyKind,
    /// `[lifecycle] max_start_distance_rad`.
    pub max_start_distance_rad: f64,
}

impl Side {
    /// Starts the side thread and waits until it holds the command service: a second
    /// controller for the same robot fails here, before its loop sends anything.
    pub fn start(args: SideArgs) -> Result<Self> {
        let (opened_tx, opened_rx) = crossbeam_channel::bounded::<Result<(), IpcError>>(1);
        let handle = std::thread::Builder::new().name("isochrond-io".into()).spawn(move || {
            let ports = open_ports();
            // `start` waits on the other end until it hears; had it gone, there is nobody to tell.
            let ports = match ports {
                Ok(p) => {
                    let _ = opened_tx.send(Ok(()));
                    p
                }
                Err(e) => {
                    let _ = opened_tx.send(Err(e));
                    return;
                }
            };
            if let Err(e) = serve(args, ports) {
                error!("command/telemetry thread stopped: {e:#}");
            }
        })?;
        match opened_rx.recv() {
            Ok(Ok(())) => Ok(Self { handle }),
            Ok(Err(e)) => Err(anyhow::Error::new(e).context("cannot open the command service")),
            Err(_) => bail!("the command thread ended during start-up"),
        }
    }

    pub fn join(self) {
        if self.handle.join().is_err() {
            error!("the command/telemetry thread panicked: the last commands may not have been answered");
        }
    }
}

struct SidePorts {
    _node: Node,
    server: ControlServer,
    sim: Publisher<SimCommand>,
    telemetry: Publisher<Telemetry>,
    control_log: Publisher<CommandRecord>,
    manifest: Publisher<RunManifest>,
}

fn open_ports() -> Result<SidePorts, IpcError> {
    let node = Node::new("isochrond-io")?;
    let server = node.control()?.server()?;
    let sim = node.sim_commands()?.publisher()?;
    let telemetry = node.telemetry()?.publisher()?;
    let control_log = node.control_log()?.publisher()?;
    let manifest = node.manifest()?.publisher()?;
    Ok(SidePorts { _node: node, server, sim, telemetry, control_log, manifest })
}

/// Carries out one command; the reply text says what happened or why not.
fn handle(
    cmd: &ControlCommand,
    st: &mut Commands,
    updates: &Sender<Update>,
    sim: &Publisher<SimCommand>,
) -> (bool, String) {
    let decision = st.decide(cmd);
    let Some(action) = decision.action else {
        return (false, decision.message);
    };
    let done = match &action {
        Action::Reply => Ok(decision.message),
        Action::Loop(u) => match updates.try_send(u.clone()) {
            // A start or a hold says what it does; the loop decides it on its next state.
            Ok(()) if matches!(u, Update::Start | Update::Hold) => Ok(decision.message),
            Ok(()) => Ok(format!("{} applied", decision.message)),
            Err(_) => Err("the control loop is busy; try again".to_string()),
        },
        Action::Sim(c) => match sim.send(*c) {
            Ok(()) => Ok(format!("{} sent to the simulator", decision.message)),
            Err(e) => Err(format!("the simulator's command channel is not available: {e}")),
        },
    };
    match done {
        Ok(message) => {
            st.carried_out(&action);
            (true, message)
        }
        Err(message) => (false, message),
    }
}

/// What a SIGHUP's reload changed, as the loop applied it.
fn log_reload(r: &Reloaded) {
    let lag = r.lag_s.map(|t| format!(", lag τ = {t:.3} s by hand")).unwrap_or_default();
    if r.refused().is_none() {
        info!("SIGHUP: reloaded: gains (g = {} 1/s){lag}, limits", r.gain);
        return;
    }
    // Each part's outcome: refused (why) or reloaded; a lag not in the file is neither.
    let parts =
        [("gains", Some(r.gains_refused)), ("lag", r.lag_s.map(|_| r.lag_refused)), ("limits", Some(r.limits_refused))];
    for (part, outcome) in parts {
        match outcome {
            Some(Some(why)) => warn!("SIGHUP: the {part} were not reloaded, the running ones stay: {why}"),
            Some(None) => info!("SIGHUP: the {part} were reloaded"),
            None => {}
        }
    }
}

fn serve(args: SideArgs, ports: SidePorts) -> Result<()> {
    let SideArgs { updates, events, manifest, stop, params, policy, max_start_distance_rad } = args;
    let SidePorts { server, sim, telemetry, control_log, manifest: manifest_port, .. } = &ports;
    // Until it fails once: a warning every pass would bury the log.
    let mut keep_manifest = manifest.is_some();
    if let Some(m) = manifest {
        manifest_port.send(*m)?;
    }
    let mut st = Commands::new(params, policy, max_start_distance_rad);
    let mut commands_answered = 0u64;
    let (mut overrun_log, mut skipped_log) = (0u64, 0u64);
    let mut last_overrun_warn = std::time::Instant::now() - std::time::Duration::from_secs(10);
    let mut last_telemetry_warn = last_overrun_warn;
    while !stop.load(Ordering::Relaxed) {
        while let Ok(ev) = events.try_recv() {
            match ev {
                Event::Telemetry(t) => {
                    st.telemetry = t;
                    if let Err(e) = telemetry.send(t)
                        && last_telemetry_warn.elapsed().as_secs() >= 5
                    {
                        warn!("telemetry not published (status and recordings miss it): {e}");
                        last_telemetry_warn = std::time::Instant::now();
                    }
                }
                Event::PortFailed(port) if port == "tick record output" => {
                    warn!("the {port} failed; the loop runs on without introspection")
                }
                Event::PortFailed(port) => warn!("the {port} failed; holding as for a stale state"),
                Event::UpdateRefused(why) => warn!("the policy refused an accepted command: {why}"),
                Event::Reloaded(r) => log_reload(&r),
                Event::StartRefused(r) => warn!("start refused, holding: {r}"),
                Event::Lifecycle(Lifecycle::Running) => info!("running: the motion starts from where the robot is"),
                Event::Lifecycle(Lifecycle::Holding) => {
                    info!("holding: the robot is brought to rest; `isochronctl start` starts the motion again")
                }
                Event::LagExceedsToolLead { tau, lead_s } => warn!(
                    "the calibrated lag τ = {:.0} ms is at least [limits] max_tool_lead_s = {:.0} ms: the tool-lead \
                     bound will slow the robot; raise max_tool_lead_s above τ",
                    tau * 1e3,
                    lead_s * 1e3
                ),
                Event::Calibration(c) => match c {
                    CalibrationState::Refused(_) => warn!("lag calibration {c}; keeping the last good lag"),
                    _ => info!("lag calibration {c}"),
                },
                Event::Overrun { missed, skipped } => {
                    overrun_log += missed;
                    skipped_log += skipped;
                    if last_overrun_warn.elapsed().as_secs() >= 5 {
                        warn!(
                            "deadline overruns: {overrun_log} missed cycles in the last {:.0} s, {skipped_log} of \
                             them skipped (a stall beyond the stale limit), the rest ticked late",
                            last_overrun_warn.elapsed().as_secs_f64().min(9999.0)
                        );
                        (overrun_log, skipped_log) = (0, 0);
                        last_overrun_warn = std::time::Instant::now();
                    }
                }
                Event::Faults { now, before } => {
                    let names = |f: u32| {
                        let v = fault::names(f);
                        if v.is_empty() { "none".to_string() } else { v.join(", ") }
                    };
                    if now != 0 {
                        warn!("fault: {}", ipc_types::fault::explained(now).join("; "));
                    } else {
                        info!("faults cleared (were: {})", names(before));
                    }
                }
            }
        }
        while let Some(req) = server.receive()? {
            let cmd = req.command;
            let (accepted, message) = handle(&cmd, &mut st, &updates, sim);
            info!("command {:?} {} → {}", cmd.kind(), cmd.value, message);
            commands_answered += 1;
            let record = CommandRecord {
                version: ipc_types::VERSION,
                accepted: accepted as u32,
                seq: commands_answered,
                stamp_ns: ipc_types::clock::now_ns(),
                command: cmd,
                message: text(&message),
            };
            if let Err(e) = control_log.send(record) {
                warn!("cannot publish the command on the control log: {e}");
            }
            req.reply(CommandReply {
                version: ipc_types::VERSION,
                accepted: accepted as u32,
                message: text(&message),
                telemetry: st.snapshot(),
            });
        }
        if keep_manifest && let Err(e) = manifest_port.update_connections() {
            warn!("cannot hand the run manifest to new subscribers: {e}; late recorders will lack it");
            keep_manifest = false;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    Ok(())
}
