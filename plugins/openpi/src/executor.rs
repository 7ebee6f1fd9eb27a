//! The `openpi` policy executor: every `execute` sends the observation (as
//! the config maps it) to an openpi server, reads the action chunk of the
//! reply and answers one world command of its first `open_loop_horizon`
//! rows at `control_hz`. The policy never says `done`: the world's step
//! limit (or `[executor] max_calls`) ends the episode, as in openpi's own
//! evaluation loops.
//!
//! The connection is made at the first `reset` and kept across episodes;
//! after any failed call it is dropped and the next episode reconnects, so
//! a server that died or was restarted costs the episode it failed in and
//! no more. A reply the action space cannot use (wrong action dimension,
//! no `actions`) ends the episode with a recorded failure naming the shape;
//! a server error, a lost connection or a timeout is an `Err` the runner
//! records.

use std::time::{Duration, Instant};

use pvla_executors::{BuiltinExecutor, Executor, ExecutorError, FromConfig};
use pvla_interface::{
    CommandKind, ConsumedSlot, EpisodeSpec, ExecuteRequest, ExecuteStep, ExecutionTimings,
    ExecutorDescription, ExecutorKind, GeometryKind,
};

use crate::client::{ClientOptions, PolicyClient};
use crate::mapping::{ActionSpace, NAME, OpenpiConfig};

/// The executor.
pub struct OpenpiExecutor {
    config: OpenpiConfig,
    client: Option<PolicyClient>,
}

impl OpenpiExecutor {
    /// From a parsed config; nothing is connected until the first `reset`.
    pub fn new(config: OpenpiConfig) -> OpenpiExecutor {
        OpenpiExecutor {
            config,
            client: None,
        }
    }

    pub fn config(&self) -> &OpenpiConfig {
        &self.config
    }

    fn options(&self) -> ClientOptions {
        ClientOptions {
            connect_timeout: Duration::from_millis(self.config.connect_timeout_ms),
            call_timeout: Duration::from_millis(self.config.timeout_ms),
            api_key: self.config.api_key.clone(),
        }
    }
}

fn failed(e: crate::OpenpiError) -> ExecutorError {
    ExecutorError::Internal {
        executor: NAME.into(),
        message: e.to_string(),
    }
}

impl Executor for OpenpiExecutor {
    fn describe(&self) -> ExecutorDescription {
        let point = |slot: &str| ConsumedSlot {
            slot: slot.into(),
            kind: GeometryKind::Point,
            grasp: false,
        };
        ExecutorDescription {
            name: NAME.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            kind: ExecutorKind::Policy,
            slots: vec![point("pick"), point("place")],
            commands: vec![match self.config.action_space {
                ActionSpace::EeDeltas => CommandKind::EndEffectorDeltas,
                ActionSpace::JointVelocities => CommandKind::JointVelocities,
            }],
            observe_every_step: true,
            capabilities: vec![
                format!("preset:{}", self.config.preset),
                format!("guidance:{}", self.config.guidance.as_str()),
            ],
        }
    }

    fn reset(&mut self, _episode: &EpisodeSpec) -> Result<(), ExecutorError> {
        if self.client.is_none() {
            self.client =
                Some(PolicyClient::connect(&self.config.uri, &self.options()).map_err(failed)?);
        }
        Ok(())
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutorError> {
        let observation = request.observation.as_ref().ok_or_else(|| {
            ExecutorError::InvalidRequest(format!(
                "{NAME}: step {} carries no observation (a policy observes every step)",
                request.step
            ))
        })?;
        let frame = self
            .config
            .observation_frame(observation, &request.robot, &request.targets)?;
        let started = Instant::now();
        let client = match self.client.as_mut() {
            Some(c) => c,
            None => self
                .client
                .insert(PolicyClient::connect(&self.config.uri, &self.options()).map_err(failed)?),
        };
        let reply = match client.infer(&frame) {
            Ok(reply) => reply,
            Err(e) => {
                // The connection is spent: the next episode reconnects.
                self.client = None;
                return Err(failed(e));
            }
        };
        let timings = ExecutionTimings {
            planning_s: started.elapsed().as_secs_f64(),
            execution_s: 0.0,
        };
        Ok(
            match self.config.command_from_reply(&reply, &request.robot) {
                Ok(command) => ExecuteStep {
                    commands: vec![command],
                    done: false,
                    failure: None,
                    timings,
                },
                Err(failure) => ExecuteStep {
                    commands: Vec::new(),
                    done: true,
                    failure: Some(failure),
                    timings,
                },
            },
        )
    }
}

impl FromConfig for OpenpiExecutor {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutorError> {
        Ok(OpenpiExecutor::new(OpenpiConfig::from_json(config)?))
    }
}

fn create(config: &serde_json::Value) -> Result<Box<dyn Executor>, ExecutorError> {
    Ok(Box::new(OpenpiExecutor::from_config(config)?))
}

inventory::submit!(BuiltinExecutor { name: NAME, create });
