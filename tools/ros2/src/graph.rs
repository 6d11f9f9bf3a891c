//! Joining the ROS 2 graph: the options, the node, the QoS profiles and the publishers that
//! every side of the bridge (isochrond's services out, a ROS 2 robot in, the simulated robot)
//! opens its topics with.

use anyhow::{Context as _, Result};
use ros2_client::ServiceMapping;
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{Context, ContextOptions, MessageTypeName, Node, NodeName, NodeOptions, Publisher, QosProfile};

/// How the bridge joins the ROS 2 graph.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    /// The ROS 2 namespace of the node and its topics ("/": `/joint_states`, `/isochron/…`).
    pub namespace: String,
    /// The ROS 2 domain (`ROS_DOMAIN_ID`).
    pub domain_id: u16,
    /// How services map onto DDS topics (the RMW's).
    pub service_mapping: ServiceMapping,
    /// Stamp with the simulator's clock and publish `/clock`, for nodes with `use_sim_time`.
    pub use_sim_time: bool,
}

/// ROS 2's sensor-data QoS (`rclcpp::SensorDataQoS`): best effort, the last 5.
pub fn sensor_qos() -> QosProfile {
    QosProfile::subscription_default().history(History::KeepLast { depth: 5 })
}

/// Reliable, volatile, the last `depth`; a full send window fails the write instead of waiting.
pub fn reliable_qos(depth: usize) -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Fail)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth })
}

/// A ROS 2 node named `name` in the options' domain and namespace.
pub fn ros_node(opts: &BridgeOptions, name: &str) -> Result<Node> {
    let ctx = Context::with_options(ContextOptions::new().domain_id(opts.domain_id))
        .with_context(|| format!("cannot join ROS 2 domain {}", opts.domain_id))?;
    let name = NodeName::new(&opts.namespace, name)
        .with_context(|| format!("'{}' is not a ROS 2 namespace", opts.namespace))?;
    Ok(ctx.new_node(name, NodeOptions::new())?)
}

/// A publisher of `T` on `namespace` + `topic` (an absolute name such as `/isochron/tick`).
pub fn publisher<T: serde::Serialize>(
    node: &mut Node,
    namespace: &str,
    topic: &str,
    type_name: (&str, &str),
    qos: QosProfile,
) -> Result<Publisher<T>> {
    let name = crate::topic_name(namespace, topic)?;
    let t = node.create_topic(&name, MessageTypeName::new(type_name.0, type_name.1), &qos)?;
    Ok(node.create_publisher(&t, None)?)
}
