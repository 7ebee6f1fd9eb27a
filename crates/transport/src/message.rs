//! The messages that travel between Pointing-VLA processes.
//!
//! Each message is a [`Header`] (time of validity, frame, correlation id) plus
//! a body. Bodies are the plain boundary data of [`pvla_interface`], so an
//! executor or a world behind a transport receives exactly the
//! [`ExecuteRequest`], [`Command`] or [`EpisodeSpec`] an in-process one does;
//! only what the wire needs (header, schema version, message type, the
//! remote protocol's version and errors) is added here. Both codecs ([`crate::msgpack`] and, with feature `lcm`,
//! `crate::lcm`) encode exactly these values.

use std::time::{SystemTime, UNIX_EPOCH};

use pvla_interface::{
    ApplyReport, Command, EpisodeSpec, Evaluation, ExecuteRequest, ExecuteStep,
    ExecutorDescription, GeometryKind, GraspPose, Heatmap, Observation, SceneBox, SlotTarget,
    WorldDescription,
};

/// Version of the wire schema of these messages, carried by every encoded
/// message. Bumped on any change an older reader could misread.
pub const SCHEMA_VERSION: u32 = 2;

/// What every message says about itself.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// When the content was valid: nanoseconds since the UNIX epoch (UTC).
    pub stamp_ns: i64,
    /// The coordinate frame the content is expressed in (`"camera"` for
    /// normalized image coordinates, `"base_link"` for the robot frame), or
    /// the sensor that produced it.
    pub frame_id: String,
    /// Matches a reply to its request: a request's id is set by the
    /// transport's `request`, and a reply carries the id of the request it
    /// answers. Zero on plain publications.
    pub correlation_id: u64,
}

impl Header {
    /// A header stamped now, in `frame_id`, with no correlation id.
    pub fn now(frame_id: impl Into<String>) -> Self {
        Header {
            stamp_ns: now_ns(),
            frame_id: frame_id.into(),
            correlation_id: 0,
        }
    }
}

/// Nanoseconds since the UNIX epoch, saturating (a clock before 1970 gives 0).
pub fn now_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
        .unwrap_or(0)
}

/// A head's output for one slot, in image space, optionally already lifted
/// to the robot frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SpatialTarget {
    pub header: Header,
    /// Slot name from the contract, e.g. `"pick"`.
    pub slot: String,
    /// Name of the head that produced the target (the pipeline's `[heads.<name>]`).
    pub head: String,
    /// Geometry kind the head emitted.
    pub kind: GeometryKind,
    /// The normalized image point (x, y) in `[0,1]^2`: the point itself, the
    /// heatmap's peak, or the trajectory's first waypoint.
    pub image_point: [f64; 2],
    /// The heatmap of logits, present when `kind` is `heatmap`.
    pub heatmap: Option<Heatmap>,
    /// Normalized image waypoints, present when `kind` is `trajectory`.
    pub trajectory: Option<Vec<[f64; 2]>>,
    /// The point lifted to the robot frame (metres), once depth and
    /// extrinsics have been applied.
    pub robot_position: Option<[f64; 3]>,
}

impl SpatialTarget {
    /// The executor-facing slot target, for a target already lifted to the
    /// robot frame; `None` while `robot_position` is unset.
    pub fn to_slot_target(&self) -> Option<SlotTarget> {
        Some(SlotTarget {
            slot: self.slot.clone(),
            head: self.head.clone(),
            kind: self.kind,
            position: self.robot_position?,
            orientation_xyzw: None,
            image_point: self.image_point,
            heatmap: self.heatmap.clone(),
            trajectory: self.trajectory.clone(),
            grasp: None,
        })
    }
}

/// A camera frame with the robot state and instruction at that time.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservationMsg {
    pub header: Header,
    pub observation: Observation,
}

/// A call to a remote executor.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecuteRequestMsg {
    pub header: Header,
    pub request: ExecuteRequest,
}

/// A remote executor's answer to an [`ExecuteRequestMsg`]: one step.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecuteResult {
    pub header: Header,
    pub step: ExecuteStep,
}

/// Which episode to set up: a `reset` request to a world or an executor.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeSpecMsg {
    pub header: Header,
    pub episode: EpisodeSpec,
}

/// One command for a world: an `apply` request.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandMsg {
    pub header: Header,
    pub command: Command,
}

/// A world's answer to a [`CommandMsg`].
#[derive(Debug, Clone, PartialEq)]
pub struct ApplyReportMsg {
    pub header: Header,
    pub report: ApplyReport,
}

/// A world's judgement of an episode: the answer to `evaluate`.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluationMsg {
    pub header: Header,
    pub evaluation: Evaluation,
}

/// A call without arguments (`describe`, `observe`, `evaluate`,
/// `collision_boxes`), or the acknowledgement of a call without a result
/// (an executor's `reset`). Carries the version of the remote protocol
/// the sender speaks, so either side can refuse another version by name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControlMsg {
    pub header: Header,
    pub protocol: u32,
}

/// What a description describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DescriptionKind {
    Executor,
    World,
}

impl DescriptionKind {
    pub fn as_str(self) -> &'static str {
        match self {
            DescriptionKind::Executor => "executor",
            DescriptionKind::World => "world",
        }
    }

    pub fn from_wire(name: &str) -> Option<Self> {
        [DescriptionKind::Executor, DescriptionKind::World]
            .into_iter()
            .find(|k| k.as_str() == name)
    }
}

/// The answer to `describe`: an [`ExecutorDescription`] or a
/// [`WorldDescription`] as JSON text (the `pvla-interface` serde form), with
/// the remote protocol version of the server. Descriptions are read once per
/// connection, so their bodies are not typed on the wire; `kind` says which
/// of the two `json` holds, and the decoders check that it parses as that.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DescriptionMsg {
    pub header: Header,
    pub protocol: u32,
    pub kind: DescriptionKind,
    pub json: String,
}

impl DescriptionMsg {
    /// The description of an executor.
    pub fn executor(header: Header, protocol: u32, description: &ExecutorDescription) -> Self {
        DescriptionMsg {
            header,
            protocol,
            kind: DescriptionKind::Executor,
            json: serde_json::to_string(description)
                .expect("an executor description always serializes"),
        }
    }

    /// The description of a world.
    pub fn world(header: Header, protocol: u32, description: &WorldDescription) -> Self {
        DescriptionMsg {
            header,
            protocol,
            kind: DescriptionKind::World,
            json: serde_json::to_string(description)
                .expect("a world description always serializes"),
        }
    }

    /// The executor description `json` holds.
    pub fn executor_description(&self) -> Result<ExecutorDescription, String> {
        self.parse(DescriptionKind::Executor)
    }

    /// The world description `json` holds.
    pub fn world_description(&self) -> Result<WorldDescription, String> {
        self.parse(DescriptionKind::World)
    }

    fn parse<T: serde::de::DeserializeOwned>(&self, want: DescriptionKind) -> Result<T, String> {
        if self.kind != want {
            return Err(format!(
                "the description is of {} {}, not of {} {}",
                article(self.kind),
                self.kind.as_str(),
                article(want),
                want.as_str()
            ));
        }
        serde_json::from_str(&self.json)
            .map_err(|e| format!("the {} description does not parse: {e}", want.as_str()))
    }
}

fn article(kind: DescriptionKind) -> &'static str {
    match kind {
        DescriptionKind::Executor => "an",
        DescriptionKind::World => "a",
    }
}

/// A world's obstacle boxes: the answer to `collision_boxes`.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneBoxesMsg {
    pub header: Header,
    pub boxes: Vec<SceneBox>,
}

/// A `grasp_hint` request: the pick position (robot frame, metres).
#[derive(Debug, Clone, PartialEq)]
pub struct GraspHintRequest {
    pub header: Header,
    pub pick: [f64; 3],
}

/// A grasp: the answer to `grasp_hint`.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspPoseMsg {
    pub header: Header,
    pub grasp: GraspPose,
}

/// Why a server refused a call.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorKind {
    /// The request cannot be acted on (a NaN target, a refused command, a
    /// message of the wrong type or protocol version).
    InvalidRequest,
    /// The served executor or world rejected its configuration.
    InvalidConfig,
    /// The executor or world failed (or panicked) in a way that is not the
    /// task's outcome.
    Internal,
    /// A world was asked for an aid (`collision_boxes`, `grasp_hint`) it
    /// does not offer.
    NotOffered,
}

impl ErrorKind {
    pub const ALL: [ErrorKind; 4] = [
        ErrorKind::InvalidRequest,
        ErrorKind::InvalidConfig,
        ErrorKind::Internal,
        ErrorKind::NotOffered,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            ErrorKind::InvalidRequest => "invalid_request",
            ErrorKind::InvalidConfig => "invalid_config",
            ErrorKind::Internal => "internal",
            ErrorKind::NotOffered => "not_offered",
        }
    }

    pub fn from_wire(name: &str) -> Option<Self> {
        ErrorKind::ALL.into_iter().find(|k| k.as_str() == name)
    }
}

impl std::fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A server's typed refusal of a call, sent as the reply instead of the
/// call's result. (A request that does not even decode is answered by the
/// transport's own error reply, [`crate::TransportError::Remote`].)
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ErrorMsg {
    pub header: Header,
    pub kind: ErrorKind,
    pub message: String,
}

/// "I am alive": sent periodically by every long-running node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Heartbeat {
    pub header: Header,
    /// Name of the node, e.g. `"executor/widowx-sim"`.
    pub node: String,
    /// Increases by one per heartbeat of this node, so a gap shows a loss.
    pub sequence: u64,
}

/// Any message of this crate.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    SpatialTarget(SpatialTarget),
    Observation(ObservationMsg),
    ExecuteRequest(ExecuteRequestMsg),
    ExecuteResult(ExecuteResult),
    Heartbeat(Heartbeat),
    EpisodeSpec(EpisodeSpecMsg),
    Command(CommandMsg),
    ApplyReport(ApplyReportMsg),
    Evaluation(EvaluationMsg),
    Control(ControlMsg),
    Description(DescriptionMsg),
    SceneBoxes(SceneBoxesMsg),
    GraspHintRequest(GraspHintRequest),
    GraspPose(GraspPoseMsg),
    Error(ErrorMsg),
}

/// The type tag of a [`Message`], as written on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageKind {
    SpatialTarget,
    Observation,
    ExecuteRequest,
    ExecuteResult,
    Heartbeat,
    EpisodeSpec,
    Command,
    ApplyReport,
    Evaluation,
    Control,
    Description,
    SceneBoxes,
    GraspHintRequest,
    GraspPose,
    Error,
}

impl MessageKind {
    pub const ALL: [MessageKind; 15] = [
        MessageKind::SpatialTarget,
        MessageKind::Observation,
        MessageKind::ExecuteRequest,
        MessageKind::ExecuteResult,
        MessageKind::Heartbeat,
        MessageKind::EpisodeSpec,
        MessageKind::Command,
        MessageKind::ApplyReport,
        MessageKind::Evaluation,
        MessageKind::Control,
        MessageKind::Description,
        MessageKind::SceneBoxes,
        MessageKind::GraspHintRequest,
        MessageKind::GraspPose,
        MessageKind::Error,
    ];

    /// The wire name (`type` field of the msgpack envelope).
    pub fn as_str(self) -> &'static str {
        match self {
            MessageKind::SpatialTarget => "spatial_target",
            MessageKind::Observation => "observation",
            MessageKind::ExecuteRequest => "execute_request",
            MessageKind::ExecuteResult => "execute_result",
            MessageKind::Heartbeat => "heartbeat",
            MessageKind::EpisodeSpec => "episode_spec",
            MessageKind::Command => "command",
            MessageKind::ApplyReport => "apply_report",
            MessageKind::Evaluation => "evaluation",
            MessageKind::Control => "control",
            MessageKind::Description => "description",
            MessageKind::SceneBoxes => "scene_boxes",
            MessageKind::GraspHintRequest => "grasp_hint_request",
            MessageKind::GraspPose => "grasp_pose",
            MessageKind::Error => "error",
        }
    }

    /// The kind with wire name `name`, if any.
    pub fn from_wire(name: &str) -> Option<Self> {
        MessageKind::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// Every wire name, comma separated (for error messages).
    pub fn known() -> String {
        MessageKind::ALL.map(MessageKind::as_str).join(", ")
    }
}

impl std::fmt::Display for MessageKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Message {
    pub fn kind(&self) -> MessageKind {
        match self {
            Message::SpatialTarget(_) => MessageKind::SpatialTarget,
            Message::Observation(_) => MessageKind::Observation,
            Message::ExecuteRequest(_) => MessageKind::ExecuteRequest,
            Message::ExecuteResult(_) => MessageKind::ExecuteResult,
            Message::Heartbeat(_) => MessageKind::Heartbeat,
            Message::EpisodeSpec(_) => MessageKind::EpisodeSpec,
            Message::Command(_) => MessageKind::Command,
            Message::ApplyReport(_) => MessageKind::ApplyReport,
            Message::Evaluation(_) => MessageKind::Evaluation,
            Message::Control(_) => MessageKind::Control,
            Message::Description(_) => MessageKind::Description,
            Message::SceneBoxes(_) => MessageKind::SceneBoxes,
            Message::GraspHintRequest(_) => MessageKind::GraspHintRequest,
            Message::GraspPose(_) => MessageKind::GraspPose,
            Message::Error(_) => MessageKind::Error,
        }
    }

    pub fn header(&self) -> &Header {
        match self {
            Message::SpatialTarget(m) => &m.header,
            Message::Observation(m) => &m.header,
            Message::ExecuteRequest(m) => &m.header,
            Message::ExecuteResult(m) => &m.header,
            Message::Heartbeat(m) => &m.header,
            Message::EpisodeSpec(m) => &m.header,
            Message::Command(m) => &m.header,
            Message::ApplyReport(m) => &m.header,
            Message::Evaluation(m) => &m.header,
            Message::Control(m) => &m.header,
            Message::Description(m) => &m.header,
            Message::SceneBoxes(m) => &m.header,
            Message::GraspHintRequest(m) => &m.header,
            Message::GraspPose(m) => &m.header,
            Message::Error(m) => &m.header,
        }
    }

    pub fn header_mut(&mut self) -> &mut Header {
        match self {
            Message::SpatialTarget(m) => &mut m.header,
            Message::Observation(m) => &mut m.header,
            Message::ExecuteRequest(m) => &mut m.header,
            Message::ExecuteResult(m) => &mut m.header,
            Message::Heartbeat(m) => &mut m.header,
            Message::EpisodeSpec(m) => &mut m.header,
            Message::Command(m) => &mut m.header,
            Message::ApplyReport(m) => &mut m.header,
            Message::Evaluation(m) => &mut m.header,
            Message::Control(m) => &mut m.header,
            Message::Description(m) => &mut m.header,
            Message::SceneBoxes(m) => &mut m.header,
            Message::GraspHintRequest(m) => &mut m.header,
            Message::GraspPose(m) => &mut m.header,
            Message::Error(m) => &mut m.header,
        }
    }

    /// Checks the invariants a decoder can verify without knowing the
    /// pipeline: array sizes agree with their dimensions and a target of
    /// kind heatmap or trajectory carries that geometry. Returns what is
    /// inconsistent, naming the field and the values.
    pub fn check_shapes(&self) -> Result<(), String> {
        match self {
            Message::SpatialTarget(t) => check_target_geometry(
                "spatial_target",
                t.kind,
                t.heatmap.as_ref(),
                t.trajectory.as_ref(),
            ),
            Message::Observation(m) => check_observation("observation", &m.observation),
            Message::ExecuteRequest(m) => {
                for (i, t) in m.request.targets.iter().enumerate() {
                    check_target_geometry(
                        &format!("execute_request.targets[{i}]"),
                        t.kind,
                        t.heatmap.as_ref(),
                        t.trajectory.as_ref(),
                    )?;
                }
                if let Some(o) = &m.request.observation {
                    check_observation("execute_request.observation", o)?;
                }
                Ok(())
            }
            Message::Description(m) => match m.kind {
                DescriptionKind::Executor => m.executor_description().map(drop),
                DescriptionKind::World => m.world_description().map(drop),
            },
            Message::ExecuteResult(_)
            | Message::Heartbeat(_)
            | Message::EpisodeSpec(_)
            | Message::Command(_)
            | Message::ApplyReport(_)
            | Message::Evaluation(_)
            | Message::Control(_)
            | Message::SceneBoxes(_)
            | Message::GraspHintRequest(_)
            | Message::GraspPose(_)
            | Message::Error(_) => Ok(()),
        }
    }
}

fn check_observation(what: &str, o: &Observation) -> Result<(), String> {
    let rgb_expected = u64::from(o.rgb.width) * u64::from(o.rgb.height) * 3;
    if o.rgb.data.len() as u64 != rgb_expected {
        return Err(format!(
            "{what}.rgb has {} bytes, expected {}x{}x3 = {rgb_expected}",
            o.rgb.data.len(),
            o.rgb.width,
            o.rgb.height
        ));
    }
    if let Some(d) = &o.depth {
        let expected = u64::from(d.width) * u64::from(d.height);
        if d.data.len() as u64 != expected {
            return Err(format!(
                "{what}.depth has {} values, expected {}x{} = {expected}",
                d.data.len(),
                d.width,
                d.height
            ));
        }
    }
    Ok(())
}

fn check_target_geometry(
    what: &str,
    kind: GeometryKind,
    heatmap: Option<&Heatmap>,
    trajectory: Option<&Vec<[f64; 2]>>,
) -> Result<(), String> {
    if let Some(h) = heatmap {
        let expected = h.height as u128 * h.width as u128;
        if h.data.len() as u128 != expected {
            return Err(format!(
                "{what}.heatmap has {} values, expected {}x{} = {expected}",
                h.data.len(),
                h.height,
                h.width
            ));
        }
    }
    match kind {
        GeometryKind::Heatmap if heatmap.is_none() => {
            Err(format!("{what} is of kind heatmap but carries no heatmap"))
        }
        GeometryKind::Trajectory if trajectory.is_none() => Err(format!(
            "{what} is of kind trajectory but carries no trajectory"
        )),
        _ => Ok(()),
    }
}

macro_rules! impl_from_body {
    ($($body:ty => $variant:ident),* $(,)?) => {
        $(impl From<$body> for Message {
            fn from(m: $body) -> Self {
                Message::$variant(m)
            }
        })*
    };
}

impl_from_body!(
    SpatialTarget => SpatialTarget,
    ObservationMsg => Observation,
    ExecuteRequestMsg => ExecuteRequest,
    ExecuteResult => ExecuteResult,
    Heartbeat => Heartbeat,
    EpisodeSpecMsg => EpisodeSpec,
    CommandMsg => Command,
    ApplyReportMsg => ApplyReport,
    EvaluationMsg => Evaluation,
    ControlMsg => Control,
    DescriptionMsg => Description,
    SceneBoxesMsg => SceneBoxes,
    GraspHintRequest => GraspHintRequest,
    GraspPoseMsg => GraspPose,
    ErrorMsg => Error,
);
