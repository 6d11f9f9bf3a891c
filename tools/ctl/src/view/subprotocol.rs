//! Every Foxglove client joins the live view, whichever name of the protocol it offers.
//!
//! The Foxglove WebSocket protocol goes by two subprotocol names: `foxglove.sdk.v1`, the only
//! one the SDK's server accepts, and `foxglove.websocket.v1`, the only one that
//! `@foxglove/ws-protocol`'s `FoxgloveClient` and older Lichtblick and PlotJuggler builds offer.
//! The messages are the same under both. So the view listens in front of the SDK's server: it
//! reads each client's upgrade request, and where the client offers only the older name it asks
//! the server for the newer one and answers the client with the name it offered; from then on it
//! copies the bytes both ways untouched. `Sec-WebSocket-Accept` answers the client's key alone,
//! so the handshake stays valid.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};

/// The subprotocol the SDK's server accepts.
pub const SDK: &str = "foxglove.sdk.v1";
/// The protocol's older name, which some clients offer alone.
pub const LEGACY: &str = "foxglove.websocket.v1";

/// The longest handshake head read (a browser's is under 2 KiB).
const MAX_HEAD: usize = 16 * 1024;

/// Serves `listener`'s clients through to the SDK's server at `upstream` until `stop` is set,
/// each on a thread of its own.
pub fn serve(
    listener: TcpListener,
    upstream: SocketAddr,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>> {
    listener.set_nonblocking(true).context("cannot poll the view's listener")?;
    std::thread::Builder::new()
        .name("view-front".into())
        .spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((client, peer)) => {
                        let spawned = std::thread::Builder::new().name("view-client".into()).spawn(move || {
                            if let Err(e) = relay(client, upstream) {
                                eprintln!("isochronctl view: client {peer}: {e:#}");
                            }
                        });
                        if let Err(e) = spawned {
                            eprintln!("isochronctl view: cannot serve client {peer}: {e}");
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    Err(e) => eprintln!("isochronctl view: cannot accept a client: {e}"),
                }
            }
        })
        .context("cannot start the view's listener thread")
}

/// Reads up to the end of an HTTP head (`\r\n\r\n`); returns the head and what came after it.
fn read_head(stream: &mut TcpStream) -> Result<(Vec<u8>, Vec<u8>)> {
    let mut buf = Vec::with_capacity(2048);
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            return Ok((buf, rest));
        }
        if buf.len() > MAX_HEAD {
            bail!("a handshake head over {MAX_HEAD} bytes");
        }
        let n = stream.read(&mut chunk)?;
        if n == 0 {
            bail!("the connection closed during the handshake");
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// The subprotocols a request offers (its `Sec-WebSocket-Protocol` lists).
fn offered(head: &[u8]) -> Result<Vec<String>> {
    let mut headers = [httparse::EMPTY_HEADER; 64];
    let mut req = httparse::Request::new(&mut headers);
    match req.parse(head).context("a malformed handshake")? {
        httparse::Status::Complete(_) => {}
        httparse::Status::Partial => bail!("an incomplete handshake"),
    }
    Ok(req
        .headers
        .iter()
        .filter(|h| h.name.eq_ignore_ascii_case("sec-websocket-protocol"))
        .flat_map(|h| String::from_utf8_lossy(h.value).split(',').map(|p| p.trim().to_string()).collect::<Vec<_>>())
        .collect())
}

/// `head` with every `Sec-WebSocket-Protocol` header replaced by one naming `protocol`.
fn with_protocol(head: &[u8], protocol: &str) -> Vec<u8> {
    let text = String::from_utf8_lossy(head);
    let mut out = String::with_capacity(text.len());
    for line in text.split_inclusive("\r\n") {
        let is_protocol =
            line.split_once(':').is_some_and(|(name, _)| name.trim().eq_ignore_ascii_case("sec-websocket-protocol"));
        if is_protocol {
            out.push_str(&format!("Sec-WebSocket-Protocol: {protocol}\r\n"));
        } else {
            out.push_str(line);
        }
    }
    out.into_bytes()
}

/// One client: the handshake, renamed where the client offers only the older name, then the
/// bytes both ways until either side closes.
fn relay(mut client: TcpStream, upstream: SocketAddr) -> Result<()> {
    // The listener polls; its clients block.
    client.set_nonblocking(false)?;
    let (head, rest) = read_head(&mut client)?;
    let offers = offered(&head)?;
    let rename = !offers.iter().any(|p| p == SDK) && offers.iter().any(|p| p == LEGACY);
    let mut server =
        TcpStream::connect(upstream).with_context(|| format!("cannot reach the view's server at {upstream}"))?;
    server.write_all(&if rename { with_protocol(&head, SDK) } else { head })?;
    server.write_all(&rest)?;
    let (reply, rest) = read_head(&mut server)?;
    client.write_all(&if rename { with_protocol(&reply, LEGACY) } else { reply })?;
    client.write_all(&rest)?;
    for s in [&client, &server] {
        s.set_nodelay(true)?;
    }
    let (mut client_in, mut server_out) = (client.try_clone()?, server.try_clone()?);
    let upward = std::thread::Builder::new().name("view-upward".into()).spawn(move || {
        // Either side closing ends both directions.
        let _ = std::io::copy(&mut client_in, &mut server_out);
        let _ = server_out.shutdown(Shutdown::Both);
    })?;
    // Copy errors are the connection closing: nothing to report.
    let _ = std::io::copy(&mut server, &mut client);
    let _ = client.shutdown(Shutdown::Both);
    let _ = upward.join();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_protocol_header_is_renamed_and_nothing_else_changes() {
        let head = b"GET / HTTP/1.1\r\nHost: x\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\nSec-WebSocket-Key: abc\r\n\r\n";
        assert_eq!(offered(head).unwrap(), [LEGACY]);
        let renamed = String::from_utf8(with_protocol(head, SDK)).unwrap();
        assert_eq!(
            renamed,
            "GET / HTTP/1.1\r\nHost: x\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\nSec-WebSocket-Key: abc\r\n\r\n"
        );
        let both = b"GET / HTTP/1.1\r\nsec-websocket-protocol: foxglove.websocket.v1, foxglove.sdk.v1\r\n\r\n";
        assert_eq!(offered(both).unwrap(), [LEGACY, SDK]);
        assert!(offered(b"NOT HTTP\r\n\r\n").is_err());
    }
}
