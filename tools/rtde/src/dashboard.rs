//! The dashboard server (TCP 29999): one text line per command, one line per reply. A client
//! for it (`isochron-rtde dashboard …`), and the listener the simulator answers with.
//!
//! The commands the bridge's users need: `power on`, `power off`, `brake release`,
//! `unlock protective stop`, `play`, `stop`, and the queries `robotmode`, `safetystatus`,
//! `programState`.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::atomic::Ordering;
use std::time::Duration;

use crate::listener::Listener;

/// The dashboard's port on a UR controller.
pub const PORT: u16 = 29999;
/// The greeting a dashboard server sends on connect.
pub const BANNER: &str = "Connected: Universal Robots Dashboard Server";

/// Sends one command and returns the reply line.
pub fn command(addr: impl ToSocketAddrs + std::fmt::Display, cmd: &str, timeout: Duration) -> std::io::Result<String> {
    let sock = addr
        .to_socket_addrs()?
        .next()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("{addr} resolves to nothing")))?;
    let s = TcpStream::connect_timeout(&sock, timeout)?;
    s.set_read_timeout(Some(timeout))?;
    let mut reader = BufReader::new(s.try_clone()?);
    let mut banner = String::new();
    reader.read_line(&mut banner)?;
    (&s).write_all(format!("{}\n", cmd.trim()).as_bytes())?;
    let mut reply = String::new();
    reader.read_line(&mut reply)?;
    Ok(reply.trim_end().to_string())
}

/// Answers dashboard commands with a handler (command line → reply line); stopped when dropped.
pub struct DashboardListener {
    listener: Listener,
}

impl DashboardListener {
    /// Listens on `addr`; one connection at a time, each line answered by `handler`.
    pub fn start(addr: &str, handler: impl Fn(&str) -> String + Send + 'static) -> std::io::Result<Self> {
        let listener = Listener::start(addr, "dashboard", move |s, _peer, stop| {
            let _ = s.set_read_timeout(Some(Duration::from_millis(200)));
            let Ok(read) = s.try_clone() else { return };
            let mut reader = BufReader::new(read);
            let mut w = &s;
            if w.write_all(format!("{BANNER}\n").as_bytes()).is_err() {
                return;
            }
            let mut line = String::new();
            while !stop.load(Ordering::Relaxed) {
                line.clear();
                match reader.read_line(&mut line) {
                    Ok(0) => break,
                    Ok(_) => {
                        let cmd = line.trim();
                        if cmd == "quit" {
                            // The client is leaving: a goodbye it misses changes nothing.
                            let _ = w.write_all(b"Disconnected\n");
                            break;
                        }
                        let reply = handler(cmd);
                        if w.write_all(format!("{reply}\n").as_bytes()).is_err() {
                            break;
                        }
                    }
                    Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                    Err(_) => break,
                }
            }
        })?;
        Ok(Self { listener })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.listener.local_addr()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_gets_its_reply_line() {
        let l = DashboardListener::start("127.0.0.1:0", |c| format!("echo: {c}")).unwrap();
        let addr = l.local_addr();
        assert_eq!(command(addr, "robotmode", Duration::from_secs(2)).unwrap(), "echo: robotmode");
        assert_eq!(command(addr, "  power on ", Duration::from_secs(2)).unwrap(), "echo: power on");
    }
}
