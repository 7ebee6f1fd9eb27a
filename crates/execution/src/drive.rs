//! The episode protocol between an executor and a world, in one place.
//!
//! [`drive`] calls the executor with `step` 0, 1, 2, ... and applies every
//! command of each answer to the world (observing it again for the next call
//! when the executor observes every step or the answer asks, `observe_next`), until an answer is `done`, the
//! world's episode is over, or the call budget is spent; then the world
//! judges the episode. The runner, the oracle and the dataset generator all
//! run episodes through it, so they cannot drift apart.

use std::time::Instant;

use pvla_interface::{
    CollisionWorld, EpisodeSpec, Evaluation, ExecuteOutcome, ExecuteRequest, ExecutionTimings,
    Failure, FailureStage, Observation, SegmentPlan, SlotTarget,
};

use crate::{ExecutionError, Executor, World};

/// What one driven episode produced.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveReport {
    /// Success and failure as the world judged them (the executor's own
    /// failure, when it gave up, takes the place of the world's reason).
    pub outcome: ExecuteOutcome,
    pub evaluation: Evaluation,
    /// Executor calls made (a policy's inference calls, a planner's
    /// segments).
    pub executor_calls: u32,
    /// Controller time, wall clock: seconds from the start of the first
    /// command to the end of the step loop (acting and the decisions
    /// between, the world's judgement excluded); 0 when no command ran.
    /// The same measure for a policy and a planner, so a policy acting
    /// alone and a planner on typed targets compare in one column.
    pub controller_s: f64,
    /// Controller time on the world's clock: world seconds since `reset`
    /// when the last command ended (`ApplyReport::time_s`). A world tells
    /// no time before the first command's report, so this includes what it
    /// ran before it (widowx-sim settles its scene for 0.2 s).
    pub controller_world_s: f64,
    /// Commands applied to the world.
    pub commands: u32,
    /// Wall-clock seconds inside the executor (deciding) per call.
    pub call_seconds: Vec<f64>,
    /// What a planner executor's planner said for each planned segment, in
    /// order (the steps' `plans`; empty for a policy).
    pub plans: Vec<SegmentPlan>,
    /// The robot's joint positions at the start and after every command:
    /// what a replay over another transport must reproduce exactly.
    pub robot_states: Vec<Vec<f64>>,
}

/// Limits of one driven episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveLimits {
    /// Executor calls at most; a policy that never says `done` is stopped
    /// here (the world's own step limit usually comes first).
    pub max_calls: u32,
}

impl Default for DriveLimits {
    fn default() -> DriveLimits {
        DriveLimits { max_calls: 2000 }
    }
}

/// Run the execution part of an episode whose world was just `reset` to
/// `observation`: `executor.reset(spec)`, then the step loop, then
/// `world.evaluate()`. An executor or world call that fails is an `Err`;
/// the caller decides whether that ends the run or only the episode.
pub fn drive(
    world: &mut dyn World,
    executor: &mut dyn Executor,
    spec: &EpisodeSpec,
    targets: Vec<SlotTarget>,
    observation: &Observation,
    collision: CollisionWorld,
    limits: DriveLimits,
) -> Result<DriveReport, ExecutionError> {
    let every_step = executor.describe().observe_every_step;
    executor.reset(spec)?;
    let mut request = ExecuteRequest {
        step: 0,
        targets,
        robot: observation.robot.clone(),
        observation: Some(observation.clone()),
        collision,
    };
    let mut rows: Vec<Vec<f64>> = vec![observation.robot.positions.clone()];
    let mut timings = ExecutionTimings::default();
    let mut call_seconds = Vec::new();
    let mut plans = Vec::new();
    let mut commands = 0;
    let mut gave_up: Option<Failure> = None;
    let mut calls = 0;
    let mut first_command: Option<Instant> = None;
    let mut controller_world_s = 0.0;
    loop {
        if calls >= limits.max_calls {
            gave_up = Some(Failure {
                stage: FailureStage::Other,
                reason: format!(
                    "the executor did not finish within {} calls",
                    limits.max_calls
                ),
            });
            break;
        }
        let started = Instant::now();
        let mut step = executor.execute(&request)?;
        let seconds = started.elapsed().as_secs_f64();
        plans.append(&mut step.plans);
        call_seconds.push(seconds);
        timings.planning_s += seconds;
        calls += 1;
        let mut over = false;
        let started = Instant::now();
        for command in &step.commands {
            first_command.get_or_insert_with(Instant::now);
            let report = world.apply(command)?;
            controller_world_s = report.time_s;
            commands += 1;
            rows.push(report.robot.positions.clone());
            request.robot = report.robot;
            if report.episode_over {
                over = true;
                break;
            }
        }
        timings.execution_s += started.elapsed().as_secs_f64();
        if step.done {
            gave_up = step.failure;
            break;
        }
        if over {
            break;
        }
        request.step += 1;
        request.observation = if every_step || step.observe_next {
            Some(world.observe()?)
        } else {
            None
        };
    }
    let controller_s = first_command.map_or(0.0, |t| t.elapsed().as_secs_f64());
    let evaluation = world.evaluate()?;
    let failure = if evaluation.success {
        None
    } else {
        gave_up.or_else(|| evaluation.failure.clone())
    };
    let outcome = ExecuteOutcome {
        success: evaluation.success,
        failure,
        trajectory: None,
        timings,
    };
    Ok(DriveReport {
        outcome,
        evaluation,
        executor_calls: calls,
        controller_s,
        controller_world_s,
        commands,
        call_seconds,
        plans,
        robot_states: rows,
    })
}
