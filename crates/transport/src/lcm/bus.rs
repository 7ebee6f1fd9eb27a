//! The LCM backend: liblcm (through `lcm-sys`) on any provider URL.
//!
//! One thread per transport runs `lcm_handle_timeout` and owns every
//! subscription: subscribing and unsubscribing are commands that thread
//! carries out between two calls, so a handler never runs while its
//! subscription is being freed. Publishing goes straight to `lcm_publish`
//! from the caller's thread.
//!
//! Request/reply: a request on key `K` is published on channel `K/request`
//! with a fresh correlation id in its header; the service publishes its
//! answer (a message, or `pvla.error_t`) on `K/reply` with the same id. A
//! requester keeps one subscription per reply channel and routes replies by
//! id; replies to other requesters' ids are not its business and are skipped.

use std::collections::HashMap;
use std::ffi::{CStr, CString, c_char, c_void};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc as std_mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use tokio::sync::oneshot;

use super::codec::{self, Payload};
use crate::config::LcmConfig;
use crate::error::TransportError;
use crate::message::Message;
use crate::transport::{
    BoxFuture, Received, RequestHandler, Service, Subscription, Transport, next_correlation_id,
};

/// The request channel of key `key`.
pub fn request_channel(key: &str) -> String {
    format!("{key}/request")
}

/// The reply channel of key `key`.
pub fn reply_channel(key: &str) -> String {
    format!("{key}/reply")
}

/// How long the receive thread waits in liblcm before it looks at its
/// commands again: the latency of subscribe / unsubscribe, not of messages.
const HANDLE_TIMEOUT_MS: i32 = 10;

type ChannelHandler = Box<dyn FnMut(&str, &[u8]) + Send>;

enum Command {
    Subscribe {
        channel: String,
        handler: ChannelHandler,
        done: std_mpsc::Sender<Result<u64, TransportError>>,
    },
    Unsubscribe {
        id: u64,
        done: std_mpsc::Sender<()>,
    },
}

/// The `lcm_t` pointer, shared by the receive thread and publishers.
#[derive(Clone, Copy)]
struct Lcm(*mut lcm_sys::lcm_t);

// SAFETY: liblcm's publish, subscribe, unsubscribe and handle functions lock
// the instance internally; this crate additionally confines subscribe,
// unsubscribe and handle to one thread and serializes publishes.
unsafe impl Send for Lcm {}
// SAFETY: as for Send: the pointer is only handed to liblcm functions that
// lock the instance, never dereferenced here.
unsafe impl Sync for Lcm {}

struct Inner {
    lcm: Lcm,
    url: String,
    publish_lock: Mutex<()>,
    commands: Mutex<std_mpsc::Sender<Command>>,
    stop: Arc<AtomicBool>,
    thread: Mutex<Option<JoinHandle<()>>>,
    pending: Arc<Mutex<HashMap<u64, oneshot::Sender<Payload>>>>,
    reply_routes: Mutex<HashMap<String, u64>>,
}

/// An LCM instance speaking this crate's messages.
pub struct LcmTransport {
    inner: Arc<Inner>,
}

fn lcm_error(operation: &'static str, channel: &str, message: impl Into<String>) -> TransportError {
    TransportError::Lcm {
        operation,
        channel: channel.to_string(),
        message: message.into(),
    }
}

/// liblcm subscribes by regular expression; a key is an exact channel name.
fn channel_regex(channel: &str) -> String {
    let mut out = String::with_capacity(channel.len() + 8);
    for c in channel.chars() {
        if "\\.^$|?*+()[]{}".contains(c) {
            out.push('\\');
        }
        out.push(c);
    }
    out
}

fn c_string(what: &'static str, s: &str) -> Result<CString, TransportError> {
    CString::new(s).map_err(|_| lcm_error(what, s, "the name contains a NUL byte"))
}

impl LcmTransport {
    /// Creates an LCM instance on `settings.url` and starts its receive thread.
    pub fn open(settings: &LcmConfig) -> Result<Self, TransportError> {
        let url = c_string("create", &settings.url)?;
        // SAFETY: a valid C string; liblcm returns NULL on failure.
        let lcm = unsafe { lcm_sys::lcm_create(url.as_ptr()) };
        if lcm.is_null() {
            return Err(TransportError::Config(format!(
                "transport.lcm.url: liblcm cannot create an instance on `{}`",
                settings.url
            )));
        }
        let lcm = Lcm(lcm);
        let (tx, rx) = std_mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let thread_stop = stop.clone();
        let thread = std::thread::Builder::new()
            .name("pvla-lcm-handle".to_string())
            .spawn(move || receive_loop(lcm, rx, thread_stop))
            .map_err(|e| {
                // SAFETY: the instance was created above and is used by nobody else.
                unsafe { lcm_sys::lcm_destroy(lcm.0) };
                lcm_error("spawn receive thread", &settings.url, e.to_string())
            })?;
        Ok(LcmTransport {
            inner: Arc::new(Inner {
                lcm,
                url: settings.url.clone(),
                publish_lock: Mutex::new(()),
                commands: Mutex::new(tx),
                stop,
                thread: Mutex::new(Some(thread)),
                pending: Arc::new(Mutex::new(HashMap::new())),
                reply_routes: Mutex::new(HashMap::new()),
            }),
        })
    }

    /// The provider URL this instance was created on.
    pub fn url(&self) -> &str {
        &self.inner.url
    }

    /// Publishes already-encoded bytes on `channel` (for peers that send
    /// other LCM types, and for fault tests).
    pub fn publish_raw(&self, channel: &str, bytes: &[u8]) -> Result<(), TransportError> {
        self.inner.publish_raw(channel, bytes)
    }

    fn subscribe_channel(&self, key: &str) -> Result<Subscription, TransportError> {
        let (sender, finish) = Subscription::channel(key);
        let handler: ChannelHandler = Box::new(move |channel, bytes| {
            let item = match codec::decode(bytes) {
                Ok(Payload::Message(message)) => Ok(Received {
                    key: channel.to_string(),
                    message,
                }),
                Ok(Payload::Error { message, .. }) => Err(TransportError::Remote {
                    key: channel.to_string(),
                    message,
                }),
                Err(e) => Err(e),
            };
            sender.deliver(item);
        });
        let id = self.inner.subscribe(key, handler)?;
        Ok(finish(Box::new(SubscriptionGuard {
            inner: self.inner.clone(),
            id,
        })))
    }

    async fn request_message(
        &self,
        key: &str,
        message: &Message,
        timeout: Duration,
    ) -> Result<Message, TransportError> {
        self.inner.ensure_reply_route(key)?;
        let id = next_correlation_id();
        let mut request = message.clone();
        request.header_mut().correlation_id = id;
        let bytes = codec::encode(&request)?;
        let (tx, rx) = oneshot::channel();
        lock(&self.inner.pending).insert(id, tx);
        if let Err(e) = self.inner.publish_raw(&request_channel(key), &bytes) {
            lock(&self.inner.pending).remove(&id);
            return Err(e);
        }
        let reply = tokio::time::timeout(timeout, rx).await;
        lock(&self.inner.pending).remove(&id);
        match reply {
            Ok(Ok(Payload::Message(m))) => Ok(m),
            Ok(Ok(Payload::Error { message, .. })) => Err(TransportError::Remote {
                key: key.to_string(),
                message,
            }),
            Ok(Err(_)) => Err(TransportError::Closed(format!(
                "lcm transport on `{}`",
                self.inner.url
            ))),
            Err(_) => Err(TransportError::Timeout {
                key: key.to_string(),
                timeout,
            }),
        }
    }

    fn serve_key(&self, key: &str, mut handler: RequestHandler) -> Result<Service, TransportError> {
        let (tx, rx) = std_mpsc::channel::<Result<Message, TransportError>>();
        let on_request: ChannelHandler = Box::new(move |_, bytes| {
            let item = match codec::decode(bytes) {
                Ok(Payload::Message(m)) => Ok(m),
                Ok(Payload::Error { message, .. }) => Err(TransportError::decode(
                    "lcm",
                    format!("an error reply ({message}) arrived on a request channel"),
                )),
                Err(e) => Err(e),
            };
            // The worker has ended only if the service is being dropped.
            let _ = tx.send(item);
        });
        let inner = self.inner.clone();
        let reply_to = reply_channel(key);
        let service_key = key.to_string();
        std::thread::Builder::new()
            .name(format!("pvla-lcm-serve {key}"))
            .spawn(move || {
                for item in rx {
                    let request = match item {
                        Ok(m) => m,
                        Err(e) => {
                            // No correlation id to answer to: say it where an
                            // operator sees it.
                            tracing::warn!(
                                service = %service_key,
                                "lcm service skipped a request: {e}"
                            );
                            continue;
                        }
                    };
                    let head = request.header().clone();
                    let bytes = match handler(request) {
                        Ok(mut reply) => {
                            reply.header_mut().correlation_id = head.correlation_id;
                            codec::encode(&reply)
                                .or_else(|e| codec::encode_error(&head, &e.to_string()))
                        }
                        Err(message) => codec::encode_error(&head, &message),
                    };
                    let sent = bytes.and_then(|b| inner.publish_raw(&reply_to, &b));
                    if let Err(e) = sent {
                        tracing::warn!(service = %service_key, "lcm service could not reply: {e}");
                    }
                }
            })
            .map_err(|e| lcm_error("spawn service thread", key, e.to_string()))?;
        let id = self.inner.subscribe(&request_channel(key), on_request)?;
        Ok(Service::new(
            key,
            Box::new(SubscriptionGuard {
                inner: self.inner.clone(),
                id,
            }),
        ))
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic while holding one of these locks leaves plain data behind.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Inner {
    fn publish_raw(&self, channel: &str, bytes: &[u8]) -> Result<(), TransportError> {
        let c_channel = c_string("publish", channel)?;
        let len = u32::try_from(bytes.len()).map_err(|_| {
            lcm_error(
                "publish",
                channel,
                format!("{} bytes is too large", bytes.len()),
            )
        })?;
        let _guard = lock(&self.publish_lock);
        // SAFETY: the instance lives as long as `self`; pointers are valid for the call.
        let rc = unsafe {
            lcm_sys::lcm_publish(
                self.lcm.0,
                c_channel.as_ptr(),
                bytes.as_ptr() as *const c_void,
                len,
            )
        };
        if rc != 0 {
            return Err(lcm_error(
                "publish",
                channel,
                format!(
                    "lcm_publish returned {rc} for {} bytes on `{}`",
                    bytes.len(),
                    self.url
                ),
            ));
        }
        Ok(())
    }

    fn subscribe(&self, channel: &str, handler: ChannelHandler) -> Result<u64, TransportError> {
        let (done, result) = std_mpsc::channel();
        lock(&self.commands)
            .send(Command::Subscribe {
                channel: channel.to_string(),
                handler,
                done,
            })
            .map_err(|_| TransportError::Closed(format!("lcm receive thread of `{}`", self.url)))?;
        result
            .recv()
            .map_err(|_| TransportError::Closed(format!("lcm receive thread of `{}`", self.url)))?
    }

    fn ensure_reply_route(&self, key: &str) -> Result<(), TransportError> {
        let channel = reply_channel(key);
        let mut routes = lock(&self.reply_routes);
        if routes.contains_key(&channel) {
            return Ok(());
        }
        let pending = self.pending.clone();
        let route_channel = channel.clone();
        let handler: ChannelHandler = Box::new(move |_, bytes| {
            let payload = match codec::decode(bytes) {
                Ok(p) => p,
                Err(e) => {
                    tracing::warn!(
                        channel = %route_channel,
                        "skipped a reply that does not decode: {e}"
                    );
                    return;
                }
            };
            let id = match &payload {
                Payload::Message(m) => m.header().correlation_id,
                Payload::Error { header, .. } => header.correlation_id,
            };
            if let Some(waiter) = lock(&pending).remove(&id) {
                // The requester may have timed out just now.
                let _ = waiter.send(payload);
            }
        });
        let id = self.subscribe(&channel, handler)?;
        routes.insert(channel, id);
        Ok(())
    }
}

impl Drop for Inner {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = lock(&self.thread).take() {
            // The thread only returns; a panic in a handler is already reported.
            let _ = thread.join();
        }
        // SAFETY: the receive thread has ended and unsubscribed everything;
        // no other user of the instance is left.
        unsafe { lcm_sys::lcm_destroy(self.lcm.0) };
    }
}

/// Unsubscribes when dropped.
struct SubscriptionGuard {
    inner: Arc<Inner>,
    id: u64,
}

impl Drop for SubscriptionGuard {
    fn drop(&mut self) {
        // Wait until the receive thread has unsubscribed, so that nothing is
        // delivered to (or answered by) a dropped subscription or service.
        // If the thread is gone, so is the subscription.
        let (done, unsubscribed) = std_mpsc::channel();
        let sent = lock(&self.inner.commands).send(Command::Unsubscribe { id: self.id, done });
        if sent.is_ok() {
            let _ = unsubscribed.recv();
        }
    }
}

struct Registered {
    subscription: *mut lcm_sys::lcm_subscription_t,
    handler: *mut HandlerBox,
}

struct HandlerBox(ChannelHandler);

unsafe extern "C" fn dispatch(
    rbuf: *const lcm_sys::lcm_recv_buf_t,
    channel: *const c_char,
    user: *mut c_void,
) {
    // SAFETY: liblcm passes back the HandlerBox registered with this
    // subscription (alive until it is unsubscribed, on this same thread),
    // the received buffer, and a NUL-terminated channel name.
    unsafe {
        let handler = &mut *(user as *mut HandlerBox);
        let rbuf = &*rbuf;
        let bytes: &[u8] = if rbuf.data_size == 0 {
            &[]
        } else {
            std::slice::from_raw_parts(rbuf.data as *const u8, rbuf.data_size as usize)
        };
        let channel = CStr::from_ptr(channel).to_string_lossy();
        (handler.0)(&channel, bytes);
    }
}

fn receive_loop(lcm: Lcm, commands: std_mpsc::Receiver<Command>, stop: Arc<AtomicBool>) {
    let mut registered: HashMap<u64, Registered> = HashMap::new();
    let mut next_id = 1u64;
    let unsubscribe = |r: Registered| {
        // SAFETY: both pointers come from lcm_subscribe / Box::into_raw
        // below and are released exactly once, on this thread.
        unsafe {
            lcm_sys::lcm_unsubscribe(lcm.0, r.subscription);
            drop(Box::from_raw(r.handler));
        }
    };
    while !stop.load(Ordering::Relaxed) {
        while let Ok(command) = commands.try_recv() {
            match command {
                Command::Subscribe {
                    channel,
                    handler,
                    done,
                } => {
                    let result =
                        c_string("subscribe", &channel_regex(&channel)).and_then(|regex| {
                            let boxed = Box::into_raw(Box::new(HandlerBox(handler)));
                            // SAFETY: valid instance, C string and callback; the
                            // user pointer stays valid until unsubscribed.
                            let sub = unsafe {
                                lcm_sys::lcm_subscribe(
                                    lcm.0,
                                    regex.as_ptr(),
                                    Some(dispatch),
                                    boxed as *mut c_void,
                                )
                            };
                            if sub.is_null() {
                                // SAFETY: liblcm did not keep the pointer.
                                unsafe { drop(Box::from_raw(boxed)) };
                                return Err(lcm_error(
                                    "subscribe",
                                    &channel,
                                    "lcm_subscribe returned NULL",
                                ));
                            }
                            let id = next_id;
                            next_id += 1;
                            registered.insert(
                                id,
                                Registered {
                                    subscription: sub,
                                    handler: boxed,
                                },
                            );
                            Ok(id)
                        });
                    let _ = done.send(result);
                }
                Command::Unsubscribe { id, done } => {
                    if let Some(r) = registered.remove(&id) {
                        unsubscribe(r);
                    }
                    let _ = done.send(());
                }
            }
        }
        // SAFETY: a valid instance, handled only on this thread.
        let rc = unsafe { lcm_sys::lcm_handle_timeout(lcm.0, HANDLE_TIMEOUT_MS) };
        if rc < 0 {
            // liblcm reports a broken provider (socket closed) this way;
            // keep serving commands so drops still unsubscribe cleanly.
            std::thread::sleep(Duration::from_millis(HANDLE_TIMEOUT_MS as u64));
        }
    }
    for (_, r) in registered.drain() {
        unsubscribe(r);
    }
}

impl Transport for LcmTransport {
    fn backend(&self) -> &'static str {
        "lcm"
    }

    fn publish<'a>(
        &'a self,
        key: &'a str,
        message: &'a Message,
    ) -> BoxFuture<'a, Result<(), TransportError>> {
        Box::pin(async move { self.inner.publish_raw(key, &codec::encode(message)?) })
    }

    fn subscribe<'a>(
        &'a self,
        key: &'a str,
    ) -> BoxFuture<'a, Result<Subscription, TransportError>> {
        Box::pin(async move { self.subscribe_channel(key) })
    }

    fn request<'a>(
        &'a self,
        key: &'a str,
        message: &'a Message,
        timeout: Duration,
    ) -> BoxFuture<'a, Result<Message, TransportError>> {
        Box::pin(self.request_message(key, message, timeout))
    }

    fn serve<'a>(
        &'a self,
        key: &'a str,
        handler: RequestHandler,
    ) -> BoxFuture<'a, Result<Service, TransportError>> {
        Box::pin(async move { self.serve_key(key, handler) })
    }
}
