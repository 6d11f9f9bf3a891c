//! A recording in MCAP's ROS 2 profile: CDR messages with `ros2msg` schemas, which ROS 2 bag
//! tools (`ros2 bag`, the `rosbags` library) and Foxglove open as ROS 2 topics.
//!
//! | topic | type | from |
//! |---|---|---|
//! | `/joint_states` | `sensor_msgs/msg/JointState` | robot states: q (rad), q̇ (rad/s), τ (N m) |
//! | `/isochron/tool_pose` | `geometry_msgs/msg/PoseStamped` | robot states: the tool in `world` |
//! | `/isochron/joint_targets` | `sensor_msgs/msg/JointState` | PD targets: q, q̇ |
//! | `/isochron/tick` | `isochron_msgs/msg/Tick` ([`TICK_MSG`]) | the controller's ticks |
//!
//! Joints carry the UR ROS 2 driver's names ([`JOINT_NAMES`]). Header stamps are the senders'
//! stamps in Unix time (the recording's publish times); each message's log time is the one
//! recorded.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};
use byteorder::LittleEndian;
use ipc_types::DOF;
use mcap::records::MessageHeader;
use serde::Serialize;

use crate::reader::Recording;

/// The UR5e's joints as the UR ROS 2 driver names them (no tf prefix), base to tool.
pub const JOINT_NAMES: [&str; DOF] =
    ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"];

pub use crate::frames::WORLD_FRAME;

/// The ROS 2 topics written, in the order of the table above.
pub mod topic {
    /// Robot joint states.
    pub const JOINT_STATES: &str = "/joint_states";
    /// The tool's pose.
    pub const TOOL_POSE: &str = "/isochron/tool_pose";
    /// The controller's PD targets.
    pub const JOINT_TARGETS: &str = "/isochron/joint_targets";
    /// The controller's ticks.
    pub const TICK: &str = "/isochron/tick";
}

const SEP: &str = "================================================================================\n";

const HEADER_DEPS: &str = "MSG: std_msgs/Header\n\
builtin_interfaces/Time stamp\n\
string frame_id\n";

const TIME_DEPS: &str = "MSG: builtin_interfaces/Time\n\
int32 sec\n\
uint32 nanosec\n";

/// `isochron_msgs/msg/Tick`: one tick of isochrond's loop (`ipc_types::TickRecord`).
pub const TICK_MSG: &str = "\
# One tick of isochrond's fixed-rate loop (ipc_types::TickRecord).
std_msgs/Header header
uint64 seq            # the tick's number, from 1
uint64 state_seq      # the robot state it used
uint64 target_seq     # the target it sent
uint32 faults         # ipc_types::fault bits
uint32 flags          # ipc_types::tick_flags bits
float64 speed         # phase-speed factor in force
float64 scale         # motion scale in force
float64 gain          # full feedback gain, 1/s (0: no feedback)
float64[] phase       # the latent's phases after the feedback, rad, unwrapped
float64[] amplitude   # the latent's amplitudes after the feedback
float64[] correction  # the feedback's correction of the whole latent (phases first)
float64[] desired     # the desired observation, robot units (the model card names them)
float64[] measured    # the measured observation
";

/// The `ros2msg` schema of each type: its definition, then its dependencies'.
fn schema(name: &str) -> String {
    let with_header = |body: &str, extra: &[&str]| {
        let mut s = body.to_string();
        for dep in extra.iter().chain(&[HEADER_DEPS, TIME_DEPS]) {
            s.push_str(SEP);
            s.push_str(dep);
        }
        s
    };
    match name {
        "sensor_msgs/msg/JointState" => with_header(
            "std_msgs/Header header\n\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
            &[],
        ),
        "geometry_msgs/msg/PoseStamped" => with_header(
            "std_msgs/Header header\nPose pose\n",
            &[
                "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n",
                "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n",
                "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
            ],
        ),
        "isochron_msgs/msg/Tick" => with_header(TICK_MSG, &[]),
        _ => unreachable!("a type of this module"),
    }
}

#[derive(Serialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

impl Time {
    fn of_unix_ns(ns: u64) -> Self {
        Self { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 }
    }
}

#[derive(Serialize)]
struct Header<'a> {
    stamp: Time,
    frame_id: &'a str,
}

#[derive(Serialize)]
struct JointState<'a> {
    header: Header<'a>,
    name: &'a [&'a str],
    position: &'a [f64],
    velocity: &'a [f64],
    effort: &'a [f64],
}

#[derive(Serialize)]
struct PoseStamped<'a> {
    header: Header<'a>,
    position: [f64; 3],
    /// x, y, z, w.
    orientation: [f64; 4],
}

#[derive(Serialize)]
struct Tick<'a> {
    header: Header<'a>,
    seq: u64,
    state_seq: u64,
    target_seq: u64,
    faults: u32,
    flags: u32,
    speed: f64,
    scale: f64,
    gain: f64,
    phase: &'a [f64],
    amplitude: &'a [f64],
    correction: &'a [f64],
    desired: &'a [f64],
    measured: &'a [f64],
}

/// A message's CDR bytes: the encapsulation header of little-endian plain CDR, then the
/// payload (aligned from its own start, as ROS 2's rmw writes it).
fn cdr<T: Serialize>(msg: &T) -> Result<Vec<u8>> {
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    out.extend(cdr_encoding::to_vec::<T, LittleEndian>(msg).context("CDR encoding")?);
    Ok(out)
}

/// Messages written per topic.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Ros2Summary {
    /// Topic → messages.
    pub messages: BTreeMap<&'static str, usize>,
}

/// Writes `rec` to `path` in the ROS 2 profile (the topics of the module's table).
pub fn export_ros2(rec: &Recording, path: &Path) -> Result<Ros2Summary> {
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut out = mcap::WriteOptions::new()
        .profile("ros2")
        .library(concat!("isochron-record ", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(file))
        .with_context(|| format!("cannot start the MCAP file {}", path.display()))?;
    let mut channel = |topic: &str, type_name: &str| -> Result<u16> {
        let id = out.add_schema(type_name, "ros2msg", schema(type_name).as_bytes())?;
        Ok(out.add_channel(id, topic, "cdr", &BTreeMap::new())?)
    };
    let joint_states = channel(topic::JOINT_STATES, "sensor_msgs/msg/JointState")?;
    let tool_pose = channel(topic::TOOL_POSE, "geometry_msgs/msg/PoseStamped")?;
    let joint_targets = channel(topic::JOINT_TARGETS, "sensor_msgs/msg/JointState")?;
    let tick = channel(topic::TICK, "isochron_msgs/msg/Tick")?;
    let mut summary = Ros2Summary::default();
    let mut write =
        |out: &mut mcap::Writer<_>, channel: u16, topic: &'static str, seq: u64, times: (u64, u64), data: Vec<u8>| {
            let header =
                MessageHeader { channel_id: channel, sequence: seq as u32, log_time: times.0, publish_time: times.1 };
            *summary.messages.entry(topic).or_default() += 1;
            out.write_to_known_channel(&header, &data).with_context(|| format!("cannot write to {}", path.display()))
        };

    for s in &rec.states {
        let (m, times) = (&s.msg, (s.log_time, s.publish_time));
        let header = || Header { stamp: Time::of_unix_ns(s.publish_time), frame_id: "" };
        let js = JointState { header: header(), name: &JOINT_NAMES, position: &m.q, velocity: &m.qd, effort: &m.tau };
        write(&mut out, joint_states, topic::JOINT_STATES, m.seq, times, cdr(&js)?)?;
        let [w, x, y, z] = m.tool_quat;
        let pose = PoseStamped {
            header: Header { frame_id: WORLD_FRAME, ..header() },
            position: m.tool_pos,
            orientation: [x, y, z, w],
        };
        write(&mut out, tool_pose, topic::TOOL_POSE, m.seq, times, cdr(&pose)?)?;
    }
    for t in &rec.targets {
        let m = &t.msg;
        let header = Header { stamp: Time::of_unix_ns(t.publish_time), frame_id: "" };
        let js = JointState { header, name: &JOINT_NAMES, position: &m.q, velocity: &m.qd, effort: &[] };
        write(&mut out, joint_targets, topic::JOINT_TARGETS, m.seq, (t.log_time, t.publish_time), cdr(&js)?)?;
    }
    for r in &rec.ticks {
        let m = &r.msg;
        let (latent, obs, phases) = (m.latent_dim as usize, m.obs_dim as usize, m.phases as usize);
        let (latent, obs) = (latent.min(m.latent.len()), obs.min(m.desired.len()));
        let phases = phases.min(latent);
        let msg = Tick {
            header: Header { stamp: Time::of_unix_ns(r.publish_time), frame_id: "" },
            seq: m.seq,
            state_seq: m.state_seq,
            target_seq: m.target_seq,
            faults: m.faults,
            flags: m.flags,
            speed: m.speed,
            scale: m.scale,
            gain: m.gain,
            phase: &m.latent[..phases],
            amplitude: &m.latent[phases..latent],
            correction: &m.correction[..latent],
            desired: &m.desired[..obs],
            measured: &m.measured[..obs],
        };
        write(&mut out, tick, topic::TICK, m.seq, (r.log_time, r.publish_time), cdr(&msg)?)?;
    }
    out.finish().with_context(|| format!("cannot finish {}", path.display()))?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_joint_names_are_the_ur5e_models_with_the_drivers_suffix() {
        let robot = ur5e::model::Robot::ur5e();
        for (joint, name) in robot.joints.iter().zip(JOINT_NAMES) {
            assert_eq!(format!("{}_joint", joint.name), name);
        }
    }

    /// The CDR layout of a JointState by hand: the encapsulation header, the stamp, the
    /// frame id as a NUL-terminated string, then each sequence's count, with the doubles
    /// aligned to 8 bytes from the payload's start.
    #[test]
    fn a_joint_state_is_plain_little_endian_cdr() {
        let names = ["a"];
        let js = JointState {
            header: Header { stamp: Time { sec: 3, nanosec: 7 }, frame_id: "" },
            name: &names,
            position: &[1.5],
            velocity: &[],
            effort: &[],
        };
        let bytes = cdr(&js).unwrap();
        let mut want = vec![0, 1, 0, 0];
        want.extend(3i32.to_le_bytes());
        want.extend(7u32.to_le_bytes());
        want.extend(1u32.to_le_bytes()); // frame_id: length with its NUL
        want.extend([0, 0, 0, 0]); // "\0" and padding to 4
        want.extend(1u32.to_le_bytes()); // one name
        want.extend(2u32.to_le_bytes());
        want.extend(b"a\0");
        want.extend([0, 0]); // padding to 4
        want.extend(1u32.to_le_bytes()); // one position, already at a multiple of 8 (32)
        want.extend(1.5f64.to_le_bytes());
        want.extend(0u32.to_le_bytes());
        want.extend(0u32.to_le_bytes());
        assert_eq!(bytes, want);
    }
}
