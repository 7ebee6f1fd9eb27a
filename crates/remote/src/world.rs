//! [`RemoteWorld`]: a world in another process.

use std::sync::Arc;
use std::time::Duration;

use pvla_interface::{
    ApplyReport, Command, EpisodeSpec, Evaluation, GraspPose, Observation, SceneBox,
    WorldDescription,
};
use pvla_transport::{CommandMsg, EpisodeSpecMsg, GraspHintRequest, Header, Message};

use super::{
    BlockingTransport, Link, TransportConfig, check_world_key, control_message, open_transport,
};
use pvla_execution::{ExecutionError, World};

/// A world in another process (a simulator on a GPU box, a robot's
/// computer), reached over a transport. Every call waits at most its
/// timeout; the description is read once, at connection.
#[derive(Debug)]
pub struct RemoteWorld {
    link: Link,
    description: WorldDescription,
}

impl RemoteWorld {
    /// Opens the transport `settings` name and reaches the world served on
    /// `key` (`pvla/world/<name>`), reading its description within `timeout`.
    pub fn connect(
        key: &str,
        settings: &TransportConfig,
        timeout: Duration,
    ) -> Result<Self, ExecutionError> {
        check_world_key(key)?;
        RemoteWorld::over(open_transport(settings, key)?, key, timeout)
    }

    /// Reaches the world on `key` over an already open `transport`.
    pub fn over(
        transport: Arc<BlockingTransport>,
        key: &str,
        timeout: Duration,
    ) -> Result<Self, ExecutionError> {
        check_world_key(key)?;
        let link = Link {
            transport,
            key: key.to_string(),
            timeout,
        };
        let description = describe(&link)?;
        Ok(RemoteWorld { link, description })
    }

    /// The key the world is served on.
    pub fn key(&self) -> &str {
        &self.link.key
    }

    /// How long each call waits for its reply.
    pub fn timeout(&self) -> Duration {
        self.link.timeout
    }

    /// Sends `command` without checking it first, for the conformance
    /// cases that test whether the server refuses what the client would not
    /// send.
    pub fn apply_unchecked(&mut self, command: &Command) -> Result<ApplyReport, ExecutionError> {
        let message = Message::Command(CommandMsg {
            header: Header::now("base_link"),
            command: command.clone(),
        });
        match self.link.call("apply", &message)? {
            Message::ApplyReport(r) => Ok(r.report),
            other => Err(self.link.unexpected("apply", "an apply_report", &other)),
        }
    }

    /// Asks the server for its description now.
    pub fn fetch_description(&self) -> Result<WorldDescription, ExecutionError> {
        describe(&self.link)
    }

    fn observation(
        &self,
        call: &'static str,
        message: &Message,
    ) -> Result<Observation, ExecutionError> {
        match self.link.call(call, message)? {
            Message::Observation(o) => Ok(o.observation),
            other => Err(self.link.unexpected(call, "an observation", &other)),
        }
    }
}

fn describe(link: &Link) -> Result<WorldDescription, ExecutionError> {
    match link.call("describe", &control_message())? {
        Message::Description(d) => {
            link.check_protocol(d.protocol)?;
            d.world_description()
                .map_err(|e| link.protocol_error(format!("`describe`: {e}")))
        }
        other => Err(link.unexpected("describe", "a description", &other)),
    }
}

impl World for RemoteWorld {
    fn describe(&self) -> WorldDescription {
        self.description.clone()
    }

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        let message = Message::EpisodeSpec(EpisodeSpecMsg {
            header: Header::now("pvla-remote"),
            episode: episode.clone(),
        });
        self.observation("reset", &message)
    }

    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        self.observation("observe", &control_message())
    }

    fn apply(&mut self, command: &Command) -> Result<ApplyReport, ExecutionError> {
        command
            .validate()
            .map_err(|e| ExecutionError::InvalidRequest(e.to_string()))?;
        self.apply_unchecked(command)
    }

    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        match self.link.call("evaluate", &control_message())? {
            Message::Evaluation(e) => Ok(e.evaluation),
            other => Err(self.link.unexpected("evaluate", "an evaluation", &other)),
        }
    }

    fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutionError> {
        match self.link.call("collision_boxes", &control_message())? {
            Message::SceneBoxes(b) => Ok(b.boxes),
            other => Err(self
                .link
                .unexpected("collision_boxes", "scene_boxes", &other)),
        }
    }

    fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutionError> {
        let message = Message::GraspHintRequest(GraspHintRequest {
            header: Header::now("base_link"),
            pick,
        });
        match self.link.call("grasp_hint", &message)? {
            Message::GraspPose(g) => Ok(g.grasp),
            other => Err(self.link.unexpected("grasp_hint", "a grasp_pose", &other)),
        }
    }
}
