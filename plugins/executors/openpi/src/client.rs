//! The client side of openpi's websocket policy protocol
//! (`openpi_client.websocket_client_policy`), plus `GET /healthz`.
//!
//! One connection: the upgrade (no compression, no size limit, optional
//! `Authorization: Api-Key <key>`), the server's metadata frame read before
//! anything is sent, then strictly one binary observation frame out and one
//! binary reply frame in per [`PolicyClient::infer`]. Pings are answered
//! while a reply is awaited (tungstenite queues the pong on read; every loop
//! turn flushes it). A text frame is the server's traceback: the call fails
//! with [`OpenpiError::Server`] carrying it and the close code (1011 from an
//! openpi server). A refused connection, a reset or a close mid-call is
//! [`OpenpiError::Unreachable`]; silence past the per-call timeout is
//! [`OpenpiError::Timeout`]. After any failure the connection is spent:
//! make a new client.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use tungstenite::client::IntoClientRequest;
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Message, WebSocket};

use crate::OpenpiError;
use crate::codec::{Value, decode, encode};

/// How a client connects and waits.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClientOptions {
    /// Longest wait for the TCP connection and the handshake.
    pub connect_timeout: Duration,
    /// Longest wait for one reply (the metadata frame, an action frame).
    pub call_timeout: Duration,
    /// Sent as `Authorization: Api-Key <key>` (openpi servers ignore it).
    pub api_key: Option<String>,
}

impl Default for ClientOptions {
    fn default() -> ClientOptions {
        ClientOptions {
            connect_timeout: Duration::from_secs(5),
            call_timeout: Duration::from_secs(30),
            api_key: None,
        }
    }
}

/// The address of a `ws://host:port[/path]` URI (port 80 when absent, as
/// websocket clients default).
pub fn socket_addr(uri: &str) -> Result<SocketAddr, OpenpiError> {
    let bad = |message: String| OpenpiError::Uri {
        uri: uri.to_string(),
        message,
    };
    let request = uri
        .into_client_request()
        .map_err(|e| bad(format!("not a websocket URI: {e}")))?;
    let parsed = request.uri();
    match parsed.scheme_str() {
        Some("ws") => {}
        Some("wss") => {
            return Err(bad(
                "wss:// (TLS) is not supported: openpi servers speak plain ws://".into(),
            ));
        }
        other => return Err(bad(format!("scheme {other:?} is not ws://"))),
    }
    let host = parsed
        .host()
        .ok_or_else(|| bad("the URI names no host".into()))?;
    let port = parsed.port_u16().unwrap_or(80);
    format!("{host}:{port}")
        .to_socket_addrs()
        .map_err(|e| bad(format!("cannot resolve `{host}`: {e}")))?
        .next()
        .ok_or_else(|| bad(format!("`{host}` resolves to no address")))
}

/// A connection to an openpi policy server.
pub struct PolicyClient {
    uri: String,
    socket: WebSocket<TcpStream>,
    metadata: Value,
    call_timeout: Duration,
}

impl std::fmt::Debug for PolicyClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyClient")
            .field("uri", &self.uri)
            .field("call_timeout", &self.call_timeout)
            .finish()
    }
}

impl PolicyClient {
    /// Connect to `uri` and read the server's metadata frame.
    pub fn connect(uri: &str, options: &ClientOptions) -> Result<PolicyClient, OpenpiError> {
        let addr = socket_addr(uri)?;
        let unreachable = |message: String| OpenpiError::Unreachable {
            uri: uri.to_string(),
            message,
        };
        let stream = TcpStream::connect_timeout(&addr, options.connect_timeout)
            .map_err(|e| unreachable(format!("cannot connect to {addr}: {e}")))?;
        stream
            .set_nodelay(true)
            .and_then(|()| stream.set_read_timeout(Some(options.connect_timeout)))
            .and_then(|()| stream.set_write_timeout(Some(options.connect_timeout)))
            .map_err(|e| unreachable(format!("socket setup: {e}")))?;
        let mut request = uri.into_client_request().map_err(|e| OpenpiError::Uri {
            uri: uri.to_string(),
            message: e.to_string(),
        })?;
        if let Some(key) = &options.api_key {
            let value = format!("Api-Key {key}")
                .parse()
                .map_err(|e| OpenpiError::Uri {
                    uri: uri.to_string(),
                    message: format!("the api key is not a valid header value: {e}"),
                })?;
            request.headers_mut().insert("Authorization", value);
        }
        let (socket, _response) =
            tungstenite::client::client_with_config(request, stream, Some(unlimited()))
                .map_err(|e| unreachable(format!("websocket handshake: {e}")))?;
        let mut client = PolicyClient {
            uri: uri.to_string(),
            socket,
            metadata: Value::Nil,
            call_timeout: options.call_timeout,
        };
        let frame = client.receive(Instant::now(), "the metadata frame")?;
        client.metadata = decode(&frame).map_err(|e| client.protocol(format!("metadata: {e}")))?;
        Ok(client)
    }

    pub fn uri(&self) -> &str {
        &self.uri
    }

    /// What the server sent right after the upgrade (`{}` for pi0.5).
    pub fn metadata(&self) -> &Value {
        &self.metadata
    }

    /// One observation out, one reply in.
    pub fn infer(&mut self, observation: &Value) -> Result<Value, OpenpiError> {
        self.infer_frame(encode(observation))
    }

    /// One encoded observation out, one reply in.
    pub fn infer_frame(&mut self, frame: Vec<u8>) -> Result<Value, OpenpiError> {
        let started = Instant::now();
        self.socket
            .send(Message::Binary(frame.into()))
            .map_err(|e| self.lost("sending the observation", e))?;
        let reply = self.receive(started, "the reply")?;
        decode(&reply).map_err(|e| self.protocol(format!("reply: {e}")))
    }

    /// Wait for the next binary frame until the call timeout from
    /// `started` has passed, answering pings.
    fn receive(&mut self, started: Instant, what: &str) -> Result<Vec<u8>, OpenpiError> {
        let timeout = self.call_timeout;
        let deadline = started + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(self.timed_out(timeout, what));
            }
            self.socket
                .get_ref()
                .set_read_timeout(Some(left))
                .map_err(|e| self.lost("socket setup", tungstenite::Error::Io(e)))?;
            match self.socket.read() {
                Ok(Message::Binary(bytes)) => return Ok(bytes.to_vec()),
                Ok(Message::Text(text)) => return Err(self.server_error(text.to_string())),
                Ok(Message::Close(frame)) => {
                    let why = frame.map_or("no close code".to_string(), |f| {
                        format!("code {}, reason {:?}", u16::from(f.code), f.reason.as_str())
                    });
                    return Err(OpenpiError::Unreachable {
                        uri: self.uri.clone(),
                        message: format!(
                            "the server closed the connection awaiting {what} ({why})"
                        ),
                    });
                }
                // Pings: tungstenite queued the pong; send it now.
                Ok(_) => {
                    if let Err(e) = self.socket.flush() {
                        return Err(self.lost("answering a ping", e));
                    }
                }
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    if Instant::now() >= deadline {
                        return Err(self.timed_out(timeout, what));
                    }
                }
                Err(e) => return Err(self.lost(&format!("awaiting {what}"), e)),
            }
        }
    }

    /// The text frame an openpi server sends before closing with 1011: read
    /// the close that follows (briefly) so the error can name its code.
    fn server_error(&mut self, traceback: String) -> OpenpiError {
        let _ = self
            .socket
            .get_ref()
            .set_read_timeout(Some(Duration::from_secs(1)));
        let close = match self.socket.read() {
            Ok(Message::Close(Some(f))) => format!(
                "closed with code {}: {}",
                u16::from(f.code),
                f.reason.as_str()
            ),
            Ok(Message::Close(None)) => "closed without a code".to_string(),
            Ok(_) => "another frame followed the text frame".to_string(),
            Err(e) => format!("no close frame followed ({e})"),
        };
        OpenpiError::Server {
            uri: self.uri.clone(),
            close,
            traceback,
        }
    }

    fn timed_out(&self, timeout: Duration, what: &str) -> OpenpiError {
        OpenpiError::Timeout {
            uri: self.uri.clone(),
            timeout,
            what: what.to_string(),
        }
    }

    fn lost(&self, doing: &str, e: tungstenite::Error) -> OpenpiError {
        OpenpiError::Unreachable {
            uri: self.uri.clone(),
            message: format!("connection lost {doing}: {e}"),
        }
    }

    fn protocol(&self, message: String) -> OpenpiError {
        OpenpiError::Protocol {
            uri: self.uri.clone(),
            message,
        }
    }
}

/// Both sides of openpi run without message or frame size limits.
pub(crate) fn unlimited() -> WebSocketConfig {
    WebSocketConfig::default()
        .max_message_size(None)
        .max_frame_size(None)
}

/// `GET /healthz` on the server of `uri`: `Ok` on 200 (openpi answers
/// `OK\n`), an error naming the status line otherwise.
pub fn healthz(uri: &str, timeout: Duration) -> Result<(), OpenpiError> {
    let addr = socket_addr(uri)?;
    let unreachable = |message: String| OpenpiError::Unreachable {
        uri: uri.to_string(),
        message,
    };
    let mut stream = TcpStream::connect_timeout(&addr, timeout)
        .map_err(|e| unreachable(format!("cannot connect to {addr}: {e}")))?;
    stream
        .set_read_timeout(Some(timeout))
        .and_then(|()| stream.set_write_timeout(Some(timeout)))
        .map_err(|e| unreachable(format!("socket setup: {e}")))?;
    write!(
        stream,
        "GET /healthz HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .map_err(|e| unreachable(format!("sending GET /healthz: {e}")))?;
    let mut response = Vec::new();
    stream
        .read_to_end(&mut response)
        .map_err(|e| unreachable(format!("reading the /healthz response: {e}")))?;
    let text = String::from_utf8_lossy(&response);
    let status = text.lines().next().unwrap_or("");
    if status.split_whitespace().nth(1) == Some("200") {
        Ok(())
    } else {
        Err(OpenpiError::Protocol {
            uri: uri.to_string(),
            message: format!("GET /healthz answered {status:?}"),
        })
    }
}
