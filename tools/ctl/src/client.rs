//! Talking to isochrond over its control service.

use std::time::Duration;

use ipc_types::ports::{ControlClient, IpcError, Node, RequestError};
use ipc_types::{CommandReply, ControlCommand, ControlKind};

/// An operator's connection to the daemon of a namespace.
pub struct Client {
    _node: Node,
    client: ControlClient,
}

impl Client {
    /// To the daemon of this process's namespace (`$ISOCHRON_NAMESPACE`).
    pub fn new() -> Result<Self, IpcError> {
        Self::in_namespace(&ipc_types::service::namespace())
    }

    /// To the daemon of `namespace`.
    pub fn in_namespace(namespace: &str) -> Result<Self, IpcError> {
        let node = Node::in_namespace(namespace, &format!("isochronctl-{}", std::process::id()))?;
        let client = node.control()?.client()?;
        Ok(Self { _node: node, client })
    }

    pub fn request(&self, kind: ControlKind, value: f64, timeout: Duration) -> Result<CommandReply, RequestError> {
        self.send(ControlCommand::new(kind, value), timeout)
    }

    pub fn send(&self, cmd: ControlCommand, timeout: Duration) -> Result<CommandReply, RequestError> {
        self.client.request(cmd, timeout)
    }
}
