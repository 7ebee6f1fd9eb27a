//! The Cartesian planner on real physics: the WidowX sim's canonical
//! episodes with ground-truth targets (the sim's oracle) and grasps from
//! perception, run by the runner with the Cartesian pipeline
//! (`examples/bridge_widowx_cartesian.toml`), the arm moved only by
//! end-effector deltas through the sim's controller.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use pvla_cartesian_planner::{CartesianConfig, CartesianPlanner};
use pvla_contracts::Pipeline;
use pvla_interface::EpisodeSpec;
use pvla_runner::{EpisodeRunner, PlannedEpisode, RecordedTargets, SlotReader};
use pvla_widowx_sim::oracle;
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};
use serde_json::json;

fn world() -> WidowXWorld {
    WidowXWorld::new(SimConfig::from_json(&json!({"width": 320, "height": 240})).unwrap()).unwrap()
}

#[test]
fn canonical_episodes_succeed_on_end_effector_deltas_alone() {
    let episodes = [
        PlannedEpisode {
            task: "carrot_on_plate".into(),
            episode: 5,
            seed: None,
        },
        PlannedEpisode {
            task: "spoon_on_towel".into(),
            episode: 0,
            seed: None,
        },
    ];
    let mut reference = world();
    let lines: Vec<String> = episodes
        .iter()
        .map(|p| oracle::targets_line(&mut reference, &p.spec()).unwrap())
        .collect();
    let targets = RecordedTargets::parse(Path::new("oracle"), &lines.join("\n")).unwrap();
    let pipeline = Pipeline::load(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../examples/bridge_widowx_cartesian.toml"),
    )
    .unwrap();
    let cfg = CartesianConfig::for_tool(glam::DVec3::X, glam::DVec3::Y).unwrap();
    let mut runner = EpisodeRunner::new(
        &pipeline,
        SlotReader::Recorded(&targets),
        Box::new(world()),
        Box::new(CartesianPlanner::new(cfg)),
    )
    .unwrap();
    for planned in &episodes {
        let EpisodeSpec { task, episode, .. } = planned.spec();
        let record = runner.run(planned).unwrap().record;
        assert!(record.success, "{task} #{episode}: {:?}", record.failure);
        let segments: Vec<&str> = record.plans.iter().map(|p| p.segment.as_str()).collect();
        assert_eq!(
            segments,
            [
                "open", "approach", "descend", "close", "lift", "transfer", "lower", "release",
                "retreat"
            ],
            "{task}"
        );
        assert!(record.plans.iter().all(|p| p.success()));
    }
}
