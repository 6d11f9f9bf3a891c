//! systemd notifications. READY/STATUS/STOPPING/RELOADING go through `sd-notify` from the
//! main thread; the watchdog ping comes from the loop itself (a stalled loop must trip it), so
//! it uses a socket connected at start-up and a fixed message: no allocation in the loop.

use std::os::unix::net::UnixDatagram;

pub struct Watchdog {
    socket: UnixDatagram,
    /// Ping every this many ns (half of WatchdogSec).
    pub interval_ns: u64,
}

impl Watchdog {
    /// Connects to $NOTIFY_SOCKET when systemd asked for a watchdog.
    pub fn from_env() -> Option<Self> {
        let mut usec = 0;
        if !sd_notify::watchdog_enabled(false, &mut usec) || usec == 0 {
            return None;
        }
        let path = std::env::var("NOTIFY_SOCKET").ok()?;
        let socket = UnixDatagram::unbound().ok()?;
        let connected = if let Some(name) = path.strip_prefix('@') {
            use std::os::linux::net::SocketAddrExt;
            let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).ok()?;
            socket.connect_addr(&addr)
        } else {
            socket.connect(&path)
        };
        connected.ok()?;
        Some(Self { socket, interval_ns: usec * 1000 / 2 })
    }

    /// The loop's watchdog: a fixed datagram on the connected socket, no allocation.
    pub fn into_runtime(self) -> isochron_runtime::Watchdog {
        let socket = self.socket;
        isochron_runtime::Watchdog {
            interval_ns: self.interval_ns,
            // A ping that does not arrive is what the watchdog is for: systemd restarts a daemon
            // it stops hearing. (Logging here would allocate in the loop.)
            ping: Box::new(move || {
                let _ = socket.send(b"WATCHDOG=1");
            }),
        }
    }
}

/// Tells systemd (a no-op outside it, without $NOTIFY_SOCKET); a message that does not arrive
/// is logged, since a unit of `Type=notify` waits for READY.
fn notify(what: &str, states: &[sd_notify::NotifyState]) {
    if let Err(e) = sd_notify::notify(false, states) {
        tracing::warn!("systemd did not get {what}: {e}");
    }
}

pub fn ready(status: &str) {
    notify("READY", &[sd_notify::NotifyState::Ready, sd_notify::NotifyState::Status(status)]);
}

pub fn status(status: &str) {
    notify("STATUS", &[sd_notify::NotifyState::Status(status)]);
}

pub fn reloading() {
    notify("RELOADING", &[sd_notify::NotifyState::Reloading]);
}

pub fn reloaded() {
    notify("READY after the reload", &[sd_notify::NotifyState::Ready]);
}

pub fn stopping() {
    notify("STOPPING", &[sd_notify::NotifyState::Stopping]);
}
