//! A world of this process that becomes unreachable, as LIBERO's world does
//! when its sidecar dies, costs the episode that met it (recorded as "world
//! unreachable") and is started again for the next one: the run goes on.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use pvla_contracts::Pipeline;
use pvla_execution::{BuiltinWorld, ExecutionError, World};
use pvla_interface::{
    ApplyReport, Command, EpisodeSpec, Evaluation, GraspPose, Observation, SceneBox,
    WorldDescription,
};
use pvla_runner::{EpisodeSelection, RunOptions, run_pipeline};
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};
// The main job's executor registers itself as a built-in when linked.
use pvla_motion_planner as _;

/// How many fragile worlds were created.
static STARTED: AtomicUsize = AtomicUsize::new(0);

/// The WidowX sim, except that the first instance loses its connection
/// after its first episode: every call after fails as a dead sidecar's.
struct Fragile {
    sim: WidowXWorld,
    first: bool,
    resets: usize,
}

impl Fragile {
    fn reachable(&self) -> Result<(), ExecutionError> {
        if self.first && self.resets > 1 {
            return Err(ExecutionError::Unreachable {
                key: "pvla/world/fragile".into(),
                timeout: std::time::Duration::from_millis(10),
                message: "the sidecar is gone".into(),
            });
        }
        Ok(())
    }
}

impl World for Fragile {
    fn describe(&self) -> WorldDescription {
        self.sim.describe()
    }
    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        self.resets += 1;
        self.reachable()?;
        self.sim.reset(episode)
    }
    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        self.reachable()?;
        self.sim.observe()
    }
    fn apply(&mut self, command: &Command) -> Result<ApplyReport, ExecutionError> {
        self.reachable()?;
        self.sim.apply(command)
    }
    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        self.reachable()?;
        self.sim.evaluate()
    }
    fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutionError> {
        self.reachable()?;
        self.sim.collision_boxes()
    }
    fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutionError> {
        self.reachable()?;
        self.sim.grasp_hint(pick)
    }
}

fn create(_config: &serde_json::Value) -> Result<Box<dyn World>, ExecutionError> {
    let sim =
        WidowXWorld::new(SimConfig::default()).map_err(|e| ExecutionError::WorldUnavailable {
            world: "fragile".into(),
            message: e.to_string(),
        })?;
    Ok(Box::new(Fragile {
        sim,
        first: STARTED.fetch_add(1, Ordering::SeqCst) == 0,
        resets: 0,
    }))
}

inventory::submit!(BuiltinWorld {
    name: "fragile-widowx",
    create
});

#[test]
fn an_unreachable_world_of_this_process_is_started_again() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let pipeline = dir.path().join("fragile.toml");
    std::fs::write(
        &pipeline,
        format!(
            "extends = {:?}\n[world]\nbuiltin = \"fragile-widowx\"\n[run]\ntasks = [\"carrot_on_plate\"]\nepisodes = 3\noutput = {:?}\n",
            root.join("examples/bridge_widowx.toml").to_str().unwrap(),
            dir.path().join("run").to_str().unwrap()
        ),
    )
    .unwrap();
    let pipeline = Pipeline::load(&pipeline).unwrap();
    let options = RunOptions {
        episodes: Some(EpisodeSelection::First(3)),
        ..RunOptions::default()
    };
    let summary = run_pipeline(&pipeline, &options, |_| {}).unwrap();
    assert_eq!(summary.episodes, 3);
    let log = std::fs::read_to_string(dir.path().join("run/episodes.jsonl")).unwrap();
    let records: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let reason = |r: &serde_json::Value| r["failure"]["reason"].as_str().unwrap_or("").to_string();
    assert!(!reason(&records[0]).contains("unreachable"), "{records:#?}");
    assert!(
        reason(&records[1]).starts_with("world unreachable"),
        "{records:#?}"
    );
    assert!(!reason(&records[2]).contains("unreachable"), "{records:#?}");
    assert_eq!(records[2]["executor_calls"], records[0]["executor_calls"]);
    // The one opened for the run, and the restart.
    assert_eq!(STARTED.load(Ordering::SeqCst), 2);
}
