//! Every isochron service, opened with one agreed set of options: those of its
//! [`service::SPECS`] entry (history, buffers, how many publishers and who alone may publish).
//! iceoryx2 refuses to open a service whose options differ from its creator's, so every process
//! opens them through here, and only through the typed ports below: no other crate names
//! iceoryx2.
//!
//! | service | message | ports |
//! |---|---|---|
//! | `robot/state` (+ event) | [`RobotState`] | [`Node::robot_state`]: **one** sender per robot |
//! | `robot/target` (+ event) | [`PdTarget`] | [`Node::pd_target`]: **one** sender per robot |
//! | `sim/command` | [`SimCommand`] | [`Node::sim_commands`] → [`Publisher`] / [`Subscriber`] |
//! | `telemetry` | [`Telemetry`] | [`Node::telemetry`] → [`Publisher`] / [`Subscriber`] |
//! | `control` | [`ControlCommand`] → [`CommandReply`] | [`Node::control`] → [`ControlServer`] (one) / [`ControlClient`] |
//! | `controller/ticks` | [`TickRecord`] | [`Node::ticks`] → [`Publisher`] (one) / [`Subscriber`] |
//! | `control/log` | [`CommandRecord`] | [`Node::control_log`] → [`Publisher`] / [`Subscriber`] |
//! | `controller/manifest` | [`RunManifest`] | [`Node::manifest`] → [`Publisher`] / [`Subscriber`] (history 1) |
//! | `recorder/progress` | [`RecordProgress`] | [`Node::record_progress`] → [`Publisher`] (recorders) / [`Subscriber`] (a lockstep robot) |
//!
//! Every topic also opens by name, for any message the registry pairs with it:
//! [`Node::topic`] (the named openers above are that one call).
//!
//! Receivers of the state and target channels see the newest sample ([`Channel::receiver`]), or
//! every sample in order with room for [`RECORD_BUFFER`] of them ([`Channel::recording_receiver`],
//! for recorders): the services keep that room for each subscriber.
//!
//! One robot and one controller per namespace: `robot/state` admits a single publisher (the
//! simulator or the robot's bridge), `robot/target` and `controller/ticks` a single publisher and
//! `control` a single server (the controller), so a second robot or controller in the same
//! namespace gets [`IpcError::Claimed`] at start-up instead of publishing beside the first. The
//! claims of a process that died without closing them (SIGKILL) are removed by [`Node::new`]
//! before it opens anything.
//!
//! iceoryx2 hands a service's history to a new subscriber only when a publisher sends or calls
//! [`Publisher::update_connections`]; a publisher that sends once and keeps it (the manifest)
//! calls the latter regularly.

use core::time::Duration;
use std::time::Instant;

use iceoryx2::node::NodeListFailure;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::server::ServerCreateError;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::{
    CommandRecord, CommandReply, ControlCommand, Message, PdTarget, RecordProgress, RobotState, RunManifest,
    SimCommand, Telemetry, TickRecord, service,
};

type Svc = ipc::Service;

pub use crate::service::{RECORD_BUFFER, Role, Spec};

/// Any failure to set up or use shared-memory communication, with the service it concerns.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// iceoryx2 refused; `cause` is its error.
    #[error("shared memory: {what}")]
    Failed {
        /// What was being done, with the service's full name.
        what: String,
        /// iceoryx2's error.
        #[source]
        cause: Box<dyn std::error::Error + Send + Sync>,
    },
    /// No publish-subscribe service of that name carries that type in [`service::SPECS`].
    #[error("'{service}': {why}")]
    NotRegistered {
        /// The service's name.
        service: String,
        /// What the registry says instead.
        why: String,
    },
    /// The service's single slot is taken by another live process.
    #[error(
        "'{service}' already has its {} ({}); stop it first, or give this one its own namespace with ${}",
        role.slot(),
        role.holder(),
        service::NAMESPACE_ENV
    )]
    Claimed {
        /// The service's full name.
        service: String,
        /// The slot.
        role: Role,
    },
}

fn failed<E: std::error::Error + Send + Sync + 'static>(what: impl Into<String>) -> impl FnOnce(E) -> IpcError {
    let what = what.into();
    move |e| IpcError::Failed { what, cause: Box::new(e) }
}

/// A process's membership in the iceoryx2 world: every port is opened from one, in the node's
/// namespace.
pub struct Node {
    node: iceoryx2::node::Node<Svc>,
    namespace: String,
}

impl Node {
    /// A node named `name` in the namespace of `$ISOCHRON_NAMESPACE` (default `isochron`).
    pub fn new(name: &str) -> Result<Self, IpcError> {
        Self::in_namespace(&service::namespace(), name)
    }

    /// A node named `name` in `namespace`. It leaves SIGINT/SIGTERM to the application, and
    /// first removes what dead processes left behind (their ports, and so their claims).
    pub fn in_namespace(namespace: &str, name: &str) -> Result<Self, IpcError> {
        // iceoryx2's own logger: errors only, unless IOX2_LOG_LEVEL says otherwise.
        set_log_level_from_env_or(LogLevel::Error);
        clean_stale_nodes();
        let node_name: NodeName = name.try_into().map_err(failed(format!("node name '{name}'")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(failed(format!("create node '{name}'")))?;
        Ok(Self { node, namespace: namespace.to_string() })
    }

    /// `<namespace>/<name>`: a service's full name.
    fn service(&self, name: &str) -> String {
        format!("{}/{name}", self.namespace)
    }

    /// The publish-subscribe service `name` of [`service::SPECS`], carrying `M`: how every
    /// topic is opened (the named openers below are this one), so that a new service needs no
    /// code here. A name the registry lacks, or a type other than the registry's, is refused.
    pub fn topic<M: Message>(&self, name: &str) -> Result<Topic<M>, IpcError> {
        let not = |why: String| IpcError::NotRegistered { service: name.to_string(), why };
        let spec = service::find(name).ok_or_else(|| not("no such service in the registry".into()))?;
        if spec.response_type.is_some() {
            return Err(not("a request-response service (open it with `Node::control`)".into()));
        }
        if spec.type_name != M::TYPE_NAME {
            return Err(not(format!("carries {}, not {}", spec.type_name, M::TYPE_NAME)));
        }
        Topic::open(&self.node, self.service(spec.name), spec)
    }

    /// Robot states, simulator (or robot bridge) → controller: the newest one matters. One
    /// publisher per robot (see the module docs).
    pub fn robot_state(&self) -> Result<Channel<RobotState>, IpcError> {
        const SPEC: &Spec = service::spec(service::ROBOT_STATE);
        Channel::open(&self.node, self, SPEC)
    }

    /// PD targets, controller → simulator: one publisher per robot (see the module docs).
    pub fn pd_target(&self) -> Result<Channel<PdTarget>, IpcError> {
        const SPEC: &Spec = service::spec(service::PD_TARGET);
        Channel::open(&self.node, self, SPEC)
    }

    /// Commands to the simulator: every command matters, so subscribers buffer several.
    pub fn sim_commands(&self) -> Result<Topic<SimCommand>, IpcError> {
        self.topic(service::SIM_COMMAND)
    }

    /// The controller's status, once a second and after every change.
    pub fn telemetry(&self) -> Result<Topic<Telemetry>, IpcError> {
        self.topic(service::TELEMETRY)
    }

    /// One record per tick of the controller (introspection and recording): one publisher.
    pub fn ticks(&self) -> Result<Topic<TickRecord>, IpcError> {
        self.topic(service::TICKS)
    }

    /// Every operator's command with the controller's answer.
    pub fn control_log(&self) -> Result<Topic<CommandRecord>, IpcError> {
        self.topic(service::CONTROL_LOG)
    }

    /// What the controller runs; the last one is kept for late subscribers.
    pub fn manifest(&self) -> Result<Topic<RunManifest>, IpcError> {
        self.topic(service::MANIFEST)
    }

    /// Each recorder's progress, for a lockstep robot to wait on ([`service::RECORD_LEAD`]).
    pub fn record_progress(&self) -> Result<Topic<RecordProgress>, IpcError> {
        self.topic(service::RECORD_PROGRESS)
    }

    /// The controller's command service (request-response), with one server.
    pub fn control(&self) -> Result<ControlService, IpcError> {
        const SPEC: &Spec = service::spec(service::CONTROL);
        let name = self.service(SPEC.name);
        let svc: ServiceName = name.as_str().try_into().map_err(failed(format!("service name '{name}'")))?;
        let factory = self
            .node
            .service_builder(&svc)
            .request_response::<ControlCommand, CommandReply>()
            .max_clients(SPEC.max_subscribers)
            .max_servers(SPEC.max_publishers)
            .open_or_create()
            .map_err(failed(format!("open service '{name}'")))?;
        Ok(ControlService { name, factory })
    }
}

/// Removes the shared resources of dead nodes (a crashed peer otherwise blocks its slots).
fn clean_stale_nodes() {
    let _: Result<(), NodeListFailure> = iceoryx2::node::Node::<Svc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(dead) = state {
            // Best effort: what stays behind is cleaned by the next process that opens a node,
            // and a service it still blocks is refused there with its own error.
            let _ = dead.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    });
}

fn pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &iceoryx2::node::Node<Svc>,
    name: &str,
    spec: &Spec,
) -> Result<publish_subscribe::PortFactory<Svc, T, ()>, IpcError> {
    let svc: ServiceName = name.try_into().map_err(failed(format!("service name '{name}'")))?;
    node.service_builder(&svc)
        .publish_subscribe::<T>()
        .max_publishers(spec.max_publishers)
        .max_subscribers(spec.max_subscribers)
        .history_size(spec.history)
        .subscriber_max_buffer_size(spec.subscriber_buffer)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(failed(format!("open service '{name}'")))
}

/// A typed publish-subscribe service paired with an event, so receivers can sleep until data:
/// a [`Topic`] whose ends also notify and listen.
pub struct Channel<T: std::fmt::Debug + ZeroCopySend + 'static> {
    topic: Topic<T>,
    event: event::PortFactory<Svc>,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Channel<T> {
    /// The service `spec` in `at`'s namespace, and its event.
    fn open(node: &iceoryx2::node::Node<Svc>, at: &Node, spec: &Spec) -> Result<Self, IpcError> {
        let name = at.service(spec.name);
        let ev = at.service(spec.event.unwrap_or_default());
        let svc: ServiceName = ev.as_str().try_into().map_err(failed(format!("service name '{ev}'")))?;
        let event = node
            .service_builder(&svc)
            .event()
            .max_notifiers(8)
            .max_listeners(8)
            .open_or_create()
            .map_err(failed(format!("open event '{ev}'")))?;
        Ok(Self { topic: Topic::open(node, name, spec)?, event })
    }

    /// The sending end. On a single-publisher service a second live sender is refused with
    /// [`IpcError::Claimed`].
    pub fn sender(&self) -> Result<Sender<T>, IpcError> {
        let publisher = self.topic.publisher()?;
        let notifier = self
            .event
            .notifier_builder()
            .create()
            .map_err(failed(format!("create notifier for '{}'", self.topic.name)))?;
        Ok(Sender { publisher, notifier })
    }

    /// The receiving end for the newest sample: it keeps only the last two.
    pub fn receiver(&self) -> Result<Receiver<T>, IpcError> {
        self.receiver_buffered(2)
    }

    /// The receiving end for every sample, in order ([`Receiver::receive`]), with room for
    /// [`RECORD_BUFFER`] unread ones.
    pub fn recording_receiver(&self) -> Result<Receiver<T>, IpcError> {
        self.receiver_buffered(RECORD_BUFFER)
    }

    fn receiver_buffered(&self, buffer: usize) -> Result<Receiver<T>, IpcError> {
        let subscriber = self.topic.subscriber_buffered(buffer)?;
        let listener = self
            .event
            .listener_builder()
            .create()
            .map_err(failed(format!("create listener for '{}'", self.topic.name)))?;
        Ok(Receiver { subscriber, listener, spin: Duration::ZERO })
    }
}

/// Sends on a [`Channel`] and wakes its receivers.
pub struct Sender<T: std::fmt::Debug + ZeroCopySend + 'static> {
    publisher: Publisher<T>,
    notifier: Notifier<Svc>,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Sender<T> {
    /// Copies `value` into a loaned shared-memory sample, sends it and wakes the listeners.
    pub fn send(&self, value: T) -> Result<(), IpcError> {
        self.publisher.send(value)?;
        self.notifier.notify().map_err(failed(format!("notify '{}'", self.publisher.name)))?;
        Ok(())
    }
}

/// Receives from a [`Channel`]: the newest sample, or a wait for one.
pub struct Receiver<T: std::fmt::Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<T>,
    listener: Listener<Svc>,
    /// How long [`Receiver::wait_latest`] polls before it sleeps on the event.
    spin: Duration,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Receiver<T> {
    /// Makes [`Receiver::wait_latest`] poll the channel for up to `spin` before it sleeps on
    /// the event. A sleeping thread is woken by the kernel, which on a loaded or virtual
    /// machine takes tens to hundreds of µs; a sample that comes within the spin is taken
    /// within a poll (docs/RESULTS.md, "IPC latency in lockstep"). Costs up to `spin` of CPU
    /// per wait, and is for threads of normal priority: a SCHED_FIFO thread spinning for a
    /// peer that shares its CPU keeps that peer from running until the spin ends.
    pub fn spinning(mut self, spin: Duration) -> Self {
        self.spin = spin;
        self
    }

    /// The oldest sample waiting, if any.
    pub fn receive(&self) -> Result<Option<T>, IpcError> {
        self.subscriber.receive()
    }

    /// The newest sample waiting, discarding older ones.
    pub fn latest(&self) -> Result<Option<T>, IpcError> {
        self.subscriber.latest()
    }

    /// Waits up to `timeout` for a sample and returns the oldest waiting, if any: for readers
    /// that take every sample in order ([`Channel::recording_receiver`]) and sleep between them.
    pub fn wait_next(&self, timeout: Duration) -> Result<Option<T>, IpcError> {
        let _ = self.listener.try_wait(|_| {});
        if let Some(v) = self.receive()? {
            return Ok(Some(v));
        }
        // As in `wait_latest`: the socket's timeout is whole microseconds, zero means none.
        if timeout >= Duration::from_millis(1) {
            let _ = self.listener.timed_wait(|_| {}, timeout);
        }
        self.receive()
    }

    /// Waits up to `timeout` for a notification, then returns the newest sample, if any.
    pub fn wait_latest(&self, timeout: Duration) -> Result<Option<T>, IpcError> {
        // Clear notifications of samples already taken, so a stale one cannot end the wait
        // early. A sample that arrives after this still notifies, so none is missed.
        let _ = self.listener.try_wait(|_| {});
        if let Some(v) = self.latest()? {
            return Ok(Some(v));
        }
        let spin = self.spin.min(timeout);
        if !spin.is_zero() {
            let start = std::time::Instant::now();
            while start.elapsed() < spin {
                if let Some(v) = self.latest()? {
                    return Ok(Some(v));
                }
                std::hint::spin_loop();
            }
        }
        let timeout = timeout - spin;
        // The socket underneath takes its timeout in whole microseconds, and zero means "no
        // timeout": never wait less than a millisecond there.
        if timeout < Duration::from_millis(1) {
            return Ok(None);
        }
        // A signal may interrupt the wait; that is only an early wake-up, and a real fault
        // of the channel shows in the receive that follows.
        let _ = self.listener.timed_wait(|_| {}, timeout);
        self.latest()
    }
}

/// A typed publish-subscribe service without an event: commands and telemetry, read by
/// polling.
pub struct Topic<T: std::fmt::Debug + ZeroCopySend + 'static> {
    name: String,
    data: publish_subscribe::PortFactory<Svc, T, ()>,
    /// Some(role): the service admits one publisher, and a second is refused as that role.
    sole_publisher: Option<Role>,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Topic<T> {
    fn open(node: &iceoryx2::node::Node<Svc>, name: String, spec: &Spec) -> Result<Self, IpcError> {
        Ok(Self { data: pubsub::<T>(node, &name, spec)?, name, sole_publisher: spec.sole })
    }

    /// The sending end (refused with [`IpcError::Claimed`] where the service has one and it
    /// is taken).
    pub fn publisher(&self) -> Result<Publisher<T>, IpcError> {
        let publisher = self.data.publisher_builder().create().map_err(|e| match (e, self.sole_publisher) {
            (PublisherCreateError::ExceedsMaxSupportedPublishers, Some(role)) => {
                IpcError::Claimed { service: self.name.clone(), role }
            }
            (e, _) => failed(format!("create publisher on '{}'", self.name))(e),
        })?;
        Ok(Publisher { publisher, name: self.name.clone() })
    }

    /// The receiving end, with room for as many unread samples as the service allows.
    pub fn subscriber(&self) -> Result<Subscriber<T>, IpcError> {
        let subscriber =
            self.data.subscriber_builder().create().map_err(failed(format!("create subscriber on '{}'", self.name)))?;
        Ok(Subscriber { subscriber, name: self.name.clone() })
    }

    fn subscriber_buffered(&self, buffer: usize) -> Result<Subscriber<T>, IpcError> {
        let subscriber = self
            .data
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(failed(format!("create subscriber on '{}'", self.name)))?;
        Ok(Subscriber { subscriber, name: self.name.clone() })
    }
}

/// Sends on a [`Topic`].
pub struct Publisher<T: std::fmt::Debug + ZeroCopySend + 'static> {
    publisher: iceoryx2::port::publisher::Publisher<Svc, T, ()>,
    name: String,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Publisher<T> {
    /// Copies `value` into a loaned shared-memory sample and sends it.
    pub fn send(&self, value: T) -> Result<(), IpcError> {
        let sample = self.publisher.loan_uninit().map_err(failed(format!("loan a sample on '{}'", self.name)))?;
        sample.write_payload(value).send().map_err(failed(format!("send on '{}'", self.name)))?;
        Ok(())
    }

    /// Connects subscribers that arrived since the last send and hands them the service's
    /// history. iceoryx2 does this only on a send, so a publisher that sends once (the run's
    /// manifest) calls this regularly for late subscribers to see what it keeps.
    pub fn update_connections(&self) -> Result<(), IpcError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher.update_connections().map_err(failed(format!("connect new subscribers of '{}'", self.name)))
    }
}

/// Receives from a [`Topic`], in order.
pub struct Subscriber<T: std::fmt::Debug + ZeroCopySend + 'static> {
    subscriber: iceoryx2::port::subscriber::Subscriber<Svc, T, ()>,
    name: String,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Subscriber<T> {
    /// The oldest sample waiting, if any.
    pub fn receive(&self) -> Result<Option<T>, IpcError> {
        Ok(self.subscriber.receive().map_err(failed(format!("receive on '{}'", self.name)))?.map(|s| *s))
    }

    /// The newest sample waiting, discarding older ones.
    pub fn latest(&self) -> Result<Option<T>, IpcError> {
        let mut last = None;
        while let Some(v) = self.receive()? {
            last = Some(v);
        }
        Ok(last)
    }
}

/// How long CLI requests wait for the controller by default.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(2);

/// The controller's command service.
pub struct ControlService {
    name: String,
    factory: request_response::PortFactory<Svc, ControlCommand, (), CommandReply, ()>,
}

impl ControlService {
    /// The controller's end. The service has one: a second live server is refused with
    /// [`IpcError::Claimed`].
    pub fn server(&self) -> Result<ControlServer, IpcError> {
        let server = self.factory.server_builder().create().map_err(|e| match e {
            ServerCreateError::ExceedsMaxSupportedServers => {
                IpcError::Claimed { service: self.name.clone(), role: Role::CommandServer }
            }
            e => failed(format!("create server on '{}'", self.name))(e),
        })?;
        Ok(ControlServer { server, name: self.name.clone() })
    }

    /// An operator's end.
    pub fn client(self) -> Result<ControlClient, IpcError> {
        let client =
            self.factory.client_builder().create().map_err(failed(format!("create client on '{}'", self.name)))?;
        Ok(ControlClient { client, factory: self.factory, name: self.name })
    }
}

/// Serves [`ControlCommand`]s.
pub struct ControlServer {
    server: Server<Svc, ControlCommand, (), CommandReply, ()>,
    name: String,
}

/// One received command, to be answered with [`ControlRequest::reply`].
pub struct ControlRequest {
    /// The command as received.
    pub command: ControlCommand,
    active: iceoryx2::active_request::ActiveRequest<Svc, ControlCommand, (), CommandReply, ()>,
}

impl ControlServer {
    /// The next command waiting, if any.
    pub fn receive(&self) -> Result<Option<ControlRequest>, IpcError> {
        let req = self.server.receive().map_err(failed(format!("receive on '{}'", self.name)))?;
        Ok(req.map(|active| ControlRequest { command: *active.payload(), active }))
    }
}

impl ControlRequest {
    /// Answers the command. A client that gave up waiting is not an error of the server's.
    pub fn reply(self, reply: CommandReply) {
        let _ = self.active.send_copy(reply);
    }
}

/// Why a request got no answer.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    /// No reply within the timeout: the controller is not running (or is wedged).
    #[error(
        "isochrond is not running: no reply on '{service}' within {:.1} s (namespace from ${})",
        timeout.as_secs_f64(),
        service::NAMESPACE_ENV
    )]
    NoReply {
        /// The service's full name.
        service: String,
        /// How long it waited.
        timeout: Duration,
    },
    /// Shared memory failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Sends [`ControlCommand`]s and waits for their replies.
pub struct ControlClient {
    client: Client<Svc, ControlCommand, (), CommandReply, ()>,
    factory: request_response::PortFactory<Svc, ControlCommand, (), CommandReply, ()>,
    name: String,
}

impl ControlClient {
    /// Whether a controller serves the commands now.
    pub fn has_server(&self) -> bool {
        self.factory.dynamic_config().number_of_servers() > 0
    }

    /// Sends `cmd` and waits up to `timeout` for its reply. A request sent while no server
    /// exists would be lost, so it first waits (within the same `timeout`) for a controller
    /// that is starting.
    pub fn request(&self, cmd: ControlCommand, timeout: Duration) -> Result<CommandReply, RequestError> {
        let start = Instant::now();
        while !self.has_server() {
            if start.elapsed() >= timeout {
                return Err(RequestError::NoReply { service: self.name.clone(), timeout });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let pending = self.client.send_copy(cmd).map_err(failed(format!("send a request on '{}'", self.name)))?;
        while start.elapsed() < timeout {
            match pending.receive().map_err(failed(format!("receive a reply on '{}'", self.name)))? {
                Some(r) => return Ok(*r.payload()),
                None => std::thread::sleep(Duration::from_millis(2)),
            }
        }
        Err(RequestError::NoReply { service: self.name.clone(), timeout })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A node in this test's own namespace.
    fn node(test: &str, name: &str) -> Node {
        Node::in_namespace(&format!("ipc-test-{test}-{}", std::process::id()), name).unwrap()
    }

    #[test]
    fn a_second_robot_target_publisher_and_command_server_are_refused_until_the_first_goes() {
        let a = node("claim", "a");
        let b = node("claim", "b");
        let robot = a.robot_state().unwrap().sender().unwrap();
        let first = a.pd_target().unwrap().sender().unwrap();
        let server = a.control().unwrap().server().unwrap();
        let err = b.robot_state().unwrap().sender().err().expect("a second robot");
        assert!(matches!(err, IpcError::Claimed { role: Role::StatePublisher, .. }), "{err}");
        assert!(err.to_string().contains("robot/state") && err.to_string().contains("another robot"), "{err}");
        let err = b.pd_target().unwrap().sender().err().expect("a second target publisher");
        assert!(matches!(err, IpcError::Claimed { role: Role::TargetPublisher, .. }), "{err}");
        assert!(err.to_string().contains("robot/target"), "{err}");
        let err = b.control().unwrap().server().err().expect("a second command server");
        assert!(matches!(err, IpcError::Claimed { role: Role::CommandServer, .. }), "{err}");
        // Receivers and clients are unlimited by the claim.
        let _rx = b.pd_target().unwrap().receiver().unwrap();
        let _client = b.control().unwrap().client().unwrap();
        drop((robot, first, server));
        b.robot_state().unwrap().sender().expect("the robot's slot is free again");
        b.pd_target().unwrap().sender().expect("the slot is free again");
        b.control().unwrap().server().expect("the server slot is free again");
    }

    #[test]
    fn any_registered_topic_opens_by_name_and_a_wrong_type_or_name_is_refused() {
        let a = node("generic", "a");
        let publisher = a.topic::<Telemetry>(service::TELEMETRY).unwrap().publisher().unwrap();
        let subscriber = a.topic::<Telemetry>(service::TELEMETRY).unwrap().subscriber().unwrap();
        publisher.send(Telemetry { ticks: 9, ..Default::default() }).unwrap();
        assert_eq!(subscriber.receive().unwrap().map(|t| t.ticks), Some(9));
        let err = a.topic::<RobotState>(service::TELEMETRY).err().expect("the wrong type");
        assert_eq!(err.to_string(), "'telemetry': carries isochron::Telemetry, not isochron::RobotState");
        let err = a.topic::<Telemetry>("telemetri").err().expect("no such service");
        assert!(err.to_string().contains("no such service"), "{err}");
        assert!(a.topic::<ControlCommand>(service::CONTROL).is_err(), "request-response has its own opener");
    }

    #[test]
    fn a_late_subscriber_gets_the_kept_manifest_once_the_publisher_updates_its_connections() {
        let a = node("manifest", "a");
        let b = node("manifest", "b");
        let publisher = a.manifest().unwrap().publisher().unwrap();
        let sent = RunManifest::new(7, 20_000_000, "[loop]\n", &"a".repeat(64)).unwrap();
        publisher.send(sent).unwrap();
        let late = b.manifest().unwrap().subscriber().unwrap();
        assert_eq!(late.receive().unwrap(), None, "iceoryx2 hands history over only when the publisher acts");
        publisher.update_connections().unwrap();
        let got = late.receive().unwrap().expect("the kept manifest");
        assert_eq!((got.started_ns, got.period_ns), (7, 20_000_000));
    }

    #[test]
    fn a_spinning_wait_takes_a_sample_sent_during_the_spin_and_otherwise_waits_its_timeout_out() {
        let rx_node = node("spin", "rx");
        let rx = rx_node.pd_target().unwrap().receiver().unwrap().spinning(Duration::from_millis(30));
        // Nothing sent: the wait lasts its whole timeout, spin included, and finds nothing.
        let start = Instant::now();
        assert!(rx.wait_latest(Duration::from_millis(60)).unwrap().is_none());
        let waited = start.elapsed();
        assert!(waited >= Duration::from_millis(59), "gave up after {waited:?} of 60 ms");
        // A sample sent 5 ms into the spin is the one returned. Ports belong to their thread.
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let sender = std::thread::spawn(move || {
            let tx_node = node("spin", "tx");
            let tx = tx_node.pd_target().unwrap().sender().unwrap();
            ready_rx.recv().unwrap();
            std::thread::sleep(Duration::from_millis(5));
            tx.send(PdTarget { seq: 7, ..PdTarget::default() }).unwrap();
            // Keep the publisher until the sample is read.
            ready_rx.recv().unwrap();
        });
        ready_tx.send(()).unwrap();
        let got = rx.wait_latest(Duration::from_secs(2)).unwrap().expect("the sample");
        assert_eq!(got.seq, 7);
        ready_tx.send(()).unwrap();
        sender.join().unwrap();
    }

    #[test]
    fn a_request_is_answered_and_a_missing_server_is_named() {
        let client_node = node("rr", "client");
        let client = client_node.control().unwrap().client().unwrap();
        let status = ControlCommand::new(crate::ControlKind::Status, 0.0);
        let err = client.request(status, Duration::from_millis(20)).unwrap_err();
        assert!(matches!(err, RequestError::NoReply { .. }) && err.to_string().contains("control"), "{err}");
        // Ports belong to the thread that made them: the server lives on its own.
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let server = std::thread::spawn(move || {
            let server_node = node("rr", "server");
            let server = server_node.control().unwrap().server().unwrap();
            ready_tx.send(()).unwrap();
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(5) {
                if let Some(req) = server.receive().unwrap() {
                    let mut reply = CommandReply {
                        version: crate::VERSION,
                        accepted: 1,
                        message: crate::text("status"),
                        telemetry: Default::default(),
                    };
                    reply.telemetry.ticks = req.command.kind as u64;
                    req.reply(reply);
                    return;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        ready_rx.recv().unwrap();
        let reply = client.request(status, Duration::from_secs(2)).unwrap();
        assert_eq!((reply.accepted, reply.telemetry.ticks), (1, crate::ControlKind::Status as u64));
        server.join().unwrap();
    }
}
