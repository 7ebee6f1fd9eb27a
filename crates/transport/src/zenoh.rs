//! The Zenoh backend: a peer-mode session, messages as msgpack envelopes.
//!
//! Publications use blocking congestion control, so a large observation is
//! slowed down rather than silently dropped. Requests are Zenoh queries
//! (`get` with a timeout) answered by a queryable; a service's handler runs on
//! its own thread and replies with `reply` (or `reply_err` when the request
//! does not decode or the handler fails).

use std::sync::mpsc as std_mpsc;
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;

use crate::config::ZenohConfig;
use crate::error::TransportError;
use crate::message::Message;
use crate::msgpack;
use crate::transport::{
    BoxFuture, Received, RequestHandler, Service, Subscription, Transport, next_correlation_id,
};

/// A Zenoh session speaking this crate's messages.
pub struct ZenohTransport {
    session: zenoh::Session,
}

fn zenoh_error(operation: &'static str, key: &str, e: impl std::fmt::Display) -> TransportError {
    TransportError::Zenoh {
        operation,
        key: key.to_string(),
        message: e.to_string(),
    }
}

/// The Zenoh config `settings` describe (see [`ZenohConfig`] for the rules).
pub fn zenoh_config(settings: &ZenohConfig) -> Result<zenoh::Config, TransportError> {
    let mut config = match &settings.config_file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| {
            TransportError::Config(format!(
                "cannot load zenoh config file `{}`: {e}",
                path.display()
            ))
        })?,
        None => zenoh::Config::default(),
    };
    let mut set = |key: &str, value: String| {
        config.insert_json5(key, &value).map_err(|e| {
            TransportError::Config(format!(
                "transport.zenoh: cannot set `{key}` to {value}: {e}"
            ))
        })
    };
    set("mode", "\"peer\"".to_string())?;
    set(
        "scouting/multicast/enabled",
        settings.multicast_scouting.to_string(),
    )?;
    if !settings.listen.is_empty() || settings.config_file.is_none() {
        set("listen/endpoints", json_strings(&settings.listen))?;
    }
    if !settings.connect.is_empty() || settings.config_file.is_none() {
        set("connect/endpoints", json_strings(&settings.connect))?;
    }
    Ok(config)
}

fn json_strings(items: &[String]) -> String {
    serde_json::to_string(items).expect("a list of strings always serializes")
}

impl ZenohTransport {
    /// Opens a peer session as `settings` say.
    pub async fn open(settings: &ZenohConfig) -> Result<Self, TransportError> {
        let config = zenoh_config(settings)?;
        let session = zenoh::open(config)
            .await
            .map_err(|e| zenoh_error("open", "<session>", e))?;
        Ok(ZenohTransport { session })
    }

    /// The underlying session, for what this crate does not wrap.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Waits until at least one subscriber anywhere matches `key` (Zenoh
    /// routes a publication only to subscribers it knows of, so a publisher
    /// that must not lose its first message waits here first).
    pub async fn wait_for_subscribers(
        &self,
        key: &str,
        timeout: Duration,
    ) -> Result<(), TransportError> {
        let publisher = self
            .session
            .declare_publisher(key.to_string())
            .await
            .map_err(|e| zenoh_error("declare_publisher", key, e))?;
        let publisher = &publisher;
        poll_matching(key, timeout, move || async move {
            publisher
                .matching_status()
                .await
                .map(|s| s.matching())
                .map_err(|e| zenoh_error("matching_status", key, e))
        })
        .await
    }

    /// Waits until a queryable anywhere matches `key`.
    pub async fn wait_for_service(
        &self,
        key: &str,
        timeout: Duration,
    ) -> Result<(), TransportError> {
        let querier = self
            .session
            .declare_querier(key.to_string())
            .await
            .map_err(|e| zenoh_error("declare_querier", key, e))?;
        let querier = &querier;
        poll_matching(key, timeout, move || async move {
            querier
                .matching_status()
                .await
                .map(|s| s.matching())
                .map_err(|e| zenoh_error("matching_status", key, e))
        })
        .await
    }

    async fn publish_message(&self, key: &str, message: &Message) -> Result<(), TransportError> {
        let bytes = msgpack::encode(message)?;
        self.session
            .put(key.to_string(), bytes)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| zenoh_error("put", key, e))
    }

    async fn subscribe_key(&self, key: &str) -> Result<Subscription, TransportError> {
        let (sender, finish) = Subscription::channel(key);
        let subscriber = self
            .session
            .declare_subscriber(key.to_string())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let item = msgpack::decode(&bytes).map(|message| Received {
                    key: sample.key_expr().as_str().to_string(),
                    message,
                });
                sender.deliver(item);
            })
            .await
            .map_err(|e| zenoh_error("declare_subscriber", key, e))?;
        Ok(finish(Box::new(subscriber)))
    }

    async fn request_message(
        &self,
        key: &str,
        message: &Message,
        timeout: Duration,
    ) -> Result<Message, TransportError> {
        let id = next_correlation_id();
        let mut request = message.clone();
        request.header_mut().correlation_id = id;
        let bytes = msgpack::encode(&request)?;
        let started = Instant::now();
        let replies = self
            .session
            .get(key.to_string())
            .payload(bytes)
            .timeout(timeout)
            .await
            .map_err(|e| zenoh_error("get", key, e))?;
        // The reply channel closes without a reply when the query times out
        // or when every peer that could answer has gone: both are "no reply
        // within the timeout" to the caller.
        let reply = replies
            .recv_async()
            .await
            .map_err(|_| TransportError::Timeout {
                key: key.to_string(),
                timeout,
            })?;
        match reply.result() {
            Ok(sample) => {
                let reply = msgpack::decode(&sample.payload().to_bytes())?;
                let got = reply.header().correlation_id;
                if got != id {
                    return Err(TransportError::decode(
                        "msgpack",
                        format!("reply on `{key}` has correlation id {got}, the request had {id}"),
                    ));
                }
                Ok(reply)
            }
            Err(err) => {
                let message = String::from_utf8_lossy(&err.payload().to_bytes()).into_owned();
                // Zenoh itself answers a query that ran out of time with an
                // error reply reading "Timeout": that is silence, not the
                // server's word.
                if message == "Timeout" && started.elapsed() + Duration::from_millis(10) >= timeout
                {
                    return Err(TransportError::Timeout {
                        key: key.to_string(),
                        timeout,
                    });
                }
                Err(TransportError::Remote {
                    key: key.to_string(),
                    message,
                })
            }
        }
    }

    async fn serve_key(
        &self,
        key: &str,
        mut handler: RequestHandler,
    ) -> Result<Service, TransportError> {
        let (tx, rx) = std_mpsc::channel::<Query>();
        let queryable = self
            .session
            .declare_queryable(key.to_string())
            .callback(move |query| {
                // The worker ends when the queryable (and this sender) is dropped.
                let _ = tx.send(query);
            })
            .await
            .map_err(|e| zenoh_error("declare_queryable", key, e))?;
        let service_key = key.to_string();
        std::thread::Builder::new()
            .name(format!("pvla-zenoh-serve {key}"))
            .spawn(move || {
                for query in rx {
                    answer(&service_key, &query, &mut handler);
                }
            })
            .map_err(|e| zenoh_error("spawn service thread", key, e))?;
        Ok(Service::new(key, Box::new(queryable)))
    }
}

/// Decodes one query, runs the handler, and replies; every failure becomes
/// a `reply_err` the requester sees.
fn answer(key: &str, query: &Query, handler: &mut RequestHandler) {
    let outcome = query
        .payload()
        .ok_or_else(|| format!("request on `{key}` carries no payload"))
        .and_then(|p| msgpack::decode(&p.to_bytes()).map_err(|e| e.to_string()))
        .and_then(|request| {
            let id = request.header().correlation_id;
            let mut reply = handler(request)?;
            reply.header_mut().correlation_id = id;
            msgpack::encode(&reply).map_err(|e| e.to_string())
        });
    // A reply that cannot be sent means the requester has gone: nobody is
    // left to tell.
    let _ = match outcome {
        Ok(bytes) => query.reply(query.key_expr().clone(), bytes).wait(),
        Err(message) => query.reply_err(message).wait(),
    };
}

impl Transport for ZenohTransport {
    fn backend(&self) -> &'static str {
        "zenoh"
    }

    fn publish<'a>(
        &'a self,
        key: &'a str,
        message: &'a Message,
    ) -> BoxFuture<'a, Result<(), TransportError>> {
        Box::pin(self.publish_message(key, message))
    }

    fn subscribe<'a>(
        &'a self,
        key: &'a str,
    ) -> BoxFuture<'a, Result<Subscription, TransportError>> {
        Box::pin(self.subscribe_key(key))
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
        Box::pin(self.serve_key(key, handler))
    }
}

/// Polls `matching` every 10 ms until it reports a match, or fails with
/// `Timeout` once `timeout` has passed (the wait shared by publishers waiting
/// for subscribers and clients waiting for a service).
async fn poll_matching<F, Fut>(
    key: &str,
    timeout: Duration,
    mut matching: F,
) -> Result<(), TransportError>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<bool, TransportError>>,
{
    let deadline = Instant::now() + timeout;
    loop {
        if matching().await? {
            return Ok(());
        }
        if Instant::now() >= deadline {
            return Err(TransportError::Timeout {
                key: key.to_string(),
                timeout,
            });
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}
