//! The [`Transport`] trait and what it hands out: subscriptions and services.
//!
//! A transport moves [`Message`]s on string keys (Zenoh key expressions, LCM
//! channel names). It is async (tokio) and object safe, so a pipeline can hold
//! an `Arc<dyn Transport>` chosen by its `[transport]` table;
//! [`crate::BlockingTransport`] wraps one for callers that are not async.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use tokio::sync::mpsc;

use crate::error::TransportError;
use crate::message::Message;

/// A boxed, sendable future: what the object-safe [`Transport`] returns.
pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// How a service answers a request. Called on the service's own thread, one
/// request at a time (an executor drives one robot), so it may block. An
/// `Err` is sent back to the requester, which sees [`TransportError::Remote`].
pub type RequestHandler = Box<dyn FnMut(Message) -> Result<Message, String> + Send>;

/// Moves messages between processes.
pub trait Transport: Send + Sync {
    /// `"zenoh"` or `"lcm"`.
    fn backend(&self) -> &'static str;

    /// Sends `message` to every current subscriber of `key`.
    fn publish<'a>(
        &'a self,
        key: &'a str,
        message: &'a Message,
    ) -> BoxFuture<'a, Result<(), TransportError>>;

    /// Receives every message published on `key` from now on.
    fn subscribe<'a>(&'a self, key: &'a str)
    -> BoxFuture<'a, Result<Subscription, TransportError>>;

    /// Sends `message` to the service on `key` and waits at most `timeout`
    /// for its reply. The request's correlation id is set here; the reply
    /// carries the same id.
    fn request<'a>(
        &'a self,
        key: &'a str,
        message: &'a Message,
        timeout: Duration,
    ) -> BoxFuture<'a, Result<Message, TransportError>>;

    /// Answers requests on `key` with `handler` until the returned
    /// [`Service`] is dropped.
    fn serve<'a>(
        &'a self,
        key: &'a str,
        handler: RequestHandler,
    ) -> BoxFuture<'a, Result<Service, TransportError>>;
}

/// One message as received, with the key it was published on.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    pub key: String,
    pub message: Message,
}

/// How many undelivered messages a subscription holds before it drops new
/// ones (and counts them in [`Subscription::dropped`]).
pub const SUBSCRIPTION_QUEUE: usize = 64;

/// The receiving end of [`Transport::subscribe`]. Messages that arrive but do
/// not decode are delivered as `Err`, so bad peers are visible. Dropping the
/// subscription undeclares it.
pub struct Subscription {
    key: String,
    rx: mpsc::Receiver<Result<Received, TransportError>>,
    dropped: Arc<AtomicU64>,
    // Keeps the backend's subscription alive; dropping it undeclares.
    _backend: Box<dyn Send + Sync>,
}

/// The sending end a backend feeds a [`Subscription`] through.
#[derive(Clone)]
pub(crate) struct SubscriptionSender {
    tx: mpsc::Sender<Result<Received, TransportError>>,
    dropped: Arc<AtomicU64>,
}

impl SubscriptionSender {
    /// Queues `item` without blocking the backend's receive thread; a full
    /// queue drops it and counts the drop.
    pub(crate) fn deliver(&self, item: Result<Received, TransportError>) {
        if let Err(mpsc::error::TrySendError::Full(_)) = self.tx.try_send(item) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl Subscription {
    /// A subscription on `key` and the sender its backend feeds.
    pub(crate) fn channel(
        key: &str,
    ) -> (
        SubscriptionSender,
        impl FnOnce(Box<dyn Send + Sync>) -> Subscription,
    ) {
        let (tx, rx) = mpsc::channel(SUBSCRIPTION_QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let sender = SubscriptionSender {
            tx,
            dropped: dropped.clone(),
        };
        let key = key.to_string();
        (sender, move |backend| Subscription {
            key,
            rx,
            dropped,
            _backend: backend,
        })
    }

    /// The key this subscription listens on.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// How many messages were dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The next message (or decode error) on this key.
    pub async fn recv(&mut self) -> Result<Received, TransportError> {
        self.rx.recv().await.unwrap_or_else(|| {
            Err(TransportError::Closed(format!(
                "subscription on `{}`",
                self.key
            )))
        })
    }

    /// The next message, or [`TransportError::Timeout`] after `timeout`.
    pub async fn recv_timeout(&mut self, timeout: Duration) -> Result<Received, TransportError> {
        match tokio::time::timeout(timeout, self.recv()).await {
            Ok(item) => item,
            Err(_) => Err(TransportError::Timeout {
                key: self.key.clone(),
                timeout,
            }),
        }
    }
}

/// A running request handler; dropping it stops serving.
pub struct Service {
    key: String,
    _backend: Box<dyn Send + Sync>,
}

impl Service {
    pub(crate) fn new(key: &str, backend: Box<dyn Send + Sync>) -> Self {
        Service {
            key: key.to_string(),
            _backend: backend,
        }
    }

    /// The key this service answers on.
    pub fn key(&self) -> &str {
        &self.key
    }
}

/// A fresh correlation id: unique within this process, and unlikely to
/// collide with another process's (the high bits come from the clock and
/// the process id). Never zero, the "no correlation" value.
pub(crate) fn next_correlation_id() -> u64 {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    static BASE: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    let base = *BASE.get_or_init(|| {
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        // Leave the low 24 bits for the counter; keep the id below 2^63 so it
        // is the same number as LCM's signed int64.
        ((nanos ^ (u64::from(std::process::id()) << 40)) << 24) & (i64::MAX as u64)
    });
    let n = COUNTER.fetch_add(1, Ordering::Relaxed) & 0xFF_FFFF;
    (base | n).max(1)
}
