//! A TCP listener on its own thread, stopped and joined when dropped: the accept loop the RTDE
//! server, the URScript listener and the dashboard each run.

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

pub(crate) struct Listener {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Listener {
    /// Binds `addr` and hands each accepted connection (blocking) to `on_connection` on the
    /// accepting thread `name`, with the stop flag that is set when the listener is dropped.
    pub(crate) fn start(
        addr: &str,
        name: &str,
        mut on_connection: impl FnMut(TcpStream, SocketAddr, &Arc<AtomicBool>) + Send + 'static,
    ) -> std::io::Result<Self> {
        let listener = TcpListener::bind(addr)?;
        let local = listener.local_addr()?;
        listener.set_nonblocking(true)?;
        let stop = Arc::new(AtomicBool::new(false));
        let stop_thread = stop.clone();
        let label = name.to_string();
        let handle = std::thread::Builder::new().name(label.clone()).spawn(move || {
            while !stop_thread.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((stream, peer)) => match stream.set_nonblocking(false) {
                        Ok(()) => on_connection(stream, peer, &stop_thread),
                        // A nonblocking stream would break the blocking reads of every server.
                        Err(e) => tracing::warn!("{label}: {peer} turned away: {e}"),
                    },
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        std::thread::sleep(Duration::from_millis(5))
                    }
                    Err(e) => {
                        tracing::warn!("{label}: accept failed: {e}");
                        std::thread::sleep(Duration::from_millis(50));
                    }
                }
            }
        })?;
        Ok(Self { addr: local, stop, handle: Some(handle) })
    }

    /// The address it listens on.
    pub(crate) fn local_addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for Listener {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            // The accept thread only logs; one that panicked has nothing left to hand back.
            let _ = h.join();
        }
    }
}
