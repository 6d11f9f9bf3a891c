//! `--robot`: a ROS 2 robot as isochrond's robot. Its `sensor_msgs/msg/JointState`s become
//! [`RobotState`]s on `robot/state` (the tool by forward kinematics of the UR5e model), and
//! isochrond's [`PdTarget`]s go to a forward position controller as
//! `std_msgs/msg/Float64MultiArray`, the streaming interface the UR ROS 2 driver offers
//! (`forward_position_controller`). To isochrond the bridge is then the robot, as the
//! simulator or the RTDE bridge is, and claims the robot's place in the namespace.
//!
//! Safety, on top of the daemon's own rules:
//! - no joint state for [`RobotOptions::state_timeout`]: no target is forwarded (the robot's
//!   controller keeps the last one, which was near where the robot was), and isochrond sees
//!   its states stop, so it holds;
//! - a target is clamped to within [`RobotOptions::max_lead_rad`] of the measured joints, and one
//!   outside the model's joint ranges or not finite is dropped;
//! - a joint state that lacks one of the six joints, or holds a value that is not finite, is
//!   dropped and counted, never passed on.

use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use ipc_types::ports::{IpcError, Node as IpcNode, Receiver, Sender};
use ipc_types::{DOF, PdTarget, RobotState, clock};
use isochron_record::ros2::JOINT_NAMES;
use isochron_record::ros2::msg::{Float64MultiArray, JointState};
use ros2_client::{MessageTypeName, Node, Publisher, Subscription};

use crate::graph::{reliable_qos, sensor_qos};

/// The robot's joint states, as ros2_control's `joint_state_broadcaster` publishes them.
pub const JOINT_STATES_IN: &str = "/joint_states";
/// The UR ROS 2 driver's streaming position controller.
pub const COMMANDS_OUT: &str = "/forward_position_controller/commands";

/// How the bridge drives a ROS 2 robot.
#[derive(Debug, Clone)]
pub struct RobotOptions {
    /// The topic of the robot's joint states.
    pub joint_states: String,
    /// The forward position controller's command topic.
    pub commands: String,
    /// No joint state for this long: forward no target.
    pub state_timeout: Duration,
    /// The most a forwarded target leads the measured joints, rad.
    pub max_lead_rad: f64,
}

impl RobotOptions {
    /// Checks the options; errors name the option.
    pub fn validate(&self) -> Result<()> {
        if !(self.max_lead_rad.is_finite() && self.max_lead_rad > 0.0 && self.max_lead_rad <= 1.0) {
            bail!("--robot-max-lead must be in (0, 1] rad, got {}", self.max_lead_rad);
        }
        if self.state_timeout.is_zero() || self.state_timeout > Duration::from_secs(1) {
            bail!("--robot-state-timeout must be in (0, 1] s, got {:?}", self.state_timeout);
        }
        for (opt, t) in [("--robot-joint-states", &self.joint_states), ("--robot-commands", &self.commands)] {
            if !t.starts_with('/') || t.ends_with('/') {
                bail!("{opt} must be an absolute ROS 2 topic name such as /joint_states, got '{t}'");
            }
        }
        if self.joint_states == self.commands {
            bail!("--robot-joint-states and --robot-commands name the same topic");
        }
        Ok(())
    }
}

/// What the robot side did.
#[derive(Debug, Default, Clone)]
pub struct RobotSummary {
    /// Joint states passed on as robot states.
    pub states: u64,
    /// Joint states dropped (a joint missing, a value not finite).
    pub bad_states: u64,
    /// Targets forwarded to the robot.
    pub targets: u64,
    /// Of those, targets clamped to the measured joints ± the lead.
    pub clamped: u64,
    /// Targets not forwarded: no recent joint state, or out of the joint ranges.
    pub withheld: u64,
}

impl std::fmt::Display for RobotSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "robot: {} joint states in ({} dropped), {} targets out ({} clamped, {} withheld)",
            self.states, self.bad_states, self.targets, self.clamped, self.withheld
        )
    }
}

/// The six joints of `js` in the model's order, found by name (a tf prefix such as `ur_` is
/// allowed), with velocities and efforts where the message has them.
pub fn joints_of(js: &JointState) -> Option<([f64; DOF], [f64; DOF], [f64; DOF])> {
    let (mut q, mut qd, mut tau) = ([0.0; DOF], [0.0; DOF], [0.0; DOF]);
    for (i, want) in JOINT_NAMES.iter().enumerate() {
        let k = js.name.iter().position(|n| n == want || n.ends_with(&format!("_{want}")))?;
        q[i] = *js.position.get(k)?;
        qd[i] = js.velocity.get(k).copied().unwrap_or(0.0);
        tau[i] = js.effort.get(k).copied().unwrap_or(0.0);
    }
    [q, qd, tau].iter().flatten().all(|v| v.is_finite()).then_some((q, qd, tau))
}

/// A robot state from measured joints: the tool site by forward kinematics.
pub fn robot_state(
    q: [f64; DOF],
    qd: [f64; DOF],
    tau: [f64; DOF],
    seq: u64,
    ros_time_s: f64,
    target_seq: u64,
) -> RobotState {
    let (tool_pos, tool_quat, tool_vel) =
        ur5e::kinematics::tool_motion(&ur5e::JointVec::from(q), &ur5e::JointVec::from(qd));
    RobotState {
        seq,
        stamp_ns: clock::now_ns(),
        sim_time: ros_time_s,
        q,
        qd,
        tau,
        tool_pos,
        tool_quat,
        tool_vel,
        target_seq,
        ..RobotState::default()
    }
}

/// A target's joints clamped to `measured` ± `max_lead`, and whether any was clamped; None for
/// a target that is not finite or leaves the model's joint ranges.
pub fn bounded_target(t: &PdTarget, measured: &[f64; DOF], max_lead: f64) -> Option<([f64; DOF], bool)> {
    if !t.is_valid() {
        return None;
    }
    let mut clamped = false;
    let mut q = [0.0; DOF];
    for i in 0..DOF {
        let (lo, hi) = ur5e::UR5E.joints[i].range;
        if !(lo..=hi).contains(&t.q[i]) {
            return None;
        }
        q[i] = t.q[i].clamp(measured[i] - max_lead, measured[i] + max_lead);
        clamped |= q[i] != t.q[i];
    }
    Some((q, clamped))
}

/// The robot side's ports, made on the bridge's node.
pub struct RobotSide {
    opts: RobotOptions,
    joint_states: Subscription<JointState>,
    commands: Publisher<Float64MultiArray>,
}

impl RobotSide {
    /// The subscription and the publisher (absolute topic names, as a robot's driver has them).
    pub fn create(node: &mut Node, opts: RobotOptions) -> Result<Self> {
        opts.validate()?;
        let t = node.create_topic(
            &crate::topic_name("/", &opts.joint_states)?,
            MessageTypeName::new("sensor_msgs", "JointState"),
            &sensor_qos(),
        )?;
        let joint_states = node.create_subscription(&t, None)?;
        let t = node.create_topic(
            &crate::topic_name("/", &opts.commands)?,
            MessageTypeName::new("std_msgs", "Float64MultiArray"),
            &reliable_qos(1),
        )?;
        let commands = node.create_publisher(&t, None)?;
        Ok(Self { opts, joint_states, commands })
    }

    /// Runs on a thread of its own until `stop`. The robot's place in the namespace is claimed
    /// first (iceoryx2's ports stay on the thread that made them), so a second robot is refused
    /// here, before anything moves.
    pub fn spawn(
        self,
        stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    ) -> Result<std::thread::JoinHandle<Result<RobotSummary>>> {
        let (claimed, claim) = std::sync::mpsc::sync_channel::<Result<(), IpcError>>(1);
        let handle = std::thread::Builder::new().name("ros2-robot".into()).spawn(move || {
            let ports = (|| {
                let node = IpcNode::new(&format!("isochron-ros2-robot-{}", std::process::id()))?;
                let states = node.robot_state()?.sender()?;
                let targets = node.pd_target()?.receiver()?;
                Ok::<_, IpcError>((node, states, targets))
            })();
            match ports {
                // `claim` below waits on the other end until it hears.
                Ok((_node, states, targets)) => {
                    let _ = claimed.send(Ok(()));
                    self.run(&states, &targets, &stop)
                }
                Err(e) => {
                    let _ = claimed.send(Err(e));
                    Ok(RobotSummary::default())
                }
            }
        })?;
        match claim.recv() {
            Ok(Ok(())) => Ok(handle),
            Ok(Err(e)) => {
                // The thread ended on the error returned here; its summary is empty.
                let _ = handle.join();
                Err(e.into())
            }
            Err(_) => Err(anyhow::anyhow!("the robot side's thread ended before it claimed the robot")),
        }
    }

    fn run(
        &self,
        states: &Sender<RobotState>,
        targets: &Receiver<PdTarget>,
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<RobotSummary> {
        let mut s = RobotSummary::default();
        let (mut seq, mut last_target) = (0u64, 0u64);
        let mut measured: Option<([f64; DOF], Instant)> = None;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            let mut idle = true;
            while let Some((js, _info)) = self.joint_states.take()? {
                idle = false;
                let Some((q, qd, tau)) = joints_of(&js) else {
                    s.bad_states += 1;
                    continue;
                };
                seq += 1;
                let stamp = js.header.stamp;
                let ros_time = stamp.sec as f64 + stamp.nanosec as f64 * 1e-9;
                states.send(robot_state(q, qd, tau, seq, ros_time, last_target))?;
                measured = Some((q, Instant::now()));
                s.states += 1;
            }
            if let Some(t) = targets.latest()?
                && t.seq != last_target
            {
                idle = false;
                last_target = t.seq;
                let fresh = measured.filter(|(_, at)| at.elapsed() <= self.opts.state_timeout);
                match fresh.and_then(|(m, _)| bounded_target(&t, &m, self.opts.max_lead_rad)) {
                    Some((q, clamped)) => {
                        match self.commands.publish(Float64MultiArray::of(&q)) {
                            Ok(()) => s.targets += 1,
                            Err(ros2_client::WriteError::WouldBlock { .. }) => s.withheld += 1,
                            Err(e) => bail!("cannot publish on {}: {e:?}", self.opts.commands),
                        }
                        s.clamped += clamped as u64;
                    }
                    None => s.withheld += 1,
                }
            }
            if idle {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joint_state(names: &[&str], q: &[f64]) -> JointState {
        JointState { name: names.iter().map(|n| n.to_string()).collect(), position: q.to_vec(), ..Default::default() }
    }

    #[test]
    fn joints_are_found_by_name_in_any_order_and_with_a_prefix() {
        // The UR driver's order, with a tf prefix.
        let names = [
            "ur_shoulder_lift_joint",
            "ur_elbow_joint",
            "ur_wrist_1_joint",
            "ur_wrist_2_joint",
            "ur_wrist_3_joint",
            "ur_shoulder_pan_joint",
        ];
        let (q, qd, _) = joints_of(&joint_state(&names, &[1.0, 2.0, 3.0, 4.0, 5.0, 0.5])).unwrap();
        assert_eq!(q, [0.5, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(qd, [0.0; DOF], "no velocities: zeros");
        assert!(joints_of(&joint_state(&names[..5], &[1.0; 5])).is_none(), "a joint missing");
        assert!(joints_of(&joint_state(&names, &[1.0, 2.0, f64::NAN, 4.0, 5.0, 0.5])).is_none());
        assert!(joints_of(&joint_state(&names, &[1.0; 3])).is_none(), "fewer positions than names");
    }

    #[test]
    fn targets_stay_near_the_measured_joints() {
        let measured = ur5e::HOME;
        let mut t = PdTarget {
            version: ipc_types::VERSION,
            flags: 0,
            seq: 1,
            stamp_ns: 0,
            state_seq: 0,
            handling_ns: 0,
            q: measured,
            qd: [0.0; DOF],
        };
        t.q[1] += 0.5;
        let (q, clamped) = bounded_target(&t, &measured, 0.2).unwrap();
        assert!(clamped && (q[1] - measured[1] - 0.2).abs() < 1e-12 && q[0] == measured[0]);
        t.q[1] = f64::NAN;
        assert!(bounded_target(&t, &measured, 0.2).is_none());
        t.q[1] = 100.0;
        assert!(bounded_target(&t, &measured, 0.2).is_none(), "outside the joint range");
    }

    #[test]
    fn the_tool_is_where_the_simulator_puts_it() {
        let q = ur5e::HOME;
        let s = robot_state(q, [0.0; DOF], [0.0; DOF], 1, 0.0, 0);
        let pose = ur5e::kinematics::tool_pose(&ur5e::JointVec::from(q));
        assert!((s.tool_pos[2] - pose.translation.vector.z).abs() < 1e-12);
        assert!(s.tool_vel.iter().all(|v| v.abs() < 1e-12));
    }

    #[test]
    fn options_name_what_is_wrong() {
        let ok = RobotOptions {
            joint_states: JOINT_STATES_IN.into(),
            commands: COMMANDS_OUT.into(),
            state_timeout: Duration::from_millis(100),
            max_lead_rad: 0.2,
        };
        assert!(ok.validate().is_ok());
        let e = RobotOptions { max_lead_rad: 2.0, ..ok.clone() }.validate().unwrap_err().to_string();
        assert!(e.contains("--robot-max-lead"), "{e}");
        let e = RobotOptions { commands: "x".into(), ..ok }.validate().unwrap_err().to_string();
        assert!(e.contains("--robot-commands"), "{e}");
    }
}
