//! The controller's tick, with its safety rules: robot state → observation → policy →
//! desired tool position and velocity → inverse kinematics → a bounded PD target.
//!
//! Fail safe: a policy error or a desired motion that IK cannot reach holds the last safe
//! target (never a jump) and raises a fault bit. A stale, malformed or out-of-range state
//! sends no target at all (the robot side holds on its own): nothing bounds a target by a
//! robot nobody measures, and a kept target would be taken by whatever answers next, a
//! restarted simulator or another arm. The controller recovers by itself when good states
//! return: a gap in them (none, or late) pauses the motion like a reported stop, a malformed
//! state loses it. A robot that reports a stop (`state_flags::STOPPED`) is held where it is; when the
//! stop ends the motion goes on from where it stopped while the robot is still there
//! ([`Policy::resume`]), else the policy restarts from it, z = h(x). Every target, held ones
//! too, stays within `max_target_lead_rad` of the measured joints and within the joint-speed
//! step of the last target; a followed tool position stays within `max_tool_lead_m` of the
//! measured tool, plus what a servo lagging by `max_tool_lead_s` may trail it by.
//!
//! The controller has a lifecycle ([`Lifecycle`], `[lifecycle]` of the daemon config): it comes
//! up holding (the measured joints as its target), starts the motion only when asked and only
//! with the robot near the start pose, and a hold brings the robot to rest with a uniform
//! deceleration from its measured motion. A start resumes like the end of a reported stop, its
//! speed ramped: the first from the robot, one after a hold from where the motion stopped.
//!
//! Models of a rod held by its head (`observe`) give a desired head and tail: the tool goes to
//! the head with the rod's axis along head → tail (the roll about the axis held, as in the
//! reference orientation), within a cone of `max_rod_tilt_deg` about the reference axis; both
//! points obey the workspace box and the tool-lead bound.

use ipc_types::{Lifecycle, RobotState, fault};
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3, Vector6};
use ur5e::{DOF, JointVec, UR5E};

use crate::lifecycle::{Hold, Motion, Pace, PolicySync};
use crate::policy::{Policy, TickParams};
use isochron_model::observe::{Observation, Rod, ToolState};

/// Limits on what the controller may ask of the robot (`[limits]` of the daemon config).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Lower corner of the axis-aligned workspace box for the tool position (m, world frame).
    pub workspace_min: [f64; 3],
    /// Upper corner of the workspace box (m, world frame).
    pub workspace_max: [f64; 3],
    /// Joint speed bound (rad/s) for q̇* and for the step between successive q*.
    pub max_joint_speed: f64,
    /// A state older than this (s) is stale.
    pub stale_after_s: f64,
    /// The most a target may lead the measured joints, per joint (rad). Bounds what the servo
    /// is asked after a control cut, a push or a stall, whatever the previous targets were.
    pub max_target_lead_rad: f64,
    /// The most the desired tool position may lead the measured tool (m) at rest; the bound
    /// grows by what a servo lagging by up to `max_tool_lead_s` may trail the desired point by:
    /// the lesser of the farthest the point was from where it is now over the last
    /// `max_tool_lead_s` seconds and `max_tool_lead_s` × its peak desired speed there (τ ≈
    /// 0.2 s for the simulator's PD servo, the calibrated lag in `isochronctl status`, so
    /// `max_tool_lead_s` must exceed τ). Not the speed of the moment: a decelerating motion
    /// leaves the lag behind it (the baton's beat: the robot 35 mm behind while the desired
    /// point turned round at 0.1 m/s, where 0.3 s × its speed allowed 13 mm). Bounds how fast
    /// the robot resumes after a stall or a push: the decoded motion may then be far ahead.
    pub max_tool_lead_m: f64,
    /// See `max_tool_lead_m` (s).
    pub max_tool_lead_s: f64,
    /// After a stop the robot reported or a hold, the motion restarts slowly: its speed ramps
    /// from 0 to the operator's over this time (s; 0: at once), open loop meanwhile (the
    /// encoder misreads a tool this slow, and the robot starts from rest).
    pub resume_ramp_s: f64,
    /// For rod models: the most the rod's axis may tilt from the reference orientation's
    /// (degrees); a desired axis beyond is brought back to the cone's edge.
    pub max_rod_tilt_deg: f64,
}

/// Upper bound of [`Limits::max_target_lead_rad`] in configs, rad.
pub const MAX_TARGET_LEAD_RAD: f64 = 1.0;
/// Upper bound of [`Limits::max_tool_lead_m`] in configs, m.
pub const MAX_TOOL_LEAD_M: f64 = 1.0;
/// Upper bound of [`Limits::max_tool_lead_s`] in configs, s.
pub const MAX_TOOL_LEAD_S: f64 = 2.0;
/// Upper bound of [`Limits::resume_ramp_s`] in configs, s.
pub const MAX_RESUME_RAMP_S: f64 = 10.0;
/// Upper bound of [`Limits::max_rod_tilt_deg`] in configs, degrees (a rod turned beyond would
/// point back through the tool's flange).
pub const MAX_ROD_TILT_DEG: f64 = 90.0;

impl Default for Limits {
    fn default() -> Self {
        Self {
            workspace_min: [-0.7, 0.0, 0.1],
            workspace_max: [0.7, 0.9, 1.0],
            max_joint_speed: 2.0,
            stale_after_s: 0.1,
            max_target_lead_rad: 0.3,
            max_tool_lead_m: 0.01,
            max_tool_lead_s: 0.3,
            resume_ramp_s: 1.0,
            max_rod_tilt_deg: 45.0,
        }
    }
}

impl Limits {
    /// Checks every value that could switch a safety rule off, naming the field and its range;
    /// `period_s`: the loop's period (a state is stale no sooner than one period).
    pub fn validate(&self, period_s: f64) -> Result<(), String> {
        let l = self;
        for a in 0..3 {
            if !(l.workspace_min[a].is_finite()
                && l.workspace_max[a].is_finite()
                && l.workspace_min[a] < l.workspace_max[a])
            {
                return Err("limits.workspace_min must be below limits.workspace_max on every axis".into());
            }
        }
        if !(l.max_joint_speed > 0.0 && l.max_joint_speed <= ur5e::MAX_JOINT_SPEED) {
            return Err(format!(
                "limits.max_joint_speed must be within (0, {:.4}] rad/s (the UR5e's 180 °/s), got {}",
                ur5e::MAX_JOINT_SPEED,
                l.max_joint_speed
            ));
        }
        // Below one period every state would be stale; above 1 s a vanished peer goes unnoticed.
        if !(l.stale_after_s >= period_s && l.stale_after_s <= 1.0) {
            return Err(format!(
                "limits.stale_after_s must be within [{period_s}, 1] s (one loop period to one second), got {}",
                l.stale_after_s
            ));
        }
        if !(l.max_target_lead_rad > 0.0 && l.max_target_lead_rad <= MAX_TARGET_LEAD_RAD) {
            return Err(format!(
                "limits.max_target_lead_rad must be within (0, {MAX_TARGET_LEAD_RAD}] rad, got {}",
                l.max_target_lead_rad
            ));
        }
        if !(l.max_tool_lead_m > 0.0 && l.max_tool_lead_m <= MAX_TOOL_LEAD_M) {
            return Err(format!(
                "limits.max_tool_lead_m must be within (0, {MAX_TOOL_LEAD_M}] m, got {}",
                l.max_tool_lead_m
            ));
        }
        if !(l.resume_ramp_s >= 0.0 && l.resume_ramp_s <= MAX_RESUME_RAMP_S) {
            return Err(format!(
                "limits.resume_ramp_s must be within [0, {MAX_RESUME_RAMP_S}] s, got {}",
                l.resume_ramp_s
            ));
        }
        if !(l.max_tool_lead_s >= 0.0 && l.max_tool_lead_s <= MAX_TOOL_LEAD_S) {
            return Err(format!(
                "limits.max_tool_lead_s must be within [0, {MAX_TOOL_LEAD_S}] s (at least the servo's lag, see \
                 `isochronctl status`), got {}",
                l.max_tool_lead_s
            ));
        }
        if !(l.max_rod_tilt_deg > 0.0 && l.max_rod_tilt_deg <= MAX_ROD_TILT_DEG) {
            return Err(format!(
                "limits.max_rod_tilt_deg must be within (0, {MAX_ROD_TILT_DEG}] degrees, got {}",
                l.max_rod_tilt_deg
            ));
        }
        Ok(())
    }
}

/// `[lifecycle]` of the daemon config: how the controller comes up and what a start accepts.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LifecycleConfig {
    /// `holding`: come up holding and wait for a start (`isochronctl start`). `running`: start
    /// on the first good state, if it is near the start pose (else hold, as a refused start).
    pub initial: Lifecycle,
    /// The joints (rad) the model's demonstrations start from; a start refuses a robot farther
    /// than `max_start_distance_rad` from them on any joint (or from where a hold stopped it).
    pub start_pose: [f64; DOF],
    /// See `start_pose` (rad, within (0, 1]).
    pub max_start_distance_rad: f64,
    /// A hold decelerates the targets from the robot's measured joint speeds to rest over this
    /// time (s, within [0, 2]; 0: the measured joints at once).
    pub stop_s: f64,
}

/// Upper bound of [`LifecycleConfig::max_start_distance_rad`] in configs, rad.
pub const MAX_START_DISTANCE_RAD: f64 = 1.0;
/// Upper bound of [`LifecycleConfig::stop_s`] in configs, s.
pub const MAX_STOP_S: f64 = 2.0;

impl Default for LifecycleConfig {
    fn default() -> Self {
        Self { initial: Lifecycle::Holding, start_pose: ur5e::HOME, max_start_distance_rad: 0.2, stop_s: 0.1 }
    }
}

impl LifecycleConfig {
    /// Checks every value, naming the field and its range.
    pub fn validate(&self) -> Result<(), String> {
        let d = self.max_start_distance_rad;
        if !(d.is_finite() && d > 0.0 && d <= MAX_START_DISTANCE_RAD) {
            return Err(format!(
                "lifecycle.max_start_distance_rad must be within (0, {MAX_START_DISTANCE_RAD}] rad, got {d}"
            ));
        }
        if !(self.stop_s.is_finite() && (0.0..=MAX_STOP_S).contains(&self.stop_s)) {
            return Err(format!("lifecycle.stop_s must be within [0, {MAX_STOP_S}] s, got {}", self.stop_s));
        }
        for (v, j) in self.start_pose.iter().zip(&UR5E.joints) {
            if !(v.is_finite() && *v >= j.range.0 && *v <= j.range.1) {
                return Err(format!(
                    "lifecycle.start_pose: {} = {v} rad is outside the joint's range [{:.4}, {:.4}]",
                    j.name, j.range.0, j.range.1
                ));
            }
        }
        Ok(())
    }
}

/// Why a start was refused: the robot is too far from every pose a start accepts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartRefusal {
    /// The largest joint distance from the nearest accepted pose, rad.
    pub distance_rad: f64,
    /// The joint where it is largest.
    pub joint: usize,
    /// The bound, `lifecycle.max_start_distance_rad`.
    pub max_rad: f64,
}

impl std::fmt::Display for StartRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the robot is {:.3} rad from the start pose on {} (lifecycle.max_start_distance_rad = {}): bring it to \
             lifecycle.start_pose, then start",
            self.distance_rad, UR5E.joints[self.joint].name, self.max_rad
        )
    }
}

/// What one tick produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// False when there is nothing safe to send (no target yet and no usable measurement):
    /// the simulator's own timeout then holds the robot.
    pub send: bool,
    /// Target joint positions, rad.
    pub q: [f64; DOF],
    /// Target joint velocities, rad/s.
    pub qd: [f64; DOF],
    /// `ipc_types::fault` bits of this tick.
    pub faults: u32,
    /// Desired tool position (m) and the measured one, for telemetry.
    pub desired_pos: [f64; 3],
    /// The measured tool position (m), for telemetry.
    pub measured_pos: [f64; 3],
    /// The policy's first phase after the tick (rad, unwrapped).
    pub phase: f64,
    /// How long the tick's stages took (ns): encode, flow + feedback, decode, IK + limits (the
    /// middle of `ipc_types::STAGES`; zeros where a stage did not run).
    pub stage_ns: [u64; 4],
}

/// The desired motion's way out of a restart at rest: it begins at the robot, not where the
/// policy's first decode lies (the shipped encoder read the simulated robot resting at its start
/// pose 87 mm away, and the tool-lead bound raised LIMIT at every start), and hands over to the
/// policy's motion over the resume ramp: x* = ζ(z) + w(t) (x₀ − ζ(z₀)), w falling from 1 to 0
/// along a smoothstep, its rate added to the velocity observables. A tool's orientation turns
/// the same way from the measured one to the reference (a robot that sagged while held is
/// tilted: the reference at once asked a 0.05 rad step of wrist 1, over the joint-speed bound).
#[derive(Debug, Clone)]
struct StartBlend {
    /// x₀ − ζ(z₀) per observable (0 for velocities), robot units.
    offset: Vec<f64>,
    /// The tool's orientation at the restart.
    orientation: UnitQuaternion<f64>,
    /// Seconds since the restart, the hand-over's length, and this tick's weight w.
    t: f64,
    span: f64,
    w: f64,
}

impl StartBlend {
    /// A blend for `n` observables that is over (allocated once: the tick allocates nothing).
    fn over(n: usize) -> Self {
        Self { offset: vec![0.0; n], orientation: UnitQuaternion::identity(), t: 0.0, span: 0.0, w: 0.0 }
    }

    /// Begins the hand-over that puts the first desired observation `x_des` on the measured
    /// `x`, and the orientation on the measured `orientation`, over `span` s.
    fn begin(&mut self, obs: &Observation, x: &[f64], x_des: &[f64], orientation: UnitQuaternion<f64>, span: f64) {
        for i in 0..x.len() {
            self.offset[i] = if obs.velocity_of[i].is_some() { 0.0 } else { x[i] - x_des[i] };
        }
        (self.orientation, self.t, self.span, self.w) = (orientation, 0.0, span, 1.0);
    }

    /// Ends it at once (a resync from the robot).
    fn end(&mut self) {
        (self.t, self.w) = (self.span, 0.0);
    }

    /// The orientation between the restart's and `reference`, at this tick's weight.
    fn orientation(&self, reference: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        if self.w <= 0.0 {
            return *reference;
        }
        self.orientation.try_slerp(reference, 1.0 - self.w, 1e-9).unwrap_or(*reference)
    }

    /// Adds this tick's share of the offset to `x_des` and advances by `dt`; nothing once
    /// handed over.
    fn apply(&mut self, obs: &Observation, x_des: &mut [f64], dt: f64) {
        let s = self.t / self.span;
        if !(s < 1.0) {
            self.w = 0.0;
            return;
        }
        let (w, rate) = (1.0 - s * s * (3.0 - 2.0 * s), -6.0 * s * (1.0 - s) / self.span);
        self.w = w;
        for i in 0..x_des.len() {
            x_des[i] += match obs.velocity_of[i] {
                Some(of) => self.offset[of] * rate,
                None => self.offset[i] * w,
            };
        }
        self.t += dt;
    }
}

/// The longest hand-over from the robot to the policy's motion after a restart at rest, s
/// (within the resume ramp).
pub const START_BLEND_S: f64 = 0.4;

/// How long states must run forward after their sequence ran backwards before the policy
/// restarts from the robot, s.
pub const SOURCE_HOLD_S: f64 = 1.0;

/// Where a desired point has been, and how fast it was said to move, over a sliding window (the
/// last `max_tool_lead_s` seconds of ticks), allocated once: the lead bound's measure of how
/// far a servo lagging by up to the window can trail it. Ticks that do not follow (holds)
/// advance the clock without a sample, so a path from before a stall has left the window when
/// the motion resumes.
#[derive(Debug, Clone)]
struct RecentPath {
    /// (time, position, the desired speed), oldest first.
    queue: std::collections::VecDeque<(f64, [f64; 3], f64)>,
}

/// Samples a [`RecentPath`] holds at most: the longest window ([`MAX_TOOL_LEAD_S`]) at the
/// fastest loop (1 kHz). Beyond it the oldest goes first (a shorter window, never a longer one).
const RECENT_PATH_SAMPLES: usize = (MAX_TOOL_LEAD_S * 1000.0) as usize + 1;

impl RecentPath {
    fn new() -> Self {
        Self { queue: std::collections::VecDeque::with_capacity(RECENT_PATH_SAMPLES) }
    }

    /// Adds the desired point `pos` and its desired `speed` at time `t`; returns the lead a
    /// servo lagging by up to `window` may have on it (m): the lesser of the farthest the point
    /// was from `pos` over (t − window, t] and `window` × its peak desired speed there. Each
    /// alone is too loose somewhere: the path lets a jump of the desired point through at once
    /// (it "covered" the jump), the speed does not see a jump but lets a point that moved
    /// back and forth lead by more than it is away.
    fn lag_allowance(&mut self, t: f64, pos: [f64; 3], speed: f64, window: f64) -> f64 {
        if self.queue.len() == RECENT_PATH_SAMPLES {
            self.queue.pop_front();
        }
        self.queue.push_back((t, pos, speed));
        while self.queue.front().is_some_and(|&(at, _, _)| at <= t - window) {
            self.queue.pop_front();
        }
        let (away, peak) =
            self.queue.iter().fold((0.0, 0.0), |(d, v): (f64, f64), (_, p, sp)| (d.max(dist(p, &pos)), v.max(*sp)));
        away.min(window * peak)
    }
}

fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The tick with its safety rules, around one policy.
pub struct Controller {
    policy: Box<dyn Policy>,
    obs: Observation,
    /// The limits in force (SIGHUP replaces them, through [`Self::set_limits`]).
    pub limits: Limits,
    orientation: UnitQuaternion<f64>,
    /// The last target sent, safe by construction.
    last: Option<([f64; DOF], [f64; DOF])>,
    /// How the policy stands to the robot.
    sync: PolicySync,
    /// The speed ramp after the robot was brought to rest.
    pace: Pace,
    /// The newest state's sequence number.
    last_seq: Option<u64>,
    /// Seconds left of the hold after the states' sequence ran backwards.
    source_hold_s: f64,
    /// How the controller comes up and what a start accepts.
    lifecycle_cfg: LifecycleConfig,
    /// Running, holding, or holding with a start asked for.
    motion: Motion,
    /// The last start refused, until the driver takes it.
    start_refused: Option<StartRefusal>,
    /// While holding, the distance from the nearest accepted start pose on the last tick (rad;
    /// −1 without a state), and its joint.
    start_distance_rad: f64,
    start_joint: usize,
    /// The last state's `state_flags` (0 without one).
    state_flags: u32,
    /// The hand-over from the robot to the policy's motion after a restart at rest.
    blend: StartBlend,
    /// Seconds of ticks since construction (the clock of the lead bound's windows).
    clock_s: f64,
    /// The desired tool's (a rod's head's) and a rod's tail's recent paths, for the lead bound.
    tool_path: RecentPath,
    tail_path: RecentPath,
    x: Vec<f64>,
    x_des: Vec<f64>,
}

impl Controller {
    /// `orientation`: the reference orientation of the tool, held while following positions;
    /// for rod models the centre of the tilt cone and the roll held.
    pub fn new(policy: Box<dyn Policy>, obs: Observation, limits: Limits, orientation: UnitQuaternion<f64>) -> Self {
        let n = obs.len();
        Self {
            policy,
            obs,
            limits,
            orientation,
            last: None,
            sync: PolicySync::Fresh,
            pace: Pace::Full,
            last_seq: None,
            source_hold_s: 0.0,
            lifecycle_cfg: LifecycleConfig { initial: Lifecycle::Running, ..Default::default() },
            motion: Motion::Running,
            start_refused: None,
            start_distance_rad: -1.0,
            start_joint: 0,
            state_flags: 0,
            blend: StartBlend::over(n),
            clock_s: 0.0,
            tool_path: RecentPath::new(),
            tail_path: RecentPath::new(),
            x: vec![0.0; n],
            x_des: vec![0.0; n],
        }
    }

    /// The controller with this lifecycle: it comes up holding, or (`initial = running`) starts
    /// on the first good state near the start pose. [`Self::new`] alone runs at once.
    pub fn with_lifecycle(mut self, cfg: LifecycleConfig) -> Self {
        self.motion = Motion::at_start_up(cfg.initial);
        self.lifecycle_cfg = cfg;
        self
    }

    /// New limits (SIGHUP); refused, keeping the old, unless every value is within its range
    /// (the config's load names the field: this is the last line of defence).
    pub fn set_limits(&mut self, limits: Limits) -> Result<(), &'static str> {
        // A state is stale no sooner than one tick of the fastest loop (1 kHz).
        if limits.validate(1e-3).is_err() {
            return Err("the new [limits] are out of range; keeping the old");
        }
        self.limits = limits;
        Ok(())
    }

    /// Holding or running.
    pub fn lifecycle(&self) -> Lifecycle {
        self.motion.lifecycle()
    }

    /// While holding, how far the measured joints were from the nearest pose a start accepts on
    /// the last tick (rad, largest over the joints); −1 while running or without a state.
    pub fn start_distance_rad(&self) -> f64 {
        if self.motion.is_running() { -1.0 } else { self.start_distance_rad }
    }

    /// The joint of [`Self::start_distance_rad`] (0 = base … 5 = wrist 3).
    pub fn start_joint(&self) -> usize {
        self.start_joint
    }

    /// The lifecycle's settings (what a start accepts).
    pub fn lifecycle_config(&self) -> &LifecycleConfig {
        &self.lifecycle_cfg
    }

    /// The `state_flags` of the last state the controller was given (a control cut, a stop
    /// the robot reports); 0 on a tick without one.
    pub fn state_flags(&self) -> u32 {
        self.state_flags
    }

    /// The policy's first phase (rad, unwrapped), or None before the policy first ran: until
    /// then it holds its initial value, which no robot was read for.
    pub fn phase(&self) -> Option<f64> {
        self.sync.has_run().then(|| self.policy.phase())
    }

    /// Asks for the motion to start on the next good state (decided there against the start
    /// pose; a refusal is kept for [`Self::take_start_refusal`]).
    pub fn request_start(&mut self) -> Result<(), &'static str> {
        self.motion = self.motion.ask_start()?;
        Ok(())
    }

    /// Brings the robot to rest where it is and holds it there (a start pending is dropped).
    pub fn request_hold(&mut self) {
        if self.motion.is_running() {
            self.start_distance_rad = -1.0;
        }
        self.motion = self.motion.hold_here();
    }

    /// The last start refused since the previous call, if any.
    pub fn take_start_refusal(&mut self) -> Option<StartRefusal> {
        self.start_refused.take()
    }

    /// The largest joint distance of `q` from the nearest pose a start accepts, and its joint.
    fn distance_to_start(&self, q: &[f64; DOF]) -> (f64, usize) {
        let from = |p: &[f64; DOF]| {
            (0..DOF).map(|i| ((q[i] - p[i]).abs(), i)).fold((0.0, 0), |a, b| if b.0 > a.0 { b } else { a })
        };
        let mut d = from(&self.lifecycle_cfg.start_pose);
        if let Some(h) = self.motion.hold().and_then(Hold::rest_pose) {
            let e = from(h);
            if e.0 < d.0 {
                d = e;
            }
        }
        d
    }

    /// A held tick on a good state: the stop's target, decelerating from the measured joints and
    /// speeds of the first held tick, bounded like every target.
    fn held(&mut self, s: &RobotState, dt: f64) -> TickOutput {
        // The start resumes like the end of a reported stop: from where the motion stopped
        // while the robot is still there, its speed ramped.
        self.sync = self.sync.pause();
        self.pace = self.pace.rest();
        let vmax = self.limits.max_joint_speed;
        // From the robot's own joints and speeds, so the targets continue its motion without a
        // step, and the servo's lag behind the last target does not carry the robot on.
        let span = self.lifecycle_cfg.stop_s;
        // A held tick runs only while holding; were it ever not, the measured joints at rest
        // are the safe target, not a panic.
        let (mut q, qd) = match self.motion.hold_mut() {
            Some(hold) => hold.tick(s.q, s.qd.map(|v| v.clamp(-vmax, vmax)), span, dt),
            None => (s.q, [0.0; DOF]),
        };
        for (v, j) in q.iter_mut().zip(&UR5E.joints) {
            *v = v.clamp(j.range.0, j.range.1);
        }
        let mut faults = 0;
        if self.bound_by_measured(&mut q, &s.q) {
            faults |= fault::LIMIT;
        }
        self.last = Some((q, qd));
        TickOutput {
            send: true,
            q,
            qd,
            faults,
            desired_pos: [f64::NAN; 3],
            measured_pos: s.tool_pos,
            phase: self.policy.phase(),
            stage_ns: [0; 4],
        }
    }

    /// The policy, for status.
    pub fn policy(&self) -> &dyn Policy {
        self.policy.as_ref()
    }

    /// The policy, for the operator's changes (gains, lag, calibration).
    pub fn policy_mut(&mut self) -> &mut dyn Policy {
        self.policy.as_mut()
    }

    /// Replaces the policy; the next good state re-initialises it from the robot.
    pub fn set_policy(&mut self, policy: Box<dyn Policy>) {
        self.policy = policy;
        self.sync = PolicySync::Fresh;
    }

    /// The next good state starts the policy afresh from the robot, z = h(x): after a fault, a
    /// new policy or a changed state source there is no motion to resume.
    fn restart_from_robot(&mut self) {
        self.sync = self.sync.lose();
    }

    /// States stopped coming, or came too late: the motion pauses as for a reported stop (a
    /// pause already under way stays one). When they return it goes on from the cycle's point
    /// where the robot is ([`Policy::resume`], which restarts from the robot where that is off
    /// the cycle), its speed ramped from rest. Lost instead, the motion restarted at full
    /// speed from z = h(x), and the encoder reads a robot that the gap left mid-cycle up to a
    /// quarter turn off: after a bridge stalled during a safeguard stop the tool ran at 1.37×
    /// the demonstration's peak speed, 25 mm off the path (a lockstep gap at one point of the
    /// cycle gives the same, `closed_loop::tests::a_gap_in_the_states_…`).
    fn pause_for_states(&mut self) {
        self.sync = self.sync.pause();
        self.pace = self.pace.rest();
    }

    fn in_range(q: &[f64; DOF]) -> bool {
        q.iter().zip(&UR5E.joints).all(|(v, j)| *v >= j.range.0 && *v <= j.range.1)
    }

    /// Clamps `q` to within `max_target_lead_rad` of the measured joints; true if it acted.
    fn bound_by_measured(&self, q: &mut [f64; DOF], measured: &[f64; DOF]) -> bool {
        let lead = self.limits.max_target_lead_rad;
        let mut acted = false;
        for (v, m) in q.iter_mut().zip(measured) {
            let c = v.clamp(m - lead, m + lead);
            acted |= c != *v;
            *v = c;
        }
        acted
    }

    /// Clamps a desired point `pos` into the workspace box, stopping `vel` on each axis that
    /// was clamped; true if it acted.
    fn clamp_to_workspace(&self, pos: &mut [f64; 3], vel: &mut [f64; 3]) -> bool {
        let mut acted = false;
        for a in 0..3 {
            let clamped = pos[a].clamp(self.limits.workspace_min[a], self.limits.workspace_max[a]);
            if clamped != pos[a] {
                acted = true;
                pos[a] = clamped;
                vel[a] = 0.0;
            }
        }
        acted
    }

    /// Pulls the desired tool position `pos` to within the tool-lead bound of the measured
    /// `tool` (`lag`: the lead a lagging servo may have, [`RecentPath::lag_allowance`]),
    /// scaling the desired velocity `vel` by the same factor; true if it acted.
    fn bound_tool_lead(&self, pos: &mut [f64; 3], vel: &mut [f64; 3], tool: &[f64; 3], lag: f64) -> bool {
        let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let bound = self.limits.max_tool_lead_m + lag;
        let lead = [pos[0] - tool[0], pos[1] - tool[1], pos[2] - tool[2]];
        let dist = norm(lead);
        if dist <= bound {
            return false;
        }
        let k = bound / dist;
        for a in 0..3 {
            pos[a] = tool[a] + lead[a] * k;
            vel[a] *= k;
        }
        true
    }

    /// The tool orientation that points `rod` from the desired head to the desired tail (the
    /// roll held as in the reference orientation), within the tilt cone, and the angular
    /// velocity that turns the axis as the points move; true if the cone acted.
    fn rod_orientation(
        &self,
        rod: &Rod,
        head: &[f64; 3],
        head_vel: &[f64; 3],
        tail: &[f64; 3],
        tail_vel: &[f64; 3],
    ) -> (UnitQuaternion<f64>, Vector3<f64>, bool) {
        let reference = self.orientation * rod.axis_in_tool;
        let d = Vector3::from(*tail) - Vector3::from(*head);
        let n = d.norm();
        let Some(mut axis) = Unit::try_new(d, 1e-6).filter(|_| n.is_finite()) else {
            // Head and tail together: no axis to follow; keep the reference's.
            return (self.orientation, Vector3::zeros(), true);
        };
        // Only the axis turns: ω = d × ḋ / |d|², the part of the turn that moves the tail.
        let mut omega = d.cross(&(Vector3::from(*tail_vel) - Vector3::from(*head_vel))) / (n * n);
        let max = self.limits.max_rod_tilt_deg.to_radians();
        let tilt = reference.angle(&axis);
        let limited = tilt > max;
        if limited {
            let about = Unit::try_new(reference.cross(&axis), 1e-9)
                .or_else(|| Unit::try_new(reference.cross(&Vector3::x()), 1e-9))
                .unwrap_or_else(Vector3::y_axis);
            axis = Unit::new_normalize(UnitQuaternion::from_axis_angle(&about, max) * reference);
            omega = Vector3::zeros();
        }
        (rod_orientation(&self.orientation, rod, &axis), omega, limited)
    }

    fn hold(&self, state: Option<&RobotState>, mut faults: u32) -> TickOutput {
        // Hold the last safe target, bounded by where the robot is now; with none yet, the
        // measured position. Without a current, usable measurement send nothing: a target
        // kept from a robot that is gone would be taken by whatever answers next (a restarted
        // simulator, a second arm), and no target is bounded by a robot nobody measures. The
        // robot side then holds on its own (`ur5e-sim`'s and the RTDE bridge's target timeout).
        let current = faults & fault::STALE_STATE == 0;
        let measured = state.filter(|s| current && s.is_valid() && Self::in_range(&s.q)).map(|s| s.q);
        let (send, q) = match (self.last, measured) {
            (Some(t), Some(m)) => {
                let mut q = t.0;
                if self.bound_by_measured(&mut q, &m) {
                    faults |= fault::LIMIT;
                }
                (true, q)
            }
            (None, Some(m)) => (true, m),
            (_, None) => (false, [0.0; DOF]),
        };
        TickOutput {
            send,
            q,
            qd: [0.0; DOF],
            faults,
            desired_pos: [f64::NAN; 3],
            measured_pos: state.map(|s| s.tool_pos).unwrap_or([f64::NAN; 3]),
            phase: self.policy.phase(),
            stage_ns: [0; 4],
        }
    }

    /// One tick on `state`, received `age_s` ago, advancing the policy by `dt`.
    pub fn tick(&mut self, state: Option<&RobotState>, age_s: f64, dt: f64, p: &TickParams) -> TickOutput {
        let out = self.step(state, age_s, dt, p);
        // A lag measured through a fault or a control cut would be wrong: such a window ends
        // without a result (the last good lag is kept).
        let cut = state.is_some_and(|s| s.flags & ipc_types::state_flags::CONTROL_CUT != 0);
        if cut
            || !self.motion.is_running()
            || out.faults & (fault::STALE_STATE | fault::BAD_STATE | fault::ROBOT_STOPPED | fault::STATE_SOURCE) != 0
        {
            if let Some(f) = self.policy.feedback_mut() {
                f.interrupt_calibration();
            }
        }
        out
    }

    /// The last tick's measured and desired observations (robot units; NaN where the tick did
    /// not get that far), for introspection.
    pub fn observations(&self) -> (&[f64], &[f64]) {
        (&self.x, &self.x_des)
    }

    fn step(&mut self, state: Option<&RobotState>, age_s: f64, dt: f64, p: &TickParams) -> TickOutput {
        self.clock_s += dt;
        self.x.fill(f64::NAN);
        self.x_des.fill(f64::NAN);
        let s = match self.admit(state, age_s, dt) {
            Ok(s) => s,
            Err(held) => return held,
        };
        if !self.motion.is_running() {
            self.start_if_asked(&s);
            if !self.motion.is_running() {
                return self.held(&s, dt);
            }
        }
        let (params, at_rest) = self.resume_ramp(p, dt);
        let mut stage_ns = match self.run_policy(&s, dt, &params, p, at_rest) {
            Ok(stage_ns) => stage_ns,
            Err(held) => return held,
        };
        let t_ik = ipc_types::clock::now_ns();
        let (pos, vel, orientation, omega, faults) = self.desired_tool(&s);
        let out = self.joint_target(&s, dt, (pos, vel, orientation, omega), faults, &mut stage_ns, t_ik);
        TickOutput { stage_ns, ..out }
    }

    /// The checks a state must pass before the policy sees it: current, well-formed, from one
    /// robot, not stopped. A state that fails one gets the hold it calls for.
    fn admit(&mut self, state: Option<&RobotState>, age_s: f64, dt: f64) -> Result<RobotState, TickOutput> {
        self.state_flags = state.map(|s| s.flags).unwrap_or(0);
        let Some(s) = state else {
            self.pause_for_states();
            return Err(self.hold(None, fault::STALE_STATE));
        };
        if age_s > self.limits.stale_after_s {
            self.pause_for_states();
            return Err(self.hold(Some(s), fault::STALE_STATE));
        }
        if !s.is_valid() || !Self::in_range(&s.q) {
            self.restart_from_robot();
            return Err(self.hold(Some(s), fault::BAD_STATE));
        }
        if !self.motion.is_running() {
            // Shown while holding whatever the robot reports (a stopped robot too).
            (self.start_distance_rad, self.start_joint) = self.distance_to_start(&s.q);
        }
        // A sequence that runs backwards is a second robot publishing states or a robot that
        // restarted: either way the states are not one robot's. Hold where it is, as for a
        // stop, until they have run forward for SOURCE_HOLD_S, then restart from the robot.
        // (The same number again is a state re-sent, as lockstep does.)
        if self.last_seq.is_some_and(|last| s.seq < last) {
            self.source_hold_s = SOURCE_HOLD_S;
        }
        self.last_seq = Some(s.seq);
        if self.source_hold_s > 0.0 {
            self.source_hold_s -= dt;
            self.restart_from_robot();
            self.last = None;
            self.pace = self.pace.rest();
            return Err(self.hold(Some(s), fault::STATE_SOURCE));
        }
        if s.flags & ipc_types::state_flags::STOPPED != 0 {
            // A stop the robot reports lasts until someone resumes it: hold where it is (not a
            // target from before), and resume from where the motion stopped when it ends. A
            // latent kept running with the feedback would resume ahead of the robot.
            self.sync = self.sync.pause();
            self.last = None;
            self.pace = self.pace.rest();
            return Err(self.hold(Some(s), fault::ROBOT_STOPPED));
        }
        Ok(*s)
    }

    /// While holding: a start asked for is taken if the robot is near enough to the start
    /// pose, else refused with the joint that is not.
    fn start_if_asked(&mut self, s: &RobotState) {
        if !matches!(self.motion, Motion::StartAsked(_)) {
            return;
        }
        let (distance_rad, joint) = self.distance_to_start(&s.q);
        let max_rad = self.lifecycle_cfg.max_start_distance_rad;
        let near = distance_rad <= max_rad;
        if !near {
            self.start_refused = Some(StartRefusal { distance_rad, joint, max_rad });
        }
        self.motion = self.motion.decide_start(near);
    }

    /// The operator's settings, with the speed ramped after a stop: from dt/ramp to the
    /// operator's (never 0, which the velocity observables divide by).
    /// Also whether the ramp began on this tick: a restart at rest.
    fn resume_ramp(&mut self, p: &TickParams, dt: f64) -> (TickParams, bool) {
        let (pace, ramp, began) = self.pace.tick(self.limits.resume_ramp_s, dt);
        self.pace = pace;
        let mut params = *p;
        if let Some(ramp) = ramp {
            params.speed *= ramp;
            // Open loop while the robot gets going: the encoder misreads a slow tool, and the
            // feedback on that reading turned one of twenty restarts back 2.4 rad, 36 mm off
            // the path (`closed_loop::tests::a_protective_stop_…`).
            params.feedback = false;
        }
        (params, began)
    }

    /// Measures the observation, re-initialises the policy from the robot where needed, and runs
    /// it into `x_des`; the stages' times so far (encode, flow + feedback, decode), or the hold.
    /// `p`: this tick's settings (the speed ramped after a stop); `operator`: the operator's;
    /// `at_rest`: the robot restarts from rest on this tick (the resume ramp begins).
    fn run_policy(
        &mut self,
        s: &RobotState,
        dt: f64,
        p: &TickParams,
        operator: &TickParams,
        at_rest: bool,
    ) -> Result<[u64; 4], TickOutput> {
        let mut tool = ToolState::at(s.tool_pos, s.tool_vel);
        if self.obs.rod.is_some() {
            // Only a rod reads the tool's orientation and its turn (the Jacobian's angular rows).
            tool.rot = isochron_model::observe::rotation(&s.tool_quat);
            let w = ur5e::jacobian(&JointVec::from(s.q)).fixed_rows::<3>(3) * JointVec::from(s.qd);
            tool.omega = w.into();
        }
        self.obs.measure(&tool, &mut self.x);
        if self.x.iter().any(|v| !v.is_finite()) {
            // A zero orientation quaternion, for one.
            self.restart_from_robot();
            return Err(self.hold(Some(s), fault::BAD_STATE));
        }
        let restarted = self.sync.needs_start();
        if restarted {
            // First good state, or the first after a fault: z = h(x), no jump. After a reported
            // stop or a hold, the motion goes on from where it stopped if the robot is still there;
            // a first start at rest goes on from the cycle's point where the robot rests.
            let started = if self.sync == PolicySync::Paused {
                self.policy.resume(&self.x, operator).map(|_| ())
            } else if at_rest {
                self.policy.start_at_rest(&self.x, operator).map(|_| ())
            } else {
                self.policy.reset(&self.x)
            };
            if started.is_err() {
                self.restart_from_robot();
                return Err(self.hold(Some(s), fault::BAD_STATE));
            }
            // Move on from where the robot is, not from a target held while it was away.
            self.last = None;
            self.blend.end();
        }
        let t_policy = ipc_types::clock::now_ns();
        if self.policy.tick(&self.x, dt, p, &mut self.x_des).is_err() || self.x_des.iter().any(|v| !v.is_finite()) {
            // A policy that failed restarts from the robot, not from its latent.
            self.restart_from_robot();
            return Err(self.hold(Some(s), fault::LIMIT));
        }
        if restarted && at_rest {
            // From the measured joints, which the IK starts from (a state's own quaternion may be
            // of another calibration, or missing).
            let orientation = ur5e::tool_pose(&JointVec::from(s.q)).rotation;
            let span = self.limits.resume_ramp_s.min(START_BLEND_S);
            self.blend.begin(&self.obs, &self.x, &self.x_des, orientation, span);
        }
        self.blend.apply(&self.obs, &mut self.x_des, dt);
        self.sync = self.sync.ran();
        let t_ik = ipc_types::clock::now_ns();
        let (encode, decode) = self.policy.graph_ns();
        Ok([encode, (t_ik - t_policy).saturating_sub(encode + decode), decode, 0])
    }

    /// The desired tool from the policy's output, bounded by the workspace and by the lead
    /// over the measured tool: position, velocity, orientation and turn, and the faults raised.
    fn desired_tool(&mut self, s: &RobotState) -> ([f64; 3], [f64; 3], UnitQuaternion<f64>, Vector3<f64>, u32) {
        let (now, window) = (self.clock_s, self.limits.max_tool_lead_s);
        let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let mut faults = 0;
        let mut pos = [0.0; 3];
        let mut vel = [0.0; 3];
        for a in 0..3 {
            pos[a] = match self.obs.position_index[a] {
                Some(i) => self.x_des[i],
                None => s.tool_pos[a],
            };
            vel[a] = self.obs.velocity_index[a].map(|i| self.x_des[i]).unwrap_or(0.0);
        }
        if self.clamp_to_workspace(&mut pos, &mut vel) {
            faults |= fault::LIMIT;
        }
        // Bound the lead over the measured tool (where the policy follows positions): a robot
        // released from a stall is asked to catch up no faster than it follows at speed.
        if self.obs.position_index.iter().any(Option::is_some) {
            let lag = self.tool_path.lag_allowance(now, pos, norm(vel), window);
            if self.bound_tool_lead(&mut pos, &mut vel, &s.tool_pos, lag) {
                faults |= fault::LIMIT;
            }
        }
        // A rod: the tail as the head, then the orientation from the two.
        let (orientation, omega) = match self.obs.rod {
            Some(rod) => {
                let (mut tail, mut tail_vel) = ([0.0; 3], [0.0; 3]);
                let mut measured_tail = [0.0; 3];
                for a in 0..3 {
                    // Rod models observe all three tail coordinates (checked by `Observation`).
                    let i = self.obs.tail_index[a].unwrap_or(0);
                    tail[a] = self.x_des[i];
                    measured_tail[a] = self.x[i];
                    tail_vel[a] = self.obs.tail_velocity_index[a].map(|i| self.x_des[i]).unwrap_or(0.0);
                }
                // Both bounds act (`|`, not `||`): the lead is bounded from the clamped tail.
                let clamped = self.clamp_to_workspace(&mut tail, &mut tail_vel);
                let lag = self.tail_path.lag_allowance(now, tail, norm(tail_vel), window);
                if clamped | self.bound_tool_lead(&mut tail, &mut tail_vel, &measured_tail, lag) {
                    faults |= fault::LIMIT;
                }
                let (r, w, limited) = self.rod_orientation(&rod, &pos, &vel, &tail, &tail_vel);
                if limited {
                    faults |= fault::LIMIT;
                }
                (r, w)
            }
            // Turning from the restart's orientation to the reference (ω left to the step bound).
            None => (self.blend.orientation(&self.orientation), Vector3::zeros()),
        };
        (pos, vel, orientation, omega, faults)
    }

    /// The joint target for the desired tool: IK nearest the last target, q̇* from the
    /// Jacobian, the joint-speed and step bounds, the bound by the measured joints.
    fn joint_target(
        &mut self,
        s: &RobotState,
        dt: f64,
        (pos, vel, orientation, omega): ([f64; 3], [f64; 3], UnitQuaternion<f64>, Vector3<f64>),
        mut faults: u32,
        stage_ns: &mut [u64; 4],
        t_ik: u64,
    ) -> TickOutput {
        let q_ref = JointVec::from(self.last.map(|t| t.0).unwrap_or(s.q));
        let pose = Isometry3::from_parts(Translation3::new(pos[0], pos[1], pos[2]), orientation);
        let Some(q_star) = ur5e::ik_nearest(&pose, &q_ref) else {
            return self.hold(Some(s), faults | fault::LIMIT);
        };
        // q̇* from the desired tool velocity and turn: J q̇ = [v; ω] (ω = 0: orientation held).
        let jac = ur5e::jacobian(&q_star);
        let twist = Vector6::new(vel[0], vel[1], vel[2], omega.x, omega.y, omega.z);
        let mut qd_star =
            jac.lu().solve(&twist).filter(|v| v.iter().all(|x| x.is_finite())).unwrap_or(JointVec::zeros());
        // Bound the joint speed, and the step from the previous target.
        let vmax = self.limits.max_joint_speed;
        let peak = qd_star.amax();
        if peak > vmax {
            qd_star *= vmax / peak;
            faults |= fault::LIMIT;
        }
        // From the last target, or on the first tick from the measured position.
        let prev = JointVec::from(self.last.map(|t| t.0).unwrap_or(s.q));
        let mut q_out = q_star;
        let step = q_star - prev;
        let peak = step.amax();
        if peak > vmax * dt {
            q_out = prev + step * (vmax * dt / peak);
            faults |= fault::LIMIT;
        }
        let mut q_arr: [f64; DOF] = q_out.into();
        // Bound by where the robot is: after a cut, or while it lags, the servo never gets a
        // target further away than the configured lead.
        if self.bound_by_measured(&mut q_arr, &s.q) {
            faults |= fault::LIMIT;
        }
        stage_ns[3] = ipc_types::clock::now_ns() - t_ik;
        if !Self::in_range(&q_arr) {
            return self.hold(Some(s), faults | fault::LIMIT);
        }
        self.last = Some((q_arr, qd_star.into()));
        TickOutput {
            send: true,
            q: q_arr,
            qd: qd_star.into(),
            faults,
            desired_pos: pos,
            measured_pos: s.tool_pos,
            phase: self.policy.phase(),
            stage_ns: *stage_ns,
        }
    }
}

/// The tool orientation that points `rod` along `axis` (world) with the roll of `reference`:
/// the smallest turn of `reference` that does it. Within a tilt of 90° from the reference's
/// axis (the controller's cone), the two axes are never opposite and it is unique.
pub fn rod_orientation(reference: &UnitQuaternion<f64>, rod: &Rod, axis: &Unit<Vector3<f64>>) -> UnitQuaternion<f64> {
    let from = reference * rod.axis_in_tool;
    let swing = UnitQuaternion::rotation_between(&from, axis).unwrap_or_else(UnitQuaternion::identity);
    swing * reference
}

/// The joints (the IK branch nearest home) that hold `rod` by its head at `head`, pointing at
/// `tail`, with the home pose's roll: where a run of a rod model starts on its demonstration.
/// None when the pose is out of reach.
pub fn joints_holding_rod(rod: &Rod, head: [f64; 3], tail: [f64; 3]) -> Option<[f64; DOF]> {
    let axis = Unit::try_new(Vector3::from(tail) - Vector3::from(head), 1e-9)?;
    let r = rod_orientation(&home_orientation(), rod, &axis);
    let pose = Isometry3::from_parts(Translation3::new(head[0], head[1], head[2]), r);
    ur5e::ik_nearest(&pose, &JointVec::from(ur5e::HOME)).map(Into::into)
}

/// The tool orientation of the home pose: the figure-eight is followed with it.
pub fn home_orientation() -> UnitQuaternion<f64> {
    ur5e::tool_pose(&JointVec::from(ur5e::HOME)).rotation
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::state_flags;
    use isochron_model::eval::EvalError;

    /// A policy that asks for a fixed tool position (the test is about the controller's rules).
    struct Fixed {
        pos: [f64; 3],
        fail: bool,
        /// How often the controller re-initialised the policy from the robot.
        resets: std::sync::Arc<std::sync::atomic::AtomicUsize>,
        /// How many of those resumed a stopped motion ([`Policy::resume`]).
        resumes: std::sync::Arc<std::sync::atomic::AtomicUsize>,
        /// The settings of every tick.
        ticks: std::sync::Arc<std::sync::Mutex<Vec<TickParams>>>,
    }

    impl Fixed {
        /// Asks for `pos`, never fails, counts into fresh counters.
        fn at(pos: [f64; 3]) -> Self {
            Self {
                pos,
                fail: false,
                resets: Default::default(),
                resumes: Default::default(),
                ticks: Default::default(),
            }
        }
    }

    impl Policy for Fixed {
        fn reset(&mut self, _x: &[f64]) -> Result<(), EvalError> {
            self.resets.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            Ok(())
        }
        fn resume(&mut self, x: &[f64], _p: &TickParams) -> Result<bool, EvalError> {
            self.resumes.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            self.reset(x).map(|()| true)
        }
        fn tick(&mut self, _x: &[f64], _dt: f64, p: &TickParams, out: &mut [f64]) -> Result<(), EvalError> {
            self.ticks.lock().unwrap().push(*p);
            if self.fail {
                return Err(EvalError::Runtime { what: "test", reason: "broken".into() });
            }
            out[..3].copy_from_slice(&self.pos);
            out[3..].fill(0.0);
            Ok(())
        }
        fn phase(&self) -> f64 {
            0.0
        }
        fn kind(&self) -> ipc_types::PolicyKind {
            // Telemetry only; like the DMP it has no feedback.
            ipc_types::PolicyKind::Dmp
        }
    }

    fn home_state() -> RobotState {
        let q = JointVec::from(ur5e::HOME);
        let p = ur5e::tool_pose(&q).translation.vector;
        RobotState { q: ur5e::HOME, tool_pos: [p.x, p.y, p.z], ..Default::default() }
    }

    fn controller(pos: [f64; 3], fail: bool) -> Controller {
        let names: Vec<String> = ["x", "y", "z", "vx", "vy", "vz"].iter().map(|s| s.to_string()).collect();
        let obs = Observation::new(&names, &[0.0; 6], None).unwrap();
        Controller::new(Box::new(Fixed { fail, ..Fixed::at(pos) }), obs, Limits::default(), home_orientation())
    }

    #[test]
    fn states_whose_sequence_runs_backwards_hold_the_robot_until_they_run_forward_for_a_second() {
        use std::sync::atomic::Ordering;
        let resets = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let names: Vec<String> = ["x", "y", "z", "vx", "vy", "vz"].iter().map(|s| s.to_string()).collect();
        let obs = Observation::new(&names, &[0.0; 6], None).unwrap();
        let s = home_state();
        let target = [s.tool_pos[0] + 0.005, s.tool_pos[1], s.tool_pos[2]];
        let policy = Fixed { resets: resets.clone(), ..Fixed::at(target) };
        let mut c = Controller::new(Box::new(policy), obs, Limits::default(), home_orientation());
        let p = TickParams::default();
        let at = |seq: u64, dq: f64| {
            let mut st = s;
            st.seq = seq;
            st.q[0] += dq;
            st
        };
        for seq in [10, 11, 11] {
            assert_eq!(c.tick(Some(&at(seq, 0.0)), 0.0, 0.02, &p).faults, 0, "forward, or the same state again");
        }
        // Two robots interleaved (or a restart): held at the measured joints, not the last target.
        let back = at(3, 0.01);
        let held = c.tick(Some(&back), 0.0, 0.02, &p);
        assert_eq!(held.faults, fault::STATE_SOURCE, "{held:?}");
        assert!(held.send && held.q == back.q, "{held:?}");
        // A second of states running forward (50 ticks) ends the hold; one restart from the robot.
        for k in 0..49 {
            assert_eq!(c.tick(Some(&at(4 + k, 0.01)), 0.0, 0.02, &p).faults, fault::STATE_SOURCE, "tick {k}");
        }
        assert_eq!(resets.load(Ordering::Relaxed), 1, "no restart while held");
        assert_eq!(c.tick(Some(&at(60, 0.01)), 0.0, 0.02, &p).faults, 0);
        assert_eq!(resets.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn the_controller_holds_until_started_near_the_start_pose_and_a_hold_stops_the_robot_smoothly() {
        use std::sync::atomic::Ordering;
        let s = home_state();
        let resets = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let names: Vec<String> = ["x", "y", "z", "vx", "vy", "vz"].iter().map(|s| s.to_string()).collect();
        let obs = Observation::new(&names, &[0.0; 6], None).unwrap();
        let target = [s.tool_pos[0] + 0.005, s.tool_pos[1], s.tool_pos[2]];
        let policy = Fixed { resets: resets.clone(), ..Fixed::at(target) };
        let cfg = LifecycleConfig::default();
        let mut c = Controller::new(Box::new(policy), obs, Limits::default(), home_orientation()).with_lifecycle(cfg);
        let p = TickParams::default();
        assert_eq!((c.lifecycle(), c.start_distance_rad()), (Lifecycle::Holding, -1.0));
        // Holding: the measured joints, at rest, whatever the policy would ask; no fault.
        let mut off = s;
        off.q[1] += 0.3;
        for _ in 0..3 {
            let held = c.tick(Some(&off), 0.0, 0.02, &p);
            assert!(held.send && held.q == off.q && held.qd == [0.0; DOF] && held.faults == 0, "{held:?}");
        }
        assert_eq!(resets.load(Ordering::Relaxed), 0, "the policy does not run while holding");
        assert!((c.start_distance_rad() - 0.3).abs() < 1e-9);
        // Too far from the start pose: the start is refused on the state, and it holds on.
        c.request_start().unwrap();
        c.tick(Some(&off), 0.0, 0.02, &p);
        let r = c.take_start_refusal().expect("refused");
        assert_eq!((r.joint, c.lifecycle()), (1, Lifecycle::Holding));
        assert!(r.to_string().contains("0.300 rad from the start pose on shoulder_lift"), "{r}");
        // Near it: running, the policy restarted from the robot, its speed ramped.
        // (Wrist 3 turned: the tool rolled about its axis, where it was.)
        let mut near = s;
        near.q[5] += 0.05;
        c.request_start().unwrap();
        let moving = c.tick(Some(&near), 0.0, 0.02, &p);
        assert!(moving.send && moving.desired_pos[0].is_finite(), "{moving:?}");
        assert_eq!((c.lifecycle(), resets.load(Ordering::Relaxed)), (Lifecycle::Running, 1));
        assert_eq!(c.request_start(), Err("the motion is already running"));
        assert_eq!(c.start_distance_rad(), -1.0);
        // The desired motion begins at the robot and is the policy's after START_BLEND_S (0.4 s
        // = 20 ticks), with no fault on the way.
        let at = |o: &TickOutput, p: [f64; 3]| (0..3).all(|a| (o.desired_pos[a] - p[a]).abs() < 1e-12);
        assert!(at(&moving, near.tool_pos) && moving.faults == 0, "{moving:?}");
        let on: Vec<TickOutput> = (0..25).map(|_| c.tick(Some(&near), 0.0, 0.02, &p)).collect();
        assert!(on.iter().all(|o| o.faults == 0), "{on:?}");
        assert!(!at(&on[5], near.tool_pos) && !at(&on[5], target) && at(&on[24], target), "{on:?}");
        // A hold of a moving robot: the targets continue its motion from the measured joints and
        // decelerate uniformly to rest over stop_s (0.1 s = 5 ticks), then stay there.
        let mut m = near;
        m.q[1] += 0.25;
        m.qd = [0.5, -0.2, 0.0, 0.0, 0.0, 0.1];
        c.request_hold();
        let stop: Vec<TickOutput> = (0..8).map(|_| c.tick(Some(&m), 0.0, 0.02, &p)).collect();
        assert_eq!(stop[0].q, m.q, "no step at the hold");
        for (k, o) in stop.iter().enumerate() {
            let t = (k as f64 * 0.02_f64).min(0.1);
            assert!((o.q[0] - (m.q[0] + 0.5 * (t - t * t / 0.2))).abs() < 1e-12, "tick {k}: {o:?}");
            assert!((o.qd[0] - 0.5 * (1.0 - t / 0.1)).abs() < 1e-12 && o.faults == 0, "tick {k}: {o:?}");
        }
        let rest = stop[7].q;
        assert!((rest[0] - (m.q[0] + 0.025)).abs() < 1e-12 && stop[7].qd == [0.0; DOF]);
        // Where the hold brought it to rest is a pose a start accepts, far as it is from home.
        let mut there = m;
        there.q = rest;
        there.q[1] += 0.1;
        there.qd = [0.0; DOF];
        c.tick(Some(&there), 0.0, 0.02, &p);
        assert!((c.start_distance_rad() - 0.1).abs() < 1e-9, "{}", c.start_distance_rad());
        assert_eq!(resets.load(Ordering::Relaxed), 1);
        c.request_start().unwrap();
        c.tick(Some(&there), 0.0, 0.02, &p);
        assert_eq!((c.lifecycle(), resets.load(Ordering::Relaxed)), (Lifecycle::Running, 2));
    }

    #[test]
    fn initial_running_starts_on_the_first_state_near_the_start_pose_and_holds_one_far_from_it() {
        let cfg = LifecycleConfig { initial: Lifecycle::Running, ..Default::default() };
        let mut far = home_state();
        far.q[0] += 0.5;
        let mut c = controller([0.3, 0.3, 0.5], false).with_lifecycle(cfg.clone());
        let held = c.tick(Some(&far), 0.0, 0.02, &TickParams::default());
        assert_eq!((c.lifecycle(), held.q), (Lifecycle::Holding, far.q));
        assert!(c.take_start_refusal().is_some_and(|r| r.joint == 0 && (r.distance_rad - 0.5).abs() < 1e-9));
        let mut c = controller([0.3, 0.3, 0.5], false).with_lifecycle(cfg);
        c.tick(Some(&home_state()), 0.0, 0.02, &TickParams::default());
        assert_eq!((c.lifecycle(), c.take_start_refusal()), (Lifecycle::Running, None));
    }

    #[test]
    fn a_reported_stop_holds_the_robot_where_it_is_and_restarts_the_policy_from_it() {
        use std::sync::atomic::Ordering;
        let s = home_state();
        let resets = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let names: Vec<String> = ["x", "y", "z", "vx", "vy", "vz"].iter().map(|s| s.to_string()).collect();
        let obs = Observation::new(&names, &[0.0; 6], None).unwrap();
        let target = [s.tool_pos[0] + 0.005, s.tool_pos[1], s.tool_pos[2]];
        let resumes = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let ticks = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let policy =
            Fixed { resets: resets.clone(), resumes: resumes.clone(), ticks: ticks.clone(), ..Fixed::at(target) };
        let mut c = Controller::new(Box::new(policy), obs, Limits::default(), home_orientation());
        let p = TickParams::default();
        let moving = c.tick(Some(&s), 0.0, 0.02, &p);
        assert_eq!((moving.faults, resets.load(Ordering::Relaxed)), (0, 1));
        // Stopped a little away from the last target: the measured joints are held, not the
        // old target; each reported stop bit does it, CONTROL_CUT alone (the silent stall of
        // the paper's anomaly, ridden out by the feedback) does not.
        let mut stopped = s;
        stopped.q[0] += 0.01;
        for bit in [state_flags::PROTECTIVE_STOP, state_flags::EMERGENCY_STOP, state_flags::NOT_RUNNING] {
            stopped.flags = bit | state_flags::CONTROL_CUT;
            let held = c.tick(Some(&stopped), 0.0, 0.02, &p);
            assert!(held.send && held.q == stopped.q && held.qd == [0.0; DOF], "{held:?}");
            assert_eq!(held.faults, fault::ROBOT_STOPPED, "{held:?}");
        }
        assert_eq!(resets.load(Ordering::Relaxed), 1, "no restart while stopped");
        // Released: one restart, resuming the stopped motion, from the robot: the first target is
        // the measured joints, and the motion goes on from there.
        let resumed = c.tick(Some(&s), 0.0, 0.02, &p);
        assert_eq!((resumed.faults, resets.load(Ordering::Relaxed)), (0, 2), "{resumed:?}");
        assert!(resumed.q.iter().zip(&s.q).all(|(a, b)| (a - b).abs() < 1e-9), "{resumed:?}");
        assert_eq!(resumes.load(Ordering::Relaxed), 1, "the first start is a reset, the restart a resume");
        // The motion restarts slowly: the speed ramps over resume_ramp_s (1 s = 50 ticks), then
        // stays at the operator's; open loop while it ramps. The policy's target is back after
        // START_BLEND_S.
        let on: Vec<TickOutput> = (0..60).map(|_| c.tick(Some(&s), 0.0, 0.02, &p)).collect();
        assert!(on.iter().all(|o| o.faults == 0), "{on:?}");
        assert!(on[59].q.iter().zip(&moving.q).all(|(a, b)| (a - b).abs() < 1e-9), "{:?}", on[59]);
        let v: Vec<f64> = ticks.lock().unwrap().iter().map(|t| t.speed).collect();
        let feedback: Vec<bool> = ticks.lock().unwrap().iter().map(|t| t.feedback).collect();
        let after: Vec<f64> = v[1..].to_vec();
        assert_eq!(v[0], 1.0, "before the stop");
        assert!((after[0] - 0.02).abs() < 1e-12 && (after[24] - 0.5).abs() < 1e-12, "{after:?}");
        assert!(after.windows(2).all(|w| w[1] >= w[0]) && after[49..].iter().all(|&x| x == 1.0), "{after:?}");
        assert!(feedback[0] && feedback[1..51].iter().all(|f| !f) && feedback[51..].iter().all(|&f| f), "{feedback:?}");
        let mut cut = s;
        cut.flags = state_flags::CONTROL_CUT;
        let silent = c.tick(Some(&cut), 0.0, 0.02, &p);
        assert_eq!((silent.faults, resets.load(Ordering::Relaxed)), (0, 2), "{silent:?}");
        assert_eq!(ticks.lock().unwrap().last().unwrap().speed, 1.0, "a silent cut does not ramp");
    }

    #[test]
    fn a_gap_in_the_states_pauses_the_motion_and_it_resumes_ramped_even_through_a_stop() {
        use std::sync::atomic::Ordering;
        let s = home_state();
        let names: Vec<String> = ["x", "y", "z", "vx", "vy", "vz"].iter().map(|s| s.to_string()).collect();
        let obs = Observation::new(&names, &[0.0; 6], None).unwrap();
        let target = [s.tool_pos[0] + 0.005, s.tool_pos[1], s.tool_pos[2]];
        let resumes = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let ticks = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let policy = Fixed { resumes: resumes.clone(), ticks: ticks.clone(), ..Fixed::at(target) };
        let mut c = Controller::new(Box::new(policy), obs, Limits::default(), home_orientation());
        let p = TickParams::default();
        let speeds = |ticks: &std::sync::Mutex<Vec<TickParams>>| {
            ticks.lock().unwrap().iter().map(|t| t.speed).collect::<Vec<f64>>()
        };
        c.tick(Some(&s), 0.0, 0.02, &p);
        // States late, then none: nothing sent; when they return the motion resumes, ramped.
        let late = c.tick(Some(&s), 0.5, 0.02, &p);
        let none = c.tick(None, 0.0, 0.02, &p);
        assert!(!late.send && !none.send && late.faults == fault::STALE_STATE, "{late:?}");
        let back = c.tick(Some(&s), 0.0, 0.02, &p);
        assert_eq!((back.faults, resumes.load(Ordering::Relaxed)), (0, 1), "{back:?}");
        assert!((speeds(&ticks)[1] - 0.02).abs() < 1e-12, "{:?}", speeds(&ticks));
        for _ in 0..60 {
            c.tick(Some(&s), 0.0, 0.02, &p);
        }
        // A gap during a reported stop keeps the stop resumable.
        let mut stopped = s;
        stopped.flags = state_flags::PROTECTIVE_STOP | state_flags::CONTROL_CUT;
        c.tick(Some(&stopped), 0.0, 0.02, &p);
        assert_eq!(c.tick(Some(&stopped), 0.3, 0.02, &p).faults, fault::STALE_STATE);
        c.tick(Some(&stopped), 0.0, 0.02, &p);
        let n = ticks.lock().unwrap().len();
        assert_eq!(c.tick(Some(&s), 0.0, 0.02, &p).faults, 0);
        assert_eq!(resumes.load(Ordering::Relaxed), 2, "the end of the stop resumes the motion");
        assert!((speeds(&ticks)[n] - 0.02).abs() < 1e-12, "{:?}", &speeds(&ticks)[n..]);
        // A malformed state still loses the motion: the next start is a reset, not a resume.
        let mut bad = s;
        bad.q[1] = f64::NAN;
        assert_eq!(c.tick(Some(&bad), 0.0, 0.02, &p).faults, fault::BAD_STATE);
        c.tick(Some(&s), 0.0, 0.02, &p);
        assert_eq!(resumes.load(Ordering::Relaxed), 2);
    }

    /// A policy that asks for a fixed observation.
    struct FixedObservation(Vec<f64>);

    impl Policy for FixedObservation {
        fn reset(&mut self, _x: &[f64]) -> Result<(), EvalError> {
            Ok(())
        }
        fn tick(&mut self, _x: &[f64], _dt: f64, _p: &TickParams, out: &mut [f64]) -> Result<(), EvalError> {
            out.copy_from_slice(&self.0);
            Ok(())
        }
        fn phase(&self) -> f64 {
            0.0
        }
        fn kind(&self) -> ipc_types::PolicyKind {
            ipc_types::PolicyKind::Dmp
        }
    }

    /// A controller of a 0.35 m rod along the tool's z, asking for the head `head` and the axis
    /// `axis` (world), both points at rest; and the robot at home, its orientation reported.
    fn rod_controller(head: [f64; 3], axis: Vector3<f64>) -> (Controller, RobotState) {
        let names: Vec<String> = isochron_model::observe::ROD_OBSERVABLES.iter().map(|s| s.to_string()).collect();
        let rod = Rod::new(0.35, isochron_model::observe::DEFAULT_ROD_AXIS).unwrap();
        let obs = Observation::new(&names, &[0.0; 12], Some(rod)).unwrap();
        let tail = Vector3::from(head) + axis.normalize() * 0.35;
        let mut x = vec![0.0; 12];
        x[..3].copy_from_slice(&head);
        x[3..6].copy_from_slice(tail.as_slice());
        let mut s = home_state();
        let r = ur5e::tool_pose(&JointVec::from(s.q)).rotation;
        s.tool_quat = [r.w, r.i, r.j, r.k];
        (Controller::new(Box::new(FixedObservation(x)), obs, Limits::default(), home_orientation()), s)
    }

    #[test]
    fn a_rod_model_points_the_tool_along_head_to_tail_with_the_roll_held() {
        let s = home_state();
        let down = home_orientation() * Vector3::z();
        // 20° from straight down, about world x, the head 5 mm aside: reached exactly.
        let tilted = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 20f64.to_radians()) * down;
        let head = [s.tool_pos[0] + 0.005, s.tool_pos[1], s.tool_pos[2]];
        let (mut c, state) = rod_controller(head, tilted);
        // The measured tail hangs 0.35 m below the tool at home.
        let out = c.tick(Some(&state), 0.0, 0.02, &TickParams::default());
        let (measured, _) = c.observations();
        assert!((measured[5] - (state.tool_pos[2] - 0.35)).abs() < 1e-9, "{measured:?}");
        // The tilt is reached over a few ticks (the joint-step bound): run until it settles.
        let mut out = out;
        let mut st = state;
        for _ in 0..40 {
            let pose = ur5e::tool_pose(&JointVec::from(out.q));
            st.q = out.q;
            st.tool_pos = pose.translation.vector.into();
            st.tool_quat = [pose.rotation.w, pose.rotation.i, pose.rotation.j, pose.rotation.k];
            out = c.tick(Some(&st), 0.0, 0.02, &TickParams::default());
        }
        assert_eq!(out.faults, 0, "{out:?}");
        let pose = ur5e::tool_pose(&JointVec::from(out.q));
        assert!((pose.translation.vector - Vector3::from(head)).norm() < 1e-9, "head {:?}", pose.translation);
        let axis = pose.rotation * Vector3::z();
        assert!(axis.angle(&tilted) < 1e-9, "axis off by {} rad", axis.angle(&tilted));
        // The roll held: the turn from the reference is a pure swing (its axis ⟂ the rod's).
        let swing = pose.rotation * home_orientation().inverse();
        let about = swing.axis().unwrap();
        assert!(about.dot(&down).abs() < 1e-9, "a roll of {} about the rod", about.dot(&down));
        // 60° from down: brought back to the 45° cone, LIMIT raised.
        let far = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 60f64.to_radians()) * down;
        let (mut c, state) = rod_controller(state.tool_pos, far);
        c.limits.max_target_lead_rad = 1.0;
        c.limits.max_joint_speed = 100.0;
        c.limits.max_tool_lead_m = 1.0;
        let out = c.tick(Some(&state), 0.0, 0.02, &TickParams::default());
        assert!(out.send && out.faults & fault::LIMIT != 0, "{out:?}");
        let axis = ur5e::tool_pose(&JointVec::from(out.q)).rotation * Vector3::z();
        assert!((axis.angle(&down) - 45f64.to_radians()).abs() < 1e-9, "tilt {}", axis.angle(&down).to_degrees());
        assert!(axis.cross(&far).norm() < axis.cross(&down).norm(), "towards the desired axis");
    }

    #[test]
    fn follows_a_reachable_position_within_the_speed_bound() {
        let s = home_state();
        let mut target = s.tool_pos;
        target[0] += 0.005;
        let mut c = controller(target, false);
        let out = c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        assert!(out.send && out.faults == 0, "{out:?}");
        let reached = ur5e::tool_pose(&JointVec::from(out.q)).translation.vector;
        assert!((reached.x - target[0]).abs() < 1e-9);
        // A far jump is rate-limited: no joint moves more than max_joint_speed · dt per tick
        // (the tool-lead bound opened so that the step bound acts alone).
        let mut c = controller([s.tool_pos[0] + 0.4, s.tool_pos[1], s.tool_pos[2]], false);
        c.limits.max_tool_lead_m = 1.0;
        c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        let first = c.last.unwrap().0;
        assert!((JointVec::from(first) - JointVec::from(s.q)).amax() <= 2.0 * 0.02 + 1e-12, "first tick limited");
        let out = c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        let step = (JointVec::from(out.q) - JointVec::from(first)).amax();
        assert!(step > 0.0 && step <= 2.0 * 0.02 + 1e-12 && out.faults & fault::LIMIT != 0, "step {step}");
    }

    #[test]
    fn nan_stale_and_missing_states_send_no_target() {
        let s = home_state();
        let mut target = s.tool_pos;
        target[1] += 0.02;
        let mut c = controller(target, false);
        let good = c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        assert!(good.send);
        // Nothing bounds a target by a robot that is not measured: each of these sends none.
        let mut bad = s;
        bad.qd[2] = f64::NAN;
        let held = c.tick(Some(&bad), 0.0, 0.02, &TickParams::default());
        assert_eq!((held.send, held.faults, held.qd), (false, fault::BAD_STATE, [0.0; DOF]));
        let stale = c.tick(Some(&s), 1.0, 0.02, &TickParams::default());
        assert_eq!((stale.send, stale.faults), (false, fault::STALE_STATE));
        let none = c.tick(None, 0.0, 0.02, &TickParams::default());
        assert_eq!((none.send, none.faults), (false, fault::STALE_STATE));
        // Recovery: a good state clears the state faults (the move may be rate-limited).
        let back = c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        assert!(back.send);
        assert_eq!(back.faults & (fault::STALE_STATE | fault::BAD_STATE), 0);
    }

    #[test]
    fn a_robot_that_answers_after_a_gap_gets_a_target_from_where_it_is() {
        // A simulator restarted (or another arm) 0.4 rad away on the base joint: through the
        // gap nothing is sent, and the first target after it starts from the new robot, not
        // from the last target of the old one.
        let s = home_state();
        let mut c = controller(s.tool_pos, false);
        c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        let gap = c.tick(Some(&s), 0.5, 0.02, &TickParams::default());
        assert!(!gap.send, "{gap:?}");
        let mut elsewhere = s;
        elsewhere.q[0] += 0.4;
        elsewhere.tool_pos = ur5e::tool_pose(&JointVec::from(elsewhere.q)).translation.vector.into();
        let first = c.tick(Some(&elsewhere), 0.0, 0.02, &TickParams::default());
        assert!(first.send, "{first:?}");
        let step = (JointVec::from(first.q) - JointVec::from(elsewhere.q)).amax();
        assert!(step <= 2.0 * 0.02 + 1e-9, "the first target is {step} rad from the new robot");
    }

    #[test]
    fn targets_stay_within_the_lead_of_the_measured_joints() {
        let s = home_state();
        let mut c = controller(s.tool_pos, false);
        let first = c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        assert_eq!(first.faults, 0, "{first:?}");
        // The robot was carried 0.6 rad away on the base joint (a cut, a push): neither the
        // next target nor a held one asks it to come back further than the lead in one go.
        let mut away = s;
        away.q[0] += 0.6;
        let lead = c.limits.max_target_lead_rad;
        let out = c.tick(Some(&away), 0.0, 0.02, &TickParams::default());
        assert!(out.send && out.faults & fault::LIMIT != 0, "{out:?}");
        assert!((out.q[0] - away.q[0]).abs() <= lead + 1e-12, "lead {}", out.q[0] - away.q[0]);
        let mut c = controller(s.tool_pos, false);
        c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        // Held through a state that is usable but refused (an IK failure), the same bound.
        let held = c.hold(Some(&away), fault::LIMIT);
        assert!(held.send && held.faults == fault::LIMIT, "{held:?}");
        assert!((held.q[0] - away.q[0]).abs() <= lead + 1e-12, "held {}", held.q[0] - away.q[0]);
    }

    #[test]
    fn the_desired_tool_stays_within_the_tool_lead_of_the_measured_tool() {
        let s = home_state();
        // 5 cm ahead at rest: pulled to 1 cm (the bound at zero desired speed), on the line to it.
        let mut c = controller([s.tool_pos[0] + 0.03, s.tool_pos[1] + 0.04, s.tool_pos[2]], false);
        let out = c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        assert!(out.send && out.faults & fault::LIMIT != 0, "{out:?}");
        let lead: Vec<f64> = (0..3).map(|a| out.desired_pos[a] - s.tool_pos[a]).collect();
        let dist = lead.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((dist - c.limits.max_tool_lead_m).abs() < 1e-12, "lead {dist}");
        assert!((lead[0] / lead[1] - 0.75).abs() < 1e-9, "not on the line to the desired point: {lead:?}");
        let reached = ur5e::tool_pose(&JointVec::from(out.q)).translation.vector;
        assert!((reached.x - out.desired_pos[0]).abs() < 1e-9, "the target is the bounded position");
        // Within the bound: untouched.
        let mut c = controller([s.tool_pos[0] + 0.005, s.tool_pos[1], s.tool_pos[2]], false);
        let out = c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        assert_eq!((out.faults, out.desired_pos[0]), (0, s.tool_pos[0] + 0.005));
    }

    /// A policy that asks for whatever observation the test last put in its cell.
    struct SharedObservation(std::sync::Arc<std::sync::Mutex<Vec<f64>>>);

    impl Policy for SharedObservation {
        fn reset(&mut self, _x: &[f64]) -> Result<(), EvalError> {
            Ok(())
        }
        fn tick(&mut self, _x: &[f64], _dt: f64, _p: &TickParams, out: &mut [f64]) -> Result<(), EvalError> {
            out.copy_from_slice(&self.0.lock().unwrap());
            Ok(())
        }
        fn phase(&self) -> f64 {
            0.0
        }
        fn kind(&self) -> ipc_types::PolicyKind {
            ipc_types::PolicyKind::Dmp
        }
    }

    /// A servo that lags trails a decelerating motion by the path it covered, not by the speed
    /// of the moment: the bound allows the lead of where the desired point was within the
    /// window, and falls back to the floor once that is older than the window.
    #[test]
    fn the_tool_lead_bound_allows_the_path_the_desired_point_covered_over_its_window() {
        let s = home_state();
        let names: Vec<String> = ["x", "y", "z", "vx", "vy", "vz"].iter().map(|s| s.to_string()).collect();
        let obs = Observation::new(&names, &[0.0; 6], None).unwrap();
        let cell = std::sync::Arc::new(std::sync::Mutex::new(vec![0.0; 6]));
        let mut c =
            Controller::new(Box::new(SharedObservation(cell.clone())), obs, Limits::default(), home_orientation());
        let ask = |dx: f64, vx: f64| {
            cell.lock().unwrap().copy_from_slice(&[s.tool_pos[0] + dx, s.tool_pos[1], s.tool_pos[2], vx, 0.0, 0.0])
        };
        let (dt, window) = (0.02, c.limits.max_tool_lead_s);
        let tick = |c: &mut Controller| c.tick(Some(&s), 0.0, dt, &TickParams::default());
        // The desired point moves 1.5 mm a tick from the robot (75 mm/s), then stops 15 mm ahead:
        // a robot that stood still trails it by 15 mm, within 10 mm + the 15 mm it covered.
        for k in 1..=10 {
            ask(0.0015 * k as f64, 0.075);
            let out = tick(&mut c);
            assert_eq!(out.faults & fault::LIMIT, 0, "tick {k}: {out:?}");
        }
        ask(0.015, 0.0);
        // At rest there (the speed of the moment 0): allowed while the path is in the window
        // (the old rule, 10 mm + 0.3 s × the speed of the moment, pulled it to 10 mm at once).
        for k in 1..=5 {
            let out = tick(&mut c);
            assert_eq!(out.faults & fault::LIMIT, 0, "tick {k} at rest: {out:?}");
            assert!((out.desired_pos[0] - s.tool_pos[0] - 0.015).abs() < 1e-12, "{out:?}");
        }
        // As the path leaves the window the bound shrinks, never under the floor; once all of it
        // has left, the lead is the floor's 10 mm, on the line to the desired point.
        let mut last = 0.015;
        let ticks_in_window = (window / dt).round() as usize;
        for _ in 0..ticks_in_window + 10 {
            let out = tick(&mut c);
            let lead = out.desired_pos[0] - s.tool_pos[0];
            assert!(lead <= last + 1e-12 && lead >= c.limits.max_tool_lead_m - 1e-12, "{out:?}");
            last = lead;
        }
        assert!((last - c.limits.max_tool_lead_m).abs() < 1e-12, "lead {last}");
        assert!(tick(&mut c).faults & fault::LIMIT != 0);
    }

    #[test]
    fn the_lag_allowance_is_the_lesser_of_the_path_and_the_peak_speed_over_its_window() {
        let mut p = RecentPath::new();
        // At 1 m/s, 0.1 s apart: 0.1 m covered, 0.3 s × 1 m/s allowed.
        assert_eq!(p.lag_allowance(0.0, [0.0; 3], 1.0, 0.3), 0.0);
        assert!((p.lag_allowance(0.1, [0.1, 0.0, 0.0], 1.0, 0.3) - 0.1).abs() < 1e-12);
        // Decelerated to rest 0.2 m on: the path (0.2 m) allows it, the peak speed (0.3 m) too.
        assert!((p.lag_allowance(0.2, [0.2, 0.0, 0.0], 0.0, 0.3) - 0.2).abs() < 1e-12);
        // The first samples leave the window at 0.3 and 0.4 s.
        assert!((p.lag_allowance(0.3, [0.2, 0.0, 0.0], 0.0, 0.3) - 0.1).abs() < 1e-12);
        assert_eq!(p.lag_allowance(0.5, [0.2, 0.0, 0.0], 0.0, 0.3), 0.0);
        // A jump of 0.5 m said to move at 0.1 m/s: the path covers it, the speed allows 0.03 m.
        assert!((p.lag_allowance(0.52, [0.7, 0.0, 0.0], 0.1, 0.3) - 0.03).abs() < 1e-12);
    }

    #[test]
    fn without_any_good_state_nothing_is_sent() {
        let mut c = controller([0.0; 3], false);
        let mut bad = home_state();
        bad.version += 1;
        assert!(!c.tick(Some(&bad), 0.0, 0.02, &TickParams::default()).send);
        assert!(!c.tick(None, 0.0, 0.02, &TickParams::default()).send);
    }

    #[test]
    fn unreachable_or_failing_policies_hold() {
        let s = home_state();
        // Below the workspace floor: clamped (LIMIT), still a valid target. (The tool-lead
        // bound opened here and below, so that these rules act alone.)
        let mut c = controller([s.tool_pos[0], s.tool_pos[1], 0.0], false);
        c.limits.max_tool_lead_m = 1.0;
        let out = c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        assert!(out.send && out.faults & fault::LIMIT != 0, "{out:?}");
        assert_eq!(out.desired_pos[2], Limits::default().workspace_min[2]);
        // Out of reach: IK fails, the measured position is held.
        let mut c = controller([0.7, 0.9, 0.2], false);
        c.limits.max_tool_lead_m = 1.0;
        let out = c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        assert!(out.send && out.q == s.q && out.faults & fault::LIMIT != 0, "{out:?}");
        let mut c = controller([0.0; 3], true);
        let out = c.tick(Some(&s), 0.0, 0.02, &TickParams::default());
        assert!(out.send && out.q == s.q && out.faults & fault::LIMIT != 0);
    }
}
