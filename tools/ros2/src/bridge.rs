//! The bridge's loop: isochrond's services in, ROS 2 topics out (the crate's table).
//!
//! It sleeps on the robot state's event and forwards each state as it arrives, so a state
//! reaches `/joint_states` within a wake-up; ticks, targets and telemetry follow on the same
//! pass. Reliable topics never block the loop: a sample that a slow subscriber has no room for
//! is dropped and counted.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;
use ipc_types::ports::{Node as IpcNode, Receiver, Subscriber};
use ipc_types::{PdTarget, Percentiles, RobotState, Telemetry, TickRecord, clock, fault};
use isochron_record::ros2::msg::{
    Clock, DiagnosticArray, DiagnosticStatus, Header, JointState, KeyValue, PoseStamped, Tick, Time,
};
use isochron_record::ros2::topic;
use ros2_client::WriteError;
use ros2_client::{Node, Publisher, QosProfile};

use crate::commands::Commands;
use crate::graph::{BridgeOptions, publisher, reliable_qos, ros_node, sensor_qos};
use crate::robot::{RobotOptions, RobotSide, RobotSummary};

/// What the bridge has forwarded.
#[derive(Debug, Default, Clone)]
pub struct BridgeSummary {
    pub seconds: f64,
    pub states: u64,
    pub targets: u64,
    pub ticks: u64,
    pub diagnostics: u64,
    pub service_calls: u64,
    /// Samples that a reliable topic had no room for.
    pub dropped: u64,
    /// From a state's stamp (the robot side's publish) to its `/joint_states` write, µs.
    pub state_latency: Percentiles,
}

impl std::fmt::Display for BridgeSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let l = &self.state_latency;
        let states = match l.count {
            0 => format!("{} robot states (/joint_states is the robot's own)", self.states),
            _ => format!(
                "{} joint states (robot state → /joint_states p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs)",
                self.states, l.p50, l.p99, l.max
            ),
        };
        write!(
            f,
            "bridged {:.1} s: {states}, {} targets, {} ticks, {} diagnostics, {} service calls, {} dropped",
            self.seconds, self.targets, self.ticks, self.diagnostics, self.service_calls, self.dropped
        )
    }
}

/// The iceoryx2 side: every state, target, tick and telemetry snapshot of the namespace, read
/// without claiming anything.
struct Inputs {
    _node: IpcNode,
    states: Receiver<RobotState>,
    targets: Receiver<PdTarget>,
    ticks: Subscriber<TickRecord>,
    telemetry: Subscriber<Telemetry>,
}

impl Inputs {
    fn open() -> Result<Self> {
        let node = IpcNode::new(&format!("isochron-ros2-{}", std::process::id()))?;
        Ok(Self {
            states: node.robot_state()?.recording_receiver()?,
            targets: node.pd_target()?.recording_receiver()?,
            ticks: node.ticks()?.subscriber()?,
            telemetry: node.telemetry()?.subscriber()?,
            _node: node,
        })
    }
}

/// The ROS 2 side.
struct Outputs {
    /// None where the robot publishes its own ([`crate::robot`]).
    joint_states: Option<Publisher<JointState>>,
    tool_pose: Publisher<PoseStamped>,
    joint_targets: Publisher<JointState>,
    tick: Publisher<Tick>,
    diagnostics: Publisher<DiagnosticArray>,
    clock: Option<Publisher<Clock>>,
}

impl Outputs {
    fn create(node: &mut Node, opts: &BridgeOptions, joint_states: bool) -> Result<Self> {
        let ns = &opts.namespace;
        Ok(Self {
            joint_states: match joint_states {
                true => Some(publisher(node, ns, topic::JOINT_STATES, ("sensor_msgs", "JointState"), sensor_qos())?),
                false => None,
            },
            tool_pose: publisher(node, ns, topic::TOOL_POSE, ("geometry_msgs", "PoseStamped"), sensor_qos())?,
            joint_targets: publisher(node, ns, topic::JOINT_TARGETS, ("sensor_msgs", "JointState"), reliable_qos(10))?,
            tick: publisher(node, ns, topic::TICK, ("isochron_msgs", "Tick"), reliable_qos(50))?,
            diagnostics: publisher(node, ns, "/diagnostics", ("diagnostic_msgs", "DiagnosticArray"), reliable_qos(10))?,
            // A robot on the graph keeps its own clock: only the simulator's is published.
            clock: match opts.use_sim_time && joint_states {
                true => {
                    Some(publisher(node, ns, "/clock", ("rosgraph_msgs", "Clock"), QosProfile::subscription_default())?)
                }
                false => None,
            },
        })
    }
}

/// A write's outcome: a full reliable window is a drop, anything else an error.
fn sent<M>(result: Result<(), WriteError<M>>, dropped: &mut u64, topic: &str) -> Result<()> {
    match result {
        Ok(()) => Ok(()),
        Err(WriteError::WouldBlock { .. }) => {
            *dropped += 1;
            Ok(())
        }
        Err(e) => Err(anyhow::anyhow!("cannot publish on {topic}: {e}")),
    }
}

/// Header stamps: a sender's CLOCK_MONOTONIC stamp on the Unix clock, or the simulator's clock.
struct Stamps {
    /// Turns the senders' stamps into Unix time.
    unix: clock::UnixOffset,
    sim_time: bool,
    /// The newest state's simulated time, s.
    last_sim_time: f64,
}

impl Stamps {
    fn of(&self, stamp_ns: u64) -> Time {
        if self.sim_time {
            Time::of_seconds(self.last_sim_time)
        } else {
            Time::of_unix_ns(self.unix.unix_ns_or_now(stamp_ns))
        }
    }
}

/// The controller's telemetry as one `DiagnosticStatus`: OK without faults, WARN for overruns
/// or a held limit, ERROR for a robot that is stale, stopped, or not one robot.
pub fn diagnostic(t: &Telemetry, hardware_id: &str) -> DiagnosticStatus {
    let serious = t.faults & !(fault::OVERRUN | fault::LIMIT);
    let level = if t.faults == 0 {
        0
    } else if serious == 0 {
        1
    } else {
        2
    };
    let lifecycle = t.lifecycle().map(|l| l.name()).unwrap_or("starting");
    let faults = fault::names(t.faults);
    let faults = if faults.is_empty() { "none".to_string() } else { faults.join(", ") };
    let kv = |key: &str, value: String| KeyValue { key: key.into(), value };
    let p = |p: &Percentiles| format!("{:.0}", p.p99);
    let mut values = vec![
        kv("lifecycle", lifecycle.into()),
        kv("mode", t.mode().map(|m| m.name()).unwrap_or("unknown").into()),
        kv("policy", t.policy().map(|m| m.name()).unwrap_or("unknown").into()),
        kv("faults", faults.clone()),
        kv("loop rate (Hz)", format!("{:.2}", t.rate_hz)),
        kv("ticks", t.ticks.to_string()),
        kv("overruns", t.overruns.to_string()),
        kv("feedback", if t.feedback_on == 1 { "on" } else { "off" }.into()),
        kv("feedback gain (1/s)", format!("{}", t.feedback_gain)),
        kv("phase speed", format!("{}", t.speed)),
        kv("motion scale", format!("{}", t.scale)),
        kv("phase (rad)", if t.phase.is_finite() { format!("{:.4}", t.phase) } else { "none yet".into() }),
        kv("wake latency p99 (µs)", p(&t.wake_latency)),
        kv("tick compute p99 (µs)", p(&t.compute)),
        kv("state age p99 (µs)", p(&t.state_age)),
    ];
    if t.tracking_error >= 0.0 {
        values.push(kv("tracking error (mm)", format!("{:.1}", t.tracking_error * 1e3)));
    }
    DiagnosticStatus {
        level,
        name: "isochron: controller".into(),
        message: format!("{lifecycle}, faults: {faults}"),
        hardware_id: hardware_id.into(),
        values,
    }
}

/// The controller counts as gone when neither a tick record (50 Hz while it runs) nor a
/// telemetry snapshot (10 Hz while it holds) came for this long.
pub const CONTROLLER_SILENT: Duration = Duration::from_millis(500);

/// The status while the controller is silent: ERROR, for how long, so that the ROS 2 graph
/// does not keep the last OK of a controller that is gone.
pub fn silent_diagnostic(silent: Duration, heard_before: bool, hardware_id: &str) -> DiagnosticStatus {
    let since = if heard_before { "nothing heard from it for" } else { "not heard from since the bridge started," };
    DiagnosticStatus {
        level: 2,
        name: "isochron: controller".into(),
        message: format!("controller not answering: {since} {:.1} s (is isochrond running?)", silent.as_secs_f64()),
        hardware_id: hardware_id.into(),
        values: vec![KeyValue { key: "silent (s)".into(), value: format!("{:.1}", silent.as_secs_f64()) }],
    }
}

/// Runs the bridge until `stop` (or for `duration`): the topics, the services on their own
/// thread and, with `robot`, the robot side on another ([`crate::robot`]). With a robot,
/// `/joint_states` is the robot's own and the bridge does not publish it again.
pub fn run(
    opts: &BridgeOptions,
    robot: Option<RobotOptions>,
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
) -> Result<(BridgeSummary, Option<RobotSummary>)> {
    let mut node = ros_node(opts, crate::NODE_NAME)?;
    let out = Outputs::create(&mut node, opts, robot.is_none())?;
    let robot = match robot {
        Some(r) => Some(RobotSide::create(&mut node, r)?.spawn(stop.clone())?),
        None => None,
    };
    let calls = Arc::new(AtomicU64::new(0));
    let services =
        Commands::create(&mut node, &opts.namespace, opts.service_mapping)?.spawn(stop.clone(), calls.clone());
    let result = forward(opts, &out, &stop, duration);
    stop.store(true, Ordering::Relaxed);
    let served = services.join().map_err(|_| anyhow::anyhow!("the services' thread panicked"))?;
    let robot = match robot {
        Some(h) => Some(h.join().map_err(|_| anyhow::anyhow!("the robot side's thread panicked"))??),
        None => None,
    };
    let mut summary = result?;
    served?;
    summary.service_calls = calls.load(Ordering::Relaxed);
    Ok((summary, robot))
}

fn forward(
    opts: &BridgeOptions,
    out: &Outputs,
    stop: &AtomicBool,
    duration: Option<Duration>,
) -> Result<BridgeSummary> {
    let inputs = Inputs::open()?;
    let hardware_id = format!("{} (iceoryx2 namespace '{}')", "ur5e", ipc_types::service::namespace());
    let mut stamps = Stamps { unix: clock::UnixOffset::now(), sim_time: opts.use_sim_time, last_sim_time: 0.0 };
    let mut latency = ipc_types::latency_histogram();
    let mut s = BridgeSummary::default();
    let started = Instant::now();
    // When the controller was last heard from (ticks or telemetry), and the last silence report.
    let (mut heard, mut heard_before, mut reported) = (started, false, None::<Instant>);
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| started.elapsed() < d) {
        let mut next = inputs.states.wait_next(Duration::from_millis(5))?;
        while let Some(state) = next {
            stamps.last_sim_time = state.sim_time;
            let t = stamps.of(state.stamp_ns);
            if let Some(p) = &out.joint_states {
                sent(p.publish(JointState::of_state(&state, t)), &mut s.dropped, topic::JOINT_STATES)?;
                latency.saturating_record(clock::now_ns().saturating_sub(state.stamp_ns) / 1000);
            }
            sent(out.tool_pose.publish(PoseStamped::of_state(&state, t)), &mut s.dropped, topic::TOOL_POSE)?;
            if let Some(c) = &out.clock {
                sent(c.publish(Clock { clock: t }), &mut s.dropped, "/clock")?;
            }
            s.states += 1;
            next = inputs.states.receive()?;
        }
        while let Some(target) = inputs.targets.receive()? {
            let js = JointState::of_target(&target, stamps.of(target.stamp_ns));
            sent(out.joint_targets.publish(js), &mut s.dropped, topic::JOINT_TARGETS)?;
            s.targets += 1;
        }
        while let Some(r) = inputs.ticks.receive()? {
            sent(out.tick.publish(Tick::of_record(&r, stamps.of(r.stamp_ns))), &mut s.dropped, topic::TICK)?;
            s.ticks += 1;
            (heard, heard_before) = (Instant::now(), true);
        }
        let mut returned = false;
        while let Some(t) = inputs.telemetry.receive()? {
            let array =
                DiagnosticArray { header: Header::at(stamps.of(0)), status: vec![diagnostic(&t, &hardware_id)] };
            sent(out.diagnostics.publish(array), &mut s.dropped, "/diagnostics")?;
            s.diagnostics += 1;
            (heard, heard_before, returned) = (Instant::now(), true, true);
        }
        if returned {
            reported = None;
        }
        let silent = heard.elapsed();
        // Silent: ERROR at once, then every CONTROLLER_SILENT, until it is heard again.
        if silent >= CONTROLLER_SILENT && reported.is_none_or(|r| r.elapsed() >= CONTROLLER_SILENT) {
            let status = silent_diagnostic(silent, heard_before, &hardware_id);
            let array = DiagnosticArray { header: Header::at(stamps.of(0)), status: vec![status] };
            sent(out.diagnostics.publish(array), &mut s.dropped, "/diagnostics")?;
            s.diagnostics += 1;
            reported = Some(Instant::now());
        }
    }
    s.seconds = started.elapsed().as_secs_f64();
    s.state_latency = Percentiles::of(&latency);
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Lifecycle;

    #[test]
    fn diagnostics_name_the_faults_and_grade_them() {
        let t =
            Telemetry { ticks: 5, lifecycle: Lifecycle::Running.into(), tracking_error: -1.0, ..Default::default() };
        let d = diagnostic(&t, "ur5e");
        assert_eq!((d.level, d.message.as_str()), (0, "running, faults: none"));
        assert!(d.values.iter().all(|kv| kv.key != "tracking error (mm)"), "no placeholder error");
        let d = diagnostic(&Telemetry { faults: fault::OVERRUN, ..t }, "ur5e");
        assert_eq!((d.level, d.message.as_str()), (1, "running, faults: overrun"));
        let d = diagnostic(&Telemetry { faults: fault::OVERRUN | fault::STALE_STATE, ..t }, "ur5e");
        assert_eq!(d.level, 2);
        assert!(d.message.ends_with("faults: stale state, overrun"), "{}", d.message);
    }

    #[test]
    fn a_silent_controller_is_an_error_that_says_for_how_long() {
        let d = silent_diagnostic(Duration::from_millis(1500), true, "ur5e");
        assert_eq!(d.level, 2);
        assert!(d.message.starts_with("controller not answering: nothing heard from it for 1.5 s"), "{}", d.message);
        let d = silent_diagnostic(Duration::from_secs(3), false, "ur5e");
        assert!(d.message.contains("not heard from since the bridge started, 3.0 s"), "{}", d.message);
    }

    #[test]
    fn stamps_are_unix_time_or_the_simulators_clock() {
        let s = Stamps { unix: clock::UnixOffset::from_ns(1_000_000_000_000), sim_time: false, last_sim_time: 2.5 };
        assert_eq!(s.of(500), Time::of_unix_ns(1_000_000_000_500));
        let s = Stamps { sim_time: true, ..s };
        assert_eq!(s.of(500), Time { sec: 2, nanosec: 500_000_000 });
    }
}
