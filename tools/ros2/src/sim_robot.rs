//! `isochron-ros2 sim-robot`: the UR5e simulator as a ROS 2 robot, presented as ros2_control
//! presents one, to stand in for a ROS 2 robot in front of `isochron-ros2 --robot`:
//! - its joints on `/joint_states` (as `joint_state_broadcaster` publishes them: reliable), at
//!   the simulator's state rate, stamped with its simulated clock, which it also publishes on
//!   `/clock` (as a simulator does for nodes with `use_sim_time`);
//! - its positions commanded on `/forward_position_controller/commands`
//!   (`std_msgs/msg/Float64MultiArray`), as the UR ROS 2 driver's `forward_position_controller`
//!   takes them. A position interface carries no velocity, so the servo's velocity reference is
//!   the commands' own difference over the control period, as a position-streaming hardware
//!   interface derives it;
//! - the simulator's disturbances (cuts, forces, shutdown) from `sim/command` over iceoryx2, as
//!   `ur5e-sim --rtde` takes them: what a test or the demo injects.
//!
//! No command for `ipc.target_timeout_s`: the servo holds where the arm is.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Result;
use ipc_types::{SimCommandKind, clock};
use isochron_record::ros2::JOINT_NAMES;
use isochron_record::ros2::msg::{Clock, Float64MultiArray, Header, JointState, Time};
use ros2_client::{MessageTypeName, QosProfile};
use ur5e::{DOF, JointVec};
use ur5e_sim::config::SimConfig;
use ur5e_sim::run::apply_command;
use ur5e_sim::sim::Sim;

use crate::graph::{BridgeOptions, publisher, reliable_qos, ros_node};
use crate::robot::{COMMANDS_OUT, JOINT_STATES_IN};

/// The simulated robot's node name.
pub const NODE_NAME: &str = "ur5e_sim_robot";

/// What the simulated robot did.
#[derive(Debug, Default, Clone)]
pub struct SimRobotSummary {
    pub sim_time: f64,
    pub states: u64,
    pub commands: u64,
    pub rejected_commands: u64,
    pub holds: u64,
}

impl std::fmt::Display for SimRobotSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "sim-robot: {:.1} s simulated, {} joint states, {} commands ({} rejected), {} holds",
            self.sim_time, self.states, self.commands, self.rejected_commands, self.holds
        )
    }
}

/// Runs the simulated robot in real time until `stop`, a `Shutdown` command, or
/// `cfg.ipc.duration_s` (0: no end).
pub fn run(cfg: &SimConfig, opts: &BridgeOptions, stop: &AtomicBool) -> Result<SimRobotSummary> {
    let mut node = ros_node(opts, NODE_NAME)?;
    let ns = &opts.namespace;
    let joint_states =
        publisher::<JointState>(&mut node, ns, JOINT_STATES_IN, ("sensor_msgs", "JointState"), reliable_qos(10))?;
    let clock_pub =
        publisher::<Clock>(&mut node, ns, "/clock", ("rosgraph_msgs", "Clock"), QosProfile::subscription_default())?;
    let t = node.create_topic(
        &crate::topic_name(ns, COMMANDS_OUT)?,
        MessageTypeName::new("std_msgs", "Float64MultiArray"),
        &reliable_qos(10),
    )?;
    let commands = node.create_subscription::<Float64MultiArray>(&t, None)?;
    let ipc = ipc_types::ports::Node::new(&format!("isochron-ros2-sim-robot-{}", std::process::id()))?;
    let sim_commands = ipc.sim_commands()?.subscriber()?;

    let period = cfg.ipc.control_period_s;
    let mut sim = Sim::new(cfg, 0);
    let dt_ns = (sim.dt * 1e9).round() as u64;
    let timeout_ns = (cfg.ipc.target_timeout_s * 1e9) as u64;
    let state_every = ((cfg.physics.rate_hz / cfg.ipc.state_rate_hz).round() as u64).max(1);
    let names: Vec<String> = JOINT_NAMES.iter().map(|n| n.to_string()).collect();
    let mut s = SimRobotSummary::default();
    let (mut steps, mut last_command, mut last_command_ns, mut holding) = (0u64, None::<JointVec>, 0u64, false);
    let mut next = clock::now_ns();
    let done = |sim: &Sim| cfg.ipc.duration_s > 0.0 && sim.t >= cfg.ipc.duration_s - 1e-9;
    'run: while !stop.load(Ordering::Relaxed) && !done(&sim) {
        while let Some(c) = sim_commands.receive()? {
            if !c.is_valid() {
                continue;
            }
            if c.kind() == Ok(SimCommandKind::Shutdown) {
                break 'run;
            }
            apply_command(&mut sim, &c);
        }
        let now = clock::now_ns();
        while let Some((c, _)) = commands.take()? {
            if c.data.len() != DOF || !c.data.iter().all(|v| v.is_finite()) {
                s.rejected_commands += 1;
                continue;
            }
            let q = JointVec::from_column_slice(&c.data);
            let qd = last_command.map(|p| (q - p) / period).unwrap_or_else(JointVec::zeros);
            sim.offer_target(q, qd);
            (last_command, last_command_ns, holding) = (Some(q), now, false);
            s.commands += 1;
        }
        if !holding && last_command.is_some() && now.saturating_sub(last_command_ns) > timeout_ns {
            sim.hold();
            (holding, last_command) = (true, None);
            s.holds += 1;
        }
        sim.step();
        steps += 1;
        if steps % state_every == 0 {
            let stamp = Time::of_seconds(sim.t);
            let js = JointState {
                header: Header::at(stamp),
                name: names.clone(),
                position: sim.q.as_slice().to_vec(),
                velocity: sim.qd.as_slice().to_vec(),
                effort: sim.tau.as_slice().to_vec(),
            };
            // A reader without room is the reader's loss, as on a robot's driver.
            if joint_states.publish(js).is_ok() {
                s.states += 1;
            }
            // The same: `/clock` is the reader's loss, as `/joint_states` above.
            let _ = clock_pub.publish(Clock { clock: stamp });
        }
        next += dt_ns;
        let now = clock::now_ns();
        if now > next + 10 * dt_ns {
            next = now;
        }
        clock::sleep_until(next);
    }
    s.sim_time = sim.t;
    // Let the last samples leave before the node goes.
    std::thread::sleep(Duration::from_millis(20));
    Ok(s)
}
