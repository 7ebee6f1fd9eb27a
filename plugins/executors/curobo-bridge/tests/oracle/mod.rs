//! Oracle episodes through the runner, for this crate's tests and its
//! `segments` example: the WidowX sim's ground-truth targets (its own
//! oracle, as `pvla sim oracle` reads them) run by `pvla_runner`'s one
//! episode loop with the main job's pipeline (its camera, `[grasp]`, lifts
//! and collision world from depth) and whichever executor is under test.

#![allow(clippy::unwrap_used)] // a test and example helper: a failed unwrap is a failed run

use std::path::Path;

use pvla_contracts::Pipeline;
use pvla_execution::{Executor, World};
use pvla_interface::EpisodeSpec;
use pvla_runner::{EpisodeRunner, PlannedEpisode, RecordedTargets, SlotReader};
use pvla_widowx_sim::oracle;
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};

/// The main job's pipeline, `examples/bridge_widowx.toml`.
pub fn main_pipeline() -> Pipeline {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../examples/bridge_widowx.toml");
    Pipeline::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The ground-truth targets of `specs`, read from a reference WidowX sim.
pub fn targets(specs: &[EpisodeSpec]) -> RecordedTargets {
    let mut reference = WidowXWorld::new(SimConfig::default()).unwrap();
    let mut text = String::new();
    for spec in specs {
        text.push_str(&oracle::targets_line(&mut reference, spec).unwrap());
        text.push('\n');
    }
    RecordedTargets::parse(Path::new("widowx-sim oracle"), &text).unwrap()
}

/// A runner of `pipeline` reading `targets`, on the built-in WidowX sim.
pub fn runner<'a>(
    pipeline: &'a Pipeline,
    targets: &'a RecordedTargets,
    executor: Box<dyn Executor>,
) -> EpisodeRunner<'a> {
    let world: Box<dyn World> = Box::new(WidowXWorld::new(SimConfig::default()).unwrap());
    EpisodeRunner::new(pipeline, SlotReader::Recorded(targets), world, executor).unwrap()
}

/// The runner's name for episode `spec`.
pub fn planned(spec: &EpisodeSpec) -> PlannedEpisode {
    PlannedEpisode {
        task: spec.task.clone(),
        episode: spec.episode,
        seed: spec.seed,
    }
}
