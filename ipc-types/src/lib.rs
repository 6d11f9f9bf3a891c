//! # ipc-types: what crosses process boundaries
//!
//! The `#[repr(C)]`, zero-copy message types that the simulator (`ur5e-sim`), the controller
//! (`isochrond`) and the CLI (`isochronctl`) exchange over iceoryx2 shared memory, and the
//! service names they meet on. Each type is defined once, here: two copies of the "same"
//! struct in two binaries would be incompatible types to iceoryx2.
//!
//! Every message carries a `version` field; receivers refuse messages whose version differs
//! from [`VERSION`] rather than misread them.

use iceoryx2::prelude::ZeroCopySend;

pub mod clock;
pub mod ports;

/// Message layout version. Bump on any change to a type below.
pub const VERSION: u32 = 2;

/// Joint count of the UR5e.
pub const DOF: usize = 6;

/// Service names, relative to a namespace (see [`service::namespaced`]).
pub mod service {
    /// Simulator → controller: [`super::RobotState`].
    pub const ROBOT_STATE: &str = "robot/state";
    /// Event paired with `ROBOT_STATE`, notified after each state.
    pub const ROBOT_STATE_EVENT: &str = "robot/state/event";
    /// Controller → simulator: [`super::PdTarget`].
    pub const PD_TARGET: &str = "robot/target";
    /// Event paired with `PD_TARGET`.
    pub const PD_TARGET_EVENT: &str = "robot/target/event";
    /// Anyone → simulator: [`super::SimCommand`].
    pub const SIM_COMMAND: &str = "sim/command";
    /// CLI → controller request/response: [`super::ControlCommand`] → [`super::CommandReply`].
    pub const CONTROL: &str = "control";
    /// Controller → anyone: [`super::Telemetry`], once a second.
    pub const TELEMETRY: &str = "telemetry";

    /// Environment variable naming the namespace, so that several robot/controller pairs (or
    /// parallel tests) can share one machine. Default `isochron`.
    pub const NAMESPACE_ENV: &str = "ISOCHRON_NAMESPACE";

    /// `<namespace>/<name>`.
    pub fn namespaced(name: &str) -> String {
        let ns = std::env::var(NAMESPACE_ENV).unwrap_or_else(|_| "isochron".into());
        format!("{ns}/{name}")
    }
}

/// Bits of [`RobotState::flags`].
pub mod state_flags {
    /// No target arrived within the timeout: the servo holds the current position.
    pub const HOLDING: u32 = 1 << 0;
    /// A control cut (anomaly) is in progress: new targets are ignored.
    pub const CONTROL_CUT: u32 = 1 << 1;
    /// A joint sits at a position limit.
    pub const AT_LIMIT: u32 = 1 << 2;
    /// An external force acts on the tool.
    pub const FORCE: u32 = 1 << 3;
}

/// The robot's measured state, published by the simulator.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("isochron::RobotState")]
pub struct RobotState {
    pub version: u32,
    pub flags: u32,
    pub seq: u64,
    /// Simulated time, s.
    pub sim_time: f64,
    /// Joint positions (rad), velocities (rad/s), applied torques (N m).
    pub q: [f64; DOF],
    pub qd: [f64; DOF],
    pub tau: [f64; DOF],
    /// Tool site in the world: position (m), orientation (w, x, y, z), linear velocity (m/s).
    pub tool_pos: [f64; 3],
    pub tool_quat: [f64; 4],
    pub tool_vel: [f64; 3],
    /// Sequence number of the last target the servo accepted (0: none yet).
    pub target_seq: u64,
}

impl Default for RobotState {
    fn default() -> Self {
        Self {
            version: VERSION,
            flags: 0,
            seq: 0,
            sim_time: 0.0,
            q: [0.0; DOF],
            qd: [0.0; DOF],
            tau: [0.0; DOF],
            tool_pos: [0.0; 3],
            tool_quat: [1.0, 0.0, 0.0, 0.0],
            tool_vel: [0.0; 3],
            target_seq: 0,
        }
    }
}

impl RobotState {
    /// Every number is finite and the version matches: safe to act on.
    pub fn is_valid(&self) -> bool {
        self.version == VERSION
            && self.sim_time.is_finite()
            && [&self.q[..], &self.qd, &self.tau, &self.tool_pos, &self.tool_quat, &self.tool_vel]
                .iter()
                .all(|s| s.iter().all(|v| v.is_finite()))
    }
}

/// A joint-space PD target for the servo, published by the controller.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("isochron::PdTarget")]
pub struct PdTarget {
    pub version: u32,
    pub flags: u32,
    pub seq: u64,
    /// The robot state this target answers (its `seq`), for latency accounting.
    pub state_seq: u64,
    /// Target joint positions (rad) and velocities (rad/s).
    pub q: [f64; DOF],
    pub qd: [f64; DOF],
}

impl Default for PdTarget {
    fn default() -> Self {
        Self { version: VERSION, flags: 0, seq: 0, state_seq: 0, q: [0.0; DOF], qd: [0.0; DOF] }
    }
}

impl PdTarget {
    pub fn is_valid(&self) -> bool {
        self.version == VERSION && self.q.iter().chain(&self.qd).all(|v| v.is_finite())
    }
}

/// What a [`SimCommand`] asks the simulator to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum SimCommandKind {
    /// Ignore new targets and keep the last one for `value[0]` seconds (the paper's anomaly),
    /// from simulated time `value[1]` (0 or past: now).
    ControlCut = 1,
    /// Gaussian force noise at the tool, σ = `value[0]` N per axis, resampled at `value[1]` Hz.
    ForceNoise = 2,
    /// Constant force `value[0..3]` N at the tool for `value[3]` s (0: until changed).
    ForceConstant = 3,
    /// Remove all disturbances.
    ClearDisturbances = 4,
    /// Stop the simulator process.
    Shutdown = 5,
}

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("isochron::SimCommand")]
pub struct SimCommand {
    pub version: u32,
    /// A [`SimCommandKind`] discriminant. Kept as a plain integer: an enum read from shared
    /// memory with an unknown value would be undefined behaviour.
    pub kind: u32,
    pub value: [f64; 4],
}

impl SimCommand {
    pub fn new(kind: SimCommandKind, value: [f64; 4]) -> Self {
        Self { version: VERSION, kind: kind as u32, value }
    }

    /// The command's kind, or the unknown discriminant.
    pub fn kind(&self) -> Result<SimCommandKind, u32> {
        use SimCommandKind::*;
        [ControlCut, ForceNoise, ForceConstant, ClearDisturbances, Shutdown]
            .into_iter()
            .find(|k| *k as u32 == self.kind)
            .ok_or(self.kind)
    }
}

/// What a [`ControlCommand`] asks the controller to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    Status = 1,
    /// Control cut of `value` seconds, carried out by the simulator.
    Anomaly = 2,
    /// Phase-speed factor.
    SlowMotion = 3,
    /// Scale of the decoded motion about the cycle's centre.
    Reshape = 4,
    /// Interactive feedback on (`value` = 1) or off (0).
    Feedback = 5,
    /// Feedback gain g (1/s).
    FeedbackGain = 6,
    /// Force noise σ (N), forwarded to the simulator.
    ForceNoise = 7,
    /// Measure the feedback's lag τ now (feedback held off for the window).
    Calibrate = 8,
}

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("isochron::ControlCommand")]
pub struct ControlCommand {
    pub version: u32,
    /// A [`ControlKind`] discriminant (a plain integer, as for [`SimCommand::kind`]).
    pub kind: u32,
    pub value: f64,
    /// For `Anomaly`: the simulated time at which it starts (0: now). Lets experiments in
    /// lockstep place it exactly.
    pub at: f64,
}

impl ControlCommand {
    pub fn new(kind: ControlKind, value: f64) -> Self {
        Self { version: VERSION, kind: kind as u32, value, at: 0.0 }
    }

    pub fn kind(&self) -> Result<ControlKind, u32> {
        use ControlKind::*;
        [Status, Anomaly, SlowMotion, Reshape, Feedback, FeedbackGain, ForceNoise, Calibrate]
            .into_iter()
            .find(|k| *k as u32 == self.kind)
            .ok_or(self.kind)
    }
}

/// A fixed-size UTF-8 text field (no pointers may cross shared memory).
pub type Text = [u8; 96];

/// Writes `s` into a [`Text`], truncated at a character boundary.
pub fn text(s: &str) -> Text {
    let mut out = [0u8; 96];
    let mut end = s.len().min(out.len());
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&s.as_bytes()[..end]);
    out
}

/// Reads a [`Text`] back.
pub fn text_str(t: &Text) -> &str {
    let end = t.iter().position(|&b| b == 0).unwrap_or(t.len());
    std::str::from_utf8(&t[..end]).unwrap_or("<invalid utf-8>")
}

/// The controller's answer to a [`ControlCommand`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("isochron::CommandReply")]
pub struct CommandReply {
    pub version: u32,
    /// 1 accepted, 0 refused.
    pub accepted: u32,
    /// Why it was refused, or what was done.
    pub message: Text,
    /// The status snapshot at the time of the reply.
    pub telemetry: Telemetry,
}

/// Bits of [`Telemetry::faults`].
pub mod fault {
    /// No state within the stale timeout (peer gone?).
    pub const STALE_STATE: u32 = 1 << 0;
    /// A state held NaN/inf or a wrong version.
    pub const BAD_STATE: u32 = 1 << 1;
    /// The desired motion left the workspace/joint limits or IK failed; the last safe target
    /// is held.
    pub const LIMIT: u32 = 1 << 2;
    /// Deadline overruns in the last second.
    pub const OVERRUN: u32 = 1 << 3;
}

/// Percentiles of one HDR histogram, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("isochron::Percentiles")]
pub struct Percentiles {
    pub count: u64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// The percentile table of the loop's three histograms (µs), as isochrond prints it on
/// shutdown and `isochronctl stats` prints it from telemetry.
pub fn jitter_table(wake: &Percentiles, compute: &Percentiles, age: &Percentiles, ticks: u64, overruns: u64) -> String {
    let mut s = String::from("histogram          count       p50       p90       p99     p99.9       max   (µs)\n");
    for (name, p) in [("wake latency", wake), ("tick compute", compute), ("state age", age)] {
        s += &format!(
            "{name:<14} {:>9} {:>9.0} {:>9.0} {:>9.0} {:>9.0} {:>9.0}\n",
            p.count, p.p50, p.p90, p.p99, p.p999, p.max
        );
    }
    s + &format!("ticks {ticks}, overruns {overruns}")
}

/// The controller's status, published once a second and returned with every reply.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("isochron::Telemetry")]
pub struct Telemetry {
    pub version: u32,
    pub faults: u32,
    pub ticks: u64,
    pub overruns: u64,
    pub rate_hz: f64,
    pub feedback_on: u32,
    /// 0: phase-amplitude model, 1: rhythmic DMP baseline.
    pub policy: u32,
    pub feedback_gain: f64,
    pub speed: f64,
    pub scale: f64,
    /// First phase φ₁ (unwrapped, rad) and the latest tracking error (m).
    pub phase: f64,
    pub tracking_error: f64,
    /// Where the feedback's lag came from: 0 none, 1 config, 2 calibrated.
    pub lag_source: u32,
    /// Calibration: 0 not run, 1 running, 2 done, 3 refused (the log says why).
    pub calibration: u32,
    /// The lag τ in use (s), the bias subtracted from the first phase's residual (rad), and
    /// on the last tick the first phase's residual (rad) and the schedule's multiplier of g.
    pub lag_s: f64,
    pub phase_bias: f64,
    pub phase_residual: f64,
    pub gain_schedule: f64,
    pub wake_latency: Percentiles,
    pub compute: Percentiles,
    pub state_age: Percentiles,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_round_trip_and_unknowns_are_reported() {
        let c = SimCommand::new(SimCommandKind::ForceNoise, [100.0, 50.0, 0.0, 0.0]);
        assert_eq!(c.kind(), Ok(SimCommandKind::ForceNoise));
        assert_eq!(SimCommand { kind: 99, ..c }.kind(), Err(99));
        let c = ControlCommand::new(ControlKind::Reshape, 0.5);
        assert_eq!(c.kind(), Ok(ControlKind::Reshape));
        assert_eq!(ControlCommand { kind: 0, ..c }.kind(), Err(0));
    }

    #[test]
    fn non_finite_states_are_invalid() {
        let mut s = RobotState::default();
        assert!(s.is_valid());
        s.qd[3] = f64::NAN;
        assert!(!s.is_valid());
        let s = RobotState { version: VERSION + 1, ..Default::default() };
        assert!(!s.is_valid());
    }

    #[test]
    fn text_truncates_on_char_boundaries() {
        let long = "é".repeat(80);
        let t = text(&long);
        assert_eq!(text_str(&t).chars().count(), 48);
        assert_eq!(text_str(&text("refused: speed 3 > 2")), "refused: speed 3 > 2");
    }
}
