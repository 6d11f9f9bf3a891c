//! The operator's commands as ROS 2 services: each call is one request to isochrond's command
//! server, answered with its verdict, so a refused value changes nothing and reads as
//! `success: false` with the daemon's reason.
//!
//! The services run on their own thread: a daemon that takes its time to answer never delays
//! the robot's states on their way to `/joint_states`.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{Context as _, Result};
use ipc_types::ports::{ControlClient, Node as IpcNode};
use ipc_types::{ControlCommand, ControlKind};
use ros2_client::qos::History;
use ros2_client::{Message, Name, Node, QosProfile, Server, ServiceMapping, ServiceTypeName};
use serde::{Deserialize, Serialize};

/// How long a service call waits for isochrond's answer (as `isochronctl`'s default timeout).
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(2);

/// A service's ROS 2 type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SrvType {
    /// `std_srvs/srv/Trigger`: no argument.
    Trigger,
    /// `std_srvs/srv/SetBool`: on or off.
    SetBool,
    /// `isochron_msgs/srv/SetFloat64`: one value.
    SetFloat64,
}

impl SrvType {
    /// The ROS 2 type name.
    pub fn type_name(self) -> ServiceTypeName {
        match self {
            SrvType::Trigger => ServiceTypeName::new("std_srvs", "Trigger"),
            SrvType::SetBool => ServiceTypeName::new("std_srvs", "SetBool"),
            SrvType::SetFloat64 => ServiceTypeName::new("isochron_msgs", "SetFloat64"),
        }
    }
}

/// One service: its name under `<namespace>/isochron/`, its type, the command it sends, and what
/// its argument is. The names are `isochronctl`'s commands.
#[derive(Debug, Clone, Copy)]
pub struct ServiceSpec {
    pub name: &'static str,
    pub srv: SrvType,
    pub kind: ControlKind,
    pub argument: &'static str,
}

/// Every command the bridge serves.
pub const SERVICES: [ServiceSpec; 9] = [
    ServiceSpec { name: "start", srv: SrvType::Trigger, kind: ControlKind::Start, argument: "" },
    ServiceSpec { name: "hold", srv: SrvType::Trigger, kind: ControlKind::Hold, argument: "" },
    ServiceSpec { name: "calibrate", srv: SrvType::Trigger, kind: ControlKind::Calibrate, argument: "" },
    ServiceSpec { name: "feedback", srv: SrvType::SetBool, kind: ControlKind::Feedback, argument: "on or off" },
    ServiceSpec {
        name: "feedback_gain",
        srv: SrvType::SetFloat64,
        kind: ControlKind::FeedbackGain,
        argument: "g, 1/s",
    },
    ServiceSpec {
        name: "slow",
        srv: SrvType::SetFloat64,
        kind: ControlKind::SlowMotion,
        argument: "phase-speed factor",
    },
    ServiceSpec { name: "reshape", srv: SrvType::SetFloat64, kind: ControlKind::Reshape, argument: "motion scale" },
    ServiceSpec {
        name: "anomaly",
        srv: SrvType::SetFloat64,
        kind: ControlKind::Anomaly,
        argument: "cut, s (simulator)",
    },
    ServiceSpec {
        name: "noise",
        srv: SrvType::SetFloat64,
        kind: ControlKind::ForceNoise,
        argument: "σ, N (simulator)",
    },
];

/// `std_srvs/srv/Trigger`'s request (ROS 2 gives an empty message one byte).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct TriggerRequest {
    pub structure_needs_at_least_one_member: u8,
}
impl Message for TriggerRequest {}

/// `std_srvs/srv/SetBool`'s request.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct SetBoolRequest {
    pub data: bool,
}
impl Message for SetBoolRequest {}

/// `isochron_msgs/srv/SetFloat64`'s request.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct SetFloat64Request {
    pub data: f64,
}
impl Message for SetFloat64Request {}

/// The response of all three types: `bool success`, `string message`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    pub success: bool,
    pub message: String,
}
impl Message for Outcome {}

/// A served command.
enum CommandServer {
    Trigger(Server<TriggerRequest, Outcome>),
    SetBool(Server<SetBoolRequest, Outcome>),
    SetFloat64(Server<SetFloat64Request, Outcome>),
}

/// The services, moved to their thread by [`Commands::spawn`].
pub struct Commands {
    servers: Vec<(ServiceSpec, CommandServer)>,
}

/// ROS 2's default service QoS: reliable, volatile, the last 10.
fn service_qos() -> QosProfile {
    QosProfile::publisher_default().history(History::KeepLast { depth: 10 })
}

impl Commands {
    /// Creates every service of [`SERVICES`] under `<namespace>/isochron` on `node`.
    pub fn create(node: &mut Node, namespace: &str, mapping: ServiceMapping) -> Result<Self> {
        let ns = crate::join_namespace(namespace, "isochron");
        let mut servers = Vec::new();
        for spec in SERVICES {
            let name = Name::new(&ns, spec.name).with_context(|| format!("service name {ns}/{}", spec.name))?;
            let (q, t) = (service_qos(), spec.srv.type_name());
            let server = match spec.srv {
                SrvType::Trigger => CommandServer::Trigger(node.create_server(mapping, &name, &t, q.clone(), q)?),
                SrvType::SetBool => CommandServer::SetBool(node.create_server(mapping, &name, &t, q.clone(), q)?),
                SrvType::SetFloat64 => {
                    CommandServer::SetFloat64(node.create_server(mapping, &name, &t, q.clone(), q)?)
                }
            };
            servers.push((spec, server));
        }
        Ok(Self { servers })
    }

    /// Serves the calls on a thread of their own until `stop`; `calls` counts them.
    pub fn spawn(self, stop: Arc<AtomicBool>, calls: Arc<AtomicU64>) -> std::thread::JoinHandle<Result<()>> {
        std::thread::Builder::new()
            .name("ros2-services".into())
            .spawn(move || {
                let node = IpcNode::new(&format!("isochron-ros2-commands-{}", std::process::id()))?;
                let client = node.control()?.client()?;
                while !stop.load(Ordering::Relaxed) {
                    let served = self.serve_waiting(&client)?;
                    calls.fetch_add(served, Ordering::Relaxed);
                    if served == 0 {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                }
                Ok(())
            })
            .expect("spawn the services' thread")
    }

    /// Answers every call waiting; returns how many.
    fn serve_waiting(&self, client: &ControlClient) -> Result<u64> {
        let mut n = 0;
        for (spec, server) in &self.servers {
            n += match server {
                CommandServer::Trigger(s) => serve(s, spec, client, |_| 0.0)?,
                CommandServer::SetBool(s) => serve(s, spec, client, |r| if r.data { 1.0 } else { 0.0 })?,
                CommandServer::SetFloat64(s) => serve(s, spec, client, |r| r.data)?,
            };
        }
        Ok(n)
    }
}

/// isochrond's answer to one command, as a service's response.
pub fn outcome(client: &ControlClient, kind: ControlKind, value: f64) -> Outcome {
    match client.request(ControlCommand::new(kind, value), REQUEST_TIMEOUT) {
        Ok(reply) => Outcome { success: reply.accepted == 1, message: ipc_types::text_str(&reply.message).to_string() },
        Err(e) => Outcome { success: false, message: e.to_string() },
    }
}

/// Answers every call of one service waiting; returns how many.
fn serve<Req: Message + Clone + 'static>(
    server: &Server<Req, Outcome>,
    spec: &ServiceSpec,
    client: &ControlClient,
    value: impl Fn(&Req) -> f64,
) -> Result<u64> {
    let mut n = 0;
    loop {
        let (id, request) = match server.receive_request() {
            Ok(Some(call)) => call,
            Ok(None) => return Ok(n),
            // A malformed call is the caller's: it is logged and the service goes on.
            Err(e) => {
                eprintln!("isochron-ros2: ignoring a call of /isochron/{} that cannot be read: {e:?}", spec.name);
                return Ok(n);
            }
        };
        let answer = outcome(client, spec.kind, value(&request));
        // So is a caller that went away before the answer.
        if let Err(e) = server.send_response(id, answer) {
            eprintln!("isochron-ros2: cannot answer a call of /isochron/{}: {e:?}", spec.name);
        }
        n += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_service_has_its_own_name_and_sends_a_command_isochronctl_sends() {
        let mut names: Vec<_> = SERVICES.iter().map(|s| s.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), SERVICES.len());
        for s in SERVICES {
            assert!(ros2_client::Name::new("/isochron", s.name).is_ok(), "{} is a ROS 2 name", s.name);
            assert_ne!(s.kind, ControlKind::Status);
            assert_eq!(s.argument.is_empty(), s.srv == SrvType::Trigger, "{}", s.name);
        }
    }
}
