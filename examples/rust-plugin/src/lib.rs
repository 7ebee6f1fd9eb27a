//! A reachability executor and a point-mass world as one plugin, written
//! with the Rust SDK: the template to copy for a new executor or world.
//!
//! The executor is a planner without motion: on step 0 it answers `done`
//! with no commands when the `pick` and `place` targets both lie inside a
//! workspace sphere, and `done` with a `planning` failure otherwise. Config
//! (the pipeline's `[executor] config` table):
//!
//! ```toml
//! [executor]
//! plugin = "target/release/libpvla_example_reachability.so"
//! config = { center = [0.3, 0.0, 0.1], radius = 0.5 }
//! ```
//!
//! Everything plugin-specific is the two trait impls below; the last lines
//! export them, and the world of [`world`], through the C ABIs.

pub mod world;

use std::time::Instant;

use pvla_execution::{ExecutionError, Executor, FromConfig, validate_request};
use pvla_interface::{
    ConsumedSlot, EpisodeSpec, ExecuteRequest, ExecuteStep, ExecutionTimings, ExecutorDescription,
    ExecutorKind, Failure, FailureStage, GeometryKind, SlotTarget,
};
use serde::Deserialize;

/// The slots this executor consumes, in execution order.
const SLOTS: [&str; 2] = ["pick", "place"];

/// The `config` table. Unknown keys are refused, as the conformance suite
/// requires.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReachabilityConfig {
    /// Centre of the workspace sphere, robot frame, metres.
    pub center: [f64; 3],
    /// Radius of the workspace sphere, metres.
    pub radius: f64,
}

/// Succeeds when every target is within `radius` of `center`.
#[derive(Debug, Clone)]
pub struct ReachabilityExecutor {
    config: ReachabilityConfig,
}

impl ReachabilityExecutor {
    pub fn new(config: ReachabilityConfig) -> Result<Self, ExecutionError> {
        if let Some((i, v)) = config
            .center
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite())
        {
            return Err(ExecutionError::InvalidConfig(format!("center[{i}] is {v}")));
        }
        if !(config.radius.is_finite() && config.radius > 0.0) {
            return Err(ExecutionError::InvalidConfig(format!(
                "radius is {}, must be finite and > 0",
                config.radius
            )));
        }
        Ok(ReachabilityExecutor { config })
    }

    /// The target of `slot`, which the request must contain.
    fn target<'r>(
        request: &'r ExecuteRequest,
        slot: &str,
    ) -> Result<&'r SlotTarget, ExecutionError> {
        request
            .targets
            .iter()
            .find(|t| t.slot == slot)
            .ok_or_else(|| {
                ExecutionError::InvalidRequest(format!("the request has no `{slot}` target"))
            })
    }
}

impl FromConfig for ReachabilityExecutor {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutionError> {
        // serde would also read a struct from an array; a config is a table.
        if !config.is_object() {
            return Err(ExecutionError::InvalidConfig(format!(
                "config must be a table, got {config}"
            )));
        }
        let config = ReachabilityConfig::deserialize(config).map_err(|e| {
            ExecutionError::InvalidConfig(format!(
                "{e} in {config} (expected {{\"center\": [x, y, z], \"radius\": r}})"
            ))
        })?;
        ReachabilityExecutor::new(config)
    }
}

impl Executor for ReachabilityExecutor {
    fn describe(&self) -> ExecutorDescription {
        ExecutorDescription {
            name: "reachability-rust".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            kind: ExecutorKind::Planner,
            slots: SLOTS
                .map(|slot| ConsumedSlot {
                    slot: slot.into(),
                    kind: GeometryKind::Point,
                    grasp: false,
                })
                .to_vec(),
            commands: vec![],
            observe_every_step: false,
            capabilities: vec![],
        }
    }

    fn reset(&mut self, _episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        // Nothing carries over between episodes.
        Ok(())
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError> {
        let started = Instant::now();
        // The SDK checks requests that come through the C ABI; checking here
        // too keeps direct (in-process) callers from planning towards a NaN.
        validate_request(request)?;
        if let Some(t) = request
            .targets
            .iter()
            .find(|t| !SLOTS.contains(&t.slot.as_str()))
        {
            return Err(ExecutionError::InvalidRequest(format!(
                "unknown slot `{}` (this executor consumes {})",
                t.slot,
                SLOTS.join(" and ")
            )));
        }
        let mut failure = None;
        for slot in SLOTS {
            let p = Self::target(request, slot)?.position;
            let c = self.config.center;
            let distance =
                ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
            if failure.is_none() && distance > self.config.radius {
                failure = Some(Failure {
                    stage: FailureStage::Planning,
                    reason: format!(
                        "{slot} target ({:.4}, {:.4}, {:.4}) is {distance:.4} m from the workspace centre, beyond its radius {:.4} m",
                        p[0], p[1], p[2], self.config.radius
                    ),
                });
            }
        }
        // Nothing to move: done at once, with the failure if there is one.
        let step = match failure {
            Some(failure) => ExecuteStep::give_up(failure),
            None => ExecuteStep::finish(Vec::new()),
        };
        Ok(step.timed(ExecutionTimings::planning(started.elapsed().as_secs_f64())))
    }
}

pvla_plugin_sdk::export_executor!(ReachabilityExecutor);
pvla_plugin_sdk::export_world!(world::PointMassWorld);
