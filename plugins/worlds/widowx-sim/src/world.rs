//! The `widowx-sim` world: the simulated WidowX 250s on a Bridge task,
//! behind the [`World`] trait.
//!
//! It gives observations (RGB, depth, camera, robot state with the tool
//! pose, the instruction and the task's source and goal descriptions) and
//! applies commands; it makes no decision. Commands:
//! - `joint_trajectory`: the arm follows the rows, linearly interpolated to
//!   the physics rate (the arm is kinematic, so it tracks exactly);
//! - `gripper`: the fingers open or close (force-limited when closing) and
//!   the world waits for them to settle;
//! - `end_effector_deltas`: per row, the tool pose moves by the delta
//!   (translation in the robot frame, extrinsic roll/pitch/yaw), solved by
//!   damped-least-squares IK from the current joints, over `1 / rate_hz`
//!   seconds; the gripper is binarized at 0.5, as SimplerEnv's wrappers do;
//! - `joint_velocities`: integrated at the physics rate, gripper binarized.
//!
//! What the simulator knows beyond a robot's sensors (object poses, the id
//! buffer) stays here: it feeds [`World::evaluate`] and the training labels.
//! Two aids leave it only when asked for by name: `collision_boxes` (the
//! simulator's obstacle boxes, for `[executor] collision = "simulator"`) and,
//! with config `grasp_hint = "simulator"`, a ground-truth grasp for debugging.

use std::collections::BTreeMap;

use glam::{DQuat, DVec3};
use pvla_execution::{BuiltinWorld, ExecutionError, FromConfig, World};
use pvla_interface::{
    ApplyReport, Command, CommandKind, DepthImage, EpisodeSpec, Evaluation, Failure, FailureStage,
    GraspPose, GraspSource, GripperAction, JointTrajectory, Observation, Pose, RgbImage,
    RobotState, SceneBox, WorldDescription,
};
use pvla_motion::{IkOptions, IkOutcome, IkTarget, RobotModel};

use crate::SimError;
use crate::camera::simpler_camera;
use crate::episode::{Episode, GOAL, SOURCE};
use crate::physics::GripperCommand;
use crate::render::Lighting;
use crate::tasks::{Assignment, CONTROL_HZ, PHYSICS_HZ, Suite, SuiteTask, Task};
use pvla_geometry::PosedCamera;

/// World name in the built-in registry.
pub const NAME: &str = "widowx-sim";
/// Physics steps the world waits for the fingers after a gripper command.
const CLOSE_STEPS: usize = 240;
const OPEN_STEPS: usize = 150;
/// How far (rad) a trajectory's first row may be from the arm's joints.
const TRAJECTORY_START_TOLERANCE: f64 = 0.05;
/// Height (m) the source must rise above its start to count as lifted.
const LIFTED_HEIGHT: f64 = 0.02;

/// Settings from the pipeline's `[world] config` table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Observation image size.
    pub width: u32,
    pub height: u32,
    /// Offer the ground-truth grasp (`grasp_hint = "simulator"`): a
    /// debugging aid, off by default.
    pub grasp_hint: bool,
}

impl Default for SimConfig {
    fn default() -> SimConfig {
        SimConfig {
            width: 640,
            height: 480,
            grasp_hint: false,
        }
    }
}

impl SimConfig {
    /// Parse `{"width": W, "height": H, "grasp_hint": "simulator" | "none"}`;
    /// every key optional (640x480, no hint).
    pub fn from_json(config: &serde_json::Value) -> Result<SimConfig, ExecutionError> {
        let mut out = SimConfig::default();
        let table = match config {
            serde_json::Value::Null => return Ok(out),
            serde_json::Value::Object(t) => t,
            other => {
                return Err(ExecutionError::InvalidConfig(format!(
                    "widowx-sim config must be a table, got {other}"
                )));
            }
        };
        for (key, value) in table {
            match key.as_str() {
                "width" | "height" => {
                    let v = value
                        .as_u64()
                        .and_then(|v| u32::try_from(v).ok())
                        .ok_or_else(|| {
                            ExecutionError::InvalidConfig(format!(
                                "widowx-sim config `{key}` must be a positive integer, got {value}"
                            ))
                        })?;
                    if key == "width" {
                        out.width = v;
                    } else {
                        out.height = v;
                    }
                }
                "grasp_hint" => {
                    out.grasp_hint = match value.as_str() {
                        Some("simulator") => true,
                        Some("none") => false,
                        _ => {
                            return Err(ExecutionError::InvalidConfig(format!(
                                "widowx-sim config `grasp_hint` must be \"simulator\" or \"none\", got {value}"
                            )));
                        }
                    }
                }
                _ => {
                    return Err(ExecutionError::InvalidConfig(format!(
                        "unknown key `{key}` in widowx-sim config (known: width, height, grasp_hint)"
                    )));
                }
            }
        }
        simpler_camera(out.width, out.height)
            .map_err(|e| ExecutionError::InvalidConfig(e.to_string()))?;
        Ok(out)
    }
}

/// The simulator as a world.
pub struct WidowXWorld {
    config: SimConfig,
    camera: PosedCamera,
    robot: RobotModel,
    episode: Option<Running>,
}

/// An episode with what the world tracks for its evaluation.
struct Running {
    episode: Episode,
    /// Both fingers held the source at some control step.
    grasped: bool,
    /// The source's height at the start.
    start_z: f64,
}

impl WidowXWorld {
    pub fn new(config: SimConfig) -> Result<WidowXWorld, SimError> {
        Ok(WidowXWorld {
            camera: simpler_camera(config.width, config.height)?,
            config,
            robot: RobotModel::wx250s(),
            episode: None,
        })
    }

    /// The running episode, if `reset` was called: for the world's own
    /// tools (the oracle's ground-truth targets, dataset labels), never for
    /// an executor.
    pub fn episode(&self) -> Option<&Episode> {
        self.episode.as_ref().map(|r| &r.episode)
    }

    pub fn camera(&self) -> &PosedCamera {
        &self.camera
    }

    /// Set up an episode directly from a task and layout choice.
    pub fn start(&mut self, spec: &EpisodeSpec) -> Result<Observation, SimError> {
        let (assignment, layout) =
            SuiteTask::from_key(&spec.task)?.episode(spec.episode, spec.seed)?;
        self.start_with(assignment, layout)
    }

    /// Set up an episode of `assignment` with an explicit layout.
    pub fn start_with(
        &mut self,
        assignment: Assignment,
        layout: crate::tasks::Layout,
    ) -> Result<Observation, SimError> {
        let episode = Episode::new(assignment, layout)?;
        let start_z = episode.world.object_pose(SOURCE).1.z;
        self.episode = Some(Running {
            episode,
            grasped: false,
            start_z,
        });
        self.observation()
    }

    fn running(&mut self) -> Result<&mut Running, SimError> {
        self.episode
            .as_mut()
            .ok_or_else(|| SimError::InvalidArgument("no episode: call reset first".into()))
    }

    /// What the robot sees now.
    pub fn observation(&mut self) -> Result<Observation, SimError> {
        let camera = self.camera;
        let robot = self.robot_state()?;
        let running = self.running()?;
        Ok(observe(&running.episode, &camera, robot))
    }

    /// Joint state plus the tool pose.
    fn robot_state(&mut self) -> Result<RobotState, SimError> {
        let model = self.robot.clone();
        let running = self.running()?;
        let mut state = running.episode.robot_state();
        let pose = model
            .end_effector_pose(running.episode.q())
            .map_err(|e| SimError::InvalidArgument(format!("forward kinematics: {e}")))?;
        let q = pose.orientation;
        state.end_effector = Some(Pose {
            position: pose.position.to_array(),
            orientation_xyzw: [q.x, q.y, q.z, q.w],
        });
        Ok(state)
    }

    /// Advance one physics step, to `q` when given; `false` once the step
    /// limit is reached.
    fn physics_step(&mut self, q: Option<&[f64]>) -> Result<bool, SimError> {
        let running = self.running()?;
        if running.episode.finished() {
            return Ok(false);
        }
        let before = running.episode.control_steps();
        match q {
            Some(q) => running.episode.step_to(q)?,
            None => running.episode.step(),
        }
        if running.episode.control_steps() != before && running.episode.source_grasped() {
            running.grasped = true;
        }
        Ok(true)
    }

    fn wait(&mut self, steps: usize) -> Result<(), SimError> {
        for _ in 0..steps {
            if !self.physics_step(None)? {
                break;
            }
        }
        Ok(())
    }

    /// Move the arm linearly in joint space from where it is to `goal` over
    /// `steps` physics steps.
    fn move_joints(&mut self, goal: &[f64], steps: usize) -> Result<(), SimError> {
        let start = self.running()?.episode.q().to_vec();
        let mut q = start.clone();
        for k in 1..=steps.max(1) {
            let s = k as f64 / steps.max(1) as f64;
            for (j, v) in q.iter_mut().enumerate() {
                *v = start[j] + (goal[j] - start[j]) * s;
            }
            if !self.physics_step(Some(&q))? {
                break;
            }
        }
        Ok(())
    }

    fn set_gripper(&mut self, open: bool) -> Result<(), SimError> {
        let command = if open {
            GripperCommand::Open
        } else {
            GripperCommand::Close
        };
        let running = self.running()?;
        if running.episode.gripper() != command {
            running.episode.set_gripper(command);
        }
        Ok(())
    }

    fn apply_trajectory(&mut self, t: &JointTrajectory) -> Result<(), ExecutionError> {
        let names = self.robot.joint_names();
        if t.joint_names != names {
            return Err(ExecutionError::InvalidRequest(format!(
                "joint_trajectory joints {:?} are not the arm's {:?}",
                t.joint_names, names
            )));
        }
        if let Some(row) = t
            .positions
            .iter()
            .position(|r| self.robot.limit_violation(r, 1e-6).is_some())
        {
            return Err(ExecutionError::InvalidRequest(format!(
                "joint_trajectory row {row} {:?} is outside the wx250s joint limits",
                t.positions[row]
            )));
        }
        let q = self.running().map_err(internal)?.episode.q().to_vec();
        let first = &t.positions[0];
        let off = first
            .iter()
            .zip(&q)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        if off > TRAJECTORY_START_TOLERANCE {
            return Err(ExecutionError::InvalidRequest(format!(
                "joint_trajectory starts at {first:?}, {off:.3} rad from the arm's joints {q:?} (tolerance {TRAJECTORY_START_TOLERANCE})"
            )));
        }
        let per_row = ((t.dt * PHYSICS_HZ).round() as usize).max(1);
        for row in &t.positions[1..] {
            self.move_joints(row, per_row).map_err(internal)?;
        }
        Ok(())
    }

    fn apply_deltas(&mut self, rate_hz: f64, actions: &[[f64; 7]]) -> Result<(), ExecutionError> {
        let steps = ((PHYSICS_HZ / rate_hz).round() as usize).max(1);
        let options = IkOptions {
            restarts: 1,
            max_iterations: 60,
            ..IkOptions::default()
        };
        for a in actions {
            self.set_gripper(a[6] >= 0.5).map_err(internal)?;
            let q = self.running().map_err(internal)?.episode.q().to_vec();
            let pose = self
                .robot
                .end_effector_pose(&q)
                .map_err(|e| internal(SimError::InvalidArgument(e.to_string())))?;
            let rotation = DQuat::from_rotation_z(a[5])
                * DQuat::from_rotation_y(a[4])
                * DQuat::from_rotation_x(a[3]);
            let target = IkTarget::pose(pvla_motion::Pose::new(
                pose.position + DVec3::new(a[0], a[1], a[2]),
                (rotation * pose.orientation).normalize(),
            ));
            let goal = match pvla_motion::ik::solve(&self.robot, &target, &q, &[], &options) {
                Ok(IkOutcome::Solved(s)) => s.q,
                // Out of reach: the controller holds the arm, as a real
                // end-effector controller saturates.
                Ok(IkOutcome::Failed(_)) | Err(_) => q.clone(),
            };
            self.move_joints(&goal, steps).map_err(internal)?;
        }
        Ok(())
    }

    fn apply_velocities(
        &mut self,
        rate_hz: f64,
        joint_names: &[String],
        velocities: &[Vec<f64>],
        gripper: &[f64],
    ) -> Result<(), ExecutionError> {
        let names = self.robot.joint_names();
        if joint_names != names.as_slice() {
            return Err(ExecutionError::InvalidRequest(format!(
                "joint_velocities joints {joint_names:?} are not the arm's {names:?}"
            )));
        }
        let steps = ((PHYSICS_HZ / rate_hz).round() as usize).max(1);
        let dt = 1.0 / PHYSICS_HZ;
        for (v, g) in velocities.iter().zip(gripper) {
            self.set_gripper(*g >= 0.5).map_err(internal)?;
            for _ in 0..steps {
                let mut q = self.running().map_err(internal)?.episode.q().to_vec();
                for (qj, vj) in q.iter_mut().zip(v) {
                    *qj += vj * dt;
                }
                self.robot.clamp(&mut q);
                if !self.physics_step(Some(&q)).map_err(internal)? {
                    return Ok(());
                }
            }
        }
        Ok(())
    }

    /// The ground-truth grasp of the object box under `pick` (debugging aid).
    fn simulator_grasp(&mut self, pick: DVec3) -> Result<GraspPose, ExecutionError> {
        let running = self.running().map_err(internal)?;
        let scene = running.episode.scene_boxes();
        let support = scene_box_under(&scene, pick).ok_or_else(|| {
            ExecutionError::InvalidRequest(format!(
                "widowx-sim grasp hint: no object box under the pick point {:?}",
                pick.to_array()
            ))
        })?;
        let yaw = grasp_yaw(&support, pick);
        let closing = DVec3::new(-yaw.sin(), yaw.cos(), 0.0);
        let off_centre = (pick - DVec3::from_array(support.center)).dot(closing);
        let pinch = pick - closing * off_centre;
        let bottom = box_bottom(&support).max(0.0);
        let top = support.center[2] * 2.0 - bottom;
        let grasp_z = (support.center[2] - 0.005).max(0.002);
        let q = DQuat::from_array(support.orientation_xyzw).normalize();
        let h = DVec3::from_array(support.half_extents);
        let width = 2.0
            * ((q * DVec3::X).dot(closing).abs() * h.x + (q * DVec3::Y).dot(closing).abs() * h.y);
        Ok(GraspPose {
            position: [pinch.x, pinch.y, grasp_z],
            closing_axis: closing.to_array(),
            yaw,
            object_width_m: width,
            opening_m: (width + 0.01).min(0.052),
            support_z: bottom,
            surface_z: top,
            source: GraspSource::Simulator,
            object_centre: None,
        })
    }
}

fn internal(e: SimError) -> ExecutionError {
    match e {
        SimError::UnknownTask { .. } | SimError::EpisodeOutOfRange { .. } => {
            ExecutionError::InvalidRequest(e.to_string())
        }
        SimError::InvalidArgument(m) if m.starts_with("no episode") => {
            ExecutionError::InvalidRequest(format!("widowx-sim: {m}"))
        }
        other => ExecutionError::Internal {
            executor: NAME.into(),
            message: other.to_string(),
        },
    }
}

/// The observation of an episode as it is now.
pub fn observe(episode: &Episode, camera: &PosedCamera, robot: RobotState) -> Observation {
    let frame = episode.render(camera, &Lighting::default());
    let mut fields = BTreeMap::new();
    fields.insert(
        "source".to_string(),
        episode.world.objects[SOURCE].model.description.clone(),
    );
    fields.insert(
        "goal".to_string(),
        episode.world.objects[GOAL].model.description.clone(),
    );
    Observation {
        rgb: RgbImage {
            width: frame.width,
            height: frame.height,
            data: frame.rgb,
        },
        depth: Some(DepthImage {
            width: frame.width,
            height: frame.height,
            data: frame.depth,
        }),
        camera: camera.to_model(),
        robot,
        instruction: episode.assignment.instruction.clone(),
        fields,
    }
}

impl World for WidowXWorld {
    fn describe(&self) -> WorldDescription {
        let mut capabilities = vec!["collision_boxes".to_string(), "simulated".to_string()];
        if self.config.grasp_hint {
            capabilities.push("grasp_hint".into());
        }
        WorldDescription {
            name: NAME.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            tasks: SuiteTask::all().into_iter().map(SuiteTask::key).collect(),
            suites: [
                ("canonical", Suite::Canonical),
                ("instructed", Suite::Instructed),
            ]
            .into_iter()
            .map(|(name, suite)| {
                let keys = Task::ALL
                    .into_iter()
                    .map(|task| SuiteTask { task, suite }.key())
                    .collect();
                (name.to_string(), keys)
            })
            .collect(),
            commands: CommandKind::ALL.to_vec(),
            robot: "wx250s".into(),
            joint_names: self.robot.joint_names(),
            control_hz: CONTROL_HZ,
            camera: self.camera.to_model(),
            capabilities,
        }
    }

    fn reset(&mut self, spec: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        self.start(spec).map_err(internal)
    }

    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        self.observation().map_err(internal)
    }

    fn apply(&mut self, command: &Command) -> Result<ApplyReport, ExecutionError> {
        command
            .validate()
            .map_err(|e| ExecutionError::InvalidRequest(e.to_string()))?;
        if self.running().map_err(internal)?.episode.finished() {
            return Err(ExecutionError::InvalidRequest(
                "widowx-sim: the episode's step limit is reached; evaluate it".into(),
            ));
        }
        match command {
            Command::JointTrajectory(t) => self.apply_trajectory(t)?,
            Command::Gripper(g) => {
                if let Some(w) = g.opening_m {
                    return Err(ExecutionError::InvalidRequest(format!(
                        "widowx-sim: the gripper opens fully; it cannot open to {w} m (opening_m)"
                    )));
                }
                let open = g.action == GripperAction::Open;
                self.set_gripper(open).map_err(internal)?;
                self.wait(if open { OPEN_STEPS } else { CLOSE_STEPS })
                    .map_err(internal)?;
            }
            Command::EndEffectorDeltas(d) => self.apply_deltas(d.rate_hz, &d.actions)?,
            Command::JointVelocities(v) => {
                self.apply_velocities(v.rate_hz, &v.joint_names, &v.velocities, &v.gripper)?
            }
        }
        let robot = self.robot_state().map_err(internal)?;
        let episode = &self.running().map_err(internal)?.episode;
        Ok(ApplyReport {
            robot,
            time_s: episode.world.steps() as f64 / PHYSICS_HZ,
            episode_over: episode.finished(),
        })
    }

    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        // SimplerEnv judges at the end of the episode: the clock runs out
        // with the arm where the executor left it.
        while self.physics_step(None).map_err(internal)? {}
        let running = self.running().map_err(internal)?;
        let flags = running.episode.flags();
        let lifted = running
            .episode
            .source_track()
            .iter()
            .any(|p| p.z > running.start_z + LIFTED_HEIGHT);
        let mut facts = BTreeMap::new();
        facts.insert("grasped".to_string(), running.grasped);
        facts.insert("lifted".to_string(), lifted);
        facts.insert("xy_on_target".to_string(), flags.xy_flag);
        facts.insert("z_on_target".to_string(), flags.z_flag);
        facts.insert("contact_ok".to_string(), flags.contact_flag);
        let failure = (!flags.success).then(|| {
            if !running.grasped && !lifted {
                Failure {
                    stage: FailureStage::Grasp,
                    reason: "the source was never held by both fingers".into(),
                }
            } else if !flags.xy_flag {
                Failure {
                    stage: FailureStage::Transfer,
                    reason: "the source did not end over the target".into(),
                }
            } else {
                Failure {
                    stage: FailureStage::Place,
                    reason: format!(
                        "source over the target but not placed (z {}, contact {})",
                        flags.z_flag, flags.contact_flag
                    ),
                }
            }
        });
        Ok(Evaluation {
            success: flags.success,
            failure,
            facts,
            time_s: running.episode.world.steps() as f64 / PHYSICS_HZ,
        })
    }

    fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutionError> {
        Ok(self.running().map_err(internal)?.episode.scene_boxes())
    }

    fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutionError> {
        if !self.config.grasp_hint {
            return Err(ExecutionError::NotOffered {
                world: NAME.into(),
                what: "grasp_hint (set grasp_hint = \"simulator\" in the world's config)",
            });
        }
        self.simulator_grasp(DVec3::from_array(pick))
    }
}

/// The box (not the table) whose footprint contains the pick point's xy,
/// nearest in height to it.
fn scene_box_under(scene: &[SceneBox], p: DVec3) -> Option<SceneBox> {
    scene
        .iter()
        .filter(|b| b.name != "table")
        .filter(|b| {
            let q = DQuat::from_array(b.orientation_xyzw).normalize();
            let local = q.inverse() * (p - DVec3::from_array(b.center));
            local.x.abs() <= b.half_extents[0] + 0.005 && local.y.abs() <= b.half_extents[1] + 0.005
        })
        .min_by(|a, b| {
            let top = |b: &SceneBox| (b.center[2] + b.half_extents[2] - p.z).abs();
            top(a).total_cmp(&top(b))
        })
        .cloned()
}

fn box_bottom(b: &SceneBox) -> f64 {
    let q = DQuat::from_array(b.orientation_xyzw).normalize();
    let h = DVec3::from_array(b.half_extents);
    let reach =
        (q * DVec3::X).z.abs() * h.x + (q * DVec3::Y).z.abs() * h.y + (q * DVec3::Z).z.abs() * h.z;
    b.center[2] - reach
}

/// Close across the narrower horizontal side of the box, in (-pi/2, pi/2].
fn grasp_yaw(b: &SceneBox, _pick: DVec3) -> f64 {
    let q = DQuat::from_array(b.orientation_xyzw).normalize();
    let axis = if b.half_extents[0] < b.half_extents[1] {
        q * DVec3::X
    } else {
        q * DVec3::Y
    };
    // Closing axis y = (-sin yaw, cos yaw).
    let yaw = (-axis.x).atan2(axis.y);
    let half_turn = std::f64::consts::PI;
    let mut y = (yaw + half_turn).rem_euclid(2.0 * half_turn) - half_turn;
    if y <= -half_turn / 2.0 {
        y += half_turn;
    } else if y > half_turn / 2.0 {
        y -= half_turn;
    }
    y
}

fn create(config: &serde_json::Value) -> Result<Box<dyn World>, ExecutionError> {
    Ok(Box::new(WidowXWorld::from_config(config)?))
}

inventory::submit!(BuiltinWorld { name: NAME, create });

/// The plugin build (`libpvla_widowx_sim.so`) takes the same config table as
/// the built-in world.
impl FromConfig for WidowXWorld {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutionError> {
        WidowXWorld::new(SimConfig::from_json(config)?).map_err(internal)
    }
}

// The cdylib of this crate is a C ABI world plugin: a pipeline can load the
// simulator from `libpvla_widowx_sim.so` as it loads a third-party one.
// Behind the `plugin` feature so that the rlib linked into other binaries
// does not carry the exported symbols (see Cargo.toml).
#[cfg(feature = "plugin")]
pvla_plugin_sdk::export_world!(WidowXWorld);
