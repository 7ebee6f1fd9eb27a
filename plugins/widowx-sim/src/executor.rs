//! The `widowx-sim` executor: PICK and PLACE targets in the robot frame become
//! a planned, simulated pick-and-place.
//!
//! Segments: approach above the pick, descend, close, lift, move above the
//! place, lower, release, retreat. Free-space moves are planned with
//! `pvla_motion::Planner::plan_to_pose` and straight vertical moves with
//! `plan_cartesian`, always against the scene's boxes at that moment; the
//! object being handled (and, when lowering, the goal) is left out of the
//! obstacles of the segments that must touch it. The grasp yaw comes from the
//! pick slot's orientation when it has one, otherwise from the scene box under
//! the pick point (close across its narrower horizontal side); the pinch is
//! centred on that box along the closing axis. After the
//! motion the episode runs to its step limit and the task's check decides.

use std::time::Instant;

use glam::{DQuat, DVec3};
use pvla_contracts::{
    ConsumedSlot, DepthImage, EpisodeSpec, EpisodeStart, ExecuteOutcome, ExecuteRequest,
    ExecutionTimings, ExecutorDescription, Failure, FailureStage, GeometryKind, JointTrajectory,
    Observation, RgbImage, Scene, SceneBox, SlotTarget,
};
use pvla_executors::{BuiltinExecutor, Executor, ExecutorError, FromConfig};
use pvla_motion::{IkTarget, MotionPlan, PlanOptions, Planner, RobotModel};
use rand::SeedableRng;

use crate::SimError;
use crate::camera::Camera;
use crate::episode::{Episode, GOAL, SOURCE, object_key};
use crate::physics::GripperCommand;
use crate::render::Lighting;
use crate::tasks::Task;

/// Executor name in the built-in registry.
pub const NAME: &str = "widowx-sim";
/// Height of the approach and transfer poses above the grasp / release pose.
const APPROACH_HEIGHT: f64 = 0.08;
/// Lift after closing.
const LIFT_HEIGHT: f64 = 0.10;
/// Gap under the held object when it is released.
const RELEASE_GAP: f64 = 0.01;
/// Lowest end-effector point above the table top.
const MIN_EE_HEIGHT: f64 = 0.002;
/// Grasp depth below the pick point when no scene box is under it.
const DEFAULT_GRASP_DEPTH: f64 = 0.02;
/// Fraction of the joint velocity limits used while carrying the object: a
/// friction grasp slips under the accelerations of a full-speed move.
const CARRY_VELOCITY_SCALE: f64 = 0.25;
/// Physics steps to wait for the fingers to close / open.
const CLOSE_STEPS: usize = 240;
const OPEN_STEPS: usize = 150;

/// A pick target after validation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PickPlace {
    pub pick: DVec3,
    /// Gripper orientation at the pick, when the request gave one.
    pub pick_orientation: Option<DQuat>,
    pub place: DVec3,
}

/// Settings from the pipeline's `[executor] config` table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Observation image size.
    pub width: u32,
    pub height: u32,
}

impl SimConfig {
    /// Parse `{"width": W, "height": H}`; both optional (default 640x480).
    pub fn from_json(config: &serde_json::Value) -> Result<SimConfig, ExecutorError> {
        let mut out = SimConfig {
            width: 640,
            height: 480,
        };
        let table = match config {
            serde_json::Value::Null => return Ok(out),
            serde_json::Value::Object(t) => t,
            other => {
                return Err(ExecutorError::InvalidConfig(format!(
                    "widowx-sim config must be a table, got {other}"
                )));
            }
        };
        for (key, value) in table {
            let slot = match key.as_str() {
                "width" => &mut out.width,
                "height" => &mut out.height,
                _ => {
                    return Err(ExecutorError::InvalidConfig(format!(
                        "unknown key `{key}` in widowx-sim config (known: width, height)"
                    )));
                }
            };
            *slot = value
                .as_u64()
                .and_then(|v| u32::try_from(v).ok())
                .ok_or_else(|| {
                    ExecutorError::InvalidConfig(format!(
                        "widowx-sim config `{key}` must be a positive integer, got {value}"
                    ))
                })?;
        }
        Camera::simpler_env()
            .scaled(out.width, out.height)
            .map_err(|e| ExecutorError::InvalidConfig(e.to_string()))?;
        Ok(out)
    }
}

/// What one pick-and-place run reports.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    pub outcome: ExecuteOutcome,
    /// Per-segment planning seconds, in order.
    pub segment_planning_s: Vec<f64>,
}

/// The simulator as an executor.
pub struct WidowXSim {
    camera: Camera,
    planner: Planner,
    /// The same planner, slower, for moves with the object in the gripper.
    carry_planner: Planner,
    episode: Option<Episode>,
}

impl WidowXSim {
    pub fn new(config: SimConfig) -> Result<WidowXSim, SimError> {
        let planner = Planner::new(RobotModel::wx250s(), PlanOptions::default())
            .map_err(|e| SimError::InvalidArgument(format!("planner: {e}")))?;
        let carry_planner = Planner::new(
            RobotModel::wx250s(),
            PlanOptions {
                velocity_scale: CARRY_VELOCITY_SCALE,
                cartesian_speed: 0.06,
                ..PlanOptions::default()
            },
        )
        .map_err(|e| SimError::InvalidArgument(format!("planner: {e}")))?;
        Ok(WidowXSim {
            carry_planner,
            camera: Camera::simpler_env().scaled(config.width, config.height)?,
            planner,
            episode: None,
        })
    }

    /// The running episode, if `reset` was called.
    pub fn episode(&self) -> Option<&Episode> {
        self.episode.as_ref()
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Set up an episode directly from a task and layout choice.
    pub fn start(&mut self, spec: &EpisodeSpec) -> Result<Observation, SimError> {
        let task = Task::from_key(&spec.task)?;
        let layout = match spec.seed {
            Some(seed) => task.random_layout(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed), 0),
            None => task.canonical_layout(spec.episode)?,
        };
        self.start_with(task, layout)
    }

    /// Set up an episode of `task` with an explicit layout.
    pub fn start_with(
        &mut self,
        task: Task,
        layout: crate::tasks::Layout,
    ) -> Result<Observation, SimError> {
        let episode = Episode::new(task, layout)?;
        let observation = observe(&episode, &self.camera);
        self.episode = Some(episode);
        Ok(observation)
    }

    /// Run a validated pick-and-place in the current episode.
    pub fn run(&mut self, targets: &PickPlace) -> Result<RunReport, SimError> {
        let episode = self
            .episode
            .as_mut()
            .ok_or_else(|| SimError::InvalidArgument("execute called before reset".into()))?;
        let mut run = Run {
            episode,
            planner: &mut self.planner,
            carry_planner: &mut self.carry_planner,
            planning: Vec::new(),
            trajectory: Vec::new(),
            started: Instant::now(),
        };
        let failure = run.pick_and_place(targets)?;
        let execution_s = run.started.elapsed().as_secs_f64() - run.planning.iter().sum::<f64>();
        let Run {
            episode,
            planning,
            trajectory,
            ..
        } = run;
        // Success is read at the end of the episode.
        while !episode.finished() {
            episode.step();
        }
        let flags = episode.flags();
        let failure = match failure {
            Some(f) => Some(f),
            None if !flags.success => Some(Failure {
                stage: FailureStage::Place,
                reason: format!(
                    "source not on target at the end (xy {}, z {}, contact {})",
                    flags.xy_flag, flags.z_flag, flags.contact_flag
                ),
            }),
            None => None,
        };
        let outcome = ExecuteOutcome {
            success: flags.success,
            failure: if flags.success { None } else { failure },
            trajectory: Some(JointTrajectory {
                joint_names: episode.robot.joint_names(),
                dt: 1.0 / crate::tasks::PHYSICS_HZ * PLAN_ROW_STRIDE as f64,
                positions: trajectory,
            }),
            timings: ExecutionTimings {
                planning_s: planning.iter().sum(),
                execution_s,
            },
        };
        Ok(RunReport {
            outcome,
            segment_planning_s: planning,
        })
    }
}

/// Every this many physics steps one row goes into the reported trajectory.
const PLAN_ROW_STRIDE: usize = 10;

/// The first observation of an episode.
pub fn observe(episode: &Episode, camera: &Camera) -> Observation {
    let frame = episode.render(camera, &Lighting::default());
    let mut fields = std::collections::BTreeMap::new();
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
        camera: camera.model(),
        robot: episode.robot_state(),
        instruction: episode.task.instruction().to_string(),
        fields,
    }
}

/// One pick-and-place in progress.
struct Run<'a> {
    episode: &'a mut Episode,
    planner: &'a mut Planner,
    carry_planner: &'a mut Planner,
    planning: Vec<f64>,
    trajectory: Vec<Vec<f64>>,
    started: Instant,
}

enum Segment {
    Free,
    Straight,
    /// Free-space move carrying the object.
    CarryFree,
    /// Straight move carrying the object.
    CarryStraight,
}

impl Run<'_> {
    /// The motion; `Some(failure)` when a stage failed before the end.
    fn pick_and_place(&mut self, t: &PickPlace) -> Result<Option<Failure>, SimError> {
        let scene = self.episode.scene_boxes();
        let support = scene_box_under(&scene, t.pick);
        let yaw = match t.pick_orientation {
            Some(q) => yaw_of(q),
            None => grasp_yaw(support.as_ref(), t.pick),
        };
        let grasp_z = match &support {
            Some(b) => (b.center[2] - 0.005).max(MIN_EE_HEIGHT),
            None => (t.pick.z - DEFAULT_GRASP_DEPTH).max(MIN_EE_HEIGHT),
        };
        let pinch = centred_pinch(support.as_ref(), t.pick, yaw);
        // How far the end effector sits above the held object's bottom.
        let held_bottom = support.as_ref().map_or(0.0, box_bottom).max(0.0);
        let held_offset = grasp_z - held_bottom;
        let release_z = (t.place.z + held_offset + RELEASE_GAP).max(MIN_EE_HEIGHT);
        let source_key = format!("{}/", object_key(&self.episode.world.objects[SOURCE].model));
        let goal_key = format!("{}/", object_key(&self.episode.world.objects[GOAL].model));
        let target = |xy: DVec3, z: f64| IkTarget::top_down_yaw(DVec3::new(xy.x, xy.y, z), yaw);

        if let Some(f) = self.move_to(
            "approach",
            &Segment::Free,
            &target(pinch, grasp_z + APPROACH_HEIGHT),
            &[],
        )? {
            return Ok(Some(f));
        }
        if let Some(f) = self.move_to(
            "descend",
            &Segment::Straight,
            &target(pinch, grasp_z),
            &[&source_key],
        )? {
            return Ok(Some(f));
        }
        self.episode.set_gripper(GripperCommand::Close);
        if let Some(f) = self.wait("close", CLOSE_STEPS) {
            return Ok(Some(f));
        }
        if let Some(f) = self.move_to(
            "lift",
            &Segment::CarryStraight,
            &target(pinch, grasp_z + LIFT_HEIGHT),
            &[&source_key],
        )? {
            return Ok(Some(f));
        }
        if !self.episode.source_grasped() {
            return Ok(Some(Failure {
                stage: FailureStage::Grasp,
                reason: "the fingers do not hold the source after lifting".into(),
            }));
        }
        let above_place = target(t.place, release_z + APPROACH_HEIGHT);
        if let Some(f) = self.move_to(
            "transfer",
            &Segment::CarryFree,
            &above_place,
            &[&source_key],
        )? {
            return Ok(Some(f));
        }
        if let Some(f) = self.move_to(
            "lower",
            &Segment::CarryStraight,
            &target(t.place, release_z),
            &[&source_key, &goal_key],
        )? {
            return Ok(Some(f));
        }
        if !self.episode.source_grasped() {
            return Ok(Some(Failure {
                stage: FailureStage::Transfer,
                reason: "the source was lost on the way to the place".into(),
            }));
        }
        self.episode.set_gripper(GripperCommand::Open);
        if let Some(f) = self.wait("release", OPEN_STEPS) {
            return Ok(Some(f));
        }
        self.move_to(
            "retreat",
            &Segment::Straight,
            &target(t.place, release_z + APPROACH_HEIGHT),
            &[&source_key, &goal_key],
        )
    }

    /// Plan one segment against the scene without the `excluded` objects
    /// (box-name prefixes) and execute it.
    fn move_to(
        &mut self,
        name: &str,
        kind: &Segment,
        goal: &IkTarget,
        excluded: &[&str],
    ) -> Result<Option<Failure>, SimError> {
        let boxes: Vec<SceneBox> = self
            .episode
            .scene_boxes()
            .into_iter()
            .filter(|b| !excluded.iter().any(|prefix| b.name.starts_with(prefix)))
            .collect();
        let planner = match kind {
            Segment::Free | Segment::Straight => &mut *self.planner,
            Segment::CarryFree | Segment::CarryStraight => &mut *self.carry_planner,
        };
        planner
            .set_scene(&boxes)
            .map_err(|e| SimError::InvalidArgument(format!("scene for `{name}`: {e}")))?;
        let start = self.episode.q().to_vec();
        let plan = match kind {
            Segment::Free | Segment::CarryFree => planner.plan_to_pose(&start, goal),
            Segment::Straight | Segment::CarryStraight => planner.plan_cartesian(&start, goal),
        }
        .map_err(|e| SimError::InvalidArgument(format!("planning `{name}`: {e}")))?;
        self.planning.push(plan.solve_time);
        if !plan.success() {
            return Ok(Some(Failure {
                stage: FailureStage::Planning,
                reason: format!("{name}: {}", plan.status),
            }));
        }
        Ok(self.follow(name, &plan))
    }

    /// Follow a plan's rows, interpolated to the physics rate.
    fn follow(&mut self, name: &str, plan: &MotionPlan) -> Option<Failure> {
        let rows = &plan.interpolated_plan;
        let per_row = ((plan.interpolation_dt * crate::tasks::PHYSICS_HZ).round() as usize).max(1);
        let mut q = vec![0.0; rows.first().map_or(0, Vec::len)];
        for pair in rows.windows(2) {
            for k in 1..=per_row {
                let s = k as f64 / per_row as f64;
                for (j, v) in q.iter_mut().enumerate() {
                    *v = pair[0][j] + (pair[1][j] - pair[0][j]) * s;
                }
                if let Some(f) = self.physics_step(name, Some(&q)) {
                    return Some(f);
                }
            }
        }
        None
    }

    fn wait(&mut self, name: &str, steps: usize) -> Option<Failure> {
        (0..steps).find_map(|_| self.physics_step(name, None))
    }

    fn physics_step(&mut self, name: &str, q: Option<&[f64]>) -> Option<Failure> {
        if self.episode.finished() {
            return Some(Failure {
                stage: FailureStage::Other,
                reason: format!(
                    "step limit ({} control steps) reached during `{name}`",
                    self.episode.task.max_steps()
                ),
            });
        }
        match q {
            Some(q) => {
                if let Err(e) = self.episode.step_to(q) {
                    return Some(Failure {
                        stage: FailureStage::Other,
                        reason: e.to_string(),
                    });
                }
            }
            None => self.episode.step(),
        }
        if self
            .episode
            .world
            .steps()
            .is_multiple_of(PLAN_ROW_STRIDE as u64)
        {
            self.trajectory.push(self.episode.q().to_vec());
        }
        None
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

/// The pinch point: the pick point moved along the closing axis onto the
/// centre line of the box under it, as a parallel gripper centres an object it
/// closes on (the fingers then meet it together instead of one pushing it
/// across the table first). Along the jaws' length the point stays where the
/// slot put it, so which part is taken is still the slot's choice; with no box
/// under the point it is used as it is.
fn centred_pinch(support: Option<&SceneBox>, pick: DVec3, yaw: f64) -> DVec3 {
    let Some(b) = support else {
        return pick;
    };
    let closing = DVec3::new(-yaw.sin(), yaw.cos(), 0.0);
    let off_centre = (pick - DVec3::from_array(b.center)).dot(closing);
    pick - closing * off_centre
}

fn box_bottom(b: &SceneBox) -> f64 {
    let q = DQuat::from_array(b.orientation_xyzw).normalize();
    let h = DVec3::from_array(b.half_extents);
    let reach =
        (q * DVec3::X).z.abs() * h.x + (q * DVec3::Y).z.abs() * h.y + (q * DVec3::Z).z.abs() * h.z;
    b.center[2] - reach
}

/// Yaw of a top-down gripper orientation whose closing axis (gripper y) is
/// `q * y`.
fn yaw_of(q: DQuat) -> f64 {
    let y = q * DVec3::Y;
    (-y.x).atan2(y.y)
}

/// Close across the narrower horizontal side of the box under the pick; with
/// no box, across the radial direction. Of the two yaws that do so, take the
/// one nearer the arm's radial yaw so the wrist turns least.
fn grasp_yaw(support: Option<&SceneBox>, pick: DVec3) -> f64 {
    let radial = pick.y.atan2(pick.x);
    let Some(b) = support else {
        return radial;
    };
    let q = DQuat::from_array(b.orientation_xyzw).normalize();
    let axis = if b.half_extents[0] < b.half_extents[1] {
        q * DVec3::X
    } else {
        q * DVec3::Y
    };
    // Closing axis y = (-sin yaw, cos yaw).
    let yaw = (-axis.x).atan2(axis.y);
    let wrap = |a: f64| {
        (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
    };
    let (a, b) = (wrap(yaw), wrap(yaw + std::f64::consts::PI));
    if wrap(a - radial).abs() <= wrap(b - radial).abs() {
        a
    } else {
        b
    }
}

/// Check a request and pull out the pick and place targets.
pub fn validate(request: &ExecuteRequest) -> Result<PickPlace, ExecutorError> {
    let slot = |name: &str| -> Result<&SlotTarget, ExecutorError> {
        request
            .targets
            .iter()
            .find(|t| t.slot == name)
            .ok_or_else(|| {
                ExecutorError::InvalidRequest(format!(
                    "widowx-sim needs a `{name}` target; the request has [{}]",
                    request
                        .targets
                        .iter()
                        .map(|t| t.slot.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })
    };
    let position = |t: &SlotTarget| -> Result<DVec3, ExecutorError> {
        if t.position.iter().all(|v| v.is_finite()) {
            Ok(DVec3::from_array(t.position))
        } else {
            Err(ExecutorError::InvalidRequest(format!(
                "slot `{}`: target position {:?} is not finite",
                t.slot, t.position
            )))
        }
    };
    let pick = slot("pick")?;
    let place = slot("place")?;
    let pick_orientation = match pick.orientation_xyzw {
        None => None,
        Some(q) if q.iter().all(|v| v.is_finite()) && DQuat::from_array(q).length() > 1e-6 => {
            Some(DQuat::from_array(q).normalize())
        }
        Some(q) => {
            return Err(ExecutorError::InvalidRequest(format!(
                "slot `pick`: orientation {q:?} is not a finite non-zero quaternion"
            )));
        }
    };
    Ok(PickPlace {
        pick: position(pick)?,
        pick_orientation,
        place: position(place)?,
    })
}

fn internal(e: SimError) -> ExecutorError {
    match e {
        SimError::UnknownTask { .. } | SimError::EpisodeOutOfRange { .. } => {
            ExecutorError::InvalidRequest(e.to_string())
        }
        other => ExecutorError::Internal {
            executor: NAME.into(),
            message: other.to_string(),
        },
    }
}

impl Executor for WidowXSim {
    fn describe(&self) -> ExecutorDescription {
        ExecutorDescription {
            name: NAME.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            slots: vec![
                ConsumedSlot {
                    slot: "pick".into(),
                    kind: GeometryKind::Point,
                },
                ConsumedSlot {
                    slot: "place".into(),
                    kind: GeometryKind::Point,
                },
            ],
            capabilities: vec![
                "observation".into(),
                "collision_aware".into(),
                "simulated".into(),
            ],
        }
    }

    fn reset(&mut self, spec: &EpisodeSpec) -> Result<EpisodeStart, ExecutorError> {
        let observation = self.start(spec).map_err(internal)?;
        let scene = Scene {
            obstacles: self
                .episode
                .as_ref()
                .map(Episode::scene_boxes)
                .unwrap_or_default(),
        };
        Ok(EpisodeStart {
            observation: Some(observation),
            scene,
        })
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteOutcome, ExecutorError> {
        let targets = validate(request)?;
        if self.episode.is_none() {
            return Err(ExecutorError::InvalidRequest(
                "widowx-sim: execute before reset (no episode is set up)".into(),
            ));
        }
        self.run(&targets).map(|r| r.outcome).map_err(internal)
    }
}

fn create(config: &serde_json::Value) -> Result<Box<dyn Executor>, ExecutorError> {
    let config = SimConfig::from_json(config)?;
    Ok(Box::new(WidowXSim::new(config).map_err(internal)?))
}

inventory::submit!(BuiltinExecutor { name: NAME, create });

/// The plugin build (`libpvla_widowx_sim.so`) takes the same config table as
/// the built-in executor.
impl FromConfig for WidowXSim {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutorError> {
        WidowXSim::new(SimConfig::from_json(config)?).map_err(internal)
    }
}

// The cdylib of this crate is a C ABI executor plugin: a pipeline can load
// the simulator from `libpvla_widowx_sim.so` as it loads a third-party one.
// Behind the `plugin` feature so that the rlib linked into other binaries
// does not carry the exported symbols (see Cargo.toml).
#[cfg(feature = "plugin")]
pvla_executors::export_executor!(WidowXSim);
