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
//!
//! With `guidance = "handoff"` the calls alternate between planned segments
//! and policy segments (`crate::handoff`); the PICK slot then asks for the
//! runner's grasp from perception.

use std::time::{Duration, Instant};

use pvla_execution::{BuiltinExecutor, ExecutionError, Executor, FromConfig};
use pvla_interface::{
    CommandKind, ConsumedSlot, EpisodeSpec, ExecuteRequest, ExecuteStep, ExecutionTimings,
    ExecutorDescription, ExecutorKind,
};

use crate::client::{ClientOptions, PolicyClient};
use crate::handoff::{Handoff, PolicyStep};
use crate::mapping::{ActionSpace, NAME, OpenpiConfig};

/// The executor.
pub struct OpenpiExecutor {
    config: OpenpiConfig,
    client: Option<PolicyClient>,
    /// With `guidance = "handoff"`: the planned segments' state.
    handoff: Option<Handoff>,
}

impl OpenpiExecutor {
    /// From a parsed config; nothing is connected until the first `reset`.
    pub fn new(config: OpenpiConfig) -> OpenpiExecutor {
        let handoff = config.handoff.clone().map(Handoff::new);
        OpenpiExecutor {
            config,
            client: None,
            handoff,
        }
    }

    pub fn config(&self) -> &OpenpiConfig {
        &self.config
    }
}

fn options(config: &OpenpiConfig) -> ClientOptions {
    ClientOptions {
        connect_timeout: Duration::from_millis(config.connect_timeout_ms),
        call_timeout: Duration::from_millis(config.timeout_ms),
        api_key: config.api_key.clone(),
    }
}

/// One policy call: the observation of `request` with the prompt of
/// `prompt`, the reply's command (or the recorded failure of a reply the
/// action space cannot use).
fn call_policy(
    config: &OpenpiConfig,
    client: &mut Option<PolicyClient>,
    request: &ExecuteRequest,
    prompt: &str,
) -> Result<PolicyStep, ExecutionError> {
    let observation = request.observation.as_ref().ok_or_else(|| {
        ExecutionError::InvalidRequest(format!(
            "{NAME}: step {} carries no observation (a policy observes every step)",
            request.step
        ))
    })?;
    let frame = config.observation_frame(observation, &request.robot, &request.targets, prompt)?;
    let started = Instant::now();
    let connected = match client.as_mut() {
        Some(c) => c,
        None => {
            client.insert(PolicyClient::connect(&config.uri, &options(config)).map_err(failed)?)
        }
    };
    let reply = match connected.infer(&frame) {
        Ok(reply) => reply,
        Err(e) => {
            // The connection is spent: the next episode reconnects.
            *client = None;
            return Err(failed(e));
        }
    };
    Ok(PolicyStep {
        command: config.command_from_reply(&reply, &request.robot),
        seconds: started.elapsed().as_secs_f64(),
    })
}

fn failed(e: crate::OpenpiError) -> ExecutionError {
    ExecutionError::Internal {
        executor: NAME.into(),
        message: e.to_string(),
    }
}

impl Executor for OpenpiExecutor {
    fn describe(&self) -> ExecutorDescription {
        let handoff = self.handoff.is_some();
        let mut commands = vec![match self.config.action_space {
            ActionSpace::EeDeltas => CommandKind::EndEffectorDeltas,
            ActionSpace::JointVelocities => CommandKind::JointVelocities,
        }];
        if handoff {
            commands.extend([CommandKind::JointTrajectory, CommandKind::Gripper]);
        }
        ExecutorDescription {
            name: NAME.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            kind: ExecutorKind::Policy,
            // The handoff's planned approach goes to the grasp from perception.
            slots: vec![
                ConsumedSlot::point("pick", handoff),
                ConsumedSlot::point("place", false),
            ],
            commands,
            observe_every_step: true,
            capabilities: vec![
                format!("preset:{}", self.config.preset),
                format!("guidance:{}", self.config.guidance.as_str()),
            ],
        }
    }

    fn reset(&mut self, _episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        if self.client.is_none() {
            self.client = Some(
                PolicyClient::connect(&self.config.uri, &options(&self.config)).map_err(failed)?,
            );
        }
        if let Some(h) = self.handoff.as_mut() {
            h.reset();
        }
        Ok(())
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError> {
        let OpenpiExecutor {
            config,
            client,
            handoff,
        } = self;
        if let Some(handoff) = handoff {
            return handoff.execute(request, &mut |prompt| {
                call_policy(config, client, request, prompt)
            });
        }
        let step = call_policy(config, client, request, &config.prompt)?;
        Ok(ExecuteStep::next(step.command).timed(ExecutionTimings::planning(step.seconds)))
    }
}

impl FromConfig for OpenpiExecutor {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutionError> {
        Ok(OpenpiExecutor::new(OpenpiConfig::from_json(config)?))
    }
}

fn create(config: &serde_json::Value) -> Result<Box<dyn Executor>, ExecutionError> {
    Ok(Box::new(OpenpiExecutor::from_config(config)?))
}

inventory::submit!(BuiltinExecutor { name: NAME, create });
