//! [`RemoteExecutor`]: an executor in another process.

use std::sync::Arc;
use std::time::Duration;

use pvla_interface::{EpisodeSpec, ExecuteRequest, ExecuteStep, ExecutorDescription};
use pvla_transport::{EpisodeSpecMsg, ExecuteRequestMsg, Header, Message};

use super::{BlockingTransport, Link, TransportConfig, check_key, control_message, open_transport};
use pvla_execution::{ExecutionError, Executor, validate_request};

/// An executor in another process, reached over a transport. Every call
/// waits at most its timeout; the description is read once, at connection.
#[derive(Debug)]
pub struct RemoteExecutor {
    link: Link,
    description: ExecutorDescription,
}

impl RemoteExecutor {
    /// Reaches the executor served on `key` over `transport` and reads its
    /// description (within `timeout`: a server that is not up yet is
    /// [`ExecutionError::Unreachable`]).
    pub fn connect(
        transport: Arc<BlockingTransport>,
        key: &str,
        timeout: Duration,
    ) -> Result<Self, ExecutionError> {
        check_key(key)?;
        let link = Link {
            transport,
            key: key.to_string(),
            timeout,
        };
        let description = describe(&link)?;
        Ok(RemoteExecutor { link, description })
    }

    /// Opens the transport `settings` name and connects to `key`.
    pub fn open(
        key: &str,
        settings: &TransportConfig,
        timeout: Duration,
    ) -> Result<Self, ExecutionError> {
        check_key(key)?;
        RemoteExecutor::connect(open_transport(settings, key)?, key, timeout)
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
    pub fn fetch_description(&self) -> Result<ExecutorDescription, ExecutionError> {
        describe(&self.link)
    }
}

fn describe(link: &Link) -> Result<ExecutorDescription, ExecutionError> {
    match link.call("describe", &control_message())? {
        Message::Description(d) => {
            link.check_protocol(d.protocol)?;
            d.executor_description()
                .map_err(|e| link.protocol_error(format!("`describe`: {e}")))
        }
        other => Err(link.unexpected("describe", "a description", &other)),
    }
}

impl Executor for RemoteExecutor {
    fn describe(&self) -> ExecutorDescription {
        self.description.clone()
    }

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        let message = Message::EpisodeSpec(EpisodeSpecMsg {
            header: Header::now("pvla-remote"),
            episode: episode.clone(),
        });
        match self.link.call("reset", &message)? {
            Message::Control(c) => self.link.check_protocol(c.protocol),
            other => Err(self.link.unexpected("reset", "a control", &other)),
        }
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError> {
        validate_request(request)?;
        let message = Message::ExecuteRequest(ExecuteRequestMsg {
            header: Header::now("base_link"),
            request: request.clone(),
        });
        match self.link.call("execute", &message)? {
            Message::ExecuteResult(result) => {
                pvla_execution::validate_step(&result.step)?;
                Ok(result.step)
            }
            other => Err(self.link.unexpected("execute", "an execute_result", &other)),
        }
    }
}
