//! An RTDE client over TCP: version negotiation, the controller's version, output and input
//! recipes (with `NOT_FOUND` and `IN_USE` answers as errors naming the fields), start and pause,
//! data packages both ways, and the controller's text messages.

use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use crate::protocol::{
    ControllerVersion, FieldType, Framer, IN_USE, NOT_FOUND, PROTOCOL_VERSION, PacketType, ProtocolError, Recipe,
    Reply, Request, TextMessage, Value,
};

/// Why an RTDE exchange failed.
#[derive(Debug, thiserror::Error)]
pub enum RtdeError {
    /// The socket failed.
    #[error("RTDE connection to {peer}: {source}")]
    Io {
        /// The controller's address.
        peer: String,
        /// The socket's error.
        #[source]
        source: std::io::Error,
    },
    /// The controller sent something malformed.
    #[error("RTDE from {peer}: {source}")]
    Protocol {
        /// The controller's address.
        peer: String,
        /// What was wrong.
        #[source]
        source: ProtocolError,
    },
    /// No answer in time.
    #[error("RTDE: no {what} from {peer} within {timeout:?}")]
    Timeout {
        /// What was awaited.
        what: &'static str,
        /// The controller's address.
        peer: String,
        /// How long.
        timeout: Duration,
    },
    /// The controller closed the connection.
    #[error("RTDE: {peer} closed the connection{}", last.as_ref().map(|m| format!(" (its last message: {m})")).unwrap_or_default())]
    Closed {
        /// The controller's address.
        peer: String,
        /// Its last text message, which usually says why.
        last: Option<String>,
    },
    /// The controller refused the protocol version.
    #[error("RTDE: {peer} refused protocol version {version}")]
    VersionRefused {
        /// The controller's address.
        peer: String,
        /// The version asked for.
        version: u16,
    },
    /// Fields the controller does not know.
    #[error("RTDE: {peer} does not know the {side} field(s) {}", names.join(", "))]
    NotFound {
        /// The controller's address.
        peer: String,
        /// "output" or "input".
        side: &'static str,
        /// The unknown names.
        names: Vec<String>,
    },
    /// Inputs another client holds.
    #[error("RTDE: input(s) {} are in use by another RTDE client of {peer} (stop it first)", names.join(", "))]
    InUse {
        /// The controller's address.
        peer: String,
        /// The inputs held.
        names: Vec<String>,
    },
    /// The controller refused a recipe or a start without naming a field.
    #[error("RTDE: {peer} refused {what}{}", last.as_ref().map(|m| format!(": {m}")).unwrap_or_default())]
    Refused {
        /// What was refused.
        what: &'static str,
        /// The controller's address.
        peer: String,
        /// Its last text message.
        last: Option<String>,
    },
}

/// One data package of the output recipe.
#[derive(Debug, Clone, PartialEq)]
pub struct DataPackage {
    /// The values, in the recipe's order.
    pub values: Vec<Value>,
    /// When it was read off the socket.
    pub received: Instant,
}

/// A connection to a controller's RTDE interface (TCP 30004), protocol version 2.
pub struct Client {
    stream: TcpStream,
    peer: String,
    framer: Framer,
    outputs: Option<Recipe>,
    inputs: Vec<Recipe>,
    messages: Vec<TextMessage>,
    timeout: Duration,
    buf: Vec<u8>,
}

impl Client {
    /// Connects and negotiates protocol version 2; `timeout` bounds every exchange.
    pub fn connect(addr: impl ToSocketAddrs + std::fmt::Display, timeout: Duration) -> Result<Self, RtdeError> {
        let peer = addr.to_string();
        let io = |source| RtdeError::Io { peer: peer.clone(), source };
        let sock = addr.to_socket_addrs().map_err(io)?.next().ok_or_else(|| {
            io(std::io::Error::new(std::io::ErrorKind::InvalidInput, "the address resolves to nothing"))
        })?;
        let stream = TcpStream::connect_timeout(&sock, timeout).map_err(io)?;
        stream.set_nodelay(true).map_err(io)?;
        let mut c = Self {
            stream,
            peer,
            framer: Framer::new(),
            outputs: None,
            inputs: vec![],
            messages: vec![],
            timeout,
            buf: vec![0; 4096],
        };
        match c.exchange(Request::ProtocolVersion(PROTOCOL_VERSION), PacketType::RequestProtocolVersion)? {
            Reply::ProtocolVersion { accepted: true } => Ok(c),
            _ => Err(RtdeError::VersionRefused { peer: c.peer, version: PROTOCOL_VERSION }),
        }
    }

    /// The controller's address.
    pub fn peer(&self) -> &str {
        &self.peer
    }

    fn send(&mut self, r: &Request) -> Result<(), RtdeError> {
        let mut out = vec![];
        r.encode(&mut out).map_err(|source| RtdeError::Protocol { peer: self.peer.clone(), source })?;
        self.stream.write_all(&out).map_err(|source| RtdeError::Io { peer: self.peer.clone(), source })
    }

    /// The next packet, waiting until `deadline`; text messages are kept (see [`Self::messages`]).
    fn next_reply(&mut self, deadline: Instant, what: &'static str) -> Result<Reply, RtdeError> {
        loop {
            match self.framer.next_packet() {
                Ok(Some((kind, payload))) => {
                    let reply = Reply::decode(kind, &payload)
                        .map_err(|source| RtdeError::Protocol { peer: self.peer.clone(), source })?;
                    if let Reply::Text(t) = reply {
                        self.messages.push(t);
                        continue;
                    }
                    return Ok(reply);
                }
                Ok(None) => {}
                // A packet type we do not know is skipped; the stream stays framed.
                Err(ProtocolError::UnknownType { kind, size }) => {
                    tracing::warn!(
                        "RTDE: skipped a packet of unknown type {kind:#04x} ({size} bytes) from {}",
                        self.peer
                    );
                    continue;
                }
                Err(source) => return Err(RtdeError::Protocol { peer: self.peer.clone(), source }),
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RtdeError::Timeout { what, peer: self.peer.clone(), timeout: self.timeout });
            }
            self.stream
                .set_read_timeout(Some(deadline - now))
                .map_err(|source| RtdeError::Io { peer: self.peer.clone(), source })?;
            match self.stream.read(&mut self.buf) {
                Ok(0) => {
                    return Err(RtdeError::Closed {
                        peer: self.peer.clone(),
                        last: self.messages.last().map(|m| m.message.clone()),
                    });
                }
                Ok(n) => self.framer.push(&self.buf[..n]),
                // A signal (SIGTERM to stop) is not an error of the connection.
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut | std::io::ErrorKind::Interrupted
                    ) => {}
                Err(source) => return Err(RtdeError::Io { peer: self.peer.clone(), source }),
            }
        }
    }

    /// Sends `r` and waits for the reply of type `kind` (data packages in between are dropped).
    fn exchange(&mut self, r: Request, kind: PacketType) -> Result<Reply, RtdeError> {
        self.send(&r)?;
        let deadline = Instant::now() + self.timeout;
        loop {
            let reply = self.next_reply(deadline, "reply")?;
            let matches = matches!(
                (&reply, kind),
                (Reply::ProtocolVersion { .. }, PacketType::RequestProtocolVersion)
                    | (Reply::ControllerVersion(_), PacketType::GetUrcontrolVersion)
                    | (Reply::SetupOutputs { .. }, PacketType::SetupOutputs)
                    | (Reply::SetupInputs { .. }, PacketType::SetupInputs)
                    | (Reply::Start { .. }, PacketType::Start)
                    | (Reply::Pause { .. }, PacketType::Pause)
            );
            if matches {
                return Ok(reply);
            }
        }
    }

    /// The controller's software version.
    pub fn controller_version(&mut self) -> Result<ControllerVersion, RtdeError> {
        match self.exchange(Request::ControllerVersion, PacketType::GetUrcontrolVersion)? {
            Reply::ControllerVersion(v) => Ok(v),
            _ => unreachable!("exchange returns the reply asked for"),
        }
    }

    fn recipe(&self, side: &'static str, id: u8, names: &[&str], types: &[String]) -> Result<Recipe, RtdeError> {
        let pick = |token: &str| -> Vec<String> {
            names.iter().zip(types).filter(|(_, t)| *t == token).map(|(n, _)| n.to_string()).collect()
        };
        let (unknown, in_use) = (pick(NOT_FOUND), pick(IN_USE));
        if !unknown.is_empty() {
            return Err(RtdeError::NotFound { peer: self.peer.clone(), side, names: unknown });
        }
        if !in_use.is_empty() {
            return Err(RtdeError::InUse { peer: self.peer.clone(), names: in_use });
        }
        let what = if side == "output" { "the output recipe" } else { "the input recipe" };
        if id == 0 || types.len() != names.len() {
            return Err(RtdeError::Refused { what, peer: self.peer.clone(), last: self.last_message() });
        }
        let types = types
            .iter()
            .map(|t| {
                FieldType::from_name(t).ok_or_else(|| RtdeError::Protocol {
                    peer: self.peer.clone(),
                    source: ProtocolError::UnknownFieldType(t.clone()),
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Recipe { id, names: names.iter().map(|n| n.to_string()).collect(), types })
    }

    /// Asks for `names` at `frequency` Hz; the recipe the data packages will follow.
    pub fn setup_outputs(&mut self, names: &[&str], frequency: f64) -> Result<Recipe, RtdeError> {
        let req = Request::SetupOutputs { frequency, names: names.iter().map(|n| n.to_string()).collect() };
        let Reply::SetupOutputs { recipe, types } = self.exchange(req, PacketType::SetupOutputs)? else {
            unreachable!("exchange returns the reply asked for")
        };
        let r = self.recipe("output", recipe, names, &types)?;
        self.outputs = Some(r.clone());
        Ok(r)
    }

    /// Takes the inputs `names`; refused with [`RtdeError::InUse`] if another client holds one.
    pub fn setup_inputs(&mut self, names: &[&str]) -> Result<Recipe, RtdeError> {
        let req = Request::SetupInputs { names: names.iter().map(|n| n.to_string()).collect() };
        let Reply::SetupInputs { recipe, types } = self.exchange(req, PacketType::SetupInputs)? else {
            unreachable!("exchange returns the reply asked for")
        };
        let r = self.recipe("input", recipe, names, &types)?;
        self.inputs.push(r.clone());
        Ok(r)
    }

    /// Starts the output stream.
    pub fn start(&mut self) -> Result<(), RtdeError> {
        match self.exchange(Request::Start, PacketType::Start)? {
            Reply::Start { accepted: true } => Ok(()),
            _ => Err(RtdeError::Refused { what: "start", peer: self.peer.clone(), last: self.last_message() }),
        }
    }

    /// Pauses the output stream.
    pub fn pause(&mut self) -> Result<(), RtdeError> {
        match self.exchange(Request::Pause, PacketType::Pause)? {
            Reply::Pause { accepted: true } => Ok(()),
            _ => Err(RtdeError::Refused { what: "pause", peer: self.peer.clone(), last: self.last_message() }),
        }
    }

    /// The next data package of the output recipe, waiting up to the timeout.
    pub fn receive(&mut self) -> Result<DataPackage, RtdeError> {
        let deadline = Instant::now() + self.timeout;
        loop {
            if let Reply::Data { recipe, bytes } = self.next_reply(deadline, "data package")? {
                let Some(r) = &self.outputs else { continue };
                if recipe != r.id {
                    continue;
                }
                let values =
                    r.decode(&bytes).map_err(|source| RtdeError::Protocol { peer: self.peer.clone(), source })?;
                return Ok(DataPackage { values, received: Instant::now() });
            }
        }
    }

    /// Sends input values of `recipe` (one of this client's input recipes).
    pub fn send_inputs(&mut self, recipe: &Recipe, values: &[Value]) -> Result<(), RtdeError> {
        let mut out = vec![];
        recipe.encode(values, &mut out).map_err(|source| RtdeError::Protocol { peer: self.peer.clone(), source })?;
        self.stream.write_all(&out).map_err(|source| RtdeError::Io { peer: self.peer.clone(), source })
    }

    /// Sends a text message to the controller's log.
    pub fn send_message(
        &mut self,
        message: &str,
        source: &str,
        level: crate::protocol::Level,
    ) -> Result<(), RtdeError> {
        self.send(&Request::Text(TextMessage { message: message.into(), source: source.into(), level: level as u8 }))
    }

    /// The controller's text messages so far (taken).
    pub fn messages(&mut self) -> Vec<TextMessage> {
        std::mem::take(&mut self.messages)
    }

    fn last_message(&self) -> Option<String> {
        self.messages.last().map(|m| m.message.clone())
    }

    /// Writes raw bytes to the socket: for tests of a server's handling of malformed input.
    pub fn send_raw(&mut self, bytes: &[u8]) -> Result<(), RtdeError> {
        self.stream.write_all(bytes).map_err(|source| RtdeError::Io { peer: self.peer.clone(), source })
    }
}
