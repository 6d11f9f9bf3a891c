//! Opening the services with one agreed set of options. iceoryx2 refuses to open a service
//! whose options differ from its creator's, so every process opens them through here.

use core::time::Duration;

use iceoryx2::node::NodeListFailure;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::service;

pub type Svc = ipc::Service;
pub type Pub<T> = Publisher<Svc, T, ()>;
pub type Sub<T> = Subscriber<Svc, T, ()>;

/// Any failure to set up shared-memory communication, with the service it concerns.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2: {what}: {reason}")]
pub struct IpcError {
    pub what: String,
    pub reason: String,
}

fn err(what: impl Into<String>) -> impl FnOnce(&dyn std::fmt::Debug) -> IpcError {
    let what = what.into();
    move |e| IpcError { what, reason: format!("{e:?}") }
}

macro_rules! try_ipc {
    ($e:expr, $what:expr) => {
        $e.map_err(|e| err($what)(&e))?
    };
}

/// A node named `name` that leaves SIGINT/SIGTERM to the application, after removing what
/// crashed processes left behind.
pub fn node(name: &str) -> Result<Node<Svc>, IpcError> {
    // iceoryx2's own logger: errors only, unless IOX2_LOG_LEVEL says otherwise.
    set_log_level_from_env_or(LogLevel::Error);
    clean_stale_nodes();
    let node_name: NodeName = try_ipc!(name.try_into(), format!("node name '{name}'"));
    Ok(try_ipc!(
        NodeBuilder::new().name(&node_name).signal_handling_mode(SignalHandlingMode::Disabled).create::<Svc>(),
        format!("create node '{name}'")
    ))
}

/// Removes the shared resources of dead nodes (a crashed peer otherwise blocks its slots).
pub fn clean_stale_nodes() {
    let _: Result<(), NodeListFailure> = Node::<Svc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(dead) = state {
            let _ = dead.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    });
}

fn pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    name: &str,
    history: usize,
    buffer: usize,
) -> Result<publish_subscribe::PortFactory<Svc, T, ()>, IpcError> {
    let name = &service::namespaced(name);
    let svc: ServiceName = try_ipc!(name.as_str().try_into(), format!("service name '{name}'"));
    Ok(try_ipc!(
        node.service_builder(&svc)
            .publish_subscribe::<T>()
            .max_publishers(4)
            .max_subscribers(8)
            .history_size(history)
            .subscriber_max_buffer_size(buffer)
            .enable_safe_overflow(true)
            .open_or_create(),
        format!("open service '{name}'")
    ))
}

fn event(node: &Node<Svc>, name: &str) -> Result<event::PortFactory<Svc>, IpcError> {
    let name = &service::namespaced(name);
    let svc: ServiceName = try_ipc!(name.as_str().try_into(), format!("service name '{name}'"));
    Ok(try_ipc!(
        node.service_builder(&svc).event().max_notifiers(8).max_listeners(8).open_or_create(),
        format!("open event '{name}'")
    ))
}

/// A typed publish-subscribe channel paired with an event, so receivers can sleep until data.
pub struct Channel<T: std::fmt::Debug + ZeroCopySend + 'static> {
    pub data: publish_subscribe::PortFactory<Svc, T, ()>,
    pub event: event::PortFactory<Svc>,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Channel<T> {
    fn open(node: &Node<Svc>, data: &str, ev: &str) -> Result<Self, IpcError> {
        Ok(Self { data: pubsub::<T>(node, data, 1, 8)?, event: event(node, ev)? })
    }

    pub fn sender(&self) -> Result<Sender<T>, IpcError> {
        let publisher = try_ipc!(self.data.publisher_builder().create(), "create publisher");
        let notifier = try_ipc!(self.event.notifier_builder().create(), "create notifier");
        Ok(Sender { publisher, notifier })
    }

    pub fn receiver(&self) -> Result<Receiver<T>, IpcError> {
        let subscriber = try_ipc!(self.data.subscriber_builder().create(), "create subscriber");
        let listener = try_ipc!(self.event.listener_builder().create(), "create listener");
        Ok(Receiver { subscriber, listener })
    }
}

pub struct Sender<T: std::fmt::Debug + ZeroCopySend + 'static> {
    publisher: Pub<T>,
    notifier: Notifier<Svc>,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Sender<T> {
    /// Copies `value` into a loaned shared-memory sample, sends it and wakes the listeners.
    pub fn send(&self, value: T) -> Result<(), IpcError> {
        let sample = try_ipc!(self.publisher.loan_uninit(), "loan sample");
        try_ipc!(sample.write_payload(value).send(), "send sample");
        try_ipc!(self.notifier.notify(), "notify");
        Ok(())
    }
}

pub struct Receiver<T: std::fmt::Debug + ZeroCopySend + 'static> {
    subscriber: Sub<T>,
    listener: Listener<Svc>,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Receiver<T> {
    /// The newest sample waiting, discarding older ones.
    pub fn latest(&self) -> Result<Option<T>, IpcError> {
        let mut last = None;
        while let Some(sample) = try_ipc!(self.subscriber.receive(), "receive") {
            last = Some(*sample);
        }
        Ok(last)
    }

    /// Waits up to `timeout` for a notification, then returns the newest sample, if any.
    pub fn wait_latest(&self, timeout: Duration) -> Result<Option<T>, IpcError> {
        // Clear notifications of samples already taken, so a stale one cannot end the wait
        // early. A sample that arrives after this still notifies, so none is missed.
        let _ = self.listener.try_wait(|_| {});
        if let Some(v) = self.latest()? {
            return Ok(Some(v));
        }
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

pub fn robot_state(node: &Node<Svc>) -> Result<Channel<crate::RobotState>, IpcError> {
    Channel::open(node, service::ROBOT_STATE, service::ROBOT_STATE_EVENT)
}

pub fn pd_target(node: &Node<Svc>) -> Result<Channel<crate::PdTarget>, IpcError> {
    Channel::open(node, service::PD_TARGET, service::PD_TARGET_EVENT)
}

/// Commands to the simulator: every command matters, so the buffer keeps several.
pub fn sim_command(node: &Node<Svc>) -> Result<publish_subscribe::PortFactory<Svc, crate::SimCommand, ()>, IpcError> {
    pubsub::<crate::SimCommand>(node, service::SIM_COMMAND, 0, 16)
}

pub fn telemetry(node: &Node<Svc>) -> Result<publish_subscribe::PortFactory<Svc, crate::Telemetry, ()>, IpcError> {
    pubsub::<crate::Telemetry>(node, service::TELEMETRY, 1, 4)
}

/// How long CLI requests wait for the controller by default.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(2);

/// The controller's command service (request-response).
pub fn control(
    node: &Node<Svc>,
) -> Result<
    iceoryx2::service::port_factory::request_response::PortFactory<
        Svc,
        crate::ControlCommand,
        (),
        crate::CommandReply,
        (),
    >,
    IpcError,
> {
    let name = &service::namespaced(service::CONTROL);
    let svc: ServiceName = try_ipc!(name.as_str().try_into(), format!("service name '{name}'"));
    Ok(try_ipc!(
        node.service_builder(&svc)
            .request_response::<crate::ControlCommand, crate::CommandReply>()
            .max_clients(8)
            .max_servers(1)
            .open_or_create(),
        format!("open service '{name}'")
    ))
}
