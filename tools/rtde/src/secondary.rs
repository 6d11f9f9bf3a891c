//! The secondary interface (TCP 30002), for URScript: a client that uploads a program, and the
//! listener the simulator receives programs with.
//!
//! A controller runs what arrives on 30002 as a program; the connection carries no answer
//! (the program's effect shows in `runtime_state` and its `textmsg` in the log).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use crate::listener::Listener;

/// The secondary interface's port on a UR controller.
pub const PORT: u16 = 30002;
/// The largest program the listener takes, bytes.
pub const MAX_SCRIPT: usize = 64 * 1024;

/// Uploads `script` to the controller at `addr` and closes the connection.
pub fn send_script(
    addr: impl ToSocketAddrs + std::fmt::Display,
    script: &str,
    timeout: Duration,
) -> std::io::Result<()> {
    let sock = addr
        .to_socket_addrs()?
        .next()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("{addr} resolves to nothing")))?;
    let mut s = TcpStream::connect_timeout(&sock, timeout)?;
    s.set_write_timeout(Some(timeout))?;
    s.write_all(script.as_bytes())?;
    if !script.ends_with('\n') {
        s.write_all(b"\n")?;
    }
    s.flush()
}

/// Receives programs on the secondary port and hands each to a callback (stopped when dropped).
pub struct ScriptListener {
    listener: Listener,
}

impl ScriptListener {
    /// Listens on `addr`; `on_script` gets each program once its sender closes the connection
    /// or pauses for 200 ms (a program larger than [`MAX_SCRIPT`] is cut there).
    pub fn start(addr: &str, on_script: impl Fn(String) + Send + 'static) -> std::io::Result<Self> {
        let listener = Listener::start(addr, "urscript", move |mut s, peer, _stop| {
            let _ = s.set_read_timeout(Some(Duration::from_millis(200)));
            let mut text = Vec::new();
            let mut buf = [0u8; 4096];
            let started = Instant::now();
            while text.len() < MAX_SCRIPT && started.elapsed() < Duration::from_secs(5) {
                match s.read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => text.extend_from_slice(&buf[..n]),
                    Err(_) => break,
                }
            }
            text.truncate(MAX_SCRIPT);
            tracing::info!("URScript: {} bytes from {peer}", text.len());
            on_script(String::from_utf8_lossy(&text).into_owned());
        })?;
        Ok(Self { listener })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.listener.local_addr()
    }
}
