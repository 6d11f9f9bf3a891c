//! The controller side of RTDE, for the simulator: answers negotiation and recipe setup as a
//! UR controller does, streams the output recipe at the requested frequency from a shared
//! [`RobotSnapshot`], and writes clients' input packages into shared [`InputRegisters`].
//!
//! Each package shows one state of the robot, once, as a UR controller's do: the states
//! published ([`Shared::publish_snapshot`]) are kept for [`RECENT_STATES`], and a connection
//! sends those that fall on its frequency's grid on the robot's clock (every one at the
//! states' own rate), in order, even when its thread or the simulation's was late, so that
//! the stream neither repeats nor skips a state; a simulation that stalls stalls the stream.
//! A server where no state was ever published (fed by [`Shared::update_snapshot`] alone)
//! sends the snapshot at its frequency on the wall clock.
//!
//! One thread per connection. Inputs belong to the connection that set them up: another
//! connection asking for one is answered [`IN_USE`]; a connection's inputs are released when it
//! closes. A malformed packet is answered with an error text message; one that breaks the
//! framing closes that connection, and the server serves the others on.

use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::fields::{self, REGISTERS, Register};
use crate::listener::Listener;
use crate::protocol::{
    ControllerVersion, FieldType, Framer, IN_USE, Level, MAX_FREQUENCY, NOT_FOUND, PROTOCOL_VERSION, ProtocolError,
    Recipe, Reply, Request, TextMessage, Value,
};

/// What the robot shows on its outputs, updated by the simulator.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSnapshot {
    /// Seconds since the controller started.
    pub timestamp: f64,
    /// Joint positions, rad.
    pub actual_q: [f64; 6],
    /// Joint velocities, rad/s.
    pub actual_qd: [f64; 6],
    /// The simulator's applied joint torques, N m (a real UR reports motor currents, A).
    pub actual_current: [f64; 6],
    /// The servo's target positions, rad.
    pub target_q: [f64; 6],
    /// The servo's target velocities, rad/s.
    pub target_qd: [f64; 6],
    /// The joint torques the controller applies, N m.
    pub target_moment: [f64; 6],
    /// Tool pose: position (m) and rotation vector (rad), base frame.
    pub actual_tcp_pose: [f64; 6],
    /// Tool twist: linear (m/s) and angular (rad/s) velocity.
    pub actual_tcp_speed: [f64; 6],
    /// `robot_mode` ([`fields::robot_mode`]).
    pub robot_mode: i32,
    /// `safety_mode` ([`fields::safety_mode`]).
    pub safety_mode: i32,
    /// `runtime_state` ([`fields::runtime_state`]).
    pub runtime_state: u32,
    /// Speed scaling, 0..1.
    pub speed_scaling: f64,
    /// `robot_status_bits`: 0 power on, 1 program running, 2 teach button, 3 power button.
    pub robot_status_bits: u32,
    /// `safety_status_bits`: 0 normal, 1 reduced, 2 protective stop, 3 recovery, 4 safeguard
    /// stop, 5 system e-stop, 6 robot e-stop, 7 emergency stopped, 8 violation, 9 fault, 10
    /// stopped due to safety.
    pub safety_status_bits: u32,
    /// Output int registers.
    pub output_int: [i32; REGISTERS],
    /// Output double registers.
    pub output_double: [f64; REGISTERS],
    /// Output bit registers 0..=127 (bit n is register n).
    pub output_bits: u128,
}

impl Default for RobotSnapshot {
    fn default() -> Self {
        Self {
            timestamp: 0.0,
            actual_q: [0.0; 6],
            actual_qd: [0.0; 6],
            actual_current: [0.0; 6],
            target_q: [0.0; 6],
            target_qd: [0.0; 6],
            target_moment: [0.0; 6],
            actual_tcp_pose: [0.0; 6],
            actual_tcp_speed: [0.0; 6],
            robot_mode: fields::robot_mode::RUNNING,
            safety_mode: fields::safety_mode::NORMAL,
            runtime_state: fields::runtime_state::STOPPED,
            speed_scaling: 1.0,
            robot_status_bits: 1,
            safety_status_bits: 1,
            output_int: [0; REGISTERS],
            output_double: [0.0; REGISTERS],
            output_bits: 0,
        }
    }
}

/// What clients wrote to the robot's inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct InputRegisters {
    /// Input int registers.
    pub int: [i32; REGISTERS],
    /// Input double registers.
    pub double: [f64; REGISTERS],
    /// Input bit registers 0..=127 (bit n is register n).
    pub bits: u128,
    /// `speed_slider_mask`.
    pub speed_slider_mask: u32,
    /// `speed_slider_fraction`.
    pub speed_slider_fraction: f64,
    /// Input data packages applied so far.
    pub packages: u64,
}

impl Default for InputRegisters {
    fn default() -> Self {
        Self {
            int: [0; REGISTERS],
            double: [0.0; REGISTERS],
            bits: 0,
            speed_slider_mask: 0,
            speed_slider_fraction: 1.0,
            packages: 0,
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A connection thread that panicked cannot have left these half-written: every update is
    // a plain store of values already decoded.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The state the server shares with the simulator.
pub struct Shared {
    snapshot: Mutex<RobotSnapshot>,
    /// The states published lately, numbered, oldest first.
    recent: Mutex<std::collections::VecDeque<(u64, RobotSnapshot)>>,
    /// States published so far.
    published: AtomicU64,
    inputs: Mutex<InputRegisters>,
    /// Input field name → the connection holding it.
    owners: Mutex<HashMap<String, u64>>,
    /// The version answered to clients.
    pub version: ControllerVersion,
}

impl Default for Shared {
    fn default() -> Self {
        Self {
            snapshot: Mutex::default(),
            recent: Mutex::default(),
            published: AtomicU64::new(0),
            inputs: Mutex::default(),
            owners: Mutex::default(),
            version: ControllerVersion { major: 5, minor: 15, bugfix: 0, build: 0 },
        }
    }
}

impl Shared {
    /// Changes what the outputs show in place.
    pub fn update_snapshot(&self, f: impl FnOnce(&mut RobotSnapshot)) {
        f(&mut lock(&self.snapshot));
    }

    /// Changes the outputs to the robot's next state: the packages due go out with it.
    pub fn publish_snapshot(&self, f: impl FnOnce(&mut RobotSnapshot)) {
        let state = {
            let mut s = lock(&self.snapshot);
            f(&mut s);
            s.clone()
        };
        let mut recent = lock(&self.recent);
        let n = self.published.fetch_add(1, Ordering::AcqRel) + 1;
        if recent.len() == RECENT_STATES {
            recent.pop_front();
        }
        recent.push_back((n, state));
    }

    /// The states kept that were published after state `after`, oldest first.
    fn states_after(&self, after: u64) -> Vec<(u64, RobotSnapshot)> {
        lock(&self.recent).iter().filter(|(n, _)| *n > after).cloned().collect()
    }

    /// What clients wrote to the inputs.
    pub fn inputs(&self) -> InputRegisters {
        lock(&self.inputs).clone()
    }

    /// Whether any client holds input `name`.
    pub fn input_held(&self, name: &str) -> bool {
        lock(&self.owners).contains_key(name)
    }
}

/// What an output field reads.
#[derive(Debug, Clone, Copy)]
enum Output {
    Named(&'static str),
    OutputRegister(Register),
    InputRegister(Register),
    InputBits(u32),
    OutputBits(u32),
}

fn resolve_output(name: &str) -> Option<(Output, FieldType)> {
    let t = fields::output_type(name)?;
    let out = match name {
        "input_bit_registers0_to_31" => Output::InputBits(0),
        "input_bit_registers32_to_63" => Output::InputBits(32),
        "output_bit_registers0_to_31" => Output::OutputBits(0),
        "output_bit_registers32_to_63" => Output::OutputBits(32),
        _ => match (fields::register(name, "output"), fields::register(name, "input")) {
            (Some(r), _) => Output::OutputRegister(r),
            (_, Some(r)) => Output::InputRegister(r),
            _ => Output::Named(fields::OUTPUTS.iter().find(|(n, _)| *n == name)?.0),
        },
    };
    Some((out, t))
}

fn read_output(o: Output, s: &RobotSnapshot, i: &InputRegisters) -> Value {
    let reg = |r: Register, ints: &[i32; REGISTERS], doubles: &[f64; REGISTERS], bits: u128| match r {
        Register::Int(n) => Value::Int32(ints[n]),
        Register::Double(n) => Value::Double(doubles[n]),
        Register::Bit(n) => Value::Bool(bits >> n & 1 == 1),
    };
    match o {
        Output::OutputRegister(r) => reg(r, &s.output_int, &s.output_double, s.output_bits),
        Output::InputRegister(r) => reg(r, &i.int, &i.double, i.bits),
        Output::InputBits(from) => Value::Uint32((i.bits >> from) as u32),
        Output::OutputBits(from) => Value::Uint32((s.output_bits >> from) as u32),
        Output::Named(n) => match n {
            "timestamp" => Value::Double(s.timestamp),
            "target_q" => Value::Vector6d(s.target_q),
            "target_qd" => Value::Vector6d(s.target_qd),
            "target_moment" => Value::Vector6d(s.target_moment),
            "actual_q" => Value::Vector6d(s.actual_q),
            "actual_qd" => Value::Vector6d(s.actual_qd),
            "actual_current" | "target_current" => Value::Vector6d(s.actual_current),
            "actual_TCP_pose" | "target_TCP_pose" => Value::Vector6d(s.actual_tcp_pose),
            "actual_TCP_speed" | "target_TCP_speed" => Value::Vector6d(s.actual_tcp_speed),
            "robot_mode" => Value::Int32(s.robot_mode),
            "joint_mode" => {
                Value::Vector6Int32([if s.robot_mode == fields::robot_mode::RUNNING { 253 } else { 255 }; 6])
            }
            "safety_mode" | "safety_status" => Value::Int32(s.safety_mode),
            "speed_scaling" => Value::Double(s.speed_scaling),
            "target_speed_fraction" => Value::Double(i.speed_slider_fraction),
            "runtime_state" => Value::Uint32(s.runtime_state),
            "robot_status_bits" => Value::Uint32(s.robot_status_bits),
            "safety_status_bits" => Value::Uint32(s.safety_status_bits),
            // Not modelled by the simulator: zero, of the guide's type.
            other => match fields::output_type(other) {
                Some(FieldType::Vector6d) => Value::Vector6d([0.0; 6]),
                _ => Value::Double(0.0),
            },
        },
    }
}

/// A running RTDE server (stopped when dropped).
pub struct Server {
    listener: Listener,
}

impl Server {
    /// Binds `addr` (e.g. `127.0.0.1:30004`) and serves `shared` until stopped.
    pub fn start(addr: &str, shared: Arc<Shared>) -> std::io::Result<Self> {
        let ids = AtomicU64::new(1);
        let listener = Listener::start(addr, "rtde-accept", move |stream, peer, stop| {
            let id = ids.fetch_add(1, Ordering::Relaxed);
            let (shared, stop) = (shared.clone(), stop.clone());
            let spawned = std::thread::Builder::new().name(format!("rtde-{id}")).spawn(move || {
                let mut c = Connection::new(id, stream, peer, shared);
                if let Err(e) = c.serve(&stop) {
                    tracing::info!("RTDE client {peer}: {e}");
                }
                c.release();
            });
            // The stream moved into the closure and is dropped with it: the client sees its
            // connection closed, and the log says why.
            if let Err(e) = spawned {
                tracing::error!("RTDE client {peer} turned away: no thread for its connection ({e})");
            }
        })?;
        Ok(Self { listener })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.listener.local_addr()
    }
}

/// Why a connection ended.
#[derive(Debug, thiserror::Error)]
enum End {
    #[error("closed")]
    Closed,
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("closed after a malformed packet: {0}")]
    Malformed(ProtocolError),
}

struct Connection {
    id: u64,
    stream: TcpStream,
    peer: SocketAddr,
    shared: Arc<Shared>,
    framer: Framer,
    outputs: Option<(Recipe, Vec<Output>, Duration)>,
    inputs: Vec<Recipe>,
    next_input_id: u8,
    started: bool,
    next_send: Instant,
    /// The last published state looked at, and the grid point (robot's time) of the last one
    /// sent.
    last_state: u64,
    last_stamp: Option<f64>,
    out: Vec<u8>,
}

/// While a package is due, how often its connection looks for the next state.
const STATE_POLL: Duration = Duration::from_micros(100);
/// How many published states the server keeps for connections that fall behind: 0.5 s at
/// 500 Hz.
pub const RECENT_STATES: usize = 250;

impl Connection {
    fn new(id: u64, stream: TcpStream, peer: SocketAddr, shared: Arc<Shared>) -> Self {
        // Latency only (Nagle would batch small packets): the protocol works without it.
        if let Err(e) = stream.set_nodelay(true) {
            tracing::debug!("RTDE client {peer}: TCP_NODELAY not set: {e}");
        }
        Self {
            id,
            stream,
            peer,
            shared,
            framer: Framer::new(),
            outputs: None,
            inputs: vec![],
            next_input_id: 1,
            started: false,
            next_send: Instant::now(),
            last_state: 0,
            last_stamp: None,
            out: Vec::with_capacity(1024),
        }
    }

    fn reply(&mut self, r: Reply) -> Result<(), End> {
        self.out.clear();
        r.encode(&mut self.out).map_err(End::Malformed)?;
        self.stream.write_all(&self.out)?;
        Ok(())
    }

    fn error_text(&mut self, message: String) -> Result<(), End> {
        tracing::warn!("RTDE client {}: {message}", self.peer);
        self.reply(Reply::Text(TextMessage { message, source: "isochron ur5e-sim".into(), level: Level::Error as u8 }))
    }

    /// Closes gently after a fatal error: ends the sending side, then reads and drops what the
    /// client still sends (for at most 200 ms) until it closes too. A socket closed with
    /// unread input sends a reset, and the client would lose the error text before it.
    fn linger(&mut self) {
        let _ = self.stream.flush();
        let _ = self.stream.shutdown(std::net::Shutdown::Write);
        let until = Instant::now() + Duration::from_millis(200);
        let mut buf = [0u8; 4096];
        while let Some(left) = until.checked_duration_since(Instant::now()) {
            match readable_within(&self.stream, left) {
                Ok(true) => match self.stream.read(&mut buf) {
                    Ok(0) => return,
                    Ok(_) => {}
                    Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted) => {}
                    Err(_) => return,
                },
                _ => return,
            }
        }
    }

    fn serve(&mut self, stop: &AtomicBool) -> Result<(), End> {
        let mut buf = [0u8; 4096];
        while !stop.load(Ordering::Relaxed) {
            let wait = if self.started {
                self.next_send.saturating_duration_since(Instant::now())
            } else {
                Duration::from_millis(100)
            };
            // Wait for input until the next package is due. ppoll, not SO_RCVTIMEO: the socket
            // timeout counts in kernel ticks (4–10 ms), too coarse for a 2 ms period.
            if !wait.is_zero() && readable_within(&self.stream, wait)? {
                match self.stream.read(&mut buf) {
                    Ok(0) => return Err(End::Closed),
                    Ok(n) => self.framer.push(&buf[..n]),
                    Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted) => {}
                    Err(e) => return Err(e.into()),
                }
            }
            loop {
                match self.framer.next_packet() {
                    Ok(Some((kind, payload))) => match Request::decode(kind, &payload) {
                        Ok(req) => self.handle(req)?,
                        Err(e) => self.error_text(format!("malformed {kind:?} packet: {e}"))?,
                    },
                    Ok(None) => break,
                    Err(e) if e.is_fatal() => {
                        // The connection is closed next either way; the error is returned.
                        let _ = self.error_text(format!("{e}; closing the connection"));
                        self.linger();
                        return Err(End::Malformed(e));
                    }
                    Err(e) => self.error_text(e.to_string())?,
                }
            }
            if self.started && Instant::now() >= self.next_send {
                self.send_when_the_next_state_comes()?;
            }
        }
        Ok(())
    }

    /// A package is due: every state published since the last one sent that falls on the
    /// frequency's grid on the robot's clock goes out, in order (none yet: the next poll). A
    /// server where no state was ever published (no simulation behind it) sends the snapshot
    /// as it is, on the wall clock's grid.
    fn send_when_the_next_state_comes(&mut self) -> Result<(), End> {
        let Some(period) = self.outputs.as_ref().map(|o| o.2) else { return Ok(()) };
        let now = Instant::now();
        if self.shared.published.load(Ordering::Acquire) == 0 {
            let snapshot = lock(&self.shared.snapshot).clone();
            self.send_outputs(&snapshot)?;
            // The next package on the grid; after a stall, skip ahead rather than burst.
            self.next_send += period;
            if self.next_send < now {
                self.next_send = now + period;
            }
            return Ok(());
        }
        let fresh = self.shared.states_after(self.last_state);
        if fresh.is_empty() {
            self.next_send = now + STATE_POLL;
            return Ok(());
        }
        let step = period.as_secs_f64();
        for (n, state) in fresh {
            self.last_state = n;
            // The first state at or past the next point of the grid (1 µs for the clock's
            // rounding); the grid moves on by a period, or to this state after a gap.
            let due = self.last_stamp.map(|t| t + step);
            if due.is_none_or(|d| state.timestamp >= d - 1e-6) {
                let d = due.unwrap_or(state.timestamp);
                self.last_stamp = Some(if state.timestamp - d < step { d } else { state.timestamp });
                self.send_outputs(&state)?;
            }
        }
        // Due a little before the state that follows a period on.
        self.next_send = now + period - (period / 4).min(Duration::from_micros(500));
        Ok(())
    }

    fn send_outputs(&mut self, s: &RobotSnapshot) -> Result<(), End> {
        let Some((recipe, outputs, _)) = &self.outputs else { return Ok(()) };
        let values: Vec<Value> = {
            let i = lock(&self.shared.inputs);
            outputs.iter().map(|&o| read_output(o, s, &i)).collect()
        };
        self.out.clear();
        recipe.encode(&values, &mut self.out).map_err(End::Malformed)?;
        self.stream.write_all(&self.out)?;
        Ok(())
    }

    fn handle(&mut self, req: Request) -> Result<(), End> {
        match req {
            Request::ProtocolVersion(v) => self.reply(Reply::ProtocolVersion { accepted: v == PROTOCOL_VERSION }),
            Request::ControllerVersion => self.reply(Reply::ControllerVersion(self.shared.version)),
            Request::SetupOutputs { frequency, names } => {
                if self.started {
                    self.error_text("output setup while streaming: pause first".into())?;
                    return self.reply(Reply::SetupOutputs { recipe: 0, types: vec![] });
                }
                let resolved: Vec<Option<(Output, FieldType)>> = names.iter().map(|n| resolve_output(n)).collect();
                let types: Vec<String> =
                    resolved.iter().map(|r| r.map(|(_, t)| t.name()).unwrap_or(NOT_FOUND).to_string()).collect();
                let valid_frequency = frequency.is_finite() && frequency > 0.0 && frequency <= MAX_FREQUENCY;
                if !valid_frequency {
                    self.error_text(format!("output frequency {frequency} Hz is outside (0, {MAX_FREQUENCY}]"))?;
                }
                if !valid_frequency || names.is_empty() || resolved.iter().any(Option::is_none) {
                    return self.reply(Reply::SetupOutputs { recipe: 0, types });
                }
                let (outputs, ftypes): (Vec<Output>, Vec<FieldType>) = resolved.into_iter().flatten().unzip();
                let recipe = Recipe { id: 1, names, types: ftypes };
                let period = Duration::from_secs_f64(1.0 / frequency);
                self.outputs = Some((recipe, outputs, period));
                self.reply(Reply::SetupOutputs { recipe: 1, types })
            }
            Request::SetupInputs { names } => {
                let mut owners = lock(&self.shared.owners);
                let types: Vec<String> = names
                    .iter()
                    .map(|n| match fields::input_type(n) {
                        None => NOT_FOUND.to_string(),
                        Some(_) if owners.get(n).is_some_and(|&o| o != self.id) => IN_USE.to_string(),
                        Some(t) => t.name().to_string(),
                    })
                    .collect();
                let refused = names.is_empty() || types.iter().any(|t| t == NOT_FOUND || t == IN_USE);
                if refused || self.next_input_id == 0 {
                    drop(owners);
                    return self.reply(Reply::SetupInputs { recipe: 0, types });
                }
                for n in &names {
                    owners.insert(n.clone(), self.id);
                }
                drop(owners);
                let id = self.next_input_id;
                self.next_input_id = self.next_input_id.wrapping_add(1);
                let ftypes = types.iter().filter_map(|t| FieldType::from_name(t)).collect();
                self.inputs.push(Recipe { id, names, types: ftypes });
                self.reply(Reply::SetupInputs { recipe: id, types })
            }
            Request::Start => {
                let ok = self.outputs.is_some();
                if ok {
                    self.started = true;
                    // From the newest state on.
                    self.next_send = Instant::now();
                    self.last_state = self.shared.published.load(Ordering::Acquire).saturating_sub(1);
                    self.last_stamp = None;
                }
                self.reply(Reply::Start { accepted: ok })
            }
            Request::Pause => {
                self.started = false;
                self.reply(Reply::Pause { accepted: true })
            }
            Request::Data { recipe, bytes } => {
                let Some(r) = self.inputs.iter().find(|r| r.id == recipe) else {
                    return self
                        .error_text(format!("input package for recipe {recipe}, which this client did not set up"));
                };
                match r.decode(&bytes) {
                    Ok(values) => {
                        let mut i = lock(&self.shared.inputs);
                        for (name, v) in r.names.iter().zip(values) {
                            write_input(&mut i, name, v);
                        }
                        i.packages += 1;
                        Ok(())
                    }
                    Err(e) => {
                        let e = e.to_string();
                        self.error_text(e)
                    }
                }
            }
            Request::Text(t) => {
                tracing::info!("RTDE client {} says ({}): {}", self.peer, t.source, t.message);
                Ok(())
            }
        }
    }

    /// Gives back this connection's inputs.
    fn release(&mut self) {
        lock(&self.shared.owners).retain(|_, o| *o != self.id);
    }
}

/// Whether `stream` has bytes (or a hang-up) to read within `wait`, to the microsecond.
fn readable_within(stream: &TcpStream, wait: Duration) -> std::io::Result<bool> {
    use std::os::fd::AsRawFd;
    let mut fd = libc::pollfd { fd: stream.as_raw_fd(), events: libc::POLLIN, revents: 0 };
    let ts = libc::timespec { tv_sec: wait.as_secs() as libc::time_t, tv_nsec: wait.subsec_nanos() as libc::c_long };
    // SAFETY: one valid pollfd for the duration of the call, a valid timespec, no signal mask.
    let n = unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
    if n < 0 {
        let e = std::io::Error::last_os_error();
        return if e.kind() == std::io::ErrorKind::Interrupted { Ok(false) } else { Err(e) };
    }
    Ok(n > 0)
}

fn write_input(i: &mut InputRegisters, name: &str, v: Value) {
    let set_bits = |bits: &mut u128, from: u32, word: u32| {
        *bits = (*bits & !((u32::MAX as u128) << from)) | ((word as u128) << from);
    };
    match (name, v) {
        ("speed_slider_mask", Value::Uint32(m)) => i.speed_slider_mask = m,
        ("speed_slider_fraction", Value::Double(f)) => i.speed_slider_fraction = f,
        ("input_bit_registers0_to_31", Value::Uint32(w)) => set_bits(&mut i.bits, 0, w),
        ("input_bit_registers32_to_63", Value::Uint32(w)) => set_bits(&mut i.bits, 32, w),
        _ => match (fields::register(name, "input"), v) {
            (Some(Register::Int(n)), Value::Int32(x)) => i.int[n] = x,
            (Some(Register::Double(n)), Value::Double(x)) => i.double[n] = x,
            (Some(Register::Bit(n)), Value::Bool(b)) => {
                i.bits = if b { i.bits | 1 << n } else { i.bits & !(1 << n) };
            }
            _ => {}
        },
    }
}
