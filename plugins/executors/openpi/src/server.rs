//! The server side of openpi's protocol (`openpi.serving.websocket_policy_server`),
//! for policies written in Rust: the scripted test policies of this
//! project's tests and benches, and anything else that should look like an
//! openpi server to a client.
//!
//! Per connection, as openpi's server does: the metadata frame, then for
//! every binary frame one call of the policy and one binary reply; a policy
//! error is sent as a text frame (the traceback) followed by a close with
//! code 1011. `GET /healthz` answers `200 OK\n`. Each connection has its own
//! thread and its own policy (from the factory), so one slow client does not
//! hold up another.

use std::io::Write;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use tungstenite::Message;
use tungstenite::protocol::CloseFrame;
use tungstenite::protocol::frame::coding::CloseCode;

use crate::OpenpiError;
use crate::client::unlimited;
use crate::codec::{Value, decode, encode};

/// The close reason openpi's server sends after a traceback.
pub const ERROR_CLOSE_REASON: &str = "Internal server error. Traceback included in previous frame.";

/// A policy behind the server.
pub trait Policy: Send {
    /// Sent once per connection, before anything else (`{}` for pi0.5).
    fn metadata(&self) -> Value {
        Value::Map(Vec::new())
    }
    /// One observation in, one reply out; `Err` carries the text the
    /// client receives (a Python server sends its traceback).
    fn infer(&mut self, observation: &Value) -> Result<Value, String>;
}

/// Makes one policy per connection.
pub type PolicyFactory = dyn Fn() -> Box<dyn Policy> + Send + Sync;

/// A running server; stopped (and every connection dropped) on drop.
pub struct PolicyServer {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    connections: Arc<Mutex<Vec<TcpStream>>>,
    accept: Option<JoinHandle<()>>,
}

impl PolicyServer {
    /// Listen on `addr` (e.g. `127.0.0.1:0`) and serve policies from `make`.
    pub fn serve(addr: &str, make: Arc<PolicyFactory>) -> Result<PolicyServer, OpenpiError> {
        let io = |e: std::io::Error| OpenpiError::Serve(format!("{addr}: {e}"));
        let listener = TcpListener::bind(addr).map_err(io)?;
        listener.set_nonblocking(true).map_err(io)?;
        let addr = listener.local_addr().map_err(io)?;
        let stop = Arc::new(AtomicBool::new(false));
        let connections = Arc::new(Mutex::new(Vec::new()));
        let accept = {
            let (stop, connections) = (stop.clone(), connections.clone());
            std::thread::spawn(move || accept_loop(listener, make, stop, connections))
        };
        Ok(PolicyServer {
            addr,
            stop,
            connections,
            accept: Some(accept),
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// `ws://<addr>`.
    pub fn uri(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// Stop accepting and cut every open connection without a close
    /// frame: what clients see when the server process is killed.
    pub fn kill(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(accept) = self.accept.take() {
            let _ = accept.join();
        }
        let connections = std::mem::take(&mut *self.connections.lock().expect("not poisoned"));
        for c in connections {
            let _ = c.shutdown(std::net::Shutdown::Both);
        }
    }
}

impl Drop for PolicyServer {
    fn drop(&mut self) {
        self.kill();
    }
}

fn accept_loop(
    listener: TcpListener,
    make: Arc<PolicyFactory>,
    stop: Arc<AtomicBool>,
    connections: Arc<Mutex<Vec<TcpStream>>>,
) {
    while !stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, _)) => {
                if stream.set_nonblocking(false).is_err() || stream.set_nodelay(true).is_err() {
                    continue;
                }
                if let Ok(clone) = stream.try_clone() {
                    connections.lock().expect("not poisoned").push(clone);
                }
                let make = make.clone();
                std::thread::spawn(move || serve_connection(stream, make.as_ref()));
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

/// Whether the request waiting on `stream` is `GET /healthz` (peeked, so a
/// websocket upgrade is left whole for the handshake).
fn is_healthz(stream: &TcpStream) -> bool {
    let want = b"GET /healthz";
    let mut buf = [0u8; 12];
    let _ = stream.set_read_timeout(Some(Duration::from_secs(5)));
    for _ in 0..100 {
        match stream.peek(&mut buf) {
            Ok(n) if n >= want.len() => return &buf[..] == want,
            Ok(n) if buf[..n] != want[..n] => return false,
            Ok(0) | Err(_) => return false,
            Ok(_) => std::thread::sleep(Duration::from_millis(2)),
        }
    }
    false
}

fn serve_connection(mut stream: TcpStream, make: &PolicyFactory) {
    if is_healthz(&stream) {
        let _ = stream.write_all(
            b"HTTP/1.1 200 OK\r\nContent-Type: text/plain\r\nContent-Length: 3\r\nConnection: close\r\n\r\nOK\n",
        );
        let _ = stream.shutdown(std::net::Shutdown::Both);
        return;
    }
    let _ = stream.set_read_timeout(None);
    let Ok(mut socket) = tungstenite::accept_with_config(stream, Some(unlimited())) else {
        return;
    };
    let mut policy = make();
    if socket
        .send(Message::Binary(encode(&policy.metadata()).into()))
        .is_err()
    {
        return;
    }
    loop {
        let frame = match socket.read() {
            Ok(Message::Binary(b)) => b,
            Ok(Message::Close(_)) | Err(_) => return,
            // A text observation is a client error; pings are answered by
            // tungstenite on the next write or flush.
            Ok(Message::Text(_)) => {
                fail(&mut socket, "the observation frame must be binary".into());
                return;
            }
            Ok(_) => {
                let _ = socket.flush();
                continue;
            }
        };
        let reply = decode(&frame)
            .map_err(|e| format!("cannot decode the observation: {e}"))
            .and_then(|obs| policy.infer(&obs));
        match reply {
            Ok(reply) => {
                if socket.send(Message::Binary(encode(&reply).into())).is_err() {
                    return;
                }
            }
            Err(traceback) => {
                fail(&mut socket, traceback);
                return;
            }
        }
    }
}

/// Text frame with the traceback, then close 1011, as openpi's server does.
fn fail(socket: &mut tungstenite::WebSocket<TcpStream>, traceback: String) {
    let _ = socket.send(Message::Text(traceback.into()));
    let _ = socket.close(Some(CloseFrame {
        code: CloseCode::Error,
        reason: ERROR_CLOSE_REASON.into(),
    }));
    // Let the close handshake finish (the client answers or goes away).
    let _ = socket
        .get_ref()
        .set_read_timeout(Some(Duration::from_secs(2)));
    while socket.read().is_ok() {}
}
