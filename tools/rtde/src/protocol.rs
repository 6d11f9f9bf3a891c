//! RTDE packets, protocol version 2: framing, the request and reply payloads, field types and
//! values. Both sides use it: the client to talk to a robot, the simulator to answer as one.
//!
//! Every packet is `size: u16` (header included) · `type: u8` · payload, numbers big-endian.
//! Decoding never panics: a short, oversized or unknown packet is a [`ProtocolError`] that says
//! what was wrong, and [`ProtocolError::is_fatal`] tells whether the stream can still be
//! framed after it.

/// The RTDE port of a UR controller.
pub const PORT: u16 = 30004;
/// The protocol version this crate speaks.
pub const PROTOCOL_VERSION: u16 = 2;
/// Bytes of a packet header.
pub const HEADER: usize = 3;
/// The highest output frequency a UR e-series controller serves, Hz.
pub const MAX_FREQUENCY: f64 = 500.0;
/// Recipe-setup answer for a name the controller does not know.
pub const NOT_FOUND: &str = "NOT_FOUND";
/// Recipe-setup answer for an input another client already holds.
pub const IN_USE: &str = "IN_USE";

/// What went wrong with bytes on the wire.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// A header whose size is below the header's own.
    #[error("packet size {0} is below the 3-byte header (the stream cannot be framed after it)")]
    BadSize(u16),
    /// A packet type this protocol does not have.
    #[error("unknown packet type {kind:#04x} ({size} bytes)")]
    UnknownType {
        /// The type byte.
        kind: u8,
        /// The packet's size.
        size: u16,
    },
    /// A payload of the wrong length for its packet.
    #[error("{what}: payload of {got} bytes, expected {expected}")]
    PayloadSize {
        /// The packet or field.
        what: &'static str,
        /// The expected length (or the minimum, where stated).
        expected: String,
        /// The length received.
        got: usize,
    },
    /// Text that is not UTF-8.
    #[error("{0}: text is not UTF-8")]
    BadText(&'static str),
    /// A type name in a recipe answer that RTDE does not have.
    #[error("unknown field type '{0}'")]
    UnknownFieldType(String),
    /// A payload longer than a packet can carry.
    #[error("a payload of {0} bytes does not fit a packet (at most 65532)")]
    TooLong(usize),
    /// Values that do not match their recipe.
    #[error("values do not match the recipe: {0}")]
    Mismatch(String),
}

impl ProtocolError {
    /// After this error the byte stream cannot be split into packets any more: close it.
    pub fn is_fatal(&self) -> bool {
        matches!(self, ProtocolError::BadSize(_))
    }
}

/// The packet types of protocol version 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum PacketType {
    /// `V`: request a protocol version / its acceptance.
    RequestProtocolVersion = b'V',
    /// `v`: the controller's software version.
    GetUrcontrolVersion = b'v',
    /// `M`: a text message.
    TextMessage = b'M',
    /// `U`: a data package (outputs from the robot, inputs to it).
    DataPackage = b'U',
    /// `O`: set up an output recipe.
    SetupOutputs = b'O',
    /// `I`: set up an input recipe.
    SetupInputs = b'I',
    /// `S`: start the output stream.
    Start = b'S',
    /// `P`: pause it.
    Pause = b'P',
}

impl TryFrom<u8> for PacketType {
    type Error = u8;
    fn try_from(v: u8) -> Result<Self, u8> {
        Ok(match v {
            b'V' => Self::RequestProtocolVersion,
            b'v' => Self::GetUrcontrolVersion,
            b'M' => Self::TextMessage,
            b'U' => Self::DataPackage,
            b'O' => Self::SetupOutputs,
            b'I' => Self::SetupInputs,
            b'S' => Self::Start,
            b'P' => Self::Pause,
            other => return Err(other),
        })
    }
}

/// Appends one packet to `out`.
pub fn encode_packet(kind: PacketType, payload: &[u8], out: &mut Vec<u8>) -> Result<(), ProtocolError> {
    let size = payload.len() + HEADER;
    let size = u16::try_from(size).map_err(|_| ProtocolError::TooLong(payload.len()))?;
    out.extend_from_slice(&size.to_be_bytes());
    out.push(kind as u8);
    out.extend_from_slice(payload);
    Ok(())
}

/// Splits a byte stream into packets.
#[derive(Debug, Default)]
pub struct Framer {
    buf: Vec<u8>,
}

impl Framer {
    /// A framer with nothing buffered.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes buffered and not yet framed.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// The next whole packet, if one is buffered. An unknown type is consumed and reported
    /// (the stream stays framed); a bad size is fatal.
    pub fn next_packet(&mut self) -> Result<Option<(PacketType, Vec<u8>)>, ProtocolError> {
        if self.buf.len() < HEADER {
            return Ok(None);
        }
        let size = u16::from_be_bytes([self.buf[0], self.buf[1]]);
        if usize::from(size) < HEADER {
            return Err(ProtocolError::BadSize(size));
        }
        if self.buf.len() < usize::from(size) {
            return Ok(None);
        }
        let kind = self.buf[2];
        let payload = self.buf[HEADER..usize::from(size)].to_vec();
        self.buf.drain(..usize::from(size));
        match PacketType::try_from(kind) {
            Ok(k) => Ok(Some((k, payload))),
            Err(kind) => Err(ProtocolError::UnknownType { kind, size }),
        }
    }
}

/// The RTDE field types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FieldType {
    /// `BOOL`, 1 byte.
    Bool,
    /// `UINT8`.
    Uint8,
    /// `UINT32`.
    Uint32,
    /// `UINT64`.
    Uint64,
    /// `INT32`.
    Int32,
    /// `DOUBLE`.
    Double,
    /// `VECTOR3D`.
    Vector3d,
    /// `VECTOR6D`.
    Vector6d,
    /// `VECTOR6INT32`.
    Vector6Int32,
    /// `VECTOR6UINT32`.
    Vector6Uint32,
}

impl FieldType {
    /// Every type.
    pub const ALL: [FieldType; 10] = [
        Self::Bool,
        Self::Uint8,
        Self::Uint32,
        Self::Uint64,
        Self::Int32,
        Self::Double,
        Self::Vector3d,
        Self::Vector6d,
        Self::Vector6Int32,
        Self::Vector6Uint32,
    ];

    /// The name on the wire.
    pub fn name(self) -> &'static str {
        match self {
            Self::Bool => "BOOL",
            Self::Uint8 => "UINT8",
            Self::Uint32 => "UINT32",
            Self::Uint64 => "UINT64",
            Self::Int32 => "INT32",
            Self::Double => "DOUBLE",
            Self::Vector3d => "VECTOR3D",
            Self::Vector6d => "VECTOR6D",
            Self::Vector6Int32 => "VECTOR6INT32",
            Self::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// The type of a wire name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Encoded size, bytes.
    pub fn size(self) -> usize {
        match self {
            Self::Bool | Self::Uint8 => 1,
            Self::Uint32 | Self::Int32 => 4,
            Self::Uint64 | Self::Double => 8,
            Self::Vector3d => 24,
            Self::Vector6d => 48,
            Self::Vector6Int32 | Self::Vector6Uint32 => 24,
        }
    }
}

/// One field's value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// `BOOL`.
    Bool(bool),
    /// `UINT8`.
    Uint8(u8),
    /// `UINT32`.
    Uint32(u32),
    /// `UINT64`.
    Uint64(u64),
    /// `INT32`.
    Int32(i32),
    /// `DOUBLE`.
    Double(f64),
    /// `VECTOR3D`.
    Vector3d([f64; 3]),
    /// `VECTOR6D`.
    Vector6d([f64; 6]),
    /// `VECTOR6INT32`.
    Vector6Int32([i32; 6]),
    /// `VECTOR6UINT32`.
    Vector6Uint32([u32; 6]),
}

impl Value {
    /// Its type.
    pub fn field_type(&self) -> FieldType {
        match self {
            Value::Bool(_) => FieldType::Bool,
            Value::Uint8(_) => FieldType::Uint8,
            Value::Uint32(_) => FieldType::Uint32,
            Value::Uint64(_) => FieldType::Uint64,
            Value::Int32(_) => FieldType::Int32,
            Value::Double(_) => FieldType::Double,
            Value::Vector3d(_) => FieldType::Vector3d,
            Value::Vector6d(_) => FieldType::Vector6d,
            Value::Vector6Int32(_) => FieldType::Vector6Int32,
            Value::Vector6Uint32(_) => FieldType::Vector6Uint32,
        }
    }

    /// Appends its encoding.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match self {
            Value::Bool(b) => out.push(*b as u8),
            Value::Uint8(v) => out.push(*v),
            Value::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Vector3d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Int32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Uint32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }

    /// Decodes a value of type `t` from the front of `b` (which holds at least `t.size()` bytes).
    fn decode(t: FieldType, b: &[u8]) -> Value {
        let f64_at = |i: usize| f64::from_be_bytes(b[8 * i..8 * i + 8].try_into().expect("8 bytes"));
        let u32_at = |i: usize| u32::from_be_bytes(b[4 * i..4 * i + 4].try_into().expect("4 bytes"));
        match t {
            FieldType::Bool => Value::Bool(b[0] != 0),
            FieldType::Uint8 => Value::Uint8(b[0]),
            FieldType::Uint32 => Value::Uint32(u32_at(0)),
            FieldType::Uint64 => Value::Uint64(u64::from_be_bytes(b[..8].try_into().expect("8 bytes"))),
            FieldType::Int32 => Value::Int32(u32_at(0) as i32),
            FieldType::Double => Value::Double(f64_at(0)),
            FieldType::Vector3d => Value::Vector3d(std::array::from_fn(f64_at)),
            FieldType::Vector6d => Value::Vector6d(std::array::from_fn(f64_at)),
            FieldType::Vector6Int32 => Value::Vector6Int32(std::array::from_fn(|i| u32_at(i) as i32)),
            FieldType::Vector6Uint32 => Value::Vector6Uint32(std::array::from_fn(u32_at)),
        }
    }

    /// The value as a double, where it is a scalar number.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Bool(b) => Some(b as u8 as f64),
            Value::Uint8(v) => Some(v.into()),
            Value::Uint32(v) => Some(v.into()),
            Value::Uint64(v) => Some(v as f64),
            Value::Int32(v) => Some(v.into()),
            Value::Double(v) => Some(v),
            _ => None,
        }
    }

    /// The value as six doubles, where it is a `VECTOR6D`.
    pub fn as_vector6d(&self) -> Option<[f64; 6]> {
        match *self {
            Value::Vector6d(v) => Some(v),
            _ => None,
        }
    }
}

/// A set-up recipe: its id and its fields, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    /// The id the controller gave it (1..=255).
    pub id: u8,
    /// Field names, as asked.
    pub names: Vec<String>,
    /// Their types, as answered.
    pub types: Vec<FieldType>,
}

impl Recipe {
    /// Bytes of one data package's values.
    pub fn data_size(&self) -> usize {
        self.types.iter().map(|t| t.size()).sum()
    }

    /// Decodes a data package's values (after the recipe id).
    pub fn decode(&self, bytes: &[u8]) -> Result<Vec<Value>, ProtocolError> {
        if bytes.len() != self.data_size() {
            return Err(ProtocolError::PayloadSize {
                what: "data package",
                expected: format!("{} for recipe {}", self.data_size(), self.id),
                got: bytes.len(),
            });
        }
        let mut at = 0;
        Ok(self
            .types
            .iter()
            .map(|&t| {
                let v = Value::decode(t, &bytes[at..]);
                at += t.size();
                v
            })
            .collect())
    }

    /// Appends a data package of `values` (recipe id first).
    pub fn encode(&self, values: &[Value], out: &mut Vec<u8>) -> Result<(), ProtocolError> {
        if values.len() != self.types.len() {
            return Err(ProtocolError::Mismatch(format!("{} values for {} fields", values.len(), self.types.len())));
        }
        let mut payload = Vec::with_capacity(1 + self.data_size());
        payload.push(self.id);
        for (i, (v, t)) in values.iter().zip(&self.types).enumerate() {
            if v.field_type() != *t {
                return Err(ProtocolError::Mismatch(format!(
                    "'{}' is {}, given {}",
                    self.names[i],
                    t.name(),
                    v.field_type().name()
                )));
            }
            v.encode(&mut payload);
        }
        encode_packet(PacketType::DataPackage, &payload, out)
    }
}

/// A text message's severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Level {
    /// 0.
    Exception = 0,
    /// 1.
    Error = 1,
    /// 2.
    Warning = 2,
    /// 3.
    Info = 3,
}

/// A text message (protocol version 2 layout, both directions).
#[derive(Debug, Clone, PartialEq)]
pub struct TextMessage {
    /// The text.
    pub message: String,
    /// Who sent it.
    pub source: String,
    /// Severity (0 exception … 3 info; other values are passed on).
    pub level: u8,
}

impl TextMessage {
    fn encode(&self, out: &mut Vec<u8>) {
        let clip = |s: &str| {
            let mut end = s.len().min(255);
            while !s.is_char_boundary(end) {
                end -= 1;
            }
            s.as_bytes()[..end].to_vec()
        };
        let (m, s) = (clip(&self.message), clip(&self.source));
        out.push(m.len() as u8);
        out.extend_from_slice(&m);
        out.push(s.len() as u8);
        out.extend_from_slice(&s);
        out.push(self.level);
    }

    fn decode(p: &[u8]) -> Result<Self, ProtocolError> {
        let short = || ProtocolError::PayloadSize {
            what: "text message",
            expected: "its declared lengths + 3".into(),
            got: p.len(),
        };
        let m_len = usize::from(*p.first().ok_or_else(short)?);
        let message = p.get(1..1 + m_len).ok_or_else(short)?;
        let s_len = usize::from(*p.get(1 + m_len).ok_or_else(short)?);
        let source = p.get(2 + m_len..2 + m_len + s_len).ok_or_else(short)?;
        let level = *p.get(2 + m_len + s_len).ok_or_else(short)?;
        if p.len() != 3 + m_len + s_len {
            return Err(short());
        }
        Ok(Self {
            message: String::from_utf8_lossy(message).into_owned(),
            source: String::from_utf8_lossy(source).into_owned(),
            level,
        })
    }
}

/// A controller's software version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerVersion {
    /// Major (5 for e-series).
    pub major: u32,
    /// Minor.
    pub minor: u32,
    /// Bugfix.
    pub bugfix: u32,
    /// Build.
    pub build: u32,
}

fn names(p: &[u8], what: &'static str) -> Result<Vec<String>, ProtocolError> {
    let s = std::str::from_utf8(p).map_err(|_| ProtocolError::BadText(what))?;
    // A trailing comma ends the list (SDU's ur_rtde sends "a,b,"), as a controller reads it.
    let s = s.strip_suffix(',').unwrap_or(s);
    Ok(if s.is_empty() { vec![] } else { s.split(',').map(str::to_string).collect() })
}

fn exact(what: &'static str, p: &[u8], n: usize) -> Result<(), ProtocolError> {
    if p.len() != n {
        return Err(ProtocolError::PayloadSize { what, expected: n.to_string(), got: p.len() });
    }
    Ok(())
}

/// A packet from client to controller.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// Use this protocol version.
    ProtocolVersion(u16),
    /// What is the controller's version?
    ControllerVersion,
    /// Stream these outputs at this frequency.
    SetupOutputs {
        /// Hz.
        frequency: f64,
        /// Field names.
        names: Vec<String>,
    },
    /// Take these inputs.
    SetupInputs {
        /// Field names.
        names: Vec<String>,
    },
    /// Start streaming.
    Start,
    /// Pause streaming.
    Pause,
    /// Input values of a recipe.
    Data {
        /// The input recipe's id.
        recipe: u8,
        /// The encoded values.
        bytes: Vec<u8>,
    },
    /// A message to the controller's log.
    Text(TextMessage),
}

impl Request {
    /// Decodes a request packet's payload.
    pub fn decode(kind: PacketType, p: &[u8]) -> Result<Self, ProtocolError> {
        Ok(match kind {
            PacketType::RequestProtocolVersion => {
                exact("protocol version request", p, 2)?;
                Request::ProtocolVersion(u16::from_be_bytes([p[0], p[1]]))
            }
            PacketType::GetUrcontrolVersion => {
                exact("controller version request", p, 0)?;
                Request::ControllerVersion
            }
            PacketType::SetupOutputs => {
                if p.len() < 8 {
                    return Err(ProtocolError::PayloadSize {
                        what: "output setup",
                        expected: "at least 8".into(),
                        got: p.len(),
                    });
                }
                let frequency = f64::from_be_bytes(p[..8].try_into().expect("8 bytes"));
                Request::SetupOutputs { frequency, names: names(&p[8..], "output setup")? }
            }
            PacketType::SetupInputs => Request::SetupInputs { names: names(p, "input setup")? },
            PacketType::Start => {
                exact("start", p, 0)?;
                Request::Start
            }
            PacketType::Pause => {
                exact("pause", p, 0)?;
                Request::Pause
            }
            PacketType::DataPackage => match p.split_first() {
                Some((&recipe, rest)) => Request::Data { recipe, bytes: rest.to_vec() },
                None => {
                    return Err(ProtocolError::PayloadSize {
                        what: "data package",
                        expected: "at least 1".into(),
                        got: 0,
                    });
                }
            },
            PacketType::TextMessage => Request::Text(TextMessage::decode(p)?),
        })
    }

    /// Appends the request as a packet.
    pub fn encode(&self, out: &mut Vec<u8>) -> Result<(), ProtocolError> {
        let mut p = vec![];
        let kind = match self {
            Request::ProtocolVersion(v) => {
                p.extend_from_slice(&v.to_be_bytes());
                PacketType::RequestProtocolVersion
            }
            Request::ControllerVersion => PacketType::GetUrcontrolVersion,
            Request::SetupOutputs { frequency, names } => {
                p.extend_from_slice(&frequency.to_be_bytes());
                p.extend_from_slice(names.join(",").as_bytes());
                PacketType::SetupOutputs
            }
            Request::SetupInputs { names } => {
                p.extend_from_slice(names.join(",").as_bytes());
                PacketType::SetupInputs
            }
            Request::Start => PacketType::Start,
            Request::Pause => PacketType::Pause,
            Request::Data { recipe, bytes } => {
                p.push(*recipe);
                p.extend_from_slice(bytes);
                PacketType::DataPackage
            }
            Request::Text(t) => {
                t.encode(&mut p);
                PacketType::TextMessage
            }
        };
        encode_packet(kind, &p, out)
    }
}

/// A packet from controller to client.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    /// The protocol version was accepted or not.
    ProtocolVersion {
        /// Accepted.
        accepted: bool,
    },
    /// The controller's version.
    ControllerVersion(ControllerVersion),
    /// The output recipe: its id (0: refused) and each field's type or [`NOT_FOUND`].
    SetupOutputs {
        /// The recipe id.
        recipe: u8,
        /// Type names or tokens.
        types: Vec<String>,
    },
    /// The input recipe: its id (0: refused) and each field's type, [`NOT_FOUND`] or [`IN_USE`].
    SetupInputs {
        /// The recipe id.
        recipe: u8,
        /// Type names or tokens.
        types: Vec<String>,
    },
    /// Streaming started or not.
    Start {
        /// Accepted.
        accepted: bool,
    },
    /// Streaming paused or not.
    Pause {
        /// Accepted.
        accepted: bool,
    },
    /// Output values of the recipe.
    Data {
        /// The output recipe's id.
        recipe: u8,
        /// The encoded values.
        bytes: Vec<u8>,
    },
    /// A message from the controller.
    Text(TextMessage),
}

impl Reply {
    /// Decodes a reply packet's payload.
    pub fn decode(kind: PacketType, p: &[u8]) -> Result<Self, ProtocolError> {
        let flag = |what: &'static str| -> Result<bool, ProtocolError> {
            exact(what, p, 1)?;
            Ok(p[0] != 0)
        };
        let recipe = |what: &'static str| -> Result<(u8, Vec<String>), ProtocolError> {
            let (&id, rest) =
                p.split_first().ok_or(ProtocolError::PayloadSize { what, expected: "at least 1".into(), got: 0 })?;
            Ok((id, names(rest, what)?))
        };
        Ok(match kind {
            PacketType::RequestProtocolVersion => Reply::ProtocolVersion { accepted: flag("protocol version reply")? },
            PacketType::GetUrcontrolVersion => {
                exact("controller version", p, 16)?;
                let u = |i: usize| u32::from_be_bytes(p[4 * i..4 * i + 4].try_into().expect("4 bytes"));
                Reply::ControllerVersion(ControllerVersion { major: u(0), minor: u(1), bugfix: u(2), build: u(3) })
            }
            PacketType::SetupOutputs => {
                let (recipe, types) = recipe("output setup reply")?;
                Reply::SetupOutputs { recipe, types }
            }
            PacketType::SetupInputs => {
                let (recipe, types) = recipe("input setup reply")?;
                Reply::SetupInputs { recipe, types }
            }
            PacketType::Start => Reply::Start { accepted: flag("start reply")? },
            PacketType::Pause => Reply::Pause { accepted: flag("pause reply")? },
            PacketType::DataPackage => {
                let (&recipe, rest) = p.split_first().ok_or(ProtocolError::PayloadSize {
                    what: "data package",
                    expected: "at least 1".into(),
                    got: 0,
                })?;
                Reply::Data { recipe, bytes: rest.to_vec() }
            }
            PacketType::TextMessage => Reply::Text(TextMessage::decode(p)?),
        })
    }

    /// Appends the reply as a packet.
    pub fn encode(&self, out: &mut Vec<u8>) -> Result<(), ProtocolError> {
        let mut p = vec![];
        let kind = match self {
            Reply::ProtocolVersion { accepted } => {
                p.push(*accepted as u8);
                PacketType::RequestProtocolVersion
            }
            Reply::ControllerVersion(v) => {
                for x in [v.major, v.minor, v.bugfix, v.build] {
                    p.extend_from_slice(&x.to_be_bytes());
                }
                PacketType::GetUrcontrolVersion
            }
            Reply::SetupOutputs { recipe, types } | Reply::SetupInputs { recipe, types } => {
                p.push(*recipe);
                p.extend_from_slice(types.join(",").as_bytes());
                if matches!(self, Reply::SetupOutputs { .. }) {
                    PacketType::SetupOutputs
                } else {
                    PacketType::SetupInputs
                }
            }
            Reply::Start { accepted } => {
                p.push(*accepted as u8);
                PacketType::Start
            }
            Reply::Pause { accepted } => {
                p.push(*accepted as u8);
                PacketType::Pause
            }
            Reply::Data { recipe, bytes } => {
                p.push(*recipe);
                p.extend_from_slice(bytes);
                PacketType::DataPackage
            }
            Reply::Text(t) => {
                t.encode(&mut p);
                PacketType::TextMessage
            }
        };
        encode_packet(kind, &p, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(bytes: &[u8]) -> Vec<Result<(PacketType, Vec<u8>), ProtocolError>> {
        let mut f = Framer::new();
        f.push(bytes);
        let mut out = vec![];
        loop {
            match f.next_packet() {
                Ok(Some(p)) => out.push(Ok(p)),
                Ok(None) => break,
                Err(e) => {
                    let fatal = e.is_fatal();
                    out.push(Err(e));
                    if fatal {
                        break;
                    }
                }
            }
        }
        out
    }

    #[test]
    fn requests_and_replies_round_trip_through_the_framer() {
        let requests = [
            Request::ProtocolVersion(2),
            Request::ControllerVersion,
            Request::SetupOutputs { frequency: 500.0, names: vec!["timestamp".into(), "actual_q".into()] },
            Request::SetupInputs { names: vec!["input_double_register_24".into()] },
            Request::Start,
            Request::Pause,
            Request::Data { recipe: 1, bytes: 1.5f64.to_be_bytes().to_vec() },
            Request::Text(TextMessage { message: "hello".into(), source: "isochron".into(), level: Level::Info as u8 }),
        ];
        let mut wire = vec![];
        for r in &requests {
            r.encode(&mut wire).unwrap();
        }
        let back: Vec<Request> =
            frame(&wire).into_iter().map(|p| p.unwrap()).map(|(k, p)| Request::decode(k, &p).unwrap()).collect();
        assert_eq!(back, requests);

        let replies = [
            Reply::ProtocolVersion { accepted: true },
            Reply::ControllerVersion(ControllerVersion { major: 5, minor: 15, bugfix: 0, build: 1 }),
            Reply::SetupOutputs { recipe: 1, types: vec!["DOUBLE".into(), NOT_FOUND.into()] },
            Reply::SetupInputs { recipe: 0, types: vec![IN_USE.into()] },
            Reply::Start { accepted: true },
            Reply::Data { recipe: 1, bytes: vec![0; 8] },
        ];
        let mut wire = vec![];
        for r in &replies {
            r.encode(&mut wire).unwrap();
        }
        let back: Vec<Reply> =
            frame(&wire).into_iter().map(|p| p.unwrap()).map(|(k, p)| Reply::decode(k, &p).unwrap()).collect();
        assert_eq!(back, replies);
    }

    #[test]
    fn a_recipe_encodes_and_decodes_every_type() {
        let values = [
            Value::Bool(true),
            Value::Uint8(7),
            Value::Uint32(70_000),
            Value::Uint64(1 << 40),
            Value::Int32(-5),
            Value::Double(-0.25),
            Value::Vector3d([1.0, 2.0, 3.0]),
            Value::Vector6d([0.1, -0.2, 0.3, -0.4, 0.5, -0.6]),
            Value::Vector6Int32([-1, 2, -3, 4, -5, 6]),
            Value::Vector6Uint32([1, 2, 3, 4, 5, u32::MAX]),
        ];
        let recipe = Recipe {
            id: 3,
            names: (0..values.len()).map(|i| format!("f{i}")).collect(),
            types: values.iter().map(Value::field_type).collect(),
        };
        let mut wire = vec![];
        recipe.encode(&values, &mut wire).unwrap();
        let (kind, payload) = frame(&wire).remove(0).unwrap();
        let Reply::Data { recipe: id, bytes } = Reply::decode(kind, &payload).unwrap() else { panic!() };
        assert_eq!(id, 3);
        assert_eq!(recipe.decode(&bytes).unwrap(), values);
        let err = recipe.decode(&bytes[1..]).unwrap_err();
        assert!(err.to_string().contains("data package"), "{err}");
        let err = recipe.encode(&values[1..], &mut vec![]).unwrap_err();
        assert!(matches!(err, ProtocolError::Mismatch(_)));
        for t in FieldType::ALL {
            assert_eq!(FieldType::from_name(t.name()), Some(t));
        }
    }

    #[test]
    fn malformed_packets_are_named_errors() {
        // A size below the header: fatal.
        assert_eq!(frame(&[0, 2, b'V']), [Err(ProtocolError::BadSize(2))]);
        // An unknown type is consumed; the next packet still frames.
        let mut wire = vec![0, 4, b'X', 9];
        Request::Start.encode(&mut wire).unwrap();
        let got = frame(&wire);
        assert_eq!(got[0], Err(ProtocolError::UnknownType { kind: b'X', size: 4 }));
        assert_eq!(got[1], Ok((PacketType::Start, vec![])));
        // A truncated packet waits for the rest.
        assert!(frame(&[0, 10, b'U', 1]).is_empty());
        // Payloads of the wrong length.
        assert!(Request::decode(PacketType::RequestProtocolVersion, &[0]).is_err());
        assert!(Reply::decode(PacketType::GetUrcontrolVersion, &[0; 15]).is_err());
        assert!(Request::decode(PacketType::SetupOutputs, &[0; 7]).is_err());
        assert!(Request::decode(PacketType::TextMessage, &[200, b'a']).is_err());
        assert!(Request::decode(PacketType::SetupInputs, &[0xff, 0xfe]).is_err());
        // A trailing comma ends the list; an empty name inside it stays (and is not found).
        let names = |p: &[u8]| match Request::decode(PacketType::SetupInputs, p).unwrap() {
            Request::SetupInputs { names } => names,
            _ => unreachable!(),
        };
        assert_eq!(names(b"a,b,"), ["a", "b"]);
        assert_eq!(names(b"a,,b"), ["a", "", "b"]);
        assert!(matches!(
            encode_packet(PacketType::DataPackage, &vec![0; 70_000], &mut vec![]),
            Err(ProtocolError::TooLong(_))
        ));
    }

    /// Property: no byte stream makes the framer or the decoders panic, and whatever frames
    /// re-encodes to the same bytes.
    #[test]
    fn random_byte_streams_never_panic() {
        let mut rng = fastrand::Rng::with_seed(7);
        let mut valid = vec![];
        Request::SetupOutputs { frequency: 125.0, names: vec!["actual_q".into()] }.encode(&mut valid).unwrap();
        Reply::Text(TextMessage { message: "m".into(), source: "s".into(), level: 1 }).encode(&mut valid).unwrap();
        for case in 0..20_000 {
            let bytes: Vec<u8> = if case % 2 == 0 {
                (0..rng.usize(0..64)).map(|_| rng.u8(..)).collect()
            } else {
                // A valid stream with a few bytes flipped: closer to what a parser meets.
                let mut b = valid.clone();
                for _ in 0..rng.usize(1..4) {
                    let i = rng.usize(..b.len());
                    b[i] = rng.u8(..);
                }
                b
            };
            for (kind, payload) in frame(&bytes).into_iter().flatten() {
                let _ = Request::decode(kind, &payload);
                if let Ok(r) = Reply::decode(kind, &payload) {
                    let mut again = vec![];
                    let exact = matches!(
                        r,
                        Reply::Data { .. }
                            | Reply::SetupOutputs { .. }
                            | Reply::SetupInputs { .. }
                            | Reply::ControllerVersion(_)
                    );
                    let trailing_comma = payload.last() == Some(&b',');
                    if exact && !trailing_comma && r.encode(&mut again).is_ok() {
                        assert_eq!(&again[HEADER..], &payload[..], "{r:?}");
                    }
                }
                let recipe = Recipe { id: 1, names: vec!["a".into()], types: vec![FieldType::Vector6d] };
                let _ = recipe.decode(&payload);
            }
        }
    }
}
