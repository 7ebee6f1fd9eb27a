//! One episode: reset, query every slot, lift, execute.

use pvla_contracts::{
    ConsumedSlot, ContractsError, DepthImage, ExecuteOutcome, ExecuteRequest, ComponentSource,
    Failure, FailureStage, Observation, Pipeline, QueryValues, SlotTarget,
};
use pvla_executors::remote::{RemoteExecutor, unreachable_outcome};
use pvla_executors::{Executor, ExecutorError, PluginExecutor, create_builtin};
use pvla_geometry::{DepthView, NormalizedPoint, PinholeCamera, lift_pixel};

use crate::perception::{Perception, Reading};
use crate::plan::PlannedEpisode;
use crate::record::{EXECUTION_FAILED, EpisodeRecord, SlotRecord};
use crate::{Result, RunnerError};

/// Construct the pipeline's executor: built in, a plugin, or remote.
pub fn open_executor(pipeline: &Pipeline) -> Result<Box<dyn Executor>> {
    let config = &pipeline.executor.config;
    match &pipeline.executor.source {
        ComponentSource::Builtin { name } => {
            create_builtin(&name.value, config).map_err(|e| match e {
                ExecutorError::UnknownExecutor { .. } => {
                    ContractsError::at(&name.at, e.to_string()).into()
                }
                other => other.into(),
            })
        }
        ComponentSource::Plugin { path, sha256 } => Ok(Box::new(PluginExecutor::open(
            &path.value,
            sha256.as_ref().map(|s| s.value.as_str()),
            config,
        )?)),
        ComponentSource::Remote { .. } => Ok(Box::new(RemoteExecutor::from_pipeline(
            &pipeline.executor,
            &pipeline.transport,
        )?)),
    }
}

/// Everything an episode produced, for the record and the overlay.
pub struct EpisodeRun {
    pub record: EpisodeRecord,
    pub observation: Observation,
    /// Per contract slot, in order.
    pub readings: Vec<(String, Reading)>,
}

/// Runs episodes of one pipeline against one executor.
pub struct EpisodeRunner<'a> {
    pipeline: &'a Pipeline,
    perception: &'a Perception,
    executor: Box<dyn Executor>,
    executor_name: String,
}

impl<'a> EpisodeRunner<'a> {
    /// Check that the contract's slots are the executor's and set up.
    pub fn new(
        pipeline: &'a Pipeline,
        perception: &'a Perception,
        executor: Box<dyn Executor>,
    ) -> Result<Self> {
        let description = executor.describe();
        check_slots(pipeline, &description.name, &description.slots)?;
        Ok(EpisodeRunner {
            pipeline,
            perception,
            executor,
            executor_name: description.name,
        })
    }

    /// Run one episode to its end. Task failures, a slot that cannot be read
    /// or lifted, and a failed `execute` call are recorded outcomes; an
    /// executor that cannot set the episode up stops the run.
    pub fn run(&mut self, planned: &PlannedEpisode) -> Result<EpisodeRun> {
        let start = self.executor.reset(&planned.spec())?;
        let observation = start
            .observation
            .ok_or_else(|| RunnerError::NoObservation {
                executor: self.executor_name.clone(),
            })?;
        let values = QueryValues::from_observation(&observation);
        let mut readings = Vec::new();
        let mut slots = Vec::new();
        let mut targets = Vec::new();
        let mut slot_failure = None;
        for slot in &self.pipeline.contract.slots {
            let query = slot.template.render(&values)?;
            let reading = self.perception.read(slot, &observation.rgb, &query)?;
            let mut record = SlotRecord::from_reading(&slot.name, &query, &reading);
            match reading.point.ok_or_else(|| {
                reading
                    .failure
                    .clone()
                    .unwrap_or_else(|| "the head gave no point".into())
            }) {
                Ok(p) => match self.lift(p, &observation) {
                    Ok((position, depth_m)) => {
                        record.position = Some(position);
                        record.depth_m = Some(depth_m);
                        targets.push(SlotTarget {
                            slot: slot.name.clone(),
                            head: slot.head.clone(),
                            kind: reading.emitted,
                            position,
                            orientation_xyzw: None,
                            image_point: p,
                            heatmap: reading.heatmap.clone(),
                            trajectory: reading.trajectory.clone(),
                        });
                    }
                    Err(why) => {
                        record.failure = Some(why.clone());
                        slot_failure.get_or_insert(format!("slot `{}`: {why}", slot.name));
                    }
                },
                Err(why) => {
                    slot_failure.get_or_insert(format!("slot `{}`: {why}", slot.name));
                }
            }
            slots.push(record);
            readings.push((slot.name.clone(), reading));
        }
        let outcome = match slot_failure {
            Some(reason) => ExecuteOutcome {
                success: false,
                failure: Some(Failure {
                    stage: FailureStage::Other,
                    reason,
                }),
                trajectory: None,
                timings: Default::default(),
            },
            None => {
                let request = ExecuteRequest {
                    targets,
                    robot: observation.robot.clone(),
                    scene: start.scene,
                };
                self.executor
                    .execute(&request)
                    .unwrap_or_else(|e| failed_call(&e))
            }
        };
        let record = EpisodeRecord::new(planned, slots, &outcome);
        Ok(EpisodeRun {
            record,
            observation,
            readings,
        })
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

/// The outcome recorded for an `execute` call that failed: the remote
/// proxy's "executor unreachable", or the executor's error text.
fn failed_call(error: &ExecutorError) -> ExecuteOutcome {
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
fn check_slots(pipeline: &Pipeline, executor: &str, consumed: &[ConsumedSlot]) -> Result<()> {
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
