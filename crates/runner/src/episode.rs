//! One episode: reset the world, query every slot, lift, grasp from
//! perception, drive the executor against the world, record.

use std::time::Duration;

use pvla_contracts::{
    CollisionSource, CollisionWorld, ComponentSource, ConsumedSlot, ContractsError, DepthImage,
    ExecuteOutcome, ExecutorDescription, Failure, FailureStage, GraspPose, GraspSource,
    Observation, Pipeline, QueryValues, ReleaseOver, SceneBox, SlotLift, SlotTarget,
};
use pvla_execution::{
    DriveLimits, ExecutionError, Executor, World, create_builtin, create_builtin_world, drive,
};
use pvla_geometry::boundary::{
    PlaceRefinement, collision_from_observation, grasp_from_observation, place_from_observation,
    tabletop_obstacle_options,
};
use pvla_geometry::{
    DepthView, GraspOptions, NormalizedPoint, PinholeCamera, compact_top_centre,
    footprint_top_centre, lift_pixel,
};
use pvla_interface::{CameraModel, WorldDescription};
use pvla_plugin_host::{PluginExecutor, PluginWorld};
use pvla_remote::{
    RemoteExecutor, RemoteWorld, UNREACHABLE_REASON, WORLD_UNREACHABLE_REASON, unreachable_outcome,
};
use pvla_transport::{Backend, LcmConfig, TransportConfig, ZenohConfig};

use crate::perception::{Perception, Reading};
use crate::plan::PlannedEpisode;
use crate::record::{EXECUTION_FAILED, EpisodeRecord, SlotRecord};
use crate::targets::RecordedTargets;
use crate::{Result, RunnerError};

/// Construct the pipeline's executor: built in, a plugin, or remote.
pub fn open_executor(pipeline: &Pipeline) -> Result<Box<dyn Executor>> {
    let config = &pipeline.executor.config;
    match &pipeline.executor.source {
        ComponentSource::Builtin { name } => {
            create_builtin(&name.value, config).map_err(|e| match e {
                ExecutionError::UnknownExecutor { .. } => {
                    let hint = if pvla_execution::builtin_world_names().contains(&name.value.as_str()) {
                        format!(" (`{}` is a world: name it in [world], and an executor such as `motion-planner` here)", name.value)
                    } else {
                        String::new()
                    };
                    ContractsError::at(&name.at, format!("{e}{hint}")).into()
                }
                other => other.into(),
            })
        }
        ComponentSource::Plugin { path, sha256 } => Ok(Box::new(PluginExecutor::open(
            &path.value,
            sha256.as_ref().map(|s| s.value.as_str()),
            config,
        )?)),
        ComponentSource::Remote { .. } => Ok(Box::new(open_remote_executor(pipeline)?)),
    }
}

/// The transport settings of a pipeline's checked `[transport]` table;
/// `None` for `kind = "local"`, where nothing crosses a process boundary.
/// Multicast scouting is always off for pipelines.
pub fn transport_config(transport: &pvla_contracts::TransportSection) -> Option<TransportConfig> {
    match transport {
        pvla_contracts::TransportSection::Local => None,
        pvla_contracts::TransportSection::Zenoh {
            listen,
            connect,
            config_file,
        } => Some(TransportConfig {
            kind: Backend::Zenoh,
            zenoh: ZenohConfig {
                listen: listen.clone(),
                connect: connect.clone(),
                config_file: config_file.as_ref().map(|p| p.value.clone()),
                multicast_scouting: false,
            },
            lcm: LcmConfig::default(),
        }),
        pvla_contracts::TransportSection::Lcm { url } => Some(TransportConfig {
            kind: Backend::Lcm,
            zenoh: ZenohConfig::default(),
            lcm: LcmConfig {
                url: url.value.clone(),
            },
        }),
    }
}

/// The transport a remote component `what` (`executor \`key\``) reaches
/// over: the pipeline's, which must not be local.
fn remote_transport(pipeline: &Pipeline, what: &str) -> Result<TransportConfig> {
    transport_config(&pipeline.transport).ok_or_else(|| {
        ExecutionError::InvalidConfig(format!(
            "remote {what} needs a transport, but [transport] is local"
        ))
        .into()
    })
}

/// The remote executor a pipeline's `[executor]` and `[transport]` name.
/// The executor's `config` belongs to the serving process (`pvla
/// serve-executor --config`), so a pipeline that gives one for a remote
/// executor is refused rather than ignored.
pub fn open_remote_executor(pipeline: &Pipeline) -> Result<RemoteExecutor> {
    let executor = &pipeline.executor;
    let ComponentSource::Remote { key, timeout_ms } = &executor.source else {
        return Err(ExecutionError::InvalidConfig(
            "[executor] does not name a `remote` executor".to_string(),
        )
        .into());
    };
    if executor.config.as_object().is_some_and(|c| !c.is_empty()) {
        return Err(ExecutionError::InvalidConfig(format!(
            "[executor] config {} is for the process serving `{}`: pass it to `pvla serve-executor --config`",
            executor.config, key.value
        ))
        .into());
    }
    let settings = remote_transport(pipeline, &format!("executor `{}`", key.value))?;
    Ok(RemoteExecutor::open(
        &key.value,
        &settings,
        Duration::from_millis(*timeout_ms),
    )?)
}

/// Construct the pipeline's world: built in, a plugin, or remote.
pub fn open_world(pipeline: &Pipeline) -> Result<Box<dyn World>> {
    let config = &pipeline.world.config;
    match &pipeline.world.source {
        ComponentSource::Builtin { name } => {
            create_builtin_world(&name.value, config).map_err(|e| match e {
                ExecutionError::UnknownWorld { .. } => {
                    ContractsError::at(&name.at, e.to_string()).into()
                }
                other => other.into(),
            })
        }
        ComponentSource::Plugin { path, sha256 } => Ok(Box::new(PluginWorld::open(
            &path.value,
            sha256.as_ref().map(|s| s.value.as_str()),
            config,
        )?)),
        ComponentSource::Remote { key, timeout_ms } => {
            let settings = remote_transport(pipeline, &format!("world `{}`", key.value))?;
            Ok(Box::new(RemoteWorld::connect(
                &key.value,
                &settings,
                Duration::from_millis(*timeout_ms),
            )?))
        }
    }
}

/// Everything an episode produced, for the record and the overlay.
pub struct EpisodeRun {
    pub record: EpisodeRecord,
    /// The first observation; `None` when the world could not be reached
    /// to set the episode up.
    pub observation: Option<Observation>,
    /// Per contract slot, in order.
    pub readings: Vec<(String, Reading)>,
    /// The robot's joints at the start and after every command.
    pub robot_states: Vec<Vec<f64>>,
}

/// Where grasps come from in a run: perception, or the world's debugging
/// hint when its config turns that on.
pub fn grasp_source(world: &WorldDescription) -> GraspSource {
    if world.capabilities.iter().any(|c| c == "grasp_hint") {
        GraspSource::Simulator
    } else {
        GraspSource::Perception
    }
}

/// Where a run's slots read their image points.
#[derive(Clone, Copy)]
pub enum SlotReader<'a> {
    /// The pipeline's heads on the loaded backbone.
    Heads(&'a Perception),
    /// A targets file (`pvla run --targets`): ground truth or points
    /// computed elsewhere, no model loaded.
    Recorded(&'a RecordedTargets),
}

impl SlotReader<'_> {
    /// `heads`, or `file <path>`: what a summary says the points came from.
    pub fn describe(&self) -> String {
        match self {
            SlotReader::Heads(_) => "heads".into(),
            SlotReader::Recorded(t) => format!("file {}", t.path().display()),
        }
    }
}

/// Runs episodes of one pipeline: one world, one executor.
pub struct EpisodeRunner<'a> {
    pipeline: &'a Pipeline,
    reader: SlotReader<'a>,
    world: Box<dyn World>,
    executor: Box<dyn Executor>,
    executor_description: ExecutorDescription,
    world_description: WorldDescription,
    grasps: GraspSource,
    /// Wait before the next episode: set when an episode met an unreachable
    /// remote, doubled while they keep failing, cleared by one that did not.
    backoff: Duration,
}

/// First and longest wait after an episode that met an unreachable remote:
/// long enough for a restarted server to be found again (Zenoh retries its
/// `connect` endpoints every 1 to 4 s), short enough not to stall a run.
const FIRST_BACKOFF: Duration = Duration::from_millis(500);
const MAX_BACKOFF: Duration = Duration::from_secs(8);

impl<'a> EpisodeRunner<'a> {
    /// Set up, after [`EpisodeRunner::check`].
    pub fn new(
        pipeline: &'a Pipeline,
        reader: SlotReader<'a>,
        world: Box<dyn World>,
        executor: Box<dyn Executor>,
    ) -> Result<Self> {
        let executor_description = executor.describe();
        let world_description = world.describe();
        Self::check(pipeline, &executor_description, &world_description)?;
        Ok(EpisodeRunner {
            pipeline,
            reader,
            grasps: grasp_source(&world_description),
            world,
            executor,
            executor_description,
            world_description,
            backoff: Duration::ZERO,
        })
    }

    /// Check that the contract's slots are the executor's, that the world
    /// accepts the executor's commands and offers what the pipeline asks of
    /// it, and that the world's camera is the pipeline's.
    pub fn check(
        pipeline: &Pipeline,
        executor: &ExecutorDescription,
        world: &WorldDescription,
    ) -> Result<()> {
        check_slots(pipeline, &executor.name, &executor.slots)?;
        check_commands(executor, world)?;
        check_world(pipeline, world)
    }

    pub fn world_description(&self) -> &WorldDescription {
        &self.world_description
    }

    pub fn executor_description(&self) -> &ExecutorDescription {
        &self.executor_description
    }

    /// Where this run's grasps come from.
    pub fn grasp_source(&self) -> GraspSource {
        self.grasps
    }

    /// Run one episode to its end. Task failures, a slot that cannot be
    /// read, lifted or grasped, a failed executor or world call during
    /// execution and a remote world that cannot be reached at `reset` are
    /// recorded outcomes; any other refusal to set the episode up stops the
    /// run.
    pub fn run(&mut self, planned: &PlannedEpisode) -> Result<EpisodeRun> {
        let _episode = tracing::info_span!(
            "episode",
            task = %planned.task,
            index = planned.episode,
            seed = ?planned.seed
        )
        .entered();
        if !self.backoff.is_zero() {
            tracing::info!("waiting {:?} after an unreachable remote", self.backoff);
        }
        std::thread::sleep(self.backoff);
        let run = self.run_once(planned)?;
        match &run.record.failure {
            None => tracing::info!("success"),
            Some(f) => tracing::info!(stage = ?f.stage, "failed: {}", f.reason),
        }
        let unreachable = run.record.failure.as_ref().is_some_and(|f| {
            f.reason.starts_with(UNREACHABLE_REASON)
                || f.reason.starts_with(WORLD_UNREACHABLE_REASON)
        });
        self.backoff = if unreachable {
            (self.backoff * 2).clamp(FIRST_BACKOFF, MAX_BACKOFF)
        } else {
            Duration::ZERO
        };
        let world_lost = run
            .record
            .failure
            .as_ref()
            .is_some_and(|f| f.reason.starts_with(WORLD_UNREACHABLE_REASON));
        if world_lost && !matches!(self.pipeline.world.source, ComponentSource::Remote { .. }) {
            self.restart_world();
        }
        Ok(run)
    }

    /// A world of this process that cannot be reached has lost what it
    /// runs on (LIBERO's sidecar died): start it again for the next
    /// episode. A remote world is its server's to restart; the backoff waits
    /// for it. A world that cannot be started now is tried again after the
    /// next episode that finds it unreachable.
    fn restart_world(&mut self) {
        match open_world(self.pipeline) {
            Ok(world) => {
                tracing::warn!(
                    "world `{}` was unreachable: started it again",
                    self.world_description.name
                );
                self.world = world;
            }
            Err(e) => tracing::warn!(
                "world `{}` was unreachable and did not start again: {e}",
                self.world_description.name
            ),
        }
    }

    fn run_once(&mut self, planned: &PlannedEpisode) -> Result<EpisodeRun> {
        let spec = planned.spec();
        let observation = match self.world.reset(&spec) {
            Ok(o) => o,
            Err(e) => {
                let outcome = unreachable_outcome(&e).ok_or(e)?;
                tracing::warn!("world unreachable at reset");
                return Ok(EpisodeRun {
                    record: EpisodeRecord::new(planned, Vec::new(), &outcome),
                    observation: None,
                    readings: Vec::new(),
                    robot_states: Vec::new(),
                });
            }
        };
        check_camera(self.pipeline, &observation.camera)?;
        let values = QueryValues::from_observation(&observation);
        let mut readings = Vec::new();
        let mut slots = Vec::new();
        let mut targets = Vec::new();
        let mut slot_failure: Option<Failure> = None;
        for slot in &self.pipeline.contract.slots {
            let _slot =
                tracing::debug_span!("slot", name = %slot.name, head = %slot.head).entered();
            let query = slot.template.render(&values)?;
            let (reading, given_position) = match self.reader {
                SlotReader::Heads(perception) => {
                    (perception.read(slot, &observation.rgb, &query)?, None)
                }
                SlotReader::Recorded(targets) => targets.read(planned, &slot.name)?,
            };
            tracing::debug!(query = %query, point = ?reading.point, "read");
            let mut record = SlotRecord::from_reading(&slot.name, &query, &reading);
            let wants_grasp = self
                .executor_description
                .slots
                .iter()
                .any(|c| c.slot == slot.name && c.grasp);
            let target = reading
                .point
                .ok_or_else(|| {
                    reading
                        .failure
                        .clone()
                        .unwrap_or_else(|| "the head gave no point".into())
                })
                .and_then(|p| {
                    if let Some(position) = given_position {
                        record.position = Some(position);
                        return Ok((p, position));
                    }
                    let (point_position, depth_m) = self.lift(p, &observation)?;
                    let moved = self.refined_place(slot.lift, p, &observation)?;
                    record.point_position = moved.map(|_| point_position);
                    let position = moved.unwrap_or(point_position);
                    record.position = Some(position);
                    record.depth_m = Some(depth_m);
                    Ok((p, position))
                });
            match target {
                Ok((p, position)) => {
                    let grasp = if wants_grasp {
                        match self.grasp(p, position, reading.heatmap.as_ref(), &observation) {
                            Ok(g) => Some(g),
                            Err(why) => {
                                record.failure = Some(why.clone());
                                slot_failure.get_or_insert(Failure {
                                    stage: FailureStage::Grasp,
                                    reason: format!("slot `{}`: {why}", slot.name),
                                });
                                None
                            }
                        }
                    } else {
                        None
                    };
                    record.grasp = grasp.clone();
                    targets.push(SlotTarget {
                        slot: slot.name.clone(),
                        head: slot.head.clone(),
                        kind: reading.emitted,
                        position,
                        orientation_xyzw: None,
                        image_point: p,
                        heatmap: reading.heatmap.clone(),
                        trajectory: reading.trajectory.clone(),
                        grasp,
                    });
                }
                Err(why) => {
                    if record.failure.is_none() {
                        record.failure = Some(why.clone());
                    }
                    slot_failure.get_or_insert(Failure {
                        stage: FailureStage::Other,
                        reason: format!("slot `{}`: {why}", slot.name),
                    });
                }
            }
            slots.push(record);
            readings.push((slot.name.clone(), reading));
        }
        let (outcome, robot_states, controller, plans) = match slot_failure {
            Some(failure) => (
                ExecuteOutcome {
                    success: false,
                    failure: Some(failure),
                    trajectory: None,
                    timings: Default::default(),
                },
                vec![observation.robot.positions.clone()],
                (0, 0.0, 0.0),
                Vec::new(),
            ),
            None => match self.execute(&spec, targets, &observation) {
                Ok(report) => (
                    report.outcome,
                    report.robot_states,
                    (
                        report.executor_calls,
                        report.controller_s,
                        report.controller_world_s,
                    ),
                    report.plans,
                ),
                Err(e) => (failed_call(&e), Vec::new(), (0, 0.0, 0.0), Vec::new()),
            },
        };
        let (calls, wall_s, world_s) = controller;
        let record = EpisodeRecord::new(planned, slots, &outcome)
            .with_controller(calls, wall_s, world_s)
            .with_plans(plans);
        Ok(EpisodeRun {
            record,
            observation: Some(observation),
            readings,
            robot_states,
        })
    }

    /// The collision world the pipeline names, then the drive loop.
    fn execute(
        &mut self,
        spec: &pvla_contracts::EpisodeSpec,
        targets: Vec<SlotTarget>,
        observation: &Observation,
    ) -> std::result::Result<pvla_execution::DriveReport, ExecutionError> {
        let collision = match self.pipeline.executor.collision {
            CollisionSource::Simulator => CollisionWorld {
                source: CollisionSource::Simulator,
                obstacles: self.world.collision_boxes()?,
            },
            CollisionSource::Depth => CollisionWorld {
                source: CollisionSource::Depth,
                obstacles: self
                    .depth_obstacles(observation)
                    .map_err(ExecutionError::InvalidRequest)?,
            },
            CollisionSource::None => CollisionWorld::empty(),
        };
        drive(
            self.world.as_mut(),
            self.executor.as_mut(),
            spec,
            targets,
            observation,
            collision,
            DriveLimits {
                max_calls: self.pipeline.executor.max_calls,
            },
        )
    }

    /// The grasp for a slot target: the world's hint when the run uses one,
    /// otherwise from the depth image, the camera and the target.
    fn grasp(
        &mut self,
        point: [f64; 2],
        position: [f64; 3],
        heatmap: Option<&pvla_contracts::Heatmap>,
        observation: &Observation,
    ) -> std::result::Result<GraspPose, String> {
        if self.grasps == GraspSource::Simulator {
            return self
                .world
                .grasp_hint(position)
                .map_err(|e| format!("grasp hint: {e}"));
        }
        let setup = &self.pipeline.camera;
        let mut grasp = grasp_from_observation(
            observation,
            &setup.camera,
            &setup.robot_from_camera,
            point,
            heatmap,
            &self.pipeline.grasp,
        )
        .map_err(|e| format!("grasp from perception: {e}"))?;
        // The executor puts the object's centre over the PLACE point only
        // when the pipeline says so ([grasp] release_over).
        match self.pipeline.release_over {
            ReleaseOver::Pinch => grasp.object_centre = None,
            ReleaseOver::ObjectCentre if grasp.object_centre.is_none() => {
                return Err(format!(
                    "grasp from perception: the object's footprint reaches the edge of the depth read \
                     around the point ([grasp] support_radius_m = {} m) or of the image, so its centre, \
                     which the release puts over the PLACE point ([grasp] release_over = \"object_centre\"), is unknown",
                    self.pipeline.grasp.support_radius_m
                ));
            }
            ReleaseOver::ObjectCentre => {}
        }
        Ok(grasp)
    }

    /// Where a slot's `lift` moves its image point `point`: onto the centre
    /// of a compact object's top (`compact_top`), or the middle of the
    /// footprint of the object under it, at its top, seen whole within its
    /// `radius_m` (default the `[grasp]` support radius;
    /// `footprint_centre`); `None` where the point stays.
    fn refined_place(
        &self,
        lift: SlotLift,
        point: [f64; 2],
        observation: &Observation,
    ) -> std::result::Result<Option<[f64; 3]>, String> {
        let grasp = self.pipeline.grasp;
        let (refine, options, what): (PlaceRefinement, GraspOptions, &str) = match lift {
            SlotLift::Point => return Ok(None),
            SlotLift::CompactTop => (compact_top_centre, grasp, "compact top"),
            SlotLift::FootprintCentre { radius_m } => (
                footprint_top_centre,
                GraspOptions {
                    support_radius_m: radius_m.unwrap_or(grasp.support_radius_m),
                    ..grasp
                },
                "footprint",
            ),
        };
        let setup = &self.pipeline.camera;
        place_from_observation(
            refine,
            observation,
            &setup.camera,
            &setup.robot_from_camera,
            point,
            &options,
        )
        .map_err(|e| format!("{what} under image point {point:?}: {e}"))
    }

    /// Obstacles built from the depth image: the support and one box per
    /// object cluster.
    fn depth_obstacles(
        &self,
        observation: &Observation,
    ) -> std::result::Result<Vec<SceneBox>, String> {
        let setup = &self.pipeline.camera;
        collision_from_observation(
            observation,
            &setup.camera,
            &setup.robot_from_camera,
            &tabletop_obstacle_options().map_err(|e| e.to_string())?,
        )
        .map_err(|e| format!("collision world from depth: {e}"))
    }

    /// Lift a normalized point with the pipeline's camera and the
    /// observation's depth; the reason when it cannot be.
    fn lift(
        &self,
        point: [f64; 2],
        observation: &Observation,
    ) -> std::result::Result<([f64; 3], f64), String> {
        let depth: &DepthImage = observation
            .depth
            .as_ref()
            .ok_or("the observation has no depth image")?;
        let setup = &self.pipeline.camera;
        let camera = camera_for(&setup.camera, depth.width, depth.height)?;
        let view = DepthView::metres(depth.width, depth.height, &depth.data)
            .map_err(|e| format!("depth image: {e}"))?;
        let pixel = NormalizedPoint::new(point[0], point[1])
            .and_then(|p| p.to_pixel(camera.width(), camera.height()))
            .map_err(|e| format!("image point {point:?}: {e}"))?;
        let lifted = lift_pixel(
            pixel,
            &view,
            &camera,
            &setup.robot_from_camera,
            &setup.depth,
        )
        .map_err(|e| format!("lift of image point {point:?}: {e}"))?;
        Ok((lifted.robot.to_array(), lifted.depth.depth_m))
    }
}

/// The pipeline's camera at the depth image's size (same field of view).
fn camera_for(
    camera: &PinholeCamera,
    width: u32,
    height: u32,
) -> std::result::Result<PinholeCamera, String> {
    if (camera.width(), camera.height()) == (width, height) {
        return Ok(*camera);
    }
    camera.rescaled(width, height).map_err(|e| {
        format!(
            "the pipeline camera ({}x{}) cannot be rescaled to the {width}x{height} depth image: {e}",
            camera.width(),
            camera.height()
        )
    })
}

/// The outcome recorded for an executor or world call that failed during
/// execution: the remote proxy's "unreachable", or the error text.
fn failed_call(error: &ExecutionError) -> ExecuteOutcome {
    if let Some(outcome) = unreachable_outcome(error) {
        return outcome;
    }
    ExecuteOutcome {
        success: false,
        failure: Some(Failure {
            stage: FailureStage::Other,
            reason: format!("{EXECUTION_FAILED}: {error}"),
        }),
        trajectory: None,
        timings: Default::default(),
    }
}

/// Every slot the executor consumes must be a contract slot of a kind it
/// accepts, and every contract slot must be consumed.
pub fn check_slots(pipeline: &Pipeline, executor: &str, consumed: &[ConsumedSlot]) -> Result<()> {
    for c in consumed {
        match pipeline.contract.slots.iter().find(|s| s.name == c.slot) {
            None => {
                return Err(RunnerError::SlotMismatch(format!(
                    "executor `{executor}` consumes slot `{}`, which the contract does not declare (it has {})",
                    c.slot,
                    slot_names(pipeline)
                )));
            }
            Some(s) if s.consumes != c.kind => {
                return Err(RunnerError::SlotMismatch(format!(
                    "slot `{}` consumes a {} in the contract, but executor `{executor}` needs a {}",
                    c.slot, s.consumes, c.kind
                )));
            }
            Some(_) => {}
        }
    }
    if let Some(s) = pipeline
        .contract
        .slots
        .iter()
        .find(|s| !consumed.iter().any(|c| c.slot == s.name))
    {
        return Err(RunnerError::SlotMismatch(format!(
            "the contract declares slot `{}`, which executor `{executor}` does not consume (it consumes {})",
            s.name,
            consumed
                .iter()
                .map(|c| c.slot.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    Ok(())
}

fn slot_names(pipeline: &Pipeline) -> String {
    pipeline
        .contract
        .slots
        .iter()
        .map(|s| s.name.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The world must accept every command the executor sends.
pub fn check_commands(executor: &ExecutorDescription, world: &WorldDescription) -> Result<()> {
    match executor
        .commands
        .iter()
        .find(|c| !world.commands.contains(c))
    {
        None => Ok(()),
        Some(c) => Err(RunnerError::WorldMismatch(format!(
            "executor `{}` sends `{c}` commands, which world `{}` does not accept (it accepts {})",
            executor.name,
            world.name,
            world
                .commands
                .iter()
                .map(|c| c.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ))),
    }
}

/// What the pipeline asks of the world alone: its obstacle boxes when
/// `collision = "simulator"`, the `[run]` tasks among its tasks, and its
/// camera the pipeline's.
pub fn check_world(pipeline: &Pipeline, world: &WorldDescription) -> Result<()> {
    if pipeline.executor.collision == CollisionSource::Simulator
        && !world.capabilities.iter().any(|c| c == "collision_boxes")
    {
        return Err(RunnerError::WorldMismatch(format!(
            "[executor] collision = \"simulator\", but world `{}` offers no obstacle boxes (capability `collision_boxes`); use collision = \"depth\"",
            world.name
        )));
    }
    // A suite replaces the tasks of the file it extends, so only one of the
    // two is the world's to know.
    if let Some(suite) = &pipeline.run.suite {
        suite_tasks(world, &suite.value)
            .map_err(|message| ContractsError::at(&suite.at, message))?;
    } else if let Some(task) = pipeline
        .run
        .tasks
        .iter()
        .find(|t| !world.tasks.iter().any(|w| w == &t.value))
    {
        return Err(ContractsError::at(
            &task.at,
            format!(
                "world `{}` has no task `{}` (it has {})",
                world.name,
                task.value,
                world.tasks.join(", ")
            ),
        )
        .into());
    }
    check_camera(pipeline, &world.camera)
}

/// The tasks of `world`'s suite `name`, or why there are none.
pub fn suite_tasks<'w>(
    world: &'w WorldDescription,
    name: &str,
) -> std::result::Result<&'w [String], String> {
    world.suites.get(name).map(Vec::as_slice).ok_or_else(|| {
        let known: Vec<&str> = world.suites.keys().map(String::as_str).collect();
        format!(
            "world `{}` has no suite `{name}` ({})",
            world.name,
            if known.is_empty() {
                "it names none".to_string()
            } else {
                format!("it has {}", known.join(", "))
            }
        )
    })
}

/// The tasks a run plans: `--tasks`, else `--suite`'s, else `[run] suite`'s,
/// else `[run] tasks`.
pub fn planned_tasks(
    pipeline: &Pipeline,
    world: &WorldDescription,
    tasks: Option<&[String]>,
    suite: Option<&str>,
) -> Result<Vec<String>> {
    if let Some(tasks) = tasks {
        return Ok(tasks.to_vec());
    }
    if let Some(name) = suite {
        return suite_tasks(world, name)
            .map(<[String]>::to_vec)
            .map_err(|message| RunnerError::Argument {
                argument: "--suite".into(),
                message,
            });
    }
    match &pipeline.run.suite {
        Some(name) => Ok(suite_tasks(world, &name.value)
            .map_err(|message| ContractsError::at(&name.at, message))?
            .to_vec()),
        None => Ok(pipeline.run.tasks.iter().map(|t| t.value.clone()).collect()),
    }
}

/// The world's camera must be the pipeline's (at the observation's size):
/// the pipeline's camera lifts the targets, so a disagreement would put
/// them in the wrong place.
pub fn check_camera(pipeline: &Pipeline, seen: &CameraModel) -> Result<()> {
    let setup = &pipeline.camera;
    let k =
        camera_for(&setup.camera, seen.width, seen.height).map_err(RunnerError::CameraMismatch)?;
    let t = setup.robot_from_camera.translation().to_array();
    let q = setup.robot_from_camera.to_quat_xyzw();
    let close = |a: f64, b: f64, tol: f64| (a - b).abs() <= tol;
    let intrinsics_agree = close(k.fx(), seen.fx, 1e-3 * k.fx())
        && close(k.fy(), seen.fy, 1e-3 * k.fy())
        && close(k.cx(), seen.cx, 0.5)
        && close(k.cy(), seen.cy, 0.5);
    let dot: f64 = q
        .iter()
        .zip(&seen.robot_from_camera_rotation_xyzw)
        .map(|(a, b)| a * b)
        .sum();
    let pose_agrees = t
        .iter()
        .zip(&seen.robot_from_camera_translation)
        .all(|(a, b)| close(*a, *b, 1e-3))
        && dot.abs() > 1.0 - 1e-6;
    if intrinsics_agree && pose_agrees {
        return Ok(());
    }
    Err(RunnerError::CameraMismatch(format!(
        "the world's camera (fx {:.3}, fy {:.3}, cx {:.3}, cy {:.3} at {}x{}, at {:?} rotated {:?} xyzw) disagrees with the pipeline's [camera] ({}) (fx {:.3}, fy {:.3}, cx {:.3}, cy {:.3} at that size, at {t:?} rotated {q:?}); the pipeline's camera lifts the targets, so fix [camera] to match the world",
        seen.fx,
        seen.fy,
        seen.cx,
        seen.cy,
        seen.width,
        seen.height,
        seen.robot_from_camera_translation,
        seen.robot_from_camera_rotation_xyzw,
        pipeline.camera.at,
        k.fx(),
        k.fy(),
        k.cx(),
        k.cy(),
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pipeline_transport_maps_to_settings() {
        assert_eq!(
            transport_config(&pvla_contracts::TransportSection::Local),
            None
        );
        let zenoh = pvla_contracts::TransportSection::Zenoh {
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: vec!["tcp/10.0.0.2:7447".into()],
            config_file: None,
        };
        let settings = transport_config(&zenoh).unwrap();
        assert_eq!(settings.kind, Backend::Zenoh);
        assert_eq!(settings.zenoh.listen, ["tcp/127.0.0.1:7447"]);
        assert_eq!(settings.zenoh.connect, ["tcp/10.0.0.2:7447"]);
        assert!(!settings.zenoh.multicast_scouting);
    }
}
