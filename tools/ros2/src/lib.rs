//! `isochron-ros2`: isochron on a ROS 2 graph, over a pure-Rust ROS 2 client (`ros2-client` on
//! RustDDS), so that nothing of ROS needs to be installed to build, test or run it.
//!
//! Beside a running isochrond (the same iceoryx2 namespace) the bridge is one ROS 2 node,
//! `isochron_bridge`, that publishes
//!
//! | topic | type | QoS | from |
//! |---|---|---|---|
//! | `/joint_states` | `sensor_msgs/msg/JointState` | sensor data (best effort, last 5) | every robot state: q, q̇, τ |
//! | `/isochron/tool_pose` | `geometry_msgs/msg/PoseStamped` | sensor data | every robot state: the tool in `world` |
//! | `/isochron/joint_targets` | `sensor_msgs/msg/JointState` | reliable, last 10 | every PD target: q, q̇ |
//! | `/isochron/tick` | `isochron_msgs/msg/Tick` | reliable, last 50 | every controller tick: phase, speed, gain, faults, desired and measured |
//! | `/diagnostics` | `diagnostic_msgs/msg/DiagnosticArray` | reliable, last 10 | the controller's telemetry: lifecycle, faults, feedback, tempo, jitter percentiles |
//! | `/clock` | `rosgraph_msgs/msg/Clock` | best effort, last 1 | with `--use-sim-time`: the simulator's clock |
//!
//! and serves the operator's commands ([`commands::SERVICES`]) as ROS 2 services, each one
//! request to isochrond's command server: the same validation and the same refusals as
//! `isochronctl`. The messages are [`isochron_record::ros2::msg`], the ones a ROS 2 recording
//! holds; `isochron_msgs` (`tools/ros2/isochron_msgs`) is the ROS 2 interface package of the two
//! types that are isochron's own, for `ros2 topic echo` and `ros2 service call`.
//!
//! With `--robot` it also stands in for the robot: it takes a ROS 2 robot's `/joint_states`
//! (the UR ROS 2 driver's, or any ros2_control robot's) as isochrond's robot states, and forwards
//! isochrond's targets to a forward position controller ([`robot`]), and publishes neither
//! `/joint_states` (the robot's own) nor `/clock` (the robot keeps its own); `isochron-ros2 sim-robot`
//! is the simulator behind such a robot's interface ([`sim_robot`]), to try it without one.
//!
//! ROS 2 conventions followed: `ROS_DOMAIN_ID` picks the domain; the service mapping follows
//! `RMW_IMPLEMENTATION` (Fast DDS's for the default RMW, Cyclone DDS's for
//! `rmw_cyclonedds_cpp`); header stamps are ROS time (the senders' stamps on the Unix clock, or
//! with `--use-sim-time` the simulator's clock, also published on `/clock`).

pub mod bridge;
pub mod commands;
pub mod graph;
pub mod robot;
pub mod sim_robot;

use ros2_client::ServiceMapping;

/// The node's name on the ROS 2 graph.
pub const NODE_NAME: &str = "isochron_bridge";

/// The service mapping that ROS 2's RMW `rmw` (`$RMW_IMPLEMENTATION`) uses: Cyclone DDS's for
/// `rmw_cyclonedds_cpp`, the RPC-over-DDS "enhanced" one of Fast DDS (ROS 2's default RMW) and
/// Connext otherwise.
pub fn service_mapping_for(rmw: Option<&str>) -> ServiceMapping {
    match rmw {
        Some(r) if r.contains("cyclonedds") => ServiceMapping::Cyclone,
        _ => ServiceMapping::Enhanced,
    }
}

/// The ROS 2 domain of `$ROS_DOMAIN_ID` (0 when unset); an error names a value that is no
/// domain.
pub fn domain_id_from(value: Option<&str>) -> anyhow::Result<u16> {
    match value.map(str::trim) {
        None | Some("") => Ok(0),
        Some(v) => ipc_types::cli::ros_domain_id(v).map_err(|e| anyhow::anyhow!("ROS_DOMAIN_ID={v}: {e}")),
    }
}

/// `ns` joined with `rest` as a ROS 2 namespace ("/" + "isochron" → "/isochron").
pub fn join_namespace(ns: &str, rest: &str) -> String {
    let ns = ns.trim_end_matches('/');
    if rest.is_empty() { if ns.is_empty() { "/".into() } else { ns.into() } } else { format!("{ns}/{rest}") }
}

/// The ROS 2 name of `topic` (an absolute name such as `/isochron/tick`) under `namespace`
/// ("/" leaves it as it is).
pub fn topic_name(namespace: &str, topic: &str) -> anyhow::Result<ros2_client::Name> {
    let (dir, base) = topic.rsplit_once('/').unwrap_or(("", topic));
    let ns = join_namespace(namespace, dir.trim_start_matches('/'));
    ros2_client::Name::new(&ns, base).map_err(|e| anyhow::anyhow!("topic name {ns}/{base}: {e:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rmw_picks_the_service_mapping() {
        assert_eq!(service_mapping_for(Some("rmw_cyclonedds_cpp")), ServiceMapping::Cyclone);
        assert_eq!(service_mapping_for(Some("rmw_fastrtps_cpp")), ServiceMapping::Enhanced);
        assert_eq!(service_mapping_for(None), ServiceMapping::Enhanced);
    }

    #[test]
    fn ros_domain_id_is_read_as_ros_reads_it() {
        assert_eq!(domain_id_from(None).unwrap(), 0);
        assert_eq!(domain_id_from(Some("7")).unwrap(), 7);
        let err = domain_id_from(Some("300")).unwrap_err().to_string();
        assert!(err.contains("ROS_DOMAIN_ID=300") && err.contains("0 to 232"), "{err}");
        assert!(domain_id_from(Some("x")).is_err());
    }

    #[test]
    fn namespaces_join_without_double_slashes() {
        assert_eq!(join_namespace("/", "isochron"), "/isochron");
        assert_eq!(join_namespace("/robot1", "isochron"), "/robot1/isochron");
        assert_eq!(join_namespace("/", ""), "/");
        assert_eq!(join_namespace("/robot1/", ""), "/robot1");
        assert!(topic_name("/", "/forward_position_controller/commands").is_ok());
        assert!(topic_name("/robot1", "/joint_states").is_ok());
    }
}
