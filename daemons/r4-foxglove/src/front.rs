//! Both names of Foxglove's WebSocket protocol: `foxglove.websocket.v1` and `foxglove.sdk.v1`.
//!
//! The `foxglove` crate (0.30.3, the newest) negotiates only `foxglove.sdk.v1` and
//! `foxglove.sdk.v1.1`, a fixed list in its handshake with no option to extend it, and answers
//! HTTP 400 to a client that offers only `foxglove.websocket.v1`: Foxglove's own protocol
//! client `@foxglove/ws-protocol` 0.8 by default, older Foxglove and Lichtblick builds. The two
//! names are one protocol (the SDK renamed ws-protocol's v1, messages unchanged). So r4-foxglove
//! listens itself and hands each connection to the crate's server on a loopback port: a
//! handshake offering `foxglove.websocket.v1` and no `foxglove.sdk.*` name goes in with that
//! name as `foxglove.sdk.v1`, and the server's answer comes back naming `foxglove.websocket.v1`;
//! after the handshake the bytes are copied both ways as they are. Any other handshake passes
//! unchanged. A thread per direction of each connection: a desk has a few clients.

use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};

/// The subprotocol of Foxglove's ws-protocol clients.
pub const WEBSOCKET_V1: &str = "foxglove.websocket.v1";
/// The same protocol as the `foxglove` crate's server names it.
pub const SDK_V1: &str = "foxglove.sdk.v1";
/// A handshake's head larger than this is not a browser's or a protocol client's.
const MAX_HEAD: usize = 64 * 1024;

/// Accepts connections on `listener` for ever (on a thread of its own), each handed to the
/// server at `upstream`.
pub fn serve(listener: TcpListener, upstream: SocketAddr) -> io::Result<()> {
    std::thread::Builder::new()
        .name("r4-foxglove-front".into())
        .spawn(move || {
            for client in listener.incoming().flatten() {
                let _ = std::thread::Builder::new()
                    .name("r4-foxglove-conn".into())
                    .spawn(move || {
                        // a client that hangs up or sends garbage only ends its own connection
                        let _ = relay(client, upstream);
                    });
            }
        })?;
    Ok(())
}

/// One connection: the handshake, renamed if need be, then bytes both ways.
fn relay(client: TcpStream, upstream: SocketAddr) -> io::Result<()> {
    client.set_nodelay(true)?;
    let mut client_in = client.try_clone()?;
    let (head, rest) = read_head(&mut client_in)?;
    let (head, renamed) = rename_offer(&head);
    let server = TcpStream::connect(upstream)?;
    server.set_nodelay(true)?;
    let mut server_in = server.try_clone()?;
    (&server).write_all(head.as_bytes())?;
    (&server).write_all(&rest)?;
    let (answer, rest) = read_head(&mut server_in)?;
    let answer = if renamed {
        rename_answer(&answer)
    } else {
        answer
    };
    (&client).write_all(answer.as_bytes())?;
    (&client).write_all(&rest)?;
    let up = {
        let (mut from, to) = (client_in, server.try_clone()?);
        std::thread::Builder::new()
            .name("r4-foxglove-up".into())
            .spawn(move || copy_then_shut(&mut from, &to))?
    };
    copy_then_shut(&mut server_in, &client);
    let _ = up.join();
    Ok(())
}

/// Copies until `from` ends, then ends writing to `to`.
fn copy_then_shut(from: &mut TcpStream, mut to: &TcpStream) {
    let _ = io::copy(from, &mut to);
    let _ = to.shutdown(Shutdown::Write);
    let _ = from.shutdown(Shutdown::Read);
}

/// An HTTP head (up to and with the blank line) and whatever came after it.
fn read_head(s: &mut TcpStream) -> io::Result<(String, Vec<u8>)> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            let head = String::from_utf8(buf)
                .map_err(|_| io::Error::new(io::ErrorKind::InvalidData, "a head not UTF-8"))?;
            return Ok((head, rest));
        }
        if buf.len() > MAX_HEAD {
            return Err(io::Error::new(io::ErrorKind::InvalidData, "head too long"));
        }
        let n = s.read(&mut chunk)?;
        if n == 0 {
            return Err(io::ErrorKind::UnexpectedEof.into());
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// Is this header line's name `Sec-WebSocket-Protocol`?
fn names_protocol(name: &str) -> bool {
    name.trim().eq_ignore_ascii_case("sec-websocket-protocol")
}

/// Applies `f` to the value of every `Sec-WebSocket-Protocol` line of `head`.
fn map_protocol_lines(head: &str, mut f: impl FnMut(&str) -> String) -> String {
    head.split_inclusive("\r\n")
        .map(|line| match line.split_once(':') {
            Some((name, value)) if names_protocol(name) => {
                format!("{name}: {}\r\n", f(value.trim()))
            }
            _ => line.to_string(),
        })
        .collect()
}

/// A client's handshake with `foxglove.websocket.v1` offered as `foxglove.sdk.v1`, and
/// whether it was renamed: only when it offers no `foxglove.sdk.*` name of its own (that one is
/// the server's to choose).
fn rename_offer(head: &str) -> (String, bool) {
    let offered: Vec<&str> = head
        .split("\r\n")
        .filter_map(|line| line.split_once(':'))
        .filter(|(name, _)| names_protocol(name))
        .flat_map(|(_, value)| value.split(',').map(str::trim))
        .collect();
    let rename =
        offered.contains(&WEBSOCKET_V1) && !offered.iter().any(|p| p.starts_with("foxglove.sdk."));
    if !rename {
        return (head.to_string(), false);
    }
    let renamed = map_protocol_lines(head, |v| {
        v.split(',')
            .map(|p| match p.trim() {
                WEBSOCKET_V1 => SDK_V1,
                other => other,
            })
            .collect::<Vec<_>>()
            .join(", ")
    });
    (renamed, true)
}

/// The server's answer to a renamed offer, naming `foxglove.websocket.v1` again.
fn rename_answer(head: &str) -> String {
    map_protocol_lines(head, |v| {
        if v == SDK_V1 {
            WEBSOCKET_V1.to_string()
        } else {
            v.to_string()
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GET: &str = "GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n";

    #[test]
    fn a_v1_only_offer_is_renamed_both_ways_and_any_other_passes_as_it_is() {
        let head = format!("{GET}sec-websocket-protocol: {WEBSOCKET_V1}\r\n\r\n");
        let (renamed, yes) = rename_offer(&head);
        assert!(yes);
        assert_eq!(
            renamed,
            format!("{GET}sec-websocket-protocol: {SDK_V1}\r\n\r\n")
        );
        let answer =
            format!("HTTP/1.1 101 Switching Protocols\r\nSec-WebSocket-Protocol: {SDK_V1}\r\n\r\n");
        assert_eq!(
            rename_answer(&answer),
            format!(
                "HTTP/1.1 101 Switching Protocols\r\nSec-WebSocket-Protocol: {WEBSOCKET_V1}\r\n\r\n"
            )
        );
        for offer in [
            format!("{GET}Sec-WebSocket-Protocol: {SDK_V1}\r\n\r\n"),
            format!("{GET}Sec-WebSocket-Protocol: {WEBSOCKET_V1}, foxglove.sdk.v1.1\r\n\r\n"),
            format!("{GET}Sec-WebSocket-Protocol: chat\r\n\r\n"),
            format!("{GET}\r\n"),
        ] {
            assert_eq!(rename_offer(&offer), (offer.clone(), false), "{offer}");
        }
    }
}
