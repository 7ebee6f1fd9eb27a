//! An SDK plugin whose `execute` panics, to show that the panic comes back
//! to the host as an error instead of unwinding across the C ABI.

use pvla_execution::{ExecutionError, Executor, FromConfig};
use pvla_interface::{
    ConsumedSlot, EpisodeSpec, ExecuteRequest, ExecuteStep, ExecutorDescription, ExecutorKind,
    GeometryKind,
};

pub struct Panicking;

impl FromConfig for Panicking {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutionError> {
        match config.as_object() {
            Some(map) if map.is_empty() => Ok(Panicking),
            _ => Err(ExecutionError::InvalidConfig(format!(
                "this plugin takes no config, got {config}"
            ))),
        }
    }
}

impl Executor for Panicking {
    fn describe(&self) -> ExecutorDescription {
        ExecutorDescription {
            name: "panicking".into(),
            version: "0.1.0".into(),
            kind: ExecutorKind::Planner,
            slots: vec![ConsumedSlot {
                slot: "pick".into(),
                kind: GeometryKind::Point,
                grasp: false,
            }],
            commands: vec![],
            observe_every_step: false,
            capabilities: vec![],
        }
    }

    fn reset(&mut self, _episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        Ok(())
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError> {
        panic!(
            "deliberate panic while executing {} targets",
            request.targets.len()
        )
    }
}

pvla_plugin_sdk::export_executor!(Panicking);
