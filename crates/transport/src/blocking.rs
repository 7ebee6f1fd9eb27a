//! A blocking facade over any [`Transport`], for callers that are not async
//! (an executor's control loop, the CLI, a C plugin host).

use std::sync::Arc;
use std::time::Duration;

use crate::config::TransportConfig;
use crate::error::TransportError;
use crate::message::Message;
use crate::transport::{Received, RequestHandler, Service, Subscription, Transport};

/// A transport plus the tokio runtime that drives it.
pub struct BlockingTransport {
    // Declared before the runtime so the transport closes while the runtime
    // that drives it still runs.
    inner: Arc<dyn Transport>,
    runtime: tokio::runtime::Runtime,
}

impl BlockingTransport {
    /// Starts a runtime and opens the backend `config` names in it.
    pub fn open(config: &TransportConfig) -> Result<Self, TransportError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(TransportError::Runtime)?;
        let inner = runtime.block_on(crate::open(config))?;
        Ok(BlockingTransport { inner, runtime })
    }

    /// The wrapped transport, to share with async code.
    pub fn transport(&self) -> &Arc<dyn Transport> {
        &self.inner
    }

    pub fn backend(&self) -> &'static str {
        self.inner.backend()
    }

    /// See [`Transport::publish`].
    pub fn publish(&self, key: &str, message: &Message) -> Result<(), TransportError> {
        self.runtime.block_on(self.inner.publish(key, message))
    }

    /// See [`Transport::subscribe`].
    pub fn subscribe(&self, key: &str) -> Result<BlockingSubscription, TransportError> {
        let inner = self.runtime.block_on(self.inner.subscribe(key))?;
        Ok(BlockingSubscription {
            inner,
            runtime: self.runtime.handle().clone(),
        })
    }

    /// See [`Transport::request`].
    pub fn request(
        &self,
        key: &str,
        message: &Message,
        timeout: Duration,
    ) -> Result<Message, TransportError> {
        self.runtime
            .block_on(self.inner.request(key, message, timeout))
    }

    /// See [`Transport::serve`].
    pub fn serve(&self, key: &str, handler: RequestHandler) -> Result<Service, TransportError> {
        self.runtime.block_on(self.inner.serve(key, handler))
    }
}

/// A [`Subscription`] read by blocking calls.
pub struct BlockingSubscription {
    inner: Subscription,
    runtime: tokio::runtime::Handle,
}

impl BlockingSubscription {
    pub fn key(&self) -> &str {
        self.inner.key()
    }

    /// See [`Subscription::dropped`].
    pub fn dropped(&self) -> u64 {
        self.inner.dropped()
    }

    /// The next message, or [`TransportError::Timeout`] after `timeout`.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Result<Received, TransportError> {
        self.runtime.block_on(self.inner.recv_timeout(timeout))
    }
}
