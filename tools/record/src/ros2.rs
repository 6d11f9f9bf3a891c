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
use std::path::Path;

use anyhow::{Context, Result, bail};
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

/// `isochron_msgs/msg/Tick`: one tick of isochrond's loop (`ipc_types::TickRecord`), as the ROS 2
/// interface package `tools/ros2/isochron_msgs` defines it.
pub const TICK_MSG: &str = include_str!("../../ros2/isochron_msgs/msg/Tick.msg");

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

pub use msg::Time;
use msg::{JointState, PoseStamped, Tick};

/// The ROS 2 messages isochron writes (to recordings and, through `isochron-ros2`, to a ROS 2
/// graph): plain structs whose serde form is their CDR layout, field for field.
// The fields are the ROS 2 messages' own, named and ordered as their definitions.
#[allow(missing_docs)]
pub mod msg {
    use ipc_types::{PdTarget, RobotState, TickRecord};
    use serde::{Deserialize, Serialize};

    /// `builtin_interfaces/msg/Time`.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
    pub struct Time {
        pub sec: i32,
        pub nanosec: u32,
    }

    impl Time {
        /// A Unix time in nanoseconds.
        pub fn of_unix_ns(ns: u64) -> Self {
            Self { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 }
        }

        /// A time in seconds (a simulated clock), rounded to the nanosecond.
        pub fn of_seconds(s: f64) -> Self {
            Self::of_unix_ns((s.max(0.0) * 1e9).round() as u64)
        }
    }

    /// `std_msgs/msg/Header`.
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    pub struct Header {
        pub stamp: Time,
        pub frame_id: String,
    }

    impl Header {
        /// A header of no frame.
        pub fn at(stamp: Time) -> Self {
            Self { stamp, frame_id: String::new() }
        }
    }

    fn joint_names() -> Vec<String> {
        super::JOINT_NAMES.iter().map(|n| n.to_string()).collect()
    }

    /// `sensor_msgs/msg/JointState`.
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    pub struct JointState {
        pub header: Header,
        pub name: Vec<String>,
        pub position: Vec<f64>,
        pub velocity: Vec<f64>,
        pub effort: Vec<f64>,
    }

    impl JointState {
        /// A robot state's joints: q (rad), q̇ (rad/s), τ (N m).
        pub fn of_state(s: &RobotState, stamp: Time) -> Self {
            Self {
                header: Header::at(stamp),
                name: joint_names(),
                position: s.q.to_vec(),
                velocity: s.qd.to_vec(),
                effort: s.tau.to_vec(),
            }
        }

        /// A PD target's joints: q (rad), q̇ (rad/s), no effort.
        pub fn of_target(t: &PdTarget, stamp: Time) -> Self {
            Self {
                header: Header::at(stamp),
                name: joint_names(),
                position: t.q.to_vec(),
                velocity: t.qd.to_vec(),
                effort: Vec::new(),
            }
        }
    }

    /// `geometry_msgs/msg/PoseStamped` (`Pose`'s `Point` and `Quaternion` as arrays: the same
    /// CDR bytes).
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    pub struct PoseStamped {
        pub header: Header,
        pub position: [f64; 3],
        /// x, y, z, w.
        pub orientation: [f64; 4],
    }

    impl PoseStamped {
        /// A robot state's tool in [`super::WORLD_FRAME`].
        pub fn of_state(s: &RobotState, stamp: Time) -> Self {
            let [w, x, y, z] = s.tool_quat;
            Self {
                header: Header { stamp, frame_id: super::WORLD_FRAME.into() },
                position: s.tool_pos,
                orientation: [x, y, z, w],
            }
        }
    }

    /// `isochron_msgs/msg/Tick` ([`super::TICK_MSG`]).
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    pub struct Tick {
        pub header: Header,
        pub seq: u64,
        pub state_seq: u64,
        pub target_seq: u64,
        pub faults: u32,
        pub flags: u32,
        pub speed: f64,
        pub scale: f64,
        pub gain: f64,
        pub phase: Vec<f64>,
        pub amplitude: Vec<f64>,
        pub correction: Vec<f64>,
        pub desired: Vec<f64>,
        pub measured: Vec<f64>,
    }

    impl Tick {
        /// A tick record, its arrays cut to the model's sizes.
        pub fn of_record(m: &TickRecord, stamp: Time) -> Self {
            let latent = (m.latent_dim as usize).min(m.latent.len());
            let obs = (m.obs_dim as usize).min(m.desired.len());
            let phases = (m.phases as usize).min(latent);
            Self {
                header: Header::at(stamp),
                seq: m.seq,
                state_seq: m.state_seq,
                target_seq: m.target_seq,
                faults: m.faults,
                flags: m.flags,
                speed: m.speed,
                scale: m.scale,
                gain: m.gain,
                phase: m.latent[..phases].to_vec(),
                amplitude: m.latent[phases..latent].to_vec(),
                correction: m.correction[..latent].to_vec(),
                desired: m.desired[..obs].to_vec(),
                measured: m.measured[..obs].to_vec(),
            }
        }
    }

    /// `std_msgs/msg/MultiArrayDimension`.
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    pub struct MultiArrayDimension {
        pub label: String,
        pub size: u32,
        pub stride: u32,
    }

    /// `std_msgs/msg/Float64MultiArray`: what ros2_control's `forward_position_controller` takes.
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    pub struct Float64MultiArray {
        pub dim: Vec<MultiArrayDimension>,
        pub data_offset: u32,
        pub data: Vec<f64>,
    }

    impl Float64MultiArray {
        /// A flat array (no layout, as the forward controllers read it).
        pub fn of(data: &[f64]) -> Self {
            Self { dim: Vec::new(), data_offset: 0, data: data.to_vec() }
        }
    }

    /// `diagnostic_msgs/msg/KeyValue`.
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    pub struct KeyValue {
        pub key: String,
        pub value: String,
    }

    /// `diagnostic_msgs/msg/DiagnosticStatus` (`level`: 0 OK, 1 WARN, 2 ERROR, 3 STALE).
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    pub struct DiagnosticStatus {
        pub level: u8,
        pub name: String,
        pub message: String,
        pub hardware_id: String,
        pub values: Vec<KeyValue>,
    }

    /// `diagnostic_msgs/msg/DiagnosticArray`.
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    pub struct DiagnosticArray {
        pub header: Header,
        pub status: Vec<DiagnosticStatus>,
    }

    /// `rosgraph_msgs/msg/Clock`.
    #[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
    pub struct Clock {
        pub clock: Time,
    }
}

/// A message's CDR bytes: the encapsulation header of little-endian plain CDR, then the
/// payload (aligned from its own start, as ROS 2's rmw writes it).
pub fn cdr<T: Serialize>(msg: &T) -> Result<Vec<u8>> {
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
    let mut out = crate::create_mcap(path, "ros2")?;
    let mut channel = |topic: &str, type_name: &str| -> Result<u16> {
        let id = out.add_schema(type_name, "ros2msg", schema(type_name).as_bytes())?;
        Ok(out.add_channel(id, topic, "cdr", &BTreeMap::new())?)
    };
    let joint_states = channel(topic::JOINT_STATES, "sensor_msgs/msg/JointState")?;
    let tool_pose = channel(topic::TOOL_POSE, "geometry_msgs/msg/PoseStamped")?;
    let joint_targets = channel(topic::JOINT_TARGETS, "sensor_msgs/msg/JointState")?;
    let tick_channel = channel(topic::TICK, "isochron_msgs/msg/Tick")?;
    let mut summary = Ros2Summary::default();
    let mut write =
        |out: &mut mcap::Writer<_>, channel: u16, topic: &'static str, seq: u64, times: (u64, u64), data: Vec<u8>| {
            let header =
                MessageHeader { channel_id: channel, sequence: seq as u32, log_time: times.0, publish_time: times.1 };
            *summary.messages.entry(topic).or_default() += 1;
            out.write_to_known_channel(&header, &data).with_context(|| format!("cannot write to {}", path.display()))
        };

    for s in rec.states() {
        let (state, times) = (s.msg, (s.log_time, s.publish_time));
        let stamp = Time::of_unix_ns(s.publish_time);
        write(
            &mut out,
            joint_states,
            topic::JOINT_STATES,
            state.seq,
            times,
            cdr(&JointState::of_state(&state, stamp))?,
        )?;
        write(&mut out, tool_pose, topic::TOOL_POSE, state.seq, times, cdr(&PoseStamped::of_state(&state, stamp))?)?;
    }
    for t in rec.targets() {
        let (target, times) = (t.msg, (t.log_time, t.publish_time));
        let js = JointState::of_target(&target, Time::of_unix_ns(t.publish_time));
        write(&mut out, joint_targets, topic::JOINT_TARGETS, target.seq, times, cdr(&js)?)?;
    }
    for r in rec.ticks() {
        let (record, times) = (&r.msg, (r.log_time, r.publish_time));
        let tick = Tick::of_record(record, Time::of_unix_ns(r.publish_time));
        write(&mut out, tick_channel, topic::TICK, record.seq, times, cdr(&tick)?)?;
    }
    crate::finish_mcap(out, path)?;
    Ok(summary)
}

/// One `/joint_states` message of a ROS 2 bag: its stamp and the UR joints in [`JOINT_NAMES`]'
/// order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSample {
    /// The header stamp, ns (the robot driver's clock).
    pub stamp_ns: i64,
    /// Joint positions, rad.
    pub q: [f64; DOF],
    /// Joint velocities, rad/s, where the message has them.
    pub qd: Option<[f64; DOF]>,
}

/// How to make a bag this reads, for its errors.
const BAG_FIX: &str = "record the arm driver's joint states with `ros2 bag record -s mcap /joint_states`, or export an \
     isochron recording with `isochronctl export REC --ros2 BAG.mcap`";

/// The `/joint_states` of a ROS 2 bag in MCAP (the `.mcap` file, or the bag's directory holding
/// one), in order, each message's joints put in [`JOINT_NAMES`]' order by name (a driver may
/// publish them in any order, and prefix them, as `ur5e_shoulder_pan_joint`). A file that is
/// no such bag, a message that is no `sensor_msgs/msg/JointState`, or one without the UR's six
/// joints is an error naming the file and what to record instead.
pub fn read_joint_states(path: &Path) -> Result<Vec<JointSample>> {
    let file = bag_file(path)?;
    let bytes = std::fs::read(&file).with_context(|| format!("cannot read {}", file.display()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        bail!("{} is not an MCAP file; {BAG_FIX}", file.display());
    }
    let stream = mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{} is not an MCAP file; {BAG_FIX}", file.display()))?;
    let mut samples = Vec::new();
    for (k, m) in stream.enumerate() {
        let m = m.with_context(|| {
            format!(
                "{}: a damaged record (a bag cut mid-write?); `isochronctl recover` keeps every whole one",
                file.display()
            )
        })?;
        if m.channel.topic != topic::JOINT_STATES {
            continue;
        }
        let schema = m.channel.schema.as_ref().map(|s| s.name.as_str());
        if m.channel.message_encoding != "cdr" || schema != Some("sensor_msgs/msg/JointState") {
            bail!(
                "{}: {} is {} in {:?}, not sensor_msgs/msg/JointState in CDR; {BAG_FIX}",
                file.display(),
                topic::JOINT_STATES,
                schema.unwrap_or("schemaless"),
                m.channel.message_encoding
            );
        }
        let js = decode_joint_state(&m.data).with_context(|| {
            format!("{}: /joint_states message {k} is not a sensor_msgs/msg/JointState", file.display())
        })?;
        samples.push(ur_joints(&js).with_context(|| format!("{}: /joint_states message {k}", file.display()))?);
    }
    if samples.is_empty() {
        bail!("{}: no {} messages in it; {BAG_FIX}", file.display(), topic::JOINT_STATES);
    }
    Ok(samples)
}

/// The bag's `.mcap`: `path` itself, or the one file of a bag directory (`ros2 bag record`
/// writes `metadata.yaml` beside it).
fn bag_file(path: &Path) -> Result<std::path::PathBuf> {
    if !path.is_dir() {
        return Ok(path.to_path_buf());
    }
    let mut files: Vec<_> = std::fs::read_dir(path)
        .with_context(|| format!("cannot read the bag directory {}", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    match files.len() {
        1 => Ok(files.remove(0)),
        0 => bail!("{}: a directory without an .mcap file; {BAG_FIX}", path.display()),
        n => bail!("{}: {n} .mcap files in the bag directory; name the one to read", path.display()),
    }
}

/// A JointState's CDR bytes after their encapsulation header (little- or big-endian plain CDR).
fn decode_joint_state(data: &[u8]) -> Result<JointState> {
    let (head, body) = data.split_at_checked(4).context("shorter than the CDR encapsulation header")?;
    let (js, _) = match head[..2] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<JointState, LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<JointState, byteorder::BigEndian>(body),
        _ => bail!("encapsulation {:02x}{:02x} is not plain CDR", head[0], head[1]),
    }
    .context("CDR decoding")?;
    Ok(js)
}

/// The UR's six joints of `js` by name, in [`JOINT_NAMES`]' order.
fn ur_joints(js: &JointState) -> Result<JointSample> {
    if js.position.len() != js.name.len() || !(js.velocity.is_empty() || js.velocity.len() == js.name.len()) {
        bail!(
            "{} names, {} positions and {} velocities: a JointState lists one of each per joint",
            js.name.len(),
            js.position.len(),
            js.velocity.len()
        );
    }
    let mut q = [0.0; DOF];
    let mut qd = [0.0; DOF];
    let mut missing = Vec::new();
    for (j, want) in JOINT_NAMES.iter().enumerate() {
        match js.name.iter().position(|n| n == want || n.ends_with(&format!("_{want}"))) {
            Some(i) => {
                q[j] = js.position[i];
                qd[j] = js.velocity.get(i).copied().unwrap_or(f64::NAN);
            }
            None => missing.push(*want),
        }
    }
    if !missing.is_empty() {
        bail!(
            "lacks the UR joints {} (it names {}); record the UR driver's joint states, whose joints are {}",
            missing.join(", "),
            if js.name.is_empty() { "none".to_string() } else { js.name.join(", ") },
            JOINT_NAMES.join(", ")
        );
    }
    let stamp_ns = js.header.stamp.sec as i64 * 1_000_000_000 + js.header.stamp.nanosec as i64;
    Ok(JointSample { stamp_ns, q, qd: (!js.velocity.is_empty()).then_some(qd) })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bag of `/joint_states` in the layout `ros2 bag record -s mcap` writes: one CDR
    /// channel with its `ros2msg` schema.
    fn bag(path: &Path, type_name: &str, messages: &[JointState]) {
        let mut out = crate::create_mcap(path, "ros2").unwrap();
        let id = out.add_schema(type_name, "ros2msg", schema("sensor_msgs/msg/JointState").as_bytes()).unwrap();
        let channel = out.add_channel(id, topic::JOINT_STATES, "cdr", &BTreeMap::new()).unwrap();
        for (k, js) in messages.iter().enumerate() {
            let header = MessageHeader { channel_id: channel, sequence: k as u32, log_time: k as u64, publish_time: 0 };
            out.write_to_known_channel(&header, &cdr(js).unwrap()).unwrap();
        }
        crate::finish_mcap(out, path).unwrap();
    }

    fn joint_state(sec: i32, names: &[&str], q: &[f64]) -> JointState {
        JointState {
            header: msg::Header::at(Time { sec, nanosec: 500 }),
            name: names.iter().map(|n| n.to_string()).collect(),
            position: q.to_vec(),
            ..Default::default()
        }
    }

    /// A driver's joints in its own order and with a prefix come back in the UR's order; a
    /// bag's directory reads as its one file.
    #[test]
    fn a_bags_joint_states_are_read_by_name_in_the_urs_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("take_0.mcap");
        let mut names: Vec<String> = JOINT_NAMES.iter().map(|n| format!("ur5e_{n}")).collect();
        names.reverse();
        names.push("gripper_finger_joint".into());
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        bag(
            &path,
            "sensor_msgs/msg/JointState",
            &[
                joint_state(7, &names, &[6.0, 5.0, 4.0, 3.0, 2.0, 1.0, 0.5]),
                joint_state(8, &names, &[6.5, 5.0, 4.0, 3.0, 2.0, 1.5, 0.5]),
            ],
        );
        let read = read_joint_states(dir.path()).unwrap();
        assert_eq!(read.len(), 2);
        assert_eq!(read[0].q, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(read[1].q, [1.5, 2.0, 3.0, 4.0, 5.0, 6.5]);
        assert_eq!((read[0].stamp_ns, read[0].qd), (7_000_000_500, None));
    }

    /// Whatever is wrong, the error names the file, what is missing and what to record.
    #[test]
    fn a_bag_without_the_ur_joints_or_of_another_type_is_refused_with_the_fix() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("b.mcap");
        let err = |p: &Path| format!("{:#}", read_joint_states(p).unwrap_err());
        bag(&path, "sensor_msgs/msg/JointState", &[joint_state(1, &JOINT_NAMES[..5], &[0.0; 5])]);
        let e = err(&path);
        assert!(
            e.contains("b.mcap") && e.contains("lacks the UR joints wrist_3_joint") && e.contains("message 0"),
            "{e}"
        );
        bag(&path, "sensor_msgs/msg/JointState", &[joint_state(1, &JOINT_NAMES, &[0.0; 5])]);
        assert!(err(&path).contains("6 names, 5 positions"), "{}", err(&path));
        bag(&path, "trajectory_msgs/msg/JointTrajectory", &[joint_state(1, &JOINT_NAMES, &[0.0; 6])]);
        assert!(err(&path).contains("not sensor_msgs/msg/JointState") && err(&path).contains("ros2 bag record"));
        bag(&path, "sensor_msgs/msg/JointState", &[]);
        assert!(err(&path).contains("no /joint_states messages"), "{}", err(&path));
        std::fs::write(&path, b"not a bag").unwrap();
        assert!(err(&path).contains("is not an MCAP file"), "{}", err(&path));
        let empty = tempfile::tempdir().unwrap();
        assert!(err(empty.path()).contains("without an .mcap file"), "{}", err(empty.path()));
    }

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
        let js = JointState {
            header: msg::Header::at(Time { sec: 3, nanosec: 7 }),
            name: vec!["a".into()],
            position: vec![1.5],
            ..Default::default()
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
