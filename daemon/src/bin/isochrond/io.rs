//! The side thread: operator commands (iceoryx2 request-response), forwarding to the
//! simulator, telemetry publishing and logging. Everything that may block or format lives here.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use anyhow::Result;
use crossbeam_channel::{Receiver, Sender};
use ipc_types::{CommandReply, ControlCommand, ControlKind, SimCommand, SimCommandKind, Telemetry, fault, ports, text};
use isochron::feedback::CalibrationState;
use isochron::policy::TickParams;
use tracing::{info, warn};

use crate::rt::{Event, Update};

/// Accepted ranges of the operator's values.
pub const SPEED: (f64, f64) = (0.1, 2.0);
pub const SCALE: (f64, f64) = (0.2, 1.5);
pub const GAIN: (f64, f64) = (0.0, 100.0);
pub const ANOMALY_S: (f64, f64) = (0.0, 60.0);
pub const NOISE_N: (f64, f64) = (0.0, 500.0);

pub struct Side {
    handle: JoinHandle<()>,
}

/// What the side thread is given: its channels to the loop and the starting settings.
pub struct SideArgs {
    pub updates: Sender<Update>,
    pub events: Receiver<Event>,
    /// Where to record every tick, and the channel the ticks arrive on.
    pub record: Option<(std::path::PathBuf, Receiver<Event>)>,
    pub stop: Arc<AtomicBool>,
    pub params: TickParams,
    /// The policy has feedback (the DMP baseline has none to calibrate).
    pub has_feedback: bool,
}

impl Side {
    pub fn start(args: SideArgs) -> Result<Self> {
        let handle = std::thread::Builder::new().name("isochrond-io".into()).spawn(move || {
            if let Err(e) = serve(args) {
                warn!("command/telemetry thread stopped: {e:#}");
            }
        })?;
        Ok(Self { handle })
    }

    pub fn join(self) {
        let _ = self.handle.join();
    }
}

fn within(v: f64, (lo, hi): (f64, f64)) -> bool {
    v.is_finite() && v >= lo && v <= hi
}

struct State {
    params: TickParams,
    has_feedback: bool,
    /// The loop's latest snapshot (it sends one after every change it applies).
    telemetry: Telemetry,
}

/// Validates and carries out one command; the reply text says what happened or why not.
fn handle(
    cmd: &ControlCommand,
    st: &mut State,
    updates: &Sender<Update>,
    sim: &ports::Pub<SimCommand>,
) -> (bool, String) {
    if cmd.version != ipc_types::VERSION {
        return (false, format!("message version {} is not {}", cmd.version, ipc_types::VERSION));
    }
    let v = cmd.value;
    let refuse = |what: &str, (lo, hi): (f64, f64)| (false, format!("refused: {what} {v} is outside [{lo}, {hi}]"));
    // Forwards a command to the simulator; the reply says whether it could be sent.
    let to_sim = |c: SimCommand, what: String| match sim.loan_uninit().map(|s| s.write_payload(c).send()) {
        Ok(Ok(_)) => (true, format!("{what} sent to the simulator")),
        _ => (false, "the simulator's command channel is not available".to_string()),
    };
    match cmd.kind() {
        Ok(ControlKind::Status) => (true, "status".into()),
        Ok(ControlKind::Anomaly) => {
            if !within(v, ANOMALY_S) {
                return refuse("anomaly duration (s)", ANOMALY_S);
            }
            if !(cmd.at.is_finite() && cmd.at >= 0.0) {
                return (false, format!("refused: anomaly start time {} is not a time", cmd.at));
            }
            to_sim(SimCommand::new(SimCommandKind::ControlCut, [v, cmd.at, 0.0, 0.0]), format!("control cut of {v} s"))
        }
        Ok(ControlKind::ForceNoise) => {
            if !within(v, NOISE_N) {
                return refuse("force noise σ (N)", NOISE_N);
            }
            to_sim(SimCommand::new(SimCommandKind::ForceNoise, [v, 50.0, 0.0, 0.0]), format!("force noise σ = {v} N"))
        }
        Ok(ControlKind::SlowMotion) => {
            if !within(v, SPEED) {
                return refuse("speed factor", SPEED);
            }
            st.params.speed = v;
            push(updates, Update::Params(st.params), format!("speed factor {v}"))
        }
        Ok(ControlKind::Reshape) => {
            if !within(v, SCALE) {
                return refuse("scale", SCALE);
            }
            st.params.scale = v;
            push(updates, Update::Params(st.params), format!("scale {v}"))
        }
        Ok(ControlKind::Feedback) => {
            if v != 0.0 && v != 1.0 {
                return (false, format!("refused: feedback takes 1 (on) or 0 (off), not {v}"));
            }
            st.params.feedback = v == 1.0;
            push(
                updates,
                Update::Params(st.params),
                format!("feedback {}", if st.params.feedback { "on" } else { "off" }),
            )
        }
        Ok(ControlKind::FeedbackGain) => {
            if !within(v, GAIN) {
                return refuse("feedback gain (1/s)", GAIN);
            }
            if !st.has_feedback {
                return (false, "refused: the DMP baseline has no feedback gain".into());
            }
            // The loop rescales the configured gains (uniform or scaled) and keeps φ_ff and
            // the schedule.
            let r = push(updates, Update::Gain(v), format!("feedback gain {v} 1/s (shape and φ_ff kept)"));
            if r.0 {
                st.telemetry.feedback_gain = v;
            }
            r
        }
        Ok(ControlKind::Calibrate) => {
            if !st.has_feedback {
                return (false, "refused: the DMP baseline has no feedback to calibrate".into());
            }
            if st.telemetry.calibration == 1 {
                return (false, "refused: a calibration is already running".into());
            }
            let r = push(updates, Update::Calibrate, "calibration (feedback held off for the window)".into());
            if r.0 {
                st.telemetry.calibration = 1;
            }
            r
        }
        Err(k) => (false, format!("refused: unknown command kind {k}")),
    }
}

fn push(updates: &Sender<Update>, u: Update, what: String) -> (bool, String) {
    match updates.try_send(u) {
        Ok(()) => (true, format!("{what} applied")),
        Err(_) => (false, "the control loop is busy; try again".into()),
    }
}

fn serve(args: SideArgs) -> Result<()> {
    let SideArgs { updates, events, record, stop, params, has_feedback } = args;
    let node = ports::node("isochrond-io")?;
    let server = ports::control(&node)?
        .server_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("iceoryx2: create server: {e:?}"))?;
    let sim = ports::sim_command(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("iceoryx2: create publisher: {e:?}"))?;
    let telemetry = ports::telemetry(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("iceoryx2: create publisher: {e:?}"))?;
    let mut st = State { params, has_feedback, telemetry: Telemetry::default() };
    let mut recorder = match record {
        Some((path, rx)) => {
            let mut w =
                csv::Writer::from_path(&path).map_err(|e| anyhow::anyhow!("cannot create {}: {e}", path.display()))?;
            w.write_record(["state_seq", "t", "phase", "x_des", "y_des", "z_des", "faults"])?;
            Some((w, rx))
        }
        None => None,
    };
    let mut overrun_log = 0u64;
    let mut last_overrun_warn = std::time::Instant::now() - std::time::Duration::from_secs(10);
    let drain_ticks = |recorder: &mut Option<(csv::Writer<std::fs::File>, Receiver<Event>)>| -> Result<()> {
        if let Some((w, rx)) = recorder.as_mut() {
            while let Ok(Event::Tick { state_seq, sim_time, phase, desired, faults }) = rx.try_recv() {
                w.write_record([
                    state_seq.to_string(),
                    format!("{sim_time:.4}"),
                    format!("{phase:.6}"),
                    format!("{:.6}", desired[0]),
                    format!("{:.6}", desired[1]),
                    format!("{:.6}", desired[2]),
                    faults.to_string(),
                ])?;
            }
        }
        Ok(())
    };
    while !stop.load(Ordering::Relaxed) {
        drain_ticks(&mut recorder)?;
        while let Ok(ev) = events.try_recv() {
            match ev {
                Event::Telemetry(t) => {
                    st.telemetry = t;
                    if let Ok(s) = telemetry.loan_uninit() {
                        let _ = s.write_payload(t).send();
                    }
                }
                Event::Tick { .. } => {}
                Event::Calibration(c) => match c {
                    CalibrationState::Refused(_) => warn!("lag calibration {c}; keeping the last good lag"),
                    _ => info!("lag calibration {c}"),
                },
                Event::Overrun { missed } => {
                    overrun_log += missed;
                    if last_overrun_warn.elapsed().as_secs() >= 5 {
                        warn!(
                            "deadline overruns: {overrun_log} missed cycles in the last {:.0} s",
                            last_overrun_warn.elapsed().as_secs_f64().min(9999.0)
                        );
                        overrun_log = 0;
                        last_overrun_warn = std::time::Instant::now();
                    }
                }
                Event::Faults { now, before } => {
                    let names = |f: u32| {
                        let mut v = vec![];
                        for (bit, n) in [
                            (fault::STALE_STATE, "stale state"),
                            (fault::BAD_STATE, "bad state"),
                            (fault::LIMIT, "limit"),
                            (fault::OVERRUN, "overrun"),
                        ] {
                            if f & bit != 0 {
                                v.push(n);
                            }
                        }
                        if v.is_empty() { "none".to_string() } else { v.join(", ") }
                    };
                    if now != 0 {
                        warn!("fault: {} (holding the last safe target where needed)", names(now));
                    } else {
                        info!("faults cleared (were: {})", names(before));
                    }
                }
            }
        }
        while let Ok(Some(req)) = server.receive() {
            let cmd = *req.payload();
            let (accepted, message) = handle(&cmd, &mut st, &updates, &sim);
            info!("command {:?} {} → {}", cmd.kind(), cmd.value, message);
            let mut t = st.telemetry;
            t.speed = st.params.speed;
            t.scale = st.params.scale;
            t.feedback_on = st.params.feedback as u32;
            let reply = CommandReply {
                version: ipc_types::VERSION,
                accepted: accepted as u32,
                message: text(&message),
                telemetry: t,
            };
            let _ = req.send_copy(reply);
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // The loop has stopped or is stopping: keep what it recorded.
    std::thread::sleep(std::time::Duration::from_millis(20));
    drain_ticks(&mut recorder)?;
    if let Some((w, _)) = recorder.as_mut() {
        w.flush()?;
    }
    Ok(())
}
