//! # ipc-types: what crosses process boundaries
//!
//! The `#[repr(C)]`, zero-copy message types that the simulator (`ur5e-sim`), the controller
//! (`isochrond`) and the CLI (`isochronctl`) exchange over iceoryx2 shared memory, and the
//! service names they meet on. Each type is defined once, here: two copies of the "same"
//! struct in two binaries would be incompatible types to iceoryx2. Each definition is one
//! `message!` (`message.rs`): from its list of fields come the struct, its [`Layout`] row, its
//! iceoryx2 type name ([`Message::TYPE_NAME`], which the registry [`service::SPECS`] names) and
//! its JSON form and schema ([`json`]); [`service::for_each_topic`] pairs each service with its
//! type, for code that handles every service alike (the recorder, the reader, [`ports`]).
//!
//! Every message carries a `version` field; receivers refuse messages whose version differs
//! from [`VERSION`] rather than misread them. The `const` layout checks at the end of this file
//! fail to compile when a message changes size without a new [`VERSION`].
//!
//! Enums cross shared memory as plain `u32` discriminants (an enum read from shared memory
//! with an unknown value would be undefined behaviour) and come back through `TryFrom<u32>`.
//!
//! With the `shm` feature (on by default), [`ports`] opens every service over iceoryx2: no other
//! crate names iceoryx2. Beside the messages, the pieces of process plumbing every isochron
//! process shares: [`clock`] (CLOCK_MONOTONIC), [`realtime`] (scheduling a hot thread and
//! claiming its CPU) and [`cli`] (the numbers and durations of every command line). Without
//! `shm`, this crate is only the message types, for crates that share the types but never talk
//! over shared memory.

#![warn(missing_docs)]

#[cfg(feature = "shm")]
use iceoryx2::prelude::ZeroCopySend;

#[macro_use]
mod message;
pub mod cli;
pub mod clock;
pub mod json;
#[cfg(feature = "shm")]
pub mod ports;
pub mod realtime;

pub use message::{Message, Wire, WireEnum};

/// Message layout version. Bump on any change to a type below (the layout checks at the end
/// of this file name the sizes they expect).
pub const VERSION: u32 = 7;

/// A `u32` on the wire that names no variant of the enum it should be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown {kind} {value}")]
pub struct UnknownDiscriminant {
    /// The enum's name.
    pub kind: &'static str,
    /// The value received.
    pub value: u32,
}

/// A `#[repr(u32)]` enum that crosses shared memory as its discriminant: `TryFrom<u32>`,
/// `From<Self> for u32` and `ALL`, written once instead of restated per enum.
macro_rules! wire_enum {
    ($(#[$meta:meta])* pub enum $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:literal,)+ }) => {
        wire_enum! { @define $(#[$meta])* pub enum $name { $($(#[$vmeta])* $variant = $value,)+ } }

        impl WireEnum for $name {
            const ENUM_NAME: &'static str = stringify!($name);
            const ALL_VARIANTS: &'static [Self] = Self::ALL;
            fn label(self) -> &'static str {
                match self {
                    $($name::$variant => stringify!($variant),)+
                }
            }
        }
    };
    (@define $(#[$meta:meta])* pub enum $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:literal,)+ }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name { $($(#[$vmeta])* $variant = $value,)+ }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant,)+];
            /// Every variant's Rust name and discriminant ([`wire_enums`]).
            pub const VARIANTS: &'static [(&'static str, u32)] = &[$((stringify!($variant), $value),)+];
        }

        impl TryFrom<u32> for $name {
            type Error = UnknownDiscriminant;
            fn try_from(value: u32) -> Result<Self, Self::Error> {
                match value {
                    $($value => Ok($name::$variant),)+
                    _ => Err(UnknownDiscriminant { kind: stringify!($name), value }),
                }
            }
        }

        impl From<$name> for u32 {
            fn from(v: $name) -> u32 {
                v as u32
            }
        }
    };
    // Variants with the name configs and the CLI use: also `name()` and `Display`.
    ($(#[$meta:meta])* pub enum $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:literal => $text:literal,)+ }) => {
        wire_enum! { @define $(#[$meta])* pub enum $name { $($(#[$vmeta])* $variant = $value,)+ } }

        impl WireEnum for $name {
            const ENUM_NAME: &'static str = stringify!($name);
            const ALL_VARIANTS: &'static [Self] = Self::ALL;
            fn label(self) -> &'static str {
                self.name()
            }
        }

        impl $name {
            /// The name configs and the CLI use.
            pub fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $text,)+
                }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

wire_enum! {
    /// How a process paces itself: the controller's loop and the simulator share it.
    #[derive(serde::Serialize, serde::Deserialize, clap::ValueEnum)]
    #[serde(rename_all = "snake_case")]
    #[value(rename_all = "snake_case")]
    pub enum Mode {
        /// Paced by the wall clock (CLOCK_MONOTONIC).
        Realtime = 1 => "realtime",
        /// One controller tick per robot state, one simulator period per target: deterministic,
        /// and as fast as the peers.
        Lockstep = 2 => "lockstep",
    }
}

wire_enum! {
    /// Where the controller stands in its lifecycle (as ros2_control and copper-rs name theirs):
    /// configured and holding the robot where it is, or running the motion. It comes up as
    /// `[lifecycle] initial` says; `isochronctl start` and `hold` move it between the two.
    #[derive(serde::Serialize, serde::Deserialize, clap::ValueEnum)]
    #[serde(rename_all = "snake_case")]
    #[value(rename_all = "snake_case")]
    pub enum Lifecycle {
        /// Holding the robot at rest where it is (the measured joints, or where a hold brought it
        /// to rest); the motion waits for a start.
        Holding = 1 => "holding",
        /// Running the motion.
        Running = 2 => "running",
    }
}

wire_enum! {
    /// What computes the desired motion in the controller.
    #[derive(serde::Serialize, serde::Deserialize, clap::ValueEnum)]
    #[serde(rename_all = "snake_case")]
    #[value(rename_all = "snake_case")]
    pub enum PolicyKind {
        /// The learned phase-amplitude model with interactive feedback.
        PhaseAmplitude = 1 => "phase_amplitude",
        /// The rhythmic DMP baseline (no feedback).
        Dmp = 2 => "dmp",
    }
}

impl PolicyKind {
    /// Whether the policy has interactive feedback (a gain, a lag to calibrate).
    pub fn has_feedback(self) -> bool {
        self == PolicyKind::PhaseAmplitude
    }
}

/// Joint count of the UR5e.
pub const DOF: usize = 6;

/// Service names, relative to a namespace (see [`service::namespace`]).
pub mod service {
    use super::Message;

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
    /// Controller → anyone: one [`super::TickRecord`] per tick (introspection, recording).
    pub const TICKS: &str = "controller/ticks";
    /// Controller → anyone: every [`super::ControlCommand`] with its answer ([`super::CommandRecord`]).
    pub const CONTROL_LOG: &str = "control/log";
    /// Controller → anyone: what the controller runs ([`super::RunManifest`]), kept for late
    /// subscribers.
    pub const MANIFEST: &str = "controller/manifest";
    /// Recorder → lockstep robot: how far each recorder has written ([`super::RecordProgress`]),
    /// so that a robot running faster than real time waits for one that falls behind.
    pub const RECORD_PROGRESS: &str = "recorder/progress";

    /// Environment variable naming the namespace, so that several robot/controller pairs (or
    /// parallel tests) can share one machine. Default `isochron`.
    pub const NAMESPACE_ENV: &str = "ISOCHRON_NAMESPACE";

    /// The namespace of this process: `$ISOCHRON_NAMESPACE`, default `isochron`.
    pub fn namespace() -> String {
        std::env::var(NAMESPACE_ENV).unwrap_or_else(|_| "isochron".into())
    }

    /// Samples a recording subscriber can hold before the oldest is overwritten: 2 s of states
    /// at 500 Hz, 1 s of ticks at 1 kHz. A recorder that falls further behind loses samples,
    /// and tells (by their sequence numbers).
    pub const RECORD_BUFFER: usize = 1024;

    /// How many states a lockstep robot may publish past the first one a recorder has not
    /// written: half of [`RECORD_BUFFER`], so a recorder that it waits for never overflows
    /// (states, targets and ticks come one each per step).
    pub const RECORD_LEAD: u64 = RECORD_BUFFER as u64 / 2;

    /// A recorder silent this long (stopped, or gone without finishing) is waited for no more,
    /// until it is heard again; recorders send their progress at least every tenth of this.
    pub const RECORD_SILENCE: core::time::Duration = core::time::Duration::from_secs(2);

    /// A single-holder slot of a service: what makes a robot and its controller one of each
    /// per namespace.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
    #[serde(rename_all = "snake_case")]
    pub enum Role {
        /// `robot/state`'s publisher: the robot (simulator or bridge).
        StatePublisher,
        /// `robot/target`'s publisher: the controller.
        TargetPublisher,
        /// `controller/ticks`' publisher: the controller.
        TickPublisher,
        /// `control`'s server: the controller.
        CommandServer,
    }

    impl Role {
        /// The slot, as the error names it.
        pub fn slot(self) -> &'static str {
            match self {
                Role::StatePublisher => "state publisher",
                Role::TargetPublisher => "target publisher",
                Role::TickPublisher => "tick publisher",
                Role::CommandServer => "command server",
            }
        }

        /// Who holds it.
        pub fn holder(self) -> &'static str {
            match self {
                Role::StatePublisher => "another robot, simulator or bridge, publishes this robot's states",
                Role::TargetPublisher | Role::TickPublisher | Role::CommandServer => {
                    "another controller for this robot is running"
                }
            }
        }
    }

    /// One service of a namespace, as every process opens it (iceoryx2 refuses options that
    /// differ from the creator's): what flows, its QoS, and who alone may publish. The typed
    /// ports (`ports`), `isochronctl services` and the Python client's table are this one.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
    pub struct Spec {
        /// The name under the namespace.
        pub name: &'static str,
        /// The message's iceoryx2 type name (for `control`, the request's).
        pub type_name: &'static str,
        /// For `control` (request-response): the reply's type name.
        pub response_type: Option<&'static str>,
        /// Samples kept for a late subscriber.
        pub history: usize,
        /// Unread samples a subscriber may hold (the newest win).
        pub subscriber_buffer: usize,
        /// Publishers (for `control`: servers) at most.
        pub max_publishers: usize,
        /// Subscribers (for `control`: clients) at most.
        pub max_subscribers: usize,
        /// The event service paired with it, notified after each sample.
        pub event: Option<&'static str>,
        /// The one process that may publish (serve), where only one may.
        pub sole: Option<Role>,
    }

    const fn topic(
        name: &'static str,
        type_name: &'static str,
        history: usize,
        buffer: usize,
        sole: Option<Role>,
    ) -> Spec {
        Spec {
            name,
            type_name,
            response_type: None,
            history,
            subscriber_buffer: buffer,
            max_publishers: if sole.is_some() { 1 } else { 4 },
            max_subscribers: 8,
            event: None,
            sole,
        }
    }

    /// Every service of a namespace.
    pub const SPECS: [Spec; 9] = [
        Spec {
            event: Some(ROBOT_STATE_EVENT),
            ..topic(ROBOT_STATE, super::RobotState::TYPE_NAME, 1, RECORD_BUFFER, Some(Role::StatePublisher))
        },
        Spec {
            event: Some(PD_TARGET_EVENT),
            ..topic(PD_TARGET, super::PdTarget::TYPE_NAME, 1, RECORD_BUFFER, Some(Role::TargetPublisher))
        },
        // Every command matters: subscribers buffer several.
        topic(SIM_COMMAND, super::SimCommand::TYPE_NAME, 0, 16, None),
        topic(TELEMETRY, super::Telemetry::TYPE_NAME, 1, 4, None),
        topic(TICKS, super::TickRecord::TYPE_NAME, 0, RECORD_BUFFER, Some(Role::TickPublisher)),
        topic(CONTROL_LOG, super::CommandRecord::TYPE_NAME, 0, 64, None),
        // The last one is kept for late subscribers.
        topic(MANIFEST, super::RunManifest::TYPE_NAME, 1, 2, None),
        // Several recorders may record one namespace; the robot drains them every step.
        topic(RECORD_PROGRESS, super::RecordProgress::TYPE_NAME, 0, 16, None),
        Spec {
            response_type: Some(super::CommandReply::TYPE_NAME),
            max_publishers: 1,
            ..topic(CONTROL, super::ControlCommand::TYPE_NAME, 0, 0, Some(Role::CommandServer))
        },
    ];

    /// What to do with each publish-subscribe service and its message type ([`for_each_topic`]).
    pub trait TopicVisitor {
        /// Called once per service, with the type of the message it carries.
        fn visit<M: Message>(&mut self, spec: &'static Spec);
    }

    /// Visits every publish-subscribe service of [`SPECS`] with its message type: the one place
    /// that pairs a service with the Rust type it carries (the recorder and the reader loop over
    /// it; a test checks it against [`SPECS`]).
    pub fn for_each_topic(v: &mut impl TopicVisitor) {
        v.visit::<super::RobotState>(spec(ROBOT_STATE));
        v.visit::<super::PdTarget>(spec(PD_TARGET));
        v.visit::<super::SimCommand>(spec(SIM_COMMAND));
        v.visit::<super::Telemetry>(spec(TELEMETRY));
        v.visit::<super::TickRecord>(spec(TICKS));
        v.visit::<super::CommandRecord>(spec(CONTROL_LOG));
        v.visit::<super::RunManifest>(spec(MANIFEST));
        v.visit::<super::RecordProgress>(spec(RECORD_PROGRESS));
    }

    /// The spec of the service `name`, for a name that is not known at compile time.
    pub fn find(name: &str) -> Option<&'static Spec> {
        SPECS.iter().find(|s| s.name == name)
    }

    /// The spec of the service `name` (one of the constants above).
    pub const fn spec(name: &str) -> &'static Spec {
        let mut i = 0;
        while i < SPECS.len() {
            if const_str_eq(SPECS[i].name, name) {
                return &SPECS[i];
            }
            i += 1;
        }
        panic!("no such service")
    }

    const fn const_str_eq(a: &str, b: &str) -> bool {
        let (a, b) = (a.as_bytes(), b.as_bytes());
        if a.len() != b.len() {
            return false;
        }
        let mut i = 0;
        while i < a.len() {
            if a[i] != b[i] {
                return false;
            }
            i += 1;
        }
        true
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
    /// A real robot (through the RTDE bridge) is in a protective or safeguard stop; set with
    /// `CONTROL_CUT`, since it does not follow targets.
    pub const PROTECTIVE_STOP: u32 = 1 << 4;
    /// A real robot is emergency-stopped (or faulted); set with `CONTROL_CUT`.
    pub const EMERGENCY_STOP: u32 = 1 << 5;
    /// The robot is not running the servo program (powered off, brakes on, program stopped);
    /// set with `CONTROL_CUT`.
    pub const NOT_RUNNING: u32 = 1 << 6;
    /// The robot's speed scaling is below 1 (the teach pendant's slider or a safety limit):
    /// it follows targets slower than asked.
    pub const SPEED_SCALED: u32 = 1 << 7;
    /// The arm is in freedrive (teach mode): guided by hand, it follows no target; set with
    /// `CONTROL_CUT`.
    pub const FREEDRIVE: u32 = 1 << 8;
    /// The bits by which a robot reports that it is stopped and will not follow targets until
    /// an operator (or the program) resumes it. `CONTROL_CUT` alone is not among them: the
    /// simulator's anomaly is the paper's silent stall, which the feedback must ride out.
    pub const STOPPED: u32 = PROTECTIVE_STOP | EMERGENCY_STOP | NOT_RUNNING | FREEDRIVE;

    /// Each bit's name, for logs, exports and status lines.
    pub const NAMES: [(u32, &str); 9] = [
        (HOLDING, "holding"),
        (CONTROL_CUT, "control cut"),
        (AT_LIMIT, "at limit"),
        (FORCE, "force"),
        (PROTECTIVE_STOP, "protective stop"),
        (EMERGENCY_STOP, "emergency stop"),
        (NOT_RUNNING, "not running"),
        (SPEED_SCALED, "speed scaled"),
        (FREEDRIVE, "freedrive"),
    ];

    /// The names of the bits set in `bits`.
    pub fn names(bits: u32) -> Vec<&'static str> {
        NAMES.iter().filter(|(bit, _)| bits & bit != 0).map(|(_, n)| *n).collect()
    }
}

/// A robot state as a CSV row, the one form of `ur5e-sim --record` and of `isochronctl export`'s
/// `states.csv`.
pub mod state_csv {
    use super::{DOF, RobotState, state_flags};

    /// The columns in order, each with its unit and meaning; `q`, `qd` stand for six columns
    /// (`q0` … `q5`).
    pub const COLUMNS: [(&str, &str, &str); 9] = [
        ("seq", "", "the state's sequence number"),
        ("t", "s", "the robot's (simulated) time"),
        ("flags", "bits", "ipc_types::state_flags"),
        ("flag_names", "", "the bits set, by name, |-separated"),
        ("target_seq", "", "the last target the robot applied"),
        ("x y z", "m", "the tool position (base frame)"),
        ("vx vy vz", "m/s", "the tool velocity"),
        ("q0…q5", "rad", "the joint positions"),
        ("qd0…qd5", "rad/s", "the joint velocities"),
    ];

    /// The header row.
    pub fn header() -> Vec<String> {
        let mut h: Vec<String> = ["seq", "t", "flags", "flag_names", "target_seq", "x", "y", "z", "vx", "vy", "vz"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        h.extend((0..DOF).map(|i| format!("q{i}")));
        h.extend((0..DOF).map(|i| format!("qd{i}")));
        h
    }

    /// One state's row, each number through `num`.
    pub fn row(s: &RobotState, num: impl Fn(f64) -> String) -> Vec<String> {
        let mut row = vec![
            s.seq.to_string(),
            num(s.sim_time),
            s.flags.to_string(),
            state_flags::names(s.flags).join("|"),
            s.target_seq.to_string(),
        ];
        row.extend(s.tool_pos.iter().chain(&s.tool_vel).chain(&s.q).chain(&s.qd).map(|v| num(*v)));
        row
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        /// Every header column has a row in the unit table, and a row has a value per column.
        #[test]
        fn the_unit_table_covers_the_header_and_a_row_fills_it() {
            let named: Vec<String> = COLUMNS
                .iter()
                .flat_map(|(c, _, _)| match c.split_once('…') {
                    Some((first, _)) => {
                        let stem = first.trim_end_matches('0');
                        (0..DOF).map(|i| format!("{stem}{i}")).collect::<Vec<_>>()
                    }
                    None => c.split(' ').map(str::to_string).collect(),
                })
                .collect();
            assert_eq!(named, header());
            let s = RobotState {
                flags: state_flags::HOLDING,
                seq: 7,
                sim_time: 1.5,
                tool_pos: [0.1, 0.2, 0.3],
                target_seq: 3,
                ..RobotState::default()
            };
            let row = row(&s, |v| v.to_string());
            assert_eq!(row.len(), header().len());
            assert_eq!(&row[..6], ["7", "1.5", "1", "holding", "3", "0.1"]);
        }
    }
}

message! {
    #[message("isochron::RobotState", seq = seq, stamp = stamp_ns)]
    /// The robot's measured state, published by the simulator.
    pub struct RobotState {
        /// [`VERSION`] of the sender.
        pub version: u32,
        /// [`state_flags`] bits.
        pub flags: u32 => bits(state_flags::NAMES),
        /// Counts the states of this run, from 0.
        pub seq: u64,
        /// When it was published, CLOCK_MONOTONIC ns ([`clock::now_ns`]; 0: unknown).
        pub stamp_ns: u64,
        /// Simulated time, s.
        pub sim_time: f64,
        /// Joint positions, rad.
        pub q: [f64; DOF],
        /// Joint velocities, rad/s.
        pub qd: [f64; DOF],
        /// Applied joint torques, N m.
        pub tau: [f64; DOF],
        /// Tool site position in the world, m.
        pub tool_pos: [f64; 3],
        /// Tool site orientation (w, x, y, z).
        pub tool_quat: [f64; 4],
        /// Tool site linear velocity, m/s.
        pub tool_vel: [f64; 3],
        /// Sequence number of the last target the servo accepted (0: none yet).
        pub target_seq: u64,
    }
}

impl Default for RobotState {
    fn default() -> Self {
        Self {
            version: VERSION,
            flags: 0,
            seq: 0,
            stamp_ns: 0,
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

message! {
    #[message("isochron::PdTarget", seq = seq, stamp = stamp_ns)]
    /// A joint-space PD target for the servo, published by the controller.
    pub struct PdTarget {
        /// [`VERSION`] of the sender.
        pub version: u32,
        /// Reserved (0).
        pub flags: u32,
        /// Counts the targets of this controller, from 1.
        pub seq: u64,
        /// When it was published, CLOCK_MONOTONIC ns ([`clock::now_ns`]; 0: unknown).
        pub stamp_ns: u64,
        /// The robot state this target answers (its `seq`), for latency accounting.
        pub state_seq: u64,
        /// ns from the controller first seeing that state to sending this target (0: unknown), so
        /// the simulator can tell the transport's share of its round trip from the controller's.
        pub handling_ns: u64,
        /// Target joint positions, rad.
        pub q: [f64; DOF],
        /// Target joint velocities, rad/s.
        pub qd: [f64; DOF],
    }
}

impl Default for PdTarget {
    fn default() -> Self {
        Self {
            version: VERSION,
            flags: 0,
            seq: 0,
            stamp_ns: 0,
            state_seq: 0,
            handling_ns: 0,
            q: [0.0; DOF],
            qd: [0.0; DOF],
        }
    }
}

impl PdTarget {
    /// Every number is finite and the version matches.
    pub fn is_valid(&self) -> bool {
        self.version == VERSION && self.q.iter().chain(&self.qd).all(|v| v.is_finite())
    }

    /// Its age at `now_ns` (CLOCK_MONOTONIC), where it is older than `max_ns`; None while it is
    /// current, or of unknown age (stamp 0). A robot side follows no such target: it was sent
    /// before a stall, for where the robot was then.
    pub fn too_old(&self, now_ns: u64, max_ns: u64) -> Option<u64> {
        let age = now_ns.saturating_sub(self.stamp_ns);
        (self.stamp_ns != 0 && age > max_ns).then_some(age)
    }
}

wire_enum! {
    /// What a [`SimCommand`] asks the simulator to do.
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
        /// A protective stop, as a UR raises one: the arm stops and ignores targets until it is
        /// unlocked (the dashboard's `unlock protective stop`, or `ClearDisturbances`).
        ProtectiveStop = 6,
        /// Freedrive (teach mode) on (`value[0]` ≠ 0) or off: the servo off, gravity compensated,
        /// targets ignored; leaving it, the arm holds where it is.
        Freedrive = 7,
        /// The simulated hand grasps the tool where it rests and guides it through the
        /// figure-eight for `value[0]` s (`[hand]` of the simulator config); in freedrive only.
        HandTake = 8,
    }
}

message! {
    #[message("isochron::SimCommand")]
    /// A command to the simulator (from the controller, forwarding an operator's, or a test).
    pub struct SimCommand {
        /// [`VERSION`] of the sender.
        pub version: u32,
        /// A [`SimCommandKind`] discriminant (read it with [`SimCommand::kind`]).
        pub kind: u32 => code(SimCommandKind),
        /// The kind's arguments (see [`SimCommandKind`]).
        pub value: [f64; 4],
    }
}

impl SimCommand {
    /// A command of this version.
    pub fn new(kind: SimCommandKind, value: [f64; 4]) -> Self {
        Self { version: VERSION, kind: kind.into(), value }
    }

    /// The version matches and every value is finite: safe to act on (its kind may still be
    /// unknown: [`SimCommand::kind`]).
    pub fn is_valid(&self) -> bool {
        self.version == VERSION && self.value.iter().all(|v| v.is_finite())
    }

    /// The command's kind, or the unknown discriminant.
    pub fn kind(&self) -> Result<SimCommandKind, UnknownDiscriminant> {
        self.kind.try_into()
    }
}

wire_enum! {
    /// What a [`ControlCommand`] asks the controller to do.
    pub enum ControlKind {
        /// Only the status snapshot that every reply carries.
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
        /// Interactive feedback on with the gain g = `value` (1/s), in one request: a refused
        /// gain leaves the feedback as it was.
        FeedbackOn = 9,
        /// Start the motion (or start it again after a hold) from where the robot is, with the
        /// gentle resume of a cut; refused unless the robot is within
        /// `[lifecycle] max_start_distance_rad` of the start pose or of where it was held.
        Start = 10,
        /// Bring the robot to rest where it is and hold it there (always accepted).
        Hold = 11,
    }
}

wire_enum! {
    /// Where the feedback's lag τ in use came from ([`Telemetry::lag_source`]).
    #[derive(Default)]
    pub enum LagSource {
        /// No lag compensation (τ = 0, no bias): the paper's plain feedback.
        #[default]
        None = 0 => "none",
        /// `[feedback] lag_s` by hand.
        Config = 1 => "config",
        /// Measured by a calibration on this robot.
        Calibrated = 2 => "calibrated",
    }
}

wire_enum! {
    /// Where the lag calibration stands ([`Telemetry::calibration`]); why one was refused is
    /// in the controller's log.
    pub enum CalibrationStatus {
        /// None asked for yet.
        NotRun = 0 => "not run",
        /// Measuring; feedback is held off.
        Running = 1 => "running",
        /// Done: the lag in use was measured.
        Done = 2 => "done",
        /// No lag from the last window (the last good one is kept).
        Refused = 3 => "refused",
    }
}

message! {
    #[message("isochron::ControlCommand")]
    /// An operator's command to the controller (answered with a [`CommandReply`]).
    pub struct ControlCommand {
        /// [`VERSION`] of the sender.
        pub version: u32,
        /// A [`ControlKind`] discriminant (read it with [`ControlCommand::kind`]).
        pub kind: u32 => code(ControlKind),
        /// The kind's argument (see [`ControlKind`]).
        pub value: f64,
        /// For `Anomaly`: the simulated time at which it starts (0: now). Lets experiments in
        /// lockstep place it exactly.
        pub at: f64,
    }
}

impl ControlCommand {
    /// A command of this version, starting now.
    pub fn new(kind: ControlKind, value: f64) -> Self {
        Self { version: VERSION, kind: kind.into(), value, at: 0.0 }
    }

    /// The command's kind, or the unknown discriminant.
    pub fn kind(&self) -> Result<ControlKind, UnknownDiscriminant> {
        self.kind.try_into()
    }
}

/// Capacity of a [`Text`], bytes: room for the longest reply a controller gives (a start
/// refusal that names the joint, its distance, the rule and the fix is about 230), twice over.
/// `runtime::commands`' tests send every command kind with its extreme values and check that
/// each reply fits.
pub const TEXT_LEN: usize = 512;

/// A fixed-size UTF-8 text field (no pointers may cross shared memory).
pub type Text = [u8; TEXT_LEN];

/// Writes `s` into a [`Text`], truncated at a character boundary (a reply that would not fit
/// is a bug the command tests catch; truncating keeps the message valid UTF-8 meanwhile).
pub fn text(s: &str) -> Text {
    let mut out = [0u8; TEXT_LEN];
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

message! {
    #[message("isochron::CommandReply")]
    /// The controller's answer to a [`ControlCommand`].
    pub struct CommandReply {
        /// [`VERSION`] of the sender.
        pub version: u32,
        /// 1 accepted, 0 refused.
        pub accepted: u32 => flag,
        /// Why it was refused, or what was done.
        pub message: Text => text,
        /// The status snapshot at the time of the reply.
        pub telemetry: Telemetry,
    }
}

/// Bits of [`Telemetry::faults`].
pub mod fault {
    /// No state within the stale timeout (peer gone?): no target is sent.
    pub const STALE_STATE: u32 = 1 << 0;
    /// A state held NaN/inf or a wrong version.
    pub const BAD_STATE: u32 = 1 << 1;
    /// The desired motion left the workspace/joint limits or IK failed; the last safe target
    /// is held.
    pub const LIMIT: u32 = 1 << 2;
    /// Deadline overruns in the last second.
    pub const OVERRUN: u32 = 1 << 3;
    /// The robot reports that it is stopped (protective, safeguard or emergency stop, or not
    /// running its servo program): the measured position is held, and the policy restarts
    /// from the robot when the stop ends.
    pub const ROBOT_STOPPED: u32 = 1 << 4;
    /// The robot states' sequence ran backwards in the last second: a second source of states
    /// or a robot that restarted. The measured position is held, and the policy restarts from
    /// the robot once the states have run forward for a second.
    pub const STATE_SOURCE: u32 = 1 << 5;

    /// Every bit with its name, as logs, status and `--json` show it.
    pub const NAMES: [(u32, &str); 6] = [
        (STALE_STATE, "stale state"),
        (BAD_STATE, "bad state"),
        (LIMIT, "limit"),
        (OVERRUN, "overrun"),
        (ROBOT_STOPPED, "robot stopped"),
        (STATE_SOURCE, "states not from one robot"),
    ];

    /// The names of the bits set in `bits`, in bit order.
    pub fn names(bits: u32) -> Vec<&'static str> {
        NAMES.iter().filter(|(bit, _)| bits & bit != 0).map(|(_, n)| *n).collect()
    }

    /// What the controller does about each bit, for its log.
    pub const ACTIONS: [(u32, &str); 6] = [
        (STALE_STATE, "no current robot state: no target is sent, the robot side holds on its own"),
        (BAD_STATE, "a malformed robot state: the last safe target is kept"),
        (LIMIT, "a safety bound shaped the target (workspace, joint speed, lead over the measured robot, or IK)"),
        (OVERRUN, "the loop missed deadlines"),
        (ROBOT_STOPPED, "the robot reports a stop: its measured position is the target"),
        (STATE_SOURCE, "states from more than one robot: held where it is until one remains"),
    ];

    /// `name (what is done)` for each bit set in `bits`, in bit order.
    pub fn explained(bits: u32) -> Vec<String> {
        NAMES
            .iter()
            .zip(ACTIONS)
            .filter(|((bit, _), _)| bits & bit != 0)
            .map(|((_, name), (_, action))| format!("{name} ({action})"))
            .collect()
    }
}

message! {
    #[message("isochron::Percentiles")]
    /// Percentiles of one HDR histogram, in microseconds.
    #[derive(Default, serde::Serialize)]
    pub struct Percentiles {
        /// Samples recorded.
        pub count: u64,
        /// Median, µs.
        pub p50: f64,
        /// 90th percentile, µs.
        pub p90: f64,
        /// 99th percentile, µs.
        pub p99: f64,
        /// 99.9th percentile, µs.
        pub p999: f64,
        /// Largest sample, µs.
        pub max: f64,
    }
}

/// The largest value a latency histogram holds, µs (10 s); larger ones saturate into it.
pub const HISTOGRAM_MAX_US: u64 = 10_000_000;

/// A histogram of microseconds ([`latency_histogram`]).
pub type LatencyHistogram = hdrhistogram::Histogram<u64>;

/// An empty histogram of microseconds, 1 µs to [`HISTOGRAM_MAX_US`] at 3 significant digits:
/// the one every latency figure of isochron is recorded in.
pub fn latency_histogram() -> LatencyHistogram {
    hdrhistogram::Histogram::new_with_bounds(1, HISTOGRAM_MAX_US, 3).expect("valid histogram bounds")
}

impl Percentiles {
    /// The percentiles of a histogram of microseconds (all zero when it is empty).
    pub fn of(h: &hdrhistogram::Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            p50: h.value_at_quantile(0.5) as f64,
            p90: h.value_at_quantile(0.9) as f64,
            p99: h.value_at_quantile(0.99) as f64,
            p999: h.value_at_quantile(0.999) as f64,
            max: h.max() as f64,
        }
    }
}

/// The stages of one tick, in order, as [`Telemetry::stages`] and the tables name them.
pub const STAGES: [&str; 7] =
    ["state read", "encode", "flow + feedback", "decode", "IK + limits", "publish", "tick record"];

/// The percentile table of the loop's histograms (µs), as isochrond prints it on shutdown and
/// `isochronctl stats` prints it from telemetry: wake latency, tick compute and state age, then
/// the compute split by stage.
pub fn jitter_table(t: &Telemetry) -> String {
    let mut s = String::from("histogram            count       p50       p90       p99     p99.9       max   (µs)\n");
    let rows = [("wake latency", &t.wake_latency), ("tick compute", &t.compute), ("state age", &t.state_age)];
    let stages = STAGES.iter().zip(&t.stages).map(|(n, p)| (*n, p));
    for (i, (name, p)) in rows.into_iter().chain(stages).enumerate() {
        let name = if i >= 3 { format!("  {name}") } else { name.to_string() };
        s += &format!(
            "{name:<18} {:>7} {:>9.0} {:>9.0} {:>9.0} {:>9.0} {:>9.0}\n",
            p.count, p.p50, p.p90, p.p99, p.p999, p.max
        );
    }
    s + &format!("ticks {}, overruns {}", t.ticks, t.overruns)
}

message! {
    #[message("isochron::Telemetry")]
    /// The controller's status, published once a second and returned with every reply.
    #[derive(Default)]
    pub struct Telemetry {
        /// [`VERSION`] of the sender.
        pub version: u32,
        /// [`fault`] bits of the last tick (and OVERRUN for the last second).
        pub faults: u32 => bits(fault::NAMES),
        /// Ticks since start.
        pub ticks: u64,
        /// Missed deadlines since start.
        pub overruns: u64,
        /// Loop rate, Hz.
        pub rate_hz: f64,
        /// A [`Mode`] discriminant.
        pub mode: u32 => code(Mode),
        /// A [`PolicyKind`] discriminant.
        pub policy: u32 => code(PolicyKind),
        /// Interactive feedback on (1) or off (0).
        pub feedback_on: u32 => flag,
        /// A [`Lifecycle`] discriminant.
        pub lifecycle: u32 => code(Lifecycle),
        /// The full feedback gain g in use, 1/s.
        pub feedback_gain: f64,
        /// Phase-speed factor in use.
        pub speed: f64,
        /// Motion scale in use.
        pub scale: f64,
        /// First phase φ₁ on the last tick, unwrapped, rad; NaN before the policy first ran.
        pub phase: f64,
        /// Distance of the measured from the desired tool position on the last tick, m (−1: none).
        pub tracking_error: f64,
        /// A [`LagSource`] discriminant (read it with [`Telemetry::lag_source`]).
        pub lag_source: u32 => code(LagSource),
        /// A [`CalibrationStatus`] discriminant (read it with [`Telemetry::calibration`]).
        pub calibration: u32 => code(CalibrationStatus),
        /// The lag τ in use, s.
        pub lag_s: f64,
        /// The bias subtracted from the first phase's residual, rad.
        pub phase_bias: f64,
        /// The first phase's residual on the last tick, rad.
        pub phase_residual: f64,
        /// The schedule's multiplier of g on the last tick.
        pub gain_schedule: f64,
        /// While holding: how far the measured joints are from the nearest pose a start accepts
        /// (the start pose, or where a hold brought the robot to rest), rad, the largest over the
        /// joints; −1 while running or without a robot state.
        pub start_distance_rad: f64,
        /// The joint (0 = base … 5 = wrist 3) of `start_distance_rad`.
        pub start_joint: u32,
        /// The [`state_flags`] of the last robot state (a control cut, a reported stop); 0 without
        /// one.
        pub state_flags: u32 => bits(state_flags::NAMES),
        /// `[lifecycle] max_start_distance_rad`: a start is taken within this distance, rad.
        pub max_start_distance_rad: f64,
        /// While a calibration runs (`calibration` = 1): 0 while it waits for the robot to settle
        /// onto the cycle, then the fraction of its window measured, (0, 1].
        pub calibration_progress: f64,
        /// The period of `phase` along the model's cycle, rad (2π/s′, s′ the decoder's learned
        /// phase scale): the phase wrapped to it is the point of the cycle, `phase` / it the cycles
        /// run. 0 for a policy without a phase period (none is known before the first tick).
        pub phase_period: f64,
        /// Lateness of the loop's wake-ups.
        pub wake_latency: Percentiles,
        /// Tick compute time (state read to target sent).
        pub compute: Percentiles,
        /// Age of the state each tick used.
        pub state_age: Percentiles,
        /// The tick compute split by stage ([`STAGES`]).
        pub stages: [Percentiles; 7],
    }
}

impl Telemetry {
    /// The loop's mode, or the unknown discriminant.
    pub fn mode(&self) -> Result<Mode, UnknownDiscriminant> {
        self.mode.try_into()
    }

    /// The loop's policy, or the unknown discriminant.
    pub fn policy(&self) -> Result<PolicyKind, UnknownDiscriminant> {
        self.policy.try_into()
    }

    /// The controller's lifecycle state, or the unknown discriminant.
    pub fn lifecycle(&self) -> Result<Lifecycle, UnknownDiscriminant> {
        self.lifecycle.try_into()
    }

    /// Where the feedback's lag came from, or the unknown discriminant.
    pub fn lag_source(&self) -> Result<LagSource, UnknownDiscriminant> {
        self.lag_source.try_into()
    }

    /// Where the lag calibration stands, or the unknown discriminant.
    pub fn calibration(&self) -> Result<CalibrationStatus, UnknownDiscriminant> {
        self.calibration.try_into()
    }
}

/// The largest latent a [`TickRecord`] carries (the shipped models: 3 to 32).
pub const MAX_LATENT: usize = 32;
/// The most observables a [`TickRecord`] carries (the baton: 12).
pub const MAX_OBS: usize = 12;

/// Bits of [`TickRecord::flags`].
pub mod tick_flags {
    /// The tick had a state (`state_seq` and `state_age_ns` are valid).
    pub const HAS_STATE: u32 = 1 << 0;
    /// The tick sent a target (`target_seq`, `target_q`, `target_qd` are valid).
    pub const SENT: u32 = 1 << 1;
    /// Interactive feedback was on.
    pub const FEEDBACK_ON: u32 = 1 << 2;
    /// An operator's calibration request was applied before this tick.
    pub const CALIBRATE: u32 = 1 << 3;
    /// Gains, lag or limits were reloaded (SIGHUP) before this tick.
    pub const RELOADED: u32 = 1 << 4;
    /// The controller was holding after this tick ([`super::Lifecycle::Holding`]).
    pub const HOLDING: u32 = 1 << 5;

    /// Every bit with its name, for exports and logs.
    pub const NAMES: [(u32, &str); 6] = [
        (HAS_STATE, "has state"),
        (SENT, "sent"),
        (FEEDBACK_ON, "feedback on"),
        (CALIBRATE, "calibrate"),
        (RELOADED, "reloaded"),
        (HOLDING, "holding"),
    ];

    /// The names of the bits set in `bits`, in bit order.
    pub fn names(bits: u32) -> Vec<&'static str> {
        NAMES.iter().filter(|(bit, _)| bits & bit != 0).map(|(_, n)| *n).collect()
    }
}

message! {
    #[message("isochron::TickRecord", seq = seq, stamp = stamp_ns)]
    /// One tick of the controller, as it happened: what it read, what it computed and what it
    /// sent. Published on [`service::TICKS`] after every tick; with the recorded states it is
    /// enough to replay the run through the same controller ([`RunManifest`] says which).
    pub struct TickRecord {
        /// [`VERSION`] of the sender.
        pub version: u32,
        /// [`fault`] bits of the tick.
        pub faults: u32 => bits(fault::NAMES),
        /// Counts the ticks of this controller, from 1.
        pub seq: u64,
        /// When it was published, CLOCK_MONOTONIC ns.
        pub stamp_ns: u64,
        /// The state the tick used (its `seq`; see [`tick_flags::HAS_STATE`]).
        pub state_seq: u64,
        /// How long the controller had held that state, ns (its staleness).
        pub state_age_ns: u64,
        /// The target sent (its `seq`; see [`tick_flags::SENT`]).
        pub target_seq: u64,
        /// [`tick_flags`] bits.
        pub flags: u32 => bits(tick_flags::NAMES),
        /// Entries of `latent_*` in use (the rest are zero).
        pub latent_dim: u32,
        /// Entries of `desired` and `measured` in use.
        pub obs_dim: u32,
        /// Of the latent, how many entries are phases (first).
        pub phases: u32,
        /// Phase-speed factor in force.
        pub speed: f64,
        /// Motion scale in force.
        pub scale: f64,
        /// Full feedback gain g in force, 1/s (0: no feedback).
        pub gain: f64,
        /// The latent after the flow, before the feedback (phases unwrapped, rad).
        pub latent_flowed: [f64; MAX_LATENT] => len(latent_dim),
        /// The latent after the feedback: what was decoded (phases unwrapped).
        pub latent: [f64; MAX_LATENT] => len(latent_dim),
        /// The feedback's correction, `latent − latent_flowed`.
        pub correction: [f64; MAX_LATENT] => len(latent_dim),
        /// The desired observation (robot units).
        pub desired: [f64; MAX_OBS] => len(obs_dim),
        /// The measured observation (robot units).
        pub measured: [f64; MAX_OBS] => len(obs_dim),
        /// Target joint positions sent, rad.
        pub target_q: [f64; DOF],
        /// Target joint velocities sent, rad/s.
        pub target_qd: [f64; DOF],
        /// The tick's stages ([`STAGES`]), ns; the last, this record's own, is the previous tick's.
        pub stage_ns: [u64; 7],
    }
}

impl Default for TickRecord {
    fn default() -> Self {
        Self {
            version: VERSION,
            faults: 0,
            seq: 0,
            stamp_ns: 0,
            state_seq: 0,
            state_age_ns: 0,
            target_seq: 0,
            flags: 0,
            latent_dim: 0,
            obs_dim: 0,
            phases: 0,
            speed: 1.0,
            scale: 1.0,
            gain: 0.0,
            latent_flowed: [0.0; MAX_LATENT],
            latent: [0.0; MAX_LATENT],
            correction: [0.0; MAX_LATENT],
            desired: [0.0; MAX_OBS],
            measured: [0.0; MAX_OBS],
            target_q: [0.0; DOF],
            target_qd: [0.0; DOF],
            stage_ns: [0; 7],
        }
    }
}

message! {
    #[message("isochron::CommandRecord", seq = seq, stamp = stamp_ns)]
    /// An operator's command as the controller answered it, published on [`service::CONTROL_LOG`]
    /// (request-response is private to its two ends; this makes it visible to a recorder).
    pub struct CommandRecord {
        /// [`VERSION`] of the sender.
        pub version: u32,
        /// 1 accepted, 0 refused.
        pub accepted: u32 => flag,
        /// Counts the commands this controller answered, from 1.
        pub seq: u64,
        /// When it was answered, CLOCK_MONOTONIC ns.
        pub stamp_ns: u64,
        /// The command as received.
        pub command: ControlCommand,
        /// The reply's text.
        pub message: Text => text,
    }
}

/// Capacity of [`RunManifest::config`], bytes.
pub const MANIFEST_TEXT: usize = 8192;

message! {
    #[message("isochron::RunManifest", stamp = started_ns)]
    /// What a controller runs: its effective config and its model's hash, published once at start
    /// on [`service::MANIFEST`] (kept for late subscribers) so that a recording can be replayed.
    pub struct RunManifest {
        /// [`VERSION`] of the sender.
        pub version: u32,
        /// Bytes of `config` in use.
        pub config_len: u32,
        /// When the controller started, CLOCK_MONOTONIC ns.
        pub started_ns: u64,
        /// The loop period, ns.
        pub period_ns: u64,
        /// The effective daemon config (after command-line overrides) as TOML, UTF-8.
        pub config: [u8; MANIFEST_TEXT] => text,
        /// SHA-256 of the model's files, lower-case hex.
        pub model_sha256: [u8; 64] => text,
    }
}

impl RunManifest {
    /// A manifest of this version; None when the config text does not fit.
    pub fn new(started_ns: u64, period_ns: u64, config: &str, model_sha256: &str) -> Option<Self> {
        if config.len() > MANIFEST_TEXT || model_sha256.len() != 64 {
            return None;
        }
        let mut m = Self {
            version: VERSION,
            config_len: config.len() as u32,
            started_ns,
            period_ns,
            config: [0; MANIFEST_TEXT],
            model_sha256: [0; 64],
        };
        m.config[..config.len()].copy_from_slice(config.as_bytes());
        m.model_sha256.copy_from_slice(model_sha256.as_bytes());
        Some(m)
    }

    /// The config text (empty if it is not UTF-8).
    pub fn config_text(&self) -> &str {
        let n = (self.config_len as usize).min(MANIFEST_TEXT);
        std::str::from_utf8(&self.config[..n]).unwrap_or("")
    }

    /// The model's hash.
    pub fn model_sha256(&self) -> &str {
        std::str::from_utf8(&self.model_sha256).unwrap_or("")
    }
}

message! {
    #[message("isochron::RecordProgress", stamp = stamp_ns)]
    /// A recorder's progress, published on [`service::RECORD_PROGRESS`] after each batch it writes
    /// and at least every tenth of [`service::RECORD_SILENCE`]: a lockstep robot keeps within
    /// [`service::RECORD_LEAD`] states of every recorder it hears, so the recording loses nothing
    /// however fast the pair runs (a real-time robot keeps its own clock and does not wait).
    #[derive(Default)]
    pub struct RecordProgress {
        /// [`VERSION`] of the sender.
        pub version: u32,
        /// The recorder's process id: several recorders may record one namespace.
        pub pid: u32,
        /// The first robot-state seq it has not yet written (0 before any).
        pub next_state_seq: u64,
        /// When it was sent, CLOCK_MONOTONIC ns.
        pub stamp_ns: u64,
        /// 1 when the recorder has finished: wait for it no more.
        pub finished: u32 => flag,
        /// Zero.
        pub reserved: u32,
    }
}

impl RecordProgress {
    /// This process's progress, stamped now.
    pub fn now(next_state_seq: u64, finished: bool) -> Self {
        Self {
            version: VERSION,
            pid: std::process::id(),
            next_state_seq,
            stamp_ns: clock::now_ns(),
            finished: finished.into(),
            reserved: 0,
        }
    }
}

/// The size, alignment and field offsets of one message type: what a client in another
/// language checks its mirror against (`isochronctl layouts` prints them as JSON).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Layout {
    /// The type's iceoryx2 type name (`isochron::RobotState`, …).
    pub type_name: &'static str,
    /// `size_of`, bytes.
    pub size: usize,
    /// `align_of`, bytes.
    pub align: usize,
    /// Each field's name and byte offset, in declaration order.
    pub fields: Vec<(&'static str, usize)>,
}

/// Every wire enum's variants (Rust name, discriminant) by the enum's name: what a client in
/// another language checks its mirrors of the discriminants against (`isochronctl enums`
/// prints them as JSON).
pub fn wire_enums() -> std::collections::BTreeMap<&'static str, &'static [(&'static str, u32)]> {
    [
        ("Mode", Mode::VARIANTS),
        ("Lifecycle", Lifecycle::VARIANTS),
        ("PolicyKind", PolicyKind::VARIANTS),
        ("SimCommandKind", SimCommandKind::VARIANTS),
        ("ControlKind", ControlKind::VARIANTS),
        ("LagSource", LagSource::VARIANTS),
        ("CalibrationStatus", CalibrationStatus::VARIANTS),
    ]
    .into_iter()
    .collect()
}

/// The layouts of every message type, for clients in other languages.
pub fn layouts() -> Vec<Layout> {
    vec![
        RobotState::layout(),
        PdTarget::layout(),
        SimCommand::layout(),
        ControlCommand::layout(),
        Percentiles::layout(),
        Telemetry::layout(),
        CommandReply::layout(),
        TickRecord::layout(),
        CommandRecord::layout(),
        RunManifest::layout(),
        RecordProgress::layout(),
    ]
}

/// Layout checks: a message whose size or alignment changes fails to compile here until the
/// expected figures are updated, and they sit beside [`VERSION`], which must change with them.
const _: () = {
    use std::mem::{align_of, size_of};
    assert!(VERSION == 7, "update the sizes below together with VERSION");
    assert!(size_of::<RobotState>() == 264 && align_of::<RobotState>() == 8);
    assert!(size_of::<PdTarget>() == 136 && align_of::<PdTarget>() == 8);
    assert!(size_of::<SimCommand>() == 40 && align_of::<SimCommand>() == 8);
    assert!(size_of::<ControlCommand>() == 24 && align_of::<ControlCommand>() == 8);
    assert!(size_of::<Percentiles>() == 48 && align_of::<Percentiles>() == 8);
    assert!(size_of::<Telemetry>() == 648 && align_of::<Telemetry>() == 8);
    assert!(size_of::<CommandReply>() == 8 + TEXT_LEN + size_of::<Telemetry>());
    assert!(size_of::<TickRecord>() == 1200 && align_of::<TickRecord>() == 8);
    assert!(size_of::<CommandRecord>() == 48 + TEXT_LEN && align_of::<CommandRecord>() == 8);
    assert!(size_of::<RunManifest>() == 24 + MANIFEST_TEXT + 64 && align_of::<RunManifest>() == 8);
    assert!(size_of::<RecordProgress>() == 32 && align_of::<RecordProgress>() == 8);
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_target_is_too_old_past_the_limit_and_never_without_a_stamp() {
        let t = |stamp_ns| PdTarget { stamp_ns, ..Default::default() };
        assert_eq!(t(0).too_old(u64::MAX, 0), None, "unknown age");
        assert_eq!(t(1_000).too_old(201_000, 200_000), None, "at the limit");
        assert_eq!(t(1_000).too_old(201_001, 200_000), Some(200_001));
        assert_eq!(t(5_000).too_old(1_000, 0), None, "a stamp after now");
    }
    use crate::json::Field;

    #[test]
    fn kinds_round_trip_and_unknowns_are_reported() {
        let c = SimCommand::new(SimCommandKind::ForceNoise, [100.0, 50.0, 0.0, 0.0]);
        assert_eq!(c.kind(), Ok(SimCommandKind::ForceNoise));
        assert_eq!(SimCommand { kind: 99, ..c }.kind(), Err(UnknownDiscriminant { kind: "SimCommandKind", value: 99 }));
        assert_eq!(fault::names(fault::OVERRUN | fault::STATE_SOURCE), ["overrun", "states not from one robot"]);
        assert_eq!(
            fault::NAMES.iter().fold(0, |acc, (bit, _)| acc | bit),
            (1 << fault::NAMES.len()) - 1,
            "every bit named"
        );
        assert_eq!(
            tick_flags::NAMES.iter().fold(0, |acc, (bit, _)| acc | bit),
            (1 << tick_flags::NAMES.len()) - 1,
            "every tick flag named"
        );
        let c = ControlCommand::new(ControlKind::Reshape, 0.5);
        assert_eq!(c.kind(), Ok(ControlKind::Reshape));
        assert_eq!(ControlCommand { kind: 0, ..c }.kind().unwrap_err().to_string(), "unknown ControlKind 0");
        for k in ControlKind::ALL {
            assert_eq!(ControlKind::try_from(u32::from(*k)), Ok(*k));
        }
        for m in Mode::ALL {
            assert_eq!(Mode::try_from(*m as u32), Ok(*m));
        }
        assert!(PolicyKind::try_from(0).is_err(), "a zeroed message names no policy");
    }

    #[test]
    fn enum_names_are_one_spelling_in_configs_and_on_the_command_line() {
        use clap::ValueEnum;
        for p in PolicyKind::ALL {
            assert_eq!(p.to_possible_value().unwrap().get_name(), p.name());
            let toml: PolicyKind = serde::Deserialize::deserialize(serde::de::value::StrDeserializer::<
                serde::de::value::Error,
            >::new(p.name()))
            .unwrap();
            assert_eq!(toml, *p);
        }
        assert_eq!(Mode::Lockstep.to_possible_value().unwrap().get_name(), "lockstep");
    }

    #[test]
    fn every_service_carries_a_message_of_the_layout_table_and_is_named_once() {
        let types: Vec<&str> = layouts().iter().map(|l| l.type_name).collect();
        let mut names = std::collections::HashSet::new();
        for s in &service::SPECS {
            assert!(names.insert(s.name), "{} twice", s.name);
            for t in std::iter::once(s.type_name).chain(s.response_type) {
                assert!(types.contains(&t), "{}: {t} is not a message", s.name);
            }
            assert_eq!(s.sole.is_some(), s.max_publishers == 1, "{}: one publisher exactly when it is claimed", s.name);
        }
        assert_eq!(service::spec(service::TICKS).sole, Some(service::Role::TickPublisher));
    }

    #[test]
    fn every_publish_subscribe_service_is_visited_once_with_the_type_its_spec_names() {
        struct Names(Vec<&'static str>);
        impl service::TopicVisitor for Names {
            fn visit<M: Message>(&mut self, spec: &'static service::Spec) {
                assert_eq!(M::TYPE_NAME, spec.type_name, "{}", spec.name);
                self.0.push(spec.name);
            }
        }
        let mut visited = Names(Vec::new());
        service::for_each_topic(&mut visited);
        let pubsub: Vec<&str> = service::SPECS.iter().filter(|s| s.response_type.is_none()).map(|s| s.name).collect();
        assert_eq!(visited.0, pubsub);
    }

    #[test]
    fn every_message_survives_its_json_form_and_a_wrong_field_is_named() {
        let mut s = RobotState {
            seq: 7,
            stamp_ns: 123,
            sim_time: 0.1 + 0.2,
            flags: state_flags::HOLDING,
            ..Default::default()
        };
        s.q = [1.0 / 3.0, -2e-300, f64::MIN_POSITIVE, 1e300, std::f64::consts::PI, -0.0];
        s.qd[2] = f64::NAN;
        let json = String::from_utf8(s.to_json_vec()).unwrap();
        assert!(json.contains(r#""flags_names":["holding"]"#), "{json}");
        let back = RobotState::from_json_slice(json.as_bytes()).unwrap();
        assert!(back.qd[2].is_nan());
        assert_eq!(back.q.map(f64::to_bits), s.q.map(f64::to_bits));
        assert_eq!((back.sim_time.to_bits(), back.seq, back.stamp_ns, back.flags), (s.sim_time.to_bits(), 7, 123, 1));

        let mut r = TickRecord { seq: 3, latent_dim: 3, obs_dim: 6, phases: 1, ..Default::default() };
        r.latent[..3].copy_from_slice(&[12.566370614359172, 0.1, -0.2]);
        r.desired[0] = f64::NAN;
        let v = r.to_json();
        assert_eq!((v["latent"].as_array().unwrap().len(), v["desired"].as_array().unwrap().len()), (3, 6));
        let back = TickRecord::from_json_slice(&r.to_json_vec()).unwrap();
        assert_eq!(back.latent.map(f64::to_bits), r.latent.map(f64::to_bits));
        assert!(back.desired[0].is_nan());

        let t = Telemetry { mode: Mode::Lockstep.into(), feedback_on: 1, faults: fault::LIMIT, ..Default::default() };
        let v = t.to_json();
        assert_eq!(
            (v["mode"].as_str(), v["feedback_on"].as_bool(), v["lifecycle"].as_u64()),
            (Some("lockstep"), Some(true), Some(0))
        );
        assert_eq!(v["faults_names"], serde_json::json!(["limit"]));
        assert_eq!(Telemetry::from_json(&v).unwrap(), t);

        let c = CommandRecord {
            version: VERSION,
            accepted: 1,
            seq: 2,
            stamp_ns: 5,
            command: ControlCommand::new(ControlKind::SlowMotion, 0.5),
            message: text("speed 0.5"),
        };
        let v = c.to_json();
        assert_eq!((v["command"]["kind"].as_str(), v["message"].as_str()), (Some("SlowMotion"), Some("speed 0.5")));
        assert_eq!(CommandRecord::from_json(&v).unwrap(), c);
        let m = RunManifest::new(1, 20_000_000, "[loop]\nrate_hz = 50\n", &"ab".repeat(32)).unwrap();
        assert_eq!(RunManifest::from_json_slice(&m.to_json_vec()).unwrap(), m);

        let mut bad = PdTarget::default().to_json();
        bad["q"] = serde_json::json!([0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(PdTarget::from_json(&bad).unwrap_err().to_string(), "q: 5 entries, expected 6");
        bad["q"] = serde_json::json!("x");
        bad.as_object_mut().unwrap().remove("qd");
        assert_eq!(PdTarget::from_json(&bad).unwrap_err().to_string(), "q: \"x\" is not an array");
    }

    #[test]
    fn schemas_name_every_field_with_its_doc() {
        let s = TickRecord::json_schema();
        assert_eq!((s["type"].as_str(), s["title"].as_str()), (Some("object"), Some("isochron::TickRecord")));
        assert!(
            s["properties"]["latent"]["description"].as_str().unwrap().starts_with("The latent after the feedback"),
            "{s}"
        );
        assert_eq!(s["properties"]["stage_ns"]["maxItems"], 7);
        assert!(s["properties"]["flags_names"].is_object());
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
    fn every_fault_says_what_is_done_about_it() {
        for ((bit, _), (action_bit, action)) in fault::NAMES.iter().zip(fault::ACTIONS) {
            assert!(*bit == action_bit && !action.is_empty());
        }
        assert_eq!(fault::explained(fault::LIMIT | fault::OVERRUN).len(), 2);
    }

    #[test]
    fn text_truncates_on_char_boundaries() {
        let long = "é".repeat(TEXT_LEN);
        let t = text(&long);
        assert_eq!(text_str(&t).chars().count(), TEXT_LEN / 2);
        assert_eq!(text_str(&text("refused: speed 3 > 2")), "refused: speed 3 > 2");
    }
}
