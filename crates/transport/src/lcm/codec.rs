//! LCM encoding of the messages, byte for byte what `lcm-gen` code writes
//! for the types in `lcmtypes/`.
//!
//! A message is its type's 8-byte big-endian fingerprint, then its members in
//! declaration order: big-endian integers and IEEE floats, booleans as one
//! byte, strings as an int32 length (counting the NUL), the bytes and a NUL,
//! arrays flattened row-major, nested structs inline (without fingerprint).
//! Optional values are a `has_*` boolean plus the value (zeroed when absent).

use std::collections::BTreeMap;
use std::sync::OnceLock;

use pvla_contracts::{
    CameraModel, DepthImage, ExecuteOutcome, ExecuteRequest, ExecutionTimings, Failure,
    FailureStage, GeometryKind, Heatmap, JointTrajectory, Observation, RgbImage, RobotState, Scene,
    SceneBox, SlotTarget,
};

use super::schema::{definitions, fingerprint};
use crate::error::TransportError;
use crate::message::{
    ExecuteRequestMsg, ExecuteResult, Header, Heartbeat, Message, MessageKind, ObservationMsg,
    SCHEMA_VERSION, SpatialTarget,
};

const FORMAT: &str = "lcm";

/// The LCM type of each message kind.
pub fn lcm_type(kind: MessageKind) -> &'static str {
    match kind {
        MessageKind::SpatialTarget => "pvla.spatial_target_t",
        MessageKind::Observation => "pvla.observation_t",
        MessageKind::ExecuteRequest => "pvla.execute_request_t",
        MessageKind::ExecuteResult => "pvla.execute_result_t",
        MessageKind::Heartbeat => "pvla.heartbeat_t",
    }
}

/// What arrives on an LCM reply channel: a message, or a service's error.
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
    match message {
        Message::SpatialTarget(m) => spatial_target(&mut w, m)?,
        Message::Observation(m) => observation(&mut w, m)?,
        Message::ExecuteRequest(m) => execute_request(&mut w, m)?,
        Message::ExecuteResult(m) => execute_result(&mut w, m)?,
        Message::Heartbeat(m) => {
            header(&mut w, &m.header)?;
            w.string("node", &m.node)?;
            w.i64(w.int64("sequence", m.sequence)?);
        }
    }
    Ok(w.buf)
}

/// Encodes a service error reply (`pvla.error_t`).
pub fn encode_error(head: &Header, message: &str) -> Result<Vec<u8>, TransportError> {
    let mut w = Writer::new("error", type_fingerprint("pvla.error_t"));
    header(&mut w, head)?;
    w.string("message", message)?;
    Ok(w.buf)
}

/// Decodes any message (or error reply) of the bundled types, chosen by
/// the fingerprint. Never panics on bad input.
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
    let mut r = Reader {
        buf: bytes,
        pos: 8,
        what: kind.map_or("error", MessageKind::as_str),
    };
    let payload = match kind {
        Some(MessageKind::SpatialTarget) => Payload::Message(read_spatial_target(&mut r)?),
        Some(MessageKind::Observation) => Payload::Message(read_observation(&mut r)?),
        Some(MessageKind::ExecuteRequest) => Payload::Message(read_execute_request(&mut r)?),
        Some(MessageKind::ExecuteResult) => Payload::Message(read_execute_result(&mut r)?),
        Some(MessageKind::Heartbeat) => {
            let header = read_header(&mut r)?;
            let node = r.string("node")?;
            let sequence = r.i64()?;
            Payload::Message(Message::Heartbeat(Heartbeat {
                header,
                node,
                sequence: r.non_negative("sequence", sequence)?,
            }))
        }
        None if found == type_fingerprint("pvla.error_t") => {
            let header = read_header(&mut r)?;
            let message = r.string("message")?;
            Payload::Error { header, message }
        }
        None => {
            return Err(TransportError::UnknownMessageType {
                format: FORMAT,
                found: format!("fingerprint {found:#018x}"),
                known: MessageKind::ALL
                    .map(|k| format!("{} ({:#018x})", lcm_type(k), type_fingerprint(lcm_type(k))))
                    .join(", "),
            });
        }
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

    fn i32(&mut self, v: i32) {
        self.buf.extend_from_slice(&v.to_be_bytes());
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

    fn i32(&mut self) -> Result<i32, TransportError> {
        Ok(i32::from_be_bytes(self.array()?))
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
    header(w, &t.header)?;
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

fn read_spatial_target(r: &mut Reader) -> Result<Message, TransportError> {
    let header = read_header(r)?;
    let slot = r.string("slot")?;
    let head = r.string("head")?;
    let kind = r.kind("kind")?;
    let image_point = r.f64_array::<2>()?;
    let heatmap = read_heatmap(r, "heatmap")?;
    let trajectory = read_trajectory(r, "trajectory")?;
    let has_position = r.bool("has_robot_position")?;
    let position = r.f64_array::<3>()?;
    Ok(Message::SpatialTarget(SpatialTarget {
        header,
        slot,
        head,
        kind,
        image_point,
        heatmap,
        trajectory,
        robot_position: has_position.then_some(position),
    }))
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

fn robot_state(w: &mut Writer, s: &RobotState) -> Result<(), TransportError> {
    let names = w.count("robot.joint_names", s.joint_names.len())?;
    w.i32(names);
    strings(w, "robot.joint_names", &s.joint_names)?;
    let positions = w.count("robot.positions", s.positions.len())?;
    w.i32(positions);
    w.f64s(&s.positions);
    Ok(())
}

fn read_robot_state(r: &mut Reader) -> Result<RobotState, TransportError> {
    let n = r.count("robot.num_names", 5)?;
    let joint_names = read_strings(r, "robot.joint_names", n)?;
    let n = r.count("robot.num_positions", 8)?;
    let positions = r.f64s(n)?;
    Ok(RobotState {
        joint_names,
        positions,
    })
}

fn image_size(w: &Writer, field: &str, v: u32) -> Result<i32, TransportError> {
    i32::try_from(v).map_err(|_| w.error(format!("{field} = {v} does not fit LCM's int32")))
}

fn observation(w: &mut Writer, m: &ObservationMsg) -> Result<(), TransportError> {
    let o = &m.observation;
    header(w, &m.header)?;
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
    robot_state(w, &o.robot)?;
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

fn read_observation(r: &mut Reader) -> Result<Message, TransportError> {
    let header = read_header(r)?;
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
    let robot = read_robot_state(r)?;
    let instruction = r.string("instruction")?;
    let n = r.count("num_fields", 10)?;
    let keys = read_strings(r, "field_keys", n)?;
    let values = read_strings(r, "field_values", n)?;
    let mut fields = BTreeMap::new();
    for (k, v) in keys.into_iter().zip(values) {
        if fields.contains_key(&k) {
            return Err(r.error(format!("field key `{k}` appears twice")));
        }
        fields.insert(k, v);
    }
    Ok(Message::Observation(ObservationMsg {
        header,
        observation: Observation {
            rgb,
            depth,
            camera,
            robot,
            instruction,
            fields,
        },
    }))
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
    )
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
    Ok(SlotTarget {
        slot,
        head,
        kind,
        position,
        orientation_xyzw: has_orientation.then_some(orientation),
        image_point,
        heatmap,
        trajectory,
    })
}

fn execute_request(w: &mut Writer, m: &ExecuteRequestMsg) -> Result<(), TransportError> {
    header(w, &m.header)?;
    let r = &m.request;
    w.i32(w.count("targets", r.targets.len())?);
    for (i, t) in r.targets.iter().enumerate() {
        slot_target(w, i, t)?;
    }
    robot_state(w, &r.robot)?;
    w.i32(w.count("scene.obstacles", r.scene.obstacles.len())?);
    for (i, b) in r.scene.obstacles.iter().enumerate() {
        w.string(&format!("obstacles[{i}].name"), &b.name)?;
        w.f64s(&b.center);
        w.f64s(&b.half_extents);
        w.f64s(&b.orientation_xyzw);
    }
    Ok(())
}

fn read_execute_request(r: &mut Reader) -> Result<Message, TransportError> {
    let header = read_header(r)?;
    // The smallest slot target: three empty strings and the fixed members.
    let n = r.count("num_targets", 3 * 5 + 24 + 1 + 32 + 16 + 13 + 5)?;
    let targets = (0..n)
        .map(|i| read_slot_target(r, i))
        .collect::<Result<_, _>>()?;
    let robot = read_robot_state(r)?;
    let n = r.count("num_obstacles", 5 + 80)?;
    let mut obstacles = Vec::with_capacity(n);
    for i in 0..n {
        obstacles.push(SceneBox {
            name: r.string(&format!("obstacles[{i}].name"))?,
            center: r.f64_array::<3>()?,
            half_extents: r.f64_array::<3>()?,
            orientation_xyzw: r.f64_array::<4>()?,
        });
    }
    Ok(Message::ExecuteRequest(ExecuteRequestMsg {
        header,
        request: ExecuteRequest {
            targets,
            robot,
            scene: Scene { obstacles },
        },
    }))
}

fn execute_result(w: &mut Writer, m: &ExecuteResult) -> Result<(), TransportError> {
    header(w, &m.header)?;
    let o = &m.outcome;
    w.bool(o.success);
    w.bool(o.failure.is_some());
    let (stage, reason) = o
        .failure
        .as_ref()
        .map_or(("", ""), |f| (f.stage.as_str(), f.reason.as_str()));
    w.string("failure.stage", stage)?;
    w.string("failure.reason", reason)?;
    w.bool(o.trajectory.is_some());
    let empty = JointTrajectory::default();
    let t = o.trajectory.as_ref().unwrap_or(&empty);
    let joints = w.count("trajectory.joint_names", t.joint_names.len())?;
    w.i32(joints);
    strings(w, "trajectory.joint_names", &t.joint_names)?;
    w.f64(t.dt);
    if t.joint_names.is_empty() && !t.positions.is_empty() {
        return Err(w.error(format!(
            "trajectory has {} steps but no joint names",
            t.positions.len()
        )));
    }
    w.i32(w.count("trajectory.positions", t.positions.len())?);
    for (i, row) in t.positions.iter().enumerate() {
        if row.len() != t.joint_names.len() {
            return Err(w.error(format!(
                "trajectory.positions[{i}] has {} values but there are {} joint names",
                row.len(),
                t.joint_names.len()
            )));
        }
        w.f64s(row);
    }
    w.f64(o.timings.planning_s);
    w.f64(o.timings.execution_s);
    Ok(())
}

fn read_execute_result(r: &mut Reader) -> Result<Message, TransportError> {
    let header = read_header(r)?;
    let success = r.bool("success")?;
    let has_failure = r.bool("has_failure")?;
    let stage = r.string("failure_stage")?;
    let reason = r.string("failure_reason")?;
    let failure = if has_failure {
        let stage = FailureStage::ALL
            .into_iter()
            .find(|s| s.as_str() == stage)
            .ok_or_else(|| {
                r.error(format!(
                    "failure_stage `{stage}` is none of grasp, transfer, place, planning, other"
                ))
            })?;
        Some(Failure { stage, reason })
    } else {
        None
    };
    let has_trajectory = r.bool("has_trajectory")?;
    let joints = r.count("trajectory.num_joints", 5)?;
    let joint_names = read_strings(r, "trajectory.joint_names", joints)?;
    let dt = r.f64()?;
    let steps = r.count("trajectory.num_steps", joints * 8)?;
    if joints == 0 && steps > 0 {
        return Err(r.error(format!("trajectory has {steps} steps but no joints")));
    }
    let mut positions = Vec::with_capacity(steps);
    for _ in 0..steps {
        positions.push(r.f64s(joints)?);
    }
    let planning_s = r.f64()?;
    let execution_s = r.f64()?;
    Ok(Message::ExecuteResult(ExecuteResult {
        header,
        outcome: ExecuteOutcome {
            success,
            failure,
            trajectory: has_trajectory.then_some(JointTrajectory {
                joint_names,
                dt,
                positions,
            }),
            timings: ExecutionTimings {
                planning_s,
                execution_s,
            },
        },
    }))
}
