//! The bridge between isochrond and a UR robot: RTDE outputs → [`RobotState`] on
//! `robot/state`; [`ipc_types::PdTarget`]s from `robot/target` → interpolated to the servo rate → the
//! servo program's input registers. The daemon is unchanged: to it the bridge is the robot.
//!
//! Its loop is paced by the robot's own 500 Hz data packages. Safety:
//! - no target for longer than `target_timeout_s` (the daemon stalled or died): the program
//!   is told to stop (`stopj` with the configured deceleration), and resumes from where the
//!   robot is when targets return;
//! - a protective stop, an emergency stop or a robot not running the program raise
//!   `CONTROL_CUT` with their own state flag, so the controller treats them as a cut (its
//!   targets wait for the robot), and the bridge commands a stop until the robot runs again;
//! - another RTDE client holding the servo registers refuses the start ([`RtdeError::InUse`]);
//! - after a protective stop is unlocked (`isochron-rtde dashboard unlock protective stop`),
//!   the program is uploaded again and the robot resumes from where it is;
//! - targets stay within the joint ranges (the daemon's own rule); others are dropped.
//!
//! Teaching: `SimCommandKind::Freedrive` on `sim/command` (what `isochronctl teach` sends to
//! any robot) puts the arm in freedrive through the servo program's freedrive command
//! (`freedrive_mode()` in URScript) until it is asked off; the states carry
//! `state_flags::FREEDRIVE` while the program reports it, and targets are ignored meanwhile.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ipc_types::ports::{Node, Subscriber};
use ipc_types::{DOF, RobotState, SimCommand, SimCommandKind, clock, state_flags};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::fields::{robot_mode, runtime_state, safety_mode};
use crate::servo::{self, ServoParams};
use crate::{Client, RtdeError, Value};

/// The output recipe the bridge streams, in this order.
pub const OUTPUTS: [&str; 12] = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_current",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "speed_scaling",
    "output_int_register_24",
    "output_int_register_25",
];

/// `config/isochron-rtde.toml`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// The robot's (or the simulator's) address.
    pub host: String,
    /// Its RTDE port.
    pub rtde_port: u16,
    /// Its secondary (URScript) port.
    pub script_port: u16,
    /// Its dashboard port (`isochron-rtde dashboard …`).
    pub dashboard_port: u16,
    /// Data packages per second asked of the robot (≤ 500).
    pub frequency_hz: f64,
    /// The controller's target period, s: targets are interpolated over it.
    pub control_period_s: f64,
    /// No target for this long: stop the robot, s.
    pub target_timeout_s: f64,
    /// The robot's TCP relative to the tool site the controller's model uses, in the TCP frame,
    /// m (zero when the robot's TCP is set to the tool site).
    pub tcp_offset: [f64; 3],
    /// `[servo]`: servoj's parameters.
    pub servo: ServoConfig,
    /// `[realtime]`: the bridge's loop thread's scheduling (`spin_us` stays 0: the loop waits
    /// on the robot's packages, not on a clock).
    pub realtime: ipc_types::realtime::RealtimeConfig,
}

/// `[servo]` of the bridge's config.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoConfig {
    /// servoj's blocking time, s (the servo period).
    pub period_s: f64,
    /// servoj's `lookahead_time`, s (0.03..0.2).
    pub lookahead_s: f64,
    /// servoj's `gain` (100..2000).
    pub gain: f64,
    /// stopj's deceleration, rad/s².
    pub stop_decel: f64,
}

impl Default for ServoConfig {
    fn default() -> Self {
        let p = ServoParams::default();
        Self { period_s: p.period_s, lookahead_s: p.lookahead_s, gain: p.gain, stop_decel: p.stop_decel }
    }
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".into(),
            rtde_port: crate::protocol::PORT,
            script_port: crate::secondary::PORT,
            dashboard_port: crate::dashboard::PORT,
            frequency_hz: 500.0,
            control_period_s: 0.02,
            target_timeout_s: 0.1,
            tcp_offset: [0.0; 3],
            servo: ServoConfig::default(),
            realtime: Default::default(),
        }
    }
}

impl BridgeConfig {
    /// Reads and checks a config; errors name the file and the field.
    pub fn load(path: &std::path::Path) -> anyhow::Result<Self> {
        use anyhow::Context;
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let cfg: Self = toml::from_str(&text).with_context(|| format!("invalid bridge config {}", path.display()))?;
        cfg.validate().with_context(|| format!("invalid bridge config {}", path.display()))?;
        Ok(cfg)
    }

    /// servoj's parameters.
    pub fn servo_params(&self) -> ServoParams {
        let s = &self.servo;
        ServoParams { period_s: s.period_s, lookahead_s: s.lookahead_s, gain: s.gain, stop_decel: s.stop_decel }
    }

    /// Checks every value, naming the field and its range.
    pub fn validate(&self) -> anyhow::Result<()> {
        use anyhow::bail;
        if !(self.frequency_hz > 0.0 && self.frequency_hz <= crate::protocol::MAX_FREQUENCY) {
            bail!("frequency_hz must be within (0, 500], got {}", self.frequency_hz);
        }
        if !(self.control_period_s.is_finite() && (0.001..=0.1).contains(&self.control_period_s)) {
            bail!("control_period_s must be within [0.001, 0.1] s, got {}", self.control_period_s);
        }
        if !(self.target_timeout_s.is_finite() && (0.004..=1.0).contains(&self.target_timeout_s)) {
            bail!("target_timeout_s must be within [0.004, 1] s, got {}", self.target_timeout_s);
        }
        if self.tcp_offset.iter().any(|v| !v.is_finite() || v.abs() > 0.5) {
            bail!("tcp_offset must be finite and within 0.5 m per axis");
        }
        if self.realtime.spin_us != 0 {
            bail!("realtime.spin_us must be 0: the bridge waits on the robot's packages, not on a clock");
        }
        self.realtime.validate(1e6 / self.frequency_hz).map_err(|e| anyhow::anyhow!(e))?;
        self.servo_params().validate().map_err(|e| anyhow::anyhow!("[servo] {e}"))
    }
}

/// The [`state_flags`] of a robot's modes.
pub fn flags(robot: i32, safety: i32, runtime: u32, speed_scaling: f64, stopped_by_bridge: bool) -> u32 {
    let mut f = 0;
    match safety {
        safety_mode::NORMAL | safety_mode::REDUCED => {}
        safety_mode::PROTECTIVE_STOP | safety_mode::SAFEGUARD_STOP | safety_mode::RECOVERY => {
            f |= state_flags::PROTECTIVE_STOP | state_flags::CONTROL_CUT
        }
        _ => f |= state_flags::EMERGENCY_STOP | state_flags::CONTROL_CUT,
    }
    if robot != robot_mode::RUNNING || runtime != runtime_state::PLAYING {
        f |= state_flags::NOT_RUNNING | state_flags::CONTROL_CUT;
    }
    if speed_scaling < 0.999 {
        f |= state_flags::SPEED_SCALED;
    }
    if stopped_by_bridge {
        f |= state_flags::HOLDING;
    }
    f
}

/// One data package of [`OUTPUTS`] as the controller's state (`seq`, `flags`, `target_seq`
/// filled by the caller). The tool site is the TCP moved back by `tcp_offset` (TCP frame).
pub fn robot_state(values: &[Value], tcp_offset: &[f64; 3]) -> Option<RobotState> {
    let v6 = |i: usize| values.get(i).and_then(Value::as_vector6d);
    let (q, qd, current, pose, speed) = (v6(1)?, v6(2)?, v6(3)?, v6(4)?, v6(5)?);
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(pose[3], pose[4], pose[5]));
    let offset = rot * Vector3::from(*tcp_offset);
    let pos = Vector3::new(pose[0], pose[1], pose[2]) - offset;
    // v_site = v_tcp − ω × offset.
    let omega = Vector3::new(speed[3], speed[4], speed[5]);
    let vel = Vector3::new(speed[0], speed[1], speed[2]) - omega.cross(&offset);
    Some(RobotState {
        sim_time: values.first()?.as_f64()?,
        q,
        qd,
        tau: current,
        tool_pos: [pos.x, pos.y, pos.z],
        tool_quat: [rot.w, rot.i, rot.j, rot.k],
        tool_vel: [vel.x, vel.y, vel.z],
        ..Default::default()
    })
}

/// Linear interpolation from the servo's last command to each new target over one control
/// period (causal: a period of delay, no overshoot).
#[derive(Debug, Clone)]
pub struct Interpolator {
    from: [f64; DOF],
    to: [f64; DOF],
    elapsed: f64,
    span: f64,
}

impl Interpolator {
    /// Starting (and resting) at `q`.
    pub fn at(q: [f64; DOF], span: f64) -> Self {
        Self { from: q, to: q, elapsed: span, span }
    }

    /// A new target: move from where the interpolation is now.
    pub fn retarget(&mut self, to: [f64; DOF]) {
        self.from = self.now();
        self.to = to;
        self.elapsed = 0.0;
    }

    /// Rest at `q` (after a stop: resume from where the robot is).
    pub fn reset(&mut self, q: [f64; DOF]) {
        *self = Self::at(q, self.span);
    }

    /// Advances by `dt` and returns the command.
    pub fn step(&mut self, dt: f64) -> [f64; DOF] {
        self.elapsed = (self.elapsed + dt).min(self.span);
        self.now()
    }

    fn now(&self) -> [f64; DOF] {
        let a = if self.span > 0.0 { self.elapsed / self.span } else { 1.0 };
        std::array::from_fn(|i| self.from[i] + (self.to[i] - self.from[i]) * a)
    }
}

/// What the bridge did, for its exit line and `--report`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct BridgeSummary {
    /// Data packages received.
    pub packages: u64,
    /// States published.
    pub states: u64,
    /// Targets taken from the controller.
    pub targets: u64,
    /// Targets dropped (malformed or out of range).
    pub dropped: u64,
    /// Targets older than `target_timeout_s` when read (sent before a stall): not followed.
    pub stale: u64,
    /// Times the bridge stopped the robot for lack of targets.
    pub timeouts: u64,
    /// The RTDE path's latency, µs: from the bridge receiving a state's package to the package
    /// that shows the robot applied the first command toward the target answering it, minus
    /// the controller's handling (the target's `handling_ns`). Resolution: the package period.
    pub rtde_latency_us: ipc_types::Percentiles,
    /// The bridge's own share, µs: from reading a package off the socket to sending the
    /// registers it computed from it.
    pub handling_us: ipc_types::Percentiles,
    /// How far the packages' arrival intervals stray from the period asked for, µs (|Δt − T|):
    /// the robot's pacing as this machine sees it.
    pub interval_error_us: ipc_types::Percentiles,
    /// A dry run ([`run`] with `read_only`): nothing was sent to the robot.
    pub read_only: bool,
    /// The largest distance of a target taken from the robot's measured joints, rad, and the
    /// joint: in a dry run, how far the robot would have been sent.
    pub largest_target_lead_rad: f64,
    /// The joint of `largest_target_lead_rad` (0: the shoulder pan).
    pub largest_target_lead_joint: usize,
}

impl BridgeSummary {
    /// A target no older than `timeout_s` at `now_ns` (or of unknown age). An older one was sent
    /// before a stall (of the bridge or of the controller), for a robot that has moved since:
    /// counted and logged, not followed.
    fn current(&mut self, t: &ipc_types::PdTarget, now_ns: u64, timeout_s: f64) -> bool {
        let Some(age) = t.too_old(now_ns, (timeout_s * 1e9) as u64) else { return true };
        self.stale += 1;
        tracing::warn!(
            "target {} is {:.0} ms old (more than target_timeout_s): not followed",
            t.seq,
            age as f64 * 1e-6
        );
        false
    }

    /// Keeps the largest lead of a target over the measured joints, and its joint.
    fn note_lead(&mut self, target: &[f64; DOF], measured: &[f64; DOF]) {
        for (j, (a, b)) in target.iter().zip(measured).enumerate() {
            if (a - b).abs() > self.largest_target_lead_rad {
                self.largest_target_lead_rad = (a - b).abs();
                self.largest_target_lead_joint = j;
            }
        }
    }
}

/// How many recent states' receive times the latency account keeps.
const RECEIVED_RING: usize = 1024;

/// The RTDE path's latency account: when each recent state was received, and the target whose
/// first command the robot has yet to echo.
struct Latency {
    /// (counter of the first command toward it, target seq, its state's receive time, handling).
    pending: Option<(i32, u64, Option<u64>, u64)>,
    received_ns: Vec<(u64, u64)>,
    /// Target seq by the counter that carried its first interpolated command, for target_seq.
    applied_target_seq: u64,
    latency: ipc_types::LatencyHistogram,
}

impl Latency {
    fn new() -> Self {
        Self {
            pending: None,
            received_ns: vec![(u64::MAX, 0); RECEIVED_RING],
            applied_target_seq: 0,
            latency: ipc_types::latency_histogram(),
        }
    }

    /// The robot echoes the counter `echo` at `now_ns`.
    fn echoed(&mut self, echo: i32, now_ns: u64) {
        let Some((c, t, received, handling)) = self.pending else { return };
        if echo.wrapping_sub(c) >= 0 {
            self.applied_target_seq = t;
            self.pending = None;
            if let Some(r) = received {
                let us = now_ns.saturating_sub(r).saturating_sub(handling) / 1000;
                self.latency.saturating_record(us.max(1));
            }
        }
    }

    /// State `seq` was received at `now_ns`.
    fn received(&mut self, seq: u64, now_ns: u64) {
        self.received_ns[(seq as usize) % RECEIVED_RING] = (seq, now_ns);
    }

    /// Target `t` goes out with the command of counter `counter`.
    fn sent(&mut self, t: &ipc_types::PdTarget, counter: i32) {
        let (s, at) = self.received_ns[(t.state_seq as usize) % RECEIVED_RING];
        let received = (s == t.state_seq).then_some(at);
        self.pending = Some((counter, t.seq, received, t.handling_ns));
    }
}

/// Freedrive as `sim/command` asks it (`isochronctl teach`); the simulator's other commands are
/// the simulator's.
struct FreedriveAsk {
    commands: Subscriber<SimCommand>,
    asked: bool,
}

impl FreedriveAsk {
    /// Whether freedrive is asked now. A dry run sends the robot nothing: it says so.
    fn poll(&mut self, read_only: bool) -> anyhow::Result<bool> {
        while let Some(c) = self.commands.receive()? {
            // A malformed command is the simulator's to count; the bridge acts on none.
            if !c.is_valid() || c.kind() != Ok(SimCommandKind::Freedrive) {
                continue;
            }
            let on = c.value[0] != 0.0;
            if read_only {
                if on {
                    tracing::warn!(
                        "dry run: freedrive asked but not sent (a read-only bridge sends the robot nothing)"
                    );
                }
            } else if on != self.asked {
                tracing::info!(
                    "freedrive {}",
                    if on {
                        "asked: the servo program stops the arm and frees it"
                    } else {
                        "off: the arm holds where it was let go"
                    }
                );
                self.asked = on;
            }
        }
        Ok(self.asked)
    }
}

fn joint_ranges_ok(q: &[f64; DOF]) -> bool {
    // The UR5e's ±2π on every joint (the elbow ±π).
    q.iter()
        .enumerate()
        .all(|(i, v)| v.is_finite() && v.abs() <= if i == 2 { std::f64::consts::PI } else { std::f64::consts::TAU })
}

/// A connected robot, streaming its outputs, with the servo program running (unless a dry run).
struct Session {
    client: Client,
    /// The servo registers (None: a dry run, which writes none).
    inputs: Option<crate::protocol::Recipe>,
    /// The joints in the first package.
    q0: [f64; DOF],
    /// The servo program and where it is uploaded to.
    program: String,
    script_addr: String,
}

impl Session {
    /// Connects (waiting up to 10 s for a robot that is still booting), sets up the recipes,
    /// stops the registers at the robot's joints and uploads the program that reads them.
    fn open(cfg: &BridgeConfig, stop: &AtomicBool, read_only: bool) -> anyhow::Result<Self> {
        use anyhow::Context;
        let addr = format!("{}:{}", cfg.host, cfg.rtde_port);
        // A robot that is still booting (or a simulator still starting) refuses for a while.
        let started = Instant::now();
        let mut client = loop {
            match Client::connect(addr.as_str(), Duration::from_secs(2)) {
                Ok(c) => break c,
                Err(RtdeError::Io { .. })
                    if started.elapsed() < Duration::from_secs(10) && !stop.load(Ordering::Relaxed) =>
                {
                    std::thread::sleep(Duration::from_millis(100))
                }
                Err(e) => return Err(e.into()),
            }
        };
        let version = client.controller_version()?;
        tracing::info!(
            "RTDE: {addr}, controller {}.{}.{}.{}",
            version.major,
            version.minor,
            version.bugfix,
            version.build
        );
        let outputs = client.setup_outputs(&OUTPUTS, cfg.frequency_hz)?;
        let fields = servo::input_fields();
        let names: Vec<&str> = fields.iter().map(String::as_str).collect();
        // A dry run claims no input register: nothing it could write would reach the robot.
        let inputs = if read_only {
            None
        } else {
            Some(client.setup_inputs(&names).map_err(|e| match e {
                RtdeError::InUse { .. } => anyhow::Error::new(e).context(
                    "another RTDE client (ur_rtde, a second bridge, a URCap?) holds the servo registers: stop it first",
                ),
                e => e.into(),
            })?)
        };
        client.start()?;
        let first = client.receive()?;
        let q0 = first.values[1].as_vector6d().context("actual_q")?;
        let script_addr = format!("{}:{}", cfg.host, cfg.script_port);
        let program = cfg.servo_params().program();
        let mut session = Self { client, inputs, q0, program, script_addr };
        if !read_only {
            // Registers first (stopped, at the robot), then the program that reads them.
            session.send(q0, 0, servo::COMMAND_STOP)?;
            let (script_addr, program) = (&session.script_addr, &session.program);
            crate::secondary::send_script(script_addr.as_str(), program, Duration::from_secs(2))
                .with_context(|| format!("cannot upload the servo program to {script_addr}"))?;
            tracing::info!(
                "servo program sent to {script_addr} ({:?}); {} outputs at {} Hz",
                cfg.servo_params(),
                outputs.names.len(),
                cfg.frequency_hz
            );
        } else {
            tracing::info!(
                "dry run: no servo program, no register written; {} outputs at {} Hz",
                outputs.names.len(),
                cfg.frequency_hz
            );
        }
        Ok(session)
    }

    /// Writes the servo registers: joints, counter, command (a dry run writes nothing).
    fn send(&mut self, q: [f64; DOF], counter: i32, command: i32) -> Result<(), RtdeError> {
        let Some(inputs) = &self.inputs else { return Ok(()) };
        let mut v: Vec<Value> = q.iter().map(|x| Value::Double(*x)).collect();
        v.extend([Value::Int32(counter), Value::Int32(command)]);
        self.client.send_inputs(inputs, &v)
    }
}

/// The robot runs without the servo program (after a protective stop was unlocked, or the
/// program was stopped): upload it again; a failure is logged and retried by the caller later.
fn upload_again(script_addr: &str, program: &str) {
    tracing::info!("the robot runs without the servo program: uploading it again");
    if let Err(e) = crate::secondary::send_script(script_addr, program, Duration::from_secs(1)) {
        tracing::warn!("cannot upload the servo program to {script_addr}: {e}");
    }
}

/// How far the packages' spacing strays from the RTDE period.
struct Intervals {
    period: Duration,
    last: Option<Instant>,
    /// |spacing − period|, µs.
    error: ipc_types::LatencyHistogram,
}

impl Intervals {
    fn new(frequency_hz: f64) -> Self {
        Self { period: Duration::from_secs_f64(1.0 / frequency_hz), last: None, error: ipc_types::latency_histogram() }
    }

    fn arrived(&mut self, at: Instant) {
        if let Some(prev) = self.last {
            let d = at.saturating_duration_since(prev);
            let err = if d > self.period { d - self.period } else { self.period - d };
            self.error.saturating_record((err.as_micros() as u64).max(1));
        }
        self.last = Some(at);
    }
}

/// Schedules the bridge's thread as `[realtime]` says, and logs what it got.
fn apply_realtime(rt: &ipc_types::realtime::RealtimeConfig) {
    let refused = rt.apply();
    if refused.is_empty() {
        tracing::info!(
            "real time: SCHED_FIFO {}, CPU {}, mlockall {}",
            rt.fifo_priority,
            rt.pinned().map(|c| c.to_string()).unwrap_or_else(|| "any".into()),
            rt.mlockall
        );
    } else {
        tracing::warn!("real time: not permitted, continuing without: {}", refused.join("; "));
    }
}

/// Bridges until `stop` is set. `read_only`: a dry run for a robot's bring-up: the states are
/// published (flagged `CONTROL_CUT`: the robot does not follow, so the controller treats it
/// as a cut) and the targets read and measured, but no servo program is uploaded and no
/// register written, so the robot never moves.
pub fn run(cfg: &BridgeConfig, stop: &AtomicBool, read_only: bool) -> anyhow::Result<BridgeSummary> {
    let mut session = Session::open(cfg, stop, read_only)?;
    let mut last_upload = Instant::now();
    let mut rt = cfg.realtime.clone();
    // Held while the bridge runs: no controller's loop takes this CPU meanwhile.
    let _cpu_claim = rt.claim(&format!("isochron-rtde (pid {})", std::process::id())).map_err(anyhow::Error::msg)?;
    apply_realtime(&rt);
    let node = Node::new("isochron-rtde")?;
    let states = node.robot_state()?.sender()?;
    let targets = node.pd_target()?.receiver()?;
    let mut freedrive = FreedriveAsk { commands: node.sim_commands()?.subscriber()?, asked: false };
    let mut summary = BridgeSummary { read_only, ..Default::default() };
    let mut interp = Interpolator::at(session.q0, cfg.control_period_s);
    let mut counter: i32 = 0;
    let mut seq = 0u64;
    let mut last_target = Instant::now();
    let mut any_target = false;
    let mut stopped = true;
    let mut latency = Latency::new();
    let mut handling = ipc_types::latency_histogram();
    let mut intervals = Intervals::new(cfg.frequency_hz);
    let dt = 1.0 / cfg.frequency_hz;
    while !stop.load(Ordering::Relaxed) {
        let pkg = session.client.receive()?;
        summary.packages += 1;
        intervals.arrived(pkg.received);
        let v = &pkg.values;
        let (mode, safety, runtime, scaling, echo, freed) = match (v[6], v[7], v[8], v[9], v[10], v[11]) {
            (
                Value::Int32(m),
                Value::Int32(s),
                Value::Uint32(r),
                Value::Double(k),
                Value::Int32(e),
                Value::Int32(f),
            ) => (m, s, r, k, e, f),
            _ => anyhow::bail!("the robot's data package does not match the recipe: {v:?}"),
        };
        let now_ns = clock::now_ns();
        latency.echoed(echo, now_ns);
        let Some(mut state) = robot_state(v, &cfg.tcp_offset) else {
            anyhow::bail!("the robot's data package lacks a field: {v:?}");
        };
        let mut robot_flags = flags(mode, safety, runtime, scaling, stopped);
        if read_only {
            robot_flags |= state_flags::CONTROL_CUT;
        }
        if freed == 1 {
            robot_flags |= state_flags::FREEDRIVE;
        }
        let robot_follows = robot_flags & state_flags::CONTROL_CUT == 0;
        // After a protective stop is unlocked (or the program was stopped) the robot runs
        // without the program: upload it again, at most every two seconds.
        let ready = mode == robot_mode::RUNNING && matches!(safety, safety_mode::NORMAL | safety_mode::REDUCED);
        if !read_only && ready && runtime != runtime_state::PLAYING && last_upload.elapsed() > Duration::from_secs(2) {
            upload_again(&session.script_addr, &session.program);
            last_upload = Instant::now();
        }
        seq += 1;
        state.seq = seq;
        state.stamp_ns = now_ns;
        latency.received(seq, now_ns);
        state.flags = robot_flags;
        state.target_seq = latency.applied_target_seq;
        states.send(state)?;
        summary.states += 1;
        counter = counter.wrapping_add(1);
        if freedrive.poll(read_only)? {
            // Targets wait until freedrive ends; the servo resumes from where the arm was let go.
            (any_target, stopped) = (false, true);
            session.send(state.q, counter, servo::COMMAND_FREEDRIVE)?;
            continue;
        }

        if let Some(t) = targets.latest()?.filter(|t| summary.current(t, now_ns, cfg.target_timeout_s)) {
            if t.is_valid() && joint_ranges_ok(&t.q) {
                if stopped {
                    interp.reset(state.q);
                }
                interp.retarget(t.q);
                last_target = Instant::now();
                any_target = true;
                summary.targets += 1;
                summary.note_lead(&t.q, &state.q);
                latency.sent(&t, counter);
            } else {
                summary.dropped += 1;
                tracing::warn!("dropped target {} (malformed or outside the joint ranges)", t.seq);
            }
        }
        let timed_out = any_target && last_target.elapsed().as_secs_f64() > cfg.target_timeout_s;
        if timed_out && !stopped {
            summary.timeouts += 1;
            tracing::warn!("no target for {:.0} ms: stopping the robot", cfg.target_timeout_s * 1e3);
        }
        let servo = any_target && !timed_out && robot_follows;
        if servo {
            session.send(interp.step(dt), counter, servo::COMMAND_SERVO)?;
        } else {
            if !stopped {
                interp.reset(state.q);
            }
            session.send(state.q, counter, servo::COMMAND_STOP)?;
        }
        handling.saturating_record((pkg.received.elapsed().as_micros() as u64).max(1));
        stopped = !servo;
    }
    // Leave the robot stopped. If this last command fails, the connection is gone and nothing
    // more can be sent: the servo program keeps `servoj`-ing to the last target it got, so the
    // arm comes to rest there; the operator must hear that it was not told to stop.
    if let Err(e) = session.send(interp.step(0.0), counter.wrapping_add(1), servo::COMMAND_STOP) {
        tracing::warn!(
            "the final stop command did not reach the robot ({e:#}): its servo program holds the last target; stop it from the pendant or `isochron-rtde dashboard stop`"
        );
    }
    summary.rtde_latency_us = ipc_types::Percentiles::of(&latency.latency);
    summary.handling_us = ipc_types::Percentiles::of(&handling);
    summary.interval_error_us = ipc_types::Percentiles::of(&intervals.error);
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_modes_map_to_state_flags() {
        let f = |r, s, rt, k| flags(r, s, rt, k, false);
        assert_eq!(f(robot_mode::RUNNING, safety_mode::NORMAL, runtime_state::PLAYING, 1.0), 0);
        let p = f(robot_mode::RUNNING, safety_mode::PROTECTIVE_STOP, runtime_state::PLAYING, 1.0);
        assert_eq!(p, state_flags::PROTECTIVE_STOP | state_flags::CONTROL_CUT);
        let e = f(robot_mode::RUNNING, safety_mode::ROBOT_EMERGENCY_STOP, runtime_state::PLAYING, 1.0);
        assert_eq!(e & state_flags::EMERGENCY_STOP, state_flags::EMERGENCY_STOP);
        let n = f(robot_mode::IDLE, safety_mode::NORMAL, runtime_state::STOPPED, 0.5);
        assert_eq!(n, state_flags::NOT_RUNNING | state_flags::CONTROL_CUT | state_flags::SPEED_SCALED);
        assert_eq!(
            flags(robot_mode::RUNNING, safety_mode::NORMAL, runtime_state::PLAYING, 1.0, true),
            state_flags::HOLDING
        );
    }

    #[test]
    fn the_tool_site_is_the_tcp_moved_back_by_the_offset() {
        // TCP 0.1 m along its own z, rotated 90° about x: the site sits 0.1 m behind along the
        // rotated z (world −y).
        let pose = [0.3, 0.2, 0.5, std::f64::consts::FRAC_PI_2, 0.0, 0.0];
        let values = [
            Value::Double(1.5),
            Value::Vector6d([0.0; 6]),
            Value::Vector6d([0.0; 6]),
            Value::Vector6d([0.0; 6]),
            Value::Vector6d(pose),
            Value::Vector6d([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]),
        ];
        let s = robot_state(&values, &[0.0, 0.0, 0.1]).unwrap();
        assert!((s.tool_pos[0] - 0.3).abs() < 1e-12 && (s.tool_pos[1] - 0.3).abs() < 1e-12, "{:?}", s.tool_pos);
        assert!((s.tool_pos[2] - 0.5).abs() < 1e-12);
        // Spinning about x at 1 rad/s, the site (0.1 m from the TCP) moves at 0.1 m/s.
        let speed: f64 = s.tool_vel.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((speed - 0.1).abs() < 1e-12, "{:?}", s.tool_vel);
        assert_eq!(s.sim_time, 1.5);
        let zero = robot_state(&values, &[0.0; 3]).unwrap();
        assert_eq!(zero.tool_pos, [0.3, 0.2, 0.5]);
    }

    #[test]
    fn interpolation_reaches_each_target_in_one_period_from_where_it_was() {
        let mut i = Interpolator::at([0.0; 6], 0.02);
        i.retarget([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let steps: Vec<f64> = (0..12).map(|_| i.step(0.002)[0]).collect();
        assert!((steps[4] - 0.5).abs() < 1e-9 && (steps[9] - 1.0).abs() < 1e-9 && steps[11] == 1.0, "{steps:?}");
        // A new target mid-way starts from the interpolated point, not the old target.
        let mut i = Interpolator::at([0.0; 6], 0.02);
        i.retarget([1.0; 6]);
        let mid = i.step(0.01)[0];
        i.retarget([0.0; 6]);
        assert!((i.step(0.0)[0] - mid).abs() < 1e-12);
    }

    #[test]
    fn config_values_name_their_field() {
        assert!(BridgeConfig::default().validate().is_ok());
        let bad = BridgeConfig { target_timeout_s: 5.0, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("target_timeout_s"));
        let bad = BridgeConfig { servo: ServoConfig { gain: 50.0, ..Default::default() }, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("[servo] servo gain = 50"));
    }
}
