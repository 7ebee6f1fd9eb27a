//! Out-of-process executors and worlds over a [`pvla_transport::Transport`].
//!
//! One process serves an [`Executor`](pvla_execution::Executor) or a
//! [`World`](pvla_execution::World) ([`serve_executor`] / [`serve_world`], what
//! `pvla serve-executor` runs); another reaches it ([`RemoteExecutor`],
//! [`RemoteWorld`]), which implements the same trait, so the runner does not
//! care which it holds.
//!
//! # Protocol (version [`PROTOCOL_VERSION`])
//!
//! Every call is a request/reply service of the transport under the served
//! key `K` (Zenoh: a queryable on `K/<call>`; LCM: the channels
//! `K/<call>/request` and `K/<call>/reply`), with the typed messages of
//! `pvla-transport` (wire schema `SCHEMA_VERSION` 2, checked by both codecs).
//!
//! An executor on `K = pvla/executor/<name>`:
//!
//! | call | request | reply |
//! |---|---|---|
//! | `K/describe` | `control` | `description` (kind `executor`) |
//! | `K/reset` | `episode_spec` | `control` |
//! | `K/execute` | `execute_request` | `execute_result` (an `ExecuteStep`) |
//!
//! A world on `K = pvla/world/<name>`:
//!
//! | call | request | reply |
//! |---|---|---|
//! | `K/describe` | `control` | `description` (kind `world`) |
//! | `K/reset` | `episode_spec` | `observation` |
//! | `K/observe` | `control` | `observation` |
//! | `K/apply` | `command` | `apply_report` |
//! | `K/evaluate` | `control` | `evaluation` |
//! | `K/collision_boxes` | `control` | `scene_boxes` |
//! | `K/grasp_hint` | `grasp_hint_request` | `grasp_pose` |
//!
//! Any call may instead be answered with an `error` message (kind
//! `invalid_request`, `invalid_config`, `internal` or `not_offered`, and the
//! server's text): the served executor or world refused the call, or
//! panicked; the server goes on. A `control` request or a `description` of
//! another protocol version is refused with an error naming both versions,
//! on either side.
//!
//! The client keeps no session with the server, only the description it read
//! when it connected, so a restarted server answers the very next call. No
//! reply within the timeout is [`ExecutionError::Unreachable`], whose message
//! tells a hung server (the timeout ran out) from a dead or absent one (the
//! transport gave up early: nobody serves the key); the runner records it as
//! a failed episode with [`unreachable_failure`].

mod executor;
mod server;
mod sidecar;
mod world;

use std::sync::Arc;
use std::time::{Duration, Instant};

use pvla_interface::{ExecuteOutcome, ExecutionTimings, Failure, FailureStage};
pub use pvla_transport::{BlockingTransport, TransportConfig};
use pvla_transport::{ControlMsg, ErrorKind, Header, Message, TransportError};

pub use executor::RemoteExecutor;
pub use server::{ExecutorServer, WorldServer, serve_executor, serve_world};
pub use sidecar::{SidecarNotReady, SidecarProcess};
pub use world::RemoteWorld;

use pvla_execution::ExecutionError;

/// Version of the remote protocol described in the module docs.
pub const PROTOCOL_VERSION: u32 = 2;

/// Where remote executors are served: `pvla/executor/<name>`.
pub const REMOTE_EXECUTOR_PREFIX: &str = "pvla/executor/";

/// Where remote worlds are served: `pvla/world/<name>`.
pub const REMOTE_WORLD_PREFIX: &str = "pvla/world/";

/// The failure reason an episode records when its executor did not answer.
pub const UNREACHABLE_REASON: &str = "executor unreachable";

/// The failure reason an episode records when its world did not answer.
pub const WORLD_UNREACHABLE_REASON: &str = "world unreachable";

/// The sub-key of `key` serving `call` (`execute`, `describe`, ...).
fn call_key(key: &str, call: &str) -> String {
    format!("{key}/{call}")
}

/// Checks that `key` is `pvla/executor/<name>` with a plain name (no
/// wildcards, no further levels), the form a pipeline's `remote` takes.
pub fn check_key(key: &str) -> Result<(), ExecutionError> {
    check_prefixed_key(key, REMOTE_EXECUTOR_PREFIX, "executor")
}

/// Checks that `key` is `pvla/world/<name>` with a plain name.
pub fn check_world_key(key: &str) -> Result<(), ExecutionError> {
    check_prefixed_key(key, REMOTE_WORLD_PREFIX, "world")
}

fn check_prefixed_key(key: &str, prefix: &str, what: &str) -> Result<(), ExecutionError> {
    let name = key.strip_prefix(prefix).unwrap_or("");
    if name.is_empty() || name.contains(['*', '$', '?', '#', '/']) {
        return Err(ExecutionError::InvalidConfig(format!(
            "a remote {what} key must be `{prefix}<name>` with a plain name, got `{key}`"
        )));
    }
    Ok(())
}

/// Opens the transport `settings` name, for the remote thing on `key`.
fn open_transport(
    settings: &TransportConfig,
    key: &str,
) -> Result<Arc<BlockingTransport>, ExecutionError> {
    BlockingTransport::open(settings)
        .map(Arc::new)
        .map_err(|e| ExecutionError::Transport {
            key: key.to_string(),
            message: e.to_string(),
        })
}

fn control_message() -> Message {
    Message::Control(ControlMsg {
        header: Header::now("pvla-remote"),
        protocol: PROTOCOL_VERSION,
    })
}

/// What a server refusing a call sends for `error`.
fn error_kind(error: &ExecutionError) -> ErrorKind {
    match error {
        ExecutionError::InvalidRequest(_) | ExecutionError::InvalidOutcome(_) => {
            ErrorKind::InvalidRequest
        }
        ExecutionError::InvalidConfig(_) => ErrorKind::InvalidConfig,
        ExecutionError::NotOffered { .. } => ErrorKind::NotOffered,
        _ => ErrorKind::Internal,
    }
}

/// Where a remote client sends its calls. Holds no session state: each call
/// is one request and its reply.
struct Link {
    transport: Arc<BlockingTransport>,
    key: String,
    timeout: Duration,
}

impl Link {
    /// Sends `message` to `K/call` and returns the reply; an `error` reply
    /// becomes [`ExecutionError::Remote`] (or `NotOffered`, naming `what`).
    fn call(&self, call: &'static str, message: &Message) -> Result<Message, ExecutionError> {
        let key = call_key(&self.key, call);
        let started = Instant::now();
        let reply = self
            .transport
            .request(&key, message, self.timeout)
            .map_err(|e| match e {
                TransportError::Timeout { .. } | TransportError::Closed(_) => {
                    let waited = started.elapsed();
                    let message = if waited + Duration::from_millis(5) >= self.timeout {
                        "the server did not answer in time: it is up but hung or too slow"
                            .to_string()
                    } else {
                        format!(
                            "no server answered (gave up after {waited:.0?}): nobody serves the key, or its process went away"
                        )
                    };
                    ExecutionError::Unreachable {
                        key: key.clone(),
                        timeout: self.timeout,
                        message,
                    }
                }
                TransportError::Remote { message, .. } => ExecutionError::Remote {
                    key: key.clone(),
                    message,
                },
                other => ExecutionError::Transport {
                    key: key.clone(),
                    message: other.to_string(),
                },
            })?;
        match reply {
            Message::Error(e) if e.kind == ErrorKind::NotOffered => {
                Err(ExecutionError::NotOffered {
                    world: self.key.clone(),
                    what: call,
                })
            }
            Message::Error(e) => Err(ExecutionError::Remote {
                key,
                message: format!("{}: {}", e.kind, e.message),
            }),
            other => Ok(other),
        }
    }

    fn protocol_error(&self, message: String) -> ExecutionError {
        ExecutionError::Transport {
            key: self.key.clone(),
            message,
        }
    }

    fn unexpected(&self, call: &str, want: &str, got: &Message) -> ExecutionError {
        self.protocol_error(format!(
            "`{call}` answered with a {} message instead of {want}",
            got.kind()
        ))
    }

    /// Refuses a description of another protocol version, naming both.
    fn check_protocol(&self, found: u32) -> Result<(), ExecutionError> {
        if found != PROTOCOL_VERSION {
            return Err(self.protocol_error(format!(
                "the server on `{}` speaks remote protocol version {found}, this client speaks version {PROTOCOL_VERSION}",
                self.key
            )));
        }
        Ok(())
    }
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("key", &self.key)
            .field("timeout", &self.timeout)
            .field("backend", &self.transport.backend())
            .finish()
    }
}

/// The failure an episode records for `error` when its executor or world
/// could not be reached ([`ExecutionError::Unreachable`]): stage `other`,
/// reason `"executor unreachable: ..."` or `"world unreachable: ..."` (by
/// the key's prefix). `None` for every other error, which the caller handles
/// as it would from an in-process executor or world.
pub fn unreachable_failure(error: &ExecutionError) -> Option<Failure> {
    let ExecutionError::Unreachable {
        key,
        timeout,
        message,
    } = error
    else {
        return None;
    };
    let what = if key.starts_with(REMOTE_WORLD_PREFIX) {
        WORLD_UNREACHABLE_REASON
    } else {
        UNREACHABLE_REASON
    };
    Some(Failure {
        stage: FailureStage::Other,
        reason: format!("{what}: `{key}` gave no reply within {timeout:?} ({message})"),
    })
}

/// The outcome an episode loop records for an unreachable executor or world
/// ([`unreachable_failure`]): a failed episode. `None` for other errors.
///
/// ```no_run
/// # use pvla_execution::Executor;
/// # use pvla_remote::unreachable_outcome;
/// # fn episode(executor: &mut dyn Executor, request: &pvla_interface::ExecuteRequest)
/// #     -> Result<Option<pvla_interface::ExecuteOutcome>, pvla_execution::ExecutionError> {
/// match executor.execute(request) {
///     Ok(_step) => Ok(None), // apply its commands, call again
///     Err(error) => Ok(Some(unreachable_outcome(&error).ok_or(error)?)), // record it, go on
/// }
/// # }
/// ```
pub fn unreachable_outcome(error: &ExecutionError) -> Option<ExecuteOutcome> {
    unreachable_failure(error).map(|failure| ExecuteOutcome {
        success: false,
        failure: Some(failure),
        trajectory: None,
        timings: ExecutionTimings::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_must_be_plain_names() {
        check_key("pvla/executor/sim").unwrap();
        check_world_key("pvla/world/sim").unwrap();
        for bad in [
            "pvla/executor/",
            "pvla/executor/a/b",
            "pvla/executor/*",
            "executor/sim",
            "pvla/world/sim",
        ] {
            let err = check_key(bad).unwrap_err();
            assert!(err.to_string().contains(bad), "{err}");
        }
        assert!(check_world_key("pvla/executor/sim").is_err());
    }

    #[test]
    fn only_unreachable_maps_to_a_failed_episode() {
        let unreachable = ExecutionError::Unreachable {
            key: "pvla/executor/sim/execute".into(),
            timeout: Duration::from_millis(500),
            message: "no reply".into(),
        };
        let outcome = unreachable_outcome(&unreachable).unwrap();
        assert!(!outcome.success);
        let failure = outcome.failure.unwrap();
        assert_eq!(failure.stage, FailureStage::Other);
        assert!(
            failure.reason.starts_with("executor unreachable: "),
            "{failure:?}"
        );
        let world = ExecutionError::Unreachable {
            key: "pvla/world/sim/apply".into(),
            timeout: Duration::from_millis(500),
            message: "no reply".into(),
        };
        let failure = unreachable_failure(&world).unwrap();
        assert!(
            failure.reason.starts_with("world unreachable: "),
            "{failure:?}"
        );

        let remote = ExecutionError::Remote {
            key: "pvla/executor/sim/execute".into(),
            message: "invalid request: slot `pick` position[1] is NaN".into(),
        };
        assert!(unreachable_outcome(&remote).is_none());
    }
}
