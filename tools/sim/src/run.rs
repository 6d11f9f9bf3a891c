//! The simulator process: receive PD targets and commands over shared memory, step the physics,
//! publish robot states (with event notification).
//!
//! Real-time mode paces the physics by CLOCK_MONOTONIC and holds the current position when no
//! target arrives within `target_timeout_s`. Lockstep mode advances exactly one control period
//! per received target and then publishes one state: deterministic and as fast as the peers,
//! and no faster than the recorders can write ([`crate::recorders`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Result;
use ipc_types::ports::Node;
use ipc_types::{Mode, PdTarget, Percentiles, RobotState, SimCommandKind, clock, state_flags};
use nalgebra::Vector3;
use tracing::{info, warn};
use ur5e::{DOF, JointVec, UR5E};

use crate::config::SimConfig;
use crate::sim::Sim;

/// Real time: how far behind wall time the simulator catches up by stepping back to back (a
/// step takes microseconds); further behind, it skips ahead.
pub const CATCH_UP_NS: u64 = 250_000_000;

/// What a run did, for the log, the demo and tests.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Summary {
    pub steps: u64,
    pub states: u64,
    pub targets: u64,
    pub rejected_targets: u64,
    /// Real time: targets older than `ipc.target_timeout_s` when they were read (sent before a
    /// stall), not followed.
    pub stale_targets: u64,
    /// Commands of a wrong version or with non-finite values: ignored.
    pub rejected_commands: u64,
    pub holds: u64,
    pub sim_time: f64,
    /// Real time: wall time not simulated, s, where the simulator fell more than
    /// [`CATCH_UP_NS`] behind (it was stopped) and skipped ahead.
    pub skipped_s: f64,
    /// Publishing a state to receiving the target that answers it, minus the controller's
    /// handling of it (the target's `handling_ns`), µs: the transport's share of the round trip.
    /// In real time it also holds the wait for the next physics step (≤ one step, 2 ms).
    pub ipc_latency_us: Percentiles,
    /// Lockstep: states held back for a recorder that fell behind ([`crate::recorders`]).
    pub recorder_waits: u64,
    /// Lockstep: the time those states waited, s.
    pub recorder_wait_s: f64,
}

/// The round trip of states to the targets that answer them ([`Summary::ipc_latency_us`]).
struct IpcLatency {
    /// (seq, publish time) of recent states, indexed by seq modulo the length.
    sent: [(u64, u64); 256],
    hist: hdrhistogram::Histogram<u64>,
}

impl IpcLatency {
    fn new() -> Self {
        Self { sent: [(u64::MAX, 0); 256], hist: ipc_types::latency_histogram() }
    }

    fn published(&mut self, seq: u64, at_ns: u64) {
        self.sent[(seq % 256) as usize] = (seq, at_ns);
    }

    fn answered(&mut self, t: &PdTarget, at_ns: u64) {
        let (seq, sent_ns) = self.sent[(t.state_seq % 256) as usize];
        if seq == t.state_seq && t.handling_ns > 0 {
            let ipc = at_ns.saturating_sub(sent_ns).saturating_sub(t.handling_ns);
            self.hist.saturating_record((ipc / 1000).max(1));
        }
    }
}

/// Builds the state message.
pub fn state_message(sim: &Sim, seq: u64, flags: u32, target_seq: u64) -> RobotState {
    let (tool_pos, tool_quat, tool_vel) = sim.tool();
    RobotState {
        flags,
        seq,
        stamp_ns: clock::now_ns(),
        sim_time: sim.t,
        q: sim.q.into(),
        qd: sim.qd.into(),
        tau: sim.tau.into(),
        tool_pos,
        tool_quat,
        tool_vel,
        target_seq,
        ..RobotState::default()
    }
}

/// A target is usable if it is well-formed and inside the joint ranges.
fn check_target(t: &PdTarget) -> Result<(JointVec, JointVec), String> {
    if !t.is_valid() {
        return Err(format!("target {} is malformed (version {} or non-finite values)", t.seq, t.version));
    }
    for i in 0..DOF {
        let (lo, hi) = UR5E.joints[i].range;
        if t.q[i] < lo || t.q[i] > hi {
            return Err(format!("target {} joint {i} = {} is outside [{lo}, {hi}]", t.seq, t.q[i]));
        }
    }
    Ok((JointVec::from(t.q), JointVec::from(t.qd)))
}

/// Applies a usable command ([`ipc_types::SimCommand::is_valid`]) to the simulation (`Shutdown` is the caller's).
pub fn apply_command(sim: &mut Sim, c: &ipc_types::SimCommand) {
    let d = &mut sim.disturbance;
    match c.kind() {
        Ok(SimCommandKind::ControlCut) => {
            let from = c.value[1].max(sim.t);
            d.cut_from = from;
            d.cut_until = from + c.value[0].max(0.0);
            info!("control cut for {:.2} s from t = {:.2} s", c.value[0], from);
        }
        Ok(SimCommandKind::ForceNoise) => {
            d.noise_sigma = c.value[0].max(0.0);
            d.noise_rate_hz = if c.value[1] > 0.0 { c.value[1] } else { 50.0 };
            info!("force noise σ = {} N at {} Hz", d.noise_sigma, d.noise_rate_hz);
        }
        Ok(SimCommandKind::ForceConstant) => {
            d.constant = Vector3::new(c.value[0], c.value[1], c.value[2]);
            d.constant_from = sim.t;
            d.constant_until = if c.value[3] > 0.0 { sim.t + c.value[3] } else { f64::INFINITY };
        }
        Ok(SimCommandKind::ClearDisturbances) => *d = Default::default(),
        Ok(SimCommandKind::Shutdown) => {}
        Ok(SimCommandKind::ProtectiveStop) => {
            d.protective_stop = true;
            warn!("protective stop at t = {:.2} s: holding until unlocked", sim.t);
            sim.hold();
        }
        Ok(SimCommandKind::Freedrive) => {
            let on = c.value[0] != 0.0;
            info!("freedrive {} at t = {:.2} s", if on { "on" } else { "off: holding where the arm is" }, sim.t);
            sim.set_freedrive(on);
        }
        Ok(SimCommandKind::HandTake) if !sim.freedrive => {
            warn!("ignoring a hand take outside freedrive: the servo would hold the arm against the hand")
        }
        Ok(SimCommandKind::HandTake) => {
            let duration = c.value[0].clamp(0.0, 3600.0);
            info!("the simulated hand guides the arm for {duration:.1} s from t = {:.2} s", sim.t);
            sim.start_hand_take(duration);
        }
        Err(k) => warn!("ignoring unknown simulator command kind {k}"),
    }
}

/// Writes every published state as CSV, in the columns of `isochronctl export`'s `states.csv`
/// ([`ipc_types::state_csv`]), and beside it `<name>.columns.csv`: each column's unit and
/// meaning.
pub struct Recorder(csv::Writer<std::io::BufWriter<std::fs::File>>);

impl Recorder {
    pub fn create(path: &std::path::Path) -> Result<Self> {
        let columns = path.with_extension("columns.csv");
        let mut c = csv::Writer::from_path(&columns)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", columns.display()))?;
        c.write_record(["column", "unit", "meaning"])?;
        for (column, unit, meaning) in ipc_types::state_csv::COLUMNS {
            c.write_record([column, unit, meaning])?;
        }
        c.flush()?;
        let f = std::fs::File::create(path).map_err(|e| anyhow::anyhow!("cannot create {}: {e}", path.display()))?;
        let mut w = csv::Writer::from_writer(std::io::BufWriter::new(f));
        w.write_record(ipc_types::state_csv::header())?;
        Ok(Self(w))
    }

    fn write(&mut self, s: &RobotState) -> Result<()> {
        self.0.write_record(ipc_types::state_csv::row(s, |v| format!("{v:.6}")))?;
        Ok(())
    }
}

/// The simulator process's ports and its simulation, with what it has done so far.
struct Process<'a> {
    cfg: &'a SimConfig,
    /// `robot/state`'s sender; None while serving RTDE, where the bridge (`isochron-rtde`) is the
    /// robot on `robot/state` (one publisher per robot).
    states: Option<ipc_types::ports::Sender<RobotState>>,
    targets: ipc_types::ports::Receiver<PdTarget>,
    commands: ipc_types::ports::Subscriber<ipc_types::SimCommand>,
    /// Serving RTDE: the simulator is a robot and speaks only the robot's protocols.
    rtde: Option<crate::rtde::RtdeSide>,
    recorder: Option<Recorder>,
    sim: Sim,
    summary: Summary,
    latency: IpcLatency,
    seq: u64,
    target_seq: u64,
    /// Off the controllers' loop CPUs, checked now and then.
    off_loops: OffLoopCpus,
    /// Last: the ports above close before their node does.
    node: Node,
}

/// Keeps the simulator off the CPUs that controllers' loops hold on this host
/// ([`ipc_types::realtime::keep_off_loop_cpus`]), checked once a second since loops come and
/// go; logs each change.
struct OffLoopCpus {
    checked: std::time::Instant,
    cpus: Vec<usize>,
}

impl OffLoopCpus {
    fn new() -> Self {
        let mut off = Self { checked: std::time::Instant::now(), cpus: Vec::new() };
        off.check();
        off
    }

    fn check(&mut self) {
        self.checked = std::time::Instant::now();
        match ipc_types::realtime::keep_off_loop_cpus() {
            Ok(cpus) if cpus != self.cpus => {
                info!("running on CPUs {cpus:?}, off the controllers' loops");
                self.cpus = cpus;
            }
            Ok(_) => {}
            Err(e) => warn!("cannot keep off the controllers' loop CPUs: {e}"),
        }
    }

    fn now_and_then(&mut self) {
        if self.checked.elapsed() >= Duration::from_secs(1) {
            self.check();
        }
    }
}

impl Process<'_> {
    /// Sends `msg` on `robot/state` (nothing while serving RTDE).
    fn send_state(&mut self, msg: RobotState) -> Result<()> {
        if let Some(s) = &self.states {
            s.send(msg)?;
        }
        self.latency.published(msg.seq, clock::now_ns());
        Ok(())
    }

    /// Publishes the state now as the next one: on `robot/state`, or to the RTDE clients.
    fn publish(&mut self, holding: bool) -> Result<RobotState> {
        self.seq += 1;
        let msg = state_message(&self.sim, self.seq, status_flags(&self.sim, holding), self.target_seq);
        self.publish_message(msg)?;
        Ok(msg)
    }

    fn publish_message(&mut self, msg: RobotState) -> Result<()> {
        if let Some(r) = &self.rtde {
            r.update(&self.sim);
        }
        self.send_state(msg)?;
        if let Some(r) = self.recorder.as_mut() {
            r.write(&msg)?;
        }
        self.summary.states += 1;
        Ok(())
    }

    /// Applies pending commands; true when one asked for shutdown. A malformed one is
    /// counted and ignored, a malformed shutdown too.
    fn handle_commands(&mut self) -> Result<bool> {
        self.off_loops.now_and_then();
        let mut shutdown = false;
        while let Some(c) = self.commands.receive()? {
            if !c.is_valid() {
                self.summary.rejected_commands += 1;
                warn!("ignoring malformed simulator command (version {}, kind {})", c.version, c.kind);
                continue;
            }
            shutdown |= c.kind() == Ok(SimCommandKind::Shutdown);
            if self.rtde.is_some() && c.kind() == Ok(SimCommandKind::Freedrive) {
                // A UR enters freedrive by its program: the bridge's servo program does.
                info!(
                    "serving RTDE, freedrive comes from the robot's program (`isochron-rtde bridge` sends the servo \
                     program's freedrive command): ignoring sim/command's"
                );
                continue;
            }
            apply_command(&mut self.sim, &c);
        }
        Ok(shutdown)
    }

    /// Takes a target, or holds where the arm is if it is unusable.
    fn accept(&mut self, t: &PdTarget) {
        match check_target(t) {
            Ok((q, qd)) => {
                self.latency.answered(t, clock::now_ns());
                self.summary.targets += 1;
                if self.sim.offer_target(q, qd) {
                    self.target_seq = t.seq;
                }
            }
            Err(why) => {
                self.summary.rejected_targets += 1;
                warn!("{why}; holding position");
                self.sim.hold();
            }
        }
    }

    /// A target no older than the timeout (or of unknown age) is followed. An older one was
    /// sent before a stall of this process (SIGSTOP, a debugger) or of its controller, for a
    /// robot that has moved since: following it once kicked the tool to 1.34× its running
    /// speed after the soak's `SimulatorPause`. Counted, and the arm holds instead.
    fn current(&mut self, t: &PdTarget, now: u64, timeout_ns: u64) -> bool {
        let Some(age) = t.too_old(now, timeout_ns) else { return true };
        self.summary.stale_targets += 1;
        warn!("target {} is {:.0} ms old (more than ipc.target_timeout_s): not followed", t.seq, age as f64 * 1e-6);
        false
    }

    fn done(&self) -> bool {
        self.cfg.ipc.duration_s > 0.0 && self.sim.t >= self.cfg.ipc.duration_s - 1e-9
    }

    /// One control period per target, then one state; no faster than the recorders write.
    fn lockstep(&mut self, stop: &AtomicBool, mut last_msg: RobotState) -> Result<()> {
        let period_steps = ((self.cfg.ipc.control_period_s / self.sim.dt).round() as u64).max(1);
        let mut recorders = crate::recorders::Recorders::open(&self.node)?;
        while !stop.load(Ordering::Relaxed) && !self.done() {
            let Some(t) = self.targets.wait_latest(Duration::from_millis(100))? else {
                // Nobody answered: re-send the current state (same seq) so that a
                // controller that subscribed late gets one to answer.
                self.send_state(last_msg)?;
                if self.handle_commands()? {
                    break;
                }
                continue;
            };
            if self.handle_commands()? {
                break;
            }
            self.accept(&t);
            for _ in 0..period_steps {
                self.sim.step();
                self.summary.steps += 1;
            }
            if let Some(waited) = recorders.wait_for(self.seq + 1, stop)? {
                self.summary.recorder_waits += 1;
                self.summary.recorder_wait_s += waited.as_secs_f64();
            }
            last_msg = self.publish(false)?;
        }
        Ok(())
    }

    /// The physics paced by CLOCK_MONOTONIC, holding where no target came within the timeout.
    fn realtime(&mut self, stop: &AtomicBool) -> Result<()> {
        let state_every = ((self.cfg.physics.rate_hz / self.cfg.ipc.state_rate_hz).round() as u64).max(1);
        let dt_ns = (self.sim.dt * 1e9).round() as u64;
        let timeout_ns = (self.cfg.ipc.target_timeout_s * 1e9) as u64;
        let mut next = clock::now_ns();
        let mut last_target_ns = next;
        let mut holding = false;
        while !stop.load(Ordering::Relaxed) && !self.done() {
            if self.handle_commands()? {
                break;
            }
            let now = clock::now_ns();
            // Serving RTDE, the robot follows its servo program (holding until it plays), as
            // a real UR does; no iceoryx2 targets.
            let serving_rtde = self.rtde.as_mut().map(|r| r.servo_step(&mut self.sim)).is_some();
            if serving_rtde {
                last_target_ns = now;
                holding = false;
            } else if let Some(t) = self.targets.latest()?.filter(|t| self.current(t, now, timeout_ns)) {
                self.accept(&t);
                last_target_ns = now;
                holding = false;
            } else if !holding && now.saturating_sub(last_target_ns) > timeout_ns {
                if self.summary.targets > 0 {
                    warn!("no target for {:.0} ms: holding position", self.cfg.ipc.target_timeout_s * 1e3);
                }
                self.sim.hold();
                self.summary.holds += 1;
                holding = true;
            }
            self.sim.step();
            self.summary.steps += 1;
            if self.summary.steps % state_every == 0 {
                self.publish(holding)?;
            }
            next += dt_ns;
            let now = clock::now_ns();
            if now > next + CATCH_UP_NS {
                // Stopped (SIGSTOP, a debugger): skip ahead instead of racing through it.
                self.summary.skipped_s += (now - next) as f64 * 1e-9;
                next = now;
            }
            // Behind by less (preempted), the steps run back to back until on time again,
            // so that simulated time keeps wall time.
            clock::sleep_until(next);
        }
        Ok(())
    }
}

/// Runs until `stop` is set, a Shutdown command arrives, or `duration_s` of simulated time.
pub fn run(cfg: &SimConfig, seed: u64, stop: Arc<AtomicBool>, recorder: Option<Recorder>) -> Result<Summary> {
    let node = Node::new("ur5e-sim")?;
    let states = if cfg.rtde.enabled { None } else { Some(node.robot_state()?.sender()?) };
    let targets = node.pd_target()?.receiver()?.spinning(Duration::from_micros(cfg.ipc.lockstep_spin_us.into()));
    let commands = node.sim_commands()?.subscriber()?;
    let rtde = cfg.rtde.enabled.then(|| crate::rtde::RtdeSide::start(&cfg.rtde)).transpose()?;
    let mut p = Process {
        cfg,
        node,
        states,
        targets,
        commands,
        rtde,
        recorder,
        sim: Sim::new(cfg, seed),
        summary: Summary::default(),
        latency: IpcLatency::new(),
        off_loops: OffLoopCpus::new(),
        seq: 0,
        target_seq: 0,
    };
    let state_every = ((cfg.physics.rate_hz / cfg.ipc.state_rate_hz).round() as u64).max(1);
    info!("ur5e-sim: {:?} mode, physics {} Hz, states every {} steps", cfg.ipc.mode, cfg.physics.rate_hz, state_every);
    let first = state_message(&p.sim, 0, 0, 0);
    p.publish_message(first)?;
    match cfg.ipc.mode {
        Mode::Lockstep => p.lockstep(&stop, first)?,
        Mode::Realtime => p.realtime(&stop)?,
    }
    p.summary.sim_time = p.sim.t;
    p.summary.ipc_latency_us = Percentiles::of(&p.latency.hist);
    info!("ur5e-sim stopped: {:?}", p.summary);
    Ok(p.summary)
}

/// The [`RobotState::flags`] of the simulator's state now.
pub fn status_flags(sim: &Sim, holding: bool) -> u32 {
    let mut f = 0;
    if holding {
        f |= state_flags::HOLDING;
    }
    if sim.disturbance.control_cut(sim.t) {
        f |= state_flags::CONTROL_CUT;
    }
    if sim.disturbance.protective_stop {
        f |= state_flags::PROTECTIVE_STOP | state_flags::CONTROL_CUT;
    }
    if sim.freedrive {
        f |= state_flags::FREEDRIVE | state_flags::CONTROL_CUT;
    }
    if sim.at_limit {
        f |= state_flags::AT_LIMIT;
    }
    if sim.disturbance.force(sim.t).norm_squared() > 0.0 {
        f |= state_flags::FORCE;
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recording_names_its_columns_as_the_export_does_and_gives_their_units() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("states.csv");
        let mut r = Recorder::create(&path).unwrap();
        let sim = Sim::new(&SimConfig::default(), 0);
        r.write(&state_message(&sim, 1, state_flags::HOLDING, 0)).unwrap();
        drop(r);
        let text = std::fs::read_to_string(&path).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next().unwrap(), ipc_types::state_csv::header().join(","));
        assert!(lines.next().unwrap().starts_with("1,0.000000,1,holding,0,"));
        let units = std::fs::read_to_string(dir.path().join("states.columns.csv")).unwrap();
        assert!(
            units.starts_with("column,unit,meaning\n") && units.contains("x y z,m,") && units.contains("q0…q5,rad,")
        );
    }
}
