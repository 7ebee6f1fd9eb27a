//! Out-of-process executors: an [`Executor`] served over a
//! [`pvla_transport::Transport`] by one process ([`ExecutorServer`], what
//! `pvla serve-executor` runs) and reached from another ([`RemoteExecutor`],
//! what a pipeline's `[executor] remote = "pvla/executor/<name>"` builds).
//!
//! # Protocol (version [`PROTOCOL_VERSION`])
//!
//! An executor served under key `K` (`pvla/executor/<name>`) answers three
//! request/reply services of the transport:
//!
//! | key | request | reply |
//! |---|---|---|
//! | `K/execute` | `execute_request` ([`ExecuteRequestMsg`]) | `execute_result` ([`ExecuteResult`]) |
//! | `K/describe` | `heartbeat`, `sequence` = protocol version | `heartbeat`, `node` = JSON `{"protocol": 1, "description": <ExecutorDescription>}` |
//! | `K/reset` | `heartbeat`, `sequence` = protocol version, `node` = JSON [`EpisodeSpec`] | `heartbeat`, `node` = JSON [`EpisodeStart`] |
//!
//! `execute` uses the transport's typed messages, so any peer written from
//! the pvla-transport wire schema can call it. `describe` and `reset` are
//! rare control calls whose bodies have no message type of their own; they
//! travel as JSON text in a heartbeat, whose `sequence` carries the protocol
//! version. A server refuses a control call of another version with an
//! error naming both versions.
//!
//! Every call is independent: the client keeps no session with the server
//! (only the description it read when it connected), so a server that is
//! restarted serves the very next request. An error of the executor (an
//! invalid request, a config it rejects, a panic) goes back to the caller
//! as an error reply ([`ExecutorError::Remote`]); the server goes on. No
//! reply within the timeout — nobody serves the key, or the serving process
//! died mid-request — is [`ExecutorError::Unreachable`], which an episode
//! loop records as a failed episode with [`unreachable_outcome`].

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use pvla_contracts::pipeline::REMOTE_EXECUTOR_PREFIX;
use pvla_contracts::{
    EpisodeSpec, EpisodeStart, ExecuteOutcome, ExecuteRequest, ExecutionTimings,
    ExecutorDescription, ComponentSource, Failure, FailureStage,
};
pub use pvla_transport::{BlockingTransport, TransportConfig};
use pvla_transport::{
    ExecuteRequestMsg, ExecuteResult, Header, Heartbeat, Message, Service, TransportError,
};
use serde::{Deserialize, Serialize};

use crate::{Executor, ExecutorError, validate_outcome, validate_request};

/// Version of the remote executor protocol described in the module docs.
pub const PROTOCOL_VERSION: u64 = 1;

/// The failure reason an episode records when its executor did not answer.
pub const UNREACHABLE_REASON: &str = "executor unreachable";

/// The sub-key of `key` serving `call` (`execute`, `describe`, `reset`).
fn call_key(key: &str, call: &str) -> String {
    format!("{key}/{call}")
}

/// Checks that `key` is `pvla/executor/<name>` with a plain name (no
/// wildcards, no further levels), the form a pipeline's `remote` takes.
pub fn check_key(key: &str) -> Result<(), ExecutorError> {
    let name = key.strip_prefix(REMOTE_EXECUTOR_PREFIX).unwrap_or("");
    if name.is_empty() || name.contains(['*', '$', '?', '#', '/']) {
        return Err(ExecutorError::InvalidConfig(format!(
            "a remote executor key must be `{REMOTE_EXECUTOR_PREFIX}<name>` with a plain name, got `{key}`"
        )));
    }
    Ok(())
}

/// What `describe` answers, as JSON in the reply heartbeat's `node`.
#[derive(Debug, Serialize, Deserialize)]
struct DescribeReply {
    protocol: u64,
    description: ExecutorDescription,
}

fn control_message(node: String) -> Message {
    Message::Heartbeat(Heartbeat {
        header: Header::now("pvla-executor"),
        node,
        sequence: PROTOCOL_VERSION,
    })
}

/// The executor a server hosts, shared by its three service threads.
type Shared = Arc<Mutex<Box<dyn Executor>>>;

fn lock(executor: &Shared) -> MutexGuard<'_, Box<dyn Executor>> {
    // A panic inside a call was caught and reported; the executor itself
    // is still there for the next call.
    executor.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs `call` on the hosted executor, turning a panic into an error reply
/// so that one bad call does not take the server down.
fn guarded<T>(
    executor: &Shared,
    what: &str,
    call: impl FnOnce(&mut dyn Executor) -> Result<T, ExecutorError>,
) -> Result<T, String> {
    let mut guard = lock(executor);
    match catch_unwind(AssertUnwindSafe(|| call(guard.as_mut()))) {
        Ok(result) => result.map_err(|e| e.to_string()),
        Err(panic) => {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a non-string panic payload".to_string());
            Err(format!("executor panicked in {what}: {message}"))
        }
    }
}

fn expect_control(message: Message, call: &str) -> Result<Heartbeat, String> {
    match message {
        Message::Heartbeat(beat) if beat.sequence == PROTOCOL_VERSION => Ok(beat),
        Message::Heartbeat(beat) => Err(format!(
            "`{call}` request speaks remote executor protocol version {}, this server speaks version {PROTOCOL_VERSION}",
            beat.sequence
        )),
        other => Err(format!(
            "`{call}` expects a heartbeat message, got {}",
            other.kind()
        )),
    }
}

/// Serves one executor on a key until dropped.
pub struct ExecutorServer {
    key: String,
    description: ExecutorDescription,
    // Dropping these undeclares the services.
    _services: Vec<Service>,
}

impl ExecutorServer {
    /// Serves `executor` on `key` (`pvla/executor/<name>`) over `transport`.
    /// Requests are answered one at a time on the transport's service
    /// threads; the executor is behind a mutex because its three calls have
    /// a service each.
    pub fn serve(
        transport: &BlockingTransport,
        key: &str,
        executor: Box<dyn Executor>,
    ) -> Result<Self, ExecutorError> {
        check_key(key)?;
        let description = executor.describe();
        let shared: Shared = Arc::new(Mutex::new(executor));
        let transport_error = |e: TransportError| ExecutorError::Transport {
            key: key.to_string(),
            message: e.to_string(),
        };

        let executor = shared.clone();
        let execute = transport
            .serve(
                &call_key(key, "execute"),
                Box::new(move |message| {
                    let Message::ExecuteRequest(request) = message else {
                        return Err(format!(
                            "`execute` expects an execute_request message, got {}",
                            message.kind()
                        ));
                    };
                    let outcome = guarded(&executor, "execute", |e| {
                        validate_request(&request.request)?;
                        let outcome = e.execute(&request.request)?;
                        validate_outcome(&outcome)?;
                        Ok(outcome)
                    })?;
                    Ok(Message::ExecuteResult(ExecuteResult {
                        header: Header::now("base_link"),
                        outcome,
                    }))
                }),
            )
            .map_err(transport_error)?;

        let executor = shared.clone();
        let describe = transport
            .serve(
                &call_key(key, "describe"),
                Box::new(move |message| {
                    expect_control(message, "describe")?;
                    let description = guarded(&executor, "describe", |e| Ok(e.describe()))?;
                    let reply = DescribeReply {
                        protocol: PROTOCOL_VERSION,
                        description,
                    };
                    let json = serde_json::to_string(&reply)
                        .map_err(|e| format!("cannot encode the description: {e}"))?;
                    Ok(control_message(json))
                }),
            )
            .map_err(transport_error)?;

        let executor = shared;
        let reset = transport
            .serve(
                &call_key(key, "reset"),
                Box::new(move |message| {
                    let beat = expect_control(message, "reset")?;
                    let episode: EpisodeSpec = serde_json::from_str(&beat.node)
                        .map_err(|e| format!("`reset` request is not an episode spec: {e}"))?;
                    let start = guarded(&executor, "reset", |e| e.reset(&episode))?;
                    let json = serde_json::to_string(&start)
                        .map_err(|e| format!("cannot encode the episode start: {e}"))?;
                    Ok(control_message(json))
                }),
            )
            .map_err(transport_error)?;

        Ok(ExecutorServer {
            key: key.to_string(),
            description,
            _services: vec![execute, describe, reset],
        })
    }

    /// The key this server answers on.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// What the hosted executor said about itself when it was served.
    pub fn description(&self) -> &ExecutorDescription {
        &self.description
    }
}

/// An executor in another process, reached over a transport. Every call
/// waits at most its timeout.
pub struct RemoteExecutor {
    link: Link,
    description: ExecutorDescription,
}

/// Where a [`RemoteExecutor`] sends its calls. Holds no session state: each
/// call is one request and its reply.
struct Link {
    transport: Arc<BlockingTransport>,
    key: String,
    timeout: Duration,
}

impl std::fmt::Debug for RemoteExecutor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteExecutor")
            .field("key", &self.link.key)
            .field("timeout", &self.link.timeout)
            .field("backend", &self.link.transport.backend())
            .finish()
    }
}

impl RemoteExecutor {
    /// Reaches the executor served on `key` over `transport` and reads its
    /// description (within `timeout`: a server that is not up yet is
    /// [`ExecutorError::Unreachable`]).
    pub fn connect(
        transport: Arc<BlockingTransport>,
        key: &str,
        timeout: Duration,
    ) -> Result<Self, ExecutorError> {
        check_key(key)?;
        let link = Link {
            transport,
            key: key.to_string(),
            timeout,
        };
        let description = link.describe()?;
        Ok(RemoteExecutor { link, description })
    }

    /// The remote executor a pipeline's `[executor]` and `[transport]` name:
    /// opens the transport and connects. The executor's `config` belongs to
    /// the serving process (`pvla serve-executor --config`), so a pipeline
    /// that gives one for a remote executor is refused rather than ignored.
    pub fn from_pipeline(
        executor: &pvla_contracts::ExecutorConfig,
        transport: &pvla_contracts::Transport,
    ) -> Result<Self, ExecutorError> {
        let ComponentSource::Remote { key, timeout_ms } = &executor.source else {
            return Err(ExecutorError::InvalidConfig(
                "[executor] does not name a `remote` executor".to_string(),
            ));
        };
        if executor.config.as_object().is_some_and(|c| !c.is_empty()) {
            return Err(ExecutorError::InvalidConfig(format!(
                "[executor] config {} is for the process serving `{}`: pass it to `pvla serve-executor --config`",
                executor.config, key.value
            )));
        }
        let settings = TransportConfig::from_pipeline(transport).ok_or_else(|| {
            ExecutorError::InvalidConfig(format!(
                "remote executor `{}` needs a transport, but [transport] is local",
                key.value
            ))
        })?;
        let transport =
            BlockingTransport::open(&settings).map_err(|e| ExecutorError::Transport {
                key: key.value.clone(),
                message: e.to_string(),
            })?;
        RemoteExecutor::connect(
            Arc::new(transport),
            &key.value,
            Duration::from_millis(*timeout_ms),
        )
    }

    /// The key the executor is served on.
    pub fn key(&self) -> &str {
        &self.link.key
    }

    /// How long each call waits for its reply.
    pub fn timeout(&self) -> Duration {
        self.link.timeout
    }

    /// Asks the server for its description now (`describe` returns the one
    /// read at connection).
    pub fn fetch_description(&self) -> Result<ExecutorDescription, ExecutorError> {
        self.link.describe()
    }
}

impl Link {
    fn describe(&self) -> Result<ExecutorDescription, ExecutorError> {
        let reply = self.control("describe", String::new())?;
        let reply: DescribeReply = serde_json::from_str(&reply).map_err(|e| {
            self.protocol_error(format!("`describe` reply is not a description: {e}"))
        })?;
        if reply.protocol != PROTOCOL_VERSION {
            return Err(self.protocol_error(format!(
                "the server speaks remote executor protocol version {}, this client speaks version {PROTOCOL_VERSION}",
                reply.protocol
            )));
        }
        Ok(reply.description)
    }

    fn control(&self, call: &str, body: String) -> Result<String, ExecutorError> {
        match self.call(call, &control_message(body))? {
            Message::Heartbeat(beat) => Ok(beat.node),
            other => Err(self.protocol_error(format!(
                "`{call}` answered with a {} message instead of a heartbeat",
                other.kind()
            ))),
        }
    }

    fn call(&self, call: &str, message: &Message) -> Result<Message, ExecutorError> {
        let key = call_key(&self.key, call);
        self.transport
            .request(&key, message, self.timeout)
            .map_err(|e| match e {
                TransportError::Timeout { .. } | TransportError::Closed(_) => {
                    ExecutorError::Unreachable {
                        key: key.clone(),
                        timeout: self.timeout,
                        message: e.to_string(),
                    }
                }
                TransportError::Remote { message, .. } => ExecutorError::Remote {
                    key: key.clone(),
                    message,
                },
                other => ExecutorError::Transport {
                    key: key.clone(),
                    message: other.to_string(),
                },
            })
    }

    fn protocol_error(&self, message: String) -> ExecutorError {
        ExecutorError::Transport {
            key: self.key.clone(),
            message,
        }
    }
}

impl Executor for RemoteExecutor {
    fn describe(&self) -> ExecutorDescription {
        self.description.clone()
    }

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<EpisodeStart, ExecutorError> {
        let body = serde_json::to_string(episode).map_err(|e| {
            ExecutorError::InvalidRequest(format!("cannot encode {episode:?}: {e}"))
        })?;
        let reply = self.link.control("reset", body)?;
        serde_json::from_str(&reply).map_err(|e| {
            self.link
                .protocol_error(format!("`reset` reply is not an episode start: {e}"))
        })
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteOutcome, ExecutorError> {
        validate_request(request)?;
        let message = Message::ExecuteRequest(ExecuteRequestMsg {
            header: Header::now("base_link"),
            request: request.clone(),
        });
        match self.link.call("execute", &message)? {
            Message::ExecuteResult(result) => {
                validate_outcome(&result.outcome)?;
                Ok(result.outcome)
            }
            other => Err(self.link.protocol_error(format!(
                "`execute` answered with a {} message instead of an execute_result",
                other.kind()
            ))),
        }
    }
}

/// The outcome an episode loop records for `error` when the executor could
/// not be reached ([`ExecutorError::Unreachable`]): a failed episode at
/// stage `other` with reason `"executor unreachable"`. `None` for every
/// other error, which the caller handles as it would from a local executor.
///
/// ```no_run
/// # use pvla_executors::{Executor, remote::unreachable_outcome};
/// # fn episode(executor: &mut dyn Executor, request: &pvla_contracts::ExecuteRequest)
/// #     -> Result<pvla_contracts::ExecuteOutcome, pvla_executors::ExecutorError> {
/// let outcome = match executor.execute(request) {
///     Ok(outcome) => outcome,
///     Err(error) => unreachable_outcome(&error).ok_or(error)?, // record it and go on
/// };
/// # Ok(outcome) }
/// ```
pub fn unreachable_outcome(error: &ExecutorError) -> Option<ExecuteOutcome> {
    matches!(error, ExecutorError::Unreachable { .. }).then(|| ExecuteOutcome {
        success: false,
        failure: Some(Failure {
            stage: FailureStage::Other,
            reason: UNREACHABLE_REASON.to_string(),
        }),
        trajectory: None,
        timings: ExecutionTimings::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_must_be_plain_executor_names() {
        check_key("pvla/executor/sim").unwrap();
        for bad in [
            "pvla/executor/",
            "pvla/executor/a/b",
            "pvla/executor/*",
            "executor/sim",
        ] {
            let err = check_key(bad).unwrap_err();
            assert!(err.to_string().contains(bad), "{err}");
        }
    }

    #[test]
    fn only_unreachable_maps_to_a_failed_episode() {
        let unreachable = ExecutorError::Unreachable {
            key: "pvla/executor/sim/execute".into(),
            timeout: Duration::from_millis(500),
            message: "no reply".into(),
        };
        let outcome = unreachable_outcome(&unreachable).unwrap();
        assert!(!outcome.success);
        let failure = outcome.failure.unwrap();
        assert_eq!(failure.stage, FailureStage::Other);
        assert_eq!(failure.reason, "executor unreachable");
        validate_outcome(&unreachable_outcome(&unreachable).unwrap()).unwrap();

        let remote = ExecutorError::Remote {
            key: "pvla/executor/sim/execute".into(),
            message: "invalid request: slot `pick` position[1] is NaN".into(),
        };
        assert!(unreachable_outcome(&remote).is_none());
    }

    #[test]
    fn a_control_call_of_another_version_is_refused_by_name() {
        let beat = Message::Heartbeat(Heartbeat {
            header: Header::now("x"),
            node: String::new(),
            sequence: 7,
        });
        let err = expect_control(beat, "describe").unwrap_err();
        assert!(
            err.contains("version 7") && err.contains("version 1"),
            "{err}"
        );
    }
}
