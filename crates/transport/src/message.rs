//! The messages that travel between Pointing-VLA processes.
//!
//! Each message is a [`Header`] (time of validity, frame, correlation id) plus
//! a body. Bodies reuse the plain boundary data of
//! [`pvla_contracts::execution`] wherever it fits, so an executor behind a
//! transport receives exactly the [`ExecuteRequest`] an in-process executor
//! does; only what the wire needs (header, schema version, message type) is
//! added here. Both codecs ([`crate::msgpack`] and, with feature `lcm`,
//! `crate::lcm`) encode exactly these values.

use std::time::{SystemTime, UNIX_EPOCH};

use pvla_contracts::{
    ExecuteOutcome, ExecuteRequest, GeometryKind, Heatmap, Observation, SlotTarget,
};

/// Version of the wire schema of these messages, carried by every encoded
/// message. Bumped on any change an older reader could misread.
pub const SCHEMA_VERSION: u32 = 1;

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

/// A remote executor's answer to an [`ExecuteRequestMsg`].
#[derive(Debug, Clone, PartialEq)]
pub struct ExecuteResult {
    pub header: Header,
    pub outcome: ExecuteOutcome,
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
}

/// The type tag of a [`Message`], as written on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageKind {
    SpatialTarget,
    Observation,
    ExecuteRequest,
    ExecuteResult,
    Heartbeat,
}

impl MessageKind {
    pub const ALL: [MessageKind; 5] = [
        MessageKind::SpatialTarget,
        MessageKind::Observation,
        MessageKind::ExecuteRequest,
        MessageKind::ExecuteResult,
        MessageKind::Heartbeat,
    ];

    /// The wire name (`type` field of the msgpack envelope).
    pub fn as_str(self) -> &'static str {
        match self {
            MessageKind::SpatialTarget => "spatial_target",
            MessageKind::Observation => "observation",
            MessageKind::ExecuteRequest => "execute_request",
            MessageKind::ExecuteResult => "execute_result",
            MessageKind::Heartbeat => "heartbeat",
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
        }
    }

    pub fn header(&self) -> &Header {
        match self {
            Message::SpatialTarget(m) => &m.header,
            Message::Observation(m) => &m.header,
            Message::ExecuteRequest(m) => &m.header,
            Message::ExecuteResult(m) => &m.header,
            Message::Heartbeat(m) => &m.header,
        }
    }

    pub fn header_mut(&mut self) -> &mut Header {
        match self {
            Message::SpatialTarget(m) => &mut m.header,
            Message::Observation(m) => &mut m.header,
            Message::ExecuteRequest(m) => &mut m.header,
            Message::ExecuteResult(m) => &mut m.header,
            Message::Heartbeat(m) => &mut m.header,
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
            Message::Observation(m) => {
                let o = &m.observation;
                let rgb_expected = u64::from(o.rgb.width) * u64::from(o.rgb.height) * 3;
                if o.rgb.data.len() as u64 != rgb_expected {
                    return Err(format!(
                        "observation.rgb has {} bytes, expected {}x{}x3 = {rgb_expected}",
                        o.rgb.data.len(),
                        o.rgb.width,
                        o.rgb.height
                    ));
                }
                if let Some(d) = &o.depth {
                    let expected = u64::from(d.width) * u64::from(d.height);
                    if d.data.len() as u64 != expected {
                        return Err(format!(
                            "observation.depth has {} values, expected {}x{} = {expected}",
                            d.data.len(),
                            d.width,
                            d.height
                        ));
                    }
                }
                Ok(())
            }
            Message::ExecuteRequest(m) => {
                for (i, t) in m.request.targets.iter().enumerate() {
                    check_target_geometry(
                        &format!("execute_request.targets[{i}]"),
                        t.kind,
                        t.heatmap.as_ref(),
                        t.trajectory.as_ref(),
                    )?;
                }
                Ok(())
            }
            Message::ExecuteResult(_) | Message::Heartbeat(_) => Ok(()),
        }
    }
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
);
