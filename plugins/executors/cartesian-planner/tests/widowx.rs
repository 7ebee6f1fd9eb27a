//! The Cartesian planner on real physics: the WidowX sim's canonical
//! episodes with ground-truth targets and grasps from perception, the arm
//! moved only by end-effector deltas through the sim's controller.
#![allow(clippy::unwrap_used)]

use pvla_cartesian_planner::{CartesianConfig, CartesianPlanner};
use pvla_interface::{CollisionSource, EpisodeSpec};
use pvla_widowx_sim::oracle;
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};
use serde_json::json;

fn world() -> WidowXWorld {
    WidowXWorld::new(SimConfig::from_json(&json!({"width": 320, "height": 240})).unwrap()).unwrap()
}

#[test]
fn canonical_episodes_succeed_on_end_effector_deltas_alone() {
    let cfg = CartesianConfig::for_tool(glam::DVec3::X, glam::DVec3::Y).unwrap();
    let mut planner = CartesianPlanner::new(cfg);
    let mut w = world();
    for (task, episode) in [("carrot_on_plate", 5), ("spoon_on_towel", 0)] {
        let spec = EpisodeSpec {
            task: task.into(),
            episode,
            seed: None,
        };
        let result =
            oracle::run_episode(&mut w, &mut planner, &spec, CollisionSource::None).unwrap();
        assert!(result.success, "{task} #{episode}: {:?}", result.failure);
        let report = result.report.unwrap();
        let segments: Vec<&str> = report.plans.iter().map(|p| p.segment.as_str()).collect();
        assert_eq!(
            segments,
            [
                "open", "approach", "descend", "close", "lift", "transfer", "lower", "release",
                "retreat"
            ],
            "{task}"
        );
        assert!(report.plans.iter().all(|p| p.success()));
    }
}
