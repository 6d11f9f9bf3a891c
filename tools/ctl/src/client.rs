//! Talking to isochrond over its iceoryx2 request-response service.

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use ipc_types::{CommandReply, ControlCommand, ControlKind, ports};

/// Why a request did not get an answer.
#[derive(Debug)]
pub enum RequestError {
    /// No reply within the timeout: the daemon is not running (or is wedged).
    NotRunning(Duration),
    Ipc(anyhow::Error),
}

impl std::fmt::Display for RequestError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RequestError::NotRunning(t) => write!(
                f,
                "isochrond is not running: no reply on '{}' within {:.1} s (namespace from ${})",
                ipc_types::service::namespaced(ipc_types::service::CONTROL),
                t.as_secs_f64(),
                ipc_types::service::NAMESPACE_ENV
            ),
            RequestError::Ipc(e) => write!(f, "{e:#}"),
        }
    }
}

pub struct Client {
    _node: iceoryx2::prelude::Node<ports::Svc>,
    client: iceoryx2::port::client::Client<ports::Svc, ControlCommand, (), CommandReply, ()>,
}

impl Client {
    pub fn new() -> Result<Self> {
        let node = ports::node(&format!("isochronctl-{}", std::process::id()))?;
        let client =
            ports::control(&node)?.client_builder().create().map_err(|e| anyhow!("iceoryx2: create client: {e:?}"))?;
        Ok(Self { _node: node, client })
    }

    pub fn request(&self, kind: ControlKind, value: f64, timeout: Duration) -> Result<CommandReply, RequestError> {
        self.send(ControlCommand::new(kind, value), timeout)
    }

    pub fn send(&self, cmd: ControlCommand, timeout: Duration) -> Result<CommandReply, RequestError> {
        let pending =
            self.client.send_copy(cmd).map_err(|e| RequestError::Ipc(anyhow!("iceoryx2: send request: {e:?}")))?;
        let start = Instant::now();
        while start.elapsed() < timeout {
            match pending.receive() {
                Ok(Some(r)) => return Ok(*r.payload()),
                Ok(None) => std::thread::sleep(Duration::from_millis(2)),
                Err(e) => return Err(RequestError::Ipc(anyhow!("iceoryx2: receive reply: {e:?}"))),
            }
        }
        Err(RequestError::NotRunning(timeout))
    }
}
