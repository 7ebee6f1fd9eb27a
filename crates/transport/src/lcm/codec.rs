//! LCM encoding of the messages, byte for byte what `lcm-gen` code writes
//! for the types in `lcmtypes/`.
//!
//! A message is its type's 8-byte big-endian fingerprint, then its members in
//! declaration order: big-endian integers and IEEE floats, booleans as one
//! byte, strings as an int32 length (counting the NUL), the bytes and a NUL,
//! arrays flattened row-major, nested structs inline (without fingerprint).
//! An optional value is a `has_*` boolean plus the value (zeroed when
//! absent), or, for a large nested struct, an array of 0 or 1 elements.
//! Enums are `int8_t` codes (documented in the `.lcm` files), except the
//! geometry kind, a string; a command is a tagged union (a kind code and
//! one 0/1-element array per kind).

use std::collections::BTreeMap;
use std::sync::OnceLock;

use pvla_interface::{
    ApplyReport, CameraModel, CollisionSource, CollisionWorld, Command, CommandKind, DepthImage,
    EndEffectorDeltas, EpisodeSpec, Evaluation, ExecuteRequest, ExecuteStep, ExecutionTimings,
    Failure, FailureStage, GeometryKind, GraspPose, GraspSource, GripperAction, GripperCommand,
    Heatmap, JointTrajectory, JointVelocities, Observation, Pose, RgbImage, RobotState, SceneBox,
    SlotTarget,
};

use super::schema::{definitions, fingerprint};
use crate::error::TransportError;
use crate::message::{
    ApplyReportMsg, CommandMsg, ControlMsg, DescriptionKind, DescriptionMsg, EpisodeSpecMsg,
    ErrorKind, ErrorMsg, EvaluationMsg, ExecuteRequestMsg, ExecuteResult, GraspHintRequest,
    GraspPoseMsg, Header, Heartbeat, Message, MessageKind, ObservationMsg, SCHEMA_VERSION,
    SceneBoxesMsg, SpatialTarget,
};

const FORMAT: &str = "lcm";

/// The LCM type of the backend's own error reply ([`Payload::Error`]).
pub const TRANSPORT_ERROR_TYPE: &str = "pvla.transport_error_t";

/// The LCM type of each message kind: `pvla.<kind>_t`.
pub fn lcm_type(kind: MessageKind) -> &'static str {
    match kind {
        MessageKind::SpatialTarget => "pvla.spatial_target_t",
        MessageKind::Observation => "pvla.observation_t",
        MessageKind::ExecuteRequest => "pvla.execute_request_t",
        MessageKind::ExecuteResult => "pvla.execute_result_t",
        MessageKind::Heartbeat => "pvla.heartbeat_t",
        MessageKind::EpisodeSpec => "pvla.episode_spec_t",
        MessageKind::Command => "pvla.command_t",
        MessageKind::ApplyReport => "pvla.apply_report_t",
        MessageKind::Evaluation => "pvla.evaluation_t",
        MessageKind::Control => "pvla.control_t",
        MessageKind::Description => "pvla.description_t",
        MessageKind::SceneBoxes => "pvla.scene_boxes_t",
        MessageKind::GraspHintRequest => "pvla.grasp_hint_request_t",
        MessageKind::GraspPose => "pvla.grasp_pose_t",
        MessageKind::Error => "pvla.error_t",
    }
}

/// What arrives on an LCM reply channel: a message (an [`ErrorMsg`] among
/// them), or the backend's own error reply (`pvla.transport_error_t`).
#[derive(Debug, Clone, PartialEq)]
// Moved once per received message; boxing would only add an allocation.
#[allow(clippy::large_enum_variant)]
pub enum Payload {
    Message(Message),
    Error { header: Header, message: String },
}

fn type_fingerprint(name: &str) -> u64 {
    static FINGERPRINTS: OnceLock<BTreeMap<String, u64>> = OnceLock::new();
    let all = FINGERPRINTS.get_or_init(|| {
        definitions()
            .keys()
            .map(|n| {
                // The bundled types are parsed and hashed by a test; a
                // failure here is a build defect, not bad input.
                let f = fingerprint(n).unwrap_or_else(|e| panic!("bundled lcm type: {e}"));
                (n.clone(), f)
            })
            .collect()
    });
    // Every name passed here is one of the bundled types.
    all[name]
}

/// Encodes `message` as its LCM type.
pub fn encode(message: &Message) -> Result<Vec<u8>, TransportError> {
    let kind = message.kind();
    let mut w = Writer::new(kind.as_str(), type_fingerprint(lcm_type(kind)));
    header(&mut w, message.header())?;
    match message {
        Message::SpatialTarget(m) => spatial_target(&mut w, m)?,
        Message::Observation(m) => observation(&mut w, &m.observation)?,
        Message::ExecuteRequest(m) => execute_request(&mut w, &m.request)?,
        Message::ExecuteResult(m) => execute_step(&mut w, &m.step)?,
        Message::Heartbeat(m) => {
            w.string("node", &m.node)?;
            w.i64(w.int64("sequence", m.sequence)?);
        }
        Message::EpisodeSpec(m) => {
            let e = &m.episode;
            w.string("task", &e.task)?;
            w.i32(w.int32("episode", e.episode)?);
            w.bool(e.seed.is_some());
            // The seed's bits: a full u64 travels as LCM's int64.
            w.i64(e.seed.unwrap_or(0) as i64);
        }
        Message::Command(m) => command(&mut w, "command", &m.command)?,
        Message::ApplyReport(m) => {
            robot_state(&mut w, "robot", &m.report.robot)?;
            w.f64(m.report.time_s);
            w.bool(m.report.episode_over);
        }
        Message::Evaluation(m) => {
            let e = &m.evaluation;
            w.bool(e.success);
            failure(&mut w, e.failure.as_ref())?;
            w.i32(w.count("facts", e.facts.len())?);
            for k in e.facts.keys() {
                w.string("facts key", k)?;
            }
            for v in e.facts.values() {
                w.bool(*v);
            }
            w.f64(e.time_s);
        }
        Message::Control(m) => w.i32(w.int32("protocol", m.protocol)?),
        Message::Description(m) => {
            w.i32(w.int32("protocol", m.protocol)?);
            w.code("kind", &DESCRIPTION_KINDS, m.kind)?;
            w.string("json", &m.json)?;
        }
        Message::SceneBoxes(m) => {
            w.i32(w.count("boxes", m.boxes.len())?);
            for (i, b) in m.boxes.iter().enumerate() {
                scene_box(&mut w, &format!("boxes[{i}]"), b)?;
            }
        }
        Message::GraspHintRequest(m) => w.f64s(&m.pick),
        Message::GraspPose(m) => grasp(&mut w, "grasp", &m.grasp)?,
        Message::Error(m) => {
            w.code("kind", &ErrorKind::ALL, m.kind)?;
            w.string("message", &m.message)?;
        }
    }
    Ok(w.buf)
}

/// Encodes the backend's own error reply (`pvla.transport_error_t`).
pub fn encode_error(head: &Header, message: &str) -> Result<Vec<u8>, TransportError> {
    let mut w = Writer::new("transport_error", type_fingerprint(TRANSPORT_ERROR_TYPE));
    header(&mut w, head)?;
    w.string("message", message)?;
    Ok(w.buf)
}

/// Decodes any message (or transport error reply) of the bundled types,
/// chosen by the fingerprint. Never panics on bad input.
pub fn decode(bytes: &[u8]) -> Result<Payload, TransportError> {
    if bytes.len() < 8 {
        return Err(TransportError::decode(
            FORMAT,
            format!(
                "{} bytes is shorter than the 8-byte fingerprint",
                bytes.len()
            ),
        ));
    }
    let found = u64::from_be_bytes(bytes[..8].try_into().expect("8 bytes"));
    let kind = MessageKind::ALL
        .into_iter()
        .find(|k| type_fingerprint(lcm_type(*k)) == found);
    if kind.is_none() && found != type_fingerprint(TRANSPORT_ERROR_TYPE) {
        return Err(TransportError::UnknownMessageType {
            format: FORMAT,
            found: format!("fingerprint {found:#018x}"),
            known: MessageKind::ALL
                .map(lcm_type)
                .into_iter()
                .chain([TRANSPORT_ERROR_TYPE])
                .map(|t| format!("{t} ({:#018x})", type_fingerprint(t)))
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    let mut r = Reader {
        buf: bytes,
        pos: 8,
        what: kind.map_or("transport_error", MessageKind::as_str),
    };
    let header = read_header(&mut r)?;
    let payload = match kind {
        None => Payload::Error {
            header,
            message: r.string("message")?,
        },
        Some(kind) => Payload::Message(read_body(&mut r, kind, header)?),
    };
    if r.pos != bytes.len() {
        return Err(TransportError::decode(
            FORMAT,
            format!(
                "{} trailing bytes after a {} of {} bytes",
                bytes.len() - r.pos,
                r.what,
                r.pos
            ),
        ));
    }
    if let Payload::Message(m) = &payload {
        m.check_shapes()
            .map_err(|reason| TransportError::decode(FORMAT, reason))?;
    }
    Ok(payload)
}

fn read_body(r: &mut Reader, kind: MessageKind, header: Header) -> Result<Message, TransportError> {
    Ok(match kind {
        MessageKind::SpatialTarget => read_spatial_target(r, header)?.into(),
        MessageKind::Observation => ObservationMsg {
            header,
            observation: read_observation(r)?,
        }
        .into(),
        MessageKind::ExecuteRequest => ExecuteRequestMsg {
            header,
            request: read_execute_request(r)?,
        }
        .into(),
        MessageKind::ExecuteResult => ExecuteResult {
            header,
            step: read_execute_step(r)?,
        }
        .into(),
        MessageKind::Heartbeat => {
            let node = r.string("node")?;
            let sequence = r.i64()?;
            Heartbeat {
                header,
                node,
                sequence: r.non_negative("sequence", sequence)?,
            }
            .into()
        }
        MessageKind::EpisodeSpec => {
            let task = r.string("task")?;
            let episode = r.i32()?;
            let episode = r.dimension("episode", episode)?;
            let has_seed = r.bool("has_seed")?;
            let seed = r.i64()? as u64;
            EpisodeSpecMsg {
                header,
                episode: EpisodeSpec {
                    task,
                    episode,
                    seed: has_seed.then_some(seed),
                },
            }
            .into()
        }
        MessageKind::Command => CommandMsg {
            header,
            command: read_command(r, "command")?,
        }
        .into(),
        MessageKind::ApplyReport => {
            let robot = read_robot_state(r, "robot")?;
            let time_s = r.f64()?;
            let episode_over = r.bool("episode_over")?;
            ApplyReportMsg {
                header,
                report: ApplyReport {
                    robot,
                    time_s,
                    episode_over,
                },
            }
            .into()
        }
        MessageKind::Evaluation => {
            let success = r.bool("success")?;
            let failure = read_failure(r)?;
            let n = r.count("num_facts", 6)?;
            let names = read_strings(r, "fact_names", n)?;
            let mut facts = BTreeMap::new();
            for (i, name) in names.into_iter().enumerate() {
                let value = r.bool(&format!("fact_values[{i}]"))?;
                if facts.insert(name.clone(), value).is_some() {
                    return Err(r.error(format!("fact `{name}` appears twice")));
                }
            }
            let time_s = r.f64()?;
            EvaluationMsg {
                header,
                evaluation: Evaluation {
                    success,
                    failure,
                    facts,
                    time_s,
                },
            }
            .into()
        }
        MessageKind::Control => {
            let protocol = r.i32()?;
            ControlMsg {
                header,
                protocol: r.dimension("protocol", protocol)?,
            }
            .into()
        }
        MessageKind::Description => {
            let protocol = r.i32()?;
            let protocol = r.dimension("protocol", protocol)?;
            let kind = r.code("kind", &DESCRIPTION_KINDS, DescriptionKind::as_str)?;
            let json = r.string("json")?;
            DescriptionMsg {
                header,
                protocol,
                kind,
                json,
            }
            .into()
        }
        MessageKind::SceneBoxes => {
            let n = r.count("num_boxes", SCENE_BOX_MIN)?;
            let boxes = (0..n)
                .map(|i| read_scene_box(r, &format!("boxes[{i}]")))
                .collect::<Result<_, _>>()?;
            SceneBoxesMsg { header, boxes }.into()
        }
        MessageKind::GraspHintRequest => GraspHintRequest {
            header,
            pick: r.f64_array::<3>()?,
        }
        .into(),
        MessageKind::GraspPose => GraspPoseMsg {
            header,
            grasp: read_grasp(r, "grasp")?,
        }
        .into(),
        MessageKind::Error => {
            let kind = r.code("kind", &ErrorKind::ALL, ErrorKind::as_str)?;
            let message = r.string("message")?;
            ErrorMsg {
                header,
                kind,
                message,
            }
            .into()
        }
    })
}

// The int8_t codes of the enums: an enum's code is its index here (the
// `.lcm` files document the same values).
const DESCRIPTION_KINDS: [DescriptionKind; 2] = [DescriptionKind::Executor, DescriptionKind::World];
const GRASP_SOURCES: [GraspSource; 2] = [GraspSource::Perception, GraspSource::Simulator];
const COLLISION_SOURCES: [CollisionSource; 3] = [
    CollisionSource::Simulator,
    CollisionSource::Depth,
    CollisionSource::None,
];
const GRIPPER_ACTIONS: [GripperAction; 2] = [GripperAction::Open, GripperAction::Close];

// The fewest bytes an element of these types takes, so that a corrupt count
// is refused before anything is allocated for it.
const STRING_MIN: usize = 5;
const SCENE_BOX_MIN: usize = STRING_MIN + 10 * 8;
const GRASP_SIZE: usize = 11 * 8 + 1;
const SLOT_TARGET_MIN: usize =
    3 * STRING_MIN + 3 * 8 + 1 + 4 * 8 + 2 * 8 + (1 + 12) + (1 + 4) + (1 + GRASP_SIZE);
const COMMAND_MIN: usize = 5;

struct Writer {
    buf: Vec<u8>,
    what: &'static str,
}

impl Writer {
    fn new(what: &'static str, fingerprint: u64) -> Self {
        let mut buf = Vec::with_capacity(256);
        buf.extend_from_slice(&fingerprint.to_be_bytes());
        Writer { buf, what }
    }

    fn error(&self, reason: String) -> TransportError {
        TransportError::Encode {
            format: FORMAT,
            message: self.what,
            reason,
        }
    }

    fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    fn i8(&mut self, v: i8) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }

    /// An enum as its int8_t code: its index in `all`.
    fn code<T: PartialEq + std::fmt::Debug>(
        &mut self,
        field: &str,
        all: &[T],
        v: T,
    ) -> Result<(), TransportError> {
        let i = all
            .iter()
            .position(|k| *k == v)
            .and_then(|i| i8::try_from(i).ok())
            .ok_or_else(|| self.error(format!("{field} {v:?} has no LCM code")))?;
        self.i8(i);
        Ok(())
    }

    fn i64(&mut self, v: i64) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }

    fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }

    fn f64s(&mut self, vs: &[f64]) {
        self.buf.reserve(vs.len() * 8);
        for v in vs {
            self.f64(*v);
        }
    }

    fn f32s(&mut self, vs: &[f32]) {
        self.buf.reserve(vs.len() * 4);
        for v in vs {
            self.buf.extend_from_slice(&v.to_be_bytes());
        }
    }

    /// An array length or other count as LCM's int32.
    fn count(&self, field: &str, n: usize) -> Result<i32, TransportError> {
        i32::try_from(n)
            .map_err(|_| self.error(format!("{field} has {n} entries, more than int32 holds")))
    }

    /// An unsigned 32-bit value as LCM's int32.
    fn int32(&self, field: &str, v: u32) -> Result<i32, TransportError> {
        i32::try_from(v).map_err(|_| self.error(format!("{field} = {v} does not fit LCM's int32")))
    }

    /// An unsigned value as LCM's int64.
    fn int64(&self, field: &str, v: u64) -> Result<i64, TransportError> {
        i64::try_from(v).map_err(|_| self.error(format!("{field} = {v} does not fit LCM's int64")))
    }

    fn string(&mut self, field: &str, s: &str) -> Result<(), TransportError> {
        if s.contains('\0') {
            return Err(self.error(format!("{field} {s:?} contains a NUL byte")));
        }
        let n = self.count(field, s.len() + 1)?;
        self.i32(n);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        Ok(())
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    what: &'static str,
}

impl<'a> Reader<'a> {
    fn error(&self, reason: String) -> TransportError {
        TransportError::decode(
            FORMAT,
            format!("{} at byte {}: {reason}", self.what, self.pos),
        )
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], TransportError> {
        let rest = self.buf.len() - self.pos;
        if n > rest {
            return Err(self.error(format!("truncated: needs {n} more bytes, {rest} left")));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], TransportError> {
        let s = self.take(N)?;
        let mut a = [0; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn bool(&mut self, field: &str) -> Result<bool, TransportError> {
        match self.array::<1>()?[0] {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(self.error(format!("{field} is boolean byte {b}, not 0 or 1"))),
        }
    }

    fn i8(&mut self) -> Result<i8, TransportError> {
        Ok(i8::from_be_bytes(self.array()?))
    }

    fn i32(&mut self) -> Result<i32, TransportError> {
        Ok(i32::from_be_bytes(self.array()?))
    }

    /// An enum from its int8_t code, an index into `all`.
    fn code<T: Copy>(
        &mut self,
        field: &str,
        all: &[T],
        name: fn(T) -> &'static str,
    ) -> Result<T, TransportError> {
        let v = self.i8()?;
        usize::try_from(v)
            .ok()
            .and_then(|i| all.get(i).copied())
            .ok_or_else(|| {
                let known: Vec<String> = all
                    .iter()
                    .enumerate()
                    .map(|(i, k)| format!("{i} ({})", name(*k)))
                    .collect();
                self.error(format!("{field} is {v}, none of {}", known.join(", ")))
            })
    }

    /// The int8_t length of an array of at most one element (an optional
    /// struct): whether the element is there.
    fn optional(&mut self, field: &str) -> Result<bool, TransportError> {
        match self.i8()? {
            0 => Ok(false),
            1 => Ok(true),
            n => Err(self.error(format!("{field} is {n}, not 0 or 1"))),
        }
    }

    fn i64(&mut self) -> Result<i64, TransportError> {
        Ok(i64::from_be_bytes(self.array()?))
    }

    fn f64(&mut self) -> Result<f64, TransportError> {
        Ok(f64::from_be_bytes(self.array()?))
    }

    fn f64_array<const N: usize>(&mut self) -> Result<[f64; N], TransportError> {
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64()?;
        }
        Ok(a)
    }

    /// A count read from an int32 length member; checked against the bytes
    /// left (each element takes at least `min_size` bytes) so that a corrupt
    /// length cannot make the decoder allocate more than the message holds.
    fn count(&mut self, field: &str, min_size: usize) -> Result<usize, TransportError> {
        let n = self.i32()?;
        let n = usize::try_from(n).map_err(|_| self.error(format!("{field} is negative: {n}")))?;
        let rest = self.buf.len() - self.pos;
        if n.saturating_mul(min_size) > rest {
            return Err(self.error(format!(
                "{field} = {n} needs at least {} bytes, {rest} left",
                n.saturating_mul(min_size)
            )));
        }
        Ok(n)
    }

    fn non_negative(&self, field: &str, v: i64) -> Result<u64, TransportError> {
        u64::try_from(v).map_err(|_| self.error(format!("{field} is negative: {v}")))
    }

    fn dimension(&self, field: &str, v: i32) -> Result<u32, TransportError> {
        u32::try_from(v).map_err(|_| self.error(format!("{field} is negative: {v}")))
    }

    fn f64s(&mut self, n: usize) -> Result<Vec<f64>, TransportError> {
        let bytes = self.take(n * 8)?;
        Ok(bytes
            .chunks_exact(8)
            .map(|c| f64::from_be_bytes(c.try_into().expect("8 bytes")))
            .collect())
    }

    fn f32s(&mut self, n: usize) -> Result<Vec<f32>, TransportError> {
        let bytes = self.take(n * 4)?;
        Ok(bytes
            .chunks_exact(4)
            .map(|c| f32::from_be_bytes(c.try_into().expect("4 bytes")))
            .collect())
    }

    fn string(&mut self, field: &str) -> Result<String, TransportError> {
        let n = self.count(field, 1)?;
        if n == 0 {
            return Err(self.error(format!("{field} has length 0, without its NUL")));
        }
        let bytes = self.take(n)?;
        if bytes[n - 1] != 0 {
            return Err(self.error(format!("{field} does not end in NUL")));
        }
        String::from_utf8(bytes[..n - 1].to_vec())
            .map_err(|e| self.error(format!("{field} is not UTF-8: {e}")))
    }

    fn kind(&mut self, field: &str) -> Result<GeometryKind, TransportError> {
        let s = self.string(field)?;
        [
            GeometryKind::Point,
            GeometryKind::Heatmap,
            GeometryKind::Trajectory,
        ]
        .into_iter()
        .find(|k| k.as_str() == s)
        .ok_or_else(|| self.error(format!("{field} `{s}` is not point, heatmap or trajectory")))
    }
}

fn header(w: &mut Writer, h: &Header) -> Result<(), TransportError> {
    w.i32(SCHEMA_VERSION as i32);
    w.i64(h.stamp_ns);
    w.string("header.frame_id", &h.frame_id)?;
    w.i64(w.int64("header.correlation_id", h.correlation_id)?);
    Ok(())
}

fn read_header(r: &mut Reader) -> Result<Header, TransportError> {
    let version = r.i32()?;
    if version != SCHEMA_VERSION as i32 {
        return Err(TransportError::UnsupportedVersion {
            format: FORMAT,
            found: version as u32,
            supported: SCHEMA_VERSION,
        });
    }
    let stamp_ns = r.i64()?;
    let frame_id = r.string("header.frame_id")?;
    let correlation_id = r.i64()?;
    Ok(Header {
        stamp_ns,
        frame_id,
        correlation_id: r.non_negative("header.correlation_id", correlation_id)?,
    })
}

fn heatmap(w: &mut Writer, field: &str, h: Option<&Heatmap>) -> Result<(), TransportError> {
    w.bool(h.is_some());
    let (height, width, data) = h.map_or((0, 0, &[][..]), |h| (h.height, h.width, &h.data[..]));
    let height = w.count(&format!("{field}.height"), height)?;
    let width = w.count(&format!("{field}.width"), width)?;
    let n = w.count(&format!("{field}.data"), data.len())?;
    w.i32(height);
    w.i32(width);
    w.i32(n);
    w.f32s(data);
    Ok(())
}

fn read_heatmap(r: &mut Reader, field: &str) -> Result<Option<Heatmap>, TransportError> {
    let present = r.bool(&format!("has_{field}"))?;
    let height = r.i32()?;
    let width = r.i32()?;
    let n = r.count(&format!("{field}.num_values"), 4)?;
    let data = r.f32s(n)?;
    if !present {
        return Ok(None);
    }
    Ok(Some(Heatmap {
        height: r.dimension(&format!("{field}.height"), height)? as usize,
        width: r.dimension(&format!("{field}.width"), width)? as usize,
        data,
    }))
}

fn trajectory(
    w: &mut Writer,
    field: &str,
    t: Option<&Vec<[f64; 2]>>,
) -> Result<(), TransportError> {
    w.bool(t.is_some());
    let points = t.map_or(&[][..], |t| &t[..]);
    let n = w.count(field, points.len())?;
    w.i32(n);
    for p in points {
        w.f64s(p);
    }
    Ok(())
}

fn read_trajectory(r: &mut Reader, field: &str) -> Result<Option<Vec<[f64; 2]>>, TransportError> {
    let present = r.bool(&format!("has_{field}"))?;
    let n = r.count(&format!("num_waypoints of {field}"), 16)?;
    let mut points = Vec::with_capacity(n);
    for _ in 0..n {
        points.push(r.f64_array::<2>()?);
    }
    Ok(present.then_some(points))
}

fn spatial_target(w: &mut Writer, t: &SpatialTarget) -> Result<(), TransportError> {
    w.string("slot", &t.slot)?;
    w.string("head", &t.head)?;
    w.string("kind", t.kind.as_str())?;
    w.f64s(&t.image_point);
    heatmap(w, "heatmap", t.heatmap.as_ref())?;
    trajectory(w, "trajectory", t.trajectory.as_ref())?;
    w.bool(t.robot_position.is_some());
    w.f64s(&t.robot_position.unwrap_or_default());
    Ok(())
}

fn read_spatial_target(r: &mut Reader, header: Header) -> Result<SpatialTarget, TransportError> {
    let slot = r.string("slot")?;
    let head = r.string("head")?;
    let kind = r.kind("kind")?;
    let image_point = r.f64_array::<2>()?;
    let heatmap = read_heatmap(r, "heatmap")?;
    let trajectory = read_trajectory(r, "trajectory")?;
    let has_position = r.bool("has_robot_position")?;
    let position = r.f64_array::<3>()?;
    Ok(SpatialTarget {
        header,
        slot,
        head,
        kind,
        image_point,
        heatmap,
        trajectory,
        robot_position: has_position.then_some(position),
    })
}

fn strings(w: &mut Writer, field: &str, items: &[String]) -> Result<(), TransportError> {
    for (i, s) in items.iter().enumerate() {
        w.string(&format!("{field}[{i}]"), s)?;
    }
    Ok(())
}

fn read_strings(r: &mut Reader, field: &str, n: usize) -> Result<Vec<String>, TransportError> {
    (0..n).map(|i| r.string(&format!("{field}[{i}]"))).collect()
}

fn pose(w: &mut Writer, p: &Pose) {
    w.f64s(&p.position);
    w.f64s(&p.orientation_xyzw);
}

fn read_pose(r: &mut Reader) -> Result<Pose, TransportError> {
    Ok(Pose {
        position: r.f64_array::<3>()?,
        orientation_xyzw: r.f64_array::<4>()?,
    })
}

fn robot_state(w: &mut Writer, field: &str, s: &RobotState) -> Result<(), TransportError> {
    let names = w.count(&format!("{field}.joint_names"), s.joint_names.len())?;
    w.i32(names);
    strings(w, &format!("{field}.joint_names"), &s.joint_names)?;
    let positions = w.count(&format!("{field}.positions"), s.positions.len())?;
    w.i32(positions);
    w.f64s(&s.positions);
    w.bool(s.end_effector.is_some());
    pose(
        w,
        &s.end_effector.unwrap_or(Pose {
            position: [0.0; 3],
            orientation_xyzw: [0.0; 4],
        }),
    );
    Ok(())
}

fn read_robot_state(r: &mut Reader, field: &str) -> Result<RobotState, TransportError> {
    let n = r.count(&format!("{field}.num_names"), STRING_MIN)?;
    let joint_names = read_strings(r, &format!("{field}.joint_names"), n)?;
    let n = r.count(&format!("{field}.num_positions"), 8)?;
    let positions = r.f64s(n)?;
    let has_end_effector = r.bool(&format!("{field}.has_end_effector"))?;
    let end_effector = read_pose(r)?;
    Ok(RobotState {
        joint_names,
        positions,
        end_effector: has_end_effector.then_some(end_effector),
    })
}

fn grasp(w: &mut Writer, field: &str, g: &GraspPose) -> Result<(), TransportError> {
    w.f64s(&g.position);
    w.f64s(&g.closing_axis);
    w.f64s(&[
        g.yaw,
        g.object_width_m,
        g.opening_m,
        g.support_z,
        g.surface_z,
    ]);
    w.code(&format!("{field}.source"), &GRASP_SOURCES, g.source)?;
    w.bool(g.object_centre.is_some());
    w.f64s(&g.object_centre.unwrap_or_default());
    Ok(())
}

fn read_grasp(r: &mut Reader, field: &str) -> Result<GraspPose, TransportError> {
    let position = r.f64_array::<3>()?;
    let closing_axis = r.f64_array::<3>()?;
    let [yaw, object_width_m, opening_m, support_z, surface_z] = r.f64_array::<5>()?;
    let source = r.code(
        &format!("{field}.source"),
        &GRASP_SOURCES,
        GraspSource::as_str,
    )?;
    let has_object_centre = r.bool(&format!("{field}.has_object_centre"))?;
    let object_centre = r.f64_array::<2>()?;
    Ok(GraspPose {
        position,
        closing_axis,
        yaw,
        object_width_m,
        opening_m,
        support_z,
        surface_z,
        source,
        object_centre: has_object_centre.then_some(object_centre),
    })
}

/// The zeros an absent grasp is written as.
fn no_grasp() -> GraspPose {
    GraspPose {
        position: [0.0; 3],
        closing_axis: [0.0; 3],
        yaw: 0.0,
        object_width_m: 0.0,
        opening_m: 0.0,
        support_z: 0.0,
        surface_z: 0.0,
        source: GRASP_SOURCES[0],
        object_centre: None,
    }
}

fn image_size(w: &Writer, field: &str, v: u32) -> Result<i32, TransportError> {
    i32::try_from(v).map_err(|_| w.error(format!("{field} = {v} does not fit LCM's int32")))
}

/// An `observation_data_t`.
fn observation(w: &mut Writer, o: &Observation) -> Result<(), TransportError> {
    w.i32(image_size(w, "rgb.width", o.rgb.width)?);
    w.i32(image_size(w, "rgb.height", o.rgb.height)?);
    w.i32(w.count("rgb.data", o.rgb.data.len())?);
    w.buf.extend_from_slice(&o.rgb.data);
    w.bool(o.depth.is_some());
    let (dw, dh, depth) = o
        .depth
        .as_ref()
        .map_or((0, 0, &[][..]), |d| (d.width, d.height, &d.data[..]));
    w.i32(image_size(w, "depth.width", dw)?);
    w.i32(image_size(w, "depth.height", dh)?);
    w.i32(w.count("depth.data", depth.len())?);
    w.f32s(depth);
    camera(w, &o.camera)?;
    robot_state(w, "robot", &o.robot)?;
    w.string("instruction", &o.instruction)?;
    w.i32(w.count("fields", o.fields.len())?);
    for k in o.fields.keys() {
        w.string("fields key", k)?;
    }
    for (k, v) in &o.fields {
        w.string(&format!("fields[{k}]"), v)?;
    }
    Ok(())
}

fn read_observation(r: &mut Reader) -> Result<Observation, TransportError> {
    let width = r.i32()?;
    let height = r.i32()?;
    let n = r.count("rgb_num_bytes", 1)?;
    let rgb = RgbImage {
        width: r.dimension("rgb_width", width)?,
        height: r.dimension("rgb_height", height)?,
        data: r.take(n)?.to_vec(),
    };
    let has_depth = r.bool("has_depth")?;
    let width = r.i32()?;
    let height = r.i32()?;
    let n = r.count("depth_num_values", 4)?;
    let data = r.f32s(n)?;
    let depth = if has_depth {
        Some(DepthImage {
            width: r.dimension("depth_width", width)?,
            height: r.dimension("depth_height", height)?,
            data,
        })
    } else {
        None
    };
    let camera = read_camera(r)?;
    let robot = read_robot_state(r, "robot")?;
    let instruction = r.string("instruction")?;
    let n = r.count("num_fields", 2 * STRING_MIN)?;
    let keys = read_strings(r, "field_keys", n)?;
    let values = read_strings(r, "field_values", n)?;
    let mut fields = BTreeMap::new();
    for (k, v) in keys.into_iter().zip(values) {
        if fields.contains_key(&k) {
            return Err(r.error(format!("field key `{k}` appears twice")));
        }
        fields.insert(k, v);
    }
    Ok(Observation {
        rgb,
        depth,
        camera,
        robot,
        instruction,
        fields,
    })
}

fn camera(w: &mut Writer, c: &CameraModel) -> Result<(), TransportError> {
    w.i32(image_size(w, "camera.width", c.width)?);
    w.i32(image_size(w, "camera.height", c.height)?);
    w.f64s(&[c.fx, c.fy, c.cx, c.cy]);
    w.f64s(&c.robot_from_camera_translation);
    w.f64s(&c.robot_from_camera_rotation_xyzw);
    Ok(())
}

fn read_camera(r: &mut Reader) -> Result<CameraModel, TransportError> {
    let width = r.i32()?;
    let height = r.i32()?;
    let [fx, fy, cx, cy] = r.f64_array::<4>()?;
    Ok(CameraModel {
        width: r.dimension("camera.width", width)?,
        height: r.dimension("camera.height", height)?,
        fx,
        fy,
        cx,
        cy,
        robot_from_camera_translation: r.f64_array::<3>()?,
        robot_from_camera_rotation_xyzw: r.f64_array::<4>()?,
    })
}

fn slot_target(w: &mut Writer, i: usize, t: &SlotTarget) -> Result<(), TransportError> {
    w.string(&format!("targets[{i}].slot"), &t.slot)?;
    w.string(&format!("targets[{i}].head"), &t.head)?;
    w.string(&format!("targets[{i}].kind"), t.kind.as_str())?;
    w.f64s(&t.position);
    w.bool(t.orientation_xyzw.is_some());
    w.f64s(&t.orientation_xyzw.unwrap_or_default());
    w.f64s(&t.image_point);
    heatmap(w, &format!("targets[{i}].heatmap"), t.heatmap.as_ref())?;
    trajectory(
        w,
        &format!("targets[{i}].trajectory"),
        t.trajectory.as_ref(),
    )?;
    w.bool(t.grasp.is_some());
    match &t.grasp {
        Some(g) => grasp(w, &format!("targets[{i}].grasp"), g),
        None => grasp(w, &format!("targets[{i}].grasp"), &no_grasp()),
    }
}

fn read_slot_target(r: &mut Reader, i: usize) -> Result<SlotTarget, TransportError> {
    let slot = r.string(&format!("targets[{i}].slot"))?;
    let head = r.string(&format!("targets[{i}].head"))?;
    let kind = r.kind(&format!("targets[{i}].kind"))?;
    let position = r.f64_array::<3>()?;
    let has_orientation = r.bool(&format!("targets[{i}].has_orientation"))?;
    let orientation = r.f64_array::<4>()?;
    let image_point = r.f64_array::<2>()?;
    let heatmap = read_heatmap(r, &format!("targets[{i}].heatmap"))?;
    let trajectory = read_trajectory(r, &format!("targets[{i}].trajectory"))?;
    let has_grasp = r.bool(&format!("targets[{i}].has_grasp"))?;
    let grasp = read_grasp(r, &format!("targets[{i}].grasp"))?;
    Ok(SlotTarget {
        slot,
        head,
        kind,
        position,
        orientation_xyzw: has_orientation.then_some(orientation),
        image_point,
        heatmap,
        trajectory,
        grasp: has_grasp.then_some(grasp),
    })
}

fn scene_box(w: &mut Writer, field: &str, b: &SceneBox) -> Result<(), TransportError> {
    w.string(&format!("{field}.name"), &b.name)?;
    w.f64s(&b.center);
    w.f64s(&b.half_extents);
    w.f64s(&b.orientation_xyzw);
    Ok(())
}

fn read_scene_box(r: &mut Reader, field: &str) -> Result<SceneBox, TransportError> {
    Ok(SceneBox {
        name: r.string(&format!("{field}.name"))?,
        center: r.f64_array::<3>()?,
        half_extents: r.f64_array::<3>()?,
        orientation_xyzw: r.f64_array::<4>()?,
    })
}

fn execute_request(w: &mut Writer, r: &ExecuteRequest) -> Result<(), TransportError> {
    w.i32(w.int32("step", r.step)?);
    w.i32(w.count("targets", r.targets.len())?);
    for (i, t) in r.targets.iter().enumerate() {
        slot_target(w, i, t)?;
    }
    robot_state(w, "robot", &r.robot)?;
    w.i8(i8::from(r.observation.is_some()));
    if let Some(o) = &r.observation {
        observation(w, o)?;
    }
    w.code("collision.source", &COLLISION_SOURCES, r.collision.source)?;
    w.i32(w.count("collision.obstacles", r.collision.obstacles.len())?);
    for (i, b) in r.collision.obstacles.iter().enumerate() {
        scene_box(w, &format!("collision.obstacles[{i}]"), b)?;
    }
    Ok(())
}

fn read_execute_request(r: &mut Reader) -> Result<ExecuteRequest, TransportError> {
    let step = r.i32()?;
    let step = r.dimension("step", step)?;
    let n = r.count("num_targets", SLOT_TARGET_MIN)?;
    let targets = (0..n)
        .map(|i| read_slot_target(r, i))
        .collect::<Result<_, _>>()?;
    let robot = read_robot_state(r, "robot")?;
    let observation = if r.optional("num_observations")? {
        Some(read_observation(r)?)
    } else {
        None
    };
    let source = r.code(
        "collision.source",
        &COLLISION_SOURCES,
        CollisionSource::as_str,
    )?;
    let n = r.count("collision.num_obstacles", SCENE_BOX_MIN)?;
    let obstacles = (0..n)
        .map(|i| read_scene_box(r, &format!("collision.obstacles[{i}]")))
        .collect::<Result<_, _>>()?;
    Ok(ExecuteRequest {
        step,
        targets,
        robot,
        observation,
        collision: CollisionWorld { source, obstacles },
    })
}

/// `has_failure` and a `failure_t` (zeros when absent).
fn failure(w: &mut Writer, f: Option<&Failure>) -> Result<(), TransportError> {
    w.bool(f.is_some());
    match f {
        Some(f) => {
            w.code("failure.stage", &FailureStage::ALL, f.stage)?;
            w.string("failure.reason", &f.reason)
        }
        None => {
            w.i8(0);
            w.string("failure.reason", "")
        }
    }
}

fn read_failure(r: &mut Reader) -> Result<Option<Failure>, TransportError> {
    let has_failure = r.bool("has_failure")?;
    let stage = r.code("failure.stage", &FailureStage::ALL, FailureStage::as_str)?;
    let reason = r.string("failure.reason")?;
    Ok(has_failure.then_some(Failure { stage, reason }))
}

/// Rows of `width` values each, flattened: refuses a ragged row.
fn rows(
    w: &mut Writer,
    field: &str,
    rows: &[Vec<f64>],
    width: usize,
) -> Result<(), TransportError> {
    for (i, row) in rows.iter().enumerate() {
        if row.len() != width {
            return Err(w.error(format!(
                "{field}[{i}] has {} values but there are {width} joint names",
                row.len()
            )));
        }
        w.f64s(row);
    }
    Ok(())
}

fn joint_trajectory(
    w: &mut Writer,
    field: &str,
    t: &JointTrajectory,
) -> Result<(), TransportError> {
    let joints = w.count(&format!("{field}.joint_names"), t.joint_names.len())?;
    w.i32(joints);
    strings(w, &format!("{field}.joint_names"), &t.joint_names)?;
    w.f64(t.dt);
    if t.joint_names.is_empty() && !t.positions.is_empty() {
        return Err(w.error(format!(
            "{field} has {} steps but no joint names",
            t.positions.len()
        )));
    }
    w.i32(w.count(&format!("{field}.positions"), t.positions.len())?);
    rows(
        w,
        &format!("{field}.positions"),
        &t.positions,
        t.joint_names.len(),
    )
}

fn read_joint_trajectory(r: &mut Reader, field: &str) -> Result<JointTrajectory, TransportError> {
    let joints = r.count(&format!("{field}.num_joints"), STRING_MIN)?;
    let joint_names = read_strings(r, &format!("{field}.joint_names"), joints)?;
    let dt = r.f64()?;
    let steps = r.count(&format!("{field}.num_steps"), joints * 8)?;
    if joints == 0 && steps > 0 {
        return Err(r.error(format!("{field} has {steps} steps but no joints")));
    }
    let mut positions = Vec::with_capacity(steps);
    for _ in 0..steps {
        positions.push(r.f64s(joints)?);
    }
    Ok(JointTrajectory {
        joint_names,
        dt,
        positions,
    })
}

/// A `command_data_t`: the kind code, then the four 0/1-element arrays.
fn command(w: &mut Writer, field: &str, c: &Command) -> Result<(), TransportError> {
    w.code(&format!("{field}.kind"), &CommandKind::ALL, c.kind())?;
    let present = |k: CommandKind| i8::from(c.kind() == k);
    w.i8(present(CommandKind::JointTrajectory));
    if let Command::JointTrajectory(t) = c {
        joint_trajectory(w, &format!("{field}.joint_trajectory"), t)?;
    }
    w.i8(present(CommandKind::Gripper));
    if let Command::Gripper(g) = c {
        w.code(
            &format!("{field}.gripper.action"),
            &GRIPPER_ACTIONS,
            g.action,
        )?;
        w.bool(g.force_limit_n.is_some());
        w.f64(g.force_limit_n.unwrap_or(0.0));
        w.bool(g.opening_m.is_some());
        w.f64(g.opening_m.unwrap_or(0.0));
    }
    w.i8(present(CommandKind::EndEffectorDeltas));
    if let Command::EndEffectorDeltas(d) = c {
        w.f64(d.rate_hz);
        w.i32(w.count(
            &format!("{field}.end_effector_deltas.actions"),
            d.actions.len(),
        )?);
        for a in &d.actions {
            w.f64s(a);
        }
    }
    w.i8(present(CommandKind::JointVelocities));
    if let Command::JointVelocities(v) = c {
        let f = format!("{field}.joint_velocities");
        w.f64(v.rate_hz);
        w.i32(w.count(&format!("{f}.joint_names"), v.joint_names.len())?);
        strings(w, &format!("{f}.joint_names"), &v.joint_names)?;
        if v.gripper.len() != v.velocities.len() {
            return Err(w.error(format!(
                "{f} has {} velocity rows but {} gripper values",
                v.velocities.len(),
                v.gripper.len()
            )));
        }
        w.i32(w.count(&format!("{f}.velocities"), v.velocities.len())?);
        rows(
            w,
            &format!("{f}.velocities"),
            &v.velocities,
            v.joint_names.len(),
        )?;
        w.f64s(&v.gripper);
    }
    Ok(())
}

fn read_command(r: &mut Reader, field: &str) -> Result<Command, TransportError> {
    let kind = r.code(
        &format!("{field}.kind"),
        &CommandKind::ALL,
        CommandKind::as_str,
    )?;
    let mut found = Vec::with_capacity(1);
    let present = |r: &mut Reader, k: CommandKind| -> Result<bool, TransportError> {
        let name = format!("{field}.num_{}", k.as_str());
        let here = r.optional(&name)?;
        if here != (k == kind) {
            return Err(r.error(format!(
                "{name} is {} in a command of kind {kind}",
                i8::from(here)
            )));
        }
        Ok(here)
    };
    if present(r, CommandKind::JointTrajectory)? {
        let t = read_joint_trajectory(r, &format!("{field}.joint_trajectory"))?;
        found.push(Command::JointTrajectory(t));
    }
    if present(r, CommandKind::Gripper)? {
        let action = r.code(
            &format!("{field}.gripper.action"),
            &GRIPPER_ACTIONS,
            |a| match a {
                GripperAction::Open => "open",
                GripperAction::Close => "close",
            },
        )?;
        let has_force = r.bool(&format!("{field}.gripper.has_force_limit"))?;
        let force = r.f64()?;
        let has_opening = r.bool(&format!("{field}.gripper.has_opening"))?;
        let opening = r.f64()?;
        found.push(Command::Gripper(GripperCommand {
            action,
            force_limit_n: has_force.then_some(force),
            opening_m: has_opening.then_some(opening),
        }));
    }
    if present(r, CommandKind::EndEffectorDeltas)? {
        let rate_hz = r.f64()?;
        let n = r.count(&format!("{field}.end_effector_deltas.num_actions"), 56)?;
        let mut actions = Vec::with_capacity(n);
        for _ in 0..n {
            actions.push(r.f64_array::<7>()?);
        }
        found.push(Command::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz,
            actions,
        }));
    }
    if present(r, CommandKind::JointVelocities)? {
        let f = format!("{field}.joint_velocities");
        let rate_hz = r.f64()?;
        let joints = r.count(&format!("{f}.num_joints"), STRING_MIN)?;
        let joint_names = read_strings(r, &format!("{f}.joint_names"), joints)?;
        let steps = r.count(&format!("{f}.num_steps"), joints * 8 + 8)?;
        let mut velocities = Vec::with_capacity(steps);
        for _ in 0..steps {
            velocities.push(r.f64s(joints)?);
        }
        let gripper = r.f64s(steps)?;
        found.push(Command::JointVelocities(JointVelocities {
            rate_hz,
            joint_names,
            velocities,
            gripper,
        }));
    }
    // `present` admits exactly the array of `kind`, so there is one.
    found
        .pop()
        .ok_or_else(|| r.error(format!("{field} of kind {kind} carries no command")))
}

/// `execute_result_t` has no field for the step's `plans` (a planner
/// executor's per-segment statuses) nor for `observe_next`: they are not
/// sent over LCM (an executor that wants observations later in an episode
/// describes `observe_every_step` there).
fn execute_step(w: &mut Writer, s: &ExecuteStep) -> Result<(), TransportError> {
    w.i32(w.count("commands", s.commands.len())?);
    for (i, c) in s.commands.iter().enumerate() {
        command(w, &format!("commands[{i}]"), c)?;
    }
    w.bool(s.done);
    failure(w, s.failure.as_ref())?;
    w.f64(s.timings.planning_s);
    w.f64(s.timings.execution_s);
    Ok(())
}

fn read_execute_step(r: &mut Reader) -> Result<ExecuteStep, TransportError> {
    let n = r.count("num_commands", COMMAND_MIN)?;
    let commands = (0..n)
        .map(|i| read_command(r, &format!("commands[{i}]")))
        .collect::<Result<_, _>>()?;
    let done = r.bool("done")?;
    let failure = read_failure(r)?;
    let planning_s = r.f64()?;
    let execution_s = r.f64()?;
    Ok(ExecuteStep {
        commands,
        done,
        failure,
        timings: ExecutionTimings {
            planning_s,
            execution_s,
        },
        plans: Vec::new(),
        observe_next: false,
    })
}
