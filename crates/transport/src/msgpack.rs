//! The MessagePack codec used on Zenoh.
//!
//! A message is one msgpack map, the *envelope*:
//! `{"schema": 2, "type": "<kind>", "header": {...}, "body": {...}}`, with
//! string keys (`rmp_serde::to_vec_named`). Bodies written from a wire
//! struct here write absent optionals as nil; bodies that are a
//! `pvla-interface` type as it is (episode specs, commands, reports,
//! evaluations, steps, grasps) follow its serde form, which omits them;
//! and large arrays as msgpack `bin`: RGB bytes as they are, `f32` arrays
//! (depth, heatmaps) as little-endian IEEE-754 bytes (`numpy.frombuffer(b,
//! "<f4")`). The crate README spells out every body. Decoding reads the
//! envelope's `schema` and `type` first, so a newer schema or an unknown type
//! is reported as such rather than as a field error.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::Cursor;

use pvla_interface::{
    ApplyReport, CameraModel, CollisionWorld, Command, DepthImage, EpisodeSpec, Evaluation,
    ExecuteRequest, ExecuteStep, GeometryKind, GraspPose, Heatmap, Observation, RgbImage,
    RobotState, SceneBox, SlotTarget,
};
use serde::de::{self, DeserializeOwned, Deserializer, Visitor};
use serde::{Deserialize, Serialize, Serializer};

use crate::error::TransportError;
use crate::message::{
    ApplyReportMsg, CommandMsg, ControlMsg, DescriptionKind, DescriptionMsg, EpisodeSpecMsg,
    ErrorKind, ErrorMsg, EvaluationMsg, ExecuteRequestMsg, ExecuteResult, GraspHintRequest,
    GraspPoseMsg, Header, Heartbeat, Message, MessageKind, ObservationMsg, SCHEMA_VERSION,
    SceneBoxesMsg, SpatialTarget,
};

const FORMAT: &str = "msgpack";

/// Encodes `message` as a msgpack envelope.
pub fn encode(message: &Message) -> Result<Vec<u8>, TransportError> {
    let header = WireHeader::from(message.header());
    let kind = message.kind();
    let result = match message {
        Message::SpatialTarget(m) => envelope(kind, header, WireSpatialTarget::from(m)),
        Message::Observation(m) => envelope(kind, header, WireObservation::from(&m.observation)),
        Message::ExecuteRequest(m) => envelope(kind, header, WireExecuteRequest::from(&m.request)),
        Message::ExecuteResult(m) => envelope(kind, header, &m.step),
        Message::Heartbeat(m) => envelope(
            kind,
            header,
            WireHeartbeat {
                node: Cow::Borrowed(&m.node),
                sequence: m.sequence,
            },
        ),
        Message::EpisodeSpec(m) => envelope(kind, header, &m.episode),
        Message::Command(m) => envelope(kind, header, &m.command),
        Message::ApplyReport(m) => envelope(kind, header, &m.report),
        Message::Evaluation(m) => envelope(kind, header, &m.evaluation),
        Message::Control(m) => envelope(
            kind,
            header,
            WireControl {
                protocol: m.protocol,
            },
        ),
        Message::Description(m) => envelope(
            kind,
            header,
            WireDescription {
                protocol: m.protocol,
                kind: Cow::Borrowed(m.kind.as_str()),
                json: Cow::Borrowed(&m.json),
            },
        ),
        Message::SceneBoxes(m) => envelope(
            kind,
            header,
            WireSceneBoxes {
                boxes: Cow::Borrowed(&m.boxes),
            },
        ),
        Message::GraspHintRequest(m) => envelope(kind, header, WireGraspHint { pick: m.pick }),
        Message::GraspPose(m) => envelope(kind, header, &m.grasp),
        Message::Error(m) => envelope(
            kind,
            header,
            WireError {
                kind: Cow::Borrowed(m.kind.as_str()),
                message: Cow::Borrowed(&m.message),
            },
        ),
    };
    result.map_err(|e| TransportError::Encode {
        format: FORMAT,
        message: kind.as_str(),
        reason: e.to_string(),
    })
}

fn envelope<B: Serialize>(
    kind: MessageKind,
    header: WireHeader<'_>,
    body: B,
) -> Result<Vec<u8>, rmp_serde::encode::Error> {
    rmp_serde::to_vec_named(&EnvelopeOut {
        schema: SCHEMA_VERSION,
        kind: kind.as_str(),
        header,
        body,
    })
}

/// Decodes a msgpack envelope. Never panics: bytes that are not a complete,
/// well-formed envelope of a known type and version give an error.
pub fn decode(bytes: &[u8]) -> Result<Message, TransportError> {
    let head: EnvelopeHead = from_bytes(bytes, "envelope")?;
    if head.schema != SCHEMA_VERSION {
        return Err(TransportError::UnsupportedVersion {
            format: FORMAT,
            found: head.schema,
            supported: SCHEMA_VERSION,
        });
    }
    let kind =
        MessageKind::from_wire(&head.kind).ok_or_else(|| TransportError::UnknownMessageType {
            format: FORMAT,
            found: head.kind.clone(),
            known: MessageKind::known(),
        })?;
    let what = kind.as_str();
    let message = match kind {
        MessageKind::SpatialTarget => {
            let e: EnvelopeIn<WireSpatialTarget> = from_bytes(bytes, what)?;
            Message::SpatialTarget(e.body.into_message(e.header.into()))
        }
        MessageKind::Observation => {
            let e: EnvelopeIn<WireObservation> = from_bytes(bytes, what)?;
            Message::Observation(ObservationMsg {
                header: e.header.into(),
                observation: e.body.into(),
            })
        }
        MessageKind::ExecuteRequest => {
            let e: EnvelopeIn<WireExecuteRequest> = from_bytes(bytes, what)?;
            Message::ExecuteRequest(ExecuteRequestMsg {
                header: e.header.into(),
                request: e.body.into(),
            })
        }
        MessageKind::ExecuteResult => {
            let e: EnvelopeIn<ExecuteStep> = from_bytes(bytes, what)?;
            Message::ExecuteResult(ExecuteResult {
                header: e.header.into(),
                step: e.body,
            })
        }
        MessageKind::EpisodeSpec => {
            let e: EnvelopeIn<EpisodeSpec> = from_bytes(bytes, what)?;
            Message::EpisodeSpec(EpisodeSpecMsg {
                header: e.header.into(),
                episode: e.body,
            })
        }
        MessageKind::Command => {
            let e: EnvelopeIn<Command> = from_bytes(bytes, what)?;
            Message::Command(CommandMsg {
                header: e.header.into(),
                command: e.body,
            })
        }
        MessageKind::ApplyReport => {
            let e: EnvelopeIn<ApplyReport> = from_bytes(bytes, what)?;
            Message::ApplyReport(ApplyReportMsg {
                header: e.header.into(),
                report: e.body,
            })
        }
        MessageKind::Evaluation => {
            let e: EnvelopeIn<Evaluation> = from_bytes(bytes, what)?;
            Message::Evaluation(EvaluationMsg {
                header: e.header.into(),
                evaluation: e.body,
            })
        }
        MessageKind::Control => {
            let e: EnvelopeIn<WireControl> = from_bytes(bytes, what)?;
            Message::Control(ControlMsg {
                header: e.header.into(),
                protocol: e.body.protocol,
            })
        }
        MessageKind::Description => {
            let e: EnvelopeIn<WireDescription> = from_bytes(bytes, what)?;
            let kind = DescriptionKind::from_wire(&e.body.kind).ok_or_else(|| {
                TransportError::decode(
                    FORMAT,
                    format!(
                        "description kind `{}` is neither executor nor world",
                        e.body.kind
                    ),
                )
            })?;
            Message::Description(DescriptionMsg {
                header: e.header.into(),
                protocol: e.body.protocol,
                kind,
                json: e.body.json.into_owned(),
            })
        }
        MessageKind::SceneBoxes => {
            let e: EnvelopeIn<WireSceneBoxes> = from_bytes(bytes, what)?;
            Message::SceneBoxes(SceneBoxesMsg {
                header: e.header.into(),
                boxes: e.body.boxes.into_owned(),
            })
        }
        MessageKind::GraspHintRequest => {
            let e: EnvelopeIn<WireGraspHint> = from_bytes(bytes, what)?;
            Message::GraspHintRequest(GraspHintRequest {
                header: e.header.into(),
                pick: e.body.pick,
            })
        }
        MessageKind::GraspPose => {
            let e: EnvelopeIn<GraspPose> = from_bytes(bytes, what)?;
            Message::GraspPose(GraspPoseMsg {
                header: e.header.into(),
                grasp: e.body,
            })
        }
        MessageKind::Error => {
            let e: EnvelopeIn<WireError> = from_bytes(bytes, what)?;
            let kind = ErrorKind::from_wire(&e.body.kind).ok_or_else(|| {
                TransportError::decode(
                    FORMAT,
                    format!(
                        "error kind `{}` is none of invalid_request, invalid_config, internal, not_offered",
                        e.body.kind
                    ),
                )
            })?;
            Message::Error(ErrorMsg {
                header: e.header.into(),
                kind,
                message: e.body.message.into_owned(),
            })
        }
        MessageKind::Heartbeat => {
            let e: EnvelopeIn<WireHeartbeat> = from_bytes(bytes, what)?;
            Message::Heartbeat(Heartbeat {
                header: e.header.into(),
                node: e.body.node.into_owned(),
                sequence: e.body.sequence,
            })
        }
    };
    message
        .check_shapes()
        .map_err(|reason| TransportError::decode(FORMAT, reason))?;
    Ok(message)
}

/// Deserializes all of `bytes` as `T`; trailing bytes are an error too.
fn from_bytes<T: DeserializeOwned>(bytes: &[u8], what: &str) -> Result<T, TransportError> {
    let mut de = rmp_serde::Deserializer::new(Cursor::new(bytes));
    let value = T::deserialize(&mut de)
        .map_err(|e| TransportError::decode(FORMAT, format!("malformed {what}: {e}")))?;
    let used = de.position();
    if used != bytes.len() as u64 {
        return Err(TransportError::decode(
            FORMAT,
            format!(
                "{} trailing bytes after the {what} envelope of {used} bytes",
                bytes.len() as u64 - used
            ),
        ));
    }
    Ok(value)
}

#[derive(Serialize)]
struct EnvelopeOut<'a, B> {
    schema: u32,
    #[serde(rename = "type")]
    kind: &'a str,
    header: WireHeader<'a>,
    body: B,
}

/// The first decoding pass: only what decides how to read the rest.
#[derive(Deserialize)]
struct EnvelopeHead {
    schema: u32,
    #[serde(rename = "type")]
    kind: String,
}

#[derive(Deserialize)]
struct EnvelopeIn<B> {
    #[serde(rename = "schema")]
    _schema: u32,
    #[serde(rename = "type")]
    _kind: String,
    header: WireHeader<'static>,
    body: B,
}

#[derive(Serialize, Deserialize)]
struct WireHeader<'a> {
    stamp_ns: i64,
    frame_id: Cow<'a, str>,
    correlation_id: u64,
}

impl<'a> From<&'a Header> for WireHeader<'a> {
    fn from(h: &'a Header) -> Self {
        WireHeader {
            stamp_ns: h.stamp_ns,
            frame_id: Cow::Borrowed(&h.frame_id),
            correlation_id: h.correlation_id,
        }
    }
}

impl From<WireHeader<'_>> for Header {
    fn from(h: WireHeader<'_>) -> Self {
        Header {
            stamp_ns: h.stamp_ns,
            frame_id: h.frame_id.into_owned(),
            correlation_id: h.correlation_id,
        }
    }
}

/// Raw bytes, written as msgpack `bin`.
struct Bin<'a>(Cow<'a, [u8]>);

impl Serialize for Bin<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(&self.0)
    }
}

impl<'de, 'a> Deserialize<'de> for Bin<'a> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_bytes(BinVisitor).map(|v| Bin(Cow::Owned(v)))
    }
}

struct BinVisitor;

impl Visitor<'_> for BinVisitor {
    type Value = Vec<u8>;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("msgpack bin")
    }

    fn visit_bytes<E: de::Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
        Ok(v.to_vec())
    }

    fn visit_byte_buf<E: de::Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
        Ok(v)
    }
}

/// `f32` values, written as msgpack `bin` of little-endian IEEE-754 floats.
struct F32Bin<'a>(Cow<'a, [f32]>);

impl Serialize for F32Bin<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut bytes = Vec::with_capacity(self.0.len() * 4);
        for v in self.0.iter() {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        s.serialize_bytes(&bytes)
    }
}

impl<'de, 'a> Deserialize<'de> for F32Bin<'a> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_bytes(F32BinVisitor)
            .map(|v| F32Bin(Cow::Owned(v)))
    }
}

struct F32BinVisitor;

impl Visitor<'_> for F32BinVisitor {
    type Value = Vec<f32>;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("msgpack bin of little-endian f32 values")
    }

    fn visit_bytes<E: de::Error>(self, v: &[u8]) -> Result<Vec<f32>, E> {
        if !v.len().is_multiple_of(4) {
            return Err(E::custom(format!(
                "f32 bin of {} bytes is not a multiple of 4",
                v.len()
            )));
        }
        Ok(v.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
}

#[derive(Serialize, Deserialize)]
struct WireHeatmap<'a> {
    height: usize,
    width: usize,
    data: F32Bin<'a>,
}

impl<'a> From<&'a Heatmap> for WireHeatmap<'a> {
    fn from(h: &'a Heatmap) -> Self {
        WireHeatmap {
            height: h.height,
            width: h.width,
            data: F32Bin(Cow::Borrowed(&h.data)),
        }
    }
}

impl From<WireHeatmap<'_>> for Heatmap {
    fn from(h: WireHeatmap<'_>) -> Self {
        Heatmap {
            height: h.height,
            width: h.width,
            data: h.data.0.into_owned(),
        }
    }
}

#[derive(Serialize, Deserialize)]
struct WireSpatialTarget<'a> {
    slot: Cow<'a, str>,
    head: Cow<'a, str>,
    kind: GeometryKind,
    image_point: [f64; 2],
    heatmap: Option<WireHeatmap<'a>>,
    trajectory: Option<Cow<'a, [[f64; 2]]>>,
    robot_position: Option<[f64; 3]>,
}

impl<'a> From<&'a SpatialTarget> for WireSpatialTarget<'a> {
    fn from(t: &'a SpatialTarget) -> Self {
        WireSpatialTarget {
            slot: Cow::Borrowed(&t.slot),
            head: Cow::Borrowed(&t.head),
            kind: t.kind,
            image_point: t.image_point,
            heatmap: t.heatmap.as_ref().map(WireHeatmap::from),
            trajectory: t.trajectory.as_deref().map(Cow::Borrowed),
            robot_position: t.robot_position,
        }
    }
}

impl WireSpatialTarget<'_> {
    fn into_message(self, header: Header) -> SpatialTarget {
        SpatialTarget {
            header,
            slot: self.slot.into_owned(),
            head: self.head.into_owned(),
            kind: self.kind,
            image_point: self.image_point,
            heatmap: self.heatmap.map(Heatmap::from),
            trajectory: self.trajectory.map(Cow::into_owned),
            robot_position: self.robot_position,
        }
    }
}

#[derive(Serialize, Deserialize)]
struct WireRgb<'a> {
    width: u32,
    height: u32,
    data: Bin<'a>,
}

#[derive(Serialize, Deserialize)]
struct WireDepth<'a> {
    width: u32,
    height: u32,
    data: F32Bin<'a>,
}

#[derive(Serialize, Deserialize)]
struct WireObservation<'a> {
    rgb: WireRgb<'a>,
    depth: Option<WireDepth<'a>>,
    camera: Cow<'a, CameraModel>,
    robot: Cow<'a, RobotState>,
    instruction: Cow<'a, str>,
    fields: Cow<'a, BTreeMap<String, String>>,
}

impl<'a> From<&'a Observation> for WireObservation<'a> {
    fn from(o: &'a Observation) -> Self {
        WireObservation {
            rgb: WireRgb {
                width: o.rgb.width,
                height: o.rgb.height,
                data: Bin(Cow::Borrowed(&o.rgb.data)),
            },
            depth: o.depth.as_ref().map(|d| WireDepth {
                width: d.width,
                height: d.height,
                data: F32Bin(Cow::Borrowed(&d.data)),
            }),
            camera: Cow::Borrowed(&o.camera),
            robot: Cow::Borrowed(&o.robot),
            instruction: Cow::Borrowed(&o.instruction),
            fields: Cow::Borrowed(&o.fields),
        }
    }
}

impl From<WireObservation<'_>> for Observation {
    fn from(o: WireObservation<'_>) -> Self {
        Observation {
            rgb: RgbImage {
                width: o.rgb.width,
                height: o.rgb.height,
                data: o.rgb.data.0.into_owned(),
            },
            depth: o.depth.map(|d| DepthImage {
                width: d.width,
                height: d.height,
                data: d.data.0.into_owned(),
            }),
            camera: o.camera.into_owned(),
            robot: o.robot.into_owned(),
            instruction: o.instruction.into_owned(),
            fields: o.fields.into_owned(),
        }
    }
}

#[derive(Serialize, Deserialize)]
struct WireSlotTarget<'a> {
    slot: Cow<'a, str>,
    head: Cow<'a, str>,
    kind: GeometryKind,
    position: [f64; 3],
    orientation_xyzw: Option<[f64; 4]>,
    image_point: [f64; 2],
    heatmap: Option<WireHeatmap<'a>>,
    trajectory: Option<Cow<'a, [[f64; 2]]>>,
    grasp: Option<Cow<'a, GraspPose>>,
}

#[derive(Serialize, Deserialize)]
struct WireExecuteRequest<'a> {
    step: u32,
    targets: Vec<WireSlotTarget<'a>>,
    robot: Cow<'a, RobotState>,
    observation: Option<WireObservation<'a>>,
    collision: Cow<'a, CollisionWorld>,
}

impl<'a> From<&'a ExecuteRequest> for WireExecuteRequest<'a> {
    fn from(r: &'a ExecuteRequest) -> Self {
        WireExecuteRequest {
            targets: r
                .targets
                .iter()
                .map(|t| WireSlotTarget {
                    slot: Cow::Borrowed(&t.slot),
                    head: Cow::Borrowed(&t.head),
                    kind: t.kind,
                    position: t.position,
                    orientation_xyzw: t.orientation_xyzw,
                    image_point: t.image_point,
                    heatmap: t.heatmap.as_ref().map(WireHeatmap::from),
                    trajectory: t.trajectory.as_deref().map(Cow::Borrowed),
                    grasp: t.grasp.as_ref().map(Cow::Borrowed),
                })
                .collect(),
            step: r.step,
            robot: Cow::Borrowed(&r.robot),
            observation: r.observation.as_ref().map(WireObservation::from),
            collision: Cow::Borrowed(&r.collision),
        }
    }
}

impl From<WireExecuteRequest<'_>> for ExecuteRequest {
    fn from(r: WireExecuteRequest<'_>) -> Self {
        ExecuteRequest {
            targets: r
                .targets
                .into_iter()
                .map(|t| SlotTarget {
                    slot: t.slot.into_owned(),
                    head: t.head.into_owned(),
                    kind: t.kind,
                    position: t.position,
                    orientation_xyzw: t.orientation_xyzw,
                    image_point: t.image_point,
                    heatmap: t.heatmap.map(Heatmap::from),
                    trajectory: t.trajectory.map(Cow::into_owned),
                    grasp: t.grasp.map(Cow::into_owned),
                })
                .collect(),
            step: r.step,
            robot: r.robot.into_owned(),
            observation: r.observation.map(Observation::from),
            collision: r.collision.into_owned(),
        }
    }
}

#[derive(Serialize, Deserialize)]
struct WireControl {
    protocol: u32,
}

#[derive(Serialize, Deserialize)]
struct WireDescription<'a> {
    protocol: u32,
    kind: Cow<'a, str>,
    json: Cow<'a, str>,
}

#[derive(Serialize, Deserialize)]
struct WireSceneBoxes<'a> {
    boxes: Cow<'a, [SceneBox]>,
}

#[derive(Serialize, Deserialize)]
struct WireGraspHint {
    pick: [f64; 3],
}

#[derive(Serialize, Deserialize)]
struct WireError<'a> {
    kind: Cow<'a, str>,
    message: Cow<'a, str>,
}

#[derive(Serialize, Deserialize)]
struct WireHeartbeat<'a> {
    node: Cow<'a, str>,
    sequence: u64,
}
