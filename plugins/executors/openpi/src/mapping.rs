//! What the `openpi` executor sends and how it reads the reply, declared in
//! the pipeline's `[executor.config]` table: a `preset` gives every key, any
//! key given beside it overrides the preset's.
//!
//! | key | meaning |
//! | --- | --- |
//! | `preset` | `pi05_droid`, `pi05_libero` or `widowx` (required) |
//! | `uri` | the server, `ws://host:port` (default `ws://127.0.0.1:8000`) |
//! | `api_key` | sent as `Authorization: Api-Key <key>` |
//! | `timeout_ms`, `connect_timeout_ms` | per-call reply timeout (30 000), connect and handshake (5 000) |
//! | `prompt` | template over the observation: `{instruction}` and any task field (`{source}`, `{goal}`) |
//! | `image_size` | side of the square images sent (224, resized with padding) |
//! | `images` | table: observation key -> `"camera"` (the world's camera) or `"black"` (a camera the world lacks) |
//! | `state` | table: observation key -> list of `joints`, `gripper`, `gripper_qpos`, `ee_position`, `ee_axis_angle`, `ee_euler`, `ee_quaternion` (sent as float64) |
//! | `action_space` | `joint_velocities` (arm joint velocities + gripper) or `ee_deltas` (6 end-effector deltas + gripper) |
//! | `arm_joints` | how many leading joints of the robot state are the arm's (joint velocities go to them) |
//! | `rotation` | `euler_xyz` or `axis_angle`: how an `ee_deltas` row holds its rotation |
//! | `translation_scale`, `rotation_scale` | action units to metres and radians |
//! | `gripper_open`, `gripper_closed` | the action's gripper value when open and closed (mapped linearly to the world's 1 open / 0 closed) |
//! | `binarize_gripper` | snap the gripper to open/closed at the midpoint |
//! | `open_loop_horizon` | actions of each chunk executed before the next query |
//! | `control_hz` | rate of the executed actions |
//! | `guidance` | `none`, `overlay` or `handoff` (see the crate README) |
//! | `handoff` | with `guidance = "handoff"`: table of `approach_height_m`, `carry_velocity_scale`, `carry_cartesian_speed`, `lift_m`, `policy_calls`, `grasp_prompt`, `place_prompt` (see `src/handoff.rs`) |

use std::collections::BTreeMap;

use glam::{DQuat, EulerRot};
use pvla_execution::ExecutionError;
use pvla_interface::{
    Command, EndEffectorDeltas, Failure, FailureStage, JointVelocities, Observation, RobotState,
    SlotTarget,
};
use serde_json::{Value as Json, json};

use crate::codec::{NdArray, Value};
use crate::handoff::HandoffConfig;
use crate::images;

/// Executor name in the built-in registry.
pub const NAME: &str = "openpi";

/// Where an image key's picture comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageSource {
    /// The world's camera.
    Camera,
    /// A black picture: a camera the policy expects and the world lacks
    /// (the WidowX world has no wrist camera).
    Black,
}

/// One piece of the robot state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatePart {
    /// The arm's joint positions (`arm_joints` of them).
    Joints,
    /// The mean of the positions after the arm's (the fingers).
    Gripper,
    /// The positions after the arm's, each.
    GripperQpos,
    EePosition,
    EeAxisAngle,
    /// Extrinsic roll, pitch, yaw about the robot frame's x, y, z.
    EeEuler,
    /// xyzw.
    EeQuaternion,
}

impl StatePart {
    fn parse(text: &str) -> Option<StatePart> {
        Some(match text {
            "joints" => StatePart::Joints,
            "gripper" => StatePart::Gripper,
            "gripper_qpos" => StatePart::GripperQpos,
            "ee_position" => StatePart::EePosition,
            "ee_axis_angle" => StatePart::EeAxisAngle,
            "ee_euler" => StatePart::EeEuler,
            "ee_quaternion" => StatePart::EeQuaternion,
            _ => return None,
        })
    }
}

/// The action space of the policy's rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionSpace {
    /// `arm_joints` joint velocities (rad/s) + gripper: pi0.5 DROID.
    JointVelocities,
    /// dx, dy, dz, 3 rotation values, gripper: LIBERO, Bridge.
    EeDeltas,
}

/// How an `ee_deltas` row holds its rotation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rotation {
    EulerXyz,
    AxisAngle,
}

/// Which typed guidance the policy gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Guidance {
    /// The policy sees the camera and the prompt only.
    None,
    /// The lifted PICK and PLACE targets are drawn into its images.
    Overlay,
    /// The planner brings the gripper to the grasp cue and the placement
    /// target; the policy does the contact between (`crate::handoff`).
    Handoff,
}

impl Guidance {
    pub fn as_str(self) -> &'static str {
        match self {
            Guidance::None => "none",
            Guidance::Overlay => "overlay",
            Guidance::Handoff => "handoff",
        }
    }
}

/// The executor's whole configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenpiConfig {
    pub preset: String,
    pub uri: String,
    pub api_key: Option<String>,
    pub timeout_ms: u64,
    pub connect_timeout_ms: u64,
    pub prompt: String,
    pub image_size: u32,
    pub images: Vec<(String, ImageSource)>,
    pub state: Vec<(String, Vec<StatePart>)>,
    pub action_space: ActionSpace,
    pub arm_joints: usize,
    pub rotation: Rotation,
    pub translation_scale: f64,
    pub rotation_scale: f64,
    pub gripper_open: f64,
    pub gripper_closed: f64,
    pub binarize_gripper: bool,
    pub open_loop_horizon: usize,
    pub control_hz: f64,
    pub guidance: Guidance,
    /// With `guidance = "handoff"`: its settings.
    pub handoff: Option<HandoffConfig>,
}

/// The presets' tables, in the config's own keys.
fn preset(name: &str) -> Option<Json> {
    Some(match name {
        // openpi's DROID example: 15 Hz, 8 of 15 actions open loop, the
        // gripper position (1 closed) binarized at 0.5.
        "pi05_droid" => json!({
            "images": {
                "observation/exterior_image_1_left": "camera",
                "observation/wrist_image_left": "black",
            },
            "state": {
                "observation/joint_position": ["joints"],
                "observation/gripper_position": ["gripper"],
            },
            "action_space": "joint_velocities",
            "arm_joints": 7,
            "rotation": "euler_xyz",
            "translation_scale": 1.0,
            "rotation_scale": 1.0,
            "gripper_open": 0.0,
            "gripper_closed": 1.0,
            "binarize_gripper": true,
            "open_loop_horizon": 8,
            "control_hz": 15.0,
        }),
        // openpi's LIBERO example: state eef position + axis-angle + the two
        // finger qpos, actions in the OSC_POSE controller's unit range
        // (0.05 m, 0.5 rad at 1), gripper -1 open / 1 closed, replan every 5
        // steps at LIBERO's 20 Hz.
        "pi05_libero" => json!({
            "images": {
                "observation/image": "camera",
                "observation/wrist_image": "black",
            },
            "state": {
                "observation/state": ["ee_position", "ee_axis_angle", "gripper_qpos"],
            },
            "action_space": "ee_deltas",
            "arm_joints": 7,
            "rotation": "axis_angle",
            "translation_scale": 0.05,
            "rotation_scale": 0.5,
            "gripper_open": -1.0,
            "gripper_closed": 1.0,
            "binarize_gripper": true,
            "open_loop_horizon": 5,
            "control_hz": 20.0,
        }),
        // The WidowX world (no upstream config exists): Bridge-style rows
        // (metres, extrinsic rpy radians, gripper 1 open / 0 closed) at the
        // world's 5 Hz, 4 actions per query; one camera; state xyz + rpy +
        // gripper as Bridge policies take it.
        "widowx" => json!({
            "images": {"observation/image": "camera"},
            "state": {"observation/state": ["ee_position", "ee_euler", "gripper"]},
            "action_space": "ee_deltas",
            "arm_joints": 6,
            "rotation": "euler_xyz",
            "translation_scale": 1.0,
            "rotation_scale": 1.0,
            "gripper_open": 1.0,
            "gripper_closed": 0.0,
            "binarize_gripper": false,
            "open_loop_horizon": 4,
            "control_hz": 5.0,
        }),
        _ => return None,
    })
}

const PRESETS: &str = "pi05_droid, pi05_libero, widowx";

const KEYS: &[&str] = &[
    "preset",
    "uri",
    "api_key",
    "timeout_ms",
    "connect_timeout_ms",
    "prompt",
    "image_size",
    "images",
    "state",
    "action_space",
    "arm_joints",
    "rotation",
    "translation_scale",
    "rotation_scale",
    "gripper_open",
    "gripper_closed",
    "binarize_gripper",
    "open_loop_horizon",
    "control_hz",
    "guidance",
    "handoff",
];

fn invalid(m: String) -> ExecutionError {
    ExecutionError::InvalidConfig(format!("{NAME} config: {m}"))
}

/// The chosen preset's keys overridden by the table's own, read by typed
/// getters whose errors name the key.
struct Merged(serde_json::Map<String, Json>);

impl Merged {
    /// The preset the table names, with the table's keys over it; unknown
    /// keys are refused.
    fn of(config: &Json) -> Result<(String, Merged), ExecutionError> {
        let table = config
            .as_object()
            .ok_or_else(|| invalid(format!("must be a table, got {config}")))?;
        if let Some(key) = table.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(invalid(format!(
                "unknown key `{key}` (known: {})",
                KEYS.join(", ")
            )));
        }
        let name = table
            .get("preset")
            .ok_or_else(|| {
                invalid(format!(
                    "`preset` is required (one of {PRESETS}); the other keys override it"
                ))
            })?
            .as_str()
            .ok_or_else(|| invalid("`preset` must be a string".into()))?;
        let Some(Json::Object(mut merged)) = preset(name) else {
            return Err(invalid(format!(
                "unknown preset `{name}` (known: {PRESETS})"
            )));
        };
        for (k, v) in table {
            merged.insert(k.clone(), v.clone());
        }
        Ok((name.to_string(), Merged(merged)))
    }

    fn get(&self, key: &str) -> Option<&Json> {
        self.0.get(key)
    }

    /// What `key` holds, for an error message.
    fn shown(&self, key: &str) -> String {
        self.get(key).map_or("nothing".into(), Json::to_string)
    }

    fn string(&self, key: &str, default: &str) -> Result<String, ExecutionError> {
        match self.get(key) {
            None => Ok(default.to_string()),
            Some(Json::String(s)) => Ok(s.clone()),
            Some(other) => Err(invalid(format!("`{key}` must be a string, got {other}"))),
        }
    }

    fn optional_string(&self, key: &str) -> Result<Option<String>, ExecutionError> {
        match self.get(key) {
            None => Ok(None),
            Some(Json::String(s)) => Ok(Some(s.clone())),
            Some(other) => Err(invalid(format!("`{key}` must be a string, got {other}"))),
        }
    }

    fn number(&self, key: &str) -> Result<f64, ExecutionError> {
        self.get(key)
            .and_then(Json::as_f64)
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                invalid(format!(
                    "`{key}` must be a finite number, got {}",
                    self.shown(key)
                ))
            })
    }

    fn count(&self, key: &str, default: u64) -> Result<u64, ExecutionError> {
        match self.get(key) {
            None => Ok(default),
            Some(v) => v
                .as_u64()
                .filter(|&n| n > 0)
                .ok_or_else(|| invalid(format!("`{key}` must be a positive integer, got {v}"))),
        }
    }

    fn boolean(&self, key: &str) -> Result<bool, ExecutionError> {
        match self.get(key) {
            Some(Json::Bool(b)) => Ok(*b),
            _ => Err(invalid(format!(
                "`{key}` must be true or false, got {}",
                self.shown(key)
            ))),
        }
    }

    /// The value named by the string at `key` (`default` when absent)
    /// among `choices`.
    fn choice<T: Copy>(
        &self,
        key: &str,
        default: &str,
        choices: &[(&str, T)],
    ) -> Result<T, ExecutionError> {
        let name = self.string(key, default)?;
        if let Some((_, value)) = choices.iter().find(|(n, _)| *n == name) {
            return Ok(*value);
        }
        let quoted: Vec<String> = choices.iter().map(|(n, _)| format!("{n:?}")).collect();
        let (last, rest) = quoted.split_last().expect("a choice of at least one");
        let listed = if rest.is_empty() {
            last.clone()
        } else {
            format!("{} or {last}", rest.join(", "))
        };
        Err(invalid(format!("`{key}` must be {listed}, got {name:?}")))
    }

    /// `images`: observation key -> where its picture comes from.
    fn images(&self) -> Result<Vec<(String, ImageSource)>, ExecutionError> {
        let t = match self.get("images") {
            Some(Json::Object(t)) if !t.is_empty() => t,
            _ => {
                return Err(invalid(format!(
                    "`images` must be a non-empty table of observation key -> \"camera\" | \"black\", got {}",
                    self.shown("images")
                )));
            }
        };
        t.iter()
            .map(|(k, v)| {
                let source = match v.as_str() {
                    Some("camera") => ImageSource::Camera,
                    Some("black") => ImageSource::Black,
                    _ => {
                        return Err(invalid(format!(
                            "`images.{k}` must be \"camera\" or \"black\", got {v}"
                        )));
                    }
                };
                Ok((k.clone(), source))
            })
            .collect()
    }

    /// `state`: observation key -> the robot state parts it concatenates.
    fn state(&self) -> Result<Vec<(String, Vec<StatePart>)>, ExecutionError> {
        let Some(Json::Object(t)) = self.get("state") else {
            return Err(invalid(format!(
                "`state` must be a table of observation key -> list of state parts, got {}",
                self.shown("state")
            )));
        };
        t.iter()
            .map(|(k, v)| {
                let parts = v
                    .as_array()
                    .filter(|a| !a.is_empty())
                    .ok_or_else(|| invalid(format!("`state.{k}` must be a non-empty list, got {v}")))?
                    .iter()
                    .map(|p| {
                        p.as_str().and_then(StatePart::parse).ok_or_else(|| {
                            invalid(format!(
                                "`state.{k}` holds {p}, not one of joints, gripper, gripper_qpos, ee_position, ee_axis_angle, ee_euler, ee_quaternion"
                            ))
                        })
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                Ok((k.clone(), parts))
            })
            .collect()
    }
}

impl OpenpiConfig {
    /// Read the `[executor.config]` table: the preset's keys, then the
    /// table's own; unknown keys and values of the wrong kind are refused,
    /// naming the key.
    pub fn from_json(config: &Json) -> Result<OpenpiConfig, ExecutionError> {
        let (preset, m) = Merged::of(config)?;
        let uri = m.string("uri", "ws://127.0.0.1:8000")?;
        crate::client::socket_addr(&uri).map_err(|e| invalid(format!("`uri`: {e}")))?;
        let guidance = m.choice(
            "guidance",
            "none",
            &[
                ("none", Guidance::None),
                ("overlay", Guidance::Overlay),
                ("handoff", Guidance::Handoff),
            ],
        )?;
        let handoff = match (guidance, m.get("handoff")) {
            (Guidance::Handoff, table) => Some(HandoffConfig::from_json(table)?),
            (_, None) => None,
            (other, Some(_)) => {
                return Err(invalid(format!(
                    "`handoff` is read only with guidance = \"handoff\", not {:?}",
                    other.as_str()
                )));
            }
        };
        let control_hz = m.number("control_hz")?;
        if control_hz <= 0.0 {
            return Err(invalid(format!(
                "`control_hz` must be positive, got {control_hz}"
            )));
        }
        let (gripper_open, gripper_closed) =
            (m.number("gripper_open")?, m.number("gripper_closed")?);
        if gripper_open == gripper_closed {
            return Err(invalid(format!(
                "`gripper_open` and `gripper_closed` are both {gripper_open}"
            )));
        }
        let image_size = m.count("image_size", 224)?;
        Ok(OpenpiConfig {
            preset,
            uri,
            api_key: m.optional_string("api_key")?,
            timeout_ms: m.count("timeout_ms", 30_000)?,
            connect_timeout_ms: m.count("connect_timeout_ms", 5_000)?,
            prompt: m.string("prompt", "{instruction}")?,
            image_size: u32::try_from(image_size)
                .map_err(|_| invalid(format!("`image_size` {image_size} is too large")))?,
            images: m.images()?,
            state: m.state()?,
            action_space: m.choice(
                "action_space",
                "",
                &[
                    ("joint_velocities", ActionSpace::JointVelocities),
                    ("ee_deltas", ActionSpace::EeDeltas),
                ],
            )?,
            arm_joints: m.count("arm_joints", 0)? as usize,
            rotation: m.choice(
                "rotation",
                "",
                &[
                    ("euler_xyz", Rotation::EulerXyz),
                    ("axis_angle", Rotation::AxisAngle),
                ],
            )?,
            translation_scale: m.number("translation_scale")?,
            rotation_scale: m.number("rotation_scale")?,
            gripper_open,
            gripper_closed,
            binarize_gripper: m.boolean("binarize_gripper")?,
            open_loop_horizon: m.count("open_loop_horizon", 0)? as usize,
            control_hz,
            guidance,
            handoff,
        })
    }

    /// Values per action row.
    pub fn action_dim(&self) -> usize {
        match self.action_space {
            ActionSpace::JointVelocities => self.arm_joints + 1,
            ActionSpace::EeDeltas => 7,
        }
    }

    fn action_layout(&self) -> String {
        match self.action_space {
            ActionSpace::JointVelocities => format!(
                "joint_velocities: {} joint velocities + gripper",
                self.arm_joints
            ),
            ActionSpace::EeDeltas => "ee_deltas: 3 translations, 3 rotations, gripper".into(),
        }
    }

    /// The prompt template `template` (`prompt`, or a handoff segment's)
    /// for `observation`: `{instruction}` and the task fields substituted;
    /// a `{name}` the observation cannot fill is an error.
    pub fn fill_prompt(
        &self,
        template: &str,
        observation: &Observation,
    ) -> Result<String, ExecutionError> {
        let mut values: BTreeMap<&str, &str> = observation
            .fields
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        values.insert("instruction", &observation.instruction);
        let mut out = String::new();
        let mut rest = template;
        while let Some(open) = rest.find('{') {
            out.push_str(&rest[..open]);
            let close = rest[open..]
                .find('}')
                .ok_or_else(|| invalid(format!("`prompt` {:?} has an unclosed `{{`", template)))?
                + open;
            let name = &rest[open + 1..close];
            let value = values.get(name).ok_or_else(|| {
                ExecutionError::InvalidRequest(format!(
                    "{NAME}: the prompt uses `{{{name}}}`, which the observation lacks (it has {})",
                    values.keys().copied().collect::<Vec<_>>().join(", ")
                ))
            })?;
            out.push_str(value);
            rest = &rest[close + 1..];
        }
        out.push_str(rest);
        Ok(out)
    }

    /// The observation frame: images (resized with padding, with the
    /// guidance marks when asked for), state vectors, the prompt of
    /// template `prompt`.
    pub fn observation_frame(
        &self,
        observation: &Observation,
        robot: &RobotState,
        targets: &[SlotTarget],
        prompt: &str,
    ) -> Result<Value, ExecutionError> {
        observation
            .rgb
            .validate()
            .map_err(|e| ExecutionError::InvalidRequest(format!("{NAME}: camera image: {e}")))?;
        let mut camera = observation.rgb.clone();
        if self.guidance == Guidance::Overlay {
            for t in targets {
                images::draw_mark(&mut camera, t.image_point, mark_colour(&t.slot));
            }
        }
        let size = self.image_size;
        let camera = images::resize_with_pad(&camera, size, size);
        let mut entries = Vec::new();
        for (key, source) in &self.images {
            let picture = match source {
                ImageSource::Camera => camera.clone(),
                ImageSource::Black => images::black(size, size),
            };
            let array = NdArray::from_u8(vec![size as usize, size as usize, 3], picture.data)
                .map_err(|e| {
                    ExecutionError::InvalidRequest(format!("{NAME}: image `{key}`: {e}"))
                })?;
            entries.push((key.clone(), Value::NdArray(array)));
        }
        for (key, parts) in &self.state {
            let mut values = Vec::new();
            for part in parts {
                values.extend(self.state_part(*part, robot, key)?);
            }
            let array = NdArray::from_f64(vec![values.len()], &values).map_err(|e| {
                ExecutionError::InvalidRequest(format!("{NAME}: state `{key}`: {e}"))
            })?;
            entries.push((key.clone(), Value::NdArray(array)));
        }
        entries.push((
            "prompt".into(),
            Value::Str(self.fill_prompt(prompt, observation)?),
        ));
        Ok(Value::map(entries))
    }

    fn state_part(
        &self,
        part: StatePart,
        robot: &RobotState,
        key: &str,
    ) -> Result<Vec<f64>, ExecutionError> {
        let n = self.arm_joints;
        let q = &robot.positions;
        let short = || {
            ExecutionError::InvalidRequest(format!(
                "{NAME}: state `{key}` needs {n} arm joints and the gripper's, the robot reports {} positions ({})",
                q.len(),
                robot.joint_names.join(", ")
            ))
        };
        let pose = || {
            robot.end_effector.ok_or_else(|| {
                ExecutionError::InvalidRequest(format!(
                    "{NAME}: state `{key}` needs the end-effector pose, which the world does not report"
                ))
            })
        };
        let rotation = |p: pvla_interface::Pose| {
            let [x, y, z, w] = p.orientation_xyzw;
            DQuat::from_xyzw(x, y, z, w).normalize()
        };
        Ok(match part {
            StatePart::Joints => q.get(..n).ok_or_else(short)?.to_vec(),
            StatePart::GripperQpos => {
                let g = q.get(n..).filter(|g| !g.is_empty()).ok_or_else(short)?;
                g.to_vec()
            }
            StatePart::Gripper => {
                let g = q.get(n..).filter(|g| !g.is_empty()).ok_or_else(short)?;
                vec![g.iter().sum::<f64>() / g.len() as f64]
            }
            StatePart::EePosition => pose()?.position.to_vec(),
            StatePart::EeAxisAngle => rotation(pose()?).to_scaled_axis().to_array().to_vec(),
            StatePart::EeEuler => {
                let (yaw, pitch, roll) = rotation(pose()?).to_euler(EulerRot::ZYX);
                vec![roll, pitch, yaw]
            }
            StatePart::EeQuaternion => pose()?.orientation_xyzw.to_vec(),
        })
    }

    /// The world command for the first `open_loop_horizon` rows of the
    /// reply's `actions`, whose shape is read from the reply; a reply the
    /// action space cannot use is a [`Failure`] naming what it held.
    pub fn command_from_reply(
        &self,
        reply: &Value,
        robot: &RobotState,
    ) -> Result<Command, Failure> {
        let fail = |reason: String| Failure {
            stage: FailureStage::Other,
            reason: format!("{NAME}: {reason}"),
        };
        let actions = match reply.get("actions") {
            Some(Value::NdArray(a)) => a,
            Some(other) => {
                return Err(fail(format!(
                    "the reply's `actions` is {}, not an array",
                    other.kind()
                )));
            }
            None => return Err(fail("the reply has no `actions`".into())),
        };
        let dim = self.action_dim();
        let shape = actions.shape();
        if shape.len() != 2 || shape[0] == 0 || shape[1] != dim {
            return Err(fail(format!(
                "the policy answered actions of shape {shape:?} ({}); action space {} needs (H, {dim}) with H >= 1",
                actions.dtype(),
                self.action_layout()
            )));
        }
        let values = actions.to_f64();
        if let Some(v) = values.iter().find(|v| !v.is_finite()) {
            return Err(fail(format!("the policy's actions hold {v}")));
        }
        let rows: Vec<&[f64]> = values
            .chunks_exact(dim)
            .take(self.open_loop_horizon)
            .collect();
        Ok(match self.action_space {
            ActionSpace::EeDeltas => Command::EndEffectorDeltas(EndEffectorDeltas {
                rate_hz: self.control_hz,
                actions: rows.iter().map(|r| self.ee_delta(r)).collect(),
            }),
            ActionSpace::JointVelocities => {
                let n = self.arm_joints;
                let names = robot.joint_names.get(..n).ok_or_else(|| {
                    fail(format!(
                        "joint velocities for {n} arm joints, the robot reports {} joints",
                        robot.joint_names.len()
                    ))
                })?;
                Command::JointVelocities(JointVelocities {
                    rate_hz: self.control_hz,
                    joint_names: names.to_vec(),
                    velocities: rows.iter().map(|r| r[..n].to_vec()).collect(),
                    gripper: rows.iter().map(|r| self.gripper(r[n])).collect(),
                })
            }
        })
    }

    fn ee_delta(&self, row: &[f64]) -> [f64; 7] {
        let t = self.translation_scale;
        let r = [row[3], row[4], row[5]].map(|v| v * self.rotation_scale);
        let [roll, pitch, yaw] = match self.rotation {
            Rotation::EulerXyz => r,
            Rotation::AxisAngle => {
                let (yaw, pitch, roll) =
                    DQuat::from_scaled_axis(glam::DVec3::from_array(r)).to_euler(EulerRot::ZYX);
                [roll, pitch, yaw]
            }
        };
        [
            row[0] * t,
            row[1] * t,
            row[2] * t,
            roll,
            pitch,
            yaw,
            self.gripper(row[6]),
        ]
    }

    /// The action's gripper value as the world's opening (1 open, 0 closed).
    fn gripper(&self, v: f64) -> f64 {
        let opening =
            ((v - self.gripper_closed) / (self.gripper_open - self.gripper_closed)).clamp(0.0, 1.0);
        if self.binarize_gripper {
            if opening >= 0.5 { 1.0 } else { 0.0 }
        } else {
            opening
        }
    }
}

/// PICK green, PLACE red, anything else blue.
fn mark_colour(slot: &str) -> [u8; 3] {
    match slot {
        "pick" => [0, 255, 0],
        "place" => [255, 0, 0],
        _ => [0, 128, 255],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(extra: Json) -> Result<OpenpiConfig, ExecutionError> {
        let mut t = json!({"preset": "widowx"});
        for (k, v) in extra.as_object().unwrap() {
            t[k] = v.clone();
        }
        OpenpiConfig::from_json(&t)
    }

    fn actions(shape: Vec<usize>, values: &[f32]) -> Value {
        Value::map([(
            "actions",
            Value::NdArray(NdArray::from_f32(shape, values).unwrap()),
        )])
    }

    fn robot(n: usize) -> RobotState {
        RobotState {
            joint_names: (0..n).map(|i| format!("j{i}")).collect(),
            positions: vec![0.0; n],
            end_effector: None,
        }
    }

    #[test]
    fn presets_load_and_bad_keys_are_named() {
        for p in ["pi05_droid", "pi05_libero", "widowx"] {
            OpenpiConfig::from_json(&json!({"preset": p})).unwrap();
        }
        for (bad, want) in [
            (json!({}), "`preset` is required"),
            (json!({"preset": "pi0"}), "unknown preset `pi0`"),
            (
                json!({"preset": "widowx", "horizon": 3}),
                "unknown key `horizon`",
            ),
            (json!({"preset": "widowx", "uri": "http://x:1"}), "`uri`"),
            (
                json!({"preset": "widowx", "guidance": "hints"}),
                "`guidance`",
            ),
            (
                json!({"preset": "widowx", "handoff": {}}),
                "`handoff` is read only with guidance = \"handoff\"",
            ),
            (
                json!({"preset": "widowx", "guidance": "handoff", "handoff": {"lift": 1}}),
                "`handoff`: unknown key `lift`",
            ),
            (
                json!({"preset": "widowx", "guidance": "handoff", "handoff": {"policy_calls": 0}}),
                "`policy_calls` must be a positive integer",
            ),
            (
                json!({"preset": "widowx", "open_loop_horizon": 0}),
                "`open_loop_horizon`",
            ),
            (
                json!({"preset": "widowx", "state": {"s": ["elbow"]}}),
                "`state.s` holds \"elbow\"",
            ),
            (
                json!({"preset": "widowx", "images": {"i": "depth"}}),
                "`images.i`",
            ),
        ] {
            let e = OpenpiConfig::from_json(&bad).unwrap_err().to_string();
            assert!(e.contains(want), "{bad}: {e}");
        }
    }

    #[test]
    fn the_chunk_shape_comes_from_the_reply_and_the_horizon_cuts_it() {
        let c = config(json!({"open_loop_horizon": 2})).unwrap();
        let rows: Vec<f32> = (0..21).map(|i| i as f32 / 100.0).collect();
        let Command::EndEffectorDeltas(d) = c
            .command_from_reply(&actions(vec![3, 7], &rows[..21]), &robot(8))
            .unwrap()
        else {
            panic!()
        };
        assert_eq!(d.actions.len(), 2);
        assert_eq!(d.rate_hz, 5.0);
        assert!((d.actions[1][0] - 0.07).abs() < 1e-6);
        // A chunk shorter than the horizon is used whole.
        let Command::EndEffectorDeltas(d) = c
            .command_from_reply(&actions(vec![1, 7], &rows[..7]), &robot(8))
            .unwrap()
        else {
            panic!()
        };
        assert_eq!(d.actions.len(), 1);
        let f = c
            .command_from_reply(&actions(vec![4, 5], &[0.0; 20]), &robot(8))
            .unwrap_err();
        assert!(
            f.reason.contains("shape [4, 5]") && f.reason.contains("(H, 7)"),
            "{f:?}"
        );
        let f = c
            .command_from_reply(&Value::map([("actions", Value::Int(1))]), &robot(8))
            .unwrap_err();
        assert!(f.reason.contains("an int"), "{f:?}");
    }

    #[test]
    fn droid_rows_become_joint_velocities_with_a_binarized_gripper() {
        let c = OpenpiConfig::from_json(&json!({"preset": "pi05_droid"})).unwrap();
        let mut rows = vec![0.1f32; 15 * 8];
        rows[7] = 0.8; // closed
        rows[15] = 0.2; // open
        let Command::JointVelocities(v) = c
            .command_from_reply(&actions(vec![15, 8], &rows), &robot(9))
            .unwrap()
        else {
            panic!()
        };
        assert_eq!(v.velocities.len(), 8);
        assert_eq!(v.joint_names.len(), 7);
        assert_eq!(&v.gripper[..2], &[0.0, 1.0]);
    }

    #[test]
    fn libero_axis_angle_is_scaled_and_turned_into_rpy() {
        let c = OpenpiConfig::from_json(&json!({"preset": "pi05_libero"})).unwrap();
        // A pure yaw of 0.5 rad (axis-angle z = 1 at scale 0.5), gripper -1 = open.
        let row = [1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0];
        let Command::EndEffectorDeltas(d) = c
            .command_from_reply(&actions(vec![1, 7], &row), &robot(9))
            .unwrap()
        else {
            panic!()
        };
        let a = d.actions[0];
        assert!(
            (a[0] - 0.05).abs() < 1e-9 && (a[5] - 0.5).abs() < 1e-9,
            "{a:?}"
        );
        assert!(a[3].abs() < 1e-9 && a[4].abs() < 1e-9);
        assert_eq!(a[6], 1.0);
    }
}
